//! How a case's steps are played, and the steps only one case takes (the
//! runner standing in for the master, commands of its own).

use super::cases::{Step, ms};
use super::remote;
use super::runner::Ctx;
use crate::SystemError;
use mbfc_protocol as proto;
use mbfc_protocol::{ForceCommand, SystemState};
use std::time::Duration;

/// Play one step on the case's system (or on either site of a two-site case).
pub(super) fn play(ctx: &mut Ctx, step: &Step) -> Result<(), SystemError> {
    match *step {
        Step::Watch(d) => {
            if ctx.master_site.is_some() {
                remote::watch_both(ctx, d);
            } else {
                ctx.sys().watch(d)
            }
        }
        Step::WatchSafeStopPlus(d) => {
            let damping = Duration::from_secs_f64(ctx.config.servo.safe_stop_ms * 1e-3);
            ctx.sys().watch(d + damping);
        }
        Step::Signal { proc, sig, mark } => {
            let (sys, name) = ctx.site_of(proc);
            let t = sys.kill(name, sig)?;
            ctx.marks.insert(mark, t);
        }
        Step::Start { proc, mark } => {
            let (sys, name) = ctx.site_of(proc);
            sys.start(name, &[])?;
            ctx.set_mark(mark);
        }
        Step::WaitFor { state, mark } => match ctx.sys().wait_for_state(state) {
            Ok(()) => ctx.set_mark(mark),
            Err(e) => ctx.judge.check(false, e.to_string()),
        },
        Step::UntilServoFault => ctx.sys().wait_until("servo", |m| {
            m.poll();
            m.faults_seen() != 0
        })?,
        Step::Enable { mark } => {
            ctx.set_mark(mark);
            ctx.sys().enable()?;
        }
        Step::Mark(mark) => ctx.set_mark(mark),
        Step::Custom(f) => f(ctx)?,
    }
    Ok(())
}

/// The runner is the master: a steady Fd = 0 with a NaN, an Inf and a
/// 1e9 N command among them, each alone in its cycle.
pub(super) fn send_bad_commands(ctx: &mut Ctx) -> Result<(), SystemError> {
    let ipc = |e| SystemError::ipc("stand in for the master", e);
    let cfg = proto::ipc_config(&ctx.config.ipc.domain).map_err(ipc)?;
    let node = proto::create_node(&cfg, proto::node::MASTER).map_err(ipc)?;
    let publisher = proto::publisher::<ForceCommand>(&node, &proto::FORCE_COMMAND).map_err(ipc)?;
    let sys = ctx.sys();
    // Logged, so tests/faults.rs reads the refusals from the MCAP.
    sys.start("logger", &[])?;
    sys.start("supervisor", &[])?;
    sys.start("servo", &[])?;
    let mut seq = 0;
    let mut send = |fd: [f64; 3]| {
        seq += 1;
        let _ = publisher.send_copy(ForceCommand {
            seq,
            t_ns: mbfc_rt::now_ns(),
            task_dim: 2,
            fd,
            ..ForceCommand::default()
        });
    };
    for _ in 0..200 {
        send([0.0; 3]);
        sys.monitor.poll();
        std::thread::sleep(ms(1));
    }
    sys.enable()?;
    ctx.set_mark("enabled");
    let sys = ctx.sys();
    let bad = [
        [f64::NAN, 0.0, 0.0],
        [0.0, f64::INFINITY, 0.0],
        [-1e9, 0.0, 0.0],
    ];
    let mut sent_bad = 0;
    for k in 0..1200 {
        if k % 300 == 150 && sent_bad < bad.len() {
            send(bad[sent_bad]);
            sent_bad += 1;
            // Alone in its cycle, so the servo judges it (it takes the newest).
            std::thread::sleep(ms(3));
        }
        send([0.0; 3]);
        sys.monitor.poll();
        std::thread::sleep(ms(1));
    }
    ctx.set_mark("sent");
    Ok(())
}

/// A late process built with the next message version subscribes to the
/// servo's state.
pub(super) fn subscribe_with_next_version(ctx: &mut Ctx) -> Result<(), SystemError> {
    let set = format!("ipc.domain={}", ctx.config.ipc.domain);
    let out = std::process::Command::new(&ctx.exe)
        .args([
            "topic",
            "echo",
            "/servo/state",
            "--set",
            &set,
            "--next-version",
            "--count",
            "1",
        ])
        .output()
        .map_err(|source| SystemError::Spawn {
            name: "mbfc topic echo".to_string(),
            source,
        })?;
    ctx.outputs
        .push(("topic echo --next-version".to_string(), out));
    ctx.set_mark("refused");
    Ok(())
}

/// After the refusal the system runs on: states keep coming, still enabled,
/// nobody died.
pub(super) fn still_running(ctx: &mut Ctx) -> Result<(), SystemError> {
    let refused = ctx.mark("refused");
    let sys = ctx.sys();
    let states_after = sys
        .monitor
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns > refused)
        .count();
    let enabled = sys.monitor.system_state() == Some(SystemState::Enabled);
    let dead = sys.dead();
    let j = &mut ctx.judge;
    j.check(states_after > 200, "the servo stopped publishing");
    j.check(enabled, "the system left Enabled");
    j.check(
        dead.is_empty(),
        format!("a process of the system died: {dead:?}"),
    );
    Ok(())
}

/// `mbfc run` with an unknown field and with an out-of-range value.
pub(super) const BAD_CONFIGS: [(&str, &str); 2] = [
    ("control.kvv=3", "control.kvv"),
    ("servo.force_limit_n=-5", "servo.force_limit_n"),
];

pub(super) fn run_bad_configs(ctx: &mut Ctx) -> Result<(), SystemError> {
    let set = format!("ipc.domain={}", ctx.config.ipc.domain);
    for (arg, field) in BAD_CONFIGS {
        let out_dir = ctx.dir.join(field);
        let out = std::process::Command::new(&ctx.exe)
            .args([
                "run",
                "--set",
                &set,
                "--set",
                arg,
                "--out",
                &out_dir.to_string_lossy(),
            ])
            .output()
            .map_err(|source| SystemError::Spawn {
                name: "mbfc run".to_string(),
                source,
            })?;
        ctx.outputs.push((arg.to_string(), out));
    }
    Ok(())
}
