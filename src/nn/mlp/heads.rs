//! What the last layer's outputs mean: the plain and dueling heads, a dueling head's
//! separate value stream (stored block-diagonally, see the parent module's doc), and the
//! dueling combination and its backward.

use super::{Initialization, Mlp};
use crate::config_enum::{ConfigName, config_enum};
use crate::nn::NnError;
use crate::rng::Stream;

config_enum! {
    /// What the outputs of the last layer mean; snapshots store its name (`plain` or
    /// `dueling`).
    ///
    /// Both heads return `[batch, num_actions]` Q-values and share the whole API; they differ
    /// in the last layer's width and in how its outputs become Q-values.
    #[names = "lowercase"]
    #[derive(Default, Hash)]
    pub enum Head {
        /// The last layer's `num_actions` outputs are the Q-values.
        #[default]
        Plain,
        /// Dueling head (Wang et al. 2016): the last layer has `num_actions + 1` outputs
        /// `[V, A_0, .., A_{n-1}]`, combined per row into `Q_a = V + A_a - mean_a' A_a'`.
        /// The mean subtraction makes `V` identifiable: `mean_a Q_a = V`.
        Dueling,
    }
}

impl ConfigName for Head {
    const PARAMETER: &'static str = "head";
}

config_enum! {
    /// Where a dueling head's state value comes from (`dqn.value_stream`; snapshots store
    /// `separate` under the `value_stream` key and nothing for `shared`).
    #[names = "lowercase"]
    #[derive(Default, Hash)]
    pub enum ValueStream {
        /// `V` and the advantages are one last layer over shared hidden layers (and every
        /// plain network).
        #[default]
        Shared,
        /// `V` and the advantages each have their own MLP of the configured hidden widths
        /// from the input (stable-baselines 2's dueling policy), stored block-diagonally
        /// (see the module doc).
        Separate,
    }
}

impl ConfigName for ValueStream {
    const PARAMETER: &'static str = "dqn.value_stream";
}

impl ValueStream {
    /// Whether this is the default, [`ValueStream::Shared`] (configs leave it out then).
    pub fn is_shared(&self) -> bool {
        *self == ValueStream::Shared
    }
}

impl Head {
    /// Outputs the last layer stores for `actions` Q-values, `None` on overflow.
    pub(super) fn stored_outputs(self, actions: usize) -> Option<usize> {
        match self {
            Head::Plain => Some(actions),
            Head::Dueling => actions.checked_add(1),
        }
    }
}

/// Widths of every layer's stored outputs (the dueling head's `n + 1` for the last).
/// Only for sizes that already made a network, so the addition cannot overflow.
pub(super) fn stored_widths(layer_sizes: &[usize], head: Head) -> impl Iterator<Item = usize> + '_ {
    let last = layer_sizes.len() - 1;
    layer_sizes[1..]
        .iter()
        .enumerate()
        .map(move |(index, &size)| {
            if index + 1 == last {
                head.stored_outputs(size)
                    .expect("checked when the network was built")
            } else {
                size
            }
        })
}

impl Mlp {
    /// stable-baselines 2's dueling network with a separate state-value stream: for
    /// `layer_sizes = [in, h1, .., hk, n]` (at least one hidden layer), an advantage MLP
    /// `[in, h1, .., hk, n]` and a value MLP `[in, h1, .., hk, 1]`, `Q = V + A - mean A`,
    /// stored as the dueling network `[in, 2 h1, .., 2 hk, n]` whose layers after the first
    /// are block-diagonal (see the module doc). [`layer_sizes`](Self::layer_sizes) is the
    /// stored, doubled one.
    ///
    /// PyTorch's default initialization on each block with the block's own fan-in (`in`
    /// for the first layer, `h_l` after it), as each stream's own `nn.Linear` layers would
    /// be; the weights off the blocks are exactly zero.
    pub fn dueling_separate(layer_sizes: &[usize], seed: u64) -> Result<Self, NnError> {
        Self::dueling_separate_with(layer_sizes, seed, Initialization::PyTorchDefault)
    }

    /// [`Mlp::dueling_separate`] with the chosen initialization, each block's bounds from
    /// its own fan-in and fan-out. Weights are drawn for every stored entry in layout
    /// order (those off the blocks too, then zeroed), so the default draws exactly
    /// [`Mlp::dueling_separate`]'s.
    pub fn dueling_separate_with(
        layer_sizes: &[usize],
        seed: u64,
        initialization: Initialization,
    ) -> Result<Self, NnError> {
        let invalid = |reason: &str| NnError::InvalidArchitecture {
            layer_sizes: layer_sizes.to_vec(),
            reason: reason.into(),
        };
        if layer_sizes.len() < 3 {
            return Err(invalid(
                "a separate value stream needs at least one hidden layer",
            ));
        }
        let last = layer_sizes.len() - 1;
        let mut stored = layer_sizes.to_vec();
        for width in &mut stored[1..last] {
            *width = width
                .checked_mul(2)
                .ok_or_else(|| invalid("doubled hidden widths overflow usize"))?;
        }
        let mut network = Self::zeros(&stored, Head::Dueling)?;
        network.value_stream = ValueStream::Separate;
        let mut generator = Stream::splitmix64(seed);
        let layers = network.layers.clone();
        let last_layer = layers.len() - 1;
        for (index, layer) in layers.into_iter().enumerate() {
            let fan_in = if index == 0 {
                layer.inputs
            } else {
                layer.inputs / 2
            };
            // Row 0 of the last layer is V (fan-out 1), its other rows the advantages.
            let fan_out = |row: usize| match (index == last_layer, row) {
                (true, 0) => 1,
                (true, _) => layer.outputs - 1,
                (false, _) => layer.outputs / 2,
            };
            let weights = &mut network.parameters[layer.weight_range()];
            for (row, weights) in weights.chunks_exact_mut(layer.inputs).enumerate() {
                let (bound, _) = initialization.bounds(fan_in, fan_out(row));
                for weight in weights {
                    *weight = generator.next_symmetric_f32(bound);
                }
            }
            for (row, bias) in network.parameters[layer.bias_range()]
                .iter_mut()
                .enumerate()
            {
                let (_, bound) = initialization.bounds(fan_in, fan_out(row));
                *bias = if bound > 0.0 {
                    generator.next_symmetric_f32(bound)
                } else {
                    0.0
                };
            }
        }
        let mut parameters = core::mem::take(&mut network.parameters);
        network.zero_off_blocks(&mut parameters);
        network.parameters = parameters;
        Ok(network)
    }

    /// Where `V` comes from: [`ValueStream::Separate`] for [`Mlp::dueling_separate`]'s
    /// networks, [`ValueStream::Shared`] for every other.
    pub fn value_stream(&self) -> ValueStream {
        self.value_stream
    }

    /// Declares a loaded network (a snapshot's) a separate-stream one: refuses a network
    /// that cannot be one (not dueling, no hidden layer, an odd hidden width) or whose
    /// weights off the blocks are not exactly zero, so a mismatch is an error and not a
    /// network that trains its streams into each other.
    pub(in crate::nn) fn set_value_stream(
        &mut self,
        value_stream: ValueStream,
    ) -> Result<(), String> {
        if value_stream == ValueStream::Shared {
            self.value_stream = value_stream;
            return Ok(());
        }
        let last = self.layer_sizes.len() - 1;
        if self.head != Head::Dueling || last < 2 {
            return Err(format!(
                "a separate value stream needs a dueling head and a hidden layer; this network \
                 is {:?} with a {} head",
                self.layer_sizes, self.head
            ));
        }
        if let Some(width) = self.layer_sizes[1..last]
            .iter()
            .find(|&&width| width % 2 == 1)
        {
            return Err(format!(
                "a separate value stream stores two blocks per hidden layer, but {:?} has a \
                 hidden layer of odd width {width}",
                self.layer_sizes
            ));
        }
        self.value_stream = value_stream;
        let mut masked = self.parameters.clone();
        self.zero_off_blocks(&mut masked);
        if let Some(index) = masked
            .iter()
            .zip(&self.parameters)
            .position(|(masked, value)| masked != value)
        {
            self.value_stream = ValueStream::Shared;
            return Err(format!(
                "parameter {index} is {} but lies off the blocks of a separate value stream, \
                 where it must be 0: the weights are not a separate-stream network's",
                self.parameters[index]
            ));
        }
        Ok(())
    }

    /// Sets the entries off the blocks of a separate value stream to zero in `values`, a
    /// flat vector in the parameter layout (the parameters or their gradients); nothing
    /// for a shared stream.
    pub(super) fn zero_off_blocks(&self, values: &mut [f32]) {
        if self.value_stream == ValueStream::Shared {
            return;
        }
        let last = self.layers.len() - 1;
        for (index, layer) in self.layers.iter().enumerate().skip(1) {
            let half_in = layer.inputs / 2;
            let weight = &mut values[layer.weight_range()];
            for (row, weights) in weight.chunks_exact_mut(layer.inputs).enumerate() {
                // Advantage units read the first half, value units the second.
                let value_unit = if index == last {
                    row == 0
                } else {
                    row >= layer.outputs / 2
                };
                let off = if value_unit {
                    &mut weights[..half_in]
                } else {
                    &mut weights[half_in..]
                };
                off.fill(0.0);
            }
        }
    }
}

/// The dueling combination, row by row: stored rows `[v, a_0, .., a_{n-1}]` become
/// `q_a = a_a + (v - mean(a))`, `n = actions`. Public for code that computes a dueling
/// network's last layer itself (EHER's ranking of a one-layer network).
pub fn combine_dueling(stored: &[f32], q: &mut [f32], actions: usize) {
    let count = actions as f32;
    for (row, q_row) in stored
        .chunks_exact(actions + 1)
        .zip(q.chunks_exact_mut(actions))
    {
        let (&value, advantages) = row.split_first().expect("rows have n + 1 values");
        let offset = value - advantages.iter().sum::<f32>() / count;
        for (q, &advantage) in q_row.iter_mut().zip(advantages) {
            *q = advantage + offset;
        }
    }
}

/// The dueling combination's backward, row by row: d loss / d Q `[rows, n]` becomes
/// d loss / d `[V, A]` `[rows, n + 1]`: `dV = sum_a dQ_a`, `dA_a = dQ_a - mean_a' dQ_a'`.
pub(super) fn dueling_gradient(q_gradient: &[f32], stored_gradient: &mut [f32], actions: usize) {
    let count = actions as f32;
    for (row, stored_row) in q_gradient
        .chunks_exact(actions)
        .zip(stored_gradient.chunks_exact_mut(actions + 1))
    {
        let sum = row.iter().sum::<f32>();
        let mean = sum / count;
        let (value, advantages) = stored_row.split_first_mut().expect("n + 1 values");
        *value = sum;
        for (advantage, &gradient) in advantages.iter_mut().zip(row) {
            *advantage = gradient - mean;
        }
    }
}
