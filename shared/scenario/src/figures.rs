//! Force-tracking figures of a run, computed the same way from an offline
//! trace and from a live multi-process run so the two can be compared.
//!
//! One definition: [`TrackingAccumulator`] takes the samples one at a time
//! and keeps only bounded windows (the last 2 s for the steady figures, the
//! 0.3 s before the impact for the free-motion force), so `mbfc run` can
//! compute the figures of an hours-long run as it goes.
//! [`TrackingFigures::compute`] feeds it a whole trace.
//!
//! Forces are reported along the push direction into the wall (the paper's
//! Fig. 6 plots them "in the negative x-direction"), positive when pushing:
//! along the wall's normal, a plane anywhere in the base frame's x, y, z.
//! Samples are 3-D (z = 0 for a planar task, where every added term is an
//! exact zero: the planar figures are those of the 2-D definitions, bit for
//! bit).
//! A figure that does not exist for a run (no impact, no energy audit) is
//! `None`, never NaN.

use crate::experiment::TraceSample;
use mbfc_config::Config;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Where the wall is: a plane through `point` with unit `normal`, in the
/// base frame. Contact is geometric (the encoders are exact, the force
/// sensor is late and noisy), so impacts and contact breaks are found from
/// the end-effector position, along the normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallGeometry {
    /// A point of the surface.
    pub point: Vector3<f64>,
    /// Out of the wall, into free space.
    pub normal: Vector3<f64>,
}

impl WallGeometry {
    /// The configuration's wall (`wall.point`, `wall.normal`: unit at load).
    pub fn from_config(c: &Config) -> Self {
        WallGeometry {
            point: Vector3::from(c.wall.point),
            normal: Vector3::from(c.wall.normal),
        }
    }

    /// Whether `x` is inside the wall.
    pub fn in_contact(&self, x: &[f64; 3]) -> bool {
        (self.point - Vector3::from(*x)).dot(&self.normal) > 0.0
    }

    /// Component of a force along the push direction (into the wall).
    pub fn along_push(&self, f: &[f64; 3]) -> f64 {
        -Vector3::from(*f).dot(&self.normal)
    }

    /// The part of a displacement along the wall (perpendicular to its
    /// normal), m.
    pub fn sideways(&self, dx: &[f64; 3]) -> f64 {
        let dx = Vector3::from(*dx);
        (dx - self.normal * dx.dot(&self.normal)).norm()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
/// The figures of one run that tracks a force against the wall: impact, steady force, contact, free motion, energy.
pub struct TrackingFigures {
    /// The controller's name.
    pub controller: String,
    /// First contact with the wall (none: the run never reached it).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub impact_time_s: Option<f64>,
    /// Peak measured force within 0.3 s of impact.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub impact_peak_n: Option<f64>,
    /// Means over the last 2 s of the run.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub fd_steady_n: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    /// Mean measured force along the push over the last 2 s, N.
    pub fe_steady_n: Option<f64>,
    /// 100 · (Fe − Fd) / Fd over the last 2 s (of the means; none when Fd is zero).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub steady_error_pct: Option<f64>,
    /// Times contact opened later than 1 s after impact.
    pub contact_breaks_after_1s: u32,
    /// Mean |Fd| over the 0.3 s before impact.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub fd_free_motion_n: Option<f64>,
    /// Peak |Fd| before impact.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub fd_peak_accel_n: Option<f64>,
    /// Minimum of the energy audit D(t) (none where no audit exists: the
    /// CAN drives report no plant energy).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub energy_min_j: Option<f64>,
    /// Push only: |y| deviation from the start at impact, and the speed then.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub y_deviation_mm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    /// Push only: the speed at impact, m/s.
    pub impact_speed_mps: Option<f64>,
}

/// The steady figures' window, s before the last sample.
pub const STEADY_WINDOW_S: f64 = 2.0;
/// The impact peak's window after the impact, s.
pub const IMPACT_WINDOW_S: f64 = 0.3;
/// The free-motion window before the impact, s.
pub const FREE_WINDOW_S: f64 = 0.3;
/// Contact breaks count from this long after the impact, s.
pub const BREAKS_AFTER_S: f64 = 1.0;
/// The most samples a window keeps, whatever the sample rate: 65 s of
/// samples at 1 kHz, far more than the 2 s the widest window needs at the
/// servo's rates; a faster trace drops its oldest samples beyond this.
pub const MAX_WINDOW_SAMPLES: usize = 1 << 16;

fn mean(it: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64).filter(|v| v.is_finite())
}

fn max_of(acc: Option<f64>, v: f64) -> Option<f64> {
    if v.is_nan() {
        return acc;
    }
    Some(acc.map_or(v, |a| a.max(v)))
}

fn push_bounded<T>(window: &mut VecDeque<T>, v: T) {
    if window.len() == MAX_WINDOW_SAMPLES {
        window.pop_front();
    }
    window.push_back(v);
}

/// The figures of a trace, one sample at a time, in bounded memory.
#[derive(Debug, Clone)]
pub struct TrackingAccumulator {
    wall: WallGeometry,
    samples: u64,
    first_x: Option<[f64; 3]>,
    last: Option<TraceSample>,
    /// The first sample in contact.
    impact: Option<TraceSample>,
    impact_peak_n: Option<f64>,
    fd_free_motion_n: Option<f64>,
    fd_peak_accel_n: Option<f64>,
    contact_breaks_after_1s: u32,
    was_in_contact: bool,
    energy_min_j: Option<f64>,
    /// (t, Fd, Fe) along the push, of the last [`STEADY_WINDOW_S`].
    steady: VecDeque<(f64, f64, f64)>,
    /// (t, |Fd|) of the last [`FREE_WINDOW_S`] before the impact (emptied at it).
    free: VecDeque<(f64, f64)>,
}

impl TrackingAccumulator {
    /// An accumulator for a run against `wall`, before any sample.
    pub fn new(wall: WallGeometry) -> Self {
        TrackingAccumulator {
            wall,
            samples: 0,
            first_x: None,
            last: None,
            impact: None,
            impact_peak_n: None,
            fd_free_motion_n: None,
            fd_peak_accel_n: None,
            contact_breaks_after_1s: 0,
            was_in_contact: false,
            energy_min_j: None,
            steady: VecDeque::new(),
            free: VecDeque::new(),
        }
    }

    /// Samples taken so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The newest sample.
    pub fn last(&self) -> Option<&TraceSample> {
        self.last.as_ref()
    }

    /// Take the next sample (times increasing).
    pub fn push(&mut self, s: &TraceSample) {
        let wall = self.wall;
        let fd = wall.along_push(&s.fd);
        let fe = wall.along_push(&s.fe);
        let in_contact = wall.in_contact(&s.x);
        self.samples += 1;
        self.first_x.get_or_insert(s.x);
        self.last = Some(*s);
        if s.energy_j.is_finite() {
            self.energy_min_j = Some(self.energy_min_j.map_or(s.energy_j, |e| e.min(s.energy_j)));
        }
        while self
            .steady
            .front()
            .is_some_and(|(t, _, _)| *t <= s.t - STEADY_WINDOW_S)
        {
            self.steady.pop_front();
        }
        push_bounded(&mut self.steady, (s.t, fd, fe));

        if self.impact.is_none() && in_contact {
            self.impact = Some(*s);
            while self
                .free
                .front()
                .is_some_and(|(t, _)| *t < s.t - FREE_WINDOW_S)
            {
                self.free.pop_front();
            }
            self.fd_free_motion_n = mean(self.free.iter().map(|(_, f)| *f));
            self.free = VecDeque::new();
        }
        match self.impact {
            None => {
                self.fd_peak_accel_n = max_of(self.fd_peak_accel_n, fd.abs());
                // Older than the window before any later impact: never needed.
                while self
                    .free
                    .front()
                    .is_some_and(|(t, _)| *t < s.t - FREE_WINDOW_S)
                {
                    self.free.pop_front();
                }
                push_bounded(&mut self.free, (s.t, fd.abs()));
            }
            Some(impact) => {
                if s.t < impact.t + IMPACT_WINDOW_S {
                    self.impact_peak_n = max_of(self.impact_peak_n, fe);
                }
                if self.was_in_contact && !in_contact && s.t > impact.t + BREAKS_AFTER_S {
                    self.contact_breaks_after_1s += 1;
                }
                self.was_in_contact = in_contact;
            }
        }
    }

    /// The figures of the samples so far.
    pub fn figures(&self, controller: &str) -> TrackingFigures {
        let fd_steady_n = mean(self.steady.iter().map(|(_, fd, _)| *fd));
        let fe_steady_n = mean(self.steady.iter().map(|(_, _, fe)| *fe));
        let steady_error_pct = match (fd_steady_n, fe_steady_n) {
            (Some(fd), Some(fe)) => Some(100.0 * (fe - fd) / fd).filter(|v| v.is_finite()),
            _ => None,
        };
        TrackingFigures {
            controller: controller.to_string(),
            impact_time_s: self.impact.map(|s| s.t),
            impact_peak_n: self.impact_peak_n,
            fd_steady_n,
            fe_steady_n,
            steady_error_pct,
            contact_breaks_after_1s: self.contact_breaks_after_1s,
            fd_free_motion_n: self.fd_free_motion_n,
            fd_peak_accel_n: self.fd_peak_accel_n,
            energy_min_j: self.energy_min_j,
            y_deviation_mm: None,
            impact_speed_mps: None,
        }
    }

    /// The push figures (the path's sideways deviation and the speed, at
    /// impact or at the last sample) added to `f`.
    pub fn with_push(&self, mut f: TrackingFigures) -> TrackingFigures {
        let (Some(first), Some(end)) = (self.first_x, self.impact.or(self.last)) else {
            return f;
        };
        // Sideways: perpendicular to the wall normal.
        let dx: [f64; 3] = std::array::from_fn(|i| end.x[i] - first[i]);
        f.y_deviation_mm = Some(self.wall.sideways(&dx) * 1000.0);
        f.impact_speed_mps = Some(Vector3::from(end.xd).norm());
        f
    }
}

/// A figure for a table or a summary line: `decimals` fixed decimals, or
/// "—" when it does not exist.
pub fn fixed(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "—".to_string(), |v| format!("{v:.decimals$}"))
}

/// As [`fixed`], in scientific notation with two decimals.
pub fn sci(v: Option<f64>) -> String {
    v.map_or_else(|| "—".to_string(), |v| format!("{v:.2e}"))
}

/// The mean, NaN for none (the channel figures are NaN where a trace has no
/// channel samples).
fn nan_mean(it: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

fn nan_max(it: impl Iterator<Item = f64>) -> f64 {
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
    /// The figures of a whole trace. `energy_min_j` overrides the minimum of
    /// the samples' audit (the offline plant tracks it between samples too).
    pub fn compute(
        controller: &str,
        samples: &[TraceSample],
        wall: &WallGeometry,
        energy_min_j: Option<f64>,
    ) -> Self {
        let mut acc = TrackingAccumulator::new(*wall);
        for s in samples {
            acc.push(s);
        }
        let mut f = acc.figures(controller);
        if let Some(e) = energy_min_j.filter(|e| e.is_finite()) {
            f.energy_min_j = Some(e);
        }
        f
    }

    /// Add the push figures: the path's sideways deviation and the speed at impact.
    pub fn with_push(self, samples: &[TraceSample], wall: &WallGeometry) -> Self {
        let mut acc = TrackingAccumulator::new(*wall);
        for s in samples {
            acc.push(s);
        }
        acc.with_push(self)
    }

    /// Every figure that exists, by name (for checks that none is NaN).
    pub fn values(&self) -> Vec<(&'static str, f64)> {
        [
            ("impact_time_s", self.impact_time_s),
            ("impact_peak_n", self.impact_peak_n),
            ("fd_steady_n", self.fd_steady_n),
            ("fe_steady_n", self.fe_steady_n),
            ("steady_error_pct", self.steady_error_pct),
            (
                "contact_breaks_after_1s",
                Some(f64::from(self.contact_breaks_after_1s)),
            ),
            ("fd_free_motion_n", self.fd_free_motion_n),
            ("fd_peak_accel_n", self.fd_peak_accel_n),
            ("energy_min_j", self.energy_min_j),
            ("y_deviation_mm", self.y_deviation_mm),
            ("impact_speed_mps", self.impact_speed_mps),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k, v)))
        .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{run_push, run_telerobotic};
    use mbfc_config::ControllerKind;

    /// The figures as first defined, over the whole trace in memory: the
    /// oracle the bounded accumulator must agree with bit for bit.
    fn batch(samples: &[TraceSample], wall: &WallGeometry) -> TrackingFigures {
        let nan_mean = |it: &mut dyn Iterator<Item = f64>| {
            let (sum, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
            if n == 0 { f64::NAN } else { sum / n as f64 }
        };
        let nan_max = |it: &mut dyn Iterator<Item = f64>| it.fold(f64::NAN, f64::max);
        let t_end = samples.last().map_or(0.0, |s| s.t);
        let impact = samples.iter().position(|s| wall.in_contact(&s.x));
        let impact_time_s = impact.map_or(f64::NAN, |i| samples[i].t);
        let fd = |s: &TraceSample| wall.along_push(&s.fd);
        let fe = |s: &TraceSample| wall.along_push(&s.fe);
        let impact_peak_n = nan_max(
            &mut samples
                .iter()
                .filter(|s| s.t >= impact_time_s && s.t < impact_time_s + 0.3)
                .map(fe),
        );
        let fd_steady_n = nan_mean(&mut samples.iter().filter(|s| s.t > t_end - 2.0).map(fd));
        let fe_steady_n = nan_mean(&mut samples.iter().filter(|s| s.t > t_end - 2.0).map(fe));
        let mut breaks = 0;
        let mut was_in = false;
        for s in samples.iter().filter(|s| s.t >= impact_time_s) {
            let now_in = wall.in_contact(&s.x);
            if was_in && !now_in && s.t > impact_time_s + 1.0 {
                breaks += 1;
            }
            was_in = now_in;
        }
        let before = impact.map_or(samples, |i| &samples[..i]);
        let free = nan_mean(
            &mut before
                .iter()
                .filter(|s| s.t >= impact_time_s - 0.3)
                .map(|s| fd(s).abs()),
        );
        let accel = nan_max(&mut before.iter().map(|s| fd(s).abs()));
        let some = |v: f64| Some(v).filter(|v| v.is_finite());
        TrackingFigures {
            controller: String::new(),
            impact_time_s: some(impact_time_s),
            impact_peak_n: some(impact_peak_n),
            fd_steady_n: some(fd_steady_n),
            fe_steady_n: some(fe_steady_n),
            steady_error_pct: some(100.0 * (fe_steady_n - fd_steady_n) / fd_steady_n),
            contact_breaks_after_1s: breaks,
            fd_free_motion_n: some(free),
            fd_peak_accel_n: some(accel),
            energy_min_j: None,
            y_deviation_mm: None,
            impact_speed_mps: None,
        }
    }

    #[test]
    fn the_bounded_accumulator_gives_the_figures_of_the_whole_trace() {
        let c = Config::default();
        let wall = WallGeometry::from_config(&c);
        for k in ControllerKind::ALL {
            for trace in [run_telerobotic(&c, k).unwrap(), run_push(&c, k).unwrap()] {
                let want = batch(&trace.samples, &wall);
                let got = TrackingFigures::compute("", &trace.samples, &wall, None);
                assert_eq!(
                    TrackingFigures {
                        energy_min_j: None,
                        ..got.clone()
                    },
                    want,
                    "{k:?}"
                );
                assert!(got.impact_time_s.is_some(), "{k:?} never reached the wall");
                // Its windows stay small: 2 s and 0.3 s of 1 ms samples.
                let mut acc = TrackingAccumulator::new(wall);
                for s in &trace.samples {
                    acc.push(s);
                    assert!(acc.steady.len() <= 2001 && acc.free.len() <= 301);
                }
            }
        }
    }

    #[test]
    fn figures_that_do_not_exist_are_none_not_nan() {
        let wall = WallGeometry::from_config(&Config::default());
        // At rest in free space, no audit (as over CAN): no impact, no
        // energy, zero Fd (no steady error), but the free-space figures.
        let samples: Vec<TraceSample> = (0..500)
            .map(|i| TraceSample {
                t: i as f64 * 1e-3,
                x: [0.25, 0.4, 0.0],
                energy_j: f64::NAN,
                port_work_j: f64::NAN,
                ..TraceSample::default()
            })
            .collect();
        let f = TrackingFigures::compute("matched", &samples, &wall, None);
        assert_eq!(f.impact_time_s, None);
        assert_eq!(f.impact_peak_n, None);
        assert_eq!(f.energy_min_j, None);
        assert_eq!(f.steady_error_pct, None);
        assert_eq!(f.fd_free_motion_n, None);
        assert_eq!(f.fd_steady_n, Some(0.0));
        assert!(f.values().iter().all(|(_, v)| v.is_finite()), "{f:?}");
        let json = serde_json::to_string(&f).unwrap();
        assert!(!json.contains("null") && !json.contains("impact"), "{json}");
        let empty = TrackingFigures::compute("matched", &[], &wall, None);
        assert!(empty.values().len() == 1, "{empty:?}");
    }

    #[test]
    fn a_long_trace_keeps_bounded_windows() {
        let wall = WallGeometry::from_config(&Config::default());
        let mut acc = TrackingAccumulator::new(wall);
        // An hour at 1 kHz in free space, then ten times faster: the
        // windows follow time, then the cap.
        for i in 0..3_600_000u64 {
            acc.push(&TraceSample {
                t: i as f64 * 1e-3,
                x: [0.25, 0.4, 0.0],
                fd: [-1.0, 0.0, 0.0],
                ..TraceSample::default()
            });
        }
        assert!(acc.steady.len() <= 2001 && acc.free.len() <= 301);
        for i in 0..1_000_000u64 {
            acc.push(&TraceSample {
                t: 3600.0 + i as f64 * 1e-6,
                x: [0.25, 0.4, 0.0],
                ..TraceSample::default()
            });
        }
        assert!(acc.steady.len() <= MAX_WINDOW_SAMPLES && acc.free.len() <= MAX_WINDOW_SAMPLES);
        assert_eq!(acc.samples(), 4_600_000);
    }
}

/// The figures of a run across a network: stability, force tracking, the
/// channel's energy and the drift (telerobotic runs; NaN where the trace has
/// no channel samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelFigures {
    #[serde(flatten)]
    /// The force-tracking figures of the same run.
    pub tracking: TrackingFigures,
    /// Peak measured force into the wall over the whole run.
    pub peak_fe_n: f64,
    /// Times contact opened later than 2 s after impact.
    pub contact_breaks_after_2s: u32,
    /// Standard deviation of the measured force over the last 2 s.
    pub fe_std_last_2s_n: f64,
    /// Peak force the channel applied to the operator's hand.
    pub hand_force_peak_n: f64,
    /// Peak force on the hand over the last 2 s (a diverging hand shows here).
    pub hand_force_peak_last_2s_n: f64,
    /// Standard deviation of the force on the hand over the last 2 s: what
    /// an operator feels as buzz while the slave holds still.
    pub hand_force_std_last_2s_n: f64,
    /// The smallest observer margin W at either port (J): ≥ 0 while the
    /// channel has delivered no more than it was given.
    pub channel_margin_min_j: f64,
    /// The largest `E_out − E_in,peer − E_diss` at either port and any sample (J).
    pub channel_excess_max_j: f64,
    /// Energy the passivity controllers dissipated by the end (J).
    pub dissipated_master_j: f64,
    /// Energy the slave site's passivity controller dissipated by the end (J).
    pub dissipated_slave_j: f64,
    /// Distance of the coupling's command from the newest remote position
    /// received, at the end and at most (mm).
    pub drift_end_mm: f64,
    /// The drift at most (mm).
    pub drift_max_mm: f64,
    /// A redundant arm: the largest joint speed the tool does not see,
    /// ‖q̇ − J⁺J q̇‖, over the run (rad/s; none for N ≤ D).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub null_space_speed_peak_rad_s: Option<f64>,
}

impl ChannelFigures {
    /// The figures of a recorded run against `wall`.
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
        let std = |values: &[f64]| {
            let mean = nan_mean(values.iter().copied());
            nan_mean(values.iter().map(|v| (v - mean).powi(2))).sqrt()
        };
        let fe_std_last_2s_n = std(&last);
        let channel = &trace.channel;
        let norm = |f: &[f64; 3]| Vector3::from(*f).norm();
        let hand_last: Vec<f64> = samples
            .iter()
            .zip(channel)
            .filter(|(s, _)| s.t > t_end - 2.0)
            .map(|(_, c)| norm(&c.hand_force))
            .collect();
        let hand_force_std_last_2s_n = std(&hand_last);
        let excess = |e: &mbfc_control::PortEnergy| e.e_out - e.peer_e_in - e.e_diss;
        let end = channel.last();
        ChannelFigures {
            peak_fe_n: nan_max(samples.iter().map(fe)),
            contact_breaks_after_2s: contact_breaks_after(
                samples,
                wall,
                tracking.impact_time_s.unwrap_or(f64::NAN),
                2.0,
            ),
            fe_std_last_2s_n,
            hand_force_peak_n: nan_max(channel.iter().map(|c| norm(&c.hand_force))),
            hand_force_peak_last_2s_n: nan_max(hand_last.iter().copied()),
            hand_force_std_last_2s_n,
            channel_margin_min_j: channel
                .iter()
                .map(|c| c.master.margin().min(c.slave.margin()))
                .fold(f64::NAN, f64::min),
            channel_excess_max_j: nan_max(
                channel
                    .iter()
                    .map(|c| excess(&c.master).max(excess(&c.slave))),
            ),
            dissipated_master_j: end.map_or(f64::NAN, |c| c.master.e_diss),
            dissipated_slave_j: end.map_or(f64::NAN, |c| c.slave.e_diss),
            drift_end_mm: end.map_or(f64::NAN, |c| c.drift_mm),
            drift_max_mm: nan_max(channel.iter().map(|c| c.drift_mm)),
            null_space_speed_peak_rad_s: trace
                .null_space_speed_peak(f64::NEG_INFINITY, f64::INFINITY),
            tracking,
        }
    }
}

/// One port of the channel as a message reports it (J).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PortReport {
    /// Input energy of the port so far.
    pub e_in: f64,
    /// Output energy of the port so far (before its damper).
    pub e_out: f64,
    /// Energy the port's damper dissipated so far.
    pub e_diss: f64,
    /// The peer port's input energy as received.
    pub peer_e_in: f64,
}

impl PortReport {
    /// `E_out − E_in,peer − E_diss`: > 0 when the port delivered more than
    /// the peer put in and it dissipated.
    pub fn excess(&self) -> f64 {
        self.e_out - self.peer_e_in - self.e_diss
    }
}

/// The channel's figures of a run across two sites ([`ChannelAccumulator`]);
/// `None` where the run gave no sample for one.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct OnlineChannelFigures {
    /// Peak measured force into the wall over the whole run.
    pub peak_fe_n: Option<f64>,
    /// Times contact opened later than 2 s after impact.
    pub contact_breaks_after_2s: u32,
    /// Standard deviation of the measured force over the last 2 s.
    pub fe_std_last_2s_n: Option<f64>,
    /// Peak force on the operator's hand, over the run and over the last 2 s.
    pub hand_force_peak_n: Option<f64>,
    /// Peak force on the operator's hand over the last 2 s.
    pub hand_force_peak_last_2s_n: Option<f64>,
    /// Standard deviation of the force on the hand over the last 2 s.
    #[serde(default)]
    pub hand_force_std_last_2s_n: Option<f64>,
    /// The largest `E_out − E_in,peer − E_diss` of each site's port at any
    /// sample received (J): ≤ 0 while the channel is passive.
    pub excess_max_master_j: Option<f64>,
    /// The slave site's port.
    pub excess_max_slave_j: Option<f64>,
    /// Energy each site's passivity controller dissipated by the end (J).
    pub dissipated_master_j: Option<f64>,
    /// The slave site's.
    pub dissipated_slave_j: Option<f64>,
    /// Distance of the servo's coupling command from the master's newest
    /// position it received, at the end and at most (mm).
    pub drift_end_mm: Option<f64>,
    /// The drift at most (mm).
    pub drift_max_mm: Option<f64>,
}

impl OnlineChannelFigures {
    /// Every figure that exists, by name (for checks that none is NaN).
    pub fn values(&self) -> Vec<(&'static str, f64)> {
        [
            ("peak_fe_n", self.peak_fe_n),
            (
                "contact_breaks_after_2s",
                Some(f64::from(self.contact_breaks_after_2s)),
            ),
            ("fe_std_last_2s_n", self.fe_std_last_2s_n),
            ("hand_force_peak_n", self.hand_force_peak_n),
            ("hand_force_peak_last_2s_n", self.hand_force_peak_last_2s_n),
            ("hand_force_std_last_2s_n", self.hand_force_std_last_2s_n),
            ("excess_max_master_j", self.excess_max_master_j),
            ("excess_max_slave_j", self.excess_max_slave_j),
            ("dissipated_master_j", self.dissipated_master_j),
            ("dissipated_slave_j", self.dissipated_slave_j),
            ("drift_end_mm", self.drift_end_mm),
            ("drift_max_mm", self.drift_max_mm),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k, v)))
        .collect()
    }
}

/// The channel's figures of a two-site run, one message at a time and in
/// bounded memory, at the robot's site: the servo's states (Fe, its port,
/// the coupling command) and the master's commands as they arrived there
/// (its port, the hand force). Times are the robot site's clock, s.
#[derive(Debug, Clone)]
pub struct ChannelAccumulator {
    wall: WallGeometry,
    peak_fe: Option<f64>,
    impact_t: Option<f64>,
    was_in_contact: bool,
    breaks_after_2s: u32,
    /// (t, Fe along the push) and (t, |hand force|) of the last [`STEADY_WINDOW_S`].
    fe_last: VecDeque<(f64, f64)>,
    hand_last: VecDeque<(f64, f64)>,
    hand_peak: Option<f64>,
    excess_master: Option<f64>,
    excess_slave: Option<f64>,
    master: Option<PortReport>,
    slave: Option<PortReport>,
    drift_end_mm: Option<f64>,
    drift_max_mm: Option<f64>,
}

fn trim_before<T>(window: &mut VecDeque<(f64, T)>, t: f64) {
    while window
        .front()
        .is_some_and(|(s, _)| *s <= t - STEADY_WINDOW_S)
    {
        window.pop_front();
    }
}

impl ChannelAccumulator {
    /// An accumulator for a run against `wall`, before any sample.
    pub fn new(wall: WallGeometry) -> Self {
        ChannelAccumulator {
            wall,
            peak_fe: None,
            impact_t: None,
            was_in_contact: false,
            breaks_after_2s: 0,
            fe_last: VecDeque::new(),
            hand_last: VecDeque::new(),
            hand_peak: None,
            excess_master: None,
            excess_slave: None,
            master: None,
            slave: None,
            drift_end_mm: None,
            drift_max_mm: None,
        }
    }

    /// A state of the servo while enabled: `drift_m` is the coupling
    /// command's distance from the master's newest position when it was
    /// stepped this cycle (`None` while the master's commands are stale).
    pub fn push_state(
        &mut self,
        t: f64,
        x: &[f64; 3],
        fe: &[f64; 3],
        port: PortReport,
        drift_m: Option<f64>,
    ) {
        let fe = self.wall.along_push(fe);
        self.peak_fe = max_of(self.peak_fe, fe);
        let in_contact = self.wall.in_contact(x);
        if self.impact_t.is_none() && in_contact {
            self.impact_t = Some(t);
        }
        if let Some(impact) = self.impact_t {
            if self.was_in_contact && !in_contact && t > impact + 2.0 {
                self.breaks_after_2s += 1;
            }
            self.was_in_contact = in_contact;
        }
        trim_before(&mut self.fe_last, t);
        push_bounded(&mut self.fe_last, (t, fe));
        self.excess_slave = max_of(self.excess_slave, port.excess());
        self.slave = Some(port);
        if let Some(d) = drift_m.map(|m| m * 1e3) {
            self.drift_end_mm = Some(d);
            self.drift_max_mm = max_of(self.drift_max_mm, d);
        }
    }

    /// A command of the master as it arrived: the force on the hand and its port.
    pub fn push_command(&mut self, t: f64, hand: &[f64; 3], port: PortReport) {
        let f = Vector3::from(*hand).norm();
        self.hand_peak = max_of(self.hand_peak, f);
        trim_before(&mut self.hand_last, t);
        push_bounded(&mut self.hand_last, (t, f));
        self.excess_master = max_of(self.excess_master, port.excess());
        self.master = Some(port);
    }

    /// The figures of the samples so far.
    pub fn figures(&self) -> OnlineChannelFigures {
        let std = |window: &VecDeque<(f64, f64)>| {
            mean(window.iter().map(|(_, f)| *f))
                .and_then(|m| mean(window.iter().map(|(_, f)| (f - m).powi(2))).map(f64::sqrt))
        };
        OnlineChannelFigures {
            peak_fe_n: self.peak_fe,
            contact_breaks_after_2s: self.breaks_after_2s,
            fe_std_last_2s_n: std(&self.fe_last),
            hand_force_peak_n: self.hand_peak,
            hand_force_peak_last_2s_n: self
                .hand_last
                .iter()
                .fold(None, |acc, (_, f)| max_of(acc, *f)),
            hand_force_std_last_2s_n: std(&self.hand_last),
            excess_max_master_j: self.excess_master,
            excess_max_slave_j: self.excess_slave,
            dissipated_master_j: self.master.map(|p| p.e_diss),
            dissipated_slave_j: self.slave.map(|p| p.e_diss),
            drift_end_mm: self.drift_end_mm,
            drift_max_mm: self.drift_max_mm,
        }
    }
}

#[cfg(test)]
mod channel_tests {
    use super::*;

    fn wall() -> WallGeometry {
        WallGeometry {
            point: Vector3::new(0.1, 0.0, 0.0),
            normal: Vector3::new(1.0, 0.0, 0.0),
        }
    }

    #[test]
    fn channel_figures_stream_over_the_last_two_seconds_and_the_whole_run() {
        let mut acc = ChannelAccumulator::new(wall());
        assert_eq!(acc.figures().fe_std_last_2s_n, None);
        let port = |out: f64| PortReport {
            e_in: 0.0,
            e_out: out,
            e_diss: 0.5 * out,
            peer_e_in: 0.25 * out,
        };
        // 10 s at 1 kHz: in contact from 1 s; Fe alternates ±1 N around 5 N
        // in the last 2 s only; one contact break at 3.2 s, one at 0.5 s after
        // impact (not counted).
        for k in 0..10_000u64 {
            let t = k as f64 * 1e-3;
            let in_contact = t >= 1.0 && !(1.5..1.6).contains(&t) && !(3.2..3.3).contains(&t);
            let x = if in_contact {
                [0.09, 0.4, 0.0]
            } else {
                [0.12, 0.4, 0.0]
            };
            let fe = if t > 8.0 {
                [-(5.0 + if k % 2 == 0 { 1.0 } else { -1.0 }), 0.0, 0.0]
            } else {
                [-5.0, 0.0, 0.0]
            };
            acc.push_state(t, &x, &fe, port(t), Some(0.002));
            acc.push_command(t, &[0.0, -(t % 3.0), 0.0], port(2.0 * t));
        }
        let f = acc.figures();
        assert_eq!(f.contact_breaks_after_2s, 1);
        assert!((f.fe_std_last_2s_n.unwrap() - 1.0).abs() < 1e-3, "{f:?}");
        assert_eq!(f.peak_fe_n, Some(6.0));
        assert!((f.hand_force_peak_n.unwrap() - 2.999).abs() < 1e-6);
        // The hand's last 2 s run from 8 to 10 s: t % 3 peaks just before 9 s.
        assert!((f.hand_force_peak_last_2s_n.unwrap() - 2.999).abs() < 1e-6);
        // …and are uniform on [2, 3) then [0, 1): variance 1/12 + 1.
        let hand_std = f.hand_force_std_last_2s_n.unwrap();
        assert!(
            (hand_std - (1.0f64 / 12.0 + 1.0).sqrt()).abs() < 1e-2,
            "{hand_std}"
        );
        // excess = out − 0.25 out − 0.5 out = 0.25 out, largest at the end.
        assert!((f.excess_max_slave_j.unwrap() - 0.25 * 9.999).abs() < 1e-9);
        assert!((f.excess_max_master_j.unwrap() - 0.5 * 9.999).abs() < 1e-9);
        assert!((f.drift_end_mm.unwrap() - 2.0).abs() < 1e-9);
        assert!(f.values().iter().all(|(_, v)| v.is_finite()));
    }
}
