"""The ride-comfort study, as `vehpc ride half-car`: ISO 2631-1's weighted RMS
body acceleration `a_w` of a half car on a random ISO 8608 road, by Monte
Carlo and by gPC, side by side.

The car is `HalfCar`'s default (600 kg, 800 kg m^2, 1.2 m and 1.4 m to the
axles) at 20 m/s on a class C road of 100 m (its period: 5 s), expanded in its
first `n_terms` Fourier modes (two standard normal inputs each; 20 by default,
up to 4.2 Hz at this speed). Five vehicle parameters are uniform: the mass
`m` within 10%, the spring rates `ksf`, `ksr` within 10%, the damping `cf`,
`cr` within 15%. The solve runs two road periods from rest at 100 Hz and
`a_w` is weighted over the second (whole periods of every mode, long after
the start's transient). gPC fits `a_w` itself (`gpc(..., qoi=...)`) by least
squares on a total-degree-2 basis without interactions (`Hyperbolic(2,
max_interaction=1)`), two points a term; Monte Carlo streams it (`qoi=`).
"""

import pathlib

import jax
import jax.numpy as jnp

from .. import Hyperbolic, Problem, Regression, Uniform, gpc, monte_carlo
from ..models import HalfCar, ISO8608Road
from ..qoi import WeightedRMS
from ._report import Report, finish_report, log, start_study, timed

SPEED = 20.0  # m/s
LENGTH = 100.0  # m: the road's period


def half_car_ride_problem(n_terms: int = 20, road_class: str = "C") -> Problem:
    """The study's half car on its random road, with its uncertain inputs (five
    vehicle parameters, then the road's `2 n_terms`)."""
    road = ISO8608Road(road_class, n_terms, SPEED, length=LENGTH)
    car = HalfCar(road=road)
    laws = {
        "m": Uniform(540.0, 660.0),
        "ksf": Uniform(16.2e3, 19.8e3),
        "ksr": Uniform(18e3, 22e3),
        "cf": Uniform(1275.0, 1725.0),
        "cr": Uniform(1275.0, 1725.0),
        **road.uncertain(),
    }
    period = LENGTH / SPEED
    return Problem(car, laws, jnp.arange(0.0, 2 * period, 0.01))


def half_car_ride_qoi() -> WeightedRMS:
    """`a_w` of the body's heave acceleration over the second road period."""
    return WeightedRMS(HalfCar.body_acceleration, start=LENGTH / SPEED)


def ride_comfort(
    out: str | pathlib.Path, n_mc: int = 2000, *, n_terms: int = 20
) -> Report:
    """Run the ride-comfort study and write `report.md` into `out`.

    **Arguments:** `n_mc` Monte Carlo runs; `n_terms` road modes.
    """
    out = start_study(out)
    problem, qoi = half_car_ride_problem(n_terms), half_car_ride_qoi()
    road = problem.model.road
    log(f"Ride comfort: half car, class C road, {problem.dim} inputs")
    log(f"Monte Carlo ({n_mc} runs)")
    mc, mc_time, _ = timed(
        lambda: monte_carlo(problem, n_mc, key=jax.random.key(0), qoi=qoi), 0
    )
    log("gPC (total degree 2, no interactions, least squares)")
    basis = Hyperbolic(2, max_interaction=1)
    pc, pc_time, _ = timed(
        lambda: gpc(problem, basis, nodes=Regression(), qoi=qoi, key=jax.random.key(1)),
        0,
    )
    rows = [
        ("Monte Carlo", n_mc, mc, mc_time),
        (f"gPC ({pc.basis.n_terms} terms)", pc.nodes.shape[0], pc, pc_time),
    ]
    mean_mc, std_mc = float(mc.mean[0, 0]), float(mc.std[0, 0])
    lines = [
        "# Ride comfort on a random road",
        "",
        (__doc__ or "").split("\n\n", 1)[1].strip(),
        "",
        f"The road's {n_terms} modes hold {road.variance_captured():.3f} of the "
        f"variance of ISO 8608's band; Monte Carlo's standard error of the mean "
        f"is {float(mc.sem[0, 0]) / mean_mc:.2%}.",
        "",
        "## Weighted RMS body acceleration a_w (ISO 2631-1)",
        "",
        "| method | runs | mean a_w [m/s^2] | std a_w | mean / MC | std / MC "
        "| wall [s], compiles included |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, runs, result, seconds in rows:
        mean, std = float(result.mean[0, 0]), float(result.std[0, 0])
        lines.append(
            f"| {name} | {runs} | {mean:.5f} | {std:.5f} | {mean / mean_mc:.4f} "
            f"| {std / std_mc:.4f} | {seconds:.2f} |"
        )
    tables = "\n".join(lines[-(len(rows) + 4) :])
    return finish_report(out, [*lines, ""], tables, [])
