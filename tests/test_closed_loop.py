"""Closed-loop 3D running on the backends: the paper's experiments, judged from the simulator's log.

Every scenario runs through :func:`flatslip.core.runtime.session.run_scenario`, the code path of
``flatslip run``, with the same controller parameters on both backends. The criteria are
evaluated on the logged simulator state (CoM from the backend, contact flags from the
simulator's contact forces), never on the controller's belief; the fixed-speed test also
recomputes its numbers here from the raw arrays.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import closed_loop, shared_run

from flatslip.core.analysis import criteria as C
from flatslip.core.analysis import metrics as M
from flatslip.core.runtime.scenarios import load_scenario, scenario_from_dict
from flatslip.core.runtime.session import run_scenario

BACKENDS = ("mujoco", "pybullet")
SCENARIOS = ("fixed-speed", "speed-steps", "speed-ramp", "push-vertical", "push-lateral")
try:
    import pydrake  # noqa: F401

    HAVE_DRAKE = True
except ImportError:  # the optional engine: pip install 'flatslip[drake]'
    HAVE_DRAKE = False


def _flights(log: dict) -> list[tuple[int, int]]:
    """Contact-free intervals of at least 30 ms, from the simulator's contact flags."""
    free = ~log["contact"].any(axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], free.astype(int), [0]])))
    spans = list(zip(edges[::2], edges[1::2]))
    t = log["t"]
    return [(i, j) for i, j in spans if t[j - 1] - t[i] >= 0.03]


#: One run per scenario and backend, shared by every test that judges it (tests/conftest.py).
RUNS = [pytest.param(s, b, marks=shared_run(s, b), id=f"{s}-{b}") for s in SCENARIOS for b in BACKENDS]


@pytest.mark.parametrize("scenario, backend", RUNS)
def test_scenario_passes_its_criteria(backend, scenario):
    sc, (status, metrics, log) = closed_loop(scenario, backend)
    assert metrics["error"] is None, metrics["error"]
    failed = [c for c in C.evaluate(sc, log, metrics["fell"]) if not c.passed]
    assert not failed, f"{backend}/{scenario}: " + "; ".join(f"{c.name} = {c.value} ({c.limit})" for c in failed)
    assert status == 0
    assert metrics["n_stances"] >= 10


@pytest.mark.skipif(not HAVE_DRAKE, reason="needs the drake extra (pip install 'flatslip[drake]')")
@pytest.mark.parametrize("scenario", ["fixed-speed", "push-lateral"])
def test_scenario_passes_its_criteria_on_drake(scenario):
    """The third engine, same controller parameters: the paper's fixed speed and lateral push,
    4 s each (a Drake physics step costs several MuJoCo steps; the full-length runs of all five
    scenarios are in the README's results table)."""
    sc = load_scenario(scenario).with_overrides(duration=4.0)
    status, metrics, log = run_scenario(sc, {"backend": "drake"}, plots=False)
    assert metrics["error"] is None, metrics["error"]
    assert metrics["backend"] == "drake"
    failed = [c for c in C.evaluate(sc, log, metrics["fell"]) if not c.passed]
    assert not failed, f"drake/{scenario}: " + "; ".join(f"{c.name} = {c.value} ({c.limit})" for c in failed)
    assert status == 0
    assert metrics["n_stances"] >= 10
    if scenario == "push-lateral":
        assert len(log["pushes"]) == 1


@pytest.mark.parametrize("backend", [pytest.param(b, marks=shared_run("fixed-speed", b)) for b in BACKENDS])
def test_fixed_speed_from_raw_arrays(backend):
    """0.6 m/s at apex 0.41 m, recomputed from log arrays: flight speed, apex, alternation."""
    _, (status, metrics, log) = closed_loop("fixed-speed", backend)
    assert status == 0 and not metrics["fell"]
    t, vel, pos, contact = log["t"], log["com_vel"], log["com_pos"], log["contact"]
    flights = [(i, j) for i, j in _flights(log) if t[i] >= t[-1] - 5.0]
    assert len(flights) >= 12
    speed_error = np.mean([abs(vel[i:j, 0].mean() - 0.6) for i, j in flights])
    apex_error = np.mean([abs(pos[i:j, 2].max() - 0.41) for i, j in flights])
    assert speed_error < 0.05 and apex_error < 0.02
    # In flight the horizontal CoM velocity is constant: the robot truly flies.
    assert max(np.ptp(vel[i + 2:j - 2, 0]) for i, j in flights) < 0.02
    # Stances alternate left/right, each preceded by a flight.
    feet = [int(np.argmax(contact[j])) for _, j in _flights(log) if j < len(t)]
    assert all(a != b for a, b in zip(feet, feet[1:]))
    assert abs(pos[:, 1] - pos[0, 1]).max() < 0.3


@pytest.mark.parametrize("backend", BACKENDS)
def test_slow_running_stage(backend):
    """The bring-up stage below the paper's speed: 0.3 m/s for 6 s."""
    sc = load_scenario("fixed-speed").with_overrides(speed=0.3, duration=6.0)
    status, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    assert status == 0, metrics.get("fall_reason")
    flights = [(i, j) for i, j in _flights(log) if log["t"][i] >= 3.0]
    assert np.mean([abs(log["com_vel"][i:j, 0].mean() - 0.3) for i, j in flights]) < 0.05


@shared_run("fixed-speed", "mujoco")
def test_torques_stay_within_limits_and_only_joints_act():
    """The logged torques respect the model's limits (the runner applies nothing else), over the
    whole fixed-speed run."""
    from flatslip.models import load_robot

    robot = load_robot()
    _, (_, _, log) = closed_loop("fixed-speed", "mujoco")
    assert np.all(np.abs(log["tau"]) <= robot.torque_limits + 1e-9)
    assert log["pushes"].shape == (0, 4)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("names", [{"wbc": "placo_dynamics"}, {"foothold_planner": "raibert"}],
                         ids=["placo_dynamics", "raibert"])
@pytest.mark.parametrize("scenario", ("fixed-speed", "push-lateral"))
def test_alternative_plugins_run_the_robot(backend, names, scenario):
    """The other reference plugins swapped into the stack pass the same criteria."""
    sc = load_scenario(scenario)
    status, metrics, log = run_scenario(sc, {"backend": backend, **names}, plots=False)
    failed = [c for c in C.evaluate(sc, log, metrics["fell"]) if not c.passed]
    assert status == 0 and not failed, [c.as_dict() for c in failed]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("time_s, impulse", [(1.5, (0.0, -6.5, 0.0)), (2.0, (0.0, 0.0, -8.0))],
                         ids=["lateral-right-at-1.5s", "down-at-2.0s"])
def test_push_recovery_does_not_depend_on_when_or_which_side(backend, time_s, impulse):
    """The paper's impulses at another time and to the other side are recovered too."""

    sc = scenario_from_dict({"name": "push-variant", "duration": 5.0, "speed": 0.6,
                             "pushes": [{"time": time_s, "impulse": list(impulse)}]})
    status, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    assert status == 0 and not metrics["fell"], metrics.get("fall_reason")
    assert len(log["pushes"]) == 1
    dt = M.recovery_time(M.flight_phases(log), float(log["pushes"][0, 0]), 0.41, 0.1, 0.03)
    assert dt <= 3.0


def _recovery(log: dict, t_push: float, apex: float = 0.41) -> dict:
    """Issue 13's "recovered", from the simulator's log: from 3 s after the push the stances
    alternate and every flight's mean forward speed is within 0.1 m/s of its command and its
    apex within 0.03 m of ``apex``."""
    t_from = t_push + 3.0
    phases = [p for p in M.flight_phases(log) if p.t_start >= t_from]
    after = [s for s in M.stances(log) if s.t_start >= t_from]
    return {"flights": len(phases), "stances": len(after), "alternate": M.alternates(after),
            "speed_error": max((abs(p.mean_vx - p.cmd_vx) for p in phases), default=float("inf")),
            "apex_error": max((abs(p.apex - apex) for p in phases), default=float("inf"))}


@pytest.mark.parametrize("backend", BACKENDS)
def test_lateral_push_early_in_a_stance_is_recovered(backend):
    """6.5 N·s sideways at 0.1 of a stance, toward the stance foot's side: the hard case.

    The first stance after 1.2 s is the left foot's; the push to the left carries the CoM over
    and past that foot at 0.9-1.1 m/s, and the right foot could catch it only by crossing
    over beyond its ab/ad range. Before the same-foot step, the early lift-off before the knee
    stop and the friction-bounded footholds this fell on both backends 0.3-0.55 s after the
    push (the limit at 0.1 of a stance was between 3.0 and 4.5 N·s).
    """
    sc = scenario_from_dict({"name": "lateral-early-stance", "duration": 6.0, "speed": 0.6,
                             "pushes": [{"time": 1.2, "impulse": [0.0, 6.5, 0.0], "phase": "stance",
                                         "phase_fraction": 0.1}]})
    status, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    assert status == 0 and not metrics["fell"], metrics.get("fall_reason")
    assert len(log["pushes"]) == 1
    phase, fraction = log["push_phase"][0]
    assert phase == 1 and abs(fraction - 0.1) < 0.03, log["push_phase"]  # left stance, early
    r = _recovery(log, float(log["pushes"][0, 0]))
    assert r["flights"] >= 4 and r["stances"] >= 4, r
    assert r["alternate"], r
    assert r["speed_error"] <= 0.1 and r["apex_error"] <= 0.03, r
