//! Helpers shared by the test modules.

use igoal::env::parallel::Team;
use igoal::env::registry::{self, AnyEnv, EnvOptions};
use igoal::env::{AdversaryKind, BatchEnv};
use igoal::rng::{StreamKey, uniform_below};
use igoal::with_discrete_env;

/// Every env configuration the contract suite runs over: each registered family, both the
/// one-word fast path and the multi-word general path of DigitFlip, every built-in
/// adversary.
pub fn contract_cases() -> Vec<(&'static str, EnvOptions)> {
    let with = |adversary: AdversaryKind| EnvOptions {
        adversary: adversary.into(),
        ..EnvOptions::default()
    };
    vec![
        ("digitflip:4,2", with(AdversaryKind::None)),
        ("digitflip:5,3", with(AdversaryKind::Random)),
        ("digitflip:9,4", with(AdversaryKind::Competent)),
        ("digitflip:9,4", with(AdversaryKind::None)),
        ("digitflip:1,1", with(AdversaryKind::Random)),
        ("digitflip:20,9", with(AdversaryKind::Competent)),
        ("digitflip:64,254", with(AdversaryKind::Random)),
        ("bitflip:8", with(AdversaryKind::None)),
        ("bitflip:50", with(AdversaryKind::None)),
        ("bitflip:130", with(AdversaryKind::None)),
    ]
}

/// Everything observable about a run, step by step.
#[derive(Debug, PartialEq)]
pub struct Trajectory<E = u8> {
    pub states: Vec<E>,
    pub goals: Vec<E>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub final_states: Vec<E>,
}

/// Uniform random actions for one lockstep step, a pure function of (seed, step).
pub fn random_actions(num_envs: usize, num_actions: usize, seed: u64, step: usize) -> Vec<u32> {
    let key = StreamKey::new(&[seed, step as u64, 0x7E57]);
    (0..num_envs)
        .map(|env| uniform_below(key.draw(env as u64), num_actions as u64) as u32)
        .collect()
}

/// Resets with `seed`, steps `steps` times with random actions, and records everything.
pub fn record<B: BatchEnv>(env: &mut B, seed: u64, steps: usize) -> Trajectory<B::Element> {
    let n = env.num_envs();
    let spec = env.spec().clone();
    env.reset(seed);
    let mut trajectory = Trajectory {
        states: vec![],
        goals: vec![],
        rewards: vec![],
        terminated: vec![],
        truncated: vec![],
        final_states: vec![],
    };
    let mut states = vec![B::Element::default(); n * spec.state_len];
    let mut goals = vec![B::Element::default(); n * spec.goal_len];
    for step in 0..steps {
        let actions = random_actions(n, spec.num_actions, seed, step);
        env.step(&actions).expect("valid actions step");
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        trajectory.states.extend_from_slice(&states);
        trajectory.goals.extend_from_slice(&goals);
        trajectory.rewards.extend_from_slice(env.rewards());
        trajectory.terminated.extend_from_slice(env.terminated());
        trajectory.truncated.extend_from_slice(env.truncated());
        for (index, row) in env.final_states().chunks_exact(spec.state_len).enumerate() {
            if env.terminated()[index] || env.truncated()[index] {
                trajectory.final_states.extend_from_slice(row);
            }
        }
    }
    trajectory
}

/// Who runs the parallel passes of a run: a team or a rayon pool of that many threads.
#[derive(Clone, Copy, Debug)]
pub enum Threads {
    Team(usize),
    Rayon(usize),
}

/// Runs `body` with `threads` running its parallel passes.
pub fn run_on<R: Send>(threads: Threads, body: impl FnOnce() -> R + Send) -> R {
    match threads {
        Threads::Team(count) => Team::new(count).unwrap().install(body),
        Threads::Rayon(count) => rayon::ThreadPoolBuilder::new()
            .num_threads(count)
            .build()
            .unwrap()
            .install(body),
    }
}

/// Builds a registered env and records a run on `threads`.
pub fn record_id(
    id: &str,
    options: &EnvOptions,
    num_envs: usize,
    seed: u64,
    steps: usize,
    threads: Threads,
) -> Trajectory {
    let mut env = registry::make(&id.parse().unwrap(), num_envs, options).unwrap();
    run_on(
        threads,
        || with_discrete_env!(&mut env, env => record(env, seed, steps), _ => not_discrete(id)),
    )
}

/// The discrete-env checks take `u8` rows; CLEVR-Play (f32 rows) has its own module. (Named
/// by `with_discrete_env!`'s physics arm, which a build without `python` does not have.)
#[cfg_attr(not(feature = "python"), allow(dead_code))]
pub fn not_discrete(id: &str) -> ! {
    panic!("{id}: the discrete-env checks take u8 rows; CLEVR-Play has its own tests")
}

pub fn make(id: &str, num_envs: usize, options: &EnvOptions) -> AnyEnv {
    registry::parse(id)
        .and_then(|parsed| registry::make(&parsed, num_envs, options))
        .unwrap_or_else(|error| panic!("{id}: {error}"))
}

/// A sweep file's base and run config keys for trials (or runs) of a few hundred env steps:
/// 2 seeds of 600 steps on DigitFlip(4,2), 4 envs, one hidden layer of 32.
pub const TINY: &str = r#"
base = "her-easy-4-2"
seeds = 2
steps = 600
num_envs = 4

[dqn]
buffer_size = 20000
learning_starts = 100
hidden = [32]

[eval]
interval = 200
episodes = 20
"#;

/// Steps `env` `steps` lockstep steps with uniformly random actions from `stream`, pushing
/// each into `buffer` through `writer` (as the crate doc of `igoal::replay` fills one).
pub fn fill_randomly(
    env: &mut igoal::env::DigitFlip,
    buffer: &mut igoal::replay::ReplayBuffer<u8>,
    writer: &mut igoal::replay::ReplayWriter<u8>,
    steps: usize,
    stream: &mut igoal::rng::Stream,
) {
    let spec = env.spec().clone();
    let num_envs = env.num_envs();
    let mut states = vec![0u8; num_envs * spec.state_len];
    let mut goals = vec![0u8; num_envs * spec.goal_len];
    let mut actions = vec![0u32; num_envs];
    for _ in 0..steps {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        for action in &mut actions {
            *action = stream.below(spec.num_actions as u64) as u32;
        }
        env.step(&actions).unwrap();
        writer
            .push_env_step(buffer, env, &states, &goals, &actions)
            .unwrap();
    }
}
