"""``tsc_qp``: the paper's task-space whole-body controller (section III, eqs. 11-19).

One quadratic program per tick over x = [q̈ (12), F (3 per stance foot)], with q̈ in
pinocchio's convention (local base twist derivative, then joints in canonical order; see
:mod:`flatslip.core.numerics.robot_dynamics`) and F the world-frame ground forces::

    min  Σ_tasks w_t ‖J_t q̈ + J̇_t q̇ − ẍ_t^cmd‖²  +  w_F ‖F − F_mpc‖²  +  w_q̈ ‖q̈_joints‖² + w_b ‖q̈_base‖²
    s.t. H_b q̈ + C_b = J_c,bᵀ F                        floating-base rows of (15)/(18b)
         J_c q̈ + J̇_c q̇ = 0                            stance feet, (16)/(18d), rolling contact
         |F_x|, |F_y| ≤ μ F_z,  0 ≤ F_z ≤ F_z,max       friction pyramid (17)/(18c), μ = 0.6
         −τ̄ ≤ H_j q̈ + C_j − J_c,jᵀ F ≤ τ̄               torque limits (18e) on the torques of (19)
         q̈_min ≤ q̈_joints ≤ q̈_max                       joint position limits (see below)

Design choices (where the paper is silent or needs care):

* **Dynamics elimination.** The torques are not decision variables: the six floating-base
  rows of (15) are the only dynamics equality, and the torques come from the six joint rows,
  τ = H_j q̈ + C_j − J_c,jᵀ F (eq. 19 with S = [0 I]); the torque limits are two-sided rows on
  that expression. This keeps the QP at 12 + 3 n_c variables instead of 18 + 3 n_c.
* **Sign of the feedback.** Eqs. (13)/(14) are printed as ẍ^cmd = ẍ^ff + K_P (p − p^ref) +
  K_D (ṗ − ṗ^ref). With positive gains that pushes the error away; the stabilising law used
  here is ẍ^cmd = ẍ^ff + K_P (p^ref − p) + K_D (ṗ^ref − ṗ) (tested in tests/test_wbc.py).
* **Base orientation task (3D).** The paper's Q_1 is 6×6: CoM and orientation. The task is
  ω̇^cmd = ω̇^ff + K_P,R log(R^ref Rᵀ) + K_D,R (ω^ref − ω) in the world frame, with weight
  ``w_orientation`` (default 1, like the CoM, as Q_1 = I in Table II).
* **Swing feet.** Only feet that are not in stance get the swing task (14), weight
  ``w_swing`` (Table II: Q_2 = 10⁶). The tracked point is the lowest point of the foot sphere
  (centre − r ẑ), so foot references live in the same frame as footholds.
* **Point foot = rolling sphere.** The stance constraint and the force's point of application
  are the sphere's ground contact point, foot_radius below its centre; the constraint is the
  rolling no-slip condition (see :mod:`flatslip.core.numerics.robot_dynamics`).
* **Strict convexity.** Small regularisation toward the MPC forces (``w_force``) and on the
  accelerations (``w_joint_acc`` on joints, ``w_base_acc`` on the base) makes the Hessian
  positive definite in every contact configuration, including flight.
* **Joint position limits.** A cheap bound on each joint acceleration so that after one control
  period the joint velocity toward a stop does not exceed √(2 q̈_safe · distance), i.e. the
  joint can still brake at ``joint_limit_deceleration`` before its limit; past the limit the
  joint must accelerate back at q̈_safe. This is placo's joint-limit rule, so the two plugins
  behave alike. q̈_safe defaults to 1000 rad/s²: a swing knee folds at 15-20 rad/s after
  lift-off, and with 100 rad/s² the rule demanded braking 2 rad before the stop; the braking
  torque on the light shank then had to be reacted by the stance leg, which the QP did with a
  400 N ground force and saturated stance torques (the robot fell at 1 m/s). 1000 rad/s² stops
  a 20 rad/s joint within 0.2 rad, which the 33.5 N·m actuators can do on every link
  (tests/test_closed_loop.py runs 1.0 m/s). If these bounds make the QP infeasible (they can conflict with the torque
  limits after a hard impact), the QP is solved again without them and ``status`` says so.
* **Failure.** If the QP still fails, the output holds the previous tick's torques (zeros on
  the first tick), zero accelerations and forces, ``ok=False`` and the solver status; never NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from flatslip.core.errors import InvalidInputError, UnknownOptionError, check_shape, did_you_mean
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import WholeBodyController
from flatslip.core.numerics.jit import compiled, timed_import
from flatslip.core.numerics.qp import DENSE_QP_SOLVE, DenseQP, available_solvers, daqp_quadprog, daqp_status
from flatslip.core.numerics.robot_dynamics import RobotDynamics, as_slice
from flatslip.core.registry import check_option_values
from flatslip.core.robot import RobotModel
from flatslip.core.types import RobotState, WBCCommand, WBCOutput, replaced


@dataclass(frozen=True)
class WBCSettings:
    """Gains, weights and limits shared by both reference whole-body controllers.

    Gains are per axis (the same on x, y, z); weights are dimensionless multipliers of squared
    accelerations (m²/s⁴ or rad²/s⁴), except ``w_force`` which multiplies N².

    Attributes:
        com_kp: CoM position gain K_P,CoM, 1/s².
        com_kd: CoM velocity gain K_D,CoM, 1/s.
        orientation_kp: Base orientation gain, 1/s².
        orientation_kd: Base angular-velocity gain, 1/s.
        swing_kp: Swing-foot position gain K_P,C, 1/s².
        swing_kd: Swing-foot velocity gain K_D,C, 1/s.
        w_com: Weight of the CoM task (Table II Q_1 = 1).
        w_orientation: Weight of the base orientation task (Q_1 = 1).
        w_swing: Weight of each swing-foot task (Table II Q_2 = 10⁶).
        w_force: Weight pulling stance forces toward the MPC's, 1/N² (tsc_qp only; placo
            has no force-reference regularisation, see :mod:`.placo_dynamics`).
        w_joint_acc: Joint-acceleration damping weight (strict convexity).
        w_base_acc: Base-acceleration damping weight (strict convexity).
        mu: Friction coefficient of the pyramid.
        fz_max: Upper bound on each stance foot's normal force, N.
        joint_limits: Respect joint position limits (see the module docstring).
        joint_limit_deceleration: Braking acceleration q̈_safe toward a joint stop, rad/s².
        control_dt: Control period in s (the joint-limit rule looks one period ahead).
    """

    com_kp: float = 100.0
    com_kd: float = 20.0
    orientation_kp: float = 100.0
    orientation_kd: float = 20.0
    swing_kp: float = 900.0
    swing_kd: float = 60.0
    w_com: float = 1.0
    w_orientation: float = 1.0
    w_swing: float = 1e6
    w_force: float = 1e-4
    w_joint_acc: float = 1e-5
    w_base_acc: float = 1e-7
    mu: float = 0.6
    fz_max: float = 400.0
    joint_limits: bool = True
    joint_limit_deceleration: float = 1000.0
    control_dt: float = 0.002

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("float", float) and (not math.isfinite(value) or value < 0):
                raise InvalidInputError(f"WBCSettings: {f.name} must be finite and >= 0, got {value!r}")
        if self.mu <= 0 or self.fz_max <= 0 or self.control_dt <= 0 or self.joint_limit_deceleration <= 0:
            raise InvalidInputError(
                "WBCSettings: mu, fz_max, control_dt and joint_limit_deceleration must be > 0, got "
                f"mu={self.mu}, fz_max={self.fz_max}, control_dt={self.control_dt}, "
                f"joint_limit_deceleration={self.joint_limit_deceleration}"
            )


_COMMAND_SHAPES = (("com_pos", (3,)), ("com_vel", (3,)), ("com_acc", (3,)), ("base_quat", (4,)),
                   ("base_ang_vel", (3,)), ("base_ang_acc", (3,)), ("foot_pos", (2, 3)),
                   ("foot_vel", (2, 3)), ("foot_acc", (2, 3)), ("forces", (2, 3)))


_COMMAND_SHAPE_TUPLE = tuple(shape for _, shape in _COMMAND_SHAPES)
_NDARRAY = {np.ndarray}


def check_command(command: WBCCommand, owner: str, full: bool = False) -> None:
    """Raise :class:`InvalidInputError` naming the first malformed field of ``command``.

    The fast path (``full=False``, run every tick) checks types and shapes only; callers run
    the full check (values finite) when an assembled quantity turns out non-finite, so a NaN
    reference is reported by name at no cost in the normal case.
    """
    if not isinstance(command, WBCCommand):
        raise InvalidInputError(f"{owner}: command must be a WBCCommand, got {type(command).__name__}")
    if not full:
        # Every tick: all ten fields ndarrays of their shapes, tested at once.
        values = (command.com_pos, command.com_vel, command.com_acc, command.base_quat, command.base_ang_vel,
                  command.base_ang_acc, command.foot_pos, command.foot_vel, command.foot_acc, command.forces)
        try:
            if (tuple([v.shape for v in values]) == _COMMAND_SHAPE_TUPLE and {type(v) for v in values} == _NDARRAY
                    and command.stance.shape == (2,)):
                return
        except AttributeError:
            pass  # not arrays: the checks below say which
    if np.shape(command.stance) != (2,):
        raise InvalidInputError(
            f"{owner}: command.stance must have shape (2,) (left, right), got {np.shape(command.stance)}")
    for name, shape in _COMMAND_SHAPES:
        value = getattr(command, name)
        if full or not isinstance(value, np.ndarray) or value.shape != shape:
            check_shape(f"command.{name}", value, shape, owner)


def check_state(state: RobotState, owner: str) -> None:
    """Raise :class:`InvalidInputError` when ``state`` is not a finite :class:`RobotState`."""
    if not isinstance(state, RobotState):
        raise InvalidInputError(f"{owner}: state must be a RobotState, got {type(state).__name__}")
    for name, shape in (("base_pos", (3,)), ("base_quat", (4,)), ("base_lin_vel", (3,)),
                        ("base_ang_vel", (3,)), ("q", (6,)), ("qd", (6,))):
        check_shape(f"state.{name}", getattr(state, name), shape, owner)


def _f64(a) -> np.ndarray:
    """``a`` as a writable float64 array for the compiled kernels (their signatures take writable
    arrays, one compilation each): no copy when it already is one."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.writeable:
        return a
    return np.array(a, dtype=np.float64)


def joint_acceleration_bounds(q, qd, lower, upper, deceleration: float, dt: float):
    """Joint-acceleration bounds (6,), (6,) that keep each joint able to stop before its limit.

    After one period dt the velocity toward a stop must not exceed √(2 q̈_safe · distance);
    beyond a stop the joint must come back at q̈_safe (placo's rule, shared by both plugins).
    """
    up = np.sqrt(2.0 * deceleration * np.maximum(upper - q, 0.0))
    down = np.sqrt(2.0 * deceleration * np.maximum(q - lower, 0.0))
    qdd_max = np.where(q > upper, -deceleration, (up - qd) / dt)
    qdd_min = np.where(q < lower, deceleration, (-down - qd) / dt)
    return qdd_min, qdd_max



def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (the SO(3) logarithm)."""
    import pinocchio as pin

    return pin.log3(np.ascontiguousarray(R))


# -- compiled assembly ------------------------------------------------------------------------
# One compiled call assembles the whole QP (tasks, cost, dynamics, contact, torque and joint-limit
# rows) into the DenseQP's own buffers, and one solves it with daqp's C entry point (the retry
# without the joint limits included) and turns the solution into the output: the Python left
# per tick is the pinocchio calls (the orientation log is compiled too). Products
# (TᵀT, Tᵀe, M a, J_cᵀ F, R v) are sums in index order (no fastmath, so no FMA); numpy's BLAS
# sums in its own order, so the QP and the torques may differ from the numpy formulation in
# the last bit (tests/test_fast_paths_wbc.py compares them). That buys most of the speed-up: each
# numpy product costs about a microsecond of call overhead for a few hundred flops.
_A1, _A2, _I1 = "float64[:]", "float64[:, :]", "int64[:]"
_new = object.__new__

#: Entries of TaskSpaceQP._consts (the constants of the compiled calls).
_C_GAINS, _C_ROFF, _C_TAU, _C_QLO, _C_QUP, _C_DAMP = 0, 9, 12, 18, 24, 30
_C_SCALARS = 42  # w_force, joint_limit_deceleration, control_dt
#: Entries of _Layout.ints: nc, n_swing, feet (2), swing (2), fixed_base, joint_limits, then
#: the joints' columns (v entries), then their q entries.
_I_FLAGS, _I_JOINTS = 6, 8

#: _solve_output's modes: daqp (and its retry) then the output, or the output only (from a given x).
_MODE_SOLVE, _MODE_OUTPUT = 0, 1


def _inline(fn):
    """``numba.njit(inline="always")``: compiled only inside the one kernel that calls it
    (:func:`_solve_output`), not on its own: a kernel that calls another compiled function
    generates the callee's machine code again, which for the assembly doubled its share of the
    first import (2.4 s alone, 5 s with a kernel around it); the assembly stays a kernel of its own."""
    import numba

    return numba.njit(inline="always")(fn)


with timed_import(__name__):

    @compiled(f"void(float64, float64, float64, float64, {_A1})")
    def quaternion_matrix_into(w, x, y, z, out):  # pragma: no cover - compiled
        """``pinocchio.Quaternion(w, x, y, z).normalized().toRotationMatrix()`` row-major into
        ``out[0:9]`` (world <- body): Eigen's arithmetic in Eigen's order (its vectorised squared
        norm pairs (x, z) and (y, w); a zero or NaN norm leaves the coefficients as they are), bit
        for bit (tests/test_fast_paths.py), inside the compiled QP assembly."""
        n2 = (x * x + z * z) + (y * y + w * w)
        if n2 > 0.0:
            nq = math.sqrt(n2)
            x, y, z, w = x / nq, y / nq, z / nq, w / nq
        tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
        twx, twy, twz = tx * w, ty * w, tz * w
        txx, txy, txz = tx * x, ty * x, tz * x
        tyy, tyz, tzz = ty * y, tz * y, tz * z
        out[0], out[1], out[2] = 1.0 - (tyy + tzz), txy - twz, txz + twy
        out[3], out[4], out[5] = txy + twz, 1.0 - (txx + tzz), tyz - twx
        out[6], out[7], out[8] = txz - twy, tyz + twx, 1.0 - (txx + tyy)

    @compiled(f"void({_A1}, {_A1}, int64)")
    def _rotation_log(R, out, o):  # pragma: no cover - compiled
        """The SO(3) logarithm: rotation vector θ a of the rotation matrix R (9,) (row-major),
        θ in [0, π], into ``out[o : o + 3]``.

        What :func:`rotation_log` (pinocchio's log3) returns, to rounding (tests/test_fast_paths_wbc.py),
        inside the compiled assembly, where pinocchio cannot be called. θ = atan2(sin θ, cos θ)
        with sin θ a = vee(R − Rᵀ)/2 and cos θ = (tr R − 1)/2, accurate at every angle; the axis
        comes from vee(R − Rᵀ) while cos θ ≥ 0, else from the symmetric part R + Rᵀ = 2 cos θ I +
        2 (1 − cos θ) a aᵀ, whose largest diagonal entry gives a well-conditioned component
        (vee(R − Rᵀ) vanishes at π and loses its digits near it).
        """
        wx = 0.5 * (R[7] - R[5])
        wy = 0.5 * (R[2] - R[6])
        wz = 0.5 * (R[3] - R[1])
        s = math.sqrt(wx * wx + wy * wy + wz * wz)
        c = 0.5 * (R[0] + R[4] + R[8] - 1.0)
        theta = math.atan2(s, c)
        if c >= 0.0:
            k = theta / s if s > 0.0 else 1.0  # θ/sin θ -> 1 as θ -> 0
            out[o], out[o + 1], out[o + 2] = k * wx, k * wy, k * wz
            return
        one_c = 1.0 - c
        i = 0
        if R[4] > R[0]:
            i = 1
        if R[8] > R[4 * i]:
            i = 2
        ai = math.sqrt(max((R[4 * i] - c) / one_c, 0.0))
        wi = wx if i == 0 else (wy if i == 1 else wz)
        if wi < 0.0:  # the axis along sin θ a (θ ≤ π); at π exactly both signs are the same rotation
            ai = -ai
        for j in range(3):
            out[o + j] = theta * (ai if j == i else (R[3 * i + j] + R[3 * j + i]) / (2.0 * one_c * ai))

    @compiled(f"int64({_A2}, {_A1}, {_A2}, float64[::1], {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A2}, "
              f"{_A2}, {_A2}, {_A2}, {_A1}, {_I1}, float64[::1], int32[:])")
    def _assemble(M, nle, J_com, buf, quat_ref, com_pos, com_vel, com_acc, ang_vel_ref, ang_acc_ref,
                  foot_pos, foot_vel, foot_acc, forces, c, ints, flat, sense):  # pragma: no cover - compiled
        """The QP of :class:`TaskSpaceQP` at one tick, into the DenseQP's buffers ``flat`` (P, q,
        C = [A; G], upper = [ub | b | h], lower = [lb | b | h_lower]: :class:`DenseQP`) and the
        variables' ``sense`` (daqp's layout, :mod:`flatslip.core.numerics.qp`).

        Returns 0, or 1 when a command array has the wrong shape (nothing is solved; the caller's
        check says which), or 2 when a task row is not finite.
        Terms: :class:`~flatslip.core.numerics.robot_dynamics.RobotDynamics`: M, nle, J_com and
        its packed buffer ``buf`` (the state's q, v and world ω, R, com3, feet:
        :func:`~flatslip.core.numerics.robot_dynamics.buffer_slots`); constants ``c`` and indices
        ``ints``: see :data:`_C_GAINS` and :data:`_I_JOINTS`.
        """
        nv = M.shape[0]
        if (quat_ref.shape[0] != 4 or com_pos.shape[0] != 3 or com_vel.shape[0] != 3 or com_acc.shape[0] != 3
                or ang_vel_ref.shape[0] != 3 or ang_acc_ref.shape[0] != 3 or foot_pos.shape[0] != 2
                or foot_pos.shape[1] != 3 or foot_vel.shape[0] != 2 or foot_vel.shape[1] != 3
                or foot_acc.shape[0] != 2 or foot_acc.shape[1] != 3 or forces.shape[0] != 2 or forces.shape[1] != 3):
            return 1
        nj = nv - 6
        # Offsets in buf (buffer_slots): v, world ω, R, com3, feet (rows of rl). Flat indices: they
        # compile much faster than views.
        ov, ow = nv + 1, 2 * nv + 1
        oR = ow + 3
        ocm = oR + 9
        of = ocm + 9
        rl = 18 + 9 * nv
        # The state's joint positions and velocities, canonical order (copies that to_pinocchio made).
        qj, qdj = np.empty(nj), np.empty(nj)
        for k in range(nj):
            qj[k] = buf[ints[_I_JOINTS + nj + k]]
            qdj[k] = buf[ov + ints[_I_JOINTS + k]]
        nc, ns = ints[0], ints[1]
        fixed_base, joint_limits = ints[_I_FLAGS] != 0, ints[_I_FLAGS + 1] != 0
        nf = 3 * nc
        n = nv + nf
        n_eq = 6 + nf
        m_rows = n_eq + 4 * nc + nj
        m = 6 + 3 * ns  # task rows
        # flat = [P (n, n) | q (n) | C (m_rows, n) | upper (n + m_rows) | lower (n + m_rows)]
        oq = n * n
        oC = oq + n
        oU = oC + m_rows * n
        oL = oU + n + m_rows
        jc0 = 18 + 6 * nv  # the contact Jacobian's entries in a row of feet
        # Work: R_ref Rᵀ (9) | its log (3) | T (m, nv) √w-scaled task Jacobians | e (m) √w-scaled
        # (drift − commanded acceleration). Flat indices throughout: they compile much faster.
        work = np.empty(12 + m * nv + m)
        oT = 12
        oe = oT + m * nv
        # R_ref from the quaternion, normalised, then R_ref Rᵀ and its logarithm: the orientation error.
        quaternion_matrix_into(quat_ref[0], quat_ref[1], quat_ref[2], quat_ref[3], work)
        for i in range(3):
            r0, r1, r2 = work[3 * i], work[3 * i + 1], work[3 * i + 2]
            for j in range(3):
                rj = oR + 3 * j  # row j of R; work[oT:] is scratch here (T is filled below)
                work[oT + 3 * i + j] = r0 * buf[rj] + r1 * buf[rj + 1] + r2 * buf[rj + 2]
        for k in range(9):
            work[k] = work[oT + k]
        _rotation_log(work, work, 9)
        # Tasks: CoM (13), stabilising sign (module docstring); base orientation in the world
        # frame (R ω̇_local, drift-free); swing feet (14) on the sphere's lowest point.
        w, kp, kd = c[0], c[1], c[2]
        for a in range(3):
            cmd = com_acc[a] + kp * (com_pos[a] - buf[ocm + a]) + kd * (com_vel[a] - buf[ocm + 3 + a])
            for j in range(nv):
                work[oT + a * nv + j] = w * J_com[a, j]
            work[oe + a] = w * (buf[ocm + 6 + a] - cmd)
        w, kp, kd = c[3], c[4], c[5]
        for a in range(3):
            cmd = ang_acc_ref[a] + kp * work[9 + a] + kd * (ang_vel_ref[a] - buf[ow + a])
            r = 3 + a
            for j in range(nv):
                work[oT + r * nv + j] = 0.0
            for j in range(3):
                work[oT + r * nv + 3 + j] = w * buf[oR + 3 * a + j]
            work[oe + r] = -w * cmd
        w, kp, kd = c[6], c[7], c[8]
        for k in range(ns):
            i = ints[4 + k]
            ro = of + i * rl  # this foot's row
            for a in range(3):
                point = buf[ro + a] + c[_C_ROFF + a]
                cmd = foot_acc[i, a] + kp * (foot_pos[i, a] - point) + kd * (foot_vel[i, a] - buf[ro + 3 + a])
                r = 6 + 3 * k + a
                for j in range(nv):
                    work[oT + r * nv + j] = w * buf[ro + 18 + a * nv + j]
                work[oe + r] = w * (buf[ro + 12 + a] - cmd)
        for k in range(oT, oe + m):
            if not math.isfinite(work[k]):
                return 2
        # Cost on the accelerations: TᵀT (upper triangle, mirrored: exactly symmetric) plus the
        # damping diagonal, and Tᵀe; the force block of P (w_force I) is constant.
        for i in range(nv):
            for j in range(i, nv):
                acc = 0.0
                for r in range(m):
                    acc += work[oT + r * nv + i] * work[oT + r * nv + j]
                flat[i * n + j] = acc
                flat[j * n + i] = acc
            flat[i * n + i] += c[_C_DAMP + i]
            acc = 0.0
            for r in range(m):
                acc += work[oT + r * nv + i] * work[oe + r]
            flat[oq + i] = acc
        # Floating-base rows of (15): M_b a - J_c,bᵀ F = -nle_b (or a_base = 0 on a fixed base).
        for r in range(6):
            for j in range(nv):
                flat[oC + r * n + j] = (1.0 if r == j else 0.0) if fixed_base else M[r, j]
            b = 0.0 if fixed_base else -nle[r]
            flat[oU + n + r] = b
            flat[oL + n + r] = b
        # Torque rows (18e): -τ̄ - nle_j <= M_j a - J_c,jᵀ F <= τ̄ - nle_j.
        tr = n_eq + 4 * nc
        for r in range(nj):
            jr = ints[_I_JOINTS + r]
            for j in range(nv):
                flat[oC + (tr + r) * n + j] = M[jr, j]
            flat[oU + n + tr + r] = c[_C_TAU + r] - nle[jr]
            flat[oL + n + tr + r] = -c[_C_TAU + r] - nle[jr]
        # Stance feet: rolling contact (16) J_c a = -drift_c, and the force columns.
        w_force = c[_C_SCALARS]
        for k in range(nc):
            ro = of + ints[2 + k] * rl
            for a in range(3):
                cc = 3 * k + a
                for r in range(6):
                    flat[oC + r * n + nv + cc] = 0.0 if fixed_base else -buf[ro + jc0 + a * nv + r]
                for j in range(nv):
                    flat[oC + (6 + cc) * n + j] = buf[ro + jc0 + a * nv + j]
                flat[oU + n + 6 + cc] = -buf[ro + 9 + a]
                flat[oL + n + 6 + cc] = -buf[ro + 9 + a]
                for r in range(nj):
                    flat[oC + (tr + r) * n + nv + cc] = -buf[ro + jc0 + a * nv + ints[_I_JOINTS + r]]
                flat[oq + nv + cc] = forces[ints[2 + k], a] * -w_force
        # Joint position limits as acceleration bounds (joint_acceleration_bounds).
        if joint_limits:
            dec, dt = c[_C_SCALARS + 1], c[_C_SCALARS + 2]
            for k in range(nj):
                up = math.sqrt(2.0 * dec * max(c[_C_QUP + k] - qj[k], 0.0))
                down = math.sqrt(2.0 * dec * max(qj[k] - c[_C_QLO + k], 0.0))
                col = ints[_I_JOINTS + k]
                flat[oU + col] = -dec if qj[k] > c[_C_QUP + k] else (up - qdj[k]) / dt
                flat[oL + col] = dec if qj[k] < c[_C_QLO + k] else (-down - qdj[k]) / dt
        # daqp flags a variable with lb == ub as an equality (DenseQP._solve_daqp does it too).
        for i in range(n):
            sense[i] = 5 if flat[oL + i] == flat[oU + i] else 0
        return 0

    @_inline
    def _output_into(x, M, nle, buf, ints, c, out):  # pragma: no cover - compiled
        """Torques (19) τ = (M a + nle - J_cᵀ F)_joints clipped to ±τ̄, and the accelerations in
        flatslip's conventions (RobotDynamics.acc_to_world), from the solution ``x`` = [a, F],
        into ``out`` (24,) = [τ (6) | base_lin_acc (3) | base_ang_acc (3) | qdd (6) | forces (2, 3)]
        (``buf``: RobotDynamics.buf, whose v, R and feet this reads)."""
        nv = M.shape[0]
        nj = nv - 6
        ov, oR = nv + 1, 2 * nv + 4  # v and R in buf (buffer_slots)
        of = oR + 18
        rl = 18 + 9 * nv
        nc = ints[0]
        jc0 = 18 + 6 * nv
        for r in range(nj):
            jr = ints[_I_JOINTS + r]
            acc = 0.0
            for j in range(nv):
                acc += M[jr, j] * x[j]
            t = acc + nle[jr]
            acc = 0.0
            for k in range(nc):
                ro = of + ints[2 + k] * rl
                for a in range(3):
                    acc += buf[ro + jc0 + a * nv + jr] * x[nv + 3 * k + a]
            t = t - acc
            lim = c[_C_TAU + r]
            out[r] = min(max(t, -lim), lim)
            out[12 + r] = x[jr]
        # d/dt (R v_l) = R (a_l + ω_l × v_l) and d/dt (R ω_l) = R α_l.
        v0, v1, v2, wx, wy, wz = buf[ov], buf[ov + 1], buf[ov + 2], buf[ov + 3], buf[ov + 4], buf[ov + 5]
        l0 = x[0] + (wy * v2 - wz * v1)
        l1 = x[1] + (wz * v0 - wx * v2)
        l2 = x[2] + (wx * v1 - wy * v0)
        for i in range(3):
            out[6 + i] = buf[oR + 3 * i] * l0 + buf[oR + 3 * i + 1] * l1 + buf[oR + 3 * i + 2] * l2
            out[9 + i] = buf[oR + 3 * i] * x[3] + buf[oR + 3 * i + 1] * x[4] + buf[oR + 3 * i + 2] * x[5]
        for i in range(6):
            out[18 + i] = 0.0
        for k in range(nc):
            f = ints[2 + k]
            for a in range(3):
                out[18 + 3 * f + a] = x[nv + 3 * k + a]

    @compiled(f"int64({_A2}, {_A1}, float64[::1], {_I1}, {_A1}, float64[::1], int32[:], {_I1}, {_A1}, int32[:], "
              f"{_A1}, int64)")
    def _solve_output(M, nle, buf, ints, c, flat, sense, call, x, info, out, mode):  # pragma: no cover - compiled
        """:meth:`TaskSpaceQP.compute` after :func:`_assemble`, in one call (``mode`` =
        :data:`_MODE_SOLVE`): daqp (:func:`~flatslip.core.numerics.qp.daqp_quadprog` on the
        layout's DenseQP: ``call``, ``x``, ``info`` from
        :meth:`~flatslip.core.numerics.qp.DenseQP.kernel_buffers`), the retry without the
        joint-limit bounds (what :meth:`TaskSpaceQP._solve` does, with :meth:`DenseQP.solve`'s
        preparation of the rows), then :func:`_output_into` from ``x`` into ``out``.

        Returns daqp's exit flag when it solved (> 0; ``out`` written), 100 + the flag when it
        solved with the joint limits relaxed, or -4 when it failed (``out`` not written).
        :data:`_MODE_OUTPUT`: the output only, from a given ``x`` (for the solvers compiled code
        cannot call; ``call`` and ``info`` are not read; returns 1)."""
        flag = 1
        relaxed = False
        if mode == _MODE_SOLVE:
            nv = M.shape[0]
            nj = nv - 6
            nc = ints[0]
            n = nv + 3 * nc
            flag = daqp_quadprog(call, info)
            ok = flag > 0
            for i in range(n):
                ok = ok and math.isfinite(x[i])
            if not ok and ints[_I_FLAGS + 1] != 0:
                n_eq = 6 + 3 * nc
                m_rows = n_eq + 4 * nc + nj
                oU = n * n + n + m_rows * n
                oL = oU + n + m_rows
                for k in range(nj):
                    col = ints[_I_JOINTS + k]
                    flat[oL + col] = -math.inf
                    flat[oU + col] = math.inf
                # DenseQP.solve's _daqp_rows: b into its lower bounds, the variables' equality flags
                for r in range(n_eq):
                    flat[oL + n + r] = flat[oU + n + r]
                for i in range(n):
                    sense[i] = 5 if flat[oL + i] == flat[oU + i] else 0
                flag = daqp_quadprog(call, info)
                ok = flag > 0
                for i in range(n):
                    ok = ok and math.isfinite(x[i])
                relaxed = ok
            if not ok:
                return -4
        _output_into(x, M, nle, buf, ints, c, out)
        return 100 + flag if relaxed else flag


_RELAXED = "optimal (joint limits relaxed)"  # the output's status after the retry without the bounds


class _Layout:
    """Preallocated QP of one stance configuration (which feet are constrained)."""

    def __init__(self, stance: tuple[bool, bool], settings: WBCSettings, solver: str, nv: int, solver_settings):
        self.feet = [i for i in range(2) if stance[i]]
        self.feet_select = as_slice(np.array(self.feet, dtype=int)) if self.feet else self.feet
        self.swing = [i for i in range(2) if not stance[i]]
        nc = len(self.feet)
        self.nc = nc
        nf = 3 * nc
        n = nv + nf
        # Rows: base dynamics (6) + stance acceleration (3 nc) equalities; friction (4 nc) and
        # torque (6, two-sided) inequalities.
        self.qp = DenseQP(n, 6 + nf, 4 * nc + (nv - 6), solver=solver, **solver_settings)
        qp = self.qp
        for k in range(nc):
            col = nv + 3 * k
            rows = qp.G[4 * k : 4 * k + 4]
            rows[0, col], rows[0, col + 2] = 1.0, -settings.mu
            rows[1, col], rows[1, col + 2] = -1.0, -settings.mu
            rows[2, col + 1], rows[2, col + 2] = 1.0, -settings.mu
            rows[3, col + 1], rows[3, col + 2] = -1.0, -settings.mu
            qp.h[4 * k : 4 * k + 4] = 0.0
            qp.lb[col + 2] = 0.0
            qp.ub[col + 2] = settings.fz_max
        self.torque_rows = slice(4 * nc, 4 * nc + nv - 6)
        self.force_cols = slice(nv, n)
        idx = np.arange(nf)
        qp.P[nv + idx, nv + idx] = settings.w_force
        # The compiled calls' indices (_I_JOINTS): nc, n_swing, feet, swing, the joints' columns
        # (their v entries), their q entries.
        self.ints = np.zeros(_I_JOINTS + 2 * (nv - 6), dtype=np.int64)
        self.ints[0], self.ints[1] = nc, len(self.swing)
        self.ints[2 : 2 + nc] = self.feet
        self.ints[4 : 4 + len(self.swing)] = self.swing
        self.ints[_I_FLAGS + 1] = settings.joint_limits
        self.flat, self.sense = qp.flat, qp.daqp_buffers[5]  # what the compiled assembly fills
        #: (call, x, info) of qp.kernel_buffers() for _solve_output, False where there are none, None: not
        #: asked yet (at the first tick; a copy of this object asks again, its addresses differ).
        self.kernel = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["kernel"] = None
        return state


class TaskSpaceQP(WholeBodyController):
    """The paper's task-space QP (section III) with daqp (or any dense qpsolvers backend).

    Args:
        robot: The robot model (its URDF is loaded with pinocchio).
        solver: QP solver name (``"daqp"`` by default; see :func:`flatslip.core.numerics.qp.available_solvers`).
        solver_settings: Options passed to the solver.
        fixed_base: Treat the base as welded to the world (test stands,
            ``Backend.hold_base(True)``): the floating-base dynamics rows become q̈_base = 0
            and the weld absorbs the base wrench.
        **gains: Any field of :class:`WBCSettings` (gains, weights, limits).
    """

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot: RobotModel, solver: str = "daqp", solver_settings: dict | None = None,
                 fixed_base: bool = False, **gains):
        if robot is None:
            raise InvalidInputError("tsc_qp needs the robot model: factory(robot, **options)")
        if solver not in available_solvers():
            raise InvalidInputError(f"tsc_qp: unknown QP solver {solver!r}; available: {', '.join(available_solvers())}")
        valid = ["solver", "solver_settings", "fixed_base", *(f.name for f in fields(WBCSettings))]
        unknown = sorted(set(gains) - set(valid))
        if unknown:
            raise UnknownOptionError(
                f"wbc 'tsc_qp' has no option {unknown[0]!r}{did_you_mean(unknown[0], valid)}; "
                f"accepted options: {', '.join(valid)}"
            )
        # A gain given as text or a list would only fail deep inside the QP at the first tick.
        check_option_values("wbc 'tsc_qp'", {"fixed_base": fixed_base, **gains},
                            {"solver": "daqp", "fixed_base": False, **{f.name: f.default for f in fields(WBCSettings)}})
        self.robot = robot
        self.fixed_base = bool(fixed_base)
        self.settings = WBCSettings(**gains)
        self.dyn = RobotDynamics(robot)
        nv = self.dyn.nv
        self.nv = nv
        self._layouts = {
            (a, b): _Layout((a, b), self.settings, solver, nv, solver_settings or {})
            for a in (False, True)
            for b in (False, True)
        }
        self._tau_max = np.array(robot.torque_limits, dtype=float)  # a writable copy: the kernels take writable arrays
        self._q_lower = np.array(robot.joint_lower, dtype=float)
        self._q_upper = np.array(robot.joint_upper, dtype=float)
        self._jsel = self.dyn.v_select  # a slice for the reference model: views, not copies
        self._jindex = np.asarray(self.dyn.v_index, dtype=np.int64)
        self._by_bytes = {np.array(key, dtype=bool).tobytes(): lay for key, lay in self._layouts.items()}
        for lay in self._layouts.values():
            lay.ints[_I_JOINTS : _I_JOINTS + nv - 6] = self._jindex
            lay.ints[_I_JOINTS + nv - 6 :] = self.dyn.q_index
            lay.ints[_I_FLAGS] = self.fixed_base
        s = self.settings
        self._sw = {name: math.sqrt(getattr(s, name)) for name in ("w_com", "w_orientation", "w_swing")}
        self._gains = np.array([self._sw["w_com"], s.com_kp, s.com_kd, self._sw["w_orientation"], s.orientation_kp,
                                s.orientation_kd, self._sw["w_swing"], s.swing_kp, s.swing_kd])
        self._r_offset = np.array([0.0, 0.0, -robot.foot_radius])
        # The compiled calls' constants, at the offsets _C_GAINS ... _C_SCALARS.
        damping = np.concatenate([np.full(6, s.w_base_acc), np.full(nv - 6, s.w_joint_acc)])
        self._consts = np.concatenate([self._gains, self._r_offset, self._tau_max, self._q_lower, self._q_upper,
                                       damping, [s.w_force, s.joint_limit_deceleration, s.control_dt]])
        if self._consts.shape != (_C_SCALARS + 3,):
            raise InvalidInputError(f"tsc_qp: the robot has {nv - 6} joints; this controller's layout is for 6")
        self._tau_prev = np.zeros(len(robot.joint_names))
        import pinocchio

        self._pin = pinocchio
        self._last_result = None  # a QPResult, or the _Layout whose DenseQP a _solve_output call solved
        # _solve_output's arguments that its output-only mode does not read: (call, info).
        self._unused = (np.zeros(3, dtype=np.int64), np.zeros(16, dtype=np.int32))

    @property
    def shared_dynamics(self) -> RobotDynamics:
        """The :class:`~flatslip.core.numerics.robot_dynamics.RobotDynamics` that :meth:`compute`
        updates on its state first; this controller changes its data in no other way, so a caller
        that updates it on the same state beforehand saves the tick's second pass
        (:func:`~flatslip.core.numerics.robot_dynamics.shared_dynamics`)."""
        return self.dyn

    # -- one tick ----------------------------------------------------------------------------
    def compute(self, state: RobotState, command: WBCCommand) -> WBCOutput:
        if type(command) is not WBCCommand:
            check_command(command, "tsc_qp")
        if type(state) is not RobotState:
            check_state(state, "tsc_qp")
        dyn = self.dyn
        dyn.update(state)
        try:  # a (2,) bool array's bytes name its layout (one C call, no Python bools)
            lay = self._by_bytes[command.stance.tobytes()]
        except (KeyError, AttributeError):
            check_command(command, "tsc_qp")
            lay = self._layouts[(bool(command.stance[0]), bool(command.stance[1]))]
        kernel = lay.kernel
        if kernel is None:
            kernel = lay.kernel = lay.qp.kernel_buffers() or False
        if kernel and type(lay.qp).solve is DENSE_QP_SOLVE:  # (else a patched solve() must see the QP)
            # The assembly, then daqp, the retry and the output in one compiled call (_solve_output).
            try:
                code = _assemble(dyn.M, dyn.nle, dyn.J_com, dyn.buf, command.base_quat, command.com_pos,
                                 command.com_vel, command.com_acc, command.base_ang_vel, command.base_ang_acc,
                                 command.foot_pos, command.foot_vel, command.foot_acc, command.forces, self._consts,
                                 lay.ints, lay.flat, lay.sense)
            except TypeError:  # not writable float64 arrays of the right dimensions: the path below
                code = 1
            if code == 0:
                out = np.empty(24)
                flag = _solve_output(dyn.M, dyn.nle, dyn.buf, lay.ints, self._consts, lay.flat, lay.sense, *kernel,
                                     out, _MODE_SOLVE)
                self._last_result = lay
                if flag < 0:
                    return self._fallback(lay.qp.kernel_result().status)
                self._tau_prev = tau = out[0:6]
                # the object _output builds, status included
                output = _new(WBCOutput)
                output.__dict__.update(tau=tau, base_lin_acc=out[6:9], base_ang_acc=out[9:12], qdd=out[12:18],
                                       forces=out[18:24].reshape(2, 3), ok=True,
                                       status=_RELAXED if flag > 100 else daqp_status(flag))
                return output
            # a malformed or non-finite command (the path below says what is wrong) or arrays to copy
        self._assemble(state, command, lay)
        result, limits_relaxed = self._solve(state, lay)
        self._last_result = result
        if not result.ok:
            return self._fallback(result.status)
        return self._output(result, lay, limits_relaxed)

    @property
    def last_result(self):
        """The :class:`~flatslip.core.numerics.qp.QPResult` of the last :meth:`compute` (after a
        retry without the joint limits, the retry's), None before the first."""
        last = self._last_result
        return last.qp.kernel_result() if type(last) is _Layout else last

    def _assemble(self, state: RobotState, command: WBCCommand, lay, retry: bool = True) -> None:
        """The whole QP of this tick into ``lay``'s buffers (:func:`_assemble`); a malformed
        command or state is reported by name (:func:`check_command`, :func:`check_state`)."""
        dyn = self.dyn
        try:
            code = _assemble(dyn.M, dyn.nle, dyn.J_com, dyn.buf, command.base_quat, command.com_pos,
                             command.com_vel, command.com_acc, command.base_ang_vel, command.base_ang_acc,
                             command.foot_pos, command.foot_vel, command.foot_acc, command.forces, self._consts,
                             lay.ints, lay.flat, lay.sense)
            # A complete assembly wrote the variables' equality flags and b's lower bounds too.
            lay.qp.rows_prepared = code == 0
        except TypeError:  # not writable float64 arrays of the right dimensions
            code = 1
        if code:
            # Say what is wrong (a shape, a type, a NaN); if all is well-formed after all (e.g.
            # lists or integer arrays), assemble from float64 copies.
            check_command(command, "tsc_qp", full=True)
            check_state(state, "tsc_qp")
            if code == 1:
                if not retry:  # pragma: no cover - the checks above passed, so the copies are well-formed
                    raise InvalidInputError("tsc_qp: the command or state arrays cannot be read as float64 arrays")
                self._assemble(state, _as_float_command(command), lay, retry=False)

    def _solve(self, state: RobotState, lay):
        """Solve with the joint-limit bounds, and without them if that is infeasible; returns
        (the solver's result, whether the limits were relaxed)."""
        qp = lay.qp
        result = qp.solve()
        if not result.ok and self.settings.joint_limits:
            qp.lb[self._jsel] = -np.inf
            qp.ub[self._jsel] = np.inf
            result = qp.solve()
            return result, result.ok
        return result, False

    def _output(self, result, lay, limits_relaxed: bool) -> WBCOutput:
        """Torques (19) from the solution, clipped to the limits, with the accelerations and forces."""
        dyn = self.dyn
        out = np.empty(24)
        call, info = self._unused
        _solve_output(dyn.M, dyn.nle, dyn.buf, lay.ints, self._consts, lay.flat, lay.sense, call, _f64(result.x),
                      info, out, _MODE_OUTPUT)
        tau = out[0:6]
        self._tau_prev = tau
        status = _RELAXED if limits_relaxed else result.status
        # WBCOutput(...) without the frozen constructor's per-field object.__setattr__ (the same
        # object; tests/test_fast_paths_wbc.py compares them).
        output = _new(WBCOutput)
        output.__dict__.update(tau=tau, base_lin_acc=out[6:9], base_ang_acc=out[9:12], qdd=out[12:18],
                               forces=out[18:24].reshape(2, 3), ok=True, status=status)
        return output

    def _fallback(self, status: str) -> WBCOutput:
        return WBCOutput(
            tau=self._tau_prev.copy(),
            base_lin_acc=np.zeros(3),
            base_ang_acc=np.zeros(3),
            qdd=np.zeros(len(self._tau_prev)),
            forces=np.zeros((2, 3)),
            ok=False,
            status=f"{status}; holding the previous tick's torques",
        )


def _as_float_command(command: WBCCommand) -> WBCCommand:
    """``command`` with writable float64 arrays (the compiled calls' argument types)."""
    return replaced(command, **{name: _f64(getattr(command, name)) for name, _ in _COMMAND_SHAPES})


def factory(robot: RobotModel, **options) -> TaskSpaceQP:
    """The paper's task-space QP whole-body controller (daqp; options: WBCSettings fields, solver)."""
    return TaskSpaceQP(robot, **options)


@hookimpl
def flatslip_register_components(register):
    register("wbc", "tsc_qp", factory,
             description="The paper's task-space QP (section III): CoM, orientation and swing tasks, daqp")
