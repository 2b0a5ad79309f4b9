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
        """Every basis term at the standard points `xi`."""
        xi = jnp.asarray(xi)
        index = self.multiindex
        out = 1.0
        for i, family in enumerate(self.families):
            values = family(xi[..., i], self.order)
            out = out * values[..., index[:, i]]
        return jnp.broadcast_to(out, xi.shape[:-1] + (self.n_terms,))

    def degree_of(self) -> np.ndarray:
        """Total degree of each term."""
        return self.multiindex.sum(axis=1)
