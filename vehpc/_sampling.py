"""Samplers of the unit cube: random, Latin hypercube, stratified, Sobol.

Every sampler returns points of the open unit cube `(0, 1)^dim`; a problem's
inverse CDFs map them to standard points (`Problem.standard_icdf`) and the
distributions' maps of eq 9 to physical values. All are driven by a `jax.random`
key, so the same key gives the same samples.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

SAMPLERS = ("random", "lhs", "stratified", "sobol")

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


def check_sampler(sampler: str) -> None:
    if sampler not in SAMPLERS:
        raise ValueError(f"`sampler` must be one of {SAMPLERS}, got {sampler!r}")


def _check_size(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"`{name}` must be an integer, got {value!r}")
    if value < 1:
        raise ValueError(f"`{name}` must be >= 1, got {value}")
    return int(value)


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


def sample_unit(
    key: PRNGKeyArray, n: int, dim: int, sampler: str = "random"
) -> Float[Array, "n dim"]:
    """`n` points of `(0, 1)^dim` drawn by `sampler`.

    - `"random"`: independent uniform draws (paper section 2, standard MC).
    - `"lhs"`: Latin hypercube (McKay et al. 1979): each dimension's `n`
      equal-probability intervals hold one point each, paired at random.
    - `"stratified"`: a grid of `n` equal-probability cells (see
      `stratification`), one uniform point in each.
    - `"sobol"`: scrambled Sobol' points (scipy's generator, seeded from `key`);
      `n` a power of two keeps their balance properties.
    """
    check_sampler(sampler)
    n, dim = _check_size("n", n), _check_size("dim", dim)
    if sampler == "random":
        u = jax.random.uniform(key, (n, dim))
    elif sampler == "lhs":
        kperm, kjit = jax.random.split(key)
        perms = jax.vmap(lambda k: jax.random.permutation(k, n))(
            jax.random.split(kperm, dim)
        ).T
        u = (perms + jax.random.uniform(kjit, (n, dim))) / n
    elif sampler == "stratified":
        strata = np.asarray(stratification(n, dim))
        cells = np.indices(tuple(strata)).reshape(dim, -1).T
        u = (jnp.asarray(cells) + jax.random.uniform(key, (n, dim))) / strata
    else:
        if isinstance(key, jax.core.Tracer):
            raise TypeError(
                "sampler='sobol' draws its points on the host (scipy's generator, "
                "seeded from `key`), so `key` cannot be traced under jax.jit or "
                "jax.vmap; close over a concrete key, or use sampler='lhs', "
                "'random' or 'stratified'"
            )
        from scipy.stats import qmc

        seed = int(jax.random.randint(key, (), 0, np.iinfo(np.int32).max))
        engine = qmc.Sobol(d=dim, scramble=True, seed=seed)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*balance properties.*")
            u = jnp.asarray(engine.random(n))
    return jnp.clip(u, _EPS, 1.0 - _EPS)
