"""Monte Carlo with random and structured sampling (paper section 2)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._ensemble import solve_ensemble
from ._problem import Problem
from ._progress import ProgressBar
from ._sampling import check_key, check_sampler, sample_unit
from ._statistics import Moments, safe_sqrt


class MonteCarloResult(eqx.Module):
    """Sample statistics of the trajectories.

    - `mean`, `var`, `std`: `(times, states)`; `var` is the unbiased estimator
      `M2 / (n - 1)` (the paper's eq 4 divides by `n`; the two differ by a factor
      `n / (n - 1)`).
    - `sem`: standard error of the mean, `std / sqrt(n)`.
    - `samples`: the physical parameter values, `(n, dim)`.
    - `trajectories`: `(m, times, states)` for the first `m` samples when asked
      for (`m = n` with `keep_trajectories=True`), else `None`.
    """

    mean: Float[Array, "times states"]
    var: Float[Array, "times states"]
    samples: Float[Array, "n dim"]
    trajectories: Float[Array, "m times states"] | None
    ts: Float[Array, " times"]
    n: int = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    sampler: str = eqx.field(static=True)

    @property
    def std(self) -> Float[Array, "times states"]:
        return safe_sqrt(self.var)

    @property
    def sem(self) -> Float[Array, "times states"]:
        return self.std / np.sqrt(self.n)


_moments = eqx.filter_jit(Moments.of)


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"`{name}` must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"`{name}` must be >= {minimum}, got {value}")
    return int(value)


def monte_carlo(
    problem: Problem,
    n: int,
    sampler: str = "random",
    key: PRNGKeyArray | None = None,
    *,
    chunk_size: int | None = None,
    keep_trajectories: bool | int = False,
    progress: bool = False,
) -> MonteCarloResult:
    """Monte Carlo estimate of the trajectories' mean and variance.

    **Arguments:**

    - `problem`: the `Problem`.
    - `n`: number of samples (>= 2).
    - `sampler`: `"random"`, `"lhs"`, `"stratified"` or `"sobol"`.
    - `key`: a `jax.random` key; the same key gives the same samples.
    - `chunk_size`: samples solved per batch; by default 512 on one device and
      4096 when the batch is sharded over several.
      Every batch has this size (the last is padded), so repeated calls compile
      once; moments are merged across batches, so memory does not grow with the
      trajectories unless `keep_trajectories` (only the `(n, dim)` samples are
      kept). On the quarter car (2 cores, one device) 512 gave ~25% more samples
      per second than 4096, whose stage arrays no longer stay in cache; on two
      devices 4096 did best (14,300 samples/s against 13,400 at 1024), and at
      n = 2000 one sharded batch took 0.11 s against 0.24 s for two of 1024.
    - `keep_trajectories`: also return the trajectories: `True` for every
      sample, an int `m` for the first `m` samples only (memory grows with `m`,
      not `n`: the others are reduced to moments inside the solve).
    - `progress`: show a progress bar of the solved samples on stderr.

    **Returns:** a `MonteCarloResult`.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"`problem` must be a vehpc.Problem, got {type(problem)}")
    n = _check_int("n", n, 2)
    if chunk_size is None:
        chunk_size = 512 if jax.local_device_count() == 1 else 4096
    chunk_size = _check_int("chunk_size", chunk_size, 1)
    if isinstance(keep_trajectories, bool):
        keep = n if keep_trajectories else 0
    else:
        keep = min(_check_int("keep_trajectories", keep_trajectories, 0), n)
    check_sampler(sampler)
    check_key(key)
    u = sample_unit(key, n, problem.dim, sampler)
    params = problem.from_standard(problem.standard_icdf(u))
    chunk = min(chunk_size, n)
    moments, kept = None, []
    bar = ProgressBar("monte_carlo", n, progress)
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        block = params[start:stop]
        pad = chunk - (stop - start)
        weights = jnp.ones(chunk)
        if pad:
            block = jnp.concatenate([block, jnp.repeat(block[-1:], pad, axis=0)])
            weights = weights.at[chunk - pad :].set(0.0)
        labels = [f"sample {start + k}" for k in range(chunk)]
        if start < keep:
            ys = solve_ensemble(problem, block, labels=labels)
            m = _moments(ys, weights)
            kept.append(ys[: min(stop, keep) - start])
        else:
            m = solve_ensemble(
                problem, block, labels=labels, reduce=Moments.of, reduce_args=weights
            )
        moments = m if moments is None else moments.merge(m)
        bar.update(stop, f"{stop}/{n} samples")
    bar.close()
    return MonteCarloResult(
        mean=moments.mean,
        var=moments.var,
        samples=params,
        trajectories=jnp.concatenate(kept) if keep else None,
        ts=problem.ts,
        n=n,
        names=problem.names,
        sampler=sampler,
    )
