//! The one rule for writing metric numbers to CSV and JSON files: round to
//! [`SIGNIFICANT_DIGITS`] significant digits, then write the shortest decimal that reads
//! back as that rounded value.
//!
//! Quartile interpolation, means and sums leave float noise in the last bits
//! (`0.9624999999999999` for 0.9625, `0.30000000000000004` for 0.3) that shortest
//! round-trip formatting faithfully prints. Thirteen significant digits drop that noise
//! (it sits at the 16th and 17th digit) and move a value by at most half a unit in its 13th
//! digit, 5e-13 of itself, under the 1e-12 that any figure or comparison here could see.
//! Whole numbers (counts, steps) are written as they are, NaN as `NaN` in CSV and `null`
//! in JSON, infinities as before. [`rounded`] is the rule; [`csv`] and the JSON writers
//! ([`to_json_pretty`], [`to_json`]) apply it, so every writer of metric numbers (run and
//! experiment CSVs, `summary.json`, `metrics.jsonl`, `difficulty.csv`, the sweep store and
//! every `--json` report) writes the same digits.

use std::io;

use serde::Serialize;
use serde_json::ser::{CompactFormatter, Formatter, PrettyFormatter};

/// The significant digits a metric is written with.
pub const SIGNIFICANT_DIGITS: usize = 13;

/// `value` rounded to [`SIGNIFICANT_DIGITS`] significant digits; whole numbers, zeros,
/// NaN and infinities unchanged.
pub fn rounded(value: f64) -> f64 {
    if !value.is_finite() || value.fract() == 0.0 {
        return value;
    }
    format!("{value:.*e}", SIGNIFICANT_DIGITS - 1)
        .parse()
        .expect("Rust parses the scientific notation it writes")
}

/// A metric as a CSV field: the shortest decimal of [`rounded`]`(value)` (Rust's `{}` for
/// `f64`: no exponent, `NaN`, `inf`).
pub fn csv(value: f64) -> String {
    rounded(value).to_string()
}

/// A serde_json formatter that writes every `f64` [`rounded`] (NaN and infinities never
/// reach it: serde_json writes them as `null`).
struct Rounding<F>(F);

macro_rules! delegate {
    ($($name:ident($($arg:ident: $ty:ty),*)),* $(,)?) => {$(
        fn $name<W: ?Sized + io::Write>(&mut self, writer: &mut W $(, $arg: $ty)*) -> io::Result<()> {
            self.0.$name(writer $(, $arg)*)
        }
    )*};
}

impl<F: Formatter> Formatter for Rounding<F> {
    fn write_f64<W: ?Sized + io::Write>(&mut self, writer: &mut W, value: f64) -> io::Result<()> {
        self.0.write_f64(writer, rounded(value))
    }

    delegate!(
        begin_array(),
        end_array(),
        begin_array_value(first: bool),
        end_array_value(),
        begin_object(),
        end_object(),
        begin_object_key(first: bool),
        end_object_key(),
        begin_object_value(),
        end_object_value(),
    );
}

fn write_with<F: Formatter>(value: &impl Serialize, formatter: F) -> String {
    let mut bytes = Vec::new();
    let mut serializer = serde_json::Serializer::with_formatter(&mut bytes, Rounding(formatter));
    value
        .serialize(&mut serializer)
        .expect("igoal's reports serialise");
    String::from_utf8(bytes).expect("serde_json writes UTF-8")
}

/// `serde_json::to_string_pretty` with every float [`rounded`].
pub fn to_json_pretty(value: &impl Serialize) -> String {
    write_with(value, PrettyFormatter::new())
}

/// `serde_json::to_string` with every float [`rounded`].
pub fn to_json(value: &impl Serialize) -> String {
    write_with(value, CompactFormatter)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_goes_and_everything_else_stays() {
        for (value, written) in [
            (0.9624999999999999, "0.9625"),
            (0.1 + 0.2, "0.3"),
            (1.0 / 3.0, "0.3333333333333"),
            (2.0 / 3.0, "0.6666666666667"),
            (1200.0, "1200"),
            (123_456_789_012_345_680.0, "123456789012345680"),
            (0.0, "0"),
            (-0.0, "-0"),
            (f64::NAN, "NaN"),
            (f64::INFINITY, "inf"),
            (1e-300 / 3.0, "0.000"),
        ] {
            let text = csv(value);
            assert!(text.starts_with(written), "{value:?}: {text}");
            let back: f64 = text.parse().unwrap();
            assert!(
                value.is_nan() || back == value || ((back - value) / value).abs() < 1e-12,
                "{value:?}: {text}"
            );
        }
        let json = to_json(&serde_json::json!([0.30000000000000004, 1.0, 7, f64::NAN]));
        assert_eq!(json, "[0.3,1.0,7,null]");
    }
}
