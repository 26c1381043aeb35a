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


def test_compiled_mpc_pass_equals_the_numpy_reference(mpc_problems):
    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC

    fast, ref = SRBConvexMPC(), SRBConvexMPC()
    rng = np.random.default_rng(3)
    assert len(mpc_problems) > 20
    for problem in mpc_problems:
        path = np.vstack([problem.x0, problem.x_ref])
        lin = 0.5 * (path[:-1] + path[1:])
        lin[:, 0:3] += 0.05 * rng.standard_normal(lin[:, 0:3].shape)
        lin[:, 3:6] += 0.02 * rng.standard_normal(lin[:, 3:6].shape)
        for a, b in zip(fast._solve_once(problem, lin[:, 0:3], lin[:, 3:6]),
                        ref._solve_once_reference(problem, lin[:, 0:3], lin[:, 3:6])):
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b)
            else:
                assert a == b
        # The whole update (three passes) against one made of reference passes.
        ref._solve_once = ref._solve_once_reference
        sa, sb = fast.solve(problem), ref.solve(problem)
        del ref._solve_once
        np.testing.assert_array_equal(sa.forces, sb.forces)
        np.testing.assert_array_equal(sa.states, sb.states)
        assert (sa.ok, sa.status) == (sb.ok, sb.status)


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
