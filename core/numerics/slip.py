"""The planar spring-loaded inverted pendulum (SLIP) shared by every flatslip layer.

Coordinates (the paper's section II.A, flatslip conventions): the CoM position (x, z) is
measured from the stance-foot contact point in the sagittal plane, x forward, z up; the leg
is the segment from the contact point to the CoM, of length l = sqrt(x² + z²). The leg angle
used by the foothold planners is the angle from the vertical, positive with the foot ahead
of the CoM, so at touchdown x = -l0 sin(angle), z = l0 cos(angle).

Actuated stance dynamics, in the physically consistent form (see below)::

    m ẍ = k x / l (l0 - l + u1) - z u2 / l²
    m z̈ = k z / l (l0 - l + u1) + x u2 / l² - m g

* u1 (m) is the displacement of the leg-length actuator in series with the spring, so the
  leg force along the leg is k (l0 - l + u1).
* u2 (N·m) is the hip torque about the foot. A torque about the contact point acts on the
  point mass as a force of magnitude u2 / l perpendicular to the leg, along (-z, x) / l
  (the direction of increasing polar angle atan2(z, x)); so the z equation carries
  ``+ x u2 / l²``. The paper's eq. (1b) prints ``- x u2 / l²``: that "force" is not
  perpendicular to the leg (its dot product with the leg is -2 x z u2 / l³ ≠ 0), so it
  would do radial work the spring does not account for. Positive u2 rotates the CoM
  backward about the foot (toward larger atan2(z, x)); the body feels -u2 as pitch torque.
* The paper's eq. (1b) also omits gravity. Without ``- m g`` the lift-off condition
  z̈(T) = -g of eq. (5c) would not mean "the ground force vanishes"; with it, the ground
  force on the robot is exactly m (ẍ, z̈ + g), the quantity the planners constrain.

Flight is ballistic (eq. 2). The passive stance (u1 = u2 = 0) lifts off when the leg
returns to its rest length l0 while extending; flatslip calls a lift-off *valid* when the CoM
then moves upward (ż > 0, the paper's eq. (9) condition on the vertical velocity).

Signed speeds (decision). A forward speed is signed along the running direction: the SLIP is
symmetric under the mirror x → -x, so a backward speed -v is the mirror image of v (touchdown
angle, step length and lift-off x change sign) and 0 m/s is hopping in place, whose passive
periodic gait is vertical bouncing with a zero touchdown angle (the foot under the CoM). The
accepted range is |v| ≤ :data:`SPEED_LIMIT` = 1.7 m/s,
:data:`flatslip.core.types.PLANNER_SPEED_LIMIT`: the largest command a scenario accepts (1.5 m/s,
:data:`flatslip.core.types.COMMAND_SPEED_RANGE`) plus the largest correction the controller's
speed regulation adds (0.2 m/s); :func:`check_speed` gives the error outside it.
Small negative speeds are not only for running backward: the full-body controller's
stride-level speed correction can make the planners' speed a few mm/s negative while hopping
in place, and that must be an ordinary, mirrored command.

Parameters k and l0 are not in the paper; :meth:`SlipParams.from_robot` derives them for
the 7.95 kg, h_n = 0.365 m point-foot biped (see its docstring for the numbers and why).

Passive stance integration: a fixed-step classical Runge-Kutta (RK4) scheme on scalar
floats, compiled with numba (:mod:`flatslip.core.numerics.jit`; about 100x faster than the
same loop in Python, which was itself ~20x faster than numpy and ~30x faster than
:func:`scipy.integrate.solve_ivp` for one 4-dimensional state), with the lift-off instant located inside the last
step by regula falsi on the RK4 map itself and samples at arbitrary times by cubic Hermite
interpolation. With the default 4 ms step (ω dt ≈ 0.09 for k/m = 503 s⁻²) the CoM differs
from ``solve_ivp`` at rtol 1e-10 by well under 1e-5 m (checked in tests/test_slip.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from flatslip.core.errors import InvalidInputError, SolverError
from flatslip.core.numerics.jit import compiled, timed_import
from flatslip.core.robot import GRAVITY
from flatslip.core.types import PLANNER_SPEED_LIMIT, SagittalState

#: Default leg stiffness in N/m (see :meth:`SlipParams.from_robot`).
DEFAULT_STIFFNESS: float = 4000.0
#: Default leg rest length in m (CoM to foot contact point at touchdown).
DEFAULT_REST_LENGTH: float = 0.40
#: Default mass in kg (the reference biped).
DEFAULT_MASS: float = 7.95
#: Nominal CoM height of the reference biped, m (the paper's Table I h_n).
NOMINAL_COM_HEIGHT: float = 0.365
#: Touchdown extension of the leg beyond the nominal CoM height, m (l0 = h_n + this).
TOUCHDOWN_EXTENSION: float = 0.035
#: Relative leg stiffness k l0 / (m g) used to derive k from the robot.
RELATIVE_STIFFNESS: float = 20.5
#: Largest accepted |forward speed| of a planner's command, m/s (signed speeds, module
#: docstring): the shared :data:`flatslip.core.types.PLANNER_SPEED_LIMIT`.
SPEED_LIMIT: float = PLANNER_SPEED_LIMIT


def check_speed(speed, owner: str, name: str = "speed") -> float:
    """``speed`` as a float after checking it is a signed forward speed with |v| ≤ SPEED_LIMIT.

    Raises:
        InvalidInputError: Naming ``owner`` and ``name`` for a non-number, a non-finite value
            or |v| > :data:`SPEED_LIMIT` m/s.
    """
    try:
        v = float(speed)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{owner}: {name} must be a number in m/s, got {speed!r}") from None
    if isinstance(speed, bool) or not math.isfinite(v) or abs(v) > SPEED_LIMIT:
        raise InvalidInputError(
            f"{owner}: {name} must be a signed forward speed in m/s, at most {SPEED_LIMIT:g} in magnitude "
            f"(0 hops in place, negative runs backward), got {speed!r}"
        )
    return v


def mirror(state: SagittalState) -> SagittalState:
    """The mirror image x → -x of a sagittal state (backward running from forward running)."""
    return SagittalState(x=-state.x, z=state.z, xd=-state.xd, zd=state.zd)


@dataclass(frozen=True)
class SlipParams:
    """Physical parameters of the SLIP.

    Attributes:
        mass: Point mass in kg (the robot's total mass).
        stiffness: Leg spring stiffness k in N/m.
        rest_length: Leg rest length l0 in m (CoM to foot contact point).
        gravity: Magnitude of gravity in m/s² (along -z).
    """

    mass: float = DEFAULT_MASS
    stiffness: float = DEFAULT_STIFFNESS
    rest_length: float = DEFAULT_REST_LENGTH
    gravity: float = GRAVITY

    def __post_init__(self) -> None:
        for name in ("mass", "stiffness", "rest_length", "gravity"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InvalidInputError(f"SlipParams: {name} must be a finite positive number, got {value!r}")

    @classmethod
    def from_robot(cls, robot=None, stiffness: float | None = None, rest_length: float | None = None) -> SlipParams:
        """SLIP parameters derived from a :class:`~flatslip.core.robot.RobotModel`.

        The derivation (numbers for the reference biped: m = 7.95 kg, h_n = 0.365 m):

        * l0 = h_n + 0.035 m = 0.40 m. The leg touches down slightly extended and compresses
          through the nominal posture: in the 0.6 m/s, 0.41 m-apex gait the leg is shortest
          (≈ 0.35 m at the ≈ 200 N force peak) near h_n, where the knee has authority. The
          apex height must exceed l0 cos(angle) for a touchdown to exist, and at 0.41 m apex
          l0 ≥ 0.42 m has no passive fixed point at 0.3 or 0.6 m/s (tests/test_slip.py).
        * k = 20.5 m g / l0 ≈ 4000 N/m: a relative stiffness in the range of human running.
          It gives a stance of ≈ 0.19 s ≈ sqrt(h_n / g) (0.193 s) and a flight of ≈ 0.11 s at
          0.6 m/s, the paper's Fig. 3 timing, and a peak leg force of ≈ 2.6 m g.

        Args:
            robot: A robot model (its ``total_mass`` and ``nominal_com_height``, when set);
                ``None`` uses the reference biped's numbers.
            stiffness: Override k in N/m.
            rest_length: Override l0 in m.
        """
        mass = DEFAULT_MASS
        com_height = NOMINAL_COM_HEIGHT
        if robot is not None:
            mass = float(robot.total_mass)
            if robot.nominal_com_height is not None:
                com_height = float(robot.nominal_com_height)
        if robot is None:
            l0_derived, k_derived = DEFAULT_REST_LENGTH, DEFAULT_STIFFNESS
        else:
            l0_derived = round(com_height + TOUCHDOWN_EXTENSION, 4)
            k_derived = round(RELATIVE_STIFFNESS * mass * GRAVITY / l0_derived, -1)
        # An override of one parameter leaves the other at its derived value.
        l0 = float(rest_length) if rest_length is not None else l0_derived
        k = float(stiffness) if stiffness is not None else k_derived
        return cls(mass=mass, stiffness=k, rest_length=l0, gravity=GRAVITY)


# --------------------------------------------------------------------------------------
# Dynamics
# --------------------------------------------------------------------------------------
def stance_dynamics(state, params: SlipParams, u1: float = 0.0, u2: float = 0.0) -> np.ndarray:
    """Time derivative of the stance state (x, z, ẋ, ż) under inputs u1 (m), u2 (N·m).

    The consistent form of the paper's eq. (1) (module docstring). Works on one state of
    shape (4,) or on a batch of shape (4, n) with inputs broadcastable to (n,).
    """
    state = np.asarray(state, dtype=float)
    x, z, xd, zd = state
    l = np.sqrt(x * x + z * z)
    radial = params.stiffness * (params.rest_length - l + u1) / l
    l2 = l * l
    xdd = (radial * x - z * u2 / l2) / params.mass
    zdd = (radial * z + x * u2 / l2) / params.mass - params.gravity
    return np.array([xd, zd, xdd, zdd])


def passive_acceleration(x: float, z: float, params: SlipParams) -> tuple[float, float]:
    """CoM acceleration (ẍ, z̈) in m/s² of the passive stance at position (x, z) m."""
    l = math.sqrt(x * x + z * z)
    a = params.stiffness * (params.rest_length - l) / (l * params.mass)
    return a * x, a * z - params.gravity


def ground_force(xdd, zdd, params: SlipParams) -> np.ndarray:
    """Ground reaction force on the robot (fx, fz) in N from the CoM acceleration.

    Newton's law for the point mass in stance: f = m (ẍ, z̈ + g). Shape (..., 2).
    """
    xdd = np.asarray(xdd, dtype=float)
    zdd = np.asarray(zdd, dtype=float)
    return np.stack([params.mass * xdd, params.mass * (zdd + params.gravity)], axis=-1)


def flat_inputs(x, z, xdd, zdd, params: SlipParams, force=None) -> tuple[np.ndarray, np.ndarray]:
    """Flatness inversion: the inputs (u1 in m, u2 in N·m) that produce a CoM trajectory.

    From the consistent model: the ground force f = m (ẍ, z̈ + g) splits into the leg-axis
    component k (l0 - l + u1) and the perpendicular component u2 / l, so
    ``u1 = f·(x, z)/(l k) - l0 + l`` and ``u2 = f·(-z, x)``. Arrays broadcast. ``force``:
    :func:`ground_force` of ``xdd``, ``zdd`` (N, shape (..., 2)) when the caller already has it.
    """
    x = np.asarray(x, dtype=float)
    z = np.asarray(z, dtype=float)
    f = ground_force(xdd, zdd, params) if force is None else force
    fx, fz = f[..., 0], f[..., 1]
    l = np.sqrt(x * x + z * z)
    u1 = (fx * x + fz * z) / (l * params.stiffness) - params.rest_length + l
    u2 = fz * x - fx * z
    return u1, u2


def ballistic(state, t, gravity: float = GRAVITY) -> np.ndarray:
    """Flight (eq. 2): the state (x, z, ẋ, ż) after ``t`` seconds of ballistic motion.

    ``t`` may be an array of shape (n,); the result then has shape (n, 4).
    """
    x, z, xd, zd = np.asarray(state, dtype=float)
    t = np.asarray(t, dtype=float)
    out = np.stack([x + xd * t, z + zd * t - 0.5 * gravity * t * t, xd + 0.0 * t, zd - gravity * t], axis=-1)
    return out


def apex_of(state, gravity: float = GRAVITY) -> tuple[float, float]:
    """Apex (CoM height above the contact point's ground in m, horizontal speed in m/s)
    reached by the ballistic flight from a lift-off state (x, z, ẋ, ż)."""
    _, z, xd, zd = np.asarray(state, dtype=float)
    rise = max(zd, 0.0)
    return float(z + rise * rise / (2.0 * gravity)), float(xd)


def liftoff_vertical_speed(apex_height: float, liftoff_height: float, gravity: float = GRAVITY) -> float:
    """Upward speed (m/s) at lift-off height that makes the flight reach ``apex_height``."""
    if apex_height <= liftoff_height:
        raise InvalidInputError(
            f"apex height {apex_height:.4f} m must exceed the lift-off CoM height {liftoff_height:.4f} m "
            "(a flight phase needs the CoM to rise after lift-off)"
        )
    return math.sqrt(2.0 * gravity * (apex_height - liftoff_height))


def touchdown_state(speed: float, apex_height: float, angle: float, params: SlipParams) -> SagittalState:
    """The touchdown state reached from an apex by ballistic flight.

    Args:
        speed: Horizontal CoM speed in flight, m/s.
        apex_height: CoM apex height above the ground, m.
        angle: Leg angle from the vertical at touchdown, rad, positive with the foot ahead.
        params: SLIP parameters.

    Raises:
        InvalidInputError: When the apex is below the touchdown height l0 cos(angle).
    """
    l0 = params.rest_length
    z_td = l0 * math.cos(angle)
    if apex_height < z_td:
        raise InvalidInputError(
            f"apex height {apex_height:.4f} m is below the touchdown CoM height l0 cos(angle) = {z_td:.4f} m "
            f"(angle {math.degrees(angle):.2f} deg, l0 {l0:.3f} m): the foot cannot touch down at that angle"
        )
    zd = -math.sqrt(2.0 * params.gravity * (apex_height - z_td))
    return SagittalState(x=-l0 * math.sin(angle), z=z_td, xd=float(speed), zd=zd)


# --------------------------------------------------------------------------------------
# Passive stance, fast fixed-step integration
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PassiveStance:
    """A simulated passive stance (u1 = u2 = 0).

    Attributes:
        t: Node times in s from touchdown, shape (K,). The last node is the lift-off (or the
            end of the simulated interval).
        states: (x, z, ẋ, ż) at the nodes, shape (K, 4).
        accelerations: (ẍ, z̈) at the nodes, m/s², shape (K, 2).
        duration: t[-1] in s.
        lifted_off: True when the leg returned to l0 while extending (the integration stopped
            there).
        valid: True when it lifted off with the CoM moving upward (ż > 0).
        reason: Why the integration stopped ("liftoff", "immediate", "time", "fell", "end").
    """

    t: np.ndarray
    states: np.ndarray
    accelerations: np.ndarray
    duration: float
    lifted_off: bool
    valid: bool
    reason: str
    params: SlipParams = field(repr=False, default_factory=SlipParams)

    @property
    def liftoff(self) -> SagittalState:
        """The state at the last node (the lift-off state when :attr:`lifted_off`)."""
        x, z, xd, zd = self.states[-1]
        return SagittalState(float(x), float(z), float(xd), float(zd))

    def sample(self, times) -> tuple[np.ndarray, np.ndarray]:
        """States (n, 4) and accelerations (n, 2) at ``times`` (s, clipped to [0, duration])
        by cubic Hermite interpolation of positions and velocities (error O(dt⁴))."""
        p = self.params
        # Compiled (_hermite_kernel): the same element-wise IEEE operations as the numpy version
        # of this method, row by row, so the same bits.
        c = np.ascontiguousarray
        return _hermite_kernel(c(self.t, float), c(self.states, float), c(self.accelerations, float),
                               np.ascontiguousarray(np.atleast_1d(np.asarray(times, dtype=float)).reshape(-1)),
                               float(self.duration), p.stiffness, p.rest_length, p.mass, p.gravity)


def _rk4_step(x, z, xd, zd, h, c, l0, g):
    """One RK4 step of the passive stance; c = k/m. Scalar floats; compiled as :func:`_rk4_kernel`."""
    l = math.sqrt(x * x + z * z)
    a = c * (l0 - l) / l
    k1x, k1z, k1u, k1w = xd, zd, a * x, a * z - g
    hh = 0.5 * h
    x2 = x + hh * k1x
    z2 = z + hh * k1z
    l = math.sqrt(x2 * x2 + z2 * z2)
    a = c * (l0 - l) / l
    k2x, k2z, k2u, k2w = xd + hh * k1u, zd + hh * k1w, a * x2, a * z2 - g
    x3 = x + hh * k2x
    z3 = z + hh * k2z
    l = math.sqrt(x3 * x3 + z3 * z3)
    a = c * (l0 - l) / l
    k3x, k3z, k3u, k3w = xd + hh * k2u, zd + hh * k2w, a * x3, a * z3 - g
    x4 = x + h * k3x
    z4 = z + h * k3z
    l = math.sqrt(x4 * x4 + z4 * z4)
    a = c * (l0 - l) / l
    k4x, k4z, k4u, k4w = xd + h * k3u, zd + h * k3w, a * x4, a * z4 - g
    h6 = h / 6.0
    return (
        x + h6 * (k1x + 2 * k2x + 2 * k3x + k4x),
        z + h6 * (k1z + 2 * k2z + 2 * k3z + k4z),
        xd + h6 * (k1u + 2 * k2u + 2 * k3u + k4u),
        zd + h6 * (k1w + 2 * k2w + 2 * k3w + k4w),
    )


def simulate_passive_stance(
    touchdown: SagittalState | np.ndarray,
    params: SlipParams,
    dt: float = 0.005,
    t_max: float = 1.0,
    t_end: float | None = None,
) -> PassiveStance:
    """Integrate the passive stance from ``touchdown`` until lift-off.

    Args:
        touchdown: Initial state (x, z, ẋ, ż) relative to the foot (any state in stance,
            not only at l = l0).
        params: SLIP parameters.
        dt: Fixed RK4 step in s.
        t_max: Give up after this time (reason "time").
        t_end: If given, integrate exactly to ``t_end`` ignoring lift-off (reason "end"); used
            for the fallback reference of a touchdown state that never lifts off.

    Lift-off is the first instant after the leg has been compressed at which l = l0 again.
    A state at l ≥ l0 that is already extending lifts off at once (reason "immediate"). The
    CoM dropping below l0 / 5 stops the integration (reason "fell").

    The integration runs in the compiled :func:`_passive_kernel` (the arithmetic of
    :func:`_rk4_step`, bit for bit).
    """
    if isinstance(touchdown, SagittalState):
        x, z, xd, zd = touchdown.x, touchdown.z, touchdown.xd, touchdown.zd
    else:
        x, z, xd, zd = (float(v) for v in np.asarray(touchdown, dtype=float).reshape(4))
    if not (dt > 0 and math.isfinite(dt)):
        raise InvalidInputError(f"simulate_passive_stance: dt must be positive, got {dt!r}")
    if z <= 0:
        raise InvalidInputError(f"simulate_passive_stance: the CoM must be above the foot (z > 0), got z = {z}")
    ts, st, accs, code = _passive_kernel(float(x), float(z), float(xd), float(zd), float(dt), float(t_max),
                                         math.nan if t_end is None else float(t_end),
                                         params.stiffness / params.mass, params.rest_length, params.gravity, 2.0)
    reason, lifted = _REASONS[code]
    valid = lifted and st[-1, 3] > 0.0
    return PassiveStance(ts, st, accs, float(ts[-1]), lifted, bool(valid), reason, params)


#: Exit codes of :func:`_passive_kernel`: (reason, lifted off).
_REASONS = (("liftoff", True), ("immediate", True), ("time", False), ("fell", False), ("end", False))


with timed_import(__name__):

    # The same function, compiled: one definition of the step for the kernels and the tests.
    _rk4_kernel = compiled("UniTuple(float64, 4)(float64, float64, float64, float64, float64, float64, float64, "
                           "float64)")(_rk4_step)

    @compiled("Tuple((float64[::1], float64[:, ::1], float64[:, ::1], int64))"
              "(float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, float64)")
    def _passive_kernel(x, z, xd, zd, dt, t_max, t_end, c, l0, g, two):  # pragma: no cover - compiled
        """The passive stance of :func:`simulate_passive_stance` (``t_end`` NaN: until lift-off).

        Returns (node times (K,), states (K, 4), accelerations (K, 2), exit code into
        :data:`_REASONS`).
        """
        if t_end == t_end:  # not NaN: a fixed interval, lift-off ignored
            n = max(1, int(math.ceil(t_end / dt - 1e-9)))
            cap = n + 1
        else:
            n = int(t_max / dt) + 1
            cap = n + 2
        ts = np.empty(cap)
        st = np.empty((cap, 4))
        ts[0] = 0.0
        st[0, 0], st[0, 1], st[0, 2], st[0, 3] = x, z, xd, zd
        k = 1
        code = 2
        if t_end == t_end:
            h = t_end / n
            s0, s1, s2, s3 = x, z, xd, zd
            for i in range(n):
                s0, s1, s2, s3 = _rk4_kernel(s0, s1, s2, s3, h, c, l0, g)
                ts[k] = (i + 1) * h
                st[k, 0], st[k, 1], st[k, 2], st[k, 3] = s0, s1, s2, s3
                k += 1
            code = 4
        else:
            l = math.sqrt(x * x + z * z)
            if l >= l0 - 1e-12 and (x * xd + z * zd) >= 0.0:
                code = 1
            else:
                t = 0.0
                z_fall = 0.2 * l0
                h = dt
                hh = 0.5 * h
                h6 = h / 6.0
                l_new = l  # |(x, z)| at the start of each step: the previous step's end length
                for _ in range(n):
                    r0 = l_new
                    a = c * (l0 - r0) / r0
                    k1u, k1w = a * x, a * z - g
                    x2, z2 = x + hh * xd, z + hh * zd
                    u2, w2 = xd + hh * k1u, zd + hh * k1w
                    r = math.sqrt(x2 * x2 + z2 * z2)
                    a = c * (l0 - r) / r
                    k2u, k2w = a * x2, a * z2 - g
                    x3, z3 = x + hh * u2, z + hh * w2
                    u3, w3 = xd + hh * k2u, zd + hh * k2w
                    r = math.sqrt(x3 * x3 + z3 * z3)
                    a = c * (l0 - r) / r
                    k3u, k3w = a * x3, a * z3 - g
                    x4, z4 = x + h * u3, z + h * w3
                    u4, w4 = xd + h * k3u, zd + h * k3w
                    r = math.sqrt(x4 * x4 + z4 * z4)
                    a = c * (l0 - r) / r
                    k4u, k4w = a * x4, a * z4 - g
                    xn = x + h6 * (xd + 2.0 * u2 + 2.0 * u3 + u4)
                    zn = z + h6 * (zd + 2.0 * w2 + 2.0 * w3 + w4)
                    xdn = xd + h6 * (k1u + 2.0 * k2u + 2.0 * k3u + k4u)
                    zdn = zd + h6 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
                    l_new = math.sqrt(xn * xn + zn * zn)
                    if l_new >= l0:
                        # Regula falsi (Illinois) on the step length of the RK4 map for l(h) = l0.
                        lo, hi = 0.0, dt
                        f_lo = r0 - l0
                        f_hi = l_new - l0
                        m0, m1, m2, m3 = xn, zn, xdn, zdn
                        hm = dt
                        side = 0
                        for _ in range(30):
                            hm = hi - f_hi * (hi - lo) / (f_hi - f_lo) if f_hi != f_lo else 0.5 * (lo + hi)
                            m0, m1, m2, m3 = _rk4_kernel(x, z, xd, zd, hm, c, l0, g)
                            # Squared through libm's pow, as the Python loop did with ``**``
                            # (pow can differ from m0 * m0 by an ulp; ``two`` is a run-time value
                            # so that LLVM does not fold pow(m0, 2) into a product).
                            f_m = math.sqrt(math.pow(m0, two) + math.pow(m1, two)) - l0
                            if abs(f_m) < 1e-13 or hi - lo < 1e-12:
                                break
                            if f_m > 0:
                                hi, f_hi = hm, f_m
                                if side == 1:
                                    f_lo *= 0.5
                                side = 1
                            else:
                                lo, f_lo = hm, f_m
                                if side == -1:
                                    f_hi *= 0.5
                                side = -1
                        ts[k] = t + hm
                        st[k, 0], st[k, 1], st[k, 2], st[k, 3] = m0, m1, m2, m3
                        k += 1
                        code = 0
                        break
                    t += dt
                    x, z, xd, zd = xn, zn, xdn, zdn
                    ts[k] = t
                    st[k, 0], st[k, 1], st[k, 2], st[k, 3] = x, z, xd, zd
                    k += 1
                    if z < z_fall:
                        code = 3
                        break
                    if t >= t_max:
                        break
        ts = ts[:k].copy()
        st = st[:k].copy()
        acc = np.empty((k, 2))
        for i in range(k):
            px, pz = st[i, 0], st[i, 1]
            l = math.sqrt(px * px + pz * pz)
            a = c * (l0 - l) / l
            acc[i, 0] = a * px
            acc[i, 1] = a * pz - g
        return ts, st, acc, code

    @compiled("Tuple((float64[:, ::1], float64[:, ::1]))(float64[::1], float64[:, ::1], float64[:, ::1], float64[::1], "
              "float64, float64, float64, float64, float64)")
    def _hermite_kernel(t, states, accs, times, duration, k, l0, m, g):  # pragma: no cover - compiled
        """:meth:`PassiveStance.sample`: cubic Hermite interpolation of positions and velocities
        between the nodes (slopes: velocities and accelerations), then the passive acceleration
        at the interpolated position. Returns (states (n, 4), accelerations (n, 2))."""
        n = times.shape[0]
        K = t.shape[0]
        pv = np.empty((n, 4))
        acc = np.empty((n, 2))
        for j in range(n):
            tj = min(max(times[j], 0.0), duration)
            # side="right" search, minus one, clipped to [0, K - 2] (K - 2 = -1 for one node:
            # numpy's clip then gives -1 too, and the wrapped index is that node).
            lo, hi = 0, K
            while lo < hi:
                mid = (lo + hi) // 2
                if tj < t[mid]:
                    hi = mid
                else:
                    lo = mid + 1
            i = min(max(lo - 1, 0), K - 2)
            i1 = i + 1
            if i < 0:
                i += K
            t0 = t[i]
            h = t[i1] - t0
            s = (tj - t0) / h if h > 0 else 0.0
            s2 = s * s
            s3 = s2 * s
            h00 = 2.0 * s3 - 3.0 * s2 + 1.0
            h10 = s3 - 2.0 * s2 + s
            h01 = -2.0 * s3 + 3.0 * s2
            h11 = s3 - s2
            a10 = h10 * h
            a11 = h11 * h
            for c in range(4):
                d0 = states[i, c + 2] if c < 2 else accs[i, c - 2]
                d1 = states[i1, c + 2] if c < 2 else accs[i1, c - 2]
                pv[j, c] = h00 * states[i, c] + a10 * d0 + h01 * states[i1, c] + a11 * d1
            px, pz = pv[j, 0], pv[j, 1]
            l = math.sqrt(px * px + pz * pz)
            a = k * (l0 - l) / (l * m)
            acc[j, 0] = a * px
            acc[j, 1] = a * pz - g
        return pv, acc



#: The compiled passive stance and its Hermite sampling, for other compiled code (the stance
#: planner's V_S kernel calls them without a Python round trip): ``passive_stance_kernel(x, z, xd,
#: zd, dt, t_max, t_end, k/m, l0, g, 2.0) -> (t (K,), states (K, 4), accelerations (K, 2), exit
#: code into the reasons of simulate_passive_stance: 0 lift-off, 1 immediate, 2 time, 3 fell, 4
#: end)``, ``hermite_sample_kernel(t, states, accelerations, times, duration, k, l0, m, g) ->
#: (states (n, 4), accelerations (n, 2))`` (:meth:`PassiveStance.sample`).
passive_stance_kernel = _passive_kernel
hermite_sample_kernel = _hermite_kernel


# --------------------------------------------------------------------------------------
# Passive periodic gait
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FixedPoint:
    """A passive periodic running gait of the SLIP (apex-to-apex fixed point).

    Attributes:
        speed: Horizontal CoM speed in flight, m/s.
        apex_height: CoM apex height, m.
        touchdown_angle: Leg angle from the vertical at touchdown, rad (foot ahead positive).
        stance_time: Stance duration, s.
        flight_time: Flight duration (lift-off to next touchdown), s.
        step_length: Distance between consecutive footholds, m.
        touchdown: CoM state relative to the foot at touchdown.
        liftoff: CoM state relative to the foot at lift-off.
        peak_leg_force: Largest spring force in stance, N.
        params: SLIP parameters.
    """

    speed: float
    apex_height: float
    touchdown_angle: float
    stance_time: float
    flight_time: float
    step_length: float
    touchdown: SagittalState
    liftoff: SagittalState
    peak_leg_force: float
    params: SlipParams

    def as_dict(self) -> dict:
        """JSON-friendly summary (keys of ``flatslip slip fixed-point --json``)."""
        return {
            "speed": self.speed,
            "apex_height": self.apex_height,
            "touchdown_angle_deg": math.degrees(self.touchdown_angle),
            "stance_time_s": self.stance_time,
            "flight_time_s": self.flight_time,
            "step_length_m": self.step_length,
            "peak_leg_force_n": self.peak_leg_force,
            "k": self.params.stiffness,
            "l0": self.params.rest_length,
        }


def flight_time(liftoff: SagittalState, touchdown_height: float, gravity: float = GRAVITY) -> float:
    """Time (s) from a lift-off state until the CoM descends to ``touchdown_height`` (m)."""
    disc = liftoff.zd * liftoff.zd + 2.0 * gravity * (liftoff.z - touchdown_height)
    if disc < 0:
        raise InvalidInputError(
            f"the flight from z = {liftoff.z:.4f} m, ż = {liftoff.zd:.4f} m/s never reaches "
            f"the touchdown height {touchdown_height:.4f} m"
        )
    return (liftoff.zd + math.sqrt(disc)) / gravity


def apex_return_map(speed: float, apex_height: float, angle: float, params: SlipParams, dt: float = 0.005):
    """One stride of the passive SLIP: apex (speed, height) and touchdown angle → next apex.

    Returns:
        (next_speed, next_apex_height, stance) where ``stance`` is the :class:`PassiveStance`;
        the next apex is ``nan`` when the stance does not lift off validly.
    """
    td = touchdown_state(speed, apex_height, angle, params)
    stance = simulate_passive_stance(td, params, dt=dt)
    if not stance.valid:
        return float("nan"), float("nan"), stance
    h, v = apex_of(stance.states[-1], params.gravity)
    return v, h, stance


def passive_fixed_point(
    speed: float,
    apex_height: float,
    params: SlipParams | None = None,
    dt: float = 0.005,
    max_angle: float = math.radians(45.0),
) -> FixedPoint:
    """The passive periodic gait at flight speed ``speed`` (m/s) and apex ``apex_height`` (m).

    The passive SLIP conserves energy, so the apex-to-apex map returns the same apex height
    whenever it returns the same speed; the fixed point is the touchdown angle where the
    lift-off speed equals the touchdown speed. Lift-off speed decreases with the angle on the
    useful branch (foot further ahead brakes more); the smallest-angle root is taken (the
    larger-angle roots, when they exist, are bouncing-back gaits).

    ``speed`` is signed (module docstring): a negative speed gives the mirror image of the
    gait at ``-speed`` (negative touchdown angle and step length, lift-off x mirrored), and
    0 m/s gives vertical bouncing: touchdown angle 0, the CoM straight above the foot for the
    whole stance, step length 0. Vertical bouncing needs an apex above l0 (the leg touches
    down at full length under the CoM); small speeds converge to it continuously.

    Raises:
        InvalidInputError: For |speed| > SPEED_LIMIT, a non-finite speed or a non-positive apex.
        SolverError: When no fixed point exists for these parameters (the message says why).
    """
    params = params or SlipParams()
    speed = check_speed(speed, "passive_fixed_point")
    if not (apex_height > 0 and math.isfinite(apex_height)):
        raise InvalidInputError(f"passive_fixed_point: apex_height must be positive (m), got {apex_height!r}")
    if speed < 0.0:
        fwd = passive_fixed_point(-speed, apex_height, params, dt=dt, max_angle=max_angle)
        return FixedPoint(
            speed=float(speed), apex_height=fwd.apex_height, touchdown_angle=-fwd.touchdown_angle,
            stance_time=fwd.stance_time, flight_time=fwd.flight_time, step_length=-fwd.step_length,
            touchdown=mirror(fwd.touchdown), liftoff=mirror(fwd.liftoff), peak_leg_force=fwd.peak_leg_force,
            params=params,
        )
    l0 = params.rest_length
    if speed == 0.0:
        if apex_height <= l0:
            raise SolverError(
                f"the passive SLIP (l0 = {l0:g} m) has no periodic gait at speed 0 m/s and apex {apex_height:g} m: "
                f"hopping in place is vertical bouncing with the leg touching down at full length under the "
                f"CoM, which needs an apex above l0"
            )
        # Vertical bouncing: with x = ẋ = 0 the stance force stays vertical, so angle 0 is the
        # fixed point exactly (not a root found to a tolerance, which a sign-change search
        # would miss: the residual touches zero at the end of the interval).
        return _fixed_point_at(0.0, 0.0, apex_height, params, dt)
    min_angle = math.acos(min(1.0, apex_height / l0)) + 1e-9

    # apex_return_map's speed, without its PassiveStance and apex height: touchdown_state's and
    # simulate_passive_stance's arithmetic, the kernel called directly (the same bits, a third
    # of the cost; the search runs up to 46 + ~12 strides whenever a new command is asked for).
    g, c, dt = params.gravity, params.stiffness / params.mass, float(dt)
    sqrt, cos, sin = math.sqrt, math.cos, math.sin

    def residual(angle: float) -> float:
        z_td = l0 * cos(angle)
        if apex_height < z_td:
            touchdown_state(speed, apex_height, angle, params)  # raises its InvalidInputError
        zd = -sqrt(2.0 * g * (apex_height - z_td))
        _, st, _, code = _passive_kernel(-l0 * sin(angle), z_td, speed, zd, dt, 1.0, math.nan, c, l0, g, 2.0)
        if code > 1 or not st[-1, 3] > 0.0:
            return float("nan")
        return float(st[-1, 2]) - speed

    grid = np.linspace(min_angle, max_angle, 46)
    prev_a, prev_r = None, None
    root = None
    for a in grid:
        r = residual(float(a))
        if math.isfinite(r) and prev_r is not None and math.isfinite(prev_r) and (r == 0 or (prev_r > 0) != (r > 0)):
            root = brentq(residual, prev_a, float(a), xtol=1e-12, rtol=1e-12)
            break
        prev_a, prev_r = float(a), r
    if root is None:
        raise SolverError(
            f"the passive SLIP (k = {params.stiffness:g} N/m, l0 = {l0:g} m, m = {params.mass:g} kg) has no "
            f"periodic gait at speed {speed:g} m/s and apex {apex_height:g} m for touchdown angles "
            f"{math.degrees(min_angle):.1f}..{math.degrees(max_angle):.1f} deg"
            + (" (apex height close to or below l0 leaves too few touchdown angles)" if apex_height < l0 + 0.02 else "")
        )
    return _fixed_point_at(speed, float(root), apex_height, params, dt)


def _fixed_point_at(speed: float, root: float, apex_height: float, params: SlipParams, dt: float) -> FixedPoint:
    """The :class:`FixedPoint` summary of the passive gait with touchdown angle ``root``."""
    l0 = params.rest_length
    td = touchdown_state(speed, apex_height, root, params)
    stance = simulate_passive_stance(td, params, dt=dt)
    if not stance.valid:
        raise SolverError(
            f"the passive stance from touchdown angle {math.degrees(root):.3f} deg at {speed:g} m/s, apex "
            f"{apex_height:g} m does not lift off upward ({stance.reason})"
        )
    lo = stance.liftoff
    t_flight = flight_time(lo, td.z, params.gravity)
    lengths = np.hypot(stance.states[:, 0], stance.states[:, 1])
    dense_t = np.linspace(0.0, stance.duration, 200)
    dense, _ = stance.sample(dense_t)
    peak = params.stiffness * float(np.max(l0 - np.hypot(dense[:, 0], dense[:, 1])))
    peak = max(peak, params.stiffness * float(np.max(l0 - lengths)))
    step = (lo.x - td.x) + lo.xd * t_flight
    return FixedPoint(
        speed=float(speed),
        apex_height=float(apex_height),
        touchdown_angle=float(root),
        stance_time=float(stance.duration),
        flight_time=float(t_flight),
        step_length=float(step),
        touchdown=td,
        liftoff=lo,
        peak_leg_force=float(peak),
        params=params,
    )


def time_to_touchdown(height: float, vz: float, touchdown_height: float, gravity: float = GRAVITY) -> float:
    """Time (s) until a ballistic CoM at ``height`` (m) with vertical speed ``vz`` (m/s)
    descends to ``touchdown_height``; ``nan`` when it never does from now on (the apex is
    below that height, or the CoM is already below it and falling).
    """
    disc = vz * vz + 2.0 * gravity * (height - touchdown_height)
    if disc < 0.0:
        return float("nan")
    t = (vz + math.sqrt(disc)) / gravity
    return t if t >= 0.0 else float("nan")


def touchdown_from_flight(height: float, vx: float, vz: float, angle: float, params: SlipParams):
    """Touchdown reached by ballistic flight for a leg angle.

    Args:
        height: Current CoM height above the ground, m.
        vx: Horizontal CoM speed along the running direction, m/s.
        vz: Vertical CoM speed, m/s.
        angle: Leg angle from the vertical at touchdown, rad (positive: foot ahead).
        params: SLIP parameters.

    Returns:
        (time to touchdown in s, touchdown :class:`SagittalState` relative to the foot), or
        ``None`` when the flight never descends to the touchdown height l0 cos(angle).
    """
    l0 = params.rest_length
    z_td = l0 * math.cos(angle)
    t = time_to_touchdown(height, vz, z_td, params.gravity)
    if not math.isfinite(t):
        return None
    return t, SagittalState(x=-l0 * math.sin(angle), z=z_td, xd=float(vx), zd=float(vz - params.gravity * t))
