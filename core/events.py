"""What happens during a run, as typed records: run events (faults and fallbacks), the gait
phase, and flatslip's one fall criterion.

A plugin never builds these for the runner by hand: a layer that fails raises
:class:`~flatslip.core.errors.PluginError` (or returns bad values, which the stack checks), and
the stack records a :class:`RunEvent` naming that layer. The control stack reports the
failures it worked around (a failed QP, a planner's solver error) the same way.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from flatslip.core.conventions import tilt_angle
from flatslip.core.interfaces import KINDS

#: Layers an event can name: a component kind, the running controller that drives them, or
#: the runner itself.
EVENT_LAYERS: tuple[str, ...] = (*KINDS, "controller", "runner")

#: A fall: the CoM below this height above the ground under it, m ...
FALL_COM_HEIGHT: float = 0.2
#: ... or the base tilted more than this from upright, rad (45°), or a body other than the
#: feet on the ground.
FALL_TILT: float = math.radians(45.0)


class Phase(enum.IntEnum):
    """The gait phase, as the mode organizer sees it (logged as its integer value)."""

    FLIGHT = 0
    LEFT_STANCE = 1
    RIGHT_STANCE = 2

    @classmethod
    def stance_of(cls, foot: int) -> Phase:
        """The stance phase of ``foot`` (0 left, 1 right)."""
        return cls(foot + 1)

    @property
    def stance_foot(self) -> int | None:
        """The foot in stance (0 left, 1 right), or ``None`` in flight."""
        return None if self is Phase.FLIGHT else int(self) - 1


@dataclass(frozen=True)
class RunEvent:
    """Something that went wrong (or was worked around) during a run.

    Attributes:
        t: Simulated time, s.
        layer: The component kind that failed (:data:`~flatslip.core.interfaces.KINDS`),
            ``"controller"`` or ``"runner"`` (:data:`EVENT_LAYERS`).
        kind: ``"exception"``, ``"non_finite"``, ``"bad_shape"``, ``"qp_failure"``,
            ``"solver_failure"``, ``"diverged"``, ``"interrupted"``, ``"push_not_applied"``, ...
        message: What happened and what was done about it.
        fatal: True when the event stopped the run.
    """

    t: float
    layer: str
    kind: str
    message: str
    fatal: bool = False

    def as_dict(self) -> dict:
        """JSON-friendly view (metrics.json ``events``)."""
        return {"t": float(self.t), "layer": self.layer, "kind": self.kind, "message": self.message,
                "fatal": bool(self.fatal)}


def detect_fall(com_z: float, base_quat: np.ndarray, other_ground_contact: bool = False) -> str | None:
    """Why the robot has fallen, or ``None``: the CoM below :data:`FALL_COM_HEIGHT`, the base
    tilted beyond :data:`FALL_TILT`, or a body other than the feet on the ground.

    Args:
        com_z: CoM height above the ground under it, m (on flat ground its z).
        base_quat: Base orientation, wxyz, shape (4,).
        other_ground_contact: A body other than the feet touches the ground.
    """
    if com_z < FALL_COM_HEIGHT:
        return f"CoM height {com_z:.3f} m below {FALL_COM_HEIGHT} m"
    # Every tick: a quick verdict on Python floats for a base far from the limit (cos of the
    # tilt above cos(FALL_TILT) by 1e-9, millions of times the rounding of this arithmetic), and
    # tilt_angle's exact arccos for anything nearer, as before.
    try:
        w, x, y, z = base_quat.tolist()
        n2 = w * w + x * x + y * y + z * z
        upright = n2 > 0.0 and 1.0 - 2.0 * (x * x + y * y) / n2 > math.cos(FALL_TILT) + 1e-9
    except (AttributeError, ValueError, TypeError):
        upright = False  # not a (4,) array: tilt_angle converts it, or says what is wrong
    tilt = 0.0 if upright else tilt_angle(base_quat)
    if tilt > FALL_TILT:
        return f"base tilt {math.degrees(tilt):.1f} deg above {math.degrees(FALL_TILT):.0f} deg"
    if other_ground_contact:
        return "a body other than the feet touched the ground"
    return None
