"""Stance planner ``flat_slip``: the differentially flat SLIP QP of the paper's section II.B.

The flat outputs x(t), z(t) (CoM relative to the stance foot) are degree-N polynomials
(N = 9, Table II) written in the **Bernstein basis of normalised time** s = t / T ∈ [0, 1].
A monomial basis in seconds makes this QP so badly conditioned that solvers report it
infeasible or return wrong "optimal" points; Bernstein coefficients are control points in
metres, all of the same size, and their convex-hull property turns continuous force
constraints into a few linear rows (below).

The QP (the paper's eq. 5, with the changes listed after it)::

    min_γ  ∫_0^T ||Φ̄(t)γ - y_ref(t)||²_Q1 dt + ||Φ̄(T)γ - y_d||²_Q2 + w_u2 ∫_0^T u2_lin(t)² dt
    s.t.   Φ̄(0)γ = y_0                       (initial position, velocity, acceleration)
           ẍ(T) = 0, z̈(T) = -g               (the ground force vanishes at lift-off)
           ż(T) ≥ ε                          (the CoM leaves upward; (5c) acts on ż, not ẋ)
           μ f_z(t) ± f_x(t) ≥ 0 on [0, T]   (unilateral force inside the friction pyramid)

* y = (x, ẋ, ẍ, z, ż, z̈); Q1 = I6, Q2 = 1e6 I6 (Table II) by default.
* y_ref is the passive SLIP simulated from the touchdown state until its lift-off, and
  T is that lift-off time; y_ref is fitted by a degree-N Bernstein polynomial (least squares
  on positions and normalised velocities and accelerations), so the integral cost is the
  exact quadratic form (γ - γ_ref)ᵀ M(T) (γ - γ_ref) with M(T) = T G0 + G1 / T + G2 / T³
  built from Gram matrices of the basis on [0, 1].
* y_0 uses the passive acceleration at the given state (zero input at the start): at a
  touchdown with l = l0 that is (0, -g), the force-free contact.
* **Lift-off condition.** The paper's (5c) prints ``ẋ(T) > 0``; the condition a flight
  phase needs is on the vertical velocity, ż(T) > 0 (the paper's own eq. 9). With the
  gravity term restored in eq. (1b) (see :mod:`flatslip.core.numerics.slip`), z̈(T) = -g means the
  vertical ground force vanishes; flatslip also imposes ẍ(T) = 0, the horizontal force
  vanishing, which the friction pyramid at t = T would force anyway (f_z = 0 ⇒ f_x = 0).
* **Ground-force constraints (not in the paper).** The paper's QP leaves the friction cone
  for touchdown states off the nominal gait. The planned ground force is m (ẍ, z̈ + g), a
  polynomial of degree N - 2 in s whose Bernstein coefficients are linear in γ. Requiring the
  (degree-elevated) Bernstein coefficients of μ f_z ± f_x to be ≥ 0 guarantees the
  constraint on the whole interval, not only at collocation points (convex-hull property).
  The two end coefficients equal the end values, which the equality constraints fix to zero
  at a touchdown, so they are dropped (and the initial force is checked directly).
* **Terminal cost and hip torque (closed-loop lesson).** The lift-off x position is free by
  default (its Q2 weight is zero) and ∫u2² dt is penalised with weight ``hip_torque_weight``
  (1/(N² m² s)). On a point-foot robot u2 acts on the body as a pitch torque; with the printed
  terminal cost the planner corrects speed errors almost entirely with u2 and the body pitches
  over. u2 = m (x (z̈ + g) - z ẍ) is bilinear in γ, so the penalty uses its first-order
  expansion about the passive reference (exact where the plan equals the reference and linear
  in γ, so the problem stays a QP); the reported u2 is the exact flatness inversion. Speed is
  then regulated by foot placement, the foothold planner's job.
* **Desired lift-off state y_d.** From the command: the passive periodic gait at the
  commanded flight speed and apex (:func:`flatslip.core.numerics.slip.passive_fixed_point`) gives the
  lift-off height z_d and x_d; ẋ_d = commanded speed, ż_d = sqrt(2 g (H - z_d)) so the
  ballistic flight peaks at the commanded apex H, ẍ_d = 0, z̈_d = -g.
* **Signed speed; hopping in place.** The commanded speed is a signed forward speed with
  |v| ≤ :data:`flatslip.core.numerics.slip.SPEED_LIMIT` (1.7 m/s, the shared
  :data:`flatslip.core.types.PLANNER_SPEED_LIMIT`). The SLIP is mirror-symmetric, so a
  negative command gives the mirrored y_d (x_d and ẋ_d change sign), and at 0 m/s y_d is the
  lift-off of vertical bouncing: x_d = 0, z_d = l0, ẋ_d = 0, ż_d = sqrt(2 g (H - l0)). Nothing
  else in the QP depends on the sign.
* **Replanning.** ``plan`` accepts any stance state (l ≤ l0), not only touchdowns: the
  reference then runs from that state to its lift-off, so the MPC can replan mid-stance.
* **Fallback reference.** When the passive SLIP from the touchdown state never lifts off
  upward (it falls, or reaches l0 moving down, or is already extending at contact or after
  less than a quarter of the nominal stance), T is the
  nominal (fixed-point) stance time and y_ref the passive stance ODE integrated over [0, T].
  The QP still plans a lift-off reaching y_d; V_S is then large, which is what the foothold
  planner needs to avoid such touchdowns.

Numerics: the equality constraints are written in normalised time, so their null space
is a constant matrix; the least-squares cost restricted to it is reduced by a QR
factorisation to ||v - v*||² (identity Hessian) and the inequalities are mapped into v. The
unconstrained optimum is taken when it satisfies every inequality; otherwise DAQP solves the
well-conditioned QP and its exit flag is checked. V_S is evaluated as the residual norm
||R γ - r||², never by expanding the quadratic form (which loses all digits to cancellation
with Q2 = 1e6).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from functools import cache, lru_cache

import daqp
import numpy as np
from scipy.linalg import lapack as _lapack

from flatslip.core.errors import InvalidInputError, SolverError
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import StancePlanner
from flatslip.core.numerics.jit import (
    compiled,
    dot,
    lapack_geqrf,
    lapack_gesv,
    lapack_int,
    lapack_orgqr,
    lapack_potrf,
    matmul_into,
    matvec_into,
    timed_import,
)
from flatslip.core.numerics.qp import DenseQP
from flatslip.core.numerics.qp import daqp_quadprog as daqp_solve
from flatslip.core.numerics.slip import (
    FixedPoint,
    PassiveStance,
    SlipParams,
    check_speed,
    hermite_sample_kernel,
    liftoff_vertical_speed,
    passive_fixed_point,
    passive_stance_kernel,
    simulate_passive_stance,
)
from flatslip.core.types import GaitCommand, SagittalState, StancePlan

#: Order of the six flat-output components in Q1, Q2 and y vectors.
Y_COMPONENTS: tuple[str, ...] = ("x", "xd", "xdd", "z", "zd", "zdd")


# --------------------------------------------------------------------------------------
# Bernstein basis on [0, 1]
# --------------------------------------------------------------------------------------
@cache
def _bernstein_terms(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exponents i, n - i and binomials C(n, i) of the degree-``n`` basis (read-only, cached:
    the MPC references evaluate plans at every node)."""
    i = np.arange(n + 1)
    binom = np.array([math.comb(n, k) for k in i], dtype=float)
    out = (i, n - i, binom)
    for a in out:
        a.setflags(write=False)
    return out


def bernstein(n: int, s) -> np.ndarray:
    """Bernstein basis polynomials of degree ``n`` at ``s``: shape (len(s), n + 1)."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    i, n_i, binom = _bernstein_terms(n)
    return binom * s[:, None] ** i * (1.0 - s[:, None]) ** n_i


def difference_operator(n: int, order: int) -> np.ndarray:
    """Matrix mapping degree-``n`` Bernstein coefficients to those of the ``order``-th
    s-derivative (degree n - order): shape (n - order + 1, n + 1)."""
    d = np.eye(n + 1)
    for j in range(order):
        m = n - j
        d = m * (d[1:] - d[:-1])
    return d


def elevation_operator(n: int, r: int) -> np.ndarray:
    """Matrix raising degree-``n`` Bernstein coefficients to degree ``n + r``."""
    e = np.eye(n + 1)
    for j in range(r):
        m = n + j
        up = np.zeros((m + 2, m + 1))
        for i in range(m + 2):
            if i <= m:
                up[i, i] += 1.0 - i / (m + 1)
            if i >= 1:
                up[i, i - 1] += i / (m + 1)
        e = up @ e
    return e


@dataclass(frozen=True)
class _Basis:
    """Everything about the basis that does not depend on the problem data."""

    n: int
    fit_s: np.ndarray
    fit_pinv: np.ndarray  # (n+1, 3 n_fit): coefficients from stacked [x; T ẋ; T² ẍ] samples
    gram: tuple[np.ndarray, np.ndarray, np.ndarray]
    quad_s: np.ndarray
    quad_w: np.ndarray
    quad_b: tuple[np.ndarray, np.ndarray, np.ndarray]
    d1: np.ndarray
    d2: np.ndarray
    friction_rows: np.ndarray  # rows on the degree-(n-2) coefficients (elevated), interior only
    eq_normal: np.ndarray  # (8, 2(n+1)) normalised equality rows
    eq_pinv: np.ndarray  # (2(n+1), 8) minimum-norm particular solution map
    null: np.ndarray  # (2(n+1), 2(n+1) - 8) orthonormal null-space basis


@lru_cache(maxsize=8)
def _basis(n: int, elevation: int) -> _Basis:
    if n < 5:
        raise InvalidInputError(f"flat_slip: polynomial degree must be at least 5 (8 equality constraints), got {n}")
    n_fit = 3 * n
    k = np.arange(n_fit)
    fit_s = 0.5 - 0.5 * np.cos(np.pi * (k + 0.5) / n_fit)  # Chebyshev nodes on [0, 1]
    b0 = bernstein(n, fit_s)
    d1 = difference_operator(n, 1)
    d2 = difference_operator(n, 2)
    b1 = bernstein(n - 1, fit_s) @ d1
    b2 = bernstein(n - 2, fit_s) @ d2
    fit_pinv = np.linalg.pinv(np.vstack([b0, b1, b2]))

    gs, gw = np.polynomial.legendre.leggauss(n + 2)
    gs = 0.5 * (gs + 1.0)
    gw = 0.5 * gw
    g_b = [bernstein(n, gs), bernstein(n - 1, gs) @ d1, bernstein(n - 2, gs) @ d2]
    gram = tuple((b.T * gw) @ b for b in g_b)

    # The linearised u2 penalty integrand has degree <= 4n - 4: Gauss with 2n - 1 nodes is exact.
    qs, qw = np.polynomial.legendre.leggauss(2 * n - 1)
    qs = 0.5 * (qs + 1.0)
    qw = 0.5 * qw
    quad_b = (bernstein(n, qs), bernstein(n - 1, qs) @ d1, bernstein(n - 2, qs) @ d2)

    elev = elevation_operator(n - 2, elevation)
    friction_rows = (elev @ d2)[1:-1]

    nc = n + 1
    e0 = bernstein(n, [0.0])[0]
    rows = []
    for axis in range(2):
        for r in (e0, (bernstein(n - 1, [0.0]) @ d1)[0], (bernstein(n - 2, [0.0]) @ d2)[0]):
            row = np.zeros(2 * nc)
            row[axis * nc:(axis + 1) * nc] = r
            rows.append(row)
    for axis in range(2):
        row = np.zeros(2 * nc)
        row[axis * nc:(axis + 1) * nc] = (bernstein(n - 2, [1.0]) @ d2)[0]
        rows.append(row)
    eq = np.array(rows)
    q, _ = np.linalg.qr(eq.T, mode="complete")
    null = q[:, eq.shape[0]:]
    eq_pinv = np.linalg.pinv(eq)
    return _Basis(n, fit_s, fit_pinv, gram, qs, qw, quad_b, d1, d2, friction_rows, eq, eq_pinv, null)


# --------------------------------------------------------------------------------------
# The planner
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Solution:
    gamma: np.ndarray  # (2, n+1) Bernstein coefficients of x and z in m
    duration: float
    value: float
    fallback: bool
    target: SagittalState
    qp_status: str


class FlatSlipPlanner(StancePlanner):
    """Differentially flat SLIP stance planner (QP over Bernstein coefficients).

    Args:
        robot: Robot model (mass, nominal CoM height and friction are read from it when given).
        stiffness: Leg stiffness k in N/m (default from :meth:`SlipParams.from_robot`).
        rest_length: Leg rest length l0 in m (same).
        params: A full :class:`SlipParams` (overrides the three above).
        degree: Polynomial degree N of the flat outputs (Table II: 9).
        q1: Running weight Q1: a scalar or the 6 diagonal entries over (x, ẋ, ẍ, z, ż, z̈).
        q2: Terminal weight Q2: a scalar or the 6 diagonal entries (Table II: 1e6).
        free_liftoff_x: Zero the terminal weight on x (the lift-off position is free).
        hip_torque_weight: Weight w_u2 of ∫u2² dt in 1/(N² m² s) (0 disables the penalty).
        mu: Friction coefficient of the pyramid (default: robot.mu or 0.6).
        friction: Impose the ground-force constraints (False gives the paper's QP).
        friction_elevation: Degree elevation of the force polynomial for its Bernstein rows
            (tighter hull, more rows).
        min_liftoff_speed: ε in ż(T) ≥ ε, m/s.
        n_samples: Samples in a returned :class:`StancePlan`.
        dt: Step of the passive-stance RK4 integration, s.
    """

    capabilities = frozenset({"deterministic"})

    def __init__(
        self,
        robot=None,
        stiffness: float | None = None,
        rest_length: float | None = None,
        params: SlipParams | None = None,
        degree: int = 9,
        q1=1.0,
        q2=1e6,
        free_liftoff_x: bool = True,
        hip_torque_weight: float = 10.0,
        mu: float | None = None,
        friction: bool = True,
        friction_elevation: int = 4,
        min_liftoff_speed: float = 1e-3,
        n_samples: int = 51,
        dt: float = 0.005,
    ):
        self.robot = robot
        self.params = params or SlipParams.from_robot(robot, stiffness=stiffness, rest_length=rest_length)
        if mu is None:
            mu = float(getattr(robot, "mu", 0.6)) if robot is not None else 0.6
        if not (mu > 0 and math.isfinite(mu)):
            raise InvalidInputError(f"flat_slip: mu must be a positive friction coefficient, got {mu!r}")
        self.mu = float(mu)
        self.degree = int(degree)
        self.q1 = self._weights("q1", q1)
        q2w = self._weights("q2", q2)
        if free_liftoff_x:
            q2w[0] = 0.0
        self.q2 = q2w
        if not (hip_torque_weight >= 0 and math.isfinite(hip_torque_weight)):
            raise InvalidInputError(f"flat_slip: hip_torque_weight must be >= 0, got {hip_torque_weight!r}")
        self.hip_torque_weight = float(hip_torque_weight)
        self.friction = bool(friction)
        self.min_liftoff_speed = float(min_liftoff_speed)
        self.n_samples = int(n_samples)
        if self.n_samples < 2:
            raise InvalidInputError(f"flat_slip: n_samples must be >= 2, got {n_samples!r}")
        self.dt = float(dt)
        self.basis = _basis(self.degree, int(friction_elevation))
        self._fixed_points: OrderedDict[tuple[float, float], FixedPoint | None] = OrderedDict()
        self._targets: dict[tuple[float, float], SagittalState] = {}
        self._precompute()

    def _precompute(self) -> None:
        """Problem structure that does not depend on the touchdown state."""
        nb = self.basis
        nc = nb.n + 1
        self._running_axes = [a for a in range(2) if np.any(self.q1[3 * a:3 * a + 3])]
        # Terminal terms on x, ẋ, z, ż (the accelerations at T are equality constraints).
        self._terminal_terms = [
            (axis, order, math.sqrt(self.q2[3 * axis + order]))
            for axis in range(2) for order in (0, 1) if self.q2[3 * axis + order] > 0
        ]
        n_quad = len(nb.quad_w) if self.hip_torque_weight > 0 else 0
        self._n_rows = nc * len(self._running_axes) + len(self._terminal_terms) + n_quad
        rows = []
        h_unit = []
        if self.friction:
            fr = nb.friction_rows
            rows += [np.hstack([-fr, self.mu * fr]), np.hstack([fr, self.mu * fr])]
            h_unit += [np.full(fr.shape[0], -self.mu * self.params.gravity)] * 2
        zrow = np.zeros((1, 2 * nc))
        zrow[0, nc:] = nb.d1[-1]
        rows.append(zrow)
        h_unit.append(np.zeros(1))
        self._ineq_G = np.vstack(rows)
        self._ineq_GZ = self._ineq_G @ nb.null
        self._ineq_h_unit = np.concatenate(h_unit)
        self._eye = np.eye(nb.null.shape[1])
        self._sense = np.zeros(self._ineq_G.shape[0], dtype=np.intc)
        self._upper = None  # DAQP's upper bounds (1e30: none), built at the first constrained solve
        # The constant arguments of _value_kernel, C-contiguous (copies: the values are the same),
        # and the buffers it writes (R, r, γ_p, Rf⁻¹, v*, Gv, hv, γ; reused by every solve, so a
        # planner is not to be shared between threads).
        c = np.ascontiguousarray
        terminal = np.array([(a, o, sw) for a, o, sw in self._terminal_terms], dtype=float).reshape(-1, 3)
        self._kernel_args = (
            c(nb.fit_s), c(nb.fit_pinv), c(nb.gram[0]), c(nb.gram[1]), c(nb.gram[2]), c(self.q1),
            np.array(self._running_axes, dtype=np.int64), terminal, c(nb.d1[-1]), c(nb.quad_b[0]),
            c(nb.quad_b[2]), c(nb.quad_w), self.hip_torque_weight, c(nb.eq_pinv), c(nb.null), c(self._ineq_G),
            c(self._ineq_GZ), c(self._ineq_h_unit), self.min_liftoff_speed, int(self._n_rows), 2.0, 4.0,
        )
        binoms = tuple(np.array(_bernstein_terms(d)[2], dtype=float) for d in (nb.n, nb.n - 1, nb.n - 2))
        self._eval_args = (*binoms, c(nb.d1), c(nb.d2), 2.0)
        n_var, n_null, n_ineq = 2 * nc, nb.null.shape[1], self._ineq_G.shape[0]
        self._kernel_buffers = (np.zeros((self._n_rows, n_var)), np.zeros(self._n_rows), np.zeros(n_var),
                                np.zeros((n_null, n_null)), np.zeros(n_null), np.zeros((n_ineq, n_null)),
                                np.zeros(n_ineq), np.zeros(n_var))
        # The foothold search's constrained QPs, solved inside the compiled search (search_compiled).
        # min ||v - v*||² s.t. Gv v >= hv as a DenseQP (rows' lower bounds; upper bounds and the
        # variables' bounds unbounded), solved by the kernel (DenseQP.kernel_buffers).
        self._search_qp = DenseQP(n_null, 0, n_ineq)
        # What the kernel writes: the arrays daqp reads (P, q, C = the rows, upper and lower = the
        # variables' bounds, then the rows', the flags), which a copy of the DenseQP keeps as such.
        self._search_qp_arrays = self._search_qp.daqp_buffers
        self._no_search_qp = (np.zeros(3, dtype=np.int64), np.zeros(n_null), np.zeros(1, dtype=np.int32))

    @staticmethod
    def _weights(name: str, w) -> np.ndarray:
        arr = np.asarray(w, dtype=float)
        if arr.ndim == 0:
            arr = np.full(6, float(arr))
        if arr.shape != (6,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise InvalidInputError(
                f"flat_slip: {name} must be a non-negative scalar or 6 diagonal weights over "
                f"{Y_COMPONENTS}, got {w!r}"
            )
        return arr.copy()

    # -- the command --------------------------------------------------------------------
    def nominal(self, command: GaitCommand) -> FixedPoint | None:
        """The passive periodic gait at the command (cached), or ``None`` if none exists."""
        key = (float(command.speed), float(command.apex_height))
        if key in self._fixed_points:
            self._fixed_points.move_to_end(key)
            return self._fixed_points[key]
        try:
            fp = passive_fixed_point(key[0], key[1], self.params, dt=self.dt)
        except (SolverError, InvalidInputError):
            fp = None
        self._fixed_points[key] = fp
        if len(self._fixed_points) > 128:
            self._fixed_points.popitem(last=False)
        return fp

    def nominal_touchdown_angle(self, command: GaitCommand) -> float | None:
        """Touchdown angle of the passive periodic gait at ``command``, rad (``None``: none exists)."""
        fp = self.nominal(command)
        return fp.touchdown_angle if fp is not None else None

    def nominal_stance_time(self, command: GaitCommand) -> float:
        """Stance time of the nominal gait, s (the vertical-bounce half period if none)."""
        fp = self.nominal(command)
        if fp is not None:
            return fp.stance_time
        return math.pi * math.sqrt(self.params.mass / self.params.stiffness)

    def target(self, command: GaitCommand) -> SagittalState:
        """Desired lift-off state y_d for ``command`` (relative to the stance foot).

        Raises:
            InvalidInputError: For a commanded speed outside |v| ≤ SPEED_LIMIT, a non-positive
                apex, or an apex below the lift-off height.
        """
        key = (command.speed, command.apex_height)
        hit = self._targets.get(key)
        if hit is not None:
            return hit
        v = check_speed(command.speed, "flat_slip", "command.speed")
        h = float(command.apex_height)
        if not (math.isfinite(h) and h > 0):
            raise InvalidInputError(f"flat_slip: command.apex_height must be positive (m), got {h!r}")
        out = self._target(command, v, h)
        # A pure function of the command (and of the parameters, fixed at construction), asked
        # for at every V_S evaluation of the foothold search: kept for the last few commands.
        if len(self._targets) >= 64:
            self._targets.pop(next(iter(self._targets)))
        self._targets[key] = out
        return out

    def _target(self, command: GaitCommand, v: float, h: float) -> SagittalState:
        fp = self.nominal(command)
        if fp is not None:
            x_d, z_d = fp.liftoff.x, fp.liftoff.z
        else:
            # No passive gait: lift off at the angle whose stance sweep covers v T_s (Raibert).
            l0 = self.params.rest_length
            angle = math.asin(max(-0.5, min(0.5, 0.5 * v * self.nominal_stance_time(command) / l0)))
            x_d, z_d = l0 * math.sin(angle), l0 * math.cos(angle)
        zd_d = liftoff_vertical_speed(h, z_d, self.params.gravity)
        return SagittalState(x=x_d, z=z_d, xd=v, zd=zd_d)

    # -- reference ----------------------------------------------------------------------
    def reference(self, touchdown: SagittalState, command: GaitCommand) -> tuple[PassiveStance, bool]:
        """The passive reference from ``touchdown`` and whether it is the fallback one."""
        t_nom = self.nominal_stance_time(command)
        stance = simulate_passive_stance(touchdown, self.params, dt=self.dt, t_max=3.0 * t_nom)
        # A touchdown (l = l0) that lifts off again almost at once is a grazing contact, not a
        # stance; a mid-stance state (replanning) may legitimately have little stance left.
        at_touchdown = math.hypot(touchdown.x, touchdown.z) >= self.params.rest_length * (1 - 1e-6)
        if stance.valid and (stance.duration >= 0.25 * t_nom or not at_touchdown):
            return stance, False
        return simulate_passive_stance(touchdown, self.params, dt=self.dt, t_end=t_nom), True

    # -- the QP -------------------------------------------------------------------------
    def _check_state(self, touchdown: SagittalState) -> SagittalState:
        if not isinstance(touchdown, SagittalState):
            try:
                touchdown = SagittalState(*np.asarray(touchdown, dtype=float).reshape(4))
            except Exception as exc:  # noqa: BLE001
                raise InvalidInputError(
                    f"flat_slip: touchdown must be a SagittalState or (x, z, xd, zd), got {touchdown!r}"
                ) from exc
        isfinite = math.isfinite
        if not (isfinite(touchdown.x) and isfinite(touchdown.z) and isfinite(touchdown.xd) and isfinite(touchdown.zd)):
            raise InvalidInputError(f"flat_slip: touchdown state must be finite, got {touchdown.as_array()}")
        if touchdown.z <= 0.0:
            raise InvalidInputError(f"flat_slip: the CoM must be above the foot (z > 0), got z = {touchdown.z}")
        if math.hypot(touchdown.x, touchdown.z) > self.params.rest_length * (1 + 1e-6):
            raise InvalidInputError(
                f"flat_slip: the leg from foot to CoM is {math.hypot(touchdown.x, touchdown.z):.4f} m, longer "
                f"than the rest length l0 = {self.params.rest_length:.4f} m: not a stance state"
            )
        return touchdown

    def _solve(self, touchdown: SagittalState, command: GaitCommand) -> _Solution:
        """The stance QP from ``touchdown``: the compiled path (:func:`_value_kernel`), the same
        bits as :meth:`_solve_reference`, which runs instead when :meth:`reference` is replaced
        (the kernel integrates the passive reference itself)."""
        reference = self.reference
        if getattr(reference, "__func__", None) is not FlatSlipPlanner.reference or reference.__self__ is not self:
            return self._solve_reference(touchdown, command)
        T, fallback, value, status, target = self._solve_compiled(touchdown, command)
        return _Solution(self._kernel_buffers[7].reshape(2, self.basis.n + 1).copy(), T, value, fallback, target,
                         status)

    def _solve_compiled(self, touchdown: SagittalState, command: GaitCommand) -> tuple:
        """:meth:`_solve`'s compiled path without its :class:`_Solution`: (T, fallback, V_S,
        QP status, target), γ left in the last kernel buffer (what :meth:`value` needs, at every
        evaluation of the foothold search)."""
        touchdown = self._check_state(touchdown)
        target = self.target(command)
        a0 = _passive_acc(touchdown, self.params)
        self._check_initial_force(a0)
        t_nom = self.nominal_stance_time(command)
        p = self.params
        # The reference's test of a grazing touchdown (FlatSlipPlanner.reference), in Python's hypot.
        at_touchdown = math.hypot(touchdown.x, touchdown.z) >= p.rest_length * (1 - 1e-6)
        buf = self._kernel_buffers
        T, fallback, violated, value, _ = _value_kernel(
            False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.friction, self.mu,
            touchdown.x, touchdown.z, touchdown.xd, touchdown.zd, a0[0], a0[1], target.x, target.xd, target.z,
            target.zd, float(t_nom), at_touchdown, self.dt, p.stiffness / p.mass, p.stiffness, p.rest_length, p.mass,
            p.gravity, *self._kernel_args, *buf, *self._search_qp_arrays, *self._no_search_qp)
        R, r, gamma_p, Rf_inv, v_star, Gv, hv, gamma = buf
        status = "unconstrained"
        if violated:
            v, status = self._solve_constrained(touchdown, command, Gv, hv, v_star)
            value = _finish_into(gamma_p, self._kernel_args[14], Rf_inv, np.ascontiguousarray(v, dtype=float), R, r,
                                 gamma)
        return T, fallback, float(value), status, target

    def _solve_reference(self, touchdown: SagittalState, command: GaitCommand) -> _Solution:
        """:meth:`_solve` in numpy (the reference the compiled path is checked against)."""
        touchdown = self._check_state(touchdown)
        target = self.target(command)
        ref, fallback = self.reference(touchdown, command)
        T = ref.duration
        c_ref2 = self._fit_reference(ref, T)
        R, r = self._cost_rows(c_ref2, T, target)
        a0 = _passive_acc(touchdown, self.params)
        gamma_p, Rf_inv, v_star = self._reduce_equalities(touchdown, a0, T, R, r)
        v, status = self._enforce_inequalities(touchdown, command, a0, T, gamma_p, Rf_inv, v_star)
        gamma = gamma_p + self.basis.null @ (Rf_inv @ v)
        res = R @ gamma - r
        value = float(res @ res)
        return _Solution(gamma.reshape(2, self.basis.n + 1), T, value, fallback, target, status)

    def _fit_reference(self, ref, T: float) -> np.ndarray:
        """Bernstein coefficients (n+1, 2) of the reference stance in normalised time (columns x,
        z), fitted to its positions, T·velocities and T²·accelerations."""
        nb = self.basis
        samples, acc = ref.sample(nb.fit_s * T)
        rhs = np.concatenate([samples[:, :2], T * samples[:, 2:], (T * T) * acc], axis=0)
        return nb.fit_pinv @ rhs

    def _cost_rows(self, c_ref2: np.ndarray, T: float, target: SagittalState) -> tuple[np.ndarray, np.ndarray]:
        """The cost as a least-squares residual R γ − r: running cost, terminal cost and the
        hip-torque penalty linearised about the reference."""
        p = self.params
        nb = self.basis
        nc = nb.n + 1
        g = p.gravity
        m = p.mass
        c_ref = c_ref2.T.reshape(-1)
        R = np.zeros((self._n_rows, 2 * nc))
        r = np.zeros(self._n_rows)
        row = 0
        # Running cost: per axis M = T (q_p G0 + q_v G1 / T² + q_a G2 / T⁴) = L Lᵀ.
        g0, g1, g2 = nb.gram
        lts = {}
        for axis in self._running_axes:
            w = self.q1[3 * axis:3 * axis + 3]
            key = (w[0], w[1], w[2])
            if key not in lts:
                lts[key] = np.linalg.cholesky(T * (w[0] * g0 + (w[1] / T**2) * g1 + (w[2] / T**4) * g2)).T
            lt = lts[key]
            sl = slice(axis * nc, (axis + 1) * nc)
            R[row:row + nc, sl] = lt
            r[row:row + nc] = lt @ c_ref[sl]
            row += nc
        # Terminal cost on the weighted components not fixed by equalities (ẍ(T), z̈(T) are).
        y_d = (target.x, target.xd, 0.0, target.z, target.zd, -g)
        for axis, order, sw in self._terminal_terms:
            sl = slice(axis * nc, (axis + 1) * nc)
            if order == 0:
                R[row, axis * nc + nc - 1] = sw
            else:
                R[row, sl] = (sw / T) * nb.d1[-1]
            r[row] = sw * y_d[3 * axis + order]
            row += 1
        # Hip-torque penalty, linearised about the reference.
        if self.hip_torque_weight > 0:
            qb0, _, qb2 = nb.quad_b
            ref_q = qb0 @ c_ref2
            acc_q = (qb2 @ c_ref2) / T**2
            xr, zr = ref_q[:, 0], ref_q[:, 1]
            xddr, zddr = acc_q[:, 0], acc_q[:, 1]
            u2r = m * (xr * (zddr + g) - zr * xddr)
            sw = np.sqrt(self.hip_torque_weight * T * nb.quad_w) * m
            nq = len(sw)
            jx = (sw * (zddr + g))[:, None] * qb0 - (sw * zr / T**2)[:, None] * qb2
            jz = (sw * xr / T**2)[:, None] * qb2 - (sw * xddr)[:, None] * qb0
            R[row:row + nq, :nc] = jx
            R[row:row + nq, nc:] = jz
            r[row:row + nq] = jx @ c_ref[:nc] + jz @ c_ref[nc:] - (sw / m) * u2r
            row += nq
        return R, r

    def _reduce_equalities(self, touchdown: SagittalState, a0: tuple[float, float], T: float, R: np.ndarray,
                           r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The equalities (x, T ẋ, T² ẍ at 0 per axis; T² ẍ, T² z̈ at T) eliminated: γ = γ_p + Z w
        with w = Rf⁻¹ v. Returns (γ_p, Rf⁻¹, the unconstrained optimum v*)."""
        nb = self.basis
        g = self.params.gravity
        a0x, a0z = a0
        e_vec = np.array([
            touchdown.x, T * touchdown.xd, T * T * a0x,
            touchdown.z, T * touchdown.zd, T * T * a0z,
            0.0, -g * T * T,
        ])
        gamma_p = nb.eq_pinv @ e_vec
        RZ = R @ nb.null
        rt = r - R @ gamma_p
        Qf, Rf = _qr_reduced(RZ)
        return gamma_p, np.linalg.inv(Rf), Qf.T @ rt

    def _enforce_inequalities(self, touchdown: SagittalState, command: GaitCommand, a0: tuple[float, float],
                              T: float, gamma_p: np.ndarray, Rf_inv: np.ndarray,
                              v_star: np.ndarray) -> tuple[np.ndarray, str]:
        """The ground-force and lift-off inequalities G γ >= h (G independent of T), in
        v = Rf w: (G Z Rf⁻¹) v >= h - G γ_p; DAQP only when v* violates one. Returns (v, status)."""
        self._check_initial_force(a0)
        h = self._ineq_h_unit * (T * T)
        h[-1] = self.min_liftoff_speed * T
        Gv = self._ineq_GZ @ Rf_inv
        hv = h - self._ineq_G @ gamma_p
        if not np.any(Gv @ v_star < hv - 1e-12 * (1.0 + np.abs(hv))):
            return v_star, "unconstrained"
        return self._solve_constrained(touchdown, command, Gv, hv, v_star)

    def _check_initial_force(self, a0: tuple[float, float]) -> None:
        """Raise :class:`SolverError` when the ground force at the start (the passive
        acceleration ``a0``, m/s²) is outside the friction pyramid."""
        m, g = self.params.mass, self.params.gravity
        a0x, a0z = a0
        if self.friction:
            f0x, f0z = m * a0x, m * (a0z + g)
            if abs(f0x) > self.mu * f0z + 1e-9 * m * g:
                raise SolverError(
                    f"flat_slip: the ground force at the initial state ({f0x:.2f}, {f0z:.2f}) N is already "
                    f"outside the friction pyramid (mu = {self.mu}); no plan from this state is executable"
                )

    def _solve_constrained(self, touchdown: SagittalState, command: GaitCommand, Gv: np.ndarray, hv: np.ndarray,
                           v_star: np.ndarray) -> tuple[np.ndarray, str]:
        """DAQP on min ‖v − v*‖² s.t. Gv v >= hv (rows normalised). Returns (v, "optimal")."""
        norms = np.sqrt(np.einsum("ij,ij->i", Gv, Gv))
        norms[norms == 0] = 1.0
        A = Gv / norms[:, None]
        lower = hv / norms
        upper = self._upper
        if upper is None or upper.shape != lower.shape:
            upper = self._upper = np.full_like(lower, 1e30)  # read-only for DAQP: kept
        v_opt, _, exitflag, _ = daqp.solve(self._eye, -v_star, A, upper, lower, self._sense)
        if exitflag != 1:
            reason = {-1: "infeasible", -2: "cycling", -3: "unbounded", -4: "iteration limit",
                      -5: "non-convex", -6: "initial working set overdetermined"}.get(exitflag, f"exit flag {exitflag}")
            raise SolverError(
                f"flat_slip: the stance QP from touchdown {touchdown} toward speed {command.speed} m/s, apex "
                f"{command.apex_height} m is {reason} (DAQP); the ground-force constraints (mu = {self.mu}) or "
                f"the lift-off condition cannot be met from this state"
            )
        return np.asarray(v_opt), "optimal"

    # -- public API ---------------------------------------------------------------------
    def value(self, touchdown: SagittalState, command: GaitCommand) -> float:
        """V_S of the plan from ``touchdown`` (``inf`` when the QP is infeasible)."""
        reference = self.reference
        try:
            if getattr(reference, "__func__", None) is FlatSlipPlanner.reference and reference.__self__ is self:
                return self._solve_compiled(touchdown, command)[2]
            return self._solve(touchdown, command).value
        except SolverError:
            return float("inf")

    def search_compiled(self, height: float, ve: float, vz: float, lo: float, hi: float, xatol: float,
                        guess: float, command: GaitCommand) -> tuple[float, float, int] | None:
        """The touchdown angle in [lo, hi] (rad) minimising V_S after a ballistic flight at
        ``height`` (m above the ground) with forward and vertical speeds ``ve``, ``vz`` (m/s),
        to ``xatol`` (rad), in one compiled call (:func:`_value_kernel`'s search): (angle, cost, V_S
        evaluations), the cost 1e9 (1 + |angle - guess|) where no feasible touchdown was found
        (the penalty of :meth:`FlatSlipValuePlanner.search`). None when the compiled path does not
        apply (:meth:`reference` replaced, or a daqp release whose C structures are unknown);
        then the caller searches with :meth:`value`.

        Why (issue 15): a search is 8-9 V_S evaluations, and through scipy's ``minimize_scalar``
        and :meth:`value` each cost about 100 µs, of which the compiled V_S is 25 and the rest
        Python (the minimiser's steps, the touchdown state, the checks, the constrained QP through
        ``daqp.solve``). The minimiser's steps are Brent's, not scipy's code, so the optimum agrees
        with scipy's within about ``xatol``, not bit for bit; the QP's row norms are sequential
        sums (numpy's einsum sums in SIMD lanes), so V_S can differ from :meth:`value`'s in the
        last bits. tests/test_planners.py compares the two searches."""
        reference = self.reference
        if getattr(reference, "__func__", None) is not FlatSlipPlanner.reference or reference.__self__ is not self:
            return None
        value = self.value  # what the scipy search minimises: a replaced value() is searched there
        if getattr(value, "__func__", None) is not FlatSlipPlanner.value or value.__self__ is not self:
            return None
        kernel = self._search_qp.kernel_buffers()
        if kernel is None:  # not daqp's C entry point, or DenseQP.solve replaced (a recording)
            return None
        target = self.target(command)
        p = self.params
        angle, _, _, cost, n_eval = _value_kernel(
            True, float(lo), float(hi), float(xatol), float(guess), float(height), float(ve), float(vz),
            self.friction, self.mu, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, target.x, target.xd, target.z, target.zd,
            float(self.nominal_stance_time(command)), False, self.dt, 0.0, p.stiffness, p.rest_length, p.mass,
            p.gravity, *self._kernel_args, *self._kernel_buffers, *self._search_qp_arrays, *kernel)
        return angle, cost, int(n_eval)

    def solve_info(self, touchdown: SagittalState, command: GaitCommand) -> dict:
        """Diagnostics of one solve: value, duration, whether the fallback reference was
        used, and the QP status ("unconstrained" when no inequality was active)."""
        sol = self._solve(touchdown, command)
        return {"value": sol.value, "duration": sol.duration, "fallback": sol.fallback, "qp_status": sol.qp_status}

    def plan(self, touchdown: SagittalState, command: GaitCommand) -> StancePlan:
        sol = self._solve(touchdown, command)
        T = sol.duration
        # The samples, the ground force and the inputs in one call: _eval_kernel's ``full``, the
        # bits of np.linspace(0, T, n_samples), _eval, ground_force and flat_inputs.
        t = np.empty(self.n_samples)
        p = self.params
        out = _eval_kernel(np.ascontiguousarray(sol.gamma, dtype=float), float(T), t, *self._eval_args, False, True,
                           p.mass, p.gravity, p.stiffness,
                           p.rest_length)
        pos, vel, acc, force = out[0], out[1], out[2], out[3]
        u1, u2 = out[4, :, 0], out[4, :, 1]
        lo = SagittalState(float(pos[-1, 0]), float(pos[-1, 1]), float(vel[-1, 0]), float(vel[-1, 1]))
        return StancePlan(
            duration=T, t=t, x=pos[:, 0], z=pos[:, 1], xd=vel[:, 0], zd=vel[:, 1], xdd=acc[:, 0], zdd=acc[:, 1],
            u1=u1, u2=u2, force=force, liftoff=lo, target=sol.target, value=sol.value,
            coefficients=sol.gamma.copy(),
        )

    def _eval(self, gamma: np.ndarray, T: float, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations (k, 2) of the plan ``gamma`` (2, n+1) of
        duration ``T`` at times ``t`` (k,), s: compiled (:func:`_eval_kernel`), the bits of
        :meth:`_eval_reference`."""
        out = _eval_kernel(np.ascontiguousarray(gamma, dtype=float), float(T),
                           np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=float)).reshape(-1)),
                           *self._eval_args, False, False, 0.0, 0.0, 0.0, 0.0)
        return out[0], out[1], out[2]

    def _eval_reference(self, gamma: np.ndarray, T: float, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_eval` in numpy."""
        n = self.basis.n
        s = np.clip(np.atleast_1d(np.asarray(t, dtype=float)) / T, 0.0, 1.0)
        b0 = bernstein(n, s)
        b1 = bernstein(n - 1, s) @ self.basis.d1
        b2 = bernstein(n - 2, s) @ self.basis.d2
        pos = b0 @ gamma.T
        vel = (b1 @ gamma.T) / T
        acc = (b2 @ gamma.T) / T**2
        return pos, vel, acc

    def evaluate(self, plan: StancePlan, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pos, vel, acc = self.evaluate_many(plan, (float(t),))
        return pos[0], vel[0], acc[0]

    def evaluate_many(self, plan: StancePlan, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`evaluate` at each of ``times`` (k,), s, in one call: positions, velocities and
        accelerations (k, 2) each, row j the bits of ``evaluate(plan, times[j])`` (each time is
        evaluated as its own one-row product). The MPC references ask for every node of a
        predicted stance at once (:meth:`LocomotionStack.build_problem`)."""
        coeffs = plan.coefficients
        if not (type(coeffs) is np.ndarray and coeffs.dtype == np.float64 and coeffs.flags.c_contiguous):
            coeffs = np.ascontiguousarray(coeffs, dtype=float)
        if coeffs.shape != (2, self.basis.n + 1):
            raise InvalidInputError(
                f"flat_slip: plan.coefficients must have shape (2, {self.basis.n + 1}) (Bernstein coefficients "
                f"of x and z from this planner's degree {self.basis.n}), got {coeffs.shape}"
            )
        out = _eval_kernel(coeffs, float(plan.duration), np.array(times, dtype=float).reshape(-1), *self._eval_args,
                           True, False, 0.0, 0.0, 0.0, 0.0)
        return out[0], out[1], out[2]


def _qr_reduced(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.linalg.qr(a)`` (reduced, a (m, n) with m >= n) through the same LAPACK routines
    (geqrf, orgqr) called directly: half of np.linalg.qr's cost at the planner's 20 x 8, the
    same factors (a test checks it)."""
    m, n = a.shape
    if m < n:
        return np.linalg.qr(a)
    qr, tau, _, info = _lapack.dgeqrf(a)
    if info != 0:
        return np.linalg.qr(a)
    q, _, info = _lapack.dorgqr(qr[:, :n], tau)
    if info != 0:
        return np.linalg.qr(a)
    # C order as numpy returns it, so that products with Q take the same BLAS path.
    return np.ascontiguousarray(q), np.triu(qr[:n])



# --------------------------------------------------------------------------------------
# Compiled V_S: the cost rows, the equality reduction and the inequality test in one call
# --------------------------------------------------------------------------------------
# The foothold search evaluates V_S 8-9 times per search, and each evaluation was ~60 numpy
# calls on arrays of 10-40 entries: the interpreter, not the arithmetic, was the cost.
# _value_kernel does what _fit_reference, _cost_rows, _reduce_equalities and the test of
# _enforce_inequalities do, operation for operation: element-wise IEEE operations in the same
# order (no fastmath), matrix products through BLAS (numba's ``@`` calls the dgemm/dgemv of
# scipy's OpenBLAS, the same routines numpy calls, with the operands in the same memory layout),
# QR through geqrf/orgqr, the inverse through gesv with the identity (as np.linalg.inv), the
# Cholesky factor through potrf on the lower triangle (as np.linalg.cholesky), and T**2, T**4
# through libm's pow as Python's ``**`` does. tests/test_fast_paths.py checks the bits against
# the Python methods, which stay as the reference.
_F1 = "float64[::1]"
_F2 = "float64[:, ::1]"

with timed_import(__name__):

    @compiled(f"float64[:, :, ::1]({_F2}, float64, {_F1}, {_F1}, {_F1}, {_F1}, {_F2}, {_F2}, float64, boolean, "
              f"boolean, float64, float64, float64, float64)")
    def _eval_kernel(gamma, T, t, binom0, binom1, binom2, d1, d2, two, per_row, full, mass, g, k_leg,
                     l0):  # pragma: no cover - compiled
        """FlatSlipPlanner._eval_reference: (3, k, 2) = positions, velocities, accelerations at
        ``t`` (k,) of the plan ``gamma`` (2, n+1) of duration ``T``. The Bernstein terms as in
        :func:`bernstein` ((C(n, i) s^i) (1 - s)^(n-i), libm's pow), the products through BLAS
        in numpy's layouts (γᵀ is a transposed view), T**2 through libm's pow. ``per_row``: each
        time as its own one-row product (BLAS's vector calls, as numpy makes them for one time:
        the bits of ``_eval_reference`` at each time alone, which a (k, ·) product does not give).

        ``full`` (FlatSlipPlanner.plan): ``t`` is written first, np.linspace(0, T, k)'s numbers
        (j (T / (k - 1)) + 0.0, the last T), and the output is (5, k, 2): positions, velocities,
        accelerations, the ground force (ground_force: m (ẍ, z̈ + g)) and the inputs (u1, u2)
        (flat_inputs; ``mass``, gravity ``g``, stiffness ``k_leg``, rest length ``l0``), numpy's
        element-wise operations of those functions in their order (so their bits)."""
        k = t.shape[0]
        if full:
            if k > 1:
                step = T / (k - 1)
                for j in range(k):
                    t[j] = j * step + 0.0
                t[k - 1] = T
            elif k == 1:
                t[0] = 0.0
        n = binom0.shape[0] - 1
        s = np.empty(k)
        for j in range(k):
            s[j] = min(max(t[j] / T, 0.0), 1.0)
        b0 = np.empty((k, n + 1))
        b1 = np.empty((k, n))
        b2 = np.empty((k, n - 1))
        # The powers s^i and (1 - s)^i (i = 0..n) once per time: the three degrees share them
        # (the same pow calls, so the same bits), a third of the pow calls of one per term,
        # which were most of the kernel's time.
        ps = np.empty(n + 1)
        pr = np.empty(n + 1)
        for j in range(k):
            sj = s[j]
            rj = 1.0 - sj
            for i in range(n + 1):
                ps[i] = math.pow(sj, float(i))
                pr[i] = math.pow(rj, float(i))
            for i in range(n + 1):
                b0[j, i] = binom0[i] * ps[i] * pr[n - i]
            for i in range(n):
                b1[j, i] = binom1[i] * ps[i] * pr[n - 1 - i]
            for i in range(n - 1):
                b2[j, i] = binom2[i] * ps[i] * pr[n - 2 - i]
        out = np.empty((5 if full else 3, k, 2))
        vel = np.empty((k, 2))
        acc = np.empty((k, 2))
        rows = k if per_row else 1
        m = 1 if per_row else k
        r0 = np.empty((m, n + 1))
        r1 = np.empty((m, n))
        r2 = np.empty((m, n - 1))
        b1d = np.empty((m, n + 1))
        b2d = np.empty((m, n + 1))
        o0 = np.empty((m, 2))
        o1 = np.empty((m, 2))
        o2 = np.empty((m, 2))
        for q in range(rows):
            for j in range(m):
                for i in range(n + 1):
                    r0[j, i] = b0[q + j, i]
                for i in range(n):
                    r1[j, i] = b1[q + j, i]
                for i in range(n - 1):
                    r2[j, i] = b2[q + j, i]
            # γᵀ as the transposed operand: numba's ``b0 @ gamma.T``, the same BLAS call (jit.matmul_into).
            matmul_into(r0, False, gamma, True, o0)
            matmul_into(r1, False, d1, False, b1d)
            matmul_into(b1d, False, gamma, True, o1)
            matmul_into(r2, False, d2, False, b2d)
            matmul_into(b2d, False, gamma, True, o2)
            for j in range(m):
                for c in range(2):
                    out[0, q + j, c] = o0[j, c]
                    vel[q + j, c] = o1[j, c]
                    acc[q + j, c] = o2[j, c]
        T2 = math.pow(T, two)
        # Explicit loops rather than array expressions: the same operations, less to compile.
        for j in range(k):
            for c in range(2):
                out[1, j, c] = vel[j, c] / T
                out[2, j, c] = acc[j, c] / T2
        if full:
            for j in range(k):
                x, z = out[0, j, 0], out[0, j, 1]
                fx = mass * out[2, j, 0]
                fz = mass * (out[2, j, 1] + g)
                out[3, j, 0] = fx
                out[3, j, 1] = fz
                ll = math.sqrt(x * x + z * z)
                out[4, j, 0] = (fx * x + fz * z) / (ll * k_leg) - l0 + ll
                out[4, j, 1] = fz * x - fx * z
        return out

    @compiled(f"{_F2}({_F2})")
    def _cholesky_t(m):  # pragma: no cover - compiled
        """``np.linalg.cholesky(m).T`` (upper factor, C order): dpotrf('L') on m's Fortran copy."""
        n = m.shape[0]
        a = np.ascontiguousarray(m.T)  # C order of mᵀ: m in Fortran order, as numpy hands it over
        info = lapack_potrf(ord("d"), ord("L"), n, a.ctypes, n)
        if info != 0:
            a[:, :] = np.nan
        # Fortran's lower triangle is the C view's upper one: L[i, j] = a[j, i].
        for i in range(n):
            for j in range(i):
                a[i, j] = 0.0
        return a

    @compiled(f"float64({_F1}, {_F2}, {_F2}, {_F1}, {_F2}, {_F1}, {_F1})")
    def _finish_into(gamma_p, null, Rf_inv, v, R, r, gamma):  # pragma: no cover - compiled
        """γ = γ_p + Z (Rf⁻¹ v) into ``gamma``; returns V_S = ‖R γ − r‖² (the end of
        FlatSlipPlanner._solve)."""
        u = np.empty(Rf_inv.shape[0])
        matvec_into(Rf_inv, False, v, u)
        w = np.empty(null.shape[0])
        matvec_into(null, False, u, w)
        for i in range(gamma.shape[0]):
            gamma[i] = gamma_p[i] + w[i]
        res = np.empty(R.shape[0])
        matvec_into(R, False, gamma, res)
        for i in range(res.shape[0]):
            res[i] = res[i] - r[i]
        return dot(res, res)

    @compiled(f"Tuple((float64, boolean, boolean, float64, int64))"
              f"(boolean, float64, float64, float64, float64, float64, float64, float64, boolean, float64, "
              f"float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, "
              f"boolean, float64, float64, float64, float64, float64, float64, "
              f"{_F1}, {_F2}, {_F2}, {_F2}, {_F2}, {_F1}, int64[::1], {_F2}, {_F1}, {_F2}, {_F2}, {_F1}, float64, "
              f"{_F2}, {_F2}, {_F2}, {_F2}, {_F1}, float64, int64, float64, float64, "
              f"{_F2}, {_F1}, {_F1}, {_F2}, {_F1}, {_F2}, {_F1}, {_F1}, "
              f"{_F2}, {_F1}, {_F2}, {_F1}, {_F1}, int32[::1], int64[::1], {_F1}, int32[::1])")
    def _value_kernel(search, lo, hi, xatol, guess, height, ve, vz, friction, mu,
                      x0, z0, xd0, zd0, a0x, a0z, tx, txd, tz, tzd, t_nom, at_touchdown, dt, c_spring, k, l0, m, g,
                      fit_s, fit_pinv, g0, g1, g2, q1, running, terminal, d1_last, qb0, qb2, quad_w, hip_w,
                      eq_pinv, null, ineq_G, ineq_GZ, ineq_h_unit, eps, n_rows, two, four,
                      R, r, gamma_p, Rf_inv, v_star, Gv, hv, gamma,
                      qp_H, qp_f, qp_A, qp_upper, qp_lower, qp_sense, qp_call, qp_x,
                      qp_info):  # pragma: no cover - compiled
        """One V_S, or (``search``) the foothold search's minimisation of V_S over the touchdown angle.

        **One V_S** (``search`` False; the arguments before ``x0`` unused). (x0, z0, xd0, zd0): the
        state at the start, (a0x, a0z) its passive acceleration, (tx, txd, tz, tzd) the lift-off
        target, ``t_nom`` the nominal stance time, ``at_touchdown`` whether the state is a
        touchdown (l = l0), ``c_spring`` = k/m (the integrator's), ``terminal`` rows (axis,
        order, √q2), ``running`` the axes with a running cost; the rest are the planner's
        constant matrices; ``two`` and ``four`` are 2.0 and 4.0 passed at run time, so that
        pow(T, 2) stays libm's pow, as Python's ``T**2`` (LLVM folds a constant exponent into a
        product). Writes R, r, γ_p, Rf⁻¹, v*, Gv, hv and (when no inequality is violated: v = v*)
        γ into the buffers after ``four``. Returns (T, fallback, violated, V_S, 1): V_S is NaN
        when ``violated`` (DAQP's turn, in Python).

        **The search** (``search`` True; x0 ... a0z, ``at_touchdown`` and ``c_spring`` unused):
        Brent's minimisation (golden sections and parabolic steps, R. P. Brent, "Algorithms for
        Minimization without Derivatives", 1973, ch. 5) over [lo, hi] to the absolute tolerance
        ``xatol`` (rad) of the cost of FlatSlipValuePlanner.search: V_S of the touchdown that
        the angle reaches after a ballistic flight at ``height`` (m above the ground) with speeds
        ``ve``, ``vz`` (touchdown_from_flight), or 1e9 (1 + |angle - guess|) when it reaches none,
        its initial force is outside the friction pyramid (``friction``, ``mu``) or its QP is
        infeasible; the constrained QPs through daqp's C call on the ``qp_`` buffers
        (a DenseQP: P, q, the rows, their upper and lower bounds, the flags, then what
        DenseQP.kernel_buffers gives). The stopping rule (|x - mid| <= 2 tol - (b - a) / 2, tol = √ε |x| +
        xatol / 3), the first point and the step rules are those of scipy's bounded
        ``minimize_scalar``; measured on random flights: the same evaluations, the optimum within
        5e-13 rad of scipy's, V_S differing in the last bits only (the QP's row norms are
        sequential sums, numpy's einsum sums in SIMD lanes). Returns (angle, False, False, cost,
        evaluations).

        Why one kernel for both: a kernel that calls this long one links its code and optimises it
        again, 2.8 s more of the first import.
        """
        golden = 0.5 * (3.0 - math.sqrt(5.0))
        sqrt_eps = math.sqrt(2.2e-16)
        b_a, b_b = lo, hi
        b_x = b_a + golden * (b_b - b_a)
        b_u = b_x
        b_w, b_v = b_x, b_x
        b_fx, b_fw, b_fv = 0.0, 0.0, 0.0
        b_d, b_e = 0.0, 0.0
        n_eval = 0
        for _ in range(501):
            feasible = True
            b_fu = 0.0
            if search:
                if n_eval > 0:
                    mid = 0.5 * (b_a + b_b)
                    tol1 = sqrt_eps * abs(b_x) + xatol / 3.0
                    tol2 = 2.0 * tol1
                    if abs(b_x - mid) <= tol2 - 0.5 * (b_b - b_a):
                        break
                    parabolic = False
                    if abs(b_e) > tol1:
                        # The parabola through (x, fx), (w, fw), (v, fv): its vertex at x + p / q.
                        rr = (b_x - b_w) * (b_fx - b_fv)
                        qq = (b_x - b_v) * (b_fx - b_fw)
                        pp = (b_x - b_v) * qq - (b_x - b_w) * rr
                        qq = 2.0 * (qq - rr)
                        if qq > 0.0:
                            pp = -pp
                        qq = abs(qq)
                        e_prev = b_e
                        b_e = b_d
                        # Accepted inside (a, b) when it moves less than half the step before last.
                        if abs(pp) < abs(0.5 * qq * e_prev) and pp > qq * (b_a - b_x) and pp < qq * (b_b - b_x):
                            b_d = pp / qq
                            b_u = b_x + b_d
                            if b_u - b_a < tol2 or b_b - b_u < tol2:
                                b_d = tol1 if mid >= b_x else -tol1
                            parabolic = True
                    if not parabolic:
                        b_e = (b_b - b_x) if b_x < mid else (b_a - b_x)
                        b_d = golden * b_e
                    b_u = b_x + (b_d if abs(b_d) >= tol1 else (tol1 if b_d > 0.0 else -tol1))
                b_fu = 1e9 * (1.0 + abs(b_u - guess))
                # touchdown_from_flight, _passive_acc and the friction check of the initial force.
                z_td = l0 * math.cos(b_u)
                disc = vz * vz + 2.0 * g * (height - z_td)
                t_fl = (vz + math.sqrt(disc)) / g if disc >= 0.0 else -1.0
                if not t_fl >= 0.0:
                    feasible = False
                else:
                    x0, z0, xd0, zd0 = -l0 * math.sin(b_u), z_td, ve, vz - g * t_fl
                    ll = math.hypot(x0, z0)
                    acc0 = k * max(l0 - ll, 0.0) / (ll * m)
                    a0x, a0z = acc0 * x0, acc0 * z0 - g
                    at_touchdown = ll >= l0 * (1 - 1e-6)
                    c_spring = k / m
                    if friction and abs(m * a0x) > mu * (m * (a0z + g)) + 1e-9 * m * g:
                        feasible = False  # _check_initial_force's SolverError
            if feasible:
                # FlatSlipPlanner.reference: the passive stance, or the fallback of fixed duration.
                ts, st, accs, code = passive_stance_kernel(x0, z0, xd0, zd0, dt, 3.0 * t_nom, np.nan, c_spring, l0, g, two)
                valid = code <= 1 and st[st.shape[0] - 1, 3] > 0.0
                fallback = False
                if not (valid and (ts[ts.shape[0] - 1] >= 0.25 * t_nom or not at_touchdown)):
                    ts, st, accs, code = passive_stance_kernel(x0, z0, xd0, zd0, dt, 1.0, t_nom, c_spring, l0, g, two)
                    fallback = True
                T = ts[ts.shape[0] - 1]
                # Array expressions are written as loops below (the same operations): less to compile.
                fit_t = np.empty(fit_s.shape[0])
                for i in range(fit_s.shape[0]):
                    fit_t[i] = fit_s[i] * T
                samples, acc = hermite_sample_kernel(ts, st, accs, fit_t, T, k, l0, m, g)
                nc = g0.shape[0]
                y_d = np.empty(6)
                y_d[0], y_d[1], y_d[2], y_d[3], y_d[4], y_d[5] = tx, txd, 0.0, tz, tzd, -g
                T2 = math.pow(T, two)
                T4 = math.pow(T, four)
                # _fit_reference: rhs = [x; T ẋ; T² ẍ] samples, coefficients = fit_pinv @ rhs.
                ns = samples.shape[0]
                rhs = np.empty((3 * ns, 2))
                TT = T * T
                for i in range(ns):
                    rhs[i, 0] = samples[i, 0]
                    rhs[i, 1] = samples[i, 1]
                    rhs[ns + i, 0] = T * samples[i, 2]
                    rhs[ns + i, 1] = T * samples[i, 3]
                    rhs[2 * ns + i, 0] = TT * acc[i, 0]
                    rhs[2 * ns + i, 1] = TT * acc[i, 1]
                c_ref2 = np.empty((fit_pinv.shape[0], 2))
                matmul_into(fit_pinv, False, rhs, False, c_ref2)
                c_ref = np.empty(2 * nc)  # x coefficients, then z
                for i in range(nc):
                    c_ref[i] = c_ref2[i, 0]
                    c_ref[nc + i] = c_ref2[i, 1]
                M = np.empty((nc, nc))
                # _cost_rows
                R[:, :] = 0.0
                r[:] = 0.0
                row = 0
                for axis in running:
                    w0, w1, w2 = q1[3 * axis], q1[3 * axis + 1], q1[3 * axis + 2]
                    c1, c2 = w1 / T2, w2 / T4
                    for i in range(nc):
                        for j in range(nc):
                            M[i, j] = T * (w0 * g0[i, j] + c1 * g1[i, j] + c2 * g2[i, j])
                    lt_c = _cholesky_t(M)
                    # numpy's layout of Lᵀ: the transpose of a C-order L (so ``Lᵀ @ seg`` below is
                    # numpy's call on the transposed operand).
                    low = np.ascontiguousarray(lt_c.T)
                    for i in range(nc):
                        for j in range(nc):
                            R[row + i, axis * nc + j] = lt_c[i, j]
                    seg = np.empty(nc)
                    for i in range(nc):
                        seg[i] = c_ref[axis * nc + i]
                    rs = np.empty(nc)
                    matvec_into(low, True, seg, rs)
                    for i in range(nc):
                        r[row + i] = rs[i]
                    row += nc
                for j in range(terminal.shape[0]):
                    axis = int(terminal[j, 0])
                    order = int(terminal[j, 1])
                    sw = terminal[j, 2]
                    if order == 0:
                        R[row, axis * nc + nc - 1] = sw
                    else:
                        f = sw / T
                        for c in range(nc):
                            R[row, axis * nc + c] = f * d1_last[c]
                    r[row] = sw * y_d[3 * axis + order]
                    row += 1
                if hip_w > 0:
                    ref_q = np.empty((qb0.shape[0], 2))
                    matmul_into(qb0, False, c_ref2, False, ref_q)
                    acc_q = np.empty((qb2.shape[0], 2))
                    matmul_into(qb2, False, c_ref2, False, acc_q)
                    nq = quad_w.shape[0]
                    sw = np.empty(nq)
                    hT = hip_w * T
                    for i in range(nq):
                        acc_q[i, 0] = acc_q[i, 0] / T2
                        acc_q[i, 1] = acc_q[i, 1] / T2
                        sw[i] = math.sqrt(hT * quad_w[i]) * m
                    jx = np.empty((nq, nc))
                    jz = np.empty((nq, nc))
                    u2r = np.empty(nq)
                    for i in range(nq):
                        xr, zr = ref_q[i, 0], ref_q[i, 1]
                        xddr, zddr = acc_q[i, 0], acc_q[i, 1]
                        u2r[i] = m * (xr * (zddr + g) - zr * xddr)
                        ax = sw[i] * (zddr + g)
                        bx = sw[i] * zr / T2
                        az = sw[i] * xr / T2
                        bz = sw[i] * xddr
                        for c in range(nc):
                            jx[i, c] = ax * qb0[i, c] - bx * qb2[i, c]
                            jz[i, c] = az * qb2[i, c] - bz * qb0[i, c]
                    for i in range(nq):
                        for c in range(nc):
                            R[row + i, c] = jx[i, c]
                            R[row + i, nc + c] = jz[i, c]
                    cx = np.empty(nc)
                    cz = np.empty(nc)
                    for c in range(nc):
                        cx[c] = c_ref[c]
                        cz[c] = c_ref[nc + c]
                    rx = np.empty(nq)
                    matvec_into(jx, False, cx, rx)
                    rz = np.empty(nq)
                    matvec_into(jz, False, cz, rz)
                    for i in range(nq):
                        r[row + i] = rx[i] + rz[i] - (sw[i] / m) * u2r[i]
                    row += nq
                # _reduce_equalities
                e_vec = np.empty(8)
                e_vec[0], e_vec[1], e_vec[2], e_vec[3] = x0, T * xd0, T * T * a0x, z0
                e_vec[4], e_vec[5], e_vec[6], e_vec[7] = T * zd0, T * T * a0z, 0.0, -g * T * T
                matvec_into(eq_pinv, False, e_vec, gamma_p)
                RZ = np.empty((R.shape[0], null.shape[1]))
                matmul_into(R, False, null, False, RZ)
                rt = np.empty(R.shape[0])
                matvec_into(R, False, gamma_p, rt)
                for i in range(rt.shape[0]):
                    rt[i] = r[i] - rt[i]
                # Reduced QR as _qr_reduced makes it: dgeqrf, then dorgqr, on RZ's Fortran copy.
                mm, nn = RZ.shape
                qf = np.ascontiguousarray(RZ.T)  # C order of RZᵀ: RZ in Fortran order
                tau = np.empty(nn)
                lapack_geqrf(ord("d"), mm, nn, qf.ctypes, mm, tau.ctypes)
                a = np.zeros((nn, nn))  # Rf in Fortran order (Rf[j, i] = qf[i, j], j <= i), for dgesv below
                for i in range(nn):
                    for j in range(i + 1):
                        a[i, j] = qf[i, j]
                info = lapack_orgqr(ord("d"), mm, nn, nn, qf.ctypes, mm, tau.ctypes)
                Qf = np.ascontiguousarray(qf.T)  # Q (mm, nn) in C order, as _qr_reduced returns it
                if info != 0:
                    Qf[:, :] = np.nan
                # Rf⁻¹ as np.linalg.inv makes it: dgesv(Rf, I) on Rf's Fortran copy.
                x = np.zeros((nn, nn))  # I (the same in either order); dgesv overwrites it with Rf⁻¹ in Fortran order
                for i in range(nn):
                    x[i, i] = 1.0
                ipiv = np.empty(nn, dtype=lapack_int)
                info = lapack_gesv(ord("d"), nn, nn, a.ctypes, nn, ipiv.ctypes, x.ctypes, nn)
                for i in range(nn):
                    for j in range(nn):
                        Rf_inv[i, j] = x[j, i] if info == 0 else np.nan
                matvec_into(Qf, True, rt, v_star)  # numba's ``Qf.T @ rt``
                # The test of _enforce_inequalities (the friction check of the initial force is Python's).
                matmul_into(ineq_GZ, False, Rf_inv, False, Gv)
                Gg = np.empty(ineq_G.shape[0])
                matvec_into(ineq_G, False, gamma_p, Gg)
                ni = hv.shape[0]
                for i in range(ni):
                    h_i = eps * T if i == ni - 1 else ineq_h_unit[i] * TT
                    hv[i] = h_i - Gg[i]
                gv = np.empty(Gv.shape[0])
                matvec_into(Gv, False, v_star, gv)
                violated = False
                for i in range(hv.shape[0]):
                    if gv[i] < hv[i] - 1e-12 * (1.0 + abs(hv[i])):
                        violated = True

                value = np.nan
                if not violated:
                    value = _finish_into(gamma_p, null, Rf_inv, v_star, R, r, gamma)
                if not search:
                    return T, fallback, violated, value, 1
                if violated:
                    # _solve_constrained: min ||v - v*||² s.t. Gv v >= hv, rows normalised (their
                    # norms as sequential sums), through daqp's C call.
                    nn = v_star.shape[0]
                    for i in range(hv.shape[0]):
                        sq = 0.0
                        for j in range(nn):
                            sq += Gv[i, j] * Gv[i, j]
                        nrm = math.sqrt(sq)
                        if nrm == 0.0:
                            nrm = 1.0
                        for j in range(nn):
                            qp_A[i, j] = Gv[i, j] / nrm
                        qp_lower[nn + i] = hv[i] / nrm  # the rows' bounds follow the variables'
                        qp_upper[nn + i] = 1e30
                    for i in range(qp_sense.shape[0]):
                        qp_sense[i] = 0  # no equalities (DenseQP.solve's flags: no variable has lb == ub)
                    for i in range(nn):
                        for j in range(nn):
                            qp_H[i, j] = 1.0 if i == j else 0.0
                        qp_f[i] = -v_star[i]
                    if daqp_solve(qp_call, qp_info) == 1:
                        value = _finish_into(gamma_p, null, Rf_inv, qp_x, R, r, gamma)
                if math.isfinite(value):
                    b_fu = value
            n_eval += 1
            if n_eval == 1:
                b_fx, b_fw, b_fv = b_fu, b_fu, b_fu
                continue
            if b_fu <= b_fx:
                if b_u >= b_x:
                    b_a = b_x
                else:
                    b_b = b_x
                b_v, b_fv = b_w, b_fw
                b_w, b_fw = b_x, b_fx
                b_x, b_fx = b_u, b_fu
            else:
                if b_u < b_x:
                    b_a = b_u
                else:
                    b_b = b_u
                if b_fu <= b_fw or b_w == b_x:
                    b_v, b_fv = b_w, b_fw
                    b_w, b_fw = b_u, b_fu
                elif b_fu <= b_fv or b_v == b_x or b_v == b_w:
                    b_v, b_fv = b_u, b_fu
        return b_x, False, False, b_fx, n_eval


def _passive_acc(state: SagittalState, p: SlipParams) -> tuple[float, float]:
    l = math.hypot(state.x, state.z)
    # The leg spring only pushes: at l >= l0 (a touchdown, which _check_state lets exceed l0 by
    # its rounding tolerance) the ground force is zero. Unclipped, a leg 0.2 µm too long pulled
    # on the ground with about 1e-3 N, and the friction check below rejected the state.
    a = p.stiffness * max(p.rest_length - l, 0.0) / (l * p.mass)
    return a * state.x, a * state.z - p.gravity


@hookimpl
def flatslip_register_components(register):
    register(
        "stance_planner",
        "flat_slip",
        FlatSlipPlanner,
        description="differentially flat SLIP stance QP (Bernstein basis, friction-constrained)",
    )
