//! The multilayer perceptron and its workspaces: the layout, forward and backward passes.
//! Beside it: `init.rs` (how initial weights are drawn, the constructors), `heads.rs` (the
//! plain and dueling heads, the separate value stream), `gradients.rs` (gradients and their
//! clipping), `tests.rs`.
//!
//! Layout (invariant): all parameters live in one contiguous `Vec<f32>`, layer after layer,
//! each layer its weight matrix `[outputs, inputs]` row-major (PyTorch's `nn.Linear`
//! layout) followed by its bias `[outputs]`. [`Gradients`] uses the same layout, so the
//! optimizer, clipping and Polyak averaging are loops over flat slices.
//!
//! Activations are row-major `[batch, features]`. A layer computes
//! `output = input · weightᵀ + bias` with one faer GEMM (`Par::Seq`), then adds the bias
//! and applies ReLU in a single pass over the output (hidden layers only; the last layer
//! is linear).
//!
//! Dueling head ([`Head::Dueling`], Wang et al. 2016): a network of layer sizes
//! `[in, h1, .., hk, n]` stores the parameters of a plain `[in, h1, .., hk, n + 1]`
//! network. Its last layer outputs `[V, A_0, .., A_{n-1}]` (weight row 0 and bias 0 are
//! the state value `V`, rows `1..=n` the advantages), and the forward pass returns
//! `Q_a = V + A_a - mean_a' A_a'`, `[batch, n]`. [`Mlp::layer_sizes`] and
//! [`Mlp::output_size`] describe that logical network (ending in `n`);
//! [`Mlp::weight`], [`Mlp::bias`], [`Mlp::parameters`] and [`Gradients`] the stored one.
//!
//! Separate value stream ([`ValueStream::Separate`], [`Mlp::dueling_separate`]):
//! stable-baselines 2's dueling policy, whose advantages and state value are two MLPs of
//! the same hidden widths `[h1, .., hk]` from the input, is stored as one dueling network
//! of doubled widths `[in, 2 h1, .., 2 hk, n]`. Every hidden layer's units are the
//! advantage block (the first half) then the value block (the second half). The first
//! layer is full (both streams read the input); every later layer is block-diagonal: the
//! advantage units read only the advantage block, the value units only the value block,
//! the last layer's `V` row only the value block and its `A` rows only the advantage
//! block. The weights off the blocks start at exactly zero and [`Mlp::backward`] zeroes
//! their gradients, so clipping, Adam, copies and Polyak averaging keep them at zero: the
//! forward pass, the workspaces, the sparse first layer and snapshots are those of a plain
//! dueling network, and compute exactly the two towers.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::NnError;
use super::sparse::{DenseBlock, FirstLayer};

mod gradients;
mod heads;
mod init;

pub use gradients::Gradients;
pub use heads::{Head, ValueStream, combine_dueling};
use heads::{dueling_gradient, stored_widths};
pub use init::Initialization;

/// Where one layer's parameters sit in the flat parameter vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct LayerShape {
    pub(super) inputs: usize,
    pub(super) outputs: usize,
    pub(super) weight_offset: usize,
    pub(super) bias_offset: usize,
}

impl LayerShape {
    fn weight_range(&self) -> core::ops::Range<usize> {
        self.weight_offset..self.weight_offset + self.inputs * self.outputs
    }

    fn bias_range(&self) -> core::ops::Range<usize> {
        self.bias_offset..self.bias_offset + self.outputs
    }
}

/// A fully connected network: ReLU after every hidden layer, linear output, and a
/// [`Head`] (plain, or dueling).
///
/// `layer_sizes` lists the widths from input to output, e.g. `[45, 64, 64, 2]` has three
/// layers. Cloning gives an independent copy (a target network, a frozen adversary).
#[derive(Clone, Debug)]
pub struct Mlp {
    /// Logical sizes: the last is the number of Q-values, whatever the head.
    layer_sizes: Vec<usize>,
    head: Head,
    /// [`ValueStream::Separate`]: the layers after the first are block-diagonal.
    value_stream: ValueStream,
    /// Stored shapes: a dueling head's last layer has one more output.
    layers: Vec<LayerShape>,
    parameters: Vec<f32>,
    /// Names these parameter values: a fresh number from [`next_generation`] whenever
    /// they may change (every `&mut` access), kept by a clone (same values). A sparse
    /// first layer's transposed weight is rebuilt only when it differs.
    generation: u64,
}

/// Equal architectures and parameters (the generation is bookkeeping, not the network).
impl PartialEq for Mlp {
    fn eq(&self, other: &Self) -> bool {
        self.layer_sizes == other.layer_sizes
            && self.head == other.head
            && self.value_stream == other.value_stream
            && self.layers == other.layers
            && self.parameters == other.parameters
    }
}

/// A number never handed out before in this process: the generation of parameters that
/// may just have changed.
fn next_generation() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

impl Mlp {
    /// Builds a network whose parameters are all zero (the loader fills them in).
    pub(super) fn zeros(layer_sizes: &[usize], head: Head) -> Result<Self, NnError> {
        if layer_sizes.len() < 2 {
            return Err(NnError::InvalidArchitecture {
                layer_sizes: layer_sizes.to_vec(),
                reason: "need at least an input and an output size".into(),
            });
        }
        if let Some(position) = layer_sizes.iter().position(|&size| size == 0) {
            return Err(NnError::InvalidArchitecture {
                layer_sizes: layer_sizes.to_vec(),
                reason: format!("size at position {position} is zero"),
            });
        }
        let overflow = || NnError::InvalidArchitecture {
            layer_sizes: layer_sizes.to_vec(),
            reason: "parameter count overflows usize".into(),
        };
        let mut layers = Vec::with_capacity(layer_sizes.len() - 1);
        let mut offset = 0usize;
        let last = layer_sizes.len() - 2;
        for (index, pair) in layer_sizes.windows(2).enumerate() {
            let inputs = pair[0];
            let outputs = if index == last {
                head.stored_outputs(pair[1]).ok_or_else(overflow)?
            } else {
                pair[1]
            };
            let weight_count = inputs.checked_mul(outputs).ok_or_else(overflow)?;
            layers.push(LayerShape {
                inputs,
                outputs,
                weight_offset: offset,
                bias_offset: offset + weight_count,
            });
            offset = offset
                .checked_add(weight_count)
                .and_then(|offset| offset.checked_add(outputs))
                .ok_or_else(overflow)?;
        }
        Ok(Self {
            layer_sizes: layer_sizes.to_vec(),
            head,
            value_stream: ValueStream::Shared,
            layers,
            parameters: vec![0.0; offset],
            generation: next_generation(),
        })
    }

    /// Number of parameters (weights and biases) a network of these sizes has, or `None`
    /// if it overflows. Lets the loader check a file's claim before allocating.
    pub fn parameter_count_of(layer_sizes: &[usize]) -> Option<usize> {
        Self::parameter_count_of_head(layer_sizes, Head::Plain)
    }

    /// [`Mlp::parameter_count_of`] for a network with `head` (a dueling head's last layer
    /// has one more output than `layer_sizes` ends in).
    pub fn parameter_count_of_head(layer_sizes: &[usize], head: Head) -> Option<usize> {
        let last = layer_sizes.len().checked_sub(2)?;
        layer_sizes
            .windows(2)
            .enumerate()
            .try_fold(0usize, |total, (index, pair)| {
                let outputs = if index == last {
                    head.stored_outputs(pair[1])?
                } else {
                    pair[1]
                };
                pair[0]
                    .checked_mul(outputs)?
                    .checked_add(outputs)?
                    .checked_add(total)
            })
    }

    /// Widths from input to output, the last being the number of Q-values whatever the
    /// head (a dueling network's last layer stores one more output, see the module doc).
    pub fn layer_sizes(&self) -> &[usize] {
        &self.layer_sizes
    }

    /// How the last layer's outputs become Q-values.
    pub fn head(&self) -> Head {
        self.head
    }

    /// Number of input features per row.
    pub fn input_size(&self) -> usize {
        self.layer_sizes[0]
    }

    /// Number of outputs per row (Q-values: one per action), whatever the head.
    pub fn output_size(&self) -> usize {
        self.layer_sizes[self.layer_sizes.len() - 1]
    }

    /// Number of layers (weight matrices).
    pub fn layer_count(&self) -> usize {
        self.layers.len()
    }

    /// Widest layer, input included and as stored (a dueling head's `n + 1` outputs): the
    /// size of one row of a scratch buffer.
    pub fn max_width(&self) -> usize {
        self.layers
            .iter()
            .map(|layer| layer.outputs)
            .fold(self.layer_sizes[0], usize::max)
    }

    /// All parameters, flat, in the layout the module doc describes.
    pub fn parameters(&self) -> &[f32] {
        &self.parameters
    }

    /// All parameters, flat and writable (the optimizer's view).
    pub fn parameters_mut(&mut self) -> &mut [f32] {
        self.generation = next_generation();
        &mut self.parameters
    }

    /// Names the current parameter values: changes whenever they may have changed.
    pub(super) fn generation(&self) -> u64 {
        self.generation
    }

    /// Weight matrix of `layer`, `[outputs, inputs]` row-major. A dueling network's last
    /// layer has `output_size + 1` rows, the state value's first.
    pub fn weight(&self, layer: usize) -> &[f32] {
        &self.parameters[self.layers[layer].weight_range()]
    }

    /// Bias of `layer`, `[outputs]` (`output_size + 1` for a dueling last layer).
    pub fn bias(&self, layer: usize) -> &[f32] {
        &self.parameters[self.layers[layer].bias_range()]
    }

    /// `(inputs, outputs)` of `layer` as stored.
    pub(super) fn layer_shape(&self, layer: usize) -> (usize, usize) {
        let shape = &self.layers[layer];
        (shape.inputs, shape.outputs)
    }

    pub(super) fn weight_mut(&mut self, layer: usize) -> &mut [f32] {
        let range = self.layers[layer].weight_range();
        &mut self.parameters_mut()[range]
    }

    pub(super) fn bias_mut(&mut self, layer: usize) -> &mut [f32] {
        let range = self.layers[layer].bias_range();
        &mut self.parameters_mut()[range]
    }

    /// Hard copy: `self = other`, without allocating (the DQN target network update).
    pub fn copy_from(&mut self, other: &Mlp) -> Result<(), NnError> {
        self.check_same_architecture(other)?;
        self.parameters.copy_from_slice(&other.parameters);
        // The same values as `other`'s: its transposed first layer serves both.
        self.generation = other.generation;
        Ok(())
    }

    /// Polyak averaging: `self = (1 - tau) * self + tau * other`.
    ///
    /// `self` is the target network and `other` the online one; `tau = 1` is a hard copy,
    /// `tau = 0` leaves `self` unchanged.
    pub fn polyak(&mut self, other: &Mlp, tau: f32) -> Result<(), NnError> {
        self.check_same_architecture(other)?;
        if !(0.0..=1.0).contains(&tau) {
            return Err(NnError::InvalidArgument {
                name: "tau",
                reason: format!("{tau} is outside [0, 1]"),
            });
        }
        let keep = 1.0 - tau;
        self.generation = next_generation();
        for (target, &online) in self.parameters.iter_mut().zip(&other.parameters) {
            *target = keep * *target + tau * online;
        }
        Ok(())
    }

    fn check_same_architecture(&self, other: &Mlp) -> Result<(), NnError> {
        if self.value_stream != other.value_stream {
            return Err(NnError::InvalidArgument {
                name: "value_stream",
                reason: format!(
                    "a network with a {} value stream cannot follow one with a {} value stream",
                    self.value_stream, other.value_stream
                ),
            });
        }
        if self.layer_sizes == other.layer_sizes && self.head == other.head {
            Ok(())
        } else {
            Err(NnError::ArchitectureMismatch {
                expected: self.layer_sizes.clone(),
                expected_head: self.head,
                found: other.layer_sizes.clone(),
                found_head: other.head,
            })
        }
    }

    /// Index of the first non-finite parameter, if any (NaN or infinite weights).
    pub fn first_non_finite(&self) -> Option<usize> {
        self.parameters.iter().position(|value| !value.is_finite())
    }

    /// Training forward pass: keeps every layer's activations in `workspace` for
    /// [`Mlp::backward`] and returns the outputs, `[batch, output_size]` row-major. The
    /// input is not copied: pass the same `input` to [`Mlp::backward`].
    ///
    /// `input` is `[batch, input_size]` row-major. Any batch works: a larger batch than
    /// the workspace has seen grows it once; after that nothing is allocated. DQN can stack
    /// `s` and `s'` into one batch and back-propagate through the `s` rows only (see
    /// [`Mlp::backward`]).
    ///
    /// # Panics
    /// If `input.len() != batch * input_size` or the workspace was built for another
    /// architecture.
    pub fn forward_into<'workspace>(
        &self,
        input: &[f32],
        batch: usize,
        workspace: &'workspace mut Workspace,
    ) -> &'workspace [f32] {
        self.check_input(input, batch);
        self.check_workspace(workspace);
        workspace.reserve(batch);
        workspace.batch = batch;
        for (index, layer) in self.layers.iter().enumerate() {
            let (before, after) = workspace.activations.split_at_mut(index);
            let output = &mut after[0][..batch * layer.outputs];
            if index == 0
                && let Some(sparse) = &mut workspace.sparse
            {
                let relu = self.layers.len() > 1;
                let input = DenseBlock::whole(input, batch, layer.inputs);
                sparse.product(self, input, Some(relu), output);
                continue;
            }
            let layer_input = if index == 0 {
                input
            } else {
                &before[index - 1][..batch * layer.inputs]
            };
            layer_forward(
                self,
                index,
                layer_input,
                output,
                &mut workspace.narrow_scratch,
                batch,
            );
        }
        let Workspace {
            activations,
            combined,
            ..
        } = workspace;
        let stored = &activations[self.layers.len() - 1];
        let output_size = self.output_size();
        match self.head {
            Head::Plain => &stored[..batch * output_size],
            Head::Dueling => {
                let q = &mut combined[..batch * output_size];
                combine_dueling(&stored[..batch * (output_size + 1)], q, output_size);
                q
            }
        }
    }

    /// Inference forward pass: only two ping-pong buffers, no stored activations, so one
    /// small workspace serves thousands of rows (acting, EHER candidate ranking).
    ///
    /// Returns `[batch, output_size]` row-major. Grows `workspace` once if `batch` exceeds
    /// what it has seen; allocation-free after that.
    ///
    /// # Panics
    /// If `input.len() != batch * input_size`.
    pub fn forward_inference<'workspace>(
        &self,
        input: &[f32],
        batch: usize,
        workspace: &'workspace mut InferenceWorkspace,
    ) -> &'workspace [f32] {
        self.check_input(input, batch);
        self.forward_inference_from(0, input, batch, workspace)
    }

    /// [`forward_inference`](Self::forward_inference) from layer `first_layer` on: `input`
    /// is `[batch, layer_sizes()[first_layer]]`, the activations that layer reads (after the
    /// previous layer's ReLU). EHER's ranking computes the first layer itself (it is linear
    /// in `[s | g]`, so `W_s s` is shared by every candidate goal of a transition) and runs
    /// the rest here.
    ///
    /// # Panics
    /// If `first_layer` is not a layer or `input` is not `batch` rows of its width.
    pub fn forward_inference_from<'workspace>(
        &self,
        first_layer: usize,
        input: &[f32],
        batch: usize,
        workspace: &'workspace mut InferenceWorkspace,
    ) -> &'workspace [f32] {
        assert!(first_layer < self.layers.len(), "no layer {first_layer}");
        assert_eq!(
            input.len(),
            batch * self.layers[first_layer].inputs,
            "input is not {batch} rows of layer {first_layer}'s width"
        );
        workspace.reserve(batch, self.max_width());
        let InferenceWorkspace {
            buffers: [first, second],
            narrow_scratch,
            sparse,
        } = workspace;
        let (mut source, mut destination) = (first, second);
        for (index, layer) in self.layers.iter().enumerate().skip(first_layer) {
            let output = &mut destination[..batch * layer.outputs];
            if index == 0
                && let Some(sparse) = sparse
            {
                let relu = self.layers.len() > 1;
                let input = DenseBlock::whole(input, batch, layer.inputs);
                sparse.product(self, input, Some(relu), output);
            } else {
                let layer_input: &[f32] = if index == first_layer {
                    input
                } else {
                    &source[..batch * layer.inputs]
                };
                layer_forward(self, index, layer_input, output, narrow_scratch, batch);
            }
            core::mem::swap(&mut source, &mut destination);
        }
        let output_size = self.output_size();
        match self.head {
            Head::Plain => &source[..batch * output_size],
            Head::Dueling => {
                let q = &mut destination[..batch * output_size];
                combine_dueling(&source[..batch * (output_size + 1)], q, output_size);
                q
            }
        }
    }

    /// Allocating convenience forward for tests and one-off evaluation.
    pub fn predict(&self, input: &[f32], batch: usize) -> Vec<f32> {
        let mut workspace = InferenceWorkspace::new(self, batch);
        self.forward_inference(input, batch, &mut workspace)
            .to_vec()
    }

    /// Backward pass through the activations of the last [`Mlp::forward_into`], whose
    /// `input` (all of its `batch` rows) is passed again here.
    ///
    /// `output_gradient` is d loss / d output for the first `rows` rows of that forward
    /// batch, `[rows, output_size]` row-major, `rows <= batch`. Rows after it count as
    /// having zero gradient: this is how DQN back-propagates only the `s` half of a stacked
    /// `[s; s']` forward without paying for the `s'` rows. For a dueling head it is
    /// d loss / d Q, turned into d loss / d `[V, A]` as `dV = sum_a dQ_a` and
    /// `dA_a = dQ_a - mean_a' dQ_a'` before the last layer.
    ///
    /// **Overwrites** `gradients` (no accumulation, no need to zero them first). For a
    /// separate value stream the gradients off the blocks are zero (the weights there are
    /// not parameters of either stream).
    ///
    /// # Panics
    /// If `input` is not `batch` input rows, `output_gradient` is not a whole number of
    /// rows or has more rows than the forward batch, or the workspace or gradients belong
    /// to another architecture.
    pub fn backward(
        &self,
        input: &[f32],
        workspace: &mut Workspace,
        output_gradient: &[f32],
        gradients: &mut Gradients,
    ) {
        let output_size = self.output_size();
        assert_eq!(
            output_gradient.len() % output_size,
            0,
            "output gradient length {} is not a multiple of the output size {output_size}",
            output_gradient.len()
        );
        let rows = output_gradient.len() / output_size;
        assert!(
            rows <= workspace.batch,
            "output gradient has {rows} rows but the last forward had {}",
            workspace.batch
        );
        self.check_workspace(workspace);
        assert_eq!(
            gradients.values.len(),
            self.parameters.len(),
            "gradients were built for another architecture"
        );
        self.check_input(input, workspace.batch);
        let Workspace {
            activations,
            delta_current,
            delta_next,
            sparse,
            ..
        } = workspace;
        let (mut current, mut next) = (delta_current, delta_next);
        if self.head == Head::Dueling {
            dueling_gradient(
                output_gradient,
                &mut current[..rows * (output_size + 1)],
                output_size,
            );
        }
        for (index, layer) in self.layers.iter().enumerate().rev() {
            let delta: &[f32] = if index == self.layers.len() - 1 && self.head == Head::Plain {
                output_gradient
            } else {
                &current[..rows * layer.outputs]
            };
            let layer_input = if index == 0 {
                &input[..rows * layer.inputs]
            } else {
                &activations[index - 1][..rows * layer.inputs]
            };
            let (weight_gradient, bias_gradient) =
                gradients.values[layer.weight_offset..].split_at_mut(layer.inputs * layer.outputs);
            // d weight [outputs, inputs] = deltaᵀ [outputs, rows] · input [rows, inputs]; a
            // sparse first layer scatters each delta row into its inputs' columns instead.
            match sparse {
                Some(sparse) if index == 0 => {
                    sparse.weight_gradient(layer.outputs, delta, weight_gradient);
                }
                _ => matmul(
                    MatMut::from_row_major_slice_mut(weight_gradient, layer.outputs, layer.inputs),
                    Accum::Replace,
                    MatRef::from_row_major_slice(delta, rows, layer.outputs).transpose(),
                    MatRef::from_row_major_slice(layer_input, rows, layer.inputs),
                    1.0,
                    Par::Seq,
                ),
            }
            let bias_gradient = &mut bias_gradient[..layer.outputs];
            if layer.outputs <= NARROW_OUTPUTS {
                // In registers: the row loop below keeps a narrow sum in memory and waits
                // on a store-to-load round trip per row.
                let mut sums = [0.0f32; NARROW_OUTPUTS];
                for delta_row in delta.chunks_exact(layer.outputs) {
                    for (sum, &value) in sums.iter_mut().zip(delta_row) {
                        *sum += value;
                    }
                }
                bias_gradient.copy_from_slice(&sums[..layer.outputs]);
            } else {
                bias_gradient.fill(0.0);
                for delta_row in delta.chunks_exact(layer.outputs) {
                    for (sum, &value) in bias_gradient.iter_mut().zip(delta_row) {
                        *sum += value;
                    }
                }
            }
            if index == 0 {
                // The input needs no gradient: skip the most expensive product.
                break;
            }
            // d input [rows, inputs] = delta [rows, outputs] · weight [outputs, inputs],
            // then through the ReLU that produced the input: zero where it was clamped.
            let input_gradient = &mut next[..rows * layer.inputs];
            let weight = self.weight(index);
            matmul(
                MatMut::from_row_major_slice_mut(&mut *input_gradient, rows, layer.inputs),
                Accum::Replace,
                MatRef::from_row_major_slice(delta, rows, layer.outputs),
                MatRef::from_row_major_slice(weight, layer.outputs, layer.inputs),
                1.0,
                Par::Seq,
            );
            for (gradient, &activation) in input_gradient.iter_mut().zip(layer_input) {
                if activation <= 0.0 {
                    *gradient = 0.0;
                }
            }
            core::mem::swap(&mut current, &mut next);
        }
        self.zero_off_blocks(&mut gradients.values);
    }

    fn check_workspace(&self, workspace: &Workspace) {
        assert!(
            workspace.layer_sizes == self.layer_sizes && workspace.head == self.head,
            "workspace was built for another architecture"
        );
    }

    fn check_input(&self, input: &[f32], batch: usize) {
        assert_eq!(
            input.len(),
            batch * self.input_size(),
            "input has {} values, expected batch {batch} x input size {}",
            input.len(),
            self.input_size()
        );
    }
}

/// Layers with at most this many outputs write their GEMM result column-major into a
/// scratch buffer and transpose it into the row-major output while adding the bias.
///
/// Why: faer's GEMM is slow when the row-major result is this narrow. Measured on the
/// [45, 64, 64, 2] net at batch 64 (Xeon, AVX-512 kernels): the 64 -> 2 output layer took
/// 1.8 us written row-major against 0.6 us column-major plus the transpose, and 1.4 us
/// with hand-written dot products. Q-networks end in a handful of actions, so every
/// forward pays this.
const NARROW_OUTPUTS: usize = 8;

/// Layer `index`: `output = input · weightᵀ + bias`, then ReLU unless it is the last layer.
///
/// The bias and the ReLU are one pass over the GEMM's output, which is still in cache.
fn layer_forward(
    network: &Mlp,
    index: usize,
    input: &[f32],
    output: &mut [f32],
    narrow_scratch: &mut [f32],
    batch: usize,
) {
    let layer = &network.layers[index];
    let (weight, bias) = (network.weight(index), network.bias(index));
    let relu = index + 1 != network.layers.len();
    if layer.outputs <= NARROW_OUTPUTS {
        let scratch = &mut narrow_scratch[..batch * layer.outputs];
        matmul(
            MatMut::from_column_major_slice_mut(&mut *scratch, batch, layer.outputs),
            Accum::Replace,
            MatRef::from_row_major_slice(input, batch, layer.inputs),
            MatRef::from_row_major_slice(weight, layer.outputs, layer.inputs).transpose(),
            1.0,
            Par::Seq,
        );
        for (unit, (column, &offset)) in scratch.chunks_exact(batch).zip(bias).enumerate() {
            for (row, &value) in column.iter().enumerate() {
                let sum = value + offset;
                output[row * layer.outputs + unit] = if relu { sum.max(0.0) } else { sum };
            }
        }
        return;
    }
    matmul(
        MatMut::from_row_major_slice_mut(&mut *output, batch, layer.outputs),
        Accum::Replace,
        MatRef::from_row_major_slice(input, batch, layer.inputs),
        MatRef::from_row_major_slice(weight, layer.outputs, layer.inputs).transpose(),
        1.0,
        Par::Seq,
    );
    if relu {
        // `sum > 0 ? sum : 0` is one `maxps`; `f32::max` also compares for NaN and blends.
        // Both give 0 for NaN; they differ only in the sign of a zero, which no later
        // product, sum or ReLU mask can see.
        for row in output.chunks_exact_mut(layer.outputs) {
            for (value, &offset) in row.iter_mut().zip(bias) {
                let sum = *value + offset;
                *value = if sum > 0.0 { sum } else { 0.0 };
            }
        }
    } else {
        for row in output.chunks_exact_mut(layer.outputs) {
            for (value, &offset) in row.iter_mut().zip(bias) {
                *value += offset;
            }
        }
    }
}

/// Scratch memory for training: every layer's outputs (the input is the caller's, passed
/// to both passes) and two buffers for back-propagated deltas; for a dueling head also
/// the combined Q-values (the last layer's buffer holds its `n + 1` stored outputs).
///
/// Built for one architecture (sizes and head) and a batch capacity; reuse it every step.
#[derive(Clone, Debug)]
pub struct Workspace {
    layer_sizes: Vec<usize>,
    head: Head,
    capacity: usize,
    batch: usize,
    activations: Vec<Vec<f32>>,
    /// Dueling only: `[batch, n]` Q-values; empty for a plain head.
    combined: Vec<f32>,
    delta_current: Vec<f32>,
    delta_next: Vec<f32>,
    narrow_scratch: Vec<f32>,
    /// The sparse first layer, when on (see [`Workspace::set_sparse_input`]).
    sparse: Option<FirstLayer>,
}

impl Workspace {
    /// Allocates room for batches of up to `max_batch` rows of `network`.
    pub fn new(network: &Mlp, max_batch: usize) -> Self {
        let mut workspace = Self {
            layer_sizes: network.layer_sizes.clone(),
            head: network.head,
            capacity: 0,
            batch: 0,
            activations: vec![Vec::new(); network.layers.len()],
            combined: Vec::new(),
            delta_current: Vec::new(),
            delta_next: Vec::new(),
            narrow_scratch: Vec::new(),
            sparse: None,
        };
        workspace.reserve(max_batch);
        workspace
    }

    /// Runs the first layer over sparse rows (`on`) or as a dense GEMM: a gather-sum of
    /// weight rows forward and a scatter-add for its weight gradient (see
    /// [`sparse`](super::sparse)). Worth it for one-hot inputs; exact for any input.
    pub fn set_sparse_input(&mut self, on: bool) {
        if on == self.sparse.is_some() {
            return;
        }
        self.sparse = on.then(|| {
            let mut sparse = FirstLayer::default();
            sparse.reserve(self.capacity, self.layer_sizes[0]);
            sparse
        });
    }

    /// Rows the last forward pass computed.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Largest batch that runs without allocating.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Outputs of the last forward pass, `[batch, output_size]`.
    pub fn output(&self) -> &[f32] {
        let output_size = self.layer_sizes[self.layer_sizes.len() - 1];
        let output = match self.head {
            Head::Plain => &self.activations[self.activations.len() - 1],
            Head::Dueling => &self.combined,
        };
        &output[..self.batch * output_size]
    }

    fn reserve(&mut self, batch: usize) {
        if batch <= self.capacity {
            return;
        }
        let mut max_width = self.layer_sizes[0];
        for (buffer, size) in self
            .activations
            .iter_mut()
            .zip(stored_widths(&self.layer_sizes, self.head))
        {
            buffer.resize(batch * size, 0.0);
            max_width = max_width.max(size);
        }
        if self.head == Head::Dueling {
            self.combined
                .resize(batch * self.layer_sizes[self.layer_sizes.len() - 1], 0.0);
        }
        self.delta_current.resize(batch * max_width, 0.0);
        self.delta_next.resize(batch * max_width, 0.0);
        self.narrow_scratch.resize(batch * NARROW_OUTPUTS, 0.0);
        if let Some(sparse) = &mut self.sparse {
            sparse.reserve(batch, self.layer_sizes[0]);
        }
        self.capacity = batch;
    }
}

/// Scratch memory for inference: two ping-pong buffers of `batch x max_width` (and a
/// small one for narrow layers).
///
/// Not tied to one architecture: networks of any shape may share it (one per thread).
#[derive(Clone, Debug, Default)]
pub struct InferenceWorkspace {
    buffers: [Vec<f32>; 2],
    narrow_scratch: Vec<f32>,
    /// The sparse first layer, when on (see [`InferenceWorkspace::set_sparse_input`]).
    sparse: Option<FirstLayer>,
}

impl InferenceWorkspace {
    /// Allocates room for batches of up to `max_batch` rows of `network`.
    pub fn new(network: &Mlp, max_batch: usize) -> Self {
        let mut workspace = Self::default();
        workspace.reserve(max_batch, network.max_width());
        workspace
    }

    /// [`InferenceWorkspace::new`] with the first layer over sparse rows when `sparse`.
    pub fn with_sparse_input(network: &Mlp, max_batch: usize, sparse: bool) -> Self {
        let mut workspace = Self::default();
        workspace.set_sparse_input(sparse);
        workspace.reserve(max_batch, network.max_width());
        workspace
    }

    /// Runs the first layer over sparse rows (`on`) or as a dense GEMM, as
    /// [`Workspace::set_sparse_input`]. Networks of any shape may still share it: the
    /// transposed weight it keeps is rebuilt for whichever network it last served.
    pub fn set_sparse_input(&mut self, on: bool) {
        if on != self.sparse.is_some() {
            self.sparse = on.then(FirstLayer::default);
        }
    }

    /// Each buffer grows on its own need: a narrow network at a large batch can need more
    /// scratch than the wide network that sized the ping-pong buffers.
    fn reserve(&mut self, batch: usize, max_width: usize) {
        let needed = batch * max_width;
        for buffer in &mut self.buffers {
            if buffer.len() < needed {
                buffer.resize(needed, 0.0);
            }
        }
        let narrow_needed = batch * NARROW_OUTPUTS;
        if self.narrow_scratch.len() < narrow_needed {
            self.narrow_scratch.resize(narrow_needed, 0.0);
        }
        if let Some(sparse) = &mut self.sparse {
            // The input is no wider than the widest layer.
            sparse.reserve(batch, max_width);
        }
    }
}

/// Writes the index of each row's largest value into `actions` (greedy actions).
///
/// `values` is `[rows, columns]` row-major. Ties go to the lowest index; NaN never wins.
///
/// # Panics
/// If `values.len() != actions.len() * columns`.
pub fn argmax_rows(values: &[f32], columns: usize, actions: &mut [u32]) {
    assert_eq!(
        values.len(),
        actions.len() * columns,
        "values must be rows x columns"
    );
    for (row, action) in values.chunks_exact(columns).zip(actions.iter_mut()) {
        let mut best_index = 0;
        let mut best_value = f32::NEG_INFINITY;
        for (index, &value) in row.iter().enumerate() {
            if value > best_value {
                best_value = value;
                best_index = index;
            }
        }
        *action = best_index as u32;
    }
}

#[cfg(test)]
mod tests;
