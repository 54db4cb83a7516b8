//! The error type of the report module.

use std::path::PathBuf;

/// Everything that can go wrong while aggregating, writing or drawing.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file-system operation failed; `path` is the file or directory involved.
    #[error("I/O error during {op} of {}: {source}", path.display())]
    Io {
        /// What was being done ("write", "rename", "read", "create directory", ...).
        op: &'static str,
        /// The path the operation was about.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// No seeds, or no common eval points, or an empty figure.
    #[error("empty input: {0}")]
    Empty(String),
    /// A value was NaN or infinite.
    #[error("non-finite value {value} in seed #{seed} at step {step}")]
    NonFinite {
        /// Index of the seed series (0-based, in input order).
        seed: usize,
        /// Training step of the offending sample.
        step: u64,
        /// The value (NaN or ±inf).
        value: f64,
    },
    /// Seeds were not sampled at the same steps, or steps are not strictly increasing.
    #[error(
        "step mismatch in seed #{seed} at index {index}: expected step {expected}, found {found}"
    )]
    StepMismatch {
        /// Index of the seed series (0-based).
        seed: usize,
        /// Index of the sample within the series.
        index: usize,
        /// The step seed #0 has there (or a value greater than the previous step).
        expected: u64,
        /// The step this seed has there.
        found: u64,
    },
    /// Steps of a series are not strictly increasing.
    #[error(
        "steps of seed #{seed} are not strictly increasing at index {index} ({prev} then {next})"
    )]
    UnsortedSteps {
        /// Index of the seed series (0-based).
        seed: usize,
        /// Index of the sample that is not larger than its predecessor.
        index: usize,
        /// Previous step.
        prev: u64,
        /// This step.
        next: u64,
    },
    /// A CSV file could not be parsed.
    #[error("{}:{line}: {msg}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// Invalid table contents (bad metric names, wrong number of values, unknown metric).
    #[error("invalid table: {0}")]
    Table(String),
    /// Invalid figure description (size, ragged heatmap, ...).
    #[error("invalid figure: {0}")]
    Figure(String),
    /// Rasterising or PNG-encoding failed.
    #[error("rendering {} failed: {msg}", if path.as_os_str().is_empty() { "<in-memory figure>".into() } else { path.display().to_string() })]
    Render {
        /// Target path (empty when rendering to memory).
        path: PathBuf,
        /// What failed.
        msg: String,
    },
}

impl<E: std::error::Error + Send + Sync> From<plotters::drawing::DrawingAreaErrorKind<E>>
    for ReportError
{
    fn from(e: plotters::drawing::DrawingAreaErrorKind<E>) -> Self {
        ReportError::Render {
            path: PathBuf::new(),
            msg: e.to_string(),
        }
    }
}
