"""What dependent inputs cost: Monte Carlo (2000 LHS samples) and gPC P=3 on
the quarter car with ks, ku independent and under a Gaussian copula (normal-
score correlation 0.5), side by side in one run, warm, best of `--repeats`
calls taken in turns.

    .venv/bin/python benchmarks/bench_dependence.py [--repeats N]
"""

import argparse
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

from _common import table  # noqa: E402

import vehpc as vp  # noqa: E402
from vehpc.studies import quarter_car_problem  # noqa: E402

KEY = jax.random.key(0)


def _best(fns, repeats):
    """Best wall time of each of `fns`, called in turns (warm)."""
    for fn in fns:
        jax.block_until_ready(fn().std)
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            jax.block_until_ready(fn().std)
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    rows = []
    for road in ("step", "sine"):
        for inputs in ("uniform", "normal"):
            free = quarter_car_problem(road, inputs, "table2")
            r = jnp.asarray([[1.0, 0.5], [0.5, 1.0]])
            tied = vp.Problem(
                free.model,
                free.uncertain,
                free.ts,
                free.integrator,
                dependence=vp.GaussianCopula(r),
            )
            fns = [
                lambda p=free: vp.monte_carlo(p, 2000, sampler="lhs", key=KEY),
                lambda p=tied: vp.monte_carlo(p, 2000, sampler="lhs", key=KEY),
                lambda p=free: vp.gpc(p, 3),
                lambda p=tied: vp.gpc(p, 3),
            ]
            mc, mc_tied, pc, pc_tied = _best(fns, args.repeats)
            rows.append(
                [road, inputs, mc, mc_tied, mc_tied / mc, pc, pc_tied, pc_tied / pc]
            )
    headers = ["road", "inputs", "MC s", "MC copula s", "ratio"]
    headers += ["gPC s", "gPC copula s", "ratio"]
    print(f"Warm seconds, best of {args.repeats}, {jax.devices()[0].platform}")
    print(table(headers, rows))


if __name__ == "__main__":
    main()
