"""Foothold planner ``flat_slip_value``: the touchdown angle that minimises V_S (section II.C).

Sagittal placement. The running direction is the commanded heading ψ: e = (cos ψ, sin ψ, 0) is
"forward", n = (-sin ψ, cos ψ, 0) "lateral". In flight the CoM is ballistic, so each leg angle
θ (from the vertical, positive with the foot ahead) gives a unique touchdown: the CoM descends
to the height l0 cos θ above the ground after time t(θ), and the touchdown state relative to
the foot is (-l0 sin θ, l0 cos θ, v_e, v_z - g t). The planner minimises the stance planner's
optimal value V_S over θ by bounded Brent (``flat_slip``'s compiled search,
:meth:`~flatslip.plugins.planners.flat_slip.FlatSlipPlanner.search_compiled`; any other stance
planner through :func:`scipy.optimize.minimize_scalar` on its ``value``), in a window around a
guess (the nominal angle plus a speed-error term), re-centred when the optimum lands on a
window edge. Negative angles are allowed (the foot behind the CoM, after a backward push). The
commanded speed is signed (0 hops in place, see :mod:`flatslip.core.numerics.slip`); for a
negative command the angle bounds are mirrored, so the search is the mirror image of the
forward one. When the CoM's apex is below l0 the angles with l0 cos θ above the apex have no
touchdown; the search then covers both admissible intervals.
The foothold is the contact point on the ground (height ``ground_height``, flat ground),
l0 sin θ ahead of the CoM at touchdown along e. (The foot sphere's centre is
``robot.foot_radius`` above it; the SLIP leg is CoM to contact point.)

Stance of the other leg (the swing leg's nominal target, the paper's "nominal target
foothold"): the lift-off state is predicted from the current stance plan when one is given
(``stance_plan=``; its planned lift-off relative to the stance foot) or else assumed to be the
commanded nominal lift-off (the stance planner's y_d), and the flight from there is searched
as above.

Touchdown states whose QP is infeasible get a penalty that grows with the distance from
the guess, so Brent is steered back toward feasible angles; when no angle in the window is
feasible the planner falls back to the Raibert foothold (``value = inf`` tells the caller).
Touchdown states whose passive reference never lifts off are handled by the stance
planner's fallback reference (finite, large V_S).

Lateral placement is not in the paper's planner; see :class:`LateralRule` (default: the
CoM-line rule that worked in the SRB MPC loop; ``lateral_rule="hip_offset"`` gives the
hip-offset Raibert rule that worked on a full-body prototype).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from flatslip.core.errors import InvalidInputError, check_shape
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import FootholdPlanner, StancePlanner
from flatslip.core.numerics.slip import SlipParams, time_to_touchdown, touchdown_from_flight
from flatslip.core.types import CentroidalState, Foothold, GaitCommand, SagittalState, StancePlan


# --------------------------------------------------------------------------------------
# Shared by the foothold planners
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Flight:
    """A predicted ballistic flight in the running frame.

    Attributes:
        origin: A world point on the ground under the flight's starting CoM, m, (3,).
        e, n: Forward and lateral unit vectors in the world, (3,) each.
        height: CoM height above the ground at the start, m.
        ve: Forward CoM speed, m/s.
        vz: Vertical CoM speed, m/s.
        lateral: Lateral CoM coordinate along n (world origin), m.
        vn: Lateral CoM speed, m/s.
        t0: Time from now until the flight starts (0 in flight; the remaining stance time,
            or nan when unknown, in stance).
        ground_height: Ground z, m.
    """

    origin: np.ndarray
    e: np.ndarray
    n: np.ndarray
    height: float
    ve: float
    vz: float
    lateral: float
    vn: float
    t0: float
    ground_height: float


def running_axes(heading: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward and lateral world unit vectors for a heading (yaw) in rad."""
    c, s = math.cos(heading), math.sin(heading)
    return np.array([c, s, 0.0]), np.array([-s, c, 0.0])


def check_foothold_query(state: CentroidalState, command: GaitCommand, foot: int, owner: str) -> None:
    """Raise :class:`InvalidInputError`, naming ``owner``, unless ``foothold()``'s arguments are
    a :class:`CentroidalState`, a :class:`GaitCommand` and a foot index (shared by the foothold
    planners of this package)."""
    if not isinstance(state, CentroidalState):
        raise InvalidInputError(f"{owner}: state must be a CentroidalState, got {type(state).__name__}")
    if not isinstance(command, GaitCommand):
        raise InvalidInputError(f"{owner}: command must be a GaitCommand, got {type(command).__name__}")
    if foot not in (0, 1):
        raise InvalidInputError(f"{owner}: foot must be 0 (left) or 1 (right), got {foot!r}")
    for name, value, shape in (("state.com_pos", state.com_pos, (3,)), ("state.com_vel", state.com_vel, (3,)),
                               ("state.foot_pos", state.foot_pos, (2, 3))):
        # check_shape's checks, without its conversion for the normal case (float64 arrays).
        if not (type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape
                and math.isfinite(value.sum())):
            check_shape(name, value, shape, owner)


def predict_flight(
    state: CentroidalState,
    command: GaitCommand,
    foot: int,
    liftoff: SagittalState | None,
    ground_height: float,
    time_to_liftoff: float | None = None,
    stance_ground: float | None = None,
) -> Flight:
    """The flight that precedes the touchdown of ``foot``.

    In flight (no foot in contact) it starts now from the measured CoM state. When a foot is
    in contact (the stance foot is the other one when it touches, else ``foot`` itself), it
    starts at the predicted lift-off ``liftoff`` (relative to the stance foot), placed at the
    stance foot's position; the lateral state is the current one.

    ``ground_height`` is the ground's z where the foot lands. ``stance_ground`` (known terrain):
    the ground's z under the stance foot, from which the lift-off height is measured; None
    takes it as ``ground_height`` (flat ground).
    """
    e, n = running_axes(command.heading)
    p = np.asarray(state.com_pos, dtype=float)
    v = np.asarray(state.com_vel, dtype=float)
    contact = np.asarray(state.contact, dtype=bool).reshape(-1)
    other = 1 - foot
    stance_foot = other if contact[other] else (foot if contact[foot] else None)
    if stance_foot is None:
        origin = np.array([p[0], p[1], ground_height])
        return Flight(origin, e, n, float(p[2] - ground_height), float(v @ e), float(v[2]),
                      float(p @ n), float(v @ n), 0.0, ground_height)
    if liftoff is None:
        raise InvalidInputError("predict_flight: a lift-off prediction is needed while a foot is in stance")
    f = np.asarray(state.foot_pos[stance_foot], dtype=float)
    origin = np.array([f[0], f[1], ground_height]) + liftoff.x * e
    t0 = float(time_to_liftoff) if time_to_liftoff is not None else float("nan")
    height = float(liftoff.z) if stance_ground is None else float(liftoff.z + stance_ground - ground_height)
    return Flight(origin, e, n, height, float(liftoff.xd), float(liftoff.zd),
                  float(p @ n), float(v @ n), t0, ground_height)


class LateralRule:
    """Lateral foot placement (not in the paper; both foothold planners use it).

    With y the CoM's lateral coordinate (along n) predicted at touchdown, v_y its lateral
    speed, v_y,cmd the commanded lateral speed and T_s the nominal stance time::

        y_foot = y + side · hip_width + v_y,cmd T_s / 2 + k_v (v_y - v_y,cmd) + k_p (y - y_ref)

    * ``"com_line"`` (default): hip_width = 0, k_v = 0.25 s, k_p = 0.1. The foot lands
      toward the CoM line; these gains stabilised the lateral motion in the SRB MPC loop
      (a capture-point-like velocity term, k_v ≈ the stance time, plus a weak pull of the
      CoM back to its reference line y_ref).
    * ``"hip_offset"``: hip_width = the hip's lateral offset (0.08 m, from
      ``robot.hip_offsets`` when given), k_v = 0.19 s, k_p = 0: the hip-offset Raibert rule
      that ran on a full-body prototype.

    **Faster, smaller k_v** (decision). Above 0.6 m/s the velocity gain is scaled down with
    the commanded speed, linearly to ``SPEED_GAIN_SCALE[1]`` (0.8) of it at 1.5 m/s, and kept
    there beyond: the stance shortens with speed (0.19 s at 0.6 m/s, 0.155 s at 1.5 m/s on the
    reference biped; 0.8 = 0.155 / 0.19 keeps k_v in proportion to the stance time), while the
    mean stance force grows (2 m g at 1.5 m/s), so the same offset reverses the lateral speed
    more. With k_v = 0.25 s at 1.5 m/s the lateral speed at touchdown alternated in sign and
    grew by 13 % per stance (0.09 to 0.35 m/s in 2.5 s), the body rolled 11 degrees and the
    stack fell back on same-foot steps (flight speed errors of 0.06 m/s; PyBullet fell once);
    with 0.2 s it settled at ±0.03 m/s on both backends. At and below 0.6 m/s, where the push
    recovery was tuned, nothing changes.

    side is +1 for the left foot (0) and -1 for the right (1).

    **Lateral speed command** (decision; the paper has none). v_y,cmd T_s / 2 is the neutral
    point of a stance that keeps the lateral speed: the CoM sweeps v_y T_s across the foot, and
    a foot under the middle of that sweep turns the inverted pendulum's lateral push into a
    symmetric pull, no net change. Without it a commanded lateral speed is held only by a
    standing lag behind the reference line (k_p (y - y_ref) = v_y,cmd T_s / 2: 0.26 m at
    0.3 m/s with T_s = 0.175 s and k_p = 0.1) that builds up over several strides.

    **Reference line** (decision). y_ref is the lateral coordinate of a line along the heading
    that moves sideways at the commanded lateral speed; it is latched from the CoM at the first
    call (or set by ``lateral_reference``). When the heading or the lateral speed command
    changes, the line is re-anchored so that the CoM's offset from it stays what it was: it
    pivots about the point abreast of the CoM. A line that kept its old anchor would, after a
    turn, lie across the new running direction (the CoM's coordinate along the new n grows
    with the distance run), and one that integrated a changed lateral speed from its first
    call would jump. The offset is evaluated at the query's time and CoM (in stance the
    predicted lift-off): the reference is linear in time, so queries out of time order are
    consistent. :meth:`reset` forgets the line.

    **Friction bound** (decision; the paper is silent). A point foot pushes along the leg, so a
    foot |y_foot - y| to the side of a CoM at height h above the ground asks the ground for a
    lateral force of about |y_foot - y| / h times the normal force. The offset is clipped to
    ``friction_ratio`` · h (default 0.7 μ: 0.42 with μ = 0.6, about 0.16 m at touchdown): after
    the 6.5 N·s push at 0.1 of a stance the unclipped rule asked for 0.24 m at h = 0.38 m
    (a ratio of 0.62, past μ) and the foot slid on landing. The clipped foot still takes
    0.42 g ≈ 4 m/s² of lateral speed per stance, 0.8 m/s in a 0.19 s stance.
    """

    RULES = ("com_line", "hip_offset")
    #: |commanded speed| in m/s between which the velocity gain is scaled (see the class docstring).
    SPEED_GAIN_SPEEDS = (0.6, 1.5)
    #: The velocity gain's multiplier at those speeds.
    SPEED_GAIN_SCALE = (1.0, 0.8)

    def __init__(self, rule: str = "com_line", robot=None, hip_width: float | None = None,
                 velocity_gain: float | None = None, position_gain: float | None = None,
                 lateral_reference: float | None = None, friction_ratio: float | None = None):
        if rule not in self.RULES:
            raise InvalidInputError(f"lateral_rule must be one of {self.RULES}, got {rule!r}")
        self.rule = rule
        if hip_width is None:
            if rule == "hip_offset":
                offsets = getattr(robot, "hip_offsets", None) if robot is not None else None
                hip_width = float(abs(np.asarray(offsets)[0, 1])) if offsets is not None else 0.08
            else:
                hip_width = 0.0
        self.hip_width = float(hip_width)
        # com_line: 0.19 s (≈ the capture-point gain √(z/g)) stabilised the SRB loop; the full
        # robot needs 0.25 s to recover from the 6.5 N·s lateral push: its swing foot reaches
        # only part of the way to the first target before touchdown, 0.1 s after the push, so
        # the rule has to ask for more (0.22-0.28 s all recovered on both backends).
        default_gain = 0.25 if rule == "com_line" else 0.19
        self.velocity_gain = default_gain if velocity_gain is None else float(velocity_gain)
        self.position_gain = (0.1 if rule == "com_line" else 0.0) if position_gain is None else float(position_gain)
        self._initial = None if lateral_reference is None else float(lateral_reference)
        if friction_ratio is None:
            mu = float(getattr(robot, "mu", 0.6)) if robot is not None else 0.6
            friction_ratio = 0.7 * mu
        if not (friction_ratio > 0 and math.isfinite(friction_ratio)):
            raise InvalidInputError(f"LateralRule: friction_ratio must be a positive ratio of lateral to normal "
                                    f"force, got {friction_ratio!r}")
        self.friction_ratio = float(friction_ratio)
        self.reset(lateral_reference)

    def reset(self, lateral_reference: float | None = None) -> None:
        """Forget (or set) the lateral reference line."""
        if lateral_reference is not None:
            self._initial = float(lateral_reference)
        # The line: lateral coordinate y0 along n(heading) at time t0, moving at speed v.
        self._line: tuple[float, float, float, float] | None = None  # (y0, t0, v, heading)

    def reference(self, t: float, com_pos, command: GaitCommand) -> float:
        """The reference line's lateral coordinate along the command's n at time ``t`` (s), for
        a CoM at ``com_pos`` (world, m, (3,)) then (class docstring, "Reference line")."""
        _, n = running_axes(command.heading)
        c = np.asarray(com_pos, dtype=float)
        y_now = float(c @ n)
        v = float(command.lateral_speed)
        heading = float(command.heading)
        if self._line is None:
            y0 = y_now if self._initial is None else self._initial
            self._line = (y0, float(t), v, heading)
            return y0
        y0, t0, v0, h0 = self._line
        if v == v0 and heading == h0:
            return y0 + v0 * (t - t0)
        _, n0 = running_axes(h0)
        offset = float(c @ n0) - (y0 + v0 * (t - t0))
        self._line = (y_now - offset, float(t), v, heading)
        return y_now - offset

    def place(self, y_td: float, vy: float, t_state: float, com_pos, command: GaitCommand, foot: int,
              height: float | None = None, stance_time: float = 0.0) -> float:
        """Lateral foot coordinate (along n) for a touchdown with CoM at ``y_td``, ``height``
        m above the ground (the offset is clipped to ``friction_ratio · height``; no clip
        without it). ``com_pos``: the CoM (world, m, (3,)) at ``t_state`` (s), for the
        reference line; ``stance_time``: the nominal stance time T_s, s, of the lateral-speed
        feed-forward."""
        side = 1.0 if foot == 0 else -1.0
        y_ref = self.reference(t_state, com_pos, command)
        gain = self.velocity_gain * float(np.interp(abs(float(command.speed)), self.SPEED_GAIN_SPEEDS,
                                                    self.SPEED_GAIN_SCALE))
        v_cmd = float(command.lateral_speed)
        offset = (side * self.hip_width + 0.5 * v_cmd * stance_time + gain * (vy - v_cmd)
                  + self.position_gain * (y_td - y_ref))
        if height is not None and height > 0:
            bound = self.friction_ratio * height
            offset = min(max(offset, -bound), bound)
        return y_td + offset


# --------------------------------------------------------------------------------------
# The value-function planner
# --------------------------------------------------------------------------------------
#: Passes of the foothold-height iteration on known terrain (FlatSlipValuePlanner).
TERRAIN_ITERATIONS = 4
#: Known terrain: a foothold keeps this far from an edge along the running direction, m (the
#: foot sphere's 2 cm radius and 2 cm of foot slip) ...
EDGE_MARGIN = 0.04
#: ... and this far behind ground rising ahead of it, m. Measured (0.6 m/s, +8 cm steps,
#: MuJoCo): footholds 4 and 8 cm before a step's face put the stance leg's shin, which leans
#: forward from the foot as the knee bends, on the step's corner, and the robot fell; at 12 cm the
#: worst flight was 0.67 m/s off the command, at 10 cm 0.53 m/s (both engines, no fall).
EDGE_MARGIN_AHEAD = 0.10
#: ... an edge being a departure of the ground from its local plane by more than this, m.
EDGE_HEIGHT = 0.015
#: Angle increments tried, rad, when the best foothold is at an edge (up to EDGE_ANGLES of them
#: on each side).
EDGE_ANGLE_STEP = 0.01
EDGE_ANGLES = 45
EDGE_SIDES = (1.0, -1.0)


class FlatSlipValuePlanner(FootholdPlanner):
    """Touchdown angle minimising the flat-SLIP stance value V_S (bounded Brent search).

    Args:
        robot: Robot model (passed to the default stance planner and the lateral rule).
        stance_planner: The planner whose ``value`` is minimised; a
            :class:`~flatslip.plugins.planners.flat_slip.FlatSlipPlanner` is built when None.
        ground_height: Ground z in the world, m (flat ground).
        angle_bounds: Hard limits on the touchdown angle, rad (negative angles allowed).
        window: Half-width of the Brent window around the guess, rad.
        angle_tol: Brent's absolute tolerance on the angle, rad.
        speed_gain: Guess slope dθ/dv in rad/(m/s) (≈ the V_S optimum's sensitivity).
        lateral_rule, hip_width, lateral_velocity_gain, lateral_position_gain,
        lateral_reference, lateral_friction_ratio: See :class:`LateralRule` (``friction_ratio``).
        planner_options: Options for the default stance planner.
    """

    capabilities = frozenset({"deterministic"})

    def __init__(
        self,
        robot=None,
        stance_planner: StancePlanner | None = None,
        ground_height: float = 0.0,
        angle_bounds: tuple[float, float] = (math.radians(-30.0), math.radians(45.0)),
        window: float = math.radians(8.0),
        angle_tol: float = 1e-4,
        speed_gain: float = 0.4,
        lateral_rule: str = "com_line",
        hip_width: float | None = None,
        lateral_velocity_gain: float | None = None,
        lateral_position_gain: float | None = None,
        lateral_reference: float | None = None,
        lateral_friction_ratio: float | None = None,
        planner_options: dict | None = None,
    ):
        if stance_planner is None:
            from flatslip.plugins.planners.flat_slip import FlatSlipPlanner

            stance_planner = FlatSlipPlanner(robot, **(planner_options or {}))
        if not isinstance(stance_planner, StancePlanner):
            raise InvalidInputError(f"flat_slip_value: stance_planner must be a StancePlanner, got {stance_planner!r}")
        self.robot = robot
        self.stance_planner = stance_planner
        self.params: SlipParams = stance_planner.params
        lo, hi = float(angle_bounds[0]), float(angle_bounds[1])
        if not (-math.pi / 2 < lo < hi < math.pi / 2):
            raise InvalidInputError(f"flat_slip_value: angle_bounds must satisfy -pi/2 < lo < hi < pi/2, got {angle_bounds!r}")
        self.angle_bounds = (lo, hi)
        self.ground_height = float(ground_height)
        self.window = float(window)
        self.angle_tol = float(angle_tol)
        self.speed_gain = float(speed_gain)
        self.lateral = LateralRule(lateral_rule, robot, hip_width, lateral_velocity_gain,
                                   lateral_position_gain, lateral_reference, lateral_friction_ratio)
        self.last_evaluations = 0
        #: Search with the stance planner's compiled search when it has one
        #: (:meth:`FlatSlipPlanner.search_compiled`); False: scipy's ``minimize_scalar`` on
        #: ``stance_planner.value`` (the reference the compiled search is checked against).
        self.compiled = True
        #: Whether the last :meth:`foothold` reused the previous search (see there).
        self.last_search_cached = False
        self._last_search: tuple[tuple, tuple[float, float, int]] | None = None

    def reset(self) -> None:
        """Forget the lateral reference line."""
        self.lateral.reset()
        self._last_search = None

    # -- nominal gait -------------------------------------------------------------------
    def _nominal_angle(self, command: GaitCommand) -> float:
        angle = self.stance_planner.nominal_touchdown_angle(command)
        if angle is not None:
            return angle
        t_st = self.stance_planner.nominal_stance_time(command)
        return math.asin(max(-0.7, min(0.7, 0.5 * command.speed * t_st / self.params.rest_length)))

    def _nominal_liftoff(self, command: GaitCommand) -> SagittalState:
        return self.stance_planner.target(command)

    # -- search -------------------------------------------------------------------------
    def search(self, flight: Flight, command: GaitCommand) -> tuple[float, float, int]:
        """Minimise V_S over the touchdown angle for a flight.

        Returns:
            (angle in rad, V_S at it (``inf`` when no feasible angle), number of V_S evaluations).
        """
        p = self.params
        l0 = p.rest_length
        g = p.gravity
        apex = flight.height + max(flight.vz, 0.0) ** 2 / (2 * g)
        reach = apex if flight.vz > 0 else flight.height  # highest reachable touchdown height
        theta_min = math.acos(min(1.0, reach / l0)) + 1e-9 if reach < l0 else 0.0
        lo_b, hi_b = self.angle_bounds
        if command.speed < 0.0:  # running backward is the mirror image of running forward
            lo_b, hi_b = -hi_b, -lo_b
        guess = self._nominal_angle(command) + self.speed_gain * (flight.ve - command.speed)
        guess = min(max(guess, lo_b), hi_b)
        evaluations = 0

        def cost(angle: float) -> float:
            nonlocal evaluations
            evaluations += 1
            td = touchdown_from_flight(flight.height, flight.ve, flight.vz, angle, p)
            if td is None:
                return 1e9 * (1.0 + abs(angle - guess))
            v = self.stance_planner.value(td[1], command)
            if not math.isfinite(v):
                return 1e9 * (1.0 + abs(angle - guess))
            return v

        def admissible(a: float, b: float) -> list[tuple[float, float]]:
            out = []
            pieces = ((-math.pi / 2, -theta_min), (theta_min, math.pi / 2)) if theta_min > 0 else ((-math.pi / 2, math.pi / 2),)
            for lo, hi in pieces:
                lo2, hi2 = max(a, lo, lo_b), min(b, hi, hi_b)
                if hi2 - lo2 > 2 * self.angle_tol:
                    out.append((lo2, hi2))
            return out

        best = (float("nan"), float("inf"))
        center = guess
        # flat_slip's compiled search (FlatSlipPlanner.search_compiled): the same minimisation in
        # one call per interval, several times faster; any other stance planner through value().
        compiled_search = getattr(self.stance_planner, "search_compiled", None) if self.compiled else None
        for _ in range(4):
            intervals = admissible(center - self.window, center + self.window)
            if not intervals:
                # The window holds no admissible angle: move it to the nearest one.
                cands = [a for a in (theta_min, -theta_min) if lo_b <= a <= hi_b]
                if not cands:
                    break
                center = min(cands, key=lambda a: abs(a - center)) + math.copysign(self.window, center)
                continue
            shifted = False
            for lo, hi in intervals:
                found = None
                if compiled_search is not None:
                    found = compiled_search(flight.height, flight.ve, flight.vz, lo, hi, self.angle_tol, guess, command)
                if found is not None:
                    x_lo, f_lo, n_lo = found
                    evaluations += n_lo
                else:
                    compiled_search = None
                    res = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": self.angle_tol})
                    x_lo, f_lo = res.x, res.fun
                if f_lo < best[1]:
                    best = (float(x_lo), float(f_lo))
            a_best = best[0]
            edge = 3 * self.angle_tol
            if best[1] < 1e9 and any(
                (abs(a_best - lo) < edge and lo > max(lo_b, -math.pi / 2) + edge and abs(lo) > theta_min + edge)
                or (abs(a_best - hi) < edge and hi < hi_b - edge and abs(hi) > theta_min + edge)
                for lo, hi in intervals
            ):
                center = a_best + (self.window if any(abs(a_best - hi) < edge for _, hi in intervals) else -self.window)
                shifted = True
            if not shifted:
                break
        value = best[1] if best[1] < 1e9 else float("inf")
        return best[0], value, evaluations

    def foothold(
        self,
        state: CentroidalState,
        command: GaitCommand,
        foot: int,
        stance_plan: StancePlan | None = None,
        time_to_liftoff: float | None = None,
    ) -> Foothold:
        """Plan the touchdown of ``foot`` (module docstring).

        Args:
            state: Current CoM/base state (world frame).
            command: Running command.
            foot: 0 (left) or 1 (right).
            stance_plan: In stance, the current stance plan; its lift-off state (relative to the
                stance foot) seeds the flight prediction. Without it the commanded nominal
                lift-off is assumed.
            time_to_liftoff: In stance, the remaining stance time (s), added to
                ``time_to_touchdown``; without it ``time_to_touchdown`` is nan in stance.
        """
        check_foothold_query(state, command, foot, "flat_slip_value")
        liftoff = None
        if np.any(np.asarray(state.contact, dtype=bool)):
            liftoff = stance_plan.liftoff if stance_plan is not None else self._nominal_liftoff(command)
        if self.terrain is not None:
            return self._foothold_on_terrain(state, command, foot, liftoff, time_to_liftoff)
        flight = predict_flight(state, command, foot, liftoff, self.ground_height, time_to_liftoff)
        return self._plan_flight(flight, state, command, foot)

    def _foothold_on_terrain(self, state: CentroidalState, command: GaitCommand, foot: int,
                             liftoff: SagittalState | None, time_to_liftoff: float | None) -> Foothold:
        """The foothold on known ground (:attr:`terrain`): the flight is planned down to the
        ground's height at the foothold, found by fixed-point iteration from the ground under
        the CoM (the foothold moves with the height it lands at: at most
        :data:`TERRAIN_ITERATIONS` passes, the last one's foothold kept). In stance the
        lift-off height is measured from the stance foot's contact point."""
        contact = np.asarray(state.contact, dtype=bool).reshape(-1)
        stance = 1 - foot if contact[1 - foot] else (foot if contact[foot] else None)
        stance_ground = None if stance is None else float(np.asarray(state.foot_pos)[stance, 2])
        p = np.asarray(state.com_pos, float)
        ground = float(self.terrain.height(p[0], p[1]))
        fh, flight = None, None
        for _ in range(TERRAIN_ITERATIONS):
            flight = predict_flight(state, command, foot, liftoff, ground, time_to_liftoff,
                                    stance_ground=stance_ground)
            fh = self._plan_flight(flight, state, command, foot)
            landed = float(self.terrain.height(fh.position[0], fh.position[1]))
            if abs(landed - ground) < 1e-4:
                break
            ground = landed
        if self._clear_of_edges(fh.position, flight.e):
            return fh
        # The best foothold is at an edge: on each side of its touchdown angle the nearest angle
        # whose foothold is clear (V_S grows away from its minimum, so that is the side's
        # cheapest clear one), each at its own ground height; the one of lower V_S.
        best = None
        ground = float(self.terrain.height(fh.position[0], fh.position[1]))
        for sign in EDGE_SIDES:
            for k in range(1, EDGE_ANGLES + 1):
                angle = fh.touchdown_angle + sign * k * EDGE_ANGLE_STEP
                if not self.angle_bounds[0] <= angle <= self.angle_bounds[1]:
                    break
                cand = self._foothold_at_angle(state, command, foot, liftoff, time_to_liftoff, stance_ground,
                                               ground, angle)
                if cand is not None and self._clear_of_edges(cand.position, flight.e):
                    if best is None or cand.value < best.value:
                        best = cand
                    break
        return fh if best is None else best

    def _foothold_at_angle(self, state, command, foot, liftoff, time_to_liftoff, stance_ground, ground: float,
                           angle: float) -> Foothold | None:
        """The foothold of touchdown ``angle`` on known terrain (two passes of the ground height
        under it), with its stance value; None when no touchdown at that angle is feasible."""
        cand = None
        for _ in range(2):
            flight = predict_flight(state, command, foot, liftoff, ground, time_to_liftoff,
                                    stance_ground=stance_ground)
            td = touchdown_from_flight(flight.height, flight.ve, flight.vz, angle, self.params)
            if td is None:
                return None
            value = self.stance_planner.value(td[1], command)
            if not math.isfinite(value):
                return None
            cand = self._foothold_at(flight, state, command, foot, angle, value)
            landed = float(self.terrain.height(cand.position[0], cand.position[1]))
            if abs(landed - ground) < 1e-4:
                break
            ground = landed
        return cand

    def _clear_of_edges(self, position, e) -> bool:
        """True when, along ``e``, the known ground stays within EDGE_HEIGHT of the plane
        through the foothold within EDGE_MARGIN of ``position`` and does not rise above it by
        more than that within EDGE_MARGIN_AHEAD (a slope is no edge, a step is)."""
        s = np.concatenate([np.linspace(-EDGE_MARGIN, EDGE_MARGIN, 9), np.linspace(EDGE_MARGIN, EDGE_MARGIN_AHEAD, 12)])
        h = self.terrain.height(position[0] + s * e[0], position[1] + s * e[1])
        n = np.asarray(self.terrain.normal(position[0], position[1]), float)
        grade = -(n[0] * e[0] + n[1] * e[1]) / max(n[2], 1e-9)
        dev = h - float(self.terrain.height(position[0], position[1])) - grade * s
        near = np.abs(s) <= EDGE_MARGIN + 1e-12
        return bool(np.max(np.abs(dev[near])) <= EDGE_HEIGHT and np.max(dev) <= EDGE_HEIGHT)

    def _plan_flight(self, flight: Flight, state: CentroidalState, command: GaitCommand, foot: int) -> Foothold:
        # The search is a function of the flight's sagittal state, the command and the
        # settings only. In stance that flight starts at the stance plan's lift-off, the same
        # at every 30 Hz re-evaluation of one stance (only the lateral state moves), so the
        # last result is reused when the inputs are exactly equal: the same angle, at no cost.
        # (Of the command only the speed and apex enter the search: the heading and the lateral
        # speed change nothing in the sagittal plane, and a turn changes the heading every call.)
        key = (flight.height, flight.ve, flight.vz, command.speed, command.apex_height, self.angle_bounds,
               self.window, self.angle_tol, self.speed_gain)
        if self._last_search is not None and self._last_search[0] == key:
            angle, value, _ = self._last_search[1]
            self.last_evaluations, self.last_search_cached = 0, True
        else:
            angle, value, n_eval = self.search(flight, command)
            self._last_search = (key, (angle, value, n_eval))
            self.last_evaluations, self.last_search_cached = n_eval, False
        if not math.isfinite(value):
            from flatslip.plugins.planners.raibert import raibert_angle

            angle = raibert_angle(flight, command, self.params, self._stance_time(command))
        return self._foothold_at(flight, state, command, foot, angle, value)

    def _stance_time(self, command: GaitCommand) -> float:
        return self.stance_planner.nominal_stance_time(command)

    def _foothold_at(self, flight: Flight, state: CentroidalState, command: GaitCommand, foot: int,
                     angle: float, value: float) -> Foothold:
        return foothold_from_angle(flight, state, command, foot, angle, value, self.params, self.lateral,
                                   self._stance_time(command))


def foothold_from_angle(flight: Flight, state: CentroidalState, command: GaitCommand, foot: int, angle: float,
                        value: float, params: SlipParams, lateral: LateralRule, stance_time: float = 0.0) -> Foothold:
    """The world foothold for a touchdown angle after ``flight``; ``stance_time`` (s) is the
    nominal stance time of the lateral rule's lateral-speed feed-forward."""
    l0 = params.rest_length
    t = time_to_touchdown(flight.height, flight.vz, l0 * math.cos(angle), params.gravity)
    if not math.isfinite(t):
        t = max(0.0, flight.vz / params.gravity)  # no touchdown at that angle: use the apex
    forward = flight.ve * t + l0 * math.sin(angle)
    y_td = flight.lateral + flight.vn * (t + (flight.t0 if math.isfinite(flight.t0) else 0.0))
    y_foot = lateral.place(y_td, flight.vn, state.t, state.com_pos, command, foot, height=l0 * math.cos(angle),
                           stance_time=stance_time)
    pos = flight.origin + forward * flight.e
    pos = pos - (pos @ flight.n) * flight.n + y_foot * flight.n
    pos[2] = flight.ground_height
    return Foothold(position=pos, touchdown_angle=float(angle), time_to_touchdown=float(flight.t0 + t), value=float(value))


@hookimpl
def flatslip_register_components(register):
    register(
        "foothold_planner",
        "flat_slip_value",
        FlatSlipValuePlanner,
        description="touchdown angle minimising the flat-SLIP stance value V_S (Brent search)",
    )
