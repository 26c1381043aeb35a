"""The example third-party plugin (examples/flatslip-capture-point) as a user would meet it.

The module installs the example distribution into the test environment from a copy of its
folder (``pip install --no-deps``; the build backend comes from the package index, as for any
user), then drives the installed ``flatslip`` command in subprocesses, so entry points are
read afresh: it is listed by ``flatslip plugins --json`` with its distribution name, passes
``flatslip check``, runs the robot under ``flatslip run``, and its own tests (which use the
conformance kit) pass. The module uninstalls it again at the end, so other tests are isolated
from it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "flatslip-capture-point"
DISTRIBUTION = "flatslip-capture-point"
BIN = Path(sys.executable).parent


def _env() -> dict:
    env = dict(os.environ)
    for var in ("FLATSLIP_DISABLE_PLUGIN_AUTOLOAD", "FLATSLIP_LOAD_PLUGINS", "PYTHONPATH"):
        env.pop(var, None)
    return env


def _run(args, cwd, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)


def _installed() -> bool:
    try:
        metadata.distribution(DISTRIBUTION)
        return True
    except metadata.PackageNotFoundError:
        return False


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """The example installed from a copy of its folder (the repository tree stays clean)."""
    src = tmp_path_factory.mktemp("example") / EXAMPLE.name
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__", ".pytest_cache"))
    was_installed = _installed()
    proc = _run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", str(src)], cwd=src, timeout=600)
    assert proc.returncode == 0, f"pip install failed:\n{proc.stdout}\n{proc.stderr}"
    yield src
    if not was_installed:
        proc = _run([sys.executable, "-m", "pip", "uninstall", "--yes", "--quiet", DISTRIBUTION], cwd=src)
        assert proc.returncode == 0, proc.stderr


def test_listed_with_its_distribution(example, tmp_path):
    proc = _run([str(BIN / "flatslip"), "plugins", "--json"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    mine = [r for r in rows if r["name"] == "capture_point"]
    assert mine == [{"kind": "foothold_planner", "name": "capture_point", "distribution": DISTRIBUTION,
                     "version": "0.1.0"}]
    assert {r["distribution"] for r in rows if r["name"] == "flat_slip_value"} == {"flatslip"}


def test_passes_flatslip_check(example, tmp_path):
    proc = _run([str(BIN / "flatslip"), "check", "capture_point"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "foothold_planner:capture_point" in out and "conforms" in out
    assert "check_closed_loop[mujoco]" in out and "check_closed_loop[pybullet]" in out
    assert "FAIL" not in out


def test_runs_the_robot(example, tmp_path):
    out = tmp_path / "run"
    proc = _run([str(BIN / "flatslip"), "run", "--foothold-planner", "capture_point", "--duration", "3",
                 "--out", str(out), "--no-plots", "--quiet"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["fell"] is False and metrics["error"] is None
    assert metrics["plugins"]["foothold_planner"] == "capture_point"
    assert metrics["duration_s"] >= 2.9 and metrics["n_stances"] >= 8  # ≈ 0.3 s per stride at 0.6 m/s


def test_its_own_tests_pass(example):
    proc = _run([sys.executable, "-P", "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"], cwd=example)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout
