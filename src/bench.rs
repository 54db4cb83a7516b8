//! Throughput measurements shared by `igoal bench` and the criterion benches.

use std::time::Instant;

use crate::env::BatchEnv;
use crate::env::registry::{self, EnvOptions};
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
    pub episodes_finished: u64,
}

/// Steps `num_envs` envs of `id` for `steps` lockstep steps with pre-generated random actions
/// on a rayon pool of `threads` threads and reports env-steps/s (one env-step = one env of the
/// batch advanced by one agent action, adversary move and auto-reset included).
pub fn bench_env(
    id: &str,
    options: &EnvOptions,
    num_envs: usize,
    steps: usize,
    threads: usize,
) -> Result<EnvBenchReport> {
    if steps == 0 {
        return Err(Error::parameter("steps", "0 steps; benchmark at least 1"));
    }
    if threads == 0 {
        return Err(Error::parameter("threads", "0 threads; use at least 1"));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|error| Error::Message(format!("could not start {threads} threads: {error}")))?;
    let mut any = registry::make(id, num_envs, options)?;
    pool.install(|| {
        with_env!(&mut any, env => {
            let actions = random_actions(num_envs, env.spec().num_actions, ACTION_BATCHES, 1);
            env.reset(1);
            // Warm up caches and the pool.
            for batch in actions.iter().take(4) {
                env.step(batch)?;
            }
            let mut finished = 0u64;
            let start = Instant::now();
            for step in 0..steps {
                env.step(&actions[step % ACTION_BATCHES])?;
            }
            let seconds = start.elapsed().as_secs_f64();
            for (&term, &trunc) in env.terminated().iter().zip(env.truncated()) {
                finished += (term | trunc) as u64;
            }
            let episodes: u64 = env.episodes().iter().map(|&e| e as u64).sum();
            let _ = finished;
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
    pub env: String,
    pub hidden: Vec<usize>,
    pub batch_size: usize,
    pub train_freq: u64,
    pub num_envs: usize,
    pub env_steps: u64,
    pub gradient_steps: u64,
    pub seconds: f64,
    pub env_steps_per_second: f64,
    pub gradient_steps_per_second: f64,
}

/// Training throughput of one seed on one thread (the figure): the `throughput`
/// preset (DigitFlip(5,3), HER, [64, 64], batch 64, one gradient step per 4 env steps),
/// then one gradient step per env step, then [256, 256]. Evaluation is off; learning starts
/// after the usual 1000 steps, which the timing includes.
pub fn bench_train(steps: u64, env: Option<&str>) -> Result<Vec<TrainBenchReport>> {
    use crate::experiment::{self, RunConfig};
    let base = experiment::preset("throughput")?;
    let variants: [(&str, u64, Vec<usize>); 3] = [
        ("[64,64], 1 update / 4 steps", 4, vec![64, 64]),
        ("[64,64], 1 update / step", 1, vec![64, 64]),
        ("[256,256], 1 update / 4 steps", 4, vec![256, 256]),
    ];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|error| Error::Message(format!("could not start a thread: {error}")))?;
    let mut reports = Vec::new();
    for (label, train_freq, hidden) in variants {
        let mut config: RunConfig = base.clone();
        if let Some(env) = env {
            config.env = env.to_string();
        }
        config.steps = steps;
        config.dqn.train_freq = train_freq;
        config.dqn.hidden = hidden.clone();
        let summary = pool.install(|| experiment::run(&config, None, &|_, _| {}))?;
        let run = &summary.runs[0];
        reports.push(TrainBenchReport {
            label: label.to_string(),
            env: config.env.clone(),
            hidden,
            batch_size: config.dqn.batch_size,
            train_freq,
            num_envs: config.num_envs,
            env_steps: run.env_steps,
            gradient_steps: run.gradient_steps,
            seconds: run.seconds,
            env_steps_per_second: run.env_steps as f64 / run.seconds,
            gradient_steps_per_second: run.gradient_steps as f64 / run.seconds,
        });
    }
    Ok(reports)
}
