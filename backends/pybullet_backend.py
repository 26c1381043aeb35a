"""PyBullet simulator backend (headless, ``DIRECT`` mode).

Reads the robot's URDF and runs it with flatslip's conventions.

Boundary conversions (see :mod:`flatslip.core.conventions`):

* PyBullet quaternions are (x, y, z, w); flatslip's are (w, x, y, z).
* PyBullet diagonalises a non-diagonal inertia tensor into a rotated *inertial* frame and
  ``getBasePositionAndOrientation``/``getBaseVelocity`` report that frame (its origin is the
  base CoM, its orientation the principal axes: -26° of pitch for this robot). The backend
  converts to the URDF link frame with the local inertial pose from ``getDynamicsInfo``:
  ``T_link = T_inertial · T_local⁻¹`` and ``v_link = v_com + ω × (p_link - p_com)``, and the
  inverse on :meth:`reset`. Angular velocity is in the world frame in both.
* Joint values are gathered by joint name into the canonical order.

Choices (the paper is silent on all of these):

* The URDF is loaded with ``URDF_USE_INERTIA_FROM_FILE`` (PyBullet would otherwise recompute
  the inertia from the collision shapes) and ``URDF_USE_SELF_COLLISION |
  URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS``. The MJCF's contype/conaffinity bits make
  the two legs collide with each other and everything collide with the floor, but no link
  collide with the base or with its own leg; in a serial leg every same-leg pair and every
  base-leg pair is an ancestor pair, so excluding all ancestors gives the same set.
* PyBullet's default velocity motors are switched off (``VELOCITY_CONTROL`` with force 0) so
  that torque control is real; joint damping and the per-body linear/angular damping (0.04
  by default) are zeroed, since MuJoCo and the controllers' models have none; the joint
  speed cap (100 rad/s by default) is raised so that it never acts.
* Friction: PyBullet multiplies the two surfaces' coefficients. The plane has 1.0, so each
  link's own coefficient is the effective one: the feet get ``mu`` (0.6), other links the
  model's 0.6.
* ``terrain`` (a :class:`~flatslip.core.terrain.TerrainSpec`) adds one static box body per
  terrain box (:func:`~flatslip.core.terrain.terrain_boxes`) and lowers the plane to
  :func:`~flatslip.core.terrain.floor_height`. The boxes' collision margin is set to
  :data:`TERRAIN_MARGIN` (Bullet rounds a box's edges by its margin, 4 cm by default, which
  would round every step's edge), restitution and rolling friction to 0 like the plane; their
  friction is 1.0 like the plane's, and μ_patch / μ_feet on a friction patch, so that the
  product PyBullet forms is the patch's μ (recomputed by :meth:`set_ground_friction`).
* ``friction`` sets the feet's lateral friction (:meth:`set_ground_friction`);
  ``payload_mass`` raises the
  base mass with ``changeDynamics`` at load, keeping the inertia (see the constructor).
* Torques are set with ``TORQUE_CONTROL`` before every physics step (PyBullet applies them
  for one step), clamped to ``robot.torque_limits``.
* Contacts are read after every ``stepSimulation``: an impact in PyBullet often lasts one
  physics step, so ``max_normal_force`` keeps the maximum since the previous
  :meth:`contacts` call.
* :meth:`reset` first restores the world saved right after loading (``saveState``), which
  also clears the solver's cached contact impulses, so that two runs from the same state
  give identical trajectories.
* :meth:`hold_base` adds a ``JOINT_FIXED`` constraint between the base and the world at the
  base's current pose (``createConstraint``), with a large ``maxForce``: the base stays within
  0.4 µm and 7 µrad over 1 s of alternating full joint torques (measured).
* :meth:`apply_base_impulse` adds J / m_total to the base's linear velocity; angular and
  joint velocities are unchanged, so every link's velocity changes by the same amount and
  the total momentum by exactly J (the paper's method).
* The IMU (PyBullet has no sensors) is derived from the base state with the same meaning as
  MuJoCo's sensors in the MuJoCo backend: the gyro is Rᵀω of the current state; the
  accelerometer is Rᵀ((v(t) − v(t − dt)) / dt − g) with v the base origin's velocity just
  before and just after the last ``stepSimulation`` and R the orientation after it (PyBullet
  integrates velocities with explicit Euler, so this is the acceleration the step applied).
  Before the first step after :meth:`reset` it is the specific force of a zero-torque step,
  found by taking that step and restoring the world (``saveState``/``restoreState``).
"""

from __future__ import annotations

import math
from importlib import metadata

import numpy as np

from flatslip.core.conventions import quat_to_matrix, quat_wxyz_to_xyzw
from flatslip.core.errors import FlatslipError, InvalidInputError, SimulationError, check_shape
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import Backend, ContactAccumulator
from flatslip.core.robot import GRAVITY, RobotModel
from flatslip.core.terrain import TerrainSpec, floor_height, terrain_boxes
from flatslip.core.types import ContactReading, RobotState, maker

#: The pybullet module, imported by the first PyBulletBackend (_import_pybullet): registering the
#: backend must not load PyBullet, whose import prints a build banner on every command.
pb = None


def _import_pybullet():
    """Import pybullet once, without its "pybullet build time" banner (C-level stderr; the
    version is recorded in metrics.json under versions.simulator)."""
    global pb
    if pb is not None:
        return pb
    import contextlib
    import os
    import sys

    @contextlib.contextmanager
    def silenced():
        # The banner is written by C code to stderr; Python-level errors still raise.
        try:
            sys.stderr.flush()
            saved = os.dup(2)
            null = os.open(os.devnull, os.O_WRONLY)
        except (OSError, ValueError, AttributeError):  # no real fd 2 (embedded, captured): say nothing
            yield
            return
        try:
            os.dup2(null, 2)
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            os.close(null)

    try:
        with silenced():
            import pybullet
    except ImportError as exc:  # pragma: no cover - pybullet is a hard dependency
        raise FlatslipError("the PyBullet backend needs the 'pybullet' package (pip install pybullet)") from exc
    pb = pybullet
    return pb

#: Normal force in N above which a foot counts as in contact.
CONTACT_THRESHOLD = 1.0
#: Collision margin of the terrain's boxes, m (module docstring).
TERRAIN_MARGIN = 1e-4
#: Friction coefficient of the ground plane; PyBullet multiplies it with each link's.
PLANE_FRICTION = 1.0
_HOLD_MAX_FORCE = 1e6  # N: far above anything 33.5 N·m joints or gravity can produce
_GRAVITY_VEC = np.array([0.0, 0.0, -GRAVITY])
_GRAVITY_LIST = _GRAVITY_VEC.tolist()
_new_state = maker(RobotState)


def _qmul(a, b) -> tuple[float, float, float, float]:
    # Hamilton product in PyBullet's (x, y, z, w) order, in double precision: PyBullet's own
    # multiplyTransforms works in single precision (errors of 1e-8). As Python floats: the
    # per-tick callers build one array of the result, or none.
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _qmul_xyzw(a, b) -> np.ndarray:
    return np.array(_qmul(a, b))


def _rotate(q, v) -> tuple[float, float, float]:
    # v' = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z); scalar code because np.cross on
    # 3-vectors costs ~15 us, more than a physics step.
    x, y, z, w = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx


def _rotate_xyzw(q, v) -> np.ndarray:
    return np.array(_rotate(q, v))


def _cross(a, b) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class PyBulletBackend(Backend):
    """The robot in PyBullet, headless (``DIRECT`` mode).

    Args:
        robot: Robot description; ``robot.urdf_path`` is loaded.
        dt: Physics time step in s (default 1 ms).
        contact_threshold: Normal force in N above which a foot counts as in contact.
        solver_iterations: PyBullet's ``numSolverIterations`` (default 50, PyBullet's own).
        friction: Foot-ground friction coefficient, or None for the model's ``robot.mu``;
            see :meth:`set_ground_friction`.
        payload_mass: kg added to the base at its origin, through ``changeDynamics`` (mass,
            with the base's inertia tensor kept). PyBullet cannot move a link's centre of mass,
            so this needs the base CoM at the base origin (true of the shipped model), where a
            point mass changes the mass and not the inertia about the CoM. Negative: a lighter
            base (limit in :meth:`Backend.check_payload`).
    """

    capabilities = frozenset({"deterministic", "contact_forces", "hold_base", "terrain"})

    def __init__(
        self,
        robot: RobotModel,
        dt: float = 1e-3,
        contact_threshold: float = CONTACT_THRESHOLD,
        solver_iterations: int = 50,
        friction: float | None = None,
        payload_mass: float = 0.0,
        terrain: TerrainSpec | None = None,
    ):
        dt, friction, payload_mass = self.check_options("PyBulletBackend", robot, dt, friction, payload_mass)
        self.terrain = self.check_terrain("PyBulletBackend", terrain)
        _import_pybullet()
        self.robot = robot
        self.dt = dt
        self.contact_threshold = float(contact_threshold)
        self.payload_mass = payload_mass
        self._tau_max = np.asarray(robot.torque_limits, dtype=float)
        self._cid = None
        self._cid = pb.connect(pb.DIRECT)
        if self._cid < 0:
            raise FlatslipError("PyBulletBackend: cannot start a PyBullet DIRECT client")
        cid = self._cid
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=cid)
        pb.setTimeStep(self.dt, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSubSteps=0, numSolverIterations=int(solver_iterations),
                                     deterministicOverlappingPairs=1, physicsClientId=cid)
        plane_shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
        self._plane = pb.createMultiBody(0.0, plane_shape, physicsClientId=cid)
        pb.changeDynamics(self._plane, -1, lateralFriction=PLANE_FRICTION, restitution=0.0,
                          rollingFriction=0.0, spinningFriction=0.0, physicsClientId=cid)
        #: Terrain box bodies and their friction patch's μ (None: the ground's).
        self._terrain_bodies: dict[int, float | None] = (
            add_terrain(cid, self._plane, self.terrain) if self.terrain is not None else {})
        self._ground_bodies = [self._plane, *self._terrain_bodies]
        flags = (pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_USE_SELF_COLLISION
                 | pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS)
        try:
            self._body = pb.loadURDF(str(robot.urdf_path), basePosition=(0.0, 0.0, 10.0),
                                     useFixedBase=False, flags=flags, physicsClientId=cid)
        except pb.error as exc:
            pb.disconnect(cid)
            raise FlatslipError(f"PyBulletBackend: cannot load URDF {robot.urdf_path}: {exc}") from exc
        self._index_model(robot)
        try:
            self._add_payload()
        except FlatslipError:
            self.close()
            raise
        self._configure_dynamics(robot)
        if friction is not None:
            self.set_ground_friction(friction)
        self._hold = None
        self._contacts = ContactAccumulator(self.contact_threshold)
        self._neg_tau_max = -self._tau_max
        self._forget_cache()
        self._initial_world = pb.saveState(physicsClientId=cid)
        self._t = 0.0
        self._accel_world = np.zeros(3)
        self._probe_accelerometer()

    # -- construction ----------------------------------------------------------------------
    def _index_model(self, robot: RobotModel) -> None:
        cid, body = self._cid, self._body
        base_name = pb.getBodyInfo(body, physicsClientId=cid)[0].decode()
        if base_name != robot.base_link:
            raise FlatslipError(f"PyBulletBackend: URDF root link is {base_name!r}, expected {robot.base_link!r}")
        joints, links = {}, {}
        self._n_links = pb.getNumJoints(body, physicsClientId=cid)
        self._revolute = []
        for j in range(self._n_links):
            info = pb.getJointInfo(body, j, physicsClientId=cid)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
            if info[2] != pb.JOINT_FIXED:
                self._revolute.append(j)
        missing = [n for n in robot.joint_names if n not in joints]
        if missing:
            raise FlatslipError(f"PyBulletBackend: URDF lacks joints {missing}; it has {sorted(joints)}")
        self._joints = [joints[n] for n in robot.joint_names]
        missing = [n for n in robot.foot_links if n not in links]
        if missing:
            raise FlatslipError(f"PyBulletBackend: URDF lacks foot links {missing}; it has {sorted(links)}")
        self._feet = [links[n] for n in robot.foot_links]
        dyn = pb.getDynamicsInfo(body, -1, physicsClientId=cid)
        # Pose of the base's inertial (principal-axes) frame in the base link frame.
        self._local_pos = np.asarray(dyn[3], dtype=float)
        self._local_orn = np.asarray(dyn[4], dtype=float)
        self._local_orn_conj = self._local_orn * np.array([-1.0, -1.0, -1.0, 1.0])
        # The link-to-CoM offset expressed in the inertial frame: R_local^T p_local.
        self._local_offset = _rotate_xyzw(self._local_orn_conj, self._local_pos)
        self._origin_at_com = not np.any(self._local_offset)
        # The same as Python floats (get_state's scalar arithmetic, every tick).
        self._local_offset_f = tuple(self._local_offset.tolist())
        self._local_orn_conj_f = tuple(self._local_orn_conj.tolist())
        self._masses = np.array([pb.getDynamicsInfo(body, k, physicsClientId=cid)[0]
                                 for k in range(-1, self._n_links)])
        self._all_links = list(range(self._n_links))

    def _add_payload(self) -> None:
        cid, body = self._cid, self._body
        if self.payload_mass != 0.0:
            if np.abs(self._local_pos).max() > 1e-9:
                raise FlatslipError(f"PyBulletBackend: payload_mass needs the base's centre of mass at the base "
                                    f"origin (PyBullet cannot move a link's CoM); this URDF has it at "
                                    f"{self._local_pos.tolist()} m")
            info = pb.getDynamicsInfo(body, -1, physicsClientId=cid)
            self.check_payload("PyBulletBackend", float(info[0]), self.payload_mass)
            # Passing the inertia again: changing only the mass would let PyBullet recompute the
            # inertia from the collision box.
            pb.changeDynamics(body, -1, mass=info[0] + self.payload_mass, localInertiaDiagonal=info[2],
                              physicsClientId=cid)
            self._masses[0] = pb.getDynamicsInfo(body, -1, physicsClientId=cid)[0]
        #: Total simulated mass, kg (the model's plus the payload).
        self.total_mass = float(self._masses.sum())

    def _configure_dynamics(self, robot: RobotModel) -> None:
        cid, body = self._cid, self._body
        for k in range(-1, self._n_links):
            pb.changeDynamics(body, k, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              restitution=0.0, rollingFriction=0.0, spinningFriction=0.0,
                              maxJointVelocity=1e4, physicsClientId=cid)
            if k not in self._feet:
                pb.changeDynamics(body, k, lateralFriction=float(robot.mu), physicsClientId=cid)
        self.set_ground_friction(robot.mu)
        # Without this, every joint has a velocity motor that brakes it like a damper.
        pb.setJointMotorControlArray(body, self._revolute, pb.VELOCITY_CONTROL,
                                     forces=[0.0] * len(self._revolute), physicsClientId=cid)

    # -- state -----------------------------------------------------------------------------
    def _forget_cache(self) -> None:
        # What PyBullet reported about the current state, kept until the state changes (a
        # step, a reset, an impulse, a hold): get_state(), imu_reading(), com() and
        # foot_positions() each read the base pose and velocity, and every call into PyBullet
        # costs microseconds. The same calls on the same state return the same numbers.
        self._pose = None  # getBasePositionAndOrientation
        self._twist = None  # getBaseVelocity
        self._links = None  # getLinkStates of every link, with velocities

    def _base_pose(self):
        if self._pose is None:
            self._pose = pb.getBasePositionAndOrientation(self._body, physicsClientId=self._cid)
        return self._pose

    def _base_twist(self):
        if self._twist is None:
            self._twist = pb.getBaseVelocity(self._body, physicsClientId=self._cid)
        return self._twist

    def _link_states(self):
        if self._links is None:
            # Link state index 0 is the link's CoM position, 4 the URDF link frame's origin, 6
            # the CoM's linear velocity (world); forward kinematics for the current state.
            self._links = pb.getLinkStates(self._body, self._all_links, computeLinkVelocity=1,
                                           computeForwardKinematics=1, physicsClientId=self._cid)
        return self._links

    def reset(self, state: RobotState) -> None:
        if not isinstance(state, RobotState):
            raise InvalidInputError(f"PyBulletBackend.reset: expected a RobotState, got {type(state).__name__}")
        self.hold_base(False)
        pb.restoreState(self._initial_world, physicsClientId=self._cid)
        self._place(state)
        self._t = float(state.t)
        self._contacts.reset()
        self._forget_imu()
        self._forget_cache()
        self._probe_accelerometer()

    def _place(self, state: RobotState) -> None:
        """Put the robot in PyBullet at ``state`` (pose and velocities; time and sensors untouched)."""
        cid, body = self._cid, self._body
        quat = np.asarray(state.base_quat, dtype=float)
        quat = quat / np.linalg.norm(quat)
        R = quat_to_matrix(quat)
        pos_i = np.asarray(state.base_pos, dtype=float) + R @ self._local_pos
        orn_i = _qmul_xyzw(quat_wxyz_to_xyzw(quat), self._local_orn)
        omega = np.asarray(state.base_ang_vel, dtype=float)
        v_com = np.asarray(state.base_lin_vel, dtype=float) + _cross(omega, R @ self._local_pos)
        pb.resetBasePositionAndOrientation(body, pos_i, orn_i, physicsClientId=cid)
        pb.resetBaseVelocity(body, v_com, omega, physicsClientId=cid)
        for j, q, qd in zip(self._joints, state.q, state.qd):
            pb.resetJointState(body, j, float(q), float(qd), physicsClientId=cid)
        self._forget_cache()

    def _probe_accelerometer(self) -> None:
        # MuJoCo's accelerometer after a reset reads the zero-torque acceleration at the reset
        # state; take that step here and put the world back exactly as it was.
        cid, body = self._cid, self._body
        snapshot = pb.saveState(physicsClientId=cid)
        try:
            v0 = self._base_origin_velocity()
            pb.setJointMotorControlArray(body, self._joints, pb.TORQUE_CONTROL, forces=[0.0] * len(self._joints),
                                         physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
            self._forget_cache()
            self._accel_world = (self._base_origin_velocity() - v0) / self.dt - _GRAVITY_VEC
        finally:
            pb.restoreState(snapshot, physicsClientId=cid)
            pb.removeState(snapshot, physicsClientId=cid)
            self._forget_cache()

    def _base_origin_velocity(self) -> np.ndarray:
        """World-frame velocity of the base link origin (PyBullet reports the base CoM's)."""
        return np.array(self._base_origin_velocity_floats())

    def _base_origin_velocity_floats(self) -> tuple[float, float, float]:
        """:meth:`_base_origin_velocity` as Python floats: v_com + ω × (the link origin from the
        CoM), the array code's operations in its order."""
        v_com, omega = self._base_twist()
        if self._origin_at_com:
            return v_com  # the shipped model: one call instead of two (runs every step)
        rx, ry, rz = _rotate(self._base_pose()[1], self._local_offset_f)
        ox, oy, oz = -rx, -ry, -rz
        (vx, vy, vz), (wx, wy, wz) = v_com, omega
        return vx + (wy * oz - wz * oy), vy + (wz * ox - wx * oz), vz + (wx * oy - wy * ox)

    def imu_reading(self) -> tuple[np.ndarray, np.ndarray]:
        """Gyro (now) and accelerometer (over the last step) from the base state; see the module docstring."""
        orn_i = self._base_pose()[1]
        omega = self._base_twist()[1]
        # Rᵀx is x rotated by the conjugate of the link quaternion; scalar code, as in get_state.
        x, y, z, w = _qmul(orn_i, self._local_orn_conj_f)
        conj = (-x, -y, -z, w)
        return _rotate_xyzw(conj, omega), _rotate_xyzw(conj, self._accel_world)

    def get_state(self) -> RobotState:
        # The URDF link frame from PyBullet's inertial frame (module docstring), on Python
        # floats: one array per field instead of one per intermediate (every tick).
        (px, py, pz), orn_i = self._base_pose()
        rx, ry, rz = _rotate(orn_i, self._local_offset_f)
        ox, oy, oz = -rx, -ry, -rz  # the link origin from the base CoM, world frame
        x, y, z, w = _qmul(orn_i, self._local_orn_conj_f)
        (vx, vy, vz), omega = self._base_twist()
        wx, wy, wz = omega
        js = pb.getJointStates(self._body, self._joints, physicsClientId=self._cid)
        return _new_state(
            t=self._t,
            base_pos=np.array((px + ox, py + oy, pz + oz)),
            base_quat=np.array((w, x, y, z)),
            # v_com + ω × offset
            base_lin_vel=np.array((vx + (wy * oz - wz * oy), vy + (wz * ox - wx * oz), vz + (wx * oy - wy * ox))),
            base_ang_vel=np.array(omega),
            q=np.array([s[0] for s in js]),
            qd=np.array([s[1] for s in js]),
        )

    def com(self) -> tuple[np.ndarray, np.ndarray]:
        pos_i = self._base_pose()[0]
        v_i = self._base_twist()[0]
        links = self._link_states()
        # np.array of the rows is np.vstack's array (the same C-ordered float64 values) without
        # its per-row atleast_2d.
        p = np.array([pos_i, *[s[0] for s in links]])
        v = np.array([v_i, *[s[6] for s in links]])
        m = self._masses
        total = m.sum()  # one sum for both (the same value)
        return m.dot(p) / total, m.dot(v) / total  # @'s BLAS product and bits, without its dispatch

    def foot_positions(self) -> np.ndarray:
        links = self._link_states()
        # Index 4 is the URDF link frame: the foot link's origin is the sphere centre.
        return np.array([links[k][4] for k in self._feet])

    # -- stepping --------------------------------------------------------------------------
    def step(self, tau: np.ndarray, n: int = 1) -> None:
        if not (type(tau) is np.ndarray and tau.dtype == np.float64 and tau.shape == (6,)
                and math.isfinite(sum(tau.tolist()))):
            tau = check_shape("tau", tau, (6,), "PyBulletBackend.step")  # converts, or says what is wrong
        if (type(n) is not int or n < 1) and (int(n) != n or n < 1):
            raise InvalidInputError(f"PyBulletBackend.step: n must be a positive integer, got {n!r}")
        # np.clip's arithmetic without its dispatch layers (tau is finite here).
        forces = np.minimum(np.maximum(tau, self._neg_tau_max), self._tau_max).tolist()
        cid, body, joints, torque = self._cid, self._body, self._joints, pb.TORQUE_CONTROL
        for k in range(int(n)):
            if k == n - 1:
                v_before = self._base_origin_velocity_floats()
            pb.setJointMotorControlArray(body, joints, torque, forces=forces, physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
            self._forget_cache()
            self._t += self.dt
            self._read_contacts()
        # (v - v_before) / dt - g on Python floats: numpy's element-wise IEEE operations, without
        # its temporaries.
        (ax, ay, az), (bx, by, bz), dt = self._base_origin_velocity_floats(), v_before, self.dt
        gx, gy, gz = _GRAVITY_LIST
        self._accel_world = np.array(((ax - bx) / dt - gx, (ay - by) / dt - gy, (az - bz) / dt - gz))
        pos = self._base_pose()[0]
        if not math.isfinite(sum(pos)):
            raise SimulationError(f"PyBulletBackend: the simulation diverged at t = {self._t:.4f} s")

    def _read_contacts(self) -> None:
        forces = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        left, right = self._feet
        if self._terrain_bodies:
            ground = set(self._ground_bodies)
            points = [c for c in pb.getContactPoints(bodyA=self._body, physicsClientId=self._cid) if c[2] in ground]
        else:
            points = pb.getContactPoints(bodyA=self._body, bodyB=self._plane, physicsClientId=self._cid)
        for c in points:
            link, n, fn, f1, d1, f2, d2 = c[3], c[7], c[9], c[10], c[11], c[12], c[13]
            if link == left:
                foot = 0
            elif link == right:
                foot = 1
            else:
                if fn > 0.0:
                    self._contacts.other_ground_contact = True
                continue
            # Force on the robot (body A): normal along contactNormalOnB, friction along the
            # two lateral directions with the signed magnitudes PyBullet reports.
            acc = forces[foot]
            for k in range(3):
                acc[k] += fn * n[k] + f1 * d1[k] + f2 * d2[k]
        self._contacts.record_feet(*forces[0], *forces[1])

    def contacts(self) -> ContactReading:
        return self._contacts.reading()

    # -- world -----------------------------------------------------------------------------
    def set_ground_friction(self, mu: float) -> None:
        """Make ``mu`` the effective foot-ground friction coefficient.

        PyBullet multiplies the coefficients of the two surfaces; the plane keeps 1.0 and
        the feet get ``mu``.
        """
        mu = float(mu)
        if not (np.isfinite(mu) and mu >= 0.0):
            raise InvalidInputError(f"PyBulletBackend.set_ground_friction: mu must be >= 0, got {mu!r}")
        for foot in self._feet:
            pb.changeDynamics(self._body, foot, lateralFriction=mu / PLANE_FRICTION, physicsClientId=self._cid)
        patches = {b: p for b, p in getattr(self, "_terrain_bodies", {}).items() if p is not None}
        if patches and mu <= 0.0:
            raise InvalidInputError("PyBulletBackend.set_ground_friction: mu must be > 0 with friction patches "
                                    "(a patch's box friction is its mu divided by the feet's)")
        for b, patch in patches.items():
            pb.changeDynamics(b, -1, lateralFriction=patch / mu, physicsClientId=self._cid)
        #: The foot-ground friction coefficient in effect.
        self.ground_friction = mu

    def ground_at(self, x: float, y: float) -> tuple[float, float]:
        """The ground as PyBullet sees it at world (x, y): the height where a vertical ray from
        10 m up first meets the plane or a terrain box (robot links are stepped through), m,
        and the friction a foot's contact there has (the product of the two coefficients)."""
        cid, top = self._cid, 10.0
        z = top
        while True:
            hit = pb.rayTest([x, y, z], [x, y, -10.0], physicsClientId=cid)[0]
            body, fraction = hit[0], hit[2]
            if body < 0:
                raise FlatslipError(f"PyBulletBackend.ground_at: no ground under ({x}, {y})")
            z_hit = z + (-10.0 - z) * fraction
            if body in self._ground_bodies:
                break
            z = z_hit - 1e-6
        mu_ground = pb.getDynamicsInfo(body, -1, physicsClientId=cid)[1]
        mu_foot = pb.getDynamicsInfo(self._body, self._feet[0], physicsClientId=cid)[1]
        return float(z_hit), float(mu_ground * mu_foot)

    def hold_base(self, fixed: bool) -> None:
        """Fix the base to the world at its current pose (``True``) or release it.

        Uses a ``JOINT_FIXED`` constraint (see the module docstring). The base velocity is
        zeroed when the constraint engages.
        """
        cid, body = self._cid, self._body
        if fixed and self._hold is None:
            pos_i, orn_i = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
            pb.resetBaseVelocity(body, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), physicsClientId=cid)
            self._hold = pb.createConstraint(body, -1, -1, -1, pb.JOINT_FIXED, (0.0, 0.0, 0.0),
                                             parentFramePosition=(0.0, 0.0, 0.0),
                                             childFramePosition=pos_i, childFrameOrientation=orn_i,
                                             physicsClientId=cid)
            pb.changeConstraint(self._hold, maxForce=_HOLD_MAX_FORCE, physicsClientId=cid)
        elif not fixed and self._hold is not None:
            pb.removeConstraint(self._hold, physicsClientId=cid)
            self._hold = None
        self._forget_cache()

    def apply_base_impulse(self, impulse: np.ndarray) -> None:
        J = check_shape("impulse", impulse, (3,), "PyBulletBackend.apply_base_impulse")
        cid, body = self._cid, self._body
        v, w = pb.getBaseVelocity(body, physicsClientId=cid)
        pb.resetBaseVelocity(body, np.asarray(v) + J / self.total_mass, w, physicsClientId=cid)
        self._forget_cache()
        self._feel_impulse(J)

    # -- diagnostics -----------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self._t

    @property
    def version(self) -> str:
        try:
            return f"pybullet {metadata.version('pybullet')} (API {pb.getAPIVersion(physicsClientId=self._cid)})"
        except metadata.PackageNotFoundError:  # pragma: no cover
            return f"pybullet (API {pb.getAPIVersion()})"

    def raw_step_time(self, steps: int = 1000, repeats: int = 5) -> float:
        """``steps`` raw ``stepSimulation`` calls with zero joint torques from standing (the
        robot's nominal posture, both feet on the ground, at rest: the pose of MuJoCo's ``home``
        keyframe), s: the best of ``repeats``; the world is restored afterwards."""
        import time

        cid, body = self._cid, self._body
        snapshot = pb.saveState(physicsClientId=cid)
        best = float("inf")
        try:
            robot = self.robot
            self._place(RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height], q=robot.nominal_q))
            standing = pb.saveState(physicsClientId=cid)
            for _ in range(repeats):
                pb.restoreState(standing, physicsClientId=cid)
                pb.setJointMotorControlArray(body, self._joints, pb.TORQUE_CONTROL, forces=[0.0] * len(self._joints),
                                             physicsClientId=cid)
                t0 = time.perf_counter()
                for _ in range(steps):
                    pb.stepSimulation(physicsClientId=cid)
                best = min(best, time.perf_counter() - t0)
            pb.removeState(standing, physicsClientId=cid)
        finally:
            pb.restoreState(snapshot, physicsClientId=cid)
            pb.removeState(snapshot, physicsClientId=cid)
            self._forget_cache()
        return best

    def close(self) -> None:
        if self._cid is not None and self._cid >= 0:
            try:
                pb.disconnect(self._cid)
            except pb.error:
                pass
            self._cid = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def add_terrain(cid: int, plane: int, terrain: TerrainSpec) -> dict[int, float | None]:
    """Add the boxes of ``terrain`` to PyBullet client ``cid`` as static bodies, lower ``plane``
    to :func:`~flatslip.core.terrain.floor_height` (module docstring); {body id: patch μ or None}."""
    pb.resetBasePositionAndOrientation(plane, [0.0, 0.0, floor_height(terrain)], [0.0, 0.0, 0.0, 1.0],
                                       physicsClientId=cid)
    out: dict[int, float | None] = {}
    for box in terrain_boxes(terrain):
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=box.half_size.tolist(), physicsClientId=cid)
        body = pb.createMultiBody(0.0, shape, -1, box.center.tolist(), quat_wxyz_to_xyzw(box.quat).tolist(),
                                  physicsClientId=cid)
        pb.changeDynamics(body, -1, lateralFriction=PLANE_FRICTION, restitution=0.0, rollingFriction=0.0,
                          spinningFriction=0.0, collisionMargin=TERRAIN_MARGIN, physicsClientId=cid)
        out[body] = box.mu
    return out


def drop_probe(terrain: TerrainSpec | None, x: float, y: float, radius: float = 0.02, height: float = 0.3,
               duration: float = 1.0, dt: float = 1e-3) -> float:
    """Where a sphere dropped on ``terrain`` comes to rest: the z of its lowest point, m.

    A 1 kg sphere of ``radius`` m starts at rest ``height`` m above the ground at world (x, y),
    in a scene of the terrain alone (:func:`add_terrain`, the backend's plane and solver
    settings) and falls for ``duration`` s of ``dt`` steps.
    """
    from flatslip.core.terrain import TerrainHeightMap

    _import_pybullet()
    cid = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=cid)
        pb.setTimeStep(dt, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSubSteps=0, numSolverIterations=50, deterministicOverlappingPairs=1,
                                     physicsClientId=cid)
        plane = pb.createMultiBody(0.0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid),
                                   physicsClientId=cid)
        pb.changeDynamics(plane, -1, lateralFriction=PLANE_FRICTION, restitution=0.0, physicsClientId=cid)
        if terrain is not None and not terrain.is_flat:
            add_terrain(cid, plane, terrain)
        z0 = float(TerrainHeightMap(terrain).height(x, y)) if terrain is not None else 0.0
        shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=cid)
        ball = pb.createMultiBody(1.0, shape, -1, [x, y, z0 + height + radius], physicsClientId=cid)
        pb.changeDynamics(ball, -1, restitution=0.0, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        for _ in range(int(round(duration / dt))):
            pb.stepSimulation(physicsClientId=cid)
        return float(pb.getBasePositionAndOrientation(ball, physicsClientId=cid)[0][2] - radius)
    finally:
        pb.disconnect(cid)


@hookimpl
def flatslip_register_components(register):
    register("backend", "pybullet", PyBulletBackend)
