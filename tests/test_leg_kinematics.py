"""The leg_kinematics estimator against the simulator's truth, and in the closed loop.

Bounds (measured on both backends, fixed-speed, closed loop with this estimator):
base-velocity RMS error about 0.011 m/s on MuJoCo and 0.006 m/s on PyBullet over 10 s; the
assertions use 0.03 m/s over a 3 s run (the touchdown transients are a larger share of a short run).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from flatslip.core.cli_run import DEFAULTS, build_components, initial_state, run_scenario
from flatslip.core.controller import build_controller
from flatslip.core.criteria import evaluate, passed
from flatslip.core.interfaces import StateEstimator
from flatslip.core.runner import simulate
from flatslip.core.scenarios import load_scenario
from flatslip.core.types import Measurement
from flatslip.models import load_robot
from flatslip.plugins.estimators.leg_kinematics import LegKinematicsEstimator

BACKENDS = ["mujoco", "pybullet"]


class Recorder(StateEstimator):
    """Passes the inner estimator's output on and records it with the simulator's truth."""

    def __init__(self, inner, nan_truth: bool = False):
        self.inner, self.nan_truth, self.rows = inner, nan_truth, []

    def _blind(self, m: Measurement) -> Measurement:
        if not self.nan_truth:
            return m
        nan = np.full(3, np.nan)
        return replace(m, true_state=replace(m.true_state, base_pos=nan, base_lin_vel=nan))

    def reset(self, m):
        self.inner.reset(m)

    def update(self, m):
        e = self.inner.update(self._blind(m))
        s = m.true_state
        self.rows.append((s.base_pos.copy(), s.base_lin_vel.copy(), e.state.base_pos, e.state.base_lin_vel))
        return e


def _closed_loop(backend: str, duration: float, nan_truth: bool = False):
    robot = load_robot()
    scenario = load_scenario("fixed-speed")
    comps = build_components({**DEFAULTS, "backend": backend}, robot)
    controller = build_controller(robot, comps["stance_planner"], comps["foothold_planner"], comps["mpc"],
                                  comps["wbc"], scenario.command)
    rec = Recorder(LegKinematicsEstimator(robot), nan_truth)
    try:
        result = simulate(comps["backend"], rec, controller, initial_state(robot, scenario.command(0.0)), duration)
    finally:
        comps["backend"].close()
    rows = [np.array(col) for col in zip(*rec.rows)]
    return result, rows


@pytest.mark.parametrize("backend", BACKENDS)
def test_velocity_tracks_truth_in_closed_loop(backend):
    result, (true_pos, true_vel, est_pos, est_vel) = _closed_loop(backend, 3.0)
    assert not result.fell and result.error is None
    err = est_vel - true_vel
    rms = float(np.sqrt((err ** 2).sum(axis=1).mean()))
    print(f"{backend}: base velocity RMS error {rms:.4f} m/s, max |error| {np.abs(err).max(axis=0)} m/s")
    assert rms < 0.03
    # Height is observable (flat ground): it stays within 5 mm; horizontal position is dead-reckoned.
    assert np.abs(est_pos[:, 2] - true_pos[:, 2]).max() < 0.005
    assert np.abs(est_pos[:, :2] - true_pos[:, :2]).max() < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_fixed_speed_passes_with_leg_kinematics(backend):
    scenario = load_scenario("fixed-speed")
    status, metrics, log = run_scenario(scenario, {"estimator": "leg_kinematics", "backend": backend}, plots=False)
    crit = evaluate(scenario, log, metrics["fell"])
    print(backend, {k: metrics[k] for k in ("flight_vx_error_mps", "apex_error_m", "max_lateral_drift_m",
                                            "max_yaw_drift_rad", "n_stances")})
    assert status == 0 and passed(crit), [c.as_dict() for c in crit]


def test_never_reads_base_position_or_velocity_after_reset():
    """Truth base position and velocity replaced by NaN after reset: the loop still runs."""
    result, (_, true_vel, est_pos, est_vel) = _closed_loop("mujoco", 1.0, nan_truth=True)
    assert result.error is None and not result.fell
    assert np.isfinite(est_pos).all() and np.isfinite(est_vel).all()
    assert np.sqrt(((est_vel - true_vel) ** 2).sum(axis=1).mean()) < 0.03


def test_contact_flags_threshold_and_bad_input():
    from flatslip.core.conformance import canonical_scenarios
    from flatslip.core.errors import InvalidInputError
    from flatslip.core.types import ContactReading

    est = LegKinematicsEstimator(load_robot())
    s = canonical_scenarios().robot_stance
    m = Measurement(0.0, s, ContactReading(np.array([True, False]), np.zeros((2, 3)), np.array([1.5, 0.9])))
    with pytest.raises(InvalidInputError, match="reset"):
        est.update(m)
    est.reset(m)
    assert list(est.update(m).contact) == [True, False]
    with pytest.raises(InvalidInputError, match="leg_kinematics"):
        est.update({"t": 0.0})
    with pytest.raises(InvalidInputError, match="tau_velocity"):
        LegKinematicsEstimator(load_robot(), tau_velocity=0.0)
