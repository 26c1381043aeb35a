"""``flatslip sweep``: robustness sweeps of a scenario over perturbations (see :mod:`flatslip.core.analysis.sweep`).

::

    flatslip sweep --scenario fixed-speed --duration 4 --out runs/sweep \\
        --vary impulse=2:10:5 direction=all phase=stance,flight phase_fraction=0.25,0.5,0.75

    # the same runs on an existing Dask cluster
    flatslip sweep ... --executor dask --address tcp://scheduler:8786

    # a seeded random sample of 200 points, two WBCs, both backends
    flatslip sweep --sample 200 --seed 1 --vary impulse=1:12 direction=all phase=stance,flight \\
        phase_fraction=0:0.95 friction=0.4:1.0 --wbc tsc_qp placo_dynamics --backend mujoco pybullet

Rerunning with the same ``--out`` skips the runs already stored in ``results.jsonl``. The
perturbation names, value syntax, outputs, definitions and exit statuses are documented in
:mod:`flatslip.core.analysis.sweep`.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

from flatslip.core.cli._stack import add_option_arguments, load_stack_file
from flatslip.core.errors import InvalidInputError


def add_parser(subparsers) -> None:
    """Register the ``sweep`` subcommand."""
    from flatslip.core.analysis.sweep import AXES, EXECUTORS, default_executor
    from flatslip.core.runtime.session import DEFAULTS

    names = ", ".join(f"{a.name} ({a.help}; {a.valid()})" for a in AXES.values())
    p = subparsers.add_parser(
        "sweep",
        help="robustness sweep: many runs of a scenario under impulses, friction, payload, noise, delay",
        description="Run a scenario over a grid or a seeded random sample of perturbations, per plugin stack "
                    "and backend, in parallel and resumably; report survival rates and the largest "
                    "recoverable impulse per direction and phase (CSV, JSON, PNG heatmaps).",
        epilog="Example: flatslip sweep --duration 4 --vary impulse=2:10:5 direction=all phase=stance,flight "
               "phase_fraction=0.25,0.5,0.75 --out runs/sweep",
    )
    p.add_argument("--scenario", default="fixed-speed", help="built-in scenario name or a .toml file (default: fixed-speed)")
    p.add_argument("--speed", type=float, default=None, help="constant forward speed command, m/s")
    p.add_argument("--apex", type=float, default=None, help="apex CoM height command, m")
    p.add_argument("--duration", type=float, default=None, help="simulated time of each run, s")
    p.add_argument("--vary", action="append", nargs="+", default=[], metavar="NAME=VALUES",
                   help=f"a perturbation and its values: a,b,c or LO:HI:N (N values), or LO:HI with --sample; "
                        f"or a plugin option KIND.OPTION=a,b,c (TOML values) or LO:HI:N, one stack per value "
                        f"(always a grid, also with --sample). Names: {names}")
    p.add_argument("--sample", type=int, default=None, metavar="N",
                   help="draw N random points (seeded by --seed) instead of the full grid")
    p.add_argument("--seed", type=int, default=0, help="seed of the random sample and of each run's noise (default 0)")
    p.add_argument("--backend", nargs="+", default=None, help="simulator backend(s) (default: the stack file's, "
                                                               "else mujoco)")
    for kind in ("stance_planner", "foothold_planner", "mpc", "wbc", "estimator"):
        p.add_argument("--" + kind.replace("_", "-"), nargs="+", default=None, dest=kind,
                       help=f"{kind.replace('_', ' ')} plugin(s); several give one stack per combination "
                            f"(default: the stack file's, else {DEFAULTS[kind]})")
    add_option_arguments(p)
    p.add_argument("--executor", choices=EXECUTORS, default=default_executor(),
                   help="fork (default on POSIX): a local process pool that runs the trajectory shared by runs "
                        "until their pushes once and forks a process per run at its push (the same results, bit "
                        "for bit); process: a local process pool, every run from its start; dask: an existing "
                        "Dask cluster at --address; serial: in this process")
    p.add_argument("--jobs", "-j", "--workers", type=int, default=None, dest="workers",
                   help="runs at once: processes of the local pool (default: the cores this process may use); "
                        "a Dask cluster uses its own workers")
    p.add_argument("--address", default=None, help="Dask scheduler address, tcp://HOST:PORT (with --executor dask)")
    p.add_argument("--out", default=None, help="output folder (default: runs/sweep-<scenario>-<time>); "
                                               "reuse it to resume an interrupted sweep")
    p.add_argument("--max-runs", type=int, default=None, help="run at most N new runs, then stop (resumable)")
    p.add_argument("--report-only", action="store_true", help="run nothing; rewrite the report from the stored runs")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG heatmaps")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)


def spec_from_args(args: argparse.Namespace):
    """The :class:`~flatslip.core.analysis.sweep.SweepSpec` of the command line (bad input raises
    :class:`InvalidInputError`)."""
    from flatslip.core.analysis.sweep import STACK_KINDS, SweepSpec, parse_vary
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.session import DEFAULTS, parse_set_options

    scenario = load_scenario(args.scenario).with_overrides(speed=args.speed, apex=args.apex, duration=args.duration)
    items = [item for group in args.vary for item in group]
    option_items = [i for i in items if "." in i.partition("=")[0]]
    axes = parse_vary([i for i in items if i not in option_items], random=args.sample is not None)
    file_names, file_options = load_stack_file(args.stack) if getattr(args, "stack", None) else ({}, {})

    def names_of(kind):
        given = getattr(args, kind, None)
        return given if given else [file_names.get(kind, DEFAULTS[kind])]

    stacks = tuple(dict(zip(STACK_KINDS, combo))
                   for combo in itertools.product(*(_unique(names_of(k), k) for k in STACK_KINDS)))
    fixed = {k: dict(v) for k, v in file_options.items() if k in STACK_KINDS}
    for kind, opts in parse_set_options(getattr(args, "set_options", []) or []).items():
        fixed.setdefault(kind, {}).update(opts)
    options = option_sets(option_items, fixed)
    return SweepSpec(scenario, stacks, tuple(_unique(names_of("backend"), "backend")), axes, args.sample, args.seed,
                     options=options)


def option_sets(items: list[str], fixed: dict | None = None) -> tuple[dict, ...]:
    """The plugin option sets of ``--vary KIND.OPTION=VALUES`` items (a grid over them), each
    merged over ``fixed`` (``--set`` and the stack file).

    ``VALUES``: comma-separated TOML values (``60,80,100``, ``true,false``, ``"daqp","osqp"``)
    or ``LO:HI:N`` (N evenly spaced numbers from LO to HI inclusive).

    Raises:
        InvalidInputError: Bad syntax, no or repeated values, or an option given twice.
    """
    import numpy as np

    from flatslip.core.runtime.session import parse_set_options

    axes: list[tuple[str, str, list]] = []
    for item in items:
        key, _, text = item.partition("=")
        text = text.strip()
        if not text:
            raise InvalidInputError(f"--vary {item!r}: no values; give KIND.OPTION=a,b,c or LO:HI:N")
        parts = text.split(":")
        if len(parts) == 3:
            try:
                lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
            except ValueError:
                raise InvalidInputError(f"--vary {item!r}: LO:HI:N needs two numbers and a whole count") from None
            if n < 2:
                raise InvalidInputError(f"--vary {item!r}: N must be >= 2, got {n}")
            values = [float(f"{v:.10g}") for v in np.linspace(lo, hi, n)]
        else:
            values = [next(iter(next(iter(parse_set_options([f"{key}={v}"]).values())).values()))
                      for v in text.split(",")]
        (kind, opts), = parse_set_options([f"{key}=0"]).items()
        option = next(iter(opts))
        if any((k, o) == (kind, option) for k, o, _ in axes):
            raise InvalidInputError(f"--vary {key}: given twice")
        if len({repr(v) for v in values}) != len(values):
            raise InvalidInputError(f"--vary {item!r}: a value is repeated")
        axes.append((kind, option, values))
    sets = []
    for combo in itertools.product(*(v for _, _, v in axes)):
        merged = {k: dict(v) for k, v in (fixed or {}).items()}
        for (kind, option, _), value in zip(axes, combo):
            merged.setdefault(kind, {})[option] = value
        sets.append(merged)
    return tuple(sets)


def _unique(values: list[str], what: str) -> list[str]:
    if len(set(values)) != len(values):
        raise InvalidInputError(f"--{what.replace('_', '-')}: {values} names a plugin twice")
    return list(values)


def cmd_sweep(args: argparse.Namespace) -> int:
    """The ``flatslip sweep`` command; returns the exit status."""
    from flatslip.core.analysis.sweep import (
        ResultStore,
        check_support,
        connect_dask,
        run_sweep,
        write_report,
    )

    spec = spec_from_args(args)
    runs = spec.runs()
    check_support(spec)
    if args.executor == "dask" and not args.report_only:
        connect_dask(args.address).close()  # fail now, before anything is written, if nobody answers
    elif args.address:
        raise InvalidInputError("--address is only used with --executor dask")
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{spec.scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    if args.report_only:
        stored = ResultStore(out / "results.jsonl").load()
        records = {r["run_id"]: stored[r["run_id"]] for r in runs if r["run_id"] in stored}
        if not records:
            raise InvalidInputError(f"--report-only: no stored run of this sweep in {out / 'results.jsonl'}")
        write_report(out, spec, records, plots=not args.no_plots)
        print(_summary_text(out, spec, records, len(runs), 0, 0))
        return 0 if len(records) == len(runs) else 1
    per = len(spec.stacks) * len(spec.options) * len(spec.backends)
    sets = f" x {len(spec.options)} option set(s)" if len(spec.options) > 1 else ""
    print(f"flatslip sweep: {len(runs)} runs ({len(spec.stacks)} stack(s){sets} x {len(spec.backends)} backend(s) x "
          f"{len(runs) // per} points) on {args.executor}, output {out}", file=sys.stderr)
    import signal

    def on_sigterm(signum, frame):
        raise KeyboardInterrupt("SIGTERM")  # stop like Ctrl-C: the finished runs are stored

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        outcome = run_sweep(spec, out, executor=args.executor, workers=args.workers, address=args.address,
                            max_runs=args.max_runs, progress=not args.quiet, plots=not args.no_plots)
    except KeyboardInterrupt:
        stored = ResultStore(out / "results.jsonl").load()
        done = sum(1 for r in runs if r["run_id"] in stored)
        print(f"\nflatslip sweep: interrupted; {done}/{len(runs)} runs stored in {out}; rerun the same command "
              "to finish", file=sys.stderr)
        return 130
    except InvalidInputError:
        raise
    except Exception as exc:  # noqa: BLE001 - a broken pool or lost cluster: the stored runs are kept
        print(f"flatslip sweep: the executor failed: {type(exc).__name__}: {exc}; the finished runs are stored in "
              f"{out / 'results.jsonl'}; rerun to resume", file=sys.stderr)
        return 3
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(_summary_text(out, spec, outcome.records, outcome.total, outcome.skipped, outcome.ran))
    return 0 if outcome.complete else 1


def _summary_text(out: Path, spec, records: dict, total: int, skipped: int, ran: int) -> str:
    from flatslip.core.analysis.sweep import summarize

    summary = summarize(spec, records)
    lines = [f"flatslip sweep: {len(records)}/{total} runs stored ({skipped} were already stored, {ran} run now)"]
    for row in summary["survival"]:
        if row["axis"] == "all":
            lines.append(f"  {row['backend']} / {row['stack']}: survived {row['survived']}/{row['runs']} "
                         f"({row['survival_rate']:.0%})")
    pooled = [r for r in summary["recoverable_impulse"]
              if r["phase_fraction"] == "all" or not any(x["phase_fraction"] == "all" for x in summary["recoverable_impulse"]
                                                         if x["direction"] == r["direction"] and x["phase"] == r["phase"]
                                                         and x["backend"] == r["backend"] and x["stack"] == r["stack"])]
    if pooled:
        lines.append("  largest recoverable impulse [N·s] (every tested magnitude up to it survived):")
        for r in pooled:
            bound = "all tested survived" if r["all_survived"] else f"first failure {r['first_failure_Ns']:g}"
            frac = "" if r["phase_fraction"] == "all" else f" {r['phase_fraction']:g}"
            lines.append(f"    {r['backend']} / {r['stack']} {r['direction']:>8} {r['phase']}{frac}: "
                         f"{r['recoverable_impulse_Ns']:g} ({bound}{', non-monotone' if r['non_monotone'] else ''})")
    for note in summary["notes"]:
        lines.append(f"  note: {note}")
    if summary["push_phase_mismatches"]:
        lines.append(f"  warning: {summary['push_phase_mismatches']} push(es) landed in another phase than asked")
    if summary["pushes_not_applied"]:
        lines.append(f"  note: {summary['pushes_not_applied']} run(s) ended before their push landed")
    if summary["errors"]:
        lines.append(f"  {summary['errors']} run(s) ended with an error (see runs.csv)")
    lines.append(f"  outputs: {out}")
    return "\n".join(lines)
