"""``placo_dynamics``: the same tasks as ``tsc_qp`` on placo's ``DynamicsSolver``.

Inputs, outputs, gains and weights are those of :mod:`flatslip.plugins.wbc.tsc_qp` (the same
:class:`~flatslip.plugins.wbc.tsc_qp.WBCSettings` defaults), so a run can swap one controller
for the other and compare them. How each piece maps onto placo:

* **Tasks.** CoM task (weight ``w_com``), base orientation task (``w_orientation``) and, for
  swing feet, a position task on the foot-sphere centre whose target is the reference lowest
  point plus r ẑ (``w_swing``). placo computes the same PD laws as ``tsc_qp``
  (ẍ^cmd = ẍ^ff + K_P (x^ref − x) + K_D (ẋ^ref − ẋ), the stabilising sign; orientation error
  log(R^ref Rᵀ) in the world frame); its soft tasks cost w ‖J q̈ + J̇ q̇ − ẍ^cmd‖².
* **Contacts.** ``add_unilateral_point_contact`` (placo's ``add_point_contact`` is bilateral and
  can pull) with ``mu = 0.6`` (placo's default is 1.0) and its 4-face pyramid. The contact
  point is the sphere's ground point: an extra frame ``<foot>_contact`` is added to the URDF
  handed to placo, and its placement is moved every tick to foot_radius straight below the
  centre (in the world). placo constrains that material point's acceleration; its ω×(ω×d)
  term is cancelled through the task's feed-forward so the constraint is the same rolling
  no-slip condition as in ``tsc_qp`` (see :mod:`flatslip.core.numerics.robot_dynamics`).
* **Limits.** ``enable_torque_limits(True)`` (off by default in placo) with the model's limits;
  ``enable_joint_limits(True)`` with ``set_qdd_safe(joint, joint_limit_deceleration)`` and
  ``dt = control_dt``, the joint-limit rule ``tsc_qp`` copies. If that makes the QP infeasible,
  the tick is solved again without joint limits and ``status`` says so.
* **Differences from tsc_qp** (documented, not hidden): placo has no normal-force upper bound
  (``fz_max`` is not enforced here), no regularisation toward the MPC forces (``w_force`` is
  unused) and regularises torques instead, with ``torque_cost`` (default 1e-6 instead of
  placo's 1e-3, so the tasks dominate as in ``tsc_qp``). Its internal solver (qpmad) cannot be
  swapped.
* **Conventions.** placo state is pinocchio's: quaternion (x, y, z, w) in ``q[3:7]``, base
  twist in the local frame; conversions happen here, at the boundary.
* **Failure.** On a failed solve the output holds the previous tick's torques, ``ok=False``.

One ``DynamicsSolver`` per stance configuration (none, left, right, both) is built up front,
all on the same ``RobotWrapper``, so a contact switch only selects another solver.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import fields

import numpy as np

from flatslip.core.errors import FlatslipError, InvalidInputError, UnknownOptionError, did_you_mean
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import WholeBodyController
from flatslip.core.registry import check_option_values
from flatslip.core.robot import RobotModel
from flatslip.core.types import RobotState, WBCCommand, WBCOutput
from flatslip.plugins.wbc.tsc_qp import WBCSettings, check_command, check_state


def urdf_with_contact_frames(robot: RobotModel) -> str:
    """The robot's URDF text with a massless link ``<foot>_contact`` fixed to each foot link."""
    tree = ET.parse(str(robot.urdf_path))
    root = tree.getroot()
    links = {link.get("name") for link in root.findall("link")}
    for foot in robot.foot_links:
        if foot not in links:
            raise InvalidInputError(f"placo_dynamics: foot link {foot!r} not in {robot.urdf_path}; links: {sorted(links)}")
        ET.SubElement(root, "link", name=f"{foot}_contact")
        joint = ET.SubElement(root, "joint", name=f"{foot}_contact_fixed", type="fixed")
        ET.SubElement(joint, "parent", link=foot)
        ET.SubElement(joint, "child", link=f"{foot}_contact")
        ET.SubElement(joint, "origin", xyz=f"0 0 {-robot.foot_radius}", rpy="0 0 0")
    return ET.tostring(root, encoding="unicode")


class _StanceSolver:
    """One placo DynamicsSolver with the tasks of one stance configuration."""

    def __init__(self, placo, robot_wrapper, model: RobotModel, stance, settings: WBCSettings,
                 torque_cost: float, fixed_base: bool):
        s = settings
        solver = placo.DynamicsSolver(robot_wrapper)
        solver.dt = s.control_dt
        solver.torque_cost = torque_cost
        solver.mask_fbase(fixed_base)
        solver.enable_torque_limits(True)
        for name, limit in zip(model.joint_names, model.torque_limits):
            solver.set_torque_limit(name, float(limit))
        solver.enable_joint_limits(s.joint_limits)
        for name in model.joint_names:
            solver.set_qdd_safe(name, s.joint_limit_deceleration)
        self.solver = solver
        self.com = solver.add_com_task(np.zeros(3))
        self.com.configure("com", "soft", s.w_com)
        self.com.kp, self.com.kd = s.com_kp, s.com_kd
        self.orientation = solver.add_orientation_task(model.base_link, np.eye(3))
        self.orientation.configure("base_orientation", "soft", s.w_orientation)
        self.orientation.kp, self.orientation.kd = s.orientation_kp, s.orientation_kd
        self.swing = {}
        self.contacts = {}
        for i, foot in enumerate(model.foot_links):
            if stance[i]:
                task = solver.add_position_task(f"{foot}_contact", np.zeros(3))
                task.configure(f"{foot}_contact", "hard", 1.0)
                task.kp, task.kd = 0.0, 0.0
                contact = solver.add_unilateral_point_contact(task)
                contact.mu = s.mu
                contact.weight_forces = 0.0
                self.contacts[i] = (task, contact)
            else:
                task = solver.add_position_task(foot, np.zeros(3))
                task.configure(f"{foot}_swing", "soft", s.w_swing)
                task.kp, task.kd = s.swing_kp, s.swing_kd
                self.swing[i] = task


class PlacoDynamicsWBC(WholeBodyController):
    """The reference tasks on placo's DynamicsSolver.

    Args:
        robot: The robot model (placo loads its URDF, plus one contact frame per foot).
        torque_cost: placo's torque regularisation weight (1/(N·m)²).
        fixed_base: Treat the base as welded to the world (``Backend.hold_base(True)`` test
            stands): placo's ``mask_fbase``.
        **gains: Any field of :class:`~flatslip.plugins.wbc.tsc_qp.WBCSettings`.
    """

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot: RobotModel, torque_cost: float = 1e-6, fixed_base: bool = False, **gains):
        if robot is None:
            raise InvalidInputError("placo_dynamics needs the robot model: factory(robot, **options)")
        valid = ["torque_cost", "fixed_base", *(f.name for f in fields(WBCSettings))]
        unknown = sorted(set(gains) - set(valid))
        if unknown:
            raise UnknownOptionError(
                f"wbc 'placo_dynamics' has no option {unknown[0]!r}{did_you_mean(unknown[0], valid)}; "
                f"accepted options: {', '.join(valid)}"
            )
        defaults = {"fixed_base": False, "torque_cost": 0.0, **{f.name: f.default for f in fields(WBCSettings)}}
        check_option_values("wbc 'placo_dynamics'", {"fixed_base": fixed_base, "torque_cost": torque_cost, **gains},
                            defaults)
        if not (math.isfinite(torque_cost) and torque_cost >= 0):
            raise InvalidInputError(f"placo_dynamics: torque_cost must be finite and >= 0, got {torque_cost!r}")
        import pinocchio as pin
        import placo

        self._pin = pin
        self.robot = robot
        self.settings = WBCSettings(**gains)
        self.fixed_base = bool(fixed_base)
        try:
            self.rw = placo.RobotWrapper(str(robot.urdf_path), placo.Flags.ignore_collisions,
                                         urdf_with_contact_frames(robot))
        except RuntimeError as exc:
            raise FlatslipError(f"placo_dynamics: placo cannot load {robot.urdf_path}: {exc}") from exc
        model = self.rw.model
        names = list(model.names)
        self._q_index = np.array([model.joints[model.getJointId(j)].idx_q for j in robot.joint_names])
        self._v_index = np.array([model.joints[model.getJointId(j)].idx_v for j in robot.joint_names])
        self._foot_names = list(robot.foot_links)
        self._contact_names = [f"{f}_contact" for f in robot.foot_links]
        self._foot_frames = [model.getFrameId(f) for f in robot.foot_links]
        self._contact_frames = [model.getFrameId(f"{f}_contact") for f in robot.foot_links]
        if len(names) != 2 + len(robot.joint_names):
            raise InvalidInputError(f"placo_dynamics: {robot.urdf_path} joints {names[2:]} do not match "
                                    f"{robot.joint_names}")
        # Placement of the foot frame in its parent joint: the contact frame is that placement
        # followed by a foot-local offset chosen each tick.
        self._foot_in_joint = [model.frames[f].placement.copy() for f in self._foot_frames]
        self._d = np.array([0.0, 0.0, -robot.foot_radius])
        self._rz = np.array([0.0, 0.0, robot.foot_radius])
        self._zero3 = np.zeros(3)
        self._solvers = {
            (a, b): _StanceSolver(placo, self.rw, robot, (a, b), self.settings, torque_cost, self.fixed_base)
            for a in (False, True)
            for b in (False, True)
        }
        self._q = np.zeros(model.nq)
        self._v = np.zeros(model.nv)
        self._tau_prev = np.zeros(len(robot.joint_names))
        self.last_success = True

    def _set_state(self, state: RobotState) -> np.ndarray:
        q, v = self._q, self._v
        quat = state.base_quat
        q[0:3] = state.base_pos
        q[3:6] = quat[1:4]
        q[6] = quat[0]
        q[3:7] /= math.sqrt(float(quat @ quat))
        R = self._pin.Quaternion(q[3:7]).toRotationMatrix()
        np.matmul(state.base_lin_vel, R, out=v[0:3])
        np.matmul(state.base_ang_vel, R, out=v[3:6])
        q[self._q_index] = state.q
        v[self._v_index] = state.qd
        rw_state = self.rw.state
        rw_state.q = q
        rw_state.qd = v
        return R

    def compute(self, state: RobotState, command: WBCCommand) -> WBCOutput:
        check_command(command, "placo_dynamics")
        if not isinstance(state, RobotState):
            check_state(state, "placo_dynamics")
        pin = self._pin
        rw = self.rw
        R = self._set_state(state)
        rw.update_kinematics()
        stance = (bool(command.stance[0]), bool(command.stance[1]))
        st = self._solvers[stance]
        model = rw.model
        if st.contacts:
            qd = rw.state.qd
            r = self.robot.foot_radius
            for i, (task, _) in st.contacts.items():
                # Move the contact frame to the sphere's lowest point (world-vertical offset).
                # No second kinematics pass is needed: pinocchio's getFrameJacobian (behind
                # placo's frame tasks) recomputes the frame's placement from its parent joint.
                T_foot = rw.get_T_world_frame(self._foot_names[i])
                placement = self._foot_in_joint[i].copy()
                placement.translation = placement.translation + placement.rotation @ (T_foot[:3, :3].T @ self._d)
                model.frames[self._contact_frames[i]].placement = placement
                omega = rw.frame_jacobian(self._foot_names[i], "world")[3:6] @ qd
                # placo constrains the material point, whose acceleration while rolling without
                # slip is ω×(ω×d) = ω (ω·d) − d |ω|² (with d = −r ẑ).
                task.target_world = T_foot[:3, 3] + self._d
                task.dtarget_world = self._zero3
                task.ddtarget_world = omega * (-r * omega[2]) - self._d * float(omega @ omega)
        st.com.target_world = command.com_pos
        st.com.dtarget_world = command.com_vel
        st.com.ddtarget_world = command.com_acc
        qr = command.base_quat
        st.orientation.R_world_frame = pin.Quaternion(qr[0], qr[1], qr[2], qr[3]).normalized().toRotationMatrix()
        st.orientation.omega_world = command.base_ang_vel
        st.orientation.domega_world = command.base_ang_acc
        for i, task in st.swing.items():
            task.target_world = command.foot_pos[i] + self._rz
            task.dtarget_world = command.foot_vel[i]
            task.ddtarget_world = command.foot_acc[i]

        result = st.solver.solve(False)
        relaxed = False
        if not result.success and self.settings.joint_limits:
            st.solver.enable_joint_limits(False)
            result = st.solver.solve(False)
            st.solver.enable_joint_limits(True)
            relaxed = result.success
        self.last_success = bool(result.success)
        tau_full = np.asarray(result.tau) if result.success else None
        if tau_full is None or not np.all(np.isfinite(tau_full)) or not np.all(np.isfinite(result.qdd)):
            if not (np.all(np.isfinite(command.com_pos)) and np.all(np.isfinite(command.foot_pos))):
                check_command(command, "placo_dynamics", full=True)
            return WBCOutput(tau=self._tau_prev.copy(), base_lin_acc=np.zeros(3), base_ang_acc=np.zeros(3),
                             qdd=np.zeros(len(self._tau_prev)), forces=np.zeros((2, 3)), ok=False,
                             status="placo DynamicsSolver failed (QPError); holding the previous tick's torques")
        tau = np.clip(tau_full[self._v_index], -self.robot.torque_limits, self.robot.torque_limits)
        self._tau_prev = tau
        a = np.asarray(result.qdd)
        v = self._v
        lin = R @ (a[0:3] + pin.skew(v[3:6]) @ v[0:3])
        ang = R @ a[3:6]
        forces = np.zeros((2, 3))
        for i, (_, contact) in st.contacts.items():
            forces[i] = contact.wrench
        return WBCOutput(tau=tau, base_lin_acc=lin, base_ang_acc=ang, qdd=a[self._v_index], forces=forces,
                         ok=True, status="optimal (joint limits relaxed)" if relaxed else "optimal")


def factory(robot: RobotModel, **options) -> PlacoDynamicsWBC:
    """Whole-body control on placo's DynamicsSolver (options: WBCSettings fields, torque_cost)."""
    return PlacoDynamicsWBC(robot, **options)


@hookimpl
def flatslip_register_components(register):
    register("wbc", "placo_dynamics", factory,
             description="The reference tasks on placo's DynamicsSolver (unilateral point contacts, mu 0.6)")
