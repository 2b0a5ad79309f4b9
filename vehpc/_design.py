"""Design under uncertainty: gradients of output statistics, robust damping.

`with_design` sets deterministic model fields of a `Problem` (checked to be
differentiable, and not overwritten by an uncertain input), so that
`jax.grad(lambda c: statistic(with_design(problem, {"c": c})))` reaches them.

The quarter-car study (`vehpc design quarter-car`) picks the damping `c` that
minimises `E[J] + lambda * Std[J]` for a ride cost `J` (see `RideCost`), with
`E` and `Std` from gPC and their gradient from `jax.grad` through the solver.
"""

import dataclasses
import pathlib
import time
from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._distributions import Uniform
from ._ensemble import solve_ensemble
from ._gpc import gpc
from ._model import AbstractModel
from ._montecarlo import monte_carlo
from ._problem import Problem, get_path
from ._reproduce import log, pyplot, save_figure, start_study
from .models import QuarterCar, StepRoad


def _check_design_field(problem: Problem, name: str) -> None:
    if not isinstance(name, str) or not name:
        raise TypeError(f"design parameter names must be strings, got {name!r}")
    node, where = problem.model, type(problem.model).__name__
    for part in name.split("."):
        if not isinstance(node, eqx.Module):
            raise ValueError(
                f"design parameter {name!r}: {where!r} is not a module with fields"
            )
        fields = {f.name: f for f in dataclasses.fields(node)}
        if part not in fields:
            raise ValueError(
                f"design parameter {name!r}: {where!r} has no field {part!r}; "
                f"available fields: {sorted(fields)}"
            )
        if fields[part].metadata.get("static", False):
            raise ValueError(
                f"design parameter {name!r}: field {part!r} of {where!r} is static "
                "(part of the compiled structure), so it is not differentiable"
            )
        node, where = getattr(node, part), f"{where}.{part}"
    if isinstance(node, eqx.Module) or np.ndim(node) != 0:
        shape = "" if isinstance(node, eqx.Module) else f" with shape {np.shape(node)}"
        raise ValueError(
            f"design parameter {name!r} must name a scalar field, got "
            f"{type(node).__name__}{shape}"
        )
    if not (
        isinstance(node, jax.core.Tracer)
        or jnp.issubdtype(jnp.result_type(node), jnp.floating)
    ):
        raise ValueError(
            f"design parameter {name!r} holds {node!r} of dtype "
            f"{jnp.result_type(node)}, not a floating-point value, so it is not "
            "differentiable"
        )
    if name in problem.names:
        raise ValueError(
            f"design parameter {name!r} is also an uncertain input of the problem: "
            "its value is replaced by each sample or node, so its gradient would "
            "be zero; differentiate the distribution's parameters instead"
        )


def with_design(
    problem: Problem, values: Mapping[str, Float[ArrayLike, ""]]
) -> Problem:
    """`problem` with deterministic model fields set to `values`.

    **Arguments:**

    - `problem`: the `Problem`.
    - `values`: a mapping from field names of `problem.model` (dotted paths for
      nested fields, e.g. `"road.height"`) to scalar values, which may be traced.

    **Returns:** a new `Problem`; `jax.grad` of a statistic of it with respect to
    `values` is the design sensitivity.

    A name that is not a field, names a static or non-floating field, a
    sub-module, or an uncertain input of `problem` (whose value every sample or
    node replaces, so its gradient would silently be zero) raises `ValueError`.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"`problem` must be a vehpc.Problem, got {type(problem)}")
    if not isinstance(values, Mapping) or len(values) == 0:
        raise ValueError(
            f"`values` must be a non-empty mapping of field name -> value, got "
            f"{values!r}"
        )
    names = tuple(values)
    for name in names:
        _check_design_field(problem, name)
    new = [jnp.asarray(values[name], dtype=float) for name in names]
    for name, v in zip(names, new, strict=True):
        if v.ndim != 0:
            raise ValueError(
                f"design value for {name!r} must be a scalar, got shape {v.shape}"
            )
        if not isinstance(v, jax.core.Tracer) and not np.isfinite(float(v)):
            raise ValueError(f"design value for {name!r} must be finite, got {v}")
    return eqx.tree_at(
        lambda q: [get_path(q.model, name) for name in names], problem, new
    )


# The ride cost's scales: accelerations in g, suspension travel in 0.1 m.
GRAVITY = 9.81
TRAVEL_SCALE = 0.1


class RideCost(AbstractModel):
    """A quarter car whose fifth state integrates a ride cost.

        dI/dt = (x1'' / g)^2 + ((x1 - x2) / r)^2,   I(0) = 0,

    so `I(T) / T` is the mean-square sprung-mass acceleration (in g, comfort)
    plus the mean-square suspension travel (in units of `r` = 0.1 m, rattle
    space) over the run. Soft damping lowers the first and raises the second;
    their sum has an interior optimum in `c`. The car's fields are reached as
    `"car.c"`, `"car.ks"`, ...
    """

    car: QuarterCar

    state_names = ("x1", "x1_dot", "x2", "x2_dot", "cost")

    def vector_field(self, t, y):
        dy = self.car.vector_field(t, y[:4])
        rate = (dy[1] / GRAVITY) ** 2 + ((y[0] - y[2]) / TRAVEL_SCALE) ** 2
        return jnp.concatenate([dy, rate[None]])

    def initial_state(self):
        return jnp.concatenate([self.car.initial_state(), jnp.zeros(1)])


def ride_problem(
    c: float = 600.0, t1: float = 10.0, height: float = 0.2, spread: float = 1.0
) -> Problem:
    """The design study's problem: Table 2's quarter car over a step of `height`,
    ks and ku uniform with `spread` times Table 2's half-widths (40, 200), saved
    at `0` and `t1` only (the cost is the final state)."""
    return Problem(
        RideCost(QuarterCar(road=StepRoad(height=height), c=c)),
        {
            "car.ks": Uniform(400.0 - 40.0 * spread, 400.0 + 40.0 * spread),
            "car.ku": Uniform(2000.0 - 200.0 * spread, 2000.0 + 200.0 * spread),
        },
        jnp.asarray([0.0, t1]),
    )


def ride_statistics(
    problem: Problem, order: int = 3
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """`E[J]` and `Std[J]` of the ride cost `J = I(T) / T`, by gPC of `order`."""
    pc = gpc(problem, order=order)
    t1 = problem.ts[-1] - problem.ts[0]
    return pc.mean[-1, 4] / t1, pc.std[-1, 4] / t1


def robust_objective(
    c: Float[ArrayLike, ""], problem: Problem, lam: float, order: int = 3
) -> Float[Array, ""]:
    """`E[J] + lam * Std[J]` at damping `c` (`lam = 0`: the mean cost)."""
    mean, std = ride_statistics(with_design(problem, {"car.c": c}), order)
    return mean + lam * std


def nominal_objective(c: Float[ArrayLike, ""], problem: Problem) -> Float[Array, ""]:
    """`J` of the deterministic design: every uncertain input at its mean."""
    nominal = with_design(problem, {"car.c": c})
    means = jnp.stack([d.mean for d in problem.distributions])[None]
    ys = solve_ensemble(nominal, means)[0]
    return ys[-1, 4] / (problem.ts[-1] - problem.ts[0])


def minimise(fun, c0: float, *, steps: int = 60, learning_rate: float = 0.05):
    """Minimise `fun(c)` over `c > 0` with Adam on `log(c / c0)`.

    **Returns:** the path `[(c, fun(c), dfun/dc), ...]`, one entry per step; the
    last entry is the optimiser's final point.
    """
    import optax

    value_and_grad = jax.value_and_grad(lambda s: fun(c0 * jnp.exp(s)))
    opt = optax.adam(learning_rate)
    s = jnp.zeros(())
    state = opt.init(s)
    path = []
    for _ in range(steps):
        value, g = value_and_grad(s)
        c = float(c0 * jnp.exp(s))
        path.append((c, float(value), float(g) / c))
        updates, state = opt.update(g, state)
        s = optax.apply_updates(s, updates)
    return path


def design_quarter_car(
    out: str | pathlib.Path,
    *,
    lam: float = 3.0,
    spread: float = 1.0,
    steps: int = 60,
    n_mc: int = 2000,
) -> str:
    """The robust-damping study; writes `report.md` and `design.png` into `out`.

    **Arguments:**

    - `out`: output folder.
    - `lam`: the weight of `Std[J]` in the robust objective.
    - `spread`: ks and ku half-widths as a multiple of Table 2's (40, 200).
    - `steps`: Adam steps of each optimisation.
    - `n_mc`: Monte Carlo samples that check the robust optimum's statistics.

    **Returns:** the report's text.
    """
    out = start_study(out)

    problem = ride_problem(spread=spread)
    c0 = 600.0
    start = time.perf_counter()
    log("design: deterministic optimum (uncertain inputs at their means) ...")
    det_path = minimise(
        lambda c: nominal_objective(c, problem), c0, steps=steps, learning_rate=0.05
    )
    log(f"design: robust optimum (E[J] + {lam:g} Std[J], gPC P=3) ...")
    rob_path = minimise(
        lambda c: robust_objective(c, problem, lam), c0, steps=steps, learning_rate=0.05
    )
    seconds = time.perf_counter() - start
    log("design: objective on a grid of c ...")
    grid = np.geomspace(50.0, 2000.0, 41)
    det_curve = np.array([float(nominal_objective(c, problem)) for c in grid])
    rob_curve = np.array([float(robust_objective(c, problem, lam)) for c in grid])
    mean_curve = np.array([float(robust_objective(c, problem, 0.0)) for c in grid])
    c_det, c_rob = det_path[-1][0], rob_path[-1][0]

    log(f"design: Monte Carlo check ({n_mc} samples) at both optima ...")
    rows = []
    for label, c in (("deterministic", c_det), ("robust", c_rob)):
        q = with_design(problem, {"car.c": c})
        mean, std = ride_statistics(q)
        mc = monte_carlo(q, n=n_mc, sampler="lhs", key=jax.random.key(0))
        t1 = float(problem.ts[-1] - problem.ts[0])
        rows.append(
            (
                label,
                c,
                float(nominal_objective(c, problem)),
                float(mean),
                float(std),
                float(mean + lam * std),
                float(mc.mean[-1, 4]) / t1,
                float(mc.std[-1, 4]) / t1,
            )
        )
    figure = _figure(
        grid, det_curve, mean_curve, rob_curve, det_path, rob_path, lam, out
    )
    lines = [
        "# Robust damping for the quarter car",
        "",
        "Ride cost `J = (1/T) int_0^T (x1''/g)^2 + ((x1 - x2)/0.1 m)^2 dt` "
        "(comfort plus rattle space), integrated as a fifth state; step of 0.2 m, "
        f"T = 10 s. Uncertain: ks ~ U(400 +- {40 * spread:g}), ku ~ U(2000 +- "
        f"{200 * spread:g}) ({spread:g}x Table 2's half-widths). Design variable: "
        "the damping c. Deterministic design: minimise J with ks, ku at their "
        f"means. Robust design: minimise E[J] + {lam:g} Std[J], E and Std from "
        "gPC P = 3 (ECM, 10 solves per evaluation). Both by Adam on log(c/600), "
        f"learning rate 0.05, {steps} steps, gradients by `jax.grad` through the "
        f"solver ({seconds:.1f} s for both optimisations, compilation included).",
        "",
        "| design | c [N s/m] | J nominal | E[J] (gPC) | Std[J] (gPC) | "
        f"E + {lam:g} Std | E[J] (MC {n_mc}) | Std[J] (MC {n_mc}) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r[0]} | {r[1]:.1f} | {r[2]:.5f} | {r[3]:.5f} | {r[4]:.5f} | "
        f"{r[5]:.5f} | {r[6]:.5f} | {r[7]:.5f} |"
        for r in rows
    ]
    grid_best = grid[int(np.argmin(rob_curve))], grid[int(np.argmin(det_curve))]
    lines += [
        "",
        f"Final gradients: dJ/dc = {det_path[-1][2]:.3g} (deterministic), "
        f"d(E + {lam:g} Std)/dc = {rob_path[-1][2]:.3g} (robust). "
        f"Best point of the 41-point grid: c = {grid_best[1]:.0f} (deterministic), "
        f"{grid_best[0]:.0f} (robust). The robust optimum is "
        f"{(c_rob - c_det) / c_det:+.1%} from the deterministic one.",
        "",
    ]
    if figure:
        lines.append(f"![{figure}]({figure})")
    report = "\n".join(lines) + "\n"
    (out / "report.md").write_text(report)
    return report


def _figure(grid, det, mean, rob, det_path, rob_path, lam, out) -> str | None:
    plt = pyplot()
    if plt is None:
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(grid, det, color="C0", label="J, inputs at their means")
    ax.plot(grid, mean, color="C2", ls=":", label="E[J]")
    ax.plot(grid, rob, color="C1", label=f"E[J] + {lam:g} Std[J]")
    for path, color in ((det_path, "C0"), (rob_path, "C1")):
        cs, vs = np.array([p[0] for p in path]), np.array([p[1] for p in path])
        ax.plot(cs, vs, "o-", ms=3, lw=0.8, color=color, alpha=0.6)
        ax.plot(cs[-1:], vs[-1:], "*", ms=14, color=color, mec="k")
    ax.set_xscale("log")
    ax.set_xlabel("damping c [N s/m]")
    ax.set_ylabel("ride cost")
    ax.set_title("Quarter car: deterministic vs robust damping (Adam paths)")
    ax.legend()
    return save_figure(fig, out / "design.png", 120)
