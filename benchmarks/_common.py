"""Shared pieces of the benchmarks: the scipy reference solver, timing, tables.

This module imports neither JAX nor vehpc, so the cold chaospy + scipy pipeline
of `bench_gpc_chaospy.py` can use it in a subprocess without paying for them.
"""

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp

# The quarter car's fixed parameters (vehpc.models.QuarterCar's defaults, paper
# Table 2) and the two roads of the benchmarks. The scripts check that these
# match the vehpc model they time.
MS, MU, C = 20.0, 40.0, 600.0
STEP_HEIGHT = 0.2
SINE_AMPLITUDE, SINE_PERIOD = 0.1, 1.0
ROADS = ("step", "sine")
# The uncertain inputs: ks ~ U(360, 440) N/m^3, ku ~ U(1800, 2200) N/m.
KS_BOUNDS, KU_BOUNDS = (360.0, 440.0), (1800.0, 2200.0)

# Integrator defaults of vehpc.Integrator, used for scipy as well.
RTOL, ATOL = 1e-6, 1e-9
T0, T1, N_TIMES = 0.0, 10.0, 501


def output_times() -> np.ndarray:
    return np.linspace(T0, T1, N_TIMES)


def quarter_car_rhs(road: str, c: float = C) -> Callable:
    """The quarter car's vector field `f(t, y, ks, ku)` in plain Python floats.

    Scalar `math` is the fastest way to write a 4-state right-hand side for
    `solve_ivp` (NumPy array arithmetic on 4 numbers costs more in overhead).
    """
    if road == "step":

        def z(t):
            return STEP_HEIGHT if t >= 0.0 else 0.0

    elif road == "sine":
        omega = 2.0 * math.pi / SINE_PERIOD

        def z(t):
            return SINE_AMPLITUDE * math.sin(omega * t)

    else:
        raise ValueError(f"road must be one of {ROADS}, got {road!r}")

    def rhs(t, y, ks, ku):
        x1, v1, x2, v2 = y
        spring = ks * (x1 - x2) ** 3
        damper = c * (v1 - v2)
        tyre = ku * (z(t) - x2)
        return [v1, -(spring + damper) / MS, v2, (spring + damper + tyre) / MU]

    return rhs


def solve_scipy(
    road: str,
    params: np.ndarray,
    ts: np.ndarray,
    *,
    method: str = "RK45",
    rtol: float = RTOL,
    atol: float = ATOL,
    c: float = C,
) -> tuple[np.ndarray, np.ndarray]:
    """`solve_ivp` once per row `(ks, ku)` of `params`, saved at `ts`, with
    damping `c` (Table 2's by default).

    Returns the trajectories `(n, len(ts), 4)` and the RHS evaluations per solve.
    """
    rhs = quarter_car_rhs(road, c)
    ys, nfev = [], []
    for ks, ku in np.asarray(params, dtype=float):
        sol = solve_ivp(
            rhs,
            (ts[0], ts[-1]),
            np.zeros(4),
            method=method,
            t_eval=ts,
            rtol=rtol,
            atol=atol,
            args=(float(ks), float(ku)),
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed for ks={ks}, ku={ku}: {sol.message}")
        ys.append(sol.y.T)
        nfev.append(sol.nfev)
    return np.stack(ys), np.asarray(nfev)


def chaospy_gpc(
    road: str,
    order: int,
    rule: str,
    nodes: np.ndarray | None = None,
    *,
    setup=None,
    evals: np.ndarray | None = None,
) -> dict:
    """gPC as a chaospy user does it: scipy solves at the nodes, chaospy fits.

    - `rule="ecm"`: `nodes` (physical, `(n, 2)`) are given; least squares
      (`chaospy.fit_regression`, here square, so interpolation).
    - `rule="gauss"`: `chaospy.generate_quadrature(order, joint, rule="gaussian")`
      and `chaospy.fit_quadrature`.

    `setup` (from a previous call's result) reuses the joint, the orthonormal
    expansion and the quadrature; `evals` replaces the scipy solves (to compare
    projections alone). Returns mean, std, nodes, setup and per-stage seconds.
    """
    import chaospy

    seconds = {}
    start = time.perf_counter()
    if setup is None:
        joint = chaospy.J(chaospy.Uniform(*KS_BOUNDS), chaospy.Uniform(*KU_BOUNDS))
        expansion = chaospy.generate_expansion(order, joint, normed=True)
        weights = None
        if rule == "gauss":
            nodes_t, weights = chaospy.generate_quadrature(
                order, joint, rule="gaussian"
            )
            nodes = nodes_t.T
        setup = {"joint": joint, "expansion": expansion, "weights": weights}
        if rule == "gauss":
            setup["nodes"] = nodes
    elif rule == "gauss":
        nodes = setup["nodes"]
    joint, expansion, weights = setup["joint"], setup["expansion"], setup["weights"]
    seconds["setup"] = time.perf_counter() - start

    start = time.perf_counter()
    if evals is None:
        evals, _ = solve_scipy(road, nodes, output_times())
    seconds["solves"] = time.perf_counter() - start

    shape = evals.shape[1:]
    start = time.perf_counter()
    if rule == "gauss":
        # Flattened to (nodes, times * states): chaospy 4.3's fit_quadrature
        # returns wrong coefficients for evaluations with more than two axes.
        flat = evals.reshape(len(evals), -1)
        model = chaospy.fit_quadrature(expansion, nodes.T, weights, flat)
    else:
        model = chaospy.fit_regression(expansion, nodes.T, evals)
    seconds["fit"] = time.perf_counter() - start

    start = time.perf_counter()
    mean = chaospy.E(model, joint)
    std = chaospy.Std(model, joint)
    seconds["moments"] = time.perf_counter() - start
    return {
        "mean": np.asarray(mean).reshape(shape),
        "std": np.asarray(std).reshape(shape),
        "nodes": np.asarray(nodes),
        "evals": evals,
        "setup": setup,
        "seconds": seconds,
    }


def best_of(fn: Callable[[], object], repeats: int, warmup: bool = True) -> float:
    """Minimum wall time of `repeats` calls of `fn` (after one untimed call).

    `fn` must block until its result is ready (`jax.block_until_ready`).
    """
    if warmup:
        fn()
    times = []
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def times_of_each(fns: dict, repeats: int) -> dict:
    """Seconds of `repeats` calls of every function of `fns` (name -> function),
    their calls taken in turn (one call of each per round, after one untimed
    call of each), so that a machine whose speed drifts during the run slows
    all of them alike and their ratios keep."""
    for fn in fns.values():
        fn()
    times = {name: [] for name in fns}
    for _ in range(max(1, repeats)):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return times


def best_of_each(fns: dict, repeats: int) -> dict:
    """`best_of` of every function of `fns`, taken in turn (`times_of_each`)."""
    return {name: min(t) for name, t in times_of_each(fns, repeats).items()}


def first_call(fn: Callable[[], object]) -> tuple[float, object]:
    """Wall time and result of one call of `fn`."""
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A markdown table; floats are written with 4 significant digits."""

    def cell(x):
        if isinstance(x, float):
            if x == 0.0 or 1e-3 <= abs(x) < 1e5:
                return f"{x:.4g}"
            return f"{x:.3e}"
        return str(x)

    lines = [
        "| " + " | ".join(headers) + " |",
        "|" + "|".join("---" for _ in headers) + "|",
    ]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def small_loop_flags(size: int) -> str:
    """`XLA_FLAGS` that set XLA's CPU threshold for compiling a while loop as
    one function to `size` bytes an iteration (its default: 1024)."""
    threshold = "xla_cpu_small_while_loop_byte_threshold"
    return f"--xla_backend_extra_options={threshold}={size}"


def child_stdout(
    args: Sequence[str],
    env: dict,
    *,
    cwd: str | None = None,
    timeout: float | None = None,
    what: str = "the child process",
) -> str:
    """Run `args` with the environment `env`.

    **Returns:** its standard output.
    **Raises:** `subprocess.TimeoutExpired`, or `RuntimeError` naming `what`,
    with the end of its stderr, when it fails.
    """
    proc = subprocess.run(
        list(args), capture_output=True, text=True, env=env, cwd=cwd, timeout=timeout
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{what} failed:\n{proc.stderr.strip()[-3000:]}")
    return proc.stdout


def last_json(stdout: str):
    """The JSON value on the last line of a child's output."""
    return json.loads(stdout.strip().splitlines()[-1])


def run_child(code: str, args: Sequence[str], timeout: float, **env_vars: str):
    """Run `python -c code *args` with `env_vars` added to the environment.

    **Returns:** the JSON value on the child's last line of output.
    **Raises:** as `child_stdout`.
    """
    command = [sys.executable, "-c", code, *args]
    env = dict(os.environ, **env_vars)
    return last_json(child_stdout(command, env, timeout=timeout))


def checkout_env(path: str | None, cache: str = "0") -> dict:
    """This process's environment without JAX's settings, with vehpc's
    persistent cache in the folder `cache` (`"0"`: off) and vehpc imported
    from the source folder `path` (`None`: this checkout's install)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["VEHPC_COMPILATION_CACHE"] = cache
    if path is not None:
        env["PYTHONPATH"] = os.path.abspath(path)
    return env


def run_checkout(code: str, path: str | None = None) -> list:
    """Run `python -c code` in a fresh process without JAX's settings or the
    persistent cache, importing vehpc from the source folder `path` (e.g. a
    `git worktree` of an earlier commit; `None`: this checkout's install).
    The child prints a JSON list whose first entry is `vehpc.__file__`.

    **Returns:** the list's other entries (where vehpc came from goes to
    stderr). **Raises:** as `child_stdout`.
    """
    # From a folder of its own: `python -c` puts the working folder first on
    # the path, where a checkout's `vehpc` would win over `path`.
    out = child_stdout(
        [sys.executable, "-c", code], checkout_env(path), cwd=tempfile.gettempdir()
    )
    where, *rest = last_json(out)
    print(f"vehpc from {os.path.dirname(where)}", file=sys.stderr)
    return rest
