//! The paper's simulated master: cosine velocity ramps up and down around a
//! constant-speed cruise.

use mbfc_config::{Config, MasterConfig};
use nalgebra::SVector;
use std::f64::consts::PI;

/// The profile in a task space of D coordinates (the paper's: 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperProfile<const D: usize = 2> {
    /// Where the profile starts, m.
    pub start: SVector<f64, D>,
    /// Unit direction of motion.
    pub direction: SVector<f64, D>,
    /// Cruise speed, m/s.
    pub speed: f64,
    /// Duration of each cosine ramp, s.
    pub ramp_s: f64,
    /// Duration of the cruise, s.
    pub cruise_s: f64,
    /// Time at rest before the motion starts, s.
    pub start_delay_s: f64,
}

impl<const D: usize> PaperProfile<D> {
    /// The `[master]` profile of a configuration, from `start`.
    pub fn from_config(c: &Config, start: SVector<f64, D>) -> Self {
        Self::from_master(&c.master, start)
    }

    /// From the `master` section alone (what the master process receives):
    /// `master.direction`'s first D coordinates.
    pub fn from_master(m: &MasterConfig, start: SVector<f64, D>) -> Self {
        PaperProfile {
            start,
            direction: SVector::from_fn(|i, _| m.direction[i]),
            speed: m.speed,
            ramp_s: m.ramp_s,
            cruise_s: m.cruise_s,
            start_delay_s: m.start_delay_s,
        }
    }

    /// Distance along the direction and speed at time t.
    fn along(&self, t: f64) -> (f64, f64) {
        let (v, r, c) = (self.speed, self.ramp_s, self.cruise_s);
        let t = t - self.start_delay_s;
        let ramp_distance = 0.5 * v * r;
        if t <= 0.0 {
            (0.0, 0.0)
        } else if t < r {
            let w = PI / r;
            (
                0.5 * v * (t - (w * t).sin() / w),
                0.5 * v * (1.0 - (w * t).cos()),
            )
        } else if t < r + c {
            (ramp_distance + v * (t - r), v)
        } else if t < 2.0 * r + c {
            let u = t - r - c;
            let w = PI / r;
            (
                ramp_distance + v * c + 0.5 * v * (u + (w * u).sin() / w),
                0.5 * v * (1.0 + (w * u).cos()),
            )
        } else {
            (2.0 * ramp_distance + v * c, 0.0)
        }
    }

    /// Master position and velocity at time t (s since the run started).
    pub fn at(&self, t: f64) -> (SVector<f64, D>, SVector<f64, D>) {
        let (s, v) = self.along(t);
        (self.start + self.direction * s, self.direction * v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn paper_profile_travels_30_cm_and_is_continuous() {
        let p: PaperProfile =
            PaperProfile::from_config(&Config::default(), Vector2::new(0.25, 0.40));
        let (end, v_end) = p.at(10.0);
        assert!((end - Vector2::new(-0.05, 0.40)).norm() < 1e-12);
        assert_eq!(v_end, Vector2::zeros());
        let (_, v_cruise) = p.at(1.0);
        assert!((v_cruise.x + 0.20).abs() < 1e-12);
        // Position is the integral of velocity; no jumps at the phase boundaries.
        let dt = 1e-5;
        let mut x = p.start;
        let mut t = 0.0;
        while t < 2.2 {
            let (xa, va) = p.at(t);
            assert!((xa - x).norm() < 1e-5, "t = {t}");
            x += va * dt;
            t += dt;
            let _ = xa;
        }
    }
}
