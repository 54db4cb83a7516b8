//! A tiny retained drawing model with two back ends: SVG text and a PNG rasterised with
//! `tiny-skia` (text from the embedded DejaVu Sans, outlined with `ttf-parser`).
//!
//! Coordinates are pixels, origin top-left, y down. Both back ends draw the same
//! primitives, so the SVG and the PNG of a figure agree.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ttf_parser::{Face, GlyphId};

use super::error::ReportError;
use super::io::write_atomic;

/// The embedded font (DejaVu Sans; licence in `DejaVuSans-LICENSE.txt`).
static FONT_BYTES: &[u8] = include_bytes!("DejaVuSans.ttf");
/// Font family written into SVG files (DejaVu Sans first: the metrics used for layout).
const SVG_FONT_FAMILY: &str = "DejaVu Sans, Verdana, Bitstream Vera Sans, sans-serif";

fn font() -> Option<&'static Face<'static>> {
    static FONT: OnceLock<Option<Face<'static>>> = OnceLock::new();
    FONT.get_or_init(|| Face::parse(FONT_BYTES, 0).ok())
        .as_ref()
}

/// Glyph of `c` (the `.notdef` box when the font lacks it).
fn glyph(f: &Face<'_>, c: char) -> GlyphId {
    f.glyph_index(c).unwrap_or(GlyphId(0))
}

/// Horizontal kerning between two glyphs from the `kern` table, in font units.
fn kern(f: &Face<'_>, a: GlyphId, b: GlyphId) -> f32 {
    let Some(table) = f.tables().kern else {
        return 0.0;
    };
    table
        .subtables
        .into_iter()
        .filter(|st| st.horizontal && !st.variable && !st.has_cross_stream)
        .find_map(|st| st.glyphs_kerning(a, b))
        .map_or(0.0, f32::from)
}

/// Pen positions (font units) of each glyph of `text` and the total advance.
fn layout(f: &Face<'_>, text: &str) -> (Vec<(GlyphId, f32)>, f32) {
    let mut out = Vec::with_capacity(text.len());
    let mut pen = 0.0f32;
    let mut prev: Option<GlyphId> = None;
    for c in text.chars() {
        let id = glyph(f, c);
        if let Some(p) = prev {
            pen += kern(f, p, id);
        }
        out.push((id, pen));
        pen += f32::from(f.glyph_hor_advance(id).unwrap_or(0));
        prev = Some(id);
    }
    (out, pen)
}

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Color {
    /// Red.
    pub r: u8,
    /// Green.
    pub g: u8,
    /// Blue.
    pub b: u8,
}

impl Color {
    /// A colour from its components.
    pub const fn rgb(r: u8, g: u8, b: u8) -> Self {
        Color { r, g, b }
    }
    /// Black.
    pub const BLACK: Color = Color::rgb(0, 0, 0);
    /// White.
    pub const WHITE: Color = Color::rgb(255, 255, 255);

    /// `#rrggbb`.
    pub fn hex(self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.r, self.g, self.b)
    }

    /// `t` of this colour mixed with `1 - t` of white (pgf/xcolor's `color!40` is
    /// `mix_white(0.4)`).
    pub fn mix_white(self, t: f32) -> Color {
        let m = |c: u8| (c as f32 * t + 255.0 * (1.0 - t)).round().clamp(0.0, 255.0) as u8;
        Color::rgb(m(self.r), m(self.g), m(self.b))
    }

    /// Linear interpolation between two colours.
    pub fn lerp(self, other: Color, t: f32) -> Color {
        let m = |a: u8, b: u8| {
            (a as f32 + (b as f32 - a as f32) * t)
                .round()
                .clamp(0.0, 255.0) as u8
        };
        Color::rgb(m(self.r, other.r), m(self.g, other.g), m(self.b, other.b))
    }

    /// Relative luminance in `[0, 1]` (Rec. 709 weights on sRGB values; good enough to
    /// pick black or white text).
    pub fn luminance(self) -> f32 {
        (0.2126 * self.r as f32 + 0.7152 * self.g as f32 + 0.0722 * self.b as f32) / 255.0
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

/// Horizontal text anchor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Anchor {
    Start,
    Middle,
    End,
}

/// A drawing primitive.
#[derive(Debug, Clone)]
pub(super) enum Prim {
    /// Axis-aligned rectangle.
    Rect {
        x: f32,
        y: f32,
        w: f32,
        h: f32,
        fill: Option<(Color, f32)>,
        stroke: Option<(Color, f32)>,
    },
    /// Open polyline.
    Line {
        pts: Vec<(f32, f32)>,
        color: Color,
        width: f32,
        class: &'static str,
        clip: bool,
    },
    /// Filled closed polygon.
    Polygon {
        pts: Vec<(f32, f32)>,
        color: Color,
        opacity: f32,
        class: &'static str,
        clip: bool,
    },
    /// Filled circle.
    Circle {
        cx: f32,
        cy: f32,
        r: f32,
        color: Color,
        clip: bool,
    },
    /// Text; `y` is the baseline; `rotate` turns it by -90° around `(x, y)`.
    Text {
        x: f32,
        y: f32,
        text: String,
        size: f32,
        color: Color,
        anchor: Anchor,
        rotate: bool,
    },
}

/// A complete figure: size, optional clip rectangle for data primitives, primitives in
/// paint order.
#[derive(Debug, Clone)]
pub(super) struct Scene {
    pub width: u32,
    pub height: u32,
    pub clip: Option<(f32, f32, f32, f32)>,
    pub prims: Vec<Prim>,
}

/// Advance width of `text` at font size `size` (em size in pixels), with kerning.
pub(super) fn text_width(text: &str, size: f32) -> f32 {
    let Some(f) = font() else {
        return 0.6 * size * text.chars().count() as f32;
    };
    layout(f, text).1 * size / f32::from(f.units_per_em())
}

/// Height of capital letters relative to the em size (DejaVu Sans: 0.729).
pub(super) const CAP_HEIGHT: f32 = 0.73;

fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c => o.push(c),
        }
    }
    o
}

fn path_d(pts: &[(f32, f32)], close: bool) -> String {
    let mut d = String::with_capacity(pts.len() * 16);
    for (i, (x, y)) in pts.iter().enumerate() {
        let _ = write!(d, "{}{:.2},{:.2}", if i == 0 { "M" } else { " L" }, x, y);
    }
    if close {
        d.push_str(" Z");
    }
    d
}

impl Scene {
    /// The SVG document.
    pub fn to_svg(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<?xml version="1.0" encoding="UTF-8"?>
<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="{SVG_FONT_FAMILY}">"#,
            w = self.width,
            h = self.height
        );
        if let Some((x, y, w, h)) = self.clip {
            let _ = writeln!(
                s,
                r#"<defs><clipPath id="plot-area"><rect x="{x:.2}" y="{y:.2}" width="{w:.2}" height="{h:.2}"/></clipPath></defs>"#
            );
        }
        let clip_attr = |clip: bool| {
            if clip && self.clip.is_some() {
                r#" clip-path="url(#plot-area)""#
            } else {
                ""
            }
        };
        for p in &self.prims {
            match p {
                Prim::Rect {
                    x,
                    y,
                    w,
                    h,
                    fill,
                    stroke,
                } => {
                    let fill_s = match fill {
                        Some((c, o)) if *o < 1.0 => {
                            format!(r#"fill="{}" fill-opacity="{o:.3}""#, c.hex())
                        }
                        Some((c, _)) => format!(r#"fill="{}""#, c.hex()),
                        None => r#"fill="none""#.to_string(),
                    };
                    let stroke_s = match stroke {
                        Some((c, w)) => format!(r#" stroke="{}" stroke-width="{w:.2}""#, c.hex()),
                        None => String::new(),
                    };
                    let _ = writeln!(
                        s,
                        r#"<rect x="{x:.2}" y="{y:.2}" width="{w:.2}" height="{h:.2}" {fill_s}{stroke_s}/>"#
                    );
                }
                Prim::Line {
                    pts,
                    color,
                    width,
                    class,
                    clip,
                } => {
                    let _ = writeln!(
                        s,
                        r#"<path class="{class}" d="{}" fill="none" stroke="{}" stroke-width="{width:.2}" stroke-linejoin="round" stroke-linecap="round"{}/>"#,
                        path_d(pts, false),
                        color.hex(),
                        clip_attr(*clip)
                    );
                }
                Prim::Polygon {
                    pts,
                    color,
                    opacity,
                    class,
                    clip,
                } => {
                    let _ = writeln!(
                        s,
                        r#"<path class="{class}" d="{}" fill="{}" fill-opacity="{opacity:.3}" stroke="none"{}/>"#,
                        path_d(pts, true),
                        color.hex(),
                        clip_attr(*clip)
                    );
                }
                Prim::Circle {
                    cx,
                    cy,
                    r,
                    color,
                    clip,
                } => {
                    let _ = writeln!(
                        s,
                        r#"<circle cx="{cx:.2}" cy="{cy:.2}" r="{r:.2}" fill="{}"{}/>"#,
                        color.hex(),
                        clip_attr(*clip)
                    );
                }
                Prim::Text {
                    x,
                    y,
                    text,
                    size,
                    color,
                    anchor,
                    rotate,
                } => {
                    let a = match anchor {
                        Anchor::Start => "start",
                        Anchor::Middle => "middle",
                        Anchor::End => "end",
                    };
                    let rot = if *rotate {
                        format!(r#" transform="rotate(-90 {x:.2} {y:.2})""#)
                    } else {
                        String::new()
                    };
                    let _ = writeln!(
                        s,
                        r#"<text x="{x:.2}" y="{y:.2}" font-size="{size:.1}" fill="{}" text-anchor="{a}"{rot}>{}</text>"#,
                        color.hex(),
                        esc(text)
                    );
                }
            }
        }
        s.push_str("</svg>\n");
        s
    }

    /// Rasterises the scene into PNG bytes of exactly `width × height` pixels.
    pub fn to_png(&self) -> Result<Vec<u8>, String> {
        use tiny_skia::{FillRule, Mask, Paint, PathBuilder, Pixmap, Stroke, Transform};

        let mut pm = Pixmap::new(self.width, self.height)
            .ok_or_else(|| format!("cannot allocate a {}x{} pixmap", self.width, self.height))?;
        pm.fill(tiny_skia::Color::WHITE);
        let mask = match self.clip {
            Some((x, y, w, h)) => {
                let mut m =
                    Mask::new(self.width, self.height).ok_or("cannot allocate clip mask")?;
                if let Some(r) = tiny_skia::Rect::from_xywh(x, y, w, h) {
                    m.fill_path(
                        &PathBuilder::from_rect(r),
                        FillRule::Winding,
                        true,
                        Transform::identity(),
                    );
                }
                Some(m)
            }
            None => None,
        };
        let paint_of = |c: Color, a: f32| {
            let mut p = Paint::default();
            p.set_color_rgba8(c.r, c.g, c.b, (a.clamp(0.0, 1.0) * 255.0).round() as u8);
            p.anti_alias = true;
            p
        };
        let poly = |pts: &[(f32, f32)], close: bool| {
            let mut pb = PathBuilder::new();
            for (i, &(x, y)) in pts.iter().enumerate() {
                if i == 0 {
                    pb.move_to(x, y);
                } else {
                    pb.line_to(x, y);
                }
            }
            if close {
                pb.close();
            }
            pb.finish()
        };
        let m = |clip: bool| if clip { mask.as_ref() } else { None };
        for p in &self.prims {
            match p {
                Prim::Rect {
                    x,
                    y,
                    w,
                    h,
                    fill,
                    stroke,
                } => {
                    let Some(r) = tiny_skia::Rect::from_xywh(*x, *y, w.max(0.01), h.max(0.01))
                    else {
                        continue;
                    };
                    let path = PathBuilder::from_rect(r);
                    if let Some((c, o)) = fill {
                        pm.fill_path(
                            &path,
                            &paint_of(*c, *o),
                            FillRule::Winding,
                            Transform::identity(),
                            None,
                        );
                    }
                    if let Some((c, sw)) = stroke {
                        let st = Stroke {
                            width: *sw,
                            ..Stroke::default()
                        };
                        pm.stroke_path(&path, &paint_of(*c, 1.0), &st, Transform::identity(), None);
                    }
                }
                Prim::Line {
                    pts,
                    color,
                    width,
                    clip,
                    ..
                } => {
                    if let Some(path) = poly(pts, false) {
                        let st = Stroke {
                            width: *width,
                            line_cap: tiny_skia::LineCap::Round,
                            line_join: tiny_skia::LineJoin::Round,
                            ..Stroke::default()
                        };
                        pm.stroke_path(
                            &path,
                            &paint_of(*color, 1.0),
                            &st,
                            Transform::identity(),
                            m(*clip),
                        );
                    }
                }
                Prim::Polygon {
                    pts,
                    color,
                    opacity,
                    clip,
                    ..
                } => {
                    if let Some(path) = poly(pts, true) {
                        pm.fill_path(
                            &path,
                            &paint_of(*color, *opacity),
                            FillRule::Winding,
                            Transform::identity(),
                            m(*clip),
                        );
                    }
                }
                Prim::Circle {
                    cx,
                    cy,
                    r,
                    color,
                    clip,
                } => {
                    if let Some(path) = PathBuilder::from_circle(*cx, *cy, *r) {
                        pm.fill_path(
                            &path,
                            &paint_of(*color, 1.0),
                            FillRule::Winding,
                            Transform::identity(),
                            m(*clip),
                        );
                    }
                }
                Prim::Text {
                    x,
                    y,
                    text,
                    size,
                    color,
                    anchor,
                    rotate,
                } => {
                    let f = font().ok_or("embedded font failed to load")?;
                    let w = text_width(text, *size);
                    let x0 = match anchor {
                        Anchor::Start => 0.0,
                        Anchor::Middle => -w / 2.0,
                        Anchor::End => -w,
                    };
                    let Some(path) = text_path(f, text, *size, x0) else {
                        continue;
                    };
                    let mut tr = Transform::from_translate(*x, *y);
                    if *rotate {
                        tr = tr.pre_concat(Transform::from_rotate(-90.0));
                    }
                    pm.fill_path(&path, &paint_of(*color, 1.0), FillRule::Winding, tr, None);
                }
            }
        }
        pm.encode_png().map_err(|e| format!("PNG encoding: {e}"))
    }
}

/// Outline of `text` at em size `size`, baseline at y = 0, starting at x = `x0`.
fn text_path(f: &Face<'_>, text: &str, size: f32, x0: f32) -> Option<tiny_skia::Path> {
    struct Builder {
        pb: tiny_skia::PathBuilder,
        s: f32,
        dx: f32,
    }
    impl Builder {
        fn p(&self, x: f32, y: f32) -> (f32, f32) {
            (self.dx + x * self.s, -y * self.s)
        }
    }
    impl ttf_parser::OutlineBuilder for Builder {
        fn move_to(&mut self, x: f32, y: f32) {
            let (x, y) = self.p(x, y);
            self.pb.move_to(x, y);
        }
        fn line_to(&mut self, x: f32, y: f32) {
            let (x, y) = self.p(x, y);
            self.pb.line_to(x, y);
        }
        fn quad_to(&mut self, x1: f32, y1: f32, x: f32, y: f32) {
            let (x1, y1) = self.p(x1, y1);
            let (x, y) = self.p(x, y);
            self.pb.quad_to(x1, y1, x, y);
        }
        fn curve_to(&mut self, x1: f32, y1: f32, x2: f32, y2: f32, x: f32, y: f32) {
            let (x1, y1) = self.p(x1, y1);
            let (x2, y2) = self.p(x2, y2);
            let (x, y) = self.p(x, y);
            self.pb.cubic_to(x1, y1, x2, y2, x, y);
        }
        fn close(&mut self) {
            self.pb.close();
        }
    }
    let s = size / f32::from(f.units_per_em());
    let mut b = Builder {
        pb: tiny_skia::PathBuilder::new(),
        s,
        dx: 0.0,
    };
    for (id, pen) in layout(f, text).0 {
        b.dx = x0 + pen * s;
        let _ = f.outline_glyph(id, &mut b);
    }
    b.pb.finish()
}

/// Width and height stored in a PNG's IHDR chunk, if `bytes` is a PNG.
#[cfg(test)]
pub(super) fn png_size(bytes: &[u8]) -> Option<(u32, u32)> {
    const SIG: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    if bytes.len() < 24 || bytes[..8] != SIG || &bytes[12..16] != b"IHDR" {
        return None;
    }
    let w = u32::from_be_bytes(bytes[16..20].try_into().ok()?);
    let h = u32::from_be_bytes(bytes[20..24].try_into().ok()?);
    Some((w, h))
}

/// A minimal well-formedness check of the XML we write: every start tag is closed in
/// order (self-closing tags allowed), attribute quotes balance, one root `<svg>`.
/// Returns the number of elements with each tag name.
#[cfg(test)]
pub(super) fn check_xml(doc: &str) -> Result<std::collections::BTreeMap<String, usize>, String> {
    let mut counts = std::collections::BTreeMap::new();
    let mut stack: Vec<String> = Vec::new();
    let mut rest = doc;
    let mut roots = 0;
    while let Some(i) = rest.find('<') {
        let text = &rest[..i];
        if text.contains('>') {
            return Err(format!("stray '>' in text {text:?}"));
        }
        rest = &rest[i + 1..];
        let j = rest.find('>').ok_or("unterminated tag")?;
        let tag = &rest[..j];
        rest = &rest[j + 1..];
        if tag.starts_with('?') || tag.starts_with('!') {
            continue;
        }
        if !tag.matches('"').count().is_multiple_of(2) {
            return Err(format!("unbalanced quotes in <{tag}>"));
        }
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack.pop().ok_or(format!("close </{name}> without open"))?;
            if open != name.trim() {
                return Err(format!("</{name}> closes <{open}>"));
            }
            continue;
        }
        let name: String = tag
            .chars()
            .take_while(|c| !c.is_whitespace() && *c != '/')
            .collect();
        if stack.is_empty() {
            roots += 1;
        }
        *counts.entry(name.clone()).or_insert(0) += 1;
        if !tag.ends_with('/') {
            stack.push(name);
        }
    }
    if !stack.is_empty() {
        return Err(format!("unclosed elements {stack:?}"));
    }
    if roots != 1 || counts.get("svg") != Some(&1) {
        return Err("expected exactly one <svg> root".into());
    }
    Ok(counts)
}

/// The x label centred under the plot area `(x, y, width, height)` and the y label rotated
/// along its left edge, in a figure `height` pixels tall; empty labels are left out.
pub(super) fn push_axis_labels(
    prims: &mut Vec<Prim>,
    x_label: &str,
    y_label: &str,
    (px, py, pw, ph): (f32, f32, f32, f32),
    height: f32,
    size: f32,
) {
    let label = |x, y, text: &str, rotate| Prim::Text {
        x,
        y,
        text: text.to_string(),
        size,
        color: Color::BLACK,
        anchor: Anchor::Middle,
        rotate,
    };
    if !x_label.is_empty() {
        prims.push(label(px + pw / 2.0, height - 12.0, x_label, false));
    }
    if !y_label.is_empty() {
        prims.push(label(
            12.0 + size * CAP_HEIGHT + 2.0,
            py + ph / 2.0,
            y_label,
            true,
        ));
    }
}

/// The file side of every figure type: PNG bytes and atomic writes from one built scene.
impl Scene {
    /// PNG bytes; a rendering error names `path` (empty when no file is involved).
    pub(super) fn png_for(&self, path: &Path) -> Result<Vec<u8>, ReportError> {
        self.to_png().map_err(|msg| ReportError::Render {
            path: path.to_path_buf(),
            msg,
        })
    }

    /// Writes the SVG atomically.
    pub(super) fn write_svg_file(&self, path: &Path) -> Result<(), ReportError> {
        write_atomic(path, self.to_svg().as_bytes())
    }

    /// Writes the PNG atomically.
    pub(super) fn write_png_file(&self, path: &Path) -> Result<(), ReportError> {
        write_atomic(path, &self.png_for(path)?)
    }

    /// Writes `<stem>.svg` and `<stem>.png` (the extension of `stem`, if any, is replaced)
    /// and returns both paths.
    pub(super) fn write_both(&self, stem: &Path) -> Result<(PathBuf, PathBuf), ReportError> {
        let svg = stem.with_extension("svg");
        let png = stem.with_extension("png");
        self.write_svg_file(&svg)?;
        self.write_png_file(&png)?;
        Ok((svg, png))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn font_loads_and_measures() {
        assert!(font().is_some());
        let w = text_width("HER", 12.0);
        assert!(w > 15.0 && w < 30.0, "{w}");
        assert!(text_width("0.5", 12.0) < text_width("0.55", 12.0));
        // DejaVu Sans kerns "AV" (kern table): narrower than "A" + "V".
        assert!(text_width("AV", 12.0) < text_width("A", 12.0) + text_width("V", 12.0));
        assert!(text_path(font().unwrap(), "Ag", 12.0, 0.0).is_some());
    }

    #[test]
    fn scene_renders_both_backends() {
        let sc = Scene {
            width: 120,
            height: 60,
            clip: Some((10.0, 10.0, 100.0, 40.0)),
            prims: vec![
                Prim::Rect {
                    x: 0.0,
                    y: 0.0,
                    w: 120.0,
                    h: 60.0,
                    fill: Some((Color::WHITE, 1.0)),
                    stroke: None,
                },
                Prim::Line {
                    pts: vec![(0.0, 0.0), (120.0, 60.0)],
                    color: PAPER_COLORS[0],
                    width: 2.0,
                    class: "series-line",
                    clip: true,
                },
                Prim::Text {
                    x: 60.0,
                    y: 30.0,
                    text: "a<b & \"c\"".into(),
                    size: 12.0,
                    color: Color::BLACK,
                    anchor: Anchor::Middle,
                    rotate: true,
                },
            ],
        };
        let svg = sc.to_svg();
        let counts = check_xml(&svg).unwrap();
        assert_eq!(counts["path"], 1);
        assert!(svg.contains("a&lt;b &amp; &quot;c&quot;"));
        let png = sc.to_png().unwrap();
        assert_eq!(png_size(&png), Some((120, 60)));
    }

    #[test]
    fn xml_checker_rejects_broken() {
        assert!(check_xml("<svg><g></svg>").is_err());
        assert!(check_xml("<svg a=\"1></svg>").is_err());
        assert!(check_xml("<svg/><svg/>").is_err());
    }
}
