"""Sparse and adaptive polynomial chaos on closed-form functions, against
references computed here: the borehole function (8 uniform inputs, Morris et
al. 1993's ranges; mean and std of 10^7 direct numpy samples), Ishigami
(a = 7, b = 0.1; analytic Sobol indices) and the exponential of six unbounded
inputs (three normal, three Gamma; closed-form moments), the last by plain and
Christoffel-weighted fits. Each fit's error estimate (sparse:
its cross-validation error; dense: its leave-one-out error) and its
hat-matrix LOO are printed beside its true error on 10^5 fresh points
(relative mean square).

    .venv/bin/python benchmarks/bench_sparse.py
"""

import math
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from _common import table  # noqa: E402

import vehpc as vp  # noqa: E402

BOREHOLE = {
    "rw": (0.05, 0.15),
    "r": (100.0, 50000.0),
    "Tu": (63070.0, 115600.0),
    "Hu": (990.0, 1110.0),
    "Tl": (63.1, 116.0),
    "Hl": (700.0, 820.0),
    "L": (1120.0, 1680.0),
    "Kw": (9855.0, 12045.0),
}


def borehole(x, xp=np):
    log = xp.log(x["r"] / x["rw"])
    down = log * (
        1 + 2 * x["L"] * x["Tu"] / (log * x["rw"] ** 2 * x["Kw"]) + x["Tu"] / x["Tl"]
    )
    return 2 * math.pi * x["Tu"] * (x["Hu"] - x["Hl"]) / down


def ishigami(x, xp=np):
    return xp.sin(x["a"]) + 7 * xp.sin(x["b"]) ** 2 + 0.1 * x["c"] ** 4 * xp.sin(x["a"])


class Borehole(vp.AbstractModel):
    """The borehole flow rate as a constant state of the model's fields."""

    rw: float | jax.Array = 0.1
    r: float | jax.Array = 25050.0
    Tu: float | jax.Array = 89335.0
    Hu: float | jax.Array = 1050.0
    Tl: float | jax.Array = 89.55
    Hl: float | jax.Array = 760.0
    L: float | jax.Array = 1400.0
    Kw: float | jax.Array = 10950.0

    def vector_field(self, t, y):
        return jnp.zeros_like(y)

    def initial_state(self):
        x = {n: jnp.asarray(getattr(self, n), float) for n in BOREHOLE}
        return jnp.stack([borehole(x, jnp)])


class Ishigami(vp.AbstractModel):
    """The Ishigami function as a constant state of the model's fields."""

    a: float | jax.Array = 0.0
    b: float | jax.Array = 0.0
    c: float | jax.Array = 0.0

    def vector_field(self, t, y):
        return jnp.zeros_like(y)

    def initial_state(self):
        x = {n: jnp.asarray(getattr(self, n), float) for n in "abc"}
        return jnp.stack([ishigami(x, jnp)])


# Six unbounded inputs: three standard normals and three Gamma(3, 0.5) laws;
# f = exp(sum a_i x_i + sum b_i g_i) has closed-form moments, E exp(a x) =
# exp(a^2 / 2) and E exp(b g) = (1 - b theta)^-k.
GAUSS_A = (0.3, 0.2, 0.1)
GAMMA_B = (0.3, 0.2, 0.1)
GAMMA_SHAPE, GAMMA_SCALE = 3.0, 0.5


def unbounded(x, xp=np):
    z = sum(a * x[f"x{i}"] for i, a in enumerate(GAUSS_A))
    z = z + sum(b * x[f"g{i}"] for i, b in enumerate(GAMMA_B))
    return xp.exp(z)


def unbounded_moment(power: int) -> float:
    """E[f^power] in closed form."""
    gauss = math.exp(sum((power * a) ** 2 / 2 for a in GAUSS_A))
    gamma = math.prod((1 - power * b * GAMMA_SCALE) ** -GAMMA_SHAPE for b in GAMMA_B)
    return gauss * gamma


class Unbounded(vp.AbstractModel):
    """`unbounded` as a constant state of the model's fields."""

    x0: float | jax.Array = 0.0
    x1: float | jax.Array = 0.0
    x2: float | jax.Array = 0.0
    g0: float | jax.Array = 1.5
    g1: float | jax.Array = 1.5
    g2: float | jax.Array = 1.5

    def vector_field(self, t, y):
        return jnp.zeros_like(y)

    def initial_state(self):
        names = ("x0", "x1", "x2", "g0", "g1", "g2")
        x = {n: jnp.asarray(getattr(self, n), float) for n in names}
        return jnp.stack([unbounded(x, jnp)])


def _truth(problem, fn, validation):
    """The standard points of the unit points `validation` (through the
    problem's laws) and `fn` there: the reference of every true error."""
    xi = np.asarray(problem.standard_icdf(validation[:, : problem.dim]))
    physical = np.asarray(problem.from_standard(xi))
    return xi, fn({n: physical[:, i] for i, n in enumerate(problem.names)})


def _true_error(pc, xi, truth) -> float:
    """The surrogate's relative mean-square error at the validation points."""
    surrogate = np.asarray(pc(jnp.asarray(xi)))[:, 0, 0]
    return float(np.mean((surrogate - truth) ** 2) / np.var(truth))


def _fit_rows(name, problem, fn, fits, reference, validation):
    """Each fit's moments, error estimates and true error on the validation
    points."""
    rows = []
    xi, truth = _truth(problem, fn, validation)
    for label, order, rule in fits:
        t0 = time.perf_counter()
        pc = vp.gpc(problem, order, rule, key=jax.random.key(0))
        seconds = time.perf_counter() - t0
        runs = int(pc.nodes.shape[0])
        true_error = _true_error(pc, xi, truth)
        loo = float(pc.loo()[0, 0])
        # A sparse fit's honest estimate is its cross-validation error (the
        # hat matrix's LOO ignores the selection); a dense fit's, its LOO.
        estimate = min(e for _, e in pc.cv_by_terms) if pc.cv_by_terms else loo
        mean, std = float(pc.mean[0, 0]), float(pc.std[0, 0])
        row = [name, label, runs, pc.basis.n_terms]
        row += [abs(mean / reference["mean"] - 1), abs(std / reference["std"] - 1)]
        row += [loo, estimate, true_error, estimate / true_error, seconds]
        rows.append(row)
    return rows


def _loo_rows(name, problem, fn, fits, validation):
    """Dense least-squares fits' leave-one-out errors (plain and corrected)
    beside their true relative mean-square error on the validation points."""
    xi, truth = _truth(problem, fn, validation)
    rows = []
    for order, oversampling in fits:
        pc = vp.gpc(problem, order, vp.Regression(oversampling), key=jax.random.key(0))
        true = _true_error(pc, xi, truth)
        plain = float(pc.loo(corrected=False)[0, 0])
        corrected = float(pc.loo(corrected=True)[0, 0])
        runs, terms = int(pc.nodes.shape[0]), pc.basis.n_terms
        rows.append([name, order, runs, terms, true, plain, plain / true])
        rows[-1] += [corrected, corrected / true]
    return rows


def _loo_spread_rows(problem, fn, order, validation, keys=8):
    """The spread over `keys` keys of the dense fit's LOO / true error, per
    sampler and oversampling."""
    xi, truth = _truth(problem, fn, validation)
    rows = []
    for sampler in ("random", "lhs", "sobol"):
        for oversampling in (2.0, 4.0):
            ratios = []
            for k in range(keys):
                rule = vp.Regression(oversampling, sampler=sampler)
                pc = vp.gpc(problem, order, rule, key=jax.random.key(k))
                ratios.append(float(pc.loo()[0, 0]) / _true_error(pc, xi, truth))
            ratios = np.asarray(ratios)
            within = int(np.sum((ratios >= 1 / 3) & (ratios <= 3)))
            rows.append(
                [sampler, oversampling, ratios.min(), np.median(ratios), ratios.max()]
            )
            rows[-1].append(f"{within} of {keys}")
    return rows


def main():
    rng = np.random.default_rng(7)
    validation = rng.random((100_000, 8))
    # Borehole: the reference moments of 10^7 samples of the formula.
    bounds = list(BOREHOLE.items())
    total, total2, n = 0.0, 0.0, 0
    for _ in range(10):
        u = rng.random((1_000_000, 8))
        x = {k: lo + (hi - lo) * u[:, i] for i, (k, (lo, hi)) in enumerate(bounds)}
        f = borehole(x)
        total, total2, n = total + f.sum(), total2 + (f**2).sum(), n + f.size
    mean = total / n
    reference = {"mean": mean, "std": math.sqrt(total2 / n - mean**2)}
    laws = {k: vp.Uniform(lo, hi) for k, (lo, hi) in bounds}
    bore = vp.Problem(Borehole(), laws, jnp.linspace(0, 1, 2))
    fits = [
        ("OMP, 100 runs, order 4", 4, vp.SparseRegression(100)),
        ("OMP, 100 LHS runs, order 4", 4, vp.SparseRegression(100, sampler="lhs")),
        ("LARS, 100 runs, order 4", 4, vp.SparseRegression(100, method="lars")),
        ("OMP, 200 runs, order 5", 5, vp.SparseRegression(200)),
        ("OMP, 200 LHS runs, order 5", 5, vp.SparseRegression(200, sampler="lhs")),
        ("LARS, 200 runs, order 5", 5, vp.SparseRegression(200, method="lars")),
        (
            "OMP, 200 runs, q = 0.75, order 6",
            vp.Hyperbolic(6, 0.75),
            vp.SparseRegression(200),
        ),
        ("least squares, 2 x 45 runs, order 2", 2, vp.Regression()),
        ("least squares, 2 x 165 runs, order 3", 3, vp.Regression()),
        ("adaptive degree <= 3, 330 runs", vp.AdaptiveDegree(3), vp.Regression()),
    ]
    rows = _fit_rows("borehole", bore, borehole, fits, reference, validation)
    names = ["a", "b", "c"]
    law = vp.Uniform(-math.pi, math.pi)
    ish = vp.Problem(Ishigami(), {n: law for n in names}, jnp.linspace(0, 1, 2))
    v = 49 / 8 + 0.1 * math.pi**4 / 5 + 0.01 * math.pi**8 / 18 + 0.5
    s1, s2 = 0.5 * (1 + 0.1 * math.pi**4 / 5) ** 2 / v, 49 / 8 / v
    s13 = 0.01 * math.pi**8 * (1 / 18 - 1 / 50) / v
    ish_ref = {"mean": 3.5, "std": math.sqrt(v)}
    fits = [
        (f"{label}, {k} runs, order 12", 12, vp.SparseRegression(k, method=method))
        for method, label in (("omp", "OMP"), ("lars", "LARS"))
        for k in (100, 200, 300)
    ]
    rows += _fit_rows("Ishigami", ish, ishigami, fits, ish_ref, validation)
    sobol_rows = []
    for method, k in [(m, k) for m in ("omp", "lars") for k in (100, 200, 300)]:
        rule = vp.SparseRegression(k, method=method)
        s = vp.gpc(ish, 12, rule, key=jax.random.key(0)).sobol()
        errors = [
            abs(float(s.first["a"][0, 0]) - s1),
            abs(float(s.first["b"][0, 0]) - s2),
            abs(float(s.first["c"][0, 0])),
            abs(float(s.total["a"][0, 0]) - s1 - s13),
            abs(float(s.total["b"][0, 0]) - s2),
            abs(float(s.total["c"][0, 0]) - s13),
        ]
        sobol_rows.append([method.upper(), k, *errors])
    # Unbounded inputs: plain and Christoffel-weighted fits.
    ub_names = ("x0", "x1", "x2", "g0", "g1", "g2")
    ub_laws = {n: vp.Normal(0.0, 1.0) for n in ub_names[:3]}
    ub_laws |= {n: vp.Gamma(GAMMA_SHAPE, GAMMA_SCALE) for n in ub_names[3:]}
    ub_problem = vp.Problem(Unbounded(), ub_laws, jnp.linspace(0, 1, 2))
    mean = unbounded_moment(1)
    ub_ref = {"mean": mean, "std": math.sqrt(unbounded_moment(2) - mean**2)}
    fits = []
    for weighting in ("none", "christoffel"):
        tag = "" if weighting == "none" else ", weighted"
        fits += [
            (
                f"least squares, 2 x 210 runs, order 4{tag}",
                4,
                vp.Regression(weighting=weighting),
            ),
            (
                f"OMP, 200 runs, order 5{tag}",
                5,
                vp.SparseRegression(200, weighting=weighting),
            ),
            (
                f"LARS, 200 runs, order 5{tag}",
                5,
                vp.SparseRegression(200, method="lars", weighting=weighting),
            ),
        ]
    rows += _fit_rows("unbounded (6)", ub_problem, unbounded, fits, ub_ref, validation)
    from bench_sparse_grid import NAMES, Genz, exponential

    genz = vp.Problem(
        Genz("exponential"),
        {n: vp.Uniform(0.0, 1.0) for n in NAMES},
        jnp.linspace(0.0, 1.0, 2),
    )

    def genz_fn(x):
        return exponential([x[n] for n in NAMES])

    loo_rows = _loo_rows(
        "borehole", bore, borehole, [(2, 2.0), (2, 4.0), (3, 2.0), (3, 4.0)], validation
    )
    ish_fits = [(6, 2.0), (8, 2.0), (10, 2.0), (10, 4.0)]
    loo_rows += _loo_rows("Ishigami", ish, ishigami, ish_fits, validation)
    loo_rows += _loo_rows(
        "Genz exponential (6)",
        genz,
        genz_fn,
        [(2, 2.0), (3, 2.0), (3, 4.0), (4, 2.0)],
        validation,
    )
    spread_rows = _loo_spread_rows(genz, genz_fn, 3, validation)
    print(
        f"{jax.devices()[0].platform}, float64; borehole reference: 10^7 samples, "
        f"mean {reference['mean']:.6g}, std {reference['std']:.6g}; unbounded: "
        f"mean {ub_ref['mean']:.6g}, std {ub_ref['std']:.6g} (closed form)"
    )
    print()
    headers = ["function", "fit", "runs", "terms", "mean rel err", "std rel err"]
    headers += ["hat LOO", "estimate", "true error", "estimate / true", "seconds"]
    print(table(headers, rows))
    print()
    print("Ishigami Sobol indices, |error| against the analytic values:")
    print()
    headers = ["path", "runs", "S_a", "S_b", "S_c", "S_T,a", "S_T,b", "S_T,c"]
    print(table(headers, sobol_rows))
    print()
    print("Dense least squares: leave-one-out error against the true error:")
    print()
    headers = ["function", "order", "runs", "terms", "true error", "LOO"]
    headers += ["LOO / true", "corrected LOO", "corrected / true"]
    print(table(headers, loo_rows))
    print()
    print("Genz exponential (6), order 3 (84 terms): LOO / true over 8 keys:")
    print()
    headers = ["sampler", "points a term", "min", "median", "max", "within 3x"]
    print(table(headers, spread_rows))


if __name__ == "__main__":
    main()
