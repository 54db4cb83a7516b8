//! igoal: batched goal-conditioned reinforcement learning in the presence of an adversary.
//!
//! - [`algo`]: Double DQN with hindsight relabelling, evaluation.
//! - [`experiment`]: multi-seed runs, presets and run folders (CSV, figures, snapshots).
//! - [`reproduce`]: the paper's experiment sets as one command each (`igoal reproduce`).
//! - [`env`]: the lockstep structure-of-arrays env engine (DigitFlip, BitFlip, CLEVR-Play)
//!   with its adversary slot, registry and observation encoders.
//! - `physics` (feature `python`, the default): the pyo3 bridge to the CLEVR-Play physics
//!   kernels in `kernels/`; the only module that touches Python.
//! - [`rng`]: counter-based random streams keyed by (seed, env id, episode).
//! - [`replay`]: the episode replay buffer and hindsight goal selection.
//! - [`nn`]: small faer MLPs (forward, backward, Adam, Huber/MSE, clipping, target updates)
//!   and safetensors snapshots with metadata.
//! - [`report`]: learning-curve aggregation (median and inter-quartile range), CSV, and
//!   SVG/PNG figures in the paper's style.
//! - [`sweep`]: hyperparameter sweeps (grid and random draws over a base config) into a
//!   resumable SQLite store.
//! - [`bench`]: the throughput measurements behind `igoal bench`.
//!
//! ARCHITECTURE.md at the repository root is the map.

pub mod algo;
pub mod atomic_file;
pub mod bench;
pub mod checkpoint;
pub mod env;
pub mod error;
pub mod experiment;
pub mod nn;
#[cfg(feature = "python")]
pub mod physics;
pub mod replay;
pub mod report;
pub mod reproduce;
pub mod rng;
#[cfg(feature = "sweep")]
pub mod sweep;

pub use error::{Error, Result};
