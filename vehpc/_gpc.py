"""Generalised polynomial chaos by collocation (paper section 3.1)."""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ._basis import PolynomialBasis
from ._collocation import (
    AbstractCollocation,
    Design,
    Regression,
    collocation_of,
    rule_of,
)
from ._ensemble import padded_size, solve_ensemble
from ._io import AbstractResult
from ._misc import check_index, check_int, is_traced, leading, on_device
from ._model import AbstractHostModel
from ._multiindex import AbstractTruncation, AdaptiveDegree
from ._problem import Problem, standard_points
from ._qoi import AbstractQoI, checked_qoi, member_values
from ._sampling import AbstractSampler, sample_unit
from ._sparse import SparseRegression, sparse_fit
from ._statistics import (
    DETERMINISTIC,
    SobolIndices,
    check_levels,
    quantiles_by_time,
    safe_sqrt,
    standardised_moment,
    state_positions,
    surrogate_density,
    take_states,
    window_weights,
)


class GPCResult(AbstractResult):
    """A gPC expansion of the trajectories: `y(t, xi) = sum_j c_j(t) Phi_j(xi)`.

    - `coefficients`: `(n_terms, times, states)`, in the basis's graded order.
    - `mean`, `var`, `std`: `(times, states)`, by eqs 14-15.
    - `nodes`: the standard collocation nodes that were solved, `(n_nodes, dim)`.
    - `evaluations`: the solutions at the nodes, `(n_nodes, times, states)`.
    - `rule`: the `AbstractCollocation` that chose the nodes (an object also
      when `nodes` was a string, e.g. `ECM()` for `"ecm"`).
    - `distributions`: the laws of the standard variables (the germs:
      `Problem.germs`, the inputs' own laws when they are independent).
    - `basis`, `names`, `ts`.

    Calling the result evaluates the surrogate at standard points.

    The expansion of a scalar QoI (`gpc(..., qoi=...)`, kept in `qoi`) has one
    time, the run's last, and one state: its statistics are `(1, 1)` arrays.
    With `order=vehpc.AdaptiveDegree(...)`, `loo_by_order` holds each
    candidate order's leave-one-out error, `((order, error), ...)`, and
    `basis.order` the one chosen; with `nodes=vehpc.SparseRegression(...)`,
    `cv_by_terms` the cross-validation error along the selection path,
    `((terms, error), ...)`, and `basis` the support kept; `None` otherwise.
    `weights`: the rows' weights of a weighted least-squares fit
    (`weighting="christoffel"`: those of the basis the points were drawn for),
    `(n_nodes,)`; `None` for an unweighted one and the other rules.
    """

    coefficients: Float[Array, "terms times states"]
    basis: PolynomialBasis
    nodes: Float[Array, "nodes dim"]
    evaluations: Float[Array, "nodes times states"]
    distributions: tuple
    ts: Float[Array, " times"]
    names: tuple[str, ...] = eqx.field(static=True)
    rule: AbstractCollocation = eqx.field(static=True)
    qoi: AbstractQoI | None = None
    loo_by_order: tuple[tuple[int, float], ...] | None = eqx.field(
        default=None, static=True
    )
    cv_by_terms: tuple[tuple[int, float], ...] | None = eqx.field(
        default=None, static=True
    )
    state_names: tuple[str, ...] | None = eqx.field(default=None, static=True)
    weights: Float[Array, " nodes"] | None = None

    @property
    def mean(self) -> Float[Array, "times states"]:
        return _moments(self.coefficients)[0]

    @property
    def var(self) -> Float[Array, "times states"]:
        return _moments(self.coefficients)[1]

    @property
    def std(self) -> Float[Array, "times states"]:
        return _moments(self.coefficients)[2]

    def sel(self, state) -> "GPCResult":
        """The expansion of `state` alone: a name of `state_names` (the model's,
        e.g. `"x1"`), an integer index, or a sequence of them; the states axis
        is kept (`sel("x1").std` is `(times, 1)`)."""
        i, names = state_positions(self.state_names, state, self.coefficients.shape[-1])
        fields = (self.coefficients, self.evaluations)
        coefficients, evaluations = take_states(fields, i)
        return dataclasses.replace(
            self, coefficients=coefficients, evaluations=evaluations, state_names=names
        )

    def sobol(self, window: tuple[float, float] | None = None) -> SobolIndices:
        """First-order, second-order and total Sobol indices at every time and
        state; with `window = (start, stop)`, the indices of the output over
        that time window instead (Gamboa et al. 2014's aggregation: each
        share's variance integrated over the window by the trapezoidal rule on
        the output times, over the integrated variance), shaped `(1,
        states)`."""
        weights = None
        if window is not None:
            weights = window_weights(np.asarray(self.ts), window)
        active = self.basis.multiindex > 0
        count = active.sum(axis=1)
        names, d = self.names, len(self.names)
        pairs = [(i, j) for i in range(d) for j in range(i + 1, d)]
        # Each index is the share of the variance of a set of terms: those of
        # one input alone, those of an input at all, those of exactly a pair.
        alone = active.T & (count == 1)
        pair = [active[:, i] & active[:, j] & (count == 2) for i, j in pairs]
        terms = np.stack([*alone, *active.T, *pair])
        shares = iter(_shares(self.coefficients, terms, weights))
        first = {name: next(shares) for name in names}
        total = {name: next(shares) for name in names}
        second = {(names[i], names[j]): next(shares) for i, j in pairs}
        return SobolIndices(first, total, second)

    def dgsm(self) -> dict[str, Float[Array, "times states"]]:
        """Derivative-based global sensitivity measures of the surrogate,
        `nu_i = E[(dy / dx_i)^2]` per input, time and state (Sobol &
        Kucherenko 2009), with `x_i = loc_i + scale_i xi_i` each germ's eq 9
        map (the inputs themselves when independent, the copula's normal germs
        otherwise): exact, by tensor Gauss quadrature with `p` points a
        dimension (the squared derivative has degree `2p - 2`) and `jax.jacfwd`
        of the basis. They bound the total indices: `S_Ti <= C_i nu_i / Var`,
        with `C_i` the law's Poincare constant (`(b - a)^2 / pi^2` for a
        uniform on `[a, b]`, `sigma^2` for a normal).

        **Raises:** `ValueError` beyond 2^20 quadrature points."""
        points, weights = _tensor_gauss(self, max(self.basis.order, 1))
        scale = jnp.stack([jnp.asarray(d.scale, float) for d in self.distributions])
        nu = _dgsm(self, points, weights, scale)
        return {name: nu[i] for i, name in enumerate(self.names)}

    def quantile(
        self,
        q: float | Float[ArrayLike, " levels"],
        *,
        key: PRNGKeyArray,
        n: int = 2**14,
        sampler: AbstractSampler | str = "sobol",
    ) -> Float[Array, "levels times states"]:
        """Quantiles of the surrogate at levels `q` per time and state, from
        its values at `n` points of the inputs' law (2^14 scrambled Sobol
        points by default: an empirical quantile within about `1 / n` in
        probability), evaluated 32 output times at a time: a 5-95% band is
        `pc.quantile([0.05, 0.95], key=...)`. The surrogate's own error adds to
        the sampling error of the empirical quantile. The values are ranked on
        the host: a second a million values per time, so 501 times of 2 states
        at 10^5 points take several seconds."""
        levels = check_levels(q)
        u = sample_unit(key, check_int("n", n, 2), self.basis.dim, sampler)
        return on_device(quantiles_by_time(self, self._standard(u), levels, 32))

    def density(
        self,
        x: Float[ArrayLike, " points"],
        *,
        time_index: int,
        state: int = 0,
        key: PRNGKeyArray,
        n: int = 2**14,
        sampler: AbstractSampler | str = "sobol",
    ) -> Float[Array, " points"]:
        """The density of `state` at output time `ts[time_index]` at the values
        `x`: a Gaussian kernel density estimate (Scott's bandwidth) of the
        surrogate at `n` points of the inputs' law. Its bias is of the order of
        the bandwidth squared times the density's curvature: smooth densities
        come out within a few percent, a peak or an edge is smeared."""
        u = sample_unit(key, check_int("n", n, 2), self.basis.dim, sampler)
        points = self._standard(u)
        return on_device(surrogate_density(self, points, time_index, state, x))

    def _standard(self, u: Float[Array, "n dim"]) -> Float[Array, "n dim"]:
        return standard_points(self.distributions, u)

    def skewness(self) -> Float[Array, "times states"]:
        """The surrogate's skewness `E[(y - mean)^3] / std^3`, exact: by tensor
        Gauss quadrature of the germs' measure with `2p + 1` points a dimension
        (exact for the degree-`3p` integrand). 0 where the output is
        deterministic.

        **Raises:** `ValueError` when that grid, `(2p + 1)^dim` points, exceeds
        2^20 (use `sample`)."""
        return _standardised(self, 3)

    def kurtosis(self) -> Float[Array, "times states"]:
        """The surrogate's kurtosis `E[(y - mean)^4] / std^4` (3 for a normal
        output, not the excess), exact as `skewness` is; 0 where the output is
        deterministic."""
        return _standardised(self, 4)

    def loo(self, corrected: bool = False) -> Float[Array, "times states"]:
        """The leave-one-out error of a least-squares fit (`Regression`), per
        time and state: the mean squared leave-one-out residual over the
        evaluations' variance (both means over the `n` points), an estimate
        of the surrogate's relative mean-square error.

        Each point's residual had it been left out is `r_i / (1 - h_ii)`, with
        `h` the fit's hat matrix (Allen 1971), so no refit is needed. With
        `corrected=True` the error is multiplied by the small-sample factor
        `n / (n - P) (1 + tr(C^-1) / n)`, `C = Psi^T Psi / n` (Chapelle et al.
        2002, as in Blatman & Sudret 2011), which penalises `P` terms close to
        `n` (`AdaptiveDegree` chooses the order with it); as an estimate it
        overstates the error (`benchmarks/README.md`, `bench_sparse.py`). A
        state whose evaluations are deterministic (std below 1e-10 of their
        RMS) gets 0.

        **Raises:** `ValueError` for other rules (ECM interpolates its nodes and
        tensor Gauss projects by quadrature, so neither leaves a residual), and
        for a fit with no more points than terms, which interpolates them.
        """
        if not isinstance(self.rule, (Regression, SparseRegression)):
            raise ValueError(
                "the leave-one-out error needs a least-squares fit (nodes="
                "vehpc.Regression() or vehpc.SparseRegression(n)); this expansion "
                f"used {self.rule!r}"
            )
        _check_loo_size(self.nodes.shape[0], self.basis.n_terms)
        return _loo_at(
            self.basis,
            self.nodes,
            self.evaluations,
            self.coefficients,
            corrected,
            self.weights,
        )

    def validation_error(
        self,
        xi: Float[ArrayLike, "n dim"],
        solutions: Float[ArrayLike, "n times states"],
    ) -> Float[Array, "times states"]:
        """The surrogate's relative mean-square error on a held-out sample: the
        mean over the `n` standard points `xi` of `(surrogate - solution)^2`,
        over the solutions' variance, per time and state (0 where the
        solutions are deterministic), the quantity `loo()` estimates. E.g.
        `xi = problem.standard_icdf(vehpc.sample_unit(key, n, dim))` and
        `solutions = vehpc.solve_ensemble(problem, problem.from_standard(xi))`.

        **Raises:** `ValueError` when the shapes do not match the expansion."""
        xi, ys = jnp.asarray(xi), jnp.asarray(solutions)
        want = (xi.shape[0],) + self.coefficients.shape[1:]
        if xi.ndim != 2 or ys.shape != want:
            raise ValueError(
                f"`xi` must be (n, {self.basis.dim}) and `solutions` (n, times, "
                f"states) = {want}; got {xi.shape} and {ys.shape}"
            )
        return _validation_error(self(xi), ys)

    def __call__(
        self, xi: Float[ArrayLike, "*batch dim"]
    ) -> Float[Array, "*batch times states"]:
        """The surrogate at standard points `xi` (last axis: the dimensions)."""
        xi = jnp.asarray(xi)
        if xi.shape[-1:] != (self.basis.dim,):
            raise ValueError(
                f"`xi` must have last axis of size {self.basis.dim} (the random "
                f"dimensions {self.names}), got shape {xi.shape}"
            )
        return _surrogate(self, xi, standard=True)

    def exceedance(
        self,
        limit: float,
        *,
        key: PRNGKeyArray,
        state: int = 0,
        n: int = 1_000_000,
        sampler: AbstractSampler | str = "random",
    ) -> "Exceedance":
        """`P(y_state(t) > limit)` at every output time, by sampling the
        surrogate at `n` points of the inputs' law (10^6 by default, evaluated
        in chunks: no `n x times` array is held). The estimate is the
        surrogate's: its own error (e.g. `loo()`) adds to the sampling error
        `cov` reports; for events rarer than about `10 / n`, `cov` is large.
        """
        n = check_int("n", n, 1)
        state = check_index("state", state, self.coefficients.shape[2])
        u = sample_unit(key, n, self.basis.dim, sampler)
        chunk = min(n, _CHUNK)
        p, cov = _exceeding(self, u, np.asarray(limit, float), state, chunk)
        return Exceedance(p, cov, n)

    def sample(
        self, key: PRNGKeyArray, n: int, sampler: AbstractSampler | str = "random"
    ) -> Float[Array, "n times states"]:
        """Surrogate values at `n` standard points drawn from the input laws.

        **Arguments:**

        - `key`: a `jax.random` key.
        - `n`: the number of points.
        - `sampler`: an `AbstractSampler`, or its shorthand (`"random"`,
          default, `"lhs"`, `"stratified"` or `"sobol"`).
        """
        u = sample_unit(key, check_int("n", n, 1), self.basis.dim, sampler)
        return _surrogate(self, u, standard=False)


# The largest tensor grid `skewness` and `kurtosis` integrate on.
_MAX_MOMENT_POINTS = 2**20


def _tensor_gauss(result: "GPCResult", per_axis: int):
    """The tensor Gauss rule of the germs' measure with `per_axis` points a
    dimension: points `(per_axis^dim, dim)` and weights, on the device."""
    p, dim = result.basis.order, result.basis.dim
    if per_axis**dim > _MAX_MOMENT_POINTS:
        raise ValueError(
            f"the exact moments of an order-{p} expansion in {dim} dimensions need "
            f"{per_axis}^{dim} quadrature points (more than {_MAX_MOMENT_POINTS}); "
            "estimate them from `sample` instead"
        )
    rules = [rule_of(f, per_axis - 1) for f in result.basis.families]
    grids = np.meshgrid(*[r.roots for r in rules], indexing="ij")
    points = np.stack([g.ravel() for g in grids], axis=-1)
    weights = np.prod(
        np.meshgrid(*[r.weights for r in rules], indexing="ij"), axis=0
    ).ravel()
    return on_device(points), on_device(weights)


def _standardised(result: "GPCResult", power: int) -> Float[Array, "times states"]:
    # 2p + 1 points a dimension: exact for degree 4p >= power * p.
    points, weights = _tensor_gauss(result, 2 * result.basis.order + 1)
    return _central(result, points, weights, power)


@eqx.filter_jit
def _dgsm(result: "GPCResult", points, weights, scale):
    """`E[(dy / dxi_i)^2] / scale_i^2` by the weighted sum over `points`, in
    chunks of 4096 points: `(dim, times, states)`."""
    chunk = min(points.shape[0], 4096)
    pad = -points.shape[0] % chunk
    points = jnp.concatenate([points, jnp.zeros((pad, points.shape[1]), points.dtype)])
    weights = jnp.concatenate([weights, jnp.zeros(pad, weights.dtype)])
    slopes = jax.vmap(jax.jacfwd(result.basis))  # (chunk, terms, dim)

    def add(total, block):
        xi, w = block
        dy = jnp.einsum("ptd,tks->pdks", slopes(xi), result.coefficients)
        return total + jnp.tensordot(w, dy**2, axes=1), None

    shape = (points.shape[1],) + result.coefficients.shape[1:]
    blocks = (points.reshape(-1, chunk, points.shape[1]), weights.reshape(-1, chunk))
    total, _ = jax.lax.scan(add, jnp.zeros(shape, weights.dtype), blocks)
    return total / (scale**2)[:, None, None]


@eqx.filter_jit
def _central(result: "GPCResult", points, weights, power: int):
    """`E[(y - mean)^power] / std^power` by the weighted sum over `points`, in
    chunks of 4096 points (each chunk holds `4096 x times x states`)."""
    mean, var, _ = _moments(result.coefficients)
    chunk = min(points.shape[0], 4096)
    pad = -points.shape[0] % chunk
    points = jnp.concatenate([points, jnp.zeros((pad, points.shape[1]), points.dtype)])
    weights = jnp.concatenate([weights, jnp.zeros(pad, weights.dtype)])

    def add(total, block):
        xi, w = block
        y = jnp.tensordot(result.basis(xi), result.coefficients, axes=1) - mean[None]
        return total + jnp.tensordot(w, y**power, axes=1), None

    blocks = (points.reshape(-1, chunk, points.shape[1]), weights.reshape(-1, chunk))
    moment, _ = jax.lax.scan(add, jnp.zeros_like(mean), blocks)
    square = jnp.sum(result.coefficients**2, axis=0)
    return standardised_moment(moment, var, square, power)


class Exceedance(eqx.Module):
    """`P(y > limit)` at every output time, estimated from surrogate samples:
    `probability` `(times,)`, its Monte Carlo coefficient of variation `cov`
    (`sqrt((1 - p) / (n p))`, infinite where no sample exceeded) and the
    number of samples `n`."""

    probability: Float[Array, " times"]
    cov: Float[Array, " times"]
    n: int = eqx.field(static=True)


@eqx.filter_jit
def _shares(coefficients, terms, weights):
    """The share of the variance of each set of terms (the rows of `terms`,
    `(sets, terms)`), one array per set: per time and state, or `(1, states)`
    over the output times with the trapezoidal `weights`; 0 where the output
    is deterministic."""
    sq = coefficients**2
    if weights is not None:
        sq = jnp.tensordot(sq, weights, axes=((1,), (0,)))[:, None]
    var = jnp.sum(sq[1:], axis=0)
    # Below this the output is deterministic up to rounding in the projection.
    positive = var > DETERMINISTIC**2 * jnp.sum(sq, axis=0)
    part = jnp.einsum("gp,pts->gts", terms.astype(sq.dtype), sq)
    shares = jnp.where(positive[None], part / jnp.where(positive, var, 1.0)[None], 0.0)
    return tuple(shares)  # one array per set, not indexed eagerly after


# Points a compiled evaluation of a surrogate takes at once: a chunk's basis
# values, `(chunk, terms)`, stay small however many points there are.
_CHUNK = 8192


@eqx.filter_jit
def _surrogate(result: "GPCResult", points, *, standard: bool):
    """The surrogate at `points` (last axis: the dimensions), standard points
    or (`standard=False`) points of the unit cube, in one compiled call. The
    basis is evaluated `_CHUNK` points at a time; so is the product with the
    coefficients when each point has fewer outputs than terms (else the values
    outweigh the basis, and one product makes them)."""
    batch = points.shape[:-1]
    flat = points.reshape(-1, points.shape[-1])
    xi = flat if standard else result._standard(flat)
    coefficients = result.coefficients
    if math.prod(coefficients.shape[1:]) >= coefficients.shape[0]:
        values = jnp.tensordot(_chunked(result.basis, xi), coefficients, axes=1)
    else:
        values = _chunked(
            lambda x: jnp.tensordot(result.basis(x), coefficients, axes=1), xi
        )
    return values.reshape(batch + values.shape[1:])


def _chunked(f, xi):
    """`f(xi)` for points `xi` `(n, dim)`, `_CHUNK` points at a time (the last
    chunk padded with zeros, where every polynomial is finite)."""
    n, chunk = xi.shape[0], min(_CHUNK, max(xi.shape[0], 1))
    xi = jnp.concatenate([xi, jnp.zeros((-n % chunk, xi.shape[1]), xi.dtype)])
    values = jax.lax.map(f, xi.reshape(-1, chunk, xi.shape[1]))
    return values.reshape((-1,) + values.shape[2:])[:n]


@eqx.filter_jit
def _exceeding(result: "GPCResult", u, limit, state: int, chunk: int):
    """The fraction of the surrogate's values at the points `u` that exceed
    `limit`, per time, and its coefficient of variation (inf where none does),
    in chunks of `chunk` points (each chunk holds `chunk x times`)."""
    coefficients = result.coefficients[:, :, state]
    n, dim = u.shape
    pad = -n % chunk
    u = jnp.concatenate([u, jnp.full((pad, dim), 0.5, u.dtype)])
    valid = (jnp.arange(n + pad) < n).reshape(-1, chunk)

    def count(total, block):
        u_block, ok = block
        y = result.basis(result._standard(u_block)) @ coefficients
        hits = jnp.sum((y > limit) & ok[:, None], axis=0, dtype=total.dtype)
        return total + hits, None

    zero = jnp.zeros(coefficients.shape[1], jnp.int32)
    total, _ = jax.lax.scan(count, zero, (u.reshape(-1, chunk, dim), valid))
    p = total / n
    safe = jnp.where(total > 0, p, 1.0)
    return p, jnp.where(total > 0, jnp.sqrt((1 - p) / (n * safe)), jnp.inf)


def gpc_design(
    problem: Problem,
    order: int | AbstractTruncation,
    nodes: AbstractCollocation | str = "ecm",
    *,
    key: PRNGKeyArray | None = None,
) -> tuple[PolynomialBasis, Design]:
    """The basis and collocation design of `gpc` (no model solves); the
    arguments are `gpc`'s."""
    if not isinstance(problem, Problem):
        raise TypeError(f"`problem` must be a vehpc.Problem, got {type(problem)}")
    rule = collocation_of(nodes)
    # Setup arithmetic on the families' concrete parameters: evaluated now even
    # under an outer `jax.jit`, where JAX operations would otherwise be staged.
    with jax.ensure_compile_time_eval():
        basis = PolynomialBasis(problem.polynomials(), order)
        return basis, rule.design(basis, problem.standard_icdf, key)


def _check_loo_size(n: int, terms: int) -> None:
    if n <= terms:
        raise ValueError(
            f"the leave-one-out error needs more points than terms: this fit has "
            f"{n} points for {terms} terms, so it interpolates them (every "
            "leverage is 1); draw more, e.g. vehpc.Regression(oversampling=2.0)"
        )


@eqx.filter_jit
def _loo(psi, ys, coefficients, corrected: bool, weights=None):
    """`GPCResult.loo` from the design matrix `psi` `(n, P)` at the nodes, of
    the fit weighted by `weights` `(n,)` if given: the leave-one-out residuals
    come from the weighted hat matrix, and the means over the points are
    weighted as well (the points of a weighted fit follow the induced measure,
    which the weights take back to the laws')."""
    n, p = psi.shape
    w = jnp.ones(n, psi.dtype) if weights is None else weights
    q, r = jnp.linalg.qr(psi * jnp.sqrt(w)[:, None])
    leverage = jnp.sum(q**2, axis=1)
    fitted = jnp.tensordot(psi, coefficients, axes=1)
    loo = (ys - fitted) / (1 - leverage)[:, None, None]
    error = _relative_mean_square(loo, ys, w / jnp.sum(w))
    if corrected:
        # tr(C^-1) / n with C = psi^T psi / n = R^T R / n: |R^-1|_F^2.
        r_inv = jax.scipy.linalg.solve_triangular(r, jnp.eye(p), lower=False)
        error = error * n / (n - p) * (1 + jnp.sum(r_inv**2))
    return error


@eqx.filter_jit
def _loo_at(basis: PolynomialBasis, nodes, ys, coefficients, corrected: bool, weights):
    """`_loo` of the design matrix of `basis` at `nodes`, in the same program."""
    return _loo(basis(nodes), ys, coefficients, corrected, weights)


@eqx.filter_jit
def _validation_error(fitted, ys):
    """`GPCResult.validation_error` from the surrogate's values and the
    solutions, `(n, times, states)` each."""
    n = ys.shape[0]
    return _relative_mean_square(fitted - ys, ys, jnp.full(n, 1.0 / n, ys.dtype))


def _relative_mean_square(residuals, ys, share):
    """The mean of `residuals**2` over the points, `share` `(n,)` of the mean
    each, over the solutions' variance with the same shares, per time and
    state: `(times, states)`; 0 where the solutions are deterministic (their
    std below `DETERMINISTIC` of their RMS)."""
    share = share[:, None, None]
    mean = jnp.sum(share * ys, axis=0, keepdims=True)
    var = jnp.sum(share * (ys - mean) ** 2, axis=0)
    positive = var > DETERMINISTIC**2 * jnp.sum(share * ys**2, axis=0)
    error = jnp.sum(share * residuals**2, axis=0) / jnp.where(positive, var, 1.0)
    return jnp.where(positive, error, 0.0)


@eqx.filter_jit
def _moments(coefficients: Float[Array, "terms times states"]):
    """The mean, variance and standard deviation of an orthonormal expansion, in
    one compiled call (eagerly, each of their operations is a compilation per
    shape)."""
    var = jnp.sum(coefficients[1:] ** 2, axis=0)
    return coefficients[0], var, safe_sqrt(var)


def _qoi_values(ys: Float[Array, "nodes times states"], qoi_args):
    """Each node's QoI as a `(nodes, 1, 1)` evaluation, in the compiled solve."""
    return member_values(ys, qoi_args)[:, None, None]


def _solve_design(problem: Problem, nodes, projection, qoi):
    """The solutions at the standard `nodes` `(n, dim)` (with `qoi`, its values
    `(n, 1, 1)`) and their coefficients by `projection` `(terms, n)`.

    The nodes are solved in a batch padded with copies of the last one to
    `padded_size`, so that designs of nearby sizes share one compiled program,
    and the projection is applied outside it (on the host for concrete
    solutions: a product of a few numbers, no program of its own)."""
    n = nodes.shape[0]
    size = n if isinstance(problem.model, AbstractHostModel) else padded_size(n)
    # (A host simulation of a copy is not free.)
    xi = on_device(np.concatenate([nodes, np.repeat(nodes[-1:], size - n, axis=0)]))
    labels = [f"collocation node {min(k, n - 1)}" for k in range(size)]
    columns = problem.from_standard_columns(xi)
    if qoi is None:
        ys = solve_ensemble(problem, columns, labels=labels)
    else:
        qoi_args = (qoi, problem.ts, problem.model, problem.names, columns)
        ys = solve_ensemble(
            problem,
            columns,
            labels=labels,
            reduce=_qoi_values,
            reduce_args=qoi_args,
            reduce_at_times=False,
        )
    ys = leading(ys, n)
    if is_traced(ys):
        return ys, jnp.tensordot(on_device(projection), ys, axes=1)
    coefficients = np.tensordot(projection, np.asarray(ys), axes=1)
    return ys, on_device(coefficients, private=True)


def gpc(
    problem: Problem,
    order: int | AbstractTruncation | AdaptiveDegree,
    nodes: AbstractCollocation | str = "ecm",
    *,
    key: PRNGKeyArray | None = None,
    qoi: AbstractQoI | None = None,
) -> GPCResult:
    """Generalised polynomial chaos of `problem`'s trajectories by collocation.

    **Arguments:**

    - `problem`: the `Problem`.
    - `order`: total polynomial degree `p` (paper's P), `(q+p)!/(q!p!)` terms;
      or a truncation keeping fewer: `vehpc.Hyperbolic(p, q, max_interaction)`
      (`vehpc.TotalDegree(p)` is the integer's); or `vehpc.AdaptiveDegree(
      max_order, ...)` to choose it by the leave-one-out error (with
      `Regression` nodes).
    - `nodes`: the collocation rule, a `vehpc.AbstractCollocation`: `ECM()`
      (one node per term, paper eq 11), `TensorGauss()` (tensor Gauss
      projection, `(p+1)^q` nodes) or `Regression(oversampling, sampler)`
      (least squares on `ceil(oversampling * n_terms)` sampled points) or
      `SparseRegression(n)` (a support chosen by orthogonal matching pursuit
      on `n` points, fewer than the terms if need be); or the shorthand
      `"ecm"` (default), `"gauss"` or `"regression"` of the default-configured
      rule.
    - `key`: a `jax.random` key, for `Regression` only (its points).
    - `qoi`: optional `vehpc.qoi` quantity: expand this scalar of each
      trajectory instead (computed in the solve, no trajectories kept); the
      result then has one time (the last) and one state.

    **Returns:** a `GPCResult`.

    The basis per dimension is the Askey family of its distribution (Table 1).
    All nodes go through one `solve_ensemble` call.
    """
    if qoi is not None:
        qoi = checked_qoi(qoi, problem)
    adaptive = order if isinstance(order, AdaptiveDegree) else None
    if adaptive is not None:
        if not isinstance(collocation_of(nodes), Regression):
            raise ValueError(
                "vehpc.AdaptiveDegree chooses the order by the leave-one-out "
                "error of a least-squares fit: it needs nodes=vehpc.Regression()"
            )
        order = adaptive.truncation(adaptive.max_order)
    basis, des = gpc_design(problem, order, nodes, key=key)
    if adaptive is not None:
        # The largest order's LOO error decides too: it must be defined.
        _check_loo_size(des.nodes.shape[0], basis.n_terms)
    rule = collocation_of(nodes)
    xi = on_device(des.nodes)
    ys, coefficients = _solve_design(problem, des.nodes, des.projection, qoi)
    ts = problem.ts if qoi is None else problem.ts[-1:]
    loo_by_order = cv_by_terms = None
    # A weighted fit's rows keep the weights of the basis its points were drawn
    # for (the largest or the whole one), whatever terms it keeps.
    weights = des.weights
    if adaptive is not None:
        basis, coefficients, loo_by_order = _select_order(
            adaptive, rule, problem, basis, xi, ys, weights
        )
    if isinstance(rule, SparseRegression):
        basis, coefficients, cv_by_terms = sparse_fit(rule, basis, xi, ys, weights)
    return GPCResult(
        coefficients=coefficients,
        basis=basis,
        nodes=xi,
        evaluations=ys,
        distributions=problem.germs,
        ts=ts,
        names=problem.names,
        rule=rule,
        qoi=qoi,
        loo_by_order=loo_by_order,
        cv_by_terms=cv_by_terms,
        state_names=problem.state_names if qoi is None else None,
        weights=None if weights is None else on_device(weights),
    )


def _select_order(
    adaptive, rule, problem: Problem, largest: PolynomialBasis, xi, ys, weights
):
    """The basis and coefficients of `adaptive`'s chosen order, and every
    candidate's variance-weighted LOO error, fitted on the solutions `ys` at
    the points `xi` of the largest basis (rows weighted by `weights`, those of
    the largest basis' induced measure, if not `None`)."""
    if is_traced(ys):
        raise TypeError(
            "vehpc.AdaptiveDegree chooses the order on the host from concrete "
            "solutions, so it cannot run under jax.grad or jax.jit; choose once, "
            "then differentiate gpc(problem, vehpc.Hyperbolic(result.basis.order, "
            "q, max_interaction), ...)"
        )
    rows = [tuple(r) for r in largest.multiindex.tolist()]
    psi = np.asarray(largest(xi), np.float64)
    root = np.ones((len(psi), 1)) if weights is None else np.sqrt(weights)[:, None]
    on_weights = None if weights is None else on_device(weights)
    errors, fits = {}, {}
    for p in range(adaptive.min_order, adaptive.max_order + 1):
        basis = PolynomialBasis(problem.polynomials(), adaptive.truncation(p))
        columns = [rows.index(tuple(r)) for r in basis.multiindex.tolist()]
        sub = psi[:, columns]
        projection = np.linalg.pinv(sub * root) * root.T
        coefficients = jnp.tensordot(on_device(projection), ys, axes=1)
        loo = _loo(on_device(sub), ys, coefficients, True, on_weights)
        var = jnp.var(ys, axis=0)
        weight = float(jnp.sum(var))
        errors[p] = float(jnp.sum(var * loo)) / weight if weight > 0 else 0.0
        fits[p] = (basis, coefficients)
    good = [p for p, e in errors.items() if e <= adaptive.target]
    chosen = good[0] if good else min(errors, key=errors.get)
    return *fits[chosen], tuple(errors.items())
