"""The conformance kit on flatslip's own components, and the kit's own tests.

1. Every registered component (the reference plugins and whatever else is installed) runs the
   whole kit, closed-loop smoke run on MuJoCo included; one component also runs the closed
   loop on PyBullet. Known deviations of the reference plugins are data below, each with its
   reason; they are strict xfails, so a fixed deviation fails until its entry is removed.
2. The kit can fail: deliberately broken variants of the reference components must fail
   exactly the checks that guard the property they break.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from flatslip.core import conformance as K
from flatslip.core.conformance import check_component, parametrize_with_checks
from flatslip.core.errors import InvalidInputError
from flatslip.core.registry import Registry, get_registry
from flatslip.models import load_robot

#: Known deviations of the reference plugins, as data: {"kind:name": {check: reason}}.
KNOWN_DEVIATIONS: dict[str, dict[str, str]] = {}

# Everything installed, whatever FLATSLIP_DISABLE_PLUGIN_AUTOLOAD says.
REGISTRY = Registry(autoload=True)
ALL_COMPONENTS = [f"{c.kind}:{c.name}" for c in REGISTRY.components()]


@pytest.fixture(autouse=True, scope="module")
def _installed_registry():
    """The kit (and flatslip check) look names up in the process-wide registry: make it REGISTRY."""
    import flatslip.core.registry as R

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(R, "_default", REGISTRY)
        yield


@parametrize_with_checks(ALL_COMPONENTS, backends=["mujoco"], known_deviations=KNOWN_DEVIATIONS,
                         smoke_marks=[pytest.mark.slow], registry=REGISTRY)
def test_registered_component_conforms(component, check):
    check(component)


@parametrize_with_checks(["wbc:tsc_qp"], backends=["pybullet"], select=["check_closed_loop"],
                         smoke_marks=[pytest.mark.slow], registry=REGISTRY)
def test_closed_loop_on_pybullet(component, check):
    check(component)


def test_reference_stack_is_covered():
    expected = {"stance_planner:flat_slip", "foothold_planner:flat_slip_value", "foothold_planner:raibert",
                "mpc:srb_convex", "wbc:tsc_qp", "wbc:placo_dynamics", "estimator:ground_truth",
                "backend:mujoco", "backend:pybullet"}
    assert expected <= set(ALL_COMPONENTS)
    for label, deviations in KNOWN_DEVIATIONS.items():
        kind = label.split(":")[0]
        assert set(deviations) <= set(K.CHECKS[kind]), f"{label}: a known deviation names no check"


# ---------------------------------------------------------------------------------------------
# the canonical scenarios are what they claim
# ---------------------------------------------------------------------------------------------
def test_canonical_scenarios():
    from flatslip.core.numerics.robot_dynamics import RobotDynamics
    from flatslip.core.numerics.slip import SlipParams

    sc = K.canonical_scenarios()
    robot = load_robot()
    l0 = SlipParams.from_robot(robot).rest_length
    assert np.hypot(sc.touchdown.x, sc.touchdown.z) == pytest.approx(l0, abs=1e-6)  # touchdown at rest length
    assert sc.touchdown.x < 0 < sc.touchdown.xd and sc.touchdown.zd < 0
    assert sc.flight.com_pos[2] == pytest.approx(sc.command.apex_height, abs=1e-9)
    assert sc.push.com_vel[1] == pytest.approx(sc.push_impulse[1] / robot.total_mass)
    dyn = RobotDynamics(robot)
    dyn.update(sc.robot_stance)
    assert dyn.contact_point[0, 2] == pytest.approx(0.0, abs=1e-9)  # left foot on the ground
    assert dyn.contact_point[1, 2] > 0.03  # right foot clear
    v_contact = dyn.J_contact[0] @ dyn.v_pin
    assert np.abs(v_contact).max() < 1e-9  # the stance foot's contact point does not slide
    dyn.update(sc.robot_standing)
    assert np.abs(dyn.contact_point[:, 2]).max() < 1e-9
    dyn.update(sc.robot_flight)
    assert dyn.com[2] == pytest.approx(sc.command.apex_height, abs=1e-9)


# ---------------------------------------------------------------------------------------------
# the kit can fail: broken variants of the reference components
# ---------------------------------------------------------------------------------------------
from flatslip.backends.mujoco_backend import MujocoBackend  # noqa: E402
from flatslip.plugins.estimators.ground_truth import GroundTruthEstimator  # noqa: E402
from flatslip.plugins.mpc.srb_convex import SRBConvexMPC  # noqa: E402
from flatslip.plugins.planners.flat_slip import FlatSlipPlanner  # noqa: E402
from flatslip.plugins.planners.raibert import RaibertPlanner  # noqa: E402
from flatslip.plugins.wbc.tsc_qp import TaskSpaceQP  # noqa: E402


class UnclippedWBC(TaskSpaceQP):
    """Scales its torques past the limits."""

    def compute(self, state, command):
        out = super().compute(state, command)
        return replace(out, tau=out.tau * 0 + np.asarray(self.robot.torque_limits) * 1.5)


class WrongSignWBC(TaskSpaceQP):
    """The paper's printed feedback sign: references mirrored about the current state."""

    def compute(self, state, command):
        from flatslip.plugins.wbc.tsc_qp import check_command, check_state

        check_command(command, "WrongSignWBC", full=True)
        check_state(state, "WrongSignWBC")
        self.dyn.update(state)
        feet = self.dyn.contact_point.copy()
        com = self.dyn.com.copy()
        return super().compute(state, replace(command, foot_pos=2 * feet - command.foot_pos,
                                              com_pos=2 * com - command.com_pos))


class LazyWBC(TaskSpaceQP):
    """Zero torques: the robot collapses."""

    def compute(self, state, command):
        return replace(super().compute(state, command), tau=np.zeros(6))


class CentreFootholds(RaibertPlanner):
    """Returns the foot sphere's centre (2 cm up) instead of the ground contact point."""

    def foothold(self, state, command, foot, **kw):
        fh = super().foothold(state, command, foot, **kw)
        return replace(fh, position=fh.position + np.array([0.0, 0.0, 0.02]))


class MutatingPlanner(RaibertPlanner):
    """Writes into the state it is given."""

    def foothold(self, state, command, foot, **kw):
        fh = super().foothold(state, command, foot, **kw)
        state.com_pos[0] += 1e-3
        return fh


class BackwardPlanner(RaibertPlanner):
    """Steps shorter when faster: no speed regulation."""

    def foothold(self, state, command, foot, **kw):
        mirrored = replace(state, com_vel=state.com_vel * np.array([-1.0, 1.0, 1.0]) + np.array([2 * command.speed, 0, 0]))
        return super().foothold(mirrored, command, foot, **kw)


class UncheckedPlanner(RaibertPlanner):
    """No input validation: bad input surfaces as whatever numpy raises."""

    def foothold(self, state, command, foot, **kw):
        return super().foothold(state, command, min(int(foot), 1), **kw)


class ForcePerKgPlanner(FlatSlipPlanner):
    """Reports the ground force per kg (m/s²) instead of N."""

    def plan(self, touchdown, command):
        p = super().plan(touchdown, command)
        return replace(p, force=p.force / self.params.mass)


class MillisecondStancePlanner(FlatSlipPlanner):
    """Declares its nominal stance time in ms instead of s."""

    def nominal_stance_time(self, command):
        return 1e3 * super().nominal_stance_time(command)


class ShiftedBatchPlanner(FlatSlipPlanner):
    """Samples a batch of times 1 mm off what evaluate() gives at the same times (flat_slip's
    evaluate() is evaluate_many() at one time, so only batches are shifted)."""

    def evaluate_many(self, plan, times):
        pos, vel, acc = super().evaluate_many(plan, times)
        return (pos + 1e-3 if len(pos) > 1 else pos), vel, acc


class PositionalOnlyFootholds(RaibertPlanner):
    """foothold() without the keywords the stack passes in stance."""

    def foothold(self, state, command, foot):
        return super().foothold(state, command, foot)


class SwingForceMPC(SRBConvexMPC):
    """Puts a force on the swing foot."""

    def solve(self, problem):
        sol = super().solve(problem)
        f = sol.forces.copy()
        f[~np.asarray(problem.contact, bool)] = [0.0, 0.0, 5.0]
        return replace(sol, forces=f)


class InflatedForceMPC(SRBConvexMPC):
    """Reports 30 % more force than its prediction used."""

    def solve(self, problem):
        sol = super().solve(problem)
        return replace(sol, forces=sol.forces * 1.3)


class LocalVelocityBackend(MujocoBackend):
    """Reports base velocities in the base frame instead of the world frame."""

    def get_state(self):
        from flatslip.core.conventions import quat_to_matrix

        s = super().get_state()
        R = quat_to_matrix(s.base_quat)
        return replace(s, base_lin_vel=R.T @ s.base_lin_vel, base_ang_vel=R.T @ s.base_ang_vel)


class NoisyEstimator(GroundTruthEstimator):
    """Claims to be deterministic but adds fresh noise."""

    def update(self, measurement):
        e = super().update(measurement)
        s = e.state
        return replace(e, state=replace(s, base_pos=s.base_pos + np.random.default_rng().normal(0, 1e-4, 3)))


class EncoderReadingEstimator(GroundTruthEstimator):
    """Inherits ground_truth's reads_sensors = False but takes the joints from the encoders."""

    def update(self, measurement):
        e = super().update(measurement)
        return replace(e, state=replace(e.state, q=np.asarray(measurement.joint_pos, float)))


class BadDeclarations(RaibertPlanner):
    capabilities = frozenset({"deterministic", "telepathic"})
    known_deviations = {"check_that_does_not_exist": "typo"}


class StaleDeviation(RaibertPlanner):
    """Declares a deviation it does not have."""

    known_deviations = {"check_foothold_on_ground": "used to return sphere centres"}


@pytest.mark.parametrize("component, failing", [
    (UnclippedWBC, {"check_wbc_torque_limits", "check_wbc_dynamics_residual"}),
    (WrongSignWBC, {"check_wbc_feedback_signs"}),
    (CentreFootholds, {"check_foothold_on_ground", "check_foothold_angle_consistent"}),
    (MutatingPlanner, {"check_foothold_inputs_not_mutated"}),
    (BackwardPlanner, {"check_foothold_speed_feedback"}),
    (UncheckedPlanner, {"check_foothold_bad_input"}),
    (ForcePerKgPlanner, {"check_plan_force_is_slip_dynamics"}),
    (MillisecondStancePlanner, {"check_stance_planner_declares_its_template"}),
    (ShiftedBatchPlanner, {"check_evaluate_many_matches_evaluate"}),
    (PositionalOnlyFootholds, {"check_foothold_accepts_the_stance_keywords"}),
    (SwingForceMPC, {"check_mpc_swing_forces_zero", "check_mpc_prediction_is_physical"}),
    (InflatedForceMPC, {"check_mpc_prediction_is_physical"}),
    (LocalVelocityBackend, {"check_backend_reset_roundtrip", "check_backend_model_consistent"}),
    (NoisyEstimator, {"check_estimator_deterministic"}),
    (EncoderReadingEstimator, {"check_estimator_reads_sensors"}),
    (BadDeclarations, {"check_declarations"}),
], ids=lambda v: v.__name__ if isinstance(v, type) else "")
def test_kit_catches_broken_components(component, failing):
    results = {r.check: r for r in check_component(component, smoke=False, known_deviations={
        # the reference MPC's own deviation is not what these variants are about
        "check_mpc_prediction_is_physical": "reference"} if issubclass(component, SRBConvexMPC) else None)}
    statuses = {name: r.status for name, r in results.items()}
    if issubclass(component, SRBConvexMPC):
        failed = {n for n, s in statuses.items() if s in ("fail", "xfail")} - {"check_mpc_prediction_is_physical"}
        failing = failing - {"check_mpc_prediction_is_physical"}
    else:
        failed = {n for n, s in statuses.items() if s == "fail"}
    assert failing <= failed, statuses
    for name in failing:
        assert f"'{component.__name__}'" in results[name].message, results[name].message  # names the culprit


def test_broken_variants_fail_only_what_they_break():
    results = check_component(WrongSignWBC, smoke=False)
    assert {r.check for r in results if r.status == "fail"} == {"check_wbc_feedback_signs"}


def test_closed_loop_smoke_can_fail():
    (res,) = check_component(LazyWBC, backends=["mujoco"], select=["check_closed_loop"])
    assert res.status == "fail" and "fell" in res.message and "mujoco" in res.message


def test_known_deviation_is_xfail_and_stale_one_is_xpass():
    by = {r.check: r.status for r in check_component(CentreFootholds, smoke=False, known_deviations={
        "check_foothold_on_ground": "returns the sphere centre"})}
    assert by["check_foothold_on_ground"] == "xfail"
    by = {r.check: r for r in check_component(StaleDeviation, smoke=False)}
    assert by["check_foothold_on_ground"].status == "xpass" and not by["check_foothold_on_ground"].ok


def test_capabilities_select_checks():
    class NotDeterministic(RaibertPlanner):
        capabilities = frozenset()

    names = {c.name for _, c in K.generate_checks(NotDeterministic, smoke=False)}
    assert "check_foothold_deterministic" not in names and "check_foothold_on_ground" in names
    names = {c.name for _, c in K.generate_checks(RaibertPlanner, smoke=False)}
    assert "check_foothold_deterministic" in names


def test_generate_checks_ids_and_backends():
    pairs = list(K.generate_checks("raibert", backends=["mujoco", "pybullet"]))
    names = [c.name for _, c in pairs]
    assert names[-2:] == ["check_closed_loop[mujoco]", "check_closed_loop[pybullet]"]
    assert all(s.label == "foothold_planner:raibert" for s, _ in pairs)
    backend_pairs = [c.name for _, c in K.generate_checks("pybullet")]
    assert backend_pairs[-1] == "check_closed_loop[pybullet]"  # a backend runs the loop on itself
    mark = parametrize_with_checks(["raibert"], smoke=False)
    ids = [p.id for p in mark.args[1]]
    assert "foothold_planner:raibert-check_foothold_on_ground" in ids


def test_resolve_accepts_names_classes_instances():
    robot = load_robot()
    assert K.resolve("tsc_qp").label == "wbc:tsc_qp"
    assert K.resolve("wbc:tsc_qp").registered
    inst = get_registry().create("foothold_planner", "raibert", robot)
    subject = K.resolve(inst)
    assert subject.label == "foothold_planner:raibert" and subject.registered
    assert K.resolve(CentreFootholds).label == "foothold_planner:CentreFootholds"
    assert not K.resolve(CentreFootholds).registered
    with pytest.raises(InvalidInputError, match="registered components: .*wbc:tsc_qp"):
        K.resolve("no_such_thing")
    with pytest.raises(InvalidInputError, match="not a flatslip component"):
        K.resolve(object())


def test_instance_results_match_name_results():
    robot = load_robot()
    a = {r.check: r.status for r in check_component("raibert", smoke=False)}
    b = {r.check: r.status for r in check_component(RaibertPlanner(robot), smoke=False)}
    assert a == b and set(a.values()) == {"pass"}


# ---------------------------------------------------------------------------------------------
# flatslip check
# ---------------------------------------------------------------------------------------------
def test_cli_check_passes(capsys):
    from flatslip.core.cli import main

    assert main(["check", "raibert", "--no-smoke"]) == 0
    out = capsys.readouterr().out
    assert "foothold_planner:raibert" in out and "conforms" in out and "check_foothold_on_ground" in out


def test_cli_check_fails_and_bad_input(capsys, monkeypatch):
    import flatslip.core.registry as R
    from flatslip.core.cli import main

    registry = Registry(autoload=False)
    for info in REGISTRY.components():
        registry.add(info.kind, info.name, info.factory, info.distribution, info.version)
    registry.add("foothold_planner", "centre_footholds", CentreFootholds)
    monkeypatch.setattr(R, "_default", registry)
    assert main(["check", "centre_footholds", "--no-smoke"]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "check_foothold_on_ground" in out and "DOES NOT CONFORM" in out
    assert main(["check", "nope"]) == 2
    assert "registered components" in capsys.readouterr().err
    assert main(["check", "raibert", "--backends", "gazebo"]) == 2
    assert main(["check", "raibert", "--no-smoke", "--json"]) == 0
    import json

    rows = json.loads(capsys.readouterr().out)
    assert {r["status"] for r in rows} == {"pass"} and all(r["component"] == "foothold_planner:raibert" for r in rows)


def test_ambiguous_name_needs_a_kind():
    registry = Registry(autoload=False)
    registry.add("foothold_planner", "twin", RaibertPlanner)
    registry.add("stance_planner", "twin", FlatSlipPlanner)
    with pytest.raises(InvalidInputError, match="several kinds .*--kind"):
        K.resolve("twin", registry=registry)
    assert K.resolve("twin", kind="stance_planner", registry=registry).label == "stance_planner:twin"
    assert K.resolve("foothold_planner:twin", registry=registry).factory is RaibertPlanner


# ---------------------------------------------------------------------------------------------
# a WBC that breaks the dynamics only under load; instances keep their options
# ---------------------------------------------------------------------------------------------
from flatslip.core.interfaces import WholeBodyController  # noqa: E402


class ClippedTscQP(WholeBodyController):
    """A wrapper around the reference tsc_qp (built through the registry, the supported way) that
    clips its torques to ±limit N·m after the solve: within the limits, but the accelerations and
    forces it reports no longer match its torques once a stance needs more than ``limit``."""

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot, limit: float = 20.0, **options):
        self.inner = get_registry().create("wbc", "tsc_qp", robot, **options)
        self.limit = float(limit)
        self._np = np  # a module reference, as wrappers often hold: "cannot pickle 'module' object"

    def compute(self, state, command):
        try:
            out = self.inner.compute(state, command)
        except InvalidInputError as exc:  # name the wrapper, not only what it wraps
            raise InvalidInputError(f"{type(self).__name__}: {exc}") from None
        return replace(out, tau=np.clip(out.tau, -self.limit, self.limit))


class ClonableClippedTscQP(ClippedTscQP):
    """The same, with a clone() that keeps the instance's limit."""

    def clone(self):
        return type(self)(load_robot(), limit=self.limit)


def test_loaded_stance_ticks_come_from_a_real_stance_near_the_limits():
    robot = load_robot()
    lim = np.asarray(robot.torque_limits)
    cases = K.loaded_stance_cases()
    assert len(cases) == K.LOADED_STANCE_TICKS
    wbc = get_registry().create("wbc", "tsc_qp", robot)
    for label, state, cmd in cases:
        assert cmd.stance.sum() == 1 and "loaded stance" in label
        tau = wbc.compute(state, cmd).tau
        # The reference controller needs well over the ~10 N·m of the canonical states here.
        assert np.abs(tau).max() > 0.7 * lim.max(), (label, tau)


def test_clipping_after_the_solve_fails_only_under_load():
    by = {r.check: r for r in check_component(ClippedTscQP, smoke=False)}
    failed = {n for n, r in by.items() if r.status == "fail"}
    assert failed == {"check_wbc_dynamics_residual"}, {n: r.message for n, r in by.items() if r.status == "fail"}
    assert "loaded stance" in by["check_wbc_dynamics_residual"].message
    # The same wrapper clipping above what the stance needs conforms: the check is about the load.
    assert all(r.ok for r in check_component(ClippedTscQP, smoke=False, options={"limit": 33.5}))


def test_flatslip_check_fails_the_clipping_wrapper(capsys):
    import flatslip.core.registry as R
    from flatslip.core import cli

    reg = Registry(autoload=False)
    for info in REGISTRY.components():
        reg.add(info.kind, info.name, info.factory, info.distribution, info.version, info.description)
    reg.add("wbc", "clipped_tsc_qp", ClippedTscQP, "test-wrapper", "0", "tsc_qp clipped after the solve")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(R, "_default", reg)
        status = cli.main(["check", "clipped_tsc_qp", "--no-smoke"])
        out = capsys.readouterr().out
        assert status == 1 and "DOES NOT CONFORM: check_wbc_dynamics_residual" in out, out
        # --set reaches the checked component: clipping at the actuator limit conforms.
        assert cli.main(["check", "clipped_tsc_qp", "--no-smoke", "--set", "wbc.limit=33.5"]) == 0
        assert cli.main(["check", "clipped_tsc_qp", "--no-smoke", "--set", "wbc.limt=33.5"]) == 2
        assert "no option 'limt'" in capsys.readouterr().err


def test_an_instance_is_checked_with_its_own_options_or_refused():
    robot = load_robot()
    # No clone() and no deep copy: refused with the reason, never rebuilt with default options.
    with pytest.raises(InvalidInputError, match=r"no clone\(\) method and cannot be deep-copied.*module"):
        check_component(ClippedTscQP(robot, limit=33.5), smoke=False)
    # clone() keeps the options: the class default (20 N·m) fails, this instance conforms ...
    assert all(r.ok for r in check_component(ClonableClippedTscQP(robot, limit=33.5), smoke=False))
    # ... and an instance built broken fails, although its class's defaults would not matter.
    by = {r.check: r.status for r in check_component(ClonableClippedTscQP(robot, limit=20.0), smoke=False)}
    assert by["check_wbc_dynamics_residual"] == "fail"
    # Options cannot be added to an instance (they would silently not apply).
    with pytest.raises(InvalidInputError, match="cannot be given to an instance"):
        check_component(ClonableClippedTscQP(robot), smoke=False, options={"limit": 1.0})
