//! The run folder's lifecycle: its `status` file, where it keeps checkpoints and snapshots,
//! what it holds before a run starts (nothing, a complete run, an incomplete one that
//! resumes), the checks before resuming a run or an experiment, and the lock that lets one
//! process at a time train into it.

use std::path::{Path, PathBuf};

use super::merge::{config_table, differing_keys};
use super::{Experiment, RunConfig};
use crate::checkpoint;
use crate::error::{Error, Result};
use crate::output::write_atomic;

/// How a run treats its folder ([`open`], [`complete`]).
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum Stage {
    /// A run of its own: its checkpoints go when it completes.
    Run,
    /// A stage of an experiment: each seed also checkpoints when it completes, and the
    /// checkpoints stay until the experiment completes, so that resuming the experiment
    /// can read this run back without training or touching it ([`Stage::Reload`]).
    Part,
    /// A complete stage of an experiment being resumed: every seed is restored from its
    /// final checkpoint and nothing is written.
    Reload,
}

/// Prepares `out` for a run of `config` as `stage`: a new folder gets its `config.toml`, an
/// incomplete one of the same config resumes, a complete one is refused (a stage being
/// reloaded must be complete and keep every seed's final checkpoint); then, unless reloaded,
/// its status says `running`.
pub(super) fn open(out: &Path, config: &RunConfig, stage: Stage) -> Result<()> {
    match (RunFolder::read(out)?, stage) {
        (RunFolder::Complete, Stage::Reload) => {
            let config_path = out.join("config.toml");
            check_same_config(out, &RunConfig::load(&config_path)?, config)?;
            if let Some(seed) = config
                .seed_range()
                .find(|&seed| !checkpoint_file(out, seed).is_file())
            {
                return Err(Error::Message(format!(
                    "{} is complete but keeps no final checkpoint of seed {seed} to read \
                     it back for the experiment's summary; remove that folder to train \
                     it again",
                    out.display()
                )));
            }
        }
        (_, Stage::Reload) => unreachable!("only complete stages are reloaded"),
        (RunFolder::New, _) => {
            prepare_out(out)?;
            write_atomic(&out.join("config.toml"), config.to_toml().as_bytes())?;
        }
        (RunFolder::Complete, _) => return Err(complete_error(out)),
        (RunFolder::Incomplete { config: found, .. }, _) => check_same_config(out, &found, config)?,
    }
    if stage != Stage::Reload {
        write_status(out, "running")?;
        super::provenance::record_start(out)?;
    }
    Ok(())
}

/// Records in `out`'s status file whatever stopped a run that wrote `running` (a seed's
/// error, a full disk, a panic), so the folder never claims a run is going on.
pub(super) fn record_failure<T>(out: &Path, result: &std::thread::Result<Result<T>>) {
    // An interruption wrote its own status (how to resume); writing this is best effort:
    // the disk may be what failed.
    let reason = match result {
        Ok(Ok(_)) | Ok(Err(Error::Interrupted { .. })) => None,
        Ok(Err(error)) => Some(error.to_string()),
        Err(panic) => Some(format!("panicked: {}", panic_message(panic.as_ref()))),
    };
    if let Some(reason) = reason {
        let _ = write_status(out, &format!("failed: {}", one_line_text(&reason)));
    }
}

/// Records why a run's seeds stopped: an interruption with the command that resumes it,
/// else the error.
pub(super) fn record_stop(out: &Path, error: &Error) -> Result<()> {
    let status = match error {
        Error::Interrupted { signal, .. } => format!(
            "interrupted: by {signal}; resume with `igoal train --resume {}`",
            out.display()
        ),
        error => format!("failed: {error}"),
    };
    write_status(out, &status)
}

/// Marks `out` complete; a run of its own also removes its checkpoints (an experiment's
/// stage keeps them until the experiment completes).
pub(super) fn complete(out: &Path, stage: Stage) -> Result<()> {
    write_status(out, "complete")?;
    if stage == Stage::Run {
        remove_checkpoints(out)?;
    }
    Ok(())
}

/// The file a folder's run or experiment was started with, which resumes it:
/// `experiment.toml` where it exists, else `config.toml`.
pub fn config_file(out: &Path) -> PathBuf {
    let experiment = out.join("experiment.toml");
    if experiment.exists() {
        experiment
    } else {
        out.join("config.toml")
    }
}

/// A panic's message, where it has one.
pub(super) fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|text| text.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// `text` on one line (a status file holds one).
fn one_line_text(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Removes a complete folder's checkpoints: they have served.
pub(super) fn remove_checkpoints(out: &Path) -> Result<()> {
    let checkpoints = out.join(CHECKPOINT_DIR);
    if checkpoints.exists() {
        std::fs::remove_dir_all(&checkpoints).map_err(|error| Error::io(&checkpoints, error))?;
    }
    Ok(())
}

/// The run folder's status file: `running`, `complete`, `failed: ...` or `interrupted: ...`.
pub const STATUS_FILE: &str = "status";

/// The run folder's checkpoints, `seed-K.ckpt` each.
pub const CHECKPOINT_DIR: &str = "checkpoints";

/// Where a run folder keeps seed `seed`'s checkpoint.
pub fn checkpoint_file(out: &Path, seed: u64) -> PathBuf {
    out.join(CHECKPOINT_DIR).join(format!("seed-{seed}.ckpt"))
}

pub(super) fn write_status(out: &Path, status: &str) -> Result<()> {
    write_atomic(&out.join(STATUS_FILE), format!("{status}\n").as_bytes())?;
    Ok(())
}

fn complete_error(out: &Path) -> Error {
    Error::Message(format!(
        "{} holds a complete run (its status file says `complete`); a complete run is never \
         touched: choose another --out",
        out.display()
    ))
}

/// What an output folder holds before a run starts.
#[derive(Debug)]
pub enum RunFolder {
    /// Nothing of a run: a fresh run starts.
    New,
    /// A complete run.
    Complete,
    /// A run that has not completed (killed, interrupted or failed): it resumes from its
    /// checkpoints. `status` is its status file's line.
    Incomplete {
        status: String,
        config: Box<RunConfig>,
    },
}

impl RunFolder {
    /// Reads `out`'s `config.toml` and status. A run written before status files existed
    /// counts as complete if it has a `summary.json`; an experiment folder is refused.
    pub fn read(out: &Path) -> Result<RunFolder> {
        if !out.join("config.toml").exists() {
            if out.join("experiment.toml").exists() {
                return Err(Error::Message(format!(
                    "{} holds an experiment (experiment.toml exists), not a run; resume it \
                     with the experiment's config or preset, or choose another --out",
                    out.display()
                )));
            }
            return Ok(RunFolder::New);
        }
        let status_path = out.join(STATUS_FILE);
        let status = match std::fs::read_to_string(&status_path) {
            Ok(text) => text.trim().to_string(),
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => {
                if out.join("summary.json").exists() {
                    return Ok(RunFolder::Complete);
                }
                "killed (no status file)".to_string()
            }
            Err(error) => return Err(Error::io(status_path, error)),
        };
        if status == "complete" {
            return Ok(RunFolder::Complete);
        }
        let status = reader_status(out, status);
        let config = RunConfig::load(&out.join("config.toml"))?;
        Ok(RunFolder::Incomplete {
            status,
            config: Box::new(config),
        })
    }
}

/// A run folder's status as a reader shows it: `running` written by a process that is gone
/// (killed by SIGKILL, say, which leaves no time to write anything) reads `interrupted
/// (process N is gone); resume with ...`. The writer is alive while it holds the OS lock
/// on `train.lock` (which names its pid), in the folder or, for an experiment's variant,
/// the folder above; a folder without one (a sweep's trial) is taken at its word.
pub fn reader_status(out: &Path, status: String) -> String {
    if status != "running" {
        return status;
    }
    let lock = |dir: &Path| {
        let path = dir.join(TRAIN_LOCK_FILE);
        std::fs::File::open(&path).ok().map(|file| (path, file))
    };
    let Some((path, file)) = lock(out).or_else(|| out.parent().and_then(lock)) else {
        return status;
    };
    match file.try_lock() {
        Ok(()) => {
            let pid = std::fs::read_to_string(&path).unwrap_or_default();
            let process = match pid.trim() {
                "" => "its process".to_string(),
                pid => format!("process {pid}"),
            };
            format!(
                "interrupted ({process} is gone); resume with `igoal train --resume {}`",
                path.parent().unwrap_or(out).display()
            )
        }
        Err(_) => status,
    }
}

/// What resuming `out` will do, one line per seed (`None` for a new folder): for `igoal
/// train` to say before it trains.
pub fn describe_resume(out: &Path) -> Result<Option<String>> {
    let RunFolder::Incomplete { status, config } = RunFolder::read(out)? else {
        return Ok(None);
    };
    let mut text = format!(
        "{} holds an incomplete run (status: {status}); resuming it:",
        out.display()
    );
    for seed in config.seed_range() {
        let path = checkpoint_file(out, seed);
        let line = match checkpoint::read(&path, config.env.as_str(), &config.hash()) {
            Ok((header, _)) => format!(
                "seed {seed} continues from its checkpoint at {} env steps",
                header.env_steps
            ),
            Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {
                format!("seed {seed} starts from step 0 (no checkpoint yet)")
            }
            Err(error) => return Err(error),
        };
        text.push_str("\n  ");
        text.push_str(&line);
    }
    Ok(Some(text))
}

/// Refuses to resume a folder written under another config, naming the fields that differ.
fn check_same_config(out: &Path, found: &RunConfig, config: &RunConfig) -> Result<()> {
    if found == config {
        return Ok(());
    }
    let mut fields = Vec::new();
    differing_keys("", &config_table(found), &config_table(config), &mut fields);
    if fields.is_empty() {
        // The same TOML with values that only compare unequal (NaN): nothing to name.
        return Ok(());
    }
    Err(Error::Message(format!(
        "{} holds an incomplete run of another config; these fields differ (folder vs now): \
         {}; resume with the folder's config (`igoal train --resume {}`) or choose another \
         --out",
        out.display(),
        fields.join(", "),
        out.display()
    )))
}

/// The lock file of a folder `igoal train` writes (a run's or an experiment's).
pub const TRAIN_LOCK_FILE: &str = "train.lock";

/// The exclusive right to train into a folder, held until dropped or the process dies:
/// an OS lock (`flock` on Linux, through [`std::fs::File::try_lock`]) on
/// `<out>/train.lock`, which also holds the holder's pid. A second `igoal train` on the
/// same `--out` is refused, naming that pid, as a second sweep on a store is.
pub struct TrainLock {
    _file: std::fs::File,
}

impl TrainLock {
    /// Takes the lock of `out` (created if needed); an error naming the holder if another
    /// process has it, or if `out` exists and is not a folder.
    pub fn acquire(out: &Path) -> Result<TrainLock> {
        use std::io::Write as _;
        if out.exists() && !out.is_dir() {
            return Err(Error::parameter(
                "--out",
                format!(
                    "{} exists and is not a folder; a run's --out is a folder (config.toml, \
                     CSVs, figures, snapshots/): name a new or existing folder",
                    out.display()
                ),
            ));
        }
        std::fs::create_dir_all(out).map_err(|error| Error::io(out, error))?;
        let path = out.join(TRAIN_LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|error| Error::io(&path, error))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = match std::fs::read_to_string(&path) {
                    Ok(text) if !text.trim().is_empty() => format!("pid {}", text.trim()),
                    _ => "pid unknown".into(),
                };
                return Err(Error::Message(format!(
                    "{} is being trained into by another igoal process ({holder}; it holds \
                     {}): wait for it to finish, or choose another --out",
                    out.display(),
                    path.display()
                )));
            }
            Err(std::fs::TryLockError::Error(error)) => return Err(Error::io(&path, error)),
        }
        file.set_len(0)
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .map_err(|error| Error::io(&path, error))?;
        Ok(TrainLock { _file: file })
    }
}

/// Whether a process holds `out`'s train lock now, that is whether an `igoal train` is
/// training into it (a killed one's lock is gone with it). Probing takes the lock for a
/// moment when it is free.
pub fn train_lock_held(out: &Path) -> bool {
    let Ok(file) = std::fs::File::open(out.join(TRAIN_LOCK_FILE)) else {
        return false;
    };
    matches!(
        file.try_lock_shared(),
        Err(std::fs::TryLockError::WouldBlock)
    )
}

/// Refuses to write into a folder that already holds a run: nothing written is lost.
fn prepare_out(out: &Path) -> Result<()> {
    refuse_existing(out)?;
    std::fs::create_dir_all(out.join("snapshots")).map_err(|error| Error::io(out, error))
}

/// An error if `out` already holds a run (`config.toml`) or an experiment (`experiment.toml`).
pub(super) fn refuse_existing(out: &Path) -> Result<()> {
    for (file, what) in [
        ("config.toml", "a run"),
        ("experiment.toml", "an experiment"),
    ] {
        if out.join(file).exists() {
            return Err(Error::Message(format!(
                "{} already holds {what} ({file} exists); choose another --out or remove it",
                out.display()
            )));
        }
    }
    Ok(())
}

/// Where a run folder keeps seed `seed`'s final network.
pub(super) fn final_snapshot(seed: u64) -> PathBuf {
    PathBuf::from(format!("snapshots/seed-{seed}.safetensors"))
}

/// Where a run folder keeps the snapshot IGOAL took of seed `seed` at `step`.
pub(super) fn taken_snapshot(seed: u64, step: u64) -> PathBuf {
    PathBuf::from(format!("snapshots/seed-{seed}/step-{step}.safetensors"))
}

/// Whether `out` holds this experiment, incomplete (then it resumes); an error if it holds
/// a complete one or another experiment.
pub(super) fn check_resumable_experiment(experiment: &Experiment, out: &Path) -> Result<bool> {
    let path = out.join("experiment.toml");
    let found = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(error) => return Err(Error::io(path, error)),
    };
    let status = std::fs::read_to_string(out.join(STATUS_FILE)).unwrap_or_default();
    if status.trim() == "complete" || (status.is_empty() && out.join("summary.json").exists()) {
        return Err(Error::Message(format!(
            "{} holds a complete experiment; a complete experiment is never touched: choose \
             another --out",
            out.display()
        )));
    }
    let expected = experiment.to_toml();
    if found != expected {
        let differing: Vec<String> = found
            .lines()
            .zip(expected.lines())
            .filter(|(a, b)| a != b)
            .take(4)
            .map(|(a, b)| format!("`{a}` vs `{b}`"))
            .collect();
        return Err(Error::Message(format!(
            "{} holds an incomplete experiment of another config; experiment.toml differs \
             (folder vs now): {}; resume with the same config or choose another --out",
            out.display(),
            if differing.is_empty() {
                "in its length".to_string()
            } else {
                differing.join(", ")
            }
        )));
    }
    Ok(true)
}
