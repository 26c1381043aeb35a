"""Foothold planner ``raibert``: the classic Raibert heuristic, as a baseline.

Sagittal placement, relative to the CoM at touchdown along the running direction::

    d = v T_s / 2 + k_v (v - v_cmd)

the neutral point (half the stance sweep, T_s the nominal stance time of the commanded
passive gait) plus velocity-error feedback (k_v = 0.06 s by default: with the neutral
term it gives dd/dv ≈ 0.16 s, the sensitivity of the V_S-optimal foothold of the
``flat_slip_value`` planner near the nominal gait). The touchdown angle is
asin(d / l0) and the CoM reaches the touchdown height l0 cos(angle) by ballistic flight;
the foothold is the contact point on the ground. The flight prediction (measured flight,
or the nominal commanded lift-off while the other leg is in stance) and the lateral rule are
those of :mod:`flatslip.plugins.planners.flat_slip_value`, so the two planners differ only in
the sagittal rule.
"""

from __future__ import annotations

import math

import numpy as np

from flatslip.core.errors import InvalidInputError, SolverError
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import FootholdPlanner
from flatslip.core.numerics.slip import SlipParams, liftoff_vertical_speed, passive_fixed_point
from flatslip.core.types import CentroidalState, Foothold, GaitCommand, SagittalState, StancePlan


def raibert_angle(flight, command: GaitCommand, params: SlipParams, stance_time: float,
                  velocity_gain: float = 0.06, max_angle: float = math.radians(40.0)) -> float:
    """Touchdown angle (rad) of the Raibert rule for a flight's forward speed."""
    d = 0.5 * flight.ve * stance_time + velocity_gain * (flight.ve - command.speed)
    s = max(-math.sin(max_angle), min(math.sin(max_angle), d / params.rest_length))
    return math.asin(s)


class RaibertPlanner(FootholdPlanner):
    """Neutral point plus velocity feedback (see the module docstring).

    Args:
        robot: Robot model (mass and nominal CoM height give the SLIP parameters).
        params: SLIP parameters (k, l0) used for the stance time and the leg length.
        velocity_gain: k_v in s.
        stance_time: Fixed T_s in s; by default the nominal passive gait's stance time.
        ground_height: Ground z in the world, m.
        lateral_rule, hip_width, lateral_velocity_gain, lateral_position_gain,
        lateral_reference, lateral_friction_ratio: See
            :class:`flatslip.plugins.planners.flat_slip_value.LateralRule` (``friction_ratio``).
    """

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot=None, params: SlipParams | None = None, velocity_gain: float = 0.06,
                 stance_time: float | None = None, ground_height: float = 0.0, lateral_rule: str = "com_line",
                 hip_width: float | None = None, lateral_velocity_gain: float | None = None,
                 lateral_position_gain: float | None = None, lateral_reference: float | None = None,
                 lateral_friction_ratio: float | None = None):
        from flatslip.plugins.planners.flat_slip_value import LateralRule

        self.robot = robot
        self.params = params or SlipParams.from_robot(robot)
        self.velocity_gain = float(velocity_gain)
        if stance_time is not None and not (stance_time > 0):
            raise InvalidInputError(f"raibert: stance_time must be positive (s), got {stance_time!r}")
        self.stance_time = stance_time
        self.ground_height = float(ground_height)
        self.lateral = LateralRule(lateral_rule, robot, hip_width, lateral_velocity_gain,
                                   lateral_position_gain, lateral_reference, lateral_friction_ratio)
        self._nominal: dict[tuple[float, float], tuple[float, SagittalState]] = {}

    def reset(self) -> None:
        """Forget the lateral reference line."""
        self.lateral.reset()

    def _nominal_gait(self, command: GaitCommand) -> tuple[float, SagittalState]:
        key = (float(command.speed), float(command.apex_height))
        if key not in self._nominal:
            p = self.params
            try:
                fp = passive_fixed_point(key[0], key[1], p)
                t_s, lo = fp.stance_time, fp.liftoff
            except (SolverError, InvalidInputError):
                t_s = math.pi * math.sqrt(p.mass / p.stiffness)
                a = math.asin(max(-0.5, min(0.5, 0.5 * key[0] * t_s / p.rest_length)))
                z = p.rest_length * math.cos(a)
                lo = SagittalState(p.rest_length * math.sin(a), z, key[0],
                                   liftoff_vertical_speed(max(key[1], z + 1e-3), z, p.gravity))
            if len(self._nominal) > 128:
                self._nominal.clear()
            self._nominal[key] = (t_s, lo)
        return self._nominal[key]

    def foothold(self, state: CentroidalState, command: GaitCommand, foot: int,
                 stance_plan: StancePlan | None = None, time_to_liftoff: float | None = None) -> Foothold:
        """Plan the touchdown of ``foot``; ``stance_plan`` and ``time_to_liftoff`` as in
        :meth:`flatslip.plugins.planners.flat_slip_value.FlatSlipValuePlanner.foothold`."""
        from flatslip.plugins.planners.flat_slip_value import check_foothold_query, foothold_from_angle, predict_flight

        check_foothold_query(state, command, foot, "raibert")
        t_s, lo = self._nominal_gait(command)
        if self.stance_time is not None:
            t_s = self.stance_time
        liftoff = None
        if np.any(np.asarray(state.contact, dtype=bool)):
            liftoff = stance_plan.liftoff if stance_plan is not None else lo
        flight = predict_flight(state, command, foot, liftoff, self.ground_height, time_to_liftoff)
        angle = raibert_angle(flight, command, self.params, t_s, self.velocity_gain)
        return foothold_from_angle(flight, state, command, foot, angle, float("nan"), self.params, self.lateral,
                                   t_s)


@hookimpl
def flatslip_register_components(register):
    register("foothold_planner", "raibert", RaibertPlanner,
             description="Raibert heuristic: neutral point plus velocity feedback (baseline)")
