//! The batches of one [`JaxPopulation::update_many`](super::JaxPopulation::update_many)
//! call, staged on the host: every member's owed rounds, member-major, so that each
//! member's block is its own slice and the members fill theirs in parallel, straight from
//! their samplers' batches ([`StagedBatches::slots`]).
//!
//! Where the env's codec has an [`InputLayout`] the batches cross as compact rows (`s`,
//! `s'` and the goal, a few bytes each) that the population encodes on the device, bit for
//! bit as the codec does; otherwise as the encoded `[s; s']` float rows. On DigitFlip(5,3)
//! a transition is 19 bytes of rows against 400 of inputs.

use crate::env::{InputLayout, RowElement};
use crate::error::{Error, Result};
use crate::replay::LearnerBatch;

/// What a staged row holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Rows {
    /// Encoded `[s; s']` inputs of `width` floats.
    Encoded { width: usize },
    /// Compact state and goal rows.
    Compact { state_len: usize, goal_len: usize },
}

/// Rounds of batches of `batch` transitions for every member: member `m`'s round `k` in
/// slot `(m, k)` (a slot not filled holds whatever it held; its member does not step).
pub struct StagedBatches<E: RowElement> {
    rounds: usize,
    members: usize,
    batch: usize,
    rows: Rows,
    /// `members x rounds x 2 batch x width` (encoded rows only).
    inputs: Vec<f32>,
    /// `members x rounds x batch` rows of each (compact rows only).
    states: Vec<E>,
    next_states: Vec<E>,
    goals: Vec<E>,
    actions: Vec<i32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
}

/// One member's slots of a [`StagedBatches`], to fill from its own thread.
pub struct MemberSlots<'a, E: RowElement> {
    member: usize,
    rounds: usize,
    batch: usize,
    rows: Rows,
    inputs: &'a mut [f32],
    states: &'a mut [E],
    next_states: &'a mut [E],
    goals: &'a mut [E],
    actions: &'a mut [i32],
    rewards: &'a mut [f32],
    terminated: &'a mut [bool],
}

impl<E: RowElement> StagedBatches<E> {
    /// Room for batches of `batch` transitions for `members` members: compact rows of
    /// `layout`'s codec, or encoded rows of `width` inputs without one.
    pub fn new(members: usize, batch: usize, width: usize, layout: Option<&InputLayout>) -> Self {
        let rows = match layout {
            Some(layout) => Rows::Compact {
                state_len: layout.state_len,
                goal_len: layout.columns.len() - layout.state_len,
            },
            None => Rows::Encoded { width },
        };
        StagedBatches {
            rounds: 0,
            members,
            batch,
            rows,
            inputs: Vec::new(),
            states: Vec::new(),
            next_states: Vec::new(),
            goals: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            terminated: Vec::new(),
        }
    }

    /// Makes `rounds` rounds of slots (growing the buffers when needed).
    pub fn set_rounds(&mut self, rounds: usize) {
        self.rounds = rounds;
        let rows = self.members * rounds * self.batch;
        match self.rows {
            Rows::Encoded { width } => self.inputs.resize(2 * rows * width, 0.0),
            Rows::Compact {
                state_len,
                goal_len,
            } => {
                self.states.resize(rows * state_len, E::default());
                self.next_states.resize(rows * state_len, E::default());
                self.goals.resize(rows * goal_len, E::default());
            }
        }
        self.actions.resize(rows, 0);
        self.rewards.resize(rows, 0.0);
        self.terminated.resize(rows, false);
    }

    /// Every member's slots, in member order, disjoint.
    pub fn slots(&mut self) -> Vec<MemberSlots<'_, E>> {
        let members = self.members;
        let mut inputs = split(&mut self.inputs, members);
        let mut states = split(&mut self.states, members);
        let mut next_states = split(&mut self.next_states, members);
        let mut goals = split(&mut self.goals, members);
        let mut actions = split(&mut self.actions, members);
        let mut rewards = split(&mut self.rewards, members);
        let mut terminated = split(&mut self.terminated, members);
        (0..members)
            .map(|member| MemberSlots {
                member,
                rounds: self.rounds,
                batch: self.batch,
                rows: self.rows,
                inputs: inputs.next().unwrap_or_default(),
                states: states.next().unwrap_or_default(),
                next_states: next_states.next().unwrap_or_default(),
                goals: goals.next().unwrap_or_default(),
                actions: actions.next().unwrap_or_default(),
                rewards: rewards.next().unwrap_or_default(),
                terminated: terminated.next().unwrap_or_default(),
            })
            .collect()
    }

    /// Copies `batch` into slot `(member, round)`.
    pub fn put(&mut self, member: usize, round: usize, batch: &LearnerBatch<E>) -> Result<()> {
        if member >= self.members {
            return Err(Error::parameter(
                "population",
                format!("a batch for member {member} of {}", self.members),
            ));
        }
        self.slots().swap_remove(member).put(round, batch)
    }

    pub fn rounds(&self) -> usize {
        self.rounds
    }

    pub fn members(&self) -> usize {
        self.members
    }

    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Whether the rows are compact (else encoded).
    pub fn compact(&self) -> bool {
        matches!(self.rows, Rows::Compact { .. })
    }

    /// The encoded rows (empty for compact ones).
    pub fn inputs(&self) -> &[f32] {
        &self.inputs
    }

    /// The compact `s`, `s'` and goal rows (empty for encoded ones), with their lengths.
    pub fn compact_rows(&self) -> ([&[E]; 3], usize, usize) {
        let (state_len, goal_len) = match self.rows {
            Rows::Compact {
                state_len,
                goal_len,
            } => (state_len, goal_len),
            Rows::Encoded { .. } => (0, 0),
        };
        (
            [&self.states, &self.next_states, &self.goals],
            state_len,
            goal_len,
        )
    }

    pub fn actions(&self) -> &[i32] {
        &self.actions
    }

    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }
}

/// `values` in `members` equal blocks (as many empty ones when it is empty).
fn split<T>(values: &mut [T], members: usize) -> std::vec::IntoIter<&mut [T]> {
    let block = values.len() / members.max(1);
    if block == 0 {
        return Vec::new().into_iter();
    }
    values.chunks_mut(block).collect::<Vec<_>>().into_iter()
}

impl<E: RowElement> MemberSlots<'_, E> {
    /// Copies `batch` into this member's round `round`.
    pub fn put(&mut self, round: usize, batch: &LearnerBatch<E>) -> Result<()> {
        let (member, rows) = (self.member, self.batch);
        if round >= self.rounds || batch.len() != rows {
            return Err(Error::parameter(
                "population",
                format!(
                    "a batch of {} rows for round {round} of {}, member {member}: slots hold {rows} \
                     rows",
                    batch.len(),
                    self.rounds,
                ),
            ));
        }
        match self.rows {
            Rows::Encoded { width } => {
                let source = batch.obs_then_next_obs_goal();
                let size = 2 * rows * width;
                if source.len() != size {
                    return Err(Error::parameter(
                        "population",
                        format!("a batch of {} inputs for slots of {size}", source.len()),
                    ));
                }
                self.inputs[round * size..(round + 1) * size].copy_from_slice(source);
            }
            Rows::Compact {
                state_len,
                goal_len,
            } => {
                let (states, goals) = (rows * state_len, rows * goal_len);
                if batch.states().len() != states || batch.goals().len() != goals {
                    return Err(Error::parameter(
                        "population",
                        format!(
                            "a batch of {} state and {} goal elements for slots of {states} and \
                             {goals}",
                            batch.states().len(),
                            batch.goals().len()
                        ),
                    ));
                }
                let at = |len: usize| round * len..(round + 1) * len;
                self.states[at(states)].copy_from_slice(batch.states());
                self.next_states[at(states)].copy_from_slice(batch.next_states());
                self.goals[at(goals)].copy_from_slice(batch.goals());
            }
        }
        let at = round * rows..(round + 1) * rows;
        for (to, &from) in self.actions[at.clone()].iter_mut().zip(batch.actions()) {
            *to = from as i32;
        }
        self.rewards[at.clone()].copy_from_slice(batch.rewards());
        self.terminated[at].copy_from_slice(batch.terminated());
        Ok(())
    }
}
