import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import numpy.polynomial.hermite_e as hermite_e
import numpy.polynomial.legendre as legendre
import pytest
import scipy.special as sp
import scipy.stats as stats

from vehpc._basis import PolynomialBasis
from vehpc._collocation import rule_of
from vehpc._multiindex import Hyperbolic
from vehpc._polynomials import (
    AbstractPolynomials,
    Hermite,
    Jacobi,
    Laguerre,
    Legendre,
    Tabulated,
    stieltjes,
)

# Compilation dominates the run time, so most checks go through these jitted
# helpers: the module is a traced argument, so all parameter values of one family
# share a compilation for a given `n` / (shape, degree).
_gauss = jax.jit(lambda p, n: p.gauss(n), static_argnums=1)
_eval = jax.jit(lambda p, x, degree: p(x, degree), static_argnums=2)
_recurrence = jax.jit(lambda p, n: p.recurrence(n), static_argnums=1)

NS = [1, 2, 3, 5, 8, 12]
LAGUERRE_ALPHAS = [0.0, -0.5, 0.7, 2.0, 4.5]
JACOBI_PARAMS = [
    (0.0, 0.0),
    (0.5, 0.5),
    (-0.5, -0.5),  # alpha + beta = -1: special-cased b_1
    (0.5, -0.5),  # alpha + beta = 0: special-cased a_0
    (-0.5, 0.5),
    (1.0, 2.0),
    (3.0, 0.5),
    (-0.7, 1.3),
]
FAMILIES = [
    Hermite(),
    Legendre(),
    *[Laguerre(a) for a in LAGUERRE_ALPHAS],
    *[Jacobi(a, b) for a, b in JACOBI_PARAMS],
]
N_POINTS = 24
DEGREE = 10


def _id(family):
    params = [str(getattr(family, f)) for f in ("alpha", "beta") if hasattr(family, f)]
    return f"{family.name}({','.join(params)})"


def _jacobi_norm(n, alpha, beta):
    """Squared norm of scipy's P_n^(alpha, beta) under the Jacobi probability
    density, from the classical norm formula."""
    if n == 0:
        return 1.0
    log_h = (
        (alpha + beta + 1) * math.log(2)
        - math.log(2 * n + alpha + beta + 1)
        + sp.gammaln(n + alpha + 1)
        + sp.gammaln(n + beta + 1)
        - sp.gammaln(n + alpha + beta + 1)
        - sp.gammaln(n + 1)
    )
    log_mass = (alpha + beta + 1) * math.log(2) + sp.betaln(alpha + 1, beta + 1)
    return math.exp(log_h - log_mass)


def _laguerre_norm(n, alpha):
    """Squared norm of scipy's L_n^(alpha) under the Gamma(alpha + 1) density."""
    return math.exp(
        sp.gammaln(n + alpha + 1) - sp.gammaln(n + 1) - sp.gammaln(alpha + 1)
    )


def _reference_values(family, x, degree):
    """Orthonormal values from scipy.special, of shape x.shape + (degree + 1,)."""
    cols = []
    for n in range(degree + 1):
        if isinstance(family, Hermite):
            col = sp.eval_hermitenorm(n, x) / math.sqrt(math.factorial(n))
        elif isinstance(family, Legendre):
            col = sp.eval_legendre(n, x) * math.sqrt(2 * n + 1)
        elif isinstance(family, Laguerre):
            # scipy's L_n has leading coefficient (-1)^n / n!; ours is positive.
            a = family.alpha
            col = (
                (-1) ** n
                * sp.eval_genlaguerre(n, a, x)
                / math.sqrt(_laguerre_norm(n, a))
            )
        elif isinstance(family, Jacobi):
            a, b = family.alpha, family.beta
            col = sp.eval_jacobi(n, a, b, x) / math.sqrt(_jacobi_norm(n, a, b))
        else:
            raise AssertionError(family)
        cols.append(col)
    return np.stack(cols, axis=-1)


def _reference_quadrature(family, n):
    """A Gauss rule for the probability measure, from numpy/scipy."""
    if isinstance(family, Hermite):
        x, w = hermite_e.hermegauss(n)
        return x, w / math.sqrt(2 * math.pi)
    if isinstance(family, Legendre):
        x, w = legendre.leggauss(n)
        return x, w / 2
    if isinstance(family, Laguerre):
        x, w = sp.roots_genlaguerre(n, family.alpha)
        return x, w / sp.gamma(family.alpha + 1)
    if isinstance(family, Jacobi):
        x, w = sp.roots_jacobi(n, family.alpha, family.beta)
        return x, w / w.sum()
    raise AssertionError(family)


def _sample_points(family):
    lo, hi = family.support
    if math.isinf(lo):
        return np.linspace(-4.0, 4.0, N_POINTS)
    if math.isinf(hi):
        return np.linspace(0.05, 12.0, N_POINTS)
    return np.linspace(-0.99, 0.99, N_POINTS)


# --------------------------------------------------------------------------- Gauss


@pytest.mark.parametrize("n", NS)
def test_gauss_legendre(n):
    nodes, weights = _gauss(Legendre(), n)
    x_ref, w_ref = legendre.leggauss(n)
    np.testing.assert_allclose(nodes, x_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(weights, w_ref / 2, rtol=1e-12)


@pytest.mark.parametrize("n", NS)
def test_gauss_hermite(n):
    nodes, weights = _gauss(Hermite(), n)
    x_ref, w_ref = hermite_e.hermegauss(n)
    np.testing.assert_allclose(nodes, x_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(weights, w_ref / math.sqrt(2 * math.pi), rtol=1e-12)


@pytest.mark.parametrize("alpha,beta", JACOBI_PARAMS)
@pytest.mark.parametrize("n", NS)
def test_gauss_jacobi(n, alpha, beta):
    nodes, weights = _gauss(Jacobi(alpha, beta), n)
    x_ref, w_ref = sp.roots_jacobi(n, alpha, beta)
    np.testing.assert_allclose(nodes, x_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(weights, w_ref / w_ref.sum(), rtol=1e-12)


@pytest.mark.parametrize("alpha", LAGUERRE_ALPHAS)
@pytest.mark.parametrize("n", NS)
def test_gauss_laguerre(n, alpha):
    nodes, weights = _gauss(Laguerre(alpha), n)
    x_ref, w_ref = sp.roots_genlaguerre(n, alpha)
    np.testing.assert_allclose(nodes, x_ref, rtol=1e-12)
    # The smallest weights reach ~1e-16 at n = 12, yet LAPACK's eigenvectors of the
    # graded Jacobi matrix keep them to a few 1e-14 relative, so no loosening.
    np.testing.assert_allclose(weights, w_ref / sp.gamma(alpha + 1), rtol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 5, 8])
def test_gauss_chebyshev_closed_form(n):
    j = np.arange(n, 0, -1)
    # Jacobi(-1/2, -1/2) is Chebyshev of the first kind: equal weights 1/n.
    nodes, weights = _gauss(Jacobi(-0.5, -0.5), n)
    np.testing.assert_allclose(nodes, np.cos((2 * j - 1) * np.pi / (2 * n)), atol=1e-14)
    np.testing.assert_allclose(weights, np.full(n, 1 / n), rtol=1e-12)
    # Jacobi(1/2, 1/2) is Chebyshev of the second kind.
    nodes, weights = _gauss(Jacobi(0.5, 0.5), n)
    theta = j * np.pi / (n + 1)
    w_ref = np.sin(theta) ** 2
    np.testing.assert_allclose(nodes, np.cos(theta), atol=1e-14)
    np.testing.assert_allclose(weights, w_ref / w_ref.sum(), rtol=1e-12)


@pytest.mark.parametrize("family", FAMILIES, ids=_id)
@pytest.mark.parametrize("n", [1, 5, 12])
def test_gauss_properties(family, n):
    nodes, weights = _gauss(family, n)
    assert nodes.shape == weights.shape == (n,)
    assert nodes.dtype == weights.dtype == jnp.float64
    assert np.all(np.diff(nodes) > 0)
    assert np.all(weights > 0)
    np.testing.assert_allclose(np.sum(weights), 1.0, rtol=1e-13)
    lo, hi = family.support
    assert np.all((nodes > lo) & (nodes < hi))


def test_gauss_eager():
    nodes, weights = Legendre().gauss(3)
    np.testing.assert_allclose(
        nodes, [-math.sqrt(3 / 5), 0.0, math.sqrt(3 / 5)], rtol=1e-14, atol=1e-15
    )
    np.testing.assert_allclose(weights, [5 / 18, 8 / 18, 5 / 18], rtol=1e-14)


# ------------------------------------------------------------------ orthonormality


@pytest.mark.parametrize("family", FAMILIES, ids=_id)
def test_orthonormality(family):
    x, w = _reference_quadrature(family, N_POINTS)  # exact up to degree 47
    values = np.asarray(_eval(family, x, DEGREE))
    gram = values.T @ (w[:, None] * values)
    np.testing.assert_allclose(gram, np.eye(DEGREE + 1), atol=1e-12)


@pytest.mark.parametrize("family", FAMILIES, ids=_id)
def test_own_gauss_integrates_products_exactly(family):
    # An 8-point rule integrates p_m p_n exactly for m + n <= 15.
    x, w = _gauss(family, 8)
    values = np.asarray(_eval(family, x, 7))
    gram = values.T @ (w[:, None] * values)
    np.testing.assert_allclose(gram, np.eye(8), atol=1e-12)


# -------------------------------------------------------------------------- values


@pytest.mark.parametrize("family", FAMILIES, ids=_id)
def test_values_against_scipy(family):
    x = _sample_points(family)
    ours = np.asarray(_eval(family, x, DEGREE))
    ref = _reference_values(family, x, DEGREE)
    assert ours.shape == (N_POINTS, DEGREE + 1)
    # Error relative to the largest magnitude of each degree on the grid, since
    # values near roots have no meaningful relative accuracy.
    err = np.max(np.abs(ours - ref) / np.max(np.abs(ref), axis=0))
    assert err < 1e-12, err


@pytest.mark.parametrize("order", [0, 1, 4, Hyperbolic(4, q=0.5)], ids=str)
def test_basis_is_the_product_of_scipy_values(order):
    """Each term of a five-dimensional basis is the product over every
    dimension of scipy's orthonormal value of its degree there (degree 0: 1),
    at points of any batch shape."""
    families = [Hermite(), Legendre(), Laguerre(0.7), Jacobi(1.0, 2.0), Hermite()]
    basis = PolynomialBasis(families, order)
    rng = np.random.default_rng(5)
    xi = np.stack(
        [
            rng.normal(size=(4, 6)),
            rng.uniform(-1.0, 1.0, (4, 6)),
            rng.gamma(1.7, size=(4, 6)),
            rng.uniform(-1.0, 1.0, (4, 6)),
            rng.normal(size=(4, 6)),
        ],
        axis=-1,
    )
    p = basis.order
    values = [_reference_values(f, xi[..., i], p) for i, f in enumerate(families)]
    ref = np.ones(xi.shape[:-1] + (basis.n_terms,))
    for i, v in enumerate(values):
        ref = ref * v[..., basis.multiindex[:, i]]
    ours = np.asarray(jax.jit(lambda b, x: b(x))(basis, xi))
    assert ours.shape == ref.shape
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12)


def test_jacobi_zero_zero_is_legendre():
    a_j, b_j = _recurrence(Jacobi(0.0, 0.0), 12)
    a_l, b_l = _recurrence(Legendre(), 12)
    np.testing.assert_allclose(a_j, a_l, atol=1e-15)
    np.testing.assert_allclose(b_j, b_l, rtol=1e-15)
    x = np.linspace(-1.0, 1.0, N_POINTS)
    np.testing.assert_allclose(
        _eval(Jacobi(0.0, 0.0), x, DEGREE), _eval(Legendre(), x, DEGREE), rtol=1e-13
    )
    for got, expected in zip(
        _gauss(Jacobi(0.0, 0.0), 8), _gauss(Legendre(), 8), strict=True
    ):
        np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-15)


def test_hermite_paper_appendix_closed_forms():
    x = np.linspace(-3.0, 3.0, N_POINTS)
    paper = {
        0: np.ones_like(x),
        1: x,
        2: (x**2 - 1) / math.sqrt(2),
        3: (x**3 - 3 * x) / math.sqrt(6),
        4: (x**4 - 6 * x**2 + 3) / math.sqrt(24),
        5: (x**5 - 10 * x**3 + 15 * x) / math.sqrt(120),
    }
    ours = np.asarray(_eval(Hermite(), x, DEGREE))
    for n, expected in paper.items():
        np.testing.assert_allclose(ours[:, n], expected, rtol=1e-13, atol=1e-13)


def test_legendre_paper_appendix_scaling():
    # The paper's L_n are orthonormal w.r.t. dx on [-1, 1]; ours w.r.t. dx / 2.
    x = np.linspace(-1.0, 1.0, N_POINTS)
    paper = {
        0: np.full_like(x, 1 / math.sqrt(2)),
        1: math.sqrt(3 / 2) * x,
        2: math.sqrt(5 / 2) * (3 * x**2 - 1) / 2,
        3: math.sqrt(7 / 2) * (5 * x**3 - 3 * x) / 2,
        4: math.sqrt(9 / 2) * (35 * x**4 - 30 * x**2 + 3) / 8,
    }
    ours = np.asarray(_eval(Legendre(), x, DEGREE))
    for n, expected in paper.items():
        np.testing.assert_allclose(ours[:, n], math.sqrt(2) * expected, atol=1e-13)


_MEANS = [
    (Hermite(), stats.norm().mean()),
    (Legendre(), stats.uniform(-1, 2).mean()),
    *[(Laguerre(a), stats.gamma(a + 1).mean()) for a in LAGUERRE_ALPHAS],
    *[
        (Jacobi(a, b), 2 * stats.beta(b + 1, a + 1).mean() - 1)
        for a, b in JACOBI_PARAMS
    ],
]


@pytest.mark.parametrize("family,mean", _MEANS, ids=[_id(f) for f, _ in _MEANS])
def test_center_is_mean(family, mean):
    np.testing.assert_allclose(float(family.center), mean, rtol=1e-14, atol=1e-15)


def test_names_and_supports():
    assert Hermite.name == "hermite"
    assert Hermite().support == (-math.inf, math.inf)
    assert Legendre.name == "legendre"
    assert Legendre().support == (-1.0, 1.0)
    assert Laguerre.name == "laguerre"
    assert Laguerre().support == (0.0, math.inf)
    assert Jacobi.name == "jacobi"
    assert Jacobi(1.0, 2.0).support == (-1.0, 1.0)
    assert Laguerre().alpha == 0.0


@pytest.mark.parametrize("family", FAMILIES, ids=_id)
@pytest.mark.parametrize("n", [1, 12])
def test_recurrence_shapes(family, n):
    a, b = _recurrence(family, n)
    assert a.shape == b.shape == (n,)
    assert b[0] == 1.0
    assert np.all(np.asarray(b[1:]) > 0)


# ------------------------------------------------------------------ shapes and JAX


@pytest.mark.parametrize("shape", [(), (4,), (2, 3), (2, 1, 3)])
def test_broadcasting(shape):
    x = np.linspace(-0.9, 0.9, math.prod(shape)).reshape(shape)
    out = _eval(Legendre(), x, 3)
    assert out.shape == (*shape, 4)
    np.testing.assert_allclose(out, _reference_values(Legendre(), x, 3), atol=1e-14)
    out = Legendre()(x, 0)
    assert out.shape == (*shape, 1)
    np.testing.assert_array_equal(out, np.ones((*shape, 1)))


def test_python_scalar_and_int_inputs():
    out = Hermite()(2, 3)
    assert out.shape == (4,)
    assert out.dtype == jnp.float64
    np.testing.assert_allclose(out, [1.0, 2.0, 3 / math.sqrt(2), 2 / math.sqrt(6)])
    np.testing.assert_allclose(Hermite()(2.0, 3), out)


@pytest.mark.parametrize("family", [Jacobi(1.0, 0.5), Laguerre(0.5)], ids=_id)
def test_jit_and_eager(family):
    x = np.linspace(0.1, 0.9, 5)
    eager = _reference_values(family, x, 6)
    np.testing.assert_allclose(family(x, 6), eager, rtol=1e-12)
    np.testing.assert_allclose(jax.jit(lambda y: family(y, 6))(x), eager, rtol=1e-12)
    np.testing.assert_allclose(_eval(family, x, 6), eager, rtol=1e-12)
    rule = eqx.filter_jit(lambda p: p.gauss(5))(family)
    for got, expected in zip(rule, _gauss(family, 5), strict=True):
        np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-15)


def test_grad_legendre_p1():
    grad = jax.jit(jax.vmap(jax.grad(lambda x: Legendre()(x, 1)[1])))
    np.testing.assert_allclose(grad(np.array([-0.7, 0.0, 0.3])), math.sqrt(3))


def test_grad_hermite_matches_derivative_identity():
    # d/dx He_n / sqrt(n!) = sqrt(n) He_{n-1} / sqrt((n-1)!)
    degree = 6
    x = np.linspace(-2.0, 2.0, 7)
    forward = jax.jit(jax.vmap(jax.jacfwd(lambda y: Hermite()(y, degree))))(x)
    reverse = jax.jit(jax.vmap(jax.grad(lambda y: Hermite()(y, degree)[degree])))(x)
    ref = _reference_values(Hermite(), x, degree - 1) * np.sqrt(np.arange(1, 7))
    np.testing.assert_array_equal(forward[:, 0], 0.0)
    np.testing.assert_allclose(forward[:, 1:], ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(reverse, ref[:, -1], rtol=1e-12, atol=1e-12)


def test_grad_wrt_parameters_is_finite():
    # The special-cased first recurrence terms keep parameter gradients finite at
    # alpha + beta = 0 and alpha + beta = -1.
    grad = jax.jit(jax.grad(lambda a, b: Jacobi(a, b)(0.3, 4).sum(), argnums=(0, 1)))
    for alpha, beta in [(0.5, -0.5), (-0.5, -0.5), (0.0, 0.0)]:
        assert np.all(np.isfinite(grad(alpha, beta)))


# --------------------------------------------------------------------- bad inputs


@pytest.mark.parametrize("alpha", [-1.5, -1.0, float("nan")])
def test_bad_laguerre_alpha(alpha):
    with pytest.raises(ValueError, match="alpha"):
        Laguerre(alpha=alpha)


@pytest.mark.parametrize(
    "alpha,beta,name", [(-2, 0, "alpha"), (0, -2, "beta"), (-1, 1, "alpha")]
)
def test_bad_jacobi_parameters(alpha, beta, name):
    with pytest.raises(ValueError, match=name):
        Jacobi(alpha, beta)


def test_bad_degree_and_n():
    with pytest.raises(ValueError, match="degree"):
        Hermite()(0.0, -1)
    with pytest.raises(TypeError, match="degree"):
        Hermite()(0.0, 2.0)
    with pytest.raises(ValueError, match="`n`"):
        Legendre().gauss(0)
    with pytest.raises(TypeError, match="`n`"):
        Legendre().gauss(3.5)


def test_abstract_cannot_be_instantiated():
    with pytest.raises(TypeError):
        AbstractPolynomials()


def test_tabulated_reproduces_a_family():
    a, b = Legendre().recurrence(6)
    x = np.linspace(-1, 1, 7)
    np.testing.assert_allclose(
        Tabulated(a, b)(x, 5), Legendre()(x, 5), rtol=1e-14, atol=1e-14
    )
    with pytest.raises(ValueError, match="holds 6"):
        Tabulated(a, b).recurrence(7)
    with pytest.raises(ValueError, match="positive"):
        Tabulated(a, -b)


def test_stieltjes_against_hermite_and_truncated_normal():
    # A 40-point Gauss-Hermite rule is a discrete measure with the normal's
    # first 80 moments: its recurrence is Hermite's, a_k = 0 and b_k = k.
    x, w = np.polynomial.hermite_e.hermegauss(40)
    a, b = stieltjes(x, w / w.sum(), 8)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    np.testing.assert_allclose(b, [1, 1, 2, 3, 4, 5, 6, 7], rtol=1e-12)
    # The normal truncated to [0.3, 2.5], discretised by Gauss-Legendre: its
    # mean a_0 and variance b_1 against scipy's truncnorm.
    g, gw = np.polynomial.legendre.leggauss(96)
    lo, hi = 0.3, 2.5
    xs = (lo + hi) / 2 + (hi - lo) / 2 * g
    ws = gw * np.exp(-(xs**2) / 2)
    a, b = stieltjes(xs, ws / ws.sum(), 3)
    law = stats.truncnorm(lo, hi)
    np.testing.assert_allclose(a[0], law.mean(), rtol=1e-13)
    np.testing.assert_allclose(b[1], law.var(), rtol=1e-12)
    # A batch of measures: each row's recurrence is the row's own.
    batch = np.stack([x, xs[:40]]), np.stack([w / w.sum(), ws[:40] / ws[:40].sum()])
    a, b = stieltjes(*batch, 5)
    for k in range(2):
        np.testing.assert_array_equal(
            np.stack([a[k], b[k]]), np.stack(stieltjes(batch[0][k], batch[1][k], 5))
        )


# ------------------------------------------------------------------ numpy setup


@pytest.mark.parametrize("family", FAMILIES, ids=_id)
def test_numpy_recurrence_is_the_recurrence(family):
    # The closed forms written once for jax.numpy and numpy agree to rounding.
    a, b = family.numpy_recurrence(12)
    assert a.dtype == b.dtype == np.float64
    ja, jb = _recurrence(family, 12)
    np.testing.assert_allclose(a, ja, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(b, jb, rtol=1e-14, atol=1e-15)


class _ShiftedLegendre(AbstractPolynomials):
    """A user-defined family (only `recurrence`): Legendre on [0, 2]."""

    name = "shifted"
    support = (0.0, 2.0)

    def recurrence(self, n):
        k = jnp.arange(n, dtype=float)
        return jnp.ones(n), jnp.where(k == 0, 1.0, k**2 / (4 * k**2 - 1))


def test_numpy_recurrence_of_a_user_family():
    # The default compiles `recurrence`; the Gauss rule built from it is
    # Gauss-Legendre shifted to [0, 2].
    a, b = _ShiftedLegendre().numpy_recurrence(6)
    np.testing.assert_allclose(a, np.ones(6), rtol=1e-15)
    rule = rule_of(_ShiftedLegendre(), 4)
    x, w = legendre.leggauss(5)
    np.testing.assert_allclose(rule.roots, x + 1.0, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(rule.weights, w / 2.0, rtol=1e-12)


def test_numpy_recurrence_of_tabulated():
    a, b = Legendre().numpy_recurrence(5)
    ta, tb = Tabulated(jnp.asarray(a), jnp.asarray(b)).numpy_recurrence(4)
    np.testing.assert_array_equal(ta, a[:4])
    np.testing.assert_array_equal(tb, b[:4])
    with pytest.raises(ValueError, match="holds 5 recurrence coefficients, 6"):
        Tabulated(jnp.asarray(a), jnp.asarray(b)).numpy_recurrence(6)
