"""Rotations: Z-Y-X Euler angles (the SRB model's attitude), skew matrices and the SO(3)
exponential. Quaternion conversions at the boundaries are in :mod:`flatslip.core.conventions`.

Euler angles are (roll, pitch, yaw) in rad with R = Rz(yaw) Ry(pitch) Rx(roll).
"""

from __future__ import annotations

import numpy as np


def dot3(a, b) -> float:
    """The dot product of two 3-vectors (sequences of floats), summed left to right.

    That is the sum numpy's ``a @ b`` gives for three float64 elements with the OpenBLAS it
    ships (its ddot kernel adds short vectors in order, without FMA; tests/test_fast_paths.py
    checks it on this machine), at a fifth of the cost of the numpy call on small arrays.
    """
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a0 * b0 + a1 * b1) + a2 * b2


def rotation_zyx(euler: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for Euler angles of shape (..., 3); returns (..., 3, 3)."""
    e = np.asarray(euler, dtype=float)
    cr, sr = np.cos(e[..., 0]), np.sin(e[..., 0])
    cp, sp = np.cos(e[..., 1]), np.sin(e[..., 1])
    cy, sy = np.cos(e[..., 2]), np.sin(e[..., 2])
    R = np.empty(e.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def rotation_zyx_one(euler: np.ndarray) -> np.ndarray:
    """:func:`rotation_zyx` of one (roll, pitch, yaw) (3,), rad -> (3, 3).

    The same products in the same order on Python floats, and one numpy cos and sin of the
    three angles (element-wise equal to its scalar calls): bit-identical, at a third of the
    cost of the batched version on a single angle triple (it runs every control tick).
    """
    cr, cp, cy = np.cos(euler).tolist()
    sr, sp, sy = np.sin(euler).tolist()
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def euler_zyx_from_matrix(R: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles (roll, pitch, yaw) of a rotation matrix (3, 3)."""
    roll = np.arctan2(R[2, 1], R[2, 2])
    pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def euler_rate_inverse(euler: np.ndarray) -> np.ndarray:
    """E(Θ)⁻¹ (..., 3, 3): maps the world angular velocity to Z-Y-X Euler rates, Θ̇ = E⁻¹ ω.

    Singular at pitch = ±90°, far outside running.
    """
    e = np.asarray(euler, dtype=float)
    cp, sp = np.cos(e[..., 1]), np.sin(e[..., 1])
    cy, sy = np.cos(e[..., 2]), np.sin(e[..., 2])
    M = np.zeros(e.shape[:-1] + (3, 3))
    M[..., 0, 0] = cy / cp
    M[..., 0, 1] = sy / cp
    M[..., 1, 0] = -sy
    M[..., 1, 1] = cy
    M[..., 2, 0] = cy * sp / cp
    M[..., 2, 1] = sy * sp / cp
    M[..., 2, 2] = 1.0
    return M


def skew(v: np.ndarray) -> np.ndarray:
    """[v]×, with [v]× x = v × x, for vectors of shape (..., 3); returns (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    if v.shape == (3,):  # one vector (every control tick): a third of the batched cost, same values
        return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


def expm_so3(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: exp([φ]×), (3, 3)."""
    angle = float(np.linalg.norm(phi))
    K = skew(phi)
    if angle < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(angle) / angle * K + (1.0 - np.cos(angle)) / angle**2 * (K @ K)
