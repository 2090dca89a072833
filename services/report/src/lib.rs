//! Figures and reports for people: the paper's figures from traces, and (with
//! `mbfc report`) a run read back from its MCAP log.

pub mod figures;
