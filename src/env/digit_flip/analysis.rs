//! DigitFlip analysed: the state-space size, the fewest steps to a goal, and the scripted
//! optimal policy (the baseline and the test oracle).

use super::DigitFlip;
use crate::env::adversary::{AdversaryPolicy, MirroredBatch};
use crate::error::Result;

/// The paper's state-space size `|S| = n (r + 1)^n` (digits times agent cursor), as a float
/// (it overflows integers for large n).
pub fn state_space_size(n: usize, r: u32) -> f64 {
    n as f64 * (r as f64 + 1.0).powi(n as i32)
}

/// `log10 |S|`, exact enough for the difficulty figure at any size.
pub fn state_space_size_log10(n: usize, r: u32) -> f64 {
    (n as f64).log10() + n as f64 * (r as f64 + 1.0).log10()
}

/// The fewest agent steps from `(digits, cursor)` to `goal` with no adversary: every digit
/// needs `(g - v) mod (r + 1)` flips, and the cursor must travel forward to the farthest
/// mismatched digit, flipping each on the way.
pub fn optimal_steps(r: u32, digits: &[u8], cursor: usize, goal: &[u8]) -> u32 {
    let n = digits.len();
    let values = r + 1;
    let mut flips = 0u32;
    let mut farthest = None;
    for (position, (&value, &target)) in digits.iter().zip(goal).enumerate() {
        if value != target {
            flips += (target as u32 + values - value as u32) % values;
            let distance = (position + n - cursor) % n;
            farthest = farthest.max(Some(distance as u32));
        }
    }
    flips + farthest.unwrap_or(0)
}

/// The scripted optimal policy: flip while the digit under the cursor differs from the
/// goal, else move. Reaches the goal in exactly [`optimal_steps`] steps with no adversary.
pub fn optimal_action(digits: &[u8], cursor: usize, goal: &[u8]) -> u32 {
    if digits[cursor] != goal[cursor] { 0 } else { 1 }
}

/// The optimal policy over a batch of compact rows: the baseline and the test oracle.
#[derive(Clone, Debug)]
pub struct ScriptedOptimal {
    pub n: usize,
    pub state_len: usize,
}

impl ScriptedOptimal {
    pub fn for_env(env: &DigitFlip) -> Self {
        ScriptedOptimal {
            n: env.config.n,
            state_len: env.codec.state_len(),
        }
    }

    /// One action per (state, goal) row pair.
    pub fn act_rows(&self, states: &[u8], goals: &[u8], actions: &mut [u32]) {
        let n = self.n;
        for ((state, goal), action) in states
            .chunks_exact(self.state_len)
            .zip(goals.chunks_exact(n))
            .zip(actions.iter_mut())
        {
            *action = optimal_action(&state[..n], state[n] as usize, goal);
        }
    }
}

/// Acting optimally toward the mirrored goal (the anti-goal) from the mirrored state is
/// exactly the competent adversary: the contract tests use this to check mirroring.
impl AdversaryPolicy<u8> for ScriptedOptimal {
    fn act(&mut self, batch: &MirroredBatch<'_, u8>, actions: &mut [u32]) -> Result<()> {
        self.act_rows(batch.states, batch.goals, actions);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn optimal_steps_counts_flips_and_moves() {
        // Digit 2 needs 3 flips (1 -> 4 with r = 4), cursor at 0 must move twice.
        assert_eq!(optimal_steps(4, &[0, 0, 1], 0, &[0, 0, 4]), 5);
        // Wrap-around: cursor at 2, mismatch at 0, one move around.
        assert_eq!(optimal_steps(4, &[3, 0, 0], 2, &[4, 0, 0]), 2);
        assert_eq!(optimal_steps(4, &[1, 2], 1, &[1, 2]), 0);
    }

    #[test]
    fn state_space_matches_paper() {
        assert_eq!(state_space_size(4, 2), 4.0 * 81.0);
        assert!((state_space_size_log10(9, 4) - (9f64 * 5f64.powi(9)).log10()).abs() < 1e-12);
    }
}
