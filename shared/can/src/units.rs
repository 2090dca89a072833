//! SI ↔ drive units for one geared axis.
//!
//! The control core speaks joint-side SI (N·m at the gear output, rad,
//! rad/s); CiA 402 drives speak motor-side per mille of rated torque and
//! encoder counts. The gear ratio sits in between:
//! `τ_motor = τ_joint / ratio`, `θ_joint = θ_motor / ratio`.
//! Gear losses are deliberately not modelled here: friction compensation is
//! the controller's job, the conversion must stay exactly invertible.

use std::f64::consts::TAU;
use std::fmt;

/// Parameters of one axis (filled from the configuration by the caller).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisScaling {
    /// Motor revolutions per joint revolution; negative for an inverted axis.
    pub gear_ratio: f64,
    /// Motor rated torque in N·m (object 0x6076 holds it in mN·m).
    pub rated_torque_nm: f64,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// Command clamp in per mille of rated torque (≤ 32767), e.g. 3000 for
    /// a drive whose peak torque is 3× rated.
    pub max_torque_permille: u16,
}

impl Default for AxisScaling {
    /// Direct drive, 1 N·m rated, 2^20 counts, 3× rated peak.
    fn default() -> Self {
        AxisScaling {
            gear_ratio: 1.0,
            rated_torque_nm: 1.0,
            counts_per_rev: 1 << 20,
            max_torque_permille: 3000,
        }
    }
}

/// An invalid scaling parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UnitsError {
    /// A gear ratio that is not finite or is zero.
    GearRatio(f64),
    /// A rated torque (N·m) that is not finite and positive.
    RatedTorque(f64),
    /// Encoder counts per revolution of zero.
    CountsPerRev,
    /// A max torque (‰) beyond the i16 range of the target torque.
    MaxTorque(u16),
}

impl fmt::Display for UnitsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            UnitsError::GearRatio(r) => write!(f, "gear ratio {r} must be finite and non-zero"),
            UnitsError::RatedTorque(t) => {
                write!(f, "motor rated torque {t} N·m must be finite and > 0")
            }
            UnitsError::CountsPerRev => write!(f, "encoder counts per revolution must be > 0"),
            UnitsError::MaxTorque(m) => {
                write!(f, "max torque {m}‰ exceeds the i16 range of target torque")
            }
        }
    }
}

impl std::error::Error for UnitsError {}

fn sat_i32(x: f64) -> i32 {
    if x.is_nan() {
        0
    } else {
        x.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }
}

impl AxisScaling {
    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), UnitsError> {
        if !self.gear_ratio.is_finite() || self.gear_ratio == 0.0 {
            return Err(UnitsError::GearRatio(self.gear_ratio));
        }
        if !self.rated_torque_nm.is_finite() || self.rated_torque_nm <= 0.0 {
            return Err(UnitsError::RatedTorque(self.rated_torque_nm));
        }
        if self.counts_per_rev == 0 {
            return Err(UnitsError::CountsPerRev);
        }
        if self.max_torque_permille > i16::MAX as u16 {
            return Err(UnitsError::MaxTorque(self.max_torque_permille));
        }
        Ok(())
    }

    /// Rated torque for object 0x6076 (mN·m, rounded, saturating).
    pub fn rated_torque_mnm(&self) -> u32 {
        let v = (self.rated_torque_nm * 1000.0).round();
        if v.is_nan() || v < 0.0 {
            0
        } else {
            v.min(f64::from(u32::MAX)) as u32
        }
    }

    /// Joint torque (N·m) → target torque (‰ of motor rated torque),
    /// rounded and clamped to ±`max_torque_permille`; NaN → 0.
    pub fn joint_torque_to_permille(&self, joint_nm: f64) -> i16 {
        let pm = joint_nm / self.gear_ratio / self.rated_torque_nm * 1000.0;
        if pm.is_nan() {
            return 0;
        }
        let lim = f64::from(self.max_torque_permille.min(i16::MAX as u16));
        pm.round().clamp(-lim, lim) as i16
    }

    /// Torque in ‰ of motor rated torque → joint torque (N·m).
    pub fn permille_to_joint_torque(&self, permille: i16) -> f64 {
        f64::from(permille) / 1000.0 * self.rated_torque_nm * self.gear_ratio
    }

    /// Motor encoder counts → joint angle (rad).
    pub fn counts_to_joint_rad(&self, counts: i32) -> f64 {
        f64::from(counts) / f64::from(self.counts_per_rev) * TAU / self.gear_ratio
    }

    /// Joint angle (rad) → motor encoder counts (rounded, saturating).
    pub fn joint_rad_to_counts(&self, rad: f64) -> i32 {
        sat_i32(rad * self.gear_ratio / TAU * f64::from(self.counts_per_rev))
    }

    /// Motor counts/s → joint rad/s.
    pub fn counts_per_s_to_joint_rad_s(&self, counts_per_s: i32) -> f64 {
        self.counts_to_joint_rad(counts_per_s)
    }

    /// Joint rad/s → motor counts/s (rounded, saturating).
    pub fn joint_rad_s_to_counts_per_s(&self, rad_s: f64) -> i32 {
        self.joint_rad_to_counts(rad_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geared() -> AxisScaling {
        AxisScaling {
            gear_ratio: 100.0,
            rated_torque_nm: 2.0,
            counts_per_rev: 4096,
            max_torque_permille: 3000,
        }
    }

    #[test]
    fn torque_roundtrip_and_saturation() {
        let s = geared();
        // 100 N·m at the joint = 1 N·m at the motor = 500 ‰ of 2 N·m.
        assert_eq!(s.joint_torque_to_permille(100.0), 500);
        assert_eq!(s.joint_torque_to_permille(-24.6), -123);
        assert!((s.permille_to_joint_torque(500) - 100.0).abs() < 1e-9);
        assert_eq!(s.joint_torque_to_permille(1e9), 3000);
        assert_eq!(s.joint_torque_to_permille(-1e9), -3000);
        assert_eq!(s.joint_torque_to_permille(f64::NAN), 0);
        assert_eq!(s.joint_torque_to_permille(f64::INFINITY), 3000);
        let wide = AxisScaling {
            max_torque_permille: 32767,
            ..s
        };
        assert_eq!(wide.joint_torque_to_permille(1e12), i16::MAX);
        assert_eq!(s.rated_torque_mnm(), 2000);
        let inverted = AxisScaling {
            gear_ratio: -100.0,
            ..s
        };
        assert_eq!(inverted.joint_torque_to_permille(100.0), -500);
    }

    #[test]
    fn position_and_velocity() {
        let s = geared();
        // One joint revolution = 100 motor revolutions = 409600 counts.
        assert!((s.counts_to_joint_rad(409_600) - TAU).abs() < 1e-12);
        assert_eq!(s.joint_rad_to_counts(TAU), 409_600);
        assert_eq!(s.joint_rad_to_counts(-TAU / 2.0), -204_800);
        assert!((s.counts_per_s_to_joint_rad_s(4096) - TAU / 100.0).abs() < 1e-12);
        assert_eq!(s.joint_rad_s_to_counts_per_s(TAU / 100.0), 4096);
        assert_eq!(s.joint_rad_to_counts(1e30), i32::MAX);
        assert_eq!(s.joint_rad_to_counts(f64::NAN), 0);
    }

    #[test]
    fn validation() {
        assert!(geared().validate().is_ok());
        assert!(AxisScaling::default().validate().is_ok());
        let bad = |f: fn(&mut AxisScaling)| {
            let mut s = geared();
            f(&mut s);
            s.validate().unwrap_err()
        };
        assert_eq!(bad(|s| s.gear_ratio = 0.0), UnitsError::GearRatio(0.0));
        assert!(matches!(
            bad(|s| s.rated_torque_nm = -1.0),
            UnitsError::RatedTorque(_)
        ));
        assert_eq!(bad(|s| s.counts_per_rev = 0), UnitsError::CountsPerRev);
        assert_eq!(
            bad(|s| s.max_torque_permille = 40000),
            UnitsError::MaxTorque(40000)
        );
    }
}
