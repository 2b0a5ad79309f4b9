"""ECM against tensor Gauss projection on every input family, and ECM design time.

Part 1: `y(t) = exp(-k t)` (the solution of `dy/dt = -k y`, `y(0) = 1`) with
one uncertain `k` of each family, at orders 2..6. The errors of the mean and
std over `t in [0, 2]` are measured against the closed forms
`E[exp(-k t)] = M(-t)` from each law's moment generating function (scipy's
`hyp1f1` for Beta), as the largest error over `t` relative to the largest std.

Part 2: the time to build the ECM design (nodes and projection) for large
bases, first call (no cache).

    .venv/bin/python benchmarks/bench_ecm.py
"""

import importlib.util
import sys
import time

import jax
import numpy as np
import scipy.special as sps

jax.config.update("jax_enable_x64", True)

import vehpc as vp  # noqa: E402
from vehpc import _collocation  # noqa: E402

TS = np.linspace(0.0, 2.0, 41)

LAWS = {
    "Uniform(0.5, 1.5)": vp.Uniform(0.5, 1.5),
    "Normal(1, 0.25)": vp.Normal(1.0, 0.25),
    "Gamma(0.5, 1)": vp.Gamma(0.5, 1.0),
    "Gamma(2.5, 0.4)": vp.Gamma(2.5, 0.4),
    "Gamma(10, 0.1)": vp.Gamma(10.0, 0.1),
    "Beta(2, 5) on [0.5, 1.5]": vp.Beta(2.0, 5.0, 0.5, 1.5),
    "Beta(0.5, 0.5) on [0.5, 1.5]": vp.Beta(0.5, 0.5, 0.5, 1.5),
}


def mgf(law, s: np.ndarray) -> np.ndarray:
    """`E[exp(s k)]` in closed form."""
    if isinstance(law, vp.Uniform):
        lo, hi = float(law.low), float(law.high)
        safe = np.where(s == 0, 1.0, s)
        return np.where(
            s == 0, 1.0, (np.exp(safe * hi) - np.exp(safe * lo)) / (safe * (hi - lo))
        )
    if isinstance(law, vp.Normal):
        mu, sigma = float(law.mu), float(law.sigma)
        return np.exp(mu * s + 0.5 * sigma**2 * s**2)
    if isinstance(law, vp.Gamma):
        return (1.0 - float(law.theta) * s) ** (-float(law.shape))
    a, b, lo, hi = (float(v) for v in (law.a, law.b, law.low, law.high))
    return np.exp(s * lo) * sps.hyp1f1(a, a + b, s * (hi - lo))


def errors(law, order: int, rule: str) -> float:
    """Largest error of the mean and of the std over `TS`, over the largest std."""
    basis = vp.PolynomialBasis([law.polynomials()], order)
    design = (_collocation.ecm if rule == "ecm" else _collocation.gauss)(basis)
    k = np.asarray(law.from_standard(design.nodes[:, 0]))
    y = np.exp(-np.outer(k, TS))  # (nodes, times)
    c = design.projection @ y
    mean, std = c[0], np.sqrt(np.sum(c[1:] ** 2, axis=0))
    ref_mean = mgf(law, -TS)
    ref_std = np.sqrt(np.maximum(mgf(law, -2 * TS) - ref_mean**2, 0.0))
    return float(
        max(np.abs(mean - ref_mean).max(), np.abs(std - ref_std).max()) / ref_std.max()
    )


def accuracy_table(orders=range(2, 7)):
    rows = []
    for name, law in LAWS.items():
        for p in orders:
            e, g = errors(law, p, "ecm"), errors(law, p, "gauss")
            rows.append((name, p, e, g, e / g))
    return rows


def design_time(families, order: int, build) -> tuple[float, int]:
    basis = vp.PolynomialBasis(families, order)
    build(basis)  # compile the polynomial evaluation once
    start = time.perf_counter()
    design = build.__wrapped__(basis)
    return time.perf_counter() - start, design.nodes.shape[0]


def main() -> None:
    print("ECM against Gauss projection on exp(-k t), error / max std")
    print("| law | P | ECM | Gauss | ECM / Gauss |\n|---|---|---|---|---|")
    worst = 0.0
    for name, p, e, g, r in accuracy_table():
        worst = max(worst, r)
        print(f"| {name} | {p} | {e:.2e} | {g:.2e} | {r:.2f} |")
    print(f"largest ECM / Gauss ratio: {worst:.2f}")
    print("\nECM design time (first build, no cache)")
    print("| basis | terms | time |\n|---|---|---|")
    cases = [
        ("2-D Legendre order 10", [vp.Legendre()] * 2, 10),
        ("2-D Legendre order 20", [vp.Legendre()] * 2, 20),
        ("3-D Legendre order 8", [vp.Legendre()] * 3, 8),
        (
            "3-D Hermite, Laguerre, Jacobi order 8",
            [vp.Hermite(), vp.Laguerre(1.5), vp.Jacobi(4.0, 1.0)],
            8,
        ),
        ("10-D Legendre order 3", [vp.Legendre()] * 10, 3),
    ]
    for label, families, order in cases:
        t, n = design_time(families, order, _collocation.ecm)
        print(f"| {label} | {n} | {t:.3f} s |")
    if "--old" in sys.argv:
        # The previous implementation (a copy of an earlier _collocation.py,
        # e.g. `git show a82e870:vehpc/_collocation.py > old.py`), for the table.
        path = sys.argv[sys.argv.index("--old") + 1]
        spec = importlib.util.spec_from_file_location("vehpc._old_collocation", path)
        old = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(old)
        for label, families, order in cases[:1]:
            t, n = design_time(families, order, old.ecm)
            print(f"| {label} (previous rule) | {n} | {t:.3f} s |")


if __name__ == "__main__":
    main()
