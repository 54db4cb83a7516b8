//! A sweep folder's section: the best trials' curves (each legend entry the trial's swept
//! values), the best trials with their configs, every trial; in both tables a column per
//! swept key (the trial's value of each key the sweep varies; a `[[points]]` trial's name
//! in a `point` column).

use std::path::Path;

#[cfg(feature = "sweep")]
use serde_json::Value;

#[cfg(feature = "sweep")]
use super::{BEST_TRIALS, final_row, quartiles, steps_text, steps_to_threshold};
use crate::error::Result;
#[cfg(feature = "sweep")]
use crate::output::Curve;
use crate::report::Page;

#[cfg(not(feature = "sweep"))]
pub fn sweep(_: &mut Page, dir: &Path, _: &str, _: u8) -> Result<()> {
    Err(crate::error::Error::Message(format!(
        "{} is a sweep folder; reading its store needs the `sweep` feature (a default \
         feature: build without --no-default-features, or with --features sweep)",
        dir.display()
    )))
}

/// Per seed, its `(step, success rate)` points.
#[cfg(feature = "sweep")]
type Seeds = Vec<Vec<(u64, f64)>>;

/// A trial's swept values, key by key: its overrides (JSON) as `(key, value)` pairs, a
/// `[[points]]` trial's `point` name first; values as TOML would write them, strings bare.
#[cfg(feature = "sweep")]
pub fn swept_values(overrides: &str) -> Vec<(String, String)> {
    let Ok(Value::Object(map)) = serde_json::from_str::<Value>(overrides) else {
        return Vec::new();
    };
    let value = |v: &Value| match v {
        Value::String(text) => text.clone(),
        v => v.to_string(),
    };
    let point = map.get("point").map(|v| ("point".to_string(), value(v)));
    let rest = map
        .iter()
        .filter(|(k, _)| k.as_str() != "point")
        .map(|(k, v)| (k.clone(), value(v)));
    point.into_iter().chain(rest).collect()
}

/// The swept keys over every trial, in order of first appearance (`point` first).
#[cfg(feature = "sweep")]
pub fn swept_keys(trials: &[Vec<(String, String)>]) -> Vec<String> {
    let mut keys: Vec<String> = Vec::new();
    for (key, _) in trials.iter().flatten() {
        if !keys.contains(key) {
            keys.push(key.clone());
        }
    }
    keys.sort_by_key(|key| key != "point");
    keys
}

#[cfg(feature = "sweep")]
pub fn sweep(page: &mut Page, dir: &Path, label: &str, level: u8) -> Result<()> {
    use crate::figures::{Figure as _, LineFigure};
    use crate::sweep::Store;
    // The best trials as `igoal sweep --status` ranks them.
    let status = crate::sweep::status(dir, BEST_TRIALS)?;
    let store = Store::open(dir)?;
    let (trials, evals) = (store.trials()?, store.evals(None)?);
    let file = status.file.as_str();
    page.heading(level, format!("{label} ({file})"));
    // Per trial: each seed's success curve, in step order (the store's order).
    let curves: Vec<(Seeds, Option<Curve>)> = trials
        .iter()
        .map(|trial| {
            let mut seeds: Vec<(u64, Vec<(u64, f64)>)> = Vec::new();
            for row in evals.iter().filter(|row| row.trial == trial.id) {
                let success = row.metrics[0].unwrap_or(f64::NAN);
                match seeds.last_mut() {
                    Some((seed, points)) if *seed == row.seed => points.push((row.step, success)),
                    _ => seeds.push((row.seed, vec![(row.step, success)])),
                }
            }
            let seeds: Vec<Vec<(u64, f64)>> = seeds.into_iter().map(|(_, p)| p).collect();
            let curve = (!seeds.is_empty())
                .then(|| Curve::aggregate(&seeds).ok())
                .flatten();
            (seeds, curve)
        })
        .collect();
    let values: Vec<Vec<(String, String)>> = trials
        .iter()
        .map(|trial| swept_values(&trial.overrides))
        .collect();
    let keys = swept_keys(&values);
    let legend = |index: usize| {
        let id = trials[index].id;
        let set: Vec<String> = values[index]
            .iter()
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        match set.is_empty() {
            true => format!("trial {id} (base)"),
            false => format!("trial {id}: {}", set.join(", ")),
        }
    };
    let row = |index: usize| {
        let (seeds, curve) = &curves[index];
        let finals = seeds.iter().filter_map(|points| points.last().map(|p| p.1));
        // A trial without evaluation rows has no curve: its steps are unknown.
        let steps = curve
            .as_ref()
            .map_or_else(|| "-".into(), |curve| steps_text(steps_to_threshold(curve)));
        let mut row = final_row(
            &trials[index].id.to_string(),
            seeds.len(),
            quartiles(finals),
            steps,
        );
        let cells = keys.iter().map(|key| {
            let found = values[index].iter().find(|(k, _)| k == key);
            found.map_or_else(|| "-".into(), |(_, v)| v.clone())
        });
        row.splice(1..1, cells);
        row
    };
    let best: Vec<usize> = status
        .best
        .iter()
        .filter_map(|brief| trials.iter().position(|trial| trial.id == brief.id))
        .collect();
    let counts: Vec<String> = status
        .counts
        .iter()
        .map(|(k, n)| format!("{n} {k}"))
        .collect();
    page.text(format!(
        "{} ({}); the best are the done trials with the highest median final success \
         (ties by trial id). The swept keys: {}.",
        crate::output::counted(status.trials as u64, "trial", "trials"),
        counts.join(", "),
        match keys.is_empty() {
            true => "none".to_string(),
            false => keys.join(", "),
        }
    ));
    if let Some(active) = &status.active {
        page.text(format!(
            "A sweep is writing this store now ({active}): these are the trials so far."
        ));
    }
    if let Some(interrupted) = &status.interrupted {
        page.text(format!(
            "The sweep that was writing this store was {interrupted}."
        ));
    }
    if !status.missing.is_empty() {
        let ids: Vec<String> = status.missing.iter().map(|t| t.id.to_string()).collect();
        page.text(format!(
            "Missing: trial(s) {} are done in the store, but their run folders are gone or \
             incomplete (removed by hand?); their rows below come from the store, and the \
             same sweep command trains them again.",
            ids.join(", ")
        ));
    }
    let mut figure = LineFigure::success_rate(format!("{file}: the best trials"));
    figure.x_label = super::plots::X_LABEL.into();
    figure.y_label = "Median success rate".into();
    for &index in &best {
        if let Some(curve) = &curves[index].1 {
            figure.push(legend(index), curve.clone());
        }
    }
    if !figure.series.is_empty() {
        let lines: Vec<&str> = figure.series.iter().map(|s| s.label.as_str()).collect();
        let caption = format!(
            "{label}: median success rate of the best trials over their seeds; {}. Lines: \
             {}.",
            super::plots::BAND,
            lines.join("; ")
        );
        page.figure(caption, figure.to_png()?);
    }
    let mut header: Vec<&str> = vec!["trial"];
    header.extend(keys.iter().map(String::as_str));
    header.extend(["seeds", "median final success", "IQR", "env steps to 0.9"]);
    page.heading(level + 1, "Best trials");
    page.table(&header, best.iter().map(|&i| row(i)).collect());
    for &index in &best {
        page.code(
            format!("trial {}: config", trials[index].id),
            &trials[index].config,
        );
    }
    page.heading(level + 1, "Every trial");
    header.extend(["status", "seconds", "folder", "error"]);
    let rows = (0..trials.len()).map(|index| {
        let trial = &trials[index];
        let mut row = row(index);
        let missing = status.missing.iter().any(|brief| brief.id == trial.id);
        row.push(match missing {
            true => format!("{} (folder missing)", trial.status),
            false => trial.status.to_string(),
        });
        row.push(
            trial
                .seconds
                .map_or_else(|| "-".into(), |s| format!("{s:.1}")),
        );
        row.push(trial.folder.display().to_string());
        row.push(trial.error.clone().unwrap_or_default());
        row
    });
    page.table(&header, rows.collect());
    if let Some(stored) = store.stored_sweep()? {
        page.code(format!("the sweep file ({})", stored.file), stored.text);
    }
    Ok(())
}

#[cfg(all(test, feature = "sweep"))]
mod tests {
    use super::*;

    #[test]
    fn swept_values_put_a_point_first_and_strings_bare() {
        let values = swept_values(r#"{"dqn.learning_rate":0.0005,"algo":"eher"}"#);
        assert_eq!(
            values,
            [
                ("algo".to_string(), "eher".to_string()),
                ("dqn.learning_rate".to_string(), "0.0005".to_string())
            ]
        );
        let point = swept_values(r#"{"algo":"her","point":"plain"}"#);
        assert_eq!(point[0], ("point".to_string(), "plain".to_string()));
        assert_eq!(
            swept_keys(&[point, values]),
            ["point", "algo", "dqn.learning_rate"]
        );
        assert!(swept_values("{}").is_empty() && swept_values("null").is_empty());
    }
}
