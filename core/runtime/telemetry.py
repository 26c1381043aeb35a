"""Per-layer compute-time telemetry of a closed-loop run (``timing`` in ``metrics.json``).

:func:`layer_summary` turns the raw per-call timings a run records
(:attr:`flatslip.core.runtime.runner.RunResult.timings`: layer -> list of seconds, one entry per call)
into per-layer statistics, the count of calls that missed the layer's deadline, and the
loop's real-time factor. :func:`format_table` prints them as a readable table.

Deadlines (the period a layer must finish in to keep its rate on a real robot):

========================  ===========  ==========================================================
layer                     period       why
========================  ===========  ==========================================================
``wbc``                   2 ms         the whole-body QP runs at 500 Hz (the paper's Fig. 2)
``mpc``                   33.3 ms      the MPC runs at 30 Hz
``foothold_planner``      33.3 ms      re-evaluated at 30 Hz (and at events)
``stance_planner``        33.3 ms      (decision) it runs at touchdown and for the MPC's
                                       predicted next stance; its plan feeds the 30 Hz MPC, so
                                       it shares the MPC's budget
``tick``                  2 ms         the planning stack's control tick (mode organizer, the
                                       planners and the MPC when due, the WBC command), 500 Hz
``controller``            2 ms         the whole controller tick (stack + swing shaping + WBC)
``estimator``             2 ms         (decision) the estimator updates once per control tick
``backend_step``          2 ms         (decision) simulated physics per control tick (2 ms of
                                       simulated time); slower than that is slower than real
                                       time
========================  ===========  ==========================================================

A layer not in :data:`LAYER_PERIODS` is summarised without a deadline (``period_ms`` and
``deadline_misses`` are None). All times in the summary are milliseconds unless the key ends
in ``_s``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from flatslip.core.errors import InvalidInputError

#: Deadline per layer in s (see the module docstring for the reasons).
LAYER_PERIODS: dict[str, float] = {
    "stance_planner": 1.0 / 30.0,
    "foothold_planner": 1.0 / 30.0,
    "mpc": 1.0 / 30.0,
    "wbc": 0.002,
    "tick": 0.002,
    "controller": 0.002,
    "estimator": 0.002,
    "backend_step": 0.002,
}

#: Human-readable layer names, in table order.
LAYER_LABELS: dict[str, str] = {
    "stance_planner": "stance planner",
    "foothold_planner": "foothold planner",
    "mpc": "MPC",
    "wbc": "WBC",
    "tick": "stack tick (planning)",
    "controller": "controller tick",
    "estimator": "estimator",
    "backend_step": "simulator step",
}


def _layer_stats(name: str, samples: Sequence[float], period: float | None) -> dict:
    x = np.asarray(samples, dtype=float).reshape(-1)
    if not np.all(np.isfinite(x)) or np.any(x < 0):
        raise InvalidInputError(f"timings[{name!r}] must be finite, non-negative durations in s")
    out: dict = {
        "calls": int(x.size),
        "median_ms": None, "p99_ms": None, "max_ms": None, "mean_ms": None,
        "total_s": float(x.sum()),
        "period_ms": None if period is None else 1e3 * period,
        "deadline_misses": None,
    }
    if x.size:
        ms = 1e3 * x
        out.update(median_ms=float(np.median(ms)), p99_ms=float(np.percentile(ms, 99)),
                   max_ms=float(ms.max()), mean_ms=float(ms.mean()))
    if period is not None:
        out["deadline_misses"] = int(np.count_nonzero(x > period))
    return out


def layer_summary(timings: Mapping[str, Sequence[float]], sim_time: float | None = None,
                  wall_time: float | None = None, periods: Mapping[str, float] | None = None) -> dict:
    """Per-layer compute-time statistics of a run.

    Args:
        timings: Layer name -> compute time of each call, s (as
            :attr:`flatslip.core.runtime.runner.RunResult.timings`).
        sim_time: Simulated time of the run, s (for the real-time factor).
        wall_time: Wall time of the loop, s.
        periods: Deadlines in s overriding or extending :data:`LAYER_PERIODS`.

    Returns:
        ``{"layers": {layer: {"calls", "median_ms", "p99_ms", "max_ms", "mean_ms", "total_s",
        "period_ms", "deadline_misses", "share_of_wall"}}, "loop": {"sim_time_s", "wall_time_s",
        "realtime_factor", "outside_layers_s"}}``. Statistics of a layer with no calls are None; ``deadline_misses``
        counts calls strictly longer than the period (None without a period); ``share_of_wall``
        is the layer's total time over the loop's wall time (None without ``wall_time``; the
        layers nest: the stack tick contains the planners and the MPC, the controller tick the
        stack tick and the WBC). ``realtime_factor`` is sim_time / wall_time;
        ``outside_layers_s`` the wall time spent outside the controller tick, the simulator
        step and the estimator (the runner's own work: measurements, logging, checks).
    """
    if not isinstance(timings, Mapping):
        raise InvalidInputError(f"timings must be a mapping layer -> list of seconds, got {type(timings).__name__}")
    table = dict(LAYER_PERIODS)
    for name, value in (periods or {}).items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise InvalidInputError(f"period of {name!r} must be a positive number of seconds, got {value!r}")
        table[name] = float(value)
    for label, value in (("sim_time", sim_time), ("wall_time", wall_time)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise InvalidInputError(f"{label} must be a non-negative number of seconds, got {value!r}")
    layers = {}
    order = [k for k in LAYER_LABELS if k in timings] + sorted(k for k in timings if k not in LAYER_LABELS)
    for name in order:
        stats = _layer_stats(name, timings[name], table.get(name))
        stats["share_of_wall"] = stats["total_s"] / wall_time if wall_time else None
        layers[name] = stats
    rtf = sim_time / wall_time if (sim_time is not None and wall_time) else None
    # The layers that do not nest in one another; what the loop spends beyond them is the
    # runner's own work (measurements, logging, checks, pushes).
    top = [k for k in ("controller", "backend_step", "estimator") if k in layers]
    if "controller" not in layers:
        top += [k for k in ("tick", "wbc") if k in layers]
    other = wall_time - sum(layers[k]["total_s"] for k in top) if (wall_time and top) else None
    return {"layers": layers, "loop": {"sim_time_s": sim_time, "wall_time_s": wall_time, "realtime_factor": rtf,
                                       "outside_layers_s": other}}


def format_table(summary: dict) -> str:
    """A fixed-width table of :func:`layer_summary`'s output, one row per layer."""
    head = ("layer", "calls", "median ms", "p99 ms", "max ms", "total s", "% wall", "period ms", "misses")
    rows = []

    def f(v, digits=3):
        return "-" if v is None else f"{v:.{digits}f}"

    for name, s in summary["layers"].items():
        share = None if s["share_of_wall"] is None else 100.0 * s["share_of_wall"]
        rows.append((LAYER_LABELS.get(name, name), str(s["calls"]), f(s["median_ms"]), f(s["p99_ms"]),
                     f(s["max_ms"]), f(s["total_s"]), f(share, 1), f(s["period_ms"], 1),
                     "-" if s["deadline_misses"] is None else str(s["deadline_misses"])))
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(head, widths)))]
    for r in rows:
        lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    loop = summary["loop"]
    if loop.get("outside_layers_s") is not None and loop.get("wall_time_s"):
        lines.append(f"outside the layers (runner: measurements, logging, checks): {loop['outside_layers_s']:.3f} s, "
                     f"{100 * loop['outside_layers_s'] / loop['wall_time_s']:.1f} % wall")
    if loop.get("realtime_factor") is not None:
        lines.append(f"real-time factor: {loop['realtime_factor']:.2f}x "
                     f"({loop['sim_time_s']:.2f} s simulated in {loop['wall_time_s']:.2f} s wall)")
    return "\n".join(lines)


__all__ = ["LAYER_LABELS", "LAYER_PERIODS", "format_table", "layer_summary"]
