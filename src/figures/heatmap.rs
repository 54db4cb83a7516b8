//! Heatmaps with the value written in each cell and a colour bar (the paper's DigitFlip
//! difficulty map), drawn with `plotters`.

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::{ChartBuilder, DrawingArea, DrawingBackend, Ranged, Rectangle, Text};
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::figure::{
    Color, FONT_LABEL, FONT_TICK, FRAME, Figure, MARGIN, draw_title, label_areas, plot_area,
    text_width,
};
use super::line::fmt_tick;
use crate::output::ReportError;

/// Width of the colour bar.
const BAR_W: i32 = 18;

/// Sequential colour map (ColorBrewer "Blues", 9 classes): light = low, dark = high, as
/// in the paper ("darker colours represent higher numerical values").
const BLUES: [Color; 9] = [
    Color::rgb(0xf7, 0xfb, 0xff),
    Color::rgb(0xde, 0xeb, 0xf7),
    Color::rgb(0xc6, 0xdb, 0xef),
    Color::rgb(0x9e, 0xca, 0xe1),
    Color::rgb(0x6b, 0xae, 0xd6),
    Color::rgb(0x42, 0x92, 0xc6),
    Color::rgb(0x21, 0x71, 0xb5),
    Color::rgb(0x08, 0x51, 0x9c),
    Color::rgb(0x08, 0x30, 0x6b),
];
/// Fill of a missing (NaN / infinite) cell.
const MISSING: Color = Color::rgb(0xd0, 0xd0, 0xd0);

fn colormap(t: f64) -> Color {
    let t = if t.is_finite() { t } else { 0.0 };
    let x = t.clamp(0.0, 1.0) * (BLUES.len() - 1) as f64;
    let i = (x.floor() as usize).min(BLUES.len() - 2);
    BLUES[i].lerp(BLUES[i + 1], (x - i as f64) as f32)
}

/// `log10 |S|` of DigitFlip(n, r) with the paper's state-space size `|S| = n·(r+1)^n`.
pub fn digitflip_log10_state_space(n: usize, r: usize) -> f64 {
    (n as f64).log10() + n as f64 * ((r + 1) as f64).log10()
}

/// A heatmap: `values[row][col]`, rows drawn top to bottom, columns left to right.
///
/// Missing values: a NaN or infinite cell is drawn light grey with the text `n/a` and is
/// left out of the colour scale (an all-missing map uses the scale `[0, 1]`). This is
/// deliberate: the difficulty sweep may have cells that did not run.
#[derive(Debug, Clone)]
pub struct Heatmap {
    /// Title above the map (empty: none); `x_label` goes under the column labels (e.g.
    /// `r`), `y_label` left of the row labels (e.g. `n`).
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub col_labels: Vec<String>,
    pub row_labels: Vec<String>,
    /// `values[row][col]`; all rows must have `col_labels.len()` entries.
    pub values: Vec<Vec<f64>>,
    /// Label of the colour bar (e.g. `success rate`).
    pub colorbar_label: String,
    /// Fixed colour scale; `None`: min..max of the finite values.
    pub range: Option<(f64, f64)>,
    /// Size in pixels.
    pub width: u32,
    pub height: u32,
}

impl Heatmap {
    /// A heatmap with the given labels and values, 820 × 560 px.
    pub fn new(
        title: impl Into<String>,
        row_labels: Vec<String>,
        col_labels: Vec<String>,
        values: Vec<Vec<f64>>,
    ) -> Self {
        Heatmap {
            title: title.into(),
            x_label: String::new(),
            y_label: String::new(),
            col_labels,
            row_labels,
            values,
            colorbar_label: String::new(),
            range: None,
            width: 820,
            height: 560,
        }
    }

    /// The paper's DigitFlip difficulty map layout: rows n = 3..=9 (top to bottom),
    /// columns r = 1..=9, `value(n, r)` per cell; axis labels `r` and `n`.
    pub fn digitflip(
        title: impl Into<String>,
        colorbar_label: impl Into<String>,
        value: impl Fn(usize, usize) -> f64,
    ) -> Self {
        let values = (3..=9).map(|n| (1..=9).map(|r| value(n, r)).collect());
        let labels =
            |range: std::ops::RangeInclusive<usize>| range.map(|x| x.to_string()).collect();
        let mut h = Heatmap::new(title, labels(3..=9), labels(1..=9), values.collect());
        h.x_label = "r (digit range)".into();
        h.y_label = "n (number of digits)".into();
        h.colorbar_label = colorbar_label.into();
        h
    }

    fn value_range(&self) -> (f64, f64) {
        if let Some(r) = self.range {
            return r;
        }
        let values = self.values.iter().flatten().copied();
        let finite = values.filter(|v| v.is_finite());
        let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        if !lo.is_finite() {
            (0.0, 1.0)
        } else if hi > lo {
            (lo, hi)
        } else {
            (lo - 0.5, hi + 0.5)
        }
    }

    /// Decimals of the numbers in the cells, from the largest magnitude: 2 for values in
    /// `[0.1, 10)`, fewer for larger ones, more for small values such as variances.
    fn cell_decimals(&self) -> usize {
        let finite = self.values.iter().flatten().filter(|v| v.is_finite());
        let m = finite.fold(0.0f64, |a, v| a.max(v.abs()));
        if m >= 100.0 {
            0
        } else if m >= 10.0 {
            1
        } else if m >= 0.1 || m == 0.0 {
            2
        } else {
            ((1.0 - m.log10().floor()) as usize).clamp(2, 8)
        }
    }
}

impl Figure for Heatmap {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), ReportError> {
        let (nr, nc) = (self.row_labels.len(), self.col_labels.len());
        if nr == 0 || nc == 0 {
            return Err(ReportError::Empty(
                "heatmap has no rows or no columns".into(),
            ));
        }
        let ragged = self.values.iter().position(|row| row.len() != nc);
        let shape = match (self.values.len(), ragged) {
            (rows, _) if rows != nr => format!("heatmap has {rows} value rows for {nr} row labels"),
            (_, Some(i)) => format!(
                "heatmap row {i} has {} values, expected {nc}",
                self.values[i].len()
            ),
            _ => String::new(),
        };
        if !shape.is_empty() {
            return Err(ReportError::Figure(shape));
        }
        let (vmin, vmax) = self.value_range();
        if !(vmin.is_finite() && vmax.is_finite() && vmax > vmin) {
            return Err(ReportError::Figure(format!(
                "invalid colour range {vmin}..{vmax}"
            )));
        }
        let (w, h) = (self.width as i32, self.height as i32);
        let max_abs = vmin.abs().max(vmax.abs());
        let bar_ticks = RangedCoordf64::from(vmin..vmax).key_points(6);
        let tick_w = |v: &f64| text_width(root, &fmt_tick(*v, max_abs), FONT_TICK);
        let bar_tick_w = bar_ticks.iter().map(tick_w);
        let label_w = |label: &String| text_width(root, label, FONT_TICK);
        let row_w = self.row_labels.iter().map(label_w);
        let (top, left, bottom) =
            label_areas(&self.title, &self.x_label, &self.y_label, row_w.max());
        // The colour bar's label area: tick labels and (rotated) the colour bar label.
        let (_, bar_labels, _) = label_areas("", "", &self.colorbar_label, bar_tick_w.max());
        let right = MARGIN + 16 + BAR_W + bar_labels;
        let (pw, ph) = (w - right - left - 2 * MARGIN, h - top - bottom - MARGIN);
        if pw < 20 * nc as i32 || ph < 12 * nr as i32 {
            return Err(ReportError::Figure(
                "heatmap too small for its cells".into(),
            ));
        }

        let mut chart = plot_area(
            root,
            (top, left, bottom, right),
            0.0..nc as f64,
            0.0..nr as f64,
        )?;
        let mut mesh = chart.configure_mesh();
        mesh.disable_mesh().disable_axes().x_labels(0).y_labels(0);
        mesh.x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str());
        mesh.axis_desc_style(Color::BLACK.text(FONT_LABEL)).draw()?;
        let (cw, ch) = (pw as f64 / nc as f64, ph as f64 / nr as f64);
        let dec = self.cell_decimals();
        let centred = Pos::new(HPos::Center, VPos::Center);
        // Row 0 is the top row.
        for (i, j, v) in (0..nr).flat_map(|i| (0..nc).map(move |j| (i, j, self.values[i][j]))) {
            let (fill, text) = if v.is_finite() {
                (colormap((v - vmin) / (vmax - vmin)), format!("{v:.dec$}"))
            } else {
                (MISSING, "n/a".to_string())
            };
            let (x, y) = (j as f64, (nr - 1 - i) as f64);
            let cell = [(x, y), (x + 1.0, y + 1.0)];
            chart.draw_series([
                Rectangle::new(cell, fill.fill(1.0)),
                Rectangle::new(cell, Color::WHITE.stroke(1)),
            ])?;
            // As large as the tick labels, smaller if the cell is small.
            let mut size = FONT_TICK.min(ch * 0.55);
            size = size.min(size * cw * 0.9 / text_width(root, &text, size).max(1) as f64);
            let ink = [Color::WHITE, Color::BLACK][(fill.luminance() >= 0.5) as usize];
            let style = ink.text(size).pos(centred);
            chart.draw_series([Text::new(text, (x + 0.5, y + 0.5), style)])?;
        }
        let tick = Color::BLACK.text(FONT_TICK);
        let under = tick.pos(Pos::new(HPos::Center, VPos::Top));
        for (j, label) in self.col_labels.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(j as f64 + 0.5, 0.0));
            root.draw_text(label, &under, (x, y + 8))?;
        }
        let left_of = tick.pos(Pos::new(HPos::Right, VPos::Center));
        for (i, label) in self.row_labels.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(0.0, (nr - i) as f64 - 0.5));
            root.draw_text(label, &left_of, (x - 8, y))?;
        }

        // Colour bar: 128 strips, bottom = vmin, ticks and label on its right.
        let mut bar = ChartBuilder::on(root);
        bar.margin_top(top)
            .margin_bottom(MARGIN + bottom)
            .margin_right(MARGIN);
        bar.margin_left(w - right + 16)
            .right_y_label_area_size(bar_labels);
        let mut bar = bar.build_cartesian_2d(0.0..1.0, vmin..vmax)?;
        let fmt_bar = |v: &f64| fmt_tick(*v, max_abs);
        let mut mesh = bar.configure_mesh();
        mesh.disable_mesh()
            .disable_x_axis()
            .y_labels(6)
            .y_label_formatter(&fmt_bar);
        mesh.y_desc(self.colorbar_label.as_str()).label_style(tick);
        mesh.axis_desc_style(Color::BLACK.text(FONT_LABEL))
            .axis_style(FRAME.stroke(1));
        mesh.set_all_tick_mark_size(4).draw()?;
        const STRIPS: usize = 128;
        let at = |k: usize| vmin + (vmax - vmin) * k as f64 / STRIPS as f64;
        bar.draw_series((0..STRIPS).map(|k| {
            let c = colormap((k as f64 + 0.5) / STRIPS as f64);
            Rectangle::new([(0.0, at(k)), (1.0, at(k + 1))], c.fill(1.0))
        }))?;
        bar.draw_series([Rectangle::new([(0.0, vmin), (1.0, vmax)], FRAME.stroke(1))])?;
        draw_title(root, &self.title, w / 2)
    }
}
