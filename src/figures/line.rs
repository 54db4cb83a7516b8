//! Line figures: per series a median line and a translucent inter-quartile band, drawn
//! with `plotters`.

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::{
    Circle, DrawingArea, DrawingBackend, PathElement, Polygon, Ranged, Rectangle,
};

use super::figure::{
    Color, FONT_LABEL, FONT_TICK, FRAME, Figure, MARGIN, PAPER_COLORS, draw_title, label_areas,
    legend_box, plot_area, text_width,
};
use crate::output::{Curve, CurvePoint, ReportError};

/// One labelled curve of a [`LineFigure`]: its median line and `lq..uq` band.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub curve: Curve,
}

impl Series {
    pub fn new(label: impl Into<String>, curve: Curve) -> Self {
        let label = label.into();
        Series { label, curve }
    }
}

/// A line figure in the paper's style: x = training steps, y = e.g. success rate; series
/// `i` in `PAPER_COLORS[i]`, its median a solid line and its inter-quartile range a band
/// (`color!40`, opacity 0.5, as the paper's pgfplots `fill between`).
///
/// Points with a NaN or infinite median or quartile are skipped: the line and the band
/// break there (a lone point is a dot). A figure without finite points is
/// [`ReportError::Empty`]. The legend goes inside the plot area, in the first of upper
/// left, lower right, upper right, lower left, middle right, middle left, upper centre and
/// lower centre that comes no closer than 4 px to a line or band, else right of it.
#[derive(Debug, Clone)]
pub struct LineFigure {
    /// Title above the plot (empty: none).
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// The series, drawn in order (all bands first, then all lines).
    pub series: Vec<Series>,
    /// Width and height in pixels (SVG user units and PNG pixels).
    pub width: u32,
    pub height: u32,
    /// Fixed y range; `None`: a "nice" range around the data (from 0 if the data are
    /// non-negative and start near 0).
    pub y_range: Option<(f64, f64)>,
}

/// Height of one legend entry.
const LEGEND_ROW: i32 = 20;
const GRID: Color = Color::rgb(221, 221, 221);

impl LineFigure {
    /// An empty figure, 900 × 420 px, automatic axes.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        LineFigure {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            width: 900,
            height: 420,
            y_range: None,
        }
    }

    /// The paper's success-rate figure: x "Number of Training Steps", y "Mean Success
    /// Rate", y range fixed to `[0, 1]`.
    pub fn success_rate(title: impl Into<String>) -> Self {
        let mut figure = Self::new(title, "Number of Training Steps", "Mean Success Rate");
        figure.y_range = Some((0.0, 1.0));
        figure
    }

    /// Adds a series (builder style).
    pub fn with_series(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    /// Adds a series.
    pub fn push(&mut self, label: impl Into<String>, curve: Curve) -> &mut Self {
        self.series.push(Series::new(label, curve));
        self
    }

    fn color_of(&self, i: usize) -> Color {
        PAPER_COLORS[i % PAPER_COLORS.len()]
    }

    fn data_ranges(&self) -> Result<(Range, Range), ReportError> {
        let inf = f64::INFINITY;
        let (mut x0, mut x1, mut y0, mut y1) = (inf, -inf, inf, -inf);
        for p in self.series.iter().flat_map(runs).flatten() {
            (x0, x1) = (x0.min(p.step as f64), x1.max(p.step as f64));
            (y0, y1) = (y0.min(p.lq.min(p.median)), y1.max(p.uq.max(p.median)));
        }
        if x0 > x1 {
            let empty = "line figure has no finite data points";
            return Err(ReportError::Empty(empty.into()));
        }
        let xr = if x1 > x0 {
            (x0, x1)
        } else {
            (x0 - 1.0, x0 + 1.0)
        };
        let yr = self.y_range.unwrap_or_else(|| {
            if y0 >= 0.0 && y0 <= 0.25 * y1 {
                y0 = 0.0;
            }
            if y1 <= y0 {
                let d = if y0 == 0.0 { 1.0 } else { 0.1 * y0.abs() };
                (y0, y1) = (y0 - d, y1 + d);
            }
            let step = nice_step((y1 - y0) / 5.0);
            ((y0 / step).floor() * step, (y1 / step).ceil() * step)
        });
        let ok = |r: Range| r.0.is_finite() && r.1.is_finite() && r.1 > r.0;
        if !ok(xr) || !ok(yr) {
            let ranges = format!("invalid axis ranges x {xr:?}, y {yr:?}");
            return Err(ReportError::Figure(ranges));
        }
        Ok((xr, yr))
    }

    /// Where the legend box of size `(lw, lh)` goes inside the plot area `plot`, if it
    /// does: the first position (see [`LineFigure`]) no closer than 4 px to the data.
    fn legend_inside(
        &self,
        plot: Rect,
        (lw, lh): (f64, f64),
        xr: Range,
        yr: Range,
    ) -> Option<(f64, f64)> {
        let ((px, py, pw, ph), pad) = (plot, 10.0);
        if lw >= pw - 2.0 * pad || lh >= ph - 2.0 * pad {
            return None;
        }
        let (l, r, t, b) = (px + pad, px + pw - pad - lw, py + pad, py + ph - pad - lh);
        let (cx, cy) = (px + (pw - lw) / 2.0, py + (ph - lh) / 2.0);
        let places = [
            (l, t),
            (r, b),
            (r, t),
            (l, b),
            (r, cy),
            (l, cy),
            (cx, t),
            (cx, b),
        ];
        let map_x = |x: f64| px + (x - xr.0) / (xr.1 - xr.0) * pw;
        let map_y = |y: f64| py + ph - (y - yr.0) / (yr.1 - yr.0) * ph;
        // Samples along each segment of each run, as (x, top, bottom) in pixels.
        let mut samples = Vec::new();
        for run in self.series.iter().flat_map(runs) {
            let next = run.iter().skip(1).chain(run.last());
            for (a, b) in run.iter().zip(next) {
                for j in 0..=24 {
                    let lerp = |u: f64, v: f64| u + (v - u) * j as f64 / 24.0;
                    let median = map_y(lerp(a.median, b.median));
                    let (lq, uq) = (map_y(lerp(a.lq, b.lq)), map_y(lerp(a.uq, b.uq)));
                    let x = map_x(lerp(a.step as f64, b.step as f64));
                    samples.push((x, uq.min(median), lq.max(median)));
                }
            }
        }
        let free = |&(x, y): &(f64, f64)| {
            let near = |&(sx, top, bottom): &(f64, f64, f64)| {
                sx >= x - 4.0 && sx <= x + lw + 4.0 && bottom >= y - 4.0 && top <= y + lh + 4.0
            };
            !samples.iter().any(near)
        };
        places.into_iter().find(free)
    }
}

impl Figure for LineFigure {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), ReportError> {
        let (xr, yr) = self.data_ranges()?;
        let (w, h) = (self.width as i32, self.height as i32);
        let max_abs = |r: Range| r.0.abs().max(r.1.abs());
        // At most this many ticks: about one per 110 px across and per 55 px up.
        let (nx, ny) = (((w - 150) / 110).max(2) + 1, ((h - 100) / 55).max(2) + 1);
        let y_ticks = RangedCoordf64::from(yr.0..yr.1).key_points(ny as usize);
        let tick_w = |v: &f64| text_width(root, &fmt_tick(*v, max_abs(yr)), FONT_TICK);
        let y_tick_w = y_ticks.iter().map(tick_w);
        let (top, left, bottom) =
            label_areas(&self.title, &self.x_label, &self.y_label, y_tick_w.max());
        let plot_w = |right: i32| w - 2 * MARGIN - left - right;
        let (px, ph) = (MARGIN + left, h - top - MARGIN - bottom);
        let mut right = 14;
        if plot_w(right) < 50 || ph < 40 {
            let small = "figure too small for its labels";
            return Err(ReportError::Figure(small.into()));
        }
        let label_w = |s: &Series| text_width(root, &s.label, FONT_TICK);
        let labels_w = self.series.iter().map(label_w).max();
        let (lw, lh) = (
            labels_w.unwrap_or(0) + 54,
            self.series.len() as i32 * LEGEND_ROW + 10,
        );
        let mut legend_at = None;
        if self.series.iter().any(|s| !s.label.is_empty()) {
            let plot = (px as f64, top as f64, plot_w(right) as f64, ph as f64);
            let inside = self.legend_inside(plot, (lw as f64, lh as f64), xr, yr);
            legend_at = inside.map(|(x, y)| (x.round() as i32, y.round() as i32));
            if legend_at.is_none() {
                right = lw + 24;
                if plot_w(right) < 50 {
                    return Err(ReportError::Figure(
                        "figure too narrow for the legend".into(),
                    ));
                }
                legend_at = Some((w - MARGIN - right + 14, top));
            }
        }

        let mut chart = plot_area(root, (top, left, bottom, right), xr.0..xr.1, yr.0..yr.1)?;
        let fmt_x = |v: &f64| fmt_tick(*v, max_abs(xr));
        let fmt_y = |v: &f64| fmt_tick(*v, max_abs(yr));
        let mut mesh = chart.configure_mesh();
        mesh.x_labels(nx as usize).y_labels(ny as usize);
        mesh.x_label_formatter(&fmt_x).y_label_formatter(&fmt_y);
        mesh.x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str());
        mesh.label_style(Color::BLACK.text(FONT_TICK));
        mesh.axis_desc_style(Color::BLACK.text(FONT_LABEL));
        mesh.bold_line_style(GRID.stroke(1)).max_light_lines(0);
        mesh.axis_style(FRAME.stroke(1)).set_all_tick_mark_size(5);
        mesh.draw()?;

        let xy = |p: &CurvePoint, v: f64| (p.step as f64, v);
        for (i, s) in self.series.iter().enumerate() {
            let fill = self.color_of(i).mix_white(0.4).fill(0.5);
            chart.draw_series(runs(s).map(|run| {
                let upper = run.iter().map(|p| xy(p, p.uq));
                let lower = run.iter().rev().map(|p| xy(p, p.lq));
                Polygon::new(upper.chain(lower).collect::<Vec<_>>(), fill)
            }))?;
        }
        for (i, s) in self.series.iter().enumerate() {
            let c = self.color_of(i);
            chart.draw_series(runs(s).filter(|run| run.len() > 1).map(|run| {
                let line = run.iter().map(|p| xy(p, p.median));
                PathElement::new(line.collect::<Vec<_>>(), c.stroke(2))
            }))?;
            let dots = runs(s).filter(|run| run.len() == 1);
            chart.draw_series(
                dots.map(|run| Circle::new(xy(&run[0], run[0].median), 3, c.fill(1.0))),
            )?;
        }
        let frame = Rectangle::new([(xr.0, yr.0), (xr.1, yr.1)], FRAME.stroke(1));
        chart.plotting_area().draw(&frame)?;
        draw_title(root, &self.title, px + plot_w(right) / 2)?;

        let Some((lx, ly)) = legend_at else {
            return Ok(());
        };
        let style = legend_box(root, [(lx, ly), (lx + lw, ly + lh)], 0.92)?;
        for (i, s) in self.series.iter().enumerate() {
            let (c, y) = (
                self.color_of(i),
                ly + 5 + LEGEND_ROW * i as i32 + LEGEND_ROW / 2,
            );
            let band = [(lx + 8, y - 5), (lx + 36, y + 5)];
            root.draw(&Rectangle::new(band, c.mix_white(0.4).fill(0.5)))?;
            root.draw(&PathElement::new([(lx + 8, y), (lx + 36, y)], c.stroke(2)))?;
            root.draw_text(&s.label, &style, (lx + 44, y))?;
        }
        Ok(())
    }
}

type Range = (f64, f64);
/// `(x, y, width, height)` in pixels.
type Rect = (f64, f64, f64, f64);

/// The runs of consecutive points of `s` whose median and quartiles are finite.
fn runs(s: &Series) -> impl Iterator<Item = &[CurvePoint]> {
    let bad = |p: &CurvePoint| !(p.median.is_finite() && p.lq.is_finite() && p.uq.is_finite());
    s.curve.points.split(bad).filter(|run| !run.is_empty())
}

/// A "nice" step (1, 2 or 5 × 10^k) at least `raw`.
fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let mag = 10f64.powf(raw.log10().floor());
    let fits = |step: &f64| *step >= raw * (1.0 - 1e-9);
    let nice = [1.0, 2.0, 5.0].map(|f| f * mag);
    nice.into_iter().find(fits).unwrap_or(10.0 * mag)
}

/// Tick label of `v` on an axis reaching `max_abs`: axes reaching 10 000 count in `k`
/// (1 000 000: `M`); no trailing zeros; zero is always `0`.
pub(super) fn fmt_tick(v: f64, max_abs: f64) -> String {
    let (scale, suffix) = match max_abs {
        m if m >= 1e6 => (1e6, "M"),
        m if m >= 1e4 => (1e3, "k"),
        _ => (1.0, ""),
    };
    let decimals = (6.0 - (max_abs / scale).log10().floor()).clamp(0.0, 12.0) as usize;
    let text = format!("{:.decimals$}", v / scale);
    match text.trim_end_matches('0').trim_end_matches('.') {
        "-0" | "0" => "0".into(),
        t => format!("{t}{suffix}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels() {
        let cases = [
            (40000.0, 80000.0, "40k"),
            (0.6000000000000001, 1.0, "0.6"),
            (0.25, 1.0, "0.25"),
            (-0.0, 1.0, "0"),
            (0.0, 20000.0, "0"),
            (-0.5, 1.0, "-0.5"),
            (3000.0, 8000.0, "3000"),
            (0.015, 0.08, "0.015"),
            (2_500_000.0, 4e6, "2.5M"),
        ];
        for (v, max_abs, label) in cases {
            assert_eq!(fmt_tick(v, max_abs), label);
        }
        assert_eq!((nice_step(0.23), nice_step(0.016)), (0.5, 0.02));
    }
}
