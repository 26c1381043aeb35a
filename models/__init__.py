"""Robot models shipped with flatslip.

Each model lives in its own folder, ``models/<name>/``, whose ``robot.toml`` is
the single source of truth; the URDF and MJCF next to it are generated from it
by ``python -m flatslip.models.generate``.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

from flatslip.core.errors import InvalidInputError
from flatslip.core.robot import FEET, JOINT_NAMES, RobotModel

_MODELS_DIR = Path(__file__).resolve().parent

__all__ = ["available_robots", "load_robot", "load_robot_from"]


def available_robots() -> list[str]:
    """Names accepted by :func:`load_robot`, sorted."""
    return sorted(p.parent.name for p in _MODELS_DIR.glob("*/robot.toml"))


def _frozen(values) -> np.ndarray:
    # RobotModel is shared (load_robot is cached): a caller must not be able to
    # edit another caller's limits in place.
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr


def load_robot(name: str = "point_biped") -> RobotModel:
    """Load a shipped robot model.

    Args:
        name: Model folder name, one of :func:`available_robots`.

    Returns:
        The :class:`~flatslip.core.robot.RobotModel`, filled from the model's
        robot.toml; ``nominal_base_height`` comes from forward kinematics of
        the nominal posture. The same (immutable) object is returned for
        repeated calls.

    Raises:
        InvalidInputError: ``name`` is not a shipped model, or its robot.toml
            is invalid.
    """
    if not isinstance(name, str):
        raise InvalidInputError(f"load_robot: name must be a str, got {type(name).__name__} {name!r}")
    return _load(name)


@cache
def _load(name: str) -> RobotModel:
    names = available_robots()
    if name not in names:
        raise InvalidInputError(f"load_robot: unknown robot {name!r}; available robots: {', '.join(names)}")
    return _load_folder(_MODELS_DIR / name)


def load_robot_from(path: str | Path) -> RobotModel:
    """Load a robot model from a folder holding ``robot.toml`` (or that file's path).

    The folder ``<dir>/`` must also hold the generated ``<dir>.urdf`` and ``<dir>.xml``
    (``python -m flatslip.models.generate``), as the shipped models do.

    Raises:
        InvalidInputError: No such folder or file, an invalid robot.toml, or missing
            generated files.
    """
    folder = Path(path)
    if folder.is_file() or folder.name == "robot.toml":
        folder = folder.parent
    if not (folder / "robot.toml").is_file():
        raise InvalidInputError(f"load_robot_from: {str(path)!r} is not a robot.toml or a folder holding one")
    return _load_folder(folder.resolve())


@cache
def _load_folder(folder: Path) -> RobotModel:
    from flatslip.models import spec as _spec

    name = folder.name
    spec = _spec.read_spec(folder)
    urdf, mjcf = folder / f"{name}.urdf", folder / f"{name}.xml"
    for path in (urdf, mjcf):
        if not path.is_file():
            raise InvalidInputError(
                f"load_robot: {path} is missing; run `python -m flatslip.models.generate {name}`"
            )
    joints = [spec.joints[j] for j in JOINT_NAMES]
    base_inertia = _spec.rounded(_spec.solve_base_inertia(spec))
    mass, com, inertia = _spec.composite_inertia(spec, spec.nominal_q, base_inertia)
    height = _spec.nominal_base_height(spec)
    contact = spec.raw["contact"]
    return RobotModel(
        name=name,
        urdf_path=urdf,
        mjcf_path=mjcf,
        joint_names=tuple(JOINT_NAMES),
        foot_links=tuple(f"{side}_foot" for side in FEET),
        base_link="base",
        torque_limits=_frozen([j.torque_limit for j in joints]),
        velocity_limits=_frozen([j.velocity_limit for j in joints]),
        joint_lower=_frozen([j.lower for j in joints]),
        joint_upper=_frozen([j.upper for j in joints]),
        nominal_q=_frozen(spec.nominal_q),
        nominal_base_height=float(height),
        total_mass=float(mass),
        foot_radius=spec.foot_radius,
        hip_offsets=_frozen(spec.hip_offsets),
        leg_lengths=(spec.thigh_length, spec.shank_length),
        mu=float(contact["foot_friction"]),
        nominal_com=_frozen(com),  # base frame, base level
        nominal_com_height=float(height + com[2]),
        nominal_inertia=_frozen(inertia),  # about the CoM at nominal_q, base axes
        base_mass=float(spec.base_mass),
        flexion_offsets=_frozen(spec.flexion_offsets),
    )
