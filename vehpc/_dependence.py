"""Dependent inputs: the Gaussian copula (Nataf transform).

The methods work in independent standard variables (the germs). With a
`GaussianCopula` the germs are independent standard normals `z`, and the inputs
are

    X_i = F_i^-1(Phi(w_i)),   w = L z,   L L^T = R,

with `F_i` the marginal laws and `R` the correlation of the normal scores
`w_i = Phi^-1(F_i(X_i))` (Nataf 1962; Lebrun & Dutfoy 2009). Monte Carlo samples
this law exactly; gPC and MEgPC expand in Hermite polynomials of `z`, so a
marginal that is not normal enters through the nonlinear map `F_i^-1(Phi(.))`,
not through its own family: the expansion converges more slowly than the
marginal's own chaos would for independent inputs (for uniform marginals
slowly, where Legendre converges spectrally). `L` is lower triangular,
so `z_1` is `X_1`'s score and `z_k` what `X_k` adds given `X_1 .. X_k-1`: Sobol
indices of the germs are of the inputs in their order, each given the ones
before it.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._misc import is_traced

# Symmetry and unit diagonal are checked to this absolute tolerance.
_TOLERANCE = 1e-12


class GaussianCopula(eqx.Module):
    """Dependence of the uncertain inputs through a Gaussian copula.

    **Arguments:**

    - `correlation`: `(d, d)`, the correlation matrix of the inputs' normal
      scores `Phi^-1(F_i(X_i))`, in the order of `Problem`'s `uncertain`:
      symmetric, unit diagonal, positive definite. For normal marginals it is
      the inputs' own correlation; for others the inputs' (Pearson)
      correlation is somewhat smaller in magnitude.

    Used as `vp.Problem(model, uncertain, ts, dependence=vp.GaussianCopula(r))`.
    `correlation` may be traced (`jax.grad` with respect to it); it is then
    not checked.
    """

    correlation: Float[Array, "d d"]
    cholesky: Float[Array, "d d"]

    def __init__(self, correlation: Float[ArrayLike, "d d"]):
        if not is_traced(correlation):
            _check(np.asarray(correlation, dtype=float))
        self.correlation = jnp.asarray(correlation, dtype=float)
        self.cholesky = jnp.linalg.cholesky(self.correlation)

    @property
    def dim(self) -> int:
        return self.correlation.shape[0]

    def scores(self, z: Float[Array, "*n d"]) -> Float[Array, "*n d"]:
        """The inputs' normal scores `w = L z` at independent germs `z`."""
        return z @ self.cholesky.T


def _check(r: np.ndarray) -> None:
    if r.ndim != 2 or r.shape[0] != r.shape[1] or r.shape[0] < 2:
        raise ValueError(
            f"`correlation` must be a square matrix of at least 2 x 2, got shape "
            f"{r.shape}"
        )
    if not np.all(np.isfinite(r)):
        raise ValueError("`correlation` must be finite")
    if np.max(np.abs(r - r.T)) > _TOLERANCE:
        raise ValueError("`correlation` must be symmetric")
    if np.max(np.abs(np.diag(r) - 1.0)) > _TOLERANCE:
        raise ValueError(f"`correlation` must have a unit diagonal, got {np.diag(r)}")
    smallest = float(np.linalg.eigvalsh(r)[0])
    if not smallest > 1e-12:
        raise ValueError(
            f"`correlation` must be positive definite; its smallest eigenvalue is "
            f"{smallest:.3g}"
        )
