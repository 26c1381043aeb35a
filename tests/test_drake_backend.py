"""The Drake backend's own choices (the interface's checks are in test_backends.py).

The contact parameters come from the physics (``flatslip.backends.drake_backend``'s docstring):
these tests check that Drake simulates what the docstring says, from the simulated state.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pydrake", reason="needs the drake extra (pip install 'flatslip[drake]')")

from flatslip.backends import drake_backend as D  # noqa: E402
from flatslip.core.conventions import quat_from_euler_zyx  # noqa: E402
from flatslip.core.errors import InvalidInputError  # noqa: E402
from flatslip.core.robot import GRAVITY  # noqa: E402
from flatslip.core.types import RobotState  # noqa: E402
from flatslip.models import load_robot  # noqa: E402

ROBOT = load_robot()
M = float(ROBOT.total_mass)
KP, KD = 80.0, 1.0


def stand(backend, drop: float, steps: int):
    """Drop from ``drop`` m onto the feet under a posture hold; per-step readings and CoM velocity."""
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, ROBOT.nominal_base_height + drop], q=ROBOT.nominal_q))
    readings, vel = [], [backend.com()[1]]
    for _ in range(steps):
        s = backend.get_state()
        backend.step(KP * (ROBOT.nominal_q - s.q) - KD * s.qd)
        readings.append(backend.contacts())
        vel.append(backend.com()[1])
    return readings, np.array(vel)


def test_point_contact_has_the_documented_stiffness():
    """Standing still, each foot sinks F / k into the floor, k = m ω² = 3.2e5 N/m (the MJCF's
    5 ms time constant for the whole mass on one foot); the feet carry the weight."""
    backend = D.DrakeBackend(ROBOT)
    k = M * D.CONTACT_OMEGA**2
    assert k == pytest.approx(3.18e5, rel=0.01)
    readings, _ = stand(backend, 0.0, 900)  # still at 0.8-0.9 s (point feet tip over later)
    forces = np.array([r.forces for r in readings[-100:]])
    assert forces[:, :, 2].sum(axis=1).mean() == pytest.approx(M * GRAVITY, rel=0.02)
    sink = ROBOT.foot_radius - backend.foot_positions()[:, 2]  # sphere centre above the floor
    np.testing.assert_allclose(sink, forces[-1, :, 2] / k, rtol=0.02)
    assert 0.05e-3 < sink.min() and sink.max() < 0.2e-3  # a hard floor: about 0.12 mm


def test_hydroelastic_feet_land_and_carry_the_robot():
    """contact_model="hydroelastic": the feet touch down when they reach the floor, the reported
    forces account for the CoM's motion (Newton, every step) and carry the weight standing."""
    backend = D.DrakeBackend(ROBOT, contact_model="hydroelastic")
    assert "hydroelastic" in backend.version
    drop = 0.02
    readings, vel = stand(backend, drop, 900)  # the posture hold settles by 0.7 s
    touch = next(k for k, r in enumerate(readings) if r.in_contact.all())
    assert abs((touch + 1) * backend.dt - np.sqrt(2 * drop / GRAVITY)) <= 2.5 * backend.dt
    total = np.array([r.forces.sum(axis=0) for r in readings])
    implied = M * (np.diff(vel, axis=0) / backend.dt + np.array([0.0, 0.0, GRAVITY]))
    stance = total[:, 2] > 5.0
    assert stance.sum() > 800
    np.testing.assert_allclose(total[stance], implied[stance], atol=0.01 * np.abs(total[stance]).max())
    assert total[700:, 2].mean() == pytest.approx(M * GRAVITY, rel=0.03)
    assert not any(r.other_ground_contact for r in readings)


def test_reported_quaternion_is_unit_while_drakes_drifts():
    """Drake integrates the quaternion to first order and never renormalises it; the backend
    reports the normalised one, which is the rotation Drake's kinematics use."""
    backend = D.DrakeBackend(ROBOT)
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, 3.0], base_quat=quat_from_euler_zyx([0.3, -0.2, 0.7]),
                                  base_ang_vel=[2.0, -1.5, 1.0], q=ROBOT.nominal_q))
    backend.step(np.zeros(6), n=300)
    raw = backend._x()[backend._bq:backend._bq + 4]
    assert abs(np.linalg.norm(raw) - 1.0) > 1e-4  # the drift is real
    s = backend.get_state()
    assert np.linalg.norm(s.base_quat) == pytest.approx(1.0, abs=1e-15)
    R = backend._plant.EvalBodyPoseInWorld(backend._pc, backend._base).rotation().matrix()
    from flatslip.core.conventions import quat_to_matrix

    np.testing.assert_allclose(quat_to_matrix(s.base_quat), R, atol=1e-14)


@pytest.mark.parametrize(("options", "pattern"), [
    ({"contact_model": "mesh"}, r"contact_model must be one of \('point', 'hydroelastic'\), got 'mesh'"),
    ({"approximation": "pgs"}, r"approximation must be one of \('sap', 'tamsi', 'lagged', 'similar'\), got 'pgs'"),
])
def test_bad_options_name_what_is_valid(options, pattern):
    with pytest.raises(InvalidInputError, match=pattern):
        D.DrakeBackend(ROBOT, **options)


def test_a_held_base_does_not_move_at_all():
    """hold_base locks the floating joint: with the legs slammed into their stops by full
    alternating torques for 0.3 s the base pose stays bit for bit, and it falls once released."""
    backend = D.DrakeBackend(ROBOT)
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, 1.0], base_quat=quat_from_euler_zyx([0.4, -0.3, 1.1]),
                                  base_lin_vel=[0.3, 0.0, 0.0], q=ROBOT.nominal_q))
    backend.hold_base(True)
    held = backend.get_state()
    assert np.all(held.base_lin_vel == 0.0) and np.all(held.base_ang_vel == 0.0)
    limits = np.asarray(ROBOT.torque_limits) * np.array([1, -1, 1, -1, 1, -1])
    for k in range(300):
        backend.step(limits * np.sign(np.sin(0.03 * k + 0.1)))
    s = backend.get_state()
    np.testing.assert_array_equal(s.base_pos, held.base_pos)
    np.testing.assert_array_equal(s.base_quat, held.base_quat)
    assert np.abs(s.q - held.q).max() > 0.5  # the legs did move
    backend.hold_base(False)
    backend.step(np.zeros(6), n=10)
    assert backend.get_state().base_lin_vel[2] == pytest.approx(-GRAVITY * 10 * backend.dt, abs=0.02)
