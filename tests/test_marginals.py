"""The laws beyond Table 1 (`_marginals.py`) against scipy.stats, their
numerically built families against scipy quadrature, and gpc through them."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate as si
import scipy.optimize as so
import scipy.stats as st
from helpers import Decay

import vehpc as vp

# (vehpc law, the same law in scipy, its differentiable parameters' names)
CASES = {
    "exponential": (vp.Exponential(2.5), st.expon(scale=2.5)),
    "lognormal": (vp.LogNormal(-1.0, 0.4), st.lognorm(0.4, scale=np.exp(-1.0))),
    "lognormal-wide": (vp.LogNormal(0.5, 1.0), st.lognorm(1.0, scale=np.exp(0.5))),
    "weibull": (vp.Weibull(2.0, 3.0), st.weibull_min(2.0, scale=3.0)),
    "weibull-spiked": (vp.Weibull(0.6, 1.5), st.weibull_min(0.6, scale=1.5)),
    "truncnorm": (
        vp.TruncatedNormal(1.0, 0.5, 0.0, 2.5),
        st.truncnorm(-2.0, 3.0, loc=1.0, scale=0.5),
    ),
    "truncnorm-tail": (
        vp.TruncatedNormal(0.0, 1.0, 3.0),
        st.truncnorm(3.0, np.inf),
    ),
    "truncnorm-upper": (
        vp.TruncatedNormal(10.0, 2.0, -np.inf, 9.0),
        st.truncnorm(-np.inf, -0.5, loc=10.0, scale=2.0),
    ),
    "triangular": (
        vp.Triangular(1.0, 1.5, 4.0),
        st.triang(0.5 / 3.0, loc=1.0, scale=3.0),
    ),
    "triangular-edge": (vp.Triangular(-2.0, -2.0, 1.0), st.triang(0.0, -2.0, 3.0)),
    "loguniform": (vp.LogUniform(0.1, 50.0), st.loguniform(0.1, 50.0)),
}

TS = jnp.asarray([0.0, 1.0, 2.0])
TIGHT = vp.Integrator(rtol=1e-11, atol=1e-13)

U = np.concatenate(
    [[1e-10, 1e-6, 1e-3], np.linspace(0.01, 0.99, 25), [1 - 1e-3, 1 - 1e-6]]
)


@functools.cache
def _program(cls):
    """pdf, cdf, icdf and the icdf's derivative in `u`, in one program per law."""

    def run(law, x):
        icdf = jax.vmap(jax.value_and_grad(law.icdf))
        values, d_u = icdf(jnp.asarray(U))
        return {
            "pdf": law.pdf(x),
            "cdf": law.cdf(x),
            "icdf": values,
            "d_u": d_u,
            "mean": law.mean,
            "var": law.var,
        }

    return jax.jit(run)


@functools.cache
def _values(name):
    law, ref = CASES[name]
    x = ref.ppf(U[3:-2])
    out = _program(type(law))(law, x)
    return jax.tree.map(np.asarray, out) | {"x": x}


@pytest.fixture(params=list(CASES))
def name(request):
    return request.param


def test_density_and_cdf_match_scipy(name):
    _, ref = CASES[name]
    v = _values(name)
    # Closed forms: rounding, and the cdf's subtraction near the mode (1e-12).
    np.testing.assert_allclose(v["pdf"], ref.pdf(v["x"]), rtol=1e-10)
    np.testing.assert_allclose(v["cdf"], ref.cdf(v["x"]), rtol=1e-10, atol=1e-13)


def test_icdf_matches_scipy(name):
    _, ref = CASES[name]
    v = _values(name)
    # Closed forms of ndtri, log1p and powers: 1e-10 covers ndtri's rounding
    # amplified by the truncated normal's 1 / mass; atol, eq 9's rounding
    # (loc + scale * xi) where a quantile next to 0 is loc's cancellation.
    np.testing.assert_allclose(v["icdf"], ref.ppf(U), rtol=1e-10, atol=1e-14)
    # d icdf / du = 1 / pdf(icdf(u)).
    expected = 1.0 / ref.pdf(ref.ppf(U[3:-2]))
    np.testing.assert_allclose(v["d_u"][3:-2], expected, rtol=1e-8)


def test_moments_match_scipy(name):
    _, ref = CASES[name]
    v = _values(name)
    np.testing.assert_allclose(v["mean"], ref.mean(), rtol=1e-11)
    np.testing.assert_allclose(v["var"], ref.var(), rtol=1e-10)


def _quad(ref, f):
    """`E f(X)` under scipy's law (`f` scalar or array-valued), by adaptive
    quadrature over its whole support split at the quartiles."""
    cuts = ref.ppf([0.0, 0.25, 0.5, 0.75, 1.0])
    pieces = [
        si.quad_vec(lambda x: f(x) * ref.pdf(x), a, b, epsabs=0, epsrel=1e-13)[0]
        for a, b in zip(cuts[:-1], cuts[1:], strict=True)
    ]
    return sum(pieces)


def _orthonormal(law, degree):
    """The family's orthonormal polynomials in `X`, in numpy from its recurrence."""
    a, b = law.polynomials().numpy_recurrence(degree + 1)
    loc, scale = float(law.loc), float(law.scale)

    def p(x):
        xi = (x - loc) / scale
        out = [1.0, (xi - a[0]) / np.sqrt(b[1])]
        for k in range(1, degree):
            out.append(
                ((xi - a[k]) * out[k] - np.sqrt(b[k]) * out[k - 1]) / np.sqrt(b[k + 1])
            )
        return out

    return p


def test_family_is_orthonormal_under_the_law(name):
    """The polynomials of the standard law are orthonormal under scipy's
    density of it, degrees 0-6, by scipy quadrature."""
    law, ref = CASES[name]
    p = _orthonormal(law, 6)
    gram = _quad(ref, lambda x: np.outer(p(x), p(x)))
    # quad's relative 1e-13 times the products' size, and the recurrence's
    # rounding through six steps.
    np.testing.assert_allclose(gram, np.eye(7), atol=1e-10)


def test_gauss_rule_integrates_moments(name):
    """The family's 8-point Gauss rule against the standard variable's moments,
    degrees 0-15: scipy quadrature, or LogNormal's closed form
    `E exp(sigma Z)**k = exp(k**2 sigma**2 / 2)` (its high moments lie too far out
    for quadrature)."""
    law, ref = CASES[name]
    nodes, weights = (np.asarray(v) for v in law.polynomials().gauss(8))
    loc, scale = float(law.loc), float(law.scale)
    got = [np.sum(weights * nodes**k) for k in range(16)]
    if isinstance(law, vp.LogNormal):
        want = [np.exp(0.5 * (k * float(law.sigma)) ** 2) for k in range(16)]
    else:
        want = _quad(ref, lambda x: ((x - loc) / scale) ** np.arange(16))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    "law, ref",
    [
        (vp.LogNormal(-1.0, 0.3), st.lognorm(0.3, scale=np.exp(-1.0))),
        (vp.Weibull(2.0, 0.8), st.weibull_min(2.0, scale=0.8)),
        (
            vp.TruncatedNormal(0.5, 0.5, 0.0, 2.0),
            st.truncnorm(-1.0, 3.0, loc=0.5, scale=0.5),
        ),
        (vp.Triangular(0.1, 0.4, 1.5), st.triang(0.3 / 1.4, loc=0.1, scale=1.4)),
        (vp.LogUniform(0.2, 2.0), st.loguniform(0.2, 2.0)),
    ],
    ids=lambda v: type(v).__name__,
)
def test_gpc_of_decay(law, ref):
    """dy/dt = -k y, y(0) = 1: y(t) = exp(-k t). gPC order 10 in the law's own
    numerically built family, against scipy quadrature of the exact moments."""
    problem = vp.Problem(Decay(), {"k": law}, TS, TIGHT)
    pc = vp.gpc(problem, 10)
    for i, t in enumerate(TS[1:], start=1):
        mean = _quad(ref, lambda k, t=t: np.exp(-k * t))
        second = _quad(ref, lambda k, t=t: np.exp(-2 * k * t))
        # exp(-k t) is entire and the laws light-tailed: at order 10 the
        # truncation error is below 1e-9 (order 6 gives 1e-6 to 1e-9).
        np.testing.assert_allclose(pc.mean[i, 0], mean, rtol=1e-10)
        np.testing.assert_allclose(pc.var[i, 0], second - mean**2, rtol=1e-8)


def test_gpc_of_decay_exponential():
    """The same with k ~ Exponential(theta) (Laguerre, Askey), against the
    closed forms E exp(-k t) = 1 / (1 + theta t): the chaos of exp(-k t) in an
    exponential variable converges like (theta t / (1 + theta t))**p, 2**-p at
    t = 2 here, so order 10 holds the variance to 1e-5."""
    theta = 0.5
    problem = vp.Problem(Decay(), {"k": vp.Exponential(theta)}, TS, TIGHT)
    pc = vp.gpc(problem, 10)
    for i, t in enumerate(TS[1:], start=1):
        mean = 1 / (1 + theta * t)
        np.testing.assert_allclose(pc.mean[i, 0], mean, rtol=1e-9)
        var = 1 / (1 + 2 * theta * t) - mean**2
        np.testing.assert_allclose(pc.var[i, 0], var, rtol=1e-5)


@pytest.mark.parametrize("sampler", ["random", "lhs", "stratified", "sobol"])
def test_monte_carlo_samples_the_law(sampler):
    """Every sampler draws each new law: the samples' empirical cdf against
    scipy's (Kolmogorov-Smirnov distance below its 1e-6 critical value)."""
    laws = {"k": vp.Weibull(0.6, 1.5), "y0": vp.TruncatedNormal(0.0, 1.0, 3.0)}
    refs = [st.weibull_min(0.6, scale=1.5), st.truncnorm(3.0, np.inf)]
    problem = vp.Problem(Decay(), laws, jnp.asarray([0.0, 1.0]))
    n = 4096
    # Monte Carlo's path: points of the unit cube, standard points, eq 9.
    u = vp.sample_unit(jax.random.key(3), n, 2, sampler)
    x = np.asarray(problem.from_standard(problem.standard_icdf(u)))
    for column, ref in zip(x.T, refs, strict=True):
        d = st.kstest(np.asarray(column), ref.cdf).statistic
        # The KS statistic's 1e-6 quantile for n samples: sqrt(-log(5e-7) / 2n).
        assert d < np.sqrt(-np.log(5e-7) / (2 * n))


def test_gradients_of_the_differentiable_parameters():
    """d icdf / d parameter against scipy's quantile by central differences."""
    u = jnp.asarray([0.05, 0.5, 0.93])
    h = 1e-6
    cases = [
        (
            lambda mu: vp.LogNormal(mu, 0.4),
            -1.0,
            lambda p: st.lognorm(0.4, scale=np.exp(p)),
        ),
        (
            lambda s: vp.LogNormal(-1.0, s),
            0.4,
            lambda p: st.lognorm(p, scale=np.exp(-1.0)),
        ),
        (lambda s: vp.Weibull(2.0, s), 3.0, lambda p: st.weibull_min(2.0, scale=p)),
        (lambda k: vp.Weibull(k, 3.0), 2.0, lambda p: st.weibull_min(p, scale=3.0)),
        (lambda s: vp.Exponential(s), 2.5, lambda p: st.expon(scale=p)),
        (
            lambda m: vp.TruncatedNormal(m, 0.5, 0.0, 2.5),
            1.0,
            lambda p: st.truncnorm(-p / 0.5, (2.5 - p) / 0.5, loc=p, scale=0.5),
        ),
        (
            lambda hi: vp.Triangular(1.0, 1.5, hi),
            4.0,
            lambda p: st.triang(0.5 / (p - 1.0), loc=1.0, scale=p - 1.0),
        ),
        (lambda lo: vp.LogUniform(lo, 50.0), 0.1, lambda p: st.loguniform(p, 50.0)),
    ]
    for make, p0, ref in cases:
        icdf = lambda p, u, make=make: make(p).icdf(u)  # noqa: E731
        grad = jax.vmap(jax.grad(icdf), in_axes=(None, 0))
        got = np.asarray(grad(jnp.asarray(p0), u))
        want = (ref(p0 + h).ppf(np.asarray(u)) - ref(p0 - h).ppf(np.asarray(u))) / (
            2 * h
        )
        # Central differences: h**2 times the third derivative, and rounding / h.
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: vp.Exponential(0.0), "Exponential `scale` must be positive"),
        (lambda: vp.LogNormal(0.0, -1.0), "LogNormal `sigma` must be positive"),
        (lambda: vp.Weibull(0.01, 1.0), "Weibull `shape` must lie in"),
        (lambda: vp.TruncatedNormal(0.0, 1.0), "finite `low` or `high`"),
        (lambda: vp.TruncatedNormal(0.0, 1.0, 2.0, 1.0), "low < high"),
        (lambda: vp.TruncatedNormal(0.0, 1.0, 40.0, 41.0), "holds probability"),
        (lambda: vp.Triangular(0.0, 2.0, 1.0), "low <= mode <= high"),
        (lambda: vp.LogUniform(0.0, 1.0), "LogUniform needs `low > 0`"),
        (lambda: vp.LogUniform(2.0, 1.0), "low < high"),
    ],
)
def test_bad_parameters(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_megpc_with_a_lognormal_input():
    """A fixed partition of 4 elements of a LogNormal input, order 6: each
    element's family is the law conditioned on it, built numerically
    (`_megpc/_local.py`); against scipy quadrature of the exact moments."""
    law = vp.LogNormal(-1.0, 0.3)
    ref = st.lognorm(0.3, scale=np.exp(-1.0))
    me = vp.megpc(vp.Problem(Decay(), {"k": law}, TS, TIGHT), 6, elements=4)
    for i, t in enumerate(TS[1:], start=1):
        mean = _quad(ref, lambda k, t=t: np.exp(-k * t))
        second = _quad(ref, lambda k, t=t: np.exp(-2 * k * t))
        # Order 6 on a quarter of the law each: below 1e-10 (order 4: 1e-7).
        np.testing.assert_allclose(me.mean[i, 0], mean, rtol=1e-12)
        np.testing.assert_allclose(me.var[i, 0], second - mean**2, rtol=1e-8)


# --- Empirical: a Gaussian kernel density estimate of measured samples --------

DATA = np.concatenate(
    [
        np.random.default_rng(0).normal(0.0, 1.0, 300),
        np.random.default_rng(1).normal(4.0, 0.5, 100),
    ]
)


@functools.cache
def _empirical():
    law = vp.Empirical(DATA)
    h = float(law.bandwidth)
    # scipy's kernel standard deviation is bw_method times the data's std (ddof 1).
    kde = st.gaussian_kde(DATA, bw_method=h / DATA.std(ddof=1))
    return law, kde


def test_empirical_density_cdf_and_moments():
    law, kde = _empirical()
    x = np.linspace(-5.0, 8.0, 27)
    np.testing.assert_allclose(law.pdf(x), kde.pdf(x), rtol=1e-12)
    cdf = [kde.integrate_box_1d(-np.inf, v) for v in x]
    np.testing.assert_allclose(law.cdf(x), cdf, rtol=1e-12, atol=1e-15)
    h = float(law.bandwidth)
    # Silverman's rule, and the kernel estimate's moments in closed form.
    iqr = np.subtract(*np.percentile(DATA, [75, 25]))
    np.testing.assert_allclose(h, 0.9 * min(DATA.std(), iqr / 1.34) * 400**-0.2)
    np.testing.assert_allclose(law.mean, DATA.mean(), rtol=1e-13)
    np.testing.assert_allclose(law.var, DATA.var() + h**2, rtol=1e-13)


def test_empirical_icdf():
    """Against a root of scipy's kernel CDF (brentq), and d icdf / du."""
    law, kde = _empirical()
    u = np.array([1e-6, 1e-3, 0.1, 0.5, 0.74, 0.76, 0.9, 1 - 1e-3, 1 - 1e-6])
    got = np.asarray(law.icdf(u))
    want = [
        so.brentq(
            lambda x, p=p: kde.integrate_box_1d(-np.inf, x) - p, -20, 20, xtol=1e-14
        )
        for p in u
    ]
    # brentq's xtol, and the cdf's rounding over the density in the far tails.
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    d_u = np.asarray(jax.vmap(jax.grad(law.icdf))(jnp.asarray(u)))
    np.testing.assert_allclose(d_u, 1 / kde.pdf(got), rtol=1e-8)
    # Deep tails from the extreme kernels: finite and ordered.
    deep = np.asarray(law.icdf(jnp.asarray([1e-300, 1e-100, 1 - 1e-16])))
    assert np.all(np.isfinite(deep)) and np.all(np.diff(deep) > 0)


def test_empirical_family_is_orthonormal():
    """Arbitrary polynomial chaos: the family built from the kernel estimate is
    orthonormal under scipy's kernel density, degrees 0-6."""
    law, kde = _empirical()
    p = _orthonormal(law, 6)
    pieces = [
        si.quad_vec(lambda x: np.outer(p(x), p(x)) * kde.pdf(x)[0], a, b, epsrel=1e-13)[
            0
        ]
        for a, b in [(-15.0, -1.0), (-1.0, 1.0), (1.0, 3.0), (3.0, 5.0), (5.0, 15.0)]
    ]
    np.testing.assert_allclose(sum(pieces), np.eye(7), atol=1e-10)


def test_gpc_of_decay_with_an_empirical_law():
    """k from 500 measured values: gpc order 8 in the family built from their
    kernel estimate, against scipy quadrature of exp(-k t) under the estimate."""
    data = np.random.default_rng(2).lognormal(np.log(0.5), 0.3, 500)
    law = vp.Empirical(data)
    kde = st.gaussian_kde(data, bw_method=float(law.bandwidth) / data.std(ddof=1))
    pc = vp.gpc(vp.Problem(Decay(), {"k": law}, TS, TIGHT), 8)
    for i, t in enumerate(TS[1:], start=1):
        f = lambda k, t=t: np.exp(-np.outer([1.0, 2.0], k) * t)[:, 0] * kde.pdf(k)[0]  # noqa: E731
        mean, second = si.quad_vec(f, -1.0, 4.0, epsrel=1e-13)[0]
        np.testing.assert_allclose(pc.mean[i, 0], mean, rtol=1e-9)
        np.testing.assert_allclose(pc.var[i, 0], second - mean**2, rtol=1e-6)


@pytest.mark.parametrize(
    "samples, match",
    [
        (np.arange(9.0), "at least 10 samples"),
        (np.full(20, 3.0), "degenerate"),
        (np.r_[np.arange(20.0), np.nan], "finite"),
        (np.ones((5, 4)), "1-D"),
    ],
)
def test_empirical_bad_samples(samples, match):
    with pytest.raises(ValueError, match=match):
        vp.Empirical(samples)


# --- GridDensity: a density given on a grid, linear between its points --------

GRID = np.array([0.2, 0.4, 0.5, 0.8, 1.0, 1.5])
DENSITY = np.array([0.0, 3.0, 2.0, 2.5, 1.0, 0.0])  # normalised by the law


def _grid_pdf(x):
    """The reference density: numpy's interpolation, normalised by quad."""
    raw = lambda v: np.interp(v, GRID, DENSITY, left=0.0, right=0.0)  # noqa: E731
    return raw(x) / si.quad(raw, GRID[0], GRID[-1], points=GRID[1:-1])[0]


def _grid_quad(f):
    return si.quad_vec(
        lambda x: f(x) * _grid_pdf(x),
        GRID[0],
        GRID[-1],
        epsrel=1e-13,
        points=GRID[1:-1],
    )[0]


def test_grid_density_against_quadrature():
    law = vp.GridDensity(GRID, DENSITY)
    x = np.linspace(0.1, 1.6, 31)
    np.testing.assert_allclose(law.pdf(x), _grid_pdf(x), rtol=1e-12, atol=1e-14)
    ends = np.clip(x, GRID[0], GRID[-1])
    cdf = [si.quad(_grid_pdf, GRID[0], v, points=GRID[1:-1])[0] for v in ends]
    np.testing.assert_allclose(law.cdf(x), cdf, rtol=1e-12, atol=1e-14)
    mean = _grid_quad(lambda x: x)
    np.testing.assert_allclose(law.mean, mean, rtol=1e-12)
    np.testing.assert_allclose(
        law.var, _grid_quad(lambda x: (x - mean) ** 2), rtol=1e-11
    )
    u = np.array([1e-9, 0.01, 0.2, 0.5, 0.77, 0.99, 1 - 1e-9])
    q = np.asarray(law.icdf(u))
    # Roots of the reference CDF (quadrature of the reference density).
    want = [
        so.brentq(
            lambda v, p=p: si.quad(_grid_pdf, GRID[0], v, points=GRID[1:-1])[0] - p,
            GRID[0],
            GRID[-1],
            xtol=1e-15,
        )
        for p in u
    ]
    np.testing.assert_allclose(q, want, rtol=1e-10)
    d_u = np.asarray(jax.vmap(jax.grad(law.icdf))(jnp.asarray(u[1:-1])))
    np.testing.assert_allclose(d_u, 1 / _grid_pdf(q[1:-1]), rtol=1e-9)


def test_grid_density_family_and_gpc():
    """The family is orthonormal under the reference density (degrees 0-6),
    and gpc order 8 of dy/dt = -k y matches quadrature of exp(-k t)."""
    law = vp.GridDensity(GRID, DENSITY)
    p = _orthonormal(law, 6)
    gram = _grid_quad(lambda x: np.outer(p(x), p(x)))
    np.testing.assert_allclose(gram, np.eye(7), atol=1e-10)
    pc = vp.gpc(vp.Problem(Decay(), {"k": law}, TS, TIGHT), 8)
    for i, t in enumerate(TS[1:], start=1):
        mean, second = _grid_quad(lambda k, t=t: np.exp(-np.array([1.0, 2.0]) * k * t))
        # exp(-k t) is entire: measured at t = 2, order 4 misses the mean by
        # 1.5e-9 and the variance by 4.8e-6, order 8 by 5e-14 and 2e-13.
        np.testing.assert_allclose(pc.mean[i, 0], mean, rtol=1e-11)
        np.testing.assert_allclose(pc.var[i, 0], second - mean**2, rtol=1e-10)


@pytest.mark.parametrize(
    "x, density, match",
    [
        ([0.0], [1.0], "at least 2"),
        ([0.0, 1.0], [1.0, 1.0, 1.0], "one length"),
        ([0.0, 0.0, 1.0], [1.0, 1.0, 1.0], "strictly increasing"),
        ([0.0, 1.0], [-1.0, 1.0], "non-negative"),
        ([0.0, 1.0], [0.0, 0.0], "not all 0"),
    ],
)
def test_grid_density_bad_input(x, density, match):
    with pytest.raises(ValueError, match=match):
        vp.GridDensity(x, density)


def test_empirical_of_many_samples_of_a_known_law():
    """10^5 samples of Gamma(3, 0.5), binned onto 4096 points: the law's mean
    within sampling error of the Gamma's, its variance the samples' plus `h^2`
    (binning adds at most a quarter bin width squared); gpc order 6 of
    exp(-k t) against the Gamma's closed form `(1 + theta t)^-k` smoothed by
    the kernel (a Gaussian kernel of std `h` multiplies `E exp(-c k t)` by
    `exp(c^2 h^2 t^2 / 2)`, 0.2% at c = t = 1): the mean within 1e-3, the
    variance within 1e-2 (sampling error)."""
    data = np.random.default_rng(5).gamma(3.0, 0.5, 100_000)
    n = data.shape[0]
    law = vp.Empirical(data)
    h = float(law.bandwidth)
    assert abs(float(law.mean) - 1.5) < 5 * np.sqrt(0.75 / n)
    delta = (data.max() - data.min()) / 4095
    assert abs(float(law.var) - h**2 - data.var()) <= delta**2 / 4 + 1e-12
    # The sample variance's standard error: sqrt((mu4 - sigma^4) / n), with the
    # Gamma's mu4 = (3 + 6 / shape) sigma^4.
    assert abs(data.var() - 0.75) < 5 * 0.75 * np.sqrt(4 / n)
    pc = vp.gpc(vp.Problem(Decay(), {"k": law}, TS, TIGHT), 6)
    for i, t in enumerate(TS[1:], start=1):
        t = float(t)
        mean = (1 + 0.5 * t) ** -3 * np.exp(h**2 * t**2 / 2)
        second = (1 + t) ** -3 * np.exp(2 * h**2 * t**2)
        np.testing.assert_allclose(pc.mean[i, 0], mean, rtol=1e-3)
        np.testing.assert_allclose(pc.var[i, 0], second - mean**2, rtol=1e-2)
