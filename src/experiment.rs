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

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use crate::algo::{
    Algo, DqnConfig, EvalConfig, EvalPoint, RndConfig, SeedRun, TrainerConfig, trainer,
};
use crate::env::BatchEnv;
use crate::env::registry::{self, EnvId, EnvOptions};
use crate::error::{Error, Result};
use crate::nn::{SnapshotMeta, save};
use crate::report::{Curve, LineFigure, LongTable, Series, write_atomic, write_curve_csv};

/// The per-evaluation columns of `seeds.csv`, in order (see [`EvalPoint`]).
pub const SEED_METRICS: [&str; 6] = [
    "success_rate",
    "mean_success_length",
    "mean_td_error",
    "chosen_td_error",
    "candidate_td_error",
    "ranked_fraction",
];

fn metric_values(point: &EvalPoint) -> Vec<f64> {
    vec![
        point.success_rate,
        point.mean_success_length,
        point.mean_td_error,
        point.chosen_td_error,
        point.candidate_td_error,
        point.ranked_fraction,
    ]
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
    pub eval: EvalConfig,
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
            eval: EvalConfig::default(),
        }
    }
}

impl RunConfig {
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
        // Building one env of each checks the id and every env option; their specs must
        // agree, or the trained network could not act in the test episodes.
        let train = registry::spec(&self.env, &self.env_options)?;
        let eval = registry::spec(&self.env, &self.eval_options())?;
        crate::algo::trainer::check_specs_match(&train, &eval, &self.dqn)?;
        if self.seeds == 0 {
            return Err(Error::parameter("seeds", "0; train at least 1 seed"));
        }
        if self.steps == 0 {
            return Err(Error::parameter("steps", "0; train at least 1 env step"));
        }
        if self.num_envs == 0 {
            return Err(Error::parameter("num_envs", "0; step at least 1 env"));
        }
        if self.eval.interval > 0 && self.eval.episodes == 0 {
            return Err(Error::parameter(
                "eval.episodes",
                "0 with evaluation on; use >= 1 or eval.interval = 0",
            ));
        }
        self.dqn.validate()?;
        self.rnd.validate()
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

    fn eval_options(&self) -> EnvOptions {
        EnvOptions {
            adversary: self.eval.adversary,
            ..self.env_options.clone()
        }
    }
}

/// Named presets, one TOML file each in `presets/`, embedded so the binary runs anywhere.
pub const PRESETS: &[(&str, &str)] = &[
    ("her-easy", include_str!("../presets/her-easy.toml")),
    ("her-easy-4-2", include_str!("../presets/her-easy-4-2.toml")),
    ("her-hard", include_str!("../presets/her-hard.toml")),
    (
        "her-bitflip-50",
        include_str!("../presets/her-bitflip-50.toml"),
    ),
    ("throughput", include_str!("../presets/throughput.toml")),
];

pub fn preset(name: &str) -> Result<RunConfig> {
    let (_, text) = PRESETS
        .iter()
        .find(|(preset, _)| *preset == name)
        .ok_or_else(|| {
            let names: Vec<_> = PRESETS.iter().map(|(name, _)| *name).collect();
            Error::parameter(
                "preset",
                format!("`{name}` is not one of {}", names.join(", ")),
            )
        })?;
    RunConfig::from_toml(text, &format!("preset {name}"))
}

/// The result of a run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    pub env: String,
    pub algo: Algo,
    pub seeds: Vec<u64>,
    /// Final success rate of each seed.
    pub final_success: Vec<f64>,
    pub median_final_success: f64,
    /// Env steps per second per seed (learning included).
    pub env_steps_per_second: Vec<f64>,
    pub gradient_steps: Vec<u64>,
    pub seconds: f64,
    pub out: Option<PathBuf>,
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

/// Trains every seed of `config` and, with `out`, writes the run folder. `progress(done,
/// total)` receives env steps over all seeds.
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
    config.validate()?;
    if let Some(out) = out {
        prepare_out(out)?;
        write_atomic(&out.join("config.toml"), config.to_toml().as_bytes())?;
    }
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
    let runs: Vec<SeedRun> = seeds
        .par_iter()
        .map(|&seed| train_seed(config, seed, &tick, &|point| on_eval(seed, point)))
        .collect::<Result<_>>()?;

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
        crate::report::percentile_linear(&sorted, 0.5)
    };
    let summary = RunSummary {
        env: config.env.clone(),
        algo: config.algo,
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
        runs,
    };
    if let Some(out) = out {
        write_outputs(config, &summary, out)?;
    }
    Ok(summary)
}

/// Trains one seed: builds its training and evaluation envs of the family the id names,
/// then runs the one generic loop on them. Algorithms are the trainer's concern, not this
/// dispatch's.
fn train_seed(
    config: &RunConfig,
    seed: u64,
    tick: &(dyn Fn(u64) + Sync),
    on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
) -> Result<SeedRun> {
    fn on<B: BatchEnv>(
        make: fn(&str, usize, &EnvOptions) -> Result<B>,
        config: &RunConfig,
        seed: u64,
        tick: &(dyn Fn(u64) + Sync),
        on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
    ) -> Result<SeedRun> {
        let env = make(&config.env, config.num_envs, &config.env_options)?;
        let eval_env = make(
            &config.env,
            config.eval.episodes.max(1),
            &config.eval_options(),
        )?;
        trainer::train_observed(config.trainer_config(seed), env, eval_env, tick, on_eval)
    }
    match registry::parse(&config.env)? {
        EnvId::DigitFlip { .. } => on(registry::make_digit_flip, config, seed, tick, on_eval),
        EnvId::BitFlip { .. } => on(registry::make_bit_flip, config, seed, tick, on_eval),
        EnvId::ClevrPlay => on(registry::make_clevr_play, config, seed, tick, on_eval),
    }
}

/// Refuses to write into a folder that already holds a run: nothing written is lost.
fn prepare_out(out: &Path) -> Result<()> {
    if out.join("config.toml").exists() {
        return Err(Error::Message(format!(
            "{} already holds a run (config.toml exists); choose another --out or remove it",
            out.display()
        )));
    }
    std::fs::create_dir_all(out.join("snapshots")).map_err(|error| Error::io(out, error))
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
    for run in &summary.runs {
        let mut meta =
            SnapshotMeta::for_network(&run.network, &config.env, run.env_steps, config.hash());
        meta.extras.insert("seed".into(), run.seed.to_string());
        meta.extras.insert("algo".into(), config.algo.name().into());
        meta.extras
            .insert("encoding".into(), config.dqn.encoding.name().into());
        save(
            out.join("snapshots")
                .join(format!("seed-{}.safetensors", run.seed)),
            &run.network,
            &meta,
        )?;
    }
    let json = serde_json::to_string_pretty(summary).expect("summaries serialise");
    write_atomic(&out.join("summary.json"), json.as_bytes())?;
    Ok(())
}

/// The last evaluation of each seed.
pub fn final_points(summary: &RunSummary) -> Vec<Option<EvalPoint>> {
    summary
        .runs
        .iter()
        .map(|run| run.evals.last().copied())
        .collect()
}
