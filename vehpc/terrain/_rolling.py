"""The analytic rolling terrain of paper eq 46."""

import jax.numpy as jnp
from jaxtyping import Array

from .._statistics import safe_sqrt
from ._base import AbstractTerrain


class RollingTerrain(AbstractTerrain):
    """Rolling terrain built from trigonometric terms (paper eq 46):

        z(x, y) = A0 sin(0.5 y) + B0 sin(0.5 x) + C0 cos(0.5 D0 r)
                  + E0 cos(0.5 y) + F0 sin(0.5 G0 r) + H0 cos(0.5 x),
        r = sqrt(x^2 + y^2).

    The paper leaves the constants open. The defaults are ours, chosen for
    gentle rolling terrain: amplitudes of 0.05-0.10 m on wavelengths of
    2 pi / k = 10-21 m (k = 0.3 ... 0.65 /m), so slopes stay below 0.12 and the
    terrain roll angle between two wheels 1.56 m apart stays within about 6
    degrees (up to 5.2 degrees, body roll 5.4, along the default path of
    `vehpc.models.RollYawVehicle` over 10 s).
    Elevation in metres, `x`, `y` in metres, z up.

    `sin(0.5 G0 r)` has a cone point at the origin (its gradient is undefined
    there; autodiff gives 0 at exactly `r = 0`): keep paths away from
    `(0, 0)` when `F0 != 0`. `cos(0.5 D0 r)` is smooth everywhere.

    **Arguments:** `a0, b0, c0, d0, e0, f0, g0, h0`, the paper's
    `A0, B0, C0, D0, E0, F0, G0, H0` (amplitudes in metres, `d0`, `g0`
    dimensionless).
    """

    a0: float | Array = 0.10
    b0: float | Array = 0.08
    c0: float | Array = 0.08
    d0: float | Array = 0.6
    e0: float | Array = 0.05
    f0: float | Array = 0.05
    g0: float | Array = 1.3
    h0: float | Array = 0.05

    def height(self, x, y):
        x = jnp.asarray(x, dtype=float)
        y = jnp.asarray(y, dtype=float)
        r = safe_sqrt(x**2 + y**2)
        return (
            self.a0 * jnp.sin(0.5 * y)
            + self.b0 * jnp.sin(0.5 * x)
            + self.c0 * jnp.cos(0.5 * self.d0 * r)
            + self.e0 * jnp.cos(0.5 * y)
            + self.f0 * jnp.sin(0.5 * self.g0 * r)
            + self.h0 * jnp.cos(0.5 * x)
        )
