//! Fault injection into the simulated plant and its sensors, for the fault
//! matrix (`mbfc faults`) and for trying the system by hand:
//! `--set faults.force_spike_at_s=2.0`. Every fault is off unless its time is
//! set; times are seconds of plant time (since the servo started).

use crate::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultsConfig {
    /// One force sample of +force_spike_n along −x (a knock on the sensor).
    pub force_spike_at_s: Option<f64>,
    pub force_spike_n: f64,
    /// One force sample of NaN.
    pub force_nan_at_s: Option<f64>,
    /// The sensor stops updating and repeats its last reading for force_dropout_s.
    pub force_dropout_at_s: Option<f64>,
    pub force_dropout_s: f64,
    /// The sensor freezes at its reading for good.
    pub force_stuck_at_s: Option<f64>,
    /// One encoder sample of joint 1 off by encoder_glitch_rad.
    pub encoder_glitch_at_s: Option<f64>,
    pub encoder_glitch_rad: f64,
    /// The drives saturate at torque_saturation_nm from then on.
    pub torque_saturation_at_s: Option<f64>,
    pub torque_saturation_nm: f64,
    /// The wall's stiffness changes to wall_stiffness_n_per_m.
    pub wall_stiffness_at_s: Option<f64>,
    pub wall_stiffness_n_per_m: f64,
}

impl Default for FaultsConfig {
    fn default() -> Self {
        FaultsConfig {
            force_spike_at_s: None,
            force_spike_n: 500.0,
            force_nan_at_s: None,
            force_dropout_at_s: None,
            force_dropout_s: 0.5,
            force_stuck_at_s: None,
            encoder_glitch_at_s: None,
            encoder_glitch_rad: 0.2,
            torque_saturation_at_s: None,
            torque_saturation_nm: 2.0,
            wall_stiffness_at_s: None,
            wall_stiffness_n_per_m: 7e5,
        }
    }
}

impl FaultsConfig {
    pub fn any(&self) -> bool {
        [
            self.force_spike_at_s,
            self.force_nan_at_s,
            self.force_dropout_at_s,
            self.force_stuck_at_s,
            self.encoder_glitch_at_s,
            self.torque_saturation_at_s,
            self.wall_stiffness_at_s,
        ]
        .iter()
        .any(Option::is_some)
    }
}

pub(crate) fn validate(f: &FaultsConfig) -> Result<(), ConfigError> {
    let bad = |field: &str, v: f64, reason: &str| ConfigError::Invalid {
        field: format!("faults.{field}"),
        value: v.to_string(),
        reason: reason.to_string(),
    };
    for (field, at) in [
        ("force_spike_at_s", f.force_spike_at_s),
        ("force_nan_at_s", f.force_nan_at_s),
        ("force_dropout_at_s", f.force_dropout_at_s),
        ("force_stuck_at_s", f.force_stuck_at_s),
        ("encoder_glitch_at_s", f.encoder_glitch_at_s),
        ("torque_saturation_at_s", f.torque_saturation_at_s),
        ("wall_stiffness_at_s", f.wall_stiffness_at_s),
    ] {
        if let Some(t) = at
            && !(t.is_finite() && t >= 0.0)
        {
            return Err(bad(field, t, "must be a finite time, zero or more"));
        }
    }
    for (field, v) in [
        ("force_spike_n", f.force_spike_n),
        ("force_dropout_s", f.force_dropout_s),
        ("encoder_glitch_rad", f.encoder_glitch_rad),
        ("torque_saturation_nm", f.torque_saturation_nm),
        ("wall_stiffness_n_per_m", f.wall_stiffness_n_per_m),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(bad(field, v, "must be a finite number, zero or more"));
        }
    }
    Ok(())
}
