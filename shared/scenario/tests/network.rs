//! Teleoperation across a delayed network, offline (issue 13's "Must show"):
//! both failure modes without time-domain passivity control, and the shipped
//! architecture (slave-site coupling, passivity observed at both ends) with
//! it, for the hand model and the position source. Deterministic; every run
//! is the 8 s telerobotic experiment through the in-process delay line.

use mbfc_config::{Config, ControllerKind, Loader};
use mbfc_control::PortEnergy;
use mbfc_control::{ForceController, ForceInput};
use mbfc_scenario::ArmController;
use mbfc_scenario::{
    ChannelFigures, Trace, TraceSample, WallGeometry, master::PaperProfile, plant::plant_at,
    run_telerobotic, sweep_config,
};
use nalgebra::Vector2;

use ControllerKind::{Matched, P1, P2, PointMass};

fn config(overrides: &[&str]) -> Config {
    Loader::new()
        .overrides(overrides.iter().copied())
        .load()
        .expect("config loads")
}

fn hand(on: bool) -> &'static str {
    if on {
        "master.hand=\"impedance\""
    } else {
        "master.hand=\"position\""
    }
}

fn run(c: &Config, kind: ControllerKind) -> (Trace, ChannelFigures) {
    let t = run_telerobotic(c, kind).unwrap();
    let f = ChannelFigures::compute(&t, &WallGeometry::from_config(c));
    (t, f)
}

#[test]
fn without_network_the_experiment_is_the_papers_coupling_exactly() {
    // The coupling on the profile and this tick's slave state, as before any network.
    let c = config(&[]);
    for kind in ControllerKind::ALL {
        let profile = PaperProfile::from_config(&c, Vector2::from(c.telerobotic.start));
        let coupling = mbfc_control::PositionCoupling {
            kp: c.teleop.kp,
            kd: c.teleop.kd,
        };
        let mut plant = plant_at(&c, c.telerobotic.start);
        let arm = plant.params().arm;
        let mut controller = ArmController::from_config(&c, kind);
        let networked = run_telerobotic(&c, kind).unwrap();
        for s in &networked.samples {
            let sensed = plant.sense();
            let terms = arm.terms(&sensed.q);
            let xd = terms.jacobian * sensed.qd;
            let (xm, vm) = profile.at(plant.time());
            let fd = coupling.force(&xm, &vm, &terms.x, &xd);
            let out = controller.step(&ForceInput {
                t: plant.time(),
                dt: c.control.period_s,
                q: sensed.q,
                qd: sensed.qd,
                fd,
                fe: sensed.fe,
            });
            plant.step(&out.tau, &fd);
            assert_eq!(s.fd, [fd.x, fd.y, 0.0], "{kind} at t = {}", s.t);
        }
    }
}

// --- Without TDPA: both failure modes ---------------------------------------

#[test]
fn master_site_coupling_without_tdpa_breaks_down() {
    // A: the coupling at the master from the delayed slave state, position source.
    for (kind, rt) in [(Matched, "100"), (PointMass, "400")] {
        let c = config(&[
            "network.coupling=\"master-site\"",
            &format!("network.round_trip_ms={rt}"),
        ]);
        let (_, f) = run(&c, kind);
        assert!(
            f.tracking.contact_breaks_after_1s >= 10 || f.peak_fe_n > 150.0,
            "{kind} at {rt} ms: {} breaks, peak {} N",
            f.tracking.contact_breaks_after_1s,
            f.peak_fe_n
        );
        assert!(f.channel_margin_min_j < -1.0, "the channel made energy");
    }
}

#[test]
fn slave_site_coupling_without_tdpa_diverges_with_a_hand_at_100_ms() {
    // B: stable with the position source, divergent once a hand closes the loop.
    for kind in [Matched, PointMass] {
        let (_, stiff) = run(&config(&["network.round_trip_ms=100"]), kind);
        assert_eq!(stiff.tracking.contact_breaks_after_1s, 0, "{kind}");
        let (_, f) = run(&config(&["network.round_trip_ms=100", hand(true)]), kind);
        assert!(
            f.tracking.contact_breaks_after_1s >= 10 || f.hand_force_peak_last_2s_n > 100.0,
            "{kind}: {} breaks, hand force {} N at the end",
            f.tracking.contact_breaks_after_1s,
            f.hand_force_peak_last_2s_n
        );
    }
}

// --- With TDPA, the shipped architecture ------------------------------------

/// The round trips of the issue, and 200 ms with 5 ms jitter and 1 % loss.
const CASES: [(&str, &str, &str); 6] = [
    ("50", "0", "0"),
    ("100", "0", "0"),
    ("200", "0", "0"),
    ("400", "0", "0"),
    ("1000", "0", "0"),
    ("200", "5", "0.01"),
];

/// The output energy of a port never exceeds the peer's input received plus
/// what the port dissipated (up to rounding of sums of about a joule).
fn passive_at_every_sample(trace: &Trace) -> Result<(), String> {
    let excess = |e: &PortEnergy| e.e_out - e.peer_e_in - e.e_diss;
    for (s, c) in trace.samples.iter().zip(&trace.channel) {
        for (side, e) in [("master", &c.master), ("slave", &c.slave)] {
            if excess(e) > 1e-12 {
                return Err(format!("{side} at t = {}: excess {} J", s.t, excess(e)));
            }
        }
    }
    Ok(())
}

/// The steady desired force at 0 ms: the paper's 6.49 N with the position
/// source; the hand yields under the force it feels, 6.49 / (1 + kp/k).
/// A figure, NaN when it does not exist (so every band check fails on it).
fn v(figure: Option<f64>) -> f64 {
    figure.unwrap_or(f64::NAN)
}

fn steady_fd_at_zero(c: &Config, kind: ControllerKind) -> f64 {
    v(run(&sweep_config(c, 0.0, true), kind)
        .1
        .tracking
        .fd_steady_n)
}

#[test]
fn tdpa_keeps_both_masters_stable_at_any_delay() {
    let mut report = Vec::new();
    for with_hand in [true, false] {
        let base = config(&[hand(with_hand), "network.tdpa=true"]);
        let tolerance = if with_hand { 0.25 } else { 0.35 };
        for kind in [Matched, PointMass] {
            let fd0 = steady_fd_at_zero(&base, kind);
            let expected0 = if with_hand {
                6.49 / (1.0 + base.teleop.kp / base.master.hand_stiffness)
            } else {
                6.49
            };
            assert!((fd0 - expected0).abs() < 0.05, "{kind}: Fd at 0 ms {fd0}");
            for (rt, jitter, loss) in CASES {
                let c = config(&[
                    hand(with_hand),
                    "network.tdpa=true",
                    &format!("network.round_trip_ms={rt}"),
                    &format!("network.jitter_ms={jitter}"),
                    &format!("network.loss={loss}"),
                ]);
                let (t, f) = run(&c, kind);
                let case =
                    format!("{kind}, hand {with_hand}, {rt} ms, jitter {jitter} ms, loss {loss}");
                assert_eq!(f.contact_breaks_after_2s, 0, "{case}: contact lost");
                assert!(f.peak_fe_n <= 150.0, "{case}: peak {} N", f.peak_fe_n);
                assert!(
                    f.hand_force_peak_n <= 50.0,
                    "{case}: hand {} N",
                    f.hand_force_peak_n
                );
                assert!(
                    f.fe_std_last_2s_n <= 0.5,
                    "{case}: Fe std {} N",
                    f.fe_std_last_2s_n
                );
                assert!(
                    v(f.tracking.steady_error_pct).abs() < 5.0,
                    "{case}: error {} %",
                    v(f.tracking.steady_error_pct)
                );
                passive_at_every_sample(&t)
                    .map_err(|e| format!("{case}: {e}"))
                    .unwrap();
                assert!(
                    t.energy_min_j >= -1e-3,
                    "{case}: audit {} J",
                    t.energy_min_j
                );
                let change = v(f.tracking.fd_steady_n) / fd0 - 1.0;
                assert!(
                    change.abs() <= tolerance,
                    "{case}: steady Fd {} N against {fd0} N at 0 ms",
                    v(f.tracking.fd_steady_n)
                );
                report.push(format!(
                    "{case}: Fd {:+.1} %, drift {:.1} mm, peak {:.0} N, hand {:.1} N",
                    change * 100.0,
                    f.drift_end_mm,
                    f.peak_fe_n,
                    f.hand_force_peak_n
                ));
            }
        }
    }
    println!("{}", report.join("\n"));
}

#[test]
fn the_masters_damping_is_what_keeps_the_matched_slave_from_swaying_at_long_delays() {
    // Without it the lightly damped hand answers the drag one round trip late
    // and the slave sways in free motion; the matched model's audit shows it
    // (README: the gear mesh's load term under braking).
    for rt in ["400", "1000"] {
        let with = |gain: &str| {
            let c = config(&[
                hand(true),
                "network.tdpa=true",
                &format!("network.round_trip_ms={rt}"),
                &format!("network.master_damping_gain={gain}"),
            ]);
            run(&c, Matched)
        };
        let (undamped, uf) = with("0");
        let (damped, df) = with("0.5");
        assert!(
            undamped.energy_min_j < -1e-3 && damped.energy_min_j >= -1e-3,
            "{rt} ms: audit {} J undamped, {} J damped",
            undamped.energy_min_j,
            damped.energy_min_j
        );
        // The damper is beside the channel: the channel stays passive either way.
        for t in [&undamped, &damped] {
            passive_at_every_sample(t).unwrap();
        }
        // Less sway: the slave's fastest free motion comes down.
        let peak_speed = |t: &Trace| {
            t.samples
                .iter()
                .filter(|s| s.fe[0].abs() < 0.5)
                .map(|s| (s.xd[0].powi(2) + s.xd[1].powi(2)).sqrt())
                .fold(0.0, f64::max)
        };
        assert!(
            peak_speed(&damped) < peak_speed(&undamped),
            "{rt} ms: {} m/s damped, {} undamped",
            peak_speed(&damped),
            peak_speed(&undamped)
        );
        assert_eq!(df.contact_breaks_after_2s, 0);
        assert_eq!(uf.contact_breaks_after_2s, 0);
    }
}

#[test]
fn energy_received_is_never_newer_than_the_delay() {
    // The slave spends only energy the master had put in one forward delay earlier.
    let c = config(&[hand(true), "network.tdpa=true", "network.round_trip_ms=200"]);
    let (t, _) = run(&c, Matched);
    let delay = 100;
    for k in delay..t.channel.len() {
        let received = t.channel[k].slave.peer_e_in;
        let sent = t.channel[k - delay].master.e_in;
        assert!(received <= sent + 1e-15, "tick {k}: {received} > {sent}");
    }
    assert!(t.channel.last().unwrap().slave.peer_e_in > 0.0);
}

#[test]
fn at_zero_delay_tdpa_leaves_the_papers_bands() {
    let c = config(&["network.tdpa=true"]);
    let wall = WallGeometry::from_config(&c);
    let fig = |k: ControllerKind| run_telerobotic(&c, k).unwrap().figures(&wall);
    let (m, pm, p1, p2) = (fig(Matched), fig(PointMass), fig(P1), fig(P2));
    for f in [&m, &pm, &p1] {
        assert!((40.0..=90.0).contains(&v(f.impact_peak_n)), "{f:?}");
        assert!((6.0..=7.0).contains(&v(f.fd_steady_n)), "{f:?}");
    }
    for f in [&m, &pm] {
        assert!(v(f.steady_error_pct).abs() < 2.0, "{f:?}");
        assert_eq!(f.contact_breaks_after_1s, 0);
        assert!(v(f.energy_min_j) >= -1e-3);
    }
    assert!(v(m.fd_free_motion_n) < 0.3 && v(pm.fd_free_motion_n) < 0.5);
    assert!((10.0..=25.0).contains(&v(p1.steady_error_pct).abs()));
    assert!(v(pm.fd_peak_accel_n) > v(m.fd_peak_accel_n).max(v(p1.fd_peak_accel_n)));
    // Kp = 2 still limit-cycles and is still clearly non-passive. (Its steady
    // Fd drops below the band: the observer at the slave's own port takes
    // part of the energy its non-passive loop makes. See the README.)
    assert!(p2.contact_breaks_after_1s >= 5, "{p2:?}");
    assert!(v(p2.energy_min_j) < -0.1);
}

#[test]
fn master_site_coupling_with_tdpa_is_passive_but_still_loses_contact() {
    // Why the coupling is computed at the slave: with it at the master the
    // channel is kept passive, but the master keeps stretching the coupling
    // while the slave lags, and contact is lost at long delays.
    let c = config(&[
        "network.coupling=\"master-site\"",
        "network.tdpa=true",
        "network.round_trip_ms=400",
    ]);
    let (t, f) = run(&c, Matched);
    passive_at_every_sample(&t).unwrap();
    assert!(
        f.contact_breaks_after_2s >= 1 || f.peak_fe_n > 150.0,
        "{} breaks, peak {} N",
        f.contact_breaks_after_2s,
        f.peak_fe_n
    );
}

#[test]
fn command_port_is_passive_and_pays_for_the_spring_with_drift() {
    // The other placement: the observer at the coupling's command. Passive
    // and stable, but stretching the coupling spring is charged to the
    // channel, so the force is lower and the command drifts from the hand.
    let c = config(&[
        hand(true),
        "network.tdpa=true",
        "network.tdpa_port=\"command\"",
        "network.round_trip_ms=200",
    ]);
    let (t, f) = run(&c, PointMass);
    passive_at_every_sample(&t).unwrap();
    assert_eq!(f.contact_breaks_after_2s, 0);
    let device = run(
        &config(&[hand(true), "network.tdpa=true", "network.round_trip_ms=200"]),
        PointMass,
    )
    .1;
    assert!(f.drift_end_mm > 10.0 && device.drift_end_mm < 1.0);
    assert!(f.tracking.fd_steady_n < device.tracking.fd_steady_n);
}

#[test]
fn delay_line_is_deterministic_and_the_seed_matters() {
    let a = config(&[
        hand(true),
        "network.tdpa=true",
        "network.round_trip_ms=200",
        "network.jitter_ms=5",
        "network.loss=0.01",
    ]);
    let mut b = a.clone();
    b.network.seed = 2;
    let fd = |c: &Config| -> Vec<[f64; 3]> {
        run_telerobotic(c, PointMass)
            .unwrap()
            .samples
            .iter()
            .map(|s: &TraceSample| s.fd)
            .collect()
    };
    assert_eq!(fd(&a), fd(&a));
    assert_ne!(fd(&a), fd(&b));
}
