"""Input laws beyond the paper's Table 1, with their polynomial families.

Each law is, as in `_distributions.py`, the affine image `X = loc + scale * xi`
of a standard variable `xi` (paper eq 9):

| distribution                  | standard variable xi                 | polynomials |
|-------------------------------|--------------------------------------|-------------|
| `Exponential(scale)`          | Exp(1) on (0, inf)                   | Laguerre(0) |
| `LogNormal(mu, sigma)`        | exp(sigma Z), Z ~ N(0, 1)            | Stieltjes   |
| `Weibull(shape, scale)`       | Weibull(shape, 1) on (0, inf)        | Stieltjes   |
| `TruncatedNormal(m, s, a, b)` | N(0, 1) on [(a - m)/s, (b - m)/s]    | Stieltjes   |
| `Triangular(low, mode, high)` | triangular on [-1, 1], its mode c    | Stieltjes   |
| `LogUniform(low, high)`       | log-uniform on [low, high], on [-1, 1] | Stieltjes |
| `Empirical(samples)`          | its kernel density, standardised     | Stieltjes   |
| `GridDensity(x, density)`     | linear between grid points, [-1, 1]  | Stieltjes   |

Where the Askey scheme has no family, the orthonormal polynomials of the
standard law are built numerically (arbitrary polynomial chaos): the
discretised Stieltjes procedure (`stieltjes`) on a composite Gauss-Legendre
rule in the normal score `s` of the law (`xi = F^-1(Phi(s))`, weights
`phi(s) ds`), which maps both tails and any end-point singularity of the
density (Weibull with shape below 1, LogUniform, Triangular at its ends) to the
smooth tails of `phi`. The rule covers `|s| <= 37`, as far as float64 holds
`phi`, in panels of 1/8 over `|s| <= 8.2` (where a law from data has the
structure of its samples) and of 1/2 beyond: the moments of degree `2k` are
exact to rounding wherever the law's mass that they weigh lies there (for
`LogNormal(mu, sigma)`, whose moment of degree `2k` is weighed near
`s = 2 k sigma`, up to `k` of about `15 / sigma`).
`_COEFFICIENTS` recurrence coefficients are kept (degree 39).

The parameters that fix a numerical family (`sigma`, `shape`, the truncation
points, the mode, the ratio `high / low`) must be concrete in `gpc` and
`megpc`; the others (`mu`, `scale`) are differentiable there. Monte Carlo,
which only samples the law, differentiates with respect to all of them.
"""

import abc
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.special as jsp
import numpy as np
from jaxtyping import Array, Float

from ._distributions import (
    AbstractDistribution,
    AbstractOnInterval,
    AbstractScaled,
    concrete_shape,
    interval,
    positive,
    scalar,
)
from ._misc import check_value, is_traced, real_array
from ._polynomials import AbstractPolynomials, Laguerre, Tabulated, stieltjes

_COEFFICIENTS = 40
_SCORE = 37.0  # phi(37) = 1.6e-298
_BULK = 8.2  # Phi(-8.2) = 1.2e-16
# Panels of the rule: `_FINE` wide over the bulk, where a law from data has the
# structure of its samples, `_COARSE` in the far tails.
_FINE, _COARSE = 0.125, 0.5
_POINTS = 16


@functools.cache
def _score_rule(breaks: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre nodes and weights in the normal score `s` on
    `[-_SCORE, _SCORE]`, panels also ending at `breaks` (the scores of kinks)."""
    bulk = np.linspace(-_BULK, _BULK, round(2 * _BULK / _FINE) + 1)
    tail = np.linspace(_BULK, _SCORE, round((_SCORE - _BULK) / _COARSE) + 1)
    inner = [b for b in breaks if -_SCORE < b < _SCORE]
    edges = np.unique(np.concatenate([-tail, bulk, tail, inner]))
    x, w = np.polynomial.legendre.leggauss(_POINTS)
    half = np.diff(edges)[:, None] / 2
    mid = (edges[1:] + edges[:-1])[:, None] / 2
    s = (mid + half * x).ravel()
    weights = (half * w).ravel() * np.exp(-0.5 * s**2) / np.sqrt(2 * np.pi)
    return s, weights / weights.sum()


@eqx.filter_jit
def _at_scores(law, s):
    return law.standard_from_score(s)


_FAMILIES: dict = {}  # (law type, family parameters) -> recurrence


def _recurrence(law: "_AbstractNumericalFamily") -> tuple[np.ndarray, np.ndarray]:
    """The monic recurrence `(a, b)` of `law`'s standard law, built once per
    type and family parameters."""
    key = (type(law).__name__, law._family_params())
    if key not in _FAMILIES:
        _FAMILIES[key] = _build(law._standard_law())
    return _FAMILIES[key]


def _build(law) -> tuple[np.ndarray, np.ndarray]:
    s, w = _score_rule(law.score_breaks())
    xi = np.asarray(_at_scores(law, jnp.asarray(s)), np.float64)
    # A quantile beyond float64 (a tail probability below its range) weighs
    # nothing there.
    w = np.where(np.isfinite(xi), w, 0.0)
    return stieltjes(np.where(np.isfinite(xi), xi, 0.0), w / w.sum(), _COEFFICIENTS)


class _AbstractNumericalFamily(AbstractDistribution):
    """A law whose orthonormal family is built by the Stieltjes procedure from
    its standard quantile (see the module's docstring)."""

    @abc.abstractmethod
    def _family_params(self) -> tuple:
        """The constructor's arguments that fix the family (concrete) and a
        standard law's others."""

    def _standard_law(self) -> "_AbstractNumericalFamily":
        """A concrete law of the same standard law (the others may be traced)."""
        return type(self)(*self._family_params())

    def polynomials(self) -> AbstractPolynomials:
        a, b = _recurrence(self)
        return Tabulated(jnp.asarray(a), jnp.asarray(b))

    def score_breaks(self) -> tuple[float, ...]:
        """Normal scores where the standard density has a kink."""
        return ()


class _AbstractFromPhysical(_AbstractNumericalFamily):
    """A law written by its physical pdf, cdf and inverse CDF (the ones that
    keep their digits for it); the standard variable's follow by eq 9."""

    @abc.abstractmethod
    def pdf(self, x): ...

    @abc.abstractmethod
    def cdf(self, x): ...

    @abc.abstractmethod
    def icdf(self, u): ...

    def standard_icdf(self, u):
        return self.to_standard(self.icdf(u))

    def standard_pdf(self, xi):
        return self.pdf(self.from_standard(xi)) * self.scale

    def standard_cdf(self, xi):
        return self.cdf(self.from_standard(xi))


class Exponential(AbstractScaled):
    """Exponential with mean `scale` (rate `1 / scale`); Laguerre chaos."""

    theta: Array

    def __init__(self, scale: float):
        self.theta = positive("Exponential", "scale", scale)

    def polynomials(self) -> AbstractPolynomials:
        return Laguerre(alpha=0.0)

    @property
    def mean(self) -> Array:
        return self.theta

    @property
    def var(self) -> Array:
        return self.theta**2

    def standard_icdf(self, u):
        return -jnp.log1p(-real_array(u))

    def standard_pdf(self, xi):
        xi = real_array(xi)
        return jnp.where(xi >= 0, jnp.exp(-jnp.maximum(xi, 0.0)), 0.0)

    def standard_cdf(self, xi):
        return -jnp.expm1(-jnp.maximum(real_array(xi), 0.0))


class LogNormal(_AbstractNumericalFamily):
    """`X = exp(Y)`, `Y ~ Normal(mu, sigma)`; polynomials built numerically."""

    mu: Array
    sigma: Array

    def __init__(self, mu: float, sigma: float):
        self.mu = check_value(
            lambda v: True, scalar("mu", mu), "LogNormal `mu` must be finite"
        )
        self.sigma = positive("LogNormal", "sigma", sigma)

    def _family_params(self):
        return (0.0, concrete_shape("LogNormal", "sigma", self.sigma))

    @property
    def loc(self) -> Array:
        return jnp.zeros(())

    @property
    def scale(self) -> Array:
        return jnp.exp(self.mu)

    @property
    def mean(self) -> Array:
        return jnp.exp(self.mu + 0.5 * self.sigma**2)

    @property
    def var(self) -> Array:
        return jnp.expm1(self.sigma**2) * jnp.exp(2 * self.mu + self.sigma**2)

    def standard_from_score(self, s):
        return jnp.exp(self.sigma * s)

    def standard_icdf(self, u):
        return jnp.exp(self.sigma * jsp.ndtri(real_array(u)))

    def standard_pdf(self, xi):
        xi = real_array(xi)
        safe = jnp.where(xi > 0, xi, 1.0)
        z = jnp.log(safe) / self.sigma
        density = jnp.exp(-0.5 * z**2) / (safe * self.sigma * jnp.sqrt(2 * jnp.pi))
        return jnp.where(xi > 0, density, 0.0)

    def standard_cdf(self, xi):
        xi = real_array(xi)
        safe = jnp.where(xi > 0, xi, 1.0)
        return jnp.where(xi > 0, jsp.ndtr(jnp.log(safe) / self.sigma), 0.0)


class Weibull(_AbstractNumericalFamily, AbstractScaled):
    """Weibull with `shape` k and `scale` lambda, `F(x) = 1 - exp(-(x/lambda)^k)`;
    polynomials built numerically (`shape = 1` is `Exponential(scale)`)."""

    shape: Array
    theta: Array

    def __init__(self, shape: float, scale: float):
        self.shape = check_value(
            lambda v: (v >= 0.1) & (v <= 100.0),
            scalar("shape", shape),
            "Weibull `shape` must lie in [0.1, 100]",
        )
        self.theta = positive("Weibull", "scale", scale)

    def _family_params(self):
        return (concrete_shape("Weibull", "shape", self.shape), 1.0)

    @property
    def mean(self) -> Array:
        return self.theta * jnp.exp(jsp.gammaln(1 + 1 / self.shape))

    @property
    def var(self) -> Array:
        g1 = jnp.exp(jsp.gammaln(1 + 1 / self.shape))
        g2 = jnp.exp(jsp.gammaln(1 + 2 / self.shape))
        return self.theta**2 * (g2 - g1**2)

    def standard_from_score(self, s):
        # -log(1 - Phi(s)) from the tail that keeps its digits.
        upper = -jnp.log(jsp.ndtr(-s))
        lower = -jnp.log1p(-jsp.ndtr(s))
        return jnp.where(s > 0, upper, lower) ** (1 / self.shape)

    def standard_icdf(self, u):
        return (-jnp.log1p(-real_array(u))) ** (1 / self.shape)

    def standard_pdf(self, xi):
        xi = real_array(xi)
        safe = jnp.where(xi > 0, xi, 1.0)
        k = self.shape
        density = k * safe ** (k - 1) * jnp.exp(-(safe**k))
        return jnp.where(xi > 0, density, 0.0)

    def standard_cdf(self, xi):
        xi = jnp.maximum(real_array(xi), 0.0)
        return -jnp.expm1(-(xi**self.shape))


def _phi(z):
    """The standard normal density, 0 at infinite `z`."""
    finite = jnp.isfinite(z)
    z = jnp.where(finite, z, 0.0)
    return jnp.where(finite, jnp.exp(-0.5 * z**2) / jnp.sqrt(2 * jnp.pi), 0.0)


class TruncatedNormal(_AbstractNumericalFamily):
    """`Normal(mean, std)` conditioned on `[low, high]` (either may be infinite,
    not both); polynomials built numerically."""

    mu: Array
    sigma: Array
    low: Array
    high: Array

    def __init__(
        self, mean: float, std: float, low: float = -np.inf, high: float = np.inf
    ):
        self.mu = check_value(
            lambda v: True,
            scalar("mean", mean),
            "TruncatedNormal `mean` must be finite",
        )
        self.sigma = positive("TruncatedNormal", "std", std)
        self.low, self.high = low_, high_ = scalar("low", low), scalar("high", high)
        if any(is_traced(v) for v in (low_, high_, self.mu, self.sigma)):
            return
        if not (np.isfinite(float(low_)) or np.isfinite(float(high_))):
            raise ValueError(
                "TruncatedNormal needs a finite `low` or `high`; without either "
                "it is vehpc.Normal"
            )
        if not float(low_) < float(high_):
            raise ValueError(
                f"TruncatedNormal needs `low < high`, got low={float(low_)}, "
                f"high={float(high_)}"
            )
        mass = float(self._tail_mass())
        if not mass > 1e-300:
            raise ValueError(
                f"TruncatedNormal: [low, high] holds probability {mass:.3g} of "
                "Normal(mean, std), which float64 cannot represent; move the "
                "bounds towards the mean"
            )

    @property
    def alpha(self) -> Array:
        """The lower bound in the standard variable, `(low - mean) / std`."""
        return (self.low - self.mu) / self.sigma

    @property
    def beta(self) -> Array:
        """The upper bound in the standard variable, `(high - mean) / std`."""
        return (self.high - self.mu) / self.sigma

    def _family_params(self):
        a = concrete_shape("TruncatedNormal", "low", self.alpha)
        b = concrete_shape("TruncatedNormal", "high", self.beta)
        return (0.0, 1.0, a, b)

    @property
    def loc(self) -> Array:
        return self.mu

    @property
    def scale(self) -> Array:
        return self.sigma

    def _mass(self):
        """`Phi(beta) - Phi(alpha)` and the density at both bounds (zero where
        infinite)."""
        return self._tail_mass(), _phi(self.alpha), _phi(self.beta)

    def _tail_mass(self):
        """`Phi(beta) - Phi(alpha)`, from the tail where it keeps its digits."""
        upper = self.alpha > 0
        return jnp.where(
            upper,
            jsp.ndtr(-self.alpha) - jsp.ndtr(-self.beta),
            jsp.ndtr(self.beta) - jsp.ndtr(self.alpha),
        )

    @property
    def mean(self) -> Array:
        z, pa, pb = self._mass()
        return self.mu + self.sigma * (pa - pb) / z

    @property
    def var(self) -> Array:
        z, pa, pb = self._mass()
        a = jnp.where(jnp.isfinite(self.alpha), self.alpha, 0.0)
        b = jnp.where(jnp.isfinite(self.beta), self.beta, 0.0)
        m = (pa - pb) / z
        return self.sigma**2 * (1 + (a * pa - b * pb) / z - m**2)

    def standard_icdf(self, u):
        u = real_array(u)
        z = self._tail_mass()
        # Above the mean, the quantile of the upper tail's probability.
        upper = -jsp.ndtri(jsp.ndtr(-self.alpha) - u * z)
        lower = jsp.ndtri(jsp.ndtr(self.alpha) + u * z)
        x = jnp.where(self.alpha > 0, upper, lower)
        return jnp.clip(x, self.alpha, self.beta)

    def standard_from_score(self, s):
        # The probability above `s`'s point from the upper end where s > 0.
        z = self._tail_mass()
        return jnp.where(
            s > 0,
            self._from_upper(jsp.ndtr(-s) * z),
            self.standard_icdf(jsp.ndtr(s)),
        )

    def _from_upper(self, v):
        """The point with probability `v` of the law above it."""
        upper = -jsp.ndtri(jsp.ndtr(-self.beta) + v)
        lower = jsp.ndtri(jsp.ndtr(self.beta) - v)
        x = jnp.where(self.beta > 0, upper, lower)
        return jnp.clip(x, self.alpha, self.beta)

    def standard_pdf(self, xi):
        xi = real_array(xi)
        inside = (xi >= self.alpha) & (xi <= self.beta)
        density = jnp.exp(-0.5 * xi**2) / jnp.sqrt(2 * jnp.pi) / self._tail_mass()
        return jnp.where(inside, density, 0.0)

    def standard_cdf(self, xi):
        xi = jnp.clip(real_array(xi), self.alpha, self.beta)
        z = self._tail_mass()
        upper = (jsp.ndtr(-self.alpha) - jsp.ndtr(-xi)) / z
        lower = (jsp.ndtr(xi) - jsp.ndtr(self.alpha)) / z
        return jnp.clip(jnp.where(self.alpha > 0, upper, lower), 0.0, 1.0)


class Triangular(_AbstractNumericalFamily, AbstractOnInterval):
    """Triangular on `[low, high]` with its peak at `mode`; polynomials built
    numerically."""

    low: Array
    width: Array
    c: Array

    def __init__(self, low: float, mode: float, high: float):
        self.low, self.width = interval("Triangular", low, high)
        mode_ = scalar("mode", mode)
        self.c = 2 * (mode_ - self.low) / self.width - 1
        if is_traced(self.c):
            return
        if not float(low) <= float(mode_) <= float(high):
            raise ValueError(
                f"Triangular needs low <= mode <= high, got low={float(low)}, "
                f"mode={float(mode_)}, high={float(high)}"
            )

    def _family_params(self):
        c = concrete_shape("Triangular", "mode", self.c)
        return (-1.0, c, 1.0)

    def score_breaks(self):
        return (float(jsp.ndtri((float(self.c) + 1) / 2)),)

    @property
    def mean(self) -> Array:
        return self.loc + self.scale * self.c / 3

    @property
    def var(self) -> Array:
        return self.scale**2 * (3 + self.c**2) / 18

    def _quantile(self, u, v):
        """The point with probability `u` below it and `v = 1 - u` above it."""
        c = self.c
        left = u <= (c + 1) / 2
        # The branch not taken gets a positive argument (no inf * 0 gradient).
        below = jnp.where(left, 2 * u * (c + 1), 1.0)
        above = jnp.where(left, 1.0, 2 * v * (1 - c))
        return jnp.where(left, -1 + jnp.sqrt(below), 1 - jnp.sqrt(above))

    def standard_icdf(self, u):
        u = real_array(u)
        return self._quantile(u, 1 - u)

    def standard_from_score(self, s):
        return self._quantile(jsp.ndtr(s), jsp.ndtr(-s))

    def standard_pdf(self, xi):
        xi = real_array(xi)
        c = self.c
        left = (xi + 1) / jnp.where(c > -1, c + 1, 1.0)
        right = (1 - xi) / jnp.where(c < 1, 1 - c, 1.0)
        density = jnp.where(xi <= c, left, right)
        return jnp.where(jnp.abs(xi) <= 1, density, 0.0)

    def standard_cdf(self, xi):
        xi = jnp.clip(real_array(xi), -1.0, 1.0)
        c = self.c
        left = (xi + 1) ** 2 / (2 * jnp.where(c > -1, c + 1, 1.0))
        right = 1 - (1 - xi) ** 2 / (2 * jnp.where(c < 1, 1 - c, 1.0))
        return jnp.where(xi <= c, left, right)


class LogUniform(_AbstractFromPhysical, AbstractOnInterval):
    """`X = exp(U)`, `U ~ Uniform(log low, log high)`, `0 < low < high`: uniform
    on a log scale; polynomials built numerically."""

    low: Array
    width: Array

    def __init__(self, low: float, high: float):
        self.low, self.width = interval("LogUniform", low, high)
        if not is_traced(self.low) and not float(low) > 0:
            raise ValueError(f"LogUniform needs `low > 0`, got low={float(low)}")

    @property
    def log_ratio(self) -> Array:
        return jnp.log1p(self.width / self.low)

    def _family_params(self):
        ratio = concrete_shape("LogUniform", "high / low", self.high / self.low)
        return (1.0, ratio)

    @property
    def mean(self) -> Array:
        return self.width / self.log_ratio

    @property
    def var(self) -> Array:
        second = self.width * (self.high + self.low) / (2 * self.log_ratio)
        return second - self.mean**2

    def icdf(self, u):
        return self.low * jnp.exp(real_array(u) * self.log_ratio)

    def cdf(self, x):
        x = jnp.clip(real_array(x), self.low, self.high)
        return jnp.log(x / self.low) / self.log_ratio

    def pdf(self, x):
        x = real_array(x)
        inside = (x >= self.low) & (x <= self.high)
        safe = jnp.where(inside, x, self.low)
        return jnp.where(inside, 1 / (safe * self.log_ratio), 0.0)

    def standard_from_score(self, s):
        # Each end from its own tail probability.
        near_low = self.low * jnp.exp(jsp.ndtr(s) * self.log_ratio)
        near_high = self.high * jnp.exp(-jsp.ndtr(-s) * self.log_ratio)
        return self.to_standard(jnp.where(s > 0, near_high, near_low))


# Kernel sums run over the data in blocks of this many points, so that a call
# on many points holds `points x _BLOCK` values at a time, not `points x data`.
_BLOCK = 256
# More samples than this are binned linearly onto as many points.
_BINS = 4096
_MIN_SAMPLES = 10
_NEWTON = 4  # Newton steps of the inverse CDF from its interpolated start


def _kernel_sum(x, data, weights, fn):
    """`sum_i weights_i fn(x - data_i)` over the data, block by block."""
    blocks = data.reshape(-1, _BLOCK), weights.reshape(-1, _BLOCK)

    def step(total, block):
        d, w = block
        shape = (1,) * x.ndim + (-1,)
        terms = w.reshape(shape) * fn(x[..., None] - d.reshape(shape))
        return total + jnp.sum(terms, axis=-1), None

    total, _ = jax.lax.scan(step, jnp.zeros(x.shape, x.dtype), blocks)
    return total


def _binned(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The samples as points and weights: themselves, or beyond `_BINS` of them
    linearly binned onto `_BINS` equally spaced points (each sample's weight
    shared by its two nearest points, which keeps the mean)."""
    n = x.shape[0]
    if n <= _BINS:
        return x, np.full(n, 1 / n)
    grid = np.linspace(x.min(), x.max(), _BINS)
    r = (x - grid[0]) / (grid[1] - grid[0])
    k = np.minimum(r.astype(int), _BINS - 2)
    frac = r - k
    weights = np.bincount(k, 1 - frac, _BINS) + np.bincount(k + 1, frac, _BINS)
    return grid, weights / n


class Empirical(_AbstractFromPhysical):
    """A law from measured samples: their Gaussian kernel density estimate.

    **Arguments:**

    - `samples`: at least 10 finite values, not all equal (concrete: the law
      is fixed by them). More than 4096 are binned linearly onto 4096 equally
      spaced points first (the mean kept, the variance raised by at most a
      quarter of a bin width squared), so that a kernel sum costs at most 4096
      terms.
    - `bandwidth`: the kernels' standard deviation `h`; `None` (default) takes
      Silverman's rule, `0.9 min(std, IQR / 1.34) n**(-1/5)`.

    A kernel estimate rather than a histogram, because its density is smooth
    and positive everywhere, which the numerically built polynomial family
    (arbitrary polynomial chaos) and the inverse CDF's Newton steps need, and
    because its moments are those of the data plus `h**2` in the variance.
    Its tails are Gaussian beyond the extreme samples, so a positive quantity
    measured near 0 gets some mass below 0: transform such data first (e.g.
    `LogNormal`, or an `Empirical` of its logarithm mapped in the model).
    """

    data: Float[Array, " n"]
    weights: Float[Array, " n"]
    bandwidth: Array
    count: int = eqx.field(static=True)

    def __init__(self, samples, bandwidth: float | None = None):
        if is_traced(samples):
            raise TypeError(
                "Empirical `samples` fix the law and its polynomial family, so they "
                "cannot be traced (jax.grad, jax.jit or jax.vmap)"
            )
        x = np.asarray(samples, dtype=float)
        if x.ndim != 1:
            raise ValueError(f"`samples` must be 1-D, got shape {x.shape}")
        if x.shape[0] < _MIN_SAMPLES:
            raise ValueError(
                f"Empirical needs at least {_MIN_SAMPLES} samples, got {x.shape[0]}"
            )
        if not np.all(np.isfinite(x)):
            raise ValueError("Empirical `samples` must be finite")
        spread = np.std(x)
        if not spread > 1e-12 * max(1.0, np.max(np.abs(x))):
            raise ValueError(
                "Empirical `samples` are degenerate (all equal to rounding): a "
                "constant is not an uncertain input"
            )
        if bandwidth is None:
            iqr = np.subtract(*np.percentile(x, [75, 25]))
            scale = min(spread, iqr / 1.34) if iqr > 0 else spread
            bandwidth = 0.9 * scale * x.shape[0] ** -0.2
        self.bandwidth = positive("Empirical", "bandwidth", bandwidth)
        points, weights = _binned(x)
        self.count = points.shape[0]
        pad = -points.shape[0] % _BLOCK
        self.data = jnp.asarray(np.pad(points, (0, pad), mode="edge"))
        self.weights = jnp.asarray(np.pad(weights, (0, pad)))

    def _family_params(self):
        n = self.count
        data, weights = (
            tuple(np.asarray(v)[:n].tolist()) for v in (self.data, self.weights)
        )
        return (data, weights, float(self.bandwidth))

    def _standard_law(self):
        return self

    @property
    def _sample_mean(self):
        return jnp.sum(self.weights * self.data)

    @property
    def loc(self) -> Array:
        return self._sample_mean

    @property
    def scale(self) -> Array:
        return jnp.sqrt(self.var)

    @property
    def mean(self) -> Array:
        return self._sample_mean

    @property
    def var(self) -> Array:
        spread = jnp.sum(self.weights * (self.data - self._sample_mean) ** 2)
        return spread + self.bandwidth**2

    def pdf(self, x):
        x = real_array(x)
        h = self.bandwidth
        kernel = lambda d: jnp.exp(-0.5 * (d / h) ** 2)  # noqa: E731
        return _kernel_sum(x, self.data, self.weights, kernel) / (
            h * jnp.sqrt(2 * jnp.pi)
        )

    def cdf(self, x):
        x = real_array(x)
        h = self.bandwidth
        return _kernel_sum(x, self.data, self.weights, lambda d: jsp.ndtr(d / h))

    def _survival(self, x):
        h = self.bandwidth
        return _kernel_sum(x, self.data, self.weights, lambda d: jsp.ndtr(-d / h))

    def _quantile(self, u, v):
        """The point with probability `u` below it and `v = 1 - u` above it, from
        the nearer tail: a start interpolated in a table of that tail's
        log-probability (beyond the table, the extreme kernel's tail), then
        Newton steps on it; the derivative is that of the last step, `1 / pdf`."""
        h = self.bandwidth
        real = self.data[: self.count]
        grid = jnp.linspace(jnp.min(real) - 8 * h, jnp.max(real) + 8 * h, 1024)
        lower = u <= 0.5
        tail = jnp.where(lower, u, v)
        log_f, log_s = jnp.log(self.cdf(grid)), jnp.log(self._survival(grid))
        from_low = jnp.interp(jnp.log(u), log_f, grid)
        from_high = jnp.interp(-jnp.log(v), -log_s, grid)
        # Beyond the table the extreme point's kernel holds nearly all the tail.
        first, last = jnp.min(real), jnp.max(real)
        w_first = jnp.sum(jnp.where(self.data == first, self.weights, 0.0))
        w_last = jnp.sum(jnp.where(self.data == last, self.weights, 0.0))
        w_tail = jnp.where(lower, w_first, w_last)
        ndtri = jsp.ndtri(jnp.clip(tail / w_tail, 0.0, 0.5))
        from_low = jnp.where(jnp.log(u) < log_f[0], first + h * ndtri, from_low)
        from_high = jnp.where(jnp.log(v) < log_s[-1], last - h * ndtri, from_high)
        x = jax.lax.stop_gradient(jnp.where(lower, from_low, from_high))
        for k in range(_NEWTON):
            if k < _NEWTON - 1:
                x = jax.lax.stop_gradient(x)
            p = jnp.where(lower, self.cdf(x), self._survival(x))
            sign = jnp.where(lower, 1.0, -1.0)
            step = sign * (jnp.log(p) - jnp.log(tail)) * p / self.pdf(x)
            x = x - jnp.where(jnp.isfinite(step), step, 0.0)
        return x

    def icdf(self, u):
        u = real_array(u)
        return self._quantile(u, 1 - u)

    def standard_from_score(self, s):
        return self.to_standard(self._quantile(jsp.ndtr(s), jsp.ndtr(-s)))


class GridDensity(_AbstractFromPhysical, AbstractOnInterval):
    """A law given by its density at the points of a grid, linear between them
    and zero outside (normalised to probability 1); polynomials built
    numerically.

    **Arguments:**

    - `x`: the grid, at least 2 strictly increasing finite points: the
      support is `[x[0], x[-1]]`.
    - `density`: the density at `x` (any positive multiple: it is normalised),
      finite and non-negative, not all 0.

    The CDF is piecewise quadratic and its inverse is in closed form, so all
    of them, the mean and the variance are exact; the grid and the density fix
    the polynomial family (concrete in gpc and megpc).
    """

    low: Array
    width: Array
    grid: Float[Array, " m"]
    values: Float[Array, " m"]
    cumulative: Float[Array, " m"]

    def __init__(self, x, density):
        if is_traced(x) or is_traced(density):
            raise TypeError(
                "GridDensity `x` and `density` fix the law's polynomial family, so "
                "they cannot be traced"
            )
        grid, f = np.asarray(x, dtype=float), np.asarray(density, dtype=float)
        if grid.ndim != 1 or grid.shape[0] < 2 or f.shape != grid.shape:
            raise ValueError(
                f"`x` and `density` must be 1-D of one length, at least 2, got "
                f"shapes {grid.shape} and {f.shape}"
            )
        if not (np.all(np.isfinite(grid)) and np.all(np.diff(grid) > 0)):
            raise ValueError("GridDensity `x` must be finite and strictly increasing")
        if not (np.all(np.isfinite(f)) and np.all(f >= 0) and np.any(f > 0)):
            raise ValueError(
                "GridDensity `density` must be finite and non-negative, not all 0"
            )
        pieces = 0.5 * (f[1:] + f[:-1]) * np.diff(grid)
        f = f / pieces.sum()
        self.low, self.width = interval("GridDensity", grid[0], grid[-1])
        self.grid, self.values = jnp.asarray(grid), jnp.asarray(f)
        cumulative = np.concatenate([[0.0], np.cumsum(pieces / pieces.sum())])
        self.cumulative = jnp.asarray(cumulative)

    def _family_params(self):
        grid, values = (tuple(np.asarray(v).tolist()) for v in (self.grid, self.values))
        return (grid, values)

    def score_breaks(self):
        inner = np.asarray(self.cumulative)[1:-1]
        return tuple(float(s) for s in jsp.ndtri(jnp.asarray(inner)))

    def _segment_moments(self):
        """`E X` and `E X**2`: Simpson's rule on each segment, exact for the
        quadratic and cubic integrands."""
        x0, x1 = self.grid[:-1], self.grid[1:]
        f0, f1 = self.values[:-1], self.values[1:]
        xm, fm = 0.5 * (x0 + x1), 0.5 * (f0 + f1)
        h = (x1 - x0) / 6
        first = jnp.sum(h * (x0 * f0 + 4 * xm * fm + x1 * f1))
        second = jnp.sum(h * (x0**2 * f0 + 4 * xm**2 * fm + x1**2 * f1))
        return first, second

    @property
    def mean(self) -> Array:
        return self._segment_moments()[0]

    @property
    def var(self) -> Array:
        first, second = self._segment_moments()
        return second - first**2

    def pdf(self, x):
        return jnp.interp(real_array(x), self.grid, self.values, left=0.0, right=0.0)

    def _segment(self, x):
        m = self.grid.shape[0]
        return jnp.clip(jnp.searchsorted(self.grid, x, side="right") - 1, 0, m - 2)

    def cdf(self, x):
        x = jnp.clip(real_array(x), self.grid[0], self.grid[-1])
        k = self._segment(x)
        x0, f0 = self.grid[k], self.values[k]
        slope = (self.values[k + 1] - f0) / (self.grid[k + 1] - x0)
        t = x - x0
        return jnp.clip(self.cumulative[k] + f0 * t + 0.5 * slope * t**2, 0.0, 1.0)

    def icdf(self, u):
        u = jnp.clip(real_array(u), 0.0, 1.0)
        m = self.grid.shape[0]
        k = jnp.clip(jnp.searchsorted(self.cumulative, u, side="right") - 1, 0, m - 2)
        x0, f0 = self.grid[k], self.values[k]
        dx = self.grid[k + 1] - x0
        slope = (self.values[k + 1] - f0) / dx
        r = u - self.cumulative[k]
        # The root of f0 t + slope t^2 / 2 = r without cancellation.
        root = jnp.sqrt(jnp.maximum(f0**2 + 2 * slope * r, 0.0))
        denominator = f0 + root
        safe = jnp.where(denominator > 0, denominator, 1.0)
        t = jnp.where(denominator > 0, 2 * r / safe, 0.0)
        return x0 + jnp.clip(t, 0.0, dx)
