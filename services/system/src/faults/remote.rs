//! The fault cases of a remote teleoperation: both sites on this PC, each
//! in its own domain, their bridges over Zenoh through a private Unix socket. A bridge killed,
//! a partition, a stall that flushes, a peer with another message version.
//! Network faults must become the one-PC policies: no command for
//! `command_stale_ms` → Fd ramps to zero, the master holds, the supervisor
//! disables, and a returning link needs an explicit enable.

use super::judges::{command_stopped, ms_between};
use super::runner::{CASE_RECORDING, Ctx, Verdict, monitor};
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
    slave.monitor.record(CASE_RECORDING);
    slave.start_all(&sopts)?;
    let mopts = StartOptions::for_config(&master_cfg, exe);
    let mut master = System::prepare(&master_cfg, &dir.join("master"), &mopts)?;
    master.monitor.record(CASE_RECORDING);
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
pub(super) fn judge_lost_and_back(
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
        .and_then(|site| site.proc("master").map(|p| p.log_text()))
        .unwrap_or_default();
    let slave = monitor(&ctx.sys);
    let master = monitor(&ctx.master_site);
    let j = &mut ctx.judge;
    // The ramp's end while still enabled (the disable that follows would zero Fd anyway).
    let stop = command_stopped(slave, &config, j, fault_ns, |s| {
        s.mode == ServoMode::Enabled as u8
            && s.flags & flag::COMMAND_STALE != 0
            && s.fd[0] == 0.0
            && s.fd[1] == 0.0
    });
    let disabled = slave.recorded().statuses.iter().any(|s| {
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
        !slave
            .recorded()
            .states
            .iter()
            .any(|s| between(s.t_ns) && s.mode == ServoMode::Enabled as u8),
        "the servo enabled again without an explicit enable",
    );
    let fresh_again = slave
        .recorded()
        .force_commands
        .iter()
        .any(|c| between(c.t_ns));
    j.check(
        fresh_again,
        "the master's commands did not arrive again once the link was back",
    );
    let resumed = slave.recorded().states.iter().any(|s| {
        s.t_ns > enable && s.mode == ServoMode::Enabled as u8 && s.flags & flag::COMMAND_STALE == 0
    });
    j.check(
        resumed,
        "no fresh command applied after the explicit enable",
    );
    let (worst, checked) = applied_command_ages(slave, fault_ns);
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
    let (link, master_link) = (at_end(slave), at_end(master));
    j.check(
        link.peer_state() == PeerState::Up && master_link.peer_state() == PeerState::Up,
        format!(
            "the link is not up at the end: slave site {}, master site {}",
            link.describe(),
            master_link.describe()
        ),
    );
    j.note(format!(
        "{what}; {checked} applied commands, the oldest answered a state {worst:.1} ms old; slave {}; master {}",
        link.describe(),
        master_link.describe()
    ));
    Ok(Verdict {
        detected_by: "servo (stale command), supervisor, master",
        reaction: format!(
            "Fd → 0 in {:.0} ms; master holds; disabled; explicit enable",
            stop.ramp_ms.unwrap_or(f64::NAN)
        ),
        detection_ms: stop.detection_ms,
        lost: None,
    })
}

pub(super) fn judge_stall(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_other_version(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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
