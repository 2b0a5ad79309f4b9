"""Multi-indices for multivariate polynomial chaos bases (host-side NumPy)."""

import math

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
