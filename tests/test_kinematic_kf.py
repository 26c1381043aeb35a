"""The ``kinematic_kf`` estimator: on recorded motion, on sensor-only streams, and in closed loop.

Recorded motion: 3 s of fixed-speed running on MuJoCo with the ground-truth estimator (the
controller then does not depend on the filter), recorded as what the sensors read (gyro,
accelerometer, encoders, joint velocities) plus the controller's expected contact, and replayed
through the filter as sensor-only measurements (``true_state=None``, ``contact=None``).

Documented bounds (measured on that recording): noise off, base-velocity RMS 7.9 mm/s per axis
at most (max 22 mm/s, at touchdowns), roll/pitch within 2.0 mrad, base height within 1.9 mm;
default sensor noise (``SensorNoise.default()``: BMI088 IMU, 14-bit encoders, 0.074 rad/s
joint-velocity noise; seeds 0, 3, 7), base-velocity RMS 9.0 mm/s per axis at most (max 23 mm/s),
roll/pitch RMS 2.1 mrad and max 3.6 mrad (the gyro bias of seed 3 before the bias integrator has
converged), base height within 2 mm. The tests allow about 1.5 to 2x those figures.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flatslip.core.conventions import euler_zyx_from_quat, quat_from_euler_zyx
from flatslip.core.errors import InvalidInputError
from flatslip.core.types import Measurement, RobotState
from flatslip.plugins.estimators.kinematic_kf import KinematicKF

DURATION = 3.0


@pytest.fixture(scope="module")
def recording():
    """(initial state, sensor-only measurements, true states, simulator contact flags)."""
    from flatslip.core.control.controller import build_controller
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.session import DEFAULTS, build_stack, initial_state
    from flatslip.models import load_robot

    robot = load_robot()
    sc = load_scenario("fixed-speed")
    c = build_stack(dict(DEFAULTS), robot)
    ctrl = build_controller(robot, c["stance_planner"], c["foothold_planner"], c["mpc"], c["wbc"], sc.command)
    backend, truth_estimator = c["backend"], c["estimator"]
    s0 = initial_state(robot, sc.command(0.0))
    backend.reset(s0)
    m = backend.measure()
    ctrl.reset(truth_estimator.update(m))
    sensed, truth, contact = [], [], []

    def keep(m):
        sensed.append(Measurement(t=m.t, true_state=None, contact=None, imu_gyro=m.imu_gyro, imu_accel=m.imu_accel,
                                  joint_pos=m.joint_pos, joint_vel=m.joint_vel,
                                  expected_contact=ctrl.expected_contact))
        truth.append(m.true_state)
        contact.append(np.asarray(m.contact.in_contact, bool))

    keep(m)
    try:
        for _ in range(round(DURATION / 0.002)):
            tau = ctrl.tick(truth_estimator.update(m))
            backend.step(tau, 2)
            m = backend.measure()
            keep(m)
    finally:
        backend.close()
    return s0, sensed, truth, np.array(contact)


def _replay(estimator, measurements):
    estimator.reset(measurements[0])
    return [estimator.update(m) for m in measurements]


def _errors(estimates, truth, start: float = 0.0) -> dict:
    keep = [k for k, s in enumerate(truth) if s.t >= start]
    v = np.array([estimates[k].state.base_lin_vel - truth[k].base_lin_vel for k in keep])
    e = np.array([euler_zyx_from_quat(estimates[k].state.base_quat) - euler_zyx_from_quat(truth[k].base_quat)
                  for k in keep])
    z = np.array([estimates[k].state.base_pos[2] - truth[k].base_pos[2] for k in keep])
    return {"v_rms": np.sqrt(np.mean(v ** 2, axis=0)), "v_max": np.abs(v).max(axis=0),
            "rp_max": np.abs(e[:, :2]).max(axis=0), "rp_rms": np.sqrt(np.mean(e[:, :2] ** 2, axis=0)),
            "z_max": float(np.abs(z).max())}


def _noisy(measurements, noise, seed=0):
    from flatslip.core.runtime.sensors import SensorModel

    model = SensorModel(noise, seed=seed)
    return [model.apply(m) for m in measurements]


def test_noise_off_tracks_the_truth_on_recorded_motion(recording):
    s0, sensed, truth, contact = recording
    est = _replay(KinematicKF(initial_state=s0), sensed)
    err = _errors(est, truth)
    assert np.all(err["v_rms"] < 0.012), err
    assert np.all(err["v_max"] < 0.04), err  # the touchdown transients
    assert np.all(err["rp_max"] < 0.003), err
    assert err["z_max"] < 0.003, err
    flags = np.array([e.contact for e in est])
    # Contact flags from expected contact and kinematics agree with the simulator's but for
    # about a tick at each touchdown and lift-off.
    assert np.mean(np.all(flags == contact, axis=1)) > 0.97
    assert flags.any(axis=0).all()  # both feet had stances


def test_default_noise_stays_within_documented_bounds(recording):
    from flatslip.core.runtime.sensors import SensorNoise

    s0, sensed, truth, _ = recording
    est = _replay(KinematicKF(initial_state=s0), _noisy(sensed, SensorNoise.default(), seed=3))
    err = _errors(est, truth)
    assert np.all(err["v_rms"] < 0.015), err
    assert np.all(err["v_max"] < 0.04), err
    assert np.all(err["rp_rms"] < 0.004), err
    assert np.all(err["rp_max"] < 0.006), err
    assert err["z_max"] < 0.004, err


def test_noise_off_converges_from_a_wrong_start(recording):
    """Started 0.2 m/s, 1 cm and 30 mrad of roll and pitch off the truth, the filter converges:
    velocity and height through the stance legs, roll and pitch through the tilt correction
    (time constant 1 / tilt_gain = 1.4 s on the stride average)."""
    s0, sensed, truth, _ = recording
    wrong = dataclasses.replace(s0, base_pos=s0.base_pos + [0.0, 0.0, 0.01],
                                base_lin_vel=s0.base_lin_vel + [0.2, -0.2, 0.0],
                                base_quat=quat_from_euler_zyx(euler_zyx_from_quat(s0.base_quat) + [0.03, -0.03, 0.0]))
    est = _replay(KinematicKF(initial_state=wrong), sensed)
    early = _errors(est[:5], truth[:5])
    assert early["rp_max"].min() > 0.025 and early["v_max"][:2].min() > 0.15  # it did start wrong
    late = _errors(est, truth, start=DURATION - 0.5)
    assert np.all(late["v_rms"] < 0.02), late
    assert np.all(late["rp_max"] < 0.01), late  # measured 2.5 and 5.2 mrad: 39 mrad decays as e^(-t / 1.4 s)
    assert late["z_max"] < 0.004, late
    final = _errors(est, truth, start=DURATION - 0.1)
    mid = _errors(est, truth, start=1.0)
    assert np.all(final["rp_max"] < mid["rp_max"]), (mid, final)


def test_runs_on_sensor_readings_alone(recording):
    """The stream has no true_state and no contact; the same stream with a poisoned true_state
    and contact reading (NaN, inverted flags) gives bit-identical estimates: the filter never
    reads simulator internals after reset."""
    from flatslip.core.types import ContactReading

    s0, sensed, _, _ = recording
    assert all(m.true_state is None and m.contact is None for m in sensed)
    part = sensed[:400]
    clean = _replay(KinematicKF(initial_state=s0), part)
    nan_state = RobotState(t=0.0, base_pos=np.full(3, np.nan), base_quat=np.full(4, np.nan),
                           base_lin_vel=np.full(3, np.nan), base_ang_vel=np.full(3, np.nan),
                           q=np.full(6, np.nan), qd=np.full(6, np.nan))
    bad_contact = ContactReading(np.array([True, True]), np.full((2, 3), np.nan), np.full(2, 1e6))
    poisoned = [dataclasses.replace(m, true_state=nan_state, contact=bad_contact) for m in part]
    dirty = _replay(KinematicKF(initial_state=s0), poisoned)
    for a, b in zip(clean, dirty):
        assert np.array_equal(a.state.base_pos, b.state.base_pos)
        assert np.array_equal(a.state.base_lin_vel, b.state.base_lin_vel)
        assert np.array_equal(a.state.base_quat, b.state.base_quat)
        assert np.array_equal(a.contact, b.contact)


def test_reset_needs_a_known_start_and_sensor_fields(recording):
    s0, sensed, _, _ = recording
    with pytest.raises(InvalidInputError, match="known start state"):
        KinematicKF().reset(sensed[0])
    with pytest.raises(InvalidInputError, match="imu_gyro"):
        KinematicKF(initial_state=s0).reset(dataclasses.replace(sensed[0], imu_gyro=None))
    est = KinematicKF(initial_state=s0)
    est.reset(sensed[0])
    with pytest.raises(InvalidInputError, match="joint_vel"):
        est.update(dataclasses.replace(sensed[1], joint_vel=np.zeros(5)))
    with pytest.raises(InvalidInputError, match="before the previous"):
        est.update(sensed[5])
        est.update(sensed[4])
    with pytest.raises(InvalidInputError, match="tilt_gain"):
        KinematicKF(tilt_gain=-1.0)
    for ground in (float("nan"), "0.0"):
        with pytest.raises(InvalidInputError, match="ground_height must be a finite number"):
            KinematicKF(ground_height=ground)
    with pytest.raises(InvalidInputError, match="initial_state"):
        KinematicKF(initial_state={"base_pos": [0, 0, 0.4]})


def test_controller_expected_contact(recording):
    """RunningController.expected_contact: no foot before the first tick (the run starts in
    flight), never both feet, True only while the simulator has that foot down or within the
    few ticks after it lifts (the controller releases it at the planned lift-off), and set
    during every stance of the simulator."""
    _, sensed, _, contact = recording
    expected = np.array([m.expected_contact for m in sensed])
    assert expected.dtype == bool and expected.shape == contact.shape
    assert not expected[0].any()
    assert not np.any(expected.all(axis=1))
    for i in range(2):
        down = np.convolve(contact[:, i], np.ones(21), mode="full")[: len(contact)] > 0  # or lifted < 40 ms ago
        assert not np.any(expected[:, i] & ~down)
        starts = np.flatnonzero(np.diff(contact[:, i].astype(int)) == 1) + 1
        assert len(starts) >= 4
        for k in starts:
            assert expected[k:k + 20, i].any()


def test_touchdown_comes_from_kinematics_not_from_expected_contact(recording):
    """expected_contact never announces a touchdown (the organizer needs the estimate first):
    with every expected_contact False the filter still lands both feet, from their heights and
    the impact, within a tick or two of the simulator; without expected_contact at all the
    stances end at the unloading."""
    s0, sensed, _, contact = recording
    n = 600
    for expected in (np.zeros(2, bool), None):
        stream = [dataclasses.replace(m, expected_contact=expected) for m in sensed[:n]]
        flags = np.array([e.contact for e in _replay(KinematicKF(initial_state=s0), stream)])
        # A touchdown is a contact that carries the robot: the simulator's one-tick contacts
        # (a trailing foot grazing the ground just after its lift-off, as in the first stride
        # since the heading commands) are not touchdowns, and the filter rightly ignores them.
        lasting = contact[:n] & (np.roll(contact[:n], -1, axis=0) | np.roll(contact[:n], 1, axis=0))
        true_td = np.flatnonzero(np.diff(lasting.any(axis=1).astype(int)) == 1) + 1
        est_td = np.flatnonzero(np.diff(flags.any(axis=1).astype(int)) == 1) + 1
        assert len(true_td) >= 3 and len(est_td) == len(true_td), (true_td, est_td)
        assert np.abs(est_td - true_td).max() <= 2, (true_td, est_td)
    # With expected_contact False throughout, no stance is confirmed by the controller: each
    # detected touchdown is released after confirm_time.
    stream = [dataclasses.replace(m, expected_contact=np.zeros(2, bool)) for m in sensed[:n]]
    flags = np.array([e.contact for e in _replay(KinematicKF(initial_state=s0, confirm_time=0.05), stream)])
    run = max(len(r) for r in "".join("1" if f else "0" for f in flags.any(axis=1)).split("0"))
    assert run * 0.002 <= 0.05 + 0.004


# -- closed loop -----------------------------------------------------------------------------
SCENARIOS = ("fixed-speed", "speed-steps", "speed-ramp", "push-vertical", "push-lateral")
BACKENDS = ("mujoco", "pybullet")
_RUNS: dict = {}


@pytest.fixture(scope="module")
def closed_loop():
    """One run per (backend, scenario) with kinematic_kf and default sensor noise, cached."""

    def get(backend: str, scenario: str):
        key = (backend, scenario)
        if key not in _RUNS:
            from flatslip.core.runtime.runner import Perturbations
            from flatslip.core.runtime.scenarios import load_scenario
            from flatslip.core.runtime.sensors import SensorNoise
            from flatslip.core.runtime.session import run_scenario

            _RUNS[key] = run_scenario(load_scenario(scenario), {"backend": backend, "estimator": "kinematic_kf"},
                                      plots=False, perturbations=Perturbations(sensor_noise=SensorNoise.default()))
        return _RUNS[key]

    yield get
    _RUNS.clear()


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_closed_loop_on_estimated_states(closed_loop, backend, scenario):
    status, metrics, log = closed_loop(backend, scenario)
    failed = [c for c in metrics["criteria"] if not c["passed"]]
    assert status == 0 and metrics["passed"], (metrics.get("fall_reason"), failed, metrics.get("error"))
    assert metrics["plugins"]["estimator"] == "kinematic_kf"
    assert metrics["sensor_noise"] is not None and metrics["sensor_noise"]["gyro_noise_density"] > 0
    err = metrics["estimation_error"]
    # Bounds of the controller's view over the whole run (measured in docs/results/kinematic_kf,
    # default noise, seed 0: base velocity RMS 0.008-0.021 m/s, CoM height max <= 3.2 mm, roll/pitch
    # max <= 4.4 mrad on the ten runs).
    assert err["base_velocity_rms_mps"] < 0.03, err
    assert err["com_height_max_m"] < 0.008, err
    assert err["roll_max_rad"] < 0.01 and err["pitch_max_rad"] < 0.01, err
    assert err["contact_agreement"] > 0.97, err
    # The controller saw the estimate, not the truth (a base velocity against the CoM velocity
    # differs for any estimator; against the true base velocity ground_truth gives ~1e-15 m/s).
    assert err["base_velocity_max_mps"] > 1e-4, err
    assert np.abs(log["est_base_quat"] - log["base_quat"]).max() > 0.0


def test_the_imu_feels_a_push():
    """In a closed-loop run, a push shows in the accelerometer reading of the tick it came in
    (the backends apply it as a velocity jump between physics steps and their measure() adds
    it, Backend._feel_impulse): integrated over the tick, the reading's change is J / m in the
    world frame, on both backends."""
    from flatslip.core.control.controller import build_controller
    from flatslip.core.conventions import quat_to_matrix
    from flatslip.core.runtime.runner import Push, simulate
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.session import DEFAULTS, build_stack, initial_state
    from flatslip.models import load_robot
    from flatslip.plugins.estimators.ground_truth import GroundTruthEstimator

    class Recorder(GroundTruthEstimator):
        def update(self, measurement):
            seen.append(measurement)
            return super().update(measurement)

    robot = load_robot()
    sc = load_scenario("fixed-speed")
    J = np.array([1.0, 6.5, -2.0])
    for backend_name in BACKENDS:
        seen: list = []
        c = build_stack({**DEFAULTS, "backend": backend_name}, robot)
        ctrl = build_controller(robot, c["stance_planner"], c["foothold_planner"], c["mpc"], c["wbc"], sc.command)
        try:
            result = simulate(c["backend"], Recorder(), ctrl, initial_state(robot, sc.command(0.0)), 0.03,
                              pushes=[Push(time=0.01, impulse=J)])
        finally:
            c["backend"].close()
        t_push = result.log.pushes[0][0]
        k = next(i for i, m in enumerate(seen) if m.t > t_push + 1e-9)
        world = [quat_to_matrix(m.true_state.base_quat) @ m.imu_accel * m.imu_interval for m in seen[k - 1:k + 2]]
        # Minus the flight's own specific force (the swing legs' reaction, which changes by a
        # few m/s² in a tick as the controller reacts to the push: 0.011 m/s over the tick).
        felt = world[1] - 0.5 * (world[0] + world[2])
        np.testing.assert_allclose(felt, J / robot.total_mass, atol=0.02)
        assert np.linalg.norm(world[0]) < 0.05 and np.linalg.norm(world[2]) < 0.05  # only that tick
        np.testing.assert_allclose(seen[k].imu_delta_velocity, world[1], atol=0.02)


def test_estimation_error_and_figure(recording, tmp_path):
    """metrics.estimation_error on a log whose estimate is the truth with a known error: 0.1 m/s
    on the base's forward velocity and 10 mrad of roll; and the estimation figure."""
    from flatslip.core.analysis.metrics import compute_metrics, estimation_error
    from flatslip.core.analysis.plots import plot_estimation
    from flatslip.core.numerics.robot_dynamics import RobotDynamics
    from flatslip.models import load_robot

    _, _, truth, contact = recording
    truth, contact = truth[:300], contact[:300]
    dyn = RobotDynamics(load_robot())
    com = np.array([np.concatenate(dyn.com_state(s)) for s in truth])
    log = {"t": np.array([s.t for s in truth]), "com_pos": com[:, :3], "com_vel": com[:, 3:],
           "base_pos": np.array([s.base_pos for s in truth]), "base_quat": np.array([s.base_quat for s in truth]),
           "base_omega": np.array([s.base_ang_vel for s in truth]), "q": np.array([s.q for s in truth]),
           "qd": np.array([s.qd for s in truth]), "contact": contact, "cmd_vx": np.full(len(truth), 0.6),
           "phase": np.zeros(len(truth), int)}
    exact = {"est_base_pos": log["base_pos"], "est_base_quat": log["base_quat"],
             "est_base_lin_vel": np.array([s.base_lin_vel for s in truth]), "est_base_ang_vel": log["base_omega"],
             "est_q": log["q"], "est_qd": log["qd"], "est_contact": contact}
    zero = estimation_error({**log, **exact})
    assert zero["base_velocity_max_mps"] < 1e-9 and zero["com_height_max_m"] < 1e-12
    assert zero["roll_max_rad"] < 1e-9 and zero["contact_agreement"] == 1.0
    rolled = np.array([quat_from_euler_zyx(euler_zyx_from_quat(q) + [0.01, 0.0, 0.0]) for q in log["base_quat"]])
    off = {**exact, "est_base_lin_vel": exact["est_base_lin_vel"] + [0.1, 0.0, 0.0], "est_base_quat": rolled,
           "est_contact": ~contact}
    err = estimation_error({**log, **off})
    assert err["base_velocity_rms_mps"] == pytest.approx(0.1, abs=1e-9)
    assert err["base_velocity_rms_xyz_mps"][0] == pytest.approx(0.1, abs=1e-9)
    assert err["roll_max_rad"] == pytest.approx(0.01, abs=1e-6) and err["pitch_max_rad"] < 1e-6
    assert err["contact_agreement"] == 0.0
    # The CoM velocity error adds the rotated legs' share to the 0.1 m/s (small), the height
    # the roll's lowering of the CoM (mm).
    assert 0.09 < err["com_velocity_rms_mps"] < 0.11 and 0 < err["com_height_max_m"] < 0.005
    assert "estimation_error" in compute_metrics({**log, **off}, apex=0.41)
    assert "estimation_error" not in compute_metrics(log, apex=0.41)
    assert "estimation_error" not in compute_metrics({**log, **off}, apex=0.41, estimation=False)
    path = plot_estimation({**log, **off}, tmp_path / "estimation.png", title="test")
    assert path.stat().st_size > 10_000
    with pytest.raises(InvalidInputError, match="est_base_pos"):
        estimation_error(log)


def test_ground_truth_rejects_a_sensor_only_stream_with_a_clear_error():
    from flatslip.core.errors import InvalidInputError
    from flatslip.core.types import Measurement
    from flatslip.plugins.estimators.ground_truth import GroundTruthEstimator

    m = Measurement(0.0, None, None, imu_gyro=np.zeros(3), imu_accel=np.array([0.0, 0.0, 9.81]),
                    joint_pos=np.zeros(6), joint_vel=np.zeros(6))
    with pytest.raises(InvalidInputError, match="sensor-only.*kinematic_kf"):
        GroundTruthEstimator().update(m)


def test_a_payload_is_not_counted_as_estimation_error():
    """With 2.5 kg on the base the simulated CoM is not the nominal model's; the error of a
    ground-truth run (estimate = truth) must still be zero: the true base velocity comes from
    the log's base_vel and the true CoM through the same model as the estimated one (before,
    the nominal-model reconstruction reported a 7 mm/s RMS "error")."""
    from flatslip.core.runtime.runner import Perturbations
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.session import run_scenario

    scenario = load_scenario("fixed-speed").with_overrides(duration=1.0)
    status, metrics, log = run_scenario(scenario, {}, plots=False, perturbations=Perturbations(payload_mass=2.5))
    assert status == 0 and "base_vel" in log
    err = metrics["estimation_error"]
    assert err["base_velocity_max_mps"] < 1e-9 and err["com_velocity_max_mps"] < 1e-9
    assert err["com_height_max_m"] < 1e-9
