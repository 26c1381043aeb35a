"""``flatslip run``: the main job. The full robot runs a scenario on a simulator backend.

Writes into ``--out`` (default ``runs/<backend>-<scenario>-<time>``):

* ``metrics.json``: ``backend``, ``scenario``, ``plugins`` (kind -> name), ``duration_s``,
  ``fell``, ``fall_time_s``, ``fall_reason``, ``n_stances``, ``flight_vx_error_mps``,
  ``apex_error_m``, ``max_lateral_drift_m``, ``max_yaw_drift_rad``, ``realtime_factor``,
  ``timing_ms`` (per layer: p50, p99, max), ``timing`` (per-layer statistics and deadline
  misses, :func:`flatslip.core.runtime.telemetry.layer_summary`), ``criteria`` (the scenario's pass
  criteria, judged on the log), ``passed``, ``error``, ``events`` (every
  :class:`~flatslip.core.runtime.runner.RunEvent`: ``t``, ``layer``, ``kind``, ``message``, ``fatal``),
  ``events_dropped``, ``wbc_failures``, ``mpc_failures``, ``status`` (the exit status) and
  ``status_meaning``, ``complete`` (the whole duration was run), ``partial`` (true in the
  files written while the run goes on), ``perturbations``, ``sensor_noise``, ``seed``,
  ``model``, ``versions``.
* ``log.npz``: arrays at the WBC rate (:mod:`flatslip.core.runtime.runner`, "Log arrays"), ground
  truth and the estimate the controller saw.
* PNG figures: ``velocity_height.png`` (Fig. 3), ``command_tracking.png`` (Fig. 4), for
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
* 130: interrupted by SIGINT (Ctrl-C); 143: terminated by SIGTERM.

Declared plugin failures that have a documented fallback (a failed QP in the MPC or the WBC,
a planner raising a solver error) do not stop the run: they are non-fatal ``events``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from flatslip.core.errors import FlatslipError, InvalidInputError, PluginError, UnknownComponentError

DEFAULTS = {
    "backend": "mujoco",
    "estimator": "ground_truth",
    "stance_planner": "flat_slip",
    "foothold_planner": "flat_slip_value",
    "mpc": "srb_convex",
    "wbc": "tsc_qp",
}


#: Exit statuses of ``flatslip run`` (module docstring).
EXIT_STATUS: dict[int, str] = {
    0: "completed without a fall",
    1: "the robot fell",
    2: "bad input, nothing run",
    3: "a plugin failed",
    4: "the simulator failed or diverged",
    130: "interrupted (SIGINT)",
    143: "terminated (SIGTERM)",
}

_EPILOG = "exit status:\n" + "\n".join(f"  {k:>3}  {v}" for k, v in EXIT_STATUS.items()) + """

metrics.json and log.npz are rewritten atomically every --flush-interval s of simulated time
and at the end (also after a failure or an interrupt): the files always hold the run up to
that instant. Failures and fallbacks are listed in metrics.json under "events"."""


def add_parser(subparsers) -> None:
    """Register the ``run`` subcommand."""
    p = subparsers.add_parser(
        "run",
        help="run the full robot through a scenario on a simulator (the main job)",
        description="Closed-loop 3D running of the point-foot biped: planners, MPC and whole-body "
                    "controller on MuJoCo or PyBullet.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--backend", default=DEFAULTS["backend"], help="simulator backend (default: mujoco)")
    p.add_argument("--scenario", default="fixed-speed", help="built-in scenario name or a .toml file (default: fixed-speed)")
    p.add_argument("--speed", type=float, default=None, help="constant forward speed command, m/s (replaces the schedule)")
    p.add_argument("--apex", type=float, default=None, help="apex CoM height command, m")
    p.add_argument("--duration", type=float, default=None, help="simulated time, s")
    p.add_argument("--model", default=None, metavar="NAME|PATH",
                   help="robot model: a shipped model name, a robot.toml or a folder holding one "
                        "(default: point_biped)")
    p.add_argument("--stance-planner", default=DEFAULTS["stance_planner"], help="stance planner plugin")
    p.add_argument("--foothold-planner", default=DEFAULTS["foothold_planner"], help="foothold planner plugin")
    p.add_argument("--mpc", default=DEFAULTS["mpc"], help="MPC plugin")
    p.add_argument("--wbc", default=DEFAULTS["wbc"], help="whole-body controller plugin")
    p.add_argument("--estimator", default=DEFAULTS["estimator"], help="state estimator plugin")
    p.add_argument("--sensor-noise", default="default", metavar="{default,off,PATH.toml}",
                   help="noise of the IMU and encoders the estimator reads (flatslip.core.runtime.sensors): "
                        "'default' (SensorNoise.default(); the ground_truth estimator ignores the "
                        "sensors), 'off', or a TOML file (its [sensor_noise] table or top level)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor and state noise (default: 0)")
    p.add_argument("--friction", type=float, default=None, help="ground friction coefficient (default: the model's)")
    p.add_argument("--payload", type=float, default=0.0, help="mass added to the base, kg (default: 0)")
    p.add_argument("--actuation-delay", type=float, default=0.0, metavar="S",
                   help="delay of the joint torques, s, rounded to whole control ticks (default: 0)")
    p.add_argument("--state-noise", type=float, default=0.0, metavar="SCALE",
                   help="Gaussian noise on the estimate the controller sees, as a multiple of "
                        "flatslip.core.runtime.runner.STATE_NOISE_SIGMA (default: 0)")
    p.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                   help="write metrics.json and log.npz every S s of simulated time (default: 1)")
    p.add_argument("--out", default=None, help="output folder (default: runs/<backend>-<scenario>-<time>)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--video", metavar="FILE.mp4", default=None,
                   help="also render the run to an mp4 (offscreen, no display needed)")
    p.add_argument("--viewer", action="store_true",
                   help="play the run in MuJoCo's viewer when it has finished (needs a display)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_run)


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def initial_state(robot, command):
    """The start of every run: the robot at the top of a flight, legs at the nominal posture.

    The CoM starts 3 cm above the commanded apex, moving at the commanded speed, so the swing
    legs have time to reach the first planned foothold before touchdown.
    """
    from flatslip.core.types import RobotState

    com_offset = np.asarray(robot.extra.get("nominal_com", [0.0, 0.0, 0.0]), float)
    z = command.apex_height + 0.03 - com_offset[2]
    return RobotState.make(base_pos=[-com_offset[0], 0.0, z], base_lin_vel=[command.speed, 0.0, 0.0],
                           q=robot.nominal_q)


def validate_names(names: dict, registry=None) -> None:
    """Raise :class:`InvalidInputError` listing the available names for any unknown component."""
    from flatslip.core.registry import get_registry

    registry = registry or get_registry()
    for kind, name in names.items():
        try:
            registry.get(kind, name)
        except UnknownComponentError as exc:
            raise InvalidInputError(str(exc)) from None


def build_components(names: dict, robot, registry=None, backend_options: dict | None = None) -> dict:
    """Create the components named in ``names`` (kind -> name); unknown names raise
    :class:`InvalidInputError` listing the available ones, before anything is built.

    ``backend_options`` (``friction``, ``payload_mass``) go to the backend's factory; an option
    the backend does not accept is an :class:`InvalidInputError` (it would otherwise be
    dropped silently and the run would not be perturbed).
    """
    from flatslip.core.registry import _accepted_options, get_registry

    registry = registry or get_registry()
    validate_names(names, registry)
    backend_options = dict(backend_options or {})
    if backend_options:
        factory = registry.get("backend", names["backend"]).factory
        unsupported = sorted(set(backend_options) - set(_accepted_options(factory, backend_options)))
        if unsupported:
            raise InvalidInputError(f"backend {names['backend']!r} does not accept the option(s) {unsupported}; "
                                    f"it cannot run this perturbation")
    def create(kind: str, **options):
        # A component that cannot be built is a plugin failure (exit status 3), unless it
        # rejects its input with InvalidInputError (bad input, 2); nothing has run yet.
        try:
            return registry.create(kind, names[kind], robot, **options)
        except FlatslipError:
            raise
        except Exception as exc:  # noqa: BLE001 - any plugin constructor bug becomes one clear error
            raise PluginError(kind, "exception", f"{kind} {names[kind]!r} could not be created for model "
                              f"{getattr(robot, 'name', robot)!r}: {type(exc).__name__}: {exc}") from exc

    comps = {}
    comps["stance_planner"] = create("stance_planner")
    comps["foothold_planner"] = create("foothold_planner", stance_planner=comps["stance_planner"])
    for kind in ("mpc", "wbc", "estimator"):
        comps[kind] = create(kind)
    comps["backend"] = create("backend", **backend_options)
    return comps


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
                 model=None, flush_interval: float = 1.0) -> tuple[int, dict, dict]:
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
        flush_interval: With ``out``, metrics.json and log.npz are rewritten (atomically) every
            this many s of simulated time while the run goes on.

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
    if not (isinstance(flush_interval, (int, float)) and math.isfinite(flush_interval) and flush_interval > 0):
        raise InvalidInputError(f"flush_interval must be a positive number of seconds, got {flush_interval!r}")
    robot = load_model(model)
    backend_options = {}
    if perturbations.friction is not None:
        backend_options["friction"] = float(perturbations.friction)
    if perturbations.payload_mass:
        backend_options["payload_mass"] = float(perturbations.payload_mass)
    validate_names(names, registry)
    if perturbations.sensor_noise is not None:
        from flatslip.core.runtime.runner import _sensor_model

        _sensor_model(perturbations)  # bad noise is bad input: raise before building anything
    comps = build_components(names, robot, registry, backend_options)
    backend = comps["backend"]
    info = {"names": names, "scenario": scenario, "perturbations": perturbations, "robot": robot}
    version = None
    try:
        version = backend.version
        controller = build_controller(robot, comps["stance_planner"], comps["foothold_planner"], comps["mpc"],
                                      comps["wbc"], scenario.command)
        state0 = initial_state(robot, scenario.command(0.0))

        def flush(partial) -> None:
            log = partial.log.arrays()
            metrics = _metrics(partial, log, controller, info, version, partial=True)
            write_outputs(out, metrics, log, scenario, plots=False, compress=False)

        result = simulate(backend, comps["estimator"], controller, state0, scenario.duration,
                          pushes=list(scenario.pushes), progress=progress, perturbations=perturbations,
                          on_flush=flush if out is not None else None, flush_interval=flush_interval)
    finally:
        backend.close()
    log = result.log.arrays()
    metrics = _metrics(result, log, controller, info, version, partial=False)
    if out is not None:
        write_outputs(out, metrics, log, scenario, plots, robot=robot)
    return metrics["status"], metrics, log


def _metrics(result, log: dict, controller, info: dict, version, partial: bool) -> dict:
    """metrics.json of a (possibly partial) :class:`~flatslip.core.runtime.runner.RunResult`."""
    from flatslip.core.analysis import criteria as C
    from flatslip.core.analysis.metrics import compute_metrics, timing_summary

    names, scenario, perturbations = info["names"], info["scenario"], info["perturbations"]
    metrics = {"backend": names["backend"], "scenario": scenario.name,
               "plugins": {k: names[k] for k in DEFAULTS if k != "backend"}}
    if len(log["t"]) > 1 and not partial:
        metrics.update(compute_metrics(log, scenario.apex, fell=result.fell, fall_time_s=result.fall_time,
                                       robot=info["robot"]))
    elif len(log["t"]) > 1:
        # While the run goes on only what is cheap (the log is the data): the trajectory
        # metrics cost ~0.1 s per flush on a 10 s log, 10 % of the run at one flush per second.
        metrics.update({"duration_s": float(log["t"][-1] - log["t"][0]), "fell": result.fell,
                        "fall_time_s": result.fall_time, "n_stances": None})
    else:
        metrics.update({"duration_s": 0.0, "fell": result.fell, "fall_time_s": result.fall_time, "n_stances": 0})
    crit = C.evaluate(scenario, log, result.fell) if len(log["t"]) > 1 and not partial else []
    status = status_of(result)
    timing = None
    if not partial:  # the statistics of every call: at the end only
        from flatslip.core.runtime.telemetry import layer_summary

        timing = layer_summary(result.timings, sim_time=result.sim_time, wall_time=result.wall_time)
    pert = perturbations.as_dict()
    metrics.update({
        "fall_reason": result.fall_reason,
        "realtime_factor": result.sim_time / result.wall_time if result.wall_time > 0 else None,
        "wall_time_s": result.wall_time,
        "timing_ms": {k: timing_summary(v) for k, v in result.timings.items()} if not partial else {},
        "timing": timing,
        "criteria": [c.as_dict() for c in crit],
        "passed": bool(crit) and C.passed(crit) and result.error is None and not result.interrupted,
        "error": result.error,
        "events": [e.as_dict() for e in result.events],
        "events_dropped": result.events_dropped,
        "wbc_failures": controller.wbc_failures,
        "mpc_failures": controller.stack.mpc_failures,
        "status": status if not partial else None,
        "status_meaning": EXIT_STATUS[status] if not partial else "running",
        "complete": bool(result.complete),
        "partial": partial,
        "perturbations": pert,
        "sensor_noise": pert["sensor_noise"],
        "seed": pert["sensor_seed"],
        "model": str(info["robot"].name),
        "scenario_definition": scenario.as_dict(),
        "versions": {"flatslip": _version("flatslip"), "simulator": version, "numpy": np.__version__},
    })
    return metrics


def _atomic_write(path: Path, write) -> None:
    """``write(fileobj)`` into a temporary file next to ``path``, then replace ``path`` by it,
    so ``path`` is always either the old or the new complete file."""
    import os
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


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
    _atomic_write(out / "log.npz", lambda fh: (np.savez_compressed if compress else np.savez)(fh, **log))
    text = json.dumps(metrics, indent=2, default=_json_default) + "\n"
    _atomic_write(out / "metrics.json", lambda fh: fh.write(text.encode("utf-8")))
    if plots and len(log["t"]) > 1:
        title = f"{metrics['backend']} / {scenario.name}"
        P.plot_velocity_height(log, out / "velocity_height.png", title)
        P.plot_command_tracking(log, out / "command_tracking.png", title)
        if len(log["pushes"]):
            lateral = abs(log["pushes"][0, 2]) > abs(log["pushes"][0, 3])
            P.plot_push(log, out / "push.png", lateral=lateral, title=title)
        from flatslip.core.analysis.metrics import has_estimates

        # Only when the controller's belief differs from the simulator (not for ground_truth
        # without state noise, where the figure would show one curve twice).
        if has_estimates(log) and not (np.array_equal(log["est_base_pos"], log["base_pos"])
                                       and np.array_equal(log["est_base_lin_vel"], log["base_vel"])):
            P.plot_estimation(log, out / "estimation.png", robot=robot, title=title)


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _summary(metrics: dict, out: Path, status: int) -> str:
    def fmt(v, unit="", digits=3):
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}{unit}"

    lines = [
        f"flatslip run: {metrics['backend']} / {metrics['scenario']} ({metrics.get('duration_s', 0):.1f} s simulated, "
        f"{fmt(metrics.get('realtime_factor'), 'x real time', 1)})",
        f"  fell: {metrics['fell']}" + (f" at {metrics['fall_time_s']:.2f} s ({metrics.get('fall_reason')})" if metrics["fell"] else ""),
        f"  stances: {metrics.get('n_stances')}, flight speed error (last 5 s): {fmt(metrics.get('flight_vx_error_mps'), ' m/s')}, "
        f"apex error: {fmt(metrics.get('apex_error_m'), ' m')}",
    ]
    for c in metrics.get("criteria", []):
        value = c["value"]
        shown = f"{value:.3f}" if isinstance(value, float) else str(value)
        lines.append(f"  [{'pass' if c['passed'] else 'FAIL'}] {c['name']}: {shown} ({c['limit']})")
    if metrics.get("error"):
        lines.append(f"  error: {metrics['error']}")
    others = [e for e in metrics.get("events", []) if not e["fatal"]]
    if others:
        kinds = sorted({f"{e['layer']} {e['kind']}" for e in others})
        lines.append(f"  events: {len(others) + metrics.get('events_dropped', 0)} worked around ({', '.join(kinds)}); "
                     f"see metrics.json")
    lines.append(f"  outputs: {out}  (exit status {status}: {EXIT_STATUS.get(status, '?')})")
    return "\n".join(lines)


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


def cmd_run(args: argparse.Namespace) -> int:
    """The ``flatslip run`` command; returns the exit status (:data:`EXIT_STATUS`)."""
    import signal

    from flatslip.core.runtime.runner import Perturbations
    from flatslip.core.runtime.scenarios import load_scenario

    scenario = load_scenario(args.scenario).with_overrides(speed=args.speed, apex=args.apex, duration=args.duration)
    names = {"backend": args.backend, "estimator": args.estimator, "stance_planner": args.stance_planner,
             "foothold_planner": args.foothold_planner, "mpc": args.mpc, "wbc": args.wbc}
    validate_names(names)
    robot = load_model(args.model)
    perturbations = Perturbations(friction=args.friction, payload_mass=args.payload,
                                  actuation_delay=args.actuation_delay, sensor_noise=sensor_noise_from(args.sensor_noise),
                                  sensor_seed=args.seed, state_noise=args.state_noise).validate()
    if args.seed < 0:
        raise InvalidInputError(f"--seed must be an integer >= 0, got {args.seed}")
    if not (math.isfinite(args.flush_interval) and args.flush_interval > 0):
        raise InvalidInputError(f"--flush-interval must be a positive number of seconds, got {args.flush_interval}")
    if args.viewer:
        from flatslip.core.analysis.replay import require_display

        require_display("--viewer")
    out = Path(args.out) if args.out else Path("runs") / f"{args.backend}-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInputError(f"--out {str(out)!r} cannot be created: {exc}") from None
    wall0 = time.perf_counter()

    def progress(t: float, duration: float) -> None:
        if args.quiet:
            return
        elapsed = time.perf_counter() - wall0
        bar = int(30 * min(t / duration, 1.0))
        print(f"\r{args.backend} {scenario.name} [{'#' * bar}{'.' * (30 - bar)}] {t:5.2f}/{duration:.2f} s "
              f"({t / elapsed if elapsed > 0 else 0:.1f}x real time)", end="", file=sys.stderr, flush=True)

    def on_sigterm(signum, frame):
        # The runner stops at the next bytecode, writes the log up to there, exit status 143.
        raise KeyboardInterrupt("SIGTERM")

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        status, metrics, _ = run_scenario(scenario, names, out, progress, plots=not args.no_plots,
                                          perturbations=perturbations, model=robot,
                                          flush_interval=args.flush_interval)
    except KeyboardInterrupt as exc:
        if exc.args != ("SIGTERM",):
            raise  # Ctrl-C outside the loop: flatslip.core.cli reports it, exit status 130
        # SIGTERM outside the loop (building the stack, or writing the final files and figures):
        # still 143, and the files on disk are the last complete (atomic) write.
        print(f"\nflatslip run: terminated (SIGTERM); the files in {out} are the last complete write",
              file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)
    if not args.quiet:
        print(file=sys.stderr)
    print(_summary(metrics, out, status))
    if args.video and status not in (130, 143):
        from flatslip.core.analysis.replay import render_video

        print(f"  video: {render_video(out, args.video)}")
    if args.viewer and status not in (130, 143):
        from flatslip.core.analysis.replay import view_log

        view_log(out)
    return status
