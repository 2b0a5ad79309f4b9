"""The paper's quarter-car study (section 4.1), as `vehpc reproduce quarter-car`.

Standard Monte Carlo (2000 random samples, as the paper's SMC), gPC with P = 3 on
ECM nodes and adaptive MEgPC with P = 3 (theta1 = 1e-3, alpha = 0.5, theta2 =
0.5), for the step (0.2 m) and sine (0.1 m, 1 s) roads with Table 2's inputs,
uniform and normal. A tensor Gauss expansion of order 15 (256 solves) is the
converged reference for the error columns; the test suite checks such tensor
rules against scipy quadrature independently.

The same study runs on a documented variant, `"stiff"`, in which both inputs
matter: at Table 2's ks = 400 N/m^3 the cubic spring's force is a few newtons
against hundreds from the damper (c = 600 N s/m ties the sprung mass to the
unsprung one within ms/c = 0.03 s), so ks barely matters whatever its spread.
A stiffer spring alone does not change that (measured: S_ks < 0.01 for ks up to
4e7 N/m^3 at c = 600); a stiffer spring with a lighter damper does. The variant
takes ks = 40,000 +- 4,000 N/m^3 (100x) and c = 120 N s/m (1/5).
"""

import concurrent.futures
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from .. import (
    AdaptiveSplitting,
    Problem,
    from_sigma_u,
    gpc,
    megpc,
    monte_carlo,
    plot,
)
from ..models import QuarterCar, SineRoad, StepRoad
from ._report import (
    Report,
    at,
    best_of,
    draw_figures,
    finish_report,
    log,
    save_figure,
    start_study,
)

ROADS = {
    "step": StepRoad(height=0.2),
    "sine": SineRoad(amplitude=0.1, period=1.0),
}
LAWS = ("uniform", "normal")
# Table 2 and the stiffer-spring variant: ks mean and spread, damping c.
VARIANTS = {
    "table2": {"ks": (400.0, 40.0), "c": 600.0},
    "stiff": {"ks": (40_000.0, 4_000.0), "c": 120.0},
}
REPORT_TIMES = (1.0, 2.0, 5.0, 10.0)
# Tables 3 and 4 of the paper: SMC (2000 runs) time / gPC time, MEgPC / gPC.
PAPER_SMC_RATIO = {"step": 191.96, "sine": 197.76}
PAPER_MEGPC_RATIO = {"step": 1.585, "sine": 2.33}
MEGPC = AdaptiveSplitting(theta1=1e-3, alpha=0.5, theta2=0.5)
RESOLVED = AdaptiveSplitting(theta1=1e-3, alpha=0.5, theta2=0.5, restart="deferred")
REFERENCE_ORDER = 15
# As many as gPC's padded batch of nodes (`padded_size`): solved as one exact
# batch, the fan reuses gPC's compiled solve (`_fan`).
FAN_SAMPLES = 16


def quarter_car_problem(
    road: str, distribution: str = "uniform", variant: str = "table2"
) -> Problem:
    """Table 2's quarter car (or the `"stiff"` variant) on `road` with ks, ku
    uniform or normal (`from_sigma_u`: sigma_N = sigma_U / 2)."""
    v = VARIANTS[variant]
    return Problem(
        model=QuarterCar(road=ROADS[road], c=v["c"]),
        uncertain={
            "ks": from_sigma_u(*v["ks"], distribution),
            "ku": from_sigma_u(2000.0, 200.0, distribution),
        },
        ts=jnp.linspace(0.0, 10.0, 501),
    )


def _max_error(std, ref):
    return float(np.max(np.abs(std - ref)) / np.max(ref))


# The methods each case times, as the log names them.
TITLES = {
    "SMC": "Monte Carlo ({n_mc} samples)",
    "gPC": "gPC P=3 (ECM)",
    "MEgPC": "MEgPC P=3 (theta1=1e-3, alpha=0.5), children projected (eqs 25-27)",
    "MEgPC re-solved": "MEgPC P=3, final nodes solved again",
}


def _timed_calls(problem: Problem, n_mc: int) -> dict:
    """The methods a case times: name -> (call, warm calls timed)."""
    key = jax.random.key(0)
    return {
        "SMC": (lambda: monte_carlo(problem, n=n_mc, sampler="random", key=key), 3),
        "gPC": (lambda: gpc(problem, order=3), 3),
        "MEgPC": (lambda: megpc(problem, 3, MEGPC), 1),
        "MEgPC re-solved": (lambda: megpc(problem, 3, RESOLVED), 1),
    }


def _fan(problem: Problem):
    """`FAN_SAMPLES` sampled trajectories, in one batch of exactly that size (a
    smaller run's default batch is 64: a solve program of its own)."""
    return monte_carlo(
        problem,
        n=FAN_SAMPLES,
        key=jax.random.key(1),
        chunk_size=FAN_SAMPLES,
        keep_trajectories=True,
    )


def _study(variant: str, road: str, distribution: str, n_mc: int, log) -> dict:
    """One case's results (each method's first call: the calls that compile)."""
    problem = quarter_car_problem(road, distribution, variant)
    name = f"{variant}/{road}/{distribution}"
    runs = {}
    for method, (call, _) in _timed_calls(problem, n_mc).items():
        log(f"{name}: {TITLES[method].format(n_mc=n_mc)}")
        runs[method] = call()
    fan = _fan(problem)
    log(f"{name}: reference (tensor Gauss P={REFERENCE_ORDER})")
    ref = gpc(problem, order=REFERENCE_ORDER, nodes="gauss")
    ref_std = np.asarray(ref.std)[:, 0]
    # The reference's own accuracy: its distance from two orders lower.
    lower = gpc(problem, order=REFERENCE_ORDER - 2, nodes="gauss")
    std = {k: np.asarray(r.std)[:, 0] for k, r in runs.items()}
    return {
        "variant": variant,
        "road": road,
        "distribution": distribution,
        "problem": problem,
        "ts": np.asarray(problem.ts),
        "std": std,
        "ref_std": ref_std,
        "errors": {k: _max_error(v, ref_std) for k, v in std.items()},
        "ref_error": _max_error(np.asarray(lower.std)[:, 0], ref_std),
        "results": {**runs, "reference": ref, "fan": fan},
        "elements": tuple(len(runs[k].elements) for k in ("MEgPC", "MEgPC re-solved")),
        "sobol_first": {k: np.asarray(v)[:, 0] for k, v in ref.sobol().first.items()},
        "n_mc": n_mc,
    }


def _times(result: dict) -> dict:
    """Warm wall times of a case already run: SMC and gPC the best of 3 calls,
    MEgPC one call each."""
    calls = _timed_calls(result["problem"], result["n_mc"])
    return {k: best_of(fn, repeats) for k, (fn, repeats) in calls.items()}


def _run(cases, n_mc: int, log) -> list[dict]:
    """`_study` of every case, the cases of each road in a thread of their own:
    their programs differ, so one thread's compilations run while the other
    traces (on two or more cores). The results come in the order of `cases`."""
    roads = list(dict.fromkeys(road for _, road, _ in cases))
    with concurrent.futures.ThreadPoolExecutor(len(roads)) as pool:
        futures = {
            road: pool.submit(
                lambda road: [_study(*c, n_mc, log) for c in cases if c[1] == road],
                road,
            )
            for road in roads
        }
        by_road = {road: iter(f.result()) for road, f in futures.items()}
    return [next(by_road[road]) for _, road, _ in cases]


def _tables(results: list[dict]) -> str:
    lines = [
        "### std(x1) [m] at selected times",
        "",
        "| road | inputs | t [s] | SMC | gPC P=3 | MEgPC P=3 | reference |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        for t in REPORT_TIMES:
            cells = [at(r["ts"], r["std"][k], t) for k in ("SMC", "gPC", "MEgPC")]
            cells.append(at(r["ts"], r["ref_std"], t))
            lines.append(
                f"| {r['road']} | {r['distribution']} | {t:g} | "
                + " | ".join(f"{c:.5f}" for c in cells)
                + " |"
            )
    lines += [
        "",
        "### Largest error of std(x1) over 0-10 s, relative to its peak",
        "",
        "| road | inputs | SMC | gPC P=3 | MEgPC P=3 (elements) | "
        f"MEgPC re-solved (elements) | reference P={REFERENCE_ORDER - 2} |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        e, (n_me, n_again) = r["errors"], r["elements"]
        lines.append(
            f"| {r['road']} | {r['distribution']} | {e['SMC']:.2e} | {e['gPC']:.2e} "
            f"| {e['MEgPC']:.2e} ({n_me}) | {e['MEgPC re-solved']:.2e} ({n_again}) "
            f"| {r['ref_error']:.1e} |"
        )
    lines += [
        "",
        "### Wall time (analogue of Tables 3 and 4)",
        "",
        "Seconds, warm (every case was run once before, which compiles): SMC "
        "and gPC the best of 3 calls, MEgPC one call. First calls in a fresh "
        "process are in `benchmarks/bench_megpc.py`.",
        "",
        "| road | inputs | SMC | gPC | MEgPC | MEgPC re-solved | SMC/gPC | paper | "
        "MEgPC/gPC | paper |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        t = r["times"]
        lines.append(
            f"| {r['road']} | {r['distribution']} | {t['SMC']:.3f} | "
            f"{t['gPC']:.4f} | {t['MEgPC']:.3f} | {t['MEgPC re-solved']:.3f} | "
            f"{t['SMC'] / t['gPC']:.1f} | {PAPER_SMC_RATIO[r['road']]} | "
            f"{t['MEgPC'] / t['gPC']:.1f} | {PAPER_MEGPC_RATIO[r['road']]} |"
        )
    lines += [
        "",
        "### First-order Sobol indices of x1 (reference expansion)",
        "",
        "| road | inputs | S_ks(1) | S_ku(1) | S_ks(2) | S_ku(2) | S_ks(5) | "
        "S_ku(5) | S_ks(10) | S_ku(10) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        s = r["sobol_first"]
        cells = [f"{at(r['ts'], s[k], t):.3f}" for t in REPORT_TIMES for k in s]
        lines.append(
            f"| {r['road']} | {r['distribution']} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def _figures(plt, results: list[dict], out: pathlib.Path) -> list[pathlib.Path]:
    names = []
    for variant in dict.fromkeys(r["variant"] for r in results):
        rows = [r for r in results if r["variant"] == variant]
        # Fig 2: a fan of x1(t) over sampled stiffness.
        fans = [r for r in rows if r["distribution"] == "uniform"] or rows[:1]
        fig, axes = plt.subplots(1, len(fans), figsize=(6 * len(fans), 3.5))
        for ax, r in zip(np.atleast_1d(axes), fans, strict=True):
            plot.fan(r["results"]["fan"], "x1", ax=ax)
            ax.set_xlabel("t [s]")
            ax.set_ylabel("x1 [m]")
            ax.set_title(f"{r['road']} road: x1 for {FAN_SAMPLES} sampled (ks, ku)")
        names.append(save_figure(fig, out / f"{variant}_fan_x1.png", 110))
        # Figs 3-7: std(x1) against time, and the MEgPC element count.
        for r in rows:
            fig, (ax, bx) = plt.subplots(
                2, 1, figsize=(7, 4.5), sharex=True, height_ratios=(3, 1)
            )
            got = r["results"]
            runs = {
                f"SMC ({r['n_mc']} runs)": got["SMC"],
                "gPC P=3": got["gPC"],
                "MEgPC P=3": got["MEgPC"],
            }
            plot.compare(runs, "x1", reference=got["reference"], ax=ax)
            ax.set_ylabel("std(x1) [m]")
            ax.set_title(f"{variant}: {r['road']} road, {r['distribution']} inputs")
            ax.legend(fontsize=8)
            plot.elements(got["MEgPC"], ax=bx, color="C2")
            bx.set_xlabel("t [s]")
            names.append(
                save_figure(
                    fig,
                    out / f"{variant}_std_x1_{r['road']}_{r['distribution']}.png",
                    110,
                )
            )
        # First-order Sobol indices over time.
        roads = list(dict.fromkeys(r["road"] for r in rows))
        fig, axes = plt.subplots(1, len(roads), figsize=(6 * len(roads), 3.2))
        for ax, road in zip(np.atleast_1d(axes), roads, strict=True):
            for r in (r for r in rows if r["road"] == road):
                style = "-" if r["distribution"] == "uniform" else "--"
                for k, s in r["sobol_first"].items():
                    ax.plot(r["ts"], s, style, label=f"S_{k} ({r['distribution']})")
            ax.set_ylim(-0.02, 1.02)
            ax.set_xlabel("t [s]")
            ax.set_title(f"{variant}: first-order Sobol indices of x1, {road}")
            ax.legend(fontsize=8)
        names.append(save_figure(fig, out / f"{variant}_sobol.png", 110))
    return names


def _sobol_summary(rows: list[dict]) -> str:
    parts = []
    for r in rows:
        s = r["sobol_first"]
        mean = {k: float(np.mean(v[1:])) for k, v in s.items()}
        peak = {k: float(np.max(v[1:])) for k, v in s.items()}
        parts.append(
            f"{r['road']}/{r['distribution']}: S_ks averages {mean['ks']:.3f} "
            f"(peak {peak['ks']:.3f}), S_ku {mean['ku']:.3f}"
        )
    return "; ".join(parts) + "."


def reproduce_quarter_car(
    out: str | pathlib.Path,
    n_mc: int = 2000,
    *,
    variants=tuple(VARIANTS),
    roads=tuple(ROADS),
    laws=LAWS,
) -> Report:
    """Run the study, write `report.md` and PNG figures into `out`.

    **Arguments:**

    - `out`: output folder.
    - `n_mc`: Monte Carlo samples of each case.
    - `variants`, `roads`, `laws`: the cases to run (all by default): keys of
      `VARIANTS` and `ROADS`, and `"uniform"`, `"normal"`.

    **Returns:** the `Report`.
    """
    out = start_study(out)

    cases = [(v, r, law) for v in variants for r in roads for law in laws]
    results = _run(cases, n_mc, log)
    log("timing the warm calls, one case at a time")
    for r in results:
        r["times"] = _times(r)
    figures = draw_figures(_figures, results, out)
    sections = [
        "# Quarter car under uncertainty (paper section 4.1)",
        "",
        "ku = 2000 +- 200 N/m and ks uniform on the given half-widths, or normal "
        "with sigma = half of them (the paper's sigma_U = 2 sigma_N); step 0.2 m, "
        "sine 0.1 m / 1 s; t in [0, 10] s, 501 output times; Tsit5, rtol 1e-6, "
        "atol 1e-9, float64. SMC: random sampling. gPC: P = 3 on the 10 ECM "
        "nodes. MEgPC: P = 3 per element on ECM nodes, adaptive (theta1 = 1e-3, "
        "alpha = 0.5, theta2 = 0.5, checked every 10 output intervals), children "
        "started from the parent's expansion (eqs 25-27, `restart='project'`, "
        "the default, as in the paper); the column 're-solved' also solves the "
        "final elements' nodes again from t = 0 (`restart='deferred'`). "
        "Errors are against a tensor Gauss expansion of order "
        f"{REFERENCE_ORDER} ({(REFERENCE_ORDER + 1) ** 2} solves); the last error "
        f"column is the order-{REFERENCE_ORDER - 2} expansion's distance from it, "
        "a bound on the reference's own error.",
        "",
        "Timing note: our gPC is one batched solve of 10 nodes, so its time is "
        "mostly fixed overhead; MEgPC's window loop is one compiled program, and "
        "its time over gPC's is set by the restarts at window boundaries and the "
        "solves of every element's nodes (member-steps against gPC's in "
        "`benchmarks/bench_megpc.py`).",
    ]
    tables = []
    for variant in variants:
        rows = [r for r in results if r["variant"] == variant]
        v = VARIANTS[variant]
        title = "Table 2" if variant == "table2" else "Stiffer spring, lighter damper"
        heading = (
            f"## {title}: ks = {v['ks'][0]:g} +- {v['ks'][1]:g} N/m^3, "
            f"c = {v['c']:g} N s/m"
        )
        body = _tables(rows)
        tables.append(f"{heading}\n\n{body}")
        sections += ["", heading, "", body, ""]
        if variant == "table2":
            sections.append(
                "What the indices show: at ks = 400 N/m^3 the cubic spring's force "
                "is a few newtons against hundreds from the damper, so ks barely "
                "matters and ku carries the variance: " + _sobol_summary(rows)
            )
        else:
            sections.append(
                "What the indices show: with the spring 100x stiffer and the "
                "damper 5x lighter the spring transmits the road to the sprung "
                "mass, and ks takes a share of the variance that changes over "
                "time, largest on the step road's free oscillation: "
                + _sobol_summary(rows)
            )
    return finish_report(out, [*sections, ""], "\n\n".join(tables), figures)
