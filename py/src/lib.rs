//! `igoal._native`: the Rust side of the `igoal` Python package.
//!
//! - [`vector`]: `VecEnvCore`, a Rust batch env whose outputs are zero-copy numpy views
//!   (the gymnasium `VectorEnv` in `python/igoal/vector.py` wraps it);
//! - [`train`]: whole training runs with a per-evaluation callback;
//! - [`policy`]: snapshots loaded as greedy policies;
//! - [`bench`]: the env and physics-bridge throughput benchmarks;
//! - [`ceiling`]: DigitFlip's exact success ceilings (`igoal ceiling`);
//! - [`sweep`]: sweep files resolved into trials (for `igoal.tune.sweep`);
//! - [`language`]: CLEVR-Play's language goals (triples, text, the relation predicate).
//!
//! Invariant: Python is only ever called from the thread that called into this module;
//! Rust compute (env steps, training, forward passes) runs detached from the interpreter,
//! and rayon workers never see a Python object (except [`bench`]'s CLEVR-Play kernel calls,
//! made from the benchmark's own thread while the caller waits detached).

/// `with_env!` over the discrete envs the Python door offers: CLEVR-Play's f32 rows are
/// refused when a vector env or policy is built ([`clevr_play_not_offered`]), so its arm
/// cannot be reached.
macro_rules! discrete {
    ($any:expr, $env:ident => $body:expr) => {
        igoal::with_discrete_env!($any, $env => $body, _ => unreachable!(
            "clevr-play is refused when the vector env or policy is built"
        ))
    };
}

/// CLEVR-Play from Python is not offered yet.
pub(crate) fn clevr_play_not_offered() -> pyo3::PyErr {
    pyo3::exceptions::PyValueError::new_err(
        "clevr-play is not offered by the Python vector env yet (its rows are f32 physics \
         state); use it from Rust (`igoal train --env clevr-play`) or use digitflip / bitflip",
    )
}

mod bench;
mod ceiling;
mod error;
mod language;
mod policy;
mod reproduce;
mod sweep;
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
    use crate::bench::{bench_env, bench_physics};

    #[pymodule_export]
    use crate::ceiling::ceiling;

    #[pymodule_export]
    use crate::train::{config_json, config_toml, presets, train};

    #[pymodule_export]
    use crate::reproduce::reproduce;

    #[pymodule_export]
    use crate::sweep::{sweep_plan, sweep_run};

    #[pymodule_export]
    use crate::language::{language_became_true, language_holds, language_parse, language_triples};

    use pyo3::prelude::*;

    #[pymodule_init]
    fn init(module: &Bound<'_, PyModule>) -> PyResult<()> {
        module.add("__version__", env!("CARGO_PKG_VERSION"))?;
        Ok(())
    }
}
