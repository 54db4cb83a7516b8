//! Test oracles: plain-loop `f64` versions of the network and the losses.
//!
//! They share no code with the GEMM path on purpose, so a layout or transpose mistake in
//! one cannot hide in the other.

use super::Mlp;

/// Forward pass in `f64` over `parameters` laid out as [`Mlp::parameters`] documents.
pub(super) fn reference_forward(network: &Mlp, parameters: &[f64], input: &[f64]) -> Vec<f64> {
    let sizes = network.layer_sizes();
    let batch = input.len() / sizes[0];
    let mut activation = input.to_vec();
    let mut offset = 0;
    let last = sizes.len() - 2;
    for (index, pair) in sizes.windows(2).enumerate() {
        let (inputs, outputs) = (pair[0], pair[1]);
        let bias_offset = offset + inputs * outputs;
        let mut output = vec![0.0; batch * outputs];
        for row in 0..batch {
            for unit in 0..outputs {
                let mut sum = parameters[bias_offset + unit];
                for feature in 0..inputs {
                    sum += parameters[offset + unit * inputs + feature]
                        * activation[row * inputs + feature];
                }
                output[row * outputs + unit] = if index == last { sum } else { sum.max(0.0) };
            }
        }
        offset = bias_offset + outputs;
        activation = output;
    }
    activation
}
