"""A state estimator from proprioception: leg kinematics in stance, ballistics in flight.

It uses only what the real robot measures:

* joint encoders: ``true_state.q`` (rad) and ``true_state.qd`` (rad/s), canonical order;
* an IMU: ``true_state.base_quat`` (w, x, y, z) and ``true_state.base_ang_vel`` (world frame,
  rad/s), treated as the IMU's (perfect) attitude and gyro outputs;
* foot force sensors: ``contact.max_normal_force`` (N, per foot) and ``contact.forces``
  (ground reaction force per foot, world frame, N);
* the IMU's accelerometer, when the backend gives it: ``imu_delta_velocity`` (the base origin's
  integrated specific force since the previous measurement, world frame, m/s).

It never reads ``true_state.base_pos`` or ``true_state.base_lin_vel`` after :meth:`reset`
(which starts from the full state, as a real robot starts from a known pose). Orientation,
angular velocity and joints are passed through; base position and linear velocity (world
frame, m and m/s, of the base origin) are estimated.

Model. The filter state is the whole-body CoM position P and velocity V in the world frame; the
base follows from pinocchio at the current joint configuration, orientation and angular
velocity: P = p_base + c(q, R) and V = v_base + ċ(q, qd, R, ω), where c and ċ are the CoM
position and velocity relative to the base origin (the CoM terms with the base at the origin
with zero linear velocity). Each update of period dt (the control period):

1. Prediction, exact for a rigid multibody acted on by gravity and the ground only:
   V̇ = g + F/m, with F the sum of the measured foot forces (zero in flight, where it is the
   ballistic flight of the CoM: horizontal velocity constant, vertical falling at −g).
   The force is the latest physics step's, so impacts (one physics step in PyBullet) give a
   poor prediction at touchdown; the correction below dominates there.
   In flight (no foot in contact at either end of the interval) with an accelerometer, the
   prediction uses it instead, so a push in flight is seen at once rather than at the next
   touchdown: V_k = V_{k−1} + g·dt + Δv_imu + (ċ_k − ċ_{k−1}). The CoM's specific-force delta
   is the base origin's (the IMU's Δv_imu) plus the change of the CoM velocity relative to the
   base, which carries the internal forces the legs put on the base in flight; a base impulse
   J gives Δv_imu = J/m, and it changes the CoM velocity by the same J/m (measured on both
   backends: 0.818 m/s for 6.5 N·s, 1.006 m/s for 8 N·s, equal to 1e-8 for base and CoM).
   The position takes the push in the middle of the interval (its time in it is unknown).
   In stance the force prediction is kept: the stance kinematics correct it there, and an
   integrated accelerometer would only add its drift. Without the pushes seen in flight,
   the paper's 8 N·s vertical and 6.5 N·s lateral pushes made the robot fall (MuJoCo both,
   PyBullet the lateral one): the estimate kept the pre-push velocity until touchdown.
2. Correction, only for feet in contact, blended as a complementary filter (first-order,
   gains dt/τ) so the estimate has no jump at a contact switch:

   * velocity: no slip at a rolling contact means the foot's contact material point is
     stationary, so v_base = −(velocity of that point with the base's linear velocity set
     to zero), from pinocchio's foot-frame velocity (LOCAL_WORLD_ALIGNED) plus ω_foot × d,
     d = −r ẑ (r the foot radius); V_k = v_base + ċ. Feet in contact are averaged.
   * position: flat ground at height ``ground_height`` puts the foot-sphere centre at
     ground_height + r, which fixes the base height; horizontally the sphere centre is
     latched at touchdown (from the current estimate) and then moved by the rolling
     without slip of the sphere, ċ_foot = ω_foot × (r ẑ); p_base = c_foot − (c_foot − p_base)(q, R).

Contact detection: a foot is in contact when its ``max_normal_force`` (the largest normal
force since the previous reading) exceeds ``contact_threshold`` (1 N), the same rule as the
ground-truth estimator, with no debounce: the maximum over the physics steps already catches
the single-step impacts of PyBullet, and a debounce would delay the stance correction.

Assumptions: flat horizontal ground at a known height, no slip at the feet, rolling sphere
feet of the model's radius, perfect encoders and IMU attitude/gyro/accelerometer, the robot touches the
ground only with its feet. Horizontal position is dead-reckoned (it is unobservable from
proprioception): its error grows with slip and with any error latched at touchdown.

The conformance kit checks the estimate against the truth along a clean ballistic flight and
the contact flags at a separate stance snapshot (an integrating estimator cannot jump with a
snapshot that is not the continuation of the flight).

Filter constants: ``tau_velocity`` = 40 ms, ``tau_position`` = 20 ms. With a 4 ms velocity time
constant the estimate follows MuJoCo's soft-contact penetration at touchdown (the foot keeps
sinking for ~10 ms, so the "stationary" contact point moves at ~0.1 m/s) and the base-velocity
RMS error in a fixed-speed run was 0.054 m/s; 40 ms leans on the force prediction through
those transients and gives 0.013 m/s (MuJoCo) and 0.007 m/s (PyBullet), the controller fed the
truth, 3 s.
"""

from __future__ import annotations

import numpy as np

from flatslip.core.errors import InvalidInputError, check_shape
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import StateEstimator
from flatslip.core.numerics.robot_dynamics import RobotDynamics
from flatslip.core.robot import GRAVITY
from flatslip.core.types import EstimatedState, Measurement, RobotState

_NAME = "leg_kinematics"


class LegKinematicsEstimator(StateEstimator):
    """Base position and linear velocity from leg kinematics, IMU attitude and foot forces.

    Args:
        robot: The :class:`~flatslip.core.robot.RobotModel`.
        contact_threshold: Normal force above which a foot is in contact, N.
        tau_velocity: Time constant pulling the velocity to the stance kinematics, s.
        tau_position: Time constant pulling the position to the stance kinematics, s.
        ground_height: Height of the flat ground, m (world z).
    """

    capabilities = frozenset({"deterministic"})
    def __init__(self, robot=None, contact_threshold: float = 1.0, tau_velocity: float = 0.04,
                 tau_position: float = 0.02, ground_height: float = 0.0):
        if robot is None:
            from flatslip.models import load_robot

            robot = load_robot()
        for label, value in (("contact_threshold", contact_threshold), ("tau_velocity", tau_velocity),
                             ("tau_position", tau_position)):
            if not np.isfinite(value) or value <= 0:
                raise InvalidInputError(f"{_NAME}: {label} must be a positive number, got {value!r}")
        self.robot = robot
        self.contact_threshold = float(contact_threshold)
        self.tau_velocity = float(tau_velocity)
        self.tau_position = float(tau_position)
        self.ground_height = float(ground_height)
        self.mass = float(robot.total_mass)
        self._dyn = RobotDynamics(robot)
        self._pin = self._dyn._pin
        self._r = float(robot.foot_radius)
        self._gravity = np.array([0.0, 0.0, -GRAVITY])
        self._ready = False

    # -- kinematics relative to the base ------------------------------------------------------
    def _relative(self, m: Measurement):
        """CoM and foot terms with the base origin at 0 and zero base linear velocity (world axes).

        Returns (com_rel (3,), com_vel_rel (3,), centre_rel (2, 3), point_vel_rel (2, 3),
        foot_omega (2, 3)): CoM offset and velocity, foot-sphere centre offsets, velocities of
        the feet's contact material points and feet angular velocities, all world frame.
        """
        s = m.true_state
        probe = RobotState(t=m.t, base_pos=np.zeros(3), base_quat=s.base_quat, base_lin_vel=np.zeros(3),
                           base_ang_vel=s.base_ang_vel, q=s.q, qd=s.qd)
        pin, dyn = self._pin, self._dyn
        q, v = dyn.to_pinocchio(probe)
        pin.forwardKinematics(dyn.model, dyn.data, q, v)
        pin.updateFramePlacements(dyn.model, dyn.data)
        com_rel = pin.centerOfMass(dyn.model, dyn.data, q, v).copy()
        com_vel_rel = dyn.data.vcom[0].copy()
        centre = np.empty((2, 3))
        point_vel = np.empty((2, 3))
        omega = np.empty((2, 3))
        d = np.array([0.0, 0.0, -self._r])
        for i, fid in enumerate(dyn.foot_frames):
            vel = pin.getFrameVelocity(dyn.model, dyn.data, fid, pin.LOCAL_WORLD_ALIGNED)
            centre[i] = dyn.data.oMf[fid].translation
            omega[i] = vel.angular
            point_vel[i] = vel.linear + np.cross(vel.angular, d)
        return com_rel, com_vel_rel, centre, point_vel, omega

    def _contact(self, m: Measurement) -> np.ndarray:
        return np.asarray(m.contact.max_normal_force, float) > self.contact_threshold

    def _check(self, measurement) -> None:
        if not isinstance(measurement, Measurement):
            raise InvalidInputError(
                f"{_NAME}: needs a flatslip.core.types.Measurement (from Backend.measure()), "
                f"got {type(measurement).__name__}"
            )

    # -- interface ----------------------------------------------------------------------------
    def reset(self, measurement: Measurement) -> None:
        """Start from the full state of ``measurement`` (the robot's known initial pose)."""
        self._check(measurement)
        s = measurement.true_state
        com_rel, com_vel_rel, centre, _, _ = self._relative(measurement)
        self.P = s.base_pos + com_rel
        self.V = s.base_lin_vel + com_vel_rel
        self.t = float(measurement.t)
        self.contact = self._contact(measurement)
        self.force = np.asarray(measurement.contact.forces, float).sum(axis=0)
        self._com_vel_rel = com_vel_rel
        #: Latched foot-sphere centres in the world, m (2, 3); meaningful while in contact.
        self.foot_centre = s.base_pos + centre
        self._ready = True

    def update(self, measurement: Measurement) -> EstimatedState:
        self._check(measurement)
        if not self._ready:
            raise InvalidInputError(f"{_NAME}: call reset() with the first measurement before update()")
        s = measurement.true_state
        dt = float(measurement.t) - self.t
        if dt < 0:
            raise InvalidInputError(f"{_NAME}: measurement time {measurement.t} s is before the previous {self.t} s")
        com_rel, com_vel_rel, centre, point_vel, omega = self._relative(measurement)
        contact = self._contact(measurement)
        force = np.asarray(measurement.contact.forces, float).sum(axis=0)

        # 1. prediction. In flight with an accelerometer: the CoM's specific-force delta is the
        # base origin's (the IMU) plus the change of the CoM velocity relative to the base.
        flight = not contact.any() and not self.contact.any()
        if flight and measurement.imu_delta_velocity is not None and measurement.imu_interval > 0:
            imu = check_shape("imu_delta_velocity", measurement.imu_delta_velocity, (3,), f"{_NAME}.update")
            specific = imu + (com_vel_rel - self._com_vel_rel)
            # When in the interval a push came is unknown: the middle is the unbiased guess.
            self.P = self.P + self.V * dt + 0.5 * self._gravity * dt * dt + 0.5 * specific * dt
            self.V = self.V + self._gravity * dt + specific
        else:
            # Ballistic in flight; trapezoid of the forces at both ends of the interval.
            acc = self._gravity + 0.5 * (force + self.force) / self.mass
            self.P = self.P + self.V * dt + 0.5 * acc * dt * dt
            self.V = self.V + acc * dt
        self.force = force
        self._com_vel_rel = com_vel_rel
        base_pos = self.P - com_rel

        # Touchdown: latch the sphere centre where the current estimate puts it, on the ground.
        for i in np.flatnonzero(contact & ~self.contact):
            self.foot_centre[i] = base_pos + centre[i]
        self.foot_centre[:, 2] = self.ground_height + self._r
        # Rolling without slip moves the sphere centre by ω × (r ẑ) (previous flags: the
        # foot was on the ground over the interval).
        rolling = contact & self.contact
        if rolling.any():
            roll = np.cross(omega, np.array([0.0, 0.0, self._r]))
            self.foot_centre[rolling, :2] += roll[rolling, :2] * dt

        # 2. correction from the stance legs
        if contact.any() and dt > 0:
            v_base_k = -point_vel[contact].mean(axis=0)
            p_base_k = (self.foot_centre[contact] - centre[contact]).mean(axis=0)
            kv = min(1.0, dt / self.tau_velocity)
            kp = min(1.0, dt / self.tau_position)
            self.V = self.V + kv * (v_base_k + com_vel_rel - self.V)
            self.P = self.P + kp * (p_base_k + com_rel - self.P)

        self.t = float(measurement.t)
        self.contact = contact
        state = RobotState(t=s.t, base_pos=self.P - com_rel, base_quat=np.array(s.base_quat, float),
                           base_lin_vel=self.V - com_vel_rel, base_ang_vel=np.array(s.base_ang_vel, float),
                           q=np.array(s.q, float), qd=np.array(s.qd, float))
        return EstimatedState(t=measurement.t, state=state, contact=contact.copy())


@hookimpl
def flatslip_register_components(register):
    register("estimator", _NAME, LegKinematicsEstimator)
