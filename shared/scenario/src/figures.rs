//! Force-tracking figures of a run, computed the same way from an offline
//! trace and from a logged multi-process run so the two can be compared.
//!
//! Forces are reported along the push direction into the wall (the paper's
//! Fig. 6 plots them "in the negative x-direction"), positive when pushing.

use crate::experiment::TraceSample;
use mbfc_config::Config;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Where the wall is: contact is geometric (the encoders are exact, the force
/// sensor is late and noisy), so impacts and contact breaks are found from
/// the end-effector position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallGeometry {
    pub point: Vector2<f64>,
    /// Out of the wall, into free space.
    pub normal: Vector2<f64>,
}

impl WallGeometry {
    pub fn from_config(c: &Config) -> Self {
        WallGeometry {
            point: Vector2::from(c.wall.point),
            normal: Vector2::from(c.wall.normal),
        }
    }

    fn in_contact(&self, x: &[f64; 2]) -> bool {
        (self.point - Vector2::from(*x)).dot(&self.normal) > 0.0
    }

    /// Component of a force along the push direction (into the wall).
    fn along_push(&self, f: &[f64; 2]) -> f64 {
        -Vector2::from(*f).dot(&self.normal)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingFigures {
    pub controller: String,
    /// First contact with the wall (NaN if never).
    pub impact_time_s: f64,
    /// Peak measured force within 0.3 s of impact.
    pub impact_peak_n: f64,
    /// Means over the last 2 s of the run.
    pub fd_steady_n: f64,
    pub fe_steady_n: f64,
    /// 100 · (Fe − Fd) / Fd over the last 2 s (of the means).
    pub steady_error_pct: f64,
    /// Times contact opened later than 1 s after impact.
    pub contact_breaks_after_1s: u32,
    /// Mean |Fd| over the 0.3 s before impact.
    pub fd_free_motion_n: f64,
    /// Peak |Fd| before impact.
    pub fd_peak_accel_n: f64,
    /// Minimum of the energy audit D(t) (NaN where no audit exists).
    pub energy_min_j: f64,
    /// Push only: |y| deviation from the start at impact, and the speed then.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub y_deviation_mm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub impact_speed_mps: Option<f64>,
}

fn mean(it: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

fn max(it: impl Iterator<Item = f64>) -> f64 {
    it.fold(f64::NAN, f64::max)
}

/// Times contact opened later than `after_s` after the impact at `impact_time_s`.
pub fn contact_breaks_after(
    samples: &[TraceSample],
    wall: &WallGeometry,
    impact_time_s: f64,
    after_s: f64,
) -> u32 {
    let mut breaks = 0;
    let mut was_in = false;
    for s in samples.iter().filter(|s| s.t >= impact_time_s) {
        let now_in = wall.in_contact(&s.x);
        if was_in && !now_in && s.t > impact_time_s + after_s {
            breaks += 1;
        }
        was_in = now_in;
    }
    breaks
}

impl TrackingFigures {
    pub fn compute(
        controller: &str,
        samples: &[TraceSample],
        wall: &WallGeometry,
        energy_min_j: Option<f64>,
    ) -> Self {
        let t_end = samples.last().map_or(0.0, |s| s.t);
        let impact = samples.iter().position(|s| wall.in_contact(&s.x));
        let impact_time_s = impact.map_or(f64::NAN, |i| samples[i].t);
        let fd = |s: &TraceSample| wall.along_push(&s.fd);
        let fe = |s: &TraceSample| wall.along_push(&s.fe);

        let impact_peak_n = max(samples
            .iter()
            .filter(|s| s.t >= impact_time_s && s.t < impact_time_s + 0.3)
            .map(fe));
        let steady = || samples.iter().filter(|s| s.t > t_end - 2.0);
        let fd_steady_n = mean(steady().map(fd));
        let fe_steady_n = mean(steady().map(fe));
        let steady_error_pct = 100.0 * (fe_steady_n - fd_steady_n) / fd_steady_n;

        let contact_breaks_after_1s = contact_breaks_after(samples, wall, impact_time_s, 1.0);

        let before = impact.map_or(samples, |i| &samples[..i]);
        let fd_free_motion_n = mean(
            before
                .iter()
                .filter(|s| s.t >= impact_time_s - 0.3)
                .map(|s| fd(s).abs()),
        );
        let fd_peak_accel_n = max(before.iter().map(|s| fd(s).abs()));

        TrackingFigures {
            controller: controller.to_string(),
            impact_time_s,
            impact_peak_n,
            fd_steady_n,
            fe_steady_n,
            steady_error_pct,
            contact_breaks_after_1s,
            fd_free_motion_n,
            fd_peak_accel_n,
            energy_min_j: energy_min_j.unwrap_or(f64::NAN),
            y_deviation_mm: None,
            impact_speed_mps: None,
        }
    }

    /// Add the push figures: the path's sideways deviation and the speed at impact.
    pub fn with_push(mut self, samples: &[TraceSample], wall: &WallGeometry) -> Self {
        let Some(first) = samples.first() else {
            return self;
        };
        let end = samples
            .iter()
            .position(|s| wall.in_contact(&s.x))
            .unwrap_or(samples.len() - 1);
        // Sideways: perpendicular to the wall normal.
        let side = Vector2::new(-wall.normal.y, wall.normal.x);
        let at_impact = &samples[end];
        let dev = (Vector2::from(at_impact.x) - Vector2::from(first.x)).dot(&side);
        self.y_deviation_mm = Some(dev.abs() * 1000.0);
        self.impact_speed_mps = Some(Vector2::from(at_impact.xd).norm());
        self
    }
}

/// The figures of a run across a network: stability, force tracking, the
/// channel's energy and the drift (telerobotic runs; NaN where the trace has
/// no channel samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelFigures {
    #[serde(flatten)]
    pub tracking: TrackingFigures,
    /// Peak measured force into the wall over the whole run.
    pub peak_fe_n: f64,
    pub contact_breaks_after_2s: u32,
    /// Standard deviation of the measured force over the last 2 s.
    pub fe_std_last_2s_n: f64,
    /// Peak force the channel applied to the operator's hand.
    pub hand_force_peak_n: f64,
    /// Peak force on the hand over the last 2 s (a diverging hand shows here).
    pub hand_force_peak_last_2s_n: f64,
    /// The smallest observer margin W at either port (J): ≥ 0 while the
    /// channel has delivered no more than it was given.
    pub channel_margin_min_j: f64,
    /// The largest `E_out − E_in,peer − E_diss` at either port and any sample (J).
    pub channel_excess_max_j: f64,
    /// Energy the passivity controllers dissipated by the end (J).
    pub dissipated_master_j: f64,
    pub dissipated_slave_j: f64,
    /// Distance of the coupling's command from the newest remote position
    /// received, at the end and at most (mm).
    pub drift_end_mm: f64,
    pub drift_max_mm: f64,
}

impl ChannelFigures {
    pub fn compute(trace: &crate::Trace, wall: &WallGeometry) -> Self {
        let samples = &trace.samples;
        let tracking = trace.figures(wall);
        let t_end = samples.last().map_or(0.0, |s| s.t);
        let fe = |s: &TraceSample| wall.along_push(&s.fe);
        let last: Vec<f64> = samples
            .iter()
            .filter(|s| s.t > t_end - 2.0)
            .map(fe)
            .collect();
        let fe_mean = mean(last.iter().copied());
        let fe_std_last_2s_n = mean(last.iter().map(|v| (v - fe_mean).powi(2))).sqrt();
        let channel = &trace.channel;
        let norm = |f: &[f64; 2]| Vector2::from(*f).norm();
        let hand_last = samples
            .iter()
            .zip(channel)
            .filter(|(s, _)| s.t > t_end - 2.0)
            .map(|(_, c)| norm(&c.hand_force));
        let excess = |e: &mbfc_control::PortEnergy| e.e_out - e.peer_e_in - e.e_diss;
        let end = channel.last();
        ChannelFigures {
            peak_fe_n: max(samples.iter().map(fe)),
            contact_breaks_after_2s: contact_breaks_after(
                samples,
                wall,
                tracking.impact_time_s,
                2.0,
            ),
            fe_std_last_2s_n,
            hand_force_peak_n: max(channel.iter().map(|c| norm(&c.hand_force))),
            hand_force_peak_last_2s_n: max(hand_last),
            channel_margin_min_j: channel
                .iter()
                .map(|c| c.master.margin().min(c.slave.margin()))
                .fold(f64::NAN, f64::min),
            channel_excess_max_j: max(channel
                .iter()
                .map(|c| excess(&c.master).max(excess(&c.slave)))),
            dissipated_master_j: end.map_or(f64::NAN, |c| c.master.e_diss),
            dissipated_slave_j: end.map_or(f64::NAN, |c| c.slave.e_diss),
            drift_end_mm: end.map_or(f64::NAN, |c| c.drift_mm),
            drift_max_mm: max(channel.iter().map(|c| c.drift_mm)),
            tracking,
        }
    }
}
