"""Dependent inputs through a Gaussian copula (`_dependence.py`): the sampled law
against the copula's published rank correlation, gpc and megpc against closed
forms for correlated normals and against scipy quadrature of the Nataf map."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats as st
from helpers import Decay

import vehpc as vp

TS = jnp.asarray([0.0, 1.0, 2.0])
TIGHT = vp.Integrator(rtol=1e-11, atol=1e-13)
# y(t) = y0 exp(-k t), with (y0, k) jointly normal.
MY, SY, MK, SK = 1.0, 0.1, 0.5, 0.2


def _copula(r):
    return vp.GaussianCopula(jnp.asarray([[1.0, r], [r, 1.0]]))


def _normal_problem(r):
    uncertain = {"y0": vp.Normal(MY, SY), "k": vp.Normal(MK, SK)}
    return vp.Problem(Decay(), uncertain, TS, TIGHT, dependence=_copula(r))


def _normal_moments(r, t):
    """Mean and variance of `Y exp(-K t)` for jointly normal `(Y, K)`: under the
    measure tilted by `exp(b K)` (Stein's lemma), `Y` is normal with its mean
    moved by `b cov(Y, K)` and its variance unchanged."""
    cov = r * SY * SK

    def tilted(b):  # E[exp(b K)], and E[Y], E[Y^2] under the tilt
        m = MY + b * cov
        return np.exp(b * MK + 0.5 * b**2 * SK**2), m, m**2 + SY**2

    z1, m1, _ = tilted(-t)
    z2, _, s2 = tilted(-2 * t)
    mean = z1 * m1
    return mean, z2 * s2 - mean**2


@pytest.mark.parametrize("r", [-0.6, 0.0, 0.8])
def test_gpc_of_correlated_normals(r):
    """Hermite chaos in the germs, order 8, against the closed forms."""
    pc = vp.gpc(_normal_problem(r), 8)
    for i, t in enumerate(np.asarray(TS)[1:], start=1):
        mean, var = _normal_moments(r, t)
        # ECM's error is of the order of the first neglected Hermite term of
        # exp(-k t), (SK t)**9 / sqrt(9!) = 4e-7 at t = 2 (measured: mean 7e-9,
        # variance 1e-6, which sums the squares of 45 coefficients).
        np.testing.assert_allclose(pc.mean[i, 0], mean, rtol=1e-7)
        np.testing.assert_allclose(pc.var[i, 0], var, rtol=1e-5)


def test_gradient_with_respect_to_the_correlation():
    """d E[y(2)] / d r through gpc, against the closed form's derivative
    `-t SY SK E[exp(-k t)]`."""
    t = 2.0

    def mean(r):
        return vp.gpc(_normal_problem(r), 8).mean[-1, 0]

    got = jax.grad(mean)(0.3)
    want = -t * SY * SK * np.exp(-t * MK + 0.5 * (t * SK) ** 2)
    # Order 8's truncation, as above (measured 1e-7).
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_megpc_fixed_partition_of_the_germs():
    """MEgPC on a 2 x 2 partition of the germs' unit cube, order 6: the same
    closed forms, within order 6's truncation on each element (measured at
    t = 2: mean 4e-8, variance 1.5e-6)."""
    me = vp.megpc(_normal_problem(0.5), 6, elements=2)
    for i, t in enumerate(np.asarray(TS)[1:], start=1):
        mean, var = _normal_moments(0.5, t)
        np.testing.assert_allclose(me.mean[i, 0], mean, rtol=1e-6)
        np.testing.assert_allclose(me.var[i, 0], var, rtol=2e-5)


# Non-normal marginals: y0 uniform, k lognormal, normal-score correlation 0.7.
MARGINALS = {"y0": vp.Uniform(0.8, 1.2), "k": vp.LogNormal(np.log(0.5), 0.3)}
SCIPY = [st.uniform(0.8, 0.4), st.lognorm(0.3, scale=0.5)]
R = 0.7


def _nataf_moments(t, n=80):
    """Mean and variance of `y0 exp(-k t)` by a tensor Gauss-Hermite rule over
    the germs, with scipy's quantiles (an implementation of the Nataf map
    independent of vehpc's)."""
    x, w = np.polynomial.hermite_e.hermegauss(n)
    w = w / w.sum()
    z1, z2 = np.meshgrid(x, x, indexing="ij")
    ww = np.outer(w, w)
    s1, s2 = z1, R * z1 + np.sqrt(1 - R**2) * z2
    y0, k = SCIPY[0].ppf(st.norm.cdf(s1)), SCIPY[1].ppf(st.norm.cdf(s2))
    f = y0 * np.exp(-k * t)
    mean = np.sum(ww * f)
    return mean, np.sum(ww * f**2) - mean**2


def test_gpc_of_non_normal_marginals():
    """Uniform and LogNormal marginals through the copula: the Hermite chaos of
    the Nataf map converges slowly for the uniform marginal (`Phi` has Hermite
    coefficients that decay slowly). Measured, the variance at t = 1 (which the
    uniform y0 dominates): order 4 1e-2, 6 4e-3, 8 7e-4, 10 1.7e-4; the mean
    8e-7 at order 8 (2.5e-6 at t = 2)."""
    problem = vp.Problem(Decay(), MARGINALS, TS, TIGHT, dependence=_copula(R))
    pc = vp.gpc(problem, 8)
    for i, t in enumerate(np.asarray(TS)[1:], start=1):
        mean, var = _nataf_moments(t)
        np.testing.assert_allclose(pc.mean[i, 0], mean, rtol=1e-5)
        np.testing.assert_allclose(pc.var[i, 0], var, rtol=2e-3)


def test_monte_carlo_samples_the_copula():
    """Monte Carlo's inputs: the marginals (Kolmogorov-Smirnov) and Spearman's
    rank correlation of a Gaussian copula, `6 / pi * arcsin(r / 2)` (Kruskal
    1958); then the statistics of y(2) against the Gauss-Hermite reference."""
    problem = vp.Problem(Decay(), MARGINALS, TS, TIGHT, dependence=_copula(R))
    n = 20_000
    u = vp.sample_unit(jax.random.key(7), n, 2, "random")
    x = np.stack([np.asarray(c) for c in problem.from_unit_columns(u)], axis=1)
    for column, ref in zip(x.T, SCIPY, strict=True):
        # The KS statistic's 1e-6 quantile for n samples.
        assert st.kstest(column, ref.cdf).statistic < np.sqrt(-np.log(5e-7) / (2 * n))
    rho = st.spearmanr(x[:, 0], x[:, 1]).statistic
    # Spearman's rho has standard error below 1 / sqrt(n - 1): 5 of them.
    assert abs(rho - 6 / np.pi * np.arcsin(R / 2)) < 5 / np.sqrt(n - 1)
    mc = vp.monte_carlo(problem, 4000, sampler="lhs", key=jax.random.key(1))
    mean, var = _nataf_moments(2.0)
    # Within 5 standard errors of the mean (LHS only lowers it).
    assert abs(float(mc.mean[-1, 0]) - mean) < 5 * np.sqrt(var / 4000)


@pytest.mark.parametrize(
    "matrix, match",
    [
        ([[1.0, 0.5], [0.4, 1.0]], "symmetric"),
        ([[2.0, 0.5], [0.5, 1.0]], "unit diagonal"),
        ([[1.0, 1.0], [1.0, 1.0]], "positive definite"),
        (
            [[1.0, 0.9, -0.9], [0.9, 1.0, 0.9], [-0.9, 0.9, 1.0]],
            "smallest eigenvalue is -0.8",
        ),
        ([1.0, 0.5], "square matrix"),
        ([[1.0, np.nan], [np.nan, 1.0]], "finite"),
    ],
)
def test_bad_correlation(matrix, match):
    with pytest.raises(ValueError, match=match):
        vp.GaussianCopula(matrix)


def test_bad_dependence():
    uncertain = {"y0": vp.Normal(1.0, 0.1), "k": vp.Normal(0.5, 0.1)}
    three = vp.GaussianCopula(np.eye(3))
    with pytest.raises(ValueError, match="correlates 3 inputs, but `uncertain` has 2"):
        vp.Problem(Decay(), uncertain, TS, dependence=three)
    with pytest.raises(TypeError, match="must be a vehpc.GaussianCopula"):
        vp.Problem(Decay(), uncertain, TS, dependence=np.eye(2))


A1, A2 = 2.0, -0.7


class Linear(vp.AbstractModel):
    """Constant states `a . x` and `x1 + x2`."""

    x1: float | jax.Array = 0.0
    x2: float | jax.Array = 0.0

    def vector_field(self, t, y):
        return jnp.zeros_like(y)

    def initial_state(self):
        x1, x2 = jnp.asarray(self.x1, float), jnp.asarray(self.x2, float)
        return jnp.stack([A1 * x1 + A2 * x2, x1 + x2])


def _linear_problem(marginals, r):
    return vp.Problem(Linear(), marginals, TS, dependence=_copula(r))


def test_linear_gaussian_variance_and_sensitivity():
    """`y = a . x`, x normal with covariance Sigma: var = a^T Sigma a; the germs'
    Sobol indices are x1's full index Var(E[y | x1]) / var and x2's given x1,
    E[Var(y | x1)] / var (conditional normal formulas)."""
    s1, s2, r = 0.3, 1.5, -0.45
    pc = vp.gpc(
        _linear_problem({"x1": vp.Normal(1.0, s1), "x2": vp.Normal(-2.0, s2)}, r), 2
    )
    a = np.array([A1, A2])
    sigma = np.array([[s1**2, r * s1 * s2], [r * s1 * s2, s2**2]])
    var = a @ sigma @ a
    np.testing.assert_allclose(pc.var[:, 0], var, rtol=1e-10)
    np.testing.assert_allclose(pc.mean[:, 0], A1 * 1.0 + A2 * -2.0, rtol=1e-12)
    # E[y | x1] = a1 x1 + a2 (mu2 + r s2 / s1 (x1 - mu1)),
    # Var(y | x1) = a2^2 s2^2 (1 - r^2).
    first = (A1 + A2 * r * s2 / s1) ** 2 * s1**2 / var
    given = A2**2 * s2**2 * (1 - r**2) / var
    sobol = pc.sobol()
    np.testing.assert_allclose(sobol.first["x1"][:, 0], first, rtol=1e-10)
    np.testing.assert_allclose(sobol.total["x2"][:, 0], given, rtol=1e-10)
    np.testing.assert_allclose(first + given, 1.0, rtol=1e-12)


def test_lognormal_marginals_sum():
    """`x1 + x2` for LogNormal marginals under a Gaussian copula: mean and
    variance in closed form (`cov = exp(m1 + m2 + (s1^2 + s2^2) / 2) (exp(r s1 s2)
    - 1)`), gpc order 12: the Hermite coefficients of exp(s z) are
    s^n / sqrt(n!), 0.4^13 / sqrt(13!) = 1e-9 of the first."""
    m1, s1, m2, s2, r = 0.2, 0.3, -0.5, 0.4, 0.6
    marginals = {"x1": vp.LogNormal(m1, s1), "x2": vp.LogNormal(m2, s2)}
    pc = vp.gpc(_linear_problem(marginals, r), 12)
    mean = np.exp(m1 + s1**2 / 2) + np.exp(m2 + s2**2 / 2)
    var = (
        np.expm1(s1**2) * np.exp(2 * m1 + s1**2)
        + np.expm1(s2**2) * np.exp(2 * m2 + s2**2)
        + 2 * np.exp(m1 + m2 + (s1**2 + s2**2) / 2) * np.expm1(r * s1 * s2)
    )
    np.testing.assert_allclose(pc.mean[:, 1], mean, rtol=1e-8)
    np.testing.assert_allclose(pc.var[:, 1], var, rtol=1e-8)


def test_normal_score_correlation_of_monte_carlo_samples():
    """10^5 Monte Carlo inputs: the correlation of their normal scores
    `Phi^-1(F_i(X_i))` (scipy's cdf) within 0.01 of the target."""
    marginals = {"x1": vp.Weibull(1.5, 2.0), "x2": vp.Triangular(0.0, 0.2, 1.0)}
    refs = [st.weibull_min(1.5, scale=2.0), st.triang(0.2, 0.0, 1.0)]
    problem = _linear_problem(marginals, -0.6)
    u = vp.sample_unit(jax.random.key(11), 100_000, 2, "random")
    x = [np.asarray(c) for c in problem.from_unit_columns(u)]
    scores = [st.norm.ppf(ref.cdf(c)) for c, ref in zip(x, refs, strict=True)]
    assert abs(np.corrcoef(scores)[0, 1] - (-0.6)) < 0.01


def test_std_gradient_against_central_differences():
    """d std / d r of gpc through the copula (y = a . x with Gamma and uniform
    marginals), against central differences of the same gpc."""
    marginals = {"x1": vp.Gamma(3.0, 0.5), "x2": vp.Uniform(-1.0, 2.0)}

    def std(r):
        return vp.gpc(_linear_problem(marginals, r), 4).std[-1, 0]

    r, h = 0.35, 1e-5
    got = jax.grad(std)(r)
    want = (std(r + h) - std(r - h)) / (2 * h)
    # h^2 times the third derivative, and rounding (1e-16 / 1e-5).
    np.testing.assert_allclose(got, want, rtol=1e-5)


# --- chains of conditional laws (Rosenblatt) ----------------------------------


def _chained_normals(r):
    """(y0, k) jointly normal as above, given as k and then y0 given k."""
    slope, spread = r * SY / SK, SY * np.sqrt(1 - r**2)
    uncertain = {
        "k": vp.Normal(MK, SK),
        "y0": vp.Conditional(lambda k: vp.Normal(MY + slope * (k - MK), spread)),
    }
    return vp.Problem(Decay(), uncertain, TS, TIGHT)


@pytest.mark.parametrize("r", [-0.6, 0.8])
def test_gpc_of_a_chain_of_normals(r):
    """The same joint normal as `test_gpc_of_correlated_normals`, by a
    conditional law: the same closed forms, the same tolerances; a fixed-
    partition megpc too."""
    problem = _chained_normals(r)
    assert problem.dependence.location_scale
    pc = vp.gpc(problem, 8)
    me = vp.megpc(problem, 6, elements=2)
    for i, t in enumerate(np.asarray(TS)[1:], start=1):
        mean, var = _normal_moments(r, t)
        np.testing.assert_allclose(pc.mean[i, 0], mean, rtol=1e-7)
        np.testing.assert_allclose(pc.var[i, 0], var, rtol=1e-5)
        np.testing.assert_allclose(me.mean[i, 0], mean, rtol=1e-6)
        np.testing.assert_allclose(me.var[i, 0], var, rtol=2e-5)


def test_monte_carlo_samples_a_chain():
    """10^5 inputs of the chain: y0's mean and std, and its correlation with k,
    within 5 standard errors of the joint normal's."""
    r, n = 0.8, 100_000
    u = vp.sample_unit(jax.random.key(4), n, 2, "random")
    k, y0 = (np.asarray(c) for c in _chained_normals(r).from_unit_columns(u))
    assert abs(y0.mean() - MY) < 5 * SY / np.sqrt(n)
    assert abs(y0.std() - SY) < 5 * SY / np.sqrt(2 * n)
    # The sample correlation's standard error: (1 - r^2) / sqrt(n).
    assert abs(np.corrcoef(k, y0)[0, 1] - r) < 5 * (1 - r**2) / np.sqrt(n)


def test_a_chain_whose_family_changes():
    """y0 given k ~ Gamma(1 + k, 1): its family (Laguerre(k)) moves with k, so
    gpc refuses the chain; Monte Carlo samples it (E y0 = 1 + E k)."""
    uncertain = {
        "k": vp.Uniform(0.2, 0.8),
        "y0": vp.Conditional(lambda k: vp.Gamma(1.0 + k, 1.0)),
    }
    problem = vp.Problem(Decay(), uncertain, TS)
    assert not problem.dependence.location_scale
    with pytest.raises(ValueError, match="family changes with the inputs"):
        vp.gpc(problem, 3)
    # Each sample's Gamma quantile is solved for its own shape: few samples.
    n = 1000
    u = vp.sample_unit(jax.random.key(9), n, 2, "lhs")
    y0 = np.asarray(problem.from_unit_columns(u)[1])
    # Var y0 = E[1 + k] + Var k = 1.5 + 0.03.
    assert abs(y0.mean() - 1.5) < 5 * np.sqrt(1.53 / n)


def test_bad_chains():
    normal = vp.Normal(0.5, 0.1)
    later = {"k": vp.Conditional(lambda y0: vp.Normal(y0, 0.1)), "y0": normal}
    with pytest.raises(ValueError, match=r"conditional on \['y0'\], which are not"):
        vp.Problem(Decay(), later, TS)
    chain = {"k": normal, "y0": vp.Conditional(lambda k: vp.Normal(k, 0.1))}
    with pytest.raises(ValueError, match="`dependence` must then be None"):
        vp.Problem(Decay(), chain, TS, dependence=_copula(0.2))
    with pytest.raises(TypeError, match="must return a vehpc distribution"):
        vp.Problem(Decay(), {"k": normal, "y0": vp.Conditional(lambda k: k)}, TS)
    with pytest.raises(ValueError, match="named parameters"):
        vp.Conditional(lambda *args: vp.Normal(0.0, 1.0))


@pytest.mark.parametrize("chained", [False, True], ids=["copula", "chain"])
def test_adaptive_megpc_of_dependent_inputs(chained):
    """Adaptive MEgPC P=3 splits the germs' unit cube with the compiled loop
    mapping germs to inputs through the copula or the chain: against the closed
    forms at t = 2, far closer than gPC P=3 (measured: copula 53 elements,
    variance 1.7e-7 against gPC's 3.3e-3; chain 18 elements, 1.1e-5 against
    5.5e-3). The final nodes are solved again (`"deferred"`), so the tolerances
    are the partition's; the default's projection adds 1.2e-6 to the mean."""
    r = 0.5
    base = _chained_normals(r) if chained else _normal_problem(r)
    ts = jnp.linspace(0.0, 2.0, 21)
    problem = vp.Problem(
        base.model,
        base.uncertain,
        ts,
        TIGHT,
        dependence=None if chained else base.dependence,
    )
    split = vp.AdaptiveSplitting(1e-4, check_every=1, restart="deferred")
    me = vp.megpc(problem, 3, split)
    mean, var = _normal_moments(r, 2.0)
    assert len(me.elements) > 10
    np.testing.assert_allclose(me.mean[-1, 0], mean, rtol=1e-6)
    np.testing.assert_allclose(me.var[-1, 0], var, rtol=1e-4 if chained else 1e-6)


def test_exceedance_probability_from_the_surrogate():
    """`P(a . x > limit)` for correlated normal inputs by 10^6 samples of the gpc
    surrogate (exact here: the output is linear), against `1 - Phi((limit - m)
    / s)`, within 5 of the reported standard errors; no sample beyond 12 s
    gives p = 0 with an infinite coefficient of variation."""
    s1, s2, r = 0.3, 1.5, -0.45
    marginals = {"x1": vp.Normal(1.0, s1), "x2": vp.Normal(-2.0, s2)}
    pc = vp.gpc(_linear_problem(marginals, r), 1)
    m = A1 * 1.0 + A2 * -2.0
    s = np.sqrt(A1**2 * s1**2 + A2**2 * s2**2 + 2 * A1 * A2 * r * s1 * s2)
    for limit in [m + 0.5 * s, m + 2.5 * s]:
        out = pc.exceedance(limit, key=jax.random.key(8), state=0)
        p = st.norm.sf((limit - m) / s)
        assert out.n == 1_000_000
        np.testing.assert_allclose(
            out.cov, np.sqrt((1 - out.probability) / (out.n * out.probability))
        )
        assert np.all(
            np.abs(np.asarray(out.probability) - p) < 5 * p * np.asarray(out.cov)
        )
    none = pc.exceedance(m + 12 * s, key=jax.random.key(8), n=10_000)
    assert np.all(np.asarray(none.probability) == 0) and np.all(np.isinf(none.cov))
    with pytest.raises(ValueError, match="`state` must be an int in"):
        pc.exceedance(0.0, key=jax.random.key(0), state=2)
