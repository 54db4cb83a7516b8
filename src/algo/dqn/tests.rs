//! `QAgent`'s unit tests: the Double DQN update against hand-computed targets, TD errors,
//! checkpoint state, limits.

use super::*;
use crate::env::{BatchEnv, BitFlip, BitFlipConfig};
use crate::replay::{
    EpisodeRows, GoalStrategy, HindsightSampler, ReplayBuffer, ReplayConfig, UniformSelector,
};
use crate::rng::Stream;

/// The Double DQN target of [`QAgent::update`] against values worked out by hand, on
/// linear networks (`[s0, s1, g0, g1] -> 2 Q-values`, no hidden layer) set by hand:
///
/// - online: `Q(x) = (x0, x1 + 0.5)`, target: `Q(x) = (2 x0, 1)`, gamma 0.9. At every
///   `s'` below the online network picks action 1 and the target values it at 1, while
///   the target's own max is 2 at `s' = (1, 1)`: Double DQN's target is not DQN's.
/// - three BitFlip(2) transitions: `A` ends its episode by reaching the goal
///   (terminal: no bootstrap), `B` is a middle step, `C` the last step of an episode cut
///   at its step limit (truncated: bootstrapped like `B`, not masked like `A`).
///
/// | | `s` | `a` | `s'` | `g` | r | online argmax at `s'` | target value there | target |
/// |---|---|---|---|---|---|---|---|---|
/// | A | (0, 1) | 0 | (1, 1) | (1, 1) | 0 | 1 | 1 | 0 |
/// | B | (1, 0) | 1 | (1, 1) | (0, 0) | -1 | 1 | 1 | -1 + 0.9 = -0.1 |
/// | C | (1, 1) | 0 | (0, 1) | (0, 0) | -1 | 1 | 1 | -0.1 |
///
/// With DQN's max instead, B's target would be 0.8; masking the truncation, C's would
/// be -1; bootstrapping the terminal, A's would be 0.9. The online values of the taken
/// actions are A 0, B 0.5, C 1, so the mean absolute TD error is the mean of 0, 0.6 and
/// 1.1 over the sampled rows.
#[test]
fn double_dqn_targets_by_hand() {
    let env = BitFlip::new(
        BitFlipConfig {
            n: 2,
            max_steps: Some(2),
        },
        1,
    )
    .unwrap();
    let replay = ReplayConfig {
        capacity: 16,
        ..ReplayConfig::default()
    };
    let mut buffer = ReplayBuffer::for_env(&env, &replay).unwrap();
    // Each episode four times: 12 transitions, enough for a batch (of 12) that sees all
    // three.
    for _ in 0..4 {
        buffer
            .add_episode(EpisodeRows {
                states: &[0, 1, 1, 1],
                actions: &[0],
                goal: &[1, 1],
                terminated: true,
            })
            .unwrap();
        buffer
            .add_episode(EpisodeRows {
                states: &[1, 0, 1, 1, 0, 1],
                actions: &[1, 0],
                goal: &[0, 0],
                terminated: false,
            })
            .unwrap();
    }

    let rows = 12;
    let config = DqnConfig {
        hidden: vec![],
        dueling: false,
        batch_size: rows,
        gamma: 0.9,
        encoding: Encoding::Raw,
        relabel: RelabelConfig {
            strategy: GoalStrategy::None,
            k: 0,
            ..RelabelConfig::default()
        },
        ..DqnConfig::default()
    };
    let lens = env.spec().raw;
    let mut agent = QAgent::new(
        &config,
        QInput {
            lens,
            sparse: false,
        },
        2,
        1,
        0,
    )
    .unwrap();
    // `[outputs, inputs]` row-major weights, then the bias (nn::mlp's layout).
    #[rustfmt::skip]
    agent.online.parameters_mut().copy_from_slice(&[
        1.0, 0.0, 0.0, 0.0,
        0.0, 1.0, 0.0, 0.0,
        0.0, 0.5,
    ]);
    #[rustfmt::skip]
    agent.target.parameters_mut().copy_from_slice(&[
        2.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0,
        0.0, 1.0,
    ]);

    let mut sampler = HindsightSampler::new(config.relabel, rows).unwrap();
    let mut batch = LearnerBatch::new(&buffer, Encoding::Raw, rows).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[5]));
    sampler
        .sample(&buffer, &mut stream, &mut UniformSelector, &mut batch)
        .unwrap();
    let mean_td = agent.update(&config, &batch, 0).unwrap();

    /// One transition of the table and what the batch and the update must give it.
    struct Case {
        state: [u8; 2],
        action: u32,
        next: [u8; 2],
        reward: f32,
        terminated: bool,
        target: f32,
        td: f32,
    }
    let case = |state, action, next, reward, terminated, target, td| Case {
        state,
        action,
        next,
        reward,
        terminated,
        target,
        td,
    };
    let cases = [
        case([0, 1], 0, [1, 1], 0.0, true, 0.0, 0.0),
        case([1, 0], 1, [1, 1], -1.0, false, -0.1, 0.6),
        case([1, 1], 0, [0, 1], -1.0, false, -0.1, 1.1),
    ];
    let mut seen = [0usize; 3];
    let mut td_sum = 0.0;
    for row in 0..rows {
        let state = &batch.states()[2 * row..2 * row + 2];
        let next = &batch.next_states()[2 * row..2 * row + 2];
        let index = cases
            .iter()
            .position(|case| case.state == state && case.next == next)
            .unwrap_or_else(|| panic!("row {row}: ({state:?} -> {next:?}) is no transition"));
        let case = &cases[index];
        seen[index] += 1;
        td_sum += case.td;
        assert_eq!(batch.actions()[row], case.action, "row {row}");
        assert_eq!(batch.rewards()[row], case.reward, "row {row}");
        assert_eq!(batch.terminated()[row], case.terminated, "row {row}");
        assert!(
            (agent.targets[row] - case.target).abs() < 1e-6,
            "row {row} (case {index}): target {} != {}",
            agent.targets[row],
            case.target
        );
    }
    assert!(
        seen.iter().all(|&count| count > 0),
        "seed misses a case: {seen:?}"
    );
    assert!(
        (mean_td - td_sum / rows as f32).abs() < 1e-6,
        "mean |TD| {mean_td} != {}",
        td_sum / rows as f32
    );
}

#[test]
fn epsilon_counts_cycles_episodes_or_steps() {
    let cycle = DqnConfig::default();
    let decay = |epoch: u64| cycle.epsilon(epoch);
    assert_eq!(cycle.epsilon_per, EpsilonPer::Cycle);
    // 40 episodes over 16 envs: two whole cycles, whatever the step count.
    assert_eq!(cycle.epsilon_after(40, 0, 16), decay(2));
    assert_eq!(cycle.epsilon_after(40, 9999, 16), decay(2));
    assert_eq!(cycle.epsilon_after(15, 0, 16), 1.0);
    let per_episode = DqnConfig {
        epsilon_per: EpsilonPer::Episode,
        ..DqnConfig::default()
    };
    assert_eq!(per_episode.epsilon_after(40, 0, 16), decay(40));
    let two_per_epoch = DqnConfig {
        cycles_per_epoch: 2,
        ..per_episode.clone()
    };
    assert_eq!(two_per_epoch.epsilon_after(41, 0, 16), decay(20));
    let per_step = DqnConfig {
        epsilon_per: EpsilonPer::Step,
        cycles_per_epoch: 50,
        ..DqnConfig::default()
    };
    assert_eq!(per_step.epsilon_after(0, 100, 16), decay(100));
    assert!(per_step.epsilon_after(3, 327, 16) > 0.1);
    assert_eq!(per_step.epsilon_after(3, 328, 16), 0.1);
}

#[test]
fn defaults_of_the_new_fields_are_left_out_of_written_configs() {
    let written = toml::to_string(&DqnConfig::default()).unwrap();
    assert!(!written.contains("epsilon_per"), "{written}");
    assert!(!written.contains("value_stream"), "{written}");
    assert!(!written.contains("init"), "{written}");
    let changed = DqnConfig {
        dueling: true,
        value_stream: ValueStream::Separate,
        epsilon_per: EpsilonPer::Step,
        init: Initialization::Glorot,
        ..DqnConfig::default()
    };
    let written = toml::to_string(&changed).unwrap();
    assert!(written.contains("epsilon_per = \"step\""), "{written}");
    assert!(written.contains("init = \"glorot\""), "{written}");
    assert!(written.contains("value_stream = \"separate\""), "{written}");
    assert_eq!(toml::from_str::<DqnConfig>(&written).unwrap(), changed);
    changed.validate().unwrap();
    let error = DqnConfig {
        dueling: false,
        ..changed
    }
    .validate()
    .unwrap_err()
    .to_string();
    assert!(
        error.contains("value_stream") && error.contains("dueling = true"),
        "{error}"
    );
    let error = toml::from_str::<DqnConfig>("epsilon_per = \"epoch\"")
        .unwrap_err()
        .to_string();
    assert!(error.contains("dqn.epsilon_per"), "{error}");
}

/// A Q-agent with a separate value stream trains (through `update`, with clipping and
/// Adam) without its streams ever reading each other.
#[test]
fn a_separate_value_stream_agent_keeps_its_blocks() {
    let config = DqnConfig {
        hidden: vec![8, 6],
        dueling: true,
        value_stream: ValueStream::Separate,
        batch_size: 16,
        ..DqnConfig::default()
    };
    let env = BitFlip::new(
        BitFlipConfig {
            n: 4,
            max_steps: Some(4),
        },
        1,
    )
    .unwrap();
    let lens = env.spec().encoded_len(Encoding::OneHot);
    let mut agent = QAgent::new(&config, QInput { lens, sparse: true }, 4, 1, 3).unwrap();
    assert_eq!(agent.online.layer_sizes(), &[lens.input(), 16, 12, 4]);
    assert_eq!(agent.online.value_stream(), ValueStream::Separate);
    let mut buffer = ReplayBuffer::for_env(
        &env,
        &ReplayConfig {
            capacity: 64,
            ..ReplayConfig::default()
        },
    )
    .unwrap();
    let states: Vec<u8> = [0u8, 0, 0, 0, 1, 0, 0, 0, 1, 1, 0, 0, 1, 1, 1, 0, 1, 1, 1, 1].to_vec();
    for _ in 0..8 {
        buffer
            .add_episode(EpisodeRows {
                states: &states,
                actions: &[0, 1, 2, 3],
                goal: &[1, 1, 1, 1],
                terminated: true,
            })
            .unwrap();
    }
    let mut sampler = HindsightSampler::new(config.relabel, 16).unwrap();
    let mut batch = LearnerBatch::new(&buffer, Encoding::OneHot, 16).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[1]));
    let before = agent.online.clone();
    for step in 0..200 {
        sampler
            .sample(&buffer, &mut stream, &mut UniformSelector, &mut batch)
            .unwrap();
        agent.update(&config, &batch, step).unwrap();
    }
    assert_ne!(agent.online.parameters(), before.parameters());
    // Stored [in, 16, 12, 5]: advantage units first, value units second.
    let (w1, w2) = (agent.online.weight(1), agent.online.weight(2));
    for row in 0..12 {
        let off = if row < 6 { 8..16 } else { 0..8 };
        assert!(
            w1[row * 16..][off].iter().all(|&w| w == 0.0),
            "layer 1 row {row}"
        );
    }
    for row in 0..5 {
        let off = if row == 0 { 0..6 } else { 6..12 };
        assert!(
            w2[row * 12..][off].iter().all(|&w| w == 0.0),
            "layer 2 row {row}"
        );
    }
    assert!(w1[..8].iter().any(|&w| w != 0.0));
}
