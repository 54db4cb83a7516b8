//! Heatmaps with the value written in each cell and a colour bar (the paper's DigitFlip
//! difficulty map).

use std::path::{Path, PathBuf};

use super::error::ReportError;
use super::line::{fmt_tick, nice_step, ticks};
use super::scene::{Anchor, CAP_HEIGHT, Color, Prim, Scene, push_axis_labels, text_width};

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
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (BLUES.len() - 1) as f64;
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
    /// Title above the map (empty: none).
    pub title: String,
    /// Label under the column labels (e.g. `r`).
    pub x_label: String,
    /// Label left of the row labels (e.g. `n`).
    pub y_label: String,
    /// One label per column.
    pub col_labels: Vec<String>,
    /// One label per row.
    pub row_labels: Vec<String>,
    /// `values[row][col]`; all rows must have `col_labels.len()` entries.
    pub values: Vec<Vec<f64>>,
    /// Label of the colour bar (e.g. `success rate`).
    pub colorbar_label: String,
    /// Fixed colour scale; `None`: min..max of the finite values.
    pub range: Option<(f64, f64)>,
    /// Decimals of the numbers in the cells; `None`: chosen from the magnitude (2 for
    /// values in `[0.1, 10)`, more for small values such as variances).
    pub decimals: Option<usize>,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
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
            decimals: None,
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
        let ns: Vec<usize> = (3..=9).collect();
        let rs: Vec<usize> = (1..=9).collect();
        let values = ns
            .iter()
            .map(|&n| rs.iter().map(|&r| value(n, r)).collect())
            .collect();
        let mut h = Heatmap::new(
            title,
            ns.iter().map(|n| n.to_string()).collect(),
            rs.iter().map(|r| r.to_string()).collect(),
            values,
        );
        h.x_label = "r (digit range)".into();
        h.y_label = "n (number of digits)".into();
        h.colorbar_label = colorbar_label.into();
        h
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

    fn value_range(&self) -> (f64, f64) {
        if let Some(r) = self.range {
            return r;
        }
        let finite = self
            .values
            .iter()
            .flatten()
            .copied()
            .filter(|v| v.is_finite());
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

    fn cell_decimals(&self) -> usize {
        if let Some(d) = self.decimals {
            return d;
        }
        let m = self
            .values
            .iter()
            .flatten()
            .filter(|v| v.is_finite())
            .fold(0.0f64, |a, v| a.max(v.abs()));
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

    pub(super) fn scene(&self) -> Result<Scene, ReportError> {
        let (nr, nc) = (self.row_labels.len(), self.col_labels.len());
        if nr == 0 || nc == 0 {
            return Err(ReportError::Empty(
                "heatmap has no rows or no columns".into(),
            ));
        }
        if self.values.len() != nr {
            return Err(ReportError::Figure(format!(
                "heatmap has {} value rows for {nr} row labels",
                self.values.len()
            )));
        }
        if let Some((i, row)) = self.values.iter().enumerate().find(|(_, r)| r.len() != nc) {
            return Err(ReportError::Figure(format!(
                "heatmap row {i} has {} values, expected {nc}",
                row.len()
            )));
        }
        if self.width < 200 || self.height < 150 || self.width > 20000 || self.height > 20000 {
            return Err(ReportError::Figure(format!(
                "size {}x{} out of range",
                self.width, self.height
            )));
        }
        let (vmin, vmax) = self.value_range();
        if !(vmin.is_finite() && vmax.is_finite() && vmax > vmin) {
            return Err(ReportError::Figure(format!(
                "invalid colour range {vmin}..{vmax}"
            )));
        }
        let (w, h) = (self.width as f32, self.height as f32);
        const FT: f32 = 17.0;
        const FL: f32 = 15.0;
        const FK: f32 = 13.0;
        let row_lab_w = self
            .row_labels
            .iter()
            .map(|s| text_width(s, FK))
            .fold(0.0, f32::max);
        let bar_ticks = ticks(vmin, vmax, 6);
        let bar_step = if bar_ticks.len() > 1 {
            bar_ticks[1] - bar_ticks[0]
        } else {
            nice_step(vmax - vmin)
        };
        let bar_labels: Vec<String> = bar_ticks
            .iter()
            .map(|&v| fmt_tick(v, bar_step, vmax.abs().max(vmin.abs())))
            .collect();
        let bar_lab_w = bar_labels
            .iter()
            .map(|s| text_width(s, FK))
            .fold(0.0, f32::max);

        let left =
            12.0 + if self.y_label.is_empty() {
                0.0
            } else {
                FL + 10.0
            } + row_lab_w
                + 8.0;
        let top = if self.title.is_empty() {
            14.0
        } else {
            FT + 22.0
        };
        let bottom = 8.0
            + FK
            + if self.x_label.is_empty() {
                10.0
            } else {
                FL + 18.0
            };
        let bar_w = 18.0;
        let right = 16.0
            + bar_w
            + 6.0
            + bar_lab_w
            + if self.colorbar_label.is_empty() {
                8.0
            } else {
                FL + 16.0
            };
        let (px, py, pw, ph) = (left, top, w - left - right, h - top - bottom);
        if pw < 20.0 * nc as f32 || ph < 12.0 * nr as f32 {
            return Err(ReportError::Figure(
                "heatmap too small for its cells".into(),
            ));
        }
        let (cw, ch) = (pw / nc as f32, ph / nr as f32);
        let dec = self.cell_decimals();

        let mut prims = vec![Prim::Rect {
            x: 0.0,
            y: 0.0,
            w,
            h,
            fill: Some((Color::WHITE, 1.0)),
            stroke: None,
        }];
        let t_of = |v: f64| (v - vmin) / (vmax - vmin);
        for (i, row) in self.values.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                let (x, y) = (px + j as f32 * cw, py + i as f32 * ch);
                let (fill, text) = if v.is_finite() {
                    (colormap(t_of(v)), format!("{v:.dec$}"))
                } else {
                    (MISSING, "n/a".to_string())
                };
                prims.push(Prim::Rect {
                    x,
                    y,
                    w: cw,
                    h: ch,
                    fill: Some((fill, 1.0)),
                    stroke: Some((Color::WHITE, 1.0)),
                });
                let mut size = FK.min(ch * 0.45);
                let tw = text_width(&text, size);
                if tw > cw * 0.9 {
                    size *= cw * 0.9 / tw;
                }
                let tc = if fill.luminance() < 0.5 {
                    Color::WHITE
                } else {
                    Color::BLACK
                };
                prims.push(Prim::Text {
                    x: x + cw / 2.0,
                    y: y + ch / 2.0 + size * CAP_HEIGHT / 2.0,
                    text,
                    size,
                    color: tc,
                    anchor: Anchor::Middle,
                    rotate: false,
                });
            }
        }
        for (j, l) in self.col_labels.iter().enumerate() {
            prims.push(Prim::Text {
                x: px + (j as f32 + 0.5) * cw,
                y: py + ph + 6.0 + FK * CAP_HEIGHT + 2.0,
                text: l.clone(),
                size: FK,
                color: Color::BLACK,
                anchor: Anchor::Middle,
                rotate: false,
            });
        }
        for (i, l) in self.row_labels.iter().enumerate() {
            prims.push(Prim::Text {
                x: px - 8.0,
                y: py + (i as f32 + 0.5) * ch + FK * CAP_HEIGHT / 2.0,
                text: l.clone(),
                size: FK,
                color: Color::BLACK,
                anchor: Anchor::End,
                rotate: false,
            });
        }
        push_axis_labels(
            &mut prims,
            &self.x_label,
            &self.y_label,
            (px, py, pw, ph),
            h,
            FL,
        );
        if !self.title.is_empty() {
            prims.push(Prim::Text {
                x: w / 2.0,
                y: 12.0 + FT * CAP_HEIGHT + 4.0,
                text: self.title.clone(),
                size: FT,
                color: Color::BLACK,
                anchor: Anchor::Middle,
                rotate: false,
            });
        }
        // Colour bar: 128 strips, bottom = vmin.
        let bx = px + pw + 16.0;
        const STRIPS: usize = 128;
        // Strip edges on whole pixels, so anti-aliasing leaves no seams between strips.
        let bx = bx.round();
        let edge = |k: usize| (py + ph - k as f32 * ph / STRIPS as f32).round();
        for k in 0..STRIPS {
            let t = (k as f64 + 0.5) / STRIPS as f64;
            let (y0, y1) = (edge(k + 1), edge(k));
            if y1 <= y0 {
                continue;
            }
            prims.push(Prim::Rect {
                x: bx,
                y: y0,
                w: bar_w,
                h: y1 - y0,
                fill: Some((colormap(t), 1.0)),
                stroke: None,
            });
        }
        prims.push(Prim::Rect {
            x: bx + 0.5,
            y: edge(STRIPS) + 0.5,
            w: bar_w - 1.0,
            h: edge(0) - edge(STRIPS) - 1.0,
            fill: None,
            stroke: Some((Color::rgb(40, 40, 40), 1.0)),
        });
        for (v, l) in bar_ticks.iter().zip(bar_labels) {
            let y = py + ph - t_of(*v) as f32 * ph;
            prims.push(Prim::Line {
                pts: vec![(bx + bar_w, y), (bx + bar_w + 4.0, y)],
                color: Color::rgb(40, 40, 40),
                width: 1.0,
                class: "tick",
                clip: false,
            });
            prims.push(Prim::Text {
                x: bx + bar_w + 6.0,
                y: y + FK * CAP_HEIGHT / 2.0,
                text: l,
                size: FK,
                color: Color::BLACK,
                anchor: Anchor::Start,
                rotate: false,
            });
        }
        if !self.colorbar_label.is_empty() {
            prims.push(Prim::Text {
                x: w - 12.0,
                y: py + ph / 2.0,
                text: self.colorbar_label.clone(),
                size: FL,
                color: Color::BLACK,
                anchor: Anchor::Middle,
                rotate: true,
            });
        }
        Ok(Scene {
            width: self.width,
            height: self.height,
            clip: None,
            prims,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::io::test_dir;
    use super::super::scene::{check_xml, png_size};
    use super::*;

    #[test]
    fn digitflip_layout_and_nan_cell() {
        let mut hm = Heatmap::digitflip("Success rate", "success rate", |n, r| {
            1.0 - (n * r) as f64 / 81.0
        });
        hm.values[2][4] = f64::NAN;
        let svg = hm.to_svg().unwrap();
        let counts = check_xml(&svg).unwrap();
        // background + 63 cells + 128 colour-bar strips + colour-bar frame
        assert_eq!(counts["rect"], 1 + 63 + 128 + 1);
        // cells + column + row labels + 2 axis labels + title + bar label + bar ticks 0..0.8
        assert_eq!(counts["text"], 63 + 9 + 7 + 2 + 1 + 1 + 5);
        assert_eq!(svg.matches(">n/a</text>").count(), 1);
        assert!(
            svg.contains(">0.95</text>"),
            "1 - 3/81 = 0.963 rounds to 0.96; 1 - 4/81 → 0.95"
        );
        let d = test_dir("heatmap");
        let (_, png) = hm.write(&d.join("hm")).unwrap();
        assert_eq!(png_size(&std::fs::read(png).unwrap()), Some((820, 560)));
    }

    #[test]
    fn state_space_and_decimals() {
        // 3 * 2^3 = 24
        assert!((digitflip_log10_state_space(3, 1) - 24f64.log10()).abs() < 1e-12);
        let mut hm = Heatmap::digitflip("var", "variance", |_, _| 0.0012);
        hm.values[0][0] = 0.004;
        assert_eq!(hm.cell_decimals(), 4);
        let hm = Heatmap::digitflip("log", "log10 |S|", digitflip_log10_state_space);
        assert_eq!(hm.cell_decimals(), 2); // max 9.95
    }

    #[test]
    fn all_missing_and_bad_shapes() {
        let hm = Heatmap::digitflip("nan", "", |_, _| f64::NAN);
        assert!(hm.to_png().is_ok());
        let mut bad = Heatmap::digitflip("bad", "", |_, _| 0.0);
        bad.values[1].pop();
        assert!(matches!(bad.to_svg(), Err(ReportError::Figure(_))));
        let empty = Heatmap::new("e", vec![], vec![], vec![]);
        assert!(matches!(empty.to_svg(), Err(ReportError::Empty(_))));
    }
}
