//! Stepping allocates nothing after construction, with one thread or two, on a team or
//! on rayon. A counting
//! global allocator in its own test binary (so no other test allocates concurrently).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use igoal::env::parallel::Team;
use igoal::env::registry::{self, EnvOptions};
use igoal::env::{AdversaryKind, BatchEnv};
use igoal::with_discrete_env;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call to the system allocator unchanged; only counts them.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Who runs the parallel passes.
#[derive(Clone, Copy, Debug)]
enum Threads {
    Team(usize),
    Rayon(usize),
}

#[test]
fn stepping_allocates_nothing() {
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
            adversary,
            ..EnvOptions::default()
        };
        let mut env = registry::make(id, 5000, &options).unwrap();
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
