"""Adaptive MEgPC's split on the device (`restart="deferred"` and `"project"`)
against the host callback's, which `_adaptive._DEVICE_SPLIT = False` forces:
on ECM nodes uniform, normal, Gamma and Beta inputs alike (tabulated
intervals, ECM chosen on the device), and uniform inputs on tensor Gauss nodes
(one shared local design)."""

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import traced_capacities

import vehpc as vp
from vehpc._megpc import _adaptive, _device_split
from vehpc._megpc._splitting import Verdict
from vehpc.studies import quarter_car_problem


def _counted(loop, split, calls, *args):
    """`_Loop.split_in_place` (`split`), counted in `calls`."""
    calls.append(1)
    return split(loop, *args)


def _both(problem, order, split, **kwargs):
    """The run with splits on the device and by the host callback, with the
    warnings of each; `_both.calls` counts each run's callbacks (by the loop's
    method, which the callback looks up when called: a compiled program keeps
    the callback function it was traced with)."""
    out, split_in_place, _both.calls = [], _adaptive._Loop.split_in_place, []
    for device in (True, False):
        calls = []
        _adaptive._DEVICE_SPLIT = device
        _adaptive._Loop.split_in_place = functools.partialmethod(
            _counted, split_in_place, calls
        )
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                result = vp.megpc(problem, order, split, **kwargs)
        finally:
            _adaptive._DEVICE_SPLIT = True
            _adaptive._Loop.split_in_place = split_in_place
        out.append((result, sorted(str(w.message) for w in caught)))
        _both.calls.append(len(calls))
    return out


def _assert_same(device, host):
    (a, warned_a), (b, warned_b) = device, host
    assert warned_a == warned_b
    assert len(a.elements) == len(b.elements)
    for x, y in zip(a.elements, b.elements, strict=True):
        np.testing.assert_array_equal(x.low, y.low)
        np.testing.assert_array_equal(x.high, y.high)
    np.testing.assert_array_equal(a.n_elements, b.n_elements)
    np.testing.assert_array_equal(a.split_times, b.split_times)
    np.testing.assert_array_equal(a.born, b.born)
    assert a.member_steps == b.member_steps
    for name in ("local_shift", "local_scale", "local_a", "local_b"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # The device split's final nodes are its own, recovered from the standard
    # nodes it solved (`_Loop.local`): the host's to rounding (local variables
    # of order 1).
    np.testing.assert_allclose(a.nodes, b.nodes, rtol=0, atol=1e-14)
    scale = float(jnp.max(jnp.abs(b.coefficients)))
    np.testing.assert_allclose(
        a.coefficients, b.coefficients, rtol=0, atol=1e-12 * scale
    )
    np.testing.assert_allclose(a.std, b.std, rtol=1e-12, atol=1e-12 * scale)


QUARTER_CAR = quarter_car_problem("step", "uniform", "table2")
THREE = vp.Problem(
    vp.models.QuarterCar(road=vp.models.StepRoad()),
    {
        "ks": vp.Uniform(360.0, 440.0),
        "ku": vp.Uniform(1800.0, 2200.0),
        "c": vp.Uniform(400.0, 800.0),
    },
    jnp.linspace(0.0, 3.0, 61),
)
# The same with a normal, a Gamma and a Beta input (Stieltjes-built families).
MIXED = vp.Problem(
    THREE.model,
    {
        "ks": vp.Normal(400.0, 20.0),
        "ku": vp.Gamma(16.0, 125.0),
        "c": vp.Beta(2.0, 3.0, 400.0, 800.0),
    },
    THREE.ts,
)


@pytest.mark.parametrize(
    "inputs, restart, nodes",
    [
        ("uniform", "deferred", "ecm"),
        ("uniform", "deferred", "gauss"),
        ("normal", "deferred", "ecm"),
        ("normal", "project", "ecm"),
    ],
)
def test_quarter_car(inputs, restart, nodes):
    # With "project" the children's pasts are restricted from the loop's event
    # log in both runs, recorded from the tables' split in one and from the
    # host callback's in the other. Uniform inputs on tensor Gauss nodes share
    # one design (the tables' `fixed`); on ECM nodes they are tabulated.
    problem = quarter_car_problem("step", inputs, "table2")
    split = vp.AdaptiveSplitting(restart=restart)
    device, host = _both(problem, 3, split, nodes=nodes)
    _assert_same(device, host)
    assert len(device[0].split_times) > 5
    # Every split of the device run stayed on the device.
    assert _both.calls[0] == 0 and _both.calls[1] > 5


def test_laws_share_the_window_loop(monkeypatch):
    """On ECM nodes every input's intervals are tabulated, a uniform one's too:
    the window loop of a model with two inputs is traced once for uniform,
    normal and mixed inputs, each run splitting on the device. (Gamma and Beta
    inputs are tabulated as a normal one is: `test_divide_against_the_host`.)"""
    traced, calls = traced_capacities(monkeypatch), []
    split_in_place = functools.partialmethod(
        _counted, _adaptive._Loop.split_in_place, calls
    )
    monkeypatch.setattr(_adaptive._Loop, "split_in_place", split_in_place)
    laws = [
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
        {"ks": vp.Normal(400.0, 20.0), "ku": vp.Normal(2000.0, 100.0)},
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Normal(2000.0, 100.0)},
    ]
    for inputs in laws:
        problem = vp.Problem(THREE.model, inputs, THREE.ts)
        result = vp.megpc(problem, 2, vp.AdaptiveSplitting())
        assert len(result.split_times) > 0
    assert len(traced) == 1
    assert calls == []


def test_uniform_axes_tabulated_on_ecm_nodes_within_the_row_limit():
    """A uniform input's intervals are tabulated on ECM nodes; past
    `_MAX_ROWS` intervals (a smaller `min_width`) every uniform axis keeps its
    one affine row and the design all elements share, as on tensor Gauss
    nodes."""
    from vehpc._collocation import ECM, TensorGauss
    from vehpc._megpc._local import LocalBuilder

    box = (np.zeros((1, 2)), np.ones((1, 2)))
    ecm = LocalBuilder(QUARTER_CAR.germs, 3, ECM())
    t, rows, _ = _device_split.tables(ecm, *box, 2.0**-10)
    assert t.affine == (False, False) and t.fixed is None
    assert [axis.a.shape[0] for axis in t.axes] == [2**12 - 1] * 2
    assert all(len(r) == 2**12 - 1 for r in rows)
    t, rows, _ = _device_split.tables(ecm, *box, 2.0**-14)
    assert t.affine == (True, True) and rows == [None, None]
    assert t.fixed is not None
    gauss = LocalBuilder(QUARTER_CAR.germs, 3, TensorGauss())
    t, rows, _ = _device_split.tables(gauss, *box, 2.0**-10)
    assert t.affine == (True, True) and rows == [None, None]
    mixed = LocalBuilder(MIXED.germs, 2, ECM())
    assert (
        _device_split.tables(mixed, np.zeros((1, 3)), np.ones((1, 3)), 2.0**-14) is None
    )


def test_gauss_nodes_of_other_laws_split_on_the_host(monkeypatch):
    """Tensor Gauss designs are tabulated only for uniform inputs: with normal
    ones the callback splits, and the run agrees with ECM's device-split one
    to the methods' accuracy."""
    calls = []
    split_in_place = functools.partialmethod(
        _counted, _adaptive._Loop.split_in_place, calls
    )
    monkeypatch.setattr(_adaptive._Loop, "split_in_place", split_in_place)
    problem = quarter_car_problem("step", "normal", "table2")
    gauss = vp.megpc(problem, 3, vp.AdaptiveSplitting(), nodes="gauss")
    assert calls
    n_calls = len(calls)
    ecm = vp.megpc(problem, 3, vp.AdaptiveSplitting())
    assert len(calls) == n_calls
    peak = float(jnp.max(ecm.std[:, 0]))
    np.testing.assert_allclose(gauss.std[:, 0], ecm.std[:, 0], atol=1e-3 * peak)


@pytest.fixture
def capacity_16(monkeypatch):
    """Slot capacities from 16 (the default starts at 32), so that these small
    cases cross the first capacity inside the run."""
    monkeypatch.setattr(_adaptive, "_MIN_CAPACITY", 16)


@pytest.mark.usefixtures("capacity_16")
@pytest.mark.parametrize("restart", ["deferred", "project"])
def test_three_inputs_split_several_dimensions_at_once(restart):
    # theta2 = 0.1: elements are halved along two or three dimensions at a time,
    # and the count crosses the first capacity (16) inside the run.
    split = vp.AdaptiveSplitting(1e-4, 0.5, 0.1, check_every=2, restart=restart)
    device, host = _both(THREE, 2, split)
    _assert_same(device, host)
    me = device[0]
    widths = np.stack([e.high - e.low for e in me.elements])
    assert np.any(np.sum(widths < 1.0, axis=1) >= 2)
    assert len(me.elements) > _adaptive._MIN_CAPACITY


def test_max_elements_and_min_width():
    split = vp.AdaptiveSplitting(1e-4, 0.5, 0.1, check_every=2, max_elements=12)
    device, host = _both(THREE, 2, split)
    _assert_same(device, host)
    assert any("max_elements=12" in w for w in device[1])
    assert len(device[0].elements) <= 12
    split = vp.AdaptiveSplitting(1e-5, 0.5, check_every=2, min_width=0.25)
    device, host = _both(THREE, 2, split)
    _assert_same(device, host)
    assert any("smallest width" in w for w in device[1])


@pytest.mark.usefixtures("capacity_16")
@pytest.mark.parametrize("inputs", ["uniform", "normal"])
def test_initial_partition_at_capacity(inputs):
    # 16 initial elements fill the first capacity: the first split overflows,
    # the host grows the slots and the loop splits there again (the tables
    # hold a tree per initial interval).
    problem = quarter_car_problem("step", inputs, "table2")
    device, host = _both(problem, 3, vp.AdaptiveSplitting(), elements=(4, 4))
    _assert_same(device, host)
    assert device[0].n_elements[-1] > 16


def _host_loop(problem, split):
    return _adaptive._Loop(problem, 2, vp.ECM(), split, vp.NoProgressMeter())


@pytest.mark.parametrize("problem", [THREE, MIXED], ids=["uniform", "mixed"])
@pytest.mark.parametrize("seed", range(8))
def test_divide_against_the_host(seed, problem):
    """Random slots, scores (with ties) and halving dimensions: the same boxes,
    table rows, slots, birth times, nodes, projections, parents and parents'
    bases at the children."""
    rng = np.random.default_rng(seed)
    split = vp.AdaptiveSplitting(0.3, max_elements=int(rng.integers(8, 40)))
    loop = _host_loop(problem, split)
    loop.prepare(np.zeros((1, 3)), np.ones((1, 3)))
    # Capacity 16 often overflows (then nothing changes).
    n_cap, count = 16 * (1 + seed % 2), int(rng.integers(1, 17))
    lows, highs = [np.zeros(3)], [np.ones(3)]
    while len(lows) < count:  # random halvings of the cube
        k, i = int(rng.integers(len(lows))), int(rng.integers(3))
        mid = (lows[k][i] + highs[k][i]) / 2
        upper = lows[k].copy()
        upper[i] = mid
        lows.append(upper)
        highs.append(highs[k].copy())
        highs[k] = highs[k].copy()
        highs[k][i] = mid
    low, high = np.stack(lows), np.stack(highs)
    born = rng.choice(loop.ts[:5], count)
    slots = loop.slots(low, high, born, n_cap)
    score = np.round(rng.uniform(0.0, 1.0, n_cap), 1)
    dims = rng.uniform(size=(n_cap, 3)) < 0.5
    narrow = dims & (rng.uniform(size=(n_cap, 3)) < 0.2)
    i = 7
    v = Verdict(jnp.asarray(score), jnp.asarray(dims), jnp.asarray(narrow), None)
    divide = functools.partial(
        _device_split.divide, loop.tables, loop.builder.index, loop.order
    )
    out = jax.jit(divide)(loop.ts[i], slots, v, loop.criterion)
    new = loop.split_in_place(i, slots, score, dims, narrow)
    assert bool(out.overflow) == bool(new.overflow)
    assert bool(out.held) == bool(new.held)
    for name in ("low", "high", "node", "born", "count"):
        np.testing.assert_array_equal(
            getattr(out.slots, name), getattr(new.slots, name)
        )
    # `shift + scale * z`: the compiled program may fuse it (one rounding).
    np.testing.assert_allclose(out.slots.xi, new.slots.xi, rtol=4e-16, atol=0)
    # The host inverts the ECM matrix, the device takes it from Gram-Schmidt.
    np.testing.assert_allclose(
        out.slots.projection, new.slots.projection, rtol=0, atol=1e-12
    )
    changed = new.rows[new.rows < n_cap]
    np.testing.assert_array_equal(np.flatnonzero(out.changed), np.sort(changed))
    np.testing.assert_array_equal(
        np.asarray(out.source)[changed], new.parents[: changed.size]
    )
    np.testing.assert_allclose(
        np.asarray(out.values)[changed], new.values[: changed.size], rtol=0, atol=1e-13
    )
