//! A minimal haptic-device driver for `master.hand = "device"`.
//!
//! It opens the master site's iceoryx2 domain, publishes the hand it
//! measures as `HandState` (`source = Device`) on `mbfc/master/hand_device`
//! at 1 kHz, and renders the force of the master's newest answer on
//! `mbfc/master/hand`. The "device" here is simulated: the operator's hand
//! and the device's handle as one mass–damper–spring (`OperatorHand`, 1.5 kg,
//! 10 N s/m, 300 N/m) pulled along the paper's profile, pushed by the force
//! it renders (saturated at the device's 40 N). A real driver replaces
//! `Device::read`/`Device::render` with its SDK's calls and keeps the rest.
//!
//! ```text
//! mbfc run --config config/remote.toml --set 'master.hand="device"'
//! cargo run --release --example haptic_device -- --domain mbfc-master
//! ```
//!
//! The same code is the hidden `mbfc hand-sim` (the tests run it from there).

use mbfc_control::Vector2;
use mbfc_protocol as proto;
use mbfc_protocol::{HandSource, HandState, SupervisorStatus, SystemState};
use mbfc_rt::Stops;
use mbfc_scenario::PaperProfile;
use mbfc_sim::{HandParams, OperatorHand};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, clap::Args)]
pub struct DeviceArgs {
    /// The master site's iceoryx2 domain (`bridge.master_domain` of a two-site
    /// run; `ipc.domain` of a one-site run).
    #[arg(long, default_value = "mbfc-master")]
    pub domain: String,
    /// Stop after this long, s (or at SIGINT/SIGTERM).
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
}

/// The most force the (simulated) device can display, N.
const MAX_FORCE_N: f64 = 40.0;
const PERIOD: Duration = Duration::from_millis(1);

/// What a run of the driver did, printed at its end.
#[derive(Debug, Clone, Default)]
pub struct DeviceReport {
    pub sent: u64,
    /// Answers from the master, and the newest ServoState seq they carried.
    pub answers: u64,
    pub force_seq: u64,
    pub peak_force_n: f64,
    /// Cycles whose force was beyond the device's and displayed saturated.
    pub saturated: u64,
}

/// The simulated device: where the handle is, and the force it displays.
struct Device {
    hand: OperatorHand<2>,
    /// The operator's intent: the paper's profile from where the slave was.
    profile: PaperProfile,
    force: Vector2<f64>,
}

impl Device {
    fn read(&self) -> (Vector2<f64>, Vector2<f64>) {
        (self.hand.position(), self.hand.velocity())
    }

    /// Display `force` (saturated) while the operator's hand moves for `dt`
    /// toward the profile at `t` (s since the operator started).
    fn render(&mut self, force: Vector2<f64>, t: Option<f64>, dt: f64) -> bool {
        let saturated = force.norm() > MAX_FORCE_N;
        self.force = if saturated {
            force * (MAX_FORCE_N / force.norm())
        } else {
            force
        };
        let (x_ref, v_ref) = match t {
            Some(t) => self.profile.at(t),
            None => (self.profile.start, Vector2::zeros()),
        };
        self.hand.step(&x_ref, &v_ref, &self.force, dt);
        saturated
    }
}

/// Why the driver stopped short.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// iceoryx2 refused a node, service or port.
    #[error(transparent)]
    Ipc(#[from] proto::ProtocolError),
    #[error(transparent)]
    Lifecycle(#[from] mbfc_rt::lifecycle::LifecycleError),
}

/// Run the driver until `args.seconds` have passed or `stops` says so.
pub fn run(args: &DeviceArgs, stops: &Stops) -> Result<DeviceReport, DeviceError> {
    let cfg = proto::ipc_config(&args.domain)?;
    let node = proto::create_node(&cfg, "mbfc-haptic-device")?;
    let publisher = proto::publisher::<HandState>(&node, &proto::HAND_DEVICE)?;
    let answers =
        proto::subscriber::<HandState>(&node, &proto::MASTER_HAND, proto::Reading::Newest)?;
    // The simulated operator starts moving when the system says it is
    // enabled, as a person watching the status would.
    let status = proto::subscriber::<SupervisorStatus>(
        &node,
        &proto::SUPERVISOR_STATUS,
        proto::Reading::Newest,
    )?;

    let config = mbfc_config::Config::default();
    let started = Instant::now();
    let end = Duration::from_secs_f64(args.seconds.max(0.0));
    let mut report = DeviceReport::default();
    let mut device: Option<Device> = None;
    let mut enabled_at: Option<Instant> = None;
    let mut last_force = Vector2::zeros();
    let mut next = Instant::now();
    let mut last = Instant::now();
    println!(
        "mbfc haptic-device: on domain {} ({}); waiting for the master's first answer",
        args.domain,
        proto::HAND_DEVICE.service
    );
    while !stops.stop_requested() && started.elapsed() < end {
        next += PERIOD;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            // Late: start afresh rather than catch up in a burst.
            next = now;
        }
        let now = Instant::now();
        let dt = (now - last).as_secs_f64().min(0.01);
        last = now;

        // The master's newest answer: the force to display.
        let mut newest = None;
        while let Ok(Some(a)) = answers.receive() {
            report.answers += 1;
            newest = Some(*a);
        }
        if let Some(a) = newest {
            report.force_seq = a.force_seq;
            last_force = Vector2::new(a.force[0], a.force[1]);
            report.peak_force_n = report.peak_force_n.max(last_force.norm());
            if device.is_none() {
                // The device's frame is placed so its handle starts where
                // the master holds the hand (the slave's position).
                let start = Vector2::new(a.x[0], a.x[1]);
                println!(
                    "mbfc haptic-device: first answer; handle at ({:+.4}, {:+.4}) m",
                    start.x, start.y
                );
                device = Some(Device {
                    hand: OperatorHand::new(HandParams::DEFAULT, start),
                    profile: PaperProfile::from_config(&config, start),
                    force: Vector2::zeros(),
                });
            }
        }
        let Some(dev) = &mut device else { continue };
        if enabled_at.is_none() {
            while let Ok(Some(s)) = status.receive() {
                if s.state == SystemState::Enabled as u8 {
                    enabled_at = Some(now);
                    println!("mbfc haptic-device: system enabled; the operator moves");
                }
            }
        }
        let t = enabled_at.map(|e| (now - e).as_secs_f64());
        if dev.render(last_force, t, dt) {
            report.saturated += 1;
        }
        let (x, xd) = dev.read();
        report.sent += 1;
        let _ = publisher.send_copy(HandState {
            seq: report.sent,
            t_ns: mbfc_rt::now_ns(),
            force_seq: report.force_seq,
            task_dim: 2,
            source: HandSource::Device as u8,
            x: [x.x, x.y, 0.0],
            xd: [xd.x, xd.y, 0.0],
            force: [dev.force.x, dev.force.y, 0.0],
            ..HandState::default()
        });
    }
    Ok(report)
}

/// `mbfc hand-sim` and the example's `main`.
pub fn main_with(args: &DeviceArgs) -> std::process::ExitCode {
    let result = Stops::on_signals()
        .map_err(DeviceError::from)
        .and_then(|stops| run(args, &stops));
    if let Ok(r) = &result {
        println!(
            "mbfc haptic-device: sent {} samples, received {} answers (force_seq {}), \
             peak force {:.2} N, {} saturated",
            r.sent, r.answers, r.force_seq, r.peak_force_n, r.saturated
        );
    }
    mbfc_rt::lifecycle::exit("mbfc haptic-device", result, 1)
}

#[derive(clap::Parser)]
#[command(about = "A simulated haptic device for master.hand = \"device\"")]
struct Cli {
    #[command(flatten)]
    args: DeviceArgs,
}

#[allow(dead_code)] // as a module of the mbfc binary, main is not the entry point
fn main() -> std::process::ExitCode {
    let cli = <Cli as clap::Parser>::parse();
    main_with(&cli.args)
}
