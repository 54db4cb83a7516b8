//! CHER-RND's score: random network distillation (Burda et al. 2018) over encoded
//! `(state, goal)` inputs.
//!
//! CHER-RND is EHER with another score: the same Algorithm 1 ([`crate::replay::RankedSelector`])
//! ranks candidate goals by the *novelty* of `[s | g]` instead of the TD error. Novelty is the
//! squared error (mean over outputs) between a fixed random **target** MLP and a **predictor**
//! MLP trained online to match it on every learner batch: inputs seen often are predicted
//! well, unseen ones are not. Inputs are normalised by a running mean and standard deviation
//! per feature (updated with each training batch) and clipped to `[-5, 5]`, as RND does.
//!
//! The paper calls this CHER; the name CHER also denotes Fang et al.'s curriculum-guided HER,
//! a different algorithm, so igoal calls it CHER-RND.

use crate::checkpoint::{Decoder, Encoder};
use crate::env::RowElement;
use crate::error::{Error, Result};
use crate::nn::{Adam, AdamConfig, Gradients, InferenceWorkspace, Loss, Mlp, Workspace};
use crate::replay::{LearnerBatch, PairBatch, PairScorer};
use crate::rng::StreamKey;

/// Sizes and learning rate of the RND networks.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RndConfig {
    /// Hidden widths of both the target and the predictor.
    pub hidden: Vec<usize>,
    /// Width of the embedding both networks output.
    pub output: usize,
    /// Adam learning rate of the predictor.
    pub learning_rate: f32,
    /// Normalised inputs are clipped to `[-clip, clip]`.
    pub clip: f32,
}

impl Default for RndConfig {
    /// The paper gives no sizes: [64, 64] like the Q-network, a 16-wide embedding, the
    /// Q-network's learning rate, RND's clip of 5.
    fn default() -> Self {
        RndConfig {
            hidden: vec![64, 64],
            output: 16,
            learning_rate: 5e-4,
            clip: 5.0,
        }
    }
}

impl RndConfig {
    pub fn validate(&self) -> Result<()> {
        if self.hidden.contains(&0) || self.output == 0 {
            return Err(Error::parameter(
                "rnd",
                format!(
                    "hidden {:?} and output {} must have no zero-width layer",
                    self.hidden, self.output
                ),
            ));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(Error::parameter(
                "rnd.learning_rate",
                format!("{} must be positive", self.learning_rate),
            ));
        }
        if self.clip.is_nan() || self.clip <= 0.0 {
            return Err(Error::parameter(
                "rnd.clip",
                format!("{} must be positive", self.clip),
            ));
        }
        Ok(())
    }
}

/// Stream tags of the two networks' initialisations.
const TARGET_TAG: u64 = 0x524E_447A;
const PREDICTOR_TAG: u64 = 0x524E_4470;

/// The target, the predictor, the running input statistics, and every buffer, sized once.
pub struct Rnd {
    clip: f32,
    target: Mlp,
    predictor: Mlp,
    adam: Adam,
    gradients: Gradients,
    workspace: Workspace,
    inference: InferenceWorkspace,
    /// Running per-feature statistics (Welford), and their `f32` form for normalising.
    count: f64,
    sum_mean: Vec<f64>,
    sum_squares: Vec<f64>,
    mean: Vec<f32>,
    inverse_std: Vec<f32>,
    normalised: Vec<f32>,
    targets: Vec<f32>,
    output_gradient: Vec<f32>,
}

impl Rnd {
    /// Networks for `input_len`-wide inputs, drawn from `seed`, with room for batches of
    /// `max_rows` rows.
    pub fn new(config: &RndConfig, input_len: usize, max_rows: usize, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut sizes = vec![input_len];
        sizes.extend_from_slice(&config.hidden);
        sizes.push(config.output);
        let target = Mlp::new(&sizes, StreamKey::new(&[seed, TARGET_TAG]).0)?;
        let predictor = Mlp::new(&sizes, StreamKey::new(&[seed, PREDICTOR_TAG]).0)?;
        let adam = Adam::new(
            &predictor,
            AdamConfig {
                learning_rate: config.learning_rate,
                ..AdamConfig::default()
            },
        );
        Ok(Rnd {
            clip: config.clip,
            gradients: Gradients::new(&predictor),
            workspace: Workspace::new(&predictor, max_rows),
            inference: InferenceWorkspace::new(&predictor, max_rows),
            count: 0.0,
            sum_mean: vec![0.0; input_len],
            sum_squares: vec![0.0; input_len],
            mean: vec![0.0; input_len],
            inverse_std: vec![1.0; input_len],
            normalised: vec![0.0; max_rows * input_len],
            targets: vec![0.0; max_rows * config.output],
            output_gradient: vec![0.0; max_rows * config.output],
            target,
            predictor,
            adam,
        })
    }

    /// Saves the networks, the predictor's optimiser and the running input statistics.
    pub fn save_state(&self, out: &mut Encoder) {
        out.section("rnd");
        out.slice(self.target.parameters());
        out.slice(self.predictor.parameters());
        super::dqn::save_adam(&self.adam, out);
        out.value(self.count);
        out.slice(&self.sum_mean);
        out.slice(&self.sum_squares);
        out.slice(&self.mean);
        out.slice(&self.inverse_std);
    }

    /// Restores what [`save_state`](Self::save_state) saved onto an `Rnd` of the same config.
    pub fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("rnd")?;
        input.fill("RND target", self.target.parameters_mut())?;
        input.fill("RND predictor", self.predictor.parameters_mut())?;
        super::dqn::restore_adam(&mut self.adam, input)?;
        self.count = input.value("RND count")?;
        input.fill("RND sums", &mut self.sum_mean)?;
        input.fill("RND squares", &mut self.sum_squares)?;
        input.fill("RND means", &mut self.mean)?;
        input.fill("RND inverse deviations", &mut self.inverse_std)?;
        // Every observed row counts once and each batch of rows takes one Adam step.
        let steps = self.adam.steps_taken();
        if !(self.count >= 0.0 && self.count.fract() == 0.0 && steps as f64 <= self.count) {
            return Err(Error::Message(format!(
                "RND counted {} input rows and took {steps} optimiser steps; the count must \
                 be a whole number of rows, at least one per step",
                self.count
            )));
        }
        Ok(())
    }

    fn input_len(&self) -> usize {
        self.target.input_size()
    }

    /// Writes the normalised, clipped form of `rows` input rows into `self.normalised`.
    fn normalise(&mut self, inputs: &[f32], rows: usize) {
        let width = self.input_len();
        if self.normalised.len() < rows * width {
            self.normalised.resize(rows * width, 0.0);
        }
        let clip = self.clip;
        for (out, input) in self.normalised[..rows * width]
            .chunks_exact_mut(width)
            .zip(inputs.chunks_exact(width))
        {
            for feature in 0..width {
                let value = (input[feature] - self.mean[feature]) * self.inverse_std[feature];
                out[feature] = value.clamp(-clip, clip);
            }
        }
    }

    /// The target's embedding of the normalised rows, into `self.targets`.
    fn embed_targets(&mut self, rows: usize) {
        let width = self.input_len() * rows;
        let embedding =
            self.target
                .forward_inference(&self.normalised[..width], rows, &mut self.inference);
        if self.targets.len() < embedding.len() {
            self.targets.resize(embedding.len(), 0.0);
        }
        self.targets[..embedding.len()].copy_from_slice(embedding);
    }

    /// Novelty of each of `rows` encoded `[s | g]` rows: the mean squared error between the
    /// predictor's and the target's embeddings of its normalised form.
    pub fn novelty(&mut self, inputs: &[f32], rows: usize, out: &mut [f32]) -> Result<()> {
        Error::check_len("RND inputs", rows * self.input_len(), inputs.len())?;
        Error::check_len("RND novelty", rows, out.len())?;
        if rows == 0 {
            return Ok(());
        }
        self.normalise(inputs, rows);
        self.embed_targets(rows);
        let output = self.target.output_size();
        let predicted = self.predictor.forward_inference(
            &self.normalised[..rows * self.input_len()],
            rows,
            &mut self.inference,
        );
        for (row, novelty) in out.iter_mut().enumerate() {
            let range = row * output..(row + 1) * output;
            let error: f32 = predicted[range.clone()]
                .iter()
                .zip(&self.targets[range])
                .map(|(p, t)| (p - t) * (p - t))
                .sum();
            *novelty = error / output as f32;
        }
        Ok(())
    }

    /// Learns from one batch of `rows` encoded `[s | g]` rows: updates the input statistics
    /// with them, then takes one Adam step of the predictor toward the target on them.
    /// Returns the predictor's loss before the step.
    pub fn observe(&mut self, inputs: &[f32], rows: usize) -> Result<f32> {
        let width = self.input_len();
        Error::check_len("RND inputs", rows * width, inputs.len())?;
        if rows == 0 {
            return Ok(0.0);
        }
        // Welford's update per feature, in f64.
        for input in inputs.chunks_exact(width) {
            self.count += 1.0;
            let columns = self.sum_mean.iter_mut().zip(self.sum_squares.iter_mut());
            for (&value, (mean, squares)) in input.iter().zip(columns) {
                let value = f64::from(value);
                let delta = value - *mean;
                *mean += delta / self.count;
                *squares += delta * (value - *mean);
            }
        }
        for feature in 0..width {
            let variance = self.sum_squares[feature] / self.count;
            self.mean[feature] = self.sum_mean[feature] as f32;
            self.inverse_std[feature] = (1.0 / (variance + 1e-8).sqrt()) as f32;
        }
        self.normalise(inputs, rows);
        self.embed_targets(rows);
        let output = self.target.output_size();
        let predicted = self.predictor.forward_into(
            &self.normalised[..rows * width],
            rows,
            &mut self.workspace,
        );
        if self.output_gradient.len() < rows * output {
            self.output_gradient.resize(rows * output, 0.0);
        }
        let loss = Loss::MeanSquared.evaluate(
            predicted,
            &self.targets[..rows * output],
            &mut self.output_gradient[..rows * output],
        );
        if !loss.is_finite() {
            return Err(Error::Message(format!(
                "the RND predictor diverged (loss {loss}); lower rnd.learning_rate"
            )));
        }
        self.predictor.backward(
            &self.normalised[..rows * width],
            &mut self.workspace,
            &self.output_gradient[..rows * output],
            &mut self.gradients,
        );
        self.adam.step(&mut self.predictor, &self.gradients);
        Ok(loss)
    }

    /// [`observe`](Self::observe) on a learner batch's `[s | g]` rows (its chosen goals).
    pub fn observe_batch<E: RowElement>(&mut self, batch: &LearnerBatch<E>) -> Result<f32> {
        self.observe(batch.obs_goal(), batch.len())
    }
}

/// CHER-RND's score: the novelty of each pair's `[s | g]`.
impl<E: RowElement> PairScorer<E> for Rnd {
    fn score(&mut self, pairs: &PairBatch<E>, scores: &mut [f32]) -> Result<()> {
        self.novelty(pairs.inputs(), pairs.len(), scores)
    }
}
