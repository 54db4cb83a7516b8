"""The prebuilt wheel (``bash py/build_wheel.sh``) installs and runs without a Rust toolchain.

Opt-in (``IGOAL_TEST_WHEEL=1``; ``.ci/run`` builds the wheel and sets it): the wheel takes
minutes to build, and each interpreter below gets a fresh venv with the wheel's
dependencies (numpy, gymnasium) from PyPI. For each CPython of the wheel's version found
(the one running the tests, and the system's ``/usr/bin/python3.X`` when it is another
build), the test makes a fresh venv and pip-installs only the wheel, binary packages only
and with a PATH that has no cargo, rustc or maturin, then, in that venv and outside the
checkout, imports igoal, steps a gymnasium env and the vector env, trains a tiny run and
reads its folder with ``load_run``; the steps and the run's summary must equal the
developer build's (this process's), bit for bit.

The wheel: ``IGOAL_WHEEL`` if set, else the newest ``py/dist/igoal-<version>-cpXY-*.whl``
for this interpreter's version."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import tiny_config

import igoal

REPO = Path(__file__).resolve().parents[2]
TAG = f"cp{sys.version_info.major}{sys.version_info.minor}"
# What the fresh venv's subprocesses see: no cargo, rustc or maturin (~/.cargo/bin, the
# project venv) on PATH; pip's own settings and proxies pass through.
CLEAN_PATH = "/usr/bin:/bin"
PASSED_ON = ("HOME", "LANG", "SSL_CERT_FILE", "SSL_CERT_DIR", "REQUESTS_CA_BUNDLE")

pytestmark = pytest.mark.skipif(
    os.environ.get("IGOAL_TEST_WHEEL") != "1",
    reason="the wheel test is opt-in: bash py/build_wheel.sh, then IGOAL_TEST_WHEEL=1 (.ci/run does both)",
)

# Run in the fresh venv: argv[1] the config (JSON), argv[2] the run folder to train into.
# Prints one JSON line; the steps use fixed actions so both builds can be compared.
PROBE = r"""
import json, sys
import numpy as np
import gymnasium as gym
import igoal

env = gym.make("igoal/DigitFlip-v0", n=5, r=3)
obs, _ = env.reset(seed=7)
single = [obs["observation"].tolist()]
for t in range(40):
    obs, reward, terminated, truncated, _ = env.step(t % 2)
    single.append(obs["observation"].tolist() + [float(reward), bool(terminated), bool(truncated)])

envs = igoal.DigitFlipVectorEnv(5, 3, num_envs=16)
obs, _ = envs.reset(seed=3)
actions = np.arange(16) % 2
batch = 0
for t in range(100):
    obs, reward, terminated, truncated, _ = envs.step((actions + t // 3) % 2)
    batch = (batch * 31 + int(obs["observation"].astype(np.int64).sum()) + int(reward.sum() * 2)) % (1 << 61)

result = igoal.train(json.loads(open(sys.argv[1]).read()), out=sys.argv[2])
run = igoal.load_run(sys.argv[2], pandas=False)
print(json.dumps({
    "igoal": igoal.__file__,
    "native": igoal._native.__file__,
    "version": igoal.__version__,
    "single": single,
    "batch": batch,
    "summary": result["summary"],
    "status": run.status,
    "run_summary": run.summary,
    "seed_rows": len(run.seeds),
    "success_rows": len(run.success),
}))
"""


def find_wheel() -> Path:
    if os.environ.get("IGOAL_WHEEL"):
        wheel = Path(os.environ["IGOAL_WHEEL"])
        assert wheel.is_file(), f"IGOAL_WHEEL={wheel} is not a file"
        return wheel
    wheels = sorted(
        (REPO / "py" / "dist").glob(f"igoal-{igoal.__version__}-{TAG}-{TAG}-*.whl"),
        key=lambda path: path.stat().st_mtime,
    )
    assert wheels, (
        f"no py/dist/igoal-{igoal.__version__}-{TAG}-*.whl: build it with `bash py/build_wheel.sh` "
        "(or name one with IGOAL_WHEEL)"
    )
    return wheels[-1]


def interpreters() -> list[str]:
    """This interpreter's base CPython, and the system's of the same version when distinct."""
    found = [os.path.realpath(getattr(sys, "_base_executable", sys.executable))]
    system = shutil.which(f"python{sys.version_info.major}.{sys.version_info.minor}", path=CLEAN_PATH)
    if system and os.path.realpath(system) not in found:
        found.append(os.path.realpath(system))
    return found


def clean_env() -> dict[str, str]:
    env = {"PATH": CLEAN_PATH, "PYTHONNOUSERSITE": "1"}
    for key, value in os.environ.items():
        if key in PASSED_ON or key.startswith("PIP_") or key.lower().endswith("_proxy"):
            env[key] = value
    return env


def developer_build_probe(tmp_path: Path, config: dict) -> dict:
    """The same probe in this process's Python (the developer build of the extension)."""
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    out = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "config.json"), str(tmp_path / "dev-run")],
        capture_output=True,
        text=True,
        check=True,
        cwd=tmp_path,
    )
    return json.loads(out.stdout.splitlines()[-1])


def test_the_wheel_is_a_manylinux_binary_wheel_without_libpython():
    wheel = find_wheel()
    assert "-manylinux" in wheel.name and wheel.name.endswith("_x86_64.whl"), wheel.name
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
        metadata = next(name for name in names if name.endswith(".dist-info/WHEEL"))
        text = archive.read(metadata).decode()
        [native] = [name for name in names if name.startswith("igoal/_native.") and name.endswith(".so")]
        elf = archive.read(native)
    assert "Root-Is-Purelib: false" in text and f"Tag: {TAG}-{TAG}-manylinux" in text, text
    assert "igoal/_cpu.py" in names and "igoal/__init__.py" in names
    assert elf[:4] == b"\x7fELF"
    # No libpython is linked: the importing interpreter provides Python's symbols.
    assert b"libpython" not in elf


@pytest.mark.parametrize("base", interpreters())
def test_the_wheel_installs_in_a_fresh_venv_without_rust_and_runs(base, tmp_path):
    wheel = find_wheel()
    env = clean_env()
    for tool in ("cargo", "rustc", "maturin"):
        assert shutil.which(tool, path=env["PATH"]) is None, f"{tool} is on {env['PATH']}"

    if subprocess.run([base, "-c", "import ensurepip, venv"], capture_output=True, check=False).returncode:
        pytest.skip(f"{base} has no venv module (Debian: python3.X-venv)")
    venv = tmp_path / "venv"
    subprocess.run([base, "-m", "venv", str(venv)], env=env, check=True, cwd=tmp_path)
    python = str(venv / "bin" / "python")
    install = subprocess.run(
        [python, "-m", "pip", "install", "--disable-pip-version-check", "--only-binary=:all:", str(wheel)],
        env=env,
        capture_output=True,
        text=True,
        check=False,
        cwd=tmp_path,
    )
    assert install.returncode == 0, install.stdout + install.stderr
    log = install.stdout + install.stderr
    # Nothing was built from source: pip took the wheel as it is.
    for marker in ("Building wheel", "Preparing metadata", "maturin", "setup.py"):
        assert marker not in log, f"pip built something ({marker!r}):\n{log}"
    assert "Successfully installed" in log and f"igoal-{igoal.__version__}" in log, log

    config = tiny_config()
    (tmp_path / "config.json").write_text(json.dumps(config))
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    run = subprocess.run(
        [python, str(script), str(tmp_path / "config.json"), str(tmp_path / "run")],
        env=env,
        capture_output=True,
        text=True,
        check=False,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.splitlines()[-1])

    site = venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    assert Path(got["igoal"]).resolve() == (site / "igoal" / "__init__.py").resolve()
    assert Path(got["native"]).parent.resolve() == (site / "igoal").resolve()
    assert got["version"] == igoal.__version__
    assert got["status"] == "complete"
    assert got["run_summary"]["final_success"] == got["summary"]["final_success"]
    assert got["seed_rows"] == config["seeds"] * 3  # evaluations at 1000, 2000 and 3000 steps
    assert got["success_rows"] == 3

    # The same steps and the same run as the developer build, bit for bit.
    want = developer_build_probe(tmp_path, config)
    assert got["single"] == want["single"]
    assert got["batch"] == want["batch"]
    for key in ("final_success", "median_final_success", "gradient_steps"):  # not the timings
        assert got["summary"][key] == want["summary"][key], key
    assert np.isfinite(got["summary"]["median_final_success"])
