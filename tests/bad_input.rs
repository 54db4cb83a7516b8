//! Bad input gets a clear error naming the problem, never a panic or a changed state.

use igoal::env::registry::{self, EnvOptions};
use igoal::env::{Adversary, AdversaryKind, BatchEnv, DigitFlip, DigitFlipConfig};

/// `(id, options, words the error must contain)`.
fn check_id(id: &str, options: &EnvOptions, expected: &[&str]) {
    let error = match registry::parse(id).and_then(|id| registry::make(&id, 4, options)) {
        Ok(_) => panic!("{id} was accepted"),
        Err(error) => error.to_string(),
    };
    for word in expected {
        assert!(
            error.contains(word),
            "{id}: error `{error}` does not mention `{word}`"
        );
    }
}

#[test]
fn invalid_ids_and_parameters() {
    let none = EnvOptions::default();
    check_id("digitflip:0,4", &none, &["n = 0", "1..=64"]);
    check_id("digitflip:65,4", &none, &["n = 65"]);
    check_id("digitflip:9,255", &none, &["r = 255", "1..=254"]);
    check_id("digitflip:9,0", &none, &["r = 0"]);
    check_id("digitflip:9", &none, &["digitflip:N,R"]);
    check_id("digitflip:a,b", &none, &["not a non-negative integer"]);
    check_id("bitflip:0", &none, &["n = 0", "1..=256"]);
    check_id("bitflip:300", &none, &["n = 300"]);
    check_id("chess:8", &none, &["unknown env family", "igoal envs"]);
    check_id("digitflip", &none, &["FAMILY:PARAMS"]);
    let random = EnvOptions {
        adversary: Adversary::Random,
        ..EnvOptions::default()
    };
    check_id("bitflip:8", &random, &["no adversary"]);
    let zero_steps = EnvOptions {
        max_steps: Some(0),
        ..EnvOptions::default()
    };
    check_id("digitflip:4,2", &zero_steps, &["max_steps = 0"]);
}

#[test]
fn impossible_batch_sizes() {
    for (num_envs, expected) in [(0usize, "at least 1"), (1 << 40, "exceeds the limit")] {
        let error = registry::make(
            &"digitflip:4,2".parse().unwrap(),
            num_envs,
            &EnvOptions::default(),
        )
        .err()
        .unwrap_or_else(|| panic!("{num_envs} envs accepted"))
        .to_string();
        assert!(error.contains(expected), "{error}");
    }
}

#[test]
fn out_of_range_actions_are_refused_and_change_nothing() {
    let mut env =
        registry::make_digit_flip(&"digitflip:4,2".parse().unwrap(), 8, &EnvOptions::default())
            .unwrap();
    env.reset(2);
    let mut before = vec![0u8; 8 * 5];
    env.write_states(&mut before);
    let mut actions = vec![1u32; 8];
    actions[5] = 2;
    let error = env.step(&actions).unwrap_err().to_string();
    assert!(
        error.contains("env 5") && error.contains("action 2") && error.contains("2 actions"),
        "{error}"
    );
    let mut after = vec![0u8; 8 * 5];
    env.write_states(&mut after);
    assert_eq!(before, after);
    let error = env.step(&[0; 3]).unwrap_err().to_string();
    assert!(
        error.contains("expected 8") && error.contains("got 3"),
        "{error}"
    );

    let mut bits =
        registry::make_bit_flip(&"bitflip:8".parse().unwrap(), 4, &EnvOptions::default()).unwrap();
    let error = bits.step(&[0, 8, 0, 0]).unwrap_err().to_string();
    assert!(
        error.contains("action 8") && error.contains("8 actions"),
        "{error}"
    );
}

#[test]
fn policy_adversary_needs_a_policy() {
    let mut config = DigitFlipConfig::new(4, 2);
    config.adversary = AdversaryKind::Policy;
    let mut env = DigitFlip::new(config, 4).unwrap();
    let error = env.step(&[0; 4]).unwrap_err().to_string();
    assert!(error.contains("set_adversary_policy"), "{error}");

    let mut plain = DigitFlip::new(DigitFlipConfig::new(4, 2), 4).unwrap();
    let policy = igoal::env::digit_flip::ScriptedOptimal { n: 4, state_len: 6 };
    let error = plain
        .set_adversary_policy(Box::new(policy))
        .unwrap_err()
        .to_string();
    assert!(error.contains("adversary `policy`"), "{error}");
}

#[test]
fn load_state_checks_rows() {
    let mut env = DigitFlip::new(DigitFlipConfig::new(4, 2), 2).unwrap();
    assert!(
        env.load_state(0, &[0, 1, 2, 3, 0, 0], &[0, 0, 0, 0])
            .is_err(),
        "digit 3 > r"
    );
    assert!(
        env.load_state(0, &[0, 1, 2, 2, 4, 0], &[0, 0, 0, 0])
            .is_err(),
        "cursor 4 >= n"
    );
    assert!(
        env.load_state(2, &[0, 1, 2, 2, 0, 0], &[0, 0, 0, 0])
            .is_err(),
        "env index"
    );
    assert!(
        env.load_state(0, &[0, 1, 2], &[0, 0, 0, 0]).is_err(),
        "short row"
    );
    assert!(
        env.load_state(0, &[0, 1, 2, 2, 0, 4], &[0, 0, 0, 0])
            .is_err(),
        "adversary cursor 4 >= n"
    );
    env.load_state(1, &[0, 1, 2, 2, 3, 1], &[0, 0, 0, 1])
        .unwrap();
}

/// A build without the `python` feature has no CLEVR-Play: its ids are an error that names
/// the feature, at every door (the registry, a run config, the CLI), never a panic.
#[cfg(not(feature = "python"))]
#[test]
fn clevr_play_without_python_names_the_feature() {
    let wanted = [
        "clevr-play needs",
        "`python` feature",
        "--no-default-features",
    ];
    let none = EnvOptions::default();
    for id in ["clevr-play", " CLEVR-Play", "clevr-play:1"] {
        check_id(id, &none, &wanted);
        let error = registry::parse(id)
            .and_then(|id| registry::spec(&id, &none))
            .unwrap_err()
            .to_string();
        assert!(wanted.iter().all(|word| error.contains(word)), "{error}");
    }
    let mut config = igoal::run::preset("her-easy").unwrap();
    config.env = "clevr-play".parse().unwrap();
    let error = config.validate().unwrap_err().to_string();
    assert!(wanted.iter().all(|word| error.contains(word)), "{error}");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(["bench", "env", "clevr-play", "--envs", "4", "--steps", "1"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "it ran: {stderr}");
    assert!(
        wanted.iter().all(|word| stderr.contains(word)) && !stderr.contains("panicked"),
        "{stderr}"
    );
}

/// `igoal ARGS` with a 60 s limit (a hang fails the test instead of blocking it): whether
/// it succeeded, and its stderr.
fn igoal(args: &[&str]) -> (bool, String) {
    use std::process::{Command, Stdio};
    let mut child = Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if started.elapsed() > std::time::Duration::from_secs(60) {
            let _ = child.kill();
            panic!("igoal {args:?} did not finish in 60 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(
        !stderr.contains("panicked"),
        "igoal {args:?} panicked: {stderr}"
    );
    (output.status.success(), stderr)
}

/// `igoal train` on a tiny DigitFlip run with `args` must fail, naming every word.
fn check_train_refused(args: &[&str], expected: &[&str]) {
    let mut all = vec!["train", "--env", "digitflip:4,2"];
    for (flag, value) in [("--steps", "64"), ("--seeds", "1")] {
        if !args.contains(&flag) {
            all.extend([flag, value]);
        }
    }
    all.extend(args);
    let (ok, stderr) = igoal(&all);
    assert!(!ok, "igoal {all:?} was accepted");
    for word in expected {
        assert!(
            stderr.contains(word),
            "igoal {args:?}: `{word}` missing in: {stderr}"
        );
    }
}

#[test]
fn sizes_past_their_limits_are_refused_before_anything_is_built() {
    check_train_refused(&["--num-envs", "10000000"], &["num_envs", "limit of 65536"]);
    check_train_refused(
        &["--eval-episodes", "10000000"],
        &["eval.episodes", "limit of 65536"],
    );
    check_train_refused(&["--hidden", "100000000"], &["hidden", "limit of 16384"]);
    check_train_refused(
        &["--hidden", "16384,16384"],
        &["parameters", "limit of 67108864"],
    );
    check_train_refused(&["--seeds", "100000"], &["seeds", "limit of 4096"]);
    check_train_refused(
        &["--threads", "100000"],
        &["threads", "exceeds the limit of"],
    );
    check_train_refused(&["--threads", "0"], &["0 threads"]);
    check_train_refused(
        &["--first-seed", &u64::MAX.to_string(), "--seeds", "2"],
        &["first_seed", "wrap around"],
    );
    let mut config = igoal::run::preset("her-easy").unwrap();
    config.dqn.batch_size = 100_000_000;
    let error = config.validate().unwrap_err().to_string();
    assert!(
        error.contains("batch_size") && error.contains("limit of 16384"),
        "{error}"
    );
}

#[test]
fn negative_counts_unused_flags_and_a_low_level_on_digitflip_are_named() {
    check_train_refused(&["--seeds", "-1"], &["--seeds", "`-1` is negative"]);
    check_train_refused(&["--steps", "-5"], &["--steps", "`-5` is negative"]);
    check_train_refused(
        &["--algo", "her", "--mu", "0.5"],
        &["--mu", "does nothing", "her"],
    );
    check_train_refused(
        &["--algo", "her", "--igoal-mode", "pool"],
        &["--igoal-mode", "does nothing", "--algo igoal"],
    );
    check_train_refused(
        &["--low-level", "some.safetensors"],
        &["`digitflip:4,2` has no low level", "clevr-play:language"],
    );
    // The README's `--anti-goal halfway` is a flag of train.
    let (ok, stderr) = igoal(&[
        "train",
        "--env",
        "digitflip:4,2",
        "--steps",
        "16",
        "--seeds",
        "1",
        "--num-envs",
        "4",
        "--adversary",
        "competent",
        "--anti-goal",
        "halfway",
        "--eval-interval",
        "16",
        "--eval-episodes",
        "4",
    ]);
    assert!(ok, "{stderr}");
}

#[test]
fn useless_settings_warn_and_still_run() {
    let (ok, stderr) = igoal(&[
        "train",
        "--env",
        "digitflip:4,2",
        "--steps",
        "32",
        "--seeds",
        "1",
        "--num-envs",
        "4",
        "--eval-interval",
        "1000",
    ]);
    assert!(ok, "{stderr}");
    for word in [
        "warning: dqn.learning_starts = 1000 is more than the 32 env steps",
        "warning: eval.interval = 1000 is more than steps = 32",
    ] {
        assert!(stderr.contains(word), "`{word}` missing in: {stderr}");
    }
    let mut config = igoal::run::preset("her-easy").unwrap();
    assert_eq!(config.warnings(), Vec::<String>::new(), "a preset warns");
    config.dqn.gradient_steps = 0;
    config.eval.interval = 0;
    let warnings = config.warnings().join("\n");
    assert!(warnings.contains("gradient_steps = 0"), "{warnings}");
    assert!(warnings.contains("eval.interval = 0"), "{warnings}");
    config.dqn.gradient_steps = 1;
    config.steps = 2000;
    config.dqn.learning_starts = 0;
    config.dqn.batch_size = 4000;
    assert!(
        config.warnings()[0].contains("batch_size = 4000"),
        "{:?}",
        config.warnings()
    );
}

#[cfg(unix)]
#[test]
fn snapshots_that_are_fifos_or_devices_are_refused_without_opening_them() {
    let dir = std::env::temp_dir().join(format!("igoal-bad-snapshot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("adversary.safetensors");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success(), "mkfifo failed");
    let fifo = fifo.to_str().unwrap();
    for (path, kind) in [(fifo, "a FIFO"), ("/dev/zero", "a character device")] {
        let (ok, stderr) = igoal(&["snapshot", "inspect", path]);
        assert!(
            !ok && stderr.contains(kind) && stderr.contains("not a regular file"),
            "{stderr}"
        );
        let adversary = format!("snapshot:{path}");
        check_train_refused(
            &["--eval-adversary", &adversary],
            &[kind, "not a regular file"],
        );
    }
    let error = igoal::nn::load(&dir).unwrap_err().to_string();
    assert!(error.contains("a folder"), "{error}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_second_train_on_one_out_is_refused_and_a_failed_run_says_failed() {
    let dir = std::env::temp_dir().join(format!("igoal-train-lock-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("run");
    let lock = igoal::run::TrainLock::acquire(&out).unwrap();
    let out_arg = out.to_str().unwrap();
    check_train_refused(
        &["--out", out_arg],
        &[
            "another igoal process",
            &format!("pid {}", std::process::id()),
        ],
    );
    assert!(
        !out.join("config.toml").exists(),
        "the refused run wrote its config"
    );
    drop(lock);
    // A write error after training (seeds.csv cannot replace a folder of that name): the
    // run folder's status says failed, not running.
    std::fs::create_dir_all(out.join("seeds.csv/keep")).unwrap();
    let mut config = igoal::run::preset("her-easy").unwrap();
    (config.seeds, config.steps, config.num_envs) = (1, 64, 4);
    (config.eval.interval, config.eval.episodes) = (32, 4);
    let error = igoal::run::run(&config, Some(&out), &|_, _| {}).unwrap_err();
    let status = std::fs::read_to_string(out.join("status")).unwrap();
    assert!(status.starts_with("failed: "), "{status}");
    assert!(status.contains("seeds.csv"), "{status} (error: {error})");
    // A --out that is a file is named as such.
    std::fs::write(dir.join("file"), "x").unwrap();
    check_train_refused(
        &["--out", dir.join("file").to_str().unwrap()],
        &["is not a folder"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Config files are read only when they are regular files of a bounded size: a FIFO (which
/// would block), a device (which would read forever) or a huge file is refused first.
#[cfg(unix)]
#[test]
fn config_files_that_are_fifos_devices_or_huge_are_refused_before_reading() {
    use igoal::run::{Experiment, RunConfig, config::MAX_CONFIG_BYTES};
    let dir = std::env::temp_dir().join(format!("igoal-bad-config-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("run.toml");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success(), "mkfifo failed");
    let huge = dir.join("huge.toml");
    std::fs::write(&huge, vec![b'#'; MAX_CONFIG_BYTES as usize + 1]).unwrap();
    let binary = dir.join("binary.toml");
    std::fs::write(&binary, [0xffu8, 0xfe, 0x00]).unwrap();
    let cases: [(&std::path::Path, &[&str]); 4] = [
        (&fifo, &["a FIFO", "not a regular file"]),
        ("/dev/zero".as_ref(), &["a character device"]),
        (&huge, &["1048577 bytes", "more than the 1048576"]),
        (&binary, &["not UTF-8"]),
    ];
    for (path, words) in cases {
        for error in [
            RunConfig::load(path).unwrap_err().to_string(),
            Experiment::load(path).unwrap_err().to_string(),
        ] {
            for word in words {
                assert!(error.contains(word), "{}: {error}", path.display());
            }
        }
        check_train_refused(&["--config", path.to_str().unwrap()], words);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A build without the `python` feature has no JAX population: `learner = "jax"` is an
/// error naming the feature and the default build, from the config and from the CLI.
#[cfg(not(feature = "python"))]
#[test]
fn the_jax_learner_without_python_names_the_feature() {
    let wanted = ["learner", "`python` feature", "learner = \"faer\""];
    let mut config = igoal::run::preset("her-easy").unwrap();
    config.learner = igoal::algo::Learner::Jax;
    let error = config.validate().unwrap_err().to_string();
    assert!(wanted.iter().all(|word| error.contains(word)), "{error}");
    let args = [
        "train",
        "--preset",
        "her-easy",
        "--set",
        "learner=jax",
        "--steps",
        "16",
    ];
    let (ok, stderr) = igoal(&args);
    assert!(!ok, "it ran: {stderr}");
    assert!(wanted.iter().all(|word| stderr.contains(word)), "{stderr}");
}
