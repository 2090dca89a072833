//! Composition: the built-in defaults, then each `--config` file (after the
//! files it `extends`, base first), then each `--set`, merged by key:
//! tables merge, scalars and arrays replace. Each layer is checked alone
//! (unknown keys, types) against the defaults, so an error names the layer
//! it stands in, with toml's line and column for a file.

use crate::defaults::{BUILTIN_PATH, BUILTIN_TOML};
use crate::{Config, ConfigError};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use toml::de::{DeTable, DeValue};

/// The key that names a file's base, relative to the file.
pub const EXTENDS: &str = "extends";

/// Where a layer came from.
#[derive(Debug, Clone, PartialEq)]
pub enum Origin {
    /// The built-in defaults (`config/sim.toml` as built).
    Builtin,
    /// A file; `extended_by` are the files that extend it, nearest first.
    File {
        /// The file.
        path: PathBuf,
        /// The files that extend it, nearest first.
        extended_by: Vec<PathBuf>,
    },
    /// One `--set K=V`.
    Set(String),
}

impl Origin {
    fn label(&self) -> String {
        match self {
            Origin::Builtin => format!("built-in {BUILTIN_PATH}"),
            Origin::File { path, extended_by } => match extended_by.first() {
                None => path.display().to_string(),
                Some(by) => format!("{}, extended by {}", path.display(), by.display()),
            },
            Origin::Set(arg) => format!("--set {arg}"),
        }
    }

    /// Short, for `config show`: the file and line, or `--set`.
    fn short(&self, line: Option<usize>) -> String {
        let at = |name: String| match line {
            Some(l) => format!("{name}:{l}"),
            None => name,
        };
        match self {
            Origin::Builtin => format!("built-in {}", at(BUILTIN_PATH.to_string())),
            Origin::File { path, .. } => at(path.display().to_string()),
            Origin::Set(arg) => format!("--set {arg}"),
        }
    }
}

struct Layer {
    origin: Origin,
    table: toml::Table,
    /// The line (1-based) of each key the layer sets, by dotted path.
    lines: BTreeMap<String, usize>,
}

/// The layers of a configuration, merged, and where each value came from.
pub struct Layered {
    layers: Vec<Layer>,
    merged: toml::Table,
    /// Dotted key → the layer that set it last.
    sources: BTreeMap<String, usize>,
}

impl Layered {
    /// The built-in defaults, `files` in order (each after its bases), then
    /// `overrides` in order.
    pub fn load(files: &[PathBuf], overrides: &[String]) -> Result<Layered, ConfigError> {
        let builtin = text_layer(Origin::Builtin, BUILTIN_TOML)?.0;
        let mut layers = vec![builtin];
        for file in files {
            load_file(file, &[], &[], &mut layers)?;
        }
        for arg in overrides {
            layers.push(set_layer(arg)?);
        }
        let mut merged = toml::Table::new();
        let mut sources = BTreeMap::new();
        for (i, layer) in layers.iter().enumerate() {
            // Another robot: the joint tables (and locked joints) of the one
            // before do not carry over.
            let names_a_robot = layer
                .table
                .get("robot")
                .and_then(|r| r.get("urdf"))
                .is_some();
            if names_a_robot && let Some(toml::Value::Table(robot)) = merged.get_mut("robot") {
                for table in ["joints", "locked"] {
                    robot.insert(table.to_string(), toml::Value::Table(toml::Table::new()));
                    let below = format!("robot.{table}.");
                    sources.retain(|k: &String, _| !k.starts_with(&below));
                }
            }
            merge(&mut merged, &layer.table, "", i, &mut sources);
        }
        Ok(Layered {
            layers,
            merged,
            sources,
        })
    }

    /// The effective configuration (not yet range-checked).
    pub fn config(&self) -> Result<Config, ConfigError> {
        // Every layer passed alone over the defaults, so this holds; an
        // error here would be this module's.
        self.merged
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Parse {
                source_name: "the merged layers".to_string(),
                message: e.to_string(),
            })
    }

    /// The layer that set `field` (a dotted key; `[i]` and anything below
    /// the last key set are looked up at the key), when not the defaults.
    pub fn origin_of(&self, field: &str) -> Option<String> {
        let field = field.split('[').next().unwrap_or(field);
        let mut key = field;
        loop {
            if let Some(&i) = self.sources.get(key) {
                let layer = &self.layers[i];
                return match &layer.origin {
                    Origin::Builtin => None,
                    Origin::File { .. } => Some(match layer.lines.get(key) {
                        Some(line) => format!("{}, line {line}", layer.origin.label()),
                        None => layer.origin.label(),
                    }),
                    Origin::Set(_) => Some(layer.origin.label()),
                };
            }
            key = key.rsplit_once('.')?.0;
        }
    }

    /// What a relative path in `key` is relative to: the directory of the
    /// file that set it, the working directory for a `--set`, or the
    /// built-in defaults.
    pub fn base_of(&self, key: &str) -> crate::robot::UrdfBase {
        match self.sources.get(key).map(|&i| &self.layers[i].origin) {
            Some(Origin::File { path, .. }) => crate::robot::UrdfBase::Dir(
                path.parent()
                    .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
            ),
            Some(Origin::Set(_)) => crate::robot::UrdfBase::WorkingDir,
            Some(Origin::Builtin) | None => crate::robot::UrdfBase::Builtin,
        }
    }

    /// The source of a dotted key, as `config show` prints it.
    pub fn source(&self, key: &str) -> Option<String> {
        let &i = self.sources.get(key)?;
        let layer = &self.layers[i];
        Some(layer.origin.short(layer.lines.get(key).copied()))
    }

    /// The layers in the order they apply.
    pub fn origins(&self) -> impl Iterator<Item = &Origin> {
        self.layers.iter().map(|l| &l.origin)
    }

    /// `config`, as TOML, each value followed by the layer it came from.
    /// (`config` is the effective configuration, so the keys come in the
    /// order of its types.)
    pub fn annotate(&self, config: &Config) -> String {
        let text = config.to_toml();
        let width = text
            .lines()
            .filter(|l| l.contains(" = "))
            .map(|l| l.chars().count())
            .max()
            .unwrap_or(0)
            .min(48);
        let mut out = String::new();
        let mut section = String::new();
        for line in text.lines() {
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.to_string();
            }
            let source = line.split_once(" = ").and_then(|(key, _)| {
                let key = key.trim();
                if section.is_empty() {
                    self.source(key)
                } else {
                    self.source(&format!("{section}.{key}"))
                }
            });
            match source {
                Some(s) => {
                    let pad = width.saturating_sub(line.chars().count());
                    out.push_str(&format!("{line}{}  # {s}\n", " ".repeat(pad)));
                }
                None => {
                    out.push_str(line);
                    out.push('\n');
                }
            }
        }
        out
    }
}

/// The offset of every newline of `text`, for [`line_at`].
fn newlines(text: &str) -> Vec<usize> {
    text.bytes()
        .enumerate()
        .filter_map(|(i, b)| (b == b'\n').then_some(i))
        .collect()
}

/// The 1-based line of `offset`, by bisection: a scan per key made loading
/// quadratic in the file's length.
fn line_at(newlines: &[usize], offset: usize) -> usize {
    newlines.partition_point(|&n| n < offset) + 1
}

/// Record the line of every leaf key of `table`.
fn leaf_lines(
    table: &DeTable<'_>,
    prefix: &str,
    newlines: &[usize],
    out: &mut BTreeMap<String, usize>,
) {
    for (key, value) in table.iter() {
        let path = join(prefix, key.get_ref());
        match value.get_ref() {
            DeValue::Table(t) => leaf_lines(t, &path, newlines, out),
            _ => {
                out.insert(path, line_at(newlines, key.span().start));
            }
        }
    }
}

/// Add every key of `defaults` that `table` lacks (tables merge).
fn fill<'a>(table: &mut DeTable<'a>, defaults: &DeTable<'a>) {
    for (key, value) in defaults.iter() {
        match table.get_mut(key.get_ref().as_ref()) {
            None => {
                table.insert(key.clone(), value.clone());
            }
            Some(mine) => {
                if let (DeValue::Table(mine), DeValue::Table(base)) =
                    (mine.get_mut(), value.get_ref())
                {
                    fill(mine, base);
                }
            }
        }
    }
}

/// What is wrong with one layer: toml's full message (with the line,
/// column and the line itself, for a file) and its bare message.
struct LayerError {
    origin: Origin,
    shown: String,
    bare: String,
}

impl LayerError {
    fn toml(origin: &Origin, e: toml::de::Error) -> LayerError {
        LayerError {
            origin: origin.clone(),
            shown: e.to_string(),
            bare: e.message().to_string(),
        }
    }
}

impl From<LayerError> for ConfigError {
    fn from(e: LayerError) -> ConfigError {
        ConfigError::Parse {
            source_name: e.origin.label(),
            message: e.shown,
        }
    }
}

/// Check one layer's text alone over the defaults; return it as a table
/// with the lines of its keys, and its `extends`, if any.
fn text_layer(origin: Origin, text: &str) -> Result<(Layer, Option<String>), LayerError> {
    let mut doc = DeTable::parse(text).map_err(|e| LayerError::toml(&origin, e))?;
    let extends = match doc.get_mut().remove(EXTENDS) {
        None => None,
        Some(v) => match v.get_ref().as_str() {
            Some(s) => Some(s.to_string()),
            None => {
                let bare = "`extends` must be a file name (a string)".to_string();
                return Err(LayerError {
                    shown: format!("line {}: {bare}", line_at(&newlines(text), v.span().start)),
                    bare,
                    origin,
                });
            }
        },
    };
    let mut lines = BTreeMap::new();
    leaf_lines(doc.get_ref(), "", &newlines(text), &mut lines);
    if origin != Origin::Builtin {
        let defaults = DeTable::parse(BUILTIN_TOML).map_err(|e| LayerError::toml(&origin, e))?;
        fill(doc.get_mut(), defaults.get_ref());
    }
    Config::deserialize(toml::de::Deserializer::from(doc)).map_err(|mut e| {
        e.set_input(Some(text));
        LayerError::toml(&origin, e)
    })?;
    let mut table: toml::Table = toml::from_str(text).map_err(|e| LayerError::toml(&origin, e))?;
    table.remove(EXTENDS);
    Ok((
        Layer {
            origin,
            table,
            lines,
        },
        extends,
    ))
}

/// Load `path` and, first, the files it extends.
fn load_file(
    path: &Path,
    extended_by: &[PathBuf],
    seen: &[PathBuf],
    out: &mut Vec<Layer>,
) -> Result<(), ConfigError> {
    let chain = || {
        let mut c: Vec<PathBuf> = extended_by.iter().rev().cloned().collect();
        c.push(path.to_path_buf());
        c
    };
    let io_error = |e: std::io::Error| {
        if extended_by.is_empty() {
            ConfigError::Io {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        } else {
            ConfigError::Extends {
                chain: chain(),
                reason: format!("cannot read the base {}: {e}", path.display()),
            }
        }
    };
    let canonical = std::fs::canonicalize(path).map_err(io_error)?;
    if seen.contains(&canonical) {
        return Err(ConfigError::Extends {
            chain: chain(),
            reason: format!(
                "`extends` makes a cycle: {} is already in the chain",
                path.display()
            ),
        });
    }
    let text = std::fs::read_to_string(path).map_err(io_error)?;
    let origin = Origin::File {
        path: path.to_path_buf(),
        extended_by: extended_by.to_vec(),
    };
    let (layer, extends) = text_layer(origin, &text)?;
    if let Some(base) = extends {
        let base_path = path.parent().unwrap_or(Path::new("")).join(&base);
        let mut by = vec![path.to_path_buf()];
        by.extend(extended_by.iter().cloned());
        let mut seen = seen.to_vec();
        seen.push(canonical);
        load_file(&base_path, &by, &seen, out)?;
    }
    out.push(layer);
    Ok(())
}

/// One `--set section.key=value` as a layer of its own. The value is read
/// as a TOML value (`1.5`, `true`, `[0.1, 0.2]`, `nan`, `"text"`), or taken
/// as a bare string if it is not one.
fn set_layer(arg: &str) -> Result<Layer, ConfigError> {
    let bad = |reason: String| ConfigError::BadOverride {
        arg: arg.to_string(),
        reason,
    };
    let mut table = toml::Table::new();
    crate::apply_override(&mut table, arg)?;
    let key = arg
        .split_once('=')
        .map_or(arg, |(k, _)| k)
        .trim()
        .to_string();
    let text = toml::to_string(&table).map_err(|e| bad(e.to_string()))?;
    match text_layer(Origin::Set(arg.to_string()), &text) {
        Ok((mut layer, _)) => {
            // No lines for a --set; its table is the one built above.
            layer.lines.clear();
            layer.table = table;
            Ok(layer)
        }
        Err(e) if e.bare.contains("unknown field") => Err(ConfigError::UnknownKey { key }),
        Err(e) => Err(bad(format!("`{key}`: {}", e.bare))),
    }
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

/// Merge `layer` into `into`: tables merge, anything else replaces.
fn merge(
    into: &mut toml::Table,
    layer: &toml::Table,
    prefix: &str,
    index: usize,
    sources: &mut BTreeMap<String, usize>,
) {
    for (key, value) in layer {
        let path = join(prefix, key);
        if let (Some(toml::Value::Table(base)), toml::Value::Table(t)) = (into.get_mut(key), value)
        {
            merge(base, t, &path, index, sources);
            continue;
        }
        let below = format!("{path}.");
        sources.retain(|k, _| !k.starts_with(&below));
        into.insert(key.clone(), value.clone());
        record(value, &path, index, sources);
    }
}

fn record(value: &toml::Value, path: &str, index: usize, sources: &mut BTreeMap<String, usize>) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                record(v, &join(path, k), index, sources);
            }
        }
        _ => {
            sources.insert(path.to_string(), index);
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::{ConfigError, Loader};
    use std::path::PathBuf;

    /// A fresh folder with these files in it.
    fn folder(name: &str, files: &[(&str, &str)]) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("mbfc-config-layers-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for (file, text) in files {
            let path = dir.join(file);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, text).unwrap();
        }
        dir
    }

    #[test]
    fn a_chain_of_bases_applies_base_first_then_files_then_sets() {
        let dir = folder(
            "chain",
            &[
                ("base/a.toml", "[control]\nkv = 10.0\np1_kp = 1.5\n"),
                (
                    "b.toml",
                    "extends = \"base/a.toml\"\n[control]\nkv = 20.0\n[teleop]\nkp = 90.0\n",
                ),
                ("c.toml", "[teleop]\nkp = 80.0\nkd = 20.0\n"),
            ],
        );
        let (c, layered) = Loader::new()
            .file(dir.join("b.toml"))
            .file(dir.join("c.toml"))
            .overrides(["teleop.kd=25"])
            .load_layered()
            .unwrap();
        assert_eq!(c.control.kv, 20.0, "b over its base a");
        assert_eq!(c.control.p1_kp, 1.5, "a's key b does not set");
        assert_eq!(c.teleop.kp, 80.0, "the later --config wins");
        assert_eq!(c.teleop.kd, 25.0, "--set after every file");
        assert_eq!(c.control.p2_kp, 2.0, "untouched: the defaults");
        let src = |k: &str| layered.source(k).unwrap();
        assert!(
            src("control.kv").ends_with("b.toml:3"),
            "{}",
            src("control.kv")
        );
        assert!(src("control.p1_kp").ends_with("a.toml:3"));
        assert!(src("teleop.kp").ends_with("c.toml:2"));
        assert_eq!(src("teleop.kd"), "--set teleop.kd=25");
        assert!(src("control.p2_kp").starts_with("built-in config/sim.toml:"));
        let shown = layered.annotate(&c);
        let line = shown.lines().find(|l| l.starts_with("kv = ")).unwrap();
        assert!(
            line.contains("kv = 20.0") && line.contains("b.toml:3"),
            "{line}"
        );
    }

    #[test]
    fn tables_merge_and_arrays_replace() {
        let dir = folder(
            "merge",
            &[(
                "a.toml",
                "[supervisor]\npassivity_guards = [\"matched\"]\n[can.drive_sim_faults]\nemcy_s = 2.0\n",
            )],
        );
        let c = Loader::new().file(dir.join("a.toml")).load().unwrap();
        assert_eq!(
            c.supervisor.passivity_guards,
            vec![crate::ControllerKind::Matched]
        );
        assert_eq!(c.can.drive_sim_faults.emcy_s, 2.0);
        assert_eq!(c.can.drive_sim_faults.emcy_code, 0x2310, "the rest stays");
        assert_eq!(c.can.joint_nodes, vec![1, 2]);
    }

    #[test]
    fn an_unknown_key_is_blamed_on_its_own_layer_with_the_line() {
        let dir = folder(
            "unknown",
            &[
                ("base.toml", "[control]\nkv = 3.0\n\nkvv = 1.0\n"),
                ("top.toml", "extends = \"base.toml\"\n"),
            ],
        );
        let e = Loader::new()
            .file(dir.join("top.toml"))
            .load()
            .unwrap_err()
            .to_string();
        assert!(e.contains("base.toml, extended by"), "{e}");
        assert!(e.contains("top.toml"), "{e}");
        assert!(e.contains("line 4") && e.contains("kvv"), "{e}");
        let e = Loader::new()
            .file(dir.join("top.toml"))
            .overrides(["control.nosuch=1"])
            .load();
        assert!(
            matches!(
                &e,
                Err(ConfigError::Extends { .. }) | Err(ConfigError::Parse { .. })
            ),
            "the file's error comes first: {e:?}"
        );
    }

    #[test]
    fn a_wrong_type_names_the_file_and_line() {
        let dir = folder(
            "type",
            &[("a.toml", "[teleop]\nkp = 100.0\nkd = \"heavy\"\n")],
        );
        let e = Loader::new()
            .file(dir.join("a.toml"))
            .load()
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.toml") && e.contains("line 3"), "{e}");
        let dir = folder("extends-type", &[("a.toml", "\nextends = 3\n")]);
        let e = Loader::new()
            .file(dir.join("a.toml"))
            .load()
            .unwrap_err()
            .to_string();
        assert!(e.contains("`extends`") && e.contains("line 2"), "{e}");
    }

    #[test]
    fn a_cycle_and_a_missing_base_name_the_files() {
        let dir = folder(
            "cycle",
            &[
                ("a.toml", "extends = \"b.toml\"\n"),
                ("b.toml", "extends = \"sub/../a.toml\"\n"),
                ("sub/keep", ""),
                ("self.toml", "extends = \"self.toml\"\n"),
                ("lost.toml", "extends = \"nowhere/base.toml\"\n"),
            ],
        );
        let e = Loader::new().file(dir.join("a.toml")).load().unwrap_err();
        let ConfigError::Extends { chain, reason } = &e else {
            panic!("{e:?}")
        };
        assert_eq!(chain.len(), 3, "{e}");
        assert!(
            chain[0].ends_with("a.toml") && chain[1].ends_with("b.toml"),
            "{e}"
        );
        assert!(reason.contains("cycle"), "{e}");
        let e = Loader::new()
            .file(dir.join("self.toml"))
            .load()
            .unwrap_err();
        assert!(e.to_string().contains("cycle"), "{e}");
        let e = Loader::new()
            .file(dir.join("lost.toml"))
            .load()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("lost.toml") && e.contains("nowhere/base.toml"),
            "{e}"
        );
        let e = Loader::new()
            .file(dir.join("missing.toml"))
            .load()
            .unwrap_err();
        assert!(matches!(e, ConfigError::Io { .. }), "{e:?}");
    }

    #[test]
    fn a_bad_value_says_where_it_was_set() {
        let dir = folder("origin", &[("a.toml", "[teleop]\n\nkp = 1e308\n")]);
        let e = Loader::new()
            .file(dir.join("a.toml"))
            .load()
            .unwrap_err()
            .to_string();
        assert!(e.contains("`teleop.kp` = 1e308"), "{e}");
        assert!(e.contains("a.toml, line 3"), "{e}");
        let e = Loader::new()
            .file(dir.join("a.toml"))
            .overrides(["teleop.kp=1e9"])
            .load()
            .unwrap_err()
            .to_string();
        assert!(e.contains("set in --set teleop.kp=1e9"), "{e}");
        let e = Loader::new()
            .overrides(["can.joint_nodes=[1, 1]"])
            .load()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("can.joint_nodes[1]") && e.contains("--set"),
            "{e}"
        );
    }

    #[test]
    fn overrides_are_layers_too() {
        let e = Loader::new()
            .overrides(["control.kvv=3"])
            .load()
            .unwrap_err();
        assert_eq!(
            e,
            ConfigError::UnknownKey {
                key: "control.kvv".into()
            }
        );
        let e = Loader::new()
            .overrides(["control.kv=fast"])
            .load()
            .unwrap_err();
        assert!(
            matches!(&e, ConfigError::BadOverride { reason, .. } if reason.contains("`control.kv`")),
            "{e:?}"
        );
        let e = Loader::new()
            .overrides(["control.kv.x=1"])
            .load()
            .unwrap_err();
        assert!(matches!(e, ConfigError::BadOverride { .. }), "{e:?}");
        let e = Loader::new()
            .overrides(["extends=a.toml"])
            .load()
            .unwrap_err();
        assert!(matches!(e, ConfigError::BadOverride { .. }), "{e:?}");
        let c = Loader::new()
            .overrides(["control.kv=3", "control.kv=4"])
            .load()
            .unwrap();
        assert_eq!(c.control.kv, 4.0, "the last --set wins");
    }
}
