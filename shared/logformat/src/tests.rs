//! The encoder against the decoder, both through the schema the file carries.

use crate::decode::{Message, Value, decode};
use crate::schema::{Kind, parse_descriptor_set};
use crate::*;
use mbfc_protocol::{Percentiles, ServoMode, fault};

fn round_trip<T: Logged>(msg: &T, floats: FloatWidth) -> (MessageDesc, Message) {
    let schema = schema::<T>(floats);
    let desc = parse_descriptor_set(&schema.data, &schema.name).expect("the schema parses");
    assert_eq!(
        desc, schema.desc,
        "the descriptor set says what the walk found"
    );
    let mut enc = Encoder::new(floats);
    let bytes = crate::encode(&mut enc, msg).expect("encodes").to_vec();
    (desc.clone(), decode(&desc, &bytes).expect("decodes"))
}

fn state() -> ServoState {
    ServoState {
        seq: 41,
        t_ns: 12_345_678_901_234,
        cmd_age_ms: f64::INFINITY,
        energy_j: f64::NAN,
        faults: fault::FORCE_LIMIT | fault::WORKSPACE,
        mode: ServoMode::Fault as u8,
        controller: 1,
        dof: 2,
        task_dim: 2,
        q: [0.1, 1.2, 0.0, 0.0, 0.0, 0.0, -1e-300],
        x: [0.25000000000000006, 0.4, 0.0],
        fe: [-1.5, 7e22, 0.0],
        ..ServoState::default()
    }
}

#[test]
fn schema_names_carry_the_protocol_version() {
    let s = schema::<ServoState>(FloatWidth::F32);
    assert_eq!(s.name, "mbfc.v4.ServoState");
    assert_eq!(
        schema::<GapEvent>(FloatWidth::F32).name,
        "mbfc.v1.LoggerGap"
    );
    // Field names and order are the Rust struct's.
    let names: Vec<&str> = s.desc.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        &names[..5],
        ["seq", "t_ns", "cmd_seq", "lateness_ns", "compute_ns"]
    );
    assert_eq!(names.last(), Some(&"io_fault"));
    // The readings are f32 as the robot I/O read them: a float holds them whole.
    for reading in ["q", "qd", "fe"] {
        let f = s.desc.field(reading).unwrap();
        assert!(f.repeated && f.kind == Kind::Float, "{reading}");
    }
    let tau = s.desc.field("tau").unwrap();
    assert!(tau.repeated && tau.kind == Kind::Float);
    assert_eq!(
        s.desc.field("mode").unwrap().kind,
        Kind::Enum("ServoMode".into())
    );
    let modes = s.desc.enum_named("ServoMode").unwrap();
    assert_eq!(modes.name_of(2), Some("SAFE_STOP"));
    let f64s = schema::<ServoState>(FloatWidth::F64);
    assert_eq!(f64s.desc.field("q").unwrap().kind, Kind::Double);
}

#[test]
fn a_state_round_trips_exactly_as_f64_and_to_f32_precision_as_f32() {
    let s = state();
    let (desc, m) = round_trip(&s, FloatWidth::F64);
    assert_eq!(m.get(&desc, "seq"), Some(&Value::U(41)));
    assert_eq!(m.get(&desc, "t_ns"), Some(&Value::U(12_345_678_901_234)));
    assert_eq!(m.get(&desc, "mode"), Some(&Value::Enum(3)));
    let floats = |name: &str| -> Vec<f64> {
        match m.get(&desc, name) {
            Some(Value::List(v)) => v.iter().map(|x| x.as_f64().unwrap()).collect(),
            other => panic!("{name}: {other:?}"),
        }
    };
    assert_eq!(floats("q"), s.q.to_vec());
    assert_eq!(floats("x"), s.x.to_vec());
    assert_eq!(floats("fe"), s.fe.to_vec());
    assert!(matches!(m.get(&desc, "energy_j"), Some(Value::F(v)) if v.is_nan()));
    assert_eq!(m.get(&desc, "cmd_age_ms"), Some(&Value::F(f64::INFINITY)));

    let (desc, m) = round_trip(&s, FloatWidth::F32);
    let Some(Value::List(x)) = m.get(&desc, "x") else {
        panic!("x")
    };
    let x0 = x[0].as_f64().unwrap();
    assert!((x0 - 0.25).abs() < 1e-7, "{x0}");
    assert_eq!(m.get(&desc, "cmd_age_ms"), Some(&Value::F(f64::INFINITY)));
}

#[test]
fn nested_messages_strings_and_enums_round_trip() {
    let timing = TimingReport {
        seq: 3,
        lateness: Percentiles {
            p50: 1,
            p90: 2,
            p99: 3,
            p999: 400_000,
            max: 5,
        },
        ..TimingReport::default()
    };
    let (desc, m) = round_trip(&timing, FloatWidth::F32);
    let Some(Value::Msg(l)) = m.get(&desc, "lateness") else {
        panic!("lateness")
    };
    let Kind::Message(pdesc) = &desc.field("lateness").unwrap().kind else {
        panic!("a nested message")
    };
    assert_eq!(l.get(pdesc, "p999"), Some(&Value::U(400_000)));

    let mut status = SupervisorStatus {
        state: 3,
        ..SupervisorStatus::default()
    };
    let reason = "force > 120 N — é \"quoted\"";
    status.set_reason(reason);
    let (desc, m) = round_trip(&status, FloatWidth::F32);
    assert_eq!(m.get(&desc, "reason"), Some(&Value::S(reason.to_string())));
    assert!(
        desc.field("reason_len").is_none(),
        "the text says its length"
    );
    assert_eq!(m.get(&desc, "state"), Some(&Value::Enum(3)));
    assert_eq!(
        desc.enum_named("SystemState").unwrap().name_of(3),
        Some("FAULT")
    );

    let gap = GapEvent {
        seq: 1,
        t_ns: 5,
        kind: GapKind::Restart,
        topic: "/servo/state",
        expected_seq: 9,
        got_seq: 0,
        missing: 0,
        logger_dropped: 0,
        detected_ns: 6,
    };
    let (desc, m) = round_trip(&gap, FloatWidth::F32);
    assert_eq!(m.get(&desc, "kind"), Some(&Value::Enum(1)));
    assert_eq!(
        m.get(&desc, "topic"),
        Some(&Value::S("/servo/state".into()))
    );
    let (desc, m) = round_trip(
        &ModeCommand {
            request: 5,
            controller: 3,
            ..ModeCommand::default()
        },
        FloatWidth::F32,
    );
    let requests = desc.enum_named("ModeRequest").unwrap();
    assert_eq!(requests.name_of(0), Some("UNSET"), "proto3 wants a 0");
    assert_eq!(requests.name_of(5), Some("SELECT_CONTROLLER"));
    assert_eq!(m.get(&desc, "controller"), Some(&Value::Enum(3)));
}

#[test]
fn encoding_reuses_its_buffer() {
    let mut enc = Encoder::new(FloatWidth::F32);
    let s = state();
    let len = enc.encode(&s).unwrap().len();
    let ptr = enc.encode(&s).unwrap().as_ptr();
    for _ in 0..100 {
        assert_eq!(enc.encode(&s).unwrap().as_ptr(), ptr);
    }
    // 21 varints, 7 floats, 9 packed arrays of 41 floats in all.
    assert!(len > 150 && len < 320, "{len}");
    // The log is the encoder's bytes: ServoState has no field kept exact.
    assert_eq!(crate::encode(&mut enc, &s).unwrap().len(), len);
    // The master's command, computed in f64, is: its 10 core inputs as doubles.
    let cmd = ForceCommand {
        fd: [1.0 / 3.0; 3],
        x_master: [0.1; 3],
        xd_master: [0.2; 3],
        e_in: 0.3,
        ..ForceCommand::default()
    };
    let as_f32 = enc.encode(&cmd).unwrap().len();
    assert_eq!(
        crate::encode(&mut enc, &cmd).unwrap().len(),
        as_f32 + 10 * 4
    );
    let desc = crate::schema::<ForceCommand>(FloatWidth::F32).desc;
    for name in crate::FORCE_COMMAND_EXACT {
        assert_eq!(desc.field(name).unwrap().kind, Kind::Double, "{name}");
    }
}

#[test]
fn a_hand_state_round_trips_with_its_source_as_an_enum() {
    use mbfc_protocol::{HandSource, HandState};
    let s = schema::<HandState>(FloatWidth::F32);
    assert_eq!(s.name, "mbfc.v1.HandState");
    let names: Vec<&str> = s.desc.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "seq",
            "t_ns",
            "force_seq",
            "task_dim",
            "source",
            "x",
            "xd",
            "force",
            "e_in",
            "e_out",
            "e_diss",
            "peer_e_in"
        ]
    );
    let sources = s.desc.enum_named("HandSource").unwrap();
    assert_eq!(sources.name_of(0), Some("SIMULATED"));
    assert_eq!(sources.name_of(1), Some("DEVICE"));

    let hand = HandState {
        seq: 7,
        t_ns: 99_000_000_123,
        force_seq: 6,
        task_dim: 2,
        source: HandSource::Device as u8,
        x: [0.61, -0.125, 0.0],
        xd: [1e-3, f64::NAN, 0.0],
        force: [-4.87, 0.5, 0.0],
        e_in: 0.25,
        e_out: 0.125,
        e_diss: 1e-9,
        peer_e_in: 0.3,
    };
    let (desc, m) = round_trip(&hand, FloatWidth::F64);
    assert_eq!(m.get(&desc, "seq"), Some(&Value::U(7)));
    assert_eq!(m.get(&desc, "t_ns"), Some(&Value::U(99_000_000_123)));
    assert_eq!(m.get(&desc, "force_seq"), Some(&Value::U(6)));
    assert_eq!(
        m.get(&desc, "source"),
        Some(&Value::Enum(HandSource::Device as i32))
    );
    let floats = |name: &str| -> Vec<f64> {
        match m.get(&desc, name) {
            Some(Value::List(v)) => v.iter().map(|x| x.as_f64().unwrap()).collect(),
            other => panic!("{name}: {other:?}"),
        }
    };
    assert_eq!(floats("x"), hand.x.to_vec());
    assert_eq!(floats("force"), hand.force.to_vec());
    assert!(floats("xd")[1].is_nan(), "NaN is kept");
    assert_eq!(m.get(&desc, "e_diss"), Some(&Value::F(1e-9)));
    assert_eq!(m.get(&desc, "peer_e_in"), Some(&Value::F(0.3)));
}

#[test]
fn every_data_channel_is_its_protocol_topic_under_its_types_schema() {
    use mbfc_protocol as p;
    let expected = [
        (&p::SERVO_STATE, "mbfc.v4.ServoState"),
        (&p::SERVO_TIMING, "mbfc.v1.TimingReport"),
        (&p::FORCE_COMMAND, "mbfc.v3.ForceCommand"),
        (&p::MODE_COMMAND, "mbfc.v1.ModeCommand"),
        (&p::SUPERVISOR_STATUS, "mbfc.v1.SupervisorStatus"),
        (&p::OPERATOR_COMMAND, "mbfc.v1.OperatorCommand"),
        (&p::LINK_STATUS, "mbfc.v2.LinkStatus"),
        (&p::HAND_DEVICE, "mbfc.v1.HandState"),
        (&p::MASTER_HAND, "mbfc.v1.HandState"),
    ];
    let schemas = data_schemas(FloatWidth::F32);
    assert_eq!(expected.len() + 1, N_DATA_CHANNELS, "and the gap records");
    for (i, (topic, schema)) in expected.iter().enumerate() {
        assert_eq!(DATA_TOPICS[i], topic.log_topic);
        assert_eq!(DATA_SERVICES[i], Some(topic.service));
        assert_eq!(schemas[i].name, *schema, "{}", topic.log_topic);
    }
    let last = N_DATA_CHANNELS - 1;
    assert_eq!((DATA_TOPICS[last], DATA_SERVICES[last]), (GAPS_TOPIC, None));
    assert_eq!(schemas[last].name, "mbfc.v1.LoggerGap");
}
