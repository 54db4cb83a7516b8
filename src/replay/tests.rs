//! Replay tests, driven by real DigitFlip rollouts that are recorded on the side and
//! compared with what the buffer gives back.

use std::collections::HashMap;

use super::*;
use crate::env::digit_flip::DigitFlipCodec;
use crate::env::{BatchEnv, DigitFlip, DigitFlipConfig, Encoding, RowCodec};
use crate::rng::{Stream, StreamKey};

/// One episode as the env produced it.
#[derive(Clone, Debug, Default)]
struct Recorded {
    /// `T + 1` state rows.
    states: Vec<u8>,
    goal: Vec<u8>,
    actions: Vec<u32>,
    /// The env's rewards, one per transition.
    rewards: Vec<f32>,
    terminated: bool,
    truncated: bool,
}

struct Run {
    env: DigitFlip,
    buffer: ReplayBuffer<u8>,
    episodes: HashMap<u64, Recorded>,
}

impl Run {
    fn recorded(&self, episode: EpisodeId) -> &Recorded {
        &self.episodes[&episode.0]
    }

    fn state_len(&self) -> usize {
        self.buffer.state_len()
    }

    fn codec(&self) -> &DigitFlipCodec {
        self.env.codec()
    }
}

/// Steps `num_envs` DigitFlip envs `steps` times with random actions, pushing every step
/// into a buffer and recording every finished episode under the id the buffer gave it.
fn run(
    config: DigitFlipConfig,
    num_envs: usize,
    steps: usize,
    replay: &ReplayConfig,
    seed: u64,
) -> Run {
    run_with(config, num_envs, steps, replay, seed, &mut |_, _| Ok(()))
}

/// [`run`], calling `after_push(buffer, first new episode)` after every step's push.
fn run_with(
    config: DigitFlipConfig,
    num_envs: usize,
    steps: usize,
    replay: &ReplayConfig,
    seed: u64,
    after_push: &mut dyn FnMut(&mut ReplayBuffer<u8>, EpisodeId) -> Result<()>,
) -> Run {
    let mut env = DigitFlip::new(config, num_envs).unwrap();
    env.reset(seed);
    let mut buffer = ReplayBuffer::for_env(&env, replay).unwrap();
    let mut writer = ReplayWriter::for_env(&env);
    let spec = env.spec().clone();
    let (state_len, goal_len) = (spec.state_len, spec.goal_len);
    let mut states = vec![0u8; num_envs * state_len];
    let mut goals = vec![0u8; num_envs * goal_len];
    let mut actions = vec![0u32; num_envs];
    let mut ongoing = vec![Recorded::default(); num_envs];
    let mut episodes = HashMap::new();
    let mut stream = Stream::new(StreamKey::new(&[seed, 99]));
    for _ in 0..steps {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        for action in &mut actions {
            *action = stream.below(2) as u32;
        }
        env.step(&actions).unwrap();
        let first_id = buffer.next_episode_id().0;
        let mut done = 0;
        for e in 0..num_envs {
            let record = &mut ongoing[e];
            if record.actions.is_empty() {
                record.goal = goals[e * goal_len..(e + 1) * goal_len].to_vec();
            }
            assert_eq!(record.goal, goals[e * goal_len..(e + 1) * goal_len]);
            record
                .states
                .extend_from_slice(&states[e * state_len..(e + 1) * state_len]);
            record.actions.push(actions[e]);
            record.rewards.push(env.rewards()[e]);
            if env.terminated()[e] || env.truncated()[e] {
                record
                    .states
                    .extend_from_slice(&env.final_states()[e * state_len..(e + 1) * state_len]);
                record.terminated = env.terminated()[e];
                record.truncated = env.truncated()[e];
                episodes.insert(first_id + done, std::mem::take(record));
                done += 1;
            }
        }
        let added = writer
            .push_env_step(&mut buffer, &env, &states, &goals, &actions)
            .unwrap();
        assert_eq!(added as u64, done);
        after_push(&mut buffer, EpisodeId(first_id)).unwrap();
    }
    Run {
        env,
        buffer,
        episodes,
    }
}

fn small_run(seed: u64) -> Run {
    run(
        DigitFlipConfig::new(4, 2),
        16,
        300,
        &ReplayConfig::default(),
        seed,
    )
}

fn row(rows: &[u8], index: usize, len: usize) -> &[u8] {
    &rows[index * len..(index + 1) * len]
}

fn achieved(codec: &DigitFlipCodec, state: &[u8]) -> Vec<u8> {
    let mut goal = vec![0u8; codec.goal_len()];
    codec.achieved_goals(state, &mut goal);
    goal
}

fn encoded(codec: &DigitFlipCodec, state: &[u8], goal: &[u8], encoding: Encoding) -> Vec<f32> {
    let mut input = vec![0.0; codec.encoded_len(encoding).input()];
    codec.encode(state, goal, encoding, &mut input);
    input
}

fn sample(
    run: &Run,
    relabel: RelabelConfig,
    batch_size: usize,
    seed: u64,
) -> (HindsightSampler, LearnerBatch<u8>) {
    let mut sampler = HindsightSampler::new(relabel, batch_size).unwrap();
    let mut batch = LearnerBatch::new(&run.buffer, Encoding::OneHot, batch_size).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[seed]));
    sampler
        .sample(&run.buffer, &mut stream, &mut UniformSelector, &mut batch)
        .unwrap();
    (sampler, batch)
}

/// Checks the rows every fill shares: `s_t`, `s_{t+1}`, the action and the encodings against
/// the recording, and reward / terminal against the chosen goal.
fn check_rows(run: &Run, transitions: &SampledTransitions, batch: &LearnerBatch<u8>) {
    let state_len = run.state_len();
    let goal_len = run.buffer.goal_len();
    let input_len = batch.input_len();
    for i in 0..transitions.len() {
        let episode = transitions.episodes()[i];
        let t = transitions.steps()[i] as usize;
        let record = run.recorded(episode);
        let s_t = row(&record.states, t, state_len);
        let s_next = row(&record.states, t + 1, state_len);
        assert_eq!(row(batch.states(), i, state_len), s_t);
        assert_eq!(row(batch.next_states(), i, state_len), s_next);
        assert_eq!(batch.actions()[i], record.actions[t]);
        let goal = row(batch.goals(), i, goal_len);
        let success = achieved(run.codec(), s_next) == goal;
        assert_eq!(batch.rewards()[i], if success { 0.0 } else { -1.0 });
        assert_eq!(batch.terminated()[i], success);
        let encoding = batch.encoding();
        let obs_goal = &batch.obs_goal()[i * input_len..(i + 1) * input_len];
        assert_eq!(obs_goal, encoded(run.codec(), s_t, goal, encoding));
        let next_obs_goal = &batch.next_obs_goal()[i * input_len..(i + 1) * input_len];
        assert_eq!(next_obs_goal, encoded(run.codec(), s_next, goal, encoding));
    }
}

// ---------------------------------------------------------------------------------------
// Rewards and terminal flags
// ---------------------------------------------------------------------------------------

#[test]
fn original_goal_rewards_equal_the_env_rewards() {
    let run = small_run(1);
    let relabel = RelabelConfig {
        strategy: GoalStrategy::None,
        k: 0,
        ..RelabelConfig::default()
    };
    let (sampler, batch) = sample(&run, relabel, 512, 2);
    let transitions = sampler.transitions();
    check_rows(&run, transitions, &batch);
    let goal_len = run.buffer.goal_len();
    for i in 0..transitions.len() {
        let record = run.recorded(transitions.episodes()[i]);
        let t = transitions.steps()[i] as usize;
        assert!(batch.kept_original_goal()[i]);
        assert_eq!(row(batch.goals(), i, goal_len), record.goal);
        assert_eq!(batch.rewards()[i], record.rewards[t], "{record:?} t = {t}");
        let last = t + 1 == record.actions.len();
        assert_eq!(batch.terminated()[i], last && record.terminated);
    }
}

#[test]
fn truncated_episodes_end_without_a_terminal_transition() {
    // Three steps are too few to solve most DigitFlip(4, 2) goals: most episodes truncate.
    let config = DigitFlipConfig {
        max_steps: Some(3),
        ..DigitFlipConfig::new(4, 2)
    };
    let run = run(config, 16, 200, &ReplayConfig::default(), 5);
    let truncated: Vec<u64> = (run.buffer.oldest_episode().unwrap().0..run.buffer.episodes_added())
        .filter(|id| run.episodes[id].truncated)
        .collect();
    assert!(
        truncated.len() > 100,
        "{} truncated episodes",
        truncated.len()
    );
    for &id in &truncated {
        assert_eq!(run.buffer.terminated(EpisodeId(id)), Some(false));
        assert_eq!(run.buffer.episode_len(EpisodeId(id)), Some(3));
    }
    let relabel = RelabelConfig {
        strategy: GoalStrategy::None,
        k: 0,
        ..RelabelConfig::default()
    };
    let (sampler, batch) = sample(&run, relabel, 2048, 6);
    let transitions = sampler.transitions();
    let mut last_of_truncated = 0;
    for i in 0..transitions.len() {
        let record = run.recorded(transitions.episodes()[i]);
        if record.truncated && transitions.steps()[i] == 2 {
            last_of_truncated += 1;
            assert!(!batch.terminated()[i]);
            assert_eq!(batch.rewards()[i], -1.0);
        }
    }
    assert!(last_of_truncated > 100);
}

// ---------------------------------------------------------------------------------------
// Relabelling strategies
// ---------------------------------------------------------------------------------------

#[test]
fn future_goals_are_achieved_later_in_the_same_episode() {
    let run = small_run(3);
    let (sampler, batch) = sample(&run, RelabelConfig::default(), 4096, 4);
    let transitions = sampler.transitions();
    check_rows(&run, transitions, &batch);
    let (state_len, goal_len) = (run.state_len(), run.buffer.goal_len());
    let mut relabelled = 0;
    for i in 0..transitions.len() {
        let record = run.recorded(transitions.episodes()[i]);
        let t = transitions.steps()[i] as usize;
        let goal = row(batch.goals(), i, goal_len);
        match sampler.choices()[i] {
            GoalChoice::Original => assert_eq!(goal, record.goal),
            GoalChoice::AchievedAt(step) => {
                relabelled += 1;
                let step = step as usize;
                assert!((t + 1..=record.actions.len()).contains(&step));
                assert_eq!(
                    achieved(run.codec(), row(&record.states, step, state_len)),
                    goal
                );
                // Reconstructed independently of the choice: some later state achieves it.
                let later = (t + 1..=record.actions.len())
                    .any(|j| achieved(run.codec(), row(&record.states, j, state_len)) == goal);
                assert!(later);
            }
        }
    }
    // k = 4: 80% relabelled.
    let fraction = relabelled as f64 / transitions.len() as f64;
    assert!((0.77..0.83).contains(&fraction), "{fraction}");
    // Relabelling makes successes common; the original goals of random play rarely are.
    let successes = batch.rewards().iter().filter(|&&r| r == 0.0).count();
    assert!(successes > transitions.len() / 10, "{successes}");
}

#[test]
fn candidate_ranges_follow_the_strategy() {
    let run = small_run(7);
    let mut transitions = SampledTransitions::with_capacity(1000);
    let mut stream = Stream::new(StreamKey::new(&[8]));
    run.buffer
        .sample_transitions(&mut stream, 1000, &mut transitions)
        .unwrap();
    for strategy in [
        GoalStrategy::Future,
        GoalStrategy::FutureExcludingFinal,
        GoalStrategy::Final,
        GoalStrategy::Episode,
        GoalStrategy::None,
    ] {
        let relabel = RelabelConfig {
            strategy,
            k: 1_000_000,
            ..RelabelConfig::default()
        };
        let mut candidates = CandidateBatch::with_capacity(1000);
        run.buffer
            .candidates(&transitions, &relabel, &mut stream, &mut candidates)
            .unwrap();
        assert_eq!(candidates.offsets()[0], 0);
        let mut total = 0;
        let mut empty = 0;
        for i in 0..transitions.len() {
            let t = transitions.steps()[i];
            let len = run.buffer.episode_len(transitions.episodes()[i]).unwrap();
            assert_eq!(len, transitions.episode_lengths()[i]);
            let steps = candidates.steps(i);
            let expected = match strategy {
                GoalStrategy::Future => t + 1..len + 1,
                // stable-baselines 2: s_{t+1} ..= s_{T-1}, none for the last transition.
                GoalStrategy::FutureExcludingFinal if t + 1 == len => 0..0,
                GoalStrategy::FutureExcludingFinal => t + 1..len,
                GoalStrategy::Final => len..len + 1,
                GoalStrategy::Episode => 1..len + 1,
                GoalStrategy::None => 0..0,
            };
            if expected.is_empty() {
                assert!(
                    steps.is_empty(),
                    "{strategy}: {steps:?} at step {t} of {len}"
                );
            } else if steps.is_empty() {
                // Not chosen for relabelling (probability 1 / (k + 1)).
                empty += 1;
            } else {
                assert_eq!(steps, expected, "{strategy}");
            }
            assert_eq!(candidates.pairs(i).len(), steps.len());
            total += steps.len();
            assert_eq!(candidates.offsets()[i + 1], total);
        }
        assert_eq!(candidates.total(), total);
        match strategy {
            GoalStrategy::None => assert_eq!(total, 0),
            _ => assert!(empty <= 2, "{strategy}: {empty}"),
        }
    }
}

/// A selector that checks the candidate-pair encoding a scoring selector would run its
/// forward over, then picks each transition's last candidate.
struct LastCandidate {
    pairs: LearnerBatch<u8>,
    calls: usize,
    pairs_seen: usize,
}

impl GoalSelector<u8> for LastCandidate {
    fn select(
        &mut self,
        buffer: &ReplayBuffer<u8>,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        _stream: &mut Stream,
        _context: &mut SelectContext<'_, u8>,
        choices: &mut [GoalChoice],
    ) -> Result<()> {
        buffer.fill_candidate_pairs(transitions, candidates, &mut self.pairs)?;
        assert_eq!(self.pairs.len(), candidates.total());
        let codec = buffer.codec();
        let (state_len, goal_len) = (buffer.state_len(), buffer.goal_len());
        let input_len = self.pairs.input_len();
        for (i, choice) in choices.iter_mut().enumerate() {
            let episode = transitions.episodes()[i];
            let t = transitions.steps()[i];
            for (pair, step) in candidates.pairs(i).zip(candidates.steps(i)) {
                let mut goal = vec![0u8; goal_len];
                codec.achieved_goals(buffer.state_row(episode, step).unwrap(), &mut goal);
                assert_eq!(row(self.pairs.goals(), pair, goal_len), goal);
                let state = buffer.state_row(episode, t).unwrap();
                assert_eq!(row(self.pairs.states(), pair, state_len), state);
                let mut input = vec![0.0; input_len];
                codec.encode(state, &goal, self.pairs.encoding(), &mut input);
                assert_eq!(
                    &self.pairs.obs_goal()[pair * input_len..(pair + 1) * input_len],
                    input
                );
                // The last candidate of `future` is the final state, which always
                // achieves itself; its pair's reward is 0 only if s_{t+1} achieves it.
                let next = buffer.state_row(episode, t + 1).unwrap();
                let success = next[..goal_len] == goal[..];
                assert_eq!(self.pairs.rewards()[pair], if success { 0.0 } else { -1.0 });
            }
            let steps = candidates.steps(i);
            if !steps.is_empty() {
                *choice = GoalChoice::AchievedAt(steps.end - 1);
            }
        }
        self.calls += 1;
        self.pairs_seen += candidates.total();
        Ok(())
    }
}

#[test]
fn a_custom_selector_sees_every_candidate_and_its_choice_is_used() {
    let run = small_run(11);
    let batch_size = 64;
    let max_len = run.buffer.max_episode_len();
    let mut selector = LastCandidate {
        pairs: LearnerBatch::new(&run.buffer, Encoding::OneHot, batch_size * max_len).unwrap(),
        calls: 0,
        pairs_seen: 0,
    };
    let mut sampler = HindsightSampler::new(RelabelConfig::default(), batch_size).unwrap();
    let mut batch = LearnerBatch::new(&run.buffer, Encoding::Raw, batch_size).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[12]));
    for _ in 0..20 {
        sampler
            .sample(&run.buffer, &mut stream, &mut selector, &mut batch)
            .unwrap();
        let transitions = sampler.transitions();
        check_rows(&run, transitions, &batch);
        for i in 0..batch_size {
            let episode = transitions.episodes()[i];
            let len = run.buffer.episode_len(episode).unwrap();
            let record = run.recorded(episode);
            let goal = row(batch.goals(), i, run.buffer.goal_len());
            if sampler.candidates().steps(i).is_empty() {
                assert_eq!(sampler.choices()[i], GoalChoice::Original);
                assert_eq!(goal, record.goal);
            } else {
                // The last `future` candidate is the final state's achieved goal.
                assert_eq!(sampler.choices()[i], GoalChoice::AchievedAt(len));
                let final_state = row(&record.states, len as usize, run.state_len());
                assert_eq!(goal, achieved(run.codec(), final_state));
                if transitions.steps()[i] + 1 == len {
                    assert_eq!(batch.rewards()[i], 0.0);
                    assert!(batch.terminated()[i]);
                }
            }
        }
    }
    assert_eq!(selector.calls, 20);
    assert!(selector.pairs_seen > 20 * batch_size / 2);
}

#[test]
fn a_choice_outside_the_candidates_is_an_error() {
    struct Past;
    impl GoalSelector<u8> for Past {
        fn select(
            &mut self,
            _buffer: &ReplayBuffer<u8>,
            transitions: &SampledTransitions,
            _candidates: &CandidateBatch,
            _stream: &mut Stream,
            _context: &mut SelectContext<'_, u8>,
            choices: &mut [GoalChoice],
        ) -> Result<()> {
            // Step t + 1 is not a `final` candidate unless t = T - 1: some choice must fail.
            for (choice, &t) in choices.iter_mut().zip(transitions.steps()) {
                *choice = GoalChoice::AchievedAt(t + 1);
            }
            Ok(())
        }
    }
    let run = small_run(13);
    let relabel = RelabelConfig {
        strategy: GoalStrategy::Final,
        k: 4,
        ..RelabelConfig::default()
    };
    let mut sampler = HindsightSampler::new(relabel, 64).unwrap();
    let mut batch = LearnerBatch::new(&run.buffer, Encoding::OneHot, 64).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[14]));
    let error = sampler
        .sample(&run.buffer, &mut stream, &mut Past, &mut batch)
        .unwrap_err();
    assert!(
        error.to_string().contains("outside its candidate steps"),
        "{error}"
    );
}

#[test]
fn bit_flip_rows_relabel_too() {
    use crate::env::{BitFlip, BitFlipConfig};
    let num_envs = 64;
    let mut env = BitFlip::new(BitFlipConfig::new(8), num_envs).unwrap();
    env.reset(51);
    let mut buffer = ReplayBuffer::for_env(&env, &ReplayConfig::default()).unwrap();
    let mut writer = ReplayWriter::for_env(&env);
    let mut states = vec![0u8; num_envs * 8];
    let mut goals = vec![0u8; num_envs * 8];
    let mut actions = vec![0u32; num_envs];
    let mut stream = Stream::new(StreamKey::new(&[52]));
    for _ in 0..100 {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        actions.iter_mut().for_each(|a| *a = stream.below(8) as u32);
        env.step(&actions).unwrap();
        writer
            .push_env_step(&mut buffer, &env, &states, &goals, &actions)
            .unwrap();
    }
    let relabel = RelabelConfig {
        strategy: GoalStrategy::Episode,
        k: 4,
        ..RelabelConfig::default()
    };
    let mut sampler = HindsightSampler::new(relabel, 512).unwrap();
    let mut batch = LearnerBatch::new(&buffer, Encoding::Raw, 512).unwrap();
    sampler
        .sample(&buffer, &mut stream, &mut UniformSelector, &mut batch)
        .unwrap();
    let transitions = sampler.transitions();
    for i in 0..transitions.len() {
        let (episode, t) = (transitions.episodes()[i], transitions.steps()[i]);
        let goal = row(batch.goals(), i, 8);
        let next = buffer.state_row(episode, t + 1).unwrap();
        assert_eq!(row(batch.next_states(), i, 8), next);
        assert_eq!(batch.rewards()[i], if next == goal { 0.0 } else { -1.0 });
        match sampler.choices()[i] {
            GoalChoice::Original => assert_eq!(goal, buffer.goal_row(episode).unwrap()),
            GoalChoice::AchievedAt(step) => {
                assert!((1..=transitions.episode_lengths()[i]).contains(&step));
                assert_eq!(goal, buffer.state_row(episode, step).unwrap());
            }
        }
        // Raw encoding: `[bits | goal bits]` as floats.
        let input = &batch.obs_goal()[i * 16..(i + 1) * 16];
        let state = buffer.state_row(episode, t).unwrap();
        let expected: Vec<f32> = state.iter().chain(goal).map(|&b| b as f32).collect();
        assert_eq!(input, expected);
    }
}

// ---------------------------------------------------------------------------------------
// Ring eviction
// ---------------------------------------------------------------------------------------

/// A tiny codec-compatible buffer over DigitFlip(2, 3) rows (state `[v0, v1, p]`).
fn tiny_buffer(capacity: usize, max_episodes: Option<usize>) -> ReplayBuffer<u8> {
    let env = DigitFlip::new(DigitFlipConfig::new(2, 3), 1).unwrap();
    let config = ReplayConfig {
        capacity,
        max_episodes,
        ..ReplayConfig::default()
    };
    ReplayBuffer::new(&config, env.codec().clone(), 2, 4).unwrap()
}

/// An episode of `len` transitions whose rows all carry `tag` in digit 0 and the step in
/// digit 1 (mod 4), so that a misplaced row is visible.
fn tagged_episode(len: usize, tag: u8) -> (Vec<u8>, Vec<u32>, Vec<u8>) {
    let states = (0..=len)
        .flat_map(|step| [tag, (step % 4) as u8, 0, 1])
        .collect();
    let actions = (0..len).map(|step| (step % 2) as u32).collect();
    (states, actions, vec![tag, 3])
}

fn add_tagged(buffer: &mut ReplayBuffer<u8>, len: usize, tag: u8) -> EpisodeId {
    let (states, actions, goal) = tagged_episode(len, tag);
    buffer
        .add_episode(EpisodeRows {
            states: &states,
            actions: &actions,
            goal: &goal,
            terminated: false,
        })
        .unwrap()
}

#[test]
fn eviction_drops_whole_oldest_episodes_and_wraps() {
    let mut buffer = tiny_buffer(10, None);
    let a = add_tagged(&mut buffer, 4, 0);
    let b = add_tagged(&mut buffer, 4, 1);
    assert_eq!((buffer.len(), buffer.num_episodes()), (8, 2));
    // 8 + 4 > 10: the oldest goes, the new one wraps over slots 8, 9, 0, 1.
    let c = add_tagged(&mut buffer, 4, 2);
    assert!(!buffer.contains(a) && buffer.contains(b) && buffer.contains(c));
    assert_eq!((buffer.len(), buffer.num_episodes()), (8, 2));
    for step in 0..=4u32 {
        let row = buffer.state_row(c, step).unwrap();
        assert_eq!(row, [2, (step % 4) as u8, 0, 1]);
        assert_eq!(
            buffer.state_row(b, step).unwrap(),
            [1, (step % 4) as u8, 0, 1]
        );
    }
    assert_eq!(buffer.action(c, 3), Some(1));
    assert_eq!(buffer.goal_row(c), Some(&[2u8, 3][..]));
    assert_eq!(buffer.state_row(a, 0), None);
    // One transition fits beside b and c without evicting.
    let d = add_tagged(&mut buffer, 1, 3);
    assert_eq!((buffer.len(), buffer.num_episodes()), (9, 3));
    // Four more evict only b: 9 - 4 + 4 = 9 <= 10.
    let e = add_tagged(&mut buffer, 4, 4);
    assert!(!buffer.contains(b) && buffer.contains(c) && buffer.contains(d));
    assert_eq!((buffer.len(), buffer.num_episodes()), (9, 3));
    assert_eq!(buffer.oldest_episode(), Some(c));
    assert_eq!(buffer.next_episode_id(), EpisodeId(e.0 + 1));
    // Sampling sees exactly the live transitions, uniformly.
    let mut transitions = SampledTransitions::with_capacity(9);
    let mut stream = Stream::new(StreamKey::new(&[1]));
    let mut counts: HashMap<(u64, u32), usize> = HashMap::new();
    for _ in 0..1000 {
        buffer
            .sample_transitions(&mut stream, 9, &mut transitions)
            .unwrap();
        for (&episode, &step) in transitions.episodes().iter().zip(transitions.steps()) {
            assert!(buffer.contains(episode));
            *counts.entry((episode.0, step)).or_default() += 1;
        }
    }
    assert_eq!(counts.len(), 9);
    for (&key, &count) in &counts {
        assert!((850..1150).contains(&count), "{key:?}: {count}");
    }
}

#[test]
fn the_episode_slot_limit_evicts_too() {
    let mut buffer = tiny_buffer(100, Some(3));
    let ids: Vec<EpisodeId> = (0..5).map(|tag| add_tagged(&mut buffer, 2, tag)).collect();
    assert_eq!((buffer.len(), buffer.num_episodes()), (6, 3));
    assert_eq!(buffer.oldest_episode(), Some(ids[2]));
    for (tag, &id) in ids.iter().enumerate().skip(2) {
        assert_eq!(buffer.state_row(id, 2).unwrap(), [tag as u8, 2, 0, 1]);
    }
}

#[test]
fn a_long_run_keeps_only_the_most_recent_whole_episodes() {
    let replay = ReplayConfig {
        capacity: 500,
        max_episodes: None,
        ..ReplayConfig::default()
    };
    let run = run(DigitFlipConfig::new(4, 2), 16, 400, &replay, 21);
    let buffer = &run.buffer;
    let oldest = buffer.oldest_episode().unwrap().0;
    let added = buffer.episodes_added();
    assert!(oldest > 100, "the ring wrapped many times");
    let live: usize = (oldest..added)
        .map(|id| run.episodes[&id].actions.len())
        .sum();
    assert_eq!(live, buffer.len());
    assert_eq!(buffer.num_episodes() as u64, added - oldest);
    // Evicted only when needed: with the newest evicted episode kept, the episodes added
    // since would not have fitted.
    let newest_evicted = run.episodes[&(oldest - 1)].actions.len();
    assert!(live + newest_evicted > 500);
    for id in oldest..added {
        let record = &run.episodes[&id];
        let state_len = run.state_len();
        for step in 0..=record.actions.len() {
            assert_eq!(
                buffer.state_row(EpisodeId(id), step as u32).unwrap(),
                row(&record.states, step, state_len)
            );
        }
    }
    for id in 0..oldest {
        assert!(!buffer.contains(EpisodeId(id)));
    }
    let (sampler, batch) = sample(&run, RelabelConfig::default(), 400, 22);
    assert!(
        sampler
            .transitions()
            .episodes()
            .iter()
            .all(|&id| id.0 >= oldest && buffer.contains(id))
    );
    check_rows(&run, sampler.transitions(), &batch);
}

// ---------------------------------------------------------------------------------------
// Determinism
// ---------------------------------------------------------------------------------------

#[test]
fn the_same_seeds_give_identical_batches() {
    let batches = |collect_seed: u64, sample_seed: u64| {
        let run = small_run(collect_seed);
        let (sampler, batch) = sample(&run, RelabelConfig::default(), 256, sample_seed);
        (
            sampler.transitions().episodes().to_vec(),
            sampler.transitions().steps().to_vec(),
            sampler.choices().to_vec(),
            batch.obs_goal().to_vec(),
            batch.next_obs_goal().to_vec(),
            batch.rewards().to_vec(),
        )
    };
    let first = batches(31, 32);
    assert_eq!(first, batches(31, 32));
    let other = batches(31, 33);
    assert_ne!(first.1, other.1);
    assert_ne!(first.3, other.3);
}

// ---------------------------------------------------------------------------------------
// Configuration errors
// ---------------------------------------------------------------------------------------

#[test]
fn bad_configurations_are_clear_errors() {
    let env = DigitFlip::new(DigitFlipConfig::new(4, 2), 4).unwrap();
    let codec = env.codec().clone();
    let message = |config: ReplayConfig| {
        ReplayBuffer::<u8>::new(&config, codec.clone(), 2, 16)
            .err()
            .map(|error| error.to_string())
            .unwrap_or_default()
    };
    assert!(
        message(ReplayConfig {
            capacity: 0,
            max_episodes: None,
            ..ReplayConfig::default()
        })
        .contains("capacity")
    );
    assert!(
        message(ReplayConfig {
            capacity: 10,
            max_episodes: None,
            ..ReplayConfig::default()
        })
        .contains("at least 16")
    );
    assert!(
        message(ReplayConfig {
            capacity: 100,
            max_episodes: Some(0),
            ..ReplayConfig::default()
        })
        .contains("max_episodes")
    );
    let zero_k = RelabelConfig {
        strategy: GoalStrategy::Future,
        k: 0,
        ..RelabelConfig::default()
    };
    let error = HindsightSampler::new(zero_k, 64).unwrap_err().to_string();
    assert!(error.contains("k = 0"), "{error}");
    assert!(HindsightSampler::new(RelabelConfig::default(), 0).is_err());
    assert!("futur".parse::<GoalStrategy>().is_err());
    assert_eq!(
        "episode".parse::<GoalStrategy>().unwrap(),
        GoalStrategy::Episode
    );

    let run = small_run(41);
    let stored = run.buffer.len();
    let mut sampler = HindsightSampler::new(RelabelConfig::default(), stored + 1).unwrap();
    let mut batch = LearnerBatch::new(&run.buffer, Encoding::OneHot, stored + 1).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[1]));
    let error = sampler
        .sample(&run.buffer, &mut stream, &mut UniformSelector, &mut batch)
        .unwrap_err()
        .to_string();
    assert!(error.contains("larger than the"), "{error}");

    let mut sampler = HindsightSampler::new(RelabelConfig::default(), 64).unwrap();
    let mut small = LearnerBatch::new(&run.buffer, Encoding::OneHot, 32).unwrap();
    let error = sampler
        .sample(&run.buffer, &mut stream, &mut UniformSelector, &mut small)
        .unwrap_err()
        .to_string();
    assert!(error.contains("capacity 32"), "{error}");
    assert!(LearnerBatch::new(&run.buffer, Encoding::OneHot, 0).is_err());

    let mut buffer = tiny_buffer(10, None);
    let (states, _, goal) = tagged_episode(2, 0);
    let add = |buffer: &mut ReplayBuffer<u8>, states: &[u8], actions: &[u32]| {
        buffer
            .add_episode(EpisodeRows {
                states,
                actions,
                goal: &goal,
                terminated: false,
            })
            .unwrap_err()
            .to_string()
    };
    assert!(add(&mut buffer, &states, &[0, 2]).contains("2 actions"));
    assert!(add(&mut buffer, &states, &[0]).contains("expected"));
    assert!(add(&mut buffer, &[], &[]).contains("0 transitions"));
    assert!(buffer.is_empty());

    let mut writer = ReplayWriter::<u8>::new(4, 4, 2, 4);
    let error = writer
        .push_step(
            &mut buffer,
            &[0; 16],
            &[0; 8],
            &[0; 3],
            StepOutcome {
                terminated: &[false; 4],
                truncated: &[false; 4],
                final_states: &[0; 16],
            },
        )
        .unwrap_err()
        .to_string();
    assert!(error.contains("actions"), "{error}");
    let error = writer
        .push_step(
            &mut buffer,
            &[0; 16],
            &[0; 8],
            &[0, 1, 2, 0],
            StepOutcome {
                terminated: &[true; 4],
                truncated: &[false; 4],
                final_states: &[0; 16],
            },
        )
        .unwrap_err()
        .to_string();
    assert!(error.contains("env 2: action 2"), "{error}");
    assert_eq!(writer.staged_lengths(), [0; 4]);
    assert!(buffer.is_empty());
}

#[test]
fn a_writer_refuses_episodes_past_its_step_limit() {
    let mut buffer = tiny_buffer(10, None);
    let mut writer = ReplayWriter::<u8>::new(1, 4, 2, 2);
    let outcome = StepOutcome {
        terminated: &[false],
        truncated: &[false],
        final_states: &[0; 4],
    };
    for _ in 0..2 {
        writer
            .push_step(&mut buffer, &[0; 4], &[0; 2], &[0], outcome)
            .unwrap();
    }
    assert_eq!(writer.staged_lengths(), [2]);
    let error = writer
        .push_step(&mut buffer, &[0; 4], &[0; 2], &[0], outcome)
        .unwrap_err()
        .to_string();
    assert!(error.contains("without ending"), "{error}");
}

// ---------------------------------------------------------------------------------------
// Memory: a full paper-sized buffer for DigitFlip(9, 4)
// ---------------------------------------------------------------------------------------

fn resident_kib(field: &str) -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    status
        .lines()
        .find_map(|line| line.strip_prefix(field))
        .and_then(|rest| rest.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap()
}

/// Run alone: `cargo test --release memory_of_a_full -- --ignored --nocapture`.
#[test]
#[ignore]
fn memory_of_a_full_digit_flip_9_4_buffer() {
    let before = resident_kib("VmRSS:");
    let num_envs = 1024;
    let mut env = DigitFlip::new(DigitFlipConfig::new(9, 4), num_envs).unwrap();
    env.reset(1);
    let mut buffer = ReplayBuffer::for_env(&env, &ReplayConfig::default()).unwrap();
    let mut writer = ReplayWriter::for_env(&env);
    let spec = env.spec().clone();
    let mut states = vec![0u8; num_envs * spec.state_len];
    let mut goals = vec![0u8; num_envs * spec.goal_len];
    let mut actions = vec![0u32; num_envs];
    let mut stream = Stream::new(StreamKey::new(&[1]));
    let mut steps = 0;
    while buffer.episodes_added() == 0 || buffer.oldest_episode() == Some(EpisodeId(0)) {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        actions.iter_mut().for_each(|a| *a = stream.below(2) as u32);
        env.step(&actions).unwrap();
        writer
            .push_env_step(&mut buffer, &env, &states, &goals, &actions)
            .unwrap();
        steps += 1;
    }
    let after = resident_kib("VmRSS:");
    let peak = resident_kib("VmHWM:");
    println!(
        "DigitFlip(9, 4) state row {} bytes; {} lockstep steps x {num_envs} envs; \
         stored {} transitions in {} episodes (capacity {}); columns {:.1} MiB; \
         VmRSS before {:.1} MiB, after {:.1} MiB, peak {:.1} MiB",
        spec.state_len,
        steps,
        buffer.len(),
        buffer.num_episodes(),
        buffer.capacity(),
        buffer.column_bytes() as f64 / (1 << 20) as f64,
        before as f64 / 1024.0,
        after as f64 / 1024.0,
        peak as f64 / 1024.0,
    );
    assert!(buffer.len() > buffer.capacity() - spec.max_steps as usize);
    assert!(after < 150 * 1024, "VmRSS {after} KiB");

    // The worst case touches every episode slot too: a ring full of one-step episodes.
    env.write_states(&mut states);
    env.write_goals(&mut goals);
    let state_len = spec.state_len;
    for index in 0..buffer.capacity() {
        let env_index = index % num_envs;
        let state = &states[env_index * state_len..(env_index + 1) * state_len];
        let two_rows: Vec<u8> = state.iter().chain(state).copied().collect();
        buffer
            .add_episode(EpisodeRows {
                states: &two_rows,
                actions: &[0],
                goal: &goals[env_index * spec.goal_len..(env_index + 1) * spec.goal_len],
                terminated: false,
            })
            .unwrap();
    }
    let worst = resident_kib("VmRSS:");
    println!(
        "after refilling with {} one-step episodes (every slot touched): VmRSS {:.1} MiB",
        buffer.num_episodes(),
        worst as f64 / 1024.0
    );
    assert_eq!(buffer.num_episodes(), buffer.capacity());
    assert!(worst < 150 * 1024, "VmRSS {worst} KiB");
}

// ---------------------------------------------------------------------------------------
// Storage-time relabelling and the terminal rule
// ---------------------------------------------------------------------------------------

/// A run whose episodes are stored with HER's copies by a [`StorageRelabeller`] of
/// `capacity` copies, choosing from `stream`.
fn storing_run(capacity: usize, relabel: RelabelConfig, seed: u64) -> (Run, StorageRelabeller) {
    let mut stored = StorageRelabeller::new(relabel, capacity, 64, 256).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[seed, 0x5708]));
    let run = run_with(
        DigitFlipConfig::new(4, 2),
        16,
        300,
        &ReplayConfig::default(),
        seed,
        &mut |buffer, from| {
            stored.store_episodes(
                buffer,
                from,
                &mut stream,
                &mut UniformSelector,
                &mut SelectContext::unscored(),
            )
        },
    );
    (run, stored)
}

#[test]
fn episode_end_relabelling_stores_each_transition_then_k_uniform_candidates() {
    let relabel = RelabelConfig {
        k: 3,
        when: RelabelTiming::EpisodeEnd,
        ..RelabelConfig::default()
    };
    let (run, stored) = storing_run(1_000_000, relabel, 4);
    // Replay the choices from the same stream, transition after transition: k independent
    // uniform candidates among s_{t+1} ..= s_T (with replacement, as stable-baselines 2).
    let mut reference = Stream::new(StreamKey::new(&[4, 0x5708]));
    let mut entries = stored.entries();
    let mut counts = [0usize; 2];
    let mut ids: Vec<u64> = run.episodes.keys().copied().collect();
    ids.sort();
    for id in ids {
        let len = run.episodes[&id].actions.len() as u32;
        for t in 0..len {
            assert_eq!(
                entries.next(),
                Some((EpisodeId(id), t, GoalChoice::Original))
            );
            counts[0] += 1;
            for _ in 0..3 {
                let goal = t + 1 + reference.below((len - t) as u64) as u32;
                let entry = entries.next();
                assert_eq!(
                    entry,
                    Some((EpisodeId(id), t, GoalChoice::AchievedAt(goal)))
                );
                counts[1] += 1;
            }
        }
    }
    assert_eq!(entries.next(), None);
    assert_eq!(stored.len(), counts[0] + counts[1]);
    assert_eq!(counts[0], run.buffer.len());
    assert_eq!(counts[1], 3 * counts[0]);
}

#[test]
fn stored_copies_fill_the_rows_sampling_time_relabelling_gives_for_the_same_goal() {
    let relabel = RelabelConfig {
        when: RelabelTiming::EpisodeEnd,
        ..RelabelConfig::default()
    };
    let (run, mut stored) = storing_run(1_000_000, relabel, 5);
    let mut batch = LearnerBatch::new(&run.buffer, Encoding::OneHot, 256).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[6]));
    let mut relabelled = 0;
    for _ in 0..8 {
        stored.sample(&run.buffer, &mut stream, &mut batch).unwrap();
        let (transitions, choices) = (stored.transitions(), stored.choices());
        // s_t, s_{t+1}, action, reward, terminal and encodings against the recording.
        check_rows(&run, transitions, &batch);
        let goal_len = run.buffer.goal_len();
        for (i, &choice) in choices.iter().enumerate() {
            let record = run.recorded(transitions.episodes()[i]);
            let goal = match choice {
                GoalChoice::Original => record.goal.clone(),
                GoalChoice::AchievedAt(step) => {
                    relabelled += 1;
                    let state = row(&record.states, step as usize, run.state_len());
                    achieved(run.codec(), state)
                }
            };
            assert_eq!(row(batch.goals(), i, goal_len), goal);
            assert_eq!(
                batch.kept_original_goal()[i],
                choice == GoalChoice::Original
            );
        }
        // The same transitions and goals through sampling time's fill: the same rows.
        let mut direct = LearnerBatch::new(&run.buffer, Encoding::OneHot, 256).unwrap();
        run.buffer
            .fill_batch(transitions, choices, &mut direct)
            .unwrap();
        assert_eq!(direct.obs_goal(), batch.obs_goal());
        assert_eq!(direct.next_obs_goal(), batch.next_obs_goal());
        assert_eq!(direct.rewards(), batch.rewards());
        assert_eq!(direct.terminated(), batch.terminated());
    }
    // k = 4 copies per transition (every transition has a future candidate): 0.8 of them.
    let fraction = relabelled as f64 / (8 * 256) as f64;
    assert!((fraction - 0.8).abs() < 0.04, "{fraction}");
}

#[test]
fn a_full_ring_of_copies_evicts_whole_oldest_episodes_from_ring_and_buffer() {
    let relabel = RelabelConfig {
        when: RelabelTiming::EpisodeEnd,
        ..RelabelConfig::default()
    };
    // (4, 2): episodes of at most 16 transitions, 16 envs: 1280 copies per step at most.
    let (run, stored) = storing_run(3000, relabel, 7);
    assert!(run.buffer.episodes_added() > 200);
    assert!(
        stored.len() <= 3000 && stored.len() > 3000 - 1280,
        "{}",
        stored.len()
    );
    let entries: Vec<_> = stored.entries().collect();
    // Whole episodes, in order, exactly the buffer's, each transition's copies together.
    let oldest = run.buffer.oldest_episode().unwrap();
    assert_eq!(entries[0].0, oldest);
    assert_eq!(entries[0].1, 0);
    for pair in entries.windows(2) {
        let ((a, t, _), (b, u, choice)) = (pair[0], pair[1]);
        assert!(b == a && u >= t || b.0 == a.0 + 1 && u == 0, "{:?}", pair);
        assert!(u == t || choice == GoalChoice::Original, "{:?}", pair);
    }
    assert_eq!(
        entries.last().unwrap().0.0 + 1,
        run.buffer.next_episode_id().0
    );
    let originals = entries
        .iter()
        .filter(|e| e.2 == GoalChoice::Original)
        .count();
    assert_eq!(originals, run.buffer.len());
}

#[test]
fn a_ring_too_small_for_one_steps_episodes_names_the_capacity_to_use() {
    let relabel = RelabelConfig {
        when: RelabelTiming::EpisodeEnd,
        ..RelabelConfig::default()
    };
    let mut env = DigitFlip::new(DigitFlipConfig::new(4, 2), 16).unwrap();
    env.reset(1);
    let mut buffer = ReplayBuffer::for_env(&env, &ReplayConfig::default()).unwrap();
    let mut writer = ReplayWriter::for_env(&env);
    let mut stored = StorageRelabeller::new(relabel, 100, 64, 32).unwrap();
    let spec = env.spec().clone();
    let (mut states, mut goals) = (
        vec![0u8; 16 * spec.state_len],
        vec![0u8; 16 * spec.goal_len],
    );
    let actions = vec![0u32; 16];
    let mut stream = Stream::new(StreamKey::new(&[1]));
    let mut error = None;
    for _ in 0..40 {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        env.step(&actions).unwrap();
        let from = buffer.next_episode_id();
        writer
            .push_env_step(&mut buffer, &env, &states, &goals, &actions)
            .unwrap();
        let stored_now = stored.store_episodes(
            &mut buffer,
            from,
            &mut stream,
            &mut UniformSelector,
            &mut SelectContext::unscored(),
        );
        if let Err(e) = stored_now {
            error = Some(e.to_string());
            break;
        }
    }
    let error = error.expect("100 copies cannot hold 16 episodes of 16 transitions x 5");
    assert!(error.contains("use a buffer_size of at least"), "{error}");
}

#[test]
fn the_stable_baselines_terminal_rule_ends_original_episodes_and_never_copies() {
    let replay = ReplayConfig {
        terminal: TerminalRule::StableBaselines,
        ..ReplayConfig::default()
    };
    let run = run(DigitFlipConfig::new(4, 2), 16, 300, &replay, 8);
    let mut sampler = HindsightSampler::new(RelabelConfig::default(), 1024).unwrap();
    let mut batch = LearnerBatch::new(&run.buffer, Encoding::OneHot, 1024).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[9]));
    sampler
        .sample(&run.buffer, &mut stream, &mut UniformSelector, &mut batch)
        .unwrap();
    let transitions = sampler.transitions();
    let (mut last_original, mut relabelled_success) = (0, 0);
    for i in 0..transitions.len() {
        let record = run.recorded(transitions.episodes()[i]);
        let last = transitions.steps()[i] as usize + 1 == record.actions.len();
        let original = batch.kept_original_goal()[i];
        // Rewards do not change with the rule.
        let goal = row(batch.goals(), i, run.buffer.goal_len());
        let next = row(
            &record.states,
            transitions.steps()[i] as usize + 1,
            run.state_len(),
        );
        let success = achieved(run.codec(), next) == goal;
        assert_eq!(batch.rewards()[i], if success { 0.0 } else { -1.0 });
        assert_eq!(batch.terminated()[i], original && last, "row {i}");
        last_original += (original && last) as usize;
        relabelled_success += (!original && success) as usize;
    }
    assert!(
        last_original > 5 && relabelled_success > 50,
        "{last_original} {relabelled_success}"
    );
}
