"""Identify the speed feedforward of :class:`flatslip.core.control.controller.SpeedAdaptation`.

Usage::

    python docs/identify_speed_feedforward.py [--iterations 2] [--duration 6] [--jobs 2]

What it does (from the robot's own runs, judged from each run's log only):

1. For every tabulated speed and both backends, a fixed-speed run (above 0.6 m/s: ramped up from
   0.6 m/s at 0.3 m/s², then held for ``--duration``) with the residual observer off
   (``gain = 0``) and the current table as feedforward (all zeros at the first iteration, i.e.
   the planners get the user's command).
2. The steady flight-speed error at that speed: the mean of (mean forward CoM speed over a flight
   - command) over the flights of the last ``--window`` s of the run, from ``log.npz`` arrays.
3. The table is corrected by minus the mean of the two backends' errors (one parameter set for
   every backend), and 1-3 repeat ``--iterations`` times.

It prints each iteration's errors and the final table, and writes them to
docs/results/speed-feedforward/identification.json. The table is then copied into
``SpeedAdaptation.feedforward`` by hand (it is a controller parameter, reviewed like any other).
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "speed-feedforward"


def steady_error(job: tuple[str, float, tuple[float, ...], tuple[float, ...], float, float]) -> dict:
    """One fixed-speed run; its steady flight-speed error from the log."""
    from flatslip.core.analysis import metrics as M
    from flatslip.core.cli.run import run_scenario
    from flatslip.core.control.controller import SpeedAdaptation
    from flatslip.core.runtime.scenarios import SpeedSchedule, load_scenario

    backend, speed, speeds, table, duration, window = job
    schedule = SpeedSchedule.constant(speed)
    if speed > 0.6:
        # Started at 0.6 m/s and ramped (0.3 m/s^2 from 0.5 s): a start at 1.5 m/s from the
        # standing initial state falls on both backends; the last `window` s are held.
        schedule = SpeedSchedule((0.0, 0.5, 0.5 + (speed - 0.6) / 0.3), (0.6, 0.6, speed), "linear")
        duration += schedule.times[-1]
    scenario = replace(load_scenario("fixed-speed"), speed=schedule, duration=duration)
    adaptation = SpeedAdaptation(speeds=speeds, feedforward=table, gain=0.0, max_step=0.0, max_residual=0.0)
    status, metrics, log = run_scenario(scenario, {"backend": backend}, None, None, plots=False,
                                        speed_adaptation=adaptation)
    t_end = float(np.asarray(log["t"])[-1])
    flights = M.in_window(M.flight_phases(log), t_end - window, t_end)
    errors = [p.mean_vx - p.cmd_vx for p in flights]
    return {"backend": backend, "speed": speed, "fell": bool(metrics["fell"]), "flights": len(errors),
            "error": float(np.mean(errors)) if errors else float("nan"),
            "spread": float(np.std(errors)) if errors else float("nan")}


def main() -> int:
    from flatslip.core.control.controller import SpeedAdaptation

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--duration", type=float, default=6.0, help="s per run")
    parser.add_argument("--window", type=float, default=3.0, help="last s of a run that count")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--backends", nargs="+", default=["mujoco", "pybullet"])
    parser.add_argument("--start", choices=("zero", "current"), default="zero",
                        help="start from a zero table or from SpeedAdaptation's current one")
    args = parser.parse_args()
    speeds = tuple(SpeedAdaptation().speeds)
    table = np.zeros(len(speeds)) if args.start == "zero" else np.asarray(SpeedAdaptation().feedforward, float)
    history = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for it in range(args.iterations):
            jobs = [(b, v, speeds, tuple(float(x) for x in table), args.duration, args.window)
                    for v in speeds for b in args.backends]
            results = list(pool.map(steady_error, jobs))
            err = np.array([[r["error"] for r in results if r["speed"] == v] for v in speeds])
            history.append({"table": table.tolist(), "runs": results})
            print(f"iteration {it}: table {np.round(table, 3).tolist()}")
            for r in results:
                print(f"  {r['backend']:8s} {r['speed']:.2f} m/s: error {r['error']:+.4f} m/s "
                      f"(spread {r['spread']:.4f}, {r['flights']} flights{', FELL' if r['fell'] else ''})")
            # Zero command: hopping in place; the table is odd in the speed, so its value there is 0.
            table = np.where(np.asarray(speeds) == 0.0, 0.0, table - np.nanmean(err, axis=1))
    print(f"identified table (m/s) at speeds {list(speeds)}: {np.round(table, 3).tolist()}")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "identification.json").write_text(json.dumps(
        {"speeds": list(speeds), "feedforward": np.round(table, 4).tolist(), "iterations": history,
         "command": "python docs/identify_speed_feedforward.py " + " ".join(
             f"--{k.replace('_', '-')} {v}" if not isinstance(v, list) else f"--{k} {' '.join(v)}"
             for k, v in vars(args).items())}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
