"""`Problem`: a model, its uncertain parameters, the output times, the integrator."""

import functools
from collections.abc import Mapping
from typing import Literal

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.special as jsp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._dependence import Chain, Conditional, GaussianCopula
from ._distributions import AbstractDistribution, Normal
from ._misc import (
    check_scalar_field,
    check_value,
    floats_to_arrays,
    is_traced,
    on_device,
)
from ._model import AbstractHostModel, AbstractModel, resolve_path

LAYOUTS = ("stacked", "vmap")
STAGES = ("auto", "unrolled", "loop")


class Integrator(eqx.Module):
    """How every ensemble member is integrated in time.

    **Arguments:**

    - `solver`: a diffrax solver; `diffrax.Tsit5()` by default.
    - `rtol`, `atol`: tolerances of the PID step-size controller (1e-6, 1e-9).
    - `dt0`: first step; `None` lets diffrax choose it.
    - `max_steps`: step budget per solve; exceeding it is a reported failure.
    - `layout`: `"stacked"` (default) integrates a batch as one ODE whose state
      stacks the members, with one shared step size and an error norm that is the
      maximum over members of each member's RMS norm, so every member meets the
      tolerances. `"vmap"` vmaps `diffeqsolve` so each member keeps its own steps.
      Stacked is the default because the batched while-loop of `vmap` pays for
      control flow per member (figures in `benchmarks/README.md`, "Figures
      behind the defaults"). Per-member steps win when members differ so much
      that one stiff or fast member would force small steps on all of them.
    - `stages`: how an explicit Runge-Kutta solver (`Tsit5`, `Dopri5`,
      `Dopri8`, `Bosh3`, ...) evaluates its stages. `"unrolled"` writes them
      out as straight-line code (`vehpc._solver.StraightLineERK`), and the
      stacked layout then stores the batch as `(states, batch)`; `"loop"` runs
      diffrax's generic stage loop. Both are the same method with the same
      dense output, equal to rounding. `"auto"` (default) unrolls vector fields
      of at most 64 primitive operations: small fields run faster unrolled,
      large ones slower and compile longer (`benchmarks/README.md`). Other
      solvers always run as given.
    - `adjoint`: diffrax adjoint for gradients. The default
      `RecursiveCheckpointAdjoint()` differentiates the discrete solve in
      reverse mode (`jax.grad`, `jax.jacrev`); for `jax.jacfwd` use
      `diffrax.ForwardMode()`, which is also the cheaper choice for a few
      parameters (`benchmarks/bench_gradients.py`). `BacksolveAdjoint` needs
      `layout="vmap"`.
    """

    solver: diffrax.AbstractSolver = diffrax.Tsit5()
    rtol: float = 1e-6
    atol: float = 1e-9
    dt0: float | None = None
    max_steps: int = eqx.field(default=100_000, static=True)
    # Plain flags of the compiled structure with no options of their own, so
    # strings (checked below) rather than objects.
    layout: Literal["stacked", "vmap"] = eqx.field(default="stacked", static=True)
    stages: Literal["auto", "unrolled", "loop"] = eqx.field(default="auto", static=True)
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint()

    def __check_init__(self):
        if not isinstance(self.solver, diffrax.AbstractSolver):
            raise TypeError(
                f"`solver` must be a diffrax solver instance such as "
                f"diffrax.Tsit5(), got {self.solver!r}"
            )
        if not isinstance(self.adjoint, diffrax.AbstractAdjoint):
            raise TypeError(
                f"`adjoint` must be a diffrax adjoint such as "
                f"diffrax.RecursiveCheckpointAdjoint(), got {self.adjoint!r}"
            )
        if self.dt0 is not None and not (
            isinstance(self.dt0, (int, float))
            and not isinstance(self.dt0, bool)
            and 0 < self.dt0 < np.inf
        ):
            raise ValueError(
                f"`dt0` must be None or a positive finite number, got {self.dt0!r}"
            )
        if self.layout not in LAYOUTS:
            raise ValueError(f"`layout` must be one of {LAYOUTS}, got {self.layout!r}")
        if self.stages not in STAGES:
            raise ValueError(f"`stages` must be one of {STAGES}, got {self.stages!r}")
        for name in ("rtol", "atol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value < np.inf):
                raise ValueError(
                    f"`{name}` must be a positive finite number, got {value!r}"
                )
        if self.layout == "stacked" and isinstance(
            self.adjoint, diffrax.BacksolveAdjoint
        ):
            raise ValueError(
                "`adjoint=BacksolveAdjoint()` needs `layout='vmap'`: the stacked "
                "layout's error norm (max over members) does not apply to the "
                "adjoint's augmented state"
            )
        if not (isinstance(self.max_steps, int) and self.max_steps > 0):
            raise ValueError(
                f"`max_steps` must be a positive integer, got {self.max_steps!r}"
            )


def traced_values(tree):
    """`tree` with the Python floats of every model and `Integrator` in it as
    0-d arrays (`floats_to_arrays`), other leaves as they are. `Problem` makes
    its model's floats arrays; `eqx.tree_at` may put a float back, and an
    `Integrator` holds its tolerances as floats, each of which
    `eqx.filter_jit` would compile into the program. Each compiled function
    of a problem, model, integrator or event gets its arguments through this,
    so problems that differ only in such values share one program."""

    def node(x):
        return isinstance(x, (AbstractModel, Integrator))

    return jax.tree.map(
        lambda x: floats_to_arrays(x, host=True) if node(x) else x,
        tree,
        is_leaf=node,
    )


def _check_field(model: AbstractModel, name: str) -> None:
    if not isinstance(name, str) or not name:
        raise TypeError(f"uncertain parameter names must be strings, got {name!r}")
    node = resolve_path(
        model,
        name,
        f"uncertain parameter {name!r}",
        "cannot vary per sample or node",
    )
    check_scalar_field(node, f"uncertain parameter {name!r}")
    if isinstance(node, bool) or not (
        is_traced(node) or np.issubdtype(np.asarray(node).dtype, np.floating)
    ):
        raise ValueError(
            f"uncertain parameter {name!r} holds {node!r}, not a floating-point "
            "value: its samples would be truncated; make the field a float"
        )


def _check_ts(ts) -> Array:
    if is_traced(ts):
        return ts
    arr = np.asarray(ts, dtype=float)
    if arr.ndim != 1 or arr.shape[0] < 2:
        raise ValueError(
            f"`ts` must be a 1-D array of at least two times, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("`ts` must be finite")
    if not np.all(np.diff(arr) > 0):
        bad = int(np.argmin(np.diff(arr) > 0))
        raise ValueError(
            f"`ts` must be strictly increasing; ts[{bad}] = {arr[bad]} is not below "
            f"ts[{bad + 1}] = {arr[bad + 1]}"
        )
    return on_device(arr)


def _check_finite_leaves(model: AbstractModel) -> AbstractModel:
    """`model` with every array leaf checked finite: now if concrete, when the
    computation runs if traced."""

    def check(path, leaf):
        message = f"model parameter {jax.tree_util.keystr(path)} must be finite"
        return check_value(lambda v: True, leaf, message)

    arrays, rest = eqx.partition(model, eqx.is_array)
    checked = jax.tree_util.tree_map_with_path(check, arrays)
    if not any(is_traced(leaf) for leaf in jax.tree.leaves(arrays)):
        return model  # checked now; the model itself, containers and all
    return eqx.combine(checked, rest)


@eqx.filter_jit
def per_column(
    method: str, distributions, x: Float[Array, "n dim"]
) -> tuple[Float[Array, " n"], ...]:
    """`distributions[i].<method>` applied to column `i` of `x`, one array per
    column (compiled once per shape: eager, the per-column operations cost ~2
    ms a call)."""
    return tuple(getattr(d, method)(x[..., i]) for i, d in enumerate(distributions))


@eqx.filter_jit
def standard_points(
    distributions, u: Float[Array, "*batch dim"]
) -> Float[Array, "*batch dim"]:
    """`per_column`'s standard points of `u` (`standard_icdf`), stacked along
    the last axis in the same compiled call."""
    return jnp.stack(per_column("standard_icdf", distributions, u), axis=-1)


@functools.cache
def _standard_normal() -> Normal:
    return Normal(0.0, 1.0)


def physical_columns(
    distributions, dependence: GaussianCopula | Chain | None, u: Float[Array, "n dim"]
) -> tuple[Float[Array, " n"], ...]:
    """The inputs at points `u` of the independent unit cube, one array per
    column: each law's inverse CDF, through the copula's normal scores or at the
    chain's earlier inputs if dependent."""
    if dependence is None:
        return tuple(d.icdf(u[..., i]) for i, d in enumerate(distributions))
    if isinstance(dependence, Chain):
        return dependence.columns(distributions, "icdf", u)
    return _from_scores(distributions, dependence.scores(jsp.ndtri(u)))


def _from_scores(distributions, w: Float[Array, "n dim"]):
    return tuple(d.from_score(w[..., i]) for i, d in enumerate(distributions))


def normal_columns(
    distributions, dependence: GaussianCopula | Chain | None, z: Float[Array, "n dim"]
) -> tuple[Float[Array, " n"], ...]:
    """The inputs at points `z` of the independent standard normal space, one
    array per column: each law at normal score `z_i` (the Rosenblatt / Nataf
    transform when dependent). Unlike `physical_columns(..., Phi(z))` it keeps
    the tails where `Phi(z)` rounds to 1."""
    if dependence is None:
        return _from_scores(distributions, z)
    if isinstance(dependence, Chain):
        return dependence.columns(distributions, "from_score", z)
    return _from_scores(distributions, dependence.scores(z))


def germ_columns(
    distributions, dependence, xi: Float[Array, "n dim"]
) -> tuple[Float[Array, " n"], ...]:
    """The inputs at standard points `xi` of the germs, one array per column:
    eq 9 per column, the Nataf map of a copula, or a chain's conditionals."""
    if dependence is None:
        return tuple(d.from_standard(xi[..., i]) for i, d in enumerate(distributions))
    if isinstance(dependence, Chain):
        return dependence.columns(distributions, "from_standard", xi)
    return _from_scores(distributions, dependence.scores(xi))


_germ_columns = eqx.filter_jit(germ_columns)


def _family_key(law) -> tuple:
    family = law.polynomials()
    leaves = jax.tree.leaves(family)
    return (type(law).__name__, type(family).__name__) + tuple(
        tuple(np.asarray(v, float).ravel().round(12).tolist()) for v in leaves
    )


def _chain(names, entries) -> tuple[tuple, Chain]:
    """The laws of a chain of `Conditional`s at the earlier inputs' means (the
    germs), and the `Chain`, with whether each conditional law keeps its
    family at the parents' means and one standard deviation either side."""
    means, shifted = {}, ({}, {})
    laws, fixed = [], True
    for name, entry in zip(names, entries, strict=True):
        if isinstance(entry, Conditional):
            law = entry.law(means)
            if not isinstance(law, AbstractDistribution):
                raise TypeError(
                    f"the vehpc.Conditional of {name!r} must return a vehpc "
                    f"distribution, got {type(law).__name__}"
                )
            others = [entry.law(values) for values in shifted]
            fixed = fixed and all(_family_key(o) == _family_key(law) for o in others)
        else:
            law, others = entry, [entry, entry]
        laws.append(law)
        means[name] = float(law.mean)
        for sign, values, other in zip((-1, 1), shifted, others, strict=True):
            values[name] = float(other.mean) + sign * float(other.std)
    conditionals = tuple(e if isinstance(e, Conditional) else None for e in entries)
    return tuple(laws), Chain(conditionals, tuple(names), fixed)


@eqx.filter_jit
def _physical(distributions, dependence, u):
    return physical_columns(distributions, dependence, u)


class Problem(eqx.Module):
    """An uncertainty-propagation problem: model, uncertain inputs, output times.

    **Arguments:**

    - `model`: an `AbstractModel`, or an `AbstractHostModel` simulated on the
      host (the `integrator` is then unused).
    - `uncertain`: a mapping from field names of `model` (dotted paths for nested
      fields, e.g. `"road.height"`) to `AbstractDistribution`s, independent
      unless `dependence` says otherwise, or to `vehpc.Conditional` laws of
      inputs listed before them (a chain of conditionals: the Rosenblatt
      transform). Its order fixes the order of the random dimensions.
    - `ts`: strictly increasing output times; the solve starts at `ts[0]`.
    - `integrator`: an `Integrator` (Tsit5, rtol 1e-6, atol 1e-9, stacked layout).
    - `dependence`: `None` (default), independent inputs; or a
      `vehpc.GaussianCopula` of the inputs' normal scores (keyword only). The
      methods then work in independent standard normal germs mapped to the
      inputs by the Nataf transform (`vehpc._dependence`): `monte_carlo`,
      `gpc` (Hermite chaos in the germs) and `megpc` (elements of the germs'
      unit cube).

    A `Problem` is a pytree: `eqx.tree_at(lambda q: q.model.c, problem, 550.0)`
    gives a new problem, and `jax.grad` reaches the model's fields and the
    distributions' parameters. The model's floats and the integrator's
    tolerances are arrays to the compiled solves, so problems that differ only
    in their values share one program.
    """

    model: AbstractModel | AbstractHostModel
    distributions: tuple[AbstractDistribution, ...]
    ts: Float[Array, " times"]
    integrator: Integrator
    dependence: GaussianCopula | Chain | None
    names: tuple[str, ...] = eqx.field(static=True)

    def __init__(
        self,
        model: AbstractModel,
        uncertain: Mapping[str, AbstractDistribution],
        ts: Float[ArrayLike, " times"],
        integrator: Integrator | None = None,
        *,
        dependence: GaussianCopula | None = None,
    ):
        if not isinstance(model, (AbstractModel, AbstractHostModel)):
            raise TypeError(
                "`model` must be a vehpc.AbstractModel or vehpc.AbstractHostModel, "
                f"got {type(model).__name__}"
            )
        if not isinstance(uncertain, Mapping) or len(uncertain) == 0:
            raise ValueError(
                "`uncertain` must be a non-empty mapping of field name -> "
                f"distribution, got {uncertain!r}"
            )
        names = list(uncertain.keys())
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"`uncertain` names {twice} more than once")
        for k, (name, dist) in enumerate(uncertain.items()):
            _check_field(model, name)
            if isinstance(dist, Conditional):
                later = [g for g in dist.given if g not in names[:k]]
                if later:
                    raise ValueError(
                        f"uncertain[{name!r}] is conditional on {later}, which are "
                        f"not inputs listed before it ({names[:k]})"
                    )
            elif not isinstance(dist, AbstractDistribution):
                raise TypeError(
                    f"uncertain[{name!r}] must be a vehpc distribution (a "
                    f"vehpc.AbstractDistribution such as vehpc.Uniform or "
                    f"vehpc.LogNormal) or a vehpc.Conditional, got "
                    f"{type(dist).__name__}"
                )
        if integrator is None:
            integrator = Integrator()
        elif not isinstance(integrator, Integrator):
            raise TypeError(
                f"`integrator` must be a vehpc.Integrator, got "
                f"{type(integrator).__name__}"
            )
        if isinstance(model, AbstractModel):  # a host model keeps its floats
            model = floats_to_arrays(model)
        model = _check_finite_leaves(model)
        self.model = model
        self.names = tuple(uncertain.keys())
        self.distributions = tuple(uncertain.values())
        if any(isinstance(d, Conditional) for d in self.distributions):
            if dependence is not None:
                raise ValueError(
                    "`uncertain` holds vehpc.Conditional laws, which give the "
                    "dependence already; `dependence` must then be None"
                )
            self.distributions, dependence = _chain(self.names, self.distributions)
        self.ts = _check_ts(ts)
        self.integrator = integrator
        if dependence is not None and not isinstance(dependence, Chain):
            if not isinstance(dependence, GaussianCopula):
                raise TypeError(
                    f"`dependence` must be a vehpc.GaussianCopula or None, got "
                    f"{type(dependence).__name__}"
                )
            if dependence.dim != len(names):
                raise ValueError(
                    f"`dependence` correlates {dependence.dim} inputs, but "
                    f"`uncertain` has {len(names)} ({names})"
                )
        self.dependence = dependence

    @property
    def uncertain(self) -> dict:
        """The inputs as given: name -> law, or its `Conditional`."""
        laws = self.distributions
        if isinstance(self.dependence, Chain):
            laws = [
                law if c is None else c
                for law, c in zip(laws, self.dependence.conditionals, strict=True)
            ]
        return dict(zip(self.names, laws, strict=True))

    @property
    def dim(self) -> int:
        """Number of random dimensions."""
        return len(self.names)

    @property
    def state_names(self) -> tuple[str, ...] | None:
        """The model's names of its states (`state_names`; a host model's
        `output_names`), `None` where it declares none."""
        names = getattr(self.model, "state_names", None)
        return getattr(self.model, "output_names", None) if names is None else names

    @property
    def germs(self) -> tuple[AbstractDistribution, ...]:
        """The laws of the independent variables the methods work in: the inputs'
        own laws, standard normals under a `GaussianCopula`, or for a chain of
        `Conditional`s their laws at the earlier inputs' means (the standard
        law and family, which the parents do not change)."""
        if isinstance(self.dependence, Chain):
            if not self.dependence.location_scale:
                raise ValueError(
                    "a vehpc.Conditional law's family changes with the inputs it "
                    "is conditional on, so gpc and megpc have no fixed basis for "
                    "it; use monte_carlo, or a conditional law whose parents move "
                    "only its location and scale"
                )
            return self.distributions
        if self.dependence is None:
            return self.distributions
        return (_standard_normal(),) * self.dim

    def from_standard(self, xi: Float[ArrayLike, "n dim"]) -> Float[Array, "n dim"]:
        """Physical parameter values at standard points of the germs (paper eq 9
        per column; through the copula if dependent)."""
        return jnp.stack(self.from_standard_columns(xi), axis=-1)

    def from_standard_columns(
        self, xi: Float[ArrayLike, "n dim"]
    ) -> tuple[Float[Array, " n"], ...]:
        """`from_standard` as one array per column, the form the ensemble solve
        takes: under forward-mode differentiation each column keeps its own
        tangent, so a column whose distribution does not depend on the
        differentiated inputs costs nothing (a stacked array would carry zeros
        for it through every step)."""
        if self.dependence is None:
            return per_column("from_standard", self.distributions, on_device(xi))
        return _germ_columns(self.distributions, self.dependence, on_device(xi))

    def from_unit_columns(
        self, u: Float[ArrayLike, "n dim"]
    ) -> tuple[Float[Array, " n"], ...]:
        """The inputs at points of the independent unit cube (Monte Carlo's
        samples), one array per column."""
        return _physical(self.distributions, self.dependence, on_device(u))

    def standard_icdf(self, u: Float[ArrayLike, "n dim"]) -> Float[Array, "n dim"]:
        """Standard points of the germs from points of the unit cube."""
        return standard_points(self.germs, on_device(u))

    def polynomials(self):
        """The orthonormal family of each germ (Askey where one exists)."""
        return tuple(d.polynomials() for d in self.germs)
