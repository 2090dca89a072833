//! `mbfc experiment`: the paper's experiments in one process.

use crate::cli::{
    ArmExperimentArgs, ConfigArgs, ControllerChoice, DelaySweepArgs, ExperimentCommand,
};
use crate::{EXIT_BAD_INPUT, EXIT_FAILURE};
use mbfc_config::{Config, ControllerKind, CouplingSite, HandModel, TaskKind};
use mbfc_scenario::figures::{fixed, sci};
use mbfc_scenario::{
    ChannelFigures, ROUND_TRIPS_MS, SweepRow, Trace, TrackingFigures, WallGeometry, delay_sweep,
    run_passivity_1dof, run_push, run_telerobotic, sweep_run,
};
use std::io::Write;
use std::path::Path;
use std::process::ExitCode;

pub use mbfc_config::cli::load_config;

fn controllers(choice: ControllerChoice) -> Vec<ControllerKind> {
    match choice {
        ControllerChoice::Matched => vec![ControllerKind::Matched],
        ControllerChoice::PointMass => vec![ControllerKind::PointMass],
        ControllerChoice::P1 => vec![ControllerKind::P1],
        ControllerChoice::P2 => vec![ControllerKind::P2],
        ControllerChoice::ModelBased => vec![ControllerKind::Matched, ControllerKind::PointMass],
        ControllerChoice::All => ControllerKind::ALL.to_vec(),
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum ArmExperiment {
    Telerobotic,
    Push,
}

pub fn run(cmd: ExperimentCommand) -> ExitCode {
    match cmd {
        ExperimentCommand::Telerobotic(args) => arm_experiment(ArmExperiment::Telerobotic, &args),
        ExperimentCommand::Push(args) => arm_experiment(ArmExperiment::Push, &args),
        ExperimentCommand::DelaySweep(args) => sweep(&args),
        ExperimentCommand::Passivity1Dof {
            mass_ratio,
            config,
            json,
        } => passivity_1dof(mass_ratio, &config, json),
    }
}

fn arm_experiment(which: ArmExperiment, args: &ArmExperimentArgs) -> ExitCode {
    let config = match load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    if which == ArmExperiment::Push
        && let Err(e) = config.require_planar("mbfc experiment push")
    {
        eprintln!("mbfc: {e}");
        return ExitCode::from(EXIT_BAD_INPUT);
    }
    if config.master.hand == HandModel::Device {
        eprintln!(
            "mbfc: master.hand = \"device\": offline there is no device; the hand is simulated \
             as the impedance hand (the model of examples/haptic_device.rs)"
        );
    }
    let wall = WallGeometry::from_config(&config);
    let traces: Result<Vec<Trace>, _> = controllers(args.controller)
        .into_iter()
        .map(|kind| match which {
            ArmExperiment::Telerobotic => run_telerobotic(&config, kind),
            ArmExperiment::Push => run_push(&config, kind),
        })
        .collect();
    let traces = match traces {
        Ok(t) => t,
        Err(e) => {
            eprintln!("mbfc: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    let figures: Vec<TrackingFigures> = traces
        .iter()
        .map(|t| {
            let f = t.figures(&wall);
            if which == ArmExperiment::Push {
                f.with_push(&t.samples, &wall)
            } else {
                f
            }
        })
        .collect();
    let channel: Vec<ChannelFigures> = match which {
        ArmExperiment::Telerobotic => traces
            .iter()
            .map(|t| ChannelFigures::compute(t, &wall))
            .collect(),
        ArmExperiment::Push => Vec::new(),
    };
    if which == ArmExperiment::Push && push_ignores_network(&config) {
        eprintln!(
            "mbfc: the push sends a constant force one way: network delay, jitter and loss apply, \
             but nothing returns through the network, so network.tdpa, network.coupling and \
             master.hand have no loop to act on"
        );
    }

    if args.json {
        let text = if channel.is_empty() {
            serde_json::to_string_pretty(&figures)
        } else {
            serde_json::to_string_pretty(&channel)
        };
        println!("{}", text.unwrap_or_default());
    } else {
        print_table(&figures, which == ArmExperiment::Push);
        print_arm_lines(&config, &traces);
        if network_in_use(&config) && !channel.is_empty() {
            println!();
            println!("{}", network_line(&config));
            print_channel_table(&channel);
        }
    }
    if let Some(path) = &args.csv
        && let Err(e) = write_csv(path, &traces, task_dims(&config))
    {
        eprintln!("mbfc: cannot write {}: {e}", path.display());
        return ExitCode::from(EXIT_FAILURE);
    }
    if let Some(path) = &args.plot {
        let result = match which {
            ArmExperiment::Telerobotic => {
                mbfc_report::figures::fig6(path, "Telerobotic force tracking", &traces, &wall)
            }
            ArmExperiment::Push => mbfc_report::figures::fig7(path, &traces, &config),
        };
        if let Err(e) = result {
            eprintln!("mbfc: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    }
    ExitCode::SUCCESS
}

/// Anything beyond the paper's local position source.
fn network_in_use(c: &Config) -> bool {
    let n = &c.network;
    n.forward_delay_ms() > 0.0
        || n.backward_delay_ms() > 0.0
        || n.jitter_ms > 0.0
        || n.loss > 0.0
        || n.tdpa
        || n.coupling != CouplingSite::SlaveSite
        || c.master.hand != HandModel::Position
}

fn push_ignores_network(c: &Config) -> bool {
    c.network.tdpa
        || c.network.coupling != CouplingSite::SlaveSite
        || c.master.hand != HandModel::Position
}

fn network_line(c: &Config) -> String {
    let n = &c.network;
    format!(
        "network: {} ms forward, {} ms back, jitter {} ms, loss {} %, coupling {}, hand {}, TDPA {}{}",
        n.forward_delay_ms(),
        n.backward_delay_ms(),
        n.jitter_ms,
        n.loss * 100.0,
        n.coupling.name(),
        c.master.hand.name(),
        if n.tdpa { "on" } else { "off" },
        if n.tdpa {
            format!(" (port at the {})", n.tdpa_port.name())
        } else {
            String::new()
        }
    )
}

fn print_channel_table(figures: &[ChannelFigures]) {
    println!(
        "{:<11} {:>8} {:>7} {:>8} {:>8} {:>9} {:>10} {:>10} {:>8}",
        "controller", "peak Fe", "breaks", "Fe std", "hand", "hand std", "W min", "excess", "drift"
    );
    println!(
        "{:<11} {:>8} {:>7} {:>8} {:>8} {:>9} {:>10} {:>10} {:>8}",
        "", "N", ">2 s", "N", "N", "N", "J", "J", "mm"
    );
    for f in figures {
        println!(
            "{:<11} {:>8.1} {:>7} {:>8.3} {:>8.2} {:>9.3} {:>10.2e} {:>10.1e} {:>8.1}",
            f.tracking.controller,
            f.peak_fe_n,
            f.contact_breaks_after_2s,
            f.fe_std_last_2s_n,
            f.hand_force_peak_n,
            f.hand_force_std_last_2s_n,
            f.channel_margin_min_j,
            f.channel_excess_max_j,
            f.drift_end_mm
        );
    }
}

/// The round trip whose runs are plotted.
const PLOT_ROUND_TRIP_MS: f64 = 100.0;
/// Plotted forces are clipped here so that a diverging run stays readable.
const PLOT_CLIP_N: f64 = 200.0;

fn sweep(args: &DelaySweepArgs) -> ExitCode {
    let config = match load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let kinds = controllers(args.controller);
    let rows = match delay_sweep(&config, &kinds, &ROUND_TRIPS_MS) {
        Ok(rows) => rows,
        Err(e) => {
            eprintln!("mbfc: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&rows).unwrap_or_default()
        );
    } else {
        print_sweep(&config, &rows);
    }
    if let Some(path) = &args.plot {
        let wall = WallGeometry::from_config(&config);
        let mut runs = Vec::new();
        for &kind in &kinds {
            for tdpa in [false, true] {
                match sweep_run(&config, kind, PLOT_ROUND_TRIP_MS, tdpa) {
                    Ok(t) => runs.push((kind, tdpa, t)),
                    Err(e) => {
                        eprintln!("mbfc: {e}");
                        return ExitCode::from(EXIT_FAILURE);
                    }
                }
            }
        }
        let named: Vec<(String, &Trace)> = runs
            .iter()
            .map(|(kind, tdpa, t)| {
                (
                    format!(
                        "{}, {} ms round trip, TDPA {}",
                        mbfc_report::figures::controller_title(kind.name()),
                        PLOT_ROUND_TRIP_MS,
                        if *tdpa { "on" } else { "off" }
                    ),
                    t,
                )
            })
            .collect();
        let title = format!(
            "Telerobotic force tracking across the network ({} coupling, hand: {})",
            config.network.coupling.name(),
            config.master.hand.name()
        );
        if let Err(e) = mbfc_report::figures::fig6_network(path, &title, &named, &wall, PLOT_CLIP_N)
        {
            eprintln!("mbfc: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    }
    ExitCode::SUCCESS
}

fn print_sweep(config: &Config, rows: &[SweepRow]) {
    let mut sweep_line = network_line(config);
    if let Some(i) = sweep_line.find(", jitter") {
        sweep_line = format!("network: round trip swept{}", &sweep_line[i..]);
    }
    println!("{sweep_line}");
    println!(
        "{:<11} {:>6} {:>5} {:>8} {:>7} {:>7} {:>8} {:>7} {:>10} {:>7} {:>8} {:>9}",
        "controller",
        "RT",
        "TDPA",
        "peak Fe",
        "breaks",
        "Fd",
        "error",
        "Fe std",
        "W min",
        "drift",
        "hand",
        "hand std"
    );
    println!(
        "{:<11} {:>6} {:>5} {:>8} {:>7} {:>7} {:>8} {:>7} {:>10} {:>7} {:>8} {:>9}",
        "", "ms", "", "N", ">1 s", "N", "%", "N", "J", "mm", "N", "N"
    );
    for r in rows {
        let f = &r.figures;
        println!(
            "{:<11} {:>6} {:>5} {:>8.1} {:>7} {:>7} {:>8} {:>7.3} {:>10.2e} {:>7.1} {:>8.1} {:>9.3}",
            f.tracking.controller,
            r.round_trip_ms,
            if r.tdpa { "on" } else { "off" },
            f.peak_fe_n,
            f.tracking.contact_breaks_after_1s,
            fixed(f.tracking.fd_steady_n, 3),
            fixed(f.tracking.steady_error_pct, 2),
            f.fe_std_last_2s_n,
            f.channel_margin_min_j,
            f.drift_end_mm,
            f.hand_force_peak_n,
            f.hand_force_std_last_2s_n
        );
    }
}

fn print_table(figures: &[TrackingFigures], push: bool) {
    let mut out = String::new();
    out.push_str(&format!(
        "{:<11} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8} {:>10}",
        "controller",
        "impact",
        "peak Fe",
        "Fd",
        "Fe",
        "error",
        "breaks",
        "Fd free",
        "Fd accel",
        "E min"
    ));
    if push {
        out.push_str(&format!(" {:>8} {:>8}", "y dev", "v impact"));
    }
    out.push('\n');
    out.push_str(&format!(
        "{:<11} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8} {:>10}",
        "", "s", "N", "N", "N", "%", ">1 s", "N", "N", "J"
    ));
    if push {
        out.push_str(&format!(" {:>8} {:>8}", "mm", "m/s"));
    }
    out.push('\n');
    for f in figures {
        out.push_str(&format!(
            "{:<11} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8} {:>10}",
            f.controller,
            fixed(f.impact_time_s, 3),
            fixed(f.impact_peak_n, 2),
            fixed(f.fd_steady_n, 3),
            fixed(f.fe_steady_n, 3),
            fixed(f.steady_error_pct, 2),
            f.contact_breaks_after_1s,
            fixed(f.fd_free_motion_n, 3),
            fixed(f.fd_peak_accel_n, 3),
            sci(f.energy_min_j)
        ));
        if push {
            out.push_str(&format!(
                " {:>8} {:>8}",
                fixed(f.y_deviation_mm, 2),
                fixed(f.impact_speed_mps, 3)
            ));
        }
        out.push('\n');
    }
    print!("{out}");
}

/// The task's coordinates the traces carry (x, y; and z for a 3-D task).
fn task_dims(c: &Config) -> usize {
    match c.robot.task {
        TaskKind::Planar => 2,
        TaskKind::Translation => 3,
    }
}

/// Beyond the table, what only some runs have: the unmodelled payload and
/// a redundant arm's null-space motion.
fn print_arm_lines(c: &Config, traces: &[Trace]) {
    if c.sim.payload_kg > 0.0 {
        println!(
            "payload: {} kg at the tool, in the plant only (its weight {:.2} N)",
            c.sim.payload_kg,
            c.sim.payload_kg * c.robot.gravity.iter().map(|g| g * g).sum::<f64>().sqrt()
        );
    }
    for t in traces {
        if let Some(peak) = t.null_space_speed_peak(f64::NEG_INFINITY, f64::INFINITY) {
            println!(
                "{:<11} null-space joint speed ‖q̇ − J⁺J q̇‖: peak {peak:.3} rad/s",
                t.controller.name()
            );
        }
    }
}

fn write_csv(path: &Path, traces: &[Trace], dims: usize) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    let axes = &["x", "y", "z"][..dims];
    let mut header = vec!["controller".to_string(), "t_s".to_string()];
    header.extend(axes.iter().map(|a| format!("{a}_m")));
    header.extend(axes.iter().map(|a| format!("{a}d_mps")));
    header.extend(axes.iter().map(|a| format!("fd_{a}_n")));
    header.extend(axes.iter().map(|a| format!("fe_{a}_n")));
    header.push("energy_j".to_string());
    writeln!(w, "{}", header.join(","))?;
    for t in traces {
        for s in &t.samples {
            let mut line = format!("{},{:.3}", t.controller, s.t);
            for (values, decimals) in [(&s.x, 7), (&s.xd, 6), (&s.fd, 5), (&s.fe, 5)] {
                for v in &values[..dims] {
                    line.push_str(&format!(",{v:.decimals$}"));
                }
            }
            writeln!(w, "{line},{:.7}", s.energy_j)?;
        }
    }
    w.flush()
}

fn passivity_1dof(mass_ratio: f64, args: &ConfigArgs, json: bool) -> ExitCode {
    if !(mass_ratio.is_finite() && mass_ratio > 0.0) {
        eprintln!(
            "mbfc: invalid --mass-ratio {mass_ratio}: must be a finite number greater than zero"
        );
        return ExitCode::from(EXIT_BAD_INPUT);
    }
    let config = match load_config(args) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let r = run_passivity_1dof(&config, mass_ratio);
    if json {
        println!("{}", serde_json::to_string_pretty(&[r]).unwrap_or_default());
    } else {
        println!(
            "{:>10} {:>14} {:>16}",
            "mass ratio", "E min (J)", "amplitude growth"
        );
        println!(
            "{:>10.3} {:>14.3e} {:>16.4}",
            r.mass_ratio, r.energy_min_j, r.amplitude_growth
        );
        println!(
            "{}",
            if r.amplitude_growth < 1.0 {
                "the oscillation decays"
            } else {
                "the oscillation grows"
            }
        );
    }
    ExitCode::SUCCESS
}
