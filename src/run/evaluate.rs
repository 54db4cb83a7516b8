//! `igoal eval`: one snapshot's greedy success rate on any env whose rows it reads, against
//! any adversary that env supports. It is a run's evaluation, not a second one: the
//! evaluation batch every run builds ([`super::seeds`]), played by the trainer's
//! [`Evaluator`](crate::algo::Evaluator), with the first layer sparse or dense as training
//! chose. Given a run's env, test adversary, episodes and evaluation seed, the final
//! snapshot's figure is the run's final evaluation, bit for bit (a `pool:DIR` test
//! adversary excepted after the run's first evaluation: its draws go on from one
//! evaluation to the next).

use std::path::PathBuf;

use super::config::MAX_EVAL_EPISODES;
use super::seeds::eval_batch;
use crate::algo::eval::evaluate_network;
use crate::algo::policy::{self, FrozenPolicy, LoadedAdversary, PolicyMeta};
use crate::algo::trainer::sparse_first_layer;
use crate::algo::{EvalConfig, EvalCounts, SparseInput};
use crate::env::BatchEnv;
use crate::env::registry::{self, EnvId, EnvKind, EnvOptions};
use crate::error::{Error, Result};

/// z of the two-sided 95% interval reported with the success rate.
const Z95: f64 = 1.959_963_984_540_054;

/// What `igoal eval` evaluates: a snapshot, the env and its options (the adversary among
/// them), the test episodes and their seed.
#[derive(Clone, Debug)]
pub struct SnapshotEvalRequest {
    pub snapshot: PathBuf,
    /// Registry id, e.g. `digitflip:5,3`.
    pub env: EnvId,
    pub options: EnvOptions,
    pub episodes: usize,
    /// Seed of the test episodes; a run's is `eval.seed` ([`EvalConfig::default`]'s unless
    /// its config set one).
    pub seed: u64,
}

impl SnapshotEvalRequest {
    /// A request for `episodes` test episodes of `env` with the run's default test seed.
    pub fn new(snapshot: impl Into<PathBuf>, env: &EnvId, episodes: usize) -> Self {
        SnapshotEvalRequest {
            snapshot: snapshot.into(),
            env: env.clone(),
            options: EnvOptions::default(),
            episodes,
            seed: EvalConfig::default().seed,
        }
    }
}

/// What `igoal eval` reports (its `--json` object).
#[derive(Clone, Debug, serde::Serialize)]
pub struct SnapshotEval {
    pub snapshot: PathBuf,
    pub env: String,
    pub adversary: String,
    /// The env's step limit in these episodes.
    pub max_steps: u32,
    pub seed: u64,
    pub episodes: u64,
    pub successes: u64,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// The 95% Wilson score interval of the success rate.
    pub success_rate_ci95: [f64; 2],
    /// Mean length of the successful episodes (`null` without any).
    pub mean_success_length: Option<f64>,
    /// What the snapshot records of its training.
    pub trained: PolicyMeta,
}

/// Checks the request's sizes before anything is built: 1 to [`MAX_EVAL_EPISODES`] episodes.
fn check_episodes(episodes: usize) -> Result<()> {
    if episodes == 0 {
        return Err(Error::parameter(
            "--episodes",
            "0; play at least 1 test episode",
        ));
    }
    if episodes > MAX_EVAL_EPISODES {
        return Err(Error::parameter(
            "--episodes",
            format!(
                "{episodes} exceeds the limit of {MAX_EVAL_EPISODES} test episodes per \
                 evaluation"
            ),
        ));
    }
    Ok(())
}

/// Plays `request.episodes` greedy test episodes of the snapshot on the env: errors name an
/// unknown env, a snapshot whose input width or actions do not fit the env's rows, an
/// adversary the env does not take, and episodes of 0 or over [`MAX_EVAL_EPISODES`].
pub fn evaluate_snapshot(request: &SnapshotEvalRequest) -> Result<SnapshotEval> {
    check_episodes(request.episodes)?;
    let spec = registry::spec(&request.env, &request.options)?;
    let (network, meta) = policy::load_policy(&request.snapshot)?;
    let frozen = FrozenPolicy::freeze(
        &network,
        meta.encoding,
        request.snapshot.display().to_string(),
    );
    frozen.check_fits(&spec).map_err(|error| {
        Error::Message(format!(
            "{error}; evaluate it on an env of the rows it was trained on (`{}`)",
            meta.env_id
        ))
    })?;
    let adversary = LoadedAdversary::load(&request.options.adversary, &spec)?;
    let sparse = sparse_first_layer(&spec, SparseInput::default(), meta.encoding)?;
    // One generic call per env family, as a run's seeds are built: only the constructor
    // differs.
    fn on<B: BatchEnv>(
        make: fn(&EnvId, usize, &EnvOptions) -> Result<B>,
        request: &SnapshotEvalRequest,
        adversary: Option<&LoadedAdversary>,
        policy: &FrozenPolicy,
        sparse: bool,
    ) -> Result<EvalCounts> {
        let mut env = eval_batch(
            make,
            &request.env,
            request.episodes,
            &request.options,
            adversary,
            request.seed,
        )?;
        let (network, encoding) = (policy.network(), policy.encoding());
        evaluate_network(&mut env, network, encoding, sparse, request.seed)
    }
    macro_rules! evaluate_with {
        ($make:expr) => {
            on($make, request, adversary.as_ref(), &frozen, sparse)
        };
    }
    let counts = match request.env.kind() {
        EnvKind::DigitFlip { .. } => evaluate_with!(registry::make_digit_flip),
        EnvKind::BitFlip { .. } => evaluate_with!(registry::make_bit_flip),
        #[cfg(feature = "python")]
        EnvKind::ClevrPlay => evaluate_with!(registry::make_clevr_play),
        #[cfg(feature = "python")]
        EnvKind::ClevrLanguage => evaluate_with!(policy::make_clevr_language),
        #[cfg(not(feature = "python"))]
        EnvKind::ClevrPlay | EnvKind::ClevrLanguage => {
            Err(registry::clevr_play_needs_python(request.env.as_str()))
        }
    }?;
    let length = counts.mean_success_length();
    Ok(SnapshotEval {
        snapshot: request.snapshot.clone(),
        env: request.env.to_string(),
        adversary: request.options.adversary.to_string(),
        max_steps: spec.max_steps,
        seed: request.seed,
        episodes: counts.episodes,
        successes: counts.successes,
        success_rate: counts.success_rate(),
        success_rate_ci95: counts.wilson(Z95),
        mean_success_length: length.is_finite().then_some(length),
        trained: meta,
    })
}
