"""Running metrics computed from a run's log: the simulated trajectory, never controller belief.

Shared by ``flatslip template`` (SRB loop) and ``flatslip run`` (full body). The log is a
mapping of arrays as in ``log.npz`` (README): ``t`` (T,), ``com_pos`` (T, 3), ``com_vel`` (T, 3),
``contact`` (T, 2) bool *as the simulator reports it*, ``cmd_vx`` (T,), optionally
``base_quat`` (T, 4, wxyz).

Definitions (issues "convex MPC" and "closed-loop running"):

* A **flight phase** is a maximal interval with neither foot in contact, at least
  ``min_flight`` long (default 30 ms: shorter gaps are touchdown bounces, not flights).
* A **stance** is a maximal interval with a foot in contact; contact gaps shorter than
  ``min_flight`` are bridged (bounces), so a bouncing touchdown counts as one stance.
* The **forward speed** of a flight is its mean CoM velocity along the *commanded* heading
  e(ψ) = (cos ψ, sin ψ, 0) (issue 16; ψ = 0 for the paper's runs: v_x), its **lateral speed**
  the mean along n(ψ) = (−sin ψ, cos ψ, 0). In world axes a flight of a circle would be judged
  against a command it is not asked to follow (0.36 m/s "error" on a correct circle).
* The **apex** of a flight is the CoM height, at the flight's highest CoM point, above the
  ground under the CoM there (the log's terrain, ``terrain_json``; z = 0 without one): the
  commanded apex is a height above the ground, and over a slope or after a step the world
  height is not (on 5° slopes the world-axis apex error read 0.050 m for 0.01 m above the
  ground). The highest point (zero vertical velocity) rather than the largest clearance: a
  flight that crosses a step down would otherwise gain the step's height in its last part.
* ``flight_vx_error_mps``: mean over the flight phases whose midpoint lies in the last
  ``window`` seconds (5 s) of |forward speed of the flight − command at that flight|;
  ``flight_lateral_error_mps`` likewise with the lateral speed and command.
* ``apex_error_m``: likewise with |flight apex − commanded apex|.
* ``path_error_*`` (:func:`path_error`): the CoM's horizontal distance from the commanded
  path, ∫ (v e(ψ) + v_lat n(ψ)) dt from the CoM's start (:func:`commanded_path`, what the top
  view draws), signed positive to the left of the path's direction.
* ``fell``: CoM below 0.2 m or base tilt above 45° at any sample (or as the runner says).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flatslip.core.conventions import euler_zyx_from_quat
from flatslip.core.errors import InvalidInputError
from flatslip.core.events import FALL_COM_HEIGHT, FALL_TILT


@dataclass(frozen=True)
class FlightPhase:
    """One flight phase of a run.

    Attributes:
        t_start, t_end: Its bounds in s.
        mean_vx: Mean forward CoM speed over it (along the commanded heading), m/s.
        apex: CoM height above the ground under it at its highest point, m (module docstring).
        cmd_vx: Mean commanded speed over it, m/s.
        mean_lateral: Mean CoM velocity across the commanded heading (left positive), m/s.
        cmd_lateral: Mean commanded lateral speed over it, m/s.
    """

    t_start: float
    t_end: float
    mean_vx: float
    apex: float
    cmd_vx: float
    mean_lateral: float = 0.0
    cmd_lateral: float = 0.0

    @property
    def t_mid(self) -> float:
        """Midpoint time in s."""
        return 0.5 * (self.t_start + self.t_end)


@dataclass(frozen=True)
class Stance:
    """One stance: which foot (0 left, 1 right) and when, s."""

    foot: int
    t_start: float
    t_end: float


def _intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i, j) where ``mask`` is True."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def _check_log(log) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    try:
        t = np.asarray(log["t"], float)
        pos = np.asarray(log["com_pos"], float)
        vel = np.asarray(log["com_vel"], float)
        contact = np.asarray(log["contact"], bool)
    except KeyError as exc:
        raise InvalidInputError(f"run log is missing the array {exc.args[0]!r}; needs t, com_pos, com_vel, contact") from None
    T = t.shape[0]
    for name, arr, shape in (("com_pos", pos, (T, 3)), ("com_vel", vel, (T, 3)), ("contact", contact, (T, 2))):
        if arr.shape != shape:
            raise InvalidInputError(f"run log array {name!r} must have shape {shape}, got {arr.shape}")
    return t, pos, vel, contact


def _check_command(command, T: int) -> dict[str, np.ndarray] | None:
    if command is None:
        return None
    try:
        out = {k: np.broadcast_to(np.asarray(command[k], float), (T,)) for k in ("speed", "lateral", "heading")}
    except KeyError as exc:
        raise InvalidInputError(f"command is missing the array {exc.args[0]!r}; needs speed, lateral, heading "
                                f"(each (T,), at the log times)") from None
    except ValueError:
        shapes = {k: np.shape(command[k]) for k in ("speed", "lateral", "heading")}
        raise InvalidInputError(f"command arrays must have shape ({T},) (one per log sample), got {shapes}") from None
    return out


def flight_phases(log, min_flight: float = 0.03, command: dict | None = None) -> list[FlightPhase]:
    """The run's flight phases, in time order (definitions in the module docstring).

    Args:
        log: The run's arrays (module docstring); with ``terrain_json`` the apex is measured
            above that ground.
        min_flight: Shortest contact-free interval counted as a flight, s.
        command: The commands at the log times, ``speed``, ``lateral`` (m/s) and ``heading``
            (rad), each (T,) (:func:`flatslip.core.analysis.criteria.command_arrays`); None:
            straight ahead along +x (heading 0, no lateral command), the speed from ``cmd_vx``.
    """
    from flatslip.core.terrain import TerrainHeightMap, terrain_of_log

    t, pos, vel, contact = _check_log(log)
    cmd = np.asarray(log.get("cmd_vx", np.full(t.shape, np.nan)), float)
    command = _check_command(command, t.shape[0])
    if command is None:
        fwd, lat, cmd_lat = vel[:, 0], vel[:, 1], np.zeros(t.shape)
    else:
        c, s = np.cos(command["heading"]), np.sin(command["heading"])
        fwd, lat, cmd_lat = vel[:, 0] * c + vel[:, 1] * s, -vel[:, 0] * s + vel[:, 1] * c, command["lateral"]
    terrain = terrain_of_log(log)
    ground = None if terrain is None else TerrainHeightMap(terrain)
    out = []
    for i, j in _intervals(~contact.any(axis=1)):
        if j - i < 2 or t[j - 1] - t[i] < min_flight:
            continue
        top = i + int(np.argmax(pos[i:j, 2]))
        apex = pos[top, 2] if ground is None else pos[top, 2] - float(ground.height(pos[top, 0], pos[top, 1]))
        out.append(FlightPhase(float(t[i]), float(t[j - 1]), float(fwd[i:j].mean()), float(apex),
                               float(np.mean(cmd[i:j])), float(lat[i:j].mean()), float(np.mean(cmd_lat[i:j]))))
    return out


def stances(log, min_flight: float = 0.03) -> list[Stance]:
    """The run's stances per foot in order of touchdown, bounces bridged."""
    t, _, _, contact = _check_log(log)
    out = []
    for foot in range(2):
        merged: list[list[float]] = []
        for i, j in _intervals(contact[:, foot]):
            if merged and t[i] - merged[-1][1] < min_flight:
                merged[-1][1] = float(t[j - 1])
            else:
                merged.append([float(t[i]), float(t[j - 1])])
        out += [Stance(foot, a, b) for a, b in merged]
    return sorted(out, key=lambda s: s.t_start)


def alternates(stance_list: list[Stance]) -> bool:
    """True when consecutive stances use alternating feet."""
    return all(a.foot != b.foot for a, b in zip(stance_list, stance_list[1:]))


def in_window(phases: list[FlightPhase], t0: float, t1: float) -> list[FlightPhase]:
    """Flight phases whose midpoint lies in [t0, t1]."""
    return [p for p in phases if t0 <= p.t_mid <= t1]


def speed_error(phases: list[FlightPhase]) -> float:
    """Mean |flight speed − command| in m/s (nan without flights)."""
    return float(np.mean([abs(p.mean_vx - p.cmd_vx) for p in phases])) if phases else float("nan")


def lateral_speed_error(phases: list[FlightPhase]) -> float:
    """Mean |flight lateral speed − lateral command| in m/s (nan without flights)."""
    return float(np.mean([abs(p.mean_lateral - p.cmd_lateral) for p in phases])) if phases else float("nan")


def apex_error(phases: list[FlightPhase], apex: float) -> float:
    """Mean |flight apex − commanded apex| in m (nan without flights)."""
    return float(np.mean([abs(p.apex - apex) for p in phases])) if phases else float("nan")


def time_to_reach(phases: list[FlightPhase], t_from: float, target: float, tol: float) -> float:
    """Time from ``t_from`` to the end of the first flight after it with speed within ``tol``
    of ``target`` (m/s); ``inf`` when none."""
    for p in phases:
        if p.t_start >= t_from and abs(p.mean_vx - target) <= tol:
            return p.t_end - t_from
    return float("inf")


def recovery_time(phases: list[FlightPhase], t_from: float, apex: float, tol_vx: float, tol_apex: float) -> float:
    """Time from ``t_from`` until the start of the flight from which on every flight is within
    ``tol_vx`` of its command and ``tol_apex`` of ``apex``; ``inf`` if never."""
    after = [p for p in phases if p.t_start >= t_from]
    for k, p in enumerate(after):
        if all(abs(q.mean_vx - q.cmd_vx) <= tol_vx and abs(q.apex - apex) <= tol_apex for q in after[k:]):
            return p.t_end - t_from
    return float("inf")


def commanded_path(t: np.ndarray, speed: np.ndarray, lateral: np.ndarray, heading: np.ndarray,
                   start: np.ndarray) -> np.ndarray:
    """The path the commands describe: ∫ (v e(ψ) + v_lat n(ψ)) dt from ``start``.

    Args:
        t: Times, s, (T,).
        speed, lateral: Commanded forward and lateral speeds at ``t``, m/s, (T,) each.
        heading: Commanded heading at ``t``, rad, (T,); e = (cos ψ, sin ψ), n = (-sin ψ, cos ψ).
        start: Horizontal start point (x, y), m, (2,).

    Returns:
        Horizontal positions, m, (T, 2) (trapezoidal integration).
    """
    t = np.asarray(t, float)
    c, s = np.cos(heading), np.sin(heading)
    vel = np.stack([speed * c - lateral * s, speed * s + lateral * c], axis=1)
    steps = 0.5 * (vel[1:] + vel[:-1]) * np.diff(t)[:, None]
    return np.asarray(start, float)[None, :] + np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])


def straight_command(log) -> dict[str, np.ndarray] | None:
    """The commands of a run without lateral speed, yaw rate or heading, from the log alone:
    ``cmd_vx`` along +x (None when the log has no ``cmd_vx``)."""
    if "cmd_vx" not in log:
        return None
    speed = np.asarray(log["cmd_vx"], float)
    return {"speed": speed, "lateral": np.zeros_like(speed), "heading": np.zeros_like(speed)}


#: Half-width of the stretch of the commanded path searched for the point nearest to the CoM, s.
PATH_WINDOW: float = 3.0


def path_offset(log, command: dict | None = None) -> np.ndarray:
    """The CoM's signed horizontal distance from the commanded path at every sample, m, (T,).

    The commanded path is :func:`commanded_path` from the CoM's first logged position (the run
    starts at the commanded heading and velocities, ``session.initial_state``), as the top view
    draws it. The distance at time t is to the nearest point of the stretch of the path
    commanded within :data:`PATH_WINDOW` (3 s) of t (a polyline with a vertex per log sample):
    the part the robot should be on, not a
    part that comes back near it (the end of a full circle crosses its start; a full turn
    takes at least 2π s at the largest yaw rate, 1 rad/s). Positive when the CoM is to the left
    of the path's direction there; where the path does not move (a zero speed command) the
    distance is unsigned.

    Args:
        log: The run's arrays (``t``, ``com_pos``; ``cmd_vx`` when ``command`` is None).
        command: ``speed``, ``lateral``, ``heading`` at the log times, each (T,) (as
            :func:`flatslip.core.analysis.criteria.command_arrays` gives); None: straight ahead
            at ``cmd_vx`` (:func:`straight_command`).

    Raises:
        InvalidInputError: Without ``command``, a log without ``cmd_vx``; arrays of wrong shapes.
    """
    t, pos, _, _ = _check_log(log)
    if command is None:
        command = straight_command(log)
        if command is None:
            raise InvalidInputError("path_offset: the log has no 'cmd_vx' and no command was given")
    command = _check_command(command, t.shape[0])
    if not t.size:
        return np.zeros(0)
    p = pos[:, :2]
    ref = commanded_path(t, command["speed"], command["lateral"], command["heading"], p[0])
    lo = np.searchsorted(t, t - PATH_WINDOW, side="left")
    hi = np.searchsorted(t, t + PATH_WINDOW, side="right")
    # Coarse first: the nearest of every ``stride``-th vertex (20 ms of path, 12 mm at 0.6 m/s)
    # in the window, then the exact distance to the segments within a stride of it.
    stride = max(1, int(round(0.02 / max(float(np.median(np.diff(t))) if t.size > 1 else 0.02, 1e-6))))
    coarse = np.arange(0, len(ref), stride)
    k = np.empty(len(p), dtype=int)
    for i0 in range(0, len(p), 512):
        i1 = min(i0 + 512, len(p))
        j = coarse[(coarse >= lo[i0] - stride) & (coarse < hi[i1 - 1] + stride)]
        d2 = np.sum((p[i0:i1, None, :] - ref[None, j, :]) ** 2, axis=2)
        outside = (j[None, :] < lo[i0:i1, None] - stride) | (j[None, :] >= hi[i0:i1, None] + stride)
        k[i0:i1] = j[np.argmin(np.where(outside, np.inf, d2), axis=1)]
    best = np.full(len(p), np.inf)
    side = np.zeros(len(p))
    for shift in range(-stride, stride + 1):
        a_idx = np.clip(k + shift, lo, np.maximum(hi - 1, lo))
        a, b = ref[a_idx], ref[np.minimum(a_idx + 1, np.maximum(hi - 1, lo))]
        ab = b - a
        length2 = np.einsum("ij,ij->i", ab, ab)
        u = np.where(length2 > 0, np.einsum("ij,ij->i", p - a, ab) / np.where(length2 > 0, length2, 1.0), 0.0)
        q = a + np.clip(u, 0.0, 1.0)[:, None] * ab
        d = np.linalg.norm(p - q, axis=1)
        cross = ab[:, 0] * (p - q)[:, 1] - ab[:, 1] * (p - q)[:, 0]
        closer = d < best
        best = np.where(closer, d, best)
        side = np.where(closer & (length2 > 0), np.sign(cross), np.where(closer, 0.0, side))
    return np.where(side == 0.0, best, side * best)


def path_error(log, command: dict | None = None, window: float = 5.0) -> dict:
    """The distance from the commanded path (:func:`path_offset`) summed up, m.

    Returns:
        ``path_error_max_m``: largest |offset| over the run; ``path_error_mean_m``: mean signed
        offset over the last ``window`` s (positive: left of the path, inside a left turn).
    """
    d = path_offset(log, command)
    t = np.asarray(log["t"], float)
    if not d.size:
        return {"path_error_max_m": None, "path_error_mean_m": None}
    last = t >= t[-1] - window
    return {"path_error_max_m": float(np.max(np.abs(d))), "path_error_mean_m": float(np.mean(d[last]))}


def fall_time(log) -> float | None:
    """First time the logged trajectory meets flatslip's fall criterion, s (None if never): the
    vectorised form of :func:`flatslip.core.events.detect_fall` on the CoM height (above the
    log's terrain, ``terrain_json``, when it has one) and base tilt."""
    from flatslip.core.terrain import TerrainHeightMap, terrain_of_log

    t, pos, _, _ = _check_log(log)
    terrain = terrain_of_log(log)
    height = pos[:, 2] if terrain is None else pos[:, 2] - TerrainHeightMap(terrain).height(pos[:, 0], pos[:, 1])
    bad = height < FALL_COM_HEIGHT
    if "base_quat" in log:
        q = np.asarray(log["base_quat"], float)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # R[2, 2]
        bad |= cos_tilt < math.cos(FALL_TILT)
    idx = np.nonzero(bad)[0]
    return float(t[idx[0]]) if idx.size else None


#: The estimated-state arrays of a log (``flatslip.core.runtime.runner``, "Log arrays").
EST_KEYS = ("est_base_pos", "est_base_quat", "est_base_lin_vel", "est_base_ang_vel", "est_q", "est_qd")


def has_estimates(log) -> bool:
    """True when ``log`` holds the estimated-state arrays (``est_*``), with at least one row."""
    return all(k in log for k in EST_KEYS) and len(log["est_base_pos"]) > 0


def _bitwise_equal_rows(pairs) -> np.ndarray:
    """(T,) True where every (a, b) of ``pairs`` (arrays of T rows) holds the same bits in that
    row: a function of a row then gives the same result for both (``==`` would also match 0.0
    with -0.0, whose angles can differ, e.g. atan2(±0, -1) = ±π)."""
    same = None
    for a, b in pairs:
        a = np.ascontiguousarray(a, dtype=float)
        b = np.ascontiguousarray(b, dtype=float)
        if a.shape != b.shape:
            return np.zeros(len(a), bool)
        eq = (a.view(np.uint64) == b.view(np.uint64)).reshape(len(a), -1).all(axis=1)
        same = eq if same is None else same & eq
    return same


def _com_rows(dyn, pos, quat, lin_vel, ang_vel, q, qd, reuse=None) -> tuple[np.ndarray, np.ndarray]:
    """Whole-body CoM position and velocity (T, 3) each, from pinocchio at every row.

    ``reuse``: (rows (T,) bool, com (T, 3), com_vel (T, 3)) computed at inputs that are the same
    bits as these in the marked rows (the state the controller saw is the simulator's with
    ``ground_truth``): those rows are copied, not computed again (pinocchio is deterministic).
    """
    from flatslip.core.types import RobotState, maker

    new_state = maker(RobotState)  # every field named: the object without the frozen __init__
    com = np.empty((len(pos), 3))
    com_vel = np.empty((len(pos), 3))
    todo = range(len(pos))
    if reuse is not None:
        rows, com_known, vel_known = reuse
        com[rows], com_vel[rows] = com_known[rows], vel_known[rows]
        todo = np.flatnonzero(~rows).tolist()
    for k in todo:
        s = new_state(t=0.0, base_pos=pos[k], base_quat=quat[k], base_lin_vel=lin_vel[k],
                      base_ang_vel=ang_vel[k], q=q[k], qd=qd[k])
        com[k], com_vel[k] = dyn.com_state(s)
    return com, com_vel


def euler_rows(quats, reuse=None) -> np.ndarray:
    """Z-Y-X Euler angles (roll, pitch, yaw), rad, (T, 3), of quaternions (w, x, y, z) (T, 4):
    :func:`~flatslip.core.conventions.euler_zyx_from_quat` of every row (its bits; a numpy
    formula over the whole array rounds differently: BLAS's dot for the norm, SIMD atan2).

    ``reuse``: (rows (T,) bool, angles (T, 3)) of quaternions with the same bits in the marked
    rows, copied instead of computed again.
    """
    quats = np.asarray(quats, float)
    out = np.empty((len(quats), 3))
    todo = range(len(quats))
    if reuse is not None:
        rows, known = reuse
        out[rows] = known[rows]
        todo = np.flatnonzero(~rows).tolist()
    for k in todo:
        out[k] = euler_zyx_from_quat(quats[k])
    return out


def yaw_drift(log, euler: np.ndarray | None = None) -> float | None:
    """Largest |yaw − initial yaw| of the simulator's base over the run (unwrapped), rad; None
    without ``base_quat`` rows. ``euler``: :func:`euler_rows` of ``base_quat`` when known."""
    if "base_quat" not in log or not len(log["base_quat"]):
        return None
    if euler is None:
        euler = euler_rows(log["base_quat"])
    yaw = np.unwrap(euler[:, 2])
    return float(np.max(np.abs(yaw - yaw[0])))


def estimated_com(log, robot=None) -> tuple[np.ndarray, np.ndarray]:
    """The CoM position and velocity the controller saw: pinocchio at the ``est_*`` rows.

    Returns:
        (com (T, 3) m, com_vel (T, 3) m/s), world frame.
    """
    from flatslip.core.numerics.robot_dynamics import RobotDynamics

    if not has_estimates(log):
        raise InvalidInputError(f"the log has no estimated-state arrays; needs {', '.join(EST_KEYS)}")
    if robot is None:
        from flatslip.models import load_robot

        robot = load_robot()
    a = {k: np.asarray(log[k], float) for k in EST_KEYS}
    return _com_rows(RobotDynamics(robot), a["est_base_pos"], a["est_base_quat"], a["est_base_lin_vel"],
                     a["est_base_ang_vel"], a["est_q"], a["est_qd"])


def true_base_velocity(log, robot=None) -> np.ndarray:
    """The simulator's base-origin linear velocity (T, 3), m/s, world frame, from the log.

    Logs from ``flatslip run`` keep it (``base_vel``). For older logs, with only the CoM
    velocity: with the joints, orientation and angular velocity it gives the base's exactly
    for the nominal model: v_base = v_com − ċ, ċ the CoM velocity with the base origin's linear
    velocity set to zero (pinocchio; the CoM velocity is linear in v_base with unit
    coefficient, so this is exact, not a finite difference). It is not exact with a payload
    (the simulated CoM is not the nominal model's).
    """
    if "base_vel" in log and len(log["base_vel"]) == len(log["t"]):
        return np.asarray(log["base_vel"], float)
    from flatslip.core.numerics.robot_dynamics import RobotDynamics

    if robot is None:
        from flatslip.models import load_robot

        robot = load_robot()
    T = len(log["t"])
    zeros = np.zeros((T, 3))
    _, rel = _com_rows(RobotDynamics(robot), zeros, np.asarray(log["base_quat"], float), zeros,
                       np.asarray(log["base_omega"], float), np.asarray(log["q"], float), np.asarray(log["qd"], float))
    return np.asarray(log["com_vel"], float) - rel


def estimation_error(log, robot=None) -> dict:
    """How far the state the controller saw (``est_*``) was from the simulator's, over the run.

    Errors are estimate minus truth at the same tick, over every row of the log:

    * ``base_velocity_*``: base-origin linear velocity, world frame, m/s: RMS and max of the
      error vector's norm, and the RMS per axis (``base_velocity_rms_xyz_mps``);
    * ``com_velocity_*``: the whole-body CoM velocity the controller computed from the
      estimate (pinocchio) against the same computed from the simulator's state (with
      ``base_vel`` in the log; else against the simulator's CoM), m/s (norm);
    * ``com_height_*``: the CoM height, m (absolute error);
    * ``roll_*``, ``pitch_*``: Z-Y-X Euler angles of the base, rad (absolute error, wrapped);
      ``yaw_max_rad``: largest yaw error (the yaw is unobservable: it drifts);
    * ``contact_agreement``: fraction of ticks whose estimated contact flags equal the
      simulator's (both feet).

    Args:
        log: Run arrays with the ground truth (``com_pos``, ``com_vel``, ``base_quat``,
            ``base_omega``, ``q``, ``qd``) and the ``est_*`` arrays.
        robot: The :class:`~flatslip.core.robot.RobotModel` of the run (default: the built-in biped).

    Raises:
        InvalidInputError: When the log has no ``est_*`` arrays or their length differs from ``t``.
    """
    _check_estimates(log)
    return _estimation_error(log, robot)


def _check_estimates(log) -> None:
    if not has_estimates(log):
        raise InvalidInputError(f"the log has no estimated-state arrays; needs {', '.join(EST_KEYS)}")
    T = len(log["t"])
    for k in EST_KEYS:
        if len(log[k]) != T:
            raise InvalidInputError(f"log array {k!r} has {len(log[k])} rows, expected {T} (one per t)")


def _estimation_error(log, robot=None, e_true: np.ndarray | None = None) -> dict:
    """:func:`estimation_error` of a checked log; ``e_true``: :func:`euler_rows` of ``base_quat``
    when the caller has them."""
    from flatslip.core.numerics.robot_dynamics import RobotDynamics

    T = len(log["t"])
    if robot is None:
        from flatslip.models import load_robot

        robot = load_robot()
    dyn = RobotDynamics(robot)
    v_true = true_base_velocity(log, robot)
    est = {k: np.asarray(log[k], float) for k in EST_KEYS}
    v_err = est["est_base_lin_vel"] - v_true
    v_norm = np.linalg.norm(v_err, axis=1)
    true_com_inputs = (np.asarray(log["base_pos"], float), np.asarray(log["base_quat"], float), v_true,
                       np.asarray(log["base_omega"], float), np.asarray(log["q"], float), np.asarray(log["qd"], float))
    est_com_inputs = (est["est_base_pos"], est["est_base_quat"], est["est_base_lin_vel"], est["est_base_ang_vel"],
                      est["est_q"], est["est_qd"])
    if "base_vel" in log and len(log["base_vel"]) == T:
        # The true CoM through the same model as the estimated one, so that a model error (a
        # payload the controller does not know) is not counted as an estimation error.
        com_true, com_vel_true = _com_rows(dyn, *true_com_inputs)
        # The rows where the controller saw the simulator's state bit for bit (ground_truth
        # without state noise: all of them) have the same CoM: copied, not computed twice.
        same = _bitwise_equal_rows(zip(est_com_inputs, true_com_inputs))
        com_est, com_vel_est = _com_rows(dyn, *est_com_inputs, reuse=(same, com_true, com_vel_true))
    else:
        com_true, com_vel_true = np.asarray(log["com_pos"], float), np.asarray(log["com_vel"], float)
        com_est, com_vel_est = _com_rows(dyn, *est_com_inputs)
    cv_norm = np.linalg.norm(com_vel_est - com_vel_true, axis=1)
    dz = np.abs(com_est[:, 2] - com_true[:, 2])
    base_quat = true_com_inputs[1]
    if e_true is None:
        e_true = euler_rows(base_quat)
    e_est = euler_rows(est["est_base_quat"], reuse=(_bitwise_equal_rows([(est["est_base_quat"], base_quat)]), e_true))
    de = np.abs((e_est - e_true + np.pi) % (2 * np.pi) - np.pi)

    def rms(x):
        return float(np.sqrt(np.mean(np.square(x))))

    out = {
        "base_velocity_rms_mps": rms(v_norm),
        "base_velocity_max_mps": float(v_norm.max()),
        "base_velocity_rms_xyz_mps": [rms(v_err[:, i]) for i in range(3)],
        "com_velocity_rms_mps": rms(cv_norm),
        "com_velocity_max_mps": float(cv_norm.max()),
        "com_height_rms_m": rms(dz),
        "com_height_max_m": float(dz.max()),
        "roll_rms_rad": rms(de[:, 0]),
        "roll_max_rad": float(de[:, 0].max()),
        "pitch_rms_rad": rms(de[:, 1]),
        "pitch_max_rad": float(de[:, 1].max()),
        "yaw_max_rad": float(de[:, 2].max()),
    }
    if "est_contact" in log and "contact" in log and len(log["est_contact"]) == T:
        same = np.all(np.asarray(log["est_contact"], bool) == np.asarray(log["contact"], bool), axis=1)
        out["contact_agreement"] = float(np.mean(same))
    return out


def compute_metrics(log, apex: float, window: float = 5.0, fell: bool | None = None,
                    fall_time_s: float | None = None, min_flight: float = 0.03, robot=None,
                    estimation: bool = True, command: dict | None = None, path: bool = True,
                    yaw: bool = True) -> dict:
    """The metrics of a run (see the module docstring).

    Args:
        log: The run's arrays.
        apex: Commanded apex height, m.
        window: Length in s of the final window of the speed and apex errors.
        fell, fall_time_s: The runner's fall verdict; when None they are computed from the log.
        min_flight: Shortest contact-free interval counted as a flight, s.
        robot: The run's :class:`~flatslip.core.robot.RobotModel`, for ``estimation_error``
            (default: the built-in biped).
        estimation: Include ``estimation_error`` when the log has the ``est_*`` arrays (False
            skips its pinocchio pass over the log, ~40 ms per simulated second).
        command: The scenario's commands at the log times (``speed``, ``lateral``, ``heading``,
            each (T,), :func:`flatslip.core.analysis.criteria.command_arrays`); the speed errors
            are taken in its heading frame and the path from it. None: straight ahead along +x
            at the log's ``cmd_vx``.
        path: Include the path error (False: ``path_error_*`` are None, without the search for
            the nearest point of the commanded path, ~20 ms per 4 s log).
        yaw: Include ``max_yaw_drift_rad`` (False: None, without the Euler angles of every
            row, ~7 ms per 4 s log; they are computed row by row for their bits, and a sweep
            record does not keep the yaw drift). The estimation error computes them anyway.

    Returns:
        A JSON-friendly dict with ``fell``, ``fall_time_s``, ``n_stances``, ``n_flights``,
        ``alternating``, ``flight_vx_error_mps``, ``flight_lateral_error_mps``,
        ``apex_error_m``, ``path_error_max_m``, ``path_error_mean_m`` (:func:`path_error`; null
        without ``cmd_vx`` or ``command``), ``max_lateral_drift_m``, ``max_yaw_drift_rad``
        (null without ``base_quat``), ``duration_s``, and, when the log has the ``est_*``
        arrays, ``estimation_error`` (:func:`estimation_error`).
    """
    t, pos, _, _ = _check_log(log)
    if fall_time_s is None and fell is None:
        fall_time_s = fall_time(log)
    if fell is None:
        fell = fall_time_s is not None
    phases = flight_phases(log, min_flight, command)
    st = stances(log, min_flight)
    t_end = float(t[-1]) if t.size else 0.0
    last = in_window(phases, t_end - window, t_end)
    # The base's Euler angles once, for the yaw drift and the estimation error.
    estimating = estimation and has_estimates(log) and "base_omega" in log and "q" in log
    euler = (euler_rows(log["base_quat"]) if (yaw or estimating) and "base_quat" in log and len(log["base_quat"])
             else None)
    drift = yaw_drift(log, euler) if yaw else None

    def clean(v):
        return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v

    out = {
        "duration_s": float(t_end - t[0]) if t.size else 0.0,
        "fell": bool(fell),
        "fall_time_s": fall_time_s,
        "n_stances": len(st),
        "n_flights": len(phases),
        "alternating": alternates(st),
        "flight_vx_error_mps": clean(speed_error(last)),
        "flight_lateral_error_mps": clean(lateral_speed_error(last)),
        "apex_error_m": clean(apex_error(last, apex)),
        "max_lateral_drift_m": float(np.max(np.abs(pos[:, 1] - pos[0, 1]))) if t.size else 0.0,
        "max_yaw_drift_rad": drift,
    }
    if path and (command is not None or "cmd_vx" in log):
        out.update(path_error(log, command, window) if t.size else {"path_error_max_m": None,
                                                                    "path_error_mean_m": None})
    else:
        out.update({"path_error_max_m": None, "path_error_mean_m": None})
    if estimating:
        _check_estimates(log)
        out["estimation_error"] = _estimation_error(log, robot, e_true=euler)
    return out


def timing_summary(values) -> dict:
    """p50, p99 and max in ms of compute times given in s, and their count."""
    if not len(values):
        return {"p50": None, "p99": None, "max": None, "n": 0}
    a = np.asarray(values, float) * 1e3
    return {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}
