//! One seed's training state and its loop: [`Trainer`] (CleanRL's DQN loop, cut at the
//! lockstep step so a driver can interleave trainers or swap the adversary between steps).
//!
//! A step of the trainer is one lockstep step of the `N` training envs (epsilon-greedy on the
//! online network) followed by the gradient steps it is owed (`gradient_steps` per
//! `train_freq` env steps once `learning_starts` is reached), then the target update.
//! [`Trainer::evaluate`] runs the fixed test episodes, every `eval.interval` env steps and at
//! the last step. The loop over both, with checkpoints and stop requests, is the driver's
//! ([`super::driver::drive`], [`super::driver::train`]).
//!
//! The algorithms differ in one place, how a relabelled goal is picked (`Relabelling`):
//!
//! | algo | selector | score |
//! |---|---|---|
//! | HER | uniform among the candidates | none |
//! | EHER | Algorithm 1 ([`RankedSelector`]) | TD error of the online network ([`QAgent::td_errors`]) |
//! | CHER-RND | Algorithm 1 ([`RankedSelector`]) | RND novelty of `[s \| g]` ([`Rnd`]), its predictor trained on each update's batch |
//!
//! Randomness: exploration, replay sampling (with the selector's draws) and network
//! initialisation each have a stream keyed by the seed, so a run is a pure function of its
//! config and seed whatever the thread count.
//!
//! ```
//! use igoal::algo::{Algo, DqnConfig, EvalConfig, RndConfig, Trainer, TrainerConfig};
//! use igoal::env::registry;
//!
//! let options = Default::default();
//! let env = registry::make_digit_flip(&"digitflip:4,2".parse()?, 8, &options)?;
//! let eval_env = registry::make_digit_flip(&"digitflip:4,2".parse()?, 20, &options)?;
//! let config = TrainerConfig {
//!     algo: Algo::Eher,
//!     dqn: DqnConfig { buffer_size: 10_000, learning_starts: 200, ..DqnConfig::default() },
//!     rnd: RndConfig::default(),
//!     eval: EvalConfig { interval: 400, episodes: 20, ..EvalConfig::default() },
//!     steps: 800,
//!     seed: 0,
//! };
//! let mut trainer = Trainer::new(config, env, eval_env)?;
//! while !trainer.is_done() {
//!     trainer.step()?; // a driver may swap the adversary here (trainer.env_mut())
//!     if trainer.eval_due() {
//!         let point = trainer.evaluate()?;
//!         assert!((0.0..=1.0).contains(&point.success_rate));
//!     }
//! }
//! assert_eq!(trainer.evals().len(), 2);
//! # Ok::<(), igoal::Error>(())
//! ```

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::Algo;
use super::dqn::{DqnConfig, QAgent, QInput, SparseInput, TargetUpdate};
use super::eval::{EvalConfig, EvalPoint, Evaluator};
use super::rnd::{Rnd, RndConfig};
use crate::checkpoint::{Decoder, Encoder};
use crate::env::{BatchEnv, Encoding, EnvSpec, RowCodec, RowElement};
use crate::error::{Error, Result};
use crate::nn::Mlp;
use crate::replay::{
    EpisodeId, GoalChoice, HindsightSampler, LearnerBatch, PairBatch, PairScorer, PickStats,
    RankedSelector, RelabelTiming, ReplayBuffer, ReplayConfig, ReplayWriter, SelectContext,
    StorageRelabeller, UniformSelector,
};
use crate::rng::{Stream, StreamKey};

mod state;

/// Everything one seed's training needs besides its envs.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainerConfig {
    /// The relabelling. Who moves as the adversary is the envs' business, or a driver's
    /// around the trainer (IGOAL's self-play, `algo::igoal`).
    pub algo: Algo,
    pub dqn: DqnConfig,
    /// CHER-RND's networks (other algorithms ignore it).
    pub rnd: RndConfig,
    pub eval: EvalConfig,
    /// Env steps to train.
    pub steps: u64,
    pub seed: u64,
}

/// A network frozen during training by a driver (IGOAL's snapshots).
#[derive(Clone, Debug)]
pub struct TakenSnapshot {
    /// Env steps of the snapshotting agent when it was taken.
    pub step: u64,
    pub network: Arc<Mlp>,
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
    /// Snapshots a driver took during training (IGOAL's; empty for a plain trainer).
    pub snapshots: Vec<TakenSnapshot>,
    /// Why the seed stopped before its planned steps (a diverged loss, a failing physics
    /// kernel): the run holds the evaluations made before and the network as it was, which
    /// the failed step did not change.
    pub error: Option<String>,
}

/// Stream tags: each consumer of randomness in a run has its own stream.
const EXPLORE_TAG: u64 = 0xE9_1057;
const REPLAY_TAG: u64 = 0x5E_91A7;
const PROBE_TAG: u64 = 0x9_20BE;

/// Transitions in the TD-error probe of each evaluation.
const PROBE_TRANSITIONS: usize = 64;

/// How relabelled goals are picked: the one place the algorithms differ.
enum Relabelling<E: RowElement> {
    /// HER.
    Uniform,
    /// EHER: Algorithm 1 ranked by the agent's TD errors.
    TdRanked(RankedSelector<E>),
    /// CHER-RND: Algorithm 1 ranked by RND novelty.
    NoveltyRanked(RankedSelector<E>, Box<Rnd>),
}

impl<E: RowElement> Relabelling<E> {
    fn new(config: &TrainerConfig, buffer: &ReplayBuffer<E>, batch: usize) -> Result<Self> {
        Ok(match config.algo {
            Algo::Her => Relabelling::Uniform,
            Algo::Eher => Relabelling::TdRanked(ranked_selector(config, buffer, batch)?),
            Algo::CherRnd => {
                let input_len = buffer.codec().encoded_len(config.dqn.encoding).input();
                let rows = batch * buffer.max_episode_len();
                Relabelling::NoveltyRanked(
                    ranked_selector(config, buffer, batch)?,
                    Box::new(Rnd::new(&config.rnd, input_len, rows, config.seed)?),
                )
            }
        })
    }

    /// Samples one learner batch with this relabelling.
    fn sample(
        &mut self,
        sampler: &mut HindsightSampler,
        buffer: &ReplayBuffer<E>,
        stream: &mut Stream,
        agent: &mut QAgent,
        progress: f64,
        out: &mut LearnerBatch<E>,
    ) -> Result<()> {
        match self {
            Relabelling::Uniform => sampler.sample(buffer, stream, &mut UniformSelector, out),
            Relabelling::TdRanked(selector) => {
                sample_ranked(sampler, buffer, stream, selector, agent, progress, out)
            }
            Relabelling::NoveltyRanked(selector, rnd) => {
                sample_ranked(sampler, buffer, stream, selector, &mut **rnd, progress, out)
            }
        }
    }

    /// Storage-time relabelling: stores the episodes from `from` on with the copies this
    /// relabelling picks (HER: uniform; EHER, CHER-RND: Algorithm 1 with the networks as
    /// they are now).
    #[allow(clippy::too_many_arguments)]
    fn store(
        &mut self,
        stored: &mut StorageRelabeller,
        buffer: &mut ReplayBuffer<E>,
        from: EpisodeId,
        stream: &mut Stream,
        agent: &mut QAgent,
        progress: f64,
    ) -> Result<()> {
        match self {
            Relabelling::Uniform => stored.store_episodes(
                buffer,
                from,
                stream,
                &mut UniformSelector,
                &mut SelectContext::unscored(),
            ),
            Relabelling::TdRanked(selector) => {
                let mut context = SelectContext::scored(progress, agent);
                stored.store_episodes(buffer, from, stream, selector, &mut context)
            }
            Relabelling::NoveltyRanked(selector, rnd) => {
                let mut context = SelectContext::scored(progress, &mut **rnd);
                stored.store_episodes(buffer, from, stream, selector, &mut context)
            }
        }
    }

    /// After a gradient step on `batch`: CHER-RND trains its predictor on it.
    fn observe(&mut self, batch: &LearnerBatch<E>) -> Result<()> {
        if let Relabelling::NoveltyRanked(_, rnd) = self {
            rnd.observe_batch(batch)?;
        }
        Ok(())
    }

    fn save_state(&self, out: &mut Encoder) {
        out.section("relabelling");
        if let Relabelling::TdRanked(selector) | Relabelling::NoveltyRanked(selector, _) = self {
            let stats = selector.stats();
            out.slice(&[stats.picks, stats.ranked, stats.scored_pairs]);
        }
        if let Relabelling::NoveltyRanked(_, rnd) = self {
            rnd.save_state(out);
        }
    }

    fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("relabelling")?;
        if let Relabelling::TdRanked(selector) | Relabelling::NoveltyRanked(selector, _) = self {
            let mut counts = [0u64; 3];
            input.fill("pick counts", &mut counts)?;
            let [picks, ranked, scored_pairs] = counts;
            selector.set_stats(PickStats {
                picks,
                ranked,
                scored_pairs,
            });
        }
        if let Relabelling::NoveltyRanked(_, rnd) = self {
            rnd.restore_state(input)?;
        }
        Ok(())
    }

    fn take_stats(&mut self) -> Option<PickStats> {
        match self {
            Relabelling::Uniform => None,
            Relabelling::TdRanked(selector) | Relabelling::NoveltyRanked(selector, _) => {
                Some(selector.take_stats())
            }
        }
    }
}

/// Algorithm 1's selector for batches of `batch` transitions under the run's relabelling.
fn ranked_selector<E: RowElement>(
    config: &TrainerConfig,
    buffer: &ReplayBuffer<E>,
    batch: usize,
) -> Result<RankedSelector<E>> {
    let dqn = &config.dqn;
    RankedSelector::new(buffer, dqn.encoding, batch, dqn.relabel.k, dqn.relabel.mu)
}

/// One batch sampled by a ranked selector that scores with `scorer` at `progress`.
fn sample_ranked<E: RowElement>(
    sampler: &mut HindsightSampler,
    buffer: &ReplayBuffer<E>,
    stream: &mut Stream,
    selector: &mut RankedSelector<E>,
    scorer: &mut dyn PairScorer<E>,
    progress: f64,
    out: &mut LearnerBatch<E>,
) -> Result<()> {
    let mut context = SelectContext::scored(progress, scorer);
    sampler.sample_with(buffer, stream, selector, &mut context, out)
}

/// The TD errors of the paper's TD-error figures, measured at each evaluation on a probe
/// batch drawn from the replay with a stream of its own (training never sees it): the mean
/// online TD error ([`QAgent::td_errors`]) of the goals the run's selector chooses, and of
/// every candidate goal of the same transitions.
struct TdProbe<E: RowElement> {
    sampler: HindsightSampler,
    /// The run's kind of selector with buffers of its own (its pick counts stay apart):
    /// `None` for HER's uniform one.
    selector: Option<RankedSelector<E>>,
    batch: LearnerBatch<E>,
    pairs: PairBatch<E>,
    scores: Vec<f32>,
}

impl<E: RowElement> TdProbe<E> {
    fn new(config: &TrainerConfig, buffer: &ReplayBuffer<E>) -> Result<Self> {
        let rows = PROBE_TRANSITIONS * buffer.max_episode_len();
        Ok(TdProbe {
            sampler: HindsightSampler::new(config.dqn.relabel, PROBE_TRANSITIONS)?,
            selector: match config.algo {
                Algo::Her => None,
                Algo::Eher | Algo::CherRnd => {
                    Some(ranked_selector(config, buffer, PROBE_TRANSITIONS)?)
                }
            },
            batch: LearnerBatch::new(buffer, config.dqn.encoding, PROBE_TRANSITIONS)?,
            pairs: PairBatch::new(buffer, config.dqn.encoding, PROBE_TRANSITIONS, rows)?,
            scores: vec![0.0; rows],
        })
    }

    /// `(chosen, candidates)` mean TD errors, NaN where there is nothing to measure.
    fn measure(
        &mut self,
        buffer: &ReplayBuffer<E>,
        agent: &mut QAgent,
        rnd: Option<&mut Rnd>,
        key: StreamKey,
        progress: f64,
    ) -> Result<(f64, f64)> {
        if buffer.len() < PROBE_TRANSITIONS {
            return Ok((f64::NAN, f64::NAN));
        }
        let mut stream = Stream::new(key);
        match &mut self.selector {
            None => {
                self.sampler
                    .sample(buffer, &mut stream, &mut UniformSelector, &mut self.batch)?
            }
            Some(selector) => {
                // The probe picks as training does: CHER-RND by novelty, EHER by TD error.
                let scorer: &mut dyn PairScorer<E> = match rnd {
                    Some(rnd) => rnd,
                    None => agent,
                };
                sample_ranked(
                    &mut self.sampler,
                    buffer,
                    &mut stream,
                    selector,
                    scorer,
                    progress,
                    &mut self.batch,
                )?;
            }
        }
        let candidates = self.sampler.candidates();
        if candidates.total() == 0 {
            return Ok((f64::NAN, f64::NAN));
        }
        buffer.fill_pairs(self.sampler.transitions(), candidates, &mut self.pairs)?;
        let scores = &mut self.scores[..self.pairs.len()];
        agent.td_errors(&self.pairs, scores)?;
        // Every candidate counts, also those sharing a row with the previous one.
        let score_of = |flat: usize| f64::from(scores[self.pairs.candidate_rows()[flat] as usize]);
        let total = candidates.total();
        let candidate_mean = (0..total).map(score_of).sum::<f64>() / total as f64;
        let (mut chosen_sum, mut chosen_count) = (0f64, 0usize);
        for (transition, choice) in self.sampler.choices().iter().enumerate() {
            if let GoalChoice::AchievedAt(step) = *choice {
                let flat = candidates.pairs(transition).start
                    + (step - candidates.steps(transition).start) as usize;
                chosen_sum += score_of(flat);
                chosen_count += 1;
            }
        }
        Ok((chosen_sum / chosen_count as f64, candidate_mean))
    }
}

/// One seed's training state: envs, agent, replay, relabelling, streams and counters. Build
/// it with [`new`](Self::new), call [`step`](Self::step) until [`is_done`](Self::is_done),
/// [`evaluate`](Self::evaluate) when [`eval_due`](Self::eval_due), then
/// [`into_run`](Self::into_run).
pub struct Trainer<B: BatchEnv> {
    config: TrainerConfig,
    env: B,
    eval_env: B,
    agent: QAgent,
    buffer: ReplayBuffer<B::Element>,
    writer: ReplayWriter<B::Element>,
    sampler: HindsightSampler,
    /// Storage-time relabelling's stored copies (`relabel.when = "episode-end"`); batches
    /// are then drawn from them instead of through `sampler`.
    stored: Option<StorageRelabeller>,
    batch: LearnerBatch<B::Element>,
    relabelling: Relabelling<B::Element>,
    evaluator: Evaluator<B::Element>,
    probe: TdProbe<B::Element>,
    explore: Stream,
    replay_stream: Stream,
    /// Compact rows, network inputs and actions of the current lockstep step.
    states: Vec<B::Element>,
    goals: Vec<B::Element>,
    inputs: Vec<f32>,
    actions: Vec<u32>,
    steps: u64,
    episodes: u64,
    updates: u64,
    /// Env steps not yet paid for with gradient steps.
    pending: u64,
    next_target_copy: u64,
    next_eval: u64,
    td_sum: f64,
    td_count: u64,
    evals: Vec<EvalPoint>,
    /// The online network as of the last evaluation: what a run that diverged keeps.
    evaluated: Mlp,
    started: Instant,
}

/// Checks that a network trained on `train` can act on `eval`: same rows, actions and inputs.
pub fn check_specs_match(train: &EnvSpec, eval: &EnvSpec, config: &DqnConfig) -> Result<()> {
    let lens = |spec: &EnvSpec| spec.encoded_len(config.encoding);
    let differences: Vec<String> = [
        ("state row", train.state_len, eval.state_len),
        ("goal row", train.goal_len, eval.goal_len),
        ("actions", train.num_actions, eval.num_actions),
        ("input width", lens(train).input(), lens(eval).input()),
    ]
    .into_iter()
    .filter(|(_, a, b)| a != b)
    .map(|(what, a, b)| format!("{what} {a} vs {b}"))
    .chain((train.dtype != eval.dtype).then(|| format!("dtype {} vs {}", train.dtype, eval.dtype)))
    .collect();
    if differences.is_empty() {
        return Ok(());
    }
    Err(Error::Message(format!(
        "the evaluation env `{}` (adversary {}) does not fit the training env `{}` (adversary \
         {}): {}; a network trained on one cannot act on the other",
        eval.id,
        eval.adversary,
        train.id,
        train.adversary,
        differences.join(", ")
    )))
}

/// Whether the Q-network's first layer runs sparse on `spec`'s rows under `encoding`
/// ([`SparseInput::resolve`]): the trainer's choice, which `igoal eval` makes the same way.
pub fn sparse_first_layer(spec: &EnvSpec, sparse: SparseInput, encoding: Encoding) -> Result<bool> {
    // The one-hot encoding writes one-hot blocks where it widens the rows (integer rows);
    // CLEVR-Play's float rows are the same either way.
    let one_hot_blocks =
        spec.encoded_len(Encoding::OneHot).input() > spec.encoded_len(Encoding::Raw).input();
    sparse.resolve(encoding, one_hot_blocks)
}

impl<B: BatchEnv> Trainer<B> {
    /// Builds every buffer for training on `env` and evaluating on `eval_env`, and resets
    /// `env` with the seed. Refuses an evaluation env whose rows differ from the training
    /// env's.
    pub fn new(config: TrainerConfig, mut env: B, eval_env: B) -> Result<Self> {
        let dqn = &config.dqn;
        dqn.validate()?;
        config.rnd.validate()?;
        let spec = env.spec().clone();
        check_specs_match(&spec, eval_env.spec(), dqn)?;
        let num_envs = env.num_envs();
        let lens = spec.encoded_len(dqn.encoding);
        let input = QInput {
            lens,
            sparse: sparse_first_layer(&spec, dqn.sparse_input, dqn.encoding)?,
        };
        let mut agent = QAgent::new(dqn, input, spec.num_actions, num_envs, config.seed)?;
        let buffer = ReplayBuffer::for_env(
            &env,
            &ReplayConfig {
                capacity: dqn.buffer_size,
                terminal: dqn.terminal,
                ..ReplayConfig::default()
            },
        )?;
        // Storage-time relabelling chooses the copies of a chunk of new transitions at a
        // time, with a selector of that size.
        let (stored, select_batch) = match dqn.relabel.when {
            RelabelTiming::Sample => (None, dqn.batch_size),
            RelabelTiming::EpisodeEnd => {
                let stored = StorageRelabeller::for_lockstep(
                    dqn.relabel,
                    dqn.buffer_size,
                    &buffer,
                    num_envs,
                    dqn.batch_size,
                )?;
                let chunk = stored.chunk();
                (Some(stored), chunk)
            }
        };
        let scored = dqn.batch_size.max(PROBE_TRANSITIONS).max(select_batch);
        agent.reserve_pair_scoring(scored, scored * buffer.max_episode_len());
        let seed = config.seed;
        env.reset(seed);
        Ok(Trainer {
            writer: ReplayWriter::for_env(&env),
            sampler: HindsightSampler::new(dqn.relabel, dqn.batch_size)?,
            batch: LearnerBatch::new(&buffer, dqn.encoding, dqn.batch_size)?,
            relabelling: Relabelling::new(&config, &buffer, select_batch)?,
            stored,
            probe: TdProbe::new(&config, &buffer)?,
            evaluator: Evaluator::new(&eval_env, dqn.encoding),
            explore: Stream::new(StreamKey::new(&[seed, EXPLORE_TAG])),
            replay_stream: Stream::new(StreamKey::new(&[seed, REPLAY_TAG])),
            states: vec![B::Element::default(); num_envs * spec.state_len],
            goals: vec![B::Element::default(); num_envs * spec.goal_len],
            inputs: vec![0f32; num_envs * lens.input()],
            actions: vec![0u32; num_envs],
            steps: 0,
            episodes: 0,
            updates: 0,
            pending: 0,
            next_target_copy: dqn.target_update_interval,
            next_eval: config.eval.interval,
            td_sum: 0.0,
            td_count: 0,
            evals: Vec::new(),
            evaluated: agent.online.clone(),
            started: Instant::now(),
            agent,
            buffer,
            env,
            eval_env,
            config,
        })
    }

    /// One lockstep step of every training env, then the gradient steps it is owed and the
    /// target update. Returns the env steps taken (the batch size).
    ///
    /// The phases a population driver interleaves over many trainers
    /// ([`act_inputs`](Self::act_inputs), [`finish_step`](Self::finish_step),
    /// [`sample_update`](Self::sample_update), [`finish_update`](Self::finish_update),
    /// [`target_copy_due`](Self::target_copy_due)), composed with this trainer's own
    /// faer agent in the one order of stream draws.
    pub fn step(&mut self) -> Result<u64> {
        let num_envs = self.env.num_envs();
        self.act_inputs();
        let mut actions = std::mem::take(&mut self.actions);
        self.agent.act_greedy(&self.inputs, num_envs, &mut actions);
        let owed = self.explore_and_step(actions)?;
        for _ in 0..owed {
            self.update()?;
        }
        if self.target_copy_due() {
            self.agent.target.copy_from(&self.agent.online)?;
        }
        Ok(num_envs as u64)
    }

    /// The first phase of a step: writes the training envs' current rows and encodes them;
    /// returns the network inputs (`num_envs` rows of the encoded input width) to act on.
    pub fn act_inputs(&mut self) -> &[f32] {
        let env = &mut self.env;
        env.write_states(&mut self.states);
        env.write_goals(&mut self.goals);
        env.codec().encode(
            &self.states,
            &self.goals,
            self.config.dqn.encoding,
            &mut self.inputs,
        );
        &self.inputs
    }

    /// The second phase: with the greedy actions for [`act_inputs`](Self::act_inputs)'
    /// rows (one per env), explores epsilon-greedily, steps the envs, stores the
    /// transitions and counts; returns the gradient steps now owed, to be run as
    /// [`sample_update`](Self::sample_update), a learner's update on its batch, then
    /// [`finish_update`](Self::finish_update), each in turn.
    pub fn finish_step(&mut self, greedy: &[u32]) -> Result<u64> {
        if greedy.len() != self.actions.len() {
            return Err(Error::parameter(
                "population",
                format!(
                    "{} greedy actions for {} training envs",
                    greedy.len(),
                    self.actions.len()
                ),
            ));
        }
        let mut actions = std::mem::take(&mut self.actions);
        actions.copy_from_slice(greedy);
        self.explore_and_step(actions)
    }

    /// [`finish_step`](Self::finish_step) on `actions`, the greedy ones (taken back as
    /// the trainer's action buffer).
    fn explore_and_step(&mut self, mut actions: Vec<u32>) -> Result<u64> {
        // Before this step's env steps: where storage-time copies are ranked.
        let progress = self.progress();
        let config = &self.config.dqn;
        let env = &mut self.env;
        let num_envs = env.num_envs();
        let num_actions = env.spec().num_actions;
        let epsilon = config.epsilon_after(self.episodes, self.steps, num_envs);
        for action in actions.iter_mut() {
            if self.explore.next_f32() < epsilon {
                *action = self.explore.below(num_actions as u64) as u32;
            }
        }
        self.actions = actions;
        env.step(&self.actions)?;
        let first_new = self.buffer.next_episode_id();
        self.writer.push_env_step(
            &mut self.buffer,
            env,
            &self.states,
            &self.goals,
            &self.actions,
        )?;
        if let Some(stored) = &mut self.stored {
            self.relabelling.store(
                stored,
                &mut self.buffer,
                first_new,
                &mut self.replay_stream,
                &mut self.agent,
                progress,
            )?;
        }
        self.episodes += env
            .terminated()
            .iter()
            .zip(env.truncated())
            .filter(|(term, trunc)| **term || **trunc)
            .count() as u64;
        self.steps += num_envs as u64;

        // Learn: `gradient_steps` updates per `train_freq` env steps once learning starts.
        let config = &self.config.dqn;
        let (train_freq, gradient_steps) = (config.train_freq, config.gradient_steps);
        let stored = match &self.stored {
            Some(stored) => stored.len(),
            None => self.buffer.len(),
        };
        let mut owed = 0;
        if self.steps >= config.learning_starts && stored >= config.batch_size {
            self.pending += num_envs as u64;
            while self.pending >= train_freq {
                self.pending -= train_freq;
                owed += u64::from(gradient_steps);
            }
        }
        Ok(owed)
    }

    /// The last phase of a step: whether the hard target copy is due now (once per due
    /// step; the schedule moves on). A Polyak target follows each update instead.
    pub fn target_copy_due(&mut self) -> bool {
        let config = &self.config.dqn;
        let due = config.target_update == TargetUpdate::Hard && self.steps >= self.next_target_copy;
        if due {
            self.next_target_copy += config.target_update_interval;
        }
        due
    }

    /// One gradient step: sample with the run's relabelling, update, follow with the target.
    fn update(&mut self) -> Result<()> {
        self.sample_update()?;
        let td = self
            .agent
            .update(&self.config.dqn, &self.batch, self.steps)?;
        self.finish_update(td)?;
        if self.config.dqn.target_update == TargetUpdate::Polyak {
            self.agent
                .target
                .polyak(&self.agent.online, self.config.dqn.tau)?;
        }
        Ok(())
    }

    /// Samples the batch of one owed gradient step with the run's relabelling (EHER's reads
    /// the agent's TD errors: a population driver uses
    /// [`prepare_update`](Self::prepare_update) instead).
    pub fn sample_update(&mut self) -> Result<&LearnerBatch<B::Element>> {
        let progress = self.progress();
        match &mut self.stored {
            Some(stored) => {
                stored.sample(&self.buffer, &mut self.replay_stream, &mut self.batch)?
            }
            None => self.relabelling.sample(
                &mut self.sampler,
                &self.buffer,
                &mut self.replay_stream,
                &mut self.agent,
                progress,
                &mut self.batch,
            )?,
        }
        Ok(&self.batch)
    }

    /// EHER's sampling in two phases, for a learner that scores candidate pairs elsewhere
    /// (the population's `JaxPopulation::score_pairs`, many members' in one call): where
    /// the run's relabelling ranks by the agent's TD errors at sampling time, draws the
    /// next owed batch's transitions, candidates and picks and returns the pairs to score
    /// (perhaps none), to be handed back scored to
    /// [`finish_prepared_update`](Self::finish_prepared_update). `None` for every other
    /// relabelling: [`sample_update`](Self::sample_update) samples its batches as they are.
    /// The stream draws, choices and pick counts are those of `sample_update` with a
    /// scorer of the same scores.
    pub fn prepare_update(&mut self) -> Result<Option<&PairBatch<B::Element>>> {
        let progress = self.progress();
        match (&mut self.relabelling, &self.stored) {
            (Relabelling::TdRanked(selector), None) => {
                self.sampler
                    .sample_transitions(&self.buffer, &mut self.replay_stream)?;
                let pairs = selector.prepare(
                    &self.buffer,
                    self.sampler.transitions(),
                    self.sampler.candidates(),
                    &mut self.replay_stream,
                    progress,
                )?;
                Ok(Some(pairs))
            }
            _ => Ok(None),
        }
    }

    /// Whether this trainer's batches need the agent's scores of candidate pairs as they
    /// are sampled (EHER relabelling at sampling time): a population driver then samples
    /// them through [`prepare_update`](Self::prepare_update), one gradient step at a time.
    pub fn scores_at_sampling(&self) -> bool {
        matches!(self.relabelling, Relabelling::TdRanked(_)) && self.stored.is_none()
    }

    /// The pairs of the last [`prepare_update`](Self::prepare_update) (`None` where
    /// batches need no scores).
    pub fn prepared_pairs(&self) -> Option<&PairBatch<B::Element>> {
        match &self.relabelling {
            Relabelling::TdRanked(selector) if self.stored.is_none() => {
                Some(selector.last_scored().0)
            }
            _ => None,
        }
    }

    /// The second phase of [`prepare_update`](Self::prepare_update): with the scores of
    /// its pairs (one each, by the agent's networks as they are now), picks the goals and
    /// fills the batch, as [`sample_update`](Self::sample_update) would have.
    pub fn finish_prepared_update(&mut self, scores: &[f32]) -> Result<&LearnerBatch<B::Element>> {
        let progress = self.progress();
        let Relabelling::TdRanked(selector) = &mut self.relabelling else {
            return Err(Error::Message(
                "finish_prepared_update without an EHER batch prepared (prepare_update \
                 returned None)"
                    .into(),
            ));
        };
        selector.set_scores(scores)?;
        let mut context = SelectContext {
            progress,
            scorer: None,
        };
        self.sampler.finish(
            &self.buffer,
            &mut self.replay_stream,
            selector,
            &mut context,
            &mut self.batch,
        )?;
        Ok(&self.batch)
    }

    /// After a learner's update on [`sample_update`](Self::sample_update)'s batch, with
    /// its mean absolute TD error: CHER-RND's predictor trains on the batch, and the TD
    /// sums and gradient steps count it. (A Polyak target is the learner's to follow.)
    pub fn finish_update(&mut self, td: f32) -> Result<()> {
        self.observe_update()?;
        self.count_update(td);
        Ok(())
    }

    /// [`finish_update`](Self::finish_update)'s first half, which needs no TD error:
    /// CHER-RND's predictor trains on the batch (before the next batch is sampled). A
    /// driver that runs several sampled batches' updates in one call observes each as it is
    /// sampled and counts them after.
    pub fn observe_update(&mut self) -> Result<()> {
        self.relabelling.observe(&self.batch)
    }

    /// [`finish_update`](Self::finish_update)'s second half: the update's TD error joins
    /// the sums of the next evaluation, and the gradient step counts.
    pub fn count_update(&mut self, td: f32) {
        self.td_sum += td as f64;
        self.td_count += 1;
        self.updates += 1;
    }

    /// The batch of the last [`sample_update`](Self::sample_update).
    pub fn batch(&self) -> &LearnerBatch<B::Element> {
        &self.batch
    }

    /// The agent, for a learner that trains it elsewhere to write its state back into
    /// (the population driver, before anything on the host reads it).
    pub fn agent_mut(&mut self) -> &mut QAgent {
        &mut self.agent
    }

    /// Env steps done over env steps planned.
    pub fn progress(&self) -> f64 {
        self.steps as f64 / self.config.steps.max(1) as f64
    }

    /// Whether the planned env steps are done.
    pub fn is_done(&self) -> bool {
        self.steps >= self.config.steps
    }

    /// Whether an evaluation is due: every `eval.interval` env steps, and once more at the
    /// last step if that fell between two (so the final evaluation is the final network's).
    /// Never with `eval.interval = 0`. The extra evaluation comes after the last training
    /// step and draws from no training stream, so it changes nothing that came before.
    pub fn eval_due(&self) -> bool {
        let interval_due = self.steps >= self.next_eval;
        let last_due = self.is_done()
            && self
                .evals
                .last()
                .is_none_or(|point| point.step < self.steps);
        self.config.eval.interval > 0 && (interval_due || last_due)
    }

    /// Plays the fixed test episodes greedily and measures the TD errors (see
    /// [`EvalPoint`]); the point is kept in [`evals`](Self::evals) and returned.
    pub fn evaluate(&mut self) -> Result<EvalPoint> {
        let mean_td = if self.td_count > 0 {
            self.td_sum / self.td_count as f64
        } else {
            f64::NAN
        };
        let mut point = self.evaluator.run(
            &mut self.eval_env,
            &self.agent.online,
            &mut self.agent.act_workspace,
            self.config.eval.seed,
            self.steps,
            mean_td,
        )?;
        let key = StreamKey::new(&[self.config.seed, PROBE_TAG, self.evals.len() as u64]);
        let progress = self.progress();
        let rnd = match &mut self.relabelling {
            Relabelling::NoveltyRanked(_, rnd) => Some(&mut **rnd),
            _ => None,
        };
        let learning = self.updates > 0;
        if learning {
            let (chosen, candidates) =
                self.probe
                    .measure(&self.buffer, &mut self.agent, rnd, key, progress)?;
            point.chosen_td_error = chosen;
            point.candidate_td_error = candidates;
        }
        point.ranked_fraction = match self.relabelling.take_stats() {
            Some(stats) => stats.ranked_fraction(),
            None => 0.0,
        };
        self.td_sum = 0.0;
        self.td_count = 0;
        self.next_eval += self.config.eval.interval;
        self.evals.push(point);
        self.evaluated.copy_from(&self.agent.online)?;
        Ok(point)
    }

    pub fn config(&self) -> &TrainerConfig {
        &self.config
    }

    /// Env steps trained so far.
    pub fn env_steps(&self) -> u64 {
        self.steps
    }

    pub fn gradient_steps(&self) -> u64 {
        self.updates
    }

    pub fn evals(&self) -> &[EvalPoint] {
        &self.evals
    }

    pub fn agent(&self) -> &QAgent {
        &self.agent
    }

    /// The training envs.
    pub fn env(&self) -> &B {
        &self.env
    }

    /// The training envs (to install an adversary policy between steps).
    pub fn env_mut(&mut self) -> &mut B {
        &mut self.env
    }

    pub fn replay(&self) -> &ReplayBuffer<B::Element> {
        &self.buffer
    }

    /// The run so far: evaluations, the online network (or, if training made its weights
    /// non-finite, the network of the last evaluation), counters and time.
    pub fn into_run(self) -> SeedRun {
        let network = match self.agent.online.first_non_finite() {
            None => self.agent.online,
            Some(_) => self.evaluated,
        };
        SeedRun {
            seed: self.config.seed,
            evals: self.evals,
            network,
            env_steps: self.steps,
            episodes: self.episodes,
            gradient_steps: self.updates,
            seconds: self.started.elapsed().as_secs_f64(),
            snapshots: Vec::new(),
            error: None,
        }
    }
}
