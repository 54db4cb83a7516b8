//! `bench_env` and `bench_physics`: igoal's throughput benchmarks (`igoal bench env`,
//! `igoal bench physics`) run inside the Python that imported igoal.
//!
//! This is how the CLEVR-Play bridge is measured on a machine whose Python is not the one
//! the `igoal` binary embeds (a GPU box with its own CUDA Python): the same Rust env and
//! bridge, calling the physics kernels of the host interpreter's `sys.path`.
//!
//! Threads: the benchmark runs on a rayon pool of its own ([`igoal::bench::on_threads`])
//! while the calling thread waits detached from the interpreter; CLEVR-Play's kernel calls
//! re-attach from that pool's thread (the GIL is free then). This is the one place where
//! Python is called from a thread other than the caller's.

use igoal::env::registry::EnvOptions;
use pyo3::prelude::*;

use crate::error::to_py;

/// Env throughput with random actions, as `igoal bench env ID --json` reports it.
#[pyfunction]
#[pyo3(signature = (env_id, num_envs, steps, threads = 1, backend = None, adversary = None))]
pub fn bench_env(
    py: Python<'_>,
    env_id: &str,
    num_envs: usize,
    steps: usize,
    threads: usize,
    backend: Option<String>,
    adversary: Option<String>,
) -> PyResult<String> {
    let mut options = EnvOptions {
        backend,
        ..EnvOptions::default()
    };
    if let Some(kind) = adversary {
        options.adversary = kind.parse().map_err(to_py)?;
    }
    let id = igoal::env::registry::parse(env_id).map_err(to_py)?;
    let report = py
        .detach(|| igoal::bench::bench_env(&id, &options, num_envs, steps, threads))
        .map_err(to_py)?;
    Ok(igoal::output::number::to_json(&report))
}

/// CLEVR-Play's bridge against the same kernel driven from a Python loop, as
/// `igoal bench physics --json` reports it.
#[pyfunction]
#[pyo3(signature = (backend, num_envs, steps, rounds = 3, threads = 1))]
pub fn bench_physics(
    py: Python<'_>,
    backend: &str,
    num_envs: usize,
    steps: usize,
    rounds: usize,
    threads: usize,
) -> PyResult<String> {
    let backend: igoal::physics::Backend = backend.parse().map_err(to_py)?;
    let report = py
        .detach(|| {
            igoal::bench::on_threads(threads, || {
                igoal::bench::bench_physics_bridge(backend, num_envs, steps, rounds)
            })
        })
        .map_err(to_py)?;
    Ok(igoal::output::number::to_json(&report))
}
