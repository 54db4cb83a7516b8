//! `sweep_plan`: a sweep file resolved into its trials by the core's own parser
//! ([`igoal::sweep::Sweep`], what `igoal sweep` runs), for `igoal.tune.sweep` to run on Ray;
//! `sweep_run`: the sweep trained here, as `igoal sweep` trains it (the door the device
//! machine's Python uses for `--learner jax`).
//! The ids, resolved configs and overrides are the very strings `igoal sweep` writes into
//! its store, so a store one of them started can be finished by the other.

use std::path::PathBuf;

use igoal::sweep::{Event, Sweep, SweepOptions};
use pyo3::prelude::*;

use crate::error::to_py;

/// The store's tables: the file the CLI creates its stores from, not a copy of it.
const SCHEMA: &str = include_str!("../../src/sweep/schema.sql");

/// The sweep file at `path` (a `base` path in it is relative to the file's folder), its
/// trials validated, as JSON: `{"file", "text", "hash", "base", "schema", "trials"}` where
/// each trial is `{"id", "overrides", "config", "label", "folder"}` (`overrides` the JSON
/// object text the store keeps, `config` the resolved run config as TOML, `folder` relative
/// to the sweep's output folder).
#[pyfunction]
pub fn sweep_plan(path: PathBuf) -> PyResult<String> {
    let sweep = Sweep::load(&path).map_err(to_py)?;
    sweep.validate().map_err(to_py)?;
    let trials: Vec<serde_json::Value> = sweep
        .trials
        .iter()
        .map(|trial| {
            serde_json::json!({
                "id": trial.id,
                "overrides": trial.overrides_json(),
                "config": trial.config.to_toml(),
                "label": trial.label(),
                "folder": trial.folder().to_string_lossy(),
            })
        })
        .collect();
    let plan = serde_json::json!({
        "file": sweep.file,
        "text": sweep.text,
        "hash": sweep.hash,
        "base": sweep.base,
        "schema": SCHEMA,
        "trials": trials,
    });
    Ok(plan.to_string())
}

/// Runs the sweep file at `path` into `out` (its store and trial folders), as `igoal sweep
/// FILE --out OUT` does with the same options (`learner`: `--learner`, over every trial's;
/// `population_size`: `--population-size`); returns the outcome `igoal sweep --json`
/// prints. Notices (resuming, an edited file) go to stderr.
#[pyfunction]
#[pyo3(signature = (path, out, learner = None, jobs = 1, population_size = None,
    retry_failed = false, threads = None))]
#[allow(clippy::too_many_arguments)]
pub fn sweep_run(
    py: Python<'_>,
    path: PathBuf,
    out: PathBuf,
    learner: Option<&str>,
    jobs: usize,
    population_size: Option<usize>,
    retry_failed: bool,
    threads: Option<usize>,
) -> PyResult<String> {
    let mut sweep = Sweep::load(&path).map_err(to_py)?;
    if let Some(learner) = learner {
        sweep.set_learner(learner.parse().map_err(to_py)?);
    }
    let options = SweepOptions {
        jobs,
        threads,
        retry_failed,
        population_size,
        ..SweepOptions::default()
    };
    let outcome = py
        .detach(|| {
            igoal::sweep::run_sweep(&sweep, &out, &options, &|event| {
                if let Event::Notice(text) = event {
                    eprintln!("igoal: {text}");
                }
            })
        })
        .map_err(to_py)?;
    Ok(igoal::output::number::to_json(&outcome))
}
