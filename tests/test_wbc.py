"""Whole-body controllers ``tsc_qp`` and ``placo_dynamics``.

Independent checks: pinocchio's RNEA and frame Jacobians (computed here, not through
flatslip.core.numerics.robot_dynamics), finite differences along the motion, and the simulators
themselves (every registered backend).
"""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pinocchio as pin
import pytest

from flatslip.core.conventions import pinocchio_acc_to_world, quat_to_matrix, state_to_pinocchio
from flatslip.core.errors import InvalidInputError
from flatslip.core.numerics.robot_dynamics import RobotDynamics
from flatslip.core.registry import Registry
from flatslip.core.types import RobotState, WBCCommand
from flatslip.models import load_robot
from flatslip.plugins.wbc.placo_dynamics import PlacoDynamicsWBC
from flatslip.plugins.wbc.tsc_qp import TaskSpaceQP, WBCSettings

ROBOT = load_robot()
PLUGINS = {"tsc_qp": TaskSpaceQP, "placo_dynamics": PlacoDynamicsWBC}
BACKENDS = ["mujoco", "pybullet"]
STANCES = [(True, True), (True, False), (False, True), (False, False)]
G = 9.81


@pytest.fixture(scope="module")
def registry():
    return Registry(autoload=False)


@pytest.fixture(scope="module")
def controllers():
    return {name: cls(ROBOT) for name, cls in PLUGINS.items()}


def make_backend(name: str, dt: float = 1e-3):
    reg = Registry(autoload=False)
    reg.register_plugin(f"flatslip.backends.{name}_backend")
    return reg.create("backend", name, ROBOT, dt=dt)


# -- an independent pinocchio model -----------------------------------------------------------
class Reference:
    """pinocchio terms computed directly (not through RobotDynamics)."""

    def __init__(self):
        self.model = pin.buildModelFromUrdf(str(ROBOT.urdf_path), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        self.feet = [self.model.getFrameId(f) for f in ROBOT.foot_links]
        self.d = np.array([0.0, 0.0, -ROBOT.foot_radius])

    def contact_jacobian(self, q, i):
        """Jacobian of the foot's material point at the sphere's lowest point, via a frame."""
        m, d = self.model, self.data
        pin.framesForwardKinematics(m, d, q)
        foot = m.frames[self.feet[i]]
        R_foot = d.oMf[self.feet[i]].rotation
        offset = pin.SE3(np.eye(3), R_foot.T @ self.d)
        pin.computeJointJacobians(m, d, q)
        J = pin.getFrameJacobian(m, d, foot.parentJoint, foot.placement * offset, pin.LOCAL_WORLD_ALIGNED)
        return J[:3]

    def point(self, q, i):
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.feet[i]].translation + self.d

    def com(self, q):
        return pin.centerOfMass(self.model, self.data, q).copy()


REF = Reference()


def state_near_nominal(rng, height=None, speed=1.0, spread=0.25) -> RobotState:
    q = ROBOT.nominal_q + rng.uniform(-spread, spread, 6) * np.array([0.6, 1, 1, 0.6, 1, 1])
    quat = np.array([1.0, 0.0, 0.0, 0.0]) + 0.1 * rng.standard_normal(4)
    return RobotState.make(
        base_pos=[0.1 * rng.standard_normal(), 0.1 * rng.standard_normal(),
                  ROBOT.nominal_base_height if height is None else height],
        base_quat=quat,
        base_lin_vel=speed * 0.5 * rng.standard_normal(3),
        base_ang_vel=speed * 0.5 * rng.standard_normal(3),
        q=q,
        qd=speed * 2.0 * rng.standard_normal(6),
    )


def command_for(state: RobotState, stance, rng=None, perturb=0.0) -> WBCCommand:
    """Task references around the current state (optionally perturbed), MPC forces sharing weight."""
    q, _ = state_to_pinocchio(state)
    com = REF.com(q)
    feet = np.array([REF.point(q, i) for i in range(2)])
    rng = rng or np.random.default_rng(0)
    n = max(sum(stance), 1)
    forces = np.array([[0.0, 0.0, ROBOT.total_mass * G / n if s else 0.0] for s in stance])
    return WBCCommand(
        stance=np.array(stance),
        com_pos=com + perturb * 0.02 * rng.standard_normal(3),
        com_vel=perturb * 0.1 * rng.standard_normal(3),
        com_acc=perturb * rng.standard_normal(3),
        base_quat=state.base_quat,
        base_ang_vel=np.zeros(3),
        base_ang_acc=np.zeros(3),
        foot_pos=feet + perturb * 0.02 * rng.standard_normal((2, 3)),
        foot_vel=np.zeros((2, 3)),
        foot_acc=np.zeros((2, 3)),
        forces=forces,
    )


def pinocchio_acc(state: RobotState, out) -> np.ndarray:
    from flatslip.core.conventions import world_acc_to_pinocchio

    return world_acc_to_pinocchio(state, out.base_lin_acc, out.base_ang_acc, out.qdd)


# -- registration and conventions -------------------------------------------------------------
def test_plugins_listed_as_wbc():
    exe = shutil.which("flatslip")
    assert exe, "the flatslip console script is not installed"
    out = subprocess.run([exe, "plugins", "--json"], capture_output=True, text=True, check=True, timeout=120)
    listed = {(c["kind"], c["name"]) for c in json.loads(out.stdout)}
    assert ("wbc", "tsc_qp") in listed and ("wbc", "placo_dynamics") in listed


@pytest.mark.parametrize("name", PLUGINS)
def test_factory_through_registry(name):
    reg = Registry(autoload=False)
    reg.register_plugin(f"flatslip.plugins.wbc.{name}")
    wbc = reg.create("wbc", name, ROBOT, com_kp=50.0)
    assert isinstance(wbc, PLUGINS[name]) and wbc.settings.com_kp == 50.0


def test_acceleration_conversion_matches_conventions_and_finite_differences():
    rng = np.random.default_rng(3)
    dyn = RobotDynamics(ROBOT)
    for _ in range(5):
        state = state_near_nominal(rng, speed=2.0)
        dyn.update(state)
        a = rng.standard_normal(12) * 5
        mine = dyn.acc_to_world(a)
        conv = pinocchio_acc_to_world(state, a)
        for x, y in zip(mine, conv):
            np.testing.assert_allclose(x, y, atol=1e-12)
        # Finite differences: integrate pinocchio's (q, v) with acceleration a and differentiate
        # flatslip's world-frame velocities.
        q, v = state_to_pinocchio(state)
        h = 1e-6
        v1 = v + h * a
        q1 = pin.integrate(REF.model, q, 0.5 * h * (v + v1))
        from flatslip.core.conventions import state_from_pinocchio

        s1 = state_from_pinocchio(q1, v1)
        np.testing.assert_allclose((s1.base_lin_vel - state.base_lin_vel) / h, conv[0], atol=1e-4)
        np.testing.assert_allclose((s1.base_ang_vel - state.base_ang_vel) / h, conv[1], atol=1e-4)
        np.testing.assert_allclose(dyn.to_pinocchio(state)[0], q, atol=1e-15)


def test_robot_dynamics_terms_against_finite_differences():
    """Jacobians and drifts: d/dt of points along q(t) = q ⊕ v t (pinocchio's a = 0)."""
    rng = np.random.default_rng(4)
    dyn = RobotDynamics(ROBOT)
    for _ in range(3):
        state = state_near_nominal(rng, speed=2.0)
        dyn.update(state)
        q, v = state_to_pinocchio(state)
        h = 1e-5

        def at(t, q=q, v=v):
            return pin.integrate(REF.model, q, v * t)

        for i in range(2):
            c = [REF.point(at(t), i) for t in (-h, 0.0, h)]
            np.testing.assert_allclose((c[2] - c[0]) / (2 * h), dyn.J_foot[i] @ v, atol=1e-6)
            np.testing.assert_allclose((c[2] - 2 * c[1] + c[0]) / h**2, dyn.foot_drift[i], atol=2e-3)
            np.testing.assert_allclose(dyn.contact_point[i], c[1], atol=1e-12)
            np.testing.assert_allclose(dyn.J_contact[i], REF.contact_jacobian(q, i), atol=1e-12)
            # Rolling: d/dt (J_p(q(t)) v) with the contact re-found at the lowest point.
            jv = [REF.contact_jacobian(at(t), i) @ v for t in (-h, h)]
            np.testing.assert_allclose((jv[1] - jv[0]) / (2 * h), dyn.contact_drift[i], atol=1e-5)
        com = [REF.com(at(t)) for t in (-h, 0.0, h)]
        np.testing.assert_allclose((com[2] - com[0]) / (2 * h), dyn.J_com @ v, atol=1e-7)
        np.testing.assert_allclose((com[2] - 2 * com[1] + com[0]) / h**2, dyn.com_drift, atol=2e-3)
        M = pin.crba(REF.model, REF.data, q)
        np.testing.assert_allclose(dyn.M, np.triu(M) + np.triu(M, 1).T, atol=1e-12)
        np.testing.assert_allclose(dyn.M, dyn.M.T, atol=0)
        # The symmetrising path (for pinocchio builds whose crba fills only the upper triangle).
        forced = RobotDynamics(ROBOT)
        forced._crba_symmetric = False
        forced.data.M[:] = 0.0
        forced.update(state)
        np.testing.assert_allclose(forced.M, dyn.M, atol=1e-12)


@pytest.mark.parametrize("backend_name", BACKENDS)
def test_com_and_feet_match_the_simulator(backend_name):
    """What the closed loop reads from RobotDynamics agrees with the simulator's own values."""
    backend = make_backend(backend_name)
    dyn = RobotDynamics(ROBOT)
    rng = np.random.default_rng(8)
    try:
        for _ in range(3):
            state = state_near_nominal(rng, height=1.0)
            backend.reset(state)
            com, com_vel = dyn.com_state(state)
            sim_com, sim_vel = backend.com()
            np.testing.assert_allclose(com, sim_com, atol=1e-9)
            np.testing.assert_allclose(com_vel, sim_vel, atol=1e-9)
            centres, points = dyn.foot_points(state)
            np.testing.assert_allclose(centres, backend.foot_positions(), atol=1e-9)
            np.testing.assert_allclose(points[:, 2], centres[:, 2] - ROBOT.foot_radius, atol=1e-15)
    finally:
        backend.close()


# -- QP solution properties ---------------------------------------------------------------------
@pytest.mark.parametrize("name", PLUGINS)
def test_solution_satisfies_constraints_at_random_states(name, controllers):
    wbc = controllers[name]
    rng = np.random.default_rng(11)
    mu, tau_max = wbc.settings.mu, ROBOT.torque_limits
    checked = 0
    for k in range(24):
        stance = STANCES[k % 4]
        state = state_near_nominal(rng)
        out = wbc.compute(state, command_for(state, stance, rng, perturb=1.0))
        assert out.ok, out.status
        for arr in (out.tau, out.base_lin_acc, out.base_ang_acc, out.qdd, out.forces):
            assert np.all(np.isfinite(arr))
        q, v = state_to_pinocchio(state)
        a = pinocchio_acc(state, out)
        # Dynamics (15): M a + C + g = Sᵀ τ + Σ J_pᵀ F, with RNEA and frame Jacobians.
        generalized = pin.rnea(REF.model, REF.data, q, v, a).copy()
        applied = np.concatenate([np.zeros(6), out.tau])
        for i in range(2):
            applied += REF.contact_jacobian(q, i).T @ out.forces[i]
        assert np.max(np.abs(generalized - applied)) < 1e-6
        assert np.all(np.abs(out.tau) <= tau_max + 1e-9)
        for i in range(2):
            f = out.forces[i]
            if not stance[i]:
                np.testing.assert_array_equal(f, 0.0)
                continue
            assert f[2] >= -1e-9
            assert abs(f[0]) <= mu * f[2] + 1e-7 and abs(f[1]) <= mu * f[2] + 1e-7
            if name == "tsc_qp":
                assert f[2] <= wbc.settings.fz_max + 1e-7
            # Stance foot (16): the rolling contact point does not accelerate; finite difference
            # of its velocity J_p(q) v along the commanded motion.
            h = 1e-6
            v1 = v + h * a
            q1 = pin.integrate(REF.model, q, h * v)
            acc = (REF.contact_jacobian(q1, i) @ v1 - REF.contact_jacobian(q, i) @ v) / h
            assert np.max(np.abs(acc)) < 1e-3, acc
        checked += 1
    assert checked == 24


def realised(state, out):
    """Task accelerations the output's q̈ produces, from finite differences along the motion."""
    q, v = state_to_pinocchio(state)
    a = pinocchio_acc(state, out)
    h = 1e-6

    def path(t):
        return pin.integrate(REF.model, q, v * t + 0.5 * a * t * t)

    com = [REF.com(path(t)) for t in (-h, 0.0, h)]
    feet = [[REF.point(path(t), i) for t in (-h, 0.0, h)] for i in range(2)]
    com_acc = (com[2] - 2 * com[1] + com[0]) / h**2
    foot_acc = np.array([(f[2] - 2 * f[1] + f[0]) / h**2 for f in feet])
    return com_acc, out.base_ang_acc, foot_acc


def commanded(state, cmd, s: WBCSettings):
    """The stabilising PD laws of eqs. (13)-(14), written out independently."""
    q, v = state_to_pinocchio(state)
    h = 1e-7
    com_vel = (REF.com(pin.integrate(REF.model, q, v * h)) - REF.com(pin.integrate(REF.model, q, -v * h))) / (2 * h)
    com = REF.com(q)
    R, R_ref = quat_to_matrix(state.base_quat), quat_to_matrix(cmd.base_quat)
    com_cmd = cmd.com_acc + s.com_kp * (cmd.com_pos - com) + s.com_kd * (cmd.com_vel - com_vel)
    ang_cmd = (cmd.base_ang_acc + s.orientation_kp * pin.log3(R_ref @ R.T)
               + s.orientation_kd * (cmd.base_ang_vel - state.base_ang_vel))
    foot_cmd = []
    for i in range(2):
        p = REF.point(q, i)
        pv = (REF.point(pin.integrate(REF.model, q, v * h), i) - REF.point(pin.integrate(REF.model, q, -v * h), i)) / (2 * h)
        foot_cmd.append(cmd.foot_acc[i] + s.swing_kp * (cmd.foot_pos[i] - p) + s.swing_kd * (cmd.foot_vel[i] - pv))
    return com_cmd, ang_cmd, np.array(foot_cmd)


def feasible_double_stance_command(state: RobotState, rng) -> WBCCommand:
    """References whose task accelerations are exactly reachable in double stance.

    Two point feet cannot produce a moment about the line through them, so arbitrary CoM and
    orientation accelerations are not all reachable. Sample a motion (a*, F*) that satisfies
    the stance constraints and the floating-base dynamics (least squares around a small random
    acceleration and the static forces), and command its task accelerations as feed-forward
    with zero PD error.
    """
    q, v = state_to_pinocchio(state)
    h = 1e-6
    Jc = np.vstack([REF.contact_jacobian(q, i) for i in range(2)])
    drift = np.concatenate([
        (REF.contact_jacobian(pin.integrate(REF.model, q, v * h), i) @ v
         - REF.contact_jacobian(pin.integrate(REF.model, q, -v * h), i) @ v) / (2 * h) for i in range(2)])
    M = pin.crba(REF.model, REF.data, q)
    M = np.triu(M) + np.triu(M, 1).T
    nle = pin.rnea(REF.model, REF.data, q, v, np.zeros(12))
    E = np.block([[Jc, np.zeros((6, 6))], [M[:6], -Jc[:, :6].T]])
    r = np.concatenate([-drift, -nle[:6]])
    x0 = np.concatenate([rng.standard_normal(12), [0, 0, ROBOT.total_mass * G / 2] * 2])
    x = x0 + np.linalg.lstsq(E, r - E @ x0, rcond=None)[0]
    np.testing.assert_allclose(E @ x, r, atol=1e-8)
    a, F = x[:12], x[12:].reshape(2, 3)
    assert np.all(F[:, 2] > 0) and np.all(np.abs(F[:, :2]) < 0.5 * 0.6 * F[:, 2:3]), F
    # Task accelerations of (a*) by finite differences along the motion.
    def path(t):
        return pin.integrate(REF.model, q, v * t + 0.5 * a * t * t)

    com = [REF.com(path(t)) for t in (-1e-5, 0.0, 1e-5)]
    com_vel = (com[2] - com[0]) / 2e-5
    com_acc = (com[2] - 2 * com[1] + com[0]) / 1e-10
    R = quat_to_matrix(state.base_quat)
    feet = np.array([REF.point(q, i) for i in range(2)])
    return WBCCommand(
        stance=np.array([True, True]), com_pos=com[1], com_vel=com_vel, com_acc=com_acc,
        base_quat=state.base_quat, base_ang_vel=state.base_ang_vel, base_ang_acc=R @ a[3:6],
        foot_pos=feet, foot_vel=np.zeros((2, 3)), foot_acc=np.zeros((2, 3)), forces=F,
    )


@pytest.mark.parametrize("seed", range(3))
def test_both_plugins_realise_commanded_task_accelerations(seed, controllers):
    """Same state and reachable references: both plugins realise the commanded CoM and
    orientation accelerations in double stance and the swing-foot ones in flight, and agree on
    the flight torques (in stance they may split the internal force between the feet differently)."""
    rng = np.random.default_rng(100 + seed)
    s = WBCSettings()
    state = state_near_nominal(rng, speed=0.3, spread=0.1)
    cmd = feasible_double_stance_command(state, rng)
    com_cmd, ang_cmd, _ = commanded(state, cmd, s)
    np.testing.assert_allclose(com_cmd, cmd.com_acc, atol=1e-3)  # zero PD error by construction
    for name, wbc in controllers.items():
        out = wbc.compute(state, cmd)
        assert out.ok, out.status
        com_acc, ang_acc, _ = realised(state, out)
        np.testing.assert_allclose(com_acc, com_cmd, atol=0.02, err_msg=name)
        np.testing.assert_allclose(ang_acc, ang_cmd, atol=0.02, err_msg=name)
    cmd = command_for(state, (False, False), rng, perturb=0.3)
    _, _, foot_cmd = commanded(state, cmd, s)
    taus = {}
    for name, wbc in controllers.items():
        out = wbc.compute(state, cmd)
        assert out.ok, out.status
        com_acc, _, foot_acc = realised(state, out)
        np.testing.assert_allclose(foot_acc, foot_cmd, atol=0.05, rtol=1e-3, err_msg=name)
        np.testing.assert_allclose(com_acc, [0.0, 0.0, -G], atol=1e-3, err_msg=name)
        taus[name] = out.tau
    np.testing.assert_allclose(taus["tsc_qp"], taus["placo_dynamics"], atol=1e-3)


@pytest.mark.parametrize("name", PLUGINS)
def test_feedback_sign_is_stabilising(name, controllers):
    """The paper prints +K(p − p_ref); with positive gains that would push the CoM away. A CoM
    below its reference must be accelerated upward, a swing foot behind its reference forward."""
    wbc = controllers[name]
    state = RobotState.make(base_pos=[0, 0, ROBOT.nominal_base_height], q=ROBOT.nominal_q)
    cmd = command_for(state, (True, True))
    cmd_up = WBCCommand(**{**cmd.__dict__, "com_pos": cmd.com_pos + [0, 0, 0.01]})
    com_acc, _, _ = realised(state, wbc.compute(state, cmd_up))
    assert com_acc[2] == pytest.approx(WBCSettings().com_kp * 0.01, rel=0.05)
    cmd = command_for(state, (True, False))
    target = cmd.foot_pos.copy()
    target[1, 0] += 0.01
    _, _, foot_acc = realised(state, wbc.compute(state, WBCCommand(**{**cmd.__dict__, "foot_pos": target})))
    assert foot_acc[1, 0] == pytest.approx(WBCSettings().swing_kp * 0.01, rel=0.05)


@pytest.mark.parametrize("name", PLUGINS)
def test_joint_limit_rule(name, controllers):
    """Ab/ad moving fast toward its stop while the swing reference asks for more: after one
    control period the joint can still brake before the limit."""
    wbc = controllers[name]
    s = wbc.settings
    q = ROBOT.nominal_q.copy()
    qd = np.zeros(6)
    # Right ab/ad toward its lower stop, close enough that braking at q̈_safe is binding.
    distance = 0.5 * (4.0 - 1.0) ** 2 / s.joint_limit_deceleration
    q[3], qd[3] = ROBOT.joint_lower[3] + distance, -4.0
    state = RobotState.make(base_pos=[0, 0, 0.8], q=q, qd=qd)
    cmd = command_for(state, (False, False))
    target = cmd.foot_pos.copy()
    target[1, 1] -= 0.2
    out = wbc.compute(state, WBCCommand(**{**cmd.__dict__, "foot_pos": target}))
    assert out.ok, out.status
    v_next = qd[3] + s.control_dt * out.qdd[3]
    v_allowed = np.sqrt(2 * s.joint_limit_deceleration * (q[3] - ROBOT.joint_lower[3]))
    assert v_next >= -v_allowed - 1e-6
    free = PLUGINS[name](ROBOT, joint_limits=False).compute(state, WBCCommand(**{**cmd.__dict__, "foot_pos": target}))
    assert qd[3] + s.control_dt * free.qdd[3] < -v_allowed  # the rule was what held it back


# -- failure handling and bad input ------------------------------------------------------------
def test_tsc_qp_falls_back_to_previous_torque_on_solver_failure():
    wbc = TaskSpaceQP(ROBOT)
    state = RobotState.make(base_pos=[0, 0, ROBOT.nominal_base_height], q=ROBOT.nominal_q)
    cmd = command_for(state, (True, True))
    good = wbc.compute(state, cmd)
    assert good.ok
    layout = wbc._layouts[(True, False)]
    layout.qp.ub[wbc.nv + 2] = -1.0  # the left foot's normal force must be both >= 0 and <= -1
    bad = wbc.compute(state, command_for(state, (True, False)))
    assert not bad.ok and "infeasible" in bad.status
    np.testing.assert_array_equal(bad.tau, good.tau)
    for arr in (bad.qdd, bad.base_lin_acc, bad.base_ang_acc, bad.forces):
        assert np.all(np.isfinite(arr))


def test_placo_falls_back_to_previous_torque_on_solver_failure():
    wbc = PlacoDynamicsWBC(ROBOT)
    state = RobotState.make(base_pos=[0, 0, ROBOT.nominal_base_height], q=ROBOT.nominal_q)
    good = wbc.compute(state, command_for(state, (True, True)))
    assert good.ok

    class Failed:
        success = False
        tau = np.full(12, np.nan)
        qdd = np.full(12, np.nan)

    class FailingSolver:
        def solve(self, integrate=False):
            return Failed()

        def enable_joint_limits(self, enable):
            pass

    wbc._solvers[(True, False)].solver = FailingSolver()
    bad = wbc.compute(state, command_for(state, (True, False)))
    assert not bad.ok and "previous tick" in bad.status
    np.testing.assert_array_equal(bad.tau, good.tau)


@pytest.mark.parametrize("name", PLUGINS)
def test_bad_input_names_the_field(name, controllers):
    wbc = controllers[name]
    state = RobotState.make(base_pos=[0, 0, ROBOT.nominal_base_height], q=ROBOT.nominal_q)
    cmd = command_for(state, (True, True))
    with pytest.raises(InvalidInputError, match="foot_pos"):
        wbc.compute(state, WBCCommand(**{**cmd.__dict__, "foot_pos": np.zeros(3)}))
    with pytest.raises(InvalidInputError, match="com_pos"):
        wbc.compute(state, WBCCommand(**{**cmd.__dict__, "com_pos": np.array([0.0, np.nan, 0.3])}))
    with pytest.raises(InvalidInputError, match="no option 'com_gain'.*accepted options: .*com_kp"):
        PLUGINS[name](ROBOT, com_gain=3.0)
    with pytest.raises(InvalidInputError, match="mu"):
        PLUGINS[name](ROBOT, mu=0.0)


def test_tsc_qp_solver_switch_gives_same_torques():
    state = state_near_nominal(np.random.default_rng(5))
    cmd = command_for(state, (True, False))
    daqp_out = TaskSpaceQP(ROBOT).compute(state, cmd)
    quadprog_out = TaskSpaceQP(ROBOT, solver="quadprog").compute(state, cmd)
    assert daqp_out.ok and quadprog_out.ok
    np.testing.assert_allclose(daqp_out.tau, quadprog_out.tau, atol=1e-5)


# -- model consistency with the simulators -----------------------------------------------------
#: Largest |measured − predicted| acceleration allowed after one physics step in the air.
#: Both engines integrate velocities with explicit (semi-implicit) Euler, so one step of dt
#: gives (v₁ − v₀)/dt = q̈ exactly up to round-off; measured on this model: MuJoCo ≈ 1e-11,
#: PyBullet ≈ 1e-11 (rad/s², m/s²) for accelerations of 10²-10³.
CONSISTENCY_TOLERANCE = {"mujoco": 1e-6, "pybullet": 1e-6}


def measured_acceleration(s0: RobotState, s1: RobotState, dt: float):
    R0, R1 = quat_to_matrix(s0.base_quat), quat_to_matrix(s1.base_quat)
    lin = (s1.base_lin_vel - s0.base_lin_vel) / dt
    # Both engines step the base's body-frame angular velocity; differentiating the world-frame
    # one would add an O(dt) term from the rotation during the step.
    ang = R0 @ ((R1.T @ s1.base_ang_vel - R0.T @ s0.base_ang_vel) / dt)
    return lin, ang, (s1.qd - s0.qd) / dt


@pytest.mark.parametrize("backend_name", BACKENDS)
@pytest.mark.parametrize("name", PLUGINS)
def test_torques_give_predicted_accelerations_in_simulator(backend_name, name, controllers):
    wbc = controllers[name]
    backend = make_backend(backend_name)
    tol = CONSISTENCY_TOLERANCE[backend_name]
    rng = np.random.default_rng(21)
    try:
        for _ in range(4):
            state = state_near_nominal(rng, height=2.0, speed=2.0)
            cmd = command_for(state, (False, False), rng, perturb=1.0)
            out = wbc.compute(state, cmd)
            assert out.ok, out.status
            assert np.all(np.abs(out.tau) < ROBOT.torque_limits)  # no clipping in the simulator
            backend.reset(state)
            s0 = backend.get_state()
            backend.step(out.tau)
            s1 = backend.get_state()
            assert not np.any(backend.contacts().in_contact)
            lin, ang, qdd = measured_acceleration(s0, s1, backend.dt)
            np.testing.assert_allclose(lin, out.base_lin_acc, atol=tol)
            np.testing.assert_allclose(ang, out.base_ang_acc, atol=tol)
            np.testing.assert_allclose(qdd, out.qdd, atol=tol)
    finally:
        backend.close()


def swing_reference(t: float, centre: np.ndarray, side: float):
    """A 4 cm-radius vertical circle in the x-z plane at 1.5 Hz through ``centre`` (at t = 0),
    the feet going round in opposite directions, with its derivatives."""
    w = 2 * np.pi * 1.5 * side
    r = 0.04
    phase = w * t
    pos = centre + r * np.array([np.sin(phase), 0.0, 1.0 - np.cos(phase)])
    vel = r * w * np.array([np.cos(phase), 0.0, np.sin(phase)])
    acc = r * w * w * np.array([-np.sin(phase), 0.0, np.cos(phase)])
    return pos, vel, acc


@pytest.mark.parametrize("backend_name", BACKENDS)
@pytest.mark.parametrize("name", PLUGINS)
def test_swing_tracking_with_base_held(backend_name, name):
    wbc = PLUGINS[name](ROBOT, fixed_base=True)
    backend = make_backend(backend_name)
    control_steps = int(round(wbc.settings.control_dt / backend.dt))
    try:
        start = RobotState.make(base_pos=[0, 0, 0.8], q=ROBOT.nominal_q)
        backend.reset(start)
        backend.hold_base(True)
        q0, _ = state_to_pinocchio(start)
        centres = np.array([REF.point(q0, i) for i in range(2)])
        errors = []
        t0 = backend.time
        for k in range(300):  # 0.6 s at 500 Hz
            state = backend.get_state()
            t = state.t - t0
            refs = [swing_reference(t, centres[i], 1.0 if i == 0 else -1.0) for i in range(2)]
            cmd = WBCCommand(
                stance=np.array([False, False]),
                com_pos=np.zeros(3), com_vel=np.zeros(3), com_acc=np.zeros(3),
                base_quat=start.base_quat, base_ang_vel=np.zeros(3), base_ang_acc=np.zeros(3),
                foot_pos=np.array([r[0] for r in refs]), foot_vel=np.array([r[1] for r in refs]),
                foot_acc=np.array([r[2] for r in refs]), forces=np.zeros((2, 3)),
            )
            out = wbc.compute(state, cmd)
            assert out.ok, out.status
            feet = backend.foot_positions() + np.array([0.0, 0.0, -ROBOT.foot_radius])
            if k >= 25:  # after the 50 ms transient from rest onto the moving reference
                errors.append(np.linalg.norm(feet - cmd.foot_pos, axis=1))
            backend.step(out.tau, control_steps)
        rms = float(np.sqrt(np.mean(np.square(errors))))
        assert rms < 0.005, f"{name} on {backend_name}: swing RMS error {rms * 1000:.2f} mm"
    finally:
        backend.close()
