//! Learning-curve aggregation, CSV output, paper-style figures and report pages.
//!
//! This module is self-contained (it only uses `self::`/`super::` paths and the external
//! crates `thiserror`, `plotters` (with `plotters-backend`), `ab_glyph`, `png`, `gif`,
//! `prost` and `crc32c`).
//!
//! * [`Curve`]: per-seed series of `(training_step, value)` → points `(step, median, lq,
//!   uq)`, quartiles as numpy's default `np.percentile(..., method="linear")`.
//! * [`LongTable`]: the per-seed CSV (`seed,step,<metric>,...`); [`write_curve_csv`] and
//!   [`read_curve_csv`]: the paper's aggregate CSV (`episode,median,lq,uq`, `episode`
//!   holding the training step). Files are written atomically ([`write_atomic`]).
//! * [`LineFigure`]: median line and inter-quartile band per series, legend, axes,
//!   title; [`Heatmap`]: a value in each cell and a colour bar (the DigitFlip difficulty
//!   map, [`Heatmap::digitflip`]); [`SceneFigure`]: a top-down picture of a planar scene
//!   in metres (CLEVR-Play's table, from positions alone), also as an animated GIF of
//!   frames ([`SceneFigure::write_gif`]). Each is a [`Figure`], drawn with `plotters` as
//!   SVG and as PNG, text in the embedded DejaVu Sans (licence in
//!   `DejaVuSans-LICENSE.txt`) so the PNG looks the same on every machine. Their tests
//!   are `tests/figures.rs`, at the module's public boundary.
//! * [`Page`]: a self-contained HTML page and its Markdown twin (`igoal report`).
//! * [`events`]: TensorBoard event files ([`EventWriter`]: scalars at env steps, TFRecords
//!   of `Event` protobufs), which `tensorboard --logdir` reads while a run writes them.
//!
//! ```ignore
//! let mut table = LongTable::new(&PAPER_METRICS)?;
//! table.push(seed, step, vec![success_rate, mean_success_length, mean_td_error])?;
//! let her = table.curve("success_rate")?;
//! write_curve_csv("results/her_succ.csv".as_ref(), &her)?;
//! LineFigure::success_rate("HER vs EHER on easy DigitFlip")
//!     .with_series(Series::new("HER", her))
//!     .write("results/easy".as_ref())?; // easy.svg + easy.png
//! ```

mod csv;
mod curve;
mod error;
pub mod events;
mod figure;
mod heatmap;
mod io;
mod line;
pub mod number;
mod page;
mod scene;

pub use self::csv::{
    LongRow, LongTable, PAPER_METRICS, SeedSeries, read_curve_csv, write_curve_csv,
};
pub use self::curve::{Curve, CurvePoint, percentile_linear};
pub use self::error::ReportError;
pub use self::events::EventWriter;
pub use self::figure::{Color, Figure, PAPER_COLORS};
pub use self::heatmap::{Heatmap, digitflip_log10_state_space};
pub use self::io::write_atomic;

/// `count` and the noun in its number: "1 seed", "2 seeds", "0 trials".
pub fn counted(count: u64, one: &str, many: &str) -> String {
    format!("{count} {}", if count == 1 { one } else { many })
}
pub use self::line::{LineFigure, Series};
pub use self::page::{HTML_MARKER, MARKDOWN_MARKER, Page};
pub use self::scene::{Bounds, Disc, DiscLabel, GoalMark, SceneFigure, ScenePath};
