//! Per-env staging of the lockstep envs' ongoing episodes. A DQN loop calls
//! [`ReplayWriter::push_env_step`] once per lockstep step with the rows it fed the policy;
//! episodes enter the buffer whole when their env reports them done.

use super::buffer::{EpisodeRows, ReplayBuffer};
use crate::checkpoint::{Decoder, Encoder};
use crate::env::{BatchEnv, RowCodec, RowElement};
use crate::error::{Error, Result};

/// What a lockstep step reported, as slices of the batch (the env's own columns).
#[derive(Clone, Copy, Debug)]
pub struct StepOutcome<'a, E> {
    pub terminated: &'a [bool],
    pub truncated: &'a [bool],
    /// The state rows the done envs finished in ([`BatchEnv::final_states`]).
    pub final_states: &'a [E],
}

impl<'a, E: RowElement> StepOutcome<'a, E> {
    /// The outcome of `env`'s last step.
    pub fn of<B: BatchEnv<Element = E>>(env: &'a B) -> Self {
        StepOutcome {
            terminated: env.terminated(),
            truncated: env.truncated(),
            final_states: env.final_states(),
        }
    }
}

/// Staging for `num_envs` ongoing episodes: `max_episode_len + 1` state rows, the actions
/// and the goal row per env, allocated at construction.
#[derive(Clone, Debug)]
pub struct ReplayWriter<E: RowElement> {
    num_envs: usize,
    state_len: usize,
    goal_len: usize,
    max_episode_len: usize,
    states: Vec<E>,
    actions: Vec<u32>,
    goals: Vec<E>,
    lengths: Vec<u32>,
}

impl<E: RowElement> ReplayWriter<E> {
    /// Staging sized for `env`'s batch, rows and step limit.
    pub fn for_env<B: BatchEnv<Element = E>>(env: &B) -> Self {
        let spec = env.spec();
        ReplayWriter::new(
            env.num_envs(),
            spec.state_len,
            spec.goal_len,
            spec.max_steps as usize,
        )
    }

    pub fn new(num_envs: usize, state_len: usize, goal_len: usize, max_episode_len: usize) -> Self {
        ReplayWriter {
            num_envs,
            state_len,
            goal_len,
            max_episode_len,
            states: vec![E::default(); num_envs * (max_episode_len + 1) * state_len],
            actions: vec![0; num_envs * max_episode_len],
            goals: vec![E::default(); num_envs * goal_len],
            lengths: vec![0; num_envs],
        }
    }

    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Transitions staged so far in each env's ongoing episode.
    pub fn staged_lengths(&self) -> &[u32] {
        &self.lengths
    }

    /// Saves the staged episodes into a checkpoint.
    pub fn save_state(&self, out: &mut Encoder) {
        out.section("replay writer");
        out.slice(&self.states);
        out.slice(&self.actions);
        out.slice(&self.goals);
        out.slice(&self.lengths);
    }

    /// Restores the staged episodes onto a writer for the same env and batch, and checks
    /// them before any is committed: each env's staged length is below the step limit (an
    /// episode at the limit has ended), and its staged actions and rows are ones the env
    /// (`codec`, `num_actions`) can produce.
    pub fn restore_state(
        &mut self,
        input: &mut Decoder,
        codec: &dyn RowCodec<E>,
        num_actions: usize,
    ) -> Result<()> {
        input.section("replay writer")?;
        input.fill("staged states", &mut self.states)?;
        input.fill("staged actions", &mut self.actions)?;
        input.fill("staged goals", &mut self.goals)?;
        input.fill("staged lengths", &mut self.lengths)?;
        let bad = |env: usize, problem: String| {
            Err(Error::Message(format!(
                "the replay writer's staged episode of env {env}: {problem}"
            )))
        };
        let rows_per_env = (self.max_episode_len + 1) * self.state_len;
        for (env, &len) in self.lengths.iter().enumerate() {
            let len = len as usize;
            if len >= self.max_episode_len {
                return bad(
                    env,
                    format!(
                        "{len} transitions staged; an episode ends at the env's step limit {}",
                        self.max_episode_len
                    ),
                );
            }
            let actions = &self.actions[env * self.max_episode_len..][..len];
            if let Some(step) = actions.iter().position(|&a| a as usize >= num_actions) {
                return bad(
                    env,
                    format!(
                        "step {step} took action {}; the env has {num_actions} actions",
                        actions[step]
                    ),
                );
            }
            if len > 0 {
                let states = &self.states[env * rows_per_env..][..len * self.state_len];
                for (step, row) in states.chunks_exact(self.state_len).enumerate() {
                    if let Some(problem) = codec.state_row_problem(row) {
                        return bad(env, format!("state {step}: {problem}"));
                    }
                }
                let goal = &self.goals[env * self.goal_len..(env + 1) * self.goal_len];
                if let Some(problem) = codec.goal_row_problem(goal) {
                    return bad(env, format!("the goal: {problem}"));
                }
            }
        }
        Ok(())
    }

    /// [`push_step`](Self::push_step) with the outcome read from `env` right after its step.
    pub fn push_env_step<B: BatchEnv<Element = E>>(
        &mut self,
        buffer: &mut ReplayBuffer<E>,
        env: &B,
        states: &[E],
        goals: &[E],
        actions: &[u32],
    ) -> Result<usize> {
        self.push_step(buffer, states, goals, actions, StepOutcome::of(env))
    }

    /// Stages one lockstep step: `states` and `goals` are the rows every env was in before
    /// the step (what the policy saw), `actions` what it did. Envs that are done commit
    /// their episode, in env order, with the final state from `outcome`. Returns the number
    /// of episodes added.
    pub fn push_step(
        &mut self,
        buffer: &mut ReplayBuffer<E>,
        states: &[E],
        goals: &[E],
        actions: &[u32],
        outcome: StepOutcome<'_, E>,
    ) -> Result<usize> {
        let (num_envs, state_len, goal_len) = (self.num_envs, self.state_len, self.goal_len);
        if buffer.state_len() != state_len || buffer.goal_len() != goal_len {
            return Err(Error::Message(format!(
                "replay writer stages rows of {state_len} and {goal_len} elements, the buffer \
                 stores {} and {}; build both from the same env",
                buffer.state_len(),
                buffer.goal_len()
            )));
        }
        Error::check_len("replay writer states", num_envs * state_len, states.len())?;
        Error::check_len("replay writer goals", num_envs * goal_len, goals.len())?;
        Error::check_len("replay writer actions", num_envs, actions.len())?;
        Error::check_len("step terminated", num_envs, outcome.terminated.len())?;
        Error::check_len("step truncated", num_envs, outcome.truncated.len())?;
        Error::check_len(
            "step final states",
            num_envs * state_len,
            outcome.final_states.len(),
        )?;

        // Checked before anything is staged, so that a bad step leaves every env's staging
        // as it was instead of failing halfway through the batch.
        if let Some(env) = actions
            .iter()
            .position(|&action| action as usize >= buffer.num_actions())
        {
            return Err(Error::parameter(
                "replay writer action",
                format!(
                    "env {env}: action {} is out of range; the env has {} actions",
                    actions[env],
                    buffer.num_actions()
                ),
            ));
        }
        if let Some(env) =
            (0..num_envs).find(|&env| self.lengths[env] as usize == self.max_episode_len)
        {
            return Err(Error::Message(format!(
                "env {env} ran {} steps without ending its episode, past the step limit the \
                 writer was built for; build it from the same env spec",
                self.max_episode_len
            )));
        }

        let rows_per_env = (self.max_episode_len + 1) * state_len;
        let mut added = 0;
        for env in 0..num_envs {
            let len = self.lengths[env] as usize;
            let staged = &mut self.states[env * rows_per_env..(env + 1) * rows_per_env];
            staged[len * state_len..(len + 1) * state_len]
                .copy_from_slice(&states[env * state_len..(env + 1) * state_len]);
            self.actions[env * self.max_episode_len + len] = actions[env];
            if len == 0 {
                self.goals[env * goal_len..(env + 1) * goal_len]
                    .copy_from_slice(&goals[env * goal_len..(env + 1) * goal_len]);
            }
            let len = len + 1;
            self.lengths[env] = len as u32;
            let terminated = outcome.terminated[env];
            if !(terminated | outcome.truncated[env]) {
                continue;
            }
            staged[len * state_len..(len + 1) * state_len]
                .copy_from_slice(&outcome.final_states[env * state_len..(env + 1) * state_len]);
            self.lengths[env] = 0;
            let action_start = env * self.max_episode_len;
            buffer.add_episode(EpisodeRows {
                states: &staged[..(len + 1) * state_len],
                actions: &self.actions[action_start..action_start + len],
                goal: &self.goals[env * goal_len..(env + 1) * goal_len],
                terminated,
            })?;
            added += 1;
        }
        Ok(added)
    }
}
