//! Checkpoints and resume through the CLI: a real `igoal train` child is killed (SIGKILL
//! after a checkpoint, an abort inside a checkpoint write through the debug-build hook
//! `IGOAL_TEST_ABORT_IN_CHECKPOINT`, SIGTERM) and resumed, and the run folder's CSVs,
//! figures and snapshots must equal an uninterrupted run's byte for byte, with 1 and 2
//! threads; damaged checkpoints and changed configs are refused by name.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Two seeds of EHER on DigitFlip(4, 2): a replay that wraps, learning, evaluations and
/// several checkpoints per seed.
const CONFIG: &str = r#"
env = "digitflip:4,2"
algo = "eher"
seeds = 2
steps = 2400
num_envs = 8
checkpoint_interval = 400

[dqn]
buffer_size = 1000
learning_starts = 200
hidden = [32]

[eval]
interval = 600
episodes = 10
"#;

/// The files a resumed run must write exactly as an uninterrupted one.
const OUTPUTS: [&str; 9] = [
    "seeds.csv",
    "success.csv",
    "training_td_error.csv",
    "success.svg",
    "success.png",
    "training_td_error.svg",
    "training_td_error.png",
    "snapshots/seed-0.safetensors",
    "snapshots/seed-1.safetensors",
];

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-ckpt-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `igoal train --config config.toml --out run` in `dir` (the folder is named `run`
/// everywhere, since snapshots record it), with `threads` threads.
fn train(dir: &Path, threads: usize, extra: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_igoal"));
    command
        .current_dir(dir)
        .args([
            "train",
            "--config",
            "config.toml",
            "--out",
            "run",
            "--threads",
        ])
        .arg(threads.to_string())
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .env_remove("IGOAL_TEST_ABORT_IN_CHECKPOINT");
    command
}

fn case(name: &str, config: &str) -> PathBuf {
    let dir = temp_dir(name);
    std::fs::write(dir.join("config.toml"), config).unwrap();
    dir
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn succeed(command: &mut Command) -> Output {
    let output = command.output().unwrap();
    assert!(output.status.success(), "{}", stderr(&output));
    output
}

fn status(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("run/status")).unwrap_or_default()
}

/// An uninterrupted run of `config`, with one thread.
fn reference(name: &str, config: &str) -> PathBuf {
    let dir = case(name, config);
    succeed(&mut train(&dir, 1, &[]));
    assert_eq!(status(&dir), "complete\n");
    assert!(
        !dir.join("run/checkpoints").exists(),
        "a complete run keeps no checkpoints"
    );
    dir
}

fn assert_same_outputs(reference: &Path, resumed: &Path) {
    for file in OUTPUTS {
        let read = |dir: &Path| {
            std::fs::read(dir.join("run").join(file))
                .unwrap_or_else(|error| panic!("{}/run/{file}: {error}", dir.display()))
        };
        assert!(
            read(reference) == read(resumed),
            "{file} differs after resuming"
        );
    }
    assert_same_metrics(&reference.join("run"), &resumed.join("run"));
}

/// `metrics.jsonl` of two run folders: the same bytes but for each line's `wall_time`
/// (its last field, a number in both), one line per row of `seeds.csv`.
fn assert_same_metrics(reference: &Path, resumed: &Path) {
    let lines = |dir: &Path| -> Vec<String> {
        let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
        assert!(text.ends_with('\n'), "{}", dir.display());
        text.lines()
            .map(|line| {
                let (rest, wall_time) = line.rsplit_once(",\"wall_time\":").expect(line);
                let wall_time = wall_time.strip_suffix('}').expect(line);
                assert!(wall_time.parse::<f64>().is_ok(), "{line}");
                rest.to_string()
            })
            .collect()
    };
    let want = lines(reference);
    let seeds_csv = std::fs::read_to_string(reference.join("seeds.csv")).unwrap();
    assert_eq!(want.len(), seeds_csv.lines().count() - 1);
    assert!(
        want == lines(resumed),
        "metrics.jsonl differs after resuming"
    );
}

/// Runs `config` until the hook aborts inside its `write`-th checkpoint write.
fn abort_in_write(dir: &Path, threads: usize, write: u32) {
    let output = train(dir, threads, &[])
        .env("IGOAL_TEST_ABORT_IN_CHECKPOINT", write.to_string())
        .output()
        .unwrap();
    assert!(!output.status.success(), "the hook did not abort");
    assert!(stderr(&output).contains("aborting inside a checkpoint write"));
    assert_eq!(status(dir), "running\n");
}

/// Starts `config` and waits until seed 0 has written a checkpoint.
fn start_until_checkpoint(dir: &Path, threads: usize) -> std::process::Child {
    let mut child = train(dir, threads, &[])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while !dir.join("run/checkpoints/seed-0.ckpt").exists() {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended before a checkpoint: {status}");
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "no checkpoint in 60 s"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child
}

fn resume(dir: &Path, threads: usize) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_igoal"));
    command
        .current_dir(dir)
        .args(["train", "--resume", "run", "--threads"])
        .arg(threads.to_string())
        .stdin(Stdio::null());
    let output = succeed(&mut command);
    assert_eq!(status(dir), "complete\n");
    output
}

#[test]
fn a_killed_run_resumes_to_the_same_bytes_with_one_and_two_threads() {
    let reference = reference("reference", CONFIG);
    for threads in [1, 2] {
        // Killed inside the first checkpoint write: nothing to resume from, a fresh start.
        let dir = case(&format!("first-{threads}"), CONFIG);
        abort_in_write(&dir, threads, 1);
        let output = resume(&dir, threads);
        let said = stderr(&output);
        assert!(said.contains("holds an incomplete run"), "{said}");
        assert_same_outputs(&reference, &dir);

        // Killed inside a later write: the previous checkpoints stay whole.
        let dir = case(&format!("later-{threads}"), CONFIG);
        abort_in_write(&dir, threads, 4);
        let output = resume(&dir, threads);
        let said = stderr(&output);
        assert!(said.contains("continues from its checkpoint at"), "{said}");
        assert_same_outputs(&reference, &dir);

        // SIGKILL between checkpoints; the same command as the first resumes.
        let dir = case(&format!("kill-{threads}"), CONFIG);
        let mut child = start_until_checkpoint(&dir, threads);
        std::thread::sleep(Duration::from_millis(20));
        child.kill().unwrap();
        child.wait().unwrap();
        succeed(&mut train(&dir, threads, &[]));
        assert_eq!(status(&dir), "complete\n");
        assert_same_outputs(&reference, &dir);
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::fs::remove_dir_all(&reference);
}

#[test]
fn igoal_cher_rnd_and_episode_end_relabelling_resume_exactly() {
    let igoal = CONFIG.replace("algo = \"eher\"", "algo = \"igoal\"")
        + "\n[igoal]\ninterval = 300\nmode = \"pool\"\n";
    let cher = CONFIG.replace("algo = \"eher\"", "algo = \"cher-rnd\"");
    // Storage-time EHER: the stored copies (a ring that wraps at 1000) are in the
    // checkpoint too.
    let stored = CONFIG.replace(
        "[dqn]\n",
        "[dqn]\nrelabel.when = \"episode-end\"\nterminal = \"stable-baselines\"\n",
    );
    for (name, config) in [("igoal", igoal), ("cher", cher), ("episode-end", stored)] {
        let reference = reference(&format!("{name}-reference"), &config);
        let dir = case(&format!("{name}-resumed"), &config);
        abort_in_write(&dir, 2, 3);
        resume(&dir, 2);
        assert_same_outputs(&reference, &dir);
        if name == "igoal" {
            let taken = |dir: &Path| {
                let mut names: Vec<_> = std::fs::read_dir(dir.join("run/snapshots/seed-0"))
                    .unwrap()
                    .map(|entry| entry.unwrap().file_name())
                    .collect();
                names.sort();
                names
            };
            assert!(taken(&reference).len() >= 7, "{:?}", taken(&reference));
            assert_eq!(taken(&reference), taken(&dir));
            for name in taken(&reference) {
                let path = |dir: &Path| dir.join("run/snapshots/seed-0").join(&name);
                assert!(
                    std::fs::read(path(&reference)).unwrap() == std::fs::read(path(&dir)).unwrap()
                );
            }
        }
        let _ = std::fs::remove_dir_all(&reference);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// stable-baselines 2's network and schedule: a dueling head with a separate value stream
/// (its blocks in the Adam moments and the checkpointed networks, its snapshots loaded
/// back as IGOAL's pool adversaries) and epsilon decayed per env step.
#[test]
fn a_separate_value_stream_and_per_step_epsilon_resume_exactly() {
    let config = CONFIG
        .replace("algo = \"eher\"", "algo = \"igoal\"")
        .replace(
            "hidden = [32]",
            "hidden = [16, 8]\ndueling = true\nvalue_stream = \"separate\"\nepsilon_per = \"step\"",
        )
        + "\n[igoal]\ninterval = 300\nmode = \"pool\"\n";
    let reference = reference("separate-reference", &config);
    let dir = case("separate-resumed", &config);
    abort_in_write(&dir, 2, 3);
    resume(&dir, 2);
    assert_same_outputs(&reference, &dir);
    let written = std::fs::read_to_string(reference.join("run/config.toml")).unwrap();
    assert!(
        written.contains("value_stream = \"separate\"") && written.contains("epsilon_per"),
        "{written}"
    );
    let _ = std::fs::remove_dir_all(&reference);
    let _ = std::fs::remove_dir_all(&dir);
}

/// CLEVR-Play on the C engine: the kernel keeps nothing between calls, so positions,
/// velocities and the Rust columns restore the physics exactly. IGOAL, so a policy
/// adversary's state and the snapshots it acts from are in the checkpoint too.
#[cfg(feature = "python")]
#[test]
fn clevr_play_resumes_exactly() {
    let config = r#"
env = "clevr-play"
algo = "igoal"
seeds = 2
steps = 1200
num_envs = 4
checkpoint_interval = 200

[dqn]
buffer_size = 1000
learning_starts = 200
hidden = [32]

[igoal]
interval = 300

[eval]
interval = 400
episodes = 4
"#;
    let reference = reference("clevr-reference", config);
    let dir = case("clevr-resumed", config);
    abort_in_write(&dir, 2, 5);
    let said = stderr(&resume(&dir, 2));
    assert!(said.contains("continues from its checkpoint at"), "{said}");
    assert_same_outputs(&reference, &dir);
    let _ = std::fs::remove_dir_all(&reference);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_damaged_checkpoint_is_named_and_not_loaded() {
    let dir = case("damaged", CONFIG);
    abort_in_write(&dir, 1, 5);
    let path = dir.join("run/checkpoints/seed-0.ckpt");
    let mut bytes = std::fs::read(&path).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let output = train(&dir, 1, &[]).output().unwrap();
    assert!(!output.status.success());
    let said = stderr(&output);
    assert!(said.contains("checksum mismatch"), "{said}");
    assert!(said.contains("seed-0.ckpt"), "{said}");
    std::fs::write(&path, &bytes[..at]).unwrap();
    let said = stderr(&train(&dir, 1, &[]).output().unwrap());
    assert!(said.contains("truncated"), "{said}");
    assert_ne!(status(&dir), "complete\n");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_changed_config_is_refused_naming_the_field_and_a_complete_run_is_untouched() {
    let dir = case("changed", CONFIG);
    abort_in_write(&dir, 1, 3);
    let output = train(&dir, 1, &["--steps", "3200"]).output().unwrap();
    assert!(!output.status.success());
    let said = stderr(&output);
    assert!(said.contains("steps 2400 vs 3200"), "{said}");
    assert_eq!(status(&dir), "running\n");
    succeed(&mut train(&dir, 1, &[]));
    let before = std::fs::read(dir.join("run/seeds.csv")).unwrap();
    let output = train(&dir, 1, &[]).output().unwrap();
    assert!(!output.status.success());
    assert!(
        stderr(&output).contains("complete run"),
        "{}",
        stderr(&output)
    );
    assert_eq!(std::fs::read(dir.join("run/seeds.csv")).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Sends `signal` to a run once it has written a checkpoint: it stops with every seed's
/// checkpoint, exits 128 + the signal's number, and the resume completes it exactly.
fn signal_writes_checkpoints_and_the_resume_completes(signal: &str, code: i32) {
    let name = signal.to_lowercase();
    let reference = reference(&format!("{name}-reference"), CONFIG);
    let dir = case(&name, CONFIG);
    let child = start_until_checkpoint(&dir, 2);
    let pid = child.id().to_string();
    let sent = Command::new("kill")
        .args([format!("-{}", &signal[3..]).as_str(), &pid])
        .status()
        .unwrap();
    assert!(sent.success());
    let output = child.wait_with_output().unwrap();
    let said = stderr(&output);
    if output.status.success() {
        // The run finished before the signal arrived: nothing to resume, still exact.
        assert_same_outputs(&reference, &dir);
    } else {
        assert_eq!(output.status.code(), Some(code), "{said}");
        assert!(said.contains(&format!("stopped by {signal}")), "{said}");
        assert!(said.contains("igoal train --resume run"), "{said}");
        assert!(
            status(&dir).starts_with(&format!("interrupted: by {signal}")),
            "{}",
            status(&dir)
        );
        assert!(dir.join("run/checkpoints/seed-1.ckpt").exists());
        resume(&dir, 2);
        assert_same_outputs(&reference, &dir);
    }
    let _ = std::fs::remove_dir_all(&reference);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigterm_writes_checkpoints_and_the_resume_completes() {
    signal_writes_checkpoints_and_the_resume_completes("SIGTERM", 143);
}

#[test]
fn sigint_writes_checkpoints_exits_130_and_the_resume_completes() {
    signal_writes_checkpoints_and_the_resume_completes("SIGINT", 130);
}

#[test]
fn an_experiment_resumes_its_incomplete_variant_and_leaves_the_complete_one() {
    let config = CONFIG.replace("steps = 2400", "steps = 1200")
        + "\n[[variants]]\nname = \"HER\"\nalgo = \"her\"\n\n[[variants]]\nname = \"EHER\"\n";
    let reference = reference_experiment(&config);
    let dir = case("experiment", &config);
    // Each variant writes 3 checkpoints per seed (400, 800 env steps and its end): the
    // 9th write is inside the second variant.
    let output = train(&dir, 2, &[])
        .env("IGOAL_TEST_ABORT_IN_CHECKPOINT", "9")
        .output()
        .unwrap();
    assert!(!output.status.success(), "the hook did not abort");
    let first = dir.join("run/her/seeds.csv");
    let written = std::fs::metadata(&first).unwrap().modified().unwrap();
    assert_eq!(
        std::fs::read_to_string(dir.join("run/her/status")).unwrap(),
        "complete\n"
    );
    // The same command resumes (`--resume run` would title the figures after the folder,
    // as `--config run/experiment.toml` does).
    succeed(&mut train(&dir, 2, &[]));
    assert_eq!(status(&dir), "complete\n");
    assert_eq!(
        std::fs::metadata(&first).unwrap().modified().unwrap(),
        written
    );
    for file in [
        "success.csv",
        "success.svg",
        "her/seeds.csv",
        "eher/seeds.csv",
        "eher/snapshots/seed-1.safetensors",
    ] {
        let read = |dir: &Path| std::fs::read(dir.join("run").join(file)).unwrap();
        assert!(
            read(&reference) == read(&dir),
            "{file} differs after resuming"
        );
    }
    for variant in ["her", "eher"] {
        assert!(!dir.join("run").join(variant).join("checkpoints").exists());
        let folder = |dir: &Path| dir.join("run").join(variant);
        assert_same_metrics(&folder(&reference), &folder(&dir));
    }
    let _ = std::fs::remove_dir_all(&reference);
    let _ = std::fs::remove_dir_all(&dir);
}

fn reference_experiment(config: &str) -> PathBuf {
    let dir = case("experiment-reference", config);
    succeed(&mut train(&dir, 1, &[]));
    dir
}

/// A run killed by SIGKILL has no time to write its status, which stays `running`: the
/// readers (the run folder, `igoal report`, `igoal train --resume`) see that the lock's
/// process is gone and say `interrupted (process N is gone)` with the command to resume.
#[test]
fn a_run_killed_by_sigkill_reads_as_interrupted_naming_its_pid() {
    let dir = case("sigkill-status", CONFIG);
    let mut child = start_until_checkpoint(&dir, 1);
    let pid = child.id();
    // While it runs, it reads as running.
    match igoal::run::RunFolder::read(&dir.join("run")).unwrap() {
        igoal::run::RunFolder::Incomplete { status, .. } => assert_eq!(status, "running"),
        other => panic!("{other:?}"),
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(status(&dir), "running\n", "SIGKILL left the file as it was");
    let gone = format!("interrupted (process {pid} is gone)");
    let resume_with = "resume with `igoal train --resume ";
    match igoal::run::RunFolder::read(&dir.join("run")).unwrap() {
        igoal::run::RunFolder::Incomplete { status, .. } => {
            assert!(
                status.contains(&gone) && status.contains(resume_with),
                "{status}"
            )
        }
        other => panic!("{other:?}"),
    }
    let report = Command::new(env!("CARGO_BIN_EXE_igoal"))
        .current_dir(&dir)
        .args(["report", "run"])
        .output()
        .unwrap();
    let said = stderr(&report);
    assert!(!report.status.success() && said.contains(&gone), "{said}");
    let output = resume(&dir, 1);
    let said = stderr(&output);
    assert!(said.contains(&gone), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}
