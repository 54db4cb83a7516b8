//! CLEVR-Play's high level (`clevr-play:language`): the env contract (determinism over
//! seeds and threads, rewards, termination, truncation, auto-reset and final states),
//! hindsight instruction relabelling (the achieved triples of a transition are exactly
//! those that hold after it; a relabelled reward is 0 iff its triple holds), pushes that
//! move the sphere they name, the low level driven by a snapshot, and bad input.
//!
//! ```text
//! let mut env = registry::make_clevr_language(&"clevr-play:language".parse().unwrap(), 16, &EnvOptions::default())?;
//! env.step(&[8 * 1 + 2; 16])?;   // every env pushes the blue sphere east
//! ```
//!
//! Each action is `low_level_steps` kernel calls, so batches and runs stay small.

use igoal::env::clevr_language::{
    self, ClevrLanguage, ClevrLanguageCodec, ClevrLanguageConfig, GOAL_LEN, HINDSIGHT, NUM_PUSHES,
    STATE_LEN,
};
use igoal::env::language::{Triple, TripleMask};
use igoal::env::registry::{self, EnvOptions};
use igoal::env::{BatchEnv, Encoding, RowCodec};
use igoal::replay::{
    GoalStrategy, HindsightSampler, LearnerBatch, RelabelConfig, ReplayBuffer, ReplayConfig,
    ReplayWriter, SelectContext, UniformSelector,
};
use igoal::rng::{Stream, StreamKey};

use crate::common::{Threads, Trajectory, random_actions, record, run_on};

/// A batch with few low-level moves per action (the tests check semantics, not pushes).
fn make(num_envs: usize, low_level_steps: u32) -> ClevrLanguage {
    let config = ClevrLanguageConfig {
        low_level_steps,
        ..ClevrLanguageConfig::default()
    };
    ClevrLanguage::new(config, num_envs).unwrap_or_else(|error| panic!("{error}"))
}

/// The triples that hold in a state row, one predicate call per triple (the reference).
fn holding(row: &[f32]) -> TripleMask {
    Triple::ALL
        .into_iter()
        .filter(|triple| triple.holds_in_row(row))
        .collect()
}

fn triple_of(row: &[f32]) -> Triple {
    Triple::from_index(row[0] as usize).unwrap()
}

#[test]
fn same_seed_same_trajectory_other_seed_different_and_threads_agree() {
    let run = |seed: u64, threads: Threads| -> Trajectory<f32> {
        let mut env = make(24, 4);
        run_on(threads, || record(&mut env, seed, 12))
    };
    let a = run(3, Threads::Team(1));
    assert!(a == run(3, Threads::Team(1)), "same seed, different run");
    assert!(a == run(3, Threads::Team(2)), "1 and 2 threads differ");
    assert!(a == run(3, Threads::Rayon(2)), "a team and rayon differ");
    assert!(
        a.states != run(4, Threads::Team(1)).states,
        "seeds 3 and 4 agree"
    );
}

#[test]
fn rewards_termination_truncation_and_final_states() {
    let n = 32;
    let mut env = make(n, 6);
    let spec = env.spec().clone();
    assert_eq!(spec.num_actions, 40);
    assert_eq!(spec.max_steps, clevr_language::DEFAULT_MAX_STEPS);
    env.reset(1);
    let codec = env.codec().clone();
    let mut states = vec![0f32; n * STATE_LEN];
    let mut goals = vec![0f32; n * GOAL_LEN];
    let mut achieved = vec![0f32; n * GOAL_LEN];
    let mut rewards = vec![0f32; n];
    let (mut finished, mut successes) = (0, 0);
    for step in 0..15 {
        // A fresh episode never starts with its goal true.
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        let fresh: Vec<bool> = env.episode_steps().iter().map(|&s| s == 0).collect();
        codec.achieved_goals(&states, &mut achieved);
        codec.compute_reward(&achieved, &goals, &mut rewards);
        for env_index in (0..n).filter(|&e| fresh[e]) {
            assert_eq!(rewards[env_index], -1.0, "a reset state satisfies its goal");
        }
        let goals_before = goals.clone();
        let steps_before = env.episode_steps().to_vec();
        env.step(&random_actions(n, NUM_PUSHES, 5, step)).unwrap();
        env.write_states(&mut states);
        for e in 0..n {
            let (reward, terminated, truncated) =
                (env.rewards()[e], env.terminated()[e], env.truncated()[e]);
            assert!(!(terminated && truncated));
            assert_eq!(reward == 0.0, terminated, "reward 0 exactly on success");
            let goal = &goals_before[e * GOAL_LEN..(e + 1) * GOAL_LEN];
            // The state the action ended in: the final state where the episode ended.
            let row = if terminated || truncated {
                finished += 1;
                successes += terminated as usize;
                assert_eq!(env.episode_steps()[e], 0);
                assert_eq!(
                    truncated,
                    steps_before[e] + 1 == spec.max_steps && !terminated
                );
                &env.final_states()[e * STATE_LEN..(e + 1) * STATE_LEN]
            } else {
                assert_eq!(env.episode_steps()[e], steps_before[e] + 1);
                &states[e * STATE_LEN..(e + 1) * STATE_LEN]
            };
            // The env's reward is the codec's reward of the achieved goal of that state.
            let mut one = [0f32; GOAL_LEN];
            codec.achieved_goals(row, &mut one);
            let mut recomputed = [1f32];
            codec.compute_reward(&one, goal, &mut recomputed);
            assert_eq!(recomputed[0], reward, "env {e} step {step}");
            assert_eq!(terminated, triple_of(goal).holds_in_row(row));
        }
    }
    assert!(finished > 0, "no episode ended in 15 actions");
    eprintln!("{finished} episodes ended, {successes} with the goal true");
}

#[test]
fn the_achieved_triples_of_a_transition_are_exactly_those_that_hold_after_it() {
    let n = 32;
    let mut env = make(n, 6);
    env.reset(5);
    let codec = ClevrLanguageCodec;
    let mut states = vec![0f32; n * STATE_LEN];
    let mut achieved = vec![0f32; n * GOAL_LEN];
    let mut start = vec![TripleMask::EMPTY; n];
    env.write_states(&mut states);
    for (e, row) in states.chunks_exact(STATE_LEN).enumerate() {
        start[e] = holding(row);
    }
    let mut became_true_seen = 0;
    for step in 0..10 {
        env.step(&random_actions(n, NUM_PUSHES, 7, step)).unwrap();
        env.write_states(&mut states);
        codec.achieved_goals(&states, &mut achieved);
        for e in 0..n {
            let row = &states[e * STATE_LEN..(e + 1) * STATE_LEN];
            let goal = &achieved[e * GOAL_LEN..(e + 1) * GOAL_LEN];
            let holds = holding(row);
            assert_eq!(
                clevr_language::mask_of_words(&goal[1..]),
                holds,
                "env {e} step {step}: achieved mask"
            );
            // The hindsight triple: made true in the episode where one was.
            let hindsight = triple_of(goal);
            assert_eq!(goal[0], row[HINDSIGHT]);
            if env.episode_steps()[e] == 0 {
                start[e] = holds;
                continue;
            }
            let new = TripleMask::became_true(start[e], holds);
            if !new.is_empty() {
                assert!(
                    new.contains(hindsight),
                    "env {e}: {hindsight} not made true"
                );
                became_true_seen += 1;
            } else if !holds.is_empty() {
                assert!(holds.contains(hindsight));
            }
            // Its reward as a goal is 0 in this state, and every other triple's reward is 0
            // exactly when it holds.
            let mut rewards = vec![0f32; Triple::ALL.len()];
            let desired: Vec<f32> = Triple::ALL
                .iter()
                .flat_map(|&triple| {
                    let mut goal_row = [0f32; GOAL_LEN];
                    goal_row[0] = triple.index() as f32;
                    goal_row
                })
                .collect();
            let repeated: Vec<f32> = goal.iter().copied().cycle().take(desired.len()).collect();
            codec.compute_reward(&repeated, &desired, &mut rewards);
            for (triple, reward) in Triple::ALL.iter().zip(&rewards) {
                assert_eq!(*reward == 0.0, holds.contains(*triple));
            }
        }
    }
    assert!(became_true_seen > 0, "no push made any triple true");
}

#[test]
fn relabelled_rewards_are_zero_iff_the_triple_holds() {
    let n = 16;
    let mut env = make(n, 6);
    env.reset(2);
    let spec = env.spec().clone();
    let mut buffer = ReplayBuffer::for_env(&env, &ReplayConfig::default()).unwrap();
    let mut writer = ReplayWriter::for_env(&env);
    let mut states = vec![0f32; n * STATE_LEN];
    let mut goals = vec![0f32; n * GOAL_LEN];
    for step in 0..20 {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        let actions = random_actions(n, spec.num_actions, 11, step);
        env.step(&actions).unwrap();
        writer
            .push_env_step(&mut buffer, &env, &states, &goals, &actions)
            .unwrap();
    }
    assert!(buffer.num_episodes() >= n);
    let relabel = RelabelConfig {
        strategy: GoalStrategy::Future,
        ..RelabelConfig::default()
    };
    let mut sampler = HindsightSampler::new(relabel, 64).unwrap();
    let mut batch = LearnerBatch::new(&buffer, Encoding::OneHot, 64).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[9]));
    let (mut relabelled, mut zero) = (0, 0);
    for _ in 0..20 {
        sampler
            .sample_with(
                &buffer,
                &mut stream,
                &mut UniformSelector,
                &mut SelectContext::unscored(),
                &mut batch,
            )
            .unwrap();
        for row in 0..batch.len() {
            let goal = &batch.goals()[row * GOAL_LEN..(row + 1) * GOAL_LEN];
            let next = &batch.next_states()[row * STATE_LEN..(row + 1) * STATE_LEN];
            let triple = triple_of(goal);
            let reward = batch.rewards()[row];
            assert_eq!(reward == 0.0, triple.holds_in_row(next), "{triple}");
            assert_eq!(batch.terminated()[row], reward == 0.0);
            // The network sees the triple one-hot after the 24 physics values.
            let input = &batch.obs_goal()[row * batch.input_len()..(row + 1) * batch.input_len()];
            assert_eq!(input[24 + triple.index()], 1.0);
            assert_eq!(input[24..].iter().sum::<f32>(), 1.0);
            if !batch.kept_original_goal()[row] {
                relabelled += 1;
                zero += (reward == 0.0) as usize;
            }
        }
    }
    assert!(relabelled > 100, "{relabelled} relabelled transitions");
    // Relabelling with triples made true later in the episode gives successes to learn from.
    assert!(zero > 0, "no relabelled transition succeeded");
}

#[test]
fn a_push_moves_the_sphere_it_names_that_way() {
    // Every env pushes the red sphere east (sphere 0, direction 2) with the scripted low
    // level, 25 moves. Measured (seed 8): red moves east by 5 cm or more in 13 of the 27
    // envs with room to its east and west in none (25 moves do not always take the player
    // around the sphere and behind it first).
    let n = 32;
    let mut env = make(n, clevr_language::DEFAULT_LOW_LEVEL_STEPS);
    env.reset(8);
    let before: Vec<f64> = (0..n).map(|e| env.qpos()[e * 12 + 2]).collect();
    let room: Vec<bool> = before.iter().map(|&x| x < 0.35).collect();
    env.step(&[2; 32]).unwrap();
    let measured: Vec<usize> = (0..n)
        .filter(|&e| room[e] && env.episode_steps()[e] == 1)
        .collect();
    let moved = |sign: f64| {
        measured
            .iter()
            .filter(|&&e| sign * (env.qpos()[e * 12 + 2] - before[e]) > 0.05)
            .count()
    };
    let (east, west) = (moved(1.0), moved(-1.0));
    eprintln!(
        "of {} red spheres, {east} moved east, {west} west",
        measured.len()
    );
    assert!(
        east * 3 >= measured.len() && east >= 3 * west.max(1),
        "{east} of {} red spheres moved east by 5 cm, {west} west",
        measured.len()
    );
}

#[test]
fn the_low_level_can_be_a_snapshot() {
    use igoal::algo::policy;
    // A tiny CLEVR-Play network saved as a snapshot drives the pushes; the env refuses to
    // step without one, and the registry refuses the option for other envs.
    let dir = std::env::temp_dir().join(format!("igoal-language-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("low.safetensors");
    let mut config = igoal::run::RunConfig::for_env(&"clevr-play".parse().unwrap());
    config.seeds = 1;
    config.steps = 200;
    config.num_envs = 4;
    config.eval.interval = 0;
    config.dqn.learning_starts = 100;
    let out = dir.join("run");
    let summary = igoal::run::run(&config, Some(&out), &|_, _| {}).unwrap();
    std::fs::copy(out.join(&summary.snapshots[0]), &file).unwrap();
    let options = EnvOptions {
        low_level: Some(file.clone()),
        ..EnvOptions::default()
    };
    let mut bare =
        registry::make_clevr_language(&registry::CLEVR_LANGUAGE_ID.parse().unwrap(), 4, &options)
            .unwrap();
    let error = bare.step(&[0; 4]).unwrap_err().to_string();
    assert!(error.contains("set_low_level"), "{error}");
    let mut env =
        policy::make_clevr_language(&registry::CLEVR_LANGUAGE_ID.parse().unwrap(), 4, &options)
            .unwrap();
    env.step(&[0, 9, 18, 39]).unwrap();
    // Other envs refuse the option; a snapshot of another env is refused by name.
    let error = registry::make(&"clevr-play".parse().unwrap(), 4, &options)
        .err()
        .unwrap()
        .to_string();
    assert!(error.contains("only clevr-play:language"), "{error}");
    let digit = igoal::run::RunConfig::for_env(&"digitflip:3,1".parse().unwrap());
    let digit_out = dir.join("digit");
    let summary = igoal::run::run(
        &igoal::run::RunConfig {
            steps: 50,
            seeds: 1,
            eval: igoal::algo::EvalConfig {
                interval: 0,
                ..digit.eval.clone()
            },
            ..digit
        },
        Some(&digit_out),
        &|_, _| {},
    )
    .unwrap();
    let wrong = EnvOptions {
        low_level: Some(digit_out.join(&summary.snapshots[0])),
        ..EnvOptions::default()
    };
    let error =
        policy::make_clevr_language(&registry::CLEVR_LANGUAGE_ID.parse().unwrap(), 4, &wrong)
            .err()
            .unwrap()
            .to_string();
    assert!(error.contains("trained on clevr-play"), "{error}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_actions_and_options_are_errors() {
    let mut env = make(4, 2);
    let error = env.step(&[0, 1, 40, 3]).unwrap_err().to_string();
    assert!(error.contains("40"), "{error}");
    let error = env.step(&[0, 1]).unwrap_err().to_string();
    assert!(error.contains("agent actions"), "{error}");
    let adversary = EnvOptions {
        adversary: igoal::env::Adversary::Random,
        ..EnvOptions::default()
    };
    let error = registry::make(&registry::CLEVR_LANGUAGE_ID.parse().unwrap(), 4, &adversary)
        .err()
        .unwrap()
        .to_string();
    assert!(error.contains("no adversary slot"), "{error}");
    let error = registry::parse("clevr-play:words").unwrap_err().to_string();
    assert!(error.contains("clevr-play:language"), "{error}");
    let zero = ClevrLanguageConfig {
        low_level_steps: 0,
        ..ClevrLanguageConfig::default()
    };
    let error = ClevrLanguage::new(zero, 4).err().unwrap().to_string();
    assert!(error.contains("low_level_steps"), "{error}");
}

#[test]
fn the_clevr_language_preset_parses_and_runs_one_evaluation() {
    // The smoke budget of `igoal reproduce --smoke`: the low level (the [held_out] stage)
    // trains 64 steps, then the high level 64 steps with one evaluation, its pushes carried
    // out by the low level's snapshot.
    let mut experiment = igoal::run::Experiment::preset("clevr-language").unwrap();
    let variant = &experiment.variants[0].config;
    assert_eq!(
        (variant.env.as_str(), variant.seeds),
        (registry::CLEVR_LANGUAGE_ID, 6)
    );
    let held_out = experiment.held_out.as_ref().unwrap();
    assert_eq!(held_out.env, "clevr-play");
    igoal::reproduce::smoke(&mut experiment);
    let dir = std::env::temp_dir().join(format!("igoal-language-preset-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let summary = igoal::run::run_experiment(&experiment, Some(&dir), &|_, _| {}).unwrap();
    let run = &summary.variants[0];
    assert_eq!(run.run.runs.len(), 1);
    assert_eq!(run.run.runs[0].evals.len(), 1, "one evaluation");
    let config = std::fs::read_to_string(dir.join("her-trained-low-level/config.toml")).unwrap();
    let low_level = dir.join("held-out/snapshots/seed-100.safetensors");
    assert!(low_level.exists());
    assert!(
        config.contains(&*low_level.to_string_lossy()),
        "the variant's low level is the held-out snapshot: {config}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn random_pushes_sometimes_make_the_goal_true() {
    // The baseline a learned high level must beat: uniform random pushes with the scripted
    // low level, 200 episodes of at most 5 pushes (measured: about 0.1).
    let n = 200;
    let mut env = make(n, clevr_language::DEFAULT_LOW_LEVEL_STEPS);
    env.reset(77);
    let mut done = vec![false; n];
    let mut successes = 0;
    for step in 0..clevr_language::DEFAULT_MAX_STEPS as usize {
        env.step(&random_actions(n, NUM_PUSHES, 13, step)).unwrap();
        for e in 0..n {
            if !done[e] && (env.terminated()[e] || env.truncated()[e]) {
                done[e] = true;
                successes += env.terminated()[e] as usize;
            }
        }
    }
    assert!(
        done.iter().all(|&d| d),
        "every episode ends within 5 pushes"
    );
    let rate = successes as f64 / n as f64;
    eprintln!("random pushes: success {rate}");
    assert!(rate > 0.0 && rate < 0.5, "random pushes succeed at {rate}");
}
