"""pluggy hook specifications of flatslip.

Hooks are for discovery and configuration only; the control loop never calls them.
Each plugin module (one per component) implements :func:`flatslip_register_components`
and is listed in the ``flatslip`` entry-point group of its distribution.
"""

from __future__ import annotations

from collections.abc import Callable

import pluggy

PROJECT = "flatslip"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def flatslip_register_components(register: Callable[..., None]) -> None:
    """Register the components this plugin provides.

    Called once when the registry loads plugins. Call
    ``register(kind, name, factory, description="")`` once per component, where
    ``kind`` is one of ``stance_planner``, ``foothold_planner``, ``mpc``, ``wbc``,
    ``backend``, ``estimator``, ``terrain`` and ``factory(robot, **options)`` builds the
    component.
    """


@hookspec
def flatslip_register_scenarios(register: Callable[..., None]) -> None:
    """Register named scenarios: ``register(scenario)`` with a
    :class:`flatslip.core.runtime.scenarios.Scenario`. Called once when scenarios are listed."""
