//! The one set of defaults: `config/sim.toml`, compiled in.
//!
//! The configuration's types hold no values. Every key has its default in
//! `config/sim.toml` (with its unit and a comment), that file is built into
//! the binary, and every other configuration is layered over it, so
//! changing a default is one edit. A new section adds its struct here and
//! its keys, documented, to `config/sim.toml`; a test checks the file is
//! complete.

use crate::*;
use std::sync::OnceLock;

/// Where the built-in defaults come from, for messages.
pub const BUILTIN_PATH: &str = "config/sim.toml";
/// `config/sim.toml` as it was when mbfc was built.
pub const BUILTIN_TOML: &str = include_str!("../../../config/sim.toml");

/// The built-in defaults, parsed once. The file is checked complete and
/// valid by this crate's tests, so it parses.
pub fn builtin() -> &'static Config {
    static DEFAULTS: OnceLock<Config> = OnceLock::new();
    DEFAULTS.get_or_init(|| {
        let mut c: Config = toml::from_str(BUILTIN_TOML).unwrap_or_else(|e| {
            panic!("the built-in {BUILTIN_PATH} is not a complete configuration: {e}")
        });
        // The built-in description is built in too.
        crate::robot::resolve(&mut c, &crate::robot::UrdfBase::Builtin)
            .unwrap_or_else(|e| panic!("the built-in {BUILTIN_PATH}'s robot does not load: {e}"));
        c
    })
}

impl Default for Config {
    fn default() -> Self {
        builtin().clone()
    }
}

/// Each section's default is its part of the built-in defaults.
macro_rules! section_defaults {
    ($($ty:ty => $($field:ident).+;)*) => {
        $(impl Default for $ty {
            fn default() -> Self {
                builtin().$($field).+.clone()
            }
        })*
    };
}

section_defaults! {
    FrictionConfig => friction;
    ActuatorConfig => actuator;
    WallConfig => wall;
    SensorConfig => sensor;
    SimConfig => sim;
    ControlConfig => control;
    TeleopConfig => teleop;
    MasterConfig => master;
    TeleroboticConfig => telerobotic;
    PushConfig => push;
    OneDofConfig => passivity_1dof;
    RtConfig => rt;
    IpcConfig => ipc;
    ServoConfig => servo;
    SupervisorConfig => supervisor;
    RunConfig => run;
    FaultsConfig => faults;
    LoggerConfig => logger;
    LiveConfig => live;
    CanConfig => can;
    DriveSimFaults => can.drive_sim_faults;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_file_is_complete_and_valid() {
        // Parsed without any default: every key of every section is in the file.
        let mut c: Config = toml::from_str(BUILTIN_TOML).expect("complete");
        crate::robot::resolve(&mut c, &crate::robot::UrdfBase::Builtin).expect("loads");
        crate::validate::validate(&c, false).expect("valid");
        assert_eq!(&c, builtin());
        assert_eq!(Config::default().supervisor, SupervisorConfig::default());
        assert_eq!(
            Config::default().can.drive_sim_faults,
            DriveSimFaults::default()
        );
    }

    #[test]
    fn the_default_arm_is_plant_md() {
        // PLANT.md's derived constants of the arm.
        let a = Config::default().arm.arm();
        assert!((a.a1 - 0.28585).abs() < 5e-5, "a1 = {}", a.a1);
        assert!((a.a2 - 0.06738).abs() < 5e-5, "a2 = {}", a.a2);
        assert!((a.a3 - 0.05514).abs() < 5e-5, "a3 = {}", a.a3);
        assert!((a.jr - 0.12769).abs() < 1e-9);
        assert!(Config::default().robot.elbow_up);
    }

    #[test]
    fn the_run_folder_copy_is_complete_and_standalone() {
        // `mbfc run` hands its children the effective configuration as one
        // file: it must parse on its own, with nothing layered under it.
        let mut c = Config::default();
        c.servo.backend = Backend::Can;
        c.faults.force_spike_at_s = Some(1.5);
        let back: Config = toml::from_str(&c.to_toml()).expect("standalone");
        assert_eq!(back, c);
    }
}
