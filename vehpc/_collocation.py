"""Where to solve and how to turn solutions into coefficients.

Three rules, each a `Design`: standard nodes `xi_k` and a linear map `L` with
`coefficients = L @ y(xi_k)`:

- `"ecm"`: the efficient collocation method (Isukapalli et al. 1998), one node
  per basis term; `L` is the inverse of the square design matrix (paper eq 11).
- `"gauss"`: tensor Gauss rule with `order + 1` points per dimension; `L` is the
  discrete projection `Psi^T W`.
- `"regression"`: least squares on `oversampling * n_terms` sampled points;
  `L` is the pseudo-inverse of the tall design matrix.

The nodes are computed once on the host in float64 (they depend only on the
families and the order); the projection is applied in JAX, so it is
differentiable with respect to the solutions.
"""

import dataclasses
import functools
import itertools
import warnings

import equinox as eqx
import numpy as np
from jaxtyping import PRNGKeyArray

from ._basis import PolynomialBasis
from ._sampling import check_sampler, sample_unit

RULES = ("ecm", "gauss", "regression")

# Above this condition number the coefficients lose too many digits to trust.
MAX_CONDITION = 1e12
WARN_CONDITION = 1e8


class Design(eqx.Module):
    """Collocation nodes in the standard space and their projection matrix."""

    nodes: np.ndarray
    projection: np.ndarray
    rule: str = eqx.field(static=True)
    condition: float = eqx.field(static=True)


@eqx.filter_jit
def _evaluate(polynomials, x, degree: int):
    # Compiled once per family type and shape: eagerly, the recurrence's
    # `lax.scan` would be compiled again on every call (MEgPC builds a design
    # per element).
    return polynomials(x, degree)


def _basis_matrix(basis: PolynomialBasis, xi: np.ndarray) -> np.ndarray:
    xi = np.asarray(xi, dtype=np.float64)
    out = np.ones((xi.shape[0], basis.n_terms))
    index = basis.multiindex
    for i, family in enumerate(basis.families):
        values = np.asarray(_evaluate(family, xi[:, i], basis.order), np.float64)
        out *= values[:, index[:, i]]
    return out


def _check_condition(matrix: np.ndarray, rule: str) -> float:
    s = np.linalg.svd(matrix, compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else np.inf
    if not cond < MAX_CONDITION:
        raise np.linalg.LinAlgError(
            f"the {rule!r} design matrix is singular or ill-conditioned "
            f"(condition number {cond:.3g} > {MAX_CONDITION:.0e}); lower the order "
            "or use nodes='regression' with more oversampling"
        )
    if cond > WARN_CONDITION:
        warnings.warn(
            f"the {rule!r} design matrix has condition number {cond:.3g}; "
            "coefficients may have lost digits",
            RuntimeWarning,
            stacklevel=3,
        )
    return cond


_CACHE: dict = {}


def _cached(build):
    """Memoise a design on the families' types and parameters and the order."""

    @functools.wraps(build)
    def wrapper(basis: PolynomialBasis) -> Design:
        key = (
            build.__name__,
            basis.order,
            tuple(
                (type(f).__name__,)
                + tuple(
                    tuple(np.asarray(getattr(f, x.name), dtype=float).ravel().tolist())
                    for x in dataclasses.fields(f)
                )
                for f in basis.families
            ),
        )
        if key not in _CACHE:
            _CACHE[key] = build(basis)
        return _CACHE[key]

    return wrapper


@_cached
def ecm(basis: PolynomialBasis) -> Design:
    """Nodes of the efficient collocation method.

    Per dimension the candidates are the roots of the degree `order + 1`
    orthonormal polynomial and the centre of the measure (0 for Hermite and
    Legendre; the mean `a_0` in general). For each basis term in graded order,
    the candidates whose non-central coordinates are exactly the term's support
    are tried nearest the centre first (distance in units of each standard
    variable's standard deviation; ties broken by the lexicographic order of the
    root indices), and the first unused one that keeps the design matrix of full
    row rank is taken. When no such candidate exists, any unused point of the
    full candidate grid is tried in the same order. Deterministic.
    """
    order, dim = basis.order, basis.dim
    index = basis.multiindex
    coords, axes, tables = [], [], []
    for family in basis.families:
        roots = np.asarray(family.gauss(order + 1)[0], dtype=np.float64)
        centre = float(family.center)
        spread = float(np.sqrt(family.recurrence(2)[1][1]))
        # Nearest the centre first; equal distances (symmetric roots, up to
        # rounding) are taken in ascending order of the root.
        roots = roots[
            np.lexsort((roots, np.round(np.abs(roots - centre) / spread, 10)))
        ]
        # Candidate coordinates of this dimension: roots nearest the centre
        # first, then the centre itself (candidate number `order + 1`).
        axis = np.append(roots, centre)
        coords.append(axis)
        axes.append((axis - centre) / spread)
        tables.append(np.asarray(_evaluate(family, axis, order), dtype=np.float64))
    centre_id = order + 1

    def row(c: tuple[int, ...]) -> np.ndarray:
        return np.prod([tables[i][c[i], index[:, i]] for i in range(dim)], axis=0)

    def distance(c: tuple[int, ...]) -> float:
        return round(float(np.sqrt(sum(axes[i][c[i]] ** 2 for i in range(dim)))), 10)

    def candidates(support: tuple[int, ...]) -> list[tuple[int, ...]]:
        out = []
        for combo in itertools.product(range(order + 1), repeat=len(support)):
            c = [centre_id] * dim
            for i, k in zip(support, combo, strict=True):
                c[i] = k
            out.append(tuple(c))
        return sorted(out, key=distance)

    chosen: list[tuple[int, ...]] = []
    rows: list[np.ndarray] = []

    def try_add(points: list[tuple[int, ...]]) -> bool:
        for c in points:
            if c in chosen:
                continue
            trial = np.vstack(rows + [row(c)])
            tol = 1e-10 * np.abs(trial).max()
            if np.linalg.matrix_rank(trial, tol=tol) == len(rows) + 1:
                rows.append(trial[-1])
                chosen.append(c)
                return True
        return False

    fallback = None
    for alpha in index:
        support = tuple(int(i) for i in np.flatnonzero(alpha))
        if try_add(candidates(support)):
            continue
        if fallback is None:
            if (order + 2) ** dim > 2_000_000:
                raise ValueError(
                    f"ECM ran out of candidates for term {tuple(alpha)} and the full "
                    f"candidate grid ({order + 2}^{dim} points) is too large"
                )
            grid = itertools.product(range(order + 2), repeat=dim)
            fallback = sorted(grid, key=distance)
        if not try_add(fallback):
            raise np.linalg.LinAlgError(
                f"ECM found no candidate keeping the design full rank for term "
                f"{tuple(alpha)}"
            )
    chosen = [[coords[i][c[i]] for i in range(dim)] for c in chosen]
    nodes = np.asarray(chosen, dtype=np.float64)
    matrix = np.vstack(rows)
    cond = _check_condition(matrix, "ecm")
    return Design(nodes, np.linalg.inv(matrix), "ecm", cond)


@_cached
def gauss(basis: PolynomialBasis) -> Design:
    """Tensor Gauss rule with `order + 1` points per dimension (projection)."""
    rules = [family.gauss(basis.order + 1) for family in basis.families]
    nodes = np.asarray(
        list(itertools.product(*[np.asarray(x) for x, _ in rules])), dtype=np.float64
    )
    weights = np.prod(
        np.asarray(list(itertools.product(*[np.asarray(w) for _, w in rules]))),
        axis=1,
    )
    matrix = _basis_matrix(basis, nodes)
    # Orthonormality is exact for this rule, so the Gram matrix is the identity;
    # its condition number says how far rounding moved it.
    cond = _check_condition(matrix.T @ (weights[:, None] * matrix), "gauss")
    return Design(nodes, matrix.T * weights[None, :], "gauss", cond)


def regression(
    basis: PolynomialBasis,
    standard_icdf,
    key: PRNGKeyArray,
    oversampling: float = 2.0,
    sampler: str = "sobol",
) -> Design:
    """Least squares on `ceil(oversampling * n_terms)` points drawn by `sampler`."""
    check_sampler(sampler)
    if not (isinstance(oversampling, (int, float)) and oversampling >= 1.0):
        raise ValueError(f"`oversampling` must be a number >= 1, got {oversampling!r}")
    n = int(np.ceil(oversampling * basis.n_terms))
    u = sample_unit(key, n, basis.dim, sampler)
    nodes = np.asarray(standard_icdf(u), dtype=np.float64)
    matrix = _basis_matrix(basis, nodes)
    cond = _check_condition(matrix, "regression")
    return Design(nodes, np.linalg.pinv(matrix), "regression", cond)
