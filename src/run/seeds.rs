//! A run's seeds trained in parallel (rayon across seeds; each seed deterministic on its
//! own) and what a run folder gets from them: `seeds.csv`, the success and TD-error curves
//! and figures, the snapshots and `summary.json` (the table in [`crate::run`]).

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::RunConfig;
use super::folder::{self, Stage, checkpoint_file, final_snapshot, taken_snapshot};
use super::metrics::MetricsLog;
use crate::algo::policy::{self, LoadedAdversary, PolicyMeta};
use crate::algo::{AlgoName, EvalPoint, IgoalTrainer, Learner, SeedRun, Trainer, driver};
use crate::checkpoint;
use crate::env::BatchEnv;
use crate::env::registry::{self, EnvId, EnvKind, EnvOptions};
use crate::error::{Error, Result};
use crate::figures::{Figure as _, LineFigure, Series};
use crate::output::{Curve, LongTable, counted, percentile_linear, write_atomic, write_curve_csv};

/// The per-evaluation columns of `seeds.csv`, in order (see [`EvalPoint`]).
pub const SEED_METRICS: [&str; 6] = [
    "success_rate",
    "mean_success_length",
    "mean_td_error",
    "chosen_td_error",
    "candidate_td_error",
    "ranked_fraction",
];

/// The [`SEED_METRICS`] of one evaluation, in order.
pub fn metric_values(point: &EvalPoint) -> Vec<f64> {
    point.metrics().to_vec()
}

/// The result of a run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    pub env: String,
    pub algo: AlgoName,
    /// The adversary of the training env (`igoal:latest` for IGOAL) and of every
    /// evaluation.
    pub train_adversary: String,
    pub test_adversary: String,
    pub seeds: Vec<u64>,
    /// Final success rate of each seed.
    pub final_success: Vec<f64>,
    pub median_final_success: f64,
    /// Env steps per second per seed (learning included).
    pub env_steps_per_second: Vec<f64>,
    pub gradient_steps: Vec<u64>,
    pub seconds: f64,
    pub out: Option<PathBuf>,
    /// Per seed, why it stopped before its planned steps (`null` when it did not).
    pub errors: Vec<Option<String>>,
    /// The snapshot files of the run folder, relative to it: each seed's final network,
    /// then IGOAL's snapshots taken during training (`snapshots/seed-K/step-T.safetensors`).
    pub snapshots: Vec<PathBuf>,
    /// The config's [`RunConfig::warnings`] (settings that make the run less than it looks,
    /// such as an evaluation interval past its steps); absent when there are none.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    #[serde(skip)]
    pub runs: Vec<SeedRun>,
}

impl RunSummary {
    /// The median success curve over seeds.
    pub fn success_curve(&self) -> Result<Curve> {
        Ok(self.table()?.curve("success_rate")?)
    }

    pub(super) fn table(&self) -> Result<LongTable> {
        let mut table = LongTable::new(&SEED_METRICS)?;
        for run in &self.runs {
            for point in &run.evals {
                table.push(run.seed, point.step, metric_values(point))?;
            }
        }
        Ok(table)
    }
}

/// Trains every seed of `config` and, with `out`, writes the run folder (checkpointing every
/// `checkpoint_interval` env steps). An incomplete run folder of the same config resumes
/// from its checkpoints; a complete one, or one of another config, is refused.
/// `progress(done, total)` receives env steps over all seeds.
pub fn run(
    config: &RunConfig,
    out: Option<&Path>,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<RunSummary> {
    run_observed(config, out, progress, &|_, _| ControlFlow::Continue(()))
}

/// [`run`], calling `on_eval(seed, point)` after each evaluation of each seed, from the
/// rayon worker training that seed (so it must not block on, or call into, anything that
/// needs the calling thread). `ControlFlow::Break` stops that seed early.
pub fn run_observed(
    config: &RunConfig,
    out: Option<&Path>,
    progress: &(dyn Fn(u64, u64) + Sync),
    on_eval: &(dyn Fn(u64, &EvalPoint) -> ControlFlow<()> + Sync),
) -> Result<RunSummary> {
    run_in(config, out, progress, on_eval, Stage::Run)
}

/// [`run_observed`] with `out` treated as `stage` says: a run of its own, or a stage of an
/// experiment (trained, or reloaded from its final checkpoints). `learner = "jax"` trains
/// the run as a population of one run ([`super::group`]).
pub(super) fn run_in(
    config: &RunConfig,
    out: Option<&Path>,
    progress: &(dyn Fn(u64, u64) + Sync),
    on_eval: &(dyn Fn(u64, &EvalPoint) -> ControlFlow<()> + Sync),
    stage: Stage,
) -> Result<RunSummary> {
    if config.learner == Learner::Jax {
        let run = super::group::GroupRun {
            config,
            out,
            progress,
            on_eval,
        };
        let outcome = super::group::group_in(&[run], stage).pop();
        let outcome = outcome.expect("a group answers for each of its runs");
        return outcome.unwrap_or_else(|panic| std::panic::resume_unwind(panic));
    }
    config.validate()?;
    // Snapshots and pools are read once here, and every seed's envs share their networks.
    let adversaries = RunAdversaries::load(config)?;
    if let Some(out) = out {
        folder::open(out, config, stage)?;
    }
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let prepared = Prepared::open(config, out, stage, progress, on_eval)?;
        let runs = prepared
            .seeds
            .par_iter()
            .map(|&seed| {
                train_seed(
                    config,
                    &adversaries,
                    seed,
                    out,
                    stage,
                    &|steps| prepared.tick(steps),
                    &|point| prepared.record(seed, point),
                )
            })
            .collect();
        prepared.finish(runs)
    }));
    record_failure(out, stage, &result);
    result.unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}

/// Records a failed (or panicked) training in the run folder `out`, as `status`.
pub(super) fn record_failure(
    out: Option<&Path>,
    stage: Stage,
    result: &std::thread::Result<Result<RunSummary>>,
) {
    if let Some(out) = out.filter(|_| stage != Stage::Reload) {
        folder::record_failure(out, result);
    }
}

/// A run whose folder is open, between training and writing: its seeds, its progress and
/// evaluation callbacks and its `metrics.jsonl`.
pub(super) struct Prepared<'a> {
    config: &'a RunConfig,
    out: Option<&'a Path>,
    stage: Stage,
    started: Instant,
    pub(super) seeds: Vec<u64>,
    log: Option<MetricsLog>,
    total: u64,
    done: AtomicU64,
    progress: &'a (dyn Fn(u64, u64) + Sync),
    on_eval: &'a (dyn Fn(u64, &EvalPoint) -> ControlFlow<()> + Sync),
}

impl<'a> Prepared<'a> {
    /// Opens `metrics.jsonl` and the event files of `out` from what its checkpoints cover
    /// on.
    pub(super) fn open(
        config: &'a RunConfig,
        out: Option<&'a Path>,
        stage: Stage,
        progress: &'a (dyn Fn(u64, u64) + Sync),
        on_eval: &'a (dyn Fn(u64, &EvalPoint) -> ControlFlow<()> + Sync),
    ) -> Result<Self> {
        let started = Instant::now();
        let seeds: Vec<u64> = (0..config.seeds as u64)
            .map(|k| config.first_seed + k)
            .collect();
        let log = match out.filter(|_| stage != Stage::Reload) {
            Some(out) => {
                let mut covered = Vec::with_capacity(seeds.len());
                for &seed in &seeds {
                    covered.push((seed, checkpointed_steps(config, out, seed)?));
                }
                let covered =
                    |seed: u64| covered.iter().find(|(s, _)| *s == seed).and_then(|c| c.1);
                Some(MetricsLog::open(out, &seeds, &covered)?)
            }
            None => None,
        };
        Ok(Prepared {
            config,
            out,
            stage,
            started,
            seeds,
            log,
            total: config.steps * config.seeds as u64,
            done: AtomicU64::new(0),
            progress,
            on_eval,
        })
    }

    /// `steps` more env steps of one of the run's seeds.
    pub(super) fn tick(&self, steps: u64) {
        let now = self.done.fetch_add(steps, Ordering::Relaxed) + steps;
        (self.progress)(now.min(self.total), self.total);
    }

    /// An evaluation of seed `seed`: into `metrics.jsonl`, then to the run's `on_eval`.
    pub(super) fn record(&self, seed: u64, point: &EvalPoint) -> ControlFlow<()> {
        if let Some(log) = &self.log {
            log.record(seed, point);
        }
        (self.on_eval)(seed, point)
    }

    /// The run's summary from its seeds' runs, and (but for a reload) its folder written
    /// and completed; a training that failed is recorded as the folder's stop.
    pub(super) fn finish(self, runs: Result<Vec<SeedRun>>) -> Result<RunSummary> {
        let Prepared {
            config,
            out,
            stage,
            started,
            seeds,
            log,
            ..
        } = self;
        let runs = match (runs, out) {
            (Ok(runs), _) => runs,
            (Err(error), None) => return Err(error),
            (Err(error), Some(out)) => {
                folder::record_stop(out, &error)?;
                return Err(error);
            }
        };
        write_run(config, out, stage, started, seeds, log.as_ref(), runs)
    }
}

/// The end of a run's training: its summary, its folder's outputs and status.
fn write_run(
    config: &RunConfig,
    out: Option<&Path>,
    stage: Stage,
    started: Instant,
    seeds: Vec<u64>,
    log: Option<&MetricsLog>,
    runs: Vec<SeedRun>,
) -> Result<RunSummary> {
    let final_success: Vec<f64> = runs
        .iter()
        .map(|run| {
            run.evals
                .last()
                .map_or(f64::NAN, |point| point.success_rate)
        })
        .collect();
    let mut sorted: Vec<f64> = final_success
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    sorted.sort_by(f64::total_cmp);
    let median_final_success = if sorted.is_empty() {
        f64::NAN
    } else {
        percentile_linear(&sorted, 0.5)
    };
    let summary = RunSummary {
        env: config.env.to_string(),
        algo: config.algo_name(),
        train_adversary: config.env_options.adversary.to_string(),
        test_adversary: config.eval.adversary.to_string(),
        final_success,
        median_final_success,
        env_steps_per_second: runs
            .iter()
            .map(|run| run.env_steps as f64 / run.seconds)
            .collect(),
        gradient_steps: runs.iter().map(|run| run.gradient_steps).collect(),
        seconds: started.elapsed().as_secs_f64(),
        seeds,
        out: out.map(Path::to_path_buf),
        errors: runs.iter().map(|run| run.error.clone()).collect(),
        snapshots: match out {
            Some(_) => runs
                .iter()
                .flat_map(|run| {
                    std::iter::once(final_snapshot(run.seed)).chain(
                        run.snapshots
                            .iter()
                            .map(|taken| taken_snapshot(run.seed, taken.step)),
                    )
                })
                .collect(),
            None => Vec::new(),
        },
        warnings: config.warnings(),
        runs,
    };
    if stage == Stage::Reload {
        return Ok(summary);
    }
    let written = out.map(|out| {
        if let Some(log) = log {
            log.finish(&summary.runs)?;
        }
        write_outputs(config, &summary, out)
    });
    // A seed that stopped early (a diverged loss, a failing kernel) fails the run, after its
    // evaluations and its last good network are written beside the other seeds'.
    if let Some(run) = summary.runs.iter().find(|run| run.error.is_some()) {
        let error = run.error.as_deref().unwrap_or_default();
        let kept = match (out, &written) {
            (Some(out), Some(Ok(()))) => format!(
                "; {} keeps every seed's evaluations so far and its last good network",
                out.display()
            ),
            (_, Some(Err(write_error))) => {
                format!("; writing the run folder failed too: {write_error}")
            }
            _ => String::new(),
        };
        return Err(Error::Message(format!(
            "seed {} stopped: {error}{kept}",
            run.seed
        )));
    }
    written.transpose()?;
    if let Some(out) = out {
        folder::complete(out, stage)?;
    }
    Ok(summary)
}

/// The env steps seed `seed`'s checkpoint in `out` covers (`None` without one, or with one
/// that is not this run's, which training then refuses by name).
fn checkpointed_steps(config: &RunConfig, out: &Path, seed: u64) -> Result<Option<u64>> {
    match checkpoint::read_header(&checkpoint_file(out, seed)) {
        Ok(header) => Ok((header.seed == seed
            && config.env == header.env_id.as_str()
            && header.config_hash == config.hash())
        .then_some(header.env_steps)),
        Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(error) => Err(error),
    }
}

/// A run's snapshot and pool adversaries (training and test), loaded once for all seeds.
pub(super) struct RunAdversaries {
    /// `None` for built-in kinds and for IGOAL, whose driver installs its own.
    train: Option<LoadedAdversary>,
    eval: Option<LoadedAdversary>,
}

impl RunAdversaries {
    pub(super) fn load(config: &RunConfig) -> Result<Self> {
        let spec = registry::spec(&config.env, &config.env_options)?;
        let train = LoadedAdversary::load(&config.env_options.adversary, &spec)?;
        let spec = registry::spec(&config.env, &config.eval_options())?;
        let eval = LoadedAdversary::load(&config.eval.adversary, &spec)?;
        Ok(RunAdversaries { train, eval })
    }
}

/// The evaluation batch of a run (and of `igoal eval`): one env per test episode (at least
/// one) built with `options`, the test adversary's networks installed from the test `seed`.
pub(super) fn eval_batch<B: BatchEnv>(
    make: fn(&EnvId, usize, &EnvOptions) -> Result<B>,
    env: &EnvId,
    episodes: usize,
    options: &EnvOptions,
    adversary: Option<&LoadedAdversary>,
    seed: u64,
) -> Result<B> {
    let mut eval_env = make(env, episodes.max(1), options)?;
    // The test adversary's draws are the test episodes': the same for every evaluation.
    if let Some(adversary) = adversary {
        adversary.install(&mut eval_env, seed)?;
    }
    Ok(eval_env)
}

/// Trains one seed: builds its training and evaluation envs of the family the id names,
/// then runs the one generic loop on them. Algorithms are the trainer's concern, not this
/// dispatch's.
fn train_seed(
    config: &RunConfig,
    adversaries: &RunAdversaries,
    seed: u64,
    out: Option<&Path>,
    stage: Stage,
    tick: &(dyn Fn(u64) + Sync),
    on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
) -> Result<SeedRun> {
    #[allow(clippy::too_many_arguments)]
    fn on<B: BatchEnv>(
        make: fn(&EnvId, usize, &EnvOptions) -> Result<B>,
        config: &RunConfig,
        adversaries: &RunAdversaries,
        seed: u64,
        out: Option<&Path>,
        stage: Stage,
        tick: &(dyn Fn(u64) + Sync),
        on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
    ) -> Result<SeedRun> {
        let make_env = || train_env(make, config, adversaries, seed);
        let eval_env = eval_env(make, config, adversaries)?;
        let Some(out) = out else {
            let checkpoints = driver::Checkpoints::default();
            return drive(
                config,
                seed,
                &make_env,
                eval_env,
                tick,
                on_eval,
                &checkpoints,
            );
        };
        let path = checkpoint_file(out, seed);
        let hash = config.hash();
        let resume = resume_payload(config, &path, &hash, seed)?;
        let save = |env_steps: u64, payload: &[u8]| {
            save_payload(config, &path, &hash, seed, env_steps, payload)
        };
        let checkpoints = driver::Checkpoints {
            interval: config.checkpoint_interval,
            save: Some(&save),
            resume,
            path: Some(&path),
            at_end: stage == Stage::Part,
        };
        drive(
            config,
            seed,
            &make_env,
            eval_env,
            tick,
            on_eval,
            &checkpoints,
        )
    }
    // One generic call per env family: only the constructor differs.
    macro_rules! train_with {
        ($make:expr) => {
            on($make, config, adversaries, seed, out, stage, tick, on_eval)
        };
    }
    match config.env.kind() {
        EnvKind::DigitFlip { .. } => train_with!(registry::make_digit_flip),
        EnvKind::BitFlip { .. } => train_with!(registry::make_bit_flip),
        #[cfg(feature = "python")]
        EnvKind::ClevrPlay => train_with!(registry::make_clevr_play),
        #[cfg(feature = "python")]
        EnvKind::ClevrLanguage => train_with!(policy::make_clevr_language),
        #[cfg(not(feature = "python"))]
        EnvKind::ClevrPlay | EnvKind::ClevrLanguage => {
            Err(registry::clevr_play_needs_python(config.env.as_str()))
        }
    }
}

/// Seed `seed`'s training envs from `make`, with the run's training adversary installed.
pub(super) fn train_env<B: BatchEnv>(
    make: fn(&EnvId, usize, &EnvOptions) -> Result<B>,
    config: &RunConfig,
    adversaries: &RunAdversaries,
    seed: u64,
) -> Result<B> {
    let mut env = make(&config.env, config.num_envs, &config.env_options)?;
    if let Some(adversary) = &adversaries.train {
        adversary.install(&mut env, seed)?;
    }
    Ok(env)
}

/// The run's evaluation envs from `make` (the same for every seed).
pub(super) fn eval_env<B: BatchEnv>(
    make: fn(&EnvId, usize, &EnvOptions) -> Result<B>,
    config: &RunConfig,
    adversaries: &RunAdversaries,
) -> Result<B> {
    eval_batch(
        make,
        &config.env,
        config.eval.episodes,
        &config.eval_options(),
        adversaries.eval.as_ref(),
        config.eval.seed,
    )
}

/// Seed `seed`'s checkpoint payload in `path` to resume from (`None` without one); a
/// checkpoint of another seed or config is refused by name.
pub(super) fn resume_payload(
    config: &RunConfig,
    path: &Path,
    hash: &str,
    seed: u64,
) -> Result<Option<Vec<u8>>> {
    match checkpoint::read(path, config.env.as_str(), hash) {
        Ok((header, payload)) if header.seed == seed => Ok(Some(payload)),
        Ok((header, _)) => Err(Error::Checkpoint {
            path: path.to_path_buf(),
            problem: format!("it holds seed {}, not seed {seed}", header.seed),
        }),
        Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(error) => Err(error),
    }
}

/// Writes seed `seed`'s checkpoint payload taken at `env_steps` to `path`.
pub(super) fn save_payload(
    config: &RunConfig,
    path: &Path,
    hash: &str,
    seed: u64,
    env_steps: u64,
    payload: &[u8],
) -> Result<()> {
    let header = checkpoint::Header {
        env_id: config.env.to_string(),
        config_hash: hash.to_string(),
        seed,
        env_steps,
    };
    checkpoint::write(path, &header, payload)
}

/// One seed's training: the relabelling (`config.algo`, in the trainer config) against the
/// training adversary. IGOAL's self-play is a driver around trainers; every other
/// adversary is already in the envs `make_env` builds.
fn drive<B: BatchEnv>(
    config: &RunConfig,
    seed: u64,
    make_env: &dyn Fn() -> Result<B>,
    eval_env: B,
    tick: &(dyn Fn(u64) + Sync),
    on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
    checkpoints: &driver::Checkpoints,
) -> Result<SeedRun> {
    let trainer_config = config.trainer_config(seed);
    match config.self_play() {
        Some(self_play) => driver::drive(
            IgoalTrainer::new(trainer_config, self_play, make_env, eval_env)?,
            tick,
            on_eval,
            checkpoints,
        ),
        None => driver::drive(
            Trainer::new(trainer_config, make_env()?, eval_env)?,
            tick,
            on_eval,
            checkpoints,
        ),
    }
}

fn write_outputs(config: &RunConfig, summary: &RunSummary, out: &Path) -> Result<()> {
    let table = summary.table()?;
    table.write_csv(&out.join("seeds.csv"))?;
    let name = config.algo_name().label();
    let label = format!("{name} on {}", config.env);
    if !table.rows().is_empty() {
        let success = table.curve("success_rate")?;
        write_curve_csv(&out.join("success.csv"), &success)?;
        LineFigure::success_rate(format!(
            "{label}, {}",
            counted(config.seeds as u64, "seed", "seeds")
        ))
        .with_series(Series::new(name, success))
        .write(&out.join("success"))?;
        // TD errors are undefined before learning starts; plot the points where every seed has one.
        let td_points: Vec<Vec<(u64, f64)>> = summary
            .runs
            .iter()
            .map(|run| {
                run.evals
                    .iter()
                    .filter(|p| p.mean_td_error.is_finite())
                    .map(|p| (p.step, p.mean_td_error))
                    .collect()
            })
            .collect();
        if td_points.iter().all(|points| !points.is_empty()) {
            let td = Curve::aggregate(&td_points)?;
            write_curve_csv(&out.join("training_td_error.csv"), &td)?;
            LineFigure::new(
                format!("{label}: mean TD error"),
                "Number of Training Steps",
                "Mean |TD error|",
            )
            .with_series(Series::new(name, td))
            .write(&out.join("training_td_error"))?;
        }
    }
    let meta = |seed: u64, training_step: u64| PolicyMeta {
        env_id: config.env.to_string(),
        adversary: config.env_options.adversary.to_string(),
        encoding: config.dqn.encoding,
        algo: config.algo_name(),
        training_step,
        seed,
        config_hash: config.hash(),
        parent_run: Some(out.display().to_string()),
    };
    for run in &summary.runs {
        let path = out.join(final_snapshot(run.seed));
        policy::save_policy(&path, &run.network, &meta(run.seed, run.env_steps))?;
        for taken in &run.snapshots {
            let path = out.join(taken_snapshot(run.seed, taken.step));
            policy::save_policy(&path, &taken.network, &meta(run.seed, taken.step))?;
        }
    }
    let json = crate::output::number::to_json_pretty(summary);
    write_atomic(&out.join("summary.json"), json.as_bytes())?;
    Ok(())
}
