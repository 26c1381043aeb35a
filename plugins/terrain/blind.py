"""The terrain provider ``none`` (the default): blind.

The planners know nothing of the ground, whatever the scenario's terrain is: the planning stack
takes it as level at the last touchdown's contact height (z = 0 on flat ground;
:meth:`~flatslip.core.control.locomotion.LocomotionStack.set_terrain`).
"""

from __future__ import annotations

from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import TerrainProvider


class BlindTerrain(TerrainProvider):
    """No terrain knowledge: :meth:`height_map` is None."""

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot=None):
        self.robot = robot

    def height_map(self, terrain, ground_friction: float):
        return None


@hookimpl
def flatslip_register_components(register):
    register("terrain", "none", BlindTerrain, description="blind: ground taken as level at the last touchdown")
