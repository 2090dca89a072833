//! PNG figures for mbfc.
