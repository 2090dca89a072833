//! The network between the master's site and the slave's (`[network]`) and
//! the operator's hand (`master.hand`). Offline experiments run the network
//! as a deterministic in-process delay line; the bridges of a two-site run
//! apply each direction's delay, jitter and loss to what they forward.

use crate::check::{range, range_why};
use crate::{Config, ConfigError};
use serde::{Deserialize, Serialize};

/// Where the position–position coupling is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CouplingSite {
    /// At the slave, from the delayed master motion and this cycle's slave
    /// state; the force goes back to the master (the shipped architecture).
    #[default]
    SlaveSite,
    /// At the master, from the delayed slave state; Fd goes to the slave (the
    /// textbook setup, kept as the non-passive baseline).
    MasterSite,
}

impl CouplingSite {
    /// The site as written in the configuration (`slave-site`, `master-site`).
    pub fn name(self) -> &'static str {
        match self {
            CouplingSite::SlaveSite => "slave-site",
            CouplingSite::MasterSite => "master-site",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[network]`: the link between the two sites (emulated delay, jitter and loss on one PC) and its passivity control.
pub struct NetworkConfig {
    /// Round-trip delay (ms), split equally between the two directions.
    pub round_trip_ms: f64,
    /// One-way delay master → slave (ms); replaces half the round trip.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub forward_ms: Option<f64>,
    /// One-way delay slave → master (ms); replaces half the round trip.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backward_ms: Option<f64>,
    /// Each message is late by its direction's delay plus a uniform random
    /// extra in [0, jitter_ms] (messages can overtake each other).
    pub jitter_ms: f64,
    /// Fraction of messages lost in each direction, 0 ≤ loss < 1.
    pub loss: f64,
    /// Seed of the jitter and loss draws.
    pub seed: u64,
    /// Time-domain passivity control of the channel at both sites.
    pub tdpa: bool,
    /// Where the coupling is computed.
    pub coupling: CouplingSite,
    /// Where the coupling site's passivity observer and damper sit.
    pub tdpa_port: TdpaPort,
    /// With TDPA: the slave's command is steered back toward the received
    /// hand position at this rate (1/s), inside the observed energy budget…
    pub drift_gain_per_s: f64,
    /// …never faster than this (m/s).
    pub drift_speed_max_mps: f64,
    /// With TDPA and the coupling at the slave: the master site damps the
    /// hand (not the position source) with `b = gain · kp · round trip`
    /// (N s/m), beside the channel.
    /// The round trip is the configured one offline, the bridge's measured
    /// one online. 0: no damping.
    pub master_damping_gain: f64,
    /// The channel's power bound (W): a peer port's E_in may rise no faster
    /// than this (over its sender's time), else the claim is refused. It
    /// must be at least the largest force the channel carries times the
    /// fastest motion at either end.
    pub max_channel_power_w: f64,
    /// This many energy claims refused within a second fault the link (the
    /// servo ramps Fd down and latches `channel-energy`; the master stops).
    pub refused_claims_fault: u32,
}

impl NetworkConfig {
    /// Master → slave, ms.
    pub fn forward_delay_ms(&self) -> f64 {
        self.forward_ms.unwrap_or(0.5 * self.round_trip_ms)
    }

    /// Slave → master, ms.
    pub fn backward_delay_ms(&self) -> f64 {
        self.backward_ms.unwrap_or(0.5 * self.round_trip_ms)
    }
}

/// Where the site that computes the coupling observes and damps its port.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TdpaPort {
    /// At its own device (the slave robot): the coupling is part of the
    /// network; pressing on a wall costs no channel energy (shipped).
    #[default]
    Device,
    /// At the coupling's command, the communication channel's own output:
    /// stretching the coupling spring is charged to the channel.
    Command,
}

impl TdpaPort {
    /// The port as written in the configuration (`device`, `command`).
    pub fn name(self) -> &'static str {
        match self {
            TdpaPort::Device => "device",
            TdpaPort::Command => "command",
        }
    }
}

/// What moves the master: the paper's position source, or a hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum HandModel {
    /// The master follows its profile exactly; the force fed back moves nothing.
    #[default]
    Position,
    /// A mass–damper–spring pulled along the profile and pushed by the force fed back.
    Impedance,
    /// A haptic device's driver publishes the hand (`mbfc_protocol::HandState`
    /// on the master site's domain) and renders the force the master answers.
    /// Offline experiments have no device: they simulate it as `Impedance`.
    Device,
}

impl HandModel {
    /// The hand as written in the configuration (`position`, `impedance`, `device`).
    pub fn name(self) -> &'static str {
        match self {
            HandModel::Position => "position",
            HandModel::Impedance => "impedance",
            HandModel::Device => "device",
        }
    }
}

/// The longest one-way delay accepted (ms).
pub const MAX_DELAY_MS: f64 = 10_000.0;

pub(crate) fn validate(c: &Config) -> Result<(), ConfigError> {
    let n = &c.network;
    range(
        "network.round_trip_ms",
        n.round_trip_ms,
        0.0,
        2.0 * MAX_DELAY_MS,
        "ms",
    )?;
    for (field, v) in [
        ("network.forward_ms", n.forward_ms),
        ("network.backward_ms", n.backward_ms),
    ] {
        if let Some(v) = v {
            range(field, v, 0.0, MAX_DELAY_MS, "ms")?;
        }
    }
    range("network.jitter_ms", n.jitter_ms, 0.0, 1000.0, "ms")?;
    if !(n.loss.is_finite() && (0.0..1.0).contains(&n.loss)) {
        return Err(ConfigError::invalid(
            "network.loss",
            n.loss,
            "must be a fraction, at least 0 and below 1",
        ));
    }
    // A correction of more than half the error per cycle would overshoot.
    let drift_max = 0.5 / c.control.period_s;
    range(
        "network.drift_gain_per_s",
        n.drift_gain_per_s,
        0.0,
        drift_max,
        "1/s (half the error per cycle at most)",
    )?;
    range(
        "network.drift_speed_max_mps",
        n.drift_speed_max_mps,
        0.0,
        10.0,
        "m/s",
    )?;
    range_why(
        "network.master_damping_gain",
        n.master_damping_gain,
        0.0,
        10.0,
        "",
        "b = gain · kp · round trip",
    )?;
    range(
        "network.max_channel_power_w",
        n.max_channel_power_w,
        1.0,
        1.0e5,
        "W",
    )?;
    if !(1..=mbfc_control::tdpa::MAX_REPEAT_COUNT as u32).contains(&n.refused_claims_fault) {
        return Err(ConfigError::invalid(
            "network.refused_claims_fault",
            n.refused_claims_fault,
            &format!(
                "must be 1 to {} (refused energy claims within a second)",
                mbfc_control::tdpa::MAX_REPEAT_COUNT
            ),
        ));
    }
    let m = &c.master;
    // Wider than a human arm on a haptic device (about 1–2 kg, 5–20 N s/m,
    // 100–500 N/m), narrow enough to refuse a typo.
    range("master.hand_mass_kg", m.hand_mass_kg, 0.2, 10.0, "kg")?;
    range("master.hand_damping", m.hand_damping, 0.0, 100.0, "N s/m")?;
    range(
        "master.hand_stiffness",
        m.hand_stiffness,
        10.0,
        3000.0,
        "N/m",
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::{ConfigError, CouplingSite, HandModel, Loader};

    fn refused(set: &str) -> String {
        match Loader::new().overrides([set]).load() {
            Err(e @ ConfigError::Invalid { .. }) => e.to_string(),
            other => panic!("{set}: {other:?}"),
        }
    }

    #[test]
    fn defaults_are_a_local_position_source_without_network() {
        let c = Loader::new().load().expect("defaults");
        assert_eq!(c.network.forward_delay_ms(), 0.0);
        assert_eq!(c.network.backward_delay_ms(), 0.0);
        assert!(!c.network.tdpa);
        assert_eq!(c.network.coupling, CouplingSite::SlaveSite);
        assert_eq!(c.master.hand, HandModel::Position);
        assert_eq!(
            (
                c.master.hand_mass_kg,
                c.master.hand_damping,
                c.master.hand_stiffness
            ),
            (1.5, 10.0, 300.0)
        );
    }

    #[test]
    fn round_trip_splits_unless_a_direction_is_given() {
        let c = Loader::new()
            .overrides(["network.round_trip_ms=100", "network.backward_ms=20"])
            .load()
            .expect("loads");
        assert_eq!(c.network.forward_delay_ms(), 50.0);
        assert_eq!(c.network.backward_delay_ms(), 20.0);
        let c = Loader::new()
            .overrides([
                "network.coupling=\"master-site\"",
                "master.hand=\"impedance\"",
                "network.tdpa=true",
                "network.tdpa_port=\"command\"",
            ])
            .load()
            .expect("loads");
        assert_eq!(c.network.coupling, CouplingSite::MasterSite);
        assert_eq!(c.master.hand, HandModel::Impedance);
        let d = Loader::new()
            .overrides(["master.hand=\"device\"", "master.device_lost_ms=50"])
            .load()
            .expect("loads");
        assert_eq!(
            (d.master.hand, d.master.device_lost_ms),
            (HandModel::Device, 50.0)
        );
        assert_eq!(c.network.tdpa_port, crate::TdpaPort::Command);
        // The TOML written to run folders reads back the same.
        let again: crate::Config = toml::from_str(&c.to_toml()).expect("round trip");
        assert_eq!(again, c);
    }

    #[test]
    fn bad_values_are_refused_by_name() {
        for (set, field) in [
            ("network.round_trip_ms=-1", "network.round_trip_ms"),
            ("network.forward_ms=20000", "network.forward_ms"),
            ("network.backward_ms=nan", "network.backward_ms"),
            ("network.jitter_ms=-5", "network.jitter_ms"),
            ("network.loss=1.0", "network.loss"),
            ("network.loss=-0.1", "network.loss"),
            ("network.drift_gain_per_s=1000", "network.drift_gain_per_s"),
            (
                "network.drift_speed_max_mps=-1",
                "network.drift_speed_max_mps",
            ),
            (
                "network.master_damping_gain=-0.5",
                "network.master_damping_gain",
            ),
            ("master.hand_mass_kg=0", "master.hand_mass_kg"),
            ("master.hand_damping=-1", "master.hand_damping"),
            ("master.hand_stiffness=1e6", "master.hand_stiffness"),
            ("master.device_lost_ms=0", "master.device_lost_ms"),
        ] {
            assert!(refused(set).contains(field), "{set}: {}", refused(set));
        }
        let bad = Loader::new()
            .overrides(["master.hand=\"spring\""])
            .load()
            .unwrap_err()
            .to_string();
        assert!(bad.contains("master.hand"), "{bad}");
    }
}
