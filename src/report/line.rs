//! Line figures: per series a median line and a translucent inter-quartile band, drawn
//! with `plotters`.

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::{
    Circle, DrawingArea, DrawingBackend, PathElement, Polygon, Ranged, Rectangle,
};

use super::curve::{Curve, CurvePoint};
use super::error::ReportError;
use super::figure::{
    Color, FONT_LABEL, FONT_TICK, FRAME, Figure, MARGIN, PAPER_COLORS, draw_title, figure_files,
    label_areas, legend_box, plot_area, text_width,
};

/// One labelled curve of a [`LineFigure`].
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// The aggregated curve (median line, `lq..uq` band).
    pub curve: Curve,
    /// Colour; `None` takes the next of [`PAPER_COLORS`] by series index.
    pub color: Option<Color>,
    /// Draw the inter-quartile band (default true).
    pub band: bool,
}

impl Series {
    /// A series with the automatic colour and a band.
    pub fn new(label: impl Into<String>, curve: Curve) -> Self {
        Series {
            label: label.into(),
            curve,
            color: None,
            band: true,
        }
    }
    /// Sets the colour.
    pub fn with_color(mut self, c: Color) -> Self {
        self.color = Some(c);
        self
    }
    /// Turns the inter-quartile band on or off.
    pub fn with_band(mut self, band: bool) -> Self {
        self.band = band;
        self
    }
}

/// Where the legend goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LegendPosition {
    /// Inside the plot area, in the first corner/edge position (upper left, lower
    /// right, upper right, lower left, middle right, middle left, upper centre, lower
    /// centre) whose box touches no median line and no band; if every position does,
    /// outside, right of the plot area.
    #[default]
    Auto,
    /// Inside, upper left.
    UpperLeft,
    /// Inside, upper right.
    UpperRight,
    /// Inside, lower left.
    LowerLeft,
    /// Inside, lower right.
    LowerRight,
    /// Outside, right of the plot area.
    OutsideRight,
    /// No legend.
    None,
}

/// A line figure in the paper's style: x = training steps, y = e.g. success rate; per
/// series the median as a solid line and the inter-quartile range as a band of the same
/// colour (`color!40`, opacity 0.5, as the paper's pgfplots `fill between`).
///
/// Points whose median (or, for a series with a band, a quartile) is NaN or infinite are
/// skipped: the line and the band break there. A series without finite points draws
/// nothing; a figure without any is [`ReportError::Empty`].
#[derive(Debug, Clone)]
pub struct LineFigure {
    /// Title above the plot (empty: none).
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// The series, drawn in order (all bands first, then all lines).
    pub series: Vec<Series>,
    /// Width in pixels (SVG user units and PNG pixels).
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Fixed y range; `None`: a "nice" range around the data (from 0 if the data are
    /// non-negative and start near 0).
    pub y_range: Option<(f64, f64)>,
    /// Fixed x range; `None`: first to last step.
    pub x_range: Option<(f64, f64)>,
    /// Legend placement.
    pub legend: LegendPosition,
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
            x_range: None,
            legend: LegendPosition::Auto,
        }
    }

    /// The paper's success-rate figure: x "Number of Training Steps", y "Mean Success
    /// Rate", y range fixed to `[0, 1]`.
    pub fn success_rate(title: impl Into<String>) -> Self {
        let mut f = Self::new(title, "Number of Training Steps", "Mean Success Rate");
        f.y_range = Some((0.0, 1.0));
        f
    }

    /// Adds a series (builder style).
    pub fn with_series(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }

    /// Adds a series with the automatic colour.
    pub fn push(&mut self, label: impl Into<String>, curve: Curve) -> &mut Self {
        self.series.push(Series::new(label, curve));
        self
    }

    /// Fixes the y range (builder style), e.g. `(0.0, 1.0)`.
    pub fn with_y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some((lo, hi));
        self
    }

    /// Sets the legend placement (builder style).
    pub fn with_legend(mut self, legend: LegendPosition) -> Self {
        self.legend = legend;
        self
    }

    /// Sets the pixel size (builder style).
    pub fn with_size(mut self, width: u32, height: u32) -> Self {
        self.width = width;
        self.height = height;
        self
    }

    fn color_of(&self, i: usize) -> Color {
        self.series[i]
            .color
            .unwrap_or(PAPER_COLORS[i % PAPER_COLORS.len()])
    }

    fn data_ranges(&self) -> Result<(Range, Range), ReportError> {
        let inf = f64::INFINITY;
        let (mut x0, mut x1, mut y0, mut y1) = (inf, -inf, inf, -inf);
        for s in &self.series {
            for p in runs(s).flatten() {
                let (lo, hi) = if s.band {
                    (p.lq, p.uq)
                } else {
                    (p.median, p.median)
                };
                (x0, x1) = (x0.min(p.step as f64), x1.max(p.step as f64));
                (y0, y1) = (y0.min(lo.min(p.median)), y1.max(hi.max(p.median)));
            }
        }
        if x0 > x1 {
            return Err(ReportError::Empty(
                "line figure has no finite data points".into(),
            ));
        }
        let xr = match self.x_range {
            Some(r) => r,
            None if x1 > x0 => (x0, x1),
            None => (x0 - 1.0, x0 + 1.0),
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
            return Err(ReportError::Figure(format!(
                "invalid axis ranges x {xr:?}, y {yr:?}"
            )));
        }
        Ok((xr, yr))
    }

    /// Where the legend box of size `(lw, lh)` goes inside the plot area `plot`, if it
    /// does (see [`LegendPosition`]); for `Auto`, the first position that comes no closer
    /// than 4 px to a median line or band.
    fn legend_inside(
        &self,
        plot: Rect,
        (lw, lh): (f64, f64),
        xr: Range,
        yr: Range,
    ) -> Option<(f64, f64)> {
        let ((px, py, pw, ph), pad) = (plot, 10.0);
        let (l, r, t, b) = (px + pad, px + pw - pad - lw, py + pad, py + ph - pad - lh);
        let (cx, cy) = (px + (pw - lw) / 2.0, py + (ph - lh) / 2.0);
        let corners = [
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
        let samples: Vec<_> = self
            .series
            .iter()
            .flat_map(|s| {
                runs(s).flat_map(move |run| {
                    let next = run.iter().skip(1).chain(run.last());
                    run.iter().zip(next).flat_map(move |(a, b)| {
                        (0..=24).map(move |j| {
                            let lerp = |u: f64, v: f64| u + (v - u) * j as f64 / 24.0;
                            let med = map_y(lerp(a.median, b.median));
                            let (lq, uq) = (map_y(lerp(a.lq, b.lq)), map_y(lerp(a.uq, b.uq)));
                            let (top, bottom) = if s.band {
                                (uq.min(med), lq.max(med))
                            } else {
                                (med, med)
                            };
                            (map_x(lerp(a.step as f64, b.step as f64)), top, bottom)
                        })
                    })
                })
            })
            .collect();
        let free = |&(x, y): &(f64, f64)| {
            !samples.iter().any(|&(sx, top, bottom)| {
                sx >= x - 4.0 && sx <= x + lw + 4.0 && bottom >= y - 4.0 && top <= y + lh + 4.0
            })
        };
        match self.legend {
            LegendPosition::UpperLeft => Some(corners[0]),
            LegendPosition::LowerRight => Some(corners[1]),
            LegendPosition::UpperRight => Some(corners[2]),
            LegendPosition::LowerLeft => Some(corners[3]),
            LegendPosition::Auto if lw < pw - 2.0 * pad && lh < ph - 2.0 * pad => {
                corners.into_iter().find(free)
            }
            _ => None,
        }
    }
}

figure_files!(LineFigure);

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
        let y_tick_w = y_ticks
            .iter()
            .map(|&v| text_width(root, &fmt_tick(v, max_abs(yr)), FONT_TICK));
        let (top, left, bottom) =
            label_areas(&self.title, &self.x_label, &self.y_label, y_tick_w.max());
        let plot_w = |right: i32| w - 2 * MARGIN - left - right;
        let (px, ph) = (MARGIN + left, h - top - MARGIN - bottom);
        let mut right = 14;
        if plot_w(right) < 50 || ph < 40 {
            return Err(ReportError::Figure(
                "figure too small for its labels".into(),
            ));
        }
        let labels_w = self
            .series
            .iter()
            .map(|s| text_width(root, &s.label, FONT_TICK))
            .max();
        let (lw, lh) = (
            labels_w.unwrap_or(0) + 54,
            self.series.len() as i32 * LEGEND_ROW + 10,
        );
        let mut legend_at = None;
        if self.legend != LegendPosition::None && self.series.iter().any(|s| !s.label.is_empty()) {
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
        chart
            .configure_mesh()
            .x_labels(nx as usize)
            .y_labels(ny as usize)
            .x_label_formatter(&fmt_x)
            .y_label_formatter(&fmt_y)
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .label_style(Color::BLACK.text(FONT_TICK))
            .axis_desc_style(Color::BLACK.text(FONT_LABEL))
            .bold_line_style(GRID.stroke(1))
            .max_light_lines(0)
            .axis_style(FRAME.stroke(1))
            .set_all_tick_mark_size(5)
            .draw()?;

        let xy = |p: &CurvePoint, v: f64| (p.step as f64, v);
        for (i, s) in self.series.iter().enumerate().filter(|(_, s)| s.band) {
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
            if s.band {
                let band = [(lx + 8, y - 5), (lx + 36, y + 5)];
                root.draw(&Rectangle::new(band, c.mix_white(0.4).fill(0.5)))?;
            }
            root.draw(&PathElement::new([(lx + 8, y), (lx + 36, y)], c.stroke(2)))?;
            root.draw_text(&s.label, &style, (lx + 44, y))?;
        }
        Ok(())
    }
}

type Range = (f64, f64);
/// `(x, y, width, height)` in pixels.
type Rect = (f64, f64, f64, f64);

/// The runs of consecutive points of `s` that can be drawn: median finite and, with a
/// band, both quartiles finite.
fn runs(s: &Series) -> impl Iterator<Item = &[CurvePoint]> {
    let bad =
        |p: &CurvePoint| !p.median.is_finite() || s.band && !(p.lq.is_finite() && p.uq.is_finite());
    s.curve.points.split(bad).filter(|run| !run.is_empty())
}

/// A "nice" step (1, 2 or 5 × 10^k) at least `raw`.
pub(super) fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|f| f * mag)
        .find(|&step| step >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * mag)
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
    let text = text.trim_end_matches('0').trim_end_matches('.');
    match text {
        "-0" | "0" => "0".into(),
        t => format!("{t}{suffix}"),
    }
}

#[cfg(test)]
mod tests {
    use super::super::figure::{parse_svg, png_size};
    use super::super::io::test_dir;
    use super::*;

    fn demo_curve(offset: f64) -> Curve {
        let seed = |s: u64| -> Vec<(u64, f64)> {
            let rate = |i: u64| (i as f64 / 20.0 * (2.0 + s as f64 * 0.3) - offset).clamp(0.0, 1.0);
            (0..=20).map(|i| (i * 4000, rate(i))).collect()
        };
        Curve::aggregate(&(0..6).map(seed).collect::<Vec<_>>()).unwrap()
    }

    /// The `(x, y)` of the SVG text reading `label`.
    fn text_at(svg: &str, label: &str) -> (f64, f64) {
        let texts = parse_svg(svg).1;
        let found = texts.iter().find(|(text, ..)| text == label);
        found
            .map(|&(_, x, y)| (x, y))
            .unwrap_or_else(|| panic!("no {label} in {texts:?}"))
    }

    #[test]
    fn tick_labels() {
        assert_eq!(fmt_tick(40000.0, 80000.0), "40k");
        assert_eq!(fmt_tick(0.6000000000000001, 1.0), "0.6");
        assert_eq!(fmt_tick(0.25, 1.0), "0.25");
        assert_eq!(fmt_tick(-0.0, 1.0), "0");
        assert_eq!(fmt_tick(0.0, 20000.0), "0");
        assert_eq!(fmt_tick(-0.5, 1.0), "-0.5");
        assert_eq!(fmt_tick(3000.0, 8000.0), "3000");
        assert_eq!(fmt_tick(0.015, 0.08), "0.015");
        assert_eq!(fmt_tick(2_500_000.0, 4e6), "2.5M");
        assert_eq!((nice_step(0.23), nice_step(0.016)), (0.5, 0.02));
    }

    #[test]
    fn svg_and_png_show_every_series() {
        let fig = LineFigure::success_rate("HER vs EHER vs CHER")
            .with_series(Series::new("HER", demo_curve(0.0)))
            .with_series(Series::new("EHER", demo_curve(0.2)))
            .with_series(Series::new("CHER", demo_curve(0.4)))
            .with_size(640, 300);
        let d = test_dir("line");
        let (svg, png) = fig.write(&d.join("fig")).unwrap();
        assert!(svg.ends_with("fig.svg") && png.ends_with("fig.png"));
        assert_eq!(png_size(&std::fs::read(&png).unwrap()), Some((640, 300)));
        let svg = std::fs::read_to_string(&svg).unwrap();
        let (tags, texts) = parse_svg(&svg);
        assert_eq!(
            tags.iter().filter(|t| *t == "polygon").count(),
            3,
            "a band per series"
        );
        let texts: Vec<&str> = texts.iter().map(|(text, ..)| text.as_str()).collect();
        for label in [
            "HER vs EHER vs CHER",
            "HER",
            "EHER",
            "CHER",
            "Mean Success Rate",
            "80k",
        ] {
            assert!(texts.contains(&label), "missing {label} in {texts:?}");
        }
        // Median lines in the series colours, bands in their 40 % tints.
        for colour in [
            "stroke=\"#0000FF",
            "stroke=\"#FF8000",
            "fill=\"#9999FF",
            "fill=\"#FFCC99",
        ] {
            assert!(svg.contains(colour), "{colour}");
        }
    }

    #[test]
    fn legend_avoids_data() {
        // Curves rise from 0 to 1: upper left is free.
        let fig = LineFigure::success_rate("t").with_series(Series::new("HER", demo_curve(0.0)));
        let (x, y) = text_at(&fig.to_svg().unwrap(), "HER");
        assert!(x < 250.0 && y < 100.0, "{x},{y}");
        // A band over the whole plot: the legend goes right of the last x tick, at its edge.
        let point = |i: u64| CurvePoint {
            step: i * 1000,
            median: 0.5,
            lq: 0.0,
            uq: 1.0,
        };
        let full = Curve::from_points((0..=8).map(point).collect());
        let fig = LineFigure::success_rate("covered").with_series(Series::new("everywhere", full));
        let svg = fig.to_svg().unwrap();
        assert!(text_at(&svg, "everywhere").0 > text_at(&svg, "8000").0 + 20.0);
        assert_eq!(png_size(&fig.to_png().unwrap()), Some((900, 420)));
    }

    #[test]
    fn errors_and_nan_points() {
        let fig = LineFigure::success_rate("empty");
        assert!(matches!(fig.to_svg(), Err(ReportError::Empty(_))));
        let tiny = fig
            .with_series(Series::new("a", demo_curve(0.0)))
            .with_size(10, 10);
        assert!(matches!(tiny.to_png(), Err(ReportError::Figure(_))));
        // NaN points are skipped: line and band break there, and both files render.
        let mut c = demo_curve(0.0);
        c.points[3].median = f64::NAN;
        c.points[10].uq = f64::INFINITY;
        let fig = LineFigure::success_rate("nan").with_series(Series::new("a", c.clone()));
        let tags = parse_svg(&fig.to_svg().unwrap()).0;
        assert_eq!(
            tags.iter().filter(|t| *t == "polygon").count(),
            3,
            "band in three runs"
        );
        assert!(fig.to_png().is_ok());
        c.points.iter_mut().for_each(|p| p.median = f64::NAN);
        let fig = LineFigure::success_rate("all nan").with_series(Series::new("a", c));
        assert!(matches!(fig.to_png(), Err(ReportError::Empty(_))));
        // One point is drawn as a dot.
        let one = Curve::aggregate(&[vec![(0u64, 0.5)]]).unwrap();
        let fig = LineFigure::success_rate("one").with_series(Series::new("a", one));
        assert!(fig.to_svg().unwrap().contains("<circle") && fig.to_png().is_ok());
    }
}
