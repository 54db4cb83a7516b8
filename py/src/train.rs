//! `train`: a whole multi-seed run ([`igoal::run::run_observed`]) from Python, with
//! each evaluation handed to a Python callback as soon as it is made.
//!
//! Threads: the run goes on a scoped thread of its own (its seeds on rayon workers) while the
//! calling thread waits, detached from the interpreter, on a channel of evaluations. Only
//! the calling thread ever touches Python: it calls `on_eval` and checks for signals, so
//! Ray Tune's `report` runs in the thread Ray expects and Ctrl-C works. A callback that
//! raises (or Ctrl-C) stops every seed at its next evaluation, and the exception is raised
//! once the run has stopped.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, mpsc};
use std::time::Duration;

use igoal::algo::EvalPoint;
use igoal::run::{self, RunConfig, RunSummary};
use numpy::PyArray1;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::error::to_py;

/// Parses a config given as JSON (a Python dict, serialised), TOML text or a preset name.
pub fn resolve(config: &str, format: &str) -> PyResult<RunConfig> {
    match format {
        "json" => serde_json::from_str(config)
            .map_err(|error| PyValueError::new_err(format!("run config: {error}"))),
        "toml" => RunConfig::from_toml(config, "run config").map_err(to_py),
        "preset" => run::preset(config).map_err(to_py),
        other => Err(PyValueError::new_err(format!(
            "config format `{other}` is not one of json, toml, preset"
        ))),
    }
}

/// The resolved config as JSON (validated), for `igoal.preset` and `igoal.resolve_config`.
#[pyfunction]
pub fn config_json(config: &str, format: &str) -> PyResult<String> {
    let config = resolve(config, format)?;
    config.validate().map_err(to_py)?;
    Ok(serde_json::to_string(&config).expect("run configs serialise"))
}

/// The resolved config as TOML, as `config.toml` of a run folder holds it.
#[pyfunction]
pub fn config_toml(config: &str, format: &str) -> PyResult<String> {
    Ok(resolve(config, format)?.to_toml())
}

/// The preset names.
#[pyfunction]
pub fn presets() -> Vec<&'static str> {
    run::PRESETS.iter().map(|(name, _)| *name).collect()
}

enum Message {
    Eval(u64, EvalPoint),
    Done(Box<igoal::Result<RunSummary>>),
}

fn point_dict<'py>(
    py: Python<'py>,
    adversary: &str,
    seed: u64,
    point: &EvalPoint,
) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    dict.set_item("seed", seed)?;
    dict.set_item("adversary", adversary)?;
    dict.set_item("step", point.step)?;
    dict.set_item("success_rate", point.success_rate)?;
    dict.set_item("mean_success_length", point.mean_success_length)?;
    dict.set_item("mean_td_error", point.mean_td_error)?;
    dict.set_item("chosen_td_error", point.chosen_td_error)?;
    dict.set_item("candidate_td_error", point.candidate_td_error)?;
    dict.set_item("ranked_fraction", point.ranked_fraction)?;
    Ok(dict)
}

/// Trains every seed of a config; returns `{"config", "summary", "seeds", "out"}` where
/// `seeds` holds one dict of numpy curves per seed. `on_eval(point: dict)` is called after
/// each evaluation of each seed (in the calling thread).
#[pyfunction]
#[pyo3(signature = (config, format, out=None, on_eval=None))]
pub fn train<'py>(
    py: Python<'py>,
    config: &str,
    format: &str,
    out: Option<PathBuf>,
    on_eval: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let config = resolve(config, format)?;
    let (sender, receiver) = mpsc::channel::<Message>();
    // `Receiver` is not `Sync`; the mutex lets the detached closure borrow it.
    let receiver = Mutex::new(receiver);
    let stop = AtomicBool::new(false);
    let mut raised: Option<PyErr> = None;

    let result = std::thread::scope(|scope| {
        let done = sender.clone();
        let (config, out, stop, sender) = (&config, out.as_deref(), &stop, &sender);
        scope.spawn(move || {
            let result = run::run_observed(config, out, &|_, _| {}, &|seed, point| {
                if stop.load(Ordering::Relaxed) {
                    return ControlFlow::Break(());
                }
                // The receiver outlives the run; a send can only fail after it has gone.
                let _ = sender.send(Message::Eval(seed, *point));
                ControlFlow::Continue(())
            });
            let _ = done.send(Message::Done(Box::new(result)));
        });
        loop {
            let message = py.detach(|| {
                receiver
                    .lock()
                    .expect("only this thread locks the receiver")
                    .recv_timeout(Duration::from_millis(50))
            });
            match message {
                Ok(Message::Eval(seed, point)) => {
                    if let (Some(callback), None) = (&on_eval, &raised) {
                        let adversary = config.eval.adversary.to_string();
                        let called = point_dict(py, &adversary, seed, &point)
                            .and_then(|dict| callback.call1((dict,)).map(drop));
                        if let Err(error) = called {
                            raised = Some(error);
                            stop.store(true, Ordering::Relaxed);
                        }
                    }
                }
                Ok(Message::Done(result)) => break Some(*result),
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if let Err(error) = py.check_signals() {
                        raised.get_or_insert(error);
                        stop.store(true, Ordering::Relaxed);
                    }
                }
                // The run thread panicked; the scope re-raises its panic on exit.
                Err(mpsc::RecvTimeoutError::Disconnected) => break None,
            }
        }
    });
    if let Some(error) = raised {
        return Err(error);
    }
    let summary = result
        .expect("a run thread that did not panic reports its result")
        .map_err(to_py)?;
    result_dict(py, &config, &summary, out)
}

fn result_dict<'py>(
    py: Python<'py>,
    config: &RunConfig,
    summary: &RunSummary,
    out: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let json = py.import("json")?;
    let result = PyDict::new(py);
    let config_json = serde_json::to_string(config).expect("run configs serialise");
    result.set_item("config", json.call_method1("loads", (config_json,))?)?;
    let summary_json = igoal::output::number::to_json(summary);
    result.set_item("summary", json.call_method1("loads", (summary_json,))?)?;
    let seeds = PyList::empty(py);
    for run in &summary.runs {
        let seed = PyDict::new(py);
        seed.set_item("seed", run.seed)?;
        let column = |pick: fn(&EvalPoint) -> f64| run.evals.iter().map(pick).collect::<Vec<_>>();
        let steps: Vec<u64> = run.evals.iter().map(|point| point.step).collect();
        seed.set_item("steps", PyArray1::from_vec(py, steps))?;
        for (name, pick) in [
            (
                "success_rate",
                (|p| p.success_rate) as fn(&EvalPoint) -> f64,
            ),
            ("mean_success_length", |p| p.mean_success_length),
            ("mean_td_error", |p| p.mean_td_error),
            ("chosen_td_error", |p| p.chosen_td_error),
            ("candidate_td_error", |p| p.candidate_td_error),
            ("ranked_fraction", |p| p.ranked_fraction),
        ] {
            seed.set_item(name, PyArray1::from_vec(py, column(pick)))?;
        }
        seed.set_item("env_steps", run.env_steps)?;
        seed.set_item("episodes", run.episodes)?;
        seed.set_item("gradient_steps", run.gradient_steps)?;
        seed.set_item("seconds", run.seconds)?;
        let snapshot = out.as_ref().map(|out| {
            out.join("snapshots")
                .join(format!("seed-{}.safetensors", run.seed))
        });
        seed.set_item("snapshot", snapshot)?;
        seeds.append(seed)?;
    }
    result.set_item("seeds", seeds)?;
    result.set_item("out", out)?;
    Ok(result)
}
