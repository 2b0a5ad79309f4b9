"""The terrain interface: an elevation `z(x, y)` with slopes by autodiff."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Real


class AbstractTerrain(eqx.Module):
    """A terrain elevation map `z(x, y)` in metres over the inertial plane.

    Subclasses implement `height` for scalar `x`, `y`; it must be differentiable
    (at least C1) wherever a vehicle drives, since the slopes are `jax.grad` of
    it. `height_and_slope` and `slope` are derived, not overridden.
    """

    @abc.abstractmethod
    def height(
        self, x: Real[ArrayLike, ""], y: Real[ArrayLike, ""]
    ) -> Float[Array, ""]:
        """Elevation at the planar point `(x, y)` (z up)."""

    def height_and_slope(
        self, x: Real[ArrayLike, ""], y: Real[ArrayLike, ""]
    ) -> tuple[Float[Array, ""], Float[Array, "2"]]:
        """`(z, (dz/dx, dz/dy))` at `(x, y)`, the slopes by `jax.grad`.

        **Arguments:**

        - `x`, `y`: scalar planar coordinates in metres.

        **Returns:** the elevation and its gradient, shape `(2,)`.
        """
        xy = jnp.stack([jnp.asarray(x, dtype=float), jnp.asarray(y, dtype=float)])
        return jax.value_and_grad(lambda p: self.height(p[0], p[1]))(xy)

    def slope(
        self, x: Real[ArrayLike, ""], y: Real[ArrayLike, ""]
    ) -> Float[Array, "2"]:
        """`(dz/dx, dz/dy)` at `(x, y)`, by `jax.grad` of `height`."""
        return self.height_and_slope(x, y)[1]


class FlatTerrain(AbstractTerrain):
    """A level plane at elevation `elevation` (0 by default): no disturbance."""

    elevation: float | Array = 0.0

    def height(self, x, y):
        del x, y
        return jnp.asarray(self.elevation, dtype=float)
