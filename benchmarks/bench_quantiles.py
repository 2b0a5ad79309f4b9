"""Quantiles of the quarter car's x1 at t = 5 s (Table 2, step road, uniform
and normal inputs) from gPC and adaptive MEgPC surrogates (10^5 scrambled
Sobol points each) against 10^6 Monte Carlo solves (random sampling, a
streamed histogram of 1000 bins at t = 5 s over 1.2x the surrogate's 1-99%
range: exact to a bin width, 1.2e-3 of that range).

    .venv/bin/python benchmarks/bench_quantiles.py [--mc N]
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from _common import table  # noqa: E402

import vehpc as vp  # noqa: E402
from vehpc.studies import quarter_car_problem  # noqa: E402

LEVELS = np.array([0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99])
# The histogram's bins over 1.2x the 1-99% range: a bin is 1.2e-3 of it.
BINS = 1000
T = 5.0


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--mc", type=int, default=1_000_000)
    args = parser.parse_args()
    rows = []
    for law in ("uniform", "normal"):
        problem = quarter_car_problem("step", law, "table2")
        k = int(np.argmin(np.abs(np.asarray(problem.ts) - T)))
        key = jax.random.key(0)
        fits = {
            "gPC P=3 (ECM)": vp.gpc(problem, 3),
            "gPC P=6 (ECM)": vp.gpc(problem, 6),
            "MEgPC P=3 adaptive": vp.megpc(
                problem, 3, vp.AdaptiveSplitting(theta1=1e-3, alpha=0.5)
            ),
        }
        bands = {
            name: np.asarray(fit.quantile(LEVELS, key=key))[:, k, 0]
            for name, fit in fits.items()
        }
        ref = bands["MEgPC P=3 adaptive"]
        spread = ref[-1] - ref[0]
        lo, hi = ref[0] - 0.1 * spread, ref[-1] + 0.1 * spread
        edges = jnp.linspace(lo, hi, BINS + 1)[None]
        t0 = time.perf_counter()
        mc = vp.monte_carlo(
            problem,
            args.mc,
            key=jax.random.key(1),
            # x1's edges for every state (only x1's quantiles are read).
            histogram=(jnp.asarray([problem.ts[k]]), jnp.repeat(edges, 4, axis=0)),
        )
        seconds = time.perf_counter() - t0
        reference = np.array([float(mc.histogram.quantile(q)[0, 0]) for q in LEVELS])
        for name, values in bands.items():
            rel = np.abs(values / reference - 1)
            rows.append([law, name, *values, rel.max()])
        rows.append([law, f"Monte Carlo {args.mc} ({seconds:.0f} s)", *reference, 0.0])
    headers = ["inputs", "method"] + [f"q{q:g}" for q in LEVELS]
    headers += ["max rel diff to MC"]
    print(f"x1 at t = {T:g} s, {jax.devices()[0].platform}, float64")
    print()
    print(table(headers, rows))


if __name__ == "__main__":
    main()
