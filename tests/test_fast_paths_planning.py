"""The compiled and restructured paths of the 30 Hz planning layers give the bits of the numpy
code they replace (kept as the reference): the stance planner's V_S kernel, the MPC's condensing
and QP assembly, and the MPC problem builder.

Exact equality (``np.array_equal``) throughout: these paths do the same IEEE operations in the
same order and call the same BLAS/LAPACK routines with the operands in the same layout.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flatslip.core.errors import SolverError
from flatslip.core.numerics.slip import touchdown_state
from flatslip.core.types import GaitCommand, SagittalState
from flatslip.plugins.planners.flat_slip import FlatSlipPlanner


def _touchdowns(planner: FlatSlipPlanner, command: GaitCommand, rng, count: int) -> list[SagittalState]:
    """Touchdowns around the command's nominal one (speed ±0.4 m/s, apex ±3 cm, angle ±12°), a
    third of them moved into mid-stance (a shorter leg, any vertical velocity)."""
    nominal = planner.nominal(command)
    angle0 = nominal.touchdown_angle if nominal is not None else 0.0
    out = []
    while len(out) < count:
        try:
            td = touchdown_state(command.speed + rng.uniform(-0.4, 0.4), command.apex_height + rng.uniform(-0.03, 0.03),
                                 angle0 + math.radians(rng.uniform(-12, 12)), planner.params)
        except Exception:  # noqa: BLE001 - an apex too low for that angle: draw again
            continue
        if rng.uniform() < 0.3:
            shrink = rng.uniform(0.8, 0.99)
            td = SagittalState(td.x * shrink, td.z * shrink, td.xd, td.zd * rng.uniform(-1.0, 1.0))
        out.append(td)
    return out


@pytest.mark.parametrize("options", [
    {},
    {"hip_torque_weight": 0.0},
    {"friction": False, "free_liftoff_x": False},
    {"q1": [1.0, 0.5, 0.1, 0.0, 0.0, 0.0], "degree": 7},
])
def test_compiled_stance_value_equals_the_numpy_reference(options):
    planner = FlatSlipPlanner(**options)
    rng = np.random.default_rng(11)
    seen = {"unconstrained": 0, "optimal": 0, "fallback": 0}
    for speed in (0.0, 0.6, 1.5, -0.5):
        command = GaitCommand(speed, 0.41)
        for td in _touchdowns(planner, command, rng, 60):
            try:
                a = planner._solve(td, command)
            except SolverError as exc:
                with pytest.raises(SolverError, match="flat_slip"):
                    planner._solve_reference(td, command)
                assert "flat_slip" in str(exc)
                continue
            b = planner._solve_reference(td, command)
            np.testing.assert_array_equal(a.gamma, b.gamma)
            assert (a.value, a.duration, a.fallback, a.qp_status) == (b.value, b.duration, b.fallback, b.qp_status)
            seen[a.qp_status] += 1
            seen["fallback"] += a.fallback
    assert seen["optimal"] + seen["unconstrained"] > 150, seen
    if planner.friction:
        # Both QP paths (DAQP and the unconstrained optimum) and the fallback reference were compared.
        assert seen["optimal"] > 0 and seen["unconstrained"] > 0 and seen["fallback"] > 0, seen


@pytest.fixture(scope="module")
def mpc_problems():
    """MPC problems of a 1 s reduced-order run of the reference stack, in stance and in flight,
    plus each with the linearisation points of its first pass moved (a lateral offset, a roll)."""
    from flatslip.core.benchmark.mpc import record_problems

    return record_problems(1.0)


def _close(a, b, rtol):
    """a equals b within rtol relative to b's largest entry (the products' summation order
    differs, so entries near zero differ by rtol times the matrix's scale, not their own)."""
    assert a.shape == b.shape
    scale = max(float(np.abs(b).max()), 1e-300)
    err = float(np.abs(a - b).max()) / scale
    assert err <= rtol, f"relative error {err:.3g} > {rtol:.0e}"


def test_compiled_mpc_pass_matches_the_numpy_reference(mpc_problems):
    """_condense_kernel sums the structurally nonzero terms only (srb_convex's comment on it):
    free, S and the QP's P and q within 1e-12 of condense() and the numpy assembly, the solved
    forces and predicted states within 1e-9, the QP status the same."""
    from flatslip.plugins.mpc.srb_convex import _GRAVITY, _NO_UPDATE, SRBConvexMPC, _condense_kernel

    fast, ref = SRBConvexMPC(), SRBConvexMPC()
    rng = np.random.default_rng(3)
    assert len(mpc_problems) > 20
    n_stance = 0
    for problem in mpc_problems:
        path = np.vstack([problem.x0, problem.x_ref])
        lin = 0.5 * (path[:-1] + path[1:])
        lin[:, 0:3] += 0.05 * rng.standard_normal(lin[:, 0:3].shape)
        lin[:, 3:6] += 0.02 * rng.standard_normal(lin[:, 3:6].shape)
        le, lp = np.ascontiguousarray(lin[:, 0:3]), np.ascontiguousarray(lin[:, 3:6])
        _, n, steps, _, foot_pos, dt, x0, x_ref, steps64, feet64, inertia_inv, mass, weight = fast._prepare(problem)
        m = steps.shape[0]
        if m:
            n_stance += 1
            P, q = np.empty((3 * m, 3 * m)), np.empty(3 * m)
            free, S = _condense_kernel(le, lp, foot_pos, dt, x0, x_ref, steps64, feet64, inertia_inv, mass, _GRAVITY,
                                       fast._Q, fast._R, weight, fast.force_unit, 2.0, P, q, 0, *_NO_UPDATE)
            free_r, S_r, _ = ref.condense(problem, le, lp)
            Ss = S_r * weight
            QS = np.tile(ref.Q, n)[:, None] * Ss
            P_r = Ss.T @ QS + np.diag(np.tile(ref.R, m) * (weight / ref.force_unit) ** 2)
            q_r = QS.T @ (free_r - x_ref).reshape(-1)
            for a, b in ((free, free_r), (S, S_r), (P, P_r), (q, q_r)):
                _close(a, b, 1e-12)
            np.testing.assert_array_equal(P, P.T)
        a, b = fast._solve_once(problem, le, lp), ref._solve_once_reference(problem, le, lp)
        _close(a[0], b[0], 1e-9)
        _close(a[1], b[1], 1e-9)
        assert a[2:] == b[2:]
        # The whole update (three passes) against one made of reference passes.
        ref.compiled = False
        ref._pass = lambda prep, lin_euler, lin_pos: ref._solve_once_reference(prep[0], lin_euler, lin_pos)
        sa, sb = fast.solve(problem), ref.solve(problem)
        del ref._pass
        _close(sa.forces, sb.forces, 1e-9)
        _close(sa.states, sb.states, 1e-9)
        assert (sa.ok, sa.status) == (sb.ok, sb.status)
    assert n_stance > 10


@pytest.mark.parametrize("degree", [9, 6])
def test_compiled_plan_evaluation_equals_the_numpy_reference(degree):
    planner = FlatSlipPlanner(degree=degree)
    rng = np.random.default_rng(5)
    command = GaitCommand(0.6, 0.41)
    for td in _touchdowns(planner, command, rng, 40):
        try:
            sol = planner._solve(td, command)
        except SolverError:
            continue
        T = sol.duration
        # Node times inside, at the ends of and outside [0, T] (clipped), and one at a time.
        t = np.concatenate([[0.0, T, -0.01, T + 0.02], rng.uniform(0.0, T, 40), np.linspace(0.0, T, 51)])
        for a, b in zip(planner._eval(sol.gamma, T, t), planner._eval_reference(sol.gamma, T, t)):
            np.testing.assert_array_equal(a, b)
        for ti in t[:10]:
            for a, b in zip(planner._eval(sol.gamma, T, [ti]), planner._eval_reference(sol.gamma, T, [ti])):
                np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("degree", [9, 6])
def test_evaluate_many_gives_the_bits_of_evaluate_at_each_time(degree):
    """build_problem samples a predicted stance's nodes in one evaluate_many call: each row must
    be what evaluate() gives at that time alone (a many-row BLAS product would not be)."""
    planner = FlatSlipPlanner(degree=degree)
    rng = np.random.default_rng(11)
    command = GaitCommand(0.6, 0.41)
    n_plans = 0
    for td in _touchdowns(planner, command, rng, 30):
        try:
            plan = planner.plan(td, command)
        except SolverError:
            continue
        n_plans += 1
        T = plan.duration
        times = np.concatenate([[-0.01, 0.0, T, T + 0.02], rng.uniform(0.0, T, 17)])
        many = planner.evaluate_many(plan, times)
        for j, t in enumerate(times):
            for a, b in zip(planner.evaluate(plan, float(t)), many):
                np.testing.assert_array_equal(a, b[j])
            for a, b in zip(planner._eval_reference(plan.coefficients, T, [t]), many):
                np.testing.assert_array_equal(a[0], b[j])
    assert n_plans > 10


def test_the_interface_default_evaluate_many_stacks_evaluate():
    """StancePlanner.evaluate_many's default (for planners without their own) is evaluate() at
    each time, stacked into (k, 2) rows."""
    from flatslip.core.interfaces import StancePlanner

    planner = FlatSlipPlanner()
    command = GaitCommand(0.6, 0.41)
    plans = []
    for td in _touchdowns(planner, command, np.random.default_rng(3), 10):
        try:
            plans.append(planner.plan(td, command))
        except SolverError:
            continue
    plan = plans[0]
    times = [-0.01, 0.0, 0.05, plan.duration, plan.duration + 0.01]
    rows = StancePlanner.evaluate_many(planner, plan, times)
    assert len(rows) == 3
    for i, got in enumerate(rows):
        assert got.shape == (len(times), 2)
        np.testing.assert_array_equal(got, np.array([planner.evaluate(plan, t)[i] for t in times]))


def _references_numpy(stack, state, command, segs, seg_of, t_nodes):
    """The per-node MPC references of LocomotionStack.build_problem as they were written with
    numpy 3-vectors (the reference of the float version)."""
    from flatslip.core.control.locomotion import _rotate2

    e, nrm = stack._axes(command)
    yaw0 = float(state.euler[2])
    yaw_now = yaw0 + math.remainder(float(command.heading) - yaw0, 2.0 * math.pi)
    c_now = np.asarray(state.com_pos, float)[:2]
    n = len(t_nodes)
    x_ref = np.zeros((n, 12))
    g = stack.srb.gravity
    for k in range(n):
        s = segs[seg_of[k]]
        t = t_nodes[k]
        if s.foot is not None:
            pos2, vel2, _ = stack.stance_planner.evaluate(s.plan, t - s.t_td)
            p = s.foot_pos + pos2[0] * e + np.array([0.0, 0.0, pos2[1]])
            v = vel2[0] * e + np.array([0.0, 0.0, vel2[1]])
        else:
            tau = t - s.t0
            p = s.start[:3] + s.start[3:] * tau + np.array([0.0, 0.0, -0.5 * g * tau * tau])
            v = s.start[3:] + np.array([0.0, 0.0, -g * tau])
        p = p - np.dot(p, nrm) * nrm + (stack._y_ref + command.lateral_speed * (t - state.t)) * nrm
        v = v - np.dot(v, nrm) * nrm + command.lateral_speed * nrm
        turn = command.yaw_rate * (t - state.t)
        if turn != 0.0:
            p[:2] = c_now + _rotate2(p[:2] - c_now, 0.5 * turn)
            v[:2] = _rotate2(v[:2], turn)
        x_ref[k, 3:6] = p
        x_ref[k, 9:12] = v
        x_ref[k, 2] = yaw_now + turn
        x_ref[k, 8] = command.yaw_rate
    return x_ref


@pytest.mark.parametrize("overrides", [{}, {"yaw_rate": 0.4, "lateral_speed": 0.2}])
def test_mpc_references_on_floats_equal_the_numpy_vectors(overrides):
    from flatslip.core import api
    from flatslip.core.control.locomotion import build_locomotion_stack
    from flatslip.core.numerics.srb import run_reduced_order

    robot = api.load_robot()
    comps = api.build_stack({}, robot, kinds=("stance_planner", "foothold_planner", "mpc"))
    stack = build_locomotion_stack(robot, comps["stance_planner"], comps["foothold_planner"], comps["mpc"])
    build, segments = stack.build_problem, stack._segments
    seen = {"stance": 0, "flight": 0}
    last = {}

    def recording_segments(state, command):
        last["segs"] = segments(state, command)
        return last["segs"]

    def checked_build(state, command):
        problem = build(state, command)
        segs = last["segs"]
        # The node -> segment map and node times as build_problem made them.
        t_end = state.t + stack.config.horizon
        t_nodes, seg_of = [], []
        for i, s in enumerate(segs):
            a, b = s.t0, min(s.t1, t_end)
            if b - a <= 1e-6:
                continue
            k = max(1, int(math.ceil((b - a) / stack.config.mpc_dt - 1e-9)))
            t_nodes.extend(np.linspace(a, b, k + 1)[1:])
            seg_of.extend([i] * k)
        np.testing.assert_array_equal(problem.x_ref, _references_numpy(stack, state, command, segs, seg_of,
                                                                      np.asarray(t_nodes)))
        seen["stance" if segs[0].foot is not None else "flight"] += 1
        return problem

    stack._segments = recording_segments
    stack.build_problem = checked_build
    scenario = api.load_scenario("fixed-speed").with_overrides(duration=1.0, **overrides)
    run_reduced_order(scenario, stack)
    assert seen["stance"] > 5 and seen["flight"] > 5, seen


def test_polynomial_roots_equal_np_roots():
    from flatslip.core.control.locomotion import _polynomial_roots

    rng = np.random.default_rng(8)
    for _ in range(500):
        # The leg-length quartic's coefficients (time_to_leg_length), and random ones.
        g, a0, a1, b0, b1 = 9.81, *rng.uniform(-0.4, 0.4, 2), *rng.uniform(0.0, 0.6, 1), rng.uniform(-1.5, 1.5)
        for coeffs in ([0.25 * g * g, -g * b1, a1 * a1 + b1 * b1 - g * b0, 2.0 * (a0 * a1 + b0 * b1),
                        a0 * a0 + b0 * b0 - 0.16], list(rng.standard_normal(5)), [1.0, 2.0, 0.0]):
            np.testing.assert_array_equal(_polynomial_roots(coeffs), np.roots(coeffs))


def test_a_replaced_reference_is_used_by_the_numpy_path():
    """The kernel integrates the passive reference itself; a planner whose ``reference`` is
    replaced (an instance attribute or a subclass) solves on the numpy path with it."""
    planner = FlatSlipPlanner()
    command = GaitCommand(0.6, 0.41)
    td = _touchdowns(planner, command, np.random.default_rng(1), 1)[0]
    calls = []

    def reference(touchdown, cmd):
        calls.append(touchdown)
        return FlatSlipPlanner.reference(planner, touchdown, cmd)

    expected = planner.value(td, command)
    original = planner.reference
    planner.reference = reference
    assert planner.value(td, command) == expected and len(calls) == 1
    # Put back as an instance attribute (as the planner benchmark does): the compiled path again.
    planner.reference = original
    solve_reference = planner._solve_reference
    planner._solve_reference = lambda *a: pytest.fail("the numpy path ran with the original reference")
    assert planner.value(td, command) == expected
    planner._solve_reference = solve_reference

    class Shifted(FlatSlipPlanner):
        def reference(self, touchdown, cmd):
            calls.append(touchdown)
            return super().reference(touchdown, cmd)

    assert Shifted().value(td, command) == expected and len(calls) == 2


def test_compiled_mpc_update_gives_the_bits_of_the_python_passes(mpc_problems):
    """SRBConvexMPC's update in one compiled call (its passes and daqp's C calls in the kernel)
    against the Python passes through DenseQP: the same forces, states, linearisation points,
    status and QP count, bit for bit; and the same fallback when the QP is infeasible."""
    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC

    fast, ref = SRBConvexMPC(), SRBConvexMPC()
    ref.compiled = False
    for problem in mpc_problems:
        sa, sb = fast.solve(problem), ref.solve(problem)
        np.testing.assert_array_equal(sa.forces, sb.forces)
        np.testing.assert_array_equal(sa.states, sb.states)
        assert (sa.ok, sa.status, fast.last_qp_count) == (sb.ok, sb.status, ref.last_qp_count)
        for a, b in zip(fast.last_linearization, ref.last_linearization):
            np.testing.assert_array_equal(a, b)
    # An infeasible QP (a normal-force floor above the ceiling): the fallback, as the Python path's.
    stance = next(p for p in mpc_problems if np.asarray(p.contact).any())
    fast.fz_min = ref.fz_min = 2.0 * stance.fz_max
    sa, sb = fast.solve(stance), ref.solve(stance)
    assert not sa.ok and (sa.ok, sa.status) == (sb.ok, sb.status)
    np.testing.assert_array_equal(sa.forces, sb.forces)
    np.testing.assert_array_equal(sa.states, sb.states)


def test_compiled_foothold_search_matches_scipy_on_value():
    """FlatSlipPlanner.search_compiled (Brent's steps, V_S and the constrained QP in one compiled
    call) against the reference search, scipy's minimize_scalar on FlatSlipPlanner.value, over
    random flights and commands: the same feasibility, the optimum within 1e-9 rad (the tolerance
    of the search is 1e-4 rad; measured: below 1e-12), V_S within 1e-9 relative (measured: below
    1e-12) and the same number of V_S evaluations (Brent's steps are scipy's, the values differ in
    the last bits only: the QP's row norms are sequential sums, numpy's einsum sums in SIMD lanes)."""
    from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner, Flight

    stance = FlatSlipPlanner()
    compiled, reference = FlatSlipValuePlanner(stance_planner=stance), FlatSlipValuePlanner(stance_planner=stance)
    reference.compiled = False
    rng = np.random.default_rng(7)
    e, n = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    feasible = 0
    for _ in range(60):
        speed = float(rng.uniform(-0.3, 1.5))
        command = GaitCommand(speed, float(rng.uniform(0.41, 0.6)))
        flight = Flight(np.zeros(3), e, n, float(rng.uniform(0.38, 0.6)), speed + float(rng.uniform(-0.5, 0.5)),
                        float(rng.uniform(-1.5, 1.5)), 0.0, 0.0, 0.0, 0.0)
        a1, v1, n1 = compiled.search(flight, command)
        a2, v2, n2 = reference.search(flight, command)
        assert math.isfinite(v1) == math.isfinite(v2)
        assert n1 == n2
        if math.isfinite(v2):
            feasible += 1
            assert abs(a1 - a2) <= 1e-9
            assert abs(v1 - v2) <= 1e-9 * abs(v2)
    assert feasible >= 40
    # Only flat_slip's own reference is compiled: a replaced reference searches through value().
    assert compiled.stance_planner.search_compiled(0.5, 0.6, 0.2, 0.0, 0.3, 1e-4, 0.1, GaitCommand(0.6, 0.41))
    stance.reference = lambda touchdown, command: FlatSlipPlanner.reference(stance, touchdown, command)
    assert stance.search_compiled(0.5, 0.6, 0.2, 0.0, 0.3, 1e-4, 0.1, GaitCommand(0.6, 0.41)) is None

    class Penalised(FlatSlipPlanner):  # a subclass whose V_S the compiled kernel does not know
        def value(self, touchdown, command):
            return super().value(touchdown, command) + 1.0

    assert Penalised().search_compiled(0.5, 0.6, 0.2, 0.0, 0.3, 1e-4, 0.1, GaitCommand(0.6, 0.41)) is None


def test_plan_samples_in_one_call_equal_linspace_eval_force_and_inputs():
    """FlatSlipPlanner.plan's samples, ground force and inputs come from one _eval_kernel call;
    they are the bits of np.linspace, _eval, ground_force and flat_inputs (the code it replaced)."""
    from flatslip.core.numerics.slip import flat_inputs, ground_force

    planner = FlatSlipPlanner()
    rng = np.random.default_rng(11)
    command = GaitCommand(0.6, 0.41)
    count = 0
    for td in _touchdowns(planner, command, rng, 30):
        try:
            plan = planner.plan(td, command)
        except SolverError:
            continue
        count += 1
        t = np.linspace(0.0, plan.duration, planner.n_samples)
        pos, vel, acc = planner._eval(plan.coefficients, plan.duration, t)
        force = ground_force(acc[:, 0], acc[:, 1], planner.params)
        u1, u2 = flat_inputs(pos[:, 0], pos[:, 1], acc[:, 0], acc[:, 1], planner.params, force=force)
        for got, want in ((plan.t, t), (plan.x, pos[:, 0]), (plan.z, pos[:, 1]), (plan.xd, vel[:, 0]),
                          (plan.zd, vel[:, 1]), (plan.xdd, acc[:, 0]), (plan.zdd, acc[:, 1]), (plan.force, force),
                          (plan.u1, u1), (plan.u2, u2)):
            np.testing.assert_array_equal(got, want)
        assert plan.liftoff == SagittalState(float(pos[-1, 0]), float(pos[-1, 1]), float(vel[-1, 0]), float(vel[-1, 1]))
    assert count > 20


def test_copies_of_the_compiled_search_and_mpc_solve_on_their_own_buffers(mpc_problems):
    """The compiled search and MPC update solve on DenseQPs, whose C structures hold their buffers'
    addresses: a deep copy (the conformance kit copies instances) or a pickled copy builds its own,
    so it gives the original's numbers and leaves the original's buffers alone, also after the
    original is gone."""
    import copy
    import gc
    import pickle

    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC

    command = GaitCommand(0.6, 0.41)
    stance = FlatSlipPlanner()
    expected = stance.search_compiled(0.5, 0.6, 0.2, 0.0, 0.3, 1e-4, 0.1, command)
    for copied in (copy.deepcopy(stance), pickle.loads(pickle.dumps(stance))):
        before = stance._search_qp.kernel_buffers()[1].copy()
        assert copied.search_compiled(0.5, 0.6, 0.2, 0.0, 0.3, 1e-4, 0.1, command) == expected
        np.testing.assert_array_equal(stance._search_qp.kernel_buffers()[1], before)
    problem = next(p for p in mpc_problems if np.asarray(p.contact).any())
    mpc = SRBConvexMPC()
    want = mpc.solve(problem)
    copied = copy.deepcopy(mpc)
    del mpc
    gc.collect()
    got = copied.solve(problem)
    np.testing.assert_array_equal(got.forces, want.forces)
    np.testing.assert_array_equal(got.states, want.states)
