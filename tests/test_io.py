"""Results saved to disk and loaded back: the same numbers, and no code run."""

import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import Decay

import vehpc as vp

TS = jnp.linspace(0.0, 2.0, 21)
PROBLEM = vp.Problem(
    Decay(), {"k": vp.Uniform(0.5, 1.5), "y0": vp.Normal(1.0, 0.1)}, TS
)
POINTS = np.random.default_rng(0).uniform(-1.0, 1.0, (7, 2)) * [1.0, 2.0]


def _round_trip(obj, tmp_path):
    path = vp.save(tmp_path / "result", obj)
    assert path.name == "result.npz"
    loaded = vp.load(path)
    assert type(loaded) is type(obj)
    return loaded


def test_gpc_result_evaluates_as_before(tmp_path):
    pc = vp.gpc(PROBLEM, 3)
    loaded = _round_trip(pc, tmp_path)
    np.testing.assert_array_equal(loaded.coefficients, pc.coefficients)
    np.testing.assert_array_equal(loaded(POINTS), pc(POINTS))
    np.testing.assert_array_equal(loaded.std, pc.std)
    np.testing.assert_array_equal(loaded.sobol().total["k"], pc.sobol().total["k"])
    assert loaded.names == pc.names and loaded.rule == pc.rule
    assert isinstance(loaded.coefficients, jax.Array)


def test_monte_carlo_result_with_trajectories_and_histogram(tmp_path):
    mc = vp.monte_carlo(
        PROBLEM,
        n=64,
        key=jax.random.key(0),
        keep_trajectories=True,
        histogram=((1.0,), np.linspace(0.0, 2.0, 9)),
    )
    loaded = _round_trip(mc, tmp_path)
    for name in ("mean", "var", "samples", "trajectories"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(mc, name))
    np.testing.assert_array_equal(loaded.skewness(), mc.skewness())
    np.testing.assert_array_equal(loaded.quantile(0.5), mc.quantile(0.5))
    np.testing.assert_array_equal(
        loaded.histogram.quantile(0.5), mc.histogram.quantile(0.5)
    )
    assert loaded.n == 64 and loaded.sampler == mc.sampler


def test_loaded_monte_carlo_merges_with_a_new_run(tmp_path):
    """A saved run merged with a new one (another key) has the moments of both
    sample sets together: numpy's and scipy's estimators on the concatenated
    trajectories, to rounding."""
    import scipy.stats

    first = vp.monte_carlo(PROBLEM, 48, key=jax.random.key(1), keep_trajectories=True)
    second = vp.monte_carlo(
        PROBLEM, 80, "lhs", key=jax.random.key(2), keep_trajectories=True
    )
    merged = _round_trip(first, tmp_path).merge(second)
    y = np.concatenate([first.trajectories, second.trajectories])
    assert merged.n == 128 and merged.trajectories.shape == y.shape
    np.testing.assert_array_equal(merged.trajectories, y)
    np.testing.assert_array_equal(
        merged.samples, np.concatenate([first.samples, second.samples])
    )
    np.testing.assert_allclose(merged.mean, y.mean(axis=0), rtol=1e-13)
    np.testing.assert_allclose(merged.var, y.var(axis=0, ddof=1), rtol=1e-11)
    np.testing.assert_allclose(
        merged.skewness(), scipy.stats.skew(y, axis=0), rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(
        merged.kurtosis(),
        scipy.stats.kurtosis(y, axis=0, fisher=False),
        rtol=1e-9,
    )
    np.testing.assert_allclose(merged.quantile(0.5)[0], np.quantile(y, 0.5, axis=0))
    short = vp.Problem(
        PROBLEM.model,
        dict(zip(PROBLEM.names, PROBLEM.distributions, strict=True)),
        TS[:5],
    )
    other = vp.monte_carlo(short, 16, key=jax.random.key(3))
    with pytest.raises(ValueError, match="output times"):
        first.merge(other)
    with pytest.raises(TypeError, match="MonteCarloResult"):
        first.merge(vp.gpc(PROBLEM, 2))
    # Trajectories are kept only when both kept all of theirs.
    assert (
        first.merge(vp.monte_carlo(PROBLEM, 16, key=jax.random.key(4))).trajectories
        is None
    )


def test_adaptive_megpc_result_evaluates_as_before(tmp_path):
    me = vp.megpc(PROBLEM, 2, vp.AdaptiveSplitting(theta1=1e-4))
    assert len(me.elements) > 1
    loaded = _round_trip(me, tmp_path)
    np.testing.assert_array_equal(loaded(POINTS), me(POINTS))
    np.testing.assert_array_equal(loaded.std, me.std)
    np.testing.assert_array_equal(loaded.n_elements, me.n_elements)
    assert isinstance(loaded.n_elements, np.ndarray)


def test_problem_and_key_in_one_file(tmp_path):
    problem = vp.Problem(
        vp.models.QuarterCar(road=vp.models.StepRoad(height=0.2)),
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Normal(2000.0, 100.0)},
        jnp.linspace(0.0, 1.0, 11),
    )
    key = jax.random.key(3)
    loaded = _round_trip({"problem": problem, "key": key, "note": "run 1"}, tmp_path)
    assert loaded["note"] == "run 1"
    np.testing.assert_array_equal(
        jax.random.key_data(loaded["key"]), jax.random.key_data(key)
    )
    again = loaded["problem"]
    np.testing.assert_array_equal(vp.gpc(again, 2).std, vp.gpc(problem, 2).std)


def test_what_cannot_be_saved_is_named(tmp_path):
    # A model of the test's own: loading it would need code of the test's.
    with pytest.raises(TypeError, match=r"Problem\.model is a .*Decay.*not one of"):
        vp.save(tmp_path / "p", PROBLEM)
    with pytest.raises(TypeError, match=r"\[1\] is a function"):
        vp.save(tmp_path / "f", (1.0, lambda x: x))


def _rewrite_header(path, change):
    with np.load(path, allow_pickle=False) as archive:
        arrays = {k: archive[k] for k in archive.files}
    header = json.loads(str(arrays.pop("header")))
    change(header)
    np.savez(path, header=np.asarray(json.dumps(header)), **arrays)


def test_bad_files_get_clear_errors(tmp_path):
    path = vp.save(tmp_path / "r", vp.gpc(PROBLEM, 1))
    data = path.read_bytes()
    # Truncated.
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated or corrupted"):
        vp.load(cut)
    # A byte of an array changed: the archive's checksum catches it.
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("a0.npy")
    bad = bytearray(data)
    # The local header: 30 bytes, then the name and extra field, then the data.
    start = info.header_offset
    name, extra = np.frombuffer(bytes(bad[start + 26 : start + 30]), "<u2")
    bad[start + 30 + int(name) + int(extra) + info.compress_size - 1] ^= 0xFF
    flipped = tmp_path / "flipped.npz"
    flipped.write_bytes(bytes(bad))
    with pytest.raises(ValueError, match="truncated or corrupted"):
        vp.load(flipped)
    # An archive of someone else's.
    np.savez(tmp_path / "other.npz", x=np.ones(3))
    with pytest.raises(ValueError, match="no header"):
        vp.load(tmp_path / "other.npz")
    # A newer format.
    newer = tmp_path / "newer.npz"
    newer.write_bytes(data)
    _rewrite_header(newer, lambda h: h.update(version=h["version"] + 1))
    with pytest.raises(ValueError, match="newer than this vehpc reads"):
        vp.load(newer)
    # A class outside vehpc is refused, not imported.
    evil = tmp_path / "evil.npz"
    evil.write_bytes(data)
    _rewrite_header(evil, lambda h: h.update(tree={"module": "os:system"}))
    with pytest.raises(ValueError, match="outside vehpc"):
        vp.load(evil)
    # A field this vehpc does not have is refused; one the file lacks that has
    # a default (added since the file was written) takes the default.
    extra = tmp_path / "extra.npz"
    extra.write_bytes(data)
    _rewrite_header(extra, lambda h: h["tree"]["fields"].update(spin=None))
    with pytest.raises(ValueError, match="has fields"):
        vp.load(extra)
    older = tmp_path / "older.npz"
    older.write_bytes(data)
    _rewrite_header(older, lambda h: h["tree"]["fields"].pop("weights"))
    assert vp.load(older).weights is None
    np.testing.assert_array_equal(vp.load(older).std, vp.load(path).std)
    required = tmp_path / "required.npz"
    required.write_bytes(data)
    _rewrite_header(required, lambda h: h["tree"]["fields"].pop("basis"))
    with pytest.raises(ValueError, match="has fields"):
        vp.load(required)


class _Marker:
    """Unpickling it would write a file: a stand-in for code in a payload."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_pickle_payload_is_refused(tmp_path):
    path = vp.save(tmp_path / "r", vp.gpc(PROBLEM, 1))
    with np.load(path, allow_pickle=False) as archive:
        arrays = {name: archive[name] for name in archive.files}
    marker = tmp_path / "ran"
    arrays["a0"] = np.array([_Marker(str(marker))], dtype=object)
    np.savez(tmp_path / "payload.npz", **arrays)
    with pytest.raises(ValueError, match="truncated or corrupted"):
        vp.load(tmp_path / "payload.npz")
    assert not marker.exists()


def test_truncated_and_corrupted_files_fuzz(tmp_path):
    """Every truncation of a saved file, and a flipped byte at every 5th
    position, gives vehpc's ValueError, or (a flip in bytes the archive does
    not read) the same arrays: never other data, never another exception."""
    pc = vp.gpc(PROBLEM, 1)
    data = vp.save(tmp_path / "r", pc).read_bytes()
    bad = tmp_path / "bad.npz"
    for n in range(0, len(data), max(1, len(data) // 200)):
        bad.write_bytes(data[:n])
        with pytest.raises(ValueError, match="vehpc"):
            vp.load(bad)
    same = 0
    for k in range(0, len(data), 5):
        flipped = bytearray(data)
        flipped[k] ^= 0x55
        bad.write_bytes(bytes(flipped))
        try:
            loaded = vp.load(bad)
        except ValueError:
            continue
        np.testing.assert_array_equal(loaded.coefficients, pc.coefficients)
        np.testing.assert_array_equal(loaded.nodes, pc.nodes)
        same += 1
    assert same < len(data) // 50  # almost every flip is caught


def test_a_fresh_process_loads_the_same_bits(tmp_path):
    """Saved here, loaded in a new interpreter: bitwise the same statistics and
    surrogate evaluations (compared there against arrays written by numpy)."""
    import subprocess
    import sys

    pc = vp.gpc(PROBLEM, 3)
    me = vp.megpc(PROBLEM, 2, vp.AdaptiveSplitting(theta1=1e-4))
    mc = vp.monte_carlo(PROBLEM, 32, key=jax.random.key(0), keep_trajectories=True)
    vp.save(tmp_path / "run", {"gpc": pc, "megpc": me, "mc": mc})
    np.savez(
        tmp_path / "expect.npz",
        points=POINTS,
        pc_eval=np.asarray(pc(POINTS)),
        pc_std=np.asarray(pc.std),
        me_eval=np.asarray(me(POINTS)),
        me_std=np.asarray(me.std),
        mc_mean=np.asarray(mc.mean),
        mc_var=np.asarray(mc.var),
        mc_traj=np.asarray(mc.trajectories),
    )
    script = """
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import vehpc as vp
run, e = vp.load("run.npz"), np.load("expect.npz")
pairs = [
    (run["gpc"](e["points"]), e["pc_eval"]), (run["gpc"].std, e["pc_std"]),
    (run["megpc"](e["points"]), e["me_eval"]), (run["megpc"].std, e["me_std"]),
    (run["mc"].mean, e["mc_mean"]), (run["mc"].var, e["mc_var"]),
    (run["mc"].trajectories, e["mc_traj"]),
]
for got, want in pairs:
    np.testing.assert_array_equal(np.asarray(got), want)
print("identical", len(pairs))
"""
    out = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "identical 7"


def test_sensitivity_histogram_and_exceedance_results_round_trip(tmp_path):
    """The results of the methods' answers save too: Sobol indices (with the
    second-order pairs' tuple keys), a streamed histogram and a surrogate's
    exceedance probability come back leaf for leaf, bitwise."""
    pc = vp.gpc(PROBLEM, 3)
    mc = vp.monte_carlo(
        PROBLEM, 64, key=jax.random.key(0), histogram=((1.0,), np.linspace(0, 2, 9))
    )
    objects = {
        "sobol": pc.sobol(),
        "histogram": mc.histogram,
        "exceedance": pc.exceedance(0.5, key=jax.random.key(1), n=4096),
    }
    loaded = vp.load(vp.save(tmp_path / "answers", objects))
    for name, obj in objects.items():
        assert type(loaded[name]) is type(obj), name
        a, ta = jax.tree_util.tree_flatten(obj)
        b, tb = jax.tree_util.tree_flatten(loaded[name])
        assert ta == tb, name
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert set(loaded["sobol"].second) == {("k", "y0")}
