//! `igoal report FOLDER`: recognises what a folder holds and builds its [`Page`].
//!
//! | Folder | Recognised by | The page shows |
//! |---|---|---|
//! | sweep (`igoal sweep --out`) | `sweep.sqlite` | the best trials' curves, the best trials with their configs, every trial (a column per swept key), the sweep file |
//! | experiment (`[[variants]]`) | `experiment.toml` | provenance, the combined figures (legends name what each variant sets), final success per variant, per-seed tables, `experiment.toml` and each variant's `config.toml` |
//! | run (`igoal train --out`) | `config.toml` and `summary.json` | provenance, its figures, final success, the per-seed table, `config.toml` |
//! | run still running (or stopped) | `config.toml` and `metrics.jsonl`, no `summary.json` | headed `running (as of step N)` (or where it stopped): the success so far drawn from `metrics.jsonl`, per seed, `config.toml` |
//! | difficulty map | `difficulty.csv` | the four heatmaps, every cell's final success, the config |
//! | reproduce (`igoal reproduce --out`) | sub-folders (two levels deep) that are any of these | a table of contents, then a section per set in the paper's order ([`crate::reproduce::SETS`], numbered as docs/experiments.md's overview), its presets in the set's order |
//!
//! Every page opens with which igoal made it and when; each run or experiment section with
//! its provenance ([`provenance`]). Final success is the last evaluation of each seed: its
//! median and inter-quartile range over seeds (numpy's linear method), and the first
//! evaluation step at which the median success curve reaches [`SUCCESS_THRESHOLD`]. Steps
//! are env steps everywhere (`success.csv`'s `episode` column holds them: the paper's
//! name). The figures are the report's own, drawn from the CSVs ([`plots`], with
//! [`crate::figures`]).
//!
//! The TD-error figures name what they show, as the folders hold it: a run folder's
//! `training_td_error.*` is the **training TD error** (`seeds.csv`'s `mean_td_error`: the
//! mean absolute TD error of the training batches since the previous evaluation); an
//! experiment folder's `td_error.*` is the **candidate TD error** (`candidate_td_error`: the
//! mean absolute online TD error over every candidate goal of a probe batch, the paper's
//! TD-error figure). Each is the median over seeds with its inter-quartile band. Run folders
//! written before the training TD error had its own name hold it as `td_error.*`; the report
//! still draws it from there (`training_td_stem`).

mod page;
mod plots;
mod provenance;
mod sweep;
mod tables;

use std::path::{Path, PathBuf};

use serde_json::Value;

pub use self::page::{HTML_MARKER, MARKDOWN_MARKER, Page};
use self::plots::{Plot, plot};
use self::sweep::sweep;
use crate::algo::AlgoName;
use crate::error::{Error, Result};
use crate::output::{Curve, percentile_linear, read_curve_csv};
use crate::run::{RunConfig, SUCCESS_THRESHOLD};

/// How many sweep trials the page calls best (with their configs and curves).
pub const BEST_TRIALS: usize = 3;

const FINAL_HEADER: [&str; 5] = [
    "variant",
    "seeds",
    "median final success",
    "IQR",
    "env steps to 0.9",
];

/// The y-axis of the report's success figures.
const SUCCESS_AXIS: &str = "Median success rate";

/// How the report names what a run folder's `training_td_error.*` and an experiment
/// folder's `td_error.*` hold (see the module docs).
const TRAINING_TD: &str = "training TD error (mean |TD error| of the training batches since \
                           the previous evaluation)";
const CANDIDATE_TD: &str = "candidate TD error (mean |TD error| over every candidate goal of \
                            a probe batch, the paper's TD-error figure)";

/// The page of `dir` (see the module docs); an error naming what was expected when `dir`
/// is none of those folders.
pub fn page(dir: &Path) -> Result<Page> {
    if !dir.is_dir() {
        return Err(Error::Message(format!(
            "{} is not a folder; igoal report reads a run, experiment, reproduce or sweep \
             folder (the --out of igoal train, reproduce or sweep)",
            dir.display()
        )));
    }
    let name = dir.file_name().map_or_else(
        || dir.display().to_string(),
        |name| name.to_string_lossy().into_owned(),
    );
    let mut page = Page::new(format!("igoal report: {name}"));
    provenance::page_header(&mut page);
    let mut body = Page::new("");
    if !section(&mut body, dir, "", 2, 2)? {
        return Err(Error::Message(format!(
            "{} is not a run, experiment, reproduce or sweep folder: expected sweep.sqlite (igoal \
             sweep --out), experiment.toml (an experiment's folder), config.toml with \
             summary.json (igoal train --out), difficulty.csv (the difficulty map), or \
             sub-folders holding them (igoal reproduce --out)",
            dir.display()
        )));
    }
    if !is_leaf(dir) {
        page.contents();
    }
    page.append(body);
    Ok(page)
}

/// Whether `dir` is one folder of results (not a folder of them).
fn is_leaf(dir: &Path) -> bool {
    [
        "sweep.sqlite",
        "experiment.toml",
        "difficulty.csv",
        "config.toml",
    ]
    .iter()
    .any(|file| dir.join(file).is_file())
}

/// `folders` of `dir` in the paper's order where `dir` is a reproduce folder (`top`) or one
/// of its sets: the sets as [`crate::reproduce::SETS`] lists them, a set's presets in its
/// order; any other folder after them, by name.
fn paper_order(dir: &Path, top: bool, mut folders: Vec<PathBuf>) -> Vec<PathBuf> {
    use crate::reproduce::SETS;
    let name_of = |path: &Path| {
        path.file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned()
    };
    let order: Vec<&str> = match top {
        true => SETS.iter().map(|set| set.name).collect(),
        false => SETS
            .iter()
            .find(|set| set.name == name_of(dir))
            .map(|set| set.presets.to_vec())
            .unwrap_or_default(),
    };
    folders.sort_by_key(|path| {
        let name = name_of(path);
        order.iter().position(|n| *n == name).unwrap_or(order.len())
    });
    folders
}

/// Adds the section of `dir` (named `label` in headings and captions) and returns whether
/// it was one of the folders; `depth` is how many levels of sub-folders may still follow.
fn section(page: &mut Page, dir: &Path, label: &str, level: u8, depth: usize) -> Result<bool> {
    let at = |what: &str| {
        if label.is_empty() {
            what.to_string()
        } else {
            format!("{what}: {label}")
        }
    };
    if dir.join("sweep.sqlite").is_file() {
        sweep(page, dir, &at("Sweep"), level)?;
    } else if dir.join("experiment.toml").is_file() {
        experiment(page, dir, &at("Experiment"), level)?;
    } else if dir.join("difficulty.csv").is_file() {
        difficulty_map(page, dir, &at("Difficulty map"), level)?;
    } else if dir.join("config.toml").is_file() {
        run(page, dir, &at("Run"), level)?;
    } else if depth > 0 {
        let mut found = false;
        for sub in paper_order(dir, label.is_empty(), sub_folders(dir)?) {
            let name = sub.file_name().unwrap_or_default().to_string_lossy();
            let label = if label.is_empty() {
                name.into_owned()
            } else {
                format!("{label}/{name}")
            };
            let mut inner = Page::new("");
            // A set of a reproduce folder: headed by its number in the paper's order.
            let set = crate::reproduce::SETS
                .iter()
                .position(|set| set.name == label)
                .filter(|_| !is_leaf(&sub) || sub.join("difficulty.csv").is_file());
            let inner_level = match set {
                Some(index) => {
                    let set = &crate::reproduce::SETS[index];
                    inner.heading(level, format!("{}. {}", index + 1, set.name));
                    inner.text(format!("igoal reproduce {}: {}.", set.name, set.about));
                    level + 1
                }
                None => level,
            };
            if section(&mut inner, &sub, &label, inner_level, depth - 1)? {
                page.append(inner);
                found = true;
            }
        }
        return Ok(found);
    } else {
        return Ok(false);
    }
    Ok(true)
}

fn sub_folders(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|error| Error::io(dir, error))?;
    let mut folders: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok().map(|entry| entry.path()))
        .filter(|path| {
            path.is_dir()
                && !path
                    .file_name()
                    .is_some_and(|n| n.as_encoded_bytes().starts_with(b"."))
        })
        .collect();
    folders.sort();
    Ok(folders)
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|error| Error::io(path, error))
}

fn read_json(path: &Path) -> Result<Value> {
    serde_json::from_str(&read(path)?)
        .map_err(|error| Error::Message(format!("{}: not valid JSON: {error}", path.display())))
}

/// Median and quartiles of the finite values (NaN for none).
fn quartiles(values: impl IntoIterator<Item = f64>) -> (f64, f64, f64) {
    let mut sorted: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    let at = |q| percentile_linear(&sorted, q);
    (at(0.5), at(0.25), at(0.75))
}

fn steps_to_threshold(curve: &Curve) -> Option<u64> {
    let reached = curve.points.iter().find(|p| p.median >= SUCCESS_THRESHOLD);
    reached.map(|point| point.step)
}

fn number(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.3}")
    } else {
        "-".into()
    }
}

/// A row of the final-success table.
fn final_row(
    name: &str,
    seeds: usize,
    (median, lq, uq): (f64, f64, f64),
    steps: String,
) -> Vec<String> {
    let iqr = if lq.is_finite() {
        format!("{lq:.3} to {uq:.3}")
    } else {
        "-".into()
    };
    vec![name.into(), seeds.to_string(), number(median), iqr, steps]
}

/// The "steps to 0.9" cell of a curve that was read: the step, or `not reached`.
fn steps_text(steps: Option<u64>) -> String {
    steps.map_or_else(|| "not reached".into(), |s| s.to_string())
}

fn seeds_finals(summary: &Value) -> Vec<f64> {
    let finals = summary["final_success"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    finals
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN))
        .collect()
}

fn run(page: &mut Page, dir: &Path, label: &str, level: u8) -> Result<()> {
    let summary_path = dir.join("summary.json");
    if !summary_path.is_file() && running_run(page, dir, label, level)? {
        return Ok(());
    }
    if !summary_path.is_file() {
        let status = match crate::run::RunFolder::read(dir) {
            Ok(crate::run::RunFolder::Incomplete { status, .. }) => status,
            Ok(_) => "no status".into(),
            Err(error) => error.to_string(),
        };
        let resume = match status.contains("resume with") {
            true => String::new(),
            false => format!("; resume it with `igoal train --resume {}`", dir.display()),
        };
        let unfinished = format!(
            "{} has config.toml but no summary.json: the run did not finish (status: \
             {status}){resume}",
            dir.display()
        );
        // Inside a reproduce folder the other sections still stand.
        if label == "Run" {
            return Err(Error::Message(unfinished));
        }
        page.heading(level, label);
        page.text(unfinished);
        return Ok(());
    }
    let summary = read_json(&summary_path)?;
    let algo = serde_json::from_value::<AlgoName>(summary["algo"].clone());
    let algo = algo.map_or_else(|_| text(&summary["algo"]), |algo| algo.label().into());
    let env = text(&summary["env"]);
    page.heading(level, format!("{label} ({algo} on {env})"));
    provenance::section(page, dir, summary["seconds"].as_f64());
    // An unknown value is `missing`, never `not reached`.
    let curve = dir.join("success.csv");
    let steps = match curve.is_file() {
        true => match read_curve_csv(&curve) {
            Ok(curve) => steps_text(steps_to_threshold(&curve)),
            Err(error) => {
                page.text(format!("{} is unreadable: {error}", curve.display()));
                "missing (success.csv unreadable)".into()
            }
        },
        false => {
            page.text(format!(
                "{} is missing: the steps to {SUCCESS_THRESHOLD} are unknown, and the \
                 success figure cannot be checked against it.",
                curve.display()
            ));
            "missing (no success.csv)".into()
        }
    };
    let finals = seeds_finals(&summary);
    let row = final_row(
        &algo,
        finals.len(),
        quartiles(finals.iter().copied()),
        steps,
    );
    page.table(&FINAL_HEADER, vec![row]);
    // A run with evaluations draws its figures (its seeds.csv says whether it has any).
    let evaluated =
        has_rows(&dir.join("seeds.csv")) || finals.iter().any(|success| success.is_finite());
    let seeds = crate::output::counted(finals.len() as u64, "seed", "seeds");
    let name = |_: &str| Some(algo.clone());
    let success = Plot {
        stem: "success",
        title: format!("{algo} on {env}, {seeds}: median, IQR band"),
        y_label: SUCCESS_AXIS,
        caption: format!("{label}: median success rate over seeds"),
        rate: true,
    };
    plot(page, dir, success, &name, evaluated)?;
    let td = Plot {
        stem: training_td_stem(dir),
        title: format!("{algo} on {env}: training TD error"),
        y_label: "Median training |TD error|",
        caption: format!("{label}: {TRAINING_TD}, median over seeds"),
        rate: false,
    };
    // Training draws it once a TD error was measured (not before learning starts).
    let measured = tables::has_finite(&dir.join("seeds.csv"), "mean_td_error");
    plot(page, dir, td, &name, measured)?;
    tables::run_per_seed(page, dir, label);
    page.code(
        format!("{label}: config.toml"),
        read(&dir.join("config.toml"))?,
    );
    Ok(())
}

/// The file stem of a run folder's training TD error: `training_td_error`, or, for an old
/// run folder written before that name (one with `td_error.csv` or `td_error.png` and no
/// `training_td_error.*`), the fallback `td_error`, which held the training TD error there.
fn training_td_stem(dir: &Path) -> &'static str {
    let has = |stem: &str| {
        ["csv", "png"]
            .iter()
            .any(|ext| dir.join(format!("{stem}.{ext}")).is_file())
    };
    match !has("training_td_error") && has("td_error") {
        true => "td_error",
        false => "training_td_error",
    }
}

/// The section of a run that has not finished, drawn from its `metrics.jsonl` (the
/// evaluations so far) and `config.toml`, its heading saying how far it got: `running (as
/// of step N)` while an `igoal train` holds its lock, else what its status says. False when
/// it has no evaluation yet.
fn running_run(page: &mut Page, dir: &Path, label: &str, level: u8) -> Result<bool> {
    let lines = crate::run::read_metrics(&dir.join(crate::run::METRICS_FILE))?;
    let Some(as_of) = lines.iter().map(|line| line.point.step).max() else {
        return Ok(false);
    };
    let config = RunConfig::load(&dir.join("config.toml"))?;
    let status = std::fs::read_to_string(dir.join(crate::run::STATUS_FILE)).unwrap_or_default();
    let status = status.trim();
    let state = if status == "running" && crate::run::folder::train_lock_held(dir) {
        format!("running (as of step {as_of})")
    } else if status == "running" {
        format!(
            "stopped at step {as_of} (its status says running, but no igoal process trains \
             into it: killed?)"
        )
    } else {
        format!("stopped at step {as_of} (status: {status})")
    };
    let algo = config.algo_name().label();
    page.heading(
        level,
        format!("{label} ({algo} on {}): {state}", config.env),
    );
    // Each seed's success rates by step, seeds in order.
    let mut seeds: Vec<(u64, Vec<(u64, f64)>)> = Vec::new();
    for line in &lines {
        let point = (line.point.step, line.point.success_rate);
        match seeds.iter_mut().find(|(seed, _)| *seed == line.seed) {
            Some((_, points)) => points.push(point),
            None => seeds.push((line.seed, vec![point])),
        }
    }
    seeds.sort_by_key(|(seed, _)| *seed);
    seeds
        .iter_mut()
        .for_each(|(_, points)| points.sort_by_key(|p| p.0));
    let series: Vec<Vec<(u64, f64)>> = seeds.into_iter().map(|(_, points)| points).collect();
    let curve = Curve::aggregate(&series).ok();
    page.text(format!(
        "{} of {} seeds have evaluated so far (metrics.jsonl; the run writes its CSVs, \
         figures and summary when it ends). The table's success is each seed's latest \
         evaluation; the figure's curve runs up to the last step every seed has reached.",
        series.len(),
        config.seeds
    ));
    let latest = series
        .iter()
        .filter_map(|points| points.last().map(|p| p.1));
    let row = final_row(
        algo,
        series.len(),
        quartiles(latest),
        steps_text(curve.as_ref().and_then(steps_to_threshold)),
    );
    let mut header = FINAL_HEADER;
    header[2] = "median latest success";
    page.table(&header, vec![row]);
    if let Some(curve) = curve {
        use crate::figures::{Figure as _, LineFigure, Series};
        let title = format!(
            "{algo} on {}, {} seeds, as of step {as_of}",
            config.env,
            series.len()
        );
        let mut figure = LineFigure::success_rate(title).with_series(Series::new(algo, curve));
        figure.x_label = plots::X_LABEL.into();
        figure.y_label = SUCCESS_AXIS.into();
        page.figure(
            format!(
                "{label}: median success rate over seeds so far (metrics.jsonl); {}",
                plots::BAND
            ),
            figure.to_png()?,
        );
    }
    let evals: Vec<tables::SeedEval> = lines
        .iter()
        .map(|line| tables::SeedEval {
            seed: line.seed,
            step: line.point.step,
            success_rate: line.point.success_rate,
            success_length: line.point.mean_success_length,
        })
        .collect();
    tables::per_seed(
        page,
        format!("{label}: per seed so far (metrics.jsonl; steps are env steps)"),
        &evals,
    );
    page.code(
        format!("{label}: config.toml"),
        read(&dir.join("config.toml"))?,
    );
    Ok(true)
}

/// Whether a CSV file exists with a row below its header.
fn has_rows(path: &Path) -> bool {
    std::fs::read_to_string(path).is_ok_and(|text| text.lines().nth(1).is_some())
}

fn text(value: &Value) -> String {
    value
        .as_str()
        .map_or_else(|| value.to_string(), str::to_string)
}

fn experiment(page: &mut Page, dir: &Path, label: &str, level: u8) -> Result<()> {
    if !dir.join("summary.json").is_file() {
        return unfinished_experiment(page, dir, label, level);
    }
    let summary = read_json(&dir.join("summary.json"))?;
    page.heading(level, format!("{label} ({})", text(&summary["name"])));
    provenance::section(page, dir, summary["seconds"].as_f64());
    let experiment_toml = read(&dir.join("experiment.toml"))?;
    let parameters = tables::variant_parameters(&experiment_toml);
    let sets = |name: &str| {
        let found = parameters.iter().find(|(n, _)| n == name);
        found.map_or_else(String::new, |(_, keys)| keys.clone())
    };
    let variants = summary["variants"].as_array().cloned().unwrap_or_default();
    let held_out = summary.get("held_out").filter(|v| !v.is_null()).cloned();
    let rows = variants.iter().chain(&held_out).map(|variant| {
        let value = |key: &str| variant[key].as_f64().unwrap_or(f64::NAN);
        let stats = (
            value("median_final_success"),
            value("final_success_lq"),
            value("final_success_uq"),
        );
        let seeds = variant["seeds"].as_u64().unwrap_or(0) as usize;
        // null: the summary says the median never reached 0.9; absent: unknown.
        let steps = match variant.get("steps_to_0_9") {
            Some(Value::Null) => steps_text(None),
            Some(steps) => steps
                .as_u64()
                .map_or_else(|| format!("missing ({steps})"), |s| s.to_string()),
            None => "missing (not in summary.json)".into(),
        };
        let name = text(&variant["name"]);
        let mut row = final_row(&name, seeds, stats, steps);
        row.insert(1, sets(&name));
        row
    });
    let mut header = FINAL_HEADER.to_vec();
    header.insert(1, "what it sets");
    page.table(&header, rows.collect());
    // The legend: each variant's name and what it sets, by the CSVs' folder slugs.
    let legend = |folder: &str| {
        let variant = variants
            .iter()
            .chain(&held_out)
            .map(|variant| text(&variant["name"]))
            .find(|name| crate::run::experiment::slug(name) == folder);
        Some(match variant {
            Some(name) if !sets(&name).is_empty() => format!("{name}: {}", sets(&name)),
            Some(name) => name,
            None => folder.to_string(),
        })
    };
    let name = text(&summary["name"]);
    let success = Plot {
        stem: "success",
        title: format!("{name}: success rate per variant (median, IQR band)"),
        y_label: SUCCESS_AXIS,
        caption: format!(
            "{label}: median success rate over seeds per variant, each legend entry the \
             variant's name and what it sets"
        ),
        rate: true,
    };
    plot(
        page,
        dir,
        success,
        &legend,
        has_rows(&dir.join("success.csv")),
    )?;
    let td = Plot {
        stem: "td_error",
        title: format!("{name}: candidate TD error"),
        y_label: "Median candidate |TD error|",
        caption: format!("{label}: {CANDIDATE_TD}, median over seeds per variant"),
        rate: false,
    };
    plot(page, dir, td, &legend, has_rows(&dir.join("td_error.csv")))?;
    for variant in variants.iter().chain(&held_out) {
        let name = text(&variant["name"]);
        let folder = variant["folder"]
            .as_str()
            .and_then(|folder| Path::new(folder).file_name().map(|f| dir.join(f)))
            .filter(|folder| folder.is_dir())
            .unwrap_or_else(|| dir.join(crate::run::experiment::slug(&name)));
        tables::run_per_seed(page, &folder, &format!("{label}: {name}"));
    }
    page.code(format!("{label}: experiment.toml"), experiment_toml);
    for sub in sub_folders(dir)? {
        let config = sub.join("config.toml");
        if config.is_file() {
            let name = sub.file_name().unwrap_or_default().to_string_lossy();
            page.code(format!("{label}: {name}/config.toml"), read(&config)?);
        }
    }
    Ok(())
}

/// An experiment that has not finished: a section per stage folder, each a run (complete,
/// or drawn from its `metrics.jsonl` so far), then `experiment.toml`.
fn unfinished_experiment(page: &mut Page, dir: &Path, label: &str, level: u8) -> Result<()> {
    let status = std::fs::read_to_string(dir.join(crate::run::STATUS_FILE)).unwrap_or_default();
    page.heading(
        level,
        format!("{label}: not finished (status: {})", status.trim()),
    );
    provenance::section(page, dir, None);
    page.text(
        "The experiment writes its combined figures and summary when every variant is done; \
         here is each variant's folder as it stands.",
    );
    for sub in sub_folders(dir)? {
        if sub.join("config.toml").is_file() {
            let name = sub.file_name().unwrap_or_default().to_string_lossy();
            run(page, &sub, &format!("{label}: {name}"), level + 1)?;
        }
    }
    page.code(
        format!("{label}: experiment.toml"),
        read(&dir.join("experiment.toml"))?,
    );
    Ok(())
}

fn difficulty_map(page: &mut Page, dir: &Path, label: &str, level: u8) -> Result<()> {
    let summary = read_json(&dir.join("summary.json"))?;
    page.heading(level, label);
    let figures = [
        ("success", "success rate"),
        ("variance", "between-seed variance"),
        ("state_space", "log10 of the state-space size"),
        ("success_length", "mean successful episode length"),
    ];
    for (stem, what) in figures {
        plots::embed(page, dir, stem, format!("{label}: {what}"), true)?;
    }
    let cells = summary["cells"].as_array().cloned().unwrap_or_default();
    let rows = cells.iter().map(|cell| {
        let finals = seeds_finals(cell);
        let name = format!("digitflip:{},{}", cell["n"], cell["r"]);
        let mut row = final_row(&name, finals.len(), quartiles(finals), String::new());
        row[4] = number(cell["variance"].as_f64().unwrap_or(f64::NAN));
        row
    });
    let mut header = FINAL_HEADER;
    header[4] = "between-seed variance";
    page.table(&header, rows.collect());
    // The config as the run config file it was (JSON in summary.json).
    let config = serde_json::from_value::<RunConfig>(summary["config"].clone());
    let config = config.map_or_else(|_| summary["config"].to_string(), |c| c.to_toml());
    page.code(format!("{label}: config of every cell (env aside)"), config);
    Ok(())
}
