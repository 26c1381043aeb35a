"""Foothold planner ``capture_point``: foot placement from the divergent component of motion.

During stance the CoM is modelled as a linear inverted pendulum (LIP) of constant height z0
over the stance foot p, ẍ = ω² (x − p) with ω = sqrt(g / z0). Its divergent component of
motion (the instantaneous capture point) ξ = x + ẋ / ω obeys ξ̇ = ω (ξ − p), so over a stance
of duration T_s

    ξ(T_s) − p = (ξ(0) − p) e^{ω T_s}.

Choosing where ξ should be, relative to the foot, at lift-off fixes the foothold:

    p = ξ(0) − b e^{−ω T_s}.

* Sagittal: in steady running at the commanded speed v the CoM lifts off v T_s / 2 past the
  foot at speed v, so the desired offset is b = v T_s / 2 + v / ω. A faster runner has a DCM
  further ahead and steps further ahead (dp/dẋ = 1/ω ≈ 0.19 s), which slows it down.
* Lateral: the desired offset pulls the CoM back toward the running line, b = k_line (y_ref − y)
  (k_line = 0.3); with y_ref the line through the first CoM seen, moved at the commanded
  lateral speed. Without it the lateral position would random-walk.

Differences from flatslip's reference ``flat_slip_value``: no optimisation and no stance
planner in the loop (the rule is closed-form, ~20 µs), and the lateral rule comes from the
same DCM argument rather than a tuned gain. T_s is the passive SLIP stance time of the
commanded gait (:func:`flatslip.core.numerics.slip.passive_fixed_point`), z0 the robot's nominal CoM
height.

The touchdown itself is found as in any flight-phase planner: the lead d = p − x_td gives the
leg angle θ = asin(d / l0) and the touchdown height l0 cos θ; the ballistic CoM reaches it at
``time_to_touchdown``. During the other leg's stance the flight starts at the predicted
lift-off (the current stance plan's, when the stack passes ``stance_plan``; else the nominal
gait's).
"""

from __future__ import annotations

import math

import numpy as np

from flatslip.core.errors import InvalidInputError, SolverError
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import FootholdPlanner
from flatslip.core.numerics.slip import SlipParams, passive_fixed_point, time_to_touchdown
from flatslip.core.robot import GRAVITY
from flatslip.core.types import CentroidalState, Foothold, GaitCommand, SagittalState, StancePlan

NAME = "capture_point"


class CapturePointPlanner(FootholdPlanner):
    """Capture-point foothold planner (see the module docstring).

    Args:
        robot: The robot model (mass, nominal CoM height and SLIP rest length come from it).
        line_gain: k_line, the share of the lateral distance to the running line that the DCM
            should recover per stance (dimensionless, 0 to 1).
        max_angle: Largest touchdown angle from the vertical, rad.
        ground_height: Ground z in the world, m.
    """

    name = NAME
    capabilities = frozenset({"deterministic"})
    #: Conformance checks this planner is known to fail, with the reason (none).
    known_deviations: dict[str, str] = {}

    def __init__(self, robot=None, line_gain: float = 0.3, max_angle: float = math.radians(35.0),
                 ground_height: float = 0.0):
        if not (0.0 <= line_gain <= 1.0):
            raise InvalidInputError(f"{NAME}: line_gain must be in [0, 1], got {line_gain!r}")
        if not (0.0 < max_angle < math.pi / 2):
            raise InvalidInputError(f"{NAME}: max_angle must be in (0, pi/2) rad, got {max_angle!r}")
        self.robot = robot
        self.params = SlipParams.from_robot(robot)
        known = robot is not None and robot.nominal_com_height is not None
        z0 = float(robot.nominal_com_height) if known else self.params.rest_length * 0.9125
        self.omega = math.sqrt(GRAVITY / z0)
        self.line_gain = float(line_gain)
        self.max_angle = float(max_angle)
        self.ground_height = float(ground_height)
        self._gait: dict[tuple[float, float], tuple[float, SagittalState]] = {}
        self._line: tuple[float, float] | None = None  # (y_ref, t_ref)

    def reset(self) -> None:
        """Forget the running line (the stack calls this at the start of a run)."""
        self._line = None

    # -- the nominal gait ----------------------------------------------------------------------
    def _nominal(self, command: GaitCommand) -> tuple[float, SagittalState]:
        """(stance time T_s in s, lift-off state) of the passive gait at the command."""
        key = (float(command.speed), float(command.apex_height))
        if key not in self._gait:
            p = self.params
            try:
                fp = passive_fixed_point(key[0], key[1], p)
                gait = (fp.stance_time, fp.liftoff)
            except (SolverError, InvalidInputError):
                # No passive gait at that command: half a spring-mass period, a symmetric lift-off.
                t_s = math.pi * math.sqrt(p.mass / p.stiffness)
                a = math.asin(min(0.6, 0.5 * key[0] * t_s / p.rest_length))
                z = p.rest_length * math.cos(a)
                gait = (t_s, SagittalState(p.rest_length * math.sin(a), z, key[0],
                                           math.sqrt(max(0.0, 2 * GRAVITY * (key[1] - z)))))
            if len(self._gait) > 256:
                self._gait.clear()
            self._gait[key] = gait
        return self._gait[key]

    # -- the rule --------------------------------------------------------------------------------
    def sagittal_lead(self, speed: float, command: GaitCommand) -> float:
        """Foot position ahead of the CoM at touchdown, m, for a flight at ``speed`` (m/s)."""
        t_s, _ = self._nominal(command)
        w = self.omega
        b = command.speed * (0.5 * t_s + 1.0 / w)
        return speed / w - b * math.exp(-w * t_s)

    def lateral_offset(self, y_td: float, vy: float, y_ref: float, command: GaitCommand) -> float:
        """Foot position left of the CoM at touchdown, m (world lateral axis of the heading)."""
        t_s, _ = self._nominal(command)
        w = self.omega
        b = self.line_gain * (y_ref - y_td)
        return (vy - command.lateral_speed) / w - b * math.exp(-w * t_s)

    def foothold(self, state: CentroidalState, command: GaitCommand, foot: int,
                 stance_plan: StancePlan | None = None, time_to_liftoff: float | None = None) -> Foothold:
        """Plan the touchdown of ``foot`` (0 left, 1 right).

        Args:
            state: CoM and feet in the world frame.
            command: Running command.
            foot: The foot that will land.
            stance_plan: In stance, the current stance plan (its lift-off starts the flight).
            time_to_liftoff: In stance, the remaining stance time in s.
        """
        com, vel, feet, contact = self._validate(state, command, foot)
        e = np.array([math.cos(command.heading), math.sin(command.heading), 0.0])
        n = np.array([-e[1], e[0], 0.0])
        y_now = float(com @ n)
        if self._line is None:
            self._line = (y_now, float(state.t))
        y_line = self._line[0] + command.lateral_speed * (float(state.t) - self._line[1])

        stance_foot = (1 - foot) if contact[1 - foot] else (foot if contact[foot] else None)
        if stance_foot is None:  # in flight: the flight is now
            origin = np.array([com[0], com[1], self.ground_height])
            height, ve, vz, t0 = float(com[2] - self.ground_height), float(vel @ e), float(vel[2]), 0.0
        else:
            lo = stance_plan.liftoff if stance_plan is not None else self._nominal(command)[1]
            f = feet[stance_foot]
            origin = np.array([f[0], f[1], self.ground_height]) + lo.x * e
            height, ve, vz = float(lo.z), float(lo.xd), float(lo.zd)
            t0 = float(time_to_liftoff) if time_to_liftoff is not None else float("nan")

        l0 = self.params.rest_length
        lead = self.sagittal_lead(ve, command)
        angle = math.asin(max(-math.sin(self.max_angle), min(math.sin(self.max_angle), lead / l0)))
        t_fl = time_to_touchdown(height, vz, l0 * math.cos(angle), GRAVITY)
        if not math.isfinite(t_fl):  # the apex is below the touchdown height: land at the apex
            t_fl = max(vz / GRAVITY, 0.0)
        vy = float(vel @ n)
        y_td = y_now + vy * (t_fl + (t0 if math.isfinite(t0) else 0.0))
        y_foot = y_td + self.lateral_offset(y_td, vy, y_line, command)
        along = float(origin @ e) + ve * t_fl + l0 * math.sin(angle)
        pos = along * e + y_foot * n
        pos[2] = self.ground_height
        return Foothold(position=pos, touchdown_angle=float(angle), time_to_touchdown=float(t0 + t_fl))

    @staticmethod
    def _validate(state, command, foot):
        if not isinstance(state, CentroidalState):
            raise InvalidInputError(f"{NAME}: state must be a CentroidalState, got {type(state).__name__}")
        if not isinstance(command, GaitCommand):
            raise InvalidInputError(f"{NAME}: command must be a GaitCommand, got {type(command).__name__}")
        if foot not in (0, 1):
            raise InvalidInputError(f"{NAME}: foot must be 0 (left) or 1 (right), got {foot!r}")
        if not (command.apex_height > 0 and math.isfinite(command.speed)):
            raise InvalidInputError(f"{NAME}: command needs a finite speed and a positive apex height, got {command}")
        out = []
        for name, shape in (("com_pos", (3,)), ("com_vel", (3,)), ("foot_pos", (2, 3)), ("contact", (2,))):
            arr = np.asarray(getattr(state, name))
            if arr.shape != shape:
                raise InvalidInputError(f"{NAME}: state.{name} must have shape {shape}, got {arr.shape}")
            if name != "contact" and not np.all(np.isfinite(arr)):
                raise InvalidInputError(f"{NAME}: state.{name} must be finite, got {arr}")
            out.append(arr.astype(bool) if name == "contact" else arr.astype(float))
        return out


@hookimpl
def flatslip_register_components(register):
    register("foothold_planner", NAME, CapturePointPlanner,
             description="capture point (DCM) of a linear inverted pendulum over the stance")
