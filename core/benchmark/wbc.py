"""Benchmark of one whole-body-control tick for ``tsc_qp`` and ``placo_dynamics``.

A tick is everything :meth:`WholeBodyController.compute` does: state sync (conversion to
pinocchio's conventions), rigid-body terms, QP assembly, solve and torque computation.
States are drawn near the nominal posture with random velocities, cycling through the four
stance configurations (both feet, left, right, flight) so the figures mix them as a run does.

Run ``python -m flatslip.core.benchmark.wbc`` (prints median and p99 in µs); :func:`run` returns
the numbers. For ``tsc_qp`` the breakdown separates the pinocchio terms, the daqp solve and
the rest (assembly, torques, conversions), and compares the solve time of the formulation
used (torques eliminated, 12 + 3 n_c variables) with the textbook one that keeps τ as
decision variables (18 + 3 n_c variables, all 12 rows of the dynamics as equalities).
"""

from __future__ import annotations

import gc
import time

import numpy as np

from flatslip.core.numerics.qp import DenseQP
from flatslip.core.types import RobotState, WBCCommand

STANCES = ((True, True), (True, False), (False, True), (False, False))


def _states_and_commands(robot, n: int, seed: int = 0):
    from flatslip.core.numerics.robot_dynamics import RobotDynamics

    rng = np.random.default_rng(seed)
    dyn = RobotDynamics(robot)
    cases = []
    for k in range(n):
        q = robot.nominal_q + rng.uniform(-0.15, 0.15, 6)
        quat = np.array([1.0, 0.0, 0.0, 0.0]) + 0.05 * rng.standard_normal(4)
        state = RobotState.make(
            base_pos=[0.0, 0.0, robot.nominal_base_height], base_quat=quat,
            base_lin_vel=0.5 * rng.standard_normal(3), base_ang_vel=0.5 * rng.standard_normal(3),
            q=q, qd=2.0 * rng.standard_normal(6),
        )
        stance = STANCES[k % 4]
        _, points = dyn.foot_points(state)
        com, _ = dyn.com_state(state)
        nc = max(sum(stance), 1)
        forces = np.array([[0.0, 0.0, robot.total_mass * 9.81 / nc if s else 0.0] for s in stance])
        command = WBCCommand(
            stance=np.array(stance), com_pos=com + 0.01 * rng.standard_normal(3),
            com_vel=0.1 * rng.standard_normal(3), com_acc=rng.standard_normal(3),
            base_quat=np.array([1.0, 0.0, 0.0, 0.0]), base_ang_vel=np.zeros(3), base_ang_acc=np.zeros(3),
            foot_pos=points + 0.01 * rng.standard_normal((2, 3)), foot_vel=0.1 * rng.standard_normal((2, 3)),
            foot_acc=np.zeros((2, 3)), forces=forces,
        )
        cases.append((state, command))
    return cases


def _stats(samples_s) -> dict:
    us = np.asarray(samples_s) * 1e6
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "n": int(len(us))}


def _time_ticks(wbc, cases, repeats: int):
    for state, command in cases[:20]:  # warm-up
        wbc.compute(state, command)
    samples = {s: [] for s in STANCES}
    all_samples = []
    gc.disable()
    try:
        for _ in range(repeats):
            for state, command in cases:
                t0 = time.perf_counter()
                out = wbc.compute(state, command)
                dt = time.perf_counter() - t0
                if not out.ok:
                    raise RuntimeError(f"{type(wbc).__name__} failed during the benchmark: {out.status}")
                all_samples.append(dt)
                samples[(bool(command.stance[0]), bool(command.stance[1]))].append(dt)
    finally:
        gc.enable()
    return all_samples, samples


def _full_dynamics_solve_time(wbc, cases) -> list[float]:
    """daqp solve time of the same QP with τ kept as variables (for comparison only)."""
    times = []
    for state, command in cases:
        wbc.compute(state, command)
        stance = (bool(command.stance[0]), bool(command.stance[1]))
        lay = wbc._layouts[stance]
        small = lay.qp
        nv, nf = wbc.nv, 3 * lay.nc
        nj = nv - 6
        n = nv + nf + nj  # [a, F, τ]
        qp = DenseQP(n, nv + nf, 4 * lay.nc)
        qp.P[: nv + nf, : nv + nf] = small.P
        qp.P[nv + nf :, nv + nf :] = np.eye(nj) * 1e-9
        qp.q[: nv + nf] = small.q
        dyn = wbc.dyn
        Jc = dyn.J_contact[lay.feet].reshape(nf, nv)
        qp.A[:nv, :nv] = dyn.M
        qp.A[:nv, nv : nv + nf] = -Jc.T
        qp.A[6:nv, nv + nf :] = -np.eye(nj)
        qp.b[:nv] = -dyn.nle
        qp.A[nv:, :nv] = Jc
        qp.b[nv:] = -dyn.contact_drift[lay.feet].reshape(-1)
        qp.G[:, : nv + nf] = small.G[: 4 * lay.nc]
        qp.lb[: nv + nf] = small.lb
        qp.ub[: nv + nf] = small.ub
        qp.lb[nv + nf :] = -wbc.robot.torque_limits
        qp.ub[nv + nf :] = wbc.robot.torque_limits
        result = qp.solve()
        if result.ok:
            times.append(result.solve_time)
    return times


def run(n_states: int = 200, repeats: int = 5, seed: int = 0) -> dict:
    """Time both plugins; returns ``{plugin: {"tick": stats, "by_stance": {...}, ...}}``.

    Each stats dict has ``median_us``, ``p99_us`` and ``n``.
    """
    from flatslip.core import api

    robot = api.load_robot()
    cases = _states_and_commands(robot, n_states, seed)
    results: dict = {}
    for name in ("tsc_qp", "placo_dynamics"):
        # Through the registry, as flatslip run builds them; the tsc_qp breakdown below reads that
        # controller's own attributes beyond the WholeBodyController interface (dyn, last_result,
        # nv, robot and its per-stance QP layouts).
        wbc = api.build_stack({"wbc": name}, robot, kinds=("wbc",))["wbc"]
        all_samples, by_stance = _time_ticks(wbc, cases, repeats)
        results[name] = {
            "tick": _stats(all_samples),
            "by_stance": {_stance_name(s): _stats(v) for s, v in by_stance.items()},
        }
        if name == "tsc_qp":
            terms, solves = [], []
            for state, command in cases:
                t0 = time.perf_counter()
                wbc.dyn.update(state)
                terms.append(time.perf_counter() - t0)
                wbc.compute(state, command)
                solves.append(wbc.last_result.solve_time)
            results[name]["pinocchio_terms"] = _stats(terms)
            results[name]["daqp_solve"] = _stats(solves)
            results[name]["daqp_solve_with_torque_variables"] = _stats(_full_dynamics_solve_time(wbc, cases))
    return results


def _stance_name(stance) -> str:
    return {(True, True): "double", (True, False): "left", (False, True): "right", (False, False): "flight"}[stance]


def main() -> None:
    results = run()
    print("one WBC tick (state sync + terms + assembly + solve + torques), µs")
    for name, r in results.items():
        t = r["tick"]
        print(f"{name:15s} median {t['median_us']:7.1f}  p99 {t['p99_us']:7.1f}  (n={t['n']})")
        for stance, s in r["by_stance"].items():
            print(f"  {stance:7s}      median {s['median_us']:7.1f}  p99 {s['p99_us']:7.1f}")
        for key in ("pinocchio_terms", "daqp_solve", "daqp_solve_with_torque_variables"):
            if key in r:
                s = r[key]
                print(f"  {key:33s} median {s['median_us']:6.1f}  p99 {s['p99_us']:6.1f}")


if __name__ == "__main__":
    main()
