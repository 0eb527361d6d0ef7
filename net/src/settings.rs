//! One way to settle a binary's settings, the same for every hippo binary: the settings type's defaults,
//! then a TOML file, then the environment, then the flags. The environment and the flags arrive together
//! as the binary's clap struct (clap reads the `HIPPO_*` variable of a flag that names one, and a flag on
//! the command line wins over its variable); serialised, the flags that were given form the last layer.
//! Each layer is a TOML table merged over the ones before it, key by key (tables recursively), and the
//! result is deserialised once, so a typo or a bad value anywhere is refused with a message naming it.
//! [`set`] applies the `--set key=value` overrides of the training config the same way.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

/// `T` from its defaults, the TOML `file`, and the given `flags` (fields that are `None` were not
/// given and are skipped).
pub fn layered<T: DeserializeOwned>(file: Option<&Path>, flags: &impl Serialize) -> Result<T, String> {
    let mut doc = toml::Table::new();
    let mut sources = Vec::new();
    if let Some(path) = file {
        let text = std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| format!("in {}: {e}", path.display()))?;
        merge(&mut doc, table);
        sources.push(path.display().to_string());
    }
    let flags = toml::Table::try_from(flags).map_err(|e| format!("reading the flags: {e}"))?;
    if !flags.is_empty() {
        sources.push(format!("flags and HIPPO_* variables ({})", flags.keys().cloned().collect::<Vec<_>>().join(", ")));
    }
    merge(&mut doc, flags);
    T::deserialize(doc).map_err(|e| {
        let from = if sources.is_empty() { "the defaults".to_owned() } else { sources.join(", then ") };
        format!("settings from {from}: {e}")
    })
}

/// Merges `over` into `base`: tables key by key, recursively; anything else replaces what was there.
pub fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Applies one `key=value` override to `doc`: a dotted key reaches into nested tables (created where
/// missing), and the value is read as TOML, or taken as a string where it is not TOML (`core=gru`).
pub fn set(doc: &mut toml::Table, assignment: &str) -> Result<(), String> {
    let (key, value) = assignment.split_once('=').ok_or_else(|| format!("override {assignment:?} is not key=value"))?;
    let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_owned()));
    let parts: Vec<&str> = key.split('.').collect();
    let (last, path) = parts.split_last().ok_or_else(|| format!("override {assignment:?} has no key"))?;
    let mut table = doc;
    for part in path {
        let slot = table.entry((*part).to_owned()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = slot.as_table_mut().ok_or_else(|| format!("override {key}: {part} is not a table"))?;
    }
    table.insert((*last).to_owned(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields, default)]
    struct Settings {
        listen: String,
        limit: u64,
        inner: Inner,
    }

    #[derive(Debug, Deserialize, PartialEq, Default)]
    #[serde(deny_unknown_fields, default)]
    struct Inner {
        a: u64,
        b: String,
    }

    impl Default for Settings {
        fn default() -> Self {
            Settings { listen: "127.0.0.1:1".into(), limit: 7, inner: Inner::default() }
        }
    }

    #[derive(Serialize)]
    struct Flags {
        #[serde(skip_serializing_if = "Option::is_none")]
        listen: Option<String>,
        #[serde(skip_serializing_if = "Option::is_none")]
        limit: Option<u64>,
    }

    #[test]
    fn defaults_then_the_file_then_the_flags_and_typos_are_named() {
        let dir = std::env::temp_dir().join(format!("hippo-settings-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("s.toml");
        std::fs::write(&file, "limit = 9\n[inner]\na = 3\n").unwrap();
        let none = Flags { listen: None, limit: None };
        let s: Settings = layered(None, &none).unwrap();
        assert_eq!(s, Settings::default());
        let s: Settings = layered(Some(&file), &none).unwrap();
        assert_eq!((s.limit, s.inner.a, s.listen.as_str()), (9, 3, "127.0.0.1:1"));
        let flags = Flags { listen: Some("0.0.0.0:2".into()), limit: Some(11) };
        let s: Settings = layered(Some(&file), &flags).unwrap();
        assert_eq!((s.limit, s.inner.a, s.listen.as_str()), (11, 3, "0.0.0.0:2"));
        std::fs::write(&file, "limitt = 9\n").unwrap();
        let err = layered::<Settings>(Some(&file), &none).unwrap_err();
        assert!(err.contains("limitt") && err.contains("s.toml"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn set_reaches_nested_tables_and_reads_toml_or_strings() {
        let mut doc = toml::Table::new();
        set(&mut doc, "inner.a=5").unwrap();
        set(&mut doc, "inner.b=gru").unwrap();
        set(&mut doc, "listen=\"x\"").unwrap();
        let s: Settings = Settings::deserialize(doc.clone()).unwrap();
        assert_eq!((s.inner.a, s.inner.b.as_str(), s.listen.as_str()), (5, "gru", "x"));
        assert!(set(&mut doc, "nothing").unwrap_err().contains("key=value"));
        assert!(set(&mut doc, "listen.deeper=1").unwrap_err().contains("not a table"));
    }
}
