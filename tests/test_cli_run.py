"""`flatslip run` and `flatslip scenarios` as a user calls them: outputs, shapes, exit status."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

LOG_SHAPES = {
    "t": (None,), "com_pos": (None, 3), "com_vel": (None, 3), "base_pos": (None, 3), "base_quat": (None, 4),
    "base_omega": (None, 3), "q": (None, 6), "qd": (None, 6), "tau": (None, 6), "contact": (None, 2),
    "foot_pos": (None, 2, 3), "cmd_vx": (None,), "phase": (None,), "pushes": (None, 4),
    "est_base_pos": (None, 3), "est_base_quat": (None, 4), "est_base_lin_vel": (None, 3),
    "est_base_ang_vel": (None, 3), "est_q": (None, 6), "est_qd": (None, 6), "est_contact": (None, 2),
    "push_phase": (None, 2),
}
METRIC_KEYS = {"backend", "scenario", "plugins", "duration_s", "fell", "fall_time_s", "n_stances",
               "flight_vx_error_mps", "flight_lateral_error_mps", "apex_error_m", "path_error_max_m",
               "path_error_mean_m", "max_lateral_drift_m", "max_yaw_drift_rad",
               "realtime_factor", "timing_ms", "versions", "error", "criteria", "passed", "events", "status",
               "status_meaning", "complete", "partial", "perturbations", "sensor_noise", "seed", "model", "timing"}


def flatslip(*args, cwd=None):
    return subprocess.run([sys.executable, "-P", "-m", "flatslip.core.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


@pytest.mark.parametrize("backend", ["mujoco", "pybullet"])
def test_run_writes_metrics_log_and_figures(tmp_path, backend):
    out = tmp_path / "run"
    proc = flatslip("run", "--backend", backend, "--scenario", "push-vertical", "--duration", "2.5",
                    "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "exit status 0" in proc.stdout and "did not fall" in proc.stdout
    assert "real time" in proc.stderr  # progress
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics["backend"] == backend and metrics["plugins"]["wbc"] == "tsc_qp"
    assert set(metrics["timing_ms"]) >= {"wbc", "mpc", "stance_planner", "foothold_planner"}
    log = np.load(out / "log.npz")
    n = len(log["t"])
    assert n == pytest.approx(2.5 / 0.002, abs=2)
    for key, shape in LOG_SHAPES.items():
        expected = tuple(n if s is None and not key.startswith("push") else s for s in shape)
        assert log[key].shape[1:] == expected[1:], key
    assert log["contact"].dtype == bool and set(np.unique(log["phase"])) <= {0, 1, 2}
    np.testing.assert_allclose(np.linalg.norm(log["base_quat"], axis=1), 1.0, atol=1e-9)
    assert log["pushes"].shape == (1, 4) and log["pushes"][0, 3] == pytest.approx(-8.0)
    assert log["est_contact"].dtype == bool
    # The ground-truth estimator: the controller saw the simulator's state.
    np.testing.assert_array_equal(log["est_base_pos"], log["base_pos"])
    assert metrics["status"] == 0 and metrics["complete"] and not metrics["partial"]
    assert metrics["seed"] == 0 and metrics["sensor_noise"]["encoder_counts_per_rev"] > 0  # the default noise
    for png in ("velocity_height.png", "command_tracking.png", "top_view.png", "push.png"):
        assert (out / png).stat().st_size > 10_000
    assert not (out / "estimation.png").exists()  # ground truth: nothing to compare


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


@pytest.mark.parametrize("args, expected", [
    (["--speed", "nan"], "speed"),
    (["--speed", "-0.7"], "speed"),  # below the backward range (-0.6 m/s)
    (["--apex", "inf"], "apex"),
    (["--apex", "2"], "apex"),
    (["--duration", "nan"], "duration"),
    (["--backend", "no_such_sim"], "mujoco, pybullet"),
    (["--stance-planner", "nope"], "flat_slip"),
    (["--foothold-planner", "nope"], "flat_slip_value"),
    (["--mpc", "nope"], "srb_convex"),
    (["--estimator", "nope"], "ground_truth"),
    (["--model", "no/such/model"], "does not load"),
    (["--sensor-noise", "loud"], "--sensor-noise"),
    (["--friction", "nan"], "friction"),
    (["--payload", "-5"], "payload_mass"),
    (["--actuation-delay", "-0.1"], "actuation_delay"),
    (["--state-noise", "inf"], "state_noise"),
    (["--seed", "-1"], "--seed"),
    (["--flush-interval", "0"], "--flush-interval"),
])
def test_bad_options_exit_2_naming_the_problem_and_run_nothing(tmp_path, capsys, args, expected):
    from flatslip.core.cli import main

    out = tmp_path / "out"
    assert main(["run", *args, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert expected in err and "error" in err
    assert not out.exists()


def test_bad_files_exit_2(tmp_path, capsys):
    from flatslip.core.cli import main

    broken_model = tmp_path / "robot_x"
    broken_model.mkdir()
    (broken_model / "robot.toml").write_text("[leg]\nhip_offset = [0, 0.1]\n")
    noise = tmp_path / "noise.toml"
    noise.write_text("[sensor_noise]\ngyro_noise_density = -1.0\n")
    scenario = tmp_path / "s.toml"
    scenario.write_text("duration = 2\n[[pushes]]\ntime = 1\nimpulse = [0, nan, 0]\n")
    for args, expected in ((["--model", str(broken_model)], "robot_x"),
                           (["--model", str(broken_model / "robot.toml")], "does not load"),
                           (["--sensor-noise", str(noise)], "gyro_noise_density"),
                           (["--scenario", str(scenario)], "pushes[0].impulse")):
        out = tmp_path / "out"
        assert main(["run", *args, "--out", str(out), "--quiet"]) == 2, args
        err = capsys.readouterr().err
        assert expected in err, (args, err)
        assert not out.exists()


def test_model_folder_sensor_noise_file_and_seed_are_used_and_recorded(tmp_path):
    from flatslip.core.cli import main

    noise = tmp_path / "noise.toml"
    noise.write_text("[sensor_noise]\ngyro_noise_density = 0.001\n")
    out = tmp_path / "run"
    models = __import__("flatslip.models", fromlist=["x"])
    folder = str(Path(models.__file__).parent / "point_biped")
    status = main(["run", "--model", folder, "--sensor-noise", str(noise), "--seed", "7", "--estimator",
                   "leg_kinematics", "--duration", "0.5", "--no-plots", "--quiet", "--out", str(out)])
    assert status == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["seed"] == 7 and metrics["model"] == "point_biped"
    assert metrics["sensor_noise"]["gyro_noise_density"] == 0.001
    from flatslip.core.runtime.sensors import SensorNoise

    # A file's unset fields take the default preset.
    assert metrics["sensor_noise"]["encoder_counts_per_rev"] == SensorNoise.default().encoder_counts_per_rev
    log = np.load(out / "log.npz")
    # leg_kinematics estimates: the controller's state differs from the simulator's.
    assert 0 < np.abs(log["est_base_pos"] - log["base_pos"]).max() < 0.05


def test_help_documents_the_exit_statuses():
    proc = flatslip("run", "--help")
    assert proc.returncode == 0
    for line in ("0  completed without a fall", "1  the robot fell", "2  bad input", "3  a plugin failed",
                 "4  the simulator failed or diverged", "130  interrupted", "143  terminated"):
        assert line in proc.stdout


def test_sigterm_outside_the_loop_still_exits_143(tmp_path, monkeypatch, capsys):
    """SIGTERM while the stack is built or the final files and figures are written (outside the
    runner's loop) is still exit status 143, not Ctrl-C's 130."""
    from flatslip.core.cli import main
    from flatslip.core.cli import run as cli_run

    def terminated(*args, **kwargs):
        raise KeyboardInterrupt("SIGTERM")  # what cmd_run's SIGTERM handler raises

    monkeypatch.setattr(cli_run, "run_scenario", terminated)
    assert main(["run", "--duration", "0.2", "--quiet", "--out", str(tmp_path / "r")]) == 143
    assert "SIGTERM" in capsys.readouterr().err

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_run, "run_scenario", interrupted)
    assert main(["run", "--duration", "0.2", "--quiet", "--out", str(tmp_path / "r")]) == 130


def test_default_sensor_noise_leaves_a_ground_truth_run_unchanged():
    from flatslip.core.runtime.runner import Perturbations
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.sensors import SensorNoise
    from flatslip.core.runtime.session import run_scenario

    sc = load_scenario("fixed-speed").with_overrides(duration=0.6)
    logs = [run_scenario(sc, {}, plots=False, perturbations=Perturbations(sensor_noise=noise), seed=seed)[2]
            for noise, seed in ((None, None), (SensorNoise.default(), 0), (SensorNoise.default().scaled(5.0), 9))]
    for other in logs[1:]:
        for key in ("t", "com_pos", "q", "tau", "est_base_pos"):
            np.testing.assert_array_equal(logs[0][key], other[key])


@pytest.mark.parametrize("backend", ["mujoco", "pybullet"])
def test_run_on_estimated_states_from_the_command_line(tmp_path, backend):
    """`flatslip run --estimator kinematic_kf` as a user types it: the run passes the lateral
    push on the noisy sensors, metrics.json has the estimation error and estimation.png is
    written; the controller saw the estimate, which differs from the simulator's state."""
    out = tmp_path / "run"
    proc = flatslip("run", "--estimator", "kinematic_kf", "--backend", backend, "--scenario", "push-lateral",
                    "--duration", "3", "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["plugins"]["estimator"] == "kinematic_kf" and not metrics["fell"]
    assert metrics["sensor_noise"]["gyro_noise_density"] > 0  # the default noise was on
    err = metrics["estimation_error"]
    assert 1e-4 < err["base_velocity_rms_mps"] < 0.05 and err["com_height_max_m"] < 0.01
    assert max(err["roll_max_rad"], err["pitch_max_rad"]) < 0.01
    assert (out / "estimation.png").stat().st_size > 10_000
    log = np.load(out / "log.npz")
    assert np.abs(log["est_base_pos"] - log["base_pos"]).max() > 1e-4


def test_flushes_convert_only_the_new_rows_and_give_the_logs_arrays(tmp_path, monkeypatch):
    """Each flush converts the rows appended since the previous one and joins them to the kept
    arrays (issue 15: the whole log again at every flush grew with the square of the run): at
    every flush and at the end the arrays are RunLog.arrays()'s, dtype and bits; log.npz too."""
    from flatslip.core.runtime import session
    from flatslip.core.runtime.scenarios import load_scenario

    real = session._GrowingLogArrays.__call__
    seen = []

    def checked(self, log):
        out = real(self, log)
        whole = log.arrays()
        assert sorted(out) == sorted(whole)
        for k, v in whole.items():
            assert out[k].dtype == v.dtype and out[k].shape == v.shape and out[k].tobytes() == v.tobytes(), k
        seen.append((self.rows, len(whole["t"])))
        return out

    monkeypatch.setattr(session._GrowingLogArrays, "__call__", checked)
    sc = load_scenario("push-lateral").with_overrides(duration=0.7)
    _, _, log = session.run_scenario(sc, {"backend": "mujoco"}, out=tmp_path, plots=False, flush_interval=0.1)
    assert len(seen) >= 7 and all(rows == n for rows, n in seen) and seen[-1][1] == len(log["t"])
    assert [n for _, n in seen] == sorted(n for _, n in seen)  # a growing log, converted piecewise
    with np.load(tmp_path / "log.npz") as saved:
        assert all(saved[k].tobytes() == log[k].tobytes() for k in log)
