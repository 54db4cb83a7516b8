//! `reproduce`: the paper's experiment sets ([`igoal::reproduce`], what `igoal reproduce`
//! runs), locally, with the CLI's options under the same names; the result is the JSON
//! `igoal reproduce --json` prints. The door the device machine's Python uses for
//! `--learner jax` (its CPython is not the one the CLI links).

use std::path::PathBuf;

use igoal::reproduce::{Options, Trained, plan, preflight, reproduce_trained};
use pyo3::prelude::*;

use crate::error::to_py;

/// Runs set or group `name` into `out` (a folder per set) on the paper's budget, or the
/// smoke one, with `learner` (`faer` or `jax`) and `threads` rayon threads (`None`: every
/// core); returns the sets' summaries as JSON.
#[pyfunction]
#[pyo3(signature = (name, out, smoke = false, learner = "faer", threads = None))]
pub fn reproduce(
    py: Python<'_>,
    name: &str,
    out: PathBuf,
    smoke: bool,
    learner: &str,
    threads: Option<usize>,
) -> PyResult<String> {
    let options = Options {
        smoke,
        learner: learner.parse().map_err(to_py)?,
    };
    let parts = plan(name).map_err(to_py)?;
    preflight(&parts).map_err(to_py)?;
    let threads = threads.unwrap_or_else(igoal::env::parallel::available_threads);
    let pool = igoal::env::parallel::rayon_pool(threads).map_err(to_py)?;
    let summaries = py
        .detach(|| {
            pool.install(|| {
                parts
                    .iter()
                    .map(|part| {
                        let trained = Trained::default();
                        reproduce_trained(part, &out, options, &trained, &|_, _, _| {})
                    })
                    .collect::<igoal::Result<Vec<_>>>()
            })
        })
        .map_err(to_py)?;
    Ok(igoal::output::number::to_json(&summaries))
}
