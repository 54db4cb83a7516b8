//! `learner = "jax"`: the seeds of a run trained as one JAX population (CPU JAX here,
//! the kernels' venv): it learns, gives the same result for the same seeds, matches the
//! faer learner within the seeds' spread, resumes exactly, and refuses what it does not
//! support by name.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use igoal::algo::{Algo, DqnConfig, IgoalMode, Learner};
use igoal::env::Adversary;
use igoal::run::{self, RunConfig};

/// HER on BitFlip(6), 4 seeds, 4 envs: about 0.97 final success in 3000 env steps on
/// either learner (a fraction of a second on faer, seconds on CPU JAX).
fn quick(learner: Learner, steps: u64) -> RunConfig {
    let mut config = RunConfig {
        env: "bitflip:6".parse().unwrap(),
        seeds: 4,
        steps,
        num_envs: 4,
        learner,
        ..RunConfig::default()
    };
    config.eval.interval = steps / 3;
    config.eval.episodes = 100;
    config.dqn = DqnConfig {
        buffer_size: 50_000,
        learning_starts: 500,
        epsilon_decay: 0.95,
        ..DqnConfig::default()
    };
    config
}

fn train(config: &RunConfig) -> run::RunSummary {
    run::run(config, None, &|_, _| {}).unwrap()
}

/// Lower quartile, median and upper quartile of the final success rates.
fn quartiles(summary: &run::RunSummary) -> [f64; 3] {
    let mut values = summary.final_success.clone();
    values.sort_by(f64::total_cmp);
    let at = |q: f64| {
        let position = q * (values.len() - 1) as f64;
        let (low, high) = (position.floor() as usize, position.ceil() as usize);
        values[low] + (values[high] - values[low]) * (position - low as f64)
    };
    [at(0.25), at(0.5), at(0.75)]
}

#[test]
fn a_population_learns_and_repeats_itself_and_agrees_with_faer() {
    let config = quick(Learner::Jax, 3000);
    let jax = train(&config);
    let [_, median, _] = quartiles(&jax);
    assert!(
        median >= 0.9,
        "the population's median final success {median} < 0.9: {:?}",
        jax.final_success
    );
    assert!(jax.errors.iter().all(Option::is_none), "{:?}", jax.errors);
    assert!(jax.gradient_steps.iter().all(|&steps| steps > 0));
    // Same seeds, same result, whatever the thread count (the members' host work runs on
    // the rayon pool): every evaluation and every final network, again on one thread.
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let again = one_thread.install(|| train(&config));
    for (a, b) in jax.runs.iter().zip(&again.runs) {
        let bits = |run: &igoal::algo::SeedRun| -> Vec<(u64, Vec<u64>)> {
            let metrics = |point: &igoal::algo::EvalPoint| {
                point
                    .metrics()
                    .iter()
                    .map(|value| value.to_bits())
                    .collect()
            };
            run.evals
                .iter()
                .map(|point| (point.step, metrics(point)))
                .collect()
        };
        assert_eq!(bits(a), bits(b), "seed {}: evaluations differ", a.seed);
        assert_eq!(a.network.parameters(), b.network.parameters());
    }
    // The faer learner on the same seeds: not the same bits, the same learning (the
    // interquartile ranges of the final success overlap).
    let faer = train(&quick(Learner::Faer, 3000));
    let (j, f) = (quartiles(&jax), quartiles(&faer));
    assert!(
        j[0] <= f[2] && f[0] <= j[2],
        "final success quartiles: JAX {j:?} ({:?}), faer {f:?} ({:?})",
        jax.final_success,
        faer.final_success
    );
    assert_ne!(
        jax.runs[0].network.parameters(),
        faer.runs[0].network.parameters(),
        "the population trained nothing of its own"
    );
}

/// The bits of every evaluation of every seed.
fn eval_bits(run: &igoal::algo::SeedRun) -> Vec<(u64, Vec<u64>)> {
    run.evals
        .iter()
        .map(|point| {
            let metrics = point
                .metrics()
                .iter()
                .map(|value| value.to_bits())
                .collect();
            (point.step, metrics)
        })
        .collect()
}

/// EHER on the population: the candidate pairs of each round scored on JAX by the
/// networks after the previous round's update. 4 seeds learn BitFlip(6), as 4 faer EHER
/// seeds do (final success IQRs overlap), the same bits again on one thread, and the
/// ranked fraction of the picks (mu = 0.5: about half) reported as faer reports it.
#[test]
fn an_eher_population_learns_as_faer_does_and_repeats_itself() {
    let mut config = quick(Learner::Jax, 3000);
    config.algo = Algo::Eher;
    let jax = train(&config);
    assert!(jax.errors.iter().all(Option::is_none), "{:?}", jax.errors);
    let [_, median, _] = quartiles(&jax);
    assert!(
        median >= 0.9,
        "the EHER population's median final success {median} < 0.9: {:?}",
        jax.final_success
    );
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let again = one_thread.install(|| train(&config));
    for (a, b) in jax.runs.iter().zip(&again.runs) {
        assert_eq!(
            eval_bits(a),
            eval_bits(b),
            "seed {}: evaluations differ",
            a.seed
        );
        assert_eq!(a.network.parameters(), b.network.parameters());
    }
    config.learner = Learner::Faer;
    let faer = train(&config);
    let (j, f) = (quartiles(&jax), quartiles(&faer));
    assert!(
        j[0] <= f[2] && f[0] <= j[2],
        "final success quartiles: JAX {j:?} ({:?}), faer {f:?} ({:?})",
        jax.final_success,
        faer.final_success
    );
    // The pick counts: every evaluation after learning began reports the ranked fraction
    // of the picks since the last, near mu's complement on both learners.
    for (learner, summary) in [("JAX", &jax), ("faer", &faer)] {
        for run in &summary.runs {
            let fractions: Vec<f64> = run
                .evals
                .iter()
                .map(|point| point.ranked_fraction)
                .collect();
            assert!(
                fractions
                    .iter()
                    .skip(1)
                    .all(|&fraction| (0.35..=0.65).contains(&fraction)),
                "{learner} seed {}: ranked fractions {fractions:?}",
                run.seed
            );
        }
    }
    assert_ne!(
        jax.runs[0].network.parameters(),
        faer.runs[0].network.parameters(),
        "the population trained nothing of its own"
    );
}

/// CHER-RND (its predictor trained on the host on each update's batch), a Polyak target
/// and storage-time relabelling go through the population too.
#[test]
fn cher_rnd_polyak_and_storage_time_relabelling_train() {
    let mut config = quick(Learner::Jax, 1200);
    config.seeds = 2;
    config.algo = Algo::CherRnd;
    config.dqn.target_update = igoal::algo::TargetUpdate::Polyak;
    config.dqn.tau = 0.05;
    let summary = train(&config);
    assert!(
        summary.errors.iter().all(Option::is_none),
        "{:?}",
        summary.errors
    );
    assert!(summary.gradient_steps.iter().all(|&steps| steps > 0));
    let mut stored = quick(Learner::Jax, 1200);
    stored.seeds = 2;
    stored.dqn.relabel.when = igoal::replay::RelabelTiming::EpisodeEnd;
    stored.dqn.terminal = igoal::replay::TerminalRule::StableBaselines;
    let summary = train(&stored);
    assert!(
        summary.errors.iter().all(Option::is_none),
        "{:?}",
        summary.errors
    );
}

#[test]
fn what_the_population_does_not_support_is_a_named_error() {
    let refused = |config: &RunConfig, words: &[&str]| {
        let error = config.validate().expect_err("must be refused").to_string();
        for word in words {
            assert!(error.contains(word), "{word:?} not in: {error}");
        }
        let error = run::run(config, None, &|_, _| {}).unwrap_err().to_string();
        assert!(error.contains("learner"), "{error}");
    };
    let mut eher = quick(Learner::Jax, 800);
    eher.algo = Algo::Eher;
    eher.validate().unwrap();
    eher.dqn.relabel.when = igoal::replay::RelabelTiming::EpisodeEnd;
    eher.dqn.terminal = igoal::replay::TerminalRule::StableBaselines;
    refused(
        &eher,
        &[
            "learner",
            "eher",
            "episode-end",
            "relabel.when = \"sample\"",
            "learner = \"faer\"",
        ],
    );
    let mut igoal = quick(Learner::Jax, 800);
    igoal.env = "digitflip:4,2".parse().unwrap();
    igoal.env_options.adversary = Adversary::Igoal(IgoalMode::Control);
    refused(
        &igoal,
        &["learner", "IGOAL", "igoal:control", "learner = \"faer\""],
    );
    // Self-play's other modes train on the population.
    igoal.env_options.adversary = Adversary::Igoal(IgoalMode::Latest);
    igoal.validate().unwrap();
    // The faer learner takes both.
    eher.learner = Learner::Faer;
    eher.validate().unwrap();
    // A venv without JAX: the error names the setup script.
    let mut config = quick(Learner::Jax, 800);
    config.seeds = 1;
    let empty =
        std::env::temp_dir().join(format!("igoal-population-no-venv-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    let output = cli(&empty)
        .args([
            "train",
            "--env",
            "digitflip:4,2",
            "--steps",
            "200",
            "--set",
            "learner=jax",
        ])
        .env("IGOAL_VENV", empty.join("nothing"))
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{said}");
    assert!(
        said.contains("learner = \"jax\"") && said.contains("kernels/setup_venv.sh"),
        "{said}"
    );
    let _ = std::fs::remove_dir_all(&empty);
}

/// The key is written only when it is not the default: every faer config hashes as before.
#[test]
fn the_learner_key_is_written_only_for_jax() {
    let faer = quick(Learner::Faer, 800);
    assert!(!faer.to_toml().contains("learner"), "{}", faer.to_toml());
    let jax = quick(Learner::Jax, 800);
    let text = jax.to_toml();
    assert!(text.contains("learner = \"jax\""), "{text}");
    assert_eq!(RunConfig::from_toml(&text, "test").unwrap(), jax);
    assert_ne!(jax.hash(), faer.hash());
    let error = RunConfig::from_toml("learner = \"torch\"", "test")
        .unwrap_err()
        .to_string();
    assert!(error.contains("faer, jax"), "{error}");
}

fn cli(dir: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_igoal"));
    command
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .env_remove("IGOAL_TEST_ABORT_IN_CHECKPOINT");
    command
}

const CONFIG: &str = r#"
env = "digitflip:4,2"
algo = "her"
seeds = 2
steps = 1600
num_envs = 4
checkpoint_interval = 400
learner = "jax"

[dqn]
buffer_size = 1000
learning_starts = 200
hidden = [32]

[eval]
interval = 600
episodes = 10
"#;

fn case(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-population-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("config.toml"), CONFIG).unwrap();
    dir
}

fn train_cli(dir: &Path) -> Command {
    let mut command = cli(dir);
    command.args(["train", "--config", "config.toml", "--out", "run"]);
    command
}

/// A population run killed inside its third checkpoint write (seed 0's second: both seeds
/// have a checkpoint at 400 env steps) and resumed writes the files of one never stopped.
#[test]
fn a_killed_population_run_resumes_to_the_same_bytes() {
    killed_and_resumed("plain", CONFIG, &[]);
}

/// IGOAL's self-play (`latest`) on the population: with EHER under it (the paper's IGOAL)
/// the snapshots are taken at the env steps the faer learner takes them; with HER under
/// it a run killed in a checkpoint write (snapshots in it) resumes to the bytes of one
/// never stopped.
#[test]
fn igoal_self_play_trains_on_the_population_and_resumes() {
    let mut config = quick(Learner::Jax, 1600);
    config.seeds = 2;
    config.env = "digitflip:4,2".parse().unwrap();
    config.algo = Algo::Eher;
    config.dqn.relabel.mu = igoal::replay::MixIn::Constant(0.5);
    config.igoal.interval = 400;
    config.env_options.adversary = Adversary::Igoal(IgoalMode::Latest);
    let jax = train(&config);
    config.learner = Learner::Faer;
    let faer = train(&config);
    assert!(jax.errors.iter().all(Option::is_none), "{:?}", jax.errors);
    let steps = |summary: &run::RunSummary| -> Vec<Vec<u64>> {
        let runs = summary.runs.iter();
        runs.map(|run| run.snapshots.iter().map(|taken| taken.step).collect())
            .collect()
    };
    assert_eq!(steps(&jax), steps(&faer));
    assert_eq!(steps(&jax)[0].len(), 4, "{:?}", steps(&jax));
    // Each snapshot is the network of its step: the first two differ (it trained between).
    let first = &jax.runs[0].snapshots;
    assert!(first[0].network.parameters() != first[1].network.parameters());
    let text = CONFIG.replace("algo = \"her\"", "algo = \"igoal\"")
        + "\n[igoal]\nmode = \"latest\"\ninterval = 400\nbase = \"her\"\n";
    killed_and_resumed(
        "igoal",
        &text,
        &[
            "snapshots/seed-1/step-400.safetensors",
            "snapshots/seed-1/step-1200.safetensors",
        ],
    );
}

/// Trains `config` through the CLI, then again killed inside its third checkpoint write
/// and resumed, and compares the two run folders' files (the common ones and `extra`).
fn killed_and_resumed(name: &str, config: &str, extra: &[&str]) {
    let reference = case(&format!("{name}-reference"));
    std::fs::write(reference.join("config.toml"), config).unwrap();
    let output = train_cli(&reference).output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let dir = case(&format!("{name}-resumed"));
    std::fs::write(dir.join("config.toml"), config).unwrap();
    let output = train_cli(&dir)
        .env("IGOAL_TEST_ABORT_IN_CHECKPOINT", "3")
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && said.contains("aborting inside a checkpoint write"),
        "{said}"
    );
    assert!(dir.join("run/checkpoints/seed-1.ckpt").exists());
    let output = cli(&dir)
        .args(["train", "--resume", "run"])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    for file in [
        "seeds.csv",
        "success.csv",
        "training_td_error.csv",
        "snapshots/seed-0.safetensors",
        "snapshots/seed-1.safetensors",
    ]
    .iter()
    .chain(extra)
    {
        let read = |dir: &Path| std::fs::read(dir.join("run").join(file)).unwrap();
        assert!(
            read(&reference) == read(&dir),
            "{file} differs after resuming"
        );
    }
    let _ = std::fs::remove_dir_all(&reference);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Compact rows, one-hot encoded on the device by DigitFlip's input layout (the default),
/// train the bits that the encoded `[s; s']` rows do; a value of the switch other than
/// `compact` or `encoded` is a named error.
#[test]
fn compact_rows_train_the_bits_of_encoded_rows() {
    let compact = case("compact");
    let encoded = case("encoded");
    for (dir, rows) in [(&compact, "compact"), (&encoded, "encoded")] {
        let output = train_cli(dir)
            .env("IGOAL_POPULATION_ROWS", rows)
            .output()
            .unwrap();
        assert!(
            output.status.success(),
            "{rows}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    for file in [
        "success.csv",
        "training_td_error.csv",
        "snapshots/seed-0.safetensors",
        "snapshots/seed-1.safetensors",
    ] {
        let read = |dir: &Path| std::fs::read(dir.join("run").join(file)).unwrap();
        assert!(read(&compact) == read(&encoded), "{file} differs");
    }
    let wrong = case("wrong-rows");
    let output = train_cli(&wrong)
        .env("IGOAL_POPULATION_ROWS", "dense")
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success()
            && said.contains("IGOAL_POPULATION_ROWS")
            && said.contains("\"encoded\""),
        "{said}"
    );
    for dir in [compact, encoded, wrong] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// `igoal reproduce SET --learner jax`: HER's runs train on the population (their run
/// folders' configs say so); IGOAL's control mode, which it does not train, stays on faer
/// and is named on stderr with the reason.
#[test]
fn reproduce_with_the_jax_learner_trains_what_the_population_can() {
    let dir = case("reproduce");
    let reproduce = |set: &str| {
        let output = cli(&dir)
            .args([
                "reproduce",
                set,
                "--smoke",
                "--learner",
                "jax",
                "--out",
                "out",
            ])
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&output.stderr).into_owned();
        assert!(output.status.success(), "{set}: {said}");
        said
    };
    reproduce("her-hard");
    let config = std::fs::read_to_string(dir.join("out/her-hard/her-hard/config.toml")).unwrap();
    assert!(config.contains("learner = \"jax\""), "{config}");
    let said = reproduce("control");
    assert!(
        said.contains("IGOAL using control agent trains on faer") && said.contains("igoal:control"),
        "{said}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
