"""Monte Carlo against closed-form moments; streaming equals one pass."""

import math
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from helpers import Decay

import vehpc as vp

TS = jnp.linspace(0.0, 2.0, 21)
PROBLEM = vp.Problem(
    Decay(), {"k": vp.Uniform(0.5, 1.5), "y0": vp.Uniform(1.0, 2.0)}, TS
)


def _exact():
    t = np.asarray(TS)
    s = np.where(t > 0, t, 1.0)
    m1 = np.where(t > 0, (np.exp(-0.5 * s) - np.exp(-1.5 * s)) / s, 1.0)
    m2 = np.where(t > 0, (np.exp(-s) - np.exp(-3.0 * s)) / (2 * s), 1.0)
    mean = 1.5 * m1
    var = (7.0 / 3.0) * m2 - mean**2
    return mean, var


@pytest.mark.parametrize("sampler", vp.SAMPLERS)
def test_moments_against_closed_form(sampler):
    mc = vp.monte_carlo(PROBLEM, n=4096, sampler=sampler, key=jax.random.key(7))
    mean, var = _exact()
    # Random sampling: |error| < 4 standard errors (fails with prob. ~6e-5 per
    # time); the structured samplers have smaller errors still.
    assert np.all(np.abs(mc.mean[:, 0] - mean) < 4 * np.sqrt(var / 4096) + 1e-9)
    # Var estimator's standard error ~ var * sqrt(2 / n) (bounded inputs).
    assert np.all(np.abs(mc.var[:, 0] - var) < 4 * var * np.sqrt(2 / 4096) + 1e-9)
    assert mc.mean.shape == mc.std.shape == (len(TS), 1)
    assert mc.samples.shape == (4096, 2)


def test_skewness_and_kurtosis_against_closed_form():
    """y = y0 exp(-k t): raw moments E[y^m] = E[y0^m] E[exp(-m k t)], with
    E[y0^m] = (2^(m+1) - 1) / (m + 1). Random sampling, n = 4096: within 4
    standard errors, those of the delta method from the central moments to the
    eighth (Cramer 1946, 27.7: Cov(m_r, m_s) of the sample central moments)."""
    n = 4096
    mc = vp.monte_carlo(PROBLEM, n=n, key=jax.random.key(5))
    t = np.asarray(TS)[1:]
    raw = [np.ones_like(t)] + [
        (2 ** (j + 1) - 1)
        / (j + 1)
        * (np.exp(-0.5 * j * t) - np.exp(-1.5 * j * t))
        / (j * t)
        for j in range(1, 9)
    ]
    mu = [
        sum(math.comb(k, j) * raw[j] * (-raw[1]) ** (k - j) for j in range(k + 1))
        for k in range(9)
    ]

    def cov(r, s):
        return (
            mu[r + s]
            - mu[r] * mu[s]
            - r * mu[r - 1] * mu[s + 1]
            - s * mu[r + 1] * mu[s - 1]
            + r * s * mu[r - 1] * mu[s - 1] * mu[2]
        ) / n

    skew, kurt = mu[3] / mu[2] ** 1.5, mu[4] / mu[2] ** 2
    # Gradients of m3 / m2^1.5 and m4 / m2^2 in (m2, m3) and (m2, m4).
    for got, value, (r, dr), (s, ds) in (
        (mc.skewness(), skew, (2, -1.5 * skew / mu[2]), (3, mu[2] ** -1.5)),
        (mc.kurtosis(), kurt, (2, -2 * kurt / mu[2]), (4, mu[2] ** -2)),
    ):
        se = np.sqrt(dr**2 * cov(r, r) + 2 * dr * ds * cov(r, s) + ds**2 * cov(s, s))
        assert np.all(np.abs(got[1:, 0] - value) < 4 * se)


def test_skewness_of_a_constant_output_is_zero():
    """At t = 0 every sample is y0 = 1: no skewness or kurtosis, not NaN."""
    problem = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, jnp.linspace(0, 1, 3))
    mc = vp.monte_carlo(problem, n=64, key=jax.random.key(1))
    assert float(mc.skewness()[0, 0]) == float(mc.kurtosis()[0, 0]) == 0.0
    assert np.all(np.isfinite(mc.skewness())) and float(mc.kurtosis()[1, 0]) > 1


@pytest.mark.parametrize(
    "sampler, name",
    [
        (vp.RandomSampler(), "random"),
        (vp.LatinHypercube(), "lhs"),
        (vp.Stratified(), "stratified"),
        (vp.Sobol(), "sobol"),
    ],
)
def test_sampler_object_equals_its_shorthand(sampler, name):
    key = jax.random.key(2)
    by_object = vp.monte_carlo(PROBLEM, n=64, sampler=sampler, key=key)
    by_name = vp.monte_carlo(PROBLEM, n=64, sampler=name, key=key)
    np.testing.assert_array_equal(by_object.samples, by_name.samples)
    np.testing.assert_array_equal(by_object.mean, by_name.mean)
    np.testing.assert_array_equal(by_object.var, by_name.var)
    # The result holds the sampler object either way.
    assert by_name.sampler == by_object.sampler == sampler


def test_streaming_equals_one_pass():
    """Merged chunk moments equal numpy's moments of all the trajectories."""
    key = jax.random.key(3)
    streamed = vp.monte_carlo(
        PROBLEM, n=1000, key=key, chunk_size=96, keep_trajectories=True
    )
    ys = np.asarray(streamed.trajectories)
    assert ys.shape == (1000, len(TS), 1)
    np.testing.assert_allclose(streamed.mean, ys.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(streamed.var, ys.var(axis=0, ddof=1), rtol=1e-10)
    np.testing.assert_allclose(streamed.sem, ys.std(axis=0, ddof=1) / np.sqrt(1000))
    # Pebay's merge of the third and fourth moments, against scipy's one pass.
    skew, kurt = scipy.stats.skew(ys, axis=0), scipy.stats.kurtosis(ys, 0, False)
    np.testing.assert_allclose(streamed.skewness(), skew, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(streamed.kurtosis(), kurt, rtol=1e-10)
    # The samples are those of the key, whatever the chunking.
    whole = vp.monte_carlo(PROBLEM, n=1000, key=key, chunk_size=96 * 11)
    np.testing.assert_allclose(whole.samples, streamed.samples)
    # The stacked layout shares one step size per batch, so other batches give
    # other steps: equal to the solver's tolerance (rtol 1e-6), not to rounding.
    np.testing.assert_allclose(whole.var, streamed.var, rtol=1e-6)


_TRACES = []


class _Traced(vp.AbstractModel):
    """Decay that records each trace of its vector field: a solve compiled
    again traces it again."""

    k: float | jax.Array = 1.0
    y0: float | jax.Array = 1.0

    def vector_field(self, t, y):
        _TRACES.append(y.shape)
        return -self.k * y

    def initial_state(self):
        return jnp.stack([jnp.asarray(self.y0, dtype=float)])


def test_fewer_samples_than_a_chunk_share_a_batch_size():
    """Below `chunk_size`, the batch is the next power of two from 64: n = 70
    and n = 120 share one compiled solve (the second call traces no vector
    field), and the padding changes no statistic (the stacked step is set by
    the worst member, which padding only repeats): the same as a batch of
    exactly 120 to rounding."""
    laws = {"k": vp.Uniform(0.5, 1.5), "y0": vp.Uniform(1.0, 2.0)}
    problem = vp.Problem(_Traced(), laws, TS)
    key = jax.random.key(4)
    vp.monte_carlo(problem, n=70, key=key)
    traced = len(_TRACES)
    assert traced > 0
    padded = vp.monte_carlo(problem, n=120, key=key)
    assert len(_TRACES) == traced
    exact = vp.monte_carlo(problem, n=120, key=key, chunk_size=120)
    assert len(_TRACES) > traced
    np.testing.assert_allclose(padded.mean, exact.mean, rtol=1e-13)
    np.testing.assert_allclose(padded.var, exact.var, rtol=1e-11)
    np.testing.assert_array_equal(padded.samples, exact.samples)


def test_same_key_same_result_and_no_trajectories_by_default():
    a = vp.monte_carlo(PROBLEM, n=96, key=jax.random.key(11), chunk_size=96)
    b = vp.monte_carlo(PROBLEM, n=96, key=jax.random.key(11), chunk_size=96)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.trajectories is None


def test_keep_a_subset_of_trajectories():
    problem = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, jnp.linspace(0, 1, 5))
    key = jax.random.key(3)
    full = vp.monte_carlo(problem, n=40, key=key, chunk_size=16)
    some = vp.monte_carlo(problem, n=40, key=key, chunk_size=16, keep_trajectories=20)
    # Chunks of 16: the first is kept whole, the second in part, the third not.
    assert some.trajectories.shape == (20, 5, 1)
    k = np.asarray(some.samples[:20, 0])
    exact = np.exp(-k[:, None] * np.asarray(problem.ts)[None])
    np.testing.assert_allclose(some.trajectories[:, :, 0], exact, rtol=1e-6)
    np.testing.assert_allclose(some.mean, full.mean, rtol=1e-13)
    np.testing.assert_allclose(some.var, full.var, rtol=1e-12)
    np.testing.assert_allclose(some.skewness(), full.skewness(), rtol=1e-11)
    np.testing.assert_allclose(some.kurtosis(), full.kurtosis(), rtol=1e-11)
    assert full.trajectories is None
    every = vp.monte_carlo(
        problem, n=40, key=key, chunk_size=16, keep_trajectories=True
    )
    assert every.trajectories.shape == (40, 5, 1)
    with pytest.raises(TypeError, match="keep_trajectories"):
        vp.monte_carlo(problem, n=40, key=key, keep_trajectories=2.5)
    with pytest.raises(ValueError, match="keep_trajectories"):
        vp.monte_carlo(problem, n=40, key=key, keep_trajectories=-1)


# The moments and histogram are taken as the stacked solve saves each output
# time (unrolled stages: states-by-members layout; stage loop: members-by-
# states), and after the solve for per-member (vmap) solves.
LAYOUTS = [("stacked", "unrolled"), ("stacked", "loop"), ("vmap", "auto")]


@pytest.mark.parametrize("layout, stages", LAYOUTS)
def test_streamed_histogram_and_quantiles(layout, stages):
    ts = jnp.linspace(0, 2, 9)
    integrator = vp.Integrator(layout=layout, stages=stages)
    problem = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, ts, integrator)
    key = jax.random.key(4)
    edges = np.linspace(0.0, 0.8, 17)  # bins of 0.05; y in (0.05, 0.78)
    mc = vp.monte_carlo(
        problem, n=300, key=key, chunk_size=64, histogram=([0.5, 2.0], edges)
    )
    full = vp.monte_carlo(
        problem, n=300, key=key, chunk_size=64, keep_trajectories=True
    )
    h = mc.histogram
    assert h.counts.shape == (2, 1, 18) and float(h.counts.sum()) == 600.0
    assert float(h.counts[:, :, [0, -1]].sum()) == 0.0
    for row, i in enumerate((2, 8)):
        y = np.asarray(full.trajectories[:, i, 0])
        inside, _ = np.histogram(y, bins=edges)
        np.testing.assert_array_equal(h.counts[row, 0, 1:-1], inside)
        assert float(h.counts[row, 0, 0]) == np.sum(y < edges[0])
        assert float(h.counts[row, 0, -1]) == np.sum(y >= edges[-1])
        # Within a bin the CDF is interpolated linearly: exact to a bin width.
        for q in (0.1, 0.5, 0.9):
            assert abs(float(h.quantile(q)[row, 0]) - np.quantile(y, q)) < 0.05
    np.testing.assert_allclose(mc.mean, full.mean, rtol=1e-13)
    with pytest.raises(ValueError, match="output times"):
        vp.monte_carlo(problem, n=10, key=key, histogram=([0.3], edges))
    with pytest.raises(ValueError, match="increasing"):
        vp.monte_carlo(problem, n=10, key=key, histogram=([0.5], edges[::-1]))
    with pytest.raises(ValueError, match="rows"):
        vp.monte_carlo(
            problem, n=10, key=key, histogram=([0.5], np.ones((2, 1)) * edges)
        )
    with pytest.raises(TypeError, match="tuple"):
        vp.monte_carlo(problem, n=10, key=key, histogram=edges)


def test_histogram_underflow_overflow_and_merge():
    from vehpc._statistics import Histogram

    x = jax.random.normal(jax.random.key(5), (200, 1, 2))
    edges = jnp.asarray([[-1.0, 0.0, 1.0], [-0.5, 0.5, 2.0]])
    w = jnp.ones(200).at[150:].set(0.0)  # padding rows count zero
    h = Histogram.of(x[:100], w[:100], jnp.zeros(1), edges).merge(
        Histogram.of(x[100:], w[100:], jnp.zeros(1), edges)
    )
    for s in range(2):
        y = np.asarray(x[:150, 0, s])
        e = np.asarray(edges[s])
        expected = [np.sum(y < e[0]), *np.histogram(y, bins=e)[0], np.sum(y >= e[-1])]
        # numpy's last bin is closed; ours is half-open, with the edge in overflow.
        np.testing.assert_array_equal(h.counts[0, s], expected)
    assert np.isnan(float(h.quantile(0.01)[0, 0]))  # in the underflow bin


def test_sample_quantiles_from_kept_trajectories():
    """y = exp(-k t), k ~ U(0.5, 1.5): the q-quantile of y(t) is exp(-(1.5 - q)
    t). 20000 LHS samples (one per stratum of width 5e-5): the sample quantile
    is within about 1e-4 of it, relative."""
    ts = jnp.linspace(0.0, 2.0, 11)
    problem = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, ts)
    mc = vp.monte_carlo(
        problem, 20_000, sampler="lhs", key=jax.random.key(0), keep_trajectories=True
    )
    q = np.array([0.05, 0.5, 0.95])
    bands = mc.quantile(q)
    np.testing.assert_allclose(
        bands, np.quantile(np.asarray(mc.trajectories), q, axis=0), rtol=1e-12
    )
    exact = np.exp(-(1.5 - q)[:, None] * np.asarray(ts)[None])
    np.testing.assert_allclose(bands[..., 0], exact, rtol=2e-4)
    streamed = vp.monte_carlo(problem, 100, key=jax.random.key(0))
    with pytest.raises(ValueError, match="keep_trajectories=True"):
        streamed.quantile(0.5)


def test_qoi_statistics_equal_those_of_the_kept_trajectories():
    """`monte_carlo(..., qoi=...)` computes the QoI inside the solve; numpy's
    moments of the same QoI evaluated on the kept trajectories (same key and
    chunks, so the same solves) agree to rounding, chunks merged."""
    key = jax.random.key(4)
    qoi = vp.qoi.RMS(0, start=0.5) + vp.qoi.Value(0, 1.0)
    kept = vp.monte_carlo(
        PROBLEM, n=300, key=key, chunk_size=128, keep_trajectories=True
    )
    values = np.asarray(vp.qoi.evaluate(qoi, TS, kept.trajectories))
    mc = vp.monte_carlo(PROBLEM, n=300, key=key, chunk_size=128, qoi=qoi)
    assert mc.mean.shape == mc.var.shape == (1, 1) and mc.ts.shape == (1,)
    assert float(mc.mean[0, 0]) == pytest.approx(values.mean(), rel=1e-12)
    assert float(mc.var[0, 0]) == pytest.approx(values.var(ddof=1), rel=1e-10)
    assert float(mc.skewness()[0, 0]) == pytest.approx(
        scipy.stats.skew(values), rel=1e-8
    )
    with_values = vp.monte_carlo(
        PROBLEM, n=300, key=key, chunk_size=128, qoi=qoi, keep_trajectories=100
    )
    np.testing.assert_allclose(
        with_values.trajectories[:, 0, 0], values[:100], rtol=1e-12
    )
    with pytest.raises(ValueError, match="give one"):
        vp.monte_carlo(PROBLEM, n=8, key=key, qoi=qoi, histogram=(TS[:1], [0.0, 1.0]))
    with pytest.raises(TypeError, match="qoi"):
        vp.monte_carlo(PROBLEM, n=8, key=key, qoi=3.0)


class _Poisoned(vp.AbstractModel):
    """dy/dt = -k y, not finite for k above 0.9."""

    k: float | jax.Array = 0.5

    def vector_field(self, t, y):
        return jnp.where(self.k > 0.9, jnp.nan, -self.k * y)

    def initial_state(self):
        return jnp.ones(1)


def _threads_seen(monkeypatch) -> set:
    """The threads `monte_carlo` solves its chunks from, as they run."""
    seen = set()
    solve = vp._montecarlo._solve_one

    def recording(*args):
        seen.add(threading.get_ident())
        return solve(*args)

    monkeypatch.setattr(vp._montecarlo, "_solve_one", recording)
    return seen


@pytest.mark.parametrize("extra", [{}, {"keep": 40}, {"qoi": True}, {"hist": True}])
def test_chunks_from_threads_give_the_same_bits(monkeypatch, extra):
    """Five chunks solved from three threads merge in their order: the same
    moments, kept trajectories and histogram counts, bit for bit, as one after
    the other (the chunks past `keep` are a second program, whose first chunk
    is solved alone too)."""
    kwargs = {"n": 72, "key": jax.random.key(9), "chunk_size": 16}
    if "keep" in extra:
        kwargs["keep_trajectories"] = extra["keep"]
    if "qoi" in extra:
        kwargs |= {"qoi": vp.qoi.Value(0, 1.0), "keep_trajectories": 30}
    if "hist" in extra:
        kwargs["histogram"] = ([1.0, 2.0], np.linspace(0.0, 2.0, 11))
    seen = _threads_seen(monkeypatch)
    one = vp.monte_carlo(PROBLEM, threads=1, **kwargs)
    assert seen == {threading.get_ident()}
    seen.clear()
    three = vp.monte_carlo(PROBLEM, threads=3, **kwargs)
    assert len(seen) > 1
    for stat in ("mean", "var"):
        np.testing.assert_array_equal(getattr(three, stat), getattr(one, stat))
    np.testing.assert_array_equal(three.skewness(), one.skewness())
    np.testing.assert_array_equal(three.kurtosis(), one.kurtosis())
    if one.trajectories is not None:
        assert three.trajectories.shape == one.trajectories.shape
        np.testing.assert_array_equal(three.trajectories, one.trajectories)
    if one.histogram is not None:
        np.testing.assert_array_equal(three.histogram.counts, one.histogram.counts)


@pytest.mark.parametrize("threads", [1, 3])
def test_the_first_failed_chunk_is_reported(threads):
    """Members with k > 0.9 give NaNs: the error names the first chunk that
    holds one, found here from the drawn samples themselves, however many
    threads solve the chunks."""
    problem = vp.Problem(_Poisoned(), {"k": vp.Uniform(0.0, 1.0)}, TS)
    key, n, chunk = jax.random.key(2), 96, 16
    k = np.asarray(vp.sample_unit(key, n, 1))[:, 0]
    first = int(np.flatnonzero(k > 0.9)[0]) // chunk * chunk
    assert first > 0  # a chunk solved after the first one
    stop = min(first + chunk, n) - 1
    with pytest.raises(vp.SolveError, match=rf"samples {first} to {stop} of {n}"):
        vp.monte_carlo(problem, n=n, key=key, chunk_size=chunk, threads=threads)


def test_bad_threads_are_refused():
    with pytest.raises(ValueError, match="`threads` must be >= 1"):
        vp.monte_carlo(PROBLEM, n=8, key=jax.random.key(0), threads=0)
    with pytest.raises(TypeError, match="`threads` must be an integer"):
        vp.monte_carlo(PROBLEM, n=8, key=jax.random.key(0), threads=2.0)


def test_a_thread_with_its_own_jax_settings_solves_alone(monkeypatch):
    """JAX's settings of a `with` block (`jax.enable_x64(False)`, a default
    device) hold in its own thread only, and other threads would compile and
    run other programs: in one, the chunks are solved in the calling thread,
    the same bits as `threads=1`."""
    seen = _threads_seen(monkeypatch)
    kwargs = {"n": 72, "key": jax.random.key(9), "chunk_size": 16}
    with jax.default_device(jax.devices("cpu")[0]):
        one = vp.monte_carlo(PROBLEM, threads=1, **kwargs)
        three = vp.monte_carlo(PROBLEM, threads=3, **kwargs)
    assert seen == {threading.get_ident()}
    np.testing.assert_array_equal(three.var, one.var)
    seen.clear()
    vp.monte_carlo(PROBLEM, threads=3, **kwargs)
    assert len(seen) > 1  # outside the block, from threads
