"""The terrain provider ``map``: the scenario's ``[terrain]`` as known ground truth.

A :class:`~flatslip.core.terrain.TerrainHeightMap` (height, normal and friction exactly as the
engines have them); on a scenario without terrain, the flat floor (a map that knows it is flat,
which changes nothing the planners do). A perception plugin would supply the same
:class:`~flatslip.core.terrain.HeightMap` from measurements instead.
"""

from __future__ import annotations

from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import TerrainProvider
from flatslip.core.terrain import TerrainHeightMap, TerrainSpec


class MapTerrain(TerrainProvider):
    """The scenario's terrain as a known map (module docstring)."""

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot=None):
        self.robot = robot

    def height_map(self, terrain, ground_friction: float):
        return TerrainHeightMap(terrain if terrain is not None else TerrainSpec(), ground_friction)


@hookimpl
def flatslip_register_components(register):
    register("terrain", "map", MapTerrain, description="the scenario's [terrain] as a known height map")
