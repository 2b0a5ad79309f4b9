"""JAX's persistent compilation cache, on by default (`vehpc._cache`): a second
process takes every program of a gPC, a Monte Carlo and an adaptive MEgPC call
from it and gives the same bits; the environment variable turns it off, and
JAX's own setting wins."""

import json
import os
import subprocess
import sys

import pytest

_TEMPLATE = """
import hashlib, json
import jax
events = {}
jax.monitoring.register_event_listener(
    lambda name, **kw: events.__setitem__(name, events.get(name, 0) + 1)
)
jax.config.update("jax_enable_x64", True)
import numpy as np
import vehpc as vp
from vehpc.studies import quarter_car_problem

p = quarter_car_problem("step", "uniform", "table2")
out = [CALLS]
digest = hashlib.sha256(b"".join(np.asarray(x).tobytes() for x in out)).hexdigest()
prefix = "/jax/compilation_cache/"
print(json.dumps({
    "dir": jax.config.jax_compilation_cache_dir,
    "digest": digest,
    **{k[len(prefix):]: v for k, v in events.items() if k.startswith(prefix)},
}))
"""
# A gPC, a Monte Carlo and an adaptive MEgPC call; a gPC call alone.
_RUN = _TEMPLATE.replace(
    "CALLS",
    "vp.gpc(p, 2).std, vp.monte_carlo(p, 64, key=jax.random.key(0)).std, "
    "vp.megpc(p, 2, vp.AdaptiveSplitting(theta1=1e-2)).std",
)
_SMALL = _TEMPLATE.replace("CALLS", "vp.gpc(p, 2).std")
# FORM through the solve, its gradient included (x1 at t = 2 above its mean
# plus two std, normal inputs), and importance sampling around its design
# point.
_FORM = _TEMPLATE.replace('"uniform"', '"normal"').replace(
    "out = [CALLS]",
    "pc = vp.gpc(p, 2)\n"
    "limit = float(pc.mean[100, 0] + 2 * pc.std[100, 0])\n"
    "e = vp.Event(p, vp.qoi.Value(0, 2.0), limit)\n"
    "r = vp.form(e, tol=1e-6)\n"
    "s = vp.importance_sampling(e, r, key=jax.random.key(0), n=64)\n"
    "out = [r.beta, s.probability]",
)


def _env(**extra):
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("JAX_", "VEHPC_", "EQX_"))
    }
    return {**env, **extra}


def _run(code: str, env) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_second_process_takes_every_program_from_the_cache(tmp_path):
    env = _env(VEHPC_COMPILATION_CACHE=str(tmp_path / "cache"))
    first = _run(_RUN, env)
    second = _run(_RUN, env)
    assert first["dir"] == str(tmp_path / "cache")
    assert first.get("cache_misses", 0) > 10
    # Nothing compiled again: no program holds a host callback (which JAX
    # never writes to the cache), diffrax's input checks included.
    assert second.get("cache_misses", 0) == 0
    assert second["cache_hits"] == second["compile_requests_use_cache"]
    assert second["cache_hits"] == first["compile_requests_use_cache"]
    assert second["digest"] == first["digest"]


@pytest.mark.slow
def test_form_programs_are_cached(tmp_path):
    # FORM's compiled limit states return their solves' flags for the host to
    # check (a staged check is a host callback, which JAX does not cache).
    env = _env(VEHPC_COMPILATION_CACHE=str(tmp_path / "cache"))
    first = _run(_FORM, env)
    second = _run(_FORM, env)
    assert first.get("cache_misses", 0) > 3
    assert second.get("cache_misses", 0) == 0
    assert second["cache_hits"] == first["compile_requests_use_cache"]
    assert second["digest"] == first["digest"]


_DIR = """
import json, jax, vehpc
print(json.dumps({"dir": jax.config.jax_compilation_cache_dir}))
"""


@pytest.mark.slow
def test_where_the_cache_is(tmp_path):
    assert _run(_DIR, _env(XDG_CACHE_HOME=str(tmp_path)))["dir"] == str(
        tmp_path / "vehpc" / "jax"
    )
    assert not _run(_DIR, _env(VEHPC_COMPILATION_CACHE="0"))["dir"]
    own = str(tmp_path / "own")
    env = _env(JAX_COMPILATION_CACHE_DIR=own, VEHPC_COMPILATION_CACHE="1")
    assert _run(_DIR, env)["dir"] == own


_OUTSIDE = """
import json
import diffrax, jax, jax.numpy as jnp
import vehpc as vp
from vehpc.studies import quarter_car_problem
jax.config.update("jax_enable_x64", True)
problem = quarter_car_problem("step", "uniform", "table2")
vp.gpc(problem, 1)

@jax.jit
def solve(ts):
    term = diffrax.ODETerm(lambda t, y, args: -y)
    saveat = diffrax.SaveAt(ts=ts)
    return diffrax.diffeqsolve(
        term, diffrax.Tsit5(), 0.0, 10.0, 0.1, jnp.ones(4), saveat=saveat
    ).ys

try:
    jax.block_until_ready(solve(problem.ts.at[3].set(9.0)))
    message = ""
except Exception as e:
    message = str(e)
print(json.dumps({"raised": "saveat.ts must be increasing" in message}))
"""


@pytest.mark.slow
def test_checks_outside_vehpc_still_raise():
    """vehpc traces diffrax's input checks in NaN mode through a compiled copy
    of equinox's check of its own: a diffrax solve of the user's, with the same
    shapes and a bad `saveat.ts`, still raises after vehpc's solves (with
    JAX's default settings, in a process of its own)."""
    assert _run(_OUTSIDE, _env(VEHPC_COMPILATION_CACHE="0"))["raised"]


_COUNT = """
import json
import jax
events = {}
jax.monitoring.register_event_listener(
    lambda name, **kw: events.__setitem__(name, events.get(name, 0) + 1)
)
jax.config.update("jax_enable_x64", True)
import numpy as np
import vehpc as vp

def requests():
    return events.get("/jax/compilation_cache/compile_requests_use_cache", 0)

start = requests()
problem = vp.Problem(
    model=vp.models.QuarterCar(road=vp.models.StepRoad(height=0.05)),
    uncertain={"ks": vp.Uniform(360.0, 440.0), "ku": vp.Normal(2000.0, 100.0)},
    ts=np.linspace(0.0, 10.0, 501),
)
counts = {"problem": requests() - start}
key = jax.random.key(0)
start = requests()
pc = vp.gpc(problem, 3)
pc.mean, pc.std
counts["gpc"] = requests() - start
start = requests()
mc = vp.monte_carlo(problem, 2000, key=key)
mc.mean, mc.std
counts["monte_carlo"] = requests() - start
start = requests()
me = vp.megpc(problem, 3, vp.AdaptiveSplitting(max_elements=16))
me.mean, me.std
counts["megpc"] = requests() - start
fit = vp.gpc(problem, 3, vp.Regression(), key=key)
calls = {
    "sobol": lambda: pc.sobol(),
    "sobol_window": lambda: pc.sobol(window=(2.0, 6.0)),
    "density": lambda: pc.density(np.linspace(0.0, 0.1, 5), time_index=9, key=key),
    "exceedance": lambda: pc.exceedance(0.05, key=key, n=1000),
    "sample": lambda: pc.sample(key, 100),
    "loo": lambda: fit.loo(),
}
for name, call in calls.items():
    for again in ("", "_again"):
        start = requests()
        jax.block_until_ready(jax.tree.leaves(call()))
        counts[name + again] = requests() - start
print(json.dumps(counts))
"""


@pytest.mark.slow
def test_programs_compiled_per_call(tmp_path):
    """What a fresh process compiles: the laws' checks one program per law, a
    gPC call (with its moments) at most five programs (the solve, the
    physical values of the nodes, the moments, and two of diffrax's), a Monte
    Carlo call at most seven (draws, physical values, solve, a chunk's
    moments, their merge, mean and variance, std), an adaptive MEgPC call two
    (its window loop, and its empty history, made on the device so that the
    loop takes it over: its moments are numpy sums, and the laws' `loc` and
    `scale` are read from host copies). A statistic of the expansion is one
    program, with the draws and their standard points where it samples (a
    density: the surrogate's values and the kernel estimate too), and none
    when called again. Each eager operation on concrete values
    would be one more (eagerly, `sobol` took 24, `density` 25 and `loo` 30,
    two of them again at every call)."""
    counts = _run(_COUNT, _env(VEHPC_COMPILATION_CACHE=str(tmp_path / "cache")))
    assert counts["problem"] <= 2, counts
    assert counts["gpc"] <= 5, counts
    assert counts["monte_carlo"] <= 7, counts
    assert counts["megpc"] == 2, counts
    most = {"sobol": 1, "sobol_window": 1, "density": 5, "exceedance": 2}
    most |= {"sample": 2, "loo": 1}
    for name, bound in most.items():
        assert counts[name] <= bound and counts[name + "_again"] == 0, (name, counts)


@pytest.mark.slow
def test_the_cache_is_trimmed_to_its_size_limit(tmp_path):
    """A folder past `VEHPC_COMPILATION_CACHE_MAX_SIZE` is trimmed at import:
    the process compiles again what was deleted, and gives the same bits."""
    folder = tmp_path / "cache"
    env = _env(VEHPC_COMPILATION_CACHE=str(folder))
    full = _run(_SMALL, {**env, "VEHPC_COMPILATION_CACHE_MAX_SIZE": "-1"})
    total = sum(f.stat().st_size for f in folder.glob("*-cache"))
    assert full["cache_misses"] == len(list(folder.glob("*-cache"))) >= 3
    trimmed = _run(_SMALL, {**env, "VEHPC_COMPILATION_CACHE_MAX_SIZE": str(total // 2)})
    assert 0 < trimmed.get("cache_misses", 0) < full["cache_misses"]
    assert trimmed["digest"] == full["digest"]


def test_trim_deletes_the_least_recently_used_first(tmp_path):
    from vehpc._cache import trim

    sizes = [300, 200, 100, 400, 250]
    for k, size in enumerate(sizes):
        path = tmp_path / f"jit_f-{k}-cache"
        path.write_bytes(b"x" * size)
        os.utime(path, ns=(10**18 + k * 10**9,) * 2)  # k-th oldest
    other = tmp_path / "notes.txt"
    other.write_bytes(b"y" * 5000)
    trim(str(tmp_path / "missing"), 10)  # no folder: nothing to do
    trim(str(tmp_path), -1)
    trim(str(tmp_path), sum(sizes))
    assert len(list(tmp_path.glob("*-cache"))) == len(sizes)
    # 1250 bytes over a limit of 1000: trimmed to at most 750, oldest first.
    trim(str(tmp_path), 1000)
    left = sorted(p.name for p in tmp_path.glob("*-cache"))
    assert left == ["jit_f-2-cache", "jit_f-3-cache", "jit_f-4-cache"]
    assert other.exists()


def test_cache_size_limit_format():
    from vehpc._cache import max_size

    assert max_size("-1") == -1
    assert max_size("1000") == 1000
    assert max_size("2K") == 2048
    assert max_size("512M") == 512 * 2**20
    assert max_size(" 1g ") == 2**30
    assert max_size("1GiB") == 2**30
    for bad in ("", "abc", "-2", "-1G", "1T", "1.5G"):
        with pytest.raises(ValueError, match="VEHPC_COMPILATION_CACHE_MAX_SIZE"):
            max_size(bad)


def test_cpu_kernel_emitters_flag(monkeypatch):
    from vehpc._cache import use_cpu_kernel_emitters

    monkeypatch.delenv("VEHPC_XLA_FLAGS", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    assert use_cpu_kernel_emitters()
    assert os.environ["XLA_FLAGS"] == (
        "--xla_cpu_enable_fast_math=false --xla_cpu_use_fusion_emitters=false"
    )
    assert not use_cpu_kernel_emitters()  # set already: left as it is
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    assert not use_cpu_kernel_emitters()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true"
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setenv("VEHPC_XLA_FLAGS", "0")
    assert not use_cpu_kernel_emitters()
    assert "XLA_FLAGS" not in os.environ


def test_rarer_full_collections():
    """`rarer_full_collections` asks for a full collection every 100 gen-1
    ones (Python's default: 10) and keeps a higher setting; `import vehpc`
    leaves the collector as it is."""
    code = (
        "import gc, sys; gc.set_threshold(700, 10, int(sys.argv[1])); "
        "import vehpc; from vehpc._cache import rarer_full_collections; "
        "before = gc.get_threshold(); rarer_full_collections(); "
        "print(before, gc.get_threshold())"
    )
    runs = {
        full: subprocess.run(
            [sys.executable, "-c", code, str(full)],
            capture_output=True,
            text=True,
            check=True,
            env={**os.environ, "VEHPC_COMPILATION_CACHE": "0"},
        ).stdout.strip()
        for full in (10, 500)
    }
    assert runs[10] == "(700, 10, 10) (700, 10, 100)"
    assert runs[500] == "(700, 10, 500) (700, 10, 500)"


def test_a_study_of_the_command_line_runs_with_rarer_full_collections(
    tmp_path, monkeypatch
):
    """`vehpc reproduce quarter-car` runs its study with them (the study
    replaced by one that records the threshold)."""
    import dataclasses
    import gc

    from vehpc.studies import cli

    seen = []

    def run(out, n_mc):
        seen.append(gc.get_threshold()[2])
        return "report\n"

    key = ("reproduce", "quarter-car")
    fake = dataclasses.replace(cli.STUDIES[key], run=run)
    monkeypatch.setitem(cli.STUDIES, key, fake)
    before = gc.get_threshold()
    try:
        gc.set_threshold(before[0], before[1], 10)
        cli.main(["reproduce", "quarter-car", "--out", str(tmp_path / "out")])
    finally:
        gc.set_threshold(*before)
    assert seen == [100]
