"""Sparse polynomial chaos: a support of the basis chosen along a greedy path,
orthogonal matching pursuit (OMP) or least angle regression (LAR, Efron et al.
2004), with the path's length chosen by cross-validation. This is Blatman &
Sudret (2011)'s hybrid scheme, each prefix of the path refitted by least
squares, with K-fold cross-validation in place of the corrected leave-one-out
error: that error ignores that the support was chosen on the same solutions,
and on the borehole function with 100 runs it understated the error 1000-fold,
where 10-fold cross-validation was 1.6x the true error on Sobol points and 15x
on Latin hypercube ones (`benchmarks/README.md`).

Time-dependent outputs share one support. The solutions at the points, `(n,
times x states)`, each state divided by its spread (so that states in
different units count alike) and less their fit on the constant term, are
first compressed to their principal components, dropping the trailing ones
that together hold less than `DROPPED` of the sum of squares: the selection
criteria and the errors are sums of squares over the outputs, which the
dropped components change by less than that share. Both paths then run once on
all the components:

- OMP adds, at each step, the term whose column is most correlated with the
  residuals of all components together (the squared correlations summed), and
  refits the support by least squares (Gram-Schmidt on the chosen columns);
- LAR moves the coefficients of the active terms towards their joint
  least-squares fit until an inactive column's correlation vector is as long
  (Euclidean norm over the components) as the active ones', which all shrink
  together: the multiresponse form of Simila & Tikka (2005), which is plain LAR
  (`sklearn.linear_model.lars_path(method="lar")`) for a single output.

The path is run again on each fold's training rows, each prefix's least-squares
fit scored on the held-out rows, and the length with the smallest summed error
kept; the final coefficients are the least-squares fit of the full solutions on
the support of that length, which `jax.grad` goes through (the support itself
is a host decision). With `weighting="christoffel"` the points are drawn from
the whole basis' induced measure and every row (of the selection, the scores
and the fit) is weighted by its Christoffel function, as in `Regression`.

Written in numpy: scikit-learn's `OrthogonalMatchingPursuit` and `lars_path`
select a support per output, not one shared by hundreds of outputs, and would
add a dependency. A step of OMP costs about `n x terms` (the correlations are
updated, not recomputed), one of LAR `terms x (active + components)` (its
direction is updated by the block inverse, not solved again).
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._basis import PolynomialBasis
from ._collocation import (
    WEIGHTINGS,
    AbstractCollocation,
    Design,
    Icdf,
    induced_design,
    sampled_design,
)
from ._misc import check_int, is_traced, on_device
from ._multiindex import Terms
from ._sampling import AbstractSampler, Sobol, sampler_of
from ._statistics import DETERMINISTIC

METHODS = ("omp", "lars")
# The principal components dropped before the selection hold at most this
# share of the solutions' sum of squares (less their fit on the constant).
DROPPED = 1e-14
# Cross-validation errors (relative mean squares) closer than this are equal.
ROUNDING = 1e-20


class SparseRegression(AbstractCollocation):
    """Least squares on `n` sampled points, on a support of the basis chosen by
    a greedy path (orthogonal matching pursuit or least angle regression) and
    cross-validation (`vehpc._sparse`): `n` may be below the basis's term
    count.

    **Arguments:**

    - `n`: the number of points (model solves), an int `>= 4`.
    - `sampler`: the `vehpc.AbstractSampler` of the points in the unit cube
      (`vehpc.Sobol()`).
    - `method`: the path, `"omp"` (orthogonal matching pursuit, default) or
      `"lars"` (least angle regression); each prefix of it is refitted by
      least squares.
    - `max_terms`: the longest path (default `n - 2`, or the basis's term
      count if smaller).
    - `folds`: the path's length is chosen by `folds`-fold cross-validation
      (10), the selection run again in each fold.
    - `weighting`: `"none"` (default) or `"christoffel"`: the points drawn
      from the whole basis' induced measure and every row weighted by its
      Christoffel function, as `vehpc.Regression`'s (for unbounded laws).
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
    method: str = eqx.field(default="omp", static=True)
    weighting: str = eqx.field(default="none", static=True)

    def __check_init__(self):
        if self.support is not None and not isinstance(self.support, Terms):
            raise TypeError(
                f"`support` must be a vehpc.Terms or None, got {self.support!r}"
            )
        if self.method not in METHODS:
            raise ValueError(f"`method` must be one of {METHODS}, got {self.method!r}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(
                f"`weighting` must be one of {WEIGHTINGS}, got {self.weighting!r}"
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
        """The `n` points; `projection` is the whole basis's (weighted)
        pseudo-inverse (the minimum-norm fit when the terms outnumber the
        points), which `gpc` replaces by the selected support's fit."""
        if self.weighting == "christoffel":
            return induced_design(
                basis, standard_icdf, key, self.n, self.sampler, "sparse"
            )
        return sampled_design(basis, standard_icdf, key, self.n, self.sampler, "sparse")


def _compress(constant: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The solutions `(n, outputs)`, less their least-squares fit on the
    column `constant` `(n,)`, as their principal components' scores `(n, k)`,
    the trailing components that hold `DROPPED` of the sum of squares left
    out; none if the solutions are deterministic (their spread below
    `DETERMINISTIC` of their RMS, as the statistics take it)."""
    q = constant / np.linalg.norm(constant)
    residual = ys - np.outer(q, q @ ys)
    u, s, _ = np.linalg.svd(residual, full_matrices=False)
    energy = s**2
    total = energy.sum()
    if total <= DETERMINISTIC**2 * np.sum(ys**2):
        return u[:, :0]
    # Components k.. together hold tail[k] of the energy.
    tail = np.concatenate([np.cumsum(energy[::-1])[::-1], [0.0]])
    keep = max(1, int(np.argmax(tail <= DROPPED * total)))
    return u[:, :keep] * s[:keep]


def _scaled(ys: np.ndarray) -> np.ndarray:
    """The solutions `(n, times, states)` as `(n, outputs)`, each state divided
    by its spread (the RMS deviation from its mean over the points, over all
    times), so that states in different units count alike in the selection;
    the deterministic states (spread below `DETERMINISTIC` of their RMS) left
    out."""
    centred = ys - ys.mean(axis=0)
    spread = np.sqrt(np.mean(centred**2, axis=(0, 1)))
    varying = spread > DETERMINISTIC * np.sqrt(np.mean(ys**2, axis=(0, 1)))
    return (ys[:, :, varying] / spread[varying]).reshape(ys.shape[0], -1)


def omp_path(psi: np.ndarray, y: np.ndarray, max_terms: int) -> list[int]:
    """Simultaneous OMP on the design `psi` `(n, P)` (column 0 the constant,
    always first) and the outputs `y` `(n, k)`: the columns in the order they
    enter, at most `max_terms`, each independent of those before it."""
    n, p = psi.shape
    norms = np.linalg.norm(psi, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    q = np.empty((n, min(max_terms, n)))
    q[:, 0] = psi[:, 0] / np.linalg.norm(psi[:, 0])
    residual = y - np.outer(q[:, 0], q[:, 0] @ y)
    correlations = psi.T @ residual
    chosen = [0]
    free = np.ones(p, bool)
    free[0] = False
    while len(chosen) < q.shape[1] and free.any():
        scores = np.sum(correlations**2, axis=1) / norms**2
        scores[~free] = -1.0
        j = int(np.argmax(scores))
        free[j] = False
        found = _orthogonalised(q[:, : len(chosen)], psi[:, j])
        if found is None:
            continue  # dependent on the support: skip it
        column = found[0]
        q[:, len(chosen)] = column
        chosen.append(j)
        along = column @ residual
        residual -= np.outer(column, along)
        correlations -= np.outer(psi.T @ column, along)
    return chosen


def lars_path(
    psi: np.ndarray, y: np.ndarray, max_terms: int, knots: list | None = None
) -> list[int]:
    """Multiresponse LAR on the design `psi` `(n, P)` (column 0 the constant,
    always first; the others centred on it and scaled to unit length) and the
    outputs `y` `(n, k)`: the columns in the order they enter, at most
    `max_terms`. A list `knots` gets, at each knot of the path, the active
    columns (of `psi`) and every column's correlation with the residual
    `(P - 1, k)` (for tests)."""
    from scipy.linalg import solve_triangular as triangular

    q = psi[:, 0] / np.linalg.norm(psi[:, 0])
    x = psi[:, 1:] - np.outer(q, q @ psi[:, 1:])
    norms = np.linalg.norm(x, axis=0)
    usable = norms > 1e-10 * np.maximum(np.linalg.norm(psi[:, 1:], axis=0), 1e-300)
    x = x / np.where(usable, norms, 1.0)
    y = y - np.outer(q, q @ y)
    gram = x.T @ x
    correlations = x.T @ y  # (P - 1, k), of the current residual
    lengths = np.sqrt(np.sum(correlations**2, axis=1))
    free = usable.copy()
    if not free.any() or max_terms < 2:
        return [0]
    j = int(np.argmax(np.where(free, lengths, -1.0)))
    level = lengths[j]  # every active column's correlation length
    active: list[int] = []
    chol = np.zeros((0, 0))  # of the active columns' Gram matrix G
    # G^-1 c_A, the step to the active columns' least-squares fit, and the
    # correlations' change along it, G[:, A] G^-1 c_A: both updated as a
    # column enters (block inverse), never solved again.
    direction = np.zeros((0, correlations.shape[1]))
    change = np.zeros_like(correlations)
    while True:
        free[j] = False
        g = gram[active, j]
        row = triangular(chol, g, lower=True) if active else np.zeros(0)
        pivot = gram[j, j] - row @ row
        if pivot > 1e-10 * gram[j, j]:  # else dependent on the active ones
            u = triangular(chol, row, lower=True, trans="T") if active else row
            w = (g @ direction - correlations[j]) / pivot
            direction = np.concatenate([direction + np.outer(u, w), -w[None]])
            change += np.outer(gram[:, active] @ u - gram[:, j], w)
            chol = np.block(
                [[chol, np.zeros((len(active), 1))], [row[None], np.sqrt([[pivot]])]]
            )
            active.append(j)
        if knots is not None:
            knots.append(([0] + [k + 1 for k in active], correlations.copy()))
        if len(active) + 1 >= max_terms or not free.any() or level <= 0:
            break
        step, j = _lars_step(correlations, change, level, free)
        correlations -= step * change
        direction *= 1.0 - step
        change *= 1.0 - step
        level *= 1.0 - step
        if step >= 1.0:  # the active fit is exact: the path ends
            break
    return [0] + [k + 1 for k in active]


def _lars_step(correlations, change, level, free):
    """The smallest step `g` in (0, 1] at which an inactive column's
    correlation `c_j - g a_j` is as long as the active ones' `(1 - g) level`,
    and that column: the root in [0, 1] of `A g^2 - 2 B g + C` with `A = |a|^2
    - level^2`, `B = c.a - level^2`, `C = |c|^2 - level^2 <= 0` (positive at
    `g = 1`), written as `C / (B - sqrt(B^2 - A C))` (every sign of `A`)."""
    c, a = correlations[free], change[free]
    sq = level**2
    big_a = np.sum(a**2, axis=1) - sq
    big_b = np.sum(c * a, axis=1) - sq
    big_c = np.minimum(np.sum(c**2, axis=1) - sq, 0.0)
    root = np.sqrt(np.maximum(big_b**2 - big_a * big_c, 0.0))
    below = big_b - root
    with np.errstate(divide="ignore", invalid="ignore"):
        steps = np.where(below < 0, big_c / below, 0.0)
    steps = np.clip(steps, 0.0, 1.0)
    best = int(np.argmin(steps))
    return float(steps[best]), int(np.flatnonzero(free)[best])


_PATHS = {"omp": omp_path, "lars": lars_path}


def _orthogonalised(q: np.ndarray, column: np.ndarray, tol: float = 1e-10):
    """`column` made orthogonal to the orthonormal columns `q` (Gram-Schmidt
    twice, for rounding) and scaled to unit length, with its coefficients on
    `q` and its length before the scaling: `column = q @ coefficients + length
    * unit`. `None` if it lies in their span (its length at most `tol` of
    its own)."""
    coefficients = q.T @ column
    out = column - q @ coefficients
    again = q.T @ out
    out -= q @ again
    length = np.linalg.norm(out)
    if length <= tol * np.linalg.norm(column):
        return None
    return out / length, coefficients + again, length


def held_out_errors(psi, y, order, psi_out, y_out) -> np.ndarray:
    """The squared error, summed over the outputs, on the held-out rows
    `psi_out`, `y_out` of the least-squares fit of `y` on the columns
    `order[:k]` of `psi`, for each `k = 1, ..., len(order)`: one pass of
    Gram-Schmidt on the training rows, its map carried to the held-out rows."""
    n = psi.shape[0]
    q = np.empty((n, len(order)))
    h = np.empty((psi_out.shape[0], len(order)))  # psi_out R^-1
    predicted = np.zeros_like(y_out)
    errors = np.empty(len(order))
    for k, j in enumerate(order):
        found = _orthogonalised(q[:, :k], psi[:, j], tol=1e-12)
        if found is None:
            # In the span of the columns before (on these rows): no change.
            q[:, k], h[:, k] = 0.0, 0.0
        else:
            q[:, k], coefficients, length = found
            h[:, k] = (psi_out[:, j] - h[:, :k] @ coefficients) / length
            predicted += np.outer(h[:, k], q[:, k] @ y)
        errors[k] = np.sum((predicted - y_out) ** 2)
    return errors


def cross_validated(psi, y, max_terms: int, folds: int, method: str = "omp"):
    """The K-fold cross-validation error of `method`'s path after each step,
    the selection run again on each fold's training rows (so the error
    includes the selection's own optimism), relative to the outputs' sum of
    squares (`y` orthogonal to the constant, as `_compress`'s): `(steps,)`,
    over the steps every fold reached. The folds are a fixed shuffle of the
    rows (deterministic)."""
    n = psi.shape[0]
    order = np.random.default_rng(0).permutation(n)
    total = None
    for k in range(folds):
        out = order[k::folds]
        keep = np.setdiff1d(order, out)
        longest = min(max_terms, keep.size - 1)
        path = _PATHS[method](psi[keep], y[keep], longest)
        errors = held_out_errors(psi[keep], y[keep], path, psi[out], y[out])
        total = errors if total is None else total[: errors.size] + errors[: total.size]
    var = np.sum(y**2)
    return total / var if var > 0 else np.zeros_like(total)


def sparse_fit(
    rule: SparseRegression,
    basis: PolynomialBasis,
    xi: Float[Array, "n dim"],
    ys: Float[Array, "n times states"],
    weights: np.ndarray | None = None,
):
    """The selected basis, its least-squares coefficients of `ys` (rows
    weighted by `weights`, if not `None`) and the path's `((terms, cv error),
    ...)`."""
    psi = np.asarray(basis(xi), np.float64)
    root = np.ones((psi.shape[0], 1)) if weights is None else np.sqrt(weights)[:, None]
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
        design = psi * root
        y = _compress(design[:, 0], _scaled(np.asarray(ys, np.float64)) * root)
        longest = min(basis.n_terms, rule.max_terms or rule.n - 2)
        errors = cross_validated(design, y, longest, rule.folds, rule.method)
        # The shortest path within rounding of the smallest error (an exact
        # fit's errors are all rounding, ~1e-30, from its support on).
        best = int(np.argmax(errors <= errors.min() + ROUNDING))
        chosen = _PATHS[rule.method](design, y, best + 1)
        support = np.sort(np.asarray(chosen))
        path = tuple((k + 1, float(e)) for k, e in enumerate(errors))
    selected = PolynomialBasis(basis.families, Terms(basis.multiindex[support]))
    projection = np.linalg.pinv(psi[:, support] * root) * root.T
    coefficients = jnp.tensordot(on_device(projection), ys, axes=1)
    return selected, coefficients, path
