"""The simulator step, the measurement and the runner's fast paths give the numbers of the plain
code they replace (issue 15): exact equality, since each keeps the same arithmetic."""

from __future__ import annotations

import numpy as np
import pytest

from flatslip.core.types import ContactReading, EstimatedState, Measurement, RobotState, maker


def _state(rng) -> RobotState:
    quat = rng.normal(size=4)
    return RobotState(t=float(rng.uniform(0, 5)), base_pos=rng.normal(size=3), base_quat=quat / np.linalg.norm(quat),
                      base_lin_vel=rng.normal(size=3), base_ang_vel=rng.normal(size=3) * 3,
                      q=rng.normal(size=6), qd=rng.normal(size=6))


def test_maker_is_the_constructor():
    """types.maker(cls)(**fields) is the object cls(**fields) is: same class, same field objects,
    still frozen."""
    rng = np.random.default_rng(0)
    s = _state(rng)
    values = {k: getattr(s, k) for k in vars(s)}
    fast, slow = maker(RobotState)(**values), RobotState(**values)
    assert type(fast) is RobotState and fast.__dict__.keys() == slow.__dict__.keys()
    assert all(getattr(fast, k) is getattr(slow, k) for k in values)
    with pytest.raises(AttributeError):
        fast.t = 1.0
    reading = maker(ContactReading)(in_contact=np.zeros(2, bool), forces=np.zeros((2, 3)),
                                    max_normal_force=np.zeros(2), other_ground_contact=True)
    assert reading.other_ground_contact is True and reading == reading
    est = maker(EstimatedState)(t=1.0, state=fast, contact=np.ones(2, bool))
    assert est.state is fast and type(est) is EstimatedState


def test_ndarray_dot_is_matmul_bit_for_bit():
    """The backends' ndarray.dot is @'s product: a 3x3 (as the IMU site matrix is stored, and
    transposed) times a 3-vector, and masses (13,) times link points (13, 3)."""
    rng = np.random.default_rng(1)
    for _ in range(3000):
        m, a = rng.normal(size=9).reshape(3, 3), rng.normal(size=3) * 10
        assert m.dot(a).tolist() == (m @ a).tolist()
        assert m.T.dot(a).tolist() == (m.T @ a).tolist()
        w, p = rng.uniform(0.05, 7.0, 13), rng.normal(size=(13, 3))
        assert w.dot(p).tolist() == (w @ p).tolist()


def test_ideal_sensors_owe_their_draws_and_the_noisy_stream_is_unchanged():
    """A SensorModel that is ideal for a while and then noisy reports, from then on, exactly what
    a model noisy from the start reports (the owed normals are drawn first)."""
    from dataclasses import replace

    from flatslip.core.runtime.sensors import SensorModel, SensorNoise

    noisy = replace(SensorNoise.default(), gyro_bias_sigma=0.0, accel_bias_sigma=0.0)  # the same (zero) biases
    rng = np.random.default_rng(2)
    measurements = []
    for k in range(12):
        s = replace(_state(rng), t=0.002 * k)
        contact = ContactReading(in_contact=np.zeros(2, bool), forces=np.zeros((2, 3)), max_normal_force=np.zeros(2))
        measurements.append(Measurement(t=s.t, true_state=s, contact=contact, imu_gyro=rng.normal(size=3),
                                        imu_accel=rng.normal(size=3), joint_pos=rng.normal(size=6),
                                        joint_vel=rng.normal(size=6)))
    always, switched = SensorModel(noisy, seed=7), SensorModel(SensorNoise.off(), seed=7)
    for k, m in enumerate(measurements):
        if k == 5:
            switched.noise = noisy
        a, b = always.apply(m), switched.apply(m)
        if k < 5:
            assert b.imu_gyro is m.imu_gyro and b.joint_pos is m.joint_pos  # ideal: passed through
        else:
            for name in ("imu_gyro", "imu_accel", "joint_pos", "joint_vel"):
                np.testing.assert_array_equal(getattr(b, name), getattr(a, name))


def test_mujoco_contact_reader_reads_what_the_wrapper_reads():
    """The MuJoCo backend's reader of d.contact's memory (bound once) gives, at every contact
    reading (after each physics step) of a drop, a landing and a fall onto other links, the
    frames, geoms and efc addresses of the contacts as a fresh d.contact wrapper gives them, and
    the forces of the wrapper's reading."""
    pytest.importorskip("mujoco")
    from flatslip.backends.mujoco_backend import MujocoBackend
    from flatslip.models import load_robot

    robot = load_robot()
    backend = MujocoBackend(robot)
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height + 0.05], q=robot.nominal_q,
                                  base_quat=[0.98, 0.0, 0.2, 0.0]))
    seen = [0]
    read = backend._read_contacts

    def checked_read():
        d = backend.d
        n = d.ncon
        if n:
            reader = backend._contact_reader or backend._bind_contact_reader()
            assert reader  # the shipped MuJoCo's layout is the one the reader knows
            con = d.contact
            want = [(*f, g1, g2, a) for f, (g1, g2), a in zip(con.frame.tolist(), con.geom.tolist(),
                                                               con.efc_address.tolist())]
            assert list(reader[0](reader[1][:n * reader[2]])) == want
            seen[0] = max(seen[0], n)
            # The wrapper's reading (the reader switched off) gives the same forces.
            backend._contact_reader = ()
            read()
            forces, other = list(backend._contacts._f), backend._contacts.other_ground_contact
            backend._contact_reader = reader
        read()
        if n:
            assert backend._contacts._f == forces and backend._contacts.other_ground_contact == other

    backend._read_contacts = checked_read
    tau = np.zeros(6)
    for _ in range(450):
        backend.step(tau, 2)
    assert seen[0] >= 2  # both feet (and more) were on the ground at once
    del backend._read_contacts
    import pickle

    # The reader (a view of d's memory) stays out of a pickle: the copy binds its own.
    copy = pickle.loads(pickle.dumps(backend))
    assert backend._contact_reader and copy._contact_reader is None
    # And the copy's views are of its own MjData: it steps on as the original does, bit for bit.
    for b in (backend, copy):
        b.step(np.full(6, 0.5), 3)
    got, want = copy.measure(), backend.measure()
    for name in ("base_pos", "base_quat", "base_lin_vel", "base_ang_vel", "q", "qd"):
        assert getattr(copy.get_state(), name).tobytes() == getattr(want.true_state, name).tobytes()
        assert getattr(got.true_state, name).tobytes() == getattr(want.true_state, name).tobytes()
    assert copy.com()[0].tobytes() == backend.com()[0].tobytes()


def test_pybullet_state_floats_match_the_array_code():
    """PyBulletBackend.get_state's scalar arithmetic gives the bits of the array code it replaced
    (link pose from the inertial frame, v_com + ω × offset), for a base CoM off its origin."""
    pytest.importorskip("pybullet")
    from flatslip.backends.pybullet_backend import PyBulletBackend, _cross, _qmul_xyzw, _rotate_xyzw
    from flatslip.core.conventions import quat_xyzw_to_wxyz
    from flatslip.models import load_robot

    robot = load_robot()
    backend = PyBulletBackend(robot)
    rng = np.random.default_rng(4)
    try:
        for _ in range(20):
            backend.reset(replace_q(_state(rng), robot))
            backend.step(rng.uniform(-5, 5, 6), 2)
            offset_local = rng.normal(size=3) * 0.05  # as if the base CoM were off its origin
            backend._local_offset, backend._local_offset_f = offset_local, tuple(offset_local.tolist())
            pos_i, orn_i = backend._base_pose()
            offset = -_rotate_xyzw(orn_i, offset_local)
            v_com, omega = backend._base_twist()
            s = backend.get_state()
            np.testing.assert_array_equal(s.base_pos, np.asarray(pos_i) + offset)
            np.testing.assert_array_equal(s.base_quat, quat_xyzw_to_wxyz(_qmul_xyzw(orn_i, backend._local_orn_conj)))
            np.testing.assert_array_equal(s.base_lin_vel, np.asarray(v_com) + _cross(np.asarray(omega), offset))
            np.testing.assert_array_equal(s.base_ang_vel, np.asarray(omega))
    finally:
        backend.close()


def replace_q(state: RobotState, robot) -> RobotState:
    """``state`` standing clear of the ground with the nominal joints (a valid reset)."""
    from dataclasses import replace

    return replace(state, base_pos=np.array([0.0, 0.0, 1.0]), q=np.asarray(robot.nominal_q, float))


def test_runner_still_refuses_a_passed_through_state_with_a_bad_contact():
    """The runner's shortcut for an estimate that passes the simulator's checked state through
    still checks the estimate's shapes: a contact of the wrong shape ends the run."""
    pytest.importorskip("mujoco")
    from flatslip.backends.mujoco_backend import MujocoBackend
    from flatslip.core.interfaces import StateEstimator
    from flatslip.core.runtime.runner import simulate
    from flatslip.models import load_robot

    class Bad(StateEstimator):
        def __init__(self):
            self.calls = 0

        def update(self, m):
            self.calls += 1
            contact = np.zeros(2, bool) if self.calls < 3 else np.zeros(3, bool)
            return EstimatedState(t=m.t, state=m.true_state, contact=contact)

    class Still:
        phase, expected_contact, command_speed, timings = 0, None, 0.0, {}

        def reset(self, estimate):
            pass

        def tick(self, estimate):
            return np.zeros(6)

        def drain_faults(self):
            return []

    robot = load_robot()
    backend = MujocoBackend(robot)
    state = RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height], q=robot.nominal_q)
    result = simulate(backend, Bad(), Still(), state, 0.05, stop_on_fall=False)
    fatal = result.fatal_event
    assert fatal is not None and fatal.layer == "estimator" and fatal.kind == "bad_shape"
    assert len(result.log.t) == 2  # the first two estimates were fine, the third was refused


def test_foot_flags_is_a_fresh_np_array_of_the_two_flags():
    from flatslip.core.types import foot_flags

    for left in (False, True):
        for right in (False, True):
            got = foot_flags(left, right)
            want = np.array((left, right))
            assert got.dtype == want.dtype and got.shape == (2,)
            np.testing.assert_array_equal(got, want)
            got[:] = (not left, not right)  # writable, and a copy: the next call is unchanged
            np.testing.assert_array_equal(foot_flags(left, right), want)


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_mujoco_split_step_is_mj_step_bit_for_bit(integrator):
    """MujocoBackend.step's mj_step2 ... mj_step1 halves give, through a drop, a landing, a push,
    a friction change and a held base, the bits of plain mj_step on a twin MjData followed by the
    lazy kinematics the backend used before (state, feet, CoM, gyro, accelerometer); a model with
    RK4 (which mj_step2 would integrate with Euler) steps with mj_step itself."""
    mujoco = pytest.importorskip("mujoco")
    from flatslip.backends.mujoco_backend import MujocoBackend
    from flatslip.models import load_robot

    robot = load_robot()
    backend = MujocoBackend(robot)
    if integrator == "rk4":
        backend.m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        backend._bind_views()
        assert not backend._split
    else:
        assert backend._split  # the shipped model
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height + 0.03], q=robot.nominal_q,
                                  t=0.25))
    m, d = backend.m, backend.d
    twin = mujoco.MjData(m)
    twin.qpos[:], twin.qvel[:], twin.time = d.qpos, d.qvel, d.time
    mujoco.mj_forward(m, twin)
    site, gyro, accel = backend._imu_site, backend._gyro_adr, backend._accel_adr
    rng = np.random.default_rng(3)
    for k in range(240):
        if k == 60:
            J = np.array([3.0, -2.0, 1.0])
            backend.apply_base_impulse(J)
            twin.qvel[0:3] += J / backend.total_mass
        if k == 90:
            backend.set_ground_friction(0.3)  # the model is shared: the twin sees it too
        if k == 150:
            backend.hold_base(True)
            twin.qvel[0:6] = 0.0
            twin.eq_active[backend._hold_eq] = 1
        if k == 200:
            backend.hold_base(False)
            twin.eq_active[backend._hold_eq] = 0
        s = backend.get_state()
        tau = 60.0 * (np.asarray(robot.nominal_q) - s.q) - 1.0 * s.qd + rng.normal(0.0, 3.0, 6)
        n = 1 + k % 3
        backend.step(tau, n)
        twin.ctrl[:] = d.ctrl
        for _ in range(n):
            mujoco.mj_step(m, twin)
        accel_world = twin.site_xmat[site].reshape(3, 3).dot(twin.sensordata[accel:accel + 3])
        for stage in (mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_comVel, mujoco.mj_sensorVel):
            stage(m, twin)
        mujoco.mj_subtreeVel(m, twin)
        np.testing.assert_array_equal(d.qpos, twin.qpos)
        np.testing.assert_array_equal(d.qvel, twin.qvel)
        assert d.time == twin.time
        np.testing.assert_array_equal(backend.foot_positions(), twin.xpos[backend._foot_index])
        com, com_vel = backend.com()
        b = backend._base_body
        np.testing.assert_array_equal(com, twin.subtree_com[b])
        np.testing.assert_array_equal(com_vel, twin.subtree_linvel[b])
        g, a = backend.imu_reading()
        np.testing.assert_array_equal(g, twin.sensordata[gyro:gyro + 3])
        np.testing.assert_array_equal(a, twin.site_xmat[site].reshape(3, 3).T.dot(accel_world))
    backend.close()


@pytest.mark.parametrize("t0", [0.0, 1.0])
# Without the reset, a finite state beyond 1e10 is left to the runner's divergence check.
@pytest.mark.parametrize("speed, autoreset", [(2e10, True), (np.nan, True), (np.nan, False)])
def test_mujoco_bad_state_is_a_divergence(t0, speed, autoreset, tmp_path, monkeypatch):
    """A state MuJoCo's bad-state check would reset (|qvel| > 1e10, or NaN) raises SimulationError
    from step() rather than running on from the model's defaults, at t = 0 (where the reset
    leaves the time unchanged) as elsewhere; a model that disables the reset still raises on a
    non-finite state."""
    mujoco = pytest.importorskip("mujoco")
    from flatslip.backends.mujoco_backend import MujocoBackend
    from flatslip.core.errors import SimulationError
    from flatslip.models import load_robot

    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT in the working directory
    robot = load_robot()
    backend = MujocoBackend(robot)
    if not autoreset:
        backend.m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        backend._bind_views()
    state = RobotState.make(base_pos=[0.0, 0.0, 1.0], q=robot.nominal_q, t=t0)
    from dataclasses import replace

    backend.reset(replace(state, base_lin_vel=np.array([speed, 0.0, 0.0])))
    with pytest.raises(SimulationError, match="diverged"):
        backend.step(np.zeros(6), 2)
    backend.close()


def test_runlog_arrays_are_the_ticks_values():
    """RunLog.arrays() gives each tick's values under the documented keys, shapes and dtypes: NaN
    estimate rows for a tick without one, flags as bools, torques given as a list as floats, and
    the columns read as lists (log.q[-1])."""
    from flatslip.core.runtime.runner import _PER_TICK, _SHAPES, RunLog

    rng = np.random.default_rng(7)
    log = RunLog()
    rows = []
    for k in range(5):
        state = _state(rng)
        com = (rng.normal(size=3), rng.normal(size=3))
        tau = rng.normal(size=6) if k % 2 else rng.normal(size=6).tolist()  # a list is converted
        contact = np.array([k % 2 == 0, True]) if k != 3 else [1, 0]
        feet = rng.normal(size=(2, 3))
        estimate = None if k == 2 else EstimatedState(t=state.t, state=_state(rng), contact=[0, k % 2])
        log.append(state, com, tau, contact, feet, 0.1 * k, k % 3, estimate)
        rows.append((state, com, tau, contact, feet, 0.1 * k, k % 3, estimate))
    out = log.arrays()
    assert set(_PER_TICK) <= set(out)
    for k, (state, com, tau, contact, feet, vx, phase, estimate) in enumerate(rows):
        assert out["t"][k] == state.t and out["cmd_vx"][k] == vx and out["phase"][k] == phase
        for key, value in (("base_pos", state.base_pos), ("base_quat", state.base_quat),
                           ("base_omega", state.base_ang_vel), ("base_vel", state.base_lin_vel), ("q", state.q),
                           ("qd", state.qd), ("com_pos", com[0]), ("com_vel", com[1]), ("foot_pos", feet),
                           ("tau", np.asarray(tau, float)), ("contact", np.asarray(contact, bool))):
            np.testing.assert_array_equal(out[key][k], value)
        for key, attr in (("est_base_pos", "base_pos"), ("est_base_quat", "base_quat"),
                          ("est_base_lin_vel", "base_lin_vel"), ("est_base_ang_vel", "base_ang_vel"),
                          ("est_q", "q"), ("est_qd", "qd")):
            want = np.full(_SHAPES[key], np.nan) if estimate is None else getattr(estimate.state, attr)
            np.testing.assert_array_equal(out[key][k], want)
        np.testing.assert_array_equal(out["est_contact"][k], np.zeros(2, bool) if estimate is None
                                      else np.asarray(estimate.contact, bool))
    assert out["contact"].dtype == out["est_contact"].dtype == bool and out["phase"].dtype.kind == "i"
    assert out["tau"].dtype == np.float64 and out["tau"].shape == (5, 6) and out["foot_pos"].shape == (5, 2, 3)
    np.testing.assert_array_equal(log.q[-1], rows[-1][0].q)
    assert len(log.com_pos) == 5 and log.t == [r[0].t for r in rows]
    with pytest.raises(AttributeError):
        log.not_a_column  # noqa: B018
    empty = RunLog().arrays()
    assert empty["q"].shape == (0, 6) and empty["t"].shape == (0,)


def test_mujoco_measure_is_backend_measure_bit_for_bit():
    """MujocoBackend.measure's one read of MjData gives what Backend.measure (get_state,
    imu_reading, contacts) gives on a twin backend, bit for bit (the signs of zeros too), through
    a drop, a landing, a push, a friction change and a held base; com() and foot_positions()
    after it are the twin's; no two fields share memory; and a second com() is a fresh read."""
    pytest.importorskip("mujoco")
    from flatslip.backends.mujoco_backend import MujocoBackend
    from flatslip.core.interfaces import Backend
    from flatslip.models import load_robot

    robot = load_robot()
    fast, plain = MujocoBackend(robot), MujocoBackend(robot)
    state0 = RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height + 0.03], q=robot.nominal_q, t=0.25)
    fast.reset(state0)
    plain.reset(state0)

    def same(a, b, name):
        if a is None or isinstance(a, float):
            assert a == b or (a is None and b is None), name
            return
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, name
        assert a.tobytes() == b.tobytes(), name  # every bit, NaN payloads and signed zeros too

    rng = np.random.default_rng(4)
    contacts = 0
    for k in range(260):
        for backend in (fast, plain):
            if k == 80:
                backend.apply_base_impulse(np.array([3.0, -2.0, 1.0]))
            if k == 120:
                backend.set_ground_friction(0.3)
            if k == 170:
                backend.hold_base(True)
            if k == 210:
                backend.hold_base(False)
        got, want = fast.measure(), Backend.measure(plain)
        for name in ("t", "imu_delta_velocity", "imu_interval", "imu_gyro", "imu_accel", "joint_pos", "joint_vel",
                     "expected_contact"):
            same(getattr(got, name), getattr(want, name), name)
        for name in ("t", "base_pos", "base_quat", "base_lin_vel", "base_ang_vel", "q", "qd"):
            same(getattr(got.true_state, name), getattr(want.true_state, name), name)
        for name in ("in_contact", "forces", "max_normal_force"):
            same(getattr(got.contact, name), getattr(want.contact, name), name)
        assert got.contact.other_ground_contact == want.contact.other_ground_contact
        contacts += int(got.contact.in_contact.sum())
        com, com_vel = fast.com()
        feet = fast.foot_positions()
        want_com = plain.com()
        same(com, want_com[0], "com")
        same(com_vel, want_com[1], "com velocity")
        same(feet, plain.foot_positions(), "feet")
        s = got.true_state
        arrays = [s.base_pos, s.base_quat, s.base_lin_vel, s.base_ang_vel, s.q, s.qd, got.joint_pos, got.joint_vel,
                  got.imu_gyro, got.imu_accel, got.imu_delta_velocity, com, com_vel, feet]
        assert not any(np.shares_memory(a, b) for i, a in enumerate(arrays) for b in arrays[i + 1:])
        again = fast.com()
        assert again[0] is not com and not np.shares_memory(again[0], com)
        same(again[0], com, "com read again")
        tau = 60.0 * (np.asarray(robot.nominal_q) - s.q) - 1.0 * s.qd + rng.normal(0.0, 3.0, 6)
        fast.step(tau, 2)
        plain.step(tau, 2)
    assert contacts > 100  # it landed and ran on its feet for a while
    fast.close()
    plain.close()


def test_mujoco_step_writes_np_clip_over_the_gear_into_ctrl():
    """MujocoBackend.step's controls on Python floats are np.clip(tau, -limit, limit) / gear bit for
    bit: inside, beyond and at the limits, and for signed zeros."""
    pytest.importorskip("mujoco")
    from flatslip.backends.mujoco_backend import MujocoBackend
    from flatslip.models import load_robot

    robot = load_robot()
    backend = MujocoBackend(robot)
    assert backend._ctrl_in_order  # the shipped model: the float path
    limit = np.asarray(robot.torque_limits, float)
    rng = np.random.default_rng(5)
    cases = [rng.normal(0.0, 1.5, 6) * limit for _ in range(200)]
    cases += [limit.copy(), -limit, np.zeros(6), -np.zeros(6), np.nextafter(limit, np.inf), 1e300 * np.ones(6)]
    for tau in cases:
        backend.reset(RobotState.make(base_pos=[0.0, 0.0, 1.0], q=robot.nominal_q))
        backend.step(tau, 1)
        want = np.divide(np.clip(tau, -limit, limit), backend._gear)
        assert backend.d.ctrl.tobytes() == want.tobytes()
    backend.close()
