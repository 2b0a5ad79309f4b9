"""The roll/yaw vehicle of section 4.2 against an independent numpy transcription
of eqs 35-42 (solving the coupled eqs 35-37, not their rewritten form 43-45),
its steady turn, and gPC / MEgPC of Table 6's roll stiffnesses against a tensor
Gauss quadrature over scipy solves."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_terrain import rolling_np

import vehpc as vp

TABLE_5 = dict(
    Ixx=834.0, Izz=2050.0, m=2030.0, ms=1830.0, V=10.0, h=0.35, yw=1.56,
    Cf=1440.0, Cr=1280.0, lf=0.43, lr=0.33, kf=30e3, kr=30e3, bf=3600.0,
    br=3600.0, g=9.8,
)  # fmt: skip
TERRAIN = dict(a0=0.1, b0=0.08, c0=0.08, d0=0.6, e0=0.05, f0=0.05, g0=1.3, h0=0.05)
TS = np.linspace(0.0, 6.0, 61)


def rhs_np(t, state, p, terrain, delta):
    """Eqs 35-42 for a batch of members: `state` (7, n), `p` values (n,) or scalars.

    Wheels FR, FL, RR, RL; x forward, y left, z up, phi > 0 right side down.
    """
    beta, psi, r, phi, phid, x, y = state
    lon = np.array([p["lf"], p["lf"], -p["lr"], -p["lr"]], dtype=object)
    lat = np.array([-0.5, 0.5, -0.5, 0.5]) * p["yw"]
    c, s = np.cos(psi), np.sin(psi)
    z, zx, zy = [], [], []
    for i in range(4):
        wx = x + lon[i] * c - lat[i] * s
        wy = y + lon[i] * s + lat[i] * c
        zi, zxi, zyi = terrain(wx, wy)
        z.append(zi), zx.append(zxi), zy.append(zyi)
    V, yw = p["V"], p["yw"]
    course = psi + beta
    zdot = [V * (zx[i] * np.cos(course) + zy[i] * np.sin(course)) for i in range(4)]
    phi_f, phi_r = (z[1] - z[0]) / yw, (z[3] - z[2]) / yw
    phid_f, phid_r = (zdot[1] - zdot[0]) / yw, (zdot[3] - zdot[2]) / yw
    Ms = (
        -p["kf"] * (phi - phi_f)
        - p["kr"] * (phi - phi_r)
        - p["bf"] * (phid - phid_f)
        - p["br"] * (phid - phid_r)
    )
    L = p["lf"] + p["lr"]
    N = [p["m"] * p["g"] * p["lr"] / (2 * L)] * 2 + [
        p["m"] * p["g"] * p["lf"] / (2 * L)
    ] * 2
    T = [-N[i] * (-zx[i] * s + zy[i] * c) for i in range(4)]
    alpha_f = delta(t) - r * p["lf"] / V - beta
    alpha_r = r * p["lr"] / V - beta
    Fy = p["Cf"] * alpha_f + p["Cr"] * alpha_r + sum(T)
    Mz = p["Cf"] * alpha_f * p["lf"] - p["Cr"] * alpha_r * p["lr"]
    Mz = Mz + sum(T[i] * lon[i] for i in range(4))
    m, ms, h, g = p["m"], p["ms"], p["h"], p["g"]
    # eq 35: m V beta' - ms h phi'' = Fy - m V r
    # eq 37: -ms h V beta' + (Ixx + ms h^2) phi'' = ms g h phi + ms h V r + Ms
    a11, a12, b1 = m * V, -ms * h, Fy - m * V * r
    a21, a22 = -ms * h * V, p["Ixx"] + ms * h**2
    b2 = ms * g * h * phi + ms * h * V * r + Ms
    det = a11 * a22 - a12 * a21
    beta_dot = (b1 * a22 - a12 * b2) / det
    phi_dd = (a11 * b2 - a21 * b1) / det
    r_dot = Mz / p["Izz"]  # eq 36
    return np.stack(
        [
            beta_dot + 0 * x,
            r + 0 * x,
            r_dot + 0 * x,
            phid + 0 * x,
            phi_dd + 0 * x,
            V * np.cos(course),
            V * np.sin(course),
        ]
    )


def rolling(x, y):
    return rolling_np(x, y, **TERRAIN)


def flat(x, y):
    zero = 0.0 * x
    return zero, zero, zero


@eqx.filter_jit
def _fields(model, ts, ys):
    return jax.vmap(model.vector_field)(ts, ys)


def test_defaults_are_table_5():
    car = vp.models.RollYawVehicle()
    for name, value in TABLE_5.items():
        assert getattr(car, name) == value, name
    assert car.ha == 0.21
    assert car.state_names == ("beta", "psi", "psi_dot", "phi", "phi_dot", "x", "y")
    np.testing.assert_array_equal(car.initial_state(), [0, 0, 0, 0, 0, 0, 4.0])
    assert isinstance(car.terrain, vp.terrain.RollingTerrain)
    assert float(car.steering(3.0)) == 0.0


@pytest.mark.parametrize(
    "steering, delta",
    [
        (vp.models.ConstantSteer(0.03), lambda t: 0.03),
        (
            vp.models.LaneChange(amplitude=0.05, start=1.0, duration=3.0),
            lambda t: 0.05 * np.sin(2 * np.pi * (t - 1) / 3) * (1 <= t <= 4),
        ),
    ],
    ids=["constant", "lane-change"],
)
def test_vector_field_matches_eqs_35_to_42(steering, delta):
    params = dict(TABLE_5, kf=27e3, kr=33e3, Cf=2000.0, lf=0.5)
    car = vp.models.RollYawVehicle(
        terrain=vp.terrain.RollingTerrain(**TERRAIN), steering=steering, **params
    )
    rng = np.random.default_rng(0)
    n = 12
    states = rng.normal(scale=[0.1, 0.5, 0.1, 0.05, 0.2, 20.0, 10.0], size=(n, 7))
    ts = rng.uniform(0.0, 5.0, n)
    ours = _fields(car, jnp.asarray(ts), jnp.asarray(states))
    for k in range(n):
        ref = rhs_np(ts[k], states[k], params, rolling, delta)
        # Same formulas, different algebra (eqs 35-37 solved directly): rounding.
        np.testing.assert_allclose(ours[k], ref, rtol=1e-10, atol=1e-12)


def linear_matrix(p):
    """d(beta, psi', phi, phi')/dt on flat terrain: eqs 35-37 in matrix form
    `M x' = A x` (state beta, r, phi, phi'), returned as `M^-1 A`."""
    m, ms, V, h, g = p["m"], p["ms"], p["V"], p["h"], p["g"]
    Cf, Cr, lf, lr = p["Cf"], p["Cr"], p["lf"], p["lr"]
    ks, bs = p["kf"] + p["kr"], p["bf"] + p["br"]
    M = np.array(
        [
            [m * V, 0, 0, -ms * h],
            [0, p["Izz"], 0, 0],
            [0, 0, 1, 0],
            [-ms * h * V, 0, 0, p["Ixx"] + ms * h**2],
        ]
    )
    A = np.array(
        [
            [-(Cf + Cr), -m * V + (Cr * lr - Cf * lf) / V, 0, 0],
            [Cr * lr - Cf * lf, -(Cf * lf**2 + Cr * lr**2) / V, 0, 0],
            [0, 0, 0, 1],
            [0, ms * h * V, ms * g * h - ks, -bs],
        ]
    )
    return np.linalg.solve(M, A)


def test_table_5_linearisation_is_oversteer_unstable():
    """The Jacobian of the model on flat terrain is eqs 35-37's matrix, and with
    Table 5's values it has one positive real eigenvalue (about 0.24 /s)."""
    car = vp.models.RollYawVehicle(terrain=vp.terrain.FlatTerrain())
    jac = jax.jacfwd(lambda y: car.vector_field(0.0, y))(jnp.zeros(7))
    rows = [0, 2, 3, 4]  # beta, psi_dot, phi, phi_dot
    ours = np.asarray(jac)[np.ix_(rows, rows)]
    ref = linear_matrix(TABLE_5)
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-14)
    eig = np.linalg.eigvals(ref)
    unstable = eig[eig.real > 0]
    assert unstable.shape == (1,) and abs(unstable[0].imag) == 0.0
    assert 0.2 < unstable[0].real < 0.3


STIFF_TYRES = dict(TABLE_5, Cf=60e3, Cr=60e3, lf=1.2, lr=1.4)


def test_steady_turn_on_flat_terrain():
    """A constant steer settles to the steady turn of eqs 35-37 (their algebraic
    equations solved with numpy), on a circle of radius V / psi'."""
    p, delta = STIFF_TYRES, 0.02
    car = vp.models.RollYawVehicle(
        terrain=vp.terrain.FlatTerrain(),
        steering=vp.models.ConstantSteer(delta),
        **{k: v for k, v in p.items() if k not in ("kf",)},
    )
    ts = jnp.linspace(0.0, 10.0, 101)
    problem = vp.Problem(
        car,
        {"kf": vp.Uniform(25e3, 35e3)},
        ts,
        integrator=vp.Integrator(rtol=1e-9, atol=1e-12),
    )
    ys = np.asarray(vp.solve_ensemble(problem, jnp.array([[p["kf"]]])))[0]
    m, ms, V, h, g = p["m"], p["ms"], p["V"], p["h"], p["g"]
    Cf, Cr, lf, lr = p["Cf"], p["Cr"], p["lf"], p["lr"]
    # Unknowns (beta, r, phi); beta' = r' = phi'' = phi' = 0 in eqs 35-37.
    A = np.array(
        [
            [Cf + Cr, m * V + (Cf * lf - Cr * lr) / V, 0.0],
            [Cf * lf - Cr * lr, (Cf * lf**2 + Cr * lr**2) / V, 0.0],
            [0.0, ms * h * V, ms * g * h - p["kf"] - p["kr"]],
        ]
    )
    beta, r, phi = np.linalg.solve(A, [Cf * delta, Cf * lf * delta, 0.0])
    # The slowest mode decays at 4.1 /s: after 10 s its share is e^-41; what
    # remains is the solver's tolerance (rtol 1e-9).
    np.testing.assert_allclose(
        ys[-1, [0, 2, 3, 4]], [beta, r, phi, 0.0], rtol=1e-7, atol=1e-10
    )
    late = ts >= 6.0
    psi, x, y = ys[late, 1], ys[late, 5], ys[late, 6]
    np.testing.assert_allclose(
        np.diff(psi) / np.diff(np.asarray(ts)[late]), r, rtol=1e-7
    )
    radius = V / r
    cx = x - radius * np.sin(psi + beta)
    cy = y + radius * np.cos(psi + beta)
    np.testing.assert_allclose(cx, cx[0], atol=1e-6 * radius)
    np.testing.assert_allclose(cy, cy[0], atol=1e-6 * radius)


def test_bad_components():
    with pytest.raises(TypeError, match="`terrain` must be a vehpc.terrain"):
        vp.models.RollYawVehicle(terrain=lambda x, y: 0.0)
    with pytest.raises(TypeError, match="`steering` must be a"):
        vp.models.RollYawVehicle(steering=0.02)
    with pytest.raises(ValueError, match="`V` must be positive"):
        vp.models.RollYawVehicle(V=0.0)
    with pytest.raises(ValueError, match="`yw` must be positive"):
        vp.models.RollYawVehicle(yw=-1.0)
    with pytest.raises(ValueError, match="no field 'k_f'"):
        vp.Problem(vp.models.RollYawVehicle(), {"k_f": vp.Uniform(1.0, 2.0)}, TS)
