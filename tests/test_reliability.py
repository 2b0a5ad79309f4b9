"""Failure probabilities against closed forms and an independent Monte Carlo."""

import collections
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import BlowUp, Decay
from scipy.stats import norm

import vehpc as vp
from vehpc import qoi

STANDARD = {"a": vp.Normal(0.0, 1.0), "b": vp.Normal(0.0, 1.0)}
# How often each compiled function was traced in this process.
TRACES: collections.Counter = collections.Counter()
jax.monitoring.register_event_duration_secs_listener(
    lambda event, seconds, fun_name="", **kw: (
        TRACES.update([fun_name])
        if event == "/jax/core/compile/jaxpr_trace_duration"
        else None
    )
)


def _linear(beta):
    """q = (a + b) / sqrt 2 > beta: P = Phi(-beta), the design point beta (1, 1)
    / sqrt 2."""
    return vp.Event(lambda x: (x["a"] + x["b"]) / math.sqrt(2.0), STANDARD, beta)


@pytest.mark.parametrize("beta", [3.0, 4.0])
def test_form_is_exact_on_a_linear_limit_state(beta):
    result = vp.form(_linear(beta))
    assert result.converged
    assert abs(float(result.beta) - beta) < 1e-8
    np.testing.assert_allclose(result.design_point, [beta / 2**0.5] * 2, atol=1e-8)
    np.testing.assert_allclose(result.alpha, [2**-0.5] * 2, atol=1e-12)
    assert float(result.probability) == pytest.approx(norm.sf(beta), rel=1e-10)
    assert float(result.inputs["a"]) == pytest.approx(beta / 2**0.5, abs=1e-8)


def test_form_through_the_copula():
    # Correlated standard normals: a + b ~ N(0, 2 + 2 rho), so P(a + b > c) =
    # Phi(-c / sqrt(2 + 2 rho)); the boundary stays a hyperplane in u.
    rho, c = 0.6, 4.0
    copula = vp.GaussianCopula([[1.0, rho], [rho, 1.0]])
    event = vp.Event(lambda x: x["a"] + x["b"], STANDARD, c, dependence=copula)
    result = vp.form(event)
    assert float(result.beta) == pytest.approx(c / math.sqrt(2 + 2 * rho), abs=1e-8)


def test_form_through_the_ode_solve():
    # y(2) = y0 exp(-2 k), k ~ N(1, 0.2), y0 ~ LogNormal(0, 0.1): ln y(2) is
    # normal, so {y(2) > limit} is a half-space of u and FORM is exact up to
    # the solver's tolerance.
    problem = vp.Problem(
        Decay(),
        {"k": vp.Normal(1.0, 0.2), "y0": vp.LogNormal(0.0, 0.1)},
        jnp.linspace(0.0, 2.0, 21),
        vp.Integrator(rtol=1e-10, atol=1e-12),
    )
    limit = 0.3
    beta = (math.log(limit) + 2.0) / math.sqrt(0.1**2 + 0.4**2)
    event = vp.Event(problem, qoi.Value(0, 2.0), limit)
    result = vp.form(event, tol=1e-7)
    assert float(result.beta) == pytest.approx(beta, abs=1e-7)
    # The design point's inputs make y(2) = limit.
    k, y0 = float(result.inputs["k"]), float(result.inputs["y0"])
    assert y0 * math.exp(-2 * k) == pytest.approx(limit, rel=1e-7)
    # Importance sampling around it: unbiased, a c.o.v. well below sampling's.
    checked = vp.importance_sampling(event, result, key=jax.random.key(3), n=2000)
    assert checked.cov < 0.05
    assert abs(checked.probability / norm.sf(beta) - 1) < 3 * checked.cov


def test_form_of_a_model_changed_by_tree_at_compiles_nothing_new():
    """FORM again after `eqx.tree_at` sets the model's `y0` (no uncertain
    input) to another Python float: the compiled limit state and gradient
    are not traced again, and beta is the new model's. y(2) = y0 exp(-2 k) > limit
    with k ~ N(1, 0.2) is k < ln(y0 / limit) / 2, a half-line of u, so FORM is
    exact up to the solver's tolerance: beta = (1 - ln(y0 / limit) / 2) / 0.2."""
    problem = vp.Problem(
        Decay(),
        {"k": vp.Normal(1.0, 0.2)},
        jnp.linspace(0.0, 2.0, 21),
        vp.Integrator(rtol=1e-10, atol=1e-12),
    )
    limit = 0.3

    def beta(q):
        return vp.form(vp.Event(q, qoi.Value(0, 2.0), limit), tol=1e-7).beta

    first = beta(problem)
    traces = TRACES["_value_and_gradient"]
    assert traces > 0
    second = beta(eqx.tree_at(lambda q: q.model.y0, problem, 1.5))
    assert TRACES["_value_and_gradient"] == traces
    for b, y0 in ((first, 1.0), (second, 1.5)):
        exact = (1.0 - math.log(y0 / limit) / 2.0) / 0.2
        assert float(b) == pytest.approx(exact, abs=1e-7)


def test_failed_solve_in_form_is_named():
    # FORM walks from k = 0.3 towards larger y(2), hence larger k; past k = 0.5
    # the solve cannot reach t = 2. Its compiled limit state returns the flags
    # and the host names the point.
    problem = vp.Problem(
        BlowUp(),
        {"k": vp.Normal(0.3, 0.05)},
        jnp.linspace(0.0, 2.0, 5),
        vp.Integrator(max_steps=500),
    )
    event = vp.Event(problem, qoi.Value(0, 2.0), 1e6)
    named = r"1 of 1 members: limit-state point 0 \(k=[0-9.e+]+\)"
    with pytest.raises(vp.SolveError, match=named):
        vp.form(event)


@pytest.mark.parametrize("beta", [3.0, 4.0])
def test_subset_simulation_within_its_reported_cov(beta):
    """Forty independent runs: their spread matches the reported c.o.v. (a
    lower bound by construction, Au & Beck 2001), two thirds of them lie
    within one reported c.o.v. of Phi(-beta), and their mean within three of
    its standard errors (subset simulation's bias is O(1/n))."""
    event = _linear(beta)
    runs = [
        vp.subset_simulation(event, key=jax.random.key(k), n=1000) for k in range(40)
    ]
    p = np.array([r.probability for r in runs])
    cov = np.array([r.cov for r in runs])
    exact = norm.sf(beta)
    spread = p.std(ddof=1) / exact
    assert 0.7 < spread / np.median(cov) < 1.6
    assert np.mean(np.abs(p / exact - 1) <= cov) >= 0.5
    assert abs(p.mean() / exact - 1) < 3 * spread / math.sqrt(len(p)) + 0.01
    levels = math.ceil(-math.log10(exact))  # p0 = 0.1 a level
    assert {len(r.thresholds) for r in runs} <= {levels - 1, levels}
    assert all(r.evaluations == 1000 + 900 * len(r.thresholds) for r in runs)


@pytest.mark.parametrize("beta", [3.0, 4.0])
def test_importance_sampling_at_the_design_point(beta):
    event = _linear(beta)
    result = vp.importance_sampling(
        event, vp.form(event), key=jax.random.key(1), n=10_000
    )
    assert result.cov < 0.03
    assert abs(result.probability / norm.sf(beta) - 1) < 3 * result.cov


def test_monte_carlo_probability():
    result = vp.monte_carlo_probability(_linear(2.0), key=jax.random.key(0), n=50_000)
    assert result.cov == pytest.approx(
        math.sqrt((1 - result.probability) / (50_000 * result.probability))
    )
    assert abs(result.probability / norm.sf(2.0) - 1) < 3 * result.cov


def _four_branch(x):
    """The four-branch series system (Waarts 2000) with k = 7."""
    a, b = x["a"], x["b"]
    s, d = (a + b) / math.sqrt(2.0), a - b
    g = jnp.minimum(
        jnp.minimum(3 + 0.1 * d**2 - s, 3 + 0.1 * d**2 + s),
        jnp.minimum(d + 7 / math.sqrt(2.0), -d + 7 / math.sqrt(2.0)),
    )
    return -g  # failure is g <= 0, i.e. q = -g > 0


def test_four_branch_series_system():
    event = vp.Event(_four_branch, STANDARD, 0.0)
    # The reference: 4 x 10^6 direct samples in numpy.
    rng = np.random.default_rng(7)
    u = rng.standard_normal((4_000_000, 2))
    fails = np.asarray(_four_branch({"a": u[:, 0], "b": u[:, 1]})) > 0
    reference = fails.mean()
    reference_cov = math.sqrt((1 - reference) / (fails.size * reference))
    sus = vp.subset_simulation(event, key=jax.random.key(5), n=2000)
    tolerance = 3 * math.hypot(sus.cov, reference_cov)
    assert abs(sus.probability / reference - 1) < tolerance
    # FORM finds one branch's design point, (3, 3) / sqrt 2 with beta = 3
    # (branch 1 is at least 3 - s, with equality on the diagonal): it misses
    # the other three branches, so Phi(-3) understates the probability.
    result = vp.form(event, start=[0.1, 0.2])
    assert float(result.beta) == pytest.approx(3.0, abs=1e-8)
    assert float(result.probability) < 0.7 * reference


def test_form_at_a_vanishing_gradient_and_unconverged():
    event = vp.Event(_four_branch, STANDARD, 0.0)
    # At the origin branches 1 and 2 tie with opposite gradients.
    with pytest.raises(FloatingPointError, match="gradient vanishes"):
        vp.form(event)
    curved = vp.Event(lambda x: x["a"] + 0.3 * x["b"] ** 2, STANDARD, 3.0)
    with pytest.raises(RuntimeError, match="did not converge in 1 iterations"):
        vp.form(curved, max_iterations=1)


def test_bad_arguments_are_named():
    event = _linear(3.0)
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="`p0`"):
        vp.subset_simulation(event, key=key, p0=0.3)
    with pytest.raises(ValueError, match="multiple of 1 / p0 = 10"):
        vp.subset_simulation(event, key=key, n=1005)
    with pytest.raises(ValueError, match="`rho`"):
        vp.subset_simulation(event, key=key, rho=1.0)
    with pytest.raises(RuntimeError, match="did not reach the failure domain in 1"):
        vp.subset_simulation(_linear(4.0), key=key, max_levels=1)
    with pytest.raises(ValueError, match=r"`center` must have shape \(2,\)"):
        vp.importance_sampling(event, [0.0], key=key)
    with pytest.raises(TypeError, match="`event` must be a vehpc.Event"):
        vp.form(lambda u: u)
    with pytest.raises(ValueError, match="`limit` must be a scalar"):
        vp.Event(lambda x: x["a"], STANDARD, jnp.ones(2))
    with pytest.raises(TypeError, match=r"uncertain\['a'\] must be a vehpc"):
        vp.Event(lambda x: x["a"], {"a": 1.0}, 0.0)
    wrong = vp.Event(lambda x: jnp.stack([x["a"], x["b"]]), STANDARD, 0.0)
    with pytest.raises(ValueError, match="must return shape"):
        vp.monte_carlo_probability(wrong, key=key, n=10)
    nan = vp.Event(lambda x: jnp.where(x["a"] > 1.0, jnp.nan, x["a"]), STANDARD, 0.0)
    with pytest.raises(FloatingPointError, match="not finite at .* inputs"):
        vp.monte_carlo_probability(nan, key=key, n=100)


def _decay_event(beta):
    """{y(2) > limit} for y(2) = y0 exp(-2 k), k ~ N(1, 0.2), y0 ~ LogNormal(0,
    0.1): a half-space of u at distance `beta`."""
    problem = vp.Problem(
        Decay(),
        {"k": vp.Normal(1.0, 0.2), "y0": vp.LogNormal(0.0, 0.1)},
        jnp.linspace(0.0, 2.0, 21),
        vp.Integrator(rtol=1e-10, atol=1e-12),
    )
    limit = math.exp(-2.0 + beta * math.sqrt(0.1**2 + 0.4**2))
    return problem, vp.Event(problem, qoi.Value(0, 2.0), limit)


def test_probabilities_from_surrogates():
    """At beta = 3, 2^20 scrambled Sobol points of a gPC (order 6, ECM) or
    MEgPC (order 3, 4 x 4 elements) surrogate: within 1% of Phi(-3). FORM on
    the gPC surrogate finds beta within 5e-4 (at order 6 the interpolant's
    error 3 sigma out, where the design point is, moves the boundary by about
    1e-4 sigma)."""
    problem, event = _decay_event(3.0)
    pc = vp.gpc(problem, 6)
    on_pc = event.with_surrogate(pc)
    sampled = vp.monte_carlo_probability(
        on_pc, key=jax.random.key(0), n=2**20, sampler="sobol"
    )
    assert abs(sampled.probability / norm.sf(3.0) - 1) < 0.01
    assert float(vp.form(on_pc).beta) == pytest.approx(3.0, abs=5e-4)
    megpc = vp.megpc(problem, 3, elements=(4, 4))
    on_megpc = event.with_surrogate(megpc)
    sampled = vp.monte_carlo_probability(
        on_megpc, key=jax.random.key(0), n=2**20, sampler="sobol"
    )
    assert abs(sampled.probability / norm.sf(3.0) - 1) < 0.01
    with pytest.raises(ValueError, match="expand the event's own problem"):
        other = vp.Problem(Decay(), {"k": vp.Normal(1.0, 0.2)}, problem.ts)
        event.with_surrogate(vp.gpc(other, 2))
    with pytest.raises(ValueError, match="function of the inputs"):
        _linear(3.0).with_surrogate(pc)
    with pytest.raises(TypeError, match="GPCResult or vehpc.MEgPCResult"):
        event.with_surrogate(problem)


def test_expansion_of_a_qoi():
    """`gpc(..., qoi=)` expands the scalar itself: for the state at the last
    time its coefficients are those of the trajectories' expansion there, its
    mean E[y0] E[exp(-2 k)] = exp(0.005) exp(-2 + 0.08) in closed form, and
    FORM on it finds the event's beta."""
    problem, event = _decay_event(3.0)
    pc = vp.gpc(problem, 6, qoi=event.qoi)
    full = vp.gpc(problem, 6)
    assert pc.mean.shape == (1, 1) and pc.ts.shape == (1,)
    np.testing.assert_allclose(
        pc.coefficients[:, 0, 0], full.coefficients[:, -1, 0], rtol=1e-12, atol=1e-15
    )
    # ECM interpolates: the degree-7 terms alias into the mean (~5e-7 here).
    assert float(pc.mean[0, 0]) == pytest.approx(math.exp(0.005 - 1.92), rel=2e-6)
    assert set(pc.sobol().first) == {"k", "y0"}
    on_pc = event.with_surrogate(pc)
    assert float(vp.form(on_pc).beta) == pytest.approx(3.0, abs=5e-4)
    other = vp.gpc(problem, 2, qoi=qoi.Peak(0))
    with pytest.raises(ValueError, match="not the event's"):
        event.with_surrogate(other)
    with pytest.raises(ValueError, match="`output` must be below the 1 states"):
        vp.gpc(problem, 2, qoi=qoi.Peak(3))


def test_subset_simulation_at_one_in_a_million():
    """beta = 4.75, P = 1.02e-6: six levels of p0 = 0.1."""
    result = vp.subset_simulation(_linear(4.75), key=jax.random.key(11), n=2000)
    assert len(result.thresholds) in (5, 6)  # P is just above 0.1^6
    assert abs(result.probability / norm.sf(4.75) - 1) < 3 * result.cov
    assert result.cov < 0.5


def test_gradient_of_beta():
    """d beta / d theta = (dg / d theta) / |grad_u g| at the design point. The
    linear case: beta = limit - mu / sqrt 2 for a ~ N(mu, 1). Through the ODE:
    beta = (ln limit + 2 mu_k - mu_y0) / s, and central differences of FORM
    run again at the moved limit."""

    def event_at(mu, limit):
        laws = {"a": vp.Normal(mu, 1.0), "b": vp.Normal(0.0, 1.0)}
        return vp.Event(lambda x: (x["a"] + x["b"]) / math.sqrt(2.0), laws, limit)

    event = event_at(0.5, 3.0)
    result = vp.form(event)
    assert float(vp.reliability_index(event, result)) == float(result.beta)
    grad = jax.grad(lambda e: vp.reliability_index(e, result))(event)
    assert float(grad.limit) == pytest.approx(1.0, abs=1e-12)
    assert float(grad.distributions[0].mu) == pytest.approx(-(2**-0.5), abs=1e-12)

    problem, event = _decay_event(3.0)
    result = vp.form(event, tol=1e-8)
    s = math.sqrt(0.1**2 + 0.4**2)
    limit = float(event.limit)
    grad = jax.grad(lambda e: vp.reliability_index(e, result))(event)
    assert float(grad.limit) == pytest.approx(1 / (limit * s), rel=1e-8)
    assert float(grad.problem.distributions[0].mu) == pytest.approx(2 / s, rel=1e-7)
    h = 1e-4
    moved = [
        float(vp.form(eqx.tree_at(lambda e: e.limit, event, limit + d), tol=1e-10).beta)
        for d in (h, -h)
    ]
    assert float(grad.limit) == pytest.approx((moved[0] - moved[1]) / (2 * h), rel=1e-6)
