//! Ranked relabelling against references written here from the definitions: the batched
//! Algorithm 1 ([`RankedSelector`]) against a literal per-transition Algorithm 1 over TD errors
//! from a per-pair scalar forward, the batched TD errors ([`QAgent::td_errors`]) against that
//! scalar forward, and RND novelty on inputs seen often against unseen ones.

use std::collections::BTreeSet;

use igoal::algo::{DqnConfig, QAgent, QInput, Rnd, RndConfig};
use igoal::env::{BatchEnv, DigitFlip, DigitFlipConfig, EncodedLen, Encoding, EnvSpec, RowCodec};
use igoal::nn::{Head, Mlp};
use igoal::replay::{
    CandidateBatch, EpisodeId, GoalChoice, GoalSelector, GoalStrategy, MixIn, PairBatch, Ramp,
    RankedSelector, RelabelConfig, RelabelTiming, ReplayBuffer, ReplayConfig, ReplayWriter,
    SampledTransitions, SelectContext, StorageRelabeller,
};
use igoal::rng::{Stream, StreamKey};

use super::common::fill_randomly;

// ---------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------

/// A buffer filled by `steps` lockstep steps of `num_envs` DigitFlip(n, r) envs acting
/// uniformly at random (as the crate doc of `igoal::replay` fills one).
fn rollout(
    n: usize,
    r: u32,
    num_envs: usize,
    steps: usize,
    seed: u64,
) -> (ReplayBuffer<u8>, EnvSpec) {
    let mut env = DigitFlip::new(DigitFlipConfig::new(n, r), num_envs).unwrap();
    env.reset(seed);
    let spec = env.spec().clone();
    let mut buffer = ReplayBuffer::for_env(
        &env,
        &ReplayConfig {
            capacity: 100_000,
            ..ReplayConfig::default()
        },
    )
    .unwrap();
    let mut writer = ReplayWriter::for_env(&env);
    let mut stream = Stream::new(StreamKey::new(&[seed, 0xA11]));
    fill_randomly(&mut env, &mut buffer, &mut writer, steps, &mut stream);
    assert!(
        buffer.num_episodes() > 100,
        "{} episodes",
        buffer.num_episodes()
    );
    (buffer, spec)
}

/// An agent as the trainer builds it: one-hot rows run the sparse first layer.
fn agent(spec: &EnvSpec, hidden: Vec<usize>, lens: EncodedLen, seed: u64) -> (QAgent, DqnConfig) {
    agent_with(spec, hidden, lens, lens == spec.one_hot, seed)
}

fn agent_with(
    spec: &EnvSpec,
    hidden: Vec<usize>,
    lens: EncodedLen,
    sparse: bool,
    seed: u64,
) -> (QAgent, DqnConfig) {
    let config = DqnConfig {
        hidden,
        ..DqnConfig::default()
    };
    let input = QInput { lens, sparse };
    let agent = QAgent::new(&config, input, spec.num_actions, 64, seed).unwrap();
    (agent, config)
}

/// Draws transitions and their candidates exactly as `HindsightSampler::sample_with` does,
/// leaving `stream` where the selector would start drawing.
fn draw(
    buffer: &ReplayBuffer<u8>,
    relabel: &RelabelConfig,
    batch: usize,
    stream: &mut Stream,
) -> (SampledTransitions, CandidateBatch) {
    let mut transitions = SampledTransitions::with_capacity(batch);
    let mut candidates = CandidateBatch::with_capacity(batch);
    buffer
        .sample_transitions(stream, batch, &mut transitions)
        .unwrap();
    buffer
        .candidates(&transitions, relabel, stream, &mut candidates)
        .unwrap();
    (transitions, candidates)
}

// ---------------------------------------------------------------------------------------
// The scalar reference: one pair at a time, straight from the definitions
// ---------------------------------------------------------------------------------------

/// One (transition, candidate goal) pair, computed on its own.
#[derive(Clone, Debug)]
struct ScalarPair {
    goal: Vec<u8>,
    reward: f32,
    /// `[s_t | g]` and `[s_{t+1} | g]`.
    input: Vec<f32>,
    next_input: Vec<f32>,
    /// `|R + gamma (R == 0 ? 0 : max_a' Q(s', g, a')) - Q(s, g, a)|` of the online network.
    td: f32,
}

fn achieved(codec: &dyn RowCodec<u8>, state: &[u8]) -> Vec<u8> {
    let mut goal = vec![0u8; codec.goal_len()];
    codec.achieved_goals(state, &mut goal);
    goal
}

fn encode(codec: &dyn RowCodec<u8>, encoding: Encoding, state: &[u8], goal: &[u8]) -> Vec<f32> {
    let mut input = vec![f32::NAN; codec.encoded_len(encoding).input()];
    codec.encode(state, goal, encoding, &mut input);
    input
}

#[allow(clippy::too_many_arguments)]
fn scalar_pair(
    buffer: &ReplayBuffer<u8>,
    agent: &QAgent,
    encoding: Encoding,
    gamma: f32,
    episode: EpisodeId,
    step: u32,
    goal_step: u32,
) -> ScalarPair {
    let codec = buffer.codec();
    let state = buffer.state_row(episode, step).unwrap();
    let next = buffer.state_row(episode, step + 1).unwrap();
    let action = buffer.action(episode, step).unwrap() as usize;
    let goal = achieved(codec, buffer.state_row(episode, goal_step).unwrap());
    let mut reward = [f32::NAN];
    codec.compute_reward(&achieved(codec, next), &goal, &mut reward);
    let reward = reward[0];
    let input = encode(codec, encoding, state, &goal);
    let next_input = encode(codec, encoding, next, &goal);
    let q = agent.online.predict(&input, 1);
    let q_next = agent.online.predict(&next_input, 1);
    let best_next = q_next.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let bootstrap = if reward == 0.0 {
        0.0
    } else {
        gamma * best_next
    };
    ScalarPair {
        td: (reward + bootstrap - q[action]).abs(),
        goal,
        reward,
        input,
        next_input,
    }
}

/// The scalar pairs of transition `i`'s candidates, in step order.
fn scalar_candidates(
    buffer: &ReplayBuffer<u8>,
    agent: &QAgent,
    encoding: Encoding,
    gamma: f32,
    transitions: &SampledTransitions,
    candidates: &CandidateBatch,
    i: usize,
) -> Vec<ScalarPair> {
    let (episode, step) = (transitions.episodes()[i], transitions.steps()[i]);
    candidates
        .steps(i)
        .map(|goal_step| scalar_pair(buffer, agent, encoding, gamma, episode, step, goal_step))
        .collect()
}

/// A forward pass of a plain-head MLP in f64 from its weights (`[out, in]` row-major per
/// layer), ReLU between layers: checks `Mlp::predict`, which the scalar reference uses.
fn forward_f64(network: &Mlp, input: &[f32]) -> Vec<f64> {
    assert_eq!(network.head(), Head::Plain);
    let mut values: Vec<f64> = input.iter().map(|&x| f64::from(x)).collect();
    let sizes = network.layer_sizes();
    for layer in 0..network.layer_count() {
        let (inputs, outputs) = (sizes[layer], sizes[layer + 1]);
        let (weight, bias) = (network.weight(layer), network.bias(layer));
        assert_eq!(weight.len(), inputs * outputs);
        let mut next: Vec<f64> = (0..outputs)
            .map(|o| {
                let row = &weight[o * inputs..(o + 1) * inputs];
                f64::from(bias[o])
                    + row
                        .iter()
                        .zip(&values)
                        .map(|(&w, &x)| f64::from(w) * x)
                        .sum::<f64>()
            })
            .collect();
        if layer + 1 < network.layer_count() {
            next.iter_mut().for_each(|x| *x = x.max(0.0));
        }
        values = next;
    }
    values
}

// ---------------------------------------------------------------------------------------
// Algorithm 1, literally
// ---------------------------------------------------------------------------------------

/// A 53-bit uniform in `[0, 1)`, as the selector draws it.
fn uniform_f64(stream: &mut Stream) -> f64 {
    (stream.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Pick {
    Ranked,
    /// The index among the candidates left, in step order.
    Uniform(usize),
}

/// The draws of one relabelled transition with `m` candidates, in the module doc's order:
/// `j = below(min(k, m))`, then per pick `p` in `0..=j` one uniform `u` (ranked iff
/// `u >= mu`) and, for a uniform pick, `below(m - p)`.
fn draw_picks(stream: &mut Stream, m: usize, k: usize, mu: f64) -> Vec<Pick> {
    let j = stream.below(m.min(k) as u64) as usize;
    (0..=j)
        .map(|p| {
            if uniform_f64(stream) >= mu {
                Pick::Ranked
            } else {
                Pick::Uniform(stream.below((m - p) as u64) as usize)
            }
        })
        .collect()
}

/// What Algorithm 1 can output for one transition.
struct Outcome {
    /// With exact scalar scores: ranked = largest TD left, ties to the earlier step.
    exact: usize,
    /// Every final pick reachable when a ranked pick may take any candidate left within
    /// `tolerance` of the largest TD left, except a candidate whose goal an earlier one left
    /// has too: candidates with equal goals have the same input rows, hence bit-equal scores
    /// in the batched path as in the scalar one (checked by the caller), so both break that
    /// tie by step order exactly.
    reachable: BTreeSet<usize>,
    /// Whether some ranked pick along the way had a near tie (`reachable.len() > 1` or not).
    ambiguous: bool,
}

fn algorithm_1(tds: &[f32], classes: &[usize], picks: &[Pick], tolerance: f32) -> Outcome {
    let m = tds.len();
    let mut taken = vec![false; m];
    let mut exact = usize::MAX;
    for &pick in picks {
        exact = match pick {
            Pick::Ranked => {
                let mut best = usize::MAX;
                for c in (0..m).filter(|&c| !taken[c]) {
                    if best == usize::MAX || tds[c] > tds[best] {
                        best = c;
                    }
                }
                best
            }
            Pick::Uniform(n) => (0..m).filter(|&c| !taken[c]).nth(n).unwrap(),
        };
        taken[exact] = true;
    }
    let mut reachable = BTreeSet::new();
    let mut ambiguous = false;
    explore(
        tds,
        classes,
        picks,
        tolerance,
        &mut vec![false; m],
        &mut reachable,
        &mut ambiguous,
    );
    assert!(reachable.contains(&exact));
    Outcome {
        exact,
        reachable,
        ambiguous,
    }
}

fn explore(
    tds: &[f32],
    classes: &[usize],
    picks: &[Pick],
    tolerance: f32,
    taken: &mut Vec<bool>,
    reachable: &mut BTreeSet<usize>,
    ambiguous: &mut bool,
) {
    let m = tds.len();
    let options: Vec<usize> = match picks[0] {
        Pick::Uniform(n) => vec![(0..m).filter(|&c| !taken[c]).nth(n).unwrap()],
        Pick::Ranked => {
            let left: Vec<usize> = (0..m).filter(|&c| !taken[c]).collect();
            let best = left
                .iter()
                .map(|&c| tds[c])
                .fold(f32::NEG_INFINITY, f32::max);
            let options: Vec<usize> = left
                .iter()
                .copied()
                .filter(|&c| best - tds[c] <= tolerance)
                .filter(|&c| !left.iter().any(|&e| e < c && classes[e] == classes[c]))
                .collect();
            *ambiguous |= options.len() > 1;
            options
        }
    };
    for chosen in options {
        if picks.len() == 1 {
            reachable.insert(chosen);
            continue;
        }
        taken[chosen] = true;
        explore(
            tds,
            classes,
            &picks[1..],
            tolerance,
            taken,
            reachable,
            ambiguous,
        );
        taken[chosen] = false;
    }
}

/// Per candidate, the first candidate with an equal goal.
fn goal_classes(pairs: &[ScalarPair]) -> Vec<usize> {
    (0..pairs.len())
        .map(|c| (0..=c).find(|&e| pairs[e].goal == pairs[c].goal).unwrap())
        .collect()
}

/// Group ids of candidates: consecutive candidates with equal goals share one (they share a
/// pair row, hence a score, in the batched path).
fn goal_groups(pairs: &[ScalarPair]) -> Vec<usize> {
    let mut groups = Vec::with_capacity(pairs.len());
    for (c, pair) in pairs.iter().enumerate() {
        let group = match groups.last() {
            Some(&last) if pairs[c - 1].goal == pair.goal => last,
            Some(&last) => last + 1,
            None => 0,
        };
        groups.push(group);
    }
    groups
}

/// Scores within this of the largest left count as a tie the batched path may break
/// either way: its TD errors differ from the scalar ones by float rounding (at most 2.4e-7
/// measured, 1e-5 asserted by `batched_td_errors_equal_a_per_pair_scalar_forward`).
/// Measured with the untrained [64, 64] net, whose TD errors crowd near 1: 97.3 % (mu = 0)
/// to 99.3 % (mu = 0.7) of relabelled transitions have no near tie on their path, and the
/// batched pick equalled the exact scalar one in every near tie too.
const TIE_TOLERANCE: f32 = 1e-4;

#[derive(Debug, Default)]
struct Tally {
    relabelled: usize,
    /// Relabelled transitions whose outcome needed no near-tie (compared exactly).
    unambiguous: usize,
    /// Of the others, those where the batched pick differs from the exact reference (yet is
    /// reachable by breaking a near tie).
    tie_broken_otherwise: usize,
    trained_ranked: u64,
    scored_pairs: u64,
    /// `j = 0` transitions with `mu = 0` checked against a plain argmax.
    plain_argmax: usize,
    /// `(m, chosen index)` of every relabelled transition.
    chosen: Vec<(usize, usize)>,
}

/// Runs `batches` batches through `selector` and, on a clone of the stream, Algorithm 1 on
/// scalar TD errors; asserts they agree and returns the counts.
#[allow(clippy::too_many_arguments)]
fn compare_with_algorithm_1(
    buffer: &ReplayBuffer<u8>,
    agent: &mut QAgent,
    config: &DqnConfig,
    relabel: RelabelConfig,
    progress: f64,
    batch: usize,
    batches: usize,
    seed: u64,
) -> Tally {
    let encoding = Encoding::OneHot;
    let k = relabel.k as usize;
    let mu = relabel.mu.at(progress);
    let mut selector = RankedSelector::new(buffer, encoding, batch, relabel.k, relabel.mu).unwrap();
    let mut tally = Tally::default();
    let mut stream = Stream::new(StreamKey::new(&[seed, 0x5E1]));
    for batch_index in 0..batches {
        let (transitions, candidates) = draw(buffer, &relabel, batch, &mut stream);
        let mut reference_stream = stream.clone();
        let mut choices = vec![GoalChoice::Original; batch];
        {
            let mut context = SelectContext {
                progress,
                scorer: Some(&mut *agent),
            };
            selector
                .select(
                    buffer,
                    &transitions,
                    &candidates,
                    &mut stream,
                    &mut context,
                    &mut choices,
                )
                .unwrap();
        }
        let stats = selector.take_stats();
        let (scored_pairs, scores) = selector.last_scored();
        // Algorithm 1's draws, transition after transition, from the selector's stream.
        let picks_of: Vec<Vec<Pick>> = (0..batch)
            .map(|i| match candidates.steps(i).len() {
                0 => Vec::new(),
                m => draw_picks(&mut reference_stream, m, k, mu),
            })
            .collect();
        // The selector fills its pair batch when some pick is ranked (else it keeps the last
        // one: see `a_batch_without_ranked_picks_reports_nothing_scored`).
        let batch_scored = picks_of.iter().any(|picks| picks.contains(&Pick::Ranked));
        if batch_scored {
            assert_eq!(scored_pairs.transitions(), batch);
        }
        let mut batch_ranked = 0u64;
        let mut batch_scored_pairs = 0u64;
        let mut batch_relabelled = 0u64;
        for i in 0..batch {
            let steps = candidates.steps(i);
            let m = steps.len();
            let picks = &picks_of[i];
            if batch_scored && !picks.contains(&Pick::Ranked) {
                assert!(
                    scored_pairs.pairs(i).is_empty(),
                    "batch {batch_index} transition {i}: scored without a ranked pick"
                );
            }
            if m == 0 {
                assert_eq!(
                    choices[i],
                    GoalChoice::Original,
                    "batch {batch_index} transition {i}"
                );
                continue;
            }
            batch_relabelled += 1;
            let pairs = scalar_candidates(
                buffer,
                agent,
                encoding,
                config.gamma,
                &transitions,
                &candidates,
                i,
            );
            let tds: Vec<f32> = pairs.iter().map(|pair| pair.td).collect();
            let groups = goal_groups(&pairs);
            let classes = goal_classes(&pairs);
            let outcome = algorithm_1(&tds, &classes, picks, TIE_TOLERANCE);
            let GoalChoice::AchievedAt(chosen_step) = choices[i] else {
                panic!("batch {batch_index} transition {i}: relabelled but kept its goal");
            };
            assert!(steps.contains(&chosen_step));
            let chosen = (chosen_step - steps.start) as usize;
            let context = || {
                format!(
                    "batch {batch_index} transition {i}: mu {mu}, picks {picks:?}, TD errors \
                     {tds:?}, groups {groups:?}: batched chose {chosen}, Algorithm 1 {} \
                     (reachable with near ties: {:?})",
                    outcome.exact, outcome.reachable
                )
            };
            if outcome.ambiguous {
                assert!(outcome.reachable.contains(&chosen), "{}", context());
                tally.tie_broken_otherwise += (chosen != outcome.exact) as usize;
            } else {
                assert_eq!(chosen, outcome.exact, "{}", context());
                tally.unambiguous += 1;
            }
            if mu == 0.0 && picks.len() == 1 && !outcome.ambiguous {
                // j = 0 with every pick ranked: the plain argmax over all candidates.
                let argmax = (0..m)
                    .rev()
                    .max_by(|&a, &b| tds[a].total_cmp(&tds[b]))
                    .unwrap();
                assert_eq!(chosen, argmax, "{}", context());
                tally.plain_argmax += 1;
            }
            tally.chosen.push((m, chosen));
            batch_ranked += (*picks.last().unwrap() == Pick::Ranked) as u64;
            // The selector scores exactly the transitions with a ranked pick, one row per
            // group of equal consecutive goals; its scores are the scalar TD errors.
            if picks.contains(&Pick::Ranked) {
                let group_count = groups.last().unwrap() + 1;
                batch_scored_pairs += group_count as u64;
                let rows = scored_pairs.pairs(i);
                assert_eq!(rows.len(), group_count, "{}", context());
                for (c, pair) in pairs.iter().enumerate() {
                    let score = scores[rows.start + groups[c]];
                    // Equal goals, equal input rows: bit-equal scores.
                    let first = scores[rows.start + groups[classes[c]]];
                    assert_eq!(
                        score.to_bits(),
                        first.to_bits(),
                        "{}: candidate {c}",
                        context()
                    );
                    assert!(
                        (score - pair.td).abs() <= 1e-5 * pair.td.abs().max(1.0),
                        "{}: candidate {c} scored {score}, scalar TD {}",
                        context(),
                        pair.td
                    );
                }
            }
        }
        // Both streams consumed the same draws.
        assert_eq!(
            stream.next_u64(),
            reference_stream.next_u64(),
            "batch {batch_index}: the selector drew a different number of values"
        );
        assert_eq!(stats.picks, batch_relabelled, "batch {batch_index}");
        assert_eq!(stats.ranked, batch_ranked, "batch {batch_index}");
        assert_eq!(
            stats.scored_pairs, batch_scored_pairs,
            "batch {batch_index}"
        );
        tally.relabelled += batch_relabelled as usize;
        tally.trained_ranked += batch_ranked;
        tally.scored_pairs += batch_scored_pairs;
    }
    eprintln!(
        "mu {mu} k {k}: {} relabelled, {} without a near tie, {} near ties broken otherwise, \
         {} trained picks ranked, {} pairs scored",
        tally.relabelled,
        tally.unambiguous,
        tally.tie_broken_otherwise,
        tally.trained_ranked,
        tally.scored_pairs
    );
    tally
}

#[test]
fn batched_algorithm_1_ranks_every_pick_like_the_scalar_reference_at_mu_0() {
    let (buffer, spec) = rollout(5, 3, 16, 400, 1);
    let (mut agent, config) = agent(&spec, vec![64, 64], spec.one_hot, 7);
    let relabel = RelabelConfig {
        strategy: GoalStrategy::Future,
        k: 4,
        mu: MixIn::Constant(0.0),
        ..RelabelConfig::default()
    };
    let tally = compare_with_algorithm_1(&buffer, &mut agent, &config, relabel, 0.0, 256, 8, 2);
    assert_eq!(tally.trained_ranked, tally.relabelled as u64, "{tally:?}");
    assert_majority_exact(&tally);
    assert!(tally.plain_argmax > 200, "{tally:?}");
}

#[test]
fn batched_algorithm_1_equals_the_scalar_reference_with_mixed_picks() {
    let (buffer, spec) = rollout(5, 3, 16, 400, 3);
    let (mut agent, config) = agent(&spec, vec![64, 64], spec.one_hot, 8);
    for (mu, k, progress) in [
        (MixIn::Constant(0.5), 4, 0.0),
        (MixIn::Constant(0.3), 4, 0.0),
        (MixIn::Constant(0.5), 2, 0.0),
        // The schedule is read at the context's progress: mu = 0.7 here.
        (MixIn::Linear(Ramp::Increasing), 4, 0.7),
    ] {
        let relabel = RelabelConfig {
            strategy: GoalStrategy::Future,
            k,
            mu,
            ..RelabelConfig::default()
        };
        let tally =
            compare_with_algorithm_1(&buffer, &mut agent, &config, relabel, progress, 256, 8, 4);
        assert_majority_exact(&tally);
        // Ranked trained picks: about 1 - mu of them.
        let fraction = tally.trained_ranked as f64 / tally.relabelled as f64;
        let expected = 1.0 - mu.at(progress);
        assert!(
            (fraction - expected).abs() < 0.05,
            "mu {mu} at {progress}: ranked fraction {fraction}, {tally:?}"
        );
    }
}

/// Storage-time EHER (`relabel.when = "episode-end"`): each transition is stored with all
/// of Algorithm 1's `min(k, m)` picks, made with the network of that moment from the
/// stream in transition order; a literal Algorithm 1 over scalar TD errors, drawing the same
/// numbers, picks the same goals in the same order.
#[test]
fn episode_end_algorithm_1_stores_every_pick_the_scalar_reference_makes() {
    let (mut buffer, spec) = rollout(5, 3, 16, 400, 9);
    let (mut agent, config) = agent(&spec, vec![64, 64], spec.one_hot, 10);
    let (k, mu) = (4usize, 0.5);
    let relabel = RelabelConfig {
        strategy: GoalStrategy::Future,
        k: k as u32,
        mu: MixIn::Constant(mu),
        when: RelabelTiming::EpisodeEnd,
    };
    let next = buffer.next_episode_id().0;
    let from = EpisodeId(next - 80);
    // Chunks of 64 transitions: episodes span chunks, and the stream must not notice.
    let mut stored = StorageRelabeller::new(relabel, 1_000_000, 64, 64).unwrap();
    let mut selector =
        RankedSelector::new(&buffer, Encoding::OneHot, 64, relabel.k, relabel.mu).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[11]));
    let mut reference = stream.clone();
    {
        let mut context = SelectContext {
            progress: 0.0,
            scorer: Some(&mut agent),
        };
        stored
            .store_episodes(&mut buffer, from, &mut stream, &mut selector, &mut context)
            .unwrap();
    }
    let stats = selector.take_stats();
    let entries: Vec<_> = stored.entries().collect();
    let mut cursor = 0;
    let (mut exact, mut near_ties, mut copies) = (0usize, 0usize, 0u64);
    for id in from.0..next {
        let episode = EpisodeId(id);
        let len = buffer.episode_len(episode).unwrap();
        for t in 0..len {
            let m = (len - t) as usize;
            assert_eq!(entries[cursor], (episode, t, GoalChoice::Original));
            cursor += 1;
            // The draws of AllPicks: min(k, m) picks, each a uniform `u`, then for a
            // uniform pick its index among the candidates left.
            let picks: Vec<Pick> = (0..m.min(k))
                .map(|p| {
                    if uniform_f64(&mut reference) >= mu {
                        Pick::Ranked
                    } else {
                        Pick::Uniform(reference.below((m - p) as u64) as usize)
                    }
                })
                .collect();
            let pairs: Vec<ScalarPair> = (t + 1..=len)
                .map(|goal| {
                    scalar_pair(
                        &buffer,
                        &agent,
                        Encoding::OneHot,
                        config.gamma,
                        episode,
                        t,
                        goal,
                    )
                })
                .collect();
            let tds: Vec<f32> = pairs.iter().map(|pair| pair.td).collect();
            // Algorithm 1 exactly (ties to the earlier step), noting near ties between
            // different goals, which float rounding may break either way.
            let mut taken = vec![false; m];
            let mut expected = Vec::new();
            let mut near_tie = false;
            for &pick in &picks {
                let chosen = match pick {
                    Pick::Ranked => {
                        let left: Vec<usize> = (0..m).filter(|&c| !taken[c]).collect();
                        let best = *left
                            .iter()
                            .reduce(|a, b| if tds[*b] > tds[*a] { b } else { a })
                            .unwrap();
                        near_tie |= left.iter().any(|&c| {
                            pairs[c].goal != pairs[best].goal
                                && (tds[best] - tds[c]).abs() <= TIE_TOLERANCE
                        });
                        best
                    }
                    Pick::Uniform(n) => (0..m).filter(|&c| !taken[c]).nth(n).unwrap(),
                };
                taken[chosen] = true;
                expected.push(GoalChoice::AchievedAt(t + 1 + chosen as u32));
            }
            let got: Vec<GoalChoice> = entries[cursor..cursor + picks.len()]
                .iter()
                .map(|&(e, step, choice)| {
                    assert_eq!((e, step), (episode, t));
                    choice
                })
                .collect();
            cursor += picks.len();
            copies += picks.len() as u64;
            if near_tie {
                near_ties += 1;
                let mut distinct = got.clone();
                distinct.sort_by_key(|c| format!("{c:?}"));
                distinct.dedup();
                assert_eq!(distinct.len(), got.len(), "episode {id} step {t}: {got:?}");
            } else {
                assert_eq!(
                    got, expected,
                    "episode {id} step {t}: TD errors {tds:?}, picks {picks:?}"
                );
                exact += 1;
            }
        }
    }
    assert_eq!(cursor, entries.len(), "entries past the new episodes");
    assert_eq!(stats.picks, copies);
    assert_eq!(
        stream.next_u64(),
        reference.next_u64(),
        "the selector drew a different number of values"
    );
    assert!(
        exact > 1000 && exact as f64 >= 0.95 * (exact + near_ties) as f64,
        "{exact} exact, {near_ties} near ties"
    );
}

/// Near ties must be rare: most transitions are compared exactly.
fn assert_majority_exact(tally: &Tally) {
    assert!(tally.relabelled > 1000, "{tally:?}");
    assert!(
        tally.unambiguous as f64 >= 0.95 * tally.relabelled as f64,
        "only {} of {} relabelled transitions without a near tie",
        tally.unambiguous,
        tally.relabelled
    );
}

#[test]
fn batched_algorithm_1_at_mu_1_is_hers_uniform_distribution() {
    let (buffer, spec) = rollout(5, 3, 16, 400, 5);
    let (mut agent, config) = agent(&spec, vec![64, 64], spec.one_hot, 9);
    let relabel = RelabelConfig {
        strategy: GoalStrategy::Future,
        k: 4,
        mu: MixIn::Constant(1.0),
        ..RelabelConfig::default()
    };
    let tally = compare_with_algorithm_1(&buffer, &mut agent, &config, relabel, 0.0, 256, 100, 6);
    assert_eq!(tally.trained_ranked, 0);
    assert_eq!(tally.scored_pairs, 0);
    assert_eq!(tally.unambiguous, tally.relabelled);
    assert!(tally.relabelled >= 20_000, "{tally:?}");
    // Chi-square of the chosen index against uniform over 0..m, per m, summed over the m
    // with at least 10 expected per cell.
    let max_m = buffer.max_episode_len();
    let mut counts = vec![vec![0u64; max_m + 1]; max_m + 1];
    for &(m, chosen) in &tally.chosen {
        counts[m][chosen] += 1;
    }
    let (mut chi_square, mut dof, mut covered) = (0.0f64, 0usize, 0u64);
    for (m, row) in counts.iter().enumerate().skip(2) {
        let total: u64 = row.iter().sum();
        let expected = total as f64 / m as f64;
        if expected < 10.0 {
            continue;
        }
        covered += total;
        dof += m - 1;
        chi_square += row[..m]
            .iter()
            .map(|&count| (count as f64 - expected).powi(2) / expected)
            .sum::<f64>();
        assert!(row[m..].iter().all(|&count| count == 0));
    }
    // Measured: chi-square 337.7 over 300 degrees of freedom (+1.5 standard deviations),
    // 19 646 of the 20 456 relabelled transitions in the sizes m counted. Bound: dof +
    // 4 sqrt(2 dof), four standard deviations above the mean.
    let bound = dof as f64 + 4.0 * (2.0 * dof as f64).sqrt();
    assert!(covered as f64 > 0.95 * tally.relabelled as f64, "{covered}");
    assert!(
        chi_square < bound,
        "chi-square {chi_square} over {dof} degrees of freedom exceeds {bound}"
    );
    eprintln!(
        "mu = 1: chi-square {chi_square:.1}, dof {dof}, {covered} of {} transitions",
        tally.relabelled
    );
}

#[test]
fn a_batch_without_ranked_picks_reports_nothing_scored() {
    // `last_scored` documents "empty when no pick was ranked": a ramp from mu = 0 (every
    // pick ranked) to mu = 1 (none) on one selector.
    let (buffer, spec) = rollout(4, 2, 16, 200, 11);
    let (mut agent, _) = agent(&spec, vec![64, 64], spec.one_hot, 12);
    let relabel = RelabelConfig::default();
    let mut selector = RankedSelector::new(
        &buffer,
        Encoding::OneHot,
        64,
        4,
        MixIn::Linear(Ramp::Increasing),
    )
    .unwrap();
    let mut stream = Stream::new(StreamKey::new(&[13]));
    let mut choices = vec![GoalChoice::Original; 64];
    for (progress, expect_scored) in [(0.0, true), (1.0, false)] {
        let (transitions, candidates) = draw(&buffer, &relabel, 64, &mut stream);
        let mut context = SelectContext {
            progress,
            scorer: Some(&mut agent),
        };
        selector
            .select(
                &buffer,
                &transitions,
                &candidates,
                &mut stream,
                &mut context,
                &mut choices,
            )
            .unwrap();
        let stats = selector.take_stats();
        let (pairs, scores) = selector.last_scored();
        assert_eq!(
            stats.ranked > 0,
            expect_scored,
            "progress {progress}: {stats:?}"
        );
        assert_eq!(
            !scores.is_empty(),
            expect_scored,
            "progress {progress}: {} scored pairs reported after {stats:?}",
            pairs.len()
        );
    }
}

/// The two-phase selection a population learner uses (`prepare`, the pairs scored
/// elsewhere, `set_scores`, `select`) makes the choices, the stream draws and the pick
/// counts of one selection with a scorer of the same scores, batch after batch; a
/// selection prepared for another batch, or scores of another count, are named errors.
#[test]
fn prepared_selections_are_scored_selections() {
    let (buffer, spec) = rollout(4, 2, 16, 200, 21);
    let (mut agent, _) = agent(&spec, vec![32], spec.one_hot, 22);
    let relabel = RelabelConfig::default();
    let build = || RankedSelector::new(&buffer, Encoding::OneHot, 64, 4, MixIn::Constant(0.5));
    let (mut scored, mut prepared) = (build().unwrap(), build().unwrap());
    let mut stream_a = Stream::new(StreamKey::new(&[23]));
    let mut stream_b = stream_a.clone();
    let (mut choices_a, mut choices_b) = (
        vec![GoalChoice::Original; 64],
        vec![GoalChoice::Original; 64],
    );
    for batch in 0..3 {
        let (transitions, candidates) = draw(&buffer, &relabel, 64, &mut stream_a);
        let mut context = SelectContext {
            progress: 0.2,
            scorer: Some(&mut agent),
        };
        scored
            .select(
                &buffer,
                &transitions,
                &candidates,
                &mut stream_a,
                &mut context,
                &mut choices_a,
            )
            .unwrap();
        let (again, again_candidates) = draw(&buffer, &relabel, 64, &mut stream_b);
        let pairs = prepared
            .prepare(&buffer, &again, &again_candidates, &mut stream_b, 0.2)
            .unwrap();
        let mut scores = vec![0.0; pairs.len()];
        agent.td_errors(pairs, &mut scores).unwrap();
        assert!(!scores.is_empty(), "batch {batch}: nothing to score");
        let error = prepared.set_scores(&scores[1..]).unwrap_err().to_string();
        assert!(error.contains("score what prepare filled"), "{error}");
        prepared.set_scores(&scores).unwrap();
        let mut unscored = SelectContext::unscored();
        unscored.progress = 0.2;
        prepared
            .select(
                &buffer,
                &again,
                &again_candidates,
                &mut stream_b,
                &mut unscored,
                &mut choices_b,
            )
            .unwrap();
        assert_eq!(choices_a, choices_b, "batch {batch}: choices");
        assert_eq!(
            stream_a.next_u64(),
            stream_b.next_u64(),
            "batch {batch}: stream"
        );
        assert_eq!(scored.take_stats(), prepared.take_stats(), "batch {batch}");
    }
    // Prepared for 64 transitions, asked for a batch of another size.
    let (transitions, candidates) = draw(&buffer, &relabel, 64, &mut stream_b);
    prepared
        .prepare(&buffer, &transitions, &candidates, &mut stream_b, 0.2)
        .unwrap();
    let (small, small_candidates) = draw(&buffer, &relabel, 8, &mut stream_b);
    let error = prepared
        .select(
            &buffer,
            &small,
            &small_candidates,
            &mut stream_b,
            &mut SelectContext::unscored(),
            &mut choices_b,
        )
        .unwrap_err()
        .to_string();
    assert!(error.contains("prepared for 64"), "{error}");
}

// ---------------------------------------------------------------------------------------
// Batched TD errors
// ---------------------------------------------------------------------------------------

#[test]
fn batched_td_errors_equal_a_per_pair_scalar_forward() {
    let (buffer, spec) = rollout(5, 3, 16, 400, 21);
    for (hidden, encoding, sparse) in [
        (vec![64, 64], Encoding::OneHot, true),
        (vec![64, 64], Encoding::OneHot, false),
        (vec![32], Encoding::OneHot, true),
        (vec![32], Encoding::OneHot, false),
        (vec![], Encoding::OneHot, true),
        (vec![], Encoding::OneHot, false),
        (vec![64, 64], Encoding::Raw, false),
        // Exact for any row, only slower: the sparse layer over raw rows too.
        (vec![64, 64], Encoding::Raw, true),
    ] {
        let lens = spec.encoded_len(encoding);
        let (mut agent, config) = agent_with(&spec, hidden.clone(), lens, sparse, 22);
        let label = format!("{hidden:?} {encoding} sparse {sparse}");
        check_td_errors(&buffer, &mut agent, &config, encoding, &label);
        check_predict(&buffer, &agent, &config, encoding, &label);
    }
}

/// `DqnConfig` has no dueling switch yet, but `Mlp` has the head and `QAgent::online` is
/// public: the batched TD errors must follow the head's `Q = V + A - mean A` too.
#[test]
fn batched_td_errors_follow_a_dueling_head() {
    let (buffer, spec) = rollout(5, 3, 16, 400, 24);
    for hidden in [vec![64, 64], vec![32]] {
        for sparse in [true, false] {
            let (mut agent, config) = dueling_agent(&spec, hidden.clone(), sparse);
            check_td_errors(
                &buffer,
                &mut agent,
                &config,
                Encoding::OneHot,
                &format!("dueling {hidden:?} sparse {sparse}"),
            );
        }
    }
}

#[test]
fn batched_td_errors_follow_a_dueling_head_without_hidden_layers() {
    let (buffer, spec) = rollout(5, 3, 16, 400, 25);
    for sparse in [true, false] {
        let (mut agent, config) = dueling_agent(&spec, vec![], sparse);
        let label = format!("dueling [] sparse {sparse}");
        check_td_errors(&buffer, &mut agent, &config, Encoding::OneHot, &label);
    }
}

fn dueling_agent(spec: &EnvSpec, hidden: Vec<usize>, sparse: bool) -> (QAgent, DqnConfig) {
    let (mut agent, config) = agent_with(spec, hidden.clone(), spec.one_hot, sparse, 26);
    let mut sizes = vec![spec.one_hot.input()];
    sizes.extend(hidden);
    sizes.push(spec.num_actions);
    agent.online = Mlp::with_head(&sizes, 27, Head::Dueling).unwrap();
    agent.target = agent.online.clone();
    (agent, config)
}

/// Compares `td_errors` over a few batches' candidate pairs with the scalar reference, and
/// checks the pair batch's rows (goals, inputs, rewards, row sharing) on the way.
fn check_td_errors(
    buffer: &ReplayBuffer<u8>,
    agent: &mut QAgent,
    config: &DqnConfig,
    encoding: Encoding,
    label: &str,
) {
    let relabel = RelabelConfig {
        strategy: GoalStrategy::Future,
        k: 4,
        ..RelabelConfig::default()
    };
    let batch = 128;
    let max_pairs = batch * buffer.max_episode_len();
    agent.reserve_pair_scoring(batch, max_pairs);
    let mut pairs = PairBatch::new(buffer, encoding, batch, max_pairs).unwrap();
    let mut scores = vec![f32::NAN; max_pairs];
    let mut stream = Stream::new(StreamKey::new(&[23]));
    let (mut checked, mut shared, mut worst) = (0usize, 0usize, 0f32);
    for _ in 0..4 {
        let (transitions, candidates) = draw(buffer, &relabel, batch, &mut stream);
        buffer
            .fill_pairs(&transitions, &candidates, &mut pairs)
            .unwrap();
        let scores = &mut scores[..pairs.len()];
        agent.td_errors(&pairs, scores).unwrap();
        assert_eq!(pairs.transitions(), batch);
        assert_eq!(pairs.candidate_rows().len(), candidates.total());
        let (input_len, goal_len) = (pairs.input_len(), buffer.goal_len());
        let mut next_row = 0;
        for i in 0..batch {
            let flat = candidates.pairs(i);
            let rows = pairs.pairs(i);
            let reference = scalar_candidates(
                buffer,
                agent,
                encoding,
                config.gamma,
                &transitions,
                &candidates,
                i,
            );
            assert_eq!(flat.len(), reference.len());
            if flat.is_empty() {
                assert!(rows.is_empty());
                continue;
            }
            let candidate_rows = &pairs.candidate_rows()[flat];
            // Rows in step order, every row of the transition used, starting at its first.
            assert_eq!(candidate_rows[0] as usize, rows.start);
            assert_eq!(*candidate_rows.last().unwrap() as usize + 1, rows.end);
            for (c, window) in candidate_rows.windows(2).enumerate() {
                assert!(
                    window[1] == window[0] || window[1] == window[0] + 1,
                    "transition {i}: rows {candidate_rows:?}"
                );
                // A row is shared exactly when the goal equals the previous candidate's.
                let same_goal = reference[c].goal == reference[c + 1].goal;
                assert_eq!(
                    window[1] == window[0],
                    same_goal,
                    "transition {i} candidate {}",
                    c + 1
                );
                shared += same_goal as usize;
            }
            for (c, (&row, pair)) in candidate_rows.iter().zip(&reference).enumerate() {
                let row = row as usize;
                assert_eq!(
                    &pairs.goals()[row * goal_len..(row + 1) * goal_len],
                    pair.goal
                );
                assert_eq!(
                    &pairs.inputs()[row * input_len..(row + 1) * input_len],
                    pair.input
                );
                assert_eq!(pairs.rewards()[row], pair.reward);
                assert_eq!(pairs.terminated()[row], pair.reward == 0.0);
                let error = (scores[row] - pair.td).abs();
                worst = worst.max(error);
                assert!(
                    error <= 1e-5 * pair.td.abs().max(1.0),
                    "{label}: transition {i} candidate {c}: batched TD {}, scalar {}",
                    scores[row],
                    pair.td
                );
                checked += 1;
            }
            // One [s' | g] row per transition with pairs, g its first goal.
            let next = &pairs.next_inputs()[next_row * input_len..(next_row + 1) * input_len];
            assert_eq!(next, reference[0].next_input);
            let (episode, step) = (transitions.episodes()[i], transitions.steps()[i]);
            assert_eq!(pairs.actions()[i], buffer.action(episode, step).unwrap());
            next_row += 1;
        }
        assert_eq!(next_row, pairs.transitions_with_pairs());
    }
    assert!(
        checked > 3000 && shared > 100,
        "{label}: {checked} pairs, {shared} shared"
    );
    eprintln!(
        "{label}: {checked} candidates, {shared} sharing a row, worst |TD error - scalar| {worst:e}"
    );
}

/// The scalar reference's Q-values themselves: `Mlp::predict` against an f64 forward.
fn check_predict(
    buffer: &ReplayBuffer<u8>,
    agent: &QAgent,
    config: &DqnConfig,
    encoding: Encoding,
    label: &str,
) {
    let relabel = RelabelConfig::default();
    let mut stream = Stream::new(StreamKey::new(&[28]));
    let (transitions, candidates) = draw(buffer, &relabel, 64, &mut stream);
    for i in (0..64)
        .filter(|&i| !candidates.steps(i).is_empty())
        .take(16)
    {
        let pair = &scalar_candidates(
            buffer,
            agent,
            encoding,
            config.gamma,
            &transitions,
            &candidates,
            i,
        )[0];
        for input in [&pair.input, &pair.next_input] {
            let q = agent.online.predict(input, 1);
            for (a, b) in q.iter().zip(forward_f64(&agent.online, input)) {
                assert!(
                    (f64::from(*a) - b).abs() < 1e-5,
                    "{label}: predict {a}, f64 {b}"
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// RND novelty
// ---------------------------------------------------------------------------------------

#[test]
fn rnd_novelty_falls_on_inputs_seen_and_stays_on_unseen_ones() {
    let (buffer, spec) = rollout(5, 3, 16, 400, 31);
    let codec = buffer.codec();
    let encoding = Encoding::OneHot;
    let input_len = spec.one_hot.input();
    // Distinct (s_t, original goal) inputs from the stored episodes: the first 32 are A, the
    // next 32 are B.
    let mut seen = BTreeSet::new();
    let mut rows: Vec<Vec<f32>> = Vec::new();
    let oldest = buffer.oldest_episode().unwrap().0;
    'episodes: for id in oldest..buffer.episodes_added() {
        let episode = EpisodeId(id);
        let goal = buffer.goal_row(episode).unwrap();
        for step in 0..buffer.episode_len(episode).unwrap() {
            let state = buffer.state_row(episode, step).unwrap();
            let key = (state.to_vec(), goal.to_vec());
            if seen.insert(key) {
                rows.push(encode(codec, encoding, state, goal));
                if rows.len() == 64 {
                    break 'episodes;
                }
                // One row per episode, so the sets spread over many goals.
                continue 'episodes;
            }
        }
    }
    assert_eq!(rows.len(), 64);
    let a: Vec<f32> = rows[..32].concat();
    let b: Vec<f32> = rows[32..].concat();
    let mut rnd = Rnd::new(&RndConfig::default(), input_len, 64, 32).unwrap();
    let mean_novelty = |rnd: &mut Rnd, inputs: &[f32]| {
        let mut novelty = vec![f32::NAN; 32];
        rnd.novelty(inputs, 32, &mut novelty).unwrap();
        assert!(novelty.iter().all(|x| x.is_finite() && *x >= 0.0));
        novelty.iter().sum::<f32>() / 32.0
    };
    let a_before = mean_novelty(&mut rnd, &a);
    let b_before = mean_novelty(&mut rnd, &b);
    for _ in 0..500 {
        rnd.observe(&a, 32).unwrap();
    }
    let a_after = mean_novelty(&mut rnd, &a);
    let b_after = mean_novelty(&mut rnd, &b);
    eprintln!("RND novelty: A {a_before} -> {a_after}, B {b_before} -> {b_after}");
    // Measured (mean novelty): A 0.0151 -> 1.8e-10 (x 1.2e-8); B 0.0170 -> 0.0128 (x 0.75),
    // 7e7 times A's. The bounds keep orders of magnitude of margin.
    assert!(a_after < 1e-3 * a_before, "A {a_before} -> {a_after}");
    assert!(b_after > 1e3 * a_after, "B {b_after}, A {a_after}");
    assert!(b_after > 0.25 * b_before, "B {b_before} -> {b_after}");
}
