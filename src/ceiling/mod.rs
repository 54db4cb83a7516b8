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
//!   competent: FLIP unless `v[q]` already is the anti-goal digit, else MOVE; worst, which
//!   no run can face: whichever leaves the agent the lower success probability, so the
//!   optimum is the game's minimax value) and the step succeeds if its move completes the
//!   goal;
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
//!
//! Files: this one holds the request, its checks and [`ceilings`], which picks the method;
//! `dp.rs` the reduced-state DP and [`ExactPolicy`]; `table.rs` the full-state DP against a
//! network; `monte_carlo.rs` the Monte Carlo estimates in the env (one counting loop);
//! `clevr.rs` CLEVR-Play.

#[cfg(feature = "python")]
mod clevr;
mod dp;
mod monte_carlo;
mod table;

#[cfg(feature = "python")]
pub use clevr::{NOTE as CLEVR_NOTE, scripted_monte_carlo};
pub use dp::ExactPolicy;
pub(crate) use dp::prefer_flip;
use dp::{Board, ExactValues, Model, model, solve};
pub use monte_carlo::{
    greedy_monte_carlo, greedy_monte_carlo_against, monte_carlo, monte_carlo_against,
};

use crate::algo::policy::LoadedAdversary;
use crate::config_enum::{ConfigName, config_enum};
use crate::env::BatchEnv;
use crate::env::adversary::{Adversary, AdversaryKind, AntiGoal};
use crate::env::digit_flip::{DigitFlip, DigitFlipConfig};
use crate::env::registry::{EnvId, EnvKind};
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
    pub env: EnvId,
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
    pub fn new(env: &EnvId, adversary: impl Into<Opponent>) -> Self {
        Request {
            env: env.clone(),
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
        .map_err(|error| Error::env_id(request.env.as_str(), error.to_string()))?;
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
pub(super) fn env_adversary(request: &Request) -> Result<Option<&Adversary>> {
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
    let (n, r) = match request.env.kind() {
        EnvKind::DigitFlip { n, r } => (n, r),
        #[cfg(feature = "python")]
        EnvKind::ClevrPlay => return clevr::ceilings(request),
        #[cfg(feature = "python")]
        EnvKind::ClevrLanguage => {
            return Err(Error::env_id(
                request.env.as_str(),
                "`igoal ceiling` evaluates clevr-play (the low level, by Monte Carlo of its \
                 scripted controller) but not clevr-play:language, which has no scripted \
                 high-level policy; use clevr-play",
            ));
        }
        #[cfg(not(feature = "python"))]
        EnvKind::ClevrPlay | EnvKind::ClevrLanguage => {
            return Err(crate::env::registry::clevr_play_needs_python(
                request.env.as_str(),
            ));
        }
        EnvKind::BitFlip { .. } => {
            return Err(Error::env_id(
                request.env.as_str(),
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
    if request.adversary == Opponent::Worst
        && (states > bound || request.method == MethodChoice::MonteCarlo)
    {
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
                let estimate = greedy_monte_carlo_against(
                    config,
                    loaded,
                    max_steps,
                    request.episodes,
                    request.seed,
                )?;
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
