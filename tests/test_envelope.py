"""The reference controller across its envelope (issue 13): speed regulation, the shared
command ranges, the criteria and a lighter base.

The closed-loop cases are judged from the simulator's log only (:mod:`flatslip.core.analysis`),
with the same controller parameters on both backends; the rest are unit tests of the pieces.
"""

from __future__ import annotations

import numpy as np
import pytest

from flatslip.core.analysis import criteria as C
from flatslip.core.analysis import metrics as M
from flatslip.core.control.controller import SpeedAdaptation
from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.scenarios import SPEED_RANGE, load_scenario, scenario_from_dict
from flatslip.core.types import COMMAND_SPEED_RANGE, PLANNER_SPEED_LIMIT, SPEED_CORRECTION_MAX, GaitCommand

BACKENDS = ("mujoco", "pybullet")


# -- one definition of the accepted ranges -------------------------------------------------------
def test_planners_accept_every_command_plus_every_correction():
    """The scenario range, the planners' limit and the correction bound are one definition, and
    the stance planner really plans at the top of it (1.5 m/s + 0.2 m/s)."""
    from flatslip.core.numerics import slip
    from flatslip.plugins.planners.flat_slip import FlatSlipPlanner

    assert SPEED_RANGE == COMMAND_SPEED_RANGE
    assert slip.SPEED_LIMIT == PLANNER_SPEED_LIMIT == max(map(abs, COMMAND_SPEED_RANGE)) + SPEED_CORRECTION_MAX
    planner = FlatSlipPlanner()
    top = GaitCommand(PLANNER_SPEED_LIMIT, 0.41)
    assert planner.target(top).xd == pytest.approx(PLANNER_SPEED_LIMIT)
    with pytest.raises(InvalidInputError, match="at most 1.7"):
        planner.target(GaitCommand(PLANNER_SPEED_LIMIT + 0.01, 0.41))


def test_speed_correction_stays_inside_the_planners_range():
    """Whatever the feedforward table and the residual do, the planners' speed stays within
    PLANNER_SPEED_LIMIT for every accepted command."""
    from flatslip.core.control.controller import RunningController

    class Probe(RunningController):
        def __init__(self, adaptation):  # only what _bias needs
            self.speed_adaptation = adaptation

    worst = SpeedAdaptation(feedforward=(0.0,) + (SPEED_CORRECTION_MAX,) * 5, max_residual=1.0)
    probe = Probe(worst)
    for v in np.linspace(*COMMAND_SPEED_RANGE, 31):
        for residual in (-1.0, 0.0, 1.0):
            speed = v + probe._bias(GaitCommand(float(v), 0.41), residual)
            assert abs(speed) <= PLANNER_SPEED_LIMIT + 1e-12
    with pytest.raises(InvalidInputError, match="SPEED_CORRECTION_MAX"):
        SpeedAdaptation(feedforward=(0.0, 0.3, 0.0, 0.0, 0.0, 0.0))


def test_command_steps_reach_the_planners_in_stages():
    """A step above max_command_step (0.6 m/s) reaches the planners in stages, one per
    touchdown; ramps and smaller steps pass unchanged (the same object)."""
    from flatslip.core.control.controller import RunningController

    class Probe(RunningController):
        def __init__(self):  # only what _governed needs
            self.speed_adaptation = SpeedAdaptation()
            self._governor_anchor = 0.0

    probe = Probe()
    step = GaitCommand(1.1, 0.41)
    assert probe._governed(step).speed == pytest.approx(0.6)
    probe._governor_anchor = 0.6  # the next touchdown
    assert probe._governed(step) is step
    small = GaitCommand(0.5, 0.41)
    probe._governor_anchor = 0.0
    assert probe._governed(small) is small


def test_feedforward_is_odd_and_interpolated():
    sa = SpeedAdaptation()
    assert sa.feedforward_at(0.0) == 0.0
    assert sa.feedforward_at(-0.6) == -sa.feedforward_at(0.6)
    mid = 0.5 * (sa.feedforward_at(0.3) + sa.feedforward_at(0.6))
    assert sa.feedforward_at(0.45) == pytest.approx(mid)
    assert sa.feedforward_at(1.5) > sa.feedforward_at(0.6) > 0  # the robot loses more, faster
    with pytest.raises(InvalidInputError, match="increasing"):
        SpeedAdaptation(speeds=(0.0, 0.6, 0.3, 0.9, 1.1, 1.5))
    with pytest.raises(InvalidInputError, match="gain"):
        SpeedAdaptation(gain=1.5)


def test_lateral_velocity_gain_follows_the_stance_time_above_0_6():
    """The lateral rule's velocity gain is unchanged up to 0.6 m/s (where push recovery was
    tuned) and 0.8 of it from 1.5 m/s (stance 0.19 -> 0.155 s): at 1.5 m/s the full gain made
    the lateral speed grow 13 % per stance."""
    from flatslip.plugins.planners.flat_slip_value import LateralRule

    rule = LateralRule()

    def offset(speed, vy=0.2):
        rule.reset(lateral_reference=0.0)
        return rule.place(0.0, vy, 0.0, np.zeros(3), GaitCommand(speed, 0.41), foot=0)

    assert offset(0.3) == pytest.approx(0.25 * 0.2) == pytest.approx(offset(0.6))
    assert offset(1.5) == pytest.approx(0.8 * 0.25 * 0.2) == pytest.approx(offset(1.7))
    assert offset(-1.5) == pytest.approx(offset(1.5))  # backward running: the same stance times
    assert offset(0.6) > offset(1.05) > offset(1.5)


def test_swing_reach_keeps_the_knee_off_its_stop():
    """The swing reference stays within the hip-to-foot distance of a knee 0.3 rad past its
    straight stop (0.388 m on the reference biped; 0.398 m at the stop)."""
    import math

    from flatslip.core.control.controller import RunningController, SwingConfig
    from flatslip.models import load_robot

    robot = load_robot()

    class Probe(RunningController):
        def __init__(self, swing):  # only what _swing_reach needs
            from flatslip.core.numerics.robot_dynamics import RobotDynamics

            self.swing, self._knee, self.dynamics = swing, [2, 5], RobotDynamics(robot)

    joints, reach = Probe(SwingConfig())._swing_reach(robot)
    l1, l2 = robot.leg_lengths
    assert reach == pytest.approx(math.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(0.2 + 0.3)))
    assert 0.385 < reach < 0.39 and len(joints) == 2
    assert Probe(SwingConfig(knee_margin=None))._swing_reach(robot) is None


# -- criteria ---------------------------------------------------------------------------------
def _log(t, vx, contact_period=0.3, stance=0.2, cmd=None, pushes=()):
    """A synthetic log: stances of ``stance`` s alternating feet, flights between, forward speed
    ``vx(t)`` and an apex of 0.41 m in flight."""
    t = np.asarray(t, float)
    phase = np.mod(t, contact_period)
    foot = (np.floor(t / contact_period).astype(int)) % 2
    in_stance = phase < stance
    contact = np.zeros((t.size, 2), bool)
    contact[in_stance, 0] = foot[in_stance] == 0
    contact[in_stance, 1] = foot[in_stance] == 1
    pos = np.zeros((t.size, 3))
    pos[:, 2] = np.where(in_stance, 0.37, 0.41)
    vel = np.zeros((t.size, 3))
    vel[:, 0] = vx(t)
    return {"t": t, "com_pos": pos, "com_vel": vel, "contact": contact,
            "cmd_vx": np.asarray(cmd(t) if cmd else vx(t), float),
            "pushes": np.asarray(pushes, float).reshape(-1, 4)}


def test_speed_steps_fail_on_a_single_crossing_and_pass_when_settled():
    """The old criterion passed a run that crossed the new command once; the new one asks every
    flight from 1.0 s after each step to be within 0.05 m/s."""
    sc = load_scenario("speed-steps")
    t = np.arange(0.0, 12.0, 0.002)
    settled = _log(t, lambda t: np.vectorize(sc.speed)(t), cmd=np.vectorize(sc.speed))
    assert C.passed(C.evaluate(sc, settled, fell=False))
    # 0.3 m/s commanded, flown at 0.2 m/s from 7 s on (the symptom).
    slow = _log(t, lambda t: np.where((t > 7.0) & (t < 9.0), 0.2, np.vectorize(sc.speed)(t)),
                cmd=np.vectorize(sc.speed))
    crit = C.evaluate(sc, slow, fell=False)
    bad = [c for c in crit if not c.passed]
    assert len(bad) == 1 and "0.30 m/s" in bad[0].name and bad[0].value == pytest.approx(0.1)


def test_a_push_that_never_happened_fails():
    sc = load_scenario("push-vertical")
    t = np.arange(0.0, 6.0, 0.002)
    log = _log(t, lambda t: np.full(t.shape, 0.6))
    crit = C.evaluate(sc, log, fell=False)
    applied = next(c for c in crit if c.name == "impulses applied")
    assert not applied.passed and applied.value == 0 and not C.passed(crit)
    log = _log(t, lambda t: np.full(t.shape, 0.6), pushes=[[1.25, 0.0, 0.0, -8.0]])
    assert C.passed(C.evaluate(sc, log, fell=False))


def test_a_user_scenario_is_judged_on_tracking_and_recovery_not_only_on_no_fall():
    sc = scenario_from_dict({"name": "mine", "duration": 8.0,
                             "speed": {"times": [0.0, 4.0], "values": [0.6, 0.9]},
                             "pushes": [{"time": 2.0, "impulse": [0.0, 5.0, 0.0]}]})
    t = np.arange(0.0, 8.0, 0.002)
    good = _log(t, lambda t: np.where(t < 4.0, 0.6, 0.9), pushes=[[2.0, 0.0, 5.0, 0.0]])
    crit = C.evaluate(sc, good, fell=False)
    names = [c.name for c in crit]
    assert C.passed(crit) and any("0.90 m/s" in n for n in names) and any("recovered" in n for n in names)
    # Never reaches 0.9 m/s: no fall, but not a pass.
    lagging = _log(t, lambda t: np.full(t.shape, 0.6), cmd=lambda t: np.where(t < 4.0, 0.6, 0.9),
                   pushes=[[2.0, 0.0, 5.0, 0.0]])
    assert not C.passed(C.evaluate(sc, lagging, fell=False))
    # Not recovered within 3 s of the push (back on the command only from 5.5 s).
    hurt = _log(t, lambda t: np.where(t < 2.0, 0.6, np.where(t < 5.5, 0.35, 0.9)),
                cmd=lambda t: np.where(t < 4.0, 0.6, 0.9), pushes=[[2.0, 0.0, 5.0, 0.0]])
    failed = [c.name for c in C.evaluate(sc, hurt, fell=False) if not c.passed]
    assert next(n for n in names if "recovered" in n) in failed


def test_holds_of_step_and_linear_schedules():
    steps = load_scenario("speed-steps")
    assert C.holds(steps.speed, 12.0) == [(0.0, 3.0, 0.3), (3.0, 6.0, 0.6), (6.0, 9.0, 0.3), (9.0, 12.0, 0.6)]
    ramp = load_scenario("speed-ramp-1.5")
    assert C.holds(ramp.speed, 12.0) == [(0.0, 2.0, 0.6), (pytest.approx(8.0), 12.0, 1.5)]


# -- closed loop ----------------------------------------------------------------------------
def _settled_errors(sc, log) -> list[float]:
    """|flight speed - command| of every settled flight, recomputed from the raw arrays."""
    out = []
    for a, b, v in C.holds(sc.speed, sc.duration):
        for p in M.flight_phases(log):
            if p.t_start >= a + 1.0 and p.t_end <= b:
                out.append(abs(p.mean_vx - v))
    return out


@pytest.mark.parametrize("backend", BACKENDS)
def test_speed_step_through_0_3_settles_within_a_second(backend):
    """0.6 -> 0.3 -> 0.6 m/s: every flight from 1.0 s after each step within 0.05 m/s (the old
    integrator flew 0.17-0.20 m/s for 1.5-2.5 s at 0.3 m/s and overshot to 0.726 m/s)."""
    from flatslip.core.cli.run import run_scenario

    sc = scenario_from_dict({"name": "step-through-0.3", "duration": 5.5,
                             "speed": {"times": [0.0, 1.5, 3.5], "values": [0.6, 0.3, 0.6]}})
    status, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    crit = C.evaluate(sc, log, metrics["fell"])
    assert status == 0 and C.passed(crit), [c.as_dict() for c in crit if not c.passed]
    errors = _settled_errors(sc, log)
    assert len(errors) >= 7 and max(errors) <= 0.05, errors


@pytest.mark.parametrize("backend", BACKENDS)
def test_downward_push_in_flight_at_1_1_is_recovered(backend):
    """8 N·s downward in flight at 1.1 m/s (it fell on MuJoCo with the old integrator: the
    flight speed dropped to 0.54-0.76 m/s, then overshot to 1.5 m/s)."""
    from flatslip.core.cli.run import run_scenario

    sc = load_scenario("push-vertical-1.1")
    status, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    crit = C.evaluate(sc, log, metrics["fell"])
    assert status == 0 and C.passed(crit), [c.as_dict() for c in crit if not c.passed]
    assert len(log["pushes"]) == 1 and log["pushes"][0, 3] == pytest.approx(-8.0)
    t_push = float(log["pushes"][0, 0])
    late = [p for p in M.flight_phases(log) if p.t_start >= t_push + 3.0]
    assert late and max(abs(p.mean_vx - 1.1) for p in late) < 0.1


def test_the_foothold_is_not_replanned_once_the_touchdown_is_due():
    """Late in a flight (the falling CoM below l0 cos θ of the planned angle: the swing foot is
    late), the planner could only choose a larger angle (at 0.3 m/s it jumped 0.029 -> 0.130
    rad 14 ms before touchdown and cost 0.05-0.1 m/s per stride); the stack keeps the foothold,
    and before that point it does re-plan."""
    from flatslip.core.control.locomotion import FLIGHT, LocomotionStack
    from flatslip.core.numerics.srb import SRBParams
    from flatslip.core.types import CentroidalState
    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC
    from flatslip.plugins.planners.flat_slip import FlatSlipPlanner
    from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner

    stance = FlatSlipPlanner()
    stack = LocomotionStack(stance, FlatSlipValuePlanner(stance_planner=stance), SRBConvexMPC(), SRBParams())
    cmd = GaitCommand(0.3, 0.41)

    def flight(t, z, vz):
        return CentroidalState(t=t, com_pos=np.array([0.3 * t, 0.0, z]), com_vel=np.array([0.3, 0.0, vz]),
                               euler=np.zeros(3), omega=np.zeros(3),
                               foot_pos=np.array([[0.3 * t - 0.1, 0.08, 0.05], [0.3 * t - 0.05, -0.08, 0.05]]),
                               contact=np.zeros(2, bool))

    stack.reset(flight(0.0, 0.41, 0.0), cmd)
    assert stack.phase == FLIGHT
    planned = stack.foothold
    h_td = stack._touchdown_height()
    assert not stack._touchdown_due(flight(0.05, h_td + 0.005, -0.4))
    late = flight(0.1, h_td - 0.003, -0.6)
    assert stack._touchdown_due(late)
    stack.tick(late, cmd)
    assert stack.foothold is planned  # kept: no re-plan from a CoM already below the touchdown height
    # The planner itself, asked from that state, would have moved the foot forward.
    moved = stack.foothold_planner.foothold(late, cmd, stack.next_foot)
    assert moved.touchdown_angle > planned.touchdown_angle + 0.02


@pytest.mark.parametrize("backend", BACKENDS)
def test_ramp_to_1_5_runs_without_a_fall_and_tracks(backend):
    """0.6 -> 1.5 m/s at 0.15 m/s², held 4 s: no fall, the scenario's criteria (every flight
    from 1.0 s into the hold within 0.05 m/s of 1.5 m/s; the last 2 s within 0.08 m/s), and no
    planner event (before, the speed bias pushed the planners' speed to 1.5035 m/s and 38-42
    solver errors followed). It fell on both backends (MuJoCo 8.27 s, PyBullet 8.33 s) until the
    swing reference was kept within reach of its hip and the lateral velocity gain scaled with
    the stance time (SwingConfig.knee_margin, LateralRule)."""
    from flatslip.core.cli.run import run_scenario

    sc = load_scenario("speed-ramp-1.5")
    status, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    planner_events = [e for e in metrics["events"] if e["layer"] in ("stance_planner", "foothold_planner")]
    assert not planner_events, planner_events[:3]
    crit = C.evaluate(sc, log, metrics["fell"])
    assert status == 0 and not metrics["fell"] and C.passed(crit), [c.as_dict() for c in crit if not c.passed]
    # From the raw arrays: the ramp is followed (each flight within 0.1 m/s of its command) and
    # the flights of the 1.5 m/s hold are within 0.05 m/s of it.
    flights = M.flight_phases(log)
    ramp = [p for p in flights if 2.0 <= p.t_start <= 8.0]
    held = [p for p in flights if p.t_start >= 9.0]
    assert ramp and max(abs(p.mean_vx - p.cmd_vx) for p in ramp) < 0.1
    assert len(held) >= 8 and max(abs(p.mean_vx - 1.5) for p in held) <= 0.05, [p.mean_vx for p in held]
