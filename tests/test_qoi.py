"""Quantities of interest of a trajectory against closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import Decay

import vehpc as vp
from vehpc import qoi

TS = jnp.linspace(0.0, 2.0 * np.pi, 4001)
YS = jnp.stack([jnp.sin(TS), jnp.cos(TS)], axis=-1)
# The largest error of linear interpolation of sin on this grid: dt^2 / 8.
INTERP = (2.0 * np.pi / 4000) ** 2 / 8


def test_peak_rms_value_on_sine():
    assert float(qoi.Peak(0)(TS, YS)) == pytest.approx(1.0, abs=INTERP)
    # Over [pi, 2 pi] sin is <= 0: its largest value is 0 at pi, its largest
    # magnitude 1 at 3 pi / 2.
    late = qoi.Peak(0, start=np.pi, stop=2 * np.pi)
    assert abs(float(late(TS, YS))) <= 2 * np.pi / 4000
    magnitude = qoi.Peak(0, start=np.pi, absolute=True)
    assert float(magnitude(TS, YS)) == pytest.approx(1.0, abs=INTERP)
    # The trapezoidal rule is exact to rounding for a periodic integrand over
    # its period: the RMS of sin is 1 / sqrt 2.
    assert float(qoi.RMS(0)(TS, YS)) == pytest.approx(2**-0.5, rel=1e-12)
    assert float(qoi.Value(1, 1.0)(TS, YS)) == pytest.approx(np.cos(1.0), abs=INTERP)


def test_time_above_and_first_passage_on_sine():
    # sin > 1/2 on (pi / 6, 5 pi / 6); each crossing is off by O(dt^2).
    above = qoi.TimeAbove(0, 0.5)(TS, YS)
    assert float(above) == pytest.approx(2 * np.pi / 3, abs=1e-5)
    first = qoi.FirstPassage(0, 0.5)(TS, YS)
    assert float(first) == pytest.approx(np.pi / 6, abs=1e-5)
    # Never above 2: censored at the end; above -2 from the start.
    assert float(qoi.FirstPassage(0, 2.0)(TS, YS)) == pytest.approx(2 * np.pi)
    assert float(qoi.FirstPassage(0, -2.0)(TS, YS)) == 0.0
    window = qoi.TimeAbove(1, 0.0, start=0.0, stop=np.pi)  # cos > 0 on [0, pi/2)
    assert float(window(TS, YS)) == pytest.approx(np.pi / 2, abs=1e-5)


def test_piecewise_linear_crossings_are_exact():
    ts = jnp.array([0.0, 1.0, 2.0, 3.0, 4.0])
    ys = jnp.array([0.0, 2.0, 0.0, 2.0, 0.0])[:, None]
    assert float(qoi.TimeAbove(0, 1.0)(ts, ys)) == 2.0
    assert float(qoi.TimeAbove(0, 0.5)(ts, ys)) == 3.0
    assert float(qoi.FirstPassage(0, 1.5)(ts, ys)) == 0.75
    assert float(qoi.Value(0, 2.5)(ts, ys)) == 1.0


def test_arithmetic_and_function():
    a, b = qoi.Peak(0), qoi.RMS(1)
    pa, pb = float(a(TS, YS)), float(b(TS, YS))
    cases = {
        a - 2 * b: pa - 2 * pb,
        1 + a / b: 1 + pa / pb,
        3.0 / a - b: 3.0 / pa - pb,
        -a + b * b: -pa + pb * pb,
        abs(-a): abs(pa),
        qoi.Function(jnp.maximum, a, b): max(pa, pb),
        qoi.Function(lambda ts, ys: jnp.mean(ys[:, 0])): float(jnp.mean(YS[:, 0])),
    }
    for q, expected in cases.items():
        assert float(q(TS, YS)) == pytest.approx(expected, rel=1e-14)
    batch = jnp.stack([YS, 2 * YS])
    np.testing.assert_allclose(qoi.evaluate(a - b, TS, batch), [pa - pb, 2 * (pa - pb)])
    with pytest.raises(TypeError, match="combines with numbers"):
        a + "x"
    with pytest.raises(TypeError, match="callable"):
        qoi.Function(3.0)


def test_gradient_of_time_above_in_the_threshold():
    # On the triangle 0 -> 2 -> 0 (slope 2), time above c is 2 - c per peak.
    ts = jnp.array([0.0, 1.0, 2.0, 3.0, 4.0])
    ys = jnp.array([0.0, 2.0, 0.0, 2.0, 0.0])[:, None]

    def time_above(c):
        return qoi.TimeAbove(0, c)(ts, ys)

    assert float(jax.grad(time_above)(0.7)) == pytest.approx(-2.0, rel=1e-12)


def test_bad_quantities_are_refused_before_compiling():
    problem = vp.Problem(Decay(), {"k": vp.Normal(1.0, 0.1)}, jnp.linspace(0, 2, 5))
    with pytest.raises(ValueError, match="`state` must be below the 1 states"):
        vp.Event(problem, qoi.Peak(1), 0.5)
    with pytest.raises(ValueError, match=r"`time` must lie within the output times"):
        vp.Event(problem, qoi.Value(0, 3.0), 0.5)
    with pytest.raises(ValueError, match="holds 1 output time"):
        vp.Event(problem, qoi.RMS(0, start=0.1, stop=0.6), 0.5)
    with pytest.raises(ValueError, match="`stop` must be after `start`"):
        qoi.Peak(0, start=1.0, stop=0.5)
    with pytest.raises(TypeError, match="`state` must be an integer"):
        qoi.Peak(0.5)
    with pytest.raises(TypeError, match="`qoi` must be a vehpc.qoi quantity"):
        vp.Event(problem, lambda ts, ys: ys[-1, 0], 0.5)
