//! Exact success ceilings of DigitFlip: the best success rate any policy can reach under the
//! env's reset distribution, by finite-horizon dynamic programming (`igoal ceiling`).
//!
//! # What is counted
//!
//! Exactly what the env counts (`src/env/digit_flip/kernel.rs`, the step kernel):
//!
//! - reset: digits `v`, agent cursor `p`, adversary cursor `q` uniform and independent, the
//!   goal `g` uniform and redrawn until `g != v` (so the start is never the goal);
//! - one step: the agent's FLIP (`v[p] += 1 mod (r + 1)`) or MOVE (`p += 1 mod n`); if then
//!   `v == g` the step succeeds and the adversary does not act; otherwise the adversary acts
//!   at `q` (random: a fair coin between FLIP and MOVE, drawn per step whatever the state;
//!   competent: FLIP unless `v[q]` already is the anti-goal digit, else MOVE) and the step
//!   succeeds if its move completes the goal;
//! - truncation after `max_steps` agent steps without success: a success on the last step
//!   counts.
//!
//! # The state the DP runs over
//!
//! The dynamics depend on the digits only through their differences to the goal,
//! `d_i = (g_i - v_i) mod (r + 1)` (a FLIP lowers `d_i` by one, success is `d = 0`, the
//! competent adversary moves where `d_q` is `r` (anti-goal `farthest`, `g + 1`) or
//! `floor((r + 1) / 2)` (`halfway`)), and they commute with rotating every position, so the
//! DP's state is `d` read from the agent's cursor (`d'_i = d_{(p + i) mod n}`) and the
//! adversary's offset `(q - p) mod n` (dropped without an adversary): `(r + 1)^n n` states
//! per layer against an adversary, `(r + 1)^n` without. The reset distribution is uniform
//! over these states with `d != 0`: `d` is uniform over the nonzero vectors whatever `v`,
//! and the rotation and offset are uniform because `p` and `q` are.
//!
//! The DP layer `t` holds, for each state with `t` agent steps left, the best success
//! probability and, beside it, `E[T 1{success}]` (`T` the steps to success) of the policy
//! that attains it, ties between FLIP and MOVE broken toward the shorter successful
//! episodes, then toward the greedy action. The greedy solver
//! ([`optimal_action`](crate::env::digit_flip::optimal_action): flip while the digit under
//! the cursor differs from the goal, else move; optimal without an adversary) is evaluated
//! exactly in the same pass. One pass to the largest limit gives every smaller limit too.
//!
//! Above [`MAX_EXACT_STATES`] states per layer (memory: eight `f64` arrays of that size,
//! 2 GiB) the tool falls back to Monte Carlo: it steps igoal's own DigitFlip batch with the
//! greedy solver and reports the greedy value with a 95% Wilson interval; the optimum is
//! then not known (the greedy value is a lower bound on it). Each result says which method
//! gave it.
//!
//! Results do not depend on the thread count: every state of a layer is computed on its
//! own from the previous layer, and sums are taken over fixed chunks in a fixed order.
//!
//! # Learned adversaries and CLEVR-Play
//!
//! Against a `snapshot:FILE` or `pool:DIR` adversary (acting greedily on its mirrored rows,
//! as in training and evaluation) the reduced state does not apply: `table` runs the DP
//! over the full state, one goal at a time, on an action table the network fills in first
//! (bounded by [`MAX_TABLE_STATES`] starts per member; Monte Carlo above it). A pool's
//! greedy value is the exact mean over its members; its optimum, the mean of the members'
//! optima, is an upper bound (the result's `note` says so). `clevr-play` has no DP: `clevr`
//! steps the env with its scripted controller, a lower bound.

use rayon::prelude::*;

#[cfg(feature = "python")]
mod clevr;
mod table;

#[cfg(feature = "python")]
pub use clevr::{NOTE as CLEVR_NOTE, scripted_monte_carlo};

use crate::algo::policy::LoadedAdversary;
use crate::config_enum::{ConfigName, config_enum};
use crate::env::BatchEnv;
use crate::env::adversary::{Adversary, AdversaryKind, AntiGoal};
use crate::env::digit_flip::{DigitFlip, DigitFlipConfig, ScriptedOptimal};
use crate::env::registry::{self, EnvId};
use crate::error::{Error, Result};

/// Largest DP layer (states) solved exactly; larger boards fall back to Monte Carlo.
/// DigitFlip(9,4) against an adversary has 5^9 * 9 = 17,578,125.
pub const MAX_EXACT_STATES: u64 = 1 << 25;
/// Largest full-state DP (starts `(v, g, p, q)` with `v != g`, per pool member) solved
/// exactly against a snapshot or pool adversary: (5,3) has 1024 * 1023 * 25 = 26,188,800.
pub const MAX_TABLE_STATES: u64 = 1 << 26;
/// Largest `states * max_steps` for which [`ExactPolicy`] keeps every layer's decisions.
pub const MAX_POLICY_DECISIONS: u64 = 1 << 30;
/// Monte Carlo episodes by default.
pub const DEFAULT_EPISODES: u64 = 100_000;
/// z of the reported two-sided 95% interval.
pub const Z95: f64 = 1.959_963_984_540_054;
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
/// Envs per Monte Carlo batch.
const MC_BATCH: u64 = 1 << 16;

config_enum! {
    /// How `igoal ceiling` computes its numbers.
    #[names = "kebab-case"]
    #[derive(Default)]
    pub enum MethodChoice {
        /// Exact DP where the state space is at most [`MAX_EXACT_STATES`], else Monte Carlo.
        #[default]
        Auto,
        /// Exact DP, or an error above the bound.
        Exact,
        /// Monte Carlo of the greedy solver in the env (no optimum).
        MonteCarlo,
    }
}

impl ConfigName for MethodChoice {
    const PARAMETER: &'static str = "ceiling method";
}

/// Which method gave a result.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    Exact,
    MonteCarlo,
}

/// Which step limits to evaluate.
#[derive(Clone, Debug, PartialEq)]
pub enum Limits {
    /// The env's default limit `n (r + 1) + n`.
    Default,
    /// These limits.
    Steps(Vec<u32>),
    /// These multiples of the default limit, rounded up.
    Multipliers(Vec<f64>),
}

/// The adversary `igoal ceiling` evaluates against: one a run can train or test with
/// (`none`, `random`, `competent`, `snapshot:FILE`, `pool:DIR`), or `worst`, the
/// adversary of the worst case (exact DP only; no run can face it: it acts on the DP's own
/// values).
#[derive(Clone, Debug, PartialEq)]
pub enum Opponent {
    Env(Adversary),
    /// After each agent step, FLIP or MOVE, whichever leaves the agent's best success
    /// probability lower: the optimum against it is the game's minimax value, what the best
    /// policy keeps against any adversary of the same actions and the most any policy gets
    /// against a perfect one.
    Worst,
}

impl From<Adversary> for Opponent {
    fn from(adversary: Adversary) -> Self {
        Opponent::Env(adversary)
    }
}

impl std::fmt::Display for Opponent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Opponent::Env(adversary) => adversary.fmt(f),
            Opponent::Worst => f.write_str("worst"),
        }
    }
}

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct Request {
    /// A DigitFlip id (`digitflip:N,R`, `easy`, `medium`, `hard`) or `clevr-play`.
    pub env: String,
    /// `none`, `random`, `competent`, `snapshot:FILE`, `pool:DIR` (not `policy`) or `worst`.
    pub adversary: Opponent,
    /// The competent adversary's target, and the goal a snapshot or pool adversary reads.
    pub anti_goal: AntiGoal,
    pub limits: Limits,
    pub method: MethodChoice,
    /// Monte Carlo episodes per limit.
    pub episodes: u64,
    /// Monte Carlo reset seed.
    pub seed: u64,
}

impl Request {
    pub fn new(env: &str, adversary: impl Into<Opponent>) -> Self {
        Request {
            env: env.to_string(),
            adversary: adversary.into(),
            anti_goal: AntiGoal::Farthest,
            limits: Limits::Default,
            method: MethodChoice::Auto,
            episodes: DEFAULT_EPISODES,
            seed: 0,
        }
    }
}

/// A Monte Carlo estimate of a success rate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Estimate {
    pub episodes: u64,
    pub successes: u64,
    /// Sum of the successful episodes' lengths.
    pub success_steps: u64,
}

impl Estimate {
    pub fn rate(&self) -> f64 {
        self.successes as f64 / self.episodes as f64
    }

    /// Mean length of the successful episodes (`None` without any).
    pub fn mean_length(&self) -> Option<f64> {
        (self.successes > 0).then(|| self.success_steps as f64 / self.successes as f64)
    }

    /// The Wilson score interval at `z` (1.96: 95%).
    pub fn wilson(&self, z: f64) -> [f64; 2] {
        crate::algo::eval::wilson(self.successes, self.episodes, z)
    }
}

/// One limit's ceiling.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Ceiling {
    /// The registry id, e.g. `digitflip:5,3`.
    pub env: String,
    pub adversary: String,
    /// The competent adversary's target (`None` for the others).
    pub anti_goal: Option<String>,
    pub max_steps: u32,
    pub default_max_steps: u32,
    /// `max_steps / default_max_steps`.
    pub multiplier: f64,
    pub method: Method,
    /// States per DP layer (what [`MAX_EXACT_STATES`] bounds); against a snapshot or pool,
    /// the full-state DP's starts (what [`MAX_TABLE_STATES`] bounds); 0 for CLEVR-Play
    /// (continuous: no DP).
    pub states: u64,
    /// The best success rate of any policy (exact DP only).
    pub optimum: Option<f64>,
    /// Mean length of the optimal policy's successful episodes (ties toward shorter ones).
    pub optimum_mean_length: Option<f64>,
    /// The greedy solver's success rate (exact, or the Monte Carlo mean).
    pub greedy: f64,
    /// Mean length of the greedy solver's successful episodes.
    pub greedy_mean_length: Option<f64>,
    /// Monte Carlo only: the 95% Wilson interval of `greedy`.
    pub greedy_ci95: Option<[f64; 2]>,
    /// Monte Carlo only: episodes, successes.
    pub estimate: Option<Estimate>,
    /// What the numbers are where the fields alone do not say it (snapshot and pool
    /// adversaries, CLEVR-Play's scripted controller); absent for DigitFlip's scripted
    /// adversaries.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// The adversary's behaviour in the DP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Model {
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
struct Board {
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
    fn new(n: usize, r: u32, model: Model) -> Option<Board> {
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

    fn states(&self) -> u64 {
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
struct ExactValues {
    optimum: f64,
    optimum_length: Option<f64>,
    greedy: f64,
    greedy_length: Option<f64>,
}

/// Runs the DP to the largest of `horizons`; returns the values at each of `horizons` and,
/// with `keep_policy`, the optimal decisions of every layer (bit set: FLIP).
fn solve(board: &Board, horizons: &[u32], keep_policy: bool) -> (Vec<ExactValues>, Vec<Vec<u64>>) {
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

/// A DigitFlip board and adversary the tool can evaluate, with the limits asked for.
struct Checked {
    config: DigitFlipConfig,
    adversary: Evaluated,
    limits: Vec<u32>,
}

/// How the adversary enters the DP.
enum Evaluated {
    /// A scripted one (or none): the reduced-state DP.
    Scripted(Model),
    /// A snapshot or pool: the full-state DP over each member's action table.
    Learned(LoadedAdversary),
}

fn model(adversary: AdversaryKind, anti_goal: AntiGoal, r: u32) -> Model {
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

/// The step limits `limits` names for an env whose default limit is `default`.
fn step_limits(limits: &Limits, default: u32) -> Result<Vec<u32>> {
    let limits = match limits {
        Limits::Default => vec![default],
        Limits::Steps(steps) => steps.clone(),
        Limits::Multipliers(multipliers) => multipliers
            .iter()
            .map(|&multiplier| {
                if !(multiplier.is_finite() && multiplier > 0.0) {
                    return Err(Error::parameter(
                        "ceiling limit multiplier",
                        format!("{multiplier} is not a positive number; use e.g. 1.5"),
                    ));
                }
                let steps = (multiplier * default as f64).ceil();
                if steps > u32::MAX as f64 {
                    return Err(Error::parameter(
                        "ceiling limit multiplier",
                        format!("{multiplier} x {default} steps does not fit a step limit"),
                    ));
                }
                Ok(steps as u32)
            })
            .collect::<Result<_>>()?,
    };
    if limits.is_empty() {
        return Err(Error::parameter(
            "ceiling max_steps",
            "no step limit given; name at least one",
        ));
    }
    if limits.contains(&0) {
        return Err(Error::parameter(
            "ceiling max_steps",
            "a step limit of 0 truncates every episode before it starts; use >= 1",
        ));
    }
    Ok(limits)
}

fn check_episodes(request: &Request) -> Result<()> {
    if request.method != MethodChoice::Exact && request.episodes == 0 {
        return Err(Error::parameter(
            "ceiling episodes",
            "0 Monte Carlo episodes estimate nothing; use >= 1",
        ));
    }
    Ok(())
}

fn check(request: &Request, n: usize, r: u32) -> Result<Checked> {
    let adversary = env_adversary(request)?;
    // The worst case acts with the adversary's cursor and actions, as the random one does.
    let kind = adversary.map_or(AdversaryKind::Random, Adversary::kind);
    let mut config = DigitFlipConfig::new(n, r);
    config.adversary = kind;
    config.anti_goal = request.anti_goal;
    config
        .validate()
        .map_err(|error| Error::env_id(&request.env, error.to_string()))?;
    let limits = step_limits(&request.limits, DigitFlipConfig::default_max_steps(n, r))?;
    check_episodes(request)?;
    let adversary = match (adversary, kind) {
        (None, _) => Evaluated::Scripted(Model::Worst),
        (Some(adversary), AdversaryKind::Policy) => {
            let spec = DigitFlip::new(config.clone(), 1)?.spec().clone();
            let loaded = LoadedAdversary::load(adversary, &spec)?
                .expect("snapshots and pools load networks");
            Evaluated::Learned(loaded)
        }
        (Some(_), kind) => Evaluated::Scripted(model(kind, request.anti_goal, r)),
    };
    Ok(Checked {
        adversary,
        config,
        limits,
    })
}

/// The adversary `igoal ceiling --adversary` names: what a run config takes (`none`,
/// `random`, `competent`, `snapshot:FILE`, `pool:DIR`), a bare `FILE.safetensors` as
/// `snapshot:FILE`, and `worst`.
pub fn parse_adversary(text: &str) -> Result<Opponent> {
    if text == "worst" {
        return Ok(Opponent::Worst);
    }
    if !text.contains(':') && text.ends_with(".safetensors") {
        return Ok(Adversary::Snapshot(text.into()).into());
    }
    Ok(Opponent::Env(text.parse()?))
}

/// The request's env adversary (`None` for the worst case), refusing `policy`, which names
/// no network.
fn env_adversary(request: &Request) -> Result<Option<&Adversary>> {
    match &request.adversary {
        Opponent::Env(Adversary::Policy) => Err(Error::parameter(
            "ceiling adversary",
            "`policy` names no network and cannot be evaluated; use none, random, competent, \
             snapshot:FILE, pool:DIR or worst",
        )),
        Opponent::Env(adversary) => Ok(Some(adversary)),
        Opponent::Worst => Ok(None),
    }
}

/// `states` as the messages write it.
fn count(states: u64) -> String {
    if states == u64::MAX {
        "more than 2^64".to_string()
    } else {
        states.to_string()
    }
}

/// The ceilings a request asks for, one per step limit, in the order given.
pub fn ceilings(request: &Request) -> Result<Vec<Ceiling>> {
    let (n, r) = match registry::parse(&request.env)? {
        EnvId::DigitFlip { n, r } => (n, r),
        #[cfg(feature = "python")]
        EnvId::ClevrPlay => return clevr::ceilings(request),
        #[cfg(feature = "python")]
        EnvId::ClevrLanguage => {
            return Err(Error::env_id(
                &request.env,
                "`igoal ceiling` evaluates clevr-play (the low level, by Monte Carlo of its \
                 scripted controller) but not clevr-play:language, which has no scripted \
                 high-level policy; use clevr-play",
            ));
        }
        _ => {
            return Err(Error::env_id(
                &request.env,
                "`igoal ceiling` evaluates DigitFlip (digitflip:N,R or easy, medium, hard) \
                 and clevr-play only; other envs have no ceiling here",
            ));
        }
    };
    let checked = check(request, n, r)?;
    let config = &checked.config;
    let (states, bound, members) = match &checked.adversary {
        Evaluated::Scripted(model) => (
            Board::new(n, r, *model)
                .as_ref()
                .map_or(u64::MAX, Board::states),
            MAX_EXACT_STATES,
            None,
        ),
        Evaluated::Learned(loaded) => (
            table::full_states(n, r).unwrap_or(u64::MAX),
            MAX_TABLE_STATES,
            Some(loaded.members().len()),
        ),
    };
    let exact = match request.method {
        MethodChoice::Auto => states <= bound,
        MethodChoice::Exact if states <= bound => true,
        MethodChoice::Exact => {
            return Err(Error::parameter(
                "ceiling method",
                format!(
                    "{} has {} DP states per layer against `{}`, above the exact bound {bound}{}; \
                     use --method auto or monte-carlo",
                    config.id(),
                    count(states),
                    request.adversary,
                    match &checked.adversary {
                        Evaluated::Scripted(_) => String::new(),
                        Evaluated::Learned(_) => format!(" ({})", table_cost(n, r, states)),
                    }
                ),
            ));
        }
        MethodChoice::MonteCarlo => false,
    };
    if !exact && request.adversary == Opponent::Worst {
        return Err(Error::parameter(
            "ceiling adversary",
            format!(
                "the worst case acts on the exact DP's values, and {} {}; use --method \
                 exact on a board within the bound (states per layer: (r + 1)^n n)",
                config.id(),
                if states <= bound {
                    "was asked for by Monte Carlo".to_string()
                } else {
                    format!(
                        "has {} DP states per layer, above the bound {bound}",
                        count(states)
                    )
                }
            ),
        ));
    }
    let default = DigitFlipConfig::default_max_steps(n, r);
    let note = match (&checked.adversary, exact) {
        (Evaluated::Learned(_), true) if members > Some(1) => Some(format!(
            "pool of {} members, one drawn per episode: greedy is exact against the pool \
             (the mean over members); optimum is the mean of each member's optimum, an upper \
             bound against the pool (an agent told the member it faces)",
            members.unwrap_or(0)
        )),
        (Evaluated::Learned(_), true) => Some(
            "the snapshot acting greedily on its mirrored rows, tabulated over every full \
             state (v, g, p, q)"
                .to_string(),
        ),
        (Evaluated::Learned(_), false) => Some(format!(
            "Monte Carlo of the greedy solver against the network(s) in the env: a lower \
             bound on the optimum (the exact DP would take {})",
            table_cost(n, r, states)
        )),
        (Evaluated::Scripted(_), _) => None,
    };
    let base = |max_steps: u32| Ceiling {
        env: config.id(),
        adversary: request.adversary.to_string(),
        anti_goal: matches!(
            config.adversary,
            AdversaryKind::Competent | AdversaryKind::Policy
        )
        .then(|| config.anti_goal.name().to_string()),
        max_steps,
        default_max_steps: default,
        multiplier: max_steps as f64 / default as f64,
        method: if exact {
            Method::Exact
        } else {
            Method::MonteCarlo
        },
        states,
        optimum: None,
        optimum_mean_length: None,
        greedy: 0.0,
        greedy_mean_length: None,
        greedy_ci95: None,
        estimate: None,
        note: note.clone(),
    };
    let exact_ceiling = |max_steps: u32, values: ExactValues| Ceiling {
        optimum: Some(values.optimum),
        optimum_mean_length: values.optimum_length,
        greedy: values.greedy,
        greedy_mean_length: values.greedy_length,
        ..base(max_steps)
    };
    if !exact {
        let loaded = match &checked.adversary {
            Evaluated::Learned(loaded) => Some(loaded),
            Evaluated::Scripted(_) => None,
        };
        return checked
            .limits
            .iter()
            .map(|&max_steps| {
                let estimate = greedy_against(config, loaded, max_steps, request)?;
                Ok(Ceiling {
                    greedy: estimate.rate(),
                    greedy_mean_length: estimate.mean_length(),
                    greedy_ci95: Some(estimate.wilson(Z95)),
                    estimate: Some(estimate),
                    ..base(max_steps)
                })
            })
            .collect();
    }
    let values = match &checked.adversary {
        Evaluated::Scripted(model) => {
            let board = Board::new(n, r, *model).expect("within the exact bound");
            solve(&board, &checked.limits, false).0
        }
        Evaluated::Learned(loaded) => {
            let env = DigitFlip::new(config.clone(), 1)?;
            let per_member = table::solve(
                config,
                env.spec(),
                env.codec(),
                loaded.members(),
                &checked.limits,
            )?;
            pool_values(&per_member)
        }
    };
    Ok(checked
        .limits
        .iter()
        .zip(values)
        .map(|(&max_steps, values)| exact_ceiling(max_steps, values))
        .collect())
}

/// What the full-state DP of `states` starts would take, for the messages.
fn table_cost(n: usize, r: u32, states: u64) -> String {
    let per_goal = (r as u64 + 1)
        .checked_pow(n as u32)
        .and_then(|digits| digits.checked_mul((n * n) as u64));
    let mib = |bytes: f64| format!("{:.1} MiB", bytes / (1u64 << 20) as f64);
    format!(
        "{} network evaluations and, per goal solved (one per thread), {} states of 65 \
         bytes: {}; {} for the whole action table and DP layers at once",
        count(states),
        per_goal.map_or("more than 2^64".to_string(), |s| s.to_string()),
        per_goal.map_or("too much".to_string(), |s| mib(s as f64 * 65.0)),
        if states == u64::MAX {
            "too much".to_string()
        } else {
            format!("{:.1} GiB", states as f64 * 65.0 / (1u64 << 30) as f64)
        }
    )
}

/// The values against a pool drawn uniformly per episode from per-member values: success
/// rates are means over members (exact for a fixed policy such as the greedy solver; for
/// the optimum, an upper bound: each member's optimal policy differs), lengths the pooled
/// `E[T 1{success}] / P(success)`.
fn pool_values(per_member: &[Vec<ExactValues>]) -> Vec<ExactValues> {
    let members = per_member.len() as f64;
    (0..per_member[0].len())
        .map(|h| {
            let mut sums = [0.0; 4];
            for member in per_member {
                let values = &member[h];
                sums[0] += values.optimum;
                sums[1] += values.optimum * values.optimum_length.unwrap_or(0.0);
                sums[2] += values.greedy;
                sums[3] += values.greedy * values.greedy_length.unwrap_or(0.0);
            }
            let length = |value: f64, length: f64| (value > 0.0).then(|| length / value);
            ExactValues {
                optimum: sums[0] / members,
                optimum_length: length(sums[0], sums[1]),
                greedy: sums[2] / members,
                greedy_length: length(sums[2], sums[3]),
            }
        })
        .collect()
}

/// The greedy solver's Monte Carlo estimate against the request's adversary: a scripted
/// one in the kernel, or `loaded` installed as the env's policy adversary.
fn greedy_against(
    config: &DigitFlipConfig,
    loaded: Option<&LoadedAdversary>,
    max_steps: u32,
    request: &Request,
) -> Result<Estimate> {
    let greedy = ScriptedOptimal {
        n: config.n,
        state_len: config.n + 2,
    };
    monte_carlo_against(
        config,
        loaded,
        max_steps,
        request.episodes,
        request.seed,
        |states, goals, _, actions| greedy.act_rows(states, goals, actions),
    )
}

/// Steps `env` (just reset) with `act(states, goals, steps_taken, actions)` for up to
/// `max_steps` steps and adds the first episode of each env to `estimate`, as the env
/// reports it (`terminated`: success). An env neither ended nor truncated by then is an
/// error naming `id`.
pub(crate) fn first_episodes<B: BatchEnv>(
    env: &mut B,
    max_steps: u32,
    estimate: &mut Estimate,
    mut act: impl FnMut(&[B::Element], &[B::Element], u32, &mut [u32]),
) -> Result<()>
where
    B::Element: Default + Clone,
{
    let num_envs = env.num_envs();
    let spec = env.spec().clone();
    let mut states = vec![B::Element::default(); num_envs * spec.state_len];
    let mut goals = vec![B::Element::default(); num_envs * spec.goal_len];
    let mut actions = vec![0u32; num_envs];
    let mut done = vec![false; num_envs];
    let mut left = num_envs;
    for step in 1..=max_steps {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        act(&states, &goals, step - 1, &mut actions);
        env.step(&actions)?;
        let (terminated, truncated) = (env.terminated(), env.truncated());
        for index in 0..num_envs {
            if !done[index] && (terminated[index] || truncated[index]) {
                done[index] = true;
                left -= 1;
                if terminated[index] {
                    estimate.successes += 1;
                    estimate.success_steps += step as u64;
                }
            }
        }
        if left == 0 {
            break;
        }
    }
    if left != 0 {
        return Err(Error::Message(format!(
            "{}: {left} episodes neither ended nor were truncated after {max_steps} steps",
            spec.id
        )));
    }
    estimate.episodes += num_envs as u64;
    Ok(())
}

/// Steps igoal's DigitFlip batch (`config`'s board and adversary, limit `max_steps`) with
/// `act(states, goals, steps_taken, actions)` for the first episode of each of `episodes`
/// envs (batches of up to 65,536 envs, batch `b` reset with seed `seed + b`), and counts
/// successes as the env reports them (`terminated`).
pub fn monte_carlo(
    config: &DigitFlipConfig,
    max_steps: u32,
    episodes: u64,
    seed: u64,
    act: impl FnMut(&[u8], &[u8], u32, &mut [u32]),
) -> Result<Estimate> {
    monte_carlo_against(config, None, max_steps, episodes, seed, act)
}

/// [`monte_carlo`] with `loaded`, where given, installed as each batch's policy adversary
/// (`config.adversary` must then be `policy`), drawing from seed `seed + b`.
pub fn monte_carlo_against(
    config: &DigitFlipConfig,
    loaded: Option<&LoadedAdversary>,
    max_steps: u32,
    episodes: u64,
    seed: u64,
    mut act: impl FnMut(&[u8], &[u8], u32, &mut [u32]),
) -> Result<Estimate> {
    let mut config = config.clone();
    config.max_steps = Some(max_steps);
    config.validate()?;
    let mut estimate = Estimate {
        episodes: 0,
        successes: 0,
        success_steps: 0,
    };
    let mut batch = 0u64;
    while estimate.episodes < episodes {
        let num_envs = (episodes - estimate.episodes).min(MC_BATCH) as usize;
        let mut env = DigitFlip::new(config.clone(), num_envs)?;
        if let Some(loaded) = loaded {
            loaded.install(&mut env, seed.wrapping_add(batch))?;
        }
        env.reset(seed.wrapping_add(batch));
        first_episodes(&mut env, max_steps, &mut estimate, &mut act)?;
        batch += 1;
    }
    Ok(estimate)
}

/// The greedy solver's success in igoal's env, by [`monte_carlo`].
pub fn greedy_monte_carlo(
    config: &DigitFlipConfig,
    max_steps: u32,
    episodes: u64,
    seed: u64,
) -> Result<Estimate> {
    let greedy = ScriptedOptimal {
        n: config.n,
        state_len: config.n + 2,
    };
    monte_carlo(
        config,
        max_steps,
        episodes,
        seed,
        |states, goals, _, actions| greedy.act_rows(states, goals, actions),
    )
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
