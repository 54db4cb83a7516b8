//! igoal: batched goal-conditioned reinforcement learning in the presence of an adversary.
//!
//! - [`algo`]: Double DQN with hindsight relabelling, evaluation.
//! - [`run`]: run configs, presets, multi-seed runs, run folders (CSV, figures, snapshots,
//!   resume) and experiments (variants, held-out stages); the TOML merge behind `--set`.
//! - [`report`]: `igoal report`: a run, experiment, reproduce or sweep folder as one
//!   self-contained HTML page and a Markdown twin.
//! - `render` (feature `python`): `igoal render clevr-play`, CLEVR-Play's top-down scene
//!   after a reset or a snapshot's greedy episode.
//! - [`reproduce`]: the paper's experiment sets as one command each (`igoal reproduce`).
//! - [`env`]: the lockstep structure-of-arrays env engine (DigitFlip, BitFlip, CLEVR-Play)
//!   with its adversary slot, registry and observation encoders.
//! - `physics` (feature `python`, the default): the pyo3 bridge to the CLEVR-Play physics
//!   kernels in `kernels/`; the only module that touches Python.
//! - [`rng`]: counter-based random streams keyed by (seed, env id, episode).
//! - [`replay`]: the episode replay buffer and hindsight goal selection.
//! - [`nn`]: small faer MLPs (forward, backward, Adam, Huber/MSE, clipping, target updates)
//!   and safetensors snapshots with metadata.
//! - [`figures`]: SVG/PNG figures in the paper's style (line figures with inter-quartile
//!   bands, heatmaps, scenes), text in an embedded font.
//! - [`output`]: what runs write besides figures: learning-curve aggregation (median and
//!   inter-quartile range), CSVs, the number rule of every CSV and JSON file, TensorBoard
//!   event files, the atomic writer.
//! - [`sweep`]: hyperparameter sweeps (grid and random draws over a base config) into a
//!   resumable SQLite store. Without the feature `sweep` (no SQLite) only sweep files are
//!   parsed into trials: what the Python door needs to run them on Ray.
//! - [`ceiling`]: exact success ceilings of DigitFlip by dynamic programming
//!   (`igoal ceiling`), with a Monte Carlo fallback.
//! - [`bench`]: the throughput measurements behind `igoal bench`.
//! - [`config_enum`]: `config_enum!` and `ConfigName`, the one spelling of every config
//!   enum's names (CLI, TOML, errors).
//! - [`preset_files`]: `presets/*.toml` read into the embedded preset table (`build.rs`).
//!
//! ARCHITECTURE.md at the repository root is the map.

pub mod algo;
pub mod atomic_file;
pub mod bench;
pub mod ceiling;
pub mod checkpoint;
pub mod config_enum;
pub mod env;
pub mod error;
pub mod figures;
pub mod nn;
pub mod output;
#[cfg(feature = "python")]
pub mod physics;
pub mod preset_files;
#[cfg(feature = "python")]
pub mod render;
pub mod replay;
pub mod report;
pub mod reproduce;
pub mod rng;
pub mod run;
#[cfg(feature = "sweep")]
pub mod sweep;
pub mod venv;
/// Sweep files into trials (`src/sweep/file.rs`, the same parser as `igoal sweep`), in a
/// build without the store (the feature `sweep` adds it, its runner and `igoal sweep`).
/// The Python extension builds this way: its sweeps on Ray write the store with Python's
/// own sqlite3, and one process must not hold two copies of SQLite on one database file.
#[cfg(not(feature = "sweep"))]
pub mod sweep {
    mod file;

    pub use file::{Bounds, Distribution, Random, Sweep, Trial, text_hash, trial_steps};
}

pub use error::{Error, Result};
