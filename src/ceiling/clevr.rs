//! CLEVR-Play's ceiling by Monte Carlo: the scripted controller
//! ([`ScriptedGreedy`](crate::env::clevr_play::ScriptedGreedy), the compass action toward
//! the goal) stepped in igoal's own CLEVR-Play batch against the requested adversary, its
//! success rate with a 95% Wilson interval and mean successful length. The state is
//! continuous, so there is no DP and no optimum: the controller's value is a lower bound on
//! it, and each result says so.
//!
//! Batch `b` of up to [`BATCH`] envs is reset with seed `seed + b` (a snapshot or pool
//! adversary installed with that seed too) and counts each env's first episode, so the
//! result depends on the seed and the episode count, not on the thread count (the env's
//! own guarantee).

use super::monte_carlo::first_episodes;
use super::{Ceiling, Estimate, Method, MethodChoice, Request, Z95, check_episodes, step_limits};
use crate::algo::policy::LoadedAdversary;
use crate::config_enum::ConfigName;
use crate::env::clevr_play::{self, DEFAULT_MAX_STEPS, ScriptedGreedy};
use crate::env::registry::{self, EnvOptions};
use crate::env::{AdversaryKind, BatchEnv};
use crate::error::{Error, Result};

/// Envs per Monte Carlo batch.
const BATCH: u64 = 1024;

/// What every CLEVR-Play result says it is.
pub const NOTE: &str = "scripted controller (lower bound): Monte Carlo of the compass action \
                        toward the goal in the env; CLEVR-Play has no exact DP";

pub(super) fn ceilings(request: &Request) -> Result<Vec<Ceiling>> {
    if request.method == MethodChoice::Exact {
        return Err(Error::parameter(
            "ceiling method",
            "clevr-play has a continuous state and no exact DP; use --method auto or \
             monte-carlo (Monte Carlo of the scripted controller)",
        ));
    }
    let Some(adversary) = super::env_adversary(request)? else {
        return Err(Error::parameter(
            "ceiling adversary",
            "clevr-play has a continuous state and no DP, so no worst case; use none, random, \
             competent, snapshot:FILE or pool:DIR (Monte Carlo of the scripted controller)",
        ));
    };
    clevr_play::check_anti_goal(request.anti_goal)?;
    let limits = step_limits(&request.limits, DEFAULT_MAX_STEPS)?;
    check_episodes(request)?;
    let options = |max_steps: u32| EnvOptions {
        adversary: adversary.clone(),
        anti_goal: request.anti_goal,
        max_steps: Some(max_steps),
        ..EnvOptions::default()
    };
    let spec = registry::spec(&request.env, &options(DEFAULT_MAX_STEPS))?;
    let loaded = LoadedAdversary::load(adversary, &spec)?;
    limits
        .iter()
        .map(|&max_steps| {
            let estimate = scripted_monte_carlo(
                &options(max_steps),
                loaded.as_ref(),
                request.episodes,
                request.seed,
            )?;
            Ok(Ceiling {
                env: clevr_play::ID.to_string(),
                adversary: request.adversary.to_string(),
                anti_goal: matches!(
                    spec.adversary,
                    AdversaryKind::Competent | AdversaryKind::Policy
                )
                .then(|| request.anti_goal.name().to_string()),
                max_steps,
                default_max_steps: DEFAULT_MAX_STEPS,
                multiplier: max_steps as f64 / DEFAULT_MAX_STEPS as f64,
                method: Method::MonteCarlo,
                states: 0,
                optimum: None,
                optimum_mean_length: None,
                greedy: estimate.rate(),
                greedy_mean_length: estimate.mean_length(),
                greedy_ci95: Some(estimate.wilson(Z95)),
                estimate: Some(estimate),
                note: Some(NOTE.to_string()),
            })
        })
        .collect()
}

/// The scripted controller's first episodes in `clevr-play` built with `options` (its
/// `max_steps` the limit), `loaded` installed where given: `episodes` of them in batches of
/// up to [`BATCH`] envs, batch `b` reset with seed `seed + b`.
pub fn scripted_monte_carlo(
    options: &EnvOptions,
    loaded: Option<&LoadedAdversary>,
    episodes: u64,
    seed: u64,
) -> Result<Estimate> {
    let max_steps = options.max_steps.unwrap_or(DEFAULT_MAX_STEPS);
    let mut estimate = Estimate {
        episodes: 0,
        successes: 0,
        success_steps: 0,
    };
    let controller = ScriptedGreedy;
    let mut env = None;
    let mut batch = 0u64;
    while estimate.episodes < episodes {
        let num_envs = (episodes - estimate.episodes).min(BATCH) as usize;
        // One batch (one physics kernel) serves every full batch; the last may be smaller.
        let reuse = matches!(&env, Some(env) if BatchEnv::num_envs(env) == num_envs);
        if !reuse {
            env = Some(registry::make_clevr_play(
                &registry::EnvKind::ClevrPlay.into(),
                num_envs,
                options,
            )?);
        }
        let env = env.as_mut().expect("built above");
        if let Some(loaded) = loaded {
            loaded.install(env, seed.wrapping_add(batch))?;
        }
        env.reset(seed.wrapping_add(batch));
        first_episodes(
            env,
            max_steps,
            &mut estimate,
            |states, goals, _, actions| controller.act_rows(states, goals, actions),
        )?;
        batch += 1;
    }
    Ok(estimate)
}
