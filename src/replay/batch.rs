//! The learner's batch: encoded network inputs, actions, rewards and terminal flags in
//! preallocated buffers, plus the compact rows they were made from.

use super::buffer::ReplayBuffer;
use crate::env::{Encoding, RowElement};
use crate::error::{Error, Result};

/// What one gradient step reads, `len()` rows of each column, written by
/// [`ReplayBuffer::fill_batch`] (or, one whole row per candidate goal, by
/// [`ReplayBuffer::fill_candidate_pairs`]). All buffers are sized for `capacity` rows at
/// construction; a fill of more rows is an error, so filling never allocates.
#[derive(Clone, Debug)]
pub struct LearnerBatch<E: RowElement> {
    pub(super) encoding: Encoding,
    pub(super) input_len: usize,
    state_len: usize,
    goal_len: usize,
    capacity: usize,
    pub(super) len: usize,

    /// `[s_t | g]` rows then `[s_{t+1} | g]` rows, `len()` of each, one after the other:
    /// `[s; s']` is one contiguous `2 len() x input_len` block, so Double DQN runs one
    /// forward of the online network over both without copying them together.
    pub(super) inputs: Vec<f32>,
    pub(super) actions: Vec<u32>,
    pub(super) rewards: Vec<f32>,
    pub(super) terminated: Vec<bool>,

    /// Compact rows: `s_t`, `s_{t+1}`, the chosen goal, and the goal `s_{t+1}` achieves.
    pub(super) states: Vec<E>,
    pub(super) next_states: Vec<E>,
    pub(super) goals: Vec<E>,
    pub(super) achieved: Vec<E>,

    /// Scratch: the state each relabelled goal is achieved in, whether a row keeps its
    /// original goal, and its episode slot.
    pub(super) goal_states: Vec<E>,
    pub(super) original: Vec<bool>,
    pub(super) slots: Vec<u32>,
    /// Whether each row is its episode's last transition.
    pub(super) last: Vec<bool>,
}

impl<E: RowElement> LearnerBatch<E> {
    /// Buffers for up to `capacity` rows of `buffer`'s env under `encoding`.
    pub fn new(buffer: &ReplayBuffer<E>, encoding: Encoding, capacity: usize) -> Result<Self> {
        if capacity == 0 {
            return Err(Error::parameter(
                "learner batch capacity",
                "0 rows; a batch needs at least 1",
            ));
        }
        let input_len = buffer.codec().encoded_len(encoding).input();
        let state_len = buffer.state_len();
        let goal_len = buffer.goal_len();
        Ok(LearnerBatch {
            encoding,
            input_len,
            state_len,
            goal_len,
            capacity,
            len: 0,
            inputs: vec![0.0; 2 * capacity * input_len],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![false; capacity],
            states: vec![E::default(); capacity * state_len],
            next_states: vec![E::default(); capacity * state_len],
            goals: vec![E::default(); capacity * goal_len],
            achieved: vec![E::default(); capacity * goal_len],
            goal_states: vec![E::default(); capacity * state_len],
            original: vec![false; capacity],
            slots: vec![0; capacity],
            last: vec![false; capacity],
        })
    }

    pub(super) fn check_fits(&self, rows: usize, state_len: usize, goal_len: usize) -> Result<()> {
        if state_len != self.state_len || goal_len != self.goal_len {
            return Err(Error::Message(format!(
                "learner batch was built for state rows of {} and goal rows of {}, the \
                 buffer has {state_len} and {goal_len}; build it from the same buffer",
                self.state_len, self.goal_len
            )));
        }
        if rows > self.capacity {
            return Err(Error::parameter(
                "learner batch rows",
                format!(
                    "{rows} rows exceed its capacity {}; build it with a larger capacity \
                     (for candidate pairs: batch size x the env's step limit)",
                    self.capacity
                ),
            ));
        }
        Ok(())
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Rows of the last fill.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn encoding(&self) -> Encoding {
        self.encoding
    }

    /// Width of one `[observation | goal]` input row.
    pub fn input_len(&self) -> usize {
        self.input_len
    }

    /// `len() x input_len()` floats: `[s_t | g]` per row, row-major.
    pub fn obs_goal(&self) -> &[f32] {
        &self.inputs[..self.len * self.input_len]
    }

    /// `len() x input_len()` floats: `[s_{t+1} | g]` per row.
    pub fn next_obs_goal(&self) -> &[f32] {
        &self.inputs[self.len * self.input_len..2 * self.len * self.input_len]
    }

    /// `2 len() x input_len()` floats: [`obs_goal`](Self::obs_goal) then
    /// [`next_obs_goal`](Self::next_obs_goal), contiguous.
    pub fn obs_then_next_obs_goal(&self) -> &[f32] {
        &self.inputs[..2 * self.len * self.input_len]
    }

    pub fn actions(&self) -> &[u32] {
        &self.actions[..self.len]
    }

    /// Rewards under the chosen goals: 0 on success, -1 otherwise.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards[..self.len]
    }

    /// `reward == 0`: success under the chosen goal ends the episode, so the target does not
    /// bootstrap. Truncation never appears here.
    pub fn terminated(&self) -> &[bool] {
        &self.terminated[..self.len]
    }

    /// Compact `s_t` rows.
    pub fn states(&self) -> &[E] {
        &self.states[..self.len * self.state_len]
    }

    /// Compact `s_{t+1}` rows.
    pub fn next_states(&self) -> &[E] {
        &self.next_states[..self.len * self.state_len]
    }

    /// The chosen goal rows (relabelled or original).
    pub fn goals(&self) -> &[E] {
        &self.goals[..self.len * self.goal_len]
    }

    /// The goal rows `s_{t+1}` achieves.
    pub fn achieved_goals(&self) -> &[E] {
        &self.achieved[..self.len * self.goal_len]
    }

    /// Whether each row kept its episode's original goal.
    pub fn kept_original_goal(&self) -> &[bool] {
        &self.original[..self.len]
    }
}

/// The (transition, candidate goal) pairs a [`PairScorer`](super::PairScorer) scores, written
/// by [`ReplayBuffer::fill_pairs`]: one `[s_t | g]` input row per pair, grouped by transition
/// (the pairs of transition `i` are rows [`pairs(i)`](Self::pairs) and share its `s_t`, `a_t`
/// and `s_{t+1}`), the reward and terminal flag under each pair's goal, and one
/// `[s_{t+1} | g]` row per transition that has pairs (`g` its first pair's goal), in
/// transition order.
///
/// A candidate whose achieved goal equals the previous candidate's of the same transition
/// (DigitFlip: a MOVE changes no digit) gets no row of its own: it shares that row, and so
/// its score, which is exact because a score is a function of `(s_t, a_t, s_{t+1}, g)`.
/// [`candidate_rows`](Self::candidate_rows) maps every candidate, in the flat order of the
/// [`CandidateBatch`](super::CandidateBatch), to its row. Sized once; filling never allocates.
#[derive(Clone, Debug)]
pub struct PairBatch<E: RowElement> {
    pub(super) encoding: Encoding,
    pub(super) input_len: usize,
    observation_len: usize,
    pub(super) state_len: usize,
    pub(super) goal_len: usize,
    transition_capacity: usize,
    pair_capacity: usize,
    pub(super) len: usize,
    pub(super) with_pairs: usize,
    pub(super) candidates: usize,

    pub(super) offsets: Vec<usize>,
    pub(super) candidate_rows: Vec<u32>,
    pub(super) inputs: Vec<f32>,
    pub(super) next_inputs: Vec<f32>,
    pub(super) actions: Vec<u32>,
    pub(super) rewards: Vec<f32>,
    pub(super) terminated: Vec<bool>,

    /// Scratch: per pair its `s_t`, its goal, and the goal `s_{t+1}` achieves; per
    /// transition with pairs its `s_{t+1}` and first goal.
    pub(super) pair_states: Vec<E>,
    pub(super) goals: Vec<E>,
    pub(super) achieved: Vec<E>,
    pub(super) next_states: Vec<E>,
    pub(super) next_goals: Vec<E>,
    pub(super) next_achieved: Vec<E>,
}

impl<E: RowElement> PairBatch<E> {
    /// Buffers for up to `transitions` transitions and `pairs` pairs of `buffer`'s env.
    pub fn new(
        buffer: &ReplayBuffer<E>,
        encoding: Encoding,
        transitions: usize,
        pairs: usize,
    ) -> Result<Self> {
        if transitions == 0 || pairs == 0 {
            return Err(Error::parameter(
                "pair batch capacity",
                format!("{transitions} transitions and {pairs} pairs; both must be >= 1"),
            ));
        }
        let lens = buffer.codec().encoded_len(encoding);
        let (state_len, goal_len) = (buffer.state_len(), buffer.goal_len());
        let mut offsets = Vec::with_capacity(transitions + 1);
        offsets.push(0);
        Ok(PairBatch {
            encoding,
            input_len: lens.input(),
            observation_len: lens.observation,
            state_len,
            goal_len,
            transition_capacity: transitions,
            pair_capacity: pairs,
            len: 0,
            with_pairs: 0,
            candidates: 0,
            offsets,
            candidate_rows: vec![0; pairs],
            inputs: vec![0.0; pairs * lens.input()],
            next_inputs: vec![0.0; transitions * lens.input()],
            actions: vec![0; transitions],
            rewards: vec![0.0; pairs],
            terminated: vec![false; pairs],
            pair_states: vec![E::default(); pairs * state_len],
            goals: vec![E::default(); pairs * goal_len],
            achieved: vec![E::default(); pairs * goal_len],
            next_states: vec![E::default(); transitions * state_len],
            next_goals: vec![E::default(); transitions * goal_len],
            next_achieved: vec![E::default(); transitions * goal_len],
        })
    }

    /// No pairs, no transitions (a batch with nothing to score).
    pub(super) fn clear(&mut self) {
        self.len = 0;
        self.with_pairs = 0;
        self.candidates = 0;
        self.offsets.truncate(1);
    }

    pub(super) fn check_fits(&self, transitions: usize, pairs: usize) -> Result<()> {
        if transitions > self.transition_capacity || pairs > self.pair_capacity {
            return Err(Error::parameter(
                "pair batch",
                format!(
                    "{transitions} transitions with {pairs} pairs exceed its capacity of {} \
                     and {} (build it for batch size x the env's step limit pairs)",
                    self.transition_capacity, self.pair_capacity
                ),
            ));
        }
        Ok(())
    }

    /// Pairs of the last fill.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Transitions of the last fill (some may have no pairs).
    pub fn transitions(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Transitions that have at least one pair: the rows of [`next_inputs`](Self::next_inputs).
    pub fn transitions_with_pairs(&self) -> usize {
        self.with_pairs
    }

    /// `transitions() + 1` prefix sums of the pair counts.
    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }

    /// Pair rows of transition `transition`.
    pub fn pairs(&self, transition: usize) -> std::ops::Range<usize> {
        self.offsets[transition]..self.offsets[transition + 1]
    }

    /// The row of every candidate of the last fill's candidate batch, in its flat order.
    pub fn candidate_rows(&self) -> &[u32] {
        &self.candidate_rows[..self.candidates]
    }

    pub fn encoding(&self) -> Encoding {
        self.encoding
    }

    /// Width of one input row.
    pub fn input_len(&self) -> usize {
        self.input_len
    }

    /// Width of the observation part of an input row (the goal part follows it).
    pub fn observation_len(&self) -> usize {
        self.observation_len
    }

    /// `len() x input_len()` floats: `[s_t | g]` per pair.
    pub fn inputs(&self) -> &[f32] {
        &self.inputs[..self.len * self.input_len]
    }

    /// `transitions_with_pairs() x input_len()` floats: `[s_{t+1} | g]` per transition with
    /// pairs, `g` its first pair's goal.
    pub fn next_inputs(&self) -> &[f32] {
        &self.next_inputs[..self.with_pairs * self.input_len]
    }

    /// The action of each transition (`transitions()` of them).
    pub fn actions(&self) -> &[u32] {
        &self.actions[..self.transitions()]
    }

    /// Reward under each pair's goal: 0 where `s_{t+1}` achieves it, else -1.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards[..self.len]
    }

    /// `reward == 0` per pair: reaching the goal would end the episode.
    pub fn terminated(&self) -> &[bool] {
        &self.terminated[..self.len]
    }

    /// The compact goal row of each pair.
    pub fn goals(&self) -> &[E] {
        &self.goals[..self.len * self.goal_len]
    }
}
