"""What each push-recovery method buys: the lateral 6.5 N·s push at 0.1 of a stance without it.

Usage: ``python docs/push_ablation.py [--backend mujoco] [--workers 1]``

Runs the push to the left (+y, toward the stance foot's side: the crossover case) and to the
right (-y) at 0.1 of the first stance after 1.2 s (a left stance), 6 s at 0.6 m/s, with the
full reference stack and with one method switched off at a time. The switches are this
script's, applied in the worker process before the run (they are not controller options:
one parameter set serves every run):

* ``same_foot``: ``LocomotionConfig.crossover_limit = None`` (always alternate);
* ``release``: no early lift-off before the knee stop (``ExtensionRelease``);
* ``friction``: no friction bound on the lateral foothold offset (``LateralRule``);
* ``force_free``: touchdowns planned as measured (``touchdown_compression_tol = inf``);
* ``blend``: the full 0.15 s swing blend for a same-foot step (``SwingConfig.blend_fraction``);
* ``overlong``: no touchdown of the other foot after an overlong stance
  (``ModeOrganizer.update`` ignores ``stance_over``).

Each run is judged as in ``docs/push_grid.py`` (issue 13's "recovered", from the log).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

SWITCHES = ("none", "same_foot", "release", "friction", "force_free", "blend", "overlong")


def _switch_off(name: str) -> None:
    import flatslip.core.controller as C
    import flatslip.core.locomotion as L
    import flatslip.plugins.planners.flat_slip_value as V

    if name == "same_foot":
        init = L.LocomotionStack.__init__

        def stack_init(self, *a, **k):
            init(self, *a, **k)
            self.config.crossover_limit = None
        L.LocomotionStack.__init__ = stack_init
    elif name == "release":
        C.RunningController._release_extended = lambda self, estimate, state, command: command
    elif name == "friction":
        rule_init = V.LateralRule.__init__

        def lateral_init(self, *a, **k):
            rule_init(self, *a, **k)
            self.friction_ratio = math.inf
        V.LateralRule.__init__ = lateral_init
    elif name == "force_free":
        init = L.LocomotionStack.__init__

        def stack_init(self, *a, **k):
            init(self, *a, **k)
            self.config.touchdown_compression_tol = math.inf
        L.LocomotionStack.__init__ = stack_init
    elif name == "blend":
        ctl_init = C.RunningController.__init__

        def controller_init(self, *a, **k):
            ctl_init(self, *a, **k)
            self.swing.blend_fraction = math.inf
        C.RunningController.__init__ = controller_init
    elif name == "overlong":
        update = L.ModeOrganizer.update
        L.ModeOrganizer.update = lambda self, state, stance_over=False: update(self, state)


def run(args: tuple) -> dict:
    backend, switch, side = args
    _switch_off(switch)
    from docs_push_grid import judge  # loaded by _init_worker from push_grid.py
    from flatslip.core.cli_run import run_scenario
    from flatslip.core.scenarios import scenario_from_dict

    sc = scenario_from_dict({"name": "ablation", "duration": 6.0, "speed": 0.6, "apex": 0.41,
                             "pushes": [{"time": 1.2, "impulse": [0.0, 6.5 * side, 0.0], "phase": "stance",
                                         "phase_fraction": 0.1}]})
    _, metrics, log = run_scenario(sc, {"backend": backend}, plots=False)
    row = {"switch": switch, "side": "left" if side > 0 else "right", "fell": bool(metrics["fell"]),
           "fall_time_s": metrics.get("fall_time_s"), "fall_reason": metrics.get("fall_reason")}
    if len(log["pushes"]):
        t_push = float(log["pushes"][0, 0])
        row["push_time_s"] = t_push
        row.update(judge(log, t_push, bool(metrics["fell"])))
    return row


def main() -> int:
    from pathlib import Path

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="mujoco")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    here = Path(__file__).resolve().parent
    todo = [(args.backend, s, side) for s in SWITCHES for side in (1.0, -1.0)]
    # One run per fresh process: the switches patch classes, and must not leak into the next run.
    with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_init_worker, initargs=(str(here),), max_tasks_per_child=1) as pool:
        rows = list(pool.map(run, todo))
    print("| switched off | push | outcome | max speed error m/s | max apex error m |")
    print("| --- | --- | --- | --- | --- |")
    for r in rows:
        if r["fell"]:
            outcome = f"fell at {r['fall_time_s']:.2f} s ({r['fall_reason']})"
        else:
            outcome = "recovered" if r.get("recovered") else "no fall, not recovered"
        print(f"| {r['switch']} | {r['side']} | {outcome} | {r.get('max_speed_error_mps', math.nan):.3f} | "
              f"{r.get('max_apex_error_m', math.nan):.3f} |")
    return 0


def _init_worker(here: str) -> None:
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("docs_push_grid", f"{here}/push_grid.py")
    sys.modules["docs_push_grid"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sys.modules["docs_push_grid"])


if __name__ == "__main__":
    raise SystemExit(main())
