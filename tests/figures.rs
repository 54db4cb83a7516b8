//! The `output` and `figures` modules at their boundary: curve aggregation against numpy's quartiles, the
//! CSV files byte for byte, and the figures (line figures, heatmaps, scenes) read back
//! from their SVG (elements, texts, colours) and PNG (decoded size).

use std::path::PathBuf;

use igoal::figures::{
    Bounds, Color, Disc, DiscLabel, Figure, GoalMark, Heatmap, LineFigure, PAPER_COLORS,
    SceneFigure, Series, digitflip_log10_state_space,
};
use igoal::output::{
    Curve, CurvePoint, LongTable, PAPER_METRICS, ReportError, percentile_linear, read_curve_csv,
    write_curve_csv,
};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-figures-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Decodes a PNG completely and returns its width and height.
fn png_size(bytes: &[u8]) -> Option<(u32, u32)> {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .ok()?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).ok()?;
    Some((info.width, info.height))
}

/// Parses an SVG document (panics unless it is well-formed XML with an `<svg>` root):
/// the tag names of its elements, and the trimmed text, `x` and `y` of each `<text>`.
fn parse_svg(doc: &str) -> (Vec<String>, Vec<(String, f64, f64)>) {
    let doc = roxmltree::Document::parse(doc).expect("well-formed SVG");
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    let elements = doc.descendants().filter(|n| n.is_element());
    let tags = elements
        .clone()
        .map(|n| n.tag_name().name().to_string())
        .collect();
    let number = |n: roxmltree::Node, a| n.attribute(a).and_then(|v| v.parse().ok());
    let texts = elements.filter(|n| n.has_tag_name("text")).map(|n| {
        let text = n.text().unwrap_or("").trim().to_string();
        (
            text,
            number(n, "x").unwrap_or(f64::NAN),
            number(n, "y").unwrap_or(f64::NAN),
        )
    });
    (tags, texts.collect())
}

fn texts(svg: &str) -> Vec<String> {
    parse_svg(svg)
        .1
        .into_iter()
        .map(|(text, ..)| text)
        .collect()
}

fn assert_texts(svg: &str, labels: &[&str]) {
    let texts = texts(svg);
    for label in labels {
        assert!(
            texts.iter().any(|t| t == label),
            "missing {label} in {texts:?}"
        );
    }
}

// Curves and CSV.

fn quartiles(values: &[f64]) -> [f64; 3] {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    [0.25, 0.5, 0.75].map(|q| percentile_linear(&v, q))
}

#[test]
fn quartiles_match_numpy_percentile() {
    // Hand computed (n = 1, 3, 4, 5 and the paper's 6 seeds) and from numpy 2.x:
    // np.percentile(x, [25, 50, 75]).
    let cases: [(&[f64], [f64; 3]); 8] = [
        (&[0.3], [0.3, 0.3, 0.3]),
        (&[3.0, 1.0, 2.0], [1.5, 2.0, 2.5]),
        (&[4.0, 1.0, 3.0, 2.0], [1.75, 2.5, 3.25]),
        (&[5.0, 3.0, 1.0, 2.0, 4.0], [2.0, 3.0, 4.0]),
        (&[0.9, 0.1, 1.0, 0.4, 0.2, 0.8], [0.25, 0.6, 0.875]),
        (
            &[0.13, 0.97, 0.42, 0.42, 0.05, 0.61, 0.88],
            [0.275, 0.42, 0.745],
        ),
        (
            &[0.3, 0.1, 0.9, 0.5, 0.7, 0.2, 0.8, 0.4],
            [0.275, 0.45, 0.725],
        ),
        (&[0.0, 1.0], [0.25, 0.5, 0.75]),
    ];
    for (x, expected) in cases {
        let got = quartiles(x);
        let close = got.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-12);
        assert!(close, "{x:?}: {got:?}");
    }
    assert!(percentile_linear(&[], 0.5).is_nan());
}

#[test]
fn curves_aggregate_per_step_over_the_common_prefix() {
    let seeds = vec![
        vec![(0, 0.0), (4000, 0.2), (8000, 0.5)],
        vec![(0, 0.1), (4000, 0.4), (8000, 0.7)],
        vec![(0, 0.2), (4000, 0.6), (8000, 0.9)],
        vec![(0, 0.3), (4000, 0.8), (8000, 1.0), (12000, 1.0)],
    ];
    let c = Curve::aggregate(&seeds).unwrap();
    assert_eq!(
        c.points.iter().map(|p| p.step).collect::<Vec<_>>(),
        [0, 4000, 8000]
    );
    let close = |p: CurvePoint, [lq, median, uq]: [f64; 3]| {
        let differences = [p.lq - lq, p.median - median, p.uq - uq];
        differences.iter().all(|d| d.abs() < 1e-12)
    };
    assert!(close(c.points[1], [0.35, 0.5, 0.65]), "{:?}", c.points[1]);
    assert!(close(c.points[2], [0.65, 0.8, 0.925]), "{:?}", c.points[2]);
}

#[test]
fn curves_refuse_empty_non_finite_and_mismatched_seeds() {
    let empty: Vec<Vec<(u64, f64)>> = vec![];
    assert!(matches!(
        Curve::aggregate(&empty),
        Err(ReportError::Empty(_))
    ));
    let one_empty = vec![vec![(0, 1.0)], vec![]];
    assert!(matches!(
        Curve::aggregate(&one_empty),
        Err(ReportError::Empty(_))
    ));
    let nan = vec![vec![(0, 1.0), (5, f64::NAN)]];
    let error = Curve::aggregate(&nan).unwrap_err();
    assert!(matches!(
        error,
        ReportError::NonFinite {
            seed: 0,
            step: 5,
            ..
        }
    ));
    let mismatch = vec![vec![(0, 1.0), (5, 1.0)], vec![(0, 1.0), (6, 1.0)]];
    let error = Curve::aggregate(&mismatch).unwrap_err().to_string();
    assert_eq!(error, "seed #1, sample 1: step 6, seed #0 has 5");
    let unsorted = vec![vec![(5, 1.0), (5, 1.0)]];
    let error = Curve::aggregate(&unsorted).unwrap_err().to_string();
    assert!(error.contains("not increasing"), "{error}");
}

#[test]
fn the_long_csv_has_its_bytes_series_and_curves() {
    let mut t = LongTable::new(&PAPER_METRICS).unwrap();
    t.push(1, 4000, vec![0.1 + 0.2, 7.5, 1e-9]).unwrap();
    t.push(1, 0, vec![0.0, f64::NAN, 0.125]).unwrap();
    t.push(2, 0, vec![0.5, 3.0, 0.0]).unwrap();
    t.push(2, 4000, vec![1.0, 2.25, 123456.789]).unwrap();
    let expected = "seed,step,success_rate,mean_success_length,mean_td_error\n\
                    1,4000,0.3,7.5,0.000000001\n1,0,0,NaN,0.125\n\
                    2,0,0.5,3,0\n2,4000,1,2.25,123456.789\n";
    assert_eq!(t.to_csv_string(), expected);
    let series = t.series("success_rate").unwrap();
    assert_eq!(series[0], (1, vec![(0, 0.0), (4000, 0.1 + 0.2)]));
    let c = t.curve("success_rate").unwrap();
    assert_eq!(c.points[1].median, 0.5 * ((0.1 + 0.2) + 1.0));
    // NaN in the aggregated metric is an error, not a silent NaN curve.
    let nan = t.curve("mean_success_length");
    assert!(matches!(nan, Err(ReportError::NonFinite { .. })));
    assert!(
        t.curve("nope")
            .unwrap_err()
            .to_string()
            .contains("unknown metric")
    );
}

#[test]
fn the_curve_csv_round_trips() {
    let d = temp_dir("curve-csv");
    let c = Curve::aggregate(&[
        vec![(0u64, 0.0), (4000, 0.3), (8000, 0.9)],
        vec![(0, 0.1), (4000, 0.4), (8000, 1.0)],
        vec![(0, 0.2), (4000, 0.7), (8000, 1.0)],
    ])
    .unwrap();
    let p = d.join("agg.csv");
    write_curve_csv(&p, &c).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(
        text.starts_with("episode,median,lq,uq\n0,0.1,0.05,"),
        "{text}"
    );
    // Read back as written: each value to 13 significant digits (0.15000000000000002 is
    // written 0.15), and so within 1e-12 of itself.
    let rounded: Vec<_> = c
        .points
        .iter()
        .map(|point| CurvePoint {
            median: igoal::output::number::rounded(point.median),
            lq: igoal::output::number::rounded(point.lq),
            uq: igoal::output::number::rounded(point.uq),
            ..*point
        })
        .collect();
    assert_eq!(c.points[0].uq, 0.15000000000000002);
    assert_eq!(read_curve_csv(&p).unwrap().points, rounded);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn bad_tables_and_csv_files_are_errors_naming_the_problem() {
    for bad in [&[][..], &["a,b"], &["a", "a"], &["seed"], &[" x"]] {
        assert!(LongTable::new(bad).is_err(), "{bad:?}");
    }
    let mut t = LongTable::new(&["x"]).unwrap();
    assert!(t.push(0, 0, vec![1.0, 2.0]).is_err());
    let d = temp_dir("bad-csv");
    let p = d.join("bad.csv");
    std::fs::write(&p, "episode,median,lq,uq\n0,1,1,1\n5,zz,1,1\n").unwrap();
    let e = read_curve_csv(&p).unwrap_err().to_string();
    assert!(
        e.starts_with(&format!("{}:3: value \"zz\"", p.display())),
        "{e}"
    );
    let e = read_curve_csv(&d.join("missing.csv")).unwrap_err();
    assert!(matches!(e, ReportError::Io { .. }));
    assert!(e.to_string().contains("missing.csv"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}

// Line figures.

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

fn polygons(svg: &str) -> usize {
    parse_svg(svg).0.iter().filter(|t| *t == "polygon").count()
}

#[test]
fn line_figures_show_every_series_in_svg_and_png() {
    let mut fig = LineFigure::success_rate("HER vs EHER vs CHER")
        .with_series(Series::new("HER", demo_curve(0.0)))
        .with_series(Series::new("EHER", demo_curve(0.2)));
    fig.push("CHER", demo_curve(0.4));
    (fig.width, fig.height) = (640, 300);
    let d = temp_dir("line");
    let (svg, png) = fig.write(&d.join("fig")).unwrap();
    assert!(svg.ends_with("fig.svg") && png.ends_with("fig.png"));
    assert_eq!(png_size(&std::fs::read(&png).unwrap()), Some((640, 300)));
    let svg = std::fs::read_to_string(&svg).unwrap();
    assert_eq!(polygons(&svg), 3, "a band per series");
    assert_texts(
        &svg,
        &[
            "HER vs EHER vs CHER",
            "HER",
            "EHER",
            "CHER",
            "Mean Success Rate",
            "80k",
        ],
    );
    // Median lines in the series colours, bands in their 40 % tints.
    for colour in [
        "stroke=\"#0000FF",
        "stroke=\"#FF8000",
        "fill=\"#9999FF",
        "fill=\"#FFCC99",
    ] {
        assert!(svg.contains(colour), "{colour}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn the_legend_avoids_the_data() {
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
    let full = Curve {
        points: (0..=8).map(point).collect(),
    };
    let fig = LineFigure::success_rate("covered").with_series(Series::new("everywhere", full));
    let svg = fig.to_svg().unwrap();
    assert!(text_at(&svg, "everywhere").0 > text_at(&svg, "8000").0 + 20.0);
    assert_eq!(png_size(&fig.to_png().unwrap()), Some((900, 420)));
}

#[test]
fn line_figures_skip_nan_points_and_refuse_no_data() {
    let mut fig = LineFigure::success_rate("empty");
    assert!(matches!(fig.to_svg(), Err(ReportError::Empty(_))));
    fig.push("a", demo_curve(0.0));
    (fig.width, fig.height) = (10, 10);
    assert!(matches!(fig.to_png(), Err(ReportError::Figure(_))));
    // NaN points are skipped: line and band break there, and both files render.
    let mut c = demo_curve(0.0);
    c.points[3].median = f64::NAN;
    c.points[10].uq = f64::INFINITY;
    let fig = LineFigure::success_rate("nan").with_series(Series::new("a", c.clone()));
    assert_eq!(polygons(&fig.to_svg().unwrap()), 3, "band in three runs");
    assert!(fig.to_png().is_ok());
    c.points.iter_mut().for_each(|p| p.median = f64::NAN);
    let fig = LineFigure::success_rate("all nan").with_series(Series::new("a", c));
    assert!(matches!(fig.to_png(), Err(ReportError::Empty(_))));
    // One point is drawn as a dot.
    let one = Curve::aggregate(&[vec![(0u64, 0.5)]]).unwrap();
    let fig = LineFigure::success_rate("one").with_series(Series::new("a", one));
    assert!(fig.to_svg().unwrap().contains("<circle") && fig.to_png().is_ok());
}

// Heatmaps.

#[test]
fn heatmaps_write_every_cell_labels_and_a_colour_bar() {
    let rate = |n: usize, r: usize| 1.0 - (n * r) as f64 / 81.0;
    let mut hm = Heatmap::digitflip("Success rate", "success rate", rate);
    hm.values[2][4] = f64::NAN;
    let svg = hm.to_svg().unwrap();
    let texts = texts(&svg);
    // cells + column + row labels + 2 axis labels + title + bar label + bar ticks
    assert!(texts.len() >= 63 + 9 + 7 + 2 + 1 + 1 + 3, "{texts:?}");
    assert_eq!(texts.iter().filter(|t| *t == "n/a").count(), 1);
    // 1 - 3/81 = 0.963 rounds to 0.96; 1 - 4/81 → 0.95
    let labels = [
        "0.96",
        "0.95",
        "Success rate",
        "success rate",
        "r (digit range)",
        "0.8",
    ];
    assert_texts(&svg, &labels);
    assert_texts(&svg, &["n (number of digits)", "1", "9"]);
    let d = temp_dir("heatmap");
    let (_, png) = hm.write(&d.join("hm")).unwrap();
    assert_eq!(png_size(&std::fs::read(png).unwrap()), Some((820, 560)));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn heatmap_cells_have_decimals_for_their_magnitude() {
    // 3 * 2^3 = 24
    assert!((digitflip_log10_state_space(3, 1) - 24f64.log10()).abs() < 1e-12);
    let mut hm = Heatmap::digitflip("var", "variance", |_, _| 0.0012);
    hm.values[0][0] = 0.004;
    assert_texts(&hm.to_svg().unwrap(), &["0.0040", "0.0012"]);
    let hm = Heatmap::digitflip("log", "log10 |S|", digitflip_log10_state_space);
    assert_texts(&hm.to_svg().unwrap(), &["1.38", "9.95"]);
}

#[test]
fn heatmaps_without_values_draw_and_bad_shapes_are_errors() {
    let hm = Heatmap::digitflip("nan", "", |_, _| f64::NAN);
    assert!(hm.to_png().is_ok());
    let mut bad = Heatmap::digitflip("bad", "", |_, _| 0.0);
    bad.values[1].pop();
    assert!(matches!(bad.to_svg(), Err(ReportError::Figure(_))));
    let empty = Heatmap::new("e", vec![], vec![], vec![]);
    assert!(matches!(empty.to_svg(), Err(ReportError::Empty(_))));
    let one = Heatmap::new("1x1", vec!["a".into()], vec!["b".into()], vec![vec![0.5]]);
    assert_eq!(png_size(&one.to_png().unwrap()), Some((820, 560)));
}

// Scenes.

/// Five of the paper's colours, none the goal's orange.
const COLORS: [Color; 5] = [
    PAPER_COLORS[2],
    PAPER_COLORS[0],
    PAPER_COLORS[3],
    PAPER_COLORS[4],
    PAPER_COLORS[6],
];

fn demo_scene() -> SceneFigure {
    let mut fig = SceneFigure::new("demo scene", Bounds::new((-0.73, 0.73), (-0.43, 0.83)));
    let arena = Bounds::new((-0.6, 0.6), (-0.3, 0.7));
    fig.arena = Some((arena, "sphere centres, goals".into()));
    let names = ["red", "blue", "green", "purple", "cyan"];
    for (i, (name, color)) in names.into_iter().zip(COLORS).enumerate() {
        let center = [-0.5 + 0.25 * i as f64, 0.1 * i as f64];
        fig.discs.push(Disc::new(name, center, 0.13, color));
    }
    let mut player = Disc::new("player", [0.3, -0.2], 0.05, Color::rgb(50, 50, 50));
    player.label_at = DiscLabel::Legend;
    fig.discs.push(player);
    let (label, color) = ("goal".into(), Color::rgb(255, 128, 0));
    fig.goal = Some(GoalMark {
        label,
        center: [-0.4, 0.6],
        radius: 0.1,
        color,
    });
    fig
}

#[test]
fn scenes_have_the_requested_size_and_every_disc() {
    let mut fig = demo_scene();
    for (w, h) in [(960, 600), (500, 700), (1200, 400)] {
        (fig.width, fig.height) = (w, h);
        assert_eq!(png_size(&fig.to_png().unwrap()), Some((w, h)));
    }
    let svg = demo_scene().to_svg().unwrap();
    let tags = parse_svg(&svg).0;
    assert!(tags.iter().filter(|t| *t == "circle").count() >= 2 * 6 + 2);
    for color in COLORS {
        let fill = format!("fill=\"{}\"", color.hex().to_uppercase());
        assert!(svg.contains(&fill), "no {fill} in the SVG");
    }
    let labels = [
        "red",
        "cyan",
        "player",
        "goal",
        "walls",
        "x (m)",
        "y (m)",
        "demo scene",
    ];
    assert_texts(&svg, &labels);
    let dir = temp_dir("scene");
    let (svg_path, png_path) = demo_scene().write(&dir.join("scene")).unwrap();
    assert!(svg_path.is_file() && png_path.is_file());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn scene_scales_are_equal_and_discs_to_scale() {
    // Circle centres and radii in the SVG: the spheres' radius in pixels per metre
    // must be the same along x (centre spacing) and as a radius.
    let svg = demo_scene().to_svg().unwrap();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let circle_of = |color: Color| {
        let fill = color.hex().to_uppercase();
        let mut circles = doc.descendants().filter(|n| n.has_tag_name("circle"));
        circles
            .find(|n| n.attribute("fill") == Some(fill.as_str()))
            .unwrap()
    };
    let (red, blue) = (circle_of(COLORS[0]), circle_of(COLORS[1]));
    let num = |n: roxmltree::Node, a| n.attribute(a).unwrap().parse::<f64>().unwrap();
    // Red at (-0.5, 0), blue at (-0.25, 0.1): 0.25 m across, 0.1 m up.
    let per_m_x = (num(blue, "cx") - num(red, "cx")) / 0.25;
    let per_m_y = (num(red, "cy") - num(blue, "cy")) / 0.1;
    let per_m_r = num(red, "r") / 0.13;
    assert!(per_m_x > 300.0, "{per_m_x}");
    assert!(
        (per_m_x - per_m_y).abs() < 0.02 * per_m_x,
        "{per_m_x} vs {per_m_y}"
    );
    assert!(
        (per_m_x - per_m_r).abs() < 0.02 * per_m_x,
        "{per_m_x} vs {per_m_r}"
    );
}

#[test]
fn bad_scenes_are_errors() {
    let mut fig = demo_scene();
    fig.discs[0].center[0] = f64::NAN;
    assert!(matches!(fig.to_png(), Err(ReportError::Figure(_))));
    let mut fig = demo_scene();
    fig.walls = Bounds::new((0.5, -0.5), (0.0, 1.0));
    assert!(matches!(fig.to_svg(), Err(ReportError::Figure(_))));
    let mut fig = demo_scene();
    fig.width = 220;
    assert!(fig.to_png().is_err());
}
