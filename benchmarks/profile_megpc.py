"""Where adaptive MEgPC's time goes, per quarter-car case (warm, best of 5).

Each call of the compiled window loop (`_advance`) is blocked until ready and
timed: "calls" counts them, "in calls ms" is the wall time some call was
running (the union of their intervals: a run's groups may run at once from
several threads), "host ms" the rest of the warm call (setup, the result,
`std`). Splits made by the host callback (a rule or law the device split does
not cover) are counted and timed in "host splits" and "host split ms".

    .venv/bin/python benchmarks/profile_megpc.py [--restart NAME] [CASE ...]

Each CASE is `variant/road/inputs` of `vehpc.studies.quarter_car_problem`; by
default Table 2 step/uniform, sine/normal and the stiff variant's step/normal.
`--restart` is `AdaptiveSplitting`'s (`project` by default, as the library's).
"""

import argparse
import threading
import time

import jax

jax.config.update("jax_enable_x64", True)

from _common import table  # noqa: E402

import vehpc as vp  # noqa: E402
from vehpc._megpc import _adaptive  # noqa: E402
from vehpc.studies import quarter_car_problem  # noqa: E402

CASES = ["table2/step/uniform", "table2/sine/normal", "stiff/step/normal"]
_lock = threading.Lock()
_calls: list = []  # (start, end) of each compiled call
_splits: list = []  # seconds of each host split


def _timed_advance(advance):
    def wrapper(*args):
        t0 = time.perf_counter()
        out = jax.block_until_ready(advance(*args))
        with _lock:
            _calls.append((t0, time.perf_counter()))
        return out

    return wrapper


def _timed_split(split):
    def wrapper(self, *args):
        t0 = time.perf_counter()
        out = split(self, *args)
        with _lock:
            _splits.append(time.perf_counter() - t0)
        return out

    return wrapper


def _union(intervals) -> float:
    """The length of the union of `(start, end)` intervals."""
    total, end = 0.0, None
    for a, b in sorted(intervals):
        if end is None or a > end:
            total, end = total + b - a, b
        elif b > end:
            total, end = total + b - end, b
    return total


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", default=CASES)
    parser.add_argument(
        "--restart", default="project", choices=["project", "deferred", "resolve"]
    )
    args = parser.parse_args()
    _adaptive._advance = _timed_advance(_adaptive._advance)
    _adaptive._Loop.split_in_place = _timed_split(_adaptive._Loop.split_in_place)
    rows = []
    for name in args.cases:
        variant, road, inputs = name.split("/")
        problem = quarter_car_problem(road, inputs, variant)
        split = vp.AdaptiveSplitting(restart=args.restart)
        jax.block_until_ready(vp.megpc(problem, 3, split).std)
        best = None
        for _ in range(5):
            _calls.clear()
            _splits.clear()
            t0 = time.perf_counter()
            result = vp.megpc(problem, 3, split)
            jax.block_until_ready(result.std)
            total = time.perf_counter() - t0
            if best is None or total < best[0]:
                best = (total, list(_calls), list(_splits), len(result.elements))
        total, calls, splits, n_el = best
        inside = _union(calls)
        rows.append(
            [name, n_el, total * 1e3, len(calls), inside * 1e3, (total - inside) * 1e3]
            + [len(splits), sum(splits) * 1e3]
        )
    headers = ["case", "elements", "total ms", "calls", "in calls ms", "host ms"]
    headers += ["host splits", "host split ms"]
    print(f"restart={args.restart}\n")
    print(table(headers, rows))


if __name__ == "__main__":
    main()
