//! IGOAL and frozen-policy adversaries: a policy adversary's moves, snapshots on disk, the
//! latest / pool schedules, held-out pools, and thread independence.

use std::path::{Path, PathBuf};

use igoal::algo::policy::{self, PolicyMeta};
use igoal::algo::{
    Algo, AlgoName, DqnConfig, Draw, FrozenPolicy, IgoalMode, IgoalTrainer, PolicyPool,
    PoolAdversary, SelfPlay, TrainerConfig,
};
use igoal::config_enum::ConfigName;
use igoal::env::digit_flip::{ScriptedOptimal, optimal_steps};
use igoal::env::registry::{self, EnvOptions};
use igoal::env::{
    Adversary, AdversaryKind, AdversaryPolicy, AntiGoal, BatchEnv, DigitFlip, DigitFlipConfig,
    Encoding, MirroredBatch,
};
use igoal::nn::{InferenceWorkspace, Mlp};
use igoal::run::{self, Experiment, RunConfig};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn quick(algo: Algo, steps: u64) -> RunConfig {
    let mut config = RunConfig {
        env: "digitflip:4,2".parse().unwrap(),
        algo,
        seeds: 2,
        steps,
        num_envs: 4,
        ..RunConfig::default()
    };
    config.eval.interval = steps / 2;
    config.eval.episodes = 50;
    config.igoal.interval = steps / 4;
    config.dqn = DqnConfig {
        buffer_size: 20_000,
        learning_starts: 200,
        ..DqnConfig::default()
    };
    config
}

/// [`quick`] with EHER against IGOAL's snapshots in `mode` ("EHER with IGOAL").
fn quick_igoal(mode: IgoalMode, steps: u64) -> RunConfig {
    let mut config = quick(Algo::Eher, steps);
    config.env_options.adversary = Adversary::Igoal(mode);
    config
}

fn run_on(threads: usize, config: &RunConfig, out: Option<&Path>) -> run::RunSummary {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| run::run(config, out, &|_, _| {})).unwrap()
}

#[test]
fn scripted_policy_adversary_reaches_the_anti_goal_in_the_optimal_number_of_steps() {
    let (n, r, envs) = (5usize, 3u32, 256usize);
    let config = DigitFlipConfig {
        n,
        r,
        max_steps: Some(100),
        adversary: AdversaryKind::Policy,
        anti_goal: AntiGoal::Farthest,
    };
    let mut env = DigitFlip::new(config, envs).unwrap();
    env.set_adversary_policy(Box::new(ScriptedOptimal {
        n,
        state_len: n + 2,
    }))
    .unwrap();
    env.reset(5);
    let (mut states, mut goals) = (vec![0u8; envs * (n + 2)], vec![0u8; envs * n]);
    env.write_states(&mut states);
    env.write_goals(&mut goals);
    let anti: Vec<Vec<u8>> = goals
        .chunks_exact(n)
        .map(|goal| goal.iter().map(|&g| (g + 1) % (r as u8 + 1)).collect())
        .collect();
    // From the adversary's cursor (the row's last entry), the optimal number of its moves.
    let expected: Vec<u32> = (0..envs)
        .map(|env| {
            let row = &states[env * (n + 2)..(env + 1) * (n + 2)];
            optimal_steps(r, &row[..n], row[n + 1] as usize, &anti[env])
        })
        .collect();
    let mut reached: Vec<Option<u32>> = (0..envs)
        .map(|env| (states[env * (n + 2)..env * (n + 2) + n] == anti[env]).then_some(0))
        .collect();
    let mut in_first_episode = vec![true; envs];
    for step in 1..=40u32 {
        env.step(&vec![1; envs]).unwrap(); // the agent only moves its cursor
        env.write_states(&mut states);
        for index in 0..envs {
            in_first_episode[index] &= !(env.terminated()[index] || env.truncated()[index]);
            let digits = &states[index * (n + 2)..index * (n + 2) + n];
            if in_first_episode[index] && reached[index].is_none() && digits == anti[index] {
                reached[index] = Some(step);
            }
        }
    }
    let mut checked = 0;
    for index in 0..envs {
        if in_first_episode[index] {
            assert_eq!(reached[index], Some(expected[index]), "env {index}");
            checked += 1;
        }
    }
    assert!(
        checked > envs / 2,
        "only {checked} envs stayed in their episode"
    );
}

/// A network whose greedy action is always `action`, on `inputs` inputs.
fn constant_policy(inputs: usize, actions: usize, action: usize) -> FrozenPolicy {
    let mut network = Mlp::new(&[inputs, actions], 0).unwrap();
    // Flat layout: the weights, then the biases.
    let parameters = network.parameters_mut();
    parameters.fill(0.0);
    parameters[inputs * actions + action] = 1.0;
    FrozenPolicy::freeze(&network, Encoding::OneHot, format!("constant {action}"))
}

/// Acts `steps` times on BitFlip(8)'s rows (8 actions, so members are told apart by their
/// action), with episode numbers from `episode_of(step, env)`; returns every action.
fn actions_of(
    adversary: &mut PoolAdversary<u8>,
    pool: &PolicyPool,
    steps: usize,
    grow_at: &[usize],
    episode_of: impl Fn(usize, usize) -> u32,
) -> Vec<Vec<u32>> {
    let env =
        registry::make_bit_flip(&"bitflip:8".parse().unwrap(), 16, &EnvOptions::default()).unwrap();
    let codec = env.codec();
    let (states, goals) = (vec![0u8; 16 * 8], vec![1u8; 16 * 8]);
    let active = vec![true; 16];
    let mut all = Vec::new();
    for step in 0..steps {
        if let Some(member) = grow_at.iter().position(|&at| at == step) {
            pool.push(constant_policy(16, 8, member));
        }
        let episodes: Vec<u32> = (0..16).map(|env| episode_of(step, env)).collect();
        let batch = MirroredBatch {
            states: &states,
            goals: &goals,
            active: &active,
            episodes: &episodes,
            codec,
        };
        let mut actions = vec![99; 16];
        adversary.act(&batch, &mut actions).unwrap();
        all.push(actions);
    }
    all
}

#[test]
fn latest_faces_the_newest_snapshot_and_random_before_the_first() {
    let pool = PolicyPool::default();
    let mut adversary = PoolAdversary::new(pool.clone(), Draw::Latest, 3, 8);
    let grow_at = [10, 20, 30];
    let actions = actions_of(&mut adversary, &pool, 40, &grow_at, |_, _| 0);
    // Before the first snapshot: random actions in range, not all equal.
    let random: Vec<u32> = actions[..10].concat();
    assert!(random.iter().all(|&action| action < 8));
    assert!(random.iter().any(|&action| action != random[0]));
    for (step, row) in actions.iter().enumerate().skip(10) {
        let newest = grow_at.iter().filter(|&&at| at <= step).count() as u32 - 1;
        assert!(
            row.iter().all(|&action| action == newest),
            "step {step}: {row:?}"
        );
    }
}

#[test]
fn pool_draws_every_snapshot_and_keeps_one_per_episode() {
    let pool = PolicyPool::new(
        (0..5)
            .map(|member| constant_policy(16, 8, member))
            .collect(),
    );
    let mut adversary = PoolAdversary::new(pool.clone(), Draw::PerEpisode, 11, 8);
    // Episodes last 4 steps.
    let actions = actions_of(&mut adversary, &pool, 200, &[], |step, _| (step / 4) as u32);
    let mut seen = [false; 5];
    for (step, row) in actions.iter().enumerate() {
        for (env, &action) in row.iter().enumerate() {
            assert!(action < 5);
            seen[action as usize] = true;
            if step % 4 != 0 {
                assert_eq!(action, actions[step - 1][env], "member changed mid-episode");
            }
        }
    }
    assert_eq!(seen, [true; 5], "some snapshot was never drawn");
    // A member drawn for an episode stays even when the pool grows during it.
    let growing = PolicyPool::new(vec![constant_policy(16, 8, 0)]);
    let mut adversary = PoolAdversary::new(growing.clone(), Draw::PerEpisode, 11, 8);
    let actions = actions_of(&mut adversary, &growing, 3, &[1, 2], |_, _| 0);
    assert!(actions.iter().flatten().all(|&action| action == 0));
}

#[test]
fn igoal_latest_snapshots_every_h_steps() {
    let options = EnvOptions {
        adversary: Adversary::Policy,
        ..EnvOptions::default()
    };
    let make = || registry::make_digit_flip(&"digitflip:4,2".parse().unwrap(), 8, &options);
    let eval_env =
        registry::make_digit_flip(&"digitflip:4,2".parse().unwrap(), 8, &EnvOptions::default())
            .unwrap();
    let mut config = TrainerConfig {
        algo: Algo::Eher,
        dqn: DqnConfig {
            buffer_size: 5_000,
            learning_starts: 100,
            ..DqnConfig::default()
        },
        rnd: Default::default(),
        eval: Default::default(),
        steps: 1_000,
        seed: 4,
    };
    config.eval.interval = 0;
    let self_play = SelfPlay {
        mode: IgoalMode::Latest,
        interval: 96, // 12 lockstep steps of 8 envs
    };
    let mut trainer = IgoalTrainer::new(config, self_play, &make, eval_env).unwrap();
    while !trainer.is_done() {
        // The adversary of the step starting at t env steps acts from snapshot floor(t / h).
        let t = trainer.trainer().env_steps();
        assert_eq!(trainer.pool().len() as u64, t / 96, "at {t} env steps");
        trainer.step().unwrap();
    }
    let steps: Vec<u64> = trainer.snapshots().iter().map(|taken| taken.step).collect();
    assert_eq!(steps, (1..=10).map(|k| k * 96).collect::<Vec<_>>());
    // Snapshots are frozen copies: the agent kept learning after the first one.
    let first = &trainer.snapshots()[0].network;
    assert_ne!(
        first.parameters(),
        trainer.trainer().agent().online.parameters()
    );
}

#[test]
fn igoal_modes_train_and_keep_their_snapshots() {
    let dir = temp_dir("igoal-modes");
    for &mode in IgoalMode::all() {
        let mut config = quick_igoal(mode, 800);
        config.seeds = 1;
        let out = dir.join(mode.name());
        let summary = run_on(2, &config, Some(&out));
        assert_eq!(summary.runs[0].evals.len(), 2, "{mode}");
        let listed: Vec<String> = summary
            .snapshots
            .iter()
            .map(|path| path.display().to_string())
            .collect();
        assert_eq!(
            listed,
            [
                "snapshots/seed-0.safetensors",
                "snapshots/seed-0/step-200.safetensors",
                "snapshots/seed-0/step-400.safetensors",
                "snapshots/seed-0/step-600.safetensors",
                "snapshots/seed-0/step-800.safetensors",
            ],
            "{mode}"
        );
        for path in &summary.snapshots {
            let (_, meta) = policy::load_policy(&out.join(path)).unwrap();
            assert_eq!(meta.algo, AlgoName::Igoal);
            assert_eq!(meta.adversary, format!("igoal:{mode}"));
            assert_eq!(meta.parent_run.as_deref(), Some(out.to_str().unwrap()));
        }
        let json = std::fs::read_to_string(out.join("summary.json")).unwrap();
        assert!(json.contains("step-400.safetensors"), "{json}");
    }
    // IGOAL's self-play cannot be a test adversary: its snapshots exist only in training.
    let mut config = quick(Algo::Eher, 800);
    config.eval.adversary = Adversary::Igoal(IgoalMode::Latest);
    let error = config.validate().unwrap_err().to_string();
    assert!(
        error.contains("eval.adversary") && error.contains("pool:"),
        "{error}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn both_spellings_of_igoal_read_to_one_config_that_writes_the_old_one() {
    let old = "algo = \"igoal\"\n[igoal]\nmode = \"pool\"\nbase = \"her\"\ninterval = 300\n";
    let new =
        "algo = \"her\"\n[env_options]\nadversary = \"igoal:pool\"\n[igoal]\ninterval = 300\n";
    let old = RunConfig::from_toml(old, "old.toml").unwrap();
    let new = RunConfig::from_toml(new, "new.toml").unwrap();
    assert_eq!(old, new);
    assert_eq!(old.algo, Algo::Her);
    assert_eq!(old.env_options.adversary, Adversary::Igoal(IgoalMode::Pool));
    assert_eq!(old.algo_name(), AlgoName::Igoal);
    let written = new.to_toml();
    assert!(written.contains("algo = \"igoal\""), "{written}");
    assert!(written.contains("mode = \"pool\""), "{written}");
    assert!(written.contains("base = \"her\""), "{written}");
    assert!(written.contains("adversary = \"none\""), "{written}");
    assert_eq!(old.hash(), new.hash());
    assert_eq!(RunConfig::from_toml(&written, "written").unwrap(), old);
    // A run that does not self-play writes back the [igoal] words it was given.
    let plain = "algo = \"eher\"\n[igoal]\nmode = \"control\"\nbase = \"cher-rnd\"\n";
    let plain = RunConfig::from_toml(plain, "plain.toml").unwrap();
    assert_eq!(plain.self_play(), None);
    let written = plain.to_toml();
    assert!(written.contains("algo = \"eher\""), "{written}");
    assert!(written.contains("mode = \"control\""), "{written}");
    assert!(written.contains("base = \"cher-rnd\""), "{written}");
    // An adversary beside algo = "igoal" names two; `igoal` is no relabelling.
    let error = RunConfig::from_toml(
        "algo = \"igoal\"\n[env_options]\nadversary = \"random\"",
        "two.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(
        error.contains("trains against its own snapshots"),
        "{error}"
    );
    let error = "igoal".parse::<Algo>().unwrap_err().to_string();
    assert!(error.contains("igoal:latest"), "{error}");
}

#[test]
fn snapshot_round_trip_is_bit_exact_and_bad_files_are_named() {
    let dir = temp_dir("igoal-snapshot");
    let network = Mlp::new(&[20, 64, 64, 2], 9).unwrap();
    let meta = PolicyMeta {
        env_id: "digitflip:4,2".into(),
        adversary: "igoal:latest".into(),
        encoding: Encoding::OneHot,
        algo: AlgoName::Igoal,
        training_step: 4000,
        seed: 3,
        config_hash: "abc".into(),
        parent_run: Some("runs/x".into()),
    };
    let path = dir.join("a.safetensors");
    policy::save_policy(&path, &network, &meta).unwrap();
    let (loaded, loaded_meta) = policy::load_policy(&path).unwrap();
    assert_eq!(loaded_meta, meta);
    let inputs: Vec<f32> = (0..20 * 37)
        .map(|i| ((i * 7919) % 13) as f32 / 13.0)
        .collect();
    let (mut a, mut b) = (InferenceWorkspace::default(), InferenceWorkspace::default());
    let expected = network.forward_inference(&inputs, 37, &mut a).to_vec();
    let got = loaded.forward_inference(&inputs, 37, &mut b);
    assert_eq!(
        expected.iter().map(|q| q.to_bits()).collect::<Vec<_>>(),
        got.iter().map(|q| q.to_bits()).collect::<Vec<_>>()
    );
    // Used with another env: named both.
    let spec = registry::spec(&"digitflip:5,3".parse().unwrap(), &EnvOptions::default()).unwrap();
    let error = FrozenPolicy::load(&path, &spec).unwrap_err().to_string();
    assert!(
        error.contains("digitflip:4,2") && error.contains("digitflip:5,3"),
        "{error}"
    );
    // Truncated: an error naming the file, not a panic.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let error = policy::load_policy(&cut).unwrap_err().to_string();
    assert!(error.contains("cut.safetensors"), "{error}");
    // A pool folder without snapshots, and a missing one.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let mut config = quick(Algo::Eher, 400);
    config.eval.adversary = Adversary::Pool(empty.clone());
    let error = config.validate().unwrap_err().to_string();
    assert!(error.contains("holds no *.safetensors"), "{error}");
    config.eval.adversary = Adversary::Snapshot(dir.join("missing.safetensors"));
    let error = config.validate().unwrap_err().to_string();
    assert!(error.contains("missing.safetensors"), "{error}");
    config.eval.adversary = Adversary::Policy;
    let error = config.validate().unwrap_err().to_string();
    assert!(error.contains("snapshot:FILE"), "{error}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn pool_adversary_gives_the_same_episodes_with_one_and_two_threads() {
    let dir = temp_dir("igoal-pool-threads");
    let source = dir.join("source");
    run_on(2, &quick(Algo::Her, 800), Some(&source));
    let pool = source.join("snapshots");
    let mut config = quick(Algo::Eher, 800);
    config.first_seed = 10;
    config.env_options.adversary = Adversary::Pool(pool.clone());
    config.eval.adversary = Adversary::Snapshot(pool.join("seed-1.safetensors"));
    let (one, two) = (run_on(1, &config, None), run_on(2, &config, None));
    for (a, b) in one.runs.iter().zip(&two.runs) {
        let successes = |run: &igoal::algo::SeedRun| -> Vec<u64> {
            run.evals.iter().map(|p| p.success_rate.to_bits()).collect()
        };
        assert_eq!(successes(a), successes(b));
        assert_eq!(a.network.parameters(), b.network.parameters());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn held_out_pool_shares_no_seed_with_the_agents_it_tests() {
    let text = r#"
        env = "digitflip:4,2"
        seeds = 2
        steps = 400
        num_envs = 4
        [eval]
        interval = 200
        episodes = 20
        adversary = "pool:@held-out"
        [dqn]
        buffer_size = 5000
        learning_starts = 100
        [held_out]
        algo = "igoal"
        seeds = 2
        first_seed = 1
        [held_out.igoal]
        interval = 100
        [held_out.eval]
        adversary = "random"
        [[variants]]
        name = "EHER"
        algo = "eher"
    "#;
    let experiment = Experiment::from_toml(text, "test").unwrap();
    let error = experiment.validate().unwrap_err().to_string();
    assert!(
        error.contains("held_out") && error.contains("seed 1"),
        "{error}"
    );
    let disjoint = text.replace("first_seed = 1", "first_seed = 100");
    let experiment = Experiment::from_toml(&disjoint, "test").unwrap();
    experiment.validate().unwrap();
    let dir = temp_dir("igoal-held-out");
    let summary = run::run_experiment(&experiment, Some(&dir), &|_, _| {}).unwrap();
    assert_eq!(summary.variants.len(), 1);
    let held_out = dir.join("held-out");
    let files = policy::pool_files(&held_out.join("snapshots")).unwrap();
    assert_eq!(
        files.len(),
        2,
        "the held-out agents' final snapshots: {files:?}"
    );
    for file in &files {
        let (_, meta) = policy::load_policy(file).unwrap();
        assert!(meta.seed >= 100, "held-out seed {}", meta.seed);
    }
    // The variant's resolved config names the real pool folder.
    let resolved = std::fs::read_to_string(dir.join("eher").join("config.toml")).unwrap();
    assert!(resolved.contains("held-out/snapshots"), "{resolved}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `[held_out] min_success`: held-out agents short of the bar stop the experiment before
/// any variant trains, naming each one; a bar they meet lets it go on.
#[test]
fn held_out_agents_below_min_success_are_named_before_the_variants_train() {
    let text = r#"
        env = "digitflip:4,2"
        seeds = 1
        steps = 400
        num_envs = 4
        [eval]
        interval = 200
        episodes = 20
        adversary = "pool:@held-out"
        [dqn]
        buffer_size = 5000
        learning_starts = 100
        [held_out]
        algo = "igoal"
        seeds = 2
        first_seed = 100
        min_success = 1.0
        [held_out.igoal]
        interval = 100
        [held_out.eval]
        adversary = "random"
        [[variants]]
        name = "EHER"
        algo = "eher"
    "#;
    let experiment = Experiment::from_toml(text, "test").unwrap();
    assert_eq!(experiment.held_out_min_success, Some(1.0));
    experiment.validate().unwrap();
    let dir = temp_dir("igoal-min-success");
    let error = run::run_experiment(&experiment, Some(&dir), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("min_success = 1")
            && error.contains("seed 100")
            && error.contains("seed 101"),
        "{error}"
    );
    assert!(
        !dir.join("eher").exists(),
        "a variant trained against weak agents"
    );
    let _ = std::fs::remove_dir_all(&dir);
    let met = Experiment::from_toml(
        &text.replace("min_success = 1.0", "min_success = 0.0"),
        "test",
    )
    .unwrap();
    let dir = temp_dir("igoal-min-success-met");
    let summary = run::run_experiment(&met, Some(&dir), &|_, _| {}).unwrap();
    assert_eq!(summary.variants.len(), 1);
    let _ = std::fs::remove_dir_all(&dir);
    let bad = text.replace("min_success = 1.0", "min_success = 2");
    let error = Experiment::from_toml(&bad, "test").unwrap_err().to_string();
    assert!(error.contains("min_success = 2"), "{error}");
}

#[test]
fn snapshot_inspect_prints_the_typed_metadata() {
    let dir = temp_dir("igoal-inspect");
    let mut config = quick_igoal(IgoalMode::Latest, 400);
    config.seeds = 1;
    run_on(1, &config, Some(&dir.join("run")));
    let file = dir.join("run/snapshots/seed-0/step-200.safetensors");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(["snapshot", "inspect"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let text = String::from_utf8(output.stdout).unwrap();
    for expected in [
        "digitflip:4,2",
        "igoal:latest",
        "one-hot",
        "64, 64, 2]",
        "training step  200",
    ] {
        assert!(text.contains(expected), "missing {expected:?} in:\n{text}");
    }
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, b"not a snapshot").unwrap();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(["snapshot", "inspect"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let error = String::from_utf8(output.stderr).unwrap();
    assert!(error.contains("bad.safetensors"), "{error}");
    let _ = std::fs::remove_dir_all(&dir);
}
