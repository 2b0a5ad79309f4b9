"""Gradients of output statistics through the solvers, against finite differences.

Every derivative is compared with a central difference of the same statistic,
computed with the same code path in float64. The solver runs at rtol 1e-10,
atol 1e-12, so the statistic carries a solver error of order 1e-10 relative
that is not smooth in the parameters (the shared adaptive step of the stacked
layout changes its sequence of accepted steps with them). With a relative step
`h = 1e-4` that noise contributes about 1e-10 / 1e-4 = 1e-6 of the derivative's
scale, and the truncation error of the central difference `h^2 f''' / 6` is of
order 1e-8 relative: hence `rtol = 1e-5` on the gradients, with an `atol` of
1e-6 of the largest entry for entries that are nearly zero.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import quarter_car_rhs, scipy_solve

import vehpc as vp
from vehpc.studies import nominal_objective, ride_problem, robust_objective

TS = jnp.linspace(0.0, 2.0, 21)
TIGHT = vp.Integrator(rtol=1e-10, atol=1e-12)
# c, ms, mu, road amplitude, ku mean, ku half-width.
THETA = np.array([600.0, 20.0, 40.0, 0.1, 2000.0, 200.0])
NAMES = ("c", "ms", "mu", "amplitude", "ku mean", "ku half-width")
H = 1e-4 * np.abs(THETA)
RTOL = 1e-5


def build(theta, integrator=TIGHT, ku=vp.Uniform):
    c, ms, mu, amplitude, ku_mean, ku_half = (theta[i] for i in range(6))
    car = vp.models.QuarterCar(
        road=vp.models.SineRoad(amplitude=amplitude, period=1.0), c=c, ms=ms, mu=mu
    )
    if ku is vp.Uniform:
        law = vp.Uniform(ku_mean - ku_half, ku_mean + ku_half)
    else:  # Normal with the uniform's standard deviation
        law = vp.Normal(ku_mean, ku_half / np.sqrt(3.0))
    return vp.Problem(car, {"ks": vp.Uniform(360.0, 440.0), "ku": law}, TS, integrator)


def statistics(result):
    """A few statistics of x1 and x2 at t = 1, 1.5, 2 (one vector)."""
    return jnp.stack([result.std[10, 0], result.mean[15, 2], result.std[20, 2]])


def central_jacobian(f, theta, h=H):
    cols = []
    for i in range(len(theta)):
        up, down = theta.copy(), theta.copy()
        up[i] += h[i]
        down[i] -= h[i]
        cols.append((np.asarray(f(up)) - np.asarray(f(down))) / (2 * h[i]))
    return np.stack(cols, axis=-1)


def check(grad, fd, rtol=RTOL):
    grad, fd = np.asarray(grad), np.asarray(fd)
    assert np.all(np.isfinite(grad)), grad
    # No silent zeros: every parameter moves every statistic here.
    assert np.all(grad != 0.0), grad
    scale = 1e-6 * np.max(np.abs(fd), axis=-1, keepdims=True)
    err = np.abs(grad - fd)
    assert np.all(err <= rtol * np.abs(fd) + scale), (grad, fd, err / np.abs(fd))


def gpc_stats(theta):
    return statistics(vp.gpc(build(theta), order=3))


def mc_stats(theta):
    result = vp.monte_carlo(build(theta), n=12, sampler="lhs", key=jax.random.key(3))
    return statistics(result)


ELEMENTS = vp.megpc(build(THETA), order=2, elements=(1, 2)).elements


def megpc_stats(theta):
    return statistics(vp.megpc(build(theta), order=2, elements=ELEMENTS))


@pytest.mark.slow
def test_gpc_jacrev_matches_finite_differences():
    jac = jax.jacrev(gpc_stats)(jnp.asarray(THETA))
    check(jac, central_jacobian(gpc_stats, THETA))


@pytest.mark.slow
@pytest.mark.parametrize("stats", [mc_stats, megpc_stats], ids=["monte_carlo", "megpc"])
def test_grad_matches_finite_differences(stats):
    def f(theta):
        return jnp.sum(stats(theta))

    grad = jax.grad(f)(jnp.asarray(THETA))
    check(grad, central_jacobian(f, THETA))


def test_jacfwd_with_forward_mode_adjoint():
    """Forward mode needs `ForwardMode` (or `DirectAdjoint`); it gives the same
    Jacobian as reverse mode up to rounding."""
    forward = eqx.tree_at(lambda i: i.adjoint, TIGHT, diffrax.ForwardMode())

    def f(theta):
        return statistics(vp.gpc(build(theta, forward), order=3))

    jac = jax.jacfwd(f)(jnp.asarray(THETA))
    np.testing.assert_allclose(
        jac, jax.jacrev(gpc_stats)(jnp.asarray(THETA)), rtol=1e-9, atol=0
    )


@pytest.mark.slow
def test_sobol_index_gradient():
    """Sobol indices of c and ku (ks barely matters at Table 2's values, so its
    indices are ~1e-9 and their derivatives lost in the solver's noise)."""

    def indices(theta):
        q = build(theta)
        q = vp.Problem(
            q.model,
            {"c": vp.Uniform(500.0, 700.0), "ku": q.distributions[1]},
            TS,
            TIGHT,
        )
        s = vp.gpc(q, order=3).sobol()
        return jnp.stack([s.first["c"][10, 0], s.total["ku"][20, 2]])

    # c is uncertain here, so its entry of theta is unused: check the others.
    jac = jax.jacrev(indices)(jnp.asarray(THETA))[:, 1:]
    check(jac, central_jacobian(indices, THETA)[:, 1:])


@pytest.mark.slow
def test_normal_parameters_gradient():
    """Mean and std of a normal input (Hermite chaos)."""

    def f(theta):
        return jnp.sum(statistics(vp.gpc(build(theta, ku=vp.Normal), order=3)))

    idx = [4, 5]
    full = lambda sub: f(jnp.asarray(THETA).at[jnp.asarray(idx)].set(sub))  # noqa: E731
    grad = jax.grad(full)(jnp.asarray(THETA[idx]))
    check(grad, central_jacobian(full, THETA[idx].copy(), H[idx]))


def test_zero_variance_gradient_is_zero_not_nan():
    """At t = 0 the state is deterministic: std = 0, whose gradient must be 0
    (not NaN from sqrt at 0) for every method."""

    def at_zero(result):
        return result.std[0, 0] + result.var[0, 1]

    theta = jnp.asarray(THETA)
    for run in (
        lambda q: vp.gpc(q, order=3),
        lambda q: vp.monte_carlo(q, n=12, sampler="lhs", key=jax.random.key(3)),
        lambda q: vp.megpc(q, order=2, elements=ELEMENTS),
    ):
        grad = jax.grad(lambda t: at_zero(run(build(t))))(theta)  # noqa: B023
        np.testing.assert_array_equal(grad, np.zeros_like(THETA))


@pytest.mark.slow
def test_default_tolerances_gradient_agrees_loosely():
    """At the default rtol 1e-6 the statistics are piecewise smooth at the level
    of the solver error: a difference step of 1e-2 relative keeps the noise
    (~1e-6 / 1e-2 = 1e-4 relative) below the truncation error (~1e-4 h^2-term
    for this smooth response), so agreement to 1e-3 is expected, not better."""
    default = vp.Integrator()

    def f(theta):
        return jnp.sum(statistics(vp.gpc(build(theta, default), order=3)))

    grad = jax.grad(f)(jnp.asarray(THETA))
    check(grad, central_jacobian(f, THETA, 1e-2 * np.abs(THETA)), rtol=1e-3)


def test_backsolve_adjoint_needs_vmap_layout():
    with pytest.raises(ValueError, match="needs `layout='vmap'`"):
        vp.Integrator(adjoint=diffrax.BacksolveAdjoint())


@pytest.mark.slow
def test_backsolve_adjoint_with_vmap_layout():
    """The continuous adjoint solves a second ODE backwards, so its gradient is
    that of the exact solution up to the backward solve's error (~rtol 1e-10
    relative to the adjoint's scale), not the discrete one's: 1e-5 again."""
    backsolve = vp.Integrator(
        rtol=1e-10, atol=1e-12, adjoint=diffrax.BacksolveAdjoint(), layout="vmap"
    )

    def f(theta):
        return jnp.sum(statistics(vp.gpc(build(theta, backsolve), order=3)))

    check(jax.grad(f)(jnp.asarray(THETA)), central_jacobian(f, THETA))


# --- with_design and bad input ---------------------------------------------


def test_with_design_gradient():
    problem = build(THETA)

    def f(c, amplitude):
        q = vp.with_design(problem, {"c": c, "road.amplitude": amplitude})
        return vp.gpc(q, order=3).std[10, 0]

    grad = jax.grad(f, argnums=(0, 1))(600.0, 0.1)
    fd = central_jacobian(lambda t: f(t[0], t[1]), np.array([600.0, 0.1]), H[[0, 3]])
    check(np.asarray(grad), fd)


class WithStatic(vp.AbstractModel):
    k: float | jax.Array = 1.0
    n: int = eqx.field(default=2, static=True)
    count: int = 3

    def vector_field(self, t, y):
        return -self.k * y

    def initial_state(self):
        return jnp.ones(1)


@pytest.mark.parametrize(
    "name, match",
    [
        ("nope", "has no field 'nope'"),
        ("road.slope", "has no field 'slope'"),
        ("road", "must name a scalar field"),
        ("ks", "also an uncertain input"),
        ("c.x", "not a module"),
    ],
)
def test_with_design_rejects_bad_fields(name, match):
    with pytest.raises(ValueError, match=match):
        vp.with_design(build(THETA), {name: 1.0})


def test_with_design_rejects_static_and_integer_fields():
    problem = vp.Problem(WithStatic(), {"k": vp.Uniform(0.5, 1.5)}, TS)
    with pytest.raises(ValueError, match="static"):
        vp.with_design(problem, {"n": 3.0})
    with pytest.raises(ValueError, match="not a floating-point value"):
        vp.with_design(problem, {"count": 3.0})
    with pytest.raises(ValueError, match="non-empty mapping"):
        vp.with_design(problem, {})
    with pytest.raises(ValueError, match="must be a scalar"):
        vp.with_design(build(THETA), {"c": jnp.ones(2)})


def test_megpc_partition_errors_under_grad():
    """A partition that does not fit the problem is refused with a clear message
    before anything is compiled, also when called under `jax.grad`."""
    half = [vp.Element([0.0], [0.5]), vp.Element([0.5], [1.0])]
    gap = [vp.Element([0.0, 0.0], [1.0, 0.5]), vp.Element([0.0, 0.6], [1.0, 1.0])]
    overlap = [vp.Element([0.0, 0.0], [1.0, 0.6]), vp.Element([0.0, 0.5], [1.0, 1.0])]
    for elements, match in [
        (half, "elements\\[0\\] has 1 dimensions, the problem 2"),
        (gap, "sum to"),
        (overlap, "overlap"),
    ]:

        def f(c, elements=elements):
            q = vp.with_design(build(THETA), {"c": c})
            return vp.megpc(q, order=1, elements=elements).std[-1, 0]

        with pytest.raises(ValueError, match=match):
            jax.grad(f)(600.0)


# --- the design study's pieces ---------------------------------------------


def test_ride_cost_state_matches_scipy():
    """The fifth state integrates (x1''/g)^2 + ((x1 - x2)/0.1)^2: compare with
    the quarter car solved by scipy (DOP853, rtol 1e-11) and the integral taken
    by Simpson's rule on 2001 points (error ~ dt^4, far below 1e-6)."""
    problem = ride_problem(t1=2.0)
    ys = vp.solve_ensemble(
        eqx.tree_at(lambda q: q.integrator, problem, TIGHT),
        jnp.array([[420.0, 1900.0]]),
    )
    ts = np.linspace(0.0, 2.0, 2001)
    rhs = quarter_car_rhs(420.0, 1900.0, lambda t: 0.2)
    ref = scipy_solve(rhs, ts, np.zeros(4))
    a1 = np.array([rhs(t, y)[1] for t, y in zip(ts, ref, strict=True)])
    rate = (a1 / 9.81) ** 2 + ((ref[:, 0] - ref[:, 2]) / 0.1) ** 2
    from scipy.integrate import simpson

    np.testing.assert_allclose(ys[0, -1, 4], simpson(rate, x=ts), rtol=1e-6)
    np.testing.assert_allclose(ys[0, -1, :4], ref[-1], rtol=1e-7, atol=1e-10)


@pytest.mark.slow
def test_robust_objective_gradient():
    problem = eqx.tree_at(lambda q: q.integrator, ride_problem(t1=2.0), TIGHT)

    def f(c):
        return robust_objective(c, problem, lam=3.0)

    grad = jax.grad(f)(400.0)
    fd = (f(400.0 + 0.04) - f(400.0 - 0.04)) / 0.08
    check(grad, fd)


@pytest.mark.slow
def test_design_cli(tmp_path):
    """`vehpc design quarter-car`: each optimiser ends near the best point of a
    brute-force 41-point log grid of c (ratio 1.097 between points, so the grid's
    best is within a factor 1.049 of the true optimum; 6% allows for that and the
    optimiser's own error), and the robust optimum is softer."""
    from vehpc.studies.cli import main

    assert (
        main(["design", "quarter-car", "--out", str(tmp_path), "--samples", "50"]) == 0
    )
    report = (tmp_path / "report.md").read_text()
    assert (tmp_path / "design.png").stat().st_size > 0
    rows = [line.split("|") for line in report.splitlines()]
    c = {
        r[1].strip(): float(r[2])
        for r in rows
        if len(r) > 2 and r[1].strip() in ("deterministic", "robust")
    }
    problem = ride_problem()
    grid = np.geomspace(50.0, 2000.0, 41)
    det = grid[np.argmin([float(nominal_objective(x, problem)) for x in grid])]
    rob = grid[np.argmin([float(robust_objective(x, problem, 3.0)) for x in grid])]
    np.testing.assert_allclose(c["deterministic"], det, rtol=0.06)
    np.testing.assert_allclose(c["robust"], rob, rtol=0.06)
    assert c["robust"] < 0.97 * c["deterministic"]
