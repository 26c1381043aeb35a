"""The simulation loop on a scripted backend and controller: every runner feature measured
exactly (actuation delay, expected contact, sensor and state noise, phase-timed pushes, the
estimated-state log, timings, flushes, events)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.runner import (
    STATE_NOISE_SIGMA,
    Perturbations,
    Push,
    RunEvent,
    check_divergence,
    simulate,
)
from flatslip.core.types import ContactReading, EstimatedState, Measurement, RobotState

DT = 0.001  # physics step of the fake backend, s


class FakeBackend:
    """A backend whose state does not move, except what the test scripts: it records the
    torques and impulses it receives and reports IMU/encoder fields."""

    dt = DT

    def __init__(self):
        self.tau_steps: list[np.ndarray] = []
        self.impulses: list[tuple[float, np.ndarray]] = []
        self.corrupt_at: float | None = None
        self.corrupt = None

    def reset(self, state: RobotState) -> None:
        self.state = state
        self.t = 0.0

    def get_state(self) -> RobotState:
        return replace(self.state, t=self.t)

    def contacts(self) -> ContactReading:
        return ContactReading(np.zeros(2, bool), np.zeros((2, 3)), np.zeros(2))

    def measure(self) -> Measurement:
        state = self.get_state()
        if self.corrupt_at is not None and self.t >= self.corrupt_at - 1e-9:
            state = self.corrupt(state)
        return Measurement(t=self.t, true_state=state, contact=self.contacts(), imu_gyro=np.zeros(3),
                           imu_accel=np.array([0.0, 0.0, 9.81]), joint_pos=np.asarray(state.q, float).copy(),
                           joint_vel=np.zeros(6))

    def step(self, tau, n: int = 1) -> None:
        for _ in range(n):
            self.tau_steps.append(np.asarray(tau, float).copy())
            self.t = round(self.t + DT, 9)

    def com(self):
        return np.asarray(self.state.base_pos, float), np.zeros(3)

    def foot_positions(self):
        return np.zeros((2, 3))

    def apply_base_impulse(self, impulse) -> None:
        self.impulses.append((self.t, np.asarray(impulse, float)))


class RecordingEstimator:
    """Ground truth, remembering every measurement it was given."""

    def __init__(self):
        self.seen: list[Measurement] = []

    def reset(self, measurement: Measurement) -> None:
        self.seen.clear()

    def update(self, measurement: Measurement) -> EstimatedState:
        self.seen.append(measurement)
        return EstimatedState(measurement.t, measurement.true_state, np.array([True, False]))


class ScriptedController:
    """Torque k·[1, 0, 0, 0, 0, 0] at tick k; phase from a script of (kind, duration) phases."""

    def __init__(self, phases=(("flight", 1.0),)):
        self.k = 0
        self.script = list(phases)
        self.estimates: list[EstimatedState] = []
        self._phase = 0
        self._t = 0.0

    def reset(self, estimate):
        self.k = 0

    def _phase_at(self, t: float) -> int:
        t0, side = 0.0, 1
        for kind, duration in self.script:
            if t < t0 + duration - 1e-9:
                return 0 if kind == "flight" else side
            if kind == "stance":
                side = 3 - side
            t0 += duration
        return 0

    def tick(self, estimate):
        self.estimates.append(estimate)
        self._t = estimate.t
        self._phase = self._phase_at(estimate.t)
        tau = np.zeros(6)
        tau[0] = self.k
        self.k += 1
        return tau

    @property
    def phase(self):
        return self._phase

    @property
    def expected_contact(self):
        return np.array([self._phase == 1, self._phase == 2])

    @property
    def command_speed(self):
        return 0.5

    def drain_faults(self):
        return []

    @property
    def timings(self):
        return {"wbc": []}


def state0():
    return RobotState.make(base_pos=[0.0, 0.0, 1.0], q=np.full(6, 0.1))


def run(controller=None, duration=0.1, **kwargs):
    backend, estimator = FakeBackend(), RecordingEstimator()
    controller = controller or ScriptedController()
    result = simulate(backend, estimator, controller, state0(), duration, **kwargs)
    return result, backend, estimator, controller


def test_actuation_delay_applies_torques_whole_ticks_later_with_zeros_first():
    result, backend, _, _ = run(perturbations=Perturbations(actuation_delay=0.006))  # 3 ticks of 2 ms
    tau = result.log.arrays()["tau"][:, 0]
    np.testing.assert_array_equal(tau, np.maximum(np.arange(len(tau)) - 3, 0))
    # Each torque is held for the tick's two physics steps.
    np.testing.assert_array_equal(np.asarray(backend.tau_steps)[::2, 0], tau)
    no_delay, _, _, _ = run()
    np.testing.assert_array_equal(no_delay.log.arrays()["tau"][:, 0], np.arange(len(tau)))


def test_an_actuation_delay_changed_by_rounding_is_an_event():
    # Half a 2 ms tick rounds to no delay at all: the run says so instead of looking delayed.
    result, _, _, _ = run(perturbations=Perturbations(actuation_delay=0.0009))
    np.testing.assert_array_equal(result.log.arrays()["tau"][:, 0], np.arange(len(result.log.t)))
    (event,) = result.events
    assert (event.layer, event.kind, event.fatal) == ("runner", "perturbation_rounded", False)
    assert "0.0009 s applied as 0 control tick(s)" in event.message
    exact, _, _, _ = run(perturbations=Perturbations(actuation_delay=0.006))
    assert exact.events == []


class FakeBackendTakingExpected(FakeBackend):
    """FakeBackend with Backend.measure's ``expected_contact`` parameter (the runner passes the
    controller's expectation to it instead of copying the measurement to add it)."""

    def __init__(self):
        super().__init__()
        self.given = []

    def measure(self, expected_contact=None) -> Measurement:
        self.given.append(expected_contact)
        return replace(super().measure(), expected_contact=expected_contact)


@pytest.mark.parametrize("takes_expected", [False, True])
def test_expected_contact_comes_from_the_controllers_previous_tick(takes_expected):
    """Whether the backend's measure() takes the expectation (Backend.measure does) or not (the
    runner then adds it to a copy), the estimator sees the same expected contacts."""
    ctrl = ScriptedController(phases=(("flight", 0.01), ("stance", 0.02), ("flight", 1.0)))
    backend, estimator = (FakeBackendTakingExpected() if takes_expected else FakeBackend()), RecordingEstimator()
    simulate(backend, estimator, ctrl, state0(), 0.05)
    if takes_expected:  # every measurement after a step was built with it (the first, at reset, is copied)
        assert len(backend.given) == len(estimator.seen) and backend.given[0] is None
        assert all(m.expected_contact is g for m, g in zip(estimator.seen[1:], backend.given[1:]))
    # update k (k >= 1) sees the phase of tick k - 1 (update 0 is the one before the first tick).
    got = np.array([m.expected_contact for m in estimator.seen[1:]])
    phases = [ctrl._phase_at(0.002 * k) for k in range(len(got))]
    np.testing.assert_array_equal(got, np.array([[p == 1, p == 2] for p in phases]))
    assert got[:, 0].any() and not got[:5].any()


def test_estimated_state_log_is_what_the_controller_saw():
    result, _, _, ctrl = run(perturbations=Perturbations(state_noise=1.0, sensor_seed=3))
    log = result.log.arrays()
    n = len(log["t"])
    for key, shape in {"est_base_pos": (3,), "est_base_quat": (4,), "est_base_lin_vel": (3,),
                       "est_base_ang_vel": (3,), "est_q": (6,), "est_qd": (6,), "est_contact": (2,)}.items():
        assert log[key].shape == (n, *shape), key
    seen = ctrl.estimates[:n]
    np.testing.assert_array_equal(log["est_base_pos"], [e.state.base_pos for e in seen])
    np.testing.assert_array_equal(log["est_q"], [e.state.q for e in seen])
    np.testing.assert_array_equal(log["est_contact"], [[True, False]] * n)
    assert log["est_contact"].dtype == bool


def test_state_noise_has_the_documented_sigma_and_is_seeded():
    p = Perturbations(state_noise=2.0, sensor_seed=11)
    a, _, _, _ = run(duration=1.0, perturbations=p)
    b, _, _, _ = run(duration=1.0, perturbations=p)
    c, _, _, _ = run(duration=1.0, perturbations=replace(p, sensor_seed=12))
    la, lb, lc = a.log.arrays(), b.log.arrays(), c.log.arrays()
    np.testing.assert_array_equal(la["est_base_pos"], lb["est_base_pos"])
    assert not np.allclose(la["est_base_pos"], lc["est_base_pos"])
    for est, true, sigma in (("est_base_pos", "base_pos", "base_pos"), ("est_q", "q", "q"),
                             ("est_base_lin_vel", None, "base_lin_vel"), ("est_qd", "qd", "qd")):
        ref = la[true] if true else np.zeros_like(la[est])
        err = la[est] - ref
        assert np.std(err) == pytest.approx(2.0 * STATE_NOISE_SIGMA[sigma], rel=0.1), est
        assert abs(np.mean(err)) < 0.2 * STATE_NOISE_SIGMA[sigma]
    # Orientation noise: a rotation of ~ sqrt(3)·σ per tick, quaternions stay unit.
    q = la["est_base_quat"]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    angle = 2 * np.arccos(np.clip(np.abs(q[:, 0]), 0, 1))
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(2.0 * STATE_NOISE_SIGMA["base_rot"] * math.sqrt(3), rel=0.15)
    # Without state noise the controller sees the estimator's output unchanged.
    plain, _, _, _ = run()
    pl = plain.log.arrays()
    np.testing.assert_array_equal(pl["est_base_pos"], pl["base_pos"])


def test_sensor_noise_reaches_the_estimator_only():
    from flatslip.core.runtime.sensors import SensorNoise

    noise = SensorNoise.default().scaled(10.0)
    result, _, estimator, _ = run(perturbations=Perturbations(sensor_noise=noise, sensor_seed=1))
    gyro = np.array([m.imu_gyro for m in estimator.seen])
    assert np.std(gyro) > 0  # the fake gyro reads exactly zero
    # Ground truth and the log are untouched by sensor noise.
    log = result.log.arrays()
    np.testing.assert_array_equal(log["q"], np.full((len(log["t"]), 6), 0.1))
    _, _, estimator2, _ = run(perturbations=Perturbations(sensor_noise=noise, sensor_seed=1))
    np.testing.assert_array_equal(gyro, [m.imu_gyro for m in estimator2.seen])


def test_an_estimator_that_does_not_read_the_sensors_gets_the_ideal_measurements():
    """reads_sensors = False (StateEstimator): the runner skips the sensor model, so the
    estimator is handed the backend's own readings, and the state noise (its own stream) and
    the log are those of the run with the sensor model."""
    from flatslip.core.runtime.sensors import SensorNoise

    class TruthOnly(RecordingEstimator):
        reads_sensors = False

    pert = Perturbations(sensor_noise=SensorNoise.default().scaled(10.0), sensor_seed=1, state_noise=1.0)
    runs = []
    for estimator in (RecordingEstimator(), TruthOnly()):
        backend, controller = FakeBackend(), ScriptedController()
        runs.append((simulate(backend, estimator, controller, state0(), 0.1, perturbations=pert), estimator))
    (noisy_result, noisy), (ideal_result, ideal) = runs
    assert np.std([m.imu_gyro for m in noisy.seen]) > 0
    assert len(ideal.seen) == len(noisy.seen) > 10
    for m in ideal.seen:  # the fake backend's exact readings: zero gyro, q = 0.1, no quantization
        np.testing.assert_array_equal(m.imu_gyro, np.zeros(3))
        np.testing.assert_array_equal(m.joint_pos, np.full(6, 0.1))
    a, b = noisy_result.log.arrays(), ideal_result.log.arrays()
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    # A declaration that is not the bool False keeps the sensor model (the default is True).
    TruthOnly.reads_sensors = 0
    estimator = TruthOnly()
    simulate(FakeBackend(), estimator, ScriptedController(), state0(), 0.02, perturbations=pert)
    assert np.std([m.imu_gyro for m in estimator.seen]) > 0


@pytest.mark.parametrize("kind, fraction", [("stance", 0.0), ("stance", 0.5), ("flight", 0.25), ("flight", 0.9)])
def test_phase_timed_push_lands_at_the_fraction_of_the_phase(kind, fraction):
    # flight 0.1, stance 0.2, flight 0.1, stance 0.2, ...: a push after t = 0.05 waits for
    # the first phase of its kind that starts after a previous one of that kind was seen.
    script = [("flight", 0.1), ("stance", 0.2)] * 5
    ctrl = ScriptedController(phases=script)
    push = Push(0.05, np.array([0.0, 1.0, 0.0]), phase=kind, phase_fraction=fraction)
    result, backend, _, _ = run(ctrl, duration=1.4, pushes=[push])
    # First flight (from reset) is not a "previous phase"; first observed stance starts at 0.1
    # and lasts 0.2, second flight starts 0.3; so the stance push lands in the stance at 0.4,
    # the flight push in the flight at 0.6 (the flight at 0.3 has no previous flight duration).
    start, duration = (0.4, 0.2) if kind == "stance" else (0.6, 0.1)
    assert len(backend.impulses) == 1
    t_push = backend.impulses[0][0]
    assert t_push == pytest.approx(start + fraction * duration, abs=0.0021)
    log = result.log.arrays()
    assert log["pushes"].shape == (1, 4) and log["pushes"][0, 2] == 1.0
    assert log["push_phase"][0, 0] == (0 if kind == "flight" else ctrl._phase_at(t_push))
    assert log["push_phase"][0, 1] == pytest.approx(fraction, abs=0.0021 / duration)


def test_in_flight_and_plain_pushes():
    ctrl = ScriptedController(phases=[("stance", 0.2), ("flight", 0.1)] * 3)
    pushes = [Push(0.05, np.array([1.0, 0, 0]), in_flight=True), Push(0.05, np.array([2.0, 0, 0]), in_flight=False)]
    result, backend, _, _ = run(ctrl, duration=0.5, pushes=pushes)
    times = {float(J[0]): t for t, J in backend.impulses}
    assert times[2.0] == pytest.approx(0.05, abs=0.0021)
    assert times[1.0] == pytest.approx(0.2, abs=0.0021)
    assert np.isnan(result.log.arrays()["push_phase"][:, 1]).all()


def test_push_validation():
    with pytest.raises(InvalidInputError, match="phase"):
        Push(1.0, np.zeros(3), phase="swing")
    with pytest.raises(InvalidInputError, match="phase_fraction"):
        Push(1.0, np.zeros(3), phase="stance", phase_fraction=1.0)
    with pytest.raises(InvalidInputError, match="impulse"):
        Push(1.0, np.array([np.nan, 0, 0]))
    with pytest.raises(InvalidInputError, match="actuation_delay"):
        Perturbations(actuation_delay=-0.01).validate()
    with pytest.raises(InvalidInputError, match="friction"):
        Perturbations(friction=float("nan")).validate()


def test_timings_and_flushes():
    flushed = []
    result, _, _, _ = run(duration=1.0, on_flush=lambda r: flushed.append(r.log.arrays()["t"][-1]), flush_interval=0.25)
    assert len(result.timings["backend_step"]) == 500 and len(result.timings["estimator"]) == 501
    assert all(v >= 0 for v in result.timings["backend_step"])
    # Flushes at 0.25, 0.5, 0.75 and 1.0 s, each holding the log up to that instant.
    assert flushed == pytest.approx([0.248, 0.498, 0.748, 0.998], abs=1e-9)
    assert result.complete and result.events == [] and result.error is None


def test_divergence_and_non_finite_estimates_stop_the_run_with_an_event():
    backend, est, ctrl = FakeBackend(), RecordingEstimator(), ScriptedController()
    backend.corrupt_at = 0.05
    backend.corrupt = lambda s: replace(s, base_lin_vel=np.array([40.0, 0.0, 0.0]))
    result = simulate(backend, est, ctrl, state0(), 0.2)
    event = result.fatal_event
    assert (event.layer, event.kind) == ("backend", "diverged") and "energy" in event.message
    assert event.t == pytest.approx(0.05) and result.log.t[-1] == pytest.approx(0.048)
    assert not result.complete and "diverged" in result.error
    assert check_divergence(replace(state0(), qd=np.full(6, np.inf))) == "non-finite simulator state"
    assert check_divergence(state0()) is None


def test_a_backend_state_of_the_wrong_shape_ends_the_run_with_an_error_naming_the_field():
    """A (3, 1) position unpacked into three one-element lists used to raise a bare TypeError
    out of check_divergence's fast path; it is a backend's bug, reported as such."""
    from flatslip.core.errors import PluginError

    bad = replace(state0(), base_pos=np.zeros((3, 1)))
    with pytest.raises(PluginError, match=r"base_pos of shape \(3, 1\); RobotState's base_pos is \(3,\)") as info:
        check_divergence(bad)
    assert (info.value.layer, info.value.kind) == ("backend", "bad_shape")
    assert check_divergence(replace(state0(), base_pos=[0.0, 0.0, 0.4])) is None  # a list of 3 is still a position
    # Lengths that keep the count of values (a quaternion of 5, q of 5) pass no quicker test either:
    # a state check_divergence passes has every documented shape (the runner's estimate_from relies on it).
    for field, value in (("base_quat", np.array([1.0, 0.0, 0.0, 0.0, 0.0])), ("q", np.zeros(5)), ("qd", np.zeros(7))):
        with pytest.raises(PluginError, match=rf"{field} of shape"):
            check_divergence(replace(state0(), **{field: value}))
    backend, est, ctrl = FakeBackend(), RecordingEstimator(), ScriptedController()
    backend.corrupt_at = 0.05
    backend.corrupt = lambda s: replace(s, qd=np.zeros((6, 1)))
    result = simulate(backend, est, ctrl, state0(), 0.2)
    event = result.fatal_event
    assert (event.layer, event.kind) == ("backend", "bad_shape") and "qd of shape (6, 1)" in event.message
    assert result.log.t[-1] == pytest.approx(0.048) and not result.complete  # the log up to it is kept


def test_the_quick_divergence_verdict_is_the_full_tests_on_states_across_every_threshold():
    """check_divergence answers most ticks on Python floats; it must give the full numpy test's
    verdict and message everywhere, near the thresholds included."""
    from flatslip.core.runtime import runner as R

    rng = np.random.default_rng(7)
    states = [state0(), replace(state0(), base_pos=np.array([0.0, 0.0, np.nan])),
              replace(state0(), q=np.array([0.0, 0.0, 0.0, 0.0, -np.inf, 0.0])), replace(state0(), t=math.inf)]
    for scale_v, scale_w, scale_qd in [(1.0, 1.0, 1.0), (22.0, 1.0, 1.0), (1.0, 120.0, 1.0), (1.0, 1.0, 300.0),
                                       (32.0, 200.0, 500.0)]:
        for _ in range(200):
            states.append(replace(state0(), base_pos=rng.normal(0.0, 1.0, 3) + [0.0, 0.0, rng.uniform(0, 60)],
                                  base_lin_vel=rng.normal(0.0, scale_v, 3), base_ang_vel=rng.normal(0.0, scale_w, 3),
                                  qd=rng.normal(0.0, scale_qd, 6)))
    verdicts = [check_divergence(s) for s in states]
    assert verdicts == [R._divergence(s, 9.81) for s in states]
    assert {v is None for v in verdicts} == {True, False}  # both sides of the thresholds were tried


def test_events_from_the_controller_are_recorded_and_capped():
    class Faulty(ScriptedController):
        def drain_faults(self):
            return [RunEvent(self._t, "wbc", "qp_failure", "forced", False)]

    from flatslip.core.runtime import runner
    result, _, _, _ = run(Faulty(), duration=0.1)
    # One at the controller's reset, one per tick.
    assert len(result.events) == 51 and all(isinstance(e, RunEvent) and not e.fatal for e in result.events)
    assert result.events[4].t == pytest.approx(0.006) and result.events[4].layer == "wbc"
    old = runner.MAX_EVENTS
    runner.MAX_EVENTS = 10
    try:
        capped, _, _, _ = run(Faulty(), duration=0.1)
    finally:
        runner.MAX_EVENTS = old
    assert len(capped.events) == 10 and capped.events_dropped == 41


def test_keyboard_interrupt_keeps_whole_ticks():
    class Interrupting(ScriptedController):
        def tick(self, estimate):
            if estimate.t >= 0.02 - 1e-9:
                raise KeyboardInterrupt
            return super().tick(estimate)

    result, _, _, _ = run(Interrupting(), duration=0.1)
    assert result.interrupted and result.fatal_event.kind == "interrupted"
    log = result.log.arrays()
    assert len(log["t"]) == 10 and all(len(v) == 10 for k, v in log.items() if k not in ("pushes", "push_phase"))


def test_any_other_failure_in_the_loop_is_a_fatal_event_naming_the_component():
    """The layer is the component whose call failed (here the backend's com()), whatever file
    it lives in (this backend lives in a test module)."""

    class BrokenCom(FakeBackend):
        def com(self):
            if self.t >= 0.01:
                raise RuntimeError("no CoM")
            return super().com()

    backend, est, ctrl = BrokenCom(), RecordingEstimator(), ScriptedController()
    result = simulate(backend, est, ctrl, state0(), 0.1)
    event = result.fatal_event
    assert (event.layer, event.kind) == ("backend", "exception") and "no CoM" in event.message
    assert "com" in event.message and len(result.log.arrays()["t"]) == 5


def test_a_push_that_never_lands_is_an_event():
    ctrl = ScriptedController(phases=[("flight", 1.0)])  # never a stance
    push = Push(0.01, np.array([0.0, 1.0, 0.0]), phase="stance", phase_fraction=0.5)
    result, backend, _, _ = run(ctrl, duration=0.1, pushes=[push])
    assert backend.impulses == [] and result.log.arrays()["pushes"].shape == (0, 4)
    (event,) = result.events
    assert (event.layer, event.kind, event.fatal) == ("runner", "push_not_applied", False)
    assert "stance" in event.message and result.error is None


def test_a_signal_during_a_tick_is_raised_between_ticks():
    """SIGINT (and flatslip run's SIGTERM handler) only record the interrupt while the loop
    runs: raised inside a numba kernel's call it would surface as a SystemError, reported as a
    plugin failure (exit 3) instead of an interrupt (130)."""
    import os
    import signal

    from flatslip.core.runtime.runner import _interrupts_at_tick_boundaries

    def on_sigterm(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    # Python's own SIGINT handler, as in an interactive session (a background job of a
    # non-interactive shell starts with SIGINT ignored, which the context rightly leaves alone).
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with _interrupts_at_tick_boundaries() as pending:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # handlers run between bytecodes: give them some
                if len(pending) == 2:
                    break
        assert [e.args for e in pending] == [(), ("SIGTERM",)]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert signal.getsignal(signal.SIGTERM) is on_sigterm
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)


def test_log_arrays_of_estimates_that_are_the_truths_own_rows_are_the_plain_conversion():
    """RunLog.arrays converts an est_* field whose rows are the truth's own arrays (ground truth)
    once; whatever the rows, each array is np.asarray of its rows, in the documented order."""
    import dataclasses

    from flatslip.core.runtime.runner import RunLog

    rng = np.random.default_rng(2)

    def state(k):
        return RobotState.make(base_pos=rng.normal(size=3), base_quat=[1.0, 0.0, 0.0, 0.0], q=rng.normal(size=6),
                               qd=rng.normal(size=6), base_lin_vel=rng.normal(size=3),
                               base_ang_vel=rng.normal(size=3))

    for kind, keep_at in (("truth", None), ("copies", None), ("mixed", None), ("truth", 15), ("mixed", 15),
                          ("retyped", 15), ("truth", 40)):
        log = RunLog()
        for k in range(40):
            if k == keep_at:
                log.keep_converted()  # what a trunk does before it forks (PushBranches)
            s = replace(state(k), t=0.002 * k)
            est_state = s if kind in ("truth", "retyped") or (kind == "mixed" and k != 17) else replace(
                s, base_pos=s.base_pos.copy(), q=s.q + 1e-3)
            com = (rng.normal(size=3), rng.normal(size=3))
            cmd_vx = 1 if kind == "retyped" and k >= 15 else 0.5  # ints after the kept rows: converted whole
            log.append(s, com, rng.normal(size=6), np.array([k % 2 == 0, False]), rng.normal(size=(2, 3)), cmd_vx,
                       k % 3, EstimatedState(s.t, est_state, np.array([True, k % 2 == 1])))
        if keep_at == 40:
            log.keep_converted()
        got = log.arrays()
        retyped = kind == "retyped"
        if retyped:
            assert got["cmd_vx"].dtype == np.float64 and got["cmd_vx"][-1] == 1.0
            kind = "truth"
        per_tick = [f.name for f in dataclasses.fields(log) if f.name not in ("pushes", "push_phase")]
        assert list(got)[:len(per_tick)] == list(runner_per_tick())
        for name in per_tick:
            want = np.asarray(getattr(log, name))
            want = want.astype(bool) if name in ("contact", "est_contact") else want.astype(int) if name == "phase" \
                else want
            assert got[name].dtype == want.dtype and got[name].shape == want.shape, name
            np.testing.assert_array_equal(got[name], want, err_msg=f"{kind}: {name}")
        np.testing.assert_array_equal(got["est_q"] == got["q"], np.full((40, 6), kind == "truth") | (
            (np.arange(40) != 17)[:, None] & (kind == "mixed")))
        got["q"][0, 0] = 99.0  # the copy is an array of its own
        assert got["est_q"][0, 0] != 99.0
        if keep_at is not None and not retyped:  # kept rows are not read again (a branch converts its own)
            first = log.base_pos[0].copy()
            log.base_pos[0] = np.full(3, 7.0)
            np.testing.assert_array_equal(log.arrays()["base_pos"][0], first)


def runner_per_tick():
    from flatslip.core.runtime.runner import _PER_TICK

    return _PER_TICK
