//! What every figure shares: colours, the embedded font, and the two `plotters` back ends
//! (SVG text; PNG from the bitmap back end, encoded with `png`).
//!
//! The font is DejaVu Sans, embedded and registered with `plotters`' `ab_glyph` font
//! table, so text is measured the same for both back ends and the PNG looks the same on
//! every machine, with or without system fonts.

use std::path::{Path, PathBuf};
use std::sync::Once;

use ab_glyph::{Font, FontRef, ScaleFont, point};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::{
    BitMapBackend, Cartesian2d, ChartBuilder, ChartContext, DrawingArea, DrawingBackend, FontStyle,
    IntoDrawingArea, RGBColor, Rectangle, SVGBackend, ShapeStyle, TextStyle,
};
use plotters::style::Color as _;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters_backend::{BackendColor, BackendCoord, BackendTextStyle, DrawingErrorKind};

use crate::output::{ReportError, write_atomic};

/// The embedded font (DejaVu Sans; licence in `DejaVuSans-LICENSE.txt`).
static FONT_BYTES: &[u8] = include_bytes!("DejaVuSans.ttf");
/// The name the font is registered under; SVG files carry it as their font list.
const FAMILY: &str = "DejaVu Sans, Verdana, Bitstream Vera Sans, sans-serif";

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Color {
    pub r: u8,
    pub g: u8,
    pub b: u8,
}

impl Color {
    pub const fn rgb(r: u8, g: u8, b: u8) -> Self {
        Color { r, g, b }
    }
    pub const BLACK: Color = Color::rgb(0, 0, 0);
    pub const WHITE: Color = Color::rgb(255, 255, 255);

    /// `#rrggbb`.
    pub fn hex(self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.r, self.g, self.b)
    }

    /// `t` of this colour mixed with `1 - t` of white (xcolor's `color!40` is
    /// `mix_white(0.4)`).
    pub fn mix_white(self, t: f32) -> Color {
        self.lerp(Color::WHITE, 1.0 - t)
    }

    /// Linear interpolation between two colours.
    pub fn lerp(self, other: Color, t: f32) -> Color {
        let m = |a: u8, b: u8| {
            (a as f32 + (b as f32 - a as f32) * t)
                .round()
                .clamp(0.0, 255.0)
        };
        Color::rgb(
            m(self.r, other.r) as u8,
            m(self.g, other.g) as u8,
            m(self.b, other.b) as u8,
        )
    }

    /// Relative luminance in `[0, 1]` (Rec. 709 weights on sRGB values; enough to pick
    /// black or white text).
    pub fn luminance(self) -> f32 {
        (0.2126 * self.r as f32 + 0.7152 * self.g as f32 + 0.0722 * self.b as f32) / 255.0
    }

    pub(super) fn plotters(self) -> RGBColor {
        RGBColor(self.r, self.g, self.b)
    }

    /// A fill of this colour at opacity `alpha`.
    pub(super) fn fill(self, alpha: f64) -> ShapeStyle {
        self.plotters().mix(alpha).filled()
    }

    /// A `width` pixels wide stroke of this colour.
    pub(super) fn stroke(self, width: u32) -> ShapeStyle {
        self.plotters().stroke_width(width)
    }

    /// Text of this colour in the embedded font; `size` is `plotters`' font size (the SVG
    /// font size is `size / 1.24`).
    pub(super) fn text(self, size: f64) -> TextStyle<'static> {
        static REGISTER: Once = Once::new();
        // A font that fails to register shows up as a rendering error when text is drawn.
        REGISTER.call_once(|| {
            let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT_BYTES);
        });
        let mut style = TextStyle::from((FAMILY, size));
        style.color = self.plotters().to_backend_color();
        style
    }
}

/// The paper's series colours, in the order its figures use them (pgfplots/xcolor
/// `blue`, `orange`, `red`, then `green!60!black`, `violet`, `brown`, `cyan!70!black`,
/// `magenta`, `gray`, `black`).
pub const PAPER_COLORS: [Color; 10] = [
    Color::rgb(0, 0, 255),
    Color::rgb(255, 128, 0),
    Color::rgb(255, 0, 0),
    Color::rgb(0, 153, 0),
    Color::rgb(128, 0, 128),
    Color::rgb(191, 128, 64),
    Color::rgb(0, 179, 179),
    Color::rgb(255, 0, 255),
    Color::rgb(128, 128, 128),
    Color::rgb(0, 0, 0),
];

/// `plotters` font sizes: the SVG em is `size / 1.24` (17, 15 and 13 px).
pub(super) const FONT_TITLE: f64 = 21.0;
pub(super) const FONT_LABEL: f64 = 18.5;
pub(super) const FONT_TICK: f64 = 16.0;
/// Axes, ticks and frames.
pub(super) const FRAME: Color = Color::rgb(40, 40, 40);
/// Space between the figure's edge and its labels.
pub(super) const MARGIN: i32 = 10;
/// The heights of a title's and an axis description's areas.
const TITLE_AREA: i32 = FONT_TITLE as i32 + 20;
const LABEL_AREA: i32 = FONT_LABEL as i32 + 4;

/// The width of `text` at font size `size`, in pixels.
pub(super) fn text_width<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    text: &str,
    size: f64,
) -> i32 {
    let size = root.estimate_text_size(text, &Color::BLACK.text(size));
    size.map_or(0, |(w, _)| w as i32)
}

/// The top margin and the left and bottom label areas of a plot with `title`, y tick
/// labels up to `tick_w` wide and the axis descriptions `x_label` and `y_label`.
pub(super) fn label_areas(
    title: &str,
    x_label: &str,
    y_label: &str,
    tick_w: Option<i32>,
) -> (i32, i32, i32) {
    let desc = |s: &str| if s.is_empty() { 0 } else { LABEL_AREA };
    let top = if title.is_empty() { 14 } else { TITLE_AREA };
    let left = tick_w.unwrap_or(0) + 12 + desc(y_label);
    (top, left, FONT_TICK as i32 + 12 + desc(x_label))
}

/// The chart of a figure's plot area over `x` × `y`, on `root` cleared to white: the
/// label areas `left` and `bottom`, and `top` and `right` (each plus [`MARGIN`]) around it.
pub(super) fn plot_area<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    (top, left, bottom, right): (i32, i32, i32, i32),
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>, ReportError> {
    root.fill(&Color::WHITE.plotters())?;
    let mut chart = ChartBuilder::on(root);
    chart.margin_top(top).margin_bottom(MARGIN);
    chart.margin_left(MARGIN).margin_right(MARGIN + right);
    chart.x_label_area_size(bottom).y_label_area_size(left);
    Ok(chart.build_cartesian_2d(x, y)?)
}

/// Draws `title` (if any) at the top, centred on `x`.
pub(super) fn draw_title<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    x: i32,
) -> Result<(), ReportError> {
    if !title.is_empty() {
        let centred = Pos::new(HPos::Center, VPos::Top);
        root.draw_text(title, &Color::BLACK.text(FONT_TITLE).pos(centred), (x, 12))?;
    }
    Ok(())
}

/// Draws a legend's box (white at `opacity`, grey frame) over `corners` and returns the
/// style of its entries' text: tick size, left-aligned, vertically centred.
pub(super) fn legend_box<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    corners: [(i32, i32); 2],
    opacity: f64,
) -> Result<TextStyle<'static>, ReportError> {
    root.draw(&Rectangle::new(corners, Color::WHITE.fill(opacity)))?;
    root.draw(&Rectangle::new(
        corners,
        Color::rgb(170, 170, 170).stroke(1),
    ))?;
    Ok(Color::BLACK
        .text(FONT_TICK)
        .pos(Pos::new(HPos::Left, VPos::Center)))
}

/// A figure that draws itself on either back end, and its SVG and PNG documents and files
/// (written atomically).
pub trait Figure: Sized {
    /// Width and height in pixels.
    fn size(&self) -> (u32, u32);
    /// Checks the figure and draws it on `root`, which has [`Figure::size`].
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), ReportError>;

    /// The SVG document.
    fn to_svg(&self) -> Result<String, ReportError> {
        let size = checked_size(self)?;
        let mut out = String::new();
        let root = SVGBackend::with_string(&mut out, size).into_drawing_area();
        self.draw(&root)?;
        root.present()?;
        drop(root);
        Ok(out)
    }
    /// PNG bytes, exactly `width × height` pixels.
    fn to_png(&self) -> Result<Vec<u8>, ReportError> {
        let (rgb, (w, h)) = (rgb(self)?, self.size());
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, w, h);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let written = encoder
            .write_header()
            .and_then(|mut writer| writer.write_image_data(&rgb));
        written.map_err(|e| ReportError::render(Path::new(""), format!("PNG encoding: {e}")))?;
        Ok(out)
    }
    /// Writes the SVG atomically.
    fn write_svg(&self, path: &Path) -> Result<(), ReportError> {
        write_atomic(path, self.to_svg()?.as_bytes())
    }
    /// Writes the PNG atomically; a rendering error names `path`.
    fn write_png(&self, path: &Path) -> Result<(), ReportError> {
        write_atomic(path, &self.to_png().map_err(|e| e.at(path))?)
    }
    /// Writes `<stem>.svg` and `<stem>.png` (the extension of `stem`, if any, is replaced)
    /// and returns both paths.
    fn write(&self, stem: &Path) -> Result<(PathBuf, PathBuf), ReportError> {
        let (svg, png) = (stem.with_extension("svg"), stem.with_extension("png"));
        self.write_svg(&svg)?;
        self.write_png(&png)?;
        Ok((svg, png))
    }
}

fn checked_size(fig: &impl Figure) -> Result<(u32, u32), ReportError> {
    let (w, h) = fig.size();
    if !(200..=20000).contains(&w) || !(150..=20000).contains(&h) {
        let limits = "200..=20000 x 150..=20000";
        return Err(ReportError::Figure(format!(
            "size {w}x{h} out of range ({limits})"
        )));
    }
    Ok((w, h))
}

/// The RGB pixels of `fig`, row by row.
pub(super) fn rgb(fig: &impl Figure) -> Result<Vec<u8>, ReportError> {
    let (w, h) = checked_size(fig)?;
    let mut rgb = vec![0u8; 3 * w as usize * h as usize];
    let root = Bitmap(BitMapBackend::with_buffer(&mut rgb, (w, h))).into_drawing_area();
    fig.draw(&root)?;
    root.present()?;
    drop(root);
    Ok(rgb)
}

/// `plotters`' bitmap back end with its own text drawing: `plotters`' `ab_glyph` text
/// puts every glyph on a whole pixel and drops its left side bearing (so "Tr" overlaps);
/// here glyphs sit at their sub-pixel pen positions, sized and anchored as in the SVG.
struct Bitmap<'a>(BitMapBackend<'a>);

type BitmapError = <BitMapBackend<'static> as DrawingBackend>::ErrorType;
type DrawResult = Result<(), DrawingErrorKind<BitmapError>>;

impl DrawingBackend for Bitmap<'_> {
    type ErrorType = BitmapError;
    fn get_size(&self) -> (u32, u32) {
        self.0.get_size()
    }
    fn ensure_prepared(&mut self) -> DrawResult {
        self.0.ensure_prepared()
    }
    fn present(&mut self) -> DrawResult {
        self.0.present()
    }
    fn draw_pixel(&mut self, point: BackendCoord, color: BackendColor) -> DrawResult {
        self.0.draw_pixel(point, color)
    }
    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        at: BackendCoord,
    ) -> DrawResult {
        let font = FontRef::try_from_slice(FONT_BYTES)
            .map_err(|e| DrawingErrorKind::FontError(Box::new(e)))?;
        // The SVG's font size is `size / 1.24` (an em); ab_glyph scales by line height.
        let em = style.size() as f32 / 1.24;
        let font =
            font.as_scaled(em * font.height_unscaled() / font.units_per_em().unwrap_or(2048.0));
        let (mut pen, mut prev, mut glyphs) = (0.0, None, Vec::new());
        for c in text.chars() {
            let id = font.glyph_id(c);
            pen += prev.map_or(0.0, |p| font.kern(p, id));
            glyphs.push((id, pen));
            pen += font.h_advance(id);
            prev = Some(id);
        }
        let dx = match style.anchor().h_pos {
            HPos::Left => 0.0,
            HPos::Center => -pen / 2.0,
            HPos::Right => -pen,
        };
        // Baseline offsets of the SVG back end's `dy` (0.76 em, ±0.5 ex).
        let dy = match style.anchor().v_pos {
            VPos::Top => 0.76 * em,
            VPos::Center => 0.27 * em,
            VPos::Bottom => -0.27 * em,
        };
        let (color, turn) = (style.color(), style.transform());
        for (id, x) in glyphs {
            let glyph = id.with_scale_and_position(font.scale(), point(dx + x, dy));
            let Some(outline) = font.outline_glyph(glyph) else {
                continue;
            };
            let min = outline.px_bounds().min;
            let mut result = Ok(());
            outline.draw(|x, y, coverage| {
                let (x, y) = turn.transform(min.x as i32 + x as i32, min.y as i32 + y as i32);
                if result.is_ok() {
                    result = self
                        .0
                        .draw_pixel((at.0 + x, at.1 + y), color.mix(coverage.into()));
                }
            });
            result?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_text_sits_where_the_svg_puts_it() {
        let (mut svg, mut rgb) = (String::new(), vec![255u8; 3 * 200 * 100]);
        let root = SVGBackend::with_string(&mut svg, (200, 100)).into_drawing_area();
        let style = Color::BLACK.text(40.0).pos(Pos::new(HPos::Left, VPos::Top));
        let measured = root.estimate_text_size("HET", &style).unwrap().0 as usize;
        // DejaVu Sans advances H + E + T = 1.99 em; plotters measures at an em of 40 / 1.164.
        assert!((64..=72).contains(&measured), "{measured}");
        let png = Bitmap(BitMapBackend::with_buffer(&mut rgb, (200, 100))).into_drawing_area();
        png.draw_text("HET", &style, (10, 10)).unwrap();
        drop(png);
        let ink: Vec<(usize, usize)> = (0..200 * 100)
            .filter(|i| rgb[3 * i] < 128)
            .map(|i| (i % 200, i / 200))
            .collect();
        let span = |f: fn(&(usize, usize)) -> usize| {
            (
                ink.iter().map(f).min().unwrap(),
                ink.iter().map(f).max().unwrap(),
            )
        };
        let ((x0, x1), (y0, y1)) = (span(|p| p.0), span(|p| p.1));
        // The em is 40 / 1.24 = 32.3 px: "H" starts 0.1 em right of the pen, the caps are
        // 0.73 em tall and stand on the baseline 0.76 em below the anchor, as in the SVG.
        assert!(
            (12..=15).contains(&x0) && (68..=77).contains(&x1),
            "{x0}..{x1}"
        );
        assert!(
            (9..=13).contains(&y0) && (33..=35).contains(&y1),
            "{y0}..{y1}"
        );
    }

    #[test]
    fn colours_mix() {
        assert_eq!(PAPER_COLORS[0].mix_white(0.4), Color::rgb(153, 153, 255));
        assert_eq!(Color::rgb(255, 128, 0).hex(), "#ff8000");
        assert!(Color::BLACK.luminance() < 0.5 && Color::WHITE.luminance() > 0.5);
    }
}
