#!/usr/bin/env python3
"""Rewrites the committed CSV and JSON files under results/ with igoal's number rule
(src/output/number.rs): every non-whole number rounded to 13 significant digits and written as
the shortest decimal of that, in the style igoal writes the file with (Rust's `{}` for
CSV fields, serde_json's for JSON). Whole numbers, NaN, infinities, strings and layout
are left byte for byte; a number the rule does not change keeps its text.

    scripts/renormalize-results.py [--check] [ROOT ...]   (default ROOT: results/)

Prints each file changed and the largest relative change of any number, and fails if a
number moved by 1e-12 of itself or more. With --check nothing is written and the exit
status says whether any file would change.
"""

import math
import re
import sys
from decimal import Decimal
from pathlib import Path

SIGNIFICANT_DIGITS = 13
TOLERANCE = 1e-12

NUMBER = r"-?(?:0|[1-9]\d*)(?:\.\d+)?(?:[eE][+-]?\d+)?"
# A JSON string (skipped whole) or a JSON number.
JSON_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|' + NUMBER)
CSV_NUMBER = re.compile(NUMBER + r"\Z")


def rounded(value):
    """src/output/number.rs's `rounded`: whole numbers, NaN and infinities unchanged."""
    if not math.isfinite(value) or value == int(value):
        return value
    return float(f"{value:.{SIGNIFICANT_DIGITS - 1}e}")


def digits_and_exponent(value):
    """The shortest round-trip digits of |value| and the exponent of their last digit."""
    sign, digits, exponent = Decimal(repr(abs(value))).as_tuple()
    text = "".join(map(str, digits))
    stripped = text.rstrip("0") or "0"
    return stripped, exponent + (len(text) - len(stripped))


def rust_display(value):
    """Rust's `{}` for a finite f64: shortest round-trip digits, never an exponent."""
    sign = "-" if math.copysign(1, value) < 0 else ""
    if value == int(value):
        digits, k = digits_and_exponent(value)
        return sign + ("0" if digits == "0" else digits + "0" * k)
    return format(Decimal(repr(value)), "f")


def ryu(value):
    """serde_json's (ryu's) text of a finite f64."""
    digits, k = digits_and_exponent(value)
    sign = "-" if math.copysign(1, value) < 0 else ""
    length = len(digits)
    kk = length + k
    if 0 <= k and kk <= 16:
        text = digits + "0" * k + ".0"
    elif 0 < kk <= 16:
        text = digits[:kk] + "." + digits[kk:]
    elif -5 < kk <= 0:
        text = "0." + "0" * -kk + digits
    elif length == 1:
        text = digits + "e" + str(kk - 1)
    else:
        text = digits[0] + "." + digits[1:] + "e" + str(kk - 1)
    return sign + text


class Rewrite:
    def __init__(self):
        self.largest = 0.0
        self.changed_numbers = 0

    def number(self, text, style):
        if not re.search(r"[.eE]", text):
            return text
        value = float(text)
        new = rounded(value)
        if new == value:
            return text
        relative = abs(new - value) / abs(value)
        self.largest = max(self.largest, relative)
        self.changed_numbers += 1
        written = style(new)
        if float(written) != new:
            raise SystemExit(f"{text}: wrote {written}, which reads as {float(written)!r}")
        return written

    def csv(self, text):
        lines = []
        for line in text.split("\n"):
            fields = line.split(",")
            fields = [
                self.number(field, rust_display) if CSV_NUMBER.match(field) else field
                for field in fields
            ]
            lines.append(",".join(fields))
        return "\n".join(lines)

    def json(self, text):
        def replace(match):
            token = match.group(0)
            if token.startswith('"'):
                return token
            return self.number(token, ryu)

        return JSON_TOKEN.sub(replace, text)


def main(argv):
    check = "--check" in argv
    roots = [Path(arg) for arg in argv if arg != "--check"] or [Path("results")]
    rewrite = Rewrite()
    files = changed = 0
    for root in roots:
        for path in sorted(root.rglob("*")):
            suffix = path.suffix
            if not path.is_file() or suffix not in (".csv", ".json", ".jsonl"):
                continue
            files += 1
            old = path.read_text()
            new = rewrite.csv(old) if suffix == ".csv" else rewrite.json(old)
            if new != old:
                changed += 1
                print(f"{'would change' if check else 'rewrote'} {path}")
                if not check:
                    path.write_text(new)
    print(
        f"{changed} of {files} files {'would change' if check else 'changed'}; "
        f"{rewrite.changed_numbers} numbers rounded; largest relative change "
        f"{rewrite.largest:.3g}"
    )
    if rewrite.largest >= TOLERANCE:
        print(f"a number moved by {rewrite.largest:.3g} of itself, past {TOLERANCE}")
        return 1
    return 1 if check and changed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
