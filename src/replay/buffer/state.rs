//! The replay ring in a checkpoint: [`ReplayBuffer::save_state`] and
//! [`ReplayBuffer::restore_state`], and the checks a restored ring passes before anything
//! reads it.

use super::{EpisodeId, ReplayBuffer};
use crate::checkpoint::{Decoder, Encoder};
use crate::env::RowElement;
use crate::error::{Error, Result};

impl<E: RowElement> ReplayBuffer<E> {
    /// Saves the stored episodes and the ring's positions into a checkpoint: the columns up
    /// to the last slot in use (a buffer that has not wrapped yet stores only what it
    /// holds).
    pub fn save_state(&self, out: &mut Encoder) {
        out.section("replay");
        for value in [self.oldest_position, self.stored] {
            out.u64(value as u64);
        }
        out.u64(self.oldest_episode);
        out.u64(self.next_episode);
        let slots = self.slots_in_use();
        let episodes = self.episode_slots_in_use();
        out.slice(&self.states[..slots * self.state_len]);
        out.slice(&self.actions[..slots]);
        out.slice(&self.transition_slot[..slots]);
        out.slice(&self.episode_start[..episodes]);
        out.slice(&self.episode_len[..episodes]);
        out.slice(&self.episode_terminated[..episodes]);
        out.slice(&self.episode_goal[..episodes * self.goal_len]);
        out.slice(&self.episode_final[..episodes * self.state_len]);
    }

    /// Restores what [`save_state`](Self::save_state) saved onto a buffer built from the
    /// same config.
    pub fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("replay")?;
        let oldest_position = input.u64("replay oldest position")? as usize;
        let stored = input.u64("replay stored transitions")? as usize;
        let oldest_episode = input.u64("replay oldest episode")?;
        let next_episode = input.u64("replay next episode")?;
        if oldest_position >= self.capacity.max(1)
            || stored > self.capacity
            || oldest_episode > next_episode
            || next_episode - oldest_episode > self.episode_capacity as u64
        {
            return Err(Error::Message(format!(
                "replay positions (oldest {oldest_position}, stored {stored}, episodes \
                 {oldest_episode}..{next_episode}) do not fit a buffer of {} transitions",
                self.capacity
            )));
        }
        self.oldest_position = oldest_position;
        self.stored = stored;
        self.oldest_episode = oldest_episode;
        self.next_episode = next_episode;
        let slots = self.slots_in_use();
        let episodes = self.episode_slots_in_use();
        input.fill("replay states", &mut self.states[..slots * self.state_len])?;
        input.fill("replay actions", &mut self.actions[..slots])?;
        input.fill(
            "replay transition slots",
            &mut self.transition_slot[..slots],
        )?;
        input.fill("replay episode starts", &mut self.episode_start[..episodes])?;
        input.fill("replay episode lengths", &mut self.episode_len[..episodes])?;
        input.fill(
            "replay terminations",
            &mut self.episode_terminated[..episodes],
        )?;
        input.fill(
            "replay goals",
            &mut self.episode_goal[..episodes * self.goal_len],
        )?;
        input.fill(
            "replay final states",
            &mut self.episode_final[..episodes * self.state_len],
        )?;
        self.check_restored()
    }

    /// Checks a restored ring against the invariants [`add_episode`](Self::add_episode)
    /// keeps, before anything reads it: the live episodes, oldest first, have lengths in
    /// `1..=max_episode_len`, start where the previous one ended (the first at the oldest
    /// position), own every transition slot they cover and add up to the stored count;
    /// their actions are below the env's action count and their rows are rows of the
    /// env's codec. A damaged checkpoint that passed its checksum would otherwise index out
    /// of bounds when sampled.
    fn check_restored(&self) -> Result<()> {
        let bad = |problem: String| Err(Error::Message(format!("the replay buffer: {problem}")));
        let mut position = self.oldest_position;
        let mut covered = 0usize;
        for id in self.oldest_episode..self.next_episode {
            let slot = self.slot(EpisodeId(id));
            let len = self.episode_len[slot] as usize;
            let start = self.episode_start[slot] as usize;
            if len == 0 || len > self.max_episode_len {
                return bad(format!(
                    "episode {id} has {len} transitions; episodes have 1..={}",
                    self.max_episode_len
                ));
            }
            if start != position {
                return bad(format!(
                    "episode {id} starts at transition slot {start}, where the episode \
                     before it ends at {position}"
                ));
            }
            covered += len;
            if covered > self.stored {
                return bad(format!(
                    "episodes {}..={id} hold more than the {} stored transitions",
                    self.oldest_episode, self.stored
                ));
            }
            for step in 0..len {
                if self.transition_slot[position] as usize != slot {
                    return bad(format!(
                        "transition slot {position} (step {step} of episode {id}) names \
                         episode slot {}, not {slot}",
                        self.transition_slot[position]
                    ));
                }
                let action = self.actions[position];
                if action as usize >= self.num_actions {
                    return bad(format!(
                        "step {step} of episode {id} took action {action}; the env has {} \
                         actions",
                        self.num_actions
                    ));
                }
                let row = &self.states[position * self.state_len..(position + 1) * self.state_len];
                if let Some(problem) = self.codec.state_row_problem(row) {
                    return bad(format!("state {step} of episode {id}: {problem}"));
                }
                position = (position + 1) % self.capacity;
            }
            let final_row = &self.episode_final[slot * self.state_len..(slot + 1) * self.state_len];
            if let Some(problem) = self.codec.state_row_problem(final_row) {
                return bad(format!("the final state of episode {id}: {problem}"));
            }
            if let Some(problem) = self.codec.goal_row_problem(self.goal_of(slot as u32)) {
                return bad(format!("the goal of episode {id}: {problem}"));
            }
        }
        if covered != self.stored {
            return bad(format!(
                "episodes {}..{} hold {covered} transitions, the buffer says {} are stored",
                self.oldest_episode, self.next_episode, self.stored
            ));
        }
        Ok(())
    }

    /// Transition slots written so far: all of them once the ring has wrapped.
    fn slots_in_use(&self) -> usize {
        if self.oldest_position == 0 {
            self.stored
        } else {
            self.capacity
        }
    }

    /// Episode slots written so far.
    fn episode_slots_in_use(&self) -> usize {
        (self.next_episode.min(self.episode_capacity as u64)) as usize
    }
}
