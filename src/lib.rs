//! igoal: batched goal-conditioned reinforcement learning in the presence of an adversary.
//!
//! - [`env`]: the lockstep structure-of-arrays env engine (DigitFlip, BitFlip) with its
//!   adversary slot, registry and observation encoders.
//! - [`algo`]: Double DQN with hindsight relabelling, evaluation.
//! - [`experiment`]: multi-seed runs, presets and run folders (CSV, figures, snapshots).
//! - [`rng`]: counter-based random streams keyed by (seed, env id, episode).
//! - [`nn`]: small faer MLPs (forward, backward, Adam, Huber/MSE, clipping, target updates)
//!   and safetensors snapshots with metadata.
//! - [`report`]: learning-curve aggregation (median and inter-quartile range), CSV, and
//!   SVG/PNG figures in the paper's style.
//! - [`bench`]: the throughput measurements behind `igoal bench`.
//!
//! ARCHITECTURE.md at the repository root is the map.

pub mod algo;
pub mod bench;
pub mod env;
pub mod error;
pub mod experiment;
pub mod nn;
pub mod replay;
pub mod report;
pub mod rng;

pub use error::{Error, Result};
