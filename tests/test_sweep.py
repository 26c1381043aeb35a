"""`flatslip sweep`: sweep definitions, bad input, resumable results, process pool against Dask.

The closed-loop tests share one small impulse sweep of fixed-speed on MuJoCo (2.5 s runs, a
push at 1.2 s): 2 magnitudes x 2 directions x 2 phases = 8 runs, first on the process pool in
two sessions (an interrupted one and its resumption), then on a real Dask LocalCluster.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flatslip.core.analysis.sweep import (
    AXES,
    DIRECTIONS,
    Range,
    ResultStore,
    SweepSpec,
    comparable,
    parse_vary,
    recoverable_impulse,
)
from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.scenarios import load_scenario

SCENARIO = load_scenario("fixed-speed").with_overrides(duration=2.5)
REF = ({"wbc": "tsc_qp"},)
VARY = ["impulse=3,16", "direction=left,down", "phase=stance,flight"]
SWEEP_ARGS = ["sweep", "--duration", "2.5", "--vary", *VARY, "--workers", "2"]


def flatslip(*args):
    return subprocess.run([sys.executable, "-P", "-m", "flatslip.core.cli", *args], capture_output=True, text=True, check=False)


# ---------------------------------------------------------------------------- definitions


def test_vary_syntax_lists_ranges_and_all():
    axes = parse_vary(["impulse=2:8:4", "direction=all", "phase=stance,flight", "friction=0.4,1.0"])
    assert axes["impulse"] == [2.0, 4.0, 6.0, 8.0]
    assert axes["direction"] == list(DIRECTIONS) and len(DIRECTIONS) == 6
    assert axes["phase"] == ["stance", "flight"] and axes["friction"] == [0.4, 1.0]
    assert parse_vary(["phase_fraction=0:0.9"], random=True)["phase_fraction"] == Range(0.0, 0.9)
    # 0.1*3 and 0.3 are one value, so they give one run id
    assert parse_vary(["delay=0:0.003:4"])["delay"] == [0.0, 0.001, 0.002, 0.003]


@pytest.mark.parametrize("item, words", [
    ("gravity=1,2", ["unknown perturbation 'gravity'", "impulse", "friction"]),
    ("impulse=0,2", ["impulse='0'", "out of range", "(0, 100]"]),
    ("impulse=-3", ["out of range"]),
    ("impulse=abc", ["not a number"]),
    ("impulse=nan", ["not finite"]),
    ("direction=sideways", ["'sideways'", "forward", "backward", "left", "right", "down", "up"]),
    ("phase=swing", ["'swing'", "stance", "flight"]),
    ("phase_fraction=1.0", ["out of range", "[0, 1)"]),
    ("friction=0", ["out of range"]),
    ("impulse=2:8", ["LO:HI:N", "--sample"]),
    ("impulse=8:2:4", ["HI must be greater than LO"]),
    ("impulse=2:8:1", ["N in LO:HI:N", ">= 2"]),
    ("impulse=2:8:x", ["N in LO:HI:N"]),
    ("impulse=1:2:3:4", ["LO:HI:N"]),
    ("impulse=2,2", ["repeat"]),
    ("seed=1.5", ["not an integer"]),
    ("impulse", ["NAME=VALUES"]),
    ("impulse=", ["no values"]),
    ("terrain_provider=lidar", ["terrain_provider='lidar'", "not a registered terrain plugin", "map", "none"]),
    ("terrain_provider=mapp", ["did you mean 'map'"]),
])
def test_bad_vary_values_are_named_with_what_is_valid(item, words):
    with pytest.raises(InvalidInputError) as exc:
        parse_vary([item])
    for w in words:
        assert w in str(exc.value), (item, str(exc.value))


def test_bad_sweeps_are_rejected():
    with pytest.raises(InvalidInputError, match="twice"):
        parse_vary(["impulse=1", "impulse=2"])
    with pytest.raises(InvalidInputError, match="nothing to vary"):
        SweepSpec(SCENARIO, REF, ("mujoco",), {})
    with pytest.raises(InvalidInputError, match="without impulse"):
        SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["direction=left"]))
    with pytest.raises(InvalidInputError, match="push_time=3.0 s is not before the end"):
        SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["impulse=2", "push_time=3"]))
    with pytest.raises(InvalidInputError, match="phase_fraction has no effect with phase=any"):
        SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["impulse=2", "phase=stance,any", "phase_fraction=0.2,0.5"]))
    with pytest.raises(InvalidInputError, match="needs --sample"):
        SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["impulse=1:5"], random=True))
    with pytest.raises(InvalidInputError, match="--sample"):
        SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["impulse=2"]), samples=0)
    big = parse_vary(["impulse=1:90:60", "direction=all", "phase_fraction=0:0.9:30", "friction=0.1:5:30"])
    with pytest.raises(InvalidInputError, match="more than"):
        SweepSpec(SCENARIO, REF, ("mujoco",), big).runs()


def test_grid_runs_and_ids():
    spec = SweepSpec(SCENARIO, REF + ({"wbc": "placo_dynamics"},), ("mujoco", "pybullet"), parse_vary(VARY))
    runs = spec.runs()
    assert len(runs) == 2 * 2 * 2 * 2 * 2
    assert len({r["run_id"] for r in runs}) == len(runs)
    # push defaults filled in; every parameter present
    assert all(set(r["params"]) == set(AXES) for r in runs)
    assert {r["params"]["phase_fraction"] for r in runs} == {0.5} and {r["params"]["push_time"] for r in runs} == {1.2}
    # ids are stable (same definition, same id) and depend on every part of the definition
    again = SweepSpec(SCENARIO, REF + ({"wbc": "placo_dynamics"},), ("mujoco", "pybullet"), parse_vary(VARY)).runs()
    assert [r["run_id"] for r in runs] == [r["run_id"] for r in again]
    other = SweepSpec(SCENARIO.with_overrides(duration=2.6), REF, ("mujoco",), parse_vary(VARY)).runs()
    assert not {r["run_id"] for r in other} & {r["run_id"] for r in runs}


def test_terrain_provider_axis_chooses_the_runs_terrain_plugin(monkeypatch):
    """``terrain_provider`` gives each run its ``terrain`` plugin (blind or the map), enters the
    run id only when varied, and a run without it keeps the id it had before the axis existed."""
    import flatslip.core.analysis.sweep as S
    from flatslip.core.runtime import session

    assert parse_vary(["terrain_provider=none,map"])["terrain_provider"] == ["none", "map"]
    spec = SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["step_height=0.03", "terrain_provider=none,map"]))
    runs = spec.runs()
    assert [r["params"]["terrain_provider"] for r in runs] == ["none", "map"]
    assert len({r["run_id"] for r in runs}) == 2
    plain = S.make_run(SCENARIO, "mujoco", REF[0], {"friction": 0.5})
    assert plain["run_id"] == S.make_run(SCENARIO, "mujoco", REF[0], {"friction": 0.5, "terrain_provider": None})["run_id"]
    seen = []

    def fake_run(scenario, names, **kwargs):
        seen.append((names.get("terrain"), scenario.terrain))
        raise RuntimeError("not run")

    monkeypatch.setattr(session, "run_scenario", fake_run)
    for run in runs:
        assert S.execute_run(run)["status"] == 3  # the fake's failure, stored as a failed run
    assert [name for name, _ in seen] == ["none", "map"] and all(t is not None for _, t in seen)
    seen.clear()
    S.execute_run(plain)
    assert seen == [(None, None)]  # not varied: the stack's default (DEFAULTS), the scenario's ground


def test_random_sample_is_seeded_and_in_range():
    axes = parse_vary(["impulse=1:12", "direction=all", "phase=stance,flight", "phase_fraction=0:0.9",
                       "seed=0:3"], random=True)
    a = SweepSpec(SCENARIO, REF, ("mujoco",), axes, samples=50, seed=7).runs()
    b = SweepSpec(SCENARIO, REF, ("mujoco",), axes, samples=50, seed=7).runs()
    c = SweepSpec(SCENARIO, REF, ("mujoco",), axes, samples=50, seed=8).runs()
    assert [r["run_id"] for r in a] == [r["run_id"] for r in b] != [r["run_id"] for r in c]
    imp = np.array([r["params"]["impulse"] for r in a])
    assert imp.min() >= 1 and imp.max() <= 12 and len(set(imp)) > 40
    assert {r["params"]["seed"] for r in a} == {0, 1, 2, 3}
    assert {r["params"]["direction"] for r in a} == set(DIRECTIONS)
    assert all(0 <= r["params"]["phase_fraction"] <= 0.9 for r in a)
    # a point drawn twice is one run
    few = SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["impulse=2,4", "direction=left,right"], random=True),
                    samples=30).runs()
    assert len(few) == 4 and len({r["run_id"] for r in few}) == 4


def test_largest_recoverable_impulse_definition():
    f = recoverable_impulse
    assert f([2, 4, 6, 8], [True, True, False, False]) == {
        "recoverable_impulse_Ns": 4.0, "first_failure_Ns": 6.0, "all_survived": False, "non_monotone": False,
        "magnitudes": 4}
    assert f([2, 4, 6], [False, True, True])["recoverable_impulse_Ns"] == 0.0
    assert f([2, 4, 6], [False, True, True])["non_monotone"]
    res = f([6, 2, 4], [True, True, True])
    assert res["recoverable_impulse_Ns"] == 6.0 and res["all_survived"] and res["first_failure_Ns"] is None
    # a magnitude counts as survived only if every run at it (e.g. every seed) survived
    assert f([2, 2, 4, 4], [True, True, True, False])["recoverable_impulse_Ns"] == 2.0


def test_result_store_skips_a_torn_line_and_appends_after_it(tmp_path):
    store = ResultStore(tmp_path / "results.jsonl")
    store.append({"run_id": "a", "x": 1})
    with open(store.path, "a") as f:
        f.write('{"run_id": "b", "x"')  # killed mid-write
    assert set(store.load()) == {"a"}
    store.append({"run_id": "c", "x": 3})
    assert store.load() == {"a": {"run_id": "a", "x": 1}, "c": {"run_id": "c", "x": 3}}


def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path):
    out = tmp_path / "s"
    for args, words in [
        (["--vary", "gravity=2"], ["unknown perturbation", "impulse"]),
        (["--vary", "impulse=2", "--wbc", "no_such_wbc"], ["no_such_wbc", "tsc_qp"]),
        (["--vary", "impulse=2", "--backend", "mujoco", "nosim"], ["nosim", "pybullet"]),
        (["--vary", "impulse=2:9"], ["LO:HI:N"]),
        ([], ["nothing to vary"]),
        (["--vary", "impulse=2", "--executor", "dask"], ["--address"]),
        (["--vary", "impulse=2", "--scenario", "no-such-scenario"], ["no-such-scenario", "fixed-speed"]),
    ]:
        proc = flatslip("sweep", "--out", str(out), *args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert all(w in proc.stderr for w in words), (args, proc.stderr)
        assert not out.exists()


# ---------------------------------------------------------------------------- closed loop


@pytest.fixture(scope="module")
def pool_sweep(tmp_path_factory):
    """The 8-run sweep on the process pool: interrupted after 3 runs (--max-runs), then resumed."""
    out = tmp_path_factory.mktemp("sweep") / "pool"
    first = flatslip(*SWEEP_ARGS, "--out", str(out), "--max-runs", "3")
    lines_first = (out / "results.jsonl").read_text().splitlines()
    second = flatslip(*SWEEP_ARGS, "--out", str(out))
    return out, first, lines_first, second


def test_pool_sweep_is_resumable(pool_sweep):
    out, first, lines_first, second = pool_sweep
    assert first.returncode == 1, first.stderr  # incomplete
    assert "3/8 runs stored (0 were already stored, 3 run now)" in first.stdout
    assert len(lines_first) == 3
    assert second.returncode == 0, second.stderr
    assert "8/8 runs stored (3 were already stored, 5 run now)" in second.stdout
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == 8 and lines[:3] == lines_first  # the stored runs were not run again
    ids = [json.loads(line)["run_id"] for line in lines]
    assert len(set(ids)) == 8 and set(ids) == set(json.loads((out / "sweep.json").read_text())["run_ids"])
    assert "8/8 runs" in second.stderr and "ETA" in second.stderr  # progress bar


def test_pool_sweep_tables_and_heatmaps(pool_sweep):
    out = pool_sweep[0]
    records = ResultStore(out / "results.jsonl").load()
    for r in records.values():
        assert r["error"] is None and r["log_digest"]
        assert r["push_applied_t"] >= 1.2
        # the push landed in the phase asked for, about half-way through it
        assert r["push_phase_observed"] == r["params"]["phase"]
        assert r["push_fraction_realised"] == pytest.approx(0.5, abs=0.05)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["runs_stored"] == 8 and summary["push_phase_mismatches"] == 0
    overall = [row for row in summary["survival"] if row["axis"] == "all"]
    assert len(overall) == 1 and overall[0]["runs"] == 8
    assert overall[0]["survived"] == sum(r["survived"] for r in records.values())
    # the table's largest recoverable impulse follows from the runs
    table = list(csv.DictReader((out / "recoverable_impulse.csv").open()))
    assert len(table) == 4 and {(t["direction"], t["phase"]) for t in table} == {
        (d, p) for d in ("left", "down") for p in ("stance", "flight")}
    for t in table:
        cell = {r["params"]["impulse"]: r["survived"] for r in records.values()
                if r["params"]["direction"] == t["direction"] and r["params"]["phase"] == t["phase"]}
        expected = 0.0 if not cell[3.0] else (16.0 if cell[16.0] else 3.0)
        assert float(t["recoverable_impulse_Ns"]) == expected, (t, cell)
    assert [(r["direction"], r["phase"], r["recoverable_impulse_Ns"]) for r in summary["recoverable_impulse"]] == [
        (t["direction"], t["phase"], float(t["recoverable_impulse_Ns"])) for t in table]
    runs = list(csv.DictReader((out / "runs.csv").open()))
    assert len(runs) == 8 and {"impulse", "direction", "phase", "survived", "fall_reason"} <= set(runs[0])
    for png in ("recoverable_impulse.png", "survival_impulse.png"):
        assert (out / png).stat().st_size > 10_000
    # the sweep measures something: 16 N·s sideways in stance is not survived (9 N·s is, since the push-recovery work), 3 N·s are
    by = {(r["params"]["impulse"], r["params"]["direction"], r["params"]["phase"]): r for r in records.values()}
    assert by[(3.0, "left", "flight")]["survived"] and by[(3.0, "down", "flight")]["survived"]
    assert by[(3.0, "left", "stance")]["survived"] and not by[(16.0, "left", "stance")]["survived"]
    assert by[(16.0, "left", "stance")]["fell"] and by[(16.0, "left", "stance")]["fall_reason"]


def test_dask_local_cluster_gives_the_pool_results(pool_sweep, tmp_path):
    import distributed  # a test dependency ([test] extra): a missing one must fail, not skip this test

    from flatslip.core.cli import main

    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  memory_limit="2GiB") as cluster:
        status = main([*SWEEP_ARGS, "--out", str(out), "--executor", "dask", "--address", cluster.scheduler_address,
                       "--quiet"])
    assert status == 0
    pool = ResultStore(pool_sweep[0] / "results.jsonl").load()
    dask = ResultStore(out / "results.jsonl").load()
    assert set(pool) == set(dask) and len(dask) == 8
    assert os.getpid() not in {r["pid"] for r in dask.values()}  # run by the cluster's worker processes
    for run_id in pool:
        assert comparable(dask[run_id]) == comparable(pool[run_id]), run_id
    assert (json.loads((out / "summary.json").read_text())["recoverable_impulse"]
            == json.loads((pool_sweep[0] / "summary.json").read_text())["recoverable_impulse"])
    # The Dask sweep writes the same tables and its heatmaps too.
    for name in ("survival.csv", "recoverable_impulse.csv"):
        assert (out / name).read_text() == (pool_sweep[0] / name).read_text(), name
    for png in ("recoverable_impulse.png", "survival_impulse.png"):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.parametrize("backend", ["mujoco", "pybullet"])
def test_runs_are_deterministic_across_processes(tmp_path, backend):
    """The same run gives the same trajectory, bit for bit, in this process and in pool workers."""
    from flatslip.core.analysis.sweep import iter_results

    spec = SweepSpec(SCENARIO.with_overrides(duration=1.6), REF, (backend,),
                     parse_vary(["impulse=4", "direction=right", "phase=stance"]))
    runs = spec.runs() * 2
    serial = list(iter_results(runs[:1], "serial"))
    pooled = list(iter_results(runs, "process", workers=2))
    assert len({r["pid"] for r in pooled} | {serial[0]["pid"]}) >= 2
    assert serial[0]["log_digest"] and serial[0]["push_applied_t"] is not None
    for r in pooled:
        assert comparable(r) == comparable(serial[0])


def test_runs_sharing_a_trunk_are_grouped_by_everything_but_the_push():
    from flatslip.core.analysis.sweep import group_by_trunk

    spec = SweepSpec(SCENARIO, REF, ("mujoco", "pybullet"),
                     parse_vary(["impulse=3,16", "direction=left,down", "friction=0.5,0.9"]))
    groups = group_by_trunk(spec.runs())
    # one trunk per backend and friction; the 4 pushes of each branch off it
    assert sorted(len(g) for g in groups) == [4, 4, 4, 4]
    for g in groups:
        assert len({(r["backend"], r["params"]["friction"]) for r in g}) == 1
        assert len({(r["params"]["impulse"], r["params"]["direction"]) for r in g}) == 4
    unpushed = SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["friction=0.5,0.9"]))
    assert [len(g) for g in group_by_trunk(unpushed.runs())] == [1, 1]  # nothing to share


def test_a_trunk_ends_once_every_run_has_branched_off(monkeypatch, tmp_path):
    """The trunk of a group is no run of it: once the last run has forked off at its push, the
    trunk stops instead of simulating on to the end (issue 15), and every run has its record."""
    from flatslip.core.analysis import sweep as S
    from flatslip.core.runtime import session

    spec = SweepSpec(SCENARIO.with_overrides(duration=1.6), REF, ("mujoco",),
                     parse_vary(["impulse=3", "direction=left,down", "phase=stance", "push_time=1.0"]))
    runs = spec.runs()
    trunk, real = os.getpid(), session.run_scenario
    ends = []

    def spy(*args, **kwargs):
        try:
            out = real(*args, **kwargs)
        except BaseException as exc:
            if os.getpid() == trunk:
                ends.append(type(exc).__name__)
            raise
        if os.getpid() == trunk:
            ends.append("returned at the end")
        return out

    monkeypatch.setattr(session, "run_scenario", spy)
    assert S.execute_group(runs, str(tmp_path), branches=2) == 2
    assert ends == ["_TrunkDone"]
    records = [json.loads(p.read_text()) for p in tmp_path.glob("*.json")]
    assert sorted(r["run_id"] for r in records) == sorted(r["run_id"] for r in runs)
    assert all(r["push_applied_t"] is not None and r["log_digest"] and r["duration_s"] > 0.5 for r in records)


def test_a_summary_only_run_keeps_the_full_runs_summary_and_log():
    """A sweep's runs compute only the metrics their records keep (summary_only): those values,
    the status and the log are the full run's, bit for bit; the rest is absent or None."""
    from flatslip.core.analysis.sweep import log_digest
    from flatslip.core.runtime.session import run_scenario

    sc = SCENARIO.with_overrides(duration=0.8)
    status, full, log = run_scenario(sc, {"backend": "mujoco"}, plots=False)
    s_status, summary, s_log = run_scenario(sc, {"backend": "mujoco"}, plots=False, summary_only=True)
    assert s_status == status == 0 and log_digest(s_log) == log_digest(log)
    kept = ("fell", "fall_time_s", "fall_reason", "error", "n_stances", "n_flights", "duration_s",
            "flight_vx_error_mps", "apex_error_m", "max_lateral_drift_m", "status", "complete")
    assert {k: summary[k] for k in kept} == {k: full[k] for k in kept}
    assert full["criteria"] and full["timing"] and full["path_error_max_m"] is not None and "estimation_error" in full
    assert summary["criteria"] is None and summary["timing"] is None and summary["passed"] is None
    assert full["max_yaw_drift_rad"] is not None and summary["max_yaw_drift_rad"] is None  # no record keeps it
    assert summary["path_error_max_m"] is None and "estimation_error" not in summary
    with pytest.raises(InvalidInputError, match="summary_only"):
        run_scenario(sc, {"backend": "mujoco"}, out=Path("unused"), summary_only=True)


@pytest.mark.parametrize("executor", ["serial", "fork"])
def test_on_start_runs_once_while_the_runs_are_under_way(executor):
    """iter_results calls on_start once, before the first record arrives (the sweep imports
    matplotlib for its report then, not after the last run)."""
    from flatslip.core.analysis.sweep import iter_results

    spec = SweepSpec(SCENARIO.with_overrides(duration=0.1), REF, ("mujoco",), parse_vary(["friction=0.6,0.8"]))
    events = []
    for record in iter_results(spec.runs(), executor, workers=2, on_start=lambda: events.append("start")):
        events.append(record["run_id"])
    assert events[0] == "start" and events.count("start") == 1 and len(events) == 3


def test_a_stopped_fork_sweep_terminates_its_trunk_workers():
    """Stopping the fork executor (Ctrl-C, SIGTERM: the generator is closed) terminates the trunk
    workers at once. They used to be looked up after the pool's shutdown(), which forgets them,
    so a SIGTERMed sweep waited at exit for every remaining run of the trunk."""
    import multiprocessing
    import signal

    from flatslip.core.analysis.sweep import iter_results

    spec = SweepSpec(SCENARIO.with_overrides(duration=4.0), REF, ("mujoco",),
                     parse_vary(["impulse=3,4,5", "direction=left,right", "phase=stance", "push_time=1.0"]))
    results = iter_results(spec.runs(), "fork", workers=1)
    next(results)
    workers = multiprocessing.active_children()
    assert workers
    results.close()
    for proc in workers:
        proc.join(timeout=60)
        assert not proc.is_alive() and proc.exitcode in (-signal.SIGTERM, 143), proc.exitcode


def test_trunk_workers_fork_only_from_a_single_threaded_process():
    import threading

    from flatslip.core.analysis.sweep import _trunk_context

    if threading.active_count() == 1:
        assert _trunk_context().get_start_method() == "fork"
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait)
    helper.start()
    try:
        assert _trunk_context().get_start_method() == "spawn"
    finally:
        stop.set()
        helper.join()


@pytest.mark.parametrize("backend, impulses", [("mujoco", "3,30"), ("pybullet", "3")])
def test_fork_executor_gives_the_fresh_runs_bit_for_bit(backend, impulses):
    """The fork executor runs the unpushed trunk once and forks each run at its push: every record
    (log digest included) equals a run from its start; a push that never lands in the trunk (due
    at 1.55 s of 1.6 s) is run afresh, and a branch that falls (30 N·s sideways in stance) stops."""
    from flatslip.core.analysis.sweep import iter_results

    spec = SweepSpec(SCENARIO.with_overrides(duration=1.6), REF, (backend,),
                     parse_vary([f"impulse={impulses}", "direction=left", "phase=stance", "push_time=1.0,1.55"]))
    runs = spec.runs()
    serial = {r["run_id"]: r for r in iter_results(runs, "serial")}
    forked = {r["run_id"]: r for r in iter_results(runs, "fork", workers=2)}
    assert set(forked) == set(serial) == {r["run_id"] for r in runs}
    for run_id, r in serial.items():
        assert comparable(forked[run_id]) == comparable(r), run_id
    assert os.getpid() not in {r["pid"] for r in forked.values()}
    landed = [r for r in serial.values() if r["params"]["push_time"] == 1.0]
    assert landed and all(r["push_applied_t"] is not None and r["log_digest"] for r in landed)
    assert all(r.get("push_applied_t") is None for r in serial.values() if r["params"]["push_time"] == 1.55)
    if backend == "mujoco":
        assert any(r["fell"] for r in landed) and any(r["survived"] for r in landed)


def test_friction_and_payload_sweep_serial(tmp_path):
    """Non-impulse perturbations reach the backend: on ice (μ = 0.1) the robot slips and falls."""
    from flatslip.core.analysis.sweep import run_sweep

    spec = SweepSpec(SCENARIO.with_overrides(duration=2.0), REF, ("mujoco",), parse_vary(["friction=0.1,0.8"]))
    outcome = run_sweep(spec, tmp_path, executor="serial", progress=False)
    assert outcome.complete and outcome.ran == 2
    by = {r["params"]["friction"]: r for r in outcome.records.values()}
    assert by[0.8]["survived"] and not by[0.1]["survived"] and by[0.1]["fell"]
    rows = {(row["axis"], row["value"]): row for row in json.loads((tmp_path / "summary.json").read_text())["survival"]}
    assert rows[("friction", 0.1)]["survival_rate"] == 0.0 and rows[("friction", 0.8)]["survival_rate"] == 1.0
    assert rows[("all", "all")]["runs"] == 2
    assert (tmp_path / "survival_axes.png").stat().st_size > 10_000
    assert not (tmp_path / "recoverable_impulse.csv").exists()  # no impulses swept
    assert json.loads((tmp_path / "summary.json").read_text())["notes"] == []  # friction changed the runs


def test_a_perturbation_that_changes_no_log_is_reported():
    from flatslip.core.analysis.sweep import ineffective_axes

    spec = SweepSpec(SCENARIO, REF + ({"estimator": "leg_kinematics"},), ("mujoco",),
                     parse_vary(["sensor_noise=0,1,3", "friction=0.5,0.9"]))
    records = []
    for run in spec.runs():
        p = run["params"]
        blind = run["plugins"]["estimator"] == "ground_truth"  # its logs depend on friction only
        digest = f"{p['friction']}" if blind else f"{p['friction']}-{p['sensor_noise']}"
        records.append({"stack": "reference" if blind else "estimator=leg_kinematics", "backend": "mujoco",
                        "params": p, "log_digest": digest})
    assert ineffective_axes(spec, records) == [("sensor_noise", "reference", "mujoco")]


def test_killed_sweep_resumes_with_the_missing_runs(tmp_path):
    """SIGTERM mid-sweep: exit 130, whole lines stored; the rerun runs only the missing runs.

    On the process executor with one worker, so that the runs end one after the other: on the
    fork executor the four pushes land at the same tick and their branches run at once, so the
    first stored line came with the last (the SIGTERM then found the sweep done, exit -15)."""
    import signal
    import time

    out = tmp_path / "killed"
    args = [sys.executable, "-P", "-m", "flatslip.core.cli", "sweep", "--duration", "1.6", "--workers", "1",
            "--executor", "process", "--vary", "impulse=2,3,4,5", "direction=right", "phase=flight",
            "--out", str(out), "--no-plots"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = out / "results.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (results.exists() and results.read_text().count("\n") >= 1):
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    stored = ResultStore(results).load()
    assert 1 <= len(stored) < 4 and results.read_text().endswith("\n")
    assert f"{len(stored)}/4 runs stored" in err
    rerun = flatslip(*args[4:])
    assert rerun.returncode == 0, rerun.stderr
    assert f"4/4 runs stored ({len(stored)} were already stored, {4 - len(stored)} run now)" in rerun.stdout
    assert len(ResultStore(results).load()) == 4 and results.read_text().count("\n") == 4


def test_report_of_a_random_sweep_from_known_outcomes(tmp_path):
    """Tables and figures of a random sample, from records whose outcome follows a known rule
    (survive below 3 + direction index N·s): the pooled cells find each threshold."""
    from flatslip.core.analysis.sweep import write_report

    axes = parse_vary(["impulse=1:12", "direction=all", "phase=stance,flight", "phase_fraction=0:0.9",
                       "friction=0.3:1.0"], random=True)
    spec = SweepSpec(SCENARIO, REF, ("mujoco",), axes, samples=400, seed=3)
    records = {}
    order = list(DIRECTIONS)
    for run in spec.runs():
        p = run["params"]
        limit = 3.0 + order.index(p["direction"])
        records[run["run_id"]] = {"run_id": run["run_id"], "stack": "reference", "backend": "mujoco", "params": p,
                                  "survived": p["impulse"] < limit, "push_applied_t": 1.3, "error": None}
    summary = write_report(tmp_path, spec, records)
    cells = {(r["direction"], r["phase"]): r for r in summary["recoverable_impulse"]}
    assert len(cells) == 12 and all(r["phase_fraction"] == "all" for r in cells.values())
    for (direction, _), row in cells.items():
        limit = 3.0 + order.index(direction)
        tested = sorted(rec["params"]["impulse"] for rec in records.values()
                        if rec["params"]["direction"] == direction and rec["params"]["phase"] == _)
        assert row["recoverable_impulse_Ns"] == max(m for m in tested if m < limit)
        assert row["first_failure_Ns"] == min(m for m in tested if m >= limit)
        assert not row["non_monotone"] and not row["all_survived"]
    friction_rows = [r for r in summary["survival"] if r["axis"] == "friction"]
    assert len(friction_rows) == 8 and sum(r["runs"] for r in friction_rows) == 400  # 8 bins
    for png in ("recoverable_impulse.png", "survival_impulse.png", "survival_axes.png"):
        assert (tmp_path / png).stat().st_size > 10_000
    assert not (tmp_path / "recoverable_impulse_by_fraction.png").exists()  # fractions are continuous


# ---------------------------------------------------------------------------- plugin-option axes


def test_plugin_option_axis_syntax_and_run_ids():
    from flatslip.core.analysis.sweep import make_run, stack_label
    from flatslip.core.cli.sweep import option_sets

    sets = option_sets(["wbc.com_kp=60,80", "mpc.fz_min=0:10:3"], fixed={"wbc": {"com_kd": 18.0}})
    assert len(sets) == 6 and sets[0] == {"wbc": {"com_kd": 18.0, "com_kp": 60}, "mpc": {"fz_min": 0.0}}
    assert option_sets(['wbc.solver="daqp","quadprog"'])[1] == {"wbc": {"solver": "quadprog"}}
    assert option_sets([]) == ({},)
    for items, words in [(["wbc.com_kp="], "no values"), (["wbc.com_kp=1,1"], "repeated"),
                         (["wbc.com_kp=1,2", "wbc.com_kp=3,4"], "given twice"), (["wbc.com_kp=1:2:x"], "LO:HI:N"),
                         (["wcb.com_kp=1,2"], "did you mean 'wbc'")]:
        with pytest.raises(InvalidInputError, match=words):
            option_sets(items)
    # Runs without options keep their ids (stored sweeps resume); options change the id and label.
    point = SweepSpec(SCENARIO, REF, ("mujoco",), parse_vary(["impulse=3"])).points()[0]
    plain = make_run(SCENARIO, "mujoco", REF[0], point)
    assert make_run(SCENARIO, "mujoco", REF[0], point, {})["run_id"] == plain["run_id"]
    tuned = make_run(SCENARIO, "mujoco", REF[0], point, {"wbc": {"com_kp": 80}})
    assert tuned["run_id"] != plain["run_id"]
    assert stack_label(REF[0], {"wbc": {"com_kp": 80.0}}) == "wbc.com_kp=80"


def test_sweep_over_a_plugin_option_changes_the_runs(tmp_path):
    from flatslip.core.analysis.sweep import run_sweep

    spec = SweepSpec(SCENARIO.with_overrides(duration=0.3), REF, ("mujoco",), {},
                     options=({"wbc": {"com_kp": 40}}, {"wbc": {"com_kp": 100}}))
    outcome = run_sweep(spec, tmp_path, executor="serial", progress=False, plots=False)
    assert outcome.complete and outcome.ran == 2
    by = {r["stack"]: r for r in outcome.records.values()}
    assert set(by) == {"wbc.com_kp=40", "wbc.com_kp=100"}
    assert by["wbc.com_kp=40"]["log_digest"] != by["wbc.com_kp=100"]["log_digest"]  # the option reached the WBC
    assert by["wbc.com_kp=40"]["options"] == {"wbc": {"com_kp": 40}}
    assert json.loads((tmp_path / "sweep.json").read_text())["options"][1] == {"wbc": {"com_kp": 100}}


def test_cli_bad_plugin_option_in_a_sweep_exits_2(tmp_path):
    out = tmp_path / "s"
    proc = flatslip("sweep", "--out", str(out), "--vary", "wbc.com_kpp=60,80")
    assert proc.returncode == 2 and "no option 'com_kpp'" in proc.stderr and "com_kd" in proc.stderr, proc.stderr
    assert not out.exists()
