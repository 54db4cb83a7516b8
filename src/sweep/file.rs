//! Sweep files: a base run config, run config keys over it, named `[[points]]`, a `[grid]`
//! and a `[random]` table, resolved into [`Trial`]s (one run config each).

use std::path::{Path, PathBuf};

use crate::algo::Learner;
use crate::error::{Error, Result};
use crate::rng::{StreamKey, uniform_below};
use crate::run::{self as experiment, Experiment, PRESETS, RunConfig};

/// The keys of `[random]` that are not dotted run config keys.
const RANDOM_KEYS: [&str; 2] = ["samples", "seed"];

/// Tags the random draws of a sweep's `[random]` table.
const RANDOM_TAG: u64 = 0x5_3EE9;

/// The bounds of a uniform or log-uniform draw: integers give integer draws.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bounds {
    Float(f64, f64),
    Integer(i64, i64),
}

/// How one `[random]` key is drawn.
#[derive(Clone, Debug, PartialEq)]
pub enum Distribution {
    /// `{ loguniform = [low, high] }`: `exp` of a uniform draw in `[ln low, ln high)`; with
    /// integer bounds, the floor of a draw in `[low, high + 1)`.
    LogUniform(Bounds),
    /// `{ uniform = [low, high] }`: a float in `[low, high)`; with integer bounds, an
    /// integer in `low..=high`.
    Uniform(Bounds),
    /// `{ choice = [a, b, ...] }`: one of the values, each equally likely.
    Choice(Vec<toml::Value>),
}

/// A distribution as written in a sweep file.
#[derive(serde::Deserialize)]
#[serde(rename_all = "lowercase")]
enum DistributionSpec {
    Loguniform([toml::Value; 2]),
    Uniform([toml::Value; 2]),
    Choice(Vec<toml::Value>),
}

const DISTRIBUTIONS: [&str; 3] = ["loguniform", "uniform", "choice"];

impl Distribution {
    /// The `index`-th draw of the stream `key`.
    fn sample(&self, key: StreamKey, index: u64) -> toml::Value {
        let unit = key.draw_f64(index);
        match self {
            Distribution::Uniform(Bounds::Float(low, high)) => {
                toml::Value::Float(low + (high - low) * unit)
            }
            Distribution::Uniform(Bounds::Integer(low, high)) => {
                // The whole i64 range has 2^64 values: every draw is one of them.
                let offset = match high.abs_diff(*low).checked_add(1) {
                    Some(span) => uniform_below(key.draw(index), span),
                    None => key.draw(index),
                };
                toml::Value::Integer(low.wrapping_add(offset as i64))
            }
            Distribution::LogUniform(Bounds::Float(low, high)) => {
                toml::Value::Float((low.ln() + (high.ln() - low.ln()) * unit).exp())
            }
            Distribution::LogUniform(Bounds::Integer(low, high)) => {
                let (low_f, end) = (*low as f64, (*high as f64) + 1.0);
                let value = (low_f.ln() + (end.ln() - low_f.ln()) * unit).exp().floor();
                toml::Value::Integer((value as i64).clamp(*low, *high))
            }
            Distribution::Choice(values) => {
                values[uniform_below(key.draw(index), values.len() as u64) as usize].clone()
            }
        }
    }
}

/// `[random]`: keys drawn `samples` times from streams keyed by `seed` and each key's name.
#[derive(Clone, Debug, PartialEq)]
pub struct Random {
    pub samples: usize,
    pub seed: u64,
    pub keys: Vec<(String, Distribution)>,
}

/// One `[[points]]` entry: a named set of run config keys over the base (one factor of an
/// ablation, say).
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// Its `name`: unique in the file, not empty.
    pub name: String,
    /// Its other keys, dotted, in alphabetical order.
    pub overrides: Vec<(String, toml::Value)>,
}

/// The key of a trial's point name in the store's overrides JSON (no run config key is
/// called that).
pub const POINT_KEY: &str = "point";

/// One resolved run of a sweep: the base with its overrides merged over it.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    /// `0..trials`, in the order point (as listed in the file), then grid point (the
    /// `[grid]` keys in alphabetical order, the last fastest), then sample.
    pub id: usize,
    /// The name of its `[[points]]` entry, if the file has points.
    pub point: Option<String>,
    /// The `[grid]` keys, then the `[random]` keys (each in alphabetical order), with this
    /// trial's values. The point's own keys are in [`Sweep::points`].
    pub overrides: Vec<(String, toml::Value)>,
    /// The base, then the point's keys, then the grid's, then the random draws.
    pub config: RunConfig,
}

impl Trial {
    /// The overrides as a JSON object (what the store keeps), the point's name under
    /// [`POINT_KEY`].
    pub fn overrides_json(&self) -> String {
        let mut map: serde_json::Map<String, serde_json::Value> = self
            .overrides
            .iter()
            .map(|(key, value)| {
                let value = serde_json::to_value(value).expect("toml values are JSON values");
                (key.clone(), value)
            })
            .collect();
        if let Some(point) = &self.point {
            map.insert(POINT_KEY.into(), point.clone().into());
        }
        serde_json::Value::Object(map).to_string()
    }

    /// `[point] key=value ...` (TOML values), or `(base)` for a trial without overrides.
    pub fn label(&self) -> String {
        let parts: Vec<String> = self
            .point
            .iter()
            .map(|point| format!("[{point}]"))
            .chain(
                self.overrides
                    .iter()
                    .map(|(key, value)| format!("{key}={value}")),
            )
            .collect();
        if parts.is_empty() {
            return "(base)".into();
        }
        parts.join(" ")
    }

    /// Its run folder, relative to the sweep's output folder: `trials/<id>`.
    pub fn folder(&self) -> PathBuf {
        Path::new("trials").join(self.id.to_string())
    }
}

/// A parsed sweep file and its trials.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    /// The file as given (or the origin of [`Sweep::from_toml`]).
    pub file: String,
    pub text: String,
    /// A short hash of `text`.
    pub hash: String,
    /// What `base` named (`(defaults)` without one).
    pub base: String,
    /// The `[[points]]`, in file order.
    pub points: Vec<Point>,
    pub grid: Vec<(String, Vec<toml::Value>)>,
    pub random: Option<Random>,
    pub trials: Vec<Trial>,
}

impl Sweep {
    pub fn load(path: &Path) -> Result<Sweep> {
        let text = experiment::config::read_config_text(path)?;
        let dir = path.parent().unwrap_or(Path::new(""));
        Self::from_toml(&text, &path.display().to_string(), dir)
    }

    /// Parses a sweep file's text; `origin` names it in errors, and a `base` path is
    /// relative to `dir`.
    pub fn from_toml(text: &str, origin: &str, dir: &Path) -> Result<Sweep> {
        let bad = |what: String| Error::Message(format!("{origin}: {what}"));
        let mut table: toml::Table = text
            .parse()
            .map_err(|error: toml::de::Error| bad(one_line(&error.to_string())))?;
        let (base_name, base) = match table.remove("base") {
            None => ("(defaults)".to_string(), RunConfig::default()),
            Some(toml::Value::String(name)) => {
                let config =
                    load_base(&name, dir).map_err(|error| bad(format!("`base`: {error}")))?;
                (name, config)
            }
            Some(other) => {
                return Err(bad(format!(
                    "`base` must be a string, a preset name or a run config file (found {})",
                    other.type_str()
                )));
            }
        };
        let points = match table.remove("points") {
            None => Vec::new(),
            Some(toml::Value::Array(points)) => parse_points(points).map_err(bad)?,
            Some(other) => {
                return Err(bad(format!(
                    "`points` must be an array of tables, each written [[points]] with a \
                     `name` (found {})",
                    other.type_str()
                )));
            }
        };
        let grid = match table.remove("grid") {
            None => Vec::new(),
            Some(toml::Value::Table(grid)) => parse_grid(&grid).map_err(bad)?,
            Some(other) => return Err(bad(not_a_table("grid", &other))),
        };
        let random = match table.remove("random") {
            None => None,
            Some(toml::Value::Table(random)) => Some(parse_random(random).map_err(bad)?),
            Some(other) => return Err(bad(not_a_table("random", &other))),
        };
        // Everything else is run config keys over the base, applied one leaf at a time so
        // that an error names its key.
        let mut fixed = Vec::new();
        flatten(&table, "", &|_| false, &mut fixed);
        let swept: Vec<&str> = grid
            .iter()
            .map(|(key, _)| key.as_str())
            .chain(
                random
                    .iter()
                    .flat_map(|r| r.keys.iter().map(|(key, _)| key.as_str())),
            )
            .collect();
        check_overlaps(&swept).map_err(bad)?;
        check_points_against_sweep(&points, &swept).map_err(bad)?;
        let mut config = base;
        for (key, value) in fixed {
            config =
                set_key(&config, &key, value).map_err(|error| bad(format!("`{key}`: {error}")))?;
        }
        let trials = make_trials(&config, &points, &grid, random.as_ref()).map_err(bad)?;
        Ok(Sweep {
            file: origin.to_string(),
            text: text.to_string(),
            hash: text_hash(text),
            base: base_name,
            points,
            grid,
            random,
            trials,
        })
    }

    /// Sets every trial's `learner` (`igoal sweep --learner`): each stored trial config
    /// then says which learner trained it.
    pub fn set_learner(&mut self, learner: Learner) {
        for trial in &mut self.trials {
            trial.config.learner = learner;
        }
    }

    /// Validates every trial's config (errors name the trial and its overrides). A trial
    /// whose config is refused only for its `learner = "jax"` (what the population does not
    /// train yet: `RunConfig::validate` names it; the config is valid with `faer`) passes:
    /// that refusal is the trial's failure when it trains, not the sweep's.
    pub fn validate(&self) -> Result<()> {
        for trial in &self.trials {
            validate_trial(&trial.config).map_err(|error| {
                Error::Message(format!(
                    "{}: trial {} ({}): {error}",
                    self.file,
                    trial.id,
                    trial.label()
                ))
            })?;
        }
        Ok(())
    }

    /// Env steps over every seed of every trial.
    pub fn total_steps(&self) -> u64 {
        self.trials
            .iter()
            .map(|trial| trial_steps(&trial.config))
            .sum()
    }
}

/// [`Sweep::validate`] for one trial's config.
fn validate_trial(config: &RunConfig) -> Result<()> {
    match config.validate() {
        Err(_) if config.learner == Learner::Jax && cfg!(feature = "python") => RunConfig {
            learner: Learner::Faer,
            ..config.clone()
        }
        .validate(),
        result => result,
    }
}

/// Env steps over every seed of one trial.
pub fn trial_steps(config: &RunConfig) -> u64 {
    config.steps * config.seeds as u64
}

/// A short stable hash of a sweep file's text.
pub fn text_hash(text: &str) -> String {
    let words: Vec<u64> = text.bytes().map(u64::from).collect();
    format!("{:016x}", StreamKey::new(&words).0)
}

fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn not_a_table(key: &str, value: &toml::Value) -> String {
    format!(
        "`{key}` must be a table, written [{key}] (found {})",
        value.type_str()
    )
}

/// A preset's run config, or a run config file's (relative to `dir`). An experiment (one
/// with `[[variants]]`) is refused: a sweep's trials are single runs.
fn load_base(name: &str, dir: &Path) -> Result<RunConfig> {
    let experiment = if PRESETS.iter().any(|(preset, _)| *preset == name) {
        Experiment::preset(name)?
    } else {
        let path = dir.join(name);
        // Only a TOML file is read (its first bad line is quoted in a parse error), and
        // only a regular one of a bounded size ([`Experiment::load`]).
        if path.exists() && path.extension().is_none_or(|extension| extension != "toml") {
            return Err(Error::Message(format!(
                "`{name}` is not a preset, and {} is not a run config file: a base file's \
                 name ends in .toml; name a preset or a .toml run config",
                path.display()
            )));
        }
        if !path.exists() {
            let names: Vec<&str> = PRESETS.iter().map(|(preset, _)| *preset).collect();
            return Err(Error::Message(format!(
                "`{name}` is neither a preset ({}) nor a run config file ({} does not exist)",
                names.join(", "),
                path.display()
            )));
        }
        Experiment::load(&path)?
    };
    if experiment.multi || experiment.held_out.is_some() {
        let names: Vec<&str> = experiment.variant_names().collect();
        return Err(Error::Message(format!(
            "`{name}` is an experiment of {} variants ({}); a sweep's base must be one run \
             config: sweep a variant's keys with [grid] instead",
            names.len(),
            names.join(", ")
        )));
    }
    Ok(experiment.base)
}

/// Collects `(dotted key, value)` leaves of `table`; a table that `is_leaf` accepts is a
/// leaf too.
fn flatten(
    table: &toml::Table,
    prefix: &str,
    is_leaf: &dyn Fn(&toml::Table) -> bool,
    out: &mut Vec<(String, toml::Value)>,
) {
    for (key, value) in table {
        let key = format!("{prefix}{key}");
        match value {
            toml::Value::Table(inner) if !is_leaf(inner) => {
                flatten(inner, &format!("{key}."), is_leaf, out)
            }
            value => out.push((key, value.clone())),
        }
    }
}

/// `[[points]]`: each a table with a `name` (unique, not empty) and run config keys,
/// dotted (`"dqn.dueling" = true`) or nested (`[points.dqn]`).
fn parse_points(points: Vec<toml::Value>) -> Result<Vec<Point>, String> {
    let mut parsed: Vec<Point> = Vec::with_capacity(points.len());
    for (index, point) in points.into_iter().enumerate() {
        let toml::Value::Table(mut table) = point else {
            return Err(format!(
                "`points` entry {index} must be a table, written [[points]] (found {})",
                point.type_str()
            ));
        };
        let name = match table.remove("name") {
            Some(toml::Value::String(name)) if !name.trim().is_empty() => name,
            Some(toml::Value::String(_)) => {
                return Err(format!(
                    "`points` entry {index} has an empty `name`; name each point (it labels \
                     the trial)"
                ));
            }
            Some(other) => {
                return Err(format!(
                    "`points` entry {index}: `name` must be a string (found {})",
                    other.type_str()
                ));
            }
            None => {
                return Err(format!(
                    "`points` entry {index} has no `name`; add name = \"...\" (it labels the \
                     trial)"
                ));
            }
        };
        if let Some(earlier) = parsed.iter().position(|point| point.name == name) {
            return Err(format!(
                "`points` entries {earlier} and {index} are both named {name:?}; point names \
                 must be unique"
            ));
        }
        let mut overrides = Vec::new();
        flatten(&table, "", &|_| false, &mut overrides);
        overrides.sort_by(|a, b| a.0.cmp(&b.0));
        let keys: Vec<&str> = overrides.iter().map(|(key, _)| key.as_str()).collect();
        check_overlaps(&keys).map_err(|error| format!("point {name:?}: {error}"))?;
        parsed.push(Point { name, overrides });
    }
    Ok(parsed)
}

/// Refuses a point key that `[grid]` or `[random]` also sweeps (one of them would
/// silently win).
fn check_points_against_sweep(points: &[Point], swept: &[&str]) -> Result<(), String> {
    let inside = |a: &str, b: &str| a == b || b.starts_with(&format!("{a}."));
    for point in points {
        for (key, _) in &point.overrides {
            if let Some(other) = swept
                .iter()
                .find(|other| inside(key, other) || inside(other, key))
            {
                return Err(format!(
                    "point {:?} sets `{key}`, which [grid] or [random] sweeps as `{other}`; \
                     set it in one place",
                    point.name
                ));
            }
        }
    }
    Ok(())
}

fn parse_grid(grid: &toml::Table) -> Result<Vec<(String, Vec<toml::Value>)>, String> {
    let mut leaves = Vec::new();
    flatten(grid, "", &|_| false, &mut leaves);
    leaves.sort_by(|a, b| a.0.cmp(&b.0));
    leaves
        .into_iter()
        .map(|(key, value)| match value {
            toml::Value::Array(values) if values.is_empty() => Err(format!(
                "`grid.{key}` is an empty list; give at least one value"
            )),
            toml::Value::Array(values) => {
                check_distinct(&key, &values)?;
                Ok((key, values))
            }
            other => Err(format!(
                "`grid.{key}` must be a list of values, e.g. [1e-4, 1e-3] (found {}; a fixed \
                 value goes at the top level)",
                other.type_str()
            )),
        })
        .collect()
}

/// Refuses a grid key listing one value twice (`values = [1, 1]`, or `1` and `1.0`): each
/// grid value is a trial, so a repeated one would train the same trial twice.
fn check_distinct(key: &str, values: &[toml::Value]) -> Result<(), String> {
    let number = |value: &toml::Value| match value {
        toml::Value::Integer(n) => Some(*n as f64),
        toml::Value::Float(x) => Some(*x),
        _ => None,
    };
    let same = |a: &toml::Value, b: &toml::Value| match (number(a), number(b)) {
        (Some(x), Some(y)) => x == y,
        _ => a == b,
    };
    for (index, value) in values.iter().enumerate() {
        if let Some(earlier) = values[..index].iter().position(|other| same(other, value)) {
            return Err(format!(
                "`grid.{key}` lists the value {value} twice (entries {earlier} and {index}, \
                 counted from 0): each grid value trains a trial, so a repeated one would \
                 train the same trial twice; list each value once (more seeds: `seeds = N`)"
            ));
        }
    }
    Ok(())
}

fn parse_random(mut random: toml::Table) -> Result<Random, String> {
    let samples = match random.remove("samples") {
        Some(toml::Value::Integer(n)) if n > 0 => n as usize,
        Some(other) => {
            return Err(format!(
                "`random.samples` must be a positive integer, the number of draws (found {other})"
            ));
        }
        None => {
            return Err(
                "`random.samples` is missing: how many trials to draw from [random]".into(),
            );
        }
    };
    let seed = match random.remove("seed") {
        None => 0,
        Some(toml::Value::Integer(n)) if n >= 0 => n as u64,
        Some(other) => {
            return Err(format!(
                "`random.seed` must be a non-negative integer (found {other})"
            ));
        }
    };
    let mut leaves = Vec::new();
    // A distribution is a table naming one; a one-key table of a plain value is read as
    // one too, so that a misspelt name (`{ normal = [0, 1] }`) is an error naming it.
    let is_distribution = |table: &toml::Table| {
        table
            .keys()
            .any(|key| DISTRIBUTIONS.contains(&key.as_str()))
            || (table.len() == 1 && !table.values().any(toml::Value::is_table))
    };
    flatten(&random, "", &is_distribution, &mut leaves);
    leaves.sort_by(|a, b| a.0.cmp(&b.0));
    if leaves.is_empty() {
        return Err(format!(
            "[random] has no keys to draw (only {}); add e.g. \"dqn.learning_rate\" = {{ \
             loguniform = [1e-4, 1e-2] }}",
            RANDOM_KEYS.join(", ")
        ));
    }
    let keys = leaves
        .into_iter()
        .map(|(key, value)| {
            let distribution =
                parse_distribution(value).map_err(|error| format!("`random.{key}`: {error}"))?;
            Ok((key, distribution))
        })
        .collect::<Result<_, String>>()?;
    Ok(Random {
        samples,
        seed,
        keys,
    })
}

fn parse_distribution(value: toml::Value) -> Result<Distribution, String> {
    let expected = "expected { loguniform = [low, high] }, { uniform = [low, high] } or { choice \
                    = [a, b, ...] }";
    match &value {
        toml::Value::Table(table) if table.len() != 1 => {
            let keys: Vec<&str> = table.keys().map(String::as_str).collect();
            return Err(format!(
                "{expected}: one distribution (found keys {})",
                keys.join(", ")
            ));
        }
        toml::Value::Table(_) => {}
        other => return Err(format!("{expected} (found {})", other.type_str())),
    }
    let spec: DistributionSpec = value.try_into().map_err(|error: toml::de::Error| {
        format!("{}; {expected}", one_line(&error.to_string()))
    })?;
    Ok(match spec {
        DistributionSpec::Loguniform(bounds) => {
            let bounds = parse_bounds(bounds)?;
            let low = match bounds {
                Bounds::Float(low, _) => low,
                Bounds::Integer(low, _) => low as f64,
            };
            if low <= 0.0 {
                return Err(format!(
                    "loguniform needs a positive low bound (found {low})"
                ));
            }
            Distribution::LogUniform(bounds)
        }
        DistributionSpec::Uniform(bounds) => Distribution::Uniform(parse_bounds(bounds)?),
        DistributionSpec::Choice(values) if values.is_empty() => {
            return Err("choice is an empty list; give at least one value".into());
        }
        DistributionSpec::Choice(values) => Distribution::Choice(values),
    })
}

fn parse_bounds([low, high]: [toml::Value; 2]) -> Result<Bounds, String> {
    let bounds = match (&low, &high) {
        (toml::Value::Integer(low), toml::Value::Integer(high)) => Bounds::Integer(*low, *high),
        (low, high) => match (
            low.as_float().or(low.as_integer().map(|x| x as f64)),
            high.as_float().or(high.as_integer().map(|x| x as f64)),
        ) {
            (Some(low), Some(high)) if low.is_finite() && high.is_finite() => {
                Bounds::Float(low, high)
            }
            _ => {
                return Err(format!(
                    "bounds must be finite numbers (found [{low}, {high}])"
                ));
            }
        },
    };
    let ordered = match bounds {
        Bounds::Float(low, high) => low < high,
        Bounds::Integer(low, high) => low < high,
    };
    if !ordered {
        return Err(format!(
            "the low bound must be below the high one (found [{low}, {high}])"
        ));
    }
    Ok(bounds)
}

/// Refuses a key swept twice: in `[grid]` and `[random]`, or one inside another (`dqn` and
/// `dqn.learning_rate`). (A swept key may also be set at the top level: the sweep's value
/// wins.)
fn check_overlaps(swept: &[&str]) -> Result<(), String> {
    let inside = |a: &str, b: &str| a == b || b.starts_with(&format!("{a}."));
    for (index, key) in swept.iter().enumerate() {
        for other in &swept[index + 1..] {
            if inside(key, other) || inside(other, key) {
                return Err(format!(
                    "`{key}` and `{other}` are both swept ([grid] and [random] keys must be \
                     distinct and not inside one another)"
                ));
            }
        }
    }
    Ok(())
}

/// `config` with the dotted `key` set to `value`.
fn set_key(config: &RunConfig, key: &str, value: toml::Value) -> Result<RunConfig, String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|part| part.is_empty()) {
        return Err("a dotted key has an empty part".into());
    }
    experiment::merge_config(config, &crate::run::merge::dotted_table(key, value))
}

/// The most trials one sweep may resolve to (points times grid points times random
/// samples).
pub const MAX_TRIALS: usize = 10_000;

/// The points (in file order), each crossed with the grid's cartesian product (the keys in
/// alphabetical order, the last fastest), each crossed with the random draws.
fn make_trials(
    base: &RunConfig,
    points: &[Point],
    grid: &[(String, Vec<toml::Value>)],
    random: Option<&Random>,
) -> Result<Vec<Trial>, String> {
    let samples = random.map_or(1, |random| random.samples);
    if points.len() > MAX_TRIALS {
        return Err(format!(
            "the sweep has {} points, more than the limit of {MAX_TRIALS} trials",
            points.len()
        ));
    }
    let point_count = points.len().max(1);
    // The trial count is bounded before anything is allocated for it.
    let within = grid
        .iter()
        .fold(samples.checked_mul(point_count), |count, (_, values)| {
            count?.checked_mul(values.len())
        })
        .is_some_and(|count| count <= MAX_TRIALS);
    if !within {
        let sizes: Vec<String> = grid
            .iter()
            .map(|(key, values)| format!("{key}: {}", values.len()))
            .collect();
        return Err(format!(
            "the sweep resolves to more than {MAX_TRIALS} trials, the limit (grid values {}, \
             times {samples} random samples, times {point_count} points); sweep fewer values \
             or draw fewer samples",
            if sizes.is_empty() {
                "none".to_string()
            } else {
                sizes.join(", ")
            }
        ));
    }
    // Each point applied once: an error names the point and the key.
    let mut point_bases = Vec::with_capacity(point_count);
    for point in points {
        let mut config = base.clone();
        for (key, value) in &point.overrides {
            config = set_key(&config, key, value.clone())
                .map_err(|error| format!("point {:?}: `{key}`: {error}", point.name))?;
        }
        point_bases.push((Some(point.name.clone()), config));
    }
    if points.is_empty() {
        point_bases.push((None, base.clone()));
    }
    let grid_points: usize = grid.iter().map(|(_, values)| values.len()).product();
    // Each grid value applied once: an error names the key and the value.
    for (key, values) in grid {
        for value in values {
            set_key(base, key, value.clone())
                .map_err(|error| format!("`grid.{key}` value {value}: {error}"))?;
        }
    }
    let streams: Vec<StreamKey> = random
        .map(|random| {
            random
                .keys
                .iter()
                .map(|(key, _)| {
                    let name = StreamKey::new(&key.bytes().map(u64::from).collect::<Vec<_>>());
                    StreamKey::new(&[RANDOM_TAG, random.seed, name.0])
                })
                .collect()
        })
        .unwrap_or_default();
    let mut trials = Vec::with_capacity(point_count * grid_points * samples);
    for (point, grid_point) in point_bases
        .iter()
        .flat_map(|point| (0..grid_points).map(move |grid_point| (point, grid_point)))
    {
        let (name, point_base) = point;
        let mut overrides = Vec::new();
        let mut rest = grid_point;
        for (key, values) in grid.iter().rev() {
            overrides.push((key.clone(), values[rest % values.len()].clone()));
            rest /= values.len();
        }
        overrides.reverse();
        for sample in 0..samples {
            let mut overrides = overrides.clone();
            if let Some(random) = random {
                for ((key, distribution), stream) in random.keys.iter().zip(&streams) {
                    overrides.push((key.clone(), distribution.sample(*stream, sample as u64)));
                }
            }
            let id = trials.len();
            let mut config = point_base.clone();
            for (key, value) in &overrides {
                config = set_key(&config, key, value.clone())
                    .map_err(|error| format!("trial {id}: `{key}` = {value}: {error}"))?;
            }
            trials.push(Trial {
                id,
                point: name.clone(),
                overrides,
                config,
            });
        }
    }
    Ok(trials)
}
