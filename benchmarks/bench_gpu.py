"""Monte Carlo on a GPU against the CPU: samples per second and the speed-up.

The quarter car on the sine road (Table 2's uniform inputs, t in [0, 10] s, 501
output times), `vp.monte_carlo` with statistics only, unchanged code on each
backend: the CPU in one fresh process (`JAX_PLATFORMS=cpu`) and, when one is
present, the GPU in another (`JAX_PLATFORMS=cuda`), in float64 and float32. The
time is that of a second, warm call. The GPU needs a CUDA build of jaxlib
(`pip install -U "jax[cuda12]"`); without a GPU the script says so and prints
the CPU rows only. Run: `python benchmarks/bench_gpu.py [--n N] [--chunk C]`.
"""

import argparse
import subprocess
import sys
import textwrap

from _common import run_child, table

_CHILD = textwrap.dedent(
    """
    import json, sys, time
    import jax, jax.numpy as jnp
    jax.config.update("jax_enable_x64", sys.argv[3] == "float64")
    import vehpc as vp
    n, chunk = int(sys.argv[1]), int(sys.argv[2])
    problem = vp.Problem(
        vp.models.QuarterCar(road=vp.models.SineRoad(amplitude=0.1, period=1.0)),
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
        jnp.linspace(0.0, 10.0, 501),
    )
    def run():
        mc = vp.monte_carlo(problem, n=n, key=jax.random.key(1), chunk_size=chunk)
        return jax.block_until_ready(mc.std)
    run()
    t = time.perf_counter()
    std = run()
    seconds = time.perf_counter() - t
    print(json.dumps({
        "device": str(jax.devices()[0].device_kind),
        "seconds": seconds,
        "std_x1_end": float(std[-1, 0]),
    }))
    """
)


def _has_gpu() -> bool:
    probe = "import jax; print(len(jax.devices('gpu')))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=300
    )
    return out.returncode == 0 and out.stdout.strip() not in ("", "0")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="samples (1e5)")
    parser.add_argument("--chunk", type=int, default=16_384, help="chunk size")
    args = parser.parse_args(argv)
    platforms = ["cpu"] + (["cuda"] if _has_gpu() else [])
    if len(platforms) == 1:
        print("no GPU found: CPU rows only\n")
    rows, cpu = [], {}
    for dtype in ("float64", "float32"):
        for platform in platforms:
            r = run_child(
                _CHILD,
                [str(args.n), str(args.chunk), dtype],
                1800,
                JAX_PLATFORMS=platform,
            )
            rate = args.n / r["seconds"]
            if platform == "cpu":
                cpu[dtype] = rate
            rows.append(
                [
                    platform,
                    r["device"],
                    dtype,
                    r["seconds"],
                    rate,
                    rate / cpu[dtype],
                    r["std_x1_end"],
                ]
            )
    print(
        table(
            ["backend", "device", "dtype", "s", "samples/s", "x CPU", "std(x1), 10 s"],
            rows,
        )
    )


if __name__ == "__main__":
    main()
