//! A report page: headings, text, tables, figures and collapsible code blocks, written as
//! one self-contained HTML file (inline CSS, figures as PNG data URIs, no external resource,
//! so it opens offline) and a Markdown twin beside it (`NAME.md`, its figures as PNG files in
//! `NAME-figures/`).
//!
//! Every page carries a marker, [`HTML_MARKER`] in the HTML head and [`MARKDOWN_MARKER`] on the
//! Markdown twin's first line, and [`Page::write`] replaces only files that carry it (or the
//! fixed opening that pages written before the marker existed have): anything else at a
//! report's paths (a run's `seeds.csv`, a device node, a folder, a symlink) is refused,
//! never overwritten.
//!
//! A tiny inline script marks, on load, how many of the page's images decoded: `<body
//! data-images="N" data-images-loaded="K">`, which a headless browser's `--dump-dom` shows.
//! Another sorts a table by the column whose header is clicked (again: the other way):
//! numerically when every known cell of the column starts with a number (an IQR `0.9 to
//! 1.0` by its first), else as text; an unknown cell (empty, `-`, `NaN`, `missing ...`,
//! `not reached`, `unknown`) always last, and equal cells keep their order. Both are plain
//! inline JavaScript: the page still loads nothing.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::output::{ReportError, write_atomic};

/// One block of a [`Page`], in order.
#[derive(Clone, Debug)]
enum Block {
    Heading(u8, String),
    Text(String),
    Table(Vec<String>, Vec<Vec<String>>),
    /// A table under a summary line, collapsed in HTML.
    Details(String, Vec<String>, Vec<Vec<String>>),
    /// Named values (the provenance header).
    Facts(Vec<(String, String)>),
    /// The table of contents: every heading of levels 2 and 3 on the page, linked.
    Contents,
    Figure(String, Vec<u8>),
    Code(String, String),
}

/// A report page (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct Page {
    pub title: String,
    blocks: Vec<Block>,
}

/// The marker in the head of every HTML page this module writes: [`Page::write`] replaces an
/// existing file only if it carries it.
pub const HTML_MARKER: &str = "<meta name=\"generator\" content=\"igoal report\">";

/// The first line of every Markdown twin (an HTML comment, invisible when rendered).
pub const MARKDOWN_MARKER: &str = "<!-- generator: igoal report (it replaces this file) -->";

/// How pages written before the markers existed begin: they are replaced too.
const LEGACY_HTML: &str =
    "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>igoal report";
const LEGACY_MARKDOWN: &str = "# igoal report";

/// How many bytes of an existing file are read to find its marker.
const MARKER_WINDOW: usize = 1024;

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:72rem;margin:2rem auto;\
padding:0 1rem;color:#222;line-height:1.45}h1,h2,h3{line-height:1.2}h2{border-bottom:1px solid \
#ddd;padding-bottom:.2rem;margin-top:2.5rem}table{border-collapse:collapse;margin:1rem 0;\
font-size:.92rem}th,td{border:1px solid #ccc;padding:.3rem .6rem;text-align:left;\
vertical-align:top}th{background:#f2f2f2}tr:nth-child(even) td{background:#fafafa}\
figure{margin:1rem 0}img{max-width:100%;height:auto;border:1px solid #eee}figcaption{\
color:#555;font-size:.9rem}pre{background:#f6f8fa;padding:.8rem;overflow-x:auto;\
font-size:.85rem}summary{cursor:pointer;color:#0645ad}thead th{cursor:pointer;\
user-select:none}th[aria-sort=ascending]::after{content:\" \\25B2\"}\
th[aria-sort=descending]::after{content:\" \\25BC\"}dl{display:grid;\
grid-template-columns:max-content auto;gap:.15rem 1rem;font-size:.92rem}dt{color:#555}\
dd{margin:0}nav li{margin:.1rem 0}nav .sub{margin-left:1.5rem}";

const ONLOAD: &str = "addEventListener('load',()=>{const i=[...document.images];\
document.body.dataset.images=i.length;document.body.dataset.imagesLoaded=\
i.filter(x=>x.complete&&x.naturalWidth>0).length})";

/// Sorts a table by the clicked header's column (see the module docs).
const SORT: &str = "document.addEventListener('click',e=>{const th=e.target.closest('thead th');\
if(!th)return;const table=th.closest('table'),body=table.tBodies[0];if(!body)return;\
const heads=[...th.parentNode.children],col=heads.indexOf(th);\
const up=th.getAttribute('aria-sort')!=='ascending';\
heads.forEach(h=>h.removeAttribute('aria-sort'));\
th.setAttribute('aria-sort',up?'ascending':'descending');\
const rows=[...body.rows].map((r,i)=>{const t=(r.cells[col]?r.cells[col].textContent:'').trim();\
const n=/^[-+]?(\\d|\\.\\d)/.test(t)?parseFloat(t):NaN;\
const unknown=t===''||t==='-'||/^(nan|missing|not reached|unknown)/i.test(t);\
return{r,i,t,n,unknown}});\
const numeric=rows.every(x=>x.unknown||!isNaN(x.n));\
rows.sort((a,b)=>{if(a.unknown!==b.unknown)return a.unknown?1:-1;if(a.unknown)return a.i-b.i;\
const c=numeric?a.n-b.n:a.t.localeCompare(b.t,undefined,{numeric:true});\
return(up?c:-c)||a.i-b.i});rows.forEach(x=>body.appendChild(x.r))})";

impl Page {
    pub fn new(title: impl Into<String>) -> Self {
        Page {
            title: title.into(),
            blocks: Vec::new(),
        }
    }

    /// A section heading; `level` 2 is a section, 3 a subsection (clamped to 2..=6).
    pub fn heading(&mut self, level: u8, text: impl Into<String>) {
        self.blocks
            .push(Block::Heading(level.clamp(2, 6), text.into()));
    }

    pub fn text(&mut self, text: impl Into<String>) {
        self.blocks.push(Block::Text(text.into()));
    }

    /// A table; every row should have the header's length.
    pub fn table(&mut self, header: &[&str], rows: Vec<Vec<String>>) {
        let header = header.iter().map(|h| h.to_string()).collect();
        self.blocks.push(Block::Table(header, rows));
    }

    /// A figure from its PNG bytes.
    pub fn figure(&mut self, caption: impl Into<String>, png: Vec<u8>) {
        self.blocks.push(Block::Figure(caption.into(), png));
    }

    /// A code block (a config, a sweep file) under a summary line, collapsed in HTML.
    pub fn code(&mut self, summary: impl Into<String>, text: impl Into<String>) {
        self.blocks.push(Block::Code(summary.into(), text.into()));
    }

    /// Appends `other`'s blocks (its title aside).
    pub fn append(&mut self, other: Page) {
        self.blocks.extend(other.blocks);
    }

    /// The number of figures.
    pub fn figures(&self) -> usize {
        let is_figure = |b: &&Block| matches!(b, Block::Figure(..));
        self.blocks.iter().filter(is_figure).count()
    }

    /// A table under a summary line, collapsed in HTML (`<details>`): a per-seed table.
    pub fn details_table(
        &mut self,
        summary: impl Into<String>,
        header: &[&str],
        rows: Vec<Vec<String>>,
    ) {
        let header = header.iter().map(|h| h.to_string()).collect();
        self.blocks
            .push(Block::Details(summary.into(), header, rows));
    }

    /// Named values, one a line (a provenance header).
    pub fn facts(&mut self, facts: Vec<(String, String)>) {
        self.blocks.push(Block::Facts(facts));
    }

    /// A table of contents here: every heading of levels 2 and 3 on the page (those added
    /// later too), each linked to its heading.
    pub fn contents(&mut self) {
        self.blocks.push(Block::Contents);
    }

    /// The headings of levels 2 and 3, with their anchors (`s-K`, K counting every heading).
    fn outline(&self) -> Vec<(u8, String, String)> {
        let headings = self.blocks.iter().filter_map(|block| match block {
            Block::Heading(level, text) => Some((*level, text)),
            _ => None,
        });
        let anchored = headings.enumerate();
        anchored
            .filter(|(_, (level, _))| *level <= 3)
            .map(|(k, (level, text))| (level, text.clone(), format!("s-{}", k + 1)))
            .collect()
    }

    /// The HTML document.
    pub fn to_html(&self) -> String {
        let mut out = format!(
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
             {HTML_MARKER}<title>{}</title><style>{STYLE}</style><script>{ONLOAD}\n{SORT}\
             </script></head>\n<body>\n<h1>{0}</h1>\n",
            escape(&self.title)
        );
        let table = |out: &mut String, header: &[String], rows: &[Vec<String>]| {
            out.push_str("<table><thead><tr>");
            for cell in header {
                let _ = write!(out, "<th>{}</th>", escape(cell));
            }
            out.push_str("</tr></thead><tbody>\n");
            for row in rows {
                out.push_str("<tr>");
                for cell in row {
                    let _ = write!(out, "<td>{}</td>", escape(cell));
                }
                out.push_str("</tr>\n");
            }
            out.push_str("</tbody></table>\n");
        };
        let mut headings = 0;
        for block in &self.blocks {
            let _ = match block {
                Block::Heading(level, text) => {
                    headings += 1;
                    writeln!(
                        out,
                        "<h{level} id=\"s-{headings}\">{}</h{level}>",
                        escape(text)
                    )
                }
                Block::Text(text) => writeln!(out, "<p>{}</p>", escape(text)),
                Block::Table(header, rows) => {
                    table(&mut out, header, rows);
                    Ok(())
                }
                Block::Details(summary, header, rows) => {
                    let _ = write!(out, "<details><summary>{}</summary>", escape(summary));
                    table(&mut out, header, rows);
                    writeln!(out, "</details>")
                }
                Block::Facts(facts) => {
                    out.push_str("<dl class=\"provenance\">");
                    for (name, value) in facts {
                        let _ = write!(out, "<dt>{}</dt><dd>{}</dd>", escape(name), escape(value));
                    }
                    writeln!(out, "</dl>")
                }
                Block::Contents => {
                    out.push_str("<nav><h2>Contents</h2><ul>\n");
                    for (level, text, anchor) in self.outline() {
                        let class = if level > 2 { " class=\"sub\"" } else { "" };
                        let _ = writeln!(
                            out,
                            "<li{class}><a href=\"#{anchor}\">{}</a></li>",
                            escape(&text)
                        );
                    }
                    writeln!(out, "</ul></nav>")
                }
                Block::Figure(caption, png) => writeln!(
                    out,
                    "<figure><img alt=\"{0}\" src=\"data:image/png;base64,{1}\">\
                     <figcaption>{0}</figcaption></figure>",
                    escape(caption),
                    base64(png)
                ),
                Block::Code(summary, text) => writeln!(
                    out,
                    "<details><summary>{}</summary><pre>{}</pre></details>",
                    escape(summary),
                    escape(text)
                ),
            };
        }
        out.push_str("</body></html>\n");
        out
    }

    /// The Markdown document, its figures linked as `{figures}/figure-K.png`, and those
    /// files' names and bytes. Every string is escaped as the HTML page escapes it: text
    /// reads literally (no emphasis, links, raw HTML or headings from a name or an error),
    /// a table cell keeps its pipes, and a code block's fence is longer than any run of
    /// backticks in it.
    pub fn to_markdown(&self, figures: &str) -> (String, Vec<(String, &[u8])>) {
        let mut out = format!(
            "{MARKDOWN_MARKER}\n# {}\n",
            markdown_escape(&one_line(&self.title), false)
        );
        let mut files = Vec::new();
        let cell = |text: &str| markdown_escape(&one_line(text), false);
        for block in &self.blocks {
            let _ = match block {
                Block::Heading(level, text) => {
                    writeln!(out, "\n{} {}", "#".repeat(*level as usize), cell(text))
                }
                Block::Text(text) => writeln!(out, "\n{}", markdown_escape(text, true)),
                Block::Table(header, rows) => {
                    out.push('\n');
                    out.push_str(&markdown_table(header, rows));
                    Ok(())
                }
                Block::Details(summary, header, rows) => {
                    let table = markdown_table(header, rows);
                    write!(out, "\n{}:\n\n{table}", cell(summary))
                }
                Block::Facts(facts) => {
                    out.push('\n');
                    for (name, value) in facts {
                        let _ = writeln!(out, "- {}: {}", cell(name), cell(value));
                    }
                    Ok(())
                }
                Block::Contents => {
                    out.push_str("\nContents:\n\n");
                    for (level, text, _) in self.outline() {
                        let indent = if level > 2 { "  " } else { "" };
                        // Block escaping: a `1. set` stays text, not a nested list.
                        let text = markdown_escape(&one_line(&text), true);
                        let _ = writeln!(out, "{indent}- {text}");
                    }
                    Ok(())
                }
                Block::Figure(caption, png) => {
                    let name = format!("figure-{}.png", files.len() + 1);
                    let link = format!("{figures}/{name}");
                    files.push((name, png.as_slice()));
                    writeln!(out, "\n![{}]({link})", cell(caption))
                }
                Block::Code(summary, text) => {
                    let fence = "`".repeat(longest_run(text, '`').max(2) + 1);
                    writeln!(out, "\n{}:\n\n{fence}\n{text}\n{fence}", cell(summary))
                }
            };
        }
        (out, files)
    }

    /// Writes the HTML page to `html`, the Markdown twin to the same path with extension
    /// `md`, and its figures into `<stem>-figures/` beside them (figures of an earlier
    /// report there are replaced). Returns the HTML and Markdown paths.
    ///
    /// Nothing but an earlier report is replaced: `html` must end in `.html` (or `.htm`), and
    /// each of the three paths must be absent or hold what this writer wrote (a regular
    /// file with the marker; a folder of `figure-K.png` files only), else
    /// [`ReportError::Refused`] before anything is written.
    pub fn write(&self, html: &Path) -> Result<(PathBuf, PathBuf), ReportError> {
        let refuse = |path: &Path, reason: String| ReportError::Refused {
            path: path.to_path_buf(),
            reason,
        };
        let is_html = html
            .extension()
            .and_then(|extension| extension.to_str())
            .is_some_and(|extension| {
                extension.eq_ignore_ascii_case("html") || extension.eq_ignore_ascii_case("htm")
            });
        if !is_html {
            return Err(refuse(
                html,
                "a report's --out must be an .html file (its Markdown twin goes beside it as \
                 NAME.md, its figures in NAME-figures/); name one ending in .html"
                    .into(),
            ));
        }
        let markdown = html.with_extension("md");
        let stem = html.file_stem().unwrap_or_default().to_string_lossy();
        let folder = html.with_file_name(format!("{stem}-figures"));
        check_replaceable(html, &[HTML_MARKER, LEGACY_HTML])?;
        check_replaceable(&markdown, &[MARKDOWN_MARKER, LEGACY_MARKDOWN])?;
        check_figures_folder(&folder)?;
        let (text, files) = self.to_markdown(&format!("{stem}-figures"));
        if folder.is_dir() {
            std::fs::remove_dir_all(&folder).map_err(|source| ReportError::Io {
                op: "remove",
                path: folder.clone(),
                source,
            })?;
        }
        for (name, bytes) in files {
            write_atomic(&folder.join(name), bytes)?;
        }
        write_atomic(&markdown, text.as_bytes())?;
        write_atomic(html, self.to_html().as_bytes())?;
        Ok((html.to_path_buf(), markdown))
    }
}

/// Refuses `path` unless it is absent, or a regular file whose first bytes hold one of
/// `markers` (a report this writer wrote).
fn check_replaceable(path: &Path, markers: &[&str]) -> Result<(), ReportError> {
    let io = |source| ReportError::Io {
        op: "inspect",
        path: path.to_path_buf(),
        source,
    };
    let metadata = match std::fs::symlink_metadata(path) {
        Ok(metadata) => metadata,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(error) => return Err(io(error)),
    };
    let refuse = |reason: String| ReportError::Refused {
        path: path.to_path_buf(),
        reason,
    };
    if !metadata.file_type().is_file() {
        return Err(refuse(format!(
            "exists and is {}; igoal report replaces only a report it wrote, so it leaves this \
             alone: choose another --out",
            crate::atomic_file::file_kind(metadata.file_type())
        )));
    }
    let mut head = Vec::with_capacity(MARKER_WINDOW);
    std::io::Read::read_to_end(
        &mut std::io::Read::take(std::fs::File::open(path).map_err(io)?, MARKER_WINDOW as u64),
        &mut head,
    )
    .map_err(io)?;
    let head = String::from_utf8_lossy(&head);
    if markers.iter().any(|marker| head.contains(marker)) {
        return Ok(());
    }
    Err(refuse(format!(
        "exists and is not a report igoal wrote (its first {MARKER_WINDOW} bytes lack the \
         marker `{}`); igoal report never replaces other files: choose another --out, or \
         remove the file if it is not needed",
        markers[0]
    )))
}

/// Refuses an existing figures folder unless it holds only `figure-K.png` files.
fn check_figures_folder(folder: &Path) -> Result<(), ReportError> {
    let io = |source| ReportError::Io {
        op: "inspect",
        path: folder.to_path_buf(),
        source,
    };
    let metadata = match std::fs::symlink_metadata(folder) {
        Ok(metadata) => metadata,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(error) => return Err(io(error)),
    };
    let refuse = |reason: String| ReportError::Refused {
        path: folder.to_path_buf(),
        reason,
    };
    if !metadata.file_type().is_dir() {
        return Err(refuse(format!(
            "exists and is {}, where the report's figures folder goes; choose another --out",
            crate::atomic_file::file_kind(metadata.file_type())
        )));
    }
    for entry in std::fs::read_dir(folder).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        let is_figure = name
            .strip_prefix("figure-")
            .and_then(|rest| rest.strip_suffix(".png"))
            .is_some_and(|k| !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()));
        let regular = entry.file_type().map_err(io)?.is_file();
        if !(is_figure && regular) {
            return Err(refuse(format!(
                "holds `{name}`, which no report wrote (a report's figures folder holds only \
                 figure-K.png files, and is replaced whole); choose another --out"
            )));
        }
    }
    Ok(())
}

/// A Markdown table, every cell escaped (see [`Page::to_markdown`]).
fn markdown_table(header: &[String], rows: &[Vec<String>]) -> String {
    let line = |cells: &[String]| {
        let cells: Vec<String> = cells
            .iter()
            .map(|c| markdown_escape(&one_line(c), false))
            .collect();
        format!("| {} |\n", cells.join(" | "))
    };
    let mut out = line(header);
    out.push_str(&line(&vec!["---".to_string(); header.len()]));
    rows.iter().for_each(|row| out.push_str(&line(row)));
    out
}

/// `text` with its line breaks as spaces (a heading, a table cell, a caption: one line).
fn one_line(text: &str) -> String {
    text.replace(['\r', '\n'], " ")
}

/// The longest run of `c` in `text`.
fn longest_run(text: &str, c: char) -> usize {
    text.split(|other| other != c)
        .map(str::len)
        .max()
        .unwrap_or(0)
}

/// `text` as literal Markdown (CommonMark): every ASCII punctuation character that can
/// start inline markup is backslash-escaped (emphasis, code, links, images, raw HTML,
/// entities, table pipes), and for a paragraph (`block`) also what would open a block at
/// a line's start (`#`, a list marker `-`, `+`, `1.`, `1)`, a thematic break, a setext
/// underline `=`; `>` is escaped everywhere).
fn markdown_escape(text: &str, block: bool) -> String {
    const INLINE: &[char] = &['\\', '`', '*', '_', '[', ']', '<', '>', '|', '!', '&', '~'];
    let mut out = String::with_capacity(text.len() + text.len() / 8);
    for (index, line) in text.split('\n').enumerate() {
        if index > 0 {
            out.push('\n');
        }
        let body = line.trim_start();
        out.push_str(&line[..line.len() - body.len()]);
        // A block marker at the line's start: `#`, `-`, `+`, `=`, or digits then `.`/`)`.
        let digits = body.bytes().take_while(u8::is_ascii_digit).count();
        let marker = match body[digits..].chars().next() {
            _ if !block => None,
            Some('.' | ')') if digits > 0 => Some(digits),
            Some('#' | '-' | '+' | '=') if digits == 0 => Some(0),
            _ => None,
        };
        for (at, c) in body.char_indices() {
            if INLINE.contains(&c) || marker == Some(at) {
                out.push('\\');
            }
            out.push(c);
        }
    }
    out
}

fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            c => out.push(c),
        }
    }
    out
}

/// Standard base64 with padding (RFC 4648).
fn base64(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let word = chunk
            .iter()
            .enumerate()
            .fold(0u32, |word, (i, &b)| word | (b as u32) << (16 - 8 * i));
        for i in 0..4 {
            out.push(if i <= chunk.len() {
                DIGITS[(word >> (18 - 6 * i) & 63) as usize] as char
            } else {
                '='
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc_4648_vectors() {
        let cases = [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v")];
        for (input, expected) in cases.into_iter().chain([("foobar", "Zm9vYmFy")]) {
            assert_eq!(base64(input.as_bytes()), expected, "{input}");
        }
    }

    #[test]
    fn html_escapes_and_markdown_links_figures() {
        let mut page = Page::new("a <b> & c");
        page.heading(2, "Results");
        page.table(
            &["variant", "median"],
            vec![vec!["x|y".into(), "0.5".into()]],
        );
        page.figure("success", vec![1, 2, 3]);
        page.code("config.toml", "seeds = 2");
        let html = page.to_html();
        assert!(html.contains("<h1>a &lt;b&gt; &amp; c</h1>"), "{html}");
        assert!(
            html.contains("src=\"data:image/png;base64,AQID\""),
            "{html}"
        );
        assert!(!html.contains("http"), "an external resource: {html}");
        let (markdown, files) = page.to_markdown("r-figures");
        assert!(markdown.contains("| x\\|y | 0.5 |"), "{markdown}");
        assert!(
            markdown.contains("![success](r-figures/figure-1.png)"),
            "{markdown}"
        );
        assert_eq!(files, vec![("figure-1.png".to_string(), &[1u8, 2, 3][..])]);
        assert_eq!(page.figures(), 1);
    }

    #[test]
    fn contents_link_every_heading_and_details_collapse_a_table() {
        let mut page = Page::new("r");
        page.facts(vec![("made".into(), "today".into())]);
        page.contents();
        page.heading(2, "1. set");
        page.heading(3, "Experiment <x>");
        page.heading(4, "too deep");
        page.details_table("per seed", &["seed"], vec![vec!["0".into()]]);
        let html = page.to_html();
        let nav = &html[html.find("<nav>").unwrap()..html.find("</nav>").unwrap()];
        assert!(
            nav.contains("<li><a href=\"#s-1\">1. set</a></li>"),
            "{nav}"
        );
        assert!(
            nav.contains("<li class=\"sub\"><a href=\"#s-2\">Experiment &lt;x&gt;</a></li>"),
            "{nav}"
        );
        assert!(!nav.contains("too deep"), "{nav}");
        assert!(
            html.contains("<h3 id=\"s-2\">Experiment &lt;x&gt;</h3>"),
            "{html}"
        );
        assert!(html.contains("<dt>made</dt><dd>today</dd>"), "{html}");
        assert!(
            html.contains("<details><summary>per seed</summary><table><thead><tr><th>seed</th>"),
            "{html}"
        );
        let (markdown, _) = page.to_markdown("f");
        for expected in [
            "- made: today\n",
            "Contents:\n\n- 1\\. set\n  - Experiment \\<x\\>\n",
            "per seed:\n\n| seed |\n| --- |\n| 0 |\n",
        ] {
            assert!(
                markdown.contains(expected),
                "{expected:?} not in {markdown}"
            );
        }
    }
}
