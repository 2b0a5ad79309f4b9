"""Failure probabilities by every method of `vehpc`'s reliability module, side
by side in one run: estimate, c.o.v., limit-state evaluations and seconds.

1. Limit states with known answers: a linear one in two standard normals at
   beta = 3 and 4 (P = Phi(-beta)), the four-branch series system (Waarts 2000,
   k = 7; reference: 10^7 direct samples in numpy, computed here) and a
   parabola `3 - u2 + 0.2 u1^2` (reference likewise). Subset simulation is
   repeated `--runs` times to compare its reported c.o.v. with its spread.
2. The rollover study (`vehpc.studies.rollover_event`): FORM, importance
   sampling, subset simulation and the gPC P=3 surrogate against `--mc`
   direct solves (default 10^6, in compiled chunks of 4096).
3. What 10^6 surrogate evaluations cost: the expansion of a scalar QoI and
   one of trajectories, warm.

    .venv/bin/python benchmarks/bench_reliability.py [--mc N] [--runs N] [--quick]
"""

import argparse
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from _common import table  # noqa: E402
from scipy.stats import norm  # noqa: E402

import vehpc as vp  # noqa: E402
from vehpc.studies import rollover_event  # noqa: E402

STANDARD = {"a": vp.Normal(0.0, 1.0), "b": vp.Normal(0.0, 1.0)}


def _four_branch(x):
    a, b = x["a"], x["b"]
    s, d = (a + b) / math.sqrt(2.0), a - b
    g = jnp.minimum(
        jnp.minimum(3 + 0.1 * d**2 - s, 3 + 0.1 * d**2 + s),
        jnp.minimum(d + 7 / math.sqrt(2.0), -d + 7 / math.sqrt(2.0)),
    )
    return -g


def _parabola(x):
    return -(3.0 - x["b"] + 0.2 * x["a"] ** 2)


def _numpy_reference(fn, n=10_000_000):
    rng = np.random.default_rng(7)
    count = 0
    for _ in range(n // 1_000_000):
        u = rng.standard_normal((1_000_000, 2))
        count += int(np.sum(np.asarray(fn({"a": u[:, 0], "b": u[:, 1]})) > 0))
    p = count / n
    return p, math.sqrt((1 - p) / (n * p))


def _timed(fn):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t0


def analytic(runs: int):
    cases = {
        "linear, beta = 3": (
            vp.Event(lambda x: (x["a"] + x["b"]) / math.sqrt(2.0), STANDARD, 3.0),
            (norm.sf(3.0), 0.0),
            None,
        ),
        "linear, beta = 4": (
            vp.Event(lambda x: (x["a"] + x["b"]) / math.sqrt(2.0), STANDARD, 4.0),
            (norm.sf(4.0), 0.0),
            None,
        ),
        "four-branch, k = 7": (
            vp.Event(_four_branch, STANDARD, 0.0),
            _numpy_reference(_four_branch),
            [0.1, 0.2],
        ),
        "parabola 3 - u2 + 0.2 u1^2": (
            vp.Event(_parabola, STANDARD, 0.0),
            _numpy_reference(_parabola),
            None,
        ),
    }
    rows, spread_rows = [], []
    for name, (event, (ref, ref_cov), start) in cases.items():
        f, seconds = _timed(lambda e=event, s=start: vp.form(e, start=s))
        p = float(f.probability)
        rows.append([name, "FORM", p, "-", p / ref, f.evaluations, seconds])
        r, seconds = _timed(
            lambda e=event, f=f: vp.importance_sampling(
                e, f, key=jax.random.key(1), n=10_000
            )
        )
        rows.append(
            [name, "IS at design point", r.probability, r.cov]
            + [r.probability / ref, r.evaluations, seconds]
        )
        r, seconds = _timed(
            lambda e=event: vp.subset_simulation(e, key=jax.random.key(2), n=1000)
        )
        rows.append(
            [name, "subset simulation", r.probability, r.cov]
            + [r.probability / ref, r.evaluations, seconds]
        )
        r, seconds = _timed(
            lambda e=event: vp.monte_carlo_probability(
                e, key=jax.random.key(3), n=1_000_000
            )
        )
        rows.append(
            [name, "Monte Carlo 10^6", r.probability, r.cov]
            + [r.probability / ref, r.evaluations, seconds]
        )
        rows.append([name, "reference", ref, ref_cov, 1.0, "-", "-"])
        sus = [
            vp.subset_simulation(event, key=jax.random.key(100 + k), n=1000)
            for k in range(runs)
        ]
        ps = np.array([s.probability for s in sus])
        covs = np.array([s.cov for s in sus])
        spread_rows.append(
            [name, runs, ps.mean() / ref, ps.std(ddof=1) / ref, np.median(covs)]
            + [np.mean(np.abs(ps / ref - 1) <= covs)]
        )
    print("## Limit states with known answers")
    print()
    headers = ["limit state", "method", "P", "c.o.v.", "P / reference"]
    print(table(headers + ["evaluations", "seconds"], rows))
    print()
    print(f"Subset simulation, n = 1000 a level, {runs} runs:")
    print()
    headers = ["limit state", "runs", "mean / reference", "spread (c.o.v.)"]
    headers += ["median reported c.o.v.", "share within 1 reported c.o.v."]
    print(table(headers, spread_rows))
    print()


def rollover(n_mc: int):
    event = rollover_event()
    rows = []
    f, seconds = _timed(lambda: vp.form(event, tol=1e-6))
    rows.append(["FORM", float(f.probability), "-", f.evaluations, seconds])
    r, seconds = _timed(
        lambda: vp.importance_sampling(event, f, key=jax.random.key(1), n=4000)
    )
    rows.append(["IS at design point", r.probability, r.cov, r.evaluations, seconds])
    r, seconds = _timed(
        lambda: vp.subset_simulation(event, key=jax.random.key(2), n=1000)
    )
    rows.append(["subset simulation", r.probability, r.cov, r.evaluations, seconds])
    pc, fit = _timed(lambda: vp.gpc(event.problem, 3))
    r, sampled = _timed(
        lambda: vp.monte_carlo_probability(
            event.with_surrogate(pc), key=jax.random.key(3), n=2**17, sampler="sobol"
        )
    )
    rows.append(
        ["gPC P=3 (84 solves) + 2^17 Sobol", r.probability, r.cov, 84, fit + sampled]
    )
    r, seconds = _timed(
        lambda: vp.monte_carlo_probability(event, key=jax.random.key(4), n=n_mc)
    )
    reference = r.probability
    rows.append([f"Monte Carlo {n_mc}", r.probability, r.cov, r.evaluations, seconds])
    for row in rows:
        row.insert(3, row[1] / reference)
    print(f"## Rollover: P(max |LTR| >= 1), FORM beta = {float(f.beta):.4f}")
    print()
    headers = ["method", "P", "c.o.v.", "P / Monte Carlo", "solves", "seconds"]
    print(table(headers, rows))
    print()
    return event


def surrogate_cost(event):
    problem = event.problem
    rows = []
    pc_q = vp.gpc(problem, 3, qoi=event.qoi)
    pc_t = vp.gpc(problem, 3)
    for name, surrogate, n in (
        ("QoI expansion", pc_q, 1_000_000),
        ("trajectory expansion (301 times x 7 states)", pc_t, 65_536),
    ):
        on = event.with_surrogate(surrogate)

        def sample(on=on, n=n):
            return vp.monte_carlo_probability(on, key=jax.random.key(5), n=n)

        _, first = _timed(sample)
        _, warm = _timed(sample)
        rows.append([name, n, first, warm, warm / n * 1e6])
    print("## Surrogate sampling, rollover event (random points, warm = second call)")
    print()
    headers = ["surrogate", "points", "first s", "warm s", "warm s per 10^6"]
    print(table(headers, rows))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--mc", type=int, default=1_000_000)
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.mc, args.runs = 20_000, 5
    print(f"{jax.devices()[0].platform}, float64")
    print()
    analytic(args.runs)
    event = rollover(args.mc)
    surrogate_cost(event)


if __name__ == "__main__":
    main()
