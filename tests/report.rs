//! `igoal report`: a tiny run's, a tiny sweep's and a smoke `igoal reproduce` folder's
//! page, loaded in a real headless Chromium. The page's inline script marks on load how
//! many images it has and how many decoded (`<body data-images=N data-images-loaded=K>`);
//! `--dump-dom` prints the DOM after that, and the checks read it there: every figure
//! decoded, every variant, trial or difficulty-map cell in its table.
//!
//! Without a `chromium` on PATH the browser checks print `skipped: no browser ...` and
//! pass (libtest has no runtime skip; .config/nextest.toml shows their output at the end of
//! every nextest run, so the skip is reported, not taken for a pass), unless
//! `IGOAL_REQUIRE_BROWSER=1` (CI sets it), where they fail.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use super::common::TINY;
use igoal::run::{self, RunConfig};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-report-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `igoal report FOLDER` (the default page): its stdout, or its stderr as the error.
fn report(folder: &Path) -> Result<String, String> {
    let output = Command::new(env!("CARGO_BIN_EXE_igoal"))
        .arg("report")
        .arg(folder)
        .output()
        .unwrap();
    let text = |bytes| String::from_utf8(bytes).unwrap();
    match output.status.success() {
        true => Ok(text(output.stdout)),
        false => Err(text(output.stderr)),
    }
}

/// Writes the report of `folder` to `html` with the CLI and checks the files: the page
/// has `figures` images, all embedded; the Markdown twin links each to a PNG beside it.
fn write_report(folder: &Path, html: &Path, figures: usize) -> String {
    let mut command = Command::new(env!("CARGO_BIN_EXE_igoal"));
    let output = command.arg("report").arg(folder).arg("--out").arg(html);
    let output = output.output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "igoal report failed: {stderr}");
    let source = std::fs::read_to_string(html).unwrap();
    assert_eq!(
        source.matches("<img ").count(),
        figures,
        "images in {}",
        html.display()
    );
    let sources = source
        .match_indices(" src=\"")
        .map(|(at, _)| &source[at + 6..]);
    for src in sources {
        assert!(
            src.starts_with("data:image/png;base64,"),
            "an external image: {}",
            &src[..40]
        );
    }
    assert!(!source.contains("http://") && !source.contains("https://"));
    let markdown = std::fs::read_to_string(html.with_extension("md")).unwrap();
    let stem = html.file_stem().unwrap().to_str().unwrap();
    for k in 1..=figures {
        let link = format!("]({stem}-figures/figure-{k}.png)");
        assert!(
            markdown.contains(&link),
            "{link} missing in the Markdown twin"
        );
        let png = html.with_file_name(format!("{stem}-figures/figure-{k}.png"));
        assert!(
            std::fs::read(&png).unwrap().starts_with(b"\x89PNG"),
            "{}",
            png.display()
        );
    }
    source
}

/// The chromium binary, or `None` (said on stderr) when there is none and the browser is
/// not required.
fn browser() -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    let found = std::env::split_paths(&path)
        .flat_map(|dir| ["chromium", "chromium-browser"].map(|name| dir.join(name)))
        .find(|candidate| candidate.is_file());
    if found.is_none() {
        let required = std::env::var("IGOAL_REQUIRE_BROWSER").is_ok_and(|v| v == "1");
        let message = "no chromium on PATH, so the report was not checked in a browser; \
                       install Debian's `chromium` (apt-get install chromium)";
        assert!(!required, "IGOAL_REQUIRE_BROWSER=1 but {message}");
        eprintln!("skipped: no browser: {message}");
    }
    found
}

/// The DOM of `html` after loading in headless Chromium.
fn load(chromium: &Path, html: &Path) -> String {
    let profile = html.with_file_name("chromium-profile");
    // The DOM holds every figure: into a file, not a pipe nobody reads while waiting.
    let dom_path = html.with_file_name("dom.html");
    let mut child = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--virtual-time-budget=10000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("--dump-dom")
        .arg(format!("file://{}", html.display()))
        .stdout(std::fs::File::create(&dom_path).unwrap())
        .stderr(std::fs::File::create(html.with_file_name("chromium.log")).unwrap())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!(
                "chromium did not finish loading {} in 120 s",
                html.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let dom = std::fs::read_to_string(&dom_path).unwrap();
    let log = std::fs::read_to_string(html.with_file_name("chromium.log")).unwrap_or_default();
    assert!(
        status.success() && dom.contains("</html>"),
        "chromium failed ({status}): {log}"
    );
    dom
}

/// Loads `html` in the browser (when there is one) and checks that its `figures` images
/// decoded; returns the DOM.
fn check_in_browser(html: &Path, figures: usize) -> Option<String> {
    let dom = load(&browser()?, html);
    let body = &dom[dom.find("<body").expect("a body")..];
    let body = &body[..body.find('>').unwrap()];
    let images = format!("data-images=\"{figures}\"");
    let loaded = format!("data-images-loaded=\"{figures}\"");
    assert!(body.contains(&images) && body.contains(&loaded), "{body}");
    Some(dom)
}

/// The rows of the first table after `heading` in `dom` (text inside a heading or a table
/// header, not the table of contents' link to it), as their cells' text.
fn table_after(dom: &str, heading: &str) -> Vec<Vec<String>> {
    let start = dom
        .match_indices(heading)
        .map(|(at, _)| at)
        .find(|&at| {
            let tag = &dom[dom[..at].rfind('<').unwrap()..];
            tag.starts_with("<h") || tag.starts_with("<th")
        })
        .unwrap_or_else(|| panic!("no `{heading}`"));
    let table = &dom[start..];
    let table = &table[table.find("<tbody>").unwrap()..table.find("</tbody>").unwrap()];
    let rows = table.split("<tr>").skip(1);
    let cells = |row: &str| -> Vec<String> {
        let cells = row.split("<td>").skip(1);
        cells
            .map(|cell| cell[..cell.find("</td>").unwrap()].to_string())
            .collect()
    };
    rows.map(cells).collect()
}

/// The tiny sweep trial ([`TINY`]) as a run: its keys merged over its base preset.
fn tiny_run() -> RunConfig {
    let mut keys: toml::Table = TINY.parse().unwrap();
    let base = keys.remove("base").unwrap();
    let base = run::preset(base.as_str().unwrap()).unwrap();
    run::merge_config(&base, &keys).unwrap()
}

#[test]
fn a_run_report_shows_its_figures_and_final_success_in_a_browser() {
    let dir = temp_dir("run");
    let run = dir.join("run");
    run::run(&tiny_run(), Some(&run), &|_, _| {}).unwrap();
    let figures = ["success.png", "training_td_error.png"];
    let figures = figures.iter().filter(|f| run.join(f).is_file()).count();
    assert!(figures >= 1, "the run drew no figure");
    let html = dir.join("page/run.html");
    let source = write_report(&run, &html, figures);
    assert!(
        source.contains("digitflip:4,2") && source.contains("seeds = 2"),
        "the config"
    );
    // Provenance: the run recorded what started it; the page says it, and who made the page.
    let recorded = igoal::run::provenance::read(&run).expect("provenance.json");
    assert_eq!(recorded.starts.len(), 1, "{recorded:?}");
    assert!(recorded.starts[0].machine.cores >= 1);
    for expected in [
        "<dt>report made</dt>",
        "<dt>command</dt>",
        "<dt>machine</dt>",
        "<dt>wall time</dt>",
        format!("igoal {}, commit ", env!("CARGO_PKG_VERSION")).as_str(),
        recorded.starts[0].started.as_str(),
        // The report's own figure and its caption.
        "median success rate over seeds",
        "the band is the inter-quartile range",
        "training TD error (mean |TD error| of the training batches",
        "<th>env steps to 0.9</th>",
        // The per-seed table, collapsed.
        "<details><summary>Run: per seed (seeds.csv; steps are env steps)</summary><table>",
    ] {
        assert!(source.contains(expected), "`{expected}` not on the page");
    }
    if let Some(dom) = check_in_browser(&html, figures) {
        let rows = table_after(&dom, "median final success");
        assert_eq!(rows.len(), 1, "{rows:?}");
        assert_eq!(rows[0][..2], ["HER", "2"], "{rows:?}");
        let seeds = table_after(&dom, "final mean successful episode length");
        let ids: Vec<&str> = seeds.iter().map(|row| row[0].as_str()).collect();
        assert_eq!(ids, ["0", "1"], "{seeds:?}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_reproduce_report_shows_every_set_in_a_browser() {
    let dir = temp_dir("reproduce");
    let out = dir.join("reproduce");
    for set in ["difficulty-map", "her-hard", "control"] {
        let output = Command::new(env!("CARGO_BIN_EXE_igoal"))
            .args(["reproduce", set, "--smoke", "--threads", "2", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(output.status.success(), "reproduce {set}: {output:?}");
    }
    // The map's four heatmaps, then each preset's figures that exist.
    let mut figures = 4;
    for folder in [
        "her-hard/her-hard",
        "control/igoal-control",
        "control/igoal-control-4x",
    ] {
        // A run folder's training TD error, an experiment folder's candidate TD error.
        for stem in ["success", "training_td_error", "td_error"] {
            figures += out.join(folder).join(format!("{stem}.png")).is_file() as usize;
        }
    }
    let html = dir.join("page/reproduce.html");
    let source = write_report(&out, &html, figures);
    for text in [
        "difficulty-map",
        "her-hard",
        "igoal-control",
        "igoal-control-4x",
    ] {
        assert!(source.contains(text), "no {text} section");
    }
    // The sets in the paper's order, each in the table of contents; the control set's
    // presets in its order (igoal-control before igoal-control-4x).
    let headings = [
        ">1. difficulty-map</h2>",
        ">2. her-hard</h2>",
        ">7. control</h2>",
        ">Experiment: control/igoal-control (igoal-control)</h3>",
        ">Experiment: control/igoal-control-4x (igoal-control-4x)</h3>",
    ];
    let at: Vec<usize> = headings
        .iter()
        .map(|h| source.find(h).unwrap_or_else(|| panic!("no {h}")))
        .collect();
    assert!(at.windows(2).all(|w| w[0] < w[1]), "out of order: {at:?}");
    let contents = &source[source.find("<nav>").expect("contents")..];
    let contents = &contents[..contents.find("</nav>").unwrap()];
    for set in ["1. difficulty-map", "2. her-hard", "7. control"] {
        assert!(contents.contains(&format!("\">{set}</a>")), "{contents}");
    }
    // Each variant's legend entry names what it sets.
    assert!(
        source.contains("Lines: IGOAL: algo = igoal, igoal.mode = latest; IGOAL using control agent: algo = igoal, igoal.mode = control"),
        "the legend"
    );
    if let Some(dom) = check_in_browser(&html, figures) {
        let rows = table_after(&dom, "between-seed variance");
        assert_eq!(rows.len(), 63, "difficulty-map rows");
        assert_eq!(rows[0][0], "digitflip:3,1", "{:?}", rows[0]);
        let variants: Vec<String> = table_after(&dom, "igoal-control")
            .into_iter()
            .map(|row| row[0].clone())
            .collect();
        assert_eq!(
            variants,
            ["IGOAL", "IGOAL using control agent", "EHER without IGOAL"]
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[cfg(feature = "sweep")]
#[test]
fn a_sweep_report_lists_every_trial_and_shows_the_best_in_a_browser() {
    use igoal::report::BEST_TRIALS;
    use igoal::sweep::{self, Store, Sweep, SweepOptions};
    let dir = temp_dir("sweep");
    let grid =
        "[grid]\n\"dqn.learning_rate\" = [5e-4, 2e-3]\ndqn.target_update_interval = [250, 1000]";
    let text = format!("{TINY}\n{grid}\n");
    let sweep = Sweep::from_toml(&text, "tiny.toml", &dir).unwrap();
    let out = dir.join("sweep");
    let options = SweepOptions {
        jobs: 2,
        ..SweepOptions::default()
    };
    sweep::run_sweep(&sweep, &out, &options, &|_| {}).unwrap();
    let trials = Store::open(&out).unwrap().trials().unwrap();
    assert_eq!(trials.len(), 4);
    // The default page is FOLDER/report.html.
    let printed = report(&out).unwrap();
    assert!(
        printed.contains("report.html") && printed.contains("report.md"),
        "{printed}"
    );
    let html = out.join("report.html");
    let source = write_report(&out, &html, 1);
    assert!(
        source.contains("the sweep file (tiny.toml)"),
        "the sweep file"
    );
    for expected in [
        "<th>dqn.learning_rate</th><th>dqn.target_update_interval</th>",
        "Lines: trial ",
        ": dqn.learning_rate = ",
    ] {
        assert!(source.contains(expected), "`{expected}` not on the page");
    }
    if let Some(dom) = check_in_browser(&html, 1) {
        let every = table_after(&dom, "Every trial");
        let ids: Vec<String> = every.iter().map(|row| row[0].clone()).collect();
        let expected: Vec<String> = trials.iter().map(|t| t.id.to_string()).collect();
        assert_eq!(ids, expected, "every trial, by id");
        assert!(every.iter().all(|row| row[7] == "done"), "{every:?}");
        // A column per swept key, each trial's value in it.
        let mut swept: Vec<(String, String)> = every
            .iter()
            .map(|row| (row[1].clone(), row[2].clone()))
            .collect();
        swept.sort();
        let expected = [
            ("0.0005", "1000"),
            ("0.0005", "250"),
            ("0.002", "1000"),
            ("0.002", "250"),
        ];
        let expected: Vec<(String, String)> = expected
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        assert_eq!(swept, expected, "{every:?}");
        let best = table_after(&dom, "Best trials");
        assert_eq!(best.len(), BEST_TRIALS.min(trials.len()), "{best:?}");
        let medians: Vec<f64> = best.iter().map(|row| row[4].parse().unwrap()).collect();
        assert!(
            medians.windows(2).all(|w| w[0] >= w[1]),
            "best first: {medians:?}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_folder_that_is_none_of_them_is_refused_naming_what_was_expected() {
    let dir = temp_dir("none");
    std::fs::create_dir_all(dir.join("empty/sub")).unwrap();
    let error = report(&dir.join("empty")).unwrap_err();
    for expected in [
        "is not a run, experiment, reproduce or sweep folder",
        "summary.json",
        "sweep.sqlite",
        "experiment.toml",
    ] {
        assert!(error.contains(expected), "{error}");
    }
    let error = report(&dir.join("missing")).unwrap_err();
    assert!(error.contains("is not a folder"), "{error}");
    std::fs::create_dir_all(dir.join("unfinished")).unwrap();
    std::fs::write(dir.join("unfinished/config.toml"), "seeds = 1\n").unwrap();
    let error = report(&dir.join("unfinished")).unwrap_err();
    assert!(error.contains("no summary.json"), "{error}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `igoal report FOLDER --out OUT`: its stderr when it fails.
fn report_to(folder: &Path, out: &Path) -> Result<String, String> {
    let output = Command::new(env!("CARGO_BIN_EXE_igoal"))
        .arg("report")
        .arg(folder)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let text = |bytes| String::from_utf8(bytes).unwrap();
    match output.status.success() {
        true => Ok(text(output.stdout)),
        false => Err(text(output.stderr)),
    }
}

#[test]
fn a_report_replaces_only_its_own_files() {
    let dir = temp_dir("replace");
    let run = dir.join("run");
    run::run(&tiny_run(), Some(&run), &|_, _| {}).unwrap();
    let inputs: Vec<(PathBuf, Vec<u8>)> = ["seeds.csv", "config.toml", "summary.json", "status"]
        .iter()
        .map(|name| (run.join(name), std::fs::read(run.join(name)).unwrap()))
        .collect();
    // Not an .html file: the run's own files, and a Markdown name (which would have put the
    // page and its twin in one file).
    for (out, expected) in [
        (run.join("seeds.csv"), "must be an .html file"),
        (run.join("config.toml"), "must be an .html file"),
        (dir.join("x.md"), "must be an .html file"),
    ] {
        let error = report_to(&run, &out).expect_err("refused");
        assert!(error.contains(expected), "{}: {error}", out.display());
    }
    // An .html file, a Markdown twin or a figures folder that igoal did not write.
    std::fs::write(dir.join("mine.html"), "<html>my notes</html>").unwrap();
    std::fs::write(dir.join("notes.md"), "# my notes\n").unwrap();
    std::fs::create_dir_all(dir.join("pics-figures")).unwrap();
    std::fs::write(dir.join("pics-figures/holiday.jpg"), "jpeg").unwrap();
    std::fs::create_dir_all(dir.join("folder.html")).unwrap();
    for (out, expected) in [
        ("mine.html", "is not a report igoal wrote"),
        ("notes.html", "is not a report igoal wrote"),
        ("pics.html", "holds `holiday.jpg`"),
        ("folder.html", "is a folder"),
    ] {
        let error = report_to(&run, &dir.join(out)).expect_err("refused");
        assert!(error.contains(expected), "{out}: {error}");
    }
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(run.join("seeds.csv"), dir.join("link.html")).unwrap();
        let error = report_to(&run, &dir.join("link.html")).expect_err("refused");
        assert!(error.contains("symbolic link"), "{error}");
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("mine.html")).unwrap(),
        "<html>my notes</html>"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("notes.md")).unwrap(),
        "# my notes\n"
    );
    assert!(dir.join("pics-figures/holiday.jpg").is_file());
    for (path, bytes) in &inputs {
        assert_eq!(
            &std::fs::read(path).unwrap(),
            bytes,
            "{} changed",
            path.display()
        );
    }
    // Its own report it replaces, twice over (the default path and another).
    report(&run).unwrap();
    report(&run).unwrap();
    let html = dir.join("page.html");
    report_to(&run, &html).unwrap();
    report_to(&run, &html).unwrap();
    let source = std::fs::read_to_string(&html).unwrap();
    assert!(source.contains(igoal::report::HTML_MARKER), "the marker");
    let markdown = std::fs::read_to_string(html.with_extension("md")).unwrap();
    assert!(
        markdown.starts_with(igoal::report::MARKDOWN_MARKER),
        "{markdown}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A run whose files were deleted or damaged by hand: an unknown value reads `missing`,
/// never `not reached`; a missing or truncated figure is named on the page, not left out
/// silently or embedded broken.
#[test]
fn a_report_names_deleted_csvs_and_missing_or_damaged_figures() {
    let dir = temp_dir("damaged");
    let run = dir.join("run");
    run::run(&tiny_run(), Some(&run), &|_, _| {}).unwrap();
    let whole = igoal::report::page(&run).unwrap();
    assert!(whole.figures() == 2, "the tiny run draws two figures");
    std::fs::remove_file(run.join("success.csv")).unwrap();
    let png = std::fs::read(run.join("success.png")).unwrap();
    std::fs::write(run.join("success.png"), &png[..png.len() / 2]).unwrap();
    // Without its CSV the report shows the PNG training drew, checked whole first.
    std::fs::remove_file(run.join("training_td_error.csv")).unwrap();
    std::fs::remove_file(run.join("training_td_error.png")).unwrap();
    let page = igoal::report::page(&run).unwrap();
    assert_eq!(page.figures(), 0, "neither figure is embedded");
    let html = page.to_html();
    for expected in [
        "<td>missing (no success.csv)</td>",
        "success.csv is missing",
        "Figure damaged:",
        "success.png is not a whole PNG",
        "truncated",
        "Figure missing:",
        "training_td_error.png does not exist",
    ] {
        assert!(html.contains(expected), "`{expected}` not on the page");
    }
    // The per-seed table (collapsed, after it) reads seeds.csv, which is still there; the
    // head's sorting script names `not reached` as an unknown cell.
    let final_success = &html[html.find("<body>").unwrap()..html.find("<details>").unwrap()];
    assert!(
        !final_success.contains("not reached"),
        "an unknown value said `not reached`"
    );
    // A flipped byte inside the PNG fails its chunk's CRC.
    let mut flipped = png.clone();
    flipped[png.len() / 2] ^= 0x40;
    std::fs::write(run.join("success.png"), &flipped).unwrap();
    let html = igoal::report::page(&run).unwrap().to_html();
    assert!(
        html.contains("Figure damaged:")
            && (html.contains("fails its CRC") || html.contains("truncated")),
        "a damaged figure embedded"
    );
    // The Markdown twin says the same.
    let (markdown, _) = igoal::report::page(&run).unwrap().to_markdown("f");
    assert!(markdown.contains("missing (no success.csv)"), "{markdown}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Run folders written before the training TD error was named `training_td_error.*` hold
/// it as `td_error.*`: the report still draws it from there, as the training TD error.
#[test]
fn a_report_draws_an_old_run_folders_td_error_as_the_training_td_error() {
    let dir = temp_dir("old-names");
    let run = dir.join("run");
    run::run(&tiny_run(), Some(&run), &|_, _| {}).unwrap();
    let new = igoal::report::page(&run).unwrap();
    assert_eq!(new.figures(), 2, "the tiny run draws two figures");
    assert!(new.to_html().contains("(drawn from training_td_error.csv)"));
    for ext in ["csv", "svg", "png"] {
        std::fs::rename(
            run.join(format!("training_td_error.{ext}")),
            run.join(format!("td_error.{ext}")),
        )
        .unwrap();
    }
    let old = igoal::report::page(&run).unwrap();
    assert_eq!(old.figures(), 2, "the old name's figure is drawn too");
    let html = old.to_html();
    for expected in [
        "training TD error (mean |TD error| of the training batches",
        "(drawn from td_error.csv)",
    ] {
        assert!(html.contains(expected), "`{expected}` not on the page");
    }
    assert!(!html.contains("Figure missing:"), "{html}");
    // Without the old CSV, the old PNG as training drew it.
    std::fs::remove_file(run.join("td_error.csv")).unwrap();
    let png = igoal::report::page(&run).unwrap();
    assert_eq!(png.figures(), 2);
    assert!(png.to_html().contains("(td_error.png as training drew it"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The Markdown twin escapes every string as the HTML page does: a name or an error
/// shows literally, never as emphasis, a link, raw HTML, a heading or a broken table.
#[test]
fn markdown_escapes_every_string() {
    let mut page = igoal::report::Page::new("run *a* <script>");
    page.heading(2, "[x](http://e) _y_");
    page.text("# not a heading\n- not a list\n1. not a list\n<b>&amp; `code`</b>");
    page.table(
        &["a|b", "c"],
        vec![vec!["p|q\nr".into(), "0.5 **bold** ~s~".into()]],
    );
    page.figure("cap] (x)", vec![0]);
    page.code("summary *s*", "has ``` fences");
    let (markdown, _) = page.to_markdown("f");
    for expected in [
        "# run \\*a\\* \\<script\\>\n",
        "## \\[x\\](http://e) \\_y\\_\n",
        "\\# not a heading\n\\- not a list\n1\\. not a list\n\\<b\\>\\&amp; \\`code\\`\\</b\\>\n",
        "| a\\|b | c |\n",
        "| p\\|q r | 0.5 \\*\\*bold\\*\\* \\~s\\~ |\n",
        "![cap\\] (x)](f/figure-1.png)",
        "summary \\*s\\*:\n\n````\nhas ``` fences\n````\n",
    ] {
        assert!(
            markdown.contains(expected),
            "{expected:?} not in:\n{markdown}"
        );
    }
    assert!(!markdown.contains("<script>") && !markdown.contains("<b>"));
}

/// A table sorts by the clicked header in a real browser: numbers numerically (an IQR
/// `2 to 3` by its first), unknown cells (`-`, `NaN`, `not reached`) last both ways, in
/// their order; a text column as text. The page's own script does it (a test script
/// appended to a copy only clicks and records the order).
#[test]
fn tables_sort_by_a_clicked_header_in_a_browser() {
    let dir = temp_dir("sort");
    let mut page = igoal::report::Page::new("sorting");
    let rows = [
        ("a", "0.5"),
        ("b", "-"),
        ("c", "0.25"),
        ("d", "10"),
        ("e", "NaN"),
        ("f", "2 to 3"),
        ("g", "not reached"),
    ];
    let rows = rows.iter().map(|(a, b)| vec![a.to_string(), b.to_string()]);
    page.table(&["name", "value"], rows.collect());
    let html = dir.join("sort.html");
    page.write(&html).unwrap();
    let source = std::fs::read_to_string(&html).unwrap();
    assert!(
        !source.contains("<script src") && !source.contains("http"),
        "an external script"
    );
    let clicks = "<script>addEventListener('load',()=>{\
        const order=()=>[...document.querySelectorAll('tbody tr')].map(r=>r.cells[0].textContent).join('');\
        const th=document.querySelectorAll('thead th');\
        th[1].click();document.body.dataset.up=order();\
        th[1].click();document.body.dataset.down=order();\
        th[0].click();th[0].click();document.body.dataset.text=order();})</script>";
    let clicked = dir.join("clicked.html");
    std::fs::write(
        &clicked,
        source.replace("</body>", &format!("{clicks}</body>")),
    )
    .unwrap();
    let Some(chromium) = browser() else {
        return;
    };
    let dom = load(&chromium, &clicked);
    let body = &dom[dom.find("<body").expect("a body")..];
    let body = &body[..body.find('>').unwrap()];
    for expected in [
        "data-up=\"cafdbeg\"",
        "data-down=\"dfacbeg\"",
        "data-text=\"gfedcba\"",
    ] {
        assert!(body.contains(expected), "{expected} not in {body}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
