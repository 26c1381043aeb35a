"""Conformance tests of the simulator backends, parametrized over every registered backend.

A third-party backend registered under the ``flatslip`` entry-point group gets these checks
for free. Reference values never come from the backend under test: they come from physics
in closed form (free fall, touchdown time, momentum), from pinocchio's rigid-body algorithms
on the URDF (accelerations, kinematics, contact forces implied by the joint motion), or from
a second run of the same backend (determinism, readings between calls).
"""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest

from flatslip.core.conventions import (
    pinocchio_acc_to_world,
    quat_from_euler_zyx,
    quat_to_matrix,
    state_to_pinocchio,
    tilt_angle,
)
from flatslip.core.errors import InvalidInputError
from flatslip.core.interfaces import Backend
from flatslip.core.registry import Registry
from flatslip.core.robot import GRAVITY
from flatslip.core.types import ContactReading, RobotState
from flatslip.models import load_robot

with warnings.catch_warnings():
    # Plugins of other layers that do not import yet must not hide the backends.
    warnings.simplefilter("ignore")
    REGISTRY = Registry()
# The reference backends are checked even when entry-point autoloading is switched off (Drake
# when its optional package is installed: `pip install 'flatslip[drake]'`).
try:
    import pydrake  # noqa: F401

    _REFERENCE = ("mujoco", "pybullet", "drake")
except ImportError:
    _REFERENCE = ("mujoco", "pybullet")
for _name in _REFERENCE:
    if _name not in REGISTRY.names("backend"):
        REGISTRY.register_plugin(f"flatslip.backends.{_name}_backend")
BACKENDS = REGISTRY.names("backend")
#: The engines of the cross-engine tests, each compared with MuJoCo.
ENGINES = tuple(name for name in _REFERENCE if name in BACKENDS)

ROBOT = load_robot()
M_TOTAL = float(ROBOT.total_mass)
DT = 1e-3
# Joint-space posture hold used wherever a test needs the legs to keep their shape. Gains are
# moderate because the PD is explicit: KD·dt/I must stay well below 2 for the 2 g·m² knee.
KP, KD = 80.0, 1.0


def posture_torque(state: RobotState, q_ref=None) -> np.ndarray:
    q_ref = ROBOT.nominal_q if q_ref is None else q_ref
    return KP * (q_ref - state.q) - KD * state.qd


@pytest.fixture
def make_backend():
    created: list[Backend] = []

    def make(name: str, **options) -> Backend:
        backend = REGISTRY.create("backend", name, ROBOT, **options)
        created.append(backend)
        return backend

    yield make
    for backend in created:
        backend.close()


@pytest.fixture(scope="module")
def pin_model():
    model = pin.buildModelFromUrdf(str(ROBOT.urdf_path), pin.JointModelFreeFlyer())
    model.gravity.linear[:] = (0.0, 0.0, -GRAVITY)
    names = [model.names[i] for i in range(2, model.njoints)]
    # conventions.state_to_pinocchio assumes pinocchio orders the joints canonically.
    assert tuple(names) == tuple(ROBOT.joint_names), names
    return model


def tumbling_state(height: float = 1.5) -> RobotState:
    """A state in the air with a non-trivial orientation and every velocity non-zero."""
    return RobotState.make(
        base_pos=[0.3, -0.2, height],
        base_quat=quat_from_euler_zyx([0.3, -0.2, 0.7]),
        base_lin_vel=[0.4, -0.3, 0.5],
        base_ang_vel=[0.8, -0.5, 0.6],
        q=ROBOT.nominal_q + np.array([0.1, 0.2, -0.3, -0.15, 0.1, 0.25]),
        qd=np.array([1.0, -2.0, 1.5, -0.5, 0.7, -1.2]),
    )


def standing_drop_state(drop: float, **kw) -> RobotState:
    """Nominal posture, base level, foot spheres ``drop`` m above the floor."""
    return RobotState.make(base_pos=[0.0, 0.0, ROBOT.nominal_base_height + drop], q=ROBOT.nominal_q, **kw)


def run_drop(backend: Backend, drop: float, steps: int):
    """Drop onto the feet under the posture hold; returns per-step readings and CoM velocity."""
    backend.reset(standing_drop_state(drop))
    readings, com_vel = [], [backend.com()[1]]
    for _ in range(steps):
        backend.step(posture_torque(backend.get_state()))
        readings.append(backend.contacts())
        com_vel.append(backend.com()[1])
    return readings, np.array(com_vel)


# -- interface basics ------------------------------------------------------------------------
def test_both_reference_backends_are_registered():
    assert {"mujoco", "pybullet"} <= set(BACKENDS)


@pytest.mark.parametrize("name", BACKENDS)
def test_backend_is_a_backend_with_a_version(name, make_backend):
    backend = make_backend(name)
    assert isinstance(backend, Backend) and backend.kind == "backend"
    assert backend.dt == DT
    assert isinstance(backend.version, str) and backend.version not in ("", "unknown")


@pytest.mark.parametrize("name", BACKENDS)
def test_measure_passes_the_expected_contact_through(name, make_backend):
    """measure(expected_contact=...) puts the runner's array into the measurement as given (the
    runner builds each measurement once with it); measure() leaves the field None."""
    backend = make_backend(name)
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, 1.0], q=ROBOT.nominal_q))
    assert backend.measure().expected_contact is None
    backend.step(np.zeros(6), 2)
    expected = np.array([True, False])
    m = backend.measure(expected_contact=expected)
    assert m.expected_contact is expected and m.true_state.t == pytest.approx(2 * DT)


@pytest.mark.parametrize("name", BACKENDS)
def test_reset_get_state_round_trip(name, make_backend):
    backend = make_backend(name)
    s = tumbling_state()
    s = RobotState(**{**s.__dict__, "t": 2.5})
    backend.reset(s)
    g = backend.get_state()
    assert g.t == pytest.approx(2.5)
    for field in ("base_pos", "base_lin_vel", "base_ang_vel", "q", "qd"):
        np.testing.assert_allclose(getattr(g, field), getattr(s, field), atol=1e-12, err_msg=field)
    # q and -q are the same rotation.
    assert min(np.abs(g.base_quat - s.base_quat).max(), np.abs(g.base_quat + s.base_quat).max()) < 1e-12
    backend.step(np.zeros(6), n=3)
    assert backend.get_state().t == pytest.approx(2.5 + 3 * DT)


@pytest.mark.parametrize("name", BACKENDS)
def test_bad_input_is_a_flatslip_error(name, make_backend):
    backend = make_backend(name)
    with pytest.raises(InvalidInputError, match=r"tau.*shape \(6,\)"):
        backend.step(np.zeros(5))
    with pytest.raises(InvalidInputError, match="tau"):
        backend.step(np.full(6, np.nan))
    with pytest.raises(InvalidInputError, match="n must be a positive integer"):
        backend.step(np.zeros(6), n=0)
    with pytest.raises(InvalidInputError, match="impulse"):
        backend.apply_base_impulse(np.zeros(2))
    with pytest.raises(InvalidInputError, match="mu"):
        backend.set_ground_friction(-0.1)
    with pytest.raises(InvalidInputError, match="RobotState"):
        backend.reset({"base_pos": [0, 0, 1]})
    with pytest.raises(InvalidInputError, match="dt"):
        REGISTRY.create("backend", name, ROBOT, dt=0.0)


# -- kinematics against pinocchio ------------------------------------------------------------
@pytest.mark.parametrize("name", BACKENDS)
def test_com_and_feet_match_pinocchio(name, make_backend, pin_model):
    backend = make_backend(name)
    s = tumbling_state()
    backend.reset(s)
    data = pin_model.createData()
    q, v = state_to_pinocchio(s)
    pin.centerOfMass(pin_model, data, q, v)
    pin.framesForwardKinematics(pin_model, data, q)
    com, com_vel = backend.com()
    np.testing.assert_allclose(com, data.com[0], atol=1e-9)
    np.testing.assert_allclose(com_vel, data.vcom[0], atol=1e-9)
    feet = np.array([data.oMf[pin_model.getFrameId(f)].translation for f in ROBOT.foot_links])
    np.testing.assert_allclose(backend.foot_positions(), feet, atol=1e-9)
    assert backend.foot_positions().shape == (2, 3)


# -- free fall ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", BACKENDS)
def test_free_fall_matches_half_g_t_squared(name, make_backend):
    backend = make_backend(name)
    s0 = RobotState.make(base_pos=[0.1, 0.2, 2.0], base_quat=quat_from_euler_zyx([0.2, -0.3, 0.5]),
                         q=ROBOT.nominal_q)
    backend.reset(s0)
    c0, _ = backend.com()
    steps = 300
    backend.step(np.zeros(6), n=steps)
    t = steps * DT
    c, v = backend.com()
    # Semi-implicit Euler lags the exact parabola by g·dt·t/2 (1.5 mm here); allow no more.
    assert abs((c0[2] - c[2]) - 0.5 * GRAVITY * t**2) <= 0.5 * GRAVITY * DT * t + 1e-6
    np.testing.assert_allclose(v, [0.0, 0.0, -GRAVITY * t], atol=1e-9)
    np.testing.assert_allclose(c[:2], c0[:2], atol=1e-9)
    s = backend.get_state()
    # A free-falling robot with no torque and no motion keeps its shape and orientation.
    np.testing.assert_allclose(s.q, s0.q, atol=1e-9)
    assert min(np.abs(s.base_quat - s0.base_quat).max(), np.abs(s.base_quat + s0.base_quat).max()) < 1e-9
    assert not backend.contacts().in_contact.any()


@pytest.mark.parametrize("name", BACKENDS)
def test_tumbling_flight_is_ballistic(name, make_backend):
    """Internal motion must not move the CoM: it follows c0 + v0 t - g t²/2."""
    backend = make_backend(name)
    backend.reset(tumbling_state(height=3.0))
    c0, v0 = backend.com()
    steps = 300
    for k in range(steps):
        # Small torques: the shank is so light that 1 N·m would slam the joints into their
        # stops within 0.3 s, and this test is about flight, not joint limits.
        backend.step(0.02 * np.sin(0.02 * k + np.arange(6)))
        s = backend.get_state()
        assert np.all(s.q > ROBOT.joint_lower) and np.all(s.q < ROBOT.joint_upper)
    t = steps * DT
    c, v = backend.com()
    np.testing.assert_allclose(v, v0 + [0, 0, -GRAVITY * t], atol=1e-4)
    np.testing.assert_allclose(c, c0 + v0 * t + [0, 0, -0.5 * GRAVITY * t**2], atol=0.5 * GRAVITY * DT * t + 1e-4)


@pytest.mark.parametrize("name", BACKENDS)
def test_com_velocity_is_the_derivative_of_com_position(name, make_backend):
    backend = make_backend(name)
    backend.reset(tumbling_state())
    positions, velocities = [], []
    for _ in range(40):
        backend.step(np.array([0.02, -0.03, 0.01, -0.01, 0.02, -0.02]))
        c, v = backend.com()
        positions.append(c)
        velocities.append(v)
    positions, velocities = np.array(positions), np.array(velocities)
    central = (positions[2:] - positions[:-2]) / (2 * DT)
    np.testing.assert_allclose(central, velocities[1:-1], atol=0.02 * np.abs(velocities).max())


# -- the IMU's delta velocity ----------------------------------------------------------------------
@pytest.mark.parametrize("name", BACKENDS)
def test_imu_delta_velocity_in_free_fall_and_after_an_impulse(name, make_backend):
    """Free fall without motion: zero specific force; a base impulse J: J / total mass."""
    backend = make_backend(name)
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, 2.0], base_quat=quat_from_euler_zyx([0.2, -0.3, 0.5]),
                                  q=ROBOT.nominal_q))
    first = backend.measure()
    assert first.imu_interval == 0.0 and np.allclose(first.imu_delta_velocity, 0.0)
    backend.step(np.zeros(6), n=5)
    m = backend.measure()
    assert m.imu_interval == pytest.approx(5 * DT)
    np.testing.assert_allclose(m.imu_delta_velocity, 0.0, atol=1e-9)
    J = np.array([1.5, 6.5, -8.0])
    backend.apply_base_impulse(J)
    backend.step(np.zeros(6), n=2)
    m = backend.measure()
    np.testing.assert_allclose(m.imu_delta_velocity, J / M_TOTAL, rtol=0.01, atol=0.01 * np.abs(J / M_TOTAL).max())
    # A reset starts the integration afresh even at the same time.
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, 2.0], q=ROBOT.nominal_q, t=m.t))
    assert backend.measure().imu_interval == 0.0


@pytest.mark.parametrize("name", BACKENDS)
def test_imu_delta_velocity_is_the_base_share_of_a_ballistic_com(name, make_backend, pin_model):
    """In a flight with the legs driven the base feels internal forces and the CoM none: the
    IMU's delta velocity plus the change of pinocchio's CoM-minus-base velocity is the CoM's
    specific force, which the backend's own CoM velocity shows to be ~0."""
    backend = make_backend(name)
    backend.reset(tumbling_state(height=3.0))
    data = pin_model.createData()

    def com_minus_base(m):
        q, v = state_to_pinocchio(m.true_state)
        pin.centerOfMass(pin_model, data, q, v)
        return data.vcom[0] - m.true_state.base_lin_vel

    m = backend.measure()
    previous, com_vel = com_minus_base(m), backend.com()[1]
    imu, relative, com_specific = [], [], []
    for k in range(20):
        # Hip torques large enough for the base to feel the legs, short enough for no joint stop.
        backend.step(np.array([0.5, -0.5, 0.1, -0.5, 0.5, -0.1]) * (1 if k < 10 else -1), n=2)
        m = backend.measure()
        now, com_vel_now = com_minus_base(m), backend.com()[1]
        imu.append(m.imu_delta_velocity)
        relative.append(now - previous)
        com_specific.append(com_vel_now - com_vel - np.array([0.0, 0.0, -GRAVITY]) * m.imu_interval)
        previous, com_vel = now, com_vel_now
    imu, relative, com_specific = np.array(imu), np.array(relative), np.array(com_specific)
    scale = float(np.abs(imu).max())
    assert scale > 2e-4  # the base does feel internal forces, so the checks below are not about zeros
    np.testing.assert_allclose(imu + relative, com_specific, atol=1e-3 * scale)
    # The CoM's specific force is not exactly zero only from the integrator (about 2 % here).
    assert np.abs(com_specific).max() < 0.05 * scale


# -- the IMU (gyro, accelerometer) and the encoders ------------------------------------------------
G_WORLD = np.array([0.0, 0.0, -GRAVITY])


def imu_expected_gyro(m) -> np.ndarray:
    return quat_to_matrix(m.true_state.base_quat).T @ m.true_state.base_ang_vel


@pytest.mark.parametrize("name", BACKENDS)
def test_measure_fills_the_imu_and_the_encoders_at_every_call(name, make_backend):
    """gyro = Rᵀω of the state, encoders = q and qd, at every call, the first one included."""
    backend = make_backend(name)
    backend.reset(tumbling_state())
    for k in range(12):
        m = backend.measure()
        for field, shape in (("imu_gyro", (3,)), ("imu_accel", (3,)), ("joint_pos", (6,)), ("joint_vel", (6,))):
            value = getattr(m, field)
            assert isinstance(value, np.ndarray) and value.shape == shape, (name, field, value)
            assert np.all(np.isfinite(value)), (name, field)
        np.testing.assert_allclose(m.imu_gyro, imu_expected_gyro(m), atol=1e-12)
        assert np.abs(m.imu_gyro).max() > 0.1  # the tumbling base does turn
        np.testing.assert_array_equal(m.joint_pos, m.true_state.q)
        np.testing.assert_array_equal(m.joint_vel, m.true_state.qd)
        # The earlier fields are still there.
        assert m.contact is not None and m.imu_delta_velocity is not None
        backend.step(np.array([0.3, -0.2, 0.1, -0.3, 0.2, -0.1]) * (k % 3), n=1 + k % 2)


@pytest.mark.parametrize("name", BACKENDS)
def test_accelerometer_reads_zero_in_free_fall(name, make_backend):
    backend = make_backend(name)
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, 2.0], base_quat=quat_from_euler_zyx([0.2, -0.3, 0.5]),
                                  base_ang_vel=[0.0, 0.0, 0.0], q=ROBOT.nominal_q))
    np.testing.assert_allclose(backend.measure().imu_accel, 0.0, atol=1e-9)  # before the first step too
    for _ in range(5):
        backend.step(np.zeros(6), n=3)
        m = backend.measure()
        np.testing.assert_allclose(m.imu_accel, 0.0, atol=1e-9)
        np.testing.assert_allclose(m.imu_gyro, 0.0, atol=1e-12)
    # An impulse changes the velocity between steps: measure() adds it to the accelerometer as
    # its mean over the interval, so the reading integrates to the delta velocity, J / m.
    J = np.array([4.0, 0.0, 6.0])
    backend.apply_base_impulse(J)
    backend.step(np.zeros(6))
    m = backend.measure()
    R = quat_to_matrix(m.true_state.base_quat)
    np.testing.assert_allclose(R @ m.imu_accel * m.imu_interval, J / backend.total_mass, atol=1e-9)
    np.testing.assert_allclose(m.imu_delta_velocity, J / backend.total_mass, atol=1e-9)
    backend.step(np.zeros(6))
    np.testing.assert_allclose(backend.measure().imu_accel, 0.0, atol=1e-9)  # felt once


@pytest.mark.parametrize("name", BACKENDS)
def test_accelerometer_reads_gravity_resting_on_the_ground(name, make_backend):
    """Upside down on its base box with a yaw, at rest after 0.7 s: specific force Rᵀ(0, 0, g)."""
    backend = make_backend(name)
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, 0.105], base_quat=quat_from_euler_zyx([np.pi, 0.0, 0.6]),
                                  q=ROBOT.nominal_q))
    for _ in range(700):
        backend.step(posture_torque(backend.get_state()))
    for _ in range(20):
        backend.step(posture_torque(backend.get_state()))
        m = backend.measure()
        R = quat_to_matrix(m.true_state.base_quat)
        assert R[2, 2] < -0.99  # really upside down: the reading is (0, 0, -g), not (0, 0, g)
        np.testing.assert_allclose(m.imu_accel, R.T @ np.array([0.0, 0.0, GRAVITY]), atol=1e-4)
        np.testing.assert_allclose(m.imu_gyro, 0.0, atol=1e-3)


@pytest.mark.parametrize("name", BACKENDS)
def test_accelerometer_reads_gravity_on_a_held_tilted_base(name, make_backend):
    backend = make_backend(name)
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, 1.0], base_quat=quat_from_euler_zyx([0.4, -0.3, 1.1]),
                                  q=ROBOT.nominal_q))
    backend.hold_base(True)
    for _ in range(10):
        backend.step(posture_torque(backend.get_state()), n=10)
        m = backend.measure()
        expected = quat_to_matrix(m.true_state.base_quat).T @ np.array([0.0, 0.0, GRAVITY])
        np.testing.assert_allclose(m.imu_accel, expected, atol=0.01)
        np.testing.assert_allclose(m.imu_gyro, imu_expected_gyro(m), atol=1e-12)


@pytest.mark.parametrize("name", BACKENDS)
def test_accelerometer_is_the_velocity_change_of_the_last_step(name, make_backend):
    """Through a landing (impacts, stance, changing torques): R·accel + g is exactly the base
    origin's (v(t) − v(t − dt)) / dt of the last physics step, so R·accel·dt is the delta
    velocity when measured every step. A post-step prediction (MuJoCo's sensors after a fresh
    mj_forward) would fail this at every torque or contact change."""
    backend = make_backend(name)
    backend.reset(standing_drop_state(0.03))
    first = backend.measure()
    # Before any step: the reading of a zero-torque step.
    backend.step(np.zeros(6))
    after = backend.measure()
    R0, R1 = (quat_to_matrix(x.true_state.base_quat) for x in (first, after))
    np.testing.assert_allclose(R0 @ first.imu_accel, R1 @ after.imu_accel, atol=1e-9)
    peak = 0.0
    for k in range(150):
        backend.step(posture_torque(backend.get_state()) * (1.0 + 0.5 * np.sin(0.3 * k)))
        m = backend.measure()
        R = quat_to_matrix(m.true_state.base_quat)
        np.testing.assert_allclose(R @ m.imu_accel * m.imu_interval, m.imu_delta_velocity,
                                   atol=1e-9 * max(1.0, float(np.abs(m.imu_accel).max())))
        peak = max(peak, float(np.abs(m.imu_accel).max()))
    assert peak > 2 * GRAVITY  # the landing was felt
    # Measured every other step, the reading is the last step's, not the average.
    prev = backend.get_state()
    backend.step(posture_torque(prev))
    mid = backend.get_state()
    backend.step(np.zeros(6))
    m = backend.measure()
    R = quat_to_matrix(m.true_state.base_quat)
    np.testing.assert_allclose(R @ m.imu_accel + G_WORLD, (m.true_state.base_lin_vel - mid.base_lin_vel) / DT, atol=1e-6)


@pytest.mark.parametrize("name", BACKENDS)
def test_sensor_model_applies_to_a_backend_measurement(name, make_backend):
    from flatslip.core.runtime.sensors import SensorModel, SensorNoise

    backend = make_backend(name)
    backend.reset(tumbling_state())
    backend.step(np.zeros(6), n=2)
    ideal = backend.measure()
    noisy = SensorModel(SensorNoise.default(), seed=4).apply(ideal)
    assert noisy.true_state is ideal.true_state and noisy.contact is ideal.contact
    for field in ("imu_gyro", "imu_accel", "joint_pos", "joint_vel"):
        err = getattr(noisy, field) - getattr(ideal, field)
        assert 0.0 < np.abs(err).max() < 0.5, field


#: Driven-flight IMU agreement with MuJoCo (gyro, accelerometer), and of the CoM after 0.3 s.
#: MuJoCo and PyBullet both integrate with explicit Euler and an exact quaternion update: they
#: agree to round-off (measured 6e-14 m/s², 4e-15 rad/s). Drake integrates the quaternion to
#: first order, q + dt·N(q)·ω (normalised when read), which moves its states by 1e-8 over the
#: flight; the accelerometer is a velocity difference over one 1 ms step, so that becomes
#: 2e-6 m/s² (measured; gyro 3e-15 rad/s and CoM 4e-10 m stay at round-off).
FLIGHT_TOLERANCE = {"pybullet": (1e-9, 1e-9, 1e-9), "drake": (1e-9, 1e-5, 1e-9)}


@pytest.mark.skipif(len(ENGINES) < 2 or ENGINES[0] != "mujoco", reason="needs MuJoCo and another reference backend")
def test_engines_imu_agree_in_a_driven_flight_with_an_impulse(make_backend):
    """Same state, same torques, an impulse midway: the same IMU readings over 0.3 s on every
    engine (tolerances in FLIGHT_TOLERANCE, from the integrators). Without contacts or joint
    stops the engines integrate the same rigid-body dynamics. Torques are small so no joint
    reaches a stop."""
    readings = {}
    for name in ENGINES:
        backend = make_backend(name)
        backend.reset(tumbling_state(height=3.0))
        gyro, accel = [backend.measure().imu_gyro], [backend.measure().imu_accel]
        for k in range(150):
            if k == 60:
                backend.apply_base_impulse(np.array([3.0, -2.0, 5.0]))
            backend.step(0.1 * np.array([1.0, -1.5, 0.5, -1.0, 1.5, -0.5]) * np.sin(0.05 * k), n=2)
            m = backend.measure()
            gyro.append(m.imu_gyro)
            accel.append(m.imu_accel)
            assert np.all(m.true_state.q > ROBOT.joint_lower) and np.all(m.true_state.q < ROBOT.joint_upper)
        readings[name] = np.array(gyro), np.array(accel), backend.com()[0]
    g_m, a_m, c_m = readings["mujoco"]
    assert np.abs(a_m).max() > 0.1 and np.abs(g_m).max() > 0.5  # the legs do shake the base
    for name in ENGINES[1:]:
        g, a, c = readings[name]
        tol_gyro, tol_accel, tol_com = FLIGHT_TOLERANCE[name]
        np.testing.assert_allclose(g, g_m, atol=tol_gyro, err_msg=name)
        np.testing.assert_allclose(a, a_m, atol=tol_accel, err_msg=name)
        np.testing.assert_allclose(c, c_m, atol=tol_com, err_msg=name)


@pytest.mark.skipif(len(ENGINES) < 2 or ENGINES[0] != "mujoco", reason="needs MuJoCo and another reference backend")
def test_engines_accelerometers_agree_on_a_landing(make_backend):
    """Through a 5 cm drop onto the feet the engines' contact models differ (MuJoCo soft,
    PyBullet rigid, Drake compliant point contact), so the impact's shape differs; its integral,
    the base's specific-force impulse over the landing (base frame), agrees within 2 % (measured
    against MuJoCo: PyBullet 0.03 % vertical, 1.4 % forward; Drake 0.03 % and 0.8 %). After
    0.4 s the base still moves (about 12.5 m/s² vertical), so no standing reading is checked."""
    integrals = {}
    for name in ENGINES:
        backend = make_backend(name)
        backend.reset(standing_drop_state(0.05))
        accel = []
        for _ in range(400):
            backend.step(posture_torque(backend.get_state()))
            accel.append(backend.measure().imu_accel)
        integrals[name] = np.sum(accel, axis=0) * DT
    for name in ENGINES[1:]:
        np.testing.assert_allclose(integrals[name], integrals["mujoco"], rtol=0.02,
                                   atol=0.02 * np.abs(integrals["mujoco"]).max(), err_msg=name)


# -- dynamics against pinocchio --------------------------------------------------------------------
@pytest.mark.parametrize("name", BACKENDS)
def test_torque_response_matches_pinocchio_aba(name, make_backend, pin_model):
    """One step from a tumbling state: the velocity change over dt is pinocchio's ABA.

    Checks joint order, quaternion order and the velocity frames in one go: any mismatch
    moves some acceleration by far more than the tolerance.
    """
    backend = make_backend(name)
    s = tumbling_state()
    tau = np.array([3.0, -5.0, 7.0, -2.0, 4.0, -6.0])
    q, v = state_to_pinocchio(s)
    a = pin.aba(pin_model, pin_model.createData(), q, v, np.concatenate([np.zeros(6), tau]))
    lin, ang, qdd = pinocchio_acc_to_world(s, a)
    backend.reset(s)
    backend.step(tau)
    g = backend.get_state()
    measured = np.concatenate([g.base_lin_vel - s.base_lin_vel, g.base_ang_vel - s.base_ang_vel, g.qd - s.qd]) / DT
    expected = np.concatenate([lin, ang, qdd])
    # Both engines integrate velocities with explicit Euler, so this holds to round-off.
    np.testing.assert_allclose(measured, expected, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", BACKENDS)
@pytest.mark.parametrize("joint", range(6))
def test_single_joint_torque_moves_that_joint(name, joint, make_backend, pin_model):
    backend = make_backend(name)
    s = RobotState.make(base_pos=[0, 0, 1.5], base_quat=quat_from_euler_zyx([0.0, 0.0, 1.0]), q=ROBOT.nominal_q)
    tau = np.zeros(6)
    tau[joint] = 2.0
    q, v = state_to_pinocchio(s)
    a = pin.aba(pin_model, pin_model.createData(), q, v, np.concatenate([np.zeros(6), tau]))
    backend.reset(s)
    backend.step(tau)
    qdd = (backend.get_state().qd - s.qd) / DT
    np.testing.assert_allclose(qdd, a[6:], rtol=1e-6, atol=1e-6)
    assert np.argmax(np.abs(qdd)) == joint or abs(qdd[joint]) > 0.5 * np.abs(qdd).max()


@pytest.mark.parametrize("name", BACKENDS)
def test_torques_are_clamped_to_the_limits(name, make_backend):
    backend = make_backend(name)
    limits = np.asarray(ROBOT.torque_limits)
    signs = np.array([1, -1, 1, -1, 1, -1])
    runs = []
    for tau in (signs * limits, signs * limits * 10.0):
        backend.reset(tumbling_state())
        backend.step(tau, n=5)
        s = backend.get_state()
        runs.append(np.concatenate([s.base_lin_vel, s.base_ang_vel, s.q, s.qd]))
    np.testing.assert_array_equal(runs[0], runs[1])
    backend.reset(tumbling_state())
    backend.step(signs * limits * 0.5, n=5)
    s = backend.get_state()
    assert not np.allclose(np.concatenate([s.base_lin_vel, s.base_ang_vel, s.q, s.qd]), runs[0])


# -- contact ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", BACKENDS)
def test_drop_touchdown_at_the_analytic_time_on_both_feet(name, make_backend):
    drop = 0.05  # m from the sphere bottoms to the floor
    backend = make_backend(name)
    readings, _ = run_drop(backend, drop, steps=250)
    t_analytic = np.sqrt(2 * drop / GRAVITY)
    touch = [next(k for k, r in enumerate(readings) if r.in_contact[f]) for f in (0, 1)]
    for f in (0, 1):
        t_touch = (touch[f] + 1) * DT  # reading after step k covers [k dt, (k+1) dt]
        assert abs(t_touch - t_analytic) <= 2.5 * DT, (name, f, t_touch, t_analytic)
    # No contact before touchdown, then both feet carry the robot and nothing else touches.
    assert all(not r.in_contact.any() for r in readings[: min(touch)])
    stance = readings[min(touch) + 5 : min(touch) + 60]
    assert all(r.in_contact.all() for r in stance)
    assert not any(r.other_ground_contact for r in readings)
    reading = readings[-1]
    assert isinstance(reading, ContactReading)
    assert reading.forces.shape == (2, 3) and reading.max_normal_force.shape == (2,)
    assert reading.in_contact.dtype == bool


@pytest.mark.parametrize("name", BACKENDS)
def test_reported_contact_forces_accelerate_the_com(name, make_backend):
    """Newton on the whole robot: sum of foot forces = m (a_com + g e_z), step by step."""
    backend = make_backend(name)
    readings, com_vel = run_drop(backend, 0.02, steps=200)
    total = np.array([r.forces.sum(axis=0) for r in readings])
    implied = M_TOTAL * (np.diff(com_vel, axis=0) / DT + np.array([0.0, 0.0, GRAVITY]))
    in_stance = total[:, 2] > 5.0
    assert in_stance.sum() > 100
    scale = np.abs(total[in_stance]).max()
    np.testing.assert_allclose(total[in_stance], implied[in_stance], atol=0.01 * scale)


@pytest.mark.parametrize("name", BACKENDS)
def test_max_normal_force_is_kept_between_readings(name, make_backend):
    backend = make_backend(name)
    every_step, _ = run_drop(backend, 0.05, steps=150)
    per_step = np.array([r.max_normal_force for r in every_step])
    backend.reset(standing_drop_state(0.05))
    sparse = []
    for k in range(150):
        backend.step(posture_torque(backend.get_state()))
        if (k + 1) % 10 == 0:
            sparse.append(backend.contacts().max_normal_force)
    sparse = np.array(sparse)
    expected = per_step.reshape(15, 10, 2).max(axis=1)
    np.testing.assert_allclose(sparse, expected, rtol=1e-12, atol=1e-9)
    # Reading again without stepping reports the force now acting, not the old peak.
    now = backend.contacts()
    again = backend.contacts()
    np.testing.assert_allclose(again.max_normal_force, np.maximum(now.forces[:, 2], 0.0))


@pytest.mark.parametrize("name", BACKENDS)
def test_other_ground_contact_flags_a_fall(name, make_backend):
    backend = make_backend(name)
    # Upside down 25 cm up: the base box lands first, the feet point at the sky.
    backend.reset(RobotState.make(base_pos=[0, 0, 0.25], base_quat=[0.0, 1.0, 0.0, 0.0], q=ROBOT.nominal_q))
    flagged = False
    for _ in range(300):
        backend.step(np.zeros(6))
        reading = backend.contacts()
        flagged |= reading.other_ground_contact
        assert not reading.in_contact.any()
    assert flagged


def _implied_foot_force(model, data, state: RobotState, qdd: np.ndarray, tau: np.ndarray, foot: int):
    """Ground force on a foot of a held robot implied by its leg's motion (pinocchio).

    With the base fixed, the leg obeys M_ll qdd + h_l = tau_l + J_l^T F, J_l the Jacobian of
    the sphere's lowest point (world frame) with respect to that leg's three joints.
    """
    q, v = state_to_pinocchio(state)
    v[:6] = 0.0
    M = pin.crba(model, data, q)
    h = pin.nonLinearEffects(model, data, q, v)
    pin.computeJointJacobians(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    J = pin.getFrameJacobian(model, data, model.getFrameId(ROBOT.foot_links[foot]), pin.LOCAL_WORLD_ALIGNED)
    J_point = J[:3] - pin.skew(np.array([0.0, 0.0, -ROBOT.foot_radius])) @ J[3:]
    leg = slice(6 + 3 * foot, 9 + 3 * foot)
    rhs = M[leg, 6:] @ qdd + h[leg] - tau[leg.start - 6 : leg.stop - 6]
    return np.linalg.solve(J_point[:, leg].T, rhs)


@pytest.mark.parametrize("name", BACKENDS)
@pytest.mark.parametrize("mu", [None, 0.3])
@pytest.mark.parametrize("yaw", [0.0, np.pi / 4])
def test_effective_friction_coefficient(name, mu, yaw, make_backend, pin_model):
    """A held robot drags its left foot along the floor: the force ratio while sliding is mu.

    The ground force comes from pinocchio and the leg's motion, not from the simulator's
    contact report (which is checked against it). Yawing the robot by 45° slides the foot
    along a world diagonal, where a pyramidal friction cone would give mu / sqrt(2).
    """
    backend = make_backend(name)
    expected_mu = ROBOT.mu if mu is None else mu
    if mu is not None:
        backend.set_ground_friction(mu)
    backend.reset(RobotState.make(base_pos=[0, 0, ROBOT.nominal_base_height - 0.005],
                                  base_quat=quat_from_euler_zyx([0.0, 0.0, yaw]), q=ROBOT.nominal_q))
    backend.hold_base(True)
    tau = np.array([0.0, 8.0, -1.0, 0.0, 0.0, 0.0])  # sweep the left foot back, press it down
    data = pin_model.createData()
    prev = backend.get_state()
    foot_prev = backend.foot_positions()[0]
    implied_ratio, reported_ratio = [], []
    for k in range(60):
        backend.step(tau)
        state = backend.get_state()
        reported = backend.contacts().forces[0]
        foot = backend.foot_positions()[0]
        slip_speed = np.linalg.norm(foot - foot_prev) / DT
        if k > 5 and reported[2] > 5.0 and slip_speed > 0.1:
            implied = _implied_foot_force(pin_model, data, prev, (state.qd - prev.qd) / DT, tau, 0)
            np.testing.assert_allclose(reported, implied, atol=0.01 * np.linalg.norm(implied))
            implied_ratio.append(np.linalg.norm(implied[:2]) / implied[2])
            reported_ratio.append(np.linalg.norm(reported[:2]) / reported[2])
        prev, foot_prev = state, foot
    # At μ = 0.3 the dragged leg, light and fast, hops on the compliant floors: a few steps of
    # sliding between hops in the air (measured: MuJoCo 12 sliding steps, Drake 7, PyBullet's
    # rigid floor 43; each step's ratio is within 0.4 % of μ). Five steps are a slide, and
    # their mean is checked to 1 % below.
    assert len(implied_ratio) >= 5, "the foot never slid"
    assert np.mean(implied_ratio) == pytest.approx(expected_mu, rel=0.01)
    assert np.mean(reported_ratio) == pytest.approx(expected_mu, rel=0.01)


# -- perturbation options: friction and payload ----------------------------------------------------
def _drag_left_foot(backend: Backend, steps: int = 100):
    """Held base, left foot pressed down and swept back by the hip (a horizontal push on the
    foot): returns the foot's horizontal travel (m) and the reported |f_t| / f_n per step in contact."""
    backend.reset(RobotState.make(base_pos=[0, 0, ROBOT.nominal_base_height - 0.005], q=ROBOT.nominal_q))
    backend.hold_base(True)
    tau = np.array([0.0, 8.0, -1.0, 0.0, 0.0, 0.0])
    start = backend.foot_positions()[0]
    ratios, travel = [], 0.0
    for _ in range(steps):
        backend.step(tau)
        f = backend.contacts().forces[0]
        if f[2] > 5.0:
            ratios.append(np.linalg.norm(f[:2]) / f[2])
            travel = max(travel, float(np.linalg.norm((backend.foot_positions()[0] - start)[:2])))
    return travel, np.array(ratios)


@pytest.mark.parametrize("name", BACKENDS)
def test_factory_accepts_the_perturbation_options(name):
    """The registry drops options a factory's signature lacks, so a backend without them would
    silently ignore a friction or payload perturbation: every backend must declare both."""
    import inspect

    params = inspect.signature(REGISTRY.get("backend", name).factory).parameters
    assert {"friction", "payload_mass"} <= set(params), (name, list(params))


@pytest.mark.parametrize("name", BACKENDS)
def test_friction_option_takes_effect(name, make_backend):
    """Low μ: the pushed foot slides with |f_t| / f_n = μ; high μ: the same push cannot move it."""
    travel_low, ratio_low = _drag_left_foot(make_backend(name, friction=0.2))
    travel_high, ratio_high = _drag_left_foot(make_backend(name, friction=1.5))
    travel_nominal, _ = _drag_left_foot(make_backend(name))
    assert travel_low > 0.03 and travel_nominal > 0.03  # tens of cm: it slides
    assert np.median(ratio_low) == pytest.approx(0.2, rel=0.01)
    assert travel_high < 0.003  # it sticks (MuJoCo's soft contact creeps about 2 mm)
    assert ratio_high.max() < 1.5 and np.median(ratio_high) > 0.4  # held by friction well above 0.2 and 0.6
    backend = make_backend(name, friction=0.2)
    assert backend.ground_friction == 0.2
    assert make_backend(name).ground_friction == pytest.approx(ROBOT.mu)


@pytest.mark.parametrize("name", BACKENDS)
@pytest.mark.parametrize("payload", [2.5, -1.0], ids=["heavier", "lighter"])
def test_payload_mass_option_changes_the_simulated_body(name, payload, make_backend, pin_model):
    """A 2.5 kg payload at the base origin, or 1 kg removed there (a lighter base): total mass,
    and one step's accelerations match pinocchio's ABA on the URDF with that point mass added
    to the base (not the nominal's)."""
    backend = make_backend(name, payload_mass=payload)
    assert backend.total_mass == pytest.approx(M_TOTAL + payload, abs=1e-9)
    assert make_backend(name).total_mass == pytest.approx(M_TOTAL, abs=1e-9)
    loaded = pin_model.copy()
    loaded.inertias[1] = loaded.inertias[1] + pin.Inertia(payload, np.zeros(3), np.zeros((3, 3)))
    s = tumbling_state()
    tau = np.array([3.0, -5.0, 7.0, -2.0, 4.0, -6.0])
    q, v = state_to_pinocchio(s)
    full_tau = np.concatenate([np.zeros(6), tau])
    expected = np.concatenate(pinocchio_acc_to_world(s, pin.aba(loaded, loaded.createData(), q, v, full_tau)))
    nominal = np.concatenate(pinocchio_acc_to_world(s, pin.aba(pin_model, pin_model.createData(), q, v, full_tau)))
    backend.reset(s)
    backend.step(tau)
    g = backend.get_state()
    measured = np.concatenate([g.base_lin_vel - s.base_lin_vel, g.base_ang_vel - s.base_ang_vel, g.qd - s.qd]) / DT
    np.testing.assert_allclose(measured, expected, rtol=1e-6, atol=1e-6)
    assert np.abs(measured - nominal).max() > 1.0  # the payload does change the motion
    # Impulses and the CoM use the simulated mass.
    backend.reset(tumbling_state())
    _, v0 = backend.com()
    J = np.array([1.5, -2.0, -8.0])
    backend.apply_base_impulse(J)
    np.testing.assert_allclose(backend.com()[1] - v0, J / (M_TOTAL + payload), rtol=1e-6)
    # Standing on its feet, the ground carries the loaded robot's weight: averaged over 0.4 s,
    # the posture hold's bounce (period about 0.25 s) left out of the mean (2 % off at most on
    # both backends; a 50 ms window read it 18 % low).
    backend.reset(standing_drop_state(0.0))
    for _ in range(100):
        backend.step(posture_torque(backend.get_state()))
    weights = []
    for _ in range(400):
        backend.step(posture_torque(backend.get_state()))
        weights.append(backend.contacts().forces[:, 2].sum())
    assert np.mean(weights) == pytest.approx((M_TOTAL + payload) * GRAVITY, rel=0.05)


@pytest.mark.parametrize("name", BACKENDS)
@pytest.mark.parametrize(
    ("options", "pattern"),
    [
        ({"friction": -0.1}, r"friction must be a friction coefficient >= 0"),
        ({"friction": "0.5"}, r"friction must be .*got '0.5' \(str\)"),
        ({"friction": float("nan")}, r"friction must be"),
        ({"friction": True}, r"friction must be"),
        ({"payload_mass": -3.5}, r"payload_mass = -3.5 kg removes more than 50% of the base's 6.6 kg; valid: >= -3.3"),
        ({"payload_mass": None}, r"payload_mass must be a finite mass in kg.*NoneType"),
        ({"payload_mass": float("inf")}, r"payload_mass must be"),
    ],
)
def test_bad_perturbation_options_are_clear_errors(name, options, pattern):
    with pytest.raises(InvalidInputError, match=pattern):
        REGISTRY.create("backend", name, ROBOT, **options)


# -- base hold and impulse -------------------------------------------------------------------------
@pytest.mark.parametrize("name", BACKENDS)
def test_hold_base_keeps_the_base_and_gives_fixed_base_dynamics(name, make_backend, pin_model):
    backend = make_backend(name)
    s = tumbling_state()
    backend.reset(s)
    backend.hold_base(True)
    held = backend.get_state()
    np.testing.assert_allclose(held.base_lin_vel, 0.0, atol=1e-12)
    np.testing.assert_allclose(held.base_ang_vel, 0.0, atol=1e-12)
    data = pin_model.createData()
    tau = 0.05 * np.array([3.0, -5.0, 7.0, -2.0, 4.0, -6.0])
    prev = held
    for k in range(40):
        tau_k = tau * np.cos(0.1 * k)
        backend.step(tau_k)
        state = backend.get_state()
        if k in (0, 10, 39):
            q, v = state_to_pinocchio(prev)
            v[:6] = 0.0
            M = pin.crba(pin_model, data, q)
            h = pin.nonLinearEffects(pin_model, data, q, v)
            expected = np.linalg.solve(M[6:, 6:], tau_k - h[6:])
            np.testing.assert_allclose((state.qd - prev.qd) / DT, expected, rtol=0.01, atol=0.01 * np.abs(expected).max())
        prev = state
    # Full torques, alternating: the legs slam into their stops; the base must not move.
    limits = np.asarray(ROBOT.torque_limits) * np.array([1, -1, 1, -1, 1, -1])
    for k in range(300):
        backend.step(limits * np.sign(np.sin(0.03 * k + 0.1)))
    s1 = backend.get_state()
    assert np.linalg.norm(s1.base_pos - held.base_pos) < 1e-5
    assert np.abs(s1.base_quat @ held.base_quat) > np.cos(1e-4 / 2)
    # Released in the air (from a calm posture), it falls freely again.
    backend.reset(standing_drop_state(0.5))
    backend.hold_base(True)
    backend.step(np.zeros(6), n=50)
    z_held = backend.get_state().base_pos[2]
    assert z_held == pytest.approx(ROBOT.nominal_base_height + 0.5, abs=1e-5)
    backend.hold_base(False)
    _, v0 = backend.com()
    backend.step(np.zeros(6), n=20)
    _, v1 = backend.com()
    np.testing.assert_allclose(v1 - v0, [0.0, 0.0, -GRAVITY * 20 * DT], atol=1e-3)


@pytest.mark.parametrize("name", BACKENDS)
def test_impulse_changes_com_velocity_by_j_over_m(name, make_backend):
    backend = make_backend(name)
    backend.reset(tumbling_state())
    backend.step(np.zeros(6), n=3)
    J = np.array([1.5, -2.0, -8.0])  # the paper's push is 8 N·s downward
    _, v0 = backend.com()
    state0 = backend.get_state()
    backend.apply_base_impulse(J)
    _, v1 = backend.com()
    np.testing.assert_allclose(v1 - v0, J / M_TOTAL, rtol=0.01, atol=1e-9)
    state1 = backend.get_state()
    # Only the base's linear velocity changes, and by J / m_total.
    np.testing.assert_allclose(state1.base_lin_vel - state0.base_lin_vel, J / M_TOTAL, rtol=1e-9)
    np.testing.assert_allclose(state1.base_ang_vel, state0.base_ang_vel, atol=1e-12)
    np.testing.assert_allclose(state1.qd, state0.qd, atol=1e-12)
    # The change persists: one more step of flight is ballistic from the new velocity.
    backend.step(np.zeros(6))
    _, v2 = backend.com()
    np.testing.assert_allclose(v2, v1 + [0.0, 0.0, -GRAVITY * DT], atol=1e-3)


# -- determinism and health -------------------------------------------------------------------------
def _trajectory(backend: Backend, state: RobotState, steps: int) -> np.ndarray:
    backend.reset(state)
    rows = []
    for k in range(steps):
        s = backend.get_state()
        backend.step(posture_torque(s) + 3.0 * np.sin(0.05 * k + np.arange(6)))
        s = backend.get_state()
        reading = backend.contacts()
        rows.append(np.concatenate([s.base_pos, s.base_quat, s.base_lin_vel, s.base_ang_vel, s.q, s.qd,
                                    reading.forces.ravel()]))
    return np.array(rows)


@pytest.mark.parametrize("name", BACKENDS)
def test_reset_then_step_twice_gives_identical_trajectories(name, make_backend):
    backend = make_backend(name)
    first = _trajectory(backend, standing_drop_state(0.03), 300)
    # A different run in between must leave nothing behind (contact caches, warm starts).
    _trajectory(backend, standing_drop_state(0.01, base_lin_vel=(0.5, 0.2, 0.0)), 200)
    second = _trajectory(backend, standing_drop_state(0.03), 300)
    assert np.abs(first[:, -6:]).max() > 10.0, "the run never touched the ground"
    np.testing.assert_array_equal(first, second)
    fresh = _trajectory(make_backend(name), standing_drop_state(0.03), 300)
    np.testing.assert_array_equal(first, fresh)


@pytest.mark.parametrize("name", BACKENDS)
def test_no_simulator_warnings(name, make_backend):
    backend = make_backend(name)
    rng = np.random.default_rng(1)
    backend.reset(standing_drop_state(0.1, base_lin_vel=(0.6, -0.2, 0.0)))
    for _ in range(1000):
        s = backend.get_state()
        backend.step(posture_torque(s) + rng.uniform(-10.0, 10.0, 6))
        backend.contacts()
    s = backend.get_state()
    assert np.all(np.isfinite(np.concatenate([s.base_pos, s.base_lin_vel, s.q, s.qd])))
    assert backend.warnings() == []


# -- cross-backend agreement ---------------------------------------------------------------------------
@pytest.mark.skipif(len(ENGINES) < 2 or ENGINES[0] != "mujoco", reason="needs MuJoCo and another reference backend")
def test_engines_agree_on_a_landing(make_backend):
    """Same drop, same posture hold: touchdown within 2 ms, lift-off of the bounce within 5 ms and
    peak normal force within 5 % of MuJoCo's on every engine (measured: MuJoCo 102 / 240 ms,
    118.1 N; PyBullet 101 / 237 ms, 116.8 N; Drake 102 / 238 ms, 117.2 N)."""
    results = {}
    for name in ENGINES:
        readings, _ = run_drop(make_backend(name), 0.05, steps=300)
        fn = np.array([r.max_normal_force for r in readings])
        on = fn.min(axis=1) > 1.0
        touchdown = (np.argmax(on) + 1) * DT
        liftoff = (np.argmax(~on[np.argmax(on):]) + np.argmax(on) + 1) * DT
        results[name] = (touchdown, liftoff, fn.max(axis=0))
    print("\n" + "; ".join(f"{name}: touchdown {td:.3f} s, lift-off {lo:.3f} s, peak normal force {peak.round(1)} N"
                           for name, (td, lo, peak) in results.items()))
    td_m, lo_m, peak_m = results["mujoco"]
    for name in ENGINES[1:]:
        td, lo, peak = results[name]
        assert abs(td - td_m) <= 2 * DT + 1e-9, name
        assert abs(lo - lo_m) <= 5 * DT + 1e-9, name
        np.testing.assert_allclose(peak, peak_m, rtol=0.05, err_msg=name)


@pytest.mark.parametrize("name", BACKENDS)
def test_standing_robot_stays_upright_briefly(name, make_backend):
    """Sanity of the whole chain: a posture-held robot dropped 1 cm stays on its feet for 0.3 s."""
    backend = make_backend(name)
    readings, _ = run_drop(backend, 0.01, steps=300)
    s = backend.get_state()
    assert tilt_angle(s.base_quat) < 0.2
    assert readings[-1].in_contact.all()
    assert sum(r.forces[:, 2].sum() for r in readings[-50:]) / 50 == pytest.approx(M_TOTAL * GRAVITY, rel=0.1)


@pytest.mark.skipif("mujoco" not in BACKENDS, reason="needs the MuJoCo backend")
def test_mujoco_adds_the_imu_to_a_model_without_one(tmp_path, make_backend):
    """A user's MJCF without the IMU gets the site and sensors added at load, same readings."""
    import dataclasses
    import re

    text = ROBOT.mjcf_path.read_text()
    stripped = re.sub(r"\s*<sensor>.*?</sensor>", "", text, flags=re.DOTALL)
    stripped = re.sub(r'\s*<site name="imu"[^>]*/>', "", stripped)
    assert "imu" not in stripped
    path = tmp_path / "no_imu.xml"
    path.write_text(stripped)
    plain = REGISTRY.create("backend", "mujoco", dataclasses.replace(ROBOT, mjcf_path=path))
    reference = make_backend("mujoco")
    try:
        for backend in (plain, reference):
            backend.reset(tumbling_state())
            backend.step(np.array([0.3, -0.2, 0.1, -0.3, 0.2, -0.1]), n=3)
        for a, b in zip(plain.imu_reading(), reference.imu_reading()):
            np.testing.assert_array_equal(a, b)
    finally:
        plain.close()


def test_contact_accumulator_keeps_numpys_maximum_rules_on_plain_floats():
    """The accumulator tracks the per-step maximum on Python floats (it runs after every physics
    step); the readings are those of the numpy formulas it replaced, NaN and -0.0 included."""
    from flatslip.core.interfaces import ContactAccumulator

    rng = np.random.default_rng(3)
    steps = [rng.normal(0.0, 30.0, (2, 3)) for _ in range(60)]
    steps[7][0, 2] = np.nan
    steps[20][1, 2] = -0.0
    acc = ContactAccumulator(1.0)
    max_normal = np.zeros(2)
    for k, forces in enumerate(steps):
        if k % 2:
            acc.record(forces)
        else:
            acc.record_feet(*forces.reshape(6).tolist())
        max_normal = np.maximum(max_normal, forces[:, 2])
        np.testing.assert_array_equal(acc.forces, forces)
        if k % 3 == 2:
            reading = acc.reading()
            fn = forces[:, 2]
            np.testing.assert_array_equal(reading.max_normal_force, np.maximum(max_normal, fn))
            np.testing.assert_array_equal(reading.in_contact, fn > 1.0)
            np.testing.assert_array_equal(reading.forces, forces)
            max_normal = np.maximum(fn, 0.0)
            np.testing.assert_array_equal(acc.max_normal, max_normal)
