//! Initial weights: how they are drawn (`dqn.init`: PyTorch's default, He, Glorot) and the
//! constructors that draw them for a plain or dueling network.

use super::{Head, Mlp};
use crate::config_enum::{ConfigName, config_enum};
use crate::nn::NnError;
use crate::rng::Stream;

config_enum! {
    /// How initial weights are drawn (`dqn.init`). All are uniform; they differ in the
    /// bound and in whether biases are drawn.
    #[names = "lowercase"]
    #[derive(Default, Hash)]
    pub enum Initialization {
        /// PyTorch's `nn.Linear` default: weights and biases uniform on
        /// `±1/sqrt(fan_in)`. CleanRL's DQN uses this, so it is the default.
        #[default]
        #[strum(serialize = "pytorch")]
        PyTorchDefault,
        /// Kaiming/He uniform for ReLU: weights uniform on `±sqrt(6/fan_in)`, biases zero.
        #[strum(serialize = "he")]
        HeUniform,
        /// Glorot (Xavier) uniform, TensorFlow's `fully_connected` default and so
        /// stable-baselines 2's: weights uniform on `±sqrt(6/(fan_in + fan_out))`, biases
        /// zero. A separate value stream's blocks use their own fan-in and fan-out (the
        /// last layer's `V` row fan-out 1, its advantage rows `n`, as two TensorFlow layers
        /// would have).
        Glorot,
    }
}

impl ConfigName for Initialization {
    const PARAMETER: &'static str = "dqn.init";
}

impl Initialization {
    /// The weight and bias bounds of a layer (or a block of one) with `fan_in` inputs and
    /// `fan_out` outputs; a bias bound of 0 means biases start at zero and draw nothing.
    pub(super) fn bounds(self, fan_in: usize, fan_out: usize) -> (f32, f32) {
        let fan_in = fan_in as f32;
        match self {
            Initialization::PyTorchDefault => (1.0 / fan_in.sqrt(), 1.0 / fan_in.sqrt()),
            Initialization::HeUniform => ((6.0 / fan_in).sqrt(), 0.0),
            Initialization::Glorot => ((6.0 / (fan_in + fan_out as f32)).sqrt(), 0.0),
        }
    }
}

impl Mlp {
    /// Builds a network with PyTorch's default initialization drawn from `seed`.
    ///
    /// The same sizes and seed always give bit-identical weights, on any machine.
    pub fn new(layer_sizes: &[usize], seed: u64) -> Result<Self, NnError> {
        Self::with_initialization(layer_sizes, seed, Initialization::PyTorchDefault)
    }

    /// Builds a network with the chosen initialization drawn from `seed`.
    pub fn with_initialization(
        layer_sizes: &[usize],
        seed: u64,
        initialization: Initialization,
    ) -> Result<Self, NnError> {
        Self::build(layer_sizes, seed, initialization, Head::Plain)
    }

    /// Builds a network with the chosen head and PyTorch's default initialization drawn
    /// from `seed`; `layer_sizes` ends in the number of Q-values either way.
    ///
    /// `Head::Plain` gives exactly [`Mlp::new`]. `Head::Dueling` with sizes
    /// `[.., n]` draws the same parameters as `Mlp::new(&[.., n + 1], seed)` (the V row
    /// and the advantage rows share the bound `1/sqrt(fan_in)`, as separate PyTorch
    /// `nn.Linear` value and advantage layers would).
    pub fn with_head(layer_sizes: &[usize], seed: u64, head: Head) -> Result<Self, NnError> {
        Self::build(layer_sizes, seed, Initialization::PyTorchDefault, head)
    }

    /// [`Mlp::with_head`] with the chosen initialization (a dueling head's last layer is
    /// one layer of `n + 1` outputs for its bounds).
    pub fn with_head_and_initialization(
        layer_sizes: &[usize],
        seed: u64,
        head: Head,
        initialization: Initialization,
    ) -> Result<Self, NnError> {
        Self::build(layer_sizes, seed, initialization, head)
    }

    fn build(
        layer_sizes: &[usize],
        seed: u64,
        initialization: Initialization,
        head: Head,
    ) -> Result<Self, NnError> {
        let mut network = Self::zeros(layer_sizes, head)?;
        let mut generator = Stream::splitmix64(seed);
        for layer in network.layers.clone() {
            let (weight_bound, bias_bound) = initialization.bounds(layer.inputs, layer.outputs);
            for weight in &mut network.parameters[layer.weight_range()] {
                *weight = generator.next_symmetric_f32(weight_bound);
            }
            for bias in &mut network.parameters[layer.bias_range()] {
                *bias = if bias_bound > 0.0 {
                    generator.next_symmetric_f32(bias_bound)
                } else {
                    0.0
                };
            }
        }
        Ok(network)
    }
}
