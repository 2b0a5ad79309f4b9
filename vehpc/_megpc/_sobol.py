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


def sobol(result, window=None):
    """First-order, closed second-order and total indices of `result` (a
    `MEgPCResult`) at every time and state, or aggregated over the time
    `window` (`(1, states)`), as `vehpc.SobolIndices`."""
    dim = result.basis.dim
    builder = LocalBuilder(result.distributions, result.basis.order, TensorGauss())
    index = result.basis.multiindex
    if window is None:

        def aggregate(x):
            return x

    else:
        weights = on_device(window_weights(np.asarray(result.ts), window))

        def aggregate(x):
            return jnp.tensordot(weights, x, axes=1)[None]

    mean, var = result.mean, aggregate(result.var)
    total_sq = aggregate(
        jnp.tensordot(
            on_device(result._probabilities()), jnp.sum(result.coefficients**2, 1), 1
        )
    )
    positive = var > DETERMINISTIC**2 * total_sq
    denom = jnp.where(positive, var, 1.0)

    def closed(subset: tuple[int, ...]):
        if len(subset) == dim:
            return var
        others = [i for i in range(dim) if i not in subset]
        terms = on_device(np.all(index[:, others] == 0, axis=1).astype(float))
        points, weights, holds = _cells(result, subset, builder)
        return aggregate(
            _conditional_variance(
                result, *map(on_device, (points, weights, holds)), terms, mean
            )
        )

    def share(v):
        return jnp.where(positive, v / denom, 0.0)

    names = result.names
    single = {i: closed((i,)) for i in range(dim)}
    first = {names[i]: share(single[i]) for i in range(dim)}
    total = {
        names[i]: share(var - closed(tuple(j for j in range(dim) if j != i)))
        for i in range(dim)
    }
    second = {
        (names[i], names[j]): share(closed((i, j)) - single[i] - single[j])
        for i, j in itertools.combinations(range(dim), 2)
    }
    return SobolIndices(first, total, second)
