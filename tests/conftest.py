"""The suite's scheduling on several cores, and closed-loop runs shared between the tests that judge them.

``pytest -n auto`` (pytest-xdist; ``pyproject.toml`` adds ``--dist loadgroup
--no-loadscope-reorder``) hands tests to the workers one work unit at a time, in collection
order. :data:`SLOW_FIRST` puts the longest tests at the front, so that they start first and the
short ones fill the cores around them: without it, one of the 10-20 s closed-loop tests
collected last would run alone while the other core idles.

:func:`closed_loop` runs a built-in scenario once per test process and hands every caller its
own copy; tests that judge the same run carry ``xdist_group`` marks with the run's name (see
:func:`shared_run`) so that they land in the same worker and the run is made once.
"""

from __future__ import annotations

import copy
import functools

import pytest

#: Test-id prefixes of the slowest tests, slowest first (measured with ``pytest -n 2
#: --durations=80`` on the 2-core development machine, 17 Dec 2026: 20-220 s each on a loaded
#: machine). Tests not listed keep their collection order after these.
SLOW_FIRST: tuple[str, ...] = (
    "tests/test_kinematic_kf.py::test_closed_loop_on_estimated_states",
    "tests/test_terrain.py::test_terrain_is_crossed",
    "tests/test_closed_loop.py::test_scenario_passes_its_criteria[",
    "tests/test_sweep.py",
    "tests/test_cli_new_plugin.py",
    "tests/test_compare.py",
    "tests/test_srb_loop.py::test_fixed_speed_20s",
    "tests/test_envelope.py::test_ramp_to_1_5",
    "tests/test_leg_kinematics.py::test_fixed_speed_passes_with_leg_kinematics",
    "tests/test_closed_loop.py::test_alternative_plugins_run_the_robot",
    "tests/test_envelope.py",
    "tests/test_example_plugin.py",
    "tests/test_closed_loop.py",
    "tests/test_locomotion.py::test_a_normal_fixed_speed_run",
    "tests/test_srb_loop.py",
    "tests/test_leg_kinematics.py",
    "tests/test_hopping.py",
    "tests/test_cli_run.py",
    "tests/test_conformance.py",
    "tests/test_cli_misc.py",
    "tests/test_drake_backend.py",
    "tests/test_packaging.py",
    "tests/test_faults.py",
    "tests/test_replay.py",
    "tests/test_bench.py",
)

#: Modules whose module-scoped fixtures run the robot or a sweep for tens of seconds: all their
#: tests go to one worker (an ``xdist_group``), so that the fixture runs once, not once per worker.
ONE_WORKER_MODULES: tuple[str, ...] = ("tests/test_sweep.py", "tests/test_compare.py", "tests/test_hopping.py",
                                       "tests/test_example_plugin.py", "tests/test_bench.py")


def _rank(nodeid: str) -> int:
    for i, prefix in enumerate(SLOW_FIRST):
        if nodeid.startswith(prefix):
            return i
    return len(SLOW_FIRST)


def pytest_collection_modifyitems(session, config, items):
    # A stable sort: within a rank the collection order (and so the parametrisation order) stays.
    items.sort(key=lambda item: _rank(item.nodeid))
    for item in items:
        module = item.nodeid.split("::", 1)[0]
        if module in ONE_WORKER_MODULES:
            item.add_marker(pytest.mark.xdist_group(module.rsplit("/", 1)[-1].removesuffix(".py")))


@functools.cache
def _run(scenario: str, backend: str, names: tuple, overrides: tuple):
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.session import run_scenario

    sc = load_scenario(scenario)
    if overrides:
        sc = sc.with_overrides(**dict(overrides))
    return sc, run_scenario(sc, {"backend": backend, **dict(names)}, plots=False)


def closed_loop(scenario: str, backend: str, names: dict | None = None, **overrides):
    """``(scenario, (status, metrics, log))`` of ``run_scenario`` on the built-in ``scenario``
    (with ``overrides`` for :meth:`Scenario.with_overrides`) and the stack ``names``, run once per
    test process: each caller gets its own copy of the metrics and the log arrays."""
    sc, (status, metrics, log) = _run(scenario, backend, tuple(sorted((names or {}).items())),
                                      tuple(sorted(overrides.items())))
    return sc, (status, copy.deepcopy(metrics), {k: v.copy() for k, v in log.items()})


def shared_run(scenario: str, backend: str):
    """The ``xdist_group`` mark of the tests that judge the run of ``scenario`` on ``backend``."""
    return pytest.mark.xdist_group(f"run-{scenario}-{backend}")
