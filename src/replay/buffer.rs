//! The episode-indexed ring: transition columns and episode columns, structure of arrays.
//!
//! | column | rows | per row |
//! |---|---|---|
//! | `states` | one per transition slot | the state row `s_t` before the transition |
//! | `actions` | one per transition slot | the action taken in `s_t` |
//! | `transition_slot` | one per transition slot | the episode slot the transition belongs to |
//! | `episode_start` | one per episode slot | transition slot of `s_0` |
//! | `episode_len` | one per episode slot | `T`, the number of transitions |
//! | `episode_terminated` | one per episode slot | whether the last transition reached the goal |
//! | `episode_goal` | one per episode slot | the goal row in force during the episode |
//! | `episode_final` | one per episode slot | `s_T`, the state the episode finished in |
//!
//! An episode's transitions occupy consecutive transition slots modulo the capacity (an
//! episode may wrap past the end), and episodes occupy consecutive episode slots modulo the
//! episode capacity, oldest first, so the stored transitions are always one contiguous arc of
//! the ring and evicting means advancing its tail by whole episodes. Episode ids are serial
//! numbers; an id's slot is `id % episode_capacity`, and the live ids are
//! `oldest_episode..next_episode`.
//!
//! Only the last transition of an episode can be terminal under its original goal (success
//! ends the episode), so the per-transition terminated flag of the original goal is one
//! flag per episode, [`ReplayBuffer::terminated`].

use super::batch::{LearnerBatch, PairBatch};
use super::relabel::{CandidateBatch, GoalChoice};
use super::{ReplayConfig, TerminalRule};
use crate::env::encode::{copy_row, rows_equal};
use crate::env::{BatchEnv, Encoding, RowCodec, RowElement};
use crate::error::{Error, Result};
use crate::rng::Stream;

// The ring's checkpoint: `save_state`, `restore_state` and the checks of what was read.
mod state;

/// Serial number of an episode in one buffer, counting every episode ever added; stays valid
/// (and unique) after its episode is evicted, so a stale id is detected, never misread.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct EpisodeId(pub u64);

/// One whole episode, as [`ReplayBuffer::add_episode`] takes it.
#[derive(Clone, Copy, Debug)]
pub struct EpisodeRows<'a, E> {
    /// `T + 1` state rows `s_0 ..= s_T`; the last is the env's final state.
    pub states: &'a [E],
    /// `T` actions.
    pub actions: &'a [u32],
    /// The goal row of the episode.
    pub goal: &'a [E],
    /// Whether the episode ended by reaching its goal (`false` for truncation).
    pub terminated: bool,
}

/// Transitions drawn by [`ReplayBuffer::sample_transitions`]: parallel arrays of episode ids
/// and steps `t` (the transition `s_t -> s_{t+1}`). Sized once; refilled in place.
#[derive(Clone, Debug)]
pub struct SampledTransitions {
    capacity: usize,
    pub(super) episode: Vec<EpisodeId>,
    pub(super) step: Vec<u32>,
    /// Ring slot of each transition's episode, valid while the episode is stored.
    pub(super) slot: Vec<u32>,
    /// Length `T` of each transition's episode, so candidate ranges need no lookup.
    pub(super) episode_len: Vec<u32>,
}

impl SampledTransitions {
    /// Room for `capacity` transitions.
    pub fn with_capacity(capacity: usize) -> Self {
        SampledTransitions {
            capacity,
            episode: Vec::with_capacity(capacity),
            step: Vec::with_capacity(capacity),
            slot: Vec::with_capacity(capacity),
            episode_len: Vec::with_capacity(capacity),
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn len(&self) -> usize {
        self.episode.len()
    }

    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    pub fn episodes(&self) -> &[EpisodeId] {
        &self.episode
    }

    pub fn steps(&self) -> &[u32] {
        &self.step
    }

    /// `T` of each sampled transition's episode.
    pub fn episode_lengths(&self) -> &[u32] {
        &self.episode_len
    }

    /// Appends transition `step` of `episode`, stored in `slot` with `episode_len`
    /// transitions; `false` when full.
    pub(super) fn push(
        &mut self,
        episode: EpisodeId,
        step: u32,
        slot: u32,
        episode_len: u32,
    ) -> bool {
        if self.episode.len() == self.capacity {
            return false;
        }
        self.episode.push(episode);
        self.step.push(step);
        self.slot.push(slot);
        self.episode_len.push(episode_len);
        true
    }

    pub(super) fn clear(&mut self) {
        self.episode.clear();
        self.step.clear();
        self.slot.clear();
        self.episode_len.clear();
    }
}

/// The replay ring. See the module doc for its columns.
pub struct ReplayBuffer<E: RowElement> {
    codec: Box<dyn RowCodec<E>>,
    state_len: usize,
    goal_len: usize,
    num_actions: usize,
    max_episode_len: usize,
    capacity: usize,
    episode_capacity: usize,
    terminal: TerminalRule,

    states: Vec<E>,
    actions: Vec<u32>,
    transition_slot: Vec<u32>,

    episode_start: Vec<u32>,
    episode_len: Vec<u32>,
    episode_terminated: Vec<bool>,
    episode_goal: Vec<E>,
    episode_final: Vec<E>,

    /// Transition slot of the oldest stored transition (the ring's tail).
    oldest_position: usize,
    /// Stored transitions; the head is `(oldest_position + stored) % capacity`.
    stored: usize,
    oldest_episode: u64,
    next_episode: u64,
}

impl<E: RowElement> ReplayBuffer<E> {
    /// A buffer for an env's rows: the codec, row sizes, action count and step limit come
    /// from the env.
    pub fn for_env<B: BatchEnv<Element = E>>(env: &B, config: &ReplayConfig) -> Result<Self> {
        let spec = env.spec();
        ReplayBuffer::new(
            config,
            env.codec().clone(),
            spec.num_actions,
            spec.max_steps as usize,
        )
    }

    /// A buffer for rows of `codec`, episodes of at most `max_episode_len` transitions and
    /// actions below `num_actions`. All columns are allocated (and touched) here.
    pub fn new(
        config: &ReplayConfig,
        codec: impl RowCodec<E> + 'static,
        num_actions: usize,
        max_episode_len: usize,
    ) -> Result<Self> {
        if max_episode_len == 0 {
            return Err(Error::parameter(
                "replay max_episode_len",
                "0; episodes have at least one transition",
            ));
        }
        if num_actions == 0 {
            return Err(Error::parameter(
                "replay num_actions",
                "0; the env must have at least one action",
            ));
        }
        config.validate(max_episode_len)?;
        let capacity = config.capacity;
        let episode_capacity = config.episode_capacity();
        let state_len = codec.state_len();
        let goal_len = codec.goal_len();
        Ok(ReplayBuffer {
            state_len,
            goal_len,
            num_actions,
            max_episode_len,
            capacity,
            episode_capacity,
            terminal: config.terminal,
            states: vec![E::default(); capacity * state_len],
            actions: vec![0; capacity],
            transition_slot: vec![0; capacity],
            episode_start: vec![0; episode_capacity],
            episode_len: vec![0; episode_capacity],
            episode_terminated: vec![false; episode_capacity],
            episode_goal: vec![E::default(); episode_capacity * goal_len],
            episode_final: vec![E::default(); episode_capacity * state_len],
            oldest_position: 0,
            stored: 0,
            oldest_episode: 0,
            next_episode: 0,
            codec: Box::new(codec),
        })
    }

    // -----------------------------------------------------------------------------------
    // Sizes and lookups
    // -----------------------------------------------------------------------------------

    pub fn codec(&self) -> &dyn RowCodec<E> {
        &*self.codec
    }

    pub fn state_len(&self) -> usize {
        self.state_len
    }

    pub fn goal_len(&self) -> usize {
        self.goal_len
    }

    /// Actions are stored if below this.
    pub fn num_actions(&self) -> usize {
        self.num_actions
    }

    pub fn max_episode_len(&self) -> usize {
        self.max_episode_len
    }

    /// Transitions the ring holds when full.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Episode slots.
    pub fn episode_capacity(&self) -> usize {
        self.episode_capacity
    }

    /// Which rows of the batches it fills are terminal.
    pub fn terminal_rule(&self) -> TerminalRule {
        self.terminal
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.stored
    }

    pub fn is_empty(&self) -> bool {
        self.stored == 0
    }

    /// Stored (whole) episodes.
    pub fn num_episodes(&self) -> usize {
        (self.next_episode - self.oldest_episode) as usize
    }

    /// Episodes ever added, evicted ones included.
    pub fn episodes_added(&self) -> u64 {
        self.next_episode
    }

    /// The oldest stored episode, if any.
    pub fn oldest_episode(&self) -> Option<EpisodeId> {
        (self.next_episode > self.oldest_episode).then_some(EpisodeId(self.oldest_episode))
    }

    /// The id the next added episode will get. A [`ReplayWriter`](super::ReplayWriter) adds
    /// the episodes that end in one lockstep step in env order, so they get consecutive ids
    /// from this one.
    pub fn next_episode_id(&self) -> EpisodeId {
        EpisodeId(self.next_episode)
    }

    /// Whether the episode is still stored.
    pub fn contains(&self, episode: EpisodeId) -> bool {
        (self.oldest_episode..self.next_episode).contains(&episode.0)
    }

    /// Bytes held by the columns (what a full buffer adds to the process's memory).
    pub fn column_bytes(&self) -> usize {
        let element = std::mem::size_of::<E>();
        self.states.len() * element
            + self.actions.len() * 4
            + self.transition_slot.len() * 4
            + self.episode_start.len() * 4
            + self.episode_len.len() * 4
            + self.episode_terminated.len()
            + (self.episode_goal.len() + self.episode_final.len()) * element
    }

    /// `T` of a stored episode.
    pub fn episode_len(&self, episode: EpisodeId) -> Option<u32> {
        self.contains(episode)
            .then(|| self.episode_len[self.slot(episode)])
    }

    /// Whether a stored episode ended by reaching its original goal; its last transition is
    /// then the only terminal one under that goal.
    pub fn terminated(&self, episode: EpisodeId) -> Option<bool> {
        self.contains(episode)
            .then(|| self.episode_terminated[self.slot(episode)])
    }

    /// The original goal row of a stored episode.
    pub fn goal_row(&self, episode: EpisodeId) -> Option<&[E]> {
        self.contains(episode)
            .then(|| self.goal_of(self.slot(episode) as u32))
    }

    /// State row `s_step` of a stored episode, `step` in `0..=T` (`s_T` is the final state).
    pub fn state_row(&self, episode: EpisodeId, step: u32) -> Option<&[E]> {
        if !self.contains(episode) {
            return None;
        }
        let slot = self.slot(episode) as u32;
        (step <= self.episode_len[slot as usize]).then(|| self.state_at(slot, step))
    }

    /// The action of transition `step` of a stored episode.
    pub fn action(&self, episode: EpisodeId, step: u32) -> Option<u32> {
        if !self.contains(episode) {
            return None;
        }
        let slot = self.slot(episode) as u32;
        (step < self.episode_len[slot as usize]).then(|| self.actions[self.position(slot, step)])
    }

    /// The id of the episode stored in `slot` (used for error messages only).
    fn id_of_live_slot(&self, slot: u32) -> EpisodeId {
        let oldest_slot = self.slot(EpisodeId(self.oldest_episode));
        let age = wrap(
            slot as usize + self.episode_capacity - oldest_slot,
            self.episode_capacity,
        );
        EpisodeId(self.oldest_episode + age as u64)
    }

    #[inline]
    pub(super) fn slot(&self, episode: EpisodeId) -> usize {
        (episode.0 % self.episode_capacity as u64) as usize
    }

    /// Transition slot of step `step` of the episode in `slot` (`step < T`).
    #[inline]
    fn position(&self, slot: u32, step: u32) -> usize {
        wrap(
            self.episode_start[slot as usize] as usize + step as usize,
            self.capacity,
        )
    }

    /// State row `s_step` of the episode in `slot`, `step` in `0..=T`.
    #[inline]
    fn state_at(&self, slot: u32, step: u32) -> &[E] {
        let len = self.state_len;
        if step == self.episode_len[slot as usize] {
            &self.episode_final[slot as usize * len..(slot as usize + 1) * len]
        } else {
            let position = self.position(slot, step);
            &self.states[position * len..(position + 1) * len]
        }
    }

    #[inline]
    fn goal_of(&self, slot: u32) -> &[E] {
        let len = self.goal_len;
        &self.episode_goal[slot as usize * len..(slot as usize + 1) * len]
    }

    // -----------------------------------------------------------------------------------
    // Adding episodes
    // -----------------------------------------------------------------------------------

    /// Adds one whole episode, evicting the oldest episodes until it fits. Returns its id.
    pub fn add_episode(&mut self, episode: EpisodeRows<'_, E>) -> Result<EpisodeId> {
        let steps = episode.actions.len();
        if steps == 0 || steps > self.max_episode_len {
            return Err(Error::parameter(
                "replay episode length",
                format!(
                    "{steps} transitions; episodes have 1..={} (the env's step limit)",
                    self.max_episode_len
                ),
            ));
        }
        let state_len = self.state_len;
        Error::check_len(
            "replay episode states (T + 1 rows)",
            (steps + 1) * state_len,
            episode.states.len(),
        )?;
        Error::check_len("replay episode goal row", self.goal_len, episode.goal.len())?;
        if let Some(&action) = episode
            .actions
            .iter()
            .find(|&&action| action as usize >= self.num_actions)
        {
            return Err(Error::parameter(
                "replay action",
                format!("{action}; the env has {} actions", self.num_actions),
            ));
        }

        while self.stored + steps > self.capacity || self.num_episodes() == self.episode_capacity {
            self.evict_oldest();
        }

        let id = EpisodeId(self.next_episode);
        let slot = self.slot(id);
        let head = (self.oldest_position + self.stored) % self.capacity;
        // Two contiguous runs: up to the end of the ring, then from its start.
        let first_run = steps.min(self.capacity - head);
        let runs = [(head, 0, first_run), (0, first_run, steps - first_run)];
        for (position, from, count) in runs {
            if count == 0 {
                continue;
            }
            self.states[position * state_len..(position + count) * state_len]
                .copy_from_slice(&episode.states[from * state_len..(from + count) * state_len]);
            self.actions[position..position + count]
                .copy_from_slice(&episode.actions[from..from + count]);
            self.transition_slot[position..position + count].fill(slot as u32);
        }
        self.episode_start[slot] = head as u32;
        self.episode_len[slot] = steps as u32;
        self.episode_terminated[slot] = episode.terminated;
        self.episode_goal[slot * self.goal_len..(slot + 1) * self.goal_len]
            .copy_from_slice(episode.goal);
        self.episode_final[slot * state_len..(slot + 1) * state_len]
            .copy_from_slice(&episode.states[steps * state_len..]);
        self.stored += steps;
        self.next_episode += 1;
        Ok(id)
    }

    pub(super) fn evict_oldest(&mut self) {
        debug_assert!(self.next_episode > self.oldest_episode);
        let slot = self.slot(EpisodeId(self.oldest_episode));
        let len = self.episode_len[slot] as usize;
        self.oldest_position = (self.oldest_position + len) % self.capacity;
        self.stored -= len;
        self.oldest_episode += 1;
        if self.stored == 0 {
            self.oldest_position = 0;
        }
    }

    /// Forgets every episode (ids keep counting, so old ids stay invalid).
    pub fn clear(&mut self) {
        self.oldest_episode = self.next_episode;
        self.oldest_position = 0;
        self.stored = 0;
    }

    // -----------------------------------------------------------------------------------
    // Sampling
    // -----------------------------------------------------------------------------------

    /// Draws `batch_size` transitions uniformly (with replacement) from the stored ones, one
    /// stream value each, into `out`.
    pub fn sample_transitions(
        &self,
        stream: &mut Stream,
        batch_size: usize,
        out: &mut SampledTransitions,
    ) -> Result<()> {
        if batch_size == 0 {
            return Err(Error::parameter(
                "replay batch size",
                "0; sample at least 1",
            ));
        }
        if batch_size > self.stored {
            return Err(Error::parameter(
                "replay batch size",
                format!(
                    "{batch_size} is larger than the {} stored transitions; \
                     collect more steps before learning starts",
                    self.stored
                ),
            ));
        }
        if batch_size > out.capacity() {
            return Err(Error::parameter(
                "replay batch size",
                format!(
                    "{batch_size} exceeds the sample buffer's capacity {}",
                    out.capacity()
                ),
            ));
        }
        out.clear();
        // Two passes. The first draws every position (the stream is read in the same order
        // as one pass would) and prefetches the rows this batch will read there; the second
        // resolves episodes. The positions are random over the whole ring, so their loads
        // miss cache, and issued together they overlap instead of waiting one by one. The
        // positions wait in `out.step` (they fit: `episode_start` holds them as `u32`).
        for _ in 0..batch_size {
            let offset = stream.below(self.stored as u64) as usize;
            let position = wrap(self.oldest_position + offset, self.capacity);
            prefetch(&self.transition_slot, position);
            prefetch(&self.actions, position);
            prefetch(&self.states, position * self.state_len);
            out.step.push(position as u32);
        }
        let oldest_slot = self.slot(EpisodeId(self.oldest_episode));
        for index in 0..batch_size {
            let position = out.step[index] as usize;
            let slot = self.transition_slot[position];
            let start = self.episode_start[slot as usize] as usize;
            let step = wrap(position + self.capacity - start, self.capacity);
            let age = wrap(
                slot as usize + self.episode_capacity - oldest_slot,
                self.episode_capacity,
            );
            out.step[index] = step as u32;
            out.episode
                .push(EpisodeId(self.oldest_episode + age as u64));
            out.slot.push(slot);
            out.episode_len.push(self.episode_len[slot as usize]);
        }
        Ok(())
    }

    /// Checks that `candidates` covers `transitions` and that they are still stored.
    fn check_candidates(
        &self,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
    ) -> Result<()> {
        Error::check_len(
            "candidate batch transitions",
            transitions.len(),
            candidates.len(),
        )?;
        self.check_live(transitions)
    }

    /// Checks that sampled transitions still refer to stored episodes (the buffer may have
    /// evicted them since they were drawn).
    fn check_live(&self, transitions: &SampledTransitions) -> Result<()> {
        let ids = transitions.episode.iter().zip(&transitions.slot);
        for (&id, &slot) in ids {
            if !self.contains(id) {
                return Err(Error::Message(format!(
                    "sampled episode {} was evicted from the replay buffer before the batch \
                     was filled; sample and fill without adding episodes in between",
                    id.0
                )));
            }
            if self.slot(id) != slot as usize {
                return Err(Error::Message(format!(
                    "sampled episode {} does not belong to this replay buffer; fill batches \
                     from the buffer the transitions were sampled from",
                    id.0
                )));
            }
        }
        Ok(())
    }

    // -----------------------------------------------------------------------------------
    // Filling learner batches
    // -----------------------------------------------------------------------------------

    /// Fills `out` with one row per sampled transition under its chosen goal: encoded
    /// `[s_t | g]` and `[s_{t+1} | g]`, the action, the reward recomputed in one batched
    /// `compute_reward` call, and `terminated = (reward == 0)`.
    pub fn fill_batch(
        &self,
        transitions: &SampledTransitions,
        choices: &[GoalChoice],
        out: &mut LearnerBatch<E>,
    ) -> Result<()> {
        Error::check_len("goal choices", transitions.len(), choices.len())?;
        self.check_live(transitions)?;
        self.fill_rows(
            transitions.len(),
            |row| (transitions.slot[row], transitions.step[row], choices[row]),
            out,
        )
    }

    /// Fills `out` with one row per (transition, candidate goal) pair of `candidates`, in
    /// the flat order of [`CandidateBatch::offsets`], as whole learner rows (`[s | g]` and
    /// `[s' | g]` per pair, the candidate's reward and terminal flag, as
    /// [`fill_batch`](Self::fill_batch) would give them). The ranked selectors use the
    /// leaner [`fill_pairs`](Self::fill_pairs).
    pub fn fill_candidate_pairs(
        &self,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        out: &mut LearnerBatch<E>,
    ) -> Result<()> {
        self.check_candidates(transitions, candidates)?;
        let pairs = candidates.total();
        // Rows are written in pair order; `transition` walks the transitions alongside.
        let mut transition = 0usize;
        self.fill_rows(
            pairs,
            |pair| {
                while candidates.offsets[transition + 1] <= pair {
                    transition += 1;
                }
                let step = candidates.step_from[transition]
                    + (pair - candidates.offsets[transition]) as u32;
                (
                    transitions.slot[transition],
                    transitions.step[transition],
                    GoalChoice::AchievedAt(step),
                )
            },
            out,
        )
    }

    /// Fills `out` with the (transition, candidate goal) pairs of `candidates` for a
    /// [`PairScorer`](super::PairScorer): see [`PairBatch`]. Leaner than
    /// [`fill_candidate_pairs`](Self::fill_candidate_pairs): `s_{t+1}` is encoded once per
    /// transition, not once per pair.
    pub fn fill_pairs(
        &self,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        out: &mut PairBatch<E>,
    ) -> Result<()> {
        self.check_candidates(transitions, candidates)?;
        if out.state_len != self.state_len || out.goal_len != self.goal_len {
            return Err(Error::Message(format!(
                "pair batch was built for state rows of {} and goal rows of {}, the buffer \
                 has {} and {}; build it from the same buffer",
                out.state_len, out.goal_len, self.state_len, self.goal_len
            )));
        }
        let candidate_total = candidates.total();
        out.check_fits(transitions.len(), candidate_total)?;
        let (state_len, goal_len) = (self.state_len, self.goal_len);
        let codec = &self.codec;
        out.offsets.truncate(1);
        out.candidates = candidate_total;
        let (mut rows, mut with_pairs) = (0usize, 0usize);
        for transition in 0..transitions.len() {
            let (slot, step) = (transitions.slot[transition], transitions.step[transition]);
            let len = self.episode_len[slot as usize];
            let steps = candidates.steps(transition);
            if step >= len || (!steps.is_empty() && (steps.start == 0 || steps.end > len + 1)) {
                return Err(Error::parameter(
                    "candidate steps",
                    format!(
                        "{steps:?} for step {step} of episode {} of {len} transitions; \
                         achieved goals come from steps 1..={len}",
                        self.id_of_live_slot(slot).0
                    ),
                ));
            }
            out.actions[transition] = self.actions[self.position(slot, step)];
            if !steps.is_empty() {
                let state = self.state_at(slot, step);
                let next_row = with_pairs * state_len..(with_pairs + 1) * state_len;
                copy_row(
                    &mut out.next_states[next_row],
                    self.state_at(slot, step + 1),
                );
                let first_row = rows;
                for (flat, goal_step) in candidates.pairs(transition).zip(steps) {
                    let goal = rows * goal_len..(rows + 1) * goal_len;
                    codec.achieved_goals(
                        self.state_at(slot, goal_step),
                        &mut out.goals[goal.clone()],
                    );
                    // The same goal as the previous candidate: the same score, so its row.
                    if rows > first_row
                        && rows_equal(
                            &out.goals[goal.clone()],
                            &out.goals[goal.start - goal_len..goal.start],
                        )
                    {
                        out.candidate_rows[flat] = (rows - 1) as u32;
                        continue;
                    }
                    copy_row(
                        &mut out.pair_states[rows * state_len..(rows + 1) * state_len],
                        state,
                    );
                    out.candidate_rows[flat] = rows as u32;
                    rows += 1;
                }
                with_pairs += 1;
            }
            out.offsets.push(rows);
        }
        out.len = rows;
        out.with_pairs = with_pairs;
        let total = rows;
        codec.achieved_goals(
            &out.next_states[..with_pairs * state_len],
            &mut out.next_achieved[..with_pairs * goal_len],
        );
        // Each pair's achieved goal is its transition's; the first goal of each transition
        // goes with its s' row.
        let mut ordinal = 0;
        for transition in 0..transitions.len() {
            let pairs = out.offsets[transition]..out.offsets[transition + 1];
            if pairs.is_empty() {
                continue;
            }
            let achieved = ordinal * goal_len..(ordinal + 1) * goal_len;
            for pair in pairs.clone() {
                out.achieved[pair * goal_len..(pair + 1) * goal_len]
                    .copy_from_slice(&out.next_achieved[achieved.clone()]);
            }
            let first = pairs.start;
            out.next_goals[achieved]
                .copy_from_slice(&out.goals[first * goal_len..(first + 1) * goal_len]);
            ordinal += 1;
        }
        codec.compute_reward(
            &out.achieved[..total * goal_len],
            &out.goals[..total * goal_len],
            &mut out.rewards[..total],
        );
        // Every pair is a relabelled goal.
        let relabelled_terminal = self.terminal == TerminalRule::GoalReached;
        for (terminated, &reward) in out.terminated[..total].iter_mut().zip(&out.rewards) {
            *terminated = relabelled_terminal && reward == 0.0;
        }
        let input_len = out.input_len;
        codec.encode(
            &out.pair_states[..total * state_len],
            &out.goals[..total * goal_len],
            out.encoding,
            &mut out.inputs[..total * input_len],
        );
        codec.encode(
            &out.next_states[..with_pairs * state_len],
            &out.next_goals[..with_pairs * goal_len],
            out.encoding,
            &mut out.next_inputs[..with_pairs * input_len],
        );
        Ok(())
    }

    /// The shared body of the fills: `source(row)` names the row's transition (episode slot
    /// and step) and goal, and is called once per row in increasing row order.
    fn fill_rows(
        &self,
        rows: usize,
        mut source: impl FnMut(usize) -> (u32, u32, GoalChoice),
        out: &mut LearnerBatch<E>,
    ) -> Result<()> {
        out.check_fits(rows, self.state_len, self.goal_len)?;
        out.len = rows;
        let state_len = self.state_len;
        let goal_len = self.goal_len;
        for row in 0..rows {
            let (slot, step, choice) = source(row);
            let len = self.episode_len[slot as usize];
            if step >= len {
                return Err(Error::parameter(
                    "replay transition step",
                    format!(
                        "{step} in episode {} of {len} transitions",
                        self.id_of_live_slot(slot).0
                    ),
                ));
            }
            let rows_range = row * state_len..(row + 1) * state_len;
            copy_row(
                &mut out.states[rows_range.clone()],
                self.state_at(slot, step),
            );
            copy_row(
                &mut out.next_states[rows_range.clone()],
                self.state_at(slot, step + 1),
            );
            out.actions[row] = self.actions[self.position(slot, step)];
            // Rows keeping their original goal get a placeholder source state here; their
            // goal row is copied over the achieved goal below.
            let goal_step = match choice {
                GoalChoice::Original => step + 1,
                GoalChoice::AchievedAt(goal_step) => {
                    if goal_step == 0 || goal_step > len {
                        return Err(Error::parameter(
                            "relabelled goal step",
                            format!(
                                "{goal_step} in episode {} of {len} transitions; achieved \
                                 goals come from steps 1..={len}",
                                self.id_of_live_slot(slot).0
                            ),
                        ));
                    }
                    goal_step
                }
            };
            copy_row(
                &mut out.goal_states[rows_range],
                self.state_at(slot, goal_step),
            );
            out.original[row] = choice == GoalChoice::Original;
            out.slots[row] = slot;
            out.last[row] = step + 1 == len;
        }
        let state_rows = ..rows * state_len;
        let goal_rows = ..rows * goal_len;
        self.codec
            .achieved_goals(&out.next_states[state_rows], &mut out.achieved[goal_rows]);
        self.codec
            .achieved_goals(&out.goal_states[state_rows], &mut out.goals[goal_rows]);
        for row in 0..rows {
            if out.original[row] {
                copy_row(
                    &mut out.goals[row * goal_len..(row + 1) * goal_len],
                    self.goal_of(out.slots[row]),
                );
            }
        }
        self.codec.compute_reward(
            &out.achieved[goal_rows],
            &out.goals[goal_rows],
            &mut out.rewards[..rows],
        );
        match self.terminal {
            TerminalRule::GoalReached => {
                for (terminated, &reward) in out.terminated[..rows].iter_mut().zip(&out.rewards) {
                    *terminated = reward == 0.0;
                }
            }
            TerminalRule::StableBaselines => {
                let flags = out.original.iter().zip(&out.last);
                for (terminated, (&original, &last)) in out.terminated[..rows].iter_mut().zip(flags)
                {
                    *terminated = original && last;
                }
            }
        }
        let encoding: Encoding = out.encoding;
        // `[s; s']`: the s' rows start right after the `rows` s rows (see LearnerBatch).
        let width = rows * out.input_len;
        let (obs_goal, next_obs_goal) = out.inputs[..2 * width].split_at_mut(width);
        self.codec.encode(
            &out.states[state_rows],
            &out.goals[goal_rows],
            encoding,
            obs_goal,
        );
        self.codec.encode(
            &out.next_states[state_rows],
            &out.goals[goal_rows],
            encoding,
            next_obs_goal,
        );
        Ok(())
    }
}

/// A hint that `values[index]` will be read soon; nothing out of bounds. Only a hint: it
/// changes no result.
#[inline(always)]
fn prefetch<T>(values: &[T], index: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(value) = values.get(index) {
        use core::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: prefetching never faults and touches no value; the address is in bounds.
        unsafe { _mm_prefetch::<_MM_HINT_T0>((value as *const T).cast()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (values, index);
}

/// `value mod bound` for `value < 2 bound`: one compare instead of a division on the
/// sampling path.
#[inline(always)]
fn wrap(value: usize, bound: usize) -> usize {
    debug_assert!(value < 2 * bound);
    if value >= bound { value - bound } else { value }
}
