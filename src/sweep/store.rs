//! The SQLite store of a sweep (`DIR/sweep.sqlite`, WAL mode; [`SCHEMA`]): the sweep file,
//! one row per trial with its status, and every evaluation of every done trial. A trial's
//! evaluation rows and its `done` status are written in one transaction.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OpenFlags, OptionalExtension, TransactionBehavior, params};

use super::file::Sweep;
use crate::config_enum::{ConfigName, config_enum};
use crate::error::{Error, Result};
use crate::run::SEED_METRICS;

/// The store's tables (`src/sweep/schema.sql`; the Python door reads the same file).
pub const SCHEMA: &str = include_str!("schema.sql");

/// `PRAGMA user_version` of a store with [`SCHEMA`].
pub const SCHEMA_VERSION: i32 = 1;

/// The store's file name inside a sweep's output folder.
pub const STORE_FILE: &str = "sweep.sqlite";

config_enum! {
    /// Where a trial stands.
    #[names = "lowercase"]
    pub enum TrialStatus {
        Pending,
        Running,
        Done,
        Failed,
    }
}

impl ConfigName for TrialStatus {
    const PARAMETER: &'static str = "trial status";
}

/// The sweep row: the file the store was made from.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StoredSweep {
    pub file: String,
    pub text: String,
    pub hash: String,
    pub created: f64,
    pub igoal_version: String,
}

/// One row of `trials`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TrialRecord {
    pub id: i64,
    /// The resolved run config, as `config.toml` writes it.
    pub config: String,
    /// The grid and random keys of this trial, a JSON object.
    pub overrides: String,
    pub status: TrialStatus,
    pub error: Option<String>,
    pub pid: Option<i64>,
    pub attempts: i64,
    pub started: Option<f64>,
    pub finished: Option<f64>,
    pub seconds: Option<f64>,
    /// The run folder, relative to the sweep's output folder.
    pub folder: PathBuf,
    pub median_final_success: Option<f64>,
}

/// One row of `evals`: an evaluation of one seed of one trial; `metrics` follow
/// [`SEED_METRICS`], NaN stored as NULL (`None`).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EvalRow {
    pub trial: i64,
    pub seed: u64,
    pub step: u64,
    pub metrics: Vec<Option<f64>>,
}

/// An open store.
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

pub(crate) fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |elapsed| elapsed.as_secs_f64())
}

fn to_i64(value: u64, what: &str) -> Result<i64> {
    i64::try_from(value).map_err(|_| {
        Error::parameter(
            what,
            format!("{value} does not fit a SQLite integer (at most 2^63 - 1)"),
        )
    })
}

impl Store {
    /// Opens the store of the sweep in `dir` (for reading: `--status`, the tests); an error
    /// naming the folder if there is none.
    pub fn open(dir: &Path) -> Result<Store> {
        let path = dir.join(STORE_FILE);
        if !path.is_file() {
            return Err(Error::Message(format!(
                "{} has no sweep store ({STORE_FILE}); run `igoal sweep FILE --out {}` first",
                dir.display(),
                dir.display()
            )));
        }
        let conn = Connection::open_with_flags(&path, OpenFlags::SQLITE_OPEN_READ_WRITE)
            .map_err(|error| db_error(&path, error))?;
        let store = Store { conn, path };
        store.configure()?;
        store.check_version()?;
        Ok(store)
    }

    /// Opens or creates the store in `dir` for a sweep to write (the caller holds the
    /// sweep lock), with the schema in place.
    pub(crate) fn create(dir: &Path) -> Result<Store> {
        let path = dir.join(STORE_FILE);
        let conn = Connection::open(&path).map_err(|error| db_error(&path, error))?;
        let mut store = Store { conn, path };
        store.configure()?;
        if store.version()? == 0 {
            let created = store.write(|transaction| {
                transaction.execute_batch(SCHEMA)?;
                transaction.pragma_update(None, "user_version", SCHEMA_VERSION)
            });
            store.db(created)?;
        }
        store.check_version()?;
        Ok(store)
    }

    /// Runs `body` in one `BEGIN IMMEDIATE` transaction, committed if it succeeds.
    fn write(
        &mut self,
        body: impl FnOnce(&rusqlite::Transaction) -> rusqlite::Result<()>,
    ) -> rusqlite::Result<()> {
        let transaction = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        body(&transaction)?;
        transaction.commit()
    }

    fn version(&self) -> Result<i32> {
        self.db(self
            .conn
            .pragma_query_value(None, "user_version", |row| row.get(0)))
    }

    fn configure(&self) -> Result<()> {
        let mode: String =
            self.db(self
                .conn
                .pragma_update_and_check(None, "journal_mode", "WAL", |row| row.get(0)))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(Error::Message(format!(
                "{}: could not switch to WAL mode (journal mode {mode})",
                self.path.display()
            )));
        }
        // FULL: a commit is on disk before the trial counts as done.
        self.db(self.conn.pragma_update(None, "synchronous", "FULL"))?;
        self.db(self.conn.pragma_update(None, "foreign_keys", true))?;
        self.db(self.conn.busy_timeout(std::time::Duration::from_secs(10)))
    }

    fn check_version(&self) -> Result<()> {
        let version = self.version()?;
        if version != SCHEMA_VERSION {
            return Err(Error::Message(format!(
                "{}: store schema version {version}, this igoal reads version \
                 {SCHEMA_VERSION}; use the igoal that made it, or a new --out",
                self.path.display()
            )));
        }
        Ok(())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn db<T>(&self, result: rusqlite::Result<T>) -> Result<T> {
        result.map_err(|error| db_error(&self.path, error))
    }

    /// The sweep file the store was made from; `None` for a new store.
    pub fn stored_sweep(&self) -> Result<Option<StoredSweep>> {
        self.db(self
            .conn
            .query_row(
                "SELECT file, text, hash, created, igoal_version FROM sweep WHERE id = 1",
                [],
                |row| {
                    Ok(StoredSweep {
                        file: row.get(0)?,
                        text: row.get(1)?,
                        hash: row.get(2)?,
                        created: row.get(3)?,
                        igoal_version: row.get(4)?,
                    })
                },
            )
            .optional())
    }

    /// Records a new sweep and its trials, all pending, in one transaction.
    pub(crate) fn init(&mut self, sweep: &Sweep) -> Result<()> {
        let written = self.write(|transaction| {
            transaction.execute(
                "INSERT INTO sweep (id, file, text, hash, created, igoal_version) \
                 VALUES (1, ?1, ?2, ?3, ?4, ?5)",
                params![
                    sweep.file,
                    sweep.text,
                    sweep.hash,
                    now(),
                    env!("CARGO_PKG_VERSION")
                ],
            )?;
            let mut insert = transaction.prepare(
                "INSERT INTO trials (id, config, overrides, status, folder) \
                 VALUES (?1, ?2, ?3, 'pending', ?4)",
            )?;
            for trial in &sweep.trials {
                insert.execute(params![
                    trial.id as i64,
                    trial.config.to_toml(),
                    trial.overrides_json(),
                    trial.folder().to_string_lossy(),
                ])?;
            }
            Ok(())
        });
        self.db(written)
    }

    /// Every trial, by id.
    pub fn trials(&self) -> Result<Vec<TrialRecord>> {
        let mut statement = self.db(self.conn.prepare(
            "SELECT id, config, overrides, status, error, pid, attempts, started, finished, \
             seconds, folder, median_final_success FROM trials ORDER BY id",
        ))?;
        let rows = statement.query_map([], |row| {
            let status: String = row.get(3)?;
            Ok((
                status,
                TrialRecord {
                    id: row.get(0)?,
                    config: row.get(1)?,
                    overrides: row.get(2)?,
                    status: TrialStatus::Pending,
                    error: row.get(4)?,
                    pid: row.get(5)?,
                    attempts: row.get(6)?,
                    started: row.get(7)?,
                    finished: row.get(8)?,
                    seconds: row.get(9)?,
                    folder: PathBuf::from(row.get::<_, String>(10)?),
                    median_final_success: row.get(11)?,
                },
            ))
        });
        let rows = self.db(rows.and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>()))?;
        rows.into_iter()
            .map(|(status, mut record)| {
                record.status = status.parse().map_err(|error| {
                    Error::Message(format!(
                        "{}: trial {}: {error}",
                        self.path.display(),
                        record.id
                    ))
                })?;
                Ok(record)
            })
            .collect()
    }

    /// The evaluation rows of one trial, or of every trial, by trial, seed and step.
    pub fn evals(&self, trial: Option<i64>) -> Result<Vec<EvalRow>> {
        let sql = format!(
            "SELECT trial, seed, step, {} FROM evals WHERE ?1 IS NULL OR trial = ?1 \
             ORDER BY trial, seed, step",
            SEED_METRICS.join(", ")
        );
        let mut statement = self.db(self.conn.prepare(&sql))?;
        let rows = statement.query_map([trial], |row| {
            Ok(EvalRow {
                trial: row.get(0)?,
                seed: row.get::<_, i64>(1)? as u64,
                step: row.get::<_, i64>(2)? as u64,
                metrics: (0..SEED_METRICS.len())
                    .map(|index| row.get(3 + index))
                    .collect::<rusqlite::Result<_>>()?,
            })
        });
        self.db(rows.and_then(|rows| rows.collect()))
    }

    /// Sets trials back to pending and deletes their evaluation rows, in one transaction.
    pub(crate) fn reset(&mut self, ids: &[i64]) -> Result<()> {
        let written = self.write(|transaction| {
            for &id in ids {
                transaction.execute("DELETE FROM evals WHERE trial = ?1", [id])?;
                transaction.execute(
                    "UPDATE trials SET status = 'pending', error = NULL, started = NULL, \
                     finished = NULL, seconds = NULL, median_final_success = NULL WHERE id = ?1",
                    [id],
                )?;
            }
            Ok(())
        });
        self.db(written)
    }

    pub(crate) fn mark_running(&mut self, id: i64) -> Result<()> {
        self.db(self.conn.execute(
            "UPDATE trials SET status = 'running', pid = ?2, attempts = attempts + 1, \
             started = ?3 WHERE id = ?1",
            params![id, std::process::id(), now()],
        ))
        .map(drop)
    }

    /// Writes a trial's evaluation rows and marks it done, in one transaction.
    pub(crate) fn finish(
        &mut self,
        id: i64,
        rows: &[EvalRow],
        median_final_success: f64,
        seconds: f64,
    ) -> Result<()> {
        let mut checked = Vec::with_capacity(rows.len());
        for row in rows {
            checked.push((to_i64(row.seed, "seed")?, to_i64(row.step, "step")?));
        }
        let placeholders = vec!["?"; SEED_METRICS.len()].join(", ");
        let sql = format!(
            "INSERT INTO evals (trial, seed, step, {}) VALUES (?, ?, ?, {placeholders})",
            SEED_METRICS.join(", ")
        );
        let written = self.write(|transaction| {
            let mut insert = transaction.prepare(&sql)?;
            for (row, (seed, step)) in rows.iter().zip(checked) {
                let mut values: Vec<&dyn rusqlite::ToSql> = vec![&id, &seed, &step];
                let rounded: Vec<Option<f64>> = row
                    .metrics
                    .iter()
                    .map(|value| value.map(crate::output::number::rounded))
                    .collect();
                values.extend(rounded.iter().map(|value| value as &dyn rusqlite::ToSql));
                insert.execute(values.as_slice())?;
            }
            transaction.execute(
                "UPDATE trials SET status = 'done', error = NULL, finished = ?2, seconds = ?3, \
                 median_final_success = ?4 WHERE id = ?1",
                params![id, now(), seconds, finite(median_final_success)],
            )?;
            Ok(())
        });
        self.db(written)
    }

    pub(crate) fn fail(&mut self, id: i64, error: &str, seconds: f64) -> Result<()> {
        self.db(self.conn.execute(
            "UPDATE trials SET status = 'failed', error = ?2, finished = ?3, seconds = ?4 \
             WHERE id = ?1",
            params![id, error, now(), seconds],
        ))
        .map(drop)
    }
}

/// NaN as SQL NULL; a metric [`crate::output::number::rounded`] as every file writes it.
pub(crate) fn finite(value: f64) -> Option<f64> {
    (!value.is_nan()).then(|| crate::output::number::rounded(value))
}

fn db_error(path: &Path, error: rusqlite::Error) -> Error {
    Error::Message(format!("{}: {error}", path.display()))
}
