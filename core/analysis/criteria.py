"""Pass criteria of a run, judged on its log (never the controller's belief).

Every number comes from ``log.npz`` arrays (:mod:`flatslip.core.analysis.metrics`): flight
phases from the simulator's contact flags, their mean forward CoM speed and apex from the
simulated CoM, the command from ``cmd_vx``, the pushes from ``pushes``. Every scenario,
built-in or a user's TOML file, is judged on:

* **no fall** (CoM below 0.2 m or tilt above 45°, :mod:`~flatslip.core.analysis.metrics`);
* **tracking after settling**: the command schedule is cut into *holds*, the intervals where
  the command is constant (between the knots of a step schedule, between equal knots of a
  linear one, and after its last knot; the start of the run counts as a step). In each hold,
  every flight that starts :data:`SETTLE_TIME` (1.0 s) or more after the hold began and ends in
  it has a mean forward CoM speed within :data:`SETTLED_SPEED_TOL` (0.05 m/s) of the command.
  Flights within :data:`RECOVERY_TIME` (3 s) after a push are left to the recovery criterion.
  One criterion per hold that has such flights; its value is the largest error. A scenario
  with no settled flight at all and no push fails ("nothing to judge": too short to settle);
* **each push applied**: as many impulses in the log as the scenario has pushes (an in-flight
  push waiting for a flight that never came was never applied, and a push scenario whose push
  never happened is not a pass);
* **recovery from each push**: within :data:`RECOVERY_TIME` of the impulse a flight from which
  on, up to the next push, every flight is within 0.1 m/s of its command and 0.03 m of the
  commanded apex, and the stances from :data:`RECOVERY_TIME` after the push on alternate
  left/right. (The recovery itself may use any sequence of stances.)

On a scenario with a ``[terrain]`` the tracking tolerance is :data:`TERRAIN_SPEED_TOL`
(0.1 m/s, issue 16's target on uneven ground) instead of 0.05 m/s.

Built-in scenarios add the paper's figures (issue "closed-loop running"):

* ``fixed-speed``: over the last 5 s the flight-phase forward speed within 0.05 m/s of the
  command and the apex within 0.02 m on average; strictly alternating stances with flights
  between; lateral drift below 0.3 m; yaw drift below 0.2 rad.
* ``speed-steps``: nothing beyond the above: every flight from 1.0 s after each step within
  0.05 m/s of the new command (this replaced "one flight within 0.1 m/s within 1.5 s", which a
  single crossing satisfied).
* ``speed-ramp`` and ``speed-ramp-1.5``: over the last 2 s the flight-phase speed within
  0.08 m/s of the final command on average.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flatslip.core.analysis import metrics as M


@dataclass(frozen=True)
class Criterion:
    """One checked property: its name, whether it held, and the measured value."""

    name: str
    passed: bool
    value: float | bool | None
    limit: str

    def as_dict(self) -> dict:
        return {"name": self.name, "passed": bool(self.passed), "value": self.value, "limit": self.limit}


def _num(v) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


#: Time after a command change before the flights are judged on tracking, s.
SETTLE_TIME: float = 1.0
#: Largest |flight speed - command| of a settled flight, m/s.
SETTLED_SPEED_TOL: float = 0.05
#: Largest |flight speed - command| of a settled flight on a scenario with terrain, m/s (issue 16).
TERRAIN_SPEED_TOL: float = 0.1
#: Time within which a push must be recovered, s.
RECOVERY_TIME: float = 3.0
#: Recovery tolerances: flight speed (m/s) and apex (m).
RECOVERY_SPEED_TOL: float = 0.1
RECOVERY_APEX_TOL: float = 0.03


def holds(schedule, duration: float) -> list[tuple[float, float, float]]:
    """Intervals of constant command of a :class:`~flatslip.core.runtime.scenarios.SpeedSchedule`.

    Returns:
        (start s, end s, command m/s) per hold, in time order, within [0, ``duration``].
    """
    times, values = list(schedule.times), list(schedule.values)
    out: list[list[float]] = []

    def add(a: float, b: float, v: float) -> None:
        a, b = max(a, 0.0), min(b, duration)
        if b <= a:
            return
        if out and out[-1][2] == v and abs(out[-1][1] - a) < 1e-9:
            out[-1][1] = b
        else:
            out.append([a, b, v])

    add(0.0, times[0], values[0])
    for k in range(len(times)):
        end = times[k + 1] if k + 1 < len(times) else duration
        if schedule.interpolation == "step" or k + 1 == len(times) or values[k + 1] == values[k]:
            add(times[k], end, values[k])
    return [(a, b, v) for a, b, v in out]


def _tracking(scenario, phases, push_times: list[float], t_end: float) -> list[Criterion]:
    out = []
    tol = TERRAIN_SPEED_TOL if getattr(scenario, "terrain", None) is not None else SETTLED_SPEED_TOL
    for a, b, v in holds(scenario.speed, min(scenario.duration, t_end + 1e-9)):
        judged = [p for p in phases if p.t_start >= a + SETTLE_TIME and p.t_end <= b
                  and not any(tp <= p.t_end and p.t_start < tp + RECOVERY_TIME for tp in push_times)]
        if not judged:
            continue
        worst = max(abs(p.mean_vx - v) for p in judged)
        out.append(Criterion(f"every flight from {a + SETTLE_TIME:.1f} s to {b:.1f} s within "
                             f"{tol} m/s of {v:.2f} m/s ({len(judged)} flights)",
                             bool(worst <= tol), _num(worst), f"<= {tol} m/s"))
    return out


def _recovery(scenario, log, phases, pushes: np.ndarray, t_end: float) -> list[Criterion]:
    out = []
    st = M.stances(log)
    times = [float(r[0]) for r in pushes]
    for i, tp in enumerate(times):
        t_next = times[i + 1] if i + 1 < len(times) else t_end + 1.0
        window = [p for p in phases if p.t_start >= tp and p.t_end < t_next]
        dt = M.recovery_time(window, tp, scenario.apex, RECOVERY_SPEED_TOL, RECOVERY_APEX_TOL)
        ok = dt <= RECOVERY_TIME
        if ok:
            # Issue 13: "from 3 s after the push: alternating stances"; before that the recovery
            # may use any sequence of stances (two on one foot instead of a crossover step,
            # often while the flight speed is already back within tolerance).
            t_alt = tp + RECOVERY_TIME
            ok = M.alternates([s for s in st if t_alt <= s.t_start < t_next])
        out.append(Criterion(f"recovered after impulse at {tp:.2f} s (speed within {RECOVERY_SPEED_TOL} m/s, "
                             f"apex within {RECOVERY_APEX_TOL} m, alternating stances)", bool(ok), _num(dt),
                             f"<= {RECOVERY_TIME:g} s"))
    return out


def evaluate(scenario, log: dict, fell: bool) -> list[Criterion]:
    """The criteria of ``scenario`` (a :class:`~flatslip.core.runtime.scenarios.Scenario`) on
    ``log`` (module docstring)."""
    out = [Criterion("no fall", not fell, bool(fell), "fell == false")]
    phases = M.flight_phases(log)
    t = np.asarray(log["t"], float)
    t_end = float(t[-1]) if t.size else 0.0
    pushes = np.asarray(log.get("pushes", np.zeros((0, 4))), float).reshape(-1, 4)
    n_planned = len(scenario.pushes)
    tracking = _tracking(scenario, phases, [float(r[0]) for r in pushes], t_end)
    out += tracking
    if not tracking and not n_planned:
        out.append(Criterion("settled flights to judge", False, 0,
                             f">= 1 flight {SETTLE_TIME} s after a command change (the run is too short)"))
    if n_planned:
        out.append(Criterion("impulses applied", bool(len(pushes) >= n_planned), int(len(pushes)),
                             f"== {n_planned} (the scenario's pushes)"))
        out += _recovery(scenario, log, phases, pushes, t_end)
    name = scenario.name
    if name == "fixed-speed":
        last = M.in_window(phases, t_end - 5.0, t_end)
        ev = M.speed_error(last)
        ea = M.apex_error(last, scenario.apex)
        st = M.stances(log)
        flights_between = len(phases) >= len(st) - 1
        pos = np.asarray(log["com_pos"], float)
        lateral = float(np.max(np.abs(pos[:, 1] - pos[0, 1]))) if t.size else float("nan")
        yaw = M.compute_metrics(log, scenario.apex)["max_yaw_drift_rad"]
        out += [
            Criterion("flight speed error, last 5 s", bool(ev < 0.05), _num(ev), "< 0.05 m/s"),
            Criterion("apex error, last 5 s", bool(ea < 0.02), _num(ea), "< 0.02 m"),
            Criterion("alternating stances with flights", bool(M.alternates(st) and flights_between and len(st) > 2),
                      len(st), "left/right alternate"),
            Criterion("lateral drift", bool(lateral < 0.3), _num(lateral), "< 0.3 m"),
            Criterion("yaw drift", bool(yaw is not None and yaw < 0.2), _num(yaw) if yaw is not None else None,
                      "< 0.2 rad"),
        ]
    elif name in ("speed-ramp", "speed-ramp-1.5"):
        last = M.in_window(phases, t_end - 2.0, t_end)
        final = scenario.speed(t_end)
        err = float(np.mean([abs(p.mean_vx - final) for p in last])) if last else float("nan")
        out.append(Criterion(f"flight speed error to {final:.2f} m/s, last 2 s", bool(err < 0.08), _num(err),
                             "< 0.08 m/s"))
    return out


def passed(criteria: list[Criterion]) -> bool:
    """True when every criterion held."""
    return all(c.passed for c in criteria)
