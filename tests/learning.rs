//! The learning core at its boundary: runs learn, are reproducible whatever the thread
//! count, write their folder, and refuse bad configs.

use igoal::algo::{Algo, AlgoName, DqnConfig, IgoalMode};
use igoal::config_enum::ConfigName;
use igoal::env::Adversary;
use igoal::nn;
use igoal::run::{self, RunConfig};

fn quick(env: &str, seeds: usize, steps: u64) -> RunConfig {
    let mut config = RunConfig {
        env: env.parse().unwrap(),
        seeds,
        steps,
        num_envs: 4,
        ..RunConfig::default()
    };
    config.eval.interval = steps / 4;
    config.eval.episodes = 100;
    // IGOAL snapshots its agent twice within the budget.
    config.igoal.interval = steps / 2;
    config.dqn = DqnConfig {
        buffer_size: 50_000,
        learning_starts: 500,
        ..DqnConfig::default()
    };
    config
}

fn run_on(threads: usize, config: &RunConfig) -> run::RunSummary {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| run::run(config, None, &|_, _| {})).unwrap()
}

#[test]
fn her_learns_bitflip_8() {
    // HER's easy case: a numeric threshold, not a smoke screen. 6000 steps on 4 envs.
    let mut config = quick("bitflip:8", 1, 6000);
    config.dqn.epsilon_decay = 0.95;
    let summary = run_on(1, &config);
    let success = summary.final_success[0];
    assert!(
        success >= 0.9,
        "BitFlip(8) HER final success {success} < 0.9"
    );
}

/// A run whose every env pass splits over two threads: more envs than one chunk
/// (`CHUNK_ENVS`), in training and in evaluation. One gradient round per lockstep step keeps
/// it short: 40 lockstep steps of 2048 envs, 8 updates each from the 20th (every episode
/// of DigitFlip(4, 2) has ended by then, so the replay has transitions to sample).
fn split_over_two_threads(algo: Algo) -> RunConfig {
    let num_envs = 2048;
    let lockstep = num_envs as u64;
    let mut config = quick("digitflip:4,2", 2, 40 * lockstep);
    config.algo = algo;
    config.num_envs = num_envs;
    config.eval.interval = 10 * lockstep;
    config.eval.episodes = num_envs;
    config.dqn.learning_starts = 20 * lockstep;
    config.dqn.train_freq = lockstep;
    config.dqn.gradient_steps = 8;
    let chunk = igoal::env::parallel::chunk_len(num_envs, 2);
    assert!(
        chunk < num_envs,
        "{num_envs} envs are one chunk of {chunk} on two threads"
    );
    config
}

#[test]
fn same_seed_same_curve_with_one_and_two_threads() {
    for &algo in Algo::all() {
        let config = split_over_two_threads(algo);
        let (one, two) = (run_on(1, &config), run_on(2, &config));
        for (a, b) in one.runs.iter().zip(&two.runs) {
            // NaN != NaN: compare the bits of every metric.
            let bits = |run: &igoal::algo::SeedRun| -> Vec<[u64; 6]> {
                run.evals
                    .iter()
                    .map(|p| {
                        [
                            p.success_rate,
                            p.mean_success_length,
                            p.mean_td_error,
                            p.chosen_td_error,
                            p.candidate_td_error,
                            p.ranked_fraction,
                        ]
                        .map(f64::to_bits)
                    })
                    .collect()
            };
            assert_eq!(bits(a), bits(b), "{algo} seed {}: curves differ", a.seed);
            assert_eq!(a.network.parameters(), b.network.parameters());
        }
    }
    let config = quick("digitflip:4,2", 2, 2000);
    let one = run_on(1, &config);
    let mut other = config.clone();
    other.first_seed = 10;
    let three = run_on(2, &other);
    assert_ne!(
        one.runs[0].network.parameters(),
        three.runs[0].network.parameters()
    );
}

/// The sparse first layer adds the same weights in the order faer's GEMM adds their
/// products (`0 · w` is exact): every algorithm's run, against an adversary too, ends with
/// the dense layer's network bit for bit (docs/algorithms.md, "Sparse first layer").
#[test]
fn the_sparse_first_layer_gives_the_dense_layers_bits() {
    use igoal::algo::SparseInput;
    for &algo in AlgoName::all() {
        let mut config = quick("digitflip:5,3", 1, 2000);
        (config.algo, config.env_options.adversary) = match algo.relabelling() {
            Some(relabelling) => (relabelling, Adversary::Random),
            None => (Algo::Eher, Adversary::Igoal(IgoalMode::Latest)),
        };
        let run = |layer: SparseInput| {
            let mut config = config.clone();
            config.dqn.sparse_input = layer;
            run_on(1, &config)
        };
        let (dense, sparse) = (run(SparseInput::Off), run(SparseInput::On));
        let (dense, sparse) = (&dense.runs[0], &sparse.runs[0]);
        assert_eq!(
            dense.network.parameters(),
            sparse.network.parameters(),
            "{algo}: the sparse layer's network differs from the dense one's"
        );
        let success = |run: &igoal::algo::SeedRun| -> Vec<u64> {
            run.evals.iter().map(|p| p.success_rate.to_bits()).collect()
        };
        assert_eq!(success(dense), success(sparse), "{algo}: curves differ");
    }
}

#[test]
fn run_folder_and_snapshot_round_trip() {
    let dir = std::env::temp_dir().join(format!("igoal-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = quick("digitflip:4,2", 2, 2000);
    let summary = run::run(&config, Some(&dir), &|_, _| {}).unwrap();
    for file in [
        "config.toml",
        "seeds.csv",
        "success.csv",
        "success.png",
        "success.svg",
        "summary.json",
    ] {
        assert!(dir.join(file).is_file(), "{file} missing");
    }
    let header = std::fs::read_to_string(dir.join("success.csv")).unwrap();
    assert!(header.starts_with("episode,median,lq,uq"), "{header}");
    // The resolved config reloads to the same run config.
    assert_eq!(RunConfig::load(&dir.join("config.toml")).unwrap(), config);
    // A snapshot rebuilds an identical policy.
    let (network, meta) = nn::load(dir.join("snapshots/seed-0.safetensors")).unwrap();
    assert_eq!(meta.env_id, "digitflip:4,2");
    let input: Vec<f32> = (0..network.input_size() * 3)
        .map(|i| (i % 3) as f32)
        .collect();
    assert_eq!(
        network.predict(&input, 3),
        summary.runs[0].network.predict(&input, 3)
    );
    // A second run into the same folder is refused rather than overwriting it.
    let error = run::run(&config, Some(&dir), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(error.contains("holds a complete run"), "{error}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_configs_are_named_errors() {
    let check = |text: &str, expected: &str| {
        let error = RunConfig::from_toml(text, "test.toml")
            .and_then(|config| config.validate().map(|()| config))
            .err()
            .unwrap_or_else(|| panic!("accepted: {text}"))
            .to_string();
        assert!(
            error.contains(expected),
            "`{text}`: `{error}` lacks `{expected}`"
        );
    };
    check("env = \"digitflip:0,3\"", "n = 0");
    check("seeds = 0", "seeds");
    check("[dqn]\nbatch_size = 0", "batch_size");
    check("[dqn]\ngamma = 1.5", "gamma");
    check("[dqn]\nlearning_rate = -1.0", "learning_rate");
    check("stepz = 10", "unknown field `stepz`");
    check("algo = \"igoal\"\n[igoal]\ninterval = 0", "igoal.interval");
    check("algo = \"igoal\"\n[igoal]\nbase = \"igoal\"", "igoal.base");
    check(
        "algo = \"igoal\"\n[igoal]\nmode = \"newest\"",
        "`newest` is not one of latest, pool, control",
    );
    check(
        "algo = \"igoal\"\n[env_options]\nadversary = \"random\"",
        "trains against its own snapshots",
    );
    check(
        "[eval]\nadversary = \"policy\"",
        "snapshot:FILE or pool:DIR",
    );
    check("[eval]\nadversary = \"pool:@held-out\"", "[held_out] table");
    check("[eval]\nadversary = \"snapshot:\"", "names no FILE");
    check("[dqn.relabel]\nmu = 1.5", "relabel.mu");
    check("[dqn.relabel]\nmu = \"sideways\"", "mu");
    check("[rnd]\noutput = 0", "rnd");
    check("[dqn.relabel]\nk = 0", "k = 0");
    assert!(
        run::preset("nope")
            .unwrap_err()
            .to_string()
            .contains("her-easy")
    );
    // Every preset parses and validates, as a run or as an experiment.
    for (name, _) in presets_of_this_build() {
        let preset =
            run::Experiment::preset(name).unwrap_or_else(|error| panic!("preset {name}: {error}"));
        preset
            .validate()
            .unwrap_or_else(|error| panic!("preset {name}: {error}"));
        if !preset.multi {
            run::preset(name).unwrap().validate().unwrap();
        }
    }
}

/// The presets, without CLEVR-Play's in a build without the `python` feature (where its
/// ids are a named error: `bad_input` checks that).
fn presets_of_this_build() -> impl Iterator<Item = &'static (&'static str, &'static str)> {
    run::PRESETS
        .iter()
        .filter(|(name, _)| cfg!(feature = "python") || !name.starts_with("clevr-"))
}

#[test]
fn every_preset_runs_one_evaluation_on_a_tiny_budget() {
    let dir = std::env::temp_dir().join(format!("igoal-presets-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for (name, _) in presets_of_this_build() {
        let mut preset = run::Experiment::preset(name).unwrap();
        igoal::reproduce::smoke(&mut preset);
        let summary = run::run_experiment(&preset, Some(&dir.join(name)), &|_, _| {})
            .unwrap_or_else(|error| panic!("preset {name}: {error}"));
        for variant in &summary.variants {
            assert_eq!(
                variant.run.runs[0].evals.len(),
                1,
                "{name}: {}",
                variant.name
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_observed_reports_every_evaluation_and_can_stop_a_seed() {
    use std::ops::ControlFlow;
    use std::sync::Mutex;

    let config = quick("digitflip:4,2", 2, 2000);
    let seen = Mutex::new(Vec::new());
    let summary = run::run_observed(&config, None, &|_, _| {}, &|seed, point| {
        seen.lock().unwrap().push((seed, *point));
        ControlFlow::Continue(())
    })
    .unwrap();
    let mut seen = seen.into_inner().unwrap();
    seen.sort_by_key(|(seed, point)| (*seed, point.step));
    let reported: Vec<_> = summary
        .runs
        .iter()
        .flat_map(|run| run.evals.iter().map(move |point| (run.seed, *point)))
        .collect();
    assert_eq!(
        seen, reported,
        "on_eval must see exactly the run's evaluations"
    );

    // Breaking at the first evaluation stops each seed there.
    let stopped =
        run::run_observed(&config, None, &|_, _| {}, &|_, _| ControlFlow::Break(())).unwrap();
    for run in &stopped.runs {
        assert_eq!(run.evals.len(), 1, "seed {} went on after Break", run.seed);
        assert_eq!(run.env_steps, config.eval.interval);
    }
}

#[test]
fn eher_and_cher_rnd_learn_bitflip_8() {
    // Measured (seed 0, 6000 steps): HER 0.96, EHER 0.87, CHER-RND 0.89; untrained ~0.
    for algo in [Algo::Eher, Algo::CherRnd] {
        let mut config = quick("bitflip:8", 1, 6000);
        config.algo = algo;
        config.dqn.epsilon_decay = 0.95;
        let summary = run_on(1, &config);
        let success = summary.final_success[0];
        assert!(
            success >= 0.75,
            "{algo} on BitFlip(8): final success {success} < 0.75"
        );
        let last = summary.runs[0].evals.last().unwrap();
        // mu = 0.5: the trained pick is ranked with probability 1/2.
        assert!(
            (0.4..=0.6).contains(&last.ranked_fraction),
            "{algo}: ranked fraction {} with mu = 0.5",
            last.ranked_fraction
        );
        assert!(last.candidate_td_error.is_finite() && last.chosen_td_error.is_finite());
    }
}

#[test]
fn training_against_a_random_adversary_evaluates_against_none() {
    // The user's first try: `igoal train --env digitflip:5,3 --adversary random`.
    let mut config = quick("digitflip:4,2", 1, 2000);
    config.env_options.adversary = Adversary::Random;
    assert_eq!(config.eval.adversary, Adversary::None);
    config.validate().unwrap();
    let summary = run_on(1, &config);
    let evals = &summary.runs[0].evals;
    assert_eq!(evals.len(), 4, "one evaluation every 500 steps");
    assert!(
        evals
            .iter()
            .all(|point| (0.0..=1.0).contains(&point.success_rate))
    );
    // The same network evaluates against every other kind too.
    for adversary in [Adversary::Random, Adversary::Competent] {
        config.eval.adversary = adversary;
        assert_eq!(run_on(1, &config).runs[0].evals.len(), 4);
    }
    // HER picks uniformly: nothing ranked.
    assert_eq!(evals.last().unwrap().ranked_fraction, 0.0);
}

#[test]
fn a_diverged_seed_stops_naming_the_step_and_keeps_its_last_good_network() {
    let dir = std::env::temp_dir().join(format!("igoal-diverged-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut config = quick("digitflip:4,2", 2, 2000);
    // Adam's steps are about lr in size: 1e30 overflows the activations within two updates.
    config.dqn.learning_rate = 1e30;
    config.dqn.max_grad_norm = None;
    config.validate().unwrap();
    let error = run::run(&config, Some(&dir), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("diverged at env step") && error.contains("keeps every seed"),
        "{error}"
    );
    for seed in 0..2 {
        let path = dir.join(format!("snapshots/seed-{seed}.safetensors"));
        let (network, _) = nn::load(&path).unwrap_or_else(|error| panic!("{error}"));
        assert!(network.first_non_finite().is_none());
    }
    let summary = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    assert!(summary.contains("diverged at env step"), "{summary}");
    assert!(dir.join("seeds.csv").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
