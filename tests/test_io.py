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
