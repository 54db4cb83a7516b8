//! The report's figures: drawn by the report from a folder's curve CSVs (`success.csv`; a
//! run's `training_td_error.csv`, an experiment's `td_error.csv`; an experiment's with its
//! `variant` column), its y-axis saying what the line is (the median over seeds) and its
//! caption that the band is the inter-quartile range; a folder whose CSV is missing or
//! unreadable shows the PNG that training drew instead (checked whole first), captioned the
//! same. The run folders' own figures are never redrawn.

use std::path::Path;

use crate::error::{Error, Result};
use crate::figures::{Figure as _, LineFigure};
use crate::output::{Curve, CurvePoint, read_curve_csv};

/// The x-axis of every report figure: `success.csv`'s `episode` column holds env steps.
pub const X_LABEL: &str = "Env steps";

/// What the band of every report figure is, for captions.
pub const BAND: &str = "the band is the inter-quartile range (25th to 75th percentile) over \
                        seeds; x: env steps (the CSV's `episode` column)";

/// One figure the report shows: its file stem in the folder, the y-axis, the caption.
pub struct Plot<'a> {
    pub stem: &'a str,
    pub title: String,
    pub y_label: &'a str,
    pub caption: String,
    /// The y range is `[0, 1]` (a success rate).
    pub rate: bool,
}

/// Adds `plot` drawn from `<dir>/<stem>.csv`, the series labelled by `label` (a run's
/// CSV: `label("")`; an experiment's: `label(variant slug)`, `None` leaves the variant
/// out). Without a readable CSV, the folder's `<stem>.png` as training drew it (see
/// [`embed`]; `expected` says whether its absence is worth saying).
pub fn plot(
    page: &mut crate::report::Page,
    dir: &Path,
    plot: Plot,
    label: &dyn Fn(&str) -> Option<String>,
    expected: bool,
) -> Result<()> {
    let csv = dir.join(format!("{}.csv", plot.stem));
    let (series, why) = match csv.is_file() {
        true => match read_curves(&csv) {
            Ok(series) => (series, "it has no point to draw"),
            Err(_) => (Vec::new(), "it is unreadable"),
        },
        false => (Vec::new(), "it is missing"),
    };
    let mut figure = LineFigure::new(plot.title, X_LABEL, plot.y_label);
    if plot.rate {
        figure.y_range = Some((0.0, 1.0));
    }
    for (variant, curve) in series {
        if let Some(label) = label(&variant) {
            figure.push(label, curve);
        }
    }
    let stem = plot.stem;
    let lines: Vec<&str> = figure.series.iter().map(|s| s.label.as_str()).collect();
    let drawn = match lines.is_empty() {
        true => format!("{} (drawn from {stem}.csv); {BAND}", plot.caption),
        false => format!(
            "{} (drawn from {stem}.csv); {BAND}. Lines: {}.",
            plot.caption,
            lines.join("; ")
        ),
    };
    let copied = |why: &str| {
        format!(
            "{} ({stem}.png as training drew it: {stem}.csv, which the report draws from, \
             {why}); {BAND}",
            plot.caption
        )
    };
    match figure.series.is_empty() {
        true => embed(page, dir, stem, copied(why), expected),
        false => match figure.to_png() {
            Ok(png) => {
                page.figure(drawn, png);
                Ok(())
            }
            // No finite point to draw: as for a missing CSV.
            Err(_) => embed(page, dir, stem, copied("has no finite point"), expected),
        },
    }
}

/// The curves of a curve CSV: a run's `episode,median,lq,uq` (one, named ``), or an
/// experiment's `variant,episode,median,lq,uq` (one per variant, in order of appearance).
pub fn read_curves(path: &Path) -> Result<Vec<(String, Curve)>> {
    let text = std::fs::read_to_string(path).map_err(|error| Error::io(path, error))?;
    if !text.starts_with("variant,") {
        return Ok(vec![(String::new(), read_curve_csv(path)?)]);
    }
    let bad = |line: usize, what: String| {
        Error::Message(format!("{} line {line}: {what}", path.display()))
    };
    let mut curves: Vec<(String, Curve)> = Vec::new();
    for (index, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let [variant, step, median, lq, uq] = fields[..] else {
            return Err(bad(
                index + 1,
                format!("{} fields, expected 5", fields.len()),
            ));
        };
        let value = |s: &str| {
            s.parse::<f64>()
                .map_err(|e| bad(index + 1, format!("value {s:?}: {e}")))
        };
        let point = CurvePoint {
            step: step
                .parse()
                .map_err(|e| bad(index + 1, format!("episode {step:?}: {e}")))?,
            median: value(median)?,
            lq: value(lq)?,
            uq: value(uq)?,
        };
        match curves.iter_mut().find(|(name, _)| name == variant) {
            Some((_, curve)) => curve.points.push(point),
            None => curves.push((
                variant.to_string(),
                Curve {
                    points: vec![point],
                },
            )),
        }
    }
    Ok(curves)
}

/// Adds `<dir>/<stem>.png` as a figure when the file exists and is a whole PNG. A damaged
/// one (truncated, a flipped byte) is left out and the page says so, as it does for a
/// missing one when `expected` (the folder's data says the run drew it).
pub fn embed(
    page: &mut crate::report::Page,
    dir: &Path,
    stem: &str,
    caption: String,
    expected: bool,
) -> Result<()> {
    let path = dir.join(format!("{stem}.png"));
    if !path.is_file() {
        if expected {
            page.text(format!(
                "Figure missing: {} does not exist, so \"{caption}\" is not shown (the file \
                 was removed, or the run stopped before drawing it).",
                path.display()
            ));
        }
        return Ok(());
    }
    let bytes = std::fs::read(&path).map_err(|error| Error::io(&path, error))?;
    match check_png(&bytes) {
        Ok(()) => page.figure(caption, bytes),
        Err(problem) => page.text(format!(
            "Figure damaged: {} is not a whole PNG ({problem}), so \"{caption}\" is not \
             shown.",
            path.display()
        )),
    }
    Ok(())
}

/// Whether `bytes` are a whole PNG file: the signature, then chunks whose CRCs hold, the
/// last an `IEND` that ends the file. Reads nothing past `bytes` and allocates nothing.
fn check_png(bytes: &[u8]) -> std::result::Result<(), String> {
    const SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";
    if bytes.len() < 8 || &bytes[..8] != SIGNATURE {
        return Err(format!("{} bytes without the PNG signature", bytes.len()));
    }
    let mut at = 8;
    let mut chunks = 0;
    loop {
        let Some(head) = bytes.get(at..at + 8) else {
            return Err(format!(
                "it ends after {chunks} chunks at byte {at} of {}, before the IEND chunk \
                 (the file is truncated)",
                bytes.len()
            ));
        };
        let length = u32::from_be_bytes(head[..4].try_into().expect("4 bytes")) as usize;
        let kind = &head[4..8];
        let end = (at + 8)
            .checked_add(length)
            .and_then(|end| end.checked_add(4));
        let Some(chunk) = end.and_then(|end| bytes.get(at + 4..end)) else {
            return Err(format!(
                "chunk {chunks} ({}) is cut short at byte {} (the file is truncated)",
                String::from_utf8_lossy(kind),
                bytes.len()
            ));
        };
        let (body, stored) = chunk.split_at(chunk.len() - 4);
        let stored = u32::from_be_bytes(stored.try_into().expect("4 bytes"));
        if crc32fast::hash(body) != stored {
            return Err(format!(
                "chunk {chunks} ({}) fails its CRC (the file is damaged)",
                String::from_utf8_lossy(kind)
            ));
        }
        at += 12 + length;
        chunks += 1;
        if kind == b"IEND" {
            return match at == bytes.len() {
                true => Ok(()),
                false => Err(format!("{} bytes follow the IEND chunk", bytes.len() - at)),
            };
        }
    }
}
