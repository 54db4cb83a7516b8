//! The runners of `env::parallel`: a team and rayon run the same chunks, each exactly once;
//! a panic in any chunk resumes on the caller after the others finished; nested passes run
//! inline; an idle team parks and wakes again.
//!
//! ```text
//! let team = Team::new(2)?;
//! team.install(|| env.step(&actions))?;   // chunk 0 here, chunk 1 on the worker
//! ```

use std::panic::{self, AssertUnwindSafe};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use igoal::env::parallel::{
    CHUNK_ENVS, MAX_TEAM_THREADS, SPIN, Team, chunk_len, current_threads, for_each_row_chunk,
};

use crate::common::{Threads, run_on};

/// Fills `num_envs` rows of `row_len` with their env index on `threads`; checks every row
/// and returns the sorted chunk starts the pass used.
fn check_pass(threads: Threads, num_envs: usize, row_len: usize) -> Vec<usize> {
    let mut rows = vec![usize::MAX; num_envs * row_len];
    let starts = Mutex::new(Vec::new());
    run_on(threads, || {
        for_each_row_chunk(&mut rows, row_len, &|chunk, first| {
            starts.lock().unwrap().push(first);
            for (offset, row) in chunk.chunks_exact_mut(row_len).enumerate() {
                row.fill(first + offset);
            }
        })
    });
    for (env, row) in rows.chunks_exact(row_len).enumerate() {
        assert!(
            row.iter().all(|&id| id == env),
            "{threads:?}, {num_envs} envs: row {env} is {row:?}"
        );
    }
    let mut starts = starts.into_inner().unwrap();
    starts.sort_unstable();
    starts
}

#[test]
fn every_env_once_in_the_same_chunks_on_a_team_and_on_rayon() {
    for threads in 1..=4 {
        for num_envs in [0, 1, 63, 1024, 1025, 2048, 3000, 4096, 5000, 65537] {
            for row_len in [1, 3] {
                let len = chunk_len(num_envs, threads);
                let expected: Vec<usize> = if num_envs <= len {
                    vec![0]
                } else {
                    (0..num_envs).step_by(len).collect()
                };
                assert!(expected.len() <= threads);
                let team = check_pass(Threads::Team(threads), num_envs, row_len);
                let rayon = check_pass(Threads::Rayon(threads), num_envs, row_len);
                assert_eq!(team, expected, "team of {threads}, {num_envs} envs");
                assert_eq!(rayon, expected, "rayon pool of {threads}, {num_envs} envs");
            }
        }
    }
}

#[test]
fn chunks_are_even_aligned_and_not_too_small() {
    assert_eq!(chunk_len(4096, 2), 2048);
    assert_eq!(chunk_len(3000, 2), 1536);
    assert_eq!(chunk_len(65536, 3), 21888);
    assert_eq!(chunk_len(1500, 2), CHUNK_ENVS);
    assert_eq!(chunk_len(10, 1), CHUNK_ENVS);
}

#[test]
fn impossible_team_sizes_are_refused() {
    for threads in [0, MAX_TEAM_THREADS + 1] {
        let error = Team::new(threads).err().expect("refused").to_string();
        assert!(error.contains(&format!("{threads} threads")), "{error}");
    }
}

/// Runs a two-chunk pass on `team` where chunk 0 (always the caller's) waits until chunk 1
/// has started, so that chunk 1 runs on the worker; `chunk_one` is chunk 1's body.
fn pass_with_worker_chunk(team: &Team, chunk_zero: impl Fn() + Sync, chunk_one: impl Fn() + Sync) {
    let started = AtomicBool::new(false);
    let mut rows = vec![0u8; 2 * CHUNK_ENVS];
    team.install(|| {
        for_each_row_chunk(&mut rows, 1, &|_, first| {
            if first == 0 {
                let deadline = Instant::now() + Duration::from_secs(20);
                while !started.load(Ordering::Acquire) {
                    assert!(
                        Instant::now() < deadline,
                        "the worker never claimed chunk 1"
                    );
                    std::thread::yield_now();
                }
                chunk_zero();
            } else {
                started.store(true, Ordering::Release);
                chunk_one();
            }
        })
    });
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_default()
}

#[test]
fn a_worker_panic_resumes_on_the_caller_and_the_team_stays_usable() {
    let team = Team::new(2).unwrap();
    let caller_done = AtomicBool::new(false);
    let result = panic::catch_unwind(AssertUnwindSafe(|| {
        pass_with_worker_chunk(
            &team,
            || caller_done.store(true, Ordering::Relaxed),
            || panic!("chunk 1 failed"),
        )
    }));
    let payload = result.expect_err("the worker's panic reaches the caller");
    assert_eq!(panic_message(&*payload), "chunk 1 failed");
    assert!(
        caller_done.load(Ordering::Relaxed),
        "the caller's chunk ran"
    );
    // The same team runs the next pass normally.
    let ran = AtomicUsize::new(0);
    pass_with_worker_chunk(
        &team,
        || {
            ran.fetch_add(1, Ordering::Relaxed);
        },
        || {
            ran.fetch_add(1, Ordering::Relaxed);
        },
    );
    assert_eq!(ran.load(Ordering::Relaxed), 2);
}

#[test]
fn a_caller_panic_waits_for_the_workers_chunks() {
    let team = Team::new(2).unwrap();
    let worker_done = AtomicBool::new(false);
    let result = panic::catch_unwind(AssertUnwindSafe(|| {
        pass_with_worker_chunk(
            &team,
            || panic!("chunk 0 failed"),
            || {
                std::thread::sleep(Duration::from_millis(20));
                worker_done.store(true, Ordering::Release);
            },
        )
    }));
    let payload = result.expect_err("the caller's panic resumes");
    assert_eq!(panic_message(&*payload), "chunk 0 failed");
    assert!(
        worker_done.load(Ordering::Acquire),
        "the caller unwound before the worker's chunk finished"
    );
}

#[test]
fn nested_passes_run_inline_without_deadlock() {
    let team = Team::new(2).unwrap();
    let mut outer = vec![0usize; 2 * CHUNK_ENVS];
    team.install(|| {
        assert_eq!(current_threads(), 2);
        for_each_row_chunk(&mut outer, 1, &|rows, first| {
            // Inside a chunk, on the caller or the worker: one thread, one chunk.
            assert_eq!(current_threads(), 1);
            let mut inner = vec![0usize; 3 * CHUNK_ENVS];
            for_each_row_chunk(&mut inner, 1, &|inner_rows, inner_first| {
                assert_eq!((inner_first, inner_rows.len()), (0, 3 * CHUNK_ENVS));
            });
            // A team of its own inside a chunk runs its passes.
            let nested = Team::new(2).unwrap();
            let starts = nested.install(|| {
                let starts = Mutex::new(Vec::new());
                for_each_row_chunk(&mut inner, 1, &|_, inner_first| {
                    starts.lock().unwrap().push(inner_first)
                });
                starts.into_inner().unwrap().len()
            });
            assert_eq!(starts, 2);
            // Rayon inside a chunk: its pool's workers run the pass.
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(2)
                .build()
                .unwrap();
            pool.install(|| for_each_row_chunk(&mut inner, 1, &|_, _| {}));
            for (offset, id) in rows.iter_mut().enumerate() {
                *id = first + offset;
            }
        });
        // Installs nest and restore the outer runner.
        Team::new(3)
            .unwrap()
            .install(|| assert_eq!(current_threads(), 3));
        assert_eq!(current_threads(), 2);
    });
    assert!(outer.iter().enumerate().all(|(index, &id)| index == id));
    // A team installed on a rayon worker, and rayon inside a team.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        assert_eq!(check_pass(Threads::Team(2), 5000, 2).len(), 2);
    });
    team.install(|| assert_eq!(check_pass(Threads::Rayon(3), 5000, 1).len(), 3));
}

/// Runs `body` on a thread of its own and fails if it has not returned within `limit`: a
/// lost wake-up fails the test instead of hanging it.
fn within(limit: Duration, what: &str, body: impl FnOnce() + Send + 'static) {
    let (done, finished) = std::sync::mpsc::channel();
    let runner = std::thread::spawn(move || {
        body();
        let _ = done.send(());
    });
    match finished.recv_timeout(limit) {
        Ok(()) => runner.join().unwrap(),
        // The body panicked: its panic is the failure.
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
            std::panic::resume_unwind(runner.join().unwrap_err())
        }
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
            panic!("{what}: still waiting after {limit:?} (a lost wake-up?)")
        }
    }
}

#[test]
fn an_idle_team_parks_and_wakes_and_a_waiting_caller_is_woken() {
    within(Duration::from_secs(60), "parking and waking", || {
        let team = Team::new(2).unwrap();
        for round in 0..3 {
            // Longer than the spin: the worker has parked and the next pass must wake it.
            std::thread::sleep(SPIN * 20);
            let ran = AtomicUsize::new(0);
            let count = || {
                ran.fetch_add(1, Ordering::Relaxed);
            };
            pass_with_worker_chunk(&team, count, count);
            assert_eq!(ran.into_inner(), 2, "round {round}: both chunks ran once");
            // The worker's chunk outlasts the caller's spin: the caller parks until woken,
            // and returns only once the chunk is done.
            let finished = AtomicBool::new(false);
            let started = Instant::now();
            pass_with_worker_chunk(
                &team,
                || {},
                || {
                    std::thread::sleep(SPIN * 20);
                    finished.store(true, Ordering::Release);
                },
            );
            assert!(
                finished.load(Ordering::Acquire) && started.elapsed() >= SPIN * 20,
                "round {round}: the caller returned before the worker's chunk finished"
            );
        }
    });
}

#[test]
fn a_dropped_team_stops_its_workers() {
    for threads in [1, 2, 5] {
        let team = Team::new(threads).unwrap();
        assert_eq!(check_pass(Threads::Team(threads), 9000, 1).len(), threads);
        team.install(|| assert_eq!(current_threads(), threads));
        drop(team);
    }
}

/// `for_each_chunk_upto` cuts for at most its thread count, never more than the runner has.
#[test]
fn chunks_upto_a_thread_count() {
    use igoal::env::parallel::{SplitColumns, for_each_chunk_upto};
    struct Ids<'a>(&'a mut [usize]);
    impl SplitColumns for Ids<'_> {
        fn num_envs(&self) -> usize {
            self.0.len()
        }
        fn split_at(self, mid: usize) -> (Self, Self) {
            let (left, right) = self.0.split_at_mut(mid);
            (Ids(left), Ids(right))
        }
    }
    let num_envs = 8 * CHUNK_ENVS;
    for (threads, upto, chunks) in [
        (Threads::Rayon(4), 3, 3),
        (Threads::Rayon(4), usize::MAX, 4),
        (Threads::Team(4), 2, 2),
        (Threads::Team(2), 8, 2),
        (Threads::Team(3), 1, 1),
    ] {
        let mut ids = vec![usize::MAX; num_envs];
        let calls = AtomicUsize::new(0);
        run_on(threads, || {
            for_each_chunk_upto(Ids(&mut ids), 0, upto, &|chunk: Ids<'_>, first| {
                calls.fetch_add(1, Ordering::Relaxed);
                for (offset, id) in chunk.0.iter_mut().enumerate() {
                    *id = first + offset;
                }
            })
        });
        assert_eq!(calls.into_inner(), chunks, "{threads:?} up to {upto}");
        assert!(
            ids.iter().enumerate().all(|(env, &id)| env == id),
            "{threads:?}"
        );
    }
}
