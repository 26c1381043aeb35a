"""Bring-up stage 1 of closed-loop running: hopping in place on alternating legs (0 m/s).

The full robot runs the reference stack through :func:`flatslip.core.runtime.session.run_scenario`
(the code path of ``flatslip run --speed 0``) on both backends with the same controller
parameters. Everything is judged from the simulator's log: the CoM from the backend and the
contact flags from the simulator's contact forces, never the controller's phase.

At 0 m/s the planners work on the vertical-bouncing gait (touchdown angle 0) and on speeds
of either sign: the controller's stride-level speed correction makes the planners' command
a few mm/s negative about half the time.
"""

from __future__ import annotations

import numpy as np
import pytest

from flatslip.core.analysis import metrics as M
from flatslip.core.runtime.scenarios import load_scenario
from flatslip.core.runtime.session import run_scenario

BACKENDS = ("mujoco", "pybullet")
APEX = 0.41


@pytest.fixture(scope="module", params=BACKENDS)
def hop(request):
    sc = load_scenario("fixed-speed").with_overrides(speed=0.0, duration=6.0)
    status, metrics, log = run_scenario(sc, {"backend": request.param}, plots=False)
    return request.param, status, metrics, log


def test_hops_without_falling(hop):
    backend, status, metrics, log = hop
    assert metrics["error"] is None, metrics["error"]
    assert status == 0 and not metrics["fell"], f"{backend}: fell at {metrics['fall_time_s']} s"
    assert log["t"][-1] == pytest.approx(6.0, abs=0.01)


def test_stances_alternate_with_flights_between(hop):
    backend, _, _, log = hop
    stances = M.stances(log)
    flights = M.flight_phases(log)
    # About 0.3 s per step (0.21 s stance, 0.09 s flight): some 20 steps in 6 s.
    assert len(stances) >= 15, f"{backend}: only {len(stances)} stances"
    assert M.alternates(stances), f"{backend}: feet do not alternate: {[s.foot for s in stances]}"
    # A flight between every pair of consecutive stances.
    for a, b in zip(stances, stances[1:]):
        assert any(a.t_end <= f.t_start and f.t_end <= b.t_start for f in flights), (
            f"{backend}: no flight between the stances at {a.t_start:.3f} s and {b.t_start:.3f} s")
    # Real flights: the CoM is ballistic (constant horizontal velocity) and reaches the apex.
    t, vel = log["t"], log["com_vel"]
    late = [f for f in flights if f.t_start >= 1.0]
    for f in late:
        idx = (t >= f.t_start + 0.004) & (t <= f.t_end - 0.004)
        assert np.ptp(vel[idx, 0]) < 0.02
    assert np.mean([abs(f.apex - APEX) for f in late]) < 0.02


def test_hops_in_place(hop):
    backend, _, _, log = hop
    flights = [f for f in M.flight_phases(log) if f.t_start >= 1.0]
    mean_vx = float(np.mean([f.mean_vx for f in flights]))
    assert abs(mean_vx) < 0.05, f"{backend}: mean flight vx {mean_vx:.3f} m/s"
    pos = log["com_pos"]
    drift = float(np.max(np.linalg.norm(pos[:, :2] - pos[0, :2], axis=1)))
    assert drift < 0.3, f"{backend}: the CoM drifted {drift:.3f} m from where it started"
    # The stance feet land near the CoM's ground track: the foot under the hopping robot.
    contact, feet = log["contact"], log["foot_pos"]
    for foot in range(2):
        on = contact[:, foot] & (log["t"] >= 1.0)
        assert np.max(np.abs(feet[on, foot, 0] - pos[on, 0])) < 0.06
