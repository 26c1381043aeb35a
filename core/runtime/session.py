"""Running a scenario: the stack built from component names and options, the closed loop, and
its outputs (metrics.json, log.npz, figures).

This is what ``flatslip run`` and every tool (compare, sweep, bench, the conformance kit) call;
the public face is :mod:`flatslip.core.api`.

Outputs written into ``out``:

* ``metrics.json``: ``backend``, ``scenario``, ``plugins`` (kind -> name), ``plugin_options``
  (kind -> {option: value}, from ``--set`` and ``--stack``), ``strict``, ``duration_s``,
  ``fell``, ``fall_time_s``, ``fall_reason``, ``n_stances``, ``flight_vx_error_mps``,
  ``apex_error_m``, ``max_lateral_drift_m``, ``max_yaw_drift_rad``, ``realtime_factor``,
  ``timing_ms`` (per layer: p50, p99, max), ``timing`` (per-layer statistics and deadline
  misses, :func:`flatslip.core.runtime.telemetry.layer_summary`), ``criteria`` (the scenario's pass
  criteria, judged on the log), ``passed``, ``error``, ``events`` (every
  :class:`~flatslip.core.events.RunEvent`: ``t``, ``layer``, ``kind``, ``message``, ``fatal``),
  ``events_dropped``, ``wbc_failures``, ``mpc_failures``, ``status`` (the exit status) and
  ``status_meaning``, ``complete`` (the whole duration was run), ``partial`` (true in the
  files written while the run goes on), ``perturbations``, ``sensor_noise``, ``seed``,
  ``model``, ``versions``.
* ``log.npz``: arrays at the WBC rate (:mod:`flatslip.core.runtime.runner`, "Log arrays"), ground
  truth and the estimate the controller saw.
* PNG figures: ``velocity_height.png`` (Fig. 3), ``command_tracking.png`` (Fig. 4),
  ``top_view.png`` (CoM path, footholds and the commanded path seen from above), for
  runs with pushes ``push.png`` (Figs. 5 and 6), and when the controller's estimate differs
  from the simulator's state (an estimator other than ``ground_truth``, or state noise)
  ``estimation.png`` (estimated against true CoM velocity, CoM height error).

``metrics.json`` and ``log.npz`` are written every ``--flush-interval`` s of simulated time
while the run goes on (``partial: true``), and at the end; each write goes to a temporary file
in the same folder that then replaces the old one (``os.replace``), so the files on disk are
always complete and readable, even when the process is killed. An interrupted run
(Ctrl-C / SIGINT, SIGTERM) writes its outputs up to the last whole control tick.

Exit status (:data:`EXIT_STATUS`):

* 0: the run completed without a fall;
* 1: the robot fell (outputs written up to the fall);
* 2: bad input, nothing run (unknown plugin/backend, bad scenario file, out-of-range or
  non-finite command, model that does not load; the message names what is wrong);
* 3: a plugin failed (raised, returned non-finite values or wrong shapes): outputs up to the
  failure, the event in ``metrics.json``; or a plugin could not be created (nothing run); or
  the runner itself failed unexpectedly (an event of layer ``runner``);
* 4: the simulator failed or diverged (non-finite state, energy blow-up);
* 5: strict runs only (:data:`STRICT_STATUS`): no fall, but a pass criterion failed;
* 130: interrupted by SIGINT (Ctrl-C); 143: terminated by SIGTERM.

Declared plugin failures that have a documented fallback (a failed QP in the MPC or the WBC,
a planner raising a solver error) do not stop the run: they are non-fatal ``events``.
"""

from __future__ import annotations

import functools
import json
import math
from importlib import metadata
from pathlib import Path

import numpy as np

from flatslip.core.errors import FlatslipError, InvalidInputError, PluginError, UnknownComponentError, did_you_mean
from flatslip.core.interfaces import KINDS
from flatslip.core.runtime.outputs import atomic_write, json_default
from flatslip.core.terrain import TerrainHeightMap

DEFAULTS = {
    "backend": "mujoco",
    "estimator": "ground_truth",
    "stance_planner": "flat_slip",
    "foothold_planner": "flat_slip_value",
    "mpc": "srb_convex",
    "wbc": "tsc_qp",
    "terrain": "none",
}


#: Exit status of a run that completed without a fall but failed a pass criterion, when it is
#: run strictly (``flatslip run --strict``, ``run_scenario(strict=True)``). Not the default: an
#: exploratory run reports its criteria and exits on what happened (fall, failure); CI asks
#: for ``--strict``.
STRICT_STATUS = 5

#: Exit statuses of ``flatslip run`` (module docstring).
EXIT_STATUS: dict[int, str] = {
    0: "completed without a fall",
    1: "the robot fell",
    2: "bad input, nothing run",
    3: "a plugin failed",
    4: "the simulator failed or diverged",
    5: "a pass criterion failed (--strict)",
    130: "interrupted (SIGINT)",
    143: "terminated (SIGTERM)",
}

@functools.cache
def _version(dist: str) -> str | None:
    # Cached: importlib.metadata scans the installed distributions (4 ms), and metrics.json is
    # written at every flush of a run; what is installed does not change while a process runs.
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def initial_state(robot, command):
    """The start of every run: the robot at the top of a flight, legs at the nominal posture.

    The CoM starts 3 cm above the commanded apex, moving at the commanded speed, so the swing
    legs have time to reach the first planned foothold before touchdown.
    """
    from flatslip.core.conventions import quat_from_euler_zyx
    from flatslip.core.types import RobotState

    com_offset = np.asarray(robot.nominal_com, float)
    z = command.apex_height + 0.03 - com_offset[2]
    # Facing the commanded heading, moving at the commanded forward and lateral speeds, with the
    # CoM above the world origin as at heading 0.
    c, s = math.cos(command.heading), math.sin(command.heading)
    e, n = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    base = -com_offset[0] * e - com_offset[1] * n
    return RobotState.make(base_pos=[base[0], base[1], z],
                           base_quat=quat_from_euler_zyx(np.array([0.0, 0.0, command.heading])),
                           base_lin_vel=command.speed * e + command.lateral_speed * n, q=robot.nominal_q)


def validate_names(names: dict, registry=None) -> None:
    """Raise :class:`InvalidInputError` listing the available names for any unknown component."""
    from flatslip.core.registry import get_registry

    registry = registry or get_registry()
    for kind, name in names.items():
        try:
            registry.get(kind, name)
        except UnknownComponentError as exc:
            raise InvalidInputError(str(exc)) from None


def build_stack(names: dict | None, robot, registry=None, options: dict | None = None,
                backend_options: dict | None = None, kinds: tuple[str, ...] | None = None) -> dict:
    """Create the components of one stack: the single place where a stack is assembled.

    Args:
        names: Component name by layer kind; kinds not given take :data:`DEFAULTS`.
        robot: The :class:`~flatslip.core.robot.RobotModel` every component is built for.
        registry: The component registry (default: the process-wide one).
        options: User options by kind, ``{kind: {option: value}}``, as accepted by each
            component's factory (``flatslip run --set KIND.OPTION=VALUE``).
        backend_options: A run's perturbations for the backend's factory (``friction``,
            ``payload_mass``), merged into ``options["backend"]``.
        kinds: Build only these kinds, in stack order (default: every kind).

    Returns:
        ``{kind: component}`` in the order of :data:`~flatslip.core.interfaces.KINDS` (the
        foothold planner is offered the stance planner built before it).

    Raises:
        InvalidInputError: An unknown name or option, before anything is built; the message
            lists the valid ones. An option the backend does not accept for a perturbation means
            it cannot run that perturbation.
        PluginError: A component's constructor failed (exit status 3).
    """
    from flatslip.core.registry import check_options, get_registry

    registry = registry or get_registry()
    names = {**DEFAULTS, **(names or {})}
    kinds = tuple(k for k in KINDS if kinds is None or k in kinds)
    options = {k: dict(v) for k, v in (options or {}).items()}
    unknown_kinds = sorted(set(options) - set(KINDS))
    if unknown_kinds:
        raise InvalidInputError(f"options for unknown layer kind {unknown_kinds[0]!r}"
                                f"{did_you_mean(unknown_kinds[0], KINDS)}; kinds: {', '.join(KINDS)}")
    if backend_options:
        options["backend"] = {**options.get("backend", {}), **backend_options}
    validate_names({k: names[k] for k in kinds}, registry)
    for kind in kinds:
        check_options(registry.get(kind, names[kind]), options.get(kind, {}))

    def create(kind: str, context: dict | None = None):
        # A component that cannot be built is a plugin failure (exit status 3), unless it
        # rejects its input with InvalidInputError (bad input, 2); nothing has run yet.
        try:
            return registry.create(kind, names[kind], robot, context=context, **options.get(kind, {}))
        except FlatslipError:
            raise
        except Exception as exc:  # noqa: BLE001 - any plugin constructor bug becomes one clear error
            raise PluginError(kind, "exception", f"{kind} {names[kind]!r} could not be created for model "
                              f"{getattr(robot, 'name', robot)!r}: {type(exc).__name__}: {exc}") from exc

    comps: dict = {}
    for kind in kinds:
        context = {"stance_planner": comps["stance_planner"]} if "stance_planner" in comps else None
        comps[kind] = create(kind, context if kind == "foothold_planner" else None)
    return comps


def parse_set_options(items: list[str]) -> dict[str, dict]:
    """Component options from ``KIND.OPTION=VALUE`` strings (``--set``), as ``{kind: {option: value}}``.

    ``VALUE`` is read as a TOML value (``80``, ``0.5``, ``true``, ``"daqp"``, ``[1, 2]``); a bare
    word that is no TOML value is taken as a string. Whether the component accepts the option is
    checked when the stack is built (:func:`build_stack`).
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    out: dict[str, dict] = {}
    for item in items:
        key, sep, text = item.partition("=")
        kind, dot, option = key.strip().partition(".")
        if not (sep and dot and kind and option):
            raise InvalidInputError(f"--set {item!r}: expected KIND.OPTION=VALUE, e.g. wbc.com_kp=80; "
                                    f"kinds: {', '.join(KINDS)}")
        if kind not in KINDS:
            raise InvalidInputError(f"--set {item!r}: unknown layer kind {kind!r}{did_you_mean(kind, KINDS)}; "
                                    f"kinds: {', '.join(KINDS)}")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out.setdefault(kind, {})[option.strip()] = value
    return out


def load_model(model=None):
    """The robot model: None (``point_biped``), a shipped model name, a robot.toml path or a
    folder holding one, or a :class:`~flatslip.core.robot.RobotModel` (returned as is).

    Raises:
        InvalidInputError: The model does not exist or does not load (the message says why).
    """
    from flatslip.core.robot import RobotModel
    from flatslip.models import available_robots, load_robot, load_robot_from

    if model is None:
        return load_robot()
    if isinstance(model, RobotModel):
        return model
    text = str(model)
    try:
        if text in available_robots():
            return load_robot(text)
        path = Path(text)
        if not path.exists():
            raise InvalidInputError(f"no such file or folder; give a robot.toml, a folder holding one, or one of "
                                    f"the shipped models: {', '.join(available_robots())}")
        return load_robot_from(path)
    except InvalidInputError as exc:
        raise InvalidInputError(f"model {text!r} does not load: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any parse/physics error in a model file is bad input
        raise InvalidInputError(f"model {text!r} does not load: {type(exc).__name__}: {exc}") from None


def status_of(result) -> int:
    """The exit status (:data:`EXIT_STATUS`) of a :class:`~flatslip.core.runtime.runner.RunResult`."""
    fatal = result.fatal_event
    if fatal is not None:
        if fatal.kind == "interrupted":
            return 143 if "SIGTERM" in fatal.message else 130
        return 4 if fatal.layer == "backend" else 3
    return 1 if result.fell else 0


def run_scenario(scenario, names: dict | None = None, out: Path | None = None, progress=None,
                 plots: bool = True, registry=None, perturbations=None, seed: int | None = None,
                 model=None, flush_interval: float = 1.0, options: dict | None = None,
                 speed_adaptation=None, strict: bool = False, branches=None,
                 summary_only: bool = False) -> tuple[int, dict, dict]:
    """Run ``scenario`` with the components ``names`` (kind -> name, defaults for missing kinds).

    Args:
        scenario: A :class:`~flatslip.core.runtime.scenarios.Scenario`.
        names: Component names by kind; missing kinds take :data:`DEFAULTS`.
        out: Output folder (metrics.json, log.npz, figures), or None to write nothing.
        progress: ``progress(t, duration)`` called about twice per second.
        plots: Write the figures (at the end only).
        registry: The component registry (default: the process-wide one).
        perturbations: :class:`~flatslip.core.runtime.runner.Perturbations`, or None for none
            (noise-free sensors; ``flatslip run`` defaults to ``SensorNoise.default()``).
            ``friction`` and ``payload_mass`` are passed to the backend (only when set); a
            backend whose factory does not accept them is bad input.
        seed: Seed of the sensor and state noise; replaces ``perturbations.sensor_seed``
            when given (None keeps it).
        model: See :func:`load_model`.
        options: Component options by kind, ``{kind: {option: value}}`` (:func:`build_stack`);
            recorded in metrics.json as ``plugin_options``.
        flush_interval: With ``out``, metrics.json and log.npz are rewritten (atomically) every
            this many s of simulated time while the run goes on.
        speed_adaptation: The controller's speed regulation
            (:class:`~flatslip.core.control.controller.SpeedAdaptation`), None for the default
            (``SpeedAdaptation.off()`` is how its feedforward is identified).
        strict: A run that would exit 0 but failed one of the scenario's criteria gets
            :data:`STRICT_STATUS` (recorded as ``strict`` and ``status`` in metrics.json).
        branches: Pushes at which the process forks
            (:class:`~flatslip.core.runtime.runner.PushBranches`, ``flatslip sweep``'s fork
            executor): each process returns its own run, judged against ``scenario``.
        summary_only: Compute only the trajectory summary of the metrics (fall, stances, speed,
            apex and lateral drift; ``estimation_error`` absent, ``path_error_*``,
            ``max_yaw_drift_rad``, ``timing`` and ``criteria`` None, ``timing_ms`` empty, unless
            ``strict`` needs the criteria), what a sweep's record keeps: ~70 ms less per 4 s
            run. Only without ``out`` (a metrics.json on disk is always whole).

    Returns:
        (exit status, metrics dict, log arrays); exit status as in :data:`EXIT_STATUS`.

    Raises:
        InvalidInputError: Bad input (unknown names, bad perturbations, a model that does not
            load); nothing is run.
    """
    from dataclasses import replace

    from flatslip.core.control.controller import build_controller
    from flatslip.core.runtime.runner import Perturbations, simulate

    names = {**DEFAULTS, **(names or {})}
    perturbations = replace(perturbations) if perturbations is not None else Perturbations()
    if seed is not None:
        perturbations = replace(perturbations, sensor_seed=seed)
    perturbations.validate()
    if summary_only and out is not None:
        raise InvalidInputError("summary_only computes part of metrics.json: give out=None, or summary_only=False "
                                "to write the outputs")
    if not (isinstance(flush_interval, (int, float)) and math.isfinite(flush_interval) and flush_interval > 0):
        raise InvalidInputError(f"flush_interval must be a positive number of seconds, got {flush_interval!r}")
    robot = load_model(model)
    backend_options = {}
    if perturbations.friction is not None:
        backend_options["friction"] = float(perturbations.friction)
    if perturbations.payload_mass:
        backend_options["payload_mass"] = float(perturbations.payload_mass)
    terrain = getattr(scenario, "terrain", None)
    if terrain is not None:
        backend_options["terrain"] = terrain
    validate_names(names, registry)
    if perturbations.sensor_noise is not None:
        from flatslip.core.runtime.runner import _sensor_model

        _sensor_model(perturbations)  # bad noise is bad input: raise before building anything
    comps = build_stack(names, robot, registry, options=options, backend_options=backend_options)
    backend = comps["backend"]
    info = {"names": names, "scenario": scenario, "perturbations": perturbations, "robot": robot,
            "options": {k: dict(v) for k, v in (options or {}).items() if v}, "strict": bool(strict),
            "summary_only": bool(summary_only)}
    version = None
    try:
        version = backend.version
        mu = perturbations.friction if perturbations.friction is not None else robot.mu
        try:
            height_map = comps["terrain"].height_map(terrain, float(mu))
        except FlatslipError:
            raise
        except Exception as exc:  # noqa: BLE001 - a provider's bug is a plugin failure
            raise PluginError("terrain", "exception", f"terrain {names['terrain']!r}: height_map() failed: "
                              f"{type(exc).__name__}: {exc}") from exc
        controller = build_controller(robot, comps["stance_planner"], comps["foothold_planner"], comps["mpc"],
                                      comps["wbc"], scenario.command, speed_adaptation=speed_adaptation,
                                      terrain=height_map)
        state0 = initial_state(robot, scenario.command(0.0))

        arrays = _GrowingLogArrays()

        def flush(partial) -> None:
            log = _log_arrays(partial, scenario, arrays)
            metrics = _metrics(partial, log, controller, info, version, partial=True)
            write_outputs(out, metrics, log, scenario, plots=False, compress=False)

        result = simulate(backend, comps["estimator"], controller, state0, scenario.duration,
                          pushes=list(scenario.pushes), progress=progress, perturbations=perturbations,
                          on_flush=flush if out is not None else None, flush_interval=flush_interval,
                          ground=None if terrain is None else TerrainHeightMap(terrain), branches=branches)
    finally:
        backend.close()
    log = _log_arrays(result, scenario, arrays if out is not None else None)
    metrics = _metrics(result, log, controller, info, version, partial=False)
    if out is not None:
        write_outputs(out, metrics, log, scenario, plots, robot=robot)
    return metrics["status"], metrics, log


class _GrowingLogArrays:
    """``RunLog.arrays()`` of a log that grows between calls (the flushes of one run), converting
    only the rows appended since the previous call and joining them to the arrays kept from it.

    Why: a flush every second converted the whole log so far again, a cost that grows with the
    square of the run's length (0.17 s of the loop of an 8 s run here). The rows are converted
    by ``RunLog.arrays()`` itself, on a log holding only the new rows, so the joined arrays are
    its arrays, value for value and dtype for dtype (tests/test_cli_run.py compares them at every
    flush); whatever does not fit that pattern is converted whole.
    """

    _WHOLE = ("pushes", "push_phase")  # few rows, converted whole each time

    def __init__(self) -> None:
        self.log = None
        self.rows = 0
        self.kept: dict[str, np.ndarray] = {}

    def __call__(self, log) -> dict:
        import dataclasses

        if not dataclasses.is_dataclass(log) or (self.log is not None and log is not self.log):
            return log.arrays()
        per_tick = [f.name for f in dataclasses.fields(log) if f.name not in self._WHOLE]
        if not all(isinstance(getattr(log, k), list) for k in per_tick):
            return log.arrays()
        n = min(len(getattr(log, k)) for k in per_tick)
        new = dataclasses.replace(log, **{k: getattr(log, k)[self.rows:n] for k in per_tick}).arrays()
        out = dict(new)
        if self.rows:
            for k in per_tick:
                old, add = self.kept.get(k), new.get(k)
                if old is None or add is None or (len(add) and (add.dtype != old.dtype or add.shape[1:] != old.shape[1:])):
                    return log.arrays()
                out[k] = np.concatenate([old, add]) if len(add) else old
        self.log, self.rows, self.kept = log, n, {k: out[k] for k in per_tick if k in out}
        return out


def _log_arrays(result, scenario, arrays: _GrowingLogArrays | None = None) -> dict:
    """The log's arrays (``arrays``: the converter of a run's flushes, None: all rows now); with
    a terrain, ``terrain_json`` (its :meth:`TerrainSpec.to_json`, a 0-d string array) so that a
    log alone says what ground it ran on (:func:`terrain_of_log`)."""
    log = result.log.arrays() if arrays is None else arrays(result.log)
    terrain = getattr(scenario, "terrain", None)
    if terrain is not None:
        log["terrain_json"] = np.array(terrain.to_json())
    return log


def _metrics(result, log: dict, controller, info: dict, version, partial: bool) -> dict:
    """metrics.json of a (possibly partial) :class:`~flatslip.core.runtime.runner.RunResult`."""
    from flatslip.core.analysis import criteria as C
    from flatslip.core.analysis.metrics import compute_metrics, timing_summary

    names, scenario, perturbations = info["names"], info["scenario"], info["perturbations"]
    summary = info.get("summary_only", False)
    metrics = {"backend": names["backend"], "scenario": scenario.name,
               "plugins": {k: names[k] for k in DEFAULTS if k != "backend"},
               "plugin_options": info["options"]}
    if len(log["t"]) > 1 and not partial:
        metrics.update(compute_metrics(log, scenario.apex, fell=result.fell, fall_time_s=result.fall_time,
                                       robot=info["robot"], command=C.scenario_command(scenario, log["t"]),
                                       estimation=not summary, path=not summary, yaw=not summary))
    elif len(log["t"]) > 1:
        # While the run goes on only what is cheap (the log is the data): the trajectory
        # metrics cost ~0.1 s per flush on a 10 s log, 10 % of the run at one flush per second.
        metrics.update({"duration_s": float(log["t"][-1] - log["t"][0]), "fell": result.fell,
                        "fall_time_s": result.fall_time, "n_stances": None})
    else:
        metrics.update({"duration_s": 0.0, "fell": result.fell, "fall_time_s": result.fall_time, "n_stances": 0})
    judge = len(log["t"]) > 1 and not partial and (not summary or info.get("strict"))
    crit = C.evaluate(scenario, log, result.fell) if judge else []
    status = status_of(result)
    if info.get("strict") and status == 0 and any(not c.passed for c in crit):
        status = STRICT_STATUS
    timing = None
    if not partial and not summary:  # the statistics of every call: at the end only
        from flatslip.core.runtime.telemetry import layer_summary

        timing = layer_summary(result.timings, sim_time=result.sim_time, wall_time=result.wall_time)
    pert = perturbations.as_dict()
    metrics.update({
        "fall_reason": result.fall_reason,
        "realtime_factor": result.sim_time / result.wall_time if result.wall_time > 0 else None,
        "wall_time_s": result.wall_time,
        "timing_ms": {k: timing_summary(v) for k, v in result.timings.items()} if not (partial or summary) else {},
        "timing": timing,
        "criteria": [c.as_dict() for c in crit] if judge or not summary else None,
        "passed": (bool(crit) and C.passed(crit) and result.error is None and not result.interrupted
                   if judge or not summary else None),
        "error": result.error,
        "events": [e.as_dict() for e in result.events],
        "events_dropped": result.events_dropped,
        "wbc_failures": controller.wbc_failures,
        "mpc_failures": controller.stack.mpc_failures,
        "status": status if not partial else None,
        "strict": info.get("strict", False),
        "status_meaning": EXIT_STATUS[status] if not partial else "running",
        "complete": bool(result.complete),
        "partial": partial,
        "perturbations": pert,
        "sensor_noise": pert["sensor_noise"],
        "seed": pert["sensor_seed"],
        "model": str(info["robot"].name),
        "scenario_definition": scenario.as_dict(),
        "terrain": None if getattr(scenario, "terrain", None) is None else scenario.terrain.as_dict(),
        "versions": {"flatslip": _version("flatslip"), "simulator": version, "numpy": np.__version__},
    })
    return metrics


def write_outputs(out: Path, metrics: dict, log: dict, scenario, plots: bool = True, robot=None,
                  compress: bool = True) -> None:
    """metrics.json, log.npz (each written atomically) and the figures into ``out``.

    The log goes first: a metrics.json on disk never describes a log that is not there. The
    flushes during a run write log.npz uncompressed (``compress=False``: zlib on the whole log
    every second cost more than the physics); the final write compresses it.
    """
    from flatslip.core.analysis import plots as P
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "log.npz", lambda fh: (np.savez_compressed if compress else np.savez)(fh, **log))
    text = json.dumps(metrics, indent=2, default=json_default) + "\n"
    atomic_write(out / "metrics.json", lambda fh: fh.write(text.encode("utf-8")))
    if plots and len(log["t"]) > 1:
        title = f"{metrics['backend']} / {scenario.name}"
        P.plot_velocity_height(log, out / "velocity_height.png", title)
        from flatslip.core.analysis.criteria import command_arrays

        commands = command_arrays(scenario, log["t"])
        P.plot_command_tracking(log, out / "command_tracking.png", title, commands)
        P.plot_top_view(log, out / "top_view.png", commands, title)
        if len(log["pushes"]):
            lateral = abs(log["pushes"][0, 2]) > abs(log["pushes"][0, 3])
            P.plot_push(log, out / "push.png", lateral=lateral, title=title)
        from flatslip.core.analysis.metrics import has_estimates

        # Only when the controller's belief differs from the simulator (not for ground_truth
        # without state noise, where the figure would show one curve twice).
        if has_estimates(log) and not (np.array_equal(log["est_base_pos"], log["base_pos"])
                                       and np.array_equal(log["est_base_lin_vel"], log["base_vel"])):
            P.plot_estimation(log, out / "estimation.png", robot=robot, title=title)


def sensor_noise_from(value: str):
    """The ``--sensor-noise`` option: ``"default"``, ``"off"`` or a TOML file."""
    from flatslip.core.runtime.sensors import SensorNoise

    if value == "default":
        return SensorNoise.default()
    if value == "off":
        return SensorNoise.off()
    path = Path(value)
    if not path.is_file():
        raise InvalidInputError(f"--sensor-noise must be 'default', 'off' or a TOML file, got {value!r} "
                                f"(no such file)")
    try:
        return SensorNoise.from_toml(path)
    except InvalidInputError as exc:
        raise InvalidInputError(f"--sensor-noise: {exc}") from None
