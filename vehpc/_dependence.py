"""Dependent inputs: the Gaussian copula (Nataf transform) and chains of
conditional laws (Rosenblatt 1952 transform, `Conditional`).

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

import inspect
from collections.abc import Callable

import equinox as eqx
import jax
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


class Conditional(eqx.Module):
    """An input whose law depends on inputs listed before it in `uncertain`
    (the chain of conditionals of the Rosenblatt transform).

    **Arguments:**

    - `law_of`: a function of the earlier inputs it depends on, named by its
      parameters, returning a vehpc distribution, e.g.
      `vp.Conditional(lambda m: vp.Normal(0.45 + 1e-4 * (m - 1500.0), 0.02))`
      for a CG height `h` given the mass `m`. It is called once per sample or
      node (vmapped, with traced scalars), so it must be written with
      `jax.numpy`.

    Monte Carlo samples the chain exactly (each input's inverse CDF at the
    earlier inputs' values). gPC and MEgPC expand in the standard variable of
    each conditional law, `X = loc(parents) + scale(parents) * xi` (paper eq 9
    at the parents' values), which is exact when the conditional law's
    standard law and family do not depend on the parents (its location and
    scale may: `Normal`, `Uniform`, `LogNormal`'s `mu`, `Weibull`'s or
    `Gamma`'s `scale`). `Problem` checks this at the parents' means and one
    standard deviation either side, and gpc and megpc refuse a chain where it
    fails.
    """

    law_of: Callable = eqx.field(static=True)
    given: tuple[str, ...] = eqx.field(static=True)

    def __init__(self, law_of: Callable):
        if not callable(law_of):
            raise TypeError(f"`law_of` must be callable, got {type(law_of).__name__}")
        parameters = list(inspect.signature(law_of).parameters.values())
        named = (
            inspect.Parameter.POSITIONAL_OR_KEYWORD,
            inspect.Parameter.KEYWORD_ONLY,
        )
        if not parameters or any(p.kind not in named for p in parameters):
            raise ValueError(
                "`law_of` must take the earlier inputs it depends on as named "
                "parameters (no *args or **kwargs), at least one"
            )
        self.law_of = law_of
        self.given = tuple(p.name for p in parameters)

    def law(self, values: dict):
        """The conditional law at the earlier inputs' `values` (name -> array)."""
        return self.law_of(**{name: values[name] for name in self.given})


class Chain(eqx.Module):
    """The dependence of a `Problem` whose `uncertain` holds `Conditional`s: per
    input, its `Conditional` or `None`, and whether every conditional law's
    family is fixed (`location_scale`, which gpc and MEgPC need)."""

    conditionals: tuple
    names: tuple[str, ...] = eqx.field(static=True)
    location_scale: bool = eqx.field(static=True)

    def columns(self, laws, method: str, x: Float[Array, "n d"]) -> tuple:
        """Each input in order, by `method` (`"from_standard"`, `"icdf"` or
        `"from_score"`) of its law at the earlier inputs' values (`laws`: the
        unconditional ones), vmapped over the rows of `x` (the laws take scalar
        parameters)."""

        def row(x_row):
            values: dict = {}
            for i, (name, law, conditional) in enumerate(
                zip(self.names, laws, self.conditionals, strict=True)
            ):
                law = law if conditional is None else conditional.law(values)
                values[name] = getattr(law, method)(x_row[i])
            return tuple(values[name] for name in self.names)

        flat = x.reshape(-1, x.shape[-1])
        return tuple(c.reshape(x.shape[:-1]) for c in jax.vmap(row)(flat))
