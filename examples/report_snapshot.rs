//! Temporary: writes a representative set of report figures (and CSVs) into the folder
//! given as the first argument, to check that refactors keep their bytes.

use std::path::Path;

use igoal::report::{
    Bounds, Color, Curve, CurvePoint, Disc, DiscLabel, Figure, GoalMark, Heatmap, LineFigure,
    LongTable, PAPER_COLORS, PAPER_METRICS, SceneFigure, ScenePath, Series,
    digitflip_log10_state_space, write_curve_csv,
};

fn demo_curve(offset: f64) -> Curve {
    let seed = |s: u64| -> Vec<(u64, f64)> {
        let rate = |i: u64| (i as f64 / 20.0 * (2.0 + s as f64 * 0.3) - offset).clamp(0.0, 1.0);
        (0..=20).map(|i| (i * 4000, rate(i))).collect()
    };
    Curve::aggregate(&(0..6).map(seed).collect::<Vec<_>>()).unwrap()
}

fn pt(step: u64, median: f64, lq: f64, uq: f64) -> CurvePoint {
    CurvePoint {
        step,
        median,
        lq,
        uq,
    }
}

fn main() {
    let out = std::env::args().nth(1).expect("output folder");
    let out = Path::new(&out);
    std::fs::create_dir_all(out).unwrap();
    let mut errors = Vec::new();
    let mut write =
        |name: &str,
         r: Result<(std::path::PathBuf, std::path::PathBuf), igoal::report::ReportError>| {
            if let Err(e) = r {
                errors.push(format!("{name}: {e}"));
            }
        };

    // Several series with NaN gaps and a single-point run; legend inside.
    let mut gaps = demo_curve(0.2);
    gaps.points[3].median = f64::NAN;
    gaps.points[10].uq = f64::INFINITY;
    gaps.points[12].lq = f64::NAN;
    let mut fig = LineFigure::success_rate("HER vs EHER vs CHER")
        .with_series(Series::new("HER", demo_curve(0.0)))
        .with_series(Series::new("EHER (gaps, lone point)", gaps));
    fig.push("CHER", demo_curve(0.4));
    write("line_inside", fig.write(&out.join("line_inside")));
    (fig.width, fig.height) = (640, 300);
    write("line_small", fig.write(&out.join("line_small")));

    // A band over everything: legend outside.
    let full = Curve {
        points: (0..=8).map(|i| pt(i * 1000, 0.5, 0.0, 1.0)).collect(),
    };
    let fig = LineFigure::success_rate("covered")
        .with_series(Series::new("everywhere", full.clone()))
        .with_series(Series::new("second, longer label", demo_curve(0.1)));
    write("line_outside", fig.write(&out.join("line_outside")));

    // Automatic y range, negative values, million steps, no title, unlabeled series.
    let neg = Curve {
        points: (0..=10)
            .map(|i| {
                let m = (i as f64 * 0.7).sin() * 3.0 - 1.0;
                pt(i * 300_000, m, m - 0.5, m + 0.4)
            })
            .collect(),
    };
    let mut fig = LineFigure::new("", "steps", "");
    fig.push("", neg);
    write("line_auto_neg", fig.write(&out.join("line_auto_neg")));
    // Positive auto range starting near 0; TD-error-like values; one point only.
    let td = Curve {
        points: (0..=12)
            .map(|i| {
                pt(
                    i * 2500,
                    0.02 + 0.001 * i as f64,
                    0.015,
                    0.03 + 0.002 * i as f64,
                )
            })
            .collect(),
    };
    let mut fig = LineFigure::new("TD error", "Number of Training Steps", "mean TD error");
    fig.push("HER", td);
    fig.push(
        "one",
        Curve {
            points: vec![pt(5000, 0.025, 0.02, 0.03)],
        },
    );
    write("line_td", fig.write(&out.join("line_td")));
    let mut fig = LineFigure::new("single", "x", "y");
    fig.push(
        "only",
        Curve {
            points: vec![pt(7, 3.0, 3.0, 3.0)],
        },
    );
    write("line_single", fig.write(&out.join("line_single")));
    let mut fig = LineFigure::new("zero", "x", "y");
    fig.push(
        "z",
        Curve {
            points: vec![pt(0, 0.0, 0.0, 0.0), pt(10, 0.0, 0.0, 0.0)],
        },
    );
    (fig.width, fig.height) = (1500, 700);
    write("line_zero_big", fig.write(&out.join("line_zero_big")));
    // Ten series (colour wrap) and a tall figure.
    let mut fig = LineFigure::success_rate("many");
    for i in 0..11 {
        fig.push(format!("s{i}"), demo_curve(0.05 * i as f64));
    }
    (fig.width, fig.height) = (700, 900);
    write("line_many", fig.write(&out.join("line_many")));

    // Heatmaps.
    let rate = |n: usize, r: usize| 1.0 - (n * r) as f64 / 81.0;
    let mut hm = Heatmap::digitflip("Success rate", "success rate", rate);
    hm.values[2][4] = f64::NAN;
    write("hm_rate", hm.write(&out.join("hm_rate")));
    let mut hm = Heatmap::digitflip("var", "variance", |n, r| 0.0001 * (n + r) as f64);
    hm.values[0][0] = f64::NAN;
    hm.values[1][1] = 0.004;
    write("hm_var", hm.write(&out.join("hm_var")));
    let mut hm = Heatmap::digitflip("fixed range", "success rate", rate);
    hm.range = Some((0.0, 1.0));
    write("hm_fixed", hm.write(&out.join("hm_fixed")));
    let hm = Heatmap::digitflip("log", "log10 |S|", digitflip_log10_state_space);
    write("hm_log", hm.write(&out.join("hm_log")));
    let hm = Heatmap::digitflip("", "", |n, r| (n * r * 1000) as f64);
    write("hm_big", hm.write(&out.join("hm_big")));
    let hm = Heatmap::digitflip("nan", "", |_, _| f64::NAN);
    write("hm_nan", hm.write(&out.join("hm_nan")));
    let hm = Heatmap::digitflip("const", "c", |_, _| 0.5);
    write("hm_const", hm.write(&out.join("hm_const")));
    let mut hm = Heatmap::new("1x1", vec!["a".into()], vec!["b".into()], vec![vec![0.5]]);
    (hm.width, hm.height) = (300, 200);
    write("hm_one", hm.write(&out.join("hm_one")));

    // Scenes.
    let colors = [
        PAPER_COLORS[2],
        PAPER_COLORS[0],
        PAPER_COLORS[3],
        PAPER_COLORS[4],
        PAPER_COLORS[6],
    ];
    let scene = |t: f64| {
        let mut fig = SceneFigure::new("demo scene", Bounds::new((-0.73, 0.73), (-0.43, 0.83)));
        fig.arena = Some((
            Bounds::new((-0.6, 0.6), (-0.3, 0.7)),
            "sphere centres, goals".into(),
        ));
        let names = ["red", "blue", "green", "purple", "cyan"];
        for (i, (name, color)) in names.into_iter().zip(colors).enumerate() {
            let center = [-0.5 + 0.25 * i as f64, 0.1 * i as f64 + t];
            if i == 2 {
                let mut ghost = Disc::new("", [center[0], center[1] - 0.2], 0.13, color);
                ghost.opacity = 0.3;
                fig.discs.push(ghost);
            }
            fig.discs.push(Disc::new(name, center, 0.13, color));
        }
        let mut player = Disc::new(
            "player (r = 0.05 m)",
            [0.3, -0.2 + t],
            0.05,
            Color::rgb(50, 50, 50),
        );
        player.label_at = DiscLabel::Legend;
        fig.discs.push(player);
        fig.goal = Some(GoalMark {
            label: "goal, success radius 0.1 m".into(),
            center: [-0.4, 0.6],
            radius: 0.1,
            color: Color::rgb(255, 128, 0),
        });
        fig.paths.push(ScenePath {
            label: "player path".into(),
            points: vec![[0.3, -0.2], [0.3, -0.1], [0.3, -0.2 + t]],
            color: Color::rgb(50, 50, 50),
        });
        fig.notes.push("spheres: r = 0.13 m".into());
        fig.notes.push(
            "  red: left of blue, left of green, left of purple, left of cyan, behind green".into(),
        );
        fig
    };
    write("scene", scene(0.0).write(&out.join("scene")));
    let mut small = scene(0.05);
    (small.width, small.height) = (500, 700);
    write("scene_small", small.write(&out.join("scene_small")));
    let frames: Vec<_> = (0..3).map(|i| scene(0.02 * i as f64)).collect();
    if let Err(e) = SceneFigure::write_gif(&frames, 200, &out.join("scene.gif")) {
        errors.push(format!("gif: {e}"));
    }

    // CSV.
    let mut t = LongTable::new(&PAPER_METRICS).unwrap();
    t.push(1, 4000, vec![0.1 + 0.2, 7.5, 1e-9]).unwrap();
    t.push(1, 0, vec![0.0, f64::NAN, 0.125]).unwrap();
    t.push(2, 0, vec![0.5, 3.0, 0.0]).unwrap();
    t.push(2, 4000, vec![1.0, 2.25, 123456.789]).unwrap();
    t.write_csv(&out.join("long.csv")).unwrap();
    write_curve_csv(&out.join("curve.csv"), &demo_curve(0.1)).unwrap();

    // Errors, their messages.
    let mut msgs = errors;
    let mut tiny = LineFigure::success_rate("tiny");
    tiny.push("a", demo_curve(0.0));
    (tiny.width, tiny.height) = (10, 10);
    msgs.push(format!("{}", tiny.to_png().unwrap_err()));
    (tiny.width, tiny.height) = (201, 151);
    msgs.push(format!("{}", tiny.to_png().unwrap_err()));
    msgs.push(format!(
        "{}",
        LineFigure::success_rate("e").to_svg().unwrap_err()
    ));
    let mut bad = Heatmap::digitflip("bad", "", |_, _| 0.0);
    bad.values[1].pop();
    msgs.push(format!("{}", bad.to_svg().unwrap_err()));
    bad.values.pop();
    msgs.push(format!("{}", bad.to_svg().unwrap_err()));
    msgs.push(format!(
        "{}",
        Heatmap::new("e", vec![], vec![], vec![])
            .to_svg()
            .unwrap_err()
    ));
    let mut hm = Heatmap::digitflip("r", "", |_, _| 0.0);
    hm.range = Some((1.0, 1.0));
    msgs.push(format!("{}", hm.to_svg().unwrap_err()));
    (hm.width, hm.height) = (250, 160);
    hm.range = None;
    msgs.push(format!("{}", hm.to_svg().unwrap_err()));
    let mut lf = LineFigure::success_rate("r");
    lf.push("a", demo_curve(0.0));
    lf.y_range = Some((1.0, 0.0));
    msgs.push(format!("{}", lf.to_svg().unwrap_err()));
    let mut lf = LineFigure::new("r", "x", "y");
    lf.push(
        "a label that is long enough to push the plot area to nothing at all",
        full,
    );
    (lf.width, lf.height) = (400, 300);
    msgs.push(format!("{}", lf.to_svg().unwrap_err()));
    msgs.push(format!(
        "{}",
        lf.write_png(Path::new("/nonexistent-dir/x/y.png"))
            .unwrap_err()
    ));
    let mut sc = scene(0.0);
    sc.width = 220;
    msgs.push(format!("{}", sc.to_png().unwrap_err()));
    msgs.push(format!(
        "{}",
        SceneFigure::write_gif(&[], 200, &out.join("none.gif")).unwrap_err()
    ));
    std::fs::write(out.join("errors.txt"), msgs.join("\n") + "\n").unwrap();
}
