"""Monte Carlo with random and structured sampling (paper section 2)."""

import concurrent.futures
import dataclasses
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ._ensemble import SolveError, save_each, solve_ensemble
from ._io import AbstractResult
from ._misc import check_int, cores, is_traced, on_device, thread_pool
from ._model import AbstractHostModel, AbstractModel, state_shape
from ._problem import Problem, physical_columns
from ._progress import AbstractProgressMeter, progress_meter_of
from ._qoi import AbstractQoI, checked_qoi, member_values
from ._sampling import AbstractSampler, check_key, sampler_of
from ._statistics import (
    Histogram,
    Moments,
    check_levels,
    safe_sqrt,
    state_positions,
    take_states,
)


class MonteCarloResult(AbstractResult):
    """Sample statistics of the trajectories.

    - `mean`, `var`, `std`: `(times, states)`; `var` is the unbiased estimator
      `M2 / (n - 1)` (the paper's eq 4 divides by `n`; the two differ by a factor
      `n / (n - 1)`).
    - `sem`: standard error of the mean, `std / sqrt(n)`.
    - `skewness()`, `kurtosis()`: `(times, states)`, the moment estimators
      `sqrt(n) M3 / M2^1.5` and `n M4 / M2^2` (3 for a normal output, not the
      excess), streamed like the mean; 0 where the output is constant.
    - `samples`: the physical parameter values, `(n, dim)`.
    - `trajectories`: `(m, times, states)` for the first `m` samples when asked
      for (`m = n` with `keep_trajectories=True`), else `None`.
    - `histogram`: a streamed `Histogram` at the chosen times when asked for,
      else `None`; `histogram.quantile(q)` gives quantiles to a bin width.
    - `sampler`: the `AbstractSampler` that drew the samples (an object also
      when it was named by a string, e.g. `LatinHypercube()` for `"lhs"`).
    """

    mean: Float[Array, "times states"]
    var: Float[Array, "times states"]
    _skewness: Float[Array, "times states"]
    _kurtosis: Float[Array, "times states"]
    samples: Float[Array, "n dim"]
    trajectories: Float[Array, "m times states"] | None
    histogram: Histogram | None
    ts: Float[Array, " times"]
    n: int = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    sampler: AbstractSampler = eqx.field(static=True)
    state_names: tuple[str, ...] | None = eqx.field(default=None, static=True)

    @property
    def std(self) -> Float[Array, "times states"]:
        return _std(self.var)

    @property
    def sem(self) -> Float[Array, "times states"]:
        return self.std / np.sqrt(self.n)

    def sel(self, state) -> "MonteCarloResult":
        """The statistics of `state` alone: a name of `state_names` (the
        model's, e.g. `"x1"`), an integer index, or a sequence of them; the
        states axis is kept."""
        i, names = state_positions(self.state_names, state, self.mean.shape[-1])
        h = self.histogram
        if h is not None:
            h = Histogram(h.times, h.edges[i], h.counts[:, i])
        fields = (self.mean, self.var, self._skewness, self._kurtosis)
        fields += (self.trajectories,)
        mean, var, skewness, kurtosis, kept = take_states(fields, i)
        return dataclasses.replace(
            self,
            mean=mean,
            var=var,
            _skewness=skewness,
            _kurtosis=kurtosis,
            trajectories=kept,
            histogram=h,
            state_names=names,
        )

    def skewness(self) -> Float[Array, "times states"]:
        """The sample skewness `sqrt(n) M3 / M2^1.5` per time and state."""
        return self._skewness

    def kurtosis(self) -> Float[Array, "times states"]:
        """The sample kurtosis `n M4 / M2^2` per time and state."""
        return self._kurtosis

    def merge(self, other: "MonteCarloResult") -> "MonteCarloResult":
        """The statistics of this result's samples and `other`'s together, as
        one run of both sample sets would give them (e.g. a run loaded with
        `vehpc.load` and a new one with another key): the moments merge
        exactly (`Moments.merge`), the samples are concatenated, this one's
        first, and so are the trajectories when both kept all of theirs (else
        none are kept); histograms of the same times and bins add. The
        `sampler` is this result's.

        **Raises:** `ValueError` when the two differ in their output times,
        inputs, states or histogram bins."""
        if not isinstance(other, MonteCarloResult):
            raise TypeError(
                f"`other` must be a vehpc.MonteCarloResult, got {type(other)}"
            )
        for name, mine, theirs in (
            ("output times `ts`", np.asarray(self.ts), np.asarray(other.ts)),
            ("inputs `names`", self.names, other.names),
            ("states `state_names`", self.state_names, other.state_names),
            ("state shape", self.mean.shape, other.mean.shape),
        ):
            if np.shape(mine) != np.shape(theirs) or np.any(
                np.asarray(mine) != np.asarray(theirs)
            ):
                raise ValueError(
                    f"the results to merge differ in their {name}: {mine} and {theirs}"
                )
        h, g = self.histogram, other.histogram
        if h is not None and g is not None:
            same = h.counts.shape == g.counts.shape and bool(
                np.all(np.asarray(h.times) == np.asarray(g.times))
                and np.all(np.asarray(h.edges) == np.asarray(g.edges))
            )
            if not same:
                raise ValueError(
                    "the results to merge have histograms of different times or bins"
                )
            histogram = h.merge(g)
        else:
            histogram = None
        mean, var, skewness, kurtosis = _merge_statistics(
            _summary_of(self), _summary_of(other)
        )
        kept = [r.trajectories for r in (self, other)]
        whole = all(
            k is not None and k.shape[0] == r.n
            for k, r in zip(kept, (self, other), strict=True)
        )
        return dataclasses.replace(
            self,
            mean=mean,
            var=var,
            _skewness=skewness,
            _kurtosis=kurtosis,
            samples=jnp.concatenate([self.samples, other.samples]),
            trajectories=jnp.concatenate(kept) if whole else None,
            histogram=histogram,
            n=self.n + other.n,
        )

    def quantile(
        self, q: float | Float[ArrayLike, " levels"]
    ) -> Float[Array, "levels times states"]:
        """The sample quantiles at levels `q` per time and state, exact (linear
        interpolation between order statistics, numpy's default), from the
        kept trajectories of all `n` samples.

        **Raises:** `ValueError` when the trajectories were not kept; a streamed
        histogram gives quantiles at its times to a bin width
        (`histogram.quantile`)."""
        levels = check_levels(q)
        if self.trajectories is None or self.trajectories.shape[0] != self.n:
            raise ValueError(
                "exact quantiles need every trajectory: run monte_carlo with "
                "keep_trajectories=True, or stream a histogram "
                "(histogram=(times, edges)) and use result.histogram.quantile"
            )
        # On the host: numpy's selection is linear in n, XLA's CPU sort is not.
        quantiles = np.quantile(np.asarray(self.trajectories), levels, axis=0)
        return on_device(quantiles, private=True)


def _statistics(t, y: Float[Array, "states batch"], args):
    """Moments of a chunk's states `y` at output time `t` (as `solve_ensemble`
    calls a `reduce`), and their histogram if `t` is a histogram time (zeros
    at the other times)."""
    weights, hist = args
    moments = Moments.of(y, weights, axis=-1)
    if hist is None:
        return moments, None
    _, times, edges = hist
    edges = jnp.broadcast_to(edges, (y.shape[0], edges.shape[-1]))
    counts = jax.lax.cond(
        jnp.any(times == t),
        lambda: Histogram.of(y.T[:, None], weights, t[None], edges).counts[0],
        lambda: jnp.zeros((y.shape[0], edges.shape[-1] + 1), y.dtype),
    )
    return moments, counts


@eqx.filter_jit
def _chunk(stacked, hist):
    """The `Moments` and `Histogram` of a chunk from `_statistics` stacked over
    the output times."""
    moments, counts = stacked
    moments = eqx.tree_at(lambda m: m.count, moments, moments.count[0])
    if hist is None:
        return moments, None
    index, times, edges = hist
    edges = jnp.broadcast_to(edges, (moments.mean.shape[-1], edges.shape[-1]))
    return moments, Histogram(times, edges, counts[index])


# The chunk loop's small steps, each one compiled call (eagerly, each of their
# operations is a compilation per shape).
_std = eqx.filter_jit(safe_sqrt)
_chunk_of = eqx.filter_jit(_chunk)
_merge = eqx.filter_jit(lambda a, b: a.merge(b))


def _summary_of(result: MonteCarloResult) -> tuple:
    """A result's count and statistics, as arrays for `_merge_statistics`."""
    n = jnp.asarray(float(result.n), result.var.dtype)
    return n, result.mean, result.var, result._skewness, result._kurtosis


@eqx.filter_jit
def _merge_statistics(a: tuple, b: tuple):
    """The mean, variance, skewness and kurtosis of two results' samples
    together (`_summary_of` each): their `Moments`, `M2 = (n - 1) var` and
    `M3`, `M4` from the skewness and kurtosis (0 where the output is
    constant), merged."""

    def moments(n, mean, var, skewness, kurtosis):
        m2 = (n - 1.0) * var
        return Moments(
            n, mean, m2, skewness * m2**1.5 / jnp.sqrt(n), kurtosis * m2**2 / n
        )

    merged = moments(*a).merge(moments(*b))
    return merged.mean, merged.var, *merged.standardised()


def _merged(a, b):
    """`a` merged with `b` (either `Moments` or `Histogram`; `b` if `a` is `None`
    or both are)."""
    return b if a is None else _merge(a, b)


_summary = eqx.filter_jit(lambda m: (m.mean, m.var, *m.standardised()))


@eqx.filter_jit
def _samples(distributions, dependence, u: Float[Array, "n dim"]):
    """Physical values at points `u` of the unit cube (each law's inverse CDF,
    through the copula if dependent), as columns and stacked, in one compiled
    call."""
    columns = physical_columns(distributions, dependence, u)
    return columns, jnp.stack(columns, axis=-1)


@eqx.filter_jit
def _statistics_of(ts, ys: Float[Array, "batch times states"], args):
    """`_statistics` of kept trajectories."""
    return _chunk(save_each(lambda t, y: _statistics(t, y, args), ts, ys), args[1])


def _merge_processes(moments, counts, histogram: bool):
    """Every process's moments (and histogram), gathered and merged in process
    order, so all processes return the same statistics."""
    from jax.experimental import multihost_utils

    fields = jax.tree.leaves(moments)
    arrays = fields + [counts.counts] if histogram else fields
    gathered = [
        np.asarray(multihost_utils.process_allgather(x, tiled=False)) for x in arrays
    ]
    tree = jax.tree.structure(moments)
    parts = gathered[: len(fields)]
    merged = None
    for p in range(parts[0].shape[0]):
        part = jax.tree.unflatten(tree, [jnp.asarray(x[p]) for x in parts])
        merged = part if merged is None else merged.merge(part)
    if histogram:
        total = jnp.asarray(gathered[-1].sum(axis=0))
        counts = Histogram(counts.times, counts.edges, total)
    return merged, counts


def _check_histogram(problem: Problem, histogram):
    """`(indices into ts, times, edges)` from the user's `(times, edges)`."""
    if not (isinstance(histogram, tuple) and len(histogram) == 2):
        raise TypeError(
            "`histogram` must be a tuple (times, edges): output times and bin edges "
            f"(one row per state, or one row for all), got {type(histogram)}"
        )
    times = np.atleast_1d(np.asarray(histogram[0], dtype=float))
    edges = np.asarray(histogram[1], dtype=float)
    ts = np.asarray(problem.ts)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"histogram times must be a 1-D array, got {times.shape}")
    index = np.abs(ts[None] - times[:, None]).argmin(axis=1)
    scale = max(abs(ts[-1]), abs(ts[0]), 1.0)
    off = np.abs(ts[index] - times) > 1e-9 * scale
    if off.any():
        raise ValueError(
            f"histogram times must be output times of the problem (`ts`); "
            f"{times[off][0]!r} is not"
        )
    if edges.ndim not in (1, 2) or edges.shape[-1] < 2:
        raise ValueError(
            f"histogram edges must have shape (bins + 1,) or (states, bins + 1) "
            f"with at least one bin, got {edges.shape}"
        )
    if not np.all(np.isfinite(edges)) or not np.all(np.diff(edges, axis=-1) > 0):
        raise ValueError("histogram edges must be finite and strictly increasing")
    if edges.ndim == 2 and isinstance(problem.model, AbstractModel):
        states = state_shape(problem.model)[0]
        if edges.shape[0] != states:
            raise ValueError(
                f"histogram edges have {edges.shape[0]} rows, the model has "
                f"{states} states"
            )
    return jnp.asarray(index), jnp.asarray(ts[index]), jnp.asarray(edges)


def _physical_memory() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def _check_memory(problem: Problem, n: int, keep: int) -> None:
    """Refuse, before drawing anything, a run whose samples (three float64
    copies of `(n, dim)`: unit points, standard and physical values) and kept
    trajectories (`(keep, times, states)`, twice: the chunks and their
    concatenation) exceed this machine's memory."""
    total = _physical_memory()
    if total is None:
        return
    n_states = (
        int(np.prod(state_shape(problem.model)))
        if isinstance(problem.model, AbstractModel)
        else len(problem.model.output_names or ()) or 1
    )
    samples = 3 * 8 * n * problem.dim
    kept = 2 * 8 * keep * problem.ts.shape[0] * n_states
    if samples + kept > total:
        raise ValueError(
            f"monte_carlo(n={n}, keep_trajectories={keep}) needs about "
            f"{(samples + kept) / 2**30:.1f} GiB ({samples / 2**30:.1f} GiB of "
            f"samples, {kept / 2**30:.1f} GiB of kept trajectories) and this "
            f"machine has {total / 2**30:.1f} GiB: lower `n`, keep fewer "
            "trajectories (keep_trajectories=m), or take histograms "
            "(histogram=...) instead of trajectories"
        )


def _qoi_moments(ys: Float[Array, "batch times states"], args):
    """The chunk's QoI values `(batch,)` and their `Moments` (shape `(1, 1)`:
    one time, one state), padding dropped by its weights (a reduction of
    `solve_ensemble(..., reduce_at_times=False)`)."""
    weights, qoi_args = args
    values = member_values(ys, qoi_args)
    return Moments.of(values[:, None, None], weights, axis=0), values


def _solve_one(problem, columns, span, n, chunk, keep, hist, mesh, qoi, xp):
    """The chunk `span` (`start`, `stop`) of the samples `columns`: its moments,
    histogram counts and kept trajectories (`None` if none)."""
    start, stop = span
    block = tuple(c[start:stop] for c in columns)
    # A host model simulates every member it is given: it gets no padding.
    size = stop - start if isinstance(problem.model, AbstractHostModel) else chunk
    weights = (xp.arange(size) < stop - start).astype(columns[0].dtype)
    if size > stop - start:
        block = tuple(xp.pad(c, (0, size - stop + start), mode="edge") for c in block)
    labels = [f"sample {min(start + k, stop - 1)}" for k in range(size)]
    kept = None
    try:
        if qoi is not None:
            qoi_args = (qoi, problem.ts, problem.model, problem.names, block)
            m, values = solve_ensemble(
                problem,
                block,
                labels=labels,
                reduce=_qoi_moments,
                reduce_args=(weights, qoi_args),
                reduce_at_times=False,
                across_processes=mesh,
            )
            h = None
            if start < keep:
                kept = values[: min(stop, keep) - start, None, None]
        elif start < keep:
            ys = solve_ensemble(problem, block, labels=labels)
            m, h = _statistics_of(problem.ts, ys, (weights, hist))
            kept = ys[: min(stop, keep) - start]
        else:
            stacked = solve_ensemble(
                problem,
                block,
                labels=labels,
                reduce=_statistics,
                reduce_args=(weights, hist),
                across_processes=mesh,
            )
            m, h = _chunk_of(stacked, hist)
    except SolveError as err:
        raise SolveError(
            f"monte_carlo stopped at the first chunk with a failed solve "
            f"(samples {start} to {stop - 1} of {n}; later chunks are not "
            f"reported, so other samples may fail too): {err}"
        ) from None
    return m, h, kept


def _workers(threads, problem, columns, mesh, n_spans) -> int:
    """How many chunks are solved at once: `threads` (by default the cores
    this process may use), else one (traced samples, a host model, chunks
    sharded over the processes' mesh); `thread_pool` has the devices' say."""
    if (
        n_spans < 2
        or mesh
        or any(map(is_traced, columns))
        or isinstance(problem.model, AbstractHostModel)
    ):
        return 1
    if threads is None:
        threads = cores()
    return max(1, min(threads, n_spans))


def _solve_chunks(
    problem, columns, n, chunk, keep, hist, mesh, meter, bar, qoi, threads
):
    """This process's chunks of the samples `columns`: merged moments and
    histogram counts, and the kept trajectories' blocks (with `qoi`, its
    values `(k, 1, 1)`). With several `_workers`, the chunks are solved from
    that many threads, but the first chunk of a program this process has not
    compiled yet (kept trajectories, or moments only) is solved alone, so that
    it compiles once. The chunks are merged in their order either way (the
    same bits), and a failed solve is reported for the first chunk that has
    one."""
    processes, rank = jax.process_count(), jax.process_index()
    # Concrete samples are cut into chunks on the host.
    xp = jnp if any(map(is_traced, columns)) else np
    columns = tuple(xp.asarray(c) for c in columns)
    spans = [
        (start, min(start + chunk, n))
        for index, start in enumerate(range(0, n, chunk))
        if mesh or index % processes == rank  # else another process's chunk
    ]
    merged = [None, None, []]

    def solve(span):
        return _solve_one(problem, columns, span, n, chunk, keep, hist, mesh, qoi, xp)

    def merge(span, out):
        merged[0], merged[1] = _merged(merged[0], out[0]), _merged(merged[1], out[1])
        if out[2] is not None:
            merged[2].append(out[2])
        meter.update(bar, span[1], f"{span[1]}/{n} samples")

    workers = _workers(threads, problem, columns, mesh, len(spans))
    pool = thread_pool(workers)
    if pool is None:
        for span in spans:
            merge(span, solve(span))
        return tuple(merged)
    kinds = [qoi is None and start < keep for start, _ in spans]
    keys = {kind: _program_key(problem, chunk, kind, qoi, hist) for kind in kinds}
    futures = []
    try:
        for k, span in enumerate(spans):
            key = keys[kinds[k]]
            if (key is not None and key in _SOLVED) or (
                k > 0 and kinds[k] == kinds[k - 1]
            ):
                futures.append((span, pool.submit(solve, span)))
                # A few chunks ahead of the merge: a meter moves on, and
                # finished chunks are not held.
                while len(futures) > 2 * workers:
                    merge(*_result(futures.pop(0)))
                continue
            while futures:  # the chunks before it, in order
                merge(*_result(futures.pop(0)))
            merge(span, solve(span))
            if key is not None:
                if len(_SOLVED) >= _SOLVED_KEPT:
                    _SOLVED.clear()
                _SOLVED.add(key)
        while futures:
            merge(*_result(futures.pop(0)))
    except BaseException:
        for _, future in futures:
            future.cancel()
        # The pool is the process's: the chunks it runs finish before the raise.
        concurrent.futures.wait([future for _, future in futures])
        raise
    return tuple(merged)


# The chunk programs this process has compiled (`_program_key`): their first
# chunk need not be solved alone. At most `_SOLVED_KEPT` are kept: the keys
# hold the models' static fields.
_SOLVED: set = set()
_SOLVED_KEPT = 256


def _program_key(problem, chunk: int, kind: bool, qoi, hist):
    """What a chunk's compiled solve depends on: the structure and array
    shapes of the problem, QoI and histogram, the chunk size and whether it
    keeps trajectories (`None` if unhashable: always solved alone first)."""
    leaves, treedef = jax.tree.flatten((problem, qoi, hist))
    shapes = tuple(
        (getattr(x, "shape", ()), str(getattr(x, "dtype", type(x)))) for x in leaves
    )
    key = (treedef, shapes, chunk, kind)
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _result(pair):
    span, future = pair
    return span, future.result()


# A run of fewer samples than `chunk_size` solves them in one padded batch of
# the next power of two from this, so that other small `n` share its
# compilation (64, 128, 256 and 512 with the default `chunk_size`).
_SMALL_BATCH = 64


def monte_carlo(
    problem: Problem,
    n: int,
    sampler: AbstractSampler | str = "random",
    key: PRNGKeyArray | None = None,
    *,
    chunk_size: int | None = None,
    keep_trajectories: bool | int = False,
    histogram: tuple | None = None,
    progress: bool | AbstractProgressMeter = False,
    across_processes: str = "chunks",
    qoi: AbstractQoI | None = None,
    threads: int | None = None,
) -> MonteCarloResult:
    """Monte Carlo estimate of the trajectories' mean and variance.

    **Arguments:**

    - `problem`: the `Problem`.
    - `n`: number of samples (>= 2).
    - `sampler`: an `AbstractSampler`: `RandomSampler()`, `LatinHypercube()`,
      `Stratified()` or `Sobol()`, or its shorthand `"random"` (default),
      `"lhs"`, `"stratified"` or `"sobol"`.
    - `key`: a `jax.random` key; the same key gives the same samples.
    - `chunk_size`: samples solved per batch; by default 512 on one device and
      4096 when the batch is sharded over several.
      Every batch has this size, or for fewer samples the next power of two
      from 64 (batches are padded), so repeated calls compile once and a sweep
      over `n` compiles its solve for a few sizes only (`chunk_size=n` solves
      exactly `n`, no padding). A host model (`vehpc.AbstractHostModel`)
      simulates exactly the `n` samples, its last batch the rest. Moments are
      merged across batches, so memory does not grow with the trajectories
      unless `keep_trajectories` (only the `(n, dim)` samples are kept). The
      defaults keep a chunk's stage arrays in cache on one device and give
      each of several devices enough work (`benchmarks/README.md`).
    - `keep_trajectories`: also return the trajectories: `True` for every
      sample, an int `m` for the first `m` samples only (memory grows with `m`,
      not `n`: the others are reduced to moments inside the solve).
    - `histogram`: `(times, edges)` to also stream a `Histogram` of every state
      at those output times, with bin `edges` of shape `(bins + 1,)` (shared by
      the states) or `(states, bins + 1)`; values outside count in an underflow
      and an overflow bin.
    - `progress`: a progress meter of the solved samples, e.g.
      `TextProgressMeter()` (also `True`) or `TqdmProgressMeter()`; `False`
      (default) shows nothing.
    - `qoi`: optional `vehpc.qoi` quantity: the statistics of this scalar of
      each trajectory instead, computed in the solve (no trajectories kept;
      `keep_trajectories` keeps its values, `(m, 1, 1)`); the result then has
      one time (the last) and one state, as `gpc(..., qoi=...)`'s. Not with
      `histogram`.
    - `threads`: on a CPU, how many chunks are solved at once, from that many
      threads (XLA runs each chunk's solve on one core). Default: the cores
      this process may use; `1` solves them one after the other. A first
      call solves its first chunk alone (it compiles the solve). The result
      is the same bits for any `threads`: the chunks are merged in their
      order. A run of one chunk, under a JAX transformation, of a host model,
      with chunks sharded over several devices or not on a CPU, or from a
      thread with JAX settings of its own (`with jax.enable_x64(False):`)
      solves one chunk at a time.
    - `across_processes`: how a run spans several processes (after
      `jax.distributed.initialize(...)`; ignored in one process), `"chunks"` or
      `"mesh"`, below.

    **Returns:** a `MonteCarloResult`.

    **Several processes.** Every process draws the same samples (same `key`)
    and returns the same result, equal to a one-process run to rounding.

    - `"chunks"` (default): process `r` solves the chunks `i` with
      `i % jax.process_count() == r`, sharding each over its own devices, and
      the moments and histograms of all processes are gathered and merged in
      process order. The processes communicate once, at the end.
    - `"mesh"`: every chunk is one global array sharded over the global mesh of
      all processes' devices (`chunk_size` must divide over
      `jax.device_count()`), and XLA's collectives sum the moments across
      processes. The stacked layout's shared step then needs one reduction
      over all devices per step, so `"mesh"` is for devices with a fast
      interconnect (GPUs), `"chunks"` for CPU hosts (`benchmarks/README.md`).
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"`problem` must be a vehpc.Problem, got {type(problem)}")
    n = check_int("n", n, 2)
    if chunk_size is None:
        chunk_size = 512 if jax.local_device_count() == 1 else 4096
    chunk_size = check_int("chunk_size", chunk_size, 1)
    if threads is not None:
        threads = check_int("threads", threads, 1)
    if across_processes not in ("chunks", "mesh"):
        raise ValueError(
            f"`across_processes` must be 'chunks' or 'mesh', got {across_processes!r}"
        )
    if isinstance(keep_trajectories, bool):
        keep = n if keep_trajectories else 0
    else:
        keep = min(check_int("keep_trajectories", keep_trajectories, 0), n)
    if qoi is not None:
        if histogram is not None:
            raise ValueError(
                "`histogram` bins the trajectories' states, `qoi` replaces them by "
                "one scalar: give one (keep_trajectories=True keeps the QoI's "
                "values for `quantile`)"
            )
        qoi = checked_qoi(qoi, problem)
    hist = None if histogram is None else _check_histogram(problem, histogram)
    sampler = sampler_of(sampler)
    meter = progress_meter_of(progress)
    check_key(key)
    _check_memory(problem, n, keep)
    u = sampler(key, n, problem.dim)
    columns, samples = _samples(problem.distributions, problem.dependence, u)
    if isinstance(problem.model, AbstractHostModel):
        chunk = min(chunk_size, n)
    else:
        chunk = min(chunk_size, max(_SMALL_BATCH, 1 << (n - 1).bit_length()))
    processes = jax.process_count()
    mesh = processes > 1 and across_processes == "mesh"
    if mesh and chunk % jax.device_count():
        raise ValueError(
            f"with across_processes='mesh' the chunk size ({chunk}) must divide "
            f"over the {jax.device_count()} devices of all processes"
        )
    if processes > 1 and not mesh and -(-n // chunk) < processes:
        raise ValueError(
            f"n = {n} in chunks of {chunk} gives fewer chunks than the "
            f"{processes} processes; lower `chunk_size`"
        )
    if processes > 1 and keep:
        raise ValueError(
            "`keep_trajectories` is not available when the run spans several "
            "processes (jax.distributed); each process would hold only its chunks"
        )
    bar = meter.start("monte_carlo", n)
    try:
        moments, counts, kept = _solve_chunks(
            problem, columns, n, chunk, keep, hist, mesh, meter, bar, qoi, threads
        )
    finally:
        meter.close(bar)
    if processes > 1 and not mesh:
        moments, counts = _merge_processes(moments, counts, hist is not None)
    mean, var, skewness, kurtosis = _summary(moments)
    return MonteCarloResult(
        mean=mean,
        var=var,
        _skewness=skewness,
        _kurtosis=kurtosis,
        samples=samples,
        trajectories=jnp.concatenate(kept) if keep else None,
        histogram=counts,
        ts=problem.ts if qoi is None else problem.ts[-1:],
        n=n,
        names=problem.names,
        sampler=sampler,
        state_names=problem.state_names if qoi is None else None,
    )
