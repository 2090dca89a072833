//! The typed decoder against the generic one followed by a lookup by name
//! (what `mbfc replay` and `mbfc report` did before): the same values, to
//! the bit, and the same refusals, on logged messages, on damaged bytes and
//! under schemas that number, type or name fields otherwise.

use crate::decode::{self, Message, Value};
use crate::schema::{FieldDesc, Kind, MessageDesc};
use crate::typed::{Plan, Typed};
use crate::*;
use mbfc_protocol::wire::{FieldMut, Fields};
use mbfc_protocol::{ForceCommand, ModeCommand, ServoState};

/// The lookup by name the readers did: integers `as_u64` else 0, floats
/// `as_f64` else `fill`, arrays element by element else `fill`.
fn by_name<T: Typed>(desc: &MessageDesc, m: &Message, fill: f64) -> T {
    let mut out = T::default();
    for (name, access) in T::FIELDS_MUT {
        let v = m.get(desc, name);
        let int = || v.and_then(Value::as_u64).unwrap_or(0);
        match access(&mut out) {
            FieldMut::U8(o) => *o = int() as u8,
            FieldMut::U32(o) => *o = int() as u32,
            FieldMut::U64(o) => *o = int(),
            FieldMut::F64(o) => *o = v.and_then(Value::as_f64).unwrap_or(fill),
            FieldMut::F64s(a) => {
                for (i, o) in a.iter_mut().enumerate() {
                    *o = match v {
                        Some(Value::List(l)) => l.get(i).and_then(Value::as_f64).unwrap_or(fill),
                        _ => fill,
                    };
                }
            }
            other => panic!("{name}: no logged message has {other:?}"),
        }
    }
    out
}

/// Every bit of `t` (as exact doubles): NaN payloads included.
fn bits<T: Logged>(t: &T) -> Vec<u8> {
    Encoder::new(FloatWidth::F64)
        .encode(t)
        .expect("encodes")
        .to_vec()
}

fn both<T: Typed + Logged>(desc: &MessageDesc, bytes: &[u8], fill: f64) -> (Option<T>, Option<T>) {
    let generic = decode::decode(desc, bytes)
        .ok()
        .map(|m| by_name::<T>(desc, &m, fill));
    let typed = Plan::<T>::new(desc, fill).decode(bytes).ok();
    (generic, typed)
}

/// Both decoders agree; whether they decoded.
fn assert_same<T: Typed + Logged>(desc: &MessageDesc, bytes: &[u8], fill: f64, what: &str) -> bool {
    let (g, t) = both::<T>(desc, bytes, fill);
    match (g, t) {
        (None, None) => false,
        (Some(g), Some(t)) => {
            assert_eq!(bits(&g), bits(&t), "{what}: the values differ");
            true
        }
        (g, t) => panic!(
            "{what}: generic {} , typed {}",
            if g.is_some() { "decodes" } else { "refuses" },
            if t.is_some() { "decodes" } else { "refuses" }
        ),
    }
}

/// A small deterministic generator (xorshift64*).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn f64(&mut self) -> f64 {
        match self.below(6) {
            0 => f64::NAN,
            1 => f64::from_bits(self.next()),
            2 => -0.0,
            3 => f64::INFINITY,
            _ => (self.next() as f64 / u64::MAX as f64 - 0.5) * 1e3,
        }
    }
}

/// A message with every field random (NaN, infinities and −0 among the floats).
fn random<T: Fields + Default>(r: &mut Rng) -> T {
    let mut m = T::default();
    for (name, access) in T::FIELDS_MUT {
        match access(&mut m) {
            FieldMut::U8(v) => *v = (r.next() >> r.below(64)) as u8,
            FieldMut::U32(v) => *v = (r.next() >> r.below(64)) as u32,
            FieldMut::U64(v) => *v = r.next() >> r.below(64),
            FieldMut::F64(v) => *v = r.f64(),
            FieldMut::F64s(a) => a.iter_mut().for_each(|v| *v = r.f64()),
            other => panic!("{name}: no logged message has {other:?}"),
        }
    }
    m
}

fn state(r: &mut Rng) -> ServoState {
    random(r)
}

fn command(r: &mut Rng) -> ForceCommand {
    random(r)
}

fn field_names(desc: &MessageDesc) -> Vec<&str> {
    let mut v: Vec<&str> = desc.fields.iter().map(|f| f.name.as_str()).collect();
    v.sort_unstable();
    v
}

fn target_names<T: Typed>() -> Vec<&'static str> {
    let mut v: Vec<&str> = T::FIELDS_MUT.iter().map(|(n, _)| *n).collect();
    v.sort_unstable();
    v
}

#[test]
fn every_field_of_the_schemas_has_its_target() {
    let f = FloatWidth::F32;
    assert_eq!(
        target_names::<ServoState>(),
        field_names(&schema::<ServoState>(f).desc)
    );
    assert_eq!(
        target_names::<ForceCommand>(),
        field_names(&schema::<ForceCommand>(f).desc)
    );
    assert_eq!(
        target_names::<ModeCommand>(),
        field_names(&schema::<ModeCommand>(f).desc)
    );
}

#[test]
fn a_logged_message_decodes_back_to_its_value_to_the_bit() {
    let mut r = Rng(0x5eed);
    for _ in 0..200 {
        let mut s = state(&mut r);
        // The readings as the robot I/O reads them: f32s.
        let as_read = |v: f64| f64::from(v as f32);
        s.q = s.q.map(as_read);
        s.qd = s.qd.map(as_read);
        s.fe = s.fe.map(as_read);
        let c = command(&mut r);
        let m = ModeCommand {
            seq: r.next(),
            t_ns: r.next(),
            request: r.next() as u8,
            controller: r.next() as u8,
        };
        for floats in [FloatWidth::F64, FloatWidth::F32] {
            let mut enc = Encoder::new(floats);
            let desc = schema::<ServoState>(floats).desc;
            let bytes = encode(&mut enc, &s).unwrap().to_vec();
            let back = Plan::<ServoState>::new(&desc, 0.0).decode(&bytes).unwrap();
            if floats == FloatWidth::F64 {
                assert_eq!(bits(&back), bits(&s));
            }
            // The readings are whole at either width.
            assert_eq!(back.q.map(f64::to_bits), s.q.map(f64::to_bits));
            assert_eq!(back.qd.map(f64::to_bits), s.qd.map(f64::to_bits));
            assert_eq!(back.fe.map(f64::to_bits), s.fe.map(f64::to_bits));
            assert_same::<ServoState>(&desc, &bytes, 0.0, "a state");
            assert_same::<ServoState>(&desc, &bytes, f64::NAN, "a state, NaN fill");

            let desc = schema::<ForceCommand>(floats).desc;
            let bytes = encode(&mut enc, &c).unwrap().to_vec();
            let back = Plan::<ForceCommand>::new(&desc, 0.0)
                .decode(&bytes)
                .unwrap();
            assert_eq!(back.fd.map(f64::to_bits), c.fd.map(f64::to_bits));
            assert_eq!(back.e_in.to_bits(), c.e_in.to_bits());
            assert_same::<ForceCommand>(&desc, &bytes, 0.0, "a command");

            let desc = schema::<ModeCommand>(floats).desc;
            let bytes = encode(&mut enc, &m).unwrap().to_vec();
            let back = Plan::<ModeCommand>::new(&desc, 0.0).decode(&bytes).unwrap();
            assert_eq!(back, m);
        }
    }
}

/// Both float widths, one round each.
fn alternate(round: u32) -> FloatWidth {
    if round.is_multiple_of(2) {
        FloatWidth::F32
    } else {
        FloatWidth::F64
    }
}

#[test]
fn damaged_bytes_give_the_generic_decoders_values_or_its_refusal() {
    let mut r = Rng(0xbad_b17);
    let mut decoded = [0u32; 2];
    for round in 0..3000 {
        let floats = alternate(round);
        let mut enc = Encoder::new(floats);
        let (desc, mut bytes, is_state) = if round % 3 == 0 {
            let c = command(&mut r);
            (
                schema::<ForceCommand>(floats).desc,
                encode(&mut enc, &c).unwrap().to_vec(),
                false,
            )
        } else {
            let s = state(&mut r);
            (
                schema::<ServoState>(floats).desc,
                encode(&mut enc, &s).unwrap().to_vec(),
                true,
            )
        };
        for _ in 0..1 + r.below(3) {
            match r.below(5) {
                0 | 1 => {
                    let at = r.below(bytes.len());
                    bytes[at] ^= 1 << r.below(8);
                }
                2 => bytes.truncate(r.below(bytes.len() + 1)),
                3 => {
                    let at = r.below(bytes.len() + 1);
                    bytes.insert(at, r.next() as u8);
                }
                _ => {
                    let at = r.below(bytes.len() + 1);
                    let piece: Vec<u8> = bytes[r.below(bytes.len() + 1)..].to_vec();
                    bytes.splice(at..at, piece);
                }
            }
            if bytes.is_empty() {
                break;
            }
        }
        let fill = if round % 5 == 0 { f64::NAN } else { 0.0 };
        let what = format!("round {round}");
        let ok = if is_state {
            assert_same::<ServoState>(&desc, &bytes, fill, &what)
        } else {
            assert_same::<ForceCommand>(&desc, &bytes, fill, &what)
        };
        decoded[ok as usize] += 1;
    }
    assert!(
        decoded.iter().all(|n| *n > 300),
        "refused and decoded both tried: {decoded:?}"
    );
}

/// A schema's field changed: another type, number, name or repetition.
fn altered(desc: &MessageDesc, r: &mut Rng) -> MessageDesc {
    let mut d = desc.clone();
    let n = d.fields.len();
    for _ in 0..1 + r.below(4) {
        let i = r.below(n);
        let f: &mut FieldDesc = &mut d.fields[i];
        match r.below(6) {
            0 => {
                f.kind = match r.below(8) {
                    0 => Kind::Uint32,
                    1 => Kind::Uint64,
                    2 => Kind::Sint64,
                    3 => Kind::Bool,
                    4 => Kind::Float,
                    5 => Kind::Double,
                    6 => Kind::String,
                    _ => Kind::Enum("E".into()),
                }
            }
            1 => f.repeated = !f.repeated,
            2 => f.number = 1 + r.below(n + 2) as u32,
            3 => f.number = 300 + r.below(3) as u32,
            4 => {
                let j = r.below(n);
                let name = d.fields[j].name.clone();
                d.fields[i].name = name;
            }
            _ => {
                let j = r.below(n);
                d.fields.swap(i, j);
            }
        }
    }
    d
}

#[test]
fn schemas_that_differ_from_the_protocols_give_the_lookups_values() {
    let mut r = Rng(0x0dd_5c4e);
    let mut decoded = [0u32; 2];
    for round in 0..2000 {
        let floats = alternate(round);
        let mut enc = Encoder::new(floats);
        let s = state(&mut r);
        let bytes = encode(&mut enc, &s).unwrap().to_vec();
        let desc = altered(&schema::<ServoState>(floats).desc, &mut r);
        let ok = assert_same::<ServoState>(&desc, &bytes, 0.0, &format!("round {round}"));
        assert_same::<ServoState>(&desc, &bytes, f64::NAN, &format!("round {round}, NaN"));
        decoded[ok as usize] += 1;
    }
    assert!(
        decoded.iter().all(|n| *n > 100),
        "refused and decoded both tried: {decoded:?}"
    );
    // A schema without a field: it is the fill.
    let mut desc = schema::<ServoState>(FloatWidth::F64).desc;
    desc.fields
        .retain(|f| f.name != "energy_j" && f.name != "tau");
    let s = state(&mut Rng(3));
    let bytes = bits(&s);
    let back = Plan::<ServoState>::new(&desc, f64::NAN)
        .decode(&bytes)
        .unwrap();
    assert!(back.energy_j.is_nan() && back.tau.iter().all(|v| v.is_nan()));
    assert_eq!(back.seq, s.seq);
}
