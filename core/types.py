"""Typed data exchanged between flatslip's layers.

Conventions shared by every layer and backend (see also :mod:`flatslip.core.conventions`):

* World frame: z up, x forward (the running direction), y to the left.
* Base orientation: unit quaternion in (w, x, y, z) order.
* Base linear and angular velocities: expressed in the world frame.
* Joint arrays: shape (6,), canonical order :data:`flatslip.core.robot.JOINT_NAMES`.
* Per-foot arrays: first axis is the foot, 0 = left, 1 = right.
* Units: SI (m, s, kg, N, N·m, rad).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from flatslip.core.errors import check_shape


def replaced(obj, **changes):
    """``dataclasses.replace(obj, **changes)`` for the frozen dataclasses of this module.

    They have no ``__post_init__`` and no ``init=False`` fields, so the copy is the instance's
    ``__dict__`` with ``changes`` on top: the same object ``replace`` builds, without its
    per-field ``__init__`` (the control loop replaces a few commands per 2 ms tick). A name
    that is not a field goes through ``dataclasses.replace``, which raises its TypeError.
    """
    fields = type(obj).__dict__.get("__dataclass_fields__")
    if fields is None or not changes.keys() <= fields.keys() or "__post_init__" in type(obj).__dict__:
        import dataclasses

        return dataclasses.replace(obj, **changes)
    out = object.__new__(type(obj))
    state = out.__dict__
    state.update(obj.__dict__)
    state.update(changes)
    return out


def built(cls, **values):
    """``cls(**values)`` for the frozen dataclasses of this module, every field given.

    The same object the constructor builds (its ``__dict__`` is ``values``), without the
    per-field ``object.__setattr__`` of a frozen ``__init__`` (1.6 µs for a Measurement; the
    backends build a state, a contact reading and a measurement every 2 ms tick). Anything
    else (a missing or unknown field, a class with ``__post_init__``) goes to the constructor,
    which applies the defaults or raises its TypeError.
    """
    fields = cls.__dict__.get("__dataclass_fields__")
    if fields is None or values.keys() != fields.keys() or "__post_init__" in cls.__dict__:
        return cls(**values)
    out = object.__new__(cls)
    out.__dict__.update(values)
    return out


def _foot_flag_templates() -> tuple[np.ndarray, ...]:
    out = []
    for left, right in ((False, False), (True, False), (False, True), (True, True)):
        a = np.array((left, right))
        a.flags.writeable = False
        out.append(a)
    return tuple(out)


_FOOT_FLAGS = _foot_flag_templates()


def foot_flags(left: bool, right: bool) -> np.ndarray:
    """``np.array((left, right))``: a new (2,) bool array of per-foot flags (left, right), as a copy
    of one of four templates, at half the cost (contact flags are built every tick)."""
    return _FOOT_FLAGS[left + 2 * right].copy()


def maker(cls):
    """A fast ``built(cls, **values)`` for code that always names every field: the same object,
    with :func:`built`'s checks of the class done once, here, instead of at every call (they cost
    more than the object; the backends build a state, a contact reading and a measurement every
    2 ms tick). A class the checks refuse gets :func:`built` itself, which applies the defaults or
    raises. The caller must name every field (tests/test_types.py compares with the constructor).
    """
    if cls.__dict__.get("__dataclass_fields__") is None or "__post_init__" in cls.__dict__:
        return functools.partial(built, cls)
    new = object.__new__

    def make(**values):
        out = new(cls)
        out.__dict__.update(values)
        return out

    make.__doc__ = f"``built({cls.__name__}, **values)`` (flatslip.core.types.maker)"
    return make


@dataclass(frozen=True)
class RobotState:
    """Full floating-base state of the robot.

    Attributes:
        t: Time in s.
        base_pos: Base origin position in the world frame, m, shape (3,).
        base_quat: Base orientation, unit quaternion (w, x, y, z), shape (4,).
        base_lin_vel: Base origin linear velocity in the world frame, m/s, shape (3,).
        base_ang_vel: Base angular velocity in the world frame, rad/s, shape (3,).
        q: Joint positions in rad, canonical order, shape (6,).
        qd: Joint velocities in rad/s, canonical order, shape (6,).
    """

    t: float
    base_pos: np.ndarray
    base_quat: np.ndarray
    base_lin_vel: np.ndarray
    base_ang_vel: np.ndarray
    q: np.ndarray
    qd: np.ndarray

    @staticmethod
    def make(
        base_pos,
        base_quat=(1.0, 0.0, 0.0, 0.0),
        base_lin_vel=(0.0, 0.0, 0.0),
        base_ang_vel=(0.0, 0.0, 0.0),
        q=None,
        qd=None,
        t: float = 0.0,
    ) -> RobotState:
        """Build a validated state; ``q`` and ``qd`` default to zeros.

        The quaternion is normalised; a zero quaternion raises
        :class:`~flatslip.core.errors.InvalidInputError`.
        """
        quat = check_shape("base_quat", base_quat, (4,), "RobotState")
        norm = float(np.linalg.norm(quat))
        if norm < 1e-9:
            from flatslip.core.errors import InvalidInputError

            raise InvalidInputError("RobotState: base_quat must be a unit quaternion (w, x, y, z), got zero")
        return RobotState(
            t=float(t),
            base_pos=check_shape("base_pos", base_pos, (3,), "RobotState"),
            base_quat=quat / norm,
            base_lin_vel=check_shape("base_lin_vel", base_lin_vel, (3,), "RobotState"),
            base_ang_vel=check_shape("base_ang_vel", base_ang_vel, (3,), "RobotState"),
            q=np.zeros(6) if q is None else check_shape("q", q, (6,), "RobotState"),
            qd=np.zeros(6) if qd is None else check_shape("qd", qd, (6,), "RobotState"),
        )


@dataclass(frozen=True)
class ContactReading:
    """Foot contacts as a simulator (or a foot sensor) reports them.

    Attributes:
        in_contact: Whether each foot touches the ground, shape (2,), bool.
            A foot counts as in contact when its normal force exceeds the
            backend's threshold (1 N by default).
        forces: Ground reaction force on each foot in the world frame, N, shape (2, 3).
        max_normal_force: Largest normal force on each foot over the physics steps
            since the previous reading, N, shape (2,). Impacts in PyBullet last a
            single physics step, so control-rate readers need this maximum.
        other_ground_contact: True when any body other than the feet touches the ground
            (a fall, by flatslip's definition).
    """

    in_contact: np.ndarray
    forces: np.ndarray
    max_normal_force: np.ndarray
    other_ground_contact: bool = False


@dataclass(frozen=True)
class Measurement:
    """What the robot's sensors give the state estimator at one instant.

    A backend produces it; only the estimator reads it. The ground-truth
    estimator passes ``true_state`` through; a realistic estimator would use
    only joint encoders and IMU-like fields.

    Attributes:
        t: Time in s.
        true_state: The simulator's full state (ground truth).
        contact: Foot contact reading.
        imu_delta_velocity: The IMU's delta-velocity output, shape (3,), m/s, world frame, or
            None when the backend has no accelerometer: the integrated specific force of the
            base origin over the physics steps since the previous ``measure()`` call,
            (v(t) − v(t − Δt)) − g·Δt with v the base origin's world-frame linear velocity,
            g = (0, 0, −9.81) m/s² and Δt = ``imu_interval``. It is zero in a free fall without
            internal motion; a base impulse J (N·s) applied in the interval adds J / total mass
            (the backends' impulse changes the base linear velocity, and with it every
            link's and the CoM's, by J / total mass). Zeros with ``imu_interval`` 0 on the first
            measurement after a reset.
        imu_interval: Time covered by ``imu_delta_velocity``, s (0 when it covers nothing).
        imu_gyro: The gyroscope: base angular velocity in the base (IMU) frame, rad/s, shape
            (3,), or None when the backend has no IMU.
        imu_accel: The accelerometer: specific force (a − g) of the base origin in the base
            (IMU) frame, m/s², shape (3,) (≈ (0, 0, 9.81) standing level, ≈ 0 in free fall),
            or None when the backend has no IMU.
        joint_pos: Joint encoder positions, rad, canonical order, shape (6,), or None.
        joint_vel: Joint velocity readings, rad/s, canonical order, shape (6,), or None.
        expected_contact: The controller's expectation of which feet are on the ground,
            shape (2,) bool, filled by the runner from the controller's gait phase of the
            previous tick (not a sensor: what the controller knows it commanded), or None.

    A sensor-only estimator reads ``imu_gyro``, ``imu_accel``, ``joint_pos``, ``joint_vel``
    and ``expected_contact`` and nothing else (``flatslip.core.runtime.sensors`` adds noise, bias and
    quantization to exactly these readings); ``true_state`` and ``contact`` are the
    simulator's internals, and ``imu_delta_velocity`` is an ideal world-frame reading (it
    uses the true orientation and carries no noise), kept for the ``leg_kinematics`` estimator.
    """

    t: float
    true_state: RobotState | None
    contact: ContactReading | None
    imu_delta_velocity: np.ndarray | None = None
    imu_interval: float = 0.0
    imu_gyro: np.ndarray | None = None
    imu_accel: np.ndarray | None = None
    joint_pos: np.ndarray | None = None
    joint_vel: np.ndarray | None = None
    expected_contact: np.ndarray | None = None


@dataclass(frozen=True)
class EstimatedState:
    """The state estimator's output: everything a controller may see.

    Attributes:
        t: Time in s.
        state: Estimated floating-base state.
        contact: Estimated contact flags, shape (2,), bool (left, right).
    """

    t: float
    state: RobotState
    contact: np.ndarray


#: Forward speeds a user may command (scenarios, ``--speed``, sweeps), m/s, inclusive; negative
#: runs backward (the planners mirror the gait). The reference stack is tested from 0 to 1.5 m/s
#: at a 0.41 m apex, and backward at -0.3 m/s.
COMMAND_SPEED_RANGE: tuple[float, float] = (-0.6, 1.5)
#: Lateral speeds a user may command (``lateral_speed``, ``--lateral-speed``), m/s, inclusive
#: (positive: to the left of the heading). Tested at ±0.3 m/s while running at 0.6 m/s.
COMMAND_LATERAL_SPEED_RANGE: tuple[float, float] = (-0.5, 0.5)
#: Yaw rates a user may command (``yaw_rate``, ``--yaw-rate``), rad/s, inclusive (positive:
#: turning left). Tested at 0.5 rad/s at 0.6 m/s (a 1.2 m radius circle).
COMMAND_YAW_RATE_RANGE: tuple[float, float] = (-1.0, 1.0)
#: Headings a user may command (``heading``, ``--heading``), rad, inclusive: one turn either way
#: (a heading is not wrapped, so a schedule can turn continuously within it; for more turns
#: command a yaw rate).
COMMAND_HEADING_RANGE: tuple[float, float] = (-2.0 * math.pi, 2.0 * math.pi)
#: Apex heights a user may command, m, inclusive.
COMMAND_APEX_RANGE: tuple[float, float] = (0.37, 0.55)
#: Largest correction, m/s, that the full-body controller's speed regulation
#: (:class:`flatslip.core.control.controller.SpeedAdaptation`) adds to a commanded speed before
#: the planners see it. The largest correction it needed, identified on both backends, is
#: +0.11 m/s at 0.3 m/s (docs/results/speed-feedforward); this leaves room for the per-stride
#: residual on top.
SPEED_CORRECTION_MAX: float = 0.2
#: Largest |forward speed| the planners accept, m/s: every command a scenario accepts plus every
#: correction the controller may add (one definition, so that no accepted command can lead a
#: planner to reject its input).
PLANNER_SPEED_LIMIT: float = max(abs(v) for v in COMMAND_SPEED_RANGE) + SPEED_CORRECTION_MAX


@dataclass(frozen=True)
class GaitCommand:
    """A running command, with flatslip's definitions (the paper's Fig. 3).

    Attributes:
        speed: Commanded forward speed in m/s: the CoM's horizontal speed in
            flight (its speed at apex), not the stride-average speed.
        apex_height: Commanded CoM height at the top of the flight, m.
        lateral_speed: Commanded lateral CoM speed in m/s, along the heading frame's lateral
            axis n = (-sin ψ, cos ψ, 0) (positive to the left; 0 for the paper's runs).
        heading: Commanded yaw ψ in rad (0: run along +x); the running direction is
            e = (cos ψ, sin ψ, 0) and ``speed`` is along it. Not wrapped: a turning command
            grows through ±π continuously.
        yaw_rate: The rate of change of ``heading``, rad/s (a feed-forward: ``heading`` already
            is its integral, as :meth:`flatslip.core.runtime.scenarios.Scenario.command` gives
            it; 0 for a constant heading).
    """

    speed: float
    apex_height: float
    lateral_speed: float = 0.0
    heading: float = 0.0
    yaw_rate: float = 0.0


@dataclass(frozen=True)
class SagittalState:
    """CoM state of the planar SLIP, relative to the stance foot.

    Attributes:
        x: Horizontal CoM position relative to the foot, m (positive: CoM ahead of foot).
        z: CoM height above the foot contact point, m.
        xd: Horizontal CoM velocity, m/s.
        zd: Vertical CoM velocity, m/s.
    """

    x: float
    z: float
    xd: float
    zd: float

    def as_array(self) -> np.ndarray:
        """(x, z, xd, zd) as a float array, shape (4,)."""
        return np.array([self.x, self.z, self.xd, self.zd], dtype=float)


@dataclass(frozen=True)
class StancePlan:
    """One planned stance of the actuated SLIP (the paper's section II.B).

    Time ``t`` runs from 0 at touchdown to ``duration`` at the planned lift-off.
    Positions are relative to the stance foot, in the sagittal plane.

    Attributes:
        duration: Planned stance time T in s.
        t: Sample times in s, shape (K,).
        x, z: Planned CoM position relative to the foot, m, shape (K,) each.
        xd, zd: Planned CoM velocity, m/s, shape (K,) each.
        xdd, zdd: Planned CoM acceleration, m/s², shape (K,) each.
        u1: Leg-length actuator displacement, m, shape (K,).
        u2: Hip torque about the foot, N·m, shape (K,).
        force: Planned ground force on the foot (fx, fz), N, shape (K, 2).
        liftoff: Planned CoM state at lift-off.
        target: Desired lift-off state y_d the plan aimed at.
        value: Optimal value V_S of the planning QP (dimensionless cost).
        coefficients: Flat-output coefficients (implementation-defined), kept so that
            :meth:`~flatslip.core.interfaces.StancePlanner.evaluate` can sample the
            plan at any time without re-solving.
    """

    duration: float
    t: np.ndarray
    x: np.ndarray
    z: np.ndarray
    xd: np.ndarray
    zd: np.ndarray
    xdd: np.ndarray
    zdd: np.ndarray
    u1: np.ndarray
    u2: np.ndarray
    force: np.ndarray
    liftoff: SagittalState
    target: SagittalState
    value: float
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class Foothold:
    """A planned touchdown location.

    Attributes:
        position: Foot contact point in the world frame, m, shape (3,). z is the ground height.
        touchdown_angle: Leg angle from the vertical in the sagittal plane at touchdown,
            rad, positive with the foot ahead of the CoM.
        time_to_touchdown: Predicted time until touchdown in s (ballistic flight), or
            ``nan`` when the planner does not predict it.
        value: The criterion the planner minimised (V_S for the value-function planner),
            ``nan`` when not applicable.
    """

    position: np.ndarray
    touchdown_angle: float
    time_to_touchdown: float = float("nan")
    value: float = float("nan")


@dataclass(frozen=True)
class CentroidalState:
    """CoM and base orientation state used by the foothold planners and the MPC.

    Attributes:
        t: Time in s.
        com_pos: CoM position in the world frame, m, shape (3,).
        com_vel: CoM velocity in the world frame, m/s, shape (3,).
        euler: Base Z-Y-X Euler angles (roll, pitch, yaw), rad, shape (3,).
        omega: Base angular velocity in the world frame, rad/s, shape (3,).
        foot_pos: Foot contact points in the world frame, m, shape (2, 3).
        contact: Estimated contact flags, shape (2,), bool.
    """

    t: float
    com_pos: np.ndarray
    com_vel: np.ndarray
    euler: np.ndarray
    omega: np.ndarray
    foot_pos: np.ndarray
    contact: np.ndarray


@dataclass(frozen=True)
class MPCProblem:
    """One convex MPC problem on the single-rigid-body model (paper's eq. 7-8).

    The horizon has n steps of possibly unequal length (an event-aligned grid).
    The SRB state is x = [Θ, p, ω, ṗ] (12,): Z-Y-X Euler angles (roll, pitch, yaw) in rad,
    CoM position in m (world), angular velocity in rad/s (world), CoM velocity in m/s (world).

    Attributes:
        x0: Current SRB state, shape (12,).
        x_ref: Reference states x_1..x_n, shape (n, 12).
        dt: Length of each step in s, shape (n,).
        contact: Contact schedule, True where foot i is in stance during step k, shape (n, 2).
        foot_pos: Foot contact positions in the world frame during each step, m, shape (n, 2, 3).
        mass: SRB mass in kg.
        inertia: SRB inertia about the CoM in the body frame, kg·m², shape (3, 3).
        mu: Friction coefficient of the pyramid.
        fz_max: Upper bound on each stance foot's normal force, N.
        t0: Time of x0 in s (absolute). Lets an MPC shift its previous solution onto a new
            grid when a solve fails.
    """

    x0: np.ndarray
    x_ref: np.ndarray
    dt: np.ndarray
    contact: np.ndarray
    foot_pos: np.ndarray
    mass: float
    inertia: np.ndarray
    mu: float = 0.6
    fz_max: float = 400.0
    t0: float = 0.0


@dataclass(frozen=True)
class MPCSolution:
    """Result of one MPC update.

    Attributes:
        forces: Planned ground forces per step and foot in the world frame, N, shape (n, 2, 3).
        states: Predicted SRB states x_0..x_n, shape (n + 1, 12).
        ok: False when the solver failed and this is the previous solution shifted.
        status: Human-readable solver status.
        solve_time: Wall time of assembly plus solve in s.
    """

    forces: np.ndarray
    states: np.ndarray
    ok: bool = True
    status: str = "optimal"
    solve_time: float = 0.0


@dataclass(frozen=True)
class WBCCommand:
    """Task references for the whole-body controller at one tick.

    Attributes:
        stance: Which feet are in stance (their contact is constrained), shape (2,), bool.
        com_pos: Reference CoM position in the world frame, m, shape (3,).
        com_vel: Reference CoM velocity in the world frame, m/s, shape (3,).
        com_acc: Feedforward CoM acceleration in the world frame, m/s², shape (3,).
        base_quat: Reference base orientation, (w, x, y, z), shape (4,).
        base_ang_vel: Reference base angular velocity in the world frame, rad/s, shape (3,).
        base_ang_acc: Feedforward base angular acceleration in the world frame, rad/s², shape (3,).
        foot_pos: Reference positions of each foot's lowest point (sphere centre minus
            foot_radius along world z: the point that touches flat ground, the same point as
            :attr:`Foothold.position`) in the world frame, m, shape (2, 3). Used for swing feet.
        foot_vel: Reference velocities of those points in the world frame, m/s, shape (2, 3).
        foot_acc: Feedforward accelerations of those points in the world frame, m/s², shape (2, 3).
        forces: MPC ground forces for the stance feet in the world frame, N, shape (2, 3)
            (a reference the WBC may regularise toward; zero for swing feet).
    """

    stance: np.ndarray
    com_pos: np.ndarray
    com_vel: np.ndarray
    com_acc: np.ndarray
    base_quat: np.ndarray
    base_ang_vel: np.ndarray
    base_ang_acc: np.ndarray
    foot_pos: np.ndarray
    foot_vel: np.ndarray
    foot_acc: np.ndarray
    forces: np.ndarray


@dataclass(frozen=True)
class WBCOutput:
    """Result of one whole-body control tick.

    Attributes:
        tau: Joint torques in N·m, canonical order, within the model's limits, shape (6,).
        base_lin_acc: Commanded base-origin linear acceleration in the world frame, m/s², (3,)
            (the time derivative of ``RobotState.base_lin_vel``).
        base_ang_acc: Commanded base angular acceleration in the world frame, rad/s², (3,).
        qdd: Commanded joint accelerations, rad/s², shape (6,).
        forces: Ground forces the controller planned on each foot (world frame), N, (2, 3);
            zero for swing feet.
        ok: False when the solver failed and ``tau`` is the documented fallback.
        status: Human-readable solver status.
    """

    tau: np.ndarray
    base_lin_acc: np.ndarray
    base_ang_acc: np.ndarray
    qdd: np.ndarray
    forces: np.ndarray
    ok: bool = True
    status: str = "optimal"
