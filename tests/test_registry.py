"""The plugin registry: discovery, errors that list the valid names, duplicate and broken plugins."""

from __future__ import annotations

import json
import subprocess
import sys
import types

import pytest

from flatslip.core.errors import (
    DuplicateComponentError,
    FlatslipWarning,
    InvalidInputError,
    UnknownComponentError,
    UnknownOptionError,
)
from flatslip.core.hookspecs import hookimpl
from flatslip.core.registry import DISABLE_AUTOLOAD_ENV, Registry

REFERENCE = {
    ("backend", "mujoco"),
    ("backend", "pybullet"),
    ("estimator", "ground_truth"),
    ("estimator", "kinematic_kf"),
    ("estimator", "leg_kinematics"),
    ("stance_planner", "flat_slip"),
    ("foothold_planner", "flat_slip_value"),
    ("foothold_planner", "raibert"),
    ("mpc", "srb_convex"),
    ("wbc", "tsc_qp"),
    ("wbc", "placo_dynamics"),
}


def _plugin(name: str, *components):
    module = types.ModuleType(name)

    @hookimpl
    def flatslip_register_components(register):
        for kind, comp_name, factory in components:
            register(kind, comp_name, factory)

    module.flatslip_register_components = flatslip_register_components
    return module


class Dummy:
    """A dummy estimator."""

    def __init__(self, robot=None, gain: float = 1.0):
        self.robot = robot
        self.gain = gain


def test_reference_plugins_register_through_entry_points():
    reg = Registry(autoload=True)
    found = {(c.kind, c.name) for c in reg.components()}
    assert REFERENCE <= found, f"missing: {REFERENCE - found}"
    for c in reg.components():
        if (c.kind, c.name) in REFERENCE:
            assert c.distribution == "flatslip"
            assert c.version


def test_unknown_name_lists_available_names():
    reg = Registry(autoload=False)
    reg.register_plugin(_plugin("p", ("estimator", "a", Dummy), ("estimator", "b", Dummy)), distribution="pkg")
    with pytest.raises(UnknownComponentError) as err:
        reg.get("estimator", "c")
    msg = str(err.value)
    assert "'c'" in msg and "a, b" in msg


def test_unknown_kind_is_rejected():
    reg = Registry(autoload=False)
    with pytest.raises(InvalidInputError, match="valid kinds"):
        reg.get("planner", "x")


def test_duplicate_names_name_both_distributions():
    # Two plugins: a warning naming both, the first is used, the second is listed as shadowed.
    reg = Registry(autoload=False)
    reg.register_plugin(_plugin("p1", ("estimator", "same", Dummy)), distribution="dist-one")
    with pytest.warns(FlatslipWarning) as rec:
        reg.register_plugin(_plugin("p2", ("estimator", "same", Dummy)), distribution="dist-two")
    msg = str(rec[0].message)
    assert "dist-one" in msg and "dist-two" in msg and "using the one from 'dist-one'" in msg
    assert reg.get("estimator", "same").distribution == "dist-one"
    assert [(c.name, c.distribution) for c in reg.shadowed] == [("same", "dist-two")]
    # Registered directly (no plugin), a duplicate is still an error.
    with pytest.raises(DuplicateComponentError) as err:
        reg.add("estimator", "same", Dummy, distribution="dist-three")
    assert "dist-one" in str(err.value) and "dist-three" in str(err.value)


def test_misspelled_hook_is_an_error():
    import pluggy

    module = types.ModuleType("typo")

    @hookimpl
    def flatslip_register_component(register):  # missing "s"
        pass

    module.flatslip_register_component = flatslip_register_component
    reg = Registry(autoload=False)
    with pytest.raises(pluggy.PluginValidationError, match="unknown hook"):
        reg.register_plugin(module)


def test_create_offers_context_but_refuses_unknown_options():
    """The stack's context (here a stance planner) goes only to factories that take it; a user
    option the factory does not take is bad input naming the accepted ones, with a near miss."""
    reg = Registry(autoload=False)
    reg.add("estimator", "d", Dummy)
    comp = reg.create("estimator", "d", robot="R", context={"stance_planner": object()}, gain=2.0)
    assert comp.robot == "R" and comp.gain == 2.0 and comp.name == "d"
    with pytest.raises(UnknownOptionError, match=r"no option 'gian' \(did you mean 'gain'\?\); accepted options: gain"):
        reg.create("estimator", "d", robot="R", gian=2.0)
    assert reg.accepted_options("estimator", "d") == ["gain"]


def test_unknown_option_of_a_kwargs_plugin_is_refused_by_the_plugin():
    from flatslip.core.registry import get_registry
    from flatslip.models import load_robot

    with pytest.raises(UnknownOptionError, match=r"'com_kpp' \(did you mean 'com_kp'\?\); accepted options: .*com_kp"):
        get_registry().create("wbc", "tsc_qp", load_robot(), com_kpp=1.0)


def test_broken_plugin_warns_with_its_distribution_and_others_load(tmp_path, monkeypatch):
    # A real installed distribution with a broken entry point: a .dist-info folder on sys.path.
    dist = tmp_path / "broken_plugin-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[flatslip]\nbroken = broken_plugin_module_that_does_not_exist\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(FlatslipWarning, match="broken-plugin"):
        reg = Registry(autoload=True)
    assert ("estimator", "ground_truth") in {(c.kind, c.name) for c in reg.components()}


def test_autoload_can_be_disabled(monkeypatch):
    monkeypatch.setenv(DISABLE_AUTOLOAD_ENV, "1")
    assert Registry().components() == []


def test_plugins_json_cli():
    out = subprocess.run(
        [sys.executable, "-P", "-m", "flatslip.core.cli", "plugins", "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    rows = json.loads(out)
    assert rows and all(set(r) == {"kind", "name", "distribution", "version"} for r in rows)
    found = {(r["kind"], r["name"]) for r in rows}
    assert REFERENCE <= found, f"missing: {REFERENCE - found}"
