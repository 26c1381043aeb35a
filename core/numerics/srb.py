"""The single-rigid-body (SRB) model of the paper's section II.D and a reduced-order simulator.

State and inputs
----------------
The SRB state is ``x = [Θ, p, ω, ṗ]`` (12,): Z-Y-X Euler angles Θ = (roll, pitch, yaw) in rad
(R = Rz(yaw) Ry(pitch) Rx(roll), world <- body), CoM position p in m (world), angular velocity
ω in rad/s (world) and CoM velocity ṗ in m/s (world). The input is ``u = [F_1, F_2]`` (6,), the
ground forces on the left and right point feet in N (world). Legs are massless.

Nonlinear dynamics (6)::

    p̈ = ΣF_i / m − g ẑ,    Θ̇ = E(Θ)⁻¹ ω,    d/dt(I_w ω) = Σ (c_i − p) × F_i,   I_w = R I Rᵀ

so ω̇ = I_w⁻¹ (Σ (c_i − p) × F_i − ω × I_w ω). E(Θ) maps Euler rates to the world angular
velocity (ω = E Θ̇).

Linearisation (7), after Di Carlo et al. 2018
---------------------------------------------
About a linearisation point (Θ̄, p̄) per step (the reference, or the predicted path of a first
MPC solution) the model keeps Di Carlo's structure: lever arms ``c_i − p̄`` and the world inertia
are frozen at the point, and the gyroscopic term ω × I_w ω is dropped::

    ẋ = A_c x + B_c u + g_c,   A_c = [[0, 0, E(Θ̄)⁻¹, 0], [0, 0, 0, I], 0, 0],
    B_c = [[0], [0], [I_w⁻¹ [c_1 − p̄]×, I_w⁻¹ [c_2 − p̄]×], [I/m, I/m]],   g_c = [0, 0, 0, −g ẑ].

Where we depart from Di Carlo (decided from the physics): E(Θ̄)⁻¹ and I_w(Θ̄) use the full
orientation of the linearisation point, not the yaw alone. Di Carlo's yaw-only form is this
one at zero roll and pitch; the full form costs nothing and is exact at any orientation when
ω = 0 and u = 0, which the finite-difference test checks.

Discretisation
--------------
A_c has non-zero blocks only in the (Θ, ω) and (p, ṗ) positions, and the ω and ṗ rows are zero,
so the product of any two such matrices vanishes (A_i A_j = 0, even for different linearisation
points). The zero-order-hold discretisation with period δt is therefore exact in closed form::

    A_d = I + A_c δt,   B_d = B_c δt + A_c B_c δt²/2,   g_d = g_c δt + A_c g_c δt²/2,

and products of transition matrices are sums: Π_j A_d,j = I + Σ_j A_c,j δt_j. This is what makes
the condensed MPC assembly of :mod:`flatslip.plugins.mpc.srb_convex` a few vectorised numpy
operations.

Reduced-order simulator
-----------------------
:class:`SRBSimulator` integrates the nonlinear SRB with the orientation as a rotation matrix
(not Euler angles), massless legs and point feet. It takes the controller's
:class:`~flatslip.core.types.WBCCommand` (stance flags, ground forces, swing-foot targets), so the
planning stack drives it exactly as it drives a whole-body controller:

* A stance foot stays where it landed and transmits the commanded force, projected onto the
  friction pyramid with a non-negative normal component (the ground cannot pull).
* A foot leaves the ground when the controller releases it (``stance`` false) and its target is
  above the ground, or when the leg would exceed its maximum length ``leg_max`` (default 0.46 m:
  thigh + shank + hip offsets of the robot).
* A swing foot follows its target instantly (massless leg); it touches down, and from then on
  stays fixed, when its target reaches the ground (z <= 0). Contact events thus come from the
  geometry, never from the controller's belief.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flatslip.core.errors import InvalidInputError, check_shape
from flatslip.core.events import FALL_COM_HEIGHT, FALL_TILT
from flatslip.core.numerics.jit import compiled, timed_import
from flatslip.core.numerics.so3 import (  # noqa: F401 - re-exported: the SRB's rotation helpers
    euler_rate_inverse,
    euler_zyx_from_matrix,
    expm_so3,
    rotation_zyx,
    skew,
)
from flatslip.core.robot import GRAVITY

#: Slices of the SRB state x = [Θ, p, ω, ṗ].
EULER = slice(0, 3)
POS = slice(3, 6)
OMEGA = slice(6, 9)
VEL = slice(9, 12)
NX = 12
NU = 6

with timed_import(__name__):

    @compiled("void(float64[::1], int64[::1], boolean[::1], float64[:, ::1], float64[::1], float64[:, ::1], "
              "float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, "
              "float64, float64[:, ::1], float64[::1])")
    def reference_rows(t, seg_of, stance, seg_data, seg_t0, pv, e0, e1, e2, n0, n1, n2, lat, y_ref, t_state, yaw_now,
                       yaw_rate, g, x_ref, turns):  # pragma: no cover - compiled
        """The MPC's reference states at the nodes ``t`` (n,), s (LocomotionStack.build_problem):
        node k lies in segment ``seg_of[k]``, a stance (``stance``; ``seg_data[i, 0:3]`` its foot,
        world, m; ``pv[k]`` the stance plan's (x, z, ẋ, ż) at the node, relative to the foot in
        the sagittal plane along e = (e0, e1, e2)) or a ballistic flight (``seg_data[i]`` its world CoM
        state (p, v) at ``seg_t0[i]``, gravity ``g``). The lateral components are replaced by
        the running line's (``y_ref`` + ``lat`` (t - ``t_state``) along (n0, n1, n2), the lateral
        speed ``lat``), the yaw by ``yaw_now`` + ``yaw_rate`` (t - ``t_state``), the yaw rate by
        ``yaw_rate``; roll, pitch and their rates are 0. Writes ``x_ref`` (n, 12) and the turn
        ``yaw_rate`` (t - ``t_state``) of each node into ``turns`` (n,).

        The element-wise operations of the 3-vector numpy expressions the Python floats of
        build_problem replaced, in the same order (the "+ 0.0" of the zero components included;
        a 3-element np.dot as the sequential sum of its products), so the same bits."""
        for k in range(t.shape[0]):
            tk = t[k]
            i = seg_of[k]
            if stance[i]:
                f0, f1, f2 = seg_data[i, 0], seg_data[i, 1], seg_data[i, 2]
                a, z, va, vz = pv[k, 0], pv[k, 1], pv[k, 2], pv[k, 3]
                p0, p1, p2 = (f0 + a * e0) + 0.0, (f1 + a * e1) + 0.0, (f2 + a * e2) + z
                v0, v1, v2 = va * e0 + 0.0, va * e1 + 0.0, va * e2 + vz
            else:
                s0, s1, s2 = seg_data[i, 0], seg_data[i, 1], seg_data[i, 2]
                u0, u1, u2 = seg_data[i, 3], seg_data[i, 4], seg_data[i, 5]
                tau = tk - seg_t0[i]
                p0, p1, p2 = (s0 + u0 * tau) + 0.0, (s1 + u1 * tau) + 0.0, (s2 + u2 * tau) + -0.5 * g * tau * tau
                v0, v1, v2 = u0 + 0.0, u1 + 0.0, u2 + -g * tau
            d = p0 * n0 + p1 * n1 + p2 * n2
            c = y_ref + lat * (tk - t_state)
            p0, p1, p2 = (p0 - d * n0) + c * n0, (p1 - d * n1) + c * n1, (p2 - d * n2) + c * n2
            d = v0 * n0 + v1 * n1 + v2 * n2
            v0, v1, v2 = (v0 - d * n0) + lat * n0, (v1 - d * n1) + lat * n1, (v2 - d * n2) + lat * n2
            turn = yaw_rate * (tk - t_state)
            turns[k] = turn
            x_ref[k, 0] = 0.0
            x_ref[k, 1] = 0.0
            x_ref[k, 2] = yaw_now + turn
            x_ref[k, 3], x_ref[k, 4], x_ref[k, 5] = p0, p1, p2
            x_ref[k, 6] = 0.0
            x_ref[k, 7] = 0.0
            x_ref[k, 8] = yaw_rate
            x_ref[k, 9], x_ref[k, 10], x_ref[k, 11] = v0, v1, v2


#: Table I of the paper: mass (kg) and principal inertia at the nominal posture (kg·m²).
TABLE_I_MASS = 7.95
TABLE_I_INERTIA = np.diag([0.1387, 0.0891, 0.1228])


@dataclass(frozen=True)
class SRBParams:
    """Mass properties of the single rigid body.

    Attributes:
        mass: Total mass in kg.
        inertia: Inertia about the CoM in the body frame, kg·m², shape (3, 3).
        gravity: Gravitational acceleration magnitude in m/s² (along −z).
        source: Where the values come from (for reports).
    """

    mass: float = TABLE_I_MASS
    inertia: np.ndarray = field(default_factory=lambda: TABLE_I_INERTIA.copy())
    gravity: float = GRAVITY
    source: str = "paper Table I"

    @property
    def weight(self) -> float:
        """m g in N."""
        return self.mass * self.gravity


def srb_params_from_robot(robot) -> SRBParams:
    """SRB mass and inertia of a :class:`~flatslip.core.robot.RobotModel`.

    The inertia is the whole-body (composite) inertia about the CoM at the nominal posture,
    as the paper's Table I is, computed with pinocchio from the robot's URDF, expressed in
    the base frame. Falls back to Table I when ``robot`` is None or has no readable URDF.
    """
    if robot is None:
        return SRBParams()
    try:
        import pinocchio as pin

        model = pin.buildModelFromUrdf(str(robot.urdf_path), pin.JointModelFreeFlyer())
        data = model.createData()
        q = pin.neutral(model)
        q[7:7 + len(robot.nominal_q)] = robot.nominal_q
        pin.ccrba(model, data, q, np.zeros(model.nv))
        # Ig is the centroidal inertia in a frame aligned with the world (= base here, base
        # level at neutral orientation), about the CoM.
        inertia = np.array(data.Ig.inertia)
        mass = float(data.Ig.mass)
        return SRBParams(mass=mass, inertia=0.5 * (inertia + inertia.T), source="robot URDF (pinocchio)")
    except Exception:  # noqa: BLE001 - a missing or unreadable URDF falls back to Table I
        return SRBParams(mass=float(robot.total_mass), source="paper Table I (URDF unavailable)")


# -- nonlinear dynamics (6) -------------------------------------------------------------------
def srb_dynamics(x: np.ndarray, forces: np.ndarray, feet: np.ndarray, params: SRBParams) -> np.ndarray:
    """ẋ of the nonlinear SRB (6) in the Euler-angle state.

    Args:
        x: SRB state [Θ, p, ω, ṗ], shape (12,).
        forces: Ground force on each foot in N (world), shape (2, 3) or (6,).
        feet: Foot contact points in m (world), shape (2, 3).
        params: Mass properties.

    Returns:
        ẋ, shape (12,).
    """
    x = np.asarray(x, dtype=float)
    F = np.asarray(forces, dtype=float).reshape(2, 3)
    c = np.asarray(feet, dtype=float).reshape(2, 3)
    euler, p, w, v = x[EULER], x[POS], x[OMEGA], x[VEL]
    R = rotation_zyx(euler)
    Iw = R @ params.inertia @ R.T
    torque = np.cross(c - p, F).sum(axis=0)
    xdot = np.empty(NX)
    xdot[EULER] = euler_rate_inverse(euler) @ w
    xdot[POS] = v
    xdot[OMEGA] = np.linalg.solve(Iw, torque - np.cross(w, Iw @ w))
    xdot[VEL] = F.sum(axis=0) / params.mass - np.array([0.0, 0.0, params.gravity])
    return xdot


# -- linearisation and discretisation (7) -----------------------------------------------------
def linearize(euler_bar: np.ndarray, p_bar: np.ndarray, feet: np.ndarray, params: SRBParams):
    """Continuous-time model (A_c, B_c, g_c) about linearisation points, vectorised over steps.

    Args:
        euler_bar: Orientation of each linearisation point, rad, shape (n, 3).
        p_bar: CoM position of each point (sets the lever arms), m, shape (n, 3).
        feet: Foot contact points for each step, m (world), shape (n, 2, 3).
        params: Mass properties.

    Returns:
        A_c (n, 12, 12), B_c (n, 12, 6), g_c (12,).
    """
    euler_bar = np.atleast_2d(euler_bar)
    p_bar = np.atleast_2d(p_bar)
    feet = np.asarray(feet, dtype=float).reshape(-1, 2, 3)
    n = euler_bar.shape[0]
    A = np.zeros((n, NX, NX))
    A[:, EULER, OMEGA] = euler_rate_inverse(euler_bar)
    A[:, 3, 9] = A[:, 4, 10] = A[:, 5, 11] = 1.0
    R = rotation_zyx(euler_bar)
    Iw_inv = R @ np.linalg.inv(params.inertia) @ np.swapaxes(R, 1, 2)
    B = np.zeros((n, NX, NU))
    lever = feet - p_bar[:, None, :]
    for i in range(2):
        B[:, OMEGA, 3 * i:3 * i + 3] = Iw_inv @ skew(lever[:, i])
        B[:, 9, 3 * i] = B[:, 10, 3 * i + 1] = B[:, 11, 3 * i + 2] = 1.0 / params.mass
    g = np.zeros(NX)
    g[11] = -params.gravity
    return A, B, g


def discretize(A_c: np.ndarray, B_c: np.ndarray, g_c: np.ndarray, dt: np.ndarray):
    """Exact zero-order-hold discretisation, using A_c² = 0 (see the module docstring).

    Args:
        A_c: (n, 12, 12), B_c: (n, 12, 6), g_c: (12,), dt: step lengths in s, (n,).

    Returns:
        A_d (n, 12, 12), B_d (n, 12, 6), g_d (n, 12).
    """
    dt = np.asarray(dt, dtype=float).reshape(-1)
    eye = np.eye(NX)
    A_d = eye + A_c * dt[:, None, None]
    B_d = B_c * dt[:, None, None] + (A_c @ B_c) * (0.5 * dt**2)[:, None, None]
    g_d = g_c[None, :] * dt[:, None] + (A_c @ g_c) * (0.5 * dt**2)[:, None]
    return A_d, B_d, g_d


# -- reduced-order simulator ------------------------------------------------------------------
@dataclass
class SRBSimState:
    """Full state of the reduced-order simulator.

    Attributes:
        t: Time in s.
        pos: CoM position, m (world), (3,).
        vel: CoM velocity, m/s (world), (3,).
        R: Orientation, world <- body, (3, 3).
        omega: Angular velocity, rad/s (world), (3,).
        feet: Foot points, m (world), (2, 3).
        contact: Whether each foot is on the ground, (2,) bool.
        forces: Ground forces applied during the last step, N (world), (2, 3).
    """

    t: float
    pos: np.ndarray
    vel: np.ndarray
    R: np.ndarray
    omega: np.ndarray
    feet: np.ndarray
    contact: np.ndarray
    forces: np.ndarray

    @property
    def euler(self) -> np.ndarray:
        """Z-Y-X Euler angles (roll, pitch, yaw) in rad, (3,)."""
        return euler_zyx_from_matrix(self.R)

    @property
    def x(self) -> np.ndarray:
        """The SRB state [Θ, p, ω, ṗ], (12,)."""
        return np.concatenate([self.euler, self.pos, self.omega, self.vel])


def project_friction_pyramid(force: np.ndarray, mu: float) -> np.ndarray:
    """The force a point contact can transmit: f_z >= 0 and |f_x|, |f_y| <= μ f_z."""
    f = np.array(force, dtype=float)
    f[2] = max(f[2], 0.0)
    lim = mu * f[2]
    f[0] = np.clip(f[0], -lim, lim)
    f[1] = np.clip(f[1], -lim, lim)
    return f


class SRBSimulator:
    """Reduced-order simulator: the nonlinear SRB with massless legs and point feet.

    Args:
        params: Mass properties.
        mu: Ground friction coefficient.
        dt: Integration step in s (semi-implicit Euler for the translation, exact rotation
            update for constant ω over the step).
        leg_max: Largest CoM-to-foot distance a leg reaches, m; beyond it the foot lifts off.
        swing_clearance: Height a released foot is lifted to when its target is on the ground, m.
    """

    def __init__(self, params: SRBParams | None = None, mu: float = 0.6, dt: float = 1e-3,
                 leg_max: float = 0.46, swing_clearance: float = 0.02):
        self.params = params or SRBParams()
        self.mu = float(mu)
        if dt <= 0:
            raise InvalidInputError(f"SRBSimulator: dt must be positive (s), got {dt}")
        self.dt = float(dt)
        self.leg_max = float(leg_max)
        self.swing_clearance = float(swing_clearance)
        self._inertia_inv = np.linalg.inv(self.params.inertia)
        self._t0, self._steps = 0.0, 0
        self.state = SRBSimState(0.0, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3),
                                 np.zeros((2, 3)), np.zeros(2, bool), np.zeros((2, 3)))

    def reset(self, pos, vel, euler=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), feet=None,
              contact=(False, False), t: float = 0.0) -> SRBSimState:
        """Set the state. ``feet`` defaults to points 0.35 m below the CoM at hip width."""
        pos = check_shape("pos", pos, (3,), "SRBSimulator.reset")
        if feet is None:
            feet = np.array([[pos[0], pos[1] + 0.08, pos[2] - 0.35], [pos[0], pos[1] - 0.08, pos[2] - 0.35]])
        feet = check_shape("feet", feet, (2, 3), "SRBSimulator.reset").copy()
        contact = np.asarray(contact, dtype=bool).reshape(2)
        feet[contact, 2] = 0.0
        self._t0, self._steps = float(t), 0
        self.state = SRBSimState(
            t=float(t), pos=pos.copy(), vel=check_shape("vel", vel, (3,), "SRBSimulator.reset").copy(),
            R=rotation_zyx(check_shape("euler", euler, (3,), "SRBSimulator.reset")),
            omega=check_shape("omega", omega, (3,), "SRBSimulator.reset").copy(),
            feet=feet, contact=contact.copy(), forces=np.zeros((2, 3)))
        return self.state

    def apply_impulse(self, impulse) -> None:
        """Base impulse J (3,), N·s, world: the CoM velocity changes by J / m at once."""
        J = check_shape("impulse", impulse, (3,), "SRBSimulator.apply_impulse")
        self.state.vel = self.state.vel + J / self.params.mass

    def _update_feet(self, stance: np.ndarray, targets: np.ndarray) -> None:
        s = self.state
        for i in range(2):
            if s.contact[i]:
                too_long = np.linalg.norm(s.pos - s.feet[i]) > self.leg_max
                released = (not stance[i]) and targets[i, 2] > 0.0
                if too_long or released:
                    s.contact[i] = False
                    s.feet[i] = targets[i].copy()
                    s.feet[i, 2] = max(targets[i, 2], self.swing_clearance)
            else:
                s.feet[i] = targets[i].copy()
                if targets[i, 2] <= 0.0 and np.linalg.norm(s.pos - np.array([*targets[i, :2], 0.0])) <= self.leg_max:
                    s.contact[i] = True
                    s.feet[i, 2] = 0.0
                else:
                    s.feet[i, 2] = max(targets[i, 2], 2e-3)  # hovering: clearly above ground_tol

    def step(self, stance, forces, foot_targets, duration: float) -> SRBSimState:
        """Advance by ``duration`` s holding the controller's command.

        Args:
            stance: Feet the controller treats as stance feet (it will push with them), (2,) bool.
            forces: Commanded ground force on each foot, N (world), (2, 3).
            foot_targets: Swing-foot targets, m (world), (2, 3); ignored for feet on the ground.
            duration: Time to advance in s (rounded to whole integration steps, at least one).
        """
        stance = np.asarray(stance, dtype=bool).reshape(2)
        forces = np.asarray(forces, dtype=float).reshape(2, 3)
        targets = np.asarray(foot_targets, dtype=float).reshape(2, 3)
        n = max(1, int(round(duration / self.dt)))
        s = self.state
        m, g = self.params.mass, self.params.gravity
        I_body = self.params.inertia
        for _ in range(n):
            self._update_feet(stance, targets)
            F = np.zeros((2, 3))
            for i in range(2):
                if s.contact[i] and stance[i]:
                    F[i] = project_friction_pyramid(forces[i], self.mu)
            torque = np.cross(s.feet - s.pos, F).sum(axis=0)
            # Rigid-body rotation in the body frame: I ω̇_b = τ_b − ω_b × I ω_b.
            w_b = s.R.T @ s.omega
            tau_b = s.R.T @ torque
            wdot_b = self._inertia_inv @ (tau_b - np.cross(w_b, I_body @ w_b))
            w_b_new = w_b + wdot_b * self.dt
            acc = F.sum(axis=0) / m - np.array([0.0, 0.0, g])
            s.vel = s.vel + acc * self.dt
            s.pos = s.pos + s.vel * self.dt
            s.R = s.R @ expm_so3(w_b_new * self.dt)
            s.omega = s.R @ w_b_new
            s.forces = F
            self._steps += 1
            s.t = self._t0 + self._steps * self.dt  # no drift from summing dt
        return s

    def fallen(self, min_height: float = FALL_COM_HEIGHT, max_tilt: float = FALL_TILT) -> bool:
        """flatslip's fall criterion (:mod:`flatslip.core.events`) on the SRB: CoM below
        ``min_height`` (m) or tilt above ``max_tilt`` (rad)."""
        s = self.state
        return bool(s.pos[2] < min_height or np.arccos(np.clip(s.R[2, 2], -1.0, 1.0)) > max_tilt)


# -- the reduced-order closed loop ------------------------------------------------------------
@dataclass
class SRBRunResult:
    """Outcome of :func:`run_reduced_order`.

    Attributes:
        log: Arrays sampled at the control rate: ``t`` (T,), ``com_pos``/``com_vel`` (T, 3),
            ``base_quat`` (T, 4, wxyz), ``base_omega`` (T, 3, world), ``contact`` (T, 2) bool as
            the simulator has it, ``foot_pos`` (T, 2, 3), ``forces`` (T, 2, 3) applied ground
            forces, ``cmd_vx`` (T,), ``phase`` (T,) int (the controller's: 0 flight, 1 left,
            2 right stance), ``pushes`` (K, 4): t, Jx, Jy, Jz.
        fell: Whether flatslip's fall criterion was met.
        fall_time: Time of the fall in s, or None.
        wall_time: Wall-clock time of the run in s.
        timings: Compute time per layer in s (lists).
        events: Controller contact events (t, "touchdown"/"liftoff", foot).
        mpc_failures: MPC updates that returned ``ok=False``.
    """

    log: dict
    fell: bool
    fall_time: float | None
    wall_time: float
    timings: dict
    events: list
    mpc_failures: int


def run_reduced_order(scenario, stack, params: SRBParams | None = None, control_period: float = 0.002,
                      physics_dt: float = 1e-3, mu: float = 0.6, stop_on_fall: bool = True,
                      progress=None) -> SRBRunResult:
    """Run a planning stack on the SRB simulator through a scenario.

    The SRB starts at the top of a flight at the commanded apex and speed, feet in the air.
    The stack sees ground truth as its estimate (a :class:`~flatslip.core.types.CentroidalState`
    built from the simulator) and its :class:`~flatslip.core.types.WBCCommand` is applied for
    each control period: the stance feet push with the commanded forces (the MPC's input for
    the current step, projected on the friction pyramid), the swing feet go to their targets.

    Args:
        scenario: A :class:`flatslip.core.runtime.scenarios.Scenario`.
        stack: A :class:`flatslip.core.control.locomotion.LocomotionStack`.
        params: SRB mass properties of the simulated body (default: the stack's).
        control_period: Period of the stack's ticks, s.
        physics_dt: Integration step, s.
        mu: Ground friction of the simulator.
        stop_on_fall: End the run at a fall.
        progress: Optional callback ``progress(t, duration)``.
    """
    import time as _time

    from flatslip.core.conventions import matrix_to_quat
    from flatslip.core.types import CentroidalState

    params = params or stack.srb
    sim = SRBSimulator(params, mu=mu, dt=physics_dt)
    cmd0 = scenario.command(0.0)
    sim.reset([0.0, 0.0, cmd0.apex_height], [cmd0.speed, 0.0, 0.0],
              feet=np.array([[0.0, 0.08, cmd0.apex_height - 0.35], [0.0, -0.08, cmd0.apex_height - 0.35]]))
    pending = sorted(scenario.pushes, key=lambda p: p.time)
    names = ("t", "com_pos", "com_vel", "base_quat", "base_omega", "contact", "foot_pos", "forces", "cmd_vx", "phase")
    rows: dict[str, list] = {k: [] for k in names}
    pushes: list[list[float]] = []

    def estimate() -> CentroidalState:
        s = sim.state
        return CentroidalState(t=s.t, com_pos=s.pos.copy(), com_vel=s.vel.copy(), euler=s.euler,
                               omega=s.omega.copy(), foot_pos=s.feet.copy(), contact=s.contact.copy())

    n_ticks = int(round(scenario.duration / control_period))
    fell, fall_t = False, None
    wall0 = _time.perf_counter()
    last_progress = wall0
    stack.reset(estimate(), cmd0)
    for _ in range(n_ticks):
        est = estimate()
        command = scenario.command(est.t)
        out = stack.tick(est, command)
        s = sim.state
        for key, value in (("t", s.t), ("com_pos", s.pos.copy()), ("com_vel", s.vel.copy()),
                           ("base_quat", matrix_to_quat(s.R)), ("base_omega", s.omega.copy()),
                           ("contact", s.contact.copy()), ("foot_pos", s.feet.copy()), ("forces", s.forces.copy()),
                           ("cmd_vx", command.speed), ("phase", stack.phase)):
            rows[key].append(value)
        if sim.fallen():
            fell, fall_t = True, s.t
            if stop_on_fall:
                break
        while pending and s.t >= pending[0].time - 1e-9 and (not pending[0].in_flight or not s.contact.any()):
            push = pending.pop(0)
            sim.apply_impulse(push.impulse)
            pushes.append([s.t, *np.asarray(push.impulse, float)])
        sim.step(out.stance, out.forces, out.foot_pos, control_period)
        if progress is not None and _time.perf_counter() - last_progress > 0.5:
            progress(sim.state.t, scenario.duration)
            last_progress = _time.perf_counter()
    log = {k: np.asarray(v) for k, v in rows.items()}
    log["contact"] = log["contact"].astype(bool).reshape(-1, 2)
    log["phase"] = log["phase"].astype(int)
    log["pushes"] = np.asarray(pushes, float).reshape(-1, 4)
    return SRBRunResult(log=log, fell=fell, fall_time=fall_t, wall_time=_time.perf_counter() - wall0,
                        timings=stack.timings.as_dict(), events=list(stack.events), mpc_failures=stack.mpc_failures)
