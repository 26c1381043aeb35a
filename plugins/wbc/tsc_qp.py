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
from flatslip.core.numerics.qp import DenseQP, available_solvers
from flatslip.core.numerics.robot_dynamics import RobotDynamics, as_slice
from flatslip.core.registry import check_option_values
from flatslip.core.robot import RobotModel
from flatslip.core.types import RobotState, WBCCommand, WBCOutput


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


def quaternion_matrix_eigen(w: float, x: float, y: float, z: float) -> np.ndarray:
    """``pinocchio.Quaternion(w, x, y, z).normalized().toRotationMatrix()`` on Python floats:
    Eigen's arithmetic in Eigen's order (its vectorised squared norm pairs (x, z) and (y, w);
    a zero or NaN norm leaves the coefficients as they are), bit for bit
    (tests/test_fast_paths.py), without three binding calls per tick. (3, 3), world <- body."""
    n2 = (x * x + z * z) + (y * y + w * w)
    if n2 > 0.0:
        n = math.sqrt(n2)
        x, y, z, w = x / n, y / n, z / n, w / n
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return np.array([[1.0 - (tyy + tzz), txy - twz, txz + twy],
                     [txy + twz, 1.0 - (txx + tzz), tyz - twx],
                     [txz - twy, tyz + twx, 1.0 - (txx + tyy)]])


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (the SO(3) logarithm)."""
    import pinocchio as pin

    return pin.log3(np.ascontiguousarray(R))


# -- compiled assembly ------------------------------------------------------------------------
# The per-tick copies and element-wise arithmetic of the QP, compiled (flatslip.core.numerics.jit):
# each kernel does the operations of the numpy code it replaced, element by element and in the
# same order (no fastmath), so the QP is the same to the bit. The matrix products (T^T T, T^T e,
# M a) stay numpy's: BLAS sums in its own order (with FMA), which a loop would not reproduce.
_A1, _A2, _A3, _I1 = "float64[:]", "float64[:, :]", "float64[:, :, :]", "int64[:]"

with timed_import(__name__):

    @compiled(f"boolean({_A2}, {_A1}, {_A2}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A2}, {_A1}, {_A1}, {_A1}, "
              f"{_A1}, {_I1}, {_A2}, {_A2}, {_A3}, {_A2}, {_A2}, {_A2}, {_A2}, {_A1}, {_A1})")
    def _task_rows(T, e, J_com, com_drift, com, com_vel, com_pos_ref, com_vel_ref, com_acc_ref, R, ori_log,
                   ang_acc_ref, ang_vel_ref, omega, swing, foot_centre, foot_centre_vel, J_foot, foot_drift,
                   foot_pos_ref, foot_vel_ref, foot_acc_ref, r_offset, gains):  # pragma: no cover - compiled
        """The weighted task rows T, e of :meth:`TaskSpaceQP._fill_tasks`; True when all are finite.

        ``gains`` = (√w_com, com_kp, com_kd, √w_orientation, orientation_kp, orientation_kd,
        √w_swing, swing_kp, swing_kd).
        """
        w, kp, kd = gains[0], gains[1], gains[2]
        nv = T.shape[1]
        for a in range(3):
            cmd = com_acc_ref[a] + kp * (com_pos_ref[a] - com[a]) + kd * (com_vel_ref[a] - com_vel[a])
            for j in range(nv):
                T[a, j] = w * J_com[a, j]
            e[a] = w * (com_drift[a] - cmd)
        w, kp, kd = gains[3], gains[4], gains[5]
        for a in range(3):
            cmd = ang_acc_ref[a] + kp * ori_log[a] + kd * (ang_vel_ref[a] - omega[a])
            for j in range(nv):
                T[3 + a, j] = 0.0
            for j in range(3):
                T[3 + a, 3 + j] = w * R[a, j]
            e[3 + a] = -w * cmd
        w, kp, kd = gains[6], gains[7], gains[8]
        for k in range(swing.shape[0]):
            i = swing[k]
            for a in range(3):
                point = foot_centre[i, a] + r_offset[a]
                cmd = foot_acc_ref[i, a] + kp * (foot_pos_ref[i, a] - point) + kd * (foot_vel_ref[i, a]
                                                                                    - foot_centre_vel[i, a])
                r = 6 + 3 * k + a
                for j in range(nv):
                    T[r, j] = w * J_foot[i, a, j]
                e[r] = w * (foot_drift[i, a] - cmd)
        for r in range(T.shape[0]):
            if not math.isfinite(e[r]):
                return False
            for j in range(nv):
                if not math.isfinite(T[r, j]):
                    return False
        return True

    @compiled(f"void({_A2}, {_A1}, {_A2}, {_A1}, {_A1}, {_A1}, {_A2}, {_A2}, {_A1}, {_A3}, {_A2}, {_I1}, {_I1}, "
              f"{_A1}, {_A2}, float64, boolean)")
    def _dynamics_rows(A, b, G, h, h_lower, q, Jc, M, nle, J_contact, contact_drift, feet, jsel, tau_max, forces,
                       w_force, fixed_base):  # pragma: no cover - compiled
        """The equality, torque-limit and force-reference rows of :meth:`TaskSpaceQP._fill_dynamics`
        (copies and negations only), with the stance feet's contact Jacobian into ``Jc``."""
        nv = M.shape[0]
        nc = feet.shape[0]
        nj = jsel.shape[0]
        tr = 4 * nc
        for r in range(6):
            for j in range(nv):
                A[r, j] = (1.0 if r == j else 0.0) if fixed_base else M[r, j]
            b[r] = 0.0 if fixed_base else -nle[r]
        for r in range(nj):
            for j in range(nv):
                G[tr + r, j] = M[jsel[r], j]
            h[tr + r] = tau_max[r] - nle[jsel[r]]
            h_lower[tr + r] = -tau_max[r] - nle[jsel[r]]
        for k in range(nc):
            f = feet[k]
            for a in range(3):
                c = 3 * k + a
                for j in range(nv):
                    Jc[c, j] = J_contact[f, a, j]
                for r in range(6):
                    A[r, nv + c] = 0.0 if fixed_base else -J_contact[f, a, r]
                for j in range(nv):
                    A[6 + c, j] = J_contact[f, a, j]
                b[6 + c] = -contact_drift[f, a]
                for r in range(nj):
                    G[tr + r, nv + c] = -J_contact[f, a, jsel[r]]
                q[nv + c] = forces[f, a] * -w_force

    @compiled(f"void({_A1}, {_A1}, {_A1}, {_A1}, float64, float64, {_A1}, {_A1}, {_I1})")
    def _joint_bounds_into(q, qd, lower, upper, deceleration, dt, lb, ub, jsel):  # pragma: no cover - compiled
        """:func:`joint_acceleration_bounds` written into the variable bounds ``lb``, ``ub`` at
        the joints' columns ``jsel``."""
        for k in range(q.shape[0]):
            up = math.sqrt(2.0 * deceleration * max(upper[k] - q[k], 0.0))
            down = math.sqrt(2.0 * deceleration * max(q[k] - lower[k], 0.0))
            ub[jsel[k]] = -deceleration if q[k] > upper[k] else (up - qd[k]) / dt
            lb[jsel[k]] = deceleration if q[k] < lower[k] else (-down - qd[k]) / dt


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
        # Accelerations' damping sits on the diagonal and is added to the task Hessian each tick.
        self.acc_damping = np.concatenate([np.full(6, settings.w_base_acc), np.full(nv - 6, settings.w_joint_acc)])
        self.diag = np.arange(nv)
        # A writable view of the first nv diagonal entries of P (the accelerations' block).
        self.P_diag = np.lib.stride_tricks.as_strided(qp.P, shape=(nv,), strides=((n + 1) * qp.P.itemsize,))
        n_task = 6 + 3 * len(self.swing)
        self.T = np.zeros((n_task, nv))  # stacked √w-scaled task Jacobians
        self.e = np.zeros(n_task)  # √w-scaled (drift − commanded acceleration)
        self.feet_index = np.array(self.feet, dtype=np.int64)
        self.swing_index = np.array(self.swing, dtype=np.int64)
        self.Jc = np.zeros((3 * nc, nv))  # the stance feet's contact Jacobian, filled each tick
        # Views made once (a slice costs as much as the arithmetic on these sizes).
        self.P_acc = qp.P[:nv, :nv]
        self.q_acc = qp.q[:nv]
        self.T_t = self.T.T
        self.Jc_t = self.Jc.T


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
        self._neg_tau_max = -self._tau_max
        self._base_selector = np.eye(6, nv)
        s = self.settings
        self._sw = {name: math.sqrt(getattr(s, name)) for name in ("w_com", "w_orientation", "w_swing")}
        self._gains = np.array([self._sw["w_com"], s.com_kp, s.com_kd, self._sw["w_orientation"], s.orientation_kp,
                                s.orientation_kd, self._sw["w_swing"], s.swing_kp, s.swing_kd])
        self._r_offset = np.array([0.0, 0.0, -robot.foot_radius])
        self._tau_prev = np.zeros(len(robot.joint_names))
        import pinocchio

        self._pin = pinocchio
        self.last_result = None

    # -- one tick ----------------------------------------------------------------------------
    def compute(self, state: RobotState, command: WBCCommand) -> WBCOutput:
        check_command(command, "tsc_qp")
        if not isinstance(state, RobotState):
            check_state(state, "tsc_qp")
        self.dyn.update(state)
        lay = self._layouts[(bool(command.stance[0]), bool(command.stance[1]))]
        self._fill_tasks(state, command, lay)
        Jc = self._fill_dynamics(command, lay)
        result, limits_relaxed = self._solve(state, lay)
        self.last_result = result
        if not result.ok:
            return self._fallback(result.status)
        return self._output(result, lay, Jc, limits_relaxed)

    def _fill_tasks(self, state: RobotState, command: WBCCommand, lay) -> None:
        """The weighted task rows T q̈ − e (CoM, base orientation, swing feet) and the cost they make."""
        dyn = self.dyn
        T, e = lay.T, lay.e
        R_ref = quaternion_matrix_eigen(*command.base_quat.tolist())
        ori_log = rotation_log(R_ref @ dyn.R.T)
        # CoM task (13), stabilising sign (module docstring); base orientation in the world
        # frame (R ω̇_local, drift-free); swing feet (14) on the sphere's lowest point.
        f = _f64
        finite = _task_rows(T, e, dyn.J_com, dyn.com_drift, dyn.com, dyn.com_vel, f(command.com_pos),
                            f(command.com_vel), f(command.com_acc), dyn.R, ori_log, f(command.base_ang_acc),
                            f(command.base_ang_vel), f(state.base_ang_vel), lay.swing_index, dyn.foot_centre,
                            dyn.foot_centre_vel, dyn.J_foot, dyn.foot_drift, f(command.foot_pos), f(command.foot_vel),
                            f(command.foot_acc), self._r_offset, self._gains)
        np.matmul(lay.T_t, T, out=lay.P_acc)
        lay.P_diag += lay.acc_damping
        np.matmul(lay.T_t, e, out=lay.q_acc)
        if not finite:
            check_command(command, "tsc_qp", full=True)
            check_state(state, "tsc_qp")

    def _fill_dynamics(self, command: WBCCommand, lay) -> np.ndarray | None:
        """The floating-base and stance-foot equalities, the torque-limit rows and the force
        reference; returns the stance feet's contact Jacobian (3 n_c, 12), or None in flight."""
        dyn = self.dyn
        qp = lay.qp
        _dynamics_rows(qp.A, qp.b, qp.G, qp.h, qp.h_lower, qp.q, lay.Jc, dyn.M, dyn.nle, dyn.J_contact,
                       dyn.contact_drift, lay.feet_index, self._jindex, self._tau_max, _f64(command.forces),
                       self.settings.w_force, self.fixed_base)
        return lay.Jc if lay.nc else None

    def _solve(self, state: RobotState, lay):
        """Solve with the joint-limit bounds, and without them if that is infeasible; returns
        (the solver's result, whether the limits were relaxed)."""
        s = self.settings
        qp = lay.qp
        if s.joint_limits:
            _joint_bounds_into(_f64(state.q), _f64(state.qd), self._q_lower, self._q_upper, s.joint_limit_deceleration,
                               s.control_dt, qp.lb, qp.ub, self._jindex)
        result = qp.solve()
        if not result.ok and s.joint_limits:
            qp.lb[self._jsel] = -np.inf
            qp.ub[self._jsel] = np.inf
            result = qp.solve()
            return result, result.ok
        return result, False

    def _output(self, result, lay, Jc: np.ndarray | None, limits_relaxed: bool) -> WBCOutput:
        """Torques (19) from the solution, clipped to the limits, with the accelerations and forces."""
        dyn = self.dyn
        nv = self.nv
        x = result.x
        a = x[:nv]
        forces = np.zeros((2, 3))
        tau_full = dyn.M @ a + dyn.nle
        if lay.nc:
            F = x[nv:]
            tau_full -= Jc.T @ F
            forces[lay.feet_select] = F.reshape(lay.nc, 3)
        # np.clip's own definition, without its Python-level dispatch.
        tau = np.minimum(np.maximum(tau_full[self._jsel], self._neg_tau_max), self._tau_max)
        self._tau_prev = tau
        lin, ang, qdd = dyn.acc_to_world(a)
        status = "optimal (joint limits relaxed)" if limits_relaxed else result.status
        return WBCOutput(tau=tau, base_lin_acc=lin, base_ang_acc=ang, qdd=qdd, forces=forces,
                         ok=True, status=status)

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


def factory(robot: RobotModel, **options) -> TaskSpaceQP:
    """The paper's task-space QP whole-body controller (daqp; options: WBCSettings fields, solver)."""
    return TaskSpaceQP(robot, **options)


@hookimpl
def flatslip_register_components(register):
    register("wbc", "tsc_qp", factory,
             description="The paper's task-space QP (section III): CoM, orientation and swing tasks, daqp")
