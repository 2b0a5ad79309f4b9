"""Sobol indices of a piecewise expansion, exact.

For a set `A` of dimensions, `E[f | u_A]` over the partition is, at a point of
the `A`-faces, the sum over the elements whose box holds it of the element's
probability in the other dimensions times its terms that depend on `A` only
(the others have mean zero under the element's conditional law). It is a
polynomial on each cell of the grid that every element edge in the `A`
dimensions cuts, so `Var(E[f | u_A])` is exact by a tensor Gauss rule of the
inputs' laws conditioned on each cell (`order + 1` points a dimension, from the
elements' own conditional families). First-order, closed second-order and
total indices follow (`S_Ti = 1 - Var(E[f | u_~i]) / Var f`).
"""

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._collocation import TensorGauss
from .._misc import on_device
from .._statistics import DETERMINISTIC, SobolIndices, window_weights
from ._local import LocalBuilder, axis_rules, element_basis

# The most quadrature points of one conditional variance (`A`'s cells times
# their rule's points).
_MAX_POINTS = 2**16


def _axis_rules(builder: LocalBuilder, i: int, edges: np.ndarray, order: int):
    """Per segment of `edges` in dimension `i`: the standard points `(s,
    order + 1)`, weights (summing to the segment's probability) and the
    segments' midpoints in `u`."""
    lo, hi = edges[:-1], edges[1:]
    points, weights = axis_rules(builder, i, lo, hi, order)
    return points, weights * (hi - lo)[:, None], 0.5 * (lo + hi)


def _cells(result, subset: tuple[int, ...], builder: LocalBuilder):
    """The quadrature of `Var(E[f | u_subset])`: standard points `(N, d)`
    (the other dimensions at 0: their terms are masked), weights `(N,)`, and
    which elements hold each point `(K, N)` times their probability in the
    other dimensions."""
    low = np.stack([e.low for e in result.elements])
    high = np.stack([e.high for e in result.elements])
    order, dim = result.basis.order, result.basis.dim
    axes = []
    for i in subset:
        edges = np.unique(np.concatenate([low[:, i], high[:, i]]))
        axes.append(_axis_rules(builder, i, edges, order))
    n_points = int(np.prod([a[0].size for a in axes]))
    if n_points > _MAX_POINTS:
        raise ValueError(
            f"the Sobol indices of dimensions {subset} need {n_points} quadrature "
            f"points over the partition's cells (more than {_MAX_POINTS})"
        )
    points = np.zeros((n_points, dim))
    weights = np.ones(n_points)
    mids = np.zeros((n_points, len(subset)))
    # Every cell and rule point: the product over the subset's axes.
    index = list(itertools.product(*[range(a[0].size) for a in axes]))
    for j, (i, (x, w, mid)) in enumerate(zip(subset, axes, strict=True)):
        flat = np.asarray([k[j] for k in index])
        points[:, i] = x.ravel()[flat]
        weights *= w.ravel()[flat]
        mids[:, j] = np.repeat(mid, x.shape[1])[flat]
    sub = list(subset)
    inside = np.all(
        (low[:, None, sub] <= mids[None]) & (mids[None] <= high[:, None, sub]), axis=-1
    )
    others = [i for i in range(dim) if i not in subset]
    share = np.prod(high[:, others] - low[:, others], axis=1)
    return points, weights, inside * share[:, None]


@eqx.filter_jit
def _conditional_variance(result, points, weights, holds, terms, mean):
    """`sum_n w_n (E[f | u_A](x_n) - mean)^2`, elements one at a time."""
    order = result.basis.order

    def add(total, k):
        z = (points - result.local_shift[k][None]) / result.local_scale[k][None]
        phi = element_basis(result.local_a[k], result.local_b[k], order)(z)
        values = jnp.tensordot(phi * terms[None], result.coefficients[k], axes=1)
        return total + holds[k][:, None, None] * values, None

    shape = points.shape[:1] + result.coefficients.shape[2:]
    conditional, _ = jax.lax.scan(
        add, jnp.zeros(shape, weights.dtype), jnp.arange(holds.shape[0])
    )
    return jnp.tensordot(weights, (conditional - mean[None]) ** 2, axes=1)


def _aggregated(x, aggregate):
    """`x` `(times, states)`, or its integral over the times `(1, states)`."""
    return x if aggregate is None else jnp.tensordot(aggregate, x, axes=1)[None]


@eqx.filter_jit
def _indices(probabilities, coefficients, var, aggregate, closed, pairs):
    """The indices from the closed conditional variances `closed`: each
    dimension's, then each one's complement's, then each pair's in `pairs`
    (`(i, j)` tuples; `None`: all the dimensions, the variance `var`), over
    the variance; 0 where the output is deterministic. With the trapezoidal
    weights `aggregate` (not `None`), over the output times: integrated here,
    not in `_conditional_variance`, so that a window's indices reuse the
    conditional variances' programs."""
    closed = tuple(_aggregated(var if v is None else v, aggregate) for v in closed)
    var = _aggregated(var, aggregate)
    total_sq = jnp.tensordot(probabilities, jnp.sum(coefficients**2, 1), 1)
    positive = var > DETERMINISTIC**2 * _aggregated(total_sq, aggregate)
    denom = jnp.where(positive, var, 1.0)

    def share(v):
        return jnp.where(positive, v / denom, 0.0)

    dim = (len(closed) - len(pairs)) // 2
    single, complement, pair = closed[:dim], closed[dim : 2 * dim], closed[2 * dim :]
    first = tuple(share(v) for v in single)
    total = tuple(share(var - v) for v in complement)
    second = tuple(
        share(v - single[i] - single[j]) for v, (i, j) in zip(pair, pairs, strict=True)
    )
    return first, total, second


def sobol(result, window=None):
    """First-order, closed second-order and total indices of `result` (a
    `MEgPCResult`) at every time and state, or aggregated over the time
    `window` (`(1, states)`), as `vehpc.SobolIndices`."""
    dim = result.basis.dim
    builder = LocalBuilder(result.distributions, result.basis.order, TensorGauss())
    index = result.basis.multiindex
    aggregate = None
    if window is not None:
        aggregate = on_device(window_weights(np.asarray(result.ts), window))
    mean = result.mean

    def closed(subset: tuple[int, ...]):
        if len(subset) == dim:
            return None  # the variance itself
        others = [i for i in range(dim) if i not in subset]
        terms = on_device(np.all(index[:, others] == 0, axis=1).astype(float))
        points, weights, holds = _cells(result, subset, builder)
        cells = map(on_device, (points, weights, holds))
        return _conditional_variance(result, *cells, terms, mean)

    pairs = list(itertools.combinations(range(dim), 2))
    subsets = [(i,) for i in range(dim)]
    subsets += [tuple(j for j in range(dim) if j != i) for i in range(dim)]
    first, total, second = _indices(
        on_device(result._probabilities()),
        result.coefficients,
        result.var,
        aggregate,
        tuple(closed(subset) for subset in subsets + pairs),
        tuple(pairs),
    )
    names = result.names
    return SobolIndices(
        dict(zip(names, first, strict=True)),
        dict(zip(names, total, strict=True)),
        {(names[i], names[j]): v for (i, j), v in zip(pairs, second, strict=True)},
    )
