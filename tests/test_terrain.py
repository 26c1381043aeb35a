"""Terrain (issue 16): the ``[terrain]`` table, its one geometry in every engine, and running on it.

The cross-backend conformance test asks each engine itself (a ray cast, the friction of the
geometry it hits, a sphere dropped on it) and compares with the height map and with the other
engine; the closed-loop tests run one case of each terrain kind on both backends and judge
them from the simulator's log.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flatslip.backends import mujoco_backend, pybullet_backend
from flatslip.core.analysis import criteria as C
from flatslip.core.analysis import metrics as M
from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.scenarios import scenario_from_dict
from flatslip.core.runtime.session import run_scenario
from flatslip.core.terrain import (
    TerrainHeightMap,
    TerrainSpec,
    terrain_boxes,
    terrain_from_dict,
    terrain_of_log,
)
from flatslip.models import load_robot

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "terrain"

#: Every kind at once: steps up and down, a slope up and down, rough cells, a friction patch.
MIXED = {
    "steps": [{"x": 1.0, "height": 0.08}, {"x": 2.0, "height": -0.16}],
    "slopes": [{"x": 3.0, "length": 1.0, "angle_deg": 10.0}, {"x": 4.2, "length": 0.5, "angle_deg": -5.0}],
    "rough": [{"x_start": 5.0, "x_end": 6.0, "amplitude": 0.02, "seed": 3}],
    "friction_patches": [{"x_min": 7.0, "x_max": 8.0, "y_min": -1.0, "y_max": 0.5, "mu": 0.3}],
}
#: Sample points: on each kind, near a step edge, across a rough cell edge, in and out of the patch,
#: beyond the strip's side and beyond its end (the floor plane).
POINTS = [(0.5, 0.3), (0.99, 0.2), (1.01, -0.4), (1.5, 0.3), (2.5, -0.4), (3.5, 0.7), (4.4, 0.1), (5.13, 0.07),
          (5.5, -0.3), (5.91, 0.59), (7.5, 0.2), (7.5, 0.8), (9.0, 1.5), (3.0, 2.5), (40.0, 0.0)]


@pytest.fixture(scope="module")
def mixed():
    return terrain_from_dict(MIXED)


# -- the [terrain] table ---------------------------------------------------------------------
@pytest.mark.parametrize("data, message", [
    ({"steps": [{"x": 1.0}]}, "missing field(s) ['height'] in terrain.steps[0]"),
    ({"steps": [{"x": 1.0, "height": 0.9}]}, "field 'terrain.steps[0].height' = 0.9 m is out of range; valid: >= -0.5"),
    ({"slopes": [{"x": 1.0, "length": 1.0, "angle": 5.0}]}, "unknown field(s) ['angle'] in terrain.slopes[0]"),
    ({"slopes": [{"x": 1.0, "length": 1.0, "angle_deg": 45.0}]}, "'terrain.slopes[0].angle_deg' = 45.0 deg"),
    ({"rough": [{"x_start": 2.0, "x_end": 1.0, "amplitude": 0.02}]},
     "'terrain.rough[0].x_end' = 1.0 m"),
    ({"rough": [{"x_start": 1.0, "x_end": 2.0, "amplitude": 0.02, "seed": -1}]},
     "'terrain.rough[0].seed' must be an integer >= 0"),
    ({"friction_patches": [{"x_min": 0, "x_max": 1, "y_min": -1, "y_max": 1, "mu": 0}]},
     "'terrain.friction_patches[0].mu' = 0.0"),
    ({"width": "wide"}, "'terrain.width' must be a finite number in m"),
    ({"hills": []}, "unknown field(s) ['hills'] in [terrain]; valid:"),
    ({"steps": {"x": 1.0, "height": "high"}}, "'terrain.steps[0].height' must be a finite number"),
])
def test_bad_terrain_names_the_field_and_what_is_valid(data, message):
    with pytest.raises(InvalidInputError) as err:
        scenario_from_dict({"duration": 1.0, "terrain": data})
    assert message in str(err.value)


def test_every_terrain_key_is_in_the_reference():
    from flatslip.core import terrain as T

    text = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    for table, (keys, _) in T._KEYS.items():
        for key in keys:
            assert f"`{table}[].{key}`" in text or f"`{key}`" in text, f"{table}.{key}"
    assert "| `width` |" in text


def test_spec_round_trips_through_json_and_the_scenario(mixed):
    assert TerrainSpec.from_json(mixed.to_json()) == mixed
    sc = scenario_from_dict({"duration": 1.0, "terrain": MIXED})
    assert sc.terrain == mixed
    assert sc.as_dict()["terrain"]["slopes"][0]["angle_deg"] == pytest.approx(10.0)
    assert scenario_from_dict({"duration": 1.0}).terrain is None
    assert terrain_boxes(terrain_from_dict({})) == []


def test_height_map_is_the_profile(mixed):
    hm = TerrainHeightMap(mixed, ground_friction=0.6)
    h = hm.height(np.array([0.5, 1.5, 2.5, 3.5, 4.1, 4.45]), 0.0)
    slope_up = math.tan(math.radians(10.0))
    np.testing.assert_allclose(h[:4], [0.0, 0.08, -0.08, -0.08 + 0.5 * slope_up], atol=1e-12)
    np.testing.assert_allclose(h[4], -0.08 + slope_up, atol=1e-12)
    np.testing.assert_allclose(h[5], -0.08 + slope_up - 0.25 * math.tan(math.radians(5.0)), atol=1e-12)
    np.testing.assert_allclose(hm.normal(3.5, 0.0), [-math.sin(math.radians(10)), 0, math.cos(math.radians(10))],
                               atol=1e-12)
    np.testing.assert_allclose(hm.friction([7.5, 7.5, 0.0], [0.0, 0.7, 0.0]), [0.3, 0.6, 0.6])
    rough = hm.height(np.linspace(5.0, 5.99, 50), 0.1) - hm.height(4.9, 0.1)
    assert 0.005 < np.ptp(rough) <= 0.04 and np.all(np.abs(rough) <= 0.02 + 1e-12)


# -- the cross-backend conformance test ------------------------------------------------------
def test_both_engines_report_the_same_ground_and_friction(mixed):
    """A vertical ray in each engine meets the ground at the height map's height, and the
    contact friction there is the map's (the patch's μ in the patch, the model's elsewhere)."""
    robot = load_robot()
    hm = TerrainHeightMap(mixed, ground_friction=robot.mu)
    mj = mujoco_backend.MujocoBackend(robot, terrain=mixed)
    pb = pybullet_backend.PyBulletBackend(robot, terrain=mixed)
    try:
        for x, y in POINTS:
            h_map, mu_map = float(hm.height(x, y)), float(hm.friction(x, y))
            if (x, y) in ((3.0, 2.5), (40.0, 0.0)):
                mu_map = robot.mu  # the floor plane, outside the strip
            for name, backend in (("mujoco", mj), ("pybullet", pb)):
                h, mu = backend.ground_at(x, y)
                assert h == pytest.approx(h_map, abs=1e-9), f"{name} ground height at ({x}, {y})"
                assert mu == pytest.approx(mu_map, abs=1e-9), f"{name} friction at ({x}, {y})"
        # --friction moves the ground's friction, not the patch's.
        for backend in (mj, pb):
            backend.set_ground_friction(0.8)
            assert backend.ground_at(0.5, 0.3)[1] == pytest.approx(0.8)
            assert backend.ground_at(7.5, 0.2)[1] == pytest.approx(0.3)
    finally:
        mj.close()
        pb.close()


@pytest.mark.parametrize("x, y", [(0.5, 0.3), (1.5, 0.3), (1.02, -0.5), (2.5, -0.4), (5.13, 0.07), (5.5, -0.3),
                                  (7.5, 0.2), (3.5, 0.0)])
def test_a_dropped_probe_lands_at_the_same_height_in_both_engines(mixed, x, y):
    """A 2 cm sphere dropped from 0.3 m comes to rest at the same height in MuJoCo and PyBullet
    (their soft contacts sink it by about 10 µm), on the map's ground where that is level;
    on the slope it rolls down to the foot of it in both."""
    z_mj = mujoco_backend.drop_probe(mixed, x, y)
    z_pb = pybullet_backend.drop_probe(mixed, x, y)
    assert z_mj == pytest.approx(z_pb, abs=1e-4)
    expected = -0.08 if (x, y) == (3.5, 0.0) else float(TerrainHeightMap(mixed).height(x, y))
    assert z_mj == pytest.approx(expected, abs=1e-4)
    assert z_pb == pytest.approx(expected, abs=1e-4)


def test_terrain_providers(mixed):
    """``none`` is blind (no map); ``map`` is the scenario's terrain, with the documented shapes."""
    from flatslip.core.registry import get_registry

    reg = get_registry()
    assert reg.create("terrain", "none", load_robot()).height_map(mixed, 0.6) is None
    hm = reg.create("terrain", "map", load_robot()).height_map(mixed, 0.6)
    x, y = np.linspace(0.0, 8.0, 6), np.zeros((4, 1))
    assert hm.height(x, y).shape == (4, 6) and hm.normal(x, y).shape == (4, 6, 3)
    assert hm.friction(x, y).shape == (4, 6)
    np.testing.assert_allclose(np.linalg.norm(hm.normal(x, y), axis=-1), 1.0)
    flat = reg.create("terrain", "map", load_robot()).height_map(None, 0.6)
    assert np.all(flat.height(x, y) == 0.0)


def test_drake_refuses_terrain_clearly(mixed):
    drake_backend = pytest.importorskip("flatslip.backends.drake_backend")
    with pytest.raises(InvalidInputError, match="DrakeBackend does not support terrain yet"):
        drake_backend.DrakeBackend(load_robot(), terrain=mixed)


# -- closed loop -----------------------------------------------------------------------------
def _run(path: str, backend: str, terrain: str = "none", duration: float | None = None):
    from flatslip.core.runtime.scenarios import load_scenario

    sc = load_scenario(EXAMPLES / path)
    if duration is not None:
        sc = sc.with_overrides(duration=duration)
    status, metrics, log = run_scenario(sc, {"backend": backend, "terrain": terrain}, plots=False)
    assert metrics["error"] is None, metrics["error"]
    assert metrics["terrain"] == sc.terrain.as_dict()
    assert terrain_of_log(log) == sc.terrain
    return sc, status, metrics, log


def _crossed(log: dict, x: float) -> bool:
    return bool(np.max(log["com_pos"][:, 0]) > x)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mujoco", "pybullet"])
@pytest.mark.parametrize("path, terrain, duration, x_cross", [
    ("steps-3cm.toml", "none", 10.0, 5.2),
    ("steps-8cm.toml", "map", 10.0, 5.2),
    ("slopes-5deg.toml", "none", 10.0, 5.5),
    ("slopes-10deg.toml", "map", 10.0, 5.5),
    ("rough-2cm.toml", "none", 10.0, 5.5),
    ("friction-patch.toml", "none", 6.0, 3.0),
])
def test_terrain_is_crossed(backend, path, terrain, duration, x_cross):
    """Issue 16's targets at 0.6 m/s: no fall over the whole run, the terrain crossed, every flight
    from 1 s within 0.1 m/s of the command, judged from the simulator's log (the worst measured:
    0.090 m/s blind over +-3 cm steps on MuJoCo, 0.088 on PyBullet; 0.091 and 0.093 over
    +-8 cm steps with the map)."""
    sc, status, metrics, log = _run(path, backend, terrain, duration)
    assert status == 0 and not metrics["fell"], metrics["fall_reason"]
    assert _crossed(log, x_cross)
    phases = M.flight_phases(log)
    assert len(phases) >= 3 * duration - 4
    worst = max(abs(p.mean_vx - 0.6) for p in phases if p.t_start >= 1.0)
    assert worst <= C.TERRAIN_SPEED_TOL, worst
    failed = [c for c in C.evaluate(sc, log, metrics["fell"]) if not c.passed]
    assert not failed, "; ".join(f"{c.name} = {c.value} ({c.limit})" for c in failed)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mujoco", "pybullet"])
def test_kinematic_kf_crosses_the_3cm_steps_blind(backend):
    """The ``kinematic_kf`` estimator (the only one that does not read the simulator's state),
    with the default sensor noise, carries the blind run over the +-3 cm steps for 10 s: it lands
    a foot on raised ground by the impact or by the foot stopping while the CoM falls, and takes
    each touchdown's contact height as the ground level (flat, it fell at 1.97 s on MuJoCo when
    the first step up's touchdown went unseen). Tracking, measured: 0.106 m/s (MuJoCo), 0.084 m/s
    (PyBullet), from the log; bounded here by 0.12 m/s."""
    from flatslip.core.runtime.runner import Perturbations
    from flatslip.core.runtime.scenarios import load_scenario
    from flatslip.core.runtime.sensors import SensorNoise

    sc = load_scenario(EXAMPLES / "steps-3cm.toml")
    status, metrics, log = run_scenario(sc, {"backend": backend, "estimator": "kinematic_kf"}, plots=False,
                                        perturbations=Perturbations(sensor_noise=SensorNoise.default()))
    assert metrics["error"] is None, metrics["error"]
    assert status == 0 and not metrics["fell"], metrics["fall_reason"]
    assert _crossed(log, 5.2)
    phases = M.flight_phases(log)
    assert len(phases) >= 26
    worst = max(abs(p.mean_vx - 0.6) for p in phases if p.t_start >= 1.0)
    assert worst <= 0.12, worst


# -- the planners on known ground ------------------------------------------------------------
def _flight(x, z, v=0.6):
    from flatslip.core.types import CentroidalState

    return CentroidalState(t=0.0, com_pos=np.array([x, 0.0, z]), com_vel=np.array([v, 0.0, 0.0]), euler=np.zeros(3),
                           omega=np.zeros(3), foot_pos=np.array([[x, 0.08, z - 0.3], [x, -0.08, z - 0.3]]),
                           contact=np.zeros(2, bool))


def test_flat_slip_value_on_level_known_ground_is_the_flat_plan_shifted():
    """On level ground at height h the foothold is the flat-ground one with the CoM h lower,
    lifted by h: the planner plans the flight down to the ground it lands on."""
    from flatslip.core.terrain import LevelGround
    from flatslip.core.types import GaitCommand
    from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner

    planner = FlatSlipValuePlanner(load_robot())
    flat = planner.foothold(_flight(1.0, 0.41), GaitCommand(0.6, 0.41), 0)
    planner.set_terrain(LevelGround(0.05))
    high = planner.foothold(_flight(1.0, 0.46), GaitCommand(0.6, 0.41), 0)
    np.testing.assert_allclose(high.position, flat.position + [0.0, 0.0, 0.05], atol=1e-9)
    assert high.touchdown_angle == pytest.approx(flat.touchdown_angle, abs=1e-9)


def test_flat_slip_value_keeps_footholds_clear_of_known_edges():
    """A foothold that would land 0-10 cm before a step's face (the shin would hit its corner)
    or within 4 cm past it moves to the nearest clear touchdown angle, on the ground it lands on."""
    from flatslip.core.types import GaitCommand
    from flatslip.plugins.planners import flat_slip_value as F

    terrain = TerrainHeightMap(terrain_from_dict({"steps": [{"x": 2.0, "height": 0.08}]}))
    planner = F.FlatSlipValuePlanner(load_robot())
    free = planner.foothold(_flight(1.0, 0.41), GaitCommand(0.6, 0.41), 0)
    planner.set_terrain(terrain)
    for shift in np.linspace(-0.1, 0.03, 14):  # the unconstrained foothold at face + shift
        x0 = 1.0 + (2.0 + shift - free.position[0])
        fh = planner.foothold(_flight(x0, 0.41), GaitCommand(0.6, 0.41), 0)
        x = fh.position[0]
        assert x <= 2.0 - F.EDGE_MARGIN_AHEAD + 1e-6 or x >= 2.0 + F.EDGE_MARGIN - 1e-6, (shift, x)
        assert fh.position[2] == pytest.approx(float(terrain.height(x, fh.position[1])))
        assert math.isfinite(fh.value)


def test_sweep_terrain_axes_build_one_terrain_and_keep_old_run_ids():
    from flatslip.core.analysis import sweep as S
    from flatslip.core.runtime.scenarios import load_scenario

    params = {n: None for n in S.AXES}
    assert S.build_terrain(params) is None
    spec = S.build_terrain({**params, "step_height": 0.03, "roughness": 0.02, "slope": 5.0, "seed": 4})
    assert [s.height for s in spec.steps[:3]] == [0.03, -0.03, 0.03]
    assert spec.slopes[0].angle == pytest.approx(math.radians(5.0)) and spec.rough[0].seed == 4
    sc = load_scenario("fixed-speed")
    plain = S.make_run(sc, "mujoco", {}, {"friction": 0.5})
    # The id hashes only the axes that are set among the terrain (and command) axes: runs without them keep
    # the ids they had before the axes existed.
    import hashlib
    import json

    from flatslip.core.runtime.session import DEFAULTS
    key = {"format": S.RUN_FORMAT, "scenario": sc.as_dict(), "backend": "mujoco",
           "plugins": {k: DEFAULTS[k] for k in S.STACK_KINDS},
           "params": {n: (0.5 if n == "friction" else None) for n in S.AXES
                      if n not in (*S.TERRAIN_AXES, *S.COMMAND_AXES, *S.COMPONENT_AXES)}}
    assert plain["run_id"] == hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    stepped = S.make_run(sc, "mujoco", {}, {"friction": 0.5, "step_height": 0.03})
    assert stepped["run_id"] != plain["run_id"]
    with pytest.raises(InvalidInputError, match="step_height"):
        S.parse_vary(["step_height=0,0.03"])


def test_replay_draws_the_logged_terrain(mixed):
    """A log's ``terrain_json`` gives the replay model the terrain's boxes (visual only)."""
    from flatslip.core.analysis.replay import PoseModel

    log = {"terrain_json": np.array(mixed.to_json())}
    flat, drawn = PoseModel(), PoseModel(terrain=terrain_of_log(log))
    assert drawn.m.ngeom - flat.m.ngeom == len(terrain_boxes(mixed))
    assert terrain_of_log({}) is None


def test_the_fall_from_the_log_is_judged_above_its_terrain():
    """A CoM 0.35 m up is a fall over a 0.2 m step (0.15 m above the ground), not on flat ground."""
    t = np.array([0.0, 1.0, 2.0])
    log = {"t": t, "com_pos": np.array([[0.5, 0.0, 0.35], [1.5, 0.0, 0.35], [2.5, 0.0, 0.35]]),
           "com_vel": np.zeros((3, 3)), "contact": np.zeros((3, 2), bool)}
    assert M.fall_time(log) is None
    step = terrain_from_dict({"steps": [{"x": 1.0, "height": 0.2}]})
    assert M.fall_time({**log, "terrain_json": np.array(step.to_json())}) == 1.0


# -- the stack on uneven ground (decisions where the paper, flat-ground only, is silent) ------
def _terrain_stack(terrain=None, **config):
    from flatslip.core.control.locomotion import LocomotionConfig, LocomotionStack
    from flatslip.core.numerics.srb import SRBParams
    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC
    from flatslip.plugins.planners.flat_slip import FlatSlipPlanner
    from flatslip.plugins.planners.flat_slip_value import FlatSlipValuePlanner

    stance = FlatSlipPlanner()
    stack = LocomotionStack(stance, FlatSlipValuePlanner(stance_planner=stance), SRBConvexMPC(), SRBParams(),
                            LocomotionConfig(**config))
    stack.set_terrain(terrain)
    return stack


def _nominal_step(stack, command) -> float:
    lo = stack.stance_planner.target(command)
    return command.speed * (stack.stance_planner.nominal_stance_time(command) + 2.0 * max(lo.zd, 0.0) / 9.81)


def test_the_stance_before_a_step_up_jumps_onto_it():
    """With the map, a stance whose nominal next foothold lands within ``rise_lookahead`` before a
    step's face is planned for the apex raised by the step (the next foothold would otherwise be
    moved back behind the face); a step further ahead, a slope, and blind running leave it."""
    from flatslip.core.types import GaitCommand

    cmd = GaitCommand(0.6, 0.41)
    step = TerrainHeightMap(terrain_from_dict({"steps": [{"x": 1.0, "height": 0.08}]}))
    stack = _terrain_stack(step)
    s = _nominal_step(stack, cmd)
    just_before = np.array([1.0 - s - 0.05, 0.0, 0.0])  # next foothold 5 cm before the face
    assert stack._stance_command_at(cmd, just_before).apex_height == pytest.approx(0.49)
    assert _terrain_stack(step, rise_lookahead=None)._stance_command_at(cmd, just_before) == cmd
    assert stack._stance_command_at(cmd, np.array([1.0 - s - 0.15, 0.0, 0.0])) == cmd  # 15 cm: not yet
    assert stack._stance_command_at(cmd, np.array([1.0 - s + 0.01, 0.0, 0.0])).apex_height == pytest.approx(0.49)
    slope = TerrainHeightMap(terrain_from_dict({"slopes": [{"x": 1.0, "length": 2.0, "angle_deg": 10.0}]}))
    here = np.array([1.0 - s, 0.0, 0.0])  # the slope starts at the nominal foothold: no step
    assert _terrain_stack(slope)._stance_command_at(cmd, here) == cmd
    assert _terrain_stack(None)._stance_command_at(cmd, just_before) == cmd


def test_a_late_touchdown_moves_the_swing_foot_on_with_the_com():
    """Once the falling CoM is more than ``late_touchdown_margin`` below the planned touchdown
    height (the ground is lower than assumed), the swing target moves by the CoM's horizontal
    velocity times the time since it crossed that height: the planned touchdown angle is kept."""
    from flatslip.core.types import CentroidalState, Foothold

    stack = _terrain_stack(None)
    stack.foothold = Foothold(np.array([1.2, 0.05, 0.0]), 0.14, 0.05, 1.0)
    h = 0.4 * math.cos(0.14)  # the touchdown height over the foothold's (assumed) ground
    target = np.array([1.2, 0.05, 0.0])

    def state(z, vz):
        return CentroidalState(t=0.0, com_pos=np.array([1.1, 0.0, z]), com_vel=np.array([0.6, 0.1, vz]),
                               euler=np.zeros(3), omega=np.zeros(3), foot_pos=np.zeros((2, 3)),
                               contact=np.zeros(2, bool))

    margin = stack.config.late_touchdown_margin
    assert margin is not None and margin > 0.011  # flat-ground touchdowns come up to 0.011 m late
    np.testing.assert_array_equal(stack._late_touchdown(state(h - 0.5 * margin, -0.8), target, margin), target)
    np.testing.assert_array_equal(stack._late_touchdown(state(h - 0.02, 0.2), target, margin), target)
    # 2 cm further down than the margin: back in time to where the falling CoM was at h - margin.
    z, vz = h - margin - 0.02, -0.9
    dt = np.roots([0.5 * 9.81, vz, (h - margin) - z])
    dt = float(min(r.real for r in dt if r.real > 0))
    moved = stack._late_touchdown(state(z, vz), target, margin)
    np.testing.assert_allclose(moved, target + np.array([0.6, 0.1, 0.0]) * dt, atol=1e-12)
    assert dt > 0.015
