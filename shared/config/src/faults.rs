//! Fault injection into the simulated plant and its sensors, for the fault
//! matrix (`mbfc faults`) and for trying the system by hand:
//! `--set faults.force_spike_at_s=2.0`. Every fault is off unless its time is
//! set; times are seconds of plant time (since the servo started). One more
//! is on the servo itself: late wake-ups of its real-time thread.

use crate::ConfigError;
use crate::check::*;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[faults]`: faults injected into the simulated robot, each at a time in s
/// (`None`: never), for the fault cases.
pub struct FaultsConfig {
    /// One force sample of +force_spike_n along −x (a knock on the sensor).
    pub force_spike_at_s: Option<f64>,
    /// The spike's size, N.
    pub force_spike_n: f64,
    /// One force sample of NaN.
    pub force_nan_at_s: Option<f64>,
    /// The sensor stops updating and repeats its last reading for force_dropout_s.
    pub force_dropout_at_s: Option<f64>,
    /// How long the dropout lasts, s.
    pub force_dropout_s: f64,
    /// The sensor freezes at its reading for good.
    pub force_stuck_at_s: Option<f64>,
    /// One encoder sample of joint 1 off by encoder_glitch_rad.
    pub encoder_glitch_at_s: Option<f64>,
    /// The glitch's size, rad.
    pub encoder_glitch_rad: f64,
    /// The drives saturate at torque_saturation_nm from then on.
    pub torque_saturation_at_s: Option<f64>,
    /// The saturation level, N m.
    pub torque_saturation_nm: f64,
    /// The wall's stiffness changes to wall_stiffness_n_per_m.
    pub wall_stiffness_at_s: Option<f64>,
    /// The new stiffness, N/m.
    pub wall_stiffness_n_per_m: f64,
    /// The servo's real-time thread wakes servo_late_wakeup_ms late once at
    /// each of these times (s since it started): a stalled thread on demand,
    /// for the period handling. Any backend.
    pub servo_late_wakeup_at_s: Vec<f64>,
    /// How late the thread wakes each time, ms.
    pub servo_late_wakeup_ms: f64,
}

impl FaultsConfig {
    /// Whether any fault of the simulated plant or its sensors is set.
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
    for (field, at) in [
        ("faults.force_spike_at_s", f.force_spike_at_s),
        ("faults.force_nan_at_s", f.force_nan_at_s),
        ("faults.force_dropout_at_s", f.force_dropout_at_s),
        ("faults.force_stuck_at_s", f.force_stuck_at_s),
        ("faults.encoder_glitch_at_s", f.encoder_glitch_at_s),
        ("faults.torque_saturation_at_s", f.torque_saturation_at_s),
        ("faults.wall_stiffness_at_s", f.wall_stiffness_at_s),
    ] {
        if let Some(t) = at {
            range(field, t, 0.0, MAX_RUN_S, "s of plant time")?;
        }
    }
    range(
        "faults.force_spike_n",
        f.force_spike_n,
        0.0,
        MAX_FORCE_N,
        "N",
    )?;
    range(
        "faults.force_dropout_s",
        f.force_dropout_s,
        0.0,
        3600.0,
        "s",
    )?;
    range(
        "faults.encoder_glitch_rad",
        f.encoder_glitch_rad,
        0.0,
        10.0,
        "rad",
    )?;
    range(
        "faults.torque_saturation_nm",
        f.torque_saturation_nm,
        0.0,
        1000.0,
        "N m",
    )?;
    // As wall.stiffness.
    range(
        "faults.wall_stiffness_n_per_m",
        f.wall_stiffness_n_per_m,
        0.0,
        1e7,
        "N/m",
    )?;
    // A scheduled stall, not a run of them: a few per second at most.
    int(
        "faults.servo_late_wakeup_at_s",
        f.servo_late_wakeup_at_s.len(),
        0,
        10_000,
        "wake-ups",
    )?;
    for (i, &t) in f.servo_late_wakeup_at_s.iter().enumerate() {
        range(
            &format!("faults.servo_late_wakeup_at_s[{i}]"),
            t,
            0.0,
            MAX_RUN_S,
            "s since the servo started",
        )?;
    }
    range(
        "faults.servo_late_wakeup_ms",
        f.servo_late_wakeup_ms,
        0.0,
        10_000.0,
        "ms",
    )?;
    Ok(())
}
