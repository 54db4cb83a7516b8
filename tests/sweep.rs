//! Sweeps: sweep files resolved into trials, the SQLite store, resuming after a kill, one
//! writer per store, and results that do not depend on --jobs.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use super::common::TINY;
use igoal::sweep::{
    self, EvalRow, Event, Store, Sweep, SweepLock, SweepOptions, TrialRecord, TrialStatus,
};

/// A fresh folder for one test, removed by the test when it passes.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-sweep-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn parse(text: &str) -> Sweep {
    Sweep::from_toml(text, "test.toml", Path::new(".")).unwrap_or_else(|error| panic!("{error}"))
}

/// Writes `text` as `dir/sweep.toml` and returns its path.
fn write_sweep(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("sweep.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run_in(sweep: &Sweep, out: &Path, jobs: usize) -> sweep::SweepOutcome {
    let options = SweepOptions {
        jobs,
        ..SweepOptions::default()
    };
    sweep::run_sweep(sweep, out, &options, &|_| {}).unwrap_or_else(|error| panic!("{error}"))
}

/// Eval rows with every float as its bits, for exact comparison.
fn bits(rows: &[EvalRow]) -> Vec<(i64, u64, u64, Vec<Option<u64>>)> {
    rows.iter()
        .map(|row| {
            let metrics = row.metrics.iter().map(|m| m.map(f64::to_bits)).collect();
            (row.trial, row.seed, row.step, metrics)
        })
        .collect()
}

fn trials(out: &Path) -> Vec<TrialRecord> {
    Store::open(out).unwrap().trials().unwrap()
}

fn evals(out: &Path) -> Vec<EvalRow> {
    Store::open(out).unwrap().evals(None).unwrap()
}

#[test]
fn sweep_files_resolve_to_deterministic_trials() {
    let text = format!(
        r#"{TINY}
[grid]
"dqn.learning_rate" = [3e-4, 1e-3]
dqn.target_update_interval = [250, 500, 1000]

[random]
samples = 4
seed = 7
"dqn.gamma" = {{ uniform = [0.8, 0.95] }}
"dqn.batch_size" = {{ loguniform = [16, 128] }}
"eval.episodes" = {{ uniform = [10, 30] }}
"dqn.hidden" = {{ choice = [[16], [32, 32]] }}
"#
    );
    let sweep = parse(&text);
    assert_eq!(sweep.trials.len(), 2 * 3 * 4);
    assert_eq!(parse(&text), sweep, "the same file gives the same trials");
    for (id, trial) in sweep.trials.iter().enumerate() {
        assert_eq!(trial.id, id);
        let config = &trial.config;
        // The top-level keys, the grid and the draws all reach the config.
        assert_eq!(
            (config.seeds, config.steps, config.eval.interval),
            (2, 600, 200)
        );
        assert!([3e-4, 1e-3].contains(&config.dqn.learning_rate), "{id}");
        assert!([250, 500, 1000].contains(&config.dqn.target_update_interval));
        assert!((0.8..0.95).contains(&config.dqn.gamma));
        assert!((16..=128).contains(&config.dqn.batch_size));
        assert!((10..=30).contains(&config.eval.episodes));
        assert!(config.dqn.hidden == [16] || config.dqn.hidden == [32, 32]);
        assert_eq!(
            trial
                .overrides
                .iter()
                .map(|(key, _)| key.as_str())
                .collect::<Vec<_>>()[..2],
            ["dqn.learning_rate", "dqn.target_update_interval"]
        );
    }
    // The grid's last key varies fastest; each grid point crosses the same 4 draws.
    let tui: Vec<u64> = sweep
        .trials
        .iter()
        .step_by(4)
        .map(|t| t.config.dqn.target_update_interval)
        .collect();
    assert_eq!(tui, [250, 500, 1000, 250, 500, 1000]);
    let draws = |point: usize| -> Vec<u32> {
        sweep.trials[point * 4..point * 4 + 4]
            .iter()
            .map(|t| t.config.dqn.gamma.to_bits())
            .collect()
    };
    assert_eq!(draws(0), draws(5));
    assert_ne!(draws(0)[0], draws(0)[1], "the samples differ");
    // Another seed draws other values.
    let other = parse(&text.replace("seed = 7", "seed = 8"));
    assert_ne!(
        other.trials[0].config.dqn.gamma,
        sweep.trials[0].config.dqn.gamma
    );
    // Without a grid or draws: one trial, the base with the top-level keys.
    let single = parse(TINY);
    assert_eq!(single.trials.len(), 1);
    assert!(single.trials[0].overrides.is_empty());
}

#[test]
fn malformed_sweep_files_name_the_field_and_the_file() {
    let cases: &[(&str, &[&str])] = &[
        ("stepz = 3", &["bad.toml", "stepz"]),
        ("steps = \"many\"", &["bad.toml", "`steps`", "string"]),
        (
            "[dqn]\nlerning_rate = 1e-3",
            &["bad.toml", "dqn.lerning_rate"],
        ),
        (
            "[grid]\n\"dqn.lerning_rate\" = [1e-3]",
            &["bad.toml", "dqn.lerning_rate", "lerning_rate"],
        ),
        (
            "[grid]\n\"dqn.learning_rate\" = []",
            &["bad.toml", "grid.dqn.learning_rate", "empty"],
        ),
        ("[grid]\nsteps = 100", &["bad.toml", "grid.steps", "list"]),
        // A repeated grid value would train one trial twice.
        (
            "[grid]\nsteps = [100, 200, 100]",
            &[
                "bad.toml",
                "`grid.steps`",
                "value 100 twice",
                "entries 0 and 2",
            ],
        ),
        (
            "[grid]\n\"dqn.learning_rate\" = [1, 1.0]",
            &["bad.toml", "grid.dqn.learning_rate", "1.0 twice"],
        ),
        (
            "[grid]\nsteps = [100, \"x\"]",
            &["bad.toml", "grid.steps", "\"x\""],
        ),
        (
            "[random]\nsamples = \"four\"\nsteps = { uniform = [1, 9] }",
            &["bad.toml", "random.samples"],
        ),
        (
            "[random]\nsteps = { uniform = [1, 9] }",
            &["bad.toml", "random.samples", "missing"],
        ),
        (
            "[random]\nsamples = 2\nsteps = { normal = [1, 9] }",
            &["bad.toml", "`random.steps`", "unknown variant `normal`"],
        ),
        (
            "[random]\nsamples = 2\nsteps = { uniform = [1, 9], choice = [3] }",
            &["bad.toml", "`random.steps`", "found keys choice, uniform"],
        ),
        (
            "[random]\nsamples = 2\nsteps = { uniform = [9, 1] }",
            &["bad.toml", "random.steps", "below"],
        ),
        (
            "[random]\nsamples = 2\n\"dqn.learning_rate\" = { loguniform = [0, 1] }",
            &["bad.toml", "dqn.learning_rate", "positive"],
        ),
        (
            "[random]\nsamples = 2",
            &["bad.toml", "[random] has no keys"],
        ),
        (
            "[grid]\nsteps = [1, 2]\n[random]\nsamples = 1\nsteps = { uniform = [1, 9] }",
            &["bad.toml", "`steps`", "both swept"],
        ),
        (
            "[grid]\ndqn = [{ gamma = 0.9 }]\n\"dqn.gamma\" = [0.8]",
            &["bad.toml", "`dqn` and `dqn.gamma`"],
        ),
        (
            "base = \"eher-easy\"",
            &["bad.toml", "`base`", "eher-easy", "variants"],
        ),
        (
            "base = \"nowhere.toml\"",
            &["bad.toml", "`base`", "nowhere.toml", "her-easy"],
        ),
        ("base = 3", &["bad.toml", "`base`", "integer"]),
        ("grid = 3", &["bad.toml", "`grid`", "table"]),
        ("steps = ", &["bad.toml", "line 1"]),
    ];
    for (text, wanted) in cases {
        let error = Sweep::from_toml(text, "bad.toml", Path::new("."))
            .err()
            .unwrap_or_else(|| panic!("accepted: {text}"))
            .to_string();
        for piece in *wanted {
            assert!(error.contains(piece), "{text:?}: {error:?} lacks {piece:?}");
        }
    }
    // A config that parses but does not validate is refused before anything trains,
    // naming the trial.
    let sweep = parse(&format!("{TINY}\n[grid]\nnum_envs = [4, 0]"));
    let error = sweep.validate().unwrap_err().to_string();
    assert!(
        error.contains("test.toml") && error.contains("trial 1") && error.contains("num_envs"),
        "{error}"
    );
    let out = temp_dir("invalid");
    assert!(
        sweep::run_sweep(
            &sweep,
            &out.join("store"),
            &SweepOptions::default(),
            &|_| {}
        )
        .is_err()
    );
    assert!(!out.join("store").exists(), "nothing written");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_store_round_trips_every_trial_and_evaluation() {
    let dir = temp_dir("round-trip");
    // A run config file as the base, relative to the sweep file.
    std::fs::write(
        dir.join("base.toml"),
        "env = \"digitflip:4,2\"\nalgo = \"her\"\n",
    )
    .unwrap();
    let body = TINY.replace("base = \"her-easy-4-2\"", "base = \"base.toml\"");
    let path = write_sweep(
        &dir,
        &format!("{body}\n[grid]\n\"dqn.learning_rate\" = [5e-4, 2e-3]\n"),
    );
    let sweep = Sweep::load(&path).unwrap();
    let out = dir.join("out");
    let outcome = run_in(&sweep, &out, 1);
    assert_eq!((outcome.ran, outcome.status.trials), (2, 2));
    assert_eq!(outcome.status.counts["done"], 2);
    assert_eq!(outcome.status.best.len(), 2);

    let store = Store::open(&out).unwrap();
    let stored = store.stored_sweep().unwrap().unwrap();
    assert_eq!(
        (stored.text.as_str(), stored.hash.as_str()),
        (sweep.text.as_str(), sweep.hash.as_str())
    );
    let records = store.trials().unwrap();
    for (record, trial) in records.iter().zip(&sweep.trials) {
        assert_eq!(record.status, TrialStatus::Done);
        assert_eq!(record.attempts, 1);
        assert_eq!(record.overrides, trial.overrides_json());
        let folder = out.join(&record.folder);
        assert_eq!(folder, out.join("trials").join(trial.id.to_string()));
        // The stored config is the run folder's, and the rows are its seeds.csv.
        assert_eq!(
            record.config,
            std::fs::read_to_string(folder.join("config.toml")).unwrap()
        );
        let csv = std::fs::read_to_string(folder.join("seeds.csv")).unwrap();
        let from_csv: Vec<EvalRow> = csv
            .lines()
            .skip(1)
            .map(|line| {
                let fields: Vec<&str> = line.split(',').collect();
                EvalRow {
                    trial: record.id,
                    seed: fields[0].parse().unwrap(),
                    step: fields[1].parse().unwrap(),
                    metrics: fields[2..]
                        .iter()
                        .map(|x| Some(x.parse::<f64>().unwrap()).filter(|x| !x.is_nan()))
                        .collect(),
                }
            })
            .collect();
        let rows = store.evals(Some(record.id)).unwrap();
        assert_eq!(rows.len(), 2 * 3, "2 seeds x 3 evaluations");
        assert_eq!(bits(&rows), bits(&from_csv));
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(folder.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(
            record.median_final_success,
            summary["median_final_success"].as_f64()
        );
    }
    // Run again: nothing left to train.
    let again = run_in(&sweep, &out, 2);
    assert_eq!(again.ran, 0);
    assert_eq!(again.status, outcome.status);
    assert_eq!(sweep::status(&out, 5).unwrap().active, None);

    // A changed file is refused, naming what differs; an edit that keeps the trials is not.
    let changed = Sweep::from_toml(
        &sweep.text.replace("steps = 600", "steps = 800"),
        "changed.toml",
        &dir,
    )
    .unwrap();
    let error = sweep::run_sweep(&changed, &out, &SweepOptions::default(), &|_| {})
        .unwrap_err()
        .to_string();
    for piece in ["changed.toml", "steps = 600", "steps = 800", "new --out"] {
        assert!(error.contains(piece), "{error} lacks {piece}");
    }
    let grown = Sweep::from_toml(
        &sweep.text.replace("[5e-4, 2e-3]", "[5e-4, 2e-3, 1e-2]"),
        "grown.toml",
        &dir,
    )
    .unwrap();
    let error = sweep::run_sweep(&grown, &out, &SweepOptions::default(), &|_| {})
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("only in the file now: #2 {\"dqn.learning_rate\":0.01}"),
        "{error}"
    );
    let comment =
        Sweep::from_toml(&format!("# a note\n{}", sweep.text), "noted.toml", &dir).unwrap();
    let notices = std::sync::Mutex::new(Vec::new());
    let outcome = sweep::run_sweep(&comment, &out, &SweepOptions::default(), &|event| {
        if let Event::Notice(text) = event {
            notices.lock().unwrap().push(text.to_string());
        }
    })
    .unwrap();
    assert_eq!(outcome.ran, 0);
    assert!(notices.into_inner().unwrap()[0].contains("same 2 trials"));
    assert_eq!(bits(&evals(&out)), bits(&store.evals(None).unwrap()));
    let _ = std::fs::remove_dir_all(&dir);
}

const GRID: &str = "\n[grid]\n\"dqn.learning_rate\" = [5e-4, 1e-3, 2e-3]\n\"dqn.target_update_interval\" = [250, 500]\n";

#[test]
fn jobs_do_not_change_the_results() {
    let dir = temp_dir("jobs");
    let sweep = parse(&format!("{TINY}{GRID}"));
    let one = run_in(&sweep, &dir.join("one"), 1);
    let two = run_in(&sweep, &dir.join("two"), 2);
    assert_eq!((one.ran, two.ran), (6, 6));
    assert_eq!(
        bits(&evals(&dir.join("one"))),
        bits(&evals(&dir.join("two")))
    );
    assert_eq!(evals(&dir.join("one")).len(), 6 * 2 * 3);
    let finals = |out: &Path| -> Vec<Option<u64>> {
        trials(out)
            .iter()
            .map(|t| t.median_final_success.map(f64::to_bits))
            .collect()
    };
    assert_eq!(finals(&dir.join("one")), finals(&dir.join("two")));
    let _ = std::fs::remove_dir_all(&dir);
}

fn cli(args: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_igoal"));
    command.args(args).stdin(Stdio::null());
    command
}

#[test]
fn a_killed_sweep_resumes_and_finishes_every_trial_once() {
    let dir = temp_dir("kill");
    // Longer trials than the others here, so some still run when the first is done.
    // Checkpoints every 200 env steps: a trial killed mid-run continues from one.
    let text = format!(
        "{}{GRID}",
        TINY.replace("steps = 600", "steps = 1200\ncheckpoint_interval = 200")
    );
    let file = write_sweep(&dir, &text);
    let out = dir.join("out");
    let (file_arg, out_arg) = (file.to_str().unwrap(), out.to_str().unwrap());
    let mut child = cli(&["sweep", file_arg, "--out", out_arg, "--jobs", "2"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    loop {
        // Kill once a trial is done and another runs.
        let count =
            |trials: &[TrialRecord], status| trials.iter().filter(|t| t.status == status).count();
        let (done, running) = Store::open(&out)
            .and_then(|store| store.trials())
            .map(|trials| {
                (
                    count(&trials, TrialStatus::Done),
                    count(&trials, TrialStatus::Running),
                )
            })
            .unwrap_or((0, 0));
        // ... and a running trial has a checkpoint to continue from.
        let checkpointed = || {
            Store::open(&out)
                .and_then(|store| store.trials())
                .unwrap_or_default()
                .iter()
                .filter(|t| t.status == TrialStatus::Running)
                .any(|t| {
                    out.join(&t.folder)
                        .join("checkpoints/seed-0.ckpt")
                        .is_file()
                })
        };
        if done >= 1 && running >= 1 && checkpointed() {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the sweep ended before a trial was done: {status}");
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "no trial done in 60 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = trials(&out);
    let done_before: Vec<i64> = before
        .iter()
        .filter(|t| t.status == TrialStatus::Done)
        .map(|t| t.id)
        .collect();
    assert!(
        done_before.len() < before.len(),
        "killed while trials were left: {before:?}"
    );
    let running: Vec<i64> = before
        .iter()
        .filter(|t| t.status == TrialStatus::Running)
        .map(|t| t.id)
        .collect();
    assert!(!running.is_empty(), "killed while a trial ran");
    let rows_before = bits(&evals(&out));
    assert!(
        rows_before.iter().all(|row| done_before.contains(&row.0)),
        "rows only for done trials"
    );
    let status = sweep::status(&out, 3).unwrap();
    assert_eq!(status.active, None, "the dead sweep's lock is gone");
    assert_eq!(status.counts["running"], running.len());
    // Readers say the sweep is gone, naming its pid, and how to resume.
    let gone = format!("interrupted (process {} is gone)", child.id());
    let said = status.interrupted.clone().unwrap_or_default();
    assert!(
        said.contains(&gone) && said.contains("igoal sweep"),
        "{said}"
    );
    let printed = cli(&["sweep", "--status", "--out", out_arg])
        .output()
        .unwrap();
    let printed = String::from_utf8_lossy(&printed.stdout);
    assert!(printed.contains(&gone), "{printed}");

    let resumed = cli(&["sweep", file_arg, "--out", out_arg, "--jobs", "2", "--json"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "{stderr}");
    assert!(stderr.contains("resuming"), "{stderr}");
    assert!(
        stderr.contains("continue from their checkpoints"),
        "{stderr}"
    );
    let outcome: serde_json::Value = serde_json::from_slice(&resumed.stdout).unwrap();
    assert_eq!(outcome["ran"], before.len() - done_before.len());
    assert_eq!(outcome["restarted"], serde_json::json!(running));
    assert_eq!(outcome["counts"]["done"], 6);

    // Every trial done exactly once: the finished ones untouched, the interrupted ones
    // trained a second time, the rest once.
    let after = trials(&out);
    assert_eq!(after.len(), 6);
    for (old, new) in before.iter().zip(&after) {
        assert_eq!(new.status, TrialStatus::Done);
        let attempts = match old.status {
            TrialStatus::Done => {
                assert_eq!((new.started, new.finished), (old.started, old.finished));
                1
            }
            TrialStatus::Running => 2,
            _ => 1,
        };
        assert_eq!(new.attempts, attempts, "trial {}", new.id);
        assert!(out.join(&new.folder).join("summary.json").is_file());
    }
    let rows_after = bits(&evals(&out));
    let kept: Vec<_> = rows_after
        .iter()
        .filter(|row| done_before.contains(&row.0))
        .cloned()
        .collect();
    assert_eq!(kept, rows_before, "the finished trials' rows are unchanged");

    // The same rows as a sweep that was never interrupted.
    let sweep = Sweep::load(&file).unwrap();
    run_in(&sweep, &dir.join("whole"), 1);
    assert_eq!(rows_after, bits(&evals(&dir.join("whole"))));
    assert_eq!(rows_after.len(), 6 * 2 * 6);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_second_sweep_on_one_store_is_refused() {
    let dir = temp_dir("lock");
    let file = write_sweep(&dir, TINY);
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let lock = SweepLock::acquire(&out).unwrap();
    let second = cli(&[
        "sweep",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
    .output()
    .unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success());
    assert!(stderr.contains("another sweep"), "{stderr}");
    assert!(
        stderr.contains(&format!("pid {}", std::process::id())),
        "{stderr}"
    );
    assert!(
        !out.join(sweep::STORE_FILE).exists(),
        "the second sweep wrote no store"
    );
    drop(lock);
    let third = cli(&[
        "sweep",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
    .output()
    .unwrap();
    assert!(
        third.status.success(),
        "{}",
        String::from_utf8_lossy(&third.stderr)
    );
    let status = cli(&["sweep", "--status", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&status.stdout);
    assert!(
        stdout.contains("1 trial: 1 done") && stdout.contains("(base)"),
        "{stdout}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_evals_table_has_a_column_per_seed_metric() {
    let conn = rusqlite::Connection::open_in_memory().unwrap();
    conn.execute_batch(sweep::SCHEMA).unwrap();
    let mut statement = conn
        .prepare("SELECT name FROM pragma_table_info('evals')")
        .unwrap();
    let columns: Vec<String> = statement
        .query_map([], |row| row.get(0))
        .unwrap()
        .collect::<rusqlite::Result<_>>()
        .unwrap();
    let mut expected = vec!["trial".to_string(), "seed".into(), "step".into()];
    expected.extend(igoal::run::SEED_METRICS.iter().map(|m| m.to_string()));
    assert_eq!(columns, expected);
}

#[test]
fn a_sweep_whose_store_is_gone_refuses_to_train_over_its_trial_folders() {
    let dir = temp_dir("orphans");
    let sweep = parse(TINY);
    let out = dir.join("out");
    run_in(&sweep, &out, 1);
    let csv = out.join("trials/0/seeds.csv");
    let before = std::fs::read(&csv).unwrap();
    // The store deleted by hand (its WAL files too): the trial folders remain.
    for name in ["sweep.sqlite", "sweep.sqlite-wal", "sweep.sqlite-shm"] {
        let _ = std::fs::remove_file(out.join(name));
    }
    // Missing, then empty (the refused call left a fresh store with no sweep in it).
    for case in ["missing", "empty"] {
        let error = sweep::run_sweep(&sweep, &out, &SweepOptions::default(), &|_| {})
            .err()
            .unwrap_or_else(|| panic!("{case} store: the sweep trained over its trials"))
            .to_string();
        for word in [
            "records no sweep",
            "1 trial folder(s) (0)",
            "1 of them complete (0)",
        ] {
            assert!(
                error.contains(word),
                "{case} store: `{word}` missing: {error}"
            );
        }
        assert!(error.contains("Restore the store") && error.contains("another --out"));
        assert_eq!(
            std::fs::read(&csv).unwrap(),
            before,
            "{case}: the trial was touched"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_sweep_out_that_is_a_file_and_too_many_trials_are_named_errors() {
    let dir = temp_dir("out-file");
    let file = dir.join("not-a-folder");
    std::fs::write(&file, "keep me").unwrap();
    let error = sweep::run_sweep(&parse(TINY), &file, &SweepOptions::default(), &|_| {})
        .expect_err("a file as --out was accepted")
        .to_string();
    assert!(
        error.contains("is not a folder") && error.contains("not-a-folder"),
        "{error}"
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
    let error = sweep::status(&file, 5).err().unwrap().to_string();
    assert!(error.contains("is not a folder"), "{error}");

    let huge = format!(
        "{TINY}\n[random]\nsamples = 100000000\n\"dqn.gamma\" = {{ uniform = [0.8, 0.9] }}\n"
    );
    let error = Sweep::from_toml(&huge, "huge.toml", Path::new("."))
        .expect_err("10^8 trials were accepted")
        .to_string();
    assert!(
        error.contains(&format!("more than {} trials", sweep::MAX_TRIALS))
            && error.contains("100000000 random samples"),
        "{error}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `[[points]]`: named sets of keys, dotted or nested, one trial each, crossed with the
/// grid (point, then grid); the name labels the trial, the store and `--status`.
#[test]
fn points_cross_the_grid_and_name_their_trials() {
    let points = r#"
[[points]]
name = "base"

[[points]]
name = "dueling"
"dqn.dueling" = true

[[points]]
name = "one env, batch 32"
num_envs = 1
[points.dqn]
batch_size = 32
"#;
    let sweep = parse(&format!(
        "{TINY}{points}\n[grid]\n\"dqn.learning_rate\" = [3e-4, 1e-3]\n"
    ));
    assert_eq!(sweep.points.len(), 3);
    assert_eq!(sweep.trials.len(), 6);
    let summary: Vec<(Option<&str>, bool, usize, usize, f32)> = sweep
        .trials
        .iter()
        .map(|trial| {
            let config = &trial.config;
            (
                trial.point.as_deref(),
                config.dqn.dueling,
                config.num_envs,
                config.dqn.batch_size,
                config.dqn.learning_rate,
            )
        })
        .collect();
    let base_batch = sweep.trials[0].config.dqn.batch_size;
    assert_eq!(
        summary,
        [
            (Some("base"), false, 4, base_batch, 3e-4),
            (Some("base"), false, 4, base_batch, 1e-3),
            (Some("dueling"), true, 4, base_batch, 3e-4),
            (Some("dueling"), true, 4, base_batch, 1e-3),
            (Some("one env, batch 32"), false, 1, 32, 3e-4),
            (Some("one env, batch 32"), false, 1, 32, 1e-3),
        ]
    );
    assert_eq!(
        sweep.trials[5].label(),
        "[one env, batch 32] dqn.learning_rate=0.001"
    );
    assert_eq!(
        sweep.trials[2].overrides_json(),
        r#"{"dqn.learning_rate":0.0003,"point":"dueling"}"#
    );

    // Points alone, trained: the store and --status name them.
    let dir = temp_dir("points");
    let text = format!("{TINY}{points}").replace("steps = 600", "steps = 200");
    let file = write_sweep(&dir, &text);
    let listed = cli(&["sweep", file.to_str().unwrap(), "--list"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&listed.stdout);
    assert!(listed.status.success(), "{stdout}");
    assert!(stdout.contains("3 trial(s)"), "{stdout}");
    assert!(stdout.contains("[base]  (the base)"), "{stdout}");
    assert!(
        stdout.contains("[one env, batch 32]  dqn.batch_size=32 num_envs=1"),
        "{stdout}"
    );
    assert!(!dir.join("out").exists(), "--list trains nothing");
    let sweep = Sweep::load(&file).unwrap();
    run_in(&sweep, &dir.join("out"), 1);
    let stored: Vec<String> = trials(&dir.join("out"))
        .into_iter()
        .map(|record| record.overrides)
        .collect();
    assert_eq!(
        stored,
        [
            r#"{"point":"base"}"#,
            r#"{"point":"dueling"}"#,
            r#"{"point":"one env, batch 32"}"#
        ]
    );
    let status = cli(&[
        "sweep",
        "--status",
        "--out",
        dir.join("out").to_str().unwrap(),
    ])
    .output()
    .unwrap();
    let stdout = String::from_utf8_lossy(&status.stdout);
    assert!(stdout.contains("[one env, batch 32]"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn malformed_points_are_named_errors() {
    let cases: &[(&str, &[&str])] = &[
        (
            "[[points]]\nname = \"a\"\n[[points]]\nname = \"a\"",
            &["bad.toml", "entries 0 and 1", "\"a\"", "unique"],
        ),
        (
            "[[points]]\nname = \"\"",
            &["bad.toml", "entry 0", "empty `name`"],
        ),
        (
            "[[points]]\nsteps = 100",
            &["bad.toml", "entry 0", "no `name`"],
        ),
        (
            "[[points]]\nname = 3",
            &["bad.toml", "`name` must be a string"],
        ),
        (
            "[[points]]\nname = \"typo\"\n\"dqn.lerning_rate\" = 1e-3",
            &["bad.toml", "point \"typo\"", "dqn.lerning_rate"],
        ),
        (
            "[[points]]\nname = \"typo\"\n[points.dqn]\nduelling = true",
            &["bad.toml", "point \"typo\"", "dqn.duelling"],
        ),
        (
            "[[points]]\nname = \"b\"\n\"dqn.gamma\" = 0.8\n[grid]\n\"dqn.gamma\" = [0.9]",
            &["bad.toml", "point \"b\"", "dqn.gamma", "sweeps"],
        ),
        ("points = 3", &["bad.toml", "`points`", "[[points]]"]),
        ("points = [3]", &["bad.toml", "entry 0", "table"]),
    ];
    for (text, wanted) in cases {
        let error = Sweep::from_toml(text, "bad.toml", Path::new("."))
            .err()
            .unwrap_or_else(|| panic!("accepted: {text}"))
            .to_string();
        for piece in *wanted {
            assert!(error.contains(piece), "{text:?}: {error:?} lacks {piece:?}");
        }
    }
}

/// A sweep's `base` names a preset or a .toml run config: another file (one holding a
/// secret, a device) is refused before it is read, and its content is never echoed.
#[test]
fn a_base_that_is_not_a_toml_file_is_refused_without_echoing_it() {
    let dir = temp_dir("base-files");
    std::fs::write(dir.join("notes.txt"), "TOPSECRET = 1\n").unwrap();
    std::fs::write(dir.join("secret.toml"), "TOPSECRET = \n").unwrap();
    std::fs::create_dir_all(dir.join("folder.toml")).unwrap();
    let cases: [(&str, &[&str]); 4] = [
        (
            "notes.txt",
            &["`notes.txt` is not a preset", "ends in .toml"],
        ),
        ("/dev/zero", &["`/dev/zero`", "ends in .toml"]),
        ("folder.toml", &["a folder", "not a regular file"]),
        ("missing.toml", &["neither a preset", "does not exist"]),
    ];
    for (base, words) in cases {
        let text = TINY.replace("base = \"her-easy-4-2\"", &format!("base = \"{base}\""));
        let error = Sweep::from_toml(&text, "s.toml", &dir)
            .err()
            .unwrap_or_else(|| panic!("base {base} accepted"))
            .to_string();
        assert!(!error.contains("TOPSECRET"), "{base}: echoed: {error}");
        for word in words {
            assert!(error.contains(word), "{base}: `{word}` missing: {error}");
        }
    }
    // A .toml base that does not parse is quoted, as any config file's error is.
    let text = TINY.replace("base = \"her-easy-4-2\"", "base = \"secret.toml\"");
    let error = Sweep::from_toml(&text, "s.toml", &dir)
        .unwrap_err()
        .to_string();
    assert!(error.contains("secret.toml"), "{error}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A done trial's folder removed by hand: `--status` and the report name it as missing,
/// and the next sweep says so and trains it again, to the same rows.
#[test]
fn a_done_trial_whose_folder_was_removed_is_named_and_trained_again() {
    let dir = temp_dir("removed-trial");
    let sweep = parse(&format!(
        "{TINY}\n[grid]\n\"dqn.learning_rate\" = [5e-4, 2e-3]\n"
    ));
    let out = dir.join("out");
    run_in(&sweep, &out, 1);
    let rows = bits(&evals(&out));
    let seeds_csv = std::fs::read(out.join("trials/1/seeds.csv")).unwrap();
    std::fs::remove_dir_all(out.join("trials/1")).unwrap();
    let status = sweep::status(&out, 3).unwrap();
    let missing: Vec<i64> = status.missing.iter().map(|trial| trial.id).collect();
    assert_eq!(missing, [1], "{status:?}");
    let printed = cli(&["sweep", "--status", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let printed = String::from_utf8_lossy(&printed.stdout);
    assert!(
        printed.contains("missing: trial(s) 1 are done in the store"),
        "{printed}"
    );
    let html = igoal::report::page(&out).unwrap().to_html();
    assert!(
        html.contains("Missing: trial(s) 1") && html.contains("done (folder missing)"),
        "the report does not name the missing trial"
    );
    let notices = std::sync::Mutex::new(Vec::new());
    let outcome = sweep::run_sweep(&sweep, &out, &SweepOptions::default(), &|event| {
        if let Event::Notice(text) = event {
            notices.lock().unwrap().push(text.to_string());
        }
    })
    .unwrap();
    let notices = notices.into_inner().unwrap().join("\n");
    assert!(
        notices.contains("trial(s) 1 are done in the store") && notices.contains("again"),
        "{notices}"
    );
    assert_eq!((outcome.ran, outcome.retrained.clone()), (1, vec![1]));
    assert!(outcome.status.missing.is_empty());
    assert_eq!(bits(&evals(&out)), rows, "the same rows as before");
    assert_eq!(
        std::fs::read(out.join("trials/1/seeds.csv")).unwrap(),
        seeds_csv
    );
    let _ = std::fs::remove_dir_all(&dir);
}
