"""The kinematic Kalman-filter state estimator: the robot's state from its own sensors only.

Registered as the ``estimator`` named ``kinematic_kf``. It reads, from each
:class:`~flatslip.core.types.Measurement`, only what the robot's sensors and its controller give:

* ``imu_gyro`` (rad/s, base frame) and ``imu_accel`` (specific force a − g of the base origin,
  m/s², base frame): the base IMU;
* ``joint_pos`` (rad) and ``joint_vel`` (rad/s), canonical order: the joint encoders;
* ``expected_contact`` ((2,) bool, the controller's stance flags of the previous tick, see
  :attr:`flatslip.core.control.controller.RunningController.expected_contact`) and ``t``.

It never reads ``true_state`` or ``contact`` during a run. The start is known (decision): a
robot starts from a known pose, and flatslip's runs start in the air at the top of a flight,
where no sensor could tell the height or the velocity. :meth:`KinematicKF.reset` takes the
full state (base pose and velocity) from the constructor's ``initial_state`` when given, else
from the reset measurement's ``true_state``, once; a stream of sensor-only measurements
(``true_state=None``, ``contact=None``) runs with ``initial_state`` given. The gyro bias starts
at zero (unknown).

Orientation: a complementary filter on SO(3) (Mahony's, with a velocity-aided tilt correction)
--------------------------------------------------------------------------------------------
The gyro, minus the bias estimate, is integrated: R ← R exp([ω − b̂]× Δt). The usual gravity
correction (the accelerometer's direction is "up") is wrong on a runner: the accelerometer reads
≈ 0 in flight and up to ~3 g along the leg in stance. The tilt is corrected instead from what
the legs measure (decision; the paper is silent). The position/velocity filter below predicts
with the accelerometer rotated by R and corrects with the stance leg's kinematic velocity. With
the estimated attitude off by a small world rotation ε, the predicted world specific force is
off by ε × (R f), and the filter's velocity correction per time c = Δv_corr / Δt averages to
(R f) × ε ≈ F (ẑ × ε) with F the vertical specific force. Hence the correction (world frame)

    R ← exp([k_tilt (ẑ × c) / g · Δt]×) R,   b̂ ← b̂ − k_bias Rᵀ (ẑ × c) / g · Δt,

which rotates R against ε at the rate k_tilt F / g: zero in flight (no information there),
strongest in stance, k_tilt on the stride average (F averages to g over a periodic stride). It
uses no model of the gait: an acceleration the legs measure (speed changes, push recovery) is
not mistaken for a tilt, and impulses in flight never reach it. The yaw is not observable and
only integrates the gyro.

Position and velocity: a linear Kalman filter (the MIT Cheetah / legged_control linear KF)
-----------------------------------------------------------------------------------------
State: base origin position p and velocity v, foot-sphere centres c_L, c_R (world frame).

* Prediction with the accelerometer: a = R f + g; p ← p + v Δt + ½ a Δt², v ← v + a Δt. A foot
  in stance stays put but for its rolling: the sphere centre moves by ω_foot × (r ẑ) Δt (rolling
  without slip, r the foot radius); a swing foot is free (large process noise).
* Measurements: per foot, c_i − p = R r_i(q) (leg kinematics, r_i the sphere centre in the base
  frame); per stance foot, the velocity of its contact material point is zero, which measures
  v = −R (v_i^rel) with v_i^rel that point's velocity with the base's linear velocity set to zero
  (from pinocchio at the encoders, the gyro and R); and the stance sphere centre is at the ground
  height plus r.

Every model matrix is the same on the three world axes and the noises are isotropic, so the
filter is three independent 4-state filters (x, y, z) and x and y share one covariance
(decision: it costs two 4 × 4 covariance recursions per update instead of one 12 × 12).

Contact (the estimator's, never the simulator's flags)
------------------------------------------------------
The mode organizer of :mod:`flatslip.core.control.locomotion` enters a stance only when the estimate
shows a foot on the ground, and the controller's ``expected_contact`` follows the organizer, so
``expected_contact`` can announce a lift-off but never a touchdown. Hence:

* touchdown of foot i: the foot is armed (it has been more than ``arm_height`` above the ground
  since its last stance) and its estimated contact point is within ``touchdown_height`` of the
  ground, or within ``impact_height`` while the world-vertical specific force exceeds
  ``impact_accel`` (the impact: in flight the world-vertical specific force stays below 5 m/s²,
  the swing legs' reaction; in the first two ticks of a stance it reaches 8 to 16 m/s², MuJoCo
  at 0.6 m/s). The height rule usually fires first; the impact rule catches a foot that lands
  while the estimate still puts it up to ``impact_height`` above the ground. A wider window
  (6 cm) made the flight's swing-leg accelerations land feet in the air (a fall at 0.44 s);
* the stance lasts while the controller holds the foot (``expected_contact`` True); it ends when
  the controller releases it (its planned lift-off), or ``confirm_time`` after a detected
  touchdown the controller did not take up (then the foot is disarmed until it rises again);
* ``expected_contact`` True for a foot not in stance (a start on the ground) starts a stance.

Uneven ground, blind (decision; the paper is flat-ground only): the filter knows only
``ground_height``. A touchdown detected by the rules above on that level keeps it; a foot that
lands elsewhere sets the **ground level**, its contact height at touchdown (within
``level_deadband`` of ``ground_height``: the flat ground), which the stance foot's height
measurement and the next touchdown's heights then use instead of ``ground_height``. Higher
ground is met in flight by a foot that stops while the CoM falls (it came down faster than
``fall_speed`` and its world vertical speed is within ``stop_speed`` of zero) up to
``step_height`` above the level: on the first +3 cm step the foot met the step near the apex
with no impact, went unseen, and the robot fell at 1.97 s (MuJoCo). On a raised level the
height rule is off (it would land a foot stepping down in the air) and only the impact lands a
foot, the lower one. Measured (0.6 m/s, ±3 cm steps, default sensor noise, 10 s): no fall,
every flight from 1 s within 0.106 m/s (MuJoCo) and 0.084 m/s (PyBullet); flat-ground runs
array-identical. The level is re-inferred at every touchdown on raised ground, so it drifts by
about 1 mm per stride there.

Without ``expected_contact`` (None: an estimator used without a flatslip controller) a stance
ends when the specific force drops below ``unload_accel`` (the leg is unloaded) after
``min_stance`` s.

Outputs: base position, orientation, linear velocity (world), angular velocity R (ω − b̂) (world),
joints as the encoders read them, and the contact flags above.

Measured (decisions above)
--------------------------
* Tilt reference, 6 s fixed-speed and 8 s speed-ramp recordings replayed without noise, k = 0.5:
  the legs' velocity corrections keep roll and pitch within 1.7 mrad (fixed speed) and 1.6 mrad
  (ramp, MuJoCo); the accelerometer's gravity direction instead (Mahony's correction, force-
  weighted and linear in f, so unbiased over a periodic stride) ripples to 7.7 mrad at a fixed
  speed and to 19.7 mrad on the ramp, whose 0.15 m/s² reads as a 15 mrad tilt.
* Gains: with default sensor noise the gyro bias dominates (steady error b / k_tilt before the
  integrator converges); k_tilt 0.7, k_bias 0.12 gave the smallest worst case over seeds 0, 3, 7
  (roll/pitch max 4.5 mrad, against 6.3 mrad at 0.5/0.05 and 5.2 mrad at 1.0/0.25).
* Stance trust: without the touchdown ramp the zero-velocity measurement of a foot still
  sinking into the ground put 0.8 m/s into the vertical velocity at touchdowns (MuJoCo), and the
  tilt correction turned that into 60 mrad of pitch; with a 30 ms ramp the vertical velocity
  error stays within 0.03 m/s.
* Closed loop, ``flatslip run --estimator kinematic_kf`` with default sensor noise, the five
  scenarios on both backends: all pass; base-velocity RMS 8-21 mm/s (max 50 mm/s), CoM height
  within 3.2 mm, roll and pitch within 4.4 mrad, contact flags equal to the simulator's at 99 % of
  the ticks (docs/results/kinematic_kf). Cost: median 0.24 ms per update against the WBC's
  0.18 ms in the same runs, about 1.5 times ``leg_kinematics`` replayed on the same stream in
  one process.
"""

from __future__ import annotations

import math

import numpy as np

from flatslip.core.errors import InvalidInputError
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import StateEstimator
from flatslip.core.numerics.robot_dynamics import RobotDynamics
from flatslip.core.robot import GRAVITY
from flatslip.core.types import EstimatedState, Measurement, RobotState

_NAME = "kinematic_kf"
_SENSOR_FIELDS = ("imu_gyro", "imu_accel", "joint_pos", "joint_vel")


class KinematicKF(StateEstimator):
    """Orientation from the gyro with a velocity-aided tilt correction; position and velocity
    from a linear Kalman filter on the accelerometer and the stance leg's kinematics.

    Args:
        robot: The :class:`~flatslip.core.robot.RobotModel` (default: the built-in biped).
        initial_state: The robot's known start state (:class:`RobotState`); None takes the reset
            measurement's ``true_state``.
        ground_height: Height of the flat ground, m (world z); other ground is inferred from
            the touchdowns (module docstring, "Uneven ground").
        tilt_gain: k_tilt, rad/s per unit tilt error on the stride average (1/time constant).
        bias_gain: k_bias of the gyro-bias integrator, 1/s².
        accel_noise: Accelerometer-prediction noise density, m/s²/√Hz (sensor noise plus what the
            base-origin model misses).
        kinematic_position_noise: σ of the leg-kinematics foot position, m.
        kinematic_velocity_noise: σ of the stance-leg base velocity, m/s.
        ground_noise: σ of the stance foot's height, m.
        stance_foot_noise: Process noise of a stance foot's position, m/√s (penetration, slip).
        swing_foot_noise: Process noise of a swing foot's position, m/√s (free).
        touchdown_height: Contact-point height below which an armed foot lands, m.
        impact_height: Height below which an impact lands an armed foot, m.
        impact_accel: World-vertical specific force of an impact, m/s².
        arm_height: Height a foot must rise above after a stance before it can land again, m.
        confirm_time: Time after a detected touchdown for the controller to take it up, s.
        unload_accel: Specific force below which a stance ends without ``expected_contact``, m/s².
        min_stance: Shortest stance without ``expected_contact``, s.
        trust_time: Time over which the trust in a new stance foot ramps from 0 to 1, s.
        load_accel: Specific force above which a stance foot is fully trusted, m/s².
        max_tilt_correction: Bound of the velocity correction per time the tilt correction
            uses, m/s² (an impact's correction is not a tilt).
        step_height: Uneven ground: in flight, an impact lands an armed foot up to this high
            above the ground level of the last touchdown, m (a step up).
        level_deadband: A touchdown's contact height within this of ``ground_height`` is the flat
            ground, m (the contact height's scatter); beyond it that height is the ground level.
        stop_speed, fall_speed: In flight a foot within ``step_height`` of the level lands when
            its world vertical speed is within ``stop_speed`` of zero while the base falls
            faster than ``fall_speed``, m/s (it met higher ground without an impact).
    """

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot=None, initial_state: RobotState | None = None, ground_height: float = 0.0,
                 tilt_gain: float = 0.7, bias_gain: float = 0.12, accel_noise: float = 0.2,
                 kinematic_position_noise: float = 0.003, kinematic_velocity_noise: float = 0.15,
                 ground_noise: float = 0.001, stance_foot_noise: float = 0.005, swing_foot_noise: float = 10.0,
                 touchdown_height: float = 0.002, impact_height: float = 0.02, impact_accel: float = 8.0,
                 arm_height: float = 0.01, confirm_time: float = 0.05, unload_accel: float = 3.0,
                 min_stance: float = 0.05, trust_time: float = 0.03, load_accel: float = 3.0,
                 max_tilt_correction: float = 20.0, step_height: float = 0.05, level_deadband: float = 0.005,
                 stop_speed: float = 0.1, fall_speed: float = 0.5):
        if robot is None:
            from flatslip.models import load_robot

            robot = load_robot()
        if initial_state is not None and not isinstance(initial_state, RobotState):
            raise InvalidInputError(f"{_NAME}: initial_state must be a flatslip.core.types.RobotState "
                                    f"(the known start pose), got {type(initial_state).__name__}")
        values = {"tilt_gain": tilt_gain, "bias_gain": bias_gain, "accel_noise": accel_noise,
                  "kinematic_position_noise": kinematic_position_noise,
                  "kinematic_velocity_noise": kinematic_velocity_noise,
                  "ground_noise": ground_noise, "stance_foot_noise": stance_foot_noise,
                  "swing_foot_noise": swing_foot_noise, "touchdown_height": touchdown_height,
                  "impact_height": impact_height, "impact_accel": impact_accel,
                  "arm_height": arm_height, "confirm_time": confirm_time,
                  "unload_accel": unload_accel, "min_stance": min_stance, "trust_time": trust_time,
                  "load_accel": load_accel, "max_tilt_correction": max_tilt_correction,
                  "step_height": step_height, "level_deadband": level_deadband,
                  "stop_speed": stop_speed, "fall_speed": fall_speed}
        for label, value in values.items():
            ok = isinstance(value, (int, float)) and math.isfinite(value) and value >= 0
            if not ok or (value == 0 and label.endswith("noise")):
                kind = "a positive" if label.endswith("noise") else "a non-negative"
                raise InvalidInputError(f"{_NAME}: {label} must be {kind} number, got {value!r}")
            setattr(self, label, float(value))
        # A NaN ground would silently turn every height and stance-foot update into NaN.
        if isinstance(ground_height, bool) or not isinstance(ground_height, (int, float)) \
                or not math.isfinite(ground_height):
            raise InvalidInputError(f"{_NAME}: ground_height must be a finite number (world z of the flat "
                                    f"ground, m), got {ground_height!r}")
        self.robot = robot
        self.initial_state = initial_state
        self.ground_height = float(ground_height)
        self._dyn = RobotDynamics(robot)
        self._pin = self._dyn._pin
        self._r = float(robot.foot_radius)
        self._g = np.array([0.0, 0.0, -GRAVITY])
        self._q = np.zeros(self._dyn.model.nq)
        self._q[6] = 1.0  # base at the origin, identity orientation: kinematics in the base frame
        self._v = np.zeros(self._dyn.nv)
        # Measurement matrices per stance configuration (left, right): rows c_i − p for both
        # feet, v for each stance foot; z adds c_i,z for each stance foot.
        self._H = {}
        for left in (False, True):
            for right in (False, True):
                st = [i for i, on in enumerate((left, right)) if on]
                rows = [np.eye(4)[2 + i] - np.eye(4)[0] for i in range(2)] + [np.eye(4)[1] for _ in st]
                H_xy = np.array(rows)
                H_z = np.vstack([H_xy] + [np.eye(4)[2 + i][None] for i in st])
                self._H[(left, right)] = (H_xy, H_z)
        self._ready = False

    # -- kinematics ---------------------------------------------------------------------------
    def _kinematics(self, q: np.ndarray, qd: np.ndarray, omega_b: np.ndarray):
        """Leg kinematics in the base frame at the encoders and the base angular velocity.

        Returns (centre (2, 3) sphere centres, m; point_vel (2, 3) velocities of the contact
        material points with the base's linear velocity set to zero, m/s; foot_omega (2, 3)
        feet angular velocities, rad/s), all in base-frame axes; the contact offset −r ẑ is
        the world's, expressed in the base frame with the current R.
        """
        pin, dyn = self._pin, self._dyn
        self._q[dyn.q_index] = q
        self._v[3:6] = omega_b
        self._v[dyn.v_index] = qd
        pin.forwardKinematics(dyn.model, dyn.data, self._q, self._v)
        pin.updateFramePlacements(dyn.model, dyn.data)
        d_b = self.R[2] * -self._r  # Rᵀ (−r ẑ): third row of R
        centre = np.empty((2, 3))
        point_vel = np.empty((2, 3))
        omega = np.empty((2, 3))
        for i, fid in enumerate(dyn.foot_frames):
            vel = pin.getFrameVelocity(dyn.model, dyn.data, fid, pin.LOCAL_WORLD_ALIGNED)
            centre[i] = dyn.data.oMf[fid].translation
            omega[i] = vel.angular
            w = vel.angular
            point_vel[i] = vel.linear + (w[1] * d_b[2] - w[2] * d_b[1], w[2] * d_b[0] - w[0] * d_b[2],
                                         w[0] * d_b[1] - w[1] * d_b[0])
        return centre, point_vel, omega

    # -- checks -------------------------------------------------------------------------------
    def _sensors(self, m) -> tuple[np.ndarray, ...]:
        if not isinstance(m, Measurement):
            raise InvalidInputError(f"{_NAME}: needs a flatslip.core.types.Measurement (from Backend.measure()), "
                                    f"got {type(m).__name__}")
        missing = [f for f in _SENSOR_FIELDS if getattr(m, f) is None]
        if missing:
            raise InvalidInputError(
                f"{_NAME}: Measurement.{', '.join(missing)} is None; this estimator needs the IMU gyro and "
                f"accelerometer and the joint encoders and velocities (a backend whose measure() fills "
                f"{', '.join(_SENSOR_FIELDS)})")
        arrays = []
        for name, size in (("imu_gyro", 3), ("imu_accel", 3), ("joint_pos", 6), ("joint_vel", 6)):
            arr = np.asarray(getattr(m, name), dtype=float)
            if arr.shape != (size,):
                raise InvalidInputError(f"{_NAME}: Measurement.{name} must have shape ({size},), got {arr.shape}")
            arrays.append(arr)
        gyro, accel, q, qd = arrays
        if not (np.isfinite(gyro).all() and np.isfinite(accel).all() and np.isfinite(q).all() and np.isfinite(qd).all()):
            bad = [n for n, a in zip(_SENSOR_FIELDS, arrays) if not np.isfinite(a).all()]
            raise InvalidInputError(f"{_NAME}: Measurement.{', '.join(bad)} must be finite")
        expected = None
        if m.expected_contact is not None:
            expected = np.asarray(m.expected_contact, bool)
            if expected.shape != (2,):
                raise InvalidInputError(f"{_NAME}: Measurement.expected_contact must have shape (2,) "
                                        f"(left, right), got {expected.shape}")
        return gyro, accel, q, qd, expected

    # -- interface ----------------------------------------------------------------------------
    def reset(self, measurement: Measurement) -> None:
        """Start from the known start state (``initial_state``, else ``measurement.true_state``)."""
        _, _, q, qd, expected = self._sensors(measurement)
        s0 = self.initial_state if self.initial_state is not None else measurement.true_state
        if s0 is None:
            raise InvalidInputError(f"{_NAME}: reset() needs the robot's known start state: pass "
                                    f"initial_state=RobotState(...) or a reset measurement with true_state")
        from flatslip.core.conventions import quat_to_matrix

        self.R = quat_to_matrix(s0.base_quat)
        self.bias = np.zeros(3)
        self.t = float(measurement.t)
        centre, _, _ = self._kinematics(q, qd, self.R.T @ np.asarray(s0.base_ang_vel, float))
        feet = np.asarray(s0.base_pos, float) + centre @ self.R.T
        # Per-axis state [p, v, c_L, c_R]; columns x, y, z.
        self.x = np.zeros((4, 3))
        self.x[0] = s0.base_pos
        self.x[1] = s0.base_lin_vel
        self.x[2:4] = feet
        # The start is known to about a millimetre and a centimetre per second.
        P = np.diag([1e-6, 1e-4, 1e-6, 1e-6])
        self.P_xy, self.P_z = P.copy(), P.copy()
        height = feet[:, 2] - self._r - self.ground_height
        #: The ground level under each foot (its last touchdown's contact height) and the one the
        #: robot last landed on, m (uneven ground; module docstring).
        self.foot_level = np.full(2, self.ground_height)
        self.level = self.ground_height
        self._foot_descent = np.zeros(2)  # the feet's recent descent speed, world, m/s (_stopped)
        self.stance = np.zeros(2, bool) if expected is None else expected.copy()
        self.armed = height > self.arm_height
        self.t_touchdown = np.full(2, -math.inf)
        self.confirmed = self.stance.copy()
        self._expected_prev = self.stance.copy()
        self.correction = np.zeros(3)  # filter velocity correction per time, world, m/s²
        self._n_updates = 0
        self._ready = True

    def update(self, measurement: Measurement) -> EstimatedState:
        gyro, accel, q, qd, expected = self._sensors(measurement)
        if not self._ready:
            raise InvalidInputError(f"{_NAME}: call reset() with the first measurement before update()")
        t = float(measurement.t)
        dt = t - self.t
        if dt < 0:
            raise InvalidInputError(f"{_NAME}: measurement time {t} s is before the previous {self.t} s")
        self._propagate_orientation(gyro, dt)
        R = self.R
        omega_b = gyro - self.bias
        centre, point_vel, foot_omega = self._kinematics(q, qd, omega_b)
        rel = centre @ R.T                     # sphere centres relative to the base, world (2, 3)
        v_legs = -(point_vel @ R.T)           # base velocity if each foot is stationary (2, 3)
        wf = foot_omega @ R.T
        roll = self._r * np.column_stack([wf[:, 1], -wf[:, 0], np.zeros(2)])  # ω × (r ẑ), (2, 3)
        f_world = R @ accel
        self._predict(f_world, roll, dt)
        self._update_contacts(t, rel, accel, f_world, expected, v_legs)
        trust = self._stance_trust(t, accel)
        self._propagate_covariance(trust, dt)
        self._correct_with_legs(rel, v_legs, trust, dt)
        self.t = t
        x = self.x
        state = RobotState(t=t, base_pos=x[0].copy(), base_quat=self._quat(R), base_lin_vel=x[1].copy(),
                           base_ang_vel=R @ omega_b, q=np.array(q, float), qd=np.array(qd, float))
        return EstimatedState(t=measurement.t, state=state, contact=self.stance.copy())

    def _propagate_orientation(self, gyro: np.ndarray, dt: float) -> None:
        """1. Orientation: gyro integration, then the velocity-aided tilt correction (module doc)."""
        if dt <= 0:
            return
        pin = self._pin
        c = self.correction
        tilt = np.array([-c[1], c[0], 0.0]) / GRAVITY  # ẑ × c / g, world
        self.bias -= self.bias_gain * dt * (self.R.T @ tilt)
        self.R = self.R @ pin.exp3((gyro - self.bias) * dt)
        self.R = pin.exp3(self.tilt_gain * dt * tilt) @ self.R
        # Re-orthonormalise now and then (the products drift off SO(3) by rounding only).
        self._n_updates += 1
        if self._n_updates % 100 == 0:
            u, _, vt = np.linalg.svd(self.R)
            self.R = u @ vt

    def _predict(self, f_world: np.ndarray, roll: np.ndarray, dt: float) -> None:
        """2. Prediction of the state from the accelerometer (the covariance follows once the
        contacts are known); stance feet roll with their sphere."""
        if dt <= 0:
            return
        x = self.x
        a = f_world + self._g
        x[0] += x[1] * dt + 0.5 * a * dt * dt
        x[1] += a * dt
        x[2:4] += np.where(self.stance[:, None], roll, 0.0) * dt

    def _update_contacts(self, t: float, rel: np.ndarray, accel: np.ndarray, f_world: np.ndarray,
                         expected: np.ndarray | None, v_legs: np.ndarray | None = None) -> None:
        """3. Contact (module docstring): touchdowns from heights and impacts, lift-offs from the
        controller's release."""
        height = self.x[0, 2] + rel[:, 2] - self._r - self.level
        self.armed |= height > self.arm_height
        flat = self.level == self.ground_height
        flight = not self.stance.any()
        lowest = int(np.argmin(height))  # one impact lands one foot: the lower one
        self._descent = self._foot_descent.copy()  # before this tick's speeds (_stopped)
        if v_legs is not None:
            # A foot's descent speed: its fastest recent one, relaxing over about 10 ms.
            vz_feet = self.x[1, 2] - v_legs[:, 2]
            self._foot_descent = np.minimum(vz_feet, 0.8 * self._foot_descent + 0.2 * vz_feet)
        for i in range(2):
            if self.stance[i]:
                if expected is not None:
                    released = self._expected_prev[i] and not expected[i]
                    self.confirmed[i] |= bool(expected[i])
                    ignored = not self.confirmed[i] and t - self.t_touchdown[i] > self.confirm_time
                    if released or ignored:
                        self.stance[i] = False
                        self.armed[i] = False
                elif t - self.t_touchdown[i] > self.min_stance and np.linalg.norm(accel) < self.unload_accel:
                    self.stance[i] = False
                    self.armed[i] = False
            else:
                impact = f_world[2] > self.impact_accel
                # On the flat ground's level the height rule usually fires first; on a raised
                # level it would land a foot stepping down in the air, so there only an impact
                # lands it; and in flight a foot that stops while the CoM falls lands up to
                # step_height above the level (higher ground met without an impact).
                on_level = self.armed[i] and ((flat and height[i] <= self.touchdown_height)
                                              or (height[i] <= self.impact_height and impact
                                                  and (flat or i == lowest)))
                raised = (self.armed[i] and not on_level and flight and height[i] <= self.step_height
                          and self._stopped(i, v_legs))
                if on_level or raised or (expected is not None and expected[i] and not self._expected_prev[i]):
                    self.stance[i] = True
                    self.t_touchdown[i] = t
                    # The ground level from this contact height, except on the flat ground's
                    # level where a touchdown of the flat rules keeps it (the height is not
                    # observable otherwise: a start 1 cm off would keep a level 1 cm off).
                    z = float(self.x[0, 2] + rel[i, 2] - self._r)
                    if not (flat and not raised) and abs(z - self.ground_height) > self.level_deadband:
                        self.foot_level[i] = z
                    else:
                        self.foot_level[i] = self.ground_height
                    self.level = float(self.foot_level[i])
                    self.confirmed[i] = bool(expected is not None and expected[i])
        if expected is not None:
            self._expected_prev = expected.copy()

    def _stopped(self, i: int, v_legs: np.ndarray | None) -> bool:
        """Foot ``i`` has stopped on something while the CoM falls: it was coming down faster
        than ``fall_speed`` (a landing swing foot follows the CoM down) and its world vertical
        speed (base velocity minus the stationary-foot base velocity of its leg) is now within
        ``stop_speed`` of zero. Measured (MuJoCo, blind +3 cm step): the foot met the step near
        the apex with no impact, and the leg folded under the falling CoM. (The foot that waits
        for its turn is stationary too, but never came down.)"""
        if v_legs is None:
            return False
        return self._descent[i] < -self.fall_speed and abs(float(self.x[1, 2] - v_legs[i, 2])) < self.stop_speed

    def _stance_trust(self, t: float, accel: np.ndarray) -> np.ndarray:
        """Trust in each stance foot, (2,) in [0, 1] (0 in swing).

        As the MIT Cheetah filter ramps it over the stance phase: it ramps up over trust_time
        after touchdown (the foot still sinks into MuJoCo's soft contact and decelerates for
        ~10 ms) and follows the load (an unloaded foot at the end of a stance can slide:
        friction needs a normal force).
        """
        load = min(1.0, float(np.linalg.norm(accel)) / self.load_accel) if self.load_accel > 0 else 1.0
        ramp = np.clip((t - self.t_touchdown) / max(self.trust_time, 1e-9), 0.0, 1.0)
        return np.where(self.stance, ramp * load, 0.0)

    def _propagate_covariance(self, trust: np.ndarray, dt: float) -> None:
        """F P Fᵀ + Q of both per-axis filters, with the feet's process noise from their trust."""
        if dt <= 0:
            return
        q_acc = self.accel_noise ** 2 * dt  # G Gᵀ σ²/dt with G = (dt²/2, dt)
        q_foot = [(self.stance_foot_noise + (1.0 - trust[i])) ** 2 * dt if self.stance[i]
                  else self.swing_foot_noise ** 2 * dt for i in range(2)]
        for P in (self.P_xy, self.P_z):
            # F P Fᵀ with F = I + dt e0 e1ᵀ (p += v dt), in place.
            P[0, :] += dt * P[1, :]
            P[:, 0] += dt * P[:, 1]
            P[0, 0] += q_acc * dt * dt / 4.0
            P[0, 1] += q_acc * dt / 2.0
            P[1, 0] += q_acc * dt / 2.0
            P[1, 1] += q_acc
            P[2, 2] += q_foot[0]
            P[3, 3] += q_foot[1]

    def _correct_with_legs(self, rel: np.ndarray, v_legs: np.ndarray, trust: np.ndarray, dt: float) -> None:
        """4. Correction per axis [p, v, c_L, c_R] from leg kinematics, stance-foot velocity and
        the stance feet on the ground; the velocity correction then drives the tilt correction."""
        x = self.x
        v_before = x[1].copy()
        stance = np.flatnonzero(self.stance)
        H_xy, H_z = self._H[(bool(self.stance[0]), bool(self.stance[1]))]
        r_vel = [(self.kinematic_velocity_noise / max(trust[i], 0.02)) ** 2 for i in stance]
        noise = np.array([self.kinematic_position_noise ** 2] * 2 + r_vel)
        y = np.vstack([rel, v_legs[stance]])  # (m, 3): measurements per axis
        self.P_xy = self._correct(self.P_xy, H_xy, noise, y[:, :2], slice(0, 2))
        if len(stance):
            noise = np.concatenate([noise, np.full(len(stance), self.ground_noise ** 2)])
            y = np.concatenate([y[:, 2], self.foot_level[stance] + self._r])
        else:
            y = y[:, 2]
        self.P_z = self._correct(self.P_z, H_z, noise, y[:, None], slice(2, 3))
        # The velocity correction per time drives the tilt correction, weighted by the trust
        # and bounded: an impact's correction is not a tilt.
        c = (x[1] - v_before) / dt * (trust.max() if len(stance) else 0.0) if dt > 0 else np.zeros(3)
        norm = float(np.linalg.norm(c))
        self.correction = c if norm <= self.max_tilt_correction else c * (self.max_tilt_correction / norm)

    def _correct(self, P: np.ndarray, H: np.ndarray, noise: np.ndarray, y: np.ndarray, cols: slice) -> np.ndarray:
        """Kalman update of the axes ``cols`` of the state with measurements ``y`` (m, k); returns P."""
        HP = H @ P
        S = HP @ H.T
        S[np.diag_indices_from(S)] += noise
        K = np.linalg.solve(S, HP).T        # P Hᵀ S⁻¹ (S symmetric)
        self.x[:, cols] += K @ (y - H @ self.x[:, cols])
        P = P - K @ HP
        return 0.5 * (P + P.T)  # symmetric against rounding

    def _quat(self, R: np.ndarray) -> np.ndarray:
        xyzw = self._pin.Quaternion(R).coeffs()
        wxyz = np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
        return wxyz if wxyz[0] >= 0 else -wxyz


@hookimpl
def flatslip_register_components(register):
    register("estimator", _NAME, KinematicKF)
