//! The error type of igoal's outputs: CSVs, figures and report pages.

use std::path::PathBuf;

/// Everything that can go wrong while aggregating, writing or drawing.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file-system operation (`op`: "write", "rename", "read", ...) on `path` failed.
    #[error("I/O error during {op} of {}: {source}", path.display())]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// No seeds, no common eval points, or a figure without data.
    #[error("empty input: {0}")]
    Empty(String),
    /// A value of seed `seed` (0-based, in input order) was NaN or infinite.
    #[error("non-finite value {value} in seed #{seed} at step {step}")]
    NonFinite { seed: usize, step: u64, value: f64 },
    /// Seeds not sampled at the same, strictly increasing steps.
    #[error("seed #{seed}, sample {index}: {problem}")]
    Steps {
        seed: usize,
        index: usize,
        problem: String,
    },
    /// A CSV file that does not parse (`line` is 1-based).
    #[error("{}:{line}: {msg}", path.display())]
    Csv {
        path: PathBuf,
        line: usize,
        msg: String,
    },
    /// Invalid table contents (metric names, number of values, unknown metric).
    #[error("invalid table: {0}")]
    Table(String),
    /// An invalid figure (size, ragged heatmap, ...).
    #[error("invalid figure: {0}")]
    Figure(String),
    /// A report path igoal will not write: not an `.html` file, or an existing file or
    /// folder that is not a report `igoal report` wrote (see `igoal::report::Page::write`).
    #[error("{}: {reason}", path.display())]
    Refused { path: PathBuf, reason: String },
    /// Rasterising or PNG encoding failed (`path` is empty when rendering to memory).
    #[error("rendering {} failed: {msg}", if path.as_os_str().is_empty() { "<in-memory figure>".into() } else { path.display().to_string() })]
    Render { path: PathBuf, msg: String },
}

impl ReportError {
    pub(crate) fn render(path: &std::path::Path, msg: String) -> Self {
        let path = path.to_path_buf();
        ReportError::Render { path, msg }
    }

    /// This error, naming the figure's file `path` if it is a rendering error.
    pub(crate) fn at(self, path: &std::path::Path) -> Self {
        match self {
            ReportError::Render { msg, .. } => ReportError::render(path, msg),
            e => e,
        }
    }
}

impl<E: std::error::Error + Send + Sync> From<plotters::drawing::DrawingAreaErrorKind<E>>
    for ReportError
{
    fn from(e: plotters::drawing::DrawingAreaErrorKind<E>) -> Self {
        ReportError::render(std::path::Path::new(""), e.to_string())
    }
}
