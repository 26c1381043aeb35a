"""The full-body running controller: the paper's Fig. 2 on the 12-DoF robot.

At every control tick (500 Hz) :class:`RunningController`

1. turns the estimator's :class:`~flatslip.core.types.EstimatedState` into centroidal data with
   pinocchio (:class:`~flatslip.core.numerics.robot_dynamics.RobotDynamics`: CoM, feet's lowest points),
2. runs the planning stack (:class:`~flatslip.core.control.locomotion.LocomotionStack`: mode organizer,
   stance and foothold planners on contact events, MPC at 30 Hz and at events),
3. shapes the swing-foot references into smooth trajectories (:func:`~flatslip.core.control.swing.min_jerk`),
4. and asks the whole-body controller for joint torques.

It only ever sees what the estimator gives it; the runner holds the torques between ticks.

Failures: a WBC returning ``ok=False`` (its own documented fallback torques are used) or raising
:class:`~flatslip.core.errors.SolverError` (the previous tick's torques are held) is counted in
``wbc_failures`` and recorded as a fault for the runner (:meth:`RunningController.drain_faults`);
a WBC raising anything else, or returning torques that are not 6 finite values, raises
:class:`~flatslip.core.errors.PluginError` (the runner stops the run). The planning stack's
faults are described in :mod:`flatslip.core.control.locomotion` ("Failures").
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass

import numpy as np

from flatslip.core.control.locomotion import (
    FLIGHT,
    LocomotionStack,
    build_locomotion_stack,
    checked_array,
    command_key,
)
from flatslip.core.conventions import euler_zyx_from_quat
from flatslip.core.errors import InvalidInputError, PluginError, SolverError
from flatslip.core.events import Phase, RunEvent
from flatslip.core.interfaces import WholeBodyController
from flatslip.core.numerics.robot_dynamics import RobotDynamics, centroidal_numbers, shared_dynamics
from flatslip.core.numerics.so3 import dot3
from flatslip.core.robot import RobotModel
from flatslip.core.types import (
    SPEED_CORRECTION_MAX,
    CentroidalState,
    EstimatedState,
    GaitCommand,
    WBCCommand,
    WBCOutput,
    maker,
    replaced,
)


@dataclass
class SwingConfig:
    """Swing-leg shaping (the paper's section II.C on the full robot).

    Attributes:
        blend_time: Time over which a swing foot's horizontal reference moves from its
            lift-off point to the planned foothold, s. The target itself keeps moving as the
            foothold planner re-plans; the blend only removes the jump at lift-off. A foot
            that lifts off to step again at once (two stances on one foot) has only the
            flight: its blend lasts at most ``blend_fraction`` of the predicted time to its
            touchdown (after the 6.5 N·s push at 0.1 of a stance that flight lasted 0.095 s,
            and with the full blend the foot landed 0.14 m short of its foothold).
        blend_fraction: See ``blend_time``.
        max_speed: Largest swing-foot velocity reference, m/s.
        max_acceleration: Largest swing-foot feedforward acceleration, m/s².
        knee_margin: How far from the knee's straight-leg stop the swing reference stays,
            rad: the reference is kept within the reach of its hip flexion axis that a knee
            bent this much beyond its lower limit gives (0.3 rad: 0.388 m on the reference
            biped, against 0.398 m at the stop). Not in the paper. The horizontal blend runs
            in the world frame from the lift-off point to a world-fixed foothold, while the
            hip moves on at the running speed: above 1.3 m/s the trailing foot, left behind
            just after lift-off, straightened its knee into the stop, and late in the swing the
            leading foot reached 0.3 m ahead of the CoM at clearance height. At the stop the
            joint-limit rule demands a braking knee acceleration, and with the swing task's
            weight (10⁶ against 1 for the CoM) the whole-body QP met it by moving the base
            through the stance foot: ground forces at the friction limit and at 400 N, stance
            torques at their limits, 0.9 rad/s of roll rate at a lift-off (1.4 m/s, MuJoCo).
            None: no limit.
    """

    blend_time: float = 0.15
    blend_fraction: float = 0.6
    max_speed: float = 4.0
    max_acceleration: float = 30.0
    knee_margin: float | None = 0.3


@dataclass
class ExtensionRelease:
    """Early lift-off of a stance leg that runs out of extension (not in the paper).

    The stance planner's SLIP leg lies in the sagittal plane. When the CoM moves sideways over
    and past the stance foot (a lateral push toward the stance foot's side), the real hip-to-
    foot distance outgrows the leg before the planned lift-off: the knee then straightened at
    27 rad/s into its lower stop during the 6.5 N·s push at 0.1 of a stance, and the impact
    gave the base 1.2 rad/s of roll and 1.8 rad/s of pitch in 6 ms. The stance is therefore
    released (the foot becomes a swing foot) once the CoM rises and the knee is closer to its
    lower stop than the distance it needs to stop at ``deceleration`` plus ``margin``.

    Attributes:
        deceleration: Braking acceleration of the knee assumed for the stop distance, rad/s².
        margin: Extra distance to the knee's lower stop, rad.
    """

    deceleration: float = 1000.0
    margin: float = 0.05


@dataclass
class SpeedAdaptation:
    """Speed regulation: a feedforward identified on the robot plus a per-stride loss observer.

    The planners regulate speed on the SLIP: every stance plan lifts off at the speed they are
    given, and the foothold planner re-plans the touchdown angle from the measured flight. The
    full robot lifts off at a different speed than planned, by an amount that depends on the
    speed (leg mass, the rolling foot, the WBC's tracking, the swing foot landing 0.01-0.02 rad
    behind its planned angle): 0.016 m/s slow at 0.3 m/s, 0.02-0.04 m/s slow at 0.6-1.1 m/s
    (README, "Speed regulation across the envelope"). The planners are given
    ``command.speed + bias`` with

        bias = feedforward(command.speed) + residual,

    * **feedforward**: a table of the bias that makes the steady flight speed equal the
      command, against the commanded speed (linear interpolation, odd in the speed: a backward
      command is the mirror image). It was identified from the robot's own runs on both
      backends (one table for both): steady runs at each tabulated speed, the flight-speed error
      measured from ``log.npz``, the table set to minus it (one iteration from a zero table; the
      residual covers the rest); ``python docs/identify_speed_feedforward.py`` does it (and can
      iterate) and prints the table.
    * **residual**: what the table misses, observed at every flight: the flight speed (the mean
      of the estimated forward CoM velocity over the flight so far; constant in flight) against
      the lift-off speed the last stance plan asked for. ``plan speed - flight speed`` is the
      bias that stride needed; the residual moves by ``gain`` times its difference from the
      current bias (clipped to ``max_step``) while the flight goes on, so the next touchdown's
      foothold and stance plan use it: the correction acts within the stride that showed the
      error. It observes the robot's loss, not the speed error, so a push (a speed error the
      planners correct by themselves) does not wind it up, and it decays by
      ``exp(-|Δv_cmd| / command_scale)`` when the command moves (the loss changes with speed:
      the old integrator carried a 0.1 m/s correction from 0.3 to 0.6 m/s and overshot by
      0.126 m/s).

    * **command steps in stages**: from one touchdown to the next the commanded speed the
      planners see moves by at most ``max_command_step`` (0.6 m/s); ramps (0.05 m/s per stride
      at 0.15 m/s²) and steps up to 0.6 m/s are unchanged. From hopping in place a step to
      1.1 m/s in one stance put the foot 0.26 rad behind the CoM, pitched the body by 0.25 rad
      at the next touchdown and fell in one of two runs per backend.

    Metrics always compare with the user's command. The total stays within
    ±:data:`flatslip.core.types.SPEED_CORRECTION_MAX`, so with any accepted command the
    planners' speed stays inside :data:`flatslip.core.types.PLANNER_SPEED_LIMIT`.

    Attributes:
        speeds: Commanded speeds of the feedforward table, m/s, increasing, >= 0, shape (K,).
        feedforward: The bias at those speeds, m/s, shape (K,).
        gain: Fraction of the observed bias error taken into the residual per flight (1 would
            be deadbeat on a constant loss; estimator noise in the flight speed argues for less).
        max_step: Largest change of the residual per flight, m/s (a push in stance makes one
            lift-off far off its plan: that is not a model error).
        max_residual: Bound of the residual, m/s.
        max_change: Largest speed change, m/s, that a stance may plan and still be observed.
        command_scale: Command change over which the residual decays by 1/e, m/s.
        max_command_step: Largest change, m/s, of the commanded speed the planners see from one
            touchdown to the next (a command step larger than that is taken in stages).
    """

    speeds: tuple[float, ...] = (0.0, 0.3, 0.6, 0.9, 1.1, 1.5)
    # Identified (class docstring; docs/results/speed-feedforward): minus the mean of the two
    # backends' steady flight-speed errors with no correction, 6 s runs, the last 3 s
    # (MuJoCo / PyBullet: -0.016/-0.016 at 0.3, -0.021/-0.022 at 0.6, -0.031/-0.036 at 0.9,
    # -0.033/-0.041 at 1.1 m/s). 0 at 0 m/s (odd in the speed; measured -0.004/-0.003). At
    # 1.5 m/s the uncorrected run fell on both backends, so that entry is the 0.9-1.1 m/s
    # slope extrapolated; the residual observer covers what it misses.
    feedforward: tuple[float, ...] = (0.0, 0.016, 0.0215, 0.034, 0.037, 0.043)
    gain: float = 0.5
    max_step: float = 0.05
    max_residual: float = 0.08
    max_change: float = 0.1
    command_scale: float = 0.1
    max_command_step: float = 0.6

    def __post_init__(self) -> None:
        speeds = np.asarray(self.speeds, float)
        ff = np.asarray(self.feedforward, float)
        if speeds.ndim != 1 or speeds.shape != ff.shape or speeds.size < 1:
            raise InvalidInputError(f"SpeedAdaptation: speeds and feedforward must be 1-D of equal length, got "
                                    f"{speeds.shape} and {ff.shape}")
        if not (np.all(np.isfinite(speeds)) and np.all(np.isfinite(ff)) and np.all(speeds >= 0)
                and np.all(np.diff(speeds) > 0)):
            raise InvalidInputError(f"SpeedAdaptation: speeds must be finite, >= 0 and increasing, feedforward "
                                    f"finite; got speeds {list(speeds)}, feedforward {list(ff)}")
        if speeds[0] == 0.0 and ff[0] != 0.0:
            raise InvalidInputError(f"SpeedAdaptation: the feedforward is odd in the speed, so it must be 0 at "
                                    f"0 m/s, got {ff[0]}")
        if np.any(np.abs(ff) > SPEED_CORRECTION_MAX):
            raise InvalidInputError(f"SpeedAdaptation: |feedforward| must be at most SPEED_CORRECTION_MAX = "
                                    f"{SPEED_CORRECTION_MAX} m/s, got {list(ff)}")
        for name in ("gain", "max_step", "max_residual", "max_change", "command_scale", "max_command_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"SpeedAdaptation: {name} must be a finite number >= 0, got {v!r}")
        if not 0 <= self.gain <= 1:
            raise InvalidInputError(f"SpeedAdaptation: gain must be in [0, 1] per flight, got {self.gain!r}")
        if self.max_command_step <= 0:
            raise InvalidInputError(f"SpeedAdaptation: max_command_step must be > 0 m/s, got {self.max_command_step!r}")
        if self.command_scale <= 0:
            raise InvalidInputError(f"SpeedAdaptation: command_scale must be > 0 m/s, got {self.command_scale!r}")
        # The table as float lists for _interp (called every tick; np.interp on one scalar costs
        # several times the arithmetic).
        self._xp, self._fp = speeds.tolist(), ff.tolist()

    def feedforward_at(self, speed: float) -> float:
        """The feedforward bias at a commanded signed speed, m/s (odd in the speed)."""
        v = abs(float(speed))
        return math.copysign(_interp(v, self._xp, self._fp), float(speed))

    @classmethod
    def off(cls) -> SpeedAdaptation:
        """No correction at all: the planners get the user's command (for identification)."""
        return cls(feedforward=(0.0,) * len(cls.speeds), gain=0.0, max_step=0.0, max_residual=0.0)


class RunningController:
    """Planning stack + whole-body controller, driven by :func:`flatslip.core.runtime.runner.simulate`.

    Args:
        robot: The robot model (for pinocchio terms).
        stack: The planning stack with its stance planner, foothold planner and MPC.
        wbc: The whole-body controller.
        command: ``command(t) -> GaitCommand``, the running command schedule.
        swing: Swing-leg shaping parameters.
    """

    #: :meth:`_feedforward`'s last (speed, bias); a class default, so that a subclass that sets up only
    #: ``speed_adaptation`` (as the envelope tests' probe does) can call :meth:`_bias`.
    _ff_last: tuple[float, float] | None = None
    #: :meth:`_adapted`'s last (command, bias) (a class default, as ``_ff_last``).
    _adapted_src: tuple[object, float] = (None, math.nan)
    #: :meth:`_governed`'s last (command, anchor, step, result) and :meth:`_adapt_speed`'s last
    #: unobserved (command, residual, residual command, bias) (class defaults, as ``_ff_last``).
    _governed_last: tuple = (None, None, None, None)
    _bias_last: tuple = (None, None, None, None)

    def __init__(self, robot: RobotModel, stack: LocomotionStack, wbc: WholeBodyController, command,
                 swing: SwingConfig | None = None, speed_adaptation: SpeedAdaptation | None = None,
                 extension_release: ExtensionRelease | None = None):
        self.robot = robot
        self.extension_release = extension_release or ExtensionRelease()
        knees = [i for i, name in enumerate(robot.joint_names) if name.endswith("knee")]
        self._knee = knees if len(knees) == 2 else None
        self._joint_lower = np.array(robot.joint_lower, float)  # once, not per tick (writable: a kernel argument)
        self.swing = swing or SwingConfig()
        # One rigid-body pass per tick: with a WBC that offers its RobotDynamics (tsc_qp), centroidal()
        # runs the WBC's full update, which the WBC's compute() on the same state then finds done.
        shared = shared_dynamics(wbc, robot)
        self._one_pass = shared is not None
        self.dynamics = shared if shared is not None else RobotDynamics(robot)
        self._reach = self._swing_reach(robot)
        # The hip flexion joints' placements in the dynamics' data, which every forward
        # kinematics updates in place (pinocchio returns references into data.oMi; a test checks
        # that they follow it): looked up once, not twice per tick.
        self._hips = None if self._reach is None else [self.dynamics.data.oMi[j] for j in self._reach[0]]
        #: (t, foot) of every stance released early by :class:`ExtensionRelease`.
        self.released: list[tuple[float, int]] = []
        self.stack = stack
        self.wbc = wbc
        self.command = command
        self.speed_adaptation = speed_adaptation or SpeedAdaptation()
        #: The correction added to the commanded speed for the planners, m/s (SpeedAdaptation).
        self.speed_bias = 0.0
        self._residual = 0.0  # committed at the last touchdown
        self._residual_cmd = 0.0  # the commanded speed it was committed at
        self._governor_anchor = 0.0  # the governed commanded speed at the last touchdown, m/s
        self._flight_sum, self._flight_n = 0.0, 0
        self._flight_plan = None
        self._flight_last: tuple[float, list[float]] | None = None
        self._n_events = 0
        self._wbc_times: list[float] = []
        self._tick_times: list[float] = []
        # The swing shaping's state, which command_references updates: per foot the lift-off point
        # (2, 3), m; the last tick's stance flags (0/1), each foot's lift-off time and blend time
        # (s), whether there is a last tick (0/1) and its time (s), in _swing_state (8,); the last
        # tick's swing references, positions (m) and velocities (m/s), (2, 2, 3); the final stance
        # flags and the releases of the tick (4,).
        self._swing_start = np.zeros((2, 3))
        blend = float(self.swing.blend_time)
        self._swing_state = np.array([0.0, 0.0, -math.inf, -math.inf, blend, blend, 0.0, -math.inf])
        self._prev = np.zeros((2, 2, 3))
        self._flags = np.zeros(4, bool)
        # The hip flexion axes' positions: views of the placements' translations, which every
        # forward kinematics updates in place (a test checks it); zeros without a reach limit.
        if self._hips is None:
            self._hip0 = self._hip1 = np.zeros(3)
            self._reach_m = -1.0
        else:
            self._hip0, self._hip1 = self._hips[0].translation, self._hips[1].translation
            self._reach_m = float(self._reach[1])
        self._cmd: GaitCommand | None = None
        self._adapted_key: bytes | object | None = None  # _adapted(): the last key and result
        self._adapted_last: GaitCommand | None = None
        self._adapted_src = (None, math.nan)
        self.last_command: WBCCommand | None = None
        self.wbc_failures = 0
        self._faults: list[RunEvent] = []
        self._tau_last = np.zeros(6)
        self._estimate: EstimatedState | None = None  # this tick's (for the release)

    # -- Controller protocol (flatslip.core.runtime.runner) ---------------------------------------------
    @property
    def phase(self) -> Phase:
        """The gait phase of the planning stack."""
        return self.stack.phase

    @property
    def expected_contact(self) -> np.ndarray:
        """Which feet the controller holds on the ground now, (2,) bool (left, right).

        The stance flags of the last tick's whole-body command: True for the stance foot from
        the touchdown the mode organizer accepted until the controller releases it (its stance
        plan is over and the CoM rises: the planned lift-off), False in flight. After
        :meth:`reset` and before the first tick, the stance foot of the organizer's phase.
        It is what the controller commanded, not a sensor reading (the runner copies it into
        :attr:`Measurement.expected_contact <flatslip.core.types.Measurement>`). It announces
        lift-offs, but never a touchdown: the organizer enters a stance only once the estimate
        shows a foot on the ground, so an estimator that trusted it alone would never see one
        and must detect touchdowns from its sensors.
        """
        if self.last_command is not None:
            return np.asarray(self.last_command.stance, bool).copy()
        out = np.zeros(2, bool)
        foot = self.stack.organizer.stance_foot
        if foot is not None:
            out[foot] = True
        return out

    @property
    def command_speed(self) -> float:
        return float(self._cmd.speed) if self._cmd is not None else float("nan")

    @property
    def timings(self) -> dict[str, list[float]]:
        out = dict(self.stack.timings.as_dict())
        out["wbc"] = self._wbc_times
        out["controller"] = self._tick_times
        return out

    def _swing_reach(self, robot: RobotModel) -> tuple[list[int], float] | None:
        """(pinocchio joint ids of the two hip flexion joints, the largest distance in m from a
        flexion axis to its foot-sphere centre that the swing reference may ask for), or None
        (no limit: ``knee_margin`` None, or a model without two knees and two hip flexions)."""
        margin = self.swing.knee_margin
        flex = [name for name in robot.joint_names if name.endswith("hip_flexion")]
        if margin is None or self._knee is None or len(flex) != 2:
            return None
        l1, l2 = (float(x) for x in robot.leg_lengths)
        knee = float(np.asarray(robot.joint_lower, float)[self._knee[0]]) + float(margin)
        reach = math.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * math.cos(knee))
        return [self.dynamics.model.getJointId(name) for name in flex], reach

    def centroidal(self, estimate: EstimatedState) -> CentroidalState:
        """Centroidal view of the estimated state (CoM and feet from pinocchio)."""
        state = estimate.state
        if self._one_pass:
            # The WBC's pass (shared_dynamics): CoM and feet are among its terms.
            self.dynamics.update(state)
            # [com | com_vel | euler | feet (2, 3)] in one fresh array
            x = centroidal_numbers(self.dynamics, state.base_quat)
            return _centroidal_state(t=estimate.t, com_pos=x[0:3], com_vel=x[3:6], euler=x[6:9],
                                     omega=state.base_ang_vel, foot_pos=x[9:15].reshape(2, 3),
                                     contact=np.asarray(estimate.contact, bool))
        # Only the CoM and the feet (one forward kinematics): the WBC computes the full
        # dynamics terms itself.
        com, com_vel, _, feet = self.dynamics.com_and_feet(state)
        # Every field given, without the frozen __init__'s per-field setattr (every tick).
        return _centroidal_state(t=estimate.t, com_pos=com, com_vel=com_vel,
                                 euler=euler_zyx_from_quat(state.base_quat), omega=state.base_ang_vel,
                                 foot_pos=feet, contact=np.asarray(estimate.contact, bool))

    def reset(self, estimate: EstimatedState) -> None:
        centroidal = self.centroidal(estimate)
        self._cmd = self.command(estimate.t)
        self._residual, self._residual_cmd = 0.0, float(self._cmd.speed)
        self._governor_anchor = float(self._cmd.speed)
        self._flight_sum, self._flight_n, self._flight_plan, self._flight_last = 0.0, 0, None, None
        self.speed_bias = self._bias(self._cmd, self._residual)
        self.stack.reset(centroidal, self._adapted(self._cmd))
        self.last_command = None  # expected_contact then follows the organizer's phase
        self._n_events = len(self.stack.events)
        self._swing_start = np.array(centroidal.foot_pos, float)
        # No last stance, no lift-off time (the first swing starts in flight: no lift-off to blend
        # from), no last tick; the blend times stay.
        self._swing_state[[0, 1, 2, 3, 6, 7]] = [0.0, 0.0, -math.inf, -math.inf, 0.0, -math.inf]

    def tick(self, estimate: EstimatedState) -> np.ndarray:
        t_tick = time.perf_counter()
        centroidal = self.centroidal(estimate)
        self._cmd = self.command(estimate.t)
        governed = self._governed(self._cmd)
        # The stack's command with this controller's early release and swing shaping (swing_args),
        # in one compiled call.
        self._estimate = estimate
        command = self.stack.tick(centroidal, self._adapted(governed), self)
        self._adapt_speed(centroidal, governed)
        self.last_command = command
        t0 = time.perf_counter()
        try:
            out = self.wbc.compute(estimate.state, command)
        except SolverError as exc:
            self._wbc_times.append(time.perf_counter() - t0)
            self.wbc_failures += 1
            self._faults.append(RunEvent(float(estimate.t), "wbc", "qp_failure",
                                         f"SolverError: {exc}; the previous tick's torques are held", False))
            self._tick_times.append(time.perf_counter() - t_tick)
            return self._tau_last.copy()
        except Exception as exc:
            raise PluginError("wbc", "exception", f"{type(exc).__name__}: {exc}") from exc
        self._wbc_times.append(time.perf_counter() - t0)
        if not isinstance(out, WBCOutput):
            raise PluginError("wbc", "bad_shape", f"compute() returned {type(out).__name__}; expected a WBCOutput")
        tau = out.tau
        # checked_array's fast path with Python's sum of the six floats (a quarter of ndarray.sum;
        # a sum that is not finite, or anything else, goes through checked_array's checks).
        if not (type(tau) is np.ndarray and tau.dtype == np.float64 and tau.shape == (6,)
                and math.isfinite(sum(tau.tolist()))):
            tau = checked_array("wbc", "WBCOutput.tau", tau, (6,))
        if not out.ok:
            self.wbc_failures += 1
            self._faults.append(RunEvent(float(estimate.t), "wbc", "qp_failure",
                                         f"{out.status} (the WBC's own fallback torques are used)", False))
        self._tau_last = tau
        self._tick_times.append(time.perf_counter() - t_tick)  # the whole tick, WBC included
        return tau

    def drain_faults(self) -> list[RunEvent]:
        """Faults worked around since the last call, in time order, from the planning stack and
        the WBC; the runner records them as events."""
        if not (self._faults or self.stack.faults):
            return []  # the normal tick: nothing to sort
        out = self.stack.drain_faults() + self._faults
        self._faults = []
        return sorted(out, key=lambda f: f.t)

    # -- early lift-off ------------------------------------------------------------------------
    def release_flags(self, state: CentroidalState, stance: list[bool]) -> list[bool]:
        """:class:`~flatslip.core.control.locomotion.SwingShaper`: the stance flags after releasing a
        stance foot whose knee is about to hit its lower stop (:class:`ExtensionRelease`); each
        release is recorded in :attr:`released`. On known terrain only (the stack computes the
        targets there in Python); blind, :func:`~flatslip.core.control.kernels.command_references`
        decides with the same floats. The released foot's force is zeroed and its target lifted
        toward the foothold by the stack's command."""
        if self._knee is None or state.com_vel[2] <= 0.0 or not (stance[0] or stance[1]):
            return stance
        cfg = self.extension_release
        q, qd = self._estimate.state.q, self._estimate.state.qd
        lower = self._joint_lower
        out = stance
        for foot in (0, 1):
            if not stance[foot]:
                continue
            j = self._knee[foot]
            closing = min(float(qd[j]), 0.0)
            if q[j] - lower[j] < closing * closing / (2.0 * cfg.deceleration) + cfg.margin:
                if out is stance:
                    out = list(stance)
                out[foot] = False
                self.released.append((float(state.t), foot))
        return out

    # -- speed regulation (SpeedAdaptation) -------------------------------------------------------
    def _adapted(self, command: GaitCommand) -> GaitCommand:
        # The same command and bias as the last tick's (bit for bit) reuse its result (a frozen
        # GaitCommand): most ticks then build none. The same command object (the scenario's
        # while its schedules hold) with an equal bias of the same sign is that, without packing
        # the key.
        bias = self.speed_bias
        src = self._adapted_src
        if (command is src[0] and bias == src[1] and self._adapted_last is not None
                and (bias != 0.0 or math.copysign(1.0, bias) == math.copysign(1.0, src[1]))):
            return self._adapted_last
        self._adapted_src = (command, bias)
        key = command_key(command, bias, 0.0)
        if key == self._adapted_key and type(command) is type(self._adapted_last):
            return self._adapted_last
        out = replaced(command, speed=command.speed + self.speed_bias)
        self._adapted_key, self._adapted_last = key, out
        return out

    def _feedforward(self, speed: float) -> float:
        """:meth:`SpeedAdaptation.feedforward_at`, kept for the last speed (every tick)."""
        last = self._ff_last
        if last is not None and last[0] is speed:
            return last[1]
        ff = self.speed_adaptation.feedforward_at(speed)
        self._ff_last = (speed, ff)
        return ff

    def _bias(self, command: GaitCommand, residual: float) -> float:
        total = self._feedforward(command.speed) + residual
        return float(min(max(total, -SPEED_CORRECTION_MAX), SPEED_CORRECTION_MAX))

    def _decayed_residual(self, command: GaitCommand) -> float:
        cfg = self.speed_adaptation
        return self._residual * math.exp(-abs(command.speed - self._residual_cmd) / cfg.command_scale)

    def _governed(self, command: GaitCommand) -> GaitCommand:
        """The command with its speed within ``max_command_step`` of the speed governed at the
        last touchdown (SpeedAdaptation's docstring)."""
        step = self.speed_adaptation.max_command_step
        last = self._governed_last
        if last[0] is command and last[1] is self._governor_anchor and last[2] == step:
            return last[3]  # the same command object and anchor (a float assigned at touchdowns)
        v = min(max(float(command.speed), self._governor_anchor - step), self._governor_anchor + step)
        out = command if v == command.speed else replaced(command, speed=v)
        self._governed_last = (command, self._governor_anchor, step, out)
        return out

    def _adapt_speed(self, state: CentroidalState, command: GaitCommand) -> None:
        """Update the bias after a tick (SpeedAdaptation's docstring): observe the flight, commit
        its observation at the touchdown that ends it. ``command`` is the governed command."""
        events = self.stack.events
        touched = len(events) > self._n_events and any(kind == "touchdown" for _, kind, _ in events[self._n_events:])
        self._n_events = len(events)
        if touched:
            residual = self._decayed_residual(command)
            self._governor_anchor = float(command.speed)
            # The flight is over: its observation is final (the estimate is no longer ballistic).
            self._residual, self._residual_cmd = self._observed(residual, command), float(command.speed)
            self._flight_sum, self._flight_n, self._flight_plan, self._flight_last = 0.0, 0, None, None
            residual = self._residual
        elif self.stack.phase == FLIGHT and self.stack.plan is not None and not self._pushed(state):
            heading = self.stack.heading_reference  # the frame the planners run in
            self._flight_sum += state.com_vel[0] * math.cos(heading) + state.com_vel[1] * math.sin(heading)
            self._flight_n += 1
            # The plan of the stance this flight left (at the touchdown tick the stack holds the next).
            self._flight_plan = self.stack.plan
            residual = self._observed(self._decayed_residual(command), command)
        else:
            # Nothing observed: the bias is a function of the command and the committed residual
            # alone, the last tick's while they are the same objects (the residual and its command
            # are floats assigned at touchdowns): most stance ticks compute no exp.
            last = self._bias_last
            if last[0] is command and last[1] is self._residual and last[2] is self._residual_cmd:
                self.speed_bias = last[3]
                return
            bias = self._bias(command, self._decayed_residual(command))
            self._bias_last = (command, self._residual, self._residual_cmd, bias)
            self.speed_bias = bias
            return
        self.speed_bias = self._bias(command, residual)

    def _pushed(self, state: CentroidalState) -> bool:
        """True once this flight's CoM velocity has left its ballistic course (a push): the
        flight then says nothing about the robot's loss and is not observed."""
        v = np.asarray(state.com_vel, float).tolist()
        previous, self._flight_last = self._flight_last, (state.t, v)
        if self._flight_n < 0:
            return True
        if previous is not None and self._flight_n > 0:
            t0, (ax, ay, az) = previous
            # v - v0 + (0, 0, g dt) and np.linalg.norm's sqrt(x.dot(x)) on floats: the same
            # operations (numpy's three-element dot sums in order: dot3), every tick in flight.
            jump = ((v[0] - ax) + 0.0, (v[1] - ay) + 0.0, (v[2] - az) + self.stack.srb.gravity * (state.t - t0))
            if math.sqrt(dot3(jump, jump)) > self.stack.config.disturbance_threshold:
                self._flight_sum, self._flight_n = 0.0, -1  # nothing more from this flight
                return True
        return False

    def _observed(self, residual: float, command: GaitCommand) -> float:
        """The residual after this flight's observation so far (unchanged without one)."""
        cfg = self.speed_adaptation
        if self._flight_n <= 0 or self._flight_plan is None:
            return residual
        v_flight = self._flight_sum / self._flight_n
        # The bias this stride needed: the robot flies at lift-off speed + loss, and the lift-off
        # speed planned (which already includes the bias it was given) minus the flight speed is
        # minus that loss.
        plan = self._flight_plan
        if abs(float(plan.liftoff.xd) - float(plan.xd[0])) > cfg.max_change:
            # A stance that changes the speed a lot (the first after a command step) loses more
            # than the steady gait: the hip torque it plans is not realised (0.3 -> 0.6 m/s: it
            # planned 0.608 and the robot flew at 0.487). That is a transient, not the loss.
            return residual
        needed = float(plan.liftoff.xd) - v_flight
        current = self._feedforward(command.speed) + residual
        step = min(max(cfg.gain * (needed - current), -cfg.max_step), cfg.max_step)
        return float(min(max(residual + step, -cfg.max_residual), cfg.max_residual))

    # -- swing shaping ----------------------------------------------------------------------------
    def swing_args(self) -> tuple:
        """:class:`~flatslip.core.control.locomotion.SwingShaper`: this tick's release and swing
        shaping arguments of :func:`~flatslip.core.control.kernels.command_references`, which
        does both: the early release (:class:`ExtensionRelease`, as :meth:`release_flags`) and smooth
        swing references with consistent velocities.

        The stack gives each swing foot a *target* (the foothold, at a clearance height or, in
        the falling part of the flight, at the height where a leg of rest length at the
        touchdown angle meets the ground). That target moves, with the CoM and with
        re-planning, but comes with zero velocity; a PD on a moving target with a zero velocity
        reference lags by K_D·v/K_P (5 cm at 1 m/s here). The horizontal part is blended in
        from the lift-off point over ``blend_time`` (:func:`~flatslip.core.control.swing.min_jerk`),
        and the velocity reference is the reference's own rate of change, clipped so that a
        re-planned target does not become an impulse. The acceleration feedforward matters: the
        falling-flight target follows the CoM down at -g, and without it a PD lags by g / K_P
        (1.1 cm at K_P = 900): the foot lands late and low. The reference is kept within reach
        of the hip flexion axis (``SwingConfig.knee_margin``), where this tick's centroidal()
        forward kinematics put the axes.
        """
        swing, release, est = self.swing, self.extension_release, self._estimate.state
        fh = self.stack.foothold
        knees = self._knee
        k0, k1 = (0, 0) if knees is None else knees
        return (knees is not None, est.q, est.qd, k0, k1, self._joint_lower, release.deceleration, release.margin,
                self._swing_state, swing.blend_time, swing.blend_fraction,
                math.nan if fh is None else float(fh.time_to_touchdown), 2.0, 3.0, self._swing_start, self._hip0,
                self._hip1, self._reach_m, self.dynamics.foot_radius, swing.max_speed, swing.max_acceleration,
                self._prev, self._flags)

    def record_release(self, t: float, flags: np.ndarray) -> None:
        """:class:`~flatslip.core.control.locomotion.SwingShaper`: the releases the kernel decided."""
        for foot in (0, 1):
            if flags[2 + foot]:
                self.released.append((float(t), foot))


#: ``CentroidalState(...)`` with every field named (flatslip.core.types.maker).
_centroidal_state = maker(CentroidalState)



def _interp(x: float, xp: list[float], fp: list[float]) -> float:
    """``np.interp(x, xp, fp)`` for one float, with numpy's own formula and special cases (the
    same bits; tests/test_fast_paths.py checks it): the end values outside ``xp``, ``fp[j]`` at a
    node, else ``slope (x - xp[j]) + fp[j]``, retried from the right node if that is NaN."""
    if x >= xp[-1]:
        return fp[-1]
    if x < xp[0]:
        return fp[0]
    j = bisect.bisect_right(xp, x) - 1
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    out = slope * (x - xp[j]) + fp[j]
    if out != out:
        out = slope * (x - xp[j + 1]) + fp[j + 1]
        if out != out and fp[j] == fp[j + 1]:
            out = fp[j]
    return out


def build_controller(robot: RobotModel, stance_planner, foothold_planner, mpc, wbc, command,
                     stack_config=None, swing: SwingConfig | None = None,
                     speed_adaptation: SpeedAdaptation | None = None, terrain=None) -> RunningController:
    """A :class:`RunningController` from components (as created by the registry).

    ``terrain``: the :class:`~flatslip.core.terrain.HeightMap` the planners know (a ``terrain``
    provider's), or None to run blind (flat ground at z = 0 assumed)."""
    stack = build_locomotion_stack(robot, stance_planner, foothold_planner, mpc, stack_config)
    stack.set_terrain(terrain)
    return RunningController(robot, stack, wbc, command, swing, speed_adaptation)


__all__ = ["FLIGHT", "ExtensionRelease", "RunningController", "SpeedAdaptation", "SwingConfig", "build_controller"]
