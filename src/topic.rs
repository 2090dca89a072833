//! `mbfc topic echo`: subscribe to one topic of a live system and print it,
//! or count what arrives and check its sequence numbers.

use crate::cli::EchoArgs;
use crate::experiment::load_config;
use crate::{EXIT_BAD_INPUT, EXIT_FAILURE};
use iceoryx2::prelude::{PortFactory, ZeroCopySend};
use mbfc_protocol as proto;
use mbfc_protocol::Sequenced;
use mbfc_rt::Stops;
use std::fmt::Debug;
use std::process::ExitCode;
use std::time::{Duration, Instant};

pub fn echo(args: EchoArgs) -> ExitCode {
    let config = match load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let Some(topic) = proto::ALL_TOPICS
        .iter()
        .find(|t| t.log_topic == args.topic || t.service == args.topic)
    else {
        let names: Vec<&str> = proto::ALL_TOPICS.iter().map(|t| t.log_topic).collect();
        eprintln!(
            "mbfc topic echo: unknown topic {:?} (topics: {})",
            args.topic,
            names.join(", ")
        );
        return ExitCode::from(EXIT_BAD_INPUT);
    };
    if !(args.wait.is_finite() && (0.0..=mbfc_config::check::MAX_RUN_S).contains(&args.wait)) {
        eprintln!(
            "mbfc topic echo: invalid --wait {}: must be a number of seconds from 0 to 604800 (7 days)",
            args.wait
        );
        return ExitCode::from(EXIT_BAD_INPUT);
    }
    let stops = match Stops::on_signals() {
        Ok(s) => s,
        Err(e) => {
            return mbfc_rt::lifecycle::exit("mbfc topic echo", Err::<(), _>(e), EXIT_FAILURE);
        }
    };
    let result = match (topic.service, args.next_version) {
        (s, true) if s == proto::SERVO_STATE.service => {
            run::<proto::testing::ServoStateNextVersion>(&config.ipc.domain, topic, &args, &stops)
        }
        (s, _) if s == proto::SERVO_STATE.service => {
            run::<proto::ServoState>(&config.ipc.domain, topic, &args, &stops)
        }
        (s, _) if s == proto::SERVO_TIMING.service => {
            run::<proto::TimingReport>(&config.ipc.domain, topic, &args, &stops)
        }
        (s, _) if s == proto::FORCE_COMMAND.service => {
            run::<proto::ForceCommand>(&config.ipc.domain, topic, &args, &stops)
        }
        (s, _) if s == proto::MODE_COMMAND.service => {
            run::<proto::ModeCommand>(&config.ipc.domain, topic, &args, &stops)
        }
        (s, _) if s == proto::LINK_STATUS.service => {
            run::<proto::LinkStatus>(&config.ipc.domain, topic, &args, &stops)
        }
        (s, _) if s == proto::HAND_DEVICE.service || s == proto::MASTER_HAND.service => {
            run::<proto::HandState>(&config.ipc.domain, topic, &args, &stops)
        }
        _ => run::<proto::SupervisorStatus>(&config.ipc.domain, topic, &args, &stops),
    };
    mbfc_rt::lifecycle::exit("mbfc topic echo", result, EXIT_FAILURE)
}

/// Why `mbfc topic echo` stopped short.
#[derive(Debug, thiserror::Error)]
enum EchoError {
    #[error(transparent)]
    Ipc(#[from] proto::ProtocolError),
    #[error("receive: {0}")]
    Receive(#[source] iceoryx2::port::ReceiveError),
    #[error(
        "no message on {topic} in ipc domain {domain:?} within {wait_s} s ({}); \
         is the system running in this domain (--config, --set ipc.domain=NAME)? \
         --wait SECONDS waits longer, --wait 0 forever",
        match publishers {
            0 => "nothing publishes it".to_string(),
            n => format!("{n} publisher(s), none sent anything"),
        }
    )]
    Silent {
        topic: &'static str,
        domain: String,
        wait_s: f64,
        publishers: usize,
    },
}

fn run<T>(
    domain: &str,
    topic: &proto::Topic,
    args: &EchoArgs,
    stops: &Stops,
) -> Result<(), EchoError>
where
    T: ZeroCopySend + Debug + Copy + Sequenced + 'static,
{
    let cfg = proto::ipc_config(domain)?;
    let node = proto::create_node(&cfg, "mbfc-topic-echo")?;
    let subscriber = proto::subscriber::<T>(&node, topic, proto::Reading::Every)?;
    // A second handle on the same service, for its publisher count when nothing arrives.
    let service = proto::open_topic::<T>(&node, topic)?;
    let start = Instant::now();
    let (mut received, mut gaps, mut missing, mut out_of_order) = (0u64, 0u64, 0u64, 0u64);
    let (mut first, mut last): (Option<u64>, Option<u64>) = (None, None);
    'outer: loop {
        if stops.stop_requested() {
            break;
        }
        while let Some(sample) = subscriber.receive().map_err(EchoError::Receive)? {
            let msg: T = *sample;
            let seq = msg.seq();
            if let Some(prev) = last {
                if seq <= prev {
                    out_of_order += 1;
                } else if seq > prev + 1 {
                    gaps += 1;
                    missing += seq - prev - 1;
                }
            }
            first.get_or_insert(seq);
            last = Some(seq);
            received += 1;
            if !args.summary {
                println!("{msg:?}");
            }
            if args.count.is_some_and(|n| received >= n) {
                break 'outer;
            }
        }
        if args
            .duration
            .is_some_and(|d| start.elapsed() >= d.duration())
        {
            break;
        }
        if received == 0 && args.wait > 0.0 && start.elapsed().as_secs_f64() >= args.wait {
            let publishers = service.dynamic_config().number_of_publishers();
            return Err(EchoError::Silent {
                topic: topic.log_topic,
                domain: domain.to_string(),
                wait_s: args.wait,
                publishers,
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if args.summary {
        println!(
            "{{\"topic\":\"{}\",\"received\":{received},\"first_seq\":{},\"last_seq\":{},\"gaps\":{gaps},\"missing\":{missing},\"out_of_order\":{out_of_order}}}",
            topic.log_topic,
            first.map_or("null".to_string(), |v| v.to_string()),
            last.map_or("null".to_string(), |v| v.to_string()),
        );
    }
    Ok(())
}
