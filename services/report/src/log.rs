//! Reading a run's MCAP log back (the logger's JSON channels), streaming:
//! only what the report needs is kept, and the CSV files are written as the
//! messages go by. A log cut short (a SIGKILLed logger) is read up to its
//! last complete record.

use crate::ReportError;
use mbfc_logger::GAPS_TOPIC;
use mbfc_logger::fields::{Column, LogRecord, Step, csv_columns};
use mbfc_logger::records::GapEvent;
use mbfc_protocol::{
    ForceCommand, ModeCommand, OperatorCommand, ServoState, SupervisorStatus, TimingReport,
};
use serde_json::Value;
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

#[derive(Debug, Clone, Default)]
pub struct RunLog {
    pub path: PathBuf,
    /// Summary and footer present (the logger finished the file).
    pub complete: bool,
    /// Why reading stopped before the end of the data, if it did.
    pub cut_short: Option<String>,
    pub channels: Vec<ChannelCount>,
    pub states: Vec<StateRow>,
    pub status_messages: u64,
    pub status_changes: Vec<StatusChange>,
    pub gaps: Vec<GapRow>,
    pub timing: Vec<TimingRow>,
    pub first_t_ns: Option<u64>,
    pub last_t_ns: Option<u64>,
    pub csv_files: Vec<PathBuf>,
}

fn u(v: &Value, key: &str) -> u64 {
    v.get(key).and_then(Value::as_u64).unwrap_or(0)
}

/// A float field; NaN where it was left out (not finite when logged).
fn f(v: &Value, key: &str) -> f64 {
    v.get(key).and_then(Value::as_f64).unwrap_or(f64::NAN)
}

/// The first two elements of an array field.
fn f2(v: &Value, key: &str) -> [f64; 2] {
    let a = v.get(key).and_then(Value::as_array);
    let at = |i: usize| {
        a.and_then(|a| a.get(i))
            .and_then(Value::as_f64)
            .unwrap_or(f64::NAN)
    };
    [at(0), at(1)]
}

fn s(v: &Value, key: &str) -> String {
    v.get(key)
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_string()
}

/// One step into a decoded message (owned: unknown schemas have their own keys).
#[derive(Debug, Clone, PartialEq, Eq)]
enum PathStep {
    Key(String),
    Index(usize),
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct CsvColumn {
    header: String,
    path: Vec<PathStep>,
}

fn owned(columns: Vec<Column>) -> Vec<CsvColumn> {
    columns
        .into_iter()
        .map(|c| CsvColumn {
            header: c.header,
            path: c
                .path
                .into_iter()
                .map(|s| match s {
                    Step::Key(k) => PathStep::Key(k.to_string()),
                    Step::Index(i) => PathStep::Index(i),
                })
                .collect(),
        })
        .collect()
}

/// The CSV columns of a channel: the logger's field order for its own
/// schemas, else the first message's keys.
fn columns_for(schema: &str, first: &Value) -> Vec<CsvColumn> {
    owned(match schema {
        ServoState::SCHEMA_NAME => csv_columns::<ServoState>(),
        TimingReport::SCHEMA_NAME => csv_columns::<TimingReport>(),
        ForceCommand::SCHEMA_NAME => csv_columns::<ForceCommand>(),
        ModeCommand::SCHEMA_NAME => csv_columns::<ModeCommand>(),
        SupervisorStatus::SCHEMA_NAME => csv_columns::<SupervisorStatus>(),
        OperatorCommand::SCHEMA_NAME => csv_columns::<OperatorCommand>(),
        GapEvent::SCHEMA_NAME => csv_columns::<GapEvent>(),
        _ => return generic_columns(first),
    })
}

/// Columns of a message of an unknown schema: its keys, arrays by index,
/// objects as `outer.inner`.
fn generic_columns(first: &Value) -> Vec<CsvColumn> {
    fn walk(v: &Value, header: String, path: Vec<PathStep>, out: &mut Vec<CsvColumn>) {
        match v {
            Value::Object(map) => {
                for (k, child) in map {
                    let h = if header.is_empty() {
                        k.clone()
                    } else {
                        format!("{header}.{k}")
                    };
                    let mut p = path.clone();
                    p.push(PathStep::Key(k.clone()));
                    walk(child, h, p, out);
                }
            }
            Value::Array(items) if items.iter().all(Value::is_number) => {
                for i in 0..items.len() {
                    let mut p = path.clone();
                    p.push(PathStep::Index(i));
                    out.push(CsvColumn {
                        header: format!("{header}[{i}]"),
                        path: p,
                    });
                }
            }
            _ => out.push(CsvColumn { header, path }),
        }
    }
    let mut out = Vec::new();
    walk(first, String::new(), Vec::new(), &mut out);
    out
}

fn csv_cell(out: &mut String, v: Option<&Value>) {
    let quote = |out: &mut String, text: &str| {
        if text.contains([',', '"', '\n', '\r']) {
            out.push('"');
            out.push_str(&text.replace('"', "\"\""));
            out.push('"');
        } else {
            out.push_str(text);
        }
    };
    match v {
        None | Some(Value::Null) => {}
        Some(Value::Number(n)) => out.push_str(&n.to_string()),
        Some(Value::String(t)) => quote(out, t),
        Some(Value::Bool(b)) => out.push_str(if *b { "true" } else { "false" }),
        // Name lists (fault_names, …) as one cell.
        Some(Value::Array(items)) if items.iter().all(Value::is_string) => {
            let joined: Vec<&str> = items.iter().filter_map(Value::as_str).collect();
            quote(out, &joined.join("|"));
        }
        Some(other) => quote(out, &other.to_string()),
    }
}

fn lookup<'a>(v: &'a Value, path: &[PathStep]) -> Option<&'a Value> {
    path.iter().try_fold(v, |v, step| match step {
        PathStep::Key(k) => v.get(k.as_str()),
        PathStep::Index(i) => v.get(*i),
    })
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

    fn row(&mut self, msg: &Value) -> Result<(), ReportError> {
        self.line.clear();
        for (i, c) in self.columns.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            csv_cell(&mut self.line, lookup(msg, &c.path));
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
pub fn standard_channels() -> [(&'static str, &'static str); 7] {
    [
        (STATE_TOPIC, ServoState::SCHEMA_NAME),
        (TIMING_TOPIC, TimingReport::SCHEMA_NAME),
        (
            mbfc_protocol::FORCE_COMMAND.log_topic,
            ForceCommand::SCHEMA_NAME,
        ),
        (
            mbfc_protocol::MODE_COMMAND.log_topic,
            ModeCommand::SCHEMA_NAME,
        ),
        (STATUS_TOPIC, SupervisorStatus::SCHEMA_NAME),
        (
            mbfc_protocol::OPERATOR_COMMAND.log_topic,
            OperatorCommand::SCHEMA_NAME,
        ),
        (GAPS_TOPIC, GapEvent::SCHEMA_NAME),
    ]
}

/// Read `path`; with `csv_dir`, write one CSV per topic there.
pub fn read(path: &Path, csv_dir: Option<&Path>) -> Result<RunLog, ReportError> {
    let bytes = std::fs::read(path).map_err(|e| ReportError::io(path, e))?;
    let mcap_err = |e: mcap::McapError| ReportError::Mcap {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(ReportError::Mcap {
            path: path.to_path_buf(),
            message: "it does not start with the MCAP magic bytes".to_string(),
        });
    }
    let mut log = RunLog {
        path: path.to_path_buf(),
        // The summary is read from the footer back: only a finished file has one.
        complete: matches!(mcap::Summary::read(&bytes), Ok(Some(_))),
        ..RunLog::default()
    };
    if let Some(dir) = csv_dir {
        std::fs::create_dir_all(dir).map_err(|e| ReportError::io(dir, e))?;
    }
    let mut csv: BTreeMap<String, CsvOut> = BTreeMap::new();
    let mut index: BTreeMap<String, usize> = BTreeMap::new();
    let stream = mcap::MessageStream::new(&bytes).map_err(mcap_err)?;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                // Everything before the incomplete record is good.
                log.cut_short = Some(e.to_string());
                break;
            }
        };
        let topic = message.channel.topic.clone();
        let schema = message
            .channel
            .schema
            .as_ref()
            .map_or(String::new(), |s| s.name.clone());
        let Ok(v) = serde_json::from_slice::<Value>(&message.data) else {
            continue;
        };
        let i = *index.entry(topic.clone()).or_insert_with(|| {
            log.channels.push(ChannelCount {
                topic: topic.clone(),
                schema: schema.clone(),
                ..ChannelCount::default()
            });
            log.channels.len() - 1
        });
        let ch = &mut log.channels[i];
        ch.messages += 1;
        if let Some(seq) = v.get("seq").and_then(Value::as_u64) {
            ch.first_seq.get_or_insert(seq);
            ch.last_seq = Some(seq);
        }
        let t = message.log_time;
        log.first_t_ns = Some(log.first_t_ns.map_or(t, |f| f.min(t)));
        log.last_t_ns = Some(log.last_t_ns.map_or(t, |l| l.max(t)));

        if topic == STATE_TOPIC {
            log.states.push(StateRow {
                seq: u(&v, "seq"),
                t_ns: u(&v, "t_ns"),
                lateness_ns: u(&v, "lateness_ns"),
                compute_ns: u(&v, "compute_ns"),
                skipped_periods: u(&v, "skipped_periods"),
                mode: u(&v, "mode") as u8,
                controller: u(&v, "controller") as u8,
                faults: u(&v, "faults") as u32,
                dof: u(&v, "dof") as u8,
                task_dim: u(&v, "task_dim") as u8,
                x: f2(&v, "x"),
                xd: f2(&v, "xd"),
                fd: f2(&v, "fd"),
                fe: f2(&v, "fe"),
                energy_j: f(&v, "energy_j"),
            });
        } else if topic == STATUS_TOPIC {
            log.status_messages += 1;
            let state = u(&v, "state") as u8;
            let reason = s(&v, "reason");
            if log
                .status_changes
                .last()
                .is_none_or(|l| l.state != state || l.reason != reason)
            {
                log.status_changes.push(StatusChange {
                    t_ns: u(&v, "t_ns"),
                    state,
                    reason,
                });
            }
        } else if topic == TIMING_TOPIC {
            let p = |outer: &str, key: &str| v.get(outer).map_or(0, |o| u(o, key));
            log.timing.push(TimingRow {
                window_cycles: u(&v, "window_cycles"),
                lateness_p999_ns: p("lateness", "p999"),
                lateness_max_ns: p("lateness", "max"),
                compute_p999_ns: p("compute", "p999"),
                compute_max_ns: p("compute", "max"),
                overruns: u(&v, "overruns"),
            });
        } else if topic == GAPS_TOPIC {
            log.gaps.push(GapRow {
                t_ns: u(&v, "t_ns"),
                kind: s(&v, "kind"),
                topic: s(&v, "topic"),
                expected_seq: u(&v, "expected_seq"),
                got_seq: u(&v, "got_seq"),
                missing: u(&v, "missing"),
                logger_dropped: u(&v, "logger_dropped"),
            });
        }

        if let Some(dir) = csv_dir {
            let out = match csv.get_mut(&topic) {
                Some(out) => out,
                None => {
                    let out = CsvOut::create(dir, &topic, columns_for(&schema, &v))?;
                    csv.entry(topic.clone()).or_insert(out)
                }
            };
            out.row(&v)?;
        }
    }
    if let Some(dir) = csv_dir {
        for (topic, schema) in standard_channels() {
            if !csv.contains_key(topic) {
                let out = CsvOut::create(dir, topic, columns_for(schema, &Value::Null))?;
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
