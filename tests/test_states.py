"""Results name their states after the model's `state_names` and select them
by name or index."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import Decay

import vehpc as vp

PROBLEM = vp.Problem(
    vp.models.QuarterCar(road=vp.models.StepRoad(height=0.2)),
    {"ku": vp.Uniform(1800.0, 2200.0)},
    jnp.linspace(0.0, 2.0, 21),
)


@pytest.mark.parametrize("method", ["gpc", "monte_carlo", "megpc"])
def test_select_states_by_name_or_index(method):
    run = {
        "gpc": lambda: vp.gpc(PROBLEM, 2),
        "monte_carlo": lambda: vp.monte_carlo(
            PROBLEM,
            32,
            key=jax.random.key(0),
            keep_trajectories=True,
            histogram=((1.0,), np.linspace(-0.5, 0.5, 5)),
        ),
        "megpc": lambda: vp.megpc(PROBLEM, 2, elements=2),
    }[method]
    result = run()
    assert result.state_names == ("x1", "x1_dot", "x2", "x2_dot")
    body = result.sel("x1")
    assert body.state_names == ("x1",) and body.std.shape == (21, 1)
    np.testing.assert_array_equal(body.std[:, 0], result.std[:, 0])
    pair = result.sel(["x2", -1])
    assert pair.state_names == ("x2", "x2_dot")
    np.testing.assert_array_equal(pair.mean, result.mean[:, 2:])
    if method == "monte_carlo":
        np.testing.assert_array_equal(
            pair.histogram.quantile(0.5), result.histogram.quantile(0.5)[:, 2:]
        )
        np.testing.assert_array_equal(pair.quantile(0.5), result.quantile(0.5)[..., 2:])
    with pytest.raises(ValueError, match=r"'z' is not a state's name: the states"):
        result.sel("z")
    with pytest.raises(ValueError, match="out of range for 4 states"):
        result.sel(4)


def test_a_model_without_names():
    problem = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, jnp.linspace(0, 1, 5))
    pc = vp.gpc(problem, 2)
    assert pc.state_names is None
    np.testing.assert_array_equal(pc.sel(0).std, pc.std)
    with pytest.raises(ValueError, match="declares no state_names"):
        pc.sel("y")


def test_labelled_arrays_and_tidy_tables():
    pytest.importorskip("xarray")
    pc = vp.gpc(PROBLEM, 2)
    ds = pc.to_xarray()
    assert ds["std"].dims == ("time", "state")
    np.testing.assert_array_equal(ds["std"].sel(state="x1").values, pc.std[:, 0])
    np.testing.assert_array_equal(ds["time"].values, PROBLEM.ts)
    assert list(ds["term"].values) == ["1", "ku^1", "ku^2"]
    np.testing.assert_array_equal(
        ds["coefficients"].sel(term="ku^1").values, pc.coefficients[1]
    )
    mc = vp.monte_carlo(PROBLEM, 32, key=jax.random.key(0))
    assert mc.to_xarray().attrs["samples"] == 32
    table = mc.to_dataframe()
    assert list(table.columns) == ["time", "state", "mean", "var", "std"]
    assert len(table) == 21 * 4
    row = table[(table.state == "x2") & (table.time == PROBLEM.ts[10])]
    assert float(row["mean"].iloc[0]) == float(mc.mean[10, 2])
    me = vp.megpc(PROBLEM, 2, elements=2)
    assert me.to_xarray().attrs["elements"] == 2
