"""The rollover study, as `vehpc reliability rollover`: the probability that a
lane change lifts a wheel, `P(max_t |LTR(t)| >= 1)`, by FORM, importance
sampling at FORM's design point, subset simulation and sampling a gPC
surrogate, against direct Monte Carlo on the model.

The vehicle is eqs 43-45's roll/yaw model (`RollYawVehicle`) on a level road,
with a passenger car's tyres and mass distribution in place of Table 5's
(whose cornering stiffnesses give lateral accelerations of a few 1e-3 g): 80
kN/rad front and rear, the CG 1.2 m behind the front axle and 1.4 m ahead of
the rear, `Izz` 3500 kg m^2, CG height 0.7 m above the roll axis. It drives a
single sine of steering (`LaneChange`, 0.044 rad at the road wheels over 2.5
s from t = 0.5 s) at 25 m/s. Six inputs are uncertain: `h ~ N(0.7, 0.05)` m,
`V ~ N(25, 1)` m/s, `kf, kr ~ U(26e3, 34e3)` N m/rad (Table 6's range),
`Cf, Cr ~ N(80e3, 6e3)` N/rad; the nominal car peaks at LTR 0.6 and about 2
lane changes in 1000 lift a wheel.
"""

import pathlib
import time

import jax
import jax.numpy as jnp
import jax.scipy.special as jsp
import numpy as np

from .. import (
    Event,
    Normal,
    Problem,
    Uniform,
    form,
    gpc,
    importance_sampling,
    monte_carlo_probability,
    reliability_index,
    solve_ensemble,
    subset_simulation,
)
from .._model import substitute
from ..models import LaneChange, RollYawVehicle
from ..qoi import Peak
from ..terrain import FlatTerrain
from ._report import Report, draw_figures, finish_report, log, save_figure, start_study

LTR = RollYawVehicle.load_transfer_ratio


def rollover_problem() -> Problem:
    """The lane change of the module's docstring, 0 to 6 s in 301 outputs."""
    model = RollYawVehicle(
        terrain=FlatTerrain(),
        steering=LaneChange(amplitude=0.044, start=0.5, duration=2.5),
        V=25.0,
        Cf=80e3,
        Cr=80e3,
        lf=1.2,
        lr=1.4,
        h=0.7,
        Izz=3500.0,
    )
    uncertain = {
        "h": Normal(0.7, 0.05),
        "V": Normal(25.0, 1.0),
        "kf": Uniform(26e3, 34e3),
        "kr": Uniform(26e3, 34e3),
        "Cf": Normal(80e3, 6e3),
        "Cr": Normal(80e3, 6e3),
    }
    return Problem(model, uncertain, jnp.linspace(0.0, 6.0, 301))


def rollover_event(problem: Problem | None = None) -> Event:
    """`max_t |LTR(t)| > 1` on `problem` (`rollover_problem()` by default)."""
    problem = rollover_problem() if problem is None else problem
    return Event(problem, Peak(LTR, absolute=True), 1.0)


def _timed(fn):
    t0 = time.perf_counter()
    result = jax.block_until_ready(fn())
    return result, time.perf_counter() - t0


def _run(n_mc: int, n_subset: int, n_importance: int, n_surrogate: int, order: int):
    event = rollover_event()
    key = jax.random.key(0)
    keys = jax.random.split(key, 4)
    rows = {}
    log("  FORM (improved HL-RF, gradients through the solve) ...")
    f, seconds = _timed(lambda: form(event, tol=1e-6))
    rows["FORM"] = (float(f.probability), None, f.evaluations, seconds)
    log(f"  importance sampling at the design point ({n_importance} solves) ...")
    r, seconds = _timed(
        lambda: importance_sampling(event, f, key=keys[0], n=n_importance)
    )
    rows["importance sampling"] = (r.probability, r.cov, r.evaluations, seconds)
    log(f"  subset simulation ({n_subset} a level) ...")
    r, seconds = _timed(lambda: subset_simulation(event, key=keys[1], n=n_subset))
    rows["subset simulation"] = (r.probability, r.cov, r.evaluations, seconds)
    log(f"  gPC P={order} (ECM) and {n_surrogate} surrogate samples (Sobol) ...")
    pc, fit = _timed(lambda: gpc(event.problem, order))
    r, sampled = _timed(
        lambda: monte_carlo_probability(
            event.with_surrogate(pc), key=keys[2], n=n_surrogate, sampler="sobol"
        )
    )
    rows[f"gPC P={order} surrogate"] = (
        r.probability,
        r.cov,
        int(pc.nodes.shape[0]),
        fit + sampled,
    )
    log(f"  Monte Carlo ({n_mc} solves) ...")
    r, seconds = _timed(lambda: monte_carlo_probability(event, key=keys[3], n=n_mc))
    rows["Monte Carlo"] = (r.probability, r.cov, r.evaluations, seconds)
    return event, f, rows


def _table(rows: dict) -> str:
    reference, ref_cov, _, ref_seconds = rows["Monte Carlo"]
    lines = [
        "## P(max |LTR| >= 1) by each method",
        "",
        "c.o.v.: the estimator's own (Monte Carlo, importance sampling: sample "
        "c.o.v.; subset simulation: Au & Beck's; the surrogate's: of its sampling "
        "only, not of the surrogate's error); solves: of the true model (FORM: "
        "each with its gradient); seconds: wall time on this machine, compiles "
        "included.",
        "",
        "| method | P | c.o.v. | P / Monte Carlo | solves | seconds |",
        "|---|---|---|---|---|---|",
    ]
    for name, (p, cov, solves, seconds) in rows.items():
        cov_text = "-" if cov is None else f"{cov:.3f}"
        ratio = p / reference if reference > 0 else float("nan")
        lines.append(
            f"| {name} | {p:.3e} | {cov_text} | {ratio:.3f} | {solves} | "
            f"{seconds:.1f} |"
        )
    return "\n".join(lines)


def _ltr_series(event: Event, u: np.ndarray) -> np.ndarray:
    """LTR over time of the true model at the standard normal point `u`."""
    problem = event.problem
    columns = tuple(event.inputs(jnp.asarray(u[None])).values())
    ys = solve_ensemble(problem, columns)[0]
    member = substitute(problem.model, problem.names, [c[0] for c in columns])
    return np.asarray(jax.vmap(lambda t, y: LTR(member, t, y))(problem.ts, ys))


def _figures(plt, event: Event, f, out: pathlib.Path) -> list[pathlib.Path]:
    ts = np.asarray(event.problem.ts)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for label, u in (
        ("nominal (u = 0)", np.zeros(event.dim)),
        ("FORM design point", np.asarray(f.design_point)),
    ):
        ax.plot(ts, _ltr_series(event, u), label=label)
    for level in (-1.0, 1.0):
        ax.axhline(level, color="k", lw=0.8, ls=":")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("LTR")
    ax.set_title("Load transfer ratio in the lane change")
    ax.legend()
    names = [save_figure(fig, out / "ltr_design_point.png", 120)]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(event.names, np.asarray(f.alpha) ** 2)
    ax.set_ylabel("alpha_i^2")
    ax.set_title("FORM importance factors")
    names.append(save_figure(fig, out / "form_importance.png", 120))
    return names


def rollover_probability(
    out: str | pathlib.Path,
    n_mc: int = 1_000_000,
    *,
    n_subset: int = 1000,
    n_importance: int = 4000,
    n_surrogate: int = 2**17,
    order: int = 3,
) -> Report:
    """Run the rollover study and write `report.md` and its figures into `out`.

    **Arguments:** `n_mc` direct Monte Carlo solves (the reference); `n_subset`
    points a level of subset simulation; `n_importance` importance samples;
    `n_surrogate` Sobol points on the gPC surrogate of order `order`.
    """
    out = start_study(out)
    log("Rollover probability of the roll/yaw vehicle in a lane change")
    event, f, rows = _run(n_mc, n_subset, n_importance, n_surrogate, order)
    tables = _table(rows)
    design = ", ".join(f"{k} = {float(v):.4g}" for k, v in f.inputs.items())
    lines = [
        "# Rollover probability in a lane change",
        "",
        (__doc__ or "").split("\n\n", 1)[1].strip(),
        "",
        f"FORM: beta = {float(f.beta):.4f} after {f.iterations} iterations; "
        f"design point {design}.",
        "",
        tables,
        "",
    ]
    figures = draw_figures(_figures, event, f, out)
    return finish_report(out, lines, tables, figures)


# The reliability target of the design study, and Table 6's half-width of the
# roll stiffnesses around their design value.
TARGET = 1e-3
HALF_WIDTH = 4e3


def rollover_at(k: float) -> Event:
    """The rollover event with both roll stiffnesses uniform on `[k - 4e3, k +
    4e3]` N m/rad (Table 6's half-width around the design value `k`)."""
    problem = rollover_problem()
    laws = dict(problem.uncertain)
    for name in ("kf", "kr"):
        laws[name] = Uniform(k - HALF_WIDTH, k + HALF_WIDTH)
    return rollover_event(Problem(problem.model, laws, problem.ts))


def _beta_and_slope(k: float, start) -> tuple:
    """FORM at design `k` and `d beta / d k` from `reliability_index` (a shift
    of both stiffness laws: the gradients of their lower bounds, summed)."""
    event = rollover_at(k)
    f = form(event, start=start, tol=1e-8)
    grad = jax.grad(lambda e: reliability_index(e, f))(event)
    laws = dict(zip(event.names, grad.problem.distributions, strict=True))
    return f, float(laws["kf"].low + laws["kr"].low)


def rollover_design(
    out: str | pathlib.Path, n_mc: int = 200_000, *, k0: float = 30e3
) -> Report:
    """The reliability-based design of the roll stiffness: the softest design
    `k` (stiffer roll bars cost ride comfort) with `P(max |LTR| >= 1) <= 1e-3`
    by FORM, found by Newton's method on `beta(k) = -Phi^-1(1e-3)` with `d
    beta / d k` from `reliability_index` (one gradient of the limit state per
    step); the gradient checked against central differences of FORM, and the
    optimum's probability by `n_mc` direct solves.

    **Returns:** the `Report`; figures: beta over the iterations.
    """
    out = start_study(out)
    log("Reliability-based design of the roll stiffness")
    beta_target = float(-jsp.ndtri(TARGET))
    k, start, steps = k0, None, []
    t0 = time.perf_counter()
    for _ in range(10):
        f, slope = _beta_and_slope(k, start)
        steps.append((k, float(f.beta), float(f.probability), slope, f.evaluations))
        log(f"  k = {k:.1f}: beta = {float(f.beta):.6f}, d beta / d k = {slope:.4e}")
        if abs(float(f.beta) - beta_target) < 1e-6:
            break
        k += (beta_target - float(f.beta)) / slope
        start = f.design_point
    seconds = time.perf_counter() - t0
    h = 200.0
    moved = [
        float(form(rollover_at(k + d), start=start, tol=1e-8).beta) for d in (h, -h)
    ]
    central = (moved[0] - moved[1]) / (2 * h)
    log(f"  Monte Carlo at the optimum ({n_mc} solves) ...")
    check, mc_seconds = _timed(
        lambda: monte_carlo_probability(rollover_at(k), key=jax.random.key(7), n=n_mc)
    )
    lines = [
        "# Reliability-based design of the roll stiffness",
        "",
        "The rollover study's car (`rollover_probability`) with both roll "
        "stiffnesses uniform on [k - 4e3, k + 4e3] N m/rad around a design value "
        f"k: the softest k with P(max |LTR| >= 1) <= {TARGET:g} by FORM (beta >= "
        f"{beta_target:.4f}). beta grows with k, so the optimum is on the "
        "constraint, found by Newton's method with d beta / d k from "
        "`vehpc.reliability_index`.",
        "",
    ]
    table = [
        "## Newton steps",
        "",
        "| step | k [N m/rad] | beta | P_FORM | d beta / d k | evaluations |",
        "|---|---|---|---|---|---|",
    ]
    for i, (ki, b, p, slope, evals) in enumerate(steps):
        table.append(f"| {i} | {ki:.1f} | {b:.6f} | {p:.4e} | {slope:.5e} | {evals} |")
    table += [
        "",
        "## Checks at the optimum",
        "",
        "| check | value |",
        "|---|---|",
        f"| k | {k:.1f} N m/rad |",
        f"| d beta / d k, reliability_index | {steps[-1][3]:.6e} |",
        f"| d beta / d k, central difference of FORM (h = {h:g}) | {central:.6e} |",
        f"| P by Monte Carlo ({n_mc} solves) | {check.probability:.4e} "
        f"(c.o.v. {check.cov:.3f}) |",
        f"| seconds: Newton with FORM / Monte Carlo | {seconds:.1f} / "
        f"{mc_seconds:.1f} |",
    ]
    tables = "\n".join(table)
    figures = draw_figures(_design_figure, steps, beta_target, out)
    return finish_report(out, [*lines, tables, ""], tables, figures)


def _design_figure(plt, steps, beta_target, out: pathlib.Path):
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ks = [s[0] for s in steps]
    ax.plot(ks, [s[1] for s in steps], "o-")
    ax.axhline(beta_target, color="k", ls=":", label="target")
    ax.set_xlabel("k [N m/rad]")
    ax.set_ylabel("beta")
    ax.set_title("Newton steps on beta(k)")
    ax.legend()
    return [save_figure(fig, out / "design_steps.png", 120)]
