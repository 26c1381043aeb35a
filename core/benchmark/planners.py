"""Benchmark of the SLIP planners (``python -m flatslip.core.benchmark.planners``).

Reports median and p99 wall time of: one passive-stance integration, one stance-planner QP
solve (reference done beforehand: this times flat_slip's numpy reference path, which runs when
its ``reference`` is replaced; the compiled path integrates the reference inside its kernel), one
V_S evaluation (simulation + fit + QP, compiled), one
full plan (with the sampled trajectory and inputs), and one full foothold search in flight
(bounded Brent over V_S), over touchdown states and flight states spread around the
nominal 0.6 m/s gait. Run on one otherwise idle core for figures comparable to the README.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np


def _stats(samples: list[float]) -> dict:
    a = np.asarray(samples) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "n": int(a.size)}


def reference_planners():
    """``flat_slip`` and ``flat_slip_value`` for the reference robot, built through the registry by
    the stack builder of ``flatslip run`` (:func:`flatslip.core.api.build_stack`).

    The benchmark also times parts of ``flat_slip`` beyond the :class:`StancePlanner` interface
    (its ``reference``, ``params`` and ``dt``) and reads ``flat_slip_value``'s
    ``last_evaluations``.
    """
    from flatslip.core import api

    stack = api.build_stack({"stance_planner": "flat_slip", "foothold_planner": "flat_slip_value"},
                            api.load_robot(), kinds=("stance_planner", "foothold_planner"))
    return stack["stance_planner"], stack["foothold_planner"]


def run(repeats: int = 200, seed: int = 0) -> dict:
    """Run the benchmark; returns {name: {"median_ms", "p99_ms", "n"}} plus "evaluations"."""
    from flatslip.core.numerics.slip import simulate_passive_stance, touchdown_state
    from flatslip.core.types import CentroidalState, GaitCommand

    rng = np.random.default_rng(seed)
    planner, footholds = reference_planners()
    command = GaitCommand(0.6, 0.41)
    nominal = planner.nominal(command)
    p = planner.params
    tds = [
        touchdown_state(0.6 + rng.uniform(-0.15, 0.15), 0.41,
                        nominal.touchdown_angle + math.radians(rng.uniform(-4, 4)), p)
        for _ in range(repeats)
    ]
    out: dict = {}

    def timed(fn, items):
        times = []
        for it in items:
            t0 = time.perf_counter()
            fn(it)
            times.append(time.perf_counter() - t0)
        return times

    planner.value(tds[0], command)  # warm caches (fixed point, basis)
    out["passive_stance"] = _stats(timed(lambda td: simulate_passive_stance(td, p, dt=planner.dt), tds))
    # QP only: reference simulation and fit are replaced by a precomputed reference.
    refs = {id(td): planner.reference(td, command) for td in tds}
    original = planner.reference
    planner.reference = lambda td, cmd: refs[id(td)]
    try:
        out["qp_solve"] = _stats(timed(lambda td: planner.value(td, command), tds))
    finally:
        planner.reference = original
    out["value_eval"] = _stats(timed(lambda td: planner.value(td, command), tds))
    out["full_plan"] = _stats(timed(lambda td: planner.plan(td, command), tds))

    states = [
        CentroidalState(t=0.0, com_pos=np.array([0.0, 0.0, rng.uniform(0.40, 0.43)]),
                        com_vel=np.array([0.6 + rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3)]),
                        euler=np.zeros(3), omega=np.zeros(3), foot_pos=np.zeros((2, 3)), contact=np.array([False, False]))
        for _ in range(repeats)
    ]
    evals = []

    def search(s):
        footholds.foothold(s, command, 0)
        evals.append(footholds.last_evaluations)

    out["foothold_search"] = _stats(timed(search, states))
    out["evaluations"] = {"median": float(np.median(evals)), "max": int(np.max(evals))}
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    result = run()
    if "--json" in argv:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{'benchmark':<18} {'median ms':>10} {'p99 ms':>10} {'n':>6}")
    for name, r in result.items():
        if "median_ms" in r:
            print(f"{name:<18} {r['median_ms']:10.3f} {r['p99_ms']:10.3f} {r['n']:6d}")
    ev = result["evaluations"]
    print(f"V_S evaluations per foothold search: median {ev['median']:.0f}, max {ev['max']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
