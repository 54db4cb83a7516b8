//! The batch env engine: many envs of one kind stepped in lockstep over structure-of-arrays
//! columns.
//!
//! An env type owns one column per state variable (digits, cursors, step counters, ...) with
//! one entry per env of the batch, and its `step` is a branch-free kernel over index ranges of
//! those columns, split over threads by [`parallel::for_each_chunk`]. Every env declares
//! its [`EnvSpec`] (row sizes, dtypes, actions, step limit) at construction, before anything
//! runs, and allocates all its buffers then: `step` allocates nothing.
//!
//! What a learner sees:
//! - after [`BatchEnv::step`], [`BatchEnv::rewards`], [`BatchEnv::terminated`] and
//!   [`BatchEnv::truncated`] (kept separate: bootstrap through truncation, not termination);
//! - a done env has already been reset inside `step` (auto-reset); the state it finished in
//!   stays readable in [`BatchEnv::final_states`] until the next step;
//! - compact rows of the current states and goals ([`BatchEnv::write_states`],
//!   [`BatchEnv::write_goals`]): small integers or floats, what a replay buffer stores;
//! - a [`RowCodec`] that turns compact rows into network inputs, extracts achieved goals
//!   from states and computes goal rewards for whole batches (hindsight relabelling).
//!
//! Randomness: every env draws from streams keyed by `(seed, env id, episode)` (see
//! [`crate::rng`]), so a run is a pure function of its seed whatever the thread count.
//!
//! ```
//! use igoal::env::{registry, BatchEnv};
//! let mut env = registry::make_digit_flip(&"digitflip:4,2".parse().unwrap(), 8, &Default::default()).unwrap();
//! env.reset(7);
//! let actions = vec![0u32; 8];
//! env.step(&actions).unwrap();
//! assert_eq!(env.rewards().len(), 8);
//! ```

pub mod adversary;
pub mod bit_flip;
#[cfg(feature = "python")]
pub mod clevr_language;
#[cfg(feature = "python")]
pub mod clevr_play;
pub mod digit_flip;
pub mod encode;
#[cfg(feature = "python")]
pub mod language;
pub mod parallel;
pub mod registry;

use std::fmt::Debug;

pub use adversary::{
    Adversary, AdversaryKind, AdversaryPolicy, AntiGoal, IgoalMode, MirroredBatch,
};
pub use bit_flip::{BitFlip, BitFlipConfig};
#[cfg(feature = "python")]
pub use clevr_language::{ClevrLanguage, ClevrLanguageConfig};
#[cfg(feature = "python")]
pub use clevr_play::{ClevrPlay, ClevrPlayConfig};
pub use digit_flip::{DigitFlip, DigitFlipConfig};
pub use encode::{Encoding, InputColumn, InputLayout};

use crate::error::Result;

/// The element type of compact state and goal rows: `u8` for the discrete envs, `f32` for
/// physics envs.
pub trait RowElement:
    Copy + Default + Send + Sync + PartialEq + Debug + crate::checkpoint::Plain + 'static
{
    /// The dtype's name as numpy spells it.
    const DTYPE: &'static str;

    /// The element as an input value (a raw encoding's).
    fn value(self) -> f32;

    /// The element as a one-hot index (a discrete value's; truncated for a float).
    fn index(self) -> usize;
}

impl RowElement for u8 {
    const DTYPE: &'static str = "uint8";

    fn value(self) -> f32 {
        f32::from(self)
    }

    fn index(self) -> usize {
        usize::from(self)
    }
}

impl RowElement for f32 {
    const DTYPE: &'static str = "float32";

    fn value(self) -> f32 {
        self
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Lengths of a network input produced by one [`Encoding`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct EncodedLen {
    pub observation: usize,
    pub goal: usize,
}

impl EncodedLen {
    /// Width of the concatenated `[observation | goal]` input row.
    pub fn input(&self) -> usize {
        self.observation + self.goal
    }
}

/// What an env declares about itself before it runs.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EnvSpec {
    /// Registry id, e.g. `digitflip:9,4`.
    pub id: String,
    /// Elements in one compact state row.
    pub state_len: usize,
    /// Elements in one compact goal row.
    pub goal_len: usize,
    /// Dtype of state and goal rows (`uint8` or `float32`).
    pub dtype: &'static str,
    /// Number of discrete actions.
    pub num_actions: usize,
    /// Agent steps after which an episode is truncated.
    pub max_steps: u32,
    /// Input sizes under the one-hot encoding.
    pub one_hot: EncodedLen,
    /// Input sizes under the raw encoding.
    pub raw: EncodedLen,
    /// Which adversary acts after the agent.
    pub adversary: AdversaryKind,
    /// Per-element inclusive bounds `(low, high)` of a compact state row (`state_len`
    /// pairs), infinite where a value is unbounded: what an observation space declares (the
    /// Python door's gymnasium spaces read them). Not in `igoal envs --json`.
    #[serde(skip)]
    pub state_bounds: Vec<(f32, f32)>,
    /// The same for a goal row (`goal_len` pairs).
    #[serde(skip)]
    pub goal_bounds: Vec<(f32, f32)>,
}

impl EnvSpec {
    pub fn encoded_len(&self, encoding: Encoding) -> EncodedLen {
        match encoding {
            Encoding::OneHot => self.one_hot,
            Encoding::Raw => self.raw,
        }
    }
}

/// Batched, pure functions over compact rows: what relabelling and learners need, without
/// access to the env's mutable state. Cheap to clone.
pub trait RowCodec<E: RowElement>: Send + Sync {
    fn state_len(&self) -> usize;
    fn goal_len(&self) -> usize;
    fn encoded_len(&self, encoding: Encoding) -> EncodedLen;

    /// Writes one `[observation | goal]` row of `encoded_len(encoding).input()` floats per
    /// (state, goal) pair. `states` holds whole state rows, `goals` whole goal rows, as many
    /// of each; `out` exactly that many input rows.
    fn encode(&self, states: &[E], goals: &[E], encoding: Encoding, out: &mut [f32]);

    /// Where [`encode`](Self::encode) puts each element of a row under `encoding`, for a
    /// codec whose encoding is element by element (`None`, the default, for one that is
    /// not: CLEVR-Play's language goals become one triple's one-hot).
    fn input_layout(&self, _encoding: Encoding) -> Option<InputLayout> {
        None
    }

    /// Writes the goal each state achieves (one goal row per state row).
    fn achieved_goals(&self, states: &[E], out: &mut [E]);

    /// The env's reward for reaching `achieved` when `desired` was the goal, one per row:
    /// 0 on success, -1 otherwise for every env here.
    fn compute_reward(&self, achieved: &[E], desired: &[E], out: &mut [f32]);

    /// What is wrong with a state row that no env of this codec can be in (a digit past
    /// `r`, a cursor past `n`), for checks of rows read back from a checkpoint before
    /// anything indexes with them; `None` for a possible row. The default accepts every
    /// row (codecs whose [`encode`](Self::encode) takes any value).
    fn state_row_problem(&self, _row: &[E]) -> Option<String> {
        None
    }

    /// [`state_row_problem`](Self::state_row_problem) for a goal row.
    fn goal_row_problem(&self, _row: &[E]) -> Option<String> {
        None
    }
}

/// What every env records per env and step, whatever its dynamics: the last step's
/// rewards and flags, the episode's step counter, the episode number and the final states
/// of the envs that just finished. Envs own one and expose it through
/// [`BatchEnv::record`]; the accessors of the trait read it.
#[derive(Clone, Debug)]
pub struct StepRecord<E> {
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// Agent steps taken in the current episode.
    pub steps: Vec<u32>,
    /// Episodes started so far.
    pub episode: Vec<u32>,
    /// `state_len` elements per env.
    pub final_states: Vec<E>,
    state_len: usize,
}

impl<E: RowElement> StepRecord<E> {
    pub fn new(num_envs: usize, state_len: usize) -> Self {
        StepRecord {
            reward: vec![0.0; num_envs],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            steps: vec![0; num_envs],
            episode: vec![0; num_envs],
            final_states: vec![E::default(); num_envs * state_len],
            state_len,
        }
    }

    /// Mutable slices of every column, for a kernel.
    pub fn slices(&mut self) -> StepSlices<'_, E> {
        StepSlices {
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            steps: &mut self.steps,
            episode: &mut self.episode,
            final_states: &mut self.final_states,
            state_len: self.state_len,
        }
    }
}

/// [`StepRecord`]'s columns over a range of envs; splits like the env's own columns.
pub struct StepSlices<'a, E> {
    pub reward: &'a mut [f32],
    pub terminated: &'a mut [bool],
    pub truncated: &'a mut [bool],
    pub steps: &'a mut [u32],
    pub episode: &'a mut [u32],
    pub final_states: &'a mut [E],
    pub state_len: usize,
}

impl<E: Send> parallel::SplitColumns for StepSlices<'_, E> {
    fn num_envs(&self) -> usize {
        self.reward.len()
    }

    fn split_at(self, mid: usize) -> (Self, Self) {
        let (reward_l, reward_r) = self.reward.split_at_mut(mid);
        let (terminated_l, terminated_r) = self.terminated.split_at_mut(mid);
        let (truncated_l, truncated_r) = self.truncated.split_at_mut(mid);
        let (steps_l, steps_r) = self.steps.split_at_mut(mid);
        let (episode_l, episode_r) = self.episode.split_at_mut(mid);
        let (final_l, final_r) = self.final_states.split_at_mut(mid * self.state_len);
        let state_len = self.state_len;
        (
            StepSlices {
                reward: reward_l,
                terminated: terminated_l,
                truncated: truncated_l,
                steps: steps_l,
                episode: episode_l,
                final_states: final_l,
                state_len,
            },
            StepSlices {
                reward: reward_r,
                terminated: terminated_r,
                truncated: truncated_r,
                steps: steps_r,
                episode: episode_r,
                final_states: final_r,
                state_len,
            },
        )
    }
}

/// A batch of envs of one kind.
pub trait BatchEnv: Send {
    type Element: RowElement;
    type Codec: RowCodec<Self::Element> + Clone + 'static;

    fn spec(&self) -> &EnvSpec;
    fn num_envs(&self) -> usize;
    fn codec(&self) -> &Self::Codec;

    /// Starts episode 0 of every env from `seed`.
    fn reset(&mut self, seed: u64);

    /// Steps every env once with one action each; done envs are reset before returning.
    fn step(&mut self, actions: &[u32]) -> Result<()>;

    /// The per-env record of the last step.
    fn record(&self) -> &StepRecord<Self::Element>;

    /// Rewards of the last step.
    fn rewards(&self) -> &[f32] {
        &self.record().reward
    }
    /// Whether the last step reached the goal.
    fn terminated(&self) -> &[bool] {
        &self.record().terminated
    }
    /// Whether the last step hit the step limit without reaching the goal.
    fn truncated(&self) -> &[bool] {
        &self.record().truncated
    }
    /// Agent steps taken in the current episode, per env (0 right after a reset).
    fn episode_steps(&self) -> &[u32] {
        &self.record().steps
    }
    /// Episodes started so far, per env (0 during the first).
    fn episodes(&self) -> &[u32] {
        &self.record().episode
    }

    /// Writes the compact state row of every env (after auto-reset).
    fn write_states(&self, out: &mut [Self::Element]);
    /// Writes the goal row of every env (after auto-reset).
    fn write_goals(&self, out: &mut [Self::Element]);
    /// The state rows in which the envs that were done after the last step finished; rows of
    /// other envs are stale.
    fn final_states(&self) -> &[Self::Element] {
        &self.record().final_states
    }

    /// Installs the policy through which a `policy` or `pool` adversary acts. Envs whose
    /// adversary kind is not `policy` refuse it.
    fn set_adversary_policy(
        &mut self,
        policy: Box<dyn AdversaryPolicy<Self::Element>>,
    ) -> Result<()>;

    /// Saves every state column (and an installed adversary policy's state) into a
    /// checkpoint, mid-episode as the envs are, so that [`restore_state`](Self::restore_state)
    /// on a batch built from the same id, options and size continues bit for bit. The
    /// default refuses: an env type that cannot be restored exactly says so.
    fn save_state(&self, _out: &mut crate::checkpoint::Encoder) -> Result<()> {
        Err(crate::error::Error::Message(format!(
            "{} cannot save its state for a checkpoint; train it without checkpoints \
             (checkpoint_interval = 0)",
            self.spec().id
        )))
    }

    /// Restores what [`save_state`](Self::save_state) saved.
    fn restore_state(&mut self, _input: &mut crate::checkpoint::Decoder) -> Result<()> {
        Err(crate::error::Error::Message(format!(
            "{} cannot restore its state from a checkpoint",
            self.spec().id
        )))
    }
}

/// Saves a [`StepRecord`]'s columns (for an env's [`BatchEnv::save_state`]).
pub(crate) fn save_record<E: RowElement>(
    record: &StepRecord<E>,
    out: &mut crate::checkpoint::Encoder,
) {
    out.section("step record");
    out.slice(&record.reward);
    out.slice(&record.terminated);
    out.slice(&record.truncated);
    out.slice(&record.steps);
    out.slice(&record.episode);
    out.slice(&record.final_states);
}

/// Restores what [`save_record`] saved, checking the counters before a step uses them:
/// each env's episode steps below `max_steps` (an episode at the limit has been reset) and
/// its episode counter below `u32::MAX` (the next reset must not overflow it).
pub(crate) fn restore_record<E: RowElement>(
    record: &mut StepRecord<E>,
    input: &mut crate::checkpoint::Decoder,
    max_steps: u32,
) -> Result<()> {
    input.section("step record")?;
    input.fill("rewards", &mut record.reward)?;
    input.fill("terminated flags", &mut record.terminated)?;
    input.fill("truncated flags", &mut record.truncated)?;
    input.fill("episode steps", &mut record.steps)?;
    input.fill("episode counters", &mut record.episode)?;
    input.fill("final states", &mut record.final_states)?;
    if let Some(env) = record.steps.iter().position(|&steps| steps >= max_steps) {
        return Err(crate::error::Error::Message(format!(
            "env {env} is at step {} of an episode, at or past the step limit {max_steps}",
            record.steps[env]
        )));
    }
    if let Some(env) = record
        .episode
        .iter()
        .position(|&episode| episode == u32::MAX)
    {
        return Err(crate::error::Error::Message(format!(
            "env {env}'s episode counter is {}, the largest it can hold",
            u32::MAX
        )));
    }
    Ok(())
}

/// Checks one batch of actions before anything is stepped: every action (of the envs where
/// `active` is true, when given) must be below `num_actions`. The check is one vectorised
/// maximum over the batch (a few hundred nanoseconds for 4096 envs on one core); the first
/// bad env is searched for only on failure and named in the [`Error::Action`], with
/// `env_id()` naming the env and where the actions came from.
///
/// [`Error::Action`]: crate::error::Error::Action
pub(crate) fn check_actions(
    actions: &[u32],
    num_actions: usize,
    active: Option<&[bool]>,
    env_id: impl FnOnce() -> String,
) -> Result<()> {
    let limit = u32::try_from(num_actions).expect("action counts fit u32");
    let counted = |env: usize| active.is_none_or(|active| active[env]);
    let largest = match active {
        None => actions
            .iter()
            .fold(0, |largest, &action| largest.max(action)),
        // `action & -active` keeps the action of an active env and zeroes the others.
        Some(active) => actions
            .iter()
            .zip(active)
            .fold(0, |largest, (&action, &on)| {
                largest.max(action & (on as u32).wrapping_neg())
            }),
    };
    if largest < limit {
        return Ok(());
    }
    let env = (0..actions.len())
        .find(|&env| actions[env] >= limit && counted(env))
        .unwrap_or(0);
    Err(crate::error::Error::Action {
        env,
        action: actions[env],
        env_id: env_id(),
        num_actions,
    })
}

/// [`check_actions`] for a batch of `num_envs` envs of `spec`: one action per env, each below
/// `spec.num_actions`; an error names the env id and `what` the actions are.
pub(crate) fn check_batch_actions(
    spec: &EnvSpec,
    num_envs: usize,
    actions: &[u32],
    what: &str,
    active: Option<&[bool]>,
) -> Result<()> {
    crate::error::Error::check_len(what, num_envs, actions.len())?;
    check_actions(actions, spec.num_actions, active, || {
        format!("{} ({what})", spec.id)
    })
}
