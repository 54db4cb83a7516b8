//! The run config: [`RunConfig`], everything that defines a run (TOML in and out), its
//! defaults per env, the fixed limits on its sizes, and its validation.
//!
//! In memory the learner and the training adversary are two independent axes: `algo` is
//! the relabelling (her, eher, cher-rnd) and `env_options.adversary` the training
//! adversary, IGOAL's self-play among the others (`igoal:latest`, `igoal:pool`,
//! `igoal:control`). Files keep the spelling they have always had, `algo = "igoal"` with
//! `[igoal] base` and `mode`: `ConfigFile` is that spelling, read and written at this
//! boundary only. `env_options.adversary = "igoal:MODE"` with `algo = BASE` reads to the
//! same config, so both spellings give the same run, and every config writes the old one
//! back (the same words, the same hash in run folders and sweep stores).

use std::path::Path;

use crate::algo::policy;
use crate::algo::{
    Algo, AlgoName, DqnConfig, EvalConfig, Learner, RndConfig, SelfPlay, TrainerConfig,
};
use crate::env::registry::{self, EnvId, EnvKind, EnvOptions};
use crate::env::{Adversary, IgoalMode};
use crate::error::{Error, Result};

/// Everything that defines a run. TOML in and out goes through the file spelling (see the
/// module docs).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "ConfigFile", into = "ConfigFile")]
pub struct RunConfig {
    /// Registry id of the training env, e.g. `digitflip:5,3`: parsed when the config is
    /// read, written back as it was spelled.
    pub env: EnvId,
    /// Adversary (IGOAL's self-play: `igoal:MODE`), anti-goal and step limit of the
    /// training env.
    pub env_options: EnvOptions,
    /// The relabelling.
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
    /// IGOAL's snapshot interval h.
    pub igoal: IgoalTable,
    pub eval: EvalConfig,
    /// Env steps between checkpoints of each seed (0: none), in a run with an output
    /// folder. The default, 250000, is under a minute of training on every preset of the
    /// dev box; a checkpoint is also written on SIGINT/SIGTERM.
    pub checkpoint_interval: u64,
    /// Which learner trains the Q-networks: `faer` (the default, each seed on its own
    /// rayon worker) or `jax` (the seeds as one population stepped in lockstep on JAX's
    /// device, `crate::algo::population`). Written only when not the default, so configs
    /// and their hashes read as they did before the key existed.
    pub learner: Learner,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            env: EnvKind::DigitFlip { n: 5, r: 3 }.into(),
            env_options: EnvOptions::default(),
            algo: Algo::Her,
            seeds: 6,
            first_seed: 0,
            steps: 40_000,
            num_envs: 16,
            dqn: DqnConfig::default(),
            rnd: RndConfig::default(),
            igoal: IgoalTable::default(),
            eval: EvalConfig::default(),
            checkpoint_interval: DEFAULT_CHECKPOINT_INTERVAL,
            learner: Learner::Faer,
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

/// The `[igoal]` table in memory: `interval`, the env steps h between IGOAL's snapshots.
/// The table's `mode` and `base` are the file spelling of a self-play run
/// (`env_options.adversary = igoal:MODE`, `algo = BASE` in memory); they are kept here, as
/// the file wrote them, only to be written back the same where the run does not self-play.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IgoalTable {
    pub interval: u64,
    written_mode: IgoalMode,
    written_base: Algo,
}

impl Default for IgoalTable {
    fn default() -> Self {
        let file = IgoalFile::default();
        IgoalTable {
            interval: file.interval,
            written_mode: file.mode,
            written_base: file.base,
        }
    }
}

/// A run config as files spell it: [`RunConfig`]'s fields in the same order, `algo` with
/// `igoal` among its names, and the whole `[igoal]` table.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
struct ConfigFile {
    env: EnvId,
    env_options: EnvOptions,
    algo: AlgoName,
    seeds: usize,
    first_seed: u64,
    steps: u64,
    num_envs: usize,
    dqn: DqnConfig,
    rnd: RndConfig,
    igoal: IgoalFile,
    eval: EvalConfig,
    checkpoint_interval: u64,
    #[serde(skip_serializing_if = "is_faer")]
    learner: Learner,
}

/// Whether `learner` is the default (then a config does not write the key).
fn is_faer(learner: &Learner) -> bool {
    *learner == Learner::Faer
}

/// The `[igoal]` table as files spell it.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
struct IgoalFile {
    mode: IgoalMode,
    /// The paper gives no value; the default, 4000, is its evaluation interval (and its
    /// DigitFlip target-network period), so each evaluation after the first faces a new
    /// adversary in training.
    interval: u64,
    /// The relabelling of an `algo = "igoal"` run: `eher` (the paper), `her` or `cher-rnd`.
    base: Algo,
}

impl Default for IgoalFile {
    fn default() -> Self {
        IgoalFile {
            mode: IgoalMode::Latest,
            interval: 4000,
            base: Algo::Eher,
        }
    }
}

impl Default for ConfigFile {
    fn default() -> Self {
        RunConfig::default().into()
    }
}

impl TryFrom<ConfigFile> for RunConfig {
    type Error = Error;

    /// `algo = "igoal"` becomes its base against `igoal:MODE`; a training adversary beside
    /// it is an error (it names two).
    fn try_from(file: ConfigFile) -> Result<Self> {
        let mut env_options = file.env_options;
        let algo = match file.algo.relabelling() {
            Some(algo) => algo,
            None => {
                if env_options.adversary != Adversary::None {
                    return Err(Error::parameter(
                        "env_options.adversary",
                        format!(
                            "`{}` with algo igoal, which trains against its own snapshots \
                             (random for the first igoal.interval steps); leave it unset and \
                             choose the test adversary with eval.adversary",
                            env_options.adversary
                        ),
                    ));
                }
                env_options.adversary = Adversary::Igoal(file.igoal.mode);
                file.igoal.base
            }
        };
        // A self-play run writes its mode and base from the adversary and the algo, so the
        // table's own are the defaults there: both spellings read to one config.
        let igoal = match env_options.adversary.igoal() {
            Some(_) => IgoalTable {
                interval: file.igoal.interval,
                ..IgoalTable::default()
            },
            None => IgoalTable {
                interval: file.igoal.interval,
                written_mode: file.igoal.mode,
                written_base: file.igoal.base,
            },
        };
        Ok(RunConfig {
            env: file.env,
            env_options,
            algo,
            seeds: file.seeds,
            first_seed: file.first_seed,
            steps: file.steps,
            num_envs: file.num_envs,
            dqn: file.dqn,
            rnd: file.rnd,
            igoal,
            eval: file.eval,
            checkpoint_interval: file.checkpoint_interval,
            learner: file.learner,
        })
    }
}

impl From<RunConfig> for ConfigFile {
    /// A self-play run as `algo = "igoal"` with its mode and base in `[igoal]`.
    fn from(config: RunConfig) -> ConfigFile {
        let mut env_options = config.env_options;
        let (algo, mode, base) = match env_options.adversary.igoal() {
            Some(mode) => {
                env_options.adversary = Adversary::None;
                (AlgoName::Igoal, mode, config.algo)
            }
            None => (
                config.algo.into(),
                config.igoal.written_mode,
                config.igoal.written_base,
            ),
        };
        ConfigFile {
            env: config.env,
            env_options,
            algo,
            seeds: config.seeds,
            first_seed: config.first_seed,
            steps: config.steps,
            num_envs: config.num_envs,
            dqn: config.dqn,
            rnd: config.rnd,
            igoal: IgoalFile {
                mode,
                interval: config.igoal.interval,
                base,
            },
            eval: config.eval,
            checkpoint_interval: config.checkpoint_interval,
            learner: config.learner,
        }
    }
}

impl RunConfig {
    /// The defaults for training on `env`: [`RunConfig::default`] with `env` set, and for
    /// CLEVR-Play the paper's CLEVR-Play settings: Polyak averaging of the target network
    /// after every update with tau = 0.05, and 50 cycles per epoch of the epsilon schedule.
    /// Observations are the raw f32 physics state (CLEVR-Play has no one-hot form), not
    /// normalised: the paper's stable-baselines DQN does not normalise them.
    pub fn for_env(env: &EnvId) -> RunConfig {
        let config = RunConfig {
            env: env.clone(),
            ..RunConfig::default()
        };
        #[cfg(feature = "python")]
        if env.kind() == EnvKind::ClevrPlay {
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
        Self::from_toml(&read_config_text(path)?, &path.display().to_string())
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
    pub(super) fn validate_in(&self, held_out: bool) -> Result<()> {
        // Sizes first: nothing below may allocate for a size past its limit.
        self.check_limits()?;
        self.dqn.validate()?;
        self.check_adversaries(held_out)?;
        self.check_low_level(held_out)?;
        // Building one env of each checks the id and every env option; their specs must
        // agree, or the trained network could not act in the test episodes.
        let train = registry::spec(&self.env, &self.env_options)?;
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
        self.check_learner()?;
        SelfPlay {
            mode: IgoalMode::default(),
            interval: self.igoal.interval,
        }
        .validate()
    }

    /// Why the config's learner cannot train it (`None` where it can): the named error
    /// [`validate`](Self::validate) gives for it.
    pub fn learner_refusal(&self) -> Option<Error> {
        self.check_learner().err()
    }

    /// `learner = "jax"`'s scope: a build with the `python` feature, and no host code
    /// that reads the agent between two updates other than EHER's ranking at sampling time
    /// (scored on JAX; EHER's ranking at storage time does) or trains a second agent beside
    /// it (IGOAL's control mode), which the population trains on JAX's device.
    fn check_learner(&self) -> Result<()> {
        if self.learner != Learner::Jax {
            return Ok(());
        }
        const SUPPORTED: &str = "learner = \"jax\" trains her and cher-rnd (relabelled at \
                                 sampling or at storage) and eher (relabelled at sampling) \
                                 against no, random, competent, snapshot or pool adversaries \
                                 and in IGOAL's self-play (igoal:latest, igoal:pool); use \
                                 learner = \"faer\" for the rest";
        if cfg!(not(feature = "python")) {
            return Err(Error::parameter(
                "learner",
                "\"jax\" needs a build with the `python` feature (the default build: cargo \
                 build --release) and JAX in the kernels' venv (bash kernels/setup_venv.sh); \
                 this build has no Python, use learner = \"faer\"",
            ));
        }
        if let Some(self_play) = self.self_play()
            && self_play.mode == IgoalMode::Control
        {
            return Err(Error::parameter(
                "learner",
                format!(
                    "\"jax\" with IGOAL's control mode (igoal:control): its control agent A, \
                     trained beside the reported agent and checkpointed with it, is not a \
                     population member yet (igoal:latest and igoal:pool are); {SUPPORTED}"
                ),
            ));
        }
        if self.algo == Algo::Eher && !self.dqn.relabels_at_sampling() {
            return Err(Error::parameter(
                "learner",
                format!(
                    "\"jax\" with algo = \"eher\" and dqn.relabel.when = \"episode-end\": \
                     storage-time EHER ranks the copies by the agent's TD errors as each \
                     lockstep step stores its episodes, which the population does not score \
                     on JAX yet (relabel.when = \"sample\" does); {SUPPORTED}"
                ),
            ));
        }
        Ok(())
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
    /// evaluation (or only the last step's), no snapshot for IGOAL to face. `igoal train`
    /// prints each on stderr as a `warning:` line and a run folder's `summary.json` lists
    /// them under `warnings`; nothing here changes what the run does.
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
                "eval.interval = {} is more than steps = {}: the run evaluates only at its \
                 last step, so its success curve is one point; use eval.interval <= steps",
                self.eval.interval, self.steps
            ));
        }
        if self.self_play().is_some() && self.igoal.interval > self.steps {
            warnings.push(format!(
                "igoal.interval = {} is more than steps = {}: no snapshot is ever taken, so \
                 the agent trains against a random adversary throughout",
                self.igoal.interval, self.steps
            ));
        }
        warnings
    }

    /// Refuses adversaries a run cannot build: a bare `policy` (no network named), a
    /// held-out pool where `held_out` says there is none, and IGOAL's self-play in the test
    /// episodes.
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
        if let Adversary::Igoal(_) = self.eval.adversary {
            return Err(Error::parameter(
                "eval.adversary",
                format!(
                    "`{}` is IGOAL's self-play, whose snapshots are taken in training; test \
                     against a built-in adversary, or its snapshots on disk with \
                     pool:RUN/snapshots/seed-K",
                    self.eval.adversary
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
        let is_language = |id: &EnvId| id.kind() == EnvKind::ClevrLanguage;
        #[cfg(not(feature = "python"))]
        let is_language = |_: &EnvId| false;
        if !is_language(&self.env) {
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

    /// IGOAL's self-play, where the training adversary is `igoal:MODE`.
    pub fn self_play(&self) -> Option<SelfPlay> {
        self.env_options.adversary.igoal().map(|mode| SelfPlay {
            mode,
            interval: self.igoal.interval,
        })
    }

    /// The run's algo as configs, legends, summaries and snapshot metadata spell it
    /// (`igoal` for self-play).
    pub fn algo_name(&self) -> AlgoName {
        AlgoName::of(self.algo, &self.env_options.adversary)
    }

    /// The trainer config of one seed.
    pub fn trainer_config(&self, seed: u64) -> TrainerConfig {
        TrainerConfig {
            algo: self.algo,
            dqn: self.dqn.clone(),
            rnd: self.rnd.clone(),
            eval: self.eval.clone(),
            steps: self.steps,
            seed,
        }
    }

    pub(super) fn eval_options(&self) -> EnvOptions {
        EnvOptions {
            adversary: self.eval.adversary.clone(),
            ..self.env_options.clone()
        }
    }
}

/// The pool folder an experiment's variants name to face its held-out agents:
/// `pool:@held-out`, resolved to `<out>/held-out/snapshots` when those have been trained.
pub const HELD_OUT: &str = "@held-out";

fn is_held_out(adversary: &Adversary) -> bool {
    matches!(adversary, Adversary::Pool(dir) if dir.as_os_str() == HELD_OUT)
}

impl RunConfig {
    /// Every `pool:@held-out` replaced by `pool:DIR`, and a `low_level = "@held-out"` by
    /// `low_level`, the held-out stage's best seed's final snapshot.
    pub(super) fn with_held_out(&self, dir: &Path, low_level: &Path) -> RunConfig {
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
    pub(super) fn seed_range(&self) -> std::ops::Range<u64> {
        self.first_seed..self.first_seed + self.seeds as u64
    }
}

/// The most bytes a run config, experiment or sweep file may hold (1 MiB; the largest
/// shipped one is a few KiB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// A config file's text (run config, experiment, sweep file), read only after checking it
/// is a regular file of at most [`MAX_CONFIG_BYTES`] (a FIFO, a device or a huge file is
/// refused before it is opened), and UTF-8.
pub fn read_config_text(path: &Path) -> Result<String> {
    let bytes = crate::atomic_file::read_regular(path, MAX_CONFIG_BYTES)
        .map_err(|error| Error::io(path, error))?;
    String::from_utf8(bytes).map_err(|error| {
        Error::Message(format!(
            "{}: not UTF-8 text (byte {} is not): a config file is TOML text",
            path.display(),
            error.utf8_error().valid_up_to()
        ))
    })
}
