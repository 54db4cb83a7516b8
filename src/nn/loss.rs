//! Regression losses that return their value and write d loss / d prediction.
//!
//! Both reduce by the mean, like PyTorch's default `reduction="mean"`, so a learning rate
//! tuned in PyTorch transfers. [`Loss::evaluate_selected`] is the DQN form: only the Q-value
//! of the action taken in each row enters the loss.

/// A loss over predictions and targets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Loss {
    /// PyTorch's `HuberLoss(delta)`: `0.5 x²` for `|x| < delta`, else
    /// `delta (|x| - 0.5 delta)`. With `delta = 1` it equals `smooth_l1_loss`, the usual
    /// DQN loss.
    Huber {
        /// Where the quadratic part turns linear.
        delta: f32,
    },
    /// Mean squared error, `x²` (PyTorch's `MSELoss`; note: no factor one half).
    MeanSquared,
}

impl Default for Loss {
    /// Huber with `delta = 1` (smooth L1).
    fn default() -> Self {
        Self::Huber { delta: 1.0 }
    }
}

impl Loss {
    /// Loss and derivative for one residual `x = prediction - target`, before the mean.
    #[inline]
    fn value_and_slope(self, residual: f32) -> (f32, f32) {
        match self {
            Self::Huber { delta } => {
                if residual.abs() < delta {
                    (0.5 * residual * residual, residual)
                } else {
                    (
                        delta * (residual.abs() - 0.5 * delta),
                        delta * residual.signum(),
                    )
                }
            }
            Self::MeanSquared => (residual * residual, 2.0 * residual),
        }
    }

    /// Mean loss over all elements; writes d loss / d prediction into `prediction_gradient`.
    ///
    /// # Panics
    /// If the three slices differ in length.
    pub fn evaluate(
        self,
        prediction: &[f32],
        target: &[f32],
        prediction_gradient: &mut [f32],
    ) -> f32 {
        assert_eq!(
            prediction.len(),
            target.len(),
            "prediction and target lengths differ"
        );
        assert_eq!(
            prediction.len(),
            prediction_gradient.len(),
            "gradient buffer length differs"
        );
        if prediction.is_empty() {
            return 0.0;
        }
        let scale = 1.0 / prediction.len() as f32;
        let mut total = 0.0f64;
        for ((&predicted, &wanted), gradient) in
            prediction.iter().zip(target).zip(prediction_gradient)
        {
            let (value, slope) = self.value_and_slope(predicted - wanted);
            total += f64::from(value);
            *gradient = slope * scale;
        }
        (total * f64::from(scale)) as f32
    }

    /// DQN loss: mean over rows of the loss between `q[row, actions[row]]` and
    /// `targets[row]`.
    ///
    /// `q` is `[rows, num_actions]` row-major with `rows = actions.len()`. Writes
    /// d loss / d q into `q_gradient` (same shape): the derivative at each taken action,
    /// zero everywhere else, ready for [`super::Mlp::backward`].
    ///
    /// # Panics
    /// If the shapes disagree or an action is out of range.
    pub fn evaluate_selected(
        self,
        q: &[f32],
        actions: &[u32],
        targets: &[f32],
        q_gradient: &mut [f32],
    ) -> f32 {
        assert_eq!(actions.len(), targets.len(), "one target per action");
        assert_eq!(q.len(), q_gradient.len(), "gradient buffer length differs");
        if actions.is_empty() {
            q_gradient.fill(0.0);
            return 0.0;
        }
        assert_eq!(q.len() % actions.len(), 0, "q must be rows x actions");
        let num_actions = q.len() / actions.len();
        let scale = 1.0 / actions.len() as f32;
        q_gradient.fill(0.0);
        let mut total = 0.0f64;
        for (row, (&action, &target)) in actions.iter().zip(targets).enumerate() {
            let action = action as usize;
            assert!(
                action < num_actions,
                "action {action} out of range 0..{num_actions}"
            );
            let index = row * num_actions + action;
            let (value, slope) = self.value_and_slope(q[index] - target);
            total += f64::from(value);
            q_gradient[index] = slope * scale;
        }
        (total * f64::from(scale)) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::super::reference::reference_forward;
    use super::super::{Gradients, Head, Mlp, Workspace};
    use super::*;

    fn reference_loss(loss: Loss, prediction: &[f64], target: &[f64]) -> f64 {
        let total: f64 = prediction
            .iter()
            .zip(target)
            .map(|(&predicted, &wanted)| {
                let residual = predicted - wanted;
                match loss {
                    Loss::Huber { delta } => {
                        let delta = f64::from(delta);
                        if residual.abs() < delta {
                            0.5 * residual * residual
                        } else {
                            delta * (residual.abs() - 0.5 * delta)
                        }
                    }
                    Loss::MeanSquared => residual * residual,
                }
            })
            .sum();
        total / prediction.len() as f64
    }

    #[test]
    fn huber_matches_pytorch_smooth_l1_values() {
        // torch.nn.functional.smooth_l1_loss([0.5, 3.0, -2.0], [0, 0, 0]) = (0.125 + 2.5 + 1.5) / 3
        let mut gradient = [0.0; 3];
        let value = Loss::default().evaluate(&[0.5, 3.0, -2.0], &[0.0; 3], &mut gradient);
        assert!((value - 4.125 / 3.0).abs() < 1e-6);
        assert_eq!(gradient, [0.5 / 3.0, 1.0 / 3.0, -1.0 / 3.0]);
        let value = Loss::MeanSquared.evaluate(&[1.0, -2.0], &[0.0, 0.0], &mut gradient[..2]);
        assert_eq!(value, 2.5);
        assert_eq!(&gradient[..2], &[1.0, -2.0]);
    }

    #[test]
    fn selected_loss_writes_only_the_taken_actions() {
        let q = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mut gradient = [9.0; 6];
        let value = Loss::MeanSquared.evaluate_selected(&q, &[2, 0], &[0.0, 4.5], &mut gradient);
        assert_eq!(value, (9.0 + 0.25) / 2.0);
        assert_eq!(gradient, [0.0, 0.0, 3.0, -0.5, 0.0, 0.0]);
    }

    /// Checks every analytic parameter gradient against central finite differences of the
    /// `f64` oracle. The bound is tight enough to catch a missing ReLU mask, a transposed
    /// weight gradient or a wrong mean (each gives relative errors of order one).
    fn check_gradients(loss: Loss, selected: bool) {
        // Two nets so that both backward paths are covered: [6, 10, 12, 3] sends the
        // hidden input gradient through faer, [6, 10, 8, 3] through the narrow kernel.
        for sizes in [[6, 10, 12, 3], [6, 10, 8, 3]] {
            check_gradients_of(&sizes, loss, selected, Head::Plain);
        }
    }

    fn check_gradients_of(sizes: &[usize], loss: Loss, selected: bool, head: Head) {
        let batch = 7;
        let network = Mlp::with_head(sizes, 21, head).unwrap();
        let mut generator = crate::rng::Stream::splitmix64(5);
        let input: Vec<f32> = (0..batch * sizes[0])
            .map(|_| generator.next_symmetric_f32(2.0))
            .collect();
        let actions: Vec<u32> = (0..batch).map(|row| (row % 3) as u32).collect();
        // Targets spread widely so Huber sees residuals on both sides of delta.
        let targets: Vec<f32> = (0..batch * 3)
            .map(|_| generator.next_symmetric_f32(3.0))
            .collect();

        let mut workspace = Workspace::new(&network, batch);
        let output = network.forward_into(&input, batch, &mut workspace).to_vec();
        let mut output_gradient = vec![0.0; output.len()];
        if selected {
            loss.evaluate_selected(&output, &actions, &targets[..batch], &mut output_gradient);
        } else {
            loss.evaluate(&output, &targets, &mut output_gradient);
        }
        let mut gradients = Gradients::new(&network);
        network.backward(&input, &mut workspace, &output_gradient, &mut gradients);

        let input64: Vec<f64> = input.iter().map(|&value| value.into()).collect();
        let mut parameters: Vec<f64> = network
            .parameters()
            .iter()
            .map(|&value| value.into())
            .collect();
        let objective = |parameters: &[f64]| {
            let output = reference_forward(&network, parameters, &input64);
            if selected {
                let chosen: Vec<f64> = actions
                    .iter()
                    .enumerate()
                    .map(|(row, &action)| output[row * 3 + action as usize])
                    .collect();
                let wanted: Vec<f64> = targets[..batch].iter().map(|&value| value.into()).collect();
                reference_loss(loss, &chosen, &wanted)
            } else {
                let wanted: Vec<f64> = targets.iter().map(|&value| value.into()).collect();
                reference_loss(loss, &output, &wanted)
            }
        };
        let step = 1e-6;
        let mut worst = 0.0f64;
        let mut nonzero = 0;
        for index in 0..parameters.len() {
            let original = parameters[index];
            parameters[index] = original + step;
            let above = objective(&parameters);
            parameters[index] = original - step;
            let below = objective(&parameters);
            parameters[index] = original;
            let numeric = (above - below) / (2.0 * step);
            let analytic = f64::from(gradients.as_slice()[index]);
            let error = (analytic - numeric).abs() / (analytic.abs() + numeric.abs()).max(1e-3);
            worst = worst.max(error);
            if numeric.abs() > 1e-6 {
                nonzero += 1;
            }
        }
        assert!(
            worst < 1e-3,
            "{sizes:?} {head:?} {loss:?} selected={selected}: worst relative error {worst}"
        );
        assert!(
            nonzero > parameters.len() / 2,
            "the check must exercise most parameters"
        );
    }

    #[test]
    fn huber_gradients_match_finite_differences() {
        check_gradients(Loss::default(), false);
        check_gradients(Loss::default(), true);
        check_gradients(Loss::Huber { delta: 0.5 }, false);
    }

    /// The dueling head's backward (`dV = sum dQ`, `dA = dQ - mean dQ`) on the same nets;
    /// the `n + 1 = 4` wide head layer goes through the narrow kernel.
    #[test]
    fn dueling_gradients_match_finite_differences() {
        for sizes in [[6, 10, 12, 3], [6, 10, 8, 3]] {
            check_gradients_of(&sizes, Loss::default(), false, Head::Dueling);
            check_gradients_of(&sizes, Loss::default(), true, Head::Dueling);
            check_gradients_of(&sizes, Loss::MeanSquared, true, Head::Dueling);
        }
    }

    #[test]
    fn mean_squared_gradients_match_finite_differences() {
        check_gradients(Loss::MeanSquared, false);
        check_gradients(Loss::MeanSquared, true);
    }
}
