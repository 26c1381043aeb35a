"""The simulation loop: physics at the backend's step, the controller at its own rate.

The runner owns the boundary between simulator and controller: the controller only ever
receives the estimator's output. Everything logged for metrics and plots is read from the
simulator (ground truth), never from the controller's belief, except the ``est_*`` arrays,
which record that belief so estimation errors can be computed from the log.

One control tick (period ``control_period``, whole physics steps)
----------------------------------------------------------------
1. The measurement of the previous step gets ``expected_contact`` from the controller
   (its gait phase of the previous tick), then the sensor noise (``Perturbations.sensor_noise``,
   :class:`flatslip.core.runtime.sensors.SensorModel`; skipped for an estimator that declares
   ``reads_sensors = False``, which never sees those fields), and goes to the estimator.
2. The estimate is checked (finite, documented shapes) and, with ``Perturbations.state_noise``,
   perturbed (:data:`STATE_NOISE_SIGMA`); that is what the controller sees.
3. The controller's torques are checked (6 finite values) and queued: with
   ``Perturbations.actuation_delay`` they reach the joints that many whole ticks later
   (zeros before the first; a delay that is not a whole number of ticks is rounded, and a
   non-fatal ``perturbation_rounded`` event says what was applied); ``tau`` in the log is
   what the joints received.
4. The tick is logged, the fall criteria are checked, due pushes are applied, the backend
   steps and its state is checked for divergence. The measurement after a push carries the
   push in its accelerometer reading (:meth:`Backend._feel_impulse`).

Log arrays (:meth:`RunLog.arrays`, written to ``log.npz`` by ``flatslip run``), T ticks
---------------------------------------------------------------------------------------
=====================  ==========  ===========================================================
key                    shape       meaning (SI units, world frame unless noted)
=====================  ==========  ===========================================================
``t``                  (T,)        time, s
``com_pos, com_vel``   (T, 3)      whole-body CoM position (m) and velocity (m/s), simulator
``base_pos``           (T, 3)      base origin position, m
``base_quat``          (T, 4)      base orientation (w, x, y, z)
``base_omega``         (T, 3)      base angular velocity, rad/s
``base_vel``           (T, 3)      base origin linear velocity, m/s
``q, qd``              (T, 6)      joint positions (rad) and velocities (rad/s), canonical order
``tau``                (T, 6)      joint torques applied during the tick (after the delay), N·m
``contact``            (T, 2)      bool, foot contact as the simulator reports it
``foot_pos``           (T, 2, 3)   foot sphere centres, m
``cmd_vx``             (T,)        commanded forward speed, m/s
``phase``              (T,)        int, controller phase: 0 flight, 1 left stance, 2 right stance
``est_base_pos``       (T, 3)      estimated base position the controller saw, m
``est_base_quat``      (T, 4)      estimated base orientation (w, x, y, z)
``est_base_lin_vel``   (T, 3)      estimated base linear velocity, m/s
``est_base_ang_vel``   (T, 3)      estimated base angular velocity, rad/s
``est_q, est_qd``      (T, 6)      estimated joint positions (rad), velocities (rad/s)
``est_contact``        (T, 2)      bool, estimated contact flags
``pushes``             (K, 4)      applied impulses: t (s), Jx, Jy, Jz (N·s)
``push_phase``         (K, 2)      per push: controller phase when applied, and the realised
                                   fraction of the phase (NaN for pushes not timed by phase)
=====================  ==========  ===========================================================

The estimated row of a tick is the estimate the controller used to compute that tick's
torques, at the same time ``t`` as the ground-truth row.

Failures (see :class:`RunEvent`)
--------------------------------
A run never raises on a plugin or simulator failure: it stops, records a fatal
:class:`RunEvent` (time, layer, kind, message) and returns the log up to that instant.

* Fatal: a plugin (estimator, stance/foothold planner, MPC, WBC) raising an exception that is
  not a declared solver failure, or returning non-finite values or wrong shapes
  (:class:`~flatslip.core.errors.PluginError` from the controller); torques that are not 6
  finite values; the simulator raising or diverging (non-finite state, or the base's specific
  mechanical energy above :data:`DIVERGENCE_SPECIFIC_ENERGY`, angular speed above
  :data:`DIVERGENCE_ANG_VEL`, a joint speed above :data:`DIVERGENCE_JOINT_VEL`);
  a ``KeyboardInterrupt`` (kind ``"interrupted"``, layer ``"runner"``).
* Not fatal (the documented fallbacks of :mod:`flatslip.core.control.controller` and
  :mod:`flatslip.core.control.locomotion`): a QP that fails in the MPC (the previous solution shifted)
  or the WBC (the previous torques held), a planner raising
  :class:`~flatslip.core.errors.FlatslipError` (the previous plan or foothold kept). Each is an
  event with ``fatal=False``; at most :data:`MAX_EVENTS` are kept (``RunResult.events_dropped``
  counts the rest).

``on_flush`` is called every ``flush_interval`` s of simulated time with the partial result,
so a caller can write the log while the run goes on (``flatslip run`` does, atomically).
"""

from __future__ import annotations

import contextlib
import functools
import math
import numbers
import operator
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from flatslip.core.conventions import quat_multiply
from flatslip.core.errors import InvalidInputError, PluginError, SimulationError
from flatslip.core.events import EVENT_LAYERS, Phase, RunEvent, detect_fall
from flatslip.core.interfaces import Backend, StateEstimator
from flatslip.core.runtime.outputs import to_jsonable
from flatslip.core.types import EstimatedState, Measurement, RobotState

#: Fall criteria of flatslip (issue "closed-loop running").

#: Divergence of the simulator (decision; the robot runs at ≈ 1 m/s with its CoM at 0.4 m,
#: a specific energy ½|v|² + g z of ≈ 4.5 J/kg, and the largest sweep impulses add a few m/s):
#: 500 J/kg is a 31 m/s base or a base 51 m high, which no contact-driven run reaches.
DIVERGENCE_SPECIFIC_ENERGY = 500.0
#: Base angular speed, rad/s, beyond which the simulation is taken to have diverged.
DIVERGENCE_ANG_VEL = 200.0
#: Joint speed, rad/s, beyond which the simulation is taken to have diverged (the model's
#: velocity limits are ≈ 20-30 rad/s).
DIVERGENCE_JOINT_VEL = 500.0
#: Events kept in a :class:`RunResult` (a WBC failing at every tick would add 500 per second).
MAX_EVENTS = 1000

#: Standard deviations of ``Perturbations.state_noise`` at scale 1 (white, independent per tick
#: and component), in SI units: of the order of what a leg-kinematics/IMU estimator is off by
#: on this robot (mm-level position, 0.01 rad tilt, a few cm/s velocity), and encoder-grade
#: joint noise. The orientation noise is a rotation vector applied in the base frame.
STATE_NOISE_SIGMA: dict[str, float] = {
    "base_pos": 0.005,       # m
    "base_rot": 0.01,        # rad
    "base_lin_vel": 0.05,    # m/s
    "base_ang_vel": 0.05,    # rad/s
    "q": 0.002,              # rad
    "qd": 0.05,              # rad/s
}

#: Layer names of events.
LAYERS = EVENT_LAYERS


class Controller(Protocol):
    """What the runner drives at the control rate.

    :class:`flatslip.core.control.controller.RunningController` is the reference one.
    """

    def reset(self, estimate: EstimatedState) -> None: ...

    def tick(self, estimate: EstimatedState) -> np.ndarray:
        """Joint torques (6,) N·m for the next control period."""
        ...

    @property
    def phase(self) -> Phase:
        """The gait phase (logged as its integer value)."""
        ...

    @property
    def expected_contact(self) -> np.ndarray:
        """Which feet the controller holds on the ground, (2,) bool (left, right); copied into
        each Measurement before the estimator sees it."""
        ...

    def drain_faults(self) -> list[RunEvent]:
        """The failures worked around since the last call (and forget them); recorded as
        non-fatal events."""
        ...

    @property
    def command_speed(self) -> float: ...

    @property
    def timings(self) -> dict[str, list[float]]:
        """Compute time per layer in s, one entry per call."""
        ...


@dataclass
class Push:
    """A base impulse.

    Attributes:
        time: Earliest application time in s.
        impulse: Impulse J in N·s in the world frame, shape (3,).
        in_flight: If True and the robot is not in flight at ``time``, wait for the next flight
            (ignored when ``phase`` is set).
        phase: None, ``"stance"`` or ``"flight"``: after ``time``, wait for the next phase of
            that kind (by the controller's phase) and apply the push ``phase_fraction`` of the
            way through it.
        phase_fraction: Fraction in [0, 1) of the phase at which the push lands; the phase's
            duration is taken from the previous phase of the same kind in the run.

    With ``phase`` set, the push waits for a phase of that kind that *starts* at or after
    ``time`` and for which a previous phase of the same kind was seen (its duration D is the
    estimate), and lands at the first tick at least ``phase_fraction`` · D after the phase's
    start (at most one tick before D ends, so a fraction near 1 still lands in the phase when
    it is as long as the previous one). If the phase ends first (it was shorter than the
    previous one), the push waits for the next phase of that kind.
    """

    time: float
    impulse: np.ndarray
    in_flight: bool = True
    phase: str | None = None
    phase_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.phase not in (None, "stance", "flight"):
            raise InvalidInputError(f"Push.phase must be None, 'stance' or 'flight', got {self.phase!r}")
        f = self.phase_fraction
        if isinstance(f, bool) or not isinstance(f, numbers.Real) or not 0.0 <= f < 1.0:
            raise InvalidInputError(f"Push.phase_fraction must be a number in [0, 1), got {f!r}")
        if isinstance(self.time, bool) or not isinstance(self.time, numbers.Real) or not math.isfinite(self.time):
            raise InvalidInputError(f"Push.time must be a finite time in s, got {self.time!r}")
        impulse = np.asarray(self.impulse, dtype=float)
        if impulse.shape != (3,) or not np.all(np.isfinite(impulse)):
            raise InvalidInputError(f"Push.impulse must be 3 finite numbers (N·s, world frame), got {self.impulse!r}")


@dataclass(frozen=True)
class PushBranches:
    """Pushes at which a run branches into processes instead of being pushed.

    ``flatslip sweep``'s ``fork`` executor runs the trajectory that many runs share until their
    pushes land (the *trunk*) once: when one of :attr:`pushes` is due (as a :class:`Push` of the
    run would be), the loop calls ``fork(index)``, which forks the process. In the child
    (``fork`` returns True) the loop applies that push, forgets the other branch pushes and runs
    on exactly as a run with that one push would; in the parent (False) it runs on unpushed.

    Attributes:
        pushes: The branch pushes, each as a run's only push would be given.
        fork: ``fork(index into pushes) -> bool``: True in the process that takes the push.
    """

    pushes: tuple[Push, ...]
    fork: Callable[[int], bool]


@dataclass
class Perturbations:
    """Perturbations of a run other than pushes (robustness sweeps, ``flatslip sweep``).

    Attributes:
        friction: Ground friction coefficient μ, or None for the model's (a backend option).
        payload_mass: Mass in kg added to the base at its origin (a backend option); negative
            for a lighter base (:meth:`flatslip.core.interfaces.Backend.check_payload`).
        actuation_delay: Delay in s between the controller's torques and the joints (rounded
            to whole control ticks).
        sensor_noise: A :class:`flatslip.core.runtime.sensors.SensorNoise` applied to every
            measurement, or None for noise-free sensors.
        sensor_seed: Seed of the sensor noise (and of the state noise).
        state_noise: Scale of the Gaussian noise added to the estimated state the controller
            sees (0: none; the per-quantity standard deviations at scale 1 are
            :data:`STATE_NOISE_SIGMA`).
    """

    friction: float | None = None
    payload_mass: float = 0.0
    actuation_delay: float = 0.0
    sensor_noise: object | None = None
    sensor_seed: int = 0
    state_noise: float = 0.0

    def validate(self) -> Perturbations:
        """Raise :class:`InvalidInputError` naming a field out of range; returns self."""
        def number(name, value, lo=0.0):
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or value < lo:
                raise InvalidInputError(f"perturbation {name!r} must be a finite number >= {lo}, got {value!r}")

        if self.friction is not None:
            number("friction", self.friction)
        # A negative payload is a lighter base; the backend checks how much may be removed.
        number("payload_mass", self.payload_mass, -math.inf)
        number("actuation_delay", self.actuation_delay)
        number("state_noise", self.state_noise)
        if isinstance(self.sensor_seed, bool) or not isinstance(self.sensor_seed, numbers.Integral):
            raise InvalidInputError(f"perturbation 'sensor_seed' must be an integer, got {self.sensor_seed!r}")
        return self

    def as_dict(self) -> dict:
        """JSON-friendly description (the sensor noise as its fields, if it is a dataclass)."""
        import dataclasses

        noise = self.sensor_noise
        if noise is not None and dataclasses.is_dataclass(noise):
            noise = to_jsonable(dataclasses.asdict(noise))
        elif noise is not None:
            noise = repr(noise)
        return {"friction": self.friction, "payload_mass": float(self.payload_mass),
                "actuation_delay": float(self.actuation_delay), "sensor_noise": noise,
                "sensor_seed": int(self.sensor_seed), "state_noise": float(self.state_noise)}


_EST = ("est_base_pos", "est_base_quat", "est_base_lin_vel", "est_base_ang_vel", "est_q", "est_qd", "est_contact")
_PER_TICK = ("t", "com_pos", "com_vel", "base_pos", "base_quat", "base_omega", "q", "qd", "tau", "contact",
             "foot_pos", "cmd_vx", "phase", *_EST, "base_vel")
#: Estimated fields and the ground-truth field whose rows are the same objects when the
#: estimator passes the simulator's state through (ground_truth): converted once (RunLog.arrays).
_EST_TWIN = {"est_base_pos": "base_pos", "est_base_quat": "base_quat", "est_base_lin_vel": "base_vel",
             "est_base_ang_vel": "base_omega", "est_q": "q", "est_qd": "qd"}
_CONVERT_ORDER = tuple(sorted(_PER_TICK, key=lambda name: name in _EST_TWIN))  # each twin before its copy
_SHAPES = {"com_pos": (3,), "com_vel": (3,), "base_pos": (3,), "base_quat": (4,), "base_omega": (3,),
           "base_vel": (3,),
           "q": (6,), "qd": (6,), "tau": (6,), "contact": (2,), "foot_pos": (2, 3),
           "est_base_pos": (3,), "est_base_quat": (4,), "est_base_lin_vel": (3,), "est_base_ang_vel": (3,),
           "est_q": (6,), "est_qd": (6,), "est_contact": (2,)}


_FLOAT, _BOOL = np.dtype(float), np.dtype(bool)


def _as_float(x) -> np.ndarray:
    """``np.asarray(x, float)``: ``x`` itself when it is a float64 array already (the log's rows,
    every tick), without asarray's argument parsing.

    ``==`` after ``is``: a float64 array may carry an equal dtype that is not numpy's instance
    (``'<f8'``, the MuJoCo backend's views of its engine's memory), for which ``np.asarray(x,
    float)`` would make a new view of ``x`` (6 per tick for the estimate's rows), and the
    estimate's rows would no longer be the truth's own arrays (RunLog.arrays converts those once).
    """
    return x if type(x) is np.ndarray and (x.dtype is _FLOAT or x.dtype == _FLOAT) else np.asarray(x, float)


@dataclass
class RunLog:
    """Arrays sampled at the control rate (module docstring, "Log arrays")."""

    t: list = field(default_factory=list)
    com_pos: list = field(default_factory=list)
    com_vel: list = field(default_factory=list)
    base_pos: list = field(default_factory=list)
    base_quat: list = field(default_factory=list)
    base_omega: list = field(default_factory=list)
    base_vel: list = field(default_factory=list)
    q: list = field(default_factory=list)
    qd: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    contact: list = field(default_factory=list)
    foot_pos: list = field(default_factory=list)
    cmd_vx: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    est_base_pos: list = field(default_factory=list)
    est_base_quat: list = field(default_factory=list)
    est_base_lin_vel: list = field(default_factory=list)
    est_base_ang_vel: list = field(default_factory=list)
    est_q: list = field(default_factory=list)
    est_qd: list = field(default_factory=list)
    est_contact: list = field(default_factory=list)
    pushes: list = field(default_factory=list)
    push_phase: list = field(default_factory=list)

    def append(self, state: RobotState, com, tau, contact, foot_pos, cmd_vx: float, phase: int,
               estimate: EstimatedState | None = None) -> None:
        """One tick: ground truth ``state``, and the ``estimate`` the controller saw (NaN if None)."""
        self.t.append(state.t)
        self.com_pos.append(com[0])
        self.com_vel.append(com[1])
        self.base_pos.append(state.base_pos)
        self.base_quat.append(state.base_quat)
        self.base_omega.append(state.base_ang_vel)
        self.base_vel.append(state.base_lin_vel)
        self.q.append(state.q)
        self.qd.append(state.qd)
        self.tau.append(_as_float(tau))
        self.contact.append(contact if type(contact) is np.ndarray and contact.dtype is _BOOL
                            else np.asarray(contact, dtype=bool))
        self.foot_pos.append(foot_pos)
        self.cmd_vx.append(cmd_vx)
        self.phase.append(phase)
        if estimate is None:
            for name in _EST[:-1]:
                getattr(self, name).append(np.full(_SHAPES[name], np.nan))
            self.est_contact.append(np.zeros(2, bool))
            return
        s = estimate.state
        self.est_base_pos.append(_as_float(s.base_pos))
        self.est_base_quat.append(_as_float(s.base_quat))
        self.est_base_lin_vel.append(_as_float(s.base_lin_vel))
        self.est_base_ang_vel.append(_as_float(s.base_ang_vel))
        self.est_q.append(_as_float(s.q))
        self.est_qd.append(_as_float(s.qd))
        c = estimate.contact
        self.est_contact.append(c if type(c) is np.ndarray and c.dtype is _BOOL else np.asarray(c, bool))

    def __post_init__(self) -> None:
        #: (rows, their per-tick arrays) kept by :meth:`keep_converted`, or None.
        self._converted: tuple[int, dict[str, np.ndarray]] | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The log as numpy arrays with the documented shapes.

        All per-tick arrays have the same length: a tick interrupted while being appended
        (``KeyboardInterrupt``) is dropped.
        """
        n = min(len(getattr(self, name)) for name in _PER_TICK)
        kept = self._converted
        out = None
        if kept is not None and 0 < kept[0] <= n:
            k, head = kept
            if k == n:
                out = {name: head[name].copy() for name in _PER_TICK}
            else:
                tail = self._convert(k, n)
                if all(tail[name].dtype == head[name].dtype and tail[name].shape[1:] == head[name].shape[1:]
                       for name in _PER_TICK):
                    out = {name: np.concatenate([head[name], tail[name]]) for name in _PER_TICK}
        if out is None:  # nothing kept, or rows whose types changed since (converted whole, as asarray would)
            out = self._convert(0, n)
        k = min(len(self.pushes), len(self.push_phase))
        out["pushes"] = np.asarray(self.pushes[:k], dtype=float).reshape(-1, 4)
        out["push_phase"] = np.asarray(self.push_phase[:k], dtype=float).reshape(-1, 2)
        return out

    def keep_converted(self) -> None:
        """Convert the rows so far and keep their arrays: :meth:`arrays` then converts only the
        rows appended after (the same arrays, joined to these).

        The fork executor's trunk calls it before it forks its branches (:class:`PushBranches`),
        so that each branch converts only its own rows: the trunk's rows are in the memory it
        shares with them, spread over its heap, and converting them in every branch cost it
        cache misses and the copy-on-write of the pages their reference counts are in.
        """
        out = self.arrays()
        n = len(out["t"])
        if n:
            self._converted = (n, {name: out[name] for name in _PER_TICK})

    def _convert(self, lo: int, hi: int) -> dict[str, np.ndarray]:
        """The per-tick arrays of rows ``lo:hi``, in the documented order."""
        out = {}
        rows = {}
        for name in _CONVERT_ORDER:
            values = rows[name] = getattr(self, name)[lo:hi]
            twin = _EST_TWIN.get(name)
            if values and twin in out and all(map(operator.is_, values, rows[twin])):
                # Every row is the truth's own array (ground_truth's estimate is the simulator's
                # state): its conversion, copied. Converting a list of small arrays costs ~0.5 us
                # a row, ~20 ms for a 4 s log, a few % of a sweep run.
                out[name] = out[twin].copy()
            elif values:
                out[name] = np.asarray(values)
            else:
                out[name] = np.zeros((0, *_SHAPES.get(name, ())))
        out = {name: out[name] for name in _PER_TICK}  # the documented order
        for name in ("contact", "est_contact"):
            out[name] = out[name].astype(bool)
        out["phase"] = out["phase"].astype(int)
        return out


@dataclass
class RunResult:
    """Outcome of :func:`simulate`.

    Attributes:
        log: The log up to the end of the run (or the fatal event).
        fell, fall_time, fall_reason: The fall (criteria of :func:`detect_fall`), s.
        error: Message of the fatal event, or None.
        wall_time: Wall time of the loop, s.
        sim_time: Simulated time covered by the log, s.
        timings: Compute time per layer in s, one entry per call: the controller's layers,
            ``"estimator"`` (per update) and ``"backend_step"`` (the physics steps of a tick).
        events: :class:`RunEvent` s in time order (at most :data:`MAX_EVENTS`).
        events_dropped: Events not kept beyond :data:`MAX_EVENTS`.
        interrupted: The run was stopped by ``KeyboardInterrupt``.
        complete: The run covered its whole duration (no fall stop, no fatal event).
    """

    log: RunLog
    fell: bool
    fall_time: float | None
    fall_reason: str | None
    error: str | None
    wall_time: float
    sim_time: float
    timings: dict[str, list[float]]
    events: list[RunEvent] = field(default_factory=list)
    events_dropped: int = 0
    interrupted: bool = False
    complete: bool = False

    @property
    def fatal_event(self) -> RunEvent | None:
        """The event that stopped the run, if any."""
        return next((e for e in self.events if e.fatal), None)


def check_divergence(state: RobotState, gravity: float = 9.81) -> str | None:
    """Why the simulator state ``state`` has diverged, or None (thresholds in the module)."""
    # Every tick: a quick verdict on Python floats, and numpy's arithmetic (which the messages
    # quote) only for a state that may have diverged. A state passes the quick test only when
    # every check below passes with margin: the thresholds are far from any state it accepts.
    try:
        x, y, z = state.base_pos.tolist()
        vx, vy, vz = state.base_lin_vel.tolist()
        wx, wy, wz = state.base_ang_vel.tolist()
        qd, quat, q = state.qd.tolist(), state.base_quat.tolist(), state.q.tolist()
        t = state.t
        # Inside the try: a field of the wrong shape (e.g. (3, 1)) unpacks into lists, whose sum
        # fails here; the full test then names the field. With the lengths, a state that passes
        # has every documented shape (what the runner's estimate_from relies on).
        total = x + y + z + vx + vy + vz + wx + wy + wz + t + sum(qd) + sum(quat) + sum(q)
        shaped = len(qd) == 6 and len(quat) == 4 and len(q) == 6
    except (AttributeError, ValueError, TypeError):
        return _divergence(state, gravity)
    # A finite sum means every value is finite (an inf or a NaN makes it inf or NaN).
    if (shaped and math.isfinite(total)
            and 0.5 * (vx * vx + vy * vy + vz * vz) + gravity * z < 0.5 * DIVERGENCE_SPECIFIC_ENERGY
            and wx * wx + wy * wy + wz * wz < 0.25 * DIVERGENCE_ANG_VEL ** 2
            and max(qd) < 0.5 * DIVERGENCE_JOINT_VEL and -min(qd) < 0.5 * DIVERGENCE_JOINT_VEL):
        return None
    return _divergence(state, gravity)


def _divergence(state: RobotState, gravity: float) -> str | None:
    """:func:`check_divergence`'s full test, with numpy's arithmetic for its messages.

    Raises:
        PluginError: (layer ``"backend"``, kind ``"bad_shape"``) when a field of the state does
            not have its documented shape: a backend's bug, not a divergence of the simulation.
    """
    for name, shape in zip(_STATE_FIELDS, _STATE_SHAPES):
        got = np.shape(getattr(state, name, None))
        if got != shape:
            raise PluginError("backend", "bad_shape",
                              f"the backend's state has {name} of shape {got}; RobotState's {name} is {shape}")
    flat = np.concatenate((state.base_pos, state.base_quat, state.base_lin_vel, state.base_ang_vel, state.q,
                           state.qd)).astype(float, copy=False)
    if not (np.isfinite(flat).all() and math.isfinite(state.t)):
        return "non-finite simulator state"
    v = np.asarray(state.base_lin_vel, float)
    energy = 0.5 * float(v @ v) + gravity * float(state.base_pos[2])
    if energy > DIVERGENCE_SPECIFIC_ENERGY:
        return (f"energy blow-up: base specific energy {energy:.0f} J/kg above {DIVERGENCE_SPECIFIC_ENERGY:.0f} J/kg "
                f"(|v| = {np.linalg.norm(v):.1f} m/s, z = {state.base_pos[2]:.2f} m)")
    omega = np.asarray(state.base_ang_vel, float).ravel(order="K")
    w = math.sqrt(omega.dot(omega))  # np.linalg.norm's own arithmetic, without its checks
    if w > DIVERGENCE_ANG_VEL:
        return f"energy blow-up: base angular speed {w:.0f} rad/s above {DIVERGENCE_ANG_VEL:.0f} rad/s"
    qd = float(np.abs(state.qd).max())
    if qd > DIVERGENCE_JOINT_VEL:
        return f"energy blow-up: joint speed {qd:.0f} rad/s above {DIVERGENCE_JOINT_VEL:.0f} rad/s"
    return None


_STATE_SHAPES = ((3,), (4,), (3,), (3,), (6,), (6,))
_STATE_FIELDS = ("base_pos", "base_quat", "base_lin_vel", "base_ang_vel", "q", "qd")


def check_estimate(estimate, t: float | None = None) -> tuple[str, str] | None:
    """(kind, message) when ``estimate`` is not a valid :class:`EstimatedState`, else None."""
    if not isinstance(estimate, EstimatedState):
        return "bad_shape", f"update() returned {type(estimate).__name__}, expected an EstimatedState"
    s = estimate.state
    try:  # fast path (every tick): the documented shapes, and one finiteness test of all 28 values
        parts = (s.base_pos, s.base_quat, s.base_lin_vel, s.base_ang_vel, s.q, s.qd)
        # .shape rather than np.shape (a quarter of the cost); a part without one (a list) takes
        # the diagnosis below, which accepts any valid array-like.
        # A finite sum of the 28 values means every one is finite (a NaN or an infinity makes it
        # NaN or infinite); only a sum that is not finite needs the element-wise test.
        if (tuple([p.shape for p in parts]) == _STATE_SHAPES and np.shape(estimate.contact) == (2,)
                and math.isfinite(estimate.t)):
            flat = np.concatenate(parts)
            # Python's sum of the floats: a third of ndarray.sum on 28 values.
            if math.isfinite(sum(flat.tolist())) or np.isfinite(flat).all():
                return None
    except (TypeError, ValueError, AttributeError):
        pass  # diagnosed below
    if not isinstance(s, RobotState):
        return "bad_shape", f"EstimatedState.state is {type(s).__name__}, expected a RobotState"
    for name, value, shape in (("base_pos", s.base_pos, (3,)), ("base_quat", s.base_quat, (4,)),
                               ("base_lin_vel", s.base_lin_vel, (3,)), ("base_ang_vel", s.base_ang_vel, (3,)),
                               ("q", s.q, (6,)), ("qd", s.qd, (6,))):
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return "bad_shape", f"state.{name} is not a float array"
        if arr.shape != shape:
            return "bad_shape", f"state.{name} has shape {arr.shape}, expected {shape}"
        if not np.all(np.isfinite(arr)):
            return "non_finite", f"state.{name} is not finite: {arr}"
    contact = np.asarray(estimate.contact)
    if contact.shape != (2,):
        return "bad_shape", f"contact has shape {contact.shape}, expected (2,)"
    if not math.isfinite(float(estimate.t)):
        return "non_finite", f"t = {estimate.t!r}"
    return None


def _has_contact_shape(estimate: EstimatedState) -> bool:
    """The contact flags of :func:`check_estimate`'s fast path, (2,), and a finite time: what is
    left to check of an estimate whose state :func:`check_divergence` passed (every field finite
    and of its documented shape)."""
    try:
        return estimate.contact.shape == (2,) and math.isfinite(estimate.t)
    except (AttributeError, TypeError):
        return False


def perturb_estimate(estimate: EstimatedState, scale: float, rng: np.random.Generator) -> EstimatedState:
    """``estimate`` with white Gaussian noise of ``scale`` · :data:`STATE_NOISE_SIGMA`."""
    sig = {k: scale * v for k, v in STATE_NOISE_SIGMA.items()}
    s = estimate.state
    rot = rng.normal(0.0, sig["base_rot"], 3)
    angle = float(np.linalg.norm(rot))
    dq = np.array([1.0, 0.0, 0.0, 0.0]) if angle < 1e-12 else np.concatenate(
        [[math.cos(angle / 2)], math.sin(angle / 2) * rot / angle])
    quat = quat_multiply(np.asarray(s.base_quat, float), dq)
    noisy = replace(
        s,
        base_pos=np.asarray(s.base_pos, float) + rng.normal(0.0, sig["base_pos"], 3),
        base_quat=quat / np.linalg.norm(quat),
        base_lin_vel=np.asarray(s.base_lin_vel, float) + rng.normal(0.0, sig["base_lin_vel"], 3),
        base_ang_vel=np.asarray(s.base_ang_vel, float) + rng.normal(0.0, sig["base_ang_vel"], 3),
        q=np.asarray(s.q, float) + rng.normal(0.0, sig["q"], 6),
        qd=np.asarray(s.qd, float) + rng.normal(0.0, sig["qd"], 6),
    )
    return replace(estimate, state=noisy)


class _PushScheduler:
    """Applies pushes by time, by flight (``in_flight``) or by phase fraction (:class:`Push`)."""

    def __init__(self, pushes: list[Push], tick: float):
        self.pending = sorted(pushes, key=lambda p: p.time)
        self.tick = tick
        self.kind: str | None = None  # "flight" / "stance" of the current phase
        self.t_start = -math.inf  # start of the current phase
        self.last_duration: dict[str, float] = {}  # duration of the previous phase of each kind

    def observe(self, t: float, phase: int) -> None:
        kind = "flight" if phase == 0 else "stance"
        if kind != self.kind:
            if self.kind is not None and math.isfinite(self.t_start):
                self.last_duration[self.kind] = t - self.t_start
            # The first phase of the run is entered at reset, not observed starting: its
            # duration is not a phase duration, so it never becomes "the previous phase".
            self.t_start = t if self.kind is not None else -math.inf
            self.kind = kind

    def _remove(self, push: Push) -> None:
        # By identity: Push holds an array, so == between two pushes is ambiguous.
        self.pending = [p for p in self.pending if p is not push]

    def due(self, t: float, phase: int) -> list[tuple[Push, float]]:
        """Pushes to apply now, with the realised phase fraction (NaN if not phase-timed)."""
        out = []
        for push in list(self.pending):
            if t < push.time - 1e-9:
                continue
            if push.phase is None:
                if push.in_flight and phase != 0:
                    continue
                out.append((push, math.nan))
                self._remove(push)
                continue
            if self.kind != push.phase or self.t_start < push.time - 1e-9 or push.phase not in self.last_duration:
                continue
            duration = self.last_duration[push.phase]
            elapsed = t - self.t_start
            target = min(push.phase_fraction * duration, max(duration - self.tick, 0.0))
            if elapsed >= target - 1e-9:
                out.append((push, elapsed / duration if duration > 0 else math.nan))
                self._remove(push)
        return out


def _sensor_model(perturbations: Perturbations | None):
    if perturbations is None or perturbations.sensor_noise is None:
        return None
    try:
        from flatslip.core.runtime.sensors import SensorModel
    except ModuleNotFoundError as exc:
        if exc.name == "flatslip.core.runtime.sensors":
            raise InvalidInputError("sensor noise was requested but flatslip.core.runtime.sensors is not available "
                                    "in this installation") from None
        raise
    return SensorModel(perturbations.sensor_noise, perturbations.sensor_seed)


def _with_expected_contact(m: Measurement, expected: np.ndarray | None) -> Measurement:
    """``dataclasses.replace(m, expected_contact=expected)``, without its per-field __init__ (every tick)."""
    fields = getattr(m, "__dict__", None)
    if type(m) is not Measurement or fields is None:
        return replace(m, expected_contact=expected)
    out = object.__new__(Measurement)
    vars(out).update(fields)
    vars(out)["expected_contact"] = expected
    return out


def _takes_expected_contact(backend) -> bool:
    """Whether ``backend.measure`` takes ``expected_contact`` by name (:meth:`Backend.measure`)."""
    import inspect

    try:
        parameter = inspect.signature(backend.measure).parameters.get("expected_contact")
    except (AttributeError, TypeError, ValueError):
        return False
    return parameter is not None and parameter.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD,
                                                        inspect.Parameter.KEYWORD_ONLY)


def _expected_contact(controller: Controller) -> np.ndarray | None:
    try:
        value = controller.expected_contact
    except Exception:  # noqa: BLE001 - a controller without a phase yet expects nothing
        return None
    if type(value) is np.ndarray and value.dtype == np.bool_:
        return value.copy()  # np.asarray(value, dtype=bool).copy() at half the cost (every tick)
    return None if value is None else np.asarray(value, dtype=bool).copy()


def _exception_event(t: float, exc: BaseException, default_layer: str) -> RunEvent:
    if isinstance(exc, PluginError):
        return RunEvent(t, exc.layer, exc.kind, str(exc), True)
    if isinstance(exc, SimulationError):
        return RunEvent(t, default_layer, "diverged", str(exc), True)
    return RunEvent(t, default_layer, "exception", f"{type(exc).__name__}: {exc}", True)


def simulate(
    backend: Backend,
    estimator: StateEstimator,
    controller: Controller,
    initial_state: RobotState,
    duration: float,
    control_period: float = 0.002,
    pushes: list[Push] | None = None,
    progress: Callable[[float, float], None] | None = None,
    stop_on_fall: bool = True,
    perturbations: Perturbations | None = None,
    on_flush: Callable[[RunResult], None] | None = None,
    flush_interval: float = 1.0,
    ground=None,
    branches: PushBranches | None = None,
) -> RunResult:
    """Run ``controller`` on ``backend`` for ``duration`` s of simulated time.

    The controller runs every ``control_period`` s (rounded to whole physics steps) and its
    torques are held between ticks. Pushes are applied at the first control tick at or after
    their time (waiting for a flight phase when ``in_flight``, or for a phase fraction, see
    :class:`Push`). ``perturbations`` adds sensor noise, state noise and actuation delay (module
    docstring; friction and payload are backend options, see
    :func:`flatslip.core.runtime.session.run_scenario`). ``on_flush(partial_result)`` is called every
    ``flush_interval`` s of simulated time. ``ground``: the simulated terrain's
    :class:`~flatslip.core.terrain.HeightMap` (None: flat floor at z = 0); the fall criterion's
    CoM height is measured above the ground under the CoM. ``branches``: pushes at which the
    process forks (:class:`PushBranches`; ``flatslip sweep``'s fork executor). Plugin and simulator failures end the run with a
    fatal :class:`RunEvent`; a ``KeyboardInterrupt`` ends it with ``interrupted`` set; neither
    raises.

    Raises:
        InvalidInputError: Bad ``perturbations`` (nothing is run).
    """
    return _RunLoop(backend, estimator, controller, duration, control_period, pushes, progress, stop_on_fall,
                    perturbations, on_flush, flush_interval, ground, branches).run(initial_state)



@contextlib.contextmanager
def _interrupts_at_tick_boundaries():
    """Defer SIGINT and a Python-level SIGTERM handler to the next control-tick boundary.

    Why: Python runs a signal handler at whatever bytecode comes next, and that can be inside a
    numba kernel's call (flatslip.core.numerics.jit). The dispatcher then returns a result with
    the ``KeyboardInterrupt`` pending, and Python turns it into a ``SystemError`` that a layer's
    error handling reports as a plugin failure (exit 3 instead of 130). Here the handlers only
    record the interrupt; the loop raises it between ticks, where the log holds whole ticks.
    Yields the list of pending ``KeyboardInterrupt`` exceptions (empty until a signal arrives).
    Outside the main thread, or when SIGINT has a custom handler, nothing is changed.
    """
    pending: list[KeyboardInterrupt] = []
    installed: list[tuple[int, object]] = []
    if threading.current_thread() is threading.main_thread():
        def defer(signum, frame, previous):
            if signum == signal.SIGINT:
                pending.append(KeyboardInterrupt())
                return
            try:  # the caller's SIGTERM handler (flatslip run raises KeyboardInterrupt("SIGTERM"))
                previous(signum, frame)
            except KeyboardInterrupt as exc:
                pending.append(exc)

        for signum in (signal.SIGINT, signal.SIGTERM):
            previous = signal.getsignal(signum)
            if (signum == signal.SIGINT and previous is signal.default_int_handler) or (
                    signum == signal.SIGTERM and callable(previous)):
                signal.signal(signum, functools.partial(defer, previous=previous))
                installed.append((signum, previous))
    try:
        yield pending
    finally:
        for signum, previous in installed:
            signal.signal(signum, previous)

class _RunLoop:
    """One closed-loop run of :func:`simulate`, in named steps: :meth:`start` (reset the backend,
    the estimator and the controller), then per control tick :meth:`tick` (the controller's
    torques, the log, the fall check, the pushes) and :meth:`step` (physics, measurement,
    divergence check, the next estimate), and :meth:`finish`.

    A step that ends the run records a fatal :class:`RunEvent` and returns ``None``/``False``.
    :attr:`layer` names the component whose call is under way, so that an unexpected exception
    is attributed to that component.
    """

    def __init__(self, backend: Backend, estimator: StateEstimator, controller: Controller, duration: float,
                 control_period: float, pushes: list[Push] | None, progress, stop_on_fall: bool,
                 perturbations: Perturbations | None, on_flush, flush_interval: float, ground=None,
                 branches: PushBranches | None = None):
        self.ground = ground
        if perturbations is not None:
            perturbations.validate()
        self.backend, self.estimator, self.controller = backend, estimator, controller
        self.duration, self.progress, self.stop_on_fall = duration, progress, stop_on_fall
        self.on_flush, self.flush_interval = on_flush, flush_interval
        self.sensors = _sensor_model(perturbations)  # built anyway: bad noise is bad input for any estimator
        if self.sensors is not None and getattr(estimator, "reads_sensors", True) is False:
            # Its noisy readings would be drawn for nobody (18 normals and a new Measurement per
            # tick, ~30 us): nothing else reads them (the log, metrics and sweep records come
            # from the true state), and the state noise has its own stream (state_rng).
            self.sensors = None
        self.state_noise = float(perturbations.state_noise) if perturbations is not None else 0.0
        self.state_rng = np.random.default_rng([int(perturbations.sensor_seed) if perturbations else 0, 0x57A7E])
        tick_dt = max(1, int(round(control_period / backend.dt))) * backend.dt
        self.steps_per_tick = max(1, int(round(control_period / backend.dt)))
        n_delay = int(round((perturbations.actuation_delay if perturbations else 0.0) / tick_dt))
        self.queue: deque[np.ndarray] = deque(np.zeros(6) for _ in range(n_delay))
        # Branch pushes wait in the same scheduler as the run's own: a push's landing depends only
        # on the phases seen, never on the other pushes pending, so each lands where it would alone.
        self.branches = branches
        self.branch_index = {id(p): i for i, p in enumerate(branches.pushes)} if branches is not None else {}
        self.scheduler = _PushScheduler([*(pushes or []), *(branches.pushes if branches else ())], tick_dt)
        self.log = RunLog()
        self.log_kept_at: float | None = None  # the tick of the last RunLog.keep_converted (forks)
        self.events: list[RunEvent] = []
        requested_delay = float(perturbations.actuation_delay) if perturbations else 0.0
        if abs(n_delay * tick_dt - requested_delay) > 1e-9:
            # Rounding to whole ticks can turn a small delay into none at all: say what was applied.
            self.events.append(RunEvent(0.0, "runner", "perturbation_rounded",
                                        f"actuation_delay {requested_delay:g} s applied as {n_delay} control tick(s) "
                                        f"of {tick_dt:g} s = {n_delay * tick_dt:g} s", False))
        self.dropped = 0
        self.est_times: list[float] = []
        self.step_times: list[float] = []
        self.fell, self.fall_time, self.fall_reason = False, None, None
        self.interrupted = False
        self.complete = False
        self.n_ticks = int(round(duration / tick_dt))
        self.layer = "backend"
        #: The last simulator state check_divergence found finite (estimate_from's shortcut).
        self.finite_state: RobotState | None = None
        #: Whether backend.measure takes the controller's expected contact (Backend.measure does):
        #: step() then has the measurement built with it, instead of estimate_from copying it to
        #: add it; ``with_expected`` is the last measurement built so.
        self.measure_takes_expected = _takes_expected_contact(backend)
        self.with_expected: Measurement | None = None
        self.wall0 = time.perf_counter()

    # -- records ------------------------------------------------------------------------------
    def add(self, event: RunEvent) -> None:
        """Record ``event`` (at most :data:`MAX_EVENTS` non-fatal ones; the rest are counted)."""
        if len(self.events) < MAX_EVENTS or event.fatal:
            self.events.append(event)
        else:
            self.dropped += 1

    def drain(self) -> None:
        """Record the failures the controller worked around since the last call."""
        for event in self.controller.drain_faults():
            self.add(event)

    def timings(self) -> dict[str, list[float]]:
        out = dict(self.controller.timings)
        out["estimator"] = self.est_times
        out["backend_step"] = self.step_times
        return out

    def result(self) -> RunResult:
        """The run so far (also what each flush writes)."""
        log, events = self.log, self.events
        fatal = next((e for e in events if e.fatal), None)
        sim_time = log.t[-1] - log.t[0] if log.t else 0.0
        return RunResult(log, self.fell, self.fall_time, self.fall_reason, None if fatal is None else
                         f"{fatal.layer} {fatal.kind}: {fatal.message}", time.perf_counter() - self.wall0, sim_time,
                         self.timings(), list(events), self.dropped, self.interrupted, self.complete)

    # -- steps --------------------------------------------------------------------------------
    def estimate_from(self, raw: Measurement, t: float) -> EstimatedState | None:
        """The estimate the controller sees for measurement ``raw``, or None after a fatal event."""
        m = raw if raw is self.with_expected else _with_expected_contact(raw, _expected_contact(self.controller))
        if self.sensors is not None:
            m = self.sensors.apply(m)
        t0 = time.perf_counter()
        try:
            est = self.estimator.update(m)
        except Exception as exc:  # noqa: BLE001 - a failing estimator ends the run, log kept
            self.add(_exception_event(t, exc, "estimator"))
            return None
        finally:
            self.est_times.append(time.perf_counter() - t0)
        # An estimate that passes the simulator's own state through (ground_truth) was checked
        # finite, and of the documented shapes, with it (check_divergence in step()): only its
        # contact flags and its time are left to check.
        bad = None if (type(est) is EstimatedState and est.state is self.finite_state
                       and _has_contact_shape(est)) else check_estimate(est)
        if bad is not None:
            self.add(RunEvent(t, "estimator", bad[0], bad[1], True))
            return None
        if self.state_noise > 0.0:
            est = perturb_estimate(est, self.state_noise, self.state_rng)
        return est

    def start(self, initial_state: RobotState) -> tuple[Measurement, EstimatedState | None]:
        """Reset the backend to ``initial_state``, then the estimator and the controller; the first
        measurement and estimate (None when a reset failed)."""
        self.layer = "backend"
        self.backend.reset(initial_state)
        measurement = self.backend.measure()
        try:
            first = replace(measurement, expected_contact=_expected_contact(self.controller))
            self.estimator.reset(first if self.sensors is None else self.sensors.apply(first))
        except Exception as exc:  # noqa: BLE001
            self.add(_exception_event(measurement.t, exc, "estimator"))
        estimate = self.estimate_from(measurement, measurement.t) if not self.events else None
        if estimate is not None:
            try:
                self.controller.reset(estimate)
            except Exception as exc:  # noqa: BLE001
                self.add(_exception_event(measurement.t, exc, "controller"))
                estimate = None
            self.drain()
        return measurement, estimate

    def tick(self, measurement: Measurement, estimate: EstimatedState) -> tuple[np.ndarray, float] | None:
        """One control tick at ``measurement``: the controller's torques, the log row, the fall
        check and the pushes due. Returns (torques to apply now (6,) N·m, t), or None to stop."""
        backend, controller = self.backend, self.controller
        self.layer = "backend"
        truth = measurement.true_state if measurement.true_state is not None else backend.get_state()
        contact = measurement.contact if measurement.contact is not None else backend.contacts()
        t = truth.t
        try:
            tau_cmd = _as_float(controller.tick(estimate))
            if tau_cmd.shape != (6,):
                raise PluginError("controller", "bad_shape",
                                  f"controller returned torques of shape {tau_cmd.shape}; expected (6,)")
            # Python's sum of the six floats: a quarter of ndarray.sum (the element-wise test decides).
            if not math.isfinite(sum(tau_cmd.tolist())) and not np.all(np.isfinite(tau_cmd)):
                raise PluginError("controller", "non_finite",
                                  f"controller returned non-finite torques {tau_cmd}; expected 6 finite values")
        except Exception as exc:  # noqa: BLE001 - any plugin failure ends the run with its log kept
            self.drain()
            self.add(_exception_event(t, exc, "controller"))
            return None
        self.drain()
        self.queue.append(tau_cmd)
        tau = self.queue.popleft()
        self.layer = "controller"
        phase = int(controller.phase)
        self.layer = "backend"
        com = backend.com()
        feet = backend.foot_positions()
        self.layer = "runner"
        self.log.append(truth, com, tau, contact.in_contact, feet, controller.command_speed, phase, estimate)
        com_z = float(com[0][2])
        if self.ground is not None:
            com_z -= float(self.ground.height(float(com[0][0]), float(com[0][1])))
        reason = detect_fall(com_z, truth.base_quat, contact.other_ground_contact)
        if reason is not None and not self.fell:
            self.fell, self.fall_time, self.fall_reason = True, t, reason
            if self.stop_on_fall:
                return None
        self.scheduler.observe(t, phase)
        for push, fraction in self.scheduler.due(t, phase) if self.scheduler.pending else ():
            if id(push) in self.branch_index:
                if self.branches is not None and self.log_kept_at != t:
                    # Before the first fork of the tick: each branch then converts only its own rows.
                    self.log.keep_converted()
                    self.log_kept_at = t
                if self.branches is None or not self.branches.fork(self.branch_index[id(push)]):
                    continue  # the trunk runs on unpushed (or a branch skips the others due now)
                # This process is the branch that takes this push: the others are not its own.
                self.scheduler.pending = [p for p in self.scheduler.pending if id(p) not in self.branch_index]
                self.branches = None
            # The backend's IMU feels the push in the next measurement (Backend._feel_impulse).
            self.layer = "backend"
            backend.apply_base_impulse(np.asarray(push.impulse, dtype=float))
            self.layer = "runner"
            self.log.pushes.append([t, *np.asarray(push.impulse, dtype=float)])
            self.log.push_phase.append([phase, fraction])
        return tau, t

    def step(self, tau: np.ndarray, t: float) -> Measurement | None:
        """Hold ``tau`` over one control period of physics and measure; None to stop (a simulator
        failure or divergence)."""
        backend = self.backend
        # The controller's expectation for the measurement (estimate_from's, fetched here: the
        # controller does not change between its tick and the estimate).
        expected = _expected_contact(self.controller) if self.measure_takes_expected else None
        t0 = time.perf_counter()
        try:
            backend.step(tau, self.steps_per_tick)
            if self.measure_takes_expected:
                measurement = self.with_expected = backend.measure(expected_contact=expected)
            else:
                measurement = backend.measure()
        except Exception as exc:  # noqa: BLE001 - a simulator failure ends the run with its log kept
            self.add(_exception_event(t, exc, "backend"))
            return None
        finally:
            self.step_times.append(time.perf_counter() - t0)
        new_truth = measurement.true_state if measurement.true_state is not None else backend.get_state()
        try:
            diverged = check_divergence(new_truth)
        except PluginError as exc:  # a state of the wrong shape: the run ends with its log kept
            self.add(_exception_event(t, exc, "backend"))
            return None
        if diverged is not None:
            self.add(RunEvent(float(new_truth.t) if math.isfinite(new_truth.t) else t, "backend", "diverged",
                              diverged, True))
            return None
        if type(new_truth) is RobotState:
            self.finite_state = new_truth  # every value finite (check_divergence)
        return measurement

    def finish(self) -> RunResult:
        """Report the pushes that never landed, the last progress, and the result."""
        log = self.log
        if self.complete or (self.fell and not self.stop_on_fall):
            # A push that never landed leaves a run looking unperturbed: say so.
            for push in self.scheduler.pending:
                when = f"in a {push.phase} phase at {push.phase_fraction:g} of it" if push.phase else (
                    "in flight" if push.in_flight else "")
                self.add(RunEvent(log.t[-1] if log.t else 0.0, "runner", "push_not_applied",
                                  f"the push of {np.asarray(push.impulse, float).tolist()} N·s due at {push.time:g} s "
                                  f"{when} did not land before the end of the run", False))
        if self.progress is not None and log.t:
            self.progress(log.t[-1], self.duration)
        return self.result()

    def run(self, initial_state: RobotState) -> RunResult:
        """:meth:`start`, then :meth:`tick` and :meth:`step` for every control period, then
        :meth:`finish`; an interrupt or an unexpected exception ends the run as a fatal event."""
        progress, on_flush = self.progress, self.on_flush
        try:
            measurement, estimate = self.start(initial_state)
            next_flush = measurement.t + self.flush_interval
            last_progress = time.perf_counter()
            tick_index = 0
            with _interrupts_at_tick_boundaries() as pending:
                while estimate is not None and tick_index < self.n_ticks:
                    if pending:
                        raise pending[0]
                    tick_index += 1
                    ticked = self.tick(measurement, estimate)
                    if ticked is None:
                        break
                    measurement = self.step(*ticked)
                    if measurement is None:
                        break
                    estimate = self.estimate_from(measurement, measurement.t)
                    if estimate is None:
                        break
                    if on_flush is not None and measurement.t >= next_flush - 1e-9:
                        next_flush += self.flush_interval
                        try:
                            on_flush(self.result())
                        except Exception as exc:  # noqa: BLE001 - a failed flush must not lose the run
                            self.add(RunEvent(measurement.t, "runner", "flush_failed", f"{type(exc).__name__}: {exc}",
                                              False))
                    if progress is not None and time.perf_counter() - last_progress > 0.5:
                        progress(measurement.t, self.duration)
                        last_progress = time.perf_counter()
                else:
                    self.complete = estimate is not None
                if pending:
                    raise pending[0]
        except KeyboardInterrupt as exc:
            self.interrupted = True
            why = f"KeyboardInterrupt: {exc}" if str(exc) else "KeyboardInterrupt"
            self.add(RunEvent(self.log.t[-1] if self.log.t else 0.0, "runner", "interrupted",
                              f"the run was interrupted ({why}); the log is kept up to the last whole tick", True))
        except Exception as exc:  # noqa: BLE001 - anything else (a backend's com(), a controller's phase, ...)
            import traceback

            frame = traceback.extract_tb(exc.__traceback__)[-1]
            self.add(RunEvent(self.log.t[-1] if self.log.t else 0.0, self.layer, "exception",
                              f"{type(exc).__name__}: {exc} (in {frame.name}, {Path(frame.filename).name}:"
                              f"{frame.lineno})", True))
        return self.finish()
