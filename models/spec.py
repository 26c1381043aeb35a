"""Parsed robot.toml plus the rigid-body arithmetic both the generator and
:func:`flatslip.models.load_robot` need.

The kinematics here is deliberately plain numpy written straight from the TOML
layout rather than from the generated files: the tests then check the URDF and
MJCF, as loaded by MuJoCo, PyBullet and pinocchio, against an independent
computation instead of against themselves.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flatslip.core.errors import InvalidInputError
from flatslip.core.robot import JOINT_NAMES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised only on Python 3.10
    import tomli as tomllib

#: Leg joints in chain order; the canonical names prefix these with the side.
LEG_JOINTS: tuple[str, str, str] = ("hip_abad", "hip_flexion", "knee")
#: Leg links in chain order; the child link of LEG_JOINTS[i] is LEG_LINKS[i].
LEG_LINKS: tuple[str, str, str, str] = ("hip", "thigh", "shank", "foot")
#: y-sign of each side, in the order of flatslip.core.robot.FEET.
SIDES: tuple[tuple[str, float], ...] = (("left", 1.0), ("right", -1.0))

_MIRROR = np.diag([1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Link:
    """One rigid body: mass, CoM and inertia about the CoM, both in the link frame."""

    name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class Joint:
    """A revolute joint as the canonical arrays need it."""

    name: str
    axis: np.ndarray
    lower: float
    upper: float
    torque_limit: float
    velocity_limit: float


@dataclass(frozen=True)
class RobotSpec:
    """Everything robot.toml says, validated, with the right leg already mirrored."""

    name: str
    folder: Path
    raw: dict
    base_mass: float
    links: dict[str, Link]  # leg links only, keyed by e.g. "left_thigh"
    joints: dict[str, Joint]  # keyed by canonical joint name
    hip_offsets: np.ndarray  # (2, 3)
    flexion_offsets: np.ndarray  # (2, 3)
    thigh_length: float
    shank_length: float
    foot_radius: float
    nominal_q: np.ndarray  # (6,) canonical order

    @property
    def target_mass(self) -> float:
        return float(self.raw["targets"]["total_mass"])

    @property
    def target_inertia(self) -> np.ndarray:
        return np.diag(_floats(self.raw["targets"], "composite_inertia", 3, "targets"))

    @property
    def leg_mass(self) -> float:
        return sum(link.mass for link in self.links.values())

    @property
    def total_mass(self) -> float:
        return self.base_mass + self.leg_mass


def fmt(*values: float) -> str:
    """Space-separated numbers with 10 significant digits, as the generated files spell them.

    Ten digits keep the solved base inertia far below any tolerance while
    making the bytes independent of last-ulp differences between numpy builds.
    """
    out = []
    for v in values:
        s = f"{float(v) + 0.0:.10g}"  # + 0.0 turns -0.0 into 0.0
        out.append("0" if s in ("-0", "0") else s)
    return " ".join(out)


def rounded(arr) -> np.ndarray:
    """The values exactly as the generated files hold them."""
    return np.array([float(fmt(v)) for v in np.ravel(arr)]).reshape(np.shape(arr))


def _get(table: dict, key: str, where: str):
    try:
        return table[key]
    except (KeyError, TypeError):
        raise InvalidInputError(f"robot.toml: missing key '{key}' in [{where}]") from None


def _float(table: dict, key: str, where: str, positive: bool = False) -> float:
    value = _get(table, key, where)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInputError(f"robot.toml: [{where}] {key} must be a number, got {value!r}")
    if positive and not value > 0:
        raise InvalidInputError(f"robot.toml: [{where}] {key} must be > 0, got {value!r}")
    return float(value)


def _floats(table: dict, key: str, n: int, where: str) -> np.ndarray:
    value = _get(table, key, where)
    arr = np.asarray(value, dtype=float) if isinstance(value, list) else None
    if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"robot.toml: [{where}] {key} must be a list of {n} numbers, got {value!r}")
    return arr


def shape_inertia(shape: dict, mass: float, where: str) -> np.ndarray:
    """Inertia about the CoM of a uniform solid primitive, as a 3x3 tensor."""
    kind = _get(shape, "shape", where)
    if kind == "sphere":
        r = _float(shape, "radius", where, positive=True)
        return np.eye(3) * (0.4 * mass * r * r)
    if kind == "cylinder":
        r = _float(shape, "radius", where, positive=True)
        h = _float(shape, "length", where, positive=True)
        axis = _get(shape, "axis", where)
        if axis not in ("x", "y", "z"):
            raise InvalidInputError(f"robot.toml: [{where}] axis must be 'x', 'y' or 'z', got {axis!r}")
        transverse = mass * (3.0 * r * r + h * h) / 12.0
        diag = np.full(3, transverse)
        diag["xyz".index(axis)] = 0.5 * mass * r * r
        return np.diag(diag)
    raise InvalidInputError(f"robot.toml: [{where}] shape must be 'sphere' or 'cylinder', got {kind!r}")


def read_spec(folder: Path) -> RobotSpec:
    """Parse and validate ``folder/robot.toml``."""
    path = Path(folder) / "robot.toml"
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise InvalidInputError(f"no robot.toml in {folder}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"{path}: {exc}") from exc

    leg = _get(raw, "leg", "")
    hip = _floats(leg, "hip_offset", 3, "leg")
    flex = _floats(leg, "flexion_offset", 3, "leg")
    if hip[1] <= 0:
        raise InvalidInputError("robot.toml: [leg] hip_offset describes the left leg, its y must be > 0")

    links: dict[str, Link] = {}
    for side, sign in SIDES:
        mirror = np.diag([1.0, sign, 1.0])
        for part in LEG_LINKS:
            where = f"leg.{part}"
            table = _get(leg, part, "leg")
            mass = _float(table, "mass", where, positive=True)
            com = _floats(table, "com", 3, where)
            inertia = shape_inertia(_get(table, "inertia", where), mass, where)
            links[f"{side}_{part}"] = Link(f"{side}_{part}", mass, mirror @ com, mirror @ inertia @ mirror)

    joints: dict[str, Joint] = {}
    joint_tables = _get(raw, "joints", "")
    nominal_table = _get(raw, "nominal", "")
    nominal = []
    for name in JOINT_NAMES:
        side, short = name.split("_", 1)
        where = f"joints.{short}"
        table = _get(joint_tables, short, "joints")
        axis = _floats(table, "axis", 3, where)
        if not np.isclose(np.linalg.norm(axis), 1.0) or np.count_nonzero(axis) != 1:
            raise InvalidInputError(f"robot.toml: [{where}] axis must be a unit coordinate axis, got {axis}")
        lower, upper = _float(table, "lower", where), _float(table, "upper", where)
        if not lower < upper:
            raise InvalidInputError(f"robot.toml: [{where}] needs lower < upper, got {lower} >= {upper}")
        q0 = _float(nominal_table, short, "nominal")
        if not lower <= q0 <= upper:
            raise InvalidInputError(f"robot.toml: [nominal] {short}={q0} lies outside [{lower}, {upper}]")
        nominal.append(q0)
        joints[name] = Joint(
            name,
            axis,
            lower,
            upper,
            _float(table, "torque_limit", where, positive=True),
            _float(table, "velocity_limit", where, positive=True),
        )

    spec = RobotSpec(
        name=str(_get(raw, "name", "")),
        folder=Path(folder),
        raw=raw,
        base_mass=_float(_get(raw, "base", ""), "mass", "base", positive=True),
        links=links,
        joints=joints,
        hip_offsets=np.array([hip, _MIRROR @ hip]),
        flexion_offsets=np.array([flex, _MIRROR @ flex]),
        thigh_length=_float(leg, "thigh_length", "leg", positive=True),
        shank_length=_float(leg, "shank_length", "leg", positive=True),
        foot_radius=_float(leg, "foot_radius", "leg", positive=True),
        nominal_q=np.array(nominal),
    )
    if spec.name != Path(folder).name:
        raise InvalidInputError(f"robot.toml: name={spec.name!r} must equal its folder name {Path(folder).name!r}")
    if abs(spec.total_mass - spec.target_mass) > 1e-9:
        raise InvalidInputError(
            f"robot.toml: base {spec.base_mass} kg + legs {spec.leg_mass} kg = {spec.total_mass} kg, "
            f"but [targets] total_mass is {spec.target_mass} kg"
        )
    return spec


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def link_poses(spec: RobotSpec, q) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World pose (position, rotation) of every leg link frame, base at the origin and level.

    The foot frame origin is the foot-sphere centre.
    """
    q = np.asarray(q, dtype=float)
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for i, (side, _) in enumerate(SIDES):
        offsets = (spec.hip_offsets[i], spec.flexion_offsets[i], np.array([0.0, 0.0, -spec.thigh_length]))
        p, rot = np.zeros(3), np.eye(3)
        for j, short in enumerate(LEG_JOINTS):
            joint = spec.joints[f"{side}_{short}"]
            p = p + rot @ offsets[j]
            rot = rot @ _axis_rotation(joint.axis, q[3 * i + j])
            poses[f"{side}_{LEG_LINKS[j]}"] = (p, rot)
        poses[f"{side}_foot"] = (p + rot @ np.array([0.0, 0.0, -spec.shank_length]), rot)
    return poses


def _about(point_mass: float, r: np.ndarray) -> np.ndarray:
    """Parallel-axis term of a point mass at offset r."""
    return point_mass * (float(r @ r) * np.eye(3) - np.outer(r, r))


def legs_about(spec: RobotSpec, q, point: np.ndarray) -> np.ndarray:
    """Inertia of both legs about ``point`` (base frame, base level at the origin)."""
    total = np.zeros((3, 3))
    for name, (p, rot) in link_poses(spec, q).items():
        link = spec.links[name]
        total += rot @ link.inertia @ rot.T + _about(link.mass, p + rot @ link.com - point)
    return total


def com(spec: RobotSpec, q) -> np.ndarray:
    """Whole-body CoM in the base frame (the base CoM is the base origin)."""
    moment = np.zeros(3)
    for name, (p, rot) in link_poses(spec, q).items():
        link = spec.links[name]
        moment += link.mass * (p + rot @ link.com)
    return moment / spec.total_mass


def solve_base_inertia(spec: RobotSpec) -> np.ndarray:
    """Base inertia about its CoM that makes the nominal composite inertia equal the target.

    The legs are fixed by their own masses and shapes, so the base absorbs the
    difference: target minus the legs about the whole-body CoM minus the base's
    own parallel-axis term. The legs hang forward of and below the CoM, so the
    result has a non-zero Ixz that cancels the legs' product of inertia.
    """
    c = com(spec, spec.nominal_q)
    base = spec.target_inertia - legs_about(spec, spec.nominal_q, c) - _about(spec.base_mass, -c)
    base = 0.5 * (base + base.T)
    # The robot is mirror-symmetric in y, so Ixy and Iyz are exactly zero; what
    # arithmetic leaves there (~1e-19) is round-off that would only clutter the files.
    base[np.abs(base) < 1e-12] = 0.0
    eig = np.linalg.eigvalsh(base)
    if eig[0] <= 0 or eig[0] + eig[1] < eig[2]:
        raise InvalidInputError(
            f"robot.toml: Table I inertia is unreachable with these legs: the base would need "
            f"principal moments {eig}, which no rigid body has (must be > 0 and obey the triangle inequality)"
        )
    return base


def composite_inertia(spec: RobotSpec, q, base_inertia: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, CoM in the base frame, inertia about the CoM in base axes) at joint angles q."""
    c = com(spec, q)
    inertia = base_inertia + _about(spec.base_mass, -c) + legs_about(spec, q, c)
    return spec.total_mass, c, inertia


def nominal_base_height(spec: RobotSpec) -> float:
    """Base origin height with the base level and both feet touching flat ground at nominal_q."""
    poses = link_poses(spec, spec.nominal_q)
    z_left, z_right = poses["left_foot"][0][2], poses["right_foot"][0][2]
    if abs(z_left - z_right) > 1e-9:
        raise InvalidInputError(
            f"robot.toml: [nominal] puts the feet at different heights ({z_left:.6f} m vs {z_right:.6f} m), "
            "so both cannot touch flat ground with a level base"
        )
    return spec.foot_radius - 0.5 * (z_left + z_right)
