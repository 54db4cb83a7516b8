//! Line figures: per series a median line and a translucent inter-quartile band.

use std::path::{Path, PathBuf};

use super::curve::Curve;
use super::error::ReportError;
use super::scene::{
    Anchor, CAP_HEIGHT, Color, PAPER_COLORS, Prim, Scene, push_axis_labels, text_width,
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

const FONT_TITLE: f32 = 17.0;
const FONT_LABEL: f32 = 15.0;
const FONT_TICK: f32 = 13.0;
const FONT_LEGEND: f32 = 13.0;
const TICK_LEN: f32 = 5.0;
const GRID: Color = Color::rgb(221, 221, 221);
const FRAME: Color = Color::rgb(40, 40, 40);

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

    /// The SVG document.
    pub fn to_svg(&self) -> Result<String, ReportError> {
        Ok(self.scene()?.to_svg())
    }

    /// PNG bytes, exactly `width × height` pixels.
    pub fn to_png(&self) -> Result<Vec<u8>, ReportError> {
        self.scene()?.png_for(Path::new(""))
    }

    /// Writes the SVG atomically.
    pub fn write_svg(&self, path: &Path) -> Result<(), ReportError> {
        self.scene()?.write_svg_file(path)
    }

    /// Writes the PNG atomically.
    pub fn write_png(&self, path: &Path) -> Result<(), ReportError> {
        self.scene()?.write_png_file(path)
    }

    /// Writes `<stem>.svg` and `<stem>.png` (the extension of `stem`, if any, is
    /// replaced) from one built scene and returns both paths.
    pub fn write(&self, stem: &Path) -> Result<(PathBuf, PathBuf), ReportError> {
        self.scene()?.write_both(stem)
    }

    fn color_of(&self, i: usize) -> Color {
        self.series[i]
            .color
            .unwrap_or(PAPER_COLORS[i % PAPER_COLORS.len()])
    }

    fn data_ranges(&self) -> Result<(Range, Range), ReportError> {
        if self.series.is_empty() || self.series.iter().all(|s| s.curve.is_empty()) {
            return Err(ReportError::Empty("line figure has no data points".into()));
        }
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for (si, s) in self.series.iter().enumerate() {
            for p in &s.curve.points {
                for v in [p.median, p.lq, p.uq] {
                    if !v.is_finite() {
                        return Err(ReportError::NonFinite {
                            seed: si,
                            step: p.step,
                            value: v,
                        });
                    }
                }
                x0 = x0.min(p.step as f64);
                x1 = x1.max(p.step as f64);
                let (lo, hi) = if s.band {
                    (p.lq.min(p.median), p.uq.max(p.median))
                } else {
                    (p.median, p.median)
                };
                y0 = y0.min(lo);
                y1 = y1.max(hi);
            }
        }
        let xr = match self.x_range {
            Some(r) => r,
            None if x1 > x0 => (x0, x1),
            None => (x0 - 1.0, x0 + 1.0),
        };
        let yr = match self.y_range {
            Some(r) => r,
            None => {
                if y0 >= 0.0 && y0 <= 0.25 * y1 {
                    y0 = 0.0;
                }
                if y1 <= y0 {
                    let d = if y0 == 0.0 { 1.0 } else { 0.1 * y0.abs() };
                    y0 -= d;
                    y1 += d;
                }
                let step = nice_step((y1 - y0) / 5.0);
                ((y0 / step).floor() * step, (y1 / step).ceil() * step)
            }
        };
        let ok = |r: Range| r.0.is_finite() && r.1.is_finite() && r.1 > r.0;
        if !ok(xr) || !ok(yr) {
            return Err(ReportError::Figure(format!(
                "invalid axis ranges x {xr:?}, y {yr:?}"
            )));
        }
        Ok((xr, yr))
    }

    fn legend_size(&self) -> (f32, f32) {
        let w = self
            .series
            .iter()
            .map(|s| text_width(&s.label, FONT_LEGEND))
            .fold(0.0, f32::max);
        (
            w + 28.0 + 8.0 + 14.0,
            self.series.len() as f32 * (FONT_LEGEND + 7.0) + 10.0,
        )
    }

    pub(super) fn scene(&self) -> Result<Scene, ReportError> {
        if self.width < 200 || self.height < 150 || self.width > 20000 || self.height > 20000 {
            return Err(ReportError::Figure(format!(
                "size {}x{} out of range (200..=20000 x 150..=20000)",
                self.width, self.height
            )));
        }
        let (xr, yr) = self.data_ranges()?;
        let (w, h) = (self.width as f32, self.height as f32);

        let y_ticks_probe = ticks(yr.0, yr.1, ((h - 100.0) / 55.0).max(2.0) as usize);
        let y_step = if y_ticks_probe.len() > 1 {
            y_ticks_probe[1] - y_ticks_probe[0]
        } else {
            yr.1 - yr.0
        };
        let y_labels: Vec<String> = y_ticks_probe
            .iter()
            .map(|&v| fmt_tick(v, y_step, yr.1.abs().max(yr.0.abs())))
            .collect();
        let y_label_w = y_labels
            .iter()
            .map(|s| text_width(s, FONT_TICK))
            .fold(0.0, f32::max);

        let left =
            12.0 + if self.y_label.is_empty() {
                0.0
            } else {
                FONT_LABEL + 10.0
            } + y_label_w
                + TICK_LEN
                + 5.0;
        let top = if self.title.is_empty() {
            14.0
        } else {
            FONT_TITLE + 22.0
        };
        let bottom = TICK_LEN
            + 6.0
            + FONT_TICK
            + if self.x_label.is_empty() {
                10.0
            } else {
                FONT_LABEL + 18.0
            };
        let (lw, lh) = self.legend_size();

        let mut right = 24.0f32;
        let mut legend_at: Option<(f32, f32)> = None;
        let plot = |right: f32| (left, top, w - left - right, h - top - bottom);
        let (mut px, mut py, mut pw, mut ph) = plot(right);
        if pw < 50.0 || ph < 40.0 {
            return Err(ReportError::Figure(
                "figure too small for its labels".into(),
            ));
        }
        let want_legend =
            self.legend != LegendPosition::None && self.series.iter().any(|s| !s.label.is_empty());
        if want_legend {
            let pad = 10.0;
            let corners = |px: f32, py: f32, pw: f32, ph: f32| {
                let (l, r) = (px + pad, px + pw - pad - lw);
                let (t, b) = (py + pad, py + ph - pad - lh);
                let (cx, cy) = (px + (pw - lw) / 2.0, py + (ph - lh) / 2.0);
                [
                    (l, t),
                    (r, b),
                    (r, t),
                    (l, b),
                    (r, cy),
                    (l, cy),
                    (cx, t),
                    (cx, b),
                ]
            };
            let c = corners(px, py, pw, ph);
            match self.legend {
                LegendPosition::UpperLeft => legend_at = Some(c[0]),
                LegendPosition::LowerRight => legend_at = Some(c[1]),
                LegendPosition::UpperRight => legend_at = Some(c[2]),
                LegendPosition::LowerLeft => legend_at = Some(c[3]),
                LegendPosition::Auto if lw < pw - 2.0 * pad && lh < ph - 2.0 * pad => {
                    let map = Mapper {
                        xr,
                        yr,
                        px,
                        py,
                        pw,
                        ph,
                    };
                    legend_at = c
                        .into_iter()
                        .find(|&(lx, ly)| !self.hits(&map, lx, ly, lw, lh));
                }
                _ => {}
            }
            if legend_at.is_none() {
                right = lw + 34.0;
                (px, py, pw, ph) = plot(right);
                if pw < 50.0 {
                    return Err(ReportError::Figure(
                        "figure too narrow for the legend".into(),
                    ));
                }
                legend_at = Some((px + pw + 14.0, py));
            }
        }
        let map = Mapper {
            xr,
            yr,
            px,
            py,
            pw,
            ph,
        };

        let mut prims = Vec::new();
        prims.push(Prim::Rect {
            x: 0.0,
            y: 0.0,
            w,
            h,
            fill: Some((Color::WHITE, 1.0)),
            stroke: None,
        });
        // Grid and ticks.
        let x_ticks = ticks(xr.0, xr.1, (pw / 110.0).max(2.0) as usize);
        let x_step = if x_ticks.len() > 1 {
            x_ticks[1] - x_ticks[0]
        } else {
            xr.1 - xr.0
        };
        let y_ticks = ticks(yr.0, yr.1, (ph / 55.0).max(2.0) as usize);
        let y_step = if y_ticks.len() > 1 {
            y_ticks[1] - y_ticks[0]
        } else {
            yr.1 - yr.0
        };
        let crisp = |v: f32| v.round() + 0.5;
        for &t in &x_ticks {
            let x = crisp(map.x(t));
            prims.push(Prim::Line {
                pts: vec![(x, py), (x, py + ph)],
                color: GRID,
                width: 1.0,
                class: "grid",
                clip: false,
            });
            prims.push(Prim::Line {
                pts: vec![(x, py + ph), (x, py + ph + TICK_LEN)],
                color: FRAME,
                width: 1.0,
                class: "tick",
                clip: false,
            });
            prims.push(Prim::Text {
                x,
                y: py + ph + TICK_LEN + 4.0 + FONT_TICK * CAP_HEIGHT + 2.0,
                text: fmt_tick(t, x_step, xr.1.abs().max(xr.0.abs())),
                size: FONT_TICK,
                color: Color::BLACK,
                anchor: Anchor::Middle,
                rotate: false,
            });
        }
        for &t in &y_ticks {
            let y = crisp(map.y(t));
            prims.push(Prim::Line {
                pts: vec![(px, y), (px + pw, y)],
                color: GRID,
                width: 1.0,
                class: "grid",
                clip: false,
            });
            prims.push(Prim::Line {
                pts: vec![(px - TICK_LEN, y), (px, y)],
                color: FRAME,
                width: 1.0,
                class: "tick",
                clip: false,
            });
            prims.push(Prim::Text {
                x: px - TICK_LEN - 4.0,
                y: y + FONT_TICK * CAP_HEIGHT / 2.0,
                text: fmt_tick(t, y_step, yr.1.abs().max(yr.0.abs())),
                size: FONT_TICK,
                color: Color::BLACK,
                anchor: Anchor::End,
                rotate: false,
            });
        }
        // Bands, then lines.
        for (i, s) in self.series.iter().enumerate() {
            if !s.band || s.curve.is_empty() {
                continue;
            }
            let c = self.color_of(i).mix_white(0.4);
            let mut pts: Vec<(f32, f32)> = s
                .curve
                .points
                .iter()
                .map(|p| (map.x(p.step as f64), map.y(p.uq)))
                .collect();
            pts.extend(
                s.curve
                    .points
                    .iter()
                    .rev()
                    .map(|p| (map.x(p.step as f64), map.y(p.lq))),
            );
            if s.curve.len() == 1 {
                let (x, y0, y1) = (pts[0].0, pts[0].1, pts[1].1);
                pts = vec![(x - 3.0, y0), (x + 3.0, y0), (x + 3.0, y1), (x - 3.0, y1)];
            }
            prims.push(Prim::Polygon {
                pts,
                color: c,
                opacity: 0.5,
                class: "series-band",
                clip: true,
            });
        }
        for (i, s) in self.series.iter().enumerate() {
            if s.curve.is_empty() {
                continue;
            }
            let pts: Vec<(f32, f32)> = s
                .curve
                .points
                .iter()
                .map(|p| (map.x(p.step as f64), map.y(p.median)))
                .collect();
            if pts.len() == 1 {
                prims.push(Prim::Circle {
                    cx: pts[0].0,
                    cy: pts[0].1,
                    r: 3.0,
                    color: self.color_of(i),
                    clip: true,
                });
            }
            prims.push(Prim::Line {
                pts,
                color: self.color_of(i),
                width: 2.0,
                class: "series-line",
                clip: true,
            });
        }
        // Frame.
        prims.push(Prim::Rect {
            x: px.round() + 0.5,
            y: py.round() + 0.5,
            w: pw.round(),
            h: ph.round(),
            fill: None,
            stroke: Some((FRAME, 1.0)),
        });
        // Labels and title.
        push_axis_labels(
            &mut prims,
            &self.x_label,
            &self.y_label,
            (px, py, pw, ph),
            h,
            FONT_LABEL,
        );
        if !self.title.is_empty() {
            prims.push(Prim::Text {
                x: px + pw / 2.0,
                y: 12.0 + FONT_TITLE * CAP_HEIGHT + 4.0,
                text: self.title.clone(),
                size: FONT_TITLE,
                color: Color::BLACK,
                anchor: Anchor::Middle,
                rotate: false,
            });
        }
        // Legend.
        if let (true, Some((lx, ly))) = (want_legend, legend_at) {
            prims.push(Prim::Rect {
                x: lx.round() + 0.5,
                y: ly.round() + 0.5,
                w: lw.round(),
                h: lh.round(),
                fill: Some((Color::WHITE, 0.92)),
                stroke: Some((Color::rgb(170, 170, 170), 1.0)),
            });
            for (i, s) in self.series.iter().enumerate() {
                let cy = ly + 5.0 + (i as f32 + 0.5) * (FONT_LEGEND + 7.0);
                let c = self.color_of(i);
                if s.band {
                    prims.push(Prim::Rect {
                        x: lx + 8.0,
                        y: cy - 5.0,
                        w: 28.0,
                        h: 10.0,
                        fill: Some((c.mix_white(0.4), 0.5)),
                        stroke: None,
                    });
                }
                prims.push(Prim::Line {
                    pts: vec![(lx + 8.0, cy), (lx + 36.0, cy)],
                    color: c,
                    width: 2.0,
                    class: "legend-line",
                    clip: false,
                });
                prims.push(Prim::Text {
                    x: lx + 44.0,
                    y: cy + FONT_LEGEND * CAP_HEIGHT / 2.0,
                    text: s.label.clone(),
                    size: FONT_LEGEND,
                    color: Color::BLACK,
                    anchor: Anchor::Start,
                    rotate: false,
                });
            }
        }
        Ok(Scene {
            width: self.width,
            height: self.height,
            // A little slack so a line at exactly y = ymax is not cut in half.
            clip: Some((px - 1.5, py - 1.5, pw + 3.0, ph + 3.0)),
            prims,
        })
    }

    /// Does a legend box at `(lx, ly)` touch any median line or band?
    fn hits(&self, map: &Mapper, lx: f32, ly: f32, lw: f32, lh: f32) -> bool {
        let m = 4.0;
        let (x0, x1, y0, y1) = (lx - m, lx + lw + m, ly - m, ly + lh + m);
        for s in &self.series {
            let pts = &s.curve.points;
            for k in 0..pts.len() {
                let a = pts[k];
                let b = pts[(k + 1).min(pts.len() - 1)];
                const N: usize = 24;
                for j in 0..=N {
                    let t = j as f64 / N as f64;
                    let lerp = |u: f64, v: f64| u + (v - u) * t;
                    let x = map.x(lerp(a.step as f64, b.step as f64));
                    if x < x0 || x > x1 {
                        continue;
                    }
                    let med = map.y(lerp(a.median, b.median));
                    let (top, bot) = if s.band {
                        (
                            map.y(lerp(a.uq, b.uq)).min(med),
                            map.y(lerp(a.lq, b.lq)).max(med),
                        )
                    } else {
                        (med, med)
                    };
                    if bot >= y0 && top <= y1 {
                        return true;
                    }
                }
            }
        }
        false
    }
}

type Range = (f64, f64);

struct Mapper {
    xr: (f64, f64),
    yr: (f64, f64),
    px: f32,
    py: f32,
    pw: f32,
    ph: f32,
}

impl Mapper {
    fn x(&self, v: f64) -> f32 {
        self.px + ((v - self.xr.0) / (self.xr.1 - self.xr.0)) as f32 * self.pw
    }
    fn y(&self, v: f64) -> f32 {
        self.py + self.ph - ((v - self.yr.0) / (self.yr.1 - self.yr.0)) as f32 * self.ph
    }
}

/// A "nice" step (1, 2, 2.5 or 5 × 10^k) at least `raw`.
pub(super) fn nice_step(raw: f64) -> f64 {
    if raw.is_nan() || raw <= 0.0 || raw.is_infinite() {
        return 1.0;
    }
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let n = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 2.5 {
        2.5
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    n * mag
}

/// Tick positions: multiples of a nice step inside `[lo, hi]`, about `target` of them.
pub(super) fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let step = nice_step((hi - lo) / target.max(1) as f64);
    let first = (lo / step - 1e-9).ceil();
    let mut out = Vec::new();
    let mut k = first;
    while k * step <= hi + 1e-9 * step && out.len() < 1000 {
        let v = k * step;
        out.push(if v.abs() < 1e-12 * step { 0.0 } else { v });
        k += 1.0;
    }
    out
}

/// Tick label: `step` decides the decimals; axes reaching 10 000 use `k` (1 000 000: `M`);
/// zero is always `0`.
pub(super) fn fmt_tick(v: f64, step: f64, max_abs: f64) -> String {
    if v.abs() < 1e-9 * step.abs().max(f64::MIN_POSITIVE) {
        return "0".to_string();
    }
    let (scale, suffix) = if max_abs >= 1e6 && step >= 1e5 {
        (1e6, "M")
    } else if max_abs >= 1e4 && step >= 1e3 {
        (1e3, "k")
    } else {
        (1.0, "")
    };
    let (v, step) = (v / scale, step / scale);
    let mut dec = 0usize;
    while dec < 8
        && ((step * 10f64.powi(dec as i32)).round() - step * 10f64.powi(dec as i32)).abs() > 1e-6
    {
        dec += 1;
    }
    format!("{v:.dec$}{suffix}")
}

#[cfg(test)]
mod tests {
    use super::super::io::test_dir;
    use super::super::scene::{check_xml, png_size};
    use super::*;

    fn demo_curve(offset: f64) -> Curve {
        let seeds: Vec<Vec<(u64, f64)>> = (0..6)
            .map(|s| {
                (0..=20)
                    .map(|i| {
                        let t = i as f64 / 20.0;
                        (
                            i * 4000,
                            (t * (2.0 + s as f64 * 0.3) - offset).clamp(0.0, 1.0),
                        )
                    })
                    .collect()
            })
            .collect();
        Curve::aggregate(&seeds).unwrap()
    }

    #[test]
    fn ticks_and_labels() {
        assert_eq!(
            ticks(0.0, 1.0, 5),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        assert_eq!(ticks(0.0, 80000.0, 7).len(), 5);
        assert_eq!(fmt_tick(40000.0, 20000.0, 80000.0), "40k");
        assert_eq!(fmt_tick(0.6000000000000001, 0.2, 1.0), "0.6");
        assert_eq!(fmt_tick(0.25, 0.25, 1.0), "0.25");
        assert_eq!(fmt_tick(-0.0, 0.5, 1.0), "0");
        assert_eq!(fmt_tick(0.0, 1000.0, 20000.0), "0");
        assert_eq!(fmt_tick(-0.5, 0.5, 1.0), "-0.5");
        assert_eq!(fmt_tick(3000.0, 500.0, 8000.0), "3000");
        assert_eq!(nice_step(0.23), 0.25);
    }

    #[test]
    fn svg_has_one_line_and_band_per_series() {
        let fig = LineFigure::success_rate("HER vs EHER vs CHER")
            .with_series(Series::new("HER", demo_curve(0.0)))
            .with_series(Series::new("EHER", demo_curve(0.2)))
            .with_series(Series::new("CHER", demo_curve(0.4)));
        let svg = fig.to_svg().unwrap();
        let counts = check_xml(&svg).unwrap();
        assert_eq!(svg.matches(r#"class="series-line""#).count(), 3);
        assert_eq!(svg.matches(r#"class="series-band""#).count(), 3);
        assert_eq!(svg.matches(r#"class="legend-line""#).count(), 3);
        assert!(counts["path"] >= 9);
        for label in [
            "HER",
            "EHER",
            "CHER",
            "Number of Training Steps",
            "Mean Success Rate",
            "80k",
        ] {
            assert!(svg.contains(&format!(">{label}</text>")), "missing {label}");
        }
        assert!(svg.contains("#0000ff") && svg.contains("#ff8000") && svg.contains("#ff0000"));
    }

    #[test]
    fn png_has_requested_size() {
        let d = test_dir("line-png");
        let fig = LineFigure::success_rate("t")
            .with_series(Series::new("HER", demo_curve(0.0)))
            .with_size(640, 300);
        let (svg, png) = fig.write(&d.join("fig")).unwrap();
        assert!(svg.ends_with("fig.svg") && png.ends_with("fig.png"));
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(png_size(&bytes), Some((640, 300)));
        check_xml(&std::fs::read_to_string(&svg).unwrap()).unwrap();
    }

    #[test]
    fn legend_avoids_data() {
        let fig = LineFigure::success_rate("t").with_series(Series::new("HER", demo_curve(0.0)));
        let sc = fig.scene().unwrap();
        // Curves rise from 0 to 1: upper left is free.
        let legend_rect = sc.prims.iter().rev().find_map(|p| match p {
            Prim::Rect {
                x,
                y,
                stroke: Some(_),
                fill: Some(_),
                ..
            } => Some((*x, *y)),
            _ => None,
        });
        let (lx, ly) = legend_rect.unwrap();
        assert!(lx < 200.0 && ly < 100.0, "{lx},{ly}");
    }

    #[test]
    fn legend_goes_outside_when_everything_is_covered() {
        let full = Curve::from_points(
            (0..10)
                .map(|i| super::super::curve::CurvePoint {
                    step: i * 1000,
                    median: 0.5,
                    lq: 0.0,
                    uq: 1.0,
                })
                .collect(),
        );
        let fig = LineFigure::success_rate("covered").with_series(Series::new("everywhere", full));
        let sc = fig.scene().unwrap();
        let (cx, _, cw, _) = sc.clip.unwrap();
        let (lx, _) = sc
            .prims
            .iter()
            .rev()
            .find_map(|p| match p {
                Prim::Rect {
                    x,
                    y,
                    stroke: Some(_),
                    fill: Some(_),
                    ..
                } => Some((*x, *y)),
                _ => None,
            })
            .unwrap();
        assert!(
            lx > cx + cw,
            "legend at {lx} inside plot ending at {}",
            cx + cw
        );
        assert_eq!(png_size(&fig.to_png().unwrap()), Some((900, 420)));
    }

    #[test]
    fn errors() {
        let fig = LineFigure::success_rate("empty");
        assert!(matches!(fig.to_svg(), Err(ReportError::Empty(_))));
        let fig = LineFigure::success_rate("tiny")
            .with_series(Series::new("a", demo_curve(0.0)))
            .with_size(10, 10);
        assert!(matches!(fig.to_png(), Err(ReportError::Figure(_))));
        let mut c = demo_curve(0.0);
        c.points[3].median = f64::NAN;
        let fig = LineFigure::success_rate("nan").with_series(Series::new("a", c));
        assert!(matches!(fig.to_svg(), Err(ReportError::NonFinite { .. })));
        // One point is drawn as a dot.
        let one = Curve::aggregate(&[vec![(0u64, 0.5)]]).unwrap();
        let svg = LineFigure::success_rate("one")
            .with_series(Series::new("a", one))
            .to_svg()
            .unwrap();
        assert!(svg.contains("<circle"));
    }
}
