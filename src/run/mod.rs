//! Multi-seed training runs: one resolved [`RunConfig`], seeds trained in parallel (rayon
//! across seeds; each seed deterministic on its own), and a run folder a researcher can
//! read and plot:
//!
//! | file | contents |
//! |---|---|
//! | `config.toml` | the resolved config (rerun with `igoal train --config`) |
//! | `seeds.csv` | `seed,step,` then [`SEED_METRICS`]: success rate, mean successful episode length, TD errors (training batches, probe's chosen goals, probe's candidates), fraction of ranked picks |
//! | `success.csv` | the paper's columns `episode,median,lq,uq` (`episode` holds env steps: the paper's column name) |
//! | `success.svg`, `success.png` | median success rate with the inter-quartile band |
//! | `training_td_error.csv`, `training_td_error.svg`, `training_td_error.png` | the same for the training TD error (`mean_td_error`: the mean absolute TD error of the training batches since the previous evaluation) |
//! | `snapshots/seed-K.safetensors` | each seed's final Q-network with metadata |
//! | `summary.json` | final success per seed, median, timings |
//! | `status` | `running`, `complete`, `failed: ...` or `interrupted: ...` |
//! | `provenance.json` | each start or resume of training into it: command line, igoal version and git commit, UTC time, machine ([`provenance`]) |
//! | `checkpoints/seed-K.ckpt` | each seed's training state ([`crate::checkpoint`]), while the run is incomplete |
//! | `metrics.jsonl` | written while the run runs: a JSON line per seed and evaluation (`seed`, `step`, the `seeds.csv` metrics, `wall_time`), flushed as each is made ([`metrics`]) |
//! | `events.out.tfevents.*` | TensorBoard's event file, written as evaluations are made: each seed's metrics (`success_rate/seed_K`, ...) and their median over seeds (`success_rate/median`, ...) |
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
//! | `success.csv` | `variant,episode,median,lq,uq` (variant = the folder's slug, episode = env steps) |
//! | `td_error.csv`, `td_error.svg`, `td_error.png` | the same for the candidate TD error (`candidate_td_error`: the mean absolute online TD error over every candidate goal of a probe batch, the paper's TD-error figure; not the run folders' `training_td_error.*`); variants without one are left out |
//! | `summary.json` | per variant: name, algo, median and quartiles of the final success, steps until the median curve first reaches 0.9, folder |
//! | `provenance.json` | as a run folder's: each start or resume of the experiment |
//!
//! A file without `[[variants]]` is one variant named after its algo and runs exactly as
//! [`run`] does: the run folder is `<out>` itself.
//!
//! The module, a file per job:
//!
//! - [`config`]: [`RunConfig`], its defaults per env, its limits and its validation.
//! - [`presets`]: the embedded `presets/*.toml` ([`PRESETS`], [`preset`]).
//! - [`merge`]: the deep TOML merge that variants, sweeps and `igoal train --set` share.
//! - [`folder`]: the run folder's status, checkpoint and snapshot paths, resume checks and
//!   the train lock.
//! - [`seeds`]: the parallel seed runner ([`run`]) and the run folder's outputs.
//! - [`group`]: runs of `learner = "jax"` that share a [`population_key`] trained as one
//!   population ([`run_group`]; a `jax` run of its own is a group of one).
//! - [`provenance`]: `provenance.json`, what started training into a folder.
//! - [`metrics`]: the live `metrics.jsonl` and TensorBoard event files, and what of them a
//!   resumed run keeps.
//! - [`experiment`]: variants, the held-out stage and their summaries ([`run_experiment`]).

pub mod config;
pub mod evaluate;
pub mod experiment;
pub mod folder;
pub mod group;
pub mod merge;
pub mod metrics;
pub mod presets;
pub mod provenance;
pub mod seeds;

pub use config::{
    DEFAULT_CHECKPOINT_INTERVAL, HELD_OUT, MAX_EVAL_EPISODES, MAX_NUM_ENVS, MAX_PARAMETERS,
    MAX_SEEDS, RunConfig,
};
pub use evaluate::{SnapshotEval, SnapshotEvalRequest, evaluate_snapshot};
pub use experiment::{
    Experiment, ExperimentSummary, HELD_OUT_STAGE, SUCCESS_THRESHOLD, Variant, VariantSummary,
    prepare_stages, run_experiment, run_stage, slug, stage_folders,
};
pub use folder::{
    CHECKPOINT_DIR, RunFolder, STATUS_FILE, TRAIN_LOCK_FILE, TrainLock, checkpoint_file,
    describe_resume,
};
pub use group::{GroupRun, PopulationKey, population_key, run_group};
pub use merge::merge_config;
pub use metrics::{METRICS_FILE, MetricsLine, read_metrics};
pub use presets::{PRESET_ABOUT, PRESET_HELP, PRESET_SHORT_HELP, PRESETS, preset};
pub use seeds::{RunSummary, SEED_METRICS, metric_values, run, run_observed};
