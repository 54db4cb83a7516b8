//! Double DQN over `(observation, goal)` with hindsight relabelling (Mnih et al. 2015; van
//! Hasselt et al. 2016; HER: Andrychowicz et al. 2017), as the paper trains it with
//! stable-baselines' DQN: epsilon-greedy exploration decayed per epoch, a hard target copy
//! every 4000 steps on DigitFlip (Polyak averaging on CLEVR-Play), Huber loss, gradient
//! norm clipping at 10.
//!
//! HER is not a subclass: it is the replay's goal selector ([`UniformSelector`]). EHER and
//! CHER-RND differ only in the selector they pass to [`train`].
//!
//! One seed's run reads top to bottom: [`DqnConfig`], then [`train`] (the loop over
//! lockstep steps), then [`QAgent::update`] (one gradient step), then helpers.

use std::ops::ControlFlow;
use std::time::Instant;

use super::eval::{EvalConfig, EvalPoint, Evaluator};
use crate::env::{BatchEnv, Encoding, RowCodec};
use crate::error::{Error, Result};
use crate::nn::{
    Adam, AdamConfig, Gradients, InferenceWorkspace, Loss, Mlp, Workspace, argmax_rows,
};
use crate::replay::{
    GoalSelector, HindsightSampler, LearnerBatch, RelabelConfig, ReplayBuffer, ReplayConfig,
    ReplayWriter,
};
use crate::rng::{Stream, StreamKey};

/// How the target network follows the online one.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetUpdate {
    /// Hard copy every `target_update_interval` env steps (the paper on DigitFlip).
    Hard,
    /// `target = (1 - tau) target + tau online` after every gradient step (CLEVR-Play).
    Polyak,
}

/// Which regression loss the TD targets use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LossKind {
    Huber,
    Mse,
}

/// Double DQN hyperparameters. Defaults are the paper's (its appendix: stable-baselines'
/// DQN with lr 5e-4, batch 64, gamma 0.9, replay 2e6, epsilon 1.0 x 0.993 per epoch down
/// to 0.1, target copied every 4000 steps) and stable-baselines' own where the paper is
/// silent (MLP [64, 64], one gradient step per env step, learning from step 1000, Huber
/// loss, gradient norm clipped at 10).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DqnConfig {
    /// Hidden layer widths of the Q-network.
    pub hidden: Vec<usize>,
    /// How compact rows become network inputs.
    pub encoding: Encoding,
    pub learning_rate: f32,
    pub batch_size: usize,
    /// Discount factor.
    pub gamma: f32,
    /// Replay capacity in transitions.
    pub buffer_size: usize,
    /// Env steps before the first gradient step.
    pub learning_starts: u64,
    /// Env steps between rounds of gradient steps (4 = one update per 4 env steps).
    pub train_freq: u64,
    /// Gradient steps per round.
    pub gradient_steps: u32,
    pub target_update: TargetUpdate,
    /// Env steps between hard target copies.
    pub target_update_interval: u64,
    /// Polyak coefficient.
    pub tau: f32,
    pub epsilon_start: f32,
    /// Factor applied once per epoch (one completed episode per env of the batch).
    pub epsilon_decay: f32,
    pub epsilon_min: f32,
    pub loss: LossKind,
    /// Global gradient norm bound; `None` disables clipping.
    pub max_grad_norm: Option<f32>,
    /// Hindsight relabelling strategy and k.
    pub relabel: RelabelConfig,
}

impl Default for DqnConfig {
    fn default() -> Self {
        DqnConfig {
            hidden: vec![64, 64],
            encoding: Encoding::OneHot,
            learning_rate: 5e-4,
            batch_size: 64,
            gamma: 0.9,
            buffer_size: 2_000_000,
            learning_starts: 1000,
            train_freq: 1,
            gradient_steps: 1,
            target_update: TargetUpdate::Hard,
            target_update_interval: 4000,
            tau: 0.05,
            epsilon_start: 1.0,
            epsilon_decay: 0.993,
            epsilon_min: 0.1,
            loss: LossKind::Huber,
            max_grad_norm: Some(10.0),
            relabel: RelabelConfig::default(),
        }
    }
}

impl DqnConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, reason: String| Err(Error::parameter(what, reason));
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad(
                "learning_rate",
                format!("{} must be positive", self.learning_rate),
            );
        }
        if self.batch_size == 0 {
            return bad("batch_size", "0; use at least 1 (the paper: 64)".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", format!("{} must be in [0, 1]", self.gamma));
        }
        if self.train_freq == 0 {
            return bad("train_freq", "0 env steps between updates; use >= 1".into());
        }
        if self.target_update == TargetUpdate::Hard && self.target_update_interval == 0 {
            return bad(
                "target_update_interval",
                "0; use >= 1 (the paper: 4000)".into(),
            );
        }
        if !(0.0..=1.0).contains(&self.tau) {
            return bad("tau", format!("{} must be in [0, 1]", self.tau));
        }
        if !(0.0..=1.0).contains(&self.epsilon_min) || !(0.0..=1.0).contains(&self.epsilon_start) {
            return bad(
                "epsilon",
                "epsilon_start and epsilon_min must be in [0, 1]".into(),
            );
        }
        if !(0.0..=1.0).contains(&self.epsilon_decay) {
            return bad(
                "epsilon_decay",
                format!("{} must be in [0, 1]", self.epsilon_decay),
            );
        }
        if self.hidden.contains(&0) {
            return bad(
                "hidden",
                format!("{:?} has a zero-width layer", self.hidden),
            );
        }
        if let Some(norm) = self.max_grad_norm
            && (norm.is_nan() || norm <= 0.0)
        {
            return bad("max_grad_norm", format!("{norm} must be positive"));
        }
        self.relabel.validate()
    }

    /// Epsilon after `epoch` completed epochs.
    pub fn epsilon(&self, epoch: u64) -> f32 {
        let decayed = self.epsilon_start as f64 * (self.epsilon_decay as f64).powf(epoch as f64);
        (decayed as f32).max(self.epsilon_min)
    }
}

/// What one seed's run produced.
#[derive(Clone, Debug)]
pub struct SeedRun {
    pub seed: u64,
    pub evals: Vec<EvalPoint>,
    pub network: Mlp,
    pub env_steps: u64,
    pub episodes: u64,
    pub gradient_steps: u64,
    pub seconds: f64,
}

/// Stream tags: each consumer of randomness in a run has its own stream.
const EXPLORE_TAG: u64 = 0xE9_1057;
const REPLAY_TAG: u64 = 0x5E_91A7;
const NETWORK_TAG: u64 = 0x4E_7000;

/// Trains one seed for `total_steps` env steps on `env` (stepped in lockstep), evaluating
/// on `eval_env` every `eval.interval` steps. `selector` chooses relabelled goals (HER:
/// `UniformSelector`). `progress(steps)` is called after every lockstep step with the env
/// steps it took.
#[allow(clippy::too_many_arguments)]
pub fn train<B: BatchEnv>(
    config: &DqnConfig,
    eval: &EvalConfig,
    env: &mut B,
    eval_env: &mut B,
    seed: u64,
    total_steps: u64,
    selector: &mut impl GoalSelector<B::Element>,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<SeedRun> {
    train_observed(
        config,
        eval,
        env,
        eval_env,
        seed,
        total_steps,
        selector,
        progress,
        &|_| ControlFlow::Continue(()),
    )
}

/// [`train`], calling `on_eval` with each evaluation as soon as it is made (the Python
/// door reports them to Ray Tune this way). `ControlFlow::Break` stops the seed there: the
/// returned run holds the evaluations so far and the network as it is.
#[allow(clippy::too_many_arguments)]
pub fn train_observed<B: BatchEnv>(
    config: &DqnConfig,
    eval: &EvalConfig,
    env: &mut B,
    eval_env: &mut B,
    seed: u64,
    total_steps: u64,
    selector: &mut impl GoalSelector<B::Element>,
    progress: &(dyn Fn(u64) + Sync),
    on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
) -> Result<SeedRun> {
    config.validate()?;
    let started = Instant::now();
    let spec = env.spec().clone();
    let num_envs = env.num_envs();
    let codec = env.codec().clone();
    let input_len = spec.encoded_len(config.encoding).input();

    let mut agent = QAgent::new(config, input_len, spec.num_actions, num_envs, seed)?;
    let mut buffer = ReplayBuffer::for_env(
        env,
        &ReplayConfig {
            capacity: config.buffer_size,
            ..ReplayConfig::default()
        },
    )?;
    let mut writer = ReplayWriter::for_env(env);
    let mut sampler = HindsightSampler::new(config.relabel, config.batch_size)?;
    let mut batch = LearnerBatch::new(&buffer, config.encoding, config.batch_size)?;
    let mut evaluator = Evaluator::new(eval_env, config.encoding);

    let mut explore = Stream::new(StreamKey::new(&[seed, EXPLORE_TAG]));
    let mut replay_stream = Stream::new(StreamKey::new(&[seed, REPLAY_TAG]));
    let mut states = vec![B::Element::default(); num_envs * spec.state_len];
    let mut goals = vec![B::Element::default(); num_envs * spec.goal_len];
    let mut inputs = vec![0f32; num_envs * input_len];
    let mut actions = vec![0u32; num_envs];

    env.reset(seed);
    let (mut steps, mut episodes, mut updates) = (0u64, 0u64, 0u64);
    let mut pending = 0u64;
    let mut next_target_copy = config.target_update_interval;
    let mut next_eval = eval.interval;
    let mut td_sum = 0f64;
    let mut td_count = 0u64;
    let mut evals = Vec::new();

    while steps < total_steps {
        // Act: epsilon-greedy on the current rows.
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        codec.encode(&states, &goals, config.encoding, &mut inputs);
        agent.act_greedy(&inputs, num_envs, &mut actions);
        let epsilon = config.epsilon(episodes / num_envs as u64);
        for action in actions.iter_mut() {
            if explore.next_f32() < epsilon {
                *action = explore.below(spec.num_actions as u64) as u32;
            }
        }
        env.step(&actions)?;
        writer.push_env_step(&mut buffer, env, &states, &goals, &actions)?;
        episodes += env
            .terminated()
            .iter()
            .zip(env.truncated())
            .filter(|(term, trunc)| **term || **trunc)
            .count() as u64;
        steps += num_envs as u64;
        progress(num_envs as u64);

        // Learn: `gradient_steps` updates per `train_freq` env steps once learning starts.
        if steps >= config.learning_starts && buffer.len() >= config.batch_size {
            pending += num_envs as u64;
            while pending >= config.train_freq {
                pending -= config.train_freq;
                for _ in 0..config.gradient_steps {
                    sampler.sample(&buffer, &mut replay_stream, selector, &mut batch)?;
                    let td = agent.update(config, &batch, steps)?;
                    td_sum += td as f64;
                    td_count += 1;
                    updates += 1;
                    if config.target_update == TargetUpdate::Polyak {
                        agent.target.polyak(&agent.online, config.tau)?;
                    }
                }
            }
        }
        if config.target_update == TargetUpdate::Hard && steps >= next_target_copy {
            agent.target.copy_from(&agent.online)?;
            next_target_copy += config.target_update_interval;
        }

        if eval.interval > 0 && steps >= next_eval {
            let mean_td = if td_count > 0 {
                td_sum / td_count as f64
            } else {
                f64::NAN
            };
            let point = evaluator.run(
                eval_env,
                &agent.online,
                &mut agent.act_workspace,
                eval.seed,
                steps,
                mean_td,
            )?;
            evals.push(point);
            td_sum = 0.0;
            td_count = 0;
            next_eval += eval.interval;
            if on_eval(&point).is_break() {
                break;
            }
        }
    }

    Ok(SeedRun {
        seed,
        evals,
        network: agent.online,
        env_steps: steps,
        episodes,
        gradient_steps: updates,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The online and target Q-networks with everything one gradient step needs, allocated
/// once.
pub struct QAgent {
    pub online: Mlp,
    pub target: Mlp,
    adam: Adam,
    loss: Loss,
    gradients: Gradients,
    /// Holds `[s; s']` for one forward of the online network over both.
    online_workspace: Workspace,
    /// The target network only runs forward: no activations kept.
    target_workspace: InferenceWorkspace,
    act_workspace: InferenceWorkspace,
    greedy_next: Vec<u32>,
    targets: Vec<f32>,
    q_gradient: Vec<f32>,
    num_actions: usize,
}

impl QAgent {
    pub fn new(
        config: &DqnConfig,
        input_len: usize,
        num_actions: usize,
        act_batch: usize,
        seed: u64,
    ) -> Result<Self> {
        let mut sizes = vec![input_len];
        sizes.extend_from_slice(&config.hidden);
        sizes.push(num_actions);
        let online = Mlp::new(&sizes, StreamKey::new(&[seed, NETWORK_TAG]).0)?;
        let target = online.clone();
        let batch = config.batch_size;
        let adam = Adam::new(
            &online,
            AdamConfig {
                learning_rate: config.learning_rate,
                ..AdamConfig::default()
            },
        );
        let loss = match config.loss {
            LossKind::Huber => Loss::default(),
            LossKind::Mse => Loss::MeanSquared,
        };
        Ok(QAgent {
            gradients: Gradients::new(&online),
            online_workspace: Workspace::new(&online, 2 * batch),
            target_workspace: InferenceWorkspace::new(&target, batch),
            act_workspace: InferenceWorkspace::new(&online, act_batch.max(1)),
            greedy_next: vec![0; batch],
            targets: vec![0.0; batch],
            q_gradient: vec![0.0; batch * num_actions],
            online,
            target,
            adam,
            loss,
            num_actions,
        })
    }

    /// Greedy actions of the online network for `rows` input rows.
    pub fn act_greedy(&mut self, inputs: &[f32], rows: usize, actions: &mut [u32]) {
        let q = self
            .online
            .forward_inference(inputs, rows, &mut self.act_workspace);
        argmax_rows(q, self.num_actions, actions);
    }

    /// One Double DQN gradient step on `batch`: the online network picks the next action,
    /// the target network values it. Returns the batch's mean absolute TD error.
    pub fn update<E: crate::env::RowElement>(
        &mut self,
        config: &DqnConfig,
        batch: &LearnerBatch<E>,
        step: u64,
    ) -> Result<f32> {
        let rows = batch.len();
        let actions_count = self.num_actions;
        // One forward over [s; s'] (contiguous in the batch) serves both the loss and the
        // next-action argmax.
        let q_both = self.online.forward_into(
            batch.obs_then_next_obs_goal(),
            2 * rows,
            &mut self.online_workspace,
        );
        argmax_rows(
            &q_both[rows * actions_count..2 * rows * actions_count],
            actions_count,
            &mut self.greedy_next[..rows],
        );
        let q_next =
            self.target
                .forward_inference(batch.next_obs_goal(), rows, &mut self.target_workspace);
        let mut td_sum = 0f32;
        for row in 0..rows {
            let bootstrap = q_next[row * actions_count + self.greedy_next[row] as usize];
            let continuing = if batch.terminated()[row] { 0.0 } else { 1.0 };
            let target = batch.rewards()[row] + config.gamma * continuing * bootstrap;
            self.targets[row] = target;
            td_sum += (target - q_both[row * actions_count + batch.actions()[row] as usize]).abs();
        }
        let loss = self.loss.evaluate_selected(
            &q_both[..rows * actions_count],
            batch.actions(),
            &self.targets[..rows],
            &mut self.q_gradient[..rows * actions_count],
        );
        if !loss.is_finite() {
            return Err(Error::Message(format!(
                "training diverged at env step {step}: the loss is {loss}; lower learning_rate \
                 or keep max_grad_norm set"
            )));
        }
        self.online.backward(
            batch.obs_then_next_obs_goal(),
            &mut self.online_workspace,
            &self.q_gradient[..rows * actions_count],
            &mut self.gradients,
        );
        if let Some(max_norm) = config.max_grad_norm {
            self.gradients.clip_to_global_norm(max_norm);
        }
        self.adam.step(&mut self.online, &self.gradients);
        Ok(td_sum / rows as f32)
    }
}
