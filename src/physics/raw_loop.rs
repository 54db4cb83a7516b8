//! The kernel stepped from a plain Python loop: what the bridge is measured against
//! (`igoal bench physics`, the `physics_bridge` benches).

use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::kernel::describe_python_error;
use super::{Backend, KernelConfig, python};
use crate::config_enum::ConfigName;
use crate::error::{Error, Result};

/// The same kernel driven from a plain Python loop, the baseline the bridge is measured
/// against: `k.step(qpos, qvel, actions[i % 16], None, out_qpos=qpos, out_qvel=qvel)` with
/// pre-generated int64 actions, and the reference layout copied back in every 50 steps (the
/// env's episode length, so both see fresh layouts as often).
pub struct RawKernelLoop {
    globals: Py<PyDict>,
}

const RAW_KERNEL_LOOP: &str = r#"
import importlib
import time
import numpy as np
import igoal_kernels

def setup(module, backend, n):
    global k, qpos, qvel, start, actions, step
    k = importlib.import_module(module).make_kernel(backend, n)
    start, _ = igoal_kernels.random_layout(np.random.default_rng(0), n)
    qpos = start.copy()
    qvel = np.zeros_like(qpos)
    rng = np.random.default_rng(1)
    actions = [rng.integers(0, 9, n).astype(np.int64) for _ in range(16)]
    step = 0

def run(steps):
    global step
    t = time.perf_counter()
    for _ in range(steps):
        if step % 50 == 0:
            qpos[...] = start
            qvel[...] = 0.0
        k.step(qpos, qvel, actions[step % 16], None, out_qpos=qpos, out_qvel=qvel)
        step += 1
    return time.perf_counter() - t
"#;

impl RawKernelLoop {
    /// Builds the kernel for `num_envs` envs in the embedded Python (venv as the env finds it).
    pub fn new(backend: Backend, num_envs: usize) -> Result<Self> {
        Self::with_kernel(
            &KernelConfig {
                backend,
                ..Default::default()
            },
            num_envs,
        )
    }

    /// Like [`RawKernelLoop::new`] with the kernel module and `sys.path` of `config` (the
    /// benchmark's no-physics kernel, say).
    pub fn with_kernel(config: &KernelConfig, num_envs: usize) -> Result<Self> {
        let backend = config.backend;
        Python::attach(|py| {
            let venv = python::venv_path(config.venv.as_deref());
            python::import_module(py, &venv, &config.python_path, &config.module)?;
            let fail = |error: PyErr| {
                Error::Message(format!(
                    "the raw kernel loop failed: {}",
                    describe_python_error(py, &error)
                ))
            };
            let globals = PyDict::new(py);
            let code = std::ffi::CString::new(RAW_KERNEL_LOOP).expect("no NUL in the script");
            py.run(&code, Some(&globals), None).map_err(fail)?;
            globals
                .get_item("setup")
                .and_then(|setup| {
                    setup.expect("setup is defined").call1((
                        config.module.as_str(),
                        backend.name(),
                        num_envs,
                    ))
                })
                .map_err(fail)?;
            Ok(RawKernelLoop {
                globals: globals.unbind(),
            })
        })
    }

    /// Runs `steps` kernel steps; the wall time Python measured around the loop.
    pub fn run(&mut self, steps: usize) -> Result<std::time::Duration> {
        Python::attach(|py| {
            let seconds: f64 = self
                .globals
                .bind(py)
                .get_item("run")
                .and_then(|run| run.expect("run is defined").call1((steps,))?.extract())
                .map_err(|error| {
                    Error::Message(format!(
                        "the raw kernel loop failed: {}",
                        describe_python_error(py, &error)
                    ))
                })?;
            Ok(std::time::Duration::from_secs_f64(seconds))
        })
    }
}
