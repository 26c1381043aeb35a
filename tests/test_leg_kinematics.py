"""The leg_kinematics estimator against the simulator's truth, and in the closed loop.

Bounds (measured on both backends, fixed-speed, closed loop with this estimator):
base-velocity RMS error about 0.011 m/s on MuJoCo and 0.006 m/s on PyBullet over 10 s; the
assertions use 0.03 m/s over a 3 s run (the touchdown transients are a larger share of a short run).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from flatslip.core.analysis.criteria import evaluate, passed
from flatslip.core.control.controller import build_controller
from flatslip.core.interfaces import StateEstimator
from flatslip.core.runtime.runner import simulate
from flatslip.core.runtime.scenarios import load_scenario
from flatslip.core.runtime.session import DEFAULTS, build_stack, initial_state, run_scenario
from flatslip.core.types import Measurement, RobotState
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
    comps = build_stack({**DEFAULTS, "backend": backend}, robot)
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


@pytest.mark.parametrize("backend_name", BACKENDS)
def test_a_push_in_flight_is_seen_through_the_imu(backend_name):
    """A base impulse in a tumbling flight: with the IMU's delta velocity the CoM-velocity
    estimate follows the truth; without it (imu_delta_velocity None) it misses by J / m."""
    from flatslip.core.registry import Registry

    robot = load_robot()
    J = np.array([1.0, 6.5, -8.0])
    errors = {}
    for with_imu in (True, False):
        backend = Registry().create("backend", backend_name, robot)
        try:
            backend.reset(RobotState.make(base_pos=[0.0, 0.0, 3.0], base_ang_vel=[0.8, -0.5, 0.6],
                                          base_lin_vel=[0.4, -0.3, 0.5], q=robot.nominal_q,
                                          qd=np.array([1.0, -2.0, 1.5, -0.5, 0.7, -1.2])))
            est = LegKinematicsEstimator(robot)
            est.reset(backend.measure())
            for k in range(40):
                if k == 10:
                    backend.apply_base_impulse(J)
                backend.step(np.zeros(6), n=2)
                m = backend.measure()
                if not with_imu:
                    m = replace(m, imu_delta_velocity=None, imu_interval=0.0)
                e = est.update(m)
            errors[with_imu] = (e.state.base_lin_vel - m.true_state.base_lin_vel,
                                e.state.base_pos - m.true_state.base_pos)
        finally:
            backend.close()
    print(backend_name, errors)
    np.testing.assert_allclose(errors[True][0], 0.0, atol=0.01 * np.abs(J).max() / robot.total_mass)
    # The push came at the start of a 2 ms interval, the estimator puts it in the middle: 1 mm.
    np.testing.assert_allclose(errors[True][1], 0.0, atol=2e-3)
    np.testing.assert_allclose(errors[False][0], -J / robot.total_mass, rtol=0.01, atol=1e-3)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("scenario_name", ["push-lateral", "push-vertical"])
def test_pushes_in_flight_pass_with_leg_kinematics(scenario_name, backend):
    # 4 s instead of 6: recovery takes under 1 s after the push at 1.2 s on both backends.
    scenario = replace(load_scenario(scenario_name), duration=4.0)
    status, metrics, log = run_scenario(scenario, {"estimator": "leg_kinematics", "backend": backend}, plots=False)
    crit = evaluate(scenario, log, metrics["fell"])
    print(scenario_name, backend, [c.as_dict() for c in crit])
    assert status == 0 and passed(crit), [c.as_dict() for c in crit]
