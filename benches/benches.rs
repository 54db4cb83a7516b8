//! igoal's criterion benchmarks: one binary, a module per subsystem (`env_step`, `learning`,
//! `relabel_rank`, `physics_bridge`). Throughput is counted
//! in elements: env-steps (one env of a batch advanced by one agent action, adversary move
//! and auto-reset included). Published runs live in `benches/runs/` with machine, commit
//! and threads.

use criterion::{criterion_group, criterion_main};
use igoal::env::BatchEnv;
use igoal::replay::{ReplayBuffer, ReplayConfig, ReplayWriter};
use igoal::rng::{Stream, StreamKey};

/// A replay of 2000 lockstep steps of uniform random play on `env` (64 envs of it, say),
/// actions drawn from a stream of `seed`.
fn random_play_replay<B: BatchEnv<Element = u8>>(env: &mut B, seed: u64) -> ReplayBuffer<u8> {
    let spec = env.spec().clone();
    let num_envs = env.num_envs();
    let config = ReplayConfig {
        capacity: 200_000,
        ..ReplayConfig::default()
    };
    let mut buffer = ReplayBuffer::for_env(env, &config).unwrap();
    let mut writer = ReplayWriter::for_env(env);
    let mut states = vec![0u8; num_envs * spec.state_len];
    let mut goals = vec![0u8; num_envs * spec.goal_len];
    let mut stream = Stream::new(StreamKey::new(&[seed, 0xAC7]));
    let mut actions = vec![0u32; num_envs];
    for _ in 0..2000 {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        let num_actions = spec.num_actions as u64;
        actions
            .iter_mut()
            .for_each(|a| *a = stream.below(num_actions) as u32);
        env.step(&actions).unwrap();
        writer
            .push_env_step(&mut buffer, env, &states, &goals, &actions)
            .unwrap();
    }
    buffer
}

mod env_step {
    use criterion::{BenchmarkId, Criterion, Throughput};
    use igoal::bench::{ACTION_BATCHES, random_actions};
    use igoal::env::BatchEnv;
    use igoal::env::parallel::Team;
    use igoal::env::registry::{self, EnvOptions};
    use igoal::with_env;

    /// DigitFlip(9,4) and BitFlip(50) at N in {1024, 4096, 65536} on a team of 1 and 2
    /// threads, with actions generated before the clock starts.
    pub fn bench(c: &mut Criterion) {
        let mut group = c.benchmark_group("env_step");
        for id in ["digitflip:9,4", "bitflip:50"] {
            for num_envs in [1024usize, 4096, 65536] {
                for threads in [1usize, 2] {
                    let team = Team::new(threads).unwrap();
                    let mut any =
                        registry::make(&id.parse().unwrap(), num_envs, &EnvOptions::default())
                            .unwrap();
                    group.throughput(Throughput::Elements(num_envs as u64));
                    let name = format!("{id}/threads={threads}");
                    group.bench_function(BenchmarkId::new(name, num_envs), |b| {
                        with_env!(&mut any, env => {
                            let actions = random_actions(num_envs, env.spec().num_actions, ACTION_BATCHES, 1);
                            env.reset(1);
                            let mut step = 0;
                            // One install around the whole timing loop, as a learner would
                            // run: the workers stay hot between lockstep steps.
                            team.install(|| {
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

mod learning {
    use criterion::{BenchmarkId, Criterion, Throughput};
    use igoal::algo::{DqnConfig, QAgent, QInput};
    use igoal::env::registry::{self, EnvOptions};
    use igoal::env::{BatchEnv, Encoding};
    use igoal::nn::{InferenceWorkspace, Mlp};
    use igoal::replay::{HindsightSampler, LearnerBatch, RelabelConfig, UniformSelector};
    use igoal::rng::{Stream, StreamKey};

    /// The learner's kernels on DigitFlip(5,3) inputs (45 floats, 2 actions): acting forward
    /// passes, HER batch sampling (elements: transitions) and whole Double DQN updates
    /// (elements: gradient steps), MLP [64, 64] and [256, 256], batch 64.
    pub fn bench(c: &mut Criterion) {
        let mut group = c.benchmark_group("learning");
        let mut env = registry::make_digit_flip(
            &"digitflip:5,3".parse().unwrap(),
            64,
            &EnvOptions::default(),
        )
        .unwrap();
        env.reset(1);
        let spec = env.spec().clone();
        let input = spec.one_hot.input();
        for hidden in [vec![64usize, 64], vec![256, 256]] {
            let label = format!("{hidden:?}").replace(' ', "");
            let network = Mlp::new(&[input, hidden[0], hidden[1], 2], 0).unwrap();
            for batch in [64usize, 4096] {
                let inputs = vec![0.5f32; batch * input];
                let mut workspace = InferenceWorkspace::new(&network, batch);
                group.throughput(Throughput::Elements(batch as u64));
                group.bench_function(BenchmarkId::new(format!("forward/{label}"), batch), |b| {
                    b.iter(|| network.forward_inference(&inputs, batch, &mut workspace)[0])
                });
            }
        }

        // Fill a replay from random play, then time sampling and updates.
        let buffer = super::random_play_replay(&mut env, 3);
        let mut stream = Stream::new(StreamKey::new(&[3]));
        let mut sampler = HindsightSampler::new(RelabelConfig::default(), 64).unwrap();
        let mut batch = LearnerBatch::new(&buffer, Encoding::OneHot, 64).unwrap();
        group.throughput(Throughput::Elements(64));
        group.bench_function("her_sample/batch=64", |b| {
            b.iter(|| {
                sampler
                    .sample(&buffer, &mut stream, &mut UniformSelector, &mut batch)
                    .unwrap()
            })
        });
        for (hidden, sparse) in [
            (vec![64usize, 64], false),
            (vec![64usize, 64], true),
            (vec![256, 256], false),
            (vec![256, 256], true),
        ] {
            let config = DqnConfig {
                hidden: hidden.clone(),
                ..DqnConfig::default()
            };
            let input = QInput {
                lens: spec.one_hot,
                sparse,
            };
            let mut agent = QAgent::new(&config, input, 2, 64, 0).unwrap();
            sampler
                .sample(&buffer, &mut stream, &mut UniformSelector, &mut batch)
                .unwrap();
            group.throughput(Throughput::Elements(1));
            let layer = if sparse { "sparse" } else { "dense" };
            let label = format!("{hidden:?}").replace(' ', "");
            group.bench_function(format!("dqn_update/{label}/{layer}/batch=64"), |b| {
                b.iter(|| agent.update(&config, &batch, 0).unwrap())
            });
        }
        group.finish();
    }
}

mod relabel_rank {
    use criterion::{BenchmarkId, Criterion, Throughput};
    use faer::linalg::matmul::matmul;
    use faer::{Accum, Mat, Par};
    use igoal::algo::{DqnConfig, QAgent, QInput};
    use igoal::env::registry::{self, EnvOptions};
    use igoal::env::{BatchEnv, Encoding};
    use igoal::replay::{
        CandidateBatch, GoalStrategy, PairBatch, RelabelConfig, SampledTransitions,
    };
    use igoal::rng::{Stream, StreamKey};

    /// EHER's ranking on DigitFlip(9,4) (T = 54: up to 54 candidates a transition): 64
    /// sampled transitions, every one relabelled with all its `future` candidates, scored by
    /// `QAgent::td_errors` (elements: scored (transition, candidate) pairs; candidates with
    /// the previous candidate's goal share a pair and are not counted). The replay holds
    /// random play. Hidden [64, 64] and [256, 256]. `gemm_peak` is faer's f32 GEMM at
    /// 512 x 512 x 512 on one core (elements: multiply-adds), the peak the ranking's GEMMs
    /// are compared with: a pair costs `goal_len h1 + 2 (h1 h2 + h2 A)` multiply-adds
    /// (`W_g g`, then layers 2 and 3 for `s` and `s'`), plus `2 obs_len h1` per transition.
    pub fn bench(c: &mut Criterion) {
        let mut group = c.benchmark_group("relabel_rank");
        let mut env = registry::make_digit_flip(
            &"digitflip:9,4".parse().unwrap(),
            64,
            &EnvOptions::default(),
        )
        .unwrap();
        env.reset(5);
        let spec = env.spec().clone();
        let buffer = super::random_play_replay(&mut env, 9);
        let mut stream = Stream::new(StreamKey::new(&[9]));
        // k large: every transition is relabelled (k / (k + 1) ~ 1).
        let relabel = RelabelConfig {
            strategy: GoalStrategy::Future,
            k: 1_000_000,
            ..RelabelConfig::default()
        };
        let mut transitions = SampledTransitions::with_capacity(64);
        let mut candidates = CandidateBatch::with_capacity(64);
        buffer
            .sample_transitions(&mut stream, 64, &mut transitions)
            .unwrap();
        buffer
            .candidates(&transitions, &relabel, &mut stream, &mut candidates)
            .unwrap();
        let max_pairs = 64 * buffer.max_episode_len();
        let mut pairs = PairBatch::new(&buffer, Encoding::OneHot, 64, max_pairs).unwrap();
        buffer
            .fill_pairs(&transitions, &candidates, &mut pairs)
            .unwrap();
        let mut scores = vec![0f32; pairs.len()];
        eprintln!(
            "relabel_rank: {} candidates of 64 transitions, {} scored pairs",
            candidates.total(),
            pairs.len()
        );
        for (hidden, sparse) in [
            (vec![64usize, 64], false),
            (vec![64usize, 64], true),
            (vec![256, 256], false),
            (vec![256, 256], true),
        ] {
            let config = DqnConfig {
                hidden: hidden.clone(),
                ..DqnConfig::default()
            };
            let input = QInput {
                lens: spec.one_hot,
                sparse,
            };
            let mut agent = QAgent::new(&config, input, 2, 64, 0).unwrap();
            agent.reserve_pair_scoring(64, max_pairs);
            group.throughput(Throughput::Elements(pairs.len() as u64));
            let layer = if sparse { "sparse" } else { "dense" };
            let label = format!("{hidden:?}/{layer}").replace(' ', "");
            group.bench_function(BenchmarkId::new("td_errors", label), |b| {
                b.iter(|| agent.td_errors(&pairs, &mut scores).unwrap())
            });
        }
        let size = 512;
        let (a, b_matrix) = (
            Mat::<f32>::full(size, size, 0.5),
            Mat::<f32>::full(size, size, 0.25),
        );
        let mut out = Mat::<f32>::zeros(size, size);
        group.throughput(Throughput::Elements((size * size * size) as u64));
        group.bench_function("gemm_peak/512", |b| {
            b.iter(|| {
                matmul(
                    out.as_mut(),
                    Accum::Replace,
                    a.as_ref(),
                    b_matrix.as_ref(),
                    1.0,
                    Par::Seq,
                )
            })
        });
        group.finish();
    }
}

#[cfg(feature = "python")]
mod physics_bridge {
    use criterion::{BenchmarkId, Criterion, Throughput};
    use igoal::bench::{ACTION_BATCHES, random_actions};
    use igoal::env::registry::{self, EnvOptions};
    use igoal::env::{BatchEnv, ClevrPlay, ClevrPlayConfig};
    use igoal::physics::{Backend, KernelConfig, RawKernelLoop};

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
            let mut env =
                registry::make_clevr_play(&"clevr-play".parse().unwrap(), num_envs, &options)
                    .unwrap();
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

mod first_layer {
    use criterion::{BenchmarkId, Criterion, Throughput};
    use igoal::nn::{Gradients, Mlp, Workspace};
    use igoal::rng::{Stream, StreamKey};

    /// DigitFlip(n, r)'s one-hot input blocks without an adversary: n digits, the cursor,
    /// the goal's n digits.
    fn blocks(n: usize, r: usize) -> Vec<usize> {
        let mut blocks = vec![r + 1; n];
        blocks.push(n);
        blocks.extend(vec![r + 1; n]);
        blocks
    }

    /// The first layer dense (faer GEMM) against sparse (gather-sum, scatter-add) on random
    /// one-hot rows of DigitFlip(9,3) (81 inputs, 19 ones) and (9,9) (189, 19): a Double DQN
    /// update's training forward over `[s; s']` (128 rows) and its backward over `s`.
    pub fn bench(c: &mut Criterion) {
        let mut group = c.benchmark_group("first_layer");
        for (n, r) in [(9usize, 3usize), (9, 9)] {
            let blocks = blocks(n, r);
            let input: usize = blocks.iter().sum();
            let network = Mlp::new(&[input, 64, 64, 2], 0).unwrap();
            let batch = 128;
            let mut stream = Stream::new(StreamKey::new(&[5]));
            let mut rows = vec![0.0f32; batch * input];
            for row in rows.chunks_exact_mut(input) {
                let mut offset = 0;
                for &block in &blocks {
                    row[offset + stream.below(block as u64) as usize] = 1.0;
                    offset += block;
                }
            }
            let q_gradient = vec![0.01f32; batch / 2 * 2];
            for sparse in [false, true] {
                let layer = if sparse { "sparse" } else { "dense" };
                let mut workspace = Workspace::new(&network, batch);
                workspace.set_sparse_input(sparse);
                let mut gradients = Gradients::new(&network);
                group.throughput(Throughput::Elements(1));
                let name = format!("digitflip:{n},{r}/[64,64]/{layer}");
                group.bench_function(BenchmarkId::new(format!("{name}/forward"), batch), |b| {
                    b.iter(|| network.forward_into(&rows, batch, &mut workspace)[0])
                });
                group.bench_function(
                    BenchmarkId::new(format!("{name}/forward+backward"), batch),
                    |b| {
                        b.iter(|| {
                            network.forward_into(&rows, batch, &mut workspace);
                            network.backward(&rows, &mut workspace, &q_gradient, &mut gradients);
                        })
                    },
                );
            }
        }
        group.finish();
    }
}

/// A build without the `python` feature has no bridge to measure.
#[cfg(not(feature = "python"))]
mod physics_bridge {
    pub fn bench(_: &mut criterion::Criterion) {
        eprintln!("physics_bridge: skipped (igoal built without the `python` feature)");
    }
}

criterion_group! {
    name = benches;
    config = criterion::Criterion::default()
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    targets = env_step::bench, learning::bench, relabel_rank::bench, first_layer::bench, physics_bridge::bench
}
criterion_main!(benches);
