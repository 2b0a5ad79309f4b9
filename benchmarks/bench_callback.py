"""What a host callback costs inside a compiled loop, and whether JAX's
persistent compilation cache keeps a program that has one.

A `lax.while_loop` of 50 windows, each a small diffrax solve (640 states,
Tsit5) followed by a `jax.pure_callback` with one result and 0, 1, 2 or 10 extra
operands of shape (16, 10, 10); best of 5, warm. Then two jitted functions,
one with a callback and one without, compiled with a fresh cache directory:
which of them the cache holds afterwards.

    .venv/bin/python benchmarks/bench_callback.py
"""

import os
import tempfile
import time

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
from _common import table

jax.config.update("jax_enable_x64", True)

WINDOWS = 50
TERM = dfx.ODETerm(lambda t, y, k: -k * y)
CONTROLLER = dfx.PIDController(rtol=1e-10, atol=1e-12)


def _loop(extra: int, with_callback: bool):
    def host(y, *_):
        return np.asarray(y)

    @jax.jit
    def run(y, operands):
        def window(state):
            i, y = state
            t0 = i * 0.2
            sol = dfx.diffeqsolve(TERM, dfx.Tsit5(), t0, t0 + 0.2, 0.01, y, 1.0,
                                  stepsize_controller=CONTROLLER)  # fmt: skip
            y = sol.ys[-1]
            if with_callback:
                shape = jax.ShapeDtypeStruct(y.shape, y.dtype)
                y = jax.pure_callback(host, shape, y, *operands[:extra])
            return i + 1, y

        return jax.lax.while_loop(lambda s: s[0] < WINDOWS, window, (0, y))[1]

    return run


def _best(fn, *args, repeats: int = 5) -> float:
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def _cached_names() -> list[str]:
    """Which of two fresh programs, with and without a callback, the persistent
    cache writes."""
    with tempfile.TemporaryDirectory() as folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

        @jax.jit
        def with_callback(x):
            shape = jax.ShapeDtypeStruct(x.shape, x.dtype)
            return jnp.sin(jax.pure_callback(np.asarray, shape, x))

        @jax.jit
        def without_callback(x):
            return jnp.cos(x) * 3.0

        jax.block_until_ready(
            (with_callback(jnp.ones(3)), without_callback(jnp.ones(3)))
        )
        names = os.listdir(folder)
        jax.config.update("jax_compilation_cache_dir", None)
    return [
        name
        for name in ("with_callback", "without_callback")
        if any(f"jit_{name}-" in entry for entry in names)
    ]


def main():
    y = jnp.ones(640)
    operands = [jnp.zeros((16, 10, 10)) for _ in range(10)]
    base = _best(_loop(0, False), y, operands)
    rows = [["none", base * 1e3, ""]]
    for extra in (0, 1, 2, 10):
        seconds = _best(_loop(extra, True), y, operands)
        rows.append(
            [f"{extra + 1} operands", seconds * 1e3, (seconds - base) / WINDOWS * 1e3]
        )
    print(f"{WINDOWS} windows of a diffrax solve, one callback each\n")
    print(table(["callback", "loop ms", "per callback ms"], rows))
    print(
        f"\npersistently cached: {_cached_names()} (of with_callback, without_callback)"
    )


if __name__ == "__main__":
    main()
