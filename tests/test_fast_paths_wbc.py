"""The compiled whole-body-control tick gives the numbers of the straightforward numpy code.

``tsc_qp`` assembles its QP and its output in two compiled calls, and
:meth:`RobotDynamics.update` packs the terms it reads from pinocchio in one. The reference
here is the formulation written with numpy and pinocchio calls, as the module docstring of
:mod:`flatslip.plugins.wbc.tsc_qp` states it. Copies are compared exactly; sums of products are
compared to 1e-12 relative (the compiled sums run in index order, numpy's BLAS in its own), and
the QP solutions to what that perturbation of an ill-conditioned QP allows.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from flatslip.core.benchmark.wbc import _states_and_commands
from flatslip.core.errors import InvalidInputError
from flatslip.core.numerics.qp import DenseQP, QPResult, solve_qp
from flatslip.core.numerics.robot_dynamics import RobotDynamics, foot_slots
from flatslip.core.types import WBCCommand, WBCOutput
from flatslip.models import load_robot
from flatslip.plugins.wbc.tsc_qp import TaskSpaceQP, _rotation_log, joint_acceleration_bounds, rotation_log

ROBOT = load_robot()


@pytest.fixture(scope="module")
def cases():
    return _states_and_commands(ROBOT, 48, seed=21)


def _numpy_terms(dyn: RobotDynamics, state):
    """RobotDynamics.update's terms from the plain pinocchio calls and numpy (the reference)."""
    m, d = dyn.model, dyn.model.createData()
    q, v = (x.copy() for x in dyn.to_pinocchio(state))
    M = pin.crba(m, d, q).copy()
    M = np.triu(M) + np.triu(M, 1).T
    nle = pin.nonLinearEffects(m, d, q, v).copy()
    pin.computeJointJacobians(m, d, q)
    com = pin.centerOfMass(m, d, q, v, np.zeros(dyn.nv)).copy()
    out = {"M": M, "nle": nle, "com": com, "com_vel": d.vcom[0].copy(), "com_drift": d.acom[0].copy(),
           "J_com": pin.jacobianCenterOfMass(m, d, q, False).copy()}
    pin.updateFramePlacements(m, d)
    lwa = pin.LOCAL_WORLD_ALIGNED
    J6 = np.array([pin.getFrameJacobian(m, d, f, lwa) for f in dyn.foot_frames])
    acc6 = np.array([pin.getFrameClassicalAcceleration(m, d, f, lwa).vector for f in dyn.foot_frames])
    centre = np.array([d.oMf[f].translation for f in dyn.foot_frames])
    S = dyn._skew_d
    out.update(foot_centre=centre, foot_centre_vel=J6[:, :3] @ v, J_foot=J6[:, :3], J_foot_ang=J6[:, 3:],
               foot_drift=acc6[:, :3], foot_ang_drift=acc6[:, 3:], contact_point=centre + dyn._d,
               J_contact=J6[:, :3] - S @ J6[:, 3:], contact_drift=acc6[:, :3] - acc6[:, 3:] @ S.T)
    return out, v


def test_robot_dynamics_update_equals_the_pinocchio_calls(cases):
    dyn = RobotDynamics(ROBOT)
    for state, _ in cases:
        dyn.update(state)
        ref, _ = _numpy_terms(dyn, state)
        for name, value in ref.items():
            if name == "foot_centre_vel":  # J v: a sum in index order against BLAS's
                np.testing.assert_allclose(getattr(dyn, name), value, rtol=1e-13, atol=1e-14, err_msg=name)
            else:
                np.testing.assert_array_equal(getattr(dyn, name), value, err_msg=name)
    # the packed rows are the attributes, at the documented slots
    slots = foot_slots(dyn.nv)
    for i in range(2):
        row = dyn.feet[i]
        np.testing.assert_array_equal(row[slots["centre"]], dyn.foot_centre[i])
        np.testing.assert_array_equal(row[slots["J6"]].reshape(6, dyn.nv), dyn._J6[i])
        np.testing.assert_array_equal(row[slots["J_contact"]].reshape(3, dyn.nv), dyn.J_contact[i])
    np.testing.assert_array_equal(dyn.com3, np.array([dyn.com, dyn.com_vel, dyn.com_drift]))


def _numpy_qp(wbc: TaskSpaceQP, state, command):
    """The QP of the tsc_qp module docstring, built with numpy from the RobotDynamics terms."""
    dyn, s = wbc.dyn, wbc.settings
    dyn.update(state)
    stance = tuple(bool(x) for x in command.stance)
    feet = [i for i in range(2) if stance[i]]
    swing = [i for i in range(2) if not stance[i]]
    nv, nc = dyn.nv, len(feet)
    n = nv + 3 * nc
    R_ref = pin.Quaternion(*command.base_quat).normalized().toRotationMatrix()
    rows, rhs = [], []
    cmd = command.com_acc + s.com_kp * (command.com_pos - dyn.com) + s.com_kd * (command.com_vel - dyn.com_vel)
    rows.append(math.sqrt(s.w_com) * dyn.J_com)
    rhs.append(math.sqrt(s.w_com) * (dyn.com_drift - cmd))
    cmd = (command.base_ang_acc + s.orientation_kp * rotation_log(R_ref @ dyn.R.T)
           + s.orientation_kd * (command.base_ang_vel - state.base_ang_vel))
    J_ori = np.zeros((3, nv))
    J_ori[:, 3:6] = dyn.R
    rows.append(math.sqrt(s.w_orientation) * J_ori)
    rhs.append(-math.sqrt(s.w_orientation) * cmd)
    for i in swing:
        point = dyn.foot_centre[i] - np.array([0.0, 0.0, ROBOT.foot_radius])
        cmd = (command.foot_acc[i] + s.swing_kp * (command.foot_pos[i] - point)
               + s.swing_kd * (command.foot_vel[i] - dyn.foot_centre_vel[i]))
        rows.append(math.sqrt(s.w_swing) * dyn.J_foot[i])
        rhs.append(math.sqrt(s.w_swing) * (dyn.foot_drift[i] - cmd))
    T, e = np.vstack(rows), np.concatenate(rhs)
    P = np.zeros((n, n))
    P[:nv, :nv] = T.T @ T + np.diag(np.r_[np.full(6, s.w_base_acc), np.full(nv - 6, s.w_joint_acc)])
    P[nv:, nv:] = s.w_force * np.eye(3 * nc)
    q = np.zeros(n)
    q[:nv] = T.T @ e
    q[nv:] = -s.w_force * command.forces[feet].reshape(-1)
    Jc = dyn.J_contact[feet].reshape(3 * nc, nv)
    A = np.zeros((6 + 3 * nc, n))
    A[:6, :nv] = dyn.M[:6]
    A[:6, nv:] = -Jc[:, :6].T
    A[6:, :nv] = Jc
    b = np.r_[-dyn.nle[:6], -dyn.contact_drift[feet].reshape(-1)]
    friction = np.zeros((4 * nc, n))
    for k in range(nc):
        c = nv + 3 * k
        friction[4 * k:4 * k + 4, c:c + 3] = [[1, 0, -s.mu], [-1, 0, -s.mu], [0, 1, -s.mu], [0, -1, -s.mu]]
    jsel = dyn.v_index
    torque = np.hstack([dyn.M[jsel], -Jc[:, jsel].T])
    G = np.vstack([friction, torque])
    h = np.r_[np.zeros(4 * nc), ROBOT.torque_limits - dyn.nle[jsel]]
    h_lower = np.r_[np.full(4 * nc, -np.inf), -ROBOT.torque_limits - dyn.nle[jsel]]
    lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    lb[nv + 2::3], ub[nv + 2::3] = 0.0, s.fz_max
    lo, hi = joint_acceleration_bounds(state.q, state.qd, ROBOT.joint_lower, ROBOT.joint_upper,
                                       s.joint_limit_deceleration, s.control_dt)
    lb[jsel], ub[jsel] = lo, hi
    return {"P": P, "q": q, "A": A, "b": b, "G": G, "h": h, "h_lower": h_lower, "lb": lb, "ub": ub}, feet


def _close(actual, expected, name, rtol=1e-12):
    scale = max(float(np.abs(expected[np.isfinite(expected)]).max(initial=0.0)), 1.0)
    np.testing.assert_array_equal(np.isfinite(actual), np.isfinite(expected), err_msg=name)
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=rtol * scale, err_msg=name)


def test_compiled_qp_and_output_equal_the_numpy_formulation(cases):
    wbc = TaskSpaceQP(ROBOT)
    for state, command in cases:
        ref, feet = _numpy_qp(wbc, state, command)
        out = wbc.compute(state, command)
        assert out.ok, out.status
        qp = wbc._layouts[tuple(bool(x) for x in command.stance)].qp
        for name, value in ref.items():
            _close(getattr(qp, name), value, name)
        np.testing.assert_array_equal(qp.P, qp.P.T)
        # the output from this solution, with numpy
        dyn, nv, x = wbc.dyn, wbc.nv, wbc.last_result.x
        a, F = x[:nv], x[nv:]
        Jc = dyn.J_contact[feet].reshape(-1, nv)
        tau = np.clip((dyn.M @ a + dyn.nle - Jc.T @ F)[dyn.v_index], -ROBOT.torque_limits, ROBOT.torque_limits)
        lin, ang, qdd = dyn.acc_to_world(a)
        forces = np.zeros((2, 3))
        forces[feet] = F.reshape(-1, 3)
        for name, value in (("tau", tau), ("base_lin_acc", lin), ("base_ang_acc", ang), ("qdd", qdd),
                            ("forces", forces)):
            _close(getattr(out, name), value, name)
        # and the solution of the numpy QP, to what a last-bit change of this QP allows (its
        # Hessian's condition number is about 1e13: the swing weight 1e6 against 1e-7 damping)
        sol = solve_qp(ref["P"], ref["q"], ref["G"], ref["h"], ref["A"], ref["b"], ref["lb"], ref["ub"])
        assert sol.ok
        np.testing.assert_allclose(x, sol.x, rtol=0.0, atol=1e-5 * max(1.0, np.abs(sol.x).max()))


def test_compiled_rotation_log_equals_pinocchio_log3():
    rng = np.random.default_rng(22)
    for kind in ("any", "small", "tiny", "near pi"):
        for _ in range(500):
            axis = rng.standard_normal(3)
            axis /= np.linalg.norm(axis)
            theta = {"any": rng.uniform(0.0, np.pi), "small": 10 ** rng.uniform(-8, -1),
                     "tiny": 10 ** rng.uniform(-300, -9), "near pi": np.pi - 10 ** rng.uniform(-9, -1)}[kind]
            R = pin.exp3(theta * axis)
            out = np.zeros(3)
            _rotation_log(R.ravel(), out, 0)
            # log3's acos loses digits where ours does not: both within 1e-10 of θ a.
            np.testing.assert_allclose(out, rotation_log(R), rtol=0.0, atol=1e-10, err_msg=kind)
            np.testing.assert_allclose(out, theta * axis, rtol=0.0, atol=1e-14 if kind != "near pi" else 1e-8)
    out = np.zeros(3)
    _rotation_log(pin.exp3(np.array([0.0, np.pi, 0.0])).ravel(), out, 0)  # at π, ±a are the same rotation
    np.testing.assert_allclose(np.abs(out), [0.0, np.pi, 0.0], atol=1e-12)
    _rotation_log(np.eye(3).ravel(), out, 0)
    np.testing.assert_array_equal(out, np.zeros(3))


def test_fast_results_are_the_dataclasses(cases):
    """The DenseQP result and the WBC output skip the frozen constructors: the same objects."""
    wbc = TaskSpaceQP(ROBOT)
    state, command = cases[0]
    out = wbc.compute(state, command)
    assert type(out) is WBCOutput and set(vars(out)) == {f.name for f in dataclasses.fields(WBCOutput)}
    assert dataclasses.replace(out).status == out.status
    res = wbc.last_result
    assert type(res) is QPResult and set(vars(res)) == {f.name for f in dataclasses.fields(QPResult)}
    again = QPResult(**vars(res))
    assert all(np.array_equal(getattr(again, k), getattr(res, k)) for k in vars(res))
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.ok = False
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.ok = False


def test_rows_prepared_is_used_once():
    qp = DenseQP(2, 1, 0)
    qp.P[:] = np.eye(2)
    qp.A[:] = [[1.0, 1.0]]
    qp.b[:] = 1.0
    qp.rows_prepared = True  # claims b's lower bound is written: it is not (-inf), so only b <= ... holds
    assert qp.solve().ok and not qp.rows_prepared
    res = qp.solve()  # the flag is cleared: this solve writes the rows itself
    np.testing.assert_allclose(res.x, [0.5, 0.5], atol=1e-12)


def test_malformed_inputs_still_name_the_field(cases):
    """The compiled assembly rejects wrong types and shapes; the checks then say which field."""
    wbc = TaskSpaceQP(ROBOT)
    state, command = cases[1]
    fields = {f.name: getattr(command, f.name) for f in dataclasses.fields(WBCCommand)}
    with pytest.raises(InvalidInputError, match="base_quat"):
        wbc.compute(state, WBCCommand(**{**fields, "base_quat": np.zeros(3)}))
    with pytest.raises(InvalidInputError, match="forces"):
        wbc.compute(state, WBCCommand(**{**fields, "forces": np.zeros(6)}))
    with pytest.raises(InvalidInputError, match="foot_vel"):
        wbc.compute(state, WBCCommand(**{**fields, "foot_vel": np.full((2, 3), np.inf)}))
    with pytest.raises(InvalidInputError, match="stance"):
        wbc.compute(state, WBCCommand(**{**fields, "stance": np.array([True, False, True])}))
    # well-formed but not float64 arrays (lists, integers, read-only): the same answer as arrays
    ref = wbc.compute(state, command)
    frozen = command.com_pos.copy()
    frozen.setflags(write=False)
    other = WBCCommand(**{**fields, "com_vel": list(command.com_vel), "foot_acc": np.zeros((2, 3), dtype=int),
                          "com_pos": frozen, "stance": command.stance.astype(int)})
    out = wbc.compute(state, other)
    for name in ("tau", "base_lin_acc", "base_ang_acc", "qdd", "forces"):
        np.testing.assert_array_equal(getattr(out, name), getattr(ref, name), err_msg=name)


def _terms(dyn: RobotDynamics) -> dict:
    """Every term an update() leaves, copied (its buffers and pinocchio's M, nle, J_com)."""
    return {"buf": dyn.buf.copy(), "M": dyn.M.copy(), "nle": dyn.nle.copy(), "J_com": dyn.J_com.copy(),
            "oMi": np.array([p.translation for p in dyn.data.oMi])}


def _assert_terms(dyn: RobotDynamics, expected: dict) -> None:
    for name, value in _terms(dyn).items():
        np.testing.assert_array_equal(value, expected[name], err_msg=name)
        assert np.array_equal(np.signbit(value), np.signbit(expected[name])), name


def test_update_is_keyed_on_the_state_numbers(cases):
    """A second update() of the same numbers computes nothing; any other numbers (the same
    object changed in place, -0.0 for +0.0, a NaN), or another method run between, compute."""
    dyn, fresh = RobotDynamics(ROBOT), RobotDynamics(ROBOT)
    (s1, _), (s2, _) = cases[0], cases[1]

    def reference(state):
        fresh.update(state)
        return _terms(fresh)

    dyn.update(s1)
    ref1 = reference(s1)
    x = dyn.com3[0, 0]
    dyn.com3[0, 0] = x + 1.0  # a skipped pass leaves what is in place: this shows that it is skipped
    dyn.update(s1)
    assert dyn.com3[0, 0] == x + 1.0
    dyn.com3[0, 0] = x
    dyn.update(s2)
    _assert_terms(dyn, reference(s2))
    dyn.update(s1)
    _assert_terms(dyn, ref1)
    # the same object, other numbers
    changed = dataclasses.replace(s1, qd=s1.qd.copy())
    dyn.update(changed)
    changed.qd[2] += 0.25
    dyn.update(changed)
    _assert_terms(dyn, reference(changed))
    # -0.0 is another input than +0.0 (the sign reaches pinocchio's v)
    zero = dataclasses.replace(s1, qd=np.where(np.arange(6) == 3, 0.0, s1.qd))
    dyn.update(zero)
    negative = dataclasses.replace(zero, qd=np.where(np.arange(6) == 3, -0.0, s1.qd))
    dyn.update(negative)
    _assert_terms(dyn, reference(negative))
    # a NaN is never equal to itself: every update computes (and the result is NaN, not stale)
    nan = dataclasses.replace(s1, qd=np.where(np.arange(6) == 1, np.nan, s1.qd))
    dyn.update(nan)
    dyn.M[0, 0] = 0.0
    dyn.update(nan)
    assert dyn.M[0, 0] != 0.0
    # any other method of the object, or forget(), makes the next update compute
    for other in (lambda: dyn.com_state(s2), lambda: dyn.com_and_feet(s2), lambda: dyn.foot_points(s2),
                  lambda: dyn.to_pinocchio(s2), dyn.forget):
        dyn.update(s1)
        other()
        pin.forwardKinematics(dyn.model, dyn.data, fresh.q_pin)  # what a caller of forget() may do
        dyn.M[0, 0] = 0.0
        dyn.update(s1)
        _assert_terms(dyn, ref1)
    # lists (the Python conversion) have no key: always computed, with the same numbers
    listed = dataclasses.replace(s1, q=list(s1.q), qd=list(s1.qd))
    dyn.update(listed)
    dyn.M[0, 0] = 0.0
    dyn.update(listed)
    _assert_terms(dyn, ref1)


def test_centroidal_numbers_are_com_and_feet_and_the_euler_angles(cases):
    from flatslip.core.conventions import euler_zyx_from_quat
    from flatslip.core.numerics.robot_dynamics import centroidal_numbers

    a, b = RobotDynamics(ROBOT), RobotDynamics(ROBOT)
    rng = np.random.default_rng(5)
    for k, (state, _) in enumerate(cases):
        com, com_vel, _, feet = a.com_and_feet(state)
        b.update(state)
        quat = state.base_quat if k % 3 else rng.standard_normal(4) * 10.0 ** rng.uniform(-3, 3)
        if k % 7 == 0:
            quat[rng.integers(4)] = 0.0
        expected = np.concatenate([com, com_vel, euler_zyx_from_quat(quat), feet.ravel()])
        np.testing.assert_array_equal(centroidal_numbers(b, quat), expected)
        # a strided quaternion goes through numpy: the same numbers
        strided = np.repeat(quat, 2)[::2]
        np.testing.assert_array_equal(centroidal_numbers(b, strided), expected)
    # a |sin| beyond 1 by rounding is clipped as euler_zyx_from_quat clips it
    quat = np.array([0.5, 0.5, 0.5, -0.5]) * (1.0 + 1e-16)
    np.testing.assert_array_equal(centroidal_numbers(b, quat)[6:9], euler_zyx_from_quat(quat))


def test_the_controller_and_tsc_qp_share_one_pass(cases):
    """With tsc_qp, the running controller's centroidal state comes from the WBC's own update
    (one rigid-body pass per tick) and is the separate passes' one, bit for bit; so are the
    WBC's outputs after it. Another WBC, or another robot's, is not shared."""
    from flatslip.core.control.controller import RunningController
    from flatslip.core.numerics.robot_dynamics import shared_dynamics
    from flatslip.core.types import EstimatedState

    wbc, alone = TaskSpaceQP(ROBOT), TaskSpaceQP(ROBOT)
    shared = RunningController(ROBOT, stack=None, wbc=wbc, command=None)
    separate = RunningController(ROBOT, stack=None, wbc=None, command=None)
    assert shared.dynamics is wbc.dyn and shared._one_pass
    assert separate.dynamics is not wbc.dyn and not separate._one_pass
    for state, command in cases:
        estimate = EstimatedState(t=0.5, state=state, contact=np.array(command.stance))
        x, y = shared.centroidal(estimate), separate.centroidal(estimate)
        for f in dataclasses.fields(x):
            np.testing.assert_array_equal(getattr(x, f.name), getattr(y, f.name), err_msg=f.name)
        hips = [h.translation.copy() for h in shared._hips]
        out, ref = wbc.compute(state, command), alone.compute(state, command)
        for name in ("tau", "base_lin_acc", "base_ang_acc", "qdd", "forces"):
            np.testing.assert_array_equal(getattr(out, name), getattr(ref, name), err_msg=name)
        assert all(np.array_equal(h, s.translation) for h, s in zip(hips, separate._hips))
    other = dataclasses.replace(ROBOT, foot_radius=ROBOT.foot_radius * 2)
    assert shared_dynamics(wbc, other) is None and shared_dynamics(object(), ROBOT) is None
    assert shared_dynamics(wbc, dataclasses.replace(ROBOT, name="copy")) is wbc.dyn


def _python_path(wbc: TaskSpaceQP) -> TaskSpaceQP:
    """``wbc`` made to solve through DenseQP.solve (the path without the one compiled call)."""
    for lay in wbc._layouts.values():
        lay.kernel = False
    return wbc


def _assert_same_output(out, ref) -> None:
    for name in ("tau", "base_lin_acc", "base_ang_acc", "qdd", "forces"):
        np.testing.assert_array_equal(getattr(out, name), getattr(ref, name), err_msg=name)
    assert (out.ok, out.status) == (ref.ok, ref.status)


def _assert_same_result(res, ref) -> None:
    np.testing.assert_array_equal(res.x, ref.x)
    for name in ("ok", "status", "solver", "iterations", "exitflag"):
        assert getattr(res, name) == getattr(ref, name), name
    assert res.objective == ref.objective or (math.isnan(res.objective) and math.isnan(ref.objective))
    assert res.solve_time > 0.0 if res.ok else True


def test_the_one_call_tick_is_the_python_path(cases):
    """compute() in one compiled call (assembly, daqp through its C entry point, the retry
    without joint limits, the output) gives the DenseQP.solve path's output and result, bit for
    bit: on the cases, on states whose joint-limit bounds are infeasible (the retry), and with a
    one-iteration limit on daqp (failures: the previous torques are held)."""
    from flatslip.core.numerics.qp import _daqp_direct

    assert _daqp_direct() is not None  # the pinned daqp (the fast path is tested, not skipped)
    past = []
    for state, command in cases[:8]:
        q, qd = state.q.copy(), state.qd.copy()
        q[3] = ROBOT.joint_upper[3] + 0.05  # past the stop, and moving away from it fast
        qd[3] = -200.0
        past.append((dataclasses.replace(state, q=q, qd=qd), command))
    for options, runs in (({}, cases + past), ({"solver_settings": {"iter_limit": 1}}, cases)):
        fast, slow = TaskSpaceQP(ROBOT, **options), _python_path(TaskSpaceQP(ROBOT, **options))
        statuses = set()
        for state, command in runs:
            out, ref = fast.compute(state, command), slow.compute(state, command)
            _assert_same_output(out, ref)
            _assert_same_result(fast.last_result, slow.last_result)
            statuses.add(out.status)
        assert all(lay.kernel for lay in fast._layouts.values() if lay.kernel is not None)
        if options:
            assert any(not s.startswith("optimal") for s in statuses)  # failures were compared
        else:
            assert {"optimal", "optimal (joint limits relaxed)"} <= statuses


def test_a_copied_layout_asks_for_its_own_daqp_structures(cases):
    """The compiled call reaches daqp through addresses of C structures that point at one
    DenseQP's buffers: a copied layout (pickle, deepcopy) drops them and gets its own."""
    import copy

    wbc = TaskSpaceQP(ROBOT)
    for state, command in cases[:8]:
        wbc.compute(state, command)
    for lay in wbc._layouts.values():
        if not lay.kernel:
            continue
        twin = copy.deepcopy(lay)
        assert twin.kernel is None and twin.qp._direct is None
        call, x, info = twin.qp.kernel_buffers()
        assert not np.shares_memory(x, lay.kernel[1]) and not np.any(np.isin(call, lay.kernel[0]))


def test_a_patched_solve_sees_every_wbc_qp(cases, monkeypatch):
    """A DenseQP.solve patched in (flatslip bench records the problems that way), even after the
    compiled path is set up, is called for every WBC solve, with the same outputs."""
    wbc, ref = TaskSpaceQP(ROBOT), TaskSpaceQP(ROBOT)
    for state, command in cases[:4]:
        wbc.compute(state, command), ref.compute(state, command)
    seen = []
    original = DenseQP.solve

    def solve(self, raise_on_failure=False):
        seen.append(self)
        return original(self, raise_on_failure)

    monkeypatch.setattr(DenseQP, "solve", solve)
    for state, command in cases[4:12]:
        out = wbc.compute(state, command)
        monkeypatch.setattr(DenseQP, "solve", original)
        _assert_same_output(out, ref.compute(state, command))
        monkeypatch.setattr(DenseQP, "solve", solve)
    assert len(seen) == 8 and all(qp in [lay.qp for lay in wbc._layouts.values()] for qp in seen)
