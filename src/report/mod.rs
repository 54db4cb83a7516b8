//! Learning-curve aggregation, CSV output and paper-style figures.
//!
//! This module is self-contained (it only uses `self::`/`super::` paths and the external
//! crates `thiserror`, `plotters` (with `plotters-backend`), `ab_glyph` and `png`).
//!
//! * [`Curve`]: per-seed series of `(training_step, value)` → rows
//!   `(step, median, lq, uq)`. Quartiles use linear interpolation between order
//!   statistics, i.e. numpy's default `np.percentile(..., method="linear")`.
//! * [`LongTable`]: the per-seed "long" CSV (`seed,step,<metric>,...`) and
//!   [`write_curve_csv`]/[`read_curve_csv`]: the paper's aggregate CSV
//!   (`episode,median,lq,uq`; `episode` holds the training step).
//!   Every file is written to a temporary file in the same directory and then renamed
//!   over the target, so an error never leaves a half-written or truncated file behind.
//! * [`LineFigure`]: median line + translucent inter-quartile band per series, legend,
//!   axis labels, title, ticks and grid, drawn with `plotters` as SVG (its SVG back end)
//!   and PNG (its bitmap back end, text from the embedded DejaVu Sans, so the PNG looks
//!   the same on every machine; encoded with `png`). NaN points are skipped.
//! * [`Heatmap`]: a value per cell, numbers written in the cells, colour bar; e.g. the
//!   paper's DigitFlip difficulty map ([`Heatmap::digitflip`], rows n = 3..=9,
//!   columns r = 1..=9).
//! * [`SceneFigure`]: a top-down picture of a planar scene in metres at equal scales
//!   (CLEVR-Play's table: spheres and player to scale, the goal and its success ring,
//!   the walls, paths), from positions alone (`igoal render clevr-play` reads them from
//!   an env).
//!
//! ```ignore
//! use igoal::report::{Curve, Heatmap, LineFigure, LongTable, PAPER_METRICS, Series};
//!
//! let mut table = LongTable::new(&PAPER_METRICS)?;
//! table.push(seed, step, vec![success_rate, mean_success_length, mean_td_error])?;
//! table.write_csv("results/3_5_her_seeds.csv".as_ref())?;
//! let her = table.curve("success_rate")?;          // median / lq / uq per eval point
//! igoal::report::write_curve_csv("results/3_5_her_succ.csv".as_ref(), &her)?;
//! LineFigure::success_rate("HER vs EHER on easy DigitFlip")
//!     .with_series(Series::new("HER", her))
//!     .with_series(Series::new("EHER", eher))
//!     .write("results/easy".as_ref())?;             // easy.svg + easy.png
//! Heatmap::digitflip("HER success rate", "success rate", |n, r| rate[n - 3][r - 1])
//!     .write("results/difficulty_success".as_ref())?;
//! ```
//!
//! The embedded font is `DejaVuSans.ttf` (licence in `DejaVuSans-LICENSE.txt` next to
//! this file).

mod csv;
mod curve;
mod error;
mod figure;
mod heatmap;
mod io;
mod line;
mod page;
mod scene;

pub use self::csv::{
    LongRow, LongTable, PAPER_METRICS, SeedSeries, curve_csv_string, read_curve_csv,
    write_curve_csv,
};
pub use self::curve::{Curve, CurvePoint, percentile_linear, quartiles};
pub use self::error::ReportError;
pub use self::figure::{Color, PAPER_COLORS};
pub use self::heatmap::{Heatmap, digitflip_log10_state_space};
pub use self::io::write_atomic;
pub use self::line::{LegendPosition, LineFigure, Series};
pub use self::page::Page;
pub use self::scene::{Bounds, Disc, DiscLabel, GoalMark, SceneFigure, ScenePath};
