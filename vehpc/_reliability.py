"""Probabilities of failure events `q > limit`: FORM, importance sampling at
its design point, subset simulation and direct sampling, in the independent
standard normal space of the inputs.

The inputs `X` are reached from standard normal `U` by each law at normal
score `u_i` (`X_i = F_i^-1(Phi(u_i))`), through the copula or the chain of
conditionals when dependent (Nataf / Rosenblatt), so one limit state
`g(u) = limit - q(X(u))` serves every method; failure is `g <= 0`.
"""

import math
from collections.abc import Callable, Mapping

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.special as jsp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._dependence import GaussianCopula
from ._distributions import AbstractDistribution
from ._ensemble import check_solved, solve_ensemble
from ._gpc import GPCResult
from ._megpc import MEgPCResult
from ._misc import check_int, is_traced, on_device
from ._problem import Problem, normal_columns, traced_values
from ._qoi import AbstractQoI, checked_qoi, member_values
from ._sampling import AbstractSampler, check_key, sample_unit


class Event(eqx.Module):
    """The failure event `q > limit`.

    **Arguments** (either form):

    - `Event(problem, qoi, limit)`: `q` is the `vehpc.qoi` quantity `qoi` of the
      trajectory of `problem.model` at the inputs (one ensemble solve per batch
      of points, the QoI computed inside it).
    - `Event(function, uncertain, limit, dependence=None)`: `q = function(x)`
      for `x` a dict name -> `(n,)` array of inputs, returning `(n,)`; a JAX
      function, so FORM can differentiate it. `uncertain` maps names to
      `AbstractDistribution`s, independent or under a `GaussianCopula`.

    `event.limit_state(u)` is `g(u) = limit - q` at points `u` `(n, dim)` of the
    independent standard normal space; `event.inputs(u)` the inputs there.
    An `Event` is a pytree: `jax.grad` reaches the problem's fields and `limit`.
    """

    problem: Problem | None
    qoi: AbstractQoI | None
    function: Callable | None = eqx.field(static=True)
    laws: tuple[AbstractDistribution, ...] | None
    copula: GaussianCopula | None
    limit: Float[Array, ""]
    surrogate: GPCResult | MEgPCResult | None
    names: tuple[str, ...] = eqx.field(static=True)

    def __init__(self, model, qoi_or_uncertain, limit, dependence=None):
        if isinstance(model, Problem):
            if dependence is not None:
                raise ValueError(
                    "`dependence` belongs to the Problem (Problem(..., "
                    "dependence=...)); it must be None here"
                )
            qoi = checked_qoi(qoi_or_uncertain, model)
            self.problem, self.qoi, self.function = model, qoi, None
            # The laws stay the problem's own (one place, so gradients reach
            # them there).
            self.laws, self.copula = None, None
            self.names = model.names
        elif callable(model):
            uncertain = qoi_or_uncertain
            if not isinstance(uncertain, Mapping) or not uncertain:
                raise ValueError(
                    "with a function, the second argument must be a non-empty "
                    f"mapping of input name -> distribution, got {uncertain!r}"
                )
            for name, law in uncertain.items():
                if not isinstance(law, AbstractDistribution):
                    raise TypeError(
                        f"uncertain[{name!r}] must be a vehpc distribution, got "
                        f"{type(law).__name__}"
                    )
            if dependence is not None:
                if not isinstance(dependence, GaussianCopula):
                    raise TypeError(
                        "`dependence` must be a vehpc.GaussianCopula or None, got "
                        f"{type(dependence).__name__}"
                    )
                if dependence.dim != len(uncertain):
                    raise ValueError(
                        f"`dependence` correlates {dependence.dim} inputs, but "
                        f"`uncertain` has {len(uncertain)}"
                    )
            self.problem, self.qoi, self.function = None, None, model
            self.laws = tuple(uncertain.values())
            self.copula = dependence
            self.names = tuple(uncertain)
        else:
            raise TypeError(
                "the first argument must be a vehpc.Problem or a function of the "
                f"inputs, got {type(model).__name__}"
            )
        if not isinstance(limit, (int, float, np.floating, np.integer, jax.Array)):
            raise TypeError(f"`limit` must be a number, got {limit!r}")
        self.limit = jnp.asarray(limit, float)
        if self.limit.shape != ():
            raise ValueError(f"`limit` must be a scalar, got shape {self.limit.shape}")
        self.surrogate = None

    def with_surrogate(self, result: GPCResult | MEgPCResult) -> "Event":
        """The same event with the trajectories of `result`, a gPC or MEgPC
        expansion of this event's problem, in place of the solve, or with
        `result = gpc(problem, ..., qoi=event.qoi)` the expansion of the QoI
        itself: every method then samples or differentiates the surrogate (an
        expanded QoI costs a basis evaluation a point: 10^6 in well under a
        second; trajectories cost one per output time and state). The estimate is the
        surrogate's: its error (e.g. `GPCResult.loo`, or a check against the
        true model at the design point) adds to the method's."""
        if self.problem is None:
            raise ValueError(
                "a surrogate replaces a Problem's trajectories; this event is a "
                "function of the inputs"
            )
        if not isinstance(result, (GPCResult, MEgPCResult)):
            raise TypeError(
                "`result` must be a vehpc.GPCResult or vehpc.MEgPCResult, got "
                f"{type(result).__name__}"
            )
        expanded = isinstance(result, GPCResult) and result.qoi is not None
        ts = np.asarray(self.problem.ts)
        if result.names != self.names or not np.array_equal(
            np.asarray(result.ts), ts[-1:] if expanded else ts
        ):
            raise ValueError(
                f"`result` expands inputs {result.names} at {len(result.ts)} "
                f"output times; the event's problem has {self.names} at "
                f"{len(self.problem.ts)}: expand the event's own problem"
            )
        if expanded and eqx.tree_equal(result.qoi, self.qoi) is not True:
            raise ValueError(
                f"`result` expands the QoI {result.qoi}, not the event's {self.qoi}"
            )
        return eqx.tree_at(
            lambda e: e.surrogate, self, result, is_leaf=lambda x: x is None
        )

    @property
    def distributions(self) -> tuple[AbstractDistribution, ...]:
        """The inputs' laws (the problem's, for an event of a problem)."""
        return self.laws if self.problem is None else self.problem.distributions

    @property
    def dependence(self):
        """`None`, a `GaussianCopula` or the problem's chain of conditionals."""
        return self.copula if self.problem is None else self.problem.dependence

    @property
    def dim(self) -> int:
        """Number of inputs, the dimension of the standard normal space."""
        return len(self.names)

    def inputs(self, u: Float[Array, "n dim"]) -> dict[str, Float[Array, " n"]]:
        """The inputs at standard normal points `u`, name -> `(n,)`."""
        columns = normal_columns(self.distributions, self.dependence, u)
        return dict(zip(self.names, columns, strict=True))

    def limit_state(self, u: Float[Array, "n dim"]) -> Float[Array, " n"]:
        """`g(u) = limit - q(X(u))`; the event is `g <= 0`."""
        return self._limit_state(u, True)[0]

    def _limit_state(self, u, checked: bool):
        """`g(u)` and whether each point's solve succeeded: checked (raising,
        or staged under a transformation) if `checked`, else returned for the
        host to check (`_check`)."""
        columns = normal_columns(self.distributions, self.dependence, u)
        ok = jnp.ones(u.shape[:1], bool)
        if self.problem is None:
            x = dict(zip(self.names, columns, strict=True))
            q = jnp.asarray(self.function(x))
            if q.shape != u.shape[:1]:
                raise ValueError(
                    f"the event's function must return shape {u.shape[:1]} for "
                    f"{u.shape[0]} points, got {q.shape}"
                )
        elif isinstance(self.surrogate, GPCResult) and self.surrogate.qoi is not None:
            q = _surrogate_trajectories(self.surrogate, u)[:, 0, 0]
        elif self.surrogate is not None:
            ys = _surrogate_trajectories(self.surrogate, u)
            q = member_values(
                ys, (self.qoi, self.problem.ts, self.problem.model, self.names, columns)
            )
        else:
            q = solve_ensemble(
                self.problem,
                columns,
                reduce=member_values,
                reduce_args=(
                    self.qoi,
                    self.problem.ts,
                    self.problem.model,
                    self.problem.names,
                    columns,
                ),
                reduce_at_times=False,
                checked=checked,
            )
            if not checked:
                q, ok = q
        return self.limit - q, ok

    def _check(self, u, ok) -> None:
        """`SolveError` naming the points `u` whose solve failed (`ok` false)."""
        if self.problem is not None and not np.asarray(ok).all():
            columns = normal_columns(self.distributions, self.dependence, on_device(u))
            labels = [f"limit-state point {i}" for i in range(len(ok))]
            check_solved(self.problem, columns, np.asarray(ok), None, labels=labels)


def _surrogate_trajectories(result, z: Float[Array, "n dim"]):
    """The surrogate's trajectories at standard normal points `z`: the germs'
    standard points for gPC, their unit cube for MEgPC's elements."""
    if isinstance(result, GPCResult):
        xi = jnp.stack(
            [
                d.standard_from_score(z[:, i])
                for i, d in enumerate(result.distributions)
            ],
            axis=-1,
        )
        return result(xi)
    return result(jsp.ndtr(z))


# The compiled limit states return their solves' flags instead of checking
# them inside (a host callback, which keeps a program out of the persistent
# compilation cache): the host checks them (`Event._check`).
@eqx.filter_jit
def _limit_state(event: Event, u):
    return event._limit_state(u, False)


@eqx.filter_jit
def _value_and_gradient(event: Event, u: Float[Array, " dim"]):
    """`g(u)`, its gradient and whether the solve succeeded: reverse mode, or
    forward mode (one tangent per input) when the problem's integrator asks for
    `diffrax.ForwardMode()`."""

    def g(v):
        value, ok = event._limit_state(v[None], False)
        return value[0], (value[0], ok[0])

    forward = event.problem is not None and isinstance(
        event.problem.integrator.adjoint, diffrax.ForwardMode
    )
    if forward:
        gradient, (value, ok) = jax.jacfwd(g, has_aux=True)(u)
    else:
        gradient, (value, ok) = jax.grad(g, has_aux=True)(u)
    return value, gradient, ok


@eqx.filter_jit
def _device_values(event: Event, u, chunk: int, unit: bool):
    """`g` at the rows of `u` (points of the unit cube if `unit`), all chunks
    in one compiled loop."""
    z = jsp.ndtri(u) if unit else u
    n, dim = z.shape
    pad = jnp.zeros((-n % chunk, dim), z.dtype)
    blocks = jnp.concatenate([z, pad]).reshape(-1, chunk, dim)
    return jax.lax.map(event.limit_state, blocks).reshape(-1)[:n]


def _values(event: Event, u, chunk: int, unit: bool = False) -> np.ndarray:
    """`g` at the rows of `u`, standard normal points (or unit-cube points if
    `unit`), in compiled chunks of `chunk` rows (the last padded with the
    origin), checked finite. A function or a surrogate runs all chunks in one
    compiled loop; a model solve goes chunk by chunk from the host (its
    failed-solve checks and retries are host-side)."""
    n, dim = u.shape
    traced = traced_values(event)
    if event.problem is None or event.surrogate is not None:
        out = np.asarray(_device_values(traced, on_device(u), chunk, unit))
    else:
        z = np.asarray(jsp.ndtri(u) if unit else u)
        pad = -n % chunk
        rows = np.concatenate([z, np.zeros((pad, dim))]) if pad else z
        parts = []
        for i in range(0, rows.shape[0], chunk):
            g, ok = _limit_state(traced, on_device(rows[i : i + chunk]))
            event._check(rows[i : i + chunk], ok)
            parts.append(np.asarray(g))
        out = np.concatenate(parts)[:n]
    bad = np.flatnonzero(~np.isfinite(out))
    if bad.size:
        first = on_device(np.asarray(u[bad[0] : bad[0] + 1]))
        first = jsp.ndtri(first) if unit else first
        x = {k: float(v[0]) for k, v in event.inputs(first).items()}
        raise FloatingPointError(
            f"the limit state is not finite at {bad.size} of {n} points, the "
            f"first at inputs {x}"
        )
    return out


class FORMResult(eqx.Module):
    """The first-order reliability method's answer.

    - `beta`: the reliability index, `alpha . u*` (negative when the mean
      point fails).
    - `probability`: `Phi(-beta)`, exact for a limit state linear in `u`.
    - `design_point`: `u*`, the most probable failure point in the standard
      normal space `(dim,)`; `inputs`: the inputs there, name -> value.
    - `alpha`: the unit vector `-grad g / |grad g|` at `u*`; `alpha_i^2` is the
      share of input `i` in the variance of the linearised limit state;
      `gradient`: `grad g` itself.
    - `iterations`, `evaluations` (limit state with its gradient), `converged`.
    """

    beta: Float[Array, ""]
    probability: Float[Array, ""]
    design_point: Float[Array, " dim"]
    alpha: Float[Array, " dim"]
    gradient: Float[Array, " dim"]
    inputs: dict[str, Float[Array, ""]]
    iterations: int = eqx.field(static=True)
    evaluations: int = eqx.field(static=True)
    converged: bool = eqx.field(static=True)


def form(
    event: Event,
    *,
    start: Float[Array, " dim"] | None = None,
    tol: float = 1e-8,
    max_iterations: int = 100,
) -> FORMResult:
    """FORM: the design point `u* = argmin |u|` subject to `g(u) = 0`, by the
    improved Hasofer-Lind-Rackwitz-Fiessler iteration (Zhang & Der Kiureghian
    1995: the HL-RF step with a backtracking search on the merit function
    `|u|^2 / 2 + c |g(u)|`), with gradients of the limit state through the
    solve (`jax.grad`; `jax.jacfwd` when the integrator's adjoint is
    `diffrax.ForwardMode()`).

    **Arguments:**

    - `event`: the `Event`.
    - `start`: the first point in the standard normal space (the origin by
      default, the inputs' medians).
    - `tol`: converged when a step moves `u` by less than `tol (1 + |u|)` and
      `|g(u)| <= tol |g(start)|` (`tol` if `g(start) = 0`). A limit state
      through an adaptive ODE solve is smooth only to the solver's tolerance:
      keep `tol` above the relative error of `q` (e.g. `1e-6` for rtol `1e-8`).
    - `max_iterations`: a `RuntimeError` if not converged within them.
    """
    if not isinstance(event, Event):
        raise TypeError(f"`event` must be a vehpc.Event, got {type(event).__name__}")
    check_int("max_iterations", max_iterations, 1)
    if not (isinstance(tol, float) and tol > 0):
        raise ValueError(f"`tol` must be a positive float, got {tol!r}")
    u = np.zeros(event.dim) if start is None else np.asarray(start, float)
    if u.shape != (event.dim,):
        raise ValueError(f"`start` must have shape ({event.dim},), got {u.shape}")

    evaluations = 0
    traced = traced_values(event)

    def evaluate(v):
        nonlocal evaluations
        evaluations += 1
        value, gradient, ok = _value_and_gradient(traced, on_device(v))
        event._check(v[None], ok[None])
        value, gradient = float(value), np.asarray(gradient)
        if not (np.isfinite(value) and np.all(np.isfinite(gradient))):
            x = {k: float(c[0]) for k, c in event.inputs(on_device(v[None])).items()}
            raise FloatingPointError(
                f"FORM: the limit state or its gradient is not finite at u = "
                f"{v.tolist()} (inputs {x})"
            )
        return value, gradient

    g, grad = evaluate(u)
    scale = abs(g) if g != 0 else 1.0
    converged, iterations = False, 0
    while iterations < max_iterations:
        iterations += 1
        norm2 = float(grad @ grad)
        if norm2 == 0.0:
            raise FloatingPointError(
                f"FORM: the limit state's gradient vanishes at u = {u.tolist()}"
            )
        target = ((grad @ u - g) / norm2) * grad  # the HL-RF point
        step = target - u
        # The merit's weight (Zhang & Der Kiureghian's, gamma = 2): above
        # |u| / |grad g|, so the HL-RF step descends, and large enough that the
        # full step onto a linear limit state decreases the merit.
        c = 2.0 * max(
            math.sqrt(float(u @ u) / norm2),
            0.5 * float(target @ target) / abs(g) if g != 0 else 0.0,
            1e-12,
        )
        merit = 0.5 * float(u @ u) + c * abs(g)
        lam = 1.0
        for _ in range(30):
            trial = u + lam * step
            g_trial, grad_trial = evaluate(trial)
            if 0.5 * float(trial @ trial) + c * abs(g_trial) <= merit or lam < 1e-6:
                break
            lam *= 0.5
        moved = float(np.linalg.norm(trial - u))
        u, g, grad = trial, g_trial, grad_trial
        if moved <= tol * (1.0 + float(np.linalg.norm(u))) and abs(g) <= tol * scale:
            converged = True
            break
    if not converged:
        raise RuntimeError(
            f"FORM did not converge in {max_iterations} iterations (last u = "
            f"{u.tolist()}, g = {g:.3g}); raise `max_iterations` or give `start`"
        )
    alpha = -grad / np.linalg.norm(grad)
    beta = float(alpha @ u)
    inputs = {k: c[0] for k, c in event.inputs(on_device(u[None])).items()}
    return FORMResult(
        on_device(beta),
        on_device(float(jsp.ndtr(-beta))),
        on_device(u),
        on_device(alpha),
        on_device(grad),
        inputs,
        iterations,
        evaluations,
        converged,
    )


def reliability_index(event: Event, result: FORMResult) -> Float[Array, ""]:
    """FORM's `beta` as a differentiable function of `event` (its problem's
    fields and laws, its `limit`), at `result`'s design point: the value is
    `result.beta`; the gradient is the first-order sensitivity `d beta /
    d theta = (d g / d theta) / |grad_u g|` at `u*` (the design point moves
    along the boundary, which changes `beta` only to second order). One
    limit-state evaluation with its gradient; `Phi(-beta)` of it is FORM's
    differentiable failure probability, for design under a reliability
    constraint. Run `form` again when the design moves far (the design point
    is held fixed)."""
    if not isinstance(event, Event):
        raise TypeError(f"`event` must be a vehpc.Event, got {type(event).__name__}")
    if not isinstance(result, FORMResult):
        raise TypeError(
            f"`result` must be a vehpc.FORMResult, got {type(result).__name__}"
        )
    u = jax.lax.stop_gradient(result.design_point)
    g, ok = _limit_state(traced_values(event), u[None])
    if is_traced(ok):  # under the caller's transformation: a staged check
        g = eqx.error_if(g, ~jnp.all(ok), "vehpc: ODE solve failed at u*")
    else:
        event._check(u[None], ok)
    g = g[0]
    norm = jax.lax.stop_gradient(jnp.linalg.norm(result.gradient))
    return jax.lax.stop_gradient(result.beta) + (g - jax.lax.stop_gradient(g)) / norm


class FailureProbability(eqx.Module):
    """A sampled failure probability: `probability`, its coefficient of
    variation `cov` (the estimator's std over its value), the number of
    limit-state `evaluations`, and for subset simulation the intermediate
    `thresholds` of `g` (empty otherwise)."""

    probability: float
    cov: float
    evaluations: int
    thresholds: tuple[float, ...] = ()


def _chunk(n: int, chunk: int) -> int:
    return min(check_int("chunk", chunk, 1), n)


def importance_sampling(
    event: Event,
    center: Float[Array, " dim"] | FORMResult,
    *,
    key: PRNGKeyArray,
    n: int = 10_000,
    chunk: int = 4096,
) -> FailureProbability:
    """`P(g <= 0)` by sampling `U ~ N(center, I)` and weighting each failed
    point by `phi(u) / phi(u - center)`: the check of FORM around its design
    point (`center` a `FORMResult` or a point `(dim,)`). The estimate is
    unbiased whatever the limit state's shape; `cov` is its sample c.o.v."""
    if not isinstance(event, Event):
        raise TypeError(f"`event` must be a vehpc.Event, got {type(event).__name__}")
    check_key(key)
    n = check_int("n", n, 2)
    if isinstance(center, FORMResult):
        center = center.design_point
    c = np.asarray(center, float)
    if c.shape != (event.dim,):
        raise ValueError(f"`center` must have shape ({event.dim},), got {c.shape}")
    u = c + np.asarray(jax.random.normal(key, (n, event.dim)))
    failed = _values(event, u, _chunk(n, chunk)) <= 0
    weights = np.where(failed, np.exp(-u @ c + 0.5 * c @ c), 0.0)
    p = float(weights.mean())
    cov = float(weights.std(ddof=1) / (math.sqrt(n) * p)) if p > 0 else math.inf
    return FailureProbability(p, cov, n)


def monte_carlo_probability(
    event: Event,
    *,
    key: PRNGKeyArray,
    n: int = 100_000,
    sampler: AbstractSampler | str = "random",
    chunk: int = 4096,
) -> FailureProbability:
    """`P(g <= 0)` by direct sampling of the inputs' law (the true model, or
    the surrogate of `Event.with_surrogate`), with the c.o.v. of independent
    sampling `sqrt((1 - p) / (n p))` (infinite when no sample failed; for
    `"sobol"` or `"lhs"` points the error is usually smaller than it says).
    `sampler` draws the points in the unit cube (`vehpc.sample_unit`'s
    choices); they are evaluated in compiled chunks of `chunk`."""
    if not isinstance(event, Event):
        raise TypeError(f"`event` must be a vehpc.Event, got {type(event).__name__}")
    n = check_int("n", n, 1)
    unit = sample_unit(key, n, event.dim, sampler)
    count = int(np.sum(_values(event, unit, _chunk(n, chunk), unit=True) <= 0))
    p = count / n
    cov = math.sqrt((1 - p) / (n * p)) if count else math.inf
    return FailureProbability(p, cov, n)


def _gamma(indicator: np.ndarray, p: float) -> float:
    """Au & Beck (2001) eq 29's correlation factor of a level's estimate from
    its chains' failure indicators `(chains, length)`."""
    chains, length = indicator.shape
    n = chains * length
    r0 = p * (1 - p)
    if r0 <= 0 or length < 2:
        return 0.0
    gamma = 0.0
    for k in range(1, length):
        r = np.sum(indicator[:, : length - k] * indicator[:, k:]) / (n - k * chains)
        gamma += 2 * (1 - k / length) * (r - p**2) / r0
    return max(gamma, 0.0)


def subset_simulation(
    event: Event,
    *,
    key: PRNGKeyArray,
    n: int = 1000,
    p0: float = 0.1,
    rho: float = 0.8,
    max_levels: int = 20,
) -> FailureProbability:
    """`P(g <= 0)` by subset simulation (Au & Beck 2001) on the true model: a
    product of conditional probabilities `p0` of nested events `g <= b_l`.

    Each level keeps the `n p0` points with the smallest `g`, sets `b_l`
    between the `n p0`-th and next smallest value, and grows a Markov chain of
    `1 / p0` states from each kept point by conditional sampling in the
    standard normal space (Papaioannou et al. 2015: the candidate `rho u +
    sqrt(1 - rho^2) z`, kept if `g <= b_l`), which leaves `N(0, I)` restricted
    to the level invariant. It stops when at least `n p0` points fail.

    `cov` is Au & Beck's estimate: the levels' c.o.v.s `(1 - p_l) / (n p_l)
    (1 + gamma_l)` summed in quadrature, `gamma_l` from the correlation of the
    chains' failure indicators (the levels' own correlation is neglected, so
    it is a lower bound). Costs `n + (levels - 1) n (1 - p0)` evaluations, in
    batches of `n p0` points.

    **Arguments:** `key`; `n` points a level; `p0` the conditional
    probability of a level, with `1 / p0` and `n p0` integers; `rho` the
    chains' correlation in `(0, 1)`; `max_levels`, beyond which it raises.
    """
    if not isinstance(event, Event):
        raise TypeError(f"`event` must be a vehpc.Event, got {type(event).__name__}")
    check_key(key)
    n = check_int("n", n, 2)
    max_levels = check_int("max_levels", max_levels, 1)
    if not (0 < p0 < 1) or abs(1 / p0 - round(1 / p0)) > 1e-9:
        raise ValueError(f"`p0` must be in (0, 1) with 1 / p0 an integer, got {p0}")
    length = round(1 / p0)
    chains = n // length
    if chains * length != n or chains < 1:
        raise ValueError(
            f"`n` must be a multiple of 1 / p0 = {length} (n p0 seeds), got {n}"
        )
    if not 0 < rho < 1:
        raise ValueError(f"`rho` must be in (0, 1), got {rho}")
    key, first = jax.random.split(key)
    u = np.asarray(jax.random.normal(first, (n, event.dim)))
    g = _values(event, u, n)
    evaluations = n
    probability, cov2, thresholds = 1.0, 0.0, []
    indicator_chains = None  # the last level's chains (None: direct sampling)
    for _ in range(max_levels):
        order = np.argsort(g, kind="stable")
        final = np.sum(g <= 0) >= chains
        b = 0.0 if final else 0.5 * (g[order[chains - 1]] + g[order[chains]])
        hit = g <= b
        p = float(hit.mean())
        if indicator_chains is None:
            gamma = 0.0
        else:
            gamma = _gamma((indicator_chains <= b).astype(float), p)
        if p > 0:
            cov2 += (1 - p) / (n * p) * (1 + gamma)
        probability *= p
        if final:
            return FailureProbability(
                probability, math.sqrt(cov2), evaluations, tuple(thresholds)
            )
        thresholds.append(float(b))
        seeds = order[:chains]
        state, value = u[seeds], g[seeds]
        states, values = [state], [value]
        for _ in range(length - 1):
            key, draw = jax.random.split(key)
            z = np.asarray(jax.random.normal(draw, state.shape))
            candidate = rho * state + math.sqrt(1 - rho**2) * z
            g_candidate = _values(event, candidate, chains)
            evaluations += chains
            keep = g_candidate <= b
            state = np.where(keep[:, None], candidate, state)
            value = np.where(keep, g_candidate, value)
            states.append(state)
            values.append(value)
        u = np.stack(states, axis=1).reshape(n, event.dim)
        indicator_chains = np.stack(values, axis=1)
        g = indicator_chains.reshape(n)
    raise RuntimeError(
        f"subset simulation did not reach the failure domain in {max_levels} "
        f"levels (probability below {p0}^{max_levels}; last threshold "
        f"{thresholds[-1]:.3g}); raise `max_levels`"
    )
