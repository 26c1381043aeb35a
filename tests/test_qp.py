"""The dense QP layer (flatslip.core.numerics.qp) against an independent solver (scipy's SLSQP)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from flatslip.core.errors import InvalidInputError, SolverError
from flatslip.core.numerics.qp import DenseQP, available_solvers, solve_qp

SOLVERS = available_solvers()


def random_feasible_qp(seed: int, n: int = 8, n_eq: int = 2, n_ineq: int = 6):
    """A strictly convex QP built around a known feasible point x0."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    P = M @ M.T + 0.1 * np.eye(n)
    q = rng.standard_normal(n) * 5
    x0 = rng.standard_normal(n) * 0.3
    A = rng.standard_normal((n_eq, n))
    b = A @ x0
    G = rng.standard_normal((n_ineq, n))
    h = G @ x0 + rng.random(n_ineq) * 0.5
    lb = x0 - rng.random(n) - 0.05
    ub = x0 + rng.random(n) + 0.05
    return P, q, G, h, A, b, lb, ub


def scipy_reference(P, q, G, h, A, b, lb, ub):
    cons = [
        {"type": "eq", "fun": lambda x: A @ x - b, "jac": lambda x: A},
        {"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G},
    ]
    res = minimize(
        lambda x: 0.5 * x @ P @ x + q @ x,
        x0=np.clip(np.zeros(len(q)), lb, ub),
        jac=lambda x: P @ x + q,
        bounds=list(zip(lb, ub)),
        constraints=cons,
        method="SLSQP",
        options={"ftol": 1e-12, "maxiter": 500},
    )
    assert res.success, res.message
    return res.x


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("seed", range(5))
def test_matches_scipy_on_random_qps(solver, seed):
    P, q, G, h, A, b, lb, ub = random_feasible_qp(seed)
    result = solve_qp(P, q, G, h, A, b, lb, ub, solver=solver)
    assert result.ok, result.status
    x_ref = scipy_reference(P, q, G, h, A, b, lb, ub)
    np.testing.assert_allclose(result.x, x_ref, atol=1e-5)
    np.testing.assert_allclose(A @ result.x, b, atol=1e-8)
    assert np.all(G @ result.x <= h + 1e-8)
    assert np.all(result.x >= lb - 1e-8) and np.all(result.x <= ub + 1e-8)
    assert result.objective == pytest.approx(0.5 * result.x @ P @ result.x + q @ result.x, abs=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_two_sided_rows_and_disabled_rows(solver):
    # min ½|x - (3, 3)|² with -1 ≤ x0 + x1 ≤ 1 (one two-sided row) and a second row switched
    # off by an infinite bound.
    qp = DenseQP(2, n_eq=0, n_ineq=2, solver=solver)
    qp.P[:] = np.eye(2)
    qp.q[:] = [-3.0, -3.0]
    qp.G[0] = [1.0, 1.0]
    qp.h[0], qp.h_lower[0] = 1.0, -1.0
    qp.G[1] = [1.0, 0.0]
    qp.h[1] = np.inf
    result = qp.solve()
    assert result.ok, result.status
    np.testing.assert_allclose(result.x, [0.5, 0.5], atol=1e-8)
    # Lower side active when the target flips.
    qp.q[:] = [3.0, 3.0]
    np.testing.assert_allclose(qp.solve().x, [-0.5, -0.5], atol=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_fixed_variable_by_equal_bounds(solver):
    qp = DenseQP(3, solver=solver)
    qp.P[:] = np.eye(3)
    qp.q[:] = [-1.0, -1.0, -1.0]
    qp.lb[:] = [0.0, 0.2, -np.inf]
    qp.ub[:] = [0.0, 0.2, np.inf]
    result = qp.solve()
    assert result.ok, result.status
    np.testing.assert_allclose(result.x, [0.0, 0.2, 1.0], atol=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_reports_failure_without_nan(solver):
    result = solve_qp(np.eye(2), np.zeros(2), G=[[1.0, 1.0]], h=[-1.0], lb=[0.0, 0.0], solver=solver)
    assert not result.ok
    assert result.status != "optimal"
    assert np.all(np.isfinite(result.x))
    with pytest.raises(SolverError, match="failed"):
        solve_qp(np.eye(2), np.zeros(2), G=[[1.0, 1.0]], h=[-1.0], lb=[0.0, 0.0], solver=solver,
                 raise_on_failure=True)


def test_reuse_does_not_mutate_problem_arrays():
    P, q, G, h, A, b, lb, ub = random_feasible_qp(7)
    qp = DenseQP(len(q), len(b), len(h))
    qp.P[:], qp.q[:], qp.G[:], qp.h[:], qp.A[:], qp.b[:], qp.lb[:], qp.ub[:] = P, q, G, h, A, b, lb, ub
    first = qp.solve().x
    for arr, ref in [(qp.P, P), (qp.q, q), (qp.G, G), (qp.h, h), (qp.A, A), (qp.b, b)]:
        np.testing.assert_array_equal(arr, ref)
    np.testing.assert_allclose(qp.solve().x, first, atol=1e-12)


def test_bad_input_names_the_problem():
    with pytest.raises(InvalidInputError, match="available dense solvers"):
        DenseQP(2, solver="no_such_solver")
    with pytest.raises(InvalidInputError, match="square"):
        solve_qp(np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(InvalidInputError, match="q must have shape"):
        solve_qp(np.eye(2), np.zeros(3))


def _through_daqp_solve(qp: DenseQP) -> DenseQP:
    """``qp`` made to solve through ``daqp.solve`` (the direct C call switched off)."""
    qp._direct = False
    return qp


def test_direct_daqp_call_is_in_use_for_the_pinned_release():
    """With the daqp release whose C structures qp.py declares, DenseQP calls daqp_quadprog
    itself (pyproject.toml pins that release, so an install that drifts fails here)."""
    from importlib import metadata

    from flatslip.core.numerics import qp as qpmod

    assert metadata.version("daqp") in qpmod.DAQP_DIRECT_VERSIONS
    assert qpmod._daqp_direct() is not None
    qp = DenseQP(2, 0, 1)
    qp.P[:] = np.eye(2)
    qp.G[:] = [[1.0, 1.0]]
    qp.h[:] = [-1.0]
    assert qp.solve().ok and qp._direct is True  # the first solve goes through daqp.solve
    np.testing.assert_allclose(qp.solve().x, [-0.5, -0.5], atol=1e-12)
    assert qp._direct  # the C call, built at the second solve


@pytest.mark.parametrize("seed", range(12))
def test_direct_daqp_call_gives_daqp_solve_bits(seed):
    """The direct call and daqp.solve return the same bits: solution, objective, iterations,
    exit flag (random feasible and infeasible problems, with bounds, equalities, two-sided rows,
    fixed variables and a non-default setting)."""
    P, q, G, h, A, b, lb, ub = random_feasible_qp(seed, n=6 + seed % 5, n_eq=seed % 3, n_ineq=3 + seed % 4)
    rng = np.random.default_rng(100 + seed)
    settings = {"primal_tol": 1e-7} if seed % 4 == 3 else {}
    qps = [DenseQP(len(q), A.shape[0], G.shape[0], **settings) for _ in range(2)]
    for qp in qps:
        qp.P[:], qp.q[:], qp.G[:], qp.h[:], qp.A[:], qp.b[:], qp.lb[:], qp.ub[:] = P, q, G, h, A, b, lb, ub
        qp.h_lower[:] = np.where(rng.random(len(h)) < 0.5, h - 1.0, -np.inf) if seed % 2 else -np.inf
        if seed % 3 == 0:
            qp.lb[0] = qp.ub[0] = 0.5 * (lb[0] + ub[0])
        if seed == 11:
            qp.h[:] = -1e3  # G x <= -1000 with the bounds: infeasible
        rng = np.random.default_rng(100 + seed)
    qps[0].solve()  # the first solve goes through daqp.solve; the second calls daqp_quadprog
    direct, reference = qps[0].solve(), _through_daqp_solve(qps[1]).solve()
    assert bool(qps[0]._direct) and qps[1]._direct is False
    assert direct.ok == reference.ok and direct.status == reference.status
    assert direct.exitflag == reference.exitflag and direct.iterations == reference.iterations
    assert np.array_equal(direct.x, reference.x)
    assert direct.objective == reference.objective or (np.isnan(direct.objective) and np.isnan(reference.objective))
    if seed == 11:
        assert not direct.ok


def test_direct_daqp_call_returns_a_fresh_solution_and_survives_copies():
    """Each result owns its x (the C solution buffer is refilled by the next solve), and a deep
    copy of a DenseQP builds its own C structures (the original's point at the original's buffers)."""
    import copy

    qp = DenseQP(2, 0, 0)
    qp.P[:] = np.eye(2)
    qp.q[:] = [1.0, 2.0]
    first = qp.solve()
    qp.q[:] = [3.0, 4.0]
    second = qp.solve()
    np.testing.assert_array_equal(first.x, [-1.0, -2.0])
    np.testing.assert_array_equal(second.x, [-3.0, -4.0])
    qp.solve()
    twin = copy.deepcopy(qp)
    assert qp._direct and twin._direct is None
    twin.q[:] = [5.0, 6.0]
    for _ in range(2):  # through daqp.solve, then the twin's own C call
        np.testing.assert_array_equal(twin.solve().x, [-5.0, -6.0])
    np.testing.assert_array_equal(qp.solve().x, [-3.0, -4.0])


def test_settings_daqp_solve_takes_but_the_c_structure_does_not_go_through_daqp_solve():
    """A setting outside DAQPSettings (a warm start) or of another type takes daqp.solve's path."""
    qp = DenseQP(2, 0, 0, primal_start=np.zeros(2))
    qp.P[:] = np.eye(2)
    qp.q[:] = [1.0, 2.0]
    assert qp.solve().ok and qp.solve().ok and qp._direct is False
    qp = DenseQP(2, 0, 0, iter_limit=100.0)
    qp.P[:] = np.eye(2)
    assert qp.solve().ok and qp.solve().ok and qp._direct is False
