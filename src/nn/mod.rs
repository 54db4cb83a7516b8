//! Small fully connected networks for Double DQN, EHER's TD-error ranking, CHER-RND's
//! novelty networks and frozen IGOAL adversaries.
//!
//! # Overview
//!
//! - [`Mlp`]: ReLU hidden layers, linear output, weights in one contiguous row-major
//!   vector (PyTorch `nn.Linear` layout), deterministic initialization from a `u64` seed.
//!   Every matrix product is a faer GEMM run with `Par::Seq`: parallelism belongs to the
//!   caller (rayon over environments or seeds), never inside a layer.
//! - [`Head`]: [`Head::Plain`] (the default) or [`Head::Dueling`] (Wang et al. 2016), built
//!   with [`Mlp::with_head`]. A dueling network of sizes `[in, .., h, n]` stores the
//!   parameters of a plain `[in, .., h, n + 1]` one, its last layer giving `[V, A_0, ..,
//!   A_{n-1}]` (row 0 of the last weight and bias is `V`), and returns the `n` Q-values
//!   `Q_a = V + A_a - mean_a' A_a'`. `layer_sizes` and `output_size` stay logical (ending
//!   in `n`); everything else (forward, backward, optimizers, target updates, snapshots)
//!   works unchanged for both heads.
//! - [`Workspace`] keeps the activations that [`Mlp::backward`] needs;
//!   [`InferenceWorkspace`] keeps only two ping-pong buffers for acting and ranking. Both
//!   are allocated once; the hot path allocates nothing.
//! - [`Loss`] (Huber/smooth L1 and mean squared error, mean-reduced like PyTorch), with
//!   [`Loss::evaluate_selected`] for the DQN case of one taken action per row.
//! - [`Gradients`] (flat, same layout as the parameters) with global-norm clipping;
//!   [`Adam`] (PyTorch's formula and defaults).
//! - Target networks: [`Mlp::copy_from`] (hard copy) and [`Mlp::polyak`].
//! - Snapshots: [`save`], [`load`] and [`load_expect`] write and read safetensors files
//!   with [`SnapshotMeta`]; see [`snapshot`] for the file contract.
//!
//! Invariant: `nn` knows nothing of environments, replay or algorithms; inside the crate it
//! names only `atomic_file` (snapshots are written through it), `config_enum` (the spelling
//! of its config enums) and `rng` (the SplitMix64 stream its initial weights come from);
//! `tests/layering.rs` holds this. Outside it: faer, safetensors, serde, serde_json, strum
//! and thiserror.
//!
//! # Performance
//!
//! Every GEMM is faer with `Par::Seq`, and nothing allocates after warm-up
//! (`tests/allocations.rs`). Measured timings are records with their date and machine in
//! `benches/runs/` (`2026-12-13-nn-mlp.md`), not here.
//!
//! # Example: one Double DQN update
//!
//! ```
//! use igoal::nn::{Adam, AdamConfig, Gradients, Loss, Mlp, Workspace, argmax_rows};
//!
//! let (batch, num_actions, gamma) = (4, 2, 0.9);
//! let mut online = Mlp::new(&[3, 16, num_actions], 0)?;
//! let mut target = online.clone();
//! let mut workspace = Workspace::new(&online, 2 * batch);
//! let mut target_workspace = Workspace::new(&target, batch);
//! let mut gradients = Gradients::new(&online);
//! let mut adam = Adam::new(&online, AdamConfig { learning_rate: 5e-4, ..AdamConfig::default() });
//!
//! // Rows 0..batch are s, rows batch..2 batch are s': one GEMM per layer for both.
//! let states_then_next: Vec<f32> = (0..2 * batch * 3).map(|index| index as f32 * 0.1).collect();
//! let taken = [0u32, 1, 1, 0];
//! let rewards = [-1.0f32, -1.0, 0.0, -1.0];
//! let terminated = [false, false, true, false];
//!
//! let q_both = online.forward_into(&states_then_next, 2 * batch, &mut workspace).to_vec();
//! let mut greedy_next = [0u32; 4];
//! argmax_rows(&q_both[batch * num_actions..], num_actions, &mut greedy_next);
//! let q_target_next = target.forward_into(&states_then_next[batch * 3..], batch, &mut target_workspace);
//! let targets: Vec<f32> = (0..batch)
//!     .map(|row| {
//!         let bootstrap = q_target_next[row * num_actions + greedy_next[row] as usize];
//!         rewards[row] + if terminated[row] { 0.0 } else { gamma * bootstrap }
//!     })
//!     .collect();
//!
//! let mut q_gradient = vec![0.0; batch * num_actions];
//! let loss = Loss::default().evaluate_selected(&q_both[..batch * num_actions], &taken, &targets, &mut q_gradient);
//! // Back-propagate the s rows only; the s' rows cost nothing.
//! online.backward(&states_then_next, &mut workspace, &q_gradient, &mut gradients);
//! gradients.clip_to_global_norm(10.0);
//! adam.step(&mut online, &gradients);
//! target.polyak(&online, 0.05)?;
//! assert!(loss.is_finite());
//! # Ok::<(), igoal::nn::NnError>(())
//! ```

mod adam;
mod loss;
mod mlp;
#[cfg(test)]
mod reference;
pub mod snapshot;
pub mod sparse;

use std::path::PathBuf;

pub use adam::{Adam, AdamConfig};
pub use loss::Loss;
pub use mlp::{
    Gradients, Head, InferenceWorkspace, Initialization, Mlp, ValueStream, Workspace, argmax_rows,
    combine_dueling,
};
pub use snapshot::{SnapshotExpectation, SnapshotMeta, load, load_expect, save};

/// Everything that can go wrong building, updating, saving or loading a network.
///
/// Snapshot variants name the file, the problem and, where there is one, the fix.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// Layer sizes that cannot make a network.
    #[error("invalid network architecture {layer_sizes:?}: {reason}")]
    InvalidArchitecture {
        /// The sizes asked for.
        layer_sizes: Vec<usize>,
        /// What is wrong with them.
        reason: String,
    },
    /// Two networks that must match (online and target) do not: other sizes or heads.
    #[error(
        "network architectures differ: expected {expected:?} with a {expected_head} head, \
         found {found:?} with a {found_head} head"
    )]
    ArchitectureMismatch {
        /// Sizes of the network being updated.
        expected: Vec<usize>,
        /// Head of the network being updated.
        expected_head: Head,
        /// Sizes of the network it was given.
        found: Vec<usize>,
        /// Head of the network it was given.
        found_head: Head,
    },
    /// An argument outside its valid range.
    #[error("invalid {name}: {reason}")]
    InvalidArgument {
        /// The argument's name.
        name: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// The file could not be read or written.
    #[error("snapshot {}: {source}", path.display())]
    Io {
        /// The snapshot file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The path is not a regular file (a folder, a FIFO, a device): it is never opened, so
    /// a FIFO cannot block the load and a device cannot feed it without end.
    #[error(
        "snapshot {}: {kind}, not a regular file; name a *.safetensors file written by igoal",
        path.display()
    )]
    NotAFile {
        /// The path given.
        path: PathBuf,
        /// What it is instead, in words.
        kind: &'static str,
    },
    /// The file ends before the data its header announces.
    #[error(
        "snapshot {}: truncated, {actual_bytes} bytes but at least {expected_bytes} expected; \
         the write or copy was interrupted, copy or save it again",
        path.display()
    )]
    Truncated {
        /// The snapshot file.
        path: PathBuf,
        /// Bytes the header implies.
        expected_bytes: u64,
        /// Bytes present.
        actual_bytes: u64,
    },
    /// The file is not a well-formed safetensors file.
    #[error("snapshot {}: corrupt, {reason}", path.display())]
    Corrupt {
        /// The snapshot file.
        path: PathBuf,
        /// What failed to parse.
        reason: String,
    },
    /// A `__metadata__` entry is missing or does not parse.
    #[error("snapshot {}: metadata `{key}` {reason}", path.display())]
    InvalidMetadata {
        /// The snapshot file.
        path: PathBuf,
        /// The metadata key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A tensor the architecture needs is absent.
    #[error("snapshot {}: tensor `{tensor}` is missing", path.display())]
    MissingTensor {
        /// The snapshot file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
    },
    /// A tensor the architecture does not have.
    #[error(
        "snapshot {}: unexpected tensor `{tensor}` for layer sizes {layer_sizes:?}; \
         the metadata and the tensors disagree",
        path.display()
    )]
    UnexpectedTensor {
        /// The snapshot file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// The sizes the metadata declares.
        layer_sizes: Vec<usize>,
    },
    /// A tensor stored as something other than F32.
    #[error("snapshot {}: tensor `{tensor}` has dtype {found}, expected F32", path.display())]
    WrongDtype {
        /// The snapshot file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// Its dtype.
        found: String,
    },
    /// A tensor whose shape does not fit the declared architecture.
    #[error(
        "snapshot {}: tensor `{tensor}` has shape {found:?}, expected {expected:?} \
         ([outputs, inputs] for weights)",
        path.display()
    )]
    ShapeMismatch {
        /// The snapshot file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// The shape the architecture implies.
        expected: Vec<usize>,
        /// The shape stored.
        found: Vec<usize>,
    },
    /// A NaN or infinite weight (training diverged before the snapshot).
    #[error(
        "snapshot {}: tensor `{tensor}` holds {value} at index {index}; training diverged \
         before this snapshot, use an earlier one",
        path.display()
    )]
    NonFiniteWeight {
        /// The snapshot file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// Flat index inside the tensor.
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// The snapshot's architecture is not the one the caller needs.
    #[error(
        "snapshot {}: layer sizes {found:?}, but {expected:?} are required; it was trained \
         with another observation encoding or network config",
        path.display()
    )]
    SnapshotArchitectureMismatch {
        /// The snapshot file.
        path: PathBuf,
        /// Sizes the caller needs.
        expected: Vec<usize>,
        /// Sizes in the file.
        found: Vec<usize>,
    },
    /// The snapshot was trained on another environment.
    #[error(
        "snapshot {}: trained on env `{found}`, but `{expected}` is required",
        path.display()
    )]
    EnvMismatch {
        /// The snapshot file.
        path: PathBuf,
        /// Environment the caller needs.
        expected: String,
        /// Environment in the file.
        found: String,
    },
}
