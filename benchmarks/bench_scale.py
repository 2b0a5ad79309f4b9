"""Monte Carlo at scale: samples per second and peak memory against n and devices.

The quarter car on the sine road (Table 2's uniform inputs, t in [0, 10] s, 501
output times, float64), `vp.monte_carlo(..., sampler="random")` with statistics
only, for n = 10^4, 10^5, 10^6 samples, on one CPU device and sharded over two
(`JAX_NUM_CPU_DEVICES=2`); then, on one device, the same runs streaming a
histogram of every state at three times (50 bins) and keeping the first 100
trajectories. Each configuration runs in a fresh process, so its peak RSS is
its own; the time is that of a second, warm call (the first call compiles).
Run: `python benchmarks/bench_scale.py [--quick]`.
"""

import argparse
import textwrap

from _common import run_child

_CHILD = textwrap.dedent(
    """
    import json, resource, sys, time
    import jax, jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    import vehpc as vp
    n, what = int(sys.argv[1]), sys.argv[2]
    extra = {
        "statistics": {},
        "histogram": {"histogram": ([2.0, 5.0, 10.0], jnp.linspace(-0.5, 0.5, 51))},
        "keep 100": {"keep_trajectories": 100},
    }[what]
    problem = vp.Problem(
        vp.models.QuarterCar(road=vp.models.SineRoad(amplitude=0.1, period=1.0)),
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
        jnp.linspace(0.0, 10.0, 501),
    )
    def run(m):
        mc = vp.monte_carlo(problem, n=m, key=jax.random.key(1), **extra)
        return jax.block_until_ready(mc)
    run(4096)  # compile the default chunk's solve, for one or two devices
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    mc = run(n)
    seconds = time.perf_counter() - t
    print(json.dumps({
        "devices": len(jax.devices()),
        "seconds": seconds,
        "rss_compiled_mib": rss_before / 1024,
        "rss_peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "std_x1_end": float(mc.std[-1, 0]),
    }))
    """
)


def measure(n: int, devices: int, what: str = "statistics") -> dict:
    return run_child(_CHILD, [str(n), what], 1800, JAX_NUM_CPU_DEVICES=str(devices))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="n up to 10^5 only")
    args = parser.parse_args(argv)
    ns = (10_000, 100_000) if args.quick else (10_000, 100_000, 1_000_000)
    print(
        "### Monte Carlo scaling: quarter car, sine road, 501 times, float64, "
        "statistics only, default chunks (512 on one device, 4096 on two)\n"
    )
    print(
        "| n | devices | output | seconds (warm) | samples / s | peak RSS [MiB] | "
        "RSS after compile [MiB] | std x1(10) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    runs = [(n, d, "statistics") for n in ns for d in (1, 2)]
    runs += [(n, 1, what) for what in ("histogram", "keep 100") for n in ns[1:]]
    for n, devices, what in runs:
        r = measure(n, devices, what)
        print(
            f"| {n:,} | {r['devices']} | {what} | {r['seconds']:.2f} | "
            f"{n / r['seconds']:,.0f} | {r['rss_peak_mib']:.0f} | "
            f"{r['rss_compiled_mib']:.0f} | {r['std_x1_end']:.6f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
