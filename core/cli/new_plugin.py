"""``flatslip new-plugin KIND NAME [DIR]``: write a plugin distribution skeleton.

The skeleton is a complete, installable distribution that passes ``flatslip check NAME`` as
generated::

    DIR/flatslip-NAME/
        pyproject.toml                 # the `flatslip` entry point, the `slow` marker registered
        README.md
        src/flatslip_NAME/__init__.py
        src/flatslip_NAME/plugin.py     # the component and its flatslip_register_components hook
        tests/test_NAME.py             # the conformance kit (parametrize_with_checks)

The component implements the interface of its kind (:mod:`flatslip.core.interfaces`) by
delegating every call to the reference component of that kind (``flatslip run``'s default,
built through the registry: the supported way to wrap one), so it conforms from the start;
replace the delegation with your own method one call at a time and re-run ``flatslip check``.
Every call re-raises bad input naming the plugin, ``clone()`` keeps the options, and options
are passed on to the reference component (``--set KIND.OPTION=VALUE``).

Exit status: 0 written; 2 bad input (unknown kind, a NAME that is no Python identifier, a folder
that already exists).
"""

from __future__ import annotations

import argparse
import keyword
import re
from pathlib import Path

from flatslip.core.errors import InvalidInputError, did_you_mean

#: Kinds with a skeleton (a simulator backend wraps a physics engine: start from
#: flatslip.backends.mujoco_backend instead, docs/writing-a-plugin.md).
SKELETON_KINDS = ("stance_planner", "foothold_planner", "mpc", "wbc", "estimator")

_INTERFACE = {"stance_planner": "StancePlanner", "foothold_planner": "FootholdPlanner", "mpc": "MPC",
              "wbc": "WholeBodyController", "estimator": "StateEstimator"}

# Per kind: the imports of the types, the extra constructor arguments and the methods.
_METHODS = {
    "stance_planner": ("GaitCommand, SagittalState, StancePlan", "", '''
    @property
    def params(self):
        """Physical parameters of the SLIP template (flatslip.core.numerics.slip.SlipParams)."""
        return self.inner.params

    @_named
    def nominal_stance_time(self, command: GaitCommand) -> float:
        """Stance duration of the nominal gait at ``command``, s."""
        return self.inner.nominal_stance_time(command)

    @_named
    def target(self, command: GaitCommand) -> SagittalState:
        """The lift-off state the plans aim at (stance-foot frame, SI units)."""
        return self.inner.target(command)

    @_named
    def nominal_touchdown_angle(self, command: GaitCommand) -> float | None:
        """Leg angle from vertical at the nominal touchdown, rad (None: no preference)."""
        return self.inner.nominal_touchdown_angle(command)

    @_named
    def plan(self, touchdown: SagittalState, command: GaitCommand) -> StancePlan:
        """The stance trajectory from ``touchdown`` (stance-foot frame)."""
        return self.inner.plan(touchdown, command)

    @_named
    def value(self, touchdown: SagittalState, command: GaitCommand) -> float:
        """Cost of the best stance from ``touchdown`` (lower is better)."""
        return self.inner.value(touchdown, command)

    @_named
    def evaluate(self, plan: StancePlan, t: float):
        """Position, velocity (m, m/s) and ground force (N) of ``plan`` at ``t`` s after touchdown."""
        return self.inner.evaluate(plan, t)
'''),
    "foothold_planner": ("CentroidalState, Foothold, GaitCommand, StancePlan", ", stance_planner=None", '''
    @_named
    def foothold(self, state: CentroidalState, command: GaitCommand, foot: int,
                 stance_plan: StancePlan | None = None, time_to_liftoff: float | None = None) -> Foothold:
        """Touchdown of ``foot`` (0 left, 1 right), world frame, on the ground."""
        return self.inner.foothold(state, command, foot, stance_plan=stance_plan, time_to_liftoff=time_to_liftoff)

    def reset(self) -> None:
        """Forget what is kept between calls (a run starts)."""
        self.inner.reset()
'''),
    "mpc": ("MPCProblem, MPCSolution", "", '''
    @_named
    def solve(self, problem: MPCProblem) -> MPCSolution:
        """Ground forces over the horizon (N, world frame) for ``problem``."""
        return self.inner.solve(problem)
'''),
    "wbc": ("RobotState, WBCCommand, WBCOutput", "", '''
    @_named
    def compute(self, state: RobotState, command: WBCCommand) -> WBCOutput:
        """Joint torques (N·m, within the limits), accelerations and contact forces for one tick."""
        return self.inner.compute(state, command)
'''),
    "estimator": ("EstimatedState, Measurement", "", '''
    @_named
    def reset(self, measurement: Measurement) -> None:
        """Start from the first measurement of a run."""
        self.inner.reset(measurement)

    @_named
    def update(self, measurement: Measurement) -> EstimatedState:
        """The state estimate after ``measurement``."""
        return self.inner.update(measurement)
'''),
}

_PLUGIN = '''"""{name}: a flatslip {kind} plugin (written by `flatslip new-plugin {kind} {name}`).

{cls} implements flatslip.core.interfaces.{interface} by delegating every call to the reference
{kind} {reference!r}, built through the registry. Replace the delegation with your own
method, one call at a time, and re-run `flatslip check {name}` and `pytest tests`.
"""

from __future__ import annotations

import functools

from flatslip.core.errors import InvalidInputError
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import {interface}
from flatslip.core.registry import get_registry
from flatslip.core.types import {types}

NAME = "{name}"
#: The component this skeleton delegates to.
REFERENCE = "{reference}"


def _named(method):
    """Bad input re-raised with the plugin's name first, so that the user sees whose input it was."""
    @functools.wraps(method)
    def call(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{{NAME}}: {{exc}}") from None
    return call


class {cls}({interface}):
    """A {kind} for flatslip.

    Args:
        robot: The robot model (flatslip.core.robot.RobotModel; flatslip.models.load_robot()).
        **options: Options, passed on to the reference {kind} (``flatslip run --set {kind}.OPTION=VALUE``).
    """

    capabilities = frozenset({capabilities})

    def __init__(self, robot{extra_args}, **options):
        self.robot = robot
        self.options = dict(options){extra_store}
        self.inner = get_registry().create("{kind}", REFERENCE, robot{context}, **options)

    def clone(self) -> "{cls}":
        """A fresh instance with the same options (the conformance kit checks copies)."""
        return type(self)(self.robot{clone_args}, **self.options)
{methods}

@hookimpl
def flatslip_register_components(register):
    register("{kind}", NAME, {cls}, description="{kind} {name} (skeleton delegating to {reference})")
'''

_PYPROJECT = '''[build-system]
requires = ["setuptools>=64"]
build-backend = "setuptools.build_meta"

[project]
name = "{dist}"
version = "0.1.0"
description = "A flatslip {kind} plugin"
readme = "README.md"
requires-python = ">=3.10"
dependencies = ["flatslip"]

[project.optional-dependencies]
test = ["pytest"]

# One entry point per plugin module; the module implements flatslip_register_components.
[project.entry-points.flatslip]
{name} = "{package}.plugin"

[tool.setuptools.packages.find]
where = ["src"]

[tool.pytest.ini_options]
testpaths = ["tests"]
xfail_strict = true
markers = ["slow: closed-loop smoke runs (deselect with -m 'not slow')"]
'''

_TEST = '''"""The conformance kit on {name} (`flatslip check {name}` runs the same checks)."""

from __future__ import annotations

import pytest

from flatslip.core.conformance import check_component, parametrize_with_checks
from flatslip.models import load_robot
from {package}.plugin import {cls}


@parametrize_with_checks([{cls}], backends=["mujoco"], smoke_marks=[pytest.mark.slow])
def test_conformance(component, check):
    check(component)


def test_an_instance_keeps_its_options():
    results = check_component({cls}(load_robot()), smoke=False)
    assert all(r.ok for r in results), [(r.check, r.message) for r in results if not r.ok]
'''

_README = '''# {dist}

A flatslip {kind} plugin, `{name}`, written by `flatslip new-plugin {kind} {name}`.

    pip install -e .            # registers `{name}` through the `flatslip` entry point
    flatslip plugins --kind {kind}
    flatslip check {name}
    flatslip run --{flag} {name} --duration 2
    pytest tests -m "not slow"  # the conformance kit; drop -m to include the closed-loop run

The component in `src/{package}/plugin.py` delegates to the reference {kind} `{reference}`;
replace one method at a time with your own and re-run `flatslip check {name}`.
'''


def add_parser(subparsers) -> None:
    """Register the ``new-plugin`` subcommand."""
    p = subparsers.add_parser(
        "new-plugin",
        help="write a plugin distribution skeleton (pyproject, module, conformance test)",
        description="Write an installable plugin distribution for one component: pyproject.toml with "
                    "the flatslip entry point, a module implementing the interface (delegating to the "
                    "reference component), and a test using the conformance kit. It passes "
                    "`flatslip check NAME` as generated.",
    )
    p.add_argument("kind", help=f"layer kind: {', '.join(SKELETON_KINDS)}")
    p.add_argument("name", help="component name, a Python identifier (e.g. my_wbc)")
    p.add_argument("dir", nargs="?", default=".", help="parent folder (default: the current one); "
                                                       "the skeleton goes to DIR/flatslip-NAME")
    p.set_defaults(func=cmd_new_plugin)


def write_skeleton(kind: str, name: str, parent: Path | str = ".") -> Path:
    """Write the skeleton of a ``kind`` plugin ``name`` into ``parent/flatslip-<name>``; returns
    that folder.

    Raises:
        InvalidInputError: Unknown kind, a name that is no Python identifier or is already
            registered, or a folder that exists.
    """
    from flatslip.core.registry import get_registry
    from flatslip.core.runtime.session import DEFAULTS

    if kind not in SKELETON_KINDS:
        extra = ("; a backend wraps a physics engine: start from flatslip.backends.mujoco_backend "
                 "(docs/writing-a-plugin.md)" if kind == "backend" else did_you_mean(kind, SKELETON_KINDS))
        raise InvalidInputError(f"no skeleton for kind {kind!r}{extra}; kinds: {', '.join(SKELETON_KINDS)}")
    if not (name.isidentifier() and not keyword.iskeyword(name) and name == name.lower()):
        raise InvalidInputError(f"NAME must be a lower-case Python identifier (letters, digits, _), e.g. "
                                f"my_{kind}, got {name!r}")
    registry = get_registry()
    if name in registry.names(kind):
        raise InvalidInputError(f"a {kind} named {name!r} is already registered (by "
                                f"{registry.get(kind, name).distribution!r}); choose another name")
    reference = DEFAULTS[kind]
    probe = registry.create(kind, reference, _robot(), **_context(kind, registry))
    capabilities = sorted(getattr(probe, "capabilities", frozenset()))
    dist = "flatslip-" + name.replace("_", "-")
    package = "flatslip_" + name
    cls = "".join(part.capitalize() for part in re.split(r"_+", name) if part) or "Plugin"
    root = Path(parent) / dist
    if root.exists():
        raise InvalidInputError(f"{str(root)!r} exists already; give another DIR or remove it")
    types, extra_args, methods = _METHODS[kind]
    foothold = kind == "foothold_planner"
    fields = dict(
        name=name, kind=kind, cls=cls, interface=_INTERFACE[kind], reference=reference, types=types,
        capabilities="{" + ", ".join(repr(c) for c in capabilities) + "}" if capabilities else "",
        extra_args=extra_args, methods=methods,
        extra_store="\n        self.stance_planner = stance_planner" if foothold else "",
        context=(', context={"stance_planner": stance_planner} if stance_planner is not None else None')
        if foothold else "",
        clone_args=", stance_planner=self.stance_planner" if foothold else "",
        dist=dist, package=package, flag=kind.replace("_", "-"),
    )
    try:
        (root / "src" / package).mkdir(parents=True)
        (root / "tests").mkdir()
    except OSError as exc:
        raise InvalidInputError(f"cannot create {str(root)!r}: {exc}") from None
    (root / "pyproject.toml").write_text(_PYPROJECT.format(**fields), encoding="utf-8")
    (root / "README.md").write_text(_README.format(**fields), encoding="utf-8")
    (root / "src" / package / "__init__.py").write_text(
        f'"""{dist}: a flatslip {kind} plugin."""\n\nfrom {package}.plugin import {cls}\n\n'
        f'__all__ = ["{cls}"]\n__version__ = "0.1.0"\n', encoding="utf-8")
    (root / "src" / package / "plugin.py").write_text(_PLUGIN.format(**fields), encoding="utf-8")
    (root / "tests" / f"test_{name}.py").write_text(_TEST.format(**fields), encoding="utf-8")
    return root


def _robot():
    from flatslip.models import load_robot

    return load_robot()


def _context(kind: str, registry) -> dict:
    if kind != "foothold_planner":
        return {}
    from flatslip.core.runtime.session import DEFAULTS

    return {"context": {"stance_planner": registry.create("stance_planner", DEFAULTS["stance_planner"], _robot())}}


def cmd_new_plugin(args: argparse.Namespace) -> int:
    """The ``flatslip new-plugin`` command; returns the exit status."""
    root = write_skeleton(args.kind, args.name, args.dir)
    print(f"wrote {root}/ (pyproject.toml, README.md, src/flatslip_{args.name}/plugin.py, tests/test_{args.name}.py)")
    print(f"next: pip install -e {root} && flatslip check {args.name}")
    return 0
