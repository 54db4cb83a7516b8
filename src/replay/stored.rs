//! Storage-time relabelling (`[dqn.relabel] when = "episode-end"`), as stable-baselines 2's
//! HER does it: when an episode ends, each of its transitions is stored with its original
//! goal and with the relabelled copies a [`CopySelector`] picks then (HER: `k` uniform
//! candidates; EHER and CHER-RND: Algorithm 1's `min(k, m)` picks, ranked by the networks
//! of that moment), and learner batches are drawn uniformly from the stored copies.
//!
//! The copies are entries of a ring beside the [`ReplayBuffer`]: `(episode, step, goal)`,
//! the goal being the original one or the step whose achieved goal it is. A copy's rows
//! are made from the episode's stored rows when a batch is filled, exactly as sampling-time
//! relabelling makes them for the same goal ([`ReplayBuffer::fill_batch`]), so nothing
//! but the choice is stored twice. The ring's capacity counts stored copies (the paper's
//! replay size, 2e6, is then 2e6 copies: about 400k env transitions with k = 4): when it is
//! full, the oldest whole episodes leave the ring and the buffer together. Entries are kept
//! in episode order, so an episode's copies are contiguous and the oldest are at the tail.
//!
//! Randomness: the copies are chosen from the stream the caller passes (the trainer's
//! replay stream, before the gradient steps of the same env step), in episode order, then
//! transition order; a batch takes one stream value per row.

use super::batch::LearnerBatch;
use super::buffer::{EpisodeId, ReplayBuffer, SampledTransitions};
use super::relabel::{
    CandidateBatch, CopyList, CopySelector, GoalChoice, RelabelConfig, SelectContext,
};
use crate::checkpoint::{Decoder, Encoder};
use crate::env::RowElement;
use crate::error::{Error, Result};
use crate::rng::Stream;

/// The stored copies and the scratch to make and sample them. One per learner; nothing
/// allocates after [`new`](Self::new).
#[derive(Clone, Debug)]
pub struct StorageRelabeller {
    relabel: RelabelConfig,
    capacity: usize,
    /// The ring: each entry's episode id, step and goal (0: the original goal, else the
    /// step whose achieved goal it is).
    episode: Vec<u64>,
    step: Vec<u32>,
    goal: Vec<u32>,
    /// Ring index of the oldest entry, and the entries stored.
    oldest: usize,
    stored: usize,
    /// Scratch for choosing copies: a chunk of new transitions and their candidates.
    chunk: SampledTransitions,
    candidates: CandidateBatch,
    copies: CopyList,
    /// Scratch for a learner batch.
    batch_size: usize,
    transitions: SampledTransitions,
    choices: Vec<GoalChoice>,
}

impl StorageRelabeller {
    /// A ring of `capacity` copies, choosing copies for up to `chunk` transitions at a time
    /// and filling batches of `batch_size` rows.
    pub fn new(
        relabel: RelabelConfig,
        capacity: usize,
        chunk: usize,
        batch_size: usize,
    ) -> Result<Self> {
        relabel.validate()?;
        if capacity == 0 || capacity > u32::MAX as usize {
            return Err(Error::parameter(
                "replay capacity",
                format!("{capacity} stored copies; it must be in 1..={}", u32::MAX),
            ));
        }
        if chunk == 0 || batch_size == 0 {
            return Err(Error::parameter(
                "storage-time relabelling",
                "a chunk and a batch of at least 1 transition",
            ));
        }
        Ok(StorageRelabeller {
            relabel,
            capacity,
            episode: vec![0; capacity],
            step: vec![0; capacity],
            goal: vec![0; capacity],
            oldest: 0,
            stored: 0,
            chunk: SampledTransitions::with_capacity(chunk),
            candidates: CandidateBatch::with_capacity(chunk),
            copies: CopyList::with_capacity(chunk, relabel.k),
            batch_size,
            transitions: SampledTransitions::with_capacity(batch_size),
            choices: vec![GoalChoice::Original; batch_size],
        })
    }

    /// A relabeller for `num_envs` lockstep envs writing into `buffer`: chunks of one longest
    /// episode's transitions (at least 64), and a ring of `capacity` copies, which must hold
    /// the episodes one step can end with all their copies (else the error names the
    /// capacity to use).
    pub fn for_lockstep<E: RowElement>(
        relabel: RelabelConfig,
        capacity: usize,
        buffer: &ReplayBuffer<E>,
        num_envs: usize,
        batch_size: usize,
    ) -> Result<Self> {
        let chunk = buffer.max_episode_len().max(64);
        let relabeller = StorageRelabeller::new(relabel, capacity, chunk, batch_size)?;
        if capacity < relabeller.room_for(buffer, num_envs as u64) {
            return Err(relabeller.too_small(buffer, num_envs as u64));
        }
        Ok(relabeller)
    }

    /// Transitions whose copies are chosen together (the selector's batch).
    pub fn chunk(&self) -> usize {
        self.chunk.capacity()
    }

    /// The stored copies that batches are drawn from.
    pub fn len(&self) -> usize {
        self.stored
    }

    pub fn is_empty(&self) -> bool {
        self.stored == 0
    }

    /// Copies the ring holds when full.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The most copies one transition is stored with: itself and `k` relabelled ones.
    pub fn copies_per_transition(&self) -> usize {
        1 + match self.relabel.strategy {
            super::GoalStrategy::None => 0,
            _ => self.relabel.k as usize,
        }
    }

    /// The stored copies, oldest first, as `(episode, step, goal)`.
    pub fn entries(&self) -> impl Iterator<Item = (EpisodeId, u32, GoalChoice)> + '_ {
        (0..self.stored).map(move |offset| {
            let index = (self.oldest + offset) % self.capacity;
            (
                EpisodeId(self.episode[index]),
                self.step[index],
                choice_of(self.goal[index]),
            )
        })
    }

    /// Stores the episodes `from..buffer.next_episode_id()` (those the last
    /// [`ReplayWriter::push_env_step`](super::ReplayWriter::push_env_step) added) with their
    /// copies: each transition's original goal, then the copies `selector` picks among its
    /// strategy's candidates. Makes room by evicting the oldest whole episodes from the ring
    /// and the buffer; never one of the new ones (that is an error naming the capacity to
    /// use instead).
    pub fn store_episodes<E: RowElement>(
        &mut self,
        buffer: &mut ReplayBuffer<E>,
        from: EpisodeId,
        stream: &mut Stream,
        selector: &mut impl CopySelector<E>,
        context: &mut SelectContext<'_, E>,
    ) -> Result<()> {
        self.forget_evicted(buffer);
        let next = buffer.next_episode_id();
        if from < next && !buffer.contains(from) {
            return Err(self.too_small(buffer, next.0 - from.0));
        }
        self.chunk.clear();
        for id in from.0..next.0 {
            let episode = EpisodeId(id);
            let len = buffer
                .episode_len(episode)
                .expect("the new episodes are stored");
            let slot = buffer.slot(episode) as u32;
            for step in 0..len {
                if !self.chunk.push(episode, step, slot, len) {
                    self.store_chunk(buffer, from, stream, selector, context)?;
                    self.chunk.clear();
                    self.chunk.push(episode, step, slot, len);
                }
            }
        }
        if !self.chunk.is_empty() {
            self.store_chunk(buffer, from, stream, selector, context)?;
        }
        Ok(())
    }

    /// Chooses and stores the copies of the chunk's transitions.
    fn store_chunk<E: RowElement>(
        &mut self,
        buffer: &mut ReplayBuffer<E>,
        from: EpisodeId,
        stream: &mut Stream,
        selector: &mut impl CopySelector<E>,
        context: &mut SelectContext<'_, E>,
    ) -> Result<()> {
        self.candidates.clear();
        let strategy = self.relabel.strategy;
        for transition in 0..self.chunk.len() {
            let (step, len) = (
                self.chunk.step[transition],
                self.chunk.episode_len[transition],
            );
            self.candidates.push(
                self.chunk.episode[transition],
                strategy.candidate_steps(step, len),
            );
        }
        selector.select_copies(
            buffer,
            &self.chunk,
            &self.candidates,
            stream,
            context,
            &mut self.copies,
        )?;
        if self.copies.len() != self.chunk.len() {
            return Err(Error::Message(format!(
                "a copy selector wrote copies for {} transitions of {}",
                self.copies.len(),
                self.chunk.len()
            )));
        }
        let count = self.chunk.len() + self.copies.choices().len();
        self.make_room(buffer, count, from)?;
        for transition in 0..self.chunk.len() {
            let (episode, step) = (self.chunk.episode[transition], self.chunk.step[transition]);
            self.push(episode, step, GoalChoice::Original);
            let steps = self.candidates.steps(transition);
            for index in self.copies.offsets()[transition]..self.copies.offsets()[transition + 1] {
                let choice = self.copies.choices()[index];
                let valid = matches!(choice, GoalChoice::AchievedAt(goal) if steps.contains(&goal));
                if !valid {
                    return Err(Error::Message(format!(
                        "copy selector chose {choice:?} for step {step} of episode {}, \
                         outside its candidate steps {steps:?}",
                        episode.0
                    )));
                }
                self.push(episode, step, choice);
            }
        }
        Ok(())
    }

    fn push(&mut self, episode: EpisodeId, step: u32, choice: GoalChoice) {
        debug_assert!(self.stored < self.capacity);
        let index = (self.oldest + self.stored) % self.capacity;
        self.episode[index] = episode.0;
        self.step[index] = step;
        self.goal[index] = match choice {
            GoalChoice::Original => 0,
            GoalChoice::AchievedAt(goal) => goal,
        };
        self.stored += 1;
    }

    /// Drops the entries of episodes the buffer has evicted (the oldest entries).
    fn forget_evicted<E: RowElement>(&mut self, buffer: &ReplayBuffer<E>) {
        let live = buffer
            .oldest_episode()
            .unwrap_or_else(|| buffer.next_episode_id())
            .0;
        while self.stored > 0 && self.episode[self.oldest] < live {
            self.drop_oldest_entry();
        }
    }

    fn drop_oldest_entry(&mut self) {
        self.oldest = (self.oldest + 1) % self.capacity;
        self.stored -= 1;
        if self.stored == 0 {
            self.oldest = 0;
        }
    }

    /// Evicts the oldest whole episodes, from the ring and the buffer, until `count` more
    /// entries fit; episodes from `protect` on stay.
    fn make_room<E: RowElement>(
        &mut self,
        buffer: &mut ReplayBuffer<E>,
        count: usize,
        protect: EpisodeId,
    ) -> Result<()> {
        while self.stored + count > self.capacity {
            let oldest = buffer.oldest_episode();
            let episode = match oldest {
                Some(episode) if episode < protect => episode,
                _ => {
                    let new_episodes = buffer.next_episode_id().0 - protect.0;
                    return Err(self.too_small(buffer, new_episodes));
                }
            };
            while self.stored > 0 && self.episode[self.oldest] == episode.0 {
                self.drop_oldest_entry();
            }
            buffer.evict_oldest();
        }
        Ok(())
    }

    /// The most entries `episodes` new episodes of `buffer`'s env can need.
    fn room_for<E: RowElement>(&self, buffer: &ReplayBuffer<E>, episodes: u64) -> usize {
        episodes as usize * buffer.max_episode_len() * self.copies_per_transition()
    }

    fn too_small<E: RowElement>(&self, buffer: &ReplayBuffer<E>, new_episodes: u64) -> Error {
        let need = self.room_for(buffer, new_episodes);
        Error::parameter(
            "replay capacity",
            format!(
                "{} stored copies cannot hold the {new_episodes} episodes one step can end with \
                 their relabelled copies (storage-time relabelling stores up to {} copies of \
                 each transition); use a buffer_size of at least {need}",
                self.capacity,
                self.copies_per_transition()
            ),
        )
    }

    /// Draws `batch_size` stored copies uniformly (with replacement, one stream value each)
    /// and fills `out` with their rows.
    pub fn sample<E: RowElement>(
        &mut self,
        buffer: &ReplayBuffer<E>,
        stream: &mut Stream,
        out: &mut LearnerBatch<E>,
    ) -> Result<()> {
        if self.batch_size > self.stored {
            return Err(Error::parameter(
                "replay batch size",
                format!(
                    "{} is larger than the {} stored copies; collect more steps before \
                     learning starts",
                    self.batch_size, self.stored
                ),
            ));
        }
        self.transitions.clear();
        for row in 0..self.batch_size {
            let offset = stream.below(self.stored as u64) as usize;
            let index = (self.oldest + offset) % self.capacity;
            let episode = EpisodeId(self.episode[index]);
            let len = buffer.episode_len(episode).ok_or_else(|| {
                Error::Message(format!(
                    "stored copy of episode {} outlived its episode in the replay buffer; \
                     store and sample with the same buffer",
                    episode.0
                ))
            })?;
            let slot = buffer.slot(episode) as u32;
            self.transitions.push(episode, self.step[index], slot, len);
            self.choices[row] = choice_of(self.goal[index]);
        }
        buffer.fill_batch(&self.transitions, &self.choices, out)
    }

    /// The transitions of the last batch.
    pub fn transitions(&self) -> &SampledTransitions {
        &self.transitions
    }

    /// The goals of the last batch.
    pub fn choices(&self) -> &[GoalChoice] {
        &self.choices[..self.transitions.len()]
    }

    /// Saves the stored copies, oldest first.
    pub fn save_state(&self, out: &mut Encoder) {
        out.section("stored copies");
        out.u64(self.stored as u64);
        let (mut episodes, mut steps, mut goals) = (Vec::new(), Vec::new(), Vec::new());
        for offset in 0..self.stored {
            let index = (self.oldest + offset) % self.capacity;
            episodes.push(self.episode[index]);
            steps.push(self.step[index]);
            goals.push(self.goal[index]);
        }
        out.slice(&episodes);
        out.slice(&steps);
        out.slice(&goals);
    }

    /// Restores what [`save_state`](Self::save_state) saved onto a relabeller built from the
    /// same config.
    ///
    /// The copies are checked against `buffer` (restored first): their episodes in
    /// increasing order and added to it, and the step and goal of each copy whose episode
    /// it still holds inside that episode.
    pub fn restore_state<E: RowElement>(
        &mut self,
        input: &mut Decoder,
        buffer: &ReplayBuffer<E>,
    ) -> Result<()> {
        input.section("stored copies")?;
        let stored = input.u64("stored copies")? as usize;
        if stored > self.capacity {
            return Err(Error::Message(format!(
                "{stored} stored copies do not fit a ring of {}",
                self.capacity
            )));
        }
        self.oldest = 0;
        self.stored = stored;
        input.fill("stored copy episodes", &mut self.episode[..stored])?;
        input.fill("stored copy steps", &mut self.step[..stored])?;
        input.fill("stored copy goals", &mut self.goal[..stored])?;
        let next = buffer.next_episode_id().0;
        let mut previous = 0;
        for index in 0..stored {
            let (episode, step, goal) = (self.episode[index], self.step[index], self.goal[index]);
            let problem = if episode < previous || episode >= next {
                Some(format!(
                    "names episode {episode}, after episode {previous} and of the {next} \
                     episodes added to the replay buffer"
                ))
            } else {
                buffer.episode_len(EpisodeId(episode)).and_then(|len| {
                    (step >= len || goal > len).then(|| {
                        format!(
                            "is step {step} with the goal of step {goal} of episode {episode}, \
                             which has {len} transitions"
                        )
                    })
                })
            };
            if let Some(problem) = problem {
                return Err(Error::Message(format!("stored copy {index} {problem}")));
            }
            previous = episode;
        }
        Ok(())
    }
}

fn choice_of(goal: u32) -> GoalChoice {
    if goal == 0 {
        GoalChoice::Original
    } else {
        GoalChoice::AchievedAt(goal)
    }
}
