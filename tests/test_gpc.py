"""gPC against closed-form moments and a quadrature reference over scipy solves."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special as sps
from helpers import (
    Constant,
    Decay,
    Polynomial,
    ishigami,
    quarter_car_rhs,
    scipy_solve,
    sine_road,
    step_road,
    tensor_gauss_legendre,
)

import vehpc as vp

TIGHT = vp.Integrator(rtol=1e-10, atol=1e-12)
TS = jnp.linspace(0.0, 2.0, 21)


def _decay_moments(law, t):
    """E[exp(-k t)] and E[exp(-2 k t)] for the law of k, in closed form."""
    t = np.asarray(t)
    s = np.where(t > 0, t, 1.0)
    if law[0] == "uniform":
        a, b = law[1:]
        m1 = np.where(t > 0, (np.exp(-a * s) - np.exp(-b * s)) / ((b - a) * s), 1.0)
        m2 = np.where(
            t > 0, (np.exp(-2 * a * s) - np.exp(-2 * b * s)) / (2 * (b - a) * s), 1.0
        )
    elif law[0] == "normal":
        mu, sd = law[1:]
        m1 = np.exp(-mu * t + 0.5 * sd**2 * t**2)
        m2 = np.exp(-2 * mu * t + 2 * sd**2 * t**2)
    elif law[0] == "gamma":  # moment generating function (1 - theta s)^-k at s=-t
        k, theta = law[1:]
        m1 = (1 + theta * t) ** -k
        m2 = (1 + 2 * theta * t) ** -k
    else:  # beta on [low, high]: E exp(-t X) = exp(-low t) 1F1(a; a+b; -(high-low) t)
        a, b, lo, hi = law[1:]
        m1 = np.exp(-lo * t) * sps.hyp1f1(a, a + b, -(hi - lo) * t)
        m2 = np.exp(-2 * lo * t) * sps.hyp1f1(a, a + b, -2 * (hi - lo) * t)
    return m1, m2


LAWS = {
    "uniform": (("uniform", 0.5, 1.5), vp.Uniform(0.5, 1.5)),
    "normal": (("normal", 1.0, 0.2), vp.Normal(1.0, 0.2)),
    "gamma": (("gamma", 4.0, 0.25), vp.Gamma(4.0, 0.25)),
    "beta": (("beta", 2.0, 3.0, 0.5, 1.5), vp.Beta(2.0, 3.0, 0.5, 1.5)),
}


@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize(
    "nodes",
    [
        "ecm",
        "gauss",
        "regression",
        "christoffel",
        "sparse-grid",
        "leja",
        "sparse-christoffel",
    ],
)
def test_decay_moments_one_input(law, nodes, request):
    if (law, nodes) == ("gamma", "regression"):
        # Unweighted least squares on a finite sample leaves a degree-8 Laguerre
        # expansion uncontrolled in the Gamma tail beyond the sampled range, so
        # its L2 norm (the variance) is wrong by 13-120% (four keys, 2 to 5
        # points a term): the known limitation of plain regression for
        # unbounded laws, which the Christoffel-weighted fits of the induced
        # measure's points (the "christoffel" cases) remove.
        request.applymarker(
            pytest.mark.xfail(strict=True, reason="plain regression, Gamma tail")
        )
    if nodes == "christoffel":
        nodes = vp.Regression(weighting="christoffel")
    if nodes == "sparse-christoffel":
        # 30 points for the 9 terms (measured over four keys: mean within
        # 1.5e-4 and variance within 4e-4 for the Gamma law, where unweighted
        # sparse regression errs by 0.3 on the variance).
        nodes = vp.SparseRegression(30, weighting="christoffel")
    if nodes == "leja":
        nodes = vp.SparseGrid("leja")
    ref, dist = LAWS[law]
    problem = vp.Problem(Decay(), {"k": dist}, TS, TIGHT)
    pc = vp.gpc(problem, order=8, nodes=nodes, key=jax.random.key(1))
    m1, m2 = _decay_moments(ref, np.asarray(TS))
    # Order 8 on |k t| spreads <= 2: truncation error ~ spread^9 / (2^9 9!) < 1e-6
    # relative for the bounded laws; the unbounded laws' tails cost more.
    tol = 1e-6 if law in ("uniform", "beta") else 1e-4
    var_tol = 50 * tol
    if law == "gamma" and isinstance(nodes, (vp.Regression, vp.SparseRegression)):
        # A least-squares mean errs by up to the expansion's own L2 tail (ECM
        # and Gauss integrate the mean exactly to higher degree): for exp(-2 k)
        # the degree-8 Laguerre tail is 8.1e-4 of the mean (200-point
        # Gauss-Laguerre); measured over four keys: at most 2.6e-4, and 9e-4 on
        # the variance (plain regression: 6e-3 and 1.2).
        tol = 1e-3
    if law == "gamma" and isinstance(nodes, vp.SparseGrid):
        # Leja interpolation at 9 points integrates exactly to degree 8 only
        # (Gauss to 17), so its mean errs by up to the same L2 tail.
        tol = 1e-3
    np.testing.assert_allclose(pc.mean[:, 0], m1, rtol=tol)
    np.testing.assert_allclose(pc.var[:, 0], m2 - m1**2, rtol=var_tol, atol=1e-12)


@pytest.mark.parametrize("nodes", ["ecm", vp.SparseGrid("leja")])
def test_decay_two_inputs_moments_and_sobol(nodes):
    """Uncertain initial condition and rate; Sobol indices in closed form."""
    problem = vp.Problem(
        Decay(), {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(0.5, 1.5)}, TS, TIGHT
    )
    pc = vp.gpc(problem, order=7, nodes=nodes)
    t = np.asarray(TS)
    m1, m2 = _decay_moments(("uniform", 0.5, 1.5), t)
    e_y0, e_y0sq = 1.5, 7.0 / 3.0
    mean = e_y0 * m1
    var = e_y0sq * m2 - mean**2
    v_y0 = (e_y0sq - e_y0**2) * m1**2  # Var(E[y | y0])
    v_k = e_y0**2 * (m2 - m1**2)  # Var(E[y | k])
    # ECM interpolates rather than projects: degree-8 terms alias into the mean,
    # ~ (k t)^8 / (2^8 8!) ~ 1e-7 relative at t = 2.
    np.testing.assert_allclose(pc.mean[:, 0], mean, rtol=2e-6)
    np.testing.assert_allclose(pc.var[:, 0], var, rtol=2e-5)
    s = pc.sobol()
    # 2-D ECM at order 7: interpolation error ~1e-6 of the variance.
    np.testing.assert_allclose(s.first["y0"][:, 0], v_y0 / var, atol=1e-5)
    np.testing.assert_allclose(s.first["k"][:, 0], v_k / var, atol=1e-5)
    np.testing.assert_allclose(s.total["y0"][:, 0], 1 - v_k / var, atol=1e-5)
    np.testing.assert_allclose(s.total["k"][:, 0], 1 - v_y0 / var, atol=1e-5)
    assert abs(float(s.first["k"][0, 0])) < 1e-12  # at t = 0, y = y0 alone
    # In two dimensions the interaction is what the first orders leave.
    np.testing.assert_allclose(
        s.second["y0", "k"][:, 0], 1 - (v_y0 + v_k) / var, atol=1e-5
    )
    # Surrogate against direct solutions at points off the collocation nodes.
    xi = jnp.asarray([[0.3, -0.7], [-0.95, 0.9], [0.0, 0.5]])
    x = np.asarray(problem.from_standard(xi))
    exact = x[:, :1] * np.exp(-x[:, 1:2] * t[None, :])
    # Interpolation error grows toward the corners of the square (~1e-5 at
    # (-0.95, 0.9), t = 2), well below the 1e-4 asserted.
    np.testing.assert_allclose(pc(xi)[:, :, 0], exact, rtol=1e-4)


def test_second_order_sobol_ofishigami():
    """Ishigami (1990): V = 7^2/8 + 0.1 pi^4/5 + 0.01 pi^8/18 + 1/2, the only
    interaction V13 = 0.01 pi^8 (1/18 - 1/50), S13 = 0.2437. The expansion of
    sin on [-pi, pi] converges spectrally: at order 10 the indices are within
    ~1e-5 (tensor Gauss, 11^3 nodes)."""
    law = vp.Uniform(-np.pi, np.pi)
    model = Constant(ishigami)
    problem = vp.Problem(model, {"a": law, "b": law, "c": law}, jnp.linspace(0, 1, 2))
    s = vp.gpc(problem, 10, "gauss").sobol()
    v = 49 / 8 + 0.1 * np.pi**4 / 5 + 0.01 * np.pi**8 / 18 + 0.5
    s13 = 0.01 * np.pi**8 * (1 / 18 - 1 / 50) / v
    assert s13 == pytest.approx(0.2437, abs=1e-4)
    assert float(s.second["a", "c"][0, 0]) == pytest.approx(s13, abs=1e-4)
    assert abs(float(s.second["a", "b"][0, 0])) < 1e-10
    assert abs(float(s.second["b", "c"][0, 0])) < 1e-10
    assert float(s.first["a"][0, 0]) == pytest.approx(
        0.5 * (1 + 0.1 * np.pi**4 / 5) ** 2 / v, abs=1e-4
    )
    assert float(s.first["b"][0, 0]) == pytest.approx(49 / 8 / v, abs=1e-4)


def test_skewness_and_kurtosis_of_exp_of_a_normal():
    """y = exp(x), x ~ N(0, 0.5): skewness (e^s2 + 2) sqrt(e^s2 - 1), kurtosis
    e^4s2 + 2 e^3s2 + 3 e^2s2 - 3; the Hermite coefficients s^k / sqrt(k!) fall
    below 1e-13 of the variance by order 14."""
    model = Constant(lambda a, b, c: jnp.exp(a))
    problem = vp.Problem(model, {"a": vp.Normal(0.0, 0.5)}, jnp.linspace(0, 1, 2))
    pc = vp.gpc(problem, 14, "gauss")
    e = np.exp(0.25)
    skew = (e + 2) * np.sqrt(e - 1)
    kurt = e**4 + 2 * e**3 + 3 * e**2 - 3
    assert float(pc.skewness()[0, 0]) == pytest.approx(skew, rel=1e-10)
    assert float(pc.kurtosis()[0, 0]) == pytest.approx(kurt, rel=1e-10)


def test_skewness_and_kurtosis_in_two_dimensions():
    """A cubic in a uniform and a Gamma input is its own order-3 expansion:
    its moments against numpy's Gauss-Legendre / Gauss-Laguerre quadrature of
    the function itself."""
    model = Constant(lambda a, b, c: 1 + 2 * a + 3 * a * b + b**3 / 4)
    laws = {"a": vp.Uniform(-1.0, 2.0), "b": vp.Gamma(2.0, 0.5)}
    problem = vp.Problem(model, laws, jnp.linspace(0, 1, 2))
    pc = vp.gpc(problem, 3, "gauss")
    xa, wa = np.polynomial.legendre.leggauss(12)
    xa, wa = 0.5 + 1.5 * xa, wa / 2
    # Gamma(2, 0.5): density t e^-t / Gamma(2) in t = b / 0.5.
    xb, wb = sps.roots_genlaguerre(12, 1.0)
    xb, wb = 0.5 * xb, wb / sps.gamma(2.0)
    a, b = np.meshgrid(xa, xb, indexing="ij")
    w = np.outer(wa, wb)
    y = 1 + 2 * a + 3 * a * b + b**3 / 4
    mean = np.sum(w * y)
    m2, m3, m4 = (np.sum(w * (y - mean) ** k) for k in (2, 3, 4))
    assert float(pc.skewness()[0, 0]) == pytest.approx(m3 / m2**1.5, rel=1e-10)
    assert float(pc.kurtosis()[0, 0]) == pytest.approx(m4 / m2**2, rel=1e-10)
    # A deterministic output (here the constant at t = 0 of a fixed state)
    # reports 0, not NaN.
    flat = vp.Problem(
        Constant(lambda a, b, c: 1.0 + 0 * a), laws, jnp.linspace(0, 1, 2)
    )
    assert float(vp.gpc(flat, 2, "gauss").skewness()[0, 0]) == 0.0


def test_exact_moments_refuse_a_grid_too_large():
    law = vp.Uniform(-1.0, 1.0)
    problem = vp.Problem(Decay(), {"k": law, "y0": law}, TS)
    pc = vp.gpc(problem, 2)
    big = eqx.tree_at(
        lambda r: r.basis, pc, vp.PolynomialBasis([law.polynomials()] * 8, 4)
    )
    with pytest.raises(ValueError, match=r"need 9\^8 quadrature points"):
        big.kurtosis()


def test_ecm_interpolates_its_nodes():
    problem = vp.Problem(
        Decay(), {"y0": vp.Uniform(1.0, 2.0), "k": vp.Normal(1.0, 0.1)}, TS, TIGHT
    )
    pc = vp.gpc(problem, order=3)
    np.testing.assert_allclose(pc(pc.nodes), pc.evaluations, rtol=1e-9, atol=1e-12)
    assert pc.coefficients.shape == (10, len(TS), 1)
    assert pc.mean.shape == pc.std.shape == (len(TS), 1)


@pytest.mark.parametrize("order", [1, 3])
def test_padded_design_changes_nothing(order):
    # gPC solves its nodes padded to 16 members with copies of the last one;
    # an unpadded solve of the same nodes (a batch of their own) gives the same
    # trajectories and coefficients: the copies neither move the shared steps
    # nor enter the projection.
    problem = vp.Problem(
        Decay(), {"k": vp.Uniform(0.5, 1.5), "y0": vp.Normal(1.0, 0.1)}, TS
    )
    pc = vp.gpc(problem, order)
    _, design = vp.gpc_design(problem, order)
    ys = vp.solve_ensemble(problem, problem.from_standard(jnp.asarray(design.nodes)))
    assert pc.evaluations.shape == ys.shape == (design.nodes.shape[0], 21, 1)
    np.testing.assert_allclose(pc.evaluations, ys, rtol=1e-13, atol=1e-15)
    coefficients = np.tensordot(design.projection, np.asarray(ys), axes=1)
    np.testing.assert_allclose(pc.coefficients, coefficients, rtol=1e-12, atol=1e-15)


def test_surrogate_sampling_matches_moments():
    problem = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, TS, TIGHT)
    pc = vp.gpc(problem, order=6)
    draws = pc.sample(jax.random.key(3), 100_000)
    m1, m2 = _decay_moments(("uniform", 0.5, 1.5), np.asarray(TS))
    sem = np.sqrt(m2 - m1**2) / np.sqrt(100_000)
    assert np.all(np.abs(np.mean(draws[:, :, 0], axis=0) - m1) <= 5 * sem + 1e-12)


def test_surrogate_at_many_points_is_the_polynomial():
    """A cubic (helpers.Polynomial) of a normal and a Gamma input is exact at
    order 3 on the Gauss nodes, so the surrogate is the polynomial itself: at
    more points than one compiled chunk holds (the last chunk padded), at any
    batch shape, and at the points `sample` draws (`sample_unit` and the
    germs' quantiles, from the same key)."""
    laws = {"a": vp.Normal(0.5, 2.0), "b": vp.Gamma(3.0, 0.5)}
    problem = vp.Problem(Polynomial(), laws, jnp.linspace(0.0, 1.0, 3))
    pc = vp.gpc(problem, 3, "gauss")

    def cubic(xi):
        a, b = np.moveaxis(np.asarray(problem.from_standard(xi)), -1, 0)
        return 1.0 + 2.0 * a + 3.0 * a * b + b**3

    n = 2 * 8192 + 5
    key = jax.random.key(4)
    xi = problem.standard_icdf(vp.sample_unit(key, n, 2))
    exact = cubic(xi)
    values = np.asarray(pc(xi))
    assert values.shape == (n, 3, 1)
    scale = np.max(np.abs(exact))
    np.testing.assert_allclose(values[:, 1, 0], exact, rtol=0, atol=1e-11 * scale)
    np.testing.assert_array_equal(values[:, 0], values[:, 2])  # a constant state
    grid = np.asarray(xi[:6]).reshape(2, 3, 2)
    assert pc(grid).shape == (2, 3, 3, 1) and pc(grid[0, 0]).shape == (3, 1)
    np.testing.assert_allclose(pc(grid)[..., 1, 0], exact[:6].reshape(2, 3), rtol=1e-12)
    np.testing.assert_allclose(pc(grid[0, 0])[1, 0], exact[0], rtol=1e-12)
    draws = np.asarray(pc.sample(key, n))
    np.testing.assert_allclose(draws[:, 1, 0], exact, rtol=0, atol=1e-11 * scale)


# --- the quarter car against a tensor Gauss-Legendre reference over scipy --------

QC_TS = np.linspace(0.0, 10.0, 501)
ROADS = {
    "step": (step_road(0.2), vp.models.StepRoad(height=0.2)),
    "sine": (sine_road(0.1, 1.0), vp.models.SineRoad(amplitude=0.1, period=1.0)),
}


@pytest.fixture(scope="module", params=list(ROADS))
def quarter_car(request):
    road, jroad = ROADS[request.param]
    # 8 x 8 Gauss-Legendre nodes integrate the std to ~3e-7 of its peak
    # (against 10 x 10, measured in development; 6 x 6 was 3e-4 off at t = 10 s);
    # DOP853 at rtol 1e-10 adds ~1e-9.
    nodes, weights = tensor_gauss_legendre([360.0, 1800.0], [440.0, 2200.0], 8)
    ys = np.stack(
        [
            scipy_solve(quarter_car_rhs(ks, ku, road), QC_TS, [0.0] * 4, 1e-10, 1e-12)
            for ks, ku in nodes
        ]
    )
    mean = np.einsum("k,kts->ts", weights, ys)
    std = np.sqrt(np.einsum("k,kts->ts", weights, (ys - mean) ** 2))
    problem = vp.Problem(
        vp.models.QuarterCar(road=jroad),
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
        jnp.asarray(QC_TS),
    )
    return request.param, problem, mean, std


@pytest.mark.slow
@pytest.mark.parametrize(
    "order, nodes, t_max, tol",
    [
        # ECM with 10 nodes: ~1% of the peak std over the first 3 s (the paper's
        # gPC P=3 drifts later; that loss is the method's, MEgPC addresses it).
        (3, "ecm", 3.0, 2e-2),
        # Tensor Gauss converges spectrally: measured 1.4e-4 at order 5 (and
        # 1e-6 at order 7, below what the 8 x 8 reference resolves).
        (5, "gauss", 10.0, 5e-4),
    ],
)
def test_quarter_car_std_against_reference(quarter_car, order, nodes, t_max, tol):
    _, problem, mean, std = quarter_car
    pc = vp.gpc(problem, order=order, nodes=nodes)
    keep = QC_TS <= t_max
    scale = std[:, 0].max()
    err = np.abs(np.asarray(pc.std[:, 0]) - std[:, 0])[keep] / scale
    assert err.max() < tol
    err_mean = np.abs(np.asarray(pc.mean[:, 0]) - mean[:, 0])[keep]
    assert err_mean.max() < tol * scale


def test_leave_one_out_error_against_refits():
    """`GPCResult.loo` from the hat matrix against refitting without each point
    (numpy least squares), and the small-sample correction's factor; 0 where
    the order holds the model exactly; refused for ECM."""
    from helpers import Polynomial

    uncertain = {"a": vp.Uniform(-1.0, 1.0), "b": vp.Uniform(0.0, 2.0)}
    problem = vp.Problem(Polynomial(), uncertain, jnp.asarray([0.0, 1.0]))
    rule = vp.Regression(oversampling=3.0)
    pc = vp.gpc(problem, 2, rule, key=jax.random.key(2))
    psi = np.asarray(pc.basis(pc.nodes))
    y = np.asarray(pc.evaluations)[:, 0, 0]
    n, p = psi.shape
    left_out = []
    for i in range(n):
        keep = np.arange(n) != i
        c, *_ = np.linalg.lstsq(psi[keep], y[keep], rcond=None)
        left_out.append(y[i] - psi[i] @ c)
    plain = np.mean(np.square(left_out)) / np.var(y)
    np.testing.assert_allclose(pc.loo(corrected=False)[:, 0], plain, rtol=1e-9)
    factor = n / (n - p) * (1 + np.trace(np.linalg.inv(psi.T @ psi / n)) / n)
    np.testing.assert_allclose(pc.loo(corrected=True)[:, 0], plain * factor, rtol=1e-9)
    np.testing.assert_array_equal(pc.loo(), pc.loo(corrected=False))
    assert plain > 1e-3  # order 2 misses the cubic
    exact = vp.gpc(problem, 3, rule, key=jax.random.key(2))
    assert float(jnp.max(exact.loo())) < 1e-20
    with pytest.raises(ValueError, match="needs a least-squares fit"):
        vp.gpc(problem, 2).loo()
    # As many points as terms: the fit interpolates, every leverage is 1.
    square = vp.gpc(problem, 2, vp.Regression(1.0), key=jax.random.key(2))
    with pytest.raises(ValueError, match="6 points for 6 terms"):
        square.loo()
    with pytest.raises(ValueError, match="more points than terms"):
        vp.gpc(problem, vp.AdaptiveDegree(3), vp.Regression(1.0), key=jax.random.key(2))


def _weighted_refits_loo(psi, y, w):
    """The leave-one-out error by refitting without each point (numpy weighted
    least squares, rows weighted by `w`), the means over the points weighted as
    the fit is."""
    n, root = psi.shape[0], np.sqrt(w)
    left_out = []
    for i in range(n):
        keep = np.arange(n) != i
        c, *_ = np.linalg.lstsq(psi[keep] * root[keep, None], y[keep] * root[keep])
        left_out.append(y[i] - psi[i] @ c)
    mean = np.sum(w * y) / np.sum(w)
    var = np.sum(w * (y - mean) ** 2) / np.sum(w)
    return np.sum(w * np.square(left_out)) / np.sum(w) / var


def test_weighted_leave_one_out_against_refits():
    """The Christoffel-weighted fit's leave-one-out error against weighted refits
    without each point (numpy least squares), the means over the points
    weighted as the fit is."""
    from helpers import Polynomial

    uncertain = {"a": vp.Normal(0.0, 1.0), "b": vp.Gamma(3.0, 0.5)}
    problem = vp.Problem(Polynomial(), uncertain, jnp.asarray([0.0, 1.0]))
    rule = vp.Regression(oversampling=3.0, weighting="christoffel")
    pc = vp.gpc(problem, 2, rule, key=jax.random.key(2))
    psi = np.asarray(pc.basis(pc.nodes))
    y = np.asarray(pc.evaluations)[:, 0, 0]
    w = psi.shape[1] / np.sum(psi**2, axis=1)
    plain = _weighted_refits_loo(psi, y, w)
    np.testing.assert_allclose(pc.loo(corrected=False)[:, 0], plain, rtol=1e-9)
    assert plain > 1e-3  # order 2 misses the cubic


@pytest.mark.parametrize(
    "fit",
    [
        (vp.AdaptiveDegree(4, target=1e-2), vp.Regression(weighting="christoffel")),
        (4, vp.SparseRegression(40, weighting="christoffel")),
    ],
    ids=["adaptive-degree", "sparse"],
)
def test_weighted_fit_of_a_sub_basis_keeps_its_points_weights(fit):
    """A weighted fit on fewer terms than its points were drawn for (a lower
    order chosen, or a selected support) keeps the weights of the basis the
    points follow, the order-4 basis': its coefficients are numpy's weighted
    least squares with them, and `loo()` is that fit's leave-one-out error
    against weighted refits."""
    order, rule = fit
    laws = {"y0": vp.Normal(1.0, 0.1), "k": vp.Gamma(4.0, 0.25)}
    problem = vp.Problem(Decay(), laws, TS, TIGHT)
    pc = vp.gpc(problem, order, rule, key=jax.random.key(0))
    full = vp.PolynomialBasis(problem.polynomials(), 4)
    w = 15 / np.sum(np.asarray(full(pc.nodes)) ** 2, axis=1)
    psi = np.asarray(pc.basis(pc.nodes))
    assert psi.shape[1] < 15  # a sub-basis: its own Christoffel weights differ
    np.testing.assert_allclose(pc.weights, w, rtol=1e-12)
    y = np.asarray(pc.evaluations)[:, -1, 0]
    root = np.sqrt(w)
    c, *_ = np.linalg.lstsq(psi * root[:, None], y * root, rcond=None)
    np.testing.assert_allclose(pc.coefficients[:, -1, 0], c, rtol=1e-9)
    plain = _weighted_refits_loo(psi, y, w)
    np.testing.assert_allclose(pc.loo()[-1, 0], plain, rtol=1e-9)


def test_induced_points_follow_the_induced_measure():
    """Each block of `induced_points` follows `phi_k^2` times the law: for a
    standard normal and the Hermite polynomial of degree 3, the points' moments
    against the density's by quadrature (scipy), and the fit's weights are
    Christoffel's."""
    import scipy.integrate
    import scipy.stats

    from vehpc._collocation import christoffel_weights, induced_points

    basis = vp.PolynomialBasis([vp.Hermite()], 3)
    u = np.asarray(jax.random.uniform(jax.random.key(0), (40_000, 1)))
    x = induced_points(basis, lambda q: scipy.stats.norm.ppf(q), u)[:, 0]
    block = x[3 * 10_000 :]  # the last of four blocks: degree 3

    def hermite3(t):  # orthonormal He_3
        return (t**3 - 3 * t) / np.sqrt(6.0)

    for power in (2, 4):
        exact, _ = scipy.integrate.quad(
            lambda t, k=power: t**k * hermite3(t) ** 2 * scipy.stats.norm.pdf(t),
            -12,
            12,
        )
        sample = np.mean(block**power)
        se = np.std(block**power) / np.sqrt(block.size)
        assert abs(sample - exact) < 4 * se, (power, sample, exact, se)
    matrix = np.asarray(basis(x[:, None]))
    np.testing.assert_allclose(
        christoffel_weights(matrix), 4 / np.sum(matrix**2, axis=1), rtol=1e-14
    )


def _decay_uniform_k():
    """y = exp(-k t), k ~ U(0.5, 1.5): decreasing in k, so the q-quantile of
    y(t) is exp(-(1.5 - q) t)."""
    law = vp.Uniform(0.5, 1.5)
    return vp.Problem(Decay(), {"k": law}, TS, TIGHT)


def test_quantiles_of_gpc_and_megpc():
    """Against the closed form: the empirical quantile of 10^5 scrambled Sobol
    points (in one dimension their spacing is 1e-5, the quantile's error about
    that times the slope, ~1e-5 relative) of expansions whose own error is
    below 1e-7 (gPC order 8) and 1e-6 (MEgPC order 3 on 4 elements)."""
    problem = _decay_uniform_k()
    q = np.array([0.05, 0.5, 0.95])
    t = np.asarray(TS)
    exact = np.exp(-(1.5 - q)[:, None] * t[None])
    key = jax.random.key(0)
    bands = vp.gpc(problem, 8).quantile(q, key=key, n=10**5)
    assert bands.shape == (3, len(t), 1)
    np.testing.assert_allclose(bands[..., 0], exact, rtol=5e-5)
    bands = vp.megpc(problem, 3, elements=4).quantile(q, key=key, n=10**5)
    np.testing.assert_allclose(bands[..., 0], exact, rtol=5e-5)
    with pytest.raises(ValueError, match=r"levels in \[0, 1\]"):
        vp.gpc(problem, 2).quantile(1.5, key=key)


def test_dgsm_and_the_poincare_bound():
    """y = y0 exp(-k t), y0 ~ U(1, 2), k ~ U(0.5, 1.5): dy/dy0 = exp(-k t) and
    dy/dk = -t y0 exp(-k t), so nu_y0 = E[exp(-2 k t)] and nu_k = t^2 E[y0^2]
    E[exp(-2 k t)] in closed form; each bounds its total index through the
    uniform's Poincare constant (b - a)^2 / pi^2."""
    problem = vp.Problem(
        Decay(), {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(0.5, 1.5)}, TS, TIGHT
    )
    pc = vp.gpc(problem, order=8, nodes="gauss")
    t = np.asarray(TS)
    _, m2 = _decay_moments(("uniform", 0.5, 1.5), t)
    nu = pc.dgsm()
    np.testing.assert_allclose(nu["y0"][:, 0], m2, rtol=1e-6)
    np.testing.assert_allclose(
        nu["k"][:, 0], t**2 * (7.0 / 3.0) * m2, rtol=1e-6, atol=1e-12
    )
    total = pc.sobol().total
    var = np.asarray(pc.var[:, 0])
    for name in ("y0", "k"):
        bound = np.asarray(nu[name][:, 0]) / np.pi**2 / np.where(var > 0, var, 1)
        assert np.all(np.asarray(total[name][1:, 0]) <= bound[1:] * (1 + 1e-9))


def test_sobol_indices_over_a_window():
    """Aggregated over [1, 2]: each share's variance integrated by the
    trapezoidal rule over the integrated variance (numpy on the expansion's
    own per-time partial variances)."""
    problem = vp.Problem(
        Decay(), {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(0.5, 1.5)}, TS, TIGHT
    )
    pc = vp.gpc(problem, order=5)
    s, agg = pc.sobol(), pc.sobol(window=(1.0, 2.0))
    var = np.asarray(pc.var[:, 0])
    inside = np.asarray(TS) >= 1.0 - 1e-12
    t = np.asarray(TS)[inside]
    for name in ("y0", "k"):
        part = np.asarray(s.first[name][:, 0]) * var
        expected = np.trapezoid(part[inside], t) / np.trapezoid(var[inside], t)
        assert agg.first[name].shape == (1, 1)
        assert float(agg.first[name][0, 0]) == pytest.approx(expected, rel=1e-10)
    with pytest.raises(ValueError, match="at least two output times"):
        pc.sobol(window=(1.01, 1.02))


def test_truncated_bases():
    """An additive function is its own max_interaction = 1 expansion: tensor
    Gauss projects each term on its own, so the truncated fit has the full
    one's coefficients on the terms it keeps and the same moments (the dropped
    interaction terms are zero to rounding). On Ishigami a hyperbolic set (q =
    0.75: 144 terms where the total degree has 286) keeps S2 and S13 within
    1e-3 (measured 1.0e-4 and 1.5e-4: the interaction c^4 sin a needs terms
    like a^9 c^4, whose q-norm, 16, the set drops)."""
    law = vp.Uniform(-1.0, 1.0)
    additive = Constant(lambda a, b, c: jnp.sin(2 * a) + b**2 + jnp.exp(c))
    problem = vp.Problem(
        additive, {"a": law, "b": law, "c": law}, jnp.linspace(0, 1, 2)
    )
    full = vp.gpc(problem, 8, "gauss")
    sparse = vp.gpc(problem, vp.Hyperbolic(8, max_interaction=1), "gauss")
    assert sparse.coefficients.shape[0] == 1 + 3 * 8
    kept = [
        full.basis.multiindex.tolist().index(row)
        for row in sparse.basis.multiindex.tolist()
    ]
    np.testing.assert_allclose(
        sparse.coefficients, full.coefficients[np.asarray(kept)], atol=1e-14
    )
    np.testing.assert_allclose(sparse.var, full.var, rtol=1e-12)

    law = vp.Uniform(-np.pi, np.pi)
    problem = vp.Problem(
        Constant(ishigami), {"a": law, "b": law, "c": law}, jnp.linspace(0, 1, 2)
    )
    truncation = vp.Hyperbolic(10, 0.75)
    pc = vp.gpc(problem, truncation, "gauss")
    assert pc.coefficients.shape[0] == truncation.n_terms(3) == 144
    v = 49 / 8 + 0.1 * np.pi**4 / 5 + 0.01 * np.pi**8 / 18 + 0.5
    s13 = 0.01 * np.pi**8 * (1 / 18 - 1 / 50) / v
    assert float(pc.sobol().second["a", "c"][0, 0]) == pytest.approx(s13, abs=1e-3)
    assert float(pc.sobol().first["b"][0, 0]) == pytest.approx(49 / 8 / v, abs=1e-3)
    with pytest.raises(TypeError, match="integer total degree or a truncation"):
        vp.gpc(problem, 2.5)


def test_adaptive_degree_by_loo():
    """A cubic (helpers.Polynomial) is exact from order 3: its LOO error drops
    to rounding there and order 3 is chosen. For exp(-k t) the LOO error falls
    with the order and the chosen fit's variance is as accurate as its LOO
    error says (within a factor 10 of sqrt(LOO), the relative error of the
    output's RMS deviation)."""
    laws = {"a": vp.Uniform(-1.0, 1.0), "b": vp.Uniform(0.0, 2.0)}
    problem = vp.Problem(Polynomial(), laws, jnp.linspace(0, 1, 2))
    key = jax.random.key(0)
    pc = vp.gpc(problem, vp.AdaptiveDegree(6), "regression", key=key)
    errors = dict(pc.loo_by_order)
    assert pc.basis.order == 3 and sorted(errors) == [1, 2, 3, 4, 5, 6]
    assert errors[2] > 1e-4 and errors[3] < 1e-20
    # E[1 + 2a + 3ab + b^3] = 1 + 0 + 0 + E[b^3] = 1 + 2.
    assert float(pc.mean[0, 0]) == pytest.approx(3.0, rel=1e-12)

    law = vp.Uniform(0.5, 1.5)
    decay = vp.Problem(Decay(), {"k": law}, TS, TIGHT)
    pc = vp.gpc(decay, vp.AdaptiveDegree(8, target=0.0), "regression", key=key)
    errors = dict(pc.loo_by_order)
    assert [errors[p] > errors[p + 1] for p in range(1, 8)] == [True] * 7
    assert pc.basis.order == 8
    _, m2 = _decay_moments(("uniform", 0.5, 1.5), np.asarray(TS))
    m1, _ = _decay_moments(("uniform", 0.5, 1.5), np.asarray(TS))
    exact = m2 - m1**2
    rel = np.abs(np.asarray(pc.var[1:, 0]) - exact[1:]).max() / exact.max()
    assert rel < 10 * np.sqrt(errors[8])
    with pytest.raises(ValueError, match="needs nodes=vehpc.Regression"):
        vp.gpc(decay, vp.AdaptiveDegree(3))
    with pytest.raises(ValueError, match="`min_order`"):
        vp.AdaptiveDegree(2, min_order=3)


def test_adaptive_degree_of_a_weighted_fit():
    """Order selection on a Christoffel-weighted fit of a Gamma input: each
    candidate is refitted with the points' weights, the cubic is exact from
    order 3 (chosen, its LOO error at rounding) and its mean is E[1 + 2a + 3ab +
    b^3] in closed form."""
    laws = {"a": vp.Normal(0.0, 1.0), "b": vp.Gamma(3.0, 0.5)}
    problem = vp.Problem(Polynomial(), laws, jnp.linspace(0, 1, 2))
    rule = vp.Regression(weighting="christoffel")
    pc = vp.gpc(problem, vp.AdaptiveDegree(5), rule, key=jax.random.key(0))
    errors = dict(pc.loo_by_order)
    assert pc.basis.order == 3 and errors[2] > 1e-4 and errors[3] < 1e-20
    # E[b^3] of Gamma(k, theta): k (k + 1) (k + 2) theta^3 = 60 / 8.
    assert float(pc.mean[0, 0]) == pytest.approx(1.0 + 7.5, rel=1e-10)


class _Six(vp.AbstractModel):
    """A constant state: a polynomial of five orthonormal Legendre terms in six
    inputs on [-1, 1], written out by hand."""

    x0: float | jax.Array = 0.0
    x1: float | jax.Array = 0.0
    x2: float | jax.Array = 0.0
    x3: float | jax.Array = 0.0
    x4: float | jax.Array = 0.0
    x5: float | jax.Array = 0.0

    def vector_field(self, t, y):
        return jnp.zeros_like(y)

    def initial_state(self):
        x = [jnp.asarray(getattr(self, f"x{i}"), float) for i in range(6)]
        p1 = np.sqrt(3.0) * x[0]
        p1b, p1c = np.sqrt(3.0) * x[1], np.sqrt(3.0) * x[4]
        p2 = np.sqrt(5.0) * (3 * x[3] ** 2 - 1) / 2
        p3 = np.sqrt(7.0) * (5 * x[5] ** 3 - 3 * x[5]) / 2
        return jnp.stack([2 + 3 * p1 + 0.5 * p2 + 1.5 * p1b * p1c - p3])


@pytest.mark.parametrize("method, n", [("omp", 40), ("lars", 60)])
def test_sparse_regression_recovers_a_sparse_support(method, n):
    """Five terms of the 84 of order 3 in six inputs: OMP from 40 solves and
    LARS from 60 find exactly them and their coefficients (the
    cross-validation error falls to rounding once the support is complete).
    With 40, LARS's path takes in a term outside the support, (1, 0, 0, 1, 0,
    1), third, and its least-squares refits keep it: a least-angle step moves
    every active coefficient only part of the way, so on so few rows that
    column's correlation with the residual catches up with the true terms'."""
    law = vp.Uniform(-1.0, 1.0)
    problem = vp.Problem(
        _Six(), {f"x{i}": law for i in range(6)}, jnp.linspace(0, 1, 2)
    )
    rule = vp.SparseRegression(n, method=method)
    pc = vp.gpc(problem, 3, rule, key=jax.random.key(0))
    support = {
        tuple(r): float(c)
        for r, c in zip(
            pc.basis.multiindex.tolist(), pc.coefficients[:, 0, 0], strict=True
        )
    }
    expected = {
        (0, 0, 0, 0, 0, 0): 2.0,
        (1, 0, 0, 0, 0, 0): 3.0,
        (0, 0, 0, 2, 0, 0): 0.5,
        (0, 1, 0, 0, 1, 0): 1.5,
        (0, 0, 0, 0, 0, 3): -1.0,
    }
    assert set(support) == set(expected)
    for row, value in expected.items():
        assert support[row] == pytest.approx(value, abs=1e-12)
    errors = dict(pc.cv_by_terms)
    assert errors[4] > 1e-3 and errors[5] < 1e-25
    assert float(pc.loo()[0, 0]) < 1e-25


def _two_scales(a, b, c):
    """Two states of Legendre terms in three inputs on [-1, 1], the second 1e-8
    the size of the first."""
    p2 = np.sqrt(5.0) * (3 * b**2 - 1) / 2
    first = 2 + 3 * np.sqrt(3.0) * a + 0.5 * p2
    return jnp.stack([first, 1e-8 * (1 + 3.0 * b * c)])


@pytest.mark.parametrize("method", ["omp", "lars"])
def test_sparse_selection_counts_every_state(method):
    """The states are scaled to their spreads before the selection: the terms of
    a state 1e-8 the size of the other are selected with it (unscaled, they
    hold 1e-16 of the sum of squares, below the share the compression
    drops), and both states are fitted exactly."""
    law = vp.Uniform(-1.0, 1.0)
    problem = vp.Problem(
        Constant(_two_scales), {n: law for n in "abc"}, jnp.linspace(0, 1, 2)
    )
    rule = vp.SparseRegression(40, method=method)
    pc = vp.gpc(problem, 3, rule, key=jax.random.key(0))
    support = {tuple(r) for r in pc.basis.multiindex.tolist()}
    assert support == {(0, 0, 0), (1, 0, 0), (0, 2, 0), (0, 1, 1)}
    # std(3 x1 x2) = 3 E[x^2] = 1, of uniform laws on [-1, 1].
    np.testing.assert_allclose(pc.std[0, 1], 1e-8, rtol=1e-9)
    np.testing.assert_allclose(pc.std[0, 0], np.sqrt(9 * 1.0 + 0.25), rtol=1e-12)


def test_lars_path_is_least_angle():
    """`lars_path` against its definition and scikit-learn's. For one output
    and more rows than columns, the order the columns enter is
    `sklearn.linear_model.lars_path(method="lar")`'s on the centred, unit
    columns. For four outputs, at every knot the active columns' correlation
    vectors with the residual are equally long (Euclidean norm over the
    outputs) and no inactive one's is longer (1e-10 relative), also with more
    columns than rows; and the path does not depend on a rotation of the
    outputs."""
    from sklearn.linear_model import lars_path as sklearn_lars

    from vehpc._sparse import lars_path

    rng = np.random.default_rng(0)
    for n, p in [(200, 40), (40, 80)]:
        psi = np.concatenate([np.ones((n, 1)), rng.normal(size=(n, p - 1))], axis=1)
        ys = psi[:, [3, 7, 11]] @ rng.normal(size=(3, 4))
        ys += 0.05 * rng.normal(size=(n, 4))
        ys -= ys.mean(axis=0)
        if n > p:
            x = psi[:, 1:] - psi[:, 1:].mean(axis=0)
            x /= np.linalg.norm(x, axis=0)
            _, theirs, _ = sklearn_lars(x, ys[:, 0], method="lar")
            ours = lars_path(psi, ys[:, :1], p)
            assert ours == [0] + [int(j) + 1 for j in theirs]
        knots = []
        order = lars_path(psi, ys, min(n - 2, p), knots)
        assert len(order) == min(n - 2, p) and order[0] == 0
        for active, correlations in knots:
            lengths = np.linalg.norm(correlations, axis=1)
            inside = np.asarray(active[1:]) - 1
            top = lengths[inside].max()
            assert lengths[inside].min() > top * (1 - 1e-10)
            outside = np.setdiff1d(np.arange(p - 1), inside)
            assert np.all(lengths[outside] < top * (1 + 1e-10))
        rotation = np.linalg.qr(rng.normal(size=(4, 4)))[0]
        assert lars_path(psi, ys @ rotation, min(n - 2, p)) == order


def test_sparse_regression_on_ishigami():
    """300 solves, order 12 (455 terms): first and total indices within 1e-3
    of the analytic ones (measured 1e-5 or better with 100 to 300)."""
    law = vp.Uniform(-np.pi, np.pi)
    problem = vp.Problem(
        Constant(ishigami), {"a": law, "b": law, "c": law}, jnp.linspace(0, 1, 2)
    )
    pc = vp.gpc(problem, 12, vp.SparseRegression(300), key=jax.random.key(0))
    s = pc.sobol()
    v = 49 / 8 + 0.1 * np.pi**4 / 5 + 0.01 * np.pi**8 / 18 + 0.5
    s1, s2 = 0.5 * (1 + 0.1 * np.pi**4 / 5) ** 2 / v, 49 / 8 / v
    s13 = 0.01 * np.pi**8 * (1 / 18 - 1 / 50) / v
    for kind, name, value in [
        ("first", "a", s1),
        ("first", "b", s2),
        ("first", "c", 0.0),
        ("total", "a", s1 + s13),
        ("total", "b", s2),
        ("total", "c", s13),
    ]:
        assert float(getattr(s, kind)[name][0, 0]) == pytest.approx(value, abs=1e-3)
    assert pc.basis.n_terms < 300


def test_sparse_fit_differentiates_on_its_support():
    """With the support held (`support=`), the fit is a least-squares solve
    that jax.grad goes through: d std(y(2)) / d (k's lower bound) against
    central differences of the same fit."""

    def problem_at(low):
        laws = {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(low, 1.5)}
        return vp.Problem(Decay(), laws, TS, TIGHT)

    key = jax.random.key(0)
    chosen = vp.gpc(problem_at(0.5), 6, vp.SparseRegression(30), key=key)
    rule = vp.SparseRegression(30, support=vp.Terms(chosen.basis.multiindex))

    def std(low):
        return vp.gpc(problem_at(low), 6, rule, key=key).std[-1, 0]

    np.testing.assert_allclose(std(0.5), chosen.std[-1, 0], rtol=1e-12)
    h = 1e-5
    central = (std(0.5 + h) - std(0.5 - h)) / (2 * h)
    assert float(jax.grad(std)(0.5)) == pytest.approx(float(central), rel=1e-6)
    with pytest.raises(TypeError, match="selects its support on the host"):
        jax.grad(
            lambda low: vp.gpc(
                problem_at(low), 6, vp.SparseRegression(30), key=key
            ).std[-1, 0]
        )(0.5)
    with pytest.raises(ValueError, match="at most n - 2"):
        vp.SparseRegression(10, max_terms=9)
    with pytest.raises(ValueError, match="`method` must be one of"):
        vp.SparseRegression(10, method="lasso")
    with pytest.raises(ValueError, match="`weighting` must be one of"):
        vp.SparseRegression(10, weighting="christofel")
    with pytest.raises(ValueError, match="vehpc.SparseRegression needs a `key`"):
        vp.gpc(problem_at(0.5), 6, vp.SparseRegression(30))


def test_density_of_gpc_and_megpc():
    """y(t) = exp(-k t), k ~ U(0.5, 1.5): f_y(y) = 1 / (t y) on [exp(-1.5 t),
    exp(-0.5 t)]. Inside, away from the edges (where the kernel estimate
    smears the jumps), within 1% at t = 1 with 2^14 points (measured 0.26%:
    the kernel's bias, h^2 f'' / 2 with Scott's h ~ 0.02, is ~1e-3 here)."""
    problem = _decay_uniform_k()
    t_index = 10  # TS[10] = 1.0
    y = np.linspace(np.exp(-1.3), np.exp(-0.7), 7)
    exact = 1 / (1.0 * y)
    key = jax.random.key(0)
    for result in (vp.gpc(problem, 8), vp.megpc(problem, 3, elements=4)):
        density = result.density(y, time_index=t_index, key=key)
        np.testing.assert_allclose(density, exact, rtol=0.01)
    with pytest.raises(ValueError, match="`time_index` must be an int"):
        vp.gpc(problem, 2).density(y, time_index=99, key=key)


def test_validation_error_on_a_held_out_sample():
    """`validation_error` is numpy's relative mean-square error of the
    surrogate at held-out points solved directly."""
    problem = vp.Problem(
        Decay(), {"y0": vp.Uniform(1.0, 2.0), "k": vp.Normal(1.0, 0.3)}, TS, TIGHT
    )
    pc = vp.gpc(problem, 3, vp.Regression(oversampling=3.0), key=jax.random.key(0))
    xi = problem.standard_icdf(vp.sample_unit(jax.random.key(5), 400, 2))
    solutions = np.asarray(vp.solve_ensemble(problem, problem.from_standard(xi)))
    fitted = np.asarray(pc(xi))
    var = solutions.var(axis=0)
    expect = np.where(
        var > 0, ((fitted - solutions) ** 2).mean(0) / np.where(var > 0, var, 1), 0
    )
    got = np.asarray(pc.validation_error(xi, solutions))
    np.testing.assert_allclose(got, expect, rtol=1e-10, atol=1e-300)
    assert np.all(got[5:, 0] > 1e-9)  # the order-3 fit's error is visible
    with pytest.raises(ValueError, match="solutions"):
        pc.validation_error(xi, solutions[:, :3])
