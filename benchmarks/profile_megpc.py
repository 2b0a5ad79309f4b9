"""Where adaptive MEgPC's time goes, per quarter-car case (warm, best of 5).

Each `_Loop.run` call (the compiled window loop) is blocked until ready and
timed as the adaptive pass or the deferred re-solve; the host work of each
split is timed inside its callback. "rest" is the host setup and the result.

    .venv/bin/python benchmarks/profile_megpc.py [--restart NAME] [variant road inputs]
"""

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

from _common import table  # noqa: E402

import vehpc as vp  # noqa: E402
from vehpc._megpc import _adaptive  # noqa: E402
from vehpc.studies import quarter_car_problem  # noqa: E402

CASES = [("table2", "step", "uniform"), ("table2", "sine", "normal")]
CASES += [("stiff", "step", "normal")]
_times: dict = {}


def _timed_run(run):
    def wrapper(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = jax.block_until_ready(run(self, *args, **kwargs))
        key = "adaptive pass" if kwargs["checking"] else "re-solve"
        _times[key] = _times.get(key, 0.0) + time.perf_counter() - t0
        return out

    return wrapper


def _timed_split(split):
    def wrapper(self, *args):
        t0 = time.perf_counter()
        out = split(self, *args)
        _times["split host"] = _times.get("split host", 0.0) + time.perf_counter() - t0
        _times["splits"] = _times.get("splits", 0) + 1
        return out

    return wrapper


def main():
    _adaptive._Loop.run = _timed_run(_adaptive._Loop.run)
    _adaptive._Loop.split_in_place = _timed_split(_adaptive._Loop.split_in_place)
    args = sys.argv[1:]
    restart = "deferred"
    if args[:1] == ["--restart"]:
        restart, args = args[1], args[2:]
    cases = [tuple(args[i : i + 3]) for i in range(0, len(args), 3)] or CASES
    rows = []
    for variant, road, inputs in cases:
        problem = quarter_car_problem(road, inputs, variant)
        split = vp.AdaptiveSplitting(restart=restart)
        jax.block_until_ready(vp.megpc(problem, 3, split).std)
        best = None
        for _ in range(5):
            _times.clear()
            t0 = time.perf_counter()
            result = vp.megpc(problem, 3, split)
            jax.block_until_ready(result.std)
            total = time.perf_counter() - t0
            if best is None or total < best[0]:
                best = (total, dict(_times), len(result.elements))
        total, parts, n_el = best
        n = parts.get("splits", 0)
        host = parts.get("split host", 0.0)
        rest = total - parts["adaptive pass"] - parts.get("re-solve", 0.0)
        rows.append(
            [
                variant,
                road,
                inputs,
                n_el,
                total * 1e3,
                parts["adaptive pass"] * 1e3,
                n,
                host * 1e3,
                host / max(n, 1) * 1e3,
                parts.get("re-solve", 0.0) * 1e3,
                rest * 1e3,
            ]
        )
    headers = ["variant", "road", "inputs", "elements", "total ms"]
    headers += ["adaptive pass ms", "splits", "split host ms", "per split ms"]
    headers += ["re-solve ms", "rest ms"]
    print(table(headers, rows))


if __name__ == "__main__":
    main()
