//! Training never panics on a bad combination: any config that `RunConfig::validate`
//! accepts trains to the end or stops with a named error.

use proptest::prelude::*;

use igoal::algo::{AlgoName, IgoalMode, LossKind, TargetUpdate};
use igoal::config_enum::ConfigName;
use igoal::env::{Adversary, AntiGoal, Encoding};
use igoal::replay::{GoalStrategy, MixIn, Ramp};
use igoal::run::{self, RunConfig};

/// One random config on a tiny budget (the knobs a sweep turns).
#[allow(clippy::too_many_arguments)]
fn config(
    env: usize,
    algo: usize,
    adversary: usize,
    (num_envs, steps, seeds): (usize, u64, usize),
    (batch_size, buffer_size, learning_starts, train_freq, gradient_steps): (
        usize,
        usize,
        u64,
        u64,
        u32,
    ),
    (hidden, dueling, encoding, loss): (Vec<usize>, bool, bool, bool),
    (target, interval, k, strategy, mu): (bool, u64, u32, usize, usize),
    (igoal_mode, igoal_interval, eval_interval, eval_episodes, max_steps): (
        usize,
        u64,
        u64,
        usize,
        Option<u32>,
    ),
) -> RunConfig {
    let mut config = RunConfig {
        env: [
            "digitflip:1,1",
            "digitflip:4,2",
            "digitflip:9,4",
            "bitflip:3",
            "bitflip:70",
        ][env]
            .parse()
            .unwrap(),
        algo: AlgoName::all()[algo].relabelling().unwrap_or_default(),
        seeds,
        steps,
        num_envs,
        ..RunConfig::default()
    };
    // Combinations the validator refuses by design are drawn rarely, so most cases train:
    // BitFlip has no adversary slot, and IGOAL brings its own.
    let self_play = AlgoName::all()[algo] == AlgoName::Igoal;
    let adversary = if env >= 3 || self_play { 0 } else { adversary };
    config.env_options.adversary =
        [Adversary::None, Adversary::Random, Adversary::Competent][adversary].clone();
    config.env_options.anti_goal = if k % 2 == 0 {
        AntiGoal::Farthest
    } else {
        AntiGoal::Halfway
    };
    config.env_options.max_steps = max_steps;
    let dqn = &mut config.dqn;
    dqn.batch_size = batch_size;
    dqn.buffer_size = buffer_size;
    dqn.learning_starts = learning_starts;
    dqn.train_freq = train_freq;
    dqn.gradient_steps = gradient_steps;
    dqn.hidden = hidden;
    dqn.dueling = dueling && !dqn.hidden.is_empty();
    dqn.encoding = if encoding {
        Encoding::OneHot
    } else {
        Encoding::Raw
    };
    dqn.loss = if loss { LossKind::Huber } else { LossKind::Mse };
    dqn.target_update = if target {
        TargetUpdate::Hard
    } else {
        TargetUpdate::Polyak
    };
    dqn.target_update_interval = interval;
    dqn.relabel.k = k;
    dqn.relabel.strategy = [
        GoalStrategy::Future,
        GoalStrategy::Final,
        GoalStrategy::Episode,
        GoalStrategy::None,
    ][strategy];
    dqn.relabel.mu = [
        MixIn::Constant(0.0),
        MixIn::Constant(1.0),
        MixIn::Linear(Ramp::Increasing),
        MixIn::Linear(Ramp::Decreasing),
    ][mu];
    if self_play {
        // IGOAL on its default base, EHER.
        config.algo = igoal::algo::Algo::Eher;
        config.env_options.adversary = Adversary::Igoal(IgoalMode::all()[igoal_mode]);
    }
    config.igoal.interval = igoal_interval;
    config.eval.interval = eval_interval;
    config.eval.episodes = eval_episodes;
    config.eval.adversary = match self_play {
        true => Adversary::None,
        false => config.env_options.adversary.clone(),
    };
    config
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn every_valid_config_trains_or_names_its_error(
        env in 0usize..5,
        algo in 0usize..4,
        adversary in 0usize..3,
        sizes in (1usize..9, 1u64..300, 1usize..3),
        learner in (1usize..80, 1usize..400, 0u64..150, 1u64..5, 1u32..3),
        network in (prop::collection::vec(1usize..24, 0..3), any::<bool>(), any::<bool>(), any::<bool>()),
        relabel in (any::<bool>(), 1u64..200, 0u32..6, 0usize..4, 0usize..4),
        rest in (0usize..3, 0u64..120, 0u64..150, 0usize..12, prop::option::of(1u32..40)),
    ) {
        let config = config(env, algo, adversary, sizes, learner, network, relabel, rest);
        if config.validate().is_err() {
            // A refused config is the validator's business (bad_configs tests name its errors).
            return Ok(());
        }
        let outcome = std::panic::catch_unwind(|| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
            pool.install(|| run::run(&config, None, &|_, _| {}))
        });
        match outcome {
            Err(_) => prop_assert!(false, "panicked on a validated config:\n{}", config.to_toml()),
            Ok(Err(error)) => prop_assert!(
                !error.to_string().is_empty(),
                "an error without a message:\n{}",
                config.to_toml()
            ),
            Ok(Ok(summary)) => {
                for run in &summary.runs {
                    prop_assert!(run.env_steps >= config.steps);
                }
            }
        }
    }
}
