//! A run folder's live metrics: `metrics.jsonl` line for line against `seeds.csv`, the
//! TensorBoard event file's scalars (read back with its framing and CRCs checked) against
//! `seeds.csv` and `success.csv`, wall times that agree, and `igoal report` on a run that
//! is still running. That a killed and resumed run writes the same lines is
//! `checkpoint`'s (`assert_same_outputs`); that the tensorboard package reads the event
//! files is py/tests/test_metrics.py's.

use std::path::{Path, PathBuf};

use igoal::output::events::{self, Scalar};
use igoal::run::{self, METRICS_FILE, MetricsLine, RunConfig, SEED_METRICS, TrainLock};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-metrics-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Three seeds of HER on DigitFlip(4, 2): TD errors undefined (NaN) at the first
/// evaluation, defined later; a median over an odd number of seeds.
fn config() -> RunConfig {
    let mut config = run::preset("her-easy-4-2").unwrap();
    config.seeds = 3;
    config.steps = 800;
    config.num_envs = 4;
    config.dqn.buffer_size = 2000;
    config.dqn.learning_starts = 150;
    config.dqn.hidden = vec![16];
    config.eval.interval = 100;
    config.eval.episodes = 10;
    config
}

/// `seeds.csv`'s rows: seed, step and the metric values (NaN as written).
fn seeds_csv(dir: &Path) -> Vec<(u64, u64, Vec<f64>)> {
    let text = std::fs::read_to_string(dir.join("seeds.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        format!("seed,step,{}", SEED_METRICS.join(","))
    );
    lines
        .map(|line| {
            let fields: Vec<&str> = line.split(',').collect();
            let values = fields[2..].iter().map(|x| x.parse().unwrap()).collect();
            (
                fields[0].parse().unwrap(),
                fields[1].parse().unwrap(),
                values,
            )
        })
        .collect()
}

/// `success.csv`'s (episode, median) pairs.
fn success_medians(dir: &Path) -> Vec<(u64, f64)> {
    let curve = igoal::output::read_curve_csv(&dir.join("success.csv")).unwrap();
    curve.points.iter().map(|p| (p.step, p.median)).collect()
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn scalars(dir: &Path) -> Vec<Scalar> {
    let files = events::event_files(dir).unwrap();
    assert_eq!(files.len(), 1, "one event file: {files:?}");
    events::read_scalars(&files[0]).unwrap()
}

/// `(step, value)` of `tag`, in file order.
fn series(scalars: &[Scalar], tag: &str) -> Vec<(u64, f32)> {
    let found = scalars.iter().filter(|s| s.tag == tag);
    found.map(|s| (s.step, s.value)).collect()
}

#[test]
fn metrics_lines_and_event_scalars_are_the_csvs() {
    let dir = temp_dir("lines");
    let out = dir.join("run");
    let before = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    let config = config();
    run::run(&config, Some(&out), &|_, _| {}).unwrap();

    // metrics.jsonl: seeds.csv's rows in its order, NaN as null, with wall times.
    let lines = run::read_metrics(&out.join(METRICS_FILE)).unwrap();
    let rows = seeds_csv(&out);
    assert_eq!(lines.len(), rows.len());
    assert_eq!(rows.len(), 3 * 8);
    for (line, (seed, step, values)) in lines.iter().zip(&rows) {
        assert_eq!((line.seed, line.point.step), (*seed, *step));
        for (name, (got, want)) in SEED_METRICS.iter().zip(line.metrics().iter().zip(values)) {
            assert!(
                same(*got, *want),
                "{name} of seed {seed} at {step}: {got} vs {want}"
            );
        }
        let wall_time = line.wall_time.expect("every line has its wall time");
        assert!(wall_time >= before - 1.0, "{wall_time} before the run");
    }
    assert!(
        lines.iter().any(|line| line.point.mean_td_error.is_nan())
            && lines.iter().any(|line| !line.point.mean_td_error.is_nan()),
        "the TD error is undefined before learning and defined after"
    );
    let text = std::fs::read_to_string(out.join(METRICS_FILE)).unwrap();
    assert!(text.contains("\"mean_td_error\":null"), "{text}");

    // The event file: each seed's finite metrics at each step, as 32-bit floats, with the
    // line's wall time; the medians are success.csv's.
    let scalars = scalars(&out);
    for seed in 0..config.seeds as u64 {
        for (index, metric) in SEED_METRICS.iter().enumerate() {
            let want: Vec<(u64, f32)> = rows
                .iter()
                .filter(|(s, _, values)| *s == seed && values[index].is_finite())
                .map(|(_, step, values)| (*step, values[index] as f32))
                .collect();
            assert_eq!(series(&scalars, &format!("{metric}/seed_{seed}")), want);
        }
    }
    let want: Vec<(u64, f32)> = success_medians(&out)
        .into_iter()
        .map(|(step, median)| (step, median as f32))
        .collect();
    assert_eq!(want.len(), 8);
    assert_eq!(series(&scalars, "success_rate/median"), want);
    for scalar in scalars.iter().filter(|s| s.tag.ends_with("/seed_1")) {
        let line = lines
            .iter()
            .find(|l| l.seed == 1 && l.point.step == scalar.step);
        assert_eq!(Some(scalar.wall_time), line.and_then(|l| l.wall_time));
    }
    // The TD error's median exists once every seed has one.
    let td = series(&scalars, "mean_td_error/median");
    assert!(!td.is_empty() && td.len() < 8, "{td:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_resumed_run_keeps_only_what_its_checkpoints_cover() {
    let dir = temp_dir("resume");
    let out = dir.join("run");
    let mut config = config();
    config.checkpoint_interval = 300;
    let reference = dir.join("reference");
    run::run(&config, Some(&reference), &|_, _| {}).unwrap();

    // A run killed after seeds 0 and 1 checkpointed at 600 env steps and seed 2 at 150: its
    // lines run past them (seed 0 to 700, seed 1 to 800, seed 2 to 200), one line is there
    // twice and the last one is cut short.
    run::run(&config, Some(&out), &|_, _| {}).unwrap();
    std::fs::write(out.join("status"), "running\n").unwrap();
    std::fs::remove_file(out.join("summary.json")).unwrap();
    let lines = run::read_metrics(&reference.join(METRICS_FILE)).unwrap();
    let mut killed: Vec<String> = lines
        .iter()
        .filter(|l| (l.seed == 0 && l.point.step <= 700) || l.seed == 1 || l.point.step <= 200)
        .map(|l| l.to_json_line().trim_end().to_owned())
        .collect();
    killed.push(killed[0].clone());
    killed.push("{\"seed\":1,\"st".into());
    std::fs::write(out.join(METRICS_FILE), killed.join("\n")).unwrap();
    for (seed, env_steps) in [(0, 600), (1, 600), (2, 150)] {
        write_checkpoint_at(&config, &run::checkpoint_file(&out, seed), seed, env_steps);
    }
    // The checkpoints are not a trainer's: every seed stops at its restore, after the
    // metrics were cut back to what the checkpoints cover.
    let resumed = run::run(&config, Some(&out), &|_, _| {});
    let error = resumed.err().unwrap().to_string();
    assert!(error.contains("does not fit this run"), "{error}");
    let kept: Vec<(u64, u64)> = run::read_metrics(&out.join(METRICS_FILE))
        .unwrap()
        .iter()
        .map(|l| (l.seed, l.point.step))
        .collect();
    let want: Vec<(u64, u64)> = [0, 1]
        .into_iter()
        .flat_map(|seed| (1..=6).map(move |k| (seed, 100 * k)))
        .chain([(2, 100)])
        .collect();
    assert_eq!(kept, want);
    // The event file holds those lines' scalars alone, the medians where all three seeds
    // have a line (step 100).
    let scalars = scalars(&out);
    assert_eq!(series(&scalars, "success_rate/seed_0").len(), 6);
    assert_eq!(series(&scalars, "success_rate/seed_2").len(), 1);
    let medians = series(&scalars, "success_rate/median");
    assert_eq!(medians.iter().map(|m| m.0).collect::<Vec<_>>(), [100]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A checkpoint file whose header says `seed` at `env_steps` under `config` (its payload is
/// not a trainer's, so loading it fails after the metrics were cut back).
fn write_checkpoint_at(config: &RunConfig, path: &Path, seed: u64, env_steps: u64) {
    let header = igoal::checkpoint::Header {
        env_id: config.env.to_string(),
        config_hash: config.hash(),
        seed,
        env_steps,
    };
    igoal::checkpoint::write(path, &header, b"not a trainer").unwrap();
}

#[test]
fn report_renders_a_running_run_from_its_metrics() {
    let dir = temp_dir("report");
    let out = dir.join("run");
    run::run(&config(), Some(&out), &|_, _| {}).unwrap();
    // The run as it stands halfway: status running, its lines up to step 400, no CSVs,
    // figures or summary yet.
    for file in [
        "summary.json",
        "seeds.csv",
        "success.csv",
        "success.png",
        "training_td_error.png",
    ] {
        std::fs::remove_file(out.join(file)).unwrap();
    }
    std::fs::write(out.join("status"), "running\n").unwrap();
    let lines = run::read_metrics(&out.join(METRICS_FILE)).unwrap();
    let text: String = lines
        .iter()
        .filter(|l| l.point.step <= 400)
        .map(MetricsLine::to_json_line)
        .collect();
    std::fs::write(out.join(METRICS_FILE), text).unwrap();

    let markdown = |dir: &Path| igoal::report::page(dir).unwrap().to_markdown("figures").0;
    {
        let _lock = TrainLock::acquire(&out).unwrap();
        let page = igoal::report::page(&out).unwrap();
        assert_eq!(page.figures(), 1, "the success curve so far");
        let text = markdown(&out);
        assert!(text.contains("running (as of step 400)"), "{text}");
        assert!(text.contains("3 of 3 seeds have evaluated"), "{text}");
        assert!(text.contains("median latest success"), "{text}");
    }
    // No process holds the lock: a killed run is not called running.
    let text = markdown(&out);
    assert!(text.contains("stopped at step 400"), "{text}");
    assert!(!text.contains("running (as of"), "{text}");
    // An interrupted one says its status.
    std::fs::write(out.join("status"), "interrupted: by SIGINT\n").unwrap();
    assert!(markdown(&out).contains("(status: interrupted: by SIGINT)"));
    // Without an evaluation yet the page says the run has not finished, as before.
    std::fs::write(out.join(METRICS_FILE), "").unwrap();
    let error = igoal::report::page(&out).err().unwrap().to_string();
    assert!(error.contains("no summary.json"), "{error}");
    let _ = std::fs::remove_dir_all(&dir);
}
