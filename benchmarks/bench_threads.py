"""What a second CPU core would give Monte Carlo: XLA's CPU backend runs the
stacked solve of a chunk on one core (its kernels are too small to split), and
runs programs called from two Python threads at the same time.

For each quarter-car case, warm (best of `--repeats`, the calls taken in turn):
SMC with 2000 random samples in one call (four chunks of 512, one after the
other), the same work as two threads of 1000 samples each (two chunks each,
from other keys, the moments not merged: a timing of what a threaded
`monte_carlo` would take), and adaptive MEgPC P=3 beside both.

    .venv/bin/python benchmarks/bench_threads.py [--repeats N] [variant/road/inputs ...]
"""

import argparse
import concurrent.futures

import jax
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
    pool = concurrent.futures.ThreadPoolExecutor(2)
    rows = []
    for case in args.cases:
        variant, road, inputs = case.split("/")
        problem = quarter_car_problem(road, inputs, variant)

        def smc(n, seed, p=problem):
            mc = vp.monte_carlo(p, n=n, key=jax.random.key(seed))
            return jax.block_until_ready(mc.std)

        def threads():
            return [f.result() for f in [pool.submit(smc, 1000, s) for s in (1, 2)]]

        best = best_of_each(
            {
                "one": lambda: smc(2000, 0),
                "two": threads,
                "megpc": lambda p=problem: jax.block_until_ready(
                    vp.megpc(p, 3, vp.AdaptiveSplitting()).std
                ),
            },
            args.repeats,
        )
        one, two, me = best["one"], best["two"], best["megpc"]
        rows.append(
            [case, one * 1e3, two * 1e3, one / two, me * 1e3, me / one, me / two]
        )
    heads = ["case", "SMC 2000 ms", "2 threads x 1000 ms", "one / two"]
    heads += ["MEgPC ms", "MEgPC / SMC", "MEgPC / 2 threads"]
    print(table(heads, rows))


if __name__ == "__main__":
    main()
