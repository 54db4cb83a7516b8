//! Aggregation of per-seed learning curves into median and inter-quartile range.

use super::error::ReportError;

/// One aggregated eval point: the median and the quartiles over seeds at `step` (the
/// training step, the paper's `episode` column).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    pub step: u64,
    pub median: f64,
    pub lq: f64,
    pub uq: f64,
}

/// An aggregated learning curve: one [`CurvePoint`] per eval point, by increasing step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Curve {
    pub points: Vec<CurvePoint>,
}

impl Curve {
    /// Aggregates per-seed series of `(training_step, value)`, sampled at the same,
    /// strictly increasing steps. Seeds of different lengths (a run that stopped early)
    /// are cut to the shortest. Quartiles per step are [`percentile_linear`]'s.
    ///
    /// Errors: [`ReportError::Empty`] without seeds or samples, [`ReportError::NonFinite`]
    /// for a NaN or infinite value, [`ReportError::Steps`] for steps that are not strictly
    /// increasing or differ between seeds.
    pub fn aggregate<S: AsRef<[(u64, f64)]>>(seeds: &[S]) -> Result<Self, ReportError> {
        let len = seeds.iter().map(|s| s.as_ref().len()).min().unwrap_or(0);
        if len == 0 {
            return Err(ReportError::Empty(
                "no seed series, or one without samples".into(),
            ));
        }
        let first = seeds[0].as_ref();
        for (seed, s) in seeds.iter().map(AsRef::as_ref).enumerate() {
            for (index, &(step, value)) in s.iter().enumerate() {
                let problem = if !value.is_finite() {
                    return Err(ReportError::NonFinite { seed, step, value });
                } else if index > 0 && s[index - 1].0 >= step {
                    format!("step {} then {step}: not increasing", s[index - 1].0)
                } else if index < len && first[index].0 != step {
                    format!("step {step}, seed #0 has {}", first[index].0)
                } else {
                    continue;
                };
                return Err(ReportError::Steps {
                    seed,
                    index,
                    problem,
                });
            }
        }
        let points = (0..len).map(|index| {
            let mut column: Vec<f64> = seeds.iter().map(|s| s.as_ref()[index].1).collect();
            column.sort_by(f64::total_cmp);
            let at = |q| percentile_linear(&column, q);
            CurvePoint {
                step: first[index].0,
                median: at(0.5),
                lq: at(0.25),
                uq: at(0.75),
            }
        });
        Ok(Curve {
            points: points.collect(),
        })
    }
}

/// The `q`-quantile (`0 ≤ q ≤ 1`) of `sorted` by linear interpolation between order
/// statistics, numpy's default `method="linear"`: `h = (n-1)·q`, `x[⌊h⌋] +
/// (h-⌊h⌋)·(x[⌊h⌋+1]-x[⌊h⌋])`. NaN for an empty slice.
pub fn percentile_linear(sorted: &[f64], q: f64) -> f64 {
    let Some(last) = sorted.len().checked_sub(1) else {
        return f64::NAN;
    };
    let h = last as f64 * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    sorted[lo] + (h - lo as f64) * (sorted[(lo + 1).min(last)] - sorted[lo])
}
