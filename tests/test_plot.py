"""vehpc.plot draws the results' own numbers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vehpc as vp

mpl = pytest.importorskip("matplotlib")
mpl.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PROBLEM = vp.Problem(
    vp.models.QuarterCar(road=vp.models.StepRoad(height=0.2)),
    {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
    jnp.linspace(0.0, 2.0, 21),
)


@pytest.fixture(scope="module")
def results():
    return {
        "mc": vp.monte_carlo(PROBLEM, 32, key=jax.random.key(0), keep_trajectories=8),
        "gpc": vp.gpc(PROBLEM, 2),
        "megpc": vp.megpc(PROBLEM, 2, vp.AdaptiveSplitting(theta1=1e-3)),
    }


def test_bands_and_compare(results):
    pc = results["gpc"]
    ax = vp.plot.bands(pc, "x1", sigmas=2.0)
    (line,) = ax.lines
    np.testing.assert_array_equal(line.get_ydata(), pc.mean[:, 0])
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    mean, std = np.asarray(pc.mean[:, 0]), np.asarray(pc.std[:, 0])
    expected = np.concatenate([mean - 2 * std, mean + 2 * std])
    assert np.min(band) == pytest.approx(np.min(expected))
    assert np.max(band) == pytest.approx(np.max(expected))
    ax = vp.plot.compare(
        {"MC": results["mc"], "MEgPC": results["megpc"]}, "x2", reference=pc
    )
    lines = {line.get_label(): line.get_ydata() for line in ax.lines}
    np.testing.assert_array_equal(lines["MC"], results["mc"].std[:, 2])
    np.testing.assert_array_equal(lines["reference"], pc.std[:, 2])
    assert ax.get_ylabel() == "std(x2)"
    plt.close("all")


def test_fan_sobol_elements_partition(results):
    mc, pc, me = results["mc"], results["gpc"], results["megpc"]
    ax = vp.plot.fan(mc, "x1")
    assert len(ax.lines) == 8
    np.testing.assert_array_equal(ax.lines[3].get_ydata(), mc.trajectories[3, :, 0])
    ax = vp.plot.sobol(pc, 0)
    paths = [p for c in ax.collections for p in c.get_paths()]
    top = np.max([p.vertices[:, 1].max() for p in paths])
    first = pc.sobol().first
    assert top == pytest.approx(float(np.max(first["ks"][:, 0] + first["ku"][:, 0])))
    ax = vp.plot.elements(me)
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), me.n_elements)
    ax = vp.plot.partition(me)
    areas = [p.get_width() * p.get_height() for p in ax.patches]
    assert len(areas) == len(me.elements) > 1
    assert sum(areas) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="keep_trajectories"):
        vp.plot.fan(vp.monte_carlo(PROBLEM, 8, key=jax.random.key(0)))
    with pytest.raises(TypeError, match="one state"):
        vp.plot.bands(pc, ["x1", "x2"])
    plt.close("all")
