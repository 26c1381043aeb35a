"""Metrics in the frame of the command and of the ground (issue 16), on synthetic logs whose
answers are known by construction: flights along a circle judged in the commanded heading
frame, apexes above the terrain under the CoM, and the CoM's distance from the commanded path.

Each synthetic log is built here from its definition (a point flying exactly at the commands,
a ballistic arc over a known ground), never from the code under test's own helpers, except
``commanded_path`` where a test of it has fixed it first (test_commands.py: a yaw rate gives a
circle of radius v / ω)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from flatslip.core.analysis import criteria as C
from flatslip.core.analysis import metrics as M
from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.scenarios import load_scenario, scenario_from_dict
from flatslip.core.terrain import terrain_from_dict

G = 9.81


def _run_along(sc, offset=None, dt: float = 0.002) -> dict:
    """A point that flies exactly at ``sc``'s commands (flights of 0.1 s every 0.3 s), displaced
    by ``offset(t)`` m along the commanded left normal n(ψ) (None: on the path)."""
    t = np.arange(0.0, sc.duration, dt)
    cmd = C.command_arrays(sc, t)
    psi, v, lat = cmd["heading"], cmd["speed"], cmd["lateral"]
    e = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    n = np.stack([-np.sin(psi), np.cos(psi)], axis=1)
    vel2 = v[:, None] * e + lat[:, None] * n
    path = np.vstack([np.zeros((1, 2)), np.cumsum(0.5 * (vel2[1:] + vel2[:-1]) * dt, axis=0)])
    d = np.zeros_like(t) if offset is None else offset(t)
    pos = np.zeros((len(t), 3))
    pos[:, :2] = path + d[:, None] * n
    pos[:, 2] = 0.41
    vel = np.zeros_like(pos)
    vel[:, :2] = vel2
    stance = (t % 0.3) < 0.2
    contact = np.stack([stance & ((t // 0.3) % 2 == 0), stance & ((t // 0.3) % 2 == 1)], axis=1)
    quat = np.stack([np.cos(psi / 2), 0 * t, 0 * t, np.sin(psi / 2)], axis=1)
    return {"t": t, "com_pos": pos, "com_vel": vel, "contact": contact, "cmd_vx": v, "base_quat": quat,
            "foot_pos": np.repeat(pos[:, None, :], 2, axis=1), "pushes": np.zeros((0, 4))}


CIRCLE = load_scenario("turn-circle")


def test_a_circle_flown_exactly_has_no_speed_error_in_the_heading_frame():
    """On the circle the world-axis v_x swings between ±0.6 m/s; along the commanded heading
    every flight is at 0.6 m/s. The old world-axis summary read 0.36-0.39 m/s here."""
    log = _run_along(CIRCLE)
    command = C.command_arrays(CIRCLE, log["t"])
    m = M.compute_metrics(log, 0.41, command=command)
    assert m["flight_vx_error_mps"] < 1e-3 and m["flight_lateral_error_mps"] < 1e-3
    world = M.compute_metrics(log, 0.41)  # no command: straight ahead, as for the paper's runs
    assert world["flight_vx_error_mps"] > 0.3
    # A flight 0.05 m/s slow along the heading reads 0.05 m/s, whatever the heading.
    slow = {**log, "com_vel": log["com_vel"] * (0.55 / 0.6)}
    assert M.compute_metrics(slow, 0.41, command=command)["flight_vx_error_mps"] == pytest.approx(0.05, abs=1e-6)
    phases = M.flight_phases(log, command=command)
    assert all(abs(p.mean_vx - 0.6) < 1e-6 and abs(p.mean_lateral) < 1e-6 for p in phases)


def test_sideways_flights_are_judged_on_both_components():
    sc = scenario_from_dict({"duration": 6.0, "speed": 0.6, "lateral_speed": 0.3, "heading": 0.7})
    log = _run_along(sc)
    command = C.command_arrays(sc, log["t"])
    m = M.compute_metrics(log, 0.41, command=command)
    assert m["flight_vx_error_mps"] < 1e-6 and m["flight_lateral_error_mps"] < 1e-6
    drift = {**log, "com_vel": log["com_vel"] + np.array([-0.04 * math.sin(0.7), 0.04 * math.cos(0.7), 0.0])}
    m = M.compute_metrics(drift, 0.41, command=command)
    assert m["flight_vx_error_mps"] < 1e-6
    assert m["flight_lateral_error_mps"] == pytest.approx(0.04, abs=1e-9)


def test_command_arrays_of_the_wrong_shape_are_named():
    log = _run_along(CIRCLE)
    with pytest.raises(InvalidInputError, match="missing the array 'heading'"):
        M.flight_phases(log, command={"speed": log["cmd_vx"], "lateral": log["cmd_vx"]})
    with pytest.raises(InvalidInputError, match="must have shape"):
        M.path_offset(log, {"speed": log["cmd_vx"][:5], "lateral": 0.0, "heading": 0.0})


# -- apex above the ground ----------------------------------------------------------------------
def _hops_over(terrain: dict | None, apex_above: float = 0.415, vx: float = 0.6, dt: float = 0.001) -> dict:
    """Stances of 0.2 s and ballistic flights of 0.12 s whose top is ``apex_above`` m above the
    ground under it (the ground from the terrain's own definition: the slopes written here)."""
    slopes = [] if terrain is None else terrain.get("slopes", [])

    def ground(x):
        return sum(math.tan(math.radians(s["angle_deg"])) * min(max(x - s["x"], 0.0), s["length"]) for s in slopes)

    t_list, pos, vel, contact = [], [], [], []
    x, t = 0.0, 0.0
    for k in range(24):
        for _ in np.arange(0.0, 0.2, dt):
            t_list.append(t)
            pos.append([x, 0.0, ground(x) + apex_above - 0.06])
            vel.append([vx, 0.0, 0.0])
            contact.append([k % 2 == 0, k % 2 == 1])
            x += vx * dt
            t += dt
        x_top = x + vx * 0.06
        z_top = ground(x_top) + apex_above
        for s in np.arange(0.0, 0.12, dt):
            tau = s - 0.06
            t_list.append(t)
            pos.append([x, 0.0, z_top - 0.5 * G * tau ** 2])
            vel.append([vx, 0.0, -G * tau])
            contact.append([False, False])
            x += vx * dt
            t += dt
    T = len(t_list)
    log = {"t": np.array(t_list), "com_pos": np.array(pos), "com_vel": np.array(vel),
           "contact": np.array(contact), "cmd_vx": np.full(T, vx)}
    if terrain is not None:
        log["terrain_json"] = np.array(terrain_from_dict(terrain).to_json())
    return log


SLOPES = {"slopes": [{"x": 1.0, "length": 2.0, "angle_deg": 5.0}, {"x": 4.0, "length": 2.0, "angle_deg": -5.0}]}


def test_the_apex_is_measured_above_the_ground_under_the_com():
    flat = M.compute_metrics(_hops_over(None), 0.41)
    assert flat["apex_error_m"] == pytest.approx(0.005, abs=1e-4)
    log = _hops_over(SLOPES)
    m = M.compute_metrics(log, 0.41)
    assert m["apex_error_m"] == pytest.approx(0.005, abs=1e-4)
    # In world z the flights on top of the 2 m, 5° ramp are 0.175 m high: what the old metric judged.
    world = [p.apex - 0.41 for p in M.flight_phases({k: v for k, v in log.items() if k != "terrain_json"})]
    assert max(world) > 0.15
    for p in M.flight_phases(log):
        assert p.apex == pytest.approx(0.415, abs=1e-4)


def test_the_recovery_criterion_reads_the_apex_above_the_ground():
    """A push on a slope: judged against the apex above the ground, the flights recover."""
    sc = scenario_from_dict({"duration": 8.0, "speed": 0.6, "terrain": SLOPES,
                             "pushes": [{"time": 1.0, "impulse": [2.0, 0.0, 0.0]}]})
    log = {**_hops_over(SLOPES), "pushes": np.array([[1.0, 2.0, 0.0, 0.0]])}
    crit = {c.name.split(" (")[0]: c for c in C.evaluate(sc, log, False)}
    recovered = next(c for n, c in crit.items() if n.startswith("recovered"))
    assert recovered.passed, recovered.as_dict()


# -- distance from the commanded path ---------------------------------------------------------
def test_the_distance_from_a_straight_path_is_the_sideways_offset():
    sc = scenario_from_dict({"duration": 4.0, "speed": 0.6})
    log = _run_along(sc, offset=lambda t: 0.03 * np.sin(2.0 * t))
    d = M.path_offset(log)  # straight: from the log's cmd_vx alone
    np.testing.assert_allclose(d, 0.03 * np.sin(2.0 * log["t"]), atol=1e-6)
    m = M.path_error(log)
    assert m["path_error_max_m"] == pytest.approx(0.03, abs=1e-5)


def test_the_distance_from_a_circle_is_signed_inside_positive_for_a_left_turn():
    """A CoM that drifts to 5 cm inside the commanded circle (left of a left turn) by 2 s."""
    log = _run_along(CIRCLE, offset=lambda t: 0.05 * np.minimum(t / 2.0, 1.0))
    command = C.command_arrays(CIRCLE, log["t"])
    d = M.path_offset(log, command)
    np.testing.assert_allclose(d, 0.05 * np.minimum(log["t"] / 2.0, 1.0), atol=2e-5)
    m = M.compute_metrics(log, 0.41, command=command)
    assert m["path_error_max_m"] == pytest.approx(0.05, abs=2e-5)
    assert m["path_error_mean_m"] == pytest.approx(0.05, abs=2e-5)
    outside = M.path_offset(_run_along(CIRCLE, offset=lambda t: -0.04 * np.minimum(t, 1.0)), command)
    assert outside[-1] == pytest.approx(-0.04, abs=2e-5)


@pytest.mark.parametrize("offset, ok", [(0.05, True), (0.15, False)])
def test_the_path_criterion_judges_a_path_without_corners(offset, ok):
    log = _run_along(CIRCLE, offset=lambda t: offset * np.minimum(t / 2.0, 1.0))
    crit = [c for c in C.evaluate(CIRCLE, log, False) if c.name == "distance from the commanded path"]
    assert len(crit) == 1 and crit[0].passed is ok
    assert crit[0].value == pytest.approx(offset, abs=1e-4)


def test_a_path_with_corners_is_not_judged_on_position():
    """A heading step leaves the robot parallel to the new line, not on it: the controller
    tracks velocity. Such paths are judged by the heading and lateral criteria."""
    for name in ("heading-steps", "lateral-steps"):
        sc = load_scenario(name)
        assert C.path_corners(sc)
        names = [c.name for c in C.evaluate(sc, _run_along(sc, offset=lambda t: 0.3 * np.ones_like(t)), False)]
        assert "distance from the commanded path" not in names
    assert C.path_corners(CIRCLE) == []
    assert C.path_corners(scenario_from_dict({"duration": 4.0, "heading": {"times": [0.0, 2.0],
                                                                           "values": [0.0, 0.5],
                                                                           "interpolation": "linear"}})) == []


def test_the_top_view_shows_the_distance_from_the_path(tmp_path):
    from flatslip.core.analysis.plots import plot_top_view
    from flatslip.core.runtime.outputs import pyplot

    log = _run_along(CIRCLE, offset=lambda t: 0.05 * np.minimum(t / 2.0, 1.0))
    plt = pyplot()
    seen = {}
    original = plt.Figure.savefig

    def capture(fig, *args, **kwargs):
        seen["fig"] = fig
        return original(fig, *args, **kwargs)

    plt.Figure.savefig = capture
    try:
        plot_top_view(log, tmp_path / "top.png", C.command_arrays(CIRCLE, log["t"]), "circle")
    finally:
        plt.Figure.savefig = original
    top, panel = seen["fig"].axes
    labels = [line.get_label() for line in top.get_lines()]
    assert any(label.startswith("farthest from the commanded path: 0.050 m") for label in labels), labels
    offset_line = panel.get_lines()[1]
    np.testing.assert_allclose(offset_line.get_ydata(), 100 * 0.05 * np.minimum(log["t"] / 2.0, 1.0), atol=2e-3)


def test_the_tracking_label_says_which_flights_a_push_left_out():
    """The flights within RECOVERY_TIME of a push are the recovery criterion's: the tracking
    criterion skips them and its label says so (it used to read "every flight from 1.0 s"); without
    the push the same slow flight is judged and fails."""
    sc = load_scenario("fixed-speed").with_overrides(duration=6.0)
    phases = [M.FlightPhase(t0, t0 + 0.1, 0.5 if abs(t0 - 1.6) < 1e-9 else 0.6, 0.41, 0.6)
              for t0 in np.arange(1.0, 5.9, 0.3)]
    pushed = C._tracking(sc, phases, [1.2], 6.0)
    assert len(pushed) == 1 and pushed[0].passed
    assert f"not those within {C.RECOVERY_TIME:g} s of a push" in pushed[0].name
    unpushed = C._tracking(sc, phases, [], 6.0)
    assert not unpushed[0].passed and "push" not in unpushed[0].name
    assert unpushed[0].value == pytest.approx(0.1)


def test_recovery_waits_for_flights_within_the_settled_tolerance():
    """A flight 0.08 m/s off after a push is not recovered yet (the criterion's old 0.1 m/s called
    push-lateral recovered while its flights still swung by up to 0.09 m/s); on terrain the
    terrain tolerance applies."""
    sc = load_scenario("push-lateral")
    speeds = {1.3: 0.52, 1.6: 0.68, 1.9: 0.62}  # then every flight on command
    phases = [M.FlightPhase(t0, t0 + 0.1, speeds.get(round(t0, 1), 0.6), 0.41, 0.6)
              for t0 in np.arange(1.3, 5.9, 0.3)]
    log = {"t": np.array([0.0, 6.0]), "com_pos": np.zeros((2, 3)), "com_vel": np.zeros((2, 3)),
           "contact": np.zeros((2, 2), bool)}  # no stances: nothing to alternate
    flat = C._recovery(sc, log, phases, np.array([[1.2, 0.0, 6.5, 0.0]]), 6.0)
    assert flat[0].value == pytest.approx(2.0 - 1.2) and "within 0.05 m/s" in flat[0].name
    steps = load_scenario(Path(__file__).resolve().parents[1] / "examples" / "terrain" / "steps-3cm.toml")
    rough = C._recovery(dataclasses.replace(sc, terrain=steps.terrain), log, phases,
                        np.array([[1.2, 0.0, 6.5, 0.0]]), 6.0)
    assert rough[0].value == pytest.approx(1.4 - 1.2) and "within 0.1 m/s" in rough[0].name
