"""Warm calls with glibc's thresholds set by `import vehpc` and left alone.

Each round starts two fresh processes per case, one with `VEHPC_MALLOC` on
(the default) and one with it off, in turn; each times `--repeats` warm calls
of adaptive MEgPC P=3 (theta1 = 1e-3, alpha = 0.5), SMC with 2000 random
samples and gPC P=3 on the quarter-car case (each after two calls), and counts
the minor page faults of each call. It prints, per case, method and setting,
the best ms of all calls and each process's median ms and median faults per
call, in the order run. Whether a process without the thresholds faults
depends on how its heap lies, so a setting is judged over several processes,
not one.

    .venv/bin/python benchmarks/bench_malloc.py [--rounds N] [--repeats N] [CASE ...]

Each CASE is `variant/road/inputs` of `vehpc.studies.quarter_car_problem`
(default Table 2 step/uniform and the stiff variant's step/normal).
"""

import argparse

import numpy as np
from _common import run_child, table

_CHILD = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import vehpc
from vehpc.studies import _quarter_car as studies

variant, road, inputs = sys.argv[1].split("/")
repeats = int(sys.argv[2])
problem = studies.quarter_car_problem(road, inputs, variant)
key = jax.random.key(0)
calls = {
    "MEgPC": lambda: vehpc.megpc(problem, 3, studies.MEGPC),
    "SMC 2000": lambda: vehpc.monte_carlo(problem, 2000, sampler="random", key=key),
    "gPC": lambda: vehpc.gpc(problem, 3),
}
out = {"tuned": vehpc._malloc.tuned}
for name, call in calls.items():
    for _ in range(2):
        jax.block_until_ready(call().std)
    runs = []
    for _ in range(repeats):
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        start = time.perf_counter()
        jax.block_until_ready(call().std)
        seconds = time.perf_counter() - start
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
        runs.append((seconds, faults))
    out[name] = runs
print(json.dumps(out))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    cases = args.cases or ["table2/step/uniform", "stiff/step/normal"]
    settings = {"on": "1", "off": "0"}
    rows = []
    for case in cases:
        runs = {s: [] for s in settings}
        for _ in range(args.rounds):
            for setting, value in settings.items():
                out = run_child(
                    _CHILD, [case, str(args.repeats)], 900, VEHPC_MALLOC=value
                )
                assert out.pop("tuned") == (setting == "on")
                runs[setting].append(out)
        for method in runs["on"][0]:
            for setting in settings:
                per_process = [np.asarray(r[method]) for r in runs[setting]]
                ms = [np.median(p[:, 0]) * 1e3 for p in per_process]
                faults = [int(np.median(p[:, 1])) for p in per_process]
                best = min(p[:, 0].min() for p in per_process) * 1e3
                rows.append(
                    [case, method, setting, best, " ".join(f"{m:.3g}" for m in ms)]
                    + [" ".join(map(str, faults))]
                )
    headers = ["case", "method", "VEHPC_MALLOC", "best ms", "median ms by process"]
    headers += ["median faults / call by process"]
    print(f"{args.rounds} rounds, {args.repeats} warm calls a process\n")
    print(table(headers, rows))


if __name__ == "__main__":
    main()
