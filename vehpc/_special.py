"""Logarithms of the regularised incomplete gamma and beta functions.

The inverse CDFs' Halley steps (`_distributions.py`) need `log P(k, x)` or
`log Q(k, x)` and `log I_x(a, b)` at one point each. Each is evaluated by its
power series or its continued fraction (modified Lentz), whichever converges
fast at that point, and every loop stops once all its points have converged to
rounding. The other tail follows as `log1p(-p)` of a value below about 0.95, so
it keeps its relative precision.

Not differentiable: callers wrap the results in a stopped solve. The public
CDFs keep `jax.scipy.special`, whose derivatives they rely on.
"""

import jax
import jax.numpy as jnp
import jax.scipy.special as jsp
from jaxtyping import Array, ArrayLike, Float

# Terms of a series or continued fraction; shapes up to 1e4 converge in a few
# hundred.
_MAX_TERMS = 4000


# From this larger argument on, `log B` takes `log Gamma(b) - log Gamma(a + b)`
# from Stirling's series, whose next term is below 2e-14 there.
_STIRLING = 10.0


def _stirling_tail(x):
    """`log Gamma(x) - ((x - 1/2) log x - x + log(2 pi) / 2)` for `x >= 10`."""
    r = 1.0 / (x * x)
    return (1 / 12 - r * (1 / 360 - r * (1 / 1260 - r * (1 / 1680 - r / 1188)))) / x


def log_beta(a: ArrayLike, b: ArrayLike) -> Array:
    """`log B(a, b)`; not `jax.scipy.special.betaln`, which at (1, 10) is off by
    4e-7. A sum of `gammaln` while both are below 10; else `log Gamma(small)`
    plus `log Gamma(large) - log Gamma(small + large)` in a form without the
    cancellation of the two (at (0.03, 1e4) the sum is off by 1e-11)."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    small, large = jnp.minimum(a, b), jnp.maximum(a, b)
    summed = jsp.gammaln(a) + jsp.gammaln(b) - jsp.gammaln(a + b)
    big = large >= _STIRLING
    x = jnp.where(big, large, _STIRLING)
    whole = x + small
    difference = (
        -(x - 0.5) * jnp.log1p(small / x)
        - small * jnp.log(whole)
        + small
        + _stirling_tail(x)
        - _stirling_tail(whole)
    )
    return jnp.where(big, jsp.gammaln(small) + difference, summed)


def _until_converged(body, init, done):
    """`lax.while_loop` over `(i, *state, done)` until every point is done."""

    def cond(state):
        return (state[0] < _MAX_TERMS) & ~jnp.all(state[-1])

    return jax.lax.while_loop(cond, body, (0, *init, done))


def _floor(v, tiny):
    return jnp.where(jnp.abs(v) < tiny, tiny, v)


def log_gamma_tails(
    k: Float[ArrayLike, "*shape"], x: Float[Array, "*shape"]
) -> tuple[Float[Array, "*shape"], Float[Array, "*shape"]]:
    """`(log P(k, x), log Q(k, x))`, the regularised lower and upper incomplete
    gamma functions, for `k > 0` and `x > 0`.

    The series `P = x^k e^-x / Gamma(k + 1) * sum_n x^n / ((k+1)...(k+n))`
    where `x < k + 1`, Legendre's continued fraction for `Q` elsewhere."""
    finfo = jnp.finfo(x.dtype)
    k = jnp.broadcast_to(jnp.asarray(k, x.dtype), x.shape)
    series = x < k + 1.0
    lgk = jsp.gammaln(k)

    def series_step(state):
        i, term, total, done = state
        term = term * x / (k + i + 1.0)
        done = done | (term < 0.5 * finfo.eps * total)
        return i + 1, term, jnp.where(done, total, total + term), done

    ones = jnp.ones_like(x)
    *_, total, _ = _until_converged(series_step, (ones, ones), ~series)
    log_p = k * jnp.log(x) - x - lgk + jnp.log(total) - jnp.log(k)

    # Points on the series side get a harmless argument: their fraction is unused.
    xc = jnp.where(series, k + 2.0, x)
    b = xc + 1.0 - k
    d = 1.0 / b

    def fraction_step(state):
        i, b, c, d, h, done = state
        n = i + 1.0
        an = -n * (n - k)
        b = b + 2.0
        d = 1.0 / _floor(an * d + b, finfo.tiny)
        c = _floor(b + an / c, finfo.tiny)
        delta = c * d
        h = jnp.where(done, h, h * delta)
        return i + 1, b, c, d, h, done | (jnp.abs(delta - 1.0) < finfo.eps)

    c = jnp.full_like(x, 1.0 / finfo.tiny)
    *_, h, _ = _until_converged(fraction_step, (b, c, d, d), series)
    log_q = k * jnp.log(xc) - xc - lgk + jnp.log(h)
    return (
        jnp.where(series, log_p, jnp.log1p(-jnp.exp(log_q))),
        jnp.where(series, jnp.log1p(-jnp.exp(log_p)), log_q),
    )


def log_betainc(
    a: Float[ArrayLike, "*shape"],
    b: Float[ArrayLike, "*shape"],
    x: Float[Array, "*shape"],
    complement: Float[Array, "*shape"] | None = None,
    log_b: Float[ArrayLike, "*shape"] | None = None,
) -> Float[Array, "*shape"]:
    """`log I_x(a, b)`, the regularised incomplete beta function, for `a, b > 0`
    and `0 < x < 1`.

    The continued fraction of DLMF 8.17(v), two terms a step, at `x` where
    `x < (a + 1) / (a + b + 2)` and through `I_x(a, b) = 1 - I_{1-x}(b, a)`
    elsewhere. `complement`, if given, is `1 - x` to full precision: near
    `x = 1`, where `x` itself has lost the digits of `1 - x` (or rounds to 1),
    the result is taken from it. `log_b`, if given, is `log_beta(a, b)`, which
    a caller evaluating many points of one law computes once."""
    finfo = jnp.finfo(x.dtype)
    a = jnp.broadcast_to(jnp.asarray(a, x.dtype), x.shape)
    b = jnp.broadcast_to(jnp.asarray(b, x.dtype), x.shape)
    direct = x < (a + 1.0) / (a + b + 2.0)
    p, q = jnp.where(direct, a, b), jnp.where(direct, b, a)
    y = jnp.where(direct, x, 1.0 - x if complement is None else complement)
    if complement is None:
        log_1my = jnp.log1p(-y)
    else:
        log_1my = jnp.log(jnp.where(direct, complement, x))
    pq = p + q

    def step(state):
        i, c, d, h, done = state
        m = i + 1.0
        even = m * (q - m) * y / ((p + 2 * m - 1.0) * (p + 2 * m))
        d = 1.0 / _floor(1.0 + even * d, finfo.tiny)
        c = _floor(1.0 + even / c, finfo.tiny)
        h_even = h * c * d
        odd = -(p + m) * (pq + m) * y / ((p + 2 * m) * (p + 2 * m + 1.0))
        d = 1.0 / _floor(1.0 + odd * d, finfo.tiny)
        c = _floor(1.0 + odd / c, finfo.tiny)
        delta = c * d
        h = jnp.where(done, h, h_even * delta)
        return i + 1, c, d, h, done | (jnp.abs(delta - 1.0) < finfo.eps)

    d = 1.0 / _floor(1.0 - pq * y / (p + 1.0), finfo.tiny)
    start = (jnp.ones_like(y), d, d)
    *_, h, _ = _until_converged(step, start, jnp.zeros(y.shape, bool))
    if log_b is None:
        log_b = log_beta(p, q)
    log_front = p * jnp.log(y) + q * log_1my - log_b - jnp.log(p)
    log_r = log_front + jnp.log(h)
    return jnp.where(direct, log_r, jnp.log1p(-jnp.exp(log_r)))
