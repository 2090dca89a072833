//! Reading a run's MCAP log back (mbfc-logformat's reader, every CRC
//! checked), streaming: only what the report needs is kept, and the CSV
//! files are written as the messages go by. A log cut short (a SIGKILLed
//! logger) is read up to its last complete chunk; a damaged chunk is
//! skipped and reported as corruption, never read as data.

use crate::ReportError;
use mbfc_logformat::decode::{Message, Value};
use mbfc_logformat::read::{self, Channel, Integrity};
use mbfc_logformat::schema::{Kind, MessageDesc};
use mbfc_logformat::typed::Decoder;
use mbfc_logformat::{DATA_TOPICS, GAPS_TOPIC, GapKind};
use mbfc_protocol::ServoState;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

pub const STATE_TOPIC: &str = mbfc_protocol::SERVO_STATE.log_topic;
pub const STATUS_TOPIC: &str = mbfc_protocol::SUPERVISOR_STATUS.log_topic;
pub const TIMING_TOPIC: &str = mbfc_protocol::SERVO_TIMING.log_topic;

/// What the report keeps of one ServoState.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateRow {
    pub seq: u64,
    pub t_ns: u64,
    pub lateness_ns: u64,
    pub compute_ns: u64,
    pub skipped_periods: u64,
    pub mode: u8,
    pub controller: u8,
    pub faults: u32,
    /// Joints and task-space axes in use; 0 in the servo's last message
    /// (torque off, no robot data).
    pub dof: u8,
    pub task_dim: u8,
    pub x: [f64; 2],
    pub xd: [f64; 2],
    pub fd: [f64; 2],
    pub fe: [f64; 2],
    /// Joint torques commanded (zero with the torque off).
    pub tau: [f64; 2],
    pub energy_j: f64,
}

/// What the report keeps of one TimingReport (the servo's own ~1 s windows,
/// whose compute time includes publishing and notifying).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimingRow {
    pub window_cycles: u64,
    pub lateness_p999_ns: u64,
    pub lateness_max_ns: u64,
    pub compute_p999_ns: u64,
    pub compute_max_ns: u64,
    pub overruns: u64,
}

/// A SupervisorStatus whose state or reason differs from the one before.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusChange {
    pub t_ns: u64,
    pub state: u8,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq)]
pub struct GapRow {
    pub t_ns: u64,
    pub kind: String,
    pub topic: String,
    pub expected_seq: u64,
    pub got_seq: u64,
    pub missing: u64,
    pub logger_dropped: u64,
}

/// One channel of the log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChannelCount {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub first_seq: Option<u64>,
    pub last_seq: Option<u64>,
}

impl ChannelCount {
    /// A message with sequence number `seq` went by.
    fn saw(&mut self, seq: u64) {
        self.first_seq.get_or_insert(seq);
        self.last_seq = Some(seq);
    }
}

#[derive(Debug, Clone, Default)]
pub struct RunLog {
    pub path: PathBuf,
    /// Summary and footer present and intact (the logger finished the file).
    pub complete: bool,
    /// Why reading stopped before the end of the data, if it did.
    pub cut_short: Option<String>,
    /// Every CRC's verdict: damaged chunks, the spans read intact.
    pub integrity: Integrity,
    pub channels: Vec<ChannelCount>,
    pub states: Vec<StateRow>,
    pub status_messages: u64,
    pub status_changes: Vec<StatusChange>,
    pub gaps: Vec<GapRow>,
    pub timing: Vec<TimingRow>,
    /// Log times (Unix ns) of the first and last message read.
    pub first_t_ns: Option<u64>,
    pub last_t_ns: Option<u64>,
    pub csv_files: Vec<PathBuf>,
}

/// A decoded message with its schema, for lookups by field name.
struct Fields<'a> {
    desc: &'a MessageDesc,
    msg: &'a Message,
}

impl Fields<'_> {
    fn get(&self, key: &str) -> Option<&Value> {
        self.msg.get(self.desc, key)
    }

    fn u(&self, key: &str) -> u64 {
        self.get(key).and_then(Value::as_u64).unwrap_or(0)
    }

    fn s(&self, key: &str) -> String {
        match self.get(key) {
            Some(Value::S(s)) => s.clone(),
            _ => String::new(),
        }
    }

    fn nested(&self, key: &str) -> Option<Fields<'_>> {
        let f = self.desc.field(key)?;
        match (&f.kind, self.get(key)?) {
            (Kind::Message(d), Value::Msg(m)) => Some(Fields { desc: d, msg: m }),
            _ => None,
        }
    }
}

/// One CSV column: its header (`q[0]`, `lateness.p50`) and where its value is.
#[derive(Debug, Clone, PartialEq, Eq)]
struct CsvColumn {
    header: String,
    /// Field positions down the nesting, and an element index for arrays.
    path: Vec<usize>,
    index: Option<usize>,
}

/// The columns of a channel: its schema's fields in order, arrays one
/// column per element (as many as the first message has), nested messages
/// as `outer.inner`.
fn columns(desc: &MessageDesc, first: Option<&Message>) -> Vec<CsvColumn> {
    fn walk(
        desc: &MessageDesc,
        msg: Option<&Message>,
        prefix: &str,
        path: &[usize],
        out: &mut Vec<CsvColumn>,
    ) {
        for (i, f) in desc.fields.iter().enumerate() {
            let header = if prefix.is_empty() {
                f.name.clone()
            } else {
                format!("{prefix}.{}", f.name)
            };
            let mut p = path.to_vec();
            p.push(i);
            let value = msg.and_then(|m| m.values.get(i)).and_then(Option::as_ref);
            match (&f.kind, f.repeated) {
                (Kind::Message(d), false) => {
                    let inner = match value {
                        Some(Value::Msg(m)) => Some(m),
                        _ => None,
                    };
                    walk(d, inner, &header, &p, out);
                }
                (Kind::String, true) | (Kind::Message(_), true) => out.push(CsvColumn {
                    header,
                    path: p,
                    index: None,
                }),
                (_, true) => {
                    let n = match value {
                        Some(Value::List(l)) => l.len(),
                        _ => 0,
                    };
                    for k in 0..n {
                        out.push(CsvColumn {
                            header: format!("{header}[{k}]"),
                            path: p.clone(),
                            index: Some(k),
                        });
                    }
                }
                _ => out.push(CsvColumn {
                    header,
                    path: p,
                    index: None,
                }),
            }
        }
    }
    let mut out = Vec::new();
    walk(desc, first, "", &[], &mut out);
    out
}

fn lookup<'a>(msg: &'a Message, path: &[usize]) -> Option<&'a Value> {
    let (last, outer) = path.split_last()?;
    let mut m = msg;
    for i in outer {
        match m.values.get(*i)?.as_ref()? {
            Value::Msg(inner) => m = inner,
            _ => return None,
        }
    }
    m.values.get(*last)?.as_ref()
}

fn csv_cell(out: &mut String, desc_enum: Option<&str>, v: Option<&Value>) {
    let quote = |out: &mut String, text: &str| {
        if text.contains([',', '"', '\n', '\r']) {
            out.push('"');
            out.push_str(&text.replace('"', "\"\""));
            out.push('"');
        } else {
            out.push_str(text);
        }
    };
    let _ = desc_enum;
    match v {
        None => {}
        Some(Value::U(n)) => out.push_str(&n.to_string()),
        Some(Value::I(n)) => out.push_str(&n.to_string()),
        Some(Value::Enum(n)) => out.push_str(&n.to_string()),
        Some(Value::F(x)) => out.push_str(&format!("{x:?}")),
        Some(Value::B(b)) => out.push_str(if *b { "true" } else { "false" }),
        Some(Value::S(t)) => quote(out, t),
        Some(Value::List(items)) => {
            let joined: Vec<String> = items
                .iter()
                .map(|i| match i {
                    Value::S(s) => s.clone(),
                    other => format!("{other:?}"),
                })
                .collect();
            quote(out, &joined.join("|"));
        }
        Some(Value::Msg(_)) => {}
    }
}

/// `/servo/state` → `servo_state.csv`.
pub fn csv_name(topic: &str) -> String {
    let stem: String = topic
        .trim_start_matches('/')
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("{stem}.csv")
}

struct CsvOut {
    file: BufWriter<File>,
    path: PathBuf,
    columns: Vec<CsvColumn>,
    line: String,
}

impl CsvOut {
    fn create(dir: &Path, topic: &str, columns: Vec<CsvColumn>) -> Result<CsvOut, ReportError> {
        let path = dir.join(csv_name(topic));
        let file = File::create(&path).map_err(|e| ReportError::io(&path, e))?;
        let mut out = CsvOut {
            file: BufWriter::new(file),
            path,
            columns,
            line: String::new(),
        };
        let header: Vec<&str> = out.columns.iter().map(|c| c.header.as_str()).collect();
        out.line = header.join(",");
        out.flush_line()?;
        Ok(out)
    }

    fn row(&mut self, msg: &Message) -> Result<(), ReportError> {
        self.line.clear();
        for (i, c) in self.columns.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            let v = lookup(msg, &c.path);
            let v = match (v, c.index) {
                (Some(Value::List(l)), Some(k)) => l.get(k),
                (v, _) => v,
            };
            csv_cell(&mut self.line, None, v);
        }
        self.flush_line()
    }

    fn flush_line(&mut self) -> Result<(), ReportError> {
        self.line.push('\n');
        self.file
            .write_all(self.line.as_bytes())
            .map_err(|e| ReportError::io(&self.path, e))
    }
}

/// The standard channels, for header-only CSV files of topics without messages.
pub fn standard_channels() -> [&'static str; mbfc_logformat::N_DATA_CHANNELS] {
    DATA_TOPICS
}

impl StateRow {
    /// What the report keeps of `s` (the first two joints and axes).
    fn of(s: &ServoState) -> StateRow {
        let pair = |a: &[f64]| [a[0], a[1]];
        StateRow {
            seq: s.seq,
            t_ns: s.t_ns,
            lateness_ns: s.lateness_ns,
            compute_ns: s.compute_ns,
            skipped_periods: s.skipped_periods,
            mode: s.mode,
            controller: s.controller,
            faults: s.faults,
            dof: s.dof,
            task_dim: s.task_dim,
            x: pair(&s.x),
            xd: pair(&s.xd),
            fd: pair(&s.fd),
            fe: pair(&s.fe),
            tau: pair(&s.tau),
            energy_j: s.energy_j,
        }
    }
}

/// Keeps what the report needs of the channels other than the state's.
fn keep(log: &mut RunLog, ch: &Channel, f: &Fields<'_>) {
    match ch.topic.as_str() {
        STATUS_TOPIC => {
            log.status_messages += 1;
            let state = f.u("state") as u8;
            let reason = f.s("reason");
            if log
                .status_changes
                .last()
                .is_none_or(|l| l.state != state || l.reason != reason)
            {
                log.status_changes.push(StatusChange {
                    t_ns: f.u("t_ns"),
                    state,
                    reason,
                });
            }
        }
        TIMING_TOPIC => {
            let p = |outer: &str, key: &str| f.nested(outer).map_or(0, |o| o.u(key));
            log.timing.push(TimingRow {
                window_cycles: f.u("window_cycles"),
                lateness_p999_ns: p("lateness", "p999"),
                lateness_max_ns: p("lateness", "max"),
                compute_p999_ns: p("compute", "p999"),
                compute_max_ns: p("compute", "max"),
                overruns: f.u("overruns"),
            });
        }
        GAPS_TOPIC => log.gaps.push(GapRow {
            t_ns: f.u("t_ns"),
            kind: GapKind::from_code(f.u("kind"))
                .map_or("unknown", GapKind::name)
                .to_string(),
            topic: f.s("topic"),
            expected_seq: f.u("expected_seq"),
            got_seq: f.u("got_seq"),
            missing: f.u("missing"),
            logger_dropped: f.u("logger_dropped"),
        }),
        _ => {}
    }
}

/// Read `path`; with `csv_dir`, write one CSV per data topic there.
pub fn read(path: &Path, csv_dir: Option<&Path>) -> Result<RunLog, ReportError> {
    let bytes = std::fs::read(path).map_err(|e| ReportError::io(path, e))?;
    let mut log = RunLog {
        path: path.to_path_buf(),
        ..RunLog::default()
    };
    if let Some(dir) = csv_dir {
        std::fs::create_dir_all(dir).map_err(|e| ReportError::io(dir, e))?;
    }
    let mut csv: BTreeMap<String, CsvOut> = BTreeMap::new();
    let mut index: BTreeMap<u16, usize> = BTreeMap::new();
    let mut csv_error = None;
    // The state straight into its struct (as `mbfc replay` reads it);
    // floats absent from a message are NaN.
    let mut states = Decoder::<ServoState>::new(f64::NAN);
    let integrity = read::read(&bytes, |ch, raw| {
        let i = *index.entry(ch.id).or_insert_with(|| {
            log.channels.push(ChannelCount {
                topic: ch.topic.clone(),
                schema: ch.schema_name.clone(),
                ..ChannelCount::default()
            });
            log.channels.len() - 1
        });
        log.channels[i].messages += 1;
        let t = raw.log_time;
        log.first_t_ns = Some(log.first_t_ns.map_or(t, |f| f.min(t)));
        log.last_t_ns = Some(log.last_t_ns.map_or(t, |l| l.max(t)));
        // The state, by far the largest channel, is decoded once: straight
        // into its struct, unless its CSV needs the generic message too.
        if ch.topic == STATE_TOPIC && csv_dir.is_none() {
            if let Some(s) = states.decode(ch, raw.data) {
                log.channels[i].saw(s.seq);
                log.states.push(StateRow::of(&s));
            }
            return;
        }
        // Only our own channels are decoded (the 3D and log ones are for Foxglove).
        let (Some(desc), Some(msg)) = (ch.desc.as_ref(), ch.decode(raw.data)) else {
            return;
        };
        let f = Fields { desc, msg: &msg };
        if let Some(seq) = f.get("seq").and_then(Value::as_u64) {
            log.channels[i].saw(seq);
        }
        if ch.topic == STATE_TOPIC {
            log.states
                .extend(states.decode(ch, raw.data).as_ref().map(StateRow::of));
        } else {
            keep(&mut log, ch, &f);
        }
        if let Some(dir) = csv_dir
            && csv_error.is_none()
        {
            let out = match csv.get_mut(&ch.topic) {
                Some(out) => out,
                None => match CsvOut::create(dir, &ch.topic, columns(desc, Some(&msg))) {
                    Ok(out) => csv.entry(ch.topic.clone()).or_insert(out),
                    Err(e) => {
                        csv_error = Some(e);
                        return;
                    }
                },
            };
            if let Err(e) = out.row(&msg) {
                csv_error = Some(e);
            }
        }
    })
    .map_err(|source| ReportError::Mcap {
        path: path.to_path_buf(),
        source,
    })?;
    if let Some(e) = csv_error {
        return Err(e);
    }
    log.complete = integrity.complete;
    log.cut_short = integrity.cut_short.clone();
    log.integrity = integrity;
    if let Some(dir) = csv_dir {
        let floats = mbfc_logformat::FloatWidth::F64;
        for (topic, schema) in standard_channels()
            .iter()
            .zip(mbfc_logformat::data_schemas(floats))
        {
            if !csv.contains_key(*topic) {
                // Without a message the arrays' lengths are unknown: the
                // protocol's template gives them.
                let mut enc = mbfc_logformat::Encoder::new(floats);
                let template = template_message(&schema.desc, &mut enc, topic);
                let out = CsvOut::create(dir, topic, columns(&schema.desc, template.as_ref()))?;
                csv.insert(topic.to_string(), out);
            }
        }
        for (_, mut out) in csv {
            out.file
                .flush()
                .map_err(|e| ReportError::io(&out.path, e))?;
            log.csv_files.push(out.path);
        }
    }
    Ok(log)
}

/// The protocol's default message of a data topic, decoded (for header-only CSV files).
fn template_message(
    desc: &MessageDesc,
    enc: &mut mbfc_logformat::Encoder,
    topic: &str,
) -> Option<Message> {
    use mbfc_logformat::Logged;
    use mbfc_protocol as p;
    let bytes = match topic {
        STATE_TOPIC => enc.encode(&p::ServoState::template()).ok()?.to_vec(),
        TIMING_TOPIC => enc.encode(&p::TimingReport::template()).ok()?.to_vec(),
        t if t == p::FORCE_COMMAND.log_topic => {
            enc.encode(&p::ForceCommand::template()).ok()?.to_vec()
        }
        t if t == p::HAND_DEVICE.log_topic || t == p::MASTER_HAND.log_topic => {
            enc.encode(&p::HandState::template()).ok()?.to_vec()
        }
        _ => return None,
    };
    mbfc_logformat::decode::decode(desc, &bytes).ok()
}
