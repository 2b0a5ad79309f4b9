"""A terrain from an elevation array, interpolated by a C2 bicubic spline."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._misc import check_value, require_concrete
from ._base import AbstractTerrain

# Not-a-knot end conditions need two interior knots per axis.
_MIN_POINTS = 4


def _axis(name: str, value) -> np.ndarray:
    require_concrete(name, value, "a GriddedTerrain")
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(
            f"`{name}` must be a 1-D array of grid coordinates, got shape {arr.shape}"
        )
    if arr.shape[0] < _MIN_POINTS:
        raise ValueError(
            f"`{name}` needs at least {_MIN_POINTS} grid points for the bicubic "
            f"spline, got {arr.shape[0]}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite")
    steps = np.diff(arr)
    if not np.all(steps > 0):
        k = int(np.argmin(steps > 0))
        raise ValueError(
            f"`{name}` must be strictly increasing; {name}[{k}] = {arr[k]} is not "
            f"below {name}[{k + 1}] = {arr[k + 1]}"
        )
    return arr


def knot_slopes(x: Float[np.ndarray, " n"]) -> Float[np.ndarray, "n n"]:
    """The matrix `D` with `D @ f` = slopes at the knots `x` of the not-a-knot
    cubic spline through the values `f`.

    Interior rows are the continuity of the second derivative,
    `h_i m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_{i-1} m_{i+1}
    = 3 (h_i d_{i-1} + h_{i-1} d_i)` with `h_i = x_{i+1} - x_i` and divided
    differences `d_i`; the end rows make the third derivative continuous at
    the second and the second-to-last knot (not-a-knot).
    """
    n = x.shape[0]
    h = np.diff(x)
    # divided differences d = S @ f
    s = np.zeros((n - 1, n))
    s[np.arange(n - 1), np.arange(n - 1)] = -1.0 / h
    s[np.arange(n - 1), np.arange(1, n)] = 1.0 / h
    a = np.zeros((n, n))
    b = np.zeros((n, n - 1))
    for i in range(1, n - 1):
        a[i, i - 1] = h[i]
        a[i, i] = 2.0 * (h[i - 1] + h[i])
        a[i, i + 1] = h[i - 1]
        b[i, i - 1] = 3.0 * h[i]
        b[i, i] = 3.0 * h[i - 1]
    w = h[0] + h[1]
    a[0, 0], a[0, 1] = h[1], w
    b[0, 0] = (h[0] + 2.0 * w) * h[1] / w
    b[0, 1] = h[0] ** 2 / w
    w = h[-1] + h[-2]
    a[-1, -1], a[-1, -2] = h[-2], w
    b[-1, -2] = h[-1] ** 2 / w
    b[-1, -1] = (2.0 * w + h[-1]) * h[-2] / w
    return np.linalg.solve(a, b @ s)


@eqx.filter_jit
def _heights(terrain, x, y):
    return jax.vmap(terrain.height)(x, y)


def _hermite(x, knots):
    """Cell index and the value / slope weights of the cubic Hermite basis."""
    n = knots.shape[0]
    i = jnp.clip(jnp.searchsorted(knots, x, side="right") - 1, 0, n - 2)
    width = knots[i + 1] - knots[i]
    t = (x - knots[i]) / width
    t2, t3 = t * t, t * t * t
    values = jnp.stack([2 * t3 - 3 * t2 + 1, -2 * t3 + 3 * t2])
    slopes = width * jnp.stack([t3 - 2 * t2 + t, t3 - t2])
    return i, values, slopes


class GriddedTerrain(AbstractTerrain):
    """Elevation given on a rectilinear grid, as from a LIDAR elevation map.

    `elevation[i, j]` is the height at `(xs[i], ys[j])` ("ij" indexing, as
    `np.meshgrid(xs, ys, indexing="ij")`). Between the grid points the terrain
    is the tensor-product cubic spline with not-a-knot end conditions: C2, so
    its slopes (by `jax.grad`) are C1 and the vehicle's vector field is smooth
    enough for adaptive solvers. It is evaluated cell by cell in Hermite form,
    from the values and the spline's knot derivatives `z_x, z_y, z_xy`
    (computed once here by two linear solves of size `len(xs)` and `len(ys)`).
    For a smooth map sampled at spacing `h` the interpolation error is
    `O(h^4)` in the height and `O(h^3)` in the slope.

    Outside the grid the edge cells' cubics are continued: cover the whole
    path with the grid.

    **Arguments:**

    - `xs`: shape `(nx,)`, strictly increasing, at least 4 points.
    - `ys`: shape `(ny,)`, strictly increasing, at least 4 points.
    - `elevation`: shape `(nx, ny)`, finite, metres. It may be a JAX array
      (the interpolant is linear in it, so gradients reach it).
    """

    xs: Float[Array, " nx"]
    ys: Float[Array, " ny"]
    elevation: Float[Array, "nx ny"]
    z_x: Float[Array, "nx ny"]
    z_y: Float[Array, "nx ny"]
    z_xy: Float[Array, "nx ny"]

    def __init__(
        self,
        xs: Float[ArrayLike, " nx"],
        ys: Float[ArrayLike, " ny"],
        elevation: Float[ArrayLike, "nx ny"],
    ):
        xs_np = _axis("xs", xs)
        ys_np = _axis("ys", ys)
        expect = (xs_np.shape[0], ys_np.shape[0])
        shape = tuple(np.shape(elevation))
        if shape != expect:
            hint = (
                " (it looks transposed: index it as elevation[i, j] at (xs[i], ys[j]))"
                if shape == expect[::-1]
                else ""
            )
            raise ValueError(
                f"`elevation` must have shape (len(xs), len(ys)) = {expect}, got "
                f"{shape}{hint}"
            )
        z = check_value(
            lambda v: True,
            jnp.asarray(elevation, dtype=float),
            "`elevation` must be finite",
        )
        dx = jnp.asarray(knot_slopes(xs_np))
        dy = jnp.asarray(knot_slopes(ys_np))
        self.xs = jnp.asarray(xs_np)
        self.ys = jnp.asarray(ys_np)
        self.elevation = z
        self.z_x = dx @ z
        self.z_y = z @ dy.T
        self.z_xy = dx @ z @ dy.T

    @classmethod
    def from_terrain(
        cls,
        terrain: AbstractTerrain,
        xs: Float[ArrayLike, " nx"],
        ys: Float[ArrayLike, " ny"],
    ) -> "GriddedTerrain":
        """`terrain` sampled on the grid `xs` x `ys` and interpolated."""
        if not isinstance(terrain, AbstractTerrain):
            raise TypeError(
                f"`terrain` must be a vehpc.terrain.AbstractTerrain, got "
                f"{type(terrain)}"
            )
        xs_np, ys_np = _axis("xs", xs), _axis("ys", ys)
        gx, gy = np.meshgrid(xs_np, ys_np, indexing="ij")
        z = _heights(terrain, jnp.asarray(gx.ravel()), jnp.asarray(gy.ravel()))
        return cls(xs_np, ys_np, z.reshape(gx.shape))

    def height(self, x, y):
        x = jnp.asarray(x, dtype=float)
        y = jnp.asarray(y, dtype=float)
        i, vx, sx = _hermite(x, self.xs)
        j, vy, sy = _hermite(y, self.ys)

        def cell(a):
            return jax.lax.dynamic_slice(a, (i, j), (2, 2))

        return (
            vx @ cell(self.elevation) @ vy
            + sx @ cell(self.z_x) @ vy
            + vx @ cell(self.z_y) @ sy
            + sx @ cell(self.z_xy) @ sy
        )
