"""The reduced-order closed loop: stance planner + foothold planner + ``srb_convex`` on the SRB.

Pass criteria are the MPC issue's, asserted from the simulated trajectory (the loop's log and
:mod:`flatslip.core.analysis.metrics`), never from the controller's belief.
"""

from __future__ import annotations

import numpy as np
import pytest

from flatslip.core.analysis import metrics
from flatslip.core.control.locomotion import (
    FLIGHT,
    LEFT_STANCE,
    RIGHT_STANCE,
    LocomotionConfig,
    LocomotionStack,
    ModeOrganizer,
)
from flatslip.core.numerics.srb import SRBParams, run_reduced_order, srb_params_from_robot
from flatslip.core.runtime.scenarios import Scenario, SpeedSchedule, load_scenario
from flatslip.core.types import CentroidalState, GaitCommand
from flatslip.plugins.mpc.srb_convex import SRBConvexMPC

flat_slip = pytest.importorskip("flatslip.plugins.planners.flat_slip")
flat_slip_value = pytest.importorskip("flatslip.plugins.planners.flat_slip_value")
raibert = pytest.importorskip("flatslip.plugins.planners.raibert")


def make_stack(foothold: str = "flat_slip_value", mpc_options: dict | None = None, **config) -> LocomotionStack:
    stance = flat_slip.FlatSlipPlanner()
    if foothold == "flat_slip_value":
        fh = flat_slip_value.FlatSlipValuePlanner(stance_planner=stance)
    else:
        fh = raibert.RaibertPlanner()
    return LocomotionStack(stance, fh, SRBConvexMPC(**(mpc_options or {})), SRBParams(),
                           LocomotionConfig(**config))


def _state(t=0.0, z=0.40, vz=-0.5, feet_z=(0.05, 0.05), contact=(False, False)):
    return CentroidalState(t=t, com_pos=np.array([0.0, 0.0, z]), com_vel=np.array([0.6, 0.0, vz]),
                           euler=np.zeros(3), omega=np.zeros(3),
                           foot_pos=np.array([[0.1, 0.0, feet_z[0]], [0.0, 0.0, feet_z[1]]]),
                           contact=np.array(contact))


# -- plumbing --------------------------------------------------------------------------------
def test_mode_organizer_uses_the_paper_criteria():
    org = ModeOrganizer(min_phase=0.0)
    org.reset(_state())
    assert org.phase == FLIGHT
    # (10) needs a falling CoM: a foot on the ground while rising is not a touchdown.
    assert org.update(_state(t=0.01, vz=+0.3, feet_z=(0.0, 0.05), contact=(True, False))) is None
    assert org.update(_state(t=0.02, vz=-0.3, feet_z=(0.0, 0.05), contact=(True, False))) == ("touchdown", 0)
    assert org.phase == LEFT_STANCE
    # (9) needs both feet off the ground and a rising CoM.
    assert org.update(_state(t=0.1, vz=-0.1, feet_z=(0.02, 0.05))) is None
    assert org.update(_state(t=0.2, vz=+0.4, feet_z=(0.0, 0.05), contact=(True, False))) is None
    assert org.update(_state(t=0.3, vz=+0.4, feet_z=(0.02, 0.05))) == ("liftoff", 0)
    assert org.update(_state(t=0.4, vz=-0.4, feet_z=(0.05, 0.0), contact=(False, True))) == ("touchdown", 1)
    assert org.phase == RIGHT_STANCE


def test_mpc_problem_grid_is_event_aligned_and_references_follow_the_plans():
    stack = make_stack()
    cmd = GaitCommand(0.6, 0.41)
    # Mid-flight, falling toward the left foot's touchdown.
    state = CentroidalState(t=1.0, com_pos=np.array([0.0, 0.0, 0.405]), com_vel=np.array([0.6, 0.0, -0.3]),
                            euler=np.zeros(3), omega=np.zeros(3),
                            foot_pos=np.array([[0.0, 0.0, 0.05], [-0.2, 0.0, 0.05]]), contact=np.zeros(2, bool))
    stack.reset(state, cmd)
    problem = stack.build_problem(state, cmd)
    cfg = stack.config
    assert problem.dt.sum() == pytest.approx(cfg.horizon)
    assert np.all(problem.dt <= cfg.mpc_dt + 1e-12)
    t_nodes = state.t + np.cumsum(problem.dt)
    # The schedule: flight, then a left stance, then flight again.
    stance_steps = np.nonzero(problem.contact[:, 0])[0]
    assert stance_steps.size > 0 and not problem.contact[:, 1].any()
    assert np.all(np.diff(stance_steps) == 1)
    # Touchdown and lift-off fall on step boundaries: equal steps inside each phase.
    first, last = stance_steps[0], stance_steps[-1]
    assert np.allclose(problem.dt[first:last + 1], problem.dt[first])
    assert np.allclose(problem.dt[:first], problem.dt[0])
    # Flight before touchdown is ballistic from the current state.
    tau = t_nodes[:first] - state.t
    np.testing.assert_allclose(problem.x_ref[:first, 5], 0.405 - 0.3 * tau - 0.5 * 9.81 * tau**2, atol=1e-12)
    np.testing.assert_allclose(problem.x_ref[:first, 3], 0.6 * tau, atol=1e-12)
    # The touchdown happens at the foothold's touchdown height l0 cos(angle).
    t_td = t_nodes[first - 1]
    z_td = 0.405 - 0.3 * (t_td - state.t) - 0.5 * 9.81 * (t_td - state.t) ** 2
    assert z_td == pytest.approx(stack.rest_length * np.cos(stack.foothold.touchdown_angle), abs=1e-9)
    # During the predicted stance the foot is the foothold and the sagittal reference comes
    # from a stance plan (its CoM height dips below the touchdown height, unlike a flight).
    np.testing.assert_allclose(problem.foot_pos[stance_steps, 0], np.tile(stack.foothold.position, (stance_steps.size, 1)))
    assert problem.x_ref[stance_steps, 5].min() < z_td - 0.02
    # Constant lateral and orientation references.
    assert np.all(problem.x_ref[:, 4] == 0.0) and np.all(problem.x_ref[:, 0:3] == 0.0)
    solution = stack.mpc.solve(problem)
    assert solution.ok


def test_srb_params_come_from_the_robot_model():
    models = pytest.importorskip("flatslip.models")
    try:
        robot = models.load_robot()
    except Exception as exc:  # noqa: BLE001 - model under construction in another issue
        pytest.skip(f"robot model not loadable: {exc}")
    params = srb_params_from_robot(robot)
    assert params.source == "robot URDF (pinocchio)"
    assert params.mass == pytest.approx(7.95, abs=1e-6)
    # The paper's Table I values, computed at the nominal posture.
    np.testing.assert_allclose(np.diag(params.inertia), [0.1387, 0.0891, 0.1228], atol=5e-4)


def test_force_weights_in_si_units_make_the_srb_fall():
    """The documented decision: R_k as printed read in N⁻² falls in the first stance."""
    sc = load_scenario("fixed-speed").with_overrides(duration=1.0)
    result = run_reduced_order(sc, make_stack(mpc_options={"force_unit": 1.0}))
    assert result.fell and result.fall_time < 0.5
    ok = run_reduced_order(sc, make_stack())
    assert not ok.fell


# -- the closed-loop runs -------------------------------------------------------------
def _flights_between(result, t0, t1):
    return metrics.in_window(metrics.flight_phases(result.log), t0, t1)


def test_fixed_speed_20s():
    sc = load_scenario("fixed-speed").with_overrides(duration=20.0)
    result = run_reduced_order(sc, make_stack())
    assert not result.fell
    m = metrics.compute_metrics(result.log, sc.apex)
    assert m["alternating"] and m["n_stances"] >= 60
    last = _flights_between(result, 10.0, 20.0)
    assert len(last) >= 30
    assert max(abs(p.mean_vx - 0.6) for p in last) < 0.05
    assert max(abs(p.apex - 0.41) for p in last) < 0.02
    assert m["flight_vx_error_mps"] < 0.05 and m["apex_error_m"] < 0.02
    assert result.mpc_failures == 0


def test_speed_commands_from_0_3_to_1_1_are_reached_within_3s():
    values = (0.3, 0.6, 0.9, 1.1, 0.6)
    times = tuple(3.0 * i for i in range(len(values)))
    sc = Scenario("steps-0.3-1.1", 15.0, SpeedSchedule(times, values, "step"))
    result = run_reduced_order(sc, make_stack())
    assert not result.fell
    phases = metrics.flight_phases(result.log)
    for t, v in zip(times[1:], values[1:]):
        assert metrics.time_to_reach(phases, t, v, 0.05) < 3.0, f"{v} m/s not reached within 3 s of t = {t} s"
        # ... and held until the next change.
        held = [p for p in metrics.in_window(phases, t + 1.0, t + 3.0) if p.t_end < t + 3.0]
        assert held and max(abs(p.mean_vx - v) for p in held) < 0.05


def test_speed_ramp_to_1_1():
    sc = load_scenario("speed-ramp")
    result = run_reduced_order(sc, make_stack())
    assert not result.fell
    last = _flights_between(result, sc.duration - 2.0, sc.duration)
    assert last and max(abs(p.mean_vx - 1.1) for p in last) < 0.08


@pytest.mark.parametrize("name", ["push-vertical", "push-lateral"])
def test_push_recovery(name):
    sc = load_scenario(name)
    result = run_reduced_order(sc, make_stack())
    assert not result.fell
    pushes = result.log["pushes"]
    assert pushes.shape == (1, 4) and pushes[0, 0] >= 1.2 - 1e-9
    i = int(np.searchsorted(result.log["t"], pushes[0, 0]))
    assert not result.log["contact"][i].any()  # applied in flight
    np.testing.assert_allclose(pushes[0, 1:], sc.pushes[0].impulse)
    phases = metrics.flight_phases(result.log)
    assert metrics.recovery_time(phases, pushes[0, 0], sc.apex, 0.1, 0.03) < 3.0
    m = metrics.compute_metrics(result.log, sc.apex)
    assert m["flight_vx_error_mps"] < 0.05 and m["apex_error_m"] < 0.02
    # Alternating stances from 3 s after the push (issue 13's "recovered"): the recovery itself
    # may step twice on one foot instead of crossing the legs.
    later = [st for st in metrics.stances(result.log) if st.t_start >= pushes[0, 0] + 3.0]
    assert len(later) >= 4 and metrics.alternates(later)
    if name == "push-lateral":
        # The push moved the CoM sideways and the run came back under control (no roll-over).
        assert 0.03 < m["max_lateral_drift_m"] < 0.3
        assert np.max(np.abs(result.log["base_omega"][-500:, 0])) < 1.0


def test_raibert_baseline_runs_in_the_loop():
    sc = load_scenario("fixed-speed").with_overrides(duration=6.0)
    result = run_reduced_order(sc, make_stack(foothold="raibert"))
    assert not result.fell
    m = metrics.compute_metrics(result.log, sc.apex, window=3.0)
    assert m["flight_vx_error_mps"] < 0.05 and m["apex_error_m"] < 0.02


def test_template_command_writes_metrics_and_log(tmp_path):
    import json

    from flatslip.core.cli import main

    out = tmp_path / "run"
    status = main(["template", "--scenario", "push-lateral", "--duration", "2.0", "--out", str(out), "--quiet"])
    assert status == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("fell", "n_stances", "flight_vx_error_mps", "apex_error_m", "timing_ms", "plugins"):
        assert key in m
    assert m["fell"] is False and m["n_stances"] >= 5 and m["plugins"]["mpc"] == "srb_convex"
    log = np.load(out / "log.npz")
    assert log["com_pos"].shape == (log["t"].shape[0], 3) and log["contact"].dtype == bool
    assert log["pushes"].shape == (1, 4)
    assert main(["template", "--mpc", "nope", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert main(["template", "--speed", "7", "--quiet"]) == 2
