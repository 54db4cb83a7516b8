//! Aggregation of per-seed learning curves into median and inter-quartile range.

use super::error::ReportError;

/// One aggregated eval point: the median and the quartiles over seeds at `step`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Training step of the eval point (the paper's `episode` column).
    pub step: u64,
    /// Median over seeds (50th percentile).
    pub median: f64,
    /// Lower quartile (25th percentile).
    pub lq: f64,
    /// Upper quartile (75th percentile).
    pub uq: f64,
}

/// An aggregated learning curve: one [`CurvePoint`] per eval point.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Curve {
    /// Aggregated points, by strictly increasing step.
    pub points: Vec<CurvePoint>,
    /// Number of seeds aggregated (0 when built with [`Curve::from_points`]).
    pub n_seeds: usize,
    /// Number of per-seed samples that were ignored because they lie beyond the common
    /// prefix (seeds of different lengths). 0 when every seed had the same length.
    pub dropped_samples: usize,
}

impl Curve {
    /// Aggregates per-seed series of `(training_step, value)`.
    ///
    /// All seeds must be sampled at the same steps (the eval points), with strictly
    /// increasing steps. If the seeds have different lengths (e.g. a run that stopped
    /// early), only the **common prefix** (the length of the shortest seed) is used and
    /// the number of ignored samples is recorded in [`Curve::dropped_samples`].
    ///
    /// Quartiles are computed per step with linear interpolation between order statistics
    /// (numpy's default percentile method, `method="linear"`): for sorted values
    /// `x[0..n]` and quantile `q`, `h = (n-1)·q`, result `x[⌊h⌋] + (h-⌊h⌋)·(x[⌊h⌋+1]-x[⌊h⌋])`.
    ///
    /// Errors: [`ReportError::Empty`] when there are no seeds or the common prefix is
    /// empty; [`ReportError::NonFinite`] when any value (in the used prefix or beyond) is
    /// NaN or infinite; [`ReportError::UnsortedSteps`] / [`ReportError::StepMismatch`]
    /// when steps are not strictly increasing or differ between seeds.
    pub fn aggregate<S: AsRef<[(u64, f64)]>>(seeds: &[S]) -> Result<Self, ReportError> {
        if seeds.is_empty() {
            return Err(ReportError::Empty("no seed series to aggregate".into()));
        }
        for (si, s) in seeds.iter().enumerate() {
            let s = s.as_ref();
            for (i, &(step, v)) in s.iter().enumerate() {
                if !v.is_finite() {
                    return Err(ReportError::NonFinite {
                        seed: si,
                        step,
                        value: v,
                    });
                }
                if i > 0 && s[i - 1].0 >= step {
                    return Err(ReportError::UnsortedSteps {
                        seed: si,
                        index: i,
                        prev: s[i - 1].0,
                        next: step,
                    });
                }
            }
        }
        let len = seeds.iter().map(|s| s.as_ref().len()).min().unwrap_or(0);
        if len == 0 {
            return Err(ReportError::Empty(
                "a seed series has no samples, so the common prefix is empty".into(),
            ));
        }
        let total: usize = seeds.iter().map(|s| s.as_ref().len()).sum();
        let first = seeds[0].as_ref();
        let mut points = Vec::with_capacity(len);
        let mut column = Vec::with_capacity(seeds.len());
        for (i, &(step, _)) in first.iter().take(len).enumerate() {
            column.clear();
            for (si, s) in seeds.iter().enumerate() {
                let (st, v) = s.as_ref()[i];
                if st != step {
                    return Err(ReportError::StepMismatch {
                        seed: si,
                        index: i,
                        expected: step,
                        found: st,
                    });
                }
                column.push(v);
            }
            column.sort_by(f64::total_cmp);
            points.push(CurvePoint {
                step,
                median: percentile_linear(&column, 0.5),
                lq: percentile_linear(&column, 0.25),
                uq: percentile_linear(&column, 0.75),
            });
        }
        Ok(Curve {
            points,
            n_seeds: seeds.len(),
            dropped_samples: total - len * seeds.len(),
        })
    }

    /// Wraps already aggregated points (e.g. read back from an aggregate CSV).
    pub fn from_points(points: Vec<CurvePoint>) -> Self {
        Curve {
            points,
            n_seeds: 0,
            dropped_samples: 0,
        }
    }

    /// Number of eval points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no eval points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// The `q`-quantile (`0 ≤ q ≤ 1`) of **sorted**, non-empty `sorted` by linear
/// interpolation (numpy's default `method="linear"`). Returns NaN for an empty slice.
pub fn percentile_linear(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let frac = h - lo as f64;
    sorted[lo] + frac * (sorted[hi] - sorted[lo])
}

/// `(lq, median, uq)` of unsorted `values`, linear interpolation as in
/// [`percentile_linear`]. Errors on empty input or non-finite values.
pub fn quartiles(values: &[f64]) -> Result<(f64, f64, f64), ReportError> {
    if values.is_empty() {
        return Err(ReportError::Empty("no values for quartiles".into()));
    }
    if let Some((i, &v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(ReportError::NonFinite {
            seed: i,
            step: 0,
            value: v,
        });
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    Ok((
        percentile_linear(&v, 0.25),
        percentile_linear(&v, 0.5),
        percentile_linear(&v, 0.75),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn quartiles_even_count_hand_computed() {
        // n = 4: h = 0.75, 1.5, 2.25
        let (lq, med, uq) = quartiles(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert!(close(lq, 1.75) && close(med, 2.5) && close(uq, 3.25));
        // n = 6 (the paper's seed count): h = 1.25, 2.5, 3.75
        let (lq, med, uq) = quartiles(&[0.9, 0.1, 1.0, 0.4, 0.2, 0.8]).unwrap();
        assert!(close(lq, 0.25), "{lq}");
        assert!(close(med, 0.6), "{med}");
        assert!(close(uq, 0.875), "{uq}");
    }

    #[test]
    fn quartiles_odd_count_hand_computed() {
        let (lq, med, uq) = quartiles(&[5.0, 3.0, 1.0, 2.0, 4.0]).unwrap();
        assert!(close(lq, 2.0) && close(med, 3.0) && close(uq, 4.0));
        // n = 3: h = 0.5, 1, 1.5
        let (lq, med, uq) = quartiles(&[3.0, 1.0, 2.0]).unwrap();
        assert!(close(lq, 1.5) && close(med, 2.0) && close(uq, 2.5));
        // n = 1: everything is the value
        let (lq, med, uq) = quartiles(&[0.3]).unwrap();
        assert!(close(lq, 0.3) && close(med, 0.3) && close(uq, 0.3));
    }

    #[test]
    fn quartiles_match_numpy_percentile() {
        // Expected values from numpy 2.x: np.percentile(x, [25, 50, 75]).
        let cases: [(&[f64], [f64; 3]); 4] = [
            (
                &[0.13, 0.97, 0.42, 0.42, 0.05, 0.61, 0.88],
                [0.275, 0.42, 0.745],
            ),
            (
                &[0.3, 0.1, 0.9, 0.5, 0.7, 0.2, 0.8, 0.4],
                [0.275, 0.45, 0.725],
            ),
            (&[0.0, 1.0], [0.25, 0.5, 0.75]),
            (&[0.25, 0.5, 1.0, 0.0, 0.75], [0.25, 0.5, 0.75]),
        ];
        for (x, [lq, med, uq]) in cases {
            let got = quartiles(x).unwrap();
            assert!(
                close(got.0, lq) && close(got.1, med) && close(got.2, uq),
                "{x:?}: {got:?}"
            );
        }
    }

    #[test]
    fn aggregate_per_step() {
        let seeds = vec![
            vec![(0, 0.0), (4000, 0.2), (8000, 0.5)],
            vec![(0, 0.1), (4000, 0.4), (8000, 0.7)],
            vec![(0, 0.2), (4000, 0.6), (8000, 0.9)],
            vec![(0, 0.3), (4000, 0.8), (8000, 1.0)],
        ];
        let c = Curve::aggregate(&seeds).unwrap();
        assert_eq!(c.n_seeds, 4);
        assert_eq!(c.dropped_samples, 0);
        assert_eq!(
            c.points.iter().map(|p| p.step).collect::<Vec<_>>(),
            [0, 4000, 8000]
        );
        let p = c.points[1];
        assert!(
            close(p.lq, 0.35) && close(p.median, 0.5) && close(p.uq, 0.65),
            "{p:?}"
        );
        let p = c.points[2];
        assert!(
            close(p.lq, 0.65) && close(p.median, 0.8) && close(p.uq, 0.925),
            "{p:?}"
        );
    }

    #[test]
    fn aggregate_uses_common_prefix() {
        let seeds = vec![
            vec![(0, 0.0), (10, 1.0), (20, 1.0)],
            vec![(0, 1.0), (10, 0.0)],
        ];
        let c = Curve::aggregate(&seeds).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c.dropped_samples, 1);
        assert!(close(c.points[0].median, 0.5));
    }

    #[test]
    fn aggregate_errors() {
        let empty: Vec<Vec<(u64, f64)>> = vec![];
        assert!(matches!(
            Curve::aggregate(&empty),
            Err(ReportError::Empty(_))
        ));
        let one_empty = vec![vec![(0, 1.0)], vec![]];
        assert!(matches!(
            Curve::aggregate(&one_empty),
            Err(ReportError::Empty(_))
        ));
        let nan = vec![vec![(0, 1.0), (5, f64::NAN)]];
        assert!(matches!(
            Curve::aggregate(&nan),
            Err(ReportError::NonFinite {
                seed: 0,
                step: 5,
                ..
            })
        ));
        let mismatch = vec![vec![(0, 1.0), (5, 1.0)], vec![(0, 1.0), (6, 1.0)]];
        assert!(matches!(
            Curve::aggregate(&mismatch),
            Err(ReportError::StepMismatch {
                seed: 1,
                index: 1,
                expected: 5,
                found: 6
            })
        ));
        let unsorted = vec![vec![(5, 1.0), (5, 1.0)]];
        assert!(matches!(
            Curve::aggregate(&unsorted),
            Err(ReportError::UnsortedSteps { .. })
        ));
        assert!(quartiles(&[]).is_err());
        assert!(quartiles(&[1.0, f64::NAN]).is_err());
    }
}
