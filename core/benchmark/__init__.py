"""flatslip's benchmark script: every layer's compute time, and the closed loop's speed.

Run ``python -m flatslip.core.benchmark`` (``--json`` for machine-readable output, ``--quick``
for fewer repetitions). It measures, in one process so that alternatives compare as ratios
measured in the same run:

* the simulator step of each backend (:mod:`flatslip.core.benchmark.backends`),
* the stance planner, one V_S evaluation and a full foothold search
  (:mod:`flatslip.core.benchmark.planners`),
* one MPC update on problems recorded from the SRB loop (:mod:`flatslip.core.benchmark.mpc`),
* one WBC tick of each whole-body controller (:mod:`flatslip.core.benchmark.wbc`),
* the real-time factor of ``flatslip run`` (fixed-speed, 3 s) on each backend, with its
  per-layer telemetry (``flatslip bench`` reports the same for any stack, and compares the QP
  backends on recorded problems).

Timings are medians and 99th percentiles of wall time on whatever the machine is doing: pin
the process to one core (``taskset -c 0``) for steadier figures. Nothing here is asserted: speed
goals are written down in the README, not enforced by tests.
"""

from __future__ import annotations

import argparse
import json
import sys


def run(quick: bool = False) -> dict:
    """All benchmarks; returns a nested dict of figures (times in ms unless named *_us)."""
    from flatslip.core.api import load_scenario, run_scenario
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
    scenario = load_scenario("fixed-speed").with_overrides(duration=1.5 if quick else 3.0)
    for backend in out["backends"]:
        _, metrics, _ = run_scenario(scenario, {"backend": backend}, plots=False)
        out["closed_loop"][backend] = {
            "realtime_factor": metrics["realtime_factor"],
            "timing_ms": metrics["timing_ms"],
            "timing": metrics.get("timing"),  # per layer, with deadline misses (flatslip.core.runtime.telemetry)
        }
    return out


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
    return "\n".join(lines) + "\n\nSame-run ratios: " + "; ".join(ratios)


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
