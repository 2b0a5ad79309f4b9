"""Inverse-CDF throughput of the Gamma and Beta laws against scipy's ppf, and
what their programs cost to compile.

Every Monte Carlo or Latin hypercube sample of a Gamma or Beta input goes
through `icdf`. Best of 7 calls on 10^4 uniform points, warm (compiled), each
vehpc call timed in turns with scipy's on the same points.

`--compile` instead times, in fresh processes without the persistent cache,
the tracing and lowering and the XLA compilation of each law's `icdf`, its
derivative in `u` (`vmap(grad)`) and `standard_icdf`, and the loops
(`while`) each program holds, then a first `monte_carlo` call (Latin
hypercube) of the quarter car with a Gamma and a Beta input. `--baseline
PATH` runs the same in processes importing vehpc from `PATH` (e.g. a `git
worktree` of an earlier commit), alternated round by round (`--rounds`, 3);
medians side by side.

    .venv/bin/python benchmarks/bench_icdf.py
    .venv/bin/python benchmarks/bench_icdf.py --compile [--baseline PATH]
"""

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats as st

jax.config.update("jax_enable_x64", True)

from _common import run_checkout, table  # noqa: E402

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


CHILD = r"""
import json, time
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import vehpc as vp
from vehpc.studies import quarter_car_problem

u = jnp.linspace(0.01, 0.99, 41)
rows = []
laws = {"Gamma(2.5, 1.5)": vp.Gamma(2.5, 1.5), "Beta(2, 3)": vp.Beta(2.0, 3.0)}
for name, law in laws.items():
    icdf = lambda u, law=law: law.icdf(u)
    programs = (
        ("icdf", icdf),
        ("d icdf / du", jax.vmap(jax.grad(icdf))),
        ("standard_icdf", lambda u, law=law: law.standard_icdf(u)),
    )
    for what, f in programs:
        t0 = time.perf_counter()
        lowered = jax.jit(f).lower(u)
        t1 = time.perf_counter()
        lowered.compile()
        t2 = time.perf_counter()
        loops = lowered.as_text().count("stablehlo.while")
        rows.append([f"{name} {what}", t1 - t0, t2 - t1, loops])
p = quarter_car_problem("step", "uniform", "table2")
inputs = {"ks": vp.Gamma(400.0, 1.0), "ku": vp.Beta(2.0, 2.0, 1800.0, 2200.0)}
p = vp.Problem(p.model, inputs, p.ts)
t0 = time.perf_counter()
jax.block_until_ready(vp.monte_carlo(p, 64, "lhs", key=jax.random.key(0)).std)
print(json.dumps([vp.__file__, rows, time.perf_counter() - t0]))
"""


def compile_times(baseline: str | None, rounds: int) -> None:
    paths = [None] if baseline is None else [None, baseline]
    runs: dict = {path: [] for path in paths}
    for _ in range(rounds):
        for path in paths:
            runs[path].append(run_checkout(CHILD, path))  # [rows, first call s]
    first = {
        path: statistics.median(first for _, first in found)
        for path, found in runs.items()
    }
    medians = {
        path: [
            [rows[0][0], *(statistics.median(r[k] for r in rows) for k in (1, 2, 3))]
            for rows in zip(*(rows for rows, _ in found), strict=True)
        ]
        for path, found in runs.items()
    }
    print(f"fresh processes, no persistent cache, medians of {rounds}")
    what = "first monte_carlo(64, 'lhs') call, Gamma and Beta inputs"
    if baseline is None:
        heads = ["program", "trace + lower s", "XLA s", "loops"]
        print(table(heads, medians[None]))
        print(f"{what}: {first[None]:.2f} s")
        return
    rows = []
    for (name, *a), (_, *b) in zip(medians[None], medians[baseline], strict=True):
        rows.append([name, b[2], a[2], b[0], a[0], b[1], a[1], b[1] / a[1]])
    heads = ["program", "loops, baseline", "loops", "trace + lower s, baseline"]
    heads += ["trace + lower s", "XLA s, baseline", "XLA s", "XLA: baseline / now"]
    print(table(heads, rows))
    print(f"{what}: baseline {first[baseline]:.2f} s, now {first[None]:.2f} s")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--baseline", help="a source folder to compare against")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    if args.compile:
        compile_times(args.baseline, args.rounds)
    else:
        main()
