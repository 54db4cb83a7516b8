//! Monte Carlo in igoal's own env: the one counting loop over first episodes
//! ([`first_episodes`], which CLEVR-Play's scripted controller uses too), DigitFlip batches
//! with any acting closure ([`monte_carlo`], [`monte_carlo_against`]) and the greedy
//! solver's estimate against a scripted or learned adversary ([`greedy_monte_carlo`],
//! [`greedy_monte_carlo_against`]).

use crate::algo::policy::LoadedAdversary;
use crate::env::BatchEnv;
use crate::env::digit_flip::{DigitFlip, DigitFlipConfig, ScriptedOptimal};
use crate::error::{Error, Result};

use super::Estimate;

/// Envs per Monte Carlo batch.
const MC_BATCH: u64 = 1 << 16;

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
    greedy_monte_carlo_against(config, None, max_steps, episodes, seed)
}

/// [`greedy_monte_carlo`] against `loaded`, where given, installed as each batch's policy
/// adversary (a scripted adversary acts in the kernel otherwise), by [`monte_carlo_against`].
pub fn greedy_monte_carlo_against(
    config: &DigitFlipConfig,
    loaded: Option<&LoadedAdversary>,
    max_steps: u32,
    episodes: u64,
    seed: u64,
) -> Result<Estimate> {
    let greedy = ScriptedOptimal {
        n: config.n,
        state_len: config.n + 2,
    };
    monte_carlo_against(
        config,
        loaded,
        max_steps,
        episodes,
        seed,
        |states, goals, _, actions| greedy.act_rows(states, goals, actions),
    )
}
