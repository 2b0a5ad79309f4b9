"""The roll/yaw vehicle with ten uncertain inputs
(`vehpc.studies.many_input_problem`): sparse and dense gPC fits of a few
hundred runs against a Monte Carlo reference of 10^5 random samples, on the
std of the roll angle and of the lateral position over 0-10 s (the largest
error over the output times, relative to the reference's peak std), with the
wall time of each side by side.

    .venv/bin/python benchmarks/bench_many_inputs.py [--samples N]
"""

import argparse
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from _common import table  # noqa: E402

import vehpc as vp  # noqa: E402
from vehpc.studies import many_input_problem  # noqa: E402

PHI, Y = 3, 6


def _errors(result, reference) -> tuple[float, float]:
    ref = np.asarray(reference.std)
    got = np.asarray(result.std)
    return tuple(
        float(np.abs(got[:, j] - ref[:, j]).max() / ref[:, j].max()) for j in (PHI, Y)
    )


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=100_000)
    args = parser.parse_args()
    problem = many_input_problem()
    print(f"{problem.dim} inputs: {', '.join(problem.names)}")
    t0 = time.perf_counter()
    reference = vp.monte_carlo(
        problem, args.samples, "random", key=jax.random.key(0), chunk_size=4096
    )
    jax.block_until_ready(reference.std)
    t_ref = time.perf_counter() - t0
    ref_std = np.asarray(reference.std)
    # The std estimate's own standard error, sqrt((kurtosis - 1) / (4 n)) of it.
    kurt = np.asarray(reference.kurtosis())
    se = np.sqrt(np.maximum(kurt - 1.0, 0.0) / (4 * args.samples)) * ref_std
    ref_se = [float(se[:, j].max() / ref_std[:, j].max()) for j in (PHI, Y)]
    key = jax.random.key(1)
    fits = [
        ("least squares, order 2", 2, vp.Regression()),
        ("least squares, order 3, 1.5 x", 3, vp.Regression(oversampling=1.5)),
        ("OMP, 300 runs, order 3", 3, vp.SparseRegression(300)),
        ("OMP, 500 runs, order 3", 3, vp.SparseRegression(500)),
        ("LARS, 300 runs, order 3", 3, vp.SparseRegression(300, method="lars")),
        ("LARS, 500 runs, order 3", 3, vp.SparseRegression(500, method="lars")),
        ("sparse grid (Gauss), order 2", 2, vp.SparseGrid()),
        ("sparse grid (Leja), order 3", 3, vp.SparseGrid("leja")),
        ("ECM, order 3", 3, vp.ECM()),
    ]
    rows = []
    for label, order, rule in fits:
        t0 = time.perf_counter()
        pc = vp.gpc(problem, order, rule, key=key)
        jax.block_until_ready(pc.std)
        seconds = time.perf_counter() - t0
        e_phi, e_y = _errors(pc, reference)
        rows.append(
            [label, int(pc.nodes.shape[0]), pc.basis.n_terms, e_phi, e_y, seconds]
        )
    for n in (500, 2000):
        t0 = time.perf_counter()
        mc = vp.monte_carlo(problem, n, "lhs", key=key)
        jax.block_until_ready(mc.std)
        seconds = time.perf_counter() - t0
        rows.append(["Monte Carlo, LHS", n, "", *_errors(mc, reference), seconds])
    print(
        f"{jax.devices()[0].platform}, float64; reference: Monte Carlo, "
        f"{args.samples} random samples, {t_ref:.1f} s; its std's standard error "
        f"at most {ref_se[0]:.1e} (roll) and {ref_se[1]:.1e} (y) of the peak std"
    )
    print()
    headers = ["fit", "runs", "terms", "std(phi) error", "std(y) error", "seconds"]
    print(table(headers, rows))


if __name__ == "__main__":
    main()
