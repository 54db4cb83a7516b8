//! `igoal._native`: the Rust side of the `igoal` Python package.
//!
//! - [`vector`]: `VecEnvCore`, a Rust batch env whose outputs are zero-copy numpy views
//!   (the gymnasium `VectorEnv` in `python/igoal/vector.py` wraps it);
//! - [`train`]: whole training runs with a per-evaluation callback;
//! - [`policy`]: snapshots loaded as greedy policies.
//!
//! Invariant: Python is only ever called from the thread that called into this module;
//! Rust compute (env steps, training, forward passes) runs detached from the interpreter,
//! and rayon workers never see a Python object.

mod error;
mod policy;
mod train;
mod vector;

use pyo3::prelude::*;

#[pymodule]
mod _native {
    #[pymodule_export]
    use crate::vector::VecEnvCore;

    #[pymodule_export]
    use crate::policy::{Policy, load_policy};

    #[pymodule_export]
    use crate::train::{config_json, config_toml, presets, train};

    use pyo3::prelude::*;

    #[pymodule_init]
    fn init(module: &Bound<'_, PyModule>) -> PyResult<()> {
        module.add("__version__", env!("CARGO_PKG_VERSION"))?;
        Ok(())
    }
}
