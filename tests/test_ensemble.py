"""The shared ensemble solve: layouts against scipy, failures, compile once."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import BlowUp, Decay, quarter_car_rhs, scipy_solve, sine_road

import vehpc as vp


def _quarter_car(layout="stacked"):
    return vp.Problem(
        vp.models.QuarterCar(road=vp.models.SineRoad(amplitude=0.1, period=1.0)),
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
        jnp.linspace(0.0, 3.0, 61),
        vp.Integrator(layout=layout),
    )


@pytest.mark.parametrize("layout", ["stacked", "vmap"])
def test_layouts_match_scipy(layout):
    problem = _quarter_car(layout)
    params = jnp.array([[360.0, 1800.0], [400.0, 2000.0], [440.0, 2200.0]])
    ys = vp.solve_ensemble(problem, params)
    ts = np.asarray(problem.ts)
    for (ks, ku), y in zip(np.asarray(params), np.asarray(ys), strict=True):
        ref = scipy_solve(quarter_car_rhs(ks, ku, sine_road(0.1, 1.0)), ts, [0.0] * 4)
        # rtol 1e-6 / atol 1e-9 per member: global error a few times the local.
        np.testing.assert_allclose(y, ref, rtol=1e-5, atol=1e-6)


def _time_and_weighted_sum(t, y, weights):
    """A `reduce`: the time it is called at, and a weighted sum over members."""
    return t, y @ weights


def _weighted_sum_of_trajectories(ys, weights):
    return jnp.einsum("b,bts->ts", weights, ys)


@pytest.mark.parametrize("layout", ["stacked", "vmap"])
def test_params_as_columns_and_reduce_at_each_time(layout):
    problem = _quarter_car(layout)
    params = jnp.array([[360.0, 1800.0], [400.0, 2000.0], [440.0, 2200.0]])
    ys = np.asarray(vp.solve_ensemble(problem, params))
    columns = (params[:, 0], params[:, 1])
    np.testing.assert_allclose(vp.solve_ensemble(problem, columns), ys, rtol=1e-13)
    weights = jnp.array([0.5, -1.0, 2.0])
    t, total = vp.solve_ensemble(
        problem, columns, reduce=_time_and_weighted_sum, reduce_args=weights
    )
    np.testing.assert_array_equal(t, problem.ts)
    expected = np.einsum("b,bts->ts", np.asarray(weights), ys)
    np.testing.assert_allclose(total, expected, rtol=1e-12, atol=1e-15)
    # Or once, on the stored trajectories.
    once = vp.solve_ensemble(
        problem,
        params,
        reduce=_weighted_sum_of_trajectories,
        reduce_args=weights,
        reduce_at_times=False,
    )
    np.testing.assert_allclose(once, expected, rtol=1e-12, atol=1e-15)


def test_integer_params_are_taken_as_floats():
    # Also under strict dtype promotion (see conftest): as an array or columns.
    problem = _quarter_car()
    ints = np.array([[360, 1800], [440, 2200]])
    ys = np.asarray(vp.solve_ensemble(problem, ints.astype(float)))
    np.testing.assert_array_equal(vp.solve_ensemble(problem, ints), ys)
    columns = (jnp.asarray(ints[:, 0]), jnp.asarray(ints[:, 1]))
    np.testing.assert_array_equal(vp.solve_ensemble(problem, columns), ys)


def test_params_of_the_wrong_shape_are_refused():
    problem = _quarter_car()
    with pytest.raises(ValueError, match=r"shape \(batch, 2\)"):
        vp.solve_ensemble(problem, jnp.ones((3, 3)))
    with pytest.raises(ValueError, match=r"shape \(batch, 2\)"):
        vp.solve_ensemble(problem, jnp.ones(3))
    with pytest.raises(ValueError, match="as columns"):
        vp.solve_ensemble(problem, (jnp.ones(3), jnp.ones(4)))
    with pytest.raises(ValueError, match="as columns"):
        vp.solve_ensemble(problem, (jnp.ones(3),))


@pytest.mark.parametrize("layout", ["stacked", "vmap"])
def test_failed_member_is_reported(layout):
    problem = vp.Problem(
        BlowUp(),
        {"k": vp.Uniform(0.1, 1.0)},
        jnp.linspace(0.0, 2.0, 5),
        vp.Integrator(layout=layout, max_steps=2000),
    )
    params = jnp.array([[0.1], [0.2], [0.9], [0.3]])  # only k = 0.9 blows up
    with pytest.raises(vp.SolveError, match=r"1 of 4 members: member 2 \(k=0\.9\)"):
        vp.solve_ensemble(problem, params)


def test_failed_collocation_node_and_sample_are_named():
    problem = vp.Problem(
        BlowUp(),
        {"k": vp.Uniform(0.2, 0.8)},
        jnp.linspace(0.0, 2.0, 5),
        vp.Integrator(max_steps=2000),
    )
    # Nodes above k = 0.5 blow up before t = 2.
    # The three nodes are solved in a padded batch; its copies are not counted.
    with pytest.raises(vp.SolveError, match=r"of 3 members: collocation node 2"):
        vp.gpc(problem, order=2)
    with pytest.raises(vp.SolveError, match="sample"):
        vp.monte_carlo(problem, n=3, key=jax.random.key(0), sampler="lhs")


class CountingDecay(vp.AbstractModel):
    """`Decay` that counts how often its vector field is traced."""

    k: float | jax.Array = 1.0
    y0: float | jax.Array = 1.0
    traces = [0]

    def vector_field(self, t, y):
        CountingDecay.traces[0] += 1
        return -self.k * y

    def initial_state(self):
        return jnp.stack([jnp.asarray(self.y0, dtype=float)])


def test_repeated_calls_do_not_recompile():
    problem = vp.Problem(
        CountingDecay(), {"k": vp.Uniform(0.5, 1.5)}, jnp.linspace(0.0, 1.0, 11)
    )
    vp.monte_carlo(problem, n=50, key=jax.random.key(0), chunk_size=16)
    vp.gpc(problem, order=3)
    after_first = CountingDecay.traces[0]
    # New keys, a new last-chunk remainder, changed values: same shapes, no trace.
    vp.monte_carlo(problem, n=37, key=jax.random.key(1), chunk_size=16)
    vp.gpc(problem, order=3)
    moved = vp.Problem(
        CountingDecay(k=2.0), {"k": vp.Uniform(0.6, 1.4)}, jnp.linspace(0.0, 1.0, 11)
    )
    vp.monte_carlo(moved, n=16, key=jax.random.key(2), chunk_size=16)
    assert CountingDecay.traces[0] == after_first


def test_a_float_of_the_model_is_traced_not_compiled_in():
    """A sweep over a Python float of the model that is no uncertain input
    (`y0` here) compiles each method's solve once, the adaptive MEgPC loop
    included; and the new value is the one used."""
    problem = vp.Problem(
        CountingDecay(), {"k": vp.Uniform(0.5, 1.5)}, jnp.linspace(0.0, 1.0, 11)
    )

    def stds(q):
        mc = vp.monte_carlo(q, n=16, key=jax.random.key(0), chunk_size=16)
        me = vp.megpc(q, 2, vp.AdaptiveSplitting(1e-4, 0.5, check_every=5))
        return mc.std, vp.gpc(q, order=3).std, me.std, len(me.elements)

    first = stds(problem)
    after_first = CountingDecay.traces[0]
    second = stds(eqx.tree_at(lambda q: q.model.y0, problem, 2.0))
    assert CountingDecay.traces[0] == after_first
    # y = y0 exp(-k t): every std doubles, up to the solver's error (rtol 1e-6;
    # the steps differ only through atol = 1e-9), and the partition is the same
    # (eq 22's eta is a ratio of variances).
    for a, b in zip(first[:3], second[:3], strict=True):
        np.testing.assert_allclose(b, 2.0 * a, rtol=1e-5)
    assert first[3] == second[3] > 1


def test_a_tolerance_study_compiles_each_solve_once():
    """An `Integrator` of other tolerances (Python floats) traces no solve
    again, for Monte Carlo, gPC and adaptive MEgPC, and its tolerances are the
    ones used: over the same 16 samples, Monte Carlo's std of y = exp(-k t)
    against the closed form at those samples is 5.8e-8 off at rtol 1e-6 and
    2.7e-12 at rtol 1e-10 (measured); the first run's tolerances would leave
    the second as far off as the first."""
    ts = jnp.linspace(0.0, 1.0, 11)
    problem = vp.Problem(CountingDecay(), {"k": vp.Uniform(0.5, 1.5)}, ts)

    def run(rtol):
        q = eqx.tree_at(
            lambda q: q.integrator, problem, vp.Integrator(rtol=rtol, atol=rtol / 1e3)
        )
        vp.gpc(q, order=3)
        vp.megpc(q, 2, vp.AdaptiveSplitting(1e-4, 0.5, check_every=5))
        mc = vp.monte_carlo(q, n=16, key=jax.random.key(0), chunk_size=16)
        k = np.asarray(mc.samples)[:, 0]
        exact = np.exp(-np.outer(k, np.asarray(ts))).std(axis=0, ddof=1)
        return np.max(np.abs(np.asarray(mc.std)[:, 0] - exact))

    loose = run(1e-6)
    after_first = CountingDecay.traces[0]
    tight = run(1e-10)
    assert CountingDecay.traces[0] == after_first
    assert loose < 1e-6 and tight < 1e-10


def test_ensemble_is_differentiable():
    """d std / d (model field) through gpc and monte_carlo, against differences."""
    ts = jnp.linspace(0.0, 2.0, 5)
    problem = vp.Problem(
        Decay(), {"k": vp.Uniform(0.5, 1.5)}, ts, vp.Integrator(rtol=1e-10, atol=1e-12)
    )

    def stat_gpc(y0):
        return vp.gpc(eqx.tree_at(lambda q: q.model.y0, problem, y0), order=2).std[2, 0]

    def stat_mc(y0):
        q = eqx.tree_at(lambda q: q.model.y0, problem, y0)
        return vp.monte_carlo(q, n=3, key=jax.random.key(0)).std[2, 0]

    h = 1e-4
    for f in (stat_gpc, stat_mc):
        g = jax.grad(f)(1.3)
        fd = (f(1.3 + h) - f(1.3 - h)) / (2 * h)
        # std is linear in y0 here, so central differences are exact up to the
        # solver's error (rtol 1e-10) amplified by 1/h.
        np.testing.assert_allclose(g, fd, rtol=1e-5)
        assert np.isfinite(g) and g != 0.0


def test_decay_helper_is_a_valid_model():
    ys = vp.solve_ensemble(
        vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, jnp.linspace(0.0, 1.0, 3)),
        jnp.array([[1.0]]),
    )
    np.testing.assert_allclose(ys[0, :, 0], np.exp(-np.array([0.0, 0.5, 1.0])), 1e-5)
