//! Evaluation that cannot mislead: the last step is always evaluated, `igoal eval` gives a
//! run's own final figure for its final snapshot, and the CLI's conventions around it (a
//! closed pipe ends quietly).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use igoal::run::{self, RunConfig};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-eval-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn igoal(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn json(output: &Output) -> serde_json::Value {
    assert!(output.status.success(), "{}", stderr(output));
    serde_json::from_slice(&output.stdout).unwrap()
}

/// One seed of DigitFlip(4, 2) on 8 envs: `steps` env steps, evaluated every `interval`.
fn small(steps: u64, interval: u64) -> RunConfig {
    let mut config = RunConfig {
        env: "digitflip:4,2".parse().unwrap(),
        seeds: 1,
        steps,
        num_envs: 8,
        ..RunConfig::default()
    };
    config.dqn.buffer_size = 10_000;
    config.dqn.learning_starts = 400;
    config.dqn.hidden = vec![32];
    (config.eval.interval, config.eval.episodes) = (interval, 20);
    config
}

fn evals(config: &RunConfig) -> (run::RunSummary, Vec<igoal::algo::EvalPoint>) {
    let summary = run::run(config, None, &|_, _| {}).unwrap();
    let evals = summary.runs[0].evals.clone();
    (summary, evals)
}

#[test]
fn the_last_step_is_evaluated_when_the_interval_does_not_divide_the_run() {
    let (summary, points) = evals(&small(5000, 4000));
    let steps: Vec<u64> = points.iter().map(|point| point.step).collect();
    assert_eq!(steps, [4000, 5000]);
    assert_eq!(summary.final_success[0], points[1].success_rate);
    assert_eq!(summary.median_final_success, points[1].success_rate);
    // Evaluating draws from no training stream: a run evaluated five times as often
    // trains the same bits, so its evaluations at 4000 and 5000 are the same.
    let (_, often) = evals(&small(5000, 1000));
    let often: Vec<_> = often
        .iter()
        .filter(|p| p.step % 4000 == 0 || p.step == 5000)
        .collect();
    assert_eq!(often.len(), 2);
    for (a, b) in points.iter().zip(often) {
        assert_eq!(a.step, b.step);
        assert_eq!(a.success_rate.to_bits(), b.success_rate.to_bits());
        assert_eq!(
            a.mean_success_length.to_bits(),
            b.mean_success_length.to_bits()
        );
    }
    assert!(summary.warnings.is_empty(), "{:?}", summary.warnings);
}

#[test]
fn an_interval_past_the_run_evaluates_its_last_step_and_says_so() {
    let config = small(480, 4000);
    let (summary, points) = evals(&config);
    let steps: Vec<u64> = points.iter().map(|point| point.step).collect();
    assert_eq!(steps, [480]);
    assert!(summary.median_final_success.is_finite());
    let said = summary.warnings.join("\n");
    assert!(
        said.contains("eval.interval = 4000 is more than steps = 480"),
        "{said}"
    );
    assert!(said.contains("only at its last step"), "{said}");
    let written = serde_json::to_value(&summary).unwrap();
    assert_eq!(
        written["warnings"].as_array().unwrap().len(),
        summary.warnings.len()
    );
    // 0 keeps its documented meaning: no evaluation at all, the last step's included.
    let (summary, points) = evals(&small(480, 0));
    assert!(points.is_empty());
    assert!(summary.median_final_success.is_nan());
    // A preset's summary has no `warnings` key: summary.json reads as before.
    let (summary, _) = evals(&small(480, 240));
    let written = serde_json::to_value(&summary).unwrap();
    assert!(written.get("warnings").is_none(), "{written}");
}

/// Trains `config` into `dir/run` with the CLI.
fn train(dir: &Path, config: &RunConfig) -> PathBuf {
    std::fs::write(dir.join("config.toml"), config.to_toml()).unwrap();
    let out = dir.join("run");
    let output = igoal(&[
        "train",
        "--config",
        dir.join("config.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    out
}

#[test]
fn igoal_eval_reproduces_the_runs_final_evaluation() {
    // The pool is the first run's final snapshots.
    let pool = temp_dir("reproduce-none").join("run/snapshots");
    let pool = format!("pool:{}", pool.display());
    for (name, adversary) in [
        ("none", "none"),
        ("random", "random"),
        ("pool", pool.as_str()),
    ] {
        let dir = temp_dir(&format!("reproduce-{name}"));
        let mut config = small(1000, 400);
        config.seeds = 2;
        config.eval.adversary = adversary.parse().unwrap();
        config.eval.episodes = 30;
        let out = train(&dir, &config);
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
        let seeds = std::fs::read_to_string(out.join("seeds.csv")).unwrap();
        for seed in 0..2u64 {
            let snapshot = out.join(format!("snapshots/seed-{seed}.safetensors"));
            let report = json(&igoal(&[
                "eval",
                snapshot.to_str().unwrap(),
                "--env",
                "digitflip:4,2",
                "--adversary",
                adversary,
                "--episodes",
                "30",
                "--json",
            ]));
            let rate = report["success_rate"].as_f64().unwrap();
            let expected = summary["final_success"][seed as usize].as_f64().unwrap();
            assert_eq!(
                rate.to_bits(),
                expected.to_bits(),
                "{name} seed {seed}: igoal eval {rate}, the run's final {expected}"
            );
            assert_eq!(report["episodes"], 30);
            assert_eq!(report["adversary"], *adversary);
            assert_eq!(report["trained"]["training_step"], 1000);
            let successes = report["successes"].as_u64().unwrap();
            // The report's numbers are written to 13 significant digits.
            assert_eq!(
                igoal::output::number::rounded(successes as f64 / 30.0),
                rate
            );
            let [low, high] = [0, 1].map(|k| report["success_rate_ci95"][k].as_f64().unwrap());
            assert!(low <= rate && rate <= high && 0.0 <= low && high <= 1.0);
            // The run's last row of this seed holds the same success rate and length.
            let last = seeds
                .lines()
                .rfind(|line| line.starts_with(&format!("{seed},1000,")))
                .unwrap_or_else(|| panic!("no step-1000 row of seed {seed} in {seeds}"));
            let length = last.split(',').nth(3).unwrap();
            match report["mean_success_length"].as_f64() {
                Some(mean) => assert_eq!(length.parse::<f64>().unwrap(), mean, "{last}"),
                None => assert!(successes == 0 && (length.is_empty() || length == "NaN")),
            }
        }
        // The text report says the same with its interval.
        let snapshot = out.join("snapshots/seed-0.safetensors");
        let output = igoal(&["eval", snapshot.to_str().unwrap(), "--adversary", adversary]);
        let text = String::from_utf8_lossy(&output.stdout);
        assert!(output.status.success(), "{}", stderr(&output));
        assert!(text.contains("95% Wilson interval"), "{text}");
        assert!(text.contains("of 200 episodes"), "{text}");
    }
    for name in ["none", "random", "pool"] {
        let _ = std::fs::remove_dir_all(temp_dir(&format!("reproduce-{name}")));
    }
}

#[test]
fn igoal_eval_names_what_does_not_fit() {
    let dir = temp_dir("errors");
    let out = train(&dir, &small(480, 480));
    let snapshot = out.join("snapshots/seed-0.safetensors");
    let snapshot = snapshot.to_str().unwrap();
    let refused = |args: &[&str], words: &[&str]| {
        let output = igoal(&[&["eval", snapshot], args].concat());
        assert!(!output.status.success(), "{args:?} was accepted");
        assert_eq!(output.status.code(), Some(1), "{args:?}");
        let said = stderr(&output);
        assert!(!said.contains("panicked"), "{said}");
        for word in words {
            assert!(said.contains(word), "{args:?}: `{word}` missing in {said}");
        }
    };
    refused(
        &["--env", "digitflip:5,3"],
        &["inputs", "digitflip:5,3", "trained on", "digitflip:4,2"],
    );
    refused(&["--env", "chess:8"], &["unknown env family"]);
    refused(&["--episodes", "0"], &["--episodes", "at least 1"]);
    refused(
        &["--episodes", "70000"],
        &["--episodes", "exceeds the limit of 65536"],
    );
    refused(&["--adversary", "policy"], &["names no network"]);
    refused(
        &["--adversary", "snapshot:/nonexistent.safetensors"],
        &["nonexistent"],
    );
    // Without --env, the env the snapshot was trained on; one episode says "episode".
    let output = igoal(&["eval", snapshot, "--episodes", "1"]);
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(text.contains("on digitflip:4,2 against none"), "{text}");
    assert!(text.contains("of 1 episode "), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_closed_pipe_ends_quietly() {
    // A pipe whose reading end is already closed: the first write fails with EPIPE,
    // which std's println! turns into a panic (exit 101).
    for args in [&["envs", "--json"][..], &["envs"][..]] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let output = Command::new(env!("CARGO_BIN_EXE_igoal"))
            .args(args)
            .stdin(Stdio::null())
            .stdout(writer)
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let said = stderr(&output);
        assert_eq!(output.status.code(), Some(0), "{args:?}: {said}");
        assert!(said.is_empty(), "{args:?}: {said}");
    }
}
