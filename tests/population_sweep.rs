//! `igoal sweep FILE --learner jax`: the pending trials of one population key trained as
//! one JAX population (CPU JAX here, the kernels' venv), each trial keeping its own
//! folder, store rows and status; a member trains to the same bits in a population of one
//! as among others; a killed sweep resumes to the same bytes; trials of two keys train as
//! two populations; what the population refuses fails its trial alone.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;

use igoal::algo::Learner;
use igoal::run::RunFolder;
use igoal::sweep::{self, Event, Store, Sweep, SweepOptions, TrialStatus};

/// HER on DigitFlip(4,2), one seed a trial, 4 envs: 2 learning rates x 2 seeds.
const SWEEP: &str = r#"
env = "digitflip:4,2"
algo = "her"
seeds = 1
steps = 1600
num_envs = 4
checkpoint_interval = 400

[dqn]
buffer_size = 1000
learning_starts = 200
hidden = [32]

[eval]
interval = 600
episodes = 10

[grid]
"dqn.learning_rate" = [5e-4, 1e-3]
first_seed = [0, 1]
"#;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "igoal-population-sweep-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn cli(dir: &Path, args: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_igoal"));
    command
        .current_dir(dir)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .env_remove("IGOAL_TEST_ABORT_IN_CHECKPOINT");
    command
}

/// `igoal sweep sweep.toml --out OUT --learner jax` with `extra` arguments; its stderr.
fn sweep_cli(dir: &Path, out: &str, extra: &[&str]) -> String {
    let mut args = vec!["sweep", "sweep.toml", "--out", out, "--learner", "jax"];
    args.extend_from_slice(extra);
    let output = cli(dir, &args).output().unwrap();
    let said = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(output.status.success(), "{said}");
    said
}

/// Every eval row of the store in `out`, floats as bits.
fn rows(out: &Path) -> Vec<(i64, u64, u64, Vec<Option<u64>>)> {
    Store::open(out)
        .unwrap()
        .evals(None)
        .unwrap()
        .iter()
        .map(|row| {
            let metrics = row.metrics.iter().map(|m| m.map(f64::to_bits)).collect();
            (row.trial, row.seed, row.step, metrics)
        })
        .collect()
}

/// The files of a trial folder that training writes deterministically.
const FILES: [&str; 3] = ["seeds.csv", "success.csv", "config.toml"];

fn same_files(a: &Path, b: &Path, trials: usize) {
    for trial in 0..trials {
        let folder = |out: &Path| out.join("trials").join(trial.to_string());
        for file in FILES {
            let read = |out: &Path| std::fs::read(folder(out).join(file)).unwrap();
            assert!(read(a) == read(b), "trial {trial}: {file} differs");
        }
        let seed = if trial % 2 == 0 { 0 } else { 1 };
        let snapshot = format!("snapshots/seed-{seed}.safetensors");
        let read = |out: &Path| std::fs::read(folder(out).join(&snapshot)).unwrap();
        assert!(read(a) == read(b), "trial {trial}: {snapshot} differs");
    }
}

/// Four trials as one population: all done, complete folders, `learner = "jax"` in each
/// stored config, the population announced. Four populations of one
/// (`--population-size 1`) train the same trials to the same evaluations but for rounding:
/// XLA's batched kernels on the CPU round by the population's size (measured here: TD
/// errors equal to about 1e-12 relative, success rates equal), so a trial's bits depend on
/// the population it trained in, its learning does not.
#[test]
fn a_jax_sweep_trains_its_trials_as_one_population_as_each_alone_but_for_rounding() {
    let dir = temp_dir("one");
    std::fs::write(dir.join("sweep.toml"), SWEEP).unwrap();
    let said = sweep_cli(&dir, "together", &[]);
    assert!(
        said.contains("population of 4 trials") && said.contains("trial(s) 0, 1, 2, 3"),
        "{said}"
    );
    let together = dir.join("together");
    let trials = Store::open(&together).unwrap().trials().unwrap();
    assert_eq!(trials.len(), 4);
    for trial in &trials {
        assert_eq!(trial.status, TrialStatus::Done, "{trial:?}");
        assert!(
            trial.config.contains("learner = \"jax\""),
            "{}",
            trial.config
        );
        assert!(matches!(
            RunFolder::read(&together.join(&trial.folder)),
            Ok(RunFolder::Complete)
        ));
    }
    // Every trial evaluated at 600, 1200 and 1600 env steps.
    let together_rows = Store::open(&together).unwrap().evals(None).unwrap();
    assert_eq!(together_rows.len(), 4 * 3);
    let said = sweep_cli(&dir, "alone", &["--population-size", "1"]);
    assert_eq!(said.matches("population of 1 trial ").count(), 4, "{said}");
    let alone_rows = Store::open(&dir.join("alone"))
        .unwrap()
        .evals(None)
        .unwrap();
    assert_eq!(alone_rows.len(), together_rows.len());
    for (a, b) in together_rows.iter().zip(&alone_rows) {
        assert_eq!((a.trial, a.seed, a.step), (b.trial, b.seed, b.step));
        for (x, y) in a.metrics.iter().zip(&b.metrics) {
            let close = match (x, y) {
                (Some(x), Some(y)) => (x - y).abs() <= 1e-4 * x.abs().max(y.abs()).max(1e-6),
                (x, y) => x == y,
            };
            assert!(close, "trial {} at {}: {a:?} vs {b:?}", a.trial, a.step);
        }
    }
    // The medians of the final success over the trials agree within their spread.
    let finals = |rows: &[igoal::sweep::EvalRow]| -> Vec<f64> {
        let mut values: Vec<f64> = rows
            .iter()
            .filter(|row| row.step == 1600)
            .map(|row| row.metrics[0].unwrap_or(0.0))
            .collect();
        values.sort_by(f64::total_cmp);
        values
    };
    let (a, b) = (finals(&together_rows), finals(&alone_rows));
    assert!(a[0] <= b[3] && b[0] <= a[3], "final success {a:?} vs {b:?}");
    // The two learning rates are different trials, not the same run twice.
    let td = |trial: i64| {
        together_rows
            .iter()
            .rfind(|row| row.trial == trial)
            .and_then(|row| row.metrics[2])
    };
    assert_ne!(td(0), td(2), "learning rates 5e-4 and 1e-3 agree");
    // The sweep was started with --learner jax: without it the trials differ, by name.
    let output = cli(&dir, &["sweep", "sweep.toml", "--out", "together"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && said.contains("learner = \"jax\""),
        "{said}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A population sweep killed inside a checkpoint write (the sixth: the second round of
/// the four members' checkpoints) resumes, all four trials as one population again, to
/// the store rows and files of one never stopped.
#[test]
fn a_killed_population_sweep_resumes_to_the_same_bytes() {
    // Both sweeps write `out` in their own folder: a snapshot names its run folder.
    let [whole, dir] = ["whole", "kill"].map(|name| {
        let dir = temp_dir(name);
        std::fs::write(dir.join("sweep.toml"), SWEEP).unwrap();
        dir
    });
    sweep_cli(&whole, "out", &[]);
    let output = cli(
        &dir,
        &["sweep", "sweep.toml", "--out", "out", "--learner", "jax"],
    )
    .env("IGOAL_TEST_ABORT_IN_CHECKPOINT", "6")
    .output()
    .unwrap();
    let said = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && said.contains("aborting inside a checkpoint write"),
        "{said}"
    );
    let killed = dir.join("out");
    let before = Store::open(&killed).unwrap().trials().unwrap();
    assert!(
        before.iter().all(|t| t.status == TrialStatus::Running),
        "{before:?}"
    );
    let said = sweep_cli(&dir, "out", &[]);
    assert!(
        said.contains("continue from their checkpoints") && said.contains("population of 4"),
        "{said}"
    );
    assert_eq!(rows(&killed), rows(&whole.join("out")));
    same_files(&whole.join("out"), &killed, 4);
    let _ = std::fs::remove_dir_all(&whole);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Trials of two network shapes train as two populations (one notice each); a trial of
/// IGOAL's control mode, which the population does not train, fails by name and alone.
#[test]
fn two_keys_train_as_two_populations_and_a_refused_trial_fails_alone() {
    let dir = temp_dir("keys");
    let text = SWEEP
        .replace("steps = 1600", "steps = 400")
        .replace("learning_starts = 200", "learning_starts = 100")
        .replace("interval = 600", "interval = 200")
        .replace(
            "\"dqn.learning_rate\" = [5e-4, 1e-3]",
            "\"dqn.hidden\" = [[32], [16]]",
        );
    let mut plan = Sweep::from_toml(&text, "keys.toml", Path::new(".")).unwrap();
    plan.set_learner(Learner::Jax);
    let notices = Mutex::new(Vec::new());
    let options = SweepOptions::default();
    let on_event = |event: Event| {
        if let Event::Notice(text) = event {
            notices.lock().unwrap().push(text.to_string());
        }
    };
    let outcome = sweep::run_sweep(&plan, &dir.join("out"), &options, &on_event).unwrap();
    assert_eq!(outcome.status.counts["done"], 4);
    let notices = notices.into_inner().unwrap();
    let populations: Vec<&String> = notices
        .iter()
        .filter(|text| text.starts_with("population of 2 trials"))
        .collect();
    assert_eq!(populations.len(), 2, "{notices:?}");
    assert!(populations[0].contains("hidden [32]") && populations[0].contains("0, 1"));
    assert!(populations[1].contains("hidden [16]") && populations[1].contains("2, 3"));

    let text = text
        .replace(
            "\"dqn.hidden\" = [[32], [16]]",
            "\"env_options.adversary\" = [\"random\", \"igoal:control\"]",
        )
        .replace("first_seed = [0, 1]\n", "");
    let mut plan = Sweep::from_toml(&text, "control.toml", Path::new(".")).unwrap();
    plan.set_learner(Learner::Jax);
    let outcome = sweep::run_sweep(&plan, &dir.join("control"), &options, &|_| {}).unwrap();
    assert_eq!(outcome.status.counts["done"], 1);
    let failed = &outcome.status.failed;
    assert_eq!(failed.len(), 1);
    assert_eq!(failed[0].id, 1);
    let error = failed[0].error.as_deref().unwrap_or_default();
    assert!(
        error.contains("learner") && error.contains("igoal:control"),
        "{error}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
