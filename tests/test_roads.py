"""ISO 8608 random roads: their spectrum, the variance their modes hold, and
the linear quarter car's response against its frequency response."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

import vehpc as vp
from vehpc.models import ISO8608Road, QuarterCar


def test_welch_psd_of_realisations_matches_iso_8608():
    """1000 realisations of a class C road (200 modes, L = 200 m) sampled every
    0.1 m over one period: Welch's estimate (Hann, 50 m segments, 4 modes a
    bin) within 5% of Gd(n) on 0.15-0.95 cycles/m. Each bin averages about
    7000 segments (2.5% standard error at most). Below 0.15 the window's
    leakage from the n^-2 spectrum biases the estimate up (+15% at 0.06,
    measured), which is the estimator's, not the road's."""
    n_terms, speed, dx = 200, 10.0, 0.1
    road = ISO8608Road("C", n_terms, speed, length=200.0)
    t = jnp.asarray(np.arange(2000) * dx / speed)
    xi = np.random.default_rng(0).standard_normal((1000, 2 * n_terms))

    def profile(v):
        r = ISO8608Road("C", n_terms, speed, length=200.0, xi=tuple(v))
        return jax.vmap(r)(t)

    z = np.asarray(jax.jit(jax.vmap(profile))(jnp.asarray(xi)))
    f, p = scipy.signal.welch(z, fs=1 / dx, nperseg=500, axis=-1)
    inside = (f >= 0.15) & (f <= 0.95)
    ratio = p.mean(axis=0)[inside] / road.psd(f[inside])
    assert np.all(np.abs(ratio - 1) < 0.05), ratio
    # The profile's variance is the modes' (one std of the sample variance).
    assert z.var() == pytest.approx(np.sum(road.sigmas**2), rel=0.02)


def test_variance_captured_against_the_band_integral():
    """Modes k / 10 on the band [0.1, 1] cycles/m: all ten cover it; the first
    m cover [0.1, m / 10 + 0.05], whose share of int n^-2 is closed form."""
    whole = ISO8608Road("B", 10, 20.0, length=10.0, band=(0.1, 1.0))
    assert whole.variance_captured() == pytest.approx(1.0, rel=1e-12)
    for m in (1, 3, 6):
        part = ISO8608Road("B", m, 20.0, length=10.0, band=(0.1, 1.0))
        top = m / 10 + 0.05
        expected = (1 / 0.1 - 1 / top) / (1 / 0.1 - 1 / 1.0)
        assert part.variance_captured() == pytest.approx(expected, rel=1e-12)
    # Classes differ by a factor 4 in Gd.
    c = ISO8608Road("C", 10, 20.0, length=10.0, band=(0.1, 1.0))
    np.testing.assert_allclose(c.sigmas**2, 4 * whole.sigmas**2, rtol=1e-12)
    assert whole.psd(0.1) == pytest.approx(64e-6)


def _frequency_response(car, omega):
    """x1's complex amplitude per unit road amplitude at `omega` (rad/s), from
    the hand-written mass, damping and stiffness matrices."""
    ms, mu, c, ks, ku = (float(getattr(car, k)) for k in ("ms", "mu", "c", "ks", "ku"))
    m = np.diag([ms, mu])
    c = c * np.array([[1.0, -1.0], [-1.0, 1.0]])
    k = ks * np.array([[1.0, -1.0], [-1.0, 1.0]]) + np.diag([0.0, ku])
    force = np.array([0.0, ku])
    return np.array(
        [np.linalg.solve(-(w**2) * m + 1j * w * c + k, force)[0] for w in omega]
    )


def test_linear_quarter_car_on_a_random_road_against_its_frequency_response():
    """A linear quarter car (body 1.3 Hz, damping ratio 0.31) at 20 m/s on a
    class C road of 40 modes: x1 is linear in the 80 inputs, so gPC of order 1
    is exact, and once the start's transient has decayed (e^-2.5t) its std is
    the stationary sum_k sigma_k^2 |H(2 pi v n_k)|^2 (measured: 4e-9), and
    within 2% of the continuous integral of |H|^2 Gd over the modes' band
    (measured: 0.12%)."""
    road = ISO8608Road("C", 40, 20.0)
    car = QuarterCar(
        road=road, spring="linear", ks=2e4, ku=2e5, ms=300.0, mu=40.0, c=1500.0
    )
    problem = vp.Problem(car, road.uncertain(), jnp.linspace(0.0, 10.0, 101))
    std = np.asarray(vp.gpc(problem, 1).std[80:, 0])
    gain = np.abs(_frequency_response(car, 2 * np.pi * road.speed * road.frequencies))
    discrete = np.sqrt(np.sum(road.sigmas**2 * gain**2))
    np.testing.assert_allclose(std, discrete, rtol=1e-6)
    half = 0.5 / road.length
    n = np.linspace(road.frequencies[0] - half, road.frequencies[-1] + half, 20001)
    n = n[n >= road.band[0]]
    h = np.abs(_frequency_response(car, 2 * np.pi * road.speed * n))
    continuous = np.sqrt(np.trapezoid(h**2 * road.psd(n), n))
    assert discrete == pytest.approx(continuous, rel=0.02)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"road_class": "Z"}, "road_class"),
        ({"n_terms": 0}, "n_terms"),
        ({"speed": 0.0}, "speed"),
        ({"speed": -5.0}, "speed"),
        ({"length": 0.0}, "length"),
        ({"band": (1.0, 0.5)}, "band"),
        ({"n_terms": 1000}, "do not fit in the band"),
        ({"n_terms": 2, "xi": (0.0,) * 3}, "xi"),
        ({"waviness": -1.0}, "waviness"),
    ],
)
def test_bad_road_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ISO8608Road(**kwargs)


@pytest.mark.parametrize(
    "name, match",
    [
        ("road.xi[99]", "out of range"),
        ("road.speed[0]", "not a tuple"),
        ("road.xi[a]", "not a field name"),
        ("road.nope[0]", "has no field 'nope'"),
    ],
)
def test_tuple_entries_as_uncertain_inputs(name, match):
    road = ISO8608Road("A", 3, 10.0)
    car = QuarterCar(road=road, spring="linear", ks=2e4)
    ts = jnp.linspace(0.0, 1.0, 3)
    problem = vp.Problem(car, {"road.xi[4]": vp.Normal(0.0, 1.0)}, ts)
    assert problem.names == ("road.xi[4]",)
    with pytest.raises(ValueError, match=match):
        vp.Problem(car, {name: vp.Normal(0.0, 1.0)}, ts)


def test_quarter_car_spring_must_be_known():
    with pytest.raises(ValueError, match="spring"):
        QuarterCar(spring="quadratic")


# ISO 2631-1 Table 3, Wk at the one-third-octave bands 0.1 to 125 Hz (the
# standard's factors, to three digits).
WK_TABLE = {
    0.1: 0.0312, 0.2: 0.121, 0.315: 0.263, 0.5: 0.418, 0.63: 0.459, 0.8: 0.477,
    1.0: 0.482, 1.25: 0.484, 1.6: 0.494, 2.0: 0.531, 2.5: 0.631, 3.15: 0.804,
    4.0: 0.967, 5.0: 1.039, 6.3: 1.054, 8.0: 1.036, 10.0: 0.988, 12.5: 0.902,
    16.0: 0.768, 20.0: 0.636, 25.0: 0.513, 31.5: 0.405, 40.0: 0.314, 50.0: 0.246,
    63.0: 0.186, 80.0: 0.132, 100.0: 0.0887, 125.0: 0.054,
}  # fmt: skip


def test_wk_against_the_standards_table():
    """Within 0.5%: the table's three digits at nominal band frequencies
    (measured: 0.28% at most, at 80 Hz)."""
    f = np.asarray(list(WK_TABLE))
    got = np.asarray(vp.qoi.iso2631_wk(f))
    np.testing.assert_allclose(got, list(WK_TABLE.values()), rtol=5e-3)
    assert float(vp.qoi.iso2631_wk(0.0)) == 0.0


def test_weighted_rms_of_sinusoids():
    """Two sinusoids of whole periods over the record: a_w^2 = sum (Wk(f) A)^2
    / 2, exactly (no leakage), whatever the offset."""
    ts = jnp.arange(1000.0) * 0.01

    def signal(model, t, y):
        return 0.3 + 2.0 * jnp.sin(2 * jnp.pi * 1.0 * t) + jnp.cos(2 * jnp.pi * 5 * t)

    qoi = vp.qoi.WeightedRMS(signal)
    got = vp.qoi.evaluate(qoi, ts, jnp.zeros((1000, 1)), QuarterCar())
    wk = np.asarray(vp.qoi.iso2631_wk(np.array([1.0, 5.0])))
    expected = np.sqrt(((2.0 * wk[0]) ** 2 + wk[1] ** 2) / 2)
    assert float(got) == pytest.approx(expected, rel=1e-10)
    with pytest.raises(ValueError, match="equally spaced"):
        vp.qoi.WeightedRMS(0).check(np.array([0.0, 1.0, 3.0]), 1)


def test_weighted_body_acceleration_on_a_random_road():
    """One realisation of the road (every a_k = 1, b_k = 0) under the linear
    quarter car: over 10-20 s, one period of the road at 20 m/s (each mode
    whole periods) and long after the start's transient, a_w^2 = sum_k
    (sigma_k omega_k^2 |H(omega_k)| Wk(f_k))^2 / 2 from the frequency
    response (measured: 4e-8)."""
    road = ISO8608Road("C", 40, 20.0, xi=(1.0,) * 40 + (0.0,) * 40)
    car = QuarterCar(
        road=road, spring="linear", ks=2e4, ku=2e5, ms=300.0, mu=40.0, c=1500.0
    )
    ts = jnp.linspace(0.0, 20.0, 2001)
    problem = vp.Problem(car, {"c": vp.Uniform(1000.0, 2000.0)}, ts)
    ys = vp.solve_ensemble(problem, jnp.array([[1500.0]]))[0]
    # 10 s to 19.99 s: one period of the road.
    qoi = vp.qoi.WeightedRMS(QuarterCar.body_acceleration, start=10.0, stop=19.995)
    got = float(vp.qoi.evaluate(qoi, ts, ys, car))
    # Inside gPC's compiled solve (the QoI bound to the times), c within 1e-3.
    narrow = vp.Problem(car, {"c": vp.Uniform(1500.0 - 1e-3, 1500.0 + 1e-3)}, ts)
    pc = vp.gpc(narrow, 1, qoi=qoi)
    assert float(pc.mean[0, 0]) == pytest.approx(got, rel=1e-6)
    omega = 2 * np.pi * road.speed * road.frequencies
    gain = omega**2 * np.abs(_frequency_response(car, omega))
    wk = np.asarray(vp.qoi.iso2631_wk(omega / (2 * np.pi)))
    expected = np.sqrt(np.sum((road.sigmas * gain * wk) ** 2) / 2)
    print("REL", got / expected - 1)
    assert got == pytest.approx(expected, rel=1e-5)
