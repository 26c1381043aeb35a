"""The predicted next touchdown of the MPC horizon (:mod:`flatslip.core.control.locomotion`).

The stack predicts the next stance by planning it from the CoM state at the instant the
falling CoM comes within the rest length l0 of the planned foothold (the sagittal leg the stance
planner plans). It used to take the instant the CoM descends to the foothold planner's height
l0 cos(α); with the stance foot measured 0.6 mm below the ground the leg there was 0.1 mm
longer than l0, ``flat_slip`` rejected the state, and the current stance plan stood in for the
predicted one (about 11 non-fatal events per 10 s run).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flatslip.core.control import locomotion
from flatslip.core.control.locomotion import LocomotionStack, time_to_leg_length
from flatslip.core.errors import InvalidInputError
from flatslip.core.numerics.srb import SRBParams
from flatslip.core.types import CentroidalState, GaitCommand
from flatslip.plugins.mpc.srb_convex import SRBConvexMPC
from flatslip.plugins.planners.flat_slip import FlatSlipPlanner
from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner

G = 9.81
L0 = 0.40
E = np.array([1.0, 0.0, 0.0])
CMD = GaitCommand(speed=0.6, apex_height=0.41)


def _ballistic(start: np.ndarray, tau):
    tau = np.asarray(tau, float)[..., None]
    return start[:3] + start[3:] * tau + np.array([0.0, 0.0, -0.5 * G]) * tau**2


def _sagittal_length(p: np.ndarray, foot: np.ndarray) -> np.ndarray:
    d = p - foot
    return np.hypot(d[..., 0], d[..., 2])


# -- the crossing ------------------------------------------------------------------------------
@pytest.mark.parametrize("vx, foot_x, foot_y", [(0.6, 0.30, 0.05), (0.6, 0.25, -0.04), (-0.4, -0.20, 0.0),
                                                (0.0, 0.02, 0.08)])
def test_time_to_leg_length_is_the_first_falling_entry_of_a_dense_sampling(vx, foot_x, foot_y):
    start = np.array([0.0, 0.0, 0.41, vx, 0.02, 0.3])  # just after lift-off, rising
    foot = np.array([foot_x, foot_y, 0.0])
    tau = time_to_leg_length(start, foot, E, L0, G)
    assert tau is not None
    # The leg is exactly l0 there (the lateral offset foot_y is not part of the sagittal leg).
    assert _sagittal_length(_ballistic(start, tau), foot) == pytest.approx(L0, abs=1e-12)
    # Independent check: the first sample where the leg is shorter than l0 while the CoM falls.
    ts = np.linspace(0.0, 1.0, 200001)
    inside = (_sagittal_length(_ballistic(start, ts), foot) < L0) & (start[5] - G * ts < 0.0)
    assert inside.any()
    assert tau == pytest.approx(ts[np.argmax(inside)], abs=1e-5)
    assert start[5] - G * tau < 0.0


def test_time_to_leg_length_has_no_answer_for_an_unreachable_foot_or_a_leg_already_short():
    start = np.array([0.0, 0.0, 0.41, 0.6, 0.0, 0.3])
    # 1 m ahead: the CoM lands (z = 0 at 0.37 s, x = 0.22 m) long before the leg could reach.
    assert time_to_leg_length(start, np.array([1.0, 0.0, 0.0]), E, L0, G) is None
    # The foot under the CoM and the CoM lower than l0 at its apex: never an l0 touchdown.
    low = np.array([0.0, 0.0, 0.35, 0.0, 0.0, 0.3])
    assert time_to_leg_length(low, np.array([0.0, 0.0, 0.0]), E, L0, G) is None


# -- the rejected state of the closed loop -----------------------------------------------------
def _recorded_touchdown() -> CentroidalState:
    """The first touchdown of ``flatslip run --backend mujoco --scenario fixed-speed`` (t = 0.098 s,
    ground-truth estimator): the left foot's contact point is measured 0.6 mm below the ground."""
    return CentroidalState(
        t=0.098,
        com_pos=np.array([5.8800699185089018e-02, -1.0975990603004047e-06, 3.9241410082652478e-01]),
        com_vel=np.array([6.0003407158272559e-01, -1.3655856384422056e-05, -9.6133833193290097e-01]),
        euler=np.array([0.01623707796575752, -0.0200695733365449, 0.00630355574165738]),
        omega=np.array([0.12472704608849623, -0.3588076122624844, 0.0353216269549815]),
        foot_pos=np.array([[0.08063776074098919, 0.0162320620969944, -0.00060453880452589],
                           [0.00275644227629038, -0.07202846705481801, 0.05504149661136395]]),
        contact=np.zeros(2, bool))


def _stack() -> LocomotionStack:
    stance = FlatSlipPlanner()
    return LocomotionStack(stance, FlatSlipValuePlanner(stance_planner=stance), SRBConvexMPC(), SRBParams())


def _predicted_stance(stack: LocomotionStack, state: CentroidalState):
    segs = stack._segments(state, CMD)
    nxt = [s for s in segs[1:] if s.foot is not None]
    assert len(nxt) == 1 and nxt[0].foot == stack.next_foot
    return segs, nxt[0]


def test_the_height_touchdown_of_the_recorded_state_is_rejected_and_reproduces_the_fault(monkeypatch):
    """Reproduction: with the old rule (the height l0 cos α; time_to_leg_length finding nothing
    falls back to it) the predicted touchdown state is a leg longer than l0."""
    monkeypatch.setattr(locomotion, "time_to_leg_length", lambda *a, **k: None)
    stack = _stack()
    state = _recorded_touchdown()
    stack.reset(state, CMD)
    faults = stack.drain_faults()
    assert [(f.layer, f.kind) for f in faults] == [("stance_planner", "solver_failure")]
    assert "longer than the rest length" in faults[0].message
    # The state it rejected: the CoM at the height l0 cos α above the foothold, 0.1 mm too far.
    segs, nxt = _predicted_stance(stack, state)
    flight = segs[1]
    alpha = stack.foothold.touchdown_angle
    p_td = _ballistic(flight.start, nxt.t0 - flight.t0)
    assert p_td[2] == pytest.approx(L0 * math.cos(alpha), abs=1e-12)
    excess = _sagittal_length(p_td, np.asarray(stack.foothold.position)) - L0
    assert 5e-5 < excess < 2e-4
    td = stack._sagittal(p_td, flight.start[3:] - np.array([0.0, 0.0, G * (nxt.t0 - flight.t0)]),
                         stack.foothold.position, CMD)
    with pytest.raises(InvalidInputError, match="longer than the rest length"):
        stack.stance_planner.plan(td, CMD)
    assert nxt.plan is stack.plan  # the current stance plan stood in for the predicted one


def test_the_recorded_state_now_plans_the_predicted_touchdown_at_leg_length_l0():
    stack = _stack()
    state = _recorded_touchdown()
    stack.reset(state, CMD)
    assert stack.drain_faults() == []
    segs, nxt = _predicted_stance(stack, state)
    assert nxt.plan is not stack.plan
    # The predicted stance starts at a touchdown: leg exactly l0, from the foothold.
    assert math.hypot(nxt.plan.x[0], nxt.plan.z[0]) == pytest.approx(L0, abs=1e-9)
    c = np.asarray(stack.foothold.position)
    p_td = _ballistic(segs[1].start, nxt.t0 - segs[1].t0)
    assert nxt.plan.x[0] == pytest.approx(float((p_td - c) @ E), abs=1e-12)
    # It is that stance's own plan, not a copy: the same as planning that touchdown directly.
    v_td = segs[1].start[3:] - np.array([0.0, 0.0, G * (nxt.t0 - segs[1].t0)])
    direct = stack.stance_planner.plan(stack._sagittal(p_td, v_td, c, CMD), CMD)
    assert nxt.plan.duration == pytest.approx(direct.duration, rel=1e-12)
    np.testing.assert_allclose(nxt.plan.coefficients, direct.coefficients, atol=1e-12)
    # ... and the instant moved by a fraction of a millisecond from the height l0 cos α.
    tau_h = stack._time_to_height(segs[1].start[2], segs[1].start[5], stack._touchdown_height(), G)
    assert abs((nxt.t0 - segs[1].t0) - tau_h) < 2e-3
    # The MPC problem has the predicted stance on the next foot's contact schedule.
    problem = stack.build_problem(state, CMD)
    assert problem.contact[:, stack.next_foot].any()


# -- the closed loop ---------------------------------------------------------------------------
def test_a_normal_fixed_speed_run_records_no_stance_planner_events():
    """``flatslip run`` (fixed-speed, MuJoCo, reference stack): no stance-planner fault at all
    (it had 11), and the run still passes its criteria."""
    pytest.importorskip("mujoco")
    from flatslip.core.runtime.runner import Perturbations
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.sensors import SensorNoise
    from flatslip.core.runtime.session import run_scenario

    status, metrics, _ = run_scenario(load_scenario("fixed-speed"), {"backend": "mujoco"}, plots=False,
                                      perturbations=Perturbations(sensor_noise=SensorNoise.default()))
    assert status == 0 and metrics["passed"], metrics["criteria"]
    assert [e for e in metrics["events"] if e["layer"] == "stance_planner"] == []


# -- a measured touchdown with the leg still longer than l0 ------------------------------------
def _long_leg_touchdown(excess: float = 5e-4) -> CentroidalState:
    """The foot on the ground (0.3 mm below it, as MuJoCo measures contacts) while the CoM is
    still ``excess`` m farther than l0 from it in the sagittal plane, falling: what the first
    touchdown after a lateral push looks like (the leg was 0.4007 m, t = 1.57 s, push at 1.3 s)."""
    angle, length = 0.14, L0 + excess
    foot = np.array([0.30, 0.05, -3e-4])
    com = foot + np.array([-length * math.sin(angle), -0.04, length * math.cos(angle)])
    return CentroidalState(t=1.57, com_pos=com, com_vel=np.array([0.62, -0.15, -0.52]), euler=np.zeros(3),
                           omega=np.zeros(3), foot_pos=np.array([foot, [0.12, -0.09, 0.05]]),
                           contact=np.array([True, False]))


def test_a_touchdown_with_the_leg_longer_than_l0_was_rejected(monkeypatch):
    """Reproduction (the old rule: plan the measured state; time_to_leg_length finding nothing
    falls back to it): the stance planner rejects the state and the previous plan is kept."""
    monkeypatch.setattr(locomotion, "time_to_leg_length", lambda *a, **k: None)
    stack = _stack()
    stack.reset(_long_leg_touchdown(), CMD)
    faults = [f for f in stack.drain_faults() if f.message.endswith("the previous stance plan is kept")]
    assert len(faults) == 1 and "longer than the rest length" in faults[0].message


def test_a_touchdown_with_the_leg_longer_than_l0_plans_the_stance_from_where_it_reaches_l0():
    stack = _stack()
    state = _long_leg_touchdown()
    stack.reset(state, CMD)
    assert stack.drain_faults() == []
    assert stack.plan is not None and math.hypot(stack.plan.x[0], stack.plan.z[0]) == pytest.approx(L0, abs=1e-9)
    # The stance starts where the CoM, flying on from the measured state, is l0 from the foot:
    # about 1 ms later for 0.5 mm at a closing speed of about 0.5 m/s.
    tau = stack.t_touchdown - state.t
    assert 2e-4 < tau < 3e-3
    start = np.concatenate([state.com_pos, state.com_vel])
    p, v = _ballistic(start, tau), start[3:] - np.array([0.0, 0.0, G * tau])
    direct = stack.stance_planner.plan(stack._sagittal(p, v, stack.stance_pos[0], CMD), CMD)
    np.testing.assert_allclose(stack.plan.coefficients, direct.coefficients, atol=1e-12)
    # Before that instant the MPC reference holds the touchdown state, and the foot is in stance.
    problem = stack.build_problem(state, CMD)
    assert problem.contact[0, 0] and not problem.contact[0, 1]


# -- push recovery in every phase (issue 13) ---------------------------------------------------
def _stance_state(t: float, com, vel, left, right, contact=(True, False)) -> CentroidalState:
    return CentroidalState(t=t, com_pos=np.array(com, float), com_vel=np.array(vel, float), euler=np.zeros(3),
                           omega=np.zeros(3), foot_pos=np.array([left, right], float), contact=np.array(contact))


def test_a_crossover_beyond_the_limit_makes_the_stance_foot_step_again():
    """Early in a left stance with the CoM moving left at 1 m/s, the right foot's foothold lies
    far left of the CoM: the left foot steps again instead; a mild lateral speed alternates."""
    fast = _stance_state(0.0, [0.0, 0.0, 0.37], [0.6, 1.0, -0.5], [0.02, 0.02, 0.0], [-0.1, -0.1, 0.06])
    stack = _stack()
    stack.reset(fast, CMD)
    assert stack.organizer.stance_foot == 0
    assert stack.next_foot == 0 and stack.same_foot_steps == [(0.0, 0)]
    # The foothold is on the left foot's own side of the CoM's predicted touchdown position.
    assert stack._crossover(fast, stack.foothold, 0, 0.0, CMD) < 0.0
    slow = _stance_state(0.0, [0.0, 0.0, 0.37], [0.6, 0.1, -0.5], [0.02, 0.02, 0.0], [-0.1, -0.1, 0.06])
    stack = _stack()
    stack.reset(slow, CMD)
    assert stack.next_foot == 1 and stack.same_foot_steps == []
    # Without the limit the stack always alternates.
    stack = LocomotionStack(FlatSlipPlanner(), FlatSlipValuePlanner(), SRBConvexMPC(), SRBParams(),
                            locomotion.LocomotionConfig(crossover_limit=None))
    stack.reset(fast, CMD)
    assert stack.next_foot == 1


def test_the_other_foot_landing_after_an_overlong_stance_is_a_touchdown():
    org = locomotion.ModeOrganizer()
    state = _stance_state(0.0, [0.0, 0.0, 0.38], [0.6, 0.0, -0.3], [0.0, 0.1, 0.0], [0.0, -0.1, 0.04])
    org.reset(state)
    assert org.phase == locomotion.LEFT_STANCE
    both = _stance_state(0.2, [0.0, 0.0, 0.36], [0.6, 0.0, -0.3], [0.0, 0.1, 0.0], [0.1, -0.1, 0.0],
                         contact=(True, True))
    assert org.update(both) is None  # within its plan the stance goes on
    assert org.update(both, stance_over=True) == ("touchdown", 1)
    assert org.phase == locomotion.RIGHT_STANCE
    rising = _stance_state(0.4, [0.0, 0.0, 0.36], [0.6, 0.0, 0.3], [0.0, 0.1, 0.0], [0.1, -0.1, 0.0],
                           contact=(True, True))
    assert org.update(rising, stance_over=True) is None  # a rising CoM is not landing


def test_a_touchdown_short_in_the_sagittal_plane_with_the_whole_leg_at_l0_plans_from_l0():
    """After a sideways step the foot lands with its sagittal leg 1 cm short and the whole leg
    longer than l0: the stance starts force-free, planned from the sagittal leg at l0."""
    foot = np.array([0.30, 0.20, 0.0])
    com = foot + np.array([-0.03, -0.16, 0.385])
    state = _stance_state(1.0, com, [0.45, 1.0, -0.5], foot, [0.2, -0.1, 0.05])
    stack = _stack()
    stack.reset(state, CMD)
    assert stack.drain_faults() == []
    assert math.hypot(stack.plan.x[0], stack.plan.z[0]) == pytest.approx(L0, abs=1e-9)
    # A sagittal shortfall within the measurement scatter (1 mm) is planned as measured.
    com = foot + np.array([-0.03, -0.02, math.sqrt((L0 - 1e-3) ** 2 - 0.03 ** 2)])
    stack = _stack()
    stack.reset(_stance_state(1.0, com, [0.6, 0.0, -0.5], foot, [0.2, -0.1, 0.05]), CMD)
    assert math.hypot(stack.plan.x[0], stack.plan.z[0]) == pytest.approx(L0 - 1e-3, abs=1e-9)
