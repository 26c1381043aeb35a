"""Lateral speed, yaw rate, heading and backward commands (issue 16): parsing, the planning
stack's references, the criteria and the top view on synthetic data, and closed-loop runs on
both backends judged from the simulator's log."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flatslip.core.analysis import criteria as C
from flatslip.core.analysis.plots import commanded_path
from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime import scenarios as S
from flatslip.core.runtime.scenarios import CommandSchedule, Scenario, load_scenario, scenario_from_dict
from flatslip.core.types import (
    COMMAND_HEADING_RANGE,
    COMMAND_LATERAL_SPEED_RANGE,
    COMMAND_SPEED_RANGE,
    COMMAND_YAW_RATE_RANGE,
    GaitCommand,
)

BACKENDS = ("mujoco", "pybullet")


# -- parsing ----------------------------------------------------------------------------------
@pytest.mark.parametrize("key", ["lateral_speed", "yaw_rate", "heading"])
def test_each_command_is_a_constant_or_a_table_like_speed(key):
    const = scenario_from_dict({"duration": 4.0, key: 0.25})
    assert getattr(const, key) == CommandSchedule.constant(0.25, key)
    table = scenario_from_dict({"duration": 4.0, key: {"times": [0.0, 2.0], "values": [0.0, 0.25],
                                                        "interpolation": "linear"}})
    sched = getattr(table, key)
    assert sched.quantity == key and sched(1.0) == pytest.approx(0.125)
    assert table.as_dict()[key] == {"times": [0.0, 2.0], "values": [0.0, 0.25], "interpolation": "linear"}


@pytest.mark.parametrize("key, bounds, unit", [("lateral_speed", COMMAND_LATERAL_SPEED_RANGE, "m/s"),
                                               ("yaw_rate", COMMAND_YAW_RATE_RANGE, "rad/s"),
                                               ("heading", COMMAND_HEADING_RANGE, "rad")])
def test_out_of_range_values_name_the_field_and_the_valid_range(key, bounds, unit):
    assert S.COMMANDS[key] == (bounds, unit)  # one definition of each range
    bad = bounds[1] + 0.1
    with pytest.raises(InvalidInputError, match=rf"'{key}' = {bad} {unit} is out of range; valid"):
        scenario_from_dict({"duration": 4.0, key: bad})
    with pytest.raises(InvalidInputError, match=rf"field '{key}'.*out of range"):
        scenario_from_dict({"duration": 4.0, key: {"times": [0.0, 1.0], "values": [0.0, bad]}})
    with pytest.raises(InvalidInputError, match=rf"unknown field\(s\) \['valuez'\] in \[{key}\]"):
        scenario_from_dict({"duration": 4.0, key: {"times": [0.0], "valuez": [0.0]}})
    with pytest.raises(InvalidInputError, match=rf"field '{key}' must be a number in {unit}"):
        scenario_from_dict({"duration": 4.0, key: "fast"})


def test_yaw_rate_and_heading_together_are_bad_input(tmp_path):
    with pytest.raises(InvalidInputError, match="'yaw_rate' and 'heading' are both given"):
        scenario_from_dict({"duration": 4.0, "yaw_rate": 0.5, "heading": 1.0})
    path = tmp_path / "both.toml"
    path.write_text("duration = 4.0\nyaw_rate = 0.5\n[heading]\ntimes = [0.0]\nvalues = [1.0]\n")
    with pytest.raises(InvalidInputError, match="both.toml.*'yaw_rate' and 'heading' are both given"):
        load_scenario(path)
    with pytest.raises(InvalidInputError, match="both given"):
        Scenario("x", 4.0, CommandSchedule.constant(0.6), yaw_rate=CommandSchedule.constant(0.5, "yaw_rate"),
                 heading=CommandSchedule.constant(1.0, "heading"))
    with pytest.raises(InvalidInputError, match="--yaw-rate and --heading are both given"):
        load_scenario("fixed-speed").with_overrides(yaw_rate=0.5, heading=1.0)


def test_the_cli_flags_override_and_refuse_bad_values(capsys, tmp_path):
    from flatslip.core.cli import main

    sc = load_scenario("heading-steps").with_overrides(yaw_rate=0.3, lateral_speed=-0.2, speed=-0.3)
    assert sc.heading is None and sc.yaw_rate(5.0) == 0.3 and sc.lateral_speed(0.0) == -0.2
    assert sc.command(2.0) == GaitCommand(-0.3, 0.41, -0.2, pytest.approx(0.6), 0.3)
    assert load_scenario("turn-circle").with_overrides(heading=1.0).yaw_rate is None
    for args, words in ((["--yaw-rate", "0.5", "--heading", "1"], "both given"),
                        (["--lateral-speed", "0.9"], "'lateral_speed' = 0.9 m/s is out of range"),
                        (["--yaw-rate", "nan"], "'yaw_rate' must be a finite number")):
        out = tmp_path / "x"
        assert main(["run", *args, "--out", str(out), "--quiet"]) == 2, args
        assert words in capsys.readouterr().err
        assert not out.exists()


def test_backward_speeds_are_accepted_down_to_the_shared_range():
    lo = COMMAND_SPEED_RANGE[0]
    assert lo < 0 and S.SPEED_RANGE == COMMAND_SPEED_RANGE
    assert scenario_from_dict({"duration": 4.0, "speed": -0.3}).command(0.0).speed == -0.3
    assert load_scenario("fixed-speed").with_overrides(speed=lo).speed(0.0) == lo
    with pytest.raises(InvalidInputError, match="out of range"):
        scenario_from_dict({"duration": 4.0, "speed": lo - 0.1})


@pytest.mark.parametrize("interpolation", ["step", "linear"])
def test_the_heading_of_a_yaw_rate_is_its_exact_integral(interpolation):
    sched = CommandSchedule((1.0, 2.0, 4.0), (0.2, 0.5, -0.1), interpolation, "yaw_rate")
    sc = Scenario("turn", 6.0, CommandSchedule.constant(0.6), yaw_rate=sched)
    ts = np.linspace(0.0, 6.0, 60001)
    numeric = np.concatenate([[0.0], np.cumsum(0.5 * np.diff(ts) * (np.vectorize(sched)(ts)[1:]
                                                                       + np.vectorize(sched)(ts)[:-1]))])
    for t in (0.0, 0.5, 1.0, 1.7, 2.0, 3.3, 4.0, 5.9):
        cmd = sc.command(t)
        assert cmd.heading == pytest.approx(numeric[int(round(t * 10000))], abs=2e-4)
        assert cmd.yaw_rate == sched(t)
    # A heading schedule gives its value and, on a linear piece, its slope as the yaw rate.
    hs = Scenario("h", 6.0, CommandSchedule.constant(0.6), heading=CommandSchedule((1.0, 3.0), (0.0, 1.0), "linear",
                                                                                  "heading"))
    assert hs.command(2.0).heading == pytest.approx(0.5) and hs.command(2.0).yaw_rate == pytest.approx(0.5)
    assert hs.command(4.0).yaw_rate == 0.0


def test_the_builtin_command_scenarios():
    circle = load_scenario("turn-circle")
    assert circle.command(circle.duration).heading >= 2.0 * math.pi  # a full circle
    assert circle.speed(0.0) / circle.yaw_rate(5.0) == pytest.approx(1.2)  # radius v / ω
    assert load_scenario("heading-steps").heading.change_times() == [2.0, 5.0]
    assert load_scenario("lateral-steps").lateral_speed.values == (0.0, 0.3, -0.3)
    assert load_scenario("backward").speed(0.0) == -0.3


def test_the_circle_example_file_is_a_full_circle():
    from pathlib import Path

    sc = load_scenario(Path(__file__).resolve().parents[1] / "examples" / "scenarios" / "circle.toml")
    assert sc.yaw_rate is not None and sc.command(sc.duration).heading >= 2.0 * math.pi


# -- the planning stack's references -------------------------------------------------------------
def _stack():
    from flatslip.core.control.locomotion import LocomotionStack
    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC
    from flatslip.plugins.planners.flat_slip import FlatSlipPlanner
    from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner

    stance = FlatSlipPlanner()
    return LocomotionStack(stance, FlatSlipValuePlanner(stance_planner=stance), SRBConvexMPC())


def _flight_state(t: float, yaw: float = 0.0):
    from flatslip.core.types import CentroidalState

    return CentroidalState(t=t, com_pos=np.array([0.3 * t, 0.0, 0.43]), com_vel=np.array([0.6, 0.0, 0.0]),
                           euler=np.array([0.0, 0.0, yaw]), omega=np.zeros(3),
                           foot_pos=np.array([[0.3 * t, 0.08, 0.05], [0.3 * t, -0.08, 0.05]]),
                           contact=np.zeros(2, bool))


def test_a_heading_step_becomes_a_rate_and_acceleration_limited_turn():
    stack = _stack()
    cfg = stack.config
    cmd = GaitCommand(0.6, 0.41, heading=math.pi / 4)
    stack.heading_reference, stack._t_last_tick = 0.0, 0.0
    refs, rates = [], []
    for k in range(1, 1001):
        ref = stack.reference(_flight_state(0.002 * k), cmd)
        refs.append(ref.heading)
        rates.append(ref.yaw_rate)
    refs, rates = np.array(refs), np.array(rates)
    assert np.all(np.diff(refs) >= -1e-12) and refs.max() <= math.pi / 4 + 1e-12  # no overshoot
    assert np.abs(rates).max() <= cfg.max_heading_rate + 1e-9
    k = int(np.argmax(refs >= math.pi / 4 - 1e-9))  # the arrival tick
    jumps = np.abs(np.diff(rates))
    # The last steps land on the command: a small discrete stop, elsewhere the acceleration limit.
    assert np.delete(jumps, [k - 2, k - 1, k]).max() <= cfg.max_heading_acceleration * 0.002 + 1e-9
    assert jumps[k - 2:k + 1].max() < 0.1
    # 45° at 1 rad/s and 2 rad/s²: 0.5 s up, 0.29 s cruising, 0.5 s down.
    assert 1.2 < 0.002 * (k + 1) < 1.4


def test_the_mpc_tracks_the_yaw_rate_and_an_unwrapped_heading():
    stack = _stack()
    heading = 2.0 * math.pi + 0.2  # a turn later: the estimate's yaw is wrapped to 0.21
    cmd = GaitCommand(0.6, 0.41, heading=heading, yaw_rate=0.5)
    state = _flight_state(0.0, yaw=0.21)
    stack.reset(state, cmd)
    problem = stack.build_problem(state, stack.reference(state, cmd))
    t = np.cumsum(problem.dt)
    np.testing.assert_allclose(problem.x_ref[:, 2], 0.2 + 0.5 * t, atol=1e-9)
    np.testing.assert_allclose(problem.x_ref[:, 8], 0.5)
    # The velocity reference turns with the heading.
    v = problem.x_ref[:, 9:11]
    np.testing.assert_allclose(np.arctan2(v[:, 1], v[:, 0]), 0.2 + 0.5 * t, atol=0.05)


def test_the_lateral_reference_line_pivots_with_the_heading_and_follows_the_lateral_speed():
    from flatslip.plugins.planners.flat_slip_value import LateralRule, running_axes

    rule = LateralRule()
    c0 = np.array([0.0, 0.05, 0.4])
    assert rule.reference(0.0, c0, GaitCommand(0.6, 0.41)) == pytest.approx(0.05)
    # 2 m further on, 0.1 m left of the line, the heading turns by 90°: the offset stays 0.1 m.
    c1 = np.array([2.0, 0.15, 0.4])
    turned = GaitCommand(0.6, 0.41, heading=math.pi / 2)
    _, n = running_axes(math.pi / 2)
    assert float(c1 @ n) - rule.reference(1.0, c1, turned) == pytest.approx(0.1)
    # A lateral speed from t = 1 s moves the line from there, without a jump.
    moving = GaitCommand(0.6, 0.41, lateral_speed=0.3, heading=math.pi / 2)
    y1 = rule.reference(1.0, c1, moving)
    assert rule.reference(3.0, c1, moving) - y1 == pytest.approx(0.6)
    # The lateral-speed feed-forward: the neutral foot lies half a stance sweep ahead.
    y_foot = LateralRule(position_gain=0.0).place(0.0, 0.3, 0.0, c0, GaitCommand(0.6, 0.41, lateral_speed=0.3), 0,
                                                  stance_time=0.18)
    assert y_foot == pytest.approx(0.5 * 0.3 * 0.18)


# -- criteria and figure on synthetic logs -------------------------------------------------------
def _synthetic_run(sc: Scenario, yaw_error: float = 0.0, lateral_error: float = 0.0) -> dict:
    """A log of a point that flies exactly at the commands (flights of 0.1 s every 0.3 s)."""
    t = np.arange(0.0, sc.duration, 0.002)
    cmd = C.command_arrays(sc, t)
    psi = cmd["heading"]
    lat = cmd["lateral"] + lateral_error
    vel = np.stack([cmd["speed"] * np.cos(psi) - lat * np.sin(psi), cmd["speed"] * np.sin(psi) + lat * np.cos(psi),
                    np.zeros_like(t)], axis=1)
    pos = np.zeros_like(vel)
    pos[:, :2] = commanded_path(t, cmd["speed"], lat, psi, np.zeros(2))
    pos[:, 2] = 0.41
    stance = (t % 0.3) < 0.2
    contact = np.stack([stance & ((t // 0.3) % 2 == 0), stance & ((t // 0.3) % 2 == 1)], axis=1)
    yaw = psi + yaw_error
    quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], axis=1)
    return {"t": t, "com_pos": pos, "com_vel": vel, "contact": contact, "cmd_vx": cmd["speed"], "base_quat": quat,
            "foot_pos": np.repeat(pos[:, None, :], 2, axis=1), "pushes": np.zeros((0, 4))}


def test_criteria_judge_the_commands_in_the_heading_frame():
    for name in ("turn-circle", "heading-steps", "lateral-steps", "backward"):
        sc = load_scenario(name)
        crit = C.evaluate(sc, _synthetic_run(sc), False)
        assert C.passed(crit), [c.as_dict() for c in crit if not c.passed]
    circle = load_scenario("turn-circle")
    names = [c.name for c in C.evaluate(circle, _synthetic_run(circle), False)]
    assert any("heading error" in n for n in names) and any("full circle" in n for n in names)
    # Off by 0.15 rad in yaw, or 0.08 m/s sideways: failed.
    bad = {c.name.split(",")[0]: c.passed for c in C.evaluate(circle, _synthetic_run(circle, yaw_error=0.15), False)}
    assert bad["heading error"] is False
    lateral = load_scenario("lateral-steps")
    crit = C.evaluate(lateral, _synthetic_run(lateral, lateral_error=0.08), False)
    assert any("lateral command" in c.name and not c.passed for c in crit)


def test_the_commanded_path_of_a_yaw_rate_is_a_circle_and_the_top_view_is_drawn(tmp_path):
    from flatslip.core.analysis.plots import plot_top_view

    sc = scenario_from_dict({"duration": 2 * math.pi / 0.5, "speed": 0.6, "yaw_rate": 0.5})
    run = _synthetic_run(sc)
    path = commanded_path(run["t"], *(C.command_arrays(sc, run["t"])[k] for k in ("speed", "lateral", "heading")),
                          np.zeros(2))
    radius = np.linalg.norm(path - np.array([0.0, 1.2]), axis=1)
    np.testing.assert_allclose(radius, 1.2, atol=1e-4)
    out = plot_top_view(run, tmp_path / "top_view.png", C.command_arrays(sc, run["t"]), "circle")
    assert out.stat().st_size > 10_000
    from flatslip.core.analysis.plots import plot_command_tracking

    out = plot_command_tracking(run, tmp_path / "tracking.png", "circle", C.command_arrays(sc, run["t"]))
    assert out.stat().st_size > 10_000


# -- closed loop, both backends ------------------------------------------------------------------
def _run(sc: Scenario, backend: str):
    from flatslip.core.runtime.session import run_scenario

    status, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    assert metrics["error"] is None and status == 0 and not metrics["fell"], metrics.get("fall_reason")
    return C.evaluate(sc, log, metrics["fell"]), log


@pytest.mark.parametrize("backend", BACKENDS)
def test_closed_loop_turning_at_a_yaw_rate(backend):
    """0.5 rad/s at 0.6 m/s for 4 s: the base follows the integrated heading within 0.1 rad and
    the flights keep the speed along it."""
    sc = scenario_from_dict({"name": "turn", "duration": 4.0, "speed": 0.6,
                             "yaw_rate": {"times": [0.5, 1.5], "values": [0.0, 0.5], "interpolation": "linear"}})
    crit, _ = _run(sc, backend)
    assert C.passed(crit), [c.as_dict() for c in crit if not c.passed]
    assert any("heading error" in c.name for c in crit) and any("turned" in c.name for c in crit)
    assert any(c.name == "distance from the commanded path" for c in crit)


@pytest.mark.parametrize("backend", BACKENDS)
def test_closed_loop_heading_step(backend):
    """A 45° heading step at 2 s (the gait settled from its start), settled within 1.5 s
    (0.1 rad) and held to 4.5 s."""
    sc = scenario_from_dict({"name": "heading-step", "duration": 4.5, "speed": 0.6,
                             "heading": {"times": [0.0, 2.0], "values": [0.0, math.pi / 4]}})
    crit, _ = _run(sc, backend)
    heading = next(c for c in crit if "heading error" in c.name)
    assert heading.passed, heading.as_dict()


@pytest.mark.parametrize("backend", BACKENDS)
def test_closed_loop_backward(backend):
    """-0.3 m/s: every flight from 1 s within 0.05 m/s of the command."""
    sc = load_scenario("backward").with_overrides(duration=3.0)
    crit, _ = _run(sc, backend)
    assert C.passed(crit), [c.as_dict() for c in crit if not c.passed]


@pytest.mark.parametrize("backend", BACKENDS)
def test_closed_loop_lateral_speed(backend):
    """+0.3 m/s sideways at 0.6 m/s forward from 1 s: over the flights from 2.5 s the mean
    lateral speed is within 0.05 m/s of the command and the forward speed within 0.05 m/s."""
    sc = scenario_from_dict({"name": "lateral", "duration": 4.5, "speed": 0.6,
                             "lateral_speed": {"times": [0.0, 1.0], "values": [0.0, 0.3]}})
    crit, log = _run(sc, backend)
    from flatslip.core.analysis import metrics as M

    phases = [p for p in M.flight_phases(log) if p.t_start >= 2.5]
    assert len(phases) >= 5
    comps = np.array(C.flight_components(log, phases, np.zeros(len(log["t"]))))
    assert abs(comps[:, 0].mean() - 0.6) < 0.05 and abs(comps[:, 1].mean() - 0.3) < 0.05, comps


# -- sweep axes ----------------------------------------------------------------------------------
def test_lateral_speed_and_yaw_rate_are_sweep_axes(monkeypatch):
    from flatslip.core.analysis import sweep as W

    axes = W.parse_vary(["lateral_speed=-0.3,0.3", "yaw_rate=0:0.5:3"])
    assert axes == {"lateral_speed": [-0.3, 0.3], "yaw_rate": [0.0, 0.25, 0.5]}
    with pytest.raises(InvalidInputError, match="out of range; valid: numbers in \\[-0.5, 0.5\\] m/s"):
        W.parse_vary(["lateral_speed=0.9"])
    sc = load_scenario("fixed-speed")
    # A run that varies neither keeps the id it had before these axes existed.
    plain = W.make_run(sc, "mujoco", {}, {})
    assert plain["run_id"] == W.make_run(sc, "mujoco", {}, {"lateral_speed": None, "yaw_rate": None})["run_id"]
    varied = W.make_run(sc, "mujoco", {}, {"yaw_rate": 0.5})
    assert varied["run_id"] != plain["run_id"]
    # The swept value replaces the scenario's command in the run.
    seen = {}

    def fake_run(scenario, names, **kwargs):
        seen["scenario"] = scenario
        raise RuntimeError("stop here")

    monkeypatch.setattr("flatslip.core.runtime.session.run_scenario", fake_run)
    assert W.execute_run(varied)["error"] == "RuntimeError: stop here"
    assert seen["scenario"].yaw_rate(3.0) == 0.5 and seen["scenario"].lateral_speed is None
