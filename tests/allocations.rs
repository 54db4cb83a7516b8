//! Stepping allocates nothing after construction, with one thread or two, on a team or
//! on rayon; nor does learning, counted call by call: storing the env's steps
//! (`ReplayWriter::push_env_step`, episodes entering and evicting), sampling with HER, EHER
//! or CHER-RND relabelling, and the gradient step (`QAgent::update`, RND's). A counting
//! global allocator in its own test binary; its tests take turns ([`serial`]), so no other
//! test allocates concurrently even under `cargo test`'s threads.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard};

use igoal::algo::{DqnConfig, QAgent, QInput, Rnd, RndConfig};
use igoal::env::parallel::Team;
use igoal::env::registry::{self, EnvOptions};
use igoal::env::{AdversaryKind, BatchEnv, DigitFlip, DigitFlipConfig, Encoding};
use igoal::replay::{
    HindsightSampler, LearnerBatch, MixIn, RankedSelector, RelabelConfig, RelabelTiming,
    ReplayBuffer, ReplayConfig, ReplayWriter, SelectContext, StorageRelabeller, UniformSelector,
};
use igoal::rng::{Stream, StreamKey};
use igoal::with_discrete_env;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// The same count for the current thread only (const-initialised, no destructor: safe to
    /// touch from the allocator).
    static THIS_THREAD: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

fn count_this_thread() {
    let _ = THIS_THREAD.try_with(|count| count.set(count.get() + 1));
}

// SAFETY: forwards every call to the system allocator unchanged; only counts them.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        count_this_thread();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        count_this_thread();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Held by each test for its whole run: the counter is global.
fn serial() -> MutexGuard<'static, ()> {
    static TURN: Mutex<()> = Mutex::new(());
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// `work`'s result and the allocations made while it ran.
fn counting<T>(work: impl FnOnce() -> T) -> (T, usize) {
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    let result = work();
    (result, ALLOCATIONS.load(Ordering::SeqCst) - before)
}

/// [`counting`] for the calling thread's allocations only (work that stays on it).
fn counting_here<T>(work: impl FnOnce() -> T) -> (T, usize) {
    let before = THIS_THREAD.with(std::cell::Cell::get);
    let result = work();
    (result, THIS_THREAD.with(std::cell::Cell::get) - before)
}

/// Makes every worker of rayon's global pool run (and steal) a job: a worker's first steal
/// registers it with crossbeam's epoch collector, an allocation of rayon's that would
/// otherwise land in whichever measured call first spreads work on a loaded machine.
fn warm_global_pool() {
    rayon::broadcast(|_| std::hint::black_box(()));
}

/// Who runs the parallel passes.
#[derive(Clone, Copy, Debug)]
enum Threads {
    Team(usize),
    Rayon(usize),
}

#[test]
fn stepping_allocates_nothing() {
    let _turn = serial();
    for threads in [
        Threads::Team(1),
        Threads::Team(2),
        Threads::Rayon(1),
        Threads::Rayon(2),
    ] {
        match threads {
            Threads::Team(count) => {
                let team = Team::new(count).unwrap();
                check_steps(threads, &|body| team.install(body));
            }
            Threads::Rayon(count) => {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(count)
                    .build()
                    .unwrap();
                // Every worker's first steal registers it with crossbeam's epoch collector,
                // an allocation of rayon's, not ours. Under load a worker may not steal
                // during the warm-up steps, so make each one run a job (and steal it)
                // before measuring.
                pool.broadcast(|_| std::hint::black_box(()));
                check_steps(threads, &|body| pool.install(body));
            }
        }
    }
}

/// Steps every case inside `install` and counts the allocations of the measured steps.
fn check_steps(threads: Threads, install: &dyn Fn(&mut (dyn FnMut() + Send))) {
    for (id, adversary) in [
        ("digitflip:9,4", AdversaryKind::Random),
        ("digitflip:9,4", AdversaryKind::None),
        ("digitflip:40,200", AdversaryKind::Competent),
        ("bitflip:50", AdversaryKind::None),
        ("bitflip:200", AdversaryKind::None),
    ] {
        let options = EnvOptions {
            adversary: adversary.into(),
            ..EnvOptions::default()
        };
        let mut env = registry::make(&id.parse().unwrap(), 5000, &options).unwrap();
        let actions: Vec<Vec<u32>> = (0..4)
            .map(|k| (0..5000u32).map(|i| (i * 7 + k) % 2).collect())
            .collect();
        let mut states = vec![0u8; 5000 * env.spec().state_len];
        install(&mut || {
            with_discrete_env!(&mut env, env => {
                // Warm every thread and its thread-locals.
                for step in 0..50 {
                    env.step(&actions[step % 4]).unwrap();
                    env.write_states(&mut states);
                }
                env.reset(2);
                let before = ALLOCATIONS.load(Ordering::SeqCst);
                for step in 0..200 {
                    env.step(&actions[step % 4]).unwrap();
                    env.write_states(&mut states);
                }
                env.reset(3);
                let allocated = ALLOCATIONS.load(Ordering::SeqCst) - before;
                assert_eq!(allocated, 0, "{id} ({threads:?}): {allocated} allocations while stepping");
            }, _ => panic!("{id}: the discrete-env checks take u8 rows"))
        });
    }
}

/// The relabelling of a learner: the three algorithms' selectors and scorers.
#[derive(Clone, Copy, Debug)]
enum Algo {
    Her,
    Eher,
    CherRnd,
}

#[test]
fn storing_sampling_and_updating_allocate_nothing() {
    let _turn = serial();
    warm_global_pool();
    // DigitFlip(9, 4): 49-step episodes, so a batch has up to 64 x 49 candidate pairs.
    let num_envs = 32;
    let mut env = DigitFlip::new(DigitFlipConfig::new(9, 4), num_envs).unwrap();
    env.reset(1);
    let spec = env.spec().clone();
    // 500 steps of 32 envs are 16000 transitions: the ring wraps and evicts while counted.
    let replay = ReplayConfig {
        capacity: 6_000,
        ..ReplayConfig::default()
    };
    let mut buffer = ReplayBuffer::for_env(&env, &replay).unwrap();
    let mut writer = ReplayWriter::for_env(&env);
    let mut states = vec![0u8; num_envs * spec.state_len];
    let mut goals = vec![0u8; num_envs * spec.goal_len];
    let mut actions = vec![0u32; num_envs];
    let mut stream = Stream::new(StreamKey::new(&[2]));
    let mut pushed = 0;
    for step in 0..500 {
        env.write_states(&mut states);
        env.write_goals(&mut goals);
        actions
            .iter_mut()
            .for_each(|action| *action = stream.below(2) as u32);
        env.step(&actions).unwrap();
        let (stored, allocated) =
            counting(|| writer.push_env_step(&mut buffer, &env, &states, &goals, &actions));
        stored.unwrap();
        if step >= 10 {
            pushed += allocated;
        }
    }
    assert!(
        buffer.episodes_added() as usize > buffer.num_episodes(),
        "nothing was evicted"
    );
    assert_eq!(
        pushed, 0,
        "push_env_step: {pushed} allocations in 490 steps"
    );
    let encoding = Encoding::OneHot;
    let config = DqnConfig {
        encoding,
        relabel: RelabelConfig {
            mu: MixIn::Constant(0.5),
            ..RelabelConfig::default()
        },
        ..DqnConfig::default()
    };
    let batch_size = config.batch_size;
    let max_pairs = batch_size * buffer.max_episode_len();
    for (algo, sparse) in [
        (Algo::Her, true),
        (Algo::Eher, true),
        (Algo::CherRnd, true),
        (Algo::Her, false),
        (Algo::Eher, false),
    ] {
        // As the Trainer builds them (one-hot rows: the sparse first layer), and dense.
        let input = QInput {
            lens: spec.one_hot,
            sparse,
        };
        let mut agent = QAgent::new(&config, input, spec.num_actions, num_envs, 3).unwrap();
        agent.reserve_pair_scoring(batch_size, max_pairs);
        let mut sampler = HindsightSampler::new(config.relabel, batch_size).unwrap();
        let mut batch = LearnerBatch::new(&buffer, encoding, batch_size).unwrap();
        let (k, mu) = (config.relabel.k, config.relabel.mu);
        let mut selector = RankedSelector::new(&buffer, encoding, batch_size, k, mu).unwrap();
        let mut rnd = Rnd::new(&RndConfig::default(), spec.one_hot.input(), max_pairs, 3).unwrap();
        let mut replay_stream = Stream::new(StreamKey::new(&[4]));
        // Allocations of the measured steps: sampling, the DQN update, RND's update.
        let (mut sampled, mut updated, mut observed) = (0, 0, 0);
        for step in 0..250 {
            let measured = step >= 50;
            let (filled, allocated) = counting(|| match algo {
                Algo::Her => sampler.sample_with(
                    &buffer,
                    &mut replay_stream,
                    &mut UniformSelector,
                    &mut SelectContext::unscored(),
                    &mut batch,
                ),
                Algo::Eher => sampler.sample_with(
                    &buffer,
                    &mut replay_stream,
                    &mut selector,
                    &mut SelectContext {
                        progress: 0.5,
                        scorer: Some(&mut agent),
                    },
                    &mut batch,
                ),
                Algo::CherRnd => sampler.sample_with(
                    &buffer,
                    &mut replay_stream,
                    &mut selector,
                    &mut SelectContext {
                        progress: 0.5,
                        scorer: Some(&mut rnd),
                    },
                    &mut batch,
                ),
            });
            filled.unwrap();
            sampled += if measured { allocated } else { 0 };
            let (td, allocated) = counting(|| agent.update(&config, &batch, step));
            assert!(td.unwrap().is_finite());
            updated += if measured { allocated } else { 0 };
            if let Algo::CherRnd = algo {
                let (result, allocated) = counting(|| rnd.observe_batch(&batch));
                result.unwrap();
                observed += if measured { allocated } else { 0 };
            }
        }
        assert_eq!(
            (sampled, updated, observed),
            (0, 0, 0),
            "{algo:?} (sparse {sparse}): allocations in 200 learner steps (sampling, \
             QAgent::update, RND update)"
        );
        if let Algo::Eher | Algo::CherRnd = algo {
            let stats = selector.take_stats();
            assert!(
                stats.ranked > 0 && stats.scored_pairs > 0,
                "{algo:?}: {stats:?}"
            );
        }
    }
}

/// Storage-time relabelling (`relabel.when = "episode-end"`) as the trainer runs it: push a
/// step, store its finished episodes with HER's or Algorithm 1's copies (evicting whole
/// episodes from a full ring), sample a batch, update.
#[test]
fn storing_copies_at_episode_end_and_sampling_them_allocate_nothing() {
    let _turn = serial();
    warm_global_pool();
    let num_envs = 32;
    let mut env = DigitFlip::new(DigitFlipConfig::new(9, 4), num_envs).unwrap();
    let spec = env.spec().clone();
    let capacity = 20_000;
    let replay = ReplayConfig {
        capacity,
        ..ReplayConfig::default()
    };
    let config = DqnConfig {
        relabel: RelabelConfig {
            mu: MixIn::Constant(0.5),
            when: RelabelTiming::EpisodeEnd,
            ..RelabelConfig::default()
        },
        ..DqnConfig::default()
    };
    let (k, mu, batch_size) = (config.relabel.k, config.relabel.mu, config.batch_size);
    for ranked in [false, true] {
        env.reset(1);
        let mut buffer = ReplayBuffer::for_env(&env, &replay).unwrap();
        let mut writer = ReplayWriter::for_env(&env);
        let chunk = buffer.max_episode_len().max(64);
        let mut stored =
            StorageRelabeller::new(config.relabel, capacity, chunk, batch_size).unwrap();
        let input = QInput {
            lens: spec.one_hot,
            sparse: true,
        };
        let mut agent = QAgent::new(&config, input, spec.num_actions, num_envs, 3).unwrap();
        agent.reserve_pair_scoring(chunk, chunk * buffer.max_episode_len());
        let mut selector = RankedSelector::new(&buffer, Encoding::OneHot, chunk, k, mu).unwrap();
        let mut batch = LearnerBatch::new(&buffer, Encoding::OneHot, batch_size).unwrap();
        let mut states = vec![0u8; num_envs * spec.state_len];
        let mut goals = vec![0u8; num_envs * spec.goal_len];
        let mut actions = vec![0u32; num_envs];
        let mut stream = Stream::new(StreamKey::new(&[5]));
        let mut allocations = 0;
        for step in 0..400 {
            env.write_states(&mut states);
            env.write_goals(&mut goals);
            actions
                .iter_mut()
                .for_each(|action| *action = stream.below(2) as u32);
            env.step(&actions).unwrap();
            let (result, allocated) = counting(|| {
                let from = buffer.next_episode_id();
                writer.push_env_step(&mut buffer, &env, &states, &goals, &actions)?;
                if ranked {
                    let mut context = SelectContext {
                        progress: 0.5,
                        scorer: Some(&mut agent),
                    };
                    stored.store_episodes(
                        &mut buffer,
                        from,
                        &mut stream,
                        &mut selector,
                        &mut context,
                    )?;
                } else {
                    stored.store_episodes(
                        &mut buffer,
                        from,
                        &mut stream,
                        &mut UniformSelector,
                        &mut SelectContext::unscored(),
                    )?;
                }
                if stored.len() >= batch_size {
                    stored.sample(&buffer, &mut stream, &mut batch)?;
                    agent.update(&config, &batch, step)?;
                }
                Ok::<_, igoal::Error>(())
            });
            result.unwrap();
            if step >= 60 {
                allocations += allocated;
            }
        }
        assert!(
            buffer.episodes_added() as usize > buffer.num_episodes() && stored.len() > capacity / 2,
            "nothing was evicted"
        );
        assert_eq!(
            allocations, 0,
            "ranked {ranked}: {allocations} allocations storing, sampling and updating"
        );
    }
}

#[test]
fn a_pool_adversary_acts_without_allocating() {
    use igoal::algo::{Draw, FrozenPolicy, PolicyPool, PoolAdversary};
    use igoal::env::{AdversaryPolicy, MirroredBatch, RowCodec};
    use igoal::nn::Mlp;
    let _turn = serial();
    let num_envs = 512;
    let env = registry::make_digit_flip(
        &"digitflip:5,3".parse().unwrap(),
        num_envs,
        &EnvOptions::default(),
    )
    .unwrap();
    let codec = env.codec();
    let input = codec.encoded_len(Encoding::OneHot).input();
    let (mut states, mut goals) = (
        vec![0u8; num_envs * codec.state_len()],
        vec![0u8; num_envs * codec.goal_len()],
    );
    env.write_states(&mut states);
    env.write_goals(&mut goals);
    let active = vec![true; num_envs];
    for draw in [Draw::Latest, Draw::PerEpisode] {
        let members = (0..3)
            .map(|seed| {
                let network = Mlp::new(&[input, 64, 64, 2], seed).unwrap();
                FrozenPolicy::freeze(&network, Encoding::OneHot, format!("member {seed}"))
            })
            .collect();
        let mut adversary = PoolAdversary::<u8>::new(PolicyPool::new(members), draw, 7, 2);
        let mut actions = vec![0u32; num_envs];
        let mut act = |step: u32| {
            // Episodes turn over at different steps per env, so per-episode draws regroup
            // the envs (other group sizes) as the steps go on.
            let episodes: Vec<u32> = (0..num_envs as u32).map(|env| (step + env) / 7).collect();
            let batch = MirroredBatch {
                states: &states,
                goals: &goals,
                active: &active,
                episodes: &episodes,
                codec,
            };
            counting_here(|| adversary.act(&batch, &mut actions).unwrap()).1
        };
        // On a one-thread team, so that everything `act` does runs on this thread, and only
        // this thread's allocations are counted (other threads of the test process allocate
        // now and then, whatever this code does).
        let team = Team::new(1).unwrap();
        let allocations: usize = team.install(|| {
            // Warm-up: the first acts size every buffer (and each team thread's own).
            for step in 0..10 {
                act(step);
            }
            // Only `act` is counted, not the episode numbers built for it.
            (10..210).map(&mut act).sum()
        });
        assert_eq!(
            allocations, 0,
            "{draw:?}: {allocations} allocations in 200 acts"
        );
    }
}

/// CLEVR-Play: the language-goal batches (masks, triples made true, goal rewards), and the
/// low-level and high-level envs stepping on the C engine. Counted: Rust's allocations on
/// every thread. The kernels' own work inside the interpreter uses Python's allocator,
/// which this does not see; the bridge around it (the columns, the arrays it lends the
/// kernel, the high level's low-level moves) allocates nothing after construction but the
/// low level's one rayon job per step.
#[cfg(feature = "python")]
#[test]
fn clevr_play_language_batches_and_steps_allocate_only_the_draw_ahead_job() {
    use igoal::env::clevr_play::STATE_LEN;
    use igoal::env::language::{self, Triple, TripleMask};
    let _turn = serial();
    warm_global_pool();
    let rows = 512;
    let scene = |salt: usize| -> Vec<f32> {
        (0..rows * STATE_LEN)
            .map(|i| ((i * 37 + salt) % 101) as f32 / 101.0 * 1.2 - 0.6)
            .collect()
    };
    let (before, after) = (scene(0), scene(13));
    let goals: Vec<Triple> = (0..rows).map(|i| Triple::ALL[i * 7 % 80]).collect();
    let mut masks = vec![TripleMask::EMPTY; rows];
    let mut rewards = vec![0f32; rows];
    let mut language_batches = || {
        language::masks(&after, &mut masks);
        language::became_true(&before, &after, &mut masks);
        language::goal_rewards(&after, &goals, &mut rewards);
    };
    language_batches();
    let ((), allocated) = counting(&mut language_batches);
    assert_eq!(
        allocated, 0,
        "{allocated} allocations in the language batches"
    );
    assert!(
        masks.iter().any(|mask| !mask.is_empty()),
        "the scenes hold no triple"
    );

    let venv = igoal::physics::python::venv_path(None);
    if let Err(error) = igoal::physics::python::site_packages(&venv, 3, 11) {
        eprintln!("skipping the CLEVR-Play env steps: no physics venv: {error}");
        return;
    }
    // The low level runs its next resets' draws beside each kernel call, a rayon job: one
    // small allocation of rayon's per lockstep step, nothing else. The high level's kernel
    // calls (25 per push) have nothing beside them and allocate nothing.
    for (id, per_step) in [("clevr-play", 1), ("clevr-play:language", 0)] {
        let mut env = registry::make(&id.parse().unwrap(), 64, &EnvOptions::default()).unwrap();
        let num_actions = env.spec().num_actions as u32;
        let actions: Vec<Vec<u32>> = (0..4)
            .map(|k| (0..64u32).map(|i| (i * 7 + k) % num_actions).collect())
            .collect();
        igoal::with_env!(&mut env, env => {
            env.reset(1);
            for step in 0..20 {
                env.step(&actions[step % 4]).unwrap();
            }
            let ((), allocated) = counting(|| {
                for step in 0..30 {
                    env.step(&actions[step % 4]).unwrap();
                }
            });
            assert_eq!(allocated, 30 * per_step, "{id}: {allocated} allocations in 30 steps");
        });
    }
}
