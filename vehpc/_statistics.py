"""Shared statistics helpers: a gradient-safe sqrt, mergeable moments, streamed
histograms and surrogates' quantiles."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.stats
import numpy as np
from jaxtyping import Array, Float

from ._misc import check_index

# Below this share of the RMS value a variance counts as zero: the output is
# deterministic up to rounding in the projection (gPC and MEgPC statistics).
DETERMINISTIC = 1e-10


def safe_sqrt(x: Float[Array, "*shape"]) -> Float[Array, "*shape"]:
    """`sqrt(x)` for `x >= 0` whose gradient at 0 is 0 rather than inf (or NaN)."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


class SobolIndices(eqx.Module):
    """First-order, second-order and total Sobol indices: `first` and `total`
    dicts `name -> (times, states)`, `second` a dict `(name_i, name_j) ->
    (times, states)` over the pairs `i < j` in the inputs' order.

    gPC computes them from the coefficients (Sudret 2008): the share of the
    variance of the terms that depend on `name` only (first order), on exactly
    the pair (second order, the interaction beyond the two first-order shares)
    or on `name` at all (total); MEgPC from the conditional expectations over
    its partition (`vehpc._megpc._sobol`). Where the output is deterministic
    (its std below 1e-10 of its RMS value, e.g. a fixed initial state) the
    indices are reported as 0.
    """

    first: dict[str, Float[Array, "times states"]]
    total: dict[str, Float[Array, "times states"]]
    second: dict[tuple[str, str], Float[Array, "times states"]]


class Moments(eqx.Module):
    """Count, mean and sums of the second, third and fourth powers of the
    deviations from it (`M2`, `M3`, `M4`) of a stream of samples.

    Two `Moments` merge exactly (Chan, Golub & LeVeque's pairwise update, and
    for `M3`, `M4` Pebay's, Sandia report SAND2008-6212), so chunks of any size
    can be reduced one at a time in bounded memory.
    """

    count: Float[Array, ""]
    mean: Float[Array, "*shape"]
    m2: Float[Array, "*shape"]
    m3: Float[Array, "*shape"]
    m4: Float[Array, "*shape"]

    @classmethod
    def of(cls, x: Float[Array, "..."], weights=None, axis: int = 0) -> "Moments":
        """Moments of the samples of `x` along `axis` (the rows by default);
        `weights` of 0 drop samples (padding)."""
        axis = axis % x.ndim
        if weights is None:
            weights = jnp.ones(x.shape[axis], dtype=x.dtype)
        w = jnp.expand_dims(weights, tuple(d for d in range(x.ndim) if d != axis))
        count = jnp.sum(weights)
        mean = jnp.sum(w * x, axis=axis, keepdims=True) / count
        d = x - mean
        d2 = w * d**2
        sums = (jnp.sum(d2 * d**k, axis=axis) for k in range(3))
        return cls(count, jnp.squeeze(mean, axis), *sums)

    def merge(self, other: "Moments") -> "Moments":
        na, nb = self.count, other.count
        count = na + nb
        delta = other.mean - self.mean
        share = delta / count
        mean = self.mean + share * nb
        m2 = self.m2 + other.m2 + delta * share * na * nb
        m3 = (
            self.m3
            + other.m3
            + delta * share**2 * na * nb * (na - nb)
            + 3 * share * (na * other.m2 - nb * self.m2)
        )
        m4 = (
            self.m4
            + other.m4
            + delta * share**3 * na * nb * (na**2 - na * nb + nb**2)
            + 6 * share**2 * (na**2 * other.m2 + nb**2 * self.m2)
            + 4 * share * (na * other.m3 - nb * self.m3)
        )
        return Moments(count, mean, m2, m3, m4)

    @property
    def var(self) -> Float[Array, "*shape"]:
        """Unbiased sample variance, `M2 / (n - 1)`."""
        return self.m2 / (self.count - 1.0)

    def standardised(self) -> tuple[Float[Array, "*shape"], Float[Array, "*shape"]]:
        """The sample skewness `sqrt(n) M3 / M2^1.5` and kurtosis `n M4 / M2^2`
        (the moment estimators, `scipy.stats.skew` and `kurtosis(fisher=False)`
        by default); 0 where the samples are constant (`standardised_moment`)."""
        var = self.m2 / self.count
        square = var + self.mean**2
        return tuple(
            standardised_moment(m / self.count, var, square, power)
            for m, power in ((self.m3, 3), (self.m4, 4))
        )


def standardised_moment(moment, var, square, power: int):
    """`moment / var^(power / 2)`, the standardised central moment of order
    `power`; 0 where the output is deterministic: `var` not above
    `DETERMINISTIC^2` of the mean square `square` (gPC, MEgPC and Monte Carlo
    alike)."""
    positive = var > DETERMINISTIC**2 * square
    scale = jnp.where(positive, var, 1.0) ** (power / 2)
    return jnp.where(positive, moment / scale, 0.0)


class Histogram(eqx.Module):
    """Counts of a stream of samples in fixed bins, per chosen time and state.

    - `times`: the output times of the histogram, `(H,)`.
    - `edges`: bin edges per state, `(states, bins + 1)`, increasing.
    - `counts`: `(H, states, bins + 2)`; the first and last bins count the
      samples below `edges[:, 0]` and at or above `edges[:, -1]`.

    Counts of chunks add (`merge`), so a histogram streams in bounded memory.
    """

    times: Float[Array, " H"]
    edges: Float[Array, "states edges"]
    counts: Float[Array, "H states bins"]

    @classmethod
    def of(cls, x, weights, times, edges) -> "Histogram":
        """The histogram of the rows of `x` `(n, H, states)`; weights 0 drop
        rows (padding)."""
        # Bin 0 (underflow) to bins + 1 (overflow) of each value.
        index = jnp.sum(x[..., None] >= edges[None, None], axis=-1)
        bins = jnp.arange(edges.shape[-1] + 1).reshape((1,) * index.ndim + (-1,))
        onehot = (index[..., None] == bins).astype(weights.dtype)
        counts = jnp.sum(weights[:, None, None, None] * onehot, axis=0)
        return cls(times, edges, counts)

    def merge(self, other: "Histogram") -> "Histogram":
        return Histogram(self.times, self.edges, self.counts + other.counts)

    def quantile(self, q: float) -> Float[Array, "H states"]:
        """The `q`-quantile per time and state, interpolating the empirical CDF
        linearly within a bin (exact to one bin width; NaN when it falls in the
        underflow or overflow bin)."""
        total = jnp.sum(self.counts, axis=-1, keepdims=True)
        cdf = jnp.cumsum(self.counts, axis=-1) / total
        # The first bin whose cumulative share reaches q; bin j in 1..bins spans
        # edges[j - 1] to edges[j].
        j = jnp.sum(cdf < q, axis=-1)
        n_edges = self.edges.shape[-1]
        inner = (j >= 1) & (j <= n_edges - 1)
        j = jnp.clip(j, 1, n_edges - 1)
        edges = jnp.broadcast_to(self.edges, cdf.shape[:-1] + (n_edges,))

        def at(a, k):
            return jnp.take_along_axis(a, k[..., None], axis=-1)[..., 0]

        c_lo, c_hi = at(cdf, j - 1), at(cdf, j)
        width = c_hi - c_lo
        share = jnp.where(width > 0, (q - c_lo) / jnp.where(width > 0, width, 1), 0.5)
        value = at(edges, j - 1) + share * (at(edges, j) - at(edges, j - 1))
        return jnp.where(inner, value, jnp.nan)


def check_levels(q) -> np.ndarray:
    """Quantile levels `q` as a 1-D float array in [0, 1], or a `ValueError`."""
    levels = np.atleast_1d(np.asarray(q, float))
    if levels.ndim != 1 or not np.all((levels >= 0) & (levels <= 1)):
        raise ValueError(f"`q` must be levels in [0, 1], got {q!r}")
    return levels


@eqx.filter_jit
def _block(result, points, start, block: int):
    """`result(points)` at the output times `start` to `start + block`."""
    part = jax.lax.dynamic_slice_in_dim(result.coefficients, start, block, axis=-2)
    return eqx.tree_at(lambda r: r.coefficients, result, part)(points)


def quantiles_by_time(result, points, levels, block: int) -> np.ndarray:
    """The `levels`-quantiles over `points` of a surrogate `result(points)`
    `(n, times, states)`, per time and state, `(len(levels), times, states)`:
    evaluated compiled `block` output times at a time (the result's
    `coefficients` sliced along their times axis, -2, so no `n x times` array
    is held) and ranked on the host (numpy's selection is linear in `n`; XLA's
    CPU sort took 50-60 s for `10^5 x 501 x 4` values)."""
    n_times = result.coefficients.shape[-2]
    block = min(block, n_times)
    out = []
    for start in range(0, n_times, block):
        first = min(start, n_times - block)  # the last block ends at the end
        values = np.asarray(_block(result, points, jnp.asarray(first), block))
        out.append(np.quantile(values, levels, axis=0)[:, start - first :])
    return np.concatenate(out, axis=1)


def surrogate_density(result, points, time_index: int, state: int, x) -> np.ndarray:
    """The density of a surrogate's `state` at output `time_index` at the
    values `x`: a Gaussian kernel density estimate (Scott's bandwidth,
    `jax.scipy.stats.gaussian_kde`) of its values at `points`."""
    n_times, n_states = result.coefficients.shape[-2:]
    time_index = check_index("time_index", time_index, n_times)
    state = check_index("state", state, n_states)
    values = _block(result, points, jnp.asarray(time_index), 1)
    return np.asarray(_kde(values, state, np.atleast_1d(np.asarray(x, float))))


@functools.partial(jax.jit, static_argnums=1)
def _kde(values, state: int, x):
    """`jax.scipy.stats.gaussian_kde` of `values[:, 0, state]` at `x`, in one
    compiled call."""
    return jax.scipy.stats.gaussian_kde(values[None, :, 0, state]).evaluate(x[None])


def window_weights(ts: np.ndarray, window) -> np.ndarray:
    """Trapezoidal weights on the output times inside `window = (start,
    stop)`, or a `ValueError` if it holds fewer than two."""
    try:
        start, stop = (float(t) for t in window)
    except (TypeError, ValueError):
        raise ValueError(
            f"`window` must be (start, stop) times, got {window!r}"
        ) from None
    inside = (ts >= start) & (ts <= stop)
    if stop <= start or inside.sum() < 2:
        raise ValueError(
            f"`window` {window!r} must hold at least two output times of "
            f"[{ts[0]:g}, {ts[-1]:g}]"
        )
    both = inside[1:] & inside[:-1]
    dt = np.where(both, np.diff(ts), 0.0)
    weights = np.zeros_like(ts)
    weights[1:] += 0.5 * dt
    weights[:-1] += 0.5 * dt
    return weights


@eqx.filter_jit
def take_states(arrays: tuple, positions) -> tuple:
    """`x[..., positions]` of each array of `arrays` (`None` stays `None`), in
    one compiled call: eagerly, each gather is a few programs of its own."""
    return tuple(None if x is None else x[..., positions] for x in arrays)


def state_positions(
    names: tuple[str, ...] | None, state, n_states: int
) -> tuple[np.ndarray, tuple[str, ...] | None]:
    """The positions of `state` along a states axis of `n_states`, and their
    names: `state` is a name of `names` (the model's `state_names`), an
    integer index (negative from the end), or a sequence of them."""
    many = isinstance(state, (list, tuple))
    picks = list(state) if many else [state]
    if not picks:
        raise ValueError("`state` names no state")
    out = []
    for s in picks:
        if isinstance(s, str):
            if names is None or s not in names:
                known = (
                    "the model declares no state_names"
                    if names is None
                    else (f"the states are {names}")
                )
                raise ValueError(f"`state` {s!r} is not a state's name: {known}")
            out.append(names.index(s))
        elif isinstance(s, (int, np.integer)) and not isinstance(s, bool):
            if not -n_states <= s < n_states:
                raise ValueError(f"`state` {s} is out of range for {n_states} states")
            out.append(int(s) % n_states)
        else:
            raise TypeError(
                f"`state` must be a state's name, an integer or a sequence of "
                f"them, got {s!r}"
            )
    positions = np.asarray(out)
    return positions, None if names is None else tuple(names[i] for i in out)
