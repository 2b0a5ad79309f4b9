"""The robust-damping design study, as `vehpc design quarter-car`.

It picks the quarter car's damping `c` that minimises `E[J] + lambda * Std[J]`
for a ride cost `J` (see `RideCost`), with `E` and `Std` from gPC and their
gradient from `jax.grad` through the solver (`vehpc.with_design` sets `c`).
"""

import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .. import (
    AbstractModel,
    Problem,
    Uniform,
    gpc,
    monte_carlo,
    solve_ensemble,
    with_design,
)
from ..models import QuarterCar, StepRoad
from ._report import (
    Report,
    finish_report,
    log,
    pyplot,
    save_figure,
    start_study,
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
        # optax's bias correction raises a float to its int32 step count, an
        # implicit promotion that strict dtype promotion refuses.
        with jax.numpy_dtype_promotion("standard"):
            updates, state = opt.update(g, state)
        s = optax.apply_updates(s, updates)
    return path


def _check_row(problem: Problem, label: str, c: float, lam: float, n_mc: int):
    """One row of the results table: the design `c`'s nominal cost, its gPC
    statistics and robust objective, and their Monte Carlo check."""
    q = with_design(problem, {"car.c": c})
    mean, std = ride_statistics(q)
    mc = monte_carlo(q, n=n_mc, sampler="lhs", key=jax.random.key(0))
    t1 = float(problem.ts[-1] - problem.ts[0])
    return (
        label,
        c,
        float(nominal_objective(c, problem)),
        float(mean),
        float(std),
        float(mean + lam * std),
        float(mc.mean[-1, 4]) / t1,
        float(mc.std[-1, 4]) / t1,
    )


def design_quarter_car(
    out: str | pathlib.Path,
    *,
    lam: float = 3.0,
    spread: float = 1.0,
    steps: int = 60,
    n_mc: int = 2000,
) -> Report:
    """The robust-damping study; writes `report.md` and `design.png` into `out`.

    **Arguments:**

    - `out`: output folder.
    - `lam`: the weight of `Std[J]` in the robust objective.
    - `spread`: ks and ku half-widths as a multiple of Table 2's (40, 200).
    - `steps`: Adam steps of each optimisation.
    - `n_mc`: Monte Carlo samples that check the robust optimum's statistics.

    **Returns:** the `Report`.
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
    optima = (("deterministic", c_det), ("robust", c_rob))

    log(f"design: Monte Carlo check ({n_mc} samples) at both optima ...")
    rows = [_check_row(problem, label, c, lam, n_mc) for label, c in optima]
    figure = _figure(
        grid, det_curve, mean_curve, rob_curve, det_path, rob_path, lam, out
    )
    table = [
        "| design | c [N s/m] | J nominal | E[J] (gPC) | Std[J] (gPC) | "
        f"E + {lam:g} Std | E[J] (MC {n_mc}) | Std[J] (MC {n_mc}) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    table += [
        f"| {r[0]} | {r[1]:.1f} | {r[2]:.5f} | {r[3]:.5f} | {r[4]:.5f} | "
        f"{r[5]:.5f} | {r[6]:.5f} | {r[7]:.5f} |"
        for r in rows
    ]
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
        *table,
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
    figures = [] if figure is None else [figure]
    return finish_report(out, lines, "\n".join(table), figures)


def _figure(grid, det, mean, rob, det_path, rob_path, lam, out) -> pathlib.Path | None:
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
