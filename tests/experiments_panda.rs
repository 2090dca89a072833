//! Issue 23's bands for a redundant arm under gravity, offline: the Franka
//! Panda (config/panda.toml: 7 joints, a table below the tool, Fd = 10 N,
//! 16 s) and the UR5 (config/ur5.toml: 6 joints), in the 3-D translation
//! task, with PLANT.md's gear friction and the controllers' gravity torque.
//!
//! The bands are set from first principles, not from a run:
//!
//! - model-based control hides the gear friction: |steady error| < 3 % over
//!   the last 2 s, no contact lost once the impact has settled (1 s after
//!   it), and the joint motion the tool does not see (null space) bounded,
//!   under the supervisor's joint speed limit;
//! - proportional control with Kp = 1 leaves the friction to the operator:
//!   its steady error at least 5 % and twice the model-based ones';
//! - a 0.5 kg payload the controllers do not know (`sim.payload_kg`) pushes
//!   on the table with its weight W: P rejects it only by its gain, an
//!   offset of about W on Fe (W / (1 + Kp) without friction, more or less as
//!   the gears stick), the model-based controllers integrate it away (their
//!   reference model runs until Fe = Fd): an offset under W / 4.
//!
//! `cargo test --release --test experiments_panda -- --nocapture` prints
//! every figure.

mod common;

use mbfc_config::{Config, ControllerKind, Loader};
use mbfc_scenario::{self as scenario, Trace, TrackingFigures, WallGeometry, run_telerobotic};
use std::collections::HashMap;
use std::sync::OnceLock;

use ControllerKind::{Matched, P1, PointMass};

/// The arms and what makes them one.
const ARMS: [&str; 2] = ["panda", "ur5"];
/// The payload of the payload-error runs, kg.
const PAYLOAD_KG: f64 = 0.5;

fn config(arm: &str, overrides: &[String]) -> Config {
    Loader::new()
        .file(common::workspace_root().join(format!("config/{arm}.toml")))
        .overrides(overrides.iter().map(String::as_str))
        .load()
        .unwrap_or_else(|e| panic!("config/{arm}.toml loads: {e}"))
}

/// One run's trace and figures.
struct Run {
    trace: Trace,
    figures: TrackingFigures,
}

impl Run {
    fn error_pct(&self) -> f64 {
        self.figures.steady_error_pct.expect("a steady error")
    }
    fn fe(&self) -> f64 {
        self.figures.fe_steady_n.expect("a steady Fe")
    }
}

/// The runs of one arm: each controller without and with the payload.
struct Runs {
    config: Config,
    by: HashMap<(ControllerKind, bool), Run>,
}

impl Runs {
    fn get(&self, kind: ControllerKind, payload: bool) -> &Run {
        &self.by[&(kind, payload)]
    }

    /// The payload's weight, N.
    fn weight(&self) -> f64 {
        let g = self.config.robot.gravity;
        PAYLOAD_KG * (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt()
    }
}

fn run(c: &Config, kind: ControllerKind) -> Run {
    let trace = run_telerobotic(c, kind).expect("the experiment runs");
    let figures = trace.figures(&WallGeometry::from_config(c));
    Run { trace, figures }
}

fn runs(arm: &str) -> &'static Runs {
    static RUNS: OnceLock<HashMap<&'static str, Runs>> = OnceLock::new();
    &RUNS.get_or_init(|| {
        // Both arms' twelve runs, on every core.
        let jobs: Vec<(&'static str, ControllerKind, bool)> = ARMS
            .iter()
            .flat_map(|&a| {
                [Matched, PointMass, P1]
                    .into_iter()
                    .flat_map(move |k| [(a, k, false), (a, k, true)])
            })
            .collect();
        let done: Vec<((&str, ControllerKind, bool), Run)> = std::thread::scope(|s| {
            let handles: Vec<_> = jobs
                .iter()
                .map(|&(a, k, payload)| {
                    s.spawn(move || {
                        let set = if payload {
                            vec![format!("sim.payload_kg={PAYLOAD_KG}")]
                        } else {
                            Vec::new()
                        };
                        ((a, k, payload), run(&config(a, &set), k))
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("a run"))
                .collect()
        });
        let mut all: HashMap<&'static str, Runs> = ARMS
            .iter()
            .map(|&a| {
                (
                    a,
                    Runs {
                        config: config(a, &[]),
                        by: HashMap::new(),
                    },
                )
            })
            .collect();
        for ((a, k, payload), r) in done {
            if let Some(runs) = all.get_mut(a) {
                runs.by.insert((k, payload), r);
            }
        }
        for a in ARMS {
            print_figures(a, &all[a]);
        }
        all
    })[arm]
}

fn print_figures(arm: &str, runs: &Runs) {
    eprintln!(
        "{arm}: controller, payload kg, impact peak N, steady Fd N, Fe N, error %, breaks > 1 s, \
         null-space speed peak / last 2 s rad/s"
    );
    for kind in [Matched, PointMass, P1] {
        for payload in [false, true] {
            let r = runs.get(kind, payload);
            let f = &r.figures;
            let end = r.trace.samples.last().map_or(0.0, |s| s.t);
            eprintln!(
                "  {:<10} {:>4} {:>7.1} {:>7.3} {:>7.3} {:>+7.2} {:>3} {:.3} / {:.3}",
                kind.name(),
                if payload { PAYLOAD_KG } else { 0.0 },
                f.impact_peak_n.unwrap_or(f64::NAN),
                f.fd_steady_n.unwrap_or(f64::NAN),
                f.fe_steady_n.unwrap_or(f64::NAN),
                f.steady_error_pct.unwrap_or(f64::NAN),
                f.contact_breaks_after_1s,
                r.trace
                    .null_space_speed_peak(f64::NEG_INFINITY, f64::INFINITY)
                    .unwrap_or(f64::NAN),
                r.trace
                    .null_space_speed_peak(end - 2.0, f64::INFINITY)
                    .unwrap_or(f64::NAN),
            );
        }
    }
}

#[test]
fn both_arms_meet_the_table_and_hold_about_10_n() {
    for arm in ARMS {
        for kind in [Matched, PointMass, P1] {
            let f = &runs(arm).get(kind, false).figures;
            assert!(
                f.impact_time_s.is_some(),
                "{arm} {kind} never met the table"
            );
            let fd = f.fd_steady_n.expect("steady Fd");
            assert!((9.5..10.5).contains(&fd), "{arm} {kind}: steady Fd {fd} N");
        }
    }
}

/// The load-dependent gear friction (0.3 N m + 0.25 |τ|, with τ holding
/// the arm's weight: 22 N m on the Panda's elbow, 16 N m on the UR5's
/// shoulder and elbow) sticks the loaded joints, and a redundant arm's
/// self-motion, free in the model, hunted with it: matched +3.35 % (Panda)
/// and +3.50 % (UR5) at 16 s before the null-space posture
/// (`control.null_space_stiffness`, config/panda.toml and ur5.toml) held it.
#[test]
fn matched_model_holds_the_force_within_3_percent() {
    for arm in ARMS {
        let e = runs(arm).get(Matched, false).error_pct();
        assert!(e.abs() < 3.0, "{arm} matched: steady error {e} %");
    }
}

#[test]
fn point_mass_model_holds_the_force_within_3_percent() {
    for arm in ARMS {
        let e = runs(arm).get(PointMass, false).error_pct();
        assert!(e.abs() < 3.0, "{arm} point mass: steady error {e} %");
    }
}

/// The force along the table's normal, the robot's on the table (N), of
/// a trace's sample.
fn normal_force(c: &Config, f: &[f64; 3]) -> f64 {
    let n = c.wall.normal;
    -(f[0] * n[0] + f[1] * n[1] + f[2] * n[2])
}

/// The holds last: 60 s on both arms, the steady error of 38–40 s within
/// the band, no contact lost, and from 16 s on every tick's Fe within 20 %
/// of Fd (the sensor's noise is 0.05 N). With the null-space posture on
/// the robot (`control.null_space_posture = "robot"`) the model's
/// null-space velocity was a free mass the velocity loop held against the
/// spring, and its frictionless motion while the gears stuck landed on the
/// light wrist: the UR5's wrist hunted (matched +2.8 % at 40 s, Fe 3.2–15.7
/// N; point mass −3.1 %, contact lost at 50 s) and the Panda's point mass
/// swung wider and wider (5.4–15.3 N at 56 s). On the model it holds.
#[test]
fn model_based_controllers_hold_the_force_for_60_s() {
    let jobs: Vec<(&str, ControllerKind)> = ARMS
        .iter()
        .flat_map(|&a| [Matched, PointMass].map(|k| (a, k)))
        .collect();
    let results: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = jobs
            .iter()
            .map(|&(arm, kind)| {
                s.spawn(move || {
                    let c = config(arm, &["telerobotic.duration_s=60.0".to_string()]);
                    let r = run(&c, kind);
                    (arm, kind, c, r)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a run"))
            .collect()
    });
    for (arm, kind, c, r) in results {
        let window: Vec<_> = r
            .trace
            .samples
            .iter()
            .filter(|s| (38.0..40.0).contains(&s.t))
            .collect();
        let mean = |f: &dyn Fn(&scenario::TraceSample) -> f64| {
            window.iter().map(|s| f(s)).sum::<f64>() / window.len() as f64
        };
        let fe = mean(&|s| normal_force(&c, &s.fe));
        let fd = mean(&|s| normal_force(&c, &s.fd));
        let e = 100.0 * (fe - fd) / fd;
        let (lo, hi) = r
            .trace
            .samples
            .iter()
            .filter(|s| s.t >= 16.0)
            .map(|s| normal_force(&c, &s.fe) / normal_force(&c, &s.fd))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                (lo.min(x), hi.max(x))
            });
        eprintln!(
            "{arm} {kind}, 60 s: error at 40 s {e:+.2} %, Fe/Fd from 16 s {lo:.3}–{hi:.3}, \
             breaks {}",
            r.figures.contact_breaks_after_1s
        );
        assert!(e.abs() < 3.0, "{arm} {kind}: steady error at 40 s {e} %");
        assert!(
            lo > 0.8 && hi < 1.2,
            "{arm} {kind}: Fe/Fd from 16 s in {lo:.3}–{hi:.3}"
        );
        assert_eq!(
            r.figures.contact_breaks_after_1s, 0,
            "{arm} {kind}: contact lost"
        );
    }
}

#[test]
fn matched_model_keeps_contact_once_the_impact_has_settled() {
    for arm in ARMS {
        let f = &runs(arm).get(Matched, false).figures;
        assert_eq!(f.contact_breaks_after_1s, 0, "{arm} matched: {f:?}");
    }
}

/// Without the null-space posture the self-motion crept (0.02 → 0.08
/// rad/s over 8 s on the Panda) until joint 4 hit its stop at 11.35 s and
/// the impact broke contact; the UR5's wrist hunted and broke contact at
/// 4.5 s. A damper on the model's null-space velocity alone (tried: Cr +=
/// d·PᵀMP; and removing the model's null-space velocity each step) made it
/// worse (9–10 breaks): what holds is a spring to the start pose in the
/// null space, as franka_ros's controllers use.
#[test]
fn point_mass_model_keeps_contact_once_the_impact_has_settled() {
    for arm in ARMS {
        let f = &runs(arm).get(PointMass, false).figures;
        assert_eq!(f.contact_breaks_after_1s, 0, "{arm} point mass: {f:?}");
    }
}

#[test]
fn null_space_motion_stays_below_the_joint_speed_limit() {
    for arm in ARMS {
        let runs = runs(arm);
        let limit = runs.config.supervisor.joint_speed_limit_rad_s;
        for kind in [Matched, PointMass, P1] {
            let t = &runs.get(kind, false).trace;
            assert_eq!(
                t.null_space_speed.len(),
                t.samples.len(),
                "{arm}: redundant"
            );
            let peak = t
                .null_space_speed_peak(f64::NEG_INFINITY, f64::INFINITY)
                .expect("a redundant arm");
            assert!(
                peak.is_finite() && peak < limit,
                "{arm} {kind}: null-space speed peak {peak} rad/s (limit {limit})"
            );
        }
    }
}

#[test]
fn proportional_kp1_shows_the_friction_error() {
    for arm in ARMS {
        let r = runs(arm);
        let p1 = r.get(P1, false).error_pct().abs();
        assert!(p1 >= 5.0, "{arm} p1: steady error {p1} %");
        for kind in [Matched, PointMass] {
            let mb = r.get(kind, false).error_pct().abs();
            assert!(p1 >= 2.0 * mb, "{arm}: p1 {p1} % vs {kind} {mb} %");
        }
        assert_eq!(
            r.get(P1, false).figures.contact_breaks_after_1s,
            0,
            "{arm} p1 stable"
        );
    }
}

#[test]
fn an_unmodelled_payload_offsets_p_by_about_its_weight_and_model_based_much_less() {
    for arm in ARMS {
        let r = runs(arm);
        let w = r.weight();
        let offset = |kind| r.get(kind, true).fe() - r.get(kind, false).fe();
        let p = offset(P1);
        assert!(
            (0.5 * w..=1.5 * w).contains(&p),
            "{arm} p1: the payload's {w:.2} N weight moved Fe by {p:.2} N"
        );
        for kind in [Matched, PointMass] {
            let mb = offset(kind);
            assert!(
                mb.abs() <= 0.25 * w && mb.abs() <= p / 3.0,
                "{arm} {kind}: the payload moved Fe by {mb:.2} N (p1: {p:.2} N)"
            );
        }
    }
}

#[test]
fn the_command_runs_every_controller_on_the_arm_and_refuses_the_push() {
    let out = common::run_mbfc(&[
        "experiment",
        "telerobotic",
        "--config",
        "config/ur5.toml",
        "--set",
        "telerobotic.duration_s=3.0",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for kind in ControllerKind::ALL {
        assert!(
            text.lines()
                .any(|l| l.starts_with(kind.name()) && l.contains("rad/s")),
            "{kind}'s null-space line: {text}"
        );
        assert_eq!(
            text.lines()
                .filter(|l| l.split_whitespace().next() == Some(kind.name()))
                .count(),
            2,
            "{kind}: a row and a null-space line: {text}"
        );
    }
    let push = common::run_mbfc(&["experiment", "push", "--config", "config/panda.toml"]);
    assert_eq!(push.status.code(), Some(2), "the push is the planar arm's");
    let err = String::from_utf8_lossy(&push.stderr);
    assert!(err.contains("mbfc experiment push"), "{err}");
}
