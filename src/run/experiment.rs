//! Experiments: variants of a base run config (and optionally a held-out stage trained
//! first, whose agents the variants face), trained one after another into a run folder
//! each, then drawn in one figure with a summary per variant (the layout in
//! [`crate::run`]).

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::RunConfig;
use super::folder::{
    RunFolder, Stage, TrainLock, check_resumable_experiment, final_snapshot, refuse_existing,
    remove_checkpoints, write_status,
};
use super::merge::{
    config_table, deep_merge, one_line, still_held, table_difference, write_dotted,
};
use super::presets::preset_text;
use super::seeds::{RunSummary, run, run_in};
use crate::algo::{AlgoName, EvalPoint};
use crate::error::{Error, Result};
use crate::figures::{Figure as _, LineFigure};
use crate::output::{Curve, percentile_linear, write_atomic};

/// The success rate that [`VariantSummary::steps_to_0_9`] waits for.
pub const SUCCESS_THRESHOLD: f64 = 0.9;

/// One variant of an [`Experiment`]: a legend label and the run config it trains.
#[derive(Clone, Debug, PartialEq)]
pub struct Variant {
    /// Legend label, e.g. `EHER (mu = 0.5)`; its [`slug`] names the variant's run folder.
    pub name: String,
    pub config: RunConfig,
}

/// Variants of a base run config (see [`crate::run`] for the file format and layout).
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
                name: config.algo_name().label().into(),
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
        let text = super::config::read_config_text(path)?;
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
                variant.name = variant.config.algo_name().label().into();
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

/// The result of one variant of an experiment.
#[derive(Clone, Debug, serde::Serialize)]
pub struct VariantSummary {
    pub name: String,
    pub algo: AlgoName,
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
            algo: variant.config.algo_name(),
            env: variant.config.env.to_string(),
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
        if self.multi {
            crate::output::number::to_json_pretty(self)
        } else {
            crate::output::number::to_json_pretty(&self.variants[0].run)
        }
    }
}

/// Trains the variants of `experiment` one after another (each one's seeds in parallel, as
/// [`run`]) and, with `out`, writes each into `out/<slug of its name>/` and the combined
/// figures, CSVs, `experiment.toml` and `summary.json` into `out` (see [`crate::run`]).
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
        resuming = open_experiment(experiment, out, folders)?;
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
            let folder = out.join(HELD_OUT_STAGE);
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
                name: HELD_OUT_STAGE.into(),
                config: config.clone(),
            };
            let (dir, best) = held_out_pool(experiment, config, &folder, &run)?;
            best_snapshot = best;
            held_out = Some(VariantSummary::new(&variant, run)?);
            pool_dir = Some(dir);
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
            for folder in folders
                .iter()
                .flatten()
                .chain(Some(&out.join(HELD_OUT_STAGE)))
            {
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

/// The run folder of an experiment's held-out agents, inside the experiment's.
pub const HELD_OUT_STAGE: &str = "held-out";

/// Checks `out` for `experiment` and marks it running: an incomplete folder of this
/// experiment resumes (`true`); else neither `out` nor any of the stage `folders` may hold
/// a run or an experiment, and `experiment.toml` is written. A complete experiment, or
/// another one, is refused.
fn open_experiment(experiment: &Experiment, out: &Path, folders: &[PathBuf]) -> Result<bool> {
    let resuming = check_resumable_experiment(experiment, out)?;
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
    super::provenance::record_start(out)?;
    Ok(resuming)
}

/// What the variants take from the held-out agents' `run` in `folder`: the folder of their
/// final snapshots (`pool:@held-out`) and the best agent's snapshot (a variant's
/// `low_level = "@held-out"`: the highest final success, the first of equals), once every
/// agent is checked against `[held_out] min_success`.
fn held_out_pool(
    experiment: &Experiment,
    config: &RunConfig,
    folder: &Path,
    run: &RunSummary,
) -> Result<(PathBuf, PathBuf)> {
    let best = (0..run.seeds.len())
        .max_by(|&a, &b| {
            run.final_success[a]
                .total_cmp(&run.final_success[b])
                .then(b.cmp(&a))
        })
        .unwrap_or(0);
    let best_snapshot = folder.join(final_snapshot(run.seeds[best]));
    if let Some(bar) = experiment.held_out_min_success {
        check_competent(&run.seeds, &run.final_success, bar, config)?;
    }
    Ok((folder.join("snapshots"), best_snapshot))
}

/// The run folders of an experiment's stages, in training order: [`HELD_OUT_STAGE`] (with
/// `[held_out]`), then each variant's [`slug`]. An experiment without `[[variants]]` has
/// none: its one run is the experiment's folder itself.
pub fn stage_folders(experiment: &Experiment) -> Vec<String> {
    if !experiment.multi {
        return Vec::new();
    }
    let held_out = experiment
        .held_out
        .iter()
        .map(|_| HELD_OUT_STAGE.to_string());
    held_out
        .chain(
            experiment
                .variants
                .iter()
                .map(|variant| slug(&variant.name)),
        )
        .collect()
}

/// [`run_experiment`]'s start, for an experiment whose stages train apart, one
/// [`run_stage`] each (`igoal reproduce --ray`: a Ray task per stage), and which then
/// completes as [`run_experiment`] resumed over the same folder does: every stage read back
/// from its final checkpoints, the experiment's figures, CSVs and summary written from
/// them. Checks `out` as [`run_experiment`] does (a fresh experiment, or this one
/// incomplete), writes `experiment.toml`, marks it running, and returns the stages
/// ([`stage_folders`]) not complete yet. The caller holds `out`'s [`TrainLock`].
pub fn prepare_stages(experiment: &Experiment, out: &Path) -> Result<Vec<String>> {
    experiment.validate()?;
    if !experiment.multi {
        return Err(Error::Message(format!(
            "`{}` has no [[variants]]: it trains as one run into its folder, not in stages",
            experiment.name
        )));
    }
    let stages = stage_folders(experiment);
    let folders: Vec<PathBuf> = stages.iter().map(|stage| out.join(stage)).collect();
    open_experiment(experiment, out, &folders)?;
    let mut pending = Vec::new();
    for (stage, folder) in stages.into_iter().zip(&folders) {
        if !matches!(RunFolder::read(folder)?, RunFolder::Complete) {
            pending.push(stage);
        }
    }
    Ok(pending)
}

/// Trains `stage` (one of [`stage_folders`]) of the experiment that [`prepare_stages`]
/// opened in `out`, into `out/<stage>/`, exactly as [`run_experiment`] trains it there (an
/// incomplete stage continues from its checkpoints; a complete one is left as it is). A
/// variant that faces held-out agents first reads the complete [`HELD_OUT_STAGE`] back
/// (its snapshots, its best agent, the `min_success` check), as a resumed experiment does.
pub fn run_stage(
    experiment: &Experiment,
    out: &Path,
    stage: &str,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<()> {
    experiment.validate()?;
    let no_eval = |_: u64, _: &EvalPoint| ControlFlow::Continue(());
    let stages = stage_folders(experiment);
    if !stages.iter().any(|known| known == stage) {
        return Err(Error::Message(format!(
            "`{}` has no stage `{stage}`; its stages are: {}",
            experiment.name,
            stages.join(", ")
        )));
    }
    let folder = out.join(stage);
    if matches!(RunFolder::read(&folder)?, RunFolder::Complete) {
        return Ok(());
    }
    let (config, label) = match &experiment.held_out {
        Some(held_out) if stage == HELD_OUT_STAGE => (held_out.clone(), "[held_out]".to_string()),
        held_out => {
            let variant = experiment
                .variants
                .iter()
                .find(|variant| slug(&variant.name) == stage)
                .expect("a stage that is not the held-out agents' is a variant's");
            let config = match held_out {
                Some(held_out) => {
                    let held_folder = out.join(HELD_OUT_STAGE);
                    if !matches!(RunFolder::read(&held_folder)?, RunFolder::Complete) {
                        return Err(Error::Message(format!(
                            "variant `{}` faces the held-out agents of {}, which are not \
                             trained yet: train the {HELD_OUT_STAGE} stage first",
                            variant.name,
                            held_folder.display()
                        )));
                    }
                    let run = run_in(
                        held_out,
                        Some(&held_folder),
                        &|_, _| {},
                        &no_eval,
                        Stage::Reload,
                    )
                    .map_err(|error| stage_error("[held_out]", error))?;
                    let (dir, best) = held_out_pool(experiment, held_out, &held_folder, &run)?;
                    variant.config.with_held_out(&dir, &best)
                }
                None => variant.config.clone(),
            };
            (config, format!("variant `{}`", variant.name))
        }
    };
    run_in(&config, Some(&folder), progress, &no_eval, Stage::Part)
        .map_err(|error| stage_error(&label, error))?;
    Ok(())
}

/// A stage's error prefixed with the stage's name; an interruption passes unchanged (the
/// CLI names the resume command for it).
fn stage_error(stage: &str, error: Error) -> Error {
    match error {
        error @ Error::Interrupted { .. } => error,
        error => Error::Message(format!("{stage}: {error}")),
    }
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
        let seeds = crate::output::counted(first.seeds as u64, "seed", "seeds");
        let _ = write!(title, ", {seeds}");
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
                let [median, lq, uq] = [p.median, p.lq, p.uq].map(crate::output::number::csv);
                let _ = writeln!(csv, "{folder},{},{median},{lq},{uq}", p.step);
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
