"""Scenarios (flatslip.core.runtime.scenarios) and run metrics (flatslip.core.analysis.metrics)."""

from __future__ import annotations

import numpy as np
import pytest

from flatslip.core.analysis import metrics
from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.scenarios import (
    BUILTIN_SCENARIOS,
    CommandSchedule,
    Scenario,
    SpeedSchedule,
    list_scenarios,
    load_scenario,
)


def test_builtins_match_the_paper_experiments():
    names = [s.name for s in list_scenarios(include_plugins=False)]
    assert names == ["fixed-speed", "speed-steps", "speed-ramp", "push-vertical", "push-lateral",
                     "speed-ramp-1.5", "push-vertical-1.1", "lateral-steps", "turn-circle", "heading-steps",
                     "backward"]
    fixed = load_scenario("fixed-speed")
    assert (fixed.duration, fixed.apex, fixed.speed(0.0), fixed.speed(9.0)) == (10.0, 0.41, 0.6, 0.6)
    steps = load_scenario("speed-steps")
    assert [steps.speed(t) for t in (0.1, 2.9, 3.1, 6.1, 9.1, 11.9)] == [0.3, 0.3, 0.6, 0.3, 0.6, 0.6]
    assert steps.speed.change_times() == [3.0, 6.0, 9.0] and steps.duration == 12.0
    ramp = load_scenario("speed-ramp")
    assert ramp.speed(1.0) == 0.6 and ramp.speed(12.0) == pytest.approx(1.1)
    slope = (ramp.speed(3.0) - ramp.speed(2.5)) / 0.5
    assert slope == pytest.approx(0.15)
    pv, pl = load_scenario("push-vertical"), load_scenario("push-lateral")
    assert pv.pushes[0].time == 1.2 and pv.pushes[0].in_flight
    np.testing.assert_allclose(pv.pushes[0].impulse, [0, 0, -8.0])
    np.testing.assert_allclose(np.linalg.norm(pl.pushes[0].impulse), 6.5)
    assert pv.duration == pl.duration == 6.0


def test_overrides_and_command():
    s = load_scenario("speed-steps").with_overrides(speed=0.9, apex=0.42, duration=2.0)
    assert s.speed(5.0) == 0.9 and s.apex == 0.42 and s.duration == 2.0
    cmd = s.command(1.0)
    assert cmd.speed == 0.9 and cmd.apex_height == 0.42
    with pytest.raises(InvalidInputError, match="speed.*out of range"):
        load_scenario("fixed-speed").with_overrides(speed=5.0)
    with pytest.raises(InvalidInputError, match="apex"):
        load_scenario("fixed-speed").with_overrides(apex=0.1)


def test_unknown_name_lists_the_available_ones():
    with pytest.raises(InvalidInputError, match="fixed-speed.*push-lateral"):
        load_scenario("no-such-scenario")


def test_toml_scenario_round_trip(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text(
        'duration = 8.0\napex = 0.42\n[speed]\ntimes = [0.0, 4.0]\nvalues = [0.4, 0.8]\ninterpolation = "linear"\n'
        '[[pushes]]\ntime = 2.0\nimpulse = [1.0, 2.0, -3.0]\nin_flight = false\n'
    )
    s = load_scenario(str(f))
    assert s.name == "mine" and s.duration == 8.0 and s.apex == 0.42
    assert s.speed(2.0) == pytest.approx(0.6)
    assert len(s.pushes) == 1 and not s.pushes[0].in_flight
    np.testing.assert_allclose(s.pushes[0].impulse, [1, 2, -3])
    p = tmp_path / "phase.toml"
    p.write_text('duration = 3\n[[pushes]]\ntime = 1.0\nimpulse = [0.0, 3.0, 0.0]\nphase = "stance"\n'
                 'phase_fraction = 0.25\n')
    push = load_scenario(p).pushes[0]
    assert (push.phase, push.phase_fraction) == ("stance", 0.25)
    assert load_scenario(p).as_dict()["pushes"][0]["phase"] == "stance"
    g = tmp_path / "const.toml"
    g.write_text('name = "c"\nduration = 3\nspeed = 0.7\n')
    assert load_scenario(g).speed(1.0) == 0.7


@pytest.mark.parametrize(
    "text, field",
    [
        ("duration = 5\nsped = 0.6\n", "sped"),
        ("apex = 0.41\n", "duration"),
        ("duration = -1\n", "duration"),
        ('duration = "long"\n', "duration"),
        ("duration = 5\nspeed = 9.0\n", "speed"),
        ("duration = 5\n[speed]\ntimes = [0, 1]\nvalues = [0.3]\n", "speed"),
        ("duration = 5\n[speed]\ntimes = [1, 0]\nvalues = [0.3, 0.4]\n", "increasing"),
        ('duration = 5\n[speed]\ntimes = [0]\nvalues = [0.3]\ninterpolation = "cubic"\n', "interpolation"),
        ("duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 1]\n", "pushes[0].impulse"),
        ("duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 1, 2]\nwhen = 3\n", "when"),
        ("duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 1, 2]\nin_flight = 1\n", "in_flight"),
        ("duration = 5\napex = \n", "not valid TOML"),
        ("duration = 5\napex = nan\n", "apex"),
        ("duration = inf\n", "duration"),
        ("duration = 5\nspeed = nan\n", "speed"),
        ("duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, nan, 2]\n", "pushes[0].impulse"),
        ("duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, inf, 2]\n", "pushes[0].impulse"),
        ("duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 500, 2]\n", "out of range"),
        ("duration = 5\n[[pushes]]\ntime = nan\nimpulse = [0, 1, 2]\n", "pushes[0].time"),
        ('duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 1, 2]\nphase = "swing"\n', "pushes[0].phase"),
        ('duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 1, 2]\nphase = 1\n', "pushes[0].phase"),
        ('duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 1, 2]\nphase = "stance"\nphase_fraction = 1.0\n',
         "pushes[0].phase_fraction"),
        ('duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 1, 2]\nphase = "stance"\nphase_fraction = "half"\n',
         "pushes[0].phase_fraction"),
        ("duration = 5\n[[pushes]]\ntime = 1\nimpulse = [0, 1, 2]\nphase_fraction = 0.5\n", "needs"),
        ("duration = 5\nname = 5\n", "'name'"),
        ('duration = 5\nspeed = "fast"\n', "[speed] table"),
        ("duration = 5\n[speed]\nvalues = [0.5]\n", "missing field 'speed.times'"),
        ("duration = 5\npushes = 3\n", "'pushes'"),
        ('duration = 5\n[[pushes]]\ntime = "1"\nimpulse = [0, 1, 2]\n', "pushes[0].time"),
    ],
)
def test_bad_toml_names_the_field(tmp_path, text, field):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(InvalidInputError) as exc:
        load_scenario(f)
    assert field in str(exc.value) and "bad.toml" in str(exc.value)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InvalidInputError, match="does not exist"):
        load_scenario(str(tmp_path / "nope.toml"))


def test_schedule_validation():
    with pytest.raises(InvalidInputError, match="strictly increasing"):
        SpeedSchedule((0.0, 0.0), (0.3, 0.4))
    with pytest.raises(InvalidInputError, match="name"):
        Scenario("", 1.0, SpeedSchedule.constant(0.5))
    assert BUILTIN_SCENARIOS["fixed-speed"].as_dict()["speed"]["values"] == [0.6]


# -- metrics -------------------------------------------------------------------------------------
def _synthetic_log(n_strides=20, stance=0.2, flight=0.1, vx_flight=0.62, apex=0.415, cmd=0.6, dt=0.001):
    """Alternating stances with ballistic flights of known speed and apex."""
    g = 9.81
    t_list, pos, vel, contact = [], [], [], []
    x, t = 0.0, 0.0
    for k in range(n_strides):
        for s in np.arange(0.0, stance, dt):  # stance: arbitrary smooth CoM, foot k % 2 down
            t_list.append(t)
            pos.append([x, 0.01 * np.sin(k), apex - 0.05 - 0.02 * np.sin(np.pi * s / stance)])
            vel.append([0.5, 0.0, 0.0])
            c = [False, False]
            c[k % 2] = True
            contact.append(c)
            x += 0.5 * dt
            t += dt
        for s in np.arange(0.0, flight, dt):
            tau = s - flight / 2
            t_list.append(t)
            pos.append([x, 0.0, apex - 0.5 * g * tau**2])
            vel.append([vx_flight, 0.0, -g * tau])
            contact.append([False, False])
            x += vx_flight * dt
            t += dt
    T = len(t_list)
    return {"t": np.array(t_list), "com_pos": np.array(pos), "com_vel": np.array(vel),
            "contact": np.array(contact), "cmd_vx": np.full(T, cmd)}


def test_metrics_on_a_known_trajectory():
    log = _synthetic_log()
    m = metrics.compute_metrics(log, apex=0.41)
    assert m["fell"] is False and m["fall_time_s"] is None
    assert m["n_stances"] == 20 and m["alternating"]
    assert m["flight_vx_error_mps"] == pytest.approx(0.02, abs=1e-9)
    assert m["apex_error_m"] == pytest.approx(0.005, abs=2e-5)
    phases = metrics.flight_phases(log)
    assert len(phases) == 20
    last = metrics.in_window(phases, log["t"][-1] - 5.0, log["t"][-1])
    assert 15 <= len(last) <= 17  # 0.3 s strides over 5 s


def test_bounces_are_not_flights_or_extra_stances():
    log = _synthetic_log(n_strides=4)
    contact = log["contact"].copy()
    # A 5 ms bounce just after the first touchdown.
    contact[10:15] = False
    log = {**log, "contact": contact}
    assert metrics.compute_metrics(log, apex=0.41)["n_stances"] == 4
    assert len(metrics.flight_phases(log)) == 4


def test_fall_and_reach_helpers():
    log = _synthetic_log(n_strides=4)
    pos = log["com_pos"].copy()
    pos[-100:, 2] = 0.1
    m = metrics.compute_metrics({**log, "com_pos": pos}, apex=0.41)
    assert m["fell"] and m["fall_time_s"] == pytest.approx(log["t"][-100])
    phases = metrics.flight_phases(log)
    assert metrics.time_to_reach(phases, 0.0, 0.62, 0.01) == pytest.approx(phases[0].t_end)
    assert metrics.time_to_reach(phases, 0.0, 1.0, 0.01) == float("inf")
    assert metrics.recovery_time(phases, 0.0, 0.415, 0.05, 0.01) == pytest.approx(phases[0].t_end)
    with pytest.raises(InvalidInputError, match="com_vel"):
        metrics.compute_metrics({"t": log["t"], "com_pos": pos, "contact": log["contact"]}, apex=0.41)


def test_the_cached_command_is_the_command_computed_at_each_time():
    """Scenario.command reuses its last GaitCommand only while every schedule holds its value:
    over fine time sweeps of step and linear schedules (repeated values, ±0.0 segments, knots hit
    exactly, a zero and a nonzero yaw rate, a heading ramp) each command has the fields, bit for
    bit, of the command computed afresh at that time, and a change of value is a new command."""
    import struct
    from dataclasses import replace

    def bits(c):
        return struct.pack("5d", c.speed, c.apex_height, c.lateral_speed, c.heading, c.yaw_rate)

    rng = np.random.default_rng(31)
    quantities = {"speed": (-0.5, 0.0, -0.0, 0.3, 0.6), "lateral_speed": (0.0, -0.0, 0.2),
                  "yaw_rate": (0.0, -0.0, 0.4), "heading": (0.0, -0.0, 0.5, 1.0)}
    for it in range(150):
        fields = {}
        for q in ("speed", "lateral_speed"):
            k = int(rng.integers(1, 5))
            times = tuple(float(x) for x in np.sort(rng.choice(np.arange(0.0, 2.0, 0.25), k, replace=False)))
            fields[q] = CommandSchedule(times, tuple(float(v) for v in rng.choice(quantities[q], k)),
                                        str(rng.choice(["step", "linear"])), q)
        turn = ("yaw_rate", "heading")[it % 2] if it % 3 else None
        if turn is not None:
            times = (0.0, 0.5, 1.0, 1.5)
            values = tuple(float(v) for v in rng.choice(quantities[turn], 4))
            fields[turn] = CommandSchedule(times, values, str(rng.choice(["step", "linear"])), turn)
        sc = replace(Scenario("s", 2.0, CommandSchedule.constant(0.6)), **fields)
        last = None
        for t in [round(x, 3) for x in np.arange(-0.1, 2.1, 0.002).tolist()] + [0.25, 0.5, 1.0, 0.25]:
            got = sc.command(t)
            want = sc._command_at(t)  # computed afresh
            assert bits(got) == bits(want), (it, t)
            if last is not None and bits(last) != bits(got):
                assert got is not last
            last = got
    sc = Scenario("s", 2.0, CommandSchedule((0.0, 1.0), (0.3, 0.6), "step", "speed"))
    assert sc.command(0.1) is sc.command(0.9) and sc.command(1.0) is not sc.command(0.9)
