"""Where to solve and how to turn solutions into coefficients.

A collocation rule is an `AbstractCollocation`; it builds a `Design`: standard
nodes `xi_k` and a linear map `L` with `coefficients = L @ y(xi_k)`. Four rules:

- `ECM()` (`"ecm"`): the efficient collocation method (Isukapalli et al. 1998),
  one node per basis term from the tensor Gauss grid; `L` is the inverse of the
  square design matrix (paper eq 11).
- `TensorGauss()` (`"gauss"`): tensor Gauss rule with `order + 1` points per
  dimension; `L` is the discrete projection `Psi^T W`.
- `Regression(oversampling, sampler)` (`"regression"`): least squares on
  `ceil(oversampling * n_terms)` sampled points; `L` is the pseudo-inverse of
  the tall design matrix.
- `SparseGrid(rule)` (`"sparse-grid"`): Smolyak's sparse grid, the
  combination of tensor Gauss (or nested Leja) rules over the basis's levels;
  `L` is the combination of their projections.

The strings are shorthands for the default-configured rules (see
`collocation_of`). The nodes are computed on the host in float64 (for ECM and
Gauss once per families and order); the projection is applied in JAX, so it is
differentiable with respect to the solutions.
"""

import abc
import dataclasses
import functools
import itertools
import math
import warnings
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._basis import PolynomialBasis
from ._misc import instance_of, is_traced
from ._polynomials import Tabulated
from ._sampling import AbstractSampler, Sobol, check_key, sampler_of

# A map from points of the unit cube `(n, dim)` to standard points.
Icdf = Callable[[Float[Array, "n dim"]], Float[Array, "n dim"]]

# Above this condition number the coefficients lose too many digits to trust.
MAX_CONDITION = 1e12
WARN_CONDITION = 1e8


class Design(eqx.Module):
    """Collocation nodes in the standard space and their projection matrix;
    `weights`, the rows' weights of a weighted least-squares design (`None`
    for the others)."""

    nodes: np.ndarray
    projection: np.ndarray
    rule: str = eqx.field(static=True)
    condition: float = eqx.field(static=True)
    weights: np.ndarray | None = None


def _basis_matrix(basis: PolynomialBasis, xi: np.ndarray) -> np.ndarray:
    m = basis.order + 1
    recurrences = [family.numpy_recurrence(m) for family in basis.families]
    xi = np.asarray(xi, dtype=np.float64)
    return tensor_values(recurrences, xi, basis.order, basis.multiindex)


def _check_condition(matrix: np.ndarray, rule: str) -> float:
    s = np.linalg.svd(matrix, compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else np.inf
    if not cond < MAX_CONDITION:
        raise np.linalg.LinAlgError(
            f"the {rule!r} design matrix is singular or ill-conditioned "
            f"(condition number {cond:.3g} > {MAX_CONDITION:.0e}); lower the order "
            "or use least squares, nodes=vehpc.Regression(oversampling=...)"
        )
    if cond > WARN_CONDITION:
        warnings.warn(
            f"the {rule!r} design matrix has condition number {cond:.3g}; "
            "coefficients may have lost digits",
            RuntimeWarning,
            stacklevel=3,
        )
    return cond


# Largest design matrix (nodes x terms, float64) built: 2e7 entries, 160 MB;
# past it the build and its condition check take minutes and gigabytes.
MAX_DESIGN_ENTRIES = 20_000_000


def check_size(basis: PolynomialBasis, n_nodes: int, rule: str) -> None:
    """Refuse, before building it, a design of more than `MAX_DESIGN_ENTRIES`."""
    if n_nodes * basis.n_terms > MAX_DESIGN_ENTRIES:
        raise ValueError(
            f"nodes={rule!r} at order {basis.order} in {basis.dim} dimensions needs "
            f"{n_nodes} nodes for {basis.n_terms} terms: a {n_nodes} x "
            f"{basis.n_terms} design, past the bound of {MAX_DESIGN_ENTRIES:.0e} "
            "entries (and as many ODE solves); lower the order, or use "
            "nodes='ecm' (one node per term)"
        )


_CACHE: dict = {}


def _cached(build):
    """Memoise a design on the families' types and parameters, the order and
    the kept terms."""

    @functools.wraps(build)
    def wrapper(basis: PolynomialBasis) -> Design:
        key = (
            build.__name__,
            basis.order,
            basis.multiindex.tobytes(),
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


# A candidate whose row keeps less than this fraction of its norm once projected
# off the rows already chosen would make the square design near singular.
_INDEPENDENT = 1e-8


class Rule(eqx.Module):
    """One dimension's Gauss rule with `order + 1` roots, its orthonormal
    polynomials of degree `0..order` at the roots (`values`, `(roots,
    order + 1)`), and the centre and standard deviation of its measure."""

    roots: np.ndarray
    weights: np.ndarray
    values: np.ndarray
    centre: float
    spread: float


def rule_of(family, order: int) -> Rule:
    """The `Rule` of a family of `vehpc._polynomials.AbstractPolynomials`."""
    a, b = family.numpy_recurrence(order + 2)
    return rule_from_recurrence(a, b, order)


def orthonormal_values(
    a: np.ndarray, b: np.ndarray, x: np.ndarray, degree: int, xp=np
) -> np.ndarray:
    """The orthonormal polynomials of degree `0..degree` of the monic recurrence
    `a`, `b` (last axis: the coefficients; leading axes broadcast against `x`) at
    `x`, shape `x.shape + (degree + 1,)`: in numpy float64, or with `xp=jax.numpy`
    inside a compiled program."""
    if xp is np:
        x = np.asarray(x, np.float64)
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    out = [xp.ones_like(x)]
    for k in range(degree):
        previous = out[k - 1] * xp.sqrt(b[..., k]) if k else 0.0
        step = (x - a[..., k]) * out[k] - previous
        out.append(step / xp.sqrt(b[..., k + 1]))
    return xp.stack(out, axis=-1)


def tensor_values(recurrences, z, degree: int, index: np.ndarray, xp=np):
    """The tensor-product basis with multi-indices `index` `(terms, d)` at points
    `z` `(..., d)`, shape `z.shape[:-1] + (terms,)`: dimension `i`'s orthonormal
    polynomials from its monic recurrence `recurrences[i] = (a, b)`
    (`orthonormal_values`, broadcasting against `z[..., i]`), by `xp`."""
    values = None
    for i, (a, b) in enumerate(recurrences):
        table = orthonormal_values(a, b, z[..., i], degree, xp)[..., index[:, i]]
        values = table if values is None else values * table
    return values


def gauss_rules(a: np.ndarray, b: np.ndarray, order: int) -> tuple:
    """The Gauss rules with `order + 1` roots of the families with monic
    recurrences `a`, `b` (`(..., m)`, `m >= order + 1`), in numpy float64:
    `roots`, `weights` `(..., order + 1)` and the orthonormal polynomials of
    degree `0..order` at the roots, `values` `(..., order + 1, order + 1)`, by
    Golub-Welsch and the three-term recurrence."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    n = order + 1
    jacobi = np.zeros(a.shape[:-1] + (n, n))
    k = np.arange(n)
    jacobi[..., k, k] = a[..., :n]
    jacobi[..., k[1:], k[:-1]] = jacobi[..., k[:-1], k[1:]] = np.sqrt(b[..., 1:n])
    roots, vectors = np.linalg.eigh(jacobi)
    values = orthonormal_values(a[..., None, :], b[..., None, :], roots, order)
    return roots, vectors[..., 0, :] ** 2, values


def rule_from_recurrence(a: np.ndarray, b: np.ndarray, order: int) -> Rule:
    """The `Rule` of the family with monic recurrence `a`, `b` (at least
    `order + 1` of each), in numpy float64 (`gauss_rules`), without a JAX call
    (MEgPC builds one per element)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    roots, weights, values = gauss_rules(a, b, order)
    return Rule(roots, weights, values, float(a[0]), float(np.sqrt(b[1])))


@_cached
def ecm(basis: PolynomialBasis) -> Design:
    """Nodes of the efficient collocation method (Isukapalli et al. 1998).

    Candidates are points of the tensor grid of the roots of each dimension's
    degree `order + 1` orthonormal polynomial (its Gauss points). Each
    dimension has an *anchor*, its root of largest Gauss weight (the most
    probable; for an odd number of roots of a symmetric law, the centre, as in
    Isukapalli's rule for the standard normal), which a node takes in every
    dimension its term does not depend on. For each basis term in graded
    order, the candidates that take the anchor in every dimension outside the
    term's support are tried nearest the anchor point first (distance in units of
    each standard variable's standard deviation; ties broken by the
    lexicographic order of the root indices), and the first that keeps the
    rows linearly independent is taken. When none does, any unused point of
    the grid is tried in the same order. Deterministic; the rank test is an
    incremental projection, so a few hundred terms take well under a second.

    Unlike Isukapalli's rule, the centre of the measure is not added as a
    candidate of its own: for a skewed law it lies next to a root, and taking
    both costs the outermost root. In one dimension the nodes are then the
    Gauss points and ECM equals Gauss projection.
    """
    check_size(basis, basis.n_terms, "ecm")
    rules = [rule_of(f, basis.order) for f in basis.families]
    return ecm_design(rules, basis.multiindex)


def ecm_axis(roots, weights, values, centre, spread) -> tuple:
    """One dimension's candidates in ECM's order (leading axes: a batch of
    rules; `centre` and `spread` of the batch's shape): the roots, the anchor
    (largest weight, then nearest the centre, then lowest) first and the others
    nearest it first; their distances from the anchor in units of `spread`; and
    the rule's `values` rows in that order."""
    roots, weights = np.asarray(roots), np.asarray(weights)
    centre = np.asarray(centre, np.float64)[..., None]
    spread = np.asarray(spread, np.float64)[..., None]
    keys = (roots, np.round(np.abs(roots - centre) / spread, 10), -weights.round(12))
    anchor = np.take_along_axis(roots, np.lexsort(keys, axis=-1)[..., :1], axis=-1)
    distance = np.round(np.abs(roots - anchor) / spread, 10)
    perm = np.lexsort((roots, distance), axis=-1)
    coords = np.take_along_axis(roots, perm, axis=-1)
    scaled = (coords - coords[..., :1]) / spread
    return coords, scaled, np.take_along_axis(np.asarray(values), perm[..., None], -2)


def ecm_design(rules: list[Rule], index: np.ndarray) -> Design:
    """`ecm` from each dimension's `Rule` and the basis's multi-indices."""
    dim = len(rules)
    order = rules[0].roots.shape[0] - 1
    n_terms = index.shape[0]
    coords, scaled, tables = [], [], []
    for r in rules:
        axis = ecm_axis(r.roots, r.weights, r.values, r.centre, r.spread)
        for out, x in zip((coords, scaled, tables), axis, strict=True):
            out.append(x)

    def rows(points: np.ndarray) -> np.ndarray:
        out = np.ones((points.shape[0], n_terms))
        for i in range(dim):
            out *= tables[i][points[:, i]][:, index[:, i]]
        return out

    def by_distance(points: np.ndarray) -> list[tuple[int, ...]]:
        d2 = sum(scaled[i][points[:, i]] ** 2 for i in range(dim))
        keys = [points[:, i] for i in reversed(range(dim))] + [np.round(d2, 10)]
        return list(map(tuple, points[np.lexsort(keys)].tolist()))

    chosen: dict[tuple[int, ...], None] = {}  # the nodes' root indices, in order
    basis_rows = np.zeros((0, n_terms))  # orthonormal basis of the chosen rows

    def blocks(points: list):
        # The candidates not chosen yet, in order, 16 at a time; lazily, so a
        # term that succeeds early never walks the whole (fallback) grid.
        block = []
        for p in points:
            if p not in chosen:
                block.append(p)
                if len(block) == 16:
                    yield np.asarray(block, dtype=int)
                    block = []
        if block:
            yield np.asarray(block, dtype=int)

    def try_add(points: list) -> bool:
        # Nearest first, in blocks: the first few candidates usually do.
        nonlocal basis_rows
        for block in blocks(points):
            cand = rows(block)
            resid = cand - (cand @ basis_rows.T) @ basis_rows
            resid = resid - (resid @ basis_rows.T) @ basis_rows  # re-orthogonalise
            norms = np.linalg.norm(resid, axis=1)
            ok = np.flatnonzero(norms > _INDEPENDENT * np.linalg.norm(cand, axis=1))
            if ok.size:
                k = ok[0]
                chosen[tuple(int(v) for v in block[k])] = None
                basis_rows = np.vstack([basis_rows, resid[k] / norms[k]])
                return True
        return False

    fallback = None
    for alpha in index:
        support = np.flatnonzero(alpha)
        combos = list(itertools.product(range(order + 1), repeat=len(support)))
        points = np.zeros((len(combos), dim), dtype=int)
        points[:, support] = np.asarray(combos, dtype=int).reshape(len(combos), -1)
        if try_add(by_distance(points)):
            continue
        if fallback is None:
            if (order + 1) ** dim > 2_000_000:
                raise ValueError(
                    f"ECM ran out of candidates for term {tuple(alpha)} and the full "
                    f"candidate grid ({order + 1}^{dim} points) is too large"
                )
            grid = np.asarray(list(itertools.product(range(order + 1), repeat=dim)))
            fallback = by_distance(grid.reshape(-1, dim))
        if not try_add(fallback):
            raise np.linalg.LinAlgError(
                f"ECM found no candidate keeping the design full rank for term "
                f"{tuple(alpha)}"
            )
    points = np.asarray(list(chosen), dtype=int).reshape(-1, dim)
    nodes = np.stack([coords[i][points[:, i]] for i in range(dim)], axis=-1)
    matrix = rows(points)
    cond = _check_condition(matrix, "ecm")
    return Design(nodes, np.linalg.inv(matrix), "ecm", cond)


def ecm_select(scaled: list, tables: list, index: np.ndarray):
    """`ecm_design` for a batch of `K` designs at once, in `jax.numpy` (for
    compiled use), from each dimension's candidates' distances from the anchor
    `scaled[i]` `(K, n)` and values `tables[i]` `(K, n, n)` in ECM's order
    (`ecm_axis`). Returns each design's root positions `(K, terms, d)` and
    projection `(K, terms, terms)`, the inverse of its square matrix.

    The same rule, term by term: of the candidates in the term's support not yet
    taken (else, of every candidate), the nearest (rounded as `ecm_design`
    rounds, ties to the lexicographically first) whose row keeps the rows
    independent. The inverse comes with the rows' Gram-Schmidt basis `Q = S M`
    (`S` triangular) as `Q^T S`, without a factorisation."""
    dim, n = len(scaled), scaled[0].shape[-1]
    grid = np.asarray(list(itertools.product(range(n), repeat=dim)))
    rows = functools.reduce(
        lambda x, y: x * y,
        [tables[i][:, grid[:, i]][:, :, index[:, i]] for i in range(dim)],
    )  # (K, candidates, terms)
    d2 = jnp.round(sum(scaled[i][:, grid[:, i]] ** 2 for i in range(dim)), 10)
    inside = np.stack([np.all(grid[:, t == 0] == 0, axis=1) for t in index])
    n_terms = index.shape[0]
    norms = jnp.sqrt(jnp.sum(rows**2, axis=-1))
    terms = jnp.arange(n_terms)
    # A dependent row keeps a residual of its rounding, a few eps: in float32
    # that passes the host's float64 threshold, so it is at least 1000 eps.
    independent = max(_INDEPENDENT, 1000 * float(jnp.finfo(rows.dtype).eps))

    # Modified Gram-Schmidt over all candidates at once, each new direction
    # taken off twice: `resid` are the candidates' rows less their projections
    # on the chosen directions, `along` those projections' coefficients.
    # Elementwise (the batches are tiny): no batched matrix products.
    def take(t, state):
        resid, along, q, s, chosen, picks = state
        length = jnp.sqrt(jnp.sum(resid**2, axis=-1))
        ok = (length > independent * norms) & ~chosen
        mine = ok & jnp.asarray(inside)[t][None]
        near = jnp.where(mine, d2, jnp.inf)
        near = jnp.where(jnp.any(mine, axis=1, keepdims=True), near, d2)
        pick = jnp.argmin(jnp.where(ok, near, jnp.inf), axis=1)
        hot = jnp.arange(rows.shape[1])[None] == pick[:, None]  # (K, candidates)
        weight = hot.astype(rows.dtype)[..., None]
        size = jnp.sum(jnp.where(hot, length, 0.0), axis=1)[:, None]
        direction = jnp.sum(weight * resid, axis=1) / size
        # The new row of S: e_t less the chosen rows' share of the pick.
        share = jnp.sum(jnp.sum(weight * along, axis=1)[..., None] * s, axis=1)
        srow = (jnp.where(terms == t, 1.0, 0.0)[None] - share) / size
        at = (terms == t)[None, None]
        for _ in range(2):
            p = jnp.sum(resid * direction[:, None], axis=-1, keepdims=True)
            resid = resid - p * direction[:, None]
            along = along + jnp.where(at, p, 0.0)
        q = jnp.where(at.reshape(1, -1, 1), direction[:, None], q)
        s = jnp.where(at.reshape(1, -1, 1), srow[:, None], s)
        picks = jnp.where((terms == t)[None], pick[:, None], picks)
        return resid, along, q, s, chosen | hot, picks

    k = rows.shape[0]
    square = jnp.zeros((k, n_terms, n_terms), rows.dtype)
    state = (
        rows,
        jnp.zeros_like(rows),
        square,
        square,
        jnp.zeros(rows.shape[:2], bool),
    )
    state += (jnp.zeros((k, n_terms), int),)
    _, _, q, s, _, picks = jax.lax.fori_loop(0, n_terms, take, state)
    projection = jnp.sum(q[:, :, :, None] * s[:, :, None, :], axis=1)
    return jnp.asarray(grid)[picks], projection


@_cached
def gauss(basis: PolynomialBasis) -> Design:
    """Tensor Gauss rule with `order + 1` points per dimension (projection)."""
    check_size(basis, (basis.order + 1) ** basis.dim, "gauss")
    rules = [rule_of(f, basis.order) for f in basis.families]
    return gauss_design(rules, basis.multiindex)


def gauss_design(rules: list[Rule], index: np.ndarray) -> Design:
    """`gauss` from each dimension's `Rule` and the basis's multi-indices."""
    grid = np.asarray(
        list(itertools.product(*[range(r.roots.shape[0]) for r in rules]))
    )
    nodes = np.stack([r.roots[grid[:, i]] for i, r in enumerate(rules)], axis=-1)
    weights = np.prod([r.weights[grid[:, i]] for i, r in enumerate(rules)], axis=0)
    matrix = np.ones((grid.shape[0], index.shape[0]))
    for i, r in enumerate(rules):
        matrix *= r.values[grid[:, i]][:, index[:, i]]
    # Orthonormality is exact for this rule, so the Gram matrix is the identity;
    # its condition number says how far rounding moved it.
    cond = _check_condition(matrix.T @ (weights[:, None] * matrix), "gauss")
    return Design(nodes, matrix.T * weights[None, :], "gauss", cond)


class AbstractCollocation(eqx.Module):
    """A collocation rule: where `gpc` solves the model, and how the solutions
    become coefficients (a `Design`)."""

    @abc.abstractmethod
    def design(
        self, basis: PolynomialBasis, standard_icdf: Icdf, key: PRNGKeyArray | None
    ) -> Design:
        """The `Design` of this rule for `basis`.

        **Arguments:**

        - `basis`: the `PolynomialBasis` (families and total degree).
        - `standard_icdf`: maps points of the unit cube `(n, dim)` to standard
          points (`Problem.standard_icdf`), for rules that sample.
        - `key`: a `jax.random` key for rules that sample, else unused (`None`).

        **Returns:** a `Design`.
        """


class AbstractTensorRule(AbstractCollocation):
    """A collocation rule built from one Gauss rule per dimension: its design
    depends on the basis alone, and MEgPC builds its local design on an element
    from the element's per-dimension rules (`from_rules`)."""

    def design(
        self, basis: PolynomialBasis, standard_icdf: Icdf, key: PRNGKeyArray | None
    ) -> Design:
        return self.basis_design(basis)

    @abc.abstractmethod
    def basis_design(self, basis: PolynomialBasis) -> Design:
        """The `Design` of this rule for `basis` (cached)."""

    @abc.abstractmethod
    def from_rules(self, rules: list[Rule], index: np.ndarray) -> Design:
        """The design from each dimension's `Rule` and the basis's
        multi-indices (MEgPC's local rule)."""


class ECM(AbstractTensorRule):
    """The efficient collocation method (Isukapalli et al. 1998): one node per
    basis term, chosen from the tensor Gauss grid (see `ecm`); the square design
    matrix is inverted (paper eq 11). Shorthand `"ecm"`, the default of `gpc`
    and `megpc`."""

    def basis_design(self, basis: PolynomialBasis) -> Design:
        return ecm(basis)

    def from_rules(self, rules: list[Rule], index: np.ndarray) -> Design:
        return ecm_design(rules, index)


class TensorGauss(AbstractTensorRule):
    """The tensor Gauss rule with `order + 1` points per dimension,
    `(order + 1)^dim` nodes, and discrete projection (see `gauss`). Shorthand
    `"gauss"`."""

    def basis_design(self, basis: PolynomialBasis) -> Design:
        return gauss(basis)

    def from_rules(self, rules: list[Rule], index: np.ndarray) -> Design:
        return gauss_design(rules, index)


class Regression(AbstractCollocation):
    """Least squares on `ceil(oversampling * n_terms)` points of the input laws,
    drawn by `sampler` from the key given to `gpc`; the tall design matrix is
    pseudo-inverted. Shorthand `"regression"` (the defaults below).

    **Arguments:**

    - `oversampling`: points per basis term, a finite number >= 1 (2.0).
    - `sampler`: the `vehpc.AbstractSampler` of the points in the unit cube, or
      its string shorthand (`vehpc.Sobol()`).
    - `weighting`: `"none"` (default): points of the input laws, plain least
      squares. `"christoffel"`: points of the basis' induced measure (the laws
      times the mean of the basis terms' squares, drawn a block of points per
      term) and each row weighted by the Christoffel function `P / sum_j
      phi_j(x)^2` (Cohen & Migliorati 2017). For unbounded laws (normal,
      Gamma), whose tails plain sampling leaves uncontrolled, the weighted fit
      is the stable one.
    """

    oversampling: float = eqx.field(default=2.0, static=True)
    sampler: AbstractSampler = eqx.field(default=Sobol(), converter=sampler_of)
    weighting: str = eqx.field(default="none", static=True)

    def __check_init__(self):
        x = self.oversampling
        if isinstance(x, bool) or not isinstance(
            x, (int, float, np.integer, np.floating)
        ):
            raise TypeError(f"`oversampling` must be a number >= 1, got {x!r}")
        if not 1.0 <= x < np.inf:
            raise ValueError(f"`oversampling` must be a finite number >= 1, got {x!r}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(
                f"`weighting` must be one of {WEIGHTINGS}, got {self.weighting!r}"
            )

    def design(
        self, basis: PolynomialBasis, standard_icdf: Icdf, key: PRNGKeyArray | None
    ) -> Design:
        n = int(np.ceil(self.oversampling * basis.n_terms))
        if self.weighting == "christoffel":
            return induced_design(basis, standard_icdf, key, n, self.sampler)
        return sampled_design(basis, standard_icdf, key, n, self.sampler, "regression")


WEIGHTINGS = ("none", "christoffel")
# The induced measure's CDFs are tabulated at these normal scores of the laws'
# probabilities: beyond |z| = 8 the laws hold less than 1.3e-15.
_SCORES = np.linspace(-8.0, 8.0, 4001)


def christoffel_weights(matrix):
    """`P / sum_j phi_j(x_i)^2` of each row of a design matrix `(n, P)` of an
    orthonormal basis (a numpy or a JAX array): the weights of
    `Regression(weighting="christoffel")`."""
    return matrix.shape[1] / (matrix**2).sum(axis=1)


def induced_points(
    basis: PolynomialBasis, standard_icdf: Icdf, u: np.ndarray
) -> np.ndarray:
    """Points `(n, d)` of the basis' induced measure from the unit points `u`:
    the `n` points in `P` consecutive blocks, block `j` drawn from `phi_j^2`
    times the laws (a product over the dimensions, each coordinate by the
    inverse of its CDF, tabulated on the laws' quantiles at `_SCORES`)."""
    import scipy.special

    n, dim = u.shape
    terms = basis.multiindex[np.arange(n) * basis.n_terms // n]
    probabilities = np.repeat(scipy.special.ndtr(_SCORES)[:, None], dim, axis=1)
    grid = np.asarray(standard_icdf(probabilities), np.float64)
    normal = np.exp(-0.5 * _SCORES**2)
    nodes = np.empty((n, dim))
    for i, family in enumerate(basis.families):
        a, b = family.numpy_recurrence(basis.order + 1)
        values = orthonormal_values(a, b, grid[:, i], basis.order)
        for k in np.unique(terms[:, i]):
            density = values[:, k] ** 2 * normal
            steps = (density[1:] + density[:-1]) / 2 * np.diff(_SCORES)
            cdf = np.concatenate([[0.0], np.cumsum(steps)])
            at = terms[:, i] == k
            nodes[at, i] = np.interp(u[at, i] * cdf[-1], cdf, grid[:, i])
    return nodes


def _check_key(key, rule: str) -> None:
    named = "vehpc.SparseRegression" if rule == "sparse" else f"nodes={rule!r}"
    if key is None:
        raise ValueError(
            f"{named} needs a `key` to draw its points, e.g. key=jax.random.key(0)"
        )
    check_key(key)
    if is_traced(key):
        raise TypeError(
            f"{named} builds its design on the host from the points of "
            "`key`, so `key` cannot be traced under jax.jit or jax.vmap; close "
            "over a concrete key"
        )


def induced_design(
    basis: PolynomialBasis,
    standard_icdf: Icdf,
    key: PRNGKeyArray | None,
    n: int,
    sampler: AbstractSampler,
    rule: str = "regression",
) -> Design:
    """The design of `weighting="christoffel"` (`Regression`, or
    `SparseRegression` as `rule="sparse"`): `n` points of the induced measure
    (`induced_points`) and the weighted least-squares projection `pinv(W^1/2
    Psi) W^1/2`, `W` the Christoffel weights (kept as `weights`; the
    minimum-norm fit if the terms outnumber the points)."""
    _check_key(key, rule)
    check_size(basis, n, rule)
    nodes = induced_points(basis, standard_icdf, np.asarray(sampler(key, n, basis.dim)))
    matrix = _basis_matrix(basis, nodes)
    weights = christoffel_weights(matrix)
    root = np.sqrt(weights)[:, None]
    cond = _check_condition(matrix * root, rule) if n >= basis.n_terms else math.inf
    projection = np.linalg.pinv(matrix * root) * root.T
    return Design(nodes, projection, rule, cond, weights)


def sampled_design(
    basis: PolynomialBasis,
    standard_icdf: Icdf,
    key: PRNGKeyArray | None,
    n: int,
    sampler: AbstractSampler,
    rule: str,
) -> Design:
    """`n` points drawn by `sampler` from `key` and the least-squares
    projection (pseudo-inverse) of `basis` on them: the design of the rules
    that sample (`Regression`, `SparseRegression`)."""
    _check_key(key, rule)
    check_size(basis, n, rule)
    u = sampler(key, n, basis.dim)
    nodes = np.asarray(standard_icdf(u), dtype=np.float64)
    matrix = _basis_matrix(basis, nodes)
    cond = _check_condition(matrix, rule) if n >= basis.n_terms else math.inf
    return Design(nodes, np.linalg.pinv(matrix), rule, cond)


# Leja sequences are picked from this many Gauss points of each law (odd: a
# symmetric law's centre is among them); a family tabulated with fewer
# recurrence coefficients uses all it has.
LEJA_CANDIDATES = 65


def leja_sequence(family, n: int) -> np.ndarray:
    """The first `n` points of the weighted discrete Leja sequence of a family
    of `vehpc._polynomials.AbstractPolynomials`, in numpy float64.

    Candidates are the family's Gauss points `x_i` (`LEJA_CANDIDATES`), where
    the law's density is `rho_i = w_i / h_i` (the Gauss weight over the
    candidates' local spacing, a Riemann sum's). The first point is the
    candidate nearest the mean; point `k` is the candidate of largest
    `sqrt(rho_i) |r_k(x_i)|`, `r_k` the orthonormal polynomial of degree `k`
    less its interpolant at the points already taken (LU factorisation with
    row pivoting of the weighted Vandermonde matrix): the discrete form of
    Narayan & Jakeman (2014)'s weighted Leja points, weight `sqrt(rho)`. A
    prefix of the sequence is the sequence of fewer points, so the grids built
    on it are nested."""
    m = LEJA_CANDIDATES
    if isinstance(family, Tabulated):
        m = min(m, family.a.shape[0])
    if n > m:
        raise ValueError(
            f"a Leja sequence of {n} points needs {n} candidates; the family "
            f"{family!r} offers {m}"
        )
    a, b = family.numpy_recurrence(m)
    roots, weights, _ = gauss_rules(a, b, m - 1)
    middle = (roots[1:] + roots[:-1]) / 2
    edges = np.concatenate(
        [2 * roots[:1] - middle[:1], middle, 2 * roots[-1:] - middle[-1:]]
    )
    density = weights / np.diff(edges)
    matrix = np.sqrt(density)[:, None] * orthonormal_values(a, b, roots, n - 1)
    first = int(np.argmin(np.abs(roots - a[0])))
    chosen: list[int] = []
    for k in range(n):
        column = np.abs(matrix[:, k])
        column[chosen] = -1.0
        i = first if k == 0 else int(np.argmax(column))
        chosen.append(i)
        # Eliminate column k below the pivot: the remaining columns become the
        # residuals of the higher degrees after interpolation at the chosen.
        factors = matrix[:, k] / matrix[i, k]
        factors[chosen] = 0.0
        matrix = matrix - factors[:, None] * matrix[i][None, :]
    return roots[chosen]


def is_downward_closed(index: np.ndarray) -> bool:
    """Whether a set of multi-indices `(terms, d)` holds, with each of its
    members, every multi-index below it (one lower in one dimension)."""
    rows = {tuple(r) for r in np.asarray(index).tolist()}
    for r in rows:
        for i, v in enumerate(r):
            if v and r[:i] + (v - 1,) + r[i + 1 :] not in rows:
                return False
    return True


def _combination(index: np.ndarray) -> np.ndarray:
    """Smolyak's combination coefficients of a downward-closed set of
    multi-indices `(terms, d)`: `c_k = sum_e (-1)^|e|` over the `e` in `{0,
    1}^d` with `k + e` in the set (zero wherever all of `k`'s upper
    neighbours are in the set, so only the upper boundary counts). `k + e` can
    be in a downward-closed set only if every `k + e_i` is, so the sum runs
    over subsets of those dimensions, pruned as it goes."""
    rows = {tuple(r): i for i, r in enumerate(index.tolist())}
    out = np.zeros(len(rows), dtype=np.int64)
    for k, i in rows.items():
        up = [j for j in range(len(k)) if k[:j] + (k[j] + 1,) + k[j + 1 :] in rows]
        total, stack = 0, [(k, 0, 0)]
        while stack:
            point, start, sign = stack.pop()
            total += -1 if sign else 1
            for n in range(start, len(up)):
                j = up[n]
                nxt = point[:j] + (point[j] + 1,) + point[j + 1 :]
                if nxt in rows:
                    stack.append((nxt, n + 1, sign ^ 1))
        out[i] = total
    return out


def _leja_levels(family, top: int) -> list:
    """Levels `1..top` of the Leja rule: the first `n` Leja points and the map
    from values there to the coefficients of their interpolant in the
    orthonormal polynomials of degree `< n`."""
    z = leja_sequence(family, top)
    a, b = family.numpy_recurrence(top + 1)
    v = orthonormal_values(a, b, z, top - 1)
    return [(z[:n], np.linalg.inv(v[:n, :n])) for n in range(1, top + 1)]


def _gauss_levels(family, top: int) -> list:
    """Levels `1..top` of the Gauss rule: its `n` points and the discrete
    projection on the orthonormal polynomials of degree `< n`."""
    rules = [rule_of(family, n - 1) for n in range(1, top + 1)]
    return [(r.roots, r.values.T * r.weights[None, :]) for r in rules]


SPARSE_RULES = {"gauss": _gauss_levels, "leja": _leja_levels}


class SparseGrid(AbstractCollocation):
    """Smolyak's sparse grid: the combination of tensor rules of `l_i` points
    in dimension `i` over the levels `l = k + 1` of the basis's multi-indices
    `k` (Gerstner & Griebel 1998), each tensor rule projecting on its own
    polynomials of degree `< l_i`; their combination projects on the basis,
    exactly for every polynomial it spans.

    **Arguments:**

    - `rule`: the one-dimensional rules. `"gauss"` (default): each input law's
      Gauss rule of `l` points; the grids do not nest (the symmetric laws'
      centres are shared), and the mean is the Smolyak quadrature of the Gauss
      rules, exact for far more than the basis (to degree `2 l_i - 1` in each
      combined rule; to total degree `2 p + 1` on a total-degree basis).
      `"leja"`: the first `l` points of the law's weighted Leja sequence
      (`leja_sequence`; Narayan & Jakeman 2014) and interpolation: the grids
      nest into one node per basis term, the combination is the interpolant
      at those nodes, and the nodes of order `p` are among those of order `p +
      1`, so raising the order costs only the new nodes' solves.

    Any downward-closed basis (total degree, `vehpc.Hyperbolic`, a
    `vehpc.Terms` closed under lowering an index) has a grid; others are
    refused. Shorthand `"sparse-grid"` (`SparseGrid()`)."""

    rule: str = eqx.field(default="gauss", static=True)

    def __check_init__(self):
        if self.rule not in SPARSE_RULES:
            raise ValueError(
                f"`rule` must be one of {tuple(SPARSE_RULES)}, got {self.rule!r}"
            )

    def design(
        self, basis: PolynomialBasis, standard_icdf: Icdf, key: PRNGKeyArray | None
    ) -> Design:
        return sparse_grid(basis, self.rule)


def sparse_grid(basis: PolynomialBasis, rule: str = "gauss") -> Design:
    """The design of `SparseGrid(rule)` for `basis` (cached per rule)."""
    return {"gauss": _sparse_gauss, "leja": _sparse_leja}[rule](basis)


def _sparse_design(basis: PolynomialBasis, rule: str) -> Design:
    index = np.asarray(basis.multiindex)
    if not is_downward_closed(index):
        raise ValueError(
            "nodes=vehpc.SparseGrid() needs a downward-closed basis (with each "
            "term, every term one degree lower in one input); this basis's "
            "multi-indices are not: use a total-degree or vehpc.Hyperbolic "
            "truncation"
        )
    top = index.max(axis=0) + 1
    levels = [
        SPARSE_RULES[rule](f, int(n)) for f, n in zip(basis.families, top, strict=True)
    ]
    coefficients = _combination(index)
    blocks, points = [], []
    for k, c in zip(index, coefficients, strict=True):
        if c == 0:
            continue
        ops = [levels[i][n] for i, n in enumerate(k.tolist())]
        grid = np.indices([int(n) + 1 for n in k]).reshape(len(k), -1).T
        rows = np.flatnonzero(np.all(index <= k, axis=1))
        block = np.full((rows.shape[0], grid.shape[0]), float(c))
        for i, (_, m) in enumerate(ops):
            block *= m[index[rows, i]][:, grid[:, i]]
        blocks.append((rows, block))
        points.append(np.stack([z[grid[:, i]] for i, (z, _) in enumerate(ops)], -1))
    # The grids' shared points (the Leja grids' all, the Gauss grids' centres
    # of symmetric laws) are one node, in the order they first appear.
    every = np.concatenate(points)
    _, first, which = np.unique(
        np.round(every, 10), axis=0, return_index=True, return_inverse=True
    )
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    nodes = every[first[order]]
    check_size(basis, nodes.shape[0], "sparse-grid")
    projection = np.zeros((index.shape[0], nodes.shape[0]))
    offset = 0
    for rows, block in blocks:
        ids = rank[which.ravel()[offset : offset + block.shape[1]]]
        np.add.at(projection, (rows[:, None], ids[None, :]), block)
        offset += block.shape[1]
    cond = _check_condition(_basis_matrix(basis, nodes), "sparse-grid")
    return Design(nodes, projection, "sparse-grid", cond)


@_cached
def _sparse_gauss(basis: PolynomialBasis) -> Design:
    return _sparse_design(basis, "gauss")


@_cached
def _sparse_leja(basis: PolynomialBasis) -> Design:
    return _sparse_design(basis, "leja")


_SHORTHANDS = {
    "ecm": ECM,
    "gauss": TensorGauss,
    "regression": Regression,
    "sparse-grid": SparseGrid,
}
RULES = tuple(_SHORTHANDS)


def collocation_of(nodes: AbstractCollocation | str) -> AbstractCollocation:
    """The `AbstractCollocation` named by `nodes`: a rule itself, or one of the
    shorthands of `RULES` for its default-configured rule (`"ecm"`: `ECM()`,
    `"gauss"`: `TensorGauss()`, `"regression"`: `Regression()`,
    `"sparse-grid"`: `SparseGrid()`).

    **Raises:** `ValueError` for an unknown string, `TypeError` for anything else
    that is not a rule.
    """
    return instance_of(
        nodes, AbstractCollocation, _SHORTHANDS, "nodes", "vehpc.TensorGauss()"
    )
