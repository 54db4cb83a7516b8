//! igoal's criterion benchmarks: one binary, a module per subsystem. Throughput is counted
//! in elements: env-steps (one env of a batch advanced by one agent action, adversary move
//! and auto-reset included). Published runs live in `benches/runs/` with machine, commit
//! and threads.

use criterion::{criterion_group, criterion_main};

mod env_step {
    use criterion::{BenchmarkId, Criterion, Throughput};
    use igoal::bench::{ACTION_BATCHES, random_actions};
    use igoal::env::BatchEnv;
    use igoal::env::registry::{self, EnvOptions};
    use igoal::with_env;

    /// DigitFlip(9,4) and BitFlip(50) at N in {1024, 4096, 65536} on 1 and 2 threads, with
    /// actions generated before the clock starts.
    pub fn bench(c: &mut Criterion) {
        let mut group = c.benchmark_group("env_step");
        for id in ["digitflip:9,4", "bitflip:50"] {
            for num_envs in [1024usize, 4096, 65536] {
                for threads in [1usize, 2] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    let mut any = registry::make(id, num_envs, &EnvOptions::default()).unwrap();
                    group.throughput(Throughput::Elements(num_envs as u64));
                    let name = format!("{id}/threads={threads}");
                    group.bench_function(BenchmarkId::new(name, num_envs), |b| {
                        with_env!(&mut any, env => {
                            let actions = random_actions(num_envs, env.spec().num_actions, ACTION_BATCHES, 1);
                            env.reset(1);
                            let mut step = 0;
                            // One pool.install around the whole timing loop, as a learner
                            // would run: the workers stay hot between lockstep steps.
                            pool.install(|| {
                                b.iter(|| {
                                    env.step(&actions[step % ACTION_BATCHES]).unwrap();
                                    step += 1;
                                })
                            });
                        })
                    });
                }
            }
        }
        group.finish();
    }
}

mod physics_bridge {
    use criterion::{BenchmarkId, Criterion, Throughput};
    use igoal::bench::{ACTION_BATCHES, RawKernelLoop, random_actions};
    use igoal::env::registry::{self, EnvOptions};
    use igoal::env::{BatchEnv, ClevrPlay, ClevrPlayConfig};
    use igoal::physics::{Backend, KernelConfig};

    /// CLEVR-Play on the `mujoco` backend at N in {1024, 4096}: `raw` is a Python loop
    /// calling the kernel's `step` in place (timed by Python around the loop), `bridge` is
    /// `ClevrPlay::step` with no adversary (the same one kernel call, plus actions in,
    /// rewards, bookkeeping and auto-reset in Rust). The target is bridge >= 90% of raw.
    /// `null/raw` and `null/bridge` do the same with a kernel that does no physics
    /// (`benches/null_kernel/`): what the bridge itself costs per step, free of the
    /// physics' noise. Needs the kernels' venv (`igoal setup`); without it the module
    /// reports why and skips.
    pub fn bench(c: &mut Criterion) {
        null_kernel(c);
        let mut group = c.benchmark_group("physics_bridge");
        group.sample_size(10);
        for num_envs in [1024usize, 4096] {
            let mut raw = match RawKernelLoop::new(Backend::Mujoco, num_envs) {
                Ok(raw) => raw,
                Err(error) => {
                    eprintln!("physics_bridge: skipped ({error})");
                    return;
                }
            };
            let options = EnvOptions {
                backend: Some("mujoco".into()),
                ..EnvOptions::default()
            };
            let mut env = registry::make_clevr_play("clevr-play", num_envs, &options).unwrap();
            let actions = random_actions(num_envs, env.spec().num_actions, ACTION_BATCHES, 1);
            env.reset(1);
            group.throughput(Throughput::Elements(num_envs as u64));
            group.bench_function(BenchmarkId::new("mujoco/raw", num_envs), |b| {
                b.iter_custom(|iterations| raw.run(iterations as usize).unwrap())
            });
            let mut step = 0;
            group.bench_function(BenchmarkId::new("mujoco/bridge", num_envs), |b| {
                b.iter(|| {
                    env.step(&actions[step % ACTION_BATCHES]).unwrap();
                    step += 1;
                })
            });
        }
        group.finish();
    }

    fn null_kernel(c: &mut Criterion) {
        let mut group = c.benchmark_group("physics_bridge");
        let kernel = KernelConfig {
            module: "igoal_null_kernel".into(),
            python_path: vec![concat!(env!("CARGO_MANIFEST_DIR"), "/benches/null_kernel").into()],
            ..KernelConfig::default()
        };
        for num_envs in [1024usize, 4096] {
            let mut raw = match RawKernelLoop::with_kernel(&kernel, num_envs) {
                Ok(raw) => raw,
                Err(error) => {
                    eprintln!("physics_bridge: skipped ({error})");
                    return;
                }
            };
            let config = ClevrPlayConfig {
                kernel: kernel.clone(),
                ..ClevrPlayConfig::default()
            };
            let mut env = ClevrPlay::new(config, num_envs).unwrap();
            let actions = random_actions(num_envs, env.spec().num_actions, ACTION_BATCHES, 1);
            env.reset(1);
            group.throughput(Throughput::Elements(num_envs as u64));
            group.bench_function(BenchmarkId::new("null/raw", num_envs), |b| {
                b.iter_custom(|iterations| raw.run(iterations as usize).unwrap())
            });
            let mut step = 0;
            group.bench_function(BenchmarkId::new("null/bridge", num_envs), |b| {
                b.iter(|| {
                    env.step(&actions[step % ACTION_BATCHES]).unwrap();
                    step += 1;
                })
            });
        }
        group.finish();
    }
}

criterion_group! {
    name = benches;
    config = criterion::Criterion::default()
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    targets = env_step::bench, physics_bridge::bench
}
criterion_main!(benches);
