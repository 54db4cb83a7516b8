//! `igoal train --set dotted.key=value`: any run config key set from the command line, through
//! the same deep TOML merge as an experiment's variants and a sweep's dotted keys
//! ([`crate::experiment::merge_config`]), so an unknown key is refused with the keys valid
//! at its level and a wrong value with the type that was expected.
//!
//! The value is TOML (`[64, 64]`, `0.5`, `true`, `"her"`, `{ kind = ... }`); a value that is
//! not TOML and does not start like a TOML array, table or string (`her`, `digitflip:5,3`,
//! `increasing`) is taken as a string.

use crate::error::{Error, Result};
use crate::experiment::{RunConfig, merge_config};

/// One `KEY=VALUE` of `--set`: the dotted key and its value.
#[derive(Clone, Debug, PartialEq)]
pub struct Assignment {
    pub key: String,
    pub value: toml::Value,
}

impl Assignment {
    /// Parses `KEY=VALUE`; a missing `=`, an empty key or key part, or a value that starts
    /// like TOML but does not parse is an error naming the argument.
    pub fn parse(text: &str) -> Result<Self> {
        let bad = |why: String| Error::parameter("--set", format!("`{text}`: {why}"));
        let Some((key, value)) = text.split_once('=') else {
            return Err(bad(
                "expected KEY=VALUE, e.g. dqn.hidden=[64,64] or algo=her".into(),
            ));
        };
        let key = key.trim();
        if key.is_empty() || key.split('.').any(|part| part.trim().is_empty()) {
            return Err(bad(
                "the key is empty or has an empty part (a dotted key like dqn.relabel.mu)".into(),
            ));
        }
        Ok(Assignment {
            key: key.split('.').map(str::trim).collect::<Vec<_>>().join("."),
            value: parse_value(value.trim()).map_err(bad)?,
        })
    }

    /// The assignment as the nested table `merge_config` takes: `a.b = v` is `{a = {b = v}}`.
    pub fn table(&self) -> toml::Table {
        dotted_table(&self.key, self.value.clone())
    }
}

/// `value` under the dotted `key` as nested tables.
pub fn dotted_table(key: &str, value: toml::Value) -> toml::Table {
    let mut nested = value;
    for part in key.rsplit('.') {
        let mut table = toml::Table::new();
        table.insert(part.to_string(), nested);
        nested = toml::Value::Table(table);
    }
    match nested {
        toml::Value::Table(table) => table,
        _ => unreachable!("rsplit yields at least one part"),
    }
}

/// A TOML value, else (for a word that is not TOML) the string itself.
fn parse_value(text: &str) -> std::result::Result<toml::Value, String> {
    let parsed = format!("value = {text}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut table| table.remove("value"));
    match parsed {
        Some(value) => Ok(value),
        None if text.starts_with(['[', '{', '"', '\'']) => Err(format!(
            "`{text}` is not a TOML value (an array like [64, 64], a table like {{ a = 1 }} \
             or a quoted string)"
        )),
        None => Ok(toml::Value::String(text.to_string())),
    }
}

/// `config` with every assignment merged over it in order (a later one wins). An unknown
/// key or a wrong value is an error naming the assignment and what the key takes.
pub fn apply(config: &RunConfig, assignments: &[Assignment]) -> Result<RunConfig> {
    let mut config = config.clone();
    for assignment in assignments {
        config = merge_config(&config, &assignment.table()).map_err(|error| {
            Error::parameter(
                "--set",
                format!(
                    "`{}={}`: {error}",
                    assignment.key,
                    assignment.value.to_string().trim()
                ),
            )
        })?;
    }
    Ok(config)
}
