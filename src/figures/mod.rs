//! Paper-style figures, drawn with `plotters` as SVG and as PNG.
//!
//! This module names only [`crate::output`] (learning curves, the error type and the atomic
//! writer) and the external crates `plotters` (with `plotters-backend`), `ab_glyph`, `png`
//! and `gif`.
//!
//! * [`LineFigure`]: median line and inter-quartile band per series, legend, axes,
//!   title; [`Heatmap`]: a value in each cell and a colour bar (the DigitFlip difficulty
//!   map, [`Heatmap::digitflip`]); [`SceneFigure`]: a top-down picture of a planar scene
//!   in metres (CLEVR-Play's table, from positions alone), also as an animated GIF of
//!   frames ([`SceneFigure::write_gif`]). Each is a [`Figure`], drawn as SVG and as PNG,
//!   text in the embedded DejaVu Sans (licence in `DejaVuSans-LICENSE.txt`) so the PNG
//!   looks the same on every machine. Their tests are `tests/figures.rs`, at the module's
//!   public boundary.
//!
//! ```ignore
//! let her = table.curve("success_rate")?; // an output::LongTable
//! LineFigure::success_rate("HER vs EHER on easy DigitFlip")
//!     .with_series(Series::new("HER", her))
//!     .write("results/easy".as_ref())?; // easy.svg + easy.png
//! ```

mod figure;
mod heatmap;
mod line;
mod scene;

pub use self::figure::{Color, Figure, PAPER_COLORS};
pub use self::heatmap::{Heatmap, digitflip_log10_state_space};
pub use self::line::{LineFigure, Series};
pub use self::scene::{Bounds, Disc, DiscLabel, GoalMark, SceneFigure, ScenePath};
