//! `igoal ceiling`: the exact DP against hand-worked boards, an independent count without an
//! adversary, and Monte Carlo of igoal's own env stepped with the DP's policy and with the
//! greedy solver; the full-state DP against snapshot and pool adversaries against an
//! independent DP and the env; CLEVR-Play's Monte Carlo against a direct rollout.

use std::path::{Path, PathBuf};

use igoal::algo::AlgoName;
use igoal::algo::policy::{LoadedAdversary, PolicyMeta, save_policy};
use igoal::ceiling::{self, Ceiling, Estimate, ExactPolicy, Limits, Method, MethodChoice, Request};
use igoal::env::digit_flip::optimal_steps;
use igoal::env::{
    Adversary, AdversaryKind, AntiGoal, BatchEnv, DigitFlip, DigitFlipConfig, Encoding,
};
use igoal::nn::Mlp;

use super::common::{Threads, run_on};

/// z of a two-sided 99.9% interval: the tests' seeds are fixed, so this is the chance a
/// correct DP would have failed when the seed was chosen, not a flake rate.
const Z999: f64 = 3.290_526_731_491_926;

fn request(env: &str, adversary: Adversary, limits: Limits) -> Request {
    Request {
        limits,
        ..Request::new(&env.parse().unwrap(), adversary)
    }
}

fn exact(env: &str, adversary: Adversary, steps: &[u32]) -> Vec<Ceiling> {
    let ceilings =
        ceiling::ceilings(&request(env, adversary, Limits::Steps(steps.to_vec()))).unwrap();
    assert!(ceilings.iter().all(|c| c.method == Method::Exact));
    ceilings
}

fn config(n: usize, r: u32, adversary: AdversaryKind, max_steps: u32) -> DigitFlipConfig {
    DigitFlipConfig {
        max_steps: Some(max_steps),
        adversary,
        ..DigitFlipConfig::new(n, r)
    }
}

fn assert_inside(value: f64, estimate: &Estimate, what: &str) {
    let [low, high] = estimate.wilson(Z999);
    assert!(
        (low..=high).contains(&value),
        "{what}: exact {value:.5} outside the env's 99.9% interval {low:.5}-{high:.5} \
         ({} of {})",
        estimate.successes,
        estimate.episodes
    );
}

#[test]
fn one_digit_of_three_values_by_hand() {
    // DigitFlip(1,2), one step: d = g - v is 1 or 2, each with probability 1/2. d = 1: FLIP
    // wins. d = 2: FLIP leaves d = 1; the random adversary then flips (and completes the
    // goal) with probability 1/2; the competent one flips toward its anti-goal d = 2 and
    // passes through the goal, so it always completes it.
    for (adversary, optimum) in [
        (Adversary::None, 0.5),
        (Adversary::Random, 0.75),
        (Adversary::Competent, 1.0),
    ] {
        let ceiling = &exact("digitflip:1,2", adversary.clone(), &[1])[0];
        assert_eq!(ceiling.optimum, Some(optimum), "{adversary}");
        assert_eq!(ceiling.greedy, optimum, "{adversary}: greedy flips too");
        assert_eq!(ceiling.optimum_mean_length, Some(1.0));
    }
    // Two steps without an adversary: d = 2 takes two flips, so everything succeeds, in
    // 1.5 steps on average.
    let none = &exact("digitflip:1,2", Adversary::None, &[2])[0];
    assert_eq!(none.optimum, Some(1.0));
    assert_eq!(none.optimum_mean_length, Some(1.5));
}

#[test]
fn without_an_adversary_the_optimum_is_the_share_of_starts_within_the_limit() {
    // Independent count: enumerate every (d, p) with v = 0, g = d (the reset makes d
    // uniform over nonzero vectors whatever v) and count the starts the env's analytic
    // `optimal_steps` puts within the limit.
    for (n, r) in [(3usize, 2u32), (4, 3), (5, 3)] {
        let values = r + 1;
        let mut starts = Vec::new();
        for code in 1..values.pow(n as u32) {
            let goal: Vec<u8> = (0..n)
                .map(|i| (code / values.pow(i as u32) % values) as u8)
                .collect();
            for cursor in 0..n {
                starts.push(optimal_steps(r, &vec![0; n], cursor, &goal));
            }
        }
        let limits: Vec<u32> = (1..=DigitFlipConfig::default_max_steps(n, r) + 2).collect();
        let ceilings = exact(&format!("digitflip:{n},{r}"), Adversary::None, &limits);
        for (ceiling, &limit) in ceilings.iter().zip(&limits) {
            let within: Vec<u32> = starts.iter().copied().filter(|&s| s <= limit).collect();
            let share = within.len() as f64 / starts.len() as f64;
            let optimum = ceiling.optimum.unwrap();
            assert!(
                (optimum - share).abs() < 1e-12,
                "({n},{r}) K={limit}: {optimum} vs {share}"
            );
            assert!(
                (ceiling.greedy - share).abs() < 1e-12,
                "greedy is optimal alone"
            );
            if !within.is_empty() {
                let mean = within.iter().sum::<u32>() as f64 / within.len() as f64;
                let length = ceiling.optimum_mean_length.unwrap();
                assert!(
                    (length - mean).abs() < 1e-9,
                    "({n},{r}) K={limit}: {length} vs {mean}"
                );
            }
        }
        // The default limit leaves room for every start.
        assert_eq!(ceilings[limits.len() - 3].optimum, Some(1.0));
    }
}

#[test]
fn the_optimum_bounds_the_greedy_solver_and_grows_with_the_limit() {
    for adversary in [Adversary::Random, Adversary::Competent] {
        let limits: Vec<u32> = (1..=60).collect();
        let ceilings = exact("digitflip:4,2", adversary.clone(), &limits);
        let mut last = 0.0;
        for ceiling in &ceilings {
            let optimum = ceiling.optimum.unwrap();
            assert!(optimum + 1e-12 >= ceiling.greedy, "{adversary} {ceiling:?}");
            assert!(
                optimum + 1e-12 >= last,
                "{adversary}: not monotone at {ceiling:?}"
            );
            assert!((0.0..=1.0 + 1e-12).contains(&optimum));
            last = optimum;
        }
    }
}

#[test]
fn the_exact_optimum_is_what_its_policy_reaches_in_the_env() {
    // The DP's own policy, stepped in igoal's DigitFlip batch (reset distribution, random
    // adversary draws, success and truncation all the env's).
    for (n, r) in [(3usize, 2u32), (5, 3)] {
        let default = DigitFlipConfig::default_max_steps(n, r);
        for adversary in [
            AdversaryKind::None,
            AdversaryKind::Random,
            AdversaryKind::Competent,
        ] {
            for max_steps in [default, default.div_ceil(2), 2 * default] {
                let config = config(n, r, adversary, max_steps);
                let policy = ExactPolicy::new(&config).unwrap();
                let estimate = ceiling::monte_carlo(&config, max_steps, 20_000, 7, |s, g, t, a| {
                    policy.act_rows(s, g, t, a)
                })
                .unwrap();
                let what = format!("({n},{r}) {adversary} K={max_steps}");
                assert_inside(policy.optimum, &estimate, &what);
                assert!(policy.optimum + 1e-12 >= policy.greedy, "{what}");
            }
        }
    }
}

#[test]
fn the_greedy_solvers_exact_value_is_what_the_env_measures() {
    // The docs' "0.624 against a random adversary" on (5,3) at the default limit 25 was the
    // greedy solver measured on 20000 test episodes.
    let exact = &exact("digitflip:5,3", Adversary::Random, &[25])[0];
    let random = config(5, 3, AdversaryKind::Random, 25);
    let estimate = ceiling::greedy_monte_carlo(&random, 25, 100_000, 11).unwrap();
    assert_inside(exact.greedy, &estimate, "greedy (5,3) random K=25");
    assert!(
        (exact.greedy - 0.624).abs() < 0.01,
        "the measured 0.624 is the greedy value: {}",
        exact.greedy
    );
    assert!(exact.optimum.unwrap() > exact.greedy + 0.01, "{exact:?}");
    // Against the competent adversary and at a longer limit too.
    for (adversary, max_steps) in [(AdversaryKind::Competent, 25), (AdversaryKind::Random, 50)] {
        let ceiling = &exact_for(adversary, max_steps);
        let config = config(5, 3, adversary, max_steps);
        let estimate = ceiling::greedy_monte_carlo(&config, max_steps, 50_000, 12).unwrap();
        assert_inside(
            ceiling.greedy,
            &estimate,
            &format!("greedy {adversary} K={max_steps}"),
        );
        let length = ceiling.greedy_mean_length.unwrap();
        let measured = estimate.mean_length().unwrap();
        assert!(
            (length - measured).abs() < 0.5,
            "{adversary}: {length} vs {measured}"
        );
    }
}

fn exact_for(adversary: AdversaryKind, max_steps: u32) -> Ceiling {
    let adversary = Adversary::from(adversary);
    exact("digitflip:5,3", adversary, &[max_steps]).remove(0)
}

#[test]
fn the_monte_carlo_fallback_says_so_and_brackets_the_exact_value() {
    let mut forced = request(
        "digitflip:5,3",
        Adversary::Random,
        Limits::Multipliers(vec![1.0, 1.5]),
    );
    forced.method = MethodChoice::MonteCarlo;
    forced.episodes = 30_000;
    let estimates = ceiling::ceilings(&forced).unwrap();
    let exact = exact("digitflip:5,3", Adversary::Random, &[25, 38]);
    for (estimate, exact) in estimates.iter().zip(&exact) {
        assert_eq!(estimate.method, Method::MonteCarlo);
        assert_eq!(estimate.optimum, None, "Monte Carlo gives no optimum");
        assert_eq!(estimate.max_steps, exact.max_steps);
        assert_inside(
            exact.greedy,
            estimate.estimate.as_ref().unwrap(),
            "forced MC",
        );
        let [low, high] = estimate.greedy_ci95.unwrap();
        assert!(low < estimate.greedy && estimate.greedy < high);
    }
    // Above the bound, auto falls back by itself: 5^12 * 12 states.
    let mut big = request("digitflip:12,4", Adversary::Random, Limits::Default);
    big.episodes = 2_000;
    let ceilings = ceiling::ceilings(&big).unwrap();
    assert_eq!(ceilings[0].method, Method::MonteCarlo);
    assert_eq!(ceilings[0].states, 5u64.pow(12) * 12);
    assert!(ceilings[0].states > ceiling::MAX_EXACT_STATES);
    // (9,4), the paper's hard board, is within it.
    let hard = 5u64.pow(9) * 9;
    assert!(hard <= ceiling::MAX_EXACT_STATES);
}

#[test]
fn ceilings_do_not_depend_on_the_thread_count() {
    // (7,3) against the random adversary: 4^7 * 7 = 114,688 states, several chunks.
    let solve = || exact("digitflip:7,3", Adversary::Random, &[20, 40]);
    let one = run_on(Threads::Rayon(1), solve);
    let three = run_on(Threads::Rayon(3), solve);
    for (a, b) in one.iter().zip(&three) {
        assert_eq!(a.optimum.unwrap().to_bits(), b.optimum.unwrap().to_bits());
        assert_eq!(a.greedy.to_bits(), b.greedy.to_bits());
        assert_eq!(
            a.optimum_mean_length.unwrap().to_bits(),
            b.optimum_mean_length.unwrap().to_bits()
        );
    }
}

#[test]
fn halfway_anti_goal_is_its_own_adversary() {
    // With anti-goal halfway on r = 3 the competent adversary aims at d = 2, not d = 3: the
    // two give different ceilings, and the DP's policy for each matches the env.
    let mut halfway = request("digitflip:4,3", Adversary::Competent, Limits::Default);
    halfway.anti_goal = AntiGoal::Halfway;
    let halfway = ceiling::ceilings(&halfway).unwrap().remove(0);
    let farthest = exact("digitflip:4,3", Adversary::Competent, &[halfway.max_steps]).remove(0);
    assert_eq!(halfway.anti_goal.as_deref(), Some("halfway"));
    assert_ne!(halfway.optimum, farthest.optimum);
    let config = DigitFlipConfig {
        anti_goal: AntiGoal::Halfway,
        ..config(4, 3, AdversaryKind::Competent, halfway.max_steps)
    };
    let policy = ExactPolicy::new(&config).unwrap();
    assert_eq!(Some(policy.optimum), halfway.optimum);
    let estimate = ceiling::monte_carlo(&config, halfway.max_steps, 20_000, 3, |s, g, t, a| {
        policy.act_rows(s, g, t, a)
    })
    .unwrap();
    assert_inside(policy.optimum, &estimate, "halfway");
}

#[test]
fn bad_ceiling_requests_are_named_errors() {
    let cases: Vec<(Request, &[&str])> = vec![
        (
            request("clevr-play:language", Adversary::Random, Limits::Default),
            &["clevr-play:language"],
        ),
        (
            request("bitflip:8", Adversary::None, Limits::Default),
            &["bitflip:8", "DigitFlip (digitflip:N,R"],
        ),
        (
            request("digitflip:0,3", Adversary::None, Limits::Default),
            &["n = 0"],
        ),
        (
            request(
                "digitflip:5,3",
                Adversary::Snapshot("no-such-agent.safetensors".into()),
                Limits::Default,
            ),
            &["no-such-agent.safetensors"],
        ),
        (
            request(
                "digitflip:5,3",
                Adversary::Pool("no-such-pool".into()),
                Limits::Default,
            ),
            &["no-such-pool"],
        ),
        (
            request("digitflip:5,3", Adversary::Policy, Limits::Default),
            &["policy", "cannot be evaluated"],
        ),
        (
            request(
                "digitflip:5,3",
                Adversary::Random,
                Limits::Steps(vec![25, 0]),
            ),
            &["step limit of 0", ">= 1"],
        ),
        (
            request(
                "digitflip:5,3",
                Adversary::Random,
                Limits::Multipliers(vec![0.0]),
            ),
            &["multiplier", "not a positive number"],
        ),
        (
            request(
                "digitflip:5,3",
                Adversary::Random,
                Limits::Multipliers(vec![f64::NAN]),
            ),
            &["multiplier"],
        ),
        (
            request("digitflip:5,3", Adversary::Random, Limits::Steps(vec![])),
            &["no step limit"],
        ),
        (
            Request {
                method: MethodChoice::Exact,
                ..request("digitflip:12,4", Adversary::Random, Limits::Default)
            },
            &["above the exact bound", "monte-carlo"],
        ),
        (
            Request {
                method: MethodChoice::MonteCarlo,
                ..Request::new(&"digitflip:5,3".parse().unwrap(), ceiling::Opponent::Worst)
            },
            &["worst case", "asked for by Monte Carlo", "--method exact"],
        ),
        (
            Request::new(&"digitflip:12,4".parse().unwrap(), ceiling::Opponent::Worst),
            &["worst case", "above the bound"],
        ),
        (
            Request {
                method: MethodChoice::MonteCarlo,
                episodes: 0,
                ..request("digitflip:5,3", Adversary::Random, Limits::Default)
            },
            &["0 Monte Carlo episodes"],
        ),
    ];
    for (request, words) in cases {
        let error = match ceiling::ceilings(&request) {
            Ok(_) => panic!("{request:?} was accepted"),
            Err(error) => error.to_string(),
        };
        for word in words {
            assert!(
                error.contains(word),
                "{request:?}: `{error}` lacks `{word}`"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------
// Snapshot and pool adversaries: the full-state DP
// ---------------------------------------------------------------------------------------

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-ceiling-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn save(path: &Path, env: &str, network: &Mlp) -> PathBuf {
    let meta = PolicyMeta {
        env_id: env.into(),
        adversary: "none".into(),
        encoding: Encoding::OneHot,
        algo: AlgoName::Igoal,
        training_step: 0,
        seed: 0,
        config_hash: "test".into(),
        parent_run: None,
    };
    save_policy(path, network, &meta).unwrap();
    path.to_path_buf()
}

/// A one-layer network whose greedy action is always `action` (0 = FLIP, 1 = MOVE): zero
/// weights, a bias of 1 on that action.
fn constant(inputs: usize, action: usize) -> Mlp {
    let mut network = Mlp::new(&[inputs, 2], 0).unwrap();
    let base = network.parameters().as_ptr() as usize;
    let bias = (network.bias(0).as_ptr() as usize - base) / std::mem::size_of::<f32>();
    let parameters = network.parameters_mut();
    parameters.fill(0.0);
    parameters[bias + action] = 1.0;
    network
}

/// DigitFlip(3,2)'s one-hot width: 3 * 3 digits, 2 * 3 cursors, 3 * 3 goal.
const INPUTS_3_2: usize = 24;

/// An independent full-state DP against an adversary that always flips at its cursor:
/// every (g, v, p, q) with digits as vectors, the best of FLIP and MOVE each layer.
/// How the adversary of [`full_state_optimum`] answers each agent step.
#[derive(Clone, Copy)]
enum Answer {
    /// FLIP at its cursor, always (an always-FLIP snapshot).
    Flip,
    /// FLIP or MOVE, whichever leaves the agent less (the worst case).
    Worst,
}

/// The best success rate under the reset distribution by a DP over the full state
/// `(v, g, p, q)`, written apart from the tool's relative-digit reduction.
fn full_state_optimum(n: usize, r: u32, limit: u32, answer: Answer) -> f64 {
    let values = r as usize + 1;
    let digits = values.pow(n as u32);
    let decode = |code: usize| -> Vec<usize> {
        (0..n)
            .map(|i| code / values.pow(i as u32) % values)
            .collect()
    };
    let encode = |digits: &[usize]| -> usize {
        digits
            .iter()
            .enumerate()
            .map(|(i, d)| d * values.pow(i as u32))
            .sum()
    };
    let (mut total, mut starts) = (0.0, 0usize);
    for g in 0..digits {
        let index = |v: usize, p: usize, q: usize| (v * n + p) * n + q;
        let mut value = vec![0.0; digits * n * n];
        for _ in 0..limit {
            let mut next = vec![0.0; digits * n * n];
            for v in (0..digits).filter(|&v| v != g) {
                for p in 0..n {
                    for q in 0..n {
                        let mut best: f64 = 0.0;
                        for flip in [true, false] {
                            let mut state = decode(v);
                            let mut cursor = p;
                            if flip {
                                state[p] = (state[p] + 1) % values;
                            } else {
                                cursor = (p + 1) % n;
                            }
                            if encode(&state) == g {
                                best = 1.0;
                                continue;
                            }
                            let then = |state: &[usize], q: usize| -> f64 {
                                let after = encode(state);
                                if after == g {
                                    1.0
                                } else {
                                    value[index(after, cursor, q)]
                                }
                            };
                            let mut flipped = state.clone();
                            flipped[q] = (flipped[q] + 1) % values;
                            let outcome = match answer {
                                Answer::Flip => then(&flipped, q),
                                Answer::Worst => then(&flipped, q).min(then(&state, (q + 1) % n)),
                            };
                            best = best.max(outcome);
                        }
                        next[index(v, p, q)] = best;
                    }
                }
            }
            value = next;
        }
        for v in (0..digits).filter(|&v| v != g) {
            for p in 0..n {
                for q in 0..n {
                    total += value[index(v, p, q)];
                    starts += 1;
                }
            }
        }
    }
    total / starts as f64
}

#[test]
fn the_worst_case_is_an_independent_full_state_minimax() {
    for (n, r, steps) in [
        (1, 2, &[1u32, 2, 5][..]),
        (3, 1, &[1, 3, 8]),
        (3, 2, &[2, 6, 12]),
    ] {
        let env = format!("digitflip:{n},{r}");
        let worst = ceiling::ceilings(&Request {
            limits: Limits::Steps(steps.to_vec()),
            ..Request::new(&env.parse().unwrap(), ceiling::Opponent::Worst)
        })
        .unwrap();
        for (ceiling, &limit) in worst.iter().zip(steps) {
            let expected = full_state_optimum(n, r, limit, Answer::Worst);
            let optimum = ceiling.optimum.unwrap();
            assert!(
                (optimum - expected).abs() < 1e-12,
                "{env} at {limit}: the tool's worst case {optimum} against the full-state \
                 minimax {expected}"
            );
            assert_eq!(ceiling.adversary, "worst");
            // No adversary of the same actions leaves any policy less, and the greedy
            // solver is one policy.
            for adversary in [Adversary::Random, Adversary::Competent] {
                let other = exact(&env, adversary, &[limit])[0].optimum.unwrap();
                assert!(
                    optimum <= other + 1e-12,
                    "{env} at {limit}: {optimum} > {other}"
                );
            }
            assert!(ceiling.greedy <= optimum + 1e-12);
        }
    }
}

fn snapshot_request(env: &str, adversary: Adversary, steps: &[u32]) -> Request {
    request(env, adversary, Limits::Steps(steps.to_vec()))
}

#[test]
fn a_snapshot_that_always_moves_or_always_flips_has_the_scripted_ceiling() {
    let dir = temp_dir("constant");
    let flip = save(
        &dir.join("flip.safetensors"),
        "digitflip:3,2",
        &constant(INPUTS_3_2, 0),
    );
    let moves = save(
        &dir.join("move.safetensors"),
        "digitflip:3,2",
        &constant(INPUTS_3_2, 1),
    );
    let limits: Vec<u32> = (1..=14).collect();
    // Always MOVE never changes a digit: the ceiling without an adversary.
    let moving = ceiling::ceilings(&snapshot_request(
        "digitflip:3,2",
        Adversary::Snapshot(moves.clone()),
        &limits,
    ))
    .unwrap();
    let none = exact("digitflip:3,2", Adversary::None, &limits);
    for (a, b) in moving.iter().zip(&none) {
        assert_eq!(a.method, Method::Exact);
        assert_eq!(a.states, 27 * 26 * 9);
        assert!(
            (a.optimum.unwrap() - b.optimum.unwrap()).abs() < 1e-12,
            "{a:?} vs {b:?}"
        );
        assert!((a.greedy - b.greedy).abs() < 1e-12, "{a:?} vs {b:?}");
        if let (Some(x), Some(y)) = (a.optimum_mean_length, b.optimum_mean_length) {
            assert!((x - y).abs() < 1e-9, "{a:?} vs {b:?}");
        }
    }
    // Always FLIP: an independent DP over digit vectors.
    let flipping = ceiling::ceilings(&snapshot_request(
        "digitflip:3,2",
        Adversary::Snapshot(flip.clone()),
        &limits,
    ))
    .unwrap();
    for ceiling in &flipping {
        let expected = full_state_optimum(3, 2, ceiling.max_steps, Answer::Flip);
        let optimum = ceiling.optimum.unwrap();
        assert!(
            (optimum - expected).abs() < 1e-12,
            "K={}: {optimum} vs {expected}",
            ceiling.max_steps
        );
        assert!(optimum + 1e-12 >= ceiling.greedy);
    }
    assert_ne!(
        flipping[5].optimum, moving[5].optimum,
        "the adversary matters"
    );
    // The greedy solver's exact value against the snapshot is what the env measures with the
    // snapshot installed as its policy adversary.
    let config = DigitFlipConfig {
        adversary: AdversaryKind::Policy,
        ..DigitFlipConfig::new(3, 2)
    };
    for (path, ceilings) in [(&flip, &flipping), (&moves, &moving)] {
        let spec = DigitFlip::new(config.clone(), 1).unwrap().spec().clone();
        let loaded = LoadedAdversary::load(&Adversary::Snapshot(path.clone()), &spec)
            .unwrap()
            .unwrap();
        let exact = &ceilings[7];
        let estimate = greedy_in_env(&config, &loaded, exact.max_steps, 20_000, 5);
        assert_inside(
            exact.greedy,
            &estimate,
            &format!("{} greedy", path.display()),
        );
    }
    // A pool of both, drawn per episode: the greedy value is the mean of the members'.
    let pool = dir.clone();
    let pooled = ceiling::ceilings(&snapshot_request(
        "digitflip:3,2",
        Adversary::Pool(pool.clone()),
        &limits,
    ))
    .unwrap();
    for ((pooled, flip), moving) in pooled.iter().zip(&flipping).zip(&moving) {
        let mean = 0.5 * (flip.greedy + moving.greedy);
        assert!((pooled.greedy - mean).abs() < 1e-12, "{pooled:?}");
        let upper = 0.5 * (flip.optimum.unwrap() + moving.optimum.unwrap());
        assert!(
            (pooled.optimum.unwrap() - upper).abs() < 1e-12,
            "{pooled:?}"
        );
        assert!(
            pooled.note.as_deref().unwrap().contains("upper bound"),
            "{pooled:?}"
        );
    }
    let spec = DigitFlip::new(config.clone(), 1).unwrap().spec().clone();
    let loaded = LoadedAdversary::load(&Adversary::Pool(pool), &spec)
        .unwrap()
        .unwrap();
    let estimate = greedy_in_env(&config, &loaded, pooled[7].max_steps, 20_000, 6);
    assert_inside(pooled[7].greedy, &estimate, "pool greedy");
    let _ = std::fs::remove_dir_all(&dir);
}

fn greedy_in_env(
    config: &DigitFlipConfig,
    loaded: &LoadedAdversary,
    max_steps: u32,
    episodes: u64,
    seed: u64,
) -> Estimate {
    let greedy = igoal::env::digit_flip::ScriptedOptimal {
        n: config.n,
        state_len: config.n + 2,
    };
    ceiling::monte_carlo_against(
        config,
        Some(loaded),
        max_steps,
        episodes,
        seed,
        |s, g, _, a| greedy.act_rows(s, g, a),
    )
    .unwrap()
}

#[test]
fn a_learned_snapshot_adversary_is_tabulated_from_its_mirrored_rows() {
    // A random two-layer network reads every input (digits, both cursors, the anti-goal):
    // the DP's exact greedy value is what the env measures with it installed, the optimum
    // bounds it, and 1 and 2 threads give the same bits.
    let dir = temp_dir("learned");
    let path = save(
        &dir.join("a.safetensors"),
        "digitflip:3,2",
        &Mlp::new(&[INPUTS_3_2, 16, 2], 5).unwrap(),
    );
    let adversary = Adversary::Snapshot(path.clone());
    let solve = || {
        ceiling::ceilings(&snapshot_request(
            "digitflip:3,2",
            adversary.clone(),
            &[6, 12],
        ))
        .unwrap()
    };
    let one = run_on(Threads::Rayon(1), solve);
    let two = run_on(Threads::Rayon(2), solve);
    for (a, b) in one.iter().zip(&two) {
        assert_eq!(a.optimum.unwrap().to_bits(), b.optimum.unwrap().to_bits());
        assert_eq!(a.greedy.to_bits(), b.greedy.to_bits());
        assert_eq!(a.anti_goal.as_deref(), Some("farthest"));
        assert!(a.optimum.unwrap() + 1e-12 >= a.greedy);
    }
    let config = DigitFlipConfig {
        adversary: AdversaryKind::Policy,
        ..DigitFlipConfig::new(3, 2)
    };
    let spec = DigitFlip::new(config.clone(), 1).unwrap().spec().clone();
    let loaded = LoadedAdversary::load(&adversary, &spec).unwrap().unwrap();
    for ceiling in &one {
        let estimate = greedy_in_env(&config, &loaded, ceiling.max_steps, 20_000, 9);
        assert_inside(
            ceiling.greedy,
            &estimate,
            &format!("learned K={}", ceiling.max_steps),
        );
    }
    // The anti-goal it reads changes what it does.
    let mut halfway = snapshot_request("digitflip:3,2", adversary.clone(), &[12]);
    halfway.anti_goal = AntiGoal::Halfway;
    let halfway = ceiling::ceilings(&halfway).unwrap().remove(0);
    let halfway_config = DigitFlipConfig {
        anti_goal: AntiGoal::Halfway,
        ..config.clone()
    };
    let estimate = greedy_in_env(&halfway_config, &loaded, 12, 20_000, 10);
    assert_inside(halfway.greedy, &estimate, "learned halfway");
    // Forced Monte Carlo: the greedy solver in the env, said to be a lower bound.
    let mut forced = snapshot_request("digitflip:3,2", adversary, &[12]);
    forced.method = MethodChoice::MonteCarlo;
    forced.episodes = 20_000;
    let forced = ceiling::ceilings(&forced).unwrap().remove(0);
    assert_eq!((forced.method, forced.optimum), (Method::MonteCarlo, None));
    assert!(forced.note.as_deref().unwrap().contains("lower bound"));
    assert_inside(
        one[1].greedy,
        forced.estimate.as_ref().unwrap(),
        "forced MC",
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn snapshot_adversaries_that_cannot_be_evaluated_are_named() {
    let dir = temp_dir("bad-snapshot");
    // The wrong width for the board it claims.
    let narrow = save(
        &dir.join("narrow.safetensors"),
        "digitflip:3,2",
        &constant(7, 0),
    );
    let error = ceiling::ceilings(&snapshot_request(
        "digitflip:3,2",
        Adversary::Snapshot(narrow),
        &[5],
    ))
    .unwrap_err()
    .to_string();
    assert!(
        error.contains("reads 7 inputs") && error.contains("24 inputs"),
        "{error}"
    );
    // Another board's snapshot.
    let other = save(
        &dir.join("other.safetensors"),
        "digitflip:4,2",
        &constant(30, 0),
    );
    let error = ceiling::ceilings(&snapshot_request(
        "digitflip:3,2",
        Adversary::Snapshot(other),
        &[5],
    ))
    .unwrap_err()
    .to_string();
    assert!(
        error.contains("digitflip:4,2") && error.contains("digitflip:3,2"),
        "{error}"
    );
    // Above the full-state bound: (6,3) has 4096 * 4095 * 36 starts. Exact is refused with
    // the cost; auto falls back to Monte Carlo, a lower bound.
    let big = save(
        &dir.join("big.safetensors"),
        "digitflip:6,3",
        &constant(6 * 4 + 12 + 6 * 4, 1),
    );
    let mut exact = snapshot_request("digitflip:6,3", Adversary::Snapshot(big.clone()), &[10]);
    exact.method = MethodChoice::Exact;
    let error = ceiling::ceilings(&exact).unwrap_err().to_string();
    for word in [
        "603832320", // 4^6 (4^6 - 1) 6^2: (v, g, p, q) with v != g
        "above the exact bound",
        "MiB",
        "GiB",
        "monte-carlo",
    ] {
        assert!(error.contains(word), "`{error}` lacks `{word}`");
    }
    let mut auto = snapshot_request("digitflip:6,3", Adversary::Snapshot(big), &[10]);
    auto.episodes = 500;
    let auto = ceiling::ceilings(&auto).unwrap().remove(0);
    assert_eq!(auto.method, Method::MonteCarlo);
    assert!(auto.states > ceiling::MAX_TABLE_STATES);
    assert!(
        auto.note.as_deref().unwrap().contains("lower bound"),
        "{auto:?}"
    );
    // A bare file name is a snapshot, as the CLI takes it.
    assert_eq!(
        ceiling::parse_adversary("runs/a/seed-0.safetensors").unwrap(),
        Adversary::Snapshot("runs/a/seed-0.safetensors".into()).into()
    );
    assert_eq!(
        ceiling::parse_adversary("pool:held-out").unwrap(),
        Adversary::Pool("held-out".into()).into()
    );
    assert_eq!(
        ceiling::parse_adversary("worst").unwrap(),
        ceiling::Opponent::Worst
    );
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------
// CLEVR-Play: Monte Carlo of the scripted controller
// ---------------------------------------------------------------------------------------

#[cfg(feature = "python")]
#[test]
fn clevr_play_ceiling_is_the_scripted_controllers_rollout() {
    use igoal::env::clevr_play::{DEFAULT_MAX_STEPS, ScriptedGreedy};
    use igoal::env::registry::{self, EnvOptions};

    let episodes = 200;
    let mut asked = request(
        "clevr-play",
        Adversary::Random,
        Limits::Multipliers(vec![1.0, 0.5]),
    );
    asked.episodes = episodes;
    asked.seed = 4;
    let one = run_on(Threads::Rayon(1), || ceiling::ceilings(&asked).unwrap());
    let two = run_on(Threads::Rayon(2), || ceiling::ceilings(&asked).unwrap());
    assert_eq!(one, two, "thread count");
    let [full, half] = [&one[0], &one[1]];
    assert_eq!(
        (full.max_steps, half.max_steps),
        (DEFAULT_MAX_STEPS, DEFAULT_MAX_STEPS / 2)
    );
    assert_eq!(
        (full.method, full.optimum, full.states),
        (Method::MonteCarlo, None, 0)
    );
    assert!(
        full.note
            .as_deref()
            .unwrap()
            .contains("scripted controller (lower bound)")
    );
    assert!(full.greedy > 0.0 && full.greedy_ci95.is_some());
    // A direct rollout of the same controller in the env, same seed and batch: the same
    // count; an independent seed: inside its 99.9% interval.
    let direct = |seed: u64| {
        let options = EnvOptions {
            adversary: Adversary::Random,
            ..EnvOptions::default()
        };
        let mut env =
            registry::make_clevr_play(&"clevr-play".parse().unwrap(), episodes as usize, &options)
                .unwrap();
        env.reset(seed);
        let n = env.num_envs();
        let spec = env.spec().clone();
        let mut states = vec![0f32; n * spec.state_len];
        let mut goals = vec![0f32; n * spec.goal_len];
        let mut actions = vec![0u32; n];
        let mut outcome: Vec<Option<u32>> = vec![None; n];
        let mut ended = vec![false; n];
        for step in 1..=DEFAULT_MAX_STEPS {
            env.write_states(&mut states);
            env.write_goals(&mut goals);
            ScriptedGreedy.act_rows(&states, &goals, &mut actions);
            env.step(&actions).unwrap();
            for i in 0..n {
                if !ended[i] && (env.terminated()[i] || env.truncated()[i]) {
                    ended[i] = true;
                    outcome[i] = env.terminated()[i].then_some(step);
                }
            }
        }
        assert!(ended.iter().all(|&e| e));
        let won: Vec<u32> = outcome.into_iter().flatten().collect();
        Estimate {
            episodes,
            successes: won.len() as u64,
            success_steps: won.iter().map(|&s| s as u64).sum(),
        }
    };
    assert_eq!(full.estimate, Some(direct(4)));
    let other = direct(1000);
    let [low, high] = other.wilson(Z999);
    let [own_low, own_high] = full.estimate.unwrap().wilson(Z999);
    assert!(own_low <= high && low <= own_high, "{full:?} vs {other:?}");
    assert!(
        half.greedy <= full.greedy + 1e-12,
        "fewer steps, no more successes here"
    );
    // What it cannot do is named.
    for (bad, word) in [
        (
            Request {
                method: MethodChoice::Exact,
                ..request("clevr-play", Adversary::None, Limits::Default)
            },
            "no exact DP",
        ),
        (
            Request {
                anti_goal: AntiGoal::Halfway,
                ..request("clevr-play", Adversary::Competent, Limits::Default)
            },
            "halfway",
        ),
        (
            request("clevr-play", Adversary::None, Limits::Steps(vec![0])),
            "step limit of 0",
        ),
        (
            Request::new(&"clevr-play".parse().unwrap(), ceiling::Opponent::Worst),
            "no worst case",
        ),
    ] {
        let error = ceiling::ceilings(&bad).unwrap_err().to_string();
        assert!(error.contains(word), "`{error}` lacks `{word}`");
    }
}
