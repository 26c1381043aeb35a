"""Benchmark of the simulator backends: wall time of one physics step.

Run with ``python -m flatslip.core.benchmark.backends``. For every registered backend the robot
is dropped 2 cm onto its feet under a joint-space posture hold and simulated for
``steps`` physics steps of 1 ms; the timed call is ``backend.step(tau)`` with ``n=1``, which
includes the backend's per-step contact reading. ``get_state`` (needed by any controller
each tick) is timed separately.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from flatslip.core.registry import Registry
from flatslip.core.types import RobotState

KP, KD = 80.0, 1.0


def _bench_one(backend, robot, steps: int) -> dict:
    backend.reset(RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height + 0.02], q=robot.nominal_q))
    step_times = np.empty(steps)
    state_times = np.empty(steps)
    for k in range(steps):
        t0 = time.perf_counter()
        s = backend.get_state()
        t1 = time.perf_counter()
        tau = KP * (robot.nominal_q - s.q) - KD * s.qd
        t2 = time.perf_counter()
        backend.step(tau)
        t3 = time.perf_counter()
        state_times[k] = t1 - t0
        step_times[k] = t3 - t2
    return {
        "version": backend.version,
        "step_median_us": float(np.median(step_times) * 1e6),
        "step_p99_us": float(np.percentile(step_times, 99) * 1e6),
        "get_state_median_us": float(np.median(state_times) * 1e6),
        "real_time_factor": float(backend.dt / np.median(step_times + state_times)),
        "steps": steps,
    }


def run(steps: int = 5000, names: list[str] | None = None) -> dict:
    """Time ``step()`` of each backend.

    Args:
        steps: Number of 1 ms physics steps per backend.
        names: Backends to time (default: every registered backend).

    Returns:
        ``{name: {"step_median_us", "step_p99_us", "get_state_median_us",
        "real_time_factor", "version", "steps"}}`` with times in microseconds.
    """
    from flatslip.models import load_robot

    robot = load_robot()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        registry = Registry()
    results = {}
    for name in names or registry.names("backend"):
        backend = registry.create("backend", name, robot)
        try:
            _bench_one(backend, robot, 200)  # warm-up
            results[name] = _bench_one(backend, robot, steps)
        finally:
            backend.close()
    return results


def main() -> None:
    results = run()
    print(f"{'backend':10s} {'step median':>12s} {'step p99':>10s} {'get_state':>10s} {'x real time':>11s}  version")
    for name, r in results.items():
        print(f"{name:10s} {r['step_median_us']:10.1f}us {r['step_p99_us']:8.1f}us "
              f"{r['get_state_median_us']:8.1f}us {r['real_time_factor']:11.1f}  {r['version']}")


if __name__ == "__main__":
    main()
