//! `igoal ceiling`: the exact DP against hand-worked boards, an independent count without an
//! adversary, and Monte Carlo of igoal's own env stepped with the DP's policy and with the
//! greedy solver.

use igoal::ceiling::{self, Ceiling, Estimate, ExactPolicy, Limits, Method, MethodChoice, Request};
use igoal::env::digit_flip::optimal_steps;
use igoal::env::{Adversary, AdversaryKind, AntiGoal, DigitFlipConfig};

use super::common::{Threads, run_on};

/// z of a two-sided 99.9% interval: the tests' seeds are fixed, so this is the chance a
/// correct DP would have failed when the seed was chosen, not a flake rate.
const Z999: f64 = 3.290_526_731_491_926;

fn request(env: &str, adversary: Adversary, limits: Limits) -> Request {
    Request {
        limits,
        ..Request::new(env, adversary)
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
            request("clevr-play", Adversary::Random, Limits::Default),
            &["clevr-play"],
        ),
        (
            request("bitflip:8", Adversary::None, Limits::Default),
            &["bitflip:8", "DigitFlip only"],
        ),
        (
            request("digitflip:0,3", Adversary::None, Limits::Default),
            &["n = 0"],
        ),
        (
            request(
                "digitflip:5,3",
                Adversary::Snapshot("agent.safetensors".into()),
                Limits::Default,
            ),
            &["snapshot:agent.safetensors", "cannot be evaluated"],
        ),
        (
            request(
                "digitflip:5,3",
                Adversary::Pool("pool".into()),
                Limits::Default,
            ),
            &["pool:pool", "cannot be evaluated"],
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
