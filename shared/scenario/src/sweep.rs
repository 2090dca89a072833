//! The delay sweep: the telerobotic experiment at a series of round trips,
//! with and without time-domain passivity control.

use crate::Trace;
use crate::figures::{ChannelFigures, WallGeometry};
use crate::slave::ExperimentError;
use crate::teleop::run_telerobotic;
use mbfc_config::{Config, ControllerKind};
use serde::{Deserialize, Serialize};

/// The round trips of `mbfc experiment delay-sweep`, ms.
pub const ROUND_TRIPS_MS: [f64; 7] = [0.0, 20.0, 40.0, 100.0, 200.0, 400.0, 1000.0];

/// One run of the sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// The round-trip delay of this run, ms.
    pub round_trip_ms: f64,
    /// Time-domain passivity control on.
    pub tdpa: bool,
    /// The configuration the sweep held fixed, for the record.
    pub coupling: String,
    /// How the master is moved (`network.hand`).
    pub hand: String,
    /// Where the coupling site's port is observed (`network.tdpa_port`).
    pub tdpa_port: String,
    #[serde(flatten)]
    /// The run's figures.
    pub figures: ChannelFigures,
}

/// `c` at one point of the sweep: equal delays both ways summing to
/// `round_trip_ms` (per-direction delays of the file are replaced).
pub fn sweep_config(c: &Config, round_trip_ms: f64, tdpa: bool) -> Config {
    let mut c = c.clone();
    c.network.round_trip_ms = round_trip_ms;
    c.network.forward_ms = None;
    c.network.backward_ms = None;
    c.network.tdpa = tdpa;
    c
}

/// One run at a point of the sweep.
pub fn sweep_run(
    c: &Config,
    kind: ControllerKind,
    round_trip_ms: f64,
    tdpa: bool,
) -> Result<Trace, ExperimentError> {
    run_telerobotic(&sweep_config(c, round_trip_ms, tdpa), kind)
}

/// Every controller at every round trip, TDPA off then on.
pub fn delay_sweep(
    c: &Config,
    kinds: &[ControllerKind],
    round_trips_ms: &[f64],
) -> Result<Vec<SweepRow>, ExperimentError> {
    let wall = WallGeometry::from_config(c);
    let mut rows = Vec::new();
    for &kind in kinds {
        for &rt in round_trips_ms {
            for tdpa in [false, true] {
                let trace = sweep_run(c, kind, rt, tdpa)?;
                rows.push(SweepRow {
                    round_trip_ms: rt,
                    tdpa,
                    coupling: c.network.coupling.name().to_string(),
                    hand: c.master.hand.name().to_string(),
                    tdpa_port: c.network.tdpa_port.name().to_string(),
                    figures: ChannelFigures::compute(&trace, &wall),
                });
            }
        }
    }
    Ok(rows)
}
