use crate::ConfigError;

/// Apply one `section.key=value` override to a TOML table. The value is read
/// as a TOML value (`1.5`, `true`, `[0.1, 0.2]`, `nan`, `"text"`), or taken
/// as a bare string if it is not one. [`crate::Loader`] checks that the key exists
/// (each `--set` is a layer of its own).
pub fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let bad = |reason: &str| ConfigError::BadOverride {
        arg: arg.to_string(),
        reason: reason.to_string(),
    };
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| bad("expected section.key=value"))?;
    let key = key.trim();
    let path: Vec<&str> = key.split('.').collect();
    if path.iter().any(|p| p.is_empty()) || path.len() < 2 {
        return Err(bad("expected section.key=value"));
    }
    let raw = raw.trim();
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let (last, sections) = path.split_last().expect("at least two parts");
    let mut node = table;
    for section in sections {
        let entry = node
            .entry(section.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry
            .as_table_mut()
            .ok_or_else(|| bad(&format!("`{section}` is not a section")))?;
    }
    node.insert(last.to_string(), value);
    Ok(())
}
