//! `ceiling`: DigitFlip's exact success ceilings and CLEVR-Play's Monte Carlo one
//! ([`igoal::ceiling::ceilings`], what `igoal ceiling` runs), with the CLI's options under
//! the same names and defaults (`adversary` as the CLI parses it: `snapshot:FILE`,
//! `pool:DIR` or a bare `FILE.safetensors` too). The
//! result is the very JSON `igoal ceiling --json` prints (one serde serialisation of
//! [`igoal::ceiling::Ceiling`]), so the two doors cannot disagree.

use igoal::ceiling::{DEFAULT_EPISODES, Limits, Request};
use pyo3::prelude::*;

use crate::error::to_py;

/// The ceilings of `env` against `adversary`, one per step limit, as a JSON list: the
/// output of `igoal ceiling ENV --json` for the same options. `max_steps` and
/// `limit_multiplier` are the CLI's comma-separated lists (at most one of them; neither:
/// the env's default limit).
#[pyfunction]
#[pyo3(signature = (env, adversary = "none", anti_goal = "farthest", max_steps = None,
    limit_multiplier = None, method = "auto", episodes = DEFAULT_EPISODES, seed = 0))]
#[allow(clippy::too_many_arguments)]
pub fn ceiling(
    py: Python<'_>,
    env: &str,
    adversary: &str,
    anti_goal: &str,
    max_steps: Option<Vec<u32>>,
    limit_multiplier: Option<Vec<f64>>,
    method: &str,
    episodes: u64,
    seed: u64,
) -> PyResult<String> {
    let limits = match (max_steps, limit_multiplier) {
        (Some(_), Some(_)) => {
            return Err(to_py(igoal::Error::parameter(
                "ceiling limits",
                "max_steps and limit_multiplier both given; name the step limits one way \
                 (`igoal ceiling` refuses --max-steps with --limit-multiplier too)",
            )));
        }
        (Some(steps), None) => Limits::Steps(steps),
        (None, Some(multipliers)) => Limits::Multipliers(multipliers),
        (None, None) => Limits::Default,
    };
    let request = Request {
        anti_goal: anti_goal.parse().map_err(to_py)?,
        limits,
        method: method.parse().map_err(to_py)?,
        episodes,
        seed,
        ..Request::new(
            &igoal::env::registry::parse(env).map_err(to_py)?,
            igoal::ceiling::parse_adversary(adversary).map_err(to_py)?,
        )
    };
    let ceilings = py
        .detach(|| igoal::ceiling::ceilings(&request))
        .map_err(to_py)?;
    Ok(igoal::output::number::to_json(&ceilings))
}
