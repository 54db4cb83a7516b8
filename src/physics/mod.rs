//! The physics bridge: CLEVR-Play's step kernels (`kernels/`, Python) driven from Rust
//! through pyo3. Built with the `python` feature (the default) only; the whole crate's
//! Python (pyo3, numpy, the interpreter's lock) is here.
//!
//! | piece | what it does |
//! |---|---|
//! | [`python`] | finds the kernels' venv (`$IGOAL_VENV`, else `<repo>/.venv`), puts its site-packages on the embedded interpreter's `sys.path`, imports the kernel module; anything missing is an [`Error::Setup`](crate::Error::Setup) naming `igoal setup` |
//! | [`PhysicsKernel`] | one kernel `igoal_kernels.make_kernel(backend, num_envs, ...)` and the numpy arrays it steps: `qpos`, `qvel` (`N x 12` float64) and the action vector (`N` int64), allocated once |
//! | [`Attached`] | a kernel while [`PhysicsKernel::attached`] holds the interpreter for one lockstep step: its `step` and `move` calls attached, Rust work on the arrays detached |
//! | [`RawKernelLoop`] | the same kernel stepped from a plain Python loop: the baseline of `igoal bench physics` |
//!
//! The contract with the kernel is `kernels/README.md`. The arrays are created by numpy once,
//! at construction, and never reallocated; Rust reads and writes them in place through
//! their data pointers (zero copy across the boundary), and one lockstep step is one Python
//! call, `k.step(qpos, qvel, actions, None, out_qpos=qpos, out_qvel=qvel)`, whose in-place
//! outputs are the same arrays. Python exceptions (the kernels' `NonFiniteStateError`
//! with its `env_ids`, or anything else) come back as [`Error::Physics`](crate::Error::Physics)
//! naming the backend, the lockstep step and the env ids.
//!
//! Invariant: this module knows nothing of goals, rewards or adversaries; it moves state
//! arrays through a kernel. `env/clevr_play/` owns the env semantics.

pub mod kernel;
pub mod python;
mod raw_loop;

pub use kernel::{Attached, KernelConfig, PhysicsKernel, StateArrays};
pub use raw_loop::RawKernelLoop;

use crate::config_enum::{ConfigName, config_enum};

/// Positions per env in `qpos` (player x, y, then five spheres' x, y).
pub const NQ: usize = 12;
/// Velocities per env in `qvel` (same layout as `qpos`).
pub const NV: usize = 12;
/// Discrete actions: the 8 compass directions N, NE, E, SE, S, SW, W, NW, then zero.
pub const NUM_ACTIONS: usize = 9;
/// Physics substeps of 0.01 s per move (the kernels' `K`).
pub const SUBSTEPS: usize = 10;
/// MuJoCo timestep, seconds.
pub const TIMESTEP: f64 = 0.01;
/// Velocity change of one compass action, m/s (the kernels' `dv`).
pub const DV: f64 = 0.2;
/// The player's speed clamp, m/s.
pub const VMAX: f64 = 0.6;

config_enum! {
    /// Which physics engine steps the scene (`kernels/README.md`, "backends").
    #[names = "lowercase"]
    #[derive(Default, Hash)]
    pub enum Backend {
        /// MuJoCo's C engine, batched on a thread pool (`mujoco.batch`): the CPU default.
        #[default]
        Mujoco,
        /// MJX on JAX (XLA:CPU or GPU), float32 physics.
        Mjx,
        /// MuJoCo Warp: CUDA GPUs only.
        Warp,
    }
}

impl ConfigName for Backend {
    const PARAMETER: &'static str = "physics backend";
}
