"""Where the test suite's time goes: a pytest plugin that sums JAX's compile
events per test (XLA compilation by function name, tracing, lowering).

    PYTHONPATH=benchmarks .venv/bin/python -m pytest -n 2 -p compile_profile
    .venv/bin/python benchmarks/compile_profile.py   # the summary

Each worker writes `.pytest_cache/compile_profile/<worker>.json`; a test that
runs a subprocess counts only its own process's compiles. Programs taken from
the persistent cache count only their tracing (set `VEHPC_COMPILATION_CACHE=0`
or remove `.pytest_cache/jax` to see a fresh clone's compiles).
"""

import collections
import json
import os
import sys
import time
from pathlib import Path

import pytest

OUT = Path(__file__).resolve().parent.parent / ".pytest_cache" / "compile_profile"
_totals: collections.Counter = collections.Counter()
_by_function: collections.Counter = collections.Counter()
_records: list = []


def _listener(event: str, seconds: float, **kwargs) -> None:
    if event.endswith("backend_compile_duration"):
        _totals["compile"] += seconds
        _by_function[kwargs.get("fun_name", "?")] += seconds
    elif event.endswith("jaxpr_trace_duration"):
        _totals["trace"] += seconds
    elif event.endswith("jaxpr_to_mlir_module_duration"):
        _totals["lower"] += seconds


def pytest_configure(config) -> None:
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_listener)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    before, functions = dict(_totals), dict(_by_function)
    start = time.perf_counter()
    yield
    record = {"id": item.nodeid, "wall": time.perf_counter() - start}
    record |= {
        k: _totals[k] - before.get(k, 0.0) for k in ("compile", "trace", "lower")
    }
    record["functions"] = {
        name: seconds - functions.get(name, 0.0)
        for name, seconds in _by_function.items()
        if seconds > functions.get(name, 0.0)
    }
    _records.append(record)


def pytest_sessionfinish(session) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    (OUT / f"{worker}.json").write_text(json.dumps(_records))


def main(top: int = 15) -> None:
    records = [r for f in OUT.glob("*.json") for r in json.loads(f.read_text())]
    if not records:
        sys.exit(f"no profile in {OUT}: run the suite with -p compile_profile first")
    total = collections.Counter()
    functions: collections.Counter = collections.Counter()
    files = collections.defaultdict(collections.Counter)
    for r in records:
        for key in ("wall", "compile", "trace", "lower"):
            total[key] += r[key]
            files[r["id"].split("::")[0]][key] += r[key]
        functions.update(r["functions"])
    print(
        f"{len(records)} tests, {total['wall']:.0f} s in all: XLA compilation "
        f"{total['compile']:.0f} s, tracing {total['trace']:.0f} s, lowering "
        f"{total['lower']:.0f} s"
    )
    print("\n| compiled function | XLA seconds |\n|---|---|")
    for name, seconds in functions.most_common(top):
        print(f"| `{name}` | {seconds:.1f} |")
    print("\n| test file | seconds | XLA | tracing + lowering |\n|---|---|---|---|")
    for name, c in sorted(files.items(), key=lambda x: -x[1]["wall"])[:top]:
        print(
            f"| {name} | {c['wall']:.1f} | {c['compile']:.1f} | "
            f"{c['trace'] + c['lower']:.1f} |"
        )


if __name__ == "__main__":
    main()
