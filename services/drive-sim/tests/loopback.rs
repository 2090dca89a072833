//! The servo's core and its CAN robot I/O against the drive-sim over the
//! in-process loopback bus, cycle by cycle as the servo's real-time loop
//! runs them (read → commands → step → mode → write), on synthetic servo
//! time. Exact counts and order, no scheduling noise; the multi-process
//! versions are in the workspace's tests/can.rs.

use mbfc_can::MonoTime;
use mbfc_can::cia402::DriveState;
use mbfc_config::{Config, ControllerKind};
use mbfc_control::PositionCoupling;
use mbfc_drive_sim::{DriveSim, DriveSimSettings, FaultKind, LoopbackBus};
use mbfc_io::can::{CanIoOptions, CanRobotIo, Transport};
use mbfc_io::{Cycle, IoFault, RobotIo, Sensors};
use mbfc_protocol::{
    ForceCommand, ModeCommand, ModeRequest, ServoMode, ServoState, SupervisorStatus, SystemState,
    fault,
};
use mbfc_scenario::{PaperProfile, TraceSample, TrackingFigures, WallGeometry};
use mbfc_servo::can_settings;
use mbfc_servo::{CoreSettings, ServoCore};
use nalgebra::Vector2;
use std::sync::{Arc, Mutex};

const MS: u64 = 1_000_000;

struct Rig {
    core: ServoCore<mbfc_control::PlanarArm2, 2, 2>,
    io: CanRobotIo<2, 2>,
    sim: Arc<Mutex<DriveSim>>,
    t_ns: u64,
    io_mode: ServoMode,
    seq: u64,
    /// Every read's result, in order.
    reads: Vec<Result<Sensors<2, 2>, IoFault>>,
}

impl Rig {
    fn new(config: &Config) -> Rig {
        let sim = Arc::new(Mutex::new(
            DriveSim::new(&DriveSimSettings::from_config(config).unwrap()).unwrap(),
        ));
        let bus = LoopbackBus::new(sim.clone());
        let io = CanRobotIo::with_transport(
            &can_settings::from_config(config).unwrap(),
            Transport::Custom(Box::new(bus)),
            &CanIoOptions::default(),
        )
        .expect("start-up over the loopback bus");
        let t_ns = 1000 * MS;
        let core = ServoCore::new(&CoreSettings::planar(config), false, t_ns);
        let mut rig = Rig {
            core,
            io,
            sim,
            t_ns,
            io_mode: ServoMode::Standby,
            seq: 0,
            reads: Vec::new(),
        };
        rig.io.set_mode(rig.core.mode());
        rig
    }

    fn sim<R>(&self, f: impl FnOnce(&mut DriveSim) -> R) -> R {
        f(&mut self.sim.lock().unwrap())
    }

    fn request(&mut self, r: ModeRequest, controller: u8) {
        self.seq += 1;
        let cmd = ModeCommand {
            seq: self.seq,
            t_ns: self.t_ns,
            request: r as u8,
            controller,
        };
        self.core.on_mode_command(&cmd, self.t_ns, &mut |_| {});
    }

    /// One servo cycle with a fresh Fd. The core runs on synthetic servo
    /// time; the bus side on the wall clock its heartbeats follow, one
    /// servo period per cycle.
    fn cycle(&mut self, fd: Vector2<f64>) -> ServoState {
        let t = self.t_ns;
        let servo = Cycle {
            now_ns: t,
            period_ns: MS,
        };
        let bus = Cycle {
            now_ns: MonoTime::now().as_nanos(),
            period_ns: MS,
        };
        let sensors = self.io.read(&bus).map(|r| r.widen());
        self.reads.push(sensors);
        self.seq += 1;
        self.core.on_heartbeat(
            &SupervisorStatus {
                state: SystemState::Enabled as u8,
                ..SupervisorStatus::default()
            },
            t,
        );
        self.core.on_force_command(
            &ForceCommand {
                seq: self.seq,
                t_ns: t,
                task_dim: 2,
                fd: [fd[0], fd[1], 0.0],
                ..ForceCommand::default()
            },
            t,
            &mut |_| {},
        );
        let mut out = self.core.step(&servo, sensors, &mut |_| {});
        if self.core.mode() != self.io_mode {
            self.io_mode = self.core.mode();
            self.io.set_mode(self.io_mode);
        }
        self.io.write(&bus, &out.actuation).unwrap();
        out.state.t_ns = t;
        self.t_ns += MS;
        out.state
    }

    fn run(&mut self, n: usize, fd: Vector2<f64>) -> Vec<ServoState> {
        (0..n).map(|_| self.cycle(fd)).collect()
    }

    fn tip(&self) -> Vector2<f64> {
        self.sim(|s| {
            let x = s.plant().truth().x;
            Vector2::new(x[0], x[1])
        })
    }
}

fn config() -> Config {
    Config::default()
}

/// The paper's telerobotic run through the bus: master profile and
/// position coupling fed from the previous cycle's state.
fn telerobotic(kind: ControllerKind) -> TrackingFigures {
    let c = config();
    let mut rig = Rig::new(&c);
    rig.request(ModeRequest::SelectController, kind.code());
    rig.cycle(Vector2::zeros());
    rig.request(ModeRequest::Enable, 0);
    let profile = PaperProfile::from_config(&c, Vector2::from(c.telerobotic.start));
    let coupling = PositionCoupling {
        kp: c.teleop.kp,
        kd: c.teleop.kd,
    };
    let t0 = rig.t_ns;
    let mut last: Option<ServoState> = None;
    let mut samples = Vec::new();
    let n = (c.telerobotic.duration_s / c.control.period_s) as usize;
    for _ in 0..n {
        let t = (rig.t_ns - t0) as f64 * 1e-9;
        let fd = match &last {
            Some(s) => {
                let (xm, vm) = profile.at(t);
                coupling.force(
                    &xm,
                    &vm,
                    &Vector2::new(s.x[0], s.x[1]),
                    &Vector2::new(s.xd[0], s.xd[1]),
                )
            }
            None => Vector2::zeros(),
        };
        let st = rig.cycle(fd);
        assert_eq!(st.mode, ServoMode::Enabled as u8, "faults {:#x}", st.faults);
        samples.push(TraceSample {
            t: (st.t_ns - t0) as f64 * 1e-9,
            x: st.x,
            xd: st.xd,
            fd: st.fd,
            fe: st.fe,
            energy_j: f64::NAN,
            port_work_j: f64::NAN,
        });
        last = Some(st);
    }
    assert_eq!(rig.io.stats().faults, 0, "{:?}", rig.io.stats());
    assert_eq!(rig.io.stats().stale_axis_cycles, 0);
    TrackingFigures::compute(kind.name(), &samples, &WallGeometry::from_config(&c), None)
}

#[test]
fn matched_model_keeps_its_accept_bands_through_the_bus() {
    let f = telerobotic(ControllerKind::Matched);
    eprintln!("{f:?}");
    assert!((40.0..=90.0).contains(&f.impact_peak_n.unwrap()), "{f:?}");
    assert!((6.0..=7.0).contains(&f.fd_steady_n.unwrap()), "{f:?}");
    assert!(f.steady_error_pct.unwrap().abs() < 2.0, "{f:?}");
    assert!(f.fd_free_motion_n.unwrap() < 0.3, "{f:?}");
}

#[test]
fn point_mass_model_keeps_its_accept_bands_through_the_bus() {
    let f = telerobotic(ControllerKind::PointMass);
    eprintln!("{f:?}");
    assert!((40.0..=90.0).contains(&f.impact_peak_n.unwrap()), "{f:?}");
    assert!((6.0..=7.0).contains(&f.fd_steady_n.unwrap()), "{f:?}");
    assert!(f.steady_error_pct.unwrap().abs() < 2.0, "{f:?}");
    assert!(f.fd_free_motion_n.unwrap() < 0.5, "{f:?}");
}

#[test]
fn a_torque_shows_in_the_feedback_two_syncs_later() {
    // One cycle of latency more than the in-process simulator: the torque
    // written in cycle k is applied from SYNC k+1, so the first cycle whose
    // velocity can show it is k+2.
    let mut c = config();
    c.wall.enabled = false;
    c.sensor.noise_std = 0.0;
    let mut rig = Rig::new(&c);
    rig.request(ModeRequest::Enable, 0);
    for _ in 0..5 {
        rig.cycle(Vector2::zeros());
    }
    let before = rig.reads.len();
    rig.cycle(Vector2::new(-20.0, 0.0));
    for _ in 0..3 {
        rig.cycle(Vector2::zeros());
    }
    let qd: Vec<f64> = rig.reads[before..]
        .iter()
        .map(|r| r.as_ref().unwrap().qd.norm())
        .collect();
    assert_eq!(qd[0], 0.0, "{qd:?}");
    assert_eq!(
        qd[1], 0.0,
        "applied from this SYNC on, not yet integrated: {qd:?}"
    );
    assert!(qd[2] > 0.0, "moved during the tick after SYNC k+1: {qd:?}");
}

#[test]
fn emcy_safe_stops_then_reset_and_enable_work_again() {
    let c = config();
    let mut rig = Rig::new(&c);
    rig.request(ModeRequest::Enable, 0);
    let start = rig.tip();
    rig.run(400, Vector2::new(-3.0, 0.0));
    let moved = (rig.tip() - start).norm();
    assert!(
        moved > 1e-3,
        "the arm moves under the commanded force: {moved} m"
    );

    rig.sim(|s| {
        s.inject(
            FaultKind::Emergency {
                node: 1,
                code: 0x2310,
            },
            MonoTime::now(),
        )
    });
    let states = rig.run(600, Vector2::new(-3.0, 0.0));
    let errs: Vec<IoFault> = rig.reads.iter().filter_map(|r| r.err()).collect();
    assert_eq!(
        errs.first(),
        Some(&IoFault::DriveFault {
            node: 1,
            code: 0x2310
        }),
        "{errs:?}"
    );
    let first = states
        .iter()
        .position(|s| s.mode == ServoMode::Fault as u8)
        .expect("fault");
    assert!(first <= 3, "fault seen {first} cycles after the EMCY");
    assert_ne!(states[first].faults & fault::IO_DRIVE_FAULT, 0);
    // Damping (opposing the motion on joint 2, whose drive still works), then torque off.
    assert!(
        states[first + 1..first + 250]
            .iter()
            .any(|s| s.tau[0] != 0.0 || s.tau[1] != 0.0),
        "damping phase"
    );
    assert!(
        states[first + 320..]
            .iter()
            .all(|s| s.tau == [0.0; mbfc_protocol::MAX_JOINTS]),
        "torque off after the damping phase"
    );
    assert!(
        states
            .iter()
            .all(|s| s.mode != ServoMode::Enabled as u8 || s.t_ns < states[first].t_ns)
    );
    assert_eq!(
        rig.io.drive_states(),
        [Some(DriveState::Fault), Some(DriveState::SwitchOnDisabled)],
        "drive 1 faulted, drive 2 switched off after the damping phase"
    );
    rig.sim(|s| assert_eq!(s.drives()[1].torque_command_nm(), 0.0));

    // The operator resets: Standby, drives enabled again.
    rig.request(ModeRequest::ResetFault, 0);
    let after = rig.run(400, Vector2::zeros());
    assert!(after.iter().all(|s| s.mode == ServoMode::Standby as u8));
    assert_eq!(after.last().unwrap().faults, 0);
    assert_eq!(
        rig.io.drive_states(),
        [Some(DriveState::OperationEnabled); 2]
    );
    // Enable again: torques reach the plant.
    rig.request(ModeRequest::Enable, 0);
    let p0 = rig.tip();
    let again = rig.run(300, Vector2::new(-3.0, 0.0));
    assert!(again.iter().all(|s| s.mode == ServoMode::Enabled as u8));
    assert!(rig.sim(|s| s.drives()[0].torque_command_nm() != 0.0));
    assert!((rig.tip() - p0).norm() > 1e-4, "moves again");
}

fn run_until_fault(rig: &mut Rig, max_ms: u64) -> Vec<ServoState> {
    let mut out = Vec::new();
    let until = std::time::Instant::now() + std::time::Duration::from_millis(max_ms);
    while std::time::Instant::now() < until {
        let st = rig.cycle(Vector2::new(-1.0, 0.0));
        let done = st.mode != ServoMode::Enabled as u8;
        out.push(st);
        if done {
            break;
        }
        // Heartbeats follow the wall clock: let it pass.
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    out
}

fn enabled_rig(c: &Config) -> Rig {
    let mut rig = Rig::new(c);
    rig.request(ModeRequest::Enable, 0);
    rig.run(50, Vector2::new(-1.0, 0.0));
    rig.reads.clear();
    rig
}

#[test]
fn three_missed_tpdos_fault_on_the_third_cycle() {
    let c = config();
    assert_eq!(c.can.missed_tpdo_limit, 3);
    for node in [2u8, 16] {
        let mut rig = enabled_rig(&c);
        rig.sim(|s| s.inject(FaultKind::DropTpdos { node, cycles: 10 }, MonoTime::now()));
        let states = rig.run(5, Vector2::new(-1.0, 0.0));
        assert!(
            rig.reads[0].is_ok() && rig.reads[1].is_ok(),
            "{:?}",
            rig.reads
        );
        assert_eq!(rig.reads[2], Err(IoFault::MissedFeedback { node }));
        assert_eq!(states[1].mode, ServoMode::Enabled as u8);
        assert_eq!(states[2].mode, ServoMode::Fault as u8);
        assert_ne!(states[2].faults & fault::IO_MISSED_FEEDBACK, 0);
        // Later reads hand out the sensors again (for the damping phase).
        assert!(rig.reads[3].is_ok());
    }
}

#[test]
fn heartbeat_loss_and_bus_off_safe_stop() {
    let c = config();
    let mut rig = enabled_rig(&c);
    rig.sim(|s| s.inject(FaultKind::HeartbeatStop { node: 2 }, MonoTime::now()));
    let states = run_until_fault(&mut rig, 5000);
    let last = states.last().unwrap();
    assert_eq!(last.mode, ServoMode::Fault as u8);
    assert_eq!(last.faults, fault::IO_HEARTBEAT);
    assert!(rig.reads.contains(&Err(IoFault::Heartbeat { node: 2 })));

    let mut rig = enabled_rig(&c);
    rig.sim(|s| s.inject(FaultKind::BusOff, MonoTime::now()));
    let states = rig.run(3, Vector2::new(-1.0, 0.0));
    assert_eq!(rig.reads[0], Err(IoFault::Bus));
    assert_eq!(states[0].mode, ServoMode::Fault as u8);
    assert_eq!(states[0].faults, fault::IO_BUS);
}

#[test]
fn a_persisting_fault_is_reported_again_after_a_reset() {
    let c = config();
    let mut rig = enabled_rig(&c);
    rig.sim(|s| s.inject(FaultKind::HeartbeatStop { node: 1 }, MonoTime::now()));
    run_until_fault(&mut rig, 5000);
    rig.request(ModeRequest::ResetFault, 0);
    let mut states = Vec::new();
    for _ in 0..3000 {
        let st = rig.cycle(Vector2::zeros());
        let done = st.mode == ServoMode::Fault as u8;
        states.push(st);
        if done {
            break;
        }
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    assert_eq!(states[0].mode, ServoMode::Standby as u8);
    let last = states.last().unwrap();
    assert_eq!(
        last.mode,
        ServoMode::Fault as u8,
        "the heartbeat is still missing"
    );
    assert_ne!(last.faults & fault::IO_HEARTBEAT, 0);
}

#[test]
fn a_stalled_drive_answering_old_syncs_does_not_spike_the_joint_velocity() {
    // A drive-sim descheduled over 4 SYNCs answers them all at once: the
    // answer to the oldest reaches the servo while it waits for the newest
    // and passes for fresh. A backward difference across it would be off by
    // a factor of 5, then of 1/5. The servo holds the velocity instead.
    let mut c = config();
    c.wall.enabled = false;
    c.sensor.noise_std = 0.0;
    c.can.missed_tpdo_limit = 10;
    let sim = Arc::new(Mutex::new(
        DriveSim::new(&DriveSimSettings::from_config(&c).unwrap()).unwrap(),
    ));
    let bus = LoopbackBus::new(sim.clone());
    let stall = bus.stall_handle();
    let io = CanRobotIo::with_transport(
        &can_settings::from_config(&c).unwrap(),
        Transport::Custom(Box::new(bus)),
        &CanIoOptions::default(),
    )
    .unwrap();
    let mut rig = Rig {
        core: ServoCore::new(&CoreSettings::planar(&c), false, 1000 * MS),
        io,
        sim,
        t_ns: 1000 * MS,
        io_mode: ServoMode::Standby,
        seq: 0,
        reads: Vec::new(),
    };
    rig.io.set_mode(ServoMode::Standby);
    rig.request(ModeRequest::Enable, 0);
    rig.run(300, Vector2::new(-1.0, 0.0));
    let mut worst: f64 = 0.0;
    for round in 0..5 {
        stall.store(4, std::sync::atomic::Ordering::Relaxed);
        for _ in 0..40 {
            rig.cycle(Vector2::new(-1.0, 0.0));
            let truth = rig.sim(|s| s.plant().truth().qd[0]);
            let qd = rig.reads.last().unwrap().as_ref().unwrap().qd[0];
            worst = worst.max((qd - truth).abs() / truth.abs());
        }
        assert!(
            rig.io.stats().late_tpdos > 0,
            "round {round}: {:?}",
            rig.io.stats()
        );
    }
    assert!(rig.io.stats().velocity_held > 0);
    assert_eq!(
        rig.io.stats().faults,
        0,
        "4 missed cycles < the limit of 10: {:?}",
        rig.io.stats()
    );
    assert!(
        worst < 0.1,
        "joint 1 velocity off by {:.0} % of the true one",
        100.0 * worst
    );
}
