"""The command-line options that choose a stack: component names, ``--set KIND.OPTION=VALUE``
and ``--stack FILE.toml``, shared by run, check, bench, compare, template and sweep.

A stack file names the components and their options, one table (or one string) per layer kind::

    # stack.toml
    backend = "mujoco"                # a string: the component name only

    [wbc]
    name = "tsc_qp"                   # optional: the default component of the kind otherwise
    options = { com_kp = 80.0, com_kd = 18.0 }

    [mpc.options]                     # options of the default (or the command line's) MPC
    horizon = 12

Kinds: ``backend``, ``estimator``, ``stance_planner``, ``foothold_planner``, ``mpc``, ``wbc``.
Precedence, from the strongest: a name given on the command line (``--wbc``), then the stack
file, then the defaults (:data:`flatslip.core.runtime.session.DEFAULTS`); for options, ``--set``
over the stack file's ``options``. Every option is checked against the component it is given
to when the stack is built: an unknown option or a value of the wrong type is bad input (exit
status 2) and the message names the accepted options.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from flatslip.core.errors import InvalidInputError, did_you_mean
from flatslip.core.interfaces import KINDS

#: The option each kind's name is given with on the command line.
NAME_FLAGS = {k: "--" + k.replace("_", "-") for k in KINDS}


def add_command_arguments(parser) -> None:
    """The constant gait-command flags of run and template (``--speed``, ``--lateral-speed``,
    ``--yaw-rate``, ``--heading``, ``--apex``): each replaces the scenario's schedule."""
    parser.add_argument("--speed", type=float, default=None,
                   help="constant forward speed command, m/s, negative runs backward (replaces the schedule)")
    parser.add_argument("--lateral-speed", type=float, default=None,
                   help="constant lateral speed command, m/s, positive to the left of the heading (replaces the schedule)")
    parser.add_argument("--yaw-rate", type=float, default=None,
                   help="constant yaw rate command, rad/s, positive turns left (replaces the scenario's yaw rate or "
                        "heading; not with --heading)")
    parser.add_argument("--heading", type=float, default=None,
                   help="constant heading command, rad (replaces the scenario's yaw rate or heading; not with --yaw-rate)")
    parser.add_argument("--apex", type=float, default=None, help="apex CoM height command, m")


def add_name_arguments(p: argparse.ArgumentParser, kinds=KINDS) -> None:
    """``--backend``, ``--wbc``, ... for ``kinds``; default None so that a stack file can name them."""
    from flatslip.core.runtime.session import DEFAULTS

    for kind in kinds:
        p.add_argument(NAME_FLAGS[kind], dest=kind, default=None,
                       help=f"{kind.replace('_', ' ')} plugin (default: the stack file's, else {DEFAULTS[kind]})")


def add_option_arguments(p: argparse.ArgumentParser) -> None:
    """``--set`` (repeatable) and ``--stack``."""
    p.add_argument("--set", dest="set_options", action="append", default=[], metavar="KIND.OPTION=VALUE",
                   help="a component option, e.g. --set wbc.com_kp=80 (repeatable; VALUE is a TOML value; "
                        "unknown options and wrong types are refused with the accepted ones)")
    p.add_argument("--stack", default=None, metavar="FILE.toml",
                   help="a stack file naming the components and their options (see docs/stack-files.md); "
                        "--set and the name options override it")


def load_stack_file(path) -> tuple[dict[str, str], dict[str, dict]]:
    """``(names, options)`` from a stack file (module docstring).

    Raises:
        InvalidInputError: The file is missing, is no TOML, or has an unknown kind or key.
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"--stack {str(path)!r}: no such file; give a TOML file naming the components, "
                                f"e.g. [wbc] name = \"tsc_qp\" options = {{ com_kp = 80.0 }}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"--stack {str(path)!r} is not valid TOML: {exc}") from None
    names: dict[str, str] = {}
    options: dict[str, dict] = {}
    for kind, entry in data.items():
        if kind not in KINDS:
            raise InvalidInputError(f"--stack {str(path)!r}: unknown layer kind {kind!r}{did_you_mean(kind, KINDS)}; "
                                    f"kinds: {', '.join(KINDS)}")
        if isinstance(entry, str):
            names[kind] = entry
            continue
        if not isinstance(entry, dict):
            raise InvalidInputError(f"--stack {str(path)!r}: {kind} must be a component name (string) or a table "
                                    f"with 'name' and 'options', got {entry!r}")
        extra = sorted(set(entry) - {"name", "options"})
        if extra:
            raise InvalidInputError(f"--stack {str(path)!r}: [{kind}] has no key {extra[0]!r}"
                                    f"{did_you_mean(extra[0], ('name', 'options'))}; keys: name (the component), "
                                    f"options (a table of its options)")
        if "name" in entry:
            if not isinstance(entry["name"], str):
                raise InvalidInputError(f"--stack {str(path)!r}: [{kind}] name must be a string, got {entry['name']!r}")
            names[kind] = entry["name"]
        opts = entry.get("options", {})
        if not isinstance(opts, dict):
            raise InvalidInputError(f"--stack {str(path)!r}: [{kind}] options must be a table, got {opts!r}")
        if opts:
            options[kind] = dict(opts)
    return names, options


def stack_from_args(args: argparse.Namespace, kinds=KINDS, fixed: dict | None = None) -> tuple[dict, dict]:
    """The ``(names, options)`` the command line asks for, for ``kinds``.

    Args:
        args: Parsed arguments with ``set_options``, ``stack`` and one attribute per kind in
            ``kinds`` that has a name option (missing attributes are fine).
        kinds: The layer kinds the command builds; ``--set`` for another kind is bad input
            (the command would silently not use it). A stack file's entries for other kinds
            are ignored, so that one stack file serves every command.
        fixed: Names the command sets itself (``compare``'s backends), not taken from the file.

    Returns:
        ``names`` (kind -> name, for ``kinds``; defaults filled in) and ``options``
        (kind -> {option: value}, only kinds with options).

    Raises:
        InvalidInputError: Bad ``--set`` syntax, a kind the command does not build, a bad stack file.
    """
    from flatslip.core.runtime.session import DEFAULTS, parse_set_options

    file_names, file_options = load_stack_file(args.stack) if getattr(args, "stack", None) else ({}, {})
    cli_options = parse_set_options(getattr(args, "set_options", []) or [])
    command = getattr(args, "command", None) or "this command"
    for kind in cli_options:
        if kind not in kinds:
            raise InvalidInputError(f"--set {kind}.…: flatslip {command} takes no {kind} options (it runs no "
                                    f"{kind} of its own); it takes options for {', '.join(kinds)}")
    names = {}
    for kind in kinds:
        given = getattr(args, kind, None)
        names[kind] = given or file_names.get(kind) or DEFAULTS[kind]
    names.update(fixed or {})
    options: dict[str, dict] = {}
    for kind in kinds:
        merged = {**file_options.get(kind, {}), **cli_options.get(kind, {})}
        if merged:
            options[kind] = merged
    return names, options


def check_stack(names: dict, options: dict, registry=None, model=None) -> None:
    """Every name registered and every option accepted with the right type, before anything runs.

    Raises:
        InvalidInputError: The message names the component and its accepted options.

    ``model`` (a name, path or RobotModel, :func:`flatslip.core.runtime.session.load_model`) is
    what a component taking ``**options`` is built for once to check them.
    """
    from flatslip.core.registry import accepted_option_names, check_options, get_registry
    from flatslip.core.runtime.session import build_stack, load_model, validate_names

    registry = registry or get_registry()
    validate_names(names, registry)
    for kind, opts in options.items():
        if kind not in names:
            continue
        info = registry.get(kind, names[kind])
        check_options(info, opts)
        if opts and accepted_option_names(info.factory) is None and kind != "backend":
            # A factory taking **options checks them itself: build it once, now, so that a
            # misspelt option is refused before any output folder is made.
            build_stack(names, load_model(model), registry, options=options, kinds=_with_context(kind))


def _with_context(kind: str) -> tuple[str, ...]:
    # A foothold planner is built with the stance planner it is offered.
    return ("stance_planner", "foothold_planner") if kind == "foothold_planner" else (kind,)
