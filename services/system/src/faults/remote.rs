//! The fault cases of a remote teleoperation: both sites on this PC, each
//! in its own domain, their bridges over Zenoh through a private Unix socket. A bridge killed,
//! a partition, a stall that flushes, a peer with another message version.
//! Network faults must become the one-PC policies: no command for
//! `command_stale_ms` → Fd ramps to zero, the master holds, the supervisor
//! disables, and a returning link needs an explicit enable.

use super::{CaseSpec, Ctx, Setup, Step, Verdict, monitor, ms, ms_between};
use crate::run::{master_site_config, slave_site_config};
use crate::system::{StartOptions, System};
use crate::{Monitor, SystemError};
use mbfc_config::Config;
use mbfc_protocol::{PeerState, ServoMode, ServoState, SystemState, flag};
use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

/// Both sites of `config` (its domain for the slave, the domain + "m" for
/// the master), over a Unix socket of their own in the private runtime
/// directory, the network emulated (so faults can be
/// injected); the slave site enabled unless the master speaks another version.
pub(super) fn start_two_sites(
    config: &Config,
    dir: &Path,
    exe: &Path,
    next_version_master: bool,
) -> Result<(System, System), SystemError> {
    let mut c = config.clone();
    c.bridge.both_sites = true;
    c.bridge.emulate = true;
    // The shipped two-site mode: the servo couples, TDPA at both sites.
    c.network.tdpa = true;
    c.bridge.master_domain = format!("{}m", c.ipc.domain);
    c.bridge.key_prefix = format!("mbfc/{}", c.ipc.domain);
    c.bridge.listen = vec![format!("unixsock-stream/bridge-{}.sock", c.ipc.domain)];
    c.bridge.connect = Vec::new();
    // Each site logs (tests/faults.rs reads the slave site's MCAP).
    c.run.logger = true;
    let slave_cfg = slave_site_config(&c);
    let master_cfg = master_site_config(&c);
    let sopts = StartOptions::for_config(&slave_cfg, exe);
    let mut slave = System::prepare(&slave_cfg, &dir.join("slave"), &sopts)?;
    slave.monitor.record(super::CASE_RECORDING);
    slave.start_all(&sopts)?;
    let mopts = StartOptions::for_config(&master_cfg, exe);
    let mut master = System::prepare(&master_cfg, &dir.join("master"), &mopts)?;
    master.monitor.record(super::CASE_RECORDING);
    if next_version_master {
        master.start("bridge", &["--wire-next-version".to_string()])?;
        master.start("master", &[])?;
    } else {
        master.start_all(&mopts)?;
        slave.wait_for_master()?;
        slave.enable()?;
    }
    Ok((slave, master))
}

/// Poll both sites' monitors for `d`.
pub(super) fn watch_both(ctx: &mut Ctx, d: Duration) {
    let t0 = std::time::Instant::now();
    while t0.elapsed() < d {
        ctx.sys().monitor.poll();
        if let Some(m) = ctx.master_site.as_mut() {
            m.monitor.poll();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn two_sites(_: &mut Config) {}

pub(super) const BRIDGE_KILL_SLAVE_SITE: CaseSpec = CaseSpec {
    name: "bridge-kill-slave-site",
    config: two_sites,
    allow_nonpassive: false,
    setup: Setup::TwoSites {
        next_version_master: false,
    },
    steps: &[
        Step::Watch(ms(700)),
        Step::Signal {
            proc: "bridge",
            sig: libc::SIGKILL,
            mark: "fault",
        },
        Step::WaitFor {
            state: SystemState::Standby,
            mark: "disabled",
        },
        Step::Watch(ms(300)),
        Step::Start {
            proc: "bridge",
            mark: "back",
        },
        Step::Watch(ms(1000)),
        Step::Enable { mark: "enable" },
        Step::Watch(ms(500)),
        Step::Mark("end"),
    ],
    judge: |ctx| judge_lost_and_back(ctx, "slave site's bridge killed", true),
};

pub(super) const BRIDGE_KILL_MASTER_SITE: CaseSpec = CaseSpec {
    name: "bridge-kill-master-site",
    config: two_sites,
    allow_nonpassive: false,
    setup: Setup::TwoSites {
        next_version_master: false,
    },
    steps: &[
        Step::Watch(ms(700)),
        Step::Signal {
            proc: "master-site/bridge",
            sig: libc::SIGKILL,
            mark: "fault",
        },
        Step::WaitFor {
            state: SystemState::Standby,
            mark: "disabled",
        },
        Step::Watch(ms(300)),
        Step::Start {
            proc: "master-site/bridge",
            mark: "back",
        },
        Step::Watch(ms(1000)),
        Step::Enable { mark: "enable" },
        Step::Watch(ms(500)),
        Step::Mark("end"),
    ],
    judge: |ctx| judge_lost_and_back(ctx, "master site's bridge killed", true),
};

pub(super) const NETWORK_PARTITION: CaseSpec = CaseSpec {
    name: "network-partition",
    config: |c| c.bridge.partition_s = 2.0,
    allow_nonpassive: false,
    setup: Setup::TwoSites {
        next_version_master: false,
    },
    steps: &[
        Step::Watch(ms(700)),
        Step::Signal {
            proc: "bridge",
            sig: libc::SIGUSR1,
            mark: "fault",
        },
        Step::Signal {
            proc: "master-site/bridge",
            sig: libc::SIGUSR1,
            mark: "fault-master",
        },
        Step::WaitFor {
            state: SystemState::Standby,
            mark: "disabled",
        },
        Step::Watch(ms(2300)),
        Step::Mark("back"),
        Step::Watch(ms(700)),
        Step::Enable { mark: "enable" },
        Step::Watch(ms(500)),
        Step::Mark("end"),
    ],
    judge: |ctx| judge_lost_and_back(ctx, "2 s partition, both ways", true),
};

pub(super) const NETWORK_STALL: CaseSpec = CaseSpec {
    name: "network-stall-flush",
    config: |c| c.bridge.stall_s = 2.0,
    allow_nonpassive: false,
    setup: Setup::TwoSites {
        next_version_master: false,
    },
    steps: &[
        Step::Watch(ms(700)),
        // The slave site's inbound holds 2 s of the master's commands, then
        // delivers them at once.
        Step::Signal {
            proc: "bridge",
            sig: libc::SIGUSR2,
            mark: "fault",
        },
        Step::WaitFor {
            state: SystemState::Standby,
            mark: "disabled",
        },
        Step::Watch(ms(2300)),
        Step::Mark("back"),
        Step::Watch(ms(700)),
        Step::Enable { mark: "enable" },
        Step::Watch(ms(500)),
        Step::Mark("end"),
    ],
    judge: judge_stall,
};

pub(super) const BRIDGE_VERSION: CaseSpec = CaseSpec {
    name: "bridge-other-version",
    config: two_sites,
    allow_nonpassive: false,
    setup: Setup::TwoSites {
        next_version_master: true,
    },
    steps: &[Step::Watch(ms(1500))],
    judge: judge_other_version,
};

/// The slave site's ServoStates indexed by seq (to look up what a command answered).
fn by_seq(states: &[ServoState]) -> HashMap<u64, u64> {
    states.iter().map(|s| (s.seq, s.t_ns)).collect()
}

/// Every command the servo applied answered a ServoState that is recent on
/// the slave's own clock: a flushed old command would answer one seconds old.
/// The worst age (ms), and how many applied states were checked.
fn applied_command_ages(m: &Monitor, after_ns: u64) -> (f64, usize) {
    let states = by_seq(&m.recorded().states);
    let commands: HashMap<u64, u64> = m
        .recorded()
        .force_commands
        .iter()
        .map(|c| (c.seq, c.state_seq))
        .collect();
    let mut worst = 0.0f64;
    let mut checked = 0;
    for s in m.recorded().states.iter().filter(|s| {
        s.t_ns > after_ns
            && s.mode == ServoMode::Enabled as u8
            && s.flags & flag::COMMAND_STALE == 0
            && s.cmd_seq > 0
    }) {
        if let Some(answered) = commands.get(&s.cmd_seq).and_then(|q| states.get(q)) {
            worst = worst.max(ms_between(*answered, s.t_ns));
            checked += 1;
        }
    }
    (worst, checked)
}

/// The common judgement: the servo ramps Fd to zero from the stale command,
/// the master holds, the supervisor disables (master lost); with the link
/// back nothing enables by itself; the explicit enable resumes; no command
/// applied was old.
fn judge_lost_and_back(
    ctx: &mut Ctx,
    what: &'static str,
    master_holds: bool,
) -> Result<Verdict, SystemError> {
    let (fault_ns, back, enable) = (ctx.mark("fault"), ctx.mark("back"), ctx.mark("enable"));
    let end = ctx.mark("end");
    let config = ctx.config.clone();
    let master_log = ctx
        .master_site
        .as_mut()
        .and_then(|m| m.proc("master").map(|p| p.log_text()))
        .unwrap_or_default();
    let m = monitor(&ctx.sys);
    let mm = monitor(&ctx.master_site);
    let j = &mut ctx.judge;
    let last_cmd = m
        .recorded()
        .force_commands
        .iter()
        .map(|f| f.t_ns)
        .filter(|t| *t <= fault_ns)
        .max()
        .unwrap_or(fault_ns);
    let after: Vec<&ServoState> = m
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns > fault_ns)
        .collect();
    let stale = after.iter().find(|s| s.flags & flag::COMMAND_STALE != 0);
    let detection = stale.map(|s| ms_between(last_cmd, s.t_ns));
    j.check(
        detection.is_some(),
        "the servo never marked the command stale",
    );
    // The ramp's end while still enabled (the disable that follows would zero Fd anyway).
    let zero = after.iter().find(|s| {
        s.mode == ServoMode::Enabled as u8
            && s.flags & flag::COMMAND_STALE != 0
            && s.fd[0] == 0.0
            && s.fd[1] == 0.0
    });
    let ramp_ms = zero.map(|s| ms_between(last_cmd, s.t_ns));
    let nominal = config.servo.command_stale_ms + config.servo.command_ramp_ms;
    j.check(
        ramp_ms.is_some_and(|v| v <= 5.0 * nominal),
        format!("Fd reached zero {ramp_ms:?} ms after the last command (nominal {nominal} ms)"),
    );
    let disabled = m.recorded().statuses.iter().any(|s| {
        s.t_ns > fault_ns
            && s.state == SystemState::Standby as u8
            && s.reason().contains("master lost")
    });
    j.check(disabled, "the supervisor did not disable for a lost master");
    if master_holds {
        j.check(
            master_log.contains("holding"),
            "the master did not hold while the robot's state was missing",
        );
    }
    let between = |t: u64| t > back && t < enable;
    j.check(
        !m.recorded()
            .states
            .iter()
            .any(|s| between(s.t_ns) && s.mode == ServoMode::Enabled as u8),
        "the servo enabled again without an explicit enable",
    );
    let fresh_again = m.recorded().force_commands.iter().any(|c| between(c.t_ns));
    j.check(
        fresh_again,
        "the master's commands did not arrive again once the link was back",
    );
    let resumed = m.recorded().states.iter().any(|s| {
        s.t_ns > enable && s.mode == ServoMode::Enabled as u8 && s.flags & flag::COMMAND_STALE == 0
    });
    j.check(
        resumed,
        "no fresh command applied after the explicit enable",
    );
    let (worst, checked) = applied_command_ages(m, fault_ns);
    let limit = config.servo.command_stale_ms + config.bridge.late_ms + 20.0;
    j.check(
        worst <= limit,
        format!("a command applied answered a state {worst:.1} ms old (limit {limit} ms)"),
    );
    // The link at the end of the case, before the sites are stopped (the
    // slave's bridge then loses its peer, as it should).
    let at_end = |mon: &Monitor| {
        mon.recorded()
            .links
            .iter()
            .rfind(|l| l.t_ns <= end)
            .copied()
            .unwrap_or_default()
    };
    let (link, mlink) = (at_end(m), at_end(mm));
    j.check(
        link.peer_state() == PeerState::Up && mlink.peer_state() == PeerState::Up,
        format!(
            "the link is not up at the end: slave site {}, master site {}",
            link.describe(),
            mlink.describe()
        ),
    );
    j.note(format!(
        "{what}; {checked} applied commands, the oldest answered a state {worst:.1} ms old; slave {}; master {}",
        link.describe(),
        mlink.describe()
    ));
    Ok(Verdict {
        detected_by: "servo (stale command), supervisor, master",
        reaction: format!(
            "Fd → 0 in {:.0} ms; master holds; disabled; explicit enable",
            ramp_ms.unwrap_or(f64::NAN)
        ),
        detection_ms: detection,
        lost: None,
    })
}

fn judge_stall(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let fault_ns = ctx.mark("fault");
    let stall_ms = ctx.config.bridge.stall_s * 1e3;
    let v = judge_lost_and_back(
        ctx,
        "2 s stall of the slave site's inbound, then a flush",
        false,
    )?;
    let m = monitor(&ctx.sys);
    let link = m.last_link().copied().unwrap_or_default();
    // While stalled nothing reaches the servo's domain; what the flush
    // releases is refused as late but for the last `late_ms` of it, which is
    // fresh (the ages of applied commands are judged above).
    let while_stalled = m
        .recorded()
        .force_commands
        .iter()
        .filter(|c| c.t_ns > fault_ns + 100_000_000)
        .filter(|c| c.t_ns + 100_000_000 < fault_ns + (stall_ms * 1e6) as u64)
        .count();
    let j = &mut ctx.judge;
    j.check(
        link.late as f64 >= 0.5 * stall_ms,
        format!(
            "the slave site's bridge refused only {} late messages of a {stall_ms} ms stall",
            link.late
        ),
    );
    j.check(
        while_stalled <= 5,
        format!("{while_stalled} commands forwarded while the link was stalled"),
    );
    Ok(Verdict {
        detected_by: "bridge (late: behind its stream)",
        reaction: format!("{} flushed messages refused; {}", link.late, v.reaction),
        ..v
    })
}

fn judge_other_version(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let bridge_log = ctx
        .sys
        .as_mut()
        .and_then(|s| s.proc("bridge").map(|p| p.log_text()))
        .unwrap_or_default();
    let m = monitor(&ctx.sys);
    let j = &mut ctx.judge;
    let link = m.last_link().copied().unwrap_or_default();
    j.check(
        link.peer_state() == PeerState::Refused,
        format!("the slave site's link is {}", link.describe()),
    );
    // This build's name and another version of the same message.
    let ours = <mbfc_protocol::ForceCommand as mbfc_protocol::wire::Wire>::TYPE_NAME;
    let base = ours.rsplit_once(".v").map_or(ours, |(b, _)| b);
    let names = |text: &str| text.contains(ours) && text.matches(base).count() >= 2;
    j.check(
        names(link.note()),
        format!(
            "the link status does not name both versions: {:?}",
            link.note()
        ),
    );
    j.check(
        names(&bridge_log),
        "the slave site's bridge log does not name both ForceCommand versions",
    );
    j.check(
        m.recorded().force_commands.is_empty(),
        format!(
            "{} commands of the other version reached the servo's domain",
            m.recorded().force_commands.len()
        ),
    );
    j.check(
        m.system_state() == Some(SystemState::Standby),
        "the slave site left Standby",
    );
    j.note(link.note().to_string());
    Ok(Verdict {
        detected_by: "bridge (wire type name)",
        reaction: format!("refused, named; {} messages dropped", link.refused),
        detection_ms: None,
        lost: None,
    })
}
