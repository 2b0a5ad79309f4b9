"""Small models and independent references shared by the tests."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import vehpc as vp


def traced_capacities(monkeypatch):
    """The element capacity of every trace of adaptive MEgPC's window loop,
    from now on (a fresh compiled copy of it, so no earlier trace is reused)."""
    from vehpc._megpc import _adaptive

    traced = []
    body = _adaptive._advance.__wrapped__

    def counting(fixed, history, y, dt):
        traced.append(fixed[4].xi.shape[0])
        return body(fixed, history, y, dt)

    monkeypatch.setattr(
        _adaptive, "_advance", eqx.filter_jit(counting, donate="all-except-first")
    )
    return traced


def tree_allclose(x, y, *, rtol=1e-5, atol=1e-8):
    same = jax.tree.structure(x) == jax.tree.structure(y)
    return same and all(
        np.allclose(a, b, rtol=rtol, atol=atol)
        for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y), strict=True)
    )


class Decay(vp.AbstractModel):
    """dy/dt = -k y, y(0) = y0: moments known in closed form for many laws of k."""

    k: float | jax.Array = 1.0
    y0: float | jax.Array = 1.0

    def vector_field(self, t, y):
        return -self.k * y

    def initial_state(self):
        return jnp.stack([jnp.asarray(self.y0, dtype=float)])


class BlowUp(vp.AbstractModel):
    """dy/dt = k y^2, y(0) = 1: y = 1 / (1 - k t), infinite at t = 1/k."""

    k: float | jax.Array = 0.5

    def vector_field(self, t, y):
        return self.k * y**2

    def initial_state(self):
        return jnp.ones(1)


class Constant(vp.AbstractModel):
    """Constant states `f(a, b, c)` of the model's fields (`f` a scalar, or a
    vector of states)."""

    f: object = eqx.field(static=True)
    a: float | jax.Array = 0.0
    b: float | jax.Array = 0.0
    c: float | jax.Array = 0.0

    def vector_field(self, t, y):
        return jnp.zeros_like(y)

    def initial_state(self):
        args = (jnp.asarray(v, float) for v in (self.a, self.b, self.c))
        return jnp.atleast_1d(self.f(*args))


def ishigami(a, b, c):
    """sin a + 7 sin^2 b + 0.1 c^4 sin a (Ishigami & Homma 1990)."""
    return jnp.sin(a) + 7 * jnp.sin(b) ** 2 + 0.1 * c**4 * jnp.sin(a)


class Polynomial(vp.AbstractModel):
    """A constant state equal to `1 + 2a + 3ab + b^3` (a polynomial of degree 3)."""

    a: float | jax.Array = 0.0
    b: float | jax.Array = 0.0

    def vector_field(self, t, y):
        return jnp.zeros_like(y)

    def initial_state(self):
        a, b = self.a, self.b
        return jnp.stack([jnp.asarray(1.0 + 2.0 * a + 3.0 * a * b + b**3, float)])


def quarter_car_rhs(ks, ku, road, ms=20.0, mu=40.0, c=600.0):
    """Quarter-car right-hand side for scipy, written from eqs 28-29."""

    def rhs(t, y):
        x1, v1, x2, v2 = y
        z = road(t)
        f = ks * (x1 - x2) ** 3 + c * (v1 - v2)
        return [v1, -f / ms, v2, (f + ku * (z - x2)) / mu]

    return rhs


def step_road(height=0.2):
    return lambda t: height


def sine_road(amplitude=0.1, period=1.0):
    return lambda t: amplitude * np.sin(2.0 * np.pi * t / period)


def scipy_solve(rhs, ts, y0, rtol=1e-11, atol=1e-13):
    sol = solve_ivp(
        rhs, (ts[0], ts[-1]), y0, method="DOP853", t_eval=ts, rtol=rtol, atol=atol
    )
    assert sol.success, sol.message
    return sol.y.T


def tensor_gauss_legendre(lows, highs, n):
    """Nodes (physical) and probability weights of an n-point tensor rule."""
    x, w = np.polynomial.legendre.leggauss(n)
    grids = np.meshgrid(*[x] * len(lows), indexing="ij")
    wgrid = np.prod(np.meshgrid(*[w / 2.0] * len(lows), indexing="ij"), axis=0)
    nodes = np.stack(
        [
            0.5 * (lo + hi) + 0.5 * (hi - lo) * g.ravel()
            for lo, hi, g in zip(lows, highs, grids, strict=True)
        ],
        axis=1,
    )
    return nodes, wgrid.ravel()


class KraichnanOrszag(vp.AbstractModel):
    """The Kraichnan-Orszag three-mode problem with y2(0) = 0.1 xi."""

    xi: float | jax.Array = 0.0

    def vector_field(self, t, y):
        y1, y2, y3 = y[0], y[1], y[2]
        return jnp.stack([y1 * y3, -y2 * y3, -(y1**2) + y2**2])

    def initial_state(self):
        return jnp.stack([1.0, 0.1 * jnp.asarray(self.xi, float), 0.0])


def kraichnan_orszag_rhs(t, y):
    return [y[0] * y[2], -y[1] * y[2], -(y[0] ** 2) + y[1] ** 2]


def quarter_car_reference(road, law, n, ts, rtol=1e-11, atol=1e-13, sobol=False):
    """Mean and std of the quarter car over an n x n tensor Gauss rule in (ks,
    ku): Gauss-Legendre for Table 2's uniform laws, Gauss-Hermite for the normal
    ones (sigma_N = sigma_U / 2), all nodes solved by scipy DOP853 as one
    vectorised system (eqs 28-29 written independently of vehpc). With
    `sobol`, also the first-order indices of ks and ku, `Var(E[y | ks]) / Var
    y` and likewise, by the same rule `(times, states)` each."""
    if law == "uniform":
        x, w = np.polynomial.legendre.leggauss(n)
        w = w / 2.0
        ks, ku = 400.0 + 40.0 * x, 2000.0 + 200.0 * x
    else:
        x, w = np.polynomial.hermite_e.hermegauss(n)
        w = w / np.sqrt(2.0 * np.pi)
        ks, ku = 400.0 + 20.0 * x, 2000.0 + 100.0 * x
    ks, ku = (g.ravel() for g in np.meshgrid(ks, ku, indexing="ij"))
    weights = np.outer(w, w).ravel()
    ms, mu, c = 20.0, 40.0, 600.0

    def rhs(t, y):
        x1, v1, x2, v2 = y.reshape(4, -1)
        f = ks * (x1 - x2) ** 3 + c * (v1 - v2)
        return np.concatenate([v1, -f / ms, v2, (f + ku * (road(t) - x2)) / mu])

    sol = solve_ivp(
        rhs,
        (ts[0], ts[-1]),
        np.zeros(4 * ks.size),
        method="DOP853",
        t_eval=ts,
        rtol=rtol,
        atol=atol,
    )
    assert sol.success, sol.message
    ys = sol.y.reshape(4, ks.size, -1).transpose(1, 2, 0)
    mean = np.einsum("k,kts->ts", weights, ys)
    var = np.einsum("k,kts->ts", weights, (ys - mean) ** 2)
    if not sobol:
        return mean, np.sqrt(var)
    grid = ys.reshape(n, n, *ys.shape[1:])  # (ks, ku, times, states)
    given_ks = np.einsum("b,abts->ats", w, grid)
    given_ku = np.einsum("a,abts->bts", w, grid)
    safe = np.where(var > 0, var, 1.0)
    first = [
        np.einsum("a,ats->ts", w, (g - mean) ** 2) / safe for g in (given_ks, given_ku)
    ]
    return mean, np.sqrt(var), first
