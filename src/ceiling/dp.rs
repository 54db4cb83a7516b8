//! The exact DP over the reduced state (goal differences read from the agent's cursor and
//! the adversary's offset; see the parent module's doc): the board's index arithmetic, the
//! layers, [`solve`], the FLIP-or-MOVE rule both DPs share ([`prefer_flip`]) and
//! [`ExactPolicy`], the DP's decisions to act in the env.

use rayon::prelude::*;

use crate::env::adversary::{AdversaryKind, AntiGoal};
use crate::env::digit_flip::DigitFlipConfig;
use crate::error::{Error, Result};

use super::MAX_POLICY_DECISIONS;

/// Q-values closer than this are a tie.
const TIE: f64 = 1e-12;

/// The DP's choice between FLIP and MOVE from their `(success probability, E[T 1{success}])`:
/// the higher success, then the shorter successful episodes, then the greedy action
/// (`greedy_flip`), each compared with [`TIE`]'s tolerance.
pub(crate) fn prefer_flip(flipped: (f64, f64), moved: (f64, f64), greedy_flip: bool) -> bool {
    if flipped.0 > moved.0 + TIE {
        true
    } else if moved.0 > flipped.0 + TIE {
        false
    } else if flipped.1 < moved.1 - TIE {
        true
    } else if moved.1 < flipped.1 - TIE {
        false
    } else {
        greedy_flip
    }
}
/// States per parallel work item; a multiple of 64 (the policy's bit words).
const CHUNK: usize = 1 << 14;

/// The adversary's behaviour in the DP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Model {
    None,
    Random,
    /// The competent adversary moves (instead of flipping) where `d_q == rest`.
    Competent {
        rest: u64,
    },
    /// The worst case: the adversary sees the state after the agent's step and takes
    /// whichever of FLIP and MOVE leaves the lower success probability (ties: FLIP), so
    /// the optimum is the game's minimax value.
    Worst,
}

/// Index arithmetic of the DP state `offset * digits + dcode`, `dcode = sum d'_i V^i`.
#[derive(Clone, Debug)]
pub(super) struct Board {
    n: usize,
    /// `r + 1`.
    values: u64,
    /// `(r + 1)^n`.
    digits: u64,
    /// `V^i`.
    power: Vec<u64>,
    /// Adversary offsets: `n` with an adversary, 1 without.
    offsets: u64,
    model: Model,
}

impl Board {
    pub(super) fn new(n: usize, r: u32, model: Model) -> Option<Board> {
        let values = r as u64 + 1;
        let digits = values.checked_pow(n as u32)?;
        let offsets = if model == Model::None { 1 } else { n as u64 };
        digits.checked_mul(offsets)?;
        let power = (0..n).map(|i| values.pow(i as u32)).collect();
        Some(Board {
            n,
            values,
            digits,
            power,
            offsets,
            model,
        })
    }

    pub(super) fn states(&self) -> u64 {
        self.digits * self.offsets
    }

    /// The agent's action from `(dcode, offset)`.
    #[inline(always)]
    fn agent(&self, dcode: u64, offset: u64, flip: bool) -> (u64, u64) {
        let first = dcode % self.values;
        if flip {
            let lowered = if first == 0 {
                self.values - 1
            } else {
                first - 1
            };
            (dcode - first + lowered, offset)
        } else {
            // The cursor moves on: every relative position shifts down by one.
            let rotated = dcode / self.values + first * self.power[self.n - 1];
            let offset = if self.offsets == 1 {
                0
            } else if offset == 0 {
                self.offsets - 1
            } else {
                offset - 1
            };
            (rotated, offset)
        }
    }

    #[inline(always)]
    fn digit(&self, dcode: u64, position: u64) -> u64 {
        (dcode / self.power[position as usize]) % self.values
    }

    /// The adversary's action at relative position `offset`.
    #[inline(always)]
    fn adversary(&self, dcode: u64, offset: u64, flip: bool) -> (u64, u64) {
        if flip {
            let power = self.power[offset as usize];
            let digit = (dcode / power) % self.values;
            let lowered = if digit == 0 {
                self.values - 1
            } else {
                digit - 1
            };
            (dcode - digit * power + lowered * power, offset)
        } else {
            let moved = offset + 1;
            (dcode, if moved == self.offsets { 0 } else { moved })
        }
    }

    /// `(P(success), E[T 1{success}])` of the continuation from a post-step state.
    #[inline(always)]
    fn then(&self, dcode: u64, offset: u64, layer: &Layer) -> (f64, f64) {
        if dcode == 0 {
            return (1.0, 1.0);
        }
        let index = (offset * self.digits + dcode) as usize;
        let value = layer.value[index];
        (value, value + layer.length[index])
    }

    /// `(P(success), E[T 1{success}])` of taking `flip` now, then following the policy of
    /// `previous` (the layer with one step fewer left).
    #[inline(always)]
    fn action_value(&self, dcode: u64, offset: u64, flip: bool, previous: &Layer) -> (f64, f64) {
        let (dcode, offset) = self.agent(dcode, offset, flip);
        if dcode == 0 {
            return (1.0, 1.0);
        }
        match self.model {
            Model::None => self.then(dcode, offset, previous),
            Model::Random => {
                let (a, b) = self.adversary(dcode, offset, true);
                let (flipped_value, flipped_length) = self.then(a, b, previous);
                let (a, b) = self.adversary(dcode, offset, false);
                let (moved_value, moved_length) = self.then(a, b, previous);
                (
                    0.5 * (flipped_value + moved_value),
                    0.5 * (flipped_length + moved_length),
                )
            }
            Model::Competent { rest } => {
                let flip = self.digit(dcode, offset) != rest;
                let (a, b) = self.adversary(dcode, offset, flip);
                self.then(a, b, previous)
            }
            Model::Worst => {
                let (a, b) = self.adversary(dcode, offset, true);
                let flipped = self.then(a, b, previous);
                let (a, b) = self.adversary(dcode, offset, false);
                let moved = self.then(a, b, previous);
                if flipped.0 <= moved.0 { flipped } else { moved }
            }
        }
    }
}

/// One DP layer of one policy: success probability and `E[T 1{success}]` per state.
struct Layer {
    value: Vec<f64>,
    length: Vec<f64>,
}

impl Layer {
    fn zeros(states: usize) -> Self {
        Layer {
            value: vec![0.0; states],
            length: vec![0.0; states],
        }
    }
}

/// The exact values at one limit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct ExactValues {
    pub(super) optimum: f64,
    pub(super) optimum_length: Option<f64>,
    pub(super) greedy: f64,
    pub(super) greedy_length: Option<f64>,
}

/// Runs the DP to the largest of `horizons`; returns the values at each of `horizons` and,
/// with `keep_policy`, the optimal decisions of every layer (bit set: FLIP).
pub(super) fn solve(
    board: &Board,
    horizons: &[u32],
    keep_policy: bool,
) -> (Vec<ExactValues>, Vec<Vec<u64>>) {
    let states = board.states() as usize;
    let last = horizons.iter().copied().max().unwrap_or(0);
    let mut previous = Layer::zeros(states);
    let mut current = Layer::zeros(states);
    let mut greedy_previous = Layer::zeros(states);
    let mut greedy_current = Layer::zeros(states);
    let mut decisions = vec![0u64; states.div_ceil(64)];
    let mut policy = Vec::new();
    let mut at = vec![None; horizons.len()];
    let starts = (board.offsets * (board.digits - 1)) as f64;
    for t in 1..=last {
        let sums: Vec<[f64; 4]> = current
            .value
            .par_chunks_mut(CHUNK)
            .zip(current.length.par_chunks_mut(CHUNK))
            .zip(greedy_current.value.par_chunks_mut(CHUNK))
            .zip(greedy_current.length.par_chunks_mut(CHUNK))
            .zip(decisions.par_chunks_mut(CHUNK / 64))
            .enumerate()
            .map(
                |(chunk, ((((value, length), greedy_value), greedy_length), bits))| {
                    let mut sum = [0.0; 4];
                    bits.fill(0);
                    let first = chunk * CHUNK;
                    for local in 0..value.len() {
                        let state = (first + local) as u64;
                        let (offset, dcode) = (state / board.digits, state % board.digits);
                        if dcode == 0 {
                            // The goal: episodes end there, so no step starts from it.
                            value[local] = 0.0;
                            length[local] = 0.0;
                            greedy_value[local] = 0.0;
                            greedy_length[local] = 0.0;
                            continue;
                        }
                        let greedy_flip = dcode % board.values != 0;
                        let flipped = board.action_value(dcode, offset, true, &previous);
                        let moved = board.action_value(dcode, offset, false, &previous);
                        let flip = prefer_flip(flipped, moved, greedy_flip);
                        let best = if flip { flipped } else { moved };
                        value[local] = best.0;
                        length[local] = best.1;
                        if flip {
                            bits[local / 64] |= 1 << (local % 64);
                        }
                        let greedy =
                            board.action_value(dcode, offset, greedy_flip, &greedy_previous);
                        greedy_value[local] = greedy.0;
                        greedy_length[local] = greedy.1;
                        sum[0] += best.0;
                        sum[1] += best.1;
                        sum[2] += greedy.0;
                        sum[3] += greedy.1;
                    }
                    sum
                },
            )
            .collect();
        if keep_policy {
            policy.push(decisions.clone());
        }
        let mut total = [0.0; 4];
        for sum in &sums {
            for (total, part) in total.iter_mut().zip(sum) {
                *total += part;
            }
        }
        for (slot, &horizon) in at.iter_mut().zip(horizons) {
            if horizon == t {
                let length = |value: f64, length: f64| (value > 0.0).then(|| length / value);
                *slot = Some(ExactValues {
                    optimum: total[0] / starts,
                    optimum_length: length(total[0], total[1]),
                    greedy: total[2] / starts,
                    greedy_length: length(total[2], total[3]),
                });
            }
        }
        std::mem::swap(&mut previous, &mut current);
        std::mem::swap(&mut greedy_previous, &mut greedy_current);
    }
    let values = at
        .into_iter()
        .map(|slot| slot.expect("every horizon is at most the last layer"))
        .collect();
    (values, policy)
}

pub(super) fn model(adversary: AdversaryKind, anti_goal: AntiGoal, r: u32) -> Model {
    let values = r as u64 + 1;
    match adversary {
        AdversaryKind::None => Model::None,
        AdversaryKind::Random => Model::Random,
        AdversaryKind::Competent => Model::Competent {
            // The anti-goal digit `g + 1` (or `g + ceil(V / 2)`) is `d = -1` (`-ceil(V / 2)`).
            rest: match anti_goal {
                AntiGoal::Farthest => values - 1,
                AntiGoal::Halfway => values - values.div_ceil(2),
            },
        },
        AdversaryKind::Policy => unreachable!("policy adversaries are refused by check"),
    }
}

/// The DP's optimal policy for one board, adversary and step limit, to act in the env.
#[derive(Clone, Debug)]
pub struct ExactPolicy {
    board: Board,
    max_steps: u32,
    /// Layer `t - 1`: the decisions with `t` steps left (bit set: FLIP).
    decisions: Vec<Vec<u64>>,
    /// The exact optimum under the reset distribution.
    pub optimum: f64,
    /// The greedy solver's exact value.
    pub greedy: f64,
}

impl ExactPolicy {
    /// Solves `config` (its board, adversary, anti-goal and step limit) and keeps every
    /// layer's decisions; at most [`MAX_POLICY_DECISIONS`] of them.
    pub fn new(config: &DigitFlipConfig) -> Result<Self> {
        config.validate()?;
        if config.adversary == AdversaryKind::Policy {
            return Err(Error::parameter(
                "ceiling adversary",
                "a policy adversary cannot be evaluated; use none, random or competent",
            ));
        }
        let max_steps = config.max_steps();
        let board = Board::new(config.n, config.r, model(config.adversary, config.anti_goal, config.r))
            .filter(|board| {
                board
                    .states()
                    .checked_mul(max_steps as u64)
                    .is_some_and(|decisions| decisions <= MAX_POLICY_DECISIONS)
            })
            .ok_or_else(|| {
                Error::parameter(
                    "ceiling policy",
                    format!(
                        "{} with {max_steps} steps has more than {MAX_POLICY_DECISIONS} decisions to keep",
                        config.id()
                    ),
                )
            })?;
        let (values, decisions) = solve(&board, &[max_steps], true);
        Ok(ExactPolicy {
            board,
            max_steps,
            decisions,
            optimum: values[0].optimum,
            greedy: values[0].greedy,
        })
    }

    /// The optimal action (0 = FLIP, 1 = MOVE) from digits, cursors and goal with
    /// `steps_taken` steps of the episode already taken.
    pub fn action(
        &self,
        digits: &[u8],
        cursor: usize,
        adversary_cursor: usize,
        goal: &[u8],
        steps_taken: u32,
    ) -> u32 {
        let board = &self.board;
        let n = board.n;
        let values = board.values;
        let mut dcode = 0;
        for i in (0..n).rev() {
            let position = (cursor + i) % n;
            let difference = (goal[position] as u64 + values - digits[position] as u64) % values;
            dcode = dcode * values + difference;
        }
        let offset = if board.offsets == 1 {
            0
        } else {
            ((adversary_cursor + n - cursor) % n) as u64
        };
        let state = (offset * board.digits + dcode) as usize;
        let left = self.max_steps.saturating_sub(steps_taken).max(1);
        let bits = &self.decisions[left as usize - 1];
        if bits[state / 64] >> (state % 64) & 1 == 1 {
            0
        } else {
            1
        }
    }

    /// One action per (state row, goal row) pair of DigitFlip's compact rows
    /// (`[v_0..v_{n-1}, p, q]`, `[g_0..g_{n-1}]`).
    pub fn act_rows(&self, states: &[u8], goals: &[u8], steps_taken: u32, actions: &mut [u32]) {
        let n = self.board.n;
        for ((state, goal), action) in states
            .chunks_exact(n + 2)
            .zip(goals.chunks_exact(n))
            .zip(actions.iter_mut())
        {
            *action = self.action(
                &state[..n],
                state[n] as usize,
                state[n + 1] as usize,
                goal,
                steps_taken,
            );
        }
    }
}
