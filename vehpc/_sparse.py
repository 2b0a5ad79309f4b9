"""Sparse polynomial chaos: orthogonal matching pursuit (OMP) with its path's
length chosen by cross-validation (Blatman & Sudret 2011's scheme, with OMP in
place of LARS and K-fold cross-validation in place of the corrected
leave-one-out error, which ignores that the support was chosen on the same
solutions: on the borehole function with 100 runs it understated the error
1000-fold, where 10-fold cross-validation was 1.6x the true error on Sobol
points and 15x on Latin hypercube ones, `benchmarks/README.md`).

Time-dependent outputs share one support. The solutions at the points, `(n,
times x states)`, are first compressed to their principal components (those
above 1e-12 of the largest singular value: the selection criterion and the
errors are sums of squares over the outputs, which the dropped components
change by less than that share). One simultaneous OMP path runs on the
components: each step adds the term whose column is most correlated with the
residuals of all components together (the squared correlations summed), and
refits the support by least squares (Gram-Schmidt on the chosen columns). The
path is run again on each fold's training rows, scored on its held-out rows,
and the length with the smallest summed error kept; the final coefficients
are the least-squares fit of the full solutions on the support of that length,
which `jax.grad` goes through (the support itself is a host decision).

Written in numpy: scikit-learn's `OrthogonalMatchingPursuit` selects a support
per output, not one shared by hundreds of outputs, and would add a dependency;
a path of `s` steps costs about `s x n x terms` for the correlations.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._basis import PolynomialBasis
from ._collocation import AbstractCollocation, Design, Icdf, sampled_design
from ._misc import check_int, is_traced, on_device
from ._multiindex import Terms
from ._sampling import AbstractSampler, Sobol, sampler_of


class SparseRegression(AbstractCollocation):
    """Least squares on `n` sampled points, on a support of the basis chosen by
    orthogonal matching pursuit and the corrected leave-one-out error
    (`vehpc._sparse`): `n` may be below the basis's term count.

    **Arguments:**

    - `n`: the number of points (model solves), an int `>= 4`.
    - `sampler`: the `vehpc.AbstractSampler` of the points in the unit cube
      (`vehpc.Sobol()`).
    - `max_terms`: the longest path (default `n - 2`, or the basis's term
      count if smaller).
    - `folds`: the path's length is chosen by `folds`-fold cross-validation
      (10), the selection run again in each fold.
    - `support`: a support chosen before (`vehpc.Terms(result.basis.
      multiindex)`): fitted on the same points without selecting, which
      `jax.grad` and `jax.jit` can go through (the selection itself is a host
      decision on concrete solutions).

    `gpc` returns the selected support as `result.basis` and the path's
    cross-validation errors as `result.cv_by_terms`, `((terms, error), ...)`:
    the smallest of them estimates the fit's relative mean-square error.
    (`result.loo()`, the hat matrix's error of the final fit, leaves out that
    the support was chosen on the same solutions, and understates it.)
    """

    n: int = eqx.field(static=True)
    sampler: AbstractSampler = eqx.field(default=Sobol(), converter=sampler_of)
    max_terms: int | None = eqx.field(default=None, static=True)
    folds: int = eqx.field(default=10, static=True)
    support: Terms | None = eqx.field(default=None, static=True)

    def __check_init__(self):
        if self.support is not None and not isinstance(self.support, Terms):
            raise TypeError(
                f"`support` must be a vehpc.Terms or None, got {self.support!r}"
            )
        check_int("n", self.n, 4)
        check_int("folds", self.folds, 2)
        if self.folds > self.n:
            raise ValueError(f"`folds` must be at most n = {self.n}, got {self.folds}")
        if self.max_terms is not None:
            check_int("max_terms", self.max_terms, 1)
            if self.max_terms > self.n - 2:
                raise ValueError(
                    f"`max_terms` must be at most n - 2 = {self.n - 2}, got "
                    f"{self.max_terms}"
                )

    def design(
        self, basis: PolynomialBasis, standard_icdf: Icdf, key: PRNGKeyArray | None
    ) -> Design:
        """The `n` points; `projection` is the whole basis's pseudo-inverse
        (the minimum-norm fit when the terms outnumber the points), which
        `gpc` replaces by the selected support's fit."""
        return sampled_design(basis, standard_icdf, key, self.n, self.sampler, "omp")


def _compress(ys: np.ndarray) -> np.ndarray:
    """The solutions `(n, outputs)` as their principal components' scores
    `(n, k)` (centred: the constant term fits the means)."""
    centred = ys - ys.mean(axis=0, keepdims=True)
    u, s, _ = np.linalg.svd(centred, full_matrices=False)
    keep = s > 1e-12 * (s[0] if s.size and s[0] > 0 else 1.0)
    return u[:, keep] * s[keep]


def omp_path(psi: np.ndarray, y: np.ndarray, max_terms: int, held=None):
    """Simultaneous OMP on the design `psi` `(n, P)` (column 0 the constant,
    always first) and the outputs `y` `(n, k)`: the order the columns enter,
    and after each step the squared error summed over the outputs on the held
    out rows `held = (psi_out, y_out)` (none without them)."""
    n, p = psi.shape
    norms = np.linalg.norm(psi, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    chosen = [0]
    q = psi[:, :1] / np.linalg.norm(psi[:, 0])
    r = np.array([[np.linalg.norm(psi[:, 0])]])
    residual = y - q @ (q.T @ y)
    errors = []

    def held_error():
        if held is None:
            return np.nan
        coefficients = np.linalg.solve(r, q.T @ y)
        return float(np.sum((held[0][:, chosen] @ coefficients - held[1]) ** 2))

    errors.append(held_error())
    free = np.ones(p, bool)
    free[0] = False
    while len(chosen) < max_terms and free.any():
        scores = np.sum((psi.T @ residual) ** 2, axis=1) / norms**2
        scores[~free] = -1.0
        j = int(np.argmax(scores))
        # Gram-Schmidt, twice for orthogonality to rounding.
        column = psi[:, j].copy()
        coeffs = q.T @ column
        column -= q @ coeffs
        again = q.T @ column
        column -= q @ again
        coeffs += again
        length = np.linalg.norm(column)
        free[j] = False
        if length <= 1e-10 * np.linalg.norm(psi[:, j]):
            continue  # dependent on the support: skip it
        column /= length
        chosen.append(j)
        q = np.concatenate([q, column[:, None]], axis=1)
        r = np.block(
            [[r, coeffs[:, None]], [np.zeros((1, r.shape[1])), np.full((1, 1), length)]]
        )
        residual = residual - np.outer(column, column @ residual)
        errors.append(held_error())
    return chosen, np.asarray(errors)


def cross_validated(psi: np.ndarray, y: np.ndarray, max_terms: int, folds: int):
    """The K-fold cross-validation error of OMP's path after each step, the
    selection run again on each fold's training rows (so the error includes
    the selection's own optimism), relative to the outputs' variance: `(steps,)`,
    over the steps every fold reached. The folds are a fixed shuffle of the
    rows (deterministic)."""
    n = psi.shape[0]
    order = np.random.default_rng(0).permutation(n)
    total = None
    for k in range(folds):
        out = order[k::folds]
        keep = np.setdiff1d(order, out)
        longest = min(max_terms, keep.size - 1)
        _, errors = omp_path(psi[keep], y[keep], longest, (psi[out], y[out]))
        total = errors if total is None else total[: errors.size] + errors[: total.size]
    var = np.sum((y - y.mean(axis=0)) ** 2)
    return total / var if var > 0 else np.zeros_like(total)


def sparse_fit(
    rule: SparseRegression,
    basis: PolynomialBasis,
    xi: Float[Array, "n dim"],
    ys: Float[Array, "n times states"],
):
    """The selected basis, its least-squares coefficients of `ys` and the
    path's `((terms, loo error), ...)`."""
    psi = np.asarray(basis(xi), np.float64)
    if rule.support is not None:
        rows = [tuple(r) for r in basis.multiindex.tolist()]
        missing = [r for r in rule.support.rows if r not in rows]
        if missing:
            raise ValueError(f"`support` has terms outside the basis: {missing[:3]}")
        support = np.asarray([rows.index(r) for r in rule.support.rows])
        path = None
    else:
        if is_traced(ys):
            raise TypeError(
                "vehpc.SparseRegression selects its support on the host from "
                "concrete solutions, so it cannot run under jax.grad or jax.jit; "
                "select once, then differentiate with SparseRegression(n, "
                "support=vehpc.Terms(result.basis.multiindex))"
            )
        y = _compress(np.asarray(ys, np.float64).reshape(ys.shape[0], -1))
        longest = min(basis.n_terms, rule.max_terms or rule.n - 2)
        errors = cross_validated(psi, y, longest, rule.folds)
        best = int(np.argmin(errors))
        chosen, _ = omp_path(psi, y, best + 1)
        support = np.sort(np.asarray(chosen))
        path = tuple((k + 1, float(e)) for k, e in enumerate(errors))
    selected = PolynomialBasis(basis.families, Terms(basis.multiindex[support]))
    projection = np.linalg.pinv(psi[:, support])
    coefficients = jnp.tensordot(on_device(projection), ys, axes=1)
    return selected, coefficients, path
