//! Checkpoint restores check what they read: a payload that passes its checksum but
//! disagrees with the config (an action past the env's, a digit past `r`, a ring whose
//! episodes do not tile it) is a named error from `restore_state`, never a panic later.
//! Each case decodes a valid payload, changes one field and encodes it again.

use igoal::checkpoint::{Decoder, Encoder};
use igoal::env::{BatchEnv, DigitFlip, DigitFlipConfig};
use igoal::replay::{ReplayBuffer, ReplayConfig, ReplayWriter};
use igoal::rng::{Stream, StreamKey};

use super::common::fill_randomly;

const N: usize = 4;
const R: u32 = 2;
const NUM_ENVS: usize = 3;

fn env() -> DigitFlip {
    let mut env = DigitFlip::new(DigitFlipConfig::new(N, R), NUM_ENVS).unwrap();
    env.reset(7);
    env
}

fn buffer(env: &DigitFlip) -> ReplayBuffer<u8> {
    let config = ReplayConfig {
        capacity: 64,
        ..ReplayConfig::default()
    };
    ReplayBuffer::for_env(env, &config).unwrap()
}

/// An env, a ring that has wrapped and a writer with episodes under way, after `steps`
/// random lockstep steps.
fn played(steps: usize) -> (DigitFlip, ReplayBuffer<u8>, ReplayWriter<u8>) {
    let mut env = env();
    let mut buffer = buffer(&env);
    let mut writer = ReplayWriter::for_env(&env);
    let mut stream = Stream::new(StreamKey::new(&[3, 0x5E57]));
    fill_randomly(&mut env, &mut buffer, &mut writer, steps, &mut stream);
    (env, buffer, writer)
}

/// The replay payload's fields, as `ReplayBuffer::save_state` writes them.
#[derive(Clone)]
struct ReplayPayload {
    positions: [u64; 4],
    states: Vec<u8>,
    actions: Vec<u32>,
    transition_slot: Vec<u32>,
    episode_start: Vec<u32>,
    episode_len: Vec<u32>,
    terminated: Vec<bool>,
    goals: Vec<u8>,
    finals: Vec<u8>,
}

impl ReplayPayload {
    fn decode(bytes: &[u8]) -> Self {
        let mut input = Decoder::new(bytes);
        input.section("replay").unwrap();
        let mut positions = [0; 4];
        for value in &mut positions {
            *value = input.u64("position").unwrap();
        }
        let payload = ReplayPayload {
            positions,
            states: input.vec("states").unwrap(),
            actions: input.vec("actions").unwrap(),
            transition_slot: input.vec("slots").unwrap(),
            episode_start: input.vec("starts").unwrap(),
            episode_len: input.vec("lengths").unwrap(),
            terminated: input.vec("terminated").unwrap(),
            goals: input.vec("goals").unwrap(),
            finals: input.vec("finals").unwrap(),
        };
        input.finish().unwrap();
        payload
    }

    fn encode(&self) -> Vec<u8> {
        let mut out = Encoder::new();
        out.section("replay");
        for value in self.positions {
            out.u64(value);
        }
        out.slice(&self.states);
        out.slice(&self.actions);
        out.slice(&self.transition_slot);
        out.slice(&self.episode_start);
        out.slice(&self.episode_len);
        out.slice(&self.terminated);
        out.slice(&self.goals);
        out.slice(&self.finals);
        out.into_bytes()
    }
}

#[test]
fn a_replay_ring_that_disagrees_with_the_config_is_a_named_error() {
    let (env, played, _) = played(200);
    let mut saved = Encoder::new();
    played.save_state(&mut saved);
    let saved = saved.into_bytes();
    let valid = ReplayPayload::decode(&saved);
    assert_eq!(valid.encode(), saved, "the test's decoder reads the format");
    let [_, stored, oldest, next] = valid.positions;
    assert!(
        oldest > 0 && stored > 0,
        "the ring has wrapped: {oldest}..{next}"
    );

    let mut restored = buffer(&env);
    restored.restore_state(&mut Decoder::new(&saved)).unwrap();
    assert_eq!(restored.len(), played.len());
    assert_eq!(restored.num_episodes(), played.num_episodes());

    // The first transition slot of the oldest episode, and that episode's slot.
    let first = valid.positions[0] as usize;
    let oldest_slot = valid.transition_slot[first] as usize;
    type Damage = fn(&mut ReplayPayload, usize, usize);
    let cases: [(&str, Damage, &str); 7] = [
        (
            "an action past the env's",
            |payload, first, _| payload.actions[first] = 9,
            "took action 9; the env has 2 actions",
        ),
        (
            "a digit past r in a state",
            |payload, first, _| payload.states[first * (N + 2)] = 7,
            "digit 7 is larger than r = 2",
        ),
        (
            "a cursor past n in a state",
            |payload, first, _| payload.states[first * (N + 2) + N] = 200,
            "cursor 200 is past the board's n = 4 digits",
        ),
        (
            "a transition slot naming another episode",
            |payload, first, slot| payload.transition_slot[first] = slot as u32 + 1,
            "names episode slot",
        ),
        (
            "an episode of no transitions",
            |payload, _, slot| payload.episode_len[slot] = 0,
            "has 0 transitions",
        ),
        (
            "an episode that starts elsewhere",
            |payload, _, slot| payload.episode_start[slot] += 1,
            "where the episode before it ends",
        ),
        (
            "a stored count the episodes do not add up to",
            |payload, _, _| payload.positions[1] -= 1,
            "transitions",
        ),
    ];
    for (what, damage, expected) in cases {
        let mut payload = valid.clone();
        damage(&mut payload, first, oldest_slot);
        let mut buffer = buffer(&env);
        let error = buffer
            .restore_state(&mut Decoder::new(&payload.encode()))
            .expect_err(what)
            .to_string();
        assert!(error.contains("the replay buffer"), "{what}: {error}");
        assert!(error.contains(expected), "{what}: {error}");
    }
}

#[test]
fn staged_episodes_and_env_boards_that_disagree_with_the_config_are_named_errors() {
    let (env, buffer, writer) = played(5);
    assert!(writer.staged_lengths().iter().any(|&len| len > 0));
    let spec = env.spec().clone();
    let mut saved = Encoder::new();
    writer.save_state(&mut saved);
    let saved = saved.into_bytes();
    let read = |bytes: &[u8]| {
        let mut input = Decoder::new(bytes);
        input.section("replay writer").unwrap();
        let states: Vec<u8> = input.vec("states").unwrap();
        let actions: Vec<u32> = input.vec("actions").unwrap();
        let goals: Vec<u8> = input.vec("goals").unwrap();
        let lengths: Vec<u32> = input.vec("lengths").unwrap();
        (states, actions, goals, lengths)
    };
    let write = |(states, actions, goals, lengths): &(Vec<u8>, Vec<u32>, Vec<u8>, Vec<u32>)| {
        let mut out = Encoder::new();
        out.section("replay writer");
        out.slice(states);
        out.slice(actions);
        out.slice(goals);
        out.slice(lengths);
        out.into_bytes()
    };
    let valid = read(&saved);
    let restore = |bytes: &[u8]| {
        let mut fresh = ReplayWriter::for_env(&env);
        fresh.restore_state(&mut Decoder::new(bytes), buffer.codec(), spec.num_actions)
    };
    restore(&saved).unwrap();
    let staged = valid.3.iter().position(|&len| len > 0).unwrap();
    let max = spec.max_steps as usize;
    let mut long = valid.clone();
    long.3[staged] = spec.max_steps;
    let mut action = valid.clone();
    action.1[staged * max] = 5;
    let mut digit = valid.clone();
    digit.0[staged * (max + 1) * (N + 2)] = 3;
    for (damaged, expected) in [
        (
            long,
            "transitions staged; an episode ends at the env's step limit",
        ),
        (action, "step 0 took action 5; the env has 2 actions"),
        (digit, "state 0: digit 3 is larger than r = 2"),
    ] {
        let error = restore(&write(&damaged)).unwrap_err().to_string();
        assert!(
            error.contains(&format!("staged episode of env {staged}")),
            "{error}"
        );
        assert!(error.contains(expected), "{error}");
    }

    // The env: its cursors and step counters.
    let mut saved = Encoder::new();
    env.save_state(&mut saved).unwrap();
    let saved = saved.into_bytes();
    let mut fresh = self::env();
    fresh.restore_state(&mut Decoder::new(&saved)).unwrap();
    let mut input = Decoder::new(&saved);
    input.section("digitflip").unwrap();
    let seed = input.u64("seed").unwrap();
    let digits: Vec<u32> = input.vec("digits").unwrap();
    let goal: Vec<u32> = input.vec("goals").unwrap();
    let anti_goal: Vec<u32> = input.vec("anti-goals").unwrap();
    let cursors: Vec<u32> = input.vec("cursors").unwrap();
    let rest = input.remaining();
    let encode = |digits: &[u32], cursors: &[u32]| {
        let mut out = Encoder::new();
        out.section("digitflip");
        out.u64(seed);
        out.slice(digits);
        out.slice(&goal);
        out.slice(&anti_goal);
        out.slice(cursors);
        let mut bytes = out.into_bytes();
        bytes.extend_from_slice(rest);
        bytes
    };
    let mut far = cursors.clone();
    far[1] = N as u32;
    let mut wide = digits.clone();
    wide[2] |= 1 << 31;
    for (bytes, expected) in [
        (
            encode(&digits, &far),
            "DigitFlip env 1's cursor is 4, past the board's n = 4",
        ),
        (
            encode(&wide, &cursors),
            "DigitFlip's digits: env 2 has bits set outside its 4 digits",
        ),
    ] {
        let mut fresh = self::env();
        let error = fresh
            .restore_state(&mut Decoder::new(&bytes))
            .unwrap_err()
            .to_string();
        assert!(error.contains(expected), "{error}");
    }
}
