"""``flatslip compare``: the same scenario and controller on several simulators, side by side.

Writes into ``--out`` (default ``runs/compare-<scenario>-<time>``): ``report.md`` (metrics
table, contact-timing and speed differences, open-loop divergence), ``compare.json`` (the same
numbers), ``traces.png``, ``contact_timing.png``, ``open_loop_divergence.png``,
``open_loop.npz`` (the divergence series) and each run's own ``flatslip run`` outputs in
``<backend>/``. Definitions: :mod:`flatslip.core.analysis.compare`.

Exit status: 0 every run completed without a fall; 1 a run fell (report written); 2 bad input;
3 a run failed (plugin or simulator error; report written).
"""

from __future__ import annotations

import os

# Before anything imports mujoco, so that `--video` style rendering later in the same process
# works offscreen (see flatslip.core.analysis.replay).
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

#: The layers compare takes names and options for; the backends come from --backends (a stack
#: file's backend entry is ignored, and --set backend.… is refused: one option set rarely fits
#: two simulators).
COMPARE_KINDS = ("estimator", "stance_planner", "foothold_planner", "mpc", "wbc")


def add_parser(subparsers) -> None:
    """Register the ``compare`` subcommand."""
    from flatslip.core.cli._outputs import add_overwrite_argument
    from flatslip.core.cli._stack import add_name_arguments, add_option_arguments

    p = subparsers.add_parser(
        "compare",
        help="run one scenario with one controller on several simulators and compare them",
        description="Closed-loop runs of the same scenario and controller on each backend, their metrics, "
                    "traces and contact-timing differences, and an open-loop torque replay across simulators.",
    )
    p.add_argument("--backends", default="mujoco,pybullet", help="comma-separated backends (default: mujoco,pybullet)")
    p.add_argument("--scenario", default="fixed-speed", help="built-in scenario name or a .toml file")
    p.add_argument("--speed", type=float, default=None, help="constant forward speed command, m/s")
    p.add_argument("--apex", type=float, default=None, help="apex CoM height command, m")
    p.add_argument("--duration", type=float, default=None, help="simulated time, s")
    add_name_arguments(p, COMPARE_KINDS)
    add_option_arguments(p)
    add_overwrite_argument(p)
    p.add_argument("--no-open-loop", action="store_true", help="skip the open-loop torque replays")
    p.add_argument("--settle", type=float, default=1.0, help="start of the mean-speed window, s (default 1)")
    p.add_argument("--out", default=None, help="report folder (default: runs/compare-<scenario>-<time>)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_compare)


def cmd_compare(args: argparse.Namespace) -> int:
    """The ``flatslip compare`` command; returns the exit status."""
    from flatslip.core.analysis import compare as C
    from flatslip.core.errors import InvalidInputError
    from flatslip.core.runtime.scenarios import load_scenario

    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    if len(backends) < 2:
        raise InvalidInputError(f"--backends needs at least two comma-separated names, got {args.backends!r}")
    if not args.settle >= 0:
        raise InvalidInputError(f"--settle must be >= 0 s, got {args.settle}")
    scenario = load_scenario(args.scenario).with_overrides(speed=args.speed, apex=args.apex, duration=args.duration)
    from flatslip.core.cli._stack import check_stack, stack_from_args

    names, options = stack_from_args(args, COMPARE_KINDS)
    check_stack(names, options)
    out = Path(args.out) if args.out else Path("runs") / f"compare-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    from flatslip.core.cli._outputs import prepare_out

    prepare_out(out, args.overwrite, subfolders=tuple(backends))

    def progress(backend: str, t: float, duration: float) -> None:
        if not args.quiet:
            print(f"\r{backend:>10} {scenario.name} {t:5.2f}/{duration:.2f} s", end="", file=sys.stderr, flush=True)

    comp = C.compare_backends(scenario, backends, names, out=out, open_loop=not args.no_open_loop,
                              progress=progress, settle=args.settle, options=options)
    if not args.quiet:
        print(file=sys.stderr)
    paths = C.write_report(comp, out)
    print(_summary(comp, paths["report"]))
    statuses = [r.status for r in comp.runs.values()]
    return 3 if 3 in statuses else (1 if 1 in statuses else 0)


def _summary(comp, report: Path) -> str:
    lines = [f"flatslip compare: {comp.scenario.name} on {', '.join(comp.runs)}"]
    for b, r in comp.runs.items():
        m = r.metrics
        fell = f"fell at {m['fall_time_s']:.2f} s" if m.get("fell") and m.get("fall_time_s") is not None else (
            "fell" if m.get("fell") else "did not fall")
        failed = [c["name"] for c in m.get("criteria", []) if not c["passed"]]
        verdict = "every criterion passed" if m.get("passed") else (
            f"failed: {', '.join(failed)}" if failed else "not judged")
        lines.append(f"  {b}: {fell}, {m.get('n_stances')} stances, {verdict}")
    for (a, b), d in comp.differences.items():
        s = d.summary()

        def ms(v):
            return "n/a" if v is None else f"{1e3 * v:.1f} ms"

        lines.append(f"  {b} - {a}: {s['n_pairs']} stances paired; max |touchdown diff| {ms(s['touchdown_max_abs_s'])}, "
                     f"|lift-off| {ms(s['liftoff_max_abs_s'])}, |stance duration| {ms(s['stance_duration_max_abs_s'])}; "
                     f"mean speed diff {s['mean_speed_diff_mps']:+.3f} m/s")
    for r in comp.replays:
        if r.source == r.target:
            continue
        e = r.errors
        after = e["base_pos_exceeds_m_after_s"]["0.01"]
        fell = e["fell_after_s"]
        lines.append(f"  open loop {r.source} -> {r.target}: base error > 1 cm after "
                     f"{'never' if after is None else f'{after:.3f} s'}, "
                     f"{'no fall' if fell is None else f'falls after {fell:.3f} s'}")
    lines.append(f"  report: {report}")
    return "\n".join(lines)
