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
* ``flight_vx_error_mps``: mean over the flight phases whose midpoint lies in the last
  ``window`` seconds (5 s) of |mean forward CoM speed over the flight − command at that flight|.
* ``apex_error_m``: likewise with |max CoM height over the flight − commanded apex|.
* ``fell``: CoM below 0.2 m or base tilt above 45° at any sample (or as the runner says).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flatslip.core.conventions import euler_zyx_from_quat
from flatslip.core.errors import InvalidInputError

FALL_COM_HEIGHT = 0.2
FALL_TILT = math.radians(45.0)


@dataclass(frozen=True)
class FlightPhase:
    """One flight phase of a run.

    Attributes:
        t_start, t_end: Its bounds in s.
        mean_vx: Mean forward CoM speed over it, m/s.
        apex: Highest CoM height in it, m.
        cmd_vx: Mean commanded speed over it, m/s.
    """

    t_start: float
    t_end: float
    mean_vx: float
    apex: float
    cmd_vx: float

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


def flight_phases(log, min_flight: float = 0.03) -> list[FlightPhase]:
    """The run's flight phases, in time order (definitions in the module docstring)."""
    t, pos, vel, contact = _check_log(log)
    cmd = np.asarray(log.get("cmd_vx", np.full(t.shape, np.nan)), float)
    out = []
    for i, j in _intervals(~contact.any(axis=1)):
        if j - i < 2 or t[j - 1] - t[i] < min_flight:
            continue
        out.append(FlightPhase(float(t[i]), float(t[j - 1]), float(vel[i:j, 0].mean()), float(pos[i:j, 2].max()),
                               float(np.mean(cmd[i:j]))))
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


def fall_time(log) -> float | None:
    """First time the logged trajectory meets flatslip's fall criterion, s (None if never)."""
    t, pos, _, _ = _check_log(log)
    bad = pos[:, 2] < FALL_COM_HEIGHT
    if "base_quat" in log:
        q = np.asarray(log["base_quat"], float)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # R[2, 2]
        bad |= cos_tilt < math.cos(FALL_TILT)
    idx = np.nonzero(bad)[0]
    return float(t[idx[0]]) if idx.size else None


def compute_metrics(log, apex: float, window: float = 5.0, fell: bool | None = None,
                    fall_time_s: float | None = None, min_flight: float = 0.03) -> dict:
    """The metrics of a run (see the module docstring).

    Args:
        log: The run's arrays.
        apex: Commanded apex height, m.
        window: Length in s of the final window of the speed and apex errors.
        fell, fall_time_s: The runner's fall verdict; when None they are computed from the log.
        min_flight: Shortest contact-free interval counted as a flight, s.

    Returns:
        A JSON-friendly dict with ``fell``, ``fall_time_s``, ``n_stances``, ``n_flights``,
        ``alternating``, ``flight_vx_error_mps``, ``apex_error_m``, ``max_lateral_drift_m``,
        ``max_yaw_drift_rad`` (null without ``base_quat``), ``duration_s``.
    """
    t, pos, _, _ = _check_log(log)
    if fall_time_s is None and fell is None:
        fall_time_s = fall_time(log)
    if fell is None:
        fell = fall_time_s is not None
    phases = flight_phases(log, min_flight)
    st = stances(log, min_flight)
    t_end = float(t[-1]) if t.size else 0.0
    last = in_window(phases, t_end - window, t_end)
    yaw_drift = None
    if "base_quat" in log and len(log["base_quat"]):
        yaw = np.unwrap([euler_zyx_from_quat(q)[2] for q in np.asarray(log["base_quat"], float)])
        yaw_drift = float(np.max(np.abs(yaw - yaw[0])))

    def clean(v):
        return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v

    return {
        "duration_s": float(t_end - t[0]) if t.size else 0.0,
        "fell": bool(fell),
        "fall_time_s": fall_time_s,
        "n_stances": len(st),
        "n_flights": len(phases),
        "alternating": alternates(st),
        "flight_vx_error_mps": clean(speed_error(last)),
        "apex_error_m": clean(apex_error(last, apex)),
        "max_lateral_drift_m": float(np.max(np.abs(pos[:, 1] - pos[0, 1]))) if t.size else 0.0,
        "max_yaw_drift_rad": yaw_drift,
    }


def timing_summary(values) -> dict:
    """p50, p99 and max in ms of compute times given in s, and their count."""
    if not len(values):
        return {"p50": None, "p99": None, "max": None, "n": 0}
    a = np.asarray(values, float) * 1e3
    return {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}
