"""Push recovery in every phase (issue 13, item 3), judged from each run's log alone.

Usage::

    python docs/push_grid.py --backend mujoco --out docs/results/push-grid/mujoco [--workers 2]
    python docs/push_grid.py --cases lateral --backend pybullet ...   # a subset

Cases at 0.6 m/s, apex 0.41 m, 6 s runs, one push each, timed by the controller's phase with
``phase`` / ``phase_fraction`` (the first phase of that kind after 1.2 s):

* ``lateral``: 6.5 N·s to the left (+y) and to the right (-y), at stance fractions 0.0-0.9 and
  flight fractions 0.0-0.8 (steps of 0.1);
* ``sagittal``: 8 N·s forward and backward, at stance and flight fractions 0.2, 0.5 and 0.8;
* ``vertical``: 8 N·s downward at flight fractions 0.2, 0.5 and 0.8, running at 1.1 m/s.

"Recovered" (issue 13): no fall, and from 3 s after the push the stances alternate and every
flight's mean forward CoM speed is within 0.1 m/s of the command and its apex within 0.03 m of
the commanded apex (:mod:`flatslip.core.analysis.metrics`: flight phases and stances from the simulator's
contact flags). Writes ``results.csv`` and ``results.md`` (one row per case) under ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

SPEED, APEX, DURATION, PUSH_TIME = 0.6, 0.41, 6.0, 1.2
DIRECTIONS = {"left": (0.0, 1.0, 0.0), "right": (0.0, -1.0, 0.0), "forward": (1.0, 0.0, 0.0),
              "backward": (-1.0, 0.0, 0.0), "down": (0.0, 0.0, -1.0)}
#: Running speed of a direction's cases, m/s (SPEED unless given).
SPEEDS = {"down": 1.1}


def cases(which: str) -> list[tuple[str, float, str, float]]:
    """(direction, impulse N·s, phase, fraction) of the requested case set."""
    out = []
    if which in ("lateral", "all"):
        for d in ("left", "right"):
            out += [(d, 6.5, "stance", round(0.1 * k, 1)) for k in range(10)]
            out += [(d, 6.5, "flight", round(0.1 * k, 1)) for k in range(9)]
    if which in ("sagittal", "all"):
        for d in ("forward", "backward"):
            out += [(d, 8.0, p, f) for p in ("stance", "flight") for f in (0.2, 0.5, 0.8)]
    if which in ("vertical", "all"):
        out += [("down", 8.0, "flight", f) for f in (0.2, 0.5, 0.8)]
    return out


def judge(log: dict, t_push: float, fell: bool) -> dict:
    """Issue 13's recovery criterion on a run log (module docstring)."""
    from flatslip.core.analysis import metrics as M

    t_from = t_push + 3.0
    phases = [p for p in M.flight_phases(log) if p.t_start >= t_from]
    after = [s for s in M.stances(log) if s.t_start >= t_from]
    dv = max((abs(p.mean_vx - p.cmd_vx) for p in phases), default=math.inf)
    da = max((abs(p.apex - APEX) for p in phases), default=math.inf)
    alternate = M.alternates(after)
    ok = (not fell) and len(phases) >= 3 and alternate and dv <= 0.1 and da <= 0.03
    return {"recovered": ok, "flights_after": len(phases), "alternate": alternate,
            "max_speed_error_mps": dv, "max_apex_error_m": da}


def run_case(args: tuple) -> dict:
    backend, (direction, impulse, phase, fraction) = args
    from flatslip.core.runtime.scenarios import scenario_from_dict
    from flatslip.core.runtime.session import run_scenario

    j = [impulse * c for c in DIRECTIONS[direction]]
    sc = scenario_from_dict({"name": f"{direction}-{phase}-{fraction}", "duration": DURATION,
                             "speed": SPEEDS.get(direction, SPEED),
                             "apex": APEX, "pushes": [{"time": PUSH_TIME, "impulse": j, "phase": phase,
                                                       "phase_fraction": fraction}]})
    _, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    row = {"backend": backend, "direction": direction, "speed_mps": SPEEDS.get(direction, SPEED),
           "impulse_Ns": impulse, "phase": phase,
           "fraction": fraction, "fell": bool(metrics["fell"]), "fall_time_s": metrics.get("fall_time_s")}
    if len(log["pushes"]) == 0:
        row.update(recovered=False, note="push never applied")
        return row
    t_push = float(log["pushes"][0, 0])
    row["push_time_s"] = t_push
    row["realised_fraction"] = float(log["push_phase"][0, 1])
    row.update(judge(log, t_push, bool(metrics["fell"])))
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="mujoco")
    parser.add_argument("--cases", default="all", choices=("all", "lateral", "sagittal", "vertical"))
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    todo = [(args.backend, c) for c in cases(args.cases)]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(run_case, todo))
    args.out.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for r in rows for k in r})
    with open(args.out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    lines = ["| direction | m/s | N·s | phase | fraction | recovered | fell | max speed error m/s | max apex error m |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['direction']} | {r['speed_mps']} | {r['impulse_Ns']} | {r['phase']} | {r['fraction']} | "
                     f"{'yes' if r['recovered'] else 'no'} | {'yes' if r['fell'] else 'no'} | "
                     f"{r.get('max_speed_error_mps', math.nan):.3f} | {r.get('max_apex_error_m', math.nan):.3f} |")
    n_ok = sum(r["recovered"] for r in rows)
    lines.append(f"\n{n_ok} of {len(rows)} recovered ({args.backend}; `python docs/push_grid.py --backend "
                 f"{args.backend} --cases {args.cases}`).")
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
