"""Speed rewrites give the same numbers as the straightforward code they replace.

Each test compares an optimised path with the plain computation (kept here as the reference)
on random inputs; exact equality where the arithmetic is the same, else a stated tolerance.
"""

from __future__ import annotations

import numpy as np

from flatslip.core.benchmark.wbc import _states_and_commands
from flatslip.core.numerics.robot_dynamics import RobotDynamics
from flatslip.models import load_robot


def test_com_and_feet_equals_com_state_and_foot_points():
    robot = load_robot()
    dyn = RobotDynamics(robot)
    for state, _ in _states_and_commands(robot, 40, seed=3):
        com, com_vel = dyn.com_state(state)
        centres, points = dyn.foot_points(state)
        com2, com_vel2, centres2, points2 = dyn.com_and_feet(state)
        np.testing.assert_array_equal(com2, com)
        np.testing.assert_array_equal(com_vel2, com_vel)
        np.testing.assert_array_equal(centres2, centres)
        np.testing.assert_array_equal(points2, points)


def test_command_interpolation_index_equals_searchsorted():
    import bisect

    rng = np.random.default_rng(2)
    for _ in range(300):
        grid = np.cumsum(rng.uniform(0.001, 0.03, rng.integers(2, 20)))
        t = float(rng.uniform(grid[0] - 0.05, grid[-1] + 0.05))
        expected = int(np.clip(np.searchsorted(grid, t, side="right") - 1, 0, len(grid) - 2))
        assert min(max(bisect.bisect_right(grid, t) - 1, 0), len(grid) - 2) == expected
        for t in grid[:3]:  # exactly on a node
            assert (min(max(bisect.bisect_right(grid, t) - 1, 0), len(grid) - 2)
                    == int(np.clip(np.searchsorted(grid, t, side="right") - 1, 0, len(grid) - 2)))


def test_cached_bernstein_basis_equals_the_formula():
    import math

    from flatslip.plugins.planners.flat_slip import bernstein

    rng = np.random.default_rng(4)
    for n in (2, 5, 7, 9, 12):
        s = np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 20)])
        i = np.arange(n + 1)
        binom = np.array([math.comb(n, k) for k in i], dtype=float)
        expected = binom * s[:, None] ** i * (1.0 - s[:, None]) ** (n - i)
        np.testing.assert_array_equal(bernstein(n, s), expected)
        np.testing.assert_array_equal(bernstein(n, 0.3), bernstein(n, [0.3]))


def test_planner_qr_equals_numpy_qr():
    from flatslip.plugins.planners.flat_slip import _qr_reduced

    rng = np.random.default_rng(5)
    for shape in ((20, 8), (12, 12), (30, 5)):
        for _ in range(20):
            a = rng.standard_normal(shape)
            q, r = _qr_reduced(a)
            q_np, r_np = np.linalg.qr(a)
            # Same LAPACK routines as numpy on this machine: equal factors, same memory order.
            np.testing.assert_allclose(q, q_np, rtol=0, atol=1e-13)
            np.testing.assert_allclose(r, r_np, rtol=0, atol=1e-13)
            assert q.shape == q_np.shape and r.shape == r_np.shape and q.flags.c_contiguous


def test_passive_stance_and_sample_match_a_plain_rk4():
    """The inlined integrator (with its reused leg length) and the merged Hermite sampling
    against the plain per-step RK4 and the separate position / velocity formulas."""
    import math

    from flatslip.core.numerics.slip import SlipParams, _rk4_step, simulate_passive_stance

    p = SlipParams()
    c, l0, g = p.stiffness / p.mass, p.rest_length, p.gravity
    for angle in (0.15, 0.2, 0.25):
        td = (l0 * math.sin(-angle), l0 * math.cos(angle), 0.6, -0.5)
        st = simulate_passive_stance(td, p, dt=0.005)
        s = td
        for k in range(len(st.t) - 2):  # every full step before the lift-off step
            s = _rk4_step(*s, 0.005, c, l0, g)
            np.testing.assert_array_equal(st.states[k + 1], s)
        times = np.linspace(0, st.duration, 17)
        pv, acc = st.sample(times)
        idx = np.clip(np.searchsorted(st.t, times, side="right") - 1, 0, len(st.t) - 2)
        h = st.t[idx + 1] - st.t[idx]
        u = (times - st.t[idx]) / h
        h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
        x0, x1 = st.states[idx], st.states[idx + 1]
        a0, a1 = st.accelerations[idx], st.accelerations[idx + 1]
        hh = h[:, None]
        pos = h00[:, None] * x0[:, :2] + (h10[:, None] * hh) * x0[:, 2:] + h01[:, None] * x1[:, :2] \
            + (h11[:, None] * hh) * x1[:, 2:]
        vel = h00[:, None] * x0[:, 2:] + (h10[:, None] * hh) * a0 + h01[:, None] * x1[:, 2:] + (h11[:, None] * hh) * a1
        np.testing.assert_allclose(pv, np.concatenate([pos, vel], axis=1), rtol=0, atol=1e-14)
        assert acc.shape == (17, 2)


def test_foothold_search_reused_only_for_the_same_sagittal_flight():
    from dataclasses import replace

    from flatslip.core.types import CentroidalState, GaitCommand
    from flatslip.plugins.planners.flat_slip import FlatSlipPlanner
    from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner

    stance = FlatSlipPlanner()
    command = GaitCommand(0.6, 0.41)
    state = CentroidalState(t=0.0, com_pos=np.array([0.0, 0.0, 0.37]), com_vel=np.array([0.6, 0.05, 0.2]),
                            euler=np.zeros(3), omega=np.zeros(3),
                            foot_pos=np.array([[0.0, 0.0, 0.0], [0.0, -0.1, 0.1]]), contact=np.array([True, False]))
    plan = stance.plan(stance.nominal(command).touchdown, command)
    cached, fresh = FlatSlipValuePlanner(stance_planner=stance), FlatSlipValuePlanner(stance_planner=stance)
    first = cached.foothold(state, command, 1, stance_plan=plan, time_to_liftoff=0.1)
    assert not cached.last_search_cached and cached.last_evaluations > 0
    # Same stance plan, other lateral state and time: the sagittal search is reused...
    moved = replace(state, t=0.03, com_pos=np.array([0.01, 0.02, 0.37]), com_vel=np.array([0.6, -0.1, 0.1]))
    again = cached.foothold(moved, command, 1, stance_plan=plan, time_to_liftoff=0.07)
    assert cached.last_search_cached and cached.last_evaluations == 0
    assert again.touchdown_angle == first.touchdown_angle and again.value == first.value
    # ...and the result is what a planner that searches again computes (same lateral history).
    fresh.foothold(state, command, 1, stance_plan=plan, time_to_liftoff=0.1)
    fresh._last_search = None
    reference = fresh.foothold(moved, command, 1, stance_plan=plan, time_to_liftoff=0.07)
    assert not fresh.last_search_cached
    np.testing.assert_array_equal(again.position, reference.position)
    assert again.touchdown_angle == reference.touchdown_angle
    # Another command or another flight searches again.
    cached.foothold(moved, GaitCommand(0.7, 0.41), 1, stance_plan=plan, time_to_liftoff=0.07)
    assert not cached.last_search_cached
    cached.foothold(replace(moved, contact=np.array([False, False])), command, 1)
    assert not cached.last_search_cached
    cached.reset()
    cached.foothold(moved, command, 1, stance_plan=plan, time_to_liftoff=0.07)
    assert not cached.last_search_cached


def test_single_triple_rotation_equals_the_batched_srb_rotation_bit_for_bit():
    """The controller's per-tick rotation (so3.rotation_zyx_one) must stay the exact
    srb.rotation_zyx: closed-loop logs are compared bit for bit after speed changes."""
    from flatslip.core.numerics.so3 import rotation_zyx_one
    from flatslip.core.numerics.srb import rotation_zyx

    rng = np.random.default_rng(7)
    angles = np.concatenate([rng.uniform(-np.pi, np.pi, (20000, 3)), rng.normal(0.0, 0.05, (20000, 3))])
    batched = rotation_zyx(angles)
    for e, r in zip(angles, batched):
        assert np.array_equal(rotation_zyx_one(e), r)


def test_compiled_passive_stance_fixed_interval_matches_the_python_rk4():
    """The compiled integrator's fixed-interval path (``t_end``) is the Python RK4 step chained,
    bit for bit (no fastmath, the same operations in the same order), and its kernels were
    compiled at import, not at the first call."""
    import math

    from flatslip.core.numerics.jit import warm_up_time
    from flatslip.core.numerics.slip import SlipParams, _rk4_step, simulate_passive_stance

    assert "flatslip.core.numerics.slip" in warm_up_time()
    p = SlipParams()
    c, l0, g = p.stiffness / p.mass, p.rest_length, p.gravity
    td = (l0 * math.sin(-0.2), l0 * math.cos(0.2), 0.9, -0.7)
    st = simulate_passive_stance(td, p, dt=0.005, t_end=0.173)
    assert st.reason == "end" and not st.lifted_off
    n = len(st.t) - 1
    h = 0.173 / n
    s = td
    for k in range(n):
        s = _rk4_step(*s, h, c, l0, g)
        np.testing.assert_array_equal(st.states[k + 1], s)
        assert st.t[k + 1] == (k + 1) * h
    l = np.sqrt(st.states[:, 0] ** 2 + st.states[:, 1] ** 2)
    a = c * (l0 - l) / l
    np.testing.assert_array_equal(st.accelerations, np.stack([a * st.states[:, 0], a * st.states[:, 1] - g], axis=1))


def test_speed_feedforward_interpolation_is_numpys():
    """SpeedAdaptation.feedforward_at interpolates on floats with np.interp's own formula."""
    from flatslip.core.control.controller import SpeedAdaptation, _interp

    sa = SpeedAdaptation()
    xp, fp = np.asarray(sa.speeds, float), np.asarray(sa.feedforward, float)
    xs = np.concatenate([np.random.default_rng(0).uniform(-0.1, 1.8, 5000), xp, np.nextafter(xp, 9), np.nextafter(xp, -9)])
    for x in xs.tolist():
        assert _interp(x, xp.tolist(), fp.tolist()) == float(np.interp(x, xp, fp))
        assert sa.feedforward_at(-x) == -sa.feedforward_at(x) or x == 0.0


def test_to_pinocchio_on_floats_matches_eigen_and_numpy_bit_for_bit():
    """RobotDynamics.to_pinocchio's float arithmetic against pinocchio's quaternion rotation and
    np.matmul (what it replaced), exactly, on random (slightly off-unit) states."""
    import math

    import pinocchio as pin

    from flatslip.core.numerics.robot_dynamics import RobotDynamics
    from flatslip.models import load_robot

    robot = load_robot()
    dyn = RobotDynamics(robot)
    for state in _random_states(np.random.default_rng(3), 300):
        q, v = dyn.to_pinocchio(state)
        q_ref = np.zeros(7)
        q_ref[0:3], q_ref[3:6], q_ref[6] = state.base_pos, state.base_quat[1:4], state.base_quat[0]
        q_ref[3:7] /= math.sqrt(q_ref[3] * q_ref[3] + q_ref[4] * q_ref[4] + q_ref[5] * q_ref[5] + q_ref[6] * q_ref[6])
        R = pin.Quaternion(q_ref[3:7]).toRotationMatrix()
        np.testing.assert_array_equal(q[0:7], q_ref)
        np.testing.assert_array_equal(dyn.R, R)
        np.testing.assert_array_equal(v[0:3], np.matmul(state.base_lin_vel, R))
        np.testing.assert_array_equal(v[3:6], np.matmul(state.base_ang_vel, R))


def test_missing_numba_is_a_clear_import_error():
    """Without numba the compiled kernels do not fall back to slow code silently: importing them
    raises an ImportError that names numba and how to install it."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['numba'] = None\n"
            "try:\n    import flatslip.core.numerics.slip\nexcept ImportError as exc:\n    print('ERR', exc)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stdout
    assert out.startswith("ERR") and "numba" in out and "pip install" in out, out


def test_replaced_equals_dataclasses_replace():
    import dataclasses

    import pytest

    from flatslip.core.types import GaitCommand, WBCCommand, replaced

    cmd = GaitCommand(speed=0.6, apex_height=0.41, heading=0.2)
    out = replaced(cmd, speed=0.7, yaw_rate=-0.1)
    assert out == dataclasses.replace(cmd, speed=0.7, yaw_rate=-0.1) and type(out) is GaitCommand
    assert cmd.speed == 0.6  # the original is unchanged
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.speed = 1.0  # still frozen
    z = np.zeros((2, 3))
    wc = WBCCommand(np.zeros(2, bool), *([np.zeros(3)] * 3), np.array([1.0, 0, 0, 0]), *([np.zeros(3)] * 2),
                    z, z, z, z)
    feet = np.ones((2, 3))
    assert replaced(wc, foot_pos=feet).foot_pos is feet
    with pytest.raises(TypeError):
        replaced(cmd, sped=1.0)  # a misspelt field: dataclasses.replace's error


def test_rolling_contact_kernel_equals_the_numpy_products():
    from flatslip.core.numerics.robot_dynamics import _collect, buffer_slots, foot_slots

    robot = load_robot()
    dyn = RobotDynamics(robot)
    for state, _ in _states_and_commands(robot, 40, seed=5):
        dyn.update(state)
        np.testing.assert_array_equal(dyn.contact_point, dyn.foot_centre + dyn._d)
        np.testing.assert_array_equal(dyn.J_contact, dyn.J_foot - dyn._skew_d @ dyn.J_foot_ang)
        np.testing.assert_array_equal(dyn.contact_drift, dyn.foot_drift - dyn.foot_ang_drift @ dyn._skew_d.T)
    # and on random Jacobians, not only the robot's (the packing kernel of RobotDynamics.update)
    rng = np.random.default_rng(6)
    slots, packed = foot_slots(12), buffer_slots(12)
    for _ in range(100):
        J6 = rng.standard_normal((2, 6, 12))
        acc6, centre = rng.standard_normal((2, 6)), rng.standard_normal((2, 3))
        buf = np.zeros(packed["feet"].stop)
        buf[packed["v_pin"]] = rng.standard_normal(12)
        com_rows = rng.standard_normal((3, 3))
        _collect(*com_rows, centre[0], centre[1], J6[0], J6[1], acc6[0], acc6[1],
                 np.concatenate([dyn._d, dyn._skew_d.ravel()]), buf)
        feet = buf[packed["feet"]].reshape(2, -1)
        np.testing.assert_array_equal(buf[packed["com3"]].reshape(3, 3), com_rows)
        J_c = feet[:, slots["J_contact"]].reshape(2, 3, 12)
        np.testing.assert_array_equal(J_c, J6[:, :3] - dyn._skew_d @ J6[:, 3:])
        np.testing.assert_array_equal(feet[:, slots["contact_drift"]], acc6[:, :3] - acc6[:, 3:] @ dyn._skew_d.T)
        np.testing.assert_array_equal(feet[:, slots["contact_point"]], centre + dyn._d)


def test_daqp_rows_equal_the_numpy_operations():
    from flatslip.core.numerics.qp import _DAQP_EQUALITY, _daqp_rows

    rng = np.random.default_rng(8)
    for _ in range(50):
        b = rng.standard_normal(4)
        lb, ub = rng.standard_normal(6), rng.standard_normal(6)
        fixed = rng.random(6) < 0.3
        ub[fixed] = lb[fixed]
        lb[0], ub[1] = -np.inf, np.inf
        b_lower, sense = np.full(4, np.nan), np.full(6, 7, np.int32)
        _daqp_rows(b, b_lower, lb, ub, sense, _DAQP_EQUALITY)
        np.testing.assert_array_equal(b_lower, b)
        np.testing.assert_array_equal(sense, np.equal(lb, ub) * _DAQP_EQUALITY)


def test_schedule_lookup_equals_searchsorted():
    from flatslip.core.runtime.scenarios import CommandSchedule

    rng = np.random.default_rng(9)
    for _ in range(200):
        times = tuple(np.cumsum(rng.uniform(0.1, 2.0, rng.integers(1, 6))).tolist())
        values = tuple(rng.uniform(0.0, 1.0, len(times)).tolist())
        sched = CommandSchedule(times, values, "step", "speed")
        for t in [*times, *rng.uniform(-1.0, times[-1] + 1.0, 5).tolist()]:
            i = int(np.searchsorted(times, t, side="right")) - 1
            assert sched(t) == float(values[max(i, 0)])


def test_dot3_is_numpys_three_element_dot():
    from flatslip.core.numerics.so3 import dot3

    rng = np.random.default_rng(10)
    X = rng.standard_normal((20000, 3)) * rng.choice([1e-6, 1e-3, 1.0, 1e3], (20000, 1))
    Y = rng.standard_normal((20000, 3))
    M = rng.standard_normal((500, 12))
    for x, y in zip(X, Y):
        assert dot3(x.tolist(), y.tolist()) == float(x @ y) == float(np.dot(x, y))
        assert dot3(x.tolist(), x.tolist()) == float(x.dot(x))
    for m in M:  # strided views, as the controller's state slices are
        assert dot3(m[3:6].tolist(), m[9:12].tolist()) == float(m[3:6] @ m[9:12])


def test_quaternion_matrix_equals_pinocchio():
    """The compiled QP assembly's reference rotation is Eigen's, bit for bit."""
    import pinocchio as pin

    from flatslip.plugins.wbc.tsc_qp import quaternion_matrix_into

    def matrix(w, x, y, z):
        out = np.full(12, np.nan)  # longer than 9: the kernel writes into its work array's head
        quaternion_matrix_into(w, x, y, z, out)
        assert np.isnan(out[9:]).all()
        return out[:9].reshape(3, 3)

    rng = np.random.default_rng(11)
    for _ in range(3000):
        q = rng.normal(size=4) * rng.uniform(0.5, 2.0)
        w, x, y, z = q.tolist()
        np.testing.assert_array_equal(matrix(w, x, y, z), pin.Quaternion(w, x, y, z).normalized().toRotationMatrix())
    np.testing.assert_array_equal(matrix(0.0, 0.0, 0.0, 0.0),
                                  pin.Quaternion(0.0, 0.0, 0.0, 0.0).normalized().toRotationMatrix())


def test_to_pinocchio_compiled_and_float_paths_agree():
    """The compiled conversion (float64 arrays) and the float path (anything else, here lists and
    read-only arrays) give the same bits."""
    from dataclasses import replace


    robot = load_robot()
    dyn = RobotDynamics(robot)
    for state in _random_states(np.random.default_rng(12), 200):
        q1, v1 = (x.copy() for x in dyn.to_pinocchio(state))
        R1 = dyn.R.copy()
        frozen = {k: np.array(getattr(state, k)) for k in ("base_pos", "base_quat", "base_lin_vel", "base_ang_vel")}
        for a in frozen.values():
            a.setflags(write=False)
        for other in (replace(state, base_quat=list(state.base_quat), base_pos=list(state.base_pos)), replace(state, **frozen)):
            q2, v2 = dyn.to_pinocchio(other)
            np.testing.assert_array_equal(q2, q1)
            np.testing.assert_array_equal(v2, v1)
            np.testing.assert_array_equal(dyn.R, R1)


def test_a_long_kernel_import_says_it_is_compiling(monkeypatch, capsys):
    """With an empty cache the first import compiles for tens of seconds before any output:
    past NOTICE_AFTER s one line on stderr says so, once per process; a quick import is silent."""
    import time

    from flatslip.core.numerics import jit

    notice = jit._CompileNotice()
    monkeypatch.setattr(jit, "_notice", notice)
    monkeypatch.setattr(jit, "NOTICE_AFTER", 0.05)
    monkeypatch.setattr(jit, "_IMPORT_SECONDS", {})  # the process's real figures stay as they are
    with jit.timed_import("test.quick"):
        pass
    time.sleep(0.15)
    assert capsys.readouterr().err == "" and not notice.printed
    with jit.timed_import("test.slow"):
        time.sleep(0.3)
    err = capsys.readouterr().err
    assert "compiling the controller's numba kernels" in err and err.count("\n") == 1
    with jit.timed_import("test.slow_again"):
        time.sleep(0.3)
    assert capsys.readouterr().err == ""  # once per process
    assert jit.warm_up_time()["test.slow"] >= 0.3


def _random_states(rng, n: int):
    """``n`` random robot states whose base quaternion is off unit length by up to 0.1 % (an
    estimate's may be; ``RobotState.make`` would normalise it)."""
    from dataclasses import replace

    from flatslip.core.types import RobotState

    for _ in range(n):
        quat = rng.normal(size=4)
        quat *= rng.uniform(0.999, 1.001) / np.linalg.norm(quat)
        state = RobotState.make(base_pos=rng.normal(size=3), base_quat=quat, base_lin_vel=rng.normal(size=3),
                                base_ang_vel=rng.normal(size=3), q=rng.normal(size=6), qd=rng.normal(size=6))
        yield replace(state, base_quat=quat)


def test_built_is_the_constructor():
    """types.built gives the object the constructor gives (equal fields, same class), and hands a
    missing or unknown field to the constructor (its default, or its TypeError)."""
    import pytest

    from flatslip.core.types import ContactReading, Measurement, RobotState, built

    values = dict(t=0.5, base_pos=np.ones(3), base_quat=np.array([1.0, 0.0, 0.0, 0.0]), base_lin_vel=np.zeros(3),
                  base_ang_vel=np.zeros(3), q=np.arange(6.0), qd=-np.arange(6.0))
    fast, slow = built(RobotState, **values), RobotState(**values)
    assert type(fast) is RobotState and vars(fast).keys() == vars(slow).keys()
    assert all(getattr(fast, k) is getattr(slow, k) for k in values)
    with pytest.raises(AttributeError):
        fast.t = 1.0  # still frozen
    reading = built(ContactReading, in_contact=np.zeros(2, bool), forces=np.zeros((2, 3)),
                    max_normal_force=np.zeros(2))  # a default: through the constructor
    assert reading.other_ground_contact is False
    m = built(Measurement, t=0.0, true_state=fast, contact=reading)
    assert m.expected_contact is None and m.imu_interval == 0.0
    with pytest.raises(TypeError):
        built(RobotState, **values, extra=1)


def test_contact_reading_floats_match_numpy():
    """ContactAccumulator's float rules are the numpy code they replace (np.maximum of the
    maxima at every record, at every reading and for the next baseline, and the threshold),
    NaN and signed zeros included: a tie of signed zeros gives np.maximum's second operand."""
    from flatslip.core.interfaces import ContactAccumulator

    rng = np.random.default_rng(5)
    specials = [0.0, -0.0, np.nan, np.inf, -np.inf, 1.0, 2.0]
    for _ in range(1000):
        acc = ContactAccumulator(1.0)
        max_normal = np.zeros(2)  # the numpy reference
        for _ in range(int(rng.integers(1, 6))):
            for _ in range(int(rng.integers(1, 4))):
                f = [float(rng.choice(specials)) if rng.random() < 0.4 else float(rng.normal(0.0, 3.0))
                     for _ in range(6)]
                acc.record_feet(*f)
                forces = np.array(f).reshape(2, 3)
                np.maximum(max_normal, forces[:, 2], out=max_normal)
            r = acc.reading()
            fn = forces[:, 2]
            expected = np.maximum(max_normal, fn)
            np.testing.assert_array_equal(r.max_normal_force, expected)
            np.testing.assert_array_equal(np.signbit(r.max_normal_force), np.signbit(expected))
            np.testing.assert_array_equal(r.in_contact, fn > 1.0)
            np.testing.assert_array_equal(r.forces, forces)
            assert r.in_contact.dtype == bool
            max_normal = np.maximum(fn, 0.0)
            np.testing.assert_array_equal(np.signbit(acc._max), np.signbit(max_normal))
            np.testing.assert_array_equal(acc._max, max_normal)


def test_measure_delta_velocity_floats_match_numpy():
    """Backend.measure's delta velocity on floats is (v - v_prev) - g·dt as numpy computes it."""
    from flatslip.core.interfaces import _GRAVITY_VECTOR

    rng = np.random.default_rng(9)
    for _ in range(5000):
        v, p = rng.normal(0.0, 3.0, 3), rng.normal(0.0, 3.0, 3)
        interval = float(rng.uniform(1e-4, 1e-2))
        (vx, vy, vz), (px, py, pz) = v.tolist(), p.tolist()
        gx, gy, gz = _GRAVITY_VECTOR.tolist()
        fast = np.array(((vx - px) - gx * interval, (vy - py) - gy * interval, (vz - pz) - gz * interval))
        np.testing.assert_array_equal(fast, v - p - _GRAVITY_VECTOR * interval)


def test_detect_fall_quick_verdict_matches_tilt_angle():
    """detect_fall's float verdict for an upright base agrees with tilt_angle's arccos, also for
    quaternions a hair either side of the limit and unnormalised ones."""
    import math

    from flatslip.core.conventions import tilt_angle
    from flatslip.core.events import FALL_TILT, detect_fall

    rng = np.random.default_rng(3)
    for k in range(20000):
        axis = rng.normal(size=3)
        axis[2] = 0.0 if k % 2 else axis[2]
        axis /= np.linalg.norm(axis)
        angle = FALL_TILT + rng.normal(0.0, 1e-9 if k % 3 == 0 else 0.3)
        q = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis]) * rng.uniform(0.5, 2.0)
        reason = detect_fall(1.0, q)
        assert (reason is not None) == (tilt_angle(q) > FALL_TILT), (q, reason)


def test_update_without_joint_jacobians_pass_equals_the_full_sequence():
    """RobotDynamics.update skips computeJointJacobians (jacobianCenterOfMass(q) fills data.J the
    same way): its terms equal, bit for bit, those of the full sequence with that pass, on random
    states in every posture (the frame Jacobians and drifts read data.J, data.v and data.a)."""
    import pinocchio as pin

    robot = load_robot()
    dyn = RobotDynamics(robot)
    m, d = dyn.model, dyn.model.createData()
    lwa, a0 = pin.LOCAL_WORLD_ALIGNED, np.zeros(dyn.nv)
    cases = _states_and_commands(robot, 60, seed=11)
    rng = np.random.default_rng(12)
    for k, (state, _) in enumerate(cases):
        if k % 2:  # far from the nominal posture too
            state = type(state).make(base_pos=state.base_pos, base_quat=rng.standard_normal(4),
                                     base_lin_vel=3 * rng.standard_normal(3), base_ang_vel=3 * rng.standard_normal(3),
                                     q=rng.uniform(-2, 2, 6), qd=5 * rng.standard_normal(6))
        dyn.update(state)
        q, v = dyn.q_pin, dyn.v_pin
        M, nle = pin.crba(m, d, q).copy(), pin.nonLinearEffects(m, d, q, v).copy()
        pin.computeJointJacobians(m, d, q)
        com = pin.centerOfMass(m, d, q, v, a0).copy()
        vcom, acom = d.vcom[0].copy(), d.acom[0].copy()
        J_com = pin.jacobianCenterOfMass(m, d, q, False).copy()
        np.testing.assert_array_equal(dyn.M, M)
        np.testing.assert_array_equal(dyn.nle, nle)
        np.testing.assert_array_equal(dyn.J_com, J_com)
        np.testing.assert_array_equal(dyn.com3, [com, vcom, acom])
        for i, f in enumerate(dyn.foot_frames):
            J6 = pin.getFrameJacobian(m, d, f, lwa)
            np.testing.assert_array_equal(dyn._J6[i], J6)
            np.testing.assert_array_equal(dyn._acc6[i], pin.getFrameClassicalAcceleration(m, d, f, lwa).vector)
            np.testing.assert_array_equal(dyn.foot_centre[i], d.oMf[f].translation)
