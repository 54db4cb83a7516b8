//! The report's per-seed tables and what a variant sets.

use std::path::Path;

use crate::report::Page;
use crate::run::SUCCESS_THRESHOLD;

/// One evaluation of one seed: what the per-seed table reads.
#[derive(Clone, Copy, Debug)]
pub struct SeedEval {
    pub seed: u64,
    pub step: u64,
    pub success_rate: f64,
    /// Mean length of the successful test episodes (NaN when none, or not recorded).
    pub success_length: f64,
}

const HEADER: [&str; 5] = [
    "seed",
    "final success",
    "env steps to 0.9",
    "final mean successful episode length",
    "evaluations",
];

/// A run folder's `seeds.csv` as [`SeedEval`]s, or why not (a missing file, a header
/// without `seed`, `step` and `success_rate`, a bad number).
pub fn read_seeds_csv(path: &Path) -> Result<Vec<SeedEval>, String> {
    let text = std::fs::read_to_string(path).map_err(|error| error.to_string())?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let column = |name: &str| header.iter().position(|h| h.trim() == name);
    let (Some(seed), Some(step), Some(success)) =
        (column("seed"), column("step"), column("success_rate"))
    else {
        return Err("its header lacks seed, step or success_rate".into());
    };
    let length = column("mean_success_length");
    let mut evals = Vec::new();
    for (index, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = || format!("line {} is not a row of its header", index + 2);
        let field = |at: usize| fields.get(at).copied().ok_or_else(bad);
        let value = |at: usize| -> Result<f64, String> {
            let text = field(at)?;
            match text {
                "" => Ok(f64::NAN),
                text => text.parse().map_err(|_| bad()),
            }
        };
        evals.push(SeedEval {
            seed: field(seed)?.parse().map_err(|_| bad())?,
            step: field(step)?.parse().map_err(|_| bad())?,
            success_rate: value(success)?,
            success_length: length.map_or(Ok(f64::NAN), value)?,
        });
    }
    Ok(evals)
}

/// Whether the CSV at `path` has a finite value in its column `name` (a run that measured
/// a TD error before it stopped).
pub fn has_finite(path: &Path, name: &str) -> bool {
    let Ok(text) = std::fs::read_to_string(path) else {
        return false;
    };
    let mut lines = text.lines();
    let header = lines.next().unwrap_or("");
    let Some(at) = header.split(',').position(|h| h.trim() == name) else {
        return false;
    };
    lines.any(|line| {
        let field = line.split(',').nth(at).unwrap_or("");
        field.trim().parse::<f64>().is_ok_and(f64::is_finite)
    })
}

/// Adds the per-seed table of `evals` (collapsed): each seed's last evaluation's success
/// and mean successful episode length, the first step its success reached
/// [`SUCCESS_THRESHOLD`], and how many evaluations it has.
pub fn per_seed(page: &mut Page, summary: String, evals: &[SeedEval]) {
    let mut seeds: Vec<u64> = evals.iter().map(|e| e.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    let rows = seeds.iter().map(|&seed| {
        let mut mine: Vec<&SeedEval> = evals.iter().filter(|e| e.seed == seed).collect();
        mine.sort_by_key(|e| e.step);
        let last = mine.last().expect("a seed has an evaluation");
        let reached = mine.iter().find(|e| e.success_rate >= SUCCESS_THRESHOLD);
        vec![
            seed.to_string(),
            super::number(last.success_rate),
            reached.map_or_else(|| "not reached".into(), |e| e.step.to_string()),
            match last.success_length.is_finite() {
                true => format!("{:.2}", last.success_length),
                false => "-".into(),
            },
            mine.len().to_string(),
        ]
    });
    page.details_table(summary, &HEADER, rows.collect());
}

/// Adds the per-seed table of the run folder `dir` from its `seeds.csv`, or a line saying
/// why there is none.
pub fn run_per_seed(page: &mut Page, dir: &Path, label: &str) {
    let path = dir.join("seeds.csv");
    if !path.is_file() {
        return;
    }
    match read_seeds_csv(&path) {
        Ok(evals) if evals.is_empty() => {}
        Ok(evals) => per_seed(
            page,
            format!("{label}: per seed (seeds.csv; steps are env steps)"),
            &evals,
        ),
        Err(problem) => page.text(format!(
            "{} is unreadable ({problem}): no per-seed table.",
            path.display()
        )),
    }
}

/// What each `[[variants]]` table of an `experiment.toml` sets besides its name, by
/// variant name: `algo = eher, dqn.relabel.mu = 0.5` (nested tables as dotted keys).
pub fn variant_parameters(experiment_toml: &str) -> Vec<(String, String)> {
    let Ok(table) = experiment_toml.parse::<toml::Table>() else {
        return Vec::new();
    };
    let Some(toml::Value::Array(variants)) = table.get("variants") else {
        return Vec::new();
    };
    variants
        .iter()
        .filter_map(|variant| {
            let variant = variant.as_table()?;
            let name = variant.get("name")?.as_str()?.to_string();
            let mut keys = Vec::new();
            for (key, value) in variant.iter().filter(|(k, _)| k.as_str() != "name") {
                flatten(key, value, &mut keys);
            }
            Some((name, keys.join(", ")))
        })
        .collect()
}

fn flatten(key: &str, value: &toml::Value, out: &mut Vec<String>) {
    match value {
        toml::Value::Table(table) => {
            for (inner, value) in table {
                flatten(&format!("{key}.{inner}"), value, out);
            }
        }
        toml::Value::String(text) => out.push(format!("{key} = {text}")),
        value => out.push(format!("{key} = {value}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_variant_names_what_it_sets() {
        let toml = "seeds = 2\n[[variants]]\nname = \"HER\"\nalgo = \"her\"\n\
                    [[variants]]\nname = \"EHER (mu = 0.5)\"\nalgo = \"eher\"\n\
                    dqn.relabel.mu = 0.5\n";
        assert_eq!(
            variant_parameters(toml),
            [
                ("HER".to_string(), "algo = her".to_string()),
                (
                    "EHER (mu = 0.5)".to_string(),
                    "algo = eher, dqn.relabel.mu = 0.5".to_string()
                ),
            ]
        );
    }
}
