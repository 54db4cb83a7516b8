//! The replay buffer: an episode-indexed structure-of-arrays ring of compact rows, with
//! hindsight goal relabelling as a pluggable strategy.
//!
//! What is stored (see [`ReplayBuffer`]): per transition its state row `s_t` (compact `u8` or
//! `f32` elements, never one-hot floats), its action and the ring slot of its episode; per
//! episode its goal row, its final state row `s_T` (the env's `final_states()` row), its
//! length `T`, where it starts and whether it ended by success. Episodes enter whole, when they
//! end, through a [`ReplayWriter`] that stages the `N` lockstep envs' ongoing episodes; when
//! the ring is full the oldest whole episodes are evicted.
//!
//! How a learner batch is made, in four steps that [`HindsightSampler::sample`] runs in order
//! (each step is public, so a new algorithm can replace one):
//!
//! 1. [`ReplayBuffer::sample_transitions`]: `(episode, t)` pairs uniform over the stored
//!    transitions.
//! 2. [`ReplayBuffer::candidates`]: with probability `k / (k + 1)` a transition is chosen for
//!    relabelling and gets its strategy's candidate steps (`future`: `t+1..=T`, `final`: `T`,
//!    `episode`: `1..=T`), as flat arrays ([`CandidateBatch`]); the others get none.
//! 3. A [`GoalSelector`] picks one candidate per relabelled transition (or keeps the original
//!    goal). HER is [`UniformSelector`]; EHER and CHER-RND are [`RankedSelector`] (the
//!    paper's Algorithm 1), which scores the candidates of the batch's transitions that have
//!    a ranked pick in one batch ([`ReplayBuffer::fill_pairs`] into a [`PairBatch`], scored
//!    by a [`PairScorer`]).
//! 4. [`ReplayBuffer::fill_batch`]: encodes `[s_t | g]` and `[s_{t+1} | g]`, and recomputes
//!    the rewards under the chosen goals in one batched `compute_reward` call; `terminated`
//!    is `reward == 0`. Truncation is never terminal: learners bootstrap through it.
//!
//! With storage-time relabelling (`when = "episode-end"`, [`StorageRelabeller`]) steps 2 and
//! 3 run once, when an episode ends, for every one of its transitions ([`CopySelector`]),
//! and a batch is drawn uniformly from the stored copies into the same step 4.
//!
//! Nothing allocates after construction: the buffer, the writer's staging, the sampler's
//! index arrays and the [`LearnerBatch`] are all sized up front, and every call that would
//! exceed a size is an error instead.
//!
//! Invariant: `replay` knows nothing of networks or algorithms; it reads env rows through
//! [`RowCodec`](crate::env::RowCodec) only.
//!
//! ```
//! use igoal::env::{BatchEnv, Encoding, registry};
//! use igoal::replay::{
//!     HindsightSampler, LearnerBatch, RelabelConfig, ReplayBuffer, ReplayConfig, ReplayWriter,
//!     UniformSelector,
//! };
//! use igoal::rng::{Stream, StreamKey};
//!
//! let mut env = registry::make_digit_flip(&"digitflip:4,2".parse().unwrap(), 8, &Default::default()).unwrap();
//! env.reset(7);
//! let config = ReplayConfig { capacity: 10_000, ..Default::default() };
//! let mut buffer = ReplayBuffer::for_env(&env, &config).unwrap();
//! let mut writer = ReplayWriter::for_env(&env);
//! let (mut states, mut goals) = (vec![0u8; 8 * 6], vec![0u8; 8 * 4]);
//! let mut actions = vec![0u32; 8];
//! let mut stream = Stream::new(StreamKey::new(&[7]));
//! for _ in 0..200 {
//!     env.write_states(&mut states);
//!     env.write_goals(&mut goals);
//!     actions.iter_mut().for_each(|a| *a = stream.below(2) as u32);
//!     env.step(&actions).unwrap();
//!     writer.push_env_step(&mut buffer, &env, &states, &goals, &actions).unwrap();
//! }
//! let mut sampler = HindsightSampler::new(RelabelConfig::default(), 64).unwrap();
//! let mut batch = LearnerBatch::new(&buffer, Encoding::OneHot, 64).unwrap();
//! sampler.sample(&buffer, &mut stream, &mut UniformSelector, &mut batch).unwrap();
//! assert_eq!(batch.rewards().len(), 64);
//! ```

mod batch;
mod buffer;
mod ranked;
mod relabel;
mod stored;
mod writer;

#[cfg(test)]
mod tests;

pub use batch::{LearnerBatch, PairBatch};
pub use buffer::{EpisodeId, EpisodeRows, ReplayBuffer, SampledTransitions};
pub use ranked::{MixIn, PairScorer, PickStats, Ramp, RankedSelector};
pub use relabel::{
    CandidateBatch, CopyList, CopySelector, GoalChoice, GoalSelector, GoalStrategy,
    HindsightSampler, RelabelConfig, RelabelTiming, SelectContext, UniformSelector,
};
pub use stored::StorageRelabeller;
pub use writer::{ReplayWriter, StepOutcome};

use crate::config_enum::{ConfigName, config_enum};
use crate::error::{Error, Result};

/// The paper's replay size, in transitions.
pub const DEFAULT_CAPACITY: usize = 2_000_000;

/// Sizes of a [`ReplayBuffer`].
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// Transitions the ring holds (the paper: 2e6).
    pub capacity: usize,
    /// Episodes the ring holds at most; `None` means `capacity`, which can never bind since
    /// every episode has at least one transition. A smaller value saves the per-episode
    /// columns (goal row, final row, start, length: about 30 bytes for DigitFlip(9, 4)) at
    /// the price of evicting early when episodes are short.
    pub max_episodes: Option<usize>,
    /// Which rows of a learner batch are terminal (no bootstrapping past them).
    pub terminal: TerminalRule,
}

config_enum! {
    /// Which transitions of a learner batch are terminal, so that their target does not
    /// bootstrap from the next state.
    #[names = "kebab-case"]
    #[derive(Default, Hash)]
    pub enum TerminalRule {
        /// A transition is terminal when it reaches the goal it is trained with (reward 0),
        /// original or relabelled; a step limit never is: learners bootstrap through
        /// truncation.
        #[default]
        GoalReached,
        /// stable-baselines 2's rule: a transition under its original goal is terminal when
        /// its episode ended there (by success or by the step limit: the env's `done`),
        /// and a relabelled copy never is (its HER stores copies with `done = False`).
        StableBaselines,
    }
}

impl ConfigName for TerminalRule {
    const PARAMETER: &'static str = "dqn.terminal";
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            capacity: DEFAULT_CAPACITY,
            max_episodes: None,
            terminal: TerminalRule::GoalReached,
        }
    }
}

impl ReplayConfig {
    /// The episode-slot count actually used.
    pub fn episode_capacity(&self) -> usize {
        self.max_episodes.unwrap_or(self.capacity)
    }

    /// Checks the sizes against the longest episode the env can produce.
    pub fn validate(&self, max_episode_len: usize) -> Result<()> {
        if self.capacity == 0 {
            return Err(Error::parameter(
                "replay capacity",
                "0 transitions; the buffer must hold at least one episode",
            ));
        }
        if self.capacity > u32::MAX as usize {
            return Err(Error::parameter(
                "replay capacity",
                format!(
                    "{} transitions exceeds the limit of {} (positions are 32-bit)",
                    self.capacity,
                    u32::MAX
                ),
            ));
        }
        if self.capacity < max_episode_len {
            return Err(Error::parameter(
                "replay capacity",
                format!(
                    "{} transitions cannot hold one episode of the env's step limit {}; \
                     use a capacity of at least {}",
                    self.capacity, max_episode_len, max_episode_len
                ),
            ));
        }
        let episodes = self.episode_capacity();
        if episodes == 0 || episodes > u32::MAX as usize {
            return Err(Error::parameter(
                "replay max_episodes",
                format!("{episodes}; it must be in 1..={}", u32::MAX),
            ));
        }
        Ok(())
    }
}
