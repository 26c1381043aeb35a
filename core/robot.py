"""The robot description that every layer shares.

A :class:`RobotModel` is what a controller may know about the robot a priori
(as it would on hardware): kinematic and dynamic files, joint order, limits and
nominal posture. It never carries simulator state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Canonical joint order used by every flatslip array of joint values.
JOINT_NAMES: tuple[str, ...] = (
    "left_hip_abad",
    "left_hip_flexion",
    "left_knee",
    "right_hip_abad",
    "right_hip_flexion",
    "right_knee",
)

#: Index of each foot in arrays of shape (2, ...): 0 left, 1 right.
FEET: tuple[str, str] = ("left", "right")

GRAVITY: float = 9.81
"""Magnitude of gravity in m/s², along -z of the world frame. Both backends use it."""


@dataclass(frozen=True)
class RobotModel:
    """Static description of a point-foot biped.

    Attributes:
        name: Model name, e.g. ``"point_biped"``.
        urdf_path: URDF used by PyBullet and by pinocchio/placo.
        mjcf_path: MJCF used by MuJoCo (robot plus floor scene).
        joint_names: Actuated joints in canonical order (6,).
        foot_links: URDF link / MJCF body name of each foot sphere, (left, right).
        base_link: URDF link / MJCF body name of the floating base.
        torque_limits: Symmetric joint torque limits in N·m, shape (6,).
        velocity_limits: Joint speed limits in rad/s, shape (6,).
        joint_lower: Joint position lower limits in rad, shape (6,).
        joint_upper: Joint position upper limits in rad, shape (6,).
        nominal_q: Nominal joint posture in rad, shape (6,).
        nominal_base_height: Base origin height in m with both feet touching
            flat ground at ``nominal_q`` and the base level.
        total_mass: Total mass in kg.
        foot_radius: Radius of the foot spheres in m.
        hip_offsets: Ab/ad joint positions in the base frame in m, shape (2, 3).
        leg_lengths: Thigh and shank lengths in m, (thigh, shank).
        mu: Nominal ground friction coefficient.
        nominal_com: CoM in the base frame at ``nominal_q``, m, shape (3,).
        nominal_com_height: CoM height above flat ground at the nominal stand (both feet
            down, base level), m.
        nominal_inertia: Whole-body (composite) inertia about the CoM at ``nominal_q``, in base
            axes, kg·m², shape (3, 3): the single rigid body of the MPC. ``None``: computed from
            the URDF with pinocchio when needed.
        base_mass: Mass of the base link alone, kg (``None`` if unknown).
        flexion_offsets: Hip and knee flexion offsets of the leg geometry, rad, shape (2,)
            (``None`` if the model has none).
    """

    name: str
    urdf_path: Path
    mjcf_path: Path
    joint_names: tuple[str, ...]
    foot_links: tuple[str, str]
    base_link: str
    torque_limits: np.ndarray
    velocity_limits: np.ndarray
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    nominal_q: np.ndarray
    nominal_base_height: float
    total_mass: float
    foot_radius: float
    hip_offsets: np.ndarray
    leg_lengths: tuple[float, float]
    mu: float = 0.6
    nominal_com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    nominal_com_height: float | None = None
    nominal_inertia: np.ndarray | None = None
    base_mass: float | None = None
    flexion_offsets: np.ndarray | None = None

    @property
    def nq_joints(self) -> int:
        """Number of actuated joints (6)."""
        return len(self.joint_names)
