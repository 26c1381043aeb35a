"""Conversions at the boundaries between flatslip's conventions and the engines'.

flatslip: quaternion (w, x, y, z); base linear and angular velocity in the world frame.
pinocchio/placo: quaternion (x, y, z, w) in ``q[3:7]``; base twist in the local (base) frame
in ``v[0:6]`` as (linear, angular). MuJoCo free joint: quaternion (w, x, y, z); ``qvel[0:3]``
linear velocity in the world frame, ``qvel[3:6]`` angular velocity in the local frame.
PyBullet: quaternion (x, y, z, w); linear and angular velocity in the world frame.
"""

from __future__ import annotations

import math

import numpy as np

from flatslip.core.types import RobotState


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """(w, x, y, z) -> (x, y, z, w)."""
    q = np.asarray(q, dtype=float)
    return np.array([q[1], q[2], q[3], q[0]])


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """(x, y, z, w) -> (w, x, y, z)."""
    q = np.asarray(q, dtype=float)
    return np.array([q[3], q[0], q[1], q[2]])


def _unit_wxyz(q_wxyz) -> list[float]:
    """(w, x, y, z) of ``q_wxyz`` divided by its norm, as Python floats.

    Bit-identical to ``np.asarray(q, float) / np.linalg.norm(q)``: numpy's 2-norm of a vector
    is ``sqrt(x.dot(x))`` (the same BLAS dot, whose summation order differs from a plain
    Python sum), and the element-wise division is the same IEEE operation. The conversions
    below run several times per control tick; numpy calls on scalars cost ~1 µs each.
    """
    if type(q_wxyz) is np.ndarray and q_wxyz.dtype == np.float64 and q_wxyz.ndim == 1 and q_wxyz.flags.c_contiguous:
        # The estimate's quaternion (every tick): the same dot and the same divisions, on floats.
        n = math.sqrt(q_wxyz.dot(q_wxyz))
        w, x, y, z = q_wxyz.tolist()
        return [w / n, x / n, y / n, z / n]
    q = np.asarray(q_wxyz, dtype=float)
    flat = q.ravel(order="K")  # what np.linalg.norm dots: contiguous, whatever the input's strides
    return (q / math.sqrt(flat.dot(flat))).tolist()


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (w, x, y, z): world <- body."""
    w, x, y, z = _unit_wxyz(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def euler_zyx_from_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles (roll, pitch, yaw) in rad of a quaternion (w, x, y, z), shape (3,).

    R = Rz(yaw) · Ry(pitch) · Rx(roll), as in the paper's SRB model.
    """
    w, x, y, z = _unit_wxyz(q_wxyz)
    # The arithmetic on Python floats is numpy's on float64 scalars. The inverse trigonometric
    # functions are libm's (math), which numpy's float64 arctan2 and arcsin call on x86 without
    # AVX-512 (the machines that measured this: the same bits, tests/test_conventions.py); with
    # AVX-512 numpy has SIMD versions of its own that may differ by an ulp. This runs every
    # control tick, where numpy's calls on two scalars cost several times the arithmetic.
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = math.asin(min(max(2 * (w * y - z * x), -1.0), 1.0))
    return np.array([roll, pitch, yaw])


def quat_from_euler_zyx(euler: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of Z-Y-X Euler angles (roll, pitch, yaw) in rad."""
    half = np.asarray(euler, dtype=float) / 2.0
    # One numpy cos and one sin of the three half angles (element-wise equal to the scalar
    # calls), the products on Python floats (the same IEEE operations, left to right).
    cr, cp, cy = np.cos(half).tolist()
    sr, sp, sy = np.sin(half).tolist()
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def tilt_angle(q_wxyz: np.ndarray) -> float:
    """Angle in rad between the base z axis and the world z axis."""
    _, x, y, _ = _unit_wxyz(q_wxyz)
    r22 = 1 - 2 * (x * x + y * y)  # R[2, 2] of quat_to_matrix
    return float(np.arccos(min(max(r22, -1.0), 1.0)))


def state_to_pinocchio(state: RobotState) -> tuple[np.ndarray, np.ndarray]:
    """flatslip state -> pinocchio (q (13,), v (12,)): xyzw quaternion, local base twist."""
    R = quat_to_matrix(state.base_quat)
    q = np.concatenate([state.base_pos, quat_wxyz_to_xyzw(state.base_quat), state.q])
    v = np.concatenate([R.T @ state.base_lin_vel, R.T @ state.base_ang_vel, state.qd])
    return q, v


def state_from_pinocchio(q: np.ndarray, v: np.ndarray, t: float = 0.0) -> RobotState:
    """pinocchio (q (13,), v (12,)) -> flatslip state."""
    quat = quat_xyzw_to_wxyz(q[3:7])
    R = quat_to_matrix(quat)
    return RobotState.make(
        base_pos=q[0:3],
        base_quat=quat,
        base_lin_vel=R @ v[0:3],
        base_ang_vel=R @ v[3:6],
        q=q[7:13],
        qd=v[6:12],
        t=t,
    )


def pinocchio_acc_to_world(state: RobotState, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """pinocchio generalized acceleration (12,) -> (base_lin_acc world, base_ang_acc world, qdd).

    pinocchio's base acceleration is the derivative of the local twist (v_l, w_l). With
    v_world = R v_l: d/dt v_world = R (a_l + w_l x v_l); likewise d/dt w_world = R alpha_l
    (the w_l x w_l term vanishes).
    """
    R = quat_to_matrix(state.base_quat)
    v_l = R.T @ state.base_lin_vel
    w_l = R.T @ state.base_ang_vel
    lin = R @ (a[0:3] + np.cross(w_l, v_l))
    ang = R @ a[3:6]
    return lin, ang, np.asarray(a[6:12], dtype=float)


def world_acc_to_pinocchio(state: RobotState, base_lin_acc, base_ang_acc, qdd) -> np.ndarray:
    """Inverse of :func:`pinocchio_acc_to_world`: returns pinocchio's acceleration (12,)."""
    R = quat_to_matrix(state.base_quat)
    v_l = R.T @ state.base_lin_vel
    w_l = R.T @ state.base_ang_vel
    a_lin = R.T @ np.asarray(base_lin_acc, dtype=float) - np.cross(w_l, v_l)
    a_ang = R.T @ np.asarray(base_ang_acc, dtype=float)
    return np.concatenate([a_lin, a_ang, np.asarray(qdd, dtype=float)])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of wxyz quaternions, shape (4,) each."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
