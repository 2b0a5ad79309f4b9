"""Multi-indices for multivariate polynomial chaos bases (host-side NumPy), and
the truncations that choose them."""

import abc
import math

import equinox as eqx
import numpy as np

from ._misc import check_int


def n_terms(dim: int, order: int) -> int:
    """The number of multi-indices of total degree at most `order` in `dim`
    variables.

    **Arguments:**

    - `dim`: the number of variables, `>= 1`.
    - `order`: the maximal total degree, `>= 0`.

    **Returns:**

    $\\binom{\\text{dim} + \\text{order}}{\\text{order}}$, as a Python integer.
    """
    dim = check_int("dim", dim, 1)
    order = check_int("order", order, 0)
    return math.comb(dim + order, order)


def _compositions(total: int, dim: int):
    # Multi-indices of length `dim` summing to `total`, first entry descending.
    if dim == 1:
        yield (total,)
        return
    for first in range(total, -1, -1):
        for rest in _compositions(total - first, dim - 1):
            yield (first, *rest)


def total_degree(dim: int, order: int) -> np.ndarray:
    """The total-degree multi-index set $\\{\\alpha : |\\alpha| \\le \\text{order}\\}$.

    The rows are in graded order: by total degree ascending and, within one degree,
    reverse-lexicographically, so the power of the first variable is highest
    first. For `dim=2, order=2` the rows are `(0, 0), (1, 0), (0, 1), (2, 0),
    (1, 1), (0, 2)`. Row 0 is always all zeros.

    **Arguments:**

    - `dim`: the number of variables, `>= 1`.
    - `order`: the maximal total degree, `>= 0`.

    **Returns:**

    An integer array of shape `(n_terms(dim, order), dim)`.
    """
    dim = check_int("dim", dim, 1)
    order = check_int("order", order, 0)
    rows = [row for degree in range(order + 1) for row in _compositions(degree, dim)]
    return np.array(rows, dtype=np.int64).reshape(len(rows), dim)


class AbstractTruncation(eqx.Module):
    """Which multi-indices a gPC basis keeps, up to the degree `order` in any
    one variable; its rows are in `total_degree`'s graded order (row 0 the
    constant)."""

    order: eqx.AbstractVar[int]

    @abc.abstractmethod
    def indices(self, dim: int) -> np.ndarray:
        """The kept multi-indices, an integer array `(n_terms, dim)`."""

    def n_terms(self, dim: int) -> int:
        """The number of kept terms in `dim` variables."""
        return int(self.indices(dim).shape[0])


class TotalDegree(AbstractTruncation):
    """`|alpha|_1 <= order`: `(dim + order)! / (dim! order!)` terms (the
    paper's eq 8; what an integer `order` means)."""

    order: int = eqx.field(static=True)

    def __init__(self, order: int):
        self.order = check_int("order", order, 0)

    def indices(self, dim: int) -> np.ndarray:
        return total_degree(dim, self.order)


class Hyperbolic(AbstractTruncation):
    """The hyperbolic (q-norm) truncation of Blatman & Sudret (2011):
    `(sum_i alpha_i^q)^(1/q) <= order`, optionally with at most
    `max_interaction` variables in a term. `q = 1` is the total degree; smaller
    `q` drops high-order interactions first (at `q = 0.5`, `dim = 10`, `order =
    5`: 96 terms where the total degree has 3003), and `max_interaction = 1`
    keeps `1 + dim * order` terms, an additive model. The count for given
    arguments is `Hyperbolic(...).n_terms(dim)`.

    **Arguments:** `order` the largest degree, `q` in `(0, 1]`,
    `max_interaction` an int `>= 1` or `None` (no limit).
    """

    order: int = eqx.field(static=True)
    q: float = eqx.field(static=True)
    max_interaction: int | None = eqx.field(static=True)

    def __init__(self, order: int, q: float = 1.0, max_interaction: int | None = None):
        self.order = check_int("order", order, 0)
        if isinstance(q, bool) or not isinstance(q, (int, float, np.floating)):
            raise TypeError(f"`q` must be a number in (0, 1], got {q!r}")
        if not 0 < q <= 1:
            raise ValueError(f"`q` must be in (0, 1], got {q}")
        self.q = float(q)
        if max_interaction is not None:
            max_interaction = check_int("max_interaction", max_interaction, 1)
        self.max_interaction = max_interaction

    def indices(self, dim: int) -> np.ndarray:
        rows = total_degree(dim, self.order)
        norm = np.sum(rows.astype(float) ** self.q, axis=1) ** (1.0 / self.q)
        keep = norm <= self.order * (1 + 1e-12)
        if self.max_interaction is not None:
            keep &= np.count_nonzero(rows, axis=1) <= self.max_interaction
        return rows[keep]


def truncation_of(order) -> AbstractTruncation:
    """`order` as a truncation: an `AbstractTruncation` itself, or an integer
    total degree; a `TypeError` otherwise."""
    if isinstance(order, AbstractTruncation):
        return order
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise TypeError(
            "`order` must be an integer total degree or a truncation such as "
            f"vehpc.Hyperbolic(order, q), got {order!r}"
        )
    return TotalDegree(order)


class AdaptiveDegree(eqx.Module):
    """Let a least-squares fit choose its order (Blatman & Sudret 2011's degree
    adaptivity): the model is solved once, on the points of the largest basis,
    `Hyperbolic(max_order, q, max_interaction)`; every order from `min_order`
    up is fitted on those same solutions and the lowest order whose
    leave-one-out error is at most `target` is kept, else the order of the
    smallest. The error of an order is the LOO error of every output time and
    state, weighted by their variances (the expansion's relative mean-square
    error over all outputs). Needs `nodes=vehpc.Regression(...)`; the result
    reports `result.loo_by_order`."""

    max_order: int = eqx.field(static=True)
    q: float = eqx.field(static=True)
    max_interaction: int | None = eqx.field(static=True)
    min_order: int = eqx.field(static=True)
    target: float = eqx.field(static=True)

    def __init__(
        self,
        max_order: int,
        q: float = 1.0,
        max_interaction: int | None = None,
        *,
        min_order: int = 1,
        target: float = 1e-12,
    ):
        self.max_order = check_int("max_order", max_order, 1)
        self.min_order = check_int("min_order", min_order, 0)
        if self.min_order > self.max_order:
            raise ValueError(
                f"`min_order` ({min_order}) must be at most `max_order` ({max_order})"
            )
        largest = Hyperbolic(self.max_order, q, max_interaction)  # checks q, r
        self.q, self.max_interaction = largest.q, largest.max_interaction
        if isinstance(target, bool) or not isinstance(target, (int, float)):
            raise TypeError(f"`target` must be a number >= 0, got {target!r}")
        if not 0 <= target < np.inf:
            raise ValueError(f"`target` must be a finite number >= 0, got {target}")
        self.target = float(target)

    def truncation(self, order: int) -> "Hyperbolic":
        """The candidate of order `order`."""
        return Hyperbolic(order, self.q, self.max_interaction)


class Terms(AbstractTruncation):
    """An explicit set of multi-indices `(n_terms, dim)` (e.g. the support a
    sparse fit selected), in `total_degree`'s graded order; the first must be
    the constant."""

    order: int = eqx.field(static=True)
    rows: tuple[tuple[int, ...], ...] = eqx.field(static=True)

    def __init__(self, rows):
        rows = np.asarray(rows)
        if (
            rows.ndim != 2
            or rows.shape[0] == 0
            or not np.issubdtype(rows.dtype, np.integer)
        ):
            raise ValueError(
                f"`rows` must be a non-empty integer array (n_terms, dim), got {rows!r}"
            )
        if np.any(rows < 0) or np.any(rows[0] != 0):
            raise ValueError("`rows` must be non-negative, with the constant first")
        self.order = int(rows.sum(axis=1).max())
        self.rows = tuple(map(tuple, rows.tolist()))

    def indices(self, dim: int) -> np.ndarray:
        rows = np.asarray(self.rows, dtype=np.int64)
        if rows.shape[1] != dim:
            raise ValueError(f"these terms are in {rows.shape[1]} variables, not {dim}")
        return rows
