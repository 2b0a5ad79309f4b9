"""Adaptive MEgPC's split on the device (uniform inputs, `restart="deferred"`)
against the host callback's, which `_adaptive._DEVICE_SPLIT = False` forces."""

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vehpc as vp
from vehpc._megpc import _adaptive, _device_split
from vehpc._megpc._splitting import Verdict
from vehpc.studies import quarter_car_problem


def _both(problem, order, split, **kwargs):
    """The run with splits on the device and by the host callback, with the
    warnings of each."""
    out = []
    for device in (True, False):
        _adaptive._DEVICE_SPLIT = device
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                result = vp.megpc(problem, order, split, **kwargs)
        finally:
            _adaptive._DEVICE_SPLIT = True
        out.append((result, sorted(str(w.message) for w in caught)))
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
    for name in ("nodes", "local_shift", "local_scale", "local_a", "local_b"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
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


def test_quarter_car():
    device, host = _both(QUARTER_CAR, 3, vp.AdaptiveSplitting())
    _assert_same(device, host)
    assert len(device[0].split_times) > 5


def test_device_split_makes_no_callback(monkeypatch):
    def refuse(*args):
        raise AssertionError("the host callback was called")

    monkeypatch.setattr(_adaptive, "_host_split", refuse)
    me = vp.megpc(QUARTER_CAR, 3, vp.AdaptiveSplitting())
    assert len(me.elements) > 8


def test_three_inputs_split_several_dimensions_at_once():
    # theta2 = 0.1: elements are halved along two or three dimensions at a time,
    # and the count crosses the first capacity (16) inside the run.
    split = vp.AdaptiveSplitting(1e-4, 0.5, 0.1, check_every=2)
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


def test_initial_partition_at_capacity():
    # 16 initial elements fill the first capacity: the first split overflows,
    # the host grows the slots and the loop splits there again.
    device, host = _both(QUARTER_CAR, 3, vp.AdaptiveSplitting(), elements=(4, 4))
    _assert_same(device, host)
    assert device[0].n_elements[-1] > 16


def _host_loop(problem, split):
    return _adaptive._Loop(problem, 2, vp.ECM(), split, vp.NoProgressMeter())


@pytest.mark.parametrize("seed", range(12))
def test_divide_against_the_host(seed):
    """Random slots, scores (with ties) and halving dimensions: the same boxes,
    slots, birth times, nodes, parents and parents' bases at the children."""
    rng = np.random.default_rng(seed)
    split = vp.AdaptiveSplitting(0.3, max_elements=int(rng.integers(8, 40)))
    loop = _host_loop(THREE, split)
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
    design = _device_split.uniform_design(loop.builder)
    v = Verdict(jnp.asarray(score), jnp.asarray(dims), jnp.asarray(narrow), None)
    divide = functools.partial(
        _device_split.divide, design, loop.builder.index, loop.order
    )
    out = jax.jit(divide)(loop.ts[i], slots, v, loop.criterion)
    new = loop.split_in_place(i, slots, score, dims, narrow)
    assert bool(out.overflow) == bool(new.overflow)
    assert bool(out.held) == bool(new.held)
    for name in ("low", "high", "born", "xi", "count"):
        np.testing.assert_array_equal(getattr(out, name), getattr(new.slots, name))
    changed = new.rows[new.rows < n_cap]
    np.testing.assert_array_equal(np.flatnonzero(out.changed), np.sort(changed))
    np.testing.assert_array_equal(
        np.asarray(out.source)[changed], new.parents[: changed.size]
    )
    np.testing.assert_allclose(
        np.asarray(out.values)[changed], new.values[: changed.size], rtol=0, atol=1e-13
    )
