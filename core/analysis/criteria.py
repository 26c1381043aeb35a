"""Pass criteria of a run, judged on its log (never the controller's belief).

Every number comes from ``log.npz`` arrays (:mod:`flatslip.core.analysis.metrics`): flight
phases from the simulator's contact flags, their mean forward CoM speed (along the commanded
heading) and apex (above the ground under the CoM, from ``terrain_json``) from the simulated
CoM, the command from ``cmd_vx`` (and the scenario's lateral, yaw-rate and heading commands),
the pushes from ``pushes``. Every scenario, built-in or a user's TOML file, is judged on:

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
  on, up to the next push, every flight is within 0.05 m/s of its command (0.1 m/s with terrain)
  and 0.03 m of the commanded apex, and the stances from :data:`RECOVERY_TIME` after the push on alternate
  left/right. (The recovery itself may use any sequence of stances.)

On a scenario with a ``[terrain]`` the tracking tolerance is :data:`TERRAIN_SPEED_TOL`
(0.1 m/s, issue 16's target on uneven ground) instead of 0.05 m/s.

Built-in scenarios add the paper's figures (issue "closed-loop running"), when run straight
ahead (no lateral speed, yaw rate or heading given, e.g. by ``--yaw-rate``):

* ``fixed-speed``: over the last 5 s the flight-phase forward speed within 0.05 m/s of the
  command and the apex within 0.02 m on average; strictly alternating stances with flights
  between; lateral drift below 0.3 m; yaw drift below 0.2 rad.
* ``speed-steps``: nothing beyond the above: every flight from 1.0 s after each step within
  0.05 m/s of the new command (this replaced "one flight within 0.1 m/s within 1.5 s", which a
  single crossing satisfied).
* ``speed-ramp`` and ``speed-ramp-1.5``: over the last 2 s the flight-phase speed within
  0.08 m/s of the final command on average.

Lateral speed, yaw rate and heading commands (issue 16), for every scenario that gives one:

* the **forward speed** of the tracking criterion above is the flight's mean CoM velocity along
  the *commanded* heading e = (cos ψ, sin ψ, 0) (for the paper's runs, ψ = 0: v_x), and flights
  within :data:`COMMAND_SETTLE_TIME` of a heading step or a lateral-speed change are left to
  the heading and lateral criteria;
* **lateral speed** (``lateral_speed`` given): the lateral command is cut into holds as the
  speed is; in each, every flight that starts :data:`COMMAND_SETTLE_TIME` (1.5 s) or more
  after the hold began and ends in it has both components of its mean CoM velocity in the
  commanded heading frame (along e and along n = (-sin ψ, cos ψ, 0)) within
  :data:`SETTLED_SPEED_TOL` of the commands. The value is the larger component error;
* **heading** (``yaw_rate`` or ``heading`` given): the base yaw (from the simulator's
  ``base_quat``, unwrapped) within :data:`HEADING_TOL` (0.1 rad) of the commanded heading at
  every sample, except the first :data:`COMMAND_SETTLE_TIME` after each heading step (a step
  must be settled within it) and the first :data:`SETTLE_TIME` of the run. With a yaw rate the
  commanded heading is its integral and has no steps: the error counts from 1 s on;
* **turn** (``yaw_rate`` given): the base turned through the commanded angle, within
  :data:`HEADING_TOL`; a command that turns through 2π or more is a full circle.
* **path** (a commanded path without corners: no step of a step-interpolated heading or
  lateral speed, :func:`path_corners`): at every sample the CoM within :data:`PATH_TOL`
  horizontally of the commanded path, the commands integrated in the world from the CoM's
  start (:func:`~flatslip.core.analysis.metrics.path_offset`, as the top view draws it). The
  controller tracks velocities, not positions: the offset a corner leaves (the robot turns
  through a heading step at up to 1 rad/s and settles a lateral step in about a second, so it
  ends up parallel to the new line, not on it) stays for the rest of the run, so a path with
  corners is judged by the heading and lateral criteria alone (its offset is still reported,
  ``path_error_max_m`` in metrics.json).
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
#: Recovery tolerances: flight speed (m/s; the settled tolerance, :data:`TERRAIN_SPEED_TOL` on a
#: scenario with terrain) and apex (m). The speed's was 0.1 m/s, which called push-lateral
#: recovered 0.38 s after the push while its flights still swung between 0.52 and 0.69 m/s for
#: another second (velocity_height.png); at 0.05 m/s it reads 1.25 s, what the plot shows, and
#: every built-in push scenario still recovers within RECOVERY_TIME on MuJoCo and PyBullet
#: (0.63-1.25 s).
RECOVERY_SPEED_TOL: float = SETTLED_SPEED_TOL
RECOVERY_APEX_TOL: float = 0.03
#: Time after a lateral-speed change or a heading step before tracking is judged, s (issue 16).
COMMAND_SETTLE_TIME: float = 1.5
#: Largest |base yaw - commanded heading|, rad, once settled (issue 16).
HEADING_TOL: float = 0.1
#: Largest horizontal distance of the CoM from a commanded path without corners, m (issue 16).
#: Measured on turn-circle and examples/scenarios/circle.toml (14.5 s): 0.070 m on MuJoCo,
#: 0.075 m on PyBullet (a 4 cm sway over the first stance foot, then a circle of the commanded
#: radius around a centre ~5 cm off: the offset drifts from -3 to +7 cm over the lap, as the top
#: view shows); 0.09 m is that worst with 15 mm (20 %) to spare, so a larger drift fails.
PATH_TOL: float = 0.09


def command_arrays(scenario, t) -> dict[str, np.ndarray]:
    """The scenario's commands at the log times ``t`` (s, (T,)): ``speed`` and ``lateral``
    (m/s), ``heading`` (rad, not wrapped), each (T,)."""
    cmds = [scenario.command(float(x)) for x in np.asarray(t, float)]
    return {"speed": np.array([c.speed for c in cmds], float),
            "lateral": np.array([c.lateral_speed for c in cmds], float),
            "heading": np.array([c.heading for c in cmds], float)}


def scenario_command(scenario, t) -> dict[str, np.ndarray] | None:
    """:func:`command_arrays` for a scenario with a lateral speed, a yaw rate or a heading;
    None for straight running along +x (what :mod:`~flatslip.core.analysis.metrics` assumes
    without a command: the log's ``cmd_vx``)."""
    return command_arrays(scenario, t) if scenario.lateral_speed is not None or _turns(scenario) else None


def base_yaw(log) -> np.ndarray:
    """The simulator's base yaw (Z-Y-X), unwrapped, rad, (T,)."""
    q = np.asarray(log["base_quat"], float)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.unwrap(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def flight_components(log, phases, heading: np.ndarray) -> list[tuple[float, float]]:
    """Per flight, the mean CoM velocity along the commanded heading and across it, m/s."""
    t = np.asarray(log["t"], float)
    v = np.asarray(log["com_vel"], float)
    fwd = v[:, 0] * np.cos(heading) + v[:, 1] * np.sin(heading)
    lat = -v[:, 0] * np.sin(heading) + v[:, 1] * np.cos(heading)
    out = []
    for p in phases:
        sel = (t >= p.t_start) & (t <= p.t_end)
        out.append((float(fwd[sel].mean()), float(lat[sel].mean())))
    return out


def _turns(scenario) -> bool:
    return scenario.yaw_rate is not None or scenario.heading is not None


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


def _tracking(scenario, phases, push_times: list[float], t_end: float, forward=None) -> list[Criterion]:
    out = []
    tol = TERRAIN_SPEED_TOL if getattr(scenario, "terrain", None) is not None else SETTLED_SPEED_TOL
    speed = {id(p): f for p, f in zip(phases, forward)} if forward is not None else {}
    steps = scenario.heading.change_times() if scenario.heading is not None else []
    if scenario.lateral_speed is not None:
        steps = steps + scenario.lateral_speed.change_times()
    for a, b, v in holds(scenario.speed, min(scenario.duration, t_end + 1e-9)):
        judged = [p for p in phases if p.t_start >= a + SETTLE_TIME and p.t_end <= b
                  and not any(tp <= p.t_end and p.t_start < tp + RECOVERY_TIME for tp in push_times)
                  and not any(ts <= p.t_end and p.t_start < ts + COMMAND_SETTLE_TIME for ts in steps)]
        if not judged:
            continue
        worst = max(abs(speed.get(id(p), p.mean_vx) - v) for p in judged)
        # Say which flights were left out: with a push, "from 1.0 s" alone read as if the
        # recovery's slow flights had been judged (and passed) too.
        left_out = [f"within {RECOVERY_TIME:g} s of a push"] if any(a <= tp < b for tp in push_times) else []
        if any(a <= ts < b for ts in steps):
            left_out.append(f"within {COMMAND_SETTLE_TIME:g} s of a heading or lateral command change")
        but = f"; not those {' or '.join(left_out)}, judged by their own criteria" if left_out else ""
        out.append(Criterion(f"every flight from {a + SETTLE_TIME:.1f} s to {b:.1f} s within "
                             f"{tol} m/s of {v:.2f} m/s ({len(judged)} flights{but})",
                             bool(worst <= tol), _num(worst), f"<= {tol} m/s"))
    return out


def _recovery(scenario, log, phases, pushes: np.ndarray, t_end: float) -> list[Criterion]:
    out = []
    st = M.stances(log)
    times = [float(r[0]) for r in pushes]
    tol = TERRAIN_SPEED_TOL if getattr(scenario, "terrain", None) is not None else RECOVERY_SPEED_TOL
    for i, tp in enumerate(times):
        t_next = times[i + 1] if i + 1 < len(times) else t_end + 1.0
        window = [p for p in phases if p.t_start >= tp and p.t_end < t_next]
        dt = M.recovery_time(window, tp, scenario.apex, tol, RECOVERY_APEX_TOL)
        ok = dt <= RECOVERY_TIME
        if ok:
            # Issue 13: "from 3 s after the push: alternating stances"; before that the recovery
            # may use any sequence of stances (two on one foot instead of a crossover step,
            # often while the flight speed is already back within tolerance).
            t_alt = tp + RECOVERY_TIME
            ok = M.alternates([s for s in st if t_alt <= s.t_start < t_next])
        out.append(Criterion(f"recovered after impulse at {tp:.2f} s (speed within {tol:g} m/s, "
                             f"apex within {RECOVERY_APEX_TOL} m, alternating stances)", bool(ok), _num(dt),
                             f"<= {RECOVERY_TIME:g} s"))
    return out


def evaluate(scenario, log: dict, fell: bool) -> list[Criterion]:
    """The criteria of ``scenario`` (a :class:`~flatslip.core.runtime.scenarios.Scenario`) on
    ``log`` (module docstring)."""
    out = [Criterion("no fall", not fell, bool(fell), "fell == false")]
    t = np.asarray(log["t"], float)
    t_end = float(t[-1]) if t.size else 0.0
    pushes = np.asarray(log.get("pushes", np.zeros((0, 4))), float).reshape(-1, 4)
    n_planned = len(scenario.pushes)
    commanded = None
    forward = None
    if scenario.lateral_speed is not None or _turns(scenario):
        commanded = command_arrays(scenario, t)
    # In the commanded heading frame (the recovery criterion's speeds too), apex above the ground.
    phases = M.flight_phases(log, command=commanded)
    if commanded is not None:
        components = flight_components(log, phases, commanded["heading"])
        forward = [c[0] for c in components]
    tracking = _tracking(scenario, phases, [float(r[0]) for r in pushes], t_end, forward)
    out += tracking
    if commanded is not None:
        out += _command_criteria(scenario, log, phases, components, commanded, t_end)
    if not tracking and not n_planned:
        out.append(Criterion("settled flights to judge", False, 0,
                             f">= 1 flight {SETTLE_TIME} s after a command change (the run is too short)"))
    if n_planned:
        out.append(Criterion("impulses applied", bool(len(pushes) >= n_planned), int(len(pushes)),
                             f"== {n_planned} (the scenario's pushes)"))
        out += _recovery(scenario, log, phases, pushes, t_end)
    # The built-ins' figure checks are those of straight running along +x; a built-in given a
    # lateral speed, a yaw rate or a heading (``--yaw-rate`` on fixed-speed) is judged by the
    # command criteria above instead.
    name = scenario.name if commanded is None else None
    if name == "fixed-speed":
        last = M.in_window(phases, t_end - 5.0, t_end)
        ev = M.speed_error(last)
        ea = M.apex_error(last, scenario.apex)
        st = M.stances(log)
        flights_between = len(phases) >= len(st) - 1
        pos = np.asarray(log["com_pos"], float)
        lateral = float(np.max(np.abs(pos[:, 1] - pos[0, 1]))) if t.size else float("nan")
        yaw = M.yaw_drift(log)  # the metric (max_yaw_drift_rad), without the other metrics' passes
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


def _command_criteria(scenario, log, phases, components, commanded, t_end: float) -> list[Criterion]:
    """Lateral speed, heading and turn (module docstring)."""
    out = []
    t = np.asarray(log["t"], float)
    if scenario.lateral_speed is not None:
        duration = min(scenario.duration, t_end + 1e-9)
        for a, b, v in holds(scenario.lateral_speed, duration):
            judged = [(p, c) for p, c in zip(phases, components)
                      if p.t_start >= a + COMMAND_SETTLE_TIME and p.t_end <= b]
            if not judged:
                continue
            worst = max(max(abs(c[0] - scenario.speed(p.t_mid)), abs(c[1] - v)) for p, c in judged)
            out.append(Criterion(f"every flight from {a + COMMAND_SETTLE_TIME:.1f} s to {b:.1f} s within "
                                 f"{SETTLED_SPEED_TOL} m/s of the forward and the {v:+.2f} m/s lateral command "
                                 f"({len(judged)} flights)", bool(worst <= SETTLED_SPEED_TOL), _num(worst),
                                 f"<= {SETTLED_SPEED_TOL} m/s"))
    if _turns(scenario) and "base_quat" in log and t.size:
        yaw = base_yaw(log)
        err = yaw - commanded["heading"]
        # The unwrapped yaw starts in (-π, π]; a commanded heading may start a turn away.
        err -= 2.0 * np.pi * np.round(err[0] / (2.0 * np.pi))
        judged = t >= SETTLE_TIME
        steps = scenario.heading.change_times() if scenario.heading is not None else []
        for ts in steps:
            judged &= ~((t >= ts) & (t < ts + COMMAND_SETTLE_TIME))
        if judged.any():
            worst = float(np.max(np.abs(err[judged])))
            where = (f"settled {COMMAND_SETTLE_TIME} s after each of {len(steps)} heading steps" if steps
                     else f"from {SETTLE_TIME:g} s")
            out.append(Criterion(f"heading error, {where}", bool(worst < HEADING_TOL), _num(worst),
                                 f"< {HEADING_TOL} rad"))
        if scenario.yaw_rate is not None:
            turned_cmd = float(commanded["heading"][-1] - commanded["heading"][0])
            turned = float(yaw[-1] - yaw[0])
            circle = " (a full circle)" if abs(turned_cmd) >= 2.0 * np.pi else ""
            out.append(Criterion(f"turned through the commanded {turned_cmd:.2f} rad{circle}",
                                 bool(abs(turned - turned_cmd) < HEADING_TOL), _num(turned), f"{turned_cmd:.2f} ± "
                                 f"{HEADING_TOL} rad"))
    if t.size and not path_corners(scenario):
        d = M.path_offset(log, commanded)
        worst = float(np.max(np.abs(d)))
        out.append(Criterion("distance from the commanded path", bool(worst < PATH_TOL), _num(worst),
                             f"< {PATH_TOL} m"))
    return out


def path_corners(scenario) -> list[float]:
    """Times, s, at which the commanded path turns a corner: steps of a step-interpolated
    heading or lateral-speed schedule (module docstring, "path")."""
    out = []
    for schedule in (scenario.heading, scenario.lateral_speed):
        if schedule is not None and schedule.interpolation == "step":
            out += schedule.change_times()
    return sorted(out)


def passed(criteria: list[Criterion]) -> bool:
    """True when every criterion held."""
    return all(c.passed for c in criteria)
