//! The batch env engine: many envs of one kind stepped in lockstep over structure-of-arrays
//! columns.
//!
//! An env type owns one column per state variable (digits, cursors, step counters, ...) with
//! one entry per env of the batch, and its `step` is a branch-free kernel over index ranges of
//! those columns, split over rayon workers by [`parallel::for_each_chunk`]. Every env declares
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
//! let mut env = registry::make_digit_flip("digitflip:4,2", 8, &Default::default()).unwrap();
//! env.reset(7);
//! let actions = vec![0u32; 8];
//! env.step(&actions).unwrap();
//! assert_eq!(env.rewards().len(), 8);
//! ```

pub mod adversary;
pub mod bit_flip;
pub mod clevr_play;
pub mod digit_flip;
pub mod encode;
pub mod parallel;
pub mod registry;

use std::fmt::Debug;

pub use adversary::{AdversaryKind, AdversaryPolicy, AntiGoal, MirroredBatch};
pub use bit_flip::{BitFlip, BitFlipConfig};
pub use clevr_play::{ClevrPlay, ClevrPlayConfig};
pub use digit_flip::{DigitFlip, DigitFlipConfig};
pub use encode::Encoding;

use crate::error::Result;

/// The element type of compact state and goal rows: `u8` for the discrete envs, `f32` for
/// physics envs.
pub trait RowElement: Copy + Default + Send + Sync + PartialEq + Debug + 'static {
    /// The dtype's name as numpy spells it.
    const DTYPE: &'static str;
}

impl RowElement for u8 {
    const DTYPE: &'static str = "uint8";
}

impl RowElement for f32 {
    const DTYPE: &'static str = "float32";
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

    /// Writes the goal each state achieves (one goal row per state row).
    fn achieved_goals(&self, states: &[E], out: &mut [E]);

    /// The env's reward for reaching `achieved` when `desired` was the goal, one per row:
    /// 0 on success, -1 otherwise for every env here.
    fn compute_reward(&self, achieved: &[E], desired: &[E], out: &mut [f32]);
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

    /// Rewards of the last step.
    fn rewards(&self) -> &[f32];
    /// Whether the last step reached the goal.
    fn terminated(&self) -> &[bool];
    /// Whether the last step hit the step limit without reaching the goal.
    fn truncated(&self) -> &[bool];
    /// Agent steps taken in the current episode, per env (0 right after a reset).
    fn episode_steps(&self) -> &[u32];
    /// Episodes started so far, per env (0 during the first).
    fn episodes(&self) -> &[u32];

    /// Writes the compact state row of every env (after auto-reset).
    fn write_states(&self, out: &mut [Self::Element]);
    /// Writes the goal row of every env (after auto-reset).
    fn write_goals(&self, out: &mut [Self::Element]);
    /// The state rows in which the envs that were done after the last step finished; rows of
    /// other envs are stale.
    fn final_states(&self) -> &[Self::Element];

    /// Installs the policy through which a `policy` or `pool` adversary acts. Envs whose
    /// adversary kind is not `policy` refuse it.
    fn set_adversary_policy(
        &mut self,
        policy: Box<dyn AdversaryPolicy<Self::Element>>,
    ) -> Result<()>;
}
