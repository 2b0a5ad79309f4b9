"""Cost of gradients of output statistics, and against finite differences.

Quarter car on the step road, ks ~ U(360, 440), ku ~ U(1800 +- 200) about a
mean that is a design parameter, `ts = linspace(0, 10, 501)`, Tsit5 at the
Integrator defaults (rtol 1e-6, atol 1e-9). The statistic is

    S(c, ku_mean) = sum over t of std(x1(t)) + sum over t of mean(x2(t))

(every output time enters, so the whole trajectory is differentiated), and its
gradient with respect to the damping `c` and the mean of `ku`.

Tables:

1. value-and-gradient time over value time, for gPC (P = 3, ECM, 10 solves) and
   Monte Carlo (2000 LHS samples), each called eagerly and under `jax.jit`
   (the ratio takes the faster of the two on each side; each value-and-gradient
   is timed in turns with the value, so the machine's drift cancels), per
   adjoint:
   `RecursiveCheckpointAdjoint` with diffrax's default checkpoints (log2 of
   max_steps) and with 1024,
   `DirectAdjoint` (reverse), and `ForwardMode` (`jax.jacfwd`). `BacksolveAdjoint`
   is reported if it fails.
2. against finite differences through chaospy + scipy: the same gPC on the same
   nodes, each node solved by `solve_ivp` RK45, fitted by chaospy, central
   differences of step h; error against a reference gradient (vehpc reverse mode
   at rtol 1e-10, atol 1e-12; the tests check such gradients against central
   differences to 1e-5). The cheapest (tolerance, h) at least as accurate as
   vehpc's default-tolerance gradient is timed against it.

    .venv/bin/python benchmarks/bench_gradients.py [--quick]
"""

import argparse
import functools
import time

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import KS_BOUNDS, STEP_HEIGHT, best_of, solve_scipy, table  # noqa: E402

import vehpc as vp  # noqa: E402

TS = jnp.linspace(0.0, 10.0, 501)
THETA = np.array([600.0, 2000.0])  # c, ku mean
KU_HALF = 200.0


def problem_at(theta, integrator):
    car = vp.models.QuarterCar(road=vp.models.StepRoad(height=STEP_HEIGHT), c=theta[0])
    return vp.Problem(
        car,
        {
            "ks": vp.Uniform(*KS_BOUNDS),
            "ku": vp.Uniform(theta[1] - KU_HALF, theta[1] + KU_HALF),
        },
        TS,
        integrator,
    )


def statistic(result):
    return jnp.sum(result.std[:, 0]) + jnp.sum(result.mean[:, 2])


def gpc_stat(theta, integrator):
    return statistic(vp.gpc(problem_at(theta, integrator), order=3))


def mc_stat(theta, integrator):
    q = problem_at(theta, integrator)
    return statistic(vp.monte_carlo(q, n=2000, sampler="lhs", key=jax.random.key(0)))


ADJOINTS = {
    "RecursiveCheckpoint (default checkpoints)": diffrax.RecursiveCheckpointAdjoint(),
    "RecursiveCheckpoint (checkpoints=1024)": diffrax.RecursiveCheckpointAdjoint(1024),
    "Direct": diffrax.DirectAdjoint(),
    "Backsolve (layout='vmap')": diffrax.BacksolveAdjoint(),
    "ForwardMode (jacfwd)": diffrax.ForwardMode(),
}


def value_and_grad(fun, adjoint):
    # BacksolveAdjoint needs per-member solves (the stacked layout refuses it).
    layout = "vmap" if isinstance(adjoint, diffrax.BacksolveAdjoint) else "stacked"
    integrator = vp.Integrator(adjoint=adjoint, layout=layout)
    if isinstance(adjoint, diffrax.ForwardMode):
        # One forward pass pushing one tangent per parameter; the value rides
        # along as the auxiliary output of the same evaluation.
        def both(t):
            value = fun(t, integrator)
            return value, value

        def vg(theta):
            jac, value = jax.jacfwd(both, has_aux=True)(theta)
            return value, jac

        return vg
    return jax.value_and_grad(lambda t: fun(t, integrator))


def calls(fn, theta) -> dict:
    """`fn(theta)` called as it is (eager: `monte_carlo`'s chunk loop in Python
    around compiled solves) and under `jax.jit` (one program, as a design loop
    would call it), each warm and blocking."""
    jitted = jax.jit(fn)
    jax.block_until_ready(fn(theta))
    jax.block_until_ready(jitted(theta))  # compile
    return {
        "eager": lambda: jax.block_until_ready(fn(theta)),
        "jit": lambda: jax.block_until_ready(jitted(theta)),
    }


def interleaved(named: dict, repeats: int) -> dict:
    """Best wall time of each call in `named`, timed in turns (one call of each
    per round), so a drift of this shared machine's speed affects all alike."""
    best = dict.fromkeys(named, float("inf"))
    for _ in range(max(1, repeats)):
        for key, fn in named.items():
            best[key] = min(best[key], best_of(fn, 1, warmup=False))
    return best


def timed(fn, theta, repeats: int) -> tuple[float, float]:
    """Best eager and jitted wall time of `fn(theta)`."""
    best = interleaved(calls(fn, theta), repeats)
    return best["eager"], best["jit"]


def cost_table(repeats: int) -> tuple[str, dict]:
    """Each value-and-gradient is timed in turns with the value (eager and
    jitted), and its ratio compares the faster call on each side; the value
    row gives the best of all turns."""
    theta = jnp.asarray(THETA)
    rows, grads = [], {}
    for label, fun in (("gPC P=3 (10 solves)", gpc_stat), ("MC 2000 LHS", mc_stat)):
        value = calls(functools.partial(fun, integrator=vp.Integrator()), theta)
        value_rows = len(rows)
        rows.append([label, "value only", float("inf"), float("inf"), "-", 1.0, "-"])
        for name, adjoint in ADJOINTS.items():
            try:
                vg = value_and_grad(fun, adjoint)
                g = np.asarray(vg(theta)[1])
                both = {("value", k): f for k, f in value.items()}
                both.update({("vg", k): f for k, f in calls(vg, theta).items()})
                best = interleaved(both, repeats)
            except Exception as e:  # report, do not hide
                failed = ["failed", "-", "-", "-", f"{type(e).__name__}"]
                rows.append([label, name, *failed])
                continue
            grads[(label, name)] = g
            eager, jitted = best["vg", "eager"], best["vg", "jit"]
            value_s = min(best["value", "eager"], best["value", "jit"])
            for i, key in ((2, "eager"), (3, "jit")):
                rows[value_rows][i] = min(rows[value_rows][i], best["value", key])
            ratio = min(eager, jitted) / value_s
            gradient = f"{g[0]:.6g}, {g[1]:.6g}"
            rows.append([label, name, eager, jitted, value_s, ratio, gradient])
    headers = [
        "method",
        "gradient",
        "eager s",
        "jit s",
        "value s, same turns",
        "ratio to value",
        "dS/dc, dS/dku_mean",
    ]
    return table(headers, rows), grads


# --- chaospy + scipy pipeline with finite differences ----------------------


def chaospy_stat(theta, xi, rtol, atol) -> float:
    """The statistic by chaospy on the ECM nodes `xi` (standard, in [-1, 1]^2)."""
    import chaospy

    c, ku_mean = float(theta[0]), float(theta[1])
    lo_ks, hi_ks = KS_BOUNDS
    joint = chaospy.J(
        chaospy.Uniform(lo_ks, hi_ks),
        chaospy.Uniform(ku_mean - KU_HALF, ku_mean + KU_HALF),
    )
    nodes = np.stack(
        [
            0.5 * (lo_ks + hi_ks) + 0.5 * (hi_ks - lo_ks) * xi[:, 0],
            ku_mean + KU_HALF * xi[:, 1],
        ],
        axis=1,
    )
    evals, _ = solve_scipy("step", nodes, np.asarray(TS), rtol=rtol, atol=atol, c=c)
    expansion = chaospy.generate_expansion(3, joint, normed=True)
    model = chaospy.fit_regression(expansion, nodes.T, evals)
    mean = np.asarray(chaospy.E(model, joint))
    std = np.asarray(chaospy.Std(model, joint))
    return float(np.sum(std[:, 0]) + np.sum(mean[:, 2]))


def fd_gradient(f, theta, h_rel):
    g = []
    for i in range(len(theta)):
        h = h_rel * abs(theta[i])
        up, down = theta.copy(), theta.copy()
        up[i] += h
        down[i] -= h
        g.append((f(up) - f(down)) / (2 * h))
    return np.asarray(g)


def fd_table(grads, quick: bool) -> str:
    theta = jnp.asarray(THETA)
    tight = vp.Integrator(rtol=1e-10, atol=1e-12)
    reference = np.asarray(jax.grad(lambda t: gpc_stat(t, tight))(theta))
    xi = np.asarray(vp.gpc(problem_at(theta, vp.Integrator()), order=3).nodes)

    def rel(g):
        return float(np.max(np.abs(g - reference) / np.abs(reference)))

    rows = []
    vehpc_rows = [
        ("RecursiveCheckpoint (default checkpoints)", "value_and_grad"),
        ("ForwardMode (jacfwd)", "jacfwd"),
    ]
    theta_np = np.asarray(THETA)
    for name, how in vehpc_rows:
        adjoint = ADJOINTS[name]
        vg = value_and_grad(gpc_stat, adjoint)
        g = np.asarray(vg(theta)[1])
        s = min(timed(vg, theta, 3))
        rows.append([f"vehpc {how} ({name})", "1e-6", "-", s, rel(g)])
    target = min(r[-1] for r in rows)
    tolerances = (
        [(1e-6, 1e-9), (1e-8, 1e-11)]
        if quick
        else [
            (1e-6, 1e-9),
            (1e-8, 1e-11),
            (1e-10, 1e-12),
        ]
    )
    steps = [1e-3, 1e-4] if quick else [1e-2, 1e-3, 1e-4, 1e-5]
    candidates = []
    for rtol, atol in tolerances:
        for h in steps:
            start = time.perf_counter()
            chaospy_stat(theta_np, xi, rtol, atol)  # the value itself
            g = fd_gradient(lambda t: chaospy_stat(t, xi, rtol, atol), theta_np, h)  # noqa: B023
            s = time.perf_counter() - start
            err = rel(g)
            candidates.append((s, err))
            rows.append(
                ["chaospy + scipy RK45, central FD", f"{rtol:g}", f"{h:g}", s, err]
            )
    ok = [c for c in candidates if c[1] <= target]
    lines = [
        table(
            ["pipeline", "rtol", "FD step (rel.)", "seconds", "max rel. error"],
            rows,
        ),
        "",
        f"Reference gradient (vehpc, rtol 1e-10): {reference[0]:.8g}, "
        f"{reference[1]:.8g}.",
    ]
    fastest_vehpc = min(r[3] for r in rows[: len(vehpc_rows)])
    if ok:
        best = min(ok)
        lines.append(
            f"Cheapest chaospy + FD at least as accurate as vehpc ({target:.2g}): "
            f"{best[0]:.3g} s, {best[0] / fastest_vehpc:.0f}x vehpc's "
            f"{fastest_vehpc:.3g} s."
        )
    else:
        best = min(candidates, key=lambda c: c[1])
        lines.append(
            f"No chaospy + FD setting tried reaches vehpc's error {target:.2g}; "
            f"the most accurate ({best[1]:.2g}) took {best[0]:.3g} s, "
            f"{best[0] / fastest_vehpc:.0f}x vehpc's {fastest_vehpc:.3g} s."
        )
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    repeats = 2 if args.quick else 7
    print(
        f"jax {jax.__version__}, diffrax {diffrax.__version__}, devices {jax.devices()}"
    )
    cost, grads = cost_table(repeats)
    print("\n## Value and gradient against value (warm, best of repeats)\n")
    print(cost)
    print("\n## Against finite differences through chaospy + scipy\n")
    print(fd_table(grads, args.quick))


if __name__ == "__main__":
    main()
