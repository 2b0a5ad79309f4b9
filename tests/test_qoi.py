"""Quantities of interest of a trajectory against closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import Decay
from scipy.stats import norm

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
    with pytest.raises(ValueError, match="`output` must be below the 1 states"):
        vp.Event(problem, qoi.Peak(1), 0.5)
    with pytest.raises(ValueError, match=r"`time` must lie within the output times"):
        vp.Event(problem, qoi.Value(0, 3.0), 0.5)
    with pytest.raises(ValueError, match="holds 1 output time"):
        vp.Event(problem, qoi.RMS(0, start=0.1, stop=0.6), 0.5)
    with pytest.raises(ValueError, match="`stop` must be after `start`"):
        qoi.Peak(0, start=1.0, stop=0.5)
    with pytest.raises(TypeError, match="`output` must be a state index"):
        qoi.Peak(0.5)
    with pytest.raises(TypeError, match="`qoi` must be a vehpc.qoi quantity"):
        vp.Event(problem, lambda ts, ys: ys[-1, 0], 0.5)


def test_load_transfer_ratio_at_steady_state():
    """In a steady turn on flat ground the suspension carries the sprung mass's
    roll moment `ms h (a_y + g phi)` (eq 44 with the rates zero and eq 43's
    lateral force `m a_y`), so LTR = 2 ms h (a_y / g + phi) / (m yw) with a_y
    = V psi'. An understeering car's tyres (40 kN/rad, CG 1.2 m behind the
    front axle, 1.4 m ahead of the rear) settle within seconds (slowest mode
    -4.5 /s); Table 5's defaults oversteer past their critical speed."""
    model = vp.models.RollYawVehicle(
        terrain=vp.terrain.FlatTerrain(),
        steering=vp.models.ConstantSteer(0.02),
        Cf=40e3,
        Cr=40e3,
        lf=1.2,
        lr=1.4,
    )
    tight = vp.Integrator(rtol=1e-10, atol=1e-12)
    ts = jnp.linspace(0, 20, 21)
    problem = vp.Problem(model, {"kf": vp.Uniform(29e3, 31e3)}, ts, tight)
    ys = vp.solve_ensemble(problem, jnp.array([[30e3]]))[0]
    t, y = problem.ts[-1], ys[-1]
    rates = model.vector_field(t, y)[jnp.array([0, 2, 3, 4])]
    np.testing.assert_allclose(rates, 0.0, atol=1e-10)
    a_y = model.V * y[2]
    expected = 2 * model.ms * model.h * (a_y / model.g + y[3]) / (model.m * model.yw)
    ltr = model.load_transfer_ratio(t, y)
    assert float(ltr) == pytest.approx(float(expected), rel=1e-8)
    assert float(ltr) > 0  # a left turn (delta > 0) loads the right wheels


def test_model_outputs_use_each_members_fields():
    """The peak tyre force with `ku` uncertain: each member's own `ku` enters
    the output (the QoI sees the member's model)."""
    model = vp.models.QuarterCar()
    problem = vp.Problem(
        model, {"ku": vp.Uniform(1800.0, 2200.0)}, jnp.linspace(0.0, 2.0, 201)
    )
    ku = np.array([1850.0, 2000.0, 2150.0])
    peak = qoi.Peak(vp.models.QuarterCar.tyre_force)
    event = vp.Event(problem, peak, 1000.0)
    # The standard normal points whose inputs are `ku`.
    u = norm.ppf((ku - 1800.0) / 400.0)[:, None]
    ys = np.asarray(vp.solve_ensemble(problem, jnp.asarray(ku[:, None])))
    road = np.asarray(jax.vmap(model.road)(problem.ts))
    expected = np.max(ku[:, None] * (road - ys[:, :, 2]), axis=1)
    np.testing.assert_allclose(
        event.limit_state(jnp.asarray(u)), 1000.0 - expected, rtol=1e-9
    )
    travel = qoi.Peak(vp.models.QuarterCar.suspension_travel, absolute=True)
    value = qoi.evaluate(travel, problem.ts, ys[1], model)
    assert float(value) == pytest.approx(np.max(np.abs(ys[1, :, 0] - ys[1, :, 2])))
    with pytest.raises(ValueError, match="needs the member's model"):
        peak(problem.ts, jnp.asarray(ys[0]))
