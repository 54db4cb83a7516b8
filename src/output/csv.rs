//! CSV files: the per-seed long table and the paper's aggregate curve table.
//!
//! Numbers are written by [`super::number::csv`]: rounded to 13 significant digits, then
//! the shortest decimal of that (`{}` for `f64`), so float noise such as
//! `0.9624999999999999` reads `0.9625` and a file read back is within 5e-13 of the values;
//! NaN is written as `NaN`. No field is ever quoted (metric names may not contain `,`,
//! `"`, or line breaks).

use std::fmt::Write as _;
use std::path::Path;

use super::curve::{Curve, CurvePoint};
use super::error::ReportError;
use super::io::{read_to_string, write_atomic};

/// Per-seed series of one metric: `(seed, [(step, value)])`.
pub type SeedSeries = (u64, Vec<(u64, f64)>);

/// The metrics the paper logs per eval point, in the order of the long CSV columns.
pub const PAPER_METRICS: [&str; 3] = ["success_rate", "mean_success_length", "mean_td_error"];

/// One row of the long table: the metric values (NaN allowed) of one seed at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct LongRow {
    pub seed: u64,
    pub step: u64,
    pub values: Vec<f64>,
}

/// The per-seed long table: columns `seed,step,<metrics...>`.
#[derive(Debug, Clone, PartialEq)]
pub struct LongTable {
    metrics: Vec<String>,
    rows: Vec<LongRow>,
}

impl LongTable {
    /// An empty table with the given metric columns (e.g. [`PAPER_METRICS`]): non-empty,
    /// distinct names without commas, quotes, line breaks or surrounding spaces, and
    /// neither `seed` nor `step`.
    pub fn new<S: AsRef<str>>(metrics: &[S]) -> Result<Self, ReportError> {
        let metrics: Vec<String> = metrics.iter().map(|m| m.as_ref().to_string()).collect();
        if metrics.is_empty() {
            return Err(ReportError::Table("at least one metric is needed".into()));
        }
        for (i, m) in metrics.iter().enumerate() {
            let problem = if m.is_empty() || m.contains([',', '"', '\n', '\r']) || m != m.trim() {
                "must be non-empty, without surrounding spaces, commas, quotes or line breaks"
            } else if m == "seed" || m == "step" {
                "is reserved"
            } else if metrics[..i].contains(m) {
                "is given twice"
            } else {
                continue;
            };
            return Err(ReportError::Table(format!("metric name {m:?} {problem}")));
        }
        let rows = Vec::new();
        Ok(LongTable { metrics, rows })
    }

    /// All rows, in insertion (file) order.
    pub fn rows(&self) -> &[LongRow] {
        &self.rows
    }

    /// Appends a row; `values` must have one value per metric.
    pub fn push(&mut self, seed: u64, step: u64, values: Vec<f64>) -> Result<(), ReportError> {
        if values.len() != self.metrics.len() {
            return Err(ReportError::Table(format!(
                "row for seed {seed} step {step} has {} values, expected {} ({})",
                values.len(),
                self.metrics.len(),
                self.metrics.join(",")
            )));
        }
        self.rows.push(LongRow { seed, step, values });
        Ok(())
    }

    /// `(seed, [(step, value)])` for one metric, seeds in order of first appearance,
    /// each series sorted by step.
    pub fn series(&self, metric: &str) -> Result<Vec<SeedSeries>, ReportError> {
        let index = self.metrics.iter().position(|m| m == metric);
        let index = index.ok_or_else(|| {
            let columns = self.metrics.join(",");
            ReportError::Table(format!("unknown metric {metric:?}; columns are {columns}"))
        })?;
        let mut out: Vec<SeedSeries> = Vec::new();
        for row in &self.rows {
            let point = (row.step, row.values[index]);
            match out.iter_mut().find(|(seed, _)| *seed == row.seed) {
                Some((_, points)) => points.push(point),
                None => out.push((row.seed, vec![point])),
            }
        }
        out.iter_mut()
            .for_each(|(_, points)| points.sort_by_key(|p| p.0));
        Ok(out)
    }

    /// Aggregates one metric over seeds (see [`Curve::aggregate`]).
    pub fn curve(&self, metric: &str) -> Result<Curve, ReportError> {
        let series: Vec<_> = self.series(metric)?.into_iter().map(|(_, v)| v).collect();
        Curve::aggregate(&series)
    }

    /// The CSV text: header `seed,step,<metrics>` and one line per row.
    pub fn to_csv_string(&self) -> String {
        let mut s = format!("seed,step,{}\n", self.metrics.join(","));
        for row in &self.rows {
            let _ = write!(s, "{},{}", row.seed, row.step);
            for &v in &row.values {
                let _ = write!(s, ",{}", super::number::csv(v));
            }
            s.push('\n');
        }
        s
    }

    /// Writes the table atomically (temp file + rename).
    pub fn write_csv(&self, path: &Path) -> Result<(), ReportError> {
        write_atomic(path, self.to_csv_string().as_bytes())
    }
}

/// Writes `curve` with the paper's columns `episode,median,lq,uq` (`episode` holds the
/// training step, as in the paper's pgfplots data files) atomically.
pub fn write_curve_csv(path: &Path, curve: &Curve) -> Result<(), ReportError> {
    let mut s = String::from("episode,median,lq,uq\n");
    for p in &curve.points {
        let [median, lq, uq] = [p.median, p.lq, p.uq].map(super::number::csv);
        let _ = writeln!(s, "{},{median},{lq},{uq}", p.step);
    }
    write_atomic(path, s.as_bytes())
}

/// Reads an `episode,median,lq,uq` file (as written by [`write_curve_csv`]).
pub fn read_curve_csv(path: &Path) -> Result<Curve, ReportError> {
    let text = read_to_string(path)?;
    let error = |line: usize, msg: String| {
        let path = path.to_path_buf();
        ReportError::Csv { path, line, msg }
    };
    let mut lines = text.lines().enumerate();
    let header = lines.next().map_or("", |(_, line)| line.trim());
    if header != "episode,median,lq,uq" {
        let msg = format!("header must be episode,median,lq,uq, found {header:?}");
        return Err(error(1, msg));
    }
    let mut points = Vec::new();
    for (i, line) in lines.filter(|(_, line)| !line.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != 4 {
            return Err(error(i + 1, format!("{} fields, expected 4", f.len())));
        }
        let step = f[0]
            .parse()
            .map_err(|e| error(i + 1, format!("episode {:?}: {e}", f[0])));
        let value = |s: &str| {
            s.parse()
                .map_err(|e| error(i + 1, format!("value {s:?}: {e}")))
        };
        let (median, lq, uq) = (value(f[1])?, value(f[2])?, value(f[3])?);
        points.push(CurvePoint {
            step: step?,
            median,
            lq,
            uq,
        });
    }
    Ok(Curve { points })
}
