//! CSV files: the per-seed long table and the paper's aggregate curve table.
//!
//! Numbers are written with Rust's shortest round-trip formatting (`{}` for `f64`), so a
//! file read back gives bit-identical values; NaN is written as `NaN`. No field is ever
//! quoted (metric names may not contain `,`, `"`, or line breaks).

use std::fmt::Write as _;
use std::path::Path;

use super::curve::{Curve, CurvePoint};
use super::error::ReportError;
use super::io::{read_to_string, write_atomic};

/// Per-seed series of one metric: `(seed, [(step, value)])`.
pub type SeedSeries = (u64, Vec<(u64, f64)>);

/// The metrics the paper logs per eval point, in the order of the long CSV columns.
pub const PAPER_METRICS: [&str; 3] = ["success_rate", "mean_success_length", "mean_td_error"];

/// One row of the long table: the metric values of one seed at one eval point.
#[derive(Debug, Clone, PartialEq)]
pub struct LongRow {
    /// Seed of the run.
    pub seed: u64,
    /// Training step of the eval point.
    pub step: u64,
    /// One value per metric, in [`LongTable::metrics`] order. NaN is allowed (e.g. the
    /// mean successful episode length when nothing succeeded).
    pub values: Vec<f64>,
}

/// The per-seed long table: columns `seed,step,<metrics...>`.
#[derive(Debug, Clone, PartialEq)]
pub struct LongTable {
    metrics: Vec<String>,
    rows: Vec<LongRow>,
}

fn check_metric_names(metrics: &[String]) -> Result<(), ReportError> {
    if metrics.is_empty() {
        return Err(ReportError::Table("at least one metric is needed".into()));
    }
    for (i, m) in metrics.iter().enumerate() {
        if m.is_empty() || m.contains([',', '"', '\n', '\r']) || m != m.trim() {
            return Err(ReportError::Table(format!(
                "metric name {m:?} must be non-empty, untrimmed-whitespace free and contain no comma, quote or line break"
            )));
        }
        if m == "seed" || m == "step" {
            return Err(ReportError::Table(format!("metric name {m:?} is reserved")));
        }
        if metrics[..i].contains(m) {
            return Err(ReportError::Table(format!("duplicate metric name {m:?}")));
        }
    }
    Ok(())
}

impl LongTable {
    /// An empty table with the given metric columns (e.g. [`PAPER_METRICS`]).
    pub fn new<S: AsRef<str>>(metrics: &[S]) -> Result<Self, ReportError> {
        let metrics: Vec<String> = metrics.iter().map(|m| m.as_ref().to_string()).collect();
        check_metric_names(&metrics)?;
        Ok(LongTable {
            metrics,
            rows: Vec::new(),
        })
    }

    /// The metric column names.
    pub fn metrics(&self) -> &[String] {
        &self.metrics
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

    /// Column index of `metric`.
    pub fn metric_index(&self, metric: &str) -> Option<usize> {
        self.metrics.iter().position(|m| m == metric)
    }

    /// Distinct seeds in order of first appearance.
    pub fn seeds(&self) -> Vec<u64> {
        let mut out: Vec<u64> = Vec::new();
        for r in &self.rows {
            if !out.contains(&r.seed) {
                out.push(r.seed);
            }
        }
        out
    }

    /// `(seed, [(step, value)])` for one metric, seeds in order of first appearance,
    /// each series sorted by step.
    pub fn series(&self, metric: &str) -> Result<Vec<SeedSeries>, ReportError> {
        let idx = self.metric_index(metric).ok_or_else(|| {
            ReportError::Table(format!(
                "unknown metric {metric:?}; columns are {}",
                self.metrics.join(",")
            ))
        })?;
        let mut out: Vec<SeedSeries> = self.seeds().into_iter().map(|s| (s, Vec::new())).collect();
        for r in &self.rows {
            let slot = out.iter_mut().find(|(s, _)| *s == r.seed).map(|(_, v)| v);
            if let Some(v) = slot {
                v.push((r.step, r.values[idx]));
            }
        }
        for (_, v) in &mut out {
            v.sort_by_key(|&(step, _)| step);
        }
        Ok(out)
    }

    /// Aggregates one metric over seeds (see [`Curve::aggregate`]).
    pub fn curve(&self, metric: &str) -> Result<Curve, ReportError> {
        let series: Vec<Vec<(u64, f64)>> =
            self.series(metric)?.into_iter().map(|(_, v)| v).collect();
        Curve::aggregate(&series)
    }

    /// The CSV text: header `seed,step,<metrics>` and one line per row.
    pub fn to_csv_string(&self) -> String {
        let mut s = String::from("seed,step");
        for m in &self.metrics {
            s.push(',');
            s.push_str(m);
        }
        s.push('\n');
        for r in &self.rows {
            let _ = write!(s, "{},{}", r.seed, r.step);
            for v in &r.values {
                let _ = write!(s, ",{v}");
            }
            s.push('\n');
        }
        s
    }

    /// Writes the table atomically (temp file + rename).
    pub fn write_csv(&self, path: &Path) -> Result<(), ReportError> {
        write_atomic(path, self.to_csv_string().as_bytes())
    }

    /// Reads a table written by [`LongTable::write_csv`].
    pub fn read_csv(path: &Path) -> Result<Self, ReportError> {
        let text = read_to_string(path)?;
        let csv_err = |line: usize, msg: String| ReportError::Csv {
            path: path.to_path_buf(),
            line,
            msg,
        };
        let mut lines = text.lines().enumerate();
        let (_, header) = lines
            .next()
            .ok_or_else(|| csv_err(1, "empty file".into()))?;
        let cols: Vec<&str> = header.split(',').collect();
        if cols.len() < 3 || cols[0] != "seed" || cols[1] != "step" {
            return Err(csv_err(
                1,
                format!("header must be seed,step,<metrics...>, found {header:?}"),
            ));
        }
        let mut table = LongTable::new(&cols[2..]).map_err(|e| csv_err(1, e.to_string()))?;
        for (i, line) in lines {
            let ln = i + 1;
            if line.trim().is_empty() {
                continue;
            }
            let f: Vec<&str> = line.split(',').collect();
            if f.len() != cols.len() {
                return Err(csv_err(
                    ln,
                    format!("{} fields, expected {}", f.len(), cols.len()),
                ));
            }
            let seed = f[0]
                .trim()
                .parse::<u64>()
                .map_err(|e| csv_err(ln, format!("seed {:?}: {e}", f[0])))?;
            let step = f[1]
                .trim()
                .parse::<u64>()
                .map_err(|e| csv_err(ln, format!("step {:?}: {e}", f[1])))?;
            let values = f[2..]
                .iter()
                .map(|v| {
                    v.trim()
                        .parse::<f64>()
                        .map_err(|e| csv_err(ln, format!("value {v:?}: {e}")))
                })
                .collect::<Result<Vec<_>, _>>()?;
            table.rows.push(LongRow { seed, step, values });
        }
        Ok(table)
    }
}

/// The aggregate CSV text with the paper's columns `episode,median,lq,uq`
/// (`episode` holds the training step, as in the paper's pgfplots data files).
pub fn curve_csv_string(curve: &Curve) -> String {
    let mut s = String::from("episode,median,lq,uq\n");
    for p in &curve.points {
        let _ = writeln!(s, "{},{},{},{}", p.step, p.median, p.lq, p.uq);
    }
    s
}

/// Writes `curve` as `episode,median,lq,uq` atomically (temp file + rename).
pub fn write_curve_csv(path: &Path, curve: &Curve) -> Result<(), ReportError> {
    write_atomic(path, curve_csv_string(curve).as_bytes())
}

/// Reads an `episode,median,lq,uq` file (as written by [`write_curve_csv`]). The returned
/// curve has `n_seeds == 0` (the file does not record it).
pub fn read_curve_csv(path: &Path) -> Result<Curve, ReportError> {
    let text = read_to_string(path)?;
    let csv_err = |line: usize, msg: String| ReportError::Csv {
        path: path.to_path_buf(),
        line,
        msg,
    };
    let mut lines = text.lines().enumerate();
    let (_, header) = lines
        .next()
        .ok_or_else(|| csv_err(1, "empty file".into()))?;
    if header.trim() != "episode,median,lq,uq" {
        return Err(csv_err(
            1,
            format!("header must be episode,median,lq,uq, found {header:?}"),
        ));
    }
    let mut points = Vec::new();
    for (i, line) in lines {
        let ln = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != 4 {
            return Err(csv_err(ln, format!("{} fields, expected 4", f.len())));
        }
        let step = f[0]
            .parse::<u64>()
            .map_err(|e| csv_err(ln, format!("episode {:?}: {e}", f[0])))?;
        let num = |s: &str| {
            s.parse::<f64>()
                .map_err(|e| csv_err(ln, format!("value {s:?}: {e}")))
        };
        points.push(CurvePoint {
            step,
            median: num(f[1])?,
            lq: num(f[2])?,
            uq: num(f[3])?,
        });
    }
    Ok(Curve::from_points(points))
}

#[cfg(test)]
mod tests {
    use super::super::io::test_dir;
    use super::*;

    #[test]
    fn long_csv_round_trip() {
        let d = test_dir("long-csv");
        let mut t = LongTable::new(&PAPER_METRICS).unwrap();
        t.push(1, 0, vec![0.0, f64::NAN, 0.125]).unwrap();
        t.push(1, 4000, vec![0.1 + 0.2, 7.5, 1e-9]).unwrap();
        t.push(2, 0, vec![0.5, 3.0, 0.0]).unwrap();
        t.push(2, 4000, vec![1.0, 2.25, 123456.789]).unwrap();
        let p = d.join("seeds.csv");
        t.write_csv(&p).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("seed,step,success_rate,mean_success_length,mean_td_error\n"));
        let back = LongTable::read_csv(&p).unwrap();
        assert_eq!(back.metrics(), t.metrics());
        assert_eq!(back.rows().len(), 4);
        for (a, b) in back.rows().iter().zip(t.rows()) {
            assert_eq!((a.seed, a.step), (b.seed, b.step));
            for (x, y) in a.values.iter().zip(&b.values) {
                assert!(x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()));
            }
        }
        let c = back.curve("success_rate").unwrap();
        assert_eq!(c.n_seeds, 2);
        assert_eq!(c.points[1].median, 0.5 * ((0.1 + 0.2) + 1.0));
        // NaN in the aggregated metric is an error, not a silent NaN curve.
        assert!(matches!(
            back.curve("mean_success_length"),
            Err(ReportError::NonFinite { .. })
        ));
        assert!(back.curve("nope").is_err());
    }

    #[test]
    fn curve_csv_round_trip() {
        let d = test_dir("curve-csv");
        let c = Curve::aggregate(&[
            vec![(0u64, 0.0), (4000, 0.3), (8000, 0.9)],
            vec![(0, 0.1), (4000, 0.4), (8000, 1.0)],
            vec![(0, 0.2), (4000, 0.7), (8000, 1.0)],
        ])
        .unwrap();
        let p = d.join("agg.csv");
        write_curve_csv(&p, &c).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(
            text.starts_with("episode,median,lq,uq\n0,0.1,0.05,"),
            "{text}"
        );
        let back = read_curve_csv(&p).unwrap();
        assert_eq!(back.points, c.points);
    }

    #[test]
    fn bad_inputs() {
        assert!(LongTable::new::<&str>(&[]).is_err());
        assert!(LongTable::new(&["a,b"]).is_err());
        assert!(LongTable::new(&["a", "a"]).is_err());
        assert!(LongTable::new(&["seed"]).is_err());
        let mut t = LongTable::new(&["x"]).unwrap();
        assert!(t.push(0, 0, vec![1.0, 2.0]).is_err());
        let d = test_dir("bad-csv");
        let p = d.join("bad.csv");
        std::fs::write(&p, "seed,step,x\n0,0,1.0\n0,zz,2\n").unwrap();
        let e = LongTable::read_csv(&p).unwrap_err();
        assert!(matches!(e, ReportError::Csv { line: 3, .. }), "{e}");
        assert!(e.to_string().contains("bad.csv:3"), "{e}");
        let missing = d.join("missing.csv");
        let e = read_curve_csv(&missing).unwrap_err();
        assert!(matches!(e, ReportError::Io { .. }));
        assert!(e.to_string().contains("missing.csv"), "{e}");
    }
}
