"""Multi-element generalised polynomial chaos (paper section 3.2), fixed partition.

The random space is cut into boxes, each with its own local gPC; the global
moments are recombined from the local ones (eqs 18-20).

**Where the elements live.** Elements are boxes `[a, b]` in the unit cube of
probabilities `u`, with `u_i = CDF_i(X_i)`; `u` is uniform on `[0, 1]^d` whatever
the input laws, so an element's probability is `prod(b_i - a_i)` (the paper's
`V_k`) and the conditional law of `u` on it is uniform. The local variable
`xi^k` in `[-1, 1]^d` maps to `u = a + (b - a)(xi^k + 1)/2` (eq 16), then to the
standard point by `Problem.standard_icdf(u)` and to physical values by
`Problem.from_standard`. The local basis is Legendre in `xi^k`, orthonormal for
that conditional measure.

For a uniform input the map through the CDF is affine, so this is exactly eq 16.
For any other law the response is composed with the inverse CDF: smooth inside
the interior elements, but with a singular derivative as `u -> 0` or `1` (an
unbounded law's tails), so convergence in the outer elements is algebraic,
not spectral.
"""

import itertools
import warnings
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from . import _collocation
from ._basis import PolynomialBasis
from ._ensemble import solve_ensemble
from ._model import AbstractHostModel
from ._polynomials import Legendre
from ._problem import Problem, substitute
from ._progress import ProgressBar
from ._statistics import safe_sqrt

_RULES = ("ecm", "gauss")
_RESTARTS = ("project", "resolve")
# Element probabilities must sum to one within this, and overlap by less.
_TILE_TOL = 1e-12
# Below this share of the RMS value a local variance counts as zero (as in gPC).
_DETERMINISTIC = 1e-10


def _bounds(name: str, value) -> np.ndarray:
    if isinstance(value, jax.core.Tracer):
        raise TypeError(f"`{name}` of an Element must be concrete, not traced")
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 or arr.shape[0] < 1:
        raise ValueError(
            f"`{name}` of an Element must be a 1-D array of the element's bounds "
            f"per dimension, got shape {arr.shape}"
        )
    return arr


class Element(eqx.Module):
    """A box `[low, high]` of the unit cube of probabilities `u = CDF(X)`.

    **Arguments:**

    - `low`, `high`: the bounds per random dimension, shape `(dim,)`, with
      `0 <= low < high <= 1`.

    Its `probability` is `prod(high - low)` (the paper's `V_k`).
    """

    low: Float[np.ndarray, " dim"]
    high: Float[np.ndarray, " dim"]

    def __init__(self, low: Float[ArrayLike, " dim"], high: Float[ArrayLike, " dim"]):
        self.low = _bounds("low", low)
        self.high = _bounds("high", high)

    def __check_init__(self):
        if self.low.shape != self.high.shape:
            raise ValueError(
                f"Element `low` and `high` must have the same shape, got "
                f"{self.low.shape} and {self.high.shape}"
            )
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))):
            raise ValueError("Element bounds must be finite")
        if not (np.all(self.low >= 0.0) and np.all(self.high <= 1.0)):
            raise ValueError(
                f"Element bounds must lie in the unit cube [0, 1], got low="
                f"{self.low} and high={self.high}"
            )
        if not np.all(self.low < self.high):
            raise ValueError(
                f"Element needs low < high in every dimension, got low={self.low} "
                f"and high={self.high}"
            )

    @property
    def probability(self) -> float:
        """`prod(high - low)`: the probability of the element."""
        return float(np.prod(self.high - self.low))


def _grid_elements(grid, dim: int) -> tuple[Element, ...]:
    counts = (grid,) * dim if not isinstance(grid, (tuple, list)) else tuple(grid)
    for c in counts:
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)):
            raise TypeError(
                f"`grid` must be an int or a tuple of ints (one per dimension), "
                f"got {grid!r}"
            )
        if c < 1:
            raise ValueError(f"`grid` entries must be >= 1, got {grid!r}")
    if len(counts) != dim:
        raise ValueError(
            f"`grid` must have one entry per random dimension ({dim}), got {grid!r}"
        )
    edges = [np.linspace(0.0, 1.0, int(c) + 1) for c in counts]
    return tuple(
        Element(
            [edges[i][j] for i, j in enumerate(cell)],
            [edges[i][j + 1] for i, j in enumerate(cell)],
        )
        for cell in itertools.product(*[range(int(c)) for c in counts])
    )


def _check_tiling(elements, dim: int) -> tuple[Element, ...]:
    if isinstance(elements, Element) or not isinstance(elements, Sequence):
        raise TypeError(
            f"`elements` must be a sequence of vehpc.Element, got {type(elements)}"
        )
    elements = tuple(elements)
    if len(elements) == 0:
        raise ValueError("`elements` must not be empty")
    for k, e in enumerate(elements):
        if not isinstance(e, Element):
            raise TypeError(f"elements[{k}] must be a vehpc.Element, got {type(e)}")
        if e.low.shape != (dim,):
            raise ValueError(
                f"elements[{k}] has {e.low.shape[0]} dimensions, the problem {dim}"
            )
    low = np.stack([e.low for e in elements])
    high = np.stack([e.high for e in elements])
    total = float(np.sum(np.prod(high - low, axis=1)))
    widths = np.minimum(high[:, None], high[None]) - np.maximum(low[:, None], low[None])
    overlap = np.prod(np.clip(widths, 0.0, None), axis=-1)
    np.fill_diagonal(overlap, 0.0)
    if np.any(overlap > _TILE_TOL):
        i, j = np.unravel_index(int(np.argmax(overlap)), overlap.shape)
        raise ValueError(
            f"`elements` is an a-priori grid that does not tile the space: "
            f"elements[{i}] and elements[{j}] overlap (probability "
            f"{overlap[i, j]:.3g})"
        )
    if abs(total - 1.0) > _TILE_TOL:
        raise ValueError(
            f"`elements` is an a-priori grid that does not tile the space: the "
            f"element probabilities sum to {total!r}, not 1"
        )
    return elements


class MEgPCResult(eqx.Module):
    """A piecewise gPC expansion over a partition of the unit cube of `u`.

    - `coefficients`: `(n_elements, n_terms, times, states)`, element `k`'s
      local coefficients in `basis` (Legendre in the local variable).
    - `elements`: the `Element`s, in the order of `coefficients`.
    - `mean`, `var`, `std`: `(times, states)`, by eqs 18-20.
    - `nodes`: the local collocation nodes shared by every element, `(n, dim)`.
    - `born`: `(n_elements,)`, the time at which each element was created (the
      first output time for the initial partition; the split time otherwise).
    - `n_elements`: `(times,)`, how many elements were active at each output time.
    - `split_times`: the output times at which some element was split (empty for
      a fixed partition).
    - `basis`, `names`, `distributions`, `ts`, `rule`.

    Before its split time an element's coefficients are its ancestor's expansion
    restricted to it (exact: a polynomial restricted to a sub-box is a polynomial
    of the same degree), so eqs 18-20 over the final elements give at every time
    the moments of the partition active then. Calling the result evaluates the
    surrogate at points of the unit cube `u`.
    """

    coefficients: Float[Array, "elements terms times states"]
    elements: tuple[Element, ...]
    basis: PolynomialBasis
    nodes: Float[Array, "nodes dim"]
    distributions: tuple
    ts: Float[Array, " times"]
    born: Float[np.ndarray, " elements"]
    n_elements: Int[np.ndarray, " times"]
    split_times: Float[np.ndarray, " splits"]
    names: tuple[str, ...] = eqx.field(static=True)
    rule: str = eqx.field(static=True)

    @property
    def probabilities(self) -> Float[Array, " elements"]:
        """The probability `V_k` of each element."""
        return jnp.asarray([e.probability for e in self.elements])

    @property
    def local_var(self) -> Float[Array, "elements times states"]:
        """Each element's local variance `sigma_k^2` (eq 20)."""
        return jnp.sum(self.coefficients[:, 1:] ** 2, axis=1)

    @property
    def mean(self) -> Float[Array, "times states"]:
        return jnp.tensordot(self.probabilities, self.coefficients[:, 0], axes=1)

    @property
    def var(self) -> Float[Array, "times states"]:
        spread = self.local_var + (self.coefficients[:, 0] - self.mean) ** 2
        return jnp.tensordot(self.probabilities, spread, axes=1)

    @property
    def std(self) -> Float[Array, "times states"]:
        return safe_sqrt(self.var)

    def local_eta(self) -> Float[Array, "elements times states"]:
        """Eq 21's `eta_k`: the share of each element's local variance held by its
        terms of the highest degree (0 where the local variance is zero, and for
        `order` 0)."""
        sq = self.coefficients**2
        top = self.basis.degree_of() == self.basis.order
        if self.basis.order == 0:
            return jnp.zeros_like(sq[:, 0])
        var = self.local_var
        positive = var > _DETERMINISTIC**2 * jnp.sum(sq, axis=1)
        denom = jnp.where(positive, var, 1.0)
        return jnp.where(positive, jnp.sum(sq[:, top], axis=1) / denom, 0.0)

    def __call__(
        self, u: Float[ArrayLike, "*batch dim"]
    ) -> Float[Array, "*batch times states"]:
        """The surrogate at points `u` of the unit cube (last axis: dimensions).

        Each point is evaluated in the element that holds it (`low <= u < high`,
        or `u <= 1` on the cube's upper faces); points outside `[0, 1]^d` give NaN.
        """
        u = jnp.asarray(u, dtype=float)
        dim = self.basis.dim
        if u.shape[-1:] != (dim,):
            raise ValueError(
                f"`u` must have last axis of size {dim} (the random dimensions "
                f"{self.names}), got shape {u.shape}"
            )
        low = jnp.asarray(np.stack([e.low for e in self.elements]))
        high = jnp.asarray(np.stack([e.high for e in self.elements]))
        return _evaluate(self.basis, self.coefficients, low, high, u)


@eqx.filter_jit
def _evaluate(basis, coefficients, low, high, u):
    # Compiled: evaluated eagerly, the basis's `lax.scan` recompiles on every call.
    lead = (slice(None),) + (None,) * (u.ndim - 1)
    lo, hi = low[lead], high[lead]
    upper = (u < hi) | ((hi == 1.0) & (u <= 1.0))
    inside = jnp.all((u >= lo) & upper, axis=-1)
    k = jnp.argmax(inside, axis=0)
    found = jnp.any(inside, axis=0)
    xi = 2.0 * (u - low[k]) / (high[k] - low[k]) - 1.0
    values = jnp.einsum("...j,...jts->...ts", basis(xi), coefficients[k])
    return jnp.where(found[..., None, None], values, jnp.nan)


@eqx.filter_jit
def _basis_values(basis: PolynomialBasis, xi):
    return basis(xi)


def _check_fraction(name: str, value, low: float, high: float, *, open_high=True):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise TypeError(f"`{name}` must be a number, got {value!r}")
    ok = low < value < high if open_high else low < value <= high
    if not ok:
        bracket = ")" if open_high else "]"
        raise ValueError(f"`{name}` must lie in ({low}, {high}{bracket}, got {value!r}")
    return float(value)


def _check_choice(name: str, value, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"`{name}` must be one of {choices}, got {value!r}")
    return value


def _check_count(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"`{name}` must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"`{name}` must be >= {minimum}, got {value}")
    return int(value)


class _Splitting(eqx.Module):
    """The adaptive criterion (eqs 22-24) and its bounds."""

    theta1: float
    alpha: float
    theta2: float
    check_every: int
    max_elements: int
    min_width: float
    element_batch: int
    restart: str
    noise: float


def _local_coefficients(projection, ys):
    # (terms, nodes) x (elements, nodes, ..., states) -> (elements, terms, ...)
    return np.einsum("jn,kn...->kj...", projection, ys)


def _eta(basis: PolynomialBasis, c: np.ndarray, noise: float):
    """Eq 21 per element and state from local coefficients `(K, terms, S)`.

    A state counts as deterministic in an element (eta = 0) when its local
    variance is below `_DETERMINISTIC**2` of its mean square or below `noise**2`
    (a multiple of the integrator's `atol`: the solver's own noise).
    """
    sq = c**2
    var = np.sum(sq[:, 1:], axis=1)
    top = basis.degree_of() == basis.order
    positive = (var > _DETERMINISTIC**2 * np.sum(sq, axis=1)) & (var > noise**2)
    eta = np.where(positive, np.sum(sq[:, top], axis=1) / np.where(var > 0, var, 1), 0)
    return eta, sq


def _split_dims(basis: PolynomialBasis, sq: np.ndarray, theta2: float) -> np.ndarray:
    """Eqs 23-24 for one element and state: the dimensions to halve."""
    index = basis.multiindex
    top = basis.degree_of() == basis.order
    total = np.sum(sq[top])
    r = np.zeros(basis.dim)
    for i in range(basis.dim):
        pure = np.flatnonzero(top & (index[:, i] == basis.order))
        r[i] = sq[pure].sum() / total if total > 0 else 0.0
    return r >= theta2 * r.max()


def _children(low: np.ndarray, high: np.ndarray, dims: np.ndarray):
    mid = (low + high) / 2
    out = []
    for halves in itertools.product(*[(0, 1) if d else (None,) for d in dims]):
        lo, hi = low.copy(), high.copy()
        for i, h in enumerate(halves):
            if h == 0:
                hi[i] = mid[i]
            elif h == 1:
                lo[i] = mid[i]
        out.append((lo, hi))
    return out


def _child_values(basis, design, parent, child) -> np.ndarray:
    """The parent's basis at the child's nodes, `(nodes, terms)` (eqs 25-27).

    Times the parent's local coefficients it gives the child's nodal states at a
    split; the child's projection of it maps parent coefficients to the child's.
    A polynomial of total degree `p` restricted to a sub-box is one of total
    degree `p` in the child's variable, so that map is exact.
    """
    (plo, phi), (clo, chi) = parent, child
    u = clo + (chi - clo) * (np.asarray(design.nodes) + 1.0) / 2.0
    z = 2.0 * (u - plo) / (phi - plo) - 1.0
    return np.asarray(_basis_values(basis, jnp.asarray(z)))


def _to_params(problem: Problem, xi: np.ndarray, low, high) -> Array:
    u = (low[:, None] + (high - low)[:, None] * (xi[None] + 1.0) / 2.0).reshape(
        -1, problem.dim
    )
    return problem.from_standard(problem.standard_icdf(jnp.asarray(u)))


@eqx.filter_jit
def _initial_states(model, names, params):
    return jax.vmap(lambda p: substitute(model, names, p).initial_state())(params)


def _solve_elements(problem, xi, low, high, y0, window, batch, span):
    """Nodal trajectories `(elements, nodes, len(window), states)` of the boxes
    `low, high`, solved `batch` elements per call (the last call padded with
    repeats, so every call has the same shape), from `y0` `(elements, nodes,
    states)` or, if `None`, from each node's initial state."""
    n_el, n_nodes = low.shape[0], xi.shape[0]
    out = []
    for start in range(0, n_el, batch):
        rows = np.minimum(np.arange(start, start + batch), n_el - 1)
        ys = solve_ensemble(
            problem,
            _to_params(problem, xi, low[rows], high[rows]),
            labels=[
                f"element {k} node {m} ({span})" for k in rows for m in range(n_nodes)
            ],
            y0=None
            if y0 is None
            else jnp.asarray(y0[rows].reshape(batch * n_nodes, -1)),
            ts=jnp.asarray(window),
        )
        ys = np.asarray(ys).reshape((batch, n_nodes) + ys.shape[1:])
        out.append(ys[: min(batch, n_el - start)])
    return np.concatenate(out)


def _adaptive(problem, basis, design, elements, split: _Splitting, progress: bool):
    """Integrate window by window, splitting elements between windows.

    Returns the final boxes, each element's birth time and coefficient history
    `(elements, terms, times, states)`, the active count per time, and the split
    times.
    """
    xi = np.asarray(design.nodes)
    n_nodes = xi.shape[0]
    ts = np.asarray(problem.ts)
    n_times = ts.shape[0]
    width = split.check_every
    low = np.stack([e.low for e in elements])
    high = np.stack([e.high for e in elements])
    born = np.full(low.shape[0], ts[0])
    params = _to_params(problem, xi, low, high)
    y = np.asarray(_initial_states(problem.model, problem.names, params))
    y = y.reshape(low.shape[0], n_nodes, -1)
    history = np.zeros((low.shape[0], basis.n_terms, n_times, y.shape[-1]))
    history[:, :, 0] = _local_coefficients(design.projection, y)
    n_active = np.zeros(n_times, dtype=int)
    splits, warned = [], set()
    bar = ProgressBar("megpc", ts[-1] - ts[0], progress)
    i = 0
    while True:
        # Split the elements whose criterion (eq 22) holds at ts[i] (not at the
        # last time: nothing would be integrated on the children).
        fresh = np.zeros(low.shape[0], dtype=bool)
        if i < n_times - 1:
            low, high, born, y, history, fresh = _split(
                problem, basis, design, split, i, low, high, born, y, history, warned
            )
        if fresh.any():
            splits.append(ts[i])
        if fresh.any() and split.restart == "resolve" and i > 0:
            # The children's nodes are parameter values like any other: solve
            # them from the start (over ts[:i + 1], padded to len(ts)).
            window = np.concatenate([ts[: i + 1], np.full(n_times - 1 - i, ts[i])])
            new = np.flatnonzero(fresh)
            ys = _solve_elements(
                problem,
                xi,
                low[new],
                high[new],
                None,
                window,
                split.element_batch,
                f"re-solved from t = {ts[0]:.6g} to {ts[i]:.6g}",
            )
            history[new, :, : i + 1] = _local_coefficients(
                design.projection, ys[:, :, : i + 1]
            )
            y[new] = ys[:, :, i]
        n_active[i] = low.shape[0]
        if i == n_times - 1:
            break
        j = min(i + width, n_times - 1)
        # The last window is padded with its end time to the same length.
        window = np.concatenate([ts[i : j + 1], np.full(i + width - j, ts[j])])
        ys = _solve_elements(
            problem,
            xi,
            low,
            high,
            y,
            window,
            split.element_batch,
            f"window t = {ts[i]:.6g} to {ts[j]:.6g}",
        )
        history[:, :, i + 1 : j + 1] = _local_coefficients(
            design.projection, ys[:, :, 1 : j - i + 1]
        )
        n_active[i + 1 : j] = low.shape[0]
        y = ys[:, :, j - i]
        i = j
        bar.update(ts[i] - ts[0], f"t = {ts[i]:.4g}, {low.shape[0]} elements")
    bar.close()
    return low, high, born, history, n_active, np.asarray(splits)


def _split(problem, basis, design, split, i, low, high, born, y, history, warned):
    c = _local_coefficients(design.projection, y)
    eta, sq = _eta(basis, c, split.noise)
    worst = np.argmax(eta, axis=1)
    eta = eta[np.arange(eta.shape[0]), worst]
    volume = np.prod(high - low, axis=1)
    score = eta**split.alpha * volume
    candidates = [int(k) for k in np.argsort(-score) if score[k] > split.theta1]
    if not candidates:
        return low, high, born, y, history, np.zeros(low.shape[0], dtype=bool)
    count = low.shape[0]
    plan = {}
    for k in candidates:
        dims = _split_dims(basis, sq[k, :, worst[k]], split.theta2)
        small = dims & ((high[k] - low[k]) / 2 < split.min_width)
        if small.any():
            dims &= ~small
            if "width" not in warned:
                warned.add("width")
                warnings.warn(
                    f"megpc: an element reached the smallest width min_width="
                    f"{split.min_width:g} at t = {problem.ts[i]:.6g}; it is not "
                    f"split further along that dimension",
                    RuntimeWarning,
                    stacklevel=4,
                )
        if not dims.any():
            continue
        extra = 2 ** int(dims.sum()) - 1
        if count + extra > split.max_elements:
            if "count" not in warned:
                warned.add("count")
                warnings.warn(
                    f"megpc: reached max_elements={split.max_elements} at t = "
                    f"{problem.ts[i]:.6g}; further splits are skipped",
                    RuntimeWarning,
                    stacklevel=4,
                )
            continue
        count += extra
        plan[k] = dims
    if not plan:
        return low, high, born, y, history, np.zeros(low.shape[0], dtype=bool)
    rows = []  # (low, high, born, nodal states, history, fresh) of each element
    for k in range(low.shape[0]):
        if k not in plan:
            rows.append((low[k], high[k], born[k], y[k], history[k], False))
            continue
        for clo, chi in _children(low[k], high[k], plan[k]):
            values = _child_values(basis, design, (low[k], high[k]), (clo, chi))
            # The child inherits the parent's past restricted to its box, and
            # restarts from the parent's expansion at its own nodes.
            restrict = np.asarray(design.projection) @ values
            child_h = np.zeros_like(history[k])
            child_h[:, : i + 1] = np.einsum(
                "ab,b...->a...", restrict, history[k, :, : i + 1]
            )
            rows.append((clo, chi, float(problem.ts[i]), values @ c[k], child_h, True))
    return tuple(np.stack(column) for column in zip(*rows, strict=True))


def megpc(
    problem: Problem,
    order: int,
    theta1: float | None = None,
    alpha: float = 0.5,
    theta2: float = 0.5,
    *,
    elements: Sequence[Element] | None = None,
    grid: int | tuple[int, ...] | None = None,
    nodes: str = "ecm",
    check_every: int | None = None,
    max_elements: int = 256,
    min_width: float = 2.0**-10,
    element_batch: int = 16,
    restart: str = "resolve",
    progress: bool = False,
) -> MEgPCResult:
    """Multi-element gPC of `problem`'s trajectories (paper section 3.2).

    **Arguments:**

    - `problem`: the `Problem`.
    - `order`: total degree `p` of every local expansion.
    - `theta1`: the splitting threshold of eq 22. `None` (default) keeps the
      initial partition fixed: one solve of every element's nodes over all of
      `ts` (differentiable, e.g. `megpc(q, 3, elements=earlier.elements)`).
      A number enables adaptive splitting in time (the paper uses 1e-3).
    - `alpha`: the exponent of eq 22, in `(0, 1)` (0.5).
    - `theta2`: eq 24's share, in `(0, 1]` (0.5): an element is halved along the
      dimensions whose sensitivity `r_i` (eq 23) is at least `theta2` times the
      largest.
    - `elements`: the initial partition, a sequence of `Element`s that tiles the
      unit cube of probabilities (non-overlapping, probabilities summing to 1).
    - `grid`: alternatively an int (that many equal-probability intervals in each
      dimension) or a tuple of ints per dimension: `prod(grid)` elements, the
      last dimension varying fastest. Give `elements` or `grid`, not both;
      neither means `grid=1`, one element (plain gPC for uniform inputs).
    - `nodes`: the local rule, `"ecm"` (default, one node per term) or `"gauss"`
      (tensor Gauss-Legendre projection), shared by every element.
    - `check_every`: adaptive only: the criterion is checked every this many
      output intervals (a time window); by default `len(ts) // 50`, at least 1.
    - `max_elements`: adaptive only: no split beyond this many elements (256),
      with a warning when it is reached.
    - `min_width`: adaptive only: no element is halved below this width in `u`
      along any dimension (2**-10), with a warning when it is reached.
    - `element_batch`: adaptive only: elements solved per compiled call (16,
      the fastest of 4-32 on the quarter car in `benchmarks/bench_megpc.py`);
      the last batch of a window is padded, so the solve compiles once per run.
    - `restart`: adaptive only: how a split element's children get their states
      at the split time. `"resolve"` (default): the children's nodes are solved
      again from the first output time, which collocation allows since each node
      is a parameter value: exact states, and exact histories before the split,
      at the cost of integrating the new nodes up to the split time. `"project"`:
      the paper's eqs 25-27, the parent's expansion evaluated at the children's
      nodes, as a Galerkin MEgPC must; the expansion's error at the split then
      stays in the children's trajectories (on the quarter car with normal
      inputs and the step road, 2.3% of the peak std against 0.07% re-solved).
    - `progress`: adaptive only: show a progress bar of the time reached (and the
      element count) on stderr.

    **Returns:** a `MEgPCResult`.

    Elements are boxes in the unit cube of probabilities `u = CDF(X)`; element
    `k`'s local variable `xi` in `[-1, 1]^d` maps to `u = a + (b - a)(xi + 1)/2`,
    then through `Problem.standard_icdf` and `Problem.from_standard`, and the
    local basis is Legendre in `xi`. Uniform inputs give exactly eq 16. For other
    laws the response is composed with the inverse CDF, whose derivative is
    singular as `u -> 0, 1`: the outer elements converge only algebraically
    (about 1/N in the mean for a normal input).

    **Adaptive splitting.** Time is cut into windows of `check_every` output
    intervals. All elements' nodes are integrated over a window (from their
    states at its start, in fixed-size batches through `solve_ensemble`); at its
    end each element's `eta_k` (eq 21, the largest over the states) is compared
    with eq 22, `eta_k**alpha * V_k > theta1`. A split element is halved along
    the dimensions of eq 24 (`r_i` from the state with the largest `eta_k`), and
    its children start from the parent's expansion evaluated at their nodes
    (eqs 25-27), then the next window follows. A state whose local standard
    deviation is below `10 * Integrator.atol` counts as deterministic.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"`problem` must be a vehpc.Problem, got {type(problem)}")
    _check_choice("nodes", nodes, _RULES)
    dim = problem.dim
    basis = PolynomialBasis((Legendre(),) * dim, order)
    if elements is not None and grid is not None:
        raise ValueError("give `elements` or `grid`, not both")
    if elements is None:
        elements = _grid_elements(1 if grid is None else grid, dim)
    else:
        elements = _check_tiling(elements, dim)
    n_times = problem.ts.shape[0]
    split = None
    if theta1 is not None:
        if isinstance(problem.ts, jax.core.Tracer):
            raise TypeError("adaptive megpc needs concrete `ts`, not traced ones")
        if isinstance(problem.model, AbstractHostModel):
            raise TypeError(
                "adaptive megpc restarts elements from their states, which a host "
                "model (vehpc.AbstractHostModel) cannot be restarted from; use a "
                "fixed partition (theta1=None)"
            )
        if check_every is None:
            check_every = max(1, n_times // 50)
        split = _Splitting(
            theta1=_check_fraction("theta1", theta1, 0.0, np.inf),
            alpha=_check_fraction("alpha", alpha, 0.0, 1.0),
            theta2=_check_fraction("theta2", theta2, 0.0, 1.0, open_high=False),
            check_every=_check_count("check_every", check_every, 1),
            max_elements=_check_count("max_elements", max_elements, len(elements)),
            min_width=_check_fraction(
                "min_width", min_width, 0.0, 0.5, open_high=False
            ),
            element_batch=_check_count("element_batch", element_batch, 1),
            restart=_check_choice("restart", restart, _RESTARTS),
            noise=10.0 * problem.integrator.atol,
        )
    design = _collocation.ecm(basis) if nodes == "ecm" else _collocation.gauss(basis)
    xi = np.asarray(design.nodes)
    if split is not None:
        low, high, born, history, n_active, split_times = _adaptive(
            problem, basis, design, elements, split, progress
        )
        elements = tuple(Element(lo, hi) for lo, hi in zip(low, high, strict=True))
        coefficients = jnp.asarray(history)
    else:
        n_elements, n_nodes = len(elements), xi.shape[0]
        low = np.stack([e.low for e in elements])
        high = np.stack([e.high for e in elements])
        labels = [
            f"element {k} node {j}" for k in range(n_elements) for j in range(n_nodes)
        ]
        ys = solve_ensemble(problem, _to_params(problem, xi, low, high), labels=labels)
        ys = ys.reshape((n_elements, n_nodes) + ys.shape[1:])
        coefficients = jnp.einsum("jn,knts->kjts", jnp.asarray(design.projection), ys)
        born = np.full(n_elements, float(problem.ts[0]))
        n_active = np.full(n_times, n_elements)
        split_times = np.zeros(0)
    return MEgPCResult(
        coefficients=coefficients,
        elements=elements,
        basis=basis,
        nodes=jnp.asarray(xi),
        distributions=problem.distributions,
        ts=problem.ts,
        born=born,
        n_elements=n_active,
        split_times=split_times,
        names=problem.names,
        rule=nodes,
    )
