"""Rigid-body terms of the robot from pinocchio, for controllers and for the closed loop.

:class:`RobotDynamics` loads the model's URDF with a free-flyer root and, from a flatslip
:class:`~flatslip.core.types.RobotState`, computes everything a whole-body controller needs:
mass matrix, nonlinear effects, CoM with its Jacobian and drift, and per foot the sphere centre
and the ground contact point with their Jacobians and drifts. It never reads a simulator: the
controller must be the same code whichever backend runs the robot, as it would be on hardware.

Conventions:

* Generalised velocity v (12,) and acceleration a (12,) are pinocchio's: base twist in the
  base (local) frame as (linear, angular), then the six joints in canonical order
  (:data:`flatslip.core.robot.JOINT_NAMES`). Use
  :func:`flatslip.core.conventions.pinocchio_acc_to_world` to turn ``a`` into flatslip's
  world-frame base accelerations.
* Every point Jacobian J (3, 12) maps v to the point's velocity in the world frame; its
  drift is the point's acceleration at a = 0 ("J̇v"), so the point's world acceleration is
  ``J @ a + drift``.
* Dynamics: ``M a + nle = Sᵀ τ + Σ_i J_contact_iᵀ F_i`` with F_i the world-frame ground
  force on foot i, M symmetric. pinocchio's C++ ``crba`` fills only the upper triangle; the
  Python binding of pinocchio 3.8 already returns (and stores) the symmetric matrix, but the
  copy is symmetrised here anyway so other versions cannot break it.

The foot sphere (radius r) touches flat ground at its lowest point p = c − r ẑ, where c is
the sphere centre. The foot rolls: the material point at the contact changes as the shank
turns, while the offset d = −r ẑ stays fixed *in the world*. Hence

* contact Jacobian: J_p = J_c − [d]× J_ω (velocity of the foot's material point at p; the
  same matrix maps the contact force to generalised forces, as the force acts at p);
* no-slip while rolling means v_p = 0 at every instant; differentiating with d world-fixed
  gives a_c + α × d = 0, so the contact drift is drift_c − [d]× drift_ω, without the
  ω × (ω × d) term the material point itself would have;
* the *swing* task tracks the lowest point c − r ẑ as well, whose velocity is the centre's
  (d is constant in the world), so foot references are in the same frame as footholds
  (the contact point, z = ground height).
"""

from __future__ import annotations

import math

import numpy as np

from flatslip.core.errors import InvalidInputError
from flatslip.core.numerics.jit import compiled, dot, timed_import
from flatslip.core.numerics.so3 import skew  # noqa: F401 - re-exported
from flatslip.core.robot import RobotModel
from flatslip.core.types import RobotState

#: Length of the fixed part of a row of :attr:`RobotDynamics.feet` before its Jacobians.
FOOT_ROW_BASE = 18


def buffer_slots(nv: int) -> dict[str, slice]:
    """Layout of :attr:`RobotDynamics.buf` for a free-flyer model with nv velocities (nq = nv + 1):
    [q_pin (nq) | v_pin (nv) | omega (3) | R (9, row-major) | com3 (9, row-major) | feet (2 rows
    of 18 + 9 nv, :func:`foot_slots`)]. The compiled kernels compute the same offsets from nv."""
    nq = nv + 1
    o = np.cumsum([0, nq, nv, 3, 9, 9, 2 * (FOOT_ROW_BASE + 9 * nv)])
    names = ("q_pin", "v_pin", "omega", "R", "com3", "feet")
    return {name: slice(int(o[k]), int(o[k + 1])) for k, name in enumerate(names)}


def foot_slots(nv: int) -> dict[str, slice]:
    """Layout of one row (one foot) of :attr:`RobotDynamics.feet`, length 18 + 9 nv: the
    entries of each term (matrices row-major: J_foot_6 (6, nv), J_contact (3, nv))."""
    b = FOOT_ROW_BASE
    return {"centre": slice(0, 3), "centre_vel": slice(3, 6), "contact_point": slice(6, 9),
            "contact_drift": slice(9, 12), "drift": slice(12, 15), "ang_drift": slice(15, 18),
            "J6": slice(b, b + 6 * nv), "J_contact": slice(b + 6 * nv, b + 9 * nv)}


with timed_import(__name__):

    @compiled("void(float64[:], float64[:], float64[:], float64[:], float64[:], float64[:, :], float64[:, :], "
              "float64[:], float64[:], float64[:], float64[:])")
    def _collect(com, vcom, acom, centre0, centre1, J6_0, J6_1, acc6_0, acc6_1, dS, buf):  # pragma: no cover - compiled
        """The foot and CoM terms of one :meth:`RobotDynamics.update`, from what pinocchio left
        (its returned arrays and views of its data), into the packed buffer ``buf`` (layout:
        :func:`buffer_slots`; it holds v, read here): com3 (3, 3) = (com, com_vel, com_drift) and
        feet (2, 18 + 9 nv) (layout: :func:`foot_slots`). ``dS`` (12,) = [d (3) | S = [d]x (9,
        row-major)], d the contact point's offset from the sphere centre.

        Copies, except the foot-centre velocities J_foot v (a sum in index order: numpy's BLAS
        sums in its own order, so these may differ from ``J_foot @ v`` in the last bit) and the
        rolling contact: d is vertical, so each row of S = [d]× has at most one non-zero entry and
        each product S J_ω is one rounded product per element, what numpy's matmul (BLAS, with or
        without FMA) gives for it, up to the sign of a zero. Zero entries are skipped, not multiplied.
        """
        nv = J6_0.shape[1]
        ov = nv + 1
        oc = ov + nv + 12
        of = oc + 9
        rl = 18 + 9 * nv
        for a in range(3):
            buf[oc + a] = com[a]
            buf[oc + 3 + a] = vcom[a]
            buf[oc + 6 + a] = acom[a]
        for i in range(2):
            J6 = J6_0 if i == 0 else J6_1
            acc6 = acc6_0 if i == 0 else acc6_1
            o = of + i * rl
            for a in range(3):
                buf[o + a] = centre0[a] if i == 0 else centre1[a]
            for r in range(6):
                buf[o + 12 + r] = acc6[r]
                for j in range(nv):
                    buf[o + 18 + r * nv + j] = J6[r, j]
            base_jc = o + 18 + 6 * nv
            for a in range(3):
                acc = 0.0
                for j in range(nv):
                    acc += J6[a, j] * buf[ov + j]
                buf[o + 3 + a] = acc
                buf[o + 6 + a] = buf[o + a] + dS[a]
                # J_c - S J_w and drift_c - S drift_w, S = [d]x (module docstring).
                for j in range(nv):
                    acc = 0.0
                    for k in range(3):
                        if dS[3 + 3 * a + k] != 0.0:
                            acc += dS[3 + 3 * a + k] * J6[3 + k, j]
                    buf[base_jc + a * nv + j] = J6[a, j] - acc
                acc = 0.0
                for k in range(3):
                    if dS[3 + 3 * a + k] != 0.0:
                        acc += acc6[3 + k] * dS[3 + 3 * a + k]
                buf[o + 9 + a] = acc6[a] - acc

    @compiled("int64(float64[:], float64[:], float64[:], float64[:], float64[:], float64[:], int64[:], "
              "float64[:], float64[:], boolean)")
    def _to_pinocchio(quat, pos, lin, ang, qj, qdj, index, buf, key, check):  # pragma: no cover - compiled
        """:meth:`RobotDynamics.to_pinocchio`'s float arithmetic, compiled (the same operations in
        the same order; no fastmath, so no FMA), into ``buf`` (:func:`buffer_slots`: q, v, the
        world angular velocity copied, R). ``index`` = [q_index | v_index] (canonical joint k ->
        pinocchio's q and v entries).

        ``key`` (14 + 2 nj,) = [valid | the inputs of the last conversion]: with ``check`` and
        ``key[0] == 1`` (:meth:`RobotDynamics.update` sets it once its terms are complete), inputs
        equal to those bit for bit (a NaN never equal, -0.0 not +0.0) return 2 and write nothing:
        the terms in place are this state's. Otherwise the conversion is written, the inputs
        stored in ``key`` with ``key[0] = 0``, and 1 returned. 0, with nothing written, when a
        shape is not the documented one (the Python path then says what is wrong)."""
        nj = index.shape[0] // 2
        if (quat.shape[0] != 4 or pos.shape[0] != 3 or lin.shape[0] != 3 or ang.shape[0] != 3
                or qj.shape[0] != nj or qdj.shape[0] != nj or key.shape[0] != 14 + 2 * nj):
            return 0
        if check and key[0] == 1.0:
            same = True
            for k in range(13 + 2 * nj):
                if k < 4:
                    x = quat[k]
                elif k < 7:
                    x = pos[k - 4]
                elif k < 10:
                    x = lin[k - 7]
                elif k < 13:
                    x = ang[k - 10]
                elif k < 13 + nj:
                    x = qj[k - 13]
                else:
                    x = qdj[k - 13 - nj]
                y = key[1 + k]
                if not (x == y and (x != 0.0 or math.copysign(1.0, x) == math.copysign(1.0, y))):
                    same = False
                    break
            if same:
                return 2
        key[0] = 0.0
        for k in range(4):
            key[1 + k] = quat[k]
        for k in range(3):
            key[5 + k] = pos[k]
            key[8 + k] = lin[k]
            key[11 + k] = ang[k]
        for k in range(nj):
            key[14 + k] = qj[k]
            key[14 + nj + k] = qdj[k]
        nv = nj + 6
        ov = nv + 1
        ow = ov + nv
        oR = ow + 3
        w, x, y, z = quat[0], quat[1], quat[2], quat[3]
        n = math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / n, y / n, z / n, w / n
        buf[0], buf[1], buf[2], buf[3], buf[4], buf[5], buf[6] = pos[0], pos[1], pos[2], x, y, z, w
        tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
        twx, twy, twz = tx * w, ty * w, tz * w
        txx, txy, txz = tx * x, ty * x, tz * x
        tyy, tyz, tzz = ty * y, tz * y, tz * z
        r00, r01, r02 = 1.0 - (tyy + tzz), txy - twz, txz + twy
        r10, r11, r12 = txy + twz, 1.0 - (txx + tzz), tyz - twx
        r20, r21, r22 = txz - twy, tyz + twx, 1.0 - (txx + tyy)
        buf[oR], buf[oR + 1], buf[oR + 2] = r00, r01, r02
        buf[oR + 3], buf[oR + 4], buf[oR + 5] = r10, r11, r12
        buf[oR + 6], buf[oR + 7], buf[oR + 8] = r20, r21, r22
        a, b, c = lin[0], lin[1], lin[2]
        d, e, f = ang[0], ang[1], ang[2]
        buf[ov], buf[ov + 1], buf[ov + 2] = a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21, a * r02 + b * r12 + c * r22
        buf[ov + 3] = d * r00 + e * r10 + f * r20
        buf[ov + 4] = d * r01 + e * r11 + f * r21
        buf[ov + 5] = d * r02 + e * r12 + f * r22
        buf[ow], buf[ow + 1], buf[ow + 2] = d, e, f
        for k in range(nj):
            buf[index[k]] = qj[k]
            buf[ov + index[nj + k]] = qdj[k]
        return 1


    @compiled("boolean(float64[::1], float64[::1], float64[::1])")
    def _centroidal_into(buf, quat, out):  # pragma: no cover - compiled
        """The centroidal numbers of the last :meth:`RobotDynamics.update` into ``out`` (15,) =
        [CoM (3) | CoM velocity (3) | Z-Y-X Euler angles of ``quat`` (w, x, y, z) (3) | contact
        points (2, 3), row-major]: copies of ``buf`` (:func:`buffer_slots`) and
        :func:`flatslip.core.conventions.euler_zyx_from_quat`'s arithmetic in its order, bit for
        bit (tests/test_fast_paths_wbc.py): the norm is the same BLAS dot (:func:`~flatslip.core.
        numerics.jit.dot`), atan2 and asin libm's, the clip Python's max and min (a NaN passes).
        False, with nothing written, when ``quat`` is not (4,) or ``out`` not (15,)."""
        if quat.shape[0] != 4 or out.shape[0] != 15:
            return False
        nv = (buf.shape[0] - 2 * 18 - 22) // 20  # buffer_slots: 2 nv + 22 + 2 (18 + 9 nv) entries
        ocm = 2 * nv + 13
        of = ocm + 9
        rl = 18 + 9 * nv
        for a in range(6):
            out[a] = buf[ocm + a]
        for i in range(2):
            for a in range(3):
                out[9 + 3 * i + a] = buf[of + i * rl + 6 + a]
        n = math.sqrt(dot(quat, quat))
        w, x, y, z = quat[0] / n, quat[1] / n, quat[2] / n, quat[3] / n
        out[6] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        out[8] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        s = 2.0 * (w * y - z * x)
        if -1.0 > s:  # max(s, -1.0), then min(., 1.0), with Python's rule (the first unless the second wins)
            s = -1.0
        if 1.0 < s:
            s = 1.0
        out[7] = math.asin(s)
        return True


def centroidal_numbers(dyn: RobotDynamics, base_quat) -> np.ndarray:
    """The controller's centroidal numbers at ``dyn``'s last :meth:`~RobotDynamics.update`: (15,)
    = [CoM (3), m | CoM velocity (3), m/s | Z-Y-X Euler angles (roll, pitch, yaw) of
    ``base_quat`` (w, x, y, z), rad (3) | foot contact points (2, 3), m], world frame, one fresh
    array. The same numbers as :meth:`RobotDynamics.com_and_feet` and
    :func:`~flatslip.core.conventions.euler_zyx_from_quat` (a test checks it)."""
    out = np.empty(15)
    try:
        if _centroidal_into(dyn.buf, base_quat, out):
            return out
    except TypeError:
        pass  # not a contiguous float64 quaternion: numpy's path below
    from flatslip.core.conventions import euler_zyx_from_quat

    out[0:3], out[3:6] = dyn.com, dyn.com_vel
    out[6:9] = euler_zyx_from_quat(base_quat)
    out[9:15] = dyn.contact_point.ravel()
    return out


def shared_dynamics(component, robot: RobotModel) -> RobotDynamics | None:
    """The :class:`RobotDynamics` that ``component`` (e.g. a whole-body controller) updates on
    the state it is given, when it offers one for ``robot``, else None.

    A component offers it as its attribute ``shared_dynamics``: then it changes that object's
    data only through :meth:`RobotDynamics.update`, which is keyed on the state's numbers, so a
    caller that updates it first on the same state (the running controller, for its centroidal
    state) saves the component its own pass, and any other state still gets its own terms."""
    dyn = getattr(component, "shared_dynamics", None)
    if not isinstance(dyn, RobotDynamics):
        return None
    mine, theirs = dyn.robot, robot
    if mine is theirs or (str(mine.urdf_path) == str(theirs.urdf_path)
                          and tuple(mine.joint_names) == tuple(theirs.joint_names)
                          and tuple(mine.foot_links) == tuple(theirs.foot_links)
                          and float(mine.foot_radius) == float(theirs.foot_radius)):
        return dyn
    return None


def as_slice(index: np.ndarray) -> slice | np.ndarray:
    """``index`` (1-D int array) as an equivalent slice when it is a contiguous increasing
    run, else unchanged: selecting with a slice makes a view and costs a fraction of fancy
    indexing, with the same values."""
    index = np.asarray(index)
    if index.ndim == 1 and index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + int(index.size))
    return index


def _floats(a) -> list[float]:
    """The entries of a 1-D array-like as Python floats (no copy through numpy for an ndarray)."""
    return a.tolist() if type(a) is np.ndarray else np.asarray(a, dtype=float).tolist()


class RobotDynamics:
    """pinocchio model of a :class:`~flatslip.core.robot.RobotModel` and its terms at one state.

    Call :meth:`update` with a state, then read the attributes (all preallocated, overwritten
    by the next :meth:`update`; copy them to keep them).

    Attributes:
        model, data: pinocchio model (free-flyer root) and its data.
        M: Mass matrix, symmetric, (12, 12).
        nle: Nonlinear effects C(q, v) v + g(q) (gravity included), (12,).
        com: Whole-body CoM in the world frame, m, (3,).
        com_vel: CoM velocity in the world frame, m/s, (3,).
        J_com: CoM Jacobian (3, 12). com_drift: CoM acceleration at a = 0, m/s², (3,).
        R: Base rotation world <- base, (3, 3).
        foot_centre: Foot-sphere centres in the world, m, (2, 3).
        foot_centre_vel: Their world velocities, m/s, (2, 3).
        J_foot: Foot-centre linear Jacobians (2, 3, 12). foot_drift: their drifts (2, 3).
        J_foot_ang: Foot angular-velocity (world) Jacobians (2, 3, 12).
        contact_point: Lowest points of the foot spheres, m, (2, 3).
        J_contact: Rolling-contact Jacobians (2, 3, 12). contact_drift: their drifts (2, 3).
        com3: (3, 3) rows com, com_vel, com_drift (those three are its views).
        feet: (2, 18 + 9·12) the per-foot terms packed, one row per foot (the foot attributes
            are views of it; layout :func:`foot_slots`), for compiled consumers.
        q_pin, v_pin: The last state in pinocchio's conventions, (13,), (12,) (:meth:`to_pinocchio`).
        omega: That state's world-frame base angular velocity, rad/s, (3,) (a copy).
        buf: One array of which q_pin, v_pin, omega, R, com3 and feet are views (layout
            :func:`buffer_slots`): one argument for a compiled consumer.

    M, nle and J_com are views of pinocchio's data (no copy per tick); the methods below
    (:meth:`com_state` and co.) do not touch them.
    """

    def __init__(self, robot: RobotModel):
        import pinocchio as pin

        self._pin = pin
        self.robot = robot
        self.model = pin.buildModelFromUrdf(str(robot.urdf_path), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        self.nv = self.model.nv
        if self.nv != 6 + len(robot.joint_names):
            raise InvalidInputError(
                f"RobotDynamics: {robot.urdf_path} has {self.nv - 6} actuated DoF, expected "
                f"{len(robot.joint_names)} ({', '.join(robot.joint_names)})"
            )
        names = list(self.model.names)
        missing = [j for j in robot.joint_names if j not in names]
        if missing:
            raise InvalidInputError(
                f"RobotDynamics: joints {missing} not in {robot.urdf_path}; its joints: {names[2:]}"
            )
        # Canonical joint k lives at pinocchio velocity index v_index[k].
        self.v_index = np.array([self.model.joints[self.model.getJointId(j)].idx_v for j in robot.joint_names])
        self.q_index = np.array([self.model.joints[self.model.getJointId(j)].idx_q for j in robot.joint_names])
        self._identity_order = bool(np.array_equal(self.v_index, np.arange(6, self.nv)))
        # Slices instead of index arrays where the joints are contiguous (views, not copies).
        self.q_select = as_slice(self.q_index)
        self.v_select = as_slice(self.v_index)
        frame_names = [f.name for f in self.model.frames]
        for link in robot.foot_links:
            if not self.model.existFrame(link):
                raise InvalidInputError(f"RobotDynamics: foot link {link!r} not in {robot.urdf_path}; frames: {frame_names}")
        self.foot_frames = [self.model.getFrameId(link) for link in robot.foot_links]
        self.foot_radius = float(robot.foot_radius)
        self._d = np.array([0.0, 0.0, -self.foot_radius])
        self._skew_d = skew(self._d)
        self._a0 = np.zeros(self.nv)
        self._lower = np.tril_indices(self.nv, -1)
        # Whether this pinocchio's Python crba already returns the full symmetric matrix
        # (checked once at a random configuration, where the lower triangle is non-zero).
        q_rand = pin.randomConfiguration(self.model, -np.ones(self.model.nq), np.ones(self.model.nq))
        M_rand = pin.crba(self.model, self.data, q_rand)
        self._crba_symmetric = bool(np.abs(np.tril(M_rand, -1)).max() > 0 and np.array_equal(M_rand, M_rand.T))
        if self.model.nq != self.nv + 1:  # pragma: no cover - a free-flyer root and revolute joints
            raise InvalidInputError(f"RobotDynamics: {robot.urdf_path} has nq={self.model.nq}, nv={self.nv}; "
                                    f"expected nq = nv + 1 (a free-flyer root and one-DoF joints)")
        # The state and the terms in one buffer (layout: buffer_slots), so that one argument hands
        # them to a compiled kernel (each array argument of a numba call costs ~0.2 µs).
        slots = buffer_slots(self.nv)
        #: q_pin | v_pin | omega (world angular velocity, the state's copy) | R | com3 | feet.
        self.buf = np.zeros(slots["feet"].stop)
        self.q_pin = self.buf[slots["q_pin"]]
        self.v_pin = self.buf[slots["v_pin"]]
        self.omega = self.buf[slots["omega"]]
        self._index64 = np.concatenate([self.q_index, self.v_index]).astype(np.int64)
        # [valid | the inputs of the last conversion] (_to_pinocchio): update()'s key.
        self._key = np.zeros(14 + 2 * len(robot.joint_names))
        self._dS = np.concatenate([self._d, self._skew_d.ravel()])

        # M, nle and J_com are pinocchio's own buffers (views of its data, written in place by
        # crba, nonLinearEffects and jacobianCenterOfMass, which only update() calls): read
        # without a copy. The other terms are packed in two buffers, so that one compiled call
        # (_collect) fills them and one argument hands them to a compiled controller.
        d = self.data
        self.M = d.M
        self.nle = d.nle
        self.J_com = d.Jcom
        self._views_ok = self._pinocchio_views_ok()
        # update()'s pinocchio functions, looked up once (a module attribute each per call otherwise)
        self._pin_calls = (pin.crba, pin.nonLinearEffects, pin.centerOfMass, pin.jacobianCenterOfMass,
                           pin.getFrameJacobian, pin.getFrameClassicalAcceleration)
        self._lwa = pin.LOCAL_WORLD_ALIGNED
        self._frames_placed_by_jacobian = self._frame_jacobian_places_frames()
        self._com_views = (d.vcom[0], d.acom[0])
        self._centre_views = tuple(d.oMf[f].translation for f in self.foot_frames)
        # com_and_feet()'s inputs: data.com[0], data.vcom[0] (centerOfMass writes them in place) and
        # the feet's placements (updateFramePlacements writes them in place), as views made once.
        self._caf_views = (d.com[0], d.vcom[0], *self._centre_views)
        self._caf_calls = (pin.centerOfMass, pin.updateFramePlacements)
        self.com3 = self.buf[slots["com3"]].reshape(3, 3)  # rows: com, com_vel, com_drift
        self.com, self.com_vel, self.com_drift = self.com3
        self.R = self.buf[slots["R"]].reshape(3, 3)
        self.R[:] = np.eye(3)
        nv = self.nv
        self.feet = self.buf[slots["feet"]].reshape(2, FOOT_ROW_BASE + 9 * nv)  # one row per foot: foot_slots()
        f = self.feet
        self.foot_centre = f[:, 0:3]
        self.foot_centre_vel = f[:, 3:6]
        self.contact_point = f[:, 6:9]
        self.contact_drift = f[:, 9:12]
        self._acc6 = f[:, 12:18]
        self.foot_drift = self._acc6[:, :3]
        self.foot_ang_drift = self._acc6[:, 3:]
        self._J6 = f[:, FOOT_ROW_BASE : FOOT_ROW_BASE + 6 * nv].reshape(2, 6, nv)
        self.J_foot = self._J6[:, :3]
        self.J_foot_ang = self._J6[:, 3:]
        self.J_contact = f[:, FOOT_ROW_BASE + 6 * nv :].reshape(2, 3, nv)
        if not all(np.shares_memory(a, self.buf) for a in (self._J6, self.J_contact, self.com3, self.R, self.q_pin)):
            raise RuntimeError("RobotDynamics: the packed buffer's views are copies")  # pragma: no cover

    def _frame_jacobian_places_frames(self) -> bool:
        """Whether getFrameJacobian stores the frame's placement in data.oMf (pinocchio 3 does),
        so update() needs no updateFramePlacements of every frame (checked on the feet)."""
        pin, m, d = self._pin, self.model, self.data
        q = pin.randomConfiguration(m, -np.ones(m.nq), np.ones(m.nq))
        pin.computeJointJacobians(m, d, q)
        for f in self.foot_frames:
            d.oMf[f].translation[:] = np.nan
            pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED)
        placed = [d.oMf[f].translation.copy() for f in self.foot_frames]
        pin.updateFramePlacements(m, d)
        return all(np.array_equal(p, d.oMf[f].translation) for p, f in zip(placed, self.foot_frames))

    def _pinocchio_views_ok(self) -> bool:
        """Whether this pinocchio writes M, nle and Jcom in place into the arrays its data
        attributes return, so views made once see every later call (checked at one random
        configuration; otherwise update() copies, as with other versions)."""
        pin, m, d = self._pin, self.model, self.data
        q = pin.randomConfiguration(m, -np.ones(m.nq), np.ones(m.nq))
        v = np.linspace(-1.0, 1.0, m.nv)
        M, nle = pin.crba(m, d, q).copy(), pin.nonLinearEffects(m, d, q, v).copy()
        J = pin.jacobianCenterOfMass(m, d, q, False).copy()
        return bool(np.array_equal(self.M, M) and np.array_equal(self.nle, nle) and np.array_equal(self.J_com, J)
                    and np.any(M != 0.0) and np.any(nle != 0.0))

    # -- conversions -----------------------------------------------------------------------
    def to_pinocchio(self, state: RobotState) -> tuple[np.ndarray, np.ndarray]:
        """flatslip state -> pinocchio (q (13,), v (12,)) in this model's joint order.

        Same result as :func:`flatslip.core.conventions.state_to_pinocchio` (a test checks it),
        computed on Python floats to stay cheap inside the control loop. Also sets :attr:`R` to
        the base rotation.
        """
        self._convert(state, False)
        return self.q_pin, self.v_pin

    def _convert(self, state: RobotState, check: bool) -> bool:
        """:meth:`to_pinocchio` into :attr:`buf`; with ``check``, True (and nothing written) when
        the terms in place are already those of ``state`` (:meth:`update`)."""
        try:  # compiled (float64 arrays of the documented shapes, the normal case)
            code = _to_pinocchio(state.base_quat, state.base_pos, state.base_lin_vel, state.base_ang_vel, state.q,
                                 state.qd, self._index64, self.buf, self._key, check)
            if code:
                return code == 2
        except TypeError:
            pass  # not writable float64 arrays (lists, read-only or other dtypes): on floats below
        self._key[0] = 0.0  # no key for these inputs: the next update() computes
        # On Python floats: the same IEEE operations, in the same order, as the normalisation
        # (q[3:7] /= |q|), Eigen's Quaternion::toRotationMatrix and np.matmul(v, R) on these
        # three-element vectors (checked bit for bit in tests/test_fast_paths.py), at a fraction
        # of the cost of the numpy and pinocchio calls on scalars.
        w, x, y, z = _floats(state.base_quat)
        # Normalised like conventions.quat_to_matrix, so a slightly off-unit estimate is harmless.
        n = math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / n, y / n, z / n, w / n
        q = self.q_pin
        px, py, pz = _floats(state.base_pos)
        q[0:7] = (px, py, pz, x, y, z, w)
        tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
        twx, twy, twz = tx * w, ty * w, tz * w
        txx, txy, txz = tx * x, ty * x, tz * x
        tyy, tyz, tzz = ty * y, tz * y, tz * z
        r00, r01, r02 = 1.0 - (tyy + tzz), txy - twz, txz + twy
        r10, r11, r12 = txy + twz, 1.0 - (txx + tzz), tyz - twx
        r20, r21, r22 = txz - twy, tyz + twx, 1.0 - (txx + tyy)
        self.R.flat[:] = (r00, r01, r02, r10, r11, r12, r20, r21, r22)
        a, b, c = _floats(state.base_lin_vel)
        d, e, f = _floats(state.base_ang_vel)
        v = self.v_pin
        v[0:6] = (a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21, a * r02 + b * r12 + c * r22,
                  d * r00 + e * r10 + f * r20, d * r01 + e * r11 + f * r21, d * r02 + e * r12 + f * r22)
        self.omega[:] = (d, e, f)
        q[self.q_select] = state.q
        v[self.v_select] = state.qd
        return False

    def acc_to_world(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """pinocchio acceleration (12,) at the last :meth:`update` state -> flatslip's
        (base_lin_acc world (3,), base_ang_acc world (3,), qdd canonical (6,)).

        Same as :func:`flatslip.core.conventions.pinocchio_acc_to_world` (a test checks it):
        d/dt (R v_l) = R (a_l + ω_l × v_l) and d/dt (R ω_l) = R α_l.
        """
        v = self.v_pin
        wx, wy, wz = v[3:6].tolist()
        # pinocchio's skew(ω) entry for entry (exact copies and negations), without the binding call.
        skew_w = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
        lin = self.R @ (a[0:3] + skew_w @ v[0:3])
        ang = self.R @ a[3:6]
        return lin, ang, a[self.v_index]

    def joint_rows(self, x: np.ndarray) -> np.ndarray:
        """The canonical-order joint entries of a pinocchio-ordered vector (12,) -> (6,)."""
        return x[self.v_index]

    # -- computation -----------------------------------------------------------------------
    def update(self, state: RobotState) -> None:
        """Compute every term at ``state`` (flatslip conventions).

        Keyed on the state's numbers: when they are, bit for bit, those of the last complete
        update and no other method of this object has run since, the terms in place are this
        state's and nothing is computed. So one pass per tick serves every reader of the same
        state (the controller's centroidal state and the whole-body controller,
        :func:`shared_dynamics`). Code that runs pinocchio on :attr:`data` itself must call
        :meth:`forget` before the next update.
        """
        if self._convert(state, True):
            return
        pin = self._pin
        m, d = self.model, self.data
        q, v = self.q_pin, self.v_pin
        crba, nle_, com_, jac_com, frame_jacobian, frame_acc = self._pin_calls
        M = crba(m, d, q)
        nle = nle_(m, d, q, v)
        if not self._views_ok:  # pragma: no cover - a pinocchio whose attributes are copies
            self.M, self.nle = M.copy(), nle.copy()
        if not self._crba_symmetric:  # C++ crba fills the upper triangle only (module docstring)
            self.M[self._lower] = self.M.T[self._lower]
        # Forward kinematics to the acceleration level with a = 0 gives every drift term. The
        # CoM is its returned copy: jacobianCenterOfMass below recomputes data.com[0] its own way.
        com = com_(m, d, q, v, self._a0)
        # Without q: on the joint placements that forward kinematics left (jacobianCenterOfMass(q)
        # is forwardKinematics(q), the same placements, then this), one pass fewer. No
        # computeJointJacobians: it writes every joint's column of data.J as that does
        # (oMi.act(S)), which the frame Jacobians read (the same bits; tests/test_fast_paths_wbc.py).
        J_com = jac_com(m, d, False)
        if not self._views_ok:  # pragma: no cover
            self.J_com = J_com.copy()
        if not self._frames_placed_by_jacobian:  # pragma: no cover - pinocchio 3 places them
            pin.updateFramePlacements(m, d)
        lwa = self._lwa
        f0, f1 = self.foot_frames
        # J_p = J_c - [d]x J_w and drift_p = drift_c - [d]x drift_w (module docstring), with the
        # copies, in one compiled call.
        _collect(com, *self._com_views, *self._centre_views, frame_jacobian(m, d, f0, lwa),
                 frame_jacobian(m, d, f1, lwa), frame_acc(m, d, f0, lwa).vector, frame_acc(m, d, f1, lwa).vector,
                 self._dS, self.buf)
        self._key[0] = 1.0  # complete: the next update() of the same numbers is free

    def forget(self) -> None:
        """Make the next :meth:`update` compute, whatever its state (after code other than this
        object's methods has changed :attr:`data`)."""
        self._key[0] = 0.0

    # -- convenience for the closed loop ---------------------------------------------------
    # These two reuse the model's data: they replace the terms of the last update().
    def com_state(self, state: RobotState) -> tuple[np.ndarray, np.ndarray]:
        """Whole-body CoM position (m) and velocity (m/s) in the world frame at ``state``."""
        pin = self._pin
        q, v = self.to_pinocchio(state)
        pin.centerOfMass(self.model, self.data, q, v)
        return self.data.com[0].copy(), self.data.vcom[0].copy()

    def com_and_feet(self, state: RobotState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`com_state` and :meth:`foot_points` in one pass (one conversion, one forward
        kinematics): (CoM (3,), CoM velocity (3,), foot centres (2, 3), contact points (2, 3)),
        world frame, m and m/s. The same numbers as the two calls (a test checks it)."""
        q, v = self.to_pinocchio(state)
        com_, frames = self._caf_calls
        m, d = self.model, self.data
        com_(m, d, q, v)  # forward kinematics to the velocity level
        frames(m, d)
        # One copy of the four vectors (rows of one fresh array), then numpy's centres + d.
        out = np.array(self._caf_views)
        centres = out[2:4]
        return out[0], out[1], centres, centres + self._d

    def foot_points(self, state: RobotState) -> tuple[np.ndarray, np.ndarray]:
        """Foot-sphere centres and ground contact points (centre − r ẑ), world, m, each (2, 3)."""
        pin = self._pin
        q, _ = self.to_pinocchio(state)
        pin.framesForwardKinematics(self.model, self.data, q)
        centres = np.array([self.data.oMf[f].translation for f in self.foot_frames])
        return centres, centres + self._d
