//! The deep TOML merge of run config keys over a run config, which an experiment's variants,
//! a sweep's dotted keys and `igoal train --set` share ([`merge_config`]); the table
//! comparisons that write an experiment back in its file's words and name the keys two
//! configs differ in; and `--set` itself ([`Assignment`], [`apply`]).
//!
//! `igoal train --set dotted.key=value` sets any run config key from the command line
//! through the same merge, so an unknown key is refused with the keys valid at its level
//! and a wrong value with the type that was expected. The value is TOML (`[64, 64]`, `0.5`,
//! `true`, `"her"`, `{ kind = ... }`); a value that is not TOML and does not start like a
//! TOML array, table or string (`her`, `digitflip:5,3`, `increasing`) is taken as a string.

use super::{Experiment, RunConfig};
use crate::error::{Error, Result};

/// A toml error on one line: `unknown field `x`, expected ... in `dqn.relabel``.
pub(super) fn one_line(error: &toml::de::Error) -> String {
    error
        .to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

/// `config` with `overrides` (run config keys) merged over it deeply, as a variant's keys
/// are merged over an experiment's base. The error is toml's (an unknown key, a wrong
/// type), on one line.
pub fn merge_config(
    config: &RunConfig,
    overrides: &toml::Table,
) -> std::result::Result<RunConfig, String> {
    let mut table = config_table(config);
    deep_merge(&mut table, overrides.clone());
    toml::Value::Table(table)
        .try_into::<RunConfig>()
        .map_err(|error| one_line(&error))
}

/// Merges `over` into `base`: tables key by key, recursively; anything else replaces.
pub(super) fn deep_merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(inner)), toml::Value::Table(value)) => {
                deep_merge(inner, value)
            }
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

pub(super) fn config_table(config: &RunConfig) -> toml::Table {
    toml::Table::try_from(config).expect("run configs serialise")
}

/// The keys of `variant` whose values differ from `base`'s, tables compared key by key.
pub(super) fn table_difference(base: &toml::Table, variant: &toml::Table) -> toml::Table {
    let mut out = toml::Table::new();
    for (key, value) in variant {
        match (base.get(key), value) {
            (Some(old), value) if old == value => {}
            (Some(toml::Value::Table(old)), toml::Value::Table(value)) => {
                out.insert(
                    key.clone(),
                    toml::Value::Table(table_difference(old, value)),
                );
            }
            (_, value) => {
                out.insert(key.clone(), value.clone());
            }
        }
    }
    out
}

/// The keys of `given` whose values `config` still has.
pub(super) fn still_held(given: &toml::Table, config: &toml::Table) -> toml::Table {
    let mut out = toml::Table::new();
    for (key, value) in given {
        match (value, config.get(key)) {
            (toml::Value::Table(given), Some(toml::Value::Table(config))) => {
                let inner = still_held(given, config);
                if !inner.is_empty() {
                    out.insert(key.clone(), toml::Value::Table(inner));
                }
            }
            (value, Some(now)) if value == now => {
                out.insert(key.clone(), value.clone());
            }
            _ => {}
        }
    }
    out
}

/// Writes `table` as `a.b.c = value` lines.
pub(super) fn write_dotted(text: &mut String, prefix: &str, table: &toml::Table) {
    use std::fmt::Write as _;
    for (key, value) in table {
        let key = if !key.is_empty()
            && key
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            format!("{prefix}{key}")
        } else {
            format!("{prefix}{}", toml::Value::String(key.clone()))
        };
        match value {
            toml::Value::Table(inner) => write_dotted(text, &format!("{key}."), inner),
            value => {
                let _ = writeln!(text, "{key} = {value}");
            }
        }
    }
}

/// The dotted keys whose values differ between two tables, with both values.
pub(super) fn differing_keys(
    prefix: &str,
    a: &toml::Table,
    b: &toml::Table,
    out: &mut Vec<String>,
) {
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for key in keys {
        let name = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match (a.get(key), b.get(key)) {
            (Some(toml::Value::Table(a)), Some(toml::Value::Table(b))) => {
                differing_keys(&name, a, b, out)
            }
            (a, b) if a != b => {
                let show = |value: Option<&toml::Value>| {
                    value.map_or("(unset)".to_string(), |value| value.to_string())
                };
                out.push(format!("{name} {} vs {}", show(a), show(b)));
            }
            _ => {}
        }
    }
}

// `igoal train --set`.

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

/// `assignments` applied to every config of `experiment` (the base, the held-out stage and
/// each variant, through [`Experiment::edit`]), each checked on the base first so that an
/// error names it once. No assignment leaves the experiment untouched.
pub fn apply_to_experiment(experiment: &mut Experiment, assignments: &[Assignment]) -> Result<()> {
    if assignments.is_empty() {
        return Ok(());
    }
    apply(&experiment.base, assignments)?;
    let failed = std::cell::RefCell::new(None);
    experiment.edit(|config| match apply(config, assignments) {
        Ok(set) => *config = set,
        Err(error) => {
            failed.borrow_mut().get_or_insert(error);
        }
    });
    match failed.into_inner() {
        Some(error) => Err(error),
        None => Ok(()),
    }
}
