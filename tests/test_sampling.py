"""Samplers of the unit cube: structure, determinism and convergence rates."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vehpc as vp
from vehpc._sampling import sampler_of, stratification

# Few distinct shapes: each (sampler, n, dim) compiles once and is reused.
SHAPES = [(1, 1), (7, 2), (2000, 2)]


@pytest.mark.parametrize("sampler", vp.SAMPLERS)
@pytest.mark.parametrize("n, dim", SHAPES)
def test_shape_open_cube_and_determinism(sampler, n, dim):
    u = np.asarray(vp.sample_unit(jax.random.key(0), n, dim, sampler))
    assert u.shape == (n, dim)
    assert np.all((u > 0.0) & (u < 1.0))
    again = vp.sample_unit(jax.random.key(0), n, dim, sampler)
    np.testing.assert_array_equal(again, u)
    other = np.asarray(vp.sample_unit(jax.random.key(1), n, dim, sampler))
    assert not np.array_equal(other, u)


def test_samplers_and_default():
    assert vp.SAMPLERS == ("random", "lhs", "stratified", "sobol")
    key = jax.random.key(5)
    np.testing.assert_array_equal(
        vp.sample_unit(key, 16, 2), vp.sample_unit(key, 16, 2, "random")
    )


@pytest.mark.parametrize("n, dim", SHAPES)
@pytest.mark.parametrize("seed", [0, 1])
def test_lhs_one_point_per_interval(n, dim, seed):
    u = np.asarray(vp.sample_unit(jax.random.key(seed), n, dim, "lhs"))
    bins = np.floor(u * n).astype(int)
    for j in range(dim):
        # Each of the n intervals [k/n, (k+1)/n) holds exactly one point.
        np.testing.assert_array_equal(np.sort(bins[:, j]), np.arange(n))


@pytest.mark.parametrize(
    "n, dim",
    [(1, 3), (2, 2), (7, 2), (12, 2), (64, 3), (97, 4), (360, 3), (2000, 2), (1024, 5)],
)
def test_stratification_product(n, dim):
    strata = stratification(n, dim)
    assert len(strata) == dim
    assert math.prod(strata) == n
    assert all(s >= 1 for s in strata)


def test_stratification_examples():
    # By the documented rule, worked by hand: 2000 = 5^3 2^4, each factor
    # (largest first) to the dimension with the fewest strata: 5, 5, 25, 50.
    assert stratification(2000, 2) == (50, 40)
    assert stratification(7, 2) == (7, 1)  # a prime stratifies one dimension
    assert stratification(64, 3) == (4, 4, 4)


@pytest.mark.parametrize("n, dim", [*SHAPES, (64, 3)])
@pytest.mark.parametrize("seed", [0, 1])
def test_stratified_one_point_per_cell(n, dim, seed):
    strata = np.asarray(stratification(n, dim))
    u = np.asarray(vp.sample_unit(jax.random.key(seed), n, dim, "stratified"))
    cells = np.floor(u * strata).astype(int)
    assert np.all((cells >= 0) & (cells < strata))
    flat = np.ravel_multi_index(tuple(cells.T), tuple(strata))
    # Every cell of the grid holds exactly one point.
    np.testing.assert_array_equal(np.sort(flat), np.arange(n))


@pytest.mark.parametrize("n", [256, 1024])
def test_sobol_power_of_two_is_balanced(n):
    # Scrambled Sobol' points with n = 2^m form a (t, m, s)-net: in particular
    # each 1-D marginal has one point in each of the n intervals of width 1/n.
    u = np.asarray(vp.sample_unit(jax.random.key(7), n, 3, "sobol"))
    for j in range(3):
        np.testing.assert_array_equal(np.sort(np.floor(u[:, j] * n)), np.arange(n))


@pytest.mark.parametrize("sampler", vp.SAMPLERS)
def test_marginals_are_uniform(sampler):
    from scipy.stats import kstest

    u = np.asarray(vp.sample_unit(jax.random.key(11), 2000, 2, sampler))
    for j in range(2):
        # Kolmogorov-Smirnov against U(0, 1); structured samplers are more
        # uniform than random, so p < 1e-4 would mean a broken map.
        assert kstest(u[:, j], "uniform").pvalue > 1e-4


# f(u) = exp(u0) cos(u1) on the unit square: smooth, and 98% of its variance
# is additive (main effects), which LHS removes from the error.
E = math.e
MEAN = (E - 1.0) * math.sin(1.0)
SECOND = (E**2 - 1.0) / 2.0 * (0.5 + math.sin(2.0) / 4.0)
VAR = SECOND - MEAN**2
# Main effects f_0(u0) = sin(1) e^u0 - MEAN and f_1(u1) = (e - 1) cos(u1) - MEAN.
VAR_0 = math.sin(1.0) ** 2 * (E**2 - 1.0) / 2.0 - MEAN**2
VAR_1 = (E - 1.0) ** 2 * (0.5 + math.sin(2.0) / 4.0) - MEAN**2
VAR_INTERACTION = VAR - VAR_0 - VAR_1


def _f(u):
    return np.exp(u[..., 0]) * np.cos(u[..., 1])


def _rms_error(sampler, n, repeats):
    """RMS error of the sample mean of f over `repeats` independent sample sets."""
    if sampler == "random":
        # Independent points either way: one draw of repeats * n points, split.
        u = vp.sample_unit(jax.random.key(0), repeats * n, 2, sampler)
        u = np.asarray(u).reshape(repeats, n, 2)
    else:
        # One compiled shape, called per key (cheaper than compiling a vmap).
        u = np.stack(
            [vp.sample_unit(jax.random.key(k), n, 2, sampler) for k in range(repeats)]
        )
    errors = _f(u).mean(axis=1) - MEAN
    return float(np.sqrt(np.mean(errors**2)))


def test_reference_moments_by_quadrature():
    # The closed forms above against a 40x40 Gauss-Legendre rule (exact to
    # ~1e-15 for these entire functions).
    x, w = np.polynomial.legendre.leggauss(40)
    x, w = (x + 1) / 2, w / 2
    f = _f(np.stack(np.meshgrid(x, x, indexing="ij"), axis=-1))
    ww = np.outer(w, w)
    mean = np.sum(ww * f)
    assert mean == pytest.approx(MEAN, rel=1e-13)
    assert np.sum(ww * (f - mean) ** 2) == pytest.approx(VAR, rel=1e-12)
    main_0, main_1 = (f * w[None, :]).sum(1) - mean, (f * w[:, None]).sum(0) - mean
    assert np.sum(w * main_0**2) == pytest.approx(VAR_0, rel=1e-12)
    assert np.sum(w * main_1**2) == pytest.approx(VAR_1, rel=1e-12)


def test_random_error_shrinks_like_inverse_sqrt_n():
    ns = np.array([100, 400, 1600])
    rms = np.array([_rms_error("random", int(n), 200) for n in ns])
    slope = np.polyfit(np.log(ns), np.log(rms), 1)[0]
    assert -0.65 <= slope <= -0.35
    # Each RMS over 200 repeats estimates std(f)/sqrt(n) with ~5% relative
    # standard error (1/sqrt(2*200)), so 20% is a 4-sigma band.
    np.testing.assert_allclose(rms, math.sqrt(VAR) / np.sqrt(ns), rtol=0.2)


def test_lhs_beats_random_on_additive_dominated_function():
    n = 400
    random, lhs = _rms_error("random", n, 200), _rms_error("lhs", n, 100)
    # LHS variance is Var(interaction)/n + o(1/n) (Stein 1987): the predicted
    # ratio is sqrt(VAR / VAR_INTERACTION) ~ 7; ask for 3.
    assert math.sqrt(VAR / VAR_INTERACTION) > 6
    assert lhs * 3 <= random
    # 100 repeats estimate the RMS to ~7% (1/sqrt(2*100)): a 3.5-sigma band.
    np.testing.assert_allclose(lhs, math.sqrt(VAR_INTERACTION / n), rtol=0.25)


@pytest.mark.parametrize("sampler", ["stratified", "sobol"])
def test_structured_samplers_beat_random(sampler):
    n = 400
    # Stratified on a 20x20 grid: error O(n^(-1/2 - 1/d)) = O(1/n) for a smooth
    # f in d = 2; scrambled Sobol' ~ O(n^-1) too; random O(n^(-1/2)).
    assert _rms_error(sampler, n, 50) * 3 <= _rms_error("random", n, 200)


@pytest.mark.parametrize("bad", ["halton", "LHS", "", "mc"])
def test_unknown_sampler(bad):
    with pytest.raises(ValueError, match="sampler"):
        vp.sample_unit(jax.random.key(0), 10, 2, bad)


@pytest.mark.parametrize("sampler", vp.SAMPLERS)
@pytest.mark.parametrize(
    "n, dim, error, match",
    [
        (0, 2, ValueError, "`n`"),
        (-3, 2, ValueError, "`n`"),
        (2.5, 2, TypeError, "`n`"),
        (10, 0, ValueError, "`dim`"),
        (10, 2.0, TypeError, "`dim`"),
    ],
)
def test_bad_sizes(sampler, n, dim, error, match):
    with pytest.raises(error, match=match):
        vp.sample_unit(jax.random.key(0), n, dim, sampler)


# --- samplers as objects ---------------------------------------------------

OBJECTS = {
    "random": vp.RandomSampler(),
    "lhs": vp.LatinHypercube(),
    "stratified": vp.Stratified(),
    "sobol": vp.Sobol(),
}


@pytest.mark.parametrize("name", vp.SAMPLERS)
@pytest.mark.parametrize("n, dim", SHAPES)
def test_object_draws_the_points_of_its_shorthand(name, n, dim):
    key = jax.random.key(3)
    sampler = OBJECTS[name]
    expect = vp.sample_unit(key, n, dim, name)
    np.testing.assert_array_equal(vp.sample_unit(key, n, dim, sampler), expect)
    np.testing.assert_array_equal(sampler(key, n, dim), expect)
    assert sampler_of(name) == sampler
    assert sampler_of(sampler) is sampler


def test_samplers_are_abstract_or_final():
    assert set(OBJECTS) == set(vp.SAMPLERS)
    for sampler in OBJECTS.values():
        assert isinstance(sampler, vp.AbstractSampler)
    with pytest.raises(TypeError):
        vp.AbstractSampler()


@pytest.mark.parametrize("n", [7, 256])
def test_unscrambled_sobol_ignores_the_key(n):
    a = np.asarray(vp.Sobol(scramble=False)(jax.random.key(0), n, 3))
    b = np.asarray(vp.Sobol(scramble=False)(jax.random.key(1), n, 3))
    np.testing.assert_array_equal(a, b)
    assert np.all((a > 0.0) & (a < 1.0))  # its first point, 0, kept off the face
    if n == 256:
        for j in range(3):
            np.testing.assert_array_equal(np.sort(np.floor(a[:, j] * n)), np.arange(n))
    scrambled = np.asarray(vp.Sobol()(jax.random.key(0), n, 3))
    assert not np.array_equal(a, scrambled)


def test_sobol_scramble_must_be_a_bool():
    with pytest.raises(TypeError, match="`scramble`"):
        vp.Sobol(scramble="yes")


class _Corners(vp.AbstractSampler):
    """Every point on the cube's lower or upper face."""

    def draw(self, key, n, dim):
        return jnp.tile(jnp.array([0.0, 1.0]), (n, dim))[:, :dim]


def test_a_new_sampler_is_kept_off_the_faces_and_checked():
    u = np.asarray(vp.sample_unit(jax.random.key(0), 4, 2, _Corners()))
    np.testing.assert_array_equal(u[:, 0], 1e-12)
    np.testing.assert_array_equal(u[:, 1], 1.0 - 1e-12)
    with pytest.raises(ValueError, match="`n`"):
        _Corners()(jax.random.key(0), 0, 2)


@pytest.mark.parametrize(
    "bad, error",
    [
        (3, TypeError),
        (None, TypeError),
        (vp.Sobol, TypeError),  # the class, not an instance
        (vp.ECM(), TypeError),  # a collocation rule, not a sampler
        ("Sobol", ValueError),
    ],
)
def test_bad_sampler_names_the_argument_and_the_shorthands(bad, error):
    with pytest.raises(error, match="`sampler`") as info:
        sampler_of(bad)
    assert all(repr(s) in str(info.value) for s in vp.SAMPLERS)
    with pytest.raises(error, match="`sampler`"):
        vp.sample_unit(jax.random.key(0), 4, 2, bad)
