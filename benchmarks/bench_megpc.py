"""Adaptive MEgPC of the quarter car: its cost and accuracy beside gPC and SMC.

Table 2's quarter car (ks ~ U(360, 440), ku ~ U(1800, 2200), or the normal
variant), step and sine roads, 501 output times on [0, 10] s, rtol 1e-6, atol
1e-9. In one run, warm (best of `--repeats` after a compiling call):

- gPC P=3 (ECM, 10 nodes), SMC (2000 random samples), adaptive MEgPC P=3
  (theta1 = 1e-3, alpha = 0.5, theta2 = 0.5) with children re-solved (default)
  or projected (eqs 25-27), and a fixed partition with the adaptive run's final
  elements;
- the largest error of std(x1) over 0-10 s against a tensor Gauss expansion of
  order 11, relative to its peak;
- MEgPC's time against `element_batch` (elements per compiled solve), the
  measurement behind its default.

    python benchmarks/bench_megpc.py [--quick] [--repeats N]
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _common import best_of, table  # noqa: E402

import vehpc as vp  # noqa: E402
from vehpc._reproduce import quarter_car_problem  # noqa: E402

KEY = jax.random.key(0)
SPLIT = {"theta1": 1e-3, "alpha": 0.5, "theta2": 0.5}


def _error(result, ref):
    std, ref = np.asarray(result.std[:, 0]), np.asarray(ref.std[:, 0])
    return float(np.max(np.abs(std - ref)) / np.max(ref))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="uniform inputs only")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    laws = ("uniform",) if args.quick else ("uniform", "normal")
    rows, batch_rows = [], []
    for road in ("step", "sine"):
        for law in laws:
            problem = quarter_car_problem(road, law)
            ref = vp.gpc(problem, 11, nodes="gauss")

            runs = {
                "gPC P=3": lambda p=problem: vp.gpc(p, 3),
                "SMC 2000": lambda p=problem: vp.monte_carlo(p, 2000, key=KEY),
                "MEgPC resolve": lambda p=problem: vp.megpc(p, 3, **SPLIT),
                "MEgPC project": lambda p=problem: vp.megpc(
                    p, 3, **SPLIT, restart="project"
                ),
            }
            adaptive = runs["MEgPC resolve"]()
            runs["fixed, same elements"] = lambda p=problem, e=adaptive.elements: (
                vp.megpc(p, 3, elements=e)
            )
            seconds, errors = {}, {}
            for name, fn in runs.items():
                seconds[name] = best_of(
                    lambda fn=fn: jax.block_until_ready(fn().std), args.repeats
                )
                errors[name] = _error(fn(), ref)
            base = seconds["gPC P=3"]
            for name in runs:
                rows.append(
                    [
                        road,
                        law,
                        name,
                        seconds[name],
                        seconds[name] / base,
                        errors[name],
                        len(adaptive.elements) if "MEgPC" in name else "",
                    ]
                )
            if law == "uniform":
                for batch in (4, 8, 16, 32):
                    t = best_of(
                        lambda b=batch, p=problem: jax.block_until_ready(
                            vp.megpc(p, 3, **SPLIT, element_batch=b).std
                        ),
                        args.repeats,
                    )
                    batch_rows.append([road, batch, t])
    print("## Adaptive MEgPC against gPC and SMC (warm seconds)\n")
    print(
        table(
            ["road", "inputs", "method", "s", "/ gPC", "max err std(x1)", "elements"],
            rows,
        )
    )
    print("\n## MEgPC (re-solved children) against element_batch\n")
    print(table(["road", "element_batch", "s"], batch_rows))


if __name__ == "__main__":
    main()
