"""`import vehpc` against `import diffrax` (and `import chaospy`), fresh processes.

Each round runs `python -c "import <module>"` once per module, alternated, timed
from the parent (the process's wall time, interpreter start included); medians
and ranges. The children write and read Python's bytecode caches
(`__pycache__`) as Python does by default (`PYTHONDONTWRITEBYTECODE` is dropped
from their environment, and one import of each module before the rounds
writes them). Then `python -X importtime -c "import vehpc"`: the self time of
vehpc's own modules, in all and the largest.

    .venv/bin/python benchmarks/bench_import.py [--rounds N]
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import time

from _common import table

MODULES = ("diffrax", "vehpc", "chaospy")


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def _wall(module: str, env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", f"import {module}"], env=env, check=True)
    return time.perf_counter() - t0


def _own_modules(env: dict) -> list[tuple[float, str]]:
    """`-X importtime`'s self seconds of each `vehpc` module."""
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import vehpc"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    rows = []
    for line in out.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s+(\S.*)$", line)
        if m and m.group(2).strip().split(".")[0] == "vehpc":
            rows.append((int(m.group(1)) / 1e6, m.group(2).strip()))
    return sorted(rows, reverse=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=8)
    args = parser.parse_args()
    env = _env()
    for module in MODULES:  # writes the bytecode caches
        _wall(module, env)
    runs = {m: [] for m in MODULES}
    for _ in range(args.rounds):
        for module in MODULES:
            runs[module].append(_wall(module, env))
    base = statistics.median(runs["diffrax"])
    rows = [
        [
            f"import {m}",
            statistics.median(t),
            f"{min(t):.2f}-{max(t):.2f}",
            statistics.median(t) / base,
        ]
        for m, t in runs.items()
    ]
    print(table(["process", "median s", "range s", "/ diffrax"], rows))
    own = _own_modules(env)
    print(f"\nvehpc's own modules (-X importtime self): {sum(s for s, _ in own):.3f} s")
    print(table(["module", "self s"], [[name, s] for s, name in own[:10]]))


if __name__ == "__main__":
    main()
