"""Terrain maps: eq 46 against a numpy transcription, slopes against finite
differences, the gridded spline against scipy's FITPACK spline."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import RectBivariateSpline

import vehpc as vp

CONSTANTS = dict(a0=0.1, b0=0.08, c0=0.09, d0=0.7, e0=0.04, f0=0.06, g0=1.2, h0=0.05)


def rolling_np(x, y, a0, b0, c0, d0, e0, f0, g0, h0):
    """Eq 46 with its gradient by hand."""
    r = np.sqrt(x**2 + y**2)
    z = (
        a0 * np.sin(0.5 * y)
        + b0 * np.sin(0.5 * x)
        + c0 * np.cos(0.5 * d0 * r)
        + e0 * np.cos(0.5 * y)
        + f0 * np.sin(0.5 * g0 * r)
        + h0 * np.cos(0.5 * x)
    )
    radial = -0.5 * c0 * d0 * np.sin(0.5 * d0 * r) + 0.5 * f0 * g0 * np.cos(
        0.5 * g0 * r
    )
    zx = 0.5 * b0 * np.cos(0.5 * x) - 0.5 * h0 * np.sin(0.5 * x) + radial * x / r
    zy = 0.5 * a0 * np.cos(0.5 * y) - 0.5 * e0 * np.sin(0.5 * y) + radial * y / r
    return z, zx, zy


@eqx.filter_jit
def _map(method, x, y):
    return jax.vmap(method)(x, y)


def batched(method):
    """`method` of a terrain over arrays of points, compiled with the terrain
    as an argument (not folded in as constants)."""
    return lambda x, y: _map(method, x, y)


def points(n=40, seed=0, low=(-20.0, -15.0), high=(60.0, 25.0)):
    p = np.random.default_rng(seed).uniform(low, high, size=(n, 2))
    return p[:, 0], p[:, 1]


def test_rolling_terrain_is_eq_46():
    terrain = vp.terrain.RollingTerrain(**CONSTANTS)
    x, y = points()
    z, zx, zy = rolling_np(x, y, **CONSTANTS)
    np.testing.assert_allclose(
        batched(terrain.height_and_slope)(x, y)[0], z, rtol=1e-13
    )
    slope = batched(terrain.slope)(x, y)
    # Hand-derived gradient: agreement to rounding.
    np.testing.assert_allclose(slope[:, 0], zx, atol=1e-14)
    np.testing.assert_allclose(slope[:, 1], zy, atol=1e-14)


@pytest.mark.parametrize(
    "terrain",
    [
        vp.terrain.RollingTerrain(),
        vp.terrain.RollingTerrain(**CONSTANTS),
        vp.terrain.GriddedTerrain.from_terrain(
            vp.terrain.RollingTerrain(),
            np.linspace(-25, 65, 46),
            np.linspace(-20, 30, 26),
        ),
    ],
    ids=["rolling-default", "rolling", "gridded"],
)
def test_slopes_match_finite_differences(terrain):
    x, y = points(seed=1)
    h = 1e-5

    def height(x, y):
        return batched(terrain.height_and_slope)(x, y)[0]

    fd_x = (height(x + h, y) - height(x - h, y)) / (2 * h)
    fd_y = (height(x, y + h) - height(x, y - h)) / (2 * h)
    z, grad = batched(terrain.height_and_slope)(x, y)
    np.testing.assert_allclose(z, height(x, y), rtol=1e-14)
    # Central differences: truncation h^2 |z'''| / 6 < 1e-11 (|z'''| < 1 for
    # both terrains), rounding eps |z| / h ~ 1e-11.
    np.testing.assert_allclose(grad[:, 0], fd_x, atol=1e-9)
    np.testing.assert_allclose(grad[:, 1], fd_y, atol=1e-9)


def test_flat_terrain():
    flat = vp.terrain.FlatTerrain(elevation=1.5)
    z, grad = flat.height_and_slope(3.0, -2.0)
    assert float(z) == 1.5
    np.testing.assert_array_equal(grad, [0.0, 0.0])


def test_gridded_matches_scipy_spline():
    """The not-a-knot tensor spline is FITPACK's interpolating spline (s = 0)."""
    rng = np.random.default_rng(2)
    xs = np.cumsum(rng.uniform(0.5, 1.5, 12))  # non-uniform on purpose
    ys = np.cumsum(rng.uniform(0.5, 1.5, 9)) - 3.0
    z = rng.normal(size=(12, 9))
    grid = vp.terrain.GriddedTerrain(xs, ys, z)
    ref = RectBivariateSpline(xs, ys, z, s=0)
    x = rng.uniform(xs[0], xs[-1], 60)
    y = rng.uniform(ys[0], ys[-1], 60)
    x[:3], y[:3] = xs[[0, 4, -1]], ys[[0, 5, -1]]  # knots and corners too
    z_ours, grad = batched(grid.height_and_slope)(x, y)
    # Two algorithms for one interpolant: agreement to rounding (data O(1)).
    np.testing.assert_allclose(z_ours, ref.ev(x, y), atol=1e-11)
    np.testing.assert_allclose(grad[:, 0], ref.ev(x, y, dx=1), atol=1e-10)
    np.testing.assert_allclose(grad[:, 1], ref.ev(x, y, dy=1), atol=1e-10)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    at_knots = batched(grid.height)(gx.ravel(), gy.ravel()).reshape(z.shape)
    np.testing.assert_allclose(at_knots, z, atol=1e-12)


def test_gridded_is_exact_on_bicubics():
    """A not-a-knot cubic spline reproduces cubics, so bicubics exactly."""
    xs = np.array([0.0, 0.7, 1.5, 2.0, 3.1, 4.0])
    ys = np.array([-1.0, 0.0, 0.4, 1.3, 2.0])

    def cubic(x, y):
        return 0.3 + x - 0.2 * x**3 + 0.5 * x * y**2 - 0.1 * x**3 * y**3 + y**3

    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    grid = vp.terrain.GriddedTerrain(xs, ys, cubic(gx, gy))
    x, y = points(25, seed=3, low=(0.0, -1.0), high=(4.0, 2.0))
    np.testing.assert_allclose(
        batched(grid.height_and_slope)(x, y)[0], cubic(x, y), atol=1e-12
    )


def test_gridded_converges_at_fourth_order():
    """Height error O(h^4), slope error O(h^3) for a smooth map."""
    terrain = vp.terrain.RollingTerrain(**CONSTANTS)
    x, y = points(200, seed=4, low=(1.0, 1.0), high=(39.0, 19.0))
    z, zx, zy = rolling_np(x, y, **CONSTANTS)
    errors = []
    for h in (1.0, 0.5):
        grid = vp.terrain.GriddedTerrain.from_terrain(
            terrain, np.arange(0.0, 40.0 + h / 2, h), np.arange(0.0, 20.0 + h / 2, h)
        )
        zg, grad = batched(grid.height_and_slope)(x, y)
        errors.append(
            (np.abs(zg - z).max(), np.abs(grad - np.stack([zx, zy], 1)).max())
        )
    (z1, s1), (z2, s2) = errors
    assert z1 / z2 > 10.0, errors  # 16 asymptotically
    assert s1 / s2 > 5.0, errors  # 8 asymptotically
    assert z2 < 1e-4 and s2 < 1e-3, errors


@pytest.mark.parametrize(
    "xs, ys, z, match",
    [
        (np.arange(5.0), np.arange(6.0), np.zeros((6, 5)), "looks transposed"),
        (np.arange(5.0), np.arange(6.0), np.zeros((5, 7)), r"shape \(len\(xs\)"),
        (np.arange(5.0), np.arange(6.0), np.zeros(30), r"shape \(len\(xs\)"),
        (
            np.array([0.0, 1.0, 1.0, 2.0, 3.0]),
            np.arange(6.0),
            np.zeros((5, 6)),
            "`xs` must be strictly increasing; xs\\[1\\]",
        ),
        (
            np.arange(5.0),
            np.arange(6.0)[::-1],
            np.zeros((5, 6)),
            "`ys` must be strictly",
        ),
        (np.arange(3.0), np.arange(6.0), np.zeros((3, 6)), "at least 4 grid points"),
        (np.zeros((5, 1)), np.arange(6.0), np.zeros((5, 6)), "`xs` must be a 1-D"),
        (np.arange(5.0), np.arange(6.0), np.full((5, 6), np.nan), "must be finite"),
        (
            np.array([0.0, 1.0, np.inf, 4.0]),
            np.arange(6.0),
            np.zeros((4, 6)),
            "`xs` must be finite",
        ),
    ],
)
def test_gridded_bad_input(xs, ys, z, match):
    with pytest.raises(ValueError, match=match):
        vp.terrain.GriddedTerrain(xs, ys, z)


def test_from_terrain_needs_a_terrain():
    with pytest.raises(TypeError, match="AbstractTerrain"):
        vp.terrain.GriddedTerrain.from_terrain(
            lambda x, y: x, np.arange(5.0), np.arange(5.0)
        )


def test_gridded_gradient_reaches_elevation():
    """The interpolant is linear in the elevation array."""
    xs, ys = np.arange(6.0), np.arange(5.0)
    z = jnp.asarray(np.random.default_rng(5).normal(size=(6, 5)))

    def at(z):
        return vp.terrain.GriddedTerrain(xs, ys, z).height(2.3, 1.7)

    g = jax.grad(at)(z)
    np.testing.assert_allclose(jnp.sum(g * z), at(z), rtol=1e-12)
