//! The encoding against serde_json: every message parses, fits its schema's
//! field list, and keeps its values.

use crate::fields::{JsonWriter, LogRecord, csv_columns, json_schema};
use crate::records::{GapEvent, GapKind};
use mbfc_protocol::{
    ForceCommand, ModeCommand, OperatorCommand, Percentiles, ServoMode, ServoState,
    SupervisorStatus, TimingReport, fault, flag,
};
use serde_json::Value;
use std::collections::BTreeSet;

fn parse(bytes: &[u8]) -> Value {
    serde_json::from_slice(bytes)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(bytes)))
}

/// The message's keys are exactly the schema's properties (less `nonfinite`
/// when nothing was left out), every required one is there, and nested
/// objects are described the same way.
fn fits_schema(msg: &Value, schema: &Value) {
    assert_eq!(schema["type"], "object");
    assert_eq!(schema["additionalProperties"], false);
    let props = schema["properties"].as_object().expect("properties");
    let keys: BTreeSet<&str> = msg
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    for k in &keys {
        assert!(props.contains_key(*k), "{k} is not in the schema");
    }
    for r in schema["required"].as_array().unwrap() {
        assert!(keys.contains(r.as_str().unwrap()), "required {r} missing");
    }
    for (name, p) in props {
        assert!(
            p["description"].as_str().is_some_and(|d| !d.is_empty()),
            "{name} has no description"
        );
        if p["type"] == "object" {
            fits_schema(&msg[name], p);
        }
    }
}

fn check<R: LogRecord>(r: &R) -> Value {
    let schema: Value = serde_json::from_str(&json_schema::<R>()).expect("schema is JSON");
    assert_eq!(
        schema["$schema"],
        "https://json-schema.org/draft/2020-12/schema"
    );
    assert_eq!(schema["title"], R::SCHEMA_NAME);
    let mut w = JsonWriter::new();
    let msg = parse(w.encode(r));
    fits_schema(&msg, &schema);
    msg
}

fn state() -> ServoState {
    ServoState {
        seq: 41,
        t_ns: 12_345_678_901_234,
        cmd_age_ms: 1.5,
        energy_j: -3.4e-4,
        faults: fault::FORCE_LIMIT | fault::WORKSPACE,
        flags: flag::SIMULATED,
        mode: ServoMode::Fault as u8,
        controller: 1,
        dof: 2,
        task_dim: 2,
        q: [0.1, 1.2, 0.0, 0.0, 0.0, 0.0],
        x: [0.25000000000000006, 0.4, 0.0],
        fe: [-1e-300, 7e22, 0.0],
        ..ServoState::default()
    }
}

#[test]
fn every_record_type_fits_its_schema() {
    let m = check(&state());
    assert_eq!(m["seq"], 41);
    assert_eq!(m["timestamp"]["sec"], 12_345);
    assert_eq!(m["timestamp"]["nsec"], 678_901_234);
    assert_eq!(m["mode_name"], "fault");
    assert_eq!(m["controller_name"], "point-mass");
    assert_eq!(
        m["fault_names"],
        serde_json::json!(["force-limit", "workspace"])
    );
    assert_eq!(m["flag_names"], serde_json::json!(["simulated"]));
    // Exact by default: the shortest text that reads back to the same f64.
    assert_eq!(m["x"][0].as_f64().unwrap(), 0.25000000000000006);
    assert_eq!(m["fe"][0].as_f64().unwrap(), -1e-300);
    assert_eq!(m["fe"][1].as_f64().unwrap(), 7e22);
    assert!(m.get("nonfinite").is_none());

    let timing = TimingReport {
        seq: 3,
        lateness: Percentiles {
            p50: 1,
            p90: 2,
            p99: 3,
            p999: 4,
            max: 5,
        },
        ..TimingReport::default()
    };
    let m = check(&timing);
    assert_eq!(m["lateness"]["p999"], 4);
    check(&ForceCommand {
        fd: [1.0, -2.5, 0.0],
        ..ForceCommand::default()
    });
    let m = check(&ModeCommand {
        request: 5,
        controller: 3,
        ..ModeCommand::default()
    });
    assert_eq!(
        (&m["request_name"], &m["controller_name"]),
        (&Value::from("select-controller"), &Value::from("p2"))
    );
    let m = check(&OperatorCommand {
        seq: 2,
        request: 1,
        ..OperatorCommand::default()
    });
    assert_eq!(m["request_name"], "enable");
    let mut status = SupervisorStatus {
        state: 3,
        alive: 0b101,
        ..SupervisorStatus::default()
    };
    status.set_reason("force > 120 N");
    let m = check(&status);
    assert_eq!(m["state_name"], "Fault");
    assert_eq!(m["alive_names"], serde_json::json!(["servo", "logger"]));
    assert_eq!(m["reason"], "force > 120 N");
    let m = check(&GapEvent {
        seq: 1,
        t_ns: 5,
        kind: GapKind::Restart,
        topic: "/servo/state",
        expected_seq: 9,
        got_seq: 0,
        missing: 0,
        logger_dropped: 0,
        detected_ns: 6,
    });
    assert_eq!(m["kind"], "restart");
}

#[test]
fn unknown_enum_codes_are_named_unknown() {
    let m = check(&ServoState {
        mode: 200,
        controller: 9,
        ..state()
    });
    assert_eq!(
        (&m["mode_name"], &m["controller_name"]),
        (&Value::from("unknown"), &Value::from("unknown"))
    );
}

#[test]
fn strings_are_escaped() {
    let mut status = SupervisorStatus::default();
    let reason = "a \"quoted\" \\ back\tslash\n\u{1} é ✓";
    status.set_reason(reason);
    let m = check(&status);
    assert_eq!(m["reason"], reason);
}

#[test]
fn non_finite_floats_are_left_out_and_named() {
    let s = ServoState {
        cmd_age_ms: f64::INFINITY,
        energy_j: f64::NAN,
        fe: [0.0, f64::NEG_INFINITY, 0.0],
        ..state()
    };
    let m = check(&s);
    for k in ["cmd_age_ms", "energy_j", "fe"] {
        assert!(m.get(k).is_none(), "{k} written: {m}");
    }
    assert_eq!(
        m["nonfinite"],
        serde_json::json!(["cmd_age_ms", "energy_j", "fe"])
    );
    assert!(m["fd"].is_array());
}

#[test]
fn float_digits_round_to_significant_digits() {
    let s = ServoState {
        q: [
            0.18081568868974152,
            -1.6627626455231852e-7,
            123456.789012345,
            0.0,
            -0.0,
            1.0,
        ],
        ..state()
    };
    let mut w = JsonWriter::with_float_digits(9);
    let text = String::from_utf8(w.encode(&s).to_vec()).unwrap();
    assert!(
        text.contains("\"q\":[0.180815689,-1.66276265e-7,123456.789,0.0,-0.0,1.0]"),
        "{text}"
    );
    let m = parse(text.as_bytes());
    for (i, v) in s.q.iter().enumerate() {
        let got = m["q"][i].as_f64().unwrap();
        assert!((got - v).abs() <= v.abs() * 1e-8, "{got} vs {v}");
    }
    // Integers are never rounded.
    assert_eq!(m["t_ns"], 12_345_678_901_234u64);
}

#[test]
fn csv_columns_follow_the_field_order() {
    let cols: Vec<String> = csv_columns::<ServoState>()
        .into_iter()
        .map(|c| c.header)
        .collect();
    assert_eq!(
        &cols[..5],
        ["seq", "t_ns", "timestamp.sec", "timestamp.nsec", "cmd_seq"]
    );
    assert!(cols.contains(&"q[5]".to_string()) && cols.contains(&"fd[2]".to_string()));
    let timing: Vec<String> = csv_columns::<TimingReport>()
        .into_iter()
        .map(|c| c.header)
        .collect();
    assert!(timing.contains(&"lateness.p999".to_string()), "{timing:?}");
}

#[test]
fn encoding_a_state_allocates_nothing_once_warm() {
    // The buffer is reused: its capacity settles after the first message.
    let mut w = JsonWriter::with_float_digits(9);
    let s = state();
    let len = w.encode(&s).len();
    let ptr = w.encode(&s).as_ptr();
    for _ in 0..100 {
        assert_eq!(w.encode(&s).as_ptr(), ptr);
    }
    assert!(len > 500);
}

#[test]
fn a_full_write_queue_drops_whole_messages_and_records_them_as_one_gap() {
    use crate::seq::SeqTracker;
    use crate::sink::Item;
    use crate::{Queue, WriterGone};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};

    let (tx, rx) = std::sync::mpsc::sync_channel(4);
    let in_flight = Arc::new(AtomicUsize::new(0));
    let mut q = Queue {
        tx,
        in_flight: in_flight.clone(),
        capacity: 4,
        gap_records: 0,
    };
    let mut t = SeqTracker::new("/servo/state");
    let offer = |q: &mut Queue, t: &mut SeqTracker, seq: u64| -> Result<(), WriterGone> {
        let msg = ServoState {
            seq,
            t_ns: 1000 + seq,
            ..ServoState::default()
        };
        q.offer(t, seq, msg.t_ns, Item::State(msg))
    };
    // The writer is stuck: four fit, six are dropped.
    for seq in 0..10 {
        assert!(offer(&mut q, &mut t, seq).is_ok());
    }
    assert_eq!((t.stats.written, t.stats.queue_dropped), (4, 6));
    // The writer catches up.
    let mut taken = Vec::new();
    while let Ok(item) = rx.try_recv() {
        in_flight.fetch_sub(1, Ordering::Relaxed);
        taken.push(item.seq());
    }
    assert_eq!(taken, [0, 1, 2, 3]);
    assert!(offer(&mut q, &mut t, 10).is_ok());
    let gap = match rx.try_recv() {
        Ok(Item::Gap(g)) => g,
        other => panic!("expected the gap record first, got {other:?}"),
    };
    assert_eq!(
        (
            gap.expected_seq,
            gap.got_seq,
            gap.missing,
            gap.logger_dropped
        ),
        (4, 10, 6, 6)
    );
    assert_eq!(
        gap.t_ns, 1010,
        "logged at the time of the message after the gap"
    );
    assert!(matches!(rx.try_recv(), Ok(Item::State(s)) if s.seq == 10));
    assert_eq!((t.stats.gaps, t.stats.missing), (1, 6));
    // A writer that died is noticed.
    drop(rx);
    assert!(offer(&mut q, &mut t, 11).is_err());
}
