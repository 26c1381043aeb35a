"""``flatslip bench``: per-layer compute time of a plugin stack, and a QP-backend comparison.

Two parts, both on the chosen stack and backend:

1. **Layer timing.** The scenario runs closed loop with the same components and loop as
   ``flatslip run`` (without sensor noise, perturbations or periodic flushes); every layer's compute time
   per call is summarised by
   :func:`flatslip.core.runtime.telemetry.layer_summary` (median, p99, max in ms, calls, deadline
   misses against the layer's period) with the loop's real-time factor.
2. **QP backends.** A second, shorter run records the QPs that every plugin solves through
   :class:`flatslip.core.numerics.qp.DenseQP` (the WBC's and the MPC's; :func:`record_qps`). Each
   recorded problem is solved again with daqp and with every other installed dense
   ``qpsolvers`` backend (:func:`flatslip.core.numerics.qp.available_solvers`): time per solve (median,
   p99; the solver call only, problem assembly excluded) and agreement with daqp (largest
   max |x − x_daqp| and |f − f_daqp| over the problems), per QP plugin. QPs solved outside
   :class:`~flatslip.core.numerics.qp.DenseQP` (``placo_dynamics``' qpmad inside placo, the stance
   planner's small daqp call) are not recorded.

Outputs: a readable table on stdout; the figures as JSON (``--json PATH``, and ``bench.json``
in ``--out``; ``--out`` also gets the recorded problems as ``qp_problems.npz``). Nothing is
asserted: speed goals are written down in the README, not enforced.

For steady figures pin the process to one core (``--cpu 1`` or ``taskset -c 1``); other work
on the machine shows up in the p99 and max columns.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flatslip.core.cli._stack import add_name_arguments, add_option_arguments, check_stack, stack_from_args
from flatslip.core.errors import InvalidInputError

KINDS_WITH_QP = ("wbc", "mpc", "stance_planner", "foothold_planner", "estimator")


def add_parser(subparsers) -> None:
    """Register the ``bench`` subcommand."""
    p = subparsers.add_parser(
        "bench",
        help="per-layer compute time and real-time factor of a plugin stack; QP-backend comparison",
        description="Runs a scenario closed loop and reports every layer's compute time per call "
                    "(median, p99, max), deadline misses and the real-time factor; then solves the "
                    "QPs recorded from a run with every installed dense QP backend.",
    )
    p.add_argument("--scenario", default="fixed-speed", help="built-in scenario name or a .toml file")
    p.add_argument("--duration", type=float, default=None, help="simulated time of the timed run, s (default: the scenario's)")
    add_name_arguments(p)
    add_option_arguments(p)
    p.add_argument("--json", metavar="PATH", default=None, help="write all figures as JSON to PATH")
    p.add_argument("--out", default=None, help="folder for bench.json and qp_problems.npz")
    p.add_argument("--qp-duration", type=float, default=2.0,
                   help="simulated time of the run that records QPs, s (default: 2; 0 skips the comparison)")
    p.add_argument("--qp-problems", type=int, default=300,
                   help="recorded problems kept per QP plugin, spread evenly over the run (default: 300)")
    p.add_argument("--repeats", type=int, default=3,
                   help="timed runs; the loop/physics ratio is their median and the table is the median run's "
                        "(default: 3)")
    p.add_argument("--raw", action="store_true", help="also store every raw per-call time in the JSON")
    p.add_argument("--cpu", type=int, default=None, help="pin the process to this CPU core (Linux)")
    p.set_defaults(func=cmd_bench)


# -- recording QPs ------------------------------------------------------------------------------
@dataclass
class RecordedQP:
    """One QP as a plugin solved it: minimise ½xᵀPx + qᵀx s.t. h_lower ≤ Gx ≤ h, Ax = b,
    lb ≤ x ≤ ub (the :class:`~flatslip.core.numerics.qp.DenseQP` form; ±inf disables a bound).

    Attributes:
        source: Python module of the code that called :meth:`DenseQP.solve`.
        P (n, n), q (n,), A (n_eq, n), b (n_eq,), G (n_ineq, n), h, h_lower (n_ineq,),
        lb, ub (n,): copies of the problem arrays at the call.
        x: The solution the plugin got (n,), or None if that solve failed.
        solver: The solver the plugin used.
    """

    source: str
    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    b: np.ndarray
    G: np.ndarray
    h: np.ndarray
    h_lower: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    x: np.ndarray | None
    solver: str

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    def dense_qp(self, solver: str):
        """A :class:`~flatslip.core.numerics.qp.DenseQP` holding this problem, for ``solver``."""
        from flatslip.core.numerics.qp import DenseQP

        qp = DenseQP(self.n, self.A.shape[0], self.G.shape[0], solver=solver)
        for name in ("P", "q", "A", "b", "G", "h", "h_lower", "lb", "ub"):
            getattr(qp, name)[...] = getattr(self, name)
        return qp


def _caller_module() -> str:
    frame = sys._getframe(2)
    while frame is not None and frame.f_globals.get("__name__") in ("flatslip.core.numerics.qp", __name__):
        frame = frame.f_back
    return frame.f_globals.get("__name__", "?") if frame is not None else "?"


@contextlib.contextmanager
def record_qps(store: list[RecordedQP]):
    """Within the block, every :meth:`DenseQP.solve` call appends a :class:`RecordedQP` to
    ``store`` (the problem as solved and its solution). Recording copies the arrays, so a
    recorded run is slower; time runs without it."""
    from flatslip.core.numerics.qp import DenseQP

    original = DenseQP.solve

    def solve(self, raise_on_failure: bool = False):
        snap = {name: np.array(getattr(self, name), dtype=float, copy=True)
                for name in ("P", "q", "A", "b", "G", "h", "h_lower", "lb", "ub")}
        source = _caller_module()
        result = original(self, raise_on_failure=False)
        store.append(RecordedQP(source=source, x=result.x.copy() if result.ok else None, solver=self.solver, **snap))
        if raise_on_failure and not result.ok:
            return original(self, raise_on_failure=True)
        return result

    DenseQP.solve = solve
    try:
        yield store
    finally:
        DenseQP.solve = original


def spread(items: list, k: int) -> list:
    """At most ``k`` items of ``items``, evenly spaced over the list (all of them if fewer)."""
    if k <= 0:
        raise InvalidInputError(f"the number of problems kept must be positive, got {k}")
    if len(items) <= k:
        return list(items)
    idx = np.unique(np.linspace(0, len(items) - 1, k).round().astype(int))
    return [items[i] for i in idx]


def _objective(p: RecordedQP, x: np.ndarray) -> float:
    return float(0.5 * x @ p.P @ x + p.q @ x)


def compare_solvers(problems: list[RecordedQP], solvers: list[str] | None = None, reference: str = "daqp",
                    repeats: int = 3) -> dict:
    """Solve ``problems`` with each solver; time and compare with ``reference``.

    Args:
        problems: Recorded QPs (all from one plugin, typically).
        solvers: Solver names (default: :func:`flatslip.core.numerics.qp.available_solvers`).
        reference: Solver the others are compared with.
        repeats: Solves per problem and solver; the fastest counts (the others absorb cache
            and scheduler noise).

    Returns:
        ``{solver: {"solves", "failures", "median_ms", "p99_ms", "max_abs_x_diff",
        "max_abs_objective_diff", "max_rel_objective_diff"}}``; time per solve is the solver
        call only (problem assembly excluded). Diffs are over the problems both solved
        (None for the reference itself and when there are none).
    """
    from flatslip.core.numerics.qp import available_solvers

    solvers = list(solvers or available_solvers())
    if reference not in solvers:
        solvers.insert(0, reference)
    unknown = [s for s in solvers if s not in available_solvers()]
    if unknown:
        raise InvalidInputError(f"unknown QP solvers {unknown}; available: {', '.join(available_solvers())}")
    solutions: dict[str, list] = {}
    out: dict = {}
    for solver in solvers:
        times, xs, failures = [], [], 0
        for p in problems:
            qp = p.dense_qp(solver)
            best, res = np.inf, None
            for _ in range(max(1, repeats)):
                res = qp.solve()
                best = min(best, res.solve_time)
            if res is None or not res.ok:
                failures += 1
                xs.append(None)
                continue
            times.append(best)
            xs.append(res.x)
        solutions[solver] = xs
        ms = 1e3 * np.asarray(times)
        out[solver] = {"solves": len(problems), "failures": failures,
                       "median_ms": float(np.median(ms)) if ms.size else None,
                       "p99_ms": float(np.percentile(ms, 99)) if ms.size else None}
    ref = solutions[reference]
    for solver in solvers:
        dx, df, dfr = [], [], []
        if solver != reference:
            for p, x, xr in zip(problems, solutions[solver], ref):
                if x is None or xr is None:
                    continue
                dx.append(float(np.max(np.abs(x - xr))))
                f, fr = _objective(p, x), _objective(p, xr)
                df.append(abs(f - fr))
                dfr.append(abs(f - fr) / max(abs(fr), 1.0))
        out[solver].update({"compared": len(dx),
                            "max_abs_x_diff": max(dx) if dx else None,
                            "max_abs_objective_diff": max(df) if df else None,
                            "max_rel_objective_diff": max(dfr) if dfr else None})
    return out


# -- the bench ------------------------------------------------------------------------------------
def _build(names: dict, scenario, registry=None, options: dict | None = None):
    from flatslip.core.control.controller import build_controller
    from flatslip.core.runtime.session import DEFAULTS, build_stack, initial_state
    from flatslip.models import load_robot

    names = {**DEFAULTS, **names}
    robot = load_robot()
    comps = build_stack(names, robot, registry, options=options)
    controller = build_controller(robot, comps["stance_planner"], comps["foothold_planner"], comps["mpc"],
                                  comps["wbc"], scenario.command)
    return robot, comps, controller, initial_state(robot, scenario.command(0.0))


def timed_run(scenario, names: dict, registry=None, cpu_time: dict | None = None, options: dict | None = None):
    """Run ``scenario`` closed loop as ``flatslip run`` does; returns the
    :class:`~flatslip.core.runtime.runner.RunResult` (raw per-call timings in ``.timings``).

    With ``cpu_time`` (a dict), its ``"loop_s"`` is set to the process CPU time of the loop:
    on a shared machine the wall time includes waiting for a core, the CPU time does not.
    """
    from flatslip.core.runtime.runner import simulate

    _, comps, controller, state0 = _build(names, scenario, registry, options)
    try:
        c0 = time.process_time()
        result = simulate(comps["backend"], comps["estimator"], controller, state0, scenario.duration,
                          pushes=list(scenario.pushes))
        if cpu_time is not None:
            cpu_time["loop_s"] = time.process_time() - c0
        return result
    finally:
        comps["backend"].close()


def record_run_qps(scenario, names: dict, duration: float, registry=None,
                   options: dict | None = None) -> dict[str, list[RecordedQP]]:
    """Run ``scenario`` for ``duration`` s recording every DenseQP solve; returns the problems
    grouped by the plugin that solved them (``"wbc:tsc_qp"``, ``"mpc:srb_convex"``, ...)."""
    from flatslip.core.runtime.runner import simulate
    from flatslip.core.runtime.session import DEFAULTS

    names = {**DEFAULTS, **names}
    _, comps, controller, state0 = _build(names, scenario, registry, options)
    owners = {type(comps[k]).__module__: f"{k}:{names[k]}" for k in KINDS_WITH_QP}
    store: list[RecordedQP] = []
    try:
        with record_qps(store):
            simulate(comps["backend"], comps["estimator"], controller, state0, duration, pushes=list(scenario.pushes))
    finally:
        comps["backend"].close()
    groups: dict[str, list[RecordedQP]] = {}
    for p in store:
        groups.setdefault(owners.get(p.source, p.source), []).append(p)
    return groups


def bench(scenario, names: dict, qp_duration: float = 2.0, qp_problems: int = 300, raw: bool = False,
          registry=None, options: dict | None = None,
          repeats: int = 3) -> tuple[dict, dict[str, list[RecordedQP]]]:
    """The full bench; returns (JSON-able figures, recorded problems per QP plugin).

    ``repeats`` timed runs, each followed by 1000 raw engine steps of a fresh backend of the
    same stack (:func:`flatslip.core.benchmark.raw_physics_time`). Figures: ``loop_physics``
    (the loop/physics ratio of every run and their median, with each layer's time per
    simulated second: :func:`flatslip.core.benchmark.loop_physics_ratio`'s format; the rest
    of the figures are those of the run whose ratio is the median),
    ``backend``, ``scenario``, ``plugins``, ``duration_s``, ``control_ticks``,
    ``fell``, ``error``, ``plugin_options`` (``options``: ``{kind: {option: value}}``), ``timing``
    (:func:`~flatslip.core.runtime.telemetry.layer_summary`),
    ``cpu`` (the loop's process CPU time and sim time / CPU time: the real-time factor the
    loop would have on an otherwise idle core), ``qp`` (``{plugin: {"problems", "n_vars",
    "solvers": compare_solvers(...)}}``),
    ``machine`` (load average and CPU affinity at the start), and ``raw_timings_s`` with ``raw``.
    """
    from flatslip.core.benchmark import ratio_row, raw_physics_time
    from flatslip.core.runtime.session import DEFAULTS
    from flatslip.core.runtime.telemetry import layer_summary
    from flatslip.models import load_robot

    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise InvalidInputError(f"--repeats must be an integer >= 1, got {repeats!r}")
    names = {**DEFAULTS, **names}
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    robot = load_robot()
    runs = []
    for _ in range(repeats):
        cpu: dict = {}
        result = timed_run(scenario, names, registry, cpu_time=cpu, options=options)
        summary = layer_summary(result.timings, result.sim_time, result.wall_time)
        physics = raw_physics_time(names, robot, {"backend": (options or {}).get("backend") or {}})
        row = ratio_row(result.wall_time, result.sim_time, summary, physics) if result.sim_time > 0 else None
        runs.append((row, result, summary, cpu))
    ratios = [r[0]["ratio"] for r in runs if r[0] is not None]
    median = float(np.median(ratios)) if ratios else None
    row, result, summary, cpu = min(runs, key=lambda r: abs(r[0]["ratio"] - median) if r[0] is not None else math.inf)
    figures: dict = {
        "loop_physics": {"backend": names["backend"], "scenario": scenario.name, "duration_s": result.sim_time,
                         "ratio": median, "runs": [r[0] for r in runs if r[0] is not None]},
        "backend": names["backend"], "scenario": scenario.name,
        "plugins": {k: names[k] for k in DEFAULTS if k != "backend"},
        "plugin_options": {k: dict(v) for k, v in (options or {}).items() if v},
        "duration_s": result.sim_time, "control_ticks": len(result.log.t),
        "fell": result.fell, "error": result.error,
        "timing": summary,
        "cpu": {"loop_cpu_time_s": cpu["loop_s"],
                "cpu_realtime_factor": result.sim_time / cpu["loop_s"] if cpu["loop_s"] > 0 else None},
        "machine": {"loadavg_1_5_15": list(load) if load else None,
                    "cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
                    "cpu_count": os.cpu_count()},
        "qp": {},
    }
    if raw:
        figures["raw_timings_s"] = {k: list(map(float, v)) for k, v in result.timings.items()}
    groups: dict[str, list[RecordedQP]] = {}
    if qp_duration > 0:
        short = scenario.with_overrides(duration=min(qp_duration, scenario.duration))
        recorded = record_run_qps(short, names, short.duration, registry, options)
        groups = {k: spread(v, qp_problems) for k, v in recorded.items()}
        for plugin, problems in groups.items():
            figures["qp"][plugin] = {"problems": len(problems),
                                     "n_vars": sorted({p.n for p in problems}),
                                     "solvers": compare_solvers(problems)}
    return figures, groups


def format_qp_table(qp: dict) -> str:
    """One block per QP plugin: solver, time per solve, failures and agreement with daqp."""
    lines = []

    def f(v, spec):
        return format(v, spec) if v is not None else "-".rjust(int(spec.split(".")[0]))

    for plugin, r in qp.items():
        lines.append(f"{plugin}: {r['problems']} recorded problems, {', '.join(map(str, r['n_vars']))} variables")
        lines.append(f"  {'solver':10s} {'median ms':>10s} {'p99 ms':>9s} {'failed':>7s} "
                     f"{'max|x-x_daqp|':>14s} {'max|f-f_daqp|':>14s}")
        for solver, s in r["solvers"].items():
            lines.append(f"  {solver:10s} {f(s['median_ms'], '10.4f')} {f(s['p99_ms'], '9.4f')} {s['failures']:7d} "
                         f"{f(s['max_abs_x_diff'], '14.2e')} {f(s['max_abs_objective_diff'], '14.2e')}")
    return "\n".join(lines)


def save_problems(path: Path, groups: dict[str, list[RecordedQP]]) -> None:
    """The recorded problems as an npz: ``<plugin>/<i>/<array>`` keys."""
    arrays = {}
    for plugin, problems in groups.items():
        for i, p in enumerate(problems):
            for name in ("P", "q", "A", "b", "G", "h", "h_lower", "lb", "ub"):
                arrays[f"{plugin}/{i}/{name}"] = getattr(p, name)
            if p.x is not None:
                arrays[f"{plugin}/{i}/x"] = p.x
    np.savez_compressed(path, **arrays)


def cmd_bench(args: argparse.Namespace) -> int:
    """The ``flatslip bench`` command; returns the exit status."""
    from flatslip.core.runtime.outputs import json_default as _json_default
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.telemetry import format_table

    if not (math.isfinite(args.qp_duration) and args.qp_duration >= 0):  # NaN would skip the comparison silently
        raise InvalidInputError(f"--qp-duration must be a finite number of seconds >= 0 (0 skips the QP "
                                f"comparison), got {args.qp_duration}")
    if args.qp_problems <= 0:
        raise InvalidInputError(f"--qp-problems must be a positive integer, got {args.qp_problems}")
    scenario = load_scenario(args.scenario).with_overrides(duration=args.duration)
    names, options = stack_from_args(args)
    check_stack(names, options)
    if args.cpu is not None:
        try:
            os.sched_setaffinity(0, {args.cpu})
        except (AttributeError, OSError, ValueError) as exc:
            raise InvalidInputError(f"--cpu {args.cpu}: cannot pin to that core ({exc}); "
                                    f"valid cores: {sorted(os.sched_getaffinity(0))}") from None
    out = Path(args.out) if args.out else None
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InvalidInputError(f"--out {str(out)!r} cannot be created: {exc}") from None
    t0 = time.perf_counter()
    if args.repeats < 1:
        raise InvalidInputError(f"--repeats must be a positive integer, got {args.repeats}")
    figures, groups = bench(scenario, names, args.qp_duration, args.qp_problems, raw=args.raw, options=options,
                            repeats=args.repeats)
    plugins = ", ".join(f"{k}={v}" for k, v in figures["plugins"].items())
    if figures["plugin_options"]:
        plugins += "; options " + ", ".join(f"{k}.{o}={v!r}" for k, opts in figures["plugin_options"].items()
                                            for o, v in opts.items())
    print(f"flatslip bench: {figures['backend']} / {figures['scenario']}, {figures['duration_s']:.2f} s simulated "
          f"({figures['control_ticks']} control ticks); {plugins}")
    if figures["fell"] or figures["error"]:
        print(f"  note: the run {'fell' if figures['fell'] else 'failed'}: {figures['error'] or ''}")
    if figures["loop_physics"]["runs"]:
        from flatslip.core.benchmark import ratio_summary

        print(ratio_summary(figures["loop_physics"]))
        print()
    print(format_table(figures["timing"]))
    load = figures["machine"]["loadavg_1_5_15"]
    print(f"on CPU time: {figures['cpu']['cpu_realtime_factor']:.2f}x real time "
          f"({figures['cpu']['loop_cpu_time_s']:.2f} s CPU)" + (f"; load average at the start {load[0]:.2f}" if load else ""))
    if figures["qp"]:
        print()
        print(format_qp_table(figures["qp"]))
    text = json.dumps(figures, indent=2, default=_json_default) + "\n"
    for path in ([out / "bench.json"] if out else []) + ([Path(args.json)] if args.json else []):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        print(f"  wrote {path}")
    if out is not None and groups:
        save_problems(out / "qp_problems.npz", groups)
        print(f"  wrote {out / 'qp_problems.npz'}")
    print(f"  (bench took {time.perf_counter() - t0:.1f} s wall)")
    return 3 if figures["error"] else 0
