"""Steady running and speed steps across the envelope, judged from each run's log.

Usage::

    python docs/envelope_grid.py steady [--speeds 0.3 0.6 0.9 1.1 1.5] [--backends mujoco pybullet]
    python docs/envelope_grid.py steps [--pairs 0:0.6 0.3:1.1 ...] [--backends ...]

``steady``: a run at each speed (above 0.6 m/s ramped up from 0.6 m/s at 0.3 m/s², then held
5 s); over the flights of the last 3 s, the mean |flight speed - command| and |apex - command|
(metrics.flight_phases on log.npz arrays).

``steps``: for each pair a -> b, 3 s at a (ramped up first as above when a > 0.6), then a step
to b held 3 s. The settling time is the time from the step to the start of the first flight
from which every flight is within 0.05 m/s of b; the criterion of issue 13 is <= 1.0 s.

Writes a markdown table to stdout and JSON to docs/results/envelope/<mode>.json.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

OUT = Path(__file__).resolve().parent / "results" / "envelope"


def _schedule(v0: float, t_hold: float, v1: float | None, t_after: float):
    """0.6 m/s ramped at 0.3 m/s^2 to v0 if v0 > 0.6, held t_hold s, then a step to v1."""
    times, values = [0.0], [min(v0, 0.6) if v0 > 0.6 else v0]
    t = 0.0
    if v0 > 0.6:
        times += [0.5, 0.5 + (v0 - 0.6) / 0.3]
        values += [0.6, v0]
        t = times[-1]
    t_step = t + t_hold
    if v1 is not None:
        times += [t_step, t_step + 1e-3] if v0 > 0.6 else [t_step]
        values += [v0, v1] if v0 > 0.6 else [v1]
    interp = "linear" if v0 > 0.6 else "step"
    return times, values, interp, t_step, t_step + (t_after if v1 is not None else 0.0)


def one(job: tuple) -> dict:
    from flatslip.core.analysis import metrics as M
    from flatslip.core.cli.run import run_scenario
    from flatslip.core.runtime.scenarios import scenario_from_dict

    mode, backend, v0, v1 = job
    if mode == "steady":
        times, values, interp, t_end, _ = _schedule(v0, 5.0, None, 0.0)
        duration = t_end
    else:
        times, values, interp, t_step, duration = _schedule(v0, 3.0, v1, 3.0)
    sc = scenario_from_dict({"name": f"{mode}-{v0}-{v1}", "duration": duration,
                             "speed": {"times": times, "values": values, "interpolation": interp}})
    status, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    phases = M.flight_phases(log)
    row = {"backend": backend, "from": v0, "to": v1, "fell": bool(metrics["fell"]), "status": status}
    if mode == "steady":
        last = M.in_window(phases, duration - 3.0, duration)
        row["speed_error"] = M.speed_error(last)
        row["apex_error"] = M.apex_error(last, sc.apex)
        row["flights"] = len(last)
    else:
        after = [p for p in phases if p.t_start >= t_step]
        settle = float("inf")
        for k, p in enumerate(after):
            if all(abs(q.mean_vx - v1) <= 0.05 for q in after[k:]):
                settle = p.t_start - t_step
                break
        row["settle_s"] = settle
        row["worst_after_1s"] = max((abs(q.mean_vx - v1) for q in after if q.t_start >= t_step + 1.0), default=None)
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=("steady", "steps"))
    parser.add_argument("--speeds", nargs="+", type=float, default=[0.3, 0.6, 0.9, 1.1, 1.5])
    parser.add_argument("--pairs", nargs="+", default=None, help="a:b speed steps (default: every pair of "
                        "0, 0.3, 0.6, 0.9, 1.1, 1.5)")
    parser.add_argument("--backends", nargs="+", default=["mujoco", "pybullet"])
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    if args.mode == "steady":
        jobs = [("steady", b, v, None) for v in args.speeds for b in args.backends]
    else:
        grid = (0.0, 0.3, 0.6, 0.9, 1.1, 1.5)
        pairs = ([tuple(map(float, p.split(":"))) for p in args.pairs] if args.pairs else
                 [(a, b) for a in grid for b in grid if a != b])
        jobs = [("steps", b, a, c) for a, c in pairs for b in args.backends]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(one, jobs))
    if args.mode == "steady":
        print("| backend | speed (m/s) | fell | flight speed error (m/s) | apex error (m) | flights |")
        print("| --- | --- | --- | --- | --- | --- |")
        for r in rows:
            print(f"| {r['backend']} | {r['from']:.1f} | {'yes' if r['fell'] else 'no'} | {r['speed_error']:.4f} | "
                  f"{r['apex_error']:.4f} | {r['flights']} |")
    else:
        print("| backend | step (m/s) | fell | settled after (s) | worst flight error from 1.0 s (m/s) |")
        print("| --- | --- | --- | --- | --- |")
        for r in rows:
            w = r["worst_after_1s"]
            print(f"| {r['backend']} | {r['from']:.1f} -> {r['to']:.1f} | {'yes' if r['fell'] else 'no'} | "
                  f"{r['settle_s']:.2f} | {'-' if w is None else f'{w:.3f}'} |")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{args.mode}.json").write_text(json.dumps({"command": "python docs/envelope_grid.py " + args.mode,
                                                       "args": vars(args), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
