//! Hindsight relabelling as a strategy: which steps' achieved goals are candidates
//! ([`GoalStrategy`]), and who picks one of them ([`GoalSelector`]). HER, EHER and CHER-RND
//! share the buffer and the candidate sets and differ only in the selector.
//!
//! | strategy | candidates of transition `t` of an episode of `T` transitions |
//! |---|---|
//! | `future` | achieved goals of `s_{t+1} ..= s_T` |
//! | `final` | the achieved goal of `s_T` |
//! | `future-excluding-final` | achieved goals of `s_{t+1} ..= s_{T-1}` (stable-baselines 2's `future`: none for the last transition) |
//! | `episode` | achieved goals of `s_1 ..= s_T` |
//! | `none` | none: every transition keeps its original goal |
//!
//! When relabelling happens ([`RelabelTiming`]): at sampling time (`when = "sample"`, the
//! default), a sampled transition is relabelled with probability `k / (k + 1)` (HER's k = 4
//! gives 0.8, SB3's `her_ratio`) and the others get an empty candidate range and keep their
//! original goal; at episode end (`when = "episode-end"`, stable-baselines 2's HER), each
//! transition is stored with its original goal and up to `k` relabelled copies
//! ([`CopySelector`], [`super::StorageRelabeller`]).

use std::ops::Range;

use super::batch::LearnerBatch;
use super::buffer::{EpisodeId, ReplayBuffer, SampledTransitions};
use super::ranked::{MixIn, PairScorer};
use crate::config_enum::{ConfigName, config_enum};
use crate::env::RowElement;
use crate::error::{Error, Result};
use crate::rng::Stream;

config_enum! {
    /// Which achieved goals are candidates for relabelling a transition.
    #[names = "kebab-case"]
    #[derive(Default, Hash)]
    pub enum GoalStrategy {
        /// Goals achieved later in the same episode (HER's best strategy).
        #[default]
        Future,
        /// Goals achieved later in the episode but before its last state: stable-baselines
        /// 2's `future` (its HER samples the observations of the transitions after `t`, so
        /// the final state's goal is never a candidate and the last transition has none).
        FutureExcludingFinal,
        /// The goal achieved at the end of the episode.
        Final,
        /// Goals achieved anywhere in the episode.
        Episode,
        /// No relabelling: plain goal-conditioned DQN.
        None,
    }
}

impl ConfigName for GoalStrategy {
    const PARAMETER: &'static str = "relabelling strategy";
}

impl GoalStrategy {
    /// The candidate steps (half-open) of transition `step` of an episode of `episode_len`
    /// transitions.
    pub fn candidate_steps(self, step: u32, episode_len: u32) -> Range<u32> {
        match self {
            GoalStrategy::Future => step + 1..episode_len + 1,
            GoalStrategy::FutureExcludingFinal => step + 1..episode_len.max(step + 1),
            GoalStrategy::Final => episode_len..episode_len + 1,
            GoalStrategy::Episode => 1..episode_len + 1,
            GoalStrategy::None => 0..0,
        }
    }
}

config_enum! {
    /// When relabelled goals are chosen.
    #[names = "kebab-case"]
    #[derive(Default, Hash)]
    pub enum RelabelTiming {
        /// When a learner batch is sampled: each sampled transition is relabelled with
        /// probability `k / (k + 1)`, with goals ranked by the networks of that moment.
        #[default]
        Sample,
        /// When an episode ends: every transition is stored with its original goal and up
        /// to `k` relabelled copies chosen then (stable-baselines 2's HER; EHER's Algorithm
        /// 1 with the networks of that moment), and batches are drawn uniformly from the
        /// stored copies.
        EpisodeEnd,
    }
}

impl ConfigName for RelabelTiming {
    const PARAMETER: &'static str = "relabel.when";
}

/// How transitions are relabelled.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RelabelConfig {
    pub strategy: GoalStrategy,
    /// Relabelled goals per original goal: at sampling time a transition is relabelled with
    /// probability `k / (k + 1)`; at episode end it is stored with `k` relabelled copies.
    /// HER's default is 4. EHER and CHER-RND make up to `k` picks (Algorithm 1).
    pub k: u32,
    /// EHER's and CHER-RND's mix-in probability `mu(t)` (see [`MixIn`]); HER ignores it.
    pub mu: MixIn,
    /// When goals are chosen: `"sample"` (the default) or `"episode-end"`. Left out of a
    /// written config while `"sample"`, so configs (and their hashes) from before it read
    /// the same.
    #[serde(skip_serializing_if = "crate::config_enum::is_default")]
    pub when: RelabelTiming,
}

impl Default for RelabelConfig {
    fn default() -> Self {
        RelabelConfig {
            strategy: GoalStrategy::Future,
            k: 4,
            mu: MixIn::default(),
            when: RelabelTiming::Sample,
        }
    }
}

impl RelabelConfig {
    pub fn validate(&self) -> Result<()> {
        self.mu.validate()?;
        if self.k == 0 && self.strategy != GoalStrategy::None {
            return Err(Error::parameter(
                "relabelling k",
                format!(
                    "k = 0 with strategy `{}` would never relabel; use k >= 1 (HER: 4) or \
                     strategy `none`",
                    self.strategy
                ),
            ));
        }
        Ok(())
    }

    /// Probability that a sampled transition gets a relabelled goal.
    pub fn relabel_probability(&self) -> f64 {
        match self.strategy {
            GoalStrategy::None => 0.0,
            _ => self.k as f64 / (self.k as f64 + 1.0),
        }
    }
}

/// The goal a transition is trained with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum GoalChoice {
    /// The episode's own goal.
    #[default]
    Original,
    /// The goal achieved in state `s_step` of the same episode, `step` in `1..=T`.
    AchievedAt(u32),
}

/// The candidate goals of a batch of sampled transitions, as flat arrays: transition `i` of
/// episode `episodes()[i]` has candidates at steps `step_from[i]..step_to[i]`, which are
/// pairs `offsets[i]..offsets[i + 1]` of the batch's flat (transition, candidate) list. That
/// list is what [`ReplayBuffer::fill_pairs`] encodes for a scorer's one batch; an empty
/// range means "keep the original goal".
#[derive(Clone, Debug)]
pub struct CandidateBatch {
    capacity: usize,
    pub(super) offsets: Vec<usize>,
    pub(super) episode: Vec<EpisodeId>,
    pub(super) step_from: Vec<u32>,
    pub(super) step_to: Vec<u32>,
}

impl CandidateBatch {
    /// Room for the candidates of `capacity` transitions.
    pub fn with_capacity(capacity: usize) -> Self {
        let mut offsets = Vec::with_capacity(capacity + 1);
        offsets.push(0);
        CandidateBatch {
            capacity,
            offsets,
            episode: Vec::with_capacity(capacity),
            step_from: Vec::with_capacity(capacity),
            step_to: Vec::with_capacity(capacity),
        }
    }

    /// Transitions covered.
    pub fn len(&self) -> usize {
        self.episode.len()
    }

    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// (transition, candidate) pairs in all.
    pub fn total(&self) -> usize {
        *self.offsets.last().unwrap_or(&0)
    }

    /// `len() + 1` prefix sums of the candidate counts.
    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }

    pub fn episodes(&self) -> &[EpisodeId] {
        &self.episode
    }

    /// First candidate step of each transition.
    pub fn step_from(&self) -> &[u32] {
        &self.step_from
    }

    /// One past the last candidate step of each transition.
    pub fn step_to(&self) -> &[u32] {
        &self.step_to
    }

    /// Candidate steps of transition `transition`.
    pub fn steps(&self, transition: usize) -> Range<u32> {
        self.step_from[transition]..self.step_to[transition]
    }

    /// Flat pair indices of transition `transition`.
    pub fn pairs(&self, transition: usize) -> Range<usize> {
        self.offsets[transition]..self.offsets[transition + 1]
    }

    pub(super) fn clear(&mut self) {
        self.offsets.truncate(1);
        self.episode.clear();
        self.step_from.clear();
        self.step_to.clear();
    }

    pub(super) fn push(&mut self, episode: EpisodeId, steps: Range<u32>) {
        debug_assert!(self.episode.len() < self.capacity);
        let total = self.total() + steps.len();
        self.offsets.push(total);
        self.episode.push(episode);
        self.step_from.push(steps.start);
        self.step_to.push(steps.end);
    }
}

impl<E: RowElement> ReplayBuffer<E> {
    /// Decides which sampled transitions are relabelled (one stream value each, none for
    /// strategy `none`) and writes their candidate ranges into `out`.
    pub fn candidates(
        &self,
        transitions: &SampledTransitions,
        relabel: &RelabelConfig,
        stream: &mut Stream,
        out: &mut CandidateBatch,
    ) -> Result<()> {
        relabel.validate()?;
        if transitions.len() > out.capacity {
            return Err(Error::parameter(
                "candidate batch",
                format!(
                    "{} transitions exceed its capacity {}",
                    transitions.len(),
                    out.capacity
                ),
            ));
        }
        out.clear();
        let probability = relabel.relabel_probability();
        let rows = transitions
            .episodes()
            .iter()
            .zip(transitions.steps())
            .zip(transitions.episode_lengths());
        for ((&episode, &step), &len) in rows {
            let relabelled =
                relabel.strategy != GoalStrategy::None && stream_f64(stream) < probability;
            let steps = if relabelled {
                relabel.strategy.candidate_steps(step, len)
            } else {
                0..0
            };
            out.push(episode, steps);
        }
        Ok(())
    }
}

/// A uniform float in `[0, 1)` with 53 bits, so `k / (k + 1)` is met exactly enough for any k.
pub(super) fn stream_f64(stream: &mut Stream) -> f64 {
    (stream.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// What a selector may consult besides the batch: how far the run is (for schedules such as
/// EHER's mix-in) and the learner's scorer of (transition, candidate) pairs.
pub struct SelectContext<'a, E: RowElement> {
    /// Env steps done over env steps planned, in `[0, 1]`.
    pub progress: f64,
    /// The current networks' scores (EHER: TD errors; CHER-RND: novelty); `None` for
    /// selectors that need none.
    pub scorer: Option<&'a mut dyn PairScorer<E>>,
}

impl<'a, E: RowElement> SelectContext<'a, E> {
    /// No schedule, no scorer: what HER needs.
    pub fn unscored() -> Self {
        SelectContext {
            progress: 0.0,
            scorer: None,
        }
    }

    /// At `progress` of the run, scoring with `scorer`: what the ranked selectors need.
    pub fn scored(progress: f64, scorer: &'a mut dyn PairScorer<E>) -> Self {
        SelectContext {
            progress,
            scorer: Some(scorer),
        }
    }
}

/// Picks the goal of every sampled transition from its candidates. HER, EHER and CHER-RND
/// differ only here. A selector that scores candidates with a network encodes the pairs with
/// [`ReplayBuffer::fill_pairs`] into its own [`PairBatch`](super::PairBatch) and hands them
/// to the context's [`PairScorer`] (see [`RankedSelector`](super::RankedSelector)).
pub trait GoalSelector<E: RowElement> {
    /// Writes one choice per transition; a transition with no candidates must keep
    /// [`GoalChoice::Original`], and a chosen step must lie in its candidate range.
    fn select(
        &mut self,
        buffer: &ReplayBuffer<E>,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        context: &mut SelectContext<'_, E>,
        choices: &mut [GoalChoice],
    ) -> Result<()>;
}

/// HER: a uniform candidate, one stream value per relabelled transition.
#[derive(Clone, Copy, Debug, Default)]
pub struct UniformSelector;

impl<E: RowElement> GoalSelector<E> for UniformSelector {
    fn select(
        &mut self,
        _buffer: &ReplayBuffer<E>,
        _transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        _context: &mut SelectContext<'_, E>,
        choices: &mut [GoalChoice],
    ) -> Result<()> {
        for (transition, choice) in choices.iter_mut().enumerate() {
            let steps = candidates.steps(transition);
            *choice = if steps.is_empty() {
                GoalChoice::Original
            } else {
                GoalChoice::AchievedAt(steps.start + stream.below(steps.len() as u64) as u32)
            };
        }
        Ok(())
    }
}

/// The relabelled copies stored with a batch of transitions at episode end: transition `i`'s
/// copies are `choices()[offsets()[i]..offsets()[i + 1]]`, each an
/// [`GoalChoice::AchievedAt`] in its candidate range. Sized once; refilled in place.
#[derive(Clone, Debug)]
pub struct CopyList {
    k: u32,
    capacity: usize,
    pub(super) offsets: Vec<usize>,
    pub(super) choices: Vec<GoalChoice>,
}

impl CopyList {
    /// Room for the copies of `transitions` transitions, `k` each at most.
    pub fn with_capacity(transitions: usize, k: u32) -> Self {
        let capacity = transitions * k as usize;
        let mut offsets = Vec::with_capacity(transitions + 1);
        offsets.push(0);
        CopyList {
            k,
            capacity,
            offsets,
            choices: Vec::with_capacity(capacity),
        }
    }

    /// Transitions covered.
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// The most copies of one transition: the relabelling's `k`.
    pub fn k(&self) -> u32 {
        self.k
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `len() + 1` prefix sums of the copy counts.
    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }

    /// Every copy, transition after transition.
    pub fn choices(&self) -> &[GoalChoice] {
        &self.choices
    }

    /// The copies of transition `transition`.
    pub fn copies(&self, transition: usize) -> &[GoalChoice] {
        &self.choices[self.offsets[transition]..self.offsets[transition + 1]]
    }

    pub(super) fn clear(&mut self) {
        self.offsets.truncate(1);
        self.choices.clear();
    }

    /// Appends one copy to the transition being written.
    pub(super) fn push_copy(&mut self, choice: GoalChoice) -> Result<()> {
        if self.choices.len() == self.capacity {
            return Err(Error::Message(format!(
                "a copy selector made more than the {} copies its list holds (k per \
                 transition)",
                self.capacity
            )));
        }
        self.choices.push(choice);
        Ok(())
    }

    /// Closes the transition being written.
    pub(super) fn end_transition(&mut self) {
        self.offsets.push(self.choices.len());
    }
}

/// Picks the relabelled copies stored with each transition when its episode ends
/// ([`RelabelTiming::EpisodeEnd`]): HER's `k` uniform candidates (independent draws, as
/// stable-baselines 2's HER makes them), Algorithm 1's `min(k, m)` picks for EHER and
/// CHER-RND. A transition with no candidates gets no copies.
pub trait CopySelector<E: RowElement> {
    /// Writes each transition's copies into `out` (cleared first), in transition order, at
    /// most [`CopyList::k`] each.
    fn select_copies(
        &mut self,
        buffer: &ReplayBuffer<E>,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        context: &mut SelectContext<'_, E>,
        out: &mut CopyList,
    ) -> Result<()>;
}

impl<E: RowElement> CopySelector<E> for UniformSelector {
    fn select_copies(
        &mut self,
        _buffer: &ReplayBuffer<E>,
        _transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        _context: &mut SelectContext<'_, E>,
        out: &mut CopyList,
    ) -> Result<()> {
        out.clear();
        for transition in 0..candidates.len() {
            let steps = candidates.steps(transition);
            if !steps.is_empty() {
                for _ in 0..out.k() {
                    let step = steps.start + stream.below(steps.len() as u64) as u32;
                    out.push_copy(GoalChoice::AchievedAt(step))?;
                }
            }
            out.end_transition();
        }
        Ok(())
    }
}

/// The whole sampling pipeline with its index buffers: transitions, candidates, choices,
/// then the learner batch. One per learner; nothing allocates after [`new`](Self::new).
#[derive(Clone, Debug)]
pub struct HindsightSampler {
    relabel: RelabelConfig,
    batch_size: usize,
    transitions: SampledTransitions,
    candidates: CandidateBatch,
    choices: Vec<GoalChoice>,
}

impl HindsightSampler {
    pub fn new(relabel: RelabelConfig, batch_size: usize) -> Result<Self> {
        relabel.validate()?;
        if batch_size == 0 {
            return Err(Error::parameter(
                "replay batch size",
                "0; sample at least 1",
            ));
        }
        Ok(HindsightSampler {
            relabel,
            batch_size,
            transitions: SampledTransitions::with_capacity(batch_size),
            candidates: CandidateBatch::with_capacity(batch_size),
            choices: vec![GoalChoice::Original; batch_size],
        })
    }

    pub fn relabel(&self) -> &RelabelConfig {
        &self.relabel
    }

    pub fn batch_size(&self) -> usize {
        self.batch_size
    }

    /// Draws a batch and fills `out`: uniform transitions, relabel decisions and candidates,
    /// the selector's choices, then encoding and rewards. The stream is consumed in that
    /// order, so a seed fixes the batch.
    pub fn sample<E: RowElement>(
        &mut self,
        buffer: &ReplayBuffer<E>,
        stream: &mut Stream,
        selector: &mut impl GoalSelector<E>,
        out: &mut LearnerBatch<E>,
    ) -> Result<()> {
        self.sample_with(
            buffer,
            stream,
            selector,
            &mut SelectContext::unscored(),
            out,
        )
    }

    /// [`sample`](Self::sample) with a context for the selector (a schedule's progress, a
    /// scorer).
    pub fn sample_with<E: RowElement>(
        &mut self,
        buffer: &ReplayBuffer<E>,
        stream: &mut Stream,
        selector: &mut impl GoalSelector<E>,
        context: &mut SelectContext<'_, E>,
        out: &mut LearnerBatch<E>,
    ) -> Result<()> {
        self.sample_transitions(buffer, stream)?;
        self.finish(buffer, stream, selector, context, out)
    }

    /// The first half of [`sample_with`](Self::sample_with): draws the transitions, the
    /// relabel decisions and the candidates ([`transitions`](Self::transitions),
    /// [`candidates`](Self::candidates)). A ranked selector may then
    /// [`prepare`](super::RankedSelector::prepare) its picks for a scorer elsewhere before
    /// [`finish`](Self::finish).
    pub fn sample_transitions<E: RowElement>(
        &mut self,
        buffer: &ReplayBuffer<E>,
        stream: &mut Stream,
    ) -> Result<()> {
        buffer.sample_transitions(stream, self.batch_size, &mut self.transitions)?;
        buffer.candidates(
            &self.transitions,
            &self.relabel,
            stream,
            &mut self.candidates,
        )
    }

    /// The second half of [`sample_with`](Self::sample_with): the selector's choices for
    /// the transitions of [`sample_transitions`](Self::sample_transitions), then encoding
    /// and rewards into `out`.
    pub fn finish<E: RowElement>(
        &mut self,
        buffer: &ReplayBuffer<E>,
        stream: &mut Stream,
        selector: &mut impl GoalSelector<E>,
        context: &mut SelectContext<'_, E>,
        out: &mut LearnerBatch<E>,
    ) -> Result<()> {
        self.choices.fill(GoalChoice::Original);
        selector.select(
            buffer,
            &self.transitions,
            &self.candidates,
            stream,
            context,
            &mut self.choices,
        )?;
        check_choices(&self.candidates, &self.choices)?;
        buffer.fill_batch(&self.transitions, &self.choices, out)
    }

    /// The transitions of the last batch.
    pub fn transitions(&self) -> &SampledTransitions {
        &self.transitions
    }

    /// The candidates of the last batch.
    pub fn candidates(&self) -> &CandidateBatch {
        &self.candidates
    }

    /// The goals chosen in the last batch.
    pub fn choices(&self) -> &[GoalChoice] {
        &self.choices
    }
}

/// A selector's choices must come from the candidates it was given: that is the contract
/// that keeps e.g. `future` relabelling from leaking past goals.
fn check_choices(candidates: &CandidateBatch, choices: &[GoalChoice]) -> Result<()> {
    for (transition, &choice) in choices.iter().enumerate() {
        let steps = candidates.steps(transition);
        let valid = match choice {
            GoalChoice::Original => true,
            GoalChoice::AchievedAt(step) => steps.contains(&step),
        };
        if !valid {
            return Err(Error::Message(format!(
                "goal selector chose {choice:?} for transition {transition}, outside its \
                 candidate steps {steps:?}"
            )));
        }
    }
    Ok(())
}
