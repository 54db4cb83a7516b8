//! `igoal reproduce NAME`: each experiment set the paper reports as one command, at the
//! paper's seed counts and budgets ([`SETS`]), and `igoal reproduce all` (or `digitflip`,
//! `clevr-play`: every set's part on that env family, [`plan`]).
//!
//! A set is one or more experiment presets (each written by [`run_experiment`] into
//! `<out>/<preset>/`: figures, CSVs in the paper's columns, snapshots, `summary.json`), or
//! the difficulty map, which is its own driver ([`difficulty_map`]): HER with the `her-easy`
//! settings, 5 seeds, every DigitFlip(n, r) with n in 3..=9 and r in 1..=9, 30k env steps,
//! 1000 test episodes at the end; it writes `difficulty.csv` (one row per cell) and four
//! heatmaps (`success`, `variance`, `state_space`, `success_length`, each PNG and SVG).
//!
//! `smoke` runs every set on a tiny budget (1 seed, 64 env steps, 8 test episodes; the map
//! on 2 seeds) to check the whole path in CI.
//!
//! On Ray (`igoal reproduce NAME --ray`), [`ray_tasks`] splits the parts into tasks that
//! each write what a local run writes in one place, each done by `igoal reproduce SET
//! --task ID` ([`run_task`]): one per difficulty-map cell (it prints the [`Cell`] on a
//! line), one per stage of an experiment (the held-out agents, or a variant: a whole run
//! folder, [`run::run_stage`]), one per preset without variants (its one run folder). The
//! unit is the run folder, not the seed, because a run folder's `seeds.csv`, curves,
//! figures and `summary.json` are written from all its seeds together by the code a local
//! run uses; a seed of its own would need a second writer. Then [`reproduce_trained`]
//! finishes each set here with the local code: experiments resume over their complete
//! stages (read back from their final checkpoints) and write their figures, CSVs and
//! summaries; the map writes its files from the cells; so the bytes are a local run's.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use crate::algo::Learner;
use crate::env::registry::EnvKind;
use crate::error::{Error, Result};
use crate::figures::{Figure as _, Heatmap, digitflip_log10_state_space};
use crate::output::{counted, write_atomic};
use crate::run::{self, Experiment, RunConfig, RunFolder, TrainLock, run_experiment};

/// One experiment set of the paper.
#[derive(Clone, Copy, Debug)]
pub struct Set {
    pub name: &'static str,
    /// What it reproduces.
    pub about: &'static str,
    /// Its experiment presets, run in order; empty for the difficulty map.
    pub presets: &'static [&'static str],
}

/// The sets, in the paper's order.
pub const SETS: &[Set] = &[
    Set {
        name: "difficulty-map",
        about: "experiment 1: HER, 5 seeds, DigitFlip(n, r) for n in 3..=9, r in 1..=9, 30k steps, 1000 test episodes",
        presets: &[],
    },
    Set {
        name: "her-hard",
        about: "experiment 2: HER on hard DigitFlip(9,4), 6 seeds, 80k steps",
        presets: &["her-hard"],
    },
    Set {
        name: "mixins",
        about: "experiment 3: EHER's mix-in schedules on medium DigitFlip(9,3)",
        presets: &["mixin-medium"],
    },
    Set {
        name: "comparisons",
        about: "experiment 4: HER vs EHER vs CHER-RND on easy DigitFlip, HER vs EHER on hard, HER vs EHER vs CHER-RND on CLEVR-Play",
        presets: &["eher-easy", "eher-hard", "clevr-her"],
    },
    Set {
        name: "igoal",
        about: "experiment 5: EHER without and against a random adversary, IGOAL against it, on easy DigitFlip (the default step limit and the protocol's 4x) and CLEVR-Play",
        presets: &["igoal-easy", "igoal-easy-4x", "clevr-igoal"],
    },
    Set {
        name: "competent",
        about: "experiment 6: EHER and IGOAL against six held-out IGOAL adversaries (the default step limit, and the protocol's 4x with held-out agents of at least 0.95)",
        presets: &["igoal-competent", "igoal-competent-4x"],
    },
    Set {
        name: "control",
        about: "experiment 7: IGOAL, IGOAL using a control agent, EHER (the default step limit and the protocol's 4x)",
        presets: &["igoal-control", "igoal-control-4x"],
    },
    Set {
        name: "language",
        about: "CLEVR-Play's high level (designed, not trained, in the paper): a low level trained first, then 40 pushes on language goals with hindsight instruction relabelling, 6 seeds",
        presets: &["clevr-language"],
    },
];

/// The groups of sets `igoal reproduce` also takes: every set, and every set's DigitFlip
/// or CLEVR-Play part.
pub const GROUPS: [&str; 3] = ["all", "digitflip", "clevr-play"];

/// The set named `name`, or an error listing them.
pub fn set(name: &str) -> Result<&'static Set> {
    SETS.iter().find(|set| set.name == name).ok_or_else(|| {
        let names: Vec<_> = SETS.iter().map(|set| set.name).collect();
        Error::parameter(
            "reproduce",
            format!(
                "`{name}` is not one of {}, {}",
                names.join(", "),
                GROUPS.join(", ")
            ),
        )
    })
}

/// A set as one command runs it: the whole set, or its part on one env family.
#[derive(Clone, Debug)]
pub struct Part {
    pub set: &'static Set,
    /// Whether the difficulty map runs (the set is the map).
    pub map: bool,
    /// The presets that run, in the set's order.
    pub presets: Vec<&'static str>,
}

impl Part {
    /// All of `set`.
    pub fn whole(set: &'static Set) -> Part {
        Part {
            set,
            map: set.presets.is_empty(),
            presets: set.presets.to_vec(),
        }
    }
}

/// What `igoal reproduce NAME` runs, in order: one set, or a group ([`GROUPS`]):
/// `all`, `digitflip` (the difficulty map and every DigitFlip preset) or `clevr-play`
/// (every CLEVR-Play preset); sets with nothing of the group are left out.
pub fn plan(name: &str) -> Result<Vec<Part>> {
    let clevr = match name {
        "all" => None,
        "digitflip" => Some(false),
        "clevr-play" => Some(true),
        name => return Ok(vec![Part::whole(set(name)?)]),
    };
    let mut parts = Vec::new();
    for set in SETS {
        let mut part = Part::whole(set);
        if let Some(clevr) = clevr {
            part.map &= !clevr;
            let mut kept = Vec::new();
            for &preset in set.presets {
                let on_clevr = Experiment::preset(preset)?
                    .base
                    .env
                    .as_str()
                    .starts_with("clevr-play");
                if on_clevr == clevr {
                    kept.push(preset);
                }
            }
            part.presets = kept;
        }
        if part.map || !part.presets.is_empty() {
            parts.push(part);
        }
    }
    Ok(parts)
}

/// What one set produced.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SetSummary {
    pub name: String,
    pub folder: PathBuf,
    pub seconds: f64,
    /// Per preset: its name and median final success per variant.
    pub presets: Vec<(String, Vec<(String, f64)>)>,
}

/// How a reproduction trains: on the paper's budget or the smoke one, and with which
/// learner.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Options {
    /// The smoke budget ([`smoke`]).
    pub smoke: bool,
    /// `jax`: every run the population trains ([`RunConfig::learner_refusal`] says which) on
    /// it; the others, named on stderr, on faer.
    pub learner: Learner,
}

impl Options {
    /// Applies the options to every stage of `experiment` (`name` names it in notices).
    pub fn apply(&self, name: &str, experiment: &mut Experiment) {
        if self.smoke {
            smoke(experiment);
        }
        if self.learner == Learner::Faer {
            return;
        }
        // The base is the variants' template and trains nothing of its own: no notice.
        set_learner(&mut experiment.base, self.learner, None);
        if let Some(held_out) = &mut experiment.held_out {
            set_learner(
                held_out,
                self.learner,
                Some(&format!("{name}'s held-out agents")),
            );
        }
        for variant in &mut experiment.variants {
            let what = format!("{name}: {}", variant.name);
            set_learner(&mut variant.config, self.learner, Some(&what));
        }
    }

    /// The options' learner on `config` (`name` in the notice), where it trains it.
    fn apply_config(&self, config: &mut RunConfig, name: &str) {
        set_learner(config, self.learner, Some(name));
    }
}

/// `config.learner = learner` where `learner` trains it; otherwise it keeps its learner,
/// which stderr says with the reason when the run is `named`.
fn set_learner(config: &mut RunConfig, learner: Learner, named: Option<&str>) {
    let before = config.learner;
    config.learner = learner;
    if let Some(refusal) = config.learner_refusal() {
        config.learner = before;
        if let Some(name) = named {
            eprintln!("igoal: reproduce: {name} trains on {before}: {refusal}");
        }
    }
}

/// Shrinks every stage of an experiment to the smoke budget: 1 seed, 64 env steps, one
/// evaluation of 8 episodes, learning from step 32, IGOAL snapshots every 32 steps.
pub fn smoke(experiment: &mut Experiment) {
    experiment.edit(|config| {
        config.seeds = 1;
        config.steps = 64;
        config.num_envs = config.num_envs.min(16);
        config.dqn.learning_starts = 32;
        config.dqn.buffer_size = 10_000;
        config.eval.interval = 64;
        config.eval.episodes = 8;
        config.igoal.interval = 32;
    });
    // 64 steps train no competent adversary: a smoke run checks the plumbing, not the bar.
    experiment.held_out_min_success = None;
}

/// Checks, before anything trains, that every preset of `parts` can run here: its
/// experiment validates, and where one trains on CLEVR-Play a one-env CLEVR-Play batch can
/// be built (the `python` feature, the kernels' venv). Without it `reproduce all` would
/// stop at its first CLEVR-Play preset after the DigitFlip sets had run for many minutes.
pub fn preflight(parts: &[Part]) -> Result<()> {
    let mut physics_ready = false;
    for part in parts {
        for &name in &part.presets {
            let cannot = |error: Error| {
                Error::Message(format!(
                    "reproduce: preset {name} (set {}) cannot run here, so nothing was run: \
                     {error}; `igoal reproduce digitflip` runs every set's DigitFlip part",
                    part.set.name
                ))
            };
            let experiment = Experiment::preset(name)?;
            experiment.validate().map_err(cannot)?;
            if !physics_ready && experiment.base.env.as_str().starts_with("clevr-play") {
                let options = crate::env::registry::EnvOptions::default();
                crate::env::registry::make(
                    &crate::env::registry::EnvKind::ClevrPlay.into(),
                    1,
                    &options,
                )
                .map_err(cannot)?;
                physics_ready = true;
            }
        }
    }
    Ok(())
}

/// Runs `part` of a set into `out/<set name>/`. `progress(set, done, total)` gets env steps
/// within the running preset.
pub fn reproduce(
    part: &Part,
    out: &Path,
    options: Options,
    progress: &(dyn Fn(&str, u64, u64) + Sync),
) -> Result<SetSummary> {
    reproduce_trained(part, out, options, &Trained::default(), progress)
}

/// What was trained elsewhere (on Ray, by [`run_task`]) for [`reproduce_trained`] to finish.
#[derive(Clone, Debug, Default)]
pub struct Trained {
    /// Cells of the difficulty map: the map uses these and trains only the others.
    pub cells: Vec<Cell>,
    /// Whether complete parts are skipped (on Ray, where a failed task leaves the rest of
    /// every set complete, and the same command again trains only what is not): a complete
    /// difficulty map, experiment or run folder of a preset without variants is read back
    /// (its `summary.json`) rather than refused as a local run refuses it.
    pub skip_complete: bool,
}

/// [`reproduce`], with what `trained` holds taken as trained: the local code then writes
/// the same files a local run writes (experiments whose stages are complete resume, read
/// them back and write their figures, CSVs and summaries; the map writes its files from
/// its cells).
pub fn reproduce_trained(
    part: &Part,
    out: &Path,
    options: Options,
    trained: &Trained,
    progress: &(dyn Fn(&str, u64, u64) + Sync),
) -> Result<SetSummary> {
    let started = Instant::now();
    let set = part.set;
    let folder = out.join(set.name);
    let mut presets = Vec::new();
    if part.map && trained.skip_complete && folder.join("difficulty.csv").exists() {
        let json = read_summary(&folder)?;
        let finals = json["cells"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|cell| {
                let name = format!("digitflip:{},{}", cell["n"], cell["r"]);
                (name, cell["mean_success"].as_f64().unwrap_or(f64::NAN))
            })
            .collect();
        presets.push(("difficulty-map".to_string(), finals));
    } else if part.map {
        let cells = difficulty_map_with(&folder, options, &trained.cells, &|done, total| {
            progress(set.name, done, total)
        })?;
        let finals = cells
            .iter()
            .map(|cell| {
                (
                    format!("digitflip:{},{}", cell.n, cell.r),
                    cell.mean_success,
                )
            })
            .collect();
        presets.push(("difficulty-map".to_string(), finals));
    }
    for &name in &part.presets {
        let mut experiment = Experiment::preset(name)?;
        options.apply(name, &mut experiment);
        let preset_folder = folder.join(name);
        if trained.skip_complete && is_complete(&experiment, &preset_folder)? {
            let json = read_summary(&preset_folder)?;
            let median = |json: &serde_json::Value| {
                json["median_final_success"].as_f64().unwrap_or(f64::NAN)
            };
            let finals = match experiment.multi {
                false => vec![(experiment.variants[0].name.clone(), median(&json))],
                true => json["variants"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|variant| {
                        (
                            variant["name"].as_str().unwrap_or("").to_string(),
                            median(variant),
                        )
                    })
                    .collect(),
            };
            presets.push((name.to_string(), finals));
            continue;
        }
        let summary = run_experiment(&experiment, Some(&folder.join(name)), &|done, total| {
            progress(name, done, total)
        })
        .map_err(|error| Error::Message(format!("reproduce {}: {name}: {error}", set.name)))?;
        let finals = summary
            .variants
            .iter()
            .map(|variant| (variant.name.clone(), variant.median_final_success))
            .collect();
        presets.push((name.to_string(), finals));
    }
    Ok(SetSummary {
        name: set.name.to_string(),
        folder,
        seconds: started.elapsed().as_secs_f64(),
        presets,
    })
}

/// A folder's `summary.json`.
fn read_summary(folder: &Path) -> Result<serde_json::Value> {
    let path = folder.join("summary.json");
    let text = std::fs::read_to_string(&path).map_err(|error| Error::io(&path, error))?;
    serde_json::from_str(&text)
        .map_err(|error| Error::Message(format!("{}: {error}", path.display())))
}

/// Whether `folder` holds `experiment` complete: its run folder (without `[[variants]]`) or
/// the experiment folder says `complete`.
fn is_complete(experiment: &Experiment, folder: &Path) -> Result<bool> {
    if !experiment.multi {
        return Ok(matches!(RunFolder::read(folder)?, RunFolder::Complete));
    }
    let status = std::fs::read_to_string(folder.join(run::STATUS_FILE)).unwrap_or_default();
    Ok(folder.join("experiment.toml").is_file() && status.trim() == "complete")
}

/// What `igoal reproduce SET --task cell:N,R` prints before the cell's line (stdout may
/// carry other lines).
pub const CELL_PREFIX: &str = "igoal-cell ";

/// One piece of `igoal reproduce NAME --ray`: `igoal reproduce SET --out OUT --task ID`
/// (`--smoke` too with the smoke budget) run in the driver's working folder, on a node of
/// the cluster. Serialised for `igoal.tune.reproduce`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RayTask {
    /// The set it is part of.
    pub set: &'static str,
    /// `cell:N,R` (a difficulty-map cell), `PRESET` (a preset without variants: its run
    /// folder) or `PRESET/STAGE` (an experiment's stage, see [`run::stage_folders`]).
    pub id: String,
    /// The arguments after the binary.
    pub args: Vec<String>,
    /// The folder it writes (relative to the working folder where `--out` is), which the
    /// driver gets back from another node; none for a cell, which prints its result.
    pub folder: Option<PathBuf>,
    /// Folders it reads that another task writes or wrote (the held-out agents of the
    /// experiment of a variant that faces them): the task waits for the one that writes
    /// them, and gets their files on another node.
    pub inputs: Vec<PathBuf>,
}

/// The tasks of `parts` not done yet, in an order where a task comes after the ones whose
/// folders it reads, and the locks of the experiment folders their stages write (held
/// until the tasks are done; drop them before [`reproduce_trained`] takes them again).
/// Complete parts are skipped (a difficulty map written, a complete experiment or run
/// folder: see [`Trained::skip_complete`]), and so are an incomplete experiment's complete
/// stages; every other folder is checked as the local run checks it, before anything
/// trains (another experiment's folder is refused with the local run's error).
pub fn ray_tasks(
    parts: &[Part],
    out: &Path,
    options: Options,
    threads: usize,
) -> Result<(Vec<RayTask>, Vec<TrainLock>)> {
    let Some(out_text) = out.to_str() else {
        return Err(Error::parameter(
            "--out",
            format!(
                "{} is not UTF-8, and Ray tasks get it as text; choose an --out with a UTF-8 name",
                out.display()
            ),
        ));
    };
    let mut tasks = Vec::new();
    let mut locks = Vec::new();
    for part in parts {
        let set = part.set;
        let folder = out.join(set.name);
        let task = |id: String, folder: Option<PathBuf>, inputs: Vec<PathBuf>| {
            let mut args: Vec<String> = ["reproduce", set.name, "--out", out_text]
                .map(String::from)
                .into();
            if options.smoke {
                args.push("--smoke".into());
            }
            if options.learner != Learner::Faer {
                args.extend(["--learner".into(), options.learner.to_string()]);
            }
            args.extend([
                "--threads".into(),
                threads.to_string(),
                "--task".into(),
                id.clone(),
            ]);
            RayTask {
                set: set.name,
                id,
                args,
                folder,
                inputs,
            }
        };
        if part.map && !folder.join("difficulty.csv").exists() {
            for (n, r) in map_grid() {
                tasks.push(task(format!("cell:{n},{r}"), None, Vec::new()));
            }
        }
        for &name in &part.presets {
            let mut experiment = Experiment::preset(name)?;
            options.apply(name, &mut experiment);
            let run_folder = folder.join(name);
            experiment.validate()?;
            if is_complete(&experiment, &run_folder)? {
                continue;
            }
            if !experiment.multi {
                // Another config's run folder is refused when the task opens it.
                tasks.push(task(name.to_string(), Some(run_folder), Vec::new()));
                continue;
            }
            let lock = TrainLock::acquire(&run_folder).map_err(|error| {
                Error::Message(format!("reproduce {}: {name}: {error}", set.name))
            })?;
            let pending = run::prepare_stages(&experiment, &run_folder).map_err(|error| {
                Error::Message(format!("reproduce {}: {name}: {error}", set.name))
            })?;
            locks.push(lock);
            let held_out = experiment
                .held_out
                .as_ref()
                .map(|_| run_folder.join(run::HELD_OUT_STAGE));
            for stage in pending {
                let inputs = match &held_out {
                    Some(held_out) if stage != run::HELD_OUT_STAGE => vec![held_out.clone()],
                    _ => Vec::new(),
                };
                let stage_folder = run_folder.join(&stage);
                tasks.push(task(format!("{name}/{stage}"), Some(stage_folder), inputs));
            }
        }
    }
    Ok((tasks, locks))
}

/// Does task `id` of [`ray_tasks`] for `set` into `out`: trains a difficulty-map cell and
/// returns its line ([`Cell::to_line`]), or trains a preset's run folder or an experiment's
/// stage (returns `None`).
pub fn run_task(
    set: &'static Set,
    out: &Path,
    options: Options,
    id: &str,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Option<String>> {
    if let Some(cell) = id.strip_prefix("cell:") {
        let parsed = cell
            .split_once(',')
            .and_then(|(n, r)| Some((n.parse().ok()?, r.parse().ok()?)));
        let Some((n, r)) = parsed.filter(|cell| map_grid().any(|known| known == *cell)) else {
            return Err(Error::parameter(
                "--task",
                format!(
                    "`{id}` names no difficulty-map cell: cell:N,R with N in 3..=9, R in 1..=9"
                ),
            ));
        };
        let base = map_config(options)?;
        return Ok(Some(map_cell(&base, n, r, progress)?.to_line()));
    }
    let (name, stage) = match id.split_once('/') {
        Some((name, stage)) => (name, Some(stage)),
        None => (id, None),
    };
    if !set.presets.contains(&name) {
        return Err(Error::parameter(
            "--task",
            format!(
                "set {} has no preset `{name}`; its presets are: {}",
                set.name,
                set.presets.join(", ")
            ),
        ));
    }
    let mut experiment = Experiment::preset(name)?;
    options.apply(name, &mut experiment);
    let folder = out.join(set.name).join(name);
    let failed = |error: Error| Error::Message(format!("reproduce {}: {id}: {error}", set.name));
    match stage {
        Some(stage) => run::run_stage(&experiment, &folder, stage, progress).map_err(failed)?,
        None => {
            run_experiment(&experiment, Some(&folder), progress).map_err(failed)?;
        }
    }
    Ok(None)
}

/// One cell of the difficulty map.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Cell {
    pub n: usize,
    pub r: usize,
    /// Final success rate of each seed.
    pub final_success: Vec<f64>,
    /// Their mean (the paper's success rate) and sample variance (between-seed variance).
    pub mean_success: f64,
    pub variance: f64,
    /// Mean over seeds of the mean successful episode length (NaN where none succeeded).
    pub mean_success_length: f64,
    /// `log10 |S|`, `|S| = n (r + 1)^n`.
    pub log10_state_space: f64,
}

impl Cell {
    /// The cell on one line, every number in Rust's round-trip formatting (`NaN` for NaN):
    /// `n,r,mean_success_length,final_success...`, what [`Cell::from_line`] reads back bit
    /// for bit (the other fields follow from these).
    pub fn to_line(&self) -> String {
        let mut line = format!("{},{},{}", self.n, self.r, self.mean_success_length);
        for success in &self.final_success {
            line.push_str(&format!(",{success}"));
        }
        line
    }

    /// The cell [`Cell::to_line`] wrote.
    pub fn from_line(line: &str) -> Result<Cell> {
        let bad = || Error::Message(format!("`{line}` is not a difficulty-map cell's line"));
        let mut fields = line.trim().split(',');
        let n: usize = fields.next().and_then(|n| n.parse().ok()).ok_or_else(bad)?;
        let r: usize = fields.next().and_then(|r| r.parse().ok()).ok_or_else(bad)?;
        let numbers: Vec<f64> = fields
            .map(|field| field.parse().map_err(|_| bad()))
            .collect::<Result<_>>()?;
        let (&mean_success_length, final_success) = numbers.split_first().ok_or_else(bad)?;
        Ok(Cell::new(n, r, final_success.to_vec(), mean_success_length))
    }

    fn new(n: usize, r: usize, final_success: Vec<f64>, mean_success_length: f64) -> Cell {
        Cell {
            n,
            r,
            mean_success: mean(&final_success),
            variance: sample_variance(&final_success),
            mean_success_length,
            log10_state_space: digitflip_log10_state_space(n, r),
            final_success,
        }
    }
}

/// The map's cells, `(n, r)` for n in 3..=9 and r in 1..=9, in its order.
fn map_grid() -> impl Iterator<Item = (usize, usize)> {
    (3..=9).flat_map(|n| (1..=9).map(move |r| (n, r)))
}

/// The error when `out` already holds a difficulty map.
fn refuse_map(out: &Path) -> Result<()> {
    if out.join("difficulty.csv").exists() {
        return Err(Error::Message(format!(
            "{} already holds a difficulty map (difficulty.csv exists); choose another --out \
             or remove it",
            out.display()
        )));
    }
    Ok(())
}

/// The map's run config, every cell's but for its env.
fn map_config(options: Options) -> Result<RunConfig> {
    let mut base: RunConfig = run::preset("her-easy")?;
    base.algo = crate::algo::Algo::Her;
    (base.seeds, base.steps, base.eval.episodes) = match options.smoke {
        false => (5, 30_000, 1000),
        true => (2, 64, 8),
    };
    options.apply_config(&mut base, "difficulty-map");
    if options.smoke {
        base.dqn.learning_starts = 32;
        base.dqn.buffer_size = 10_000;
    }
    // One evaluation, at the end: the paper tests the trained models.
    base.eval.interval = base.steps;
    Ok(base)
}

/// Trains cell `(n, r)` of the map (its seeds in parallel); `progress(done, total)` gets
/// the cell's env steps over its seeds.
fn map_cell(
    base: &RunConfig,
    n: usize,
    r: usize,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Cell> {
    let config = RunConfig {
        env: EnvKind::DigitFlip { n, r: r as u32 }.into(),
        ..base.clone()
    };
    let summary = run::run(&config, None, progress)
        .map_err(|error| Error::Message(format!("digitflip:{n},{r}: {error}")))?;
    let lengths: Vec<f64> = summary
        .runs
        .iter()
        .filter_map(|run| run.evals.last().map(|point| point.mean_success_length))
        .filter(|length| length.is_finite())
        .collect();
    Ok(Cell::new(
        n,
        r,
        summary.final_success.clone(),
        mean(&lengths),
    ))
}

/// The difficulty map (see the module docs) into `out`; returns the cells.
pub fn difficulty_map(
    out: &Path,
    options: Options,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Vec<Cell>> {
    difficulty_map_with(out, options, &[], progress)
}

/// [`difficulty_map`], with the cells in `trained` taken as trained (on Ray): only the
/// others train here.
pub fn difficulty_map_with(
    out: &Path,
    options: Options,
    trained: &[Cell],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Vec<Cell>> {
    refuse_map(out)?;
    std::fs::create_dir_all(out).map_err(|error| Error::io(out, error))?;
    let base = map_config(options)?;
    let grid: Vec<(usize, usize)> = map_grid().collect();
    let per_cell = base.steps * base.seeds as u64;
    let total = per_cell * grid.len() as u64;
    // Cells in parallel as well as their seeds: 5 seeds on 2 cores, cell after cell, leave a
    // core idle for a fifth of every cell; rayon fills that with the next cell's seeds.
    // Every run is a pure function of its config and seed, so the cells do not depend on it.
    let done = AtomicU64::new(0);
    let cells = grid
        .par_iter()
        .map(|&(n, r)| {
            if let Some(cell) = trained.iter().find(|cell| (cell.n, cell.r) == (n, r)) {
                let now = done.fetch_add(per_cell, Ordering::Relaxed) + per_cell;
                progress(now.min(total), total);
                return Ok(cell.clone());
            }
            let reported = AtomicU64::new(0);
            map_cell(&base, n, r, &|cell_done, _| {
                // Reports of one cell may arrive out of order: count only its growth.
                let grown =
                    cell_done.saturating_sub(reported.fetch_max(cell_done, Ordering::Relaxed));
                let now = done.fetch_add(grown, Ordering::Relaxed) + grown;
                progress(now.min(total), total)
            })
        })
        .collect::<Result<Vec<Cell>>>()?;
    write_difficulty(out, &cells, &base)?;
    Ok(cells)
}

fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.iter().sum::<f64>() / values.len() as f64
}

fn sample_variance(values: &[f64]) -> f64 {
    if values.len() < 2 {
        return f64::NAN;
    }
    let mean = mean(values);
    values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (values.len() - 1) as f64
}

/// A heatmap of the map: file stem, title, colour bar label, the cell's value, fixed range.
type HeatmapSpec = (
    &'static str,
    String,
    &'static str,
    fn(&Cell) -> f64,
    Option<(f64, f64)>,
);

/// `difficulty.csv`, the four heatmaps and `summary.json`.
fn write_difficulty(out: &Path, cells: &[Cell], base: &RunConfig) -> Result<()> {
    // One row per cell; numbers as `crate::output::number::csv` writes them, NaN as `NaN`.
    let mut csv =
        String::from("n,r,seeds,mean_success,variance,mean_success_length,log10_state_space\n");
    for cell in cells {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            cell.n,
            cell.r,
            cell.final_success.len(),
            crate::output::number::csv(cell.mean_success),
            crate::output::number::csv(cell.variance),
            crate::output::number::csv(cell.mean_success_length),
            crate::output::number::csv(cell.log10_state_space)
        ));
    }
    write_atomic(&out.join("difficulty.csv"), csv.as_bytes())?;
    let value = |pick: fn(&Cell) -> f64| {
        move |n: usize, r: usize| {
            cells
                .iter()
                .find(|cell| cell.n == n && cell.r == r)
                .map_or(f64::NAN, pick)
        }
    };
    let seeds = base.seeds;
    let steps = base.steps;
    let figures: [HeatmapSpec; 4] = [
        (
            "success",
            format!(
                "HER success rate, {}, {steps} steps",
                counted(seeds as u64, "seed", "seeds")
            ),
            "success rate",
            |cell| cell.mean_success,
            Some((0.0, 1.0)),
        ),
        (
            "variance",
            format!(
                "Between-seed variance of the success rate ({})",
                counted(seeds as u64, "seed", "seeds")
            ),
            "variance",
            |cell| cell.variance,
            None,
        ),
        (
            "state_space",
            "log10 of the state-space size n (r + 1)^n".to_string(),
            "log10 |S|",
            |cell| cell.log10_state_space,
            None,
        ),
        (
            "success_length",
            "Mean successful episode length".to_string(),
            "steps",
            |cell| cell.mean_success_length,
            None,
        ),
    ];
    for (stem, title, label, pick, range) in figures {
        let mut heatmap = Heatmap::digitflip(title, label, value(pick));
        heatmap.range = range;
        heatmap.write(&out.join(stem))?;
    }
    let json = serde_json::json!({
        "config": base,
        "cells": cells,
    });
    let text = crate::output::number::to_json_pretty(&json);
    write_atomic(&out.join("summary.json"), text.as_bytes())?;
    Ok(())
}
