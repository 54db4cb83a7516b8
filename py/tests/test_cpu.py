"""``igoal._cpu``: the check ``import igoal`` makes before it loads the x86-64-v3 extension."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from igoal import _cpu

HASWELL = (
    "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) CPU E5-2680 v3\n"
    "flags\t\t: fpu sse sse2 ssse3 fma cx16 sse4_1 sse4_2 movbe popcnt xsave avx f16c "
    "lahf_lm abm bmi1 avx2 bmi2\n\nprocessor\t: 1\nflags\t\t: fpu\n"
)
# A Sandy Bridge: AVX but none of x86-64-v3's additions.
SANDY_BRIDGE = "flags\t\t: fpu sse sse2 ssse3 cx16 sse4_1 sse4_2 popcnt xsave avx lahf_lm\n"


def test_a_haswell_has_every_feature_and_passes():
    # The first flags line decides (a second CPU's line is not read).
    assert _cpu.missing_features(HASWELL) == []
    _cpu.check(HASWELL)


def test_an_older_cpu_is_an_import_error_naming_what_it_lacks(monkeypatch):
    monkeypatch.delenv("IGOAL_SKIP_CPU_CHECK", raising=False)
    assert _cpu.missing_features(SANDY_BRIDGE) == ["avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe"]
    with pytest.raises(ImportError, match=r"x86-64-v3.*lacks avx2, bmi1, bmi2, f16c, fma, abm, movbe.*IGOAL_SKIP_CPU_CHECK=1"):
        _cpu.check(SANDY_BRIDGE)
    monkeypatch.setenv("IGOAL_SKIP_CPU_CHECK", "1")
    _cpu.check(SANDY_BRIDGE)


def test_text_without_a_flags_line_checks_nothing():
    assert _cpu.missing_features("processor\t: 0\nvendor_id\t: GenuineIntel\n") == []


def test_this_machine_passes_the_check_it_imported_igoal_with():
    # The real /proc/cpuinfo path: this machine runs the extension, so it must pass.
    env = {key: value for key, value in os.environ.items() if key != "IGOAL_SKIP_CPU_CHECK"}
    result = subprocess.run(
        [sys.executable, "-c", "from igoal import _cpu; _cpu.check(); print('ok')"],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"
