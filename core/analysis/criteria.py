"""Pass criteria of the paper's experiments, judged on a run's log (never the controller's belief).

Each built-in scenario has its criteria (issue "closed-loop running"):

* ``fixed-speed``: no fall; over the last 5 s the flight-phase forward speed within 0.05 m/s
  of the command and the apex within 0.02 m on average; strictly alternating stances with
  flights between; lateral drift below 0.3 m; yaw drift below 0.2 rad.
* ``speed-steps``: no fall; within 1.5 s after each command step a flight-phase speed within
  0.1 m/s of the new command.
* ``speed-ramp``: no fall; over the last 2 s the flight-phase speed within 0.08 m/s of the
  final command on average.
* ``push-vertical`` / ``push-lateral``: no fall; within 3 s of the impulse the flight-phase
  speed back within 0.1 m/s of the command and the apex within 0.03 m (and staying there).

Scenarios without criteria (user TOML files) are judged on "no fall" only.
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


def evaluate(scenario, log: dict, fell: bool) -> list[Criterion]:
    """The criteria of ``scenario`` (a :class:`~flatslip.core.runtime.scenarios.Scenario`) on ``log``."""
    out = [Criterion("no fall", not fell, bool(fell), "fell == false")]
    phases = M.flight_phases(log)
    t = np.asarray(log["t"], float)
    t_end = float(t[-1]) if t.size else 0.0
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
    elif name == "speed-steps":
        for t_step in scenario.speed.change_times():
            target = scenario.speed(t_step + 1e-6)
            dt = M.time_to_reach(phases, t_step, target, 0.1)
            out.append(Criterion(f"reach {target:.2f} m/s after step at {t_step:.1f} s", bool(dt <= 1.5),
                                 _num(dt), "<= 1.5 s"))
    elif name == "speed-ramp":
        last = M.in_window(phases, t_end - 2.0, t_end)
        final = scenario.speed(t_end)
        err = float(np.mean([abs(p.mean_vx - final) for p in last])) if last else float("nan")
        out.append(Criterion(f"flight speed error to {final:.2f} m/s, last 2 s", bool(err < 0.08), _num(err),
                             "< 0.08 m/s"))
    elif name in ("push-vertical", "push-lateral"):
        pushes = np.asarray(log.get("pushes", np.zeros((0, 4))), float).reshape(-1, 4)
        if not len(pushes):
            out.append(Criterion("impulse applied", False, 0, ">= 1 impulse"))
        for row in pushes:
            dt = M.recovery_time(phases, float(row[0]), scenario.apex, 0.1, 0.03)
            out.append(Criterion(f"recovered after impulse at {row[0]:.2f} s", bool(dt <= 3.0), _num(dt), "<= 3 s"))
    return out


def passed(criteria: list[Criterion]) -> bool:
    """True when every criterion held."""
    return all(c.passed for c in criteria)
