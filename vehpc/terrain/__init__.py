"""Terrain elevation maps `z(x, y)` for the vehicle models.

`RollingTerrain` is the analytic rolling terrain of paper eq 46; `GriddedTerrain`
interpolates an elevation array (a LIDAR-style map) with a C2 bicubic spline.
Both give slopes by `jax.grad` of `height`.
"""

from ._base import AbstractTerrain as AbstractTerrain, FlatTerrain as FlatTerrain
from ._gridded import GriddedTerrain as GriddedTerrain
from ._rolling import RollingTerrain as RollingTerrain
