"""Multi-element gPC on a fixed partition against closed-form moments.

Every run solves the decay ODE on the same output times, and the element counts
and orders repeat, so the ensemble solve compiles once per batch size.
"""

import dataclasses
import functools
import threading
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    BlowUp,
    Constant,
    Decay,
    KraichnanOrszag,
    ishigami,
    quarter_car_reference,
    sine_road,
    step_road,
    traced_capacities,
)
from scipy.integrate import solve_ivp

import vehpc as vp
import vehpc._ensemble
import vehpc._megpc._result

TIGHT = vp.Integrator(rtol=1e-10, atol=1e-12)
TS = jnp.linspace(0.0, 5.0, 11)
T = np.asarray(TS)
UNIFORM = vp.Problem(Decay(), {"k": vp.Uniform(-1.0, 1.0)}, TS, TIGHT)
NORMAL = vp.Problem(Decay(), {"k": vp.Normal(1.0, 0.2)}, TS, TIGHT)
COUNTS = (1, 2, 4, 8, 16)


def _uniform_moments(a, b, t):
    """E[exp(-k t)] and E[exp(-2 k t)] for k ~ U(a, b)."""
    s = np.where(t > 0, t, 1.0)
    m1 = np.where(t > 0, (np.exp(-a * s) - np.exp(-b * s)) / ((b - a) * s), 1.0)
    m2 = np.where(
        t > 0, (np.exp(-2 * a * s) - np.exp(-2 * b * s)) / (2 * (b - a) * s), 1.0
    )
    return m1, m2


@functools.cache
def _uniform_run(order, nodes, n):
    return vp.megpc(UNIFORM, order, elements=n, nodes=nodes)


@functools.cache
def _normal_run(n):
    return vp.megpc(NORMAL, 3, elements=n)


def _var_error(result):
    """Relative error of the variance at t = 5 for k ~ U(-1, 1): the mean is
    sinh(t)/t and the second moment sinh(2t)/(2t) (Wan & Karniadakis 2005)."""
    t = 5.0
    m1, m2 = np.sinh(t) / t, np.sinh(2 * t) / (2 * t)
    return abs(float(result.var[-1, 0]) - (m2 - m1**2)) / (m2 - m1**2)


@pytest.mark.parametrize(
    "order, nodes, rate",
    [
        # In 1-D at even order the ECM nodes are the order+1 Gauss points, so ECM
        # is the Gauss projection and converges like it.
        (2, "ecm", 6),
        (3, "gauss", 8),
        # At odd order the ECM nodes are the centre and `order` of the order+1
        # Gauss roots (asymmetric): interpolation, not projection, so the
        # variance converges only as N^-(p+1) (measured local slope 3.85 at
        # N = 32 -> 64), and it crosses zero near N = 6; no rate is asserted.
        (3, "ecm", None),
    ],
)
def test_variance_converges_with_elements(order, nodes, rate):
    errors = np.array([_var_error(_uniform_run(order, nodes, n)) for n in COUNTS])
    assert np.all(np.diff(errors) < 0)
    if rate is not None:
        # A projection of degree p on elements of width h has a variance error
        # O(h^(2(p+1))) once h t << 1; with h = 2/N and t = 5, h t = 10/N, so
        # N <= 2 is pre-asymptotic (the N = 1..8 fit is only -4.0 and -5.8) and
        # the rate is fitted on N = 4, 8, 16 (measured -5.53 and -7.52).
        slope = np.polyfit(np.log(COUNTS[2:]), np.log(errors[2:]), 1)[0]
        assert slope < -(rate - 1.5)
    pc = vp.gpc(UNIFORM, order=order, nodes=nodes)
    assert errors[COUNTS.index(8)] < _var_error(pc) / 100
    # One element is plain gPC: u = (xi + 1)/2 maps back to the same nodes.
    one = _uniform_run(order, nodes, 1)
    np.testing.assert_allclose(one.coefficients[0], pc.coefficients, atol=1e-13)
    np.testing.assert_allclose(one.mean, pc.mean, rtol=1e-13)
    # The variance is ~1e-30 at t = 0 (no spread yet): rounding there is
    # relative to the largest variance, not to itself.
    np.testing.assert_allclose(
        one.var, pc.var, rtol=1e-12, atol=1e-12 * float(np.max(pc.var))
    )


@pytest.mark.parametrize("rule, name", [(vp.ECM(), "ecm"), (vp.TensorGauss(), "gauss")])
def test_rule_object_equals_its_shorthand(rule, name):
    by_name = _uniform_run(3, name, 4)
    by_object = vp.megpc(UNIFORM, 3, elements=4, nodes=rule)
    np.testing.assert_array_equal(by_object.nodes, by_name.nodes)
    np.testing.assert_array_equal(by_object.coefficients, by_name.coefficients)
    assert by_name.rule == by_object.rule == rule


def test_result_shapes_and_elements():
    me = _uniform_run(3, "gauss", 4)
    assert me.coefficients.shape == (4, 4, len(TS), 1)
    assert me.mean.shape == me.var.shape == me.std.shape == (len(TS), 1)
    assert len(me.elements) == 4
    np.testing.assert_allclose([e.probability for e in me.elements], 0.25)
    np.testing.assert_allclose(me.elements[1].low, [0.25])
    np.testing.assert_allclose(me.elements[1].high, [0.5])
    np.testing.assert_allclose(me.std, np.sqrt(me.var))
    assert me.names == ("k",)


def test_moments_of_a_computed_result_are_taken_on_the_host(monkeypatch):
    """Eqs 18-20 of concrete coefficients in numpy: no program per element
    count; the same numbers to rounding as the compiled moments, which serve
    traced coefficients (under `jax.jit`, `jax.grad`). Their values against
    closed forms: `test_variance_converges_with_elements` and the others."""
    me = _uniform_run(3, "ecm", 8)
    compiled = vehpc._megpc._result._moments(me._probabilities(), me.coefficients)

    def refuse(*args):
        raise AssertionError("compiled moments of concrete coefficients")

    with monkeypatch.context() as m:
        m.setattr(vehpc._megpc._result, "_moments", refuse)
        host = (me.mean, me.var, me.std)
    for a, b in zip(host, compiled, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=0)

    @jax.jit
    def traced(c):
        return dataclasses.replace(me, coefficients=c).std

    np.testing.assert_allclose(traced(me.coefficients), host[2], rtol=1e-14, atol=0)


def test_explicit_elements():
    edges = [0.0, 0.1, 0.3, 0.6, 1.0]
    elements = [vp.Element([a], [b]) for a, b in zip(edges, edges[1:], strict=False)]
    me = vp.megpc(UNIFORM, 2, elements=elements[::-1])
    m1, m2 = _uniform_moments(-1.0, 1.0, T)
    # Narrow elements where exp(-k t) is largest (k near -1, u near 0); measured
    # 8e-5 and 2.5e-3 at t = 5, a little better than four equal elements.
    np.testing.assert_allclose(me.mean[:, 0], m1, rtol=2e-4)
    np.testing.assert_allclose(me.var[:, 0], m2 - m1**2, rtol=5e-3, atol=1e-14)
    # The element order does not matter.
    grid = _uniform_run(2, "ecm", 4)
    shuffled = vp.megpc(UNIFORM, 2, elements=grid.elements[::-1])
    np.testing.assert_allclose(shuffled.mean, grid.mean, rtol=1e-13)
    np.testing.assert_allclose(shuffled.var, grid.var, rtol=1e-12)


def test_two_inputs():
    problem = vp.Problem(
        Decay(), {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(0.5, 1.5)}, TS, TIGHT
    )
    me = vp.megpc(problem, 4, elements=(2, 3))
    assert len(me.elements) == 6
    np.testing.assert_allclose(me.elements[1].low, [0.0, 1.0 / 3.0])
    m1, m2 = _uniform_moments(0.5, 1.5, T)
    e_y0, e_y0sq = 1.5, 7.0 / 3.0
    mean = e_y0 * m1
    var = e_y0sq * m2 - mean**2
    # y is linear in y0 (exact in the basis). Along k the order-4 ECM nodes are
    # the 5 Gauss points, exact to degree 9 on elements of half-width 1/6 (error
    # ~1e-13), so the mean is limited by the integrator's rtol 1e-10 (measured
    # 6e-11). The variance also needs the mixed y0-k terms, which the 15 ECM
    # nodes interpolate rather than project (measured 1.9e-5 at t = 5).
    np.testing.assert_allclose(me.mean[:, 0], mean, rtol=1e-9)
    np.testing.assert_allclose(me.var[:, 0], var, rtol=5e-5)
    u = jnp.asarray([[0.2, 0.9], [0.75, 0.1], [1.0, 0.0]])
    y0, k = 1.0 + np.asarray(u[:, :1]), 0.5 + np.asarray(u[:, 1:])
    # The interpolation error peaks at the element corners: measured 2.9e-4 at
    # u = (1, 0) at t = 5, 1e-6 inside the elements.
    np.testing.assert_allclose(me(u)[:, :, 0], y0 * np.exp(-k * T), rtol=1e-3)


def test_normal_input():
    """Each element's basis is orthonormal under the normal's conditional law on
    it (built by Stieltjes), so one element is Hermite gPC, and refining helps at
    every time. The outer elements keep an unbounded range in the standard
    variable, and exp(-k t) grows into the lower tail (E[exp(-2 k t)] weighs k
    near mu - 2 sd^2 t), so the variance error at t = 5 falls only about as
    N^-1 on equal-probability grids; adaptive splitting refines there."""
    mu, sd = 1.0, 0.2
    mean = np.exp(-mu * T + 0.5 * sd**2 * T**2)
    var = np.exp(-2 * mu * T + 2 * sd**2 * T**2) - mean**2
    errors = {}
    for n in (1, 4, 8):
        me = _normal_run(n)
        errors[n] = (
            np.abs(me.mean[1:, 0] - mean[1:]) / mean[1:],
            np.abs(me.var[1:, 0] - var[1:]) / var[1:],
        )
    pc = vp.gpc(NORMAL, order=3)
    np.testing.assert_allclose(_normal_run(1).mean, pc.mean, rtol=1e-8)
    np.testing.assert_allclose(_normal_run(1).var, pc.var, rtol=1e-6, atol=1e-20)
    mean_err, var_err = errors[4]
    # Measured at N = 4: mean 1.4e-5 at t = 1 rising to 3.3e-3 at t = 5 (Hermite
    # gPC: 8.1e-4 and 7.6e-2); variance 3.3e-4 to 7.1e-2.
    assert mean_err.max() < 5e-3
    assert var_err.max() < 0.1
    later = T[1:] >= 1.5  # where the errors are far above rounding
    for which in (0, 1):
        assert np.all(errors[8][which][later] < errors[4][which][later])
    assert np.all(errors[4][0][later] < errors[1][0][later])
    # One element's variance error peaks at t = 4.5 (7.3e-2) and falls again by
    # cancellation (6.8e-2 at t = 5, against 7.1e-2 for N = 4).
    assert np.all(errors[4][1][T[1:] <= 4.0] < errors[1][1][T[1:] <= 4.0])
    # Measured mean ratios at t = 5: 23 (1 -> 4) and 2.4 (4 -> 8).
    assert errors[4][0][-1] < errors[1][0][-1] / 10
    assert errors[8][0][-1] < errors[4][0][-1] / 2


def test_surrogate():
    me = _uniform_run(3, "gauss", 8)
    # Cube corners, an interior element boundary (0.5) and interior points.
    u = jnp.asarray([[0.0], [0.03], [0.37], [0.5], [0.81], [1.0]])
    exact = np.exp(-(2.0 * np.asarray(u) - 1.0) * T)
    # On elements of width 1/4 in k the local variable scales k t by 5/8 at
    # t = 5; the first neglected Legendre term, degree 4, is ~3 (5/8)^4/945 ~
    # 5e-4 of the response and peaks at 3x that at the element ends (measured
    # 2.4e-3 at most).
    np.testing.assert_allclose(me(u)[:, :, 0], exact, rtol=5e-3)
    assert me(jnp.zeros((2, 3, 1))).shape == (2, 3, len(TS), 1)
    outside = me(jnp.asarray([[-0.1], [1.1]]))
    assert np.all(np.isnan(outside))
    with pytest.raises(ValueError, match="last axis"):
        me(jnp.zeros((3, 2)))


def test_local_eta():
    me = _uniform_run(3, "gauss", 8)
    eta = np.asarray(me.local_eta()[:, :, 0])
    assert eta.shape == (8, len(TS))
    # Reference: eq 21 from the local Legendre projections of exp(-k t) by a
    # 30-point Gauss-Legendre rule on each element.
    x, w = np.polynomial.legendre.leggauss(30)
    phi = np.stack(
        [
            np.sqrt(2 * j + 1) * np.polynomial.legendre.Legendre.basis(j)(x)
            for j in range(4)
        ]
    )
    for k, element in enumerate(me.elements):
        kk = 2.0 * (element.low + (element.high - element.low) * (x + 1) / 2) - 1.0
        c = 0.5 * np.einsum("q,jq,qt->jt", w, phi, np.exp(-kk[:, None] * T[None]))
        ref = c[3, 1:] ** 2 / np.sum(c[1:, 1:] ** 2, axis=0)
        # The 4-point rule aliases degree >= 5 into c_3: ~(5/8)^2/20 ~ 2% of
        # it, so ~4% of eta at t = 5 (measured 1%).
        np.testing.assert_allclose(eta[k, 1:], ref, rtol=4e-2)
    # At t = 0 the state is deterministic: eta is defined as 0.
    np.testing.assert_array_equal(eta[:, 0], 0.0)


# --- bad input ------------------------------------------------------------------


class _Solved(AssertionError):
    pass


@pytest.fixture
def no_solve(monkeypatch):
    def refuse(*args, **kwargs):
        raise _Solved("the ODE ensemble solve was reached (and would compile)")

    monkeypatch.setattr(vehpc._ensemble, "_solve_batch", refuse)


TWO_D = vp.Problem(
    Decay(), {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(0.5, 1.5)}, TS, TIGHT
)
HALVES = [vp.Element([0.0], [0.5]), vp.Element([0.5], [1.0])]

BAD = [
    ("order-negative", lambda: vp.megpc(UNIFORM, -1), ValueError, "`order`"),
    ("order-float", lambda: vp.megpc(UNIFORM, 1.5), TypeError, "`order`"),
    ("grid-zero", lambda: vp.megpc(UNIFORM, 2, elements=0), ValueError, "`elements`"),
    ("grid-float", lambda: vp.megpc(UNIFORM, 2, elements=2.0), TypeError, "`elements`"),
    ("grid-bool", lambda: vp.megpc(UNIFORM, 2, elements=True), TypeError, "`elements`"),
    (
        "grid-length",
        lambda: vp.megpc(TWO_D, 2, elements=(2,)),
        ValueError,
        "`elements`",
    ),
    (
        "grid-entry",
        lambda: vp.megpc(TWO_D, 2, elements=(2, 0)),
        ValueError,
        "`elements`",
    ),
    (
        "not-tiling",
        lambda: vp.megpc(UNIFORM, 2, elements=HALVES[:1]),
        ValueError,
        "does not tile",
    ),
    (
        "overlap",
        lambda: vp.megpc(
            UNIFORM,
            2,
            elements=[vp.Element([0.0], [0.6]), vp.Element([0.4], [0.8])],
        ),
        ValueError,
        "overlap",
    ),
    (
        "element-dims",
        lambda: vp.megpc(TWO_D, 2, elements=HALVES),
        ValueError,
        "dimensions",
    ),
    (
        "elements-type",
        lambda: vp.megpc(UNIFORM, 2, elements=HALVES[0]),
        TypeError,
        "`elements`",
    ),
    (
        "element-entry",
        lambda: vp.megpc(UNIFORM, 2, elements=[HALVES[0], (0.5, 1.0)]),
        TypeError,
        r"elements\[1\]",
    ),
    ("nodes", lambda: vp.megpc(UNIFORM, 2, nodes="regression"), ValueError, "nodes"),
    (
        "nodes-regression",
        lambda: vp.megpc(UNIFORM, 2, nodes=vp.Regression(oversampling=3.0)),
        ValueError,
        "`nodes` of megpc",
    ),
    (
        "nodes-name",
        lambda: vp.megpc(UNIFORM, 2, nodes="simpson"),
        ValueError,
        "`nodes`",
    ),
    (
        "nodes-type",
        lambda: vp.megpc(UNIFORM, 2, nodes=vp.Sobol()),
        TypeError,
        "`nodes`",
    ),
    ("problem", lambda: vp.megpc(Decay(), 2), TypeError, "`problem`"),
    ("theta1-zero", lambda: vp.megpc(UNIFORM, 2, 0.0), ValueError, "`theta1`"),
    ("theta1-str", lambda: vp.megpc(UNIFORM, 2, "1e-3"), TypeError, "`splitting`"),
    ("theta1-type", lambda: vp.AdaptiveSplitting("1e-3"), TypeError, "`theta1`"),
    ("alpha-one", lambda: vp.AdaptiveSplitting(1e-3, 1.0), ValueError, "`alpha`"),
    (
        "theta2-zero",
        lambda: vp.AdaptiveSplitting(1e-3, 0.5, 0.0),
        ValueError,
        "`theta2`",
    ),
    (
        "check-every",
        lambda: vp.AdaptiveSplitting(check_every=0),
        ValueError,
        "`check_every`",
    ),
    (
        "max-elements",
        lambda: vp.megpc(UNIFORM, 2, vp.AdaptiveSplitting(max_elements=2), elements=4),
        ValueError,
        "`max_elements`",
    ),
    (
        "min-width",
        lambda: vp.AdaptiveSplitting(min_width=0.7),
        ValueError,
        "`min_width`",
    ),
    (
        "restart",
        lambda: vp.AdaptiveSplitting(restart="galerkin"),
        ValueError,
        "`restart`",
    ),
    ("low-above", lambda: vp.Element([0.6], [0.4]), ValueError, "low < high"),
    ("outside", lambda: vp.Element([-0.1], [0.5]), ValueError, "unit cube"),
    ("shapes", lambda: vp.Element([0.0], [0.5, 1.0]), ValueError, "same shape"),
    ("scalar", lambda: vp.Element(0.0, 1.0), ValueError, "`low`"),
]


@pytest.mark.parametrize(
    "make, error, match", [b[1:] for b in BAD], ids=[b[0] for b in BAD]
)
def test_bad_input(no_solve, make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_the_solve_guard_works(no_solve):
    with pytest.raises(_Solved):
        vp.megpc(UNIFORM, 2, elements=HALVES)


# --- adaptive splitting in time -------------------------------------------------

ADAPT = vp.Problem(
    Decay(), {"k": vp.Uniform(-1.0, 1.0)}, jnp.linspace(0.0, 5.0, 51), TIGHT
)


@functools.cache
def _adaptive_run(restart):
    split = vp.AdaptiveSplitting(1e-3, 0.5, check_every=5, restart=restart)
    return vp.megpc(ADAPT, 2, split)


@pytest.mark.parametrize("restart", ["project", "resolve", "deferred"])
def test_adaptive_decay(restart):
    me = _adaptive_run(restart)
    ts = np.asarray(ADAPT.ts)
    m1, m2 = _uniform_moments(-1.0, 1.0, ts[1:])
    var = m2 - m1**2
    var_err = np.abs(np.asarray(me.var[1:, 0]) - var) / var
    pc = vp.gpc(ADAPT, order=2)
    pc_err = np.abs(np.asarray(pc.var[1:, 0]) - var) / var
    # Single-element gPC of degree 2 misses 46% of the variance at t = 5.
    assert pc_err[-1] > 0.3
    if restart != "project":
        # Every node is solved exactly from t = 0, so the result is the fixed
        # partition's (up to the stacked batches' step sizes): measured 5e-10.
        assert var_err.max() < 1e-8
        fixed = vp.megpc(ADAPT, 2, elements=me.elements)
        np.testing.assert_allclose(me.var, fixed.var, rtol=1e-8, atol=1e-14)
    else:
        # Eqs 25-27 restart the children from the parent's expansion, whose
        # error at the split (the coarse partition's, at t = 0.5) then grows
        # with exp(t) along k = -1: measured 1.0e-2 at t = 5.
        assert var_err[-1] < 2e-2
        # Before the first split the moments are single-element gPC's: the
        # children inherit their ancestors' expansions restricted to them, which
        # is exact for polynomials. The windows' step sequence is not gPC's
        # single solve's, so they agree to the integrator's rtol of 1e-10.
        before = ts <= me.split_times[0]
        np.testing.assert_allclose(me.mean[before], pc.mean[before], rtol=1e-10)
        # A solution error d moves the variance by about 2 std d (std < 0.12).
        np.testing.assert_allclose(
            me.var[before], pc.var[before], rtol=1e-10, atol=3e-11
        )
    assert var_err[-1] < pc_err[-1] / 20
    # The partition tiles the cube, refined from one element.
    assert sum(e.probability for e in me.elements) == pytest.approx(1.0, abs=1e-14)
    vp.megpc(ADAPT, 0, elements=me.elements)  # validates the tiling
    assert me.n_elements[0] == 1 and me.n_elements[-1] == len(me.elements) > 8
    assert np.all(np.diff(me.n_elements) >= 0)
    assert set(np.unique(me.born)) <= {0.0, *me.split_times}


def test_adaptive_splits_only_the_sensitive_dimension():
    # y0 enters linearly (exact at any degree) and k nonlinearly: eq 23 gives
    # r_y0 = 0, so with theta2 = 0.5 only k is ever halved.
    me = vp.megpc(TWO_D, 2, vp.AdaptiveSplitting(1e-4, 0.5, 0.5, check_every=1))
    widths = np.stack([e.high - e.low for e in me.elements])
    assert len(me.elements) > 4
    np.testing.assert_array_equal(widths[:, 0], 1.0)
    assert widths[:, 1].min() < 0.25


def test_adaptive_bounds_warn():
    with pytest.warns(RuntimeWarning, match="max_elements=5"):
        split = vp.AdaptiveSplitting(1e-3, 0.5, check_every=5, max_elements=5)
        me = vp.megpc(ADAPT, 2, split)
    assert len(me.elements) <= 5
    with pytest.warns(RuntimeWarning, match="smallest width"):
        split = vp.AdaptiveSplitting(1e-6, 0.5, check_every=5, min_width=0.125)
        me = vp.megpc(ADAPT, 2, split)
    widths = [float(e.high[0] - e.low[0]) for e in me.elements]
    assert min(widths) >= 0.125


# 22 intervals in windows of 4: the last window is padded from 2 to 4.
GROWING = vp.Problem(
    Decay(), {"k": vp.Uniform(-1.0, 1.0)}, jnp.linspace(0.0, 5.0, 23), TIGHT
)


@pytest.mark.parametrize("restart", ["project", "resolve", "deferred"])
def test_adaptive_window_loop_compiles_once_per_capacity(monkeypatch, restart):
    """Windows of one length, elements padded to a capacity (here 16): the
    window loop is traced once per capacity (splitting inside or not, re-solves
    and the deferred final solve alike), never twice, whatever the thresholds.
    Splitting inside (`project`, `deferred`), a run that outgrows the capacity
    goes on in groups of it: one capacity, one trace."""
    from vehpc._megpc import _adaptive

    monkeypatch.setattr(_adaptive, "_MIN_CAPACITY", 16)
    traced = traced_capacities(monkeypatch)
    a = vp.megpc(GROWING, 2, vp.AdaptiveSplitting(1e-3, 0.5, 0.5, 4, restart=restart))
    b = vp.megpc(GROWING, 2, vp.AdaptiveSplitting(1e-2, 0.5, 0.5, 4, restart=restart))
    # A progress meter stops the pass to report between calls of the same program.
    c = vp.megpc(
        GROWING,
        2,
        vp.AdaptiveSplitting(1e-3, 0.5, 0.5, 4, restart=restart),
        progress=vp.TextProgressMeter(),
    )
    np.testing.assert_array_equal(c.coefficients, a.coefficients)
    assert len(a.elements) > _adaptive._MIN_CAPACITY  # past the first capacity
    assert len(a.elements) != len(b.elements)
    assert len(traced) == len(set(traced))
    capacities = set(traced)
    if restart == "resolve":
        assert capacities <= {_adaptive._MIN_CAPACITY * 2**k for k in range(8)}
        assert max(capacities) < 2 * len(a.elements)
    else:
        assert traced == [_adaptive._MIN_CAPACITY]


def test_adaptive_setup_is_kept_for_the_same_problem_object_only():
    """A run's setup (bases builder, tables, padded times) is kept by problem
    object: a second run of it gives the same bits, a run of another problem
    (here a wider law) the bits it gives from nothing kept, and a problem that
    is gone drops its entry."""
    import gc

    from vehpc._megpc import _adaptive

    split = vp.AdaptiveSplitting(1e-3, 0.5, 0.5, 4)
    first = vp.megpc(GROWING, 2, split)
    again = vp.megpc(GROWING, 2, split)
    np.testing.assert_array_equal(again.coefficients, first.coefficients)
    wider = vp.Problem(
        Decay(), {"k": vp.Uniform(-1.0, 2.0)}, jnp.linspace(0.0, 5.0, 23), TIGHT
    )
    kept = vp.megpc(wider, 2, split)
    assert len(kept.elements) != len(first.elements) or not np.allclose(
        kept.mean, first.mean
    )
    _adaptive._SETUPS.clear()
    fresh = vp.megpc(wider, 2, split)
    assert [e.low.tolist() for e in kept.elements] == [
        e.low.tolist() for e in fresh.elements
    ]
    np.testing.assert_array_equal(kept.coefficients, fresh.coefficients)
    assert any(hit[0]() is wider for hit in _adaptive._SETUPS.values())
    del wider, kept, fresh
    gc.collect()
    assert len(_adaptive._SETUPS) == 0


@pytest.mark.parametrize("restart", ["project", "deferred"])
def test_adaptive_groups_are_one_partition(monkeypatch, restart):
    """A run that outgrows its capacity (16) and goes on in groups makes the
    partition, element counts and statistics of the same run in one group (a
    capacity of 64 that holds it all), to the solver's tolerance: the groups'
    stacked solves choose their own steps. `max_elements` bounds the groups'
    elements together."""
    from vehpc._megpc import _adaptive

    split = vp.AdaptiveSplitting(1e-3, 0.5, 0.5, 4, restart=restart)
    monkeypatch.setattr(_adaptive, "_MIN_CAPACITY", 64)
    whole = vp.megpc(GROWING, 2, split)
    monkeypatch.setattr(_adaptive, "_MIN_CAPACITY", 16)
    traced = traced_capacities(monkeypatch)
    groups = vp.megpc(GROWING, 2, split)
    assert traced == [16] and 16 < len(whole.elements) <= 64
    key = lambda e: (float(e.low[0]), float(e.high[0]))  # noqa: E731
    assert sorted(map(key, groups.elements)) == sorted(map(key, whole.elements))
    np.testing.assert_array_equal(groups.n_elements, whole.n_elements)
    np.testing.assert_array_equal(groups.split_times, whole.split_times)
    # The solves' rtol is 1e-10 (TIGHT).
    np.testing.assert_allclose(groups.mean, whole.mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(groups.var, whole.var, rtol=1e-9, atol=1e-12)
    limit = len(whole.elements) - 5
    capped = vp.AdaptiveSplitting(
        1e-3, 0.5, 0.5, 4, max_elements=limit, restart=restart
    )
    with pytest.warns(RuntimeWarning, match=f"max_elements={limit}"):
        held = vp.megpc(GROWING, 2, capped)
    assert len(held.elements) <= limit
    assert int(np.max(held.n_elements)) == len(held.elements)


# --- validation on the Kraichnan-Orszag problem and the quarter car -------------

KO_TS = np.linspace(0.0, 30.0, 301)


def _kraichnan_orszag_reference():
    """Variance of (y1, y2, y3) for xi ~ U(-1, 1) by composite Gauss-Legendre
    quadrature over xi, scipy DOP853 at rtol 1e-12. y1 and y3 are even in xi and
    y2 odd (the equations are invariant under y2 -> -y2), so only xi in (0, 1)
    is solved, on panels graded towards the bifurcation at xi = 0. 6 points on
    105 panels differ from 8 points on 55 panels by 3e-4 at most."""
    x, w = np.polynomial.legendre.leggauss(6)
    edges = np.concatenate(
        [[0.0], np.geomspace(1e-6, 1e-2, 5), np.linspace(0.02, 1, 100)]
    )
    lo, hi = edges[:-1, None], edges[1:, None]
    xs = ((lo + hi) / 2 + (hi - lo) / 2 * x).ravel()
    ws = ((hi - lo) / 2 * w).ravel()  # E[f] = int_0^1 f for even f

    def rhs(t, y):
        y1, y2, y3 = y.reshape(3, -1)
        return np.concatenate([y1 * y3, -y2 * y3, -(y1**2) + y2**2])

    y0 = np.concatenate([np.ones_like(xs), 0.1 * xs, np.zeros_like(xs)])
    sol = solve_ivp(
        rhs, (0.0, 30.0), y0, method="DOP853", t_eval=KO_TS, rtol=1e-12, atol=1e-14
    )
    assert sol.success
    ys = sol.y.reshape(3, xs.size, -1).transpose(1, 2, 0)
    mean = np.einsum("k,kts->ts", ws, ys)
    mean[:, 1] = 0.0
    return np.einsum("k,kts->ts", ws, ys**2) - mean**2


@pytest.mark.slow
def test_kraichnan_orszag_long_time_variance():
    var = _kraichnan_orszag_reference()
    problem = vp.Problem(
        KraichnanOrszag(), {"xi": vp.Uniform(-1.0, 1.0)}, jnp.asarray(KO_TS), TIGHT
    )
    pc = vp.gpc(problem, order=3)
    me = vp.megpc(problem, 3, vp.AdaptiveSplitting(1e-3, 0.5))
    pc_err = np.abs(np.asarray(pc.var) - var)
    me_err = np.abs(np.asarray(me.var) - var)
    # The variances are 0.1-0.5 at t = 30. Single-element gPC (P = 3, the four
    # Gauss points) loses them as the response steepens near the bifurcation
    # at xi = 0: measured error 0.1-0.2 at t = 30.
    assert pc_err[-1].max() > 0.1
    # MEgPC refines towards xi = 0 (measured 74 elements) and keeps the
    # variance: measured 1.2e-3 at most over [0, 30], with the reference good
    # to 3e-4.
    assert me_err.max() < 5e-3
    low = np.array([e.low[0] for e in me.elements])
    high = np.array([e.high[0] for e in me.elements])
    assert (high - low)[(low <= 0.5) & (high >= 0.5)].max() < 1 / 32


QC_TS = np.linspace(0.0, 10.0, 501)
ROADS = {
    "step": (step_road(0.2), vp.models.StepRoad(height=0.2)),
    "sine": (sine_road(0.1, 1.0), vp.models.SineRoad(amplitude=0.1, period=1.0)),
}


@pytest.mark.slow
@pytest.mark.parametrize(
    "road, law, tol",
    [
        # Measured by `vehpc reproduce quarter-car` (theta1 = 1e-3, alpha = 0.5,
        # P = 3), error of std(x1) over 0-10 s relative to its peak: 1.4e-6
        # (step, 16 elements), 2.0e-7 (sine, 19), 2.1e-6 (step, normal, 20) and
        # 2.7e-7 (sine, normal, 27), against 1.6%, 0.6%, 14% and 5% for
        # single-element gPC P = 3 on its ECM (tensor Gauss grid) nodes.
        ("step", "uniform", 2e-4),
        ("sine", "uniform", 2e-4),
        ("step", "normal", 3e-4),
        ("sine", "normal", 3e-4),
    ],
)
def test_quarter_car_adaptive_against_quadrature(road, law, tol):
    scipy_road, jax_road = ROADS[road]
    # 10 x 10 Gauss-Legendre is 3e-7 of the peak std from 12 x 12; 16 x 16
    # Gauss-Hermite is 5e-9 from 20 x 20.
    _, std = quarter_car_reference(
        scipy_road, law, 10 if law == "uniform" else 16, QC_TS
    )
    problem = vp.Problem(
        vp.models.QuarterCar(road=jax_road),
        {
            "ks": vp.from_sigma_u(400.0, 40.0, law),
            "ku": vp.from_sigma_u(2000.0, 200.0, law),
        },
        jnp.asarray(QC_TS),
    )
    me = vp.megpc(problem, 3, vp.AdaptiveSplitting(1e-3, 0.5))
    pc = vp.gpc(problem, order=3)
    peak = std[:, 0].max()
    err = np.abs(np.asarray(me.std[:, 0]) - std[:, 0]).max() / peak
    pc_err = np.abs(np.asarray(pc.std[:, 0]) - std[:, 0]).max() / peak
    assert err < tol
    assert err < pc_err / 100
    assert len(me.elements) > 4


@pytest.mark.slow
@pytest.mark.parametrize("law", ["uniform", "normal"])
def test_quarter_car_megpc_sobol_against_quadrature(law):
    """First-order and total indices of x1 (step road) from adaptive MEgPC
    against `Var(E[x1 | ks])` and `Var(E[x1 | ku])` by the scipy tensor Gauss
    reference (in two inputs, S_T,ks = 1 - S_ku). Where the std is below 1e-3
    of its peak (the first instants) the indices are ill-conditioned, so the
    comparison starts after. The cubic spring's ks moves x1 by ~1e-5 of what
    ku does: S_ks is ~1e-10 and S_ku ~1 - 1e-10, and MEgPC finds both within
    3e-12 (gPC P = 3: 1e-10), so 1e-9 is asserted."""
    scipy_road, jax_road = ROADS["step"]
    _, std, (s_ks, s_ku) = quarter_car_reference(
        scipy_road, law, 10 if law == "uniform" else 16, QC_TS, sobol=True
    )
    problem = vp.Problem(
        vp.models.QuarterCar(road=jax_road),
        {
            "ks": vp.from_sigma_u(400.0, 40.0, law),
            "ku": vp.from_sigma_u(2000.0, 200.0, law),
        },
        jnp.asarray(QC_TS),
    )
    s = vp.megpc(problem, 3, vp.AdaptiveSplitting(1e-3, 0.5)).sobol()
    live = std[:, 0] > 1e-3 * std[:, 0].max()
    for name, ref in (("ks", s_ks), ("ku", s_ku)):
        np.testing.assert_allclose(s.first[name][live, 0], ref[live, 0], atol=1e-9)
    np.testing.assert_allclose(s.total["ks"][live, 0], 1 - s_ku[live, 0], atol=1e-9)
    np.testing.assert_allclose(
        s.second["ks", "ku"][live, 0], 1 - s_ks[live, 0] - s_ku[live, 0], atol=1e-9
    )


def test_megpc_sobol_of_decay_in_closed_form():
    """y = y0 exp(-k t), y0 ~ U(1, 2), k ~ U(0.5, 1.5): Var(E[y | y0]) = Var(y0)
    m1^2 and Var(E[y | k]) = E[y0]^2 (m2 - m1^2), with m1, m2 the moments of
    exp(-k t). Order 4 on 3 x 2 elements: each element's truncation error is
    ~(0.5 t)^5 / 5! / 2^5, 1e-5 of the variance at t = 2."""
    ts = jnp.linspace(0.0, 2.0, 21)
    laws = {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(0.5, 1.5)}
    problem = vp.Problem(Decay(), laws, ts, TIGHT)
    s = vp.megpc(problem, 4, elements=(3, 2)).sobol()
    t = np.asarray(ts)[1:]
    m1 = (np.exp(-0.5 * t) - np.exp(-1.5 * t)) / t
    m2 = (np.exp(-t) - np.exp(-3 * t)) / (2 * t)
    v_y0, v_k = m1**2 / 12, 2.25 * (m2 - m1**2)
    var = (7 / 3) * m2 - (1.5 * m1) ** 2
    np.testing.assert_allclose(s.first["y0"][1:, 0], v_y0 / var, atol=2e-5)
    np.testing.assert_allclose(s.first["k"][1:, 0], v_k / var, atol=2e-5)
    np.testing.assert_allclose(s.total["y0"][1:, 0], 1 - v_k / var, atol=2e-5)
    np.testing.assert_allclose(
        s.second["y0", "k"][1:, 0], 1 - (v_y0 + v_k) / var, atol=2e-5
    )


def test_megpc_skewness_and_kurtosis_of_a_cubic_are_exact():
    """f = a^3 + a b + b^2, a ~ N(0.5, 1), b ~ U(-1, 2): every element's order-3
    expansion is f itself, so the partition's moments are the laws' own. The
    reference is numpy's Gauss-Hermite x Gauss-Legendre product rule (20 x 20
    points, exact for degree 12), independent of the elements' conditional
    families (built by Stieltjes). Those cut the normal's tails at u = 1e-14
    (`_local._TAIL`, 7.65 sd), which moves E[a^12] by about 1e-7 of itself
    (measured: skewness 1.8e-9, kurtosis 4.1e-8 relative)."""

    def f(a, b, c):
        return a**3 + a * b + b**2

    laws = {"a": vp.Normal(0.5, 1.0), "b": vp.Uniform(-1.0, 2.0)}
    problem = vp.Problem(Constant(f), laws, jnp.linspace(0.0, 1.0, 2), TIGHT)
    me = vp.megpc(problem, 3, elements=(3, 2))
    x, wx = np.polynomial.hermite_e.hermegauss(20)
    y, wy = np.polynomial.legendre.leggauss(20)
    a, b = np.meshgrid(0.5 + x, 0.5 + 1.5 * y, indexing="ij")
    w = np.outer(wx / wx.sum(), wy / wy.sum())
    values = f(a, b, None)
    centred = values - np.sum(w * values)
    var = np.sum(w * centred**2)
    skew, kurt = np.sum(w * centred**3) / var**1.5, np.sum(w * centred**4) / var**2
    assert float(me.skewness()[0, 0]) == pytest.approx(skew, rel=1e-8)
    assert float(me.kurtosis()[0, 0]) == pytest.approx(kurt, rel=2e-7)


def test_megpc_skewness_and_kurtosis_of_decay_in_closed_form():
    """y = exp(-k t), k ~ U(0.5, 1.5), order 4 on 4 elements: against the raw
    moments E[y^m] = (e^(-m t / 2) - e^(-3 m t / 2)) / (m t). The error falls
    as the elements narrow (measured, kurtosis: 2.0e-6 on 2 elements, 2.9e-9
    on 4, where the skewness is 1.4e-10 off); 1e-8 is asserted."""
    ts = jnp.linspace(0.0, 2.0, 11)
    problem = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, ts, TIGHT)
    me = vp.megpc(problem, 4, elements=4)
    t = np.asarray(ts)[1:]
    m = [(np.exp(-0.5 * j * t) - np.exp(-1.5 * j * t)) / (j * t) for j in range(1, 5)]
    var = m[1] - m[0] ** 2
    third = m[2] - 3 * m[0] * m[1] + 2 * m[0] ** 3
    fourth = m[3] - 4 * m[0] * m[2] + 6 * m[0] ** 2 * m[1] - 3 * m[0] ** 4
    np.testing.assert_allclose(me.skewness()[1:, 0], third / var**1.5, atol=1e-8)
    np.testing.assert_allclose(me.kurtosis()[1:, 0], fourth / var**2, atol=1e-8)
    # At t = 0 the output is deterministic.
    assert float(me.skewness()[0, 0]) == 0.0


def test_megpc_skewness_of_one_element_is_gpc():
    """One element of a normal input is Hermite gPC: the same skewness and
    kurtosis as `GPCResult`'s (exact Hermite rules there, Stieltjes-built here)."""
    me, pc = _normal_run(1), vp.gpc(NORMAL, order=3)
    np.testing.assert_allclose(me.skewness(), pc.skewness(), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(me.kurtosis(), pc.kurtosis(), rtol=1e-6, atol=1e-12)


def test_megpc_moments_refuse_too_many_points(monkeypatch):
    monkeypatch.setattr(vehpc._megpc._result, "_MAX_MOMENT_POINTS", 16)
    with pytest.raises(ValueError, match="quadrature points"):
        _normal_run(4).kurtosis()


def test_megpc_sobol_of_ishigami():
    """Three inputs, each halved (8 elements), order 8: the Ishigami function's
    indices (S1 = 0.3139, S2 = 0.4424, S3 = 0, S13 = 0.2437, S_T1 = S1 + S13,
    S_T3 = S13) to 1e-3 (sin's expansion on half its period errs by about
    (pi/2)^9 / 9!, 1e-4; at order 6 S_T3 was 1.1e-3 off)."""
    law = vp.Uniform(-np.pi, np.pi)
    problem = vp.Problem(
        Constant(ishigami), {"a": law, "b": law, "c": law}, jnp.linspace(0.0, 1.0, 2)
    )
    s = vp.megpc(problem, 8, elements=2).sobol()
    v = 49 / 8 + 0.1 * np.pi**4 / 5 + 0.01 * np.pi**8 / 18 + 0.5
    s1 = 0.5 * (1 + 0.1 * np.pi**4 / 5) ** 2 / v
    s2 = 49 / 8 / v
    s13 = 0.01 * np.pi**8 * (1 / 18 - 1 / 50) / v
    expected = {
        "first": {"a": s1, "b": s2, "c": 0.0},
        "total": {"a": s1 + s13, "b": s2, "c": s13},
    }
    for kind, values in expected.items():
        for name, value in values.items():
            got = float(getattr(s, kind)[name][0, 0])
            assert got == pytest.approx(value, abs=1e-3), (kind, name)
    assert float(s.second["a", "c"][0, 0]) == pytest.approx(s13, abs=1e-3)
    assert abs(float(s.second["a", "b"][0, 0])) < 1e-3


def test_adaptive_progress_bar(capsys):
    split = vp.AdaptiveSplitting(1e-2, 0.5, check_every=5)
    vp.megpc(ADAPT, 2, split, progress=True)
    err = capsys.readouterr().err
    assert "megpc [" in err and "100%" in err and "t = 5" in err


def test_gamma_input():
    """k ~ Gamma(3, 0.5): E[exp(-k t)] = (1 + theta t)^-3 and the second moment
    (1 + 2 theta t)^-3 (the Laplace transform). Elements carry the Gamma's
    conditional law, one element is Laguerre gPC."""
    problem = vp.Problem(Decay(), {"k": vp.Gamma(3.0, 0.5)}, TS, TIGHT)
    m1, m2 = (1 + 0.5 * T[1:]) ** -3.0, (1 + 1.0 * T[1:]) ** -3.0
    errors = []
    for n in (1, 2, 4, 8):
        me = vp.megpc(problem, 3, elements=n)
        errors.append(
            (
                np.max(np.abs(me.mean[1:, 0] - m1) / m1),
                np.max(np.abs(me.var[1:, 0] - (m2 - m1**2)) / (m2 - m1**2)),
            )
        )
        if n == 1:
            # The element's law is discretised by 96 Gauss-Legendre points over
            # [0, 40] (the Gamma cut at 1e-14): measured 3e-8 from Laguerre.
            pc = vp.gpc(problem, order=3)
            np.testing.assert_allclose(me.mean, pc.mean, rtol=1e-6)
    errors = np.array(errors)
    # exp(-2.5 x) against x ~ Gamma(3) at t = 5 is far from cubic: measured mean
    # errors 0.36, 0.18, 0.041, 0.0089 and variance errors 0.65, 0.55, 0.19,
    # 0.053 for N = 1, 2, 4, 8 (about N^-2 once N >= 2).
    assert np.all(np.diff(errors, axis=0) < 0)
    assert errors[-1, 0] < 0.015 and errors[-1, 1] < 0.08


@pytest.mark.parametrize("layout", ["stacked", "vmap"])
def test_adaptive_failed_node_is_named(layout):
    # Nodes above k = 0.5 blow up before t = 2, inside the window that holds
    # 1 / k: the error names the element, node, window and parameter value.
    problem = vp.Problem(
        BlowUp(),
        {"k": vp.Uniform(0.2, 0.8)},
        jnp.linspace(0.0, 2.0, 21),
        vp.Integrator(layout=layout, max_steps=2000),
    )
    with pytest.raises(
        vp.SolveError,
        match=r"element \d+ node \d+ \(window t = [\d.]+ to [\d.]+\) \(k=0\.[5-8]",
    ):
        vp.megpc(problem, 2, vp.AdaptiveSplitting(check_every=2))


class _Swing(vp.AbstractModel):
    """A damped oscillator of stiffness `k`: a model of this test's own, so that
    its window loop is traced with the test's failing solve."""

    k: float | jax.Array = 1.0

    def vector_field(self, t, y):
        return jnp.stack([y[1], -self.k * y[0] - 0.2 * y[1]])

    def initial_state(self):
        return jnp.array([1.0, 0.0])


def test_adaptive_stacked_window_failure_goes_on_member_by_member(monkeypatch):
    """A stacked window that fails is solved again member by member from its
    start (with a warning), and the run goes on in that layout. The failed
    attempt wrote NaN into the window's history: the second solve writes over
    it, so the result is the member-by-member run's, to the integrator's
    tolerance (the windows before it were stacked)."""
    from vehpc._megpc import _adaptive

    ts = jnp.linspace(0.0, 4.0, 41)
    tight = vp.Integrator(rtol=1e-10, atol=1e-12)
    laws = {"k": vp.Uniform(0.5, 4.0)}
    split = vp.AdaptiveSplitting(1e-4, 0.5, check_every=5)
    fail_at = float(ts[20])
    solve, failed = _adaptive.trajectories, []

    def failing(model, names, columns, window, integrator, y0, **kwargs):
        ys, solved, stats = solve(
            model, names, columns, window, integrator, y0, **kwargs
        )
        if integrator.layout == "stacked":
            failed.append(True)  # at trace time
            bad = window[0] == fail_at
            ys, solved = jnp.where(bad, jnp.nan, ys), solved & ~bad
        return ys, solved, stats

    monkeypatch.setattr(_adaptive, "trajectories", failing)
    problem = vp.Problem(_Swing(), laws, ts, tight)
    with pytest.warns(RuntimeWarning, match="stacked ensemble solve failed"):
        fell = vp.megpc(problem, 2, split)
    member = dataclasses.replace(tight, layout="vmap")
    alone = vp.megpc(vp.Problem(_Swing(), laws, ts, member), 2, split)
    assert failed and len(alone.elements) > 2
    np.testing.assert_array_equal(fell.n_elements, alone.n_elements)
    # Integrator rtol 1e-10: measured 7e-12 (mean) and 1e-11 (std) of the peak.
    for stat in ("mean", "std"):
        a, b = np.asarray(getattr(fell, stat)), np.asarray(getattr(alone, stat))
        assert np.all(np.isfinite(a))
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max()


def test_boxes_are_elements():
    from vehpc._megpc._element import boxes

    low, high = np.array([[0.0, 0.5], [0.5, 0.5]]), np.array([[0.5, 1.0], [1.0, 1.0]])
    made = boxes(low, high)
    assert all(
        eqx.tree_equal(e, vp.Element(lo, hi))
        for e, lo, hi in zip(made, low, high, strict=True)
    )
    assert [e.probability for e in made] == [0.25, 0.25]
    with pytest.raises(ValueError, match="low < high"):
        boxes(low, high[::-1] - 0.5)


def test_elements_keep_their_bounds_when_the_callers_array_changes():
    """An `Element` holds a read-only copy of its bounds: a tiling built from one
    reused buffer stays a tiling (before, every element shared the buffer)."""
    low, high = np.zeros(1), np.ones(1)
    elements = []
    for a, b in [(0.0, 0.25), (0.25, 1.0)]:
        low[0], high[0] = a, b
        elements.append(vp.Element(low, high))
    assert [(e.low[0], e.high[0]) for e in elements] == [(0.0, 0.25), (0.25, 1.0)]
    with pytest.raises(ValueError, match="read-only"):
        elements[0].low[0] = 0.5
    me = vp.megpc(UNIFORM, 2, elements=elements)
    np.testing.assert_allclose(me.probabilities, [0.25, 0.75])


def test_megpc_qoi_of_a_value_is_the_trajectory_expansion():
    """`qoi=Value(0, t)` at an output time: each element's QoI at its ECM nodes
    is its trajectory there, so the expansion and its moments equal the
    trajectory expansion's at t (to rounding)."""
    me = _uniform_run(3, "ecm", 4)
    at = vp.megpc(UNIFORM, 3, elements=4, qoi=vp.qoi.Value(0, float(T[6])))
    assert at.mean.shape == (1, 1) and at.ts.shape == (1,)
    np.testing.assert_allclose(at.mean[0, 0], me.mean[6, 0], rtol=1e-12)
    np.testing.assert_allclose(at.var[0, 0], me.var[6, 0], rtol=1e-10)


def test_megpc_qoi_on_one_element_is_gpc_of_the_qoi():
    """One element of a uniform input is Legendre gPC, whose `qoi=` computes the
    QoI inside the solve from the nodes' own trajectories: the same expansion
    of a nonlinear QoI (an RMS over a window)."""
    qoi = vp.qoi.RMS(0, start=1.0) * vp.qoi.Peak(0, start=2.0)
    me = vp.megpc(UNIFORM, 3, elements=1, qoi=qoi)
    pc = vp.gpc(UNIFORM, 3, qoi=qoi)
    np.testing.assert_allclose(
        me.coefficients[0, :, 0, 0], pc.coefficients[:, 0, 0], rtol=1e-9, atol=1e-12
    )


def test_adaptive_megpc_of_a_qoi():
    """Adaptive splitting on the trajectories, then the QoI y(5) expanded per
    element: E[exp(-5 k)], k ~ U(-1, 1), is sinh(5) / 5 (measured: 2.2e-5 off
    on 128 elements), and the same as the trajectory expansion's mean there."""
    problem = vp.Problem(
        Decay(), {"k": vp.Uniform(-1.0, 1.0)}, jnp.linspace(0.0, 5.0, 51), TIGHT
    )
    split = vp.AdaptiveSplitting(theta1=1e-4)
    me = vp.megpc(problem, 2, split, qoi=vp.qoi.Value(0, 5.0))
    trajectories = vp.megpc(problem, 2, split)
    assert len(me.elements) == len(trajectories.elements) > 1
    np.testing.assert_allclose(me.mean[0, 0], trajectories.mean[-1, 0], rtol=1e-12)
    assert float(me.mean[0, 0]) == pytest.approx(np.sinh(5.0) / 5.0, rel=1e-4)


@pytest.mark.slow
def test_megpc_dgsm_of_decay_in_closed_form():
    """y = y0 exp(-k t), y0 ~ U(1, 2), k ~ U(0.5, 1.5), order 4: E[(dy/dk)^2] =
    E[y0^2] t^2 E[exp(-2 k t)] and E[(dy/dy0)^2] = E[exp(-2 k t)]. The
    derivative of an element's interpolant errs as h^p: measured 2.9e-4 and
    1.2e-4 on 3 x 2 elements, 16x less (2.6e-5, 7.7e-6) on 6 x 4. One
    element equals GPCResult.dgsm."""
    ts = jnp.linspace(0.0, 2.0, 11)
    laws = {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(0.5, 1.5)}
    problem = vp.Problem(Decay(), laws, ts, TIGHT)
    t = np.asarray(ts)[1:]
    m2 = (np.exp(-t) - np.exp(-3 * t)) / (2 * t)
    errors = []
    for elements in ((3, 2), (6, 4)):
        nu = vp.megpc(problem, 4, elements=elements).dgsm()
        errors.append(
            [
                np.abs(nu["y0"][1:, 0] / m2 - 1).max(),
                np.abs(nu["k"][1:, 0] / (7 / 3 * t**2 * m2) - 1).max(),
            ]
        )
    coarse, fine = np.asarray(errors)
    assert np.all(coarse < 5e-4) and np.all(fine < 5e-5)
    assert np.all(fine < coarse / 8)
    one, pc = vp.megpc(problem, 3).dgsm(), vp.gpc(problem, 3).dgsm()
    for name in laws:
        np.testing.assert_allclose(one[name], pc[name], rtol=1e-9, atol=1e-14)


def test_megpc_windowed_sobol_equals_gpc_on_one_element():
    """Aggregated over a time window: one element's indices equal
    `GPCResult.sobol(window=...)`'s on the same tensor Gauss rule (independent
    code: the coefficients' sums there, conditional variances over cells
    here), and on 3 x 2 elements they
    are the window's integrated shares of the closed form (as in
    `test_megpc_sobol_of_decay_in_closed_form`)."""
    ts = jnp.linspace(0.0, 2.0, 21)
    laws = {"y0": vp.Uniform(1.0, 2.0), "k": vp.Uniform(0.5, 1.5)}
    problem = vp.Problem(Decay(), laws, ts, TIGHT)
    window = (0.5, 1.5)
    one = vp.megpc(problem, 4, nodes="gauss").sobol(window=window)
    pc = vp.gpc(problem, 4, nodes="gauss").sobol(window=window)
    assert one.first["k"].shape == (1, 1)
    for name in laws:
        np.testing.assert_allclose(one.first[name], pc.first[name], atol=1e-10)
        np.testing.assert_allclose(one.total[name], pc.total[name], atol=1e-10)
    s = vp.megpc(problem, 4, elements=(3, 2)).sobol(window=window)
    t = np.asarray(ts)
    m1 = np.where(
        t > 0, (np.exp(-0.5 * t) - np.exp(-1.5 * t)) / np.maximum(t, 1e-300), 1.0
    )
    m2 = np.where(t > 0, (np.exp(-t) - np.exp(-3 * t)) / np.maximum(2 * t, 1e-300), 1.0)
    w = vp._statistics.window_weights(t, window)
    v_k = np.sum(w * 2.25 * (m2 - m1**2))
    var = np.sum(w * ((7 / 3) * m2 - (1.5 * m1) ** 2))
    assert float(s.first["k"][0, 0]) == pytest.approx(v_k / var, abs=2e-5)


@pytest.mark.parametrize("restart", ["project", "deferred"])
@pytest.mark.parametrize("capped", [False, True])
def test_adaptive_groups_from_threads_give_the_same_bits(monkeypatch, restart, capped):
    """The groups of a run that outgrew its capacity advance from several
    threads at once: the same elements in the same order, coefficients, counts
    and member-steps, bit for bit, as one group after the other. Where
    `max_elements` holds a split back (`capped`), the run is made again one
    group after the other, with one warning."""
    from vehpc._megpc import _adaptive

    # Capped at 24 elements in slots of 8: the first groups run at once (16
    # slots), the hold comes later.
    monkeypatch.setattr(_adaptive, "_MIN_CAPACITY", 8 if capped else 16)
    monkeypatch.setattr(_adaptive, "cores", lambda: 2)
    most = 24 if capped else 256
    split = vp.AdaptiveSplitting(1e-3, 0.5, 0.5, 4, max_elements=most, restart=restart)
    seen = set()
    advance = _adaptive._advance_group

    def recording(*args):
        seen.add(threading.get_ident())
        return advance(*args)

    monkeypatch.setattr(_adaptive, "_advance_group", recording)
    monkeypatch.setattr(_adaptive, "_THREADS", False)
    with warnings.catch_warnings(record=True) as said_one:
        warnings.simplefilter("always")
        one = vp.megpc(GROWING, 2, split)
    assert seen == {threading.get_ident()}
    monkeypatch.setattr(_adaptive, "_THREADS", True)
    seen.clear()
    with warnings.catch_warnings(record=True) as said_many:
        warnings.simplefilter("always")
        many = vp.megpc(GROWING, 2, split)
    assert len(seen) > 1 and len(one.elements) > 16 - 8 * capped
    assert [str(w.message) for w in said_many] == [str(w.message) for w in said_one]
    assert len(said_one) == capped and len(one.elements) <= most
    assert [e.low.tolist() for e in many.elements] == [
        e.low.tolist() for e in one.elements
    ]
    for name in ("coefficients", "n_elements", "split_times", "nodes", "born"):
        np.testing.assert_array_equal(getattr(many, name), getattr(one, name))
    assert many.member_steps == one.member_steps
