"""Stance planner ``flat_slip`` and foothold planners ``flat_slip_value`` and ``raibert``.

Checks are independent of the implementation: plans are replayed through the actuated SLIP
of eq. (1) in its consistent form, written out here and integrated with solve_ivp, and the
passive gait is integrated with solve_ivp.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flatslip.core.errors import InvalidInputError, SolverError
from flatslip.core.numerics.slip import SlipParams, passive_fixed_point, touchdown_state
from flatslip.core.registry import Registry
from flatslip.core.types import CentroidalState, GaitCommand, SagittalState
from flatslip.plugins.planners import flat_slip, flat_slip_value, raibert
from flatslip.plugins.planners.flat_slip import FlatSlipPlanner
from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner, LateralRule
from flatslip.plugins.planners.raibert import RaibertPlanner

M, K, L0, G, MU = 7.95, 4000.0, 0.40, 9.81, 0.6
APEX = 0.41


@pytest.fixture(scope="module")
def planner():
    return FlatSlipPlanner()


def model_rhs(plan, planner, printed_sign=False):
    """Eq. (1) in the consistent form (or with the printed -x u2 / l² sign), inputs from the
    plan's samples by flatness inversion done here, not by the planner."""

    def inputs(t):
        pos, _, acc = planner.evaluate(plan, t)
        x, z = pos
        fx, fz = M * acc[0], M * (acc[1] + G)
        l = math.hypot(x, z)
        u1 = (fx * x + fz * z) / (l * K) - L0 + l
        u2 = fz * x - fx * z
        return u1, u2

    def rhs(t, y):
        x, z, xd, zd = y
        u1, u2 = inputs(t)
        l = math.hypot(x, z)
        radial = K * (L0 - l + u1) / l
        sign = -1.0 if printed_sign else 1.0
        return [xd, zd, (radial * x - z * u2 / l**2) / M, (radial * z + sign * x * u2 / l**2) / M - G]

    return rhs


def replay(plan, planner, printed_sign=False):
    y0 = [plan.x[0], plan.z[0], plan.xd[0], plan.zd[0]]
    sol = solve_ivp(model_rhs(plan, planner, printed_sign), (0.0, plan.duration), y0, rtol=1e-10, atol=1e-12,
                    dense_output=True, max_step=plan.duration / 50)
    t = np.linspace(0.0, plan.duration, 101)
    pos, _, _ = zip(*(planner.evaluate(plan, ti) for ti in t))
    traj = sol.sol(t)
    err = np.max(np.hypot(traj[0] - np.array(pos)[:, 0], traj[1] - np.array(pos)[:, 1]))
    return err, sol.sol(plan.duration)


OFF_NOMINAL = [(0.0, 0.0), (0.1, 0.0), (-0.1, 0.0), (0.0, 3.0), (0.0, -3.0)]


def touchdown_for(planner, v, dv, dangle):
    fp = planner.nominal(GaitCommand(v, APEX))
    return touchdown_state(v + dv, APEX, fp.touchdown_angle + math.radians(dangle), planner.params)


def test_planners_are_registered():
    reg = Registry(autoload=False)
    for mod in (flat_slip, flat_slip_value, raibert):
        reg.register_plugin(mod)
    assert reg.names("stance_planner") == ["flat_slip"]
    assert reg.names("foothold_planner") == ["flat_slip_value", "raibert"]
    fh = reg.create("foothold_planner", "flat_slip_value", robot=None, stance_planner=FlatSlipPlanner())
    assert isinstance(fh.stance_planner, FlatSlipPlanner)
    assert isinstance(reg.create("foothold_planner", "flat_slip_value").stance_planner, FlatSlipPlanner)


@pytest.mark.parametrize("dv,dangle", OFF_NOMINAL)
def test_replay_reproduces_the_plan_and_reaches_the_target(planner, dv, dangle):
    command = GaitCommand(0.6, APEX)
    plan = planner.plan(touchdown_for(planner, 0.6, dv, dangle), command)
    err, y_end = replay(plan, planner)
    assert err < 1e-3, f"replayed CoM differs from the plan by {err:.2e} m"
    target = plan.target
    # Every component the terminal cost weights (x is free): ẋ, z, ż; accelerations are exact.
    assert abs(y_end[2] - target.xd) < 1e-3
    assert abs(y_end[1] - target.z) < 1e-3
    assert abs(y_end[3] - target.zd) < 1e-3
    _, _, acc = planner.evaluate(plan, plan.duration)
    assert abs(acc[0]) < 1e-6 and abs(acc[1] + G) < 1e-6  # ground force vanishes at lift-off
    assert y_end[3] > 0  # the CoM leaves upward
    # The ballistic flight after lift-off reaches the commanded apex at the commanded speed.
    assert y_end[1] + y_end[3] ** 2 / (2 * G) == pytest.approx(APEX, abs=2e-3)
    if dv or dangle:
        # With the printed sign of the hip-torque term (eq. 1b) the same inputs miss the plan
        # or the target by more than the tolerances above.
        err_printed, y_printed = replay(plan, planner, printed_sign=True)
        miss = max(abs(y_printed[2] - target.xd), abs(y_printed[1] - target.z), abs(y_printed[3] - target.zd))
        assert err_printed > 1e-3 or miss > 1e-3


@pytest.mark.parametrize("v", [0.3, 0.6, 0.9, 1.1])
@pytest.mark.parametrize("dv,dangle", [(0.1, 0.0), (-0.1, 0.0), (0.0, 3.0), (0.0, -3.0)])
def test_planned_force_is_unilateral_and_inside_the_friction_pyramid(planner, v, dv, dangle):
    plan = planner.plan(touchdown_for(planner, v, dv, dangle), GaitCommand(v, APEX))
    t = np.linspace(0.0, plan.duration, 401)
    acc = np.array([planner.evaluate(plan, ti)[2] for ti in t])
    fx, fz = M * acc[:, 0], M * (acc[:, 1] + G)
    assert np.all(fz >= -1e-6)
    assert np.all(np.abs(fx) <= MU * fz + 1e-6), f"friction violated by {np.max(np.abs(fx) - MU * fz):.3g} N"
    assert np.allclose(plan.force, np.stack([plan.xdd * M, (plan.zdd + G) * M], axis=1))


def test_the_paper_qp_without_force_constraints_leaves_the_cone(planner):
    paper = FlatSlipPlanner(friction=False, hip_torque_weight=0.0, free_liftoff_x=False)
    plan = paper.plan(touchdown_for(planner, 0.6, 0.0, -3.0), GaitCommand(0.6, APEX))
    assert np.max(np.abs(plan.force[:, 0]) - MU * plan.force[:, 1]) > 1.0


@pytest.mark.parametrize("dv,dangle", [(0.0, 0.0), (0.05, 0.0), (-0.05, 0.0), (0.0, 2.0), (0.0, -2.0)])
def test_hopping_in_place_plans_replay_and_reach_the_bounce(planner, dv, dangle):
    command = GaitCommand(0.0, APEX)
    target = planner.target(command)
    # y_d of vertical bouncing: straight above the foot, at full leg length, no forward speed.
    assert (target.x, target.xd) == (0.0, 0.0) and target.z == pytest.approx(L0)
    assert target.zd == pytest.approx(math.sqrt(2 * G * (APEX - L0)))
    td = touchdown_for(planner, 0.0, dv, dangle)
    plan = planner.plan(td, command)
    err, y_end = replay(plan, planner)
    assert err < 1e-3, f"replayed CoM differs from the plan by {err:.2e} m"
    assert abs(y_end[2]) < 1e-3 and abs(y_end[1] - target.z) < 1e-3 and abs(y_end[3] - target.zd) < 1e-3
    assert y_end[1] + y_end[3] ** 2 / (2 * G) == pytest.approx(APEX, abs=2e-3)
    t = np.linspace(0.0, plan.duration, 401)
    acc = np.array([planner.evaluate(plan, ti)[2] for ti in t])
    fx, fz = M * acc[:, 0], M * (acc[:, 1] + G)
    assert np.all(fz >= -1e-6) and np.all(np.abs(fx) <= MU * fz + 1e-6)
    if dv == 0.0 and dangle == 0.0:
        # On the bounce itself the plan is the passive stance: no input.
        assert np.max(np.abs(plan.u1)) < 1e-4 and np.max(np.abs(plan.u2)) < 1e-3
        assert plan.duration == pytest.approx(passive_fixed_point(0.0, APEX).stance_time, abs=1e-6)


@pytest.mark.parametrize("v", [-0.002, -0.3])
def test_negative_command_is_accepted_and_mirrored(planner, v):
    angle = math.radians(-1.0) + planner.nominal(GaitCommand(v, APEX)).touchdown_angle
    td_back = touchdown_state(v - 0.03, APEX, angle, planner.params)
    td_fwd = touchdown_state(-v + 0.03, APEX, -angle, planner.params)
    assert td_back.x == pytest.approx(-td_fwd.x)
    back = planner.plan(td_back, GaitCommand(v, APEX))
    fwd = planner.plan(td_fwd, GaitCommand(-v, APEX))
    assert back.duration == pytest.approx(fwd.duration, rel=1e-12)
    assert np.allclose(back.x, -fwd.x, atol=1e-9) and np.allclose(back.z, fwd.z, atol=1e-9)
    assert np.allclose(back.xd, -fwd.xd, atol=1e-8) and np.allclose(back.u2, -fwd.u2, atol=1e-6)
    assert np.allclose(back.u1, fwd.u1, atol=1e-9)
    assert back.value == pytest.approx(fwd.value, rel=1e-6, abs=1e-9)
    err, y_end = replay(back, planner)
    assert err < 1e-3 and abs(y_end[2] - v) < 1e-3 and y_end[3] > 0


def test_value_is_the_cost_of_the_plan():
    # With the u2 penalty off, V_S equals the integral and terminal costs of the returned plan
    # measured against the passive SLIP integrated with solve_ivp (up to the reference fit).
    planner = FlatSlipPlanner(hip_torque_weight=0.0)
    command = GaitCommand(0.6, APEX)
    td = touchdown_for(planner, 0.6, 0.1, 2.0)
    plan = planner.plan(td, command)

    def passive(t, y):
        x, z, xd, zd = y
        l = math.hypot(x, z)
        return [xd, zd, K * (L0 - l) * x / (l * M), K * (L0 - l) * z / (l * M) - G]

    ref = solve_ivp(passive, (0.0, plan.duration), td.as_array(), rtol=1e-11, atol=1e-13, dense_output=True)
    t = np.linspace(0.0, plan.duration, 2001)
    y = ref.sol(t)
    ref_acc = np.array([passive(0, yi)[2:] for yi in y.T])
    samples = [planner.evaluate(plan, ti) for ti in t]
    pos = np.array([s[0] for s in samples])
    vel = np.array([s[1] for s in samples])
    acc = np.array([s[2] for s in samples])
    integrand = ((pos - y[:2].T) ** 2).sum(1) + ((vel - y[2:].T) ** 2).sum(1) + ((acc - ref_acc) ** 2).sum(1)
    running = np.trapezoid(integrand, t)
    tgt = plan.target
    terminal = 1e6 * ((vel[-1, 0] - tgt.xd) ** 2 + (pos[-1, 1] - tgt.z) ** 2 + (vel[-1, 1] - tgt.zd) ** 2)
    assert plan.value == pytest.approx(running + terminal, rel=0.02)
    assert planner.value(td, command) == pytest.approx(plan.value, rel=1e-9)


def test_evaluate_matches_the_samples(planner):
    plan = planner.plan(touchdown_for(planner, 0.9, 0.05, 1.0), GaitCommand(0.9, APEX))
    for i in (0, 7, len(plan.t) - 1):
        pos, vel, acc = planner.evaluate(plan, plan.t[i])
        assert np.allclose(pos, [plan.x[i], plan.z[i]]) and np.allclose(vel, [plan.xd[i], plan.zd[i]])
        assert np.allclose(acc, [plan.xdd[i], plan.zdd[i]])
    assert np.allclose(planner.evaluate(plan, 10.0)[0], [plan.x[-1], plan.z[-1]])  # clipped to T


def test_fallback_when_the_passive_reference_never_lifts_off(planner):
    command = GaitCommand(0.6, APEX)
    td = touchdown_state(0.05, APEX, math.radians(35.0), planner.params)
    info = planner.solve_info(td, command)
    assert info["fallback"] and math.isfinite(info["value"])
    plan = planner.plan(td, command)
    assert plan.duration == pytest.approx(planner.nominal(command).stance_time)
    err, y_end = replay(plan, planner)
    assert err < 1e-3 and y_end[3] > 0


def test_replanning_from_a_mid_stance_state(planner):
    command = GaitCommand(0.6, APEX)
    plan = planner.plan(touchdown_for(planner, 0.6, 0.05, 1.0), command)
    i = int(0.85 * (len(plan.t) - 1))
    late = SagittalState(plan.x[i], plan.z[i], plan.xd[i], plan.zd[i])
    replan = planner.plan(late, command)
    assert replan.duration < 0.3 * plan.duration  # the remaining stance, not a new one
    err, y_end = replay(replan, planner)
    assert err < 1e-3 and abs(y_end[2] - replan.target.xd) < 2e-3


def test_infeasible_problems_raise_and_value_is_inf(monkeypatch):
    # A mid-stance state whose passive leg force is already outside the pyramid.
    tight = FlatSlipPlanner(mu=0.2)
    state = SagittalState(-0.12, 0.33, 0.6, -0.3)
    with pytest.raises(SolverError, match="outside the friction pyramid"):
        tight.plan(state, GaitCommand(0.6, APEX))
    assert tight.value(state, GaitCommand(0.6, APEX)) == math.inf
    # The solver's status is checked: an infeasible flag from DAQP becomes a SolverError.
    planner = FlatSlipPlanner()
    td = touchdown_state(0.6, APEX, math.radians(11.0), planner.params)
    assert planner.solve_info(td, GaitCommand(0.6, APEX))["qp_status"] == "optimal"  # constraints active
    monkeypatch.setattr(flat_slip.daqp, "solve", lambda *a, **k: (np.zeros(len(a[1])), 0.0, -1, {}))
    with pytest.raises(SolverError, match="infeasible"):
        planner.plan(td, GaitCommand(0.6, APEX))
    assert planner.value(td, GaitCommand(0.6, APEX)) == math.inf


def test_bad_inputs(planner):
    with pytest.raises(InvalidInputError, match="speed"):
        # |v| <= PLANNER_SPEED_LIMIT = 1.7 m/s
        planner.plan(SagittalState(-0.05, 0.39, 0.6, -0.5), GaitCommand(-1.8, APEX))
    with pytest.raises(InvalidInputError, match="signed forward speed"):
        planner.plan(SagittalState(-0.05, 0.39, 0.6, -0.5), GaitCommand(float("nan"), APEX))
    with pytest.raises(InvalidInputError, match="rest length"):
        planner.plan(SagittalState(-0.3, 0.39, 0.6, -0.5), GaitCommand(0.6, APEX))
    with pytest.raises(InvalidInputError, match="q2"):
        FlatSlipPlanner(q2=[1.0, 2.0])


def test_a_touchdown_a_rounding_error_longer_than_l0_is_a_force_free_touchdown(planner):
    """The leg spring only pushes: within _check_state's rounding tolerance of l0 the initial
    ground force is zero, not a pull outside the friction pyramid (a SolverError before, seen
    once in a speed-steps run on PyBullet); a leg clearly longer than l0 is still not a stance."""
    command = GaitCommand(0.6, APEX)
    angle = planner.nominal(command).touchdown_angle

    def at(length):
        return SagittalState(-length * math.sin(angle), length * math.cos(angle), 0.6, -0.5)

    plan = planner.plan(at(L0 * (1 + 5e-7)), command)
    assert np.linalg.norm(plan.force[0]) < 1e-6  # force-free contact, like a touchdown at l0
    exact = planner.plan(at(L0), command)
    assert plan.duration == pytest.approx(exact.duration, rel=1e-4)
    with pytest.raises(InvalidInputError, match="longer than the rest length"):
        planner.plan(at(L0 * (1 + 1e-5)), command)


# --------------------------------------------------------------------------------------
# Foothold planners
# --------------------------------------------------------------------------------------
def flight_state(pos, vel, contact=(False, False), feet=((0.0, 0.08, 0.0), (0.0, -0.08, 0.0))):
    return CentroidalState(t=0.0, com_pos=np.array(pos, float), com_vel=np.array(vel, float), euler=np.zeros(3),
                           omega=np.zeros(3), foot_pos=np.array(feet, float), contact=np.array(contact))


@pytest.fixture(scope="module")
def value_planner(planner):
    return FlatSlipValuePlanner(stance_planner=planner)


@pytest.mark.parametrize("v", [0.3, 0.6, 1.1])
def test_optimal_angle_at_the_nominal_gait_is_the_fixed_point(value_planner, v):
    fp = passive_fixed_point(v, APEX)
    fh = value_planner.foothold(flight_state([1.0, 0.0, APEX], [v, 0.0, 0.0]), GaitCommand(v, APEX), 0)
    assert abs(math.degrees(fh.touchdown_angle - fp.touchdown_angle)) < 0.2
    # The foothold is the contact point, l0 sin(angle) ahead of the CoM at touchdown.
    t_td = math.sqrt(2 * (APEX - L0 * math.cos(fh.touchdown_angle)) / G)
    assert fh.time_to_touchdown == pytest.approx(t_td, rel=1e-6)
    assert fh.position[0] == pytest.approx(1.0 + v * t_td + L0 * math.sin(fh.touchdown_angle), abs=1e-9)
    assert fh.position[2] == 0.0


def passive_liftoff_speed(v, angle):
    z = L0 * math.cos(angle)
    y0 = [-L0 * math.sin(angle), z, v, -math.sqrt(2 * G * (APEX - z))]

    def rhs(t, y):
        x, z, xd, zd = y
        l = math.hypot(x, z)
        return [xd, zd, K * (L0 - l) * x / (l * M), K * (L0 - l) * z / (l * M) - G]

    def ev(t, y):
        return math.hypot(y[0], y[1]) - L0

    ev.terminal, ev.direction = True, 1
    sol = solve_ivp(rhs, (0, 1), y0, events=ev, rtol=1e-10, atol=1e-12, first_step=1e-5)
    return sol.y_events[0][-1][2]


@pytest.mark.parametrize("dv", [0.15, -0.15])
def test_speed_error_moves_the_foot_to_correct_it(value_planner, dv):
    command = GaitCommand(0.6, APEX)
    fp = passive_fixed_point(0.6, APEX)
    fh = value_planner.foothold(flight_state([0.0, 0.0, APEX], [0.6 + dv, 0.0, 0.0]), command, 0)
    assert math.copysign(1.0, fh.touchdown_angle - fp.touchdown_angle) == math.copysign(1.0, dv)
    # Physically: the passive stance from the chosen touchdown brings the speed back toward
    # the command, more than touching down at the nominal angle does.
    v_chosen = passive_liftoff_speed(0.6 + dv, fh.touchdown_angle)
    v_nominal = passive_liftoff_speed(0.6 + dv, fp.touchdown_angle)
    assert abs(v_chosen - 0.6) < abs(v_nominal - 0.6)
    assert abs(v_chosen - 0.6) < 0.5 * abs(dv)


def test_backward_push_gives_a_negative_angle(value_planner):
    fh = value_planner.foothold(flight_state([0.0, 0.0, 0.45], [-0.3, 0.0, 0.0]), GaitCommand(0.6, APEX), 1)
    assert fh.touchdown_angle < 0.0 and math.isfinite(fh.value)
    assert fh.position[0] < -0.3 * fh.time_to_touchdown + 1e-9  # behind the CoM at touchdown


def test_hopping_in_place_footholds(value_planner):
    command = GaitCommand(0.0, APEX)
    still = value_planner.foothold(flight_state([0.3, 0.0, APEX], [0.0, 0.0, 0.0]), command, 0)
    assert abs(math.degrees(still.touchdown_angle)) < 0.2 and math.isfinite(still.value)
    assert still.position[0] == pytest.approx(0.3 + L0 * math.sin(still.touchdown_angle), abs=1e-9)
    # Drifting forward or backward: the foot lands on the side of the drift, and the passive
    # stance from there takes out most of the drift (solve_ivp, independent of the planner).
    for dv in (0.1, -0.1):
        fh = value_planner.foothold(flight_state([0.3, 0.0, APEX], [dv, 0.0, 0.0]), command, 0)
        assert math.copysign(1.0, fh.touchdown_angle) == math.copysign(1.0, dv) and math.isfinite(fh.value)
        assert abs(passive_liftoff_speed(dv, fh.touchdown_angle)) < 0.5 * abs(dv)
    # A small negative command is accepted and mirrors a small positive one.
    for vx in (0.0, 0.05):
        back = value_planner.foothold(flight_state([0.3, 0.0, APEX], [-vx - 0.002, 0.0, 0.0]),
                                      GaitCommand(-0.002, APEX), 0)
        fwd = value_planner.foothold(flight_state([0.3, 0.0, APEX], [vx + 0.002, 0.0, 0.0]),
                                     GaitCommand(0.002, APEX), 0)
        assert back.touchdown_angle == pytest.approx(-fwd.touchdown_angle, abs=2e-4)
        assert back.position[0] - 0.3 == pytest.approx(-(fwd.position[0] - 0.3), abs=1e-4)
    # The Raibert baseline places the foot under the CoM when hopping in place.
    rb = RaibertPlanner().foothold(flight_state([0.3, 0.0, APEX], [0.0, 0.0, 0.0]), command, 0)
    assert rb.touchdown_angle == 0.0 and rb.position[0] == pytest.approx(0.3)


def test_low_flight_only_searches_reachable_angles(value_planner):
    # CoM below l0 and falling: only |angle| >= acos(h / l0) can touch down.
    fh = value_planner.foothold(flight_state([0.0, 0.0, 0.36], [0.6, 0.0, -0.2]), GaitCommand(0.6, APEX), 0)
    assert abs(fh.touchdown_angle) >= math.acos(0.36 / L0) - 1e-6


def test_stance_mode_targets_the_nominal_next_foothold(value_planner):
    command = GaitCommand(0.6, APEX)
    fp = passive_fixed_point(0.6, APEX)
    state = flight_state([0.02, 0.0, 0.35], [0.6, 0.0, 0.0], contact=(False, True),
                         feet=((-0.1, 0.08, 0.05), (0.0, -0.08, 0.0)))
    fh = value_planner.foothold(state, command, 0)
    assert abs(math.degrees(fh.touchdown_angle - fp.touchdown_angle)) < 0.2
    assert fh.position[0] == pytest.approx(fp.step_length, abs=2e-3)
    assert math.isnan(fh.time_to_touchdown)
    fh2 = value_planner.foothold(state, command, 0, time_to_liftoff=0.1)
    assert fh2.time_to_touchdown == pytest.approx(0.1 + fp.flight_time, abs=2e-3)


def test_stance_mode_uses_the_current_plan(value_planner, planner):
    command = GaitCommand(0.6, APEX)
    plan = planner.plan(touchdown_for(planner, 0.6, 0.1, 0.0), command)
    state = flight_state([0.0, 0.0, 0.36], [0.6, 0.0, 0.0], contact=(True, False))
    fh = value_planner.foothold(state, command, 1, stance_plan=plan)
    lo = plan.liftoff  # relative to the left (stance) foot at the origin
    t_flight = (lo.zd + math.sqrt(lo.zd**2 + 2 * G * (lo.z - L0 * math.cos(fh.touchdown_angle)))) / G
    expected = lo.x + lo.xd * t_flight + L0 * math.sin(fh.touchdown_angle)
    assert fh.position[0] == pytest.approx(expected, abs=1e-9)
    assert fh.time_to_touchdown != fh.time_to_touchdown  # nan: the remaining stance time is unknown
    # The plan lifts off at the commanded state, so the target is the nominal one.
    assert abs(math.degrees(fh.touchdown_angle - passive_fixed_point(0.6, APEX).touchdown_angle)) < 0.5


def test_lateral_rules():
    command = GaitCommand(0.6, APEX)
    state = flight_state([0.0, 0.05, APEX], [0.6, 0.2, 0.0])
    com_line = FlatSlipValuePlanner(lateral_reference=0.0)
    fh = com_line.foothold(state, command, 0)
    y_td = 0.05 + 0.2 * fh.time_to_touchdown
    assert fh.position[1] == pytest.approx(y_td + 0.25 * 0.2 + 0.1 * y_td, abs=1e-9)
    hip = RaibertPlanner(lateral_rule="hip_offset")
    for foot, side in ((0, 1.0), (1, -1.0)):
        fh = hip.foothold(state, command, foot)
        y_td = 0.05 + 0.2 * fh.time_to_touchdown
        assert fh.position[1] == pytest.approx(y_td + side * 0.08 + 0.19 * 0.2, abs=1e-9)
    with pytest.raises(InvalidInputError, match="lateral_rule"):
        RaibertPlanner(lateral_rule="sideways")


def test_lateral_offset_is_bounded_by_friction():
    """At 1.1 m/s sideways the rule asks for 0.28 m; the foot goes 0.7 μ h to the side, no more."""
    command = GaitCommand(0.6, APEX)
    state = flight_state([0.0, 0.0, APEX], [0.6, 1.1, 0.0])
    planner = FlatSlipValuePlanner(lateral_reference=0.0)
    assert planner.lateral.friction_ratio == pytest.approx(0.42)
    fh = planner.foothold(state, command, 0)
    y_td = 1.1 * fh.time_to_touchdown
    h = planner.params.rest_length * math.cos(fh.touchdown_angle)
    assert fh.position[1] - y_td == pytest.approx(0.42 * h, abs=1e-9)
    mirrored = planner.foothold(flight_state([0.0, 0.0, APEX], [0.6, -1.1, 0.0]), command, 1)
    assert mirrored.position[1] + y_td == pytest.approx(-0.42 * h, abs=1e-9)
    with pytest.raises(InvalidInputError, match="friction_ratio"):
        LateralRule(friction_ratio=0.0)


def test_heading_rotates_the_running_frame(value_planner):
    v = 0.6
    psi = math.radians(90.0)
    straight = value_planner.foothold(flight_state([0.0, 0.0, APEX], [v, 0.0, 0.0]), GaitCommand(v, APEX), 0)
    turned = FlatSlipValuePlanner(lateral_reference=0.0).foothold(
        flight_state([0.0, 0.0, APEX], [0.0, v, 0.0]), GaitCommand(v, APEX, heading=psi), 0)
    assert turned.touchdown_angle == pytest.approx(straight.touchdown_angle, abs=1e-6)
    assert turned.position[1] == pytest.approx(straight.position[0], abs=1e-6)
    assert turned.position[0] == pytest.approx(0.0, abs=1e-9)


def test_raibert_baseline():
    rb = RaibertPlanner()
    command = GaitCommand(0.6, APEX)
    fp = passive_fixed_point(0.6, APEX)
    nominal = rb.foothold(flight_state([0.0, 0.0, APEX], [0.6, 0.0, 0.0]), command, 0)
    d = nominal.position[0] - 0.6 * nominal.time_to_touchdown
    assert d == pytest.approx(0.5 * 0.6 * fp.stance_time, abs=1e-9)  # neutral point
    fast = rb.foothold(flight_state([0.0, 0.0, APEX], [0.8, 0.0, 0.0]), command, 0)
    assert fast.touchdown_angle > nominal.touchdown_angle
    assert math.isnan(nominal.value)


def test_foothold_bad_inputs(value_planner):
    with pytest.raises(InvalidInputError, match="foot"):
        value_planner.foothold(flight_state([0, 0, APEX], [0.6, 0, 0]), GaitCommand(0.6, APEX), 2)
    with pytest.raises(InvalidInputError, match="CentroidalState"):
        value_planner.foothold(None, GaitCommand(0.6, APEX), 0)


def test_params_shared_with_the_stance_planner():
    sp = FlatSlipPlanner(params=SlipParams(stiffness=4500.0))
    assert FlatSlipValuePlanner(stance_planner=sp).params.stiffness == 4500.0
