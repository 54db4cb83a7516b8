//! Scripted CLEVR-Play policies: the greedy baseline, which is also the test oracle for the
//! competent adversary.

use super::{GOAL_LEN, STATE_LEN, action_toward};
use crate::env::adversary::{AdversaryPolicy, MirroredBatch};
use crate::error::Result;

/// The greedy policy: the compass action toward the goal from the player's position. A
/// baseline for the agent, and, acting on the mirrored rows (goal = anti-goal), exactly the
/// competent adversary: the tests use it to check mirroring.
#[derive(Clone, Copy, Debug, Default)]
pub struct ScriptedGreedy;

impl ScriptedGreedy {
    /// One action per (state, goal) row pair.
    pub fn act_rows(&self, states: &[f32], goals: &[f32], actions: &mut [u32]) {
        for ((state, goal), action) in states
            .chunks_exact(STATE_LEN)
            .zip(goals.chunks_exact(GOAL_LEN))
            .zip(actions.iter_mut())
        {
            *action = action_toward(
                (state[0] as f64, state[1] as f64),
                (goal[0] as f64, goal[1] as f64),
            );
        }
    }
}

impl AdversaryPolicy<f32> for ScriptedGreedy {
    fn act(&mut self, batch: &MirroredBatch<'_, f32>, actions: &mut [u32]) -> Result<()> {
        self.act_rows(batch.states, batch.goals, actions);
        Ok(())
    }
}
