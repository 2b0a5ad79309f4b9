"""Monte Carlo of the quarter car: vehpc's ensemble solve against a scipy loop.

For the step road and the sine road, 2000 Latin hypercube samples of
`ks ~ U(360, 440)`, `ku ~ U(1800, 2200)`, 501 output times on [0, 10] s, Tsit5
with a PID controller (rtol 1e-6, atol 1e-9). Measured side by side in one run:

- vehpc `monte_carlo` with the stacked layout and with the vmap layout: warm
  (best of several repeats after a warm-up call) and the first call (trace +
  compile + run);
- `scipy.integrate.solve_ivp` (RK45, same tolerances, `t_eval=ts`) in a Python
  loop over a subset of the same samples, scaled per sample to 2000;
- optionally (`--float32`, on by default in full mode) the stacked layout in
  float32, and in float64 with the samples sharded over two CPU devices
  (`JAX_NUM_CPU_DEVICES=2`), each in a subprocess.

It also checks that vehpc's trajectories agree with scipy's for the same
parameters, and profiles the solve: steps taken (diffrax stats) and time per step.

    python benchmarks/bench_monte_carlo.py [--quick]
"""

import argparse
import os
import subprocess
import textwrap

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import (  # noqa: E402
    ATOL,
    KS_BOUNDS,
    KU_BOUNDS,
    MS,
    MU,
    ROADS,
    RTOL,
    SINE_AMPLITUDE,
    SINE_PERIOD,
    STEP_HEIGHT,
    C,
    best_of,
    first_call,
    output_times,
    run_child,
    solve_scipy,
    table,
)

import vehpc as vp  # noqa: E402
from vehpc import _ensemble  # noqa: E402

N_SAMPLES = 2000
TARGET, GOAL = 500, 2000


def make_road(road: str):
    if road == "step":
        return vp.models.StepRoad(height=STEP_HEIGHT)
    return vp.models.SineRoad(amplitude=SINE_AMPLITUDE, period=SINE_PERIOD)


def make_problem(road: str, layout: str) -> vp.Problem:
    car = vp.models.QuarterCar(road=make_road(road))
    assert (float(car.ms), float(car.mu), float(car.c)) == (MS, MU, C)
    integrator = vp.Integrator(layout=layout)
    assert (integrator.rtol, integrator.atol) == (RTOL, ATOL)
    return vp.Problem(
        model=car,
        uncertain={"ks": vp.Uniform(*KS_BOUNDS), "ku": vp.Uniform(*KU_BOUNDS)},
        ts=jnp.asarray(output_times()),
        integrator=integrator,
    )


def run_mc(problem: vp.Problem, keep: bool = False) -> vp.MonteCarloResult:
    mc = vp.monte_carlo(
        problem,
        n=N_SAMPLES,
        sampler="lhs",
        key=jax.random.key(0),
        keep_trajectories=keep,
    )
    return jax.block_until_ready(mc)


# --- profile: the solve alone, with diffrax's step statistics ----------------


@eqx.filter_jit
def solve_with_stats(model, params, ts, integrator):
    """vehpc's own solve (`_ensemble.trajectories`, either layout), as
    `monte_carlo` runs it, returning diffrax's step statistics too."""
    columns = (params[:, 0], params[:, 1])
    ys, _, stats = _ensemble.trajectories(model, ("ks", "ku"), columns, ts, integrator)
    return ys, stats


def profile(problems, params, ys_mc, repeats):
    """Rows of the solver-profile table, one per layout."""
    rows = []
    for layout, problem in problems.items():
        args = (problem.model, params, problem.ts, problem.integrator)
        ys, stats = jax.block_until_ready(solve_with_stats(*args))
        same = float(jnp.max(jnp.abs(ys - ys_mc[layout])))
        seconds = best_of(
            lambda args=args: jax.block_until_ready(solve_with_stats(*args)), repeats
        )
        accepted = np.asarray(stats["num_accepted_steps"])
        rejected = np.asarray(stats["num_rejected_steps"])
        # A vmapped while loop runs until its slowest member is done: every
        # iteration costs a step for the whole batch.
        loop_steps = int(np.max(accepted + rejected))
        rows.append(
            [
                layout,
                f"{accepted.mean():.0f}",
                f"{rejected.mean():.0f}",
                loop_steps,
                seconds,
                seconds / loop_steps * 1e6,
                seconds / (loop_steps * len(params)) * 1e9,
                f"{same:.0e}",
            ]
        )
    return rows


# --- float32 ------------------------------------------------------------------

_CHILD = textwrap.dedent(
    """
    import json, sys, time
    import jax, jax.numpy as jnp, numpy as np
    import vehpc as vp
    repeats = int(sys.argv[1])
    roads = {
        "step": vp.models.StepRoad(height=0.2),
        "sine": vp.models.SineRoad(amplitude=0.1, period=1.0),
    }
    out = {}
    for name, road in roads.items():
        problem = vp.Problem(
            model=vp.models.QuarterCar(road=road),
            uncertain={"ks": vp.Uniform(360.0, 440.0),
                       "ku": vp.Uniform(1800.0, 2200.0)},
            ts=jnp.linspace(0.0, 10.0, 501),
        )
        def run():
            mc = vp.monte_carlo(problem, n=2000, sampler="lhs",
                                key=jax.random.key(0))
            return jax.block_until_ready(mc)
        mc = run()
        best = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            run()
            best = min(best, time.perf_counter() - t)
        out[name] = {"seconds": best, "dtype": str(mc.var.dtype),
                     "std_x1_end": float(mc.std[-1, 0])}
    print(json.dumps(out))
    """
)


def float32_times(repeats: int) -> dict:
    """Warm stacked-layout times in float32, from a subprocess without x64."""
    return child_times(repeats, JAX_ENABLE_X64="0")


def two_device_times(repeats: int) -> dict:
    """Warm stacked-layout times in float64 with the samples sharded over two CPU
    devices (`JAX_NUM_CPU_DEVICES=2`, one per core), from a subprocess."""
    return child_times(repeats, JAX_ENABLE_X64="1", JAX_NUM_CPU_DEVICES="2")


def child_times(repeats: int, **env_vars: str) -> dict:
    """Run `_CHILD`'s timing loop in a subprocess with `env_vars` set."""
    try:
        return run_child(_CHILD, [str(repeats)], 300, **env_vars)
    except subprocess.TimeoutExpired:
        return {"error": "timed out"}
    except RuntimeError as e:
        return {"error": str(e).splitlines()[-1]}


# --- accuracy -----------------------------------------------------------------


def rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Max over states of (max |a - b|) / (max |b|), over samples and times."""
    scale = np.max(np.abs(b), axis=(0, 1))
    return float(np.max(np.max(np.abs(a - b), axis=(0, 1)) / scale))


def run_road(road: str, args) -> dict:
    problems = {layout: make_problem(road, layout) for layout in ("stacked", "vmap")}
    ts = output_times()

    # Compile + first call, then warm timings, side by side.
    first, warm, mcs = {}, {}, {}
    for layout, problem in problems.items():
        first[layout], _ = first_call(lambda p=problem: run_mc(p))
        warm[layout] = best_of(lambda p=problem: run_mc(p), args.repeats)
        mcs[layout] = run_mc(problem, keep=True)

    # scipy on the first `n_sub` samples (the same values for both layouts).
    params = np.asarray(mcs["stacked"].samples)
    assert np.array_equal(params, np.asarray(mcs["vmap"].samples))
    sub = params[: args.n_sub]
    ys_sp, nfev = solve_scipy(road, sub, ts)  # doubles as the warm-up
    scipy_sub = best_of(lambda: solve_scipy(road, sub, ts), args.scipy_repeats, False)
    scipy_s = scipy_sub / args.n_sub * N_SAMPLES

    f32 = float32_times(args.repeats) if args.float32 else {}
    dev2 = two_device_times(args.repeats) if args.float32 else {}

    rows = [["scipy solve_ivp RK45 loop (extrapolated)", scipy_s, 1.0]]
    for layout in problems:
        rows.append([f"vehpc {layout}, warm", warm[layout], scipy_s / warm[layout]])
    for label, child in (("float32", f32), ("2 CPU devices (float64)", dev2)):
        if road in child:
            seconds = child[road]["seconds"]
            rows.append([f"vehpc stacked, warm, {label}", seconds, scipy_s / seconds])
        elif "error" in child:
            rows.append(
                [f"vehpc stacked, {label}: failed ({child['error']})", "-", "-"]
            )
    for layout in problems:
        rows.append(
            [
                f"vehpc {layout}, compile + first call",
                first[layout],
                scipy_s / first[layout],
            ]
        )

    # Accuracy: the same parameters through vehpc and scipy, and a tight reference.
    traj = {k: np.asarray(v.trajectories) for k, v in mcs.items()}
    ref_params = sub[: args.n_ref]
    ys_ref, _ = solve_scipy(
        road, ref_params, ts, method="DOP853", rtol=1e-12, atol=1e-14
    )
    n_ref = len(ref_params)
    x1_end = {k: v[: args.n_sub, -1, 0] for k, v in traj.items()}
    checks = [
        [
            f"max abs diff of x1 vs scipy ({args.n_sub} samples) [m]",
            *(
                f"{np.max(np.abs(traj[k][: args.n_sub, :, 0] - ys_sp[..., 0])):.2e}"
                for k in problems
            ),
            "-",
        ],
        [
            "max rel diff vs scipy, all states",
            *(f"{rel_diff(traj[k][: args.n_sub], ys_sp):.2e}" for k in problems),
            "-",
        ],
        [
            f"max rel error vs DOP853 rtol 1e-12 ({n_ref} samples)",
            *(f"{rel_diff(traj[k][:n_ref], ys_ref):.2e}" for k in problems),
            f"{rel_diff(ys_sp[:n_ref], ys_ref):.2e}",
        ],
        [
            f"std x1(t=10) over the {args.n_sub} samples",
            *(f"{np.std(x1_end[k], ddof=1):.9g}" for k in problems),
            f"{np.std(ys_sp[:, -1, 0], ddof=1):.9g}",
        ],
        [
            f"MC std x1(t=10), {N_SAMPLES} samples",
            *(f"{float(mcs[k].std[-1, 0]):.9g}" for k in problems),
            "-",
        ],
    ]
    if road in f32:
        checks.append(
            [
                f"MC std x1(t=10), {N_SAMPLES} samples, float32 stacked",
                f"{f32[road]['std_x1_end']:.7g}",
                "-",
                "-",
            ]
        )

    prof = profile(
        problems,
        mcs["stacked"].samples,
        {k: v.trajectories for k, v in mcs.items()},
        args.repeats,
    )
    prof.append(
        [
            "scipy RK45 (per sample)",
            "-",
            "-",
            f"~{np.mean(nfev) / 6:.0f} (nfev {np.mean(nfev):.0f})",
            scipy_sub / args.n_sub,
            scipy_sub / args.n_sub / (np.mean(nfev) / 6) * 1e6,
            scipy_sub / args.n_sub / (np.mean(nfev) / 6) * 1e9,
            "-",
        ]
    )
    overhead = {"mc": warm["stacked"], "solve": prof[0][4]}
    return {"rows": rows, "checks": checks, "profile": prof, "overhead": overhead}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="few repeats, small subset"
    )
    parser.add_argument(
        "--float32", action=argparse.BooleanOptionalAction, default=None
    )
    args = parser.parse_args(argv)
    args.repeats = 2 if args.quick else 5
    args.scipy_repeats = 1 if args.quick else 3
    args.n_sub = 8 if args.quick else 40
    args.n_ref = 2 if args.quick else 5
    if args.float32 is None:
        args.float32 = not args.quick

    jnp.zeros(()).block_until_ready()  # start the backend outside the timings
    print(
        f"# Monte Carlo, quarter car: {N_SAMPLES} LHS samples, 501 times on [0, 10] s, "
        f"Tsit5/RK45 rtol {RTOL:g} atol {ATOL:g}, float64, "
        f"{jax.devices()[0].platform} ({os.cpu_count()} cores)\n"
    )
    for road in ROADS:
        out = run_road(road, args)
        print(
            f"## {road} road\n\n"
            f"Seconds for {N_SAMPLES} samples (scipy: {args.n_sub} samples scaled); "
            f"target >= {TARGET}x scipy (goal {GOAL}x). Warm = best of "
            f"{args.repeats} after a warm-up call.\n"
        )
        print(
            table(
                ["method", f"s / {N_SAMPLES} samples", "speed-up vs scipy"], out["rows"]
            )
        )
        print("\nAgreement (same parameter values):\n")
        print(
            table(["check", "vehpc stacked", "vehpc vmap", "scipy RK45"], out["checks"])
        )
        print(
            "\nSolver profile (the solve alone, as vehpc does it; 'loop steps' is "
            "the number of while-loop iterations, the maximum over members for vmap):\n"
        )
        print(
            table(
                [
                    "layout",
                    "accepted",
                    "rejected",
                    "loop steps",
                    "solve s",
                    "us / step",
                    "ns / member-step",
                    "max abs diff to vehpc ys",
                ],
                out["profile"],
            )
        )
        mc_s, solve_s = out["overhead"]["mc"], out["overhead"]["solve"]
        print(
            f"\nStacked: monte_carlo warm {mc_s:.3g} s vs the solve alone "
            f"{solve_s:.3g} s; the rest ({mc_s - solve_s:+.3g} s) is sampling, "
            "moments, checks and dispatch (timed in separate calls, so noisy)."
        )
        print()


if __name__ == "__main__":
    main()
