"""The reference terrain providers (layer kind ``terrain``).

* ``none`` (the default): blind. The planners know nothing of the ground, whatever the
  scenario's terrain is: the planning stack takes it as level at the last touchdown's contact
  height (z = 0 on flat ground; :meth:`~flatslip.core.control.locomotion.LocomotionStack.set_terrain`).
* ``map``: the scenario's ``[terrain]`` as known ground truth, a
  :class:`~flatslip.core.terrain.TerrainHeightMap` (height, normal and friction exactly as the
  engines have them); on a scenario without terrain, the flat floor (a map that knows it is
  flat, which changes nothing the planners do).
"""

from __future__ import annotations

from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import TerrainProvider
from flatslip.core.terrain import TerrainHeightMap, TerrainSpec


class BlindTerrain(TerrainProvider):
    """No terrain knowledge: :meth:`height_map` is None."""

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot=None):
        self.robot = robot

    def height_map(self, terrain, ground_friction: float):
        return None


class MapTerrain(TerrainProvider):
    """The scenario's terrain as a known map (module docstring)."""

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot=None):
        self.robot = robot

    def height_map(self, terrain, ground_friction: float):
        return TerrainHeightMap(terrain if terrain is not None else TerrainSpec(), ground_friction)


@hookimpl
def flatslip_register_components(register):
    register("terrain", "none", BlindTerrain, description="blind: ground taken as level at the last touchdown")
    register("terrain", "map", MapTerrain, description="the scenario's [terrain] as a known height map")
