//! Hyperparameter sweeps (`igoal sweep FILE --out DIR`): a base run config, a `[grid]` of
//! dotted keys to lists (their cartesian product) and a `[random]` table of dotted keys to
//! distributions drawn `samples` times (grid x samples), resolved into trials, one run
//! config each (each trains its seeds as [`experiment::run`] does). Trials train over
//! `jobs` worker threads into `DIR/trials/<id>/` (complete run folders), and a SQLite store
//! `DIR/sweep.sqlite` ([`Store`], WAL mode) records the sweep file, every trial's status
//! and every evaluation of every done trial, so a sweep resumes where it was stopped:
//!
//! - a trial's evaluation rows and its `done` status are written in one transaction, so a
//!   kill never leaves half a trial;
//! - started again, trials still marked running (by a sweep that was killed) continue in
//!   their run folders from the seeds' checkpoints (`experiment::run` resumes an incomplete
//!   run folder of the same config; see `RunConfig::checkpoint_interval`); done trials are
//!   never rerun, failed ones only with `retry_failed`, from scratch;
//! - one sweep at a time writes a store: it holds an exclusive OS lock (`flock` on Linux,
//!   through [`std::fs::File::try_lock`]) on `DIR/sweep.lock`, which also holds its pid. The
//!   OS drops the lock when the process dies however it dies, so a trial marked running
//!   while the lock is free was left by a dead sweep. A second sweep on the store is
//!   refused, naming the pid. (`flock` is advisory and unreliable on some network file
//!   systems: keep a store on a local disk.)
//! - a store made from a sweep file that now resolves to other trials is refused, naming
//!   the difference.
//!
//! Each trial's results are a function of its config alone: the seeds' streams do not
//! depend on which thread, or how many, ran them, so `jobs` changes nothing but the time.
//! Trials of `learner = "jax"` (`igoal sweep --learner jax`) train as populations, the
//! pending trials of one [`population_key`] together ([`run_sweep`]); on the CPU their
//! bits depend on the population they trained in too (XLA rounds by its size), their
//! learning does not (docs/algorithms.md).
//!
//! ```toml
//! base = "her-easy-4-2"            # a preset, or a run config file relative to this one
//! seeds = 2                        # run config keys override the base
//! steps = 2000
//!
//! [grid]
//! "dqn.learning_rate" = [3e-4, 1e-3]
//! "dqn.target_update_interval" = [500, 1000]
//!
//! [random]
//! samples = 3                      # each grid point x 3 draws
//! seed = 0
//! "dqn.batch_size" = { choice = [32, 64] }
//! "dqn.gamma" = { uniform = [0.85, 0.95] }
//! "dqn.relabel.mu" = { loguniform = [0.1, 1.0] }
//! ```

mod file;
mod store;

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions, TryLockError};
use std::io::Write as _;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

pub use file::{
    Bounds, Distribution, MAX_TRIALS, POINT_KEY, Point, Random, Sweep, Trial, text_hash,
    trial_steps,
};
pub use store::{
    EvalRow, SCHEMA, SCHEMA_VERSION, STORE_FILE, Store, StoredSweep, TrialRecord, TrialStatus,
};

use crate::algo::Learner;
use crate::config_enum::ConfigName;
use crate::env::parallel::rayon_pool;
use crate::error::{Error, Result};
use crate::run::{self as experiment, PopulationKey, RunSummary, metric_values, population_key};

/// The lock file inside a sweep's output folder.
pub const LOCK_FILE: &str = "sweep.lock";

/// How long a sweep waits for the lock before giving up: `--status` takes it for an
/// instant to see whether a sweep is running.
const LOCK_PATIENCE: Duration = Duration::from_millis(500);

/// The exclusive right to write a sweep's store, held until dropped (or the process dies).
pub struct SweepLock {
    _file: File,
}

impl SweepLock {
    /// Takes the lock of the sweep in `dir` (created if needed) and writes this process's
    /// pid into it; an error naming the holder if another sweep has it.
    pub fn acquire(dir: &Path) -> Result<SweepLock> {
        let path = dir.join(LOCK_FILE);
        let mut file = open_lock(&path)?;
        let started = Instant::now();
        loop {
            match file.try_lock() {
                Ok(()) => break,
                Err(TryLockError::WouldBlock) if started.elapsed() < LOCK_PATIENCE => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(TryLockError::WouldBlock) => {
                    return Err(Error::Message(format!(
                        "{} is being written by another sweep ({}; it holds {}): wait for it \
                         to finish, or give this one another --out",
                        dir.display(),
                        holder(&path),
                        path.display()
                    )));
                }
                Err(TryLockError::Error(error)) => return Err(Error::io(&path, error)),
            }
        }
        file.set_len(0)
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .map_err(|error| Error::io(&path, error))?;
        Ok(SweepLock { _file: file })
    }
}

fn open_lock(path: &Path) -> Result<File> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|error| Error::io(path, error))
}

/// `pid N`, from the lock file.
fn holder(path: &Path) -> String {
    match std::fs::read_to_string(path) {
        Ok(text) if !text.trim().is_empty() => format!("pid {}", text.trim()),
        _ => "pid unknown".into(),
    }
}

/// Whether a sweep holds the lock of `dir` now: its `pid N` if so.
fn active_sweep(dir: &Path) -> Result<Option<String>> {
    let path = dir.join(LOCK_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let file = open_lock(&path)?;
    match file.try_lock() {
        Ok(()) => Ok(None),
        Err(TryLockError::WouldBlock) => Ok(Some(holder(&path))),
        Err(TryLockError::Error(error)) => Err(Error::io(&path, error)),
    }
}

/// How a sweep runs.
#[derive(Clone, Debug)]
pub struct SweepOptions {
    /// Trials trained at once, each on its own worker thread.
    pub jobs: usize,
    /// A rayon pool of this many threads for every trial's seeds; `None`: the current pool.
    pub threads: Option<usize>,
    /// Rerun trials that failed before.
    pub retry_failed: bool,
    /// The most trials of one population (`learner = "jax"`, see [`run_sweep`]); `None`:
    /// every pending trial of a population key in one.
    pub population_size: Option<usize>,
    /// Trials listed in [`SweepStatus::best`].
    pub top: usize,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            jobs: 1,
            threads: None,
            retry_failed: false,
            population_size: None,
            top: 5,
        }
    }
}

/// Where a running sweep stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    /// Done trials, those done before this call included.
    pub trials_done: usize,
    pub trials_total: usize,
    pub running: usize,
    /// Env steps over the seeds of the trials this call trains.
    pub steps_done: u64,
    pub steps_total: u64,
}

/// What [`run_sweep`] reports while it runs, from any of its threads.
#[derive(Clone, Copy, Debug)]
pub enum Event<'a> {
    /// A message for the user: resuming, a sweep file edited without changing its trials.
    Notice(&'a str),
    Progress(Progress),
}

/// One trial in a [`SweepStatus`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TrialBrief {
    pub id: i64,
    pub status: TrialStatus,
    /// The grid and random keys of the trial.
    pub overrides: serde_json::Value,
    pub median_final_success: Option<f64>,
    pub seconds: Option<f64>,
    /// The run folder.
    pub folder: PathBuf,
    pub error: Option<String>,
}

impl TrialBrief {
    /// `[point] key=value ...` (the point's name first, as [`Trial::label`]), or `(base)`.
    pub fn label(&self) -> String {
        match &self.overrides {
            serde_json::Value::Object(map) if !map.is_empty() => {
                let point = match map.get(file::POINT_KEY) {
                    Some(serde_json::Value::String(point)) => Some(format!("[{point}]")),
                    _ => None,
                };
                let named = point.is_some();
                point
                    .into_iter()
                    .chain(
                        map.iter()
                            .filter(|(key, _)| !named || *key != file::POINT_KEY)
                            .map(|(key, value)| format!("{key}={value}")),
                    )
                    .collect::<Vec<_>>()
                    .join(" ")
            }
            _ => "(base)".into(),
        }
    }
}

/// A store's summary: counts by status, the best trials, the failures.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SweepStatus {
    pub store: PathBuf,
    /// The sweep file the store was made from, and the hash of its text.
    pub file: String,
    pub hash: String,
    pub trials: usize,
    /// Trials by status: `pending`, `running`, `done`, `failed`.
    pub counts: BTreeMap<&'static str, usize>,
    /// The sweep writing the store now (`pid N`), if any. Trials marked running without
    /// one were interrupted and train again when the sweep resumes.
    pub active: Option<String>,
    /// Without an active sweep, while trials are marked running: `interrupted (process N
    /// is gone); resume with ...`, the sweep that was writing them having died (killed,
    /// say, by SIGKILL).
    pub interrupted: Option<String>,
    /// The done trials with the highest median final success, best first (ties by id).
    pub best: Vec<TrialBrief>,
    pub failed: Vec<TrialBrief>,
    /// Done trials whose run folder is gone or no longer complete (deleted or emptied by
    /// hand): their curves are in the store, their files are not. The next sweep trains
    /// them again.
    pub missing: Vec<TrialBrief>,
}

/// The result of [`run_sweep`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SweepOutcome {
    /// Trials trained by this call.
    pub ran: usize,
    /// Trials a killed sweep had left running, trained again from scratch by this call.
    pub restarted: Vec<i64>,
    /// Trials the store had done whose run folder was gone or incomplete, trained again.
    pub retrained: Vec<i64>,
    pub seconds: f64,
    #[serde(flatten)]
    pub status: SweepStatus,
}

/// Reads the summary of the store in `dir`, listing the `top` best trials.
pub fn status(dir: &Path, top: usize) -> Result<SweepStatus> {
    check_is_folder(dir)?;
    let store = Store::open(dir)?;
    summarise(&store, dir, top, active_sweep(dir)?)
}

fn summarise(store: &Store, dir: &Path, top: usize, active: Option<String>) -> Result<SweepStatus> {
    let stored = store.stored_sweep()?.ok_or_else(|| {
        Error::Message(format!(
            "{}: the store records no sweep yet",
            store.path().display()
        ))
    })?;
    let records = store.trials()?;
    let mut counts: BTreeMap<&'static str, usize> = TrialStatus::all()
        .iter()
        .map(|status| (status.name(), 0))
        .collect();
    for record in &records {
        *counts.entry(record.status.name()).or_default() += 1;
    }
    let brief = |record: &TrialRecord| TrialBrief {
        id: record.id,
        status: record.status,
        overrides: serde_json::from_str(&record.overrides).unwrap_or(serde_json::Value::Null),
        median_final_success: record.median_final_success,
        seconds: record.seconds,
        folder: dir.join(&record.folder),
        error: record.error.clone(),
    };
    let mut done: Vec<&TrialRecord> = records
        .iter()
        .filter(|record| record.status == TrialStatus::Done)
        .collect();
    // Best first; trials without a final success (no evaluation) last.
    done.sort_by(|a, b| {
        let key = |record: &TrialRecord| record.median_final_success.unwrap_or(f64::NEG_INFINITY);
        key(b).total_cmp(&key(a)).then(a.id.cmp(&b.id))
    });
    let running = counts
        .get(TrialStatus::Running.name())
        .copied()
        .unwrap_or(0);
    let interrupted = (active.is_none() && running > 0).then(|| {
        let process = match holder(&dir.join(LOCK_FILE)).strip_prefix("pid ") {
            Some("unknown") | None => "its process".to_string(),
            Some(pid) => format!("process {pid}"),
        };
        format!(
            "interrupted ({process} is gone); resume with `igoal sweep {} --out {}`",
            stored.file,
            dir.display()
        )
    });
    Ok(SweepStatus {
        store: store.path().to_path_buf(),
        file: stored.file,
        hash: stored.hash,
        trials: records.len(),
        counts,
        active,
        interrupted,
        best: done.into_iter().take(top).map(brief).collect(),
        failed: records
            .iter()
            .filter(|record| record.status == TrialStatus::Failed)
            .map(brief)
            .collect(),
        missing: {
            let missing = missing_folders(dir, &records);
            records
                .iter()
                .filter(|record| missing.contains(&record.id))
                .map(brief)
                .collect()
        },
    })
}

/// The done trials of `records` whose run folder in `dir` is not a complete run (deleted,
/// or emptied, by hand since the sweep recorded it).
fn missing_folders(dir: &Path, records: &[TrialRecord]) -> Vec<i64> {
    records
        .iter()
        .filter(|record| {
            record.status == TrialStatus::Done
                && !matches!(
                    experiment::RunFolder::read(&dir.join(&record.folder)),
                    Ok(experiment::RunFolder::Complete)
                )
        })
        .map(|record| record.id)
        .collect()
}

/// Runs the trials of `sweep` that the store in `dir` does not have done yet (all of them
/// for a new store), `options.jobs` at a time; see the module docs. Every trial's config
/// is validated before anything trains. A trial that fails is marked failed with its error
/// and the others go on; the outcome lists the failures.
///
/// Pending trials with `learner = "jax"` that share a [`population_key`] train as one
/// population ([`experiment::run_group`], at most `options.population_size` trials each),
/// one of the `jobs`, announced by an [`Event::Notice`] (`population of N trials (key
/// ...)`); each keeps its own folder, store rows and status. A trial whose config the
/// population refuses (IGOAL's control mode, storage-time EHER) fails with that error.
pub fn run_sweep(
    sweep: &Sweep,
    dir: &Path,
    options: &SweepOptions,
    on_event: &(dyn Fn(Event) + Sync),
) -> Result<SweepOutcome> {
    if options.jobs == 0 {
        return Err(Error::parameter(
            "jobs",
            "0; run at least 1 trial at a time",
        ));
    }
    if options.population_size == Some(0) {
        return Err(Error::parameter(
            "--population-size",
            "0; a population holds at least 1 trial (leave it out for all of a key's trials)",
        ));
    }
    sweep.validate()?;
    let pool = options.threads.map(rayon_pool).transpose()?;
    let started = Instant::now();
    check_is_folder(dir)?;
    std::fs::create_dir_all(dir).map_err(|error| Error::io(dir, error))?;
    let _lock = SweepLock::acquire(dir)?;
    let mut store = Store::create(dir)?;
    match store.stored_sweep()? {
        None => {
            refuse_orphan_trials(dir, store.path())?;
            store.init(sweep)?
        }
        Some(stored) => {
            let records = store.trials()?;
            check_same(&stored, &records, sweep, store.path())?;
            if stored.hash != sweep.hash {
                on_event(Event::Notice(&format!(
                    "{}: the text differs from the file {} was made from, but it resolves to \
                     the same {} trials; resuming",
                    sweep.file,
                    store.path().display(),
                    records.len()
                )));
            }
        }
    }
    let records = store.trials()?;
    let ids_with = |status: TrialStatus| -> Vec<i64> {
        records
            .iter()
            .filter(|record| record.status == status)
            .map(|record| record.id)
            .collect()
    };
    let restarted = ids_with(TrialStatus::Running);
    let mut reset = restarted.clone();
    // A done trial whose folder is gone trains again (its store rows go with the reset).
    let retrained = missing_folders(dir, &records);
    if !retrained.is_empty() {
        let ids: Vec<String> = retrained.iter().map(i64::to_string).collect();
        on_event(Event::Notice(&format!(
            "{}: trial(s) {} are done in the store, but their run folders (trials/<id>) are \
             missing or incomplete (removed by hand?); training them again",
            dir.display(),
            ids.join(", ")
        )));
        reset.extend(&retrained);
    }
    let mut retried = Vec::new();
    if options.retry_failed {
        retried = ids_with(TrialStatus::Failed);
        reset.extend(&retried);
    }
    // A failed trial retried starts over; a trial left running keeps its folder, whose
    // checkpoints `experiment::run` resumes from (its config is the trial's).
    for &id in &retried {
        remove_folder(&dir.join(sweep.trials[id as usize].folder()))?;
    }
    store.reset(&reset)?;
    if !restarted.is_empty() {
        let ids: Vec<String> = restarted.iter().map(i64::to_string).collect();
        on_event(Event::Notice(&format!(
            "resuming {}: trial(s) {} were running when a sweep stopped; they continue from \
             their checkpoints (trials/<id>/checkpoints/, step 0 for a seed without one)",
            dir.display(),
            ids.join(", ")
        )));
    }
    let records = store.trials()?;
    let pending: Vec<&Trial> = records
        .iter()
        .filter(|record| record.status == TrialStatus::Pending)
        .map(|record| &sweep.trials[record.id as usize])
        .collect();
    let done_before = records
        .iter()
        .filter(|record| record.status == TrialStatus::Done)
        .count();

    let runner = Runner {
        dir,
        store: Mutex::new(store),
        queue: Mutex::new(units(&pending, options.population_size).into()),
        fatal: Mutex::new(None),
        trials_done: AtomicUsize::new(done_before),
        trials_total: sweep.trials.len(),
        running: AtomicUsize::new(0),
        steps_done: AtomicU64::new(0),
        steps_total: pending.iter().map(|trial| trial_steps(&trial.config)).sum(),
        on_event,
    };
    runner.report();
    let workers = options
        .jobs
        .min(runner.queue.lock().expect("not poisoned").len());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| match &pool {
                Some(pool) => pool.install(|| runner.work()),
                None => runner.work(),
            });
        }
    });
    if let Some(error) = runner
        .fatal
        .into_inner()
        .expect("no worker panics holding it")
    {
        return Err(error);
    }
    let store = runner
        .store
        .into_inner()
        .expect("no worker panics holding it");
    Ok(SweepOutcome {
        ran: pending.len(),
        restarted,
        retrained,
        seconds: started.elapsed().as_secs_f64(),
        status: summarise(&store, dir, options.top, None)?,
    })
}

/// The state the worker threads of [`run_sweep`] share.
struct Runner<'a> {
    dir: &'a Path,
    store: Mutex<Store>,
    queue: Mutex<std::collections::VecDeque<Unit<'a>>>,
    /// A store write that failed: the sweep stops after the trials running now.
    fatal: Mutex<Option<Error>>,
    trials_done: AtomicUsize,
    trials_total: usize,
    running: AtomicUsize,
    steps_done: AtomicU64,
    steps_total: u64,
    on_event: &'a (dyn Fn(Event) + Sync),
}

impl Runner<'_> {
    fn report(&self) {
        (self.on_event)(Event::Progress(Progress {
            trials_done: self.trials_done.load(Ordering::Relaxed),
            trials_total: self.trials_total,
            running: self.running.load(Ordering::Relaxed),
            steps_done: self.steps_done.load(Ordering::Relaxed),
            steps_total: self.steps_total,
        }));
    }

    /// Trains trials from the queue until it is empty or a store write failed.
    fn work(&self) {
        loop {
            if self.fatal.lock().expect("not poisoned").is_some() {
                return;
            }
            let Some(unit) = self.queue.lock().expect("not poisoned").pop_front() else {
                return;
            };
            let trained = match unit {
                Unit::Trial(trial) => self.run_trial(trial),
                Unit::Population(key, trials) => self.run_population(&key, &trials),
            };
            if let Err(error) = trained {
                self.fatal
                    .lock()
                    .expect("not poisoned")
                    .get_or_insert(error);
                return;
            }
        }
    }

    /// Trains one trial into its folder and records the result; an error only when the
    /// store or the folder cannot be written.
    fn run_trial(&self, trial: &Trial) -> Result<()> {
        let folder = self.begin(trial)?;
        let started = Instant::now();
        let seen = AtomicU64::new(0);
        let tick = self.tick(&seen);
        let result = catch_unwind(AssertUnwindSafe(|| {
            experiment::run(&trial.config, Some(&folder), &tick)
        }));
        self.end(trial, result, started.elapsed().as_secs_f64(), &seen)
    }

    /// Trains `trials` (of one population key) as one population, each into its folder,
    /// and records each result as [`Runner::run_trial`] does.
    fn run_population(&self, key: &PopulationKey, trials: &[&Trial]) -> Result<()> {
        let mut folders = Vec::with_capacity(trials.len());
        for trial in trials {
            folders.push(self.begin(trial)?);
        }
        let ids: Vec<String> = trials.iter().map(|trial| trial.id.to_string()).collect();
        (self.on_event)(Event::Notice(&format!(
            "population of {} (key {key}): trial(s) {}",
            crate::output::counted(trials.len() as u64, "trial", "trials"),
            ids.join(", ")
        )));
        let started = Instant::now();
        let seen: Vec<AtomicU64> = trials.iter().map(|_| AtomicU64::new(0)).collect();
        let ticks: Vec<_> = seen.iter().map(|seen| self.tick(seen)).collect();
        let no_eval = |_: u64, _: &crate::algo::EvalPoint| std::ops::ControlFlow::Continue(());
        let runs: Vec<experiment::GroupRun<'_>> = trials
            .iter()
            .zip(&folders)
            .zip(&ticks)
            .map(|((trial, folder), tick)| experiment::GroupRun {
                config: &trial.config,
                out: Some(folder),
                progress: tick,
                on_eval: &no_eval,
            })
            .collect();
        let results = catch_unwind(AssertUnwindSafe(|| experiment::run_group(&runs)));
        let seconds = started.elapsed().as_secs_f64();
        let results: Vec<std::thread::Result<Result<RunSummary>>> = match results {
            Ok(results) => results.into_iter().map(Ok).collect(),
            Err(panic) => {
                let message = panic_text(panic.as_ref());
                trials
                    .iter()
                    .map(|_| Ok(Err(Error::Message(format!("panicked: {message}")))))
                    .collect()
            }
        };
        for ((trial, result), seen) in trials.iter().zip(results).zip(&seen) {
            self.end(trial, result, seconds, seen)?;
        }
        Ok(())
    }

    /// Marks `trial` running and prepares its folder (see [`Runner::run_trial`]).
    fn begin(&self, trial: &Trial) -> Result<PathBuf> {
        let id = trial.id as i64;
        let folder = self.dir.join(trial.folder());
        self.store.lock().expect("not poisoned").mark_running(id)?;
        // A folder left by a killed sweep resumes, unless the kill came after the run was
        // complete but before the store recorded it: then the trial trains again.
        if !matches!(
            experiment::RunFolder::read(&folder),
            Ok(experiment::RunFolder::Incomplete { ref config, .. }) if **config == trial.config
        ) {
            remove_folder(&folder)?;
        }
        self.running.fetch_add(1, Ordering::Relaxed);
        self.report();
        Ok(folder)
    }

    /// A trial's progress callback: its env steps into the sweep's, `seen` keeping what it
    /// counted.
    fn tick<'s>(&'s self, seen: &'s AtomicU64) -> impl Fn(u64, u64) + Sync + 's {
        move |done: u64, _total: u64| {
            // Calls from the seeds' threads may arrive out of order: count only growth.
            let before = seen.fetch_max(done, Ordering::Relaxed);
            if done > before {
                self.steps_done.fetch_add(done - before, Ordering::Relaxed);
                self.report();
            }
        }
    }

    /// Records how `trial` ended.
    fn end(
        &self,
        trial: &Trial,
        result: std::thread::Result<Result<RunSummary>>,
        seconds: f64,
        seen: &AtomicU64,
    ) -> Result<()> {
        let id = trial.id as i64;
        let total = trial_steps(&trial.config);
        // A trial that stopped early still moves the bar to its end.
        let before = seen.swap(total, Ordering::Relaxed);
        self.steps_done
            .fetch_add(total.saturating_sub(before), Ordering::Relaxed);
        let mut store = self.store.lock().expect("not poisoned");
        match result {
            Ok(Ok(summary)) => {
                let rows = eval_rows(id, &summary);
                store.finish(id, &rows, summary.median_final_success, seconds)?;
            }
            Ok(Err(error)) => store.fail(id, &error.to_string(), seconds)?,
            Err(panic) => {
                let message = panic_text(panic.as_ref());
                store.fail(id, &format!("panicked: {message}"), seconds)?;
            }
        }
        drop(store);
        self.running.fetch_sub(1, Ordering::Relaxed);
        self.trials_done.fetch_add(1, Ordering::Relaxed);
        self.report();
        Ok(())
    }
}

/// A panic's message.
fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|text| text.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// What one worker of [`run_sweep`] trains at a time.
enum Unit<'a> {
    Trial(&'a Trial),
    /// Trials of one population key, trained as one population.
    Population(PopulationKey, Vec<&'a Trial>),
}

/// The pending trials as units, in the order of their first trial: each `learner =
/// "jax"` trial that validates in a population of its key (at most `size` trials each),
/// every other trial on its own.
fn units<'a>(pending: &[&'a Trial], size: Option<usize>) -> Vec<Unit<'a>> {
    let size = size.unwrap_or(usize::MAX);
    let mut units: Vec<Unit<'a>> = Vec::new();
    // The unit still taking trials of each key.
    let mut open: BTreeMap<PopulationKey, usize> = BTreeMap::new();
    for &trial in pending {
        let config = &trial.config;
        let key = (config.learner == Learner::Jax && config.validate().is_ok())
            .then(|| population_key(config).ok())
            .flatten();
        let Some(key) = key else {
            units.push(Unit::Trial(trial));
            continue;
        };
        if let Some(&at) = open.get(&key)
            && let Unit::Population(_, trials) = &mut units[at]
        {
            trials.push(trial);
            if trials.len() >= size {
                open.remove(&key);
            }
            continue;
        }
        if size > 1 {
            open.insert(key.clone(), units.len());
        }
        units.push(Unit::Population(key, vec![trial]));
    }
    units
}

/// Every evaluation of every seed of a run, as store rows.
fn eval_rows(trial: i64, summary: &RunSummary) -> Vec<EvalRow> {
    summary
        .runs
        .iter()
        .flat_map(|run| {
            run.evals.iter().map(move |point| EvalRow {
                trial,
                seed: run.seed,
                step: point.step,
                metrics: metric_values(point)
                    .into_iter()
                    .map(store::finite)
                    .collect(),
            })
        })
        .collect()
}

/// Refuses a `--out` that exists and is not a folder (a file, say), naming what it is.
fn check_is_folder(dir: &Path) -> Result<()> {
    match std::fs::metadata(dir) {
        Ok(metadata) if !metadata.is_dir() => Err(Error::parameter(
            "--out",
            format!(
                "{} exists and is not a folder; a sweep's --out is a folder (it holds {} and \
                 a run folder per trial in trials/): name a new or existing folder",
                dir.display(),
                STORE_FILE
            ),
        )),
        _ => Ok(()),
    }
}

/// Refuses to start a new store in `dir` while `dir/trials/` holds trial folders: the
/// store that recorded them is missing or empty (deleted, or replaced by hand), and a new
/// sweep would train over them (with a changed sweep file, other hyperparameters into a
/// finished trial's folder). The error names the folders and how to go on.
fn refuse_orphan_trials(dir: &Path, store: &Path) -> Result<()> {
    let trials = dir.join("trials");
    let entries = match std::fs::read_dir(&trials) {
        Ok(entries) => entries,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(error) => return Err(Error::io(&trials, error)),
    };
    let mut names: Vec<String> = entries
        .filter_map(|entry| entry.ok())
        .map(|entry| entry.file_name().to_string_lossy().into_owned())
        .collect();
    if names.is_empty() {
        return Ok(());
    }
    names.sort_by_key(|name| (name.parse::<u64>().unwrap_or(u64::MAX), name.clone()));
    let complete: Vec<&str> = names
        .iter()
        .filter(|name| {
            matches!(
                experiment::RunFolder::read(&trials.join(name.as_str())),
                Ok(experiment::RunFolder::Complete)
            )
        })
        .map(String::as_str)
        .collect();
    const SHOWN: usize = 10;
    let show = |items: &[&str]| {
        let mut text = items
            .iter()
            .take(SHOWN)
            .copied()
            .collect::<Vec<_>>()
            .join(", ");
        if items.len() > SHOWN {
            text.push_str(&format!(" and {} more", items.len() - SHOWN));
        }
        text
    };
    let all: Vec<&str> = names.iter().map(String::as_str).collect();
    Err(Error::Message(format!(
        "{} records no sweep (it is missing or empty), but {} holds {} trial folder(s) ({}), \
         {} of them complete ({}): a new sweep would train over them. Restore the store \
         from a copy and run again, or move {} away to start afresh, or give this sweep \
         another --out",
        store.display(),
        trials.display(),
        names.len(),
        show(&all),
        complete.len(),
        if complete.is_empty() {
            "none".to_string()
        } else {
            show(&complete)
        },
        trials.display()
    )))
}

fn remove_folder(folder: &Path) -> Result<()> {
    match std::fs::remove_dir_all(folder) {
        Err(error) if error.kind() != std::io::ErrorKind::NotFound => Err(Error::io(folder, error)),
        _ => Ok(()),
    }
}

/// Refuses a store whose trials differ from the ones `sweep` resolves to, naming what
/// differs: the file's lines, the trials only in one of them, the configs that changed.
fn check_same(
    stored: &StoredSweep,
    records: &[TrialRecord],
    sweep: &Sweep,
    store: &Path,
) -> Result<()> {
    let same = records.len() == sweep.trials.len()
        && records.iter().zip(&sweep.trials).all(|(record, trial)| {
            record.id == trial.id as i64
                && record.overrides == trial.overrides_json()
                && record.config == trial.config.to_toml()
        });
    if same {
        return Ok(());
    }
    const SHOWN: usize = 5;
    let list = |items: Vec<String>| {
        let more = items.len().saturating_sub(SHOWN);
        let mut text = items.into_iter().take(SHOWN).collect::<Vec<_>>().join("; ");
        if more > 0 {
            text.push_str(&format!("; and {more} more"));
        }
        text
    };
    let mut lines = Vec::new();
    if stored.hash != sweep.hash {
        let (gone, new) = line_difference(&stored.text, &sweep.text);
        lines.push(format!(
            "  the file: lines only in the store's copy: {}; only in {}: {}",
            quote_lines(&gone),
            sweep.file,
            quote_lines(&new)
        ));
    }
    let by_overrides = |pairs: Vec<(String, i64, String)>| -> BTreeMap<String, (i64, String)> {
        pairs
            .into_iter()
            .map(|(overrides, id, config)| (overrides, (id, config)))
            .collect()
    };
    let old = by_overrides(
        records
            .iter()
            .map(|record| (record.overrides.clone(), record.id, record.config.clone()))
            .collect(),
    );
    let new = by_overrides(
        sweep
            .trials
            .iter()
            .map(|trial| {
                (
                    trial.overrides_json(),
                    trial.id as i64,
                    trial.config.to_toml(),
                )
            })
            .collect(),
    );
    let only = |a: &BTreeMap<String, (i64, String)>, b: &BTreeMap<String, (i64, String)>| {
        a.iter()
            .filter(|(overrides, _)| !b.contains_key(*overrides))
            .map(|(overrides, (id, _))| format!("#{id} {overrides}"))
            .collect::<Vec<_>>()
    };
    let (removed, added) = (only(&old, &new), only(&new, &old));
    lines.push(format!(
        "  trials: {} in the store, {} now",
        records.len(),
        sweep.trials.len()
    ));
    if !removed.is_empty() {
        lines.push(format!("  only in the store: {}", list(removed)));
    }
    if !added.is_empty() {
        lines.push(format!("  only in the file now: {}", list(added)));
    }
    let mut changed: Vec<(i64, String)> = old
        .iter()
        .filter_map(|(overrides, (id, config))| {
            let (new_id, new_config) = new.get(overrides)?;
            if new_config != config {
                let (gone, came) = line_difference(config, new_config);
                Some(format!(
                    "#{id} {overrides}: config {} -> {}",
                    quote_lines(&gone),
                    quote_lines(&came)
                ))
            } else if new_id != id {
                Some(format!("#{id} {overrides} is now #{new_id}"))
            } else {
                None
            }
            .map(|text| (*id, text))
        })
        .collect();
    changed.sort();
    if !changed.is_empty() {
        lines.push(format!(
            "  changed: {}",
            list(changed.into_iter().map(|(_, text)| text).collect())
        ));
    }
    Err(Error::Message(format!(
        "{} holds the trials of {} as it was (hash {}); {} (hash {}) now resolves to other \
         trials, and their results are not mixed:\n{}\nrun the original file to finish the \
         stored sweep, or give the changed one a new --out",
        store.display(),
        stored.file,
        stored.hash,
        sweep.file,
        sweep.hash,
        lines.join("\n")
    )))
}

/// The lines of `a` not in `b`, and of `b` not in `a`, blank ones left out.
fn line_difference<'t>(a: &'t str, b: &'t str) -> (Vec<&'t str>, Vec<&'t str>) {
    let set = |text: &'t str| -> std::collections::BTreeSet<&'t str> {
        text.lines()
            .map(str::trim)
            .filter(|line| !line.is_empty())
            .collect()
    };
    let (a_lines, b_lines) = (set(a), set(b));
    (
        a_lines.difference(&b_lines).copied().collect(),
        b_lines.difference(&a_lines).copied().collect(),
    )
}

fn quote_lines(lines: &[&str]) -> String {
    if lines.is_empty() {
        return "(none)".into();
    }
    lines
        .iter()
        .map(|line| format!("`{line}`"))
        .collect::<Vec<_>>()
        .join(", ")
}
