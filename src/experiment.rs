//! `mbfc experiment`: the paper's experiments in one process.

use crate::cli::{ArmExperimentArgs, ConfigArgs, ControllerChoice, ExperimentCommand};
use crate::{EXIT_BAD_INPUT, EXIT_FAILURE};
use mbfc_config::ControllerKind;
use mbfc_scenario::figures::{fixed, sci};
use mbfc_scenario::{
    Trace, TrackingFigures, WallGeometry, run_passivity_1dof, run_push, run_telerobotic,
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
    let wall = WallGeometry::from_config(&config);
    let traces: Vec<Trace> = controllers(args.controller)
        .into_iter()
        .map(|kind| match which {
            ArmExperiment::Telerobotic => run_telerobotic(&config, kind),
            ArmExperiment::Push => run_push(&config, kind),
        })
        .collect();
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

    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&figures).unwrap_or_default()
        );
    } else {
        print_table(&figures, which == ArmExperiment::Push);
    }
    if let Some(path) = &args.csv
        && let Err(e) = write_csv(path, &traces)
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

fn write_csv(path: &Path, traces: &[Trace]) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        w,
        "controller,t_s,x_m,y_m,xd_mps,yd_mps,fd_x_n,fd_y_n,fe_x_n,fe_y_n,energy_j"
    )?;
    for t in traces {
        for s in &t.samples {
            writeln!(
                w,
                "{},{:.3},{:.7},{:.7},{:.6},{:.6},{:.5},{:.5},{:.5},{:.5},{:.7}",
                t.controller,
                s.t,
                s.x[0],
                s.x[1],
                s.xd[0],
                s.xd[1],
                s.fd[0],
                s.fd[1],
                s.fe[0],
                s.fe[1],
                s.energy_j
            )?;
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
