"""Running scenarios, defined once for ``flatslip template`` (SRB loop) and ``flatslip run``.

A :class:`Scenario` is a duration, command schedules (forward speed; optionally lateral
speed and a yaw rate or a heading), an apex-height command and a list of base pushes. The
five built-ins reproduce the paper's experiments (section IV):

=================  ===================================================================  =====
name               command                                                              s
=================  ===================================================================  =====
``fixed-speed``    0.6 m/s, apex 0.41 m (Fig. 3)                                         10
``speed-steps``    0.3, 0.6, 0.3, 0.6 m/s, a step every 3 s (Fig. 4, first part)          12
``speed-ramp``     0.6 m/s, from t = 2 s a 0.15 m/s² ramp to 1.1 m/s, then held (Fig. 4)  12
``push-vertical``  0.6 m/s, 8 N·s downward base impulse at t = 1.2 s in flight (Fig. 5)   6
``push-lateral``   0.6 m/s, 6.5 N·s sideways (+y) base impulse at t = 1.2 s (Fig. 6)       6
=================  ===================================================================  =====

Two more cover the envelope beyond the paper (issue 13):

====================  ================================================================  =====
``speed-ramp-1.5``    0.6 m/s, from t = 2 s a 0.15 m/s² ramp to 1.5 m/s, then held 4 s     12
``push-vertical-1.1`` 1.1 m/s, 8 N·s downward base impulse at t = 1.2 s in flight           6
====================  ================================================================  =====

Four exercise the lateral, turning and backward commands (issue 16):

=================  ====================================================================  =====
``lateral-steps``  0.6 m/s forward; lateral 0, +0.3 m/s from 2 s, −0.3 m/s from 5 s          8
``turn-circle``    0.6 m/s; yaw rate ramped 0 → 0.5 rad/s over 1-2 s, then held: a full   14.5
                   circle (2π by 14.1 s) of 1.2 m radius
``heading-steps``  0.6 m/s; heading steps of +45° at 2 s and −45° at 5 s                     8
``backward``       −0.3 m/s                                                                  6
=================  ====================================================================  =====

A push marked ``in_flight`` waits for the next flight phase when the robot is in stance at its
time (the paper applies its impulses in flight). Commands follow flatslip's definitions
(:class:`~flatslip.core.types.GaitCommand`): speed is the CoM's horizontal speed in flight,
apex the CoM height at the top of the flight.

TOML files
----------
A user scenario is a TOML file; every key except ``duration`` is optional::

    name = "my-run"              # default: the file name without .toml
    description = "..."
    duration = 8.0               # s
    apex = 0.41                  # m
    speed = 0.6                  # m/s, constant (negative: backward) ...
    # ... or a schedule (instead of the line above):
    # [speed]
    # times = [0.0, 3.0, 6.0]    # s, increasing
    # values = [0.3, 0.6, 0.9]   # m/s
    # interpolation = "step"     # "step" (hold each value) or "linear"
    lateral_speed = 0.0          # m/s, to the left of the heading; or a [lateral_speed] table
    yaw_rate = 0.5               # rad/s, turning left; or a [yaw_rate] table ...
    # heading = 0.785            # ... or a heading, rad, or a [heading] table (not both)

``lateral_speed``, ``yaw_rate`` and ``heading`` take a number or a table exactly like
``speed`` (:class:`CommandSchedule`, one parser for all four). The heading of a ``yaw_rate``
command is its integral from 0 at t = 0; a ``heading`` is given directly (not wrapped) and its
steps are turned through on a rate- and acceleration-limited profile by the planning stack
(:mod:`flatslip.core.control.locomotion`, "Heading and lateral speed"). Forward speed is
along the heading, lateral speed across it.
    [[pushes]]
    time = 1.2                   # s
    impulse = [0.0, 0.0, -8.0]   # N·s, world frame
    in_flight = true             # default true
    # phase = "stance"           # optional: "stance" or "flight" (then in_flight is ignored) ...
    # phase_fraction = 0.5       # ... and where in that phase, in [0, 1) (default 0)
    [terrain]                    # optional uneven ground (flatslip.core.terrain, docs/scenarios.md)
    [[terrain.steps]]
    x = 1.0                      # m, where the ground height changes ...
    height = 0.03                # m, ... and by how much (+ up)

A push with ``phase`` waits, after ``time``, for the next phase of that kind and lands
``phase_fraction`` of the way through it, the phase's duration taken from the previous phase of
the same kind (:class:`~flatslip.core.runtime.runner.Push`). An impulse's magnitude is limited to
``IMPULSE_MAX`` (100 N·s, 12.6 m/s on the 7.95 kg robot: far beyond any recoverable push).

Unknown keys, wrong types and out-of-range values raise
:class:`~flatslip.core.errors.InvalidInputError` naming the field and what is valid.

Plugins may add scenarios through the ``flatslip_register_scenarios`` hook.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flatslip.core.errors import InvalidInputError, did_you_mean
from flatslip.core.runtime.runner import Push
from flatslip.core.terrain import TerrainSpec, terrain_from_dict
from flatslip.core.types import (
    COMMAND_APEX_RANGE,
    COMMAND_HEADING_RANGE,
    COMMAND_LATERAL_SPEED_RANGE,
    COMMAND_SPEED_RANGE,
    COMMAND_YAW_RATE_RANGE,
    GaitCommand,
)

#: Accepted ranges of the commands (inclusive), m/s, m, rad/s and rad: the shared definitions in
#: :mod:`flatslip.core.types` (the planners accept these plus the controller's corrections).
SPEED_RANGE: tuple[float, float] = COMMAND_SPEED_RANGE
LATERAL_SPEED_RANGE: tuple[float, float] = COMMAND_LATERAL_SPEED_RANGE
YAW_RATE_RANGE: tuple[float, float] = COMMAND_YAW_RATE_RANGE
HEADING_RANGE: tuple[float, float] = COMMAND_HEADING_RANGE
APEX_RANGE: tuple[float, float] = COMMAND_APEX_RANGE
#: The scheduled commands: TOML key -> (accepted range, unit). Each is a number or a table with
#: ``times``, ``values`` and ``interpolation`` (:class:`CommandSchedule`).
COMMANDS: dict[str, tuple[tuple[float, float], str]] = {
    "speed": (SPEED_RANGE, "m/s"),
    "lateral_speed": (LATERAL_SPEED_RANGE, "m/s"),
    "yaw_rate": (YAW_RATE_RANGE, "rad/s"),
    "heading": (HEADING_RANGE, "rad"),
}
DURATION_RANGE: tuple[float, float] = (0.1, 3600.0)
INTERPOLATIONS: tuple[str, ...] = ("step", "linear")
#: Largest accepted magnitude of a push impulse, N·s (a bound against typos, not physics).
IMPULSE_MAX: float = 100.0
PUSH_PHASES: tuple[str, ...] = ("stance", "flight")

__all__ = ["BUILTIN_SCENARIOS", "COMMANDS", "CommandSchedule", "Push", "Scenario", "SpeedSchedule", "list_scenarios",
           "load_scenario"]


@dataclass(frozen=True)
class CommandSchedule:
    """One command (forward speed, lateral speed, yaw rate or heading) as a function of time.

    Attributes:
        times: Knot times in s, increasing, shape (K,). Before the first knot the first value
            holds; after the last, the last value.
        values: Commanded values at the knots, in the quantity's unit (:data:`COMMANDS`),
            shape (K,).
        interpolation: ``"step"`` holds each value until the next knot; ``"linear"``
            interpolates between knots.
        quantity: Which command this is, a key of :data:`COMMANDS` (it sets the unit and
            the accepted range of the values).
    """

    times: tuple[float, ...]
    values: tuple[float, ...]
    interpolation: str = "step"
    quantity: str = "speed"

    def __post_init__(self) -> None:
        if self.quantity not in COMMANDS:
            raise InvalidInputError(f"command schedule: quantity must be one of {', '.join(COMMANDS)}, "
                                    f"got {self.quantity!r}")
        q = self.quantity
        if len(self.times) == 0 or len(self.times) != len(self.values):
            raise InvalidInputError(
                f"{q} schedule: times and values must be non-empty and of equal length, "
                f"got {len(self.times)} times and {len(self.values)} values")
        for t in self.times:
            if not math.isfinite(t):
                raise InvalidInputError(f"{q} schedule: times must be finite numbers in s, got {list(self.times)}")
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise InvalidInputError(f"{q} schedule: times must be strictly increasing, got {list(self.times)}")
        if self.interpolation not in INTERPOLATIONS:
            raise InvalidInputError(
                f"{q} schedule: interpolation must be one of {', '.join(INTERPOLATIONS)}, got {self.interpolation!r}")
        bounds, unit = COMMANDS[q]
        for v in self.values:
            _check_range(q, v, bounds, unit)

    @staticmethod
    def constant(value: float, quantity: str = "speed") -> CommandSchedule:
        """A constant command."""
        return CommandSchedule((0.0,), (float(value),), "step", quantity)

    @property
    def unit(self) -> str:
        """The values' unit."""
        return COMMANDS[self.quantity][1]

    def is_zero(self) -> bool:
        """True when the command is 0 at every time."""
        return all(v == 0.0 for v in self.values)

    def __call__(self, t: float) -> float:
        """Commanded value at time ``t`` (s)."""
        times, values = self.times, self.values
        if self.interpolation == "linear":
            return float(np.interp(t, times, values))
        # bisect_right is np.searchsorted(side="right") on the sorted knots, without converting
        # the tuple to an array at every control tick.
        i = bisect.bisect_right(times, t) - 1
        return float(values[max(i, 0)])

    def constant_span(self, t: float) -> tuple[float, float] | None:
        """The interval [lo, hi) of times around ``t`` (s) over which :meth:`__call__` and
        :meth:`rate` give the same floats (bit for bit) as at ``t``: a step's hold between two
        knots, a linear segment between equal values, or the ends beyond the knots; None where
        the command changes (a sloped segment; a segment of -0.0, which np.interp turns into 0.0
        inside it; a time that is not a number)."""
        times, values = self.times, self.values
        if not t == t:
            return None
        i = bisect.bisect_right(times, t) - 1
        lo = times[i] if i >= 0 else -math.inf
        hi = times[i + 1] if i + 1 < len(times) else math.inf
        if self.interpolation == "linear" and 0 <= i < len(times) - 1:
            a, b = values[i], values[i + 1]
            if a != b or (a == 0.0 and math.copysign(1.0, a) < 0.0):
                return None
        return float(lo), float(hi)

    def rate(self, t: float) -> float:
        """The time derivative of the command at ``t`` (s), per s: the slope of a linear
        segment, 0 elsewhere (a step is not differentiated: its change is a jump)."""
        times, values = self.times, self.values
        if self.interpolation != "linear" or not times[0] <= t < times[-1]:
            return 0.0
        i = bisect.bisect_right(times, t) - 1
        return float((values[i + 1] - values[i]) / (times[i + 1] - times[i]))

    def integral(self, t: float) -> float:
        """∫_0^t of the command, exact for both interpolations (the heading a yaw-rate
        schedule turns through by time ``t``, s; 0 for t <= 0)."""
        if t <= 0.0:
            return 0.0
        # Knots inside (0, t), with the value on each side; integrate piece by piece.
        knots = [0.0] + [k for k in self.times if 0.0 < k < t] + [float(t)]
        total = 0.0
        for a, b in zip(knots, knots[1:]):
            if self.interpolation == "linear":
                total += 0.5 * (self(a) + self(b)) * (b - a)
            else:
                total += self(a) * (b - a)
        return float(total)

    def change_times(self) -> list[float]:
        """Times at which a step command changes value (for checking step responses), s."""
        return [t for t, a, b in zip(self.times[1:], self.values, self.values[1:]) if a != b]

    def as_dict(self) -> dict:
        """JSON-friendly description (the TOML table's keys)."""
        return {"times": list(self.times), "values": list(self.values), "interpolation": self.interpolation}


#: The forward-speed schedule (the name it had before the other commands came): a
#: :class:`CommandSchedule` of quantity ``"speed"``, the default.
SpeedSchedule = CommandSchedule


@dataclass(frozen=True)
class Scenario:
    """A running experiment.

    Attributes:
        name: Identifier (``flatslip run --scenario NAME``).
        duration: Simulated time in s.
        speed: Forward-speed command schedule (along the heading), m/s.
        apex: Commanded apex CoM height in m.
        pushes: Base impulses to apply.
        description: One line for listings.
        terrain: The uneven ground, or None for the flat floor (z = 0).
        lateral_speed: Lateral-speed command schedule (along the heading frame's left axis),
            m/s; None: 0.
        yaw_rate: Yaw-rate command schedule, rad/s; the heading is its integral from 0 at
            t = 0. None: no turning (or a ``heading`` schedule).
        heading: Heading command schedule, rad (0 runs along +x). At most one of ``yaw_rate``
            and ``heading`` (both would command the same thing twice).
    """

    name: str
    duration: float
    speed: CommandSchedule
    apex: float = 0.41
    pushes: tuple[Push, ...] = field(default_factory=tuple)
    description: str = ""
    terrain: TerrainSpec | None = None
    lateral_speed: CommandSchedule | None = None
    yaw_rate: CommandSchedule | None = None
    heading: CommandSchedule | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InvalidInputError(f"scenario field 'name' must be a non-empty string, got {self.name!r}")
        _check_range("duration", self.duration, DURATION_RANGE, "s")
        _check_range("apex", self.apex, APEX_RANGE, "m")
        if self.terrain is not None and not isinstance(self.terrain, TerrainSpec):
            raise InvalidInputError(f"scenario field 'terrain' must be a TerrainSpec or None, got {self.terrain!r}")
        for key in COMMANDS:
            sched = getattr(self, key)
            if sched is None and key == "speed":
                raise InvalidInputError("scenario field 'speed' must be a schedule, got None")
            if sched is not None and (not isinstance(sched, CommandSchedule) or sched.quantity != key):
                raise InvalidInputError(f"scenario field {key!r} must be a CommandSchedule of quantity {key!r}, "
                                        f"got {sched!r}")
        if self.yaw_rate is not None and self.heading is not None:
            raise InvalidInputError("scenario fields 'yaw_rate' and 'heading' are both given; give one: a yaw rate "
                                    "(rad/s, the heading is its integral) or a heading schedule (rad)")

    def command(self, t: float) -> GaitCommand:
        """The running command at time ``t`` (s): heading and yaw rate from ``heading`` (its
        value and slope) or from ``yaw_rate`` (its integral and value).

        While no schedule changes (:meth:`CommandSchedule.constant_span`) it is the same frozen
        GaitCommand object as the last call's: the controller asks every 2 ms tick, and a
        command changes at a few knots per run (the same floats, tests/test_scenarios.py)."""
        piece = self.__dict__.get("_command_piece")
        if piece is not None and piece[0] <= t < piece[1]:
            return piece[2]
        out = self._command_at(t)
        span = self._constant_span(t)
        if span is not None:
            object.__setattr__(self, "_command_piece", (span[0], span[1], out))
        return out

    def _constant_span(self, t: float) -> tuple[float, float] | None:
        """Where every schedule holds its value around ``t`` (the intersection of their
        :meth:`CommandSchedule.constant_span`), or None. A yaw rate turns the heading (its
        integral) unless it is zero throughout."""
        if self.yaw_rate is not None and not self.yaw_rate.is_zero():
            return None
        lo, hi = -math.inf, math.inf
        for sched in (self.speed, self.lateral_speed, self.heading, self.yaw_rate):
            if sched is None:
                continue
            span = sched.constant_span(t)
            if span is None:
                return None
            lo, hi = max(lo, span[0]), min(hi, span[1])
        return lo, hi

    def _command_at(self, t: float) -> GaitCommand:
        heading, yaw_rate = 0.0, 0.0
        if self.heading is not None:
            heading, yaw_rate = self.heading(t), self.heading.rate(t)
        elif self.yaw_rate is not None:
            heading, yaw_rate = self.yaw_rate.integral(t), self.yaw_rate(t)
        lateral = self.lateral_speed(t) if self.lateral_speed is not None else 0.0
        return GaitCommand(speed=self.speed(t), apex_height=float(self.apex), lateral_speed=lateral,
                           heading=heading, yaw_rate=yaw_rate)

    def with_overrides(self, speed: float | None = None, apex: float | None = None,
                       duration: float | None = None, lateral_speed: float | None = None,
                       yaw_rate: float | None = None, heading: float | None = None) -> Scenario:
        """A copy with constant commands, another apex or another duration (CLI options).

        A command override replaces that whole schedule by the constant; a ``yaw_rate``
        override also drops a ``heading`` schedule and a ``heading`` override a ``yaw_rate``
        one (they command the same thing). Giving both is bad input.
        """
        if yaw_rate is not None and heading is not None:
            raise InvalidInputError("--yaw-rate and --heading are both given; give one: a yaw rate (rad/s) or a "
                                    "constant heading (rad)")
        out = self
        for key, value in (("speed", speed), ("lateral_speed", lateral_speed), ("yaw_rate", yaw_rate),
                           ("heading", heading)):
            if value is None:
                continue
            bounds, unit = COMMANDS[key]
            _check_range(key, value, bounds, unit)
            changes = {key: CommandSchedule.constant(value, key)}
            if key in ("yaw_rate", "heading"):
                changes["heading" if key == "yaw_rate" else "yaw_rate"] = None
            out = replace(out, **changes)
        if apex is not None:
            out = replace(out, apex=float(apex))
        if duration is not None:
            out = replace(out, duration=float(duration))
        return out

    def commands(self) -> dict[str, CommandSchedule]:
        """The scheduled commands that are given (``speed`` always), by TOML key."""
        return {k: getattr(self, k) for k in COMMANDS if getattr(self, k) is not None}

    def as_dict(self) -> dict:
        """JSON-friendly description."""
        out = {
            "name": self.name,
            "description": self.description,
            "duration_s": self.duration,
            "apex_m": self.apex,
        }
        for key, sched in self.commands().items():
            out[key] = sched.as_dict()
        out["pushes"] = [{"time": p.time, "impulse": [float(v) for v in p.impulse], "in_flight": p.in_flight,
                          "phase": p.phase, "phase_fraction": float(p.phase_fraction)} for p in self.pushes]
        if self.terrain is not None:
            out["terrain"] = self.terrain.as_dict()
        return out


def _check_range(name: str, value, bounds: tuple[float, float], unit: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInputError(f"scenario field {name!r} must be a finite number in {unit}, got {value!r}")
    lo, hi = bounds
    if not lo <= value <= hi:
        raise InvalidInputError(f"scenario field {name!r} = {value} {unit} is out of range; valid: {lo} to {hi} {unit}")


def _ramp_schedule(v0: float, v1: float, accel: float, t_start: float) -> SpeedSchedule:
    return SpeedSchedule((0.0, t_start, t_start + (v1 - v0) / accel), (v0, v0, v1), "linear")


def _builtins() -> dict[str, Scenario]:
    pushes_v = (Push(1.2, np.array([0.0, 0.0, -8.0]), True),)
    pushes_l = (Push(1.2, np.array([0.0, 6.5, 0.0]), True),)
    items = [
        Scenario("fixed-speed", 10.0, SpeedSchedule.constant(0.6), 0.41,
                 description="0.6 m/s, apex 0.41 m (paper Fig. 3)"),
        Scenario("speed-steps", 12.0, SpeedSchedule((0.0, 3.0, 6.0, 9.0), (0.3, 0.6, 0.3, 0.6), "step"), 0.41,
                 description="0.3 / 0.6 m/s steps every 3 s (paper Fig. 4, first part)"),
        Scenario("speed-ramp", 12.0, _ramp_schedule(0.6, 1.1, 0.15, 2.0), 0.41,
                 description="0.6 m/s, then a 0.15 m/s^2 ramp to 1.1 m/s from t = 2 s (paper Fig. 4)"),
        Scenario("push-vertical", 6.0, SpeedSchedule.constant(0.6), 0.41, pushes_v,
                 description="0.6 m/s, 8 N.s downward base impulse at 1.2 s in flight (paper Fig. 5)"),
        Scenario("push-lateral", 6.0, SpeedSchedule.constant(0.6), 0.41, pushes_l,
                 description="0.6 m/s, 6.5 N.s sideways base impulse at 1.2 s in flight (paper Fig. 6)"),
        Scenario("speed-ramp-1.5", 12.0, _ramp_schedule(0.6, 1.5, 0.15, 2.0), 0.41,
                 description="0.6 m/s, then a 0.15 m/s^2 ramp to 1.5 m/s from t = 2 s, held 4 s"),
        Scenario("push-vertical-1.1", 6.0, SpeedSchedule.constant(1.1), 0.41, pushes_v,
                 description="1.1 m/s, 8 N.s downward base impulse at 1.2 s in flight"),
        Scenario("lateral-steps", 8.0, SpeedSchedule.constant(0.6), 0.41,
                 lateral_speed=CommandSchedule((0.0, 2.0, 5.0), (0.0, 0.3, -0.3), "step", "lateral_speed"),
                 description="0.6 m/s forward; lateral 0, +0.3 m/s from 2 s, -0.3 m/s from 5 s"),
        Scenario("turn-circle", 14.5, SpeedSchedule.constant(0.6), 0.41,
                 yaw_rate=CommandSchedule((1.0, 2.0), (0.0, 0.5), "linear", "yaw_rate"),
                 description="0.6 m/s; yaw rate ramped to 0.5 rad/s over 1-2 s: a full circle of 1.2 m radius"),
        Scenario("heading-steps", 8.0, SpeedSchedule.constant(0.6), 0.41,
                 heading=CommandSchedule((0.0, 2.0, 5.0), (0.0, math.pi / 4, 0.0), "step", "heading"),
                 description="0.6 m/s; heading steps of +45 deg at 2 s and -45 deg at 5 s"),
        Scenario("backward", 6.0, SpeedSchedule.constant(-0.3), 0.41,
                 description="running backward at -0.3 m/s"),
    ]
    return {s.name: s for s in items}


#: The built-in scenarios by name.
BUILTIN_SCENARIOS: dict[str, Scenario] = _builtins()


def _plugin_scenarios() -> dict[str, Scenario]:
    """Scenarios registered by plugins through ``flatslip_register_scenarios``."""
    found: dict[str, Scenario] = {}
    try:
        from flatslip.core.registry import get_registry

        registry = get_registry()
    except Exception:  # noqa: BLE001 - no registry, no plugin scenarios
        return found

    def register(scenario: Scenario) -> None:
        if not isinstance(scenario, Scenario):
            raise InvalidInputError(f"flatslip_register_scenarios: expected a Scenario, got {type(scenario).__name__}")
        if scenario.name in BUILTIN_SCENARIOS or scenario.name in found:
            raise InvalidInputError(f"scenario {scenario.name!r} is registered twice")
        found[scenario.name] = scenario

    registry.pm.hook.flatslip_register_scenarios(register=register)
    return found


def list_scenarios(include_plugins: bool = True) -> list[Scenario]:
    """Built-in scenarios, then those registered by plugins, in order."""
    out = list(BUILTIN_SCENARIOS.values())
    if include_plugins:
        out += list(_plugin_scenarios().values())
    return out


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A scenario by built-in (or plugin) name, or from a TOML file.

    A value ending in ``.toml`` or naming an existing file is read as a file.

    Raises:
        InvalidInputError: Unknown name (the message lists the available ones), unreadable
            file, or a bad field (the message names it).
    """
    text = str(name_or_path)
    path = Path(text)
    if text.endswith(".toml") or path.is_file():
        return scenario_from_toml(path)
    if text in BUILTIN_SCENARIOS:
        return BUILTIN_SCENARIOS[text]
    plugins = _plugin_scenarios()
    if text in plugins:
        return plugins[text]
    names = list(BUILTIN_SCENARIOS) + list(plugins)
    raise InvalidInputError(f"unknown scenario {text!r}{did_you_mean(text, names)}; available: {', '.join(names)} "
                            f"(or a path to a .toml file)")


_TOP_KEYS = {"name", "description", "duration", "apex", "pushes", "terrain", *COMMANDS}
#: The keys of a command's table (``[speed]``, ``[lateral_speed]``, ``[yaw_rate]``, ``[heading]``).
_SPEED_KEYS = {"times", "values", "interpolation"}
_PUSH_KEYS = {"time", "impulse", "in_flight", "phase", "phase_fraction"}


def scenario_from_toml(path: str | Path) -> Scenario:
    """Read a scenario from a TOML file (format in the module docstring)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    path = Path(path)
    where = f"scenario file {str(path)!r}"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InvalidInputError(f"{where} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"{where} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"{where} is not valid TOML: {exc}") from None
    return scenario_from_dict(data, default_name=path.stem, where=where)


def scenario_from_dict(data: dict, default_name: str = "custom", where: str = "scenario") -> Scenario:
    """Build a scenario from parsed TOML (or any dict with the same keys)."""
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise InvalidInputError(f"{where}: unknown field(s) {sorted(unknown)}; valid fields: {sorted(_TOP_KEYS)}")
    if "duration" not in data:
        raise InvalidInputError(f"{where}: missing field 'duration' (s)")
    if "yaw_rate" in data and "heading" in data:
        raise InvalidInputError(f"{where}: fields 'yaw_rate' and 'heading' are both given; give one: a yaw rate "
                                f"(rad/s, the heading is its integral from 0) or a heading (rad)")
    try:
        speed = _schedule_from(data.get("speed", 0.6), "speed", where)
        others = {key: _schedule_from(data[key], key, where) for key in COMMANDS if key != "speed" and key in data}
        pushes = tuple(_push_from(p, i, where) for i, p in enumerate(_list_of_tables(data.get("pushes", []), where)))
        name = data.get("name", default_name)
        description = data.get("description", "")
        if not isinstance(description, str):
            raise InvalidInputError(f"{where}: field 'description' must be a string, got {description!r}")
        terrain = terrain_from_dict(data["terrain"]) if "terrain" in data else None
        return Scenario(name=name, duration=data["duration"], speed=speed, apex=data.get("apex", 0.41),
                        pushes=pushes, description=description, terrain=terrain, **others)
    except InvalidInputError as exc:
        msg = str(exc)
        raise InvalidInputError(msg if msg.startswith(where) else f"{where}: {msg}") from None


def _schedule_from(value, key: str, where: str) -> CommandSchedule:
    """The command ``key`` (a :data:`COMMANDS` key) from its TOML value: a number or a table."""
    bounds, unit = COMMANDS[key]
    if isinstance(value, dict):
        unknown = set(value) - _SPEED_KEYS
        if unknown:
            raise InvalidInputError(f"{where}: unknown field(s) {sorted(unknown)} in [{key}]; valid: {sorted(_SPEED_KEYS)}")
        for part in ("times", "values"):
            if part not in value:
                raise InvalidInputError(f"{where}: missing field '{key}.{part}' (a list of numbers)")
            if not isinstance(value[part], list):
                raise InvalidInputError(f"{where}: field '{key}.{part}' must be a list of numbers, got {value[part]!r}")
            for v in value[part]:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise InvalidInputError(f"{where}: field '{key}.{part}' must hold numbers, got {v!r}")
        try:
            return CommandSchedule(tuple(float(t) for t in value["times"]), tuple(float(v) for v in value["values"]),
                                   value.get("interpolation", "step"), key)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{where}: field '{key}': {exc}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInputError(f"{where}: field '{key}' must be a number in {unit} or a [{key}] table with 'times' "
                                f"and 'values', got {value!r}")
    _check_range(key, value, bounds, unit)
    return CommandSchedule.constant(float(value), key)


def _list_of_tables(value, where: str) -> list:
    if not isinstance(value, list) or not all(isinstance(p, dict) for p in value):
        raise InvalidInputError(f"{where}: field 'pushes' must be an array of tables ([[pushes]])")
    return value


def _push_from(p: dict, i: int, where: str) -> Push:
    field_name = f"pushes[{i}]"
    unknown = set(p) - _PUSH_KEYS
    if unknown:
        raise InvalidInputError(f"{where}: unknown field(s) {sorted(unknown)} in {field_name}; valid: {sorted(_PUSH_KEYS)}")
    t = p.get("time")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
        raise InvalidInputError(f"{where}: field '{field_name}.time' must be a time >= 0 in s, got {t!r}")
    J = p.get("impulse")
    if (not isinstance(J, list) or len(J) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in J)):
        raise InvalidInputError(f"{where}: field '{field_name}.impulse' must be 3 finite numbers [Jx, Jy, Jz] "
                                f"in N.s, got {J!r}")
    if float(np.linalg.norm(J)) > IMPULSE_MAX:
        raise InvalidInputError(f"{where}: field '{field_name}.impulse' = {J} N.s is out of range; valid: a "
                                f"magnitude up to {IMPULSE_MAX} N.s")
    in_flight = p.get("in_flight", True)
    if not isinstance(in_flight, bool):
        raise InvalidInputError(f"{where}: field '{field_name}.in_flight' must be true or false, got {in_flight!r}")
    phase = p.get("phase")
    if phase is not None and phase not in PUSH_PHASES:
        raise InvalidInputError(f"{where}: field '{field_name}.phase' must be one of {', '.join(map(repr, PUSH_PHASES))}, "
                                f"got {phase!r}")
    fraction = p.get("phase_fraction", 0.0)
    if (isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not math.isfinite(fraction)
            or not 0.0 <= fraction < 1.0):
        raise InvalidInputError(f"{where}: field '{field_name}.phase_fraction' must be a number in [0, 1), "
                                f"got {fraction!r}")
    if "phase_fraction" in p and phase is None:
        raise InvalidInputError(f"{where}: field '{field_name}.phase_fraction' needs '{field_name}.phase' "
                                f"(\"stance\" or \"flight\")")
    return Push(float(t), np.array(J, dtype=float), in_flight, phase, float(fraction))
