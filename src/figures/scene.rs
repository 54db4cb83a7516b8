//! A top-down picture of a planar scene (CLEVR-Play's table): discs to scale, a goal mark
//! with its success ring, the walls, a dashed box and optional paths, in metres with
//! equal scales on both axes. A pure function of positions: the caller reads them from an
//! env (`igoal render clevr-play`).

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::{Circle, DrawingArea, DrawingBackend, PathElement, Rectangle, Text};
use plotters::style::Color as _;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::figure::{
    Color, FONT_LABEL, FONT_TICK, FRAME, Figure, MARGIN, draw_title, label_areas, legend_box,
    plot_area, text_width,
};
use super::line::fmt_tick;
use crate::output::ReportError;

/// An axis-aligned box, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// `(min, max)` x.
    pub x: (f64, f64),
    /// `(min, max)` y.
    pub y: (f64, f64),
}

impl Bounds {
    pub const fn new(x: (f64, f64), y: (f64, f64)) -> Self {
        Bounds { x, y }
    }

    /// This box grown by `by` on every side.
    pub fn grown(self, by: f64) -> Bounds {
        Bounds::new(
            (self.x.0 - by, self.x.1 + by),
            (self.y.0 - by, self.y.1 + by),
        )
    }

    fn is_valid(self) -> bool {
        [self.x.0, self.x.1, self.y.0, self.y.1]
            .iter()
            .all(|v| v.is_finite())
            && self.x.1 > self.x.0
            && self.y.1 > self.y.0
    }
}

/// Where a disc's label goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiscLabel {
    /// Written in the disc (shrunk to fit).
    Inside,
    /// A legend entry.
    Legend,
    /// Nowhere.
    None,
}

/// A disc of the scene (a sphere seen from above, the player).
#[derive(Debug, Clone, PartialEq)]
pub struct Disc {
    pub label: String,
    pub label_at: DiscLabel,
    /// Centre `(x, y)`, metres.
    pub center: [f64; 2],
    /// Radius, metres.
    pub radius: f64,
    pub color: Color,
    /// 1 = solid; less for a ghost (e.g. where a sphere started).
    pub opacity: f64,
}

impl Disc {
    /// A solid disc.
    pub fn new(label: impl Into<String>, center: [f64; 2], radius: f64, color: Color) -> Self {
        Disc {
            label: label.into(),
            label_at: DiscLabel::Inside,
            center,
            radius,
            color,
            opacity: 1.0,
        }
    }
}

/// A goal point with its success disc.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalMark {
    /// Legend text (empty: no entry).
    pub label: String,
    pub center: [f64; 2],
    /// The success radius, metres (drawn as a ring; 0: none).
    pub radius: f64,
    pub color: Color,
}

/// A polyline (a trajectory), with a dot at every point.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenePath {
    /// Legend text (empty: no entry).
    pub label: String,
    pub points: Vec<[f64; 2]>,
    pub color: Color,
}

/// The picture: `walls` (the inner faces; the table inside them is shaded, the walls
/// drawn as a band outside), an optional dashed `arena` box, `discs` in order, the goal
/// and the paths on top, a legend on the right.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneFigure {
    /// Title above the scene (empty: none).
    pub title: String,
    /// The walls' inner faces.
    pub walls: Bounds,
    /// Legend text of the walls (empty: no entry).
    pub walls_label: String,
    /// A box drawn dashed (e.g. where sphere centres and goals may lie).
    pub arena: Option<(Bounds, String)>,
    pub discs: Vec<Disc>,
    pub goal: Option<GoalMark>,
    pub paths: Vec<ScenePath>,
    /// Lines of text under the legend's entries (e.g. facts about the scene).
    pub notes: Vec<String>,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// The table's colour (`kernels/scene.xml`: 0.8 0.75 0.7), lightened.
const TABLE: Color = Color::rgb(204, 191, 179);
/// The walls' band.
const WALL: Color = Color::rgb(90, 84, 78);
/// Thickness of the walls' band, metres.
const WALL_BAND: f64 = 0.03;
/// Empty space around the walls' band, metres.
const VIEW_MARGIN: f64 = 0.04;
const LEGEND_ROW: i32 = 26;
/// Grid lines, lighter than the line figures' (the table shows through).
const GRID: Color = Color::rgb(232, 232, 232);
/// Notes wrap at this width or the other entries', whichever is wider, in pixels.
const NOTE_W: i32 = 260;
/// Space for a legend entry's symbol.
const SYMBOL_W: i32 = 34;

impl SceneFigure {
    /// An empty scene inside `walls`, 960 x 600 px (about 350 px per metre for
    /// CLEVR-Play's table with a legend 300 px wide).
    pub fn new(title: impl Into<String>, walls: Bounds) -> Self {
        SceneFigure {
            title: title.into(),
            walls,
            walls_label: "walls".into(),
            arena: None,
            discs: Vec::new(),
            goal: None,
            paths: Vec::new(),
            notes: Vec::new(),
            width: 960,
            height: 600,
        }
    }

    /// The legend's rows, (symbol, text).
    fn legend(&self) -> Vec<(Symbol, String)> {
        let mut rows = Vec::new();
        for disc in &self.discs {
            if disc.label_at == DiscLabel::Legend && !disc.label.is_empty() {
                rows.push((Symbol::Disc(disc.color), disc.label.as_str()));
            }
        }
        if let Some(goal) = self.goal.as_ref().filter(|goal| !goal.label.is_empty()) {
            rows.push((Symbol::Goal(goal.color), goal.label.as_str()));
        }
        for path in self.paths.iter().filter(|path| !path.label.is_empty()) {
            rows.push((Symbol::Path(path.color), path.label.as_str()));
        }
        if !self.walls_label.is_empty() {
            rows.push((Symbol::Wall, self.walls_label.as_str()));
        }
        if let Some((_, label)) = self.arena.as_ref().filter(|(_, label)| !label.is_empty()) {
            rows.push((Symbol::Dashed, label.as_str()));
        }
        for note in &self.notes {
            rows.push((Symbol::Note, note.as_str()));
        }
        rows.into_iter()
            .map(|(symbol, text)| (symbol, text.to_string()))
            .collect()
    }

    fn check(&self) -> Result<(), ReportError> {
        let finite = |p: [f64; 2]| p[0].is_finite() && p[1].is_finite();
        let bad = |what: String| Err(ReportError::Figure(what));
        if !self.walls.is_valid() {
            return bad(format!("scene walls {:?} are not a box", self.walls));
        }
        if let Some((arena, _)) = &self.arena
            && !arena.is_valid()
        {
            return bad(format!("scene box {arena:?} is not a box"));
        }
        for disc in &self.discs {
            if !(finite(disc.center) && disc.radius.is_finite() && disc.radius > 0.0) {
                return bad(format!(
                    "disc `{}` at {:?} with radius {}",
                    disc.label, disc.center, disc.radius
                ));
            }
        }
        if let Some(goal) = &self.goal
            && !(finite(goal.center) && goal.radius.is_finite() && goal.radius >= 0.0)
        {
            return bad(format!(
                "goal at {:?} with radius {}",
                goal.center, goal.radius
            ));
        }
        if let Some(path) = self
            .paths
            .iter()
            .find(|path| !path.points.iter().all(|&p| finite(p)))
        {
            return bad(format!("path `{}` has a non-finite point", path.label));
        }
        Ok(())
    }
}

/// Notes wrapped at `, ` to the width of the other entries (at least [`NOTE_W`]), and at
/// most `max_rows` rows: what does not fit is counted in a last note.
fn fit_legend<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: Vec<(Symbol, String)>,
    max_rows: usize,
) -> Vec<(Symbol, String)> {
    let width = |symbol: Symbol, text: &str| text_width(root, text, FONT_TICK) + symbol.indent();
    let wrap_w = rows
        .iter()
        .filter(|(symbol, _)| !matches!(symbol, Symbol::Note))
        .map(|(symbol, text)| width(*symbol, text))
        .fold(NOTE_W, i32::max);
    let mut fitted: Vec<(Symbol, String)> = Vec::new();
    for (symbol, text) in rows {
        if !matches!(symbol, Symbol::Note) || width(symbol, &text) <= wrap_w {
            fitted.push((symbol, text));
            continue;
        }
        // Continuation lines are indented as far as the first line's leading spaces + 2.
        let indent = " ".repeat(text.len() - text.trim_start().len() + 2);
        let mut line = String::new();
        for (i, piece) in text.split_inclusive(", ").enumerate() {
            let candidate = format!("{line}{piece}");
            if i > 0 && width(symbol, candidate.trim_end()) > wrap_w {
                fitted.push((symbol, line.trim_end().to_string()));
                line = format!("{indent}{piece}");
            } else {
                line = candidate;
            }
        }
        fitted.push((symbol, line.trim_end().to_string()));
    }
    if fitted.len() > max_rows {
        let kept = max_rows.saturating_sub(1);
        let more = format!("... {} more", fitted.len() - kept);
        fitted.truncate(kept);
        fitted.push((Symbol::Note, more));
    }
    fitted
}

impl Symbol {
    /// Where the text starts, from the legend's symbol column.
    fn indent(self) -> i32 {
        match self {
            Symbol::Note => 0,
            _ => SYMBOL_W + 10,
        }
    }
}

/// A legend entry's symbol.
#[derive(Clone, Copy)]
enum Symbol {
    Disc(Color),
    Goal(Color),
    Path(Color),
    Wall,
    Dashed,
    /// No symbol: the text starts where the symbols do.
    Note,
}

impl SceneFigure {
    /// An animated GIF of `frames` (looping, `frame_ms` per frame, the last one held three
    /// times as long), all drawn at the first frame's size; written atomically.
    pub fn write_gif(
        frames: &[SceneFigure],
        frame_ms: u32,
        path: &std::path::Path,
    ) -> Result<(), ReportError> {
        let Some(first) = frames.first() else {
            return Err(ReportError::Empty("an animation needs a frame".into()));
        };
        let (w, h) = (first.width, first.height);
        let (gif_w, gif_h) = (u16::try_from(w), u16::try_from(h));
        let (Ok(gif_w), Ok(gif_h)) = (gif_w, gif_h) else {
            return Err(ReportError::Figure(format!(
                "{w}x{h} is too large for a GIF"
            )));
        };
        let fail = |msg: String| ReportError::render(path, msg);
        let mut out = Vec::new();
        {
            let mut encoder = gif::Encoder::new(&mut out, gif_w, gif_h, &[])
                .map_err(|e| fail(format!("GIF encoding: {e}")))?;
            encoder
                .set_repeat(gif::Repeat::Infinite)
                .map_err(|e| fail(format!("GIF encoding: {e}")))?;
            let centiseconds = (frame_ms / 10).clamp(2, u16::MAX as u32 / 3) as u16;
            for (index, frame) in frames.iter().enumerate() {
                let sized = SceneFigure {
                    width: w,
                    height: h,
                    ..frame.clone()
                };
                let rgb = super::figure::rgb(&sized).map_err(|e| e.at(path))?;
                // NeuQuant at speed 10: a few tens of ms a frame; the scene has few colours.
                let mut gif_frame = gif::Frame::from_rgb_speed(gif_w, gif_h, &rgb, 10);
                let last = index + 1 == frames.len();
                gif_frame.delay = if last { 3 * centiseconds } else { centiseconds };
                encoder
                    .write_frame(&gif_frame)
                    .map_err(|e| fail(format!("GIF encoding: {e}")))?;
            }
        }
        crate::output::write_atomic(path, &out)
    }
}

impl Figure for SceneFigure {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), ReportError> {
        self.check()?;
        let w = self.width as i32;
        let (x_label, y_label) = ("x (m)", "y (m)");
        let view = self.walls.grown(WALL_BAND + VIEW_MARGIN);
        let tick_w = text_width(root, "-0.4", FONT_TICK);
        let (top, left, bottom) = label_areas(&self.title, x_label, y_label, Some(tick_w));
        let max_rows = (self.height as i32 - top - MARGIN - 12) / LEGEND_ROW;
        let legend = fit_legend(root, self.legend(), max_rows.max(1) as usize);
        let legend_w = legend
            .iter()
            .map(|(symbol, text)| text_width(root, text, FONT_TICK) + symbol.indent())
            .max()
            .map_or(0, |text_w| text_w + 20);
        let right = legend_w + 8;
        // Equal scales: the view grows along the axis with room to spare, centred.
        let chart = plot_area(root, (top, left, bottom, right), 0.0..1.0, 0.0..1.0)?;
        let (px, py) = chart.plotting_area().get_pixel_range();
        let (pw, ph) = ((px.end - px.start) as f64, (py.end - py.start) as f64);
        if pw < 100.0 || ph < 80.0 {
            return Err(ReportError::Figure(
                "scene figure too small for its labels and legend".into(),
            ));
        }
        let (vw, vh) = (view.x.1 - view.x.0, view.y.1 - view.y.0);
        let scale = (pw / vw).min(ph / vh);
        let grow = |(lo, hi): (f64, f64), room: f64| {
            let extra = (room / scale - (hi - lo)) / 2.0;
            (lo - extra, hi + extra)
        };
        let (xr, yr) = (grow(view.x, pw), grow(view.y, ph));
        let mut chart = plot_area(root, (top, left, bottom, right), xr.0..xr.1, yr.0..yr.1)?;
        // A tick every 0.2 m (plotters picks at most this many nice values).
        let ticks = |(lo, hi): (f64, f64)| ((hi - lo) / 0.2).floor() as usize + 1;
        let max_abs = |(lo, hi): (f64, f64)| lo.abs().max(hi.abs());
        let fmt_x = |v: &f64| fmt_tick(*v, max_abs(xr));
        let fmt_y = |v: &f64| fmt_tick(*v, max_abs(yr));
        let mut mesh = chart.configure_mesh();
        mesh.x_labels(ticks(xr)).y_labels(ticks(yr));
        mesh.x_label_formatter(&fmt_x).y_label_formatter(&fmt_y);
        mesh.x_desc(x_label).y_desc(y_label);
        mesh.label_style(Color::BLACK.text(FONT_TICK));
        mesh.axis_desc_style(Color::BLACK.text(FONT_LABEL));
        mesh.bold_line_style(GRID.stroke(1)).max_light_lines(0);
        mesh.axis_style(FRAME.stroke(1)).set_all_tick_mark_size(5);
        mesh.draw()?;

        // The table (translucent, so the grid shows through), then the walls as a band
        // outside their inner faces.
        let (wx, wy) = (self.walls.x, self.walls.y);
        chart.draw_series([Rectangle::new(
            [(wx.0, wy.0), (wx.1, wy.1)],
            TABLE.fill(0.55),
        )])?;
        let b = WALL_BAND;
        chart.draw_series(
            [
                [(wx.0 - b, wy.0 - b), (wx.1 + b, wy.0)],
                [(wx.0 - b, wy.1), (wx.1 + b, wy.1 + b)],
                [(wx.0 - b, wy.0), (wx.0, wy.1)],
                [(wx.1, wy.0), (wx.1 + b, wy.1)],
            ]
            .map(|corners| Rectangle::new(corners, WALL.fill(1.0))),
        )?;
        if let Some((arena, _)) = &self.arena {
            let (ax, ay) = (arena.x, arena.y);
            let corners = [
                (ax.0, ay.0),
                (ax.1, ay.0),
                (ax.1, ay.1),
                (ax.0, ay.1),
                (ax.0, ay.0),
            ];
            chart.draw_series([DashedPathElement::new(
                corners,
                7,
                5,
                Color::rgb(120, 120, 120).stroke(1),
            )])?;
        }

        let radius_px = |r: f64| (r * scale).round().max(1.0) as u32;
        let xy = |p: [f64; 2]| (p[0], p[1]);
        if let Some(goal) = &self.goal
            && goal.radius > 0.0
        {
            let ring = radius_px(goal.radius);
            chart.draw_series([
                Circle::new(xy(goal.center), ring, goal.color.fill(0.18)),
                Circle::new(xy(goal.center), ring, goal.color.stroke(2)),
            ])?;
        }
        for disc in &self.discs {
            let (center, r) = (xy(disc.center), radius_px(disc.radius));
            let edge = disc.color.lerp(Color::BLACK, 0.35);
            chart.draw_series([
                Circle::new(center, r, disc.color.fill(disc.opacity)),
                Circle::new(center, r, edge.plotters().mix(disc.opacity).stroke_width(1)),
            ])?;
            if disc.label_at == DiscLabel::Inside && !disc.label.is_empty() {
                let room = 1.7 * r as f64;
                let mut size = FONT_TICK;
                size = size.min(size * room / text_width(root, &disc.label, size).max(1) as f64);
                let ink = if disc.color.luminance() < 0.55 {
                    Color::WHITE
                } else {
                    Color::BLACK
                };
                let style = ink.text(size).pos(Pos::new(HPos::Center, VPos::Center));
                chart.draw_series([Text::new(disc.label.clone(), center, style)])?;
            }
        }
        for path in &self.paths {
            let points: Vec<(f64, f64)> = path.points.iter().map(|&p| xy(p)).collect();
            chart.draw_series([PathElement::new(points.clone(), path.color.stroke(2))])?;
            chart.draw_series(
                points
                    .iter()
                    .map(|&p| Circle::new(p, 3, path.color.fill(1.0))),
            )?;
        }
        if let Some(goal) = &self.goal {
            let arm = 0.035;
            let (gx, gy) = (goal.center[0], goal.center[1]);
            let style = Color::BLACK.stroke(3);
            chart.draw_series([
                PathElement::new([(gx - arm, gy - arm), (gx + arm, gy + arm)], style),
                PathElement::new([(gx - arm, gy + arm), (gx + arm, gy - arm)], style),
            ])?;
        }
        let frame = Rectangle::new([(xr.0, yr.0), (xr.1, yr.1)], FRAME.stroke(1));
        chart.plotting_area().draw(&frame)?;
        draw_title(root, &self.title, (px.start + px.end) / 2)?;
        self.draw_legend(root, &legend, (w - MARGIN - legend_w, top), legend_w)?;
        Ok(())
    }
}

impl SceneFigure {
    fn draw_legend<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        rows: &[(Symbol, String)],
        (lx, ly): (i32, i32),
        lw: i32,
    ) -> Result<(), ReportError> {
        if rows.is_empty() {
            return Ok(());
        }
        let lh = rows.len() as i32 * LEGEND_ROW + 12;
        let style = legend_box(root, [(lx, ly), (lx + lw, ly + lh)], 1.0)?;
        for (i, (symbol, text)) in rows.iter().enumerate() {
            let symbol = *symbol;
            let y = ly + 6 + LEGEND_ROW * i as i32 + LEGEND_ROW / 2;
            let (x0, x1, xc) = (lx + 10, lx + 10 + SYMBOL_W, lx + 10 + SYMBOL_W / 2);
            match symbol {
                Symbol::Disc(color) => {
                    root.draw(&Circle::new((xc, y), 7, color.fill(1.0)))?;
                }
                Symbol::Goal(color) => {
                    root.draw(&Circle::new((xc, y), 10, color.fill(0.18)))?;
                    root.draw(&Circle::new((xc, y), 10, color.stroke(2)))?;
                    let s = Color::BLACK.stroke(2);
                    root.draw(&PathElement::new([(xc - 5, y - 5), (xc + 5, y + 5)], s))?;
                    root.draw(&PathElement::new([(xc - 5, y + 5), (xc + 5, y - 5)], s))?;
                }
                Symbol::Path(color) => {
                    root.draw(&PathElement::new([(x0, y), (x1, y)], color.stroke(2)))?;
                    root.draw(&Circle::new((xc, y), 3, color.fill(1.0)))?;
                }
                Symbol::Wall => {
                    root.draw(&Rectangle::new([(x0, y - 4), (x1, y + 4)], WALL.fill(1.0)))?;
                }
                Symbol::Dashed => {
                    let s = Color::rgb(120, 120, 120).stroke(1);
                    root.draw(&DashedPathElement::new([(x0, y), (x1, y)], 7, 5, s))?;
                }
                Symbol::Note => {}
            }
            root.draw_text(text, &style, (x0 + symbol.indent(), y))?;
        }
        Ok(())
    }
}
