//! What igoal writes besides figures: learning-curve aggregation, the CSVs, the one number
//! rule of every CSV and JSON file, TensorBoard event files, and the atomic file writer they
//! and the figures share.
//!
//! This module names only `crate::atomic_file` and the external crates `thiserror`,
//! `serde`, `serde_json`, `prost` and `crc32c`.
//!
//! * [`Curve`]: per-seed series of `(training_step, value)` → points `(step, median, lq,
//!   uq)`, quartiles as numpy's default `np.percentile(..., method="linear")`.
//! * [`LongTable`]: the per-seed CSV (`seed,step,<metric>,...`); [`write_curve_csv`] and
//!   [`read_curve_csv`]: the paper's aggregate CSV (`episode,median,lq,uq`, `episode`
//!   holding the training step). Files are written atomically ([`write_atomic`]).
//! * [`number`]: 13 significant digits, then the shortest decimal, in every CSV and JSON.
//! * [`events`]: TensorBoard event files ([`EventWriter`]: scalars at env steps, TFRecords
//!   of `Event` protobufs), which `tensorboard --logdir` reads while a run writes them.
//! * [`ReportError`]: everything that can go wrong while aggregating, writing, drawing
//!   (`figures`) or writing a report page (`report`).
//!
//! ```ignore
//! let mut table = LongTable::new(&PAPER_METRICS)?;
//! table.push(seed, step, vec![success_rate, mean_success_length, mean_td_error])?;
//! let her = table.curve("success_rate")?;
//! write_curve_csv("results/her_succ.csv".as_ref(), &her)?;
//! ```

mod csv;
mod curve;
mod error;
pub mod events;
mod io;
pub mod number;

pub use self::csv::{
    LongRow, LongTable, PAPER_METRICS, SeedSeries, read_curve_csv, write_curve_csv,
};
pub use self::curve::{Curve, CurvePoint, percentile_linear};
pub use self::error::ReportError;
pub use self::events::EventWriter;
pub use self::io::write_atomic;

/// `count` and the noun in its number: "1 seed", "2 seeds", "0 trials".
pub fn counted(count: u64, one: &str, many: &str) -> String {
    format!("{count} {}", if count == 1 { one } else { many })
}
