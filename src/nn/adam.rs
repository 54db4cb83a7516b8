//! Optimizers over the flat parameter vector: Adam (the paper's) and plain SGD.

use super::{Gradients, Mlp};

/// Adam's hyperparameters. The defaults are PyTorch's `torch.optim.Adam` defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Step size (the paper uses 5e-4 for DQN).
    pub learning_rate: f32,
    /// Decay of the first-moment (mean) estimate.
    pub beta1: f32,
    /// Decay of the second-moment (uncentred variance) estimate.
    pub beta2: f32,
    /// Added to the root of the second moment so that flat directions do not blow up.
    pub epsilon: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        }
    }
}

/// Adam with bias correction, computed exactly as PyTorch does (non-`amsgrad`, no weight
/// decay): `p -= lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)`.
#[derive(Clone, Debug)]
pub struct Adam {
    config: AdamConfig,
    first_moment: Vec<f32>,
    second_moment: Vec<f32>,
    step: u64,
}

impl Adam {
    /// Zero moments sized for `network`'s parameters.
    pub fn new(network: &Mlp, config: AdamConfig) -> Self {
        let count = network.parameters().len();
        Self {
            config,
            first_moment: vec![0.0; count],
            second_moment: vec![0.0; count],
            step: 0,
        }
    }

    /// The hyperparameters in use.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Number of steps taken so far (the `t` of the bias correction).
    pub fn steps_taken(&self) -> u64 {
        self.step
    }

    /// The first and second moments, and the step count: all an optimizer's state (for
    /// checkpoints).
    pub fn moments(&self) -> (&[f32], &[f32], u64) {
        (&self.first_moment, &self.second_moment, self.step)
    }

    /// The moments and the step count to restore from a checkpoint.
    pub fn moments_mut(&mut self) -> (&mut [f32], &mut [f32], &mut u64) {
        (
            &mut self.first_moment,
            &mut self.second_moment,
            &mut self.step,
        )
    }

    /// One update of `network` from `gradients`.
    ///
    /// # Panics
    /// If the network or the gradients are not the size this optimizer was built for.
    pub fn step(&mut self, network: &mut Mlp, gradients: &Gradients) {
        self.step_slices(network.parameters_mut(), gradients.as_slice());
    }

    /// One update over raw slices, for parameters that do not live in an [`Mlp`].
    ///
    /// # Panics
    /// If the slices are not the size this optimizer was built for.
    pub fn step_slices(&mut self, parameters: &mut [f32], gradients: &[f32]) {
        assert_eq!(
            parameters.len(),
            self.first_moment.len(),
            "parameter count differs from the optimizer's"
        );
        assert_eq!(
            gradients.len(),
            self.first_moment.len(),
            "gradient count differs from the optimizer's"
        );
        self.step += 1;
        let AdamConfig {
            learning_rate,
            beta1,
            beta2,
            epsilon,
        } = self.config;
        // Bias corrections in f64: beta^t underflows gracefully and stays exact for long runs.
        let step = self.step.min(i32::MAX as u64) as i32;
        let first_correction = 1.0 - f64::from(beta1).powi(step);
        let second_correction = 1.0 - f64::from(beta2).powi(step);
        let step_size = (f64::from(learning_rate) / first_correction) as f32;
        let inverse_root_correction = (1.0 / second_correction.sqrt()) as f32;
        for (((parameter, &gradient), mean), variance) in parameters
            .iter_mut()
            .zip(gradients)
            .zip(&mut self.first_moment)
            .zip(&mut self.second_moment)
        {
            *mean = flush_subnormal(beta1 * *mean + (1.0 - beta1) * gradient);
            *variance = flush_subnormal(beta2 * *variance + (1.0 - beta2) * gradient * gradient);
            let denominator = variance.sqrt() * inverse_root_correction + epsilon;
            *parameter -= step_size * *mean / denominator;
        }
    }
}

/// Returns zero for subnormal values (below `f32::MIN_POSITIVE` in magnitude).
///
/// Why: a dead ReLU unit gets exactly zero gradient, so its first moment decays by `beta1`
/// every step and after about 800 steps becomes subnormal; x86 handles subnormals in
/// microcode at roughly a hundred times the cost. Measured on the [45, 64, 64, 2] DQN
/// net, one Adam step went from 4 us to 170 us once most moments had decayed. Flushing
/// changes the update by less than `1e-38` relative to PyTorch's formula. The comparison
/// compiles to a vector mask and blend, so the loop stays vectorized.
#[inline]
fn flush_subnormal(value: f32) -> f32 {
    if value.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        value
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Loss, Workspace};
    use super::*;

    #[test]
    fn first_adam_step_moves_each_parameter_by_the_learning_rate() {
        // With bias correction, step one is lr * g / (|g| + eps): a signed step of size lr.
        let mut network = Mlp::new(&[1, 2], 0).unwrap();
        let before = network.clone();
        let mut gradients = Gradients::new(&network);
        gradients
            .as_mut_slice()
            .copy_from_slice(&[0.5, -3.0, 1e-3, -2.0]);
        let mut adam = Adam::new(
            &network,
            AdamConfig {
                learning_rate: 0.01,
                ..AdamConfig::default()
            },
        );
        adam.step(&mut network, &gradients);
        for ((&after, &old), &gradient) in network
            .parameters()
            .iter()
            .zip(before.parameters())
            .zip(gradients.as_slice())
        {
            let moved = old - after;
            assert!(
                (moved - 0.01 * gradient.signum()).abs() < 1e-6,
                "moved {moved}"
            );
        }
        assert_eq!(adam.steps_taken(), 1);
    }

    /// Fits `y = sin(3 x0) + x1²` with a small net: Adam must cut the loss by 20x.
    #[test]
    fn adam_reduces_regression_loss() {
        let mut network = Mlp::new(&[2, 32, 32, 1], 3).unwrap();
        let mut generator = crate::rng::Stream::splitmix64(8);
        let batch = 64;
        let input: Vec<f32> = (0..batch * 2)
            .map(|_| generator.next_symmetric_f32(1.0))
            .collect();
        let target: Vec<f32> = input
            .chunks_exact(2)
            .map(|row| (3.0 * row[0]).sin() + row[1] * row[1])
            .collect();
        let mut workspace = Workspace::new(&network, batch);
        let mut gradients = Gradients::new(&network);
        let mut output_gradient = vec![0.0; batch];
        let mut adam = Adam::new(
            &network,
            AdamConfig {
                learning_rate: 3e-3,
                ..AdamConfig::default()
            },
        );
        let mut first_loss = None;
        let mut last_loss = 0.0;
        for _ in 0..600 {
            let output = network.forward_into(&input, batch, &mut workspace);
            last_loss = Loss::MeanSquared.evaluate(output, &target, &mut output_gradient);
            first_loss.get_or_insert(last_loss);
            network.backward(&input, &mut workspace, &output_gradient, &mut gradients);
            adam.step(&mut network, &gradients);
        }
        let first_loss = first_loss.unwrap();
        assert!(
            last_loss < first_loss / 20.0,
            "loss went from {first_loss} to {last_loss}"
        );
        assert!(last_loss < 0.01, "final loss {last_loss}");
    }

    #[test]
    fn decayed_moments_flush_to_zero_instead_of_going_subnormal() {
        let mut network = Mlp::new(&[1, 1], 0).unwrap();
        let mut gradients = Gradients::new(&network);
        gradients.as_mut_slice().fill(1e-3);
        let mut adam = Adam::new(&network, AdamConfig::default());
        adam.step(&mut network, &gradients);
        gradients.zero();
        for _ in 0..2_000 {
            adam.step(&mut network, &gradients);
        }
        assert!(
            adam.first_moment
                .iter()
                .all(|&mean| mean == 0.0 || mean.is_normal())
        );
        assert!(
            adam.first_moment.iter().all(|&mean| mean == 0.0),
            "0.9^2000 underflows"
        );
        assert!(network.first_non_finite().is_none());
    }
}
