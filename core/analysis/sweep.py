"""Robustness sweeps: many independent closed-loop runs of one scenario under perturbations.

``flatslip sweep`` runs a scenario (built-in name or TOML file, default ``fixed-speed``) once
per point of a grid, or of a seeded random sample, of perturbations, for every plugin stack and
backend listed, and reports how much the controller survives.

Command
-------
::

    flatslip sweep [--scenario fixed-speed] [--duration 3] [--speed V] [--apex Z]
                   --vary NAME=VALUES [NAME=VALUES ...]   (repeatable)
                   [--sample N] [--seed S]
                   [--backend mujoco pybullet] [--wbc tsc_qp placo_dynamics] [--mpc ...]
                   [--stance-planner ...] [--foothold-planner ...] [--estimator ...]
                   [--executor fork|process|dask|serial] [--jobs N] [--address tcp://HOST:PORT]
                   [--out DIR] [--max-runs N] [--report-only] [--no-plots] [--quiet]

Example (impulse direction x phase on MuJoCo, 4 workers)::

    flatslip sweep --scenario fixed-speed --duration 4 --out runs/sweep \\
        --vary impulse=2:10:5 direction=all phase=stance,flight phase_fraction=0.25,0.5,0.75

Perturbations (``--vary NAME=VALUES``)
--------------------------------------
====================  ==========================================================  ==============
name                  meaning                                                      valid values
====================  ==========================================================  ==============
``impulse``           magnitude of one base impulse, N·s (replaces the scenario's   > 0, <= 100
                      own pushes when swept)
``direction``         ``forward`` (+x), ``backward`` (-x), ``left`` (+y),          names, ``all``
                      ``right`` (-y), ``down`` (-z), ``up`` (+z), world frame
``phase``             gait phase the impulse lands in: ``stance``, ``flight``        names
                      (by the controller's phase) or ``any`` (at ``push_time``)
``phase_fraction``    fraction of that phase at which it lands (not with            [0, 1)
                      ``phase=any``)
``push_time``         earliest time of the impulse, s (default 1.2)                [0, duration)
``friction``          ground friction coefficient μ (default: the model's)          (0, 5]
``payload``           mass added to the base at its origin, kg (default 0)          [-40, 40]
``sensor_noise``      scale of :meth:`flatslip.core.runtime.sensors.SensorNoise.default`    [0, 100]
                      (default 1, as ``flatslip run``; 0: noise-free sensors)
``state_noise``       scale of the noise added to the estimated state (0: none)     [0, 100]
``delay``             actuation delay, s (rounded to control ticks; default 0)      [0, 0.1]
``seed``              seed of the run's noise (default ``--seed``)                  integers >= 0
``step_height``       terrain (issue 16): steps of +h and -h alternating every      (0, 0.5]
                      metre from x = 1 m, m (replaces the scenario's terrain)
``roughness``         terrain: rough cells of ±amplitude (0.2 m, seed ``--seed``)   (0, 0.5]
                      from x = 0.5 m, m
``slope``             terrain: a ramp of this angle up for 2 m from x = 1 m, 1 m     (0, 30]
                      level, the same angle down, deg
``lateral_speed``     constant lateral speed command, m/s (replaces the scenario's) [-0.5, 0.5]
``yaw_rate``          constant yaw rate command, rad/s (replaces the scenario's     [-1, 1]
                      yaw rate or heading)
``terrain_provider``  the ``terrain`` plugin, what the planners know of the        ``none``,
                      ground: ``none`` (blind, the default) or ``map`` (the          ``map``, any
                      scenario's or the swept terrain)                               registered
====================  ==========================================================  ==============

The terrain axes combine into one ``[terrain]`` (:func:`build_terrain`); a run with none of
them keeps the scenario's own terrain. ``terrain_provider`` crossed with them compares blind
and informed runs over the same ground (``--vary step_height=0.03,0.08 terrain_provider=none,map``).

``VALUES`` is a comma-separated list (``2,4,6``, ``stance,flight``) or ``LO:HI:N``, N evenly
spaced values from LO to HI inclusive. With ``--sample N`` (random mode) the sweep draws N
points with ``numpy.random.default_rng(--seed)``: an axis given as ``LO:HI`` is drawn
uniformly in [LO, HI] (integers for ``seed``), a list or ``LO:HI:N`` uniformly among its
values. The same points are run on every stack and backend, so they can be compared run by run.
Axes not varied keep their defaults. When any push axis is varied, ``impulse`` must be; the
others default to ``direction=all``, ``phase=flight``, ``phase_fraction=0.5``,
``push_time=1.2``.

Outputs (in ``--out``)
----------------------
* ``results.jsonl``: one JSON object per finished run, appended atomically (one ``write`` of a
  whole line, then ``fsync``) as each run finishes, keyed by ``run_id``: the first 16 hex
  digits of the SHA-256 of the run's full definition (scenario, backend, plugin stack,
  perturbation values, seed). A sweep that is interrupted and restarted with the same
  ``--out`` skips the runs already stored; a torn last line (a kill mid-write) is ignored and
  that run is run again.
* ``sweep.json``: the sweep's definition and its run ids.
* ``runs.csv``: one row per run of this sweep (parameters and outcome).
* ``survival.csv``: survival rate per stack and backend, overall and per value of each varied
  axis.
* ``recoverable_impulse.csv``: the largest recoverable impulse per stack, backend, direction,
  phase (and fraction of the phase, and the other varied conditions).
* ``summary.json``: all of the tables above, the definitions below, and ``notes`` (for example
  a varied axis that changed no run's log: the stack does not see that perturbation).
* ``recoverable_impulse.png`` (direction x phase, colour: largest recoverable impulse),
  ``recoverable_impulse_by_fraction.png`` (direction x phase and fraction),
  ``survival_impulse.png`` (per direction: survival over magnitude x phase and fraction),
  ``survival_axes.png`` (survival against each other varied axis).

Definitions
-----------
* A run **survives** when it completes its duration without a fall (flatslip's fall: CoM below
  0.2 m, base tilt above 45° or a non-foot body on the ground) and without an error.
* **Largest recoverable impulse** of a cell (stack, backend, direction, phase, and either one
  fraction and set of other conditions, or all of them pooled): with the cell's tested
  magnitudes sorted, m_1 < ... < m_K, it is the largest m_k such that every run of the cell at
  every magnitude m_j <= m_k survived; 0 when a run at m_1 failed. The true threshold lies in
  [m_k, m_(k+1)) (``first_failure_Ns`` is m_(k+1); none when all survived). ``non_monotone``
  marks a cell where some magnitude above the first failure survived again. A run whose
  push never landed (its phase did not come before the end) and that survived is not an
  impulse test and is left out of the cells (counted in ``pushes_not_applied``).

Executors: ``fork`` (the default on POSIX) runs the trajectory shared by the runs that differ
only in their push once and forks a process per run at its push (:func:`execute_group`); the
records equal ``process``'s (every run from its start, in a fresh process) bit for bit.
``dask`` and ``serial``: see :func:`iter_results`.

Exit status: 0 the sweep is complete (falls are results, not failures); 1 incomplete
(``--max-runs``; rerun to finish); 2 bad input (nothing run); 3 the executor failed (the runs
finished so far are stored); 130 interrupted by SIGINT or SIGTERM (the finished runs are
stored; rerun to finish).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import inspect
import io
import itertools
import json
import math
import os
import signal
import socket
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.outputs import atomic_write_text, pyplot, to_jsonable
from flatslip.core.types import COMMAND_LATERAL_SPEED_RANGE, COMMAND_YAW_RATE_RANGE

#: Version of the run definition hashed into run ids; bump when a parameter's meaning changes.
RUN_FORMAT = 1

#: Unit vectors of the impulse directions, world frame (x forward, y left, z up).
DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "forward": (1.0, 0.0, 0.0),
    "backward": (-1.0, 0.0, 0.0),
    "left": (0.0, 1.0, 0.0),
    "right": (0.0, -1.0, 0.0),
    "down": (0.0, 0.0, -1.0),
    "up": (0.0, 0.0, 1.0),
}
PHASES: tuple[str, ...] = ("stance", "flight", "any")

#: Plugin kinds of a stack (the backend is swept separately).
STACK_KINDS: tuple[str, ...] = ("stance_planner", "foothold_planner", "mpc", "wbc", "estimator")

#: Fields of a result record that depend on the machine, not on the run.
VOLATILE_FIELDS: frozenset[str] = frozenset({"wall_time_s", "host", "pid"})


@dataclass(frozen=True)
class Axis:
    """One perturbation that a sweep can vary.

    Attributes:
        name: ``--vary`` name.
        kind: ``"float"``, ``"int"`` or ``"choice"``.
        unit: SI unit (or ``""``).
        low, high: Valid range of a number (inclusive unless ``low_open``/``high_open``).
        choices: Valid names of a ``choice`` axis.
        default: Value when the axis is not varied.
        push: True for the axes that define the swept impulse.
        component: For a ``choice`` axis that names a plugin: its layer kind. Any registered
            name of that kind is valid (``choices`` lists the built-in ones, for the help).
    """

    name: str
    kind: str
    unit: str = ""
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    default: object = None
    push: bool = False
    help: str = ""
    component: str = ""

    def valid(self) -> str:
        """The valid values, for error messages."""
        if self.kind == "choice" and self.component:
            return ", ".join(self.choices) + f" or another registered {self.component} plugin"
        if self.kind == "choice":
            return ", ".join(self.choices) + (" (or all)" if self.name == "direction" else "")
        lo = "(" if self.low_open else "["
        hi = ")" if self.high_open else "]"
        if self.kind == "int":
            return f"integers in {lo}{int(self.low)}, {int(self.high)}{hi}"
        return f"numbers in {lo}{self.low:g}, {self.high:g}{hi}" + (f" {self.unit}" if self.unit else "")

    def check(self, value, where: str = "") -> object:
        """``value`` converted to this axis' type, or :class:`InvalidInputError`."""
        prefix = f"{where}: " if where else ""
        if self.kind == "choice" and self.component:
            from flatslip.core.errors import did_you_mean
            from flatslip.core.registry import get_registry

            names = get_registry().names(self.component)
            if value not in names:
                raise InvalidInputError(f"{prefix}{self.name}={value!r} is not a registered {self.component} "
                                        f"plugin{did_you_mean(str(value), names)}; valid: {', '.join(names)}")
            return value
        if self.kind == "choice":
            if value not in self.choices:
                raise InvalidInputError(f"{prefix}{self.name}={value!r} is not valid; valid: {self.valid()}")
            return value
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise InvalidInputError(f"{prefix}{self.name}={value!r} is not a number; valid: {self.valid()}") from None
        if not math.isfinite(number):
            raise InvalidInputError(f"{prefix}{self.name}={value!r} is not finite; valid: {self.valid()}")
        if self.kind == "int":
            if number != int(number):
                raise InvalidInputError(f"{prefix}{self.name}={value!r} is not an integer; valid: {self.valid()}")
            number = int(number)
        below = number <= self.low if self.low_open else number < self.low
        above = number >= self.high if self.high_open else number > self.high
        if below or above:
            raise InvalidInputError(f"{prefix}{self.name}={value!r} is out of range; valid: {self.valid()}")
        return number if self.kind == "int" else _clean_float(number)


#: The axes that set a command of the scenario (:meth:`~flatslip.core.runtime.scenarios.Scenario.with_overrides`).
COMMAND_AXES: tuple[str, ...] = ("lateral_speed", "yaw_rate")

AXES: dict[str, Axis] = {a.name: a for a in (
    Axis("impulse", "float", "N·s", 0.0, 100.0, low_open=True, push=True, help="base impulse magnitude"),
    Axis("direction", "choice", choices=tuple(DIRECTIONS), default="all", push=True, help="impulse direction"),
    Axis("phase", "choice", choices=PHASES, default="flight", push=True, help="gait phase the impulse lands in"),
    Axis("phase_fraction", "float", "", 0.0, 1.0, high_open=True, default=0.5, push=True,
         help="fraction of the phase at which the impulse lands"),
    Axis("push_time", "float", "s", 0.0, 3600.0, default=1.2, push=True, help="earliest impulse time"),
    Axis("friction", "float", "", 0.0, 5.0, low_open=True, default=None, help="ground friction coefficient"),
    Axis("payload", "float", "kg", -40.0, 40.0, default=0.0,
         help="mass added to the base (negative: a lighter base; the backend bounds it)"),
    Axis("sensor_noise", "float", "", 0.0, 100.0, default=1.0,
         help="scale of SensorNoise.default() (1: the noise flatslip run applies)"),
    Axis("state_noise", "float", "", 0.0, 100.0, default=0.0, help="scale of the estimated-state noise"),
    Axis("delay", "float", "s", 0.0, 0.1, default=0.0, help="actuation delay"),
    Axis("seed", "int", "", 0, 2**31 - 1, default=None, help="seed of the run's noise"),
    Axis("step_height", "float", "m", 0.0, 0.5, low_open=True, default=None, help="terrain: alternating step height"),
    Axis("roughness", "float", "m", 0.0, 0.5, low_open=True, default=None, help="terrain: rough-cell amplitude"),
    Axis("slope", "float", "deg", 0.0, 30.0, low_open=True, default=None, help="terrain: hill slope angle"),
    Axis("lateral_speed", "float", "m/s", *COMMAND_LATERAL_SPEED_RANGE, default=None,
         help="constant lateral speed command (replaces the scenario's)"),
    Axis("yaw_rate", "float", "rad/s", *COMMAND_YAW_RATE_RANGE, default=None,
         help="constant yaw rate command (replaces the scenario's yaw rate or heading)"),
    Axis("terrain_provider", "choice", choices=("none", "map"), default=None, component="terrain",
         help="terrain plugin: what the planners know of the ground (none: blind)"),
)}

#: The terrain axes (:func:`build_terrain`); left out of a run's id when not set, so that the
#: ids of runs on the scenario's own ground did not change when they were added.
TERRAIN_AXES: tuple[str, ...] = ("step_height", "roughness", "slope")
#: Axes that choose a plugin of the run's stack (axis name -> layer kind); like the terrain
#: axes, in a run's id only when set.
COMPONENT_AXES: dict[str, str] = {"terrain_provider": "terrain"}

#: Largest number of runs a sweep may define (a typo in a grid should not queue a million runs).
MAX_RUNS = 200_000


def _clean_float(v: float) -> float:
    """``v`` rounded to 12 significant digits, so 0.1*3 and 0.3 give the same run id."""
    return float(f"{float(v):.12g}")


# --------------------------------------------------------------------------------------------
# Sweep definition
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Range:
    """A continuous range [low, high] of a random sweep (``--vary NAME=LO:HI`` with ``--sample``)."""

    low: float
    high: float


def parse_vary(items: Iterable[str], random: bool = False) -> dict[str, list | Range]:
    """``--vary`` arguments (``NAME=VALUES``) as axis name -> list of values (or a :class:`Range`).

    Raises:
        InvalidInputError: Unknown name (the message lists the valid ones), a value out of the
            axis' range, an empty or duplicated list, a bad ``LO:HI:N``, or a name given twice.
    """
    axes: dict[str, list | Range] = {}
    for item in items:
        if "=" not in item:
            raise InvalidInputError(f"--vary {item!r}: expected NAME=VALUES, e.g. impulse=2,4,6 or impulse=2:10:5; "
                                    f"valid names: {', '.join(AXES)}")
        name, text = (s.strip() for s in item.split("=", 1))
        if name not in AXES:
            raise InvalidInputError(f"--vary: unknown perturbation {name!r}; valid: {', '.join(AXES)}")
        if name in axes:
            raise InvalidInputError(f"--vary: {name!r} is given twice")
        axes[name] = parse_values(AXES[name], text, random)
    return axes


def parse_values(axis: Axis, text: str, random: bool = False) -> list | Range:
    """The values of one axis from ``a,b,c``, ``LO:HI:N`` or (random mode) ``LO:HI``."""
    where = f"--vary {axis.name}={text}"
    if not text:
        raise InvalidInputError(f"{where}: no values; valid: {axis.valid()}")
    if axis.kind == "choice":
        if axis.name == "direction" and text == "all":
            return list(DIRECTIONS)
        values = [v.strip() for v in text.split(",")]
        values = [axis.check(v, where) for v in values]
    elif ":" in text:
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise InvalidInputError(f"{where}: a range is LO:HI:N (N values) or, with --sample, LO:HI")
        lo, hi = (axis.check(p, where) for p in parts[:2])
        if not hi > lo:
            raise InvalidInputError(f"{where}: HI must be greater than LO in LO:HI[:N]")
        if len(parts) == 2:
            if not random:
                raise InvalidInputError(f"{where}: a grid needs LO:HI:N (N values); LO:HI is for --sample")
            return Range(float(lo), float(hi))
        try:
            n = int(parts[2])
        except ValueError:
            raise InvalidInputError(f"{where}: N in LO:HI:N must be an integer >= 2, got {parts[2]!r}") from None
        if n < 2:
            raise InvalidInputError(f"{where}: N in LO:HI:N must be an integer >= 2, got {n}")
        values = [axis.check(v, where) for v in np.linspace(float(lo), float(hi), n)]
    else:
        values = [axis.check(v.strip(), where) for v in text.split(",")]
    if len(set(values)) != len(values):
        raise InvalidInputError(f"{where}: values repeat ({values}); give each value once")
    return values


@dataclass(frozen=True)
class SweepSpec:
    """A sweep: scenario, stacks, backends and the perturbation axes.

    Attributes:
        scenario: The :class:`flatslip.core.runtime.scenarios.Scenario` every run starts from.
        stacks: Plugin names per stack (kind -> name for :data:`STACK_KINDS`).
        backends: Backend names.
        axes: Axis name -> list of values (grid, or random choice) or :class:`Range` (random).
        samples: None for the full grid, else the number of random points.
        seed: Seed of the random sample, and of every run's noise unless ``seed`` is varied.
        options: Plugin option sets, ``({kind: {option: value}}, ...)``: every run of every
            stack once per set (the plugin-option axes, ``--vary KIND.OPTION=VALUES``, always a
            grid; ``({},)``: the components' defaults). Part of each run's stack label.
    """

    scenario: object
    stacks: tuple[dict, ...]
    backends: tuple[str, ...]
    axes: dict = field(default_factory=dict)
    samples: int | None = None
    seed: int = 0
    options: tuple = ({},)

    def __post_init__(self) -> None:
        if not self.backends:
            raise InvalidInputError("sweep: at least one backend is needed")
        if not self.stacks:
            raise InvalidInputError("sweep: at least one plugin stack is needed")
        if self.samples is not None and (isinstance(self.samples, bool) or not isinstance(self.samples, int)
                                         or self.samples < 1):
            raise InvalidInputError(f"--sample must be a whole number of runs >= 1, got {self.samples!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InvalidInputError(f"--seed must be an integer >= 0, got {self.seed!r}")
        if not self.options:
            raise InvalidInputError("sweep: options must hold at least one option set ({} for the defaults)")
        if not self.axes and len(self.options) < 2:
            raise InvalidInputError("sweep: nothing to vary; give --vary NAME=VALUES, e.g. --vary impulse=2:8:4 "
                                    f"direction=all phase=stance,flight (names: {', '.join(AXES)}), or a plugin option "
                                    f"with several values, e.g. --vary wbc.com_kp=60,80,100")
        for name, values in self.axes.items():
            if name not in AXES:
                raise InvalidInputError(f"sweep: unknown perturbation {name!r}; valid: {', '.join(AXES)}")
            if isinstance(values, Range) and self.samples is None:
                raise InvalidInputError(f"sweep: {name} is a range LO:HI, which needs --sample N; "
                                        "give a list or LO:HI:N for a grid")
        pushed = [n for n in self.axes if AXES[n].push]
        if pushed and "impulse" not in self.axes:
            raise InvalidInputError(f"sweep: {', '.join(pushed)} varied without impulse; add --vary impulse=VALUES (N·s)")
        if "phase_fraction" in self.axes and "any" in self.axes.get("phase", ()):
            # A push with phase "any" lands at push_time, whatever the fraction: those runs would
            # differ in nothing but their id.
            raise InvalidInputError("sweep: phase_fraction has no effect with phase=any (that push lands at "
                                    "push_time); vary phase_fraction with phase=stance and/or flight")
        duration = self.scenario.duration
        pt = self.axes.get("push_time", [AXES["push_time"].default] if "impulse" in self.axes else [])
        pt_values = [pt.low, pt.high] if isinstance(pt, Range) else pt
        for v in pt_values:
            if v >= duration:
                raise InvalidInputError(f"sweep: push_time={v} s is not before the end of the scenario "
                                        f"({duration} s); valid: [0, {duration})")

    def axis_values(self) -> dict[str, list | Range]:
        """Every varied axis with its values, the push defaults filled in, in :data:`AXES` order."""
        out = {}
        for name, axis in AXES.items():
            if name in self.axes:
                out[name] = self.axes[name]
            elif axis.push and "impulse" in self.axes:
                out[name] = list(DIRECTIONS) if name == "direction" else [axis.default]
        return out

    def points(self) -> list[dict]:
        """The perturbation points (axis name -> value, every axis of :data:`AXES` present)."""
        axes = self.axis_values()
        defaults = {n: (self.seed if n == "seed" else (None if a.push else a.default)) for n, a in AXES.items()}
        if self.samples is None:
            names = list(axes)
            count = math.prod(len(v) for v in axes.values())
            if count * len(self.stacks) * len(self.backends) > MAX_RUNS:
                raise InvalidInputError(f"sweep: the grid has {count * len(self.stacks) * len(self.backends)} runs, "
                                        f"more than {MAX_RUNS}; use fewer values or --sample N")
            return [{**defaults, **dict(zip(names, combo))} for combo in itertools.product(*axes.values())]
        if self.samples * len(self.stacks) * len(self.backends) > MAX_RUNS:
            raise InvalidInputError(f"sweep: --sample {self.samples} gives more than {MAX_RUNS} runs")
        rng = np.random.default_rng(self.seed)
        points = []
        for _ in range(self.samples):
            point = dict(defaults)
            for name, values in axes.items():
                axis = AXES[name]
                if isinstance(values, Range):
                    if axis.kind == "int":
                        point[name] = int(rng.integers(int(values.low), int(values.high) + 1))
                    else:
                        # 6 significant digits: readable tables, same run ids on every machine.
                        v = float(f"{rng.uniform(values.low, values.high):.6g}")
                        point[name] = axis.check(min(max(v, values.low), values.high))
                else:
                    point[name] = values[int(rng.integers(len(values)))]
            points.append(point)
        return points

    def runs(self) -> list[dict]:
        """Every run of the sweep as a picklable dict (see :func:`make_run`), in a stable order.

        A point drawn twice by a random sample is one run (same definition, same id).
        """
        runs = {}
        for point in self.points():
            for stack in self.stacks:
                for options in self.options:
                    for backend in self.backends:
                        run = make_run(self.scenario, backend, stack, point, options)
                        runs.setdefault(run["run_id"], run)
        return list(runs.values())

    def as_dict(self) -> dict:
        """JSON-friendly description."""
        return {
            "scenario": self.scenario.as_dict(),
            "stacks": [dict(s) for s in self.stacks],
            "options": [{k: dict(v) for k, v in o.items()} for o in self.options],
            "backends": list(self.backends),
            "axes": {n: ({"low": v.low, "high": v.high} if isinstance(v, Range) else list(v))
                     for n, v in self.axis_values().items()},
            "mode": "grid" if self.samples is None else "random",
            "samples": self.samples,
            "seed": self.seed,
        }


def stack_label(plugins: dict, options: dict | None = None) -> str:
    """Short name of a plugin stack: the kinds that differ from ``flatslip run``'s defaults, then
    the plugin options (``wbc.com_kp=80``)."""
    from flatslip.core.runtime.session import DEFAULTS

    diff = [f"{k}={plugins[k]}" for k in STACK_KINDS if plugins.get(k, DEFAULTS[k]) != DEFAULTS[k]]
    diff += [f"{k}.{o}={_option_text(v)}" for k, opts in sorted((options or {}).items())
             for o, v in sorted(opts.items())]
    return ",".join(diff) if diff else "reference"


def _option_text(value) -> str:
    return f"{value:g}" if isinstance(value, float) else (str(value).lower() if isinstance(value, bool) else str(value))


def make_run(scenario, backend: str, plugins: dict, params: dict, options: dict | None = None) -> dict:
    """One run: ``{"run_id", "scenario", "backend", "plugins", "options", "params"}``.

    ``run_id`` hashes the scenario's definition, backend, full plugin stack, the plugin options
    (only when there are any, so the ids of runs without options do not change) and every
    parameter, so the same run has the same id in every sweep and on every machine.
    """
    from flatslip.core.runtime.session import DEFAULTS

    plugins = {k: plugins.get(k, DEFAULTS[k]) for k in STACK_KINDS}
    params = {n: params.get(n) for n in AXES}
    options = {k: dict(v) for k, v in (options or {}).items() if v}
    # The terrain and command axes enter the id only when varied, so the ids of runs from before they
    # existed do not change.
    key_params = {n: v for n, v in params.items()
                  if not (n in (*TERRAIN_AXES, *COMMAND_AXES, *COMPONENT_AXES) and v is None)}
    key = {"format": RUN_FORMAT, "scenario": scenario.as_dict(), "backend": backend, "plugins": plugins,
           "params": key_params}
    if options:
        key["options"] = options
    run_id = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return {"run_id": run_id, "scenario": scenario, "backend": backend, "plugins": plugins, "options": options,
            "params": params}


def check_support(spec: SweepSpec) -> None:
    """Raise :class:`InvalidInputError` before running when this flatslip cannot apply a varied
    perturbation, or a plugin or backend name is unknown."""
    from flatslip.core.registry import accepted_option_names, check_options, get_registry
    from flatslip.core.runtime.session import run_scenario, validate_names

    for stack in spec.stacks:
        for backend in spec.backends:
            validate_names({**stack, "backend": backend})
        for options in spec.options:  # an unknown option or a wrong type: before anything runs
            for kind, opts in options.items():
                if kind not in STACK_KINDS:
                    raise InvalidInputError(f"sweep: option {kind}.…: the stacks' kinds are {', '.join(STACK_KINDS)}")
                info = get_registry().get(kind, stack[kind])
                check_options(info, opts)
                if opts and accepted_option_names(info.factory) is None:
                    # A factory taking **options checks them itself: build it once, before any run.
                    from flatslip.core.runtime.session import build_stack, load_model

                    kinds = ("stance_planner", "foothold_planner") if kind == "foothold_planner" else (kind,)
                    build_stack(stack, load_model(None), options=options, kinds=kinds)
    needs = [n for n in ("friction", "payload", "sensor_noise", "state_noise", "delay", "seed") if n in spec.axes]
    accepted = inspect.signature(run_scenario).parameters
    if needs and "perturbations" not in accepted:
        raise InvalidInputError(f"sweep: {', '.join(needs)} need run_scenario(perturbations=...), which this "
                                "flatslip does not have yet")
    if "sensor_noise" in spec.axes:
        try:
            from flatslip.core.runtime.sensors import SensorNoise  # noqa: F401
        except ImportError:
            raise InvalidInputError("sweep: sensor_noise needs flatslip.core.runtime.sensors.SensorNoise, which this "
                                    "flatslip does not have yet") from None
    if needs:  # every distinct perturbation is checked by the runner's own rules before anything runs
        seen = set()
        for point in spec.points():
            key = tuple(point[n] for n in needs)
            if key not in seen:
                seen.add(key)
                p = build_perturbations(point)
                if p is not None and hasattr(p, "validate"):
                    p.validate()


# --------------------------------------------------------------------------------------------
# One run (executed in a worker process or on a Dask worker)
# --------------------------------------------------------------------------------------------


def build_push(params: dict):
    """The swept :class:`~flatslip.core.runtime.runner.Push` of a run, or None when no impulse is swept."""
    from flatslip.core.runtime.runner import Push

    if params.get("impulse") is None:
        return None
    J = float(params["impulse"]) * np.asarray(DIRECTIONS[params["direction"]])
    phase = params["phase"]
    if phase == "any":
        return Push(float(params["push_time"]), J, in_flight=False)
    return Push(float(params["push_time"]), J, in_flight=(phase == "flight"), phase=phase,
                phase_fraction=float(params["phase_fraction"]))


def build_terrain(params: dict):
    """The :class:`~flatslip.core.terrain.TerrainSpec` of a run's terrain axes (module docstring),
    or None when none is set (the scenario's own terrain is kept)."""
    from flatslip.core.terrain import Rough, Slope, Step, TerrainSpec

    h, a, deg = (params.get(n) for n in TERRAIN_AXES)
    if h is None and a is None and deg is None:
        return None
    steps = tuple(Step(float(x), float(h) * (1.0 if k % 2 == 0 else -1.0))
                  for k, x in enumerate(np.arange(1.0, 21.0))) if h else ()
    slopes = (Slope(1.0, 2.0, math.radians(deg)), Slope(4.0, 2.0, -math.radians(deg))) if deg else ()
    rough = (Rough(0.5, 20.0, float(a), 0.2, 1.2, int(params.get("seed") or 0)),) if a else ()
    return TerrainSpec(steps=steps, slopes=slopes, rough=rough)


def build_perturbations(params: dict):
    """The :class:`~flatslip.core.runtime.runner.Perturbations` of a run (None when all are at default)."""
    from flatslip.core.runtime.runner import Perturbations

    noise = None
    if params.get("sensor_noise"):
        from flatslip.core.runtime.sensors import SensorNoise

        noise = SensorNoise.default().scaled(float(params["sensor_noise"]))
    p = Perturbations(friction=params.get("friction"), payload_mass=float(params.get("payload") or 0.0),
                      actuation_delay=float(params.get("delay") or 0.0), sensor_noise=noise,
                      sensor_seed=int(params.get("seed") or 0), state_noise=float(params.get("state_noise") or 0.0))
    return None if p == Perturbations(sensor_seed=p.sensor_seed) else p


def log_digest(log: dict) -> str:
    """SHA-256 of a run's log arrays (bitwise: equal digests mean identical trajectories)."""
    h = hashlib.sha256()
    for name in sorted(log):
        arr = np.ascontiguousarray(log[name])
        h.update(name.encode())
        h.update(str(arr.dtype).encode() + str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def _push_landing(log: dict) -> dict:
    """When and in which phase the swept push landed, read from the log (None if it did not)."""
    pushes = np.asarray(log.get("pushes", np.zeros((0, 4))))
    if not len(pushes) or not len(log["t"]):
        return {"push_applied_t": None, "push_phase_observed": None, "push_phase_elapsed_s": None,
                "push_fraction_realised": None}
    t_push = float(pushes[-1, 0])
    t, phase = np.asarray(log["t"]), np.asarray(log["phase"])
    i = int(np.clip(np.searchsorted(t, t_push - 1e-9), 0, len(t) - 1))
    start = i
    while start > 0 and (phase[start - 1] == 0) == (phase[i] == 0):
        start -= 1
    realised = None
    push_phase = np.asarray(log.get("push_phase", np.zeros((0, 2))))
    if len(push_phase) and np.isfinite(push_phase[-1, 1]):
        realised = _clean_float(float(push_phase[-1, 1]))
    return {"push_applied_t": t_push, "push_phase_observed": "flight" if phase[i] == 0 else "stance",
            "push_phase_elapsed_s": _clean_float(t_push - float(t[start])), "push_fraction_realised": realised}


def _prepare(run: dict) -> tuple:
    """What :func:`run_scenario` needs for ``run``: (scenario with the swept push, the push or
    None, component names, keyword arguments, the record's definition fields)."""
    from flatslip.core.runtime.session import run_scenario

    params = run["params"]
    scenario = run["scenario"]
    push = build_push(params)
    if push is not None:  # the swept impulse replaces the scenario's own pushes
        scenario = replace(scenario, pushes=(push,))
    terrain = build_terrain(params)
    if terrain is not None:  # the swept terrain replaces the scenario's own
        scenario = replace(scenario, terrain=terrain)
    # Swept commands replace the scenario's (as the CLI flags do).
    scenario = scenario.with_overrides(**{n: params.get(n) for n in COMMAND_AXES})
    names = {**run["plugins"], "backend": run["backend"]}
    names.update({kind: params[axis] for axis, kind in COMPONENT_AXES.items() if params.get(axis) is not None})
    kwargs = {}
    accepted = inspect.signature(run_scenario).parameters
    if "perturbations" in accepted:
        kwargs["perturbations"] = build_perturbations(params)
    if "seed" in accepted:
        kwargs["seed"] = int(params.get("seed") or 0)
    if "summary_only" in accepted:
        kwargs["summary_only"] = True  # a record keeps the summary: no estimation/path errors, criteria, timing
    options = run.get("options") or {}
    if options:
        kwargs["options"] = options
    record = {"run_id": run["run_id"], "stack": stack_label(run["plugins"], options), "backend": run["backend"],
              "plugins": run["plugins"], "params": params, **({"options": options} if options else {})}
    return scenario, push, names, kwargs, record


def _outcome(record: dict, status: int, metrics: dict, log: dict, pushed: bool) -> dict:
    """``record`` with a finished run's outcome (raises :class:`RunInterrupted` for an interrupted one)."""
    if status in (130, 143):  # the runner caught SIGINT/SIGTERM: not a result, do not store it
        raise RunInterrupted(f"run {record['run_id']} was interrupted")
    record.update({
        "status": int(status), "survived": status == 0, "fell": bool(metrics.get("fell")),
        "fall_time_s": metrics.get("fall_time_s"), "fall_reason": metrics.get("fall_reason"),
        "error": metrics.get("error"), "n_stances": metrics.get("n_stances"),
        "duration_s": metrics.get("duration_s"), "flight_vx_error_mps": metrics.get("flight_vx_error_mps"),
        "max_lateral_drift_m": metrics.get("max_lateral_drift_m"),
        **(_push_landing(log) if pushed else {}),
        "log_digest": log_digest(log),
    })
    return record


def _failed(record: dict, exc: BaseException) -> dict:
    record.update({"status": 3, "survived": False, "fell": False, "fall_time_s": None, "fall_reason": None,
                   "error": f"{type(exc).__name__}: {exc}", "log_digest": None})
    return record


def _finish(record: dict, wall0: float) -> dict:
    record.update({"wall_time_s": time.perf_counter() - wall0, "host": socket.gethostname(), "pid": os.getpid()})
    return to_jsonable(record, nonfinite_as_none=True)


def execute_run(run: dict) -> dict:
    """Run one sweep point and return its result record (never raises for a failed run).

    A record holds the run's definition (``run_id``, ``backend``, ``plugins``, ``params``,
    ``stack``), its outcome (``survived``, ``status``, ``fell``, ``fall_time_s``,
    ``fall_reason``, ``error``, ``n_stances``, ``duration_s``, ``flight_vx_error_mps``,
    ``max_lateral_drift_m``), where the push landed (``push_applied_t``,
    ``push_phase_observed``, ``push_phase_elapsed_s``, ``push_fraction_realised``: the fraction
    of the phase's estimated duration, from the runner), ``log_digest`` and the volatile
    ``wall_time_s``, ``host``, ``pid``.
    """
    from flatslip.core.runtime.session import run_scenario

    scenario, push, names, kwargs, record = _prepare(run)
    wall0 = time.perf_counter()
    try:
        status, metrics, log = run_scenario(scenario, names, out=None, plots=False, **kwargs)
        _outcome(record, status, metrics, log, push is not None)
    except InvalidInputError:
        raise  # bad input fails every run alike: stop the sweep rather than store it as results
    except Exception as exc:  # noqa: BLE001 - a run that cannot even start is a failed run, not a failed sweep
        _failed(record, exc)
    return _finish(record, wall0)


def trunk_key(run: dict) -> str:
    """The runs with equal keys follow one trajectory until their pushes land: everything of
    their definition but the push axes (and the push time, which a trunk does not need) is equal."""
    key = {"scenario": run["scenario"].as_dict(), "backend": run["backend"], "plugins": run["plugins"],
           "options": run.get("options") or {}, "params": {n: v for n, v in run["params"].items() if not AXES[n].push}}
    return json.dumps(key, sort_keys=True, default=str)


def group_by_trunk(runs: list[dict]) -> list[list[dict]]:
    """``runs`` in groups that share a trunk (:func:`trunk_key`), in first-appearance order; runs
    without a swept push are groups of one."""
    groups: dict[str, list[dict]] = {}
    for run in runs:
        key = trunk_key(run) if build_push(run["params"]) is not None else run["run_id"]
        groups.setdefault(key, []).append(run)
    return list(groups.values())


def execute_group(runs: list[dict], spool: str, branches: int = 1) -> int:
    """Run a group of runs that share a trunk (:func:`group_by_trunk`), forking at each push.

    The trunk is the runs' scenario without its push, run once. When a run's push is due, the
    process forks (:class:`~flatslip.core.runtime.runner.PushBranches`): the child applies that
    push, finishes the run exactly as :func:`execute_run` would have from the start (the same
    log, bit for bit: ``tests/test_sweep.py`` compares them), writes its record to
    ``spool/<run_id>.json`` and exits; at most ``branches`` children run at once while the trunk
    waits. Runs whose push never landed in the trunk (it fell or ended first) are then run
    afresh. Records are JSON files so that the caller can stream them as they appear.

    Returns the number of records written. POSIX only (``os.fork``).
    """
    # criteria and metrics: what every run imports after its loop (session's metrics), here,
    # once per trunk, not in each forked branch (30 ms of CPU a branch, 4 % of a 4 s run's).
    import flatslip.core.analysis.criteria  # noqa: F401
    import flatslip.core.analysis.metrics  # noqa: F401
    from flatslip.core.runtime.runner import PushBranches
    from flatslip.core.runtime.session import run_scenario

    spool_dir = Path(spool)
    prepared = [_prepare(run) for run in runs]
    pushes = tuple(p[1] for p in prepared)
    if len(runs) == 1 or any(p is None for p in pushes):
        for run in runs:
            _write_record(spool_dir, execute_run(run))
        return len(runs)
    trunk_scenario = replace(prepared[0][0], pushes=())
    children: dict[int, int] = {}  # pid -> run index
    forked: set[int] = set()
    branch: list[int] = []  # in a child: the index of its run
    wall0 = [time.perf_counter()]

    def reap() -> None:
        pid, _ = os.waitpid(-1, 0)
        i = children.pop(pid, None)
        if i is not None and not (spool_dir / f"{runs[i]['run_id']}.json").exists():
            forked.discard(i)  # a child that died without its record: run it afresh below

    def fork(i: int) -> bool:
        while len(children) >= max(1, branches):
            reap()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            children.clear()  # the siblings are the trunk's, not this branch's
            branch.append(i)
            wall0[0] = time.perf_counter()
            return True
        children[pid] = i
        forked.add(i)
        return False

    def kill_children(signum, frame):  # SIGTERM from the pool: the branches go with the trunk
        for pid in list(children):
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGTERM)
        os._exit(143)

    def fork_then_stop(i: int) -> bool:
        if fork(i):
            return True
        if len(forked) == len(runs):
            raise _TrunkDone  # every run has branched off: the rest of the trunk is no run's
        return False

    previous = signal.signal(signal.SIGTERM, kill_children)
    try:
        try:
            status, metrics, log = run_scenario(trunk_scenario, prepared[0][2], out=None, plots=False,
                                                branches=PushBranches(pushes, fork_then_stop), **prepared[0][3])
            error = None
        except _TrunkDone:
            status = metrics = log = error = None
        except Exception as exc:  # noqa: BLE001
            if not branch:
                raise
            status = metrics = log = None
            error = exc
        if branch:  # a child: its own run's record, then leave without the parent's cleanup
            code = 0
            i = branch[0]
            record = prepared[i][4]
            try:
                if error is not None:
                    _failed(record, error)
                else:
                    _outcome(record, status, metrics, log, True)
                _write_record(spool_dir, _finish(record, wall0[0]))
            except BaseException:  # noqa: BLE001 - the parent reruns a run without a record
                code = 1
            os._exit(code)
        while children:
            reap()
    finally:
        if not branch:
            signal.signal(signal.SIGTERM, previous)
    for i, run in enumerate(runs):
        if i not in forked:  # its push never landed in the trunk, or its branch failed
            _write_record(spool_dir, execute_run(run))
    return len(runs)


class _TrunkDone(BaseException):
    """Ends a trunk run (:func:`execute_group`) once its last run has forked off at its push:
    what the trunk would simulate after that is a run without the push, which is none of the
    group's runs (on the reduced 12-run map, 2.5 s of simulated time of 4). A BaseException, so
    that it passes through the runner's handlers of plugin failures (``except Exception``)."""


def _write_record(spool: Path, record: dict) -> None:
    """``record`` as ``spool/<run_id>.json``, renamed into place whole so a reader never sees half of it."""
    tmp = spool / f".{record['run_id']}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(record, sort_keys=True), encoding="utf-8")
    os.replace(tmp, spool / f"{record['run_id']}.json")


class RunInterrupted(KeyboardInterrupt):
    """A run was stopped by SIGINT or SIGTERM; it is not stored and runs again on resumption."""


def comparable(record: dict) -> dict:
    """A record without its machine-dependent fields (for comparing executors and reruns)."""
    return {k: v for k, v in record.items() if k not in VOLATILE_FIELDS}


# --------------------------------------------------------------------------------------------
# Resumable results file
# --------------------------------------------------------------------------------------------


class ResultStore:
    """``results.jsonl``: one JSON record per line, appended atomically, keyed by ``run_id``.

    Each record is written with a single ``os.write`` on a file opened with ``O_APPEND``, then
    ``fsync``: a reader sees whole lines only, except after a kill during that write, when the
    last line may be torn. A torn line does not parse and is ignored (its run is run again); the
    next append starts on a new line.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def load(self) -> dict[str, dict]:
        """Stored records by run id (the last one wins when a run was stored twice)."""
        records: dict[str, dict] = {}
        if not self.path.exists():
            return records
        for line in self.path.read_text(encoding="utf-8").splitlines():
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn line from an interrupted write
            if isinstance(record, dict) and isinstance(record.get("run_id"), str):
                records[record["run_id"]] = record
        return records

    def append(self, record: dict) -> None:
        """Append ``record`` as one line, durably."""
        line = json.dumps(record, sort_keys=True) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            size = os.fstat(fd).st_size
            if size:
                with open(self.path, "rb") as f:
                    f.seek(size - 1)
                    torn = f.read(1) != b"\n"
                if torn:
                    line = "\n" + line
            os.write(fd, line.encode("utf-8"))
            os.fsync(fd)
        finally:
            os.close(fd)


# --------------------------------------------------------------------------------------------
# Executors
# --------------------------------------------------------------------------------------------


#: ``fork`` (the default where ``os.fork`` exists) shares each trunk between its runs
#: (:func:`execute_group`); ``process`` runs every run from the start in its own process.
EXECUTORS: tuple[str, ...] = ("fork", "process", "dask", "serial")


def default_executor() -> str:
    """``fork`` where the OS has ``os.fork``, else ``process``."""
    return "fork" if hasattr(os, "fork") else "process"


def iter_results(runs: list[dict], executor: str | None = None, workers: int | None = None,
                 address: str | None = None, on_start: Callable[[], None] | None = None) -> Iterator[dict]:
    """Execute ``runs`` and yield their records as they finish (in completion order).

    Args:
        executor: ``"fork"`` (a local pool that runs each shared trunk once and forks a process
            per run at its push, :func:`execute_group`; ``workers`` processes compute at once),
            ``"process"`` (a local process pool of ``workers`` processes, default
            :func:`available_cores`, every run from its start), ``"dask"`` (an existing Dask
            ``distributed`` scheduler at ``address``) or ``"serial"`` (in this process, one after
            the other). None: :func:`default_executor`.
        on_start: Called once in this process as soon as the runs are under way in other
            processes (before the first run with ``serial``), so that the caller's own work
            overlaps with them (:func:`run_sweep` imports matplotlib for the report meanwhile).
    """
    executor = default_executor() if executor is None else executor
    if executor not in EXECUTORS:
        raise InvalidInputError(f"unknown executor {executor!r}; valid: {', '.join(EXECUTORS)}")
    if not runs:
        return
    started = on_start or (lambda: None)
    if executor == "serial":
        started()
        for run in runs:
            yield execute_run(run)
    elif executor == "process" or (executor == "fork" and not hasattr(os, "fork")):
        yield from _iter_process(runs, workers, started)
    elif executor == "fork":
        yield from _iter_fork(runs, workers, started)
    else:
        yield from _iter_dask(runs, address, started)


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS has one, else os.cpu_count())."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _iter_process(runs: list[dict], workers: int | None, started: Callable[[], None]) -> Iterator[dict]:
    import concurrent.futures as cf
    import multiprocessing

    n = max(1, min(workers or available_cores(), len(runs)))
    # spawn, not fork: the parent may hold simulator and BLAS thread state that a fork copies
    # half-initialised; a fresh interpreter per worker is the same as a Dask worker's.
    pool = cf.ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))
    futures = [pool.submit(execute_run, run) for run in runs]
    try:
        started()
        for fut in cf.as_completed(futures):
            yield fut.result()
    except BaseException:
        # The workers' current runs are lost anyway (not stored): stop them now rather than
        # leave them computing. terminate_workers() is Python >= 3.14; before, the processes,
        # taken before shutdown(), which forgets them (the interpreter's exit then waited for
        # the runs under way).
        terminate = getattr(pool, "terminate_workers", None)
        procs = list((getattr(pool, "_processes", None) or {}).values())
        if terminate is not None:
            terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        if terminate is None:
            for proc in procs:
                proc.terminate()
        raise
    pool.shutdown(wait=True)


def _iter_fork(runs: list[dict], workers: int | None, started: Callable[[], None]) -> Iterator[dict]:
    import concurrent.futures as cf
    import shutil
    import tempfile

    n = max(1, min(workers or available_cores(), len(runs)))
    groups = group_by_trunk(runs)
    # The trunks go to a pool of processes; each forks its branches. n processes compute at
    # once: a trunk waits while its branches run.
    pools = max(1, min(n, len(groups)))
    branches = max(1, n // pools)
    spool = tempfile.mkdtemp(prefix="flatslip-sweep-")
    pool = cf.ProcessPoolExecutor(max_workers=pools, mp_context=_trunk_context(), initializer=_default_sigterm)
    seen: set[str] = set()

    def new_records() -> Iterator[dict]:
        for name in sorted(os.listdir(spool)):
            if name.endswith(".json") and name not in seen:
                seen.add(name)
                yield json.loads(Path(spool, name).read_text(encoding="utf-8"))

    try:
        futures = [pool.submit(execute_group, g, spool, branches) for g in groups]
        started()  # the workers exist now (a fork pool starts them all at the first submit)
        while True:
            yield from new_records()
            running = [f for f in futures if not f.done()]
            for f in futures:
                if f.done():
                    f.result()  # a group's failure (bad input) is the sweep's
            if not running:
                yield from new_records()
                break
            cf.wait(running, timeout=0.2, return_when=cf.FIRST_COMPLETED)
    except BaseException:
        procs = list((getattr(pool, "_processes", None) or {}).values())  # shutdown() forgets them
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()  # execute_group's SIGTERM handler takes its branches with it
        raise
    finally:
        shutil.rmtree(spool, ignore_errors=True)
    pool.shutdown(wait=True)


def _trunk_context():
    """How the fork executor starts its trunk workers: forked from this process when it runs no
    other Python thread, else spawned (fresh interpreters, as :func:`_iter_process`).

    Forked workers start with what this process has imported: checking the sweep
    (:func:`check_support`) loaded every plugin and its compiled kernels, which a spawned worker
    imports again before its trunk starts (1.5 s of CPU here, while the other core waits for the
    first push). A trunk forks its branches in the same way. With other threads (a notebook's,
    a Dask client's) a fork could copy a lock held by one of them, so those processes spawn.
    """
    import multiprocessing
    import threading

    if threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods():
        import flatslip.core.runtime.session  # noqa: F401 - what every trunk imports first
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _default_sigterm() -> None:
    """In a trunk worker: SIGTERM ends the process, as in a spawned one (a forked worker would
    inherit the sweep command's handler, which raises KeyboardInterrupt); while a trunk runs,
    :func:`execute_group`'s own handler takes its branches with it."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def connect_dask(address: str | None, timeout: float = 10.0):
    """A ``distributed.Client`` connected to the scheduler at ``address``."""
    if not address:
        raise InvalidInputError("--executor dask needs --address tcp://HOST:PORT of a running Dask scheduler")
    try:
        from distributed import Client
    except ImportError:
        raise InvalidInputError("--executor dask needs Dask distributed: pip install 'flatslip[dask]'") from None
    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise InvalidInputError(f"--address {address!r}: no Dask scheduler answered ({exc})") from None


def _iter_dask(runs: list[dict], address: str | None, started: Callable[[], None]) -> Iterator[dict]:
    from distributed import as_completed

    client = connect_dask(address)
    try:
        # Explicit keys: a resubmitted run is the same task, and the dashboard names the run.
        futures = [client.submit(execute_run, run, key=f"flatslip-run-{run['run_id']}", pure=False) for run in runs]
        started()
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        client.close()


class Progress:
    """``done/total`` runs, elapsed time and ETA on one line of stderr (plain text)."""

    def __init__(self, total: int, done: int = 0, stream=None, enabled: bool = True, label: str = "sweep") -> None:
        self.total, self.done, self.start_done = total, done, done
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.label = label
        self.failed = 0
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def update(self, record: dict | None = None, force: bool = False) -> None:
        if record is not None:
            self.done += 1
            self.failed += 0 if record.get("survived") else 1
        now = time.perf_counter()
        if not self.enabled or (not force and now - self._last < 1.0 and self.done < self.total):
            return
        self._last = now
        self.stream.write(("\r" if self.tty else "") + self.line() + ("" if self.tty else "\n"))
        self.stream.flush()

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        new = self.done - self.start_done
        remaining = self.total - self.done
        eta = elapsed / new * remaining if new else None
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(24 * frac) + "." * (24 - int(24 * frac))
        return (f"{self.label} [{bar}] {self.done}/{self.total} runs, elapsed {_hms(elapsed)}, "
                f"ETA {_hms(eta) if eta is not None else '?'}, {self.failed} not survived (this session)")

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _hms(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did.

    Attributes:
        total: Runs of the sweep.
        skipped: Runs already stored before this call.
        ran: Runs executed by this call.
        records: The stored record of every run of the sweep that has one, by run id.
    """

    total: int
    skipped: int
    ran: int
    records: dict[str, dict]

    @property
    def complete(self) -> bool:
        return len(self.records) == self.total


def run_sweep(spec: SweepSpec, out: Path, executor: str | None = None, workers: int | None = None,
              address: str | None = None, max_runs: int | None = None, progress: bool = True,
              report: bool = True, plots: bool = True,
              on_record: Callable[[dict], None] | None = None) -> SweepOutcome:
    """Run the runs of ``spec`` not yet stored in ``out/results.jsonl``, then write the report.

    Args:
        max_runs: Run at most this many new runs (then stop: the sweep is resumable).
        on_record: Called with each new record after it is stored.
    """
    if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 0):
        raise InvalidInputError(f"--max-runs must be an integer >= 0, got {max_runs!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InvalidInputError(f"--jobs must be an integer >= 1, got {workers!r}")
    executor = default_executor() if executor is None else executor
    if executor not in EXECUTORS:
        raise InvalidInputError(f"unknown executor {executor!r}; valid: {', '.join(EXECUTORS)}")
    runs = spec.runs()
    check_support(spec)
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInputError(f"--out {str(out)!r} cannot be created: {exc}") from None
    ids = [r["run_id"] for r in runs]
    atomic_write_text(out / "sweep.json", json.dumps({**spec.as_dict(), "runs": len(runs), "run_ids": ids}, indent=1) + "\n")
    store = ResultStore(out / "results.jsonl")
    stored = store.load()
    pending = [r for r in runs if r["run_id"] not in stored]
    skipped = len(runs) - len(pending)
    if max_runs is not None:
        pending = pending[:max_runs]
    bar = Progress(len(runs), skipped, enabled=progress)
    bar.update(force=True)
    ran = 0
    # The report's plots need matplotlib (0.7 s to import here): imported while the runs start
    # (a trunk alone on one core until its first push), not after the last run.
    preload = pyplot if report and plots and pending else None
    try:
        for record in iter_results(pending, executor, workers, address, on_start=preload):
            store.append(record)
            stored[record["run_id"]] = record
            ran += 1
            bar.update(record)
            if on_record is not None:
                on_record(record)
    finally:
        # Also after an interruption: the report then covers the runs stored so far.
        bar.close()
        records = {i: stored[i] for i in ids if i in stored}
        if report and records:
            write_report(out, spec, records, plots=plots)
    return SweepOutcome(len(runs), skipped, ran, records)


# --------------------------------------------------------------------------------------------
# Report: tables and heatmaps
# --------------------------------------------------------------------------------------------


def _fmt(v) -> str:
    return "none" if v is None else (f"{v:g}" if isinstance(v, float) else str(v))


def survival_table(records: Iterable[dict], varied: Iterable[str]) -> list[dict]:
    """Survival per stack and backend: an ``axis="all"`` row, then one row per value of each
    varied axis (values binned into 8 intervals when the axis was sampled continuously)."""
    records = list(records)
    rows = []
    groups = _group(records, lambda r: (r["stack"], r["backend"]))
    for (stack, backend), recs in groups.items():
        rows.append(_survival_row(stack, backend, "all", "all", recs))
        for axis in varied:
            for value, sub in _by_value(recs, axis).items():
                rows.append(_survival_row(stack, backend, axis, value, sub))
    return rows


def _survival_row(stack, backend, axis, value, recs) -> dict:
    n = len(recs)
    s = sum(bool(r.get("survived")) for r in recs)
    return {"stack": stack, "backend": backend, "axis": axis, "value": value, "runs": n, "survived": s,
            "survival_rate": s / n if n else None}


def _group(records, key) -> dict:
    out: dict = {}
    for r in records:
        out.setdefault(key(r), []).append(r)
    return dict(sorted(out.items(), key=lambda kv: tuple(str(k) for k in kv[0])))


def _by_value(records: list[dict], axis: str, bins: int = 8) -> dict:
    values = [r["params"].get(axis) for r in records]
    distinct = sorted({v for v in values if v is not None}, key=_order_key(axis))
    if AXES[axis].kind == "choice" or len(distinct) <= 12:
        return {v: [r for r in records if r["params"].get(axis) == v] for v in distinct}
    edges = np.linspace(min(distinct), max(distinct), bins + 1)
    out = {}
    for i in range(bins):
        lo, hi = edges[i], edges[i + 1]
        sub = [r for r in records if lo <= r["params"][axis] < hi or (i == bins - 1 and r["params"][axis] == hi)]
        if sub:
            out[f"{lo:.4g}-{hi:.4g}"] = sub
    return out


def _order_key(axis: str):
    if axis == "direction":
        order = list(DIRECTIONS)
        return lambda v: order.index(v)
    if axis == "phase":
        return lambda v: PHASES.index(v)
    return lambda v: v


def _impulse_test(record: dict) -> bool:
    """False for a run whose push never landed yet survived: it tested nothing about impulses."""
    return not (record.get("push_applied_t") is None and record.get("survived"))


def recoverable_table(records: Iterable[dict], spec_dict: dict) -> list[dict]:
    """The largest recoverable impulse per cell (definition in the module docstring).

    Rows: stack, backend, direction, phase, phase_fraction (a value, or ``"all"`` pooled),
    conditions (the other varied axes' values as ``name=value;...``, or ``"all"`` pooled),
    magnitudes (tested, in the cell), runs, recoverable_impulse_Ns, first_failure_Ns,
    all_survived, non_monotone.
    """
    records = [r for r in records if r["params"].get("impulse") is not None and _impulse_test(r)]
    grid = spec_dict.get("mode") == "grid"
    others = [n for n in spec_dict.get("axes", {}) if not AXES[n].push and n != "seed"]
    rows = []
    pooled = _group(records, lambda r: (r["stack"], r["backend"], r["params"]["direction"], r["params"]["phase"]))
    for (stack, backend, direction, phase), recs in pooled.items():
        if grid:
            cells = _group(recs, lambda r: (r["params"]["phase_fraction"],
                                            ";".join(f"{n}={_fmt(r['params'][n])}" for n in others)))
            many = len(cells) > 1
            for (fraction, conditions), sub in cells.items():
                rows.append({**_cell(sub), "stack": stack, "backend": backend, "direction": direction,
                             "phase": phase, "phase_fraction": fraction, "conditions": conditions or "all"})
        else:
            many = True
        if many:
            rows.append({**_cell(recs), "stack": stack, "backend": backend, "direction": direction, "phase": phase,
                         "phase_fraction": "all", "conditions": "all"})
    order = list(DIRECTIONS)
    rows.sort(key=lambda r: (r["stack"], r["backend"], order.index(r["direction"]), PHASES.index(r["phase"]),
                             str(r["phase_fraction"]), r["conditions"]))
    keys = ("stack", "backend", "direction", "phase", "phase_fraction", "conditions", "magnitudes", "runs",
            "recoverable_impulse_Ns", "first_failure_Ns", "all_survived", "non_monotone")
    return [{k: r[k] for k in keys} for r in rows]


def recoverable_impulse(magnitudes: Iterable[float], survived: Iterable[bool]) -> dict:
    """Largest recoverable impulse of one cell from its runs' magnitudes and outcomes.

    Returns:
        ``recoverable_impulse_Ns`` (largest m_k with every run at every magnitude <= m_k
        survived; 0.0 when a run at the smallest magnitude failed), ``first_failure_Ns``
        (the next magnitude, None when all survived), ``all_survived``, ``non_monotone`` (a
        magnitude above the first failure survived), ``magnitudes`` (count tested).
    """
    ok: dict[float, bool] = {}
    for m, s in zip(magnitudes, survived):
        ok[float(m)] = ok.get(float(m), True) and bool(s)
    ms = sorted(ok)
    best, first_fail = 0.0, None
    for m in ms:
        if not ok[m]:
            first_fail = m
            break
        best = m
    above = [ok[m] for m in ms if first_fail is not None and m > first_fail]
    return {"recoverable_impulse_Ns": best, "first_failure_Ns": first_fail, "all_survived": first_fail is None,
            "non_monotone": any(above), "magnitudes": len(ms)}


def _cell(recs: list[dict]) -> dict:
    out = recoverable_impulse([r["params"]["impulse"] for r in recs], [r.get("survived") for r in recs])
    out["runs"] = len(recs)
    return out


def ineffective_axes(spec: SweepSpec, records: list[dict]) -> list[tuple[str, str, str]]:
    """(axis, stack, backend) for each varied non-push axis whose values never changed a run's
    log: every group of runs equal in all other parameters has one ``log_digest``. A sweep over
    a perturbation the stack cannot see (sensor noise with an estimator that reads the true
    state) then says so instead of reporting a robustness it did not test."""
    out = []
    for axis in [n for n in spec.axes if not AXES[n].push]:
        ignore = {axis, "seed"} if axis in ("sensor_noise", "state_noise") else {axis}
        for (stack, backend), recs in _group(records, lambda r: (r["stack"], r["backend"])).items():
            groups = _group(recs, lambda r, ignore=ignore: tuple(str(v) for k, v in sorted(r["params"].items())
                                                                 if k not in ignore))
            compared = [g for g in groups.values() if len({str(r["params"][axis]) for r in g}) > 1]
            if compared and all(len({r.get("log_digest") for r in g}) == 1 and g[0].get("log_digest")
                                for g in compared):
                out.append((axis, stack, backend))
    return out


def summarize(spec: SweepSpec, records: dict[str, dict]) -> dict:
    """The sweep's report as a JSON-friendly dict."""
    spec_dict = spec.as_dict()
    recs = list(records.values())
    varied = [n for n in spec_dict["axes"] if len(spec_dict["axes"][n]) != 1 or n in spec.axes]
    pushed = [r for r in recs if r["params"].get("impulse") is not None]
    mismatched = [r["run_id"] for r in pushed if r.get("push_phase_observed") and r["params"]["phase"] != "any"
                  and r["push_phase_observed"] != r["params"]["phase"]]
    notes = []
    if "sensor_noise" in spec.axes and any(s.get("estimator") == "ground_truth" for s in spec.stacks):
        notes.append("sensor_noise acts through the estimator: ground_truth passes the simulator's state through "
                     "and ignores the noisy sensors (sweep it with an estimator that reads them)")
    for axis, stack, backend in ineffective_axes(spec, recs):
        notes.append(f"{axis} changed no trajectory of {backend} / {stack}: the runs differing only in {axis} "
                     "have bit-identical logs (the plugins do not see this perturbation)")
    return {
        "sweep": spec_dict,
        "notes": notes,
        "runs_total": len(spec.runs()),
        "runs_stored": len(recs),
        "complete": len(recs) == len(spec.runs()),
        "errors": sum(1 for r in recs if r.get("error")),
        "pushes_not_applied": sum(1 for r in pushed if r.get("push_applied_t") is None),
        "push_phase_mismatches": len(mismatched),
        "survival": survival_table(recs, varied),
        "recoverable_impulse": recoverable_table(recs, spec_dict) if pushed else [],
        "definitions": {
            "survived": "the run completed its duration without a fall (CoM below 0.2 m, base tilt above 45 deg, "
                        "or a non-foot body on the ground) and without an error",
            "recoverable_impulse_Ns": "largest tested magnitude m_k of the cell such that every run of the cell at "
                                      "every magnitude <= m_k survived; 0 when the smallest failed",
            "first_failure_Ns": "the smallest tested magnitude of the cell at which a run failed",
            "non_monotone": "some magnitude above the first failure survived",
        },
    }


_RUN_COLUMNS = ("run_id", "stack", "backend", *AXES, "survived", "status", "fell", "fall_time_s", "fall_reason",
                "error", "push_applied_t", "push_phase_observed", "push_phase_elapsed_s", "push_fraction_realised",
                "n_stances",
                "flight_vx_error_mps", "max_lateral_drift_m", "wall_time_s")


def _csv(rows: list[dict], columns: Iterable[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue()


def write_report(out: Path, spec: SweepSpec, records: dict[str, dict], plots: bool = True) -> dict:
    """Write the tables (CSV, JSON) and heatmaps (PNG) of the stored runs into ``out``."""
    out = Path(out)
    summary = summarize(spec, records)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    flat = [{**{k: v for k, v in r.items() if k != "params"}, **r["params"]} for r in records.values()]
    atomic_write_text(out / "runs.csv", _csv(flat, _RUN_COLUMNS))
    atomic_write_text(out / "survival.csv", _csv(summary["survival"], ("stack", "backend", "axis", "value", "runs",
                                                                    "survived", "survival_rate")))
    if summary["recoverable_impulse"]:
        atomic_write_text(out / "recoverable_impulse.csv",
                      _csv(summary["recoverable_impulse"], list(summary["recoverable_impulse"][0])))
    if plots:
        write_plots(out, spec, records)
    return summary


def _pairs(records: list[dict]) -> list[tuple[str, str]]:
    return sorted({(r["stack"], r["backend"]) for r in records})


def _subplots(plt, n_rows: int, n_cols: int, w: float, h: float):
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(w * n_cols, h * n_rows), squeeze=False)
    return fig, axes


def _heat(ax, matrix: np.ndarray, labels: list[list[str]], xt: list[str], yt: list[str], vmin, vmax, cmap,
          title: str):
    masked = np.ma.masked_invalid(matrix)
    im = ax.imshow(masked, cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
    ax.set_xticks(range(len(xt)), xt, rotation=30 if max(map(len, xt), default=0) > 6 else 0, ha="right"
                  if max(map(len, xt), default=0) > 6 else "center")
    ax.set_yticks(range(len(yt)), yt)
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            if labels[i][j]:
                v = matrix[i, j]
                dark = np.isfinite(v) and (v - vmin) / ((vmax - vmin) or 1.0) < 0.45
                ax.text(j, i, labels[i][j], ha="center", va="center", fontsize=8, color="white" if dark else "black")
    ax.set_title(title, fontsize=9)
    return im


def write_plots(out: Path, spec: SweepSpec, records: dict[str, dict]) -> list[Path]:
    """The sweep's heatmaps (see the module docstring); returns the files written."""
    plt = pyplot()
    recs = list(records.values())
    written = []
    pushed = [r for r in recs if r["params"].get("impulse") is not None and _impulse_test(r)]
    grid = spec.samples is None
    if pushed:
        written.append(_plot_recoverable(plt, out / "recoverable_impulse.png", pushed, by_fraction=False))
        fractions = {r["params"]["phase_fraction"] for r in pushed if r["params"]["phase"] != "any"}
        if grid and len(fractions) > 1:
            written.append(_plot_recoverable(plt, out / "recoverable_impulse_by_fraction.png", pushed,
                                             by_fraction=True))
        written.append(_plot_survival_impulse(plt, out / "survival_impulse.png", pushed, grid))
    others = [n for n in spec.axes if not AXES[n].push]
    if others:
        written.append(_plot_survival_axes(plt, out / "survival_axes.png", recs, others))
    return written


def _column_key(r: dict, by_fraction: bool):
    p = r["params"]
    if by_fraction and p["phase"] != "any":
        return (PHASES.index(p["phase"]), p["phase_fraction"])
    return (PHASES.index(p["phase"]), None)


def _column_label(key) -> str:
    phase, fraction = PHASES[key[0]], key[1]
    return phase if fraction is None else f"{phase} {fraction:g}"


def _plot_recoverable(plt, path: Path, recs: list[dict], by_fraction: bool) -> Path:
    pairs = _pairs(recs)
    directions = [d for d in DIRECTIONS if any(r["params"]["direction"] == d for r in recs)]
    cols = sorted({_column_key(r, by_fraction) for r in recs}, key=lambda k: (k[0], -1 if k[1] is None else k[1]))
    vmax = max(r["params"]["impulse"] for r in recs)
    fig, axes = _subplots(plt, 1, len(pairs), max(3.2, 0.9 * len(cols) + 1.8), 0.45 * len(directions) + 1.6)
    im = None
    for ax, (stack, backend) in zip(axes[0], pairs):
        m = np.full((len(directions), len(cols)), np.nan)
        labels = [["" for _ in cols] for _ in directions]
        for i, d in enumerate(directions):
            for j, c in enumerate(cols):
                cell = [r for r in recs if r["stack"] == stack and r["backend"] == backend
                        and r["params"]["direction"] == d and _column_key(r, by_fraction) == c]
                if not cell:
                    continue
                res = _cell(cell)
                m[i, j] = res["recoverable_impulse_Ns"]
                smallest = min(r["params"]["impulse"] for r in cell)
                labels[i][j] = (f">={m[i, j]:g}" if res["all_survived"] else
                                f"<{smallest:g}" if m[i, j] == 0 else f"{m[i, j]:g}") + ("*" if res["non_monotone"] else "")
        im = _heat(ax, m, labels, [_column_label(c) for c in cols], directions, 0.0, vmax, "viridis",
                   f"{backend} / {stack}")
        if ax is not axes[0][0]:
            ax.set_yticklabels([])
    fig.colorbar(im, ax=list(axes[0]), label="largest recoverable impulse [N·s]", shrink=0.9)
    fig.text(0.5, -0.02, "largest tested impulse up to which every run survived; >=: all tested survived, "
             "<: the smallest failed, *: non-monotone", ha="center", va="top", fontsize=8)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _plot_survival_impulse(plt, path: Path, recs: list[dict], grid: bool) -> Path:
    pairs = _pairs(recs)
    directions = [d for d in DIRECTIONS if any(r["params"]["direction"] == d for r in recs)]
    rows_keys = sorted({_column_key(r, grid) for r in recs}, key=lambda k: (k[0], -1 if k[1] is None else k[1]))
    mags = sorted({r["params"]["impulse"] for r in recs})
    if len(mags) > 12:  # sampled magnitudes: 8 bins
        edges = np.linspace(mags[0], mags[-1], 9)
        xlabels = [f"{(a + b) / 2:.3g}" for a, b in itertools.pairwise(edges)]

        def xbin(m):
            return int(min(np.searchsorted(edges, m, side="right") - 1, 7))
    else:
        xlabels = [f"{m:g}" for m in mags]

        def xbin(m):
            return mags.index(m)
    # One row of directions per (stack, backend); a single pair wraps its directions at 3.
    ncols = min(3, len(directions)) if len(pairs) == 1 else len(directions)
    rows_per_pair = math.ceil(len(directions) / ncols)
    fig, axes = _subplots(plt, len(pairs) * rows_per_pair, ncols, max(2.6, 0.5 * len(xlabels) + 1.4),
                          0.4 * len(rows_keys) + 1.5)
    for ax in axes.ravel()[len(pairs) * len(directions):]:
        ax.set_visible(False)
    im = None
    for a, (stack, backend) in enumerate(pairs):
        for k, d in enumerate(directions):
            row, b = a * rows_per_pair + k // ncols, k % ncols
            n = np.zeros((len(rows_keys), len(xlabels)))
            s = np.zeros_like(n)
            for r in recs:
                if r["stack"] == stack and r["backend"] == backend and r["params"]["direction"] == d:
                    i, j = rows_keys.index(_column_key(r, grid)), xbin(r["params"]["impulse"])
                    n[i, j] += 1
                    s[i, j] += bool(r.get("survived"))
            rate = np.where(n > 0, s / np.maximum(n, 1), np.nan)
            labels = [[f"{int(s[i, j])}/{int(n[i, j])}" if n[i, j] else "" for j in range(n.shape[1])]
                      for i in range(n.shape[0])]
            ax = axes[row][b]
            im = _heat(ax, rate, labels, xlabels, [_column_label(k) for k in rows_keys], 0.0, 1.0, "RdYlGn",
                       f"{d}  ({backend} / {stack})" if len(pairs) > 1 else d)
            if b > 0:
                ax.set_yticklabels([])
            ax.set_xlabel("impulse [N·s]", fontsize=8)
    fig.subplots_adjust(hspace=0.5)
    if len(pairs) == 1:
        fig.suptitle(f"survival (survived/runs) over impulse and phase, {pairs[0][1]} / {pairs[0][0]}", fontsize=9)
    fig.colorbar(im, ax=axes.ravel().tolist(), label="survival rate", shrink=0.8)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _plot_survival_axes(plt, path: Path, recs: list[dict], axes_names: list[str]) -> Path:
    fig, axes = _subplots(plt, 1, len(axes_names), 3.6, 3.0)
    for ax, name in zip(axes[0], axes_names):
        for stack, backend in _pairs(recs):
            sub = [r for r in recs if r["stack"] == stack and r["backend"] == backend]
            groups = _by_value(sub, name)
            xs = list(groups)
            ys = [np.mean([bool(r.get("survived")) for r in g]) for g in groups.values()]
            ax.plot(range(len(xs)), ys, "o-", label=f"{backend} / {stack}")
            ax.set_xticks(range(len(xs)), [_fmt(x) for x in xs], rotation=30, fontsize=7)
        unit = AXES[name].unit
        ax.set_xlabel(name + (f" [{unit}]" if unit else ""))
        ax.set_ylabel("survival rate")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
