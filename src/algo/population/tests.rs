//! The population learner against the faer learner, and its rounds in one call.

use super::{JaxPopulation, StagedBatches};
use crate::algo::QInput;
use crate::algo::dqn::{DqnConfig, QAgent, TargetUpdate};
use crate::env::{BatchEnv, BitFlip, BitFlipConfig, Encoding, RowCodec};
use crate::nn::ValueStream;
use crate::replay::LearnerBatch;
use crate::replay::{EpisodeRows, HindsightSampler, ReplayBuffer, ReplayConfig, UniformSelector};
use crate::rng::{Stream, StreamKey};

const MEMBERS: usize = 3;
const ROWS: usize = 32;

/// The BitFlip(6) env of [`replay`]'s episodes (four steps each).
fn bit_flip() -> BitFlip {
    let config = BitFlipConfig {
        n: 6,
        max_steps: Some(4),
    };
    BitFlip::new(config, 1).unwrap()
}

/// A BitFlip(6) replay of random episodes (four steps each), one-hot encoded.
fn replay(env: &BitFlip, seed: u64) -> ReplayBuffer<u8> {
    let replay = ReplayConfig {
        capacity: 4096,
        ..ReplayConfig::default()
    };
    let mut buffer = ReplayBuffer::for_env(env, &replay).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[seed, 1]));
    let bits = 6;
    for episode in 0..40 {
        let mut states = vec![0u8; 5 * bits];
        let mut actions = vec![0u32; 4];
        for bit in &mut states[..bits] {
            *bit = stream.below(2) as u8;
        }
        for step in 0..4 {
            let action = stream.below(bits as u64) as usize;
            actions[step] = action as u32;
            let (before, after) = states.split_at_mut((step + 1) * bits);
            after[..bits].copy_from_slice(&before[step * bits..]);
            after[action] ^= 1;
        }
        let goal: Vec<u8> = (0..bits).map(|_| stream.below(2) as u8).collect();
        buffer
            .add_episode(EpisodeRows {
                states: &states,
                actions: &actions,
                goal: &goal,
                terminated: episode % 3 == 0,
            })
            .unwrap();
    }
    buffer
}

fn close(what: &str, jax: &[f32], faer: &[f32], tolerance: f32) {
    assert_eq!(jax.len(), faer.len(), "{what}: lengths");
    let (index, difference) = jax
        .iter()
        .zip(faer)
        .map(|(a, b)| (a - b).abs())
        .enumerate()
        .fold(
            (0, 0.0f32),
            |worst, (index, d)| {
                if d > worst.1 { (index, d) } else { worst }
            },
        );
    assert!(
        difference <= tolerance,
        "{what}: entry {index} differs by {difference} (JAX {}, faer {})",
        jax[index],
        faer[index]
    );
}

/// Four updates of a population of three members, each on its own batch, with its own
/// learning rate, against the faer learner's updates of the same agents on the same
/// batches: parameters, target, Adam's moments and the TD errors to 1e-5, for the plain
/// head, the dueling head and the separate value stream (whose off-block weights must
/// stay exactly zero).
#[test]
fn one_population_update_is_each_members_faer_update() {
    let env = bit_flip();
    let venv = crate::venv::venv_path(None);
    for (dueling, value_stream) in [
        (false, ValueStream::Shared),
        (true, ValueStream::Shared),
        (true, ValueStream::Separate),
    ] {
        let configs: Vec<DqnConfig> = (0..MEMBERS)
            .map(|member| DqnConfig {
                hidden: vec![16, 8],
                dueling,
                value_stream,
                batch_size: ROWS,
                encoding: Encoding::OneHot,
                learning_rate: [5e-4, 1e-3, 2e-4][member],
                gamma: [0.9, 0.98, 0.5][member],
                max_grad_norm: [Some(10.0), Some(0.05), None][member],
                ..DqnConfig::default()
            })
            .collect();
        let lens = env.spec().encoded_len(Encoding::OneHot);
        let mut agents: Vec<QAgent> = (0..MEMBERS)
            .map(|member| {
                let input = QInput {
                    lens,
                    sparse: false,
                };
                QAgent::new(&configs[member], input, 6, 1, member as u64).unwrap()
            })
            .collect();
        let mut population = {
            let refs: Vec<&QAgent> = agents.iter().collect();
            JaxPopulation::from_agents(&refs, &configs[0], None, &venv).unwrap()
        };
        let buffers: Vec<ReplayBuffer<u8>> = (0..MEMBERS)
            .map(|member| replay(&env, member as u64))
            .collect();
        let mut samplers: Vec<HindsightSampler> = configs
            .iter()
            .map(|config| HindsightSampler::new(config.relabel, ROWS).unwrap())
            .collect();
        let mut streams: Vec<Stream> = (0..MEMBERS)
            .map(|member| Stream::new(StreamKey::new(&[member as u64, 2])))
            .collect();
        for step in 0..4u64 {
            let mut batches = Vec::new();
            for member in 0..MEMBERS {
                let mut batch =
                    LearnerBatch::new(&buffers[member], Encoding::OneHot, ROWS).unwrap();
                samplers[member]
                    .sample(
                        &buffers[member],
                        &mut streams[member],
                        &mut UniformSelector,
                        &mut batch,
                    )
                    .unwrap();
                batches.push(batch);
            }
            let faer_td: Vec<f32> = (0..MEMBERS)
                .map(|member| {
                    agents[member]
                        .update(&configs[member], &batches[member], step)
                        .unwrap()
                })
                .collect();
            let config_refs: Vec<&DqnConfig> = configs.iter().collect();
            let batch_refs: Vec<&LearnerBatch<u8>> = batches.iter().collect();
            let jax_td = population.update(&config_refs, &batch_refs).unwrap();
            let case = format!("dueling {dueling}, {value_stream} stream, step {step}");
            close(&format!("{case}: TD errors"), &jax_td, &faer_td, 1e-5);
            if step == 1 {
                population.sync_target().unwrap();
                for agent in &mut agents {
                    agent.target = agent.online.clone();
                }
            }
            for (member, agent) in agents.iter().enumerate() {
                let state = population.state(member).unwrap();
                let (first, second, steps) = agent.adam().moments();
                let what = format!("{case}, member {member}");
                close(
                    &format!("{what}: online"),
                    &state.online,
                    agent.online.parameters(),
                    1e-5,
                );
                close(
                    &format!("{what}: target"),
                    &state.target,
                    agent.target.parameters(),
                    1e-5,
                );
                close(
                    &format!("{what}: first moment"),
                    &state.first_moment,
                    first,
                    1e-5,
                );
                close(
                    &format!("{what}: second moment"),
                    &state.second_moment,
                    second,
                    1e-6,
                );
                assert_eq!(state.steps, steps, "{what}: Adam steps");
                if value_stream == ValueStream::Separate {
                    let zero_in_faer = agent.online.parameters().iter().map(|&v| v == 0.0);
                    let zero_in_jax = state.online.iter().map(|&v| v == 0.0);
                    assert!(
                        zero_in_faer
                            .zip(zero_in_jax)
                            .all(|(faer, jax)| !faer || jax),
                        "{what}: a weight off the blocks left zero"
                    );
                }
            }
        }
    }
}

/// Three rounds in one `update_many` call (a member sitting round 0 out, Polyak
/// targets, the greedy actions after) give what three masked `update_members` calls,
/// each followed by its Polyak average, and an `act` call give, up to rounding; and the
/// same rounds staged as compact rows, encoded on the device by the codec's layout, give
/// the encoded rows' bits exactly.
#[test]
fn rounds_in_one_call_are_the_rounds_one_by_one() {
    let env = bit_flip();
    let venv = crate::venv::venv_path(None);
    let configs: Vec<DqnConfig> = (0..2)
        .map(|member| DqnConfig {
            hidden: vec![16],
            batch_size: ROWS,
            target_update: TargetUpdate::Polyak,
            tau: 0.1,
            learning_rate: [5e-4, 1e-3][member],
            ..DqnConfig::default()
        })
        .collect();
    let lens = env.spec().encoded_len(Encoding::OneHot);
    let input = QInput {
        lens,
        sparse: false,
    };
    let agents: Vec<QAgent> = (0..2)
        .map(|member| QAgent::new(&configs[member], input, 6, 1, member as u64).unwrap())
        .collect();
    let refs: Vec<&QAgent> = agents.iter().collect();
    let mut one_by_one = JaxPopulation::from_agents(&refs, &configs[0], None, &venv).unwrap();
    let mut fused = JaxPopulation::from_agents(&refs, &configs[0], None, &venv).unwrap();
    let layout = env.codec().input_layout(Encoding::OneHot).unwrap();
    let mut compact = JaxPopulation::from_agents(&refs, &configs[0], Some(&layout), &venv).unwrap();
    let mut compact_staged = StagedBatches::new(2, ROWS, lens.input(), Some(&layout));
    let buffers: Vec<ReplayBuffer<u8>> = (0..2).map(|member| replay(&env, member)).collect();
    let mut sampler = HindsightSampler::new(configs[0].relabel, ROWS).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[9, 2]));
    let rounds = 3;
    let chosen = [false, true, true, true, true, true];
    let mut staged = StagedBatches::new(2, ROWS, lens.input(), None);
    staged.set_rounds(rounds);
    compact_staged.set_rounds(rounds);
    let config_refs: Vec<&DqnConfig> = configs.iter().collect();
    let mut expected_td = vec![0.0; rounds * 2];
    for round in 0..rounds {
        let mut batches = Vec::new();
        for (member, buffer) in buffers.iter().enumerate() {
            let mut batch = LearnerBatch::new(buffer, Encoding::OneHot, ROWS).unwrap();
            sampler
                .sample(buffer, &mut stream, &mut UniformSelector, &mut batch)
                .unwrap();
            staged.put(member, round, &batch).unwrap();
            compact_staged.put(member, round, &batch).unwrap();
            batches.push(batch);
        }
        let mask = [chosen[round], chosen[rounds + round]];
        let batch_refs: Vec<&LearnerBatch<u8>> = batches.iter().collect();
        let td = one_by_one
            .update_members(&config_refs, &batch_refs, Some(&mask))
            .unwrap();
        one_by_one.polyak(&[0.1, 0.1], Some(&mask)).unwrap();
        expected_td[round] = td[0];
        expected_td[rounds + round] = td[1];
    }
    let act: Vec<f32> = (0..2 * 3 * lens.input())
        .map(|i| ((i * 7) % 3) as f32 * 0.5)
        .collect();
    let (td, greedy) = fused
        .update_many(&config_refs, &staged, &chosen, Some((&act, 3)))
        .unwrap();
    // One XLA program against three: equal up to rounding (a scan compiles the round
    // apart from the loose update), so to 1e-6, with the same step counts.
    for (index, &stepped) in chosen.iter().enumerate() {
        if stepped {
            let what = format!("TD {index}");
            close(&what, &td[index..=index], &expected_td[index..=index], 1e-6);
        }
    }
    assert_eq!(greedy.unwrap(), one_by_one.act(&act, 3).unwrap());
    for member in 0..2 {
        let (a, b) = (
            fused.state(member).unwrap(),
            one_by_one.state(member).unwrap(),
        );
        close("online", &a.online, &b.online, 1e-6);
        close("target", &a.target, &b.target, 1e-6);
        close("first moment", &a.first_moment, &b.first_moment, 1e-6);
        close("second moment", &a.second_moment, &b.second_moment, 1e-6);
        assert_eq!(a.steps, b.steps);
    }
    let wrong = compact.update_many(&config_refs, &staged, &chosen, None);
    assert!(
        wrong
            .unwrap_err()
            .to_string()
            .contains("encoded rows for a population of compact"),
        "encoded rows for a compact population must be refused"
    );
    let (compact_td, compact_greedy) = compact
        .update_many(&config_refs, &compact_staged, &chosen, Some((&act, 3)))
        .unwrap();
    assert!(
        compact_td == td,
        "compact rows: TD errors {compact_td:?} against {td:?}"
    );
    assert_eq!(compact_greedy.unwrap(), fused.act(&act, 3).unwrap());
    for member in 0..2 {
        assert_eq!(compact.state(member).unwrap(), fused.state(member).unwrap());
    }
    assert_eq!(fused.state(0).unwrap().steps, 2);
    assert_eq!(fused.state(1).unwrap().steps, 3);
}

#[test]
fn members_of_different_shapes_are_refused() {
    let env = BitFlip::new(
        BitFlipConfig {
            n: 4,
            max_steps: Some(4),
        },
        1,
    )
    .unwrap();
    let lens = env.spec().encoded_len(Encoding::OneHot);
    let input = QInput {
        lens,
        sparse: false,
    };
    let small = DqnConfig {
        hidden: vec![8],
        ..DqnConfig::default()
    };
    let large = DqnConfig {
        hidden: vec![16],
        ..DqnConfig::default()
    };
    let a = QAgent::new(&small, input, 4, 1, 0).unwrap();
    let b = QAgent::new(&large, input, 4, 1, 1).unwrap();
    let venv = crate::venv::venv_path(None);
    let error = JaxPopulation::from_agents(&[&a, &b], &small, None, &venv)
        .err()
        .expect("two shapes must be refused")
        .to_string();
    assert!(
        error.contains("member 1") && error.contains("one shape"),
        "{error}"
    );
    let error = JaxPopulation::from_agents(&[], &small, None, &venv)
        .err()
        .expect("no members must be refused")
        .to_string();
    assert!(error.contains("at least one member"), "{error}");
}
