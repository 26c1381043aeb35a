"""The 500 Hz controller tick's fast paths give the numbers of the numpy code they replace.

Each test compares the per-tick path (floats, one compiled kernel) with the plain numpy
expressions it replaced (kept here as the reference), bit for bit: the closed-loop logs are
compared array for array after speed changes (issue 15).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flatslip.core.types import CentroidalState, GaitCommand


def _same(a, b) -> bool:
    """Equal arrays, zeros' signs included (NaN where NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True) and np.array_equal(np.signbit(a), np.signbit(b))


def _numpy_euler(q) -> np.ndarray:
    """euler_zyx_from_quat as it was: numpy's norm, arctan2 and arcsin."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    roll, yaw = np.arctan2([2 * (w * x + y * z), 2 * (w * z + x * y)], [1 - 2 * (x * x + y * y), 1 - 2 * (y * y + z * z)])
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return np.array([roll, pitch, yaw])


def test_command_kernel_is_the_numpy_expressions_it_replaced():
    """The compiled command numbers are numpy's: the interpolated state and forces, ΣF/m - g,
    quat_from_euler_zyx, R I Rᵀ (rotation_zyx, matmul on OpenBLAS) and Σ (c - p) × f - ω × (I ω)
    (the np.cross formula) and np.linalg.solve's answer, zeros' signs included."""
    from flatslip.core.control.kernels import command_numbers
    from flatslip.core.control.locomotion import _solve
    from flatslip.core.conventions import quat_from_euler_zyx
    from flatslip.core.numerics.jit import lapack_int
    from flatslip.core.numerics.srb import SRBParams, rotation_zyx

    srb = SRBParams()
    rng = np.random.default_rng(11)
    I_world, rhs, lu, pivots = np.empty((3, 3)), np.empty(3), np.empty((3, 3)), np.empty(3, dtype=lapack_int)
    for it in range(3000):
        n = int(rng.integers(1, 8))
        states, forces = rng.standard_normal((n + 1, 12)), 100.0 * rng.standard_normal((n, 2, 3))
        if it % 4 == 0:
            states[:, 0:3] = 0.0  # level: exact zeros (and -0.0) in R
        elif it % 4 == 1:
            states[:, 0:3] *= 1e-3
        if it % 5 == 0:
            states[:, 6:9] = 0.0
        k = int(rng.integers(0, n))
        w = float(rng.uniform()) if it % 3 else float(it % 2)
        in_stance = [bool(b) for b in rng.integers(0, 2, 2)]
        stance = rng.standard_normal((2, 3))
        x, f, acc, quat, ang = np.empty(12), np.empty((2, 3)), np.empty(3), np.empty(4), np.empty(3)
        info = command_numbers(states, forces, k, w, in_stance[0], in_stance[1], stance, srb.inertia, srb.mass,
                               srb.gravity, x, f, acc, quat, I_world, rhs, ang, lu, pivots)
        assert info == 0
        x_ref = (1 - w) * states[k] + w * states[k + 1]
        f_ref = forces[k].copy()
        f_ref[~np.array(in_stance)] = 0.0
        R = rotation_zyx(x_ref[0:3])
        I_ref = R @ srb.inertia @ R.T
        # The cross products as the numpy-era stack wrote them out on floats (np.cross's arithmetic;
        # np.cross itself sums the feet's moments as numpy does, equal up to the sign of a zero).
        (ax, ay, az), (bx, by, bz) = (stance - x_ref[3:6]).tolist()
        (fx, fy, fz), (gx, gy, gz) = f_ref.tolist()
        wx, wy, wz = x_ref[6:9].tolist()
        hx, hy, hz = (I_ref @ x_ref[6:9]).tolist()
        rhs_ref = np.array([((ay * fz - az * fy) + (by * gz - bz * gy)) - (wy * hz - wz * hy),
                            ((az * fx - ax * fz) + (bz * gx - bx * gz)) - (wz * hx - wx * hz),
                            ((ax * fy - ay * fx) + (bx * gy - by * gx)) - (wx * hy - wy * hx)])
        assert np.array_equal(rhs_ref, np.cross(stance - x_ref[3:6], f_ref).sum(axis=0)
                              - np.cross(x_ref[6:9], I_ref @ x_ref[6:9]))
        assert _same(x, x_ref) and _same(f, f_ref)
        assert _same(acc, f_ref.sum(axis=0) / srb.mass - np.array([0.0, 0.0, srb.gravity]))
        assert _same(quat, quat_from_euler_zyx(x_ref[0:3]))
        assert _same(I_world, I_ref) and _same(rhs, rhs_ref)
        expected = np.linalg.solve(I_ref, rhs_ref)
        assert _same(ang, expected) and _same(_solve(I_world, rhs), expected)


def _random_tick(stack, rng, it: int):
    """Put ``stack`` in a random tick's situation (its solution, phase, plan, foothold, flags and
    options) and return (state, command, the stack's stance flags, stance_over, (k, w))."""
    import bisect
    from types import SimpleNamespace

    from flatslip.core.types import Foothold, MPCSolution

    n = int(rng.integers(1, 12))
    t0 = float(rng.uniform(0.0, 2.0))
    stack.solution = MPCSolution(forces=100.0 * rng.standard_normal((n, 2, 3)), states=rng.standard_normal((n + 1, 12)))
    stack.solution_grid = t0 + np.concatenate([[0.0], np.cumsum(rng.uniform(0.005, 0.025, n))])
    t = float(rng.choice([rng.uniform(t0 - 0.01, stack.solution_grid[-1] + 0.01), stack.solution_grid[it % (n + 1)]]))
    stack.stance_pos = 0.3 * rng.standard_normal((2, 3))
    stack.organizer.phase = int(rng.integers(0, 3))
    stack.plan = None if it % 7 == 0 else SimpleNamespace(duration=float(rng.uniform(0.05, 0.3)))
    stack.t_touchdown = t - float(rng.uniform(0.0, 0.4))
    stack.foothold = None if it % 5 == 0 else Foothold(0.3 * rng.standard_normal(3), float(rng.uniform(-0.3, 0.3)),
                                                      float(rng.uniform(0.0, 0.3)))
    stack.next_foot = int(rng.integers(0, 2))
    stack._same_foot = bool(rng.integers(0, 2))
    stack.blind_level = float(rng.choice([0.0, 0.03, -0.02]))
    cfg = stack.config
    cfg.late_touchdown_margin = None if it % 3 == 0 else float(rng.uniform(0.0, 0.05))
    cfg.swing_pass_margin = None if it % 4 == 0 else float(rng.uniform(0.0, 0.08))
    cfg.swing_pass_ahead = float(rng.uniform(-0.05, 0.05))
    com = rng.standard_normal(3) * [0.3, 0.3, 0.1] + [0.0, 0.0, float(rng.choice([0.3, 0.38, 0.45]))]
    vel = rng.standard_normal(3)
    if it % 6 == 0:
        vel[2] = rng.choice([0.0, -0.0])
    state = CentroidalState(t=t, com_pos=com, com_vel=vel, euler=np.zeros(3), omega=np.zeros(3),
                            foot_pos=0.3 * rng.standard_normal((2, 3)), contact=np.zeros(2, bool))
    command = GaitCommand(0.6, 0.41, heading=float(rng.choice([0.0, -0.0, rng.uniform(-3.0, 3.0)])))
    vz = float(vel[2])
    plan = stack.plan
    stance_over = plan is not None and t - stack.t_touchdown >= plan.duration
    flags = [False, False]
    if stack.organizer.phase != 0:
        flags[stack.organizer.phase - 1] = not ((plan is None or stance_over) and vz > 0.0)
    grid = stack.solution_grid.tolist()
    k = min(max(bisect.bisect_right(grid, t) - 1, 0), len(grid) - 2)
    w = min(max(float((t - grid[k]) / max(grid[k + 1] - grid[k], 1e-9)), 0.0), 1.0)
    return state, command, flags, stance_over, (k, w)


class _Shaper:
    """A SwingShaper with random state (the controller's arrays) that records releases."""

    def __init__(self, rng, it):
        self.q, self.qd, self.lower = rng.uniform(-0.5, 0.5, 6), rng.uniform(-20.0, 20.0, 6), rng.uniform(-1.0, 0.0, 6)
        self.knees = (2, 5) if it % 5 else None
        # Last stance flags, lift-off times (some -inf, some recent), blend times, last tick.
        self.state = np.array([float(rng.integers(0, 2)), float(rng.integers(0, 2)),
                               float(rng.choice([-math.inf, rng.uniform(-0.2, 0.0)])),
                               float(rng.choice([-math.inf, rng.uniform(-0.2, 0.0)])),
                               float(rng.uniform(0.02, 0.15)), float(rng.uniform(0.02, 0.15)),
                               float(rng.integers(0, 2)), float(rng.uniform(-0.004, 0.0))])
        self.start, self.prev = 0.3 * rng.standard_normal((2, 3)), 0.3 * rng.standard_normal((2, 2, 3))
        self.hips = 0.3 * rng.standard_normal((2, 3)) + [0.0, 0.0, 0.5]
        self.reach = float(rng.uniform(0.2, 0.6)) if it % 3 else -1.0
        self.ttd = float(rng.choice([math.nan, rng.uniform(0.0, 0.3)]))
        self.flags = np.zeros(4, bool)
        self.recorded = []

    def swing_args(self):
        k0, k1 = self.knees or (0, 0)
        return (self.knees is not None, self.q, self.qd, k0, k1, self.lower, 1000.0, 0.05, self.state, 0.15, 0.6,
                self.ttd, 2.0, 3.0, self.start, self.hips[0], self.hips[1], self.reach, 0.02, 4.0, 30.0, self.prev,
                self.flags)

    def record_release(self, t, flags):
        self.recorded += [(float(t), foot) for foot in (0, 1) if flags[2 + foot]]


def _python_shaping(shaper, stance, state, next_foot, has_fh):
    """RunningController._release_extended's decision and _shape_swing's bookkeeping as the Python
    floats of e008a3d computed them: (final flags, released feet, h, rates, dt, new swing state,
    new lift-off points)."""
    from flatslip.core.control.swing import min_jerk

    final = list(stance)
    released = []
    if shaper.knees is not None and not state.com_vel[2] <= 0.0 and (stance[0] or stance[1]):
        for foot in (0, 1):
            j = shaper.knees[foot]
            closing = min(float(shaper.qd[j]), 0.0)
            if stance[foot] and shaper.q[j] - shaper.lower[j] < closing * closing / (2.0 * 1000.0) + 0.05:
                final[foot] = False
                released.append(foot)
    sw, start = shaper.state.tolist(), shaper.start.copy()
    was = [sw[0] != 0.0, sw[1] != 0.0]
    t = state.t
    h = [math.nan, math.nan]
    for i in (0, 1):
        if final[i]:
            continue
        if was[i]:
            start[i] = state.foot_pos[i]
            sw[2 + i] = t
            T = 0.15
            if i == next_foot and has_fh and math.isfinite(shaper.ttd):
                T = min(T, max(0.6 * float(shaper.ttd), 0.02))
            sw[4 + i] = float(T)
        s = float((t - sw[2 + i]) / sw[4 + i])
        if s < 1.0:
            h[i] = min_jerk(s)[0]
    dt = t - sw[7]
    rates = sw[6] != 0.0 and dt > 0
    rate = [rates and not (final[i] or was[i]) for i in (0, 1)]
    sw[0:2] = [1.0 if final[0] else 0.0, 1.0 if final[1] else 0.0]
    sw[6:8] = [1.0, t]
    return final, released, h, rate, dt, np.array(sw), start


def test_the_compiled_command_is_the_python_floats_it_replaced(reference_stack):
    """LocomotionStack._command's compiled call gives the bits of the Python code it replaced
    (e008a3d): the MPC state and forces interpolated at now (bisect and clip on floats), ΣF/m - g
    of the unreleased forces, the foot targets of _foot_targets (the Python floats, blind ground
    at the blind level), the controller's early release (its decision, the released foot's zeroed
    force and lifted target, its record) and swing bookkeeping (lift-off points, minimum-jerk
    blend fractions with libm's pow, rates, time step), then the swing references of
    kernels.swing_references on those targets (itself checked against the Python floats below)."""
    from flatslip.core.control.kernels import swing_references

    stack = reference_stack
    rng = np.random.default_rng(23)
    for it in range(3000):
        state, command, flags, stance_over, (k, w) = _random_tick(stack, rng, it)
        shaper = _Shaper(rng, it) if it % 4 else None
        if shaper is None:
            final = flags
        else:
            before = (shaper.state.copy(), shaper.start.copy(), shaper.prev.copy())
            final, released, h, rate, dt, sw, start = _python_shaping(shaper, flags, state, stack.next_foot,
                                                                     stack.foothold is not None)
        out = stack._command(state, command, shaper)
        states, forces = stack.solution.states, stack.solution.forces
        x = (1 - w) * states[k] + w * states[k + 1]
        f = forces[k].copy()
        f[~np.array(flags)] = 0.0
        assert _same(out.com_pos, x[3:6]) and _same(out.com_vel, x[9:12]) and _same(out.base_ang_vel, x[6:9])
        assert _same(out.com_acc, f.sum(axis=0) / stack.srb.mass - np.array([0.0, 0.0, stack.srb.gravity]))
        f[~np.array(final)] = 0.0
        assert _same(out.forces, f) and out.stance.tolist() == final, it
        targets = np.array(stack._foot_targets(state, command, flags, final, float(state.com_vel[2]), stance_over))
        if shaper is None:
            assert _same(out.foot_pos, targets), it
            assert not out.foot_vel.any() and not out.foot_acc.any()
            continue
        assert shaper.recorded == [(state.t, foot) for foot in released]
        assert _same(shaper.state, sw) and _same(shaper.start, start), it
        rows, prev_ref = np.empty((3, 2, 3)), before[2].copy()
        swing_references(not final[0], not final[1], h[0], h[1], rate[0], rate[1], start, targets, np.zeros((2, 3)),
                         np.zeros((2, 3)), shaper.hips[0], shaper.hips[1], shaper.reach, 0.02, dt, 4.0, 30.0, prev_ref,
                         rows)
        for got, want in zip((out.foot_pos, out.foot_vel, out.foot_acc), rows):
            assert _same(got, want), it
        assert _same(shaper.prev, prev_ref)


def test_the_command_takes_arrays_the_kernel_does_not_as_their_copies(reference_stack):
    """Fortran-ordered MPC arrays and a strided SRB inertia give the command of their C-contiguous
    copies; a CentroidalState of the wrong shape is an InvalidInputError naming the shapes."""
    from flatslip.core.errors import InvalidInputError
    from flatslip.core.numerics.srb import SRBParams
    from flatslip.core.types import MPCSolution

    stack = reference_stack
    rng = np.random.default_rng(15)
    state, command, *_ = _random_tick(stack, rng, 1)
    fast = stack._command(state, command)
    sol = stack.solution
    stack.solution = MPCSolution(forces=np.asfortranarray(sol.forces), states=np.asfortranarray(sol.states))
    strided = np.zeros((6, 6))
    strided[::2, ::2] = stack.srb.inertia
    stack.srb = SRBParams(mass=stack.srb.mass, inertia=strided[::2, ::2])
    slow = stack._command(state, command)
    for name in ("stance", "com_pos", "com_vel", "com_acc", "base_quat", "base_ang_vel", "base_ang_acc", "foot_pos",
                 "foot_vel", "foot_acc", "forces"):
        assert _same(getattr(fast, name), getattr(slow, name)), name
    bad = CentroidalState(t=state.t, com_pos=np.zeros(2), com_vel=state.com_vel, euler=np.zeros(3), omega=np.zeros(3),
                          foot_pos=state.foot_pos, contact=np.zeros(2, bool))
    with pytest.raises(InvalidInputError, match=r"com_pos \(2,\).*must be \(3,\)"):
        stack._command(bad, command)


def test_euler_from_quaternion_is_the_numpy_formula():
    from flatslip.core.conventions import euler_zyx_from_quat

    rng = np.random.default_rng(13)
    quats = np.concatenate([rng.standard_normal((4000, 4)), [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
                            np.array([1.0, 0.0, 0.0, 0.0]) + 1e-3 * rng.standard_normal((2000, 4))])
    for q in quats:
        expected = _numpy_euler(q)
        assert _same(euler_zyx_from_quat(q), expected)
        assert _same(euler_zyx_from_quat(q.tolist()), expected)  # the general path
    strided = np.repeat(quats[:50], 2, axis=1)[:, ::2]  # non-contiguous rows: the general path
    for q, q0 in zip(strided, quats[:50]):
        assert _same(euler_zyx_from_quat(q), _numpy_euler(q0))


def test_a_reference_command_is_reused_only_for_the_same_floats():
    from flatslip.core.control.locomotion import command_key

    a = GaitCommand(0.6, 0.41, 0.0, 0.0, 0.0)
    assert command_key(a, 0.1, 0.0) == command_key(GaitCommand(0.6, 0.41), 0.1, 0.0)
    assert command_key(a, 0.1, 0.0) != command_key(GaitCommand(0.6, 0.41, heading=-0.0), 0.1, 0.0)
    assert command_key(a, 0.1, 0.0) != command_key(a, 0.1, -0.0)
    assert command_key(a, 0.1, 0.0) != command_key(GaitCommand(0.6 + 1e-16 * 4, 0.41), 0.1, 0.0)
    bad = GaitCommand("fast", 0.41)  # not a number: a key equal to no other, not an error here
    assert command_key(bad, 0.0, 0.0) != command_key(bad, 0.0, 0.0)


def _flight_state(t: float, heading_z: float = 0.9) -> CentroidalState:
    return CentroidalState(t=t, com_pos=np.array([0.3 * t, 0.01, heading_z]), com_vel=np.array([0.6, 0.0, 0.5]),
                           euler=np.zeros(3), omega=np.zeros(3), foot_pos=np.array([[0.0, 0.1, 0.2], [0.0, -0.1, 0.2]]),
                           contact=np.zeros(2, bool))


def test_the_stack_reference_is_a_new_command_only_when_it_changes(reference_stack):
    stack = reference_stack
    stack._t_last_tick = None
    cmd = GaitCommand(0.6, 0.41)
    r1 = stack.reference(_flight_state(0.0), cmd)
    r2 = stack.reference(_flight_state(0.002), GaitCommand(0.6, 0.41))
    assert r2 is r1 and r1 == GaitCommand(0.6, 0.41, heading=0.0, yaw_rate=0.0)
    r3 = stack.reference(_flight_state(0.004), GaitCommand(0.7, 0.41))
    assert r3 is not r1 and r3.speed == 0.7
    turning = stack.reference(_flight_state(0.006), GaitCommand(0.7, 0.41, heading=0.5))
    assert turning.heading == stack.heading_reference and 0.0 < turning.heading < 0.5
    assert turning.yaw_rate == stack.heading_rate > 0.0
    # The same command object: reused while the heading reference and its rate keep their bits.
    straight = GaitCommand(0.7, 0.41)
    stack.config.max_heading_rate = None  # a heading step is followed at once
    stack.reference(_flight_state(0.008), straight)  # the step: a rate for one tick
    first = stack.reference(_flight_state(0.010), straight)
    assert stack.reference(_flight_state(0.012), straight) is first
    stack.config.max_heading_rate = 1.0
    stack.heading_reference = 0.1  # turning back toward 0: other floats, a new reference
    back = stack.reference(_flight_state(0.014), straight)
    assert back is not first and back.heading == stack.heading_reference != first.heading


def test_organizer_ground_flags_are_on_ground():
    from flatslip.core.control.locomotion import ModeOrganizer

    org = ModeOrganizer(ground_tol=0.001)
    rng = np.random.default_rng(14)
    for _ in range(500):
        feet = rng.choice([0.0, 0.001, 0.0011, -0.002, 0.05, np.nan], (2, 3))
        state = CentroidalState(t=0.0, com_pos=np.zeros(3), com_vel=np.zeros(3), euler=np.zeros(3),
                                omega=np.zeros(3), foot_pos=feet, contact=rng.integers(0, 2, 2).astype(bool))
        assert org._ground_flags(state) == org.on_ground(state).tolist()


def test_cached_hip_placements_follow_every_forward_kinematics():
    from flatslip.core.benchmark.wbc import _states_and_commands
    from flatslip.core.control.controller import RunningController
    from flatslip.models import load_robot

    robot = load_robot()
    ctl = RunningController.__new__(RunningController)
    RunningController.__init__(ctl, robot, stack=None, wbc=None, command=None)
    for state, _ in _states_and_commands(robot, 10, seed=4):
        ctl.dynamics.com_and_feet(state)
        for hip, view, j in zip(ctl._hips, (ctl._hip0, ctl._hip1), ctl._reach[0]):
            assert np.array_equal(hip.translation, ctl.dynamics.data.oMi[j].translation)
            assert np.array_equal(view, ctl.dynamics.data.oMi[j].translation)  # the kernel's views
        ctl.dynamics.update(state)  # the full update (the shared dynamics' pass) too
        for view, j in zip((ctl._hip0, ctl._hip1), ctl._reach[0]):
            assert np.array_equal(view, ctl.dynamics.data.oMi[j].translation)


@pytest.fixture
def reference_stack():
    from flatslip.core.api import build_stack
    from flatslip.core.control.locomotion import build_locomotion_stack
    from flatslip.models import load_robot

    robot = load_robot()
    comps = build_stack({"backend": "mujoco"}, robot, kinds=("stance_planner", "foothold_planner", "mpc"))
    return build_locomotion_stack(robot, comps["stance_planner"], comps["foothold_planner"], comps["mpc"])


def test_a_singular_inertia_gets_numpys_own_answer(reference_stack):
    import warnings

    from flatslip.core.control.locomotion import _solve
    from flatslip.core.numerics.srb import SRBParams

    stack = reference_stack
    state, command, *_ = _random_tick(stack, np.random.default_rng(16), 1)
    stack.srb = SRBParams(mass=20.0, inertia=np.zeros((3, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ang = stack._command(state, command).base_ang_acc
        expected = _solve(stack._I_world, stack._rhs)
    assert _same(ang, expected) and not np.isfinite(ang).any()


def _clip_floats(x: float, y: float, z: float, limit: float) -> list[float]:
    """The row (x, y, z) scaled down to a norm of at most ``limit``, on Python floats: the
    arithmetic of RunningController._shape_swing at e008a3d."""
    k = min(1.0, limit / max(math.sqrt(x * x + y * y + z * z), 1e-12))
    return [x * k, y * k, z * k]


def test_the_float_clip_is_numpys_norm_clip():
    """The reference clip below is numpy's row-norm clip, bit for bit (so the kernel compared
    with it is too)."""
    rng = np.random.default_rng(7)
    for _ in range(500):
        row = rng.standard_normal(3) * rng.choice([1e-14, 0.1, 3.0, 100.0])
        limit = float(rng.uniform(0.5, 30.0))
        norm = np.linalg.norm(row[None, :], axis=1, keepdims=True)
        expected = (row[None, :] * np.minimum(1.0, limit / np.maximum(norm, 1e-12)))[0]
        np.testing.assert_array_equal(np.array(_clip_floats(*row.tolist(), limit)), expected)


def _python_swing_references(swing, h, rate, start, pos, vel, acc, hips, reach, radius, dt, max_speed, max_acc, prev):
    """swing_references as the Python floats of RunningController._shape_swing computed it
    (e008a3d), for the comparison below: returns (pos, vel, acc) as lists."""
    from flatslip.core.numerics.so3 import dot3

    pos, vel, acc = pos.tolist(), vel.tolist(), acc.tolist()
    for i in (0, 1):
        if not swing[i]:
            continue
        row = pos[i]
        if not math.isnan(h[i]):
            sx, sy, _ = start[i].tolist()
            row[0], row[1] = sx + h[i] * (row[0] - sx), sy + h[i] * (row[1] - sy)
        if reach > 0:
            hx, hy, hz = hips[i].tolist()
            px, py, pz = row
            d = [(px + 0.0) - hx, (py + 0.0) - hy, (pz + radius) - hz]
            n = math.sqrt(dot3(d, d))
            if n > reach:
                k = reach / n
                dx, dy, dz = d
                pos[i] = [(hx + dx * k) - 0.0, (hy + dy * k) - 0.0, (hz + dz * k) - radius]
        if rate[i]:
            (x, y, z), (a, b, c) = pos[i], prev[0, i].tolist()
            vel[i] = _clip_floats((x - a) / dt, (y - b) / dt, (z - c) / dt, max_speed)
            (x, y, z), (a, b, c) = vel[i], prev[1, i].tolist()
            acc[i] = _clip_floats((x - a) / dt, (y - b) / dt, (z - c) / dt, max_acc)
    return pos, vel, acc


def test_swing_reference_kernel_is_the_python_floats_it_replaced():
    """kernels.swing_references gives the bits of the Python float arithmetic it replaced (blend,
    reach limit, clipped rates; zeros' signs included), and leaves this tick's positions and
    velocities in ``prev``."""
    from flatslip.core.control.kernels import swing_references

    rng = np.random.default_rng(21)
    for it in range(3000):
        swing = [bool(b) for b in rng.integers(0, 2, 2)]
        h = [float(rng.uniform()) if rng.uniform() < 0.5 else math.nan for _ in range(2)]
        rate = [swing[i] and bool(rng.integers(0, 2)) for i in range(2)]
        start, pos, vel, acc = (0.3 * rng.standard_normal((2, 3)) for _ in range(4))
        if it % 7 == 0:
            pos[:, 0:2] = -0.0  # signed zeros through the + 0.0
        hips = [0.3 * rng.standard_normal(3) + [0.0, 0.0, 0.5] for _ in range(2)]
        reach = float(rng.uniform(0.2, 0.6)) if it % 3 else -1.0
        dt = float(rng.choice([0.002, 0.001, 1e-7]))
        prev = 0.3 * rng.standard_normal((2, 2, 3))
        if it % 5 == 0:
            prev[0] = pos  # no motion: the 1e-12 floor of the norm
        expected = _python_swing_references(swing, h, rate, start, pos, vel, acc, hips, reach, 0.02, dt, 4.0, 30.0,
                                            prev)
        out, prev_in = np.empty((3, 2, 3)), prev.copy()
        swing_references(swing[0], swing[1], h[0], h[1], rate[0], rate[1], start, pos, vel, acc, hips[0], hips[1],
                         reach, 0.02, dt, 4.0, 30.0, prev_in, out)
        for got, want in zip(out, expected):
            assert _same(got, np.array(want)), it
        assert _same(prev_in[0], out[0]) and _same(prev_in[1], out[1])


def test_the_running_line_follows_the_lateral_speed_with_the_line_reference(reference_stack):
    """With lateral_reference="line" (its only reader) the stack's running line moves at the
    commanded lateral speed and pivots with the heading about the point abreast of the CoM."""
    stack = reference_stack
    stack.config.lateral_reference = "line"
    stack._t_last_tick = None
    command = GaitCommand(0.6, 0.41, lateral_speed=0.3)
    stack.reference(_flight_state(0.0), command)
    stack.y_line = 0.01
    for k in range(1, 51):
        stack.reference(_flight_state(0.002 * k), command)
    assert stack.y_line == pytest.approx(0.01 + 0.3 * 0.1)
    # A heading step of 90°: the line pivots about the point abreast of the CoM (the offset is kept).
    turned = GaitCommand(0.6, 0.41, lateral_speed=0.0, heading=math.pi / 2)
    stack.config.max_heading_rate = None
    offset = 0.01 - stack.y_line  # the CoM's y minus the line (heading 0: n = +y)
    state = _flight_state(0.102)
    stack.reference(state, turned)
    n = np.array([-1.0, 0.0, 0.0])
    assert float(np.dot(state.com_pos, n)) - stack.y_line == pytest.approx(offset)


def test_the_adapted_command_is_reused_only_for_the_same_command_and_bias_bits():
    from flatslip.core.control.controller import RunningController

    ctl = RunningController.__new__(RunningController)
    ctl._adapted_key, ctl._adapted_last = None, None
    cmd = GaitCommand(0.6, 0.41)
    for bias in (0.02, 0.02, 0.0, -0.0, -0.0, 0.01, 0.02):
        ctl.speed_bias = bias
        out = ctl._adapted(cmd)
        assert out.speed == 0.6 + bias and math.copysign(1.0, out.speed) == math.copysign(1.0, 0.6 + bias)
        again = ctl._adapted(cmd)
        assert again is out
        assert ctl._adapted(GaitCommand(0.6, 0.41)) is out  # an equal command: the key's reuse
    still = GaitCommand(-0.0, 0.41)
    ctl.speed_bias = 0.0
    zero = ctl._adapted(still)
    ctl.speed_bias = -0.0
    negative = ctl._adapted(still)  # the same command object, a bias of the other zero's sign
    assert negative is not zero and math.copysign(1.0, negative.speed) < 0.0 < math.copysign(1.0, zero.speed)


def test_the_speed_bias_and_governed_command_are_reused_only_while_their_inputs_are_the_same():
    """Without an observation _adapt_speed's bias is _bias of the decayed residual, reused while
    the command object and the committed residual are the same; _governed likewise."""
    from types import SimpleNamespace

    from flatslip.core.control.controller import RunningController, SpeedAdaptation
    from flatslip.core.control.locomotion import LEFT_STANCE

    ctl = RunningController.__new__(RunningController)
    ctl.speed_adaptation = SpeedAdaptation()
    ctl.stack = SimpleNamespace(events=[], phase=LEFT_STANCE, plan=None, heading_reference=0.0)
    ctl._n_events, ctl._residual, ctl._residual_cmd, ctl._governor_anchor = 0, 0.03, 0.5, 0.6
    cmd = GaitCommand(0.6, 0.41)
    state = _flight_state(0.0)
    ctl._adapt_speed(state, cmd)
    first = ctl.speed_bias
    assert first == ctl._bias(cmd, ctl._decayed_residual(cmd)) and first != ctl._bias(cmd, 0.03)
    ctl._adapt_speed(state, cmd)
    assert ctl.speed_bias is first
    ctl._residual = 0.05  # committed at a touchdown: computed again
    ctl._adapt_speed(state, cmd)
    assert ctl.speed_bias == ctl._bias(cmd, ctl._decayed_residual(cmd)) != first
    fast = GaitCommand(1.5, 0.41)
    governed = ctl._governed(fast)
    assert governed.speed == 0.6 + 0.6 and ctl._governed(fast) is governed
    ctl._governor_anchor = 0.7  # a new anchor (a touchdown): governed again
    again = ctl._governed(fast)
    assert again is not governed and again.speed == 0.7 + 0.6
