//! Multi-seed training runs: one resolved [`RunConfig`], seeds trained in parallel (rayon
//! across seeds; each seed deterministic on its own), and a run folder a researcher can
//! read and plot:
//!
//! | file | contents |
//! |---|---|
//! | `config.toml` | the resolved config (rerun with `igoal train --config`) |
//! | `seeds.csv` | `seed,step,` then [`SEED_METRICS`]: success rate, mean successful episode length, TD errors (training batches, probe's chosen goals, probe's candidates), fraction of ranked picks |
//! | `success.csv` | the paper's columns `episode,median,lq,uq` (episode = training step) |
//! | `success.svg`, `success.png` | median success rate with the inter-quartile band |
//! | `td_error.csv`, `td_error.svg`, `td_error.png` | the same for the mean TD error |
//! | `snapshots/seed-K.safetensors` | each seed's final Q-network with metadata |
//! | `summary.json` | final success per seed, median, timings |
//! | `status` | `running`, `complete`, `failed: ...` or `interrupted: ...` |
//! | `checkpoints/seed-K.ckpt` | each seed's training state ([`crate::checkpoint`]), while the run is incomplete |
//!
//! An [`Experiment`] compares variants of a base config in one figure (the paper's HER vs
//! EHER vs CHER-RND, EHER's mix-in schedules). Its file is a run config (the base) plus
//! `[[variants]]` tables, each a `name` (the legend label) and any run config keys as
//! overrides, merged deeply over the base (`dqn.relabel.mu = 0.0` keeps the base's
//! `dqn.target_update_interval`). [`run_experiment`] trains the variants one after
//! another, each into a complete run folder `<out>/<slug of name>/` as above, then writes
//! in `<out>`:
//!
//! | file | contents |
//! |---|---|
//! | `experiment.toml` | the resolved base, then each variant's name and keys (rerun with `igoal train --config`) |
//! | `success.svg`, `success.png` | one median line and inter-quartile band per variant, the names in the legend |
//! | `success.csv` | `variant,episode,median,lq,uq` (variant = the folder's slug) |
//! | `td_error.csv`, `td_error.svg`, `td_error.png` | the same for the candidates' TD error (`candidate_td_error`, the paper's TD-error figure); variants without one are left out |
//! | `summary.json` | per variant: name, algo, median and quartiles of the final success, steps until the median curve first reaches 0.9, folder |
//!
//! A file without `[[variants]]` is one variant named after its algo and runs exactly as
//! [`run`] does: the run folder is `<out>` itself.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use crate::algo::policy::{self, LoadedAdversary, PolicyMeta};
use crate::algo::{
    Algo, DqnConfig, EvalConfig, EvalPoint, IgoalConfig, RndConfig, SeedRun, TrainerConfig, trainer,
};
use crate::checkpoint;
use crate::env::registry::{self, EnvId, EnvOptions};
use crate::env::{Adversary, BatchEnv};
use crate::error::{Error, Result};
use crate::report::{
    Curve, Figure as _, LineFigure, LongTable, Series, percentile_linear, write_atomic,
    write_curve_csv,
};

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

/// Everything that defines a run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Registry id of the training env, e.g. `digitflip:5,3`.
    pub env: String,
    /// Adversary, anti-goal and step limit of the training env.
    pub env_options: EnvOptions,
    pub algo: Algo,
    /// Number of seeds, trained in parallel.
    pub seeds: usize,
    /// Seeds are `first_seed .. first_seed + seeds`.
    pub first_seed: u64,
    /// Env steps per seed.
    pub steps: u64,
    /// Envs stepped in lockstep per seed.
    pub num_envs: usize,
    pub dqn: DqnConfig,
    /// CHER-RND's networks.
    pub rnd: RndConfig,
    /// IGOAL's mode, snapshot interval h and base algo.
    pub igoal: IgoalConfig,
    pub eval: EvalConfig,
    /// Env steps between checkpoints of each seed (0: none), in a run with an output
    /// folder. The default, 250000, is under a minute of training on every preset of the
    /// dev box; a checkpoint is also written on SIGINT/SIGTERM.
    pub checkpoint_interval: u64,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            env: "digitflip:5,3".into(),
            env_options: EnvOptions::default(),
            algo: Algo::Her,
            seeds: 6,
            first_seed: 0,
            steps: 40_000,
            num_envs: 16,
            dqn: DqnConfig::default(),
            rnd: RndConfig::default(),
            igoal: IgoalConfig::default(),
            eval: EvalConfig::default(),
            checkpoint_interval: DEFAULT_CHECKPOINT_INTERVAL,
        }
    }
}

/// The most seeds one run trains.
pub const MAX_SEEDS: usize = 4096;

/// The most envs a seed steps in lockstep (`num_envs`).
pub const MAX_NUM_ENVS: usize = 1 << 16;

/// The most test episodes per evaluation (`eval.episodes`).
pub const MAX_EVAL_EPISODES: usize = 1 << 16;

/// The most parameters (weights and biases) a Q-network may have: 2^26, 256 MiB of f32 per
/// copy (training keeps about five: online, target, gradients and Adam's two moments).
pub const MAX_PARAMETERS: u64 = 1 << 26;

/// Refuses a Q-network over [`MAX_PARAMETERS`] for the env's input and action counts.
fn check_parameters(dqn: &DqnConfig, spec: &crate::env::EnvSpec) -> Result<()> {
    let outputs = spec.num_actions as u64 + u64::from(dqn.dueling);
    let widths: Vec<u64> = std::iter::once(spec.encoded_len(dqn.encoding).input() as u64)
        .chain(dqn.hidden.iter().map(|&width| width as u64))
        .chain(std::iter::once(outputs))
        .collect();
    let count = widths.windows(2).try_fold(0u64, |count, pair| {
        pair[0]
            .checked_mul(pair[1])
            .and_then(|weights| weights.checked_add(pair[1]))
            .and_then(|layer| count.checked_add(layer))
    });
    match count {
        Some(count) if count <= MAX_PARAMETERS => Ok(()),
        count => Err(Error::parameter(
            "dqn.hidden",
            format!(
                "{:?} on {} ({} inputs, {} outputs) needs {} parameters, over the limit of \
                 {MAX_PARAMETERS}; use narrower or fewer hidden layers",
                dqn.hidden,
                spec.id,
                widths[0],
                outputs,
                count.map_or("more than 2^64".to_string(), |count| count.to_string())
            ),
        )),
    }
}

/// [`RunConfig::checkpoint_interval`]'s default.
pub const DEFAULT_CHECKPOINT_INTERVAL: u64 = 250_000;

impl RunConfig {
    /// The defaults for training on `env`: [`RunConfig::default`] with `env` set, and for
    /// CLEVR-Play the paper's CLEVR-Play settings: Polyak averaging of the target network
    /// after every update with tau = 0.05, and 50 cycles per epoch of the epsilon schedule.
    /// Observations are the raw f32 physics state (CLEVR-Play has no one-hot form), not
    /// normalised: the paper's stable-baselines DQN does not normalise them.
    pub fn for_env(env: &str) -> RunConfig {
        let config = RunConfig {
            env: env.to_string(),
            ..RunConfig::default()
        };
        #[cfg(feature = "python")]
        if registry::parse(env).is_ok_and(|id| id == EnvId::ClevrPlay) {
            return RunConfig {
                dqn: DqnConfig {
                    target_update: crate::algo::TargetUpdate::Polyak,
                    tau: 0.05,
                    cycles_per_epoch: 50,
                    encoding: crate::env::Encoding::Raw,
                    ..config.dqn
                },
                ..config
            };
        }
        config
    }

    /// Parses a TOML config; unknown keys are errors naming the key.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        toml::from_str(text).map_err(|error| Error::Message(format!("{origin}: {error}")))
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|error| Error::io(path, error))?;
        Self::from_toml(&text, &path.display().to_string())
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("run configs serialise")
    }

    /// A short stable hash of the resolved config, stored in snapshots.
    pub fn hash(&self) -> String {
        let key =
            crate::rng::StreamKey::new(&self.to_toml().bytes().map(u64::from).collect::<Vec<_>>());
        format!("{:016x}", key.0)
    }

    pub fn validate(&self) -> Result<()> {
        self.validate_in(false)
    }

    /// [`validate`](Self::validate); `held_out` says whether an experiment's held-out pool
    /// will exist (then `pool:@held-out` is not checked on disk yet).
    fn validate_in(&self, held_out: bool) -> Result<()> {
        // Sizes first: nothing below may allocate for a size past its limit.
        self.check_limits()?;
        self.dqn.validate()?;
        self.check_adversaries(held_out)?;
        self.check_low_level(held_out)?;
        // Building one env of each checks the id and every env option; their specs must
        // agree, or the trained network could not act in the test episodes.
        let train = registry::spec(&self.env, &self.train_options())?;
        let eval = registry::spec(&self.env, &self.eval_options())?;
        crate::algo::trainer::check_specs_match(&train, &eval, &self.dqn)?;
        check_parameters(&self.dqn, &train)?;
        // Snapshots and pools must exist and fit the env's rows (a held-out pool is
        // checked when it has been trained).
        for (adversary, spec) in [
            (&self.env_options.adversary, &train),
            (&self.eval.adversary, &eval),
        ] {
            if !is_held_out(adversary) {
                policy::check_adversary(adversary, spec)?;
            }
        }
        self.rnd.validate()?;
        self.igoal.validate()
    }

    /// The fixed bounds on seeds, envs and test episodes ([`MAX_SEEDS`], [`MAX_NUM_ENVS`],
    /// [`MAX_EVAL_EPISODES`]), checked before anything is built.
    fn check_limits(&self) -> Result<()> {
        if self.seeds == 0 {
            return Err(Error::parameter("seeds", "0; train at least 1 seed"));
        }
        if self.seeds > MAX_SEEDS {
            return Err(Error::parameter(
                "seeds",
                format!(
                    "{} exceeds the limit of {MAX_SEEDS} seeds per run; split them over runs \
                     with first_seed",
                    self.seeds
                ),
            ));
        }
        if self.first_seed.checked_add(self.seeds as u64).is_none() {
            return Err(Error::parameter(
                "first_seed",
                format!(
                    "{} with {} seeds runs past the largest seed {} (seeds would wrap around \
                     to 0); use first_seed <= {}",
                    self.first_seed,
                    self.seeds,
                    u64::MAX,
                    u64::MAX - self.seeds as u64
                ),
            ));
        }
        if self.steps == 0 {
            return Err(Error::parameter("steps", "0; train at least 1 env step"));
        }
        if self.num_envs == 0 {
            return Err(Error::parameter("num_envs", "0; step at least 1 env"));
        }
        if self.num_envs > MAX_NUM_ENVS {
            return Err(Error::parameter(
                "num_envs",
                format!(
                    "{} exceeds the limit of {MAX_NUM_ENVS} envs stepped in lockstep per seed",
                    self.num_envs
                ),
            ));
        }
        if self.eval.interval > 0 && self.eval.episodes == 0 {
            return Err(Error::parameter(
                "eval.episodes",
                "0 with evaluation on; use >= 1 or eval.interval = 0",
            ));
        }
        if self.eval.episodes > MAX_EVAL_EPISODES {
            return Err(Error::parameter(
                "eval.episodes",
                format!(
                    "{} exceeds the limit of {MAX_EVAL_EPISODES} test episodes per evaluation",
                    self.eval.episodes
                ),
            ));
        }
        Ok(())
    }

    /// Settings that are valid but make a run silently useless: no gradient step, no
    /// evaluation, no snapshot for IGOAL to face. `igoal train` prints each on stderr as a
    /// `warning:` line; nothing here changes what the run does.
    pub fn warnings(&self) -> Vec<String> {
        let mut warnings = Vec::new();
        // Env steps the run takes: whole lockstep steps of num_envs envs until `steps`.
        let collected = self
            .steps
            .div_ceil(self.num_envs.max(1) as u64)
            .saturating_mul(self.num_envs as u64);
        let dqn = &self.dqn;
        let untrained = "no gradient step is ever taken and the network stays as initialised";
        if dqn.gradient_steps == 0 {
            warnings.push(format!("dqn.gradient_steps = 0: {untrained}"));
        } else if dqn.learning_starts > collected {
            warnings.push(format!(
                "dqn.learning_starts = {} is more than the {collected} env steps each seed \
                 takes: {untrained}; lower it or raise steps",
                dqn.learning_starts
            ));
        } else if dqn.batch_size as u64 > collected.min(dqn.buffer_size as u64) {
            warnings.push(format!(
                "dqn.batch_size = {} is more than the {} transitions the replay can hold by \
                 the end ({collected} env steps, buffer_size {}): {untrained}; lower it",
                dqn.batch_size,
                collected.min(dqn.buffer_size as u64),
                dqn.buffer_size
            ));
        }
        let nothing = "no success curve, no figures, and final success NaN";
        if self.eval.interval == 0 {
            warnings.push(format!("eval.interval = 0: no evaluation, so {nothing}"));
        } else if self.eval.interval > self.steps {
            warnings.push(format!(
                "eval.interval = {} is more than steps = {}: the run never evaluates, so \
                 {nothing}; use eval.interval <= steps",
                self.eval.interval, self.steps
            ));
        }
        if self.algo == Algo::Igoal && self.igoal.interval > self.steps {
            warnings.push(format!(
                "igoal.interval = {} is more than steps = {}: no snapshot is ever taken, so \
                 the agent trains against a random adversary throughout",
                self.igoal.interval, self.steps
            ));
        }
        warnings
    }

    /// Refuses adversaries a run cannot build: a bare `policy` (no network named), a
    /// held-out pool where `held_out` says there is none, and a training adversary beside
    /// IGOAL's own.
    fn check_adversaries(&self, held_out: bool) -> Result<()> {
        for (key, adversary) in [
            ("env_options.adversary", &self.env_options.adversary),
            ("eval.adversary", &self.eval.adversary),
        ] {
            if is_held_out(adversary) && !held_out {
                return Err(Error::parameter(
                    key,
                    format!(
                        "`{adversary}` names an experiment's held-out pool, and this config has \
                         none: add a [held_out] table to the experiment, or name a folder"
                    ),
                ));
            }
            if *adversary == Adversary::Policy {
                return Err(Error::parameter(
                    key,
                    "`policy` names no network; use snapshot:FILE or pool:DIR",
                ));
            }
        }
        if self.algo == Algo::Igoal && self.env_options.adversary != Adversary::None {
            return Err(Error::parameter(
                "env_options.adversary",
                format!(
                    "`{}` with algo igoal, which trains against its own snapshots (random for \
                     the first igoal.interval steps); leave it unset and choose the test \
                     adversary with eval.adversary",
                    self.env_options.adversary
                ),
            ));
        }
        Ok(())
    }

    /// Refuses a `low_level = "@held-out"` without a held-out stage, and (in a build with
    /// CLEVR-Play) a low-level snapshot that does not load as a CLEVR-Play network.
    fn check_low_level(&self, held_out: bool) -> Result<()> {
        let Some(file) = &self.env_options.low_level else {
            return Ok(());
        };
        #[cfg(feature = "python")]
        let is_language = |id: &EnvId| *id == EnvId::ClevrLanguage;
        #[cfg(not(feature = "python"))]
        let is_language = |_: &EnvId| false;
        if let Ok(id) = registry::parse(&self.env)
            && !is_language(&id)
        {
            return Err(Error::parameter(
                "env_options.low_level (--low-level)",
                format!(
                    "`{}` has no low level: only clevr-play:language carries out its pushes \
                     with a low-level CLEVR-Play policy; drop the low level, or train env \
                     clevr-play:language",
                    self.env
                ),
            ));
        }
        if file.as_os_str() == HELD_OUT {
            if held_out {
                return Ok(());
            }
            return Err(Error::parameter(
                "env_options.low_level",
                "`@held-out` names an experiment's [held_out] stage, and this config has \
                 none: add a [held_out] table that trains clevr-play, or name a snapshot file",
            ));
        }
        #[cfg(feature = "python")]
        policy::load_low_level(file)?;
        Ok(())
    }

    /// The training env's options: IGOAL's envs take a policy adversary (its snapshots).
    fn train_options(&self) -> EnvOptions {
        match self.algo {
            Algo::Igoal => EnvOptions {
                adversary: Adversary::Policy,
                ..self.env_options.clone()
            },
            _ => self.env_options.clone(),
        }
    }

    /// The training adversary as snapshot metadata records it.
    fn adversary_label(&self) -> String {
        match self.algo {
            Algo::Igoal => self.igoal.adversary_label(),
            _ => self.env_options.adversary.to_string(),
        }
    }

    /// The trainer config of one seed.
    pub fn trainer_config(&self, seed: u64) -> TrainerConfig {
        TrainerConfig {
            algo: self.algo,
            dqn: self.dqn.clone(),
            rnd: self.rnd.clone(),
            eval: self.eval.clone(),
            igoal: self.igoal.clone(),
            steps: self.steps,
            seed,
        }
    }

    fn eval_options(&self) -> EnvOptions {
        EnvOptions {
            adversary: self.eval.adversary.clone(),
            ..self.env_options.clone()
        }
    }
}

/// The pool folder an experiment's variants name to face its held-out agents:
/// `pool:@held-out`, resolved to `<out>/held-out/snapshots` when those have been trained.
pub const HELD_OUT: &str = "@held-out";

/// Refuses held-out agents below `bar` before any variant faces them, naming each one
/// short of it (its seed and final success) and what would move it.
fn check_competent(
    seeds: &[u64],
    final_success: &[f64],
    bar: f64,
    config: &RunConfig,
) -> Result<()> {
    let short: Vec<String> = seeds
        .iter()
        .zip(final_success)
        .filter(|(_, success)| success.is_nan() || **success < bar)
        .map(|(seed, success)| format!("seed {seed}: {success:.3}"))
        .collect();
    if short.is_empty() {
        return Ok(());
    }
    Err(Error::Message(format!(
        "[held_out]: {} of {} held-out agents end below min_success = {bar} against their test \
         adversary ({}), so they are not competent adversaries: the variants would face \
         weaker ones than the experiment claims. Train them longer (held_out.steps, now {}) \
         or lower held_out.min_success; the held-out runs are kept in held-out/",
        short.len(),
        seeds.len(),
        short.join(", "),
        config.steps
    )))
}

fn is_held_out(adversary: &Adversary) -> bool {
    matches!(adversary, Adversary::Pool(dir) if dir.as_os_str() == HELD_OUT)
}

impl RunConfig {
    /// Every `pool:@held-out` replaced by `pool:DIR`, and a `low_level = "@held-out"` by
    /// `low_level`, the held-out stage's best seed's final snapshot.
    fn with_held_out(&self, dir: &Path, low_level: &Path) -> RunConfig {
        let mut config = self.clone();
        if let Some(file) = &mut config.env_options.low_level
            && file.as_os_str() == HELD_OUT
        {
            *file = low_level.to_path_buf();
        }
        for adversary in [
            &mut config.env_options.adversary,
            &mut config.eval.adversary,
        ] {
            if is_held_out(adversary) {
                *adversary = Adversary::Pool(dir.to_path_buf());
            }
        }
        config
    }

    /// The seeds this config trains.
    fn seed_range(&self) -> std::ops::Range<u64> {
        self.first_seed..self.first_seed + self.seeds as u64
    }
}

// Named presets, one TOML file each in `presets/`, embedded so the binary runs anywhere:
// run configs, and experiments (with `[[variants]]`, and optionally a `[held_out]` stage).
// `build.rs` generates `PRESETS` (name, text), `PRESET_ABOUT` (name, description: the first
// sentence of the file's leading comment) and the `--preset` help texts from the folder
// (`src/preset_files.rs`), so a new preset is a new file and nothing else.
include!(concat!(env!("OUT_DIR"), "/presets.rs"));

fn preset_text(name: &str) -> Result<&'static str> {
    PRESETS
        .iter()
        .find(|(preset, _)| *preset == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| {
            let names: Vec<_> = PRESETS.iter().map(|(name, _)| *name).collect();
            Error::parameter(
                "preset",
                format!("`{name}` is not one of {}", names.join(", ")),
            )
        })
}

/// The run config of a one-run preset. An experiment preset (one with `[[variants]]`) is
/// an error naming its variants; [`Experiment::preset`] reads every preset.
pub fn preset(name: &str) -> Result<RunConfig> {
    let experiment = Experiment::preset(name)?;
    if experiment.multi {
        let names: Vec<_> = experiment.variant_names().collect();
        return Err(Error::Message(format!(
            "preset `{name}` is an experiment of {} variants ({}), not one run config; run it \
             with `igoal train --preset {name}`",
            names.len(),
            names.join(", ")
        )));
    }
    Ok(experiment.base)
}

/// The result of a run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    pub env: String,
    pub algo: Algo,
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
    #[serde(skip)]
    pub runs: Vec<SeedRun>,
}

impl RunSummary {
    /// The median success curve over seeds.
    pub fn success_curve(&self) -> Result<Curve> {
        Ok(self.table()?.curve("success_rate")?)
    }

    fn table(&self) -> Result<LongTable> {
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

/// How [`run_in`] treats its folder.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Stage {
    /// A run of its own: its checkpoints go when it completes.
    Run,
    /// A stage of an experiment: each seed also checkpoints when it completes, and the
    /// checkpoints stay until the experiment completes, so that resuming the experiment
    /// can read this run back without training or touching it ([`Stage::Reload`]).
    Part,
    /// A complete stage of an experiment being resumed: every seed is restored from its
    /// final checkpoint and nothing is written.
    Reload,
}

fn run_in(
    config: &RunConfig,
    out: Option<&Path>,
    progress: &(dyn Fn(u64, u64) + Sync),
    on_eval: &(dyn Fn(u64, &EvalPoint) -> ControlFlow<()> + Sync),
    stage: Stage,
) -> Result<RunSummary> {
    config.validate()?;
    // Snapshots and pools are read once here, and every seed's envs share their networks.
    let adversaries = RunAdversaries::load(config)?;
    if let Some(out) = out {
        match (RunFolder::read(out)?, stage) {
            (RunFolder::Complete, Stage::Reload) => {
                let config_path = out.join("config.toml");
                check_same_config(out, &RunConfig::load(&config_path)?, config)?;
                if let Some(seed) = config
                    .seed_range()
                    .find(|&seed| !checkpoint_file(out, seed).is_file())
                {
                    return Err(Error::Message(format!(
                        "{} is complete but keeps no final checkpoint of seed {seed} to read \
                         it back for the experiment's summary; remove that folder to train \
                         it again",
                        out.display()
                    )));
                }
            }
            (_, Stage::Reload) => unreachable!("only complete stages are reloaded"),
            (RunFolder::New, _) => {
                prepare_out(out)?;
                write_atomic(&out.join("config.toml"), config.to_toml().as_bytes())?;
            }
            (RunFolder::Complete, _) => return Err(complete_error(out)),
            (RunFolder::Incomplete { config: found, .. }, _) => {
                check_same_config(out, &found, config)?
            }
        }
        if stage != Stage::Reload {
            write_status(out, "running")?;
        }
    }
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        train_and_write(config, &adversaries, out, progress, on_eval, stage)
    }));
    // Whatever stops a run that wrote `running` (a seed's error, a full disk, a panic) is
    // recorded in its status file, so the folder never claims a run is going on. An
    // interruption wrote its own status (how to resume); writing this is best effort: the
    // disk may be what failed.
    if let Some(out) = out.filter(|_| stage != Stage::Reload) {
        let reason = match &result {
            Ok(Ok(_)) | Ok(Err(Error::Interrupted { .. })) => None,
            Ok(Err(error)) => Some(error.to_string()),
            Err(panic) => Some(format!("panicked: {}", panic_message(panic.as_ref()))),
        };
        if let Some(reason) = reason {
            let _ = write_status(out, &format!("failed: {}", one_line_text(&reason)));
        }
    }
    result.unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}

/// A panic's message, where it has one.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|text| text.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// `text` on one line (a status file holds one).
fn one_line_text(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// [`run_in`]'s training and writing, once the folder is prepared.
fn train_and_write(
    config: &RunConfig,
    adversaries: &RunAdversaries,
    out: Option<&Path>,
    progress: &(dyn Fn(u64, u64) + Sync),
    on_eval: &(dyn Fn(u64, &EvalPoint) -> ControlFlow<()> + Sync),
    stage: Stage,
) -> Result<RunSummary> {
    let started = Instant::now();
    let total = config.steps * config.seeds as u64;
    let done = AtomicU64::new(0);
    let tick = |steps: u64| {
        let now = done.fetch_add(steps, Ordering::Relaxed) + steps;
        progress(now.min(total), total);
    };
    let seeds: Vec<u64> = (0..config.seeds as u64)
        .map(|k| config.first_seed + k)
        .collect();
    let runs: Result<Vec<SeedRun>> = seeds
        .par_iter()
        .map(|&seed| {
            train_seed(config, adversaries, seed, out, stage, &tick, &|point| {
                on_eval(seed, point)
            })
        })
        .collect();
    let runs = match (runs, out) {
        (Ok(runs), _) => runs,
        (Err(error), None) => return Err(error),
        (Err(error), Some(out)) => {
            let status = match &error {
                Error::Interrupted { signal, .. } => format!(
                    "interrupted: by {signal}; resume with `igoal train --resume {}`",
                    out.display()
                ),
                error => format!("failed: {error}"),
            };
            write_status(out, &status)?;
            return Err(error);
        }
    };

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
        env: config.env.clone(),
        algo: config.algo,
        train_adversary: config.adversary_label(),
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
        runs,
    };
    if stage == Stage::Reload {
        return Ok(summary);
    }
    let written = out.map(|out| write_outputs(config, &summary, out));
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
        write_status(out, "complete")?;
        if stage == Stage::Run {
            remove_checkpoints(out)?;
        }
    }
    Ok(summary)
}

/// Removes a complete folder's checkpoints: they have served.
fn remove_checkpoints(out: &Path) -> Result<()> {
    let checkpoints = out.join(CHECKPOINT_DIR);
    if checkpoints.exists() {
        std::fs::remove_dir_all(&checkpoints).map_err(|error| Error::io(&checkpoints, error))?;
    }
    Ok(())
}

/// The run folder's status file: `running`, `complete`, `failed: ...` or `interrupted: ...`.
pub const STATUS_FILE: &str = "status";

/// The run folder's checkpoints, `seed-K.ckpt` each.
pub const CHECKPOINT_DIR: &str = "checkpoints";

/// Where a run folder keeps seed `seed`'s checkpoint.
pub fn checkpoint_file(out: &Path, seed: u64) -> PathBuf {
    out.join(CHECKPOINT_DIR).join(format!("seed-{seed}.ckpt"))
}

fn write_status(out: &Path, status: &str) -> Result<()> {
    write_atomic(&out.join(STATUS_FILE), format!("{status}\n").as_bytes())?;
    Ok(())
}

fn complete_error(out: &Path) -> Error {
    Error::Message(format!(
        "{} holds a complete run (its status file says `complete`); a complete run is never \
         touched: choose another --out",
        out.display()
    ))
}

/// What an output folder holds before a run starts.
#[derive(Debug)]
pub enum RunFolder {
    /// Nothing of a run: a fresh run starts.
    New,
    /// A complete run.
    Complete,
    /// A run that has not completed (killed, interrupted or failed): it resumes from its
    /// checkpoints. `status` is its status file's line.
    Incomplete {
        status: String,
        config: Box<RunConfig>,
    },
}

impl RunFolder {
    /// Reads `out`'s `config.toml` and status. A run written before status files existed
    /// counts as complete if it has a `summary.json`; an experiment folder is refused.
    pub fn read(out: &Path) -> Result<RunFolder> {
        if !out.join("config.toml").exists() {
            if out.join("experiment.toml").exists() {
                return Err(Error::Message(format!(
                    "{} holds an experiment (experiment.toml exists), not a run; resume it \
                     with the experiment's config or preset, or choose another --out",
                    out.display()
                )));
            }
            return Ok(RunFolder::New);
        }
        let status_path = out.join(STATUS_FILE);
        let status = match std::fs::read_to_string(&status_path) {
            Ok(text) => text.trim().to_string(),
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => {
                if out.join("summary.json").exists() {
                    return Ok(RunFolder::Complete);
                }
                "killed (no status file)".to_string()
            }
            Err(error) => return Err(Error::io(status_path, error)),
        };
        if status == "complete" {
            return Ok(RunFolder::Complete);
        }
        let config = RunConfig::load(&out.join("config.toml"))?;
        Ok(RunFolder::Incomplete {
            status,
            config: Box::new(config),
        })
    }
}

/// What resuming `out` will do, one line per seed (`None` for a new folder): for `igoal
/// train` to say before it trains.
pub fn describe_resume(out: &Path) -> Result<Option<String>> {
    let RunFolder::Incomplete { status, config } = RunFolder::read(out)? else {
        return Ok(None);
    };
    let mut text = format!(
        "{} holds an incomplete run (status: {status}); resuming it:",
        out.display()
    );
    for seed in config.seed_range() {
        let path = checkpoint_file(out, seed);
        let line = match checkpoint::read(&path, &config.env, &config.hash()) {
            Ok((header, _)) => format!(
                "seed {seed} continues from its checkpoint at {} env steps",
                header.env_steps
            ),
            Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {
                format!("seed {seed} starts from step 0 (no checkpoint yet)")
            }
            Err(error) => return Err(error),
        };
        text.push_str("\n  ");
        text.push_str(&line);
    }
    Ok(Some(text))
}

/// Refuses to resume a folder written under another config, naming the fields that differ.
fn check_same_config(out: &Path, found: &RunConfig, config: &RunConfig) -> Result<()> {
    if found == config {
        return Ok(());
    }
    let mut fields = Vec::new();
    differing_keys("", &config_table(found), &config_table(config), &mut fields);
    if fields.is_empty() {
        // The same TOML with values that only compare unequal (NaN): nothing to name.
        return Ok(());
    }
    Err(Error::Message(format!(
        "{} holds an incomplete run of another config; these fields differ (folder vs now): \
         {}; resume with the folder's config (`igoal train --resume {}`) or choose another \
         --out",
        out.display(),
        fields.join(", "),
        out.display()
    )))
}

/// The dotted keys whose values differ between two tables, with both values.
fn differing_keys(prefix: &str, a: &toml::Table, b: &toml::Table, out: &mut Vec<String>) {
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for key in keys {
        let name = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match (a.get(key), b.get(key)) {
            (Some(toml::Value::Table(a)), Some(toml::Value::Table(b))) => {
                differing_keys(&name, a, b, out)
            }
            (a, b) if a != b => {
                let show = |value: Option<&toml::Value>| {
                    value.map_or("(unset)".to_string(), |value| value.to_string())
                };
                out.push(format!("{name} {} vs {}", show(a), show(b)));
            }
            _ => {}
        }
    }
}

/// A run's snapshot and pool adversaries (training and test), loaded once for all seeds.
struct RunAdversaries {
    /// `None` for built-in kinds and for IGOAL, whose driver installs its own.
    train: Option<LoadedAdversary>,
    eval: Option<LoadedAdversary>,
}

impl RunAdversaries {
    fn load(config: &RunConfig) -> Result<Self> {
        let train = match config.algo {
            Algo::Igoal => None,
            _ => {
                let spec = registry::spec(&config.env, &config.train_options())?;
                LoadedAdversary::load(&config.env_options.adversary, &spec)?
            }
        };
        let spec = registry::spec(&config.env, &config.eval_options())?;
        let eval = LoadedAdversary::load(&config.eval.adversary, &spec)?;
        Ok(RunAdversaries { train, eval })
    }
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
        make: fn(&str, usize, &EnvOptions) -> Result<B>,
        config: &RunConfig,
        adversaries: &RunAdversaries,
        seed: u64,
        out: Option<&Path>,
        stage: Stage,
        tick: &(dyn Fn(u64) + Sync),
        on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
    ) -> Result<SeedRun> {
        let train_options = config.train_options();
        let make_env = || {
            let mut env = make(&config.env, config.num_envs, &train_options)?;
            if let Some(adversary) = &adversaries.train {
                adversary.install(&mut env, seed)?;
            }
            Ok(env)
        };
        let mut eval_env = make(
            &config.env,
            config.eval.episodes.max(1),
            &config.eval_options(),
        )?;
        // The test adversary's draws are the test episodes': the same for every evaluation.
        if let Some(adversary) = &adversaries.eval {
            adversary.install(&mut eval_env, config.eval.seed)?;
        }
        let Some(out) = out else {
            return trainer::train_observed(
                config.trainer_config(seed),
                &make_env,
                eval_env,
                tick,
                on_eval,
            );
        };
        let path = checkpoint_file(out, seed);
        let hash = config.hash();
        let resume = match checkpoint::read(&path, &config.env, &hash) {
            Ok((header, payload)) if header.seed == seed => Some(payload),
            Ok((header, _)) => {
                return Err(Error::Checkpoint {
                    path,
                    problem: format!("it holds seed {}, not seed {seed}", header.seed),
                });
            }
            Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => None,
            Err(error) => return Err(error),
        };
        let save = |env_steps: u64, payload: &[u8]| {
            let header = checkpoint::Header {
                env_id: config.env.clone(),
                config_hash: hash.clone(),
                seed,
                env_steps,
            };
            checkpoint::write(&path, &header, payload)
        };
        let checkpoints = trainer::Checkpoints {
            interval: config.checkpoint_interval,
            save: Some(&save),
            resume,
            path: Some(&path),
            at_end: stage == Stage::Part,
        };
        trainer::train_checkpointed(
            config.trainer_config(seed),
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
    match registry::parse(&config.env)? {
        EnvId::DigitFlip { .. } => train_with!(registry::make_digit_flip),
        EnvId::BitFlip { .. } => train_with!(registry::make_bit_flip),
        #[cfg(feature = "python")]
        EnvId::ClevrPlay => train_with!(registry::make_clevr_play),
        #[cfg(feature = "python")]
        EnvId::ClevrLanguage => train_with!(policy::make_clevr_language),
    }
}

/// The lock file of a folder `igoal train` writes (a run's or an experiment's).
pub const TRAIN_LOCK_FILE: &str = "train.lock";

/// The exclusive right to train into a folder, held until dropped or the process dies:
/// an OS lock (`flock` on Linux, through [`std::fs::File::try_lock`]) on
/// `<out>/train.lock`, which also holds the holder's pid. A second `igoal train` on the
/// same `--out` is refused, naming that pid, as a second sweep on a store is.
pub struct TrainLock {
    _file: std::fs::File,
}

impl TrainLock {
    /// Takes the lock of `out` (created if needed); an error naming the holder if another
    /// process has it, or if `out` exists and is not a folder.
    pub fn acquire(out: &Path) -> Result<TrainLock> {
        use std::io::Write as _;
        if out.exists() && !out.is_dir() {
            return Err(Error::parameter(
                "--out",
                format!(
                    "{} exists and is not a folder; a run's --out is a folder (config.toml, \
                     CSVs, figures, snapshots/): name a new or existing folder",
                    out.display()
                ),
            ));
        }
        std::fs::create_dir_all(out).map_err(|error| Error::io(out, error))?;
        let path = out.join(TRAIN_LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|error| Error::io(&path, error))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = match std::fs::read_to_string(&path) {
                    Ok(text) if !text.trim().is_empty() => format!("pid {}", text.trim()),
                    _ => "pid unknown".into(),
                };
                return Err(Error::Message(format!(
                    "{} is being trained into by another igoal process ({holder}; it holds \
                     {}): wait for it to finish, or choose another --out",
                    out.display(),
                    path.display()
                )));
            }
            Err(std::fs::TryLockError::Error(error)) => return Err(Error::io(&path, error)),
        }
        file.set_len(0)
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .map_err(|error| Error::io(&path, error))?;
        Ok(TrainLock { _file: file })
    }
}

/// Refuses to write into a folder that already holds a run: nothing written is lost.
fn prepare_out(out: &Path) -> Result<()> {
    refuse_existing(out)?;
    std::fs::create_dir_all(out.join("snapshots")).map_err(|error| Error::io(out, error))
}

/// An error if `out` already holds a run (`config.toml`) or an experiment (`experiment.toml`).
fn refuse_existing(out: &Path) -> Result<()> {
    for (file, what) in [
        ("config.toml", "a run"),
        ("experiment.toml", "an experiment"),
    ] {
        if out.join(file).exists() {
            return Err(Error::Message(format!(
                "{} already holds {what} ({file} exists); choose another --out or remove it",
                out.display()
            )));
        }
    }
    Ok(())
}

fn write_outputs(config: &RunConfig, summary: &RunSummary, out: &Path) -> Result<()> {
    let table = summary.table()?;
    table.write_csv(&out.join("seeds.csv"))?;
    let label = format!("{} on {}", config.algo.label(), config.env);
    if !table.rows().is_empty() {
        let success = table.curve("success_rate")?;
        write_curve_csv(&out.join("success.csv"), &success)?;
        LineFigure::success_rate(format!("{label}, {} seeds", config.seeds))
            .with_series(Series::new(config.algo.label(), success))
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
            write_curve_csv(&out.join("td_error.csv"), &td)?;
            LineFigure::new(
                format!("{label}: mean TD error"),
                "Number of Training Steps",
                "Mean |TD error|",
            )
            .with_series(Series::new(config.algo.label(), td))
            .write(&out.join("td_error"))?;
        }
    }
    let meta = |seed: u64, training_step: u64| PolicyMeta {
        env_id: config.env.clone(),
        adversary: config.adversary_label(),
        encoding: config.dqn.encoding,
        algo: config.algo,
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
    let json = serde_json::to_string_pretty(summary).expect("summaries serialise");
    write_atomic(&out.join("summary.json"), json.as_bytes())?;
    Ok(())
}

/// Where a run folder keeps seed `seed`'s final network.
fn final_snapshot(seed: u64) -> PathBuf {
    PathBuf::from(format!("snapshots/seed-{seed}.safetensors"))
}

/// Where a run folder keeps the snapshot IGOAL took of seed `seed` at `step`.
fn taken_snapshot(seed: u64, step: u64) -> PathBuf {
    PathBuf::from(format!("snapshots/seed-{seed}/step-{step}.safetensors"))
}

// Experiments: variants of a base config, trained one after another, drawn in one figure.

/// The success rate that [`VariantSummary::steps_to_0_9`] waits for.
pub const SUCCESS_THRESHOLD: f64 = 0.9;

/// One variant of an [`Experiment`]: a legend label and the run config it trains.
#[derive(Clone, Debug, PartialEq)]
pub struct Variant {
    /// Legend label, e.g. `EHER (mu = 0.5)`; its [`slug`] names the variant's run folder.
    pub name: String,
    pub config: RunConfig,
}

/// Variants of a base run config (see the module docs for the file format and layout).
#[derive(Clone, Debug, PartialEq)]
pub struct Experiment {
    /// The name in figure titles: the preset's name, the file's stem or the origin given
    /// to [`Experiment::from_toml`].
    pub name: String,
    /// The file's run config outside its `[[variants]]`.
    pub base: RunConfig,
    /// At least one; each is the base with the variant's keys merged over it.
    pub variants: Vec<Variant>,
    /// Whether the file has `[[variants]]`. Without, the one variant is the base, named
    /// after its algo, and it runs into the output folder itself, exactly as [`run`].
    pub multi: bool,
    /// The `[held_out]` table merged over the base: agents trained first, into
    /// `<out>/held-out/`, whose final snapshots the variants face as `pool:@held-out`
    /// (the paper's held-out competent adversaries). Their seeds must differ from every
    /// variant's.
    pub held_out: Option<RunConfig>,
    /// `[held_out] min_success`: the final success (against the held-out agents' own test
    /// adversary) every held-out agent must reach before the variants train against them;
    /// one short of it stops the experiment, naming each agent and its figure (the paper
    /// calls an adversary competent when it consistently succeeds against a random one).
    pub held_out_min_success: Option<f64>,
    held_out_given: Option<toml::Table>,
    /// The keys each variant's table gave (without `name`), by name, so that
    /// [`Experiment::to_toml`] writes the variants in the file's words.
    given: std::collections::BTreeMap<String, toml::Table>,
}

impl Experiment {
    /// One run config as a one-variant experiment without `[[variants]]`.
    pub fn single(name: impl Into<String>, config: RunConfig) -> Self {
        Experiment {
            name: name.into(),
            variants: vec![Variant {
                name: config.algo.label().into(),
                config: config.clone(),
            }],
            base: config,
            multi: false,
            given: Default::default(),
            held_out: None,
            held_out_min_success: None,
            held_out_given: None,
        }
    }

    /// Parses an experiment file: a run config plus optional `[[variants]]` tables, each
    /// with a `name` and run config keys that are merged deeply over the base. Unknown
    /// keys are errors naming the key (and the variant). A file without `variants` parses
    /// as [`RunConfig::from_toml`] does. The experiment is named `origin`.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let bad = |what: String| Error::Message(format!("{origin}: {what}"));
        let mut base: toml::Table = text.parse().map_err(|error| bad(format!("{error}")))?;
        let held_out_given = match base.remove("held_out") {
            None => None,
            Some(toml::Value::Table(table)) => Some(table),
            Some(other) => {
                return Err(bad(format!(
                    "`held_out` is not a table (found {}); write it as [held_out] with run \
                     config keys",
                    other.type_str()
                )));
            }
        };
        if held_out_given.is_some() && !base.contains_key("variants") {
            return Err(bad(
                "[held_out] needs [[variants]] to test against its agents".into(),
            ));
        }
        let Some(entries) = base.remove("variants") else {
            return Ok(Experiment::single(
                origin,
                RunConfig::from_toml(text, origin)?,
            ));
        };
        let toml::Value::Array(entries) = entries else {
            return Err(bad(format!(
                "`variants` is not an array of tables (found {}); write each variant as a \
                 `[[variants]]` table with a `name`",
                entries.type_str()
            )));
        };
        if entries.is_empty() {
            return Err(bad(
                "`variants` is empty; add `[[variants]]` tables, or remove it for a single run"
                    .into(),
            ));
        }
        let config = toml::Value::Table(base.clone())
            .try_into::<RunConfig>()
            .map_err(|error| bad(format!("the base config: {}", one_line(&error))))?;
        let mut variants = Vec::with_capacity(entries.len());
        let mut given = std::collections::BTreeMap::new();
        for (index, entry) in entries.into_iter().enumerate() {
            let toml::Value::Table(mut overrides) = entry else {
                return Err(bad(format!(
                    "variants[{index}] is not a table (found {}); write it as `[[variants]]` \
                     with a `name`",
                    entry.type_str()
                )));
            };
            let name = match overrides.remove("name") {
                Some(toml::Value::String(name)) => name,
                Some(other) => {
                    return Err(bad(format!(
                        "variants[{index}]: `name` must be a string, the legend label (found \
                         {})",
                        other.type_str()
                    )));
                }
                None => {
                    return Err(bad(format!(
                        "[[variants]] table {} has no `name`; give every variant a legend \
                         label, e.g. name = \"EHER (mu = 0.5)\"",
                        index + 1
                    )));
                }
            };
            let mut merged = base.clone();
            deep_merge(&mut merged, overrides.clone());
            given.insert(name.clone(), overrides);
            let config = toml::Value::Table(merged)
                .try_into::<RunConfig>()
                .map_err(|error| bad(format!("variant `{name}`: {}", one_line(&error))))?;
            variants.push(Variant { name, config });
        }
        // `min_success` is the stage's bar, not a run config key.
        let held_out_min_success = match held_out_given.as_ref().and_then(|t| t.get("min_success"))
        {
            None => None,
            Some(value) => match value.as_float().or(value.as_integer().map(|v| v as f64)) {
                Some(bar) if (0.0..=1.0).contains(&bar) => Some(bar),
                _ => {
                    return Err(bad(format!(
                        "[held_out] min_success = {value} is not a success rate in [0, 1]"
                    )));
                }
            },
        };
        let held_out = match &held_out_given {
            None => None,
            Some(overrides) => {
                let mut merged = base.clone();
                let mut overrides = overrides.clone();
                overrides.remove("min_success");
                deep_merge(&mut merged, overrides);
                Some(
                    toml::Value::Table(merged)
                        .try_into::<RunConfig>()
                        .map_err(|error| bad(format!("[held_out]: {}", one_line(&error))))?,
                )
            }
        };
        Ok(Experiment {
            name: origin.into(),
            base: config,
            variants,
            multi: true,
            given,
            held_out,
            held_out_min_success,
            held_out_given,
        })
    }

    /// Reads an experiment file, named after its stem, or for an experiment folder's
    /// `experiment.toml` after the folder.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|error| Error::io(path, error))?;
        let mut experiment = Self::from_toml(&text, &path.display().to_string())?;
        let folder = path
            .parent()
            .and_then(Path::file_name)
            .filter(|_| path.file_name() == Some("experiment.toml".as_ref()));
        if let Some(name) = folder.or(path.file_stem()) {
            experiment.name = name.to_string_lossy().into_owned();
        }
        Ok(experiment)
    }

    /// A named preset of [`PRESETS`], one run or several variants.
    pub fn preset(name: &str) -> Result<Self> {
        let mut experiment = Self::from_toml(preset_text(name)?, &format!("preset {name}"))?;
        experiment.name = name.into();
        Ok(experiment)
    }

    /// Validates every variant's config (errors name the variant) and refuses duplicate
    /// names, and names whose folders would coincide.
    pub fn validate(&self) -> Result<()> {
        if self.variants.is_empty() {
            return Err(Error::parameter(
                "experiment",
                format!("`{}` has no variants; add at least one", self.name),
            ));
        }
        if !self.multi {
            return self.variants[0].config.validate();
        }
        let held_out = self.held_out.is_some();
        if let Some(config) = &self.held_out {
            config
                .validate()
                .map_err(|error| Error::Message(format!("[held_out]: {error}")))?;
            for variant in &self.variants {
                let shared = config
                    .seed_range()
                    .find(|seed| variant.config.seed_range().contains(seed));
                if let Some(seed) = shared {
                    return Err(Error::parameter(
                        "held_out.first_seed",
                        format!(
                            "the held-out agents train seed {seed}, which variant `{}` trains \
                             too; held-out adversaries must be unseen: give held_out seeds no \
                             variant uses",
                            variant.name
                        ),
                    ));
                }
            }
        }
        for (index, variant) in self.variants.iter().enumerate() {
            let name = &variant.name;
            let folder = slug(name);
            if folder.is_empty() {
                return Err(Error::parameter(
                    "variant name",
                    format!(
                        "`{name}` has no ASCII letter or digit to name its run folder; use e.g. \
                         `EHER (mu = 0.5)`"
                    ),
                ));
            }
            if let Some(other) = self.variants[..index]
                .iter()
                .find(|other| slug(&other.name) == folder)
            {
                let reason = if other.name == *name {
                    format!("`{name}` is used twice; give every variant its own legend label")
                } else {
                    format!(
                        "`{name}` and `{}` would share the run folder `{folder}`; rename one",
                        other.name
                    )
                };
                return Err(Error::parameter("variant name", reason));
            }
            variant
                .config
                .validate_in(held_out)
                .map_err(|error| Error::Message(format!("variant `{name}`: {error}")))?;
        }
        Ok(())
    }

    /// Applies `edit` to the base and to every variant (the CLI's flag overrides, after
    /// merging). Without `[[variants]]` the one variant is renamed after its algo again.
    pub fn edit(&mut self, edit: impl Fn(&mut RunConfig)) {
        edit(&mut self.base);
        if let Some(held_out) = &mut self.held_out {
            // The held-out agents keep their own seeds (a --first-seed for the tested
            // agents must not move them onto the same ones).
            let first_seed = held_out.first_seed;
            edit(held_out);
            held_out.first_seed = first_seed;
        }
        for variant in &mut self.variants {
            edit(&mut variant.config);
            if !self.multi {
                variant.name = variant.config.algo.label().into();
            }
        }
    }

    pub fn variant_names(&self) -> impl Iterator<Item = &str> {
        self.variants.iter().map(|variant| variant.name.as_str())
    }

    /// Env steps over every seed of every variant (what the progress callback counts).
    pub fn total_steps(&self) -> u64 {
        self.stages()
            .map(|(_, config)| config.steps * config.seeds as u64)
            .sum()
    }

    /// What trains, in order, with a name for progress messages: the held-out agents (if
    /// any), then each variant.
    pub fn stages(&self) -> impl Iterator<Item = (&str, &RunConfig)> {
        let held_out = self
            .held_out
            .iter()
            .map(|config| ("held-out agents", config));
        let variants = self
            .variants
            .iter()
            .map(|variant| (variant.name.as_str(), &variant.config));
        held_out.chain(variants)
    }

    /// The file that reloads to this experiment: without `[[variants]]` the run config,
    /// else the base followed by each variant's name and, as dotted keys, the keys its
    /// table gave that still hold plus whatever else differs from the base (a flag
    /// override that changed a variant's own key, or an edit in code).
    pub fn to_toml(&self) -> String {
        use std::fmt::Write as _;
        if !self.multi {
            return self.variants[0].config.to_toml();
        }
        let base = config_table(&self.base);
        let mut text = String::from(
            "# An igoal experiment as run: the resolved base config, then each variant's \
             differences\n# from it. `igoal train --config experiment.toml` runs it again.\n",
        );
        text.push_str(&self.base.to_toml());
        if let (Some(held_out), Some(given)) = (&self.held_out, &self.held_out_given) {
            let mut keys = still_held(given, &config_table(held_out));
            deep_merge(&mut keys, table_difference(&base, &config_table(held_out)));
            text.push_str("\n[held_out]\n");
            write_dotted(&mut text, "", &keys);
        }
        for variant in &self.variants {
            let _ = writeln!(
                text,
                "\n[[variants]]\nname = {}",
                toml::Value::String(variant.name.clone())
            );
            let config = config_table(&variant.config);
            let mut keys = match self.given.get(&variant.name) {
                Some(given) => still_held(given, &config),
                None => toml::Table::new(),
            };
            deep_merge(&mut keys, table_difference(&base, &config));
            write_dotted(&mut text, "", &keys);
        }
        text
    }
}

/// The folder name of a variant: its ASCII letters and digits, lower-cased, each run of
/// other characters one `-` (`EHER (mu = 0.5)` -> `eher-mu-0-5`).
pub fn slug(name: &str) -> String {
    let mut out = String::new();
    let mut gap = false;
    for c in name.chars() {
        if c.is_ascii_alphanumeric() {
            if gap && !out.is_empty() {
                out.push('-');
            }
            out.push(c.to_ascii_lowercase());
            gap = false;
        } else {
            gap = true;
        }
    }
    out
}

/// A toml error on one line: `unknown field `x`, expected ... in `dqn.relabel``.
fn one_line(error: &toml::de::Error) -> String {
    error
        .to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

/// `config` with `overrides` (run config keys) merged over it deeply, as a variant's keys
/// are merged over an experiment's base. The error is toml's (an unknown key, a wrong
/// type), on one line.
pub fn merge_config(
    config: &RunConfig,
    overrides: &toml::Table,
) -> std::result::Result<RunConfig, String> {
    let mut table = config_table(config);
    deep_merge(&mut table, overrides.clone());
    toml::Value::Table(table)
        .try_into::<RunConfig>()
        .map_err(|error| one_line(&error))
}

/// Merges `over` into `base`: tables key by key, recursively; anything else replaces.
fn deep_merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(inner)), toml::Value::Table(value)) => {
                deep_merge(inner, value)
            }
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

fn config_table(config: &RunConfig) -> toml::Table {
    toml::Table::try_from(config).expect("run configs serialise")
}

/// The keys of `variant` whose values differ from `base`'s, tables compared key by key.
fn table_difference(base: &toml::Table, variant: &toml::Table) -> toml::Table {
    let mut out = toml::Table::new();
    for (key, value) in variant {
        match (base.get(key), value) {
            (Some(old), value) if old == value => {}
            (Some(toml::Value::Table(old)), toml::Value::Table(value)) => {
                out.insert(
                    key.clone(),
                    toml::Value::Table(table_difference(old, value)),
                );
            }
            (_, value) => {
                out.insert(key.clone(), value.clone());
            }
        }
    }
    out
}

/// The keys of `given` whose values `config` still has.
fn still_held(given: &toml::Table, config: &toml::Table) -> toml::Table {
    let mut out = toml::Table::new();
    for (key, value) in given {
        match (value, config.get(key)) {
            (toml::Value::Table(given), Some(toml::Value::Table(config))) => {
                let inner = still_held(given, config);
                if !inner.is_empty() {
                    out.insert(key.clone(), toml::Value::Table(inner));
                }
            }
            (value, Some(now)) if value == now => {
                out.insert(key.clone(), value.clone());
            }
            _ => {}
        }
    }
    out
}

/// Writes `table` as `a.b.c = value` lines.
fn write_dotted(text: &mut String, prefix: &str, table: &toml::Table) {
    use std::fmt::Write as _;
    for (key, value) in table {
        let key = if !key.is_empty()
            && key
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            format!("{prefix}{key}")
        } else {
            format!("{prefix}{}", toml::Value::String(key.clone()))
        };
        match value {
            toml::Value::Table(inner) => write_dotted(text, &format!("{key}."), inner),
            value => {
                let _ = writeln!(text, "{key} = {value}");
            }
        }
    }
}

/// The result of one variant of an experiment.
#[derive(Clone, Debug, serde::Serialize)]
pub struct VariantSummary {
    pub name: String,
    pub algo: Algo,
    pub env: String,
    pub seeds: usize,
    /// Env steps per seed.
    pub steps: u64,
    /// Final success rate of each seed.
    pub final_success: Vec<f64>,
    /// Median and quartiles of the final success over seeds (numpy's linear method).
    pub median_final_success: f64,
    pub final_success_lq: f64,
    pub final_success_uq: f64,
    /// The first evaluation step at which the median success curve reaches
    /// [`SUCCESS_THRESHOLD`]; `None` (JSON `null`) if it never does.
    pub steps_to_0_9: Option<u64>,
    /// The variant's run folder.
    pub folder: Option<PathBuf>,
    pub seconds: f64,
    /// The whole run (per-seed curves and networks).
    #[serde(skip)]
    pub run: RunSummary,
}

impl VariantSummary {
    fn new(variant: &Variant, run: RunSummary) -> Result<Self> {
        let mut finals: Vec<f64> = run
            .final_success
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .collect();
        finals.sort_by(f64::total_cmp);
        let success = metric_curve(&run, "success_rate")?;
        Ok(VariantSummary {
            name: variant.name.clone(),
            algo: variant.config.algo,
            env: variant.config.env.clone(),
            seeds: variant.config.seeds,
            steps: variant.config.steps,
            final_success: run.final_success.clone(),
            median_final_success: percentile_linear(&finals, 0.5),
            final_success_lq: percentile_linear(&finals, 0.25),
            final_success_uq: percentile_linear(&finals, 0.75),
            steps_to_0_9: success.and_then(|curve| {
                curve
                    .points
                    .iter()
                    .find(|point| point.median >= SUCCESS_THRESHOLD)
                    .map(|point| point.step)
            }),
            folder: run.out.clone(),
            seconds: run.seconds,
            run,
        })
    }
}

/// The result of an experiment.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ExperimentSummary {
    pub name: String,
    pub variants: Vec<VariantSummary>,
    /// The held-out agents (`[held_out]`), evaluated against their own test adversary.
    pub held_out: Option<VariantSummary>,
    pub seconds: f64,
    pub out: Option<PathBuf>,
    /// Whether it had `[[variants]]` (see [`Experiment::multi`]).
    #[serde(skip)]
    pub multi: bool,
}

impl ExperimentSummary {
    /// What `summary.json` holds: this summary, or without `[[variants]]` the one run's
    /// [`RunSummary`], as before experiments.
    pub fn to_json(&self) -> String {
        let json = if self.multi {
            serde_json::to_string_pretty(self)
        } else {
            serde_json::to_string_pretty(&self.variants[0].run)
        };
        json.expect("summaries serialise")
    }
}

/// Trains the variants of `experiment` one after another (each one's seeds in parallel, as
/// [`run`]) and, with `out`, writes each into `out/<slug of its name>/` and the combined
/// figures, CSVs, `experiment.toml` and `summary.json` into `out` (see the module docs).
/// Without `[[variants]]` this is [`run`] into `out` itself. `progress(done, total)`
/// receives env steps over every seed of every variant. A folder that holds this
/// experiment incomplete resumes it (complete stages are read back from their final
/// checkpoints, the others continue from theirs); a complete experiment, another
/// experiment, or a run where a fresh experiment would go is refused before anything
/// trains.
pub fn run_experiment(
    experiment: &Experiment,
    out: Option<&Path>,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<ExperimentSummary> {
    experiment.validate()?;
    // One process at a time trains into a folder; held until this returns (or it dies).
    let _lock = out.map(TrainLock::acquire).transpose()?;
    let started = Instant::now();
    if !experiment.multi {
        let variant = &experiment.variants[0];
        let run = run(&variant.config, out, progress)?;
        return Ok(ExperimentSummary {
            name: experiment.name.clone(),
            variants: vec![VariantSummary::new(variant, run)?],
            held_out: None,
            seconds: started.elapsed().as_secs_f64(),
            out: out.map(Path::to_path_buf),
            multi: false,
        });
    }
    let folders: Option<Vec<PathBuf>> = out.map(|out| {
        experiment
            .variants
            .iter()
            .map(|variant| out.join(slug(&variant.name)))
            .collect()
    });
    // An experiment folder that is not complete resumes: complete stages are read back
    // from their final checkpoints, the others continue from theirs.
    let mut resuming = false;
    if let (Some(out), Some(folders)) = (out, &folders) {
        resuming = check_resumable_experiment(experiment, out)?;
        if !resuming {
            refuse_existing(out)?;
            for folder in folders {
                refuse_existing(folder)?;
            }
            write_atomic(
                &out.join("experiment.toml"),
                experiment.to_toml().as_bytes(),
            )?;
        }
        write_status(out, "running")?;
    }
    let stage_of = |folder: &Path| -> Result<Stage> {
        Ok(match RunFolder::read(folder)? {
            RunFolder::Complete if resuming => Stage::Reload,
            _ => Stage::Part,
        })
    };
    let no_eval = |_: u64, _: &EvalPoint| ControlFlow::Continue(());
    let result = (|| -> Result<ExperimentSummary> {
        let total = experiment.total_steps();
        let mut offset = 0;
        // The held-out agents first: their final snapshots are the variants' `pool:@held-out`.
        let mut held_out = None;
        let mut pool_dir = None;
        let mut best_snapshot = PathBuf::new();
        if let Some(config) = &experiment.held_out {
            let Some(out) = out else {
                return Err(Error::Message(format!(
                    "`{}` trains held-out agents that its variants face; give it an output folder \
                 (--out DIR) to keep their snapshots in",
                    experiment.name
                )));
            };
            let folder = out.join("held-out");
            if !resuming {
                refuse_existing(&folder)?;
            }
            let run = run_in(
                config,
                Some(&folder),
                &|done, _| progress(done.min(total), total),
                &no_eval,
                stage_of(&folder)?,
            )
            .map_err(|error| stage_error("[held_out]", error))?;
            offset += config.steps * config.seeds as u64;
            let variant = Variant {
                name: "held-out".into(),
                config: config.clone(),
            };
            // The prerequisite's best seed (highest final success, the first of equals)
            // serves a variant's `low_level = "@held-out"`.
            let best = (0..run.seeds.len())
                .max_by(|&a, &b| {
                    run.final_success[a]
                        .total_cmp(&run.final_success[b])
                        .then(b.cmp(&a))
                })
                .unwrap_or(0);
            best_snapshot = folder.join(final_snapshot(run.seeds[best]));
            if let Some(bar) = experiment.held_out_min_success {
                check_competent(&run.seeds, &run.final_success, bar, config)?;
            }
            held_out = Some(VariantSummary::new(&variant, run)?);
            pool_dir = Some(folder.join("snapshots"));
        }
        let mut variants = Vec::with_capacity(experiment.variants.len());
        for (index, variant) in experiment.variants.iter().enumerate() {
            let folder = folders.as_ref().map(|folders| folders[index].as_path());
            let config = match &pool_dir {
                Some(dir) => variant.config.with_held_out(dir, &best_snapshot),
                None => variant.config.clone(),
            };
            let stage = match folder {
                Some(folder) => stage_of(folder)?,
                None => Stage::Run,
            };
            let run = run_in(
                &config,
                folder,
                &|done, _| progress((offset + done).min(total), total),
                &no_eval,
                stage,
            )
            .map_err(|error| stage_error(&format!("variant `{}`", variant.name), error))?;
            offset += config.steps * config.seeds as u64;
            variants.push(VariantSummary::new(variant, run)?);
        }
        let summary = ExperimentSummary {
            held_out,
            name: experiment.name.clone(),
            variants,
            seconds: started.elapsed().as_secs_f64(),
            out: out.map(Path::to_path_buf),
            multi: true,
        };
        if let Some(out) = out {
            write_experiment_outputs(experiment, &summary, out)?;
        }
        Ok(summary)
    })();
    let Some(out) = out else {
        return result;
    };
    match &result {
        Ok(_) => {
            write_status(out, "complete")?;
            for folder in folders.iter().flatten().chain(Some(&out.join("held-out"))) {
                remove_checkpoints(folder)?;
            }
        }
        Err(Error::Interrupted { signal, .. }) => write_status(
            out,
            &format!("interrupted: by {signal}; resume with the same command"),
        )?,
        Err(error) => write_status(out, &format!("failed: {error}"))?,
    }
    result
}

/// A stage's error prefixed with the stage's name; an interruption passes unchanged (the
/// CLI names the resume command for it).
fn stage_error(stage: &str, error: Error) -> Error {
    match error {
        error @ Error::Interrupted { .. } => error,
        error => Error::Message(format!("{stage}: {error}")),
    }
}

/// Whether `out` holds this experiment, incomplete (then it resumes); an error if it holds
/// a complete one or another experiment.
fn check_resumable_experiment(experiment: &Experiment, out: &Path) -> Result<bool> {
    let path = out.join("experiment.toml");
    let found = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(error) => return Err(Error::io(path, error)),
    };
    let status = std::fs::read_to_string(out.join(STATUS_FILE)).unwrap_or_default();
    if status.trim() == "complete" || (status.is_empty() && out.join("summary.json").exists()) {
        return Err(Error::Message(format!(
            "{} holds a complete experiment; a complete experiment is never touched: choose \
             another --out",
            out.display()
        )));
    }
    let expected = experiment.to_toml();
    if found != expected {
        let differing: Vec<String> = found
            .lines()
            .zip(expected.lines())
            .filter(|(a, b)| a != b)
            .take(4)
            .map(|(a, b)| format!("`{a}` vs `{b}`"))
            .collect();
        return Err(Error::Message(format!(
            "{} holds an incomplete experiment of another config; experiment.toml differs \
             (folder vs now): {}; resume with the same config or choose another --out",
            out.display(),
            if differing.is_empty() {
                "in its length".to_string()
            } else {
                differing.join(", ")
            }
        )));
    }
    Ok(true)
}

/// The median curve of one of [`SEED_METRICS`] over a run's seeds, at the evaluations
/// where every seed has a finite value (TD errors are NaN before learning starts); `None`
/// when there is no such evaluation.
fn metric_curve(run: &RunSummary, metric: &str) -> Result<Option<Curve>> {
    let series = run.table()?.series(metric)?;
    let len = series
        .iter()
        .map(|(_, points)| points.len())
        .min()
        .unwrap_or(0);
    let keep: Vec<usize> = (0..len)
        .filter(|&i| series.iter().all(|(_, points)| points[i].1.is_finite()))
        .collect();
    if keep.is_empty() {
        return Ok(None);
    }
    let kept: Vec<Vec<(u64, f64)>> = series
        .iter()
        .map(|(_, points)| keep.iter().map(|&i| points[i]).collect())
        .collect();
    Ok(Some(Curve::aggregate(&kept)?))
}

fn write_experiment_outputs(
    experiment: &Experiment,
    summary: &ExperimentSummary,
    out: &Path,
) -> Result<()> {
    use std::fmt::Write as _;
    let first = &experiment.variants[0].config;
    let mut title = experiment.name.clone();
    if experiment
        .variants
        .iter()
        .all(|v| v.config.env == first.env)
    {
        let _ = write!(title, " on {}", first.env);
    }
    if experiment
        .variants
        .iter()
        .all(|v| v.config.seeds == first.seeds)
    {
        let _ = write!(title, ", {} seeds", first.seeds);
    }
    let figures = [
        (
            "success",
            "success_rate",
            LineFigure::success_rate(title.clone()),
        ),
        (
            "td_error",
            "candidate_td_error",
            LineFigure::new(
                format!("{title}: TD error of the candidate goals"),
                "Number of Training Steps",
                "Mean |TD error|",
            ),
        ),
    ];
    for (stem, metric, mut figure) in figures {
        let mut csv = String::from("variant,episode,median,lq,uq\n");
        for (variant, result) in experiment.variants.iter().zip(&summary.variants) {
            let Some(curve) = metric_curve(&result.run, metric)? else {
                continue;
            };
            let folder = slug(&variant.name);
            for p in &curve.points {
                let _ = writeln!(csv, "{folder},{},{},{},{}", p.step, p.median, p.lq, p.uq);
            }
            figure.push(variant.name.clone(), curve);
        }
        if !figure.series.is_empty() {
            write_atomic(&out.join(format!("{stem}.csv")), csv.as_bytes())?;
            figure.write(&out.join(stem))?;
        }
    }
    write_atomic(&out.join("summary.json"), summary.to_json().as_bytes())?;
    Ok(())
}
