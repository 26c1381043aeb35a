"""Loading plugins and looking components up by layer kind and name.

The reference stack registers through the ``flatslip`` entry-point group exactly as
a third-party distribution would. Set ``FLATSLIP_DISABLE_PLUGIN_AUTOLOAD=1`` to skip
entry-point loading (tests use it to stay isolated from whatever is installed), or
``FLATSLIP_LOAD_PLUGINS=dist1,dist2`` to load only the named distributions.
"""

from __future__ import annotations

import inspect
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module, metadata
from types import ModuleType
from typing import Any

import pluggy

from flatslip.core import hookspecs
from flatslip.core.errors import (
    DuplicateComponentError,
    FlatslipWarning,
    InvalidInputError,
    UnknownComponentError,
    UnknownOptionError,
    did_you_mean,
)
from flatslip.core.interfaces import KINDS

ENTRY_POINT_GROUP = "flatslip"
DISABLE_AUTOLOAD_ENV = "FLATSLIP_DISABLE_PLUGIN_AUTOLOAD"
LOAD_ONLY_ENV = "FLATSLIP_LOAD_PLUGINS"


@dataclass(frozen=True)
class ComponentInfo:
    """A registered component.

    Attributes:
        kind: Layer kind.
        name: Component name, unique within its kind.
        factory: ``factory(robot, **options)`` builds the component.
        distribution: Name of the distribution that registered it (``None`` if registered
            programmatically).
        version: That distribution's version.
        description: One line for listings.
    """

    kind: str
    name: str
    factory: Callable[..., Any]
    distribution: str | None
    version: str | None
    description: str = ""

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly view used by ``flatslip plugins --json``."""
        return {
            "kind": self.kind,
            "name": self.name,
            "distribution": self.distribution,
            "version": self.version,
            "description": self.description,
        }


class Registry:
    """Components by (kind, name), loaded from pluggy plugins.

    Args:
        autoload: Load the ``flatslip`` entry points. ``None`` (default) loads them unless
            the environment variable ``FLATSLIP_DISABLE_PLUGIN_AUTOLOAD`` is set.
    """

    def __init__(self, autoload: bool | None = None):
        self.pm = pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)
        self._components: dict[tuple[str, str], ComponentInfo] = {}
        #: Registrations of a (kind, name) already taken by another plugin: not used, listed by
        #: ``flatslip plugins`` so that the clash can be seen and fixed.
        self.shadowed: list[ComponentInfo] = []
        self._plugin_dist: dict[int, tuple[str | None, str | None]] = {}
        if autoload is None:
            autoload = not os.environ.get(DISABLE_AUTOLOAD_ENV)
        if autoload:
            self.load_entry_points()
        self.pm.check_pending()

    # -- loading ---------------------------------------------------------------------------
    def load_entry_points(self) -> None:
        """Import every module of the ``flatslip`` entry-point group and register it.

        A module that fails to import produces a :class:`FlatslipWarning` naming its
        distribution; the others still load.
        """
        only = os.environ.get(LOAD_ONLY_ENV)
        allowed = {s.strip() for s in only.split(",") if s.strip()} if only else None
        for ep in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            dist = ep.dist.name if ep.dist is not None else None
            version = ep.dist.version if ep.dist is not None else None
            if allowed is not None and dist not in allowed:
                continue
            try:
                plugin = ep.load()
            except Exception as exc:  # noqa: BLE001 - any import failure must not stop the others
                warnings.warn(
                    f"flatslip plugin {ep.name!r} from distribution {dist!r} failed to load "
                    f"({type(exc).__name__}: {exc}); its components are unavailable",
                    FlatslipWarning,
                    stacklevel=2,
                )
                continue
            self.register_plugin(plugin, name=f"{dist}:{ep.name}", distribution=dist, version=version)

    def register_plugin(
        self,
        plugin: ModuleType | object,
        name: str | None = None,
        distribution: str | None = None,
        version: str | None = None,
    ) -> None:
        """Register a plugin object (usually a module with hook implementations) and collect
        its components. Use this in tests or notebooks to add a plugin without installing it.
        """
        if isinstance(plugin, str):
            plugin = import_module(plugin)
        if self.pm.is_registered(plugin):
            return
        self.pm.register(plugin, name=name)
        self.pm.check_pending()
        caller = self.pm.subset_hook_caller("flatslip_register_components", remove_plugins=[
            p for p in self.pm.get_plugins() if p is not plugin
        ])

        def register(kind: str, name: str, factory: Callable[..., Any], description: str = "") -> None:
            # A clash between installed distributions must not make every command fail (then even
            # `flatslip plugins`, which shows it, could not run): the first registration is used
            # (entry points load in name order), the other is kept in `shadowed` and warned about.
            try:
                self.add(kind, name, factory, distribution=distribution, version=version, description=description)
            except DuplicateComponentError as exc:
                warnings.warn(f"{exc}; using the one from {self._components[(kind, name)].distribution!r}",
                              FlatslipWarning, stacklevel=2)
                self.shadowed.append(ComponentInfo(kind, name, factory, distribution, version, description))

        caller(register=register)

    def add(
        self,
        kind: str,
        name: str,
        factory: Callable[..., Any],
        distribution: str | None = None,
        version: str | None = None,
        description: str = "",
    ) -> None:
        """Register one component directly."""
        if kind not in KINDS:
            raise InvalidInputError(f"unknown layer kind {kind!r} for component {name!r}; valid kinds: {', '.join(KINDS)}")
        if not callable(factory):
            raise InvalidInputError(f"factory of {kind} {name!r} must be callable, got {factory!r}")
        key = (kind, name)
        if key in self._components:
            other = self._components[key]
            raise DuplicateComponentError(
                f"{kind} {name!r} is registered twice: by distribution {other.distribution!r} "
                f"and by distribution {distribution!r}; uninstall one of them"
            )
        if not description:
            doc = inspect.getdoc(factory) or ""
            description = doc.splitlines()[0] if doc else ""
        self._components[key] = ComponentInfo(kind, name, factory, distribution, version, description)

    # -- lookup ----------------------------------------------------------------------------
    def components(self, kind: str | None = None) -> list[ComponentInfo]:
        """All registered components, optionally of one kind, sorted by (kind, name)."""
        if kind is not None and kind not in KINDS:
            raise InvalidInputError(f"unknown layer kind {kind!r}{did_you_mean(kind, KINDS)}; "
                                    f"valid kinds: {', '.join(KINDS)}")
        items = [c for c in self._components.values() if kind is None or c.kind == kind]
        return sorted(items, key=lambda c: (KINDS.index(c.kind), c.name))

    def names(self, kind: str) -> list[str]:
        """Registered names of one kind."""
        return [c.name for c in self.components(kind)]

    def get(self, kind: str, name: str) -> ComponentInfo:
        """The component ``name`` of ``kind``; raises :class:`UnknownComponentError` listing
        the available names."""
        if kind not in KINDS:
            raise InvalidInputError(f"unknown layer kind {kind!r}{did_you_mean(kind, KINDS)}; "
                                    f"valid kinds: {', '.join(KINDS)}")
        try:
            return self._components[(kind, name)]
        except KeyError:
            names = self.names(kind)
            raise UnknownComponentError(
                f"no {kind} named {name!r}{did_you_mean(name, names)}; available {kind} components: "
                f"{', '.join(names) or 'none'}{self._filter_note()}"
            ) from None

    def _filter_note(self) -> str:
        only = os.environ.get(LOAD_ONLY_ENV)
        return f" ({LOAD_ONLY_ENV}={only} loads only those distributions)" if only else ""

    def create(self, kind: str, name: str, robot=None, context: dict[str, Any] | None = None,
               **options: Any):
        """Build component ``name`` of ``kind`` with ``factory(robot, **context, **options)``.

        Args:
            kind: Layer kind, one of :data:`~flatslip.core.interfaces.KINDS`.
            name: Registered component name.
            robot: The shared :class:`~flatslip.core.robot.RobotModel` (or None).
            context: What the stack offers every component of this kind (for example the
                stance planner, to a foothold planner); entries the factory does not accept are
                left out, so one stack serves plugins that need more or less of it.
            **options: The user's settings of the component. Every one must be accepted by
                the factory: a misspelt option is bad input, never silently ignored.

        Raises:
            UnknownComponentError: No such component.
            UnknownOptionError: An option the factory does not accept; the message names the
                accepted options and a near miss.
        """
        info = self.get(kind, name)
        check_options(info, options)
        offered = {k: v for k, v in (context or {}).items() if k not in options}
        component = info.factory(robot, **_accepted_options(info.factory, offered), **options)
        try:
            component.name = name
        except AttributeError:
            pass
        return component

    def accepted_options(self, kind: str, name: str) -> list[str] | None:
        """The option names component ``name`` of ``kind`` accepts (``None``: any, its factory
        takes ``**kwargs``)."""
        return accepted_option_names(self.get(kind, name).factory)


def accepted_option_names(factory: Callable[..., Any]) -> list[str] | None:
    """Keyword options ``factory(robot, **options)`` accepts, in signature order; ``None`` when
    it takes ``**kwargs`` or has no inspectable signature."""
    try:
        params = list(inspect.signature(factory).parameters.values())
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    keyword = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return [p.name for p in params[1:] if p.kind in keyword]


def check_options(info: ComponentInfo, options: dict[str, Any]) -> None:
    """Raise :class:`UnknownOptionError` for any option ``info``'s factory does not accept, or
    :class:`InvalidInputError` for a value whose type does not match the option's default
    (:func:`check_option_values`)."""
    accepted = accepted_option_names(info.factory)
    if accepted is None:
        return
    unknown = [k for k in options if k not in accepted]
    if unknown:
        key = unknown[0]
        raise UnknownOptionError(
            f"{info.kind} {info.name!r} has no option {key!r}{did_you_mean(key, accepted)}; "
            f"accepted options: {', '.join(accepted) or 'none'}")
    try:
        params = inspect.signature(info.factory).parameters
    except (TypeError, ValueError):
        return
    accepted_set = set(accepted)  # not the robot (the first parameter)
    defaults = {k: p.default for k, p in params.items()
                if k in accepted_set and p.default is not inspect.Parameter.empty}
    check_option_values(f"{info.kind} {info.name!r}", options, defaults)


def check_option_values(owner: str, options: dict[str, Any], defaults: dict[str, Any]) -> None:
    """Raise :class:`InvalidInputError` when an option's value has another type than its default.

    Only defaults of a plain type are checked (bool, int, float, str; an int is a valid float,
    a bool is no number); options without a default or with a None default take anything, and a
    None value is left to the component. A
    component whose factory takes ``**options`` calls this itself with its own defaults.

    Args:
        owner: ``"wbc 'tsc_qp'"``, for the message.
        options: The user's options.
        defaults: Option name -> default value.
    """
    def kind_of(v):
        if isinstance(v, bool):
            return bool
        if isinstance(v, (int, float)):
            return float if isinstance(v, float) else int
        return type(v) if isinstance(v, str) else None

    for key, value in options.items():
        want = kind_of(defaults.get(key))
        if want is None or value is None:  # None: the component decides (often "its default")
            continue
        got = kind_of(value)
        ok = got is want or (want is float and got is int)
        if not ok:
            shown = ", ".join(f"{k} ({type(v).__name__}, default {v!r})" if kind_of(v) is not None else k
                              for k, v in defaults.items())
            raise InvalidInputError(
                f"{owner}: option {key!r} must be a {want.__name__}, got {value!r} ({type(value).__name__}); "
                f"accepted options: {shown}")


def _accepted_options(factory: Callable[..., Any], options: dict[str, Any]) -> dict[str, Any]:
    accepted = accepted_option_names(factory)
    if accepted is None:
        return options
    return {k: v for k, v in options.items() if k in accepted}


_default: Registry | None = None


def get_registry(reload: bool = False) -> Registry:
    """The process-wide registry, loaded on first use."""
    global _default
    if _default is None or reload:
        _default = Registry()
    return _default
