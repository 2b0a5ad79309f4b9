"""Input distributions against scipy.stats (paper Table 1, eq 9)."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special as sp
import scipy.stats as st

import vehpc as vp

# (vehpc distribution, the same law in scipy, the standard variable in scipy)
CASES = {
    "uniform": (
        vp.Uniform(360.0, 440.0),
        st.uniform(loc=360.0, scale=80.0),
        st.uniform(loc=-1.0, scale=2.0),
    ),
    "uniform-negative": (
        vp.Uniform(-3.0, -0.5),
        st.uniform(loc=-3.0, scale=2.5),
        st.uniform(loc=-1.0, scale=2.0),
    ),
    "normal": (vp.Normal(400.0, 20.0), st.norm(400.0, 20.0), st.norm()),
    "normal-small": (vp.Normal(-1.5, 0.01), st.norm(-1.5, 0.01), st.norm()),
    "gamma": (vp.Gamma(2.5, 1.5), st.gamma(2.5, scale=1.5), st.gamma(2.5)),
    "gamma-skewed": (vp.Gamma(0.6, 3.0), st.gamma(0.6, scale=3.0), st.gamma(0.6)),
    "gamma-peaked": (vp.Gamma(30.0, 0.2), st.gamma(30.0, scale=0.2), st.gamma(30.0)),
    "beta": (
        vp.Beta(2.0, 3.0, 1.0, 4.0),
        st.beta(2.0, 3.0, loc=1.0, scale=3.0),
        st.beta(2.0, 3.0, loc=-1.0, scale=2.0),
    ),
    "beta-unit": (
        vp.Beta(5.0, 1.5),
        st.beta(5.0, 1.5),
        st.beta(5.0, 1.5, loc=-1.0, scale=2.0),
    ),
    "beta-u-shaped": (
        vp.Beta(0.5, 0.7, -2.0, 3.0),
        st.beta(0.5, 0.7, loc=-2.0, scale=5.0),
        st.beta(0.5, 0.7, loc=-1.0, scale=2.0),
    ),
}

# One array of probabilities for every icdf call, tails included ([1e-6, 1-1e-6]),
# so that each distribution class compiles its root finder once.
U = np.concatenate(
    [[1e-6, 1e-5, 1e-4, 1e-3], np.linspace(0.01, 0.99, 35), [1 - 1e-3, 1 - 1e-6]]
)
XI = np.linspace(-0.95, 0.95, 41)


def _args(dist):
    """Constructor arguments (fixed, differentiable) of a distribution."""
    if isinstance(dist, vp.Uniform):
        return (), (dist.low, dist.high)
    if isinstance(dist, vp.Normal):
        return (), (dist.mu, dist.sigma)
    if isinstance(dist, vp.Gamma):
        return (), (dist.shape, dist.theta)
    # Beta's a and b are not differentiable (see test_beta_icdf_gradient_wrt_shape).
    return (dist.a, dist.b), (dist.low, dist.high)


@functools.cache
def _program(cls):
    """Everything evaluated of one distribution class, as one jitted program.

    Compilation dominates the run time (each root-finding icdf compiles its
    bisection over incomplete gamma / beta functions), so the root finder
    appears once, under `vmap(value_and_grad)`, and the parameters are traced
    arguments shared by every case of the class.
    """

    def icdf(fixed, params, u):
        return cls(*fixed, *params).icdf(u)

    def run(fixed, params, x, x_cdf, xi):
        dist = cls(*fixed, *params)
        n, m = len(U), len(x)
        # One call per function: each call site of an incomplete gamma / beta
        # function is compiled separately.
        points = jnp.concatenate([x, x_cdf, dist.from_standard(xi)])
        cdf = dist.cdf(points)
        pdf = dist.pdf(points)
        value_and_grad = jax.vmap(
            jax.value_and_grad(icdf, argnums=(1, 2)), in_axes=(None, None, 0)
        )
        u = jnp.concatenate([U, cdf[:m]])
        values, (d_params, d_u) = value_and_grad(fixed, params, u)
        return {
            "pdf": pdf[:m],
            "pdf_grid": pdf[m : 2 * m],
            "cdf": cdf[m : 2 * m],
            "cdf_of_standard": cdf[2 * m :],
            "icdf": values[:n],
            "icdf_cdf": values[n:],
            "cdf_icdf": dist.cdf(values[:n]),
            "d_params": [g[:n] for g in d_params],
            "d_u": d_u[:n],
            "from_standard": dist.from_standard(XI),
            "to_from": dist.to_standard(dist.from_standard(XI)),
            "from_to": dist.from_standard(dist.to_standard(x)),
            "standard_pdf": dist.standard_pdf(xi),
            "standard_cdf": dist.standard_cdf(xi),
        }

    return jax.jit(run)


@functools.cache
def _values(name):
    dist, ref, std_ref = CASES[name]
    x = ref.ppf(U)
    lo, hi = x[0], x[-1]
    # A grid reaching past both ends of the support (pdf 0, cdf 0 and 1 there).
    x_cdf = np.linspace(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), 41)
    xi = std_ref.ppf(U)
    out = _program(type(dist))(*_args(dist), x, x_cdf, xi)
    return jax.tree.map(np.asarray, out) | {"x": x, "x_cdf": x_cdf, "xi": xi}


@pytest.fixture(params=list(CASES))
def name(request):
    return request.param


# The interior probabilities of U, 0.01 ... 0.99: near a singular Beta edge the
# density or cdf of a float x is only as good as x's rounding (eps * |x|) times
# the density's log-slope, so the far tails are checked through the icdf only.
INNER = slice(4, -2)


def test_pdf_matches_scipy(name):
    _, ref, _ = CASES[name]
    v = _values(name)
    # Closed-form densities (log-gamma / log-beta normalisers): rounding only.
    np.testing.assert_allclose(v["pdf"][INNER], ref.pdf(v["x"][INNER]), rtol=1e-10)


def test_cdf_matches_scipy(name):
    _, ref, _ = CASES[name]
    v = _values(name)
    # Incomplete gamma / beta and ndtr are accurate to ~1e-14; the map to the
    # standard variable rounds x by ~eps*|x|, which near a singular Beta edge
    # moves the cdf by ~1e-11 absolute, hence atol=1e-10.
    np.testing.assert_allclose(v["cdf"], ref.cdf(v["x_cdf"]), rtol=1e-10, atol=1e-10)


def test_pdf_on_a_grid_past_the_support(name):
    _, ref, _ = CASES[name]
    v = _values(name)
    lo, hi = ref.support()
    outside = (v["x_cdf"] < lo) | (v["x_cdf"] > hi)
    np.testing.assert_array_equal(v["pdf_grid"][outside], 0.0)
    # Grid points stay >= 1/100 of the support's width from a singular edge.
    np.testing.assert_allclose(v["pdf_grid"], ref.pdf(v["x_cdf"]), rtol=1e-10)


def test_icdf_matches_scipy(name):
    _, ref, _ = CASES[name]
    # Gamma and Beta: 80 bisection halvings (bracket / 2**80) then one Newton
    # step, so the root is exact to rounding; 1e-8 covers the cdf's rounding
    # amplified by 1/pdf in the tails.
    np.testing.assert_allclose(_values(name)["icdf"], ref.ppf(U), rtol=1e-8)


def test_icdf_cdf_round_trip(name):
    v = _values(name)
    np.testing.assert_allclose(v["icdf_cdf"], v["x"], rtol=1e-9)
    # atol: the cdf at the float nearest the root (see test_cdf_matches_scipy).
    np.testing.assert_allclose(v["cdf_icdf"], U, rtol=1e-9, atol=1e-10)


def test_icdf_gradient_wrt_u_is_inverse_density(name):
    _, ref, _ = CASES[name]
    # d icdf / du = 1 / pdf(icdf(u)) (inverse function theorem): the Newton
    # step's derivative 1 / pdf(x0) at the converged root, to rounding.
    expected = 1.0 / ref.pdf(ref.ppf(U))
    np.testing.assert_allclose(_values(name)["d_u"][INNER], expected[INNER], 1e-8)
    # In the far tails of the U-shaped Beta the root's rounding (see INNER)
    # moves the density by up to ~1e-5 relative.
    np.testing.assert_allclose(_values(name)["d_u"], expected, 1e-4)


def _scipy_law(dist, fixed, params):
    if isinstance(dist, vp.Uniform):
        return st.uniform(params[0], params[1] - params[0])
    if isinstance(dist, vp.Normal):
        return st.norm(*params)
    if isinstance(dist, vp.Gamma):
        return st.gamma(params[0], scale=params[1])
    return st.beta(*fixed, loc=params[0], scale=params[1] - params[0])


def test_icdf_gradient_wrt_parameters(name):
    """Gradients w.r.t. each differentiable parameter against central finite
    differences of scipy's ppf; Gamma's shape goes through the implicit-function
    Newton step after the (non-differentiated) bisection."""
    dist, _, _ = CASES[name]
    fixed, params = ([float(p) for p in group] for group in _args(dist))
    grads = _values(name)["d_params"]
    for i in range(len(params)):
        h = 1e-5 * max(1.0, abs(params[i]))
        up, down = list(params), list(params)
        up[i] += h
        down[i] -= h
        fd = _scipy_law(dist, fixed, up).ppf(U) - _scipy_law(dist, fixed, down).ppf(U)
        fd /= 2 * h
        # Central differences: O(h^2) truncation (< 1e-7 relative even in the
        # far tails) plus scipy's ~1e-14 ppf rounding over h ~ 1e-5.
        np.testing.assert_allclose(grads[i], fd, rtol=1e-6, atol=1e-9, err_msg=str(i))


@pytest.mark.xfail(
    raises=ValueError,
    strict=True,
    reason="jax.scipy.special.betainc has no derivative in a or b (Beta's shape "
    "parameters fix the Jacobi family and are documented as not differentiable)",
)
@pytest.mark.parametrize("which", ["a", "b"])
def test_beta_icdf_gradient_wrt_shape(which):
    def build(p):
        return vp.Beta(p, 3.0, 1.0, 4.0) if which == "a" else vp.Beta(2.0, p, 1, 4)

    def ppf(p):
        a, b = (p, 3.0) if which == "a" else (2.0, p)
        return st.beta.ppf(0.3, a, b, loc=1.0, scale=3.0)

    p0, h = (2.0 if which == "a" else 3.0), 1e-5
    grad = jax.grad(lambda p: build(p).icdf(0.3))(p0)
    np.testing.assert_allclose(grad, (ppf(p0 + h) - ppf(p0 - h)) / (2 * h), 1e-6)


@pytest.mark.parametrize("moment", ["mean", "var", "std"])
def test_moment_properties_match_scipy(name, moment):
    dist, ref, _ = CASES[name]
    # From the recurrence coefficients (closed forms): rounding only.
    np.testing.assert_allclose(getattr(dist, moment), getattr(ref, moment)(), 1e-12)


def _affine(dist):
    """Paper eq 9's (mu, sigma), written out per distribution."""
    if isinstance(dist, vp.Uniform | vp.Beta):
        return (dist.low + dist.high) / 2, (dist.high - dist.low) / 2
    if isinstance(dist, vp.Normal):
        return dist.mu, dist.sigma
    return 0.0, dist.theta


def test_from_standard_is_eq_9(name):
    """X = loc + scale * xi, and to_standard inverts it."""
    dist, _, _ = CASES[name]
    v = _values(name)
    loc, scale = _affine(dist)
    np.testing.assert_allclose(v["from_standard"], loc + scale * XI, rtol=1e-14)
    np.testing.assert_allclose(v["to_from"], XI, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(v["from_to"], v["x"], rtol=1e-12)


def test_standard_variable_is_documented_law(name):
    """Through eq 9 the physical law is that of the documented standard xi:
    U(-1, 1), N(0, 1), Gamma(shape, 1), Beta(a, b) stretched to [-1, 1]."""
    _, _, std_ref = CASES[name]
    v = _values(name)
    xi = v["xi"][INNER]
    np.testing.assert_allclose(v["cdf_of_standard"][INNER], U[INNER], rtol=1e-10)
    np.testing.assert_allclose(v["standard_cdf"][INNER], std_ref.cdf(xi), rtol=1e-10)
    np.testing.assert_allclose(v["standard_pdf"][INNER], std_ref.pdf(xi), rtol=1e-10)


# Eager root-finding icdf calls compile once per class and shape, so the eager
# calls here share the shape of the Gamma and Beta draws in the sample test.
N_DRAWS = 1_000
U_DRAWS = np.concatenate([U, np.linspace(0.02, 0.98, N_DRAWS - len(U))])


def _n_draws(dist):
    # Uniform and Normal draws are cheap; each Gamma or Beta draw costs 80
    # incomplete gamma / beta evaluations (bisection), so fewer of those.
    return 200_000 if isinstance(dist, vp.Uniform | vp.Normal) else N_DRAWS


def test_standard_icdf_eager(name):
    dist, _, std_ref = CASES[name]
    u = U_DRAWS if _n_draws(dist) == N_DRAWS else np.resize(U_DRAWS, _n_draws(dist))
    # As test_icdf_matches_scipy, in the standard variable.
    np.testing.assert_allclose(
        dist.standard_icdf(u), std_ref.ppf(u), rtol=1e-8, atol=1e-15
    )


def _standard_moment(dist, k: int) -> float:
    """E[xi^k] of the documented standard variable, in closed form."""
    if isinstance(dist, vp.Uniform):  # U(-1, 1)
        return 0.0 if k % 2 else 1.0 / (k + 1)
    if isinstance(dist, vp.Normal):  # N(0, 1): (k - 1)!!
        return 0.0 if k % 2 else float(math.prod(range(k - 1, 0, -2)))
    if isinstance(dist, vp.Gamma):  # Gamma(shape, 1): rising factorial
        return float(sp.poch(float(dist.shape), k))
    # xi = 2 s - 1 with s ~ Beta(a, b), E[s^j] = (a)_j / (a + b)_j
    a, b = float(dist.a), float(dist.b)
    return sum(
        math.comb(k, j) * 2**j * (-1) ** (k - j) * sp.poch(a, j) / sp.poch(a + b, j)
        for j in range(k + 1)
    )


@functools.cache
def _gauss_rule(name):
    return tuple(np.asarray(v) for v in CASES[name][0].polynomials().gauss(8))


@pytest.mark.parametrize("k", range(9))
def test_family_gauss_rule_integrates_standard_moments(name, k):
    """The Askey family's measure is the standard variable's law (Table 1)."""
    dist, _, _ = CASES[name]
    nodes, weights = _gauss_rule(name)
    # An 8-point Gauss rule is exact for degree <= 15; the rest is rounding,
    # relative to the size of the terms summed (|xi|^k).
    size = np.sum(weights * np.abs(nodes) ** k)
    got = np.sum(weights * nodes**k)
    np.testing.assert_allclose(got, _standard_moment(dist, k), atol=1e-12 * size)


def test_family_matches_table_1():
    assert isinstance(vp.Uniform(0.0, 1.0).polynomials(), vp.Legendre)
    assert isinstance(vp.Normal(0.0, 1.0).polynomials(), vp.Hermite)
    lag = vp.Gamma(2.5, 1.0).polynomials()
    assert isinstance(lag, vp.Laguerre) and lag.alpha == pytest.approx(1.5)
    jac = vp.Beta(2.0, 3.0).polynomials()
    assert isinstance(jac, vp.Jacobi)
    assert (jac.alpha, jac.beta) == pytest.approx((2.0, 1.0))


def test_sample_moments_and_law(name):
    dist, ref, _ = CASES[name]
    n = _n_draws(dist)
    key = jax.random.key(list(CASES).index(name))
    x = np.asarray(dist.sample(key, (n,)))
    assert x.shape == (n,)
    lo, hi = ref.support()
    assert np.all((x >= lo) & (x <= hi))
    mean, var = ref.mean(), ref.var()
    mu4 = (ref.stats("k") + 3.0) * var**2
    # 5 standard errors: a false alarm has probability ~6e-7 per check.
    assert abs(x.mean() - mean) < 5 * math.sqrt(var / n)
    assert abs(x.var(ddof=1) - var) < 5 * math.sqrt((mu4 - var**2) / n)
    # Kolmogorov-Smirnov: p < 1e-4 only if the law is wrong (or 1e-4 bad luck).
    assert st.kstest(x, ref.cdf).pvalue > 1e-4
    if n == 200_000:  # determinism, where another draw is cheap
        np.testing.assert_array_equal(dist.sample(key, (n,)), x)
        assert not np.allclose(dist.sample(jax.random.key(99), (n,)), x)


def test_from_sigma_u_table_2():
    u = vp.from_sigma_u(400, 40)
    assert isinstance(u, vp.Uniform)
    assert (float(u.low), float(u.high)) == (360.0, 440.0)
    n = vp.from_sigma_u(400, 40, "normal")
    assert isinstance(n, vp.Normal)
    assert (float(n.mean), float(n.std)) == (400.0, 20.0)
    # sigma_U is the uniform's half width: std sigma_U / sqrt(3).
    assert float(u.std) == pytest.approx(40 / math.sqrt(3), rel=1e-14)


@pytest.mark.parametrize(
    "method",
    ["pdf", "cdf", "icdf", "from_standard", "to_standard"]
    + ["standard_pdf", "standard_cdf", "standard_icdf"],
)
def test_integer_arrays_are_taken_as_floats(name, method):
    # What their float values give, also under strict dtype promotion (see
    # conftest), which refuses int64 with float64 implicitly.
    dist = CASES[name][0]
    ints = np.array([0, 1]) if "icdf" in method else np.arange(-2, 3)
    f = getattr(dist, method)
    np.testing.assert_array_equal(f(ints), f(ints.astype(float)))


@pytest.mark.parametrize("law", [vp.Beta(2.0, 3.0), vp.Gamma(2.5, 1.5)])
def test_inverse_cdf_holds_few_incomplete_function_loops(law):
    # Compile time grows with the copies of the incomplete function's loops:
    # one in the table's solve (both tails at once), one in the refinement and
    # (Beta) one in the lower-tail re-solve, with Gamma's series and fraction
    # two loops each. Tabulating each tail on its own, a separate evaluation
    # for the table's slopes and an unrolled re-solve gave 12 and 13.
    u = jnp.linspace(0.01, 0.99, 5)
    icdf = lambda u: law.icdf(u)  # noqa: E731
    for f in (icdf, jax.vmap(jax.grad(icdf))):
        assert jax.jit(f).lower(u).as_text().count("stablehlo.while") <= 6
