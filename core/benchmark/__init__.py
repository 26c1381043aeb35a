"""flatslip's benchmark script: every layer's compute time, and the closed loop's speed.

Run ``python -m flatslip.core.benchmark`` (``--json`` for machine-readable output, ``--quick``
for fewer repetitions). It measures, in one process so that alternatives compare as ratios
measured in the same run:

* the simulator step of each backend (:mod:`flatslip.core.benchmark.backends`),
* the stance planner, one V_S evaluation and a full foothold search
  (:mod:`flatslip.core.benchmark.planners`),
* one MPC update on problems recorded from the SRB loop (:mod:`flatslip.core.benchmark.mpc`),
* one WBC tick of each whole-body controller (:mod:`flatslip.core.benchmark.wbc`),
* the loop/physics ratio of ``flatslip run`` (fixed-speed, 3 s, median of 3 runs) on each
  backend, and the real-time factor and per-layer telemetry of its median run (``flatslip
  bench`` reports the same for any stack, and compares the QP backends on recorded problems).

Timings are medians and 99th percentiles of wall time on whatever the machine is doing: pin
the process to one core (``taskset -c 0``) for steadier figures. Nothing here is asserted: speed
goals are written down in the README, not enforced by tests.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from flatslip.core.errors import InvalidInputError


def run(quick: bool = False) -> dict:
    """All benchmarks; returns a nested dict of figures (times in ms unless named *_us)."""
    from flatslip.core.benchmark import backends as bench_backends
    from flatslip.core.benchmark import mpc as bench_mpc
    from flatslip.core.benchmark import planners as bench_planners
    from flatslip.core.benchmark import wbc as bench_wbc

    out: dict = {
        "backends": bench_backends.run(steps=1000 if quick else 5000),
        "planners": bench_planners.run(repeats=30 if quick else 200),
        "mpc": bench_mpc.run(repeat=2 if quick else 20, duration=1.5 if quick else 3.0),
        "wbc": bench_wbc.run(n_states=30 if quick else 200, repeats=2 if quick else 5),
        "closed_loop": {},
    }
    out["loop_physics_ratio"] = {}
    for name in out["backends"]:
        result = loop_physics_ratio(name, duration=1.5 if quick else 3.0, runs=1 if quick else 3)
        # The closed-loop figures are those of the ratio's median run: the loop is run once per
        # repetition, not once more for them.
        median = result["runs"][result["median_run"]]
        out["closed_loop"][name] = median.pop("closed_loop")
        for row in result["runs"]:
            row.pop("closed_loop", None)
        out["loop_physics_ratio"][name] = result
    return out


def raw_physics_time(names: dict, robot, options: dict | None = None) -> float:
    """1000 raw engine steps of the backend of ``names`` (:meth:`Backend.raw_step_time`, best of
    5) on a fresh instance, s; :class:`InvalidInputError` when the backend cannot time them."""
    from flatslip.core.api import build_stack

    backend = names.get("backend", "mujoco")
    engine = build_stack({"backend": backend}, robot, kinds=("backend",), options=options)["backend"]
    try:
        raw = engine.raw_step_time(1000, 5)
    finally:
        engine.close()
    if raw is None:
        raise InvalidInputError(f"backend {backend!r} cannot time its engine alone (raw_step_time)")
    return float(raw)


def ratio_row(wall_time: float, sim_time: float, timing: dict, raw: float) -> dict:
    """One run's loop/physics figures: wall time per simulated second, the raw-step time ``raw``
    (s per 1000 steps), their ratio, and each layer's compute time per simulated second
    (``timing``: :func:`~flatslip.core.runtime.telemetry.layer_summary` of the run)."""
    layers = {k: v["total_s"] / sim_time for k, v in timing["layers"].items() if v.get("total_s")}
    layers["runner (outside the layers)"] = (timing["loop"].get("outside_layers_s") or 0.0) / sim_time
    loop = wall_time / sim_time
    return {"loop_s_per_sim_s": loop, "raw_1000_steps_s": raw, "ratio": loop / raw, "layers_per_sim_s": layers}


def loop_physics_ratio(backend: str = "mujoco", duration: float = 3.0, runs: int = 3) -> dict:
    """The closed loop's cost over the cost of its physics, measured in one process.

    For each of ``runs`` runs of the reference stack (``fixed-speed``, ``duration`` s, no plots):
    the loop's wall time per simulated second over the time of 1000 raw engine steps of the same
    model (:meth:`~flatslip.core.interfaces.Backend.raw_step_time`: MuJoCo's ``mj_step`` from the
    ``home`` keyframe, PyBullet's ``stepSimulation`` from the same standing pose, best of 5),
    timed right after the run. The ratio does not depend on how fast the machine is today,
    which absolute real-time factors do (up to 3x between these machines): 10 means the loop
    costs ten times its physics.

    Returns:
        ``{"ratio": median over runs, "runs": [{"loop_s_per_sim_s", "raw_1000_steps_s", "ratio",
        "layers_per_sim_s": {layer: s of compute per simulated s}, "closed_loop": {"realtime_factor",
        "timing_ms", "timing"}}], "median_run": index of the run closest to the median, "backend",
        "scenario", "duration_s"}``.
    """
    from flatslip.core.api import load_robot, load_scenario, run_scenario

    scenario = load_scenario("fixed-speed").with_overrides(duration=duration)
    robot = load_robot()
    rows = []
    for _ in range(runs):
        _, metrics, _ = run_scenario(scenario, {"backend": backend}, plots=False, model=robot)
        raw = raw_physics_time({"backend": backend}, robot)
        row = ratio_row(metrics["wall_time_s"], metrics["duration_s"], metrics["timing"], raw)
        row["closed_loop"] = {
            "realtime_factor": metrics["realtime_factor"],
            "timing_ms": metrics["timing_ms"],
            "timing": metrics.get("timing"),  # per layer, with deadline misses (flatslip.core.runtime.telemetry)
        }
        rows.append(row)
    ratios = [r["ratio"] for r in rows]
    median = float(np.median(ratios))
    return {"backend": backend, "scenario": scenario.name, "duration_s": duration, "ratio": median, "runs": rows,
            "median_run": min(range(len(rows)), key=lambda i: abs(ratios[i] - median))}


def ratio_summary(result: dict) -> str:
    """The loop/physics ratio and each layer's share of it, as a markdown table (the layers of
    the run whose ratio is the median)."""
    raw = float(np.median([r["raw_1000_steps_s"] for r in result["runs"]]))
    best = result["runs"][result["median_run"]] if "median_run" in result else min(
        result["runs"], key=lambda r: abs(r["ratio"] - result["ratio"]))
    lines = [f"loop/physics ratio ({result['backend']}, {result.get('scenario', 'fixed-speed')}, "
             f"{result['duration_s']:g} s, median of {len(result['runs'])}): {result['ratio']:.1f}  "
             f"(1000 raw steps: {1e3 * raw:.1f} ms; runs: " + ", ".join(f"{r['ratio']:.1f}" for r in result["runs"]) + ")",
             "", "The layers nest: the stack tick holds the planners and the MPC, the controller tick holds the "
             "stack tick and the WBC.", "",
             "| layer | s per simulated s | in units of 1000 raw steps |", "| --- | --- | --- |"]
    for layer, v in best["layers_per_sim_s"].items():
        lines.append(f"| {layer} | {v:.3f} | {v / best['raw_1000_steps_s']:.1f} |")
    return "\n".join(lines)


def summary(results: dict) -> str:
    """A markdown table of the headline figures, with same-run ratios."""
    rows = []
    b = results["backends"]
    for name, r in b.items():
        rows.append((f"{name} physics step (1 ms)", f"{r['step_median_us']:.1f} µs", f"{r['step_p99_us']:.1f} µs"))
    p = results["planners"]
    for key, label in (("full_plan", "stance plan (simulate + fit + QP)"), ("value_eval", "one V_S evaluation"),
                       ("foothold_search", "full foothold search (flat_slip_value)")):
        rows.append((label, f"{p[key]['median_ms']:.2f} ms", f"{p[key]['p99_ms']:.2f} ms"))
    m = results["mpc"]["update"]
    rows.append(("MPC update (srb_convex, condense + DAQP)", f"{m['median_ms']:.2f} ms", f"{m['p99_ms']:.2f} ms"))
    w = results["wbc"]
    for name in ("tsc_qp", "placo_dynamics"):
        t = w[name]["tick"]
        rows.append((f"WBC tick ({name})", f"{t['median_us']:.0f} µs", f"{t['p99_us']:.0f} µs"))
    for name, r in results["closed_loop"].items():
        rows.append((f"flatslip run real-time factor ({name})", f"{r['realtime_factor']:.2f}x", ""))
    lines = ["| measurement | median | p99 |", "| --- | --- | --- |"]
    lines += [f"| {a} | {b_} | {c} |" for a, b_, c in rows]
    ratios = []
    if "mujoco" in b and "pybullet" in b:
        ratios.append(f"PyBullet step / MuJoCo step: {b['pybullet']['step_median_us'] / b['mujoco']['step_median_us']:.2f}")
    ratios.append(f"placo_dynamics tick / tsc_qp tick: "
                  f"{w['placo_dynamics']['tick']['median_us'] / w['tsc_qp']['tick']['median_us']:.2f}")
    # MuJoCo's ratio first: it is the headline figure (issue 15), the others follow.
    ratio_results = sorted(results.get("loop_physics_ratio", {}).values(), key=lambda r: r["backend"] != "mujoco")
    head = "\n\n".join(ratio_summary(r) for r in ratio_results)
    return (head + "\n\n" if head else "") + "\n".join(lines) + "\n\nSame-run ratios: " + "; ".join(ratios)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flatslip.core.benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print all figures as JSON")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    args = parser.parse_args(argv)
    results = run(quick=args.quick)
    print(json.dumps(results, indent=2, default=str) if args.json else summary(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
