"""The CPU check ``import igoal`` makes before it loads the extension.

The extension is compiled for x86-64-v3 (``.cargo/config.toml``: AVX2, FMA, BMI1/2, F16C,
LZCNT, MOVBE), and wheel tags cannot say so: on an older x86-64 CPU the first AVX2
instruction would kill the interpreter with SIGILL. This module reads the CPU's flags from
``/proc/cpuinfo`` (Linux x86-64 only; elsewhere, or when the file cannot be read, it checks
nothing) and raises an ImportError naming the missing features instead. It imports nothing
of igoal's and runs no Rust. ``IGOAL_SKIP_CPU_CHECK=1`` skips it (for an extension built
from source with other ``RUSTFLAGS``).
"""

from __future__ import annotations

import os
import platform
import sys

# x86-64-v3 beyond x86-64-v2, as Linux's /proc/cpuinfo names them (LZCNT is "abm").
X86_64_V3 = ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave")


def missing_features(cpuinfo: str) -> list[str]:
    """The x86-64-v3 features absent from the first ``flags`` line of ``cpuinfo`` (the
    text of ``/proc/cpuinfo``); ``[]`` when there is no such line."""
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == "flags":
            flags = set(value.split())
            return [feature for feature in X86_64_V3 if feature not in flags]
    return []


def check(cpuinfo: str | None = None) -> None:
    """Raises ImportError when this CPU lacks an x86-64-v3 feature (see the module doc).
    ``cpuinfo`` is the text to check instead of ``/proc/cpuinfo`` (for tests)."""
    if os.environ.get("IGOAL_SKIP_CPU_CHECK") == "1":
        return
    if cpuinfo is None:
        if not sys.platform.startswith("linux") or platform.machine() not in ("x86_64", "AMD64"):
            return
        try:
            with open("/proc/cpuinfo", encoding="ascii", errors="replace") as file:
                cpuinfo = file.read()
        except OSError:
            return
    missing = missing_features(cpuinfo)
    if missing:
        raise ImportError(
            "igoal's extension is built for x86-64-v3 (AVX2, FMA, BMI2: Intel Haswell, AMD "
            f"Zen or later), and this CPU lacks {', '.join(missing)}: loading it would stop "
            "Python with an illegal instruction. Use a newer x86-64 machine, or build igoal "
            "from source for this CPU (RUSTFLAGS='-C target-cpu=native' bash "
            "py/setup_venv.sh) and set IGOAL_SKIP_CPU_CHECK=1."
        )
