"""``flatslip check NAME [--kind KIND]``: run the conformance kit on an installed component.

Prints one line per check (status, time, check, message) and a summary. The component is
looked up in the registry (``flatslip plugins`` lists what is installed); its closed-loop
smoke runs use every installed backend unless ``--backends`` says otherwise.

Exit status: 0 when every required check passes (declared known deviations may fail as
declared, ``xfail``); 1 when a check fails (or a declared deviation passes, ``xpass``);
2 for bad input (unknown name, ambiguous name without ``--kind``, unknown backend, an option
the component does not accept or a value of the wrong type).

``--set KIND.OPTION=VALUE`` (KIND the checked component's) and ``--stack FILE.toml`` (its
kind's ``options``) check the component as built with those options, closed-loop runs
included.
"""

from __future__ import annotations

import argparse
import json
import sys

from flatslip.core.cli._stack import add_option_arguments, load_stack_file
from flatslip.core.errors import InvalidInputError

_MARK = {"pass": "pass", "fail": "FAIL", "xfail": "xfail", "xpass": "XPASS"}


def add_parser(subparsers) -> None:
    """Register the ``check`` subcommand."""
    p = subparsers.add_parser(
        "check",
        help="run the conformance kit on an installed component (pass/fail table)",
        description="Run flatslip's conformance checks (interface types, physics, inputs not mutated, "
                    "determinism, errors, closed-loop smoke runs) on a registered component.",
    )
    p.add_argument("name", help="component name as listed by `flatslip plugins` (or kind:name)")
    p.add_argument("--kind", default=None, help="layer kind, when the name is registered under several")
    p.add_argument("--backends", default=None,
                   help="comma-separated backends for the closed-loop runs (default: every installed one)")
    p.add_argument("--no-smoke", action="store_true", help="skip the closed-loop smoke runs")
    p.add_argument("--json", action="store_true", help="print the results as a JSON list")
    add_option_arguments(p)
    p.set_defaults(func=cmd_check)


def cmd_check(args: argparse.Namespace) -> int:
    """The ``flatslip check`` command; returns the exit status."""
    from flatslip.core.conformance import check_component, installed_backends, resolve

    subject = resolve(args.name, args.kind)
    options = _options_for(args, subject)
    if options:
        subject = resolve(args.name, args.kind, options=options)
    backends = None
    if args.backends:
        backends = [b.strip() for b in args.backends.split(",") if b.strip()]
        unknown = sorted(set(backends) - set(installed_backends()))
        if unknown:
            import os

            from flatslip.core.errors import did_you_mean
            from flatslip.core.registry import LOAD_ONLY_ENV

            only = os.environ.get(LOAD_ONLY_ENV)
            note = f" ({LOAD_ONLY_ENV}={only} loads only those distributions)" if only else ""
            raise InvalidInputError(f"unknown backend {unknown[0]!r}{did_you_mean(unknown[0], installed_backends())}; "
                                    f"installed backends: {', '.join(installed_backends()) or 'none'}{note}")

    def show(res) -> None:
        if args.json:
            return
        line = f"  {_MARK[res.status]:<5}  {res.seconds:6.2f} s  {res.check}"
        if res.status != "pass":
            line += f"\n           {res.message}"
        print(line, flush=True)

    if not args.json:
        caps = ", ".join(sorted(subject.capabilities)) or "none"
        shown = ", ".join(f"{k}={v!r}" for k, v in subject.options.items())
        print(f"flatslip check: {subject.label} (capabilities: {caps})" + (f"; options {shown}" if shown else ""),
              flush=True)
    results = check_component(subject, backends=backends, smoke=not args.no_smoke, on_result=show)
    failed = [r for r in results if not r.ok]
    if args.json:
        print(json.dumps([r.as_dict() for r in results], indent=2))
    else:
        counts = {s: sum(r.status == s for r in results) for s in ("pass", "xfail", "fail", "xpass")}
        print(f"{subject.label}: {counts['pass']} passed, {counts['xfail']} known deviations, "
              f"{counts['fail']} failed, {counts['xpass']} unexpectedly passed "
              f"({sum(r.seconds for r in results):.1f} s)")
        print("conforms" if not failed else "DOES NOT CONFORM: " + ", ".join(r.check for r in failed),
              file=sys.stdout)
    return 0 if not failed else 1


def _options_for(args: argparse.Namespace, subject) -> dict:
    """The checked component's options: its kind's ``options`` in ``--stack`` (when the file names
    no other component of that kind), then ``--set``. Options for another kind are refused: the
    kit checks one component, with the reference stack around it."""
    from flatslip.core.runtime.session import parse_set_options

    options: dict = {}
    if args.stack:
        names, file_options = load_stack_file(args.stack)
        if names.get(subject.kind, subject.name) == subject.name:
            options.update(file_options.get(subject.kind, {}))
    given = parse_set_options(args.set_options)
    other = sorted(set(given) - {subject.kind})
    if other:
        raise InvalidInputError(f"--set {other[0]}.…: flatslip check {args.name} checks a {subject.kind}; "
                                f"give options of that component as --set {subject.kind}.OPTION=VALUE")
    options.update(given.get(subject.kind, {}))
    return options
