"""``flatslip bench``: per-layer figures of a real run, and the QP-backend comparison on QPs
recorded from a run (:mod:`flatslip.core.cli.bench`). Nothing here asserts a speed."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from flatslip.core.cli.bench import bench, compare_solvers, record_qps, spread
from flatslip.core.errors import InvalidInputError
from flatslip.core.numerics.qp import DenseQP, available_solvers
from flatslip.core.runtime.scenarios import load_scenario
from flatslip.core.runtime.telemetry import LAYER_PERIODS

DURATION = 1.0
#: Layers timed once per control tick (the estimator also once at reset).
PER_TICK = {"wbc", "tick", "controller", "backend_step"}


@pytest.fixture(scope="module")
def result():
    scenario = load_scenario("fixed-speed").with_overrides(duration=DURATION)
    return bench(scenario, {"backend": "mujoco"}, qp_duration=0.6, qp_problems=60, raw=True, repeats=2)


def test_every_layer_has_sane_figures_consistent_with_the_raw_times(result):
    figures, _ = result
    assert figures["error"] is None and not figures["fell"]
    ticks = figures["control_ticks"]
    assert ticks == pytest.approx(DURATION / 0.002, abs=1)
    layers = figures["timing"]["layers"]
    assert {"stance_planner", "foothold_planner", "mpc", "wbc", "tick", "controller"} <= set(layers)
    raw = figures["raw_timings_s"]
    assert set(raw) == set(layers)
    for name, s in layers.items():
        x = np.asarray(raw[name])
        assert s["calls"] == len(x) > 0, name
        if name in PER_TICK:
            assert s["calls"] == ticks, name
        if name == "estimator":
            assert s["calls"] in (ticks, ticks + 1)
        assert 0 < s["median_ms"] <= s["p99_ms"] <= s["max_ms"], name
        assert s["max_ms"] == pytest.approx(1e3 * x.max()) and s["total_s"] == pytest.approx(x.sum())
        assert s["period_ms"] == pytest.approx(1e3 * LAYER_PERIODS[name])
        assert s["deadline_misses"] == int(np.sum(x > LAYER_PERIODS[name])), name
    # 30 Hz for the foothold planner and the MPC, plus contact events: 30-60 calls in 1 s.
    assert 30 <= layers["mpc"]["calls"] <= 60 and 30 <= layers["foothold_planner"]["calls"] <= 60
    # The controller tick contains the stack tick and the WBC.
    assert layers["controller"]["total_s"] >= layers["tick"]["total_s"] + layers["wbc"]["total_s"]
    loop = figures["timing"]["loop"]
    assert loop["sim_time_s"] == pytest.approx(DURATION, abs=0.003)
    assert loop["realtime_factor"] == pytest.approx(loop["sim_time_s"] / loop["wall_time_s"])
    assert loop["wall_time_s"] >= layers["controller"]["total_s"]
    cpu = figures["cpu"]
    assert 0 < cpu["loop_cpu_time_s"] and cpu["cpu_realtime_factor"] == pytest.approx(
        loop["sim_time_s"] / cpu["loop_cpu_time_s"])
    top = sum(layers[k]["total_s"] for k in ("controller", "backend_step", "estimator") if k in layers)
    assert loop["outside_layers_s"] == pytest.approx(loop["wall_time_s"] - top) and loop["outside_layers_s"] >= 0


def test_the_loop_physics_ratio_is_the_median_of_the_timed_runs_and_the_table_is_that_runs(result):
    figures, _ = result
    ratio = figures["loop_physics"]
    assert ratio["backend"] == "mujoco" and len(ratio["runs"]) == 2
    for row in ratio["runs"]:
        assert row["ratio"] == pytest.approx(row["loop_s_per_sim_s"] / row["raw_1000_steps_s"]) and row["ratio"] > 1.0
        assert {"wbc", "backend_step", "runner (outside the layers)"} <= set(row["layers_per_sim_s"])
    assert ratio["ratio"] == pytest.approx(float(np.median([r["ratio"] for r in ratio["runs"]])))
    # The layer table is one of the timed runs' (the one nearest the median), in the same units.
    loop = figures["timing"]["loop"]
    assert any(r["loop_s_per_sim_s"] == pytest.approx(loop["wall_time_s"] / loop["sim_time_s"]) for r in ratio["runs"])


def test_qp_backends_agree_on_the_recorded_problems(result):
    figures, groups = result
    assert {"wbc:tsc_qp", "mpc:srb_convex"} <= set(figures["qp"])
    solvers = set(available_solvers())
    assert {"daqp", "quadprog"} <= solvers
    for plugin, r in figures["qp"].items():
        assert r["problems"] == len(groups[plugin]) > 20, plugin
        assert set(r["solvers"]) == solvers
        for solver, s in r["solvers"].items():
            assert s["failures"] == 0, (plugin, solver)
            assert 0 < s["median_ms"] <= s["p99_ms"]
            if solver == "daqp":
                continue
            assert s["compared"] == r["problems"]
            # Strictly convex problems: the optimum is unique, so every backend finds the same x.
            assert s["max_abs_x_diff"] < 1e-4, (plugin, solver, s)
            assert s["max_rel_objective_diff"] < 1e-6, (plugin, solver, s)


def test_recorded_problems_are_the_ones_the_plugin_solved(result):
    _, groups = result
    for plugin, problems in groups.items():
        for p in problems[:: max(1, len(problems) // 10)]:
            assert p.x is not None and p.solver == "daqp"
            res = p.dense_qp("daqp").solve()
            assert res.ok
            np.testing.assert_allclose(res.x, p.x, atol=1e-9, err_msg=plugin)


def test_recorder_restores_the_solver_and_sees_bounds_and_equalities():
    store = []
    original = DenseQP.solve
    with record_qps(store):
        qp = DenseQP(2, 1, 1)
        qp.P[:] = np.eye(2)
        qp.q[:] = [-1.0, -1.0]
        qp.A[:] = [[1.0, -1.0]]
        qp.b[:] = [0.0]
        qp.G[:] = [[1.0, 1.0]]
        qp.h[:] = [1.0]
        qp.ub[:] = [0.4, np.inf]
        res = qp.solve()
    assert DenseQP.solve is original
    assert len(store) == 1 and store[0].source == __name__
    np.testing.assert_allclose(res.x, [0.4, 0.4], atol=1e-9)
    np.testing.assert_allclose(store[0].x, res.x)
    cmp = compare_solvers(store)
    assert cmp["quadprog"]["max_abs_x_diff"] < 1e-9


def test_spread_keeps_the_ends_and_rejects_nonsense():
    assert spread(list(range(10)), 3) == [0, 4, 9]  # np.round(4.5) == 4
    assert spread([1, 2], 5) == [1, 2]
    with pytest.raises(InvalidInputError):
        spread([1], 0)
    with pytest.raises(InvalidInputError, match="available"):
        compare_solvers([], ["no_such_solver"])


def test_cli_prints_the_table_and_writes_json(tmp_path):
    path = tmp_path / "b.json"
    proc = subprocess.run([sys.executable, "-P", "-m", "flatslip.core.cli", "bench", "--duration", "0.4",
                           "--repeats", "1", "--qp-duration", "0.3", "--qp-problems", "20", "--json", str(path),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for word in ("loop/physics ratio (mujoco, fixed-speed", "in units of 1000 raw steps", "WBC", "MPC",
                 "foothold planner", "real-time factor", "on CPU time", "quadprog", "max|x-x_daqp|"):
        assert word in proc.stdout
    figures = json.loads(path.read_text())
    assert figures == json.loads((tmp_path / "out" / "bench.json").read_text())
    assert figures["timing"]["layers"]["wbc"]["calls"] == figures["control_ticks"] == 200
    assert (tmp_path / "out" / "qp_problems.npz").stat().st_size > 1000
    proc = subprocess.run([sys.executable, "-P", "-m", "flatslip.core.cli", "bench", "--wbc", "nope"],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2 and "tsc_qp" in proc.stderr


def test_every_run_records_the_telemetry_in_its_metrics():
    from flatslip.core.runtime.session import run_scenario

    scenario = load_scenario("fixed-speed").with_overrides(duration=0.5)
    status, metrics, log = run_scenario(scenario, {"backend": "mujoco"}, plots=False)
    assert status == 0
    timing = metrics["timing"]
    ticks = len(log["t"])
    assert {"stance_planner", "foothold_planner", "mpc", "wbc", "tick", "controller"} <= set(timing["layers"])
    for name in PER_TICK & set(timing["layers"]):
        assert timing["layers"][name]["calls"] == ticks, name
    assert timing["layers"]["wbc"]["median_ms"] == pytest.approx(metrics["timing_ms"]["wbc"]["p50"])
    assert timing["loop"]["realtime_factor"] == pytest.approx(metrics["realtime_factor"])


@pytest.mark.parametrize("args, words", [(["--qp-duration", "nan"], "--qp-duration"),
                                         (["--qp-duration", "-1"], "--qp-duration"),
                                         (["--qp-problems", "0"], "--qp-problems"),
                                         (["--repeats", "0"], "--repeats")])
def test_bad_bench_options_exit_2_before_running(capsys, args, words):
    from flatslip.core.cli import main

    assert main(["bench", *args]) == 2
    assert words in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# python -m flatslip.core.benchmark: the layers' benchmarks build the reference components
# through the registry (tests/test_import_rules.py: core never imports plugins/)
# ---------------------------------------------------------------------------------------------
def test_mpc_benchmark_plans_with_the_robots_single_rigid_body():
    from flatslip.core.benchmark.mpc import record_problems
    from flatslip.core.numerics.srb import srb_params_from_robot
    from flatslip.models import load_robot

    srb = srb_params_from_robot(load_robot())
    problems = record_problems(duration=0.3)
    assert len(problems) > 3
    for p in problems:
        # The robot's own body (build_locomotion_stack), not the paper's Table I (mass 7.95 kg).
        assert p.mass == srb.mass
        np.testing.assert_array_equal(p.inertia, srb.inertia)


def test_layer_benchmarks_run_on_the_registered_components():
    from flatslip.core.benchmark import mpc, planners, wbc

    stance, footholds = planners.reference_planners()
    # Registry.create names what it builds.
    assert (stance.name, footholds.name) == ("flat_slip", "flat_slip_value")
    assert footholds.stance_planner is stance
    p = planners.run(repeats=3)
    assert p["foothold_search"]["n"] == 3 and p["evaluations"]["max"] > 0
    w = wbc.run(n_states=4, repeats=1)
    assert set(w) == {"tsc_qp", "placo_dynamics"} and w["tsc_qp"]["daqp_solve"]["n"] == 4
    m = mpc.run(repeat=1, duration=0.3)
    assert m["update"]["n"] == m["single_pass"]["n"] == m["problems"] > 3


def _reference_backends() -> list[str]:
    try:
        import pydrake  # noqa: F401
    except ImportError:  # the optional third engine: pip install 'flatslip[drake]'
        return ["mujoco", "pybullet"]
    return ["mujoco", "pybullet", "drake"]


@pytest.mark.parametrize("name", _reference_backends())
def test_raw_step_time_times_the_engine_and_leaves_the_backend_as_it_was(name):
    """The physics-only cost behind the loop/physics ratio: a positive time, growing with the
    number of steps, and the backend's own simulation untouched."""
    from flatslip.core.api import build_stack, load_robot
    from flatslip.core.types import RobotState

    robot = load_robot()
    backend = build_stack({"backend": name}, robot, kinds=("backend",))["backend"]
    try:
        backend.reset(RobotState.make(base_pos=[0.0, 0.0, 0.6], q=robot.nominal_q))
        before = backend.get_state()
        short, long = backend.raw_step_time(20, 2), backend.raw_step_time(400, 2)
        after = backend.get_state()
    finally:
        backend.close()
    assert 0.0 < short < long
    assert after.t == before.t
    np.testing.assert_array_equal(after.base_pos, before.base_pos)
    np.testing.assert_array_equal(after.q, before.q)


def test_loop_physics_ratio_reports_the_ratio_and_the_layers():
    from flatslip.core.benchmark import loop_physics_ratio, ratio_summary

    result = loop_physics_ratio("mujoco", duration=0.2, runs=1)
    (row,) = result["runs"]
    assert row["ratio"] == pytest.approx(row["loop_s_per_sim_s"] / row["raw_1000_steps_s"])
    assert result["ratio"] == row["ratio"] > 1.0  # the loop costs more than its physics alone
    assert {"wbc", "backend_step", "runner (outside the layers)"} <= set(row["layers_per_sim_s"])
    assert "loop/physics ratio (mujoco" in ratio_summary(result)
    # the closed-loop figures of the benchmark's table come from the median run, not another run
    assert result["median_run"] == 0
    assert row["closed_loop"]["realtime_factor"] == pytest.approx(1.0 / row["loop_s_per_sim_s"], rel=1e-6)
    assert row["closed_loop"]["timing"]["layers"]["wbc"]["calls"] == 100
