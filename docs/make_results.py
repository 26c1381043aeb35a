"""Regenerate the README's results: every scenario on every reference backend with `flatslip run`.

Usage: python docs/make_results.py [--backends mujoco,pybullet,drake]   (writes
docs/results/<backend>-<scenario>/ and prints the markdown table of the README; Drake only when
its extra is installed). The log.npz files are not kept in the repository.

``python docs/make_results.py --estimator kinematic_kf`` does the same with the controller on
estimated states (default sensor noise) into docs/results/<estimator>/, and adds the
estimation-error columns.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

SCENARIOS = ("fixed-speed", "speed-steps", "speed-ramp", "push-vertical", "push-lateral")
try:
    import pydrake  # noqa: F401

    BACKENDS: tuple[str, ...] = ("mujoco", "pybullet", "drake")
except ImportError:  # pip install 'flatslip[drake]' for the third engine
    BACKENDS = ("mujoco", "pybullet")
ROOT = Path(__file__).resolve().parent / "results"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estimator", default=None, help="estimator plugin (default: ground truth)")
    parser.add_argument("--backends", default=",".join(BACKENDS),
                        help=f"comma-separated backends (default: {','.join(BACKENDS)})")
    args = parser.parse_args()
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    root = ROOT if args.estimator is None else ROOT / args.estimator
    extra = [] if args.estimator is None else ["--estimator", args.estimator]
    rows = []
    for backend in backends:
        for scenario in SCENARIOS:
            out = root / f"{backend}-{scenario}"
            proc = subprocess.run(["flatslip", "run", "--backend", backend, "--scenario", scenario,
                                   "--out", str(out), "--overwrite", "--quiet", *extra], capture_output=True, text=True)
            (out / "log.npz").unlink(missing_ok=True)
            for png in out.glob("*.png"):
                # Ground truth: the paper's figures on MuJoCo; an estimator: its estimation figure.
                if backend != "mujoco" or (args.estimator is not None and png.name != "estimation.png"):
                    png.unlink()
            m = json.loads((out / "metrics.json").read_text())
            crit = "; ".join(f"{c['name']}: {c['value']:.3f}" if isinstance(c["value"], float) else
                             f"{c['name']}: {c['value']}" for c in m["criteria"][1:])
            est = ""
            if args.estimator is not None:
                e = m["estimation_error"]
                est = (f" {1000 * e['base_velocity_rms_mps']:.1f} / {1000 * e['base_velocity_max_mps']:.0f} | "
                       f"{1000 * e['com_height_max_m']:.1f} | "
                       f"{1000 * max(e['roll_max_rad'], e['pitch_max_rad']):.1f} |")
            rows.append(f"| {backend} | {scenario} | {proc.returncode} | {'yes' if m['fell'] else 'no'} | "
                        f"{m['n_stances']} | {m['flight_vx_error_mps']:.3f} | {m['apex_error_m']:.4f} | "
                        f"{m['max_lateral_drift_m']:.3f} | {m['max_yaw_drift_rad']:.3f} | "
                        f"{m['realtime_factor']:.1f} | {'pass' if m['passed'] else 'FAIL'} | {crit} |{est}")
    est_head = "" if args.estimator is None else (" base velocity error RMS / max (mm/s) | CoM height "
                                                  "error max (mm) | roll/pitch error max (mrad) |")
    print("| backend | scenario | exit | fell | stances | flight speed error (m/s, last 5 s) | apex error (m) "
          "| lateral drift (m) | yaw drift (rad) | real-time factor | criteria | measured |" + est_head)
    print("| --- " * (12 + (3 if args.estimator else 0)) + "|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
