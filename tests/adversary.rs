//! Adversary semantics: what the competent adversary does, when adversaries may not move,
//! and what a policy adversary sees.

use std::sync::{Arc, Mutex};

use igoal::env::digit_flip::ScriptedOptimal;
use igoal::env::{
    AdversaryKind, AdversaryPolicy, AntiGoal, BatchEnv, DigitFlip, DigitFlipConfig, MirroredBatch,
};

fn config(
    n: usize,
    r: u32,
    adversary: AdversaryKind,
    anti_goal: AntiGoal,
    max_steps: Option<u32>,
) -> DigitFlipConfig {
    DigitFlipConfig {
        n,
        r,
        max_steps,
        adversary,
        anti_goal,
    }
}

fn anti_goal_of(goal: &[u8], r: u32, kind: AntiGoal) -> Vec<u8> {
    let values = r + 1;
    goal.iter()
        .map(|&g| match kind {
            AntiGoal::Farthest => ((g as u32 + 1) % values) as u8,
            AntiGoal::Halfway => ((g as u32 + values.div_ceil(2)) % values) as u8,
        })
        .collect()
}

#[test]
fn competent_adversary_drives_the_digits_to_the_anti_goal() {
    for anti in [AntiGoal::Farthest, AntiGoal::Halfway] {
        let (n, r, envs) = (5usize, 3u32, 64usize);
        let max = 10 * n as u32 * (r + 1);
        let mut env = DigitFlip::new(
            config(n, r, AdversaryKind::Competent, anti, Some(max)),
            envs,
        )
        .unwrap();
        env.reset(21);
        let mut goals = vec![0u8; envs * n];
        env.write_goals(&mut goals);
        let anti_goals: Vec<Vec<u8>> = goals
            .chunks_exact(n)
            .map(|g| anti_goal_of(g, r, anti))
            .collect();
        // The agent only moves; after enough steps every digit sits on the anti-goal.
        let mut checked = 0;
        for _ in 0..max {
            env.step(&vec![1; envs]).unwrap();
            for index in 0..envs {
                if env.truncated()[index] {
                    let final_row = &env.final_states()[index * (n + 2)..index * (n + 2) + n];
                    assert_eq!(
                        final_row,
                        anti_goals[index].as_slice(),
                        "{anti:?} env {index}"
                    );
                    checked += 1;
                }
            }
        }
        assert!(
            checked > envs / 2,
            "{anti:?}: only {checked} truncated episodes checked"
        );
    }
}

#[test]
fn no_adversary_move_after_the_agents_winning_step() {
    for kind in [AdversaryKind::Competent, AdversaryKind::Random] {
        let mut env = DigitFlip::new(config(4, 2, kind, AntiGoal::Farthest, None), 1).unwrap();
        // One flip from the goal, adversary on the same digit: a move by it would undo the win.
        env.load_state(0, &[1, 2, 0, 1, 3, 3], &[1, 2, 0, 2])
            .unwrap();
        env.step(&[0]).unwrap();
        assert!(
            env.terminated()[0],
            "{kind}: the winning flip must terminate"
        );
        assert_eq!(env.rewards()[0], 0.0);
        assert_eq!(
            &env.final_states()[..6],
            &[1, 2, 0, 2, 3, 3],
            "{kind}: adversary moved after the win"
        );
    }
}

#[test]
fn adversary_moves_after_a_non_winning_step() {
    let mut env = DigitFlip::new(
        config(4, 2, AdversaryKind::Competent, AntiGoal::Farthest, None),
        1,
    )
    .unwrap();
    // Agent moves; competent adversary at digit 2 (value 0, anti-goal 1) flips it.
    env.load_state(0, &[0, 0, 0, 0, 0, 2], &[1, 1, 0, 1])
        .unwrap();
    env.step(&[1]).unwrap();
    let mut state = [0u8; 6];
    env.write_states(&mut state);
    assert_eq!(state, [0, 0, 1, 0, 1, 2]);
    // Digit 2 is on the anti-goal now: the adversary moves on.
    env.step(&[1]).unwrap();
    env.write_states(&mut state);
    assert_eq!(state, [0, 0, 1, 0, 2, 3]);
}

/// (mirrored states, mirrored goals, active) of one step.
type Seen = (Vec<u8>, Vec<u8>, Vec<bool>);

/// Records the mirrored batches it is shown and acts like the scripted optimal policy.
struct Recorder {
    inner: ScriptedOptimal,
    seen: Arc<Mutex<Vec<Seen>>>,
}

impl AdversaryPolicy<u8> for Recorder {
    fn act(&mut self, batch: &MirroredBatch<'_, u8>, actions: &mut [u32]) -> igoal::Result<()> {
        self.seen.lock().unwrap().push((
            batch.states.to_vec(),
            batch.goals.to_vec(),
            batch.active.to_vec(),
        ));
        self.inner.act(batch, actions)
    }
}

#[test]
fn scripted_policy_on_mirrored_observations_is_the_competent_adversary() {
    // Acting optimally toward the mirrored goal from the mirrored state is exactly the
    // competent (farthest) adversary, so the two envs must agree step for step.
    let (n, r, envs) = (6usize, 4u32, 2500usize);
    let mut competent = DigitFlip::new(
        config(n, r, AdversaryKind::Competent, AntiGoal::Farthest, None),
        envs,
    )
    .unwrap();
    let mut policy = DigitFlip::new(
        config(n, r, AdversaryKind::Policy, AntiGoal::Farthest, None),
        envs,
    )
    .unwrap();
    let seen = Arc::new(Mutex::new(Vec::new()));
    policy
        .set_adversary_policy(Box::new(Recorder {
            inner: ScriptedOptimal {
                n,
                state_len: n + 2,
            },
            seen: seen.clone(),
        }))
        .unwrap();
    competent.reset(8);
    policy.reset(8);
    let (mut a, mut b) = (vec![0u8; envs * (n + 2)], vec![0u8; envs * (n + 2)]);
    let mut goals = vec![0u8; envs * n];
    for step in 0..120 {
        let actions = crate::common::random_actions(envs, 2, 8, step);
        policy.write_states(&mut a);
        policy.write_goals(&mut goals);
        policy.step(&actions).unwrap();
        competent.step(&actions).unwrap();
        // What the policy saw: cursors swapped, anti-goal as goal, inactive after a win.
        let (states, anti, active) = seen.lock().unwrap().pop().unwrap();
        for index in 0..envs {
            let before = &a[index * (n + 2)..(index + 1) * (n + 2)];
            let mirrored = &states[index * (n + 2)..(index + 1) * (n + 2)];
            let agent_cursor_after = if actions[index] == 0 {
                before[n]
            } else {
                ((before[n] as usize + 1) % n) as u8
            };
            assert_eq!(
                mirrored[n],
                before[n + 1],
                "adversary cursor in the agent's slot"
            );
            assert_eq!(
                mirrored[n + 1],
                agent_cursor_after,
                "agent cursor in the adversary's slot"
            );
            let goal = &goals[index * n..(index + 1) * n];
            assert_eq!(
                &anti[index * n..(index + 1) * n],
                anti_goal_of(goal, r, AntiGoal::Farthest).as_slice()
            );
            // Inactive exactly where the agent's own move won; the adversary's move may
            // also complete the goal (the reward is a function of the state after the step).
            if !active[index] {
                assert!(policy.terminated()[index]);
            }
        }
        assert_eq!(policy.rewards(), competent.rewards(), "step {step}");
        assert_eq!(policy.terminated(), competent.terminated());
        competent.write_states(&mut a);
        policy.write_states(&mut b);
        assert_eq!(a, b, "step {step}: states differ");
    }
}

#[test]
fn random_adversary_flips_about_half_the_time() {
    let (n, envs) = (9usize, 4096usize);
    let mut env = DigitFlip::new(
        config(n, 4, AdversaryKind::Random, AntiGoal::Farthest, None),
        envs,
    )
    .unwrap();
    env.reset(3);
    let (mut before, mut after) = (vec![0u8; envs * (n + 2)], vec![0u8; envs * (n + 2)]);
    let (mut moves, mut total) = (0usize, 0usize);
    for _ in 0..20 {
        env.write_states(&mut before);
        // The agent only moves, so any digit change is the adversary's flip.
        env.step(&vec![1; envs]).unwrap();
        env.write_states(&mut after);
        for index in 0..envs {
            if env.terminated()[index] || env.truncated()[index] {
                continue;
            }
            let (b, a) = (
                &before[index * (n + 2)..(index + 1) * (n + 2)],
                &after[index * (n + 2)..(index + 1) * (n + 2)],
            );
            moves += (a[n + 1] != b[n + 1]) as usize;
            total += 1;
        }
    }
    let fraction = moves as f64 / total as f64;
    assert!(
        (fraction - 0.5).abs() < 0.02,
        "random adversary moved in {fraction} of steps"
    );
}
