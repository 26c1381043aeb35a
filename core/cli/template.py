"""``flatslip template``: run the planning stack on the reduced-order SRB model.

The template is the whole planning side of flatslip (stance planner, foothold planner, convex
MPC, mode organizer) closed around the single-rigid-body simulator of
:mod:`flatslip.core.numerics.srb` instead of the full robot: a fast test bed for planners.

Writes into ``--out`` (default ``runs/template-<scenario>-<time>``):

* ``metrics.json``: ``fell``, ``fall_time_s``, ``n_stances``, ``flight_vx_error_mps`` and
  ``apex_error_m`` (over the last 5 s, :mod:`flatslip.core.analysis.metrics`), ``alternating``,
  ``max_lateral_drift_m``, ``max_yaw_drift_rad``, ``scenario``, ``plugins``, ``plugin_options``
  (``--set`` and ``--stack``), ``duration_s``,
  ``realtime_factor``, ``timing_ms`` (per layer: p50, p99, max), ``mpc_failures``.
* ``log.npz``: the run's arrays at the control rate (see
  :class:`flatslip.core.numerics.srb.SRBRunResult`): ``t``, ``com_pos``, ``com_vel``, ``base_quat``,
  ``base_omega``, ``contact``, ``foot_pos``, ``forces``, ``cmd_vx``, ``phase``, ``pushes``.

Exit status: 0 no fall, 1 the SRB fell, 2 bad input, 3 a plugin failed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from flatslip.core.cli._outputs import add_overwrite_argument, prepare_out
from flatslip.core.cli._stack import add_command_arguments, add_name_arguments, add_option_arguments, check_stack, stack_from_args
from flatslip.core.errors import FlatslipError

#: The layers the template runs (no WBC, estimator or simulator backend: the SRB model is the plant).
PLANNING_KINDS = ("stance_planner", "foothold_planner", "mpc")


def add_parser(subparsers) -> None:
    """Register the ``template`` subcommand."""
    p = subparsers.add_parser(
        "template",
        help="run the planning stack (planners + MPC) on the reduced-order SRB model",
        description="Closed loop of stance planner, foothold planner and convex MPC on a "
                    "single-rigid-body simulator (massless legs, point feet).",
    )
    p.add_argument("--scenario", default="fixed-speed", help="built-in scenario name or a .toml file (default: fixed-speed)")
    add_command_arguments(p)
    p.add_argument("--duration", type=float, default=None, help="simulated time, s")
    add_name_arguments(p, PLANNING_KINDS)
    add_option_arguments(p)
    add_overwrite_argument(p)
    p.add_argument("--out", default=None, help="output folder (default: runs/template-<scenario>-<time>)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run_template)


def build_planning_stack(stance_planner: str = "flat_slip", foothold_planner: str = "flat_slip_value",
                mpc: str = "srb_convex", robot=None, registry=None, options: dict | None = None):
    """A :class:`~flatslip.core.control.locomotion.LocomotionStack` from registered plugins
    (``options``: ``{kind: {option: value}}``, as ``flatslip template --set``).

    Raises:
        InvalidInputError: A name is not registered (the message lists the available ones).
    """
    from flatslip.core.control.locomotion import build_locomotion_stack
    from flatslip.core.runtime.session import build_stack

    c = build_stack({"stance_planner": stance_planner, "foothold_planner": foothold_planner, "mpc": mpc}, robot,
                    registry, options=options, kinds=PLANNING_KINDS)
    return build_locomotion_stack(robot, c["stance_planner"], c["foothold_planner"], c["mpc"])


def _load_robot():
    try:
        from flatslip.models import load_robot

        return load_robot()
    except Exception:  # noqa: BLE001 - the SRB loop runs on Table I without a robot model
        return None


def run_template(args: argparse.Namespace) -> int:
    """Run the template loop and write its outputs; returns the exit status."""
    from flatslip.core.analysis.metrics import compute_metrics, timing_summary
    from flatslip.core.numerics.srb import run_reduced_order
    from flatslip.core.runtime.scenarios import load_scenario

    scenario = load_scenario(args.scenario).with_overrides(
        speed=args.speed, apex=args.apex, duration=args.duration, lateral_speed=args.lateral_speed,
        yaw_rate=args.yaw_rate, heading=args.heading)
    names, options = stack_from_args(args, PLANNING_KINDS)
    check_stack(names, options)
    robot = _load_robot()
    stack = build_planning_stack(names["stance_planner"], names["foothold_planner"], names["mpc"], robot,
                                 options=options)
    out = Path(args.out) if args.out else Path("runs") / f"template-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    prepare_out(out, args.overwrite)

    def progress(t: float, duration: float) -> None:
        if not args.quiet:
            print(f"\rtemplate {scenario.name}: {t:6.2f} / {duration:.2f} s", end="", file=sys.stderr, flush=True)

    status, error = 0, None
    try:
        result = run_reduced_order(scenario, stack, progress=progress)
    except FlatslipError as exc:
        status, error, result = 3, f"{type(exc).__name__}: {exc}", None
    if not args.quiet:
        print(file=sys.stderr)
    metrics: dict = {"scenario": scenario.name, "scenario_definition": scenario.as_dict(),
                     "plugins": dict(names), "plugin_options": options,
                     "error": error}
    if result is not None:
        from flatslip.core.analysis.criteria import scenario_command

        metrics.update(compute_metrics(result.log, scenario.apex, fell=result.fell, fall_time_s=result.fall_time,
                                       command=scenario_command(scenario, result.log["t"])))
        sim_time = float(result.log["t"][-1]) if result.log["t"].size else 0.0
        metrics["realtime_factor"] = sim_time / result.wall_time if result.wall_time > 0 else None
        metrics["wall_time_s"] = result.wall_time
        metrics["timing_ms"] = {k: timing_summary(v) for k, v in result.timings.items()}
        metrics["mpc_failures"] = result.mpc_failures
        np.savez_compressed(out / "log.npz", **result.log)
        if result.fell:
            status = 1
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    if result is not None:
        def fmt(v, unit):
            return "n/a" if v is None or v != v else f"{v:.3f} {unit}"

        print(f"{scenario.name}: {f'fell at {result.fall_time:.2f} s' if result.fell else 'did not fall'}, "
              f"{metrics['n_stances']} stances, flight speed error {fmt(metrics['flight_vx_error_mps'], 'm/s')}, "
              f"apex error {fmt(metrics['apex_error_m'], 'm')}, {metrics['realtime_factor']:.1f}x real time -> {out}")
    else:
        print(f"{scenario.name}: failed: {error} -> {out}", file=sys.stderr)
    return status
