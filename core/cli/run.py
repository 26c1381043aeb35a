"""``flatslip run``: the main job. The full robot runs a scenario on a simulator backend.

Writes into ``--out`` (default ``runs/<backend>-<scenario>-<time>``) what
:func:`flatslip.core.runtime.session.run_scenario` writes: ``metrics.json``, ``log.npz`` (both
rewritten atomically every ``--flush-interval`` s and at the end) and the PNG figures; that
module's docstring lists their contents.

Exit status (:data:`EXIT_STATUS`):

* 0: the run completed without a fall;
* 1: the robot fell (outputs written up to the fall);
* 2: bad input, nothing run (unknown plugin/backend, bad scenario file, out-of-range or
  non-finite command, model that does not load; the message names what is wrong);
* 3: a plugin failed (raised, returned non-finite values or wrong shapes): outputs up to the
  failure, the event in ``metrics.json``; or a plugin could not be created (nothing run); or
  the runner itself failed unexpectedly (an event of layer ``runner``);
* 4: the simulator failed or diverged (non-finite state, energy blow-up);
* 5: with ``--strict`` only: the run completed without a fall but a pass criterion of the
  scenario failed (``criteria`` in ``metrics.json``; a push that was never applied is a failed
  criterion). Without ``--strict`` such a run exits 0 and its summary marks the failed
  criterion ``[FAIL]``; ``passed`` in ``metrics.json`` is false either way.
* 130: interrupted by SIGINT (Ctrl-C); 143: terminated by SIGTERM.

Declared plugin failures that have a documented fallback (a failed QP in the MPC or the WBC,
a planner raising a solver error) do not stop the run: they are non-fatal ``events``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from flatslip.core.cli._outputs import add_overwrite_argument, prepare_out
from flatslip.core.cli._progress import frame_progress, progress_line
from flatslip.core.cli._stack import add_command_arguments, add_name_arguments, add_option_arguments, check_stack, stack_from_args
from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.session import (
    EXIT_STATUS,
    STRICT_STATUS,
    load_model,
    run_scenario,
    sensor_noise_from,
)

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
    p.add_argument("--scenario", default="fixed-speed", help="built-in scenario name or a .toml file (default: fixed-speed)")
    add_command_arguments(p)
    p.add_argument("--duration", type=float, default=None, help="simulated time, s")
    p.add_argument("--model", default=None, metavar="NAME|PATH",
                   help="robot model: a shipped model name, a robot.toml or a folder holding one "
                        "(default: point_biped)")
    add_name_arguments(p)
    p.add_argument("--sensor-noise", default="default", metavar="{default,off,PATH.toml}",
                   help="noise of the IMU and encoders the estimator reads (flatslip.core.runtime.sensors): "
                        "'default' (SensorNoise.default(); the ground_truth estimator ignores the "
                        "sensors), 'off', or a TOML file (its [sensor_noise] table or top level)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor and state noise (default: 0)")
    p.add_argument("--friction", type=float, default=None, help="ground friction coefficient (default: the model's)")
    p.add_argument("--payload", type=float, default=0.0,
                   help="mass added to the base, kg; negative for a lighter base, down to half the base's mass "
                        "(default: 0)")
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
    p.add_argument("--html", metavar="FILE.html", default=None,
                   help="also write an interactive 3D replay, one self-contained HTML file (no display needed)")
    p.add_argument("--viewer", action="store_true",
                   help="play the run in MuJoCo's viewer when it has finished (needs a display)")
    add_option_arguments(p)
    add_overwrite_argument(p)
    p.add_argument("--strict", action="store_true",
                   help=f"a failed pass criterion of the scenario is exit status {STRICT_STATUS} (for CI); without it "
                        f"the criteria are reported and the exit status says only whether the run fell or failed")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_run)


def _summary(metrics: dict, out: Path, status: int) -> str:
    def fmt(v, unit="", digits=3):
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}{unit}"

    duration = metrics.get("duration_s") or 0.0
    window = min(5.0, duration)  # flatslip.core.analysis.metrics: the last 5 s, or the whole run if shorter
    fell = (f"fell at {metrics['fall_time_s']:.2f} s ({metrics.get('fall_reason')})" if metrics["fell"]
            else "did not fall")
    lines = [
        f"flatslip run: {metrics['backend']} / {metrics['scenario']} ({duration:.1f} s simulated, "
        f"{fmt(metrics.get('realtime_factor'), 'x real time', 1)})",
        f"  {fell}; {metrics.get('n_stances')} stances",
        f"  flight speed error over the last {window:.1f} s: {fmt(metrics.get('flight_vx_error_mps'), ' m/s')}, "
        f"apex error: {fmt(metrics.get('apex_error_m'), ' m')}",
    ]
    for c in metrics.get("criteria", []):
        value = c["value"]
        mark = "pass" if c["passed"] else "FAIL"
        if isinstance(value, bool):  # the name says it all ("no fall")
            lines.append(f"  [{mark}] {c['name']}")
        else:
            shown = f"{value:.3g}" if isinstance(value, float) else str(value)
            lines.append(f"  [{mark}] {c['name']}: {shown} (needs {c['limit']})")
    if metrics.get("error"):
        lines.append(f"  error: {metrics['error']}")
    others = [e for e in metrics.get("events", []) if not e["fatal"]]
    if others:
        kinds = sorted({f"{e['layer']} {e['kind']}" for e in others})
        lines.append(f"  events: {len(others) + metrics.get('events_dropped', 0)} worked around ({', '.join(kinds)}); "
                     f"see metrics.json")
    lines.append(f"  outputs: {out}  (exit status {status}: {EXIT_STATUS.get(status, '?')})")
    return "\n".join(lines)


def cmd_run(args: argparse.Namespace) -> int:
    """The ``flatslip run`` command; returns the exit status (:data:`EXIT_STATUS`)."""
    import signal

    from flatslip.core.runtime.runner import Perturbations
    from flatslip.core.runtime.scenarios import load_scenario

    scenario = load_scenario(args.scenario).with_overrides(
        speed=args.speed, apex=args.apex, duration=args.duration, lateral_speed=args.lateral_speed,
        yaw_rate=args.yaw_rate, heading=args.heading)
    names, options = stack_from_args(args)
    check_stack(names, options, model=args.model)  # unknown names, options and wrong types: before any folder is made
    robot = load_model(args.model)
    perturbations = Perturbations(friction=args.friction, payload_mass=args.payload,
                                  actuation_delay=args.actuation_delay, sensor_noise=sensor_noise_from(args.sensor_noise),
                                  sensor_seed=args.seed, state_noise=args.state_noise).validate()
    if args.seed < 0:
        raise InvalidInputError(f"--seed must be an integer >= 0, got {args.seed}")
    if perturbations.payload_mass < 0:
        # A lighter base has a limit the backend checks when it is built; check it here too so
        # that bad input runs nothing and creates no output folder (the URDF's base mass).
        import pinocchio as pin

        from flatslip.core.interfaces import Backend

        base = pin.buildModelFromUrdf(str(robot.urdf_path), pin.JointModelFreeFlyer()).inertias[1].mass
        Backend.check_payload("--payload", float(base), perturbations.payload_mass)
    if not (math.isfinite(args.flush_interval) and args.flush_interval > 0):
        raise InvalidInputError(f"--flush-interval must be a positive number of seconds, got {args.flush_interval}")
    if args.viewer:
        from flatslip.core.analysis.replay import require_display

        require_display("--viewer")
    if args.video and not str(args.video).lower().endswith(".mp4"):
        raise InvalidInputError(f"--video must name an .mp4 file, got {args.video!r}")
    if args.html and not str(args.html).lower().endswith((".html", ".htm")):
        raise InvalidInputError(f"--html must name an .html file, got {args.html!r}")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("runs") / f"{names['backend']}-{scenario.name}-{stamp}"
    prepare_out(out, args.overwrite)
    wall0 = time.perf_counter()

    def progress(t: float, duration: float) -> None:
        if not args.quiet:
            print("\r" + progress_line(f"{names['backend']} {scenario.name}", t, duration,
                                       time.perf_counter() - wall0), end="", file=sys.stderr, flush=True)

    def on_sigterm(signum, frame):
        # The runner stops at the next bytecode, writes the log up to there, exit status 143.
        raise KeyboardInterrupt("SIGTERM")

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        status, metrics, _ = run_scenario(scenario, names, out, progress, plots=not args.no_plots,
                                          perturbations=perturbations, model=robot, options=options,
                                          flush_interval=args.flush_interval, strict=args.strict)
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
        done = float(metrics.get("duration_s") or 0.0) if not metrics.get("complete") else scenario.duration
        # The runner reports about twice a second; the last report falls short of the end.
        print("\r" + progress_line(f"{names['backend']} {scenario.name}", done, scenario.duration,
                                   time.perf_counter() - wall0), file=sys.stderr)
    print(_summary(metrics, out, status))
    if args.video and status not in (130, 143):
        from flatslip.core.analysis.replay import render_video

        path = render_video(out, args.video, progress=None if args.quiet else frame_progress("video"))
        if not args.quiet:
            print(file=sys.stderr)
        print(f"  video: {path}")
    if args.html and status not in (130, 143):
        from flatslip.core.analysis.replay import write_html

        title = f"{names['backend']} / {scenario.name}"
        print(f"  html: {write_html(out, args.html, title=title)}")
    if args.viewer and status not in (130, 143):
        from flatslip.core.analysis.replay import view_log

        view_log(out)
    return status
