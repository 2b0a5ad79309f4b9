"""Multivariate orthonormal bases on total-degree (paper eq 8) or truncated
index sets."""

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._multiindex import AbstractTruncation, truncation_of
from ._polynomials import AbstractPolynomials


class PolynomialBasis(eqx.Module):
    """Products of univariate orthonormal polynomials, one family per dimension.

    Term `j` is `prod_i p_{alpha_ji}(xi_i)` for the multi-index `alpha_j`; the
    terms follow `total_degree`'s graded order, so term 0 is the constant and
    `(q+p)!/(q!p!)` terms span total degree `p` in `q` dimensions. Orthonormal
    under the product of the families' probability measures. `order` is an
    integer total degree or an `AbstractTruncation` (e.g. `vehpc.Hyperbolic`),
    which keeps a subset of those terms; `order` is then its largest degree.
    """

    families: tuple[AbstractPolynomials, ...]
    order: int = eqx.field(static=True)
    _indices: tuple[tuple[int, ...], ...] = eqx.field(static=True)

    def __init__(
        self,
        families: Sequence[AbstractPolynomials],
        order: int | AbstractTruncation,
    ):
        self.families = tuple(families)
        truncation = truncation_of(order)
        self.order = truncation.order
        self._indices = tuple(
            map(tuple, truncation.indices(len(self.families)).tolist())
        )

    @property
    def multiindex(self) -> np.ndarray:
        """Integer array `(n_terms, dim)` of the terms' degrees per dimension."""
        return np.asarray(self._indices, dtype=int).reshape(-1, self.dim)

    @property
    def dim(self) -> int:
        return len(self.families)

    @property
    def n_terms(self) -> int:
        return len(self._indices)

    def __call__(
        self, xi: Float[ArrayLike, "*batch dim"]
    ) -> Float[Array, "*batch terms"]:
        """Every basis term at the standard points `xi` (one compiled call
        when called eagerly)."""
        return _values(self, jnp.asarray(xi))

    def _columns(self) -> np.ndarray:
        """`(n_terms, factors)`: each term's columns of `__call__`'s table, its
        dimensions of nonzero degree in order, padded with column 0 (the 1)."""
        index = self.multiindex
        width = max(1, int(np.max(np.count_nonzero(index, axis=1), initial=0)))
        columns = np.zeros((self.n_terms, width), dtype=int)
        for j, row in enumerate(index):
            (dims,) = np.nonzero(row)
            columns[j, : dims.size] = 1 + dims * (self.order + 1) + row[dims]
        return columns

    def degree_of(self) -> np.ndarray:
        """Total degree of each term."""
        return self.multiindex.sum(axis=1)


@eqx.filter_jit
def _values(basis: PolynomialBasis, xi: Float[Array, "*batch dim"]):
    values = [f(xi[..., i], basis.order) for i, f in enumerate(basis.families)]
    # Column 0 is 1; then each dimension's p_0, ..., p_order. A term is the
    # product of its columns over the dimensions of nonzero degree only
    # (p_0 = 1 exactly): min(dim, order) factors, not dim.
    ones = jnp.ones(xi.shape[:-1] + (1,), values[0].dtype)
    table = jnp.concatenate([ones, *values], axis=-1)
    columns = basis._columns()
    out = table[..., columns[:, 0]]
    for k in range(1, columns.shape[1]):
        out = out * table[..., columns[:, k]]
    return out
