"""flatslip's public Python API: build a stack from component names and options, and run a
scenario to get its metrics and log.

This is the supported way to drive flatslip from Python; ``flatslip run`` and every tool
(compare, sweep, bench, the conformance kit) are thin layers over it::

    from flatslip.core import api

    robot = api.load_robot()                          # the shipped point_biped
    scenario = api.load_scenario("push-lateral")      # a built-in name or a TOML file
    status, metrics, log = api.run_scenario(
        scenario,
        names={"wbc": "placo_dynamics"},              # kind -> component name
        options={"wbc": {"com_kp": 80.0}},            # kind -> {option: value}
        out="runs/example",                           # or None to write nothing
    )

``status`` is the exit status of ``flatslip run`` (:data:`EXIT_STATUS`), ``metrics`` the
content of metrics.json and ``log`` the arrays of log.npz (:mod:`flatslip.core.runtime.runner`,
"Log arrays"). :func:`build_stack` builds the components alone, for a loop of your own.

Wrapping a reference plugin: build it through the registry
(``get_registry().create(kind, name, robot, **options)`` or :func:`build_stack`) and delegate to
it; subclassing the reference classes is not part of the supported API.
"""

from __future__ import annotations

from flatslip.core.registry import Registry, get_registry
from flatslip.core.runtime.runner import Perturbations, Push, RunResult, simulate
from flatslip.core.runtime.scenarios import Scenario, list_scenarios, load_scenario
from flatslip.core.runtime.session import (
    DEFAULTS,
    EXIT_STATUS,
    build_stack,
    initial_state,
    run_scenario,
)
from flatslip.core.runtime.session import load_model as load_robot

__all__ = [
    "DEFAULTS",
    "EXIT_STATUS",
    "Perturbations",
    "Push",
    "Registry",
    "RunResult",
    "Scenario",
    "build_stack",
    "get_registry",
    "initial_state",
    "list_scenarios",
    "load_robot",
    "load_scenario",
    "run_scenario",
    "simulate",
]
