//! Test oracles: plain-loop `f64` versions of the network and the losses.
//!
//! They share no code with the GEMM path on purpose, so a layout or transpose mistake in
//! one cannot hide in the other.

use super::{Head, Mlp};

/// Forward pass in `f64` over `parameters` laid out as [`Mlp::parameters`] documents,
/// through the network's head (a dueling head combines its `[V, A]` outputs into Q).
pub(super) fn reference_forward(network: &Mlp, parameters: &[f64], input: &[f64]) -> Vec<f64> {
    let batch = input.len() / network.input_size();
    let mut activation = input.to_vec();
    let mut offset = 0;
    let last = network.layer_count() - 1;
    for index in 0..network.layer_count() {
        let (inputs, outputs) = network.layer_shape(index);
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
    match network.head() {
        Head::Plain => activation,
        Head::Dueling => {
            let actions = network.output_size();
            activation
                .chunks_exact(actions + 1)
                .flat_map(|row| {
                    let mean = row[1..].iter().sum::<f64>() / actions as f64;
                    row[1..]
                        .iter()
                        .map(move |advantage| row[0] + advantage - mean)
                })
                .collect()
        }
    }
}
