"""First calls under two settings of what vehpc compiles.

- `--compare emitters` (default): XLA's CPU kernel emitters against its fusion
  emitters. `import vehpc` adds `--xla_cpu_use_fusion_emitters=false` to
  `XLA_FLAGS` (`VEHPC_XLA_FLAGS=0` leaves it out).
- `--compare clip-floor`: diffrax's clip floor (`t1` less 100 ULPs) traced as
  equinox's 100 calls of `prevbefore` against one link (`vehpc._clip_floor`;
  the children of the first setting trace without it).

Each row is a fresh process without the persistent compilation cache,
alternated between the two settings round by round; medians. "first s" is the
first call with its compiles (imports excluded), "XLA s" the backend compile
seconds (`jax.monitoring`), "max rel diff" the largest difference of the
call's std between the two settings, relative to its largest value.

    .venv/bin/python benchmarks/bench_compile.py [--compare emitters|clip-floor]
        [--rounds N]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

from _common import table

CALL = """
import hashlib, json, sys, time
import jax
xla = [0.0]
jax.monitoring.register_event_duration_secs_listener(
    lambda name, s, **kw: xla.__setitem__(0, xla[0] + s)
    if name == "/jax/core/compile/backend_compile_duration" else None
)
jax.config.update("jax_enable_x64", True)
import numpy as np
import vehpc as vp
{prelude}
from vehpc.studies import quarter_car_problem
p = quarter_car_problem({road!r}, {law!r}, {variant!r})
t0 = time.perf_counter()
r = {call}
std = np.asarray(jax.block_until_ready(r.std))
print(json.dumps({{"first": time.perf_counter() - t0, "xla": xla[0],
                  "std": std.ravel().tolist()}}))
"""
CALLS = {
    "SMC 2000": "vp.monte_carlo(p, 2000, key=jax.random.key(0))",
    "gPC P=3": "vp.gpc(p, 3)",
    "MEgPC P=3": "vp.megpc(p, 3, vp.AdaptiveSplitting())",
}
CASES = [("step", "uniform", "table2"), ("sine", "normal", "table2")]
CASES += [("step", "normal", "stiff")]
# Per comparison, its two settings: (environment, code run after `import vehpc`).
UNCHAINED = (
    "import contextlib, vehpc._ensemble\n"
    "vehpc._ensemble.short_clip_floor = contextlib.nullcontext"
)
COMPARISONS = {
    "emitters": {
        "fusion emitters": ({"VEHPC_XLA_FLAGS": "0"}, ""),
        "kernel emitters": ({}, ""),
    },
    "clip-floor": {"100 links": ({}, UNCHAINED), "1 link": ({}, "")},
}


def _run(case, call: str, setting: tuple) -> dict:
    road, law, variant = case
    extra, prelude = setting
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(VEHPC_COMPILATION_CACHE="0", **extra)
    code = CALL.format(road=road, law=law, variant=variant, call=call, prelude=prelude)
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env
    )
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", choices=tuple(COMPARISONS), default="emitters")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    settings = COMPARISONS[args.compare]
    runs: dict = {}
    for _ in range(args.rounds):
        for case in CASES:
            for name, call in CALLS.items():
                for setting, how in settings.items():
                    key = (case, name, setting)
                    runs.setdefault(key, []).append(_run(case, call, how))
    rows = []
    for case in CASES:
        for name in CALLS:
            a, b = (runs[(case, name, s)] for s in settings)
            first = [statistics.median(r["first"] for r in x) for x in (a, b)]
            xla = [statistics.median(r["xla"] for r in x) for x in (a, b)]
            sa, sb = a[0]["std"], b[0]["std"]
            diff = max(abs(u - v) for u, v in zip(sa, sb, strict=True))
            rel = diff / max(abs(u) for u in sa)
            rows.append(
                [f"{case[2]} {case[0]} {case[1]}", name, *first, first[1] / first[0]]
                + [*xla, rel]
            )
    one, two = settings
    heads = ["case", "call", f"first s, {one}", f"first s, {two}", f"{two} / {one}"]
    heads += [f"XLA s, {one}", f"XLA s, {two}", "max rel diff"]
    print(table(heads, rows))
    ratios = []
    for case in CASES:
        row = [f"{case[2]} {case[0]} {case[1]}"]
        for setting in settings:
            first = {
                name: statistics.median(r["first"] for r in runs[(case, name, setting)])
                for name in CALLS
            }
            row.append(first["MEgPC P=3"] / first["SMC 2000"])
        ratios.append(row)
    print("\nMEgPC's first call over SMC's:\n")
    print(table(["case", *settings], ratios))


if __name__ == "__main__":
    main()
