"""Tests of the capture-point planner: flatslip's conformance kit plus the planner's own claim.

Run after installing the plugin (``pip install -e examples/flatslip-capture-point``)::

    pytest examples/flatslip-capture-point/tests
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from flatslip_capture_point import planner as planner_module
from flatslip_capture_point.planner import CapturePointPlanner
from scipy.integrate import solve_ivp

from flatslip.core.conformance import parametrize_with_checks
from flatslip.core.registry import Registry
from flatslip.core.types import GaitCommand
from flatslip.models import load_robot


# The whole kit, closed-loop run on MuJoCo included (`flatslip check capture_point` also runs
# it on every installed backend).
@parametrize_with_checks([CapturePointPlanner], backends=["mujoco"], smoke_marks=[pytest.mark.slow])
def test_conformance(component, check):
    check(component)


def test_registers_through_its_hook():
    registry = Registry(autoload=False)
    registry.register_plugin(planner_module, distribution="flatslip-capture-point", version="0.1.0")
    info = registry.get("foothold_planner", "capture_point")
    assert info.factory is CapturePointPlanner
    assert info.distribution == "flatslip-capture-point"
    assert isinstance(registry.create("foothold_planner", "capture_point", load_robot()), CapturePointPlanner)


@pytest.mark.parametrize("speed", [0.4, 0.6, 0.8])
def test_dcm_lands_on_its_target_at_liftoff(speed):
    """The claim the rule is built on, checked by integrating the LIP independently: with the
    foot at the planned lead, the DCM at the end of the nominal stance sits b = v (T_s/2 + 1/ω)
    ahead of the foot, whatever the touchdown speed."""
    robot = load_robot()
    planner = CapturePointPlanner(robot)
    command = GaitCommand(speed=0.6, apex_height=0.41)
    t_s, _ = planner._nominal(command)
    w = planner.omega
    lead = planner.sagittal_lead(speed, command)  # foot ahead of the CoM at touchdown, m

    def lip(t, y):
        return [y[1], w * w * (y[0] - lead)]

    end = solve_ivp(lip, (0.0, t_s), [0.0, speed], rtol=1e-10, atol=1e-12).y[:, -1]
    dcm_offset = end[0] + end[1] / w - lead
    assert dcm_offset == pytest.approx(command.speed * (0.5 * t_s + 1.0 / w), abs=1e-6)


def test_lateral_rule_recovers_the_line():
    """Laterally the DCM target is k_line of the way back to the running line: after a stance
    on the LIP (solve_ivp) the DCM is closer to the line than at touchdown."""
    robot = load_robot()
    planner = CapturePointPlanner(robot)
    command = GaitCommand(speed=0.6, apex_height=0.41)
    t_s, _ = planner._nominal(command)
    w = planner.omega
    y_td, vy = 0.05, 0.1  # 5 cm left of the line, drifting further left
    foot = y_td + planner.lateral_offset(y_td, vy, 0.0, command)
    end = solve_ivp(lambda t, y: [y[1], w * w * (y[0] - foot)], (0.0, t_s), [y_td, vy], rtol=1e-10).y[:, -1]
    dcm_end = end[0] + end[1] / w
    assert abs(dcm_end) < abs(y_td + vy / w)
    assert dcm_end - foot == pytest.approx(planner.line_gain * (0.0 - y_td), abs=1e-6)


def test_bad_options_are_named():
    with pytest.raises(Exception, match="capture_point: line_gain"):
        CapturePointPlanner(load_robot(), line_gain=2.0)
    with pytest.raises(Exception, match="capture_point: max_angle"):
        CapturePointPlanner(load_robot(), max_angle=math.pi)


def test_omega_from_the_robot():
    robot = load_robot()
    z0 = robot.nominal_com_height
    assert CapturePointPlanner(robot).omega == pytest.approx(np.sqrt(9.81 / z0))
