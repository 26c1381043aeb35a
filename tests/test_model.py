"""Tests of the shipped robot model (flatslip.models).

The paper's Table I figures are measured here independently in MuJoCo,
PyBullet and pinocchio, each reading its own file (MJCF or URDF) through its
own API, and the engines are compared with each other. None of these checks
reuses the arithmetic in flatslip.models.spec, so a mistake there, in the
generator or in an engine convention shows up as a disagreement.
"""

from __future__ import annotations

import itertools
import shutil
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from flatslip.core.errors import InvalidInputError
from flatslip.core.robot import GRAVITY, JOINT_NAMES, RobotModel
from flatslip.models import available_robots, load_robot

# Paper Table I.
TABLE_MASS = 7.95
TABLE_INERTIA = np.array([0.1387, 0.0891, 0.1228])
TABLE_COM_HEIGHT = 0.365

ENGINES = ("mujoco", "pybullet", "pinocchio")


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("point_biped")


def _composite(masses, coms, rotations, local_inertias):
    """(mass, CoM, inertia about the CoM) of rigid bodies given in world coordinates."""
    masses = np.asarray(masses)
    total = masses.sum()
    com = (masses[:, None] * np.asarray(coms)).sum(axis=0) / total
    inertia = np.zeros((3, 3))
    for m, c, rot, local in zip(masses, coms, rotations, local_inertias):
        r = np.asarray(c) - com
        inertia += rot @ local @ rot.T + m * (r @ r * np.eye(3) - np.outer(r, r))
    return total, com, inertia


# --------------------------------------------------------------- engine figures


def _mujoco_figures(robot: RobotModel, q=None, base_z=None):
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    d = mujoco.MjData(m)
    d.qpos[:3] = (0.0, 0.0, robot.nominal_base_height if base_z is None else base_z)
    d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    for name, value in zip(JOINT_NAMES, robot.nominal_q if q is None else q):
        d.qpos[m.joint(name).qposadr[0]] = value
    mujoco.mj_forward(m, d)
    bodies = range(1, m.nbody)  # skip the world body
    mass, com, inertia = _composite(
        [m.body_mass[b] for b in bodies],
        [d.xipos[b] for b in bodies],
        [d.ximat[b].reshape(3, 3) for b in bodies],
        [np.diag(m.body_inertia[b]) for b in bodies],
    )
    feet = np.array([d.site(name).xpos for name in robot.foot_links])
    return {"mass": mass, "com": com, "inertia": inertia, "feet": feet}


def _pybullet_connect():
    import pybullet as p

    return p, p.connect(p.DIRECT)




def _pybullet_load(p, cid, robot: RobotModel):
    flags = (
        p.URDF_USE_INERTIA_FROM_FILE
        | p.URDF_USE_SELF_COLLISION
        | p.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
        | p.URDF_USE_IMPLICIT_CYLINDER
    )
    body = p.loadURDF(str(robot.urdf_path), flags=flags, physicsClientId=cid)
    joints = {}
    links = {-1: p.getBodyInfo(body, physicsClientId=cid)[0].decode()}
    for j in range(p.getNumJoints(body, physicsClientId=cid)):
        info = p.getJointInfo(body, j, physicsClientId=cid)
        joints[info[1].decode()] = j
        links[j] = info[12].decode()
    return body, joints, links


def _pybullet_place(p, cid, body, joints, pos, q):
    # PyBullet keeps the base at its (diagonalised) inertial frame; compose the
    # URDF base pose with that frame, as the backend must.
    _, _, _, local_pos, local_orn = p.getDynamicsInfo(body, -1, physicsClientId=cid)[:5]
    world_pos, world_orn = p.multiplyTransforms(pos, (0, 0, 0, 1), local_pos, local_orn)
    p.resetBasePositionAndOrientation(body, world_pos, world_orn, physicsClientId=cid)
    for name, value in zip(JOINT_NAMES, q):
        p.resetJointState(body, joints[name], value, physicsClientId=cid)


def _pybullet_figures(robot: RobotModel):
    p, cid = _pybullet_connect()
    try:
        body, joints, links = _pybullet_load(p, cid, robot)
        _pybullet_place(p, cid, body, joints, (0.0, 0.0, robot.nominal_base_height), robot.nominal_q)
        masses, coms, rots, locals_ = [], [], [], []
        for link in links:
            mass, _, diag = p.getDynamicsInfo(body, link, physicsClientId=cid)[:3]
            if link == -1:
                pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
            else:
                # Entries 0-1 are the link's inertial frame in world coordinates.
                pos, orn = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=cid)[:2]
            masses.append(mass)
            coms.append(np.array(pos))
            rots.append(np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3))
            locals_.append(np.diag(diag))
        mass, com, inertia = _composite(masses, coms, rots, locals_)
        by_name = {name: idx for idx, name in links.items()}
        feet = np.array(
            [
                p.getLinkState(body, by_name[f], computeForwardKinematics=True, physicsClientId=cid)[4]
                for f in robot.foot_links
            ]
        )
        return {"mass": mass, "com": com, "inertia": inertia, "feet": feet}
    finally:
        p.disconnect(physicsClientId=cid)


def _pinocchio_figures(robot: RobotModel):
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(robot.urdf_path), pin.JointModelFreeFlyer())
    data = model.createData()
    q = pin.neutral(model)
    q[2] = robot.nominal_base_height
    for name, value in zip(JOINT_NAMES, robot.nominal_q):
        q[model.joints[model.getJointId(name)].idx_q] = value
    pin.ccrba(model, data, q, np.zeros(model.nv))
    com = pin.centerOfMass(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    feet = np.array([data.oMf[model.getFrameId(f)].translation for f in robot.foot_links])
    return {"mass": pin.computeTotalMass(model), "com": com, "inertia": np.array(data.Ig.inertia), "feet": feet}


_FIGURES = {"mujoco": _mujoco_figures, "pybullet": _pybullet_figures, "pinocchio": _pinocchio_figures}


@pytest.fixture(scope="module")
def figures(robot):
    return {engine: _FIGURES[engine](robot) for engine in ENGINES}


# -------------------------------------------------------------- Table I targets


@pytest.mark.parametrize("engine", ENGINES)
def test_total_mass_matches_table_one(figures, engine):
    assert figures[engine]["mass"] == pytest.approx(TABLE_MASS, rel=0.005)


@pytest.mark.parametrize("engine", ENGINES)
def test_composite_inertia_matches_table_one(figures, engine):
    diag = np.diag(figures[engine]["inertia"])
    rel = np.abs(diag - TABLE_INERTIA) / TABLE_INERTIA
    assert np.all(rel < 0.05), f"{engine}: Ixx Iyy Izz = {diag}, relative error {rel} (Table I {TABLE_INERTIA})"


@pytest.mark.parametrize("engine", ENGINES)
def test_com_height_with_feet_on_ground(figures, robot, engine):
    fig = figures[engine]
    # Both feet touch flat ground (sphere bottom at z = 0) at nominal_base_height.
    np.testing.assert_allclose(fig["feet"][:, 2], robot.foot_radius, atol=1e-6, err_msg=engine)
    assert fig["com"][2] == pytest.approx(TABLE_COM_HEIGHT, abs=0.005)


@pytest.mark.parametrize(("a", "b"), list(itertools.combinations(ENGINES, 2)))
def test_engines_agree(figures, a, b):
    for key in ("mass", "com", "inertia", "feet"):
        np.testing.assert_allclose(figures[a][key], figures[b][key], rtol=0, atol=1e-6, err_msg=f"{key}: {a} vs {b}")


def test_load_robot_extra_figures_match_engines(figures, robot):
    fig = figures["mujoco"]
    np.testing.assert_allclose(robot.nominal_inertia, fig["inertia"], atol=1e-9)
    np.testing.assert_allclose(robot.nominal_com + [0, 0, robot.nominal_base_height], fig["com"], atol=1e-9)
    assert robot.nominal_com_height == pytest.approx(fig["com"][2], abs=1e-9)


# ------------------------------------------------------------ generated files


def test_generated_files_are_up_to_date():
    from flatslip.models.generate import render

    for name in available_robots():
        for path, text in render(name).items():
            assert path.read_bytes() == text.encode(), (
                f"{path.name} differs from what robot.toml generates; run `python -m flatslip.models.generate`"
            )


def test_generate_check_mode_reports_fresh_files(capsys):
    from flatslip.models.generate import main

    assert main(["--check"]) == 0, capsys.readouterr().err


def test_no_damping_friction_or_armature(robot):
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    assert not np.any(m.dof_damping) and not np.any(m.dof_armature) and not np.any(m.dof_frictionloss)
    for joint in ET.parse(robot.urdf_path).getroot().iter("joint"):
        dyn = joint.find("dynamics")
        if dyn is not None:
            assert float(dyn.get("damping", 0)) == 0 and float(dyn.get("friction", 0)) == 0, joint.get("name")


def test_mjcf_options_and_contact(robot):
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    assert m.opt.timestep == pytest.approx(0.001)
    np.testing.assert_allclose(m.opt.gravity, [0, 0, -GRAVITY])
    assert m.nkey >= 1 and m.key("home").id == 0
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qpos[7:], robot.nominal_q)
    for foot in robot.foot_links:
        geom = m.geom(foot)
        assert geom.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE and geom.size[0] == pytest.approx(robot.foot_radius)
        assert geom.condim[0] == 3 and geom.friction[0] == pytest.approx(robot.mu)
        np.testing.assert_allclose(geom.solref, [0.005, 1.0])
        np.testing.assert_allclose(geom.solimp[:3], [0.95, 0.99, 0.001])
        np.testing.assert_allclose(d.site(foot).xpos, d.body(foot).xpos, atol=1e-12)
    # The home keyframe stands exactly on the floor: one contact per foot, nothing else.
    touching = sorted(m.geom(c.geom2 if c.geom1 == m.geom("floor").id else c.geom1).name for c in d.contact[: d.ncon])
    assert touching == sorted(robot.foot_links)


def test_mujoco_steps_without_warnings(robot):
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    rng = np.random.default_rng(0)
    for _ in range(200):
        d.ctrl[:] = rng.uniform(-0.1, 0.1, m.nu) * robot.torque_limits
        mujoco.mj_step(m, d)
    counts = {mujoco.mjtWarning(i).name: d.warning[i].number for i in range(len(d.warning))}
    assert not any(counts.values()), f"MuJoCo warnings: {counts}"
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))


# ------------------------------------------------ load_robot versus the files


def test_load_robot_matches_mjcf(robot):
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    assert robot.joint_names == JOINT_NAMES
    hinge = [m.joint(j).name for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    assert tuple(hinge) == JOINT_NAMES
    assert tuple(m.actuator(a).name for a in range(m.nu)) == JOINT_NAMES
    for i, name in enumerate(JOINT_NAMES):
        np.testing.assert_allclose(m.joint(name).range, [robot.joint_lower[i], robot.joint_upper[i]])
        act = m.actuator(name)
        assert m.jnt_type[act.trnid[0]] == mujoco.mjtJoint.mjJNT_HINGE and m.joint(act.trnid[0]).name == name
        np.testing.assert_allclose(act.ctrlrange, [-robot.torque_limits[i], robot.torque_limits[i]])
        assert act.gear[0] == 1.0
    assert m.body_subtreemass[m.body(robot.base_link).id] == pytest.approx(robot.total_mass, abs=1e-9)
    for i, side in enumerate(("left", "right")):
        np.testing.assert_allclose(m.body(f"{side}_hip").pos, robot.hip_offsets[i])
        np.testing.assert_allclose(m.body(f"{side}_shank").pos, [0, 0, -robot.leg_lengths[0]])
        np.testing.assert_allclose(m.body(f"{side}_foot").pos, [0, 0, -robot.leg_lengths[1]])
    assert m.key("home").qpos[2] == pytest.approx(robot.nominal_base_height, abs=1e-9)


def test_load_robot_matches_urdf(robot):
    root = ET.parse(robot.urdf_path).getroot()
    revolute = [j for j in root.iter("joint") if j.get("type") == "revolute"]
    assert tuple(j.get("name") for j in revolute) == JOINT_NAMES
    for i, joint in enumerate(revolute):
        limit = joint.find("limit")
        assert float(limit.get("lower")) == robot.joint_lower[i]
        assert float(limit.get("upper")) == robot.joint_upper[i]
        assert float(limit.get("effort")) == robot.torque_limits[i]
        assert float(limit.get("velocity")) == robot.velocity_limits[i]
    links = {link.get("name"): link for link in root.iter("link")}
    assert robot.base_link in links and all(f in links for f in robot.foot_links)
    total = sum(float(link.find("inertial/mass").get("value")) for link in links.values())
    assert total == pytest.approx(robot.total_mass, abs=1e-9)
    for foot in robot.foot_links:
        assert float(links[foot].find("collision/geometry/sphere").get("radius")) == robot.foot_radius
        assert float(links[foot].find("contact/lateral_friction").get("value")) == robot.mu


def test_load_robot_fields(robot):
    assert robot.name == "point_biped" and robot.nq_joints == 6
    assert robot.urdf_path.is_file() and robot.mjcf_path.is_file()
    for arr in (robot.torque_limits, robot.velocity_limits, robot.joint_lower, robot.joint_upper, robot.nominal_q):
        assert arr.shape == (6,) and not arr.flags.writeable
    assert robot.hip_offsets.shape == (2, 3)
    assert np.all(robot.joint_lower <= robot.nominal_q) and np.all(robot.nominal_q <= robot.joint_upper)
    assert np.all(robot.velocity_limits >= 20.0), "running needs knee speeds of ~20 rad/s"
    assert np.all(robot.torque_limits >= 30.0), "running needs ~25-30 N·m at the knee"
    assert load_robot() is robot  # cached, immutable


def test_available_robots_and_unknown_name():
    assert "point_biped" in available_robots()
    with pytest.raises(InvalidInputError, match="point_biped"):
        load_robot("no_such_robot")
    with pytest.raises(InvalidInputError, match="str"):
        load_robot(3)  # type: ignore[arg-type]


def test_invalid_toml_is_reported(tmp_path, robot):
    from flatslip.models.spec import read_spec

    folder = tmp_path / "point_biped"
    folder.mkdir()
    text = (robot.urdf_path.parent / "robot.toml").read_text(encoding="utf-8")
    (folder / "robot.toml").write_text(text.replace("mass = 6.6 ", "mass = 6.0 ", 1), encoding="utf-8")
    with pytest.raises(InvalidInputError, match="total_mass"):
        read_spec(folder)
    shutil.rmtree(folder)
    folder.mkdir()
    (folder / "robot.toml").write_text(text.replace("knee = 1.427", "knee = 3.0", 1), encoding="utf-8")
    with pytest.raises(InvalidInputError, match="outside"):
        read_spec(folder)


# -------------------------------------------------------------- collision set


# Joint configurations with the base high in the air, chosen so that different
# geom pairs overlap: legs crossed at the thighs, at the shanks and feet, thighs
# folded into the base, knees folded into the thighs.
_COLLISION_CASES = [
    [0.0, -0.723, 1.427, 0.0, -0.723, 1.427],
    [-0.6, 0.0, 0.2, 0.6, 0.0, 0.2],
    [-0.6, 1.2, 0.2, 0.6, 1.2, 0.2],
    [-0.6, 0.0, 2.6, 0.6, 0.0, 2.6],
    [-0.6, -2.0, 2.6, 0.6, -2.0, 2.6],
]


def test_collision_sets_agree(robot):
    """Both engines report the same self-contacts; only cross-leg pairs ever touch."""
    p, cid = _pybullet_connect()
    try:
        body, joints, links = _pybullet_load(p, cid, robot)
        m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
        d = mujoco.MjData(m)
        overlapping_base = False
        crossing = False
        for q in _COLLISION_CASES:
            _pybullet_place(p, cid, body, joints, (0.0, 0.0, 1.0), q)
            p.performCollisionDetection(physicsClientId=cid)
            pb = {
                tuple(sorted((links[c[3]], links[c[4]])))
                for c in p.getContactPoints(body, body, physicsClientId=cid)
            }
            # getClosestPoints ignores the collision filter: the raw geometric overlaps.
            overlaps = {
                tuple(sorted((links[a], links[b])))
                for a, b in itertools.combinations(links, 2)
                if p.getClosestPoints(body, body, 0.0, a, b, physicsClientId=cid)
            }
            overlapping_base |= any("base" in pair for pair in overlaps)
            d.qpos[:7] = (0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
            for name, value in zip(JOINT_NAMES, q):
                d.qpos[m.joint(name).qposadr[0]] = value
            mujoco.mj_forward(m, d)
            mj = {
                tuple(sorted((m.body(m.geom_bodyid[c.geom1]).name, m.body(m.geom_bodyid[c.geom2]).name)))
                for c in d.contact[: d.ncon]
            }
            assert pb == mj, f"q={q}: PyBullet {sorted(pb)} vs MuJoCo {sorted(mj)}"
            for a, b in mj:
                assert a.split("_")[0] != b.split("_")[0], f"q={q}: {a}-{b} must not collide"
            crossing |= bool(mj)
        assert crossing and overlapping_base, "the cases no longer exercise the filters; choose new ones"
    finally:
        p.disconnect(physicsClientId=cid)


def test_pybullet_frames_and_friction(robot):
    p, cid = _pybullet_connect()
    try:
        body, joints, links = _pybullet_load(p, cid, robot)
        for name in JOINT_NAMES:
            info = p.getJointInfo(body, joints[name], physicsClientId=cid)
            assert info[6] == 0.0 and info[7] == 0.0, f"{name}: damping/friction must be zero"
        by_name = {n: i for i, n in links.items()}
        for foot in robot.foot_links:
            assert p.getDynamicsInfo(body, by_name[foot], physicsClientId=cid)[1] == pytest.approx(robot.mu)
        # The documented caveat: the base's inertial frame is rotated, so the
        # raw PyBullet base orientation is not the URDF base orientation.
        local_orn = p.getDynamicsInfo(body, -1, physicsClientId=cid)[4]
        assert abs(abs(local_orn[3]) - 1.0) > 1e-3
    finally:
        p.disconnect(physicsClientId=cid)
