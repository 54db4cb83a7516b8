//! Splitting a batch's columns over threads.
//!
//! An env kernel is a function over an index range of its columns. Each env type bundles the
//! mutable slices of its columns in a struct that implements [`SplitColumns`];
//! [`for_each_chunk`] cuts such a bundle into at most one chunk per thread and calls the
//! kernel on each. The chunk boundaries are a function of the batch size and the thread
//! count only ([`chunk_len`]), and envs never interact, so the result is the same whatever
//! the thread count and whoever runs the chunks. Nothing here allocates after a [`Team`] is
//! built.
//!
//! Who runs the chunks depends on the calling thread:
//!
//! | calling thread | runner | cost of one parallel pass |
//! |---|---|---|
//! | inside [`Team::install`] | the team: the caller runs chunk 0, worker `i` chunk `i` | a few hundred nanoseconds |
//! | inside a chunk (a team worker, or the caller during its chunk) | inline: one chunk | none |
//! | anywhere else | rayon: one task per thread of the current pool | a join and a steal, 1-2 us each |
//!
//! A lockstep step of 4096 DigitFlip envs takes a few microseconds on one core, so rayon's
//! join, steal and wake-up (the idle worker yields and sleeps between steps) would eat most
//! of what a second thread gains; a [`Team`] keeps its workers spinning on an epoch counter
//! for a bounded time ([`SPIN`]) and then parks them, so a busy team answers in a few
//! hundred nanoseconds and an idle one burns no core. Nested parallel calls (a kernel that
//! itself calls [`for_each_chunk`]) run inline, so nothing waits on a thread that is waiting
//! for it.
//!
//! ```
//! use igoal::env::parallel::{Team, for_each_row_chunk};
//! let team = Team::new(2).unwrap();
//! let mut ids = vec![0usize; 5000];
//! team.install(|| {
//!     for_each_row_chunk(&mut ids, 1, &|rows, first| {
//!         for (offset, id) in rows.iter_mut().enumerate() {
//!             *id = first + offset;
//!         }
//!     })
//! });
//! assert!(ids.iter().enumerate().all(|(index, &id)| index == id));
//! ```

use std::any::Any;
use std::cell::{Cell, UnsafeCell};
use std::marker::PhantomData;
use std::mem::MaybeUninit;
use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::{self, JoinHandle, Thread};
use std::time::{Duration, Instant};

use crate::error::{Error, Result};

/// The smallest chunk, in envs: below it a split costs more than a second thread gains
/// (rayon's join is about a microsecond; a team's dispatch a few hundred nanoseconds, about
/// what 150 DigitFlip env-steps cost).
pub const CHUNK_ENVS: usize = 1024;

/// Chunk lengths are multiples of this many envs, so that two threads never write the same
/// cache line of a one-byte column (64 envs) or of a four-byte one (16 envs).
pub const CHUNK_ALIGN: usize = 64;

/// The most threads a [`Team`] may have (one chunk each; the chunks are kept on the stack).
pub const MAX_TEAM_THREADS: usize = 64;

/// How long an idle team worker (or a caller waiting for its workers) waits before it
/// parks. Lockstep steps follow each other within microseconds, so a busy team never parks;
/// waking a parked worker costs a futex wake-up (tens of microseconds).
pub const SPIN: Duration = Duration::from_micros(50);

/// How much of [`SPIN`] is spent spinning on the core; the rest yields it between checks.
const SPIN_HOT: Duration = Duration::from_micros(5);

/// The chunk length [`for_each_chunk`] and [`for_each_row_chunk`] use for `num_envs` envs on
/// `threads` threads: an even share per thread, rounded up to [`CHUNK_ALIGN`], at least
/// [`CHUNK_ENVS`]. Chunk `i` covers envs `[i * len, min((i + 1) * len, num_envs))`.
pub fn chunk_len(num_envs: usize, threads: usize) -> usize {
    num_envs
        .div_ceil(threads.max(1))
        .next_multiple_of(CHUNK_ALIGN)
        .max(CHUNK_ENVS)
}

/// The number of threads a parallel pass on this thread would use: the installed team's,
/// 1 inside a chunk, else the current rayon pool's.
pub fn current_threads() -> usize {
    match RUNNER.get() {
        // SAFETY: `Team::install` keeps the team borrowed for as long as `RUNNER` names it.
        Runner::Team(team) => unsafe { &*team }.threads(),
        Runner::Inline => 1,
        Runner::Rayon => rayon::current_num_threads(),
    }
}

/// The threads this machine offers (1 where unknown): the default thread count of the CLI.
pub fn available_threads() -> usize {
    thread::available_parallelism().map_or(1, |n| n.get())
}

/// The fewest threads [`max_threads`] allows, whatever the machine.
pub const MIN_THREAD_LIMIT: usize = 256;

/// The most threads [`rayon_pool`] starts: [`MIN_THREAD_LIMIT`], or the machine's
/// available parallelism where that is more. (Far more threads than cores only slow
/// training; 100000 of them exhaust the machine.)
pub fn max_threads() -> usize {
    available_threads().max(MIN_THREAD_LIMIT)
}

/// A rayon pool of `threads` threads (1 to [`max_threads`]), or an error saying why it
/// could not start.
pub fn rayon_pool(threads: usize) -> Result<rayon::ThreadPool> {
    if threads == 0 {
        return Err(Error::parameter("threads", "0 threads; use at least 1"));
    }
    let limit = max_threads();
    if threads > limit {
        return Err(Error::parameter(
            "threads",
            format!(
                "{threads} exceeds the limit of {limit} threads ({MIN_THREAD_LIMIT}, or this \
                 machine's {} cores where more); leave --threads out to use every core",
                available_threads()
            ),
        ));
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|error| Error::Message(format!("could not start {threads} threads: {error}")))
}

/// A bundle of column slices covering a contiguous range of envs.
pub trait SplitColumns: Sized + Send {
    /// Number of envs covered.
    fn num_envs(&self) -> usize;
    /// Splits into the envs `[0, mid)` and `[mid, num_envs)`.
    fn split_at(self, mid: usize) -> (Self, Self);
}

/// Runs `kernel(chunk, first_env + offset of the chunk)` over the chunks of `columns` given
/// by [`chunk_len`]`(num_envs, `[`current_threads`]`())`, in parallel when there are several.
/// With one chunk the kernel runs once over the whole range on the calling thread. A panic
/// in any chunk resumes on the caller once every chunk has finished.
pub fn for_each_chunk<C, F>(columns: C, first_env: usize, kernel: &F)
where
    C: SplitColumns,
    F: Fn(C, usize) + Sync,
{
    for_each_chunk_upto(columns, first_env, usize::MAX, kernel);
}

/// [`for_each_chunk`] on at most `max_threads` threads (chunks for that many): for work
/// whose results do not depend on the split and that should leave cores to other threads
/// (CLEVR-Play's draw-ahead, running beside the thread in the physics kernel).
pub fn for_each_chunk_upto<C, F>(columns: C, first_env: usize, max_threads: usize, kernel: &F)
where
    C: SplitColumns,
    F: Fn(C, usize) + Sync,
{
    let runner = RUNNER.get();
    let len = columns.num_envs();
    let chunk = chunk_len(len, current_threads().min(max_threads));
    if len <= chunk {
        kernel(columns, first_env);
        return;
    }
    match runner {
        // SAFETY: `Team::install` keeps the team borrowed for as long as `RUNNER` names it.
        Runner::Team(team) => run_on_team(unsafe { &*team }, columns, first_env, chunk, kernel),
        // `Inline` means one thread, hence one chunk, handled above.
        Runner::Inline | Runner::Rayon => split_into_tasks(columns, first_env, chunk, kernel),
    }
}

/// Rayon's runner: halves on chunk boundaries with `rayon::join` until one chunk is left.
fn split_into_tasks<C, F>(columns: C, first_env: usize, chunk: usize, kernel: &F)
where
    C: SplitColumns,
    F: Fn(C, usize) + Sync,
{
    let len = columns.num_envs();
    if len <= chunk {
        kernel(columns, first_env);
        return;
    }
    // Split on a chunk boundary so that chunks stay whole; `mid < len` since `len > chunk`.
    let mid = (len / chunk).div_ceil(2) * chunk;
    let (left, right) = columns.split_at(mid);
    rayon::join(
        || split_into_tasks(left, first_env, chunk, kernel),
        || split_into_tasks(right, first_env + mid, chunk, kernel),
    );
}

/// The team's runner: cuts `columns` into its chunks up front, then chunk `i` runs on the
/// team's thread `i`.
fn run_on_team<C, F>(team: &Team, mut columns: C, first_env: usize, chunk: usize, kernel: &F)
where
    C: SplitColumns,
    F: Fn(C, usize) + Sync,
{
    let chunks = columns.num_envs().div_ceil(chunk);
    debug_assert!((2..=team.threads()).contains(&chunks));
    let slots = Slots::<C>::new();
    for index in 0..chunks - 1 {
        let (head, rest) = columns.split_at(chunk);
        slots.put(index, head);
        columns = rest;
    }
    slots.put(chunks - 1, columns);
    team.run(chunks, &|index| {
        // SAFETY: `Team::run` calls this closure exactly once for each index of
        // `0..chunks`, and every such slot was filled above, before the team was started.
        let columns = unsafe { slots.take(index) };
        kernel(columns, first_env + index * chunk);
    });
}

/// One chunk of columns per team thread, on the caller's stack: filled by the caller before
/// a job starts, each taken by the one thread that runs its chunk.
struct Slots<C>([UnsafeCell<MaybeUninit<C>>; MAX_TEAM_THREADS]);

// SAFETY: a slot's value moves to exactly one thread (the one that takes it), and `C: Send`.
unsafe impl<C: Send> Sync for Slots<C> {}

impl<C> Slots<C> {
    fn new() -> Self {
        Slots([const { UnsafeCell::new(MaybeUninit::uninit()) }; MAX_TEAM_THREADS])
    }

    /// Fills slot `index` (before any thread may take it).
    fn put(&self, index: usize, value: C) {
        // SAFETY: called only by the owner of the slots before the job that reads them is
        // published, so nothing else accesses the slot.
        unsafe { (*self.0[index].get()).write(value) };
    }

    /// Moves the value out of slot `index`.
    ///
    /// # Safety
    /// The slot was filled and happens-before this call, and each slot is taken at most once.
    unsafe fn take(&self, index: usize) -> C {
        // SAFETY: by the caller's contract the slot holds a value no other thread reads.
        unsafe { (*self.0[index].get()).assume_init_read() }
    }
}

/// Runs `fill(rows, first_env)` over the chunks of an output buffer of `row_len` elements
/// per env, with the same chunks and runners as [`for_each_chunk`].
pub fn for_each_row_chunk<T, F>(out: &mut [T], row_len: usize, fill: &F)
where
    T: Send,
    F: Fn(&mut [T], usize) + Sync,
{
    if row_len == 0 {
        fill(out, 0);
        return;
    }
    let rows = Rows { out, row_len };
    for_each_chunk(rows, 0, &|rows: Rows<'_, T>, first| fill(rows.out, first));
}

/// An output buffer of `row_len` elements per env, as columns.
struct Rows<'a, T> {
    out: &'a mut [T],
    row_len: usize,
}

impl<T: Send> SplitColumns for Rows<'_, T> {
    fn num_envs(&self) -> usize {
        self.out.len() / self.row_len
    }

    fn split_at(self, mid: usize) -> (Self, Self) {
        let (left, right) = self.out.split_at_mut(mid * self.row_len);
        let row_len = self.row_len;
        (
            Rows { out: left, row_len },
            Rows {
                out: right,
                row_len,
            },
        )
    }
}

/// Splits one column of `width` elements per env at env `mid`.
#[inline]
pub fn split_column<T>(column: &mut [T], mid: usize, width: usize) -> (&mut [T], &mut [T]) {
    column.split_at_mut(mid * width)
}

/// Splits a read-only per-env input at env `mid`; an empty input (a pass that reads none)
/// splits into two empty halves.
#[inline]
pub fn split_inputs<T>(input: &[T], mid: usize) -> (&[T], &[T]) {
    if input.is_empty() {
        (input, input)
    } else {
        input.split_at(mid)
    }
}

/// The envs of a chunk that are terminated or truncated, in increasing order. Done envs
/// are rare (about one in fifty per step), so the flags are scanned eight at a time as one
/// 64-bit word and only set bytes are visited. An iterator rather than a callback, so that
/// a reset written as the body of a `for` loop inlines into the scan.
#[inline]
pub fn done_envs<'a>(terminated: &'a [bool], truncated: &'a [bool]) -> DoneEnvs<'a> {
    debug_assert_eq!(terminated.len(), truncated.len());
    let len = terminated.len().min(truncated.len());
    // SAFETY: `bool` has size 1 and alignment 1 and its only values are the bytes 0 and 1,
    // so a `bool` slice is a valid `u8` slice of the same length.
    let (terminated, truncated) = unsafe {
        (
            std::slice::from_raw_parts(terminated.as_ptr().cast::<u8>(), len),
            std::slice::from_raw_parts(truncated.as_ptr().cast::<u8>(), len),
        )
    };
    DoneEnvs {
        terminated,
        truncated,
        next_block: 0,
        block_start: 0,
        done: 0,
    }
}

/// See [`done_envs`].
pub struct DoneEnvs<'a> {
    terminated: &'a [u8],
    truncated: &'a [u8],
    /// First env of the next block of eight to load.
    next_block: usize,
    /// First env of the block `done` holds.
    block_start: usize,
    /// One byte per env of the current block, non-zero where done and not yet visited.
    done: u64,
}

impl Iterator for DoneEnvs<'_> {
    type Item = usize;

    #[inline]
    fn next(&mut self) -> Option<usize> {
        while self.done == 0 {
            let start = self.next_block;
            let (terminated, truncated) = (self.terminated.get(start..)?, &self.truncated[start..]);
            if terminated.is_empty() {
                return None;
            }
            self.done =
                if let (Some(a), Some(b)) = (terminated.first_chunk(), truncated.first_chunk()) {
                    u64::from_le_bytes(*a) | u64::from_le_bytes(*b)
                } else {
                    // The last, partial block: its bytes, zero-padded.
                    let mut block = [0u8; 8];
                    for (slot, (&a, &b)) in block.iter_mut().zip(terminated.iter().zip(truncated)) {
                        *slot = a | b;
                    }
                    u64::from_le_bytes(block)
                };
            self.block_start = start;
            self.next_block = start + 8;
        }
        let byte = self.done.trailing_zeros() / 8;
        self.done &= !(0xFFu64 << (byte * 8));
        Some(self.block_start + byte as usize)
    }
}

// ---------------------------------------------------------------------------------------
// Team
// ---------------------------------------------------------------------------------------

/// What runs the chunks of a parallel pass started on this thread.
#[derive(Clone, Copy)]
enum Runner {
    /// The current rayon pool (the default).
    Rayon,
    /// An installed team; valid while its `install` runs.
    Team(*const Team),
    /// Inside a chunk: nested passes run on this thread.
    Inline,
}

thread_local! {
    static RUNNER: Cell<Runner> = const { Cell::new(Runner::Rayon) };
}

/// Puts the previous runner back when a scope ends, also when it unwinds.
struct RestoreRunner(Runner);

impl Drop for RestoreRunner {
    fn drop(&mut self) {
        RUNNER.set(self.0);
    }
}

/// A persistent team of threads for lockstep parallel passes: `threads - 1` workers plus
/// the thread that installed it.
///
/// Inside [`Team::install`], [`for_each_chunk`] and [`for_each_row_chunk`] publish their
/// chunks as one job; the caller runs chunk 0 and every thread then claims the next
/// unclaimed chunk until none is left, so a worker that is slow to wake (or descheduled on
/// a busy machine) costs nothing: the caller runs its chunks. Which thread runs a chunk
/// never changes the chunk's boundaries, so results do not depend on it. A worker waits
/// for the next job by spinning on an epoch counter for at most [`SPIN`], then parks; the
/// caller, once no chunk is left to claim, waits for the workers' chunks the same way. A
/// panic in a worker's chunk resumes on the caller after every chunk has finished, and the
/// team stays usable. Dropping the team stops and joins its workers.
///
/// A team is `Send` but not `Sync`: one thread at a time drives it.
pub struct Team {
    shared: Arc<Shared>,
    workers: Vec<Worker>,
    /// Not `Sync`: two threads must not start jobs on one team at once.
    _not_sync: PhantomData<Cell<()>>,
}

struct Worker {
    thread: Thread,
    handle: Option<JoinHandle<()>>,
}

/// A value on a cache line of its own, so that the caller's and the workers' writes do not
/// contend.
#[repr(align(128))]
struct Padded<T>(T);

/// The state a team's caller and workers share.
struct Shared {
    /// `epoch << 32 | chunks << 16 | next`: the caller bumps the epoch to publish a job of
    /// `chunks` chunks (`job`); a thread claims chunk `next` by incrementing `next`.
    state: Padded<AtomicU64>,
    /// The latest job, on the caller's stack: valid while some claimed chunk of it has not
    /// finished, since the caller waits for those before it returns.
    job: AtomicPtr<Job<'static>>,
    /// Chunks of the latest job that workers have finished.
    finished: Padded<AtomicUsize>,
    /// Per worker: parked, or about to park, waiting for a job.
    sleeping: Box<[AtomicBool]>,
    /// The caller is parked, or about to park, waiting for `finished`.
    caller_waiting: AtomicBool,
    /// The thread that installed the team (the one `caller_waiting` refers to).
    caller: Mutex<Option<Thread>>,
    /// The payload of a panic in a worker's chunk of the latest job.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    panicked: AtomicBool,
    shutdown: AtomicBool,
}

/// One parallel pass: `run(index)` for every chunk index.
struct Job<'a> {
    run: &'a (dyn Fn(usize) + Sync),
}

const EPOCH_SHIFT: u32 = 32;
const CHUNKS_SHIFT: u32 = 16;
const FIELD_MASK: u64 = (1 << 16) - 1;

/// The epoch of a state word.
fn epoch_of(state: u64) -> u64 {
    state >> EPOCH_SHIFT
}

/// Claims the next chunk of the job of `epoch`, if that job is still the latest and has an
/// unclaimed chunk. Acquire on success: the job and its columns are visible.
fn claim(state: &AtomicU64, epoch: u64) -> Option<usize> {
    let mut current = state.load(Ordering::Acquire);
    loop {
        let (chunks, next) = (current >> CHUNKS_SHIFT & FIELD_MASK, current & FIELD_MASK);
        if epoch_of(current) != epoch || next >= chunks {
            return None;
        }
        match state.compare_exchange_weak(current, current + 1, Ordering::AcqRel, Ordering::Acquire)
        {
            Ok(_) => return Some(next as usize),
            Err(actual) => current = actual,
        }
    }
}

impl Team {
    /// Starts `threads - 1` worker threads (none for one thread).
    pub fn new(threads: usize) -> Result<Team> {
        if !(1..=MAX_TEAM_THREADS).contains(&threads) {
            return Err(Error::parameter(
                "threads",
                format!("{threads} threads; a team has 1..={MAX_TEAM_THREADS}"),
            ));
        }
        let shared = Arc::new(Shared {
            state: Padded(AtomicU64::new(0)),
            job: AtomicPtr::new(std::ptr::null_mut()),
            finished: Padded(AtomicUsize::new(0)),
            sleeping: (1..threads).map(|_| AtomicBool::new(false)).collect(),
            caller_waiting: AtomicBool::new(false),
            caller: Mutex::new(None),
            panic: Mutex::new(None),
            panicked: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
        });
        let mut team = Team {
            shared,
            workers: Vec::with_capacity(threads - 1),
            _not_sync: PhantomData,
        };
        for index in 0..threads - 1 {
            let shared = Arc::clone(&team.shared);
            let spawned = thread::Builder::new()
                .name(format!("igoal-team-{}", index + 1))
                .spawn(move || work(&shared, index));
            // On failure, dropping `team` stops the workers started so far.
            let handle = spawned.map_err(|error| {
                Error::Message(format!("could not start {threads} threads: {error}"))
            })?;
            team.workers.push(Worker {
                thread: handle.thread().clone(),
                handle: Some(handle),
            });
        }
        Ok(team)
    }

    /// Threads of the team, the caller's included.
    pub fn threads(&self) -> usize {
        self.workers.len() + 1
    }

    /// Runs `body` on this thread with the team as the runner of its parallel passes.
    /// Installs nest: the innermost one wins until it returns.
    pub fn install<R>(&self, body: impl FnOnce() -> R) -> R {
        *lock(&self.shared.caller) = Some(thread::current());
        let _restore = RestoreRunner(RUNNER.replace(Runner::Team(self)));
        body()
    }

    /// Calls `run(index)` once for every index of `0..chunks` (`2 <= chunks <= threads`),
    /// on this thread and the workers. Returns once all have finished; a panic in any of
    /// them resumes here after that.
    fn run(&self, chunks: usize, run: &(dyn Fn(usize) + Sync)) {
        assert!((2..=self.threads()).contains(&chunks), "{chunks} chunks");
        let shared = &*self.shared;
        let job = Job { run };
        // No worker reads `job` or `finished` now: the previous `run` returned only once
        // every chunk it published was claimed and finished, and a claim needs the epoch.
        shared.job.store(
            (&raw const job).cast::<Job<'static>>().cast_mut(),
            Ordering::Relaxed,
        );
        shared.finished.0.store(0, Ordering::Relaxed);
        let epoch = (epoch_of(shared.state.0.load(Ordering::Relaxed)) + 1) & FIELD_MASK_EPOCH;
        // Chunk 0 is the caller's: `next` starts at 1. Publishes `job`, `finished` and the
        // chunks' columns (release).
        let published = epoch << EPOCH_SHIFT | (chunks as u64) << CHUNKS_SHIFT | 1;
        shared.state.0.store(published, Ordering::SeqCst);
        for (worker, sleeping) in self.workers[..chunks - 1].iter().zip(&shared.sleeping) {
            // Pairs with the worker's store of `sleeping` then load of `state` (both SeqCst):
            // either it sees the new epoch or this sees it sleeping.
            if sleeping.load(Ordering::SeqCst) {
                worker.thread.unpark();
            }
        }
        // Chunks this thread claimed (chunk 0 is claimed by publishing), counted before
        // they run so that a panic does not lose the count.
        let mut own_chunks = 1;
        let own = {
            let _restore = RestoreRunner(RUNNER.replace(Runner::Inline));
            panic::catch_unwind(AssertUnwindSafe(|| {
                run(0);
                while let Some(chunk) = claim(&shared.state.0, epoch) {
                    own_chunks += 1;
                    run(chunk);
                }
            }))
        };
        if own.is_err() {
            // The pass is abandoned: claim what is left, so that the workers' share is
            // known, but run none of it.
            while claim(&shared.state.0, epoch).is_some() {
                own_chunks += 1;
            }
        }
        self.wait_for_workers(chunks - own_chunks);
        // Every chunk is finished, so no worker uses `job` any more; it may now go out of
        // scope, also by unwinding.
        let worker_panic = if shared.panicked.swap(false, Ordering::Acquire) {
            lock(&shared.panic).take()
        } else {
            None
        };
        if let Err(payload) = own {
            panic::resume_unwind(payload);
        }
        if let Some(payload) = worker_panic {
            panic::resume_unwind(payload);
        }
    }

    /// Waits until the workers have finished `chunks` chunks: spins for up to [`SPIN`],
    /// then parks.
    fn wait_for_workers(&self, chunks: usize) {
        let shared = &*self.shared;
        let done = || shared.finished.0.load(Ordering::Acquire) == chunks;
        if spin_until(done) {
            return;
        }
        shared.caller_waiting.store(true, Ordering::SeqCst);
        // Pairs with a worker's increment then load of `caller_waiting` (SeqCst).
        while shared.finished.0.load(Ordering::SeqCst) != chunks {
            thread::park();
        }
        shared.caller_waiting.store(false, Ordering::Relaxed);
    }
}

/// Epochs wrap at 32 bits. A worker that sleeps through exactly 2^32 jobs and takes the
/// latest for one it has seen only misses that job (the caller runs its chunks); claims
/// stay sound, since a claim succeeds only on the latest state word.
const FIELD_MASK_EPOCH: u64 = (1 << 32) - 1;

impl Drop for Team {
    fn drop(&mut self) {
        let shared = &*self.shared;
        shared.shutdown.store(true, Ordering::SeqCst);
        let epoch = (epoch_of(shared.state.0.load(Ordering::Relaxed)) + 1) & FIELD_MASK_EPOCH;
        shared.state.0.store(epoch << EPOCH_SHIFT, Ordering::SeqCst);
        for worker in &mut self.workers {
            worker.thread.unpark();
            if let Some(handle) = worker.handle.take() {
                // A worker catches the panics of its chunks, so it ends only here.
                let _ = handle.join();
            }
        }
    }
}

/// The loop of worker `index` (from 0).
fn work(shared: &Shared, index: usize) {
    RUNNER.set(Runner::Inline);
    let mut seen = 0;
    loop {
        let state = wait_for_job(shared, index, seen);
        if shared.shutdown.load(Ordering::Acquire) {
            return;
        }
        seen = epoch_of(state);
        while let Some(chunk) = claim(&shared.state.0, seen) {
            // SAFETY: the caller stored the job before publishing its epoch, and the claim
            // (acquire) read that publication or a later claim of the same job. The caller
            // keeps the job alive until every claimed chunk has finished, which needs this
            // thread's increment of `finished` below; the reference is not used after it.
            let job = unsafe { &*shared.job.load(Ordering::Relaxed) };
            let result = panic::catch_unwind(AssertUnwindSafe(|| (job.run)(chunk)));
            if let Err(payload) = result {
                // One payload is enough; a second panicking chunk's is dropped.
                lock(&shared.panic).get_or_insert(payload);
                shared.panicked.store(true, Ordering::Relaxed);
            }
            // Publishes the chunk's writes (release) to the caller.
            shared.finished.0.fetch_add(1, Ordering::SeqCst);
            if shared.caller_waiting.load(Ordering::SeqCst)
                && let Some(caller) = &*lock(&shared.caller)
            {
                caller.unpark();
            }
        }
    }
}

/// Waits for an epoch other than `seen`: spins for up to [`SPIN`], then parks. Returns the
/// state word.
fn wait_for_job(shared: &Shared, index: usize, seen: u64) -> u64 {
    let fresh = |state: u64| epoch_of(state) != seen;
    let mut state = 0;
    if spin_until(|| {
        state = shared.state.0.load(Ordering::Acquire);
        fresh(state)
    }) {
        return state;
    }
    let sleeping = &shared.sleeping[index];
    loop {
        sleeping.store(true, Ordering::SeqCst);
        // Pairs with the caller's store of `state` then load of `sleeping` (SeqCst).
        let state = shared.state.0.load(Ordering::SeqCst);
        if fresh(state) {
            sleeping.store(false, Ordering::Relaxed);
            return state;
        }
        // A stale unpark token only makes this return early; the loop checks again.
        thread::park();
    }
}

/// Waits until `done()` or [`SPIN`] has passed; whether `done()` was seen. It spins for the
/// first [`SPIN_HOT`], then yields the core between checks: on a machine with more runnable
/// threads than cores, a spinning waiter would take the time slices of the thread it is
/// waiting for.
#[inline]
fn spin_until(mut done: impl FnMut() -> bool) -> bool {
    let mut start = None;
    loop {
        for _ in 0..16 {
            if done() {
                return true;
            }
            std::hint::spin_loop();
        }
        // The clock is read only after the first checks: a busy team's waits end sooner.
        let waited = start.get_or_insert_with(Instant::now).elapsed();
        if waited > SPIN {
            return false;
        }
        if waited > SPIN_HOT {
            thread::yield_now();
        }
    }
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}
