//! The contract every registered env keeps, checked over `common::contract_cases()`.

use igoal::env::registry::EnvOptions;
use igoal::env::{
    BatchEnv, BitFlip, BitFlipConfig, DigitFlip, DigitFlipConfig, Encoding, RowCodec, RowElement,
};
use igoal::rng::{Stream, StreamKey};
use igoal::with_discrete_env;

use crate::common::{Threads, contract_cases, make, random_actions, record_id};

/// Runs `check(id, options)` over every contract case, naming the case on failure.
fn check(check: impl Fn(&str, &EnvOptions)) {
    for (id, options) in contract_cases() {
        eprintln!("case {id} adversary={}", options.adversary);
        check(id, &options);
    }
}

#[test]
fn same_seed_same_trajectory_other_seed_different() {
    check(|id, options| {
        let a = record_id(id, options, 64, 11, 150, Threads::Team(1));
        let b = record_id(id, options, 64, 11, 150, Threads::Team(1));
        assert_eq!(a, b, "{id}: same seed gave different trajectories");
        let c = record_id(id, options, 64, 12, 150, Threads::Team(1));
        assert_ne!(
            a.states, c.states,
            "{id}: another seed gave the same states"
        );
    });
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    // 3000 envs: two chunks on two threads, three on three; a team and rayon run them.
    check(|id, options| {
        let one = record_id(id, options, 3000, 5, 60, Threads::Team(1));
        for threads in [Threads::Team(2), Threads::Rayon(2), Threads::Team(3)] {
            let other = record_id(id, options, 3000, 5, 60, threads);
            assert!(one == other, "{id}: 1 thread and {threads:?} differ");
        }
    });
}

#[test]
fn values_stay_in_bounds_and_rewards_match_termination() {
    check(|id, options| {
        let mut any = make(id, 256, options);
        with_discrete_env!(&mut any, env => {
            let spec = env.spec().clone();
            let n = env.num_envs();
            env.reset(3);
            let mut states = vec![0u8; n * spec.state_len];
            let mut goals = vec![0u8; n * spec.goal_len];
            let mut achieved = vec![0u8; n * spec.goal_len];
            let mut rewards = vec![0f32; n];
            let (digits, value_bound) = value_bounds(id);
            for step in 0..200 {
                env.step(&random_actions(n, spec.num_actions, 3, step)).unwrap();
                env.write_states(&mut states);
                env.write_goals(&mut goals);
                for row in states.chunks_exact(spec.state_len) {
                    assert!(row[..digits].iter().all(|&v| v <= value_bound), "{id}: digit out of range {row:?}");
                    assert!(row[digits..].iter().all(|&c| (c as usize) < digits), "{id}: cursor out of range {row:?}");
                }
                assert!(goals.iter().all(|&g| g <= value_bound));
                for index in 0..n {
                    let (reward, term, trunc) = (env.rewards()[index], env.terminated()[index], env.truncated()[index]);
                    assert!(reward == 0.0 || reward == -1.0, "{id}: reward {reward}");
                    assert_eq!(reward == 0.0, term, "{id}: reward 0 exactly when terminated");
                    assert!(!(term && trunc), "{id}: terminated and truncated at once");
                    assert!(env.episode_steps()[index] < spec.max_steps);
                }
                // A fresh episode never starts at its goal.
                env.codec().achieved_goals(&states, &mut achieved);
                env.codec().compute_reward(&achieved, &goals, &mut rewards);
                assert!(rewards.iter().all(|&r| r == -1.0), "{id}: a reset state already satisfies its goal");
            }
        }, _ => crate::common::not_discrete(id));
    });
}

/// (digit count, largest value) of an id's state rows.
fn value_bounds(id: &str) -> (usize, u8) {
    let (family, params) = id.split_once(':').unwrap();
    match family {
        "digitflip" => {
            let (n, r) = params.split_once(',').unwrap();
            (n.parse().unwrap(), r.parse().unwrap())
        }
        _ => (params.parse().unwrap(), 1),
    }
}

#[test]
fn auto_reset_keeps_the_final_observation() {
    check(|id, options| {
        // A step limit short enough that the largest boards finish episodes too.
        let options = EnvOptions {
            max_steps: Some(150),
            ..options.clone()
        };
        let mut any = make(id, 128, &options);
        with_discrete_env!(&mut any, env => {
            let spec = env.spec().clone();
            let n = env.num_envs();
            env.reset(9);
            let mut goals_before = vec![0u8; n * spec.goal_len];
            let mut achieved = vec![0u8; spec.goal_len];
            let mut reward = [0f32];
            let mut finished = 0;
            for step in 0..400 {
                env.write_goals(&mut goals_before);
                let episodes_before = env.episodes().to_vec();
                let steps_before = env.episode_steps().to_vec();
                env.step(&random_actions(n, spec.num_actions, 9, step)).unwrap();
                for index in 0..n {
                    let done = env.terminated()[index] || env.truncated()[index];
                    if !done {
                        assert_eq!(env.episodes()[index], episodes_before[index]);
                        assert_eq!(env.episode_steps()[index], steps_before[index] + 1);
                        continue;
                    }
                    finished += 1;
                    assert_eq!(env.episodes()[index], episodes_before[index] + 1, "{id}: episode counter");
                    assert_eq!(env.episode_steps()[index], 0, "{id}: step counter after reset");
                    // The final observation is the state the episode ended in: it reaches the
                    // old goal exactly when the env reported success.
                    let final_row = &env.final_states()[index * spec.state_len..(index + 1) * spec.state_len];
                    env.codec().achieved_goals(final_row, &mut achieved);
                    let goal = &goals_before[index * spec.goal_len..(index + 1) * spec.goal_len];
                    env.codec().compute_reward(&achieved, goal, &mut reward);
                    assert_eq!(reward[0] == 0.0, env.terminated()[index], "{id}: final observation vs terminated");
                    assert_eq!(env.truncated()[index], steps_before[index] + 1 == spec.max_steps && reward[0] != 0.0);
                }
            }
            assert!(finished > 0, "{id}: no episode finished in 400 steps");
        }, _ => crate::common::not_discrete(id));
    });
}

#[test]
fn terminated_and_truncated_are_separate() {
    // A short step limit forces truncations; bitflip:1 and digitflip:1,1 force successes.
    for (id, max_steps) in [
        ("digitflip:9,4", 3),
        ("digitflip:1,1", 50),
        ("bitflip:1", 50),
        ("bitflip:50", 2),
    ] {
        let options = EnvOptions {
            max_steps: Some(max_steps),
            ..EnvOptions::default()
        };
        let trajectory = record_id(id, &options, 200, 4, 30, Threads::Team(1));
        let terminated = trajectory.terminated.iter().filter(|&&t| t).count();
        let truncated = trajectory.truncated.iter().filter(|&&t| t).count();
        assert!(
            trajectory
                .terminated
                .iter()
                .zip(&trajectory.truncated)
                .all(|(a, b)| !(a & b))
        );
        if max_steps <= 3 {
            assert!(truncated > 0, "{id}: limit {max_steps} never truncated");
        } else {
            assert!(terminated > 0, "{id}: never terminated");
            assert_eq!(
                truncated, 0,
                "{id}: truncated although the goal is one step away"
            );
        }
    }
}

#[test]
fn encoders_write_whole_rows() {
    use igoal::env::Encoding;
    check(|id, options| {
        let mut any = make(id, 32, options);
        with_discrete_env!(&mut any, env => {
            let spec = env.spec().clone();
            env.reset(1);
            let mut states = vec![0u8; 32 * spec.state_len];
            let mut goals = vec![0u8; 32 * spec.goal_len];
            env.write_states(&mut states);
            env.write_goals(&mut goals);
            for encoding in [Encoding::OneHot, Encoding::Raw] {
                let width = spec.encoded_len(encoding).input();
                let mut out = vec![f32::NAN; 32 * width];
                env.codec().encode(&states, &goals, encoding, &mut out);
                assert!(out.iter().all(|x| x.is_finite()), "{id} {encoding}: unwritten input");
                if encoding == Encoding::OneHot {
                    // One-hot rows: every block sums to one, so a row sums to the block count.
                    let ones: f32 = out[..width].iter().sum();
                    let blocks = if id.starts_with("digitflip") {
                        spec.state_len + spec.goal_len
                    } else {
                        out[..width].iter().filter(|&&x| x == 1.0).count()
                    };
                    assert_eq!(ones as usize, blocks, "{id}: one-hot block count");
                }
            }
        }, _ => crate::common::not_discrete(id));
    });
}

/// The codec's own encoding of `states` and `goals` against its layout's.
fn assert_layout_encodes<E: RowElement, C: RowCodec<E>>(
    codec: &C,
    encoding: Encoding,
    states: &[E],
    goals: &[E],
    what: &str,
) {
    let layout = codec
        .input_layout(encoding)
        .unwrap_or_else(|| panic!("{what}: a layout"));
    let width = codec.encoded_len(encoding).input();
    assert_eq!(layout.width, width, "{what}: width");
    assert_eq!(layout.state_len, codec.state_len(), "{what}: state length");
    let rows = goals.len() / codec.goal_len();
    let (mut by_codec, mut by_layout) = (vec![7.0; rows * width], vec![7.0; rows * width]);
    codec.encode(states, goals, encoding, &mut by_codec);
    layout.encode(states, goals, &mut by_layout);
    assert!(
        by_codec == by_layout,
        "{what}: the layout encodes otherwise"
    );
}

/// Envs' states after resets and random steps, against their goals and against goals
/// of other envs, under every encoding: the layout is the codec's encoding exactly.
#[test]
fn input_layouts_encode_as_their_codecs() {
    fn check<B: BatchEnv>(mut env: B, what: &str) {
        let mut stream = Stream::new(StreamKey::new(&[3, 1]));
        let (envs, spec) = (env.num_envs(), env.spec().clone());
        env.reset(5);
        for step in 0..6 {
            let actions: Vec<u32> = (0..envs)
                .map(|_| stream.below(spec.num_actions as u64) as u32)
                .collect();
            env.step(&actions).unwrap();
            let mut states = vec![B::Element::default(); envs * spec.state_len];
            let mut goals = vec![B::Element::default(); envs * spec.goal_len];
            env.write_states(&mut states);
            env.write_goals(&mut goals);
            goals.rotate_left(spec.goal_len * (step % envs));
            for encoding in [Encoding::OneHot, Encoding::Raw] {
                let case = format!("{what}, {encoding}, step {step}");
                assert_layout_encodes(env.codec(), encoding, &states, &goals, &case);
            }
        }
    }
    check(
        DigitFlip::new(DigitFlipConfig::new(5, 3), 16).unwrap(),
        "(5,3)",
    );
    check(
        DigitFlip::new(DigitFlipConfig::new(9, 4), 16).unwrap(),
        "(9,4)",
    );
    check(
        DigitFlip::new(DigitFlipConfig::new(1, 1), 4).unwrap(),
        "(1,1)",
    );
    let bits = BitFlipConfig {
        n: 7,
        max_steps: None,
    };
    check(BitFlip::new(bits, 16).unwrap(), "BitFlip(7)");
    #[cfg(feature = "python")]
    clevr_play_rows();
}

#[cfg(feature = "python")]
fn clevr_play_rows() {
    let codec = igoal::env::clevr_play::ClevrPlayCodec::new(0.1);
    let mut stream = Stream::new(StreamKey::new(&[4, 1]));
    let mut draw =
        |len: usize| -> Vec<f32> { (0..len).map(|_| 4.0 * stream.next_f32() - 2.0).collect() };
    let (states, goals) = (draw(8 * codec.state_len()), draw(8 * codec.goal_len()));
    for encoding in [Encoding::OneHot, Encoding::Raw] {
        assert_layout_encodes(&codec, encoding, &states, &goals, "CLEVR-Play");
    }
}
