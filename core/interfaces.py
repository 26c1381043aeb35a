"""Abstract interfaces of flatslip's layers.

Each layer kind is an abstract base class. Plugins register concrete classes
(or factories) under a name through :mod:`flatslip.core.hookspecs`. Every factory is
called as ``factory(robot, **options)`` with the shared :class:`~flatslip.core.robot.RobotModel`;
the registry passes only the options the factory's signature accepts.

The control loop calls these plain methods; hooks are never called inside it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from flatslip.core.robot import GRAVITY, RobotModel
from flatslip.core.types import (
    CentroidalState,
    ContactReading,
    EstimatedState,
    Foothold,
    GaitCommand,
    Measurement,
    MPCProblem,
    MPCSolution,
    RobotState,
    SagittalState,
    StancePlan,
    WBCCommand,
    WBCOutput,
    foot_flags,
    maker,
)

if TYPE_CHECKING:
    from flatslip.core.numerics.slip import SlipParams

_new_reading, _new_measurement = maker(ContactReading), maker(Measurement)

#: Layer kinds, spelled as in ``flatslip plugins`` and the entry-point registry.
KINDS: tuple[str, ...] = ("stance_planner", "foothold_planner", "mpc", "wbc", "backend", "estimator", "terrain")


class Component(ABC):  # noqa: B024 - the common base of the layer ABCs; each layer declares its own methods
    """Common base: a named component of one layer kind.

    Attributes:
        kind: Layer kind, one of :data:`KINDS`.
        name: Registered name (set by the registry when created through it).
        capabilities: Declared capabilities (e.g. ``{"deterministic"}``) used by the
            conformance kit to select checks.
        known_deviations: Conformance checks this component is known to fail, as
            ``{check_name: reason}``; the kit reports them as expected failures.
    """

    kind: str = ""
    name: str = ""
    capabilities: frozenset[str] = frozenset()
    known_deviations: ClassVar[dict[str, str]] = {}


class StancePlanner(Component):
    """Plans one stance of the actuated SLIP in the sagittal plane.

    Besides planning, a stance planner tells the rest of the stack about the template it
    plans for: a foothold planner and the planning stack read :attr:`params` (the leg's rest
    length decides where a touchdown can happen), :meth:`nominal_stance_time`, :meth:`target`
    and :meth:`nominal_touchdown_angle`.
    """

    kind = "stance_planner"

    #: The SLIP template's parameters (mass kg, stiffness N/m, rest length m, gravity m/s²)
    #: this planner plans for; set by every implementation (the conformance kit checks it).
    params: SlipParams

    @abstractmethod
    def nominal_stance_time(self, command: GaitCommand) -> float:
        """Duration of a nominal stance at ``command``, s (> 0)."""

    @abstractmethod
    def target(self, command: GaitCommand) -> SagittalState:
        """The desired lift-off state for ``command``, relative to the stance foot (x, z in m;
        xd, zd in m/s)."""

    def nominal_touchdown_angle(self, command: GaitCommand) -> float | None:
        """Touchdown angle of the periodic gait at ``command``, rad from vertical (positive: foot
        ahead of the CoM), or ``None`` when the planner knows none (the default)."""
        return None

    @abstractmethod
    def plan(self, touchdown: SagittalState, command: GaitCommand) -> StancePlan:
        """Plan the stance that starts at ``touchdown`` and lifts off toward ``command``.

        Args:
            touchdown: CoM state relative to the stance foot at touchdown.
            command: Commanded flight speed and apex height for the flight after lift-off.

        Returns:
            The planned stance.

        Raises:
            SolverError: When no plan exists (infeasible QP); the message says why.
        """

    @abstractmethod
    def value(self, touchdown: SagittalState, command: GaitCommand) -> float:
        """The optimal value V_S of the plan from ``touchdown`` (``inf`` when infeasible).

        Cheaper than :meth:`plan` where possible: the foothold planner calls it many times.
        """

    @abstractmethod
    def evaluate(self, plan: StancePlan, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample ``plan`` at time ``t`` (s since touchdown, clipped to [0, T]).

        Returns:
            (position, velocity, acceleration) of the CoM relative to the foot in the
            sagittal plane, each shape (2,) as (x, z).
        """

    def evaluate_many(self, plan: StancePlan, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`evaluate` at each of ``times`` (k,), s since touchdown, in one call.

        The MPC's references ask for every node of a predicted stance at once
        (:meth:`~flatslip.core.control.locomotion.LocomotionStack.build_problem`). The default
        calls :meth:`evaluate` per time; a planner may do it faster, with row j equal to
        ``evaluate(plan, times[j])`` (the conformance kit checks it).

        Returns:
            (positions, velocities, accelerations), each shape (k, 2) as (x, z).
        """
        rows = [self.evaluate(plan, float(t)) for t in times]
        return tuple(np.array([row[i] for row in rows], dtype=float).reshape(len(rows), -1) for i in range(3))


class FootholdPlanner(Component):
    """Chooses where the next stance foot lands."""

    kind = "foothold_planner"

    @abstractmethod
    def foothold(self, state: CentroidalState, command: GaitCommand, foot: int,
                 stance_plan: StancePlan | None = None, time_to_liftoff: float | None = None) -> Foothold:
        """Plan the touchdown of ``foot`` (0 left, 1 right).

        During stance of the other foot, the result is the nominal target for the swing
        leg; during flight it is re-evaluated online from the instantaneous state.

        Args:
            state: Current CoM/base state (world frame).
            command: Current running command.
            foot: Index of the foot that will land.
            stance_plan: In stance, the current stance plan (its lift-off state, relative to
                the stance foot, starts the next flight); ``None`` in flight or before a plan.
            time_to_liftoff: In stance, the remaining stance time, s; ``None`` in flight.
        """

    def reset(self) -> None:
        """Forget any state kept between calls (called when a run starts). The default keeps
        none."""

    #: The ground the planner knows (:class:`~flatslip.core.terrain.HeightMap`), or None: flat
    #: ground at z = 0 (blind). Set by :meth:`set_terrain`.
    terrain = None

    def set_terrain(self, terrain) -> None:
        """Tell the planner the ground (a :class:`~flatslip.core.terrain.HeightMap`, or None
        for blind); called once before a run. A planner that ignores it plans for flat ground
        at z = 0. The default stores it in :attr:`terrain`."""
        self.terrain = terrain


class MPC(Component):
    """Receding-horizon planner of ground forces on the single-rigid-body model."""

    kind = "mpc"

    @abstractmethod
    def solve(self, problem: MPCProblem) -> MPCSolution:
        """Solve one MPC problem. Never returns NaN; on solver failure returns the previous
        solution shifted with ``ok=False``."""


class WholeBodyController(Component):
    """Maps task references to joint torques at the control rate."""

    kind = "wbc"

    @abstractmethod
    def compute(self, state: RobotState, command: WBCCommand) -> WBCOutput:
        """One control tick: torques realising the commanded task accelerations.

        Args:
            state: Estimated robot state (flatslip conventions).
            command: Task references.
        """


class StateEstimator(Component):
    """Turns sensor measurements into the state a controller may see.

    Attributes:
        reads_sensors: Whether :meth:`reset` and :meth:`update` read the sensor fields of a
            :class:`~flatslip.core.types.Measurement` (``imu_gyro``, ``imu_accel``,
            ``joint_pos``, ``joint_vel``). True by default. An estimator that reads only the
            simulator's ``true_state``, the ``contact`` reading, the time and the expected
            contact (``ground_truth``) declares False: the runner then skips the sensor model
            (:class:`~flatslip.core.runtime.sensors.SensorModel`, its noise drawn for nobody,
            every tick) and hands it the ideal measurement. The conformance kit checks the
            declaration (``check_estimator_reads_sensors``: with False, the estimates must not
            change when the sensor fields do).
    """

    kind = "estimator"
    reads_sensors: bool = True

    def reset(self, measurement: Measurement) -> None:
        """Initialise from a first measurement (default: nothing to do)."""

    @abstractmethod
    def update(self, measurement: Measurement) -> EstimatedState:
        """Estimate the state from the latest measurement."""


class TerrainProvider(Component):
    """Supplies what the planners know of the ground: a
    :class:`~flatslip.core.terrain.HeightMap`, or None for blind running.

    The reference providers are ``none`` (blind, the default) and ``map`` (the scenario's
    terrain as known ground truth, :class:`~flatslip.core.terrain.TerrainHeightMap`). A
    perception plugin registers another one under this kind.
    """

    kind = "terrain"

    @abstractmethod
    def height_map(self, terrain, ground_friction: float):
        """The height map for a run, asked once before it starts.

        Args:
            terrain: The scenario's :class:`~flatslip.core.terrain.TerrainSpec`, or None (flat
                floor); a provider that perceives the ground itself may ignore it.
            ground_friction: The run's ground friction coefficient outside friction patches.

        Returns:
            A :class:`~flatslip.core.terrain.HeightMap`, or None: blind (the planning stack
            takes the ground as level at the last touchdown's height, z = 0 on flat ground).
        """


class ContactAccumulator:
    """Foot forces of the latest physics step and their maximum since the last reading.

    Backends record the forces after every physics step (impacts in PyBullet last a single
    step) and build :meth:`Backend.contacts` from :meth:`reading`.

    Args:
        threshold: Normal force in N above which a foot counts as in contact.
    """

    def __init__(self, threshold: float):
        self.threshold = float(threshold)
        self.reset()

    def reset(self) -> None:
        """Forget all forces (at a backend reset)."""
        # Plain floats (left x, y, z, right x, y, z, and the two maxima) rather than small
        # arrays: backends record after every physics step, and numpy calls on 2x3 arrays
        # cost more than the arithmetic.
        self._f = [0.0] * 6
        self._max = [0.0, 0.0]
        #: Set by the backend when a body other than a foot touches the ground.
        self.other_ground_contact = False

    @property
    def forces(self) -> np.ndarray:
        """Forces (2, 3) on the feet during the latest physics step, world frame, N."""
        return np.array(self._f).reshape(2, 3)

    @property
    def max_normal(self) -> np.ndarray:
        """Largest normal force (2,) per foot since the last reading, N."""
        return np.array(self._max)

    def record(self, forces: np.ndarray) -> None:
        """Forces (2, 3) on the feet during the physics step just taken, world frame, N."""
        self.record_feet(*np.asarray(forces, dtype=float).reshape(6).tolist())

    def record_feet(self, lx: float, ly: float, lz: float, rx: float, ry: float, rz: float) -> None:
        """:meth:`record` with the six force components as numbers (left x, y, z, right x, y, z)."""
        self._f = [lx, ly, lz, rx, ry, rz]
        m = self._max
        # np.maximum(max, fz)'s rule: a NaN on either side stays NaN, a tie (a signed zero)
        # gives the second operand.
        ml, mr = m
        if not (ml > lz or ml != ml):
            m[0] = lz
        if not (mr > rz or mr != mr):
            m[1] = rz

    def reading(self) -> ContactReading:
        """The reading since the previous one; the next maximum starts from the force now acting."""
        f, m = self._f, self._max
        lz, rz = f[2], f[5]
        threshold = self.threshold
        ml, mr = m
        # On floats, what np.maximum(max, fn) and fn > threshold give element by element: NaN
        # on either side stays NaN, a tie gives the second operand (the sign of a zero), NaN
        # is no contact.
        forces = np.array(f)
        forces.shape = (2, 3)  # in place: a third of reshape()'s cost (every tick)
        reading = _new_reading(
            in_contact=foot_flags(lz > threshold, rz > threshold),
            forces=forces,
            max_normal_force=np.array((ml if (ml > lz or ml != ml) else lz, mr if (mr > rz or mr != mr) else rz)),
            other_ground_contact=bool(self.other_ground_contact),
        )
        # np.maximum(fn, 0.0): NaN stays NaN, -0.0 against 0.0 gives the second (0.0).
        self._max = [lz if (lz > 0.0 or lz != lz) else 0.0, rz if (rz > 0.0 or rz != rz) else 0.0]
        self.other_ground_contact = False
        return reading


#: Gravity (3,), m/s², world frame (measure()'s delta velocity; one array, not one per call).
_GRAVITY_VECTOR = np.array([0.0, 0.0, -GRAVITY])
_GRAVITY_LIST = _GRAVITY_VECTOR.tolist()


def _float_copy(x) -> np.ndarray:
    """``np.array(x, dtype=float)``: ``x.copy()`` for a float64 array (half the cost, every tick)."""
    return x.copy() if type(x) is np.ndarray and x.dtype == np.float64 else np.array(x, dtype=float)


#: Largest fraction of the base's own mass a negative ``payload_mass`` may remove
#: (:meth:`Backend.check_payload`).
MAX_BASE_MASS_REMOVED: float = 0.5


class Backend(Component):
    """A physics simulator running the robot, with flatslip's conventions.

    Conventions (the backends must obey them exactly so controllers cannot tell them apart):
    world z up, x forward; base quaternion (w, x, y, z); base linear and angular velocity in
    the world frame; joints in canonical order; torques clamped to the model's limits.

    Perturbation options every reference backend's constructor takes (validated with
    :meth:`check_options`):

    * ``friction: float | None = None``: the foot-ground friction coefficient μ (isotropic
      Coulomb), instead of the model's ``robot.mu``; the same as calling
      :meth:`set_ground_friction` right after construction.
    * ``payload_mass: float = 0.0``: kg added to the base as a point mass at the base origin,
      written into the simulator's model at load (base mass, centre of mass and inertia about
      it), never applied as a force. The controller's ``robot`` keeps the nominal figures.
      A negative value is a lighter base: that point mass removed, the exact inverse of adding
      it (on the shipped model, whose base CoM is its origin, the base inertia about its CoM is
      kept). At most :data:`MAX_BASE_MASS_REMOVED` of the base's own mass may be removed
      (:meth:`check_payload`; -3.3 kg on the shipped 6.6 kg base): beyond it a point-mass removal
      is no model of any real lighter base (the radius of gyration grows as 1/sqrt(mass)).

    Attributes:
        robot: The robot description the backend was built from (nominal figures).
        dt: Physics time step, s.
        total_mass: Total mass the simulator actually simulates, kg (``robot.total_mass`` plus
            the payload); base impulses divide by it.
    """

    kind = "backend"
    # What the IMU still has to feel (Backend._feel_impulse) and the previous delta-velocity
    # sample (measure()); per instance once set.
    _imu_impulse: np.ndarray | None = None
    _imu_previous: tuple[float, list[float] | np.ndarray] | None = None

    robot: RobotModel
    dt: float
    total_mass: float | None = None  # None: the robot's nominal total mass

    @staticmethod
    def check_options(owner: str, robot, dt, friction, payload_mass) -> tuple[float, float | None, float]:
        """Validate a backend's constructor arguments: the robot, the physics step ``dt`` and
        the ``friction`` and ``payload_mass`` options.

        Returns:
            (dt, friction or None, payload_mass) as floats.

        Raises:
            InvalidInputError: Naming the argument, the value received and what is valid.
        """
        from flatslip.core.errors import InvalidInputError

        if robot is None:
            raise InvalidInputError(f"{owner}: robot is required (flatslip.models.load_robot())")
        try:
            step = float(dt)
        except (TypeError, ValueError):
            step = math.nan
        if not (math.isfinite(step) and step > 0.0):
            raise InvalidInputError(f"{owner}: dt must be a positive time step in s, got {dt!r}")

        def number(name: str, value, what: str) -> float:
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise InvalidInputError(f"{owner}: {name} must be {what}, got {value!r} ({type(value).__name__})")
            value = float(value)
            if not (np.isfinite(value) and value >= 0.0):
                raise InvalidInputError(f"{owner}: {name} must be {what}, got {value!r}")
            return value

        mu = None if friction is None else number("friction", friction,
                                                  "a friction coefficient >= 0 (or None for the model's)")
        if isinstance(payload_mass, bool) or not isinstance(payload_mass, (int, float, np.integer, np.floating)) \
                or not np.isfinite(float(payload_mass)):
            raise InvalidInputError(f"{owner}: payload_mass must be a finite mass in kg (added to the base at its "
                                    f"origin; negative for a lighter base), got {payload_mass!r} "
                                    f"({type(payload_mass).__name__})")
        return step, mu, float(payload_mass)

    @staticmethod
    def check_payload(owner: str, base_mass: float, payload_mass: float) -> None:
        """Raise :class:`InvalidInputError` when a negative ``payload_mass`` removes more than
        :data:`MAX_BASE_MASS_REMOVED` of the base's mass ``base_mass`` (kg)."""
        from flatslip.core.errors import InvalidInputError

        limit = -MAX_BASE_MASS_REMOVED * float(base_mass)
        if payload_mass < limit:
            raise InvalidInputError(f"{owner}: payload_mass = {payload_mass} kg removes more than "
                                    f"{MAX_BASE_MASS_REMOVED:.0%} of the base's {base_mass:.3g} kg; valid: "
                                    f">= {limit:.3g} kg (negative values make the base lighter)")

    @staticmethod
    def check_terrain(owner: str, terrain):
        """Validate a backend's ``terrain`` option: a :class:`~flatslip.core.terrain.TerrainSpec`
        or None. Returns None for no terrain or a flat one (the model's own floor), else the spec.

        Raises:
            InvalidInputError: Anything else, naming what was given.
        """
        from flatslip.core.errors import InvalidInputError
        from flatslip.core.terrain import TerrainSpec

        if terrain is None:
            return None
        if not isinstance(terrain, TerrainSpec):
            raise InvalidInputError(f"{owner}: terrain must be a flatslip.core.terrain.TerrainSpec or None, "
                                    f"got {type(terrain).__name__}")
        return None if terrain.is_flat else terrain

    def ground_at(self, x: float, y: float) -> tuple[float, float]:
        """The ground as the engine has it at world (x, y): (height z in m, the friction
        coefficient a foot's contact there has). For conformance tests of the terrain; the
        default raises :class:`NotImplementedError`."""
        raise NotImplementedError(f"{type(self).__name__} does not report the ground (ground_at)")

    @abstractmethod
    def reset(self, state: RobotState) -> None:
        """Set the full simulator state (time is set to ``state.t``) and zero all forces."""

    @abstractmethod
    def step(self, tau: np.ndarray, n: int = 1) -> None:
        """Advance ``n`` physics steps holding joint torques ``tau`` (6,), N·m, clamped to limits."""

    @abstractmethod
    def get_state(self) -> RobotState:
        """The simulator's full state in flatslip conventions."""

    @abstractmethod
    def com(self) -> tuple[np.ndarray, np.ndarray]:
        """Whole-body CoM position (m) and velocity (m/s) in the world frame, each (3,)."""

    @abstractmethod
    def foot_positions(self) -> np.ndarray:
        """Foot sphere centres in the world frame, m, shape (2, 3)."""

    @abstractmethod
    def contacts(self) -> ContactReading:
        """Per-foot contact flags and forces as the simulator computes them.

        ``max_normal_force`` is the maximum since the previous call.
        """

    @abstractmethod
    def set_ground_friction(self, mu: float) -> None:
        """Set the effective foot-ground friction coefficient."""

    @abstractmethod
    def hold_base(self, fixed: bool) -> None:
        """Fix the floating base in the world at its current pose (for controller tests)."""

    @abstractmethod
    def apply_base_impulse(self, impulse: np.ndarray) -> None:
        """Apply a base impulse J (3,), N·s, world frame: the base linear velocity changes by
        J / total mass at once, so the whole robot's momentum changes by J.

        Implementations call :meth:`_feel_impulse` with J so the IMU feels the push."""

    def _feel_impulse(self, impulse: np.ndarray) -> None:
        """Record a base impulse J (3,), N·s, world frame, for the next :meth:`measure`.

        A push is a force on the base; applied as a velocity change between physics steps it is
        not in :meth:`imu_reading` (the specific force of the last step), so an IMU-driven
        estimator would not notice a push in flight at all (with ``kinematic_kf`` the paper's
        pushes then made the robot fall on both backends). :meth:`measure` adds it to the
        accelerometer as its mean over the measurement interval: Rᵀ J / (m Δt).
        """
        pending = self._imu_impulse
        self._imu_impulse = np.array(impulse, dtype=float) if pending is None else pending + impulse

    def measure(self, expected_contact: np.ndarray | None = None) -> Measurement:
        """Sensor data for the state estimator: IMU, joint encoders, ground truth and contacts.

        ``expected_contact`` ((2,) bool, or None) is passed through into the measurement's field of
        that name: the runner gives the controller's expectation here, so that the measurement is
        built once with it instead of copied to add it (a backend that overrides ``measure()``
        without this parameter still works: the runner then copies, as ``dataclasses.replace``).

        * ``imu_gyro`` and ``imu_accel`` come from :meth:`imu_reading` (None when the backend
          has no IMU); a base impulse applied since the previous call is added to the
          accelerometer as Rᵀ J / (m Δt) (:meth:`_feel_impulse`), so the reading integrates
          over the interval to the push's J / m;
        * ``joint_pos`` and ``joint_vel`` are the ideal (noise-free) encoder readings, the
          simulator's joint positions and velocities; :mod:`flatslip.core.runtime.sensors` adds noise;
        * the delta velocity is exact: this remembers the time and base linear velocity of the
          previous call and reports (v − v_prev) − g·(t − t_prev), g = (0, 0, −9.81) m/s² (see
          :class:`~flatslip.core.types.Measurement`). The first call after construction or
          :meth:`reset` reports zeros over an interval of 0 s; a backend's ``reset`` must call
          :meth:`_forget_imu` (a time earlier than the remembered one is also taken as a reset).

        Every call consumes the delta-velocity interval, so only the estimator's caller should
        measure.
        """
        state = self.get_state()
        t, v = float(state.t), state.base_lin_vel
        # The velocity as Python floats when it is the documented float64 (3,) array (every
        # tick; the array itself is not kept, so it needs no copy), else a float copy.
        if not (type(v) is np.ndarray and v.dtype == np.float64):
            v = np.array(v, dtype=float)
        if v.shape == (3,):
            v = v.tolist()
        delta, interval = self._imu_delta(t, v)
        imu = self.imu_reading()
        gyro, accel = (None, None) if imu is None else imu
        accel = self._impulse_accel(accel, state.base_quat, interval)
        return _new_measurement(t=state.t, true_state=state, contact=self.contacts(),
                     imu_delta_velocity=delta, imu_interval=interval,
                     imu_gyro=gyro, imu_accel=accel,
                     joint_pos=_float_copy(state.q), joint_vel=_float_copy(state.qd),
                     expected_contact=expected_contact)

    def _imu_delta(self, t: float, v) -> tuple[np.ndarray, float]:
        """:meth:`measure`'s delta velocity (3,), m/s, and its interval, s, for the base linear
        velocity ``v`` (world frame; three floats as a list, or an array) at time ``t``, s:
        (v − v_prev) − g·(t − t_prev) since the previous call, zeros over 0 s after a reset (or a
        time earlier than the remembered one). Remembers (t, v) for the next call."""
        previous = self._imu_previous
        if previous is None or t < previous[0]:
            delta, interval = np.zeros(3), 0.0
        elif type(v) is list and type(previous[1]) is list:
            # (v - v_prev) - g·interval element by element on Python floats: the same IEEE
            # operations in the same order as the numpy expression below, without its three
            # temporary arrays (every tick).
            interval = t - previous[0]
            (vx, vy, vz), (px, py, pz) = v, previous[1]
            gx, gy, gz = _GRAVITY_LIST
            delta = np.array(((vx - px) - gx * interval, (vy - py) - gy * interval, (vz - pz) - gz * interval))
        else:
            interval = t - previous[0]
            delta = np.asarray(v) - np.asarray(previous[1]) - _GRAVITY_VECTOR * interval
        self._imu_previous = (t, v)
        return delta, interval

    def _impulse_accel(self, accel: np.ndarray | None, base_quat: np.ndarray, interval: float) -> np.ndarray | None:
        """``accel`` (3,), m/s², base frame, with the base impulse felt since the previous
        :meth:`measure` (:meth:`_feel_impulse`) added as its mean over ``interval`` s: Rᵀ J / (m Δt),
        R from ``base_quat`` (w, x, y, z). Consumes the impulse."""
        impulse = self._imu_impulse
        if impulse is None:
            return accel
        self._imu_impulse = None
        if accel is not None and interval > 0.0:
            from flatslip.core.conventions import quat_to_matrix

            mass = float(self.total_mass or self.robot.total_mass)
            accel = accel + quat_to_matrix(base_quat).T @ (impulse / (mass * interval))
        return accel

    def imu_reading(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The ideal IMU on the base origin, axes along the base frame: (gyro, accel), or None.

        * gyro (3,), rad/s: the base angular velocity in the base frame, Rᵀω, at the end of the
          last physics step (the current state).
        * accel (3,), m/s²: the specific force of the base origin in the base frame, Rᵀ(a − g),
          g = (0, 0, −9.81) m/s², where a = (v(t) − v(t − dt)) / dt is the base origin's
          acceleration over the last physics step (the acceleration the integrator applied,
          so that the readings integrate exactly to the reported velocities) and R the base
          orientation at its end. A base impulse between steps does not appear in it (:meth:`measure`
          adds it). Before the first step after :meth:`reset`
          it is the specific force a step with zero joint torques would have.

        Readings are noise-free; :class:`flatslip.core.runtime.sensors.SensorModel` adds noise, bias
        and quantization. The default returns None (a backend without an IMU); the reference
        backends implement it, and tests/test_backends.py requires it of every registered
        backend (the conformance kit, ``flatslip.core.conformance``, does not check it).
        """
        return None

    def raw_step_time(self, steps: int = 1000, repeats: int = 5) -> float | None:
        """Wall time of ``steps`` raw engine steps of this backend's model, s: the best of
        ``repeats``, on a scratch copy of the simulation (the backend's state is unchanged).

        The physics-only cost against which the closed loop's cost is quoted
        (``python -m flatslip.core.benchmark``: loop time per simulated second over the time of
        1000 raw steps); ``None`` when the backend cannot time its engine alone (the default).
        """
        return None

    def _forget_imu(self) -> None:
        """Start the IMU's integration afresh at the next :meth:`measure` (call from ``reset``)."""
        self._imu_previous = None
        self._imu_impulse = None

    @property
    def time(self) -> float:
        """Simulation time in s."""
        return self.get_state().t

    @property
    def version(self) -> str:
        """Version of the underlying simulator."""
        return "unknown"

    def warnings(self) -> list[str]:
        """Simulator warnings issued since the last reset (empty when healthy)."""
        return []

    def close(self) -> None:
        """Release simulator resources."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
