"""Benchmark of one ``srb_convex`` MPC update (assembly + solve).

Problems are recorded from a 3 s run of the reduced-order loop (fixed speed, 0.6 m/s): every
MPC problem the stack built, in stance and in flight, on the event-aligned 0.4 s grid
(16-18 steps). Each is solved ``repeat`` times; the figures are over all solves:

* ``update``: one full :meth:`SRBConvexMPC.solve` as used in the loop (three QPs: two
  re-linearisations about the previous solution's predicted path);
* ``single_pass``: the same with ``relinearize=0`` (one QP);
* ``condense``: the vectorised condensing alone (linearise, discretise, build S);
* ``qp_solve``: DAQP's own solve time inside an update (from :class:`flatslip.core.numerics.qp.QPResult`).

Run with ``python -m flatslip.core.benchmark.mpc`` (one core; pin it with ``taskset -c 0``).
"""

from __future__ import annotations

import time

import numpy as np


def _record_problems(duration: float = 3.0) -> list:
    from flatslip.core.control.locomotion import LocomotionStack
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.numerics.srb import run_reduced_order
    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC
    from flatslip.plugins.planners.flat_slip import FlatSlipPlanner
    from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner

    problems: list = []
    mpc = SRBConvexMPC()
    solve = mpc.solve

    def recording(problem):
        problems.append(problem)
        return solve(problem)

    mpc.solve = recording  # type: ignore[method-assign]
    stance = FlatSlipPlanner()
    stack = LocomotionStack(stance, FlatSlipValuePlanner(stance_planner=stance), mpc)
    run_reduced_order(load_scenario("fixed-speed").with_overrides(duration=duration), stack)
    return problems


def _stats(seconds: list[float]) -> dict:
    a = np.asarray(seconds) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
            "n": int(a.size)}


def run(repeat: int = 20, duration: float = 3.0) -> dict:
    """Time MPC updates on recorded problems; returns the statistics per measured part."""
    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC

    problems = _record_problems(duration)
    full, single, condense, solve_only = [], [], [], []
    mpc_full, mpc_single = SRBConvexMPC(), SRBConvexMPC(relinearize=0)
    # Warm-up (allocations of the per-size DenseQP buffers).
    for p in problems[:5]:
        mpc_full.solve(p)
        mpc_single.solve(p)
    for _ in range(repeat):
        for p in problems:
            t0 = time.perf_counter()
            mpc_full.solve(p)
            full.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            mpc_single.solve(p)
            single.append(time.perf_counter() - t0)
            path = np.vstack([p.x0, p.x_ref])
            lin = 0.5 * (path[:-1] + path[1:])
            t0 = time.perf_counter()
            mpc_single.condense(p, lin[:, 0:3], lin[:, 3:6])
            condense.append(time.perf_counter() - t0)
            qp = mpc_single._qps.get(int(np.count_nonzero(p.contact)))  # filled by this problem's solve
            if qp is not None:
                solve_only.append(qp.solve().solve_time)
    steps = [len(p.dt) for p in problems]
    return {
        "problems": len(problems),
        "steps_min": int(min(steps)),
        "steps_max": int(max(steps)),
        "update": _stats(full),
        "single_pass": _stats(single),
        "condense": _stats(condense),
        "qp_solve": _stats(solve_only),
    }


def main() -> None:
    result = run()
    print(f"srb_convex on {result['problems']} recorded problems ({result['steps_min']}-{result['steps_max']} steps, "
          f"0.4 s event-aligned horizon)")
    for key in ("update", "single_pass", "condense", "qp_solve"):
        s = result[key]
        print(f"  {key:12s} median {s['median_ms']:.3f} ms   p99 {s['p99_ms']:.3f} ms   max {s['max_ms']:.3f} ms   (n={s['n']})")


if __name__ == "__main__":
    main()
