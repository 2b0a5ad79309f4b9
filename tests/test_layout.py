"""The package's layout: the core does not depend on `vehpc.studies`."""

import ast
import dataclasses
import json
import os
import pathlib
import subprocess
import sys

import pytest

from vehpc.studies import Report, cli
from vehpc.studies._report import write_report

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "vehpc"

IMPORT_VEHPC = """
import json, os, sys
import jax
from jax._src import xla_bridge
import vehpc
print(json.dumps({
    "file": vehpc.__file__,
    "modules": sorted(sys.modules),
    "x64": bool(jax.config.jax_enable_x64),
    "backends": list(xla_bridge._backends),
    "xla_flags": os.environ.get("XLA_FLAGS", ""),
}))
"""


def test_import_vehpc_loads_no_study_no_matplotlib_and_keeps_float32():
    """Nor does it start a JAX backend: XLA reads the flags that `import vehpc`
    sets (`_cache.use_cpu_kernel_emitters`) when it first compiles."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("JAX_ENABLE_X64", "XLA_FLAGS", "VEHPC_XLA_FLAGS")
    }
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
    )
    proc = subprocess.run(
        [sys.executable, "-c", IMPORT_VEHPC],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = json.loads(proc.stdout.splitlines()[-1])
    assert pathlib.Path(found["file"]).resolve().is_relative_to(PACKAGE)
    studies = [m for m in found["modules"] if m.split(".")[:2] == ["vehpc", "studies"]]
    assert studies == []
    assert [m for m in found["modules"] if m.split(".")[0] == "matplotlib"] == []
    assert found["x64"] is False
    assert found["backends"] == []
    assert found["xla_flags"] == "--xla_cpu_use_fusion_emitters=false"


def _imported_modules(source: str, module: str, is_package: bool) -> set[str]:
    """The absolute names of the modules that `source` (the text of `module`)
    imports, including `package.name` for `from package import name`."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                parts = base + (node.module.split(".") if node.module else [])
            else:
                parts = node.module.split(".")
            target = ".".join(parts)
            names.add(target)
            names.update(f"{target}.{alias.name}" for alias in node.names)
    return names


def _is_studies(name: str) -> bool:
    return name.split(".")[:2] == ["vehpc", "studies"]


@pytest.mark.parametrize(
    "source, module, is_package",
    [
        ("from .studies import Report", "vehpc._design", False),
        ("from ..studies import cli", "vehpc.models._quarter_car", False),
        ("from . import studies", "vehpc", True),
        ("from .. import studies as s", "vehpc._megpc._adaptive", False),
        ("import vehpc.studies", "vehpc._gpc", False),
        ("from vehpc.studies._report import log", "vehpc._gpc", False),
        ("def f():\n    from vehpc import studies", "vehpc._gpc", False),
    ],
)
def test_import_check_sees_every_spelling(source, module, is_package):
    assert any(map(_is_studies, _imported_modules(source, module, is_package)))


def test_core_never_imports_studies():
    studies = PACKAGE / "studies"
    checked = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.is_relative_to(studies):
            continue
        parts = path.relative_to(ROOT).with_suffix("").parts
        is_package = parts[-1] == "__init__"
        module = ".".join(parts[:-1] if is_package else parts)
        found = _imported_modules(path.read_text(), module, is_package)
        assert not [n for n in found if _is_studies(n)], path
        checked.append(module)
    assert "vehpc" in checked and "vehpc._design" in checked


def test_report_is_the_file_it_wrote(tmp_path):
    figure = tmp_path / "a.png"
    report = write_report(tmp_path, "# Title\n\n| a |\n", "| a |", [figure])
    assert isinstance(report, Report)
    assert (tmp_path / "report.md").read_text() == report.markdown == str(report)
    assert report.out == tmp_path and report.figures == (figure,)
    assert report.tables == "| a |"


@pytest.mark.parametrize(
    "argv, out, samples, options",
    [
        (["reproduce", "quarter-car"], "results/quarter-car", 2000, {}),
        (["reproduce", "roll-yaw", "--samples", "30"], "results/roll-yaw", 30, {}),
        (["reproduce", "obstacle"], "results/obstacle", 500, {}),
        (
            ["design", "quarter-car", "--lam", "1.5", "--steps", "4"],
            "results/design",
            2000,
            {"lam": 1.5, "steps": 4},
        ),
        (["reliability", "rollover"], "results/rollover", 1_000_000, {}),
        (["design", "rollover"], "results/rollover-design", 200_000, {}),
    ],
)
def test_cli_dispatch(argv, out, samples, options, tmp_path, monkeypatch, capsys):
    """Each command reaches its study once, with its default folder and sample
    count unless given, and prints the report's markdown."""
    monkeypatch.chdir(tmp_path)
    calls = []

    def run(out, **kwargs):
        calls.append((out, kwargs))
        return write_report(pathlib.Path(out), "# done\n", "", [])

    key = tuple(argv[:2])
    study = dataclasses.replace(cli.STUDIES[key], run=run)
    monkeypatch.setitem(cli.STUDIES, key, study)
    assert cli.main(argv) == 0
    assert calls == [(out, {"n_mc": samples, **options})]
    assert (tmp_path / out / "report.md").read_text() == "# done\n"
    captured = capsys.readouterr()
    assert captured.out == "# done\n"
    assert f"wrote {out}/report.md" in captured.err


def _core_modules():
    """`(module, is_package, source)` of every module of `vehpc` but studies."""
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.is_relative_to(PACKAGE / "studies"):
            continue
        parts = path.relative_to(ROOT).with_suffix("").parts
        is_package = parts[-1] == "__init__"
        module = ".".join(parts[:-1] if is_package else parts)
        yield module, is_package, path.read_text()


def _top(module: str) -> str:
    """The top-level module or package of `vehpc` that `module` belongs to."""
    return ".".join(module.split(".")[:2])


def _private_crossings(module: str, is_package: bool, source: str) -> list[str]:
    """The private names (`_y`, not private modules) that `module` imports from
    another top-level module of `vehpc`."""
    crossing = []
    for name in _imported_modules(source, module, is_package):
        home, _, last = name.rpartition(".")
        private = last.startswith("_") and not last.startswith("__")
        if private and home.startswith("vehpc.") and _top(home) != _top(module):
            crossing.append(name)
    return crossing


@pytest.mark.parametrize(
    "source, module, flagged",
    [
        ("from .._ensemble import _check", "vehpc._megpc._adaptive", True),
        ("from vehpc._problem import _floats", "vehpc._gpc", True),
        ("from ._local import _remember", "vehpc._megpc._adaptive", False),
        ("from . import _collocation", "vehpc._gpc", False),
        ("from ._ensemble import check_solved", "vehpc._gpc", False),
    ],
)
def test_private_name_check(source, module, flagged):
    assert bool(_private_crossings(module, False, source)) is flagged


def test_no_private_name_crosses_top_level_modules():
    """`from vehpc._x import _y` only inside `vehpc._x` (docs/architecture.md)."""
    crossing = [
        (module, name)
        for module, is_package, source in _core_modules()
        for name in _private_crossings(module, is_package, source)
    ]
    assert crossing == []


def test_no_import_cycle():
    graph = {}
    modules = {m for m, _, _ in _core_modules()}
    for module, is_package, source in _core_modules():
        found = _imported_modules(source, module, is_package) & modules
        graph[module] = {m for m in found if m != module and not module.startswith(m)}
    seen, path = set(), []

    def visit(m):
        if m in path:
            raise AssertionError(" -> ".join(path[path.index(m) :] + [m]))
        if m in seen:
            return
        path.append(m)
        for n in sorted(graph[m]):
            visit(n)
        path.pop()
        seen.add(m)

    for m in sorted(graph):
        visit(m)
    assert "vehpc._model" in graph and "vehpc._problem" not in graph["vehpc._model"]
