//! Double DQN over `(observation, goal)` with hindsight relabelling (Mnih et al. 2015; van
//! Hasselt et al. 2016; HER: Andrychowicz et al. 2017), as the paper trains it with
//! stable-baselines' DQN: epsilon-greedy exploration decayed per epoch, a hard target copy
//! every 4000 steps on DigitFlip (Polyak averaging on CLEVR-Play), Huber loss, gradient
//! norm clipping at 10.
//!
//! HER is not a subclass: it is the replay's goal selector
//! ([`UniformSelector`](crate::replay::UniformSelector)). EHER and CHER-RND differ only in
//! the selector and score the [`Trainer`](super::Trainer) samples with; EHER's score is
//! [`QAgent::td_errors`], here.
//!
//! This file reads top to bottom: [`DqnConfig`] (the paper's defaults), [`QAgent`] (the
//! online and target networks), [`QAgent::update`] (one Double DQN gradient step), then the
//! batched TD errors of EHER's ranking. The loop over lockstep steps is
//! [`super::trainer`].

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::checkpoint::{Decoder, Encoder};
use crate::config_enum::{ConfigName, config_enum, is_default};
use crate::env::{EncodedLen, Encoding, RowElement};
use crate::error::{Error, Result};
use crate::nn::sparse::{DenseBlock, FirstLayer};
use crate::nn::{
    Adam, AdamConfig, Gradients, Head, InferenceWorkspace, Initialization, Loss, Mlp, ValueStream,
    Workspace, argmax_rows, combine_dueling,
};
use crate::replay::{LearnerBatch, PairBatch, PairScorer, RelabelConfig, TerminalRule};
use crate::rng::StreamKey;

config_enum! {
    /// How the target network follows the online one.
    #[names = "lowercase"]
    pub enum TargetUpdate {
        /// Hard copy every `target_update_interval` env steps (the paper on DigitFlip).
        Hard,
        /// `target = (1 - tau) target + tau online` after every gradient step (CLEVR-Play).
        Polyak,
    }
}

config_enum! {
    /// Which regression loss the TD targets use.
    #[names = "lowercase"]
    pub enum LossKind {
        Huber,
        Mse,
    }
}

config_enum! {
    /// What advances the epsilon schedule by one epoch (`dqn.epsilon_per`).
    #[names = "lowercase"]
    #[derive(Default)]
    pub enum EpsilonPer {
        /// One epoch per `cycles_per_epoch` cycles, a cycle being one completed episode per
        /// env of the batch (`episodes / (num_envs x cycles_per_epoch)`): the default.
        #[default]
        Cycle,
        /// One epoch per `cycles_per_epoch` completed episodes of any env
        /// (`episodes / cycles_per_epoch`): a batch of 16 envs decays 16 times as fast as
        /// under `cycle`.
        Episode,
        /// One epoch per env step, summed over the envs of the batch (stable-baselines'
        /// per-step schedule; 0.993 per step reaches 0.1 after 328 steps).
        /// `cycles_per_epoch` does not apply.
        Step,
    }
}

impl ConfigName for EpsilonPer {
    const PARAMETER: &'static str = "dqn.epsilon_per";
}

impl ConfigName for TargetUpdate {
    const PARAMETER: &'static str = "dqn.target_update";
}

impl ConfigName for LossKind {
    const PARAMETER: &'static str = "dqn.loss";
}

/// Whether the Q-network's first layer runs over sparse rows (`dqn.sparse_input`): a
/// gather-sum of weight rows forward and a scatter-add for its weight gradient instead of
/// a dense GEMM over one-hot rows that are mostly zeros (see [`crate::nn::sparse`]).
///
/// In TOML: `"auto"` (the default), `true` or `false` (booleans or their strings).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SparseInput {
    /// Sparse where the encoder emits one-hot blocks (the one-hot encoding of integer
    /// rows: DigitFlip, BitFlip), dense for raw rows (CLEVR-Play).
    #[default]
    Auto,
    /// Sparse; refused where the rows are not one-hot.
    On,
    /// The dense GEMM everywhere.
    Off,
}

impl SparseInput {
    /// Whether the first layer runs sparse for rows encoded with `encoding`, `one_hot`
    /// saying whether that encoding writes one-hot blocks for this env (an error for `On`
    /// where it does not).
    pub fn resolve(self, encoding: Encoding, one_hot: bool) -> Result<bool> {
        let one_hot = one_hot && encoding == Encoding::OneHot;
        match self {
            SparseInput::Auto => Ok(one_hot),
            SparseInput::Off => Ok(false),
            SparseInput::On if one_hot => Ok(true),
            SparseInput::On => Err(Error::parameter(
                "dqn.sparse_input",
                format!(
                    "true needs one-hot rows, but this env's rows under the {} encoding are \
                     dense floats; set sparse_input = \"auto\" or false",
                    encoding.name()
                ),
            )),
        }
    }
}

impl core::fmt::Display for SparseInput {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            SparseInput::Auto => "auto",
            SparseInput::On => "true",
            SparseInput::Off => "false",
        })
    }
}

impl core::str::FromStr for SparseInput {
    type Err = Error;

    fn from_str(text: &str) -> Result<Self> {
        match text {
            "auto" => Ok(SparseInput::Auto),
            "true" => Ok(SparseInput::On),
            "false" => Ok(SparseInput::Off),
            other => Err(Error::parameter(
                "dqn.sparse_input",
                format!("`{other}` is not one of \"auto\", true, false"),
            )),
        }
    }
}

impl serde::Serialize for SparseInput {
    fn serialize<S: serde::Serializer>(
        &self,
        serializer: S,
    ) -> core::result::Result<S::Ok, S::Error> {
        match self {
            SparseInput::Auto => serializer.serialize_str("auto"),
            SparseInput::On => serializer.serialize_bool(true),
            SparseInput::Off => serializer.serialize_bool(false),
        }
    }
}

impl<'de> serde::Deserialize<'de> for SparseInput {
    fn deserialize<D: serde::Deserializer<'de>>(
        deserializer: D,
    ) -> core::result::Result<Self, D::Error> {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Spelling {
            Flag(bool),
            Name(String),
        }
        match Spelling::deserialize(deserializer)? {
            Spelling::Flag(true) => Ok(SparseInput::On),
            Spelling::Flag(false) => Ok(SparseInput::Off),
            Spelling::Name(name) => name.parse().map_err(serde::de::Error::custom),
        }
    }
}

/// The most transitions one gradient step samples (`batch_size`).
pub const MAX_BATCH_SIZE: usize = 1 << 14;

/// The most hidden layers of a Q-network.
pub const MAX_HIDDEN_LAYERS: usize = 16;

/// The most units of one hidden layer.
pub const MAX_HIDDEN_WIDTH: usize = 1 << 14;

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
    /// A dueling head, `Q = V + A - mean A` (Wang et al. 2016), on the last hidden layer:
    /// stable-baselines' DQN policy has one by default.
    pub dueling: bool,
    /// With `dueling`: `"shared"` (the default: `V` and `A` on one last layer over the
    /// shared hidden layers) or `"separate"` (stable-baselines 2: `V` has its own MLP of
    /// the same hidden widths). Left out of a written config while `"shared"`.
    #[serde(skip_serializing_if = "is_default")]
    pub value_stream: ValueStream,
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
    /// Factor applied once per epoch (`cycles_per_epoch` cycles).
    pub epsilon_decay: f32,
    /// Cycles per epoch of the epsilon schedule, a cycle being one completed episode per
    /// env of the batch (the lockstep counterpart of the baselines' rollout cycle): 1 on
    /// DigitFlip, the paper's 50 on CLEVR-Play. Under `epsilon_per = "episode"` it counts
    /// episodes of any env instead; under `"step"` it does not apply.
    pub cycles_per_epoch: u64,
    pub epsilon_min: f32,
    /// What one epoch of the epsilon schedule counts: `"cycle"` (the default), `"episode"`
    /// or `"step"` (see [`EpsilonPer`]). Left out of a written config while `"cycle"`.
    #[serde(skip_serializing_if = "is_default")]
    pub epsilon_per: EpsilonPer,
    pub loss: LossKind,
    /// Global gradient norm bound; `None` disables clipping.
    pub max_grad_norm: Option<f32>,
    /// Hindsight relabelling: strategy, k, mix-in, and when goals are chosen.
    pub relabel: RelabelConfig,
    /// Which learner rows are terminal: `"goal-reached"` (the default) or
    /// `"stable-baselines"` (see [`TerminalRule`]). Left out of a written config at its
    /// default, so configs (and their hashes) from before it read the same.
    #[serde(skip_serializing_if = "is_default")]
    pub terminal: TerminalRule,
    /// The first layer over sparse rows: `"auto"`, `true`, `false`. Left out of a written
    /// config while `"auto"`, so configs (and their hashes) from before it read the same.
    #[serde(skip_serializing_if = "is_default")]
    pub sparse_input: SparseInput,
    /// How the Q-network's initial weights are drawn: `"pytorch"` (the default),
    /// `"glorot"` (stable-baselines 2's) or `"he"` (see [`Initialization`]). Left out of a
    /// written config while `"pytorch"`.
    #[serde(skip_serializing_if = "is_default")]
    pub init: Initialization,
}

impl Default for DqnConfig {
    fn default() -> Self {
        DqnConfig {
            hidden: vec![64, 64],
            dueling: false,
            value_stream: ValueStream::Shared,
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
            cycles_per_epoch: 1,
            epsilon_per: EpsilonPer::Cycle,
            loss: LossKind::Huber,
            max_grad_norm: Some(10.0),
            relabel: RelabelConfig::default(),
            terminal: TerminalRule::GoalReached,
            sparse_input: SparseInput::Auto,
            init: Initialization::PyTorchDefault,
        }
    }
}

impl DqnConfig {
    /// Whether goals are relabelled as batches are sampled (`relabel.when = "sample"`, the
    /// default), not stored as copies at episode end.
    pub fn relabels_at_sampling(&self) -> bool {
        self.relabel.when == crate::replay::RelabelTiming::Sample
    }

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
        if self.batch_size > MAX_BATCH_SIZE {
            return bad(
                "batch_size",
                format!(
                    "{} exceeds the limit of {MAX_BATCH_SIZE} transitions per gradient step \
                     (the paper: 64)",
                    self.batch_size
                ),
            );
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
        if self.cycles_per_epoch == 0 {
            return bad(
                "cycles_per_epoch",
                "0; an epoch of the epsilon schedule is at least 1 cycle".into(),
            );
        }
        if self.dueling && self.hidden.is_empty() {
            return bad(
                "dueling",
                "a dueling head needs at least one hidden layer to share; set hidden".into(),
            );
        }
        if self.value_stream == ValueStream::Separate && !self.dueling {
            return bad(
                "value_stream",
                "\"separate\" is a dueling head's separate state-value stream; set \
                 dueling = true or value_stream = \"shared\""
                    .into(),
            );
        }
        if self.hidden.len() > MAX_HIDDEN_LAYERS {
            return bad(
                "hidden",
                format!(
                    "{} hidden layers exceed the limit of {MAX_HIDDEN_LAYERS}",
                    self.hidden.len()
                ),
            );
        }
        if let Some(width) = self.hidden.iter().find(|&&width| width > MAX_HIDDEN_WIDTH) {
            return bad(
                "hidden",
                format!(
                    "a layer of {width} units exceeds the limit of {MAX_HIDDEN_WIDTH} per \
                     hidden layer (the paper: 64, 64)"
                ),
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

    /// Epsilon after `episodes` completed episodes and `steps` env steps (summed over the
    /// envs) over a batch of `num_envs` envs: the epoch [`epsilon_per`](Self::epsilon_per)
    /// counts.
    pub fn epsilon_after(&self, episodes: u64, steps: u64, num_envs: usize) -> f32 {
        let epoch = match self.epsilon_per {
            EpsilonPer::Cycle => episodes / (num_envs as u64 * self.cycles_per_epoch),
            EpsilonPer::Episode => episodes / self.cycles_per_epoch,
            EpsilonPer::Step => steps,
        };
        self.epsilon(epoch)
    }

    /// Epsilon after `epoch` completed epochs.
    pub fn epsilon(&self, epoch: u64) -> f32 {
        let decayed = self.epsilon_start as f64 * (self.epsilon_decay as f64).powf(epoch as f64);
        (decayed as f32).max(self.epsilon_min)
    }
}

/// Stream tag of the network initialisation.
const NETWORK_TAG: u64 = 0x4E_7000;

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
    /// Acting with the online network (the trainer's evaluation uses it too).
    pub(crate) act_workspace: InferenceWorkspace,
    greedy_next: Vec<u32>,
    targets: Vec<f32>,
    q_gradient: Vec<f32>,
    num_actions: usize,
    gamma: f32,
    /// Widths of the observation and goal parts of an input row.
    lens: EncodedLen,
    pair_scratch: PairScratch,
}

/// What the Q-network reads: the widths of its input rows and whether they are one-hot
/// (its first layer then runs sparse, see [`SparseInput`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QInput {
    pub lens: EncodedLen,
    pub sparse: bool,
}

impl QAgent {
    /// The networks for `input` rows (observation then goal; sparse or dense first layer),
    /// `num_actions` actions, and acting on up to `act_batch` rows at once, initialised
    /// from `seed`.
    pub fn new(
        config: &DqnConfig,
        input: QInput,
        num_actions: usize,
        act_batch: usize,
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        let QInput { lens, sparse } = input;
        let input_len = lens.input();
        let mut sizes = vec![input_len];
        sizes.extend_from_slice(&config.hidden);
        sizes.push(num_actions);
        let network_seed = StreamKey::new(&[seed, NETWORK_TAG]).0;
        let init = config.init;
        let online = match (config.dueling, config.value_stream) {
            (true, ValueStream::Separate) => {
                Mlp::dueling_separate_with(&sizes, network_seed, init)?
            }
            (true, ValueStream::Shared) => {
                Mlp::with_head_and_initialization(&sizes, network_seed, Head::Dueling, init)?
            }
            (false, _) => {
                Mlp::with_head_and_initialization(&sizes, network_seed, Head::Plain, init)?
            }
        };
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
        let mut online_workspace = Workspace::new(&online, 2 * batch);
        online_workspace.set_sparse_input(sparse);
        Ok(QAgent {
            gradients: Gradients::new(&online),
            online_workspace,
            target_workspace: InferenceWorkspace::with_sparse_input(&target, batch, sparse),
            act_workspace: InferenceWorkspace::with_sparse_input(&online, act_batch.max(1), sparse),
            greedy_next: vec![0; batch],
            targets: vec![0.0; batch],
            q_gradient: vec![0.0; batch * num_actions],
            online,
            target,
            adam,
            loss,
            num_actions,
            gamma: config.gamma,
            lens,
            pair_scratch: PairScratch {
                first_layer: sparse.then(FirstLayer::default),
                ..PairScratch::default()
            },
        })
    }

    /// Saves the networks and the optimiser's moments into a checkpoint.
    pub fn save_state(&self, out: &mut Encoder) {
        out.section("q agent");
        out.slice(self.online.parameters());
        out.slice(self.target.parameters());
        save_adam(&self.adam, out);
    }

    /// Restores what [`save_state`](Self::save_state) saved onto an agent of the same config.
    pub fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("q agent")?;
        input.fill("online network", self.online.parameters_mut())?;
        input.fill("target network", self.target.parameters_mut())?;
        restore_adam(&mut self.adam, input)
    }

    /// Sets the networks and the optimiser's moments and step count from a learner that
    /// trained this agent elsewhere (the JAX population): each slice of the agent's own
    /// parameter count.
    pub fn load_learner_state(
        &mut self,
        online: &[f32],
        target: &[f32],
        first_moment: &[f32],
        second_moment: &[f32],
        steps: u64,
    ) -> Result<()> {
        let count = self.online.parameters().len();
        if [online, target, first_moment, second_moment]
            .iter()
            .any(|part| part.len() != count)
        {
            return Err(Error::parameter(
                "population",
                format!(
                    "a learner state of {}, {}, {} and {} values for a network of {count} \
                     parameters",
                    online.len(),
                    target.len(),
                    first_moment.len(),
                    second_moment.len()
                ),
            ));
        }
        self.online.parameters_mut().copy_from_slice(online);
        self.target.parameters_mut().copy_from_slice(target);
        let (first, second, step) = self.adam.moments_mut();
        first.copy_from_slice(first_moment);
        second.copy_from_slice(second_moment);
        *step = steps;
        Ok(())
    }

    /// Greedy actions of the online network for `rows` input rows.
    /// The optimizer: its hyperparameters, moments and step count.
    pub fn adam(&self) -> &Adam {
        &self.adam
    }

    pub fn act_greedy(&mut self, inputs: &[f32], rows: usize, actions: &mut [u32]) {
        let q = self
            .online
            .forward_inference(inputs, rows, &mut self.act_workspace);
        argmax_rows(q, self.num_actions, actions);
    }

    /// One Double DQN gradient step on `batch`: the online network picks the next action,
    /// the target network values it. Returns the batch's mean absolute TD error.
    pub fn update<E: RowElement>(
        &mut self,
        config: &DqnConfig,
        batch: &LearnerBatch<E>,
        step: u64,
    ) -> Result<f32> {
        let rows = batch.len();
        let num_actions = self.num_actions;
        // One forward over [s; s'] (contiguous in the batch) serves both the loss and the
        // next-action argmax.
        let q_both = self.online.forward_into(
            batch.obs_then_next_obs_goal(),
            2 * rows,
            &mut self.online_workspace,
        );
        argmax_rows(
            &q_both[rows * num_actions..2 * rows * num_actions],
            num_actions,
            &mut self.greedy_next[..rows],
        );
        let q_next =
            self.target
                .forward_inference(batch.next_obs_goal(), rows, &mut self.target_workspace);
        let mut td_sum = 0f32;
        for row in 0..rows {
            let bootstrap = q_next[row * num_actions + self.greedy_next[row] as usize];
            let continuing = if batch.terminated()[row] { 0.0 } else { 1.0 };
            let target = batch.rewards()[row] + config.gamma * continuing * bootstrap;
            self.targets[row] = target;
            td_sum += (target - q_both[row * num_actions + batch.actions()[row] as usize]).abs();
        }
        let loss = self.loss.evaluate_selected(
            &q_both[..rows * num_actions],
            batch.actions(),
            &self.targets[..rows],
            &mut self.q_gradient[..rows * num_actions],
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
            &self.q_gradient[..rows * num_actions],
            &mut self.gradients,
        );
        if let Some(max_norm) = config.max_grad_norm {
            self.gradients.clip_to_global_norm(max_norm);
        }
        self.adam.step(&mut self.online, &self.gradients);
        Ok(td_sum / rows as f32)
    }
}

// ---------------------------------------------------------------------------------------
// Batched TD errors: EHER's ranking
// ---------------------------------------------------------------------------------------

/// Buffers of [`QAgent::td_errors`], grown once (see [`QAgent::reserve_pair_scoring`]).
#[derive(Default)]
struct PairScratch {
    /// Observation parts of `s` (rows `0..T`) then `s'` (rows `T..2T`) of the scored
    /// transitions.
    states: Vec<f32>,
    /// `W_s s` then `W_s s'` (the bias is added with `W_g g`), one row per scored transition.
    state_hidden: Vec<f32>,
    /// `W_g g`, one row per pair.
    goal_hidden: Vec<f32>,
    /// First-layer activations: `[s | g]` rows then `[s' | g]` rows, one per pair.
    hidden: Vec<f32>,
    /// Q-values of a one-layer dueling network (combined from `hidden`).
    q: Vec<f32>,
    workspace: InferenceWorkspace,
    /// The sparse first layer's products, when the agent's input is one-hot.
    first_layer: Option<FirstLayer>,
}

/// One pair's first-layer outputs: `state + goal + bias` and `next + goal + bias`, each
/// through the ReLU when `RELU`. Zipped slices, so the loop vectorises without alias checks.
#[inline(always)]
fn first_layer_sums<const RELU: bool>(
    state: &[f32],
    next: &[f32],
    goal: &[f32],
    bias: &[f32],
    out_s: &mut [f32],
    out_next: &mut [f32],
) {
    let inputs = state.iter().zip(next).zip(goal.iter().zip(bias));
    for (((&state, &next), (&goal, &bias)), (out_s, out_next)) in
        inputs.zip(out_s.iter_mut().zip(out_next.iter_mut()))
    {
        let shared = goal + bias;
        let (sum_s, sum_next) = (state + shared, next + shared);
        // `sum > 0 ? sum : 0`: one `maxps`, as the network's own ReLU.
        *out_s = if RELU && sum_s <= 0.0 { 0.0 } else { sum_s };
        *out_next = if RELU && sum_next <= 0.0 {
            0.0
        } else {
            sum_next
        };
    }
}

/// `vector.len() >= len`, growing it once.
fn grow(vector: &mut Vec<f32>, len: usize) {
    if vector.len() < len {
        vector.resize(len, 0.0);
    }
}

impl QAgent {
    /// Sizes the buffers of [`td_errors`](Self::td_errors) for batches of up to
    /// `transitions` transitions and `pairs` pairs, so that scoring allocates nothing.
    pub fn reserve_pair_scoring(&mut self, transitions: usize, pairs: usize) {
        let width = self.online.bias(0).len();
        let scratch = &mut self.pair_scratch;
        grow(&mut scratch.states, 2 * transitions * self.lens.observation);
        grow(&mut scratch.state_hidden, 2 * transitions * width);
        grow(&mut scratch.goal_hidden, pairs * width);
        grow(&mut scratch.hidden, 2 * pairs * width);
        scratch.workspace = InferenceWorkspace::new(&self.online, 2 * pairs);
        if let Some(first_layer) = &mut scratch.first_layer {
            first_layer.reserve((2 * transitions).max(pairs), self.lens.input());
        }
    }

    /// The TD error of every (transition, candidate goal) pair under the **online** network,
    /// as the paper's Algorithm 1 writes it: `|R(s, a, s', g) + gamma max_a' Q(s', g, a') -
    /// Q(s, g, a)|`, with no target network (Double DQN's learner uses one; the ranking does
    /// not). Where `g` is achieved in `s'` (`R = 0`) the episode would end there, so the
    /// bootstrap term is dropped, as in the learner's own target.
    ///
    /// One batch, a few GEMMs: the first layer is linear in `[s | g]`, so `W_s s` and `W_s s'`
    /// are computed once per transition, `W_g g` once per pair, and their sums (plus the bias,
    /// through the ReLU) are the first hidden activations of every `[s | g]` and `[s' | g]`
    /// row; the remaining layers run as one forward over all `2 x pairs` rows. Equal to a
    /// per-pair scalar forward up to float rounding (the sums are taken in another order).
    pub fn td_errors<E: RowElement>(
        &mut self,
        pairs: &PairBatch<E>,
        out: &mut [f32],
    ) -> Result<()> {
        let total = pairs.len();
        Error::check_len("TD error scores", total, out.len())?;
        let lens = self.lens;
        let input_len = lens.input();
        if pairs.input_len() != input_len || pairs.observation_len() != lens.observation {
            return Err(Error::Message(format!(
                "candidate pairs are encoded {} floats wide, the Q-network reads {input_len}; \
                 encode them with the learner's encoding",
                pairs.input_len()
            )));
        }
        if total == 0 {
            return Ok(());
        }
        let network = &self.online;
        // The first layer's stored outputs: a one-layer dueling network's are [V, A].
        let width = network.bias(0).len();
        let weight = MatRef::from_row_major_slice(network.weight(0), width, input_len);
        let bias = network.bias(0);
        let scored = pairs.transitions_with_pairs();
        let observation = lens.observation;
        let scratch = &mut self.pair_scratch;
        grow(&mut scratch.states, 2 * scored * observation);
        grow(&mut scratch.state_hidden, 2 * scored * width);
        grow(&mut scratch.goal_hidden, total * width);
        grow(&mut scratch.hidden, 2 * total * width);

        // The observation parts of s (the first pair row of each transition) and s'.
        let inputs = pairs.inputs();
        let next_inputs = pairs.next_inputs();
        let (states, next_states) =
            scratch.states[..2 * scored * observation].split_at_mut(scored * observation);
        let mut row = 0;
        for transition in 0..pairs.transitions() {
            let range = pairs.pairs(transition);
            if range.is_empty() {
                continue;
            }
            let first = range.start * input_len;
            states[row * observation..(row + 1) * observation]
                .copy_from_slice(&inputs[first..first + observation]);
            next_states[row * observation..(row + 1) * observation]
                .copy_from_slice(&next_inputs[row * input_len..row * input_len + observation]);
            row += 1;
        }
        // W_s [s; s'] and W_g g: two products over the two column blocks of the first
        // layer, gather-sums over one-hot rows or GEMMs.
        if let Some(first_layer) = &mut scratch.first_layer {
            let states = &scratch.states[..2 * scored * observation];
            first_layer.product(
                network,
                DenseBlock::whole(states, 2 * scored, observation),
                None,
                &mut scratch.state_hidden[..2 * scored * width],
            );
            let goals = DenseBlock {
                values: inputs,
                rows: total,
                stride: input_len,
                columns: observation..input_len,
            };
            first_layer.product(
                network,
                goals,
                None,
                &mut scratch.goal_hidden[..total * width],
            );
        } else {
            matmul(
                MatMut::from_row_major_slice_mut(
                    &mut scratch.state_hidden[..2 * scored * width],
                    2 * scored,
                    width,
                ),
                Accum::Replace,
                MatRef::from_row_major_slice(
                    &scratch.states[..2 * scored * observation],
                    2 * scored,
                    observation,
                ),
                weight.subcols(0, observation).transpose(),
                1.0,
                Par::Seq,
            );
            matmul(
                MatMut::from_row_major_slice_mut(
                    &mut scratch.goal_hidden[..total * width],
                    total,
                    width,
                ),
                Accum::Replace,
                MatRef::from_row_major_slice(inputs, total, input_len)
                    .subcols(observation, lens.goal),
                weight.subcols(observation, lens.goal).transpose(),
                1.0,
                Par::Seq,
            );
        }
        // First-layer activations of [s | g] (rows 0..total) and [s' | g] (total..2 total),
        // through the ReLU unless the first layer is a one-layer network's linear output.
        let relu = network.layer_count() > 1;
        let (hidden_s, hidden_next) =
            scratch.hidden[..2 * total * width].split_at_mut(total * width);
        let mut row = 0;
        for transition in 0..pairs.transitions() {
            let range = pairs.pairs(transition);
            if range.is_empty() {
                continue;
            }
            let state = &scratch.state_hidden[row * width..(row + 1) * width];
            let next = &scratch.state_hidden[(scored + row) * width..(scored + row + 1) * width];
            let rows = range.start * width..range.end * width;
            let goals = scratch.goal_hidden[rows.clone()].chunks_exact(width);
            let outputs = hidden_s[rows.clone()]
                .chunks_exact_mut(width)
                .zip(hidden_next[rows].chunks_exact_mut(width));
            for (goal, (out_s, out_next)) in goals.zip(outputs) {
                if relu {
                    first_layer_sums::<true>(state, next, goal, bias, out_s, out_next);
                } else {
                    first_layer_sums::<false>(state, next, goal, bias, out_s, out_next);
                }
            }
            row += 1;
        }
        let hidden = &scratch.hidden[..2 * total * width];
        let q = if relu {
            network.forward_inference_from(1, hidden, 2 * total, &mut scratch.workspace)
        } else if network.head() == Head::Dueling {
            grow(&mut scratch.q, 2 * total * self.num_actions);
            let q = &mut scratch.q[..2 * total * self.num_actions];
            combine_dueling(hidden, q, self.num_actions);
            q
        } else {
            hidden
        };
        let num_actions = self.num_actions;
        let (q_now, q_next) = q.split_at(total * num_actions);
        let (rewards, terminated) = (pairs.rewards(), pairs.terminated());
        for transition in 0..pairs.transitions() {
            let action = pairs.actions()[transition] as usize;
            for pair in pairs.pairs(transition) {
                let next = &q_next[pair * num_actions..(pair + 1) * num_actions];
                let best_next = next.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let bootstrap = if terminated[pair] {
                    0.0
                } else {
                    self.gamma * best_next
                };
                let taken = q_now[pair * num_actions + action];
                out[pair] = (rewards[pair] + bootstrap - taken).abs();
            }
        }
        Ok(())
    }
}

/// EHER's score: the online network's TD error of each pair.
impl<E: RowElement> PairScorer<E> for QAgent {
    fn score(&mut self, pairs: &PairBatch<E>, scores: &mut [f32]) -> Result<()> {
        self.td_errors(pairs, scores)
    }
}

/// Saves an optimiser's moments and step count (for the agent's and RND's checkpoints).
pub(crate) fn save_adam(adam: &Adam, out: &mut Encoder) {
    let (first, second, step) = adam.moments();
    out.slice(first);
    out.slice(second);
    out.u64(step);
}

/// Restores what [`save_adam`] saved.
pub(crate) fn restore_adam(adam: &mut Adam, input: &mut Decoder) -> Result<()> {
    let (first, second, step) = adam.moments_mut();
    input.fill("Adam first moments", first)?;
    input.fill("Adam second moments", second)?;
    *step = input.u64("Adam steps")?;
    Ok(())
}

#[cfg(test)]
mod tests;
