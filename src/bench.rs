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
