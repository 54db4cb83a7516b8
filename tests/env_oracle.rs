//! Oracle tests: the packed SoA kernels against plain scalar reference implementations
//! written straight from `docs/envs.md`, over random parameters and action sequences.

use igoal::env::digit_flip::random_adversary_flips;
use igoal::env::{
    AdversaryKind, AdversaryPolicy, AntiGoal, BatchEnv, BitFlip, BitFlipConfig, DigitFlip,
    DigitFlipConfig, MirroredBatch,
};
use proptest::prelude::*;

/// DigitFlip as `docs/envs.md` ("DigitFlip") states it, one env, no packing, no tricks.
#[derive(Clone, Debug)]
struct Reference {
    r: u8,
    digits: Vec<u8>,
    cursor: usize,
    adversary_cursor: usize,
    goal: Vec<u8>,
    steps: u32,
}

impl Reference {
    fn act(&mut self, adversary: bool, flip: bool) {
        let n = self.digits.len();
        let position = if adversary {
            &mut self.adversary_cursor
        } else {
            &mut self.cursor
        };
        if flip {
            let digit = &mut self.digits[*position];
            *digit = if *digit == self.r { 0 } else { *digit + 1 };
        } else {
            *position = (*position + 1) % n;
        }
    }

    fn anti_goal(&self, kind: AntiGoal) -> Vec<u8> {
        let values = self.r as u32 + 1;
        self.goal
            .iter()
            .map(|&g| match kind {
                AntiGoal::Farthest => ((g as u32 + 1) % values) as u8,
                AntiGoal::Halfway => ((g as u32 + values.div_ceil(2)) % values) as u8,
            })
            .collect()
    }

    /// One env step: the agent, then (unless it won) the adversary deciding `flip`.
    /// Returns (reward, terminated, truncated).
    fn step(&mut self, action: u32, adversary: Option<bool>, max_steps: u32) -> (f32, bool, bool) {
        self.act(false, action == 0);
        if let (true, Some(flip)) = (self.digits != self.goal, adversary) {
            self.act(true, flip);
        }
        self.steps += 1;
        let success = self.digits == self.goal;
        let truncated = !success && self.steps >= max_steps;
        (if success { 0.0 } else { -1.0 }, success, truncated)
    }

    /// `[v | p | q]`: the adversary cursor is in the row whatever the adversary kind.
    fn state_row(&self) -> Vec<u8> {
        let mut row = self.digits.clone();
        row.push(self.cursor as u8);
        row.push(self.adversary_cursor as u8);
        row
    }
}

/// Replays fixed actions as a policy adversary.
struct Replay(Vec<u32>);

impl AdversaryPolicy<u8> for Replay {
    fn act(&mut self, _batch: &MirroredBatch<'_, u8>, actions: &mut [u32]) -> igoal::Result<()> {
        actions.copy_from_slice(&self.0);
        Ok(())
    }
}

fn load_reference(env: &DigitFlip, index: usize, r: u8) -> Reference {
    let spec = env.spec();
    let n = spec.goal_len;
    let mut states = vec![0u8; env.num_envs() * spec.state_len];
    let mut goals = vec![0u8; env.num_envs() * n];
    env.write_states(&mut states);
    env.write_goals(&mut goals);
    let row = &states[index * spec.state_len..(index + 1) * spec.state_len];
    Reference {
        r,
        digits: row[..n].to_vec(),
        cursor: row[n] as usize,
        adversary_cursor: row[n + 1] as usize,
        goal: goals[index * n..(index + 1) * n].to_vec(),
        steps: env.episode_steps()[index],
    }
}

/// Steps a batch and a reference per env side by side and compares everything.
fn check_digit_flip(
    n: usize,
    r: u32,
    adversary: AdversaryKind,
    anti_goal: AntiGoal,
    max_steps: Option<u32>,
    seed: u64,
    actions: &[u32],
) {
    const ENVS: usize = 3;
    let config = DigitFlipConfig {
        n,
        r,
        max_steps,
        adversary,
        anti_goal,
    };
    let max = config.max_steps();
    let mut env = DigitFlip::new(config, ENVS).unwrap();
    env.reset(seed);
    let mut references: Vec<Reference> = (0..ENVS)
        .map(|i| load_reference(&env, i, r as u8))
        .collect();
    let state_len = env.spec().state_len;
    let mut states = vec![0u8; ENVS * state_len];
    for (step, chunk) in actions.chunks_exact(2 * ENVS).enumerate() {
        let (agent, adversary_actions) = chunk.split_at(ENVS);
        if adversary == AdversaryKind::Policy {
            env.set_adversary_policy(Box::new(Replay(adversary_actions.to_vec())))
                .unwrap();
        }
        let streams = env.streams().to_vec();
        let steps_before = env.episode_steps().to_vec();
        env.step(agent).unwrap();
        env.write_states(&mut states);
        for index in 0..ENVS {
            let reference = &mut references[index];
            let decision = match adversary {
                AdversaryKind::None => None,
                AdversaryKind::Random => {
                    Some(random_adversary_flips(streams[index], steps_before[index]))
                }
                AdversaryKind::Competent => {
                    let anti = reference.anti_goal(anti_goal);
                    // Decided after the agent's move: simulate it on a copy.
                    let mut probe = reference.clone();
                    probe.act(false, agent[index] == 0);
                    Some(probe.digits[probe.adversary_cursor] != anti[probe.adversary_cursor])
                }
                AdversaryKind::Policy => Some(adversary_actions[index] == 0),
            };
            let expected = reference.step(agent[index], decision, max);
            let actual = (
                env.rewards()[index],
                env.terminated()[index],
                env.truncated()[index],
            );
            assert_eq!(
                actual, expected,
                "step {step} env {index}: (reward, terminated, truncated)"
            );
            if expected.1 || expected.2 {
                let final_row = &env.final_states()[index * state_len..(index + 1) * state_len];
                assert_eq!(
                    final_row,
                    reference.state_row().as_slice(),
                    "step {step} env {index}: final state"
                );
                *reference = load_reference(&env, index, r as u8);
                assert_eq!(reference.steps, 0);
                assert_ne!(
                    reference.digits, reference.goal,
                    "reset state equals its goal"
                );
            } else {
                let row = &states[index * state_len..(index + 1) * state_len];
                assert_eq!(
                    row,
                    reference.state_row().as_slice(),
                    "step {step} env {index}: state"
                );
            }
        }
    }
}

fn adversary_kind() -> impl Strategy<Value = AdversaryKind> {
    prop_oneof![
        Just(AdversaryKind::None),
        Just(AdversaryKind::Random),
        Just(AdversaryKind::Competent),
        Just(AdversaryKind::Policy),
    ]
}

fn anti_goal_kind() -> impl Strategy<Value = AntiGoal> {
    prop_oneof![Just(AntiGoal::Farthest), Just(AntiGoal::Halfway)]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Small boards: one packed word, episodes short enough to finish and reset often.
    #[test]
    fn digit_flip_matches_reference_small(
        n in 1usize..=6, r in 1u32..=5, adversary in adversary_kind(), anti in anti_goal_kind(),
        max_steps in prop_oneof![Just(None), (1u32..12).prop_map(Some)], seed in any::<u64>(),
        actions in prop::collection::vec(0u32..2, 6 * 120),
    ) {
        check_digit_flip(n, r, adversary, anti, max_steps, seed, &actions);
    }

    /// Any size, including multi-word rows (n * bits > 64) on the general path.
    #[test]
    fn digit_flip_matches_reference_any_size(
        n in 1usize..=64, r in prop_oneof![1u32..=12, 200u32..=254], adversary in adversary_kind(),
        anti in anti_goal_kind(), seed in any::<u64>(), actions in prop::collection::vec(0u32..2, 6 * 60),
    ) {
        check_digit_flip(n, r, adversary, anti, Some(25), seed, &actions);
    }

    #[test]
    fn bit_flip_matches_reference(n in 1usize..=256, seed in any::<u64>(), picks in prop::collection::vec(any::<u32>(), 3 * 80)) {
        const ENVS: usize = 3;
        let mut env = BitFlip::new(BitFlipConfig { n, max_steps: None }, ENVS).unwrap();
        env.reset(seed);
        let mut states = vec![0u8; ENVS * n];
        let mut goals = vec![0u8; ENVS * n];
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        let mut steps = [0u32; ENVS];
        for (step, chunk) in picks.chunks_exact(ENVS).enumerate() {
            let actions: Vec<u32> = chunk.iter().map(|&a| a % n as u32).collect();
            let (mut expected_states, expected_goals) = (states.clone(), goals.clone());
            env.step(&actions).unwrap();
            for index in 0..ENVS {
                let row = &mut expected_states[index * n..(index + 1) * n];
                row[actions[index] as usize] ^= 1;
                steps[index] += 1;
                let success = *row == expected_goals[index * n..(index + 1) * n];
                let truncated = !success && steps[index] >= n as u32;
                prop_assert_eq!((env.terminated()[index], env.truncated()[index]), (success, truncated), "step {}", step);
                if success || truncated {
                    prop_assert_eq!(&env.final_states()[index * n..(index + 1) * n], &*row);
                    steps[index] = 0;
                }
            }
            env.write_states(&mut states);
            env.write_goals(&mut goals);
            for index in 0..ENVS {
                if !(env.terminated()[index] || env.truncated()[index]) {
                    prop_assert_eq!(&states[index * n..(index + 1) * n], &expected_states[index * n..(index + 1) * n]);
                    prop_assert_eq!(&goals[index * n..(index + 1) * n], &expected_goals[index * n..(index + 1) * n]);
                }
            }
        }
    }
}

#[test]
fn reset_distribution_is_uniform() {
    // Digits, cursors and goals of fresh episodes: each value about equally often.
    let (n, r) = (5usize, 3u32);
    let num_envs = 20_000;
    let mut config = DigitFlipConfig::new(n, r);
    config.adversary = AdversaryKind::Random;
    let mut env = DigitFlip::new(config, num_envs).unwrap();
    env.reset(77);
    let mut states = vec![0u8; num_envs * (n + 2)];
    let mut goals = vec![0u8; num_envs * n];
    env.write_states(&mut states);
    env.write_goals(&mut goals);
    let mut digit_counts = [0usize; 4];
    let mut cursor_counts = [0usize; 5];
    for row in states.chunks_exact(n + 2) {
        row[..n].iter().for_each(|&d| digit_counts[d as usize] += 1);
        cursor_counts[row[n] as usize] += 1;
        cursor_counts[row[n + 1] as usize] += 1;
    }
    goals.iter().for_each(|&g| digit_counts[g as usize] += 1);
    let expected = (2 * num_envs * n) as f64 / 4.0;
    for count in digit_counts {
        assert!(
            (count as f64 - expected).abs() < 0.03 * expected,
            "{digit_counts:?}"
        );
    }
    let expected = (2 * num_envs) as f64 / 5.0;
    for count in cursor_counts {
        assert!(
            (count as f64 - expected).abs() < 0.05 * expected,
            "{cursor_counts:?}"
        );
    }
}

#[test]
fn scripted_optimal_policy_takes_the_optimal_number_of_steps() {
    use igoal::env::digit_flip::{ScriptedOptimal, optimal_steps};
    for (n, r) in [(4usize, 2u32), (9, 4), (20, 9), (3, 200)] {
        let num_envs = 200;
        let mut env = DigitFlip::new(DigitFlipConfig::new(n, r), num_envs).unwrap();
        env.reset(n as u64);
        let policy = ScriptedOptimal::for_env(&env);
        let mut states = vec![0u8; num_envs * (n + 2)];
        let mut goals = vec![0u8; num_envs * n];
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        let expected: Vec<u32> = states
            .chunks_exact(n + 2)
            .zip(goals.chunks_exact(n))
            .map(|(s, g)| optimal_steps(r, &s[..n], s[n] as usize, g))
            .collect();
        assert!(
            expected.iter().all(|&e| e < env.spec().max_steps),
            "default step limit leaves room"
        );
        let mut taken = vec![None; num_envs];
        let mut actions = vec![0u32; num_envs];
        for step in 1..=env.spec().max_steps {
            policy.act_rows(&states, &goals, &mut actions);
            env.step(&actions).unwrap();
            for index in 0..num_envs {
                if env.terminated()[index] && taken[index].is_none() {
                    taken[index] = Some(step);
                }
                assert!(
                    !env.truncated()[index] || taken[index].is_some(),
                    "optimal policy truncated"
                );
            }
            env.write_states(&mut states);
            env.write_goals(&mut goals);
        }
        for index in 0..num_envs {
            assert_eq!(taken[index], Some(expected[index]), "({n},{r}) env {index}");
        }
    }
}
