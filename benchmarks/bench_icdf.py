"""Inverse-CDF throughput of the Gamma and Beta laws against scipy's ppf.

Every Monte Carlo or Latin hypercube sample of a Gamma or Beta input goes
through `icdf`. Best of 7 calls on 10^4 uniform points, warm (compiled), each
vehpc call timed in turns with scipy's on the same points.

    .venv/bin/python benchmarks/bench_icdf.py
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats as st

jax.config.update("jax_enable_x64", True)

import vehpc as vp  # noqa: E402

N = 10_000
CASES = [
    ("Gamma(2.5, 1)", vp.Gamma(2.5, 1.0), st.gamma(2.5)),
    ("Gamma(10, 1)", vp.Gamma(10.0, 1.0), st.gamma(10.0)),
    ("Gamma(0.3, 1)", vp.Gamma(0.3, 1.0), st.gamma(0.3)),
    ("Beta(2, 5)", vp.Beta(2.0, 5.0), st.beta(2.0, 5.0)),
    ("Beta(20, 30)", vp.Beta(20.0, 30.0), st.beta(20.0, 30.0)),
    ("Beta(0.5, 0.5)", vp.Beta(0.5, 0.5), st.beta(0.5, 0.5)),
]


def main(rounds: int = 7) -> None:
    u = np.random.default_rng(0).uniform(size=N)
    uj = jnp.asarray(u)
    print(f"icdf of {N} points, best of {rounds} (warm)")
    print("| law | vehpc | scipy ppf | ratio | max rel. diff |\n|---|---|---|---|---|")
    for name, law, ref in CASES:
        x = np.asarray(law.icdf(uj))  # compile
        best_v = best_s = np.inf
        for _ in range(rounds):
            t = time.perf_counter()
            law.icdf(uj).block_until_ready()
            best_v = min(best_v, time.perf_counter() - t)
            t = time.perf_counter()
            expect = ref.ppf(u)
            best_s = min(best_s, time.perf_counter() - t)
        diff = np.max(np.abs(x / expect - 1.0))
        print(
            f"| {name} | {best_v * 1e3:.1f} ms | {best_s * 1e3:.1f} ms | "
            f"{best_v / best_s:.2f}x | {diff:.1e} |"
        )


if __name__ == "__main__":
    main()
