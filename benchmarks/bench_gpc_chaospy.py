"""gPC of the quarter car: vehpc against chaospy + scipy on the same nodes.

Order 3 in `ks ~ U(360, 440)`, `ku ~ U(1800, 2200)` (10 terms), 501 output times
on [0, 10] s, rtol 1e-6, atol 1e-9. Two collocation rules:

- ECM (vehpc's default, 10 nodes): chaospy has no ECM, so the chaospy user gets
  vehpc's nodes (mapped to physical values), solves each with
  `scipy.integrate.solve_ivp` (RK45, `t_eval=ts`) and fits the orthonormal
  expansion with `chaospy.fit_regression`;
- Gauss (16 nodes): `chaospy.generate_quadrature(3, joint, rule="gaussian")` and
  `chaospy.fit_quadrature` against `vp.gpc(problem, order=3, nodes="gauss")`.

Mean and std are compared (end to end, and with chaospy fitting vehpc's own
solutions, which isolates the projection). Timings, side by side in one run:

- warm: best of several repeats after a warm-up call. vehpc caches its design,
  so the chaospy pipeline reuses its expansion and quadrature too (their
  construction is shown separately as "setup");
- cold: a fresh `python -c` process timed from before its first import
  (import + trace + compile + run), for vehpc, for vehpc with JAX's persistent
  compilation cache (second run shown), and for the chaospy + scipy pipeline.

    python benchmarks/bench_gpc_chaospy.py [--quick]
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import (  # noqa: E402
    ATOL,
    KS_BOUNDS,
    KU_BOUNDS,
    ROADS,
    RTOL,
    SINE_AMPLITUDE,
    SINE_PERIOD,
    STEP_HEIGHT,
    best_of,
    chaospy_gpc,
    output_times,
    table,
)

import vehpc as vp  # noqa: E402

ORDER = 3
TARGET = 50
HERE = os.path.dirname(os.path.abspath(__file__))


def make_problem(road: str) -> vp.Problem:
    if road == "step":
        surface = vp.models.StepRoad(height=STEP_HEIGHT)
    else:
        surface = vp.models.SineRoad(amplitude=SINE_AMPLITUDE, period=SINE_PERIOD)
    integrator = vp.Integrator()
    assert (integrator.rtol, integrator.atol) == (RTOL, ATOL)
    return vp.Problem(
        model=vp.models.QuarterCar(road=surface),
        uncertain={"ks": vp.Uniform(*KS_BOUNDS), "ku": vp.Uniform(*KU_BOUNDS)},
        ts=jnp.asarray(output_times()),
        integrator=integrator,
    )


def run_vehpc(problem: vp.Problem, rule: str) -> vp.GPCResult:
    pc = vp.gpc(problem, order=ORDER, nodes=rule)
    jax.block_until_ready((pc.mean, pc.std))
    return pc


def max_rel(a: np.ndarray, b: np.ndarray) -> float:
    """Max over states of max |a - b| / max |b| (over times)."""
    scale = np.max(np.abs(b), axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    return float(np.max(np.max(np.abs(a - b), axis=0) / scale))


# --- warm ---------------------------------------------------------------------


def warm(road: str, args) -> dict:
    problem = make_problem(road)
    out = {}
    for rule in ("ecm", "gauss"):
        first = time.perf_counter()
        pc = run_vehpc(problem, rule)
        first = time.perf_counter() - first
        vehpc_s = best_of(lambda r=rule: run_vehpc(problem, r), args.repeats)
        nodes = np.asarray(problem.from_standard(pc.nodes))

        cp = chaospy_gpc(road, ORDER, rule, nodes)  # warm-up; builds the setup
        stages = {k: np.inf for k in cp["seconds"]}
        total = np.inf
        for _ in range(args.repeats):
            start = time.perf_counter()
            run = chaospy_gpc(road, ORDER, rule, nodes, setup=cp["setup"])
            total = min(total, time.perf_counter() - start)
            stages = {k: min(v, run["seconds"][k]) for k, v in stages.items()}
        stages["setup"] = cp["seconds"]["setup"]

        # The same nodes? (Gauss: chaospy's own; match them to vehpc's order.)
        order = np.argmin(
            np.linalg.norm(cp["nodes"][:, None, :] - nodes[None], axis=-1), axis=1
        )
        node_diff = float(np.max(np.abs(cp["nodes"] - nodes[order])))
        assert sorted(order) == list(range(len(nodes))), "node sets differ"
        # Projection alone: chaospy fitted to vehpc's own solutions.
        proj = chaospy_gpc(
            road,
            ORDER,
            rule,
            nodes,
            setup=cp["setup"],
            evals=np.asarray(pc.evaluations)[order],
        )
        mean, std = np.asarray(pc.mean), np.asarray(pc.std)
        out[rule] = {
            "vehpc": vehpc_s,
            "first": first,
            "chaospy": total,
            "stages": stages,
            "n_nodes": len(nodes),
            "nodes": nodes,
            "checks": [
                rule,
                len(nodes),
                f"{node_diff:.1e}",
                f"{np.max(np.abs(mean - cp['mean'])):.2e}",
                f"{np.max(np.abs(std - cp['std'])):.2e}",
                f"{max_rel(std, cp['std']):.2e}",
                f"{np.max(np.abs(mean - proj['mean'])):.1e}",
                f"{np.max(np.abs(std - proj['std'])):.1e}",
                f"{std[-1, 0]:.9g}",
                f"{cp['std'][-1, 0]:.9g}",
            ],
        }
    return out


# --- cold ---------------------------------------------------------------------

_VEHPC_COLD = textwrap.dedent(
    """
    import time
    start = time.perf_counter()
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import vehpc as vp
    imported = time.perf_counter()
    problem = vp.Problem(
        model=vp.models.QuarterCar(road=vp.models.StepRoad(height={height!r})),
        uncertain={{"ks": vp.Uniform{ks!r}, "ku": vp.Uniform{ku!r}}},
        ts=jnp.linspace({t0!r}, {t1!r}, {n!r}),
    )
    pc = vp.gpc(problem, order={order!r})
    jax.block_until_ready((pc.mean, pc.std))
    done = time.perf_counter()
    print(json.dumps({{"import": imported - start, "total": done - start,
                      "std_end": float(pc.std[-1, 0])}}))
    """
)

_CHAOSPY_COLD = textwrap.dedent(
    """
    import time
    start = time.perf_counter()
    import json, sys
    sys.path.insert(0, {here!r})
    import numpy as np
    import chaospy
    from _common import chaospy_gpc
    imported = time.perf_counter()
    nodes = np.asarray(json.loads(sys.argv[1]))
    out = chaospy_gpc("step", {order!r}, "ecm", nodes)
    done = time.perf_counter()
    print(json.dumps({{"import": imported - start, "total": done - start,
                      "std_end": float(out["std"][-1, 0])}}))
    """
)


def _vehpc_code() -> str:
    t = output_times()
    return _VEHPC_COLD.format(
        height=STEP_HEIGHT,
        ks=KS_BOUNDS,
        ku=KU_BOUNDS,
        t0=float(t[0]),
        t1=float(t[-1]),
        n=len(t),
        order=ORDER,
    )


def cold_run(code: str, argv=(), env=None) -> dict:
    """One fresh interpreter; its own timings plus the process's wall time."""
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", code, *argv],
        capture_output=True,
        text=True,
        env=dict(os.environ, **(env or {})),
        timeout=300,
        cwd=HERE,
    )
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"cold run failed:\n{proc.stderr}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["wall"] = wall
    return result


def best_cold(code, repeats, argv=(), env=None) -> dict:
    runs = [cold_run(code, argv, env) for _ in range(max(1, repeats))]
    return min(runs, key=lambda r: r["total"])


def cold(nodes: np.ndarray, args) -> dict:
    vehpc_code = _vehpc_code()
    # Without the persistent cache (`VEHPC_COMPILATION_CACHE=0`), then with
    # vehpc's default one in an empty folder: the first run fills it.
    off = {"VEHPC_COMPILATION_CACHE": "0"}
    out = {"vehpc": best_cold(vehpc_code, args.cold_repeats, env=off)}
    cache_dir = tempfile.mkdtemp(prefix="vehpc-jax-cache-")
    try:
        env = {"VEHPC_COMPILATION_CACHE": cache_dir}
        out["cache_fill"] = cold_run(vehpc_code, env=env)
        out["cache_fill"]["entries"] = len(os.listdir(cache_dir))
        out["cache"] = best_cold(vehpc_code, args.cache_repeats, env=env)
        out["cache"]["entries"] = len(os.listdir(cache_dir))
    finally:
        shutil.rmtree(cache_dir, ignore_errors=True)
    code = _CHAOSPY_COLD.format(here=HERE, order=ORDER)
    out["chaospy"] = best_cold(
        code, args.cold_repeats, argv=[json.dumps(nodes.tolist())]
    )
    return out


# --- report -------------------------------------------------------------------


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few repeats")
    parser.add_argument("--no-cold", action="store_true", help="skip the subprocesses")
    args = parser.parse_args(argv)
    args.repeats = 2 if args.quick else 7
    args.cold_repeats = 1 if args.quick else 2
    args.cache_repeats = 1 if args.quick else 2

    jnp.zeros(()).block_until_ready()  # start the backend outside the timings
    print(
        f"# gPC order {ORDER}, quarter car, 2 uniform inputs, 501 times on [0, 10] s, "
        f"rtol {RTOL:g} atol {ATOL:g}, float64, {jax.devices()[0].platform} "
        f"({os.cpu_count()} cores)\n"
    )
    results = {road: warm(road, args) for road in ROADS}
    colds = None if args.no_cold else cold(results["step"]["ecm"]["nodes"], args)

    for road in ROADS:
        res = results[road]
        ecm, gauss = res["ecm"], res["gauss"]
        rows = []
        c_cold = colds["chaospy"]["total"] if colds and road == "step" else None

        def ratio(a, b):
            return a / b if (a is not None and b is not None) else "-"

        for rule, r in (("ECM", ecm), ("Gauss", gauss)):
            cold_c = c_cold if rule == "ECM" else None
            cold_v = colds["vehpc"]["total"] if cold_c else None
            rows.append(
                [
                    f"chaospy + scipy RK45, {rule} ({r['n_nodes']} nodes)",
                    r["chaospy"],
                    cold_c if cold_c else "-",
                    1.0,
                    1.0 if cold_c else "-",
                ]
            )
            rows.append(
                [
                    f"vehpc gpc, {rule}",
                    r["vehpc"],
                    cold_v if cold_v else "-",
                    r["chaospy"] / r["vehpc"],
                    ratio(cold_c, cold_v),
                ]
            )
            if cold_c:
                rows.append(
                    [
                        "vehpc gpc, ECM, persistent cache (2nd+ run)",
                        "-",
                        colds["cache"]["total"],
                        "-",
                        ratio(cold_c, colds["cache"]["total"]),
                    ]
                )
        print(
            f"## {road} road\n\n"
            f"Warm: best of {args.repeats} after a warm-up (chaospy reuses its "
            f"expansion and quadrature). Cold: a fresh process, from before its "
            f"first import. Target: warm >= {TARGET}x chaospy + scipy.\n"
        )
        print(
            table(
                ["method", "warm s", "cold s", "warm speed-up", "cold speed-up"], rows
            )
        )
        print("\nWhere the time goes (seconds; warm, best per stage):\n")
        stage_rows = []
        for rule, r in (("ECM", ecm), ("Gauss", gauss)):
            s = r["stages"]
            stage_rows.append(
                [
                    f"chaospy + scipy, {rule}",
                    s["setup"],
                    s["solves"],
                    s["fit"],
                    s["moments"],
                    s["solves"] / r["vehpc"],
                    r["first"],
                ]
            )
        print(
            table(
                [
                    "pipeline",
                    "setup (expansion, quadrature)",
                    "scipy solves",
                    "fit",
                    "E + Std",
                    "vehpc speed-up vs the solves alone",
                    "vehpc first call in-process s",
                ],
                stage_rows,
            )
        )
        print("\nAgreement with chaospy (max over times and states):\n")
        print(
            table(
                [
                    "rule",
                    "nodes",
                    "node diff",
                    "mean abs diff",
                    "std abs diff",
                    "std rel diff",
                    "mean diff, same solutions",
                    "std diff, same solutions",
                    "vehpc std x1(10)",
                    "chaospy std x1(10)",
                ],
                [ecm["checks"], gauss["checks"]],
            )
        )
        print()

    if colds:
        print("## cold runs, step road, ECM (seconds)\n")
        rows = []
        names = {
            "vehpc": "vehpc, no persistent cache",
            "cache_fill": "vehpc, persistent cache, 1st run (fills it)",
            "cache": "vehpc, persistent cache, 2nd+ run",
            "chaospy": "chaospy + scipy",
        }
        for key, name in names.items():
            if key in colds:
                c = colds[key]
                rows.append(
                    [
                        name,
                        c["import"],
                        c["total"] - c["import"],
                        c["total"],
                        c["wall"],
                        c.get("entries", "-"),
                        f"{c['std_end']:.9g}",
                    ]
                )
        print(
            table(
                [
                    "process",
                    "imports",
                    "build + compile + run",
                    "total",
                    "process wall",
                    "cache entries",
                    "std x1(10)",
                ],
                rows,
            )
        )


if __name__ == "__main__":
    main()
