"""Samplers of the unit cube: random, Latin hypercube, stratified, Sobol.

A sampler is an `AbstractSampler`; calling it with a `jax.random` key draws
points of the open unit cube `(0, 1)^dim`, the same points for the same key. A
problem's inverse CDFs map them to standard points (`Problem.standard_icdf`) and
the distributions' maps of eq 9 to physical values.

Wherever a sampler is taken, the strings of `SAMPLERS` are shorthands for the
default-configured samplers: `"random"` for `RandomSampler()`, `"lhs"` for
`LatinHypercube()`, `"stratified"` for `Stratified()` and `"sobol"` for
`Sobol()` (see `sampler_of`).
"""

import abc
import warnings
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._misc import check_int, instance_of, is_traced, on_device

# Keep points off the cube's faces, where inverse CDFs of unbounded laws diverge.
_EPS = 1e-12


def check_key(key) -> None:
    """A `jax.random` key (typed, or a legacy uint32 pair) or a clear error."""
    if key is None:
        raise ValueError("`key` is required, e.g. key=jax.random.key(0)")
    ok = isinstance(key, jax.Array) and (
        jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
        or (key.dtype == jnp.uint32 and key.shape == (2,))
    )
    if not ok or (jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) and key.shape):
        raise TypeError(
            f"`key` must be a single jax.random key such as jax.random.key(0), got "
            f"{key!r}"
        )


def stratification(n: int, dim: int) -> tuple[int, ...]:
    """Strata per dimension for `n` stratified samples: a product equal to `n`.

    The prime factors of `n` are dealt out, largest first, to the dimension with
    the fewest strata so far; each of the `n` cells (all of equal probability)
    then receives exactly one sample, so the plain sample mean stays unbiased.
    A prime `n` stratifies the first dimension only.
    """
    factors = []
    m, p = n, 2
    while p * p <= m:
        while m % p == 0:
            factors.append(p)
            m //= p
        p += 1
    if m > 1:
        factors.append(m)
    strata = [1] * dim
    for f in sorted(factors, reverse=True):
        strata[int(np.argmin(strata))] *= f
    return tuple(sorted(strata, reverse=True))


class AbstractSampler(eqx.Module):
    """Draws points of the open unit cube `(0, 1)^dim` from a `jax.random` key.

    A sampler implements `draw`; calling it checks the sizes, draws, and keeps
    the points a distance `1e-12` off the cube's faces (where the inverse CDFs
    of unbounded laws diverge), in one compiled call. A sampler whose `draw`
    runs on the host (numpy, scipy) sets the class attribute `on_host = True`;
    its points are then clipped on the host.
    """

    on_host: ClassVar[bool] = False

    @abc.abstractmethod
    def draw(self, key: PRNGKeyArray, n: int, dim: int) -> Float[Array, "n dim"]:
        """`n` points of the closed unit cube `[0, 1]^dim` drawn from `key`.

        **Arguments:**

        - `key`: a `jax.random` key; the same key gives the same points.
        - `n`: the number of points, a positive int.
        - `dim`: the dimension of the cube, a positive int.

        **Returns:** an array of shape `(n, dim)`.
        """

    def __call__(self, key: PRNGKeyArray, n: int, dim: int) -> Float[Array, "n dim"]:
        """`draw(key, n, dim)`, clipped to `[1e-12, 1 - 1e-12]`."""
        n, dim = check_int("n", n, 1), check_int("dim", dim, 1)
        if self.on_host:
            return on_device(
                np.clip(np.asarray(self.draw(key, n, dim)), _EPS, 1 - _EPS)
            )
        return _clipped_draw(self, key, n, dim)


@eqx.filter_jit
def _clipped_draw(sampler: AbstractSampler, key, n: int, dim: int):
    return jnp.clip(sampler.draw(key, n, dim), _EPS, 1.0 - _EPS)


class RandomSampler(AbstractSampler):
    """Independent uniform draws (paper section 2, standard Monte Carlo)."""

    def draw(self, key: PRNGKeyArray, n: int, dim: int) -> Float[Array, "n dim"]:
        return jax.random.uniform(key, (n, dim))


class LatinHypercube(AbstractSampler):
    """Latin hypercube sampling (McKay et al. 1979): each dimension's `n`
    equal-probability intervals hold one point each, paired at random."""

    def draw(self, key: PRNGKeyArray, n: int, dim: int) -> Float[Array, "n dim"]:
        kperm, kjit = jax.random.split(key)
        perms = jax.vmap(lambda k: jax.random.permutation(k, n))(
            jax.random.split(kperm, dim)
        ).T
        jitter = jax.random.uniform(kjit, (n, dim))
        return (perms.astype(jitter.dtype) + jitter) / n


class Stratified(AbstractSampler):
    """A grid of `n` equal-probability cells (see `stratification`), one uniform
    point in each."""

    def draw(self, key: PRNGKeyArray, n: int, dim: int) -> Float[Array, "n dim"]:
        strata = np.asarray(stratification(n, dim))
        cells = np.indices(tuple(strata)).reshape(dim, -1).T
        jitter = jax.random.uniform(key, (n, dim))
        return (jnp.asarray(cells, jitter.dtype) + jitter) / jnp.asarray(
            strata[None, :], jitter.dtype
        )


class Sobol(AbstractSampler):
    """Sobol' points from scipy's generator (`scipy.stats.qmc.Sobol`), drawn on
    the host; `n` a power of two keeps their balance properties.

    **Arguments:**

    - `scramble`: scramble the points (default `True`), seeded from the key,
      which must then be concrete (not traced under `jax.jit` or `jax.vmap`).
      Unscrambled points do not depend on the key.
    """

    scramble: bool = eqx.field(default=True, static=True)
    on_host: ClassVar[bool] = True

    def __check_init__(self):
        if not isinstance(self.scramble, (bool, np.bool_)):
            raise TypeError(f"`scramble` must be a bool, got {self.scramble!r}")

    def draw(self, key: PRNGKeyArray, n: int, dim: int) -> Float[Array, "n dim"]:
        from scipy.stats import qmc

        seed = None
        if self.scramble:
            if is_traced(key):
                raise TypeError(
                    "sampler='sobol' (vehpc.Sobol()) draws its points on the host "
                    "(scipy's generator, seeded from `key`), so `key` cannot be "
                    "traced under jax.jit or jax.vmap; close over a concrete key, "
                    "or use sampler='lhs', 'random' or 'stratified'"
                )
            seed = int(jax.random.randint(key, (), 0, np.iinfo(np.int32).max))
        engine = qmc.Sobol(d=dim, scramble=bool(self.scramble), seed=seed)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*balance properties.*")
            return on_device(engine.random(n))


_SHORTHANDS = {
    "random": RandomSampler,
    "lhs": LatinHypercube,
    "stratified": Stratified,
    "sobol": Sobol,
}
SAMPLERS = tuple(_SHORTHANDS)


def sampler_of(sampler: AbstractSampler | str) -> AbstractSampler:
    """The `AbstractSampler` named by `sampler`: a sampler itself, or one of the
    shorthands of `SAMPLERS` for its default-configured sampler.

    **Raises:** `ValueError` for an unknown string, `TypeError` for anything else
    that is not a sampler.
    """
    return instance_of(
        sampler, AbstractSampler, _SHORTHANDS, "sampler", "vehpc.LatinHypercube()"
    )


def sample_unit(
    key: PRNGKeyArray, n: int, dim: int, sampler: AbstractSampler | str = "random"
) -> Float[Array, "n dim"]:
    """`n` points of `(0, 1)^dim` drawn by `sampler` from `key`.

    **Arguments:**

    - `key`: a `jax.random` key; the same key gives the same points.
    - `n`, `dim`: the number of points and the dimension, positive ints.
    - `sampler`: an `AbstractSampler`, or one of the shorthands of `SAMPLERS`:
      `"random"` (`RandomSampler()`, default), `"lhs"` (`LatinHypercube()`),
      `"stratified"` (`Stratified()`) or `"sobol"` (`Sobol()`).

    **Returns:** an array of shape `(n, dim)`, `sampler_of(sampler)(key, n, dim)`.
    """
    check_key(key)
    return sampler_of(sampler)(key, n, dim)
