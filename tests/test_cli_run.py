"""`flatslip run` and `flatslip scenarios` as a user calls them: outputs, shapes, exit status."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

LOG_SHAPES = {
    "t": (None,), "com_pos": (None, 3), "com_vel": (None, 3), "base_pos": (None, 3), "base_quat": (None, 4),
    "base_omega": (None, 3), "q": (None, 6), "qd": (None, 6), "tau": (None, 6), "contact": (None, 2),
    "foot_pos": (None, 2, 3), "cmd_vx": (None,), "phase": (None,), "pushes": (None, 4),
}
METRIC_KEYS = {"backend", "scenario", "plugins", "duration_s", "fell", "fall_time_s", "n_stances",
               "flight_vx_error_mps", "apex_error_m", "max_lateral_drift_m", "max_yaw_drift_rad",
               "realtime_factor", "timing_ms", "versions", "error", "criteria", "passed"}


def flatslip(*args, cwd=None):
    return subprocess.run([sys.executable, "-P", "-m", "flatslip.core.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


@pytest.mark.parametrize("backend", ["mujoco", "pybullet"])
def test_run_writes_metrics_log_and_figures(tmp_path, backend):
    out = tmp_path / "run"
    proc = flatslip("run", "--backend", backend, "--scenario", "push-vertical", "--duration", "2.5",
                    "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "exit status 0" in proc.stdout and "fell: False" in proc.stdout
    assert "real time" in proc.stderr  # progress
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics["backend"] == backend and metrics["plugins"]["wbc"] == "tsc_qp"
    assert set(metrics["timing_ms"]) >= {"wbc", "mpc", "stance_planner", "foothold_planner"}
    log = np.load(out / "log.npz")
    n = len(log["t"])
    assert n == pytest.approx(2.5 / 0.002, abs=2)
    for key, shape in LOG_SHAPES.items():
        expected = tuple(n if s is None and key != "pushes" else s for s in shape)
        assert log[key].shape[1:] == expected[1:], key
    assert log["contact"].dtype == bool and set(np.unique(log["phase"])) <= {0, 1, 2}
    np.testing.assert_allclose(np.linalg.norm(log["base_quat"], axis=1), 1.0, atol=1e-9)
    assert log["pushes"].shape == (1, 4) and log["pushes"][0, 3] == pytest.approx(-8.0)
    for png in ("velocity_height.png", "command_tracking.png", "push.png"):
        assert (out / png).stat().st_size > 10_000


def test_bad_input_exits_2_with_a_message_and_runs_nothing(tmp_path):
    proc = flatslip("run", "--wbc", "no_such_wbc", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and "tsc_qp" in proc.stderr and not (tmp_path / "x").exists()
    proc = flatslip("run", "--speed", "7", "--out", str(tmp_path / "y"))
    assert proc.returncode == 2 and "speed" in proc.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = 2\nspeeed = 0.5\n")
    proc = flatslip("run", "--scenario", str(bad), "--out", str(tmp_path / "z"))
    assert proc.returncode == 2 and "speeed" in proc.stderr


def test_scenarios_lists_the_paper_experiments():
    proc = flatslip("scenarios", "--json")
    assert proc.returncode == 0
    names = [s["name"] for s in json.loads(proc.stdout)]
    assert names[:5] == ["fixed-speed", "speed-steps", "speed-ramp", "push-vertical", "push-lateral"]
    table = flatslip("scenarios").stdout
    assert "6.5 N·s at 1.2 s" in table and "8 N·s at 1.2 s" in table
