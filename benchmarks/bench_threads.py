"""Monte Carlo's chunks from several threads against one after the other.

XLA's CPU backend runs a chunk's stacked solve on one core (its kernels are
too small to split), and runs programs called from several Python threads at
the same time, so `monte_carlo` solves its chunks from as many threads as the
process has cores (`threads`). For each quarter-car case, warm (best of
`--repeats`, the calls taken in turn): SMC with 2000 random samples (four
chunks of 512) with `threads=1` and by default, their moments compared bit
for bit, and adaptive MEgPC P=3 beside both.

    .venv/bin/python benchmarks/bench_threads.py [--repeats N] [variant/road/inputs ...]
"""

import argparse

import jax
import numpy as np
from _common import best_of_each, table

jax.config.update("jax_enable_x64", True)

import vehpc as vp  # noqa: E402
from vehpc.studies import quarter_car_problem  # noqa: E402

CASES = ["table2/step/uniform", "table2/sine/normal", "stiff/step/normal"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("cases", nargs="*", default=CASES)
    args = parser.parse_args()
    rows = []
    for case in args.cases:
        variant, road, inputs = case.split("/")
        problem = quarter_car_problem(road, inputs, variant)

        def smc(threads, p=problem):
            mc = vp.monte_carlo(p, n=2000, key=jax.random.key(0), threads=threads)
            return jax.block_until_ready(mc.std)

        same = np.array_equal(smc(1), smc(None))
        best = best_of_each(
            {
                "one": lambda: smc(1),
                "all": lambda: smc(None),
                "megpc": lambda p=problem: jax.block_until_ready(
                    vp.megpc(p, 3, vp.AdaptiveSplitting()).std
                ),
            },
            args.repeats,
        )
        one, every, me = best["one"], best["all"], best["megpc"]
        rows.append(
            [case, one * 1e3, every * 1e3, one / every, same, me * 1e3]
            + [me / one, me / every]
        )
    heads = ["case", "SMC threads=1 ms", "SMC default ms", "1 / default"]
    heads += ["same bits", "MEgPC ms", "MEgPC / SMC threads=1", "MEgPC / SMC"]
    print(f"threads by default: {vp._misc.cores()}")
    print(table(heads, rows))


if __name__ == "__main__":
    main()
