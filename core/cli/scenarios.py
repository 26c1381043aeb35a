"""``flatslip scenarios``: the scenarios ``flatslip run`` and ``flatslip template`` accept."""

from __future__ import annotations

import argparse
import json

import numpy as np


def add_parser(subparsers) -> None:
    """Register the ``scenarios`` subcommand."""
    p = subparsers.add_parser("scenarios", help="list the built-in (and plugin) scenarios",
                              description="List the scenarios: name, duration, commands and pushes.")
    p.add_argument("--json", action="store_true", help="print the full definitions as JSON")
    p.set_defaults(func=cmd_scenarios)


def _speeds(sc) -> str:
    values = sorted(set(round(v, 3) for v in sc.speed.values))
    return "/".join(f"{v:g}" for v in values) + " m/s"


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Print the scenarios; returns the exit status."""
    from flatslip.core.runtime.scenarios import list_scenarios

    scenarios = list_scenarios()
    if args.json:
        print(json.dumps([s.as_dict() for s in scenarios], indent=2))
        return 0
    rows = [(s.name, f"{s.duration:g} s", _speeds(s), f"{s.apex:g} m",
             ", ".join(f"{float(np.linalg.norm(p.impulse)):g} N·s at {p.time:g} s" for p in s.pushes) or "-",
             s.description) for s in scenarios]
    header = ("name", "duration", "speed", "apex", "pushes", "description")
    widths = [max(len(str(r[i])) for r in rows + [header]) for i in range(5)]
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)) + "  " + header[5])
    for r in rows:
        print("  ".join(str(v).ljust(w) for v, w in zip(r, widths)) + "  " + r[5])
    print("\nAny of these, or a TOML file, goes to `flatslip run --scenario` (see flatslip.core.runtime.scenarios).")
    return 0
