//! A run folder's live metrics, written as each evaluation of each seed is made (nothing else
//! in a run folder exists before the run ends):
//!
//! - `metrics.jsonl`: one JSON object per line, per seed and evaluation ([`MetricsLine`]:
//!   `seed`, `step`, the [`SEED_METRICS`] with `null` for an undefined value, `wall_time`),
//!   appended and flushed as each evaluation finishes, in the order they finish. When the run
//!   ends the file is rewritten in `seeds.csv`'s order (seed, then step), so its bytes are a
//!   function of the config alone, `wall_time` aside.
//! - TensorBoard event files (`events.out.tfevents.*`, see [`crate::output::events`]) in the
//!   run folder itself, so `tensorboard --logdir runs/` names each run by its folder (an
//!   experiment's variants as `EXPERIMENT/VARIANT`, a sweep's trials by their folders):
//!   `METRIC/seed_K` for each seed's finite values and `METRIC/median` once every seed has
//!   evaluated at a step (every value finite), with the evaluation's time as the event's
//!   `wall_time`.
//!
//! An experiment's variants are complete run folders, so each has its own file: a variant's
//! folder reads the same as a run's, and `igoal report` and TensorBoard show it alone.
//!
//! Resuming keeps exactly what the checkpoints cover: a seed's lines up to its checkpoint's
//! env steps (none for a seed without one), rewritten atomically before training goes on,
//! and the event files are written again from them; evaluations made after the last
//! checkpoint are made again and appended again. A killed and resumed run's
//! `metrics.jsonl` thus equals an uninterrupted one's byte for byte but for `wall_time`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

use super::seeds::SEED_METRICS;
use crate::algo::{EvalPoint, SeedRun};
use crate::error::{Error, Result};
use crate::output::events::{self, EventWriter};
use crate::output::{percentile_linear, write_atomic};

/// The live metrics file of a run folder.
pub const METRICS_FILE: &str = "metrics.jsonl";

/// One line of `metrics.jsonl`: one evaluation of one seed. The metric fields are
/// [`SEED_METRICS`], in order, `null` where undefined (NaN in `seeds.csv` and in `point`).
///
/// The line is its [`EvalPoint`]: [`to_json_line`](Self::to_json_line) and
/// [`from_json_line`](Self::from_json_line) are the one conversion between the two (each
/// metric named by [`SEED_METRICS`], NaN and infinities written as `null`, `null` read as
/// NaN), so no field list is kept twice.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricsLine {
    pub seed: u64,
    /// The evaluation: env steps the seed had trained, and the metrics.
    pub point: EvalPoint,
    /// When the evaluation finished, in seconds since the Unix epoch (`null` where not
    /// known): the one field that differs between two runs of a config.
    pub wall_time: Option<f64>,
}

impl MetricsLine {
    pub fn new(seed: u64, point: &EvalPoint, wall_time: Option<f64>) -> Self {
        MetricsLine {
            seed,
            point: *point,
            wall_time,
        }
    }

    /// The [`SEED_METRICS`] values, NaN where `null`.
    pub fn metrics(&self) -> [f64; 6] {
        self.point.metrics()
    }

    /// The line's JSON object and a newline: `seed`, `step`, the metrics, `wall_time`.
    pub fn to_json_line(&self) -> String {
        let number = |value: f64| {
            if value.is_finite() {
                crate::output::number::to_json(&value)
            } else {
                "null".to_owned()
            }
        };
        let mut line = format!(r#"{{"seed":{},"step":{}"#, self.seed, self.point.step);
        for (name, value) in SEED_METRICS.iter().zip(self.metrics()) {
            line.push_str(&format!(r#","{name}":{}"#, number(value)));
        }
        // A time, not a metric: written to the bit (the event files carry the same value).
        let wall_time = serde_json::to_string(&self.wall_time).expect("times serialise");
        line.push_str(&format!(r#","wall_time":{wall_time}}}"#));
        line.push('\n');
        line
    }

    /// A line [`to_json_line`](Self::to_json_line) wrote (`None` for one that is not a
    /// JSON object with a `seed` and a `step`); a metric that is `null` or missing is NaN.
    pub fn from_json_line(line: &str) -> Option<Self> {
        let object: serde_json::Map<String, serde_json::Value> = serde_json::from_str(line).ok()?;
        let count = |name: &str| object.get(name).and_then(serde_json::Value::as_u64);
        let number = |name: &str| object.get(name).and_then(serde_json::Value::as_f64);
        let values = SEED_METRICS.map(|name| number(name).unwrap_or(f64::NAN));
        Some(MetricsLine {
            seed: count("seed")?,
            point: EvalPoint::from_metrics(count("step")?, values),
            wall_time: number("wall_time"),
        })
    }
}

/// Reads a `metrics.jsonl` (an empty list when there is none); a line that does not parse
/// (the end of a line being written when the process died) is left out.
pub fn read_metrics(path: &Path) -> Result<Vec<MetricsLine>> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(error) => return Err(Error::io(path, error)),
    };
    Ok(text
        .lines()
        .filter_map(MetricsLine::from_json_line)
        .collect())
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |elapsed| elapsed.as_secs_f64())
}

/// The live log of one run folder, shared by the seeds' rayon workers.
pub(super) struct MetricsLog {
    seeds: usize,
    inner: Mutex<Inner>,
}

struct Inner {
    path: PathBuf,
    file: File,
    events: EventWriter,
    /// The wall time of every line so far, by (seed, step).
    wall_times: BTreeMap<(u64, u64), Option<f64>>,
    /// Per step, the metrics of the seeds evaluated there so far, until every seed has been.
    pending: BTreeMap<u64, Vec<[f64; 6]>>,
    /// Whether a failed write has been reported (once; training goes on).
    warned: bool,
}

impl MetricsLog {
    /// Opens `out`'s log for a run of `seeds`: keeps the lines of each seed up to
    /// `covered(seed)` env steps (its checkpoint's; `None`: no line of it), rewrites
    /// `metrics.jsonl` with them, and replaces the folder's event files with one holding
    /// them.
    pub(super) fn open(
        out: &Path,
        seeds: &[u64],
        covered: &dyn Fn(u64) -> Option<u64>,
    ) -> Result<Self> {
        let path = out.join(METRICS_FILE);
        let mut kept: BTreeMap<(u64, u64), MetricsLine> = BTreeMap::new();
        for line in read_metrics(&path)? {
            if seeds.contains(&line.seed)
                && covered(line.seed).is_some_and(|s| line.point.step <= s)
            {
                kept.insert((line.seed, line.point.step), line);
            }
        }
        let text: String = kept.values().map(MetricsLine::to_json_line).collect();
        write_atomic(&path, text.as_bytes())?;
        let file = File::options()
            .append(true)
            .open(&path)
            .map_err(|error| Error::io(&path, error))?;
        for stale in events::event_files(out)? {
            std::fs::remove_file(&stale).map_err(|error| Error::io(&stale, error))?;
        }
        let events = EventWriter::create(out, now())?;
        let mut inner = Inner {
            path,
            file,
            events,
            wall_times: BTreeMap::new(),
            pending: BTreeMap::new(),
            warned: false,
        };
        // Steps in order, so the medians of the kept lines come out in order too.
        let mut by_step: Vec<&MetricsLine> = kept.values().collect();
        by_step.sort_by_key(|line| (line.point.step, line.seed));
        for line in by_step {
            inner.add_events(seeds.len(), line)?;
        }
        Ok(MetricsLog {
            seeds: seeds.len(),
            inner: Mutex::new(inner),
        })
    }

    /// Records seed `seed`'s evaluation `point`: a line in `metrics.jsonl` and its events,
    /// written before this returns. A failed write is reported on stderr once and training
    /// goes on ([`finish`](Self::finish) writes the whole file again).
    pub(super) fn record(&self, seed: u64, point: &EvalPoint) {
        let line = MetricsLine::new(seed, point, Some(now()));
        let mut inner = self
            .inner
            .lock()
            .unwrap_or_else(|poison| poison.into_inner());
        let inner = &mut *inner;
        inner.wall_times.insert((seed, point.step), line.wall_time);
        let written = inner
            .file
            .write_all(line.to_json_line().as_bytes())
            .map_err(|error| Error::io(&inner.path, error))
            .and_then(|()| inner.add_events(self.seeds, &line));
        if let Err(error) = written
            && !std::mem::replace(&mut inner.warned, true)
        {
            eprintln!("igoal: the live metrics stopped being written ({error}); training goes on");
        }
    }

    /// Rewrites `metrics.jsonl` from the seeds' evaluations, in `seeds.csv`'s order, each
    /// line with the wall time it was first written with.
    pub(super) fn finish(&self, runs: &[SeedRun]) -> Result<()> {
        let inner = self
            .inner
            .lock()
            .unwrap_or_else(|poison| poison.into_inner());
        let mut text = String::new();
        for run in runs {
            for point in &run.evals {
                let wall_time = inner.wall_times.get(&(run.seed, point.step)).copied();
                let line = MetricsLine::new(run.seed, point, wall_time.flatten());
                text.push_str(&line.to_json_line());
            }
        }
        write_atomic(&inner.path, text.as_bytes())?;
        Ok(())
    }
}

impl Inner {
    /// The events of `line` (its seed's scalars) and, when it is the last seed at its step,
    /// the medians over seeds; notes its wall time.
    fn add_events(&mut self, seeds: usize, line: &MetricsLine) -> Result<()> {
        self.wall_times
            .insert((line.seed, line.point.step), line.wall_time);
        let wall_time = line.wall_time.unwrap_or_else(now);
        let metrics = line.metrics();
        let scalars = finite_scalars(&format!("seed_{}", line.seed), metrics);
        self.events.scalars(line.point.step, wall_time, &scalars)?;
        let at_step = self.pending.entry(line.point.step).or_default();
        at_step.push(metrics);
        if at_step.len() < seeds {
            return Ok(());
        }
        let at_step = self.pending.remove(&line.point.step).unwrap_or_default();
        let medians: [f64; 6] = std::array::from_fn(|metric| {
            let mut column: Vec<f64> = at_step.iter().map(|values| values[metric]).collect();
            if column.iter().any(|x| !x.is_finite()) {
                return f64::NAN;
            }
            column.sort_by(f64::total_cmp);
            percentile_linear(&column, 0.5)
        });
        let scalars = finite_scalars("median", medians);
        self.events.scalars(line.point.step, wall_time, &scalars)?;
        Ok(())
    }
}

/// `METRIC/which` for each finite metric value, as TensorBoard's 32-bit floats.
fn finite_scalars(which: &str, metrics: [f64; 6]) -> Vec<(String, f32)> {
    SEED_METRICS
        .iter()
        .zip(metrics)
        .filter(|(_, value)| value.is_finite())
        .map(|(name, value)| (format!("{name}/{which}"), value as f32))
        .collect()
}
