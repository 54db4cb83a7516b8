//! Throughput measurements shared by `igoal bench` and the criterion benches.

use std::time::Instant;

use crate::env::BatchEnv;
use crate::env::parallel::{Team, rayon_pool};
use crate::env::registry::{self, EnvId, EnvOptions};
use crate::error::{Error, Result};
use crate::rng::{StreamKey, uniform_below};
use crate::with_env;

/// Number of distinct pre-generated action batches cycled through by env benchmarks.
pub const ACTION_BATCHES: usize = 16;

/// Pre-generates `batches` uniform random action batches for `num_envs` envs.
pub fn random_actions(
    num_envs: usize,
    num_actions: usize,
    batches: usize,
    seed: u64,
) -> Vec<Vec<u32>> {
    (0..batches)
        .map(|batch| {
            let key = StreamKey::new(&[seed, batch as u64, 0xAC7]);
            (0..num_envs)
                .map(|env| uniform_below(key.draw(env as u64), num_actions as u64) as u32)
                .collect()
        })
        .collect()
}

/// The result of an env throughput run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EnvBenchReport {
    pub env: String,
    pub num_envs: usize,
    pub steps: usize,
    pub threads: usize,
    pub seconds: f64,
    pub env_steps_per_second: f64,
    /// Episodes finished by the batch, warm-up steps included (a checksum of the run).
    pub episodes_finished: u64,
}

/// Steps `num_envs` envs of `id` for `steps` lockstep steps with pre-generated random actions
/// on a [`Team`] of `threads` threads and reports env-steps/s (one env-step = one env of the
/// batch advanced by one agent action, adversary move and auto-reset included).
pub fn bench_env(
    id: &EnvId,
    options: &EnvOptions,
    num_envs: usize,
    steps: usize,
    threads: usize,
) -> Result<EnvBenchReport> {
    if steps == 0 {
        return Err(Error::parameter("steps", "0 steps; benchmark at least 1"));
    }
    let mut any = registry::make(id, num_envs, options)?;
    on_threads(threads, || {
        with_env!(&mut any, env => {
            let actions = random_actions(num_envs, env.spec().num_actions, ACTION_BATCHES, 1);
            env.reset(1);
            // Warm up caches and the team.
            for batch in actions.iter().take(4) {
                env.step(batch)?;
            }
            let start = Instant::now();
            for step in 0..steps {
                env.step(&actions[step % ACTION_BATCHES])?;
            }
            let seconds = start.elapsed().as_secs_f64();
            // Episodes started after the first, warm-up included: a checksum of the run.
            let episodes: u64 = env.episodes().iter().map(|&e| e as u64).sum();
            Ok(EnvBenchReport {
                env: env.spec().id.clone(),
                num_envs,
                steps,
                threads,
                seconds,
                env_steps_per_second: (num_envs * steps) as f64 / seconds,
                episodes_finished: episodes,
            })
        })
    })
}

/// One training-throughput measurement.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainBenchReport {
    pub label: String,
    pub algo: crate::algo::AlgoName,
    /// The training env's adversary (`none`, `random`; IGOAL's own snapshots: `igoal`).
    pub adversary: String,
    pub env: String,
    pub hidden: Vec<usize>,
    pub batch_size: usize,
    pub train_freq: u64,
    pub num_envs: usize,
    pub env_steps: u64,
    pub gradient_steps: u64,
    /// The median run's time (of `rounds` runs).
    pub seconds: f64,
    pub env_steps_per_second: f64,
    pub gradient_steps_per_second: f64,
    pub rounds: usize,
    /// This algorithm's env-steps/s over HER's on the same config, medians of runs
    /// alternated with HER's in the same process (absent for HER itself).
    pub ratio_to_her: Option<f64>,
    /// IGOAL's env-steps/s over EHER's in the same run (IGOAL only): EHER against a random
    /// adversary, whose episodes run as long as IGOAL's (an adversary's moves lengthen
    /// episodes, and EHER ranks every goal achieved to an episode's end), so the ratio is
    /// the cost of IGOAL's own machinery (snapshots, frozen forwards, the policy pass).
    pub ratio_to_eher: Option<f64>,
    /// The first layer's `dqn.sparse_input` setting of this run (`auto`, `true`, `false`).
    pub sparse_input: String,
    /// This run's env-steps/s over the same algorithm's with the dense first layer
    /// (`sparse_input = false`), alternated in the same process; only where both ran.
    pub ratio_to_dense: Option<f64>,
    /// CLEVR-Play only: the physics alone at the same batch size, and where a training
    /// env-step's time goes.
    pub physics: Option<TrainTimeSplit>,
}

/// Where a training env-step's time goes on a physics env, from three rates at the same
/// batch size and thread count: the kernel driven from a plain Python loop (`raw`), the
/// env's `step` with random actions (`bridge`: raw plus actions in, rewards, bookkeeping
/// and auto-reset) and training. The shares are of one training env-step's time:
/// physics `1/raw`, bridge `1/bridge - 1/raw`, learner (acting forwards, replay, updates)
/// `1/train - 1/bridge`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainTimeSplit {
    pub raw_env_steps_per_second: f64,
    pub bridge_env_steps_per_second: f64,
    pub physics_share: f64,
    pub bridge_share: f64,
    pub learner_share: f64,
}

impl TrainTimeSplit {
    fn new(raw: f64, bridge: f64, train: f64) -> Self {
        let (physics, env, total) = (1.0 / raw, 1.0 / bridge, 1.0 / train);
        TrainTimeSplit {
            raw_env_steps_per_second: raw,
            bridge_env_steps_per_second: bridge,
            physics_share: physics / total,
            bridge_share: (env - physics) / total,
            learner_share: (total - env) / total,
        }
    }
}

/// Training throughput of one seed on one thread (the figure): the `throughput`
/// preset (DigitFlip(5,3), HER, [64, 64], batch 64, one gradient step per 4 env steps),
/// then one gradient step per env step, then [256, 256]. Evaluation is off; learning starts
/// after the usual 1000 steps, which the timing includes.
///
/// On CLEVR-Play (`env = clevr-play`), the physics alone is timed too at the same batch
/// size on the same single thread ([`bench_physics_bridge`], on the run's backend), and
/// each report carries the [`TrainTimeSplit`].
///
/// With `algo` other than HER, each config is trained `rounds` times with HER and with
/// `algo`, alternating (so a shared machine's load falls on both alike), and the medians and
/// their ratio are reported. Each of those runs once per `first_layers` setting
/// (`dqn.sparse_input`), alternated too: `[Off, On]` times the sparse first layer beside
/// the dense one.
pub fn bench_train(
    steps: u64,
    env: Option<&EnvId>,
    algo: crate::algo::AlgoName,
    rounds: usize,
    first_layers: &[crate::algo::SparseInput],
) -> Result<Vec<TrainBenchReport>> {
    use crate::algo::{Algo, AlgoName, IgoalMode, SparseInput};
    use crate::env::Adversary;
    use crate::run::{self, RunConfig};
    if rounds == 0 {
        return Err(Error::parameter("rounds", "0; time at least 1 run"));
    }
    if first_layers.is_empty() {
        return Err(Error::parameter("sparse_input", "no setting to time"));
    }
    // Every run of the product: (algo, adversary, first layer).
    let runs_of = |algos: &[(Algo, Adversary)]| -> Vec<(Algo, Adversary, SparseInput)> {
        algos
            .iter()
            .flat_map(|(algo, adversary)| {
                first_layers
                    .iter()
                    .map(move |&layer| (*algo, adversary.clone(), layer))
            })
            .collect()
    };
    let base = run::preset("throughput")?;
    let variants: [(&str, u64, Vec<usize>); 3] = [
        ("[64,64], 1 update / 4 steps", 4, vec![64, 64]),
        ("[64,64], 1 update / step", 1, vec![64, 64]),
        ("[256,256], 1 update / 4 steps", 4, vec![256, 256]),
    ];
    // IGOAL (on EHER) is timed beside EHER without and with a random adversary too.
    let igoal = Adversary::Igoal(IgoalMode::Latest);
    let algos: Vec<(Algo, Adversary)> = match algo.relabelling() {
        Some(Algo::Her) => vec![(Algo::Her, Adversary::None)],
        None => vec![
            (Algo::Her, Adversary::None),
            (Algo::Eher, Adversary::None),
            (Algo::Eher, Adversary::Random),
            (Algo::Eher, igoal.clone()),
        ],
        Some(algo) => vec![(Algo::Her, Adversary::None), (algo, Adversary::None)],
    };
    let algos = runs_of(&algos);
    let pool = rayon_pool(1)?;
    let mut reports = Vec::new();
    let physics = physics_rates(env, &base, steps)?;
    for (label, train_freq, hidden) in variants {
        let mut config: RunConfig = base.clone();
        if let Some(env) = env {
            config.env = env.clone();
        }
        config.steps = steps;
        config.dqn.train_freq = train_freq;
        config.dqn.hidden = hidden.clone();
        // runs[a][round] = (seconds, env steps, gradient steps) of algos[a].
        let mut runs = vec![Vec::new(); algos.len()];
        for _ in 0..rounds {
            for (index, (algo, adversary, layer)) in algos.iter().enumerate() {
                config.algo = *algo;
                config.env_options.adversary = adversary.clone();
                config.dqn.sparse_input = *layer;
                let summary = pool.install(|| run::run(&config, None, &|_, _| {}))?;
                let run = &summary.runs[0];
                runs[index].push((run.seconds, run.env_steps, run.gradient_steps));
            }
        }
        let medians: Vec<(f64, u64, u64)> = runs
            .into_iter()
            .map(|mut times| {
                times.sort_by(|a, b| a.0.total_cmp(&b.0));
                times[times.len() / 2]
            })
            .collect();
        let rate_of = |index: usize| medians[index].1 as f64 / medians[index].0;
        // The rate of `(algo, adversary)` with the first layer `layer`, if it ran.
        let rate_with = |algo: Algo, adversary: &Adversary, layer: SparseInput| {
            algos
                .iter()
                .position(|entry| entry.0 == algo && entry.1 == *adversary && entry.2 == layer)
                .map(rate_of)
        };
        for ((algo, adversary, layer), &(seconds, env_steps, gradient_steps)) in
            algos.iter().zip(&medians)
        {
            let (algo, layer) = (*algo, *layer);
            let rate = env_steps as f64 / seconds;
            let her_rate = rate_with(Algo::Her, &Adversary::None, layer).unwrap_or(rate);
            let eher_rate = rate_with(Algo::Eher, &Adversary::Random, layer);
            let dense_rate =
                rate_with(algo, adversary, SparseInput::Off).filter(|_| layer != SparseInput::Off);
            let self_play = *adversary == igoal;
            reports.push(TrainBenchReport {
                label: label.to_string(),
                algo: AlgoName::of(algo, adversary),
                adversary: match self_play {
                    true => "igoal".into(),
                    false => adversary.to_string(),
                },
                env: config.env.to_string(),
                hidden: hidden.clone(),
                batch_size: config.dqn.batch_size,
                train_freq,
                num_envs: config.num_envs,
                env_steps,
                gradient_steps,
                seconds,
                env_steps_per_second: rate,
                gradient_steps_per_second: gradient_steps as f64 / seconds,
                rounds,
                ratio_to_her: (algo != Algo::Her || self_play).then_some(rate / her_rate),
                ratio_to_eher: eher_rate.filter(|_| self_play).map(|eher| rate / eher),
                sparse_input: layer.to_string(),
                ratio_to_dense: dense_rate.map(|dense| rate / dense),
                physics: physics.map(|(raw, bridge)| TrainTimeSplit::new(raw, bridge, rate)),
            });
        }
    }
    Ok(reports)
}

/// The raw kernel's and the bridge's env-steps/s at the training batch size on one thread,
/// where `env` is CLEVR-Play (`None` for the discrete envs): lockstep steps enough for
/// about a tenth of the training's env steps, best of 3 rounds.
#[cfg(feature = "python")]
fn physics_rates(
    env: Option<&EnvId>,
    base: &crate::run::RunConfig,
    steps: u64,
) -> Result<Option<(f64, f64)>> {
    let Some(id) = env else { return Ok(None) };
    if id.kind() != registry::EnvKind::ClevrPlay {
        return Ok(None);
    }
    let backend = registry::clevr_play_config(&base.env_options)?
        .kernel
        .backend;
    let lockstep = (steps as usize / base.num_envs / 10).max(20);
    let report = on_threads(1, || {
        bench_physics_bridge(backend, base.num_envs, lockstep, 3)
    })?;
    Ok(Some((
        report.raw_env_steps_per_second,
        report.bridge_env_steps_per_second,
    )))
}

#[cfg(not(feature = "python"))]
fn physics_rates(
    _env: Option<&EnvId>,
    _base: &crate::run::RunConfig,
    _steps: u64,
) -> Result<Option<(f64, f64)>> {
    Ok(None)
}

/// The bridge against the raw kernel loop, in alternating rounds (so that a drift in the
/// machine's load hits both alike).
#[cfg(feature = "python")]
#[derive(Clone, Debug, serde::Serialize)]
pub struct BridgeBenchReport {
    pub backend: String,
    pub num_envs: usize,
    pub steps_per_round: usize,
    pub rounds: usize,
    /// env-steps/s of the Python loop calling `k.step` (best round).
    pub raw_env_steps_per_second: f64,
    /// env-steps/s of `ClevrPlay::step` with no adversary (best round): the same kernel call
    /// plus actions in, rewards, bookkeeping and auto-reset.
    pub bridge_env_steps_per_second: f64,
    /// bridge / raw.
    pub ratio: f64,
}

/// Measures [`RawKernelLoop`](crate::physics::RawKernelLoop) against `ClevrPlay::step` on the
/// same backend and batch size.
#[cfg(feature = "python")]
pub fn bench_physics_bridge(
    backend: crate::physics::Backend,
    num_envs: usize,
    steps: usize,
    rounds: usize,
) -> Result<BridgeBenchReport> {
    if steps == 0 || rounds == 0 {
        return Err(Error::parameter(
            "steps and rounds",
            "benchmark at least 1 step in at least 1 round",
        ));
    }
    let mut raw = crate::physics::RawKernelLoop::new(backend, num_envs)?;
    let options = EnvOptions {
        backend: Some(backend.to_string()),
        ..EnvOptions::default()
    };
    let mut env =
        registry::make_clevr_play(&registry::EnvKind::ClevrPlay.into(), num_envs, &options)?;
    let actions = random_actions(num_envs, env.spec().num_actions, ACTION_BATCHES, 1);
    env.reset(1);
    // Warm both (caches, thread pools, MJX compilation).
    raw.run(4)?;
    for batch in actions.iter().take(4) {
        env.step(batch)?;
    }
    let (mut best_raw, mut best_bridge) = (f64::INFINITY, f64::INFINITY);
    let mut step = 0;
    for _ in 0..rounds {
        best_raw = best_raw.min(raw.run(steps)?.as_secs_f64());
        let start = Instant::now();
        for _ in 0..steps {
            env.step(&actions[step % ACTION_BATCHES])?;
            step += 1;
        }
        best_bridge = best_bridge.min(start.elapsed().as_secs_f64());
    }
    let rate = |seconds: f64| (num_envs * steps) as f64 / seconds;
    Ok(BridgeBenchReport {
        backend: backend.to_string(),
        num_envs,
        steps_per_round: steps,
        rounds,
        raw_env_steps_per_second: rate(best_raw),
        bridge_env_steps_per_second: rate(best_bridge),
        ratio: best_raw / best_bridge,
    })
}

/// Runs `work` on a fresh rayon pool of `threads` threads, the caller one of its members,
/// with a [`Team`] of as many installed: the env passes run on the team; other parallel work
/// (CLEVR-Play's draw-ahead of episodes and finite check) runs on the pool, which the
/// caller can help instead of blocking on it from outside.
pub fn on_threads<T: Send>(threads: usize, work: impl FnOnce() -> Result<T> + Send) -> Result<T> {
    rayon_pool(threads)?.install(|| Team::new(threads)?.install(work))
}
