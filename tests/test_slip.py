"""The shared SLIP model (flatslip.core.numerics.slip), checked against scipy's solve_ivp.

The reference dynamics here are written out independently of the module under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flatslip.core.errors import InvalidInputError, SolverError
from flatslip.core.numerics.slip import (
    SlipParams,
    flat_inputs,
    passive_fixed_point,
    simulate_passive_stance,
    stance_dynamics,
    touchdown_state,
)

M, K, L0, G = 7.95, 4000.0, 0.40, 9.81


def passive_rhs(t, y):
    x, z, xd, zd = y
    l = math.hypot(x, z)
    f = K * (L0 - l)
    return [xd, zd, f * x / (l * M), f * z / (l * M) - G]


def liftoff_event(t, y):
    return math.hypot(y[0], y[1]) - L0


liftoff_event.terminal = True
liftoff_event.direction = 1


def reference_stance(y0):
    """Passive stance to lift-off with solve_ivp (tight tolerances)."""
    sol = solve_ivp(passive_rhs, (0.0, 2.0), y0, rtol=1e-11, atol=1e-13, events=liftoff_event,
                    dense_output=True, first_step=1e-5)
    assert sol.t_events[0].size, "reference stance did not lift off"
    return sol, float(sol.t_events[0][-1])


def td(v, apex, angle_deg):
    a = math.radians(angle_deg)
    z = L0 * math.cos(a)
    return np.array([-L0 * math.sin(a), z, v, -math.sqrt(2 * G * (apex - z))])


@pytest.mark.parametrize("v,angle", [(0.6, 7.8), (1.1, 20.0), (0.3, -5.0), (0.9, 3.0), (0.2, 25.0)])
def test_fast_passive_stance_matches_solve_ivp(v, angle):
    y0 = td(v, 0.41, angle)
    ref, T = reference_stance(y0)
    st = simulate_passive_stance(y0, SlipParams())
    assert st.lifted_off and st.reason == "liftoff"
    assert abs(st.duration - T) < 1e-5
    t = np.linspace(0.0, min(T, st.duration), 80)
    states, acc = st.sample(t)
    exact = ref.sol(t).T
    assert np.max(np.abs(states[:, :2] - exact[:, :2])) < 1e-5  # m
    assert np.max(np.abs(states[:, 2:] - exact[:, 2:])) < 1e-4  # m/s
    exact_acc = np.array([passive_rhs(0, y)[2:] for y in exact])
    assert np.max(np.abs(acc - exact_acc)) < 1e-2  # m/s²
    assert abs(math.hypot(*st.states[-1, :2]) - L0) < 1e-9  # lift-off at rest length


def test_passive_stance_reports_states_that_do_not_lift_off_upward():
    # A steep touchdown at low speed: the CoM is thrown back and the leg reaches l0 falling.
    y0 = td(0.05, 0.41, 35.0)
    st = simulate_passive_stance(y0, SlipParams())
    assert not st.valid
    # Already extending at contact: immediate lift-off.
    st2 = simulate_passive_stance(np.array([0.0, L0, 0.0, 0.5]), SlipParams())
    assert st2.reason == "immediate" and st2.duration == 0.0


def test_hip_torque_force_is_perpendicular_to_the_leg_and_gravity_is_in_stance():
    p = SlipParams()
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, z = rng.uniform(-0.15, 0.15), rng.uniform(0.25, 0.39)
        u2 = rng.uniform(-5, 5)
        d_torque = stance_dynamics([x, z, 0, 0], p, 0.0, u2)[2:] - stance_dynamics([x, z, 0, 0], p, 0.0, 0.0)[2:]
        # Consistent form: the torque's force m·d_torque is perpendicular to the leg (x, z) ...
        assert abs(d_torque @ np.array([x, z])) < 1e-12
        # ... and its moment about the foot is u2.
        assert abs(M * (x * d_torque[1] - z * d_torque[0]) - u2) < 1e-9
        # The paper's printed (1b) sign would give a radial component (so it is not a torque).
        printed = np.array([-z * u2, -x * u2]) / (x * x + z * z) / M
        if abs(x * z * u2) > 1e-3:
            assert abs(printed @ np.array([x, z])) > 1e-6
    # At rest length with no input the ground force vanishes: the CoM falls freely.
    acc = stance_dynamics([0.1, math.sqrt(L0**2 - 0.01), 0.3, -0.2], p)[2:]
    assert np.allclose(acc, [0.0, -G], atol=1e-12)


def test_flat_inputs_invert_the_dynamics():
    p = SlipParams()
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, z = rng.uniform(-0.12, 0.12), rng.uniform(0.3, 0.39)
        u1, u2 = rng.uniform(-0.02, 0.02), rng.uniform(-4, 4)
        acc = stance_dynamics([x, z, 0.1, 0.2], p, u1, u2)[2:]
        r1, r2 = flat_inputs(x, z, acc[0], acc[1], p)
        assert abs(r1 - u1) < 1e-12 and abs(r2 - u2) < 1e-9


@pytest.mark.parametrize("v", [0.3, 0.6, 0.9, 1.1])
def test_fixed_point_is_a_periodic_orbit(v):
    fp = passive_fixed_point(v, 0.41)
    y0 = td(v, 0.41, math.degrees(fp.touchdown_angle))
    ref, T = reference_stance(y0)
    x, z, xd, zd = ref.sol(T)
    assert zd > 0
    apex = z + zd * zd / (2 * G)
    # Apex-to-apex map (independent integration) returns the same apex state.
    assert abs(xd - v) < 1e-5
    assert abs(apex - 0.41) < 1e-5
    assert abs(T - fp.stance_time) < 1e-5
    # Symmetric orbit: lift-off mirrors touchdown.
    assert abs(x + y0[0]) < 1e-4 and abs(z - y0[1]) < 1e-4
    t_flight = (zd + math.sqrt(zd * zd + 2 * G * (z - y0[1]))) / G
    assert abs(t_flight - fp.flight_time) < 1e-4
    assert abs((x - y0[0]) + xd * t_flight - fp.step_length) < 1e-4


def test_prototype_gait_facts():
    fp = passive_fixed_point(0.6, 0.41)
    assert 0.18 < fp.stance_time < 0.20
    assert 0.095 < fp.flight_time < 0.12
    assert 180.0 < fp.peak_leg_force < 220.0
    for v in (0.3, 0.6):
        with pytest.raises(SolverError, match="no periodic gait"):
            passive_fixed_point(v, 0.41, SlipParams(rest_length=0.42))


def test_parameters_from_the_robot_model():
    from flatslip.models import load_robot

    robot = load_robot()
    p = SlipParams.from_robot(robot)
    assert p.mass == pytest.approx(robot.total_mass)
    assert p.rest_length == pytest.approx(0.40, abs=2e-3)
    assert p.stiffness == pytest.approx(4000.0, rel=0.02)


def test_bad_inputs_name_the_problem():
    with pytest.raises(InvalidInputError, match="stiffness"):
        SlipParams(stiffness=-1.0)
    with pytest.raises(InvalidInputError, match="below the touchdown"):
        touchdown_state(0.6, 0.30, 0.0, SlipParams())
    for speed in (-1.8, 1.8, float("nan"), float("inf")):  # the planners accept |v| <= 1.7 m/s
        with pytest.raises(InvalidInputError, match="signed forward speed"):
            passive_fixed_point(speed, 0.41)
    with pytest.raises(SolverError, match="apex above l0"):
        passive_fixed_point(0.0, 0.39)


def test_fixed_point_at_zero_speed_is_vertical_bouncing_and_periodic():
    fp = passive_fixed_point(0.0, 0.41)
    assert fp.touchdown_angle == 0.0 and fp.step_length == 0.0
    # Independent integration of the apex-to-apex map from the vertical touchdown.
    y0 = td(0.0, 0.41, 0.0)
    ref, T = reference_stance(y0)
    x, z, xd, zd = ref.sol(T)
    assert abs(x) < 1e-12 and abs(xd) < 1e-12  # the CoM never leaves the vertical
    assert zd == pytest.approx(-y0[3], abs=1e-6)  # bounces back with the touchdown speed
    assert z + zd * zd / (2 * G) == pytest.approx(0.41, abs=1e-6)
    assert T == pytest.approx(fp.stance_time, abs=1e-5)
    assert fp.flight_time == pytest.approx(2 * zd / G, abs=1e-5)  # l0 back to l0
    # Vertical bouncing is a linear oscillator about z_e = l0 - m g / k: closed-form stance time.
    omega, d = math.sqrt(K / M), M * G / K
    amplitude = math.hypot(d, y0[3] / omega)
    assert fp.stance_time == pytest.approx((2 * math.pi - 2 * math.acos(d / amplitude)) / omega, abs=1e-6)
    assert fp.peak_leg_force == pytest.approx(K * (d + amplitude), rel=1e-3)
    # Small speeds converge to it continuously.
    for v in (1e-3, -1e-3):
        near = passive_fixed_point(v, 0.41)
        assert abs(near.touchdown_angle) < math.radians(0.05)
        assert math.copysign(1.0, near.touchdown_angle) == math.copysign(1.0, v)
        assert near.stance_time == pytest.approx(fp.stance_time, abs=1e-5)


@pytest.mark.parametrize("v", [-0.002, -0.6])
def test_negative_speed_is_the_mirrored_gait_and_a_periodic_orbit(v):
    fp = passive_fixed_point(v, 0.41)
    fwd = passive_fixed_point(-v, 0.41)
    assert fp.touchdown_angle == pytest.approx(-fwd.touchdown_angle, abs=1e-12)
    assert fp.step_length == pytest.approx(-fwd.step_length, abs=1e-12)
    assert fp.stance_time == fwd.stance_time and fp.flight_time == fwd.flight_time
    # Periodic orbit, checked with solve_ivp from the mirrored touchdown (foot behind the CoM).
    y0 = td(v, 0.41, math.degrees(fp.touchdown_angle))
    assert y0[0] == pytest.approx(fp.touchdown.x) and y0[0] > 0  # foot behind the CoM
    ref, T = reference_stance(y0)
    x, z, xd, zd = ref.sol(T)
    assert abs(xd - v) < 1e-5
    assert abs(z + zd * zd / (2 * G) - 0.41) < 1e-5
    assert abs(x - fp.liftoff.x) < 1e-4 and abs(T - fp.stance_time) < 1e-5


def test_cli_fixed_point_json(capsys):
    import json

    from flatslip.core.cli import main

    assert main(["slip", "fixed-point", "--speed", "0.6", "--apex", "0.41", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"touchdown_angle_deg", "stance_time_s", "flight_time_s", "step_length_m", "k", "l0"}
    fp = passive_fixed_point(0.6, 0.41)
    assert out["touchdown_angle_deg"] == pytest.approx(math.degrees(fp.touchdown_angle))
    assert out["k"] == 4000.0 and out["l0"] == 0.40
    assert main(["slip", "fixed-point", "--speed", "0.6", "--apex", "0.41", "--l0", "0.42"]) == 3
    assert "no periodic gait" in capsys.readouterr().err
    # Hopping in place and signed speeds.
    assert main(["slip", "fixed-point", "--speed", "0.0", "--apex", "0.41", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["touchdown_angle_deg"] == 0.0 and out["step_length_m"] == 0.0
    assert main(["slip", "fixed-point", "--speed", "-0.6", "--apex", "0.41", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["touchdown_angle_deg"] == pytest.approx(-math.degrees(fp.touchdown_angle))
    for bad in ("1.8", "-1.8", "fast"):
        with pytest.raises(SystemExit) as exc:
            main(["slip", "fixed-point", "--speed", bad, "--apex", "0.41"])
        assert exc.value.code == 2
        assert "--speed" in capsys.readouterr().err


def test_cli_plan_json(capsys):
    import json

    from flatslip.core.cli import main

    args = ["slip", "plan", "--speed", "0.6", "--apex", "0.41", "--td-vx", "0.7", "--td-angle", "8", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("t", "x", "z", "xd", "zd", "u1", "u2", "fx", "fz"):
        assert len(out["samples"][key]) == 21
    assert out["liftoff"]["xd"] == pytest.approx(0.6, abs=1e-3)
    assert out["value"] > 0
    assert main(args[:-1]) == 0 and "V_S" in capsys.readouterr().out
    assert main(["slip", "plan", "--speed", "0.6", "--apex", "0.30", "--td-vx", "0.7", "--td-angle", "8"]) == 2


def test_benchmark_runs():
    from flatslip.core.benchmark.planners import run

    result = run(repeats=3)
    for key in ("passive_stance", "qp_solve", "value_eval", "full_plan", "foothold_search"):
        assert result[key]["n"] == 3 and result[key]["median_ms"] > 0


def test_planners_accept_every_speed_a_scenario_accepts():
    from flatslip.core.numerics.slip import SPEED_LIMIT, check_speed
    from flatslip.core.runtime.scenarios import SPEED_RANGE

    assert SPEED_LIMIT >= max(abs(v) for v in SPEED_RANGE)
    for v in (*SPEED_RANGE, -SPEED_LIMIT, -0.002):
        assert check_speed(v, "test") == v
    with pytest.raises(InvalidInputError, match="test: speed must be a signed forward speed"):
        check_speed(True, "test")
