"""The previous MEgPC (an adaptive host loop over element batches), kept as the
reference `tests/test_megpc_reference.py` compares the current one with.

Multi-element generalised polynomial chaos (paper section 3.2).

The random space is cut into boxes, each with its own local gPC; the global
moments are recombined from the local ones (eqs 18-20), and elements split
adaptively during the time integration (eqs 21-27).

**Where the elements live.** Elements are boxes `[a, b]` in the unit cube of
probabilities `u`, with `u_i = CDF_i(X_i)`, so an element's probability is
`prod(b_i - a_i)` (the paper's `V_k`) whatever the input laws.

**Local bases.** In each element every input keeps its own conditional law, and
the local basis is orthonormal under it (Wan & Karniadakis's ME-gPC for
arbitrary measures). For a uniform input the conditional law is uniform: Legendre
polynomials in the affine local variable of eq 16, exactly the paper's
construction. For any other law (normal, Gamma, Beta) the element's conditional
density of the standard variable is discretised by a 96-point Gauss-Legendre rule
over its range (unbounded tails cut at probability 1e-14) and the recurrence of
its orthonormal polynomials follows by the Stieltjes procedure, in the local
variable `z = (x - m) / s` with `m`, `s` the conditional mean and standard
deviation. The response stays a smooth function of `z`, so even the elements
holding a normal's tails converge spectrally. (The discretisation is exact to
rounding for densities smooth over the element; a Gamma or Beta density that is
unbounded at an end of its support is resolved less well in the element there.)
"""

import itertools
import warnings
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from vehpc import _collocation
from vehpc._basis import PolynomialBasis
from vehpc._distributions import Normal, Uniform
from vehpc._ensemble import solve_ensemble
from vehpc._misc import check_int
from vehpc._model import AbstractHostModel, substitute
from vehpc._polynomials import Legendre, Tabulated, stieltjes
from vehpc._problem import Problem
from vehpc._progress import progress_meter_of
from vehpc._statistics import safe_sqrt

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
      local coefficients in its own orthonormal basis, whose terms follow
      `basis`'s multi-indices.
    - `elements`: the `Element`s, in the order of `coefficients`.
    - `mean`, `var`, `std`: `(times, states)`, by eqs 18-20.
    - `nodes`: each element's local collocation nodes, `(n_elements, n, dim)`,
      in its local variables `z = (x - local_shift) / local_scale` of the
      standard variables `x`.
    - `local_a`, `local_b`: `(n_elements, dim, order + 2)`, the recurrences of
      each element's orthonormal family per dimension (`vehpc.Tabulated`).
    - `local_shift`, `local_scale`: `(n_elements, dim)`, the local variables.
    - `born`: `(n_elements,)`, the time at which each element was created (the
      first output time for the initial partition; the split time otherwise).
    - `n_elements`: `(times,)`, how many elements were active at each output time.
    - `split_times`: the output times at which some element was split (empty for
      a fixed partition).
    - `basis`: the multi-index structure (degrees of the terms); `names`,
      `distributions`, `ts`, `rule`.

    Before its split time an element's coefficients are its ancestor's expansion
    restricted to it (exact: a polynomial restricted to a sub-box is a polynomial
    of the same degree), so eqs 18-20 over the final elements give at every time
    the moments of the partition active then. Calling the result evaluates the
    surrogate at points of the unit cube `u`.
    """

    coefficients: Float[Array, "elements terms times states"]
    elements: tuple[Element, ...]
    basis: PolynomialBasis
    nodes: Float[Array, "elements nodes dim"]
    local_a: Float[Array, "elements dim m"]
    local_b: Float[Array, "elements dim m"]
    local_shift: Float[Array, "elements dim"]
    local_scale: Float[Array, "elements dim"]
    distributions: tuple
    ts: Float[Array, " times"]
    born: Float[ArrayLike, " elements"]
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
        spread = self.local_var + (self.coefficients[:, 0] - self.mean[None]) ** 2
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
        x = jnp.stack(
            [d.standard_icdf(u[..., i]) for i, d in enumerate(self.distributions)],
            axis=-1,
        )
        return _evaluate(self, low, high, u, x)


@eqx.filter_jit
def _evaluate(result: "MEgPCResult", low, high, u, x):
    # Compiled: evaluated eagerly, the basis's `lax.scan` recompiles on every call.
    lead = (slice(None),) + (None,) * (u.ndim - 1)
    lo, hi = low[lead], high[lead]
    upper = (u < hi) | ((hi == 1.0) & (u <= 1.0))
    inside = jnp.all((u >= lo) & upper, axis=-1)
    k = jnp.argmax(inside, axis=0)
    found = jnp.any(inside, axis=0)
    z = (x - result.local_shift[k]) / result.local_scale[k]
    order = result.basis.order

    def one(zj, kj):
        basis = _element_basis(result.local_a[kj], result.local_b[kj], order)
        return basis(zj)

    flat = jax.vmap(one)(z.reshape(-1, z.shape[-1]), k.reshape(-1))
    phi = flat.reshape(z.shape[:-1] + flat.shape[-1:])
    values = jnp.einsum("...j,...jts->...ts", phi, result.coefficients[k])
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
    # (elements, terms, nodes) x (elements, nodes, ...) -> (elements, terms, ...)
    return np.einsum("kjn,kn...->kj...", projection, ys)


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


# An element's conditional law of a non-uniform input is discretised by this many
# Gauss-Legendre points over its range, cut at this probability in each
# unbounded tail.
_DISCRETE = 96
_TAIL = 1e-14


class _Local(eqx.Module):
    """Each element's local variable, family and design, per dimension.

    The local variable `z` of dimension `i` in element `k` is
    `(x_i - shift[k, i]) / scale[k, i]`, with `x` the standard variable, and
    `Tabulated(a[k, i], b[k, i])` is orthonormal under the element's conditional
    law of `z`. `nodes` `(K, n, d)` are the local collocation nodes in `z`, and
    `projection` `(K, terms, n)` maps nodal values to local coefficients.
    """

    a: np.ndarray
    b: np.ndarray
    shift: np.ndarray
    scale: np.ndarray
    nodes: np.ndarray
    projection: np.ndarray

    def __getitem__(self, rows) -> "_Local":
        return jax.tree.map(lambda x: x[rows], self)

    def basis(self, k: int, order: int) -> PolynomialBasis:
        return _element_basis(self.a[k], self.b[k], order)

    def standard(self) -> np.ndarray:
        """The nodes as standard points, `(K * n, d)`."""
        x = self.shift[:, None] + self.scale[:, None] * self.nodes
        return x.reshape(-1, x.shape[-1])


def _element_basis(a, b, order: int) -> PolynomialBasis:
    return PolynomialBasis(
        tuple(Tabulated(a[i], b[i]) for i in range(a.shape[0])), order
    )


def _conditional_families(problem: Problem, order: int, low, high):
    """Recurrences `(a, b)` `(K, d, order + 2)` and the affine local variable
    (`shift`, `scale` `(K, d)`) of each element's conditional law per input."""
    n_el, dim = low.shape
    m = order + 2
    a = np.zeros((n_el, dim, m))
    b = np.zeros((n_el, dim, m))
    shift, scale = np.zeros((n_el, dim)), np.zeros((n_el, dim))
    legendre_a, legendre_b = (np.asarray(v) for v in Legendre().recurrence(m))
    gl_x, gl_w = np.polynomial.legendre.leggauss(_DISCRETE)
    for i, dist in enumerate(problem.distributions):
        if isinstance(dist, Uniform):
            # The conditional law of a uniform input is uniform: Legendre in the
            # affine variable of eq 16.
            lo, hi = 2.0 * low[:, i] - 1.0, 2.0 * high[:, i] - 1.0
            a[:, i], b[:, i] = legendre_a, legendre_b
            shift[:, i], scale[:, i] = (lo + hi) / 2, (hi - lo) / 2
            continue
        if not isinstance(dist, Normal) and any(
            isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(dist)
        ):
            raise TypeError(
                f"megpc builds each element's basis for {type(dist).__name__} "
                f"input {problem.names[i]!r} from its concrete shape parameters; "
                "they cannot be traced (differentiate with respect to other fields)"
            )
        # In float32 (x64 off) 1 - 1e-14 rounds to 1, whose quantile is inf.
        tail = max(_TAIL, float(np.finfo(jnp.result_type(float)).eps))
        u_lo = np.clip(low[:, i], tail, 1 - tail)
        u_hi = np.clip(high[:, i], tail, 1 - tail)
        x_lo = np.asarray(dist.standard_icdf(jnp.asarray(u_lo)))
        x_hi = np.asarray(dist.standard_icdf(jnp.asarray(u_hi)))
        x = (x_lo + x_hi)[:, None] / 2 + (x_hi - x_lo)[:, None] / 2 * gl_x
        w = gl_w * np.asarray(dist.standard_pdf(jnp.asarray(x)))
        w = w / w.sum(axis=1, keepdims=True)
        for k in range(n_el):
            ak, bk = stieltjes(x[k], w[k], m)
            centre, spread = ak[0], np.sqrt(bk[1])
            a[k, i] = (ak - centre) / spread
            b[k, i] = np.concatenate([[1.0], bk[1:] / spread**2])
            shift[k, i], scale[k, i] = centre, spread
    return a, b, shift, scale


def _local(problem: Problem, order: int, low, high, rule: str) -> _Local:
    # Host setup on concrete values, evaluated now even under an outer `jax.jit`.
    with jax.ensure_compile_time_eval():
        a, b, shift, scale = _conditional_families(problem, order, low, high)
        build = _collocation.ecm if rule == "ecm" else _collocation.gauss
        designs = [
            build(_element_basis(a[k], b[k], order)) for k in range(low.shape[0])
        ]
    return _Local(
        a=a,
        b=b,
        shift=shift,
        scale=scale,
        nodes=np.stack([np.asarray(d.nodes) for d in designs]),
        projection=np.stack([np.asarray(d.projection) for d in designs]),
    )


def _to_params(problem: Problem, local: _Local) -> tuple[Array, ...]:
    """The physical parameters of the elements' nodes, one column each."""
    return problem.from_standard_columns(jnp.asarray(local.standard()))


@eqx.filter_jit
def _initial_states(model, names, params):
    return jax.vmap(lambda p: substitute(model, names, p).initial_state())(params)


def _solve_elements(problem, local: _Local, y0, window, batch, span):
    """Nodal trajectories `(elements, nodes, len(window), states)` of the
    elements `local`, solved `batch` elements per call (the last call padded with
    repeats, so every call has the same shape), from `y0` `(elements, nodes,
    states)` or, if `None`, from each node's initial state."""
    n_el, n_nodes = local.nodes.shape[:2]
    out = []
    for start in range(0, n_el, batch):
        rows = np.minimum(np.arange(start, start + batch), n_el - 1)
        start_states = None if y0 is None else y0[rows].reshape(batch * n_nodes, -1)
        ys = solve_ensemble(
            problem,
            _to_params(problem, local[rows]),
            labels=[
                f"element {k} node {m} ({span})" for k in rows for m in range(n_nodes)
            ],
            y0=None if start_states is None else jnp.asarray(start_states),
            ts=jnp.asarray(window),
        )
        ys = np.asarray(ys).reshape((batch, n_nodes) + ys.shape[1:])
        out.append(ys[: min(batch, n_el - start)])
    return np.concatenate(out)


class _State(eqx.Module):
    """The adaptive loop's elements: boxes, birth times, local variables and
    designs, nodal states at the current time and coefficient histories."""

    low: np.ndarray
    high: np.ndarray
    born: np.ndarray
    local: _Local
    y: np.ndarray
    history: np.ndarray

    def __getitem__(self, rows) -> "_State":
        return jax.tree.map(lambda x: x[rows], self)


def _adaptive(problem, basis, rule, elements, split: _Splitting, progress: bool):
    """Integrate window by window, splitting elements between windows.

    Returns the final `_State` (with each element's coefficient history
    `(elements, terms, times, states)`), the active count per time, and the
    split times.
    """
    order = basis.order
    ts = np.asarray(problem.ts)
    n_times = ts.shape[0]
    width = split.check_every
    low = np.stack([e.low for e in elements])
    high = np.stack([e.high for e in elements])
    local = _local(problem, order, low, high, rule)
    params = _to_params(problem, local)
    y = np.asarray(_initial_states(problem.model, problem.names, params))
    y = y.reshape(low.shape[0], local.nodes.shape[1], -1)
    history = np.zeros((low.shape[0], basis.n_terms, n_times, y.shape[-1]))
    history[:, :, 0] = _local_coefficients(local.projection, y)
    state = _State(low, high, np.full(low.shape[0], ts[0]), local, y, history)
    n_active = np.zeros(n_times, dtype=int)
    splits, warned = [], set()
    meter = progress_meter_of(progress)
    bar = meter.start("megpc", ts[-1] - ts[0])
    i = 0
    while True:
        # Split the elements whose criterion (eq 22) holds at ts[i] (not at the
        # last time: nothing would be integrated on the children).
        fresh = np.zeros(state.low.shape[0], dtype=bool)
        if i < n_times - 1:
            state, fresh = _split(problem, basis, rule, split, i, state, warned)
        if fresh.any():
            splits.append(ts[i])
        if fresh.any() and split.restart == "resolve" and i > 0:
            # The children's nodes are parameter values like any other: solve
            # them from the start (over ts[:i + 1], padded to len(ts)).
            window = np.concatenate([ts[: i + 1], np.full(n_times - 1 - i, ts[i])])
            new = np.flatnonzero(fresh)
            ys = _solve_elements(
                problem,
                state.local[new],
                None,
                window,
                split.element_batch,
                f"re-solved from t = {ts[0]:.6g} to {ts[i]:.6g}",
            )
            state.history[new, :, : i + 1] = _local_coefficients(
                state.local.projection[new], ys[:, :, : i + 1]
            )
            state.y[new] = ys[:, :, i]
        n_active[i] = state.low.shape[0]
        if i == n_times - 1:
            break
        j = min(i + width, n_times - 1)
        # The last window is padded with its end time to the same length.
        window = np.concatenate([ts[i : j + 1], np.full(i + width - j, ts[j])])
        ys = _solve_elements(
            problem,
            state.local,
            state.y,
            window,
            split.element_batch,
            f"window t = {ts[i]:.6g} to {ts[j]:.6g}",
        )
        state.history[:, :, i + 1 : j + 1] = _local_coefficients(
            state.local.projection, ys[:, :, 1 : j - i + 1]
        )
        n_active[i + 1 : j] = state.low.shape[0]
        state = eqx.tree_at(lambda s: s.y, state, ys[:, :, j - i])
        i = j
        meter.update(
            bar, ts[i] - ts[0], f"t = {ts[i]:.4g}, {state.low.shape[0]} elements"
        )
    meter.close(bar)
    return state, n_active, np.asarray(splits)


def _split(problem, basis, rule, split, i, state: _State, warned):
    """Apply eqs 22-24 at `ts[i]`: the new state, and which elements are new."""
    unchanged = state, np.zeros(state.low.shape[0], dtype=bool)
    low, high = state.low, state.high
    c = _local_coefficients(state.local.projection, state.y)
    eta, sq = _eta(basis, c, split.noise)
    worst = np.argmax(eta, axis=1)
    eta = eta[np.arange(eta.shape[0]), worst]
    volume = np.prod(high - low, axis=1)
    score = eta**split.alpha * volume
    candidates = [int(k) for k in np.argsort(-score) if score[k] > split.theta1]
    if not candidates:
        return unchanged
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
        return unchanged
    parts, fresh = [], []
    for k in range(low.shape[0]):
        if k not in plan:
            parts.append(state[np.array([k])])
            fresh.append(False)
            continue
        boxes = _children(low[k], high[k], plan[k])
        clo = np.stack([lo for lo, _ in boxes])
        chi = np.stack([hi for _, hi in boxes])
        local = _local(problem, basis.order, clo, chi, rule)
        parent = state.local.basis(k, basis.order)
        z = (local.standard() - state.local.shift[k]) / state.local.scale[k]
        # The parent's basis at the children's nodes, `(children, nodes, terms)`:
        # times the parent's coefficients it gives the children's nodal states
        # (eqs 25-27); the children's projections of it restrict the parent's
        # past to them, exactly (a polynomial restricted to a sub-box is a
        # polynomial of the same degree).
        values = np.asarray(_basis_values(parent, jnp.asarray(z)))
        values = values.reshape(len(boxes), -1, basis.n_terms)
        restrict = np.einsum("cjn,cnl->cjl", local.projection, values)
        history = np.zeros((len(boxes),) + state.history.shape[1:])
        history[:, :, : i + 1] = np.einsum(
            "cjl,l...->cj...", restrict, state.history[k, :, : i + 1]
        )
        parts.append(
            _State(
                clo,
                chi,
                np.full(len(boxes), float(problem.ts[i])),
                local,
                np.einsum("cnl,ls->cns", values, c[k]),
                history,
            )
        )
        fresh += [True] * len(boxes)
    return jax.tree.map(lambda *x: np.concatenate(x), *parts), np.asarray(fresh)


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
      stays in the children's trajectories (for dy/dt = -k y, k ~ U(-1, 1),
      P = 2, the variance at t = 5 is 1e-2 off, against 5e-10 re-solved).
    - `progress`: adaptive only: show a progress bar of the time reached (and the
      element count) on stderr.

    **Returns:** a `MEgPCResult`.

    Elements are boxes in the unit cube of probabilities `u = CDF(X)`. Each
    element's local basis is orthonormal under the inputs' conditional laws on it:
    Legendre in the local variable of eq 16 for uniform inputs, and polynomials
    built numerically (Stieltjes) for any other law, so normal inputs converge
    spectrally too (see the module's documentation).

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
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(problem)):
            raise TypeError(
                "adaptive megpc chooses its elements on the host from concrete "
                "values, so it cannot run under jax.grad, jax.jit or jax.vmap; run "
                "it once, then differentiate megpc(problem, order, "
                "elements=result.elements) on that fixed partition"
            )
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
            check_every=check_int("check_every", check_every, 1),
            max_elements=check_int("max_elements", max_elements, len(elements)),
            min_width=_check_fraction(
                "min_width", min_width, 0.0, 0.5, open_high=False
            ),
            element_batch=check_int("element_batch", element_batch, 1),
            restart=_check_choice("restart", restart, _RESTARTS),
            noise=10.0 * problem.integrator.atol,
        )
    if split is not None:
        state, n_active, split_times = _adaptive(
            problem, basis, nodes, elements, split, progress
        )
        local, low, high, born = state.local, state.low, state.high, state.born
        elements = tuple(Element(lo, hi) for lo, hi in zip(low, high, strict=True))
        coefficients = jnp.asarray(state.history)
    else:
        low = np.stack([e.low for e in elements])
        high = np.stack([e.high for e in elements])
        local = _local(problem, order, low, high, nodes)
        n_elements, n_nodes = local.nodes.shape[:2]
        labels = [
            f"element {k} node {j}" for k in range(n_elements) for j in range(n_nodes)
        ]
        ys = solve_ensemble(problem, _to_params(problem, local), labels=labels)
        ys = ys.reshape((n_elements, n_nodes) + ys.shape[1:])
        coefficients = jnp.einsum("kjn,knts->kjts", jnp.asarray(local.projection), ys)
        born = jnp.full(n_elements, problem.ts[0])
        n_active = np.full(n_times, n_elements)
        split_times = np.zeros(0)
    return MEgPCResult(
        coefficients=coefficients,
        elements=elements,
        basis=basis,
        nodes=jnp.asarray(local.nodes),
        local_a=jnp.asarray(local.a),
        local_b=jnp.asarray(local.b),
        local_shift=jnp.asarray(local.shift),
        local_scale=jnp.asarray(local.scale),
        distributions=problem.distributions,
        ts=problem.ts,
        born=born,
        n_elements=n_active,
        split_times=split_times,
        names=problem.names,
        rule=nodes,
    )
