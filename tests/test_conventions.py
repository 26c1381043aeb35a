"""Tests of :mod:`flatslip.core.conventions` against MuJoCo, pinocchio and scipy.

The conversions are checked against the engines' own functions, never against themselves:
quaternion order (MuJoCo and flatslip: w, x, y, z; pinocchio and PyBullet: x, y, z, w),
rotation matrices, Z-Y-X Euler angles, and the velocity and acceleration frames of a floating
base at each boundary (MuJoCo: world linear and local angular velocity; pinocchio: local
twist and its derivative).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from flatslip.core import conventions as cv
from flatslip.core.robot import GRAVITY
from flatslip.core.types import RobotState
from flatslip.models import load_robot

ROBOT = load_robot()
RNG = np.random.default_rng(42)
QUATS = [q / np.linalg.norm(q) for q in RNG.normal(size=(8, 4))] + [np.array([1.0, 0, 0, 0])]


def random_state(seed: int) -> RobotState:
    rng = np.random.default_rng(seed)
    return RobotState.make(
        base_pos=rng.normal(size=3),
        base_quat=rng.normal(size=4),
        base_lin_vel=rng.normal(size=3),
        base_ang_vel=rng.normal(size=3),
        q=ROBOT.nominal_q + 0.2 * rng.normal(size=6),
        qd=rng.normal(size=6),
    )


@pytest.fixture(scope="module")
def pin_model():
    model = pin.buildModelFromUrdf(str(ROBOT.urdf_path), pin.JointModelFreeFlyer())
    model.gravity.linear[:] = (0.0, 0.0, -GRAVITY)
    return model


@pytest.fixture(scope="module")
def mj_model():
    model = mujoco.MjModel.from_xml_path(str(ROBOT.mjcf_path))
    model.opt.gravity[:] = (0.0, 0.0, -GRAVITY)
    return model


# -- quaternions and rotations ----------------------------------------------------------------
@pytest.mark.parametrize("q", QUATS)
def test_quaternion_order_matches_pinocchio_and_scipy(q):
    xyzw = cv.quat_wxyz_to_xyzw(q)
    np.testing.assert_allclose(xyzw, pin.Quaternion(q[0], q[1], q[2], q[3]).coeffs(), atol=1e-15)
    np.testing.assert_allclose(cv.quat_xyzw_to_wxyz(xyzw), q, atol=1e-15)
    np.testing.assert_allclose(Rotation.from_quat(xyzw).as_matrix(), cv.quat_to_matrix(q), atol=1e-12)


@pytest.mark.parametrize("q", QUATS)
def test_quat_to_matrix_matches_mujoco_and_pinocchio(q):
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    R = cv.quat_to_matrix(q)
    np.testing.assert_allclose(R, mat.reshape(3, 3), atol=1e-12)
    np.testing.assert_allclose(R, pin.Quaternion(q[0], q[1], q[2], q[3]).toRotationMatrix(), atol=1e-12)
    # world <- body: the body x axis expressed in the world is the first column.
    np.testing.assert_allclose(R @ [1.0, 0, 0], R[:, 0])


@pytest.mark.parametrize("q", QUATS)
def test_matrix_to_quat_matches_mujoco(q):
    R = cv.quat_to_matrix(q)
    back = cv.matrix_to_quat(R)
    assert back[0] >= 0.0
    mj = np.zeros(4)
    mujoco.mju_mat2Quat(mj, R.ravel())
    mj = mj if mj[0] >= 0 else -mj
    np.testing.assert_allclose(back, mj, atol=1e-12)
    np.testing.assert_allclose(abs(back @ q), 1.0, atol=1e-12)


@pytest.mark.parametrize("euler", [(0.1, -0.2, 0.3), (-0.5, 0.4, 2.5), (0.0, 0.0, -3.0), (1.0, -1.2, 0.7)])
def test_euler_zyx_matches_pinocchio_rpy(euler):
    q = cv.quat_from_euler_zyx(euler)
    # pinocchio's rpyToMatrix(r, p, y) = Rz(y) Ry(p) Rx(r), the paper's Z-Y-X convention.
    np.testing.assert_allclose(cv.quat_to_matrix(q), pin.rpy.rpyToMatrix(*euler), atol=1e-12)
    np.testing.assert_allclose(cv.euler_zyx_from_quat(q), euler, atol=1e-12)
    np.testing.assert_allclose(cv.euler_zyx_from_quat(q), pin.rpy.matrixToRpy(cv.quat_to_matrix(q)), atol=1e-12)
    np.testing.assert_allclose(
        Rotation.from_euler("ZYX", euler[::-1]).as_matrix(), cv.quat_to_matrix(q), atol=1e-12
    )


@pytest.mark.parametrize("q", QUATS)
def test_tilt_angle_is_the_angle_between_z_axes(q):
    z_body = cv.quat_to_matrix(q)[:, 2]
    assert cv.tilt_angle(q) == pytest.approx(np.arccos(np.clip(z_body[2], -1, 1)), abs=1e-12)
    assert cv.tilt_angle(cv.quat_from_euler_zyx([0.0, 0.3, 1.0])) == pytest.approx(0.3, abs=1e-12)


# -- pinocchio: configuration and local twist -----------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_state_to_pinocchio_gives_world_velocities_in_local_world_aligned(seed, pin_model):
    s = random_state(seed)
    q, v = cv.state_to_pinocchio(s)
    data = pin_model.createData()
    pin.forwardKinematics(pin_model, data, q, v)
    pin.updateFramePlacements(pin_model, data)
    base = pin_model.getFrameId(ROBOT.base_link)
    np.testing.assert_allclose(data.oMf[base].translation, s.base_pos, atol=1e-12)
    np.testing.assert_allclose(data.oMf[base].rotation, cv.quat_to_matrix(s.base_quat), atol=1e-12)
    twist = pin.getFrameVelocity(pin_model, data, base, pin.LOCAL_WORLD_ALIGNED)
    np.testing.assert_allclose(twist.linear, s.base_lin_vel, atol=1e-12)
    np.testing.assert_allclose(twist.angular, s.base_ang_vel, atol=1e-12)
    np.testing.assert_allclose(q[7:], s.q)
    np.testing.assert_allclose(v[6:], s.qd)


@pytest.mark.parametrize("seed", range(4))
def test_state_from_pinocchio_inverts_state_to_pinocchio(seed):
    s = random_state(seed)
    back = cv.state_from_pinocchio(*cv.state_to_pinocchio(s), t=1.25)
    assert back.t == 1.25
    for field in ("base_pos", "base_quat", "base_lin_vel", "base_ang_vel", "q", "qd"):
        np.testing.assert_allclose(getattr(back, field), getattr(s, field), atol=1e-12, err_msg=field)


@pytest.mark.parametrize("seed", range(4))
def test_pinocchio_acc_to_world_is_the_classical_base_acceleration(seed, pin_model):
    s = random_state(seed)
    q, v = cv.state_to_pinocchio(s)
    a = np.random.default_rng(seed + 10).normal(size=12)
    data = pin_model.createData()
    pin.forwardKinematics(pin_model, data, q, v, a)
    pin.updateFramePlacements(pin_model, data)
    base = pin_model.getFrameId(ROBOT.base_link)
    classical = pin.getFrameClassicalAcceleration(pin_model, data, base, pin.LOCAL_WORLD_ALIGNED)
    lin, ang, qdd = cv.pinocchio_acc_to_world(s, a)
    np.testing.assert_allclose(lin, classical.linear, atol=1e-12)
    np.testing.assert_allclose(ang, classical.angular, atol=1e-12)
    np.testing.assert_allclose(qdd, a[6:])
    np.testing.assert_allclose(cv.world_acc_to_pinocchio(s, lin, ang, qdd), a, atol=1e-12)


@pytest.mark.parametrize("seed", range(2))
def test_pinocchio_acc_to_world_matches_finite_differences(seed, pin_model):
    """Integrate pinocchio's (q, v) by a small step and differentiate the world velocities."""
    s = random_state(seed)
    q, v = cv.state_to_pinocchio(s)
    a = np.random.default_rng(seed + 20).normal(size=12)
    h = 1e-6
    q1 = pin.integrate(pin_model, q, v * h + 0.5 * a * h * h)
    s1 = cv.state_from_pinocchio(q1, v + a * h)
    lin, ang, _ = cv.pinocchio_acc_to_world(s, a)
    np.testing.assert_allclose((s1.base_lin_vel - s.base_lin_vel) / h, lin, atol=1e-4)
    np.testing.assert_allclose((s1.base_ang_vel - s.base_ang_vel) / h, ang, atol=1e-4)


# -- MuJoCo: free joint --------------------------------------------------------------------------------
def _mj_set(model, data, s: RobotState) -> None:
    """flatslip -> MuJoCo as the conventions module documents it."""
    R = cv.quat_to_matrix(s.base_quat)
    data.qpos[:3] = s.base_pos
    data.qpos[3:7] = s.base_quat
    data.qvel[:3] = s.base_lin_vel
    data.qvel[3:6] = R.T @ s.base_ang_vel
    for i, name in enumerate(ROBOT.joint_names):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        data.qpos[model.jnt_qposadr[j]] = s.q[i]
        data.qvel[model.jnt_dofadr[j]] = s.qd[i]


@pytest.mark.parametrize("seed", range(4))
def test_mujoco_free_joint_is_wxyz_world_linear_local_angular(seed, mj_model):
    s = random_state(seed)
    data = mujoco.MjData(mj_model)
    _mj_set(mj_model, data, s)
    mujoco.mj_forward(mj_model, data)
    base = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, ROBOT.base_link)
    np.testing.assert_allclose(data.xpos[base], s.base_pos, atol=1e-12)
    np.testing.assert_allclose(data.xmat[base].reshape(3, 3), cv.quat_to_matrix(s.base_quat), atol=1e-12)
    vel = np.zeros(6)  # (angular, linear) at the body origin, world-oriented
    mujoco.mj_objectVelocity(mj_model, data, mujoco.mjtObj.mjOBJ_XBODY, base, vel, 0)
    np.testing.assert_allclose(vel[3:], s.base_lin_vel, atol=1e-12)
    np.testing.assert_allclose(vel[:3], s.base_ang_vel, atol=1e-12)
    # Local angular velocity: what MuJoCo reports with flg_local=1.
    mujoco.mj_objectVelocity(mj_model, data, mujoco.mjtObj.mjOBJ_XBODY, base, vel, 1)
    np.testing.assert_allclose(vel[:3], data.qvel[3:6], atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_mujoco_and_pinocchio_accelerations_agree_through_the_conventions(seed, mj_model, pin_model):
    """Same state, same torques: MuJoCo's qacc and pinocchio's ABA, both mapped to world."""
    s = random_state(seed)
    # High above the floor and inside the joint ranges, so no constraint acts.
    s = RobotState.make(base_pos=[s.base_pos[0], s.base_pos[1], 3.0], base_quat=s.base_quat,
                        base_lin_vel=s.base_lin_vel, base_ang_vel=s.base_ang_vel,
                        q=np.clip(s.q, ROBOT.joint_lower + 0.05, ROBOT.joint_upper - 0.05), qd=s.qd)
    tau = np.random.default_rng(seed + 30).uniform(-2.0, 2.0, 6)
    data = mujoco.MjData(mj_model)
    _mj_set(mj_model, data, s)
    for i, name in enumerate(ROBOT.joint_names):
        data.qfrc_applied[mj_model.jnt_dofadr[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = tau[i]
    mujoco.mj_forward(mj_model, data)
    assert data.nefc == 0, "no constraint may act, or qacc is not the free dynamics"
    R = cv.quat_to_matrix(s.base_quat)
    # MuJoCo's qacc[:3] is d/dt of the world linear velocity, qacc[3:6] the local angular acceleration.
    mj_lin, mj_ang = data.qacc[:3], R @ data.qacc[3:6]
    q, v = cv.state_to_pinocchio(s)
    a = pin.aba(pin_model, pin_model.createData(), q, v, np.concatenate([np.zeros(6), tau]))
    lin, ang, qdd = cv.pinocchio_acc_to_world(s, a)
    joint_dofs = [mj_model.jnt_dofadr[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ROBOT.joint_names]
    scale = 1.0 + np.abs(a).max()
    np.testing.assert_allclose(mj_lin, lin, atol=1e-9 * scale)
    np.testing.assert_allclose(mj_ang, ang, atol=1e-9 * scale)
    np.testing.assert_allclose(data.qacc[joint_dofs], qdd, atol=1e-9 * scale)
