"""Warm calls of this checkout against another commit's, in one process.

Timings of separate processes on a shared machine drift between runs by more
than most changes to a warm call (`benchmarks/README.md`). This script imports
the package
of commit `--rev` (default `HEAD`) under the name `vehpc_rev`, next to this
checkout's `vehpc`, builds the same quarter-car case with each, checks that
they agree, and times their warm calls alternately (`--repeats` pairs, the
order swapped each pair), so both see the same machine. It prints the best and
median of each, the median of the per-pair ratios (this checkout over the
other) and the largest difference of std(x1) relative to its peak.

    .venv/bin/python benchmarks/bench_ab.py [--rev REV] [--method megpc|gpc|smc]
        [--repeats N] [variant/road/inputs ...]

Cases are `variant/road/inputs` of `vehpc.studies.quarter_car_problem`
(`table2/step/uniform`, ...; by default the stiff step/normal case and Table 2
sine/normal). `megpc` is adaptive MEgPC P=3
(theta1 = 1e-3, alpha = 0.5), `gpc` gPC P=3, `smc` Monte Carlo with 2000
random samples.
"""

import argparse
import importlib
import io
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
from _common import table

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parent.parent


def _import_rev(rev: str, into: Path):
    """The package `vehpc` of commit `rev`, imported as `vehpc_rev` (its imports
    are relative, so it runs under another name)."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "vehpc"],
        capture_output=True,
        check=True,
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    (into / "vehpc").rename(into / "vehpc_rev")
    sys.path.insert(0, str(into))
    return importlib.import_module("vehpc_rev")


def _call(pkg, method: str, case: tuple[str, str, str]):
    studies = importlib.import_module(f"{pkg.__name__}.studies._quarter_car")
    variant, road, inputs = case
    problem = studies.quarter_car_problem(road, inputs, variant)
    key = jax.random.key(0)
    return {
        "megpc": lambda: pkg.megpc(problem, 3, studies.MEGPC),
        "gpc": lambda: pkg.gpc(problem, 3),
        "smc": lambda: pkg.monte_carlo(problem, 2000, sampler="random", key=key),
    }[method]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", default=["stiff/step/normal"])
    parser.add_argument("--rev", default="HEAD")
    parser.add_argument("--method", default="megpc", choices=["megpc", "gpc", "smc"])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    if args.cases == ["stiff/step/normal"]:
        args.cases.append("table2/sine/normal")
    import vehpc

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        other = _import_rev(args.rev, Path(tmp))
        for name in args.cases:
            case = tuple(name.split("/"))
            calls = {"this": _call(vehpc, args.method, case)}
            calls["rev"] = _call(other, args.method, case)
            stds = {k: np.asarray(f().std)[:, 0] for k, f in calls.items()}
            peak = np.max(np.abs(stds["rev"]))
            diff = np.max(np.abs(stds["this"] - stds["rev"])) / peak
            times = {k: [] for k in calls}
            for i in range(args.repeats):
                for k in ("this", "rev") if i % 2 else ("rev", "this"):
                    start = time.perf_counter()
                    jax.block_until_ready(calls[k]().std)
                    times[k].append(time.perf_counter() - start)
            this, rev = (np.asarray(times[k]) * 1e3 for k in ("this", "rev"))
            rows.append(
                [name, this.min(), np.median(this), rev.min(), np.median(rev)]
                + [np.median(this / rev), diff]
            )
    headers = ["case", "this best ms", "this median", f"{args.rev} best"]
    headers += [f"{args.rev} median", "median ratio", "max diff std(x1) / peak"]
    print(f"{args.method}, {args.repeats} alternated pairs:\n")
    print(table(headers, rows))


if __name__ == "__main__":
    main()
