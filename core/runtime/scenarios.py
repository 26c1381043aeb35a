"""Running scenarios, defined once for ``flatslip template`` (SRB loop) and ``flatslip run``.

A :class:`Scenario` is a duration, a forward-speed command schedule, an apex-height command
and a list of base pushes. The five built-ins reproduce the paper's experiments (section IV):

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
    speed = 0.6                  # m/s, constant ...
    # ... or a schedule (instead of the line above):
    # [speed]
    # times = [0.0, 3.0, 6.0]    # s, increasing
    # values = [0.3, 0.6, 0.9]   # m/s
    # interpolation = "step"     # "step" (hold each value) or "linear"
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

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flatslip.core.errors import InvalidInputError, did_you_mean
from flatslip.core.runtime.runner import Push
from flatslip.core.terrain import TerrainSpec, terrain_from_dict
from flatslip.core.types import COMMAND_APEX_RANGE, COMMAND_SPEED_RANGE, GaitCommand

#: Accepted ranges of the commands (inclusive), m/s and m: the shared definitions in
#: :mod:`flatslip.core.types` (the planners accept these plus the controller's corrections).
SPEED_RANGE: tuple[float, float] = COMMAND_SPEED_RANGE
APEX_RANGE: tuple[float, float] = COMMAND_APEX_RANGE
DURATION_RANGE: tuple[float, float] = (0.1, 3600.0)
INTERPOLATIONS: tuple[str, ...] = ("step", "linear")
#: Largest accepted magnitude of a push impulse, N·s (a bound against typos, not physics).
IMPULSE_MAX: float = 100.0
PUSH_PHASES: tuple[str, ...] = ("stance", "flight")

__all__ = ["BUILTIN_SCENARIOS", "Push", "Scenario", "SpeedSchedule", "list_scenarios", "load_scenario"]


@dataclass(frozen=True)
class SpeedSchedule:
    """Forward-speed command as a function of time.

    Attributes:
        times: Knot times in s, increasing, shape (K,). Before the first knot the first value
            holds; after the last, the last value.
        values: Commanded speeds at the knots in m/s, shape (K,).
        interpolation: ``"step"`` holds each value until the next knot; ``"linear"``
            interpolates between knots.
    """

    times: tuple[float, ...]
    values: tuple[float, ...]
    interpolation: str = "step"

    def __post_init__(self) -> None:
        if len(self.times) == 0 or len(self.times) != len(self.values):
            raise InvalidInputError(
                f"speed schedule: times and values must be non-empty and of equal length, "
                f"got {len(self.times)} times and {len(self.values)} values")
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise InvalidInputError(f"speed schedule: times must be strictly increasing, got {list(self.times)}")
        if self.interpolation not in INTERPOLATIONS:
            raise InvalidInputError(
                f"speed schedule: interpolation must be one of {', '.join(INTERPOLATIONS)}, got {self.interpolation!r}")
        for v in self.values:
            _check_range("speed", v, SPEED_RANGE, "m/s")

    @staticmethod
    def constant(speed: float) -> SpeedSchedule:
        """A constant command."""
        return SpeedSchedule((0.0,), (float(speed),))

    def __call__(self, t: float) -> float:
        """Commanded speed at time ``t`` (s), m/s."""
        times, values = self.times, self.values
        if self.interpolation == "linear":
            return float(np.interp(t, times, values))
        i = int(np.searchsorted(times, t, side="right")) - 1
        return float(values[max(i, 0)])

    def change_times(self) -> list[float]:
        """Times at which a step command changes value (for checking step responses), s."""
        return [t for t, a, b in zip(self.times[1:], self.values, self.values[1:]) if a != b]


@dataclass(frozen=True)
class Scenario:
    """A running experiment.

    Attributes:
        name: Identifier (``flatslip run --scenario NAME``).
        duration: Simulated time in s.
        speed: Forward-speed command schedule.
        apex: Commanded apex CoM height in m.
        pushes: Base impulses to apply.
        description: One line for listings.
        terrain: The uneven ground, or None for the flat floor (z = 0).
    """

    name: str
    duration: float
    speed: SpeedSchedule
    apex: float = 0.41
    pushes: tuple[Push, ...] = field(default_factory=tuple)
    description: str = ""
    terrain: TerrainSpec | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InvalidInputError(f"scenario field 'name' must be a non-empty string, got {self.name!r}")
        _check_range("duration", self.duration, DURATION_RANGE, "s")
        _check_range("apex", self.apex, APEX_RANGE, "m")
        if self.terrain is not None and not isinstance(self.terrain, TerrainSpec):
            raise InvalidInputError(f"scenario field 'terrain' must be a TerrainSpec or None, got {self.terrain!r}")

    def command(self, t: float) -> GaitCommand:
        """The running command at time ``t`` (s)."""
        return GaitCommand(speed=self.speed(t), apex_height=float(self.apex))

    def with_overrides(self, speed: float | None = None, apex: float | None = None,
                       duration: float | None = None) -> Scenario:
        """A copy with a constant speed, another apex or another duration (CLI options).

        A ``speed`` override replaces the whole schedule by that constant speed.
        """
        out = self
        if speed is not None:
            _check_range("speed", speed, SPEED_RANGE, "m/s")
            out = replace(out, speed=SpeedSchedule.constant(speed))
        if apex is not None:
            out = replace(out, apex=float(apex))
        if duration is not None:
            out = replace(out, duration=float(duration))
        return out

    def as_dict(self) -> dict:
        """JSON-friendly description."""
        return {
            "name": self.name,
            "description": self.description,
            "duration_s": self.duration,
            "apex_m": self.apex,
            "speed": {"times": list(self.speed.times), "values": list(self.speed.values),
                      "interpolation": self.speed.interpolation},
            "pushes": [{"time": p.time, "impulse": [float(v) for v in p.impulse], "in_flight": p.in_flight,
                        "phase": p.phase, "phase_fraction": float(p.phase_fraction)} for p in self.pushes],
            **({"terrain": self.terrain.as_dict()} if self.terrain is not None else {}),
        }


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


_TOP_KEYS = {"name", "description", "duration", "apex", "speed", "pushes", "terrain"}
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
    try:
        speed = _speed_from(data.get("speed", 0.6), where)
        pushes = tuple(_push_from(p, i, where) for i, p in enumerate(_list_of_tables(data.get("pushes", []), where)))
        name = data.get("name", default_name)
        description = data.get("description", "")
        if not isinstance(description, str):
            raise InvalidInputError(f"{where}: field 'description' must be a string, got {description!r}")
        terrain = terrain_from_dict(data["terrain"]) if "terrain" in data else None
        return Scenario(name=name, duration=data["duration"], speed=speed, apex=data.get("apex", 0.41),
                        pushes=pushes, description=description, terrain=terrain)
    except InvalidInputError as exc:
        msg = str(exc)
        raise InvalidInputError(msg if msg.startswith(where) else f"{where}: {msg}") from None


def _speed_from(value, where: str) -> SpeedSchedule:
    if isinstance(value, dict):
        unknown = set(value) - _SPEED_KEYS
        if unknown:
            raise InvalidInputError(f"{where}: unknown field(s) {sorted(unknown)} in [speed]; valid: {sorted(_SPEED_KEYS)}")
        for key in ("times", "values"):
            if key not in value:
                raise InvalidInputError(f"{where}: missing field 'speed.{key}' (a list of numbers)")
            if not isinstance(value[key], list):
                raise InvalidInputError(f"{where}: field 'speed.{key}' must be a list of numbers, got {value[key]!r}")
            for v in value[key]:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise InvalidInputError(f"{where}: field 'speed.{key}' must hold numbers, got {v!r}")
        try:
            return SpeedSchedule(tuple(float(t) for t in value["times"]), tuple(float(v) for v in value["values"]),
                                 value.get("interpolation", "step"))
        except InvalidInputError as exc:
            raise InvalidInputError(f"{where}: field 'speed': {exc}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInputError(f"{where}: field 'speed' must be a number in m/s or a [speed] table with 'times' "
                                f"and 'values', got {value!r}")
    _check_range("speed", value, SPEED_RANGE, "m/s")
    return SpeedSchedule.constant(float(value))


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
