"""Input distributions and their Askey families (paper Table 1, eq 9).

Every distribution is written as the image of a *standard* random variable `xi`
under an affine map `X = loc + scale * xi` (paper eq 9):

| distribution            | standard variable xi               | polynomials       |
|-------------------------|------------------------------------|-------------------|
| `Uniform(low, high)`    | U(-1, 1)                           | Legendre          |
| `Normal(mean, std)`     | N(0, 1)                            | Hermite           |
| `Gamma(shape, scale)`   | Gamma(shape, 1) on (0, inf)        | Laguerre(shape-1) |
| `Beta(a, b, low, high)` | ~ (1-x)^(b-1) (1+x)^(a-1), [-1, 1] | Jacobi(b-1, a-1)  |

More laws, with families built numerically where the Askey scheme has none,
are in `_marginals.py`.

The parameters are JAX arrays, so statistics are differentiable with respect
to them (for `Gamma` and `Beta`, with respect to `scale`, `low` and `high`; the
shape parameters fix the polynomial family).
"""

import abc
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.special as jsp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ._misc import check_value, is_traced, on_device, real_array
from ._polynomials import AbstractPolynomials, Hermite, Jacobi, Laguerre, Legendre
from ._special import log_beta, log_betainc, log_gamma_tails

# Shape parameters of Gamma and Beta: outside this range JAX's regularised
# incomplete gamma and beta functions lose the accuracy the inverse CDF needs
# (relative 1e-10: at Beta(1, 1e5) they are off by 2e-10, at Gamma shape 1e6
# by 1e-9 to 4e-2).
SHAPE_RANGE = (1e-2, 1e4)


def _check_shape(name: str, value):
    lo, hi = SHAPE_RANGE
    return check_value(
        lambda v: (v >= lo) & (v <= hi), value, f"{name} must lie in [{lo:g}, {hi:g}]"
    )


def _check_order(name: str, low, high):
    """`low`, with `low < high` checked when the computation runs (traced)."""
    return eqx.error_if(
        low, ~(low < high), f"vehpc: {name} needs `low < high` (traced values)"
    )


def interval(law: str, low, high) -> tuple[Array, Array]:
    """`(low, width)` of `[low, high]`, checked finite and ordered (staged when
    traced). The width is taken from the given values in float64 before they
    are stored, so that with float32 arrays (x64 off) a narrow interval far
    from 0, e.g. `[1e6, 1e6 + 0.05]`, keeps its width and std."""
    low_, high_ = scalar("low", low), scalar("high", high)
    low_ = check_value(lambda v: True, low_, f"{law} `low` must be finite")
    high_ = check_value(lambda v: True, high_, f"{law} `high` must be finite")
    if not is_traced(low_) and not is_traced(high_):
        with np.errstate(over="ignore"):
            width = np.float64(high) - np.float64(low)
        if not np.isfinite(width):
            raise ValueError(
                f"{law} on [{float(low)}, {float(high)}] has a width that float64 "
                "cannot represent (high - low overflows); rescale the input"
            )
        if not width > 0:
            raise ValueError(
                f"{law} needs `low < high`, got low={float(low)}, high={float(high)}"
            )
        return low_, on_device(width, float)
    return _check_order(law, low_, high_), high_ - low_


def concrete_shape(law: str, name: str, value) -> float:
    """A shape parameter that fixes the polynomial family, as a float."""
    if is_traced(value):
        raise TypeError(
            f"{law} `{name}` fixes the polynomial family of gpc and megpc, so it "
            "cannot be traced there (jax.grad, jax.jit or jax.vmap with respect to "
            "it); differentiate monte_carlo instead, which only samples the law"
        )
    return float(value)


def scalar(name: str, value) -> Array:
    if isinstance(value, bool) or not isinstance(
        value, (int, float, np.ndarray, np.generic, jax.Array)
    ):
        raise TypeError(f"`{name}` must be a real number, got {type(value).__name__}")
    if jnp.ndim(value) != 0:
        raise ValueError(f"`{name}` must be a scalar, got shape {jnp.shape(value)}")
    return on_device(value, float)


def positive(law: str, name: str, value) -> Array:
    """`value` as a scalar array, checked positive (staged under `jit`)."""
    message = f"{law} `{name}` must be positive"
    return check_value(lambda v: v > 0, scalar(name, value), message)


# Inverse CDFs of the Gamma and Beta laws.
#
# Each is solved on the tail nearer the point, in a variable where the law is
# log-concave: `y = log x` for Gamma(k) (density of y: exp(k y - e^y) / Gamma(k))
# and `y = logit(z)` for Beta(a, b) (density: e^(a y) / (1 + e^y)^(a + b) / B).
# A log-concave density has a log-concave CDF and survival function, so
# `h(y) = log(tail(y)) - log(v)` is concave and monotone and Newton's method
# converges from any start. Two stages:
#
# 1. a table of `y` at `_TABLE` tail probabilities, solved to full precision by
#    Halley's method from asymptotic or normal starting points;
# 2. for each requested `u`, a cubic Hermite interpolant of that table (slopes
#    `dy/dr` from the same solve) and one Halley step, whose cubic convergence
#    takes the interpolant's ~1e-6 error to rounding; where that step was not
#    small (laws of extreme shape, e.g. Beta(0.03, 0.01), whose quantile jumps
#    within a table interval), more. One evaluation of the regularised
#    incomplete function's logarithm per point and step (`_special.py`: the
#    tail that point needs, by the series or fraction that converges there).
#
# Beta(1/2, 1/2), the arcsine law, is inverted in closed form instead.
#
# The tail probability `v = min(u, 1 - u)` is tabulated in `r = sqrt(-log 2v)`,
# in which the quantile of a near-normal law is near linear. Where the leading
# term of the tail expansion is below `_DEEP` (relative error of that term), the
# term itself is the answer; the solve never sees underflowing arguments.

_TABLE = 96
# Down to v = 1e-300: below it the incomplete functions' results are subnormal,
# which XLA flushes to zero. Smaller `u` are extrapolated linearly in `r`.
_R_MAX = float(np.sqrt(-np.log(2e-300)))
_DEEP = -460.0  # log(1e-200)
_HALLEY_ITERS = 40
_MAX_STEP = 30.0
# Halley steps of a re-solve started within rounding of the root, or from the
# leading tail term where that start underflowed; also the most steps after the
# interpolant's first (each taken only after one above `_CLOSE`, after which
# cubic convergence leaves an error ~1e-15).
_REFINE_ITERS = 4
_CLOSE = 1e-5


def _halley_table(tail, asymptote, guess, direction, log_v, r):
    """`y` and `dy/dr` at the table's nodes (a full-precision solve).

    `tail(y)` returns `(h, h', h'')` of `h(y) = log(tail probability) - log v`
    at the nodes' `log v`, which increases in `direction * y`; `asymptote(log_v)`
    is the leading term's root and `guess` the starting points. Halley's or
    Newton's step (`_halley_step`) inside a bracket of the root, bisected when
    a step leaves it or the tail probability underflowed."""
    y_deep = asymptote(log_v)
    deep = y_deep < _DEEP
    t0 = direction * jnp.where(deep, y_deep, guess)
    inf = jnp.full_like(t0, jnp.inf)

    def cond(state):
        i, *_, done = state
        return (i < _HALLEY_ITERS) & ~jnp.all(done)

    def body(state):
        i, t, lo, hi, slope, done = state
        h, dh, d2h = tail(direction * t)
        # h' where the last step was taken, within rounding of the root's.
        slope = jnp.where(done, slope, dh)
        below = h < 0
        lo = jnp.where(below, t, lo)
        hi = jnp.where(below, hi, t)
        step = _halley_step(h, dh, d2h)
        new = t + direction * step
        bisect = jnp.where(
            jnp.isfinite(lo) & jnp.isfinite(hi),
            0.5 * (lo + hi),
            jnp.where(jnp.isfinite(lo), t + 1.0, t - 1.0),
        )
        tol = 4 * jnp.finfo(float).eps * jnp.maximum(1.0, jnp.abs(t))
        converged = jnp.isfinite(h) & ((jnp.abs(step) <= tol) | (h == 0))
        inside = jnp.isfinite(h) & (new > lo) & (new < hi)
        new = jnp.where(done, t, jnp.where(inside | converged, new, bisect))
        return i + 1, new, lo, hi, slope, done | converged

    init = (0, t0, -inf, inf, jnp.ones_like(t0), deep)
    _, t, _, _, dh, _ = jax.lax.while_loop(cond, body, init)
    y = direction * t
    # dy/dr = (dy / d log v) (d log v / dr), with d log v / dr = -2 r.
    _, deep_slope = jax.jvp(asymptote, (log_v,), (jnp.ones_like(log_v),))
    dydlogv = jnp.where(deep, deep_slope, 1.0 / dh)
    return y, -2.0 * r * dydlogv


def _halley_step(h, dh, d2h):
    """Halley's step for `h(y) = 0` from `h`, `h'`, `h''`, where it is at most
    twice Newton's (near the root); Newton's step elsewhere, which on a concave
    monotone `h` never overshoots by more than its first step. Bounded by
    `_MAX_STEP`; 0 where it is undefined (the tail probability underflowed, so
    `h = -inf`: the table's solve bisects there instead)."""
    denom = 2.0 * dh**2 - h * d2h
    halley = -2.0 * h * dh / jnp.where(denom != 0, denom, 1.0)
    newton = -h / jnp.where(dh != 0, dh, 1.0)
    step = jnp.where(denom >= dh**2, halley, newton)
    step = jnp.nan_to_num(step, nan=0.0, posinf=_MAX_STEP, neginf=-_MAX_STEP)
    return jnp.clip(step, -_MAX_STEP, _MAX_STEP)


def _hermite(r, nodes, y, dydr):
    """Cubic Hermite interpolation of `(nodes, y, dy/dr)` (uniform `nodes`) at `r`."""
    h = nodes[1] - nodes[0]
    j = jnp.clip(jnp.floor(r / h).astype(int), 0, nodes.shape[0] - 2)
    t = (r - nodes[j]) / h
    t2, t3 = t * t, t * t * t
    return (
        (2 * t3 - 3 * t2 + 1) * y[j]
        + (t3 - 2 * t2 + t) * h * dydr[j]
        + (-2 * t3 + 3 * t2) * y[j + 1]
        + (t3 - t2) * h * dydr[j + 1]
    )


def _tail_coordinates(u):
    """`(upper, log v, r)`: which tail, the log of its probability `v <= 1/2`,
    and the table coordinate `r = sqrt(-log 2v)`."""
    upper = u > 0.5
    v = jnp.where(upper, 1.0 - u, u)
    log_v = jnp.log(jnp.maximum(v, jnp.finfo(float).tiny))
    r = jnp.sqrt(jnp.maximum(-log_v - np.log(2.0), 0.0))
    return upper, log_v, r


def _solve_tail(tail_fn, asymptote_fn, guess_fn, direction_fn, u):
    """`y` solving `log(tail(y)) = log v` on each point's nearer tail, by table and
    one Halley step.

    `tail_fn(upper, log_v, y) -> (h, h', h'')`, `asymptote_fn(upper, log_v)` and
    `guess_fn(upper, log_v)` are vectorised over their arguments;
    `direction_fn(upper)` is +1 where the tail probability increases with `y`,
    -1 where it decreases."""
    nodes = jnp.linspace(0.0, _R_MAX, _TABLE)
    # Both tails' tables in one solve (each point's iterates are its own), so
    # the incomplete function is compiled once for the two.
    both = jnp.concatenate([nodes, nodes])
    side = jnp.arange(2 * _TABLE) >= _TABLE
    table_log_v = -(both**2) - np.log(2.0)
    y, dydr = _halley_table(
        lambda y: tail_fn(side, table_log_v, y),
        lambda log_v: asymptote_fn(side, log_v),
        guess_fn(side, table_log_v),
        direction_fn(side),
        table_log_v,
        both,
    )
    ys, slopes = (y[:_TABLE], y[_TABLE:]), (dydr[:_TABLE], dydr[_TABLE:])
    upper, log_v, r = _tail_coordinates(u)
    y0 = jnp.where(
        upper,
        _hermite(r, nodes, ys[1], slopes[1]),
        _hermite(r, nodes, ys[0], slopes[0]),
    )
    asymptote = asymptote_fn(upper, log_v)
    deep = asymptote < _DEEP
    beyond = r > _R_MAX
    end = jnp.where(upper, ys[1][-1], ys[0][-1])
    end_slope = jnp.where(upper, slopes[1][-1], slopes[0][-1])
    y0 = jnp.where(beyond, end + end_slope * (r - _R_MAX), y0)
    y0 = jnp.where(deep, asymptote, y0)
    fixed = deep | beyond

    # One step at every point but the fixed ones; where the interpolant was far
    # off (a law of extreme shape, whose quantile jumps within a table
    # interval), more, until each is below `_CLOSE`.
    def far(state):
        i, _, step = state
        return (i <= _REFINE_ITERS) & jnp.any(jnp.abs(step) > _CLOSE)

    def refine(state):
        i, y, step = state
        again = _halley_step(*tail_fn(upper, log_v, y))
        again = jnp.where(fixed | (jnp.abs(step) <= _CLOSE), 0.0, again)
        return i + 1, y + again, again

    first = jnp.where(fixed, 0.0, jnp.inf)
    _, y, _ = jax.lax.while_loop(far, refine, (0, y0, first))
    return upper, y


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _implicit(cdf, pdf, x, u, params):
    """`x`, differentiated as the implicit function `cdf(x, params) = u`:
    `dx = (du - d cdf / d params . dparams) / pdf(x, params)`. `x` itself
    carries no derivative (it comes from a stopped solve). The incomplete
    function is called only when differentiating, and only for the parameters
    that have a tangent (symbolic zeros are skipped: JAX's `betainc` has no
    derivative in its shape parameters)."""
    return x


def _implicit_jvp(cdf, pdf, primals, tangents):
    x, u, params = primals
    _, du, dparams = tangents
    zero = jax.custom_derivatives.SymbolicZero
    leaves, tree = jax.tree.flatten(params)
    dleaves = jax.tree.leaves(dparams, is_leaf=lambda t: isinstance(t, zero))
    live = [i for i, t in enumerate(dleaves) if not isinstance(t, zero)]
    dx = jnp.zeros_like(x) if isinstance(du, zero) else jnp.broadcast_to(du, x.shape)
    if live:

        def at(*values):
            full = list(leaves)
            for i, v in zip(live, values, strict=True):
                full[i] = v
            return cdf(x, jax.tree.unflatten(tree, full))

        _, dcdf = jax.jvp(
            at, tuple(leaves[i] for i in live), tuple(dleaves[i] for i in live)
        )
        dx = dx - dcdf
    density = pdf(x, params)
    safe = jnp.where(density > 0, density, 1.0)
    return x, jnp.where(density > 0, dx / safe, 0.0)


_implicit.defjvp(_implicit_jvp, symbolic_zeros=True)


def _gamma_cdf(x, k):
    return jsp.gammainc(k, jnp.maximum(x, 0.0))


def _gamma_pdf(x, k):
    safe = jnp.where(x > 0, x, 1.0)
    log_pdf = (k - 1.0) * jnp.log(safe) - safe - jsp.gammaln(k)
    return jnp.where(x > 0, jnp.exp(log_pdf), 0.0)


def _beta_cdf(s, ab):
    return jsp.betainc(ab[0], ab[1], jnp.clip(s, 0.0, 1.0))


def _beta_pdf(s, ab):
    a, b = ab
    inside = (s > 0) & (s < 1)
    safe = jnp.where(inside, s, 0.5)
    log_pdf = (a - 1.0) * jnp.log(safe) + (b - 1.0) * jnp.log1p(-safe)
    return jnp.where(inside, jnp.exp(log_pdf - log_beta(a, b)), 0.0)


def _gamma_icdf(k, u):
    """Standard Gamma(k, 1) quantile of `u` (see the notes above), with its
    implicit derivative in `u` and `k`."""
    lgk = jsp.gammaln(k)

    def tail_fn(upper, log_v, y):
        x = jnp.exp(y)
        log_lower, log_upper = log_gamma_tails(k, x)
        log_p = jnp.where(upper, log_upper, log_lower)
        sign = jnp.where(upper, -1.0, 1.0)
        # d log p / dy = sign * x f(x) / p, log(x f(x)) = k y - x - lgamma(k).
        g = sign * jnp.exp(k * y - x - lgk - log_p)
        return log_p - log_v, g, g * ((k - x) - g)

    def asymptote_fn(upper, log_v):
        # Lower tail: P(k, x) ~ x^k / Gamma(k + 1) (a lower bound of the root);
        # upper: Q(k, x) ~ x^(k - 1) e^-x / Gamma(k).
        lower = (log_v + jsp.gammaln(k + 1.0)) / k
        x1 = jnp.maximum(-log_v - lgk, 1.0)
        x1 = jnp.maximum(x1 + (k - 1.0) * jnp.log(x1), 1e-3)
        return jnp.where(upper, jnp.log(x1), lower)

    def guess_fn(upper, log_v):
        # Wilson-Hilferty where it is positive, else the asymptote; in the lower
        # tail never below the asymptote's bound.
        z = jsp.ndtri(jnp.exp(log_v))
        z = jnp.where(upper, -z, z)
        c = 1.0 / (9.0 * k)
        wh = k * (1.0 - c + z * jnp.sqrt(c)) ** 3
        log_wh = jnp.log(jnp.where(wh > 0, wh, 1.0))
        asym = asymptote_fn(upper, log_v)
        out = jnp.where(wh > 0, log_wh, asym)
        return jnp.where(upper, out, jnp.maximum(out, asym))

    u = jnp.asarray(u, dtype=float)
    u_ = jax.lax.stop_gradient(u)

    def direction_fn(upper):
        return jnp.where(upper, -1.0, 1.0)

    _, y = _solve_tail(tail_fn, asymptote_fn, guess_fn, direction_fn, u_)
    x = jnp.where(u_ >= 1.0, jnp.inf, jnp.where(u_ <= 0.0, 0.0, jnp.exp(y)))
    return _implicit(_gamma_cdf, _gamma_pdf, x, u, k)


def _beta_quantile(a, b, u):
    """`(upper, z, s)` of the Beta(a, b) quantile `s` of `u` on [0, 1]: `s = z`
    in the lower tail and `s = 1 - z` in the upper, where `z` is the lower tail
    of Beta(b, a) at `1 - u`, so neither end loses digits. `s` carries the
    implicit derivative in `u`, `a`, `b`; `z` none."""
    u = jnp.asarray(u, dtype=float)
    u_ = jax.lax.stop_gradient(u)
    lb = log_beta(a, b)

    def swap(upper):
        return jnp.where(upper, b, a), jnp.where(upper, a, b)

    def tail_fn(upper, log_v, y):
        p, q = swap(upper)
        # `1 - z` from the logit: for a law massed at the far end (Beta(1, 0.01)
        # near u = 1/2) the root has 1 - z below float64's resolution of z.
        z = jax.nn.sigmoid(y)
        log_i = log_betainc(p, q, z, jax.nn.sigmoid(-y), log_b=lb)
        log_z, log_1mz = -jax.nn.softplus(-y), -jax.nn.softplus(y)
        # d log I / dy = z (1 - z) f(z) / I, log(z (1 - z) f) = p log z + q
        # log(1 - z) - log B.
        g = jnp.exp(p * log_z + q * log_1mz - lb - log_i)
        return log_i - log_v, g, g * ((p * (1.0 - z) - q * z) - g)

    def asymptote_fn(upper, log_v):
        # I_z(p, q) ~ z^p / (p B(p, q)); as a logit.
        p, _ = swap(upper)
        log_z = jnp.minimum((log_v + jnp.log(p) + lb) / p, -1e-3)
        return log_z - jnp.log1p(-jnp.exp(log_z))

    def guess_fn(upper, log_v):
        # The leading term or a normal approximation of the logit variable
        # (mean digamma(p) - digamma(q), variance trigamma(p) + trigamma(q)),
        # whichever is further out.
        p, q = swap(upper)
        mean = jsp.digamma(p) - jsp.digamma(q)
        std = jnp.sqrt(jsp.polygamma(1, p) + jsp.polygamma(1, q))
        return jnp.maximum(
            asymptote_fn(upper, log_v), mean + jsp.ndtri(jnp.exp(log_v)) * std
        )

    def direction_fn(upper):
        return jnp.ones(upper.shape)

    def solve(u_):
        upper, logit = _solve_tail(tail_fn, asymptote_fn, guess_fn, direction_fn, u_)
        z = jax.nn.sigmoid(logit)
        # An upper-tail point whose quantile `1 - z` is small (a law massed near 0,
        # e.g. Beta(0.01, 1) at u = 0.8) would keep only the digits of `z`'s distance
        # from 1: below 2**-10 (relative error past 1e-13) it is solved again on the
        # lower tail from there.
        below = upper & (z > 1.0 - 2.0**-10) & (u_ < 1.0)

        def lower_tail(z):
            lower, log_u = jnp.zeros_like(upper), jnp.log(jnp.where(below, u_, 0.5))
            start = -logit  # logit(1 - z)
            guess = asymptote_fn(lower, log_u)
            y = jnp.where(jnp.isfinite(start), jnp.maximum(start, guess), guess)
            y = jax.lax.fori_loop(
                0,
                _REFINE_ITERS,
                lambda _, y: y + _halley_step(*tail_fn(lower, log_u, y)),
                y,
            )
            return jnp.where(below, jax.nn.sigmoid(y), z)

        z = jax.lax.cond(jnp.any(below), lower_tail, lambda z: z, z)
        return upper & ~below, z

    def arcsine(u_):
        # Beta(1/2, 1/2): u = (2 / pi) asin(sqrt(s)), exactly invertible.
        upper = u_ > 0.5
        v = jnp.where(upper, 1.0 - u_, u_)
        return upper, jnp.sin(0.5 * np.pi * v) ** 2

    upper, z = jax.lax.cond((a == 0.5) & (b == 0.5), arcsine, solve, u_)
    z = jnp.where(u_ <= 0.0, jnp.where(upper, 1.0, 0.0), z)
    z = jnp.where(u_ >= 1.0, 0.0, z)
    s = jnp.where(upper, 1.0 - z, z)
    s = _implicit(_beta_cdf, _beta_pdf, s, u, (a, b))
    return upper, z, s


# Compiled once per distribution type and shape of `u`: run eagerly, the loops
# over fresh closures would be traced and compiled again on every call.
_compiled = eqx.filter_jit(lambda method, dist, u: getattr(dist, method)(u))


@eqx.filter_jit
def _mean_std(law: "AbstractDistribution") -> tuple[Array, Array]:
    """`(law.mean, law.std)` in one compiled program per law (eager, their
    arithmetic compiles a program per operation in a fresh process)."""
    return law.mean, law.std


class AbstractDistribution(eqx.Module):
    """A univariate input distribution `X = loc + scale * xi` of a standard `xi`."""

    @abc.abstractmethod
    def polynomials(self) -> AbstractPolynomials:
        """The Askey family orthonormal under the standard variable's measure."""

    @property
    @abc.abstractmethod
    def loc(self) -> Array:
        """Offset of the map from the standard variable (paper eq 9's mu)."""

    @property
    @abc.abstractmethod
    def scale(self) -> Array:
        """Slope of the map from the standard variable (paper eq 9's sigma)."""

    @abc.abstractmethod
    def standard_icdf(self, u: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """Inverse CDF of the standard variable."""

    @abc.abstractmethod
    def standard_pdf(self, xi: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """Density of the standard variable."""

    @abc.abstractmethod
    def standard_cdf(self, xi: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """CDF of the standard variable."""

    def standard_from_score(
        self, s: Float[ArrayLike, "*shape"]
    ) -> Float[Array, "*shape"]:
        """The standard variable at normal score `s`, `F^-1(Phi(s))` (laws with
        a closed form compute it from the nearer tail)."""
        return self.standard_icdf(jsp.ndtr(real_array(s)))

    def from_standard(self, xi: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """Map standard points to physical values (paper eq 9)."""
        return self.loc + self.scale * real_array(xi)

    def from_score(self, s: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """The physical value at normal score `s`, `X = F_X^-1(Phi(s))`: the
        map from the standard normal space of reliability methods."""
        return self.from_standard(self.standard_from_score(s))

    def to_standard(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """Map physical values to standard points (inverse of eq 9)."""
        return (real_array(x) - self.loc) / self.scale

    def pdf(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """Probability density of `X`."""
        return self.standard_pdf(self.to_standard(x)) / self.scale

    def cdf(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """Cumulative distribution function of `X`."""
        return self.standard_cdf(self.to_standard(x))

    def icdf(self, u: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """Inverse CDF of `X` (used by Latin hypercube and stratified sampling)."""
        return self.from_standard(self.standard_icdf(u))

    def sample(self, key: PRNGKeyArray, shape: tuple[int, ...] = ()) -> Array:
        """Independent random draws of `X` (inverse-CDF sampling)."""
        u = jax.random.uniform(key, shape, minval=1e-300, maxval=1.0)
        return self.icdf(u)

    def __check_init__(self):
        # What float64 cannot represent is refused here, not at first use.
        if any(is_traced(leaf) for leaf in jax.tree.leaves(self)):
            return
        mean, std = (float(v) for v in _mean_std(self))
        if not (np.isfinite(mean) and np.isfinite(std) and std > 0):
            raise ValueError(
                f"{type(self).__name__} with these parameters has mean {mean!r} and "
                f"std {std!r}, which float{np.finfo(float).bits} cannot represent "
                "(overflow or underflow); rescale the input"
            )

    @property
    def mean(self) -> Array:
        return self.loc + self.scale * self.polynomials().center

    @property
    def var(self) -> Array:
        _, b = self.polynomials().recurrence(2)
        return self.scale**2 * b[1]

    @property
    def std(self) -> Array:
        return jnp.sqrt(self.var)


class AbstractOnInterval(AbstractDistribution):
    """A law on `[low, high]` (`width = high - low`): the affine image of a
    standard law on [-1, 1] (eq 9)."""

    low: eqx.AbstractVar[Array]
    width: eqx.AbstractVar[Array]

    @property
    def high(self) -> Array:
        return self.low + self.width

    @property
    def loc(self) -> Array:
        return self.low + 0.5 * self.width

    @property
    def scale(self) -> Array:
        return 0.5 * self.width


class Uniform(AbstractOnInterval):
    """Uniform on `[low, high]`; standard variable U(-1, 1), Legendre chaos."""

    low: Array
    width: Array

    def __init__(self, low: float, high: float):
        self.low, self.width = interval("Uniform", low, high)

    def polynomials(self) -> AbstractPolynomials:
        return Legendre()

    def standard_icdf(self, u):
        return 2.0 * real_array(u) - 1.0

    def standard_pdf(self, xi):
        xi = real_array(xi)
        return jnp.where(jnp.abs(xi) <= 1.0, 0.5, 0.0)

    def standard_cdf(self, xi):
        return jnp.clip(0.5 * (real_array(xi) + 1.0), 0.0, 1.0)


class Normal(AbstractDistribution):
    """Normal with `mean` and standard deviation `std`; Hermite chaos."""

    mu: Array
    sigma: Array

    def __init__(self, mean: float, std: float):
        self.mu = check_value(
            lambda v: True, scalar("mean", mean), "Normal `mean` must be finite"
        )
        self.sigma = positive("Normal", "std", std)

    def polynomials(self) -> AbstractPolynomials:
        return Hermite()

    @property
    def loc(self) -> Array:
        return self.mu

    @property
    def scale(self) -> Array:
        return self.sigma

    def standard_icdf(self, u):
        return jsp.ndtri(real_array(u))

    def standard_from_score(self, s):
        return real_array(s)

    def standard_pdf(self, xi):
        xi = real_array(xi)
        return jnp.exp(-0.5 * xi**2) / jnp.sqrt(2.0 * jnp.pi)

    def standard_cdf(self, xi):
        return jsp.ndtr(real_array(xi))


class AbstractScaled(AbstractDistribution):
    """A law on `(0, inf)` that is its standard one times `theta` (eq 9 with
    `loc = 0`, `scale = theta`)."""

    theta: eqx.AbstractVar[Array]

    @property
    def loc(self) -> Array:
        return jnp.zeros(())

    @property
    def scale(self) -> Array:
        return self.theta


class Gamma(AbstractScaled):
    """Gamma with `shape` k and `scale` theta (mean k theta); Laguerre chaos."""

    shape: Array
    theta: Array

    def __init__(self, shape: float, scale: float):
        self.shape = _check_shape("Gamma `shape`", scalar("shape", shape))
        self.theta = positive("Gamma", "scale", scale)

    def polynomials(self) -> AbstractPolynomials:
        return Laguerre(alpha=concrete_shape("Gamma", "shape", self.shape) - 1.0)

    # Moments in closed form: a traced shape (Monte Carlo under jax.grad) has
    # no polynomial family.
    @property
    def mean(self) -> Array:
        return self.shape * self.theta

    @property
    def var(self) -> Array:
        return self.shape * self.theta**2

    def standard_icdf(self, u):
        return _compiled("_standard_icdf", self, real_array(u))

    def _standard_icdf(self, u):
        return _gamma_icdf(self.shape, u)

    def standard_pdf(self, xi):
        return _gamma_pdf(real_array(xi), self.shape)

    def standard_cdf(self, xi):
        return _gamma_cdf(real_array(xi), self.shape)


class Beta(AbstractOnInterval):
    """Beta(a, b) stretched to `[low, high]`; Jacobi chaos.

    The standard variable lives on [-1, 1] with density proportional to
    `(1 - x)**(b - 1) * (1 + x)**(a - 1)`, i.e. Jacobi(alpha=b-1, beta=a-1).
    """

    a: Array
    b: Array
    low: Array
    width: Array

    def __init__(self, a: float, b: float, low: float = 0.0, high: float = 1.0):
        self.a = _check_shape("Beta `a`", scalar("a", a))
        self.b = _check_shape("Beta `b`", scalar("b", b))
        self.low, self.width = interval("Beta", low, high)

    def polynomials(self) -> AbstractPolynomials:
        a = concrete_shape("Beta", "a", self.a)
        b = concrete_shape("Beta", "b", self.b)
        return Jacobi(alpha=b - 1.0, beta=a - 1.0)

    @property
    def mean(self) -> Array:
        return self.low + self.width * self.a / (self.a + self.b)

    @property
    def var(self) -> Array:
        ab = self.a + self.b
        return self.width**2 * self.a * self.b / (ab**2 * (ab + 1.0))

    def standard_icdf(self, u):
        return _compiled("_standard_icdf", self, real_array(u))

    def icdf(self, u):
        # From the nearer end of [low, high], so neither end loses digits.
        return _compiled("_icdf", self, real_array(u))

    def _standard_icdf(self, u):
        upper, z, s = _beta_quantile(self.a, self.b, u)
        z = jax.lax.stop_gradient(z)
        return jnp.where(upper, 1.0 - 2.0 * z, 2.0 * z - 1.0) + 2.0 * (
            s - jax.lax.stop_gradient(s)
        )

    def _icdf(self, u):
        upper, z, s = _beta_quantile(self.a, self.b, u)
        z = jax.lax.stop_gradient(z)
        width = self.width
        near = jnp.where(upper, self.high - width * z, self.low + width * z)
        return near + width * (s - jax.lax.stop_gradient(s))

    def cdf(self, x):
        # From `low` directly: through the standard variable 2s - 1 a point
        # next to `low` would lose its digits.
        s = (real_array(x) - self.low) / self.width
        return _beta_cdf(s, (self.a, self.b))

    def pdf(self, x):
        s = (real_array(x) - self.low) / self.width
        return _beta_pdf(s, (self.a, self.b)) / self.width

    def standard_pdf(self, xi):
        return 0.5 * _beta_pdf(0.5 * (real_array(xi) + 1.0), (self.a, self.b))

    def standard_cdf(self, xi):
        return _beta_cdf(0.5 * (real_array(xi) + 1.0), (self.a, self.b))


def from_sigma_u(
    mean: float, sigma_u: float, distribution: str = "uniform"
) -> Uniform | Normal:
    """The paper's `mean, sigma_U (2 sigma_N)` notation of Table 2.

    `distribution="uniform"` gives `Uniform(mean - sigma_u, mean + sigma_u)`;
    `distribution="normal"` gives `Normal(mean, sigma_u / 2)`. For example
    Table 2's ks is `from_sigma_u(400.0, 40.0)`.
    """
    if distribution == "uniform":
        return Uniform(mean - sigma_u, mean + sigma_u)
    if distribution == "normal":
        return Normal(mean, 0.5 * sigma_u)
    raise ValueError(
        f"`distribution` must be 'uniform' or 'normal', got {distribution!r}"
    )
