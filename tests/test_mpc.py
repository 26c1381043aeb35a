"""Tests of the SRB model (flatslip.core.numerics.srb) and the convex MPC plugin ``srb_convex``.

Every reference here is built independently of the code under test: finite differences of the
nonlinear dynamics, scipy's matrix exponential, scipy's solve_ivp, and an explicit step-by-step
roll-out of (7) assembled in this file from first principles.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from flatslip.core.errors import InvalidInputError
from flatslip.core.numerics.srb import (
    TABLE_I_INERTIA,
    SRBParams,
    SRBSimulator,
    discretize,
    linearize,
    srb_dynamics,
)
from flatslip.core.registry import Registry
from flatslip.core.types import MPCProblem
from flatslip.plugins.mpc import srb_convex
from flatslip.plugins.mpc.srb_convex import SRBConvexMPC

PARAMS = SRBParams()
MASS = PARAMS.mass


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _fd_jacobian(f, x0, eps=1e-6):
    cols = []
    for i in range(x0.size):
        d = np.zeros_like(x0)
        d[i] = eps
        cols.append((f(x0 + d) - f(x0 - d)) / (2 * eps))
    return np.stack(cols, axis=1)


def _running_problem(n=16, dt=0.025, lateral=0.0, vy=0.0, t0=0.0):
    """A stance (left), flight, stance (right) horizon at 0.6 m/s."""
    x0 = np.zeros(12)
    x0[3:6] = [0.0, lateral, 0.36]
    x0[9:12] = [0.6, vy, -0.3]
    x_ref = np.tile(x0, (n, 1))
    t = dt * np.arange(1, n + 1)
    x_ref[:, 3] = 0.6 * t
    x_ref[:, 4] = 0.0
    x_ref[:, 5] = 0.36 + 0.02 * np.sin(2 * np.pi * t / 0.3)
    x_ref[:, 10] = 0.0
    x_ref[:, 11] = 0.0
    contact = np.zeros((n, 2), bool)
    contact[:7, 0] = True
    contact[11:, 1] = True
    feet = np.zeros((n, 2, 3))
    feet[:, 0] = [0.02, 0.03, 0.0]
    feet[:, 1] = [0.33, -0.03, 0.0]
    return MPCProblem(x0=x0, x_ref=x_ref, dt=np.full(n, dt), contact=contact, foot_pos=feet,
                      mass=MASS, inertia=TABLE_I_INERTIA, t0=t0)


# -- SRB model ---------------------------------------------------------------------------------
def test_linearization_matches_finite_differences_at_zero_rate_and_force():
    rng = np.random.default_rng(0)
    for _ in range(5):
        euler = rng.uniform([-0.3, -0.3, -np.pi], [0.3, 0.3, np.pi])
        p = rng.normal(size=3) * 0.2 + [0, 0, 0.4]
        feet = rng.normal(size=(2, 3)) * 0.2
        x = np.concatenate([euler, p, np.zeros(3), rng.normal(size=3)])
        u = np.zeros(6)
        A, B, g = linearize(euler[None], p[None], feet[None], PARAMS)
        A_fd = _fd_jacobian(lambda xx, u=u, feet=feet: srb_dynamics(xx, u, feet, PARAMS), x)
        B_fd = _fd_jacobian(lambda uu, x=x, feet=feet: srb_dynamics(x, uu, feet, PARAMS), u)
        np.testing.assert_allclose(A[0], A_fd, atol=1e-7)
        np.testing.assert_allclose(B[0], B_fd, atol=1e-7)
        np.testing.assert_allclose(A[0] @ x + g, srb_dynamics(x, u, feet, PARAMS), atol=1e-12)


def test_input_matrix_is_exact_at_any_force_and_rate():
    """Di Carlo's B depends on the lever arms and orientation only: ∂f/∂u is exact for any
    ω and u at the linearisation point; only A drops the gyroscopic and lever-arm terms."""
    rng = np.random.default_rng(1)
    euler = np.array([0.1, -0.05, 0.7])
    p = np.array([0.1, -0.02, 0.38])
    feet = np.array([[0.0, 0.05, 0.0], [0.3, -0.05, 0.0]])
    x = np.concatenate([euler, p, rng.normal(size=3), [0.6, 0.0, -0.2]])
    u = np.array([10.0, 3.0, 120.0, -5.0, 2.0, 60.0])
    _, B, _ = linearize(euler[None], p[None], feet[None], PARAMS)
    B_fd = _fd_jacobian(lambda uu: srb_dynamics(x, uu, feet, PARAMS), u)
    np.testing.assert_allclose(B[0], B_fd, atol=1e-7)


def test_discretization_is_exact_zero_order_hold():
    rng = np.random.default_rng(2)
    euler = rng.uniform(-0.3, 0.3, size=(4, 3))
    p = rng.normal(size=(4, 3))
    feet = rng.normal(size=(4, 2, 3))
    dt = np.array([0.01, 0.025, 0.04, 0.1])
    A_c, B_c, g_c = linearize(euler, p, feet, PARAMS)
    A_d, B_d, g_d = discretize(A_c, B_c, g_c, dt)
    for k in range(4):
        M = np.zeros((19, 19))
        M[:12, :12] = A_c[k]
        M[:12, 12:18] = B_c[k]
        M[:12, 18] = g_c
        E = expm(M * dt[k])
        np.testing.assert_allclose(A_d[k], E[:12, :12], atol=1e-12)
        np.testing.assert_allclose(B_d[k], E[:12, 12:18], atol=1e-12)
        np.testing.assert_allclose(g_d[k], E[:12, 18], atol=1e-12)


def test_euler_dynamics_agree_with_rotation_matrix_simulator():
    """The Euler-angle ODE (6) integrated by solve_ivp and the simulator's rotation-matrix
    integration give the same motion under constant foot forces."""
    feet = np.array([[0.05, 0.06, 0.0], [0.1, -0.04, 0.0]])
    F = np.array([[5.0, -3.0, 40.0], [-2.0, 4.0, 45.0]])
    x0 = np.concatenate([[0.05, -0.1, 0.3], [0.0, 0.0, 0.37], [0.5, -0.3, 0.8], [0.5, 0.1, 0.0]])
    T = 0.2
    sol = solve_ivp(lambda t, x: srb_dynamics(x, F, feet, PARAMS), (0, T), x0, rtol=1e-10, atol=1e-12)
    sim = SRBSimulator(PARAMS, mu=10.0, dt=1e-5)
    sim.reset(x0[3:6], x0[9:12], euler=x0[0:3], omega=x0[6:9], feet=feet, contact=(True, True))
    sim.step((True, True), F, feet, T)
    x_sim = sim.state.x
    np.testing.assert_allclose(x_sim[3:6], sol.y[3:6, -1], atol=1e-5)
    np.testing.assert_allclose(x_sim[9:12], sol.y[9:12, -1], atol=1e-4)
    np.testing.assert_allclose(x_sim[6:9], sol.y[6:9, -1], atol=1e-3)
    R_ivp = Rotation.from_euler("ZYX", sol.y[2::-1, -1]).as_matrix()
    np.testing.assert_allclose(sim.state.R, R_ivp, atol=1e-4)


def test_simulator_contact_geometry_and_friction():
    sim = SRBSimulator(PARAMS, mu=0.6, dt=1e-3)
    sim.reset([0, 0, 0.38], [0.6, 0, 0], feet=np.array([[0, 0.05, 0.0], [0, -0.05, 0.1]]), contact=(True, False))
    # A pulling force is not transmitted and a tangential force is capped at μ f_z.
    sim.step((True, False), np.array([[100.0, 0, 50.0], [0, 0, 0]]), np.array([[0, 0.05, 0], [0, -0.05, 0.1]]), 0.001)
    np.testing.assert_allclose(sim.state.forces[0], [30.0, 0, 50.0])
    sim.step((True, False), np.array([[0, 0, -50.0], [0, 0, 100.0]]), np.array([[0, 0.05, 0], [0, -0.05, 0.1]]), 0.001)
    np.testing.assert_allclose(sim.state.forces, 0.0)
    # The swing foot lands when its target reaches the ground, and stays.
    sim.step((True, False), np.zeros((2, 3)), np.array([[0, 0.05, 0], [0.2, -0.05, -0.01]]), 0.001)
    assert sim.state.contact[1] and sim.state.feet[1, 2] == 0.0
    # A released foot with a target above ground lifts.
    sim.step((False, False), np.zeros((2, 3)), np.array([[0, 0.05, 0.03], [0.2, -0.05, 0.0]]), 0.001)
    assert not sim.state.contact[0] and sim.state.contact[1]
    with pytest.raises(InvalidInputError, match="pos"):
        sim.reset([0, 0], [0, 0, 0])


# -- the MPC -----------------------------------------------------------------------------------
def _rollout_residual(problem, solution, lin_euler, lin_pos):
    """max |x_{k+1} − (A_k x_k + B_k u_k + g_k)| with (7) assembled here from first principles."""
    I_inv_body = np.linalg.inv(problem.inertia)
    worst = 0.0
    for k in range(len(problem.dt)):
        roll, pitch, yaw = lin_euler[k]
        R = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
        # ω = E Θ̇ with E's columns the world axes of the roll, pitch and yaw rotations.
        E = np.column_stack([Rotation.from_euler("ZY", [yaw, pitch]).apply([1, 0, 0]),
                             Rotation.from_euler("Z", yaw).apply([0, 1, 0]), [0, 0, 1]])
        Ac = np.zeros((12, 12))
        Ac[0:3, 6:9] = np.linalg.inv(E)
        Ac[3:6, 9:12] = np.eye(3)
        Bc = np.zeros((12, 6))
        Iw_inv = R @ I_inv_body @ R.T
        for i in range(2):
            Bc[6:9, 3 * i:3 * i + 3] = Iw_inv @ _skew(problem.foot_pos[k, i] - lin_pos[k])
            Bc[9:12, 3 * i:3 * i + 3] = np.eye(3) / problem.mass
        M = np.zeros((19, 19))
        M[:12, :12] = Ac
        M[:12, 12:18] = Bc
        M[11, 18] = -9.81
        Ed = expm(M * problem.dt[k])
        pred = Ed[:12, :12] @ solution.states[k] + Ed[:12, 12:18] @ solution.forces[k].reshape(6) + Ed[:12, 18]
        worst = max(worst, float(np.max(np.abs(pred - solution.states[k + 1]))))
    return worst


@pytest.mark.parametrize("relinearize", [0, 1, 2])
def test_predicted_trajectory_satisfies_the_discrete_model(relinearize):
    problem = _running_problem(lateral=0.03, vy=-0.1)
    mpc = SRBConvexMPC(relinearize=relinearize)
    sol = mpc.solve(problem)
    assert sol.ok, sol.status
    assert sol.states.shape == (17, 12) and sol.forces.shape == (16, 2, 3)
    lin_euler, lin_pos = mpc.last_linearization
    if relinearize == 0:
        path = np.vstack([problem.x0, problem.x_ref])
        np.testing.assert_allclose(lin_pos, 0.5 * (path[:-1, 3:6] + path[1:, 3:6]))
    else:
        # Lever arms come from the predicted path, not from the constant lateral reference.
        assert np.max(np.abs(lin_pos[:, 1] - 0.0)) > 1e-3
    assert _rollout_residual(problem, sol, lin_euler, lin_pos) < 1e-8
    np.testing.assert_allclose(sol.states[0], problem.x0)


def test_forces_respect_friction_pyramid_bounds_and_swing_zero():
    problem = _running_problem()
    mpc = SRBConvexMPC(fz_min=5.0)
    sol = mpc.solve(problem)
    assert sol.ok
    F = sol.forces
    stance = problem.contact
    tol = 1e-6 * MASS * 9.81
    assert np.all(F[~stance] == 0.0)  # (8d), exactly
    fz = F[stance][:, 2]
    assert np.all(fz >= 5.0 - tol) and np.all(fz <= problem.fz_max + tol)
    assert np.all(np.abs(F[stance][:, 0]) <= problem.mu * fz + tol)
    assert np.all(np.abs(F[stance][:, 1]) <= problem.mu * fz + tol)
    # The pyramid is active somewhere on this horizon (otherwise the test proves nothing).
    assert np.any(np.abs(F[stance][:, :2]) > 0.5 * problem.mu * fz[:, None]) or np.any(fz < 5.0 + 1e-3)
    # Each stance supports about the body weight over the stride (impulse balance).
    impulse = (F[..., 2].sum(axis=1) * problem.dt).sum()
    flight_time = problem.dt[~stance.any(axis=1)].sum()
    assert impulse > 0.5 * MASS * 9.81 * (problem.dt.sum() - flight_time)


def test_force_weights_read_in_kilonewtons():
    """R as printed, read in N⁻², makes the force cost swamp the state cost: the predicted
    CoM sinks far below a constant-height reference. Read in kN⁻² it tracks."""
    n = 10
    x0 = np.zeros(12)
    x0[5] = 0.36
    x_ref = np.tile(x0, (n, 1))
    problem = MPCProblem(x0=x0, x_ref=x_ref, dt=np.full(n, 0.02), contact=np.ones((n, 2), bool),
                         foot_pos=np.tile([[0.0, 0.08, 0.0], [0.0, -0.08, 0.0]], (n, 1, 1)),
                         mass=MASS, inertia=TABLE_I_INERTIA)
    drop_kn = 0.36 - SRBConvexMPC().solve(problem).states[-1, 5]
    drop_si = 0.36 - SRBConvexMPC(force_unit=1.0).solve(problem).states[-1, 5]
    assert abs(drop_kn) < 0.005
    assert drop_si > 0.05


def test_solver_failure_returns_previous_solution_shifted():
    mpc = SRBConvexMPC()
    first = mpc.solve(_running_problem(t0=0.0))
    assert first.ok
    mpc.fz_min = 1e4  # above fz_max: the QP becomes infeasible
    shifted = _running_problem(t0=0.05)
    sol = mpc.solve(shifted)
    assert not sol.ok and "previous solution shifted" in sol.status
    assert np.all(np.isfinite(sol.forces)) and np.all(np.isfinite(sol.states))
    # Step 0 of the new grid is at t = 0.05..0.075: step 2 of the old grid (0.05..0.075).
    np.testing.assert_allclose(sol.forces[0], first.forces[2])
    assert np.all(sol.forces[~shifted.contact] == 0.0)


def test_solver_failure_before_any_solution_supports_body_weight():
    mpc = SRBConvexMPC(fz_min=1e4)
    problem = _running_problem()
    sol = mpc.solve(problem)
    assert not sol.ok
    np.testing.assert_allclose(sol.forces[problem.contact][:, 2], MASS * 9.81)


def test_qpsolvers_backend_gives_the_same_forces():
    problem = _running_problem()
    a = SRBConvexMPC(solver="daqp").solve(problem)
    b = SRBConvexMPC(solver="quadprog").solve(problem)
    assert a.ok and b.ok
    np.testing.assert_allclose(a.forces, b.forces, atol=1e-3 * MASS * 9.81)


def test_flight_only_horizon_is_ballistic():
    problem = _running_problem()
    flight = MPCProblem(**{**problem.__dict__, "contact": np.zeros((16, 2), bool)})
    sol = SRBConvexMPC().solve(flight)
    assert sol.ok and np.all(sol.forces == 0.0)
    t = np.concatenate([[0.0], np.cumsum(flight.dt)])
    np.testing.assert_allclose(sol.states[:, 5], 0.36 - 0.3 * t - 0.5 * 9.81 * t**2, atol=1e-12)


def test_bad_input_is_reported_clearly():
    problem = _running_problem()
    with pytest.raises(InvalidInputError, match="contact must have shape"):
        SRBConvexMPC().solve(MPCProblem(**{**problem.__dict__, "contact": np.ones((3, 2), bool)}))
    with pytest.raises(InvalidInputError, match="dt"):
        SRBConvexMPC().solve(MPCProblem(**{**problem.__dict__, "dt": -problem.dt}))
    with pytest.raises(InvalidInputError, match="unknown QP solver"):
        SRBConvexMPC(solver="nope")


def test_registered_as_mpc_plugin():
    registry = Registry(autoload=False)
    registry.register_plugin(srb_convex, name="srb_convex")
    assert "srb_convex" in registry.names("mpc")
    mpc = registry.create("mpc", "srb_convex", None, relinearize=0)
    assert isinstance(mpc, SRBConvexMPC) and mpc.relinearize == 0


def test_entry_point_lists_srb_convex():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # other layers' plugins may not be written yet
        registry = Registry(autoload=True)
    assert "srb_convex" in registry.names("mpc")
