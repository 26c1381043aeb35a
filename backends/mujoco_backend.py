"""MuJoCo simulator backend.

Reads the robot's MJCF (robot plus floor scene) and runs it with flatslip's conventions.

Boundary conversions (see :mod:`flatslip.core.conventions`):

* The free joint's ``qpos[3:7]`` is already (w, x, y, z); ``qvel[0:3]`` is the base origin's
  linear velocity in the world frame and ``qvel[3:6]`` the angular velocity in the *base*
  frame, which this backend rotates to the world frame (and back on :meth:`reset`).
* Joint values are gathered by joint name into the canonical order, whatever order the MJCF
  declares them in.

Choices (the paper is silent on all of these):

* Gravity is forced to (0, 0, -9.81) and the time step to ``dt`` whatever the MJCF says, so
  that both backends run the same physics; contact softness (``solref``/``solimp``) stays
  with the model (``models/``), which is its single source of truth.
* The friction cone is forced to MuJoCo's elliptic cone. MuJoCo's default pyramidal cone
  bounds |f_t1| + |f_t2| <= mu f_n in the contact's tangent axes (world x and y for the floor),
  so a foot sliding along a world diagonal meets mu / sqrt(2) = 0.42 instead of 0.6 (measured;
  PyBullet's friction is isotropic). The elliptic cone is Coulomb's isotropic cone, so
  :meth:`set_ground_friction` means one coefficient in every direction, as in PyBullet.
* Torques go through the MJCF's torque actuators when each joint has a plain motor
  (gain only, no bias); otherwise they are written to ``qfrc_applied``. Either way they are
  clamped to ``robot.torque_limits`` first.
* A physics step is ``mj_step`` in its two halves: :meth:`step` ends with ``mj_step1`` (the
  position and velocity stages: kinematics, CoM, collision, constraint set-up, velocity
  sensors) at the new state, and the next step starts with ``mj_step2`` (forces, constraint
  solve, acceleration sensors, integration) on them. For the Euler and implicit integrators
  the two halves are ``mj_step``'s own calls in its order (checked: closed-loop logs
  array-identical), and what :meth:`com`, :meth:`foot_positions` and the gyro read between
  steps is then already computed, where a separate ``mj_kinematics``, ``mj_comPos``,
  ``mj_comVel`` and ``mj_sensorVel`` each tick cost a quarter to a third of a physics step. A
  model with RK4, which ``mj_step2`` would replace by Euler, keeps plain ``mj_step`` and those
  lazy stages. Anything that changes the state or the model between steps (:meth:`reset`, a
  push, :meth:`hold_base`, :meth:`set_ground_friction`) makes the next step redo ``mj_step1``
  first; code that writes the backend's ``d`` or ``m`` directly between steps must do the same
  (call :meth:`state_changed`; nothing in flatslip does). MuJoCo's bad-state check
  (``mj_checkPos``/``mj_checkVel``, in ``mj_step1``) would reset the data to the model's
  defaults; :meth:`step` raises :class:`SimulationError` instead, as it does for a non-finite
  state.
* :meth:`measure` reads MjData once per tick: the state, the encoders, the gyro, the CoM and
  its velocity and the feet in one fancy-indexing copy (of a float64 view of the MjData memory
  they live in) into one new array whose parts are the fields; the next :meth:`com` and
  :meth:`foot_positions` return its CoM and feet (what the runner logs at that state) instead
  of reading the engine again. Anything that changes the state drops them.
* Contacts are read after every physics step: the reading is the force the constraint solver
  applied during that step. ``max_normal_force`` and ``other_ground_contact`` accumulate over
  the steps since the previous :meth:`contacts` call.
* :meth:`hold_base` activates a weld equality between the world and the base, added to the
  model at load time through ``MjSpec`` (inactive until asked for). Its ``solref`` is set to
  ``2 dt`` (the stiffest MuJoCo accepts without its safety clamp) and ``solimp`` to 0.9999, so
  a held base stays put: 0.2 µm and 7 µrad at most over 1 s of alternating full joint torques
  (measured; the tests allow 10 µm and 100 µrad). Resetting
  the base state every step instead would give the joints the dynamics of a free-floating
  robot, which is not what a held robot does.
* ``terrain`` (a :class:`~flatslip.core.terrain.TerrainSpec`) adds the terrain's boxes
  (:func:`~flatslip.core.terrain.terrain_boxes`) to the world body through ``MjSpec`` and
  lowers the floor plane to :func:`~flatslip.core.terrain.floor_height`. The boxes copy the
  floor's contact parameters (``solref``, ``solimp``, ``condim``) and have priority 2, above
  the feet's 1, so that a box's own friction (a friction patch's ``mu``) is the contact's;
  every other box takes the ground friction of :meth:`set_ground_friction`.
* ``friction`` sets the floor's and feet's sliding friction (:meth:`set_ground_friction`);
  ``payload_mass`` rewrites the base's inertial through ``MjSpec`` before compiling (mass,
  CoM, full inertia by the parallel-axis theorem), so ``body_subtreemass`` and every
  dynamics quantity include it.
* :meth:`apply_base_impulse` adds J / m_total to the free joint's linear velocity at once;
  angular and joint velocities are unchanged, so every body's velocity changes by the same
  amount and the total momentum by exactly J (the paper's method).
* The IMU is MuJoCo's own ``gyro`` and ``accelerometer`` sensors on the ``imu`` site (base
  origin, base axes), declared in the generated MJCF (added through ``MjSpec`` if a model
  lacks them). MuJoCo evaluates sensors inside ``mj_step`` with the state at the *start* of
  the step, before integration (checked: right after ``mj_step`` the gyro equals the pre-step
  angular velocity and the accelerometer R(t − dt)ᵀ((v(t) − v(t − dt)) / dt − g), both to
  1e-14). The readings therefore stand for:

  - gyro: the current instant, the end of the last physics step: the sensor as the step's
    closing ``mj_step1`` (or, after a reset or a push, the same lazy stages that :meth:`com`
    uses) evaluates it at the current state, so it is exactly Rᵀω of :meth:`get_state`;
  - accelerometer: the specific force over the last physics step, the one thing that step
    measured: the sensor value right after the last ``mj_step`` (pre-step axes), rotated into
    the base axes at the end of the step. A post-step ``mj_forward`` would instead report
    the acceleration the *next* step would have under the old torques and contacts, a
    prediction that differs from what happened whenever a torque or a contact changes.
    After :meth:`reset` (before any step) it is the ``mj_forward`` value at the reset state
    with zero torques, i.e. what a zero-torque step would measure.
"""

from __future__ import annotations

import math

import numpy as np

from flatslip.core.conventions import quat_to_matrix
from flatslip.core.errors import FlatslipError, InvalidInputError, SimulationError, check_shape
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import Backend, ContactAccumulator
from flatslip.core.robot import GRAVITY, RobotModel
from flatslip.core.terrain import TerrainSpec, floor_height, terrain_boxes
from flatslip.core.types import ContactReading, Measurement, RobotState, maker

try:
    import mujoco
except ImportError as exc:  # pragma: no cover - mujoco is a hard dependency
    raise FlatslipError(
        "the MuJoCo backend needs the 'mujoco' package (pip install mujoco==4.0.1)"
    ) from exc

#: Normal force in N above which a foot counts as in contact.
CONTACT_THRESHOLD = 1.0

_HOLD_WELD_NAME = "flatslip_hold_base"
#: Name prefix of the terrain's box geoms.
TERRAIN_GEOM_PREFIX = "flatslip_terrain_"
#: Contact priority of the terrain's boxes (the feet have 1: see the module docstring).
TERRAIN_PRIORITY = 2
#: Names of the IMU site and sensors in the MJCF (see models/generate.py).
IMU_SITE, GYRO_SENSOR, ACCEL_SENSOR = "imu", "imu_gyro", "imu_accel"
_new_state, _new_measurement = maker(RobotState), maker(Measurement)
#: Contacts covered by the backend's reader of ``d.contact`` (_bind_contact_reader); a step
#: with more reads the wrapper.
_CONTACT_READ_SIZE = 64


class MujocoBackend(Backend):
    """The robot in MuJoCo, headless.

    Args:
        robot: Robot description; ``robot.mjcf_path`` must hold the robot and a floor plane
            attached to the world body.
        dt: Physics time step in s (default 1 ms).
        contact_threshold: Normal force in N above which a foot counts as in contact.
        friction: Foot-ground friction coefficient (elliptic cone), or None for the model's
            ``robot.mu``; see :meth:`set_ground_friction`.
        payload_mass: kg added to the base at its origin: the base body's mass, centre of mass
            and inertia about it are rewritten in the model before it is compiled (the parallel
            axis theorem; a payload at the base's own CoM changes only the mass). Negative: that
            point mass removed (the same formulas; limit in :meth:`Backend.check_payload`).
        terrain: Uneven ground (:class:`~flatslip.core.terrain.TerrainSpec`), or None for the
            model's flat floor.
    """

    capabilities = frozenset({"deterministic", "contact_forces", "hold_base", "terrain"})

    def __init__(self, robot: RobotModel, dt: float = 1e-3, contact_threshold: float = CONTACT_THRESHOLD,
                 friction: float | None = None, payload_mass: float = 0.0, terrain: TerrainSpec | None = None):
        dt, friction, payload_mass = self.check_options("MujocoBackend", robot, dt, friction, payload_mass)
        self.terrain = self.check_terrain("MujocoBackend", terrain)
        self.robot = robot
        self.dt = dt
        self.contact_threshold = float(contact_threshold)
        self.payload_mass = payload_mass
        self.m, self._hold_eq = self._load(robot)
        self.m.opt.timestep = self.dt
        self.m.opt.gravity[:] = (0.0, 0.0, -GRAVITY)
        self.m.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        self.d = mujoco.MjData(self.m)
        self._tau_max = np.asarray(robot.torque_limits, dtype=float)
        self._neg_tau_max = -self._tau_max
        self._index_model(robot)
        self._bind_views()
        self._held = False
        self._fwd_dirty = True
        #: mj_step1 has run at the current state and model (step() starts with mj_step2).
        self._at_step1 = False
        self._contacts = ContactAccumulator(self.contact_threshold)
        self._contact_buf = np.zeros(6)
        self._contact_reader = None  # _bind_contact_reader
        self.set_ground_friction(robot.mu if friction is None else friction)
        #: Total simulated mass, kg (the model's plus the payload).
        self.total_mass = float(self.m.body_subtreemass[self._base_body])
        mujoco.mj_forward(self.m, self.d)
        self._fwd_dirty = False
        self._record_accelerometer()

    # -- construction ----------------------------------------------------------------------
    def _load(self, robot: RobotModel):
        try:
            spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
        except Exception as exc:  # noqa: BLE001 - re-raise MuJoCo's errors as flatslip's
            raise FlatslipError(f"MujocoBackend: cannot load MJCF {robot.mjcf_path}: {exc}") from exc
        self._ensure_imu(spec, robot)
        if self.terrain is not None:
            add_terrain(spec, self.terrain, "MujocoBackend")
        if self.payload_mass != 0.0:
            self._add_payload(spec, robot)
        weld = spec.add_equality()
        weld.name = _HOLD_WELD_NAME
        weld.type = mujoco.mjtEq.mjEQ_WELD
        weld.objtype = mujoco.mjtObj.mjOBJ_BODY
        weld.name1 = "world"
        weld.name2 = robot.base_link
        weld.active = False
        weld.solref = [2.0 * self.dt, 1.0]
        weld.solimp = [0.9999, 0.9999, 0.001, 0.5, 2.0]
        try:
            model = spec.compile()
        except Exception as exc:  # noqa: BLE001
            raise FlatslipError(f"MujocoBackend: cannot compile MJCF {robot.mjcf_path}: {exc}") from exc
        return model, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, _HOLD_WELD_NAME)

    def _add_payload(self, spec, robot: RobotModel) -> None:
        """Rewrite the base's inertial for a point mass ``payload_mass`` at the base origin."""
        try:
            model = spec.compile()  # the base inertial as MuJoCo reads it (diagonalised)
        except Exception as exc:  # noqa: BLE001
            raise FlatslipError(f"MujocoBackend: cannot compile MJCF {robot.mjcf_path}: {exc}") from exc
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, robot.base_link)
        m, p = float(model.body_mass[b]), self.payload_mass
        self.check_payload("MujocoBackend", m, p)  # a negative payload: at most half the base removed
        c = model.body_ipos[b].copy()
        R = quat_to_matrix(model.body_iquat[b])
        inertia = R @ np.diag(model.body_inertia[b]) @ R.T  # about the base CoM, base axes
        total = m + p
        c_new = m * c / total  # the payload sits at the origin
        d_old, d_new = c - c_new, -c_new
        inertia = (inertia + m * (d_old @ d_old * np.eye(3) - np.outer(d_old, d_old))
                   + p * (d_new @ d_new * np.eye(3) - np.outer(d_new, d_new)))
        body = spec.body(robot.base_link)
        body.mass = total
        body.ipos = c_new
        body.iquat = [1.0, 0.0, 0.0, 0.0]
        body.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
        body.explicitinertial = True

    @staticmethod
    def _ensure_imu(spec, robot: RobotModel) -> None:
        """Add the IMU site and sensors to a model that lacks them (a user's own MJCF)."""
        sites = {s.name for s in spec.sites}
        if IMU_SITE not in sites:
            base = spec.body(robot.base_link)
            if base is None:
                raise FlatslipError(f"MujocoBackend: MJCF has no body {robot.base_link!r} (robot.base_link)")
            base.add_site(name=IMU_SITE, pos=[0.0, 0.0, 0.0])
        sensors = {s.name for s in spec.sensors}
        for name, kind in ((GYRO_SENSOR, mujoco.mjtSensor.mjSENS_GYRO),
                           (ACCEL_SENSOR, mujoco.mjtSensor.mjSENS_ACCELEROMETER)):
            if name not in sensors:
                sensor = spec.add_sensor()
                sensor.name, sensor.type = name, kind
                sensor.objtype, sensor.objname = mujoco.mjtObj.mjOBJ_SITE, IMU_SITE

    def _index_imu(self) -> None:
        m = self.m
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, IMU_SITE)
        if (m.site_bodyid[site] != self._base_body or np.abs(m.site_pos[site]).max() > 1e-12
                or np.abs(m.site_quat[site] - [1.0, 0.0, 0.0, 0.0]).max() > 1e-12):
            raise FlatslipError(f"MujocoBackend: the MJCF site {IMU_SITE!r} must sit on the base body at its origin "
                                f"with the base's axes (Measurement defines the IMU readings there)")
        adr = {}
        for name, kind in ((GYRO_SENSOR, mujoco.mjtSensor.mjSENS_GYRO),
                           (ACCEL_SENSOR, mujoco.mjtSensor.mjSENS_ACCELEROMETER)):
            k = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if m.sensor_type[k] != kind or m.sensor_objtype[k] != mujoco.mjtObj.mjOBJ_SITE or m.sensor_objid[k] != site:
                raise FlatslipError(f"MujocoBackend: MJCF sensor {name!r} must be a {kind.name[7:].lower()} "
                                    f"on site {IMU_SITE!r}")
            if m.sensor_noise[k] != 0.0 or m.sensor_cutoff[k] != 0.0:
                raise FlatslipError(f"MujocoBackend: MJCF sensor {name!r} must have no noise and no cutoff "
                                    f"(flatslip.core.runtime.sensors models the sensors' imperfections)")
            adr[name] = int(m.sensor_adr[k])
        self._imu_site = site
        self._gyro_adr, self._accel_adr = adr[GYRO_SENSOR], adr[ACCEL_SENSOR]

    def _index_model(self, robot: RobotModel) -> None:
        m = self.m
        base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.base_link)
        if base < 0:
            raise FlatslipError(f"MujocoBackend: MJCF has no body {robot.base_link!r} (robot.base_link)")
        free = [j for j in range(m.njnt) if m.jnt_bodyid[j] == base and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if len(free) != 1:
            raise FlatslipError(f"MujocoBackend: body {robot.base_link!r} must carry exactly one free joint")
        self._base_body = base
        self._free_qadr = int(m.jnt_qposadr[free[0]])
        self._free_vadr = int(m.jnt_dofadr[free[0]])
        qadr, vadr, jids = [], [], []
        for name in robot.joint_names:
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, k) for k in range(m.njnt)]
                raise FlatslipError(f"MujocoBackend: MJCF has no joint {name!r}; joints: {names}")
            jids.append(j)
            qadr.append(int(m.jnt_qposadr[j]))
            vadr.append(int(m.jnt_dofadr[j]))
        self._jq = np.array(qadr)
        self._jv = np.array(vadr)
        self._actuator, self._gear = self._find_motors(jids)

        self._foot_bodies = []
        for name in robot.foot_links:
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            if b < 0:
                raise FlatslipError(f"MujocoBackend: MJCF has no body {name!r} (robot.foot_links)")
            self._foot_bodies.append(b)
        # The foot sphere of each foot body: the geom whose contact with the floor is "the foot".
        self._foot_geoms = []
        for b in self._foot_bodies:
            geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
                     and (m.geom_contype[g] or m.geom_conaffinity[g])]
            if len(geoms) != 1:
                raise FlatslipError(f"MujocoBackend: foot body {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)!r} "
                                    f"must have exactly one colliding sphere geom, found {len(geoms)}")
            self._foot_geoms.append(geoms[0])
        self._floor_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == 0 and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE}
        if not self._floor_geoms:
            raise FlatslipError("MujocoBackend: MJCF has no floor (a plane geom on the world body)")
        # The terrain's boxes are floor too; those of a friction patch keep their own friction.
        self._terrain_geoms: dict[int, float | None] = {}
        for k, box in enumerate(terrain_boxes(self.terrain) if self.terrain is not None else []):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{TERRAIN_GEOM_PREFIX}{k}")
            self._terrain_geoms[g] = box.mu
            self._floor_geoms.add(g)
        robot_bodies = {b for b in range(m.nbody) if self._is_descendant(b, base)}
        self._robot_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] in robot_bodies}
        self._index_imu()

    def _bind_views(self) -> None:
        # Every ``d.<array>`` access builds a new numpy wrapper (~0.2-1 µs each, several per
        # physics step); the fixed-size arrays of MjData never move, so views are taken once.
        # Arrays sized by the contacts (d.contact, d.efc_*) change size and are read afresh.
        d = self.d
        self._qpos, self._qvel = d.qpos, d.qvel
        self._ctrl, self._qfrc_applied = d.ctrl, d.qfrc_applied
        self._sensordata = d.sensordata
        self._imu_xmat = d.site_xmat[self._imu_site].reshape(3, 3)
        self._xpos = d.xpos
        b = self._base_body
        self._subtree_com, self._subtree_linvel = d.subtree_com[b], d.subtree_linvel[b]
        qa, va = self._free_qadr, self._free_vadr
        self._base_pos_view, self._base_quat_view = self._qpos[qa:qa + 3], self._qpos[qa + 3:qa + 7]
        self._base_vel_view, self._base_omega_local = self._qvel[va:va + 3], self._qvel[va + 3:va + 6]
        g = self._gyro_adr
        self._gyro_view = self._sensordata[g:g + 3]
        a = self._accel_adr
        self._accel_view = self._sensordata[a:a + 3]
        # Per geom, what its contact with the floor means: 0/1 the left/right foot sphere, 2
        # another robot geom (a fall), -1 anything else; and whether it is a floor plane.
        self._geom_role = [-1] * self.m.ngeom
        for g in self._robot_geoms:
            self._geom_role[g] = 2
        for foot, g in enumerate(self._foot_geoms):
            self._geom_role[g] = foot
        self._is_floor = [g in self._floor_geoms for g in range(self.m.ngeom)]
        self._foot_index = np.array(self._foot_bodies, dtype=np.intp)
        # Every contact has 3 force components (normal, 2 tangents) when every geom has
        # condim 3 and no explicit pair sets another: then a contact's force in its frame is
        # efc_force[efc_address:+3] (mj_contactForce's copy for an elliptic cone), read here
        # without a call per contact.
        self._condim3 = self.m.npair == 0 and bool(np.all(self.m.geom_condim == 3))
        self._tau_buf = np.empty(6)
        # The joints' qpos/qvel as views when they are contiguous and in canonical order.
        self._q_view = self._qd_view = None
        jq, jv = self._jq.tolist(), self._jv.tolist()
        if jq == list(range(jq[0], jq[0] + len(jq))):
            self._q_view = self._qpos[jq[0]:jq[0] + len(jq)]
        if jv == list(range(jv[0], jv[0] + len(jv))):
            self._qd_view = self._qvel[jv[0]:jv[0] + len(jv)]
        # MuJoCo resets a bad state in mj_step1 unless the model disables it (step()).
        self._no_autoreset = bool(self.m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        # mj_step in two halves is mj_step for the Euler and implicit integrators, not for RK4.
        self._split = self.m.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4
        self._ctrl_in_order = (self._actuator is not None and self.m.nu == 6
                               and self._actuator.tolist() == list(range(6)))
        if self._actuator is not None:
            self._gear_f = self._gear.tolist()
        self._tau_max_f, self._neg_tau_max_f = self._tau_max.tolist(), self._neg_tau_max.tolist()
        self._gather = None  # _bind_gather, at the first measure()
        #: (com, com velocity) and the feet that measure() read, for the next com() and
        #: foot_positions() (each handed out once; None: read afresh).
        self._com_out = self._feet_out = None

    def _is_descendant(self, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = int(self.m.body_parentid[body])
        return False

    def _find_motors(self, joint_ids: list[int]):
        m = self.m
        act, gear = [], []
        for j, tau_max in zip(joint_ids, self._tau_max):
            found = [a for a in range(m.nu) if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                     and m.actuator_trnid[a, 0] == j]
            if len(found) != 1:
                return None, None
            a = found[0]
            scale = m.actuator_gear[a, 0] * m.actuator_gainprm[a, 0]
            plain = (m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
                     and m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
                     and m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
                     and scale > 0.0
                     and not m.actuator_forcelimited[a])
            if plain and m.actuator_ctrllimited[a]:
                lo, hi = m.actuator_ctrlrange[a] * scale
                plain = lo <= -tau_max + 1e-9 and hi >= tau_max - 1e-9
            if not plain:
                # A narrower or shaped actuator would change the torque we were asked for.
                return None, None
            act.append(a)
            gear.append(scale)
        return np.array(act), np.array(gear)

    # -- state -----------------------------------------------------------------------------
    def reset(self, state: RobotState) -> None:
        if not isinstance(state, RobotState):
            raise InvalidInputError(f"MujocoBackend.reset: expected a RobotState, got {type(state).__name__}")
        m, d = self.m, self.d
        self._com_out = self._feet_out = None
        mujoco.mj_resetData(m, d)
        qa, va = self._free_qadr, self._free_vadr
        quat = np.asarray(state.base_quat, dtype=float)
        quat = quat / np.linalg.norm(quat)
        R = quat_to_matrix(quat)
        d.qpos[qa:qa + 3] = state.base_pos
        d.qpos[qa + 3:qa + 7] = quat
        d.qvel[va:va + 3] = state.base_lin_vel
        d.qvel[va + 3:va + 6] = R.T @ np.asarray(state.base_ang_vel, dtype=float)
        d.qpos[self._jq] = state.q
        d.qvel[self._jv] = state.qd
        d.time = float(state.t)
        d.eq_active[self._hold_eq] = 0
        self._held = False
        self._contacts.reset()
        mujoco.mj_forward(m, d)  # ctrl and qfrc_applied are zero after mj_resetData
        self._forget_imu()
        self._fwd_dirty = False
        self._at_step1 = False  # mj_forward skips mj_step1's bad-state check: the first step runs it
        self._record_accelerometer()

    def get_state(self) -> RobotState:
        quat = self._base_quat_view.copy()
        omega = np.empty(3)
        mujoco.mju_rotVecQuat(omega, self._base_omega_local, quat)
        return _new_state(
            t=self.d.time,  # a Python float already
            base_pos=self._base_pos_view.copy(),
            base_quat=quat,
            base_lin_vel=self._base_vel_view.copy(),
            base_ang_vel=omega,
            # A copy of the joints' slice when the MJCF lists them in canonical order (the
            # shipped model), fancy indexing (which copies) otherwise: the same values.
            q=self._q_view.copy() if self._q_view is not None else self._qpos[self._jq],
            qd=self._qd_view.copy() if self._qd_view is not None else self._qvel[self._jv],
        )

    def _forward(self) -> None:
        # A step ends with mj_step1 at its new state (step()), so this is needed only after a
        # push or hold_base, which change the state between steps (and after every step of an
        # RK4 model), and then only for the stages that com(), foot_positions() and the gyro read: kinematics (xpos, site_xmat),
        # CoM positions (subtree_com), CoM velocities (cvel) and the velocity sensors. These are the same
        # functions mj_forward calls on the same inputs, so the values are the same bits
        # (checked: closed-loop logs array-identical); the collision and the constraint
        # solve that mj_forward would add cost more than a physics step and change nothing
        # that is read here (the next step recomputes everything from qpos and qvel).
        if self._fwd_dirty:
            m, d = self.m, self.d
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
            mujoco.mj_sensorVel(m, d)
            self._fwd_dirty = False

    def com(self) -> tuple[np.ndarray, np.ndarray]:
        out = self._com_out
        if out is not None:  # measure() read them at this state: its arrays, handed out once
            self._com_out = None
            return out
        self._forward()
        mujoco.mj_subtreeVel(self.m, self.d)
        return self._subtree_com.copy(), self._subtree_linvel.copy()

    def foot_positions(self) -> np.ndarray:
        out = self._feet_out
        if out is not None:  # as com()
            self._feet_out = None
            return out
        self._forward()
        return self._xpos[self._foot_index]  # fancy indexing copies

    def measure(self, expected_contact: np.ndarray | None = None) -> Measurement:
        """:meth:`Backend.measure`, its values bit for bit, from one read of the engine.

        The state, the encoder readings, the gyro, the CoM (position, velocity) and the feet
        are gathered from MjData in one fancy-indexing copy (:meth:`_bind_gather`) into one new
        array, and each field is a view of its own part of it (no two fields share memory).
        The CoM and the feet go to the next :meth:`com` and :meth:`foot_positions` (the runner
        logs them at this state), which then need no engine call of their own. The world
        angular velocity is ``mju_rotVecQuat`` of the free joint's, as :meth:`get_state` has it.
        """
        gather = self._gather
        if gather is None:
            gather = self._bind_gather()
        if not gather:
            return super().measure(expected_contact)
        if self._fwd_dirty:
            self._forward()
        m, d = self.m, self.d
        mujoco.mj_subtreeVel(m, d)  # what com() reads (mj_step1 leaves it out)
        buf = gather[0][gather[1]]  # one new array: every field below is a view of its part
        quat, v = buf[3:7], buf[7:10]
        omega = buf[10:13]
        mujoco.mju_rotVecQuat(omega, self._base_omega_local, quat)
        t = d.time  # a Python float already
        state = _new_state(t=t, base_pos=buf[0:3], base_quat=quat, base_lin_vel=v, base_ang_vel=omega,
                           q=buf[13:19], qd=buf[19:25])
        feet = buf[43:49]
        feet.shape = (2, 3)  # in place: a view, as reshape() would give, at a third of its cost
        self._com_out, self._feet_out = (buf[37:40], buf[40:43]), feet
        delta, interval = self._imu_delta(t, v.tolist())
        gyro = buf[49:52]
        accel = self._impulse_accel(self._imu_xmat.T.dot(self._accel_world), quat, interval)  # imu_reading()'s
        return _new_measurement(t=t, true_state=state, contact=self._contacts.reading(),
                                imu_delta_velocity=delta, imu_interval=interval, imu_gyro=gyro, imu_accel=accel,
                                joint_pos=buf[25:31], joint_vel=buf[31:37], expected_contact=expected_contact)

    def _bind_gather(self):
        """(a float64 view of the MjData memory that holds the arrays :meth:`measure` reads,
        the indices into it of measure()'s values in its order), or ``()`` when those arrays are
        not float64 arrays at 8-byte multiples of one another (then :meth:`Backend.measure`).

        measure()'s order: base position (3), quaternion (4), linear velocity (3), the free
        joint's angular velocity (3, base frame; overwritten by the world one), q (6), qd (6), q
        and qd again (the encoders), CoM (3), CoM velocity (3), the two feet (6), gyro (3).
        MjData's arrays never move for a given MjData (the views of :meth:`_bind_views` rely on
        it too); the view spans from the first to the end of the last, and only the indexed
        elements, each inside its own array, are ever read.
        """
        import ctypes

        d = self.d
        qa, va, g = self._free_qadr, self._free_vadr, self._gyro_adr
        b = self._base_body
        parts = [(d.qpos, [qa + k for k in range(7)]), (d.qvel, [va + k for k in range(6)]),
                 (d.qpos, self._jq.tolist()), (d.qvel, self._jv.tolist()),
                 (d.qpos, self._jq.tolist()), (d.qvel, self._jv.tolist()),
                 (d.subtree_com, [3 * b + k for k in range(3)]), (d.subtree_linvel, [3 * b + k for k in range(3)]),
                 (d.xpos, [3 * f + k for f in self._foot_bodies for k in range(3)]),
                 (d.sensordata, [g + k for k in range(3)])]
        self._gather = ()
        addresses = []
        for array, _ in parts:
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                return ()
            addresses.append(int(array.__array_interface__["data"][0]))
        start = min(addresses)
        end = max(a + array.nbytes for a, (array, _) in zip(addresses, parts))
        if any((a - start) % 8 for a in addresses) or end - start > 1 << 30:
            return ()
        memory = np.ctypeslib.as_array((ctypes.c_double * ((end - start) // 8)).from_address(start))
        index = np.array([(a - start) // 8 + i for a, (_, rows) in zip(addresses, parts) for i in rows], dtype=np.intp)
        want = np.concatenate([array.ravel()[rows] for array, rows in parts])
        if not np.array_equal(memory[index], want, equal_nan=True):
            return ()
        self._gather = (memory, index)
        return self._gather

    # -- stepping --------------------------------------------------------------------------
    def step(self, tau: np.ndarray, n: int = 1) -> None:
        values = tau.tolist() if type(tau) is np.ndarray and tau.dtype == np.float64 and tau.shape == (6,) else None
        if values is None or not math.isfinite(sum(values)):
            tau = check_shape("tau", tau, (6,), "MujocoBackend.step")  # converts, or says what is wrong
            values = tau.tolist()
        if (type(n) is not int or n < 1) and (int(n) != n or n < 1):
            raise InvalidInputError(f"MujocoBackend.step: n must be a positive integer, got {n!r}")
        m, d = self.m, self.d
        self._com_out = self._feet_out = None  # measure()'s are of the state this step leaves
        if self._ctrl_in_order:  # the actuators are ctrl[0:6] in joint order
            # np.clip then np.divide element by element on the floats (tau is finite): the same
            # IEEE results (clip: the bound when beyond it, else the value), without three ufunc
            # calls (every tick).
            self._ctrl[:] = [(hi if x > hi else (lo if x < lo else x)) / g
                             for x, lo, hi, g in zip(values, self._neg_tau_max_f, self._tau_max_f, self._gear_f)]
        else:
            # np.minimum/np.maximum are np.clip's arithmetic (tau is finite here), without its
            # dispatch layers; into one buffer (the clipped torques are not kept).
            tau = np.minimum(np.maximum(tau, self._neg_tau_max, out=self._tau_buf), self._tau_max,
                             out=self._tau_buf)
            if self._actuator is not None:
                self._ctrl[self._actuator] = tau / self._gear
            else:
                self._qfrc_applied[self._jv] = tau
        steps = int(n)
        if not self._split:  # RK4: mj_step2 would integrate with Euler
            for _ in range(steps):
                mujoco.mj_step(m, d)
                self._read_contacts()
            self._fwd_dirty = True
            self._record_accelerometer()
            if not math.isfinite(sum(self._qpos.tolist()) + sum(self._qvel.tolist())):
                raise SimulationError(f"MujocoBackend: the simulation diverged at t = {d.time:.4f} s "
                                      f"(warnings: {self.warnings()})")
            return
        if not self._at_step1:
            self._step1()  # after a reset, a push or a change of the model
        step1, step2, read_contacts = mujoco.mj_step1, mujoco.mj_step2, self._read_contacts
        for k in range(steps):
            if k:
                t = d.time
                if t == 0.0:
                    self._step1()
                else:  # _step1 inline (every physics step): the time stays unless the data was reset
                    step1(m, d)
                    if d.time != t:
                        self._bad_state(t)
            step2(m, d)
            read_contacts()
        # The accelerometer before mj_step1 recomputes the site axes at the new state
        # (_record_accelerometer inline).
        self._accel_world = self._imu_xmat.dot(self._accel_view)
        # A non-finite state: mj_step1's bad-state check (NaN, infinite or beyond 1e10) resets
        # the data, and _step1 raises. Only a model that disables the reset needs the test here.
        # A finite sum means every value is finite; Python's sum of the floats (a quarter of
        # two ndarray.sum calls) overflows only where numpy's would too, beyond 1e308.
        if self._no_autoreset and not math.isfinite(sum(self._qpos.tolist()) + sum(self._qvel.tolist())):
            self._at_step1, self._fwd_dirty = False, True
            raise SimulationError(f"MujocoBackend: the simulation diverged at t = {d.time:.4f} s "
                                  f"(warnings: {self.warnings()})")
        # The next step's first half, at the state this one reached: com(), foot_positions()
        # and the gyro read its kinematics (the module docstring).
        t = d.time
        if t == 0.0:
            self._step1()
        else:
            step1(m, d)
            if d.time != t:
                self._bad_state(t)
        self._at_step1, self._fwd_dirty = True, False

    def _step1(self) -> None:
        """``mj_step1`` at the current state; :class:`SimulationError` when its bad-state check
        reset the data (mj_resetData) instead of evaluating it."""
        d = self.d
        t = d.time
        if t != 0.0:
            mujoco.mj_step1(self.m, d)
            if d.time == t:  # mj_resetData sets the time to 0
                return
        else:  # a reset would leave a time of 0 as it is: count the bad-state warnings instead
            before = self._bad_state_count()
            mujoco.mj_step1(self.m, d)
            if self._bad_state_count() == before:
                return
        self._bad_state(t)

    def _bad_state(self, t: float) -> None:
        """Raise :class:`SimulationError`: mj_step1's bad-state check reset the data at ``t``."""
        self._at_step1, self._fwd_dirty = False, True
        raise SimulationError(f"MujocoBackend: the simulation diverged at t = {t:.4f} s (MuJoCo's bad-state "
                              f"check reset the data; warnings: {self.warnings()})")

    def _bad_state_count(self) -> int:
        w = self.d.warning
        return int(w[int(mujoco.mjtWarning.mjWARN_BADQPOS)].number + w[int(mujoco.mjtWarning.mjWARN_BADQVEL)].number)

    def _record_accelerometer(self) -> None:
        # The accelerometer as the last mj_step2 (or mj_forward) computed it, in world axes:
        # its site axes are those of the state it was evaluated at, which mj_step2 leaves in
        # site_xmat; the next mj_step1 (or mj_forward) recomputes them at the new state.
        # ndarray.dot: the same BLAS product as @ (the same bits: tests/test_mujoco_backend.py),
        # without the matmul ufunc's dispatch (a third of its cost on a 3x3, every tick).
        self._accel_world = self._imu_xmat.dot(self._accel_view)

    def imu_reading(self) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's gyro (now) and accelerometer (over the last step); see the module docstring."""
        self._forward()
        # site_xmat is current: _forward() just ran.
        return self._gyro_view.copy(), self._imu_xmat.T.dot(self._accel_world)  # @'s bits (as above)

    def _read_contacts(self) -> None:
        ncon = self.d.ncon
        if not ncon:
            self._contacts.record_feet(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            return
        reader = self._contact_reader
        if reader is None:
            reader = self._bind_contact_reader()
        if reader and ncon <= reader[3]:
            unpack, memory, stride = reader[0], reader[1], reader[2]
            rows = unpack(memory[:ncon * stride])
        else:  # more contacts than the reader covers (or a layout it does not know): the wrapper
            con = self.d.contact
            rows = [(*frame, g1, g2, a) for frame, (g1, g2), a
                    in zip(con.frame.tolist(), con.geom.tolist(), con.efc_address.tolist())]
        m, d = self.m, self.d
        role, is_floor = self._geom_role, self._is_floor
        forces = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # left x, y, z, right x, y, z
        efc = None
        # Per contact, plain floats: element-wise access and 3-vector numpy arithmetic cost more
        # than the physics step itself. Frame rows: normal (from geom1 to geom2), tangent 1,
        # tangent 2; the force acts on geom2 along the normal.
        for i, (n0, n1, n2, u0, u1, u2, v0, v1, v2, g1, g2, a) in enumerate(rows):
            if a < 0:
                continue
            floor1 = is_floor[g1]
            if floor1 == is_floor[g2]:
                continue  # self-collision, or not the floor
            foot = role[g2 if floor1 else g1]
            if foot < 0:
                continue
            if self._condim3:
                if efc is None:
                    efc = d.efc_force.tolist()
                fn, f1, f2 = efc[a], efc[a + 1], efc[a + 2]
            else:
                buf = self._contact_buf
                mujoco.mj_contactForce(m, d, i, buf)
                fn, f1, f2 = buf[0], buf[1], buf[2]
            if foot == 2:
                if fn > 0.0:
                    self._contacts.other_ground_contact = True
                continue
            o = 3 * foot
            # The sum, then its sign (exact): the floor's force on the foot.
            if floor1:
                forces[o] += fn * n0 + f1 * u0 + f2 * v0
                forces[o + 1] += fn * n1 + f1 * u1 + f2 * v1
                forces[o + 2] += fn * n2 + f1 * u2 + f2 * v2
            else:
                forces[o] -= fn * n0 + f1 * u0 + f2 * v0
                forces[o + 1] -= fn * n1 + f1 * u1 + f2 * v1
                forces[o + 2] -= fn * n2 + f1 * u2 + f2 * v2
        self._contacts.record_feet(*forces)

    def _bind_contact_reader(self):
        """(``iter_unpack`` of a contact's frame, geoms and efc address, a memoryview of the first
        contacts' memory, the contact size in bytes, how many contacts it covers), or ``()`` when
        the layout of ``mjContact`` is not the one this reads (then the wrapper is read).

        Every access to ``d.contact`` or one of its fields builds a new wrapper (a few µs a
        physics step, more than the rest of the reading). MuJoCo keeps the contacts at the
        start of ``d.arena``, which never moves for a given MjData (``mj_clearEfc`` sets
        ``d->contact = d->arena`` before each collision pass), so one struct unpacking of that
        memory, bound once, reads what the wrapper of any later step would
        (tests/test_fast_paths_sim.py checks it against the wrapper step by step).
        """
        import ctypes
        import struct

        con = self.d.contact
        frame, geom, address = con.frame, con.geom, con.efc_address
        stride = int(geom.strides[0])

        def at(x) -> int:
            return int(x.__array_interface__["data"][0])

        start = at(con.dist)  # mjContact's first field
        off = {"frame": at(frame) - start, "geom": at(geom) - start, "address": at(address) - start}
        size = min(_CONTACT_READ_SIZE, int(self.d.narena) // stride)
        self._contact_reader = ()
        if not (frame.dtype == np.float64 and geom.dtype == address.dtype == np.int32 and frame.strides[1] == 8
                and geom.strides[1] == 4 and int(frame.strides[0]) == int(address.strides[0]) == stride
                and 0 <= off["frame"] and off["frame"] + 72 <= off["geom"] and off["geom"] + 8 <= off["address"]
                and off["address"] + 4 <= stride and size > 0):
            return ()
        layout = struct.Struct(f"={off['frame']}x9d{off['geom'] - off['frame'] - 72}x2i"
                               f"{off['address'] - off['geom'] - 8}xi{stride - off['address'] - 4}x")
        memory = memoryview((ctypes.c_char * (size * stride)).from_address(start)).cast("B")
        # What it reads now must be what the wrapper holds, or the layout is not the one assumed.
        n = min(size, len(address))
        wrapper = [(*f, g1, g2, a) for f, (g1, g2), a in zip(frame[:n].tolist(), geom[:n].tolist(),
                                                               address[:n].tolist())]
        if list(layout.iter_unpack(memory[:n * stride])) != wrapper:
            return ()
        self._contact_reader = (layout.iter_unpack, memory, stride, size)
        return self._contact_reader

    def contacts(self) -> ContactReading:
        return self._contacts.reading()

    # -- world -----------------------------------------------------------------------------
    def set_ground_friction(self, mu: float) -> None:
        """Set the sliding friction of the floor and the feet to ``mu``.

        MuJoCo combines two geoms' friction by their priority (the feet have priority in
        the model) or by the maximum, so setting both makes ``mu`` the effective value.
        """
        mu = float(mu)
        if not (np.isfinite(mu) and mu >= 0.0):
            raise InvalidInputError(f"MujocoBackend.set_ground_friction: mu must be >= 0, got {mu!r}")
        for g in list(self._floor_geoms) + self._foot_geoms:
            patch = self._terrain_geoms.get(g)
            self.m.geom_friction[g, 0] = mu if patch is None else patch
        #: The foot-ground friction coefficient in effect.
        self.ground_friction = mu
        self._at_step1 = False  # the collision of mj_step1 copies the friction into the contacts

    def ground_at(self, x: float, y: float) -> tuple[float, float]:
        """The ground as MuJoCo sees it at world (x, y): the height a vertical ray from 10 m
        up first meets a floor geom at, m, and the friction coefficient of a foot's contact
        there (the geom of higher priority's)."""
        return ground_ray(self.m, self.d, x, y, self._floor_geoms, self._foot_geoms[0])

    def hold_base(self, fixed: bool) -> None:
        """Weld the base to the world at its current pose (``True``) or release it.

        The weld is a stiff MuJoCo equality constraint (see the module docstring). The base
        velocity is zeroed when the weld engages so the constraint does not have to absorb it.
        """
        m, d = self.m, self.d
        if fixed:
            qa, va = self._free_qadr, self._free_vadr
            data = m.eq_data[self._hold_eq]
            data[:] = 0.0
            data[3:6] = d.qpos[qa:qa + 3]
            data[6:10] = d.qpos[qa + 3:qa + 7]
            data[10] = 1.0  # torquescale
            d.qvel[va:va + 6] = 0.0
            d.eq_active[self._hold_eq] = 1
        else:
            d.eq_active[self._hold_eq] = 0
        self._held = bool(fixed)
        self.state_changed()

    def state_changed(self) -> None:
        """Say that ``d``'s state or ``m`` changed outside :meth:`step` (a push, a held base, or
        code writing them directly): the next step redoes ``mj_step1`` first, the lazy kinematics
        run before the next read, and :meth:`measure`'s CoM and feet are not handed out."""
        self._com_out = self._feet_out = None
        self._fwd_dirty = True
        self._at_step1 = False

    def apply_base_impulse(self, impulse: np.ndarray) -> None:
        J = check_shape("impulse", impulse, (3,), "MujocoBackend.apply_base_impulse")
        va = self._free_vadr
        self.d.qvel[va:va + 3] += J / self.total_mass
        self._feel_impulse(J)
        self.state_changed()

    # -- diagnostics -----------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.d.time)

    @property
    def version(self) -> str:
        return f"mujoco {mujoco.__version__}"

    def warnings(self) -> list[str]:
        """MuJoCo's warning counters (``d.warning``) that are non-zero since the last reset."""
        out = []
        for name, w in mujoco.mjtWarning.__members__.items():
            if name == "mjNWARNING":
                continue
            stat = self.d.warning[int(w)]
            if stat.number > 0:
                out.append(f"{name}: {stat.number} time(s), last info {stat.lastinfo}")
        return out

    def raw_step_time(self, steps: int = 1000, repeats: int = 5) -> float:
        """``steps`` raw ``mj_step`` calls from the model's ``home`` keyframe (standing, zero
        controls) on a scratch MjData, s: the best of ``repeats``."""
        import time

        d = mujoco.MjData(self.m)
        key = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_KEY, "home")
        best = float("inf")
        for _ in range(repeats):
            if key >= 0:
                mujoco.mj_resetDataKeyframe(self.m, d, key)
            else:
                mujoco.mj_resetData(self.m, d)
            t0 = time.perf_counter()
            for _ in range(steps):
                mujoco.mj_step(self.m, d)
            best = min(best, time.perf_counter() - t0)
        return best

    def __getstate__(self) -> dict:
        # The contact reader is a view of this MjData's memory (no pickle): a copy binds its own.
        state = self.__dict__.copy()
        state["_contact_reader"] = None
        state["_gather"] = None  # likewise (measure() binds its own)
        return state

    def __setstate__(self, state: dict) -> None:
        # The views of _bind_views arrive as copies of the original's arrays: a copy takes its own
        # MjData's (else get_state() and the step would read and write arrays MuJoCo never sees).
        self.__dict__.update(state)
        if self.d is not None:
            self._bind_views()

    def close(self) -> None:
        self._contact_reader = None  # a view of d's arena: gone with it
        self._gather = None  # a view of d's memory, likewise
        self.d = None
        self.m = None


def add_terrain(spec, terrain: TerrainSpec, owner: str = "MujocoBackend") -> None:
    """Add the boxes of ``terrain`` to an ``MjSpec``'s world body and lower its floor plane to
    :func:`~flatslip.core.terrain.floor_height` (the module docstring)."""
    planes = [g for g in spec.worldbody.geoms if g.type == mujoco.mjtGeom.mjGEOM_PLANE]
    if not planes:
        raise FlatslipError(f"{owner}: MJCF has no floor (a plane geom on the world body) to build the terrain on")
    floor = planes[0]
    z = floor_height(terrain)
    for plane in planes:
        plane.pos = [plane.pos[0], plane.pos[1], z]
    for k, box in enumerate(terrain_boxes(terrain)):
        geom = spec.worldbody.add_geom()
        geom.name = f"{TERRAIN_GEOM_PREFIX}{k}"
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = box.half_size
        geom.pos = box.center
        geom.quat = box.quat
        geom.condim, geom.solref, geom.solimp = floor.condim, floor.solref, floor.solimp
        geom.contype, geom.conaffinity = floor.contype, floor.conaffinity
        geom.priority = TERRAIN_PRIORITY
        geom.friction = [floor.friction[0] if box.mu is None else box.mu, floor.friction[1], floor.friction[2]]
        geom.rgba = [0.55, 0.5, 0.45, 1.0] if box.mu is None else [0.35, 0.45, 0.7, 1.0]


def ground_ray(m, d, x: float, y: float, floor_geoms, foot_geom: int) -> tuple[float, float]:
    """(height in m, contact friction) where a vertical ray down through world (x, y) meets the
    floor (the plane or a terrain box: geom group 0, which no robot geom is in); the friction is
    that of the geom of higher priority between it and ``foot_geom`` (MuJoCo's rule; the
    maximum on a tie)."""
    geomid = np.array([-1], dtype=np.int32)
    top = 10.0
    groups = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
    mujoco.mj_forward(m, d)
    dist = mujoco.mj_ray(m, d, np.array([x, y, top], float), np.array([0.0, 0.0, -1.0]), groups, 1, -1, geomid)
    g = int(geomid[0])
    if g < 0 or g not in floor_geoms:
        raise FlatslipError(f"MujocoBackend.ground_at: no floor geom under ({x}, {y}) (hit geom {g})")
    pg, pf = m.geom_priority[g], m.geom_priority[foot_geom]
    mu = m.geom_friction[g, 0] if pg > pf else (m.geom_friction[foot_geom, 0] if pf > pg
                                                 else max(m.geom_friction[g, 0], m.geom_friction[foot_geom, 0]))
    return float(top - dist), float(mu)


def drop_probe(terrain: TerrainSpec | None, x: float, y: float, radius: float = 0.02, height: float = 0.3,
               duration: float = 1.0, dt: float = 1e-3) -> float:
    """Where a sphere dropped on ``terrain`` comes to rest: the z of its lowest point, m.

    A 1 kg sphere of ``radius`` m starts at rest ``height`` m above the ground at world (x, y),
    in a scene of the terrain alone (built by :func:`add_terrain`, the floor's contact
    parameters of the shipped model) and falls for ``duration`` s of ``dt`` steps.
    """
    from flatslip.models import load_robot

    robot = load_robot()
    model_spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
    floor = next(g for g in model_spec.worldbody.geoms if g.type == mujoco.mjtGeom.mjGEOM_PLANE)
    spec = mujoco.MjSpec()
    plane = spec.worldbody.add_geom()
    plane.type, plane.size = mujoco.mjtGeom.mjGEOM_PLANE, [0.0, 0.0, 0.05]
    plane.condim, plane.solref, plane.solimp = floor.condim, floor.solref, floor.solimp
    plane.friction = floor.friction
    if terrain is not None and not terrain.is_flat:
        add_terrain(spec, terrain, "drop_probe")
    from flatslip.core.terrain import TerrainHeightMap

    z0 = float(TerrainHeightMap(terrain).height(x, y)) if terrain is not None else 0.0
    body = spec.worldbody.add_body()
    body.pos = [x, y, z0 + height + radius]
    body.add_freejoint()
    ball = body.add_geom()
    ball.type, ball.size, ball.mass = mujoco.mjtGeom.mjGEOM_SPHERE, [radius, 0.0, 0.0], 1.0
    ball.condim, ball.solref, ball.solimp, ball.priority = floor.condim, floor.solref, floor.solimp, 1
    m = spec.compile()
    m.opt.timestep = dt
    m.opt.gravity[:] = (0.0, 0.0, -GRAVITY)
    m.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    d = mujoco.MjData(m)
    for _ in range(int(round(duration / dt))):
        mujoco.mj_step(m, d)
    return float(d.qpos[2] - radius)


@hookimpl
def flatslip_register_components(register):
    register("backend", "mujoco", MujocoBackend)
