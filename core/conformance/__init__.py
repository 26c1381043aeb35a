"""The conformance kit: checks that any flatslip component, yours or ours, obeys its interface.

Modelled on scikit-learn's ``check_estimator`` / ``parametrize_with_checks``:

* :func:`generate_checks` yields ``(component, check)`` pairs for one component, with the
  checks of its layer kind (:data:`flatslip.core.interfaces.KINDS`); :data:`CHECKS` lists them.
* :func:`parametrize_with_checks` is the pytest front end (ids ``kind:name-check_name``)::

      from flatslip.core.conformance import parametrize_with_checks

      @parametrize_with_checks(["capture_point"])   # names, classes or instances
      def test_conformance(component, check):
          check(component)

* :func:`check_component` runs the same checks without pytest and returns a list of
  :class:`CheckResult`; ``flatslip check NAME`` prints them as a table.

What a component may declare (class attributes, read by the kit):

* ``capabilities`` (:attr:`flatslip.core.interfaces.Component.capabilities`): a frozenset of
  strings from :data:`CAPABILITIES` selecting extra checks (``"deterministic"`` adds the
  repeatability checks, ``"warm_start"`` the re-solve check of an MPC, ``"hold_base"`` the
  base-weld check of a backend). Checks a capability selects are generated only for the
  components that declare it; nothing is skipped at run time.
* ``known_deviations``: a dict ``{check_name: reason}``. Those checks still run; in pytest
  they are strict xfails (a deviation that stops happening fails, so the declaration cannot
  go stale), in :func:`check_component` their status is ``"xfail"`` (or ``"xpass"``, a
  failure). A check name may carry a backend, ``"check_closed_loop[pybullet]"``, or not
  (all backends). Unknown names in ``known_deviations`` fail :func:`check_declarations`.

Every check builds a fresh component from its factory (so checks are independent), runs it on
small canonical scenarios (:func:`canonical_scenarios`: a flight apex, a touchdown, a
mid-stance and a lateral push of the running gait, derived from the robot model, the SLIP
fixed point of the ``fixed-speed`` command and the ``push-lateral`` impulse) and raises
:class:`ConformanceError` with a sentence naming the component and the property that failed.

Physical limits the checks hold every component to: the friction pyramid with μ = 0.6
(:data:`FRICTION_MU`, the paper's value and the robot's ground friction), unilateral normal
forces, the model's torque limits, the rigid-body dynamics (residual of M q̈ + h = Sᵀτ + J_cᵀF
with pinocchio, independent of the WBC's own model), the MPC's constraints (8c) and (8d) and
its prediction (8b) against the translational physics, and a closed-loop smoke run of
:data:`SMOKE_DURATION` s of the ``fixed-speed`` scenario on each installed backend with the
component swapped into the reference stack (passes when the robot runs without a fall or an
error).
"""

from __future__ import annotations

import copy
import inspect
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from flatslip.core.errors import FlatslipError, InvalidInputError, UnknownComponentError, did_you_mean
from flatslip.core.interfaces import (
    KINDS,
    MPC,
    Backend,
    FootholdPlanner,
    StancePlanner,
    StateEstimator,
    TerrainProvider,
    WholeBodyController,
)
from flatslip.core.robot import GRAVITY, RobotModel
from flatslip.core.types import (
    CentroidalState,
    ContactReading,
    EstimatedState,
    Foothold,
    GaitCommand,
    Measurement,
    MPCProblem,
    MPCSolution,
    RobotState,
    SagittalState,
    StancePlan,
    WBCCommand,
    WBCOutput,
)

#: Friction coefficient of the pyramid every force-producing component must respect.
FRICTION_MU: float = 0.6
#: Simulated time of each closed-loop smoke run, s (≈ 5 stances of the fixed-speed gait).
SMOKE_DURATION: float = 1.5
#: The scenario of the closed-loop smoke runs.
SMOKE_SCENARIO: str = "fixed-speed"

#: Capabilities the kit understands, with what they select.
CAPABILITIES: dict[str, str] = {
    "deterministic": "the same inputs give bit-identical outputs (check_deterministic)",
    "warm_start": "an MPC that reuses its previous solution; re-solving gives the same optimum",
    "hold_base": "a backend that can weld its base to the world (check_backend_hold_base)",
    "contact_forces": "a backend that reports contact forces (check_backend_contact_momentum)",
    "terrain": "a backend that builds a scenario's terrain (its terrain option; tests/test_terrain.py)",
}

_ABC = {
    "stance_planner": StancePlanner,
    "foothold_planner": FootholdPlanner,
    "mpc": MPC,
    "wbc": WholeBodyController,
    "backend": Backend,
    "estimator": StateEstimator,
    "terrain": TerrainProvider,
}


class ConformanceError(FlatslipError, AssertionError):
    """A component violates a property of its interface (raised by the checks)."""


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CheckResult:
    """Outcome of one check on one component.

    Attributes:
        component: ``kind:name``.
        check: Check name, e.g. ``"check_wbc_torque_limits"`` or ``"check_closed_loop[mujoco]"``.
        status: ``"pass"``, ``"fail"``, ``"xfail"`` (a declared known deviation that fails as
            declared) or ``"xpass"`` (declared as a deviation but passes: a failure, remove the
            declaration).
        message: Why it failed (or the declared reason for an xfail), empty on a pass.
        seconds: Wall time of the check, s.
    """

    component: str
    check: str
    status: str
    message: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the result does not fail the component (pass or xfail)."""
        return self.status in ("pass", "xfail")

    def as_dict(self) -> dict[str, Any]:
        return {"component": self.component, "check": self.check, "status": self.status,
                "message": self.message, "seconds": self.seconds}


# ---------------------------------------------------------------------------------------------
# Subjects: what a check runs on
# ---------------------------------------------------------------------------------------------
@dataclass
class Subject:
    """A component the kit can build afresh for every check.

    Attributes:
        kind: Layer kind.
        name: Registered name (or the class name for an unregistered component).
        factory: ``factory(robot, **options)`` building a fresh component.
        registered: True when ``(kind, name)`` in the registry builds this component, so the
            closed-loop smoke run can select it by name.
        capabilities: Declared capabilities.
        known_deviations: ``{check_name: reason}`` declared by the component (plus any given
            to the kit).
        options: The user's options, passed to the factory every time (``flatslip check NAME
            --set KIND.OPTION=VALUE``); the closed-loop runs use them too.
        from_instance: Built from an instance (its ``clone()`` or a deep copy): the closed-loop
            runs use that instance's copies, never the registry's defaults.
    """

    kind: str
    name: str
    factory: Callable[..., Any]
    registered: bool
    capabilities: frozenset = frozenset()
    known_deviations: dict = field(default_factory=dict)
    registry: Any = None
    options: dict = field(default_factory=dict)
    from_instance: bool = False

    @property
    def label(self) -> str:
        return f"{self.kind}:{self.name}"

    def create(self, **context):
        """A fresh component: ``factory(robot, **context, **self.options)``.

        ``context`` is what the stack offers (the stance planner, to a foothold planner); entries
        the factory does not accept are left out. The user's :attr:`options` are always passed:
        a factory that does not accept one fails, never silently ignores it.
        """
        offered = {k: v for k, v in context.items() if k not in self.options}
        component = self.factory(_robot(), **_accepted_options(self.factory, offered), **self.options)
        try:
            if not getattr(component, "name", ""):
                component.name = self.name
        except AttributeError:
            pass
        return component


def _registry(registry=None):
    from flatslip.core.registry import get_registry

    return registry if registry is not None else get_registry()


def _accepted_options(factory: Callable[..., Any], options: dict) -> dict:
    """The entries of ``options`` that ``factory(robot, **options)`` accepts (all of them when it
    takes ``**kwargs``)."""
    from flatslip.core.registry import accepted_option_names

    accepted = accepted_option_names(factory)
    return dict(options) if accepted is None else {k: v for k, v in options.items() if k in accepted}


def _kind_of(obj) -> str | None:
    for kind, abc in _ABC.items():
        if (inspect.isclass(obj) and issubclass(obj, abc)) or isinstance(obj, abc):
            return kind
    k = getattr(obj, "kind", None)
    return k if k in KINDS else None


def resolve(component, kind: str | None = None, registry=None, options: dict | None = None) -> Subject:
    """The :class:`Subject` for a component given as a registered name (``"name"`` or
    ``"kind:name"``), a :class:`~flatslip.core.registry.ComponentInfo`, a class (called as
    ``cls(robot)``), a :class:`Subject`, or an instance.

    An instance is rebuilt for every check with its ``clone()`` method if it has one, else as a
    deep copy. Either keeps the instance's own settings; an instance that offers neither is
    refused (never rebuilt with default options, which would check another component).

    ``options`` (``{option: value}``) are given to the factory of a name or a class on every
    build; they are checked against the factory's accepted options and their defaults' types.

    Raises:
        InvalidInputError: Unknown name (the message lists the available ones), ambiguous name
            without ``kind``, an object that is not a flatslip component, an instance that
            can be neither cloned nor deep-copied, options for an instance, an unknown option
            or a value of the wrong type.
    """
    from flatslip.core.registry import ComponentInfo

    options = dict(options or {})
    if isinstance(component, Subject):
        if options:
            raise InvalidInputError("options cannot be added to a Subject; give them to resolve() with the "
                                    "name or class")
        return component
    reg = _registry(registry)
    if isinstance(component, str):
        name = component
        if ":" in name and kind is None:
            kind, name = name.split(":", 1)
        if kind is not None and kind not in KINDS:
            raise InvalidInputError(f"unknown layer kind {kind!r}{did_you_mean(kind, KINDS)}; "
                                    f"valid kinds: {', '.join(KINDS)}")
        kinds = [kind] if kind else [k for k in KINDS if name in reg.names(k)]
        if not kinds or (kind and name not in reg.names(kind)):
            comps = reg.components(kind) if kind else reg.components()
            available = ", ".join(f"{c.kind}:{c.name}" for c in reg.components()) or "none"
            raise InvalidInputError(f"no component named {name!r}{f' of kind {kind}' if kind else ''}"
                                    f"{did_you_mean(name, [c.name for c in comps])}; "
                                    f"registered components: {available}{_filter_note()}")
        if len(kinds) > 1:
            raise InvalidInputError(f"{name!r} names components of several kinds ({', '.join(kinds)}); "
                                    f"choose one with --kind (or 'kind:{name}')")
        component = reg.get(kinds[0], name)
    if isinstance(component, ComponentInfo):
        from flatslip.core.registry import check_options

        info = component
        check_options(info, options)
        subject = Subject(info.kind, info.name, info.factory, True, registry=reg, options=options)
        if options:
            _probe_options(subject)
        return _with_declarations(subject, info.factory)
    if inspect.isclass(component):
        k = kind or _kind_of(component)
        if k is None:
            raise InvalidInputError(f"{component.__name__} is not a flatslip component: subclass one of "
                                    f"{', '.join(c.__name__ for c in _ABC.values())}")
        name = _registered_name(reg, k, lambda f: f is component) or getattr(component, "name", "") or component.__name__
        from flatslip.core.registry import check_options

        check_options(ComponentInfo(k, name, component, None, None), options)
        subject = Subject(k, name, component, _is_registered(reg, k, name, component) and not options,
                          registry=reg, options=options)
        if options:
            _probe_options(subject)
        return _with_declarations(subject, component)
    k = kind or _kind_of(component)
    if k is None:
        raise InvalidInputError(f"{component!r} is not a flatslip component (expected a name, a class or an "
                                f"instance of one of {', '.join(c.__name__ for c in _ABC.values())})")
    if options:
        raise InvalidInputError(f"options {sorted(options)} cannot be given to an instance (it was built with "
                                f"its own); check the registered name or the class with these options instead")
    cls = type(component)
    name = getattr(component, "name", "") or _registered_name(reg, k, lambda f: f is cls) or cls.__name__
    if hasattr(component, "clone"):
        def factory(robot, **context):
            return component.clone()
    else:
        problem = _deep_copy_problem(component)
        if problem is not None:
            raise InvalidInputError(
                f"{k} {name!r} ({cls.__module__}.{cls.__qualname__}) cannot be checked as an instance: it "
                f"has no clone() method and cannot be deep-copied ({problem}), and rebuilding it with "
                f"default options would check another component. Give the class a clone() that returns "
                f"an equivalent fresh instance (same options), or check it by its registered name or "
                f"class with options (check_component(name, options={{...}}), "
                f"flatslip check NAME --set KIND.OPTION=VALUE)")

        # Keeps the instance's own configuration (a planner built with non-default options is
        # checked as built, not as the defaults of its class).
        def factory(robot, **context):
            return copy.deepcopy(component)
    subject = Subject(k, name, factory, _is_registered(reg, k, name, cls), registry=reg, from_instance=True)
    subject.capabilities = frozenset(getattr(component, "capabilities", frozenset()))
    subject.known_deviations = dict(getattr(component, "known_deviations", {}) or {})
    return subject


def _probe_options(subject: Subject) -> None:
    """Build the subject once so that an option its factory refuses (a factory taking
    ``**options`` checks them itself) is bad input before any check runs, not a failure of each."""
    try:
        probe = subject.create()
    except FlatslipError:
        raise
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{subject.label} cannot be built with options {subject.options}: "
                                f"{type(exc).__name__}: {exc}") from None
    if isinstance(probe, Backend):
        probe.close()


def _filter_note() -> str:
    """Say so when FLATSLIP_LOAD_PLUGINS hides distributions (a missing name may be one of them)."""
    import os

    from flatslip.core.registry import LOAD_ONLY_ENV

    only = os.environ.get(LOAD_ONLY_ENV)
    return f" ({LOAD_ONLY_ENV}={only} loads only those distributions)" if only else ""


def _deep_copy_problem(component) -> str | None:
    """Why ``component`` cannot be deep-copied (``"TypeError: cannot pickle 'module' object"``),
    or None when it can."""
    try:
        copy.deepcopy(component)
    except Exception as exc:  # noqa: BLE001 - objects holding C++ handles (placo, simulators) may refuse
        return f"{type(exc).__name__}: {exc}"
    return None


def _registered_name(reg, kind, match) -> str | None:
    for info in reg.components(kind):
        if match(info.factory):
            return info.name
    return None


def _is_registered(reg, kind, name, cls) -> bool:
    try:
        info = reg.get(kind, name)
    except (UnknownComponentError, InvalidInputError):
        return False
    return info.factory is cls or (inspect.isclass(info.factory) and issubclass(cls, info.factory)) or \
        getattr(info.factory, "__wrapped__", None) is cls or _builds(info.factory, cls)


def _builds(factory, cls) -> bool:
    hints = getattr(factory, "__annotations__", {}).get("return")
    return hints is cls or (isinstance(hints, str) and hints == cls.__name__)


def _with_declarations(subject: Subject, factory) -> Subject:
    """Capabilities and known deviations from the class, or from one probe instance."""
    if inspect.isclass(factory):
        subject.capabilities = frozenset(getattr(factory, "capabilities", frozenset()))
        subject.known_deviations = dict(getattr(factory, "known_deviations", {}) or {})
        return subject
    probe = subject.create()
    try:
        subject.capabilities = frozenset(getattr(probe, "capabilities", frozenset()))
        subject.known_deviations = dict(getattr(probe, "known_deviations", {}) or {})
    finally:
        if isinstance(probe, Backend):
            probe.close()
    return subject


# ---------------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Check:
    """One named check; ``check(component)`` runs it (raises :class:`ConformanceError`).

    Attributes:
        name: Readable name, with the backend for closed-loop runs (``check_closed_loop[mujoco]``).
        func: ``func(ctx)`` with a :class:`CheckContext`.
        requires: Capabilities the component must declare for this check to be generated.
        backend: The backend of a closed-loop smoke run.
        slow: True for closed-loop runs (pytest marks them with the ``smoke_marks`` given).
    """

    name: str
    func: Callable[[CheckContext], None]
    requires: frozenset = frozenset()
    backend: str | None = None
    slow: bool = False

    @property
    def base_name(self) -> str:
        return self.name.split("[", 1)[0]

    def __call__(self, component, kind: str | None = None) -> None:
        subject = resolve(component, kind)
        self.func(CheckContext(subject, self))

    def __repr__(self) -> str:
        return self.name


class CheckContext:
    """What a check function gets: the subject, fresh components and the canonical scenarios."""

    def __init__(self, subject: Subject, check: Check):
        self.subject = subject
        self.check = check
        self.robot = _robot()
        self.sc = canonical_scenarios()
        self._opened: list = []

    @property
    def who(self) -> str:
        return f"{self.subject.kind} {self.subject.name!r}"

    def fail(self, message: str) -> None:
        raise ConformanceError(f"{self.who}: {message}")

    def expect(self, condition: bool, message: str) -> None:
        if not condition:
            self.fail(message)

    def new(self):
        """A fresh component (foothold planners get the reference stance planner, as in
        ``flatslip run``)."""
        options = {}
        if self.subject.kind == "foothold_planner":
            options["stance_planner"] = _reference_stance_planner()
        return self.subject.create(**options)

    def call(self, what: str, fn, *args, **kwargs):
        """Call the component; anything but a flatslip error becomes a check failure naming it."""
        try:
            return fn(*args, **kwargs)
        except FlatslipError:
            raise
        except Exception as exc:  # noqa: BLE001 - turned into a readable failure
            self.fail(f"{what} raised {type(exc).__name__}: {exc}")


_REGISTRY_CHECKS: dict[str, list[Check]] = {k: [] for k in KINDS}
_COMMON_CHECKS: list[Check] = []


def _check(*kinds: str, requires: Iterable[str] = ()):
    def deco(func):
        chk = Check(func.__name__, func, frozenset(requires))
        for kind in kinds:
            _REGISTRY_CHECKS[kind].append(chk)
        if not kinds:
            _COMMON_CHECKS.append(chk)
        return func
    return deco


def _closed_loop_check(backend: str) -> Check:
    return Check(f"check_closed_loop[{backend}]", check_closed_loop, backend=backend, slow=True)


def checks_for(kind: str) -> list[Check]:
    """The checks of one layer kind, in run order (common checks first, no closed loop)."""
    if kind not in KINDS:
        raise InvalidInputError(f"unknown layer kind {kind!r}; valid kinds: {', '.join(KINDS)}")
    return list(_COMMON_CHECKS) + list(_REGISTRY_CHECKS[kind])


def installed_backends(registry=None) -> list[str]:
    """Names of the registered simulator backends."""
    return _registry(registry).names("backend")


def generate_checks(component, kind: str | None = None, backends: Iterable[str] | None = None,
                    smoke: bool = True, select: Iterable[str] | None = None,
                    registry=None, options: dict | None = None) -> Iterator[tuple[Any, Check]]:
    """Yield ``(component, check)`` pairs: the checks of the component's kind that its
    capabilities select, then one closed-loop smoke check per backend.

    Args:
        component: A name, class, instance or :class:`Subject` (see :func:`resolve`).
        kind: Layer kind, needed only when a name is registered under several kinds.
        backends: Backends of the closed-loop runs (default: every installed one). A backend's
            own closed-loop run uses itself.
        smoke: Include the closed-loop runs.
        select: Only checks whose name (or base name) is listed.
        options: Options of the component (a name or a class), see :func:`resolve`.
    """
    subject = resolve(component, kind, registry, options)
    chosen = set(select) if select is not None else None
    checks = [c for c in checks_for(subject.kind) if c.requires <= subject.capabilities]
    if smoke:
        if subject.kind == "backend":
            names = [subject.name]
        else:
            names = list(backends) if backends is not None else installed_backends(registry)
        checks += [_closed_loop_check(b) for b in names]
    for chk in checks:
        if chosen is None or chk.name in chosen or chk.base_name in chosen:
            yield subject, chk


def _deviation(subject: Subject, chk: Check, extra: dict | None) -> str | None:
    table = {**subject.known_deviations, **(extra or {})}
    return table.get(chk.name) or table.get(chk.base_name)


def _deviations_for(subject: Subject, known_deviations: dict | None) -> dict:
    """``{check: reason}`` for one subject from a flat dict or one keyed by ``kind:name``."""
    table = known_deviations or {}
    if any(isinstance(v, dict) for v in table.values()):
        return dict(table.get(subject.label, {}))
    return dict(table)


def run_check(subject: Subject, chk: Check, known_deviations: dict | None = None) -> CheckResult:
    """Run one check and classify it (pass, fail, xfail, xpass)."""
    reason = _deviation(subject, chk, _deviations_for(subject, known_deviations))
    t0 = time.perf_counter()
    try:
        chk.func(CheckContext(subject, chk))
        error = None
    except Exception as exc:  # noqa: BLE001 - every failure is reported, none stops the run
        error = str(exc) if isinstance(exc, ConformanceError) else (
            f"{subject.label}: {chk.name} raised {type(exc).__name__}: {exc}")
    seconds = time.perf_counter() - t0
    if reason is not None:
        if error is None:
            return CheckResult(subject.label, chk.name, "xpass",
                               f"declared as a known deviation ({reason}) but passes: remove the declaration",
                               seconds)
        return CheckResult(subject.label, chk.name, "xfail", f"known deviation: {reason} [{error}]", seconds)
    return CheckResult(subject.label, chk.name, "fail" if error else "pass", error or "", seconds)


def check_component(component, kind: str | None = None, *, backends: Iterable[str] | None = None,
                    smoke: bool = True, select: Iterable[str] | None = None,
                    known_deviations: dict | None = None, registry=None,
                    on_result: Callable[[CheckResult], None] | None = None,
                    options: dict | None = None) -> list[CheckResult]:
    """Run every check of a component without pytest.

    Args:
        component: A registered name, class, instance or :class:`Subject`.
        kind: Layer kind when the name is ambiguous.
        backends: Backends of the closed-loop smoke runs (default: all installed).
        smoke: Include the closed-loop smoke runs.
        select: Only these check names.
        known_deviations: Extra ``{check_name: reason}``, merged with the component's own.
        on_result: Called with each result as soon as it is known (for progress output).
        options: ``{option: value}`` for a registered name or a class, given to its factory on
            every build (closed-loop runs included). An instance keeps its own options (its
            ``clone()`` or a deep copy; one that has neither is refused, :func:`resolve`).

    Returns:
        One :class:`CheckResult` per check; the component conforms when every ``ok`` is True.
    """
    results = []
    for subject, chk in generate_checks(component, kind, backends, smoke, select, registry, options):
        res = run_check(subject, chk, known_deviations)
        results.append(res)
        if on_result is not None:
            on_result(res)
    return results


def parametrize_with_checks(components: Iterable[Any], *, backends: Iterable[str] | None = None,
                            smoke: bool = True, select: Iterable[str] | None = None,
                            known_deviations: dict | None = None, smoke_marks: Iterable[Any] = (),
                            registry=None):
    """pytest decorator parametrizing a test ``test(component, check)`` over every check of
    every component, with ids ``kind:name-check_name``.

    Known deviations (the components' own and ``known_deviations``, a dict ``{check: reason}``
    or ``{"kind:name": {check: reason}}``) become ``xfail(strict=True)``. ``smoke_marks`` are
    added to the closed-loop runs (flatslip's own suite passes ``pytest.mark.slow``).
    """
    import pytest

    backends = list(backends) if backends is not None else None
    params = []
    for component in components:
        for subject, chk in generate_checks(component, None, backends, smoke, select, registry):
            extra = _deviations_for(subject, known_deviations)
            marks = list(smoke_marks) if chk.slow else []
            reason = _deviation(subject, chk, extra)
            if reason is not None:
                marks.append(pytest.mark.xfail(strict=True, raises=ConformanceError, reason=reason))
            params.append(pytest.param(subject, chk, id=f"{subject.label}-{chk.name}", marks=marks))
    return pytest.mark.parametrize("component, check", params)


# ---------------------------------------------------------------------------------------------
# Canonical scenarios
# ---------------------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def _robot() -> RobotModel:
    from flatslip.models import load_robot

    return load_robot()


def _reference(kind: str, **context):
    """The component of ``kind`` that ``flatslip run`` uses by default
    (:data:`flatslip.core.api.DEFAULTS`: ``flat_slip``, ``flat_slip_value``), for the robot, from
    the process-wide registry; ``context`` as the stack offers it (the stance planner, to a
    foothold planner).

    Raises:
        InvalidInputError: It is not registered (flatslip's own plugins are not loaded).
    """
    from flatslip.core.api import DEFAULTS

    reg = _registry()
    name = DEFAULTS[kind]
    if name not in reg.names(kind):
        raise InvalidInputError(f"the conformance kit needs flatslip's reference {kind} {name!r}, which is not "
                                f"registered; load the flatslip distribution's plugins (see "
                                f"FLATSLIP_DISABLE_PLUGIN_AUTOLOAD and FLATSLIP_LOAD_PLUGINS)")
    return reg.create(kind, name, _robot(), context=context)


@lru_cache(maxsize=1)
def _reference_stance_planner():
    return _reference("stance_planner")


@dataclass(frozen=True)
class CanonicalScenarios:
    """Small states of the running gait that the checks use (all in flatslip conventions).

    Attributes:
        command: The ``fixed-speed`` scenario's command (0.6 m/s, apex 0.41 m).
        fixed_point: The passive SLIP fixed point of that command
            (:func:`flatslip.core.numerics.slip.passive_fixed_point`).
        touchdown: Its touchdown, relative to the foot.
        midstance: The passive stance from that touchdown at half the stance time.
        flight: Centroidal state at the flight apex (feet in the air under the hips).
        landing: Centroidal state at touchdown of the left foot (foot at the world origin).
        stance: Centroidal state at mid-stance on the left foot.
        push: ``flight`` right after the ``push-lateral`` impulse (+y).
        push_impulse: That impulse, N·s, (3,).
        robot_flight: Full robot at the apex, nominal posture, CoM at the apex height.
        robot_standing: Full robot standing at the nominal posture, both feet on the ground.
        robot_stance: Full robot in left stance (right leg tucked), base moving at the
            mid-stance CoM velocity, left leg's joint velocities keeping the foot's contact
            point still.
    """

    command: GaitCommand
    fixed_point: Any
    touchdown: SagittalState
    midstance: SagittalState
    flight: CentroidalState
    landing: CentroidalState
    stance: CentroidalState
    push: CentroidalState
    push_impulse: np.ndarray
    robot_flight: RobotState
    robot_standing: RobotState
    robot_stance: RobotState


class _Pin:
    """pinocchio terms the checks compare against (independent of any plugin's model)."""

    def __init__(self, robot: RobotModel):
        import pinocchio as pin

        self.pin = pin
        self.robot = robot
        self.model = pin.buildModelFromUrdf(str(robot.urdf_path), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        self.nv = self.model.nv
        self.v_idx = np.array([self.model.joints[self.model.getJointId(j)].idx_v for j in robot.joint_names])
        self.q_idx = np.array([self.model.joints[self.model.getJointId(j)].idx_q for j in robot.joint_names])
        self.feet = [self.model.getFrameId(f) for f in robot.foot_links]
        self.d = np.array([0.0, 0.0, -robot.foot_radius])

    def qv(self, state: RobotState) -> tuple[np.ndarray, np.ndarray]:
        from flatslip.core.conventions import quat_to_matrix, quat_wxyz_to_xyzw

        R = quat_to_matrix(state.base_quat)
        q = np.zeros(self.model.nq)
        v = np.zeros(self.nv)
        q[0:3] = state.base_pos
        q[3:7] = quat_wxyz_to_xyzw(state.base_quat)
        q[self.q_idx] = state.q
        v[0:3] = R.T @ state.base_lin_vel
        v[3:6] = R.T @ state.base_ang_vel
        v[self.v_idx] = state.qd
        return q, v

    def acc(self, state: RobotState, out: WBCOutput) -> np.ndarray:
        """pinocchio's generalized acceleration from a WBCOutput's world-frame accelerations."""
        from flatslip.core.conventions import quat_to_matrix

        R = quat_to_matrix(state.base_quat)
        v_l = R.T @ state.base_lin_vel
        w_l = R.T @ state.base_ang_vel
        a = np.zeros(self.nv)
        a[0:3] = R.T @ np.asarray(out.base_lin_acc, float) - np.cross(w_l, v_l)
        a[3:6] = R.T @ np.asarray(out.base_ang_acc, float)
        a[self.v_idx] = out.qdd
        return a

    def terms(self, state: RobotState, a: np.ndarray | None = None) -> dict:
        pin = self.pin
        m, d = self.model, self.data
        q, v = self.qv(state)
        a = np.zeros(self.nv) if a is None else a
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T  # crba may fill only the upper triangle
        nle = pin.nonLinearEffects(m, d, q, v).copy()
        pin.forwardKinematics(m, d, q, v, a)
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        com = pin.centerOfMass(m, d, q, v, a).copy()
        vcom, acom = d.vcom[0].copy(), d.acom[0].copy()
        lwa = pin.LOCAL_WORLD_ALIGNED
        centre, J_point, centre_acc = [], [], []
        for fid in self.feet:
            J6 = pin.getFrameJacobian(m, d, fid, lwa)
            centre.append(d.oMf[fid].translation.copy())
            J_point.append(J6[:3] - _skew(self.d) @ J6[3:])  # the material point at the sphere's bottom
            centre_acc.append(pin.getFrameClassicalAcceleration(m, d, fid, lwa).linear.copy())
        return {"M": M, "nle": nle, "com": com, "vcom": vcom, "acom": acom, "centre": np.array(centre),
                "contact_point": np.array(centre) + self.d, "J_point": np.array(J_point),
                "centre_acc": np.array(centre_acc)}


def _skew(w) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@lru_cache(maxsize=1)
def _pin() -> _Pin:
    return _Pin(_robot())


@lru_cache(maxsize=1)
def canonical_scenarios() -> CanonicalScenarios:
    """The kit's scenarios for the installed robot model (computed once)."""
    from flatslip.core.numerics.slip import SlipParams, passive_fixed_point, simulate_passive_stance
    from flatslip.core.runtime.scenarios import load_scenario

    robot = _robot()
    pin = _pin()
    command = load_scenario(SMOKE_SCENARIO).command(0.0)
    params = SlipParams.from_robot(robot)
    fp = passive_fixed_point(command.speed, command.apex_height, params)
    td = fp.touchdown
    passive = simulate_passive_stance(td, params)
    mid_state, _ = passive.sample([0.5 * fp.stance_time])
    x, z, xd, zd = (float(v) for v in mid_state[0])
    midstance = SagittalState(x, z, xd, zd)

    nominal = RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height], q=robot.nominal_q)
    t0 = pin.terms(nominal)
    com_offset = t0["com"] - nominal.base_pos
    robot_standing = replace(nominal, base_pos=nominal.base_pos - np.array([0, 0, t0["contact_point"][:, 2].min()]))
    robot_flight = RobotState.make(base_pos=np.array([0.0, 0.0, command.apex_height]) - com_offset,
                                   base_lin_vel=[command.speed, 0.0, 0.0], q=robot.nominal_q)
    tf = pin.terms(robot_flight)
    # Left stance: right leg tucked (hip flexed forward, knee bent) so its foot clears the ground.
    q_st = np.array(robot.nominal_q, float)
    right = [robot.joint_names.index(j) for j in ("right_hip_flexion", "right_knee")]
    q_st[right[0]] -= 0.3
    q_st[right[1]] += 0.5
    st = RobotState.make(base_pos=[0.0, 0.0, robot.nominal_base_height], q=q_st)
    ts = pin.terms(st)
    st = replace(st, base_pos=st.base_pos - np.array([0.0, 0.0, ts["contact_point"][0, 2]]))
    v_base = np.array([xd, 0.0, zd])
    left = [robot.joint_names.index(j) for j in ("left_hip_abad", "left_hip_flexion", "left_knee")]
    probe = replace(st, base_lin_vel=v_base)
    ts = pin.terms(probe)
    Jp = ts["J_point"][0]
    _, v = pin.qv(probe)
    cols = pin.v_idx[left]
    v_rest = v.copy()
    v_rest[cols] = 0.0
    qd = np.zeros(6)
    qd[left] = np.linalg.solve(Jp[:, cols], -(Jp @ v_rest))
    robot_stance = replace(probe, qd=qd)

    def centroidal(com, vel, feet, contact, t=0.0):
        return CentroidalState(t=t, com_pos=np.asarray(com, float), com_vel=np.asarray(vel, float),
                               euler=np.zeros(3), omega=np.zeros(3), foot_pos=np.asarray(feet, float),
                               contact=np.asarray(contact, bool))

    feet_air = tf["contact_point"]
    flight = centroidal(tf["com"], [command.speed, 0.0, 0.0], feet_air, [False, False])
    # Touchdown of the left foot at the origin; the right foot trails in the air.
    landing_feet = np.array([[0.0, 0.0, 0.0], [td.x - 0.05, -0.16, 0.05]])
    landing = centroidal([td.x, 0.0, td.z], [td.xd, 0.0, td.zd], landing_feet, [True, False])
    stance = centroidal([x, 0.0, z], [xd, 0.0, zd], [[0.0, 0.0, 0.0], [x, -0.16, 0.08]], [True, False],
                        t=0.5 * fp.stance_time)
    impulse = np.asarray(load_scenario("push-lateral").pushes[0].impulse, float)
    push = replace(flight, com_vel=flight.com_vel + impulse / robot.total_mass)
    return CanonicalScenarios(command, fp, td, midstance, flight, landing, stance, push, impulse,
                              robot_flight, robot_standing, robot_stance)


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def _snapshot(obj):
    """Deep copy of an input, to compare after the call."""
    return copy.deepcopy(obj)


def _same(a, b) -> bool:
    """Deep equality of dataclasses / arrays / scalars (NaN equals NaN)."""
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(_same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _array(ctx: CheckContext, owner: str, field_name: str, value, shape, dtype_kind="f") -> np.ndarray:
    arr = np.asarray(value)
    ctx.expect(isinstance(value, np.ndarray), f"{owner}.{field_name} must be a numpy array, got {type(value).__name__}")
    ctx.expect(arr.shape == tuple(shape), f"{owner}.{field_name} must have shape {tuple(shape)}, got {arr.shape}")
    if dtype_kind == "b":
        ctx.expect(arr.dtype == bool, f"{owner}.{field_name} must be a bool array, got dtype {arr.dtype}")
    else:
        ctx.expect(arr.dtype.kind in "fi", f"{owner}.{field_name} must hold floats, got dtype {arr.dtype}")
    return arr


def _finite(ctx: CheckContext, owner: str, obj, allow_nan: Iterable[str] = ()) -> None:
    for name in obj.__dataclass_fields__:
        value = getattr(obj, name)
        if hasattr(value, "__dataclass_fields__"):
            _finite(ctx, f"{owner}.{name}", value)
            continue
        if isinstance(value, (str, bool)) or value is None:
            continue
        arr = np.asarray(value)
        if arr.dtype.kind not in "fi" or name in allow_nan:
            continue
        ctx.expect(bool(np.all(np.isfinite(arr))), f"{owner}.{name} is not finite: {value}")


def _expect_error(ctx: CheckContext, what: str, fn) -> None:
    """``fn()`` must raise a FlatslipError whose message names the component."""
    try:
        fn()
    except FlatslipError as exc:
        last = getattr(ctx, "_last", None)
        names = {ctx.subject.name, type(last).__name__ if last is not None else "", getattr(last, "name", "") or ""}
        names.discard("")
        ctx.expect(any(n in str(exc) for n in names),
                   f"{what} raised {type(exc).__name__} whose message does not name the component "
                   f"(expected one of {sorted(names)} in {str(exc)!r})")
        return
    except Exception as exc:  # noqa: BLE001 - that is what the check is about
        ctx.fail(f"{what} raised {type(exc).__name__} ({exc}); expected a flatslip error "
                 f"(flatslip.core.errors.FlatslipError, e.g. InvalidInputError) naming the component")
    ctx.fail(f"{what} did not raise; expected a flatslip error naming the component")


def _new(ctx: CheckContext):
    comp = ctx.new()
    ctx._last = comp
    if isinstance(comp, Backend):
        ctx._opened.append(comp)
    return comp


class _closing:
    def __init__(self, ctx):
        self.ctx = ctx

    def __enter__(self):
        return _new(self.ctx)

    def __exit__(self, *exc):
        for b in self.ctx._opened:
            try:
                b.close()
            except Exception:  # noqa: BLE001 - closing must not hide the check's own result
                pass
        self.ctx._opened.clear()


def _friction_ok(f: np.ndarray, mu: float, tol: float) -> bool:
    return bool(f[2] >= -tol and abs(f[0]) <= mu * f[2] + tol and abs(f[1]) <= mu * f[2] + tol)


# ---------------------------------------------------------------------------------------------
# common checks
# ---------------------------------------------------------------------------------------------
@_check()
def check_declarations(ctx: CheckContext) -> None:
    """The component is an instance of its kind's interface, with valid declarations."""
    comp = _new(ctx)
    try:
        abc = _ABC[ctx.subject.kind]
        ctx.expect(isinstance(comp, abc), f"is a {type(comp).__name__}, not a {abc.__module__}.{abc.__name__}")
        ctx.expect(comp.kind == ctx.subject.kind, f"kind attribute is {comp.kind!r}, expected {ctx.subject.kind!r}")
        caps = getattr(comp, "capabilities", None)
        ctx.expect(isinstance(caps, frozenset) and all(isinstance(c, str) for c in caps),
                   f"capabilities must be a frozenset of strings, got {caps!r}")
        unknown = sorted(set(caps) - set(CAPABILITIES))
        ctx.expect(not unknown, f"declares unknown capabilities {unknown}; known: {sorted(CAPABILITIES)}")
        dev = getattr(comp, "known_deviations", {}) or {}
        ctx.expect(isinstance(dev, dict) and all(isinstance(k, str) and isinstance(v, str) and v for k, v in dev.items()),
                   f"known_deviations must be a dict {{check_name: reason}} with non-empty reasons, got {dev!r}")
        valid = {c.name for c in checks_for(ctx.subject.kind)} | {"check_closed_loop"}
        bad = sorted(k for k in dev if k.split("[", 1)[0] not in valid)
        ctx.expect(not bad, f"known_deviations names checks that do not exist: {bad}; checks of a "
                            f"{ctx.subject.kind}: {sorted(valid)}")
    finally:
        if isinstance(comp, Backend):
            comp.close()


def check_closed_loop(ctx: CheckContext) -> None:
    """The component, swapped into the reference stack, runs the robot for SMOKE_DURATION s."""
    from flatslip.core.api import run_scenario
    from flatslip.core.runtime.scenarios import load_scenario

    backend = ctx.check.backend
    subject = ctx.subject
    scenario = load_scenario(SMOKE_SCENARIO).with_overrides(duration=SMOKE_DURATION)
    names = {"backend": backend} if subject.kind == "backend" else {subject.kind: subject.name, "backend": backend}
    # The registry's own entry only when it builds exactly this subject (a name, or a class with
    # no options); an instance's copies and the user's options go through a private registry.
    by_name = subject.registered and not subject.from_instance
    registry = subject.registry if by_name else _registry_with(subject)
    options = {subject.kind: dict(subject.options)} if by_name and subject.options else None
    status, metrics, _ = run_scenario(scenario, names, None, None, plots=False, registry=registry, options=options)
    if metrics.get("error"):
        ctx.fail(f"closed loop on {backend} failed: {metrics['error']}")
    if metrics.get("fell"):
        ctx.fail(f"the robot fell on {backend} at {metrics.get('fall_time_s')} s "
                 f"({metrics.get('fall_reason')}) in the {SMOKE_DURATION} s {SMOKE_SCENARIO} run")
    ctx.expect(status == 0, f"closed loop on {backend} ended with status {status}")
    ctx.expect((metrics.get("n_stances") or 0) >= 2,
               f"the robot took {metrics.get('n_stances')} stances in {SMOKE_DURATION} s on {backend}; "
               f"a running gait takes about {SMOKE_DURATION / 0.3:.0f}")


def _registry_with(subject: Subject):
    """A copy of the registry with ``subject`` registered under its name (nothing global changes)."""
    from flatslip.core.registry import Registry

    base = subject.registry if subject.registry is not None else _registry()
    reg = Registry(autoload=False)
    for info in base.components():
        if (info.kind, info.name) != (subject.kind, subject.name):
            reg.add(info.kind, info.name, info.factory, info.distribution, info.version, info.description)
    def build(robot, **context):
        return subject.create(**context)

    reg.add(subject.kind, subject.name, build, None, None, "under conformance test")
    return reg


# ---------------------------------------------------------------------------------------------
# stance planner
# ---------------------------------------------------------------------------------------------
def _plans(ctx: CheckContext, planner) -> list[tuple[str, SagittalState, StancePlan]]:
    sc = ctx.sc
    pushed = replace(sc.touchdown, xd=sc.touchdown.xd + 0.15)
    out = []
    for label, td in (("the nominal touchdown", sc.touchdown), ("a touchdown 0.15 m/s faster", pushed)):
        plan = ctx.call(f"plan({label})", planner.plan, td, sc.command)
        ctx.expect(isinstance(plan, StancePlan), f"plan() must return a StancePlan, got {type(plan).__name__}")
        out.append((label, td, plan))
    return out


@_check("stance_planner")
def check_plan_types_and_shapes(ctx: CheckContext) -> None:
    """plan() returns a StancePlan whose arrays have the documented shapes and a sane time grid."""
    planner = _new(ctx)
    for label, _, plan in _plans(ctx, planner):
        k = np.shape(plan.t)[0] if np.ndim(plan.t) == 1 else -1
        ctx.expect(k >= 2, f"plan at {label}: t must have shape (K,) with K >= 2, got {np.shape(plan.t)}")
        for name in ("t", "x", "z", "xd", "zd", "xdd", "zdd", "u1", "u2"):
            _array(ctx, "StancePlan", name, getattr(plan, name), (k,))
        _array(ctx, "StancePlan", "force", plan.force, (k, 2))
        ctx.expect(isinstance(plan.liftoff, SagittalState) and isinstance(plan.target, SagittalState),
                   f"plan at {label}: liftoff and target must be SagittalState")
        ctx.expect(isinstance(plan.duration, (float, int)) and plan.duration > 0,
                   f"plan at {label}: duration must be a positive time in s, got {plan.duration!r}")
        ctx.expect(abs(plan.t[0]) < 1e-9 and abs(plan.t[-1] - plan.duration) < 1e-6 and np.all(np.diff(plan.t) > 0),
                   f"plan at {label}: t must increase from 0 to duration ({plan.duration} s), got "
                   f"[{plan.t[0]}, ..., {plan.t[-1]}]")
        # A running stance of this robot lasts tenths of a second: catches ms or normalised time.
        ctx.expect(0.05 < plan.duration < 1.0, f"plan at {label}: stance duration {plan.duration} s is not "
                                                f"a stance of this robot (0.05 to 1 s); units must be s")


@_check("stance_planner")
def check_stance_planner_declares_its_template(ctx: CheckContext) -> None:
    """What the stack and foothold planners read from a stance planner (StancePlanner's declared
    members): ``params`` with a rest length in m, ``nominal_stance_time`` in s, ``target`` as a
    SagittalState, and ``nominal_touchdown_angle`` as rad or None."""
    planner = _new(ctx)
    command = ctx.sc.command
    params = getattr(planner, "params", None)
    l0 = getattr(params, "rest_length", None)
    ctx.expect(isinstance(l0, (float, int)) and 0.1 < l0 < 2.0,
               f"params.rest_length must be the SLIP leg's rest length in m (0.1 to 2), got {l0!r} "
               f"(params = {params!r})")
    t_st = ctx.call("nominal_stance_time(command)", planner.nominal_stance_time, command)
    ctx.expect(isinstance(t_st, (float, int)) and 0.05 < t_st < 1.0,
               f"nominal_stance_time() must be a stance of this robot in s (0.05 to 1), got {t_st!r}")
    target = ctx.call("target(command)", planner.target, command)
    ctx.expect(isinstance(target, SagittalState) and all(math.isfinite(v) for v in
                                                          (target.x, target.z, target.xd, target.zd)),
               f"target() must return a finite SagittalState (the desired lift-off), got {target!r}")
    angle = ctx.call("nominal_touchdown_angle(command)", planner.nominal_touchdown_angle, command)
    ctx.expect(angle is None or (isinstance(angle, (float, int)) and abs(angle) < math.pi / 2),
               f"nominal_touchdown_angle() must be None or an angle in (-pi/2, pi/2) rad, got {angle!r}")


@_check("foothold_planner")
def check_foothold_accepts_the_stance_keywords(ctx: CheckContext) -> None:
    """foothold() takes the keywords FootholdPlanner declares (``stance_plan``, ``time_to_liftoff``),
    which the stack passes in stance, and ``reset()``, which it calls when a run starts."""
    planner = _new(ctx)
    try:
        params = inspect.signature(planner.foothold).parameters
    except (TypeError, ValueError):
        params = None
    if params is not None and not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        missing = [k for k in ("stance_plan", "time_to_liftoff") if k not in params]
        ctx.expect(not missing, f"foothold() must accept the keyword(s) {missing} (FootholdPlanner.foothold's "
                                f"signature); the stack passes them in stance")
    ctx.call("reset()", planner.reset)


@_check("stance_planner")
def check_plan_finite(ctx: CheckContext) -> None:
    """Every number of the plan is finite."""
    planner = _new(ctx)
    for label, _, plan in _plans(ctx, planner):
        _finite(ctx, f"plan at {label}", plan)


@_check("stance_planner")
def check_plan_starts_at_touchdown(ctx: CheckContext) -> None:
    """The plan's first sample, and evaluate(plan, 0), is the touchdown state."""
    planner = _new(ctx)
    for label, td, plan in _plans(ctx, planner):
        first = np.array([plan.x[0], plan.z[0], plan.xd[0], plan.zd[0]])
        ctx.expect(np.allclose(first, td.as_array(), atol=1e-6),
                   f"plan at {label} starts at (x, z, xd, zd) = {first}, not at the touchdown {td.as_array()}")
        pos, vel, _ = ctx.call("evaluate(plan, 0)", planner.evaluate, plan, 0.0)
        ctx.expect(np.allclose(np.r_[pos, vel], td.as_array(), atol=1e-6),
                   f"evaluate(plan, 0) = {np.r_[pos, vel]} is not the touchdown state {td.as_array()}")


@_check("stance_planner")
def check_plan_kinematics_consistent(ctx: CheckContext) -> None:
    """Velocities and accelerations are the time derivatives of positions and velocities
    (central finite differences on the plan's own samples: catches wrong time units)."""
    planner = _new(ctx)
    for label, _, plan in _plans(ctx, planner):
        ts = np.linspace(0.0, plan.duration, 401)
        h = 1e-5
        for t in ts[1:-1:20]:
            p0, v0, a0 = planner.evaluate(plan, t)
            pp, vp, _ = planner.evaluate(plan, t + h)
            pm, vm, _ = planner.evaluate(plan, t - h)
            v_fd, a_fd = (pp - pm) / (2 * h), (vp - vm) / (2 * h)
            ctx.expect(np.allclose(v_fd, v0, atol=1e-3 + 1e-3 * np.abs(v0).max()),
                       f"plan at {label}: velocity at t = {t:.3f} s is {v0}, the derivative of the position "
                       f"is {v_fd} (m/s)")
            ctx.expect(np.allclose(a_fd, a0, atol=5e-2 + 1e-3 * np.abs(a0).max()),
                       f"plan at {label}: acceleration at t = {t:.3f} s is {a0}, the derivative of the velocity "
                       f"is {a_fd} (m/s²)")


@_check("stance_planner")
def check_plan_force_is_slip_dynamics(ctx: CheckContext) -> None:
    """The planned ground force is m (ẍ, z̈ + g) of the point mass, in N."""
    planner = _new(ctx)
    m = ctx.robot.total_mass
    for label, _, plan in _plans(ctx, planner):
        f = m * np.stack([plan.xdd, plan.zdd + GRAVITY], axis=1)
        err = np.abs(np.asarray(plan.force) - f).max()
        ctx.expect(err <= 1e-6 * m * GRAVITY + 1e-3,
                   f"plan at {label}: force differs from m (xdd, zdd + g) by up to {err:.3g} N "
                   f"(m = {m} kg); the force must be in N, world sagittal frame")


@_check("stance_planner")
def check_plan_friction_and_unilateral(ctx: CheckContext) -> None:
    """The planned force pushes (f_z >= 0) and stays in the friction pyramid |f_x| <= μ f_z."""
    planner = _new(ctx)
    tol = 1e-6 * ctx.robot.total_mass * GRAVITY
    for label, _, plan in _plans(ctx, planner):
        ts = np.linspace(0.0, plan.duration, 201)
        for t in ts:
            _, _, acc = planner.evaluate(plan, t)
            f = ctx.robot.total_mass * np.array([acc[0], acc[1] + GRAVITY])
            ctx.expect(f[1] >= -tol, f"plan at {label}: the ground would pull the foot at t = {t:.3f} s "
                                     f"(f_z = {f[1]:.3f} N < 0)")
            ctx.expect(abs(f[0]) <= FRICTION_MU * f[1] + tol,
                       f"plan at {label}: |f_x| = {abs(f[0]):.3f} N exceeds μ f_z = {FRICTION_MU * f[1]:.3f} N "
                       f"(μ = {FRICTION_MU}) at t = {t:.3f} s")


@_check("stance_planner")
def check_plan_lifts_off(ctx: CheckContext) -> None:
    """The stance ends in a lift-off: CoM rising, ground force vanishing, ``liftoff`` = the last state."""
    planner = _new(ctx)
    mg = ctx.robot.total_mass * GRAVITY
    for label, _, plan in _plans(ctx, planner):
        pos, vel, acc = planner.evaluate(plan, plan.duration)
        ctx.expect(vel[1] > 0, f"plan at {label}: the CoM moves down at lift-off (zd = {vel[1]:.3f} m/s); "
                               f"a flight needs zd > 0")
        f_end = ctx.robot.total_mass * np.array([acc[0], acc[1] + GRAVITY])
        ctx.expect(np.linalg.norm(f_end) <= 0.05 * mg,
                   f"plan at {label}: the ground force at lift-off is {f_end} N; it must vanish "
                   f"(within 5 % of m g = {mg:.1f} N) for the foot to leave the ground")
        lo = plan.liftoff.as_array()
        ctx.expect(np.allclose(lo, np.r_[pos, vel], atol=1e-4),
                   f"plan at {label}: liftoff {lo} is not the plan's state at t = duration {np.r_[pos, vel]}")


@_check("stance_planner")
def check_evaluate_matches_samples(ctx: CheckContext) -> None:
    """evaluate() agrees with the sampled arrays and clips t to [0, duration]."""
    planner = _new(ctx)
    for label, _, plan in _plans(ctx, planner):
        for k in np.linspace(0, len(plan.t) - 1, 7).astype(int):
            pos, vel, acc = planner.evaluate(plan, float(plan.t[k]))
            for got, want, what in ((pos, (plan.x[k], plan.z[k]), "position"), (vel, (plan.xd[k], plan.zd[k]), "velocity"),
                                    (acc, (plan.xdd[k], plan.zdd[k]), "acceleration")):
                _array(ctx, f"evaluate() {what}", "value", got, (2,))
                ctx.expect(np.allclose(got, want, atol=1e-6, rtol=1e-6),
                           f"plan at {label}: evaluate(t = {plan.t[k]:.4f}) {what} {got} differs from the "
                           f"plan's samples {np.asarray(want)}")
        before, after = planner.evaluate(plan, -0.1), planner.evaluate(plan, plan.duration + 0.1)
        start, end = planner.evaluate(plan, 0.0), planner.evaluate(plan, plan.duration)
        ctx.expect(all(np.allclose(a, b) for a, b in zip(before, start)) and all(np.allclose(a, b) for a, b in zip(after, end)),
                   "evaluate() must clip t to [0, duration]")


@_check("stance_planner")
def check_evaluate_many_matches_evaluate(ctx: CheckContext) -> None:
    """evaluate_many() is evaluate() at each time: (k, 2) rows, row j evaluate(times[j]) (the
    MPC's references sample a predicted stance with it)."""
    planner = _new(ctx)
    for label, _, plan in _plans(ctx, planner):
        times = [-0.05, *np.linspace(0.0, plan.duration, 5).tolist(), plan.duration + 0.05]
        many = ctx.call("evaluate_many()", planner.evaluate_many, plan, times)
        ctx.expect(isinstance(many, tuple) and len(many) == 3,
                   f"evaluate_many() must return (positions, velocities, accelerations), got {type(many).__name__}")
        for rows, what, i in zip(many, ("positions", "velocities", "accelerations"), range(3)):
            _array(ctx, f"evaluate_many() {what}", "value", rows, (len(times), 2))
            one = np.array([planner.evaluate(plan, t)[i] for t in times], dtype=float)
            ctx.expect(np.allclose(rows, one, atol=1e-12, rtol=1e-12),
                       f"plan at {label}: evaluate_many() {what} differ from evaluate() at the same times by up to "
                       f"{float(np.max(np.abs(np.asarray(rows, float) - one))):.3g}")


@_check("stance_planner")
def check_value_matches_plan(ctx: CheckContext) -> None:
    """value() is the plan's optimal value: finite, >= 0, equal to plan().value."""
    planner = _new(ctx)
    for label, td, plan in _plans(ctx, planner):
        v = ctx.call("value()", planner.value, td, ctx.sc.command)
        ctx.expect(isinstance(v, (float, int, np.floating)) and math.isfinite(v) and v >= 0,
                   f"value at {label} must be a finite float >= 0, got {v!r}")
        ctx.expect(math.isclose(v, plan.value, rel_tol=1e-6, abs_tol=1e-9),
                   f"value() = {v!r} at {label} differs from plan().value = {plan.value!r}")


@_check("stance_planner")
def check_value_prefers_nominal_touchdown(ctx: CheckContext) -> None:
    """V_S at the fixed-point touchdown is lower than at touchdowns 8° off: a value-based
    foothold planner needs the value to rank touchdowns."""
    from flatslip.core.numerics.slip import SlipParams, touchdown_state

    planner = _new(ctx)
    sc = ctx.sc
    params = SlipParams.from_robot(ctx.robot)
    v0 = planner.value(sc.touchdown, sc.command)
    for delta in (-math.radians(8.0), math.radians(8.0)):
        td = touchdown_state(sc.command.speed, sc.command.apex_height, sc.fixed_point.touchdown_angle + delta, params)
        v = planner.value(td, sc.command)
        ctx.expect(v > v0, f"value {v0:.4g} at the fixed-point touchdown is not lower than {v:.4g} at a touchdown "
                           f"angle {math.degrees(delta):+.0f}° off")


@_check("stance_planner")
def check_stance_planner_inputs_not_mutated(ctx: CheckContext) -> None:
    """plan(), value() and evaluate() leave their inputs unchanged."""
    planner = _new(ctx)
    sc = ctx.sc
    td, cmd = _snapshot(sc.touchdown), _snapshot(sc.command)
    plan = planner.plan(td, cmd)
    planner.value(td, cmd)
    before = _snapshot(plan)
    for t in (0.0, 0.5 * plan.duration, plan.duration):
        planner.evaluate(plan, t)
    ctx.expect(_same(td, sc.touchdown) and _same(cmd, sc.command), "plan() or value() changed its inputs")
    ctx.expect(_same(plan, before), "evaluate() changed the plan it was given")


@_check("stance_planner", requires=("deterministic",))
def check_stance_planner_deterministic(ctx: CheckContext) -> None:
    """Declared deterministic: the same touchdown gives bit-identical plans and values."""
    planner = _new(ctx)
    sc = ctx.sc
    a, b = planner.plan(sc.touchdown, sc.command), planner.plan(sc.touchdown, sc.command)
    c = _new(ctx).plan(sc.touchdown, sc.command)
    ctx.expect(_same(a, b) and _same(a, c), "two plans of the same touchdown differ")
    ctx.expect(planner.value(sc.touchdown, sc.command) == planner.value(sc.touchdown, sc.command),
               "two values of the same touchdown differ")


@_check("stance_planner")
def check_stance_planner_bad_input(ctx: CheckContext) -> None:
    """A CoM below the foot, a NaN velocity or a negative apex height raise a flatslip error naming the planner."""
    planner = _new(ctx)
    sc = ctx.sc
    _expect_error(ctx, "plan() with the CoM below the foot (z = -0.1 m)",
                  lambda: planner.plan(replace(sc.touchdown, z=-0.1), sc.command))
    _expect_error(ctx, "plan() with a NaN velocity", lambda: planner.plan(replace(sc.touchdown, xd=float("nan")), sc.command))
    _expect_error(ctx, "plan() with apex_height = -1 m",
                  lambda: planner.plan(sc.touchdown, replace(sc.command, apex_height=-1.0)))


# ---------------------------------------------------------------------------------------------
# foothold planner
# ---------------------------------------------------------------------------------------------
def _foothold(ctx: CheckContext, planner, state: CentroidalState, foot: int, command: GaitCommand | None = None,
              label: str = "") -> Foothold:
    command = command or ctx.sc.command
    kwargs = {}
    if np.any(state.contact):
        # What the stack passes in stance (FootholdPlanner.foothold's declared keywords): the
        # current plan from the touchdown and the remaining stance time.
        td = SagittalState(float(state.com_pos[0] - state.foot_pos[0, 0]), float(state.com_pos[2]),
                           float(state.com_vel[0]), float(state.com_vel[2]))
        kwargs["stance_plan"] = _reference_stance_planner().plan(ctx.sc.touchdown if state.t == 0 else td, command)
        kwargs["time_to_liftoff"] = max(ctx.sc.fixed_point.stance_time - state.t, 0.0)
    fh = ctx.call(f"foothold({label or 'state'}, foot={foot})", planner.foothold, state, command, foot, **kwargs)
    ctx.expect(isinstance(fh, Foothold), f"foothold() must return a Foothold, got {type(fh).__name__}")
    return fh


def _foothold_cases(ctx: CheckContext):
    sc = ctx.sc
    return (("the flight apex", sc.flight, 0), ("the lateral push", sc.push, 0), ("left stance", sc.landing, 1),
            ("mid-stance", sc.stance, 1))


def _com_at_touchdown(ctx: CheckContext, state: CentroidalState, fh: Foothold) -> np.ndarray | None:
    """The ballistic CoM at the foothold's predicted touchdown (flight states only)."""
    if np.any(state.contact) or not math.isfinite(fh.time_to_touchdown):
        return None
    t = fh.time_to_touchdown
    return state.com_pos + state.com_vel * t + np.array([0.0, 0.0, -0.5 * GRAVITY * t * t])


@_check("foothold_planner")
def check_foothold_types(ctx: CheckContext) -> None:
    """foothold() returns a Foothold: position (3,) float, angle in (-π/2, π/2), times in s."""
    planner = _new(ctx)
    for label, state, foot in _foothold_cases(ctx):
        fh = _foothold(ctx, planner, state, foot, label=label)
        _array(ctx, "Foothold", "position", fh.position, (3,))
        ctx.expect(isinstance(fh.touchdown_angle, (float, np.floating)) and abs(fh.touchdown_angle) < math.pi / 2,
                   f"at {label}: touchdown_angle must be a float in (-pi/2, pi/2) rad, got {fh.touchdown_angle!r}")
        t = fh.time_to_touchdown
        ctx.expect(isinstance(t, (float, np.floating)) and (math.isnan(t) or 0.0 <= t < 2.0),
                   f"at {label}: time_to_touchdown must be nan or a time in s (0 to 2), got {t!r}")
        ctx.expect(isinstance(fh.value, (float, np.floating)), f"at {label}: value must be a float, got {fh.value!r}")


@_check("foothold_planner")
def check_foothold_finite(ctx: CheckContext) -> None:
    """The foothold position and angle are finite."""
    planner = _new(ctx)
    for label, state, foot in _foothold_cases(ctx):
        fh = _foothold(ctx, planner, state, foot, label=label)
        ctx.expect(bool(np.all(np.isfinite(fh.position))) and math.isfinite(fh.touchdown_angle),
                   f"at {label}: foothold {fh.position}, angle {fh.touchdown_angle} not finite")


@_check("foothold_planner")
def check_foothold_on_ground(ctx: CheckContext) -> None:
    """The foothold lies on the (flat, z = 0) ground."""
    planner = _new(ctx)
    for label, state, foot in _foothold_cases(ctx):
        fh = _foothold(ctx, planner, state, foot, label=label)
        ctx.expect(abs(float(fh.position[2])) < 1e-6, f"at {label}: foothold z = {fh.position[2]} m; "
                                                      f"it must be the ground height 0 m")


@_check("foothold_planner")
def check_foothold_reachable(ctx: CheckContext) -> None:
    """The foothold is within a leg's reach of the CoM at touchdown.

    The reach is the robot's geometric one, an upper bound by the triangle inequality: CoM to
    hip joint, plus the 2 cm from the ab/ad to the flexion axis, thigh, shank and foot radius
    (0.47 m for the reference model). The SLIP rest length l0 is not a bound in 3D: a foot
    placed sideways after a lateral push is farther than l0 from the CoM and still reachable.
    """
    from flatslip.core.numerics.slip import SlipParams

    robot = ctx.robot
    com0 = np.asarray(robot.nominal_com, float)
    hip = float(np.max(np.linalg.norm(np.asarray(robot.hip_offsets, float) - com0, axis=1)))
    reach = hip + 0.02 + sum(robot.leg_lengths) + robot.foot_radius
    l0 = SlipParams.from_robot(robot).rest_length
    planner = _new(ctx)
    for label, state, foot in _foothold_cases(ctx):
        fh = _foothold(ctx, planner, state, foot, label=label)
        com = _com_at_touchdown(ctx, state, fh)
        if com is None:  # in stance: from the stance foot, one stride covers at most 2 l0
            d = np.linalg.norm(fh.position[:2] - state.foot_pos[1 - foot, :2])
            ctx.expect(d <= 2 * l0 + 0.05, f"at {label}: foothold {d:.3f} m from the stance foot, more than a stride "
                                           f"(2 l0 = {2 * l0:.2f} m)")
            continue
        d = float(np.linalg.norm(fh.position - com))
        ctx.expect(d <= reach, f"at {label}: foothold {d:.3f} m from the CoM at the predicted touchdown; "
                               f"a leg reaches {reach:.3f} m")


@_check("foothold_planner")
def check_foothold_angle_consistent(ctx: CheckContext) -> None:
    """In flight, touchdown_angle agrees with the foothold and the ballistic CoM at touchdown:
    l0 sin(angle) is the foot's lead along the running direction (±2 cm)."""
    from flatslip.core.numerics.slip import SlipParams

    l0 = SlipParams.from_robot(ctx.robot).rest_length
    planner = _new(ctx)
    for label, state, foot in _foothold_cases(ctx)[:2]:
        fh = _foothold(ctx, planner, state, foot, label=label)
        com = _com_at_touchdown(ctx, state, fh)
        ctx.expect(com is not None, f"at {label} (flight): time_to_touchdown must be predicted, got nan")
        lead = float(fh.position[0] - com[0])
        ctx.expect(abs(lead - l0 * math.sin(fh.touchdown_angle)) <= 0.02,
                   f"at {label}: the foot leads the CoM by {lead:.3f} m at touchdown but l0 sin(angle) = "
                   f"{l0 * math.sin(fh.touchdown_angle):.3f} m (angle {math.degrees(fh.touchdown_angle):.1f}°)")
        height = com[2] - fh.position[2]
        ctx.expect(abs(height - l0 * math.cos(fh.touchdown_angle)) <= 0.02,
                   f"at {label}: the CoM is {height:.3f} m above the foot at the predicted touchdown, not "
                   f"l0 cos(angle) = {l0 * math.cos(fh.touchdown_angle):.3f} m")


@_check("foothold_planner")
def check_foothold_speed_feedback(ctx: CheckContext) -> None:
    """A faster flight puts the foot further ahead of the CoM (the speed regulation every
    running foothold rule has: Raibert, capture point, V_S)."""
    planner = _new(ctx)
    sc = ctx.sc
    leads = []
    for dv in (-0.2, 0.0, 0.2):
        state = replace(sc.flight, com_vel=sc.flight.com_vel + np.array([dv, 0.0, 0.0]))
        fh = _foothold(ctx, planner, state, 0, label=f"flight {dv:+.1f} m/s")
        leads.append(math.sin(fh.touchdown_angle))
    ctx.expect(leads[0] < leads[1] < leads[2],
               f"the touchdown angle does not grow with the flight speed (sin(angle) at -0.2, 0, +0.2 m/s: "
               f"{np.round(leads, 4)}); a faster runner must land further ahead to slow down")


@_check("foothold_planner")
def check_foothold_lateral_push(ctx: CheckContext) -> None:
    """After a push to the left (+y), the foot lands further left of the CoM than without it."""
    planner = _new(ctx)
    sc = ctx.sc
    a = _foothold(ctx, planner, sc.flight, 0, label="the flight apex")
    b = _foothold(ctx, _new(ctx), sc.push, 0, label="the lateral push")
    com_a, com_b = _com_at_touchdown(ctx, sc.flight, a), _com_at_touchdown(ctx, sc.push, b)
    ya = a.position[1] - (com_a[1] if com_a is not None else 0.0)
    yb = b.position[1] - (com_b[1] if com_b is not None else 0.0)
    ctx.expect(yb > ya + 0.01, f"after the {sc.push_impulse[1]} N·s push to +y the foot lands {yb:.3f} m left of the "
                               f"CoM, without it {ya:.3f} m; stepping into the push is the only way a point-foot "
                               f"runner stops it")


@_check("foothold_planner")
def check_foothold_ahead_in_stance(ctx: CheckContext) -> None:
    """During the other leg's stance, running forward, the next foothold is ahead of the stance foot."""
    planner = _new(ctx)
    for label, state, foot in _foothold_cases(ctx)[2:]:
        fh = _foothold(ctx, planner, state, foot, label=label)
        ctx.expect(fh.position[0] > state.foot_pos[1 - foot, 0],
                   f"at {label}: the next foothold x = {fh.position[0]:.3f} m is not ahead of the stance foot "
                   f"(x = {state.foot_pos[1 - foot, 0]:.3f} m) at {ctx.sc.command.speed} m/s")


@_check("foothold_planner")
def check_foothold_inputs_not_mutated(ctx: CheckContext) -> None:
    """foothold() leaves the state and command unchanged."""
    planner = _new(ctx)
    for label, state, foot in _foothold_cases(ctx):
        s0, c0 = _snapshot(state), _snapshot(ctx.sc.command)
        _foothold(ctx, planner, state, foot, label=label)
        ctx.expect(_same(state, s0) and _same(ctx.sc.command, c0), f"foothold() changed its input state at {label}")


@_check("foothold_planner", requires=("deterministic",))
def check_foothold_deterministic(ctx: CheckContext) -> None:
    """Declared deterministic: the same query gives the same foothold (same and fresh planner)."""
    planner = _new(ctx)
    for label, state, foot in _foothold_cases(ctx):
        a = _foothold(ctx, planner, state, foot, label=label)
        b = _foothold(ctx, planner, state, foot, label=label)
        c = _foothold(ctx, _new(ctx), state, foot, label=label)
        ctx.expect(_same(a, b) and _same(a, c), f"at {label}: two footholds of the same query differ: {a} / {b} / {c}")


@_check("foothold_planner")
def check_foothold_bad_input(ctx: CheckContext) -> None:
    """foot = 2, a NaN CoM or a wrong-shaped foot array raise a flatslip error naming the planner."""
    planner = _new(ctx)
    sc = ctx.sc
    _expect_error(ctx, "foothold(foot=2)", lambda: planner.foothold(sc.flight, sc.command, 2))
    bad = replace(sc.flight, com_pos=np.array([0.0, np.nan, 0.4]))
    _expect_error(ctx, "foothold() with a NaN CoM position", lambda: planner.foothold(bad, sc.command, 0))
    bad = replace(sc.flight, foot_pos=np.zeros(3))
    _expect_error(ctx, "foothold() with foot_pos of shape (3,)", lambda: planner.foothold(bad, sc.command, 0))


# ---------------------------------------------------------------------------------------------
# MPC
# ---------------------------------------------------------------------------------------------
class _ProblemRecorder(MPC):
    """Stands in for the MPC inside the reference stack to record the problems it would solve."""

    def __init__(self):
        self.problems: list[MPCProblem] = []

    def solve(self, problem: MPCProblem) -> MPCSolution:
        self.problems.append(problem)
        n = len(problem.dt)
        states = np.vstack([problem.x0, problem.x_ref])
        return MPCSolution(forces=np.zeros((n, 2, 3)), states=states)


@lru_cache(maxsize=1)
def canonical_mpc_problems() -> tuple[tuple[str, MPCProblem], ...]:
    """MPC problems the reference stack builds at the canonical flight, touchdown and push states."""
    from flatslip.core.control.locomotion import build_locomotion_stack

    sc = canonical_scenarios()
    robot = _robot()
    out = []
    for label, state in (("the flight apex", sc.flight), ("a touchdown", sc.landing), ("the lateral push", sc.push)):
        rec = _ProblemRecorder()
        planner = _reference_stance_planner()
        footholds = _reference("foothold_planner", stance_planner=planner)
        stack = build_locomotion_stack(robot, planner, footholds, rec)
        stack.reset(state, sc.command)
        out.append((label, rec.problems[-1]))
    return tuple(out)


def _solutions(ctx: CheckContext, mpc) -> list[tuple[str, MPCProblem, MPCSolution]]:
    out = []
    for label, problem in canonical_mpc_problems():
        sol = ctx.call(f"solve({label})", mpc.solve, problem)
        ctx.expect(isinstance(sol, MPCSolution), f"solve() must return an MPCSolution, got {type(sol).__name__}")
        out.append((label, problem, sol))
    return out


@_check("mpc")
def check_mpc_types_and_shapes(ctx: CheckContext) -> None:
    """solve() returns forces (n, 2, 3), states (n + 1, 12), a bool ok and a string status."""
    mpc = _new(ctx)
    for label, problem, sol in _solutions(ctx, mpc):
        n = len(problem.dt)
        _array(ctx, "MPCSolution", "forces", sol.forces, (n, 2, 3))
        _array(ctx, "MPCSolution", "states", sol.states, (n + 1, 12))
        ctx.expect(isinstance(sol.ok, (bool, np.bool_)) and isinstance(sol.status, str),
                   f"at {label}: ok must be a bool and status a str")
        ctx.expect(sol.ok, f"at {label}: the solve failed ({sol.status}) on a canonical problem of the running gait")


@_check("mpc")
def check_mpc_finite(ctx: CheckContext) -> None:
    """Forces and predicted states are finite."""
    mpc = _new(ctx)
    for label, _, sol in _solutions(ctx, mpc):
        _finite(ctx, f"solution at {label}", sol)


@_check("mpc")
def check_mpc_swing_forces_zero(ctx: CheckContext) -> None:
    """(8d): a foot not in contact during a step gets no force."""
    mpc = _new(ctx)
    for label, problem, sol in _solutions(ctx, mpc):
        swing = ~np.asarray(problem.contact, bool)
        worst = float(np.abs(np.asarray(sol.forces)[swing]).max()) if swing.any() else 0.0
        ctx.expect(worst <= 1e-6, f"at {label}: a swing foot gets {worst:.3g} N; (8d) requires zero")


@_check("mpc")
def check_mpc_friction_pyramid(ctx: CheckContext) -> None:
    """(8c): stance forces inside the pyramid |f_x|, |f_y| <= μ f_z, 0 <= f_z <= fz_max."""
    mpc = _new(ctx)
    for label, problem, sol in _solutions(ctx, mpc):
        ctx.expect(abs(problem.mu - FRICTION_MU) < 1e-12, "canonical problems use μ = 0.6")
        tol = 1e-5 * problem.fz_max
        for k, i in zip(*np.nonzero(problem.contact)):
            f = np.asarray(sol.forces)[k, i]
            ctx.expect(_friction_ok(f, problem.mu, tol) and f[2] <= problem.fz_max + tol,
                       f"at {label}: force {f} N on foot {i} at step {k} leaves the friction pyramid "
                       f"(μ = {problem.mu}) or the bounds 0 <= f_z <= {problem.fz_max} N")


@_check("mpc")
def check_mpc_prediction_is_physical(ctx: CheckContext) -> None:
    """(8b): the predicted states start at x0, and the predicted CoM follows m p̈ = ΣF − m g with the
    planned (piecewise-constant) forces, integrated exactly step by step (within 5 mm and 0.05 m/s
    over the horizon); the predicted orientation follows the nonlinear SRB (solve_ivp) within 0.05 rad."""
    from scipy.integrate import solve_ivp

    from flatslip.core.numerics.srb import SRBParams, srb_dynamics

    mpc = _new(ctx)
    for label, problem, sol in _solutions(ctx, mpc):
        X = np.asarray(sol.states)
        ctx.expect(np.allclose(X[0], problem.x0, atol=1e-9), f"at {label}: states[0] is not x0")
        F = np.asarray(sol.forces)
        p, v = np.array(problem.x0[3:6]), np.array(problem.x0[9:12])
        x = np.array(problem.x0, float)
        params = SRBParams(mass=problem.mass, inertia=np.asarray(problem.inertia), gravity=GRAVITY)
        for k, dt in enumerate(problem.dt):
            a = F[k].sum(axis=0) / problem.mass - np.array([0.0, 0.0, GRAVITY])
            p, v = p + v * dt + 0.5 * a * dt * dt, v + a * dt
            feet = np.asarray(problem.foot_pos)[k]
            def rhs(t, y, force=F[k], feet=feet, params=params):
                return srb_dynamics(y, force, feet, params)

            x = solve_ivp(rhs, (0.0, dt), x, rtol=1e-8, atol=1e-10).y[:, -1]
            ctx.expect(np.abs(X[k + 1, 3:6] - p).max() <= 5e-3 and np.abs(X[k + 1, 9:12] - v).max() <= 5e-2,
                       f"at {label}: predicted CoM at step {k + 1} ({X[k + 1, 3:6]} m, {X[k + 1, 9:12]} m/s) is not "
                       f"what the planned forces give ({p} m, {v} m/s): forces in N, dt in s, gravity -z")
            ctx.expect(np.abs(X[k + 1, 0:3] - x[0:3]).max() <= 5e-2,
                       f"at {label}: predicted orientation at step {k + 1} {X[k + 1, 0:3]} rad differs from the "
                       f"SRB dynamics under the planned forces {x[0:3]} rad")


@_check("mpc")
def check_mpc_tracks_reference(ctx: CheckContext) -> None:
    """The planned forces bring the CoM closer to the reference than doing nothing (ballistic)."""
    mpc = _new(ctx)
    for label, problem, sol in _solutions(ctx, mpc):
        if not np.any(problem.contact):
            continue
        X = np.asarray(sol.states)
        t = np.cumsum(problem.dt)
        p0, v0 = problem.x0[3:6], problem.x0[9:12]
        g = np.array([0.0, 0.0, -GRAVITY])
        ballistic = np.hstack([p0 + v0 * t[:, None] + 0.5 * g * t[:, None] ** 2, v0 + g * t[:, None]])
        ref = np.hstack([problem.x_ref[:, 3:6], problem.x_ref[:, 9:12]])
        pred = np.hstack([X[1:, 3:6], X[1:, 9:12]])
        e_plan, e_none = np.linalg.norm(pred - ref), np.linalg.norm(ballistic - ref)
        ctx.expect(e_plan < e_none, f"at {label}: the plan's CoM error to the reference ({e_plan:.3f}) is not "
                                    f"below the error without any force ({e_none:.3f})")


@_check("mpc")
def check_mpc_inputs_not_mutated(ctx: CheckContext) -> None:
    """solve() leaves the problem unchanged."""
    mpc = _new(ctx)
    for label, problem in canonical_mpc_problems():
        before = _snapshot(problem)
        mpc.solve(problem)
        ctx.expect(_same(problem, before), f"solve() changed the problem at {label}")


@_check("mpc", requires=("deterministic",))
def check_mpc_deterministic(ctx: CheckContext) -> None:
    """Declared deterministic: fresh MPCs give bit-identical solutions to the same problem."""
    for label, problem in canonical_mpc_problems():
        a, b = _new(ctx).solve(problem), _new(ctx).solve(problem)
        ctx.expect(np.array_equal(a.forces, b.forces) and np.array_equal(a.states, b.states),
                   f"two fresh solves of the problem at {label} differ")


@_check("mpc", requires=("warm_start",))
def check_mpc_warm_start(ctx: CheckContext) -> None:
    """Declared warm-starting: re-solving the same problem gives the same optimum (1e-4 relative)."""
    mpc = _new(ctx)
    for label, problem in canonical_mpc_problems():
        a = mpc.solve(problem)
        b = mpc.solve(problem)
        scale = max(1.0, float(np.abs(a.forces).max()))
        ctx.expect(np.abs(a.forces - b.forces).max() <= 1e-4 * scale,
                   f"a warm-started re-solve at {label} changes the forces by {np.abs(a.forces - b.forces).max():.3g} N")


@_check("mpc")
def check_mpc_bad_input(ctx: CheckContext) -> None:
    """A reference of the wrong shape or a NaN initial state raise a flatslip error naming the MPC."""
    mpc = _new(ctx)
    _, problem = canonical_mpc_problems()[0]
    _expect_error(ctx, "solve() with x_ref of shape (n, 11)",
                  lambda: mpc.solve(replace(problem, x_ref=np.asarray(problem.x_ref)[:, :11])))
    x0 = np.array(problem.x0, float)
    x0[4] = np.nan
    _expect_error(ctx, "solve() with a NaN in x0", lambda: mpc.solve(replace(problem, x0=x0)))


# ---------------------------------------------------------------------------------------------
# WBC
# ---------------------------------------------------------------------------------------------
def _wbc_command(state: RobotState, stance, com_offset=(0.0, 0.0, 0.0), foot_offset=None) -> WBCCommand:
    """References that hold the current state: CoM where it is, level base, feet where they are,
    the stance feet sharing the weight (MPC-like reference forces)."""
    t = _pin().terms(state)
    stance = np.asarray(stance, bool)
    m = _robot().total_mass
    forces = np.zeros((2, 3))
    if stance.any():
        forces[stance, 2] = m * GRAVITY / stance.sum()
    feet = t["contact_point"].copy()
    if foot_offset is not None:
        feet[foot_offset[0]] += np.asarray(foot_offset[1], float)
    acc = forces.sum(axis=0) / m - np.array([0.0, 0.0, GRAVITY])
    return WBCCommand(stance=stance, com_pos=t["com"] + np.asarray(com_offset, float), com_vel=t["vcom"], com_acc=acc,
                      base_quat=np.array([1.0, 0.0, 0.0, 0.0]), base_ang_vel=np.zeros(3), base_ang_acc=np.zeros(3),
                      foot_pos=feet, foot_vel=np.zeros((2, 3)), foot_acc=np.zeros((2, 3)), forces=forces)


#: Package data: the loaded stance ticks of :func:`loaded_stance_cases`, recorded once by
#: :func:`record_loaded_stance` (``python -m flatslip.core.conformance.record``).
LOADED_STANCE_FILE = Path(__file__).with_name("loaded_stance.json")
#: How many loaded ticks the WBC checks use.
LOADED_STANCE_TICKS: int = 3


def record_loaded_stance(duration: float = 2.0, n: int = LOADED_STANCE_TICKS, backend: str = "mujoco") -> dict:
    """Record the ``n`` single-stance ticks of a closed-loop run of the reference stack
    (:data:`SMOKE_SCENARIO`) where the reference WBC's torques come closest to the limits.

    Each tick is the state the WBC saw and the command it got (the MPC's forces, the planned
    CoM and feet), ticks at least 50 ms apart. The canonical states of the other WBC checks need
    about 10 N·m; a real stance needs 25-30 N·m at the knee, so a controller that breaks the
    dynamics under load (clipping its torques after the solve) passes those and fails these.

    Returns:
        ``{"model", "backend", "scenario", "ticks": [{"t", "state": {...}, "command": {...},
        "max_torque_ratio"}]}``, JSON-able (lists of floats, SI units as in the types).
    """
    from flatslip.core.api import get_registry, load_scenario, run_scenario
    from flatslip.core.registry import Registry

    base = get_registry()
    robot = _robot()
    lim = np.asarray(robot.torque_limits, float)
    seen: list = []

    class Recorder(WholeBodyController):
        capabilities = frozenset()

        def __init__(self, inner):
            self.inner = inner

        def compute(self, state, command):
            out = self.inner.compute(state, command)
            seen.append((copy.deepcopy(state), copy.deepcopy(command), np.asarray(out.tau, float).copy()))
            return out

    reg = Registry(autoload=False)
    for info in base.components():
        if (info.kind, info.name) != ("wbc", "tsc_qp"):
            reg.add(info.kind, info.name, info.factory, info.distribution, info.version, info.description)
    reg.add("wbc", "tsc_qp", lambda r, **o: Recorder(base.create("wbc", "tsc_qp", r, **o)), None, None, "recorder")
    scenario = load_scenario(SMOKE_SCENARIO).with_overrides(duration=duration)
    status, metrics, _ = run_scenario(scenario, {"backend": backend}, None, None, plots=False, registry=reg)
    if status != 0:
        raise ConformanceError(f"the reference stack did not run {SMOKE_SCENARIO} for {duration} s on {backend} "
                               f"(exit status {status}); no loaded stance to record")
    single = [(st, cmd, float(np.max(np.abs(tau) / lim))) for st, cmd, tau in seen
              if int(np.sum(np.asarray(cmd.stance, bool))) == 1 and st.t > 0.2]
    single.sort(key=lambda x: -x[2])
    chosen: list = []
    for st, cmd, ratio in single:
        if all(abs(st.t - c[0].t) >= 0.05 for c in chosen):
            chosen.append((st, cmd, ratio))
        if len(chosen) == n:
            break

    def arrays(obj) -> dict:
        return {f.name: (np.asarray(getattr(obj, f.name)).tolist() if f.name != "t" else float(obj.t))
                for f in fields(obj)}

    return {"model": str(robot.name), "backend": backend, "scenario": SMOKE_SCENARIO,
            "ticks": [{"t": float(st.t), "max_torque_ratio": ratio, "state": arrays(st), "command": arrays(cmd)}
                      for st, cmd, ratio in sorted(chosen, key=lambda c: c[0].t)]}


@lru_cache(maxsize=1)
def loaded_stance_cases() -> tuple[tuple[str, RobotState, WBCCommand], ...]:
    """``(label, state, command)`` of the loaded stance ticks (:func:`record_loaded_stance`): from
    the package data for the shipped model, recorded on first use (once per process) otherwise."""
    import json

    robot = _robot()
    data = None
    if LOADED_STANCE_FILE.is_file():
        data = json.loads(LOADED_STANCE_FILE.read_text(encoding="utf-8"))
        if data.get("model") != str(robot.name):
            data = None
    if data is None:
        data = record_loaded_stance()
    cases = []
    for tick in data["ticks"]:
        st = {k: (np.asarray(v, float) if k != "t" else float(v)) for k, v in tick["state"].items()}
        cm = {k: np.asarray(v, bool if k == "stance" else float) for k, v in tick["command"].items()}
        label = f"loaded stance t={tick['t']:.3f} s ({100 * tick['max_torque_ratio']:.0f} % of a torque limit)"
        cases.append((label, RobotState(**st), WBCCommand(**cm)))
    return tuple(cases)


def _wbc_cases():
    sc = canonical_scenarios()
    return (("flight", sc.robot_flight, (False, False)), ("left stance", sc.robot_stance, (True, False)),
            ("double stance", sc.robot_standing, (True, True)))


def _wbc_all_cases():
    """The canonical states with their holding commands, then the loaded stance ticks."""
    return tuple((label, state, _wbc_command(state, stance)) for label, state, stance in _wbc_cases()) + \
        loaded_stance_cases()


def _wbc_outputs(ctx: CheckContext, wbc):
    out = []
    for label, state, cmd in _wbc_all_cases():
        res = ctx.call(f"compute({label})", wbc.compute, state, cmd)
        ctx.expect(isinstance(res, WBCOutput), f"compute() must return a WBCOutput, got {type(res).__name__}")
        out.append((label, state, cmd, res))
    return out


@_check("wbc")
def check_wbc_types_and_shapes(ctx: CheckContext) -> None:
    """compute() returns tau (6,), base accelerations (3,), qdd (6,), forces (2, 3); ok on canonical states."""
    wbc = _new(ctx)
    for label, _, _, res in _wbc_outputs(ctx, wbc):
        _array(ctx, "WBCOutput", "tau", res.tau, (6,))
        _array(ctx, "WBCOutput", "base_lin_acc", res.base_lin_acc, (3,))
        _array(ctx, "WBCOutput", "base_ang_acc", res.base_ang_acc, (3,))
        _array(ctx, "WBCOutput", "qdd", res.qdd, (6,))
        _array(ctx, "WBCOutput", "forces", res.forces, (2, 3))
        ctx.expect(res.ok, f"in {label}: the controller failed ({res.status}) on a canonical state")


@_check("wbc")
def check_wbc_finite(ctx: CheckContext) -> None:
    """Every output is finite."""
    wbc = _new(ctx)
    for label, _, _, res in _wbc_outputs(ctx, wbc):
        _finite(ctx, f"output in {label}", res)


@_check("wbc")
def check_wbc_torque_limits(ctx: CheckContext) -> None:
    """|τ| stays within the model's torque limits."""
    wbc = _new(ctx)
    lim = np.asarray(ctx.robot.torque_limits, float)
    for label, _, _, res in _wbc_outputs(ctx, wbc):
        ctx.expect(bool(np.all(np.abs(res.tau) <= lim + 1e-9)),
                   f"in {label}: torques {np.round(res.tau, 3)} N·m exceed the limits {lim} N·m")


@_check("wbc")
def check_wbc_contact_forces(ctx: CheckContext) -> None:
    """Swing feet get no force; stance forces push and stay in the friction pyramid (μ = 0.6)."""
    wbc = _new(ctx)
    for label, _, cmd, res in _wbc_outputs(ctx, wbc):
        F = np.asarray(res.forces)
        for i in range(2):
            if not cmd.stance[i]:
                ctx.expect(np.abs(F[i]).max() <= 1e-9, f"in {label}: swing foot {i} has a force {F[i]} N")
            else:
                ctx.expect(_friction_ok(F[i], FRICTION_MU, 1e-6),
                           f"in {label}: stance force {F[i]} N on foot {i} leaves the friction pyramid (μ = {FRICTION_MU}) "
                           f"or pulls")


@_check("wbc")
def check_wbc_dynamics_residual(ctx: CheckContext) -> None:
    """The outputs satisfy the rigid-body dynamics: M(q) q̈ + h(q, q̇) = Sᵀτ + Σ J_cᵀ F, with the
    forces at the feet's ground contact points (pinocchio, not the controller's model)."""
    wbc = _new(ctx)
    P = _pin()
    for label, state, _, res in _wbc_outputs(ctx, wbc):
        a = P.acc(state, res)
        t = P.terms(state)
        gen = np.zeros(P.nv)
        gen[P.v_idx] = res.tau
        for i in range(2):
            gen += t["J_point"][i].T @ np.asarray(res.forces)[i]
        r = t["M"] @ a + t["nle"] - gen
        scale = float(np.abs(t["nle"]).max())
        ctx.expect(np.abs(r).max() <= 1e-3 * scale + 1e-6,
                   f"in {label}: the dynamics residual M q̈ + h − Sᵀτ − J_cᵀF reaches {np.abs(r).max():.3g} "
                   f"(N or N·m; gravity terms are {scale:.3g}): accelerations, torques and forces are inconsistent")


@_check("wbc")
def check_wbc_flight_com_falls(ctx: CheckContext) -> None:
    """In flight nothing but gravity acts on the CoM: its commanded acceleration is (0, 0, -g)."""
    wbc = _new(ctx)
    P = _pin()
    label, state, stance = _wbc_cases()[0]
    res = wbc.compute(state, _wbc_command(state, stance))
    t = P.terms(state, P.acc(state, res))
    ctx.expect(np.allclose(t["acom"], [0.0, 0.0, -GRAVITY], atol=1e-3),
               f"in flight the commanded accelerations move the CoM at {t['acom']} m/s²; only gravity can")


@_check("wbc")
def check_wbc_feedback_signs(ctx: CheckContext) -> None:
    """Errors are corrected, not amplified: a swing-foot target 3 cm ahead and up accelerates the
    foot toward it; a CoM target 2 cm higher in stance raises the normal force."""
    P = _pin()
    sc = ctx.sc
    state = sc.robot_flight
    offset = np.array([0.03, 0.0, 0.03])
    accs = []
    for off in (None, (0, offset)):
        res = _new(ctx).compute(state, _wbc_command(state, (False, False), foot_offset=off))
        accs.append(P.terms(state, P.acc(state, res))["centre_acc"][0])
    ctx.expect(float((accs[1] - accs[0]) @ offset) > 0,
               f"a swing target {offset} m away changes the foot acceleration by {accs[1] - accs[0]} m/s², "
               f"away from the target")
    state = sc.robot_standing
    fz = []
    for off in ((0.0, 0.0, 0.0), (0.0, 0.0, 0.02)):
        res = _new(ctx).compute(state, _wbc_command(state, (True, True), com_offset=off))
        fz.append(float(np.asarray(res.forces)[:, 2].sum()))
    ctx.expect(fz[1] > fz[0], f"a CoM target 2 cm higher changes the normal force from {fz[0]:.2f} to {fz[1]:.2f} N; "
                              f"it must push harder")


@_check("wbc")
def check_wbc_inputs_not_mutated(ctx: CheckContext) -> None:
    """compute() leaves the state and the command unchanged."""
    wbc = _new(ctx)
    for label, state, cmd in _wbc_all_cases():
        s0, c0 = _snapshot(state), _snapshot(cmd)
        wbc.compute(state, cmd)
        ctx.expect(_same(state, s0) and _same(cmd, c0), f"compute() changed its inputs in {label}")


@_check("wbc", requires=("deterministic",))
def check_wbc_deterministic(ctx: CheckContext) -> None:
    """Declared deterministic: fresh controllers give bit-identical outputs on the same tick."""
    for label, state, cmd in _wbc_all_cases():
        a, b = _new(ctx).compute(state, cmd), _new(ctx).compute(state, cmd)
        ctx.expect(_same(a, b), f"two fresh controllers differ in {label}")


@_check("wbc")
def check_wbc_bad_input(ctx: CheckContext) -> None:
    """A command with a wrong-shaped field or a non-state raise a flatslip error naming the controller."""
    wbc = _new(ctx)
    label, state, stance = _wbc_cases()[1]
    cmd = _wbc_command(state, stance)
    _expect_error(ctx, "compute() with command.foot_pos of shape (3,)",
                  lambda: wbc.compute(state, replace(cmd, foot_pos=np.zeros(3))))
    _expect_error(ctx, "compute() with a NaN CoM reference",
                  lambda: wbc.compute(state, replace(cmd, com_pos=np.array([np.nan, 0.0, 0.3]))))
    _expect_error(ctx, "compute() with a dict as state", lambda: wbc.compute({"q": np.zeros(6)}, cmd))


# ---------------------------------------------------------------------------------------------
# backend
# ---------------------------------------------------------------------------------------------
def _state_error(a: RobotState, b: RobotState) -> dict[str, float]:
    quat = min(np.abs(a.base_quat - b.base_quat).max(), np.abs(a.base_quat + b.base_quat).max())
    return {"base_pos": float(np.abs(a.base_pos - b.base_pos).max()), "base_quat": float(quat),
            "base_lin_vel": float(np.abs(a.base_lin_vel - b.base_lin_vel).max()),
            "base_ang_vel": float(np.abs(a.base_ang_vel - b.base_ang_vel).max()),
            "q": float(np.abs(a.q - b.q).max()), "qd": float(np.abs(a.qd - b.qd).max())}


def _tilted_flight() -> RobotState:
    """The flight state with a little roll, pitch, yaw and spin, so frame mistakes show."""
    from flatslip.core.conventions import quat_from_euler_zyx

    s = canonical_scenarios().robot_flight
    qd = np.array([0.3, -0.5, 0.8, -0.2, 0.4, -0.6])
    return replace(s, base_quat=quat_from_euler_zyx(np.array([0.05, -0.08, 0.3])), base_ang_vel=np.array([0.4, -0.3, 0.2]),
                   base_lin_vel=s.base_lin_vel + np.array([0.0, 0.1, 0.2]), qd=qd, t=0.25)


def _posture_torques(robot: RobotModel, state: RobotState) -> np.ndarray:
    """A stiff joint PD to the nominal posture, so a standing robot stands instead of buckling."""
    tau = 80.0 * (np.asarray(robot.nominal_q) - state.q) - 2.0 * state.qd
    return np.clip(tau, -np.asarray(robot.torque_limits), np.asarray(robot.torque_limits))


def _high_flight() -> RobotState:
    """The tilted flight state 0.2 m higher, so swinging legs cannot reach the ground for 0.1 s."""
    s = _tilted_flight()
    return replace(s, base_pos=s.base_pos + np.array([0.0, 0.0, 0.2]))


@_check("backend")
def check_backend_reset_roundtrip(ctx: CheckContext) -> None:
    """reset(state) then get_state() returns the same state and time (world-frame velocities, wxyz)."""
    with _closing(ctx) as b:
        s = _tilted_flight()
        b.reset(s)
        got = b.get_state()
        ctx.expect(isinstance(got, RobotState), f"get_state() must return a RobotState, got {type(got).__name__}")
        err = _state_error(got, s)
        bad = {k: v for k, v in err.items() if v > 1e-6}
        ctx.expect(not bad, f"get_state() after reset() differs from the state set: {bad} (conventions: wxyz "
                            f"quaternion, world-frame velocities, canonical joint order)")
        ctx.expect(abs(got.t - s.t) < 1e-9 and abs(b.time - s.t) < 1e-9, f"time after reset is {got.t}, not {s.t} s")


@_check("backend")
def check_backend_time_advances(ctx: CheckContext) -> None:
    """step(tau, n) advances time by n dt."""
    with _closing(ctx) as b:
        b.reset(canonical_scenarios().robot_flight)
        ctx.expect(isinstance(b.dt, float) and 0 < b.dt <= 0.01, f"dt must be a physics step in s, got {b.dt!r}")
        b.step(np.zeros(6), 7)
        ctx.expect(abs(b.time - 7 * b.dt) < 1e-9, f"after 7 steps of {b.dt} s the time is {b.time} s")


@_check("backend")
def check_backend_model_consistent(ctx: CheckContext) -> None:
    """com() and foot_positions() agree with the robot model (pinocchio) at get_state()."""
    with _closing(ctx) as b:
        b.reset(_tilted_flight())
        s = b.get_state()
        t = _pin().terms(s)
        com, vcom = b.com()
        ctx.expect(np.abs(com - t["com"]).max() <= 1e-3 and np.abs(vcom - t["vcom"]).max() <= 1e-2,
                   f"com() = ({com}, {vcom}) differs from the model's CoM ({t['com']}, {t['vcom']})")
        feet = b.foot_positions()
        _array(ctx, "foot_positions()", "value", feet, (2, 3))
        ctx.expect(np.abs(feet - t["centre"]).max() <= 1e-3,
                   f"foot_positions() = {feet} differ from the model's foot-sphere centres {t['centre']}")


@_check("backend")
def check_backend_ballistic_flight(ctx: CheckContext) -> None:
    """In flight, whatever the joints do, the CoM is ballistic under g = 9.81 m/s² along -z."""
    with _closing(ctx) as b:
        b.reset(_high_flight())
        p0, v0 = b.com()
        n = int(round(0.04 / b.dt))
        # Gentle torques: the legs weigh little, and a joint slammed into its stop makes the
        # discrete-time momentum drift of any integrator visible (1 cm/s at 5 % of the limits).
        tau = 0.01 * np.asarray(ctx.robot.torque_limits) * np.array([1, -1, 1, -1, 1, -1])
        b.step(tau, n)
        T = n * b.dt
        p, v = b.com()
        g = np.array([0.0, 0.0, -GRAVITY])
        ctx.expect(np.abs(p - (p0 + v0 * T + 0.5 * g * T * T)).max() <= 1e-3 and np.abs(v - (v0 + g * T)).max() <= 1e-2,
                   f"after {T} s of flight the CoM is at {p} m moving at {v} m/s; ballistic flight gives "
                   f"{p0 + v0 * T + 0.5 * g * T * T} m and {v0 + g * T} m/s")
        c = b.contacts()
        ctx.expect(not np.any(c.in_contact) and np.abs(c.forces).max() == 0.0 and not c.other_ground_contact,
                   f"in flight the contacts read {c}")


@_check("backend", requires=("contact_forces",))
def check_backend_contact_momentum(ctx: CheckContext) -> None:
    """Standing: both feet report contact with pushing forces inside the friction cone, and the
    reported forces account for the CoM's change of momentum: ∫ΣF dt − m g T = m Δv."""
    with _closing(ctx) as b:
        b.reset(canonical_scenarios().robot_standing)
        b.step(_posture_torques(ctx.robot, b.get_state()), 1)
        b.contacts()
        _, v0 = b.com()
        m = ctx.robot.total_mass
        impulse = np.zeros(3)
        n = int(round(0.05 / b.dt))
        seen = np.zeros(2, bool)
        for _ in range(n):
            b.step(_posture_torques(ctx.robot, b.get_state()), 1)
            c = b.contacts()
            _array(ctx, "ContactReading", "forces", c.forces, (2, 3))
            _array(ctx, "ContactReading", "in_contact", c.in_contact, (2,), "b")
            seen |= np.asarray(c.in_contact, bool)
            for i in range(2):
                f = np.asarray(c.forces[i])
                ctx.expect(f[2] >= -1e-9 and math.hypot(f[0], f[1]) <= 1.01 * FRICTION_MU * f[2] + 1e-6,
                           f"foot {i} force {f} N pulls or leaves the friction cone (μ = {FRICTION_MU})")
            impulse += np.asarray(c.forces).sum(axis=0) * b.dt
        _, v1 = b.com()
        T = n * b.dt
        ctx.expect(seen.all(), f"standing on both feet, contact flags over {T} s were {seen}")
        dp = m * (v1 - v0)
        expected = impulse + m * np.array([0.0, 0.0, -GRAVITY]) * T
        ctx.expect(np.abs(dp - expected).max() <= 0.05 * m * GRAVITY * T,
                   f"the contact forces' impulse minus gravity ({expected} N·s) does not match the momentum change "
                   f"{dp} N·s over {T} s: forces must be the ground's push on the feet in N, world frame")


@_check("backend")
def check_backend_torque_clamp(ctx: CheckContext) -> None:
    """Torques beyond the model's limits act as the limits."""
    lim = np.asarray(ctx.robot.torque_limits, float)
    sign = np.array([1, -1, 1, -1, 1, -1], float)
    out = []
    for scale in (1.0, 3.0):
        with _closing(ctx) as b:
            b.reset(canonical_scenarios().robot_flight)
            b.step(scale * lim * sign, 10)
            out.append(b.get_state())
    err = _state_error(out[0], out[1])
    ctx.expect(max(err.values()) <= 1e-9, f"3x the torque limits moves the robot differently from the limits: {err}")


@_check("backend")
def check_backend_base_impulse(ctx: CheckContext) -> None:
    """apply_base_impulse(J) changes the whole-body momentum by J (the push-lateral impulse)."""
    with _closing(ctx) as b:
        b.reset(canonical_scenarios().robot_flight)
        J = canonical_scenarios().push_impulse
        _, v0 = b.com()
        b.apply_base_impulse(J)
        _, v1 = b.com()
        m = ctx.robot.total_mass
        ctx.expect(np.abs(m * (v1 - v0) - J).max() <= 0.01 * np.linalg.norm(J),
                   f"an impulse {J} N·s changed the momentum by {m * (v1 - v0)} N·s")


@_check("backend", requires=("hold_base",))
def check_backend_hold_base(ctx: CheckContext) -> None:
    """hold_base(True) keeps the base still while the legs move; hold_base(False) releases it."""
    with _closing(ctx) as b:
        b.reset(canonical_scenarios().robot_flight)
        b.hold_base(True)
        s0 = b.get_state()
        b.step(0.05 * np.asarray(ctx.robot.torque_limits), int(round(0.05 / b.dt)))
        s1 = b.get_state()
        ctx.expect(np.abs(s1.base_pos - s0.base_pos).max() <= 1e-4 and _state_error(s1, s0)["base_quat"] <= 1e-4,
                   f"with the base held it moved by {s1.base_pos - s0.base_pos} m")
        ctx.expect(np.abs(s1.q - s0.q).max() > 1e-3, "with the base held the joints did not move under torque")
        b.hold_base(False)
        _, v0 = b.com()
        n = int(round(0.03 / b.dt))
        b.step(np.zeros(6), n)
        _, v1 = b.com()
        ctx.expect(abs((v1[2] - v0[2]) + GRAVITY * n * b.dt) <= 0.05,
                   f"after hold_base(False) the CoM's vertical speed changed by {v1[2] - v0[2]:.3f} m/s in "
                   f"{n * b.dt} s; released in the air it must fall freely ({-GRAVITY * n * b.dt:.3f} m/s)")


@_check("backend")
def check_backend_inputs_not_mutated(ctx: CheckContext) -> None:
    """reset() and step() leave the state and torque arrays they get unchanged."""
    with _closing(ctx) as b:
        s = _tilted_flight()
        s0 = _snapshot(s)
        b.reset(s)
        tau = 2.0 * np.asarray(ctx.robot.torque_limits, float)
        tau0 = tau.copy()
        b.step(tau, 3)
        b.apply_base_impulse(np.array([0.0, 1.0, 0.0]))
        ctx.expect(_same(s, s0), "reset() changed the state it was given")
        ctx.expect(np.array_equal(tau, tau0), "step() changed (clamped in place?) the torque array it was given")


@_check("backend", requires=("deterministic",))
def check_backend_deterministic(ctx: CheckContext) -> None:
    """Declared deterministic: the same reset and torques give the same states."""
    out = []
    for _ in range(2):
        with _closing(ctx) as b:
            b.reset(canonical_scenarios().robot_standing)
            b.step(0.1 * np.asarray(ctx.robot.torque_limits), 30)
            out.append((b.get_state(), b.contacts()))
    ctx.expect(_same(out[0], out[1]), "two identical runs differ")


@_check("backend")
def check_backend_bad_input(ctx: CheckContext) -> None:
    """Wrong torques, states or friction raise a flatslip error naming the backend."""
    with _closing(ctx) as b:
        b.reset(canonical_scenarios().robot_flight)
        _expect_error(ctx, "step() with 5 torques", lambda: b.step(np.zeros(5)))
        _expect_error(ctx, "step() with a NaN torque", lambda: b.step(np.array([0, 0, np.nan, 0, 0, 0.0])))
        _expect_error(ctx, "reset() with a dict", lambda: b.reset({"q": np.zeros(6)}))
        _expect_error(ctx, "set_ground_friction(-1)", lambda: b.set_ground_friction(-1.0))


# ---------------------------------------------------------------------------------------------
# estimator
# ---------------------------------------------------------------------------------------------
def _measurements() -> list[tuple[str, Measurement]]:
    """A ballistic flight sampled at 500 Hz (joints still), then a left-stance instant.

    Each measurement carries the ideal sensor readings of that motion too (gyro Rᵀω;
    accelerometer Rᵀ(a − g): zero in the free fall, the foot force over the mass in stance;
    encoders; the controller's expected contact), so sensor-only estimators can be checked.
    """
    from flatslip.core.conventions import quat_to_matrix

    sc = canonical_scenarios()
    s0 = sc.robot_flight
    m = _robot().total_mass
    out = []
    none = ContactReading(np.zeros(2, bool), np.zeros((2, 3)), np.zeros(2))

    def sensors(s: RobotState, specific_force: np.ndarray, expected) -> dict:
        R = quat_to_matrix(s.base_quat)
        return {"imu_gyro": R.T @ s.base_ang_vel, "imu_accel": R.T @ specific_force,
                "joint_pos": np.array(s.q, float), "joint_vel": np.array(s.qd, float),
                "expected_contact": np.array(expected, bool)}

    for k in range(25):
        t = 0.002 * k
        g = np.array([0.0, 0.0, -GRAVITY])
        s = replace(s0, t=t, base_pos=s0.base_pos + s0.base_lin_vel * t + 0.5 * g * t * t,
                    base_lin_vel=s0.base_lin_vel + g * t)
        out.append((f"flight t = {t:.3f} s", Measurement(t, s, none, **sensors(s, np.zeros(3), (False, False)))))
    st = replace(sc.robot_stance, t=0.05)
    f = np.array([[10.0, 0.0, 2.5 * m * GRAVITY], [0.0, 0.0, 0.0]])
    out.append(("left stance", Measurement(0.05, st, ContactReading(np.array([True, False]), f, f[:, 2].copy()),
                                           **sensors(st, f.sum(axis=0) / m, (True, False)))))
    return out


@_check("estimator")
def check_estimator_types(ctx: CheckContext) -> None:
    """update() returns an EstimatedState: time of the measurement, a RobotState, contact (2,) bool."""
    est = _new(ctx)
    ms = _measurements()
    est.reset(ms[0][1])
    for label, m in ms:
        e = ctx.call(f"update({label})", est.update, m)
        ctx.expect(isinstance(e, EstimatedState) and isinstance(e.state, RobotState),
                   f"update() must return an EstimatedState holding a RobotState, got {type(e).__name__}")
        _array(ctx, "EstimatedState", "contact", e.contact, (2,), "b")
        ctx.expect(abs(e.t - m.t) < 1e-12, f"estimate time {e.t} s is not the measurement's {m.t} s")
        _finite(ctx, f"estimate at {label}", e.state)
        ctx.expect(abs(np.linalg.norm(e.state.base_quat) - 1.0) < 1e-6, "the estimated quaternion is not unit")


@_check("estimator")
def check_estimator_tracks_truth(ctx: CheckContext) -> None:
    """On a clean ballistic flight the estimate stays within 1 cm, 0.05 m/s and 0.01 rad of the truth,
    and the contact flags follow clear contact forces (none in flight, 2.5 m g on the left foot)."""
    est = _new(ctx)
    ms = _measurements()
    est.reset(ms[0][1])
    for label, m in ms:
        e = est.update(m)
        # The stance sample is a separate snapshot, not the continuation of the flight: an
        # estimator that integrates (as a real one does) cannot be asked to jump with it, so
        # only its contact flags are checked there.
        if label.startswith("flight"):
            err = _state_error(e.state, m.true_state)
            ctx.expect(err["base_pos"] <= 0.01 and err["base_lin_vel"] <= 0.05 and err["base_quat"] <= 0.01
                       and err["q"] <= 0.01, f"at {label} the estimate is off the truth: {err}")
        want = np.asarray(m.contact.in_contact, bool)
        ctx.expect(np.array_equal(np.asarray(e.contact, bool), want), f"at {label} contact {e.contact}, expected {want}")


@_check("estimator")
def check_estimator_inputs_not_mutated(ctx: CheckContext) -> None:
    """reset() and update() leave the measurement unchanged."""
    est = _new(ctx)
    ms = _measurements()
    snap = _snapshot(ms)
    est.reset(ms[0][1])
    for _, m in ms:
        est.update(m)
    ctx.expect(_same(ms, snap), "update() changed a measurement")


@_check("estimator", requires=("deterministic",))
def check_estimator_deterministic(ctx: CheckContext) -> None:
    """Declared deterministic: fresh estimators give identical estimates on the same measurements."""
    ms = _measurements()
    runs = []
    for _ in range(2):
        est = _new(ctx)
        est.reset(ms[0][1])
        runs.append([est.update(m) for _, m in ms])
    ctx.expect(_same(runs[0], runs[1]), "two fresh estimators differ on the same measurements")


@_check("estimator")
def check_estimator_reads_sensors(ctx: CheckContext) -> None:
    """``reads_sensors`` is a bool; an estimator that declares False (the runner then skips the
    sensor noise for it) gives the same estimates when every sensor reading is perturbed."""
    est = _new(ctx)
    reads = getattr(est, "reads_sensors", True)
    ctx.expect(type(reads) is bool, f"reads_sensors must be True or False, got {reads!r}")
    if reads is not False:
        return  # it reads them: the runner applies the sensor model, nothing to verify here
    rng = np.random.default_rng(5)
    ms = _measurements()

    def perturbed(m: Measurement) -> Measurement:
        return replace(m, **{f: np.asarray(getattr(m, f), float) + rng.normal(size=np.shape(getattr(m, f)))
                             for f in ("imu_gyro", "imu_accel", "joint_pos", "joint_vel")})

    runs = []
    for stream in (ms, [(label, perturbed(m)) for label, m in ms]):
        est = _new(ctx)
        est.reset(stream[0][1])
        runs.append([ctx.call(f"update({label})", est.update, m) for label, m in stream])
    ctx.expect(_same(runs[0], runs[1]), "declares reads_sensors = False, but its estimates change with the sensor "
                                        "readings (imu_gyro, imu_accel, joint_pos, joint_vel): declare True")


@_check("estimator")
def check_estimator_bad_input(ctx: CheckContext) -> None:
    """A measurement that is not a Measurement raises a flatslip error naming the estimator."""
    est = _new(ctx)
    ms = _measurements()
    est.reset(ms[0][1])
    _expect_error(ctx, "update() with a dict", lambda: est.update({"t": 0.0}))


#: Check names per kind (closed-loop runs are ``check_closed_loop[<backend>]``).
CHECKS: dict[str, tuple[str, ...]] = {k: tuple(c.name for c in checks_for(k)) for k in KINDS}

__all__ = [
    "CAPABILITIES", "CHECKS", "CanonicalScenarios", "Check", "CheckResult", "ConformanceError", "FRICTION_MU",
    "SMOKE_DURATION", "Subject", "canonical_mpc_problems", "canonical_scenarios", "check_component",
    "checks_for", "generate_checks", "installed_backends", "parametrize_with_checks", "resolve", "run_check",
]
