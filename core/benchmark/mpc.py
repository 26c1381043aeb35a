"""Benchmark of one ``srb_convex`` MPC update (assembly + solve).

Problems are recorded from a 3 s run of the reduced-order loop (fixed speed, 0.6 m/s): every
MPC problem the stack built, in stance and in flight, on the event-aligned 0.4 s grid
(16-18 steps). Each is solved ``repeat`` times; the figures are over all solves:

* ``update``: one full :meth:`SRBConvexMPC.solve` as used in the loop (three QPs: two
  re-linearisations about the previous solution's predicted path);
* ``single_pass``: the same with ``relinearize=0`` (one QP);
* ``condense``: the numpy condensing alone (:meth:`SRBConvexMPC.condense`: linearise, discretise,
  build S; an update runs a compiled kernel that skips S's structural zeros, with the QP cost
  assembly, in each pass: the same matrices to 1e-12 relative, not the same bits);
* ``qp_solve``: DAQP's own solve time inside an update (from :class:`flatslip.core.numerics.qp.QPResult`).

Run with ``python -m flatslip.core.benchmark.mpc`` (one core; pin it with ``taskset -c 0``).
"""

from __future__ import annotations

import time

import numpy as np

#: The reference planning stack this benchmark measures, by layer kind.
NAMES = {"stance_planner": "flat_slip", "foothold_planner": "flat_slip_value", "mpc": "srb_convex"}


def _reference(robot, kinds: tuple[str, ...] = tuple(NAMES), **mpc_options) -> dict:
    """The components of :data:`NAMES` of ``kinds`` for ``robot``, built through the registry by
    the stack builder of ``flatslip run`` (:func:`flatslip.core.api.build_stack`)."""
    from flatslip.core import api

    return api.build_stack(NAMES, robot, options={"mpc": mpc_options}, kinds=kinds)


def record_problems(duration: float = 3.0) -> list:
    """Every MPC problem the reference planning stack of the shipped robot builds in a
    ``duration`` s run of the reduced-order loop (the MPC plans with the robot's own single
    rigid body, :func:`~flatslip.core.control.locomotion.build_locomotion_stack`)."""
    from flatslip.core import api
    from flatslip.core.control.locomotion import build_locomotion_stack
    from flatslip.core.numerics.srb import run_reduced_order

    problems: list = []
    robot = api.load_robot()
    comps = _reference(robot)
    mpc = comps["mpc"]
    solve = mpc.solve

    def recording(problem):
        problems.append(problem)
        return solve(problem)

    mpc.solve = recording  # type: ignore[method-assign]
    stack = build_locomotion_stack(robot, comps["stance_planner"], comps["foothold_planner"], mpc)
    run_reduced_order(api.load_scenario("fixed-speed").with_overrides(duration=duration), stack)
    return problems


def _stats(seconds: list[float]) -> dict:
    a = np.asarray(seconds) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
            "n": int(a.size)}


def run(repeat: int = 20, duration: float = 3.0) -> dict:
    """Time MPC updates on recorded problems; returns the statistics per measured part."""
    from flatslip.core import api

    problems = record_problems(duration)
    full, single, condense, solve_only = [], [], [], []
    # Beyond the MPC interface, the benchmark times srb_convex's own condense() and reads the
    # per-contact-count DenseQP it keeps (_qps) for DAQP's solve time.
    robot = api.load_robot()
    mpc_full = _reference(robot, ("mpc",))["mpc"]
    mpc_single = _reference(robot, ("mpc",), relinearize=0)["mpc"]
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
