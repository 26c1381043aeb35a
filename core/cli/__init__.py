"""The ``flatslip`` command line.

Each subcommand lives in its own module exposing ``add_parser(subparsers)``; the parser
calls ``args.func(args)``, which returns the exit status. Errors that reach :func:`main` are
printed as one line and mapped to an exit status: 2 bad input
(:class:`~flatslip.core.errors.InvalidInputError`), 4 a simulator failure
(:class:`~flatslip.core.errors.SimulationError`), 3 any other flatslip error, 130 Ctrl-C
(outside a run; ``flatslip run`` handles it itself and writes its outputs).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from flatslip.core.errors import FlatslipError, InvalidInputError, SimulationError

#: Modules that contribute subcommands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "flatslip.core.cli.run",
    "flatslip.core.cli.scenarios",
    "flatslip.core.cli.check",
    "flatslip.core.cli.compare",
    "flatslip.core.cli.replay",
    "flatslip.core.cli.slip",
    "flatslip.core.cli.template",
    "flatslip.core.cli.sweep",
    "flatslip.core.cli.bench",
    "flatslip.core.cli.new_plugin",
)


def _cmd_plugins(args: argparse.Namespace) -> int:
    from flatslip.core.registry import get_registry

    registry = get_registry()
    rows = [c.as_dict() for c in registry.components(args.kind)]
    shadowed = [{**c.as_dict(), "shadowed": True} for c in getattr(registry, "shadowed", [])
                if args.kind is None or c.kind == args.kind]
    for r in shadowed:
        used = registry.get(r["kind"], r["name"]).distribution
        r["description"] = f"NOT USED: {r['kind']} {r['name']!r} is also registered by {used!r}; uninstall one"
    if args.json:
        print(json.dumps([{k: r[k] for k in ("kind", "name", "distribution", "version")}
                          for r in rows] + [{k: r[k] for k in ("kind", "name", "distribution", "version", "shadowed")}
                                            for r in shadowed], indent=2))
        return 0
    rows += shadowed
    widths = [max([len(str(r[k])) for r in rows] + [len(k)]) for k in ("kind", "name", "distribution", "version")]
    header = ("kind", "name", "distribution", "version")
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)) + "  description")
    for r in rows:
        print("  ".join(str(r[k]).ljust(w) for k, w in zip(header, widths)) + "  " + r["description"])
    return 0


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("flatslip")
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        return "(not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (subcommands from :data:`COMMAND_MODULES` included)."""
    parser = argparse.ArgumentParser(prog="flatslip", description="3D running of point-foot bipeds.")
    parser.add_argument("--version", action="version", version=f"flatslip {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("plugins", help="list registered components (layer, name, distribution, version)")
    p.add_argument("--json", action="store_true", help="print a JSON list of objects")
    p.add_argument("--kind", default=None, help="only this layer kind")
    p.set_defaults(func=_cmd_plugins)
    for module_name in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:  # subcommand not written yet
                continue
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flatslip`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except InvalidInputError as exc:
        print(f"flatslip {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except SimulationError as exc:
        print(f"flatslip {args.command}: error: {exc}", file=sys.stderr)
        return 4
    except FlatslipError as exc:
        print(f"flatslip {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"flatslip {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
