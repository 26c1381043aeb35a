"""Drake simulator backend: the robot's URDF in a discrete ``MultibodyPlant``.

Install with ``pip install 'flatslip[drake]'`` (``drake==1.51.1``: later releases have no
wheel for this platform). Reads ``robot.urdf_path`` and runs it with flatslip's conventions.

Boundary conversions (see :mod:`flatslip.core.conventions`):

* The floating base is Drake's quaternion floating joint: ``q[0:4]`` is (w, x, y, z) and
  ``q[4:7]`` the base origin in the world; ``v[0:3]`` is the base's angular velocity and
  ``v[3:6]`` its origin's linear velocity, *both in the world frame* (angular first, the
  reverse of flatslip's order). Drake keeps the URDF link frame as the body frame, so no
  inertial-frame conversion is needed (unlike PyBullet).
* Drake integrates the quaternion to first order, q + dt·N(q)·v, and does not renormalise it:
  its norm drifts (2.8e-4 after 0.3 s of a 0.7 rad/s tumble, measured) while every kinematic
  quantity uses the normalised quaternion. :meth:`get_state` reports the normalised
  quaternion, the rotation Drake simulates; the state itself is never rewritten.
* Joint values are gathered by joint name into the canonical order. Torques go through one
  ``JointActuator`` per joint, added in canonical order (the URDF declares no transmissions),
  without effort limits: they are clamped to ``robot.torque_limits`` here, as in the other
  backends.

Stepping: the backend evaluates the plant's discrete update directly
(``EvalUniquePeriodicDiscreteUpdate`` then ``SetDiscreteState``) instead of running a
``Simulator``, so that one ``step`` is exactly one update from the current state at the
current torques (``Simulator.AdvanceTo`` from a fresh context also processes the update due
at the start time: N calls of one period took N + 1 updates, measured). ``use_sampled_output_ports``
is off, so the contact results at a state are those of the step taken from it: they are
evaluated first (one contact solve, cached and shared with the update) and recorded as the
forces of that step. Cost (CPU time per 1 ms step with a posture hold and the contact reading,
200-step blocks interleaved six times, the shared 2-core machine at load average 5-8, so
absolute figures are inflated): in flight 314 µs direct against 269 µs through
``AdvanceTo``, standing 703 against 832 µs: the direct update saves nothing that matters; the
step is SAP's solve and the plant's evaluation (``tamsi``, ``similar`` and point-only links
cost the same within the noise). ``flatslip bench --duration 3``, Drake then MuJoCo, twice:
simulator step (two physics steps) 1.50-1.56 ms median on Drake against 0.23-0.37 ms.

Contact (the paper is silent; chosen from the physics, and the same for every foot):

* **Point contact** (default, ``contact_model="point"``): a compliant point contact whose
  parameters reproduce the MJCF's contact time constant ``solref = (5 ms, 1)``. MuJoCo's
  contact is a critically damped oscillator of natural frequency ω = 1 / (0.005 s · 1) =
  200 rad/s for whatever mass rests on it; the robot's whole mass m = 7.95 kg on one foot
  (running stance) gives k = m ω² = 3.2e5 N/m (0.25 mm at the robot's weight, 0.7 mm at a
  3 g landing peak: a point foot on a hard floor) and critical damping c = 2 m ω =
  3.2e3 N·s/m. SAP models dissipation linearly through a relaxation time τ_d = c / k =
  2 / ω = 10 ms; TAMSI, Similar and Lagged use Hunt–Crossley, f = k x (1 + d ẋ), whose
  damping k d x equals c at the robot's static penetration m g / k for d = c / (m g) = 41 s/m,
  which also makes a landing plastic (no bounce), as in the other engines. Drake combines two
  geometries' stiffnesses in series, adds their relaxation times and averages Hunt–Crossley
  dissipations weighted by stiffness, so the floor and the robot both get 2 k, τ_d / 2 and d:
  the pair has exactly k and c (the standing sink is F / k, tests/test_drake_backend.py).
  SAP's near-rigid regime is switched off (``sap_near_rigid_threshold = 0``): it softened
  this contact to 1.5e5 N/m (measured), overriding the physical choice.
* **The base box and the leg links** are compliant hydroelastic bodies (E below) whatever the
  feet are, on a rigid hydroelastic floor (Drake's ``hydroelastic_with_fallback``: a pair
  without hydroelastic properties on both sides, e.g. a point foot and the floor, stays point
  contact). Drake's point contact between a box and a half space is its one deepest corner:
  a robot lying on its base box rocked from corner to corner (its accelerometer still read
  0.17 m/s² off gravity after 0.7 s, measured) instead of resting on the face.
* **Hydroelastic feet** (``contact_model="hydroelastic"``): the foot spheres are compliant
  hydroelastic bodies too. A sphere of radius R and modulus E pressed δ into a rigid
  plane carries F = π E δ² (the pressure field E·depth/R integrated over the patch), so
  E = 1.4e8 Pa gives the point model's 0.7 mm at the 3 g running peak; dissipation as above.
  Measured: 0.50 mm at 49 N per foot where πEδ² gives 0.33 mm (the sphere's 5 mm tessellation
  lies inside the sphere), and about 1 ms of CPU per step standing (3x the point contact).
* Friction: Coulomb, μ for the feet and the floor alike (Drake combines 2 μ₁μ₂ / (μ₁ + μ₂),
  so the pair has μ); Drake's discrete solvers use the dynamic coefficient only, set equal to
  the static one. The cone is isotropic.
* Discrete approximation (``approximation``): ``"sap"`` (default), Drake's convex SAP solver,
  which also treats the joint limits as constraints; ``"tamsi"``, ``"lagged"`` and
  ``"similar"`` are Drake's others. Measured against tests/test_backends.py: TAMSI's Newton
  iteration failed to converge when a held robot's legs slam into their stops, and Lagged
  bounds friction by the previous step's normal force, so a sliding foot's |f_t| / f_n missed
  μ by more than 1 %; Similar passes like SAP.
* Collision filtering as in the MJCF: the legs collide with each other and with the floor,
  but no link collides with the base or with its own leg.

Other choices:

* :meth:`hold_base` locks the floating joint (``RigidBody.Lock``): Drake then removes the
  base's six velocities from the discrete problem, so a held base does not move at all and
  the legs have exactly the fixed-base dynamics (no stiff weld to tune).
* ``payload_mass`` adds a point mass at the base origin to the base's spatial inertia (a
  parameter of the plant's context), so the CoM, the inertia and every dynamics quantity
  include it.
* :meth:`apply_base_impulse` adds J / m_total to the base's linear velocity; angular and
  joint velocities are unchanged, so the whole momentum changes by exactly J.
* The IMU (Drake's plant has no IMU sensor system here) is derived from the base state with
  the meaning of the other backends' readings: the gyro is Rᵀω now; the accelerometer is
  Rᵀ((v(t) − v(t − dt)) / dt − g) over the last physics step, with R the orientation after it.
  Before the first step after :meth:`reset` it is the reading a zero-torque step would give,
  from the discrete update evaluated (not applied) with zero torques.
"""

from __future__ import annotations

import logging
import math
from importlib import metadata

import numpy as np

from flatslip.core.errors import FlatslipError, InvalidInputError, SimulationError, check_shape
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import Backend, ContactAccumulator
from flatslip.core.robot import GRAVITY, RobotModel
from flatslip.core.types import ContactReading, RobotState

try:
    from pydrake.geometry import (
        AddCompliantHydroelasticProperties,
        AddContactMaterial,
        AddRigidHydroelasticProperties,
        CollisionFilterDeclaration,
        HalfSpace,
        ProximityProperties,
        RoleAssign,
    )
    from pydrake.math import RigidTransform
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
    from pydrake.multibody.tree import SpatialInertia, UnitInertia
    from pydrake.systems.framework import DiagramBuilder
except ImportError as exc:
    raise FlatslipError("the Drake backend needs the 'drake' package (pip install 'flatslip[drake]', "
                        "which installs drake==1.51.1)") from exc

#: Normal force in N above which a foot counts as in contact.
CONTACT_THRESHOLD = 1.0
#: Natural frequency (rad/s) and damping ratio of the MJCF's contact, solref = (5 ms, 1).
CONTACT_OMEGA, CONTACT_DAMPING_RATIO = 1.0 / 0.005, 1.0
#: Contact models and discrete approximations the backend accepts.
CONTACT_MODELS = ("point", "hydroelastic")
APPROXIMATIONS = ("sap", "tamsi", "lagged", "similar")
#: Hydroelastic modulus of the foot spheres, Pa (module docstring), and their mesh resolution, m.
HYDROELASTIC_MODULUS = 1.4e8
HYDROELASTIC_RESOLUTION = 0.005
_GRAVITY_VEC = np.array([0.0, 0.0, -GRAVITY])


class _DropHalfSpaceDeformableWarning(logging.Filter):
    """Drake warns that a rigid half space gets no *deformable* contact; nothing here is
    deformable, so the warning says nothing about this model (rigid contact works)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "half spaces are not currently supported for deformable contact" not in record.getMessage()


# Installed once, on Drake's own logger, and it drops that one message only.
logging.getLogger("drake").addFilter(_DropHalfSpaceDeformableWarning())


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q = (w, x, y, z); scalar code (runs every step)."""
    w, x, y, z = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return np.array([vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx])


class DrakeBackend(Backend):
    """The robot in a discrete Drake ``MultibodyPlant`` (module docstring for every choice).

    Args:
        robot: Robot description; ``robot.urdf_path`` is loaded.
        dt: Physics time step in s (default 1 ms): the plant's discrete period.
        contact_threshold: Normal force in N above which a foot counts as in contact.
        friction: Foot-ground friction coefficient, or None for the model's ``robot.mu``;
            see :meth:`set_ground_friction`.
        payload_mass: kg added to the base as a point mass at its origin (spatial inertia);
            negative removes that point mass (a lighter base, at most half the base's mass).
        contact_model: ``"point"`` (default) or ``"hydroelastic"`` (the feet).
        approximation: Drake's discrete contact approximation: ``"sap"`` (default),
            ``"tamsi"``, ``"lagged"`` or ``"similar"``.
    """

    capabilities = frozenset({"deterministic", "contact_forces", "hold_base"})

    def __init__(self, robot: RobotModel, dt: float = 1e-3, contact_threshold: float = CONTACT_THRESHOLD,
                 friction: float | None = None, payload_mass: float = 0.0, contact_model: str = "point",
                 approximation: str = "sap", terrain=None):
        dt, friction, payload_mass = self.check_options("DrakeBackend", robot, dt, friction, payload_mass)
        if self.check_terrain("DrakeBackend", terrain) is not None:
            # Not yet: the terrain's boxes would go in as collision geometry with the floor's
            # properties; until then a terrain run on Drake would silently run on flat ground.
            raise InvalidInputError("DrakeBackend does not support terrain yet (the scenario's [terrain]); "
                                    "run it with --backend mujoco or --backend pybullet")
        if contact_model not in CONTACT_MODELS:
            raise InvalidInputError(f"DrakeBackend: contact_model must be one of {CONTACT_MODELS}, "
                                    f"got {contact_model!r}")
        if approximation not in APPROXIMATIONS:
            raise InvalidInputError(f"DrakeBackend: approximation must be one of {APPROXIMATIONS}, "
                                    f"got {approximation!r}")
        self.robot = robot
        self.dt = dt
        self.contact_threshold = float(contact_threshold)
        self.payload_mass = payload_mass
        self.contact_model = contact_model
        self.approximation = approximation
        self._tau_max = np.asarray(robot.torque_limits, dtype=float)
        mu = float(robot.mu if friction is None else friction)
        self._build(robot, mu)
        self.ground_friction = mu
        self._contacts = ContactAccumulator(self.contact_threshold)
        self._accel_world = np.zeros(3)
        self.reset(RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height], q=robot.nominal_q))

    # -- construction ----------------------------------------------------------------------
    def _contact_properties(self, mu: float, role: str) -> ProximityProperties:
        """Proximity properties of a ``role``: "foot", "link" (another robot link) or "floor"."""
        m = float(self.robot.total_mass)
        k = m * CONTACT_OMEGA**2
        c = 2.0 * CONTACT_DAMPING_RATIO * m * CONTACT_OMEGA
        props = ProximityProperties()
        # Each side gets 2k and half the relaxation time: Drake puts the two geometries'
        # stiffnesses in series and adds their relaxation times (Hunt–Crossley dissipations
        # are averaged, weighted by stiffness).
        AddContactMaterial(dissipation=c / (m * GRAVITY), point_stiffness=2.0 * k,
                           friction=CoulombFriction(mu, mu), properties=props)
        props.AddProperty("material", "relaxation_time", 0.5 * c / k)
        if role == "floor":
            AddRigidHydroelasticProperties(props)
        elif role == "link" or self.contact_model == "hydroelastic":
            AddCompliantHydroelasticProperties(HYDROELASTIC_RESOLUTION, HYDROELASTIC_MODULUS, props)
        return props

    def _build(self, robot: RobotModel, mu: float) -> None:
        builder = DiagramBuilder()
        config = MultibodyPlantConfig(
            time_step=self.dt,
            # The base box and the leg cylinders are hydroelastic whatever the feet are (module
            # docstring); a pair without hydroelastic properties on both sides falls back to
            # point contact, so point feet stay point feet.
            contact_model="hydroelastic_with_fallback",
            discrete_contact_approximation=self.approximation,
            use_sampled_output_ports=False,
            # SAP's near-rigid regime (default threshold 1) would soften any contact it deems
            # too stiff for the step, measured here: the feet's k = 3.2e5 N/m became 1.5e5 N/m.
            # The compliance is a physical choice (module docstring), so SAP must keep it.
            sap_near_rigid_threshold=0.0,
        )
        plant, scene_graph = AddMultibodyPlant(config, builder)
        try:
            Parser(plant).AddModels(str(robot.urdf_path))
        except Exception as exc:  # noqa: BLE001 - re-raise Drake's errors as flatslip's
            raise FlatslipError(f"DrakeBackend: cannot load URDF {robot.urdf_path}: {exc}") from exc
        plant.mutable_gravity_field().set_gravity_vector(_GRAVITY_VEC)
        self._index_bodies(plant, robot)
        inspector = scene_graph.model_inspector()
        source = plant.get_source_id()
        self._foot_geoms = []
        for body in plant.GetBodyIndices(self._model):
            for gid in plant.GetCollisionGeometriesForBody(plant.get_body(body)):
                role = "foot" if body in self._foot_body_index else "link"
                if role == "foot":
                    self._foot_geoms.append(gid)
                scene_graph.AssignRole(source, gid, self._contact_properties(mu, role), RoleAssign.kReplace)
        if len(self._foot_geoms) != 2:
            raise FlatslipError(f"DrakeBackend: each foot link needs exactly one collision geometry; "
                                f"found {len(self._foot_geoms)} on {robot.foot_links}")
        self._floor_geom = plant.RegisterCollisionGeometry(
            plant.world_body(), RigidTransform(), HalfSpace(), "flatslip_floor", self._contact_properties(mu, "floor"))
        self._actuators = [plant.AddJointActuator(f"flatslip_{name}", plant.GetJointByName(name, self._model))
                           for name in robot.joint_names]
        plant.Finalize()
        self._filter_collisions(plant, scene_graph, robot)  # needs the finalized tree
        self._diagram = builder.Build()
        self._plant, self._scene_graph = plant, scene_graph
        self._ctx = self._diagram.CreateDefaultContext()
        self._pc = plant.GetMyMutableContextFromRoot(self._ctx)
        self._sgc = scene_graph.GetMyMutableContextFromRoot(self._ctx)
        self._tau_port = plant.get_actuation_input_port().FixValue(self._pc, np.zeros(6))
        self._contact_port = plant.get_contact_results_output_port()
        self._index_state(plant, robot)
        self._add_payload(plant)
        self.total_mass = float(plant.CalcTotalMass(self._pc))
        self._inspector = inspector

    def _index_bodies(self, plant, robot: RobotModel) -> None:
        if not plant.HasBodyNamed(robot.base_link):
            raise FlatslipError(f"DrakeBackend: URDF has no link {robot.base_link!r} (robot.base_link)")
        self._base = plant.GetBodyByName(robot.base_link)
        self._model = self._base.model_instance()
        missing = [f for f in robot.foot_links if not plant.HasBodyNamed(f, self._model)]
        if missing:
            raise FlatslipError(f"DrakeBackend: URDF lacks foot links {missing}")
        self._feet = [plant.GetBodyByName(f, self._model) for f in robot.foot_links]
        self._foot_body_index = {foot.index(): i for i, foot in enumerate(self._feet)}
        self._robot_bodies = set(plant.GetBodyIndices(self._model))
        missing = [n for n in robot.joint_names if not plant.HasJointNamed(n, self._model)]
        if missing:
            raise FlatslipError(f"DrakeBackend: URDF lacks joints {missing}")

    def _filter_collisions(self, plant, scene_graph, robot: RobotModel) -> None:
        """No collision between the base and a leg, or within one leg (the MJCF's bits)."""
        manager = scene_graph.collision_filter_manager()
        # A leg: every body outboard of its first (ab/ad) joint.
        for first in (robot.joint_names[0], robot.joint_names[3]):
            joint = plant.GetJointByName(first, self._model)
            leg = [plant.get_body(b) for b in plant.GetBodiesKinematicallyAffectedBy([joint.index()])]
            geoms = plant.CollectRegisteredGeometries([self._base] + leg)
            manager.Apply(CollisionFilterDeclaration().ExcludeWithin(geoms))

    def _index_state(self, plant, robot: RobotModel) -> None:
        joints = [plant.GetJointByName(n, self._model) for n in robot.joint_names]
        self._jq = np.array([j.position_start() for j in joints])
        self._jv = np.array([j.velocity_start() for j in joints])
        qs, vs = self._base.floating_positions_start(), self._base.floating_velocities_start_in_v()
        if not self._base.is_floating_base_body():
            raise FlatslipError(f"DrakeBackend: link {robot.base_link!r} must be a floating body")
        self._bq, self._bv = qs, vs
        self._nq, self._nv = plant.num_positions(), plant.num_velocities()

    def _add_payload(self, plant) -> None:
        """A point mass ``payload_mass`` at the base origin, added (or, negative, removed)."""
        if self.payload_mass == 0.0:
            return
        M = self._base.CalcSpatialInertiaInBodyFrame(self._pc)
        m = M.get_mass()
        self.check_payload("DrakeBackend", m, self.payload_mass)  # a negative payload: at most half the base
        # About the base origin a point mass there changes the mass and the CoM only: the first
        # moment m·c and the rotational inertia about the origin stay. Built directly because a
        # negative point mass is no valid SpatialInertia to add.
        total = m + self.payload_mass
        I = M.CalcRotationalInertia().CopyToFullMatrix3() / total  # unit inertia about the origin
        G = UnitInertia(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])
        self._base.SetSpatialInertiaInBodyFrame(self._pc, SpatialInertia(total, m * M.get_com() / total, G))

    # -- state -----------------------------------------------------------------------------
    def reset(self, state: RobotState) -> None:
        if not isinstance(state, RobotState):
            raise InvalidInputError(f"DrakeBackend.reset: expected a RobotState, got {type(state).__name__}")
        plant, pc = self._plant, self._pc
        if self._base.is_locked(pc):
            self._base.Unlock(pc)
        quat = np.asarray(state.base_quat, dtype=float)
        quat = quat / np.linalg.norm(quat)
        x = np.zeros(self._nq + self._nv)
        bq, bv, nq = self._bq, self._bv, self._nq
        x[bq:bq + 4] = quat
        x[bq + 4:bq + 7] = state.base_pos
        x[self._jq] = state.q
        x[nq + bv:nq + bv + 3] = state.base_ang_vel
        x[nq + bv + 3:nq + bv + 6] = state.base_lin_vel
        x[nq + self._jv] = state.qd
        plant.SetPositionsAndVelocities(pc, x)
        self._ctx.SetTime(float(state.t))
        self._t = float(state.t)
        self._contacts.reset()
        self._forget_imu()
        self._probe_accelerometer()

    def _probe_accelerometer(self) -> None:
        # The reading of a zero-torque step from here, evaluated without taking it.
        held = self._tau_port.GetMutableData().get_value().get_value().copy()
        self._set_tau(np.zeros(6))
        v0 = self._base_lin_vel()
        x = self._plant.EvalUniquePeriodicDiscreteUpdate(self._pc).get_vector(0).get_value()
        bv = self._nq + self._bv
        self._accel_world = (x[bv + 3:bv + 6] - v0) / self.dt - _GRAVITY_VEC
        self._set_tau(held)

    def _set_tau(self, tau: np.ndarray) -> None:
        # GetMutableData() marks everything that depends on the input out of date.
        self._tau_port.GetMutableData().get_mutable_value().SetFromVector(tau)

    def _x(self) -> np.ndarray:
        return self._pc.get_discrete_state_vector().get_value()

    def _base_lin_vel(self) -> np.ndarray:
        bv = self._nq + self._bv
        return self._x()[bv + 3:bv + 6].copy()

    def get_state(self) -> RobotState:
        x = self._x()
        bq, bv, nq = self._bq, self._nq + self._bv, self._nq
        quat = x[bq:bq + 4].copy()
        quat /= math.sqrt(quat @ quat)
        return RobotState(
            t=self._t,
            base_pos=x[bq + 4:bq + 7].copy(),
            base_quat=quat,
            base_lin_vel=x[bv + 3:bv + 6].copy(),
            base_ang_vel=x[bv:bv + 3].copy(),
            q=x[self._jq],
            qd=x[nq + self._jv],
        )

    def com(self) -> tuple[np.ndarray, np.ndarray]:
        plant, pc = self._plant, self._pc
        return (np.array(plant.CalcCenterOfMassPositionInWorld(pc, [self._model])),
                np.array(plant.CalcCenterOfMassTranslationalVelocityInWorld(pc, [self._model])))

    def foot_positions(self) -> np.ndarray:
        plant, pc = self._plant, self._pc
        return np.array([plant.EvalBodyPoseInWorld(pc, foot).translation() for foot in self._feet])

    # -- stepping --------------------------------------------------------------------------
    def step(self, tau: np.ndarray, n: int = 1) -> None:
        tau = check_shape("tau", tau, (6,), "DrakeBackend.step")
        if int(n) != n or n < 1:
            raise InvalidInputError(f"DrakeBackend.step: n must be a positive integer, got {n!r}")
        tau = np.minimum(np.maximum(tau, -self._tau_max), self._tau_max)
        self._set_tau(tau)
        plant, pc = self._plant, self._pc
        bv = self._nq + self._bv
        for k in range(int(n)):
            if k == n - 1:
                v_before = self._x()[bv + 3:bv + 6].copy()
            try:
                # The contact solve of the step from this state, shared with the update below.
                self._read_contacts(self._contact_port.Eval(pc))
                x = plant.EvalUniquePeriodicDiscreteUpdate(pc)
            except RuntimeError as exc:
                raise SimulationError(f"DrakeBackend: the {self.approximation} contact solver failed at "
                                      f"t = {self._t:.4f} s: {exc}") from exc
            pc.SetDiscreteState(x)
            self._t += self.dt
        self._ctx.SetTime(self._t)
        xv = self._x()
        self._accel_world = (xv[bv + 3:bv + 6] - v_before) / self.dt - _GRAVITY_VEC
        if not math.isfinite(float(xv.sum())):
            raise SimulationError(f"DrakeBackend: the simulation diverged at t = {self._t:.4f} s")

    def _read_contacts(self, results) -> None:
        forces = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        feet, robot, world = self._foot_body_index, self._robot_bodies, self._plant.world_body().index()
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            a, b = info.bodyA_index(), info.bodyB_index()
            if (a == world) == (b == world):
                continue  # robot-robot (legs), not the floor
            f = info.contact_force()  # on body B, world frame
            other, sign = (b, 1.0) if a == world else (a, -1.0)
            self._add_force(forces, feet, robot, other, sign * np.asarray(f))
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            bodies = [self._plant.GetBodyFromFrameId(self._inspector.GetFrameId(g)).index()
                      for g in (surface.id_M(), surface.id_N())]
            if (bodies[0] == world) == (bodies[1] == world):
                continue
            f = np.asarray(info.F_Ac_W().translational())  # on the body of id_M
            other, sign = (bodies[1], -1.0) if bodies[0] == world else (bodies[0], 1.0)
            self._add_force(forces, feet, robot, other, sign * f)
        self._contacts.record(np.array(forces))

    def _add_force(self, forces, feet, robot, body, f: np.ndarray) -> None:
        foot = feet.get(body)
        if foot is None:
            if body in robot and f[2] > 0.0:
                self._contacts.other_ground_contact = True
            return
        acc = forces[foot]
        acc[0] += f[0]
        acc[1] += f[1]
        acc[2] += f[2]

    def contacts(self) -> ContactReading:
        return self._contacts.reading()

    def imu_reading(self) -> tuple[np.ndarray, np.ndarray]:
        """Gyro (now) and accelerometer (over the last step) from the base state; see the module docstring."""
        x = self._x()
        bq, bv = self._bq, self._nq + self._bv
        w, qx, qy, qz = x[bq:bq + 4] / math.sqrt(x[bq:bq + 4] @ x[bq:bq + 4])
        conj = (w, -qx, -qy, -qz)
        return _rotate(conj, x[bv:bv + 3]), _rotate(conj, self._accel_world)

    # -- world -----------------------------------------------------------------------------
    def set_ground_friction(self, mu: float) -> None:
        """Make ``mu`` the foot-ground friction coefficient: the feet's and the floor's
        proximity properties in the scene graph's context (the plant reads them every step)."""
        mu = float(mu)
        if not (np.isfinite(mu) and mu >= 0.0):
            raise InvalidInputError(f"DrakeBackend.set_ground_friction: mu must be >= 0, got {mu!r}")
        source = self._plant.get_source_id()
        for gid, role in [(g, "foot") for g in self._foot_geoms] + [(self._floor_geom, "floor")]:
            self._scene_graph.AssignRole(self._sgc, source, gid, self._contact_properties(mu, role),
                                         RoleAssign.kReplace)
        #: The foot-ground friction coefficient in effect.
        self.ground_friction = mu

    def hold_base(self, fixed: bool) -> None:
        """Lock the floating base at its current pose (``True``) or release it.

        Drake's joint locking zeroes the base velocity and removes it from the dynamics (module
        docstring), so the base stays exactly put.
        """
        if fixed and not self._base.is_locked(self._pc):
            self._base.Lock(self._pc)
        elif not fixed and self._base.is_locked(self._pc):
            self._base.Unlock(self._pc)

    def apply_base_impulse(self, impulse: np.ndarray) -> None:
        J = check_shape("impulse", impulse, (3,), "DrakeBackend.apply_base_impulse")
        x = self._x().copy()
        bv = self._nq + self._bv
        x[bv + 3:bv + 6] += J / self.total_mass
        self._plant.SetPositionsAndVelocities(self._pc, x)
        self._feel_impulse(J)

    # -- diagnostics -----------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self._t

    @property
    def version(self) -> str:
        try:
            return f"drake {metadata.version('drake')} ({self.approximation}, {self.contact_model} contact)"
        except metadata.PackageNotFoundError:  # pragma: no cover
            return f"drake ({self.approximation}, {self.contact_model} contact)"

    def raw_step_time(self, steps: int = 1000, repeats: int = 5) -> float:
        """``steps`` raw discrete updates of the plant (``EvalUniquePeriodicDiscreteUpdate`` and
        ``SetDiscreteState``, no contact reading) from standing at the nominal posture with zero
        torques, on a scratch copy of the context, s: the best of ``repeats``; the backend's
        own state is untouched."""
        import time

        plant = self._plant
        scratch = self._ctx.Clone()
        pc = plant.GetMyMutableContextFromRoot(scratch)
        if self._base.is_locked(pc):
            self._base.Unlock(pc)
        plant.get_actuation_input_port().FixValue(pc, np.zeros(6))
        x0 = np.zeros(self._nq + self._nv)
        x0[self._bq] = 1.0
        x0[self._bq + 6] = self.robot.nominal_base_height
        x0[self._jq] = self.robot.nominal_q
        best = float("inf")
        for _ in range(repeats):
            plant.SetPositionsAndVelocities(pc, x0)
            t0 = time.perf_counter()
            for _ in range(steps):
                pc.SetDiscreteState(plant.EvalUniquePeriodicDiscreteUpdate(pc))
            best = min(best, time.perf_counter() - t0)
        return best

    def close(self) -> None:
        self._diagram = None
        self._ctx = self._pc = self._sgc = None


@hookimpl
def flatslip_register_components(register):
    register("backend", "drake", DrakeBackend)
