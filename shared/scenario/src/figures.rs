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

        let mut contact_breaks_after_1s = 0;
        let mut was_in = false;
        for s in samples.iter().filter(|s| s.t >= impact_time_s) {
            let now_in = wall.in_contact(&s.x);
            if was_in && !now_in && s.t > impact_time_s + 1.0 {
                contact_breaks_after_1s += 1;
            }
            was_in = now_in;
        }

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
