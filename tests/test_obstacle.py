"""The MuJoCo skid-steer robot over step obstacles (paper section 5).

References: geometry (on flat ground the roll is 0 and the speed the commanded
one; with both left wheels on a step of height H the roll is asin(H / track)),
scipy quadrature of that plateau roll over H ~ U(a, b), and a Monte Carlo run
in the test for the gPC statistics.
"""

import jax
import numpy as np
import pytest
import scipy.integrate

import vehpc as vp

mujoco = pytest.importorskip("mujoco")

from vehpc.physics import SkidSteerRobot, obstacle_problem  # noqa: E402

# A short run: the front wheels meet the step at ~0.6 s; from ~1.7 s to
# ~2.1 s both left wheels are on it (checked over 64 random inputs: the roll is
# within 0.1 deg of asin(H / track) there), before the front wheel comes down.
TS = np.linspace(0.0, 2.0, 21)
PLATEAU = TS >= 1.75
SHORT = dict(n_obstacles=1, obstacle_start=0.35)
UNCERTAIN = {
    "added_mass": vp.Uniform(0.0, 2.6),
    "obstacle_height": vp.Uniform(0.025, 0.045),
    "friction": vp.Uniform(0.2, 0.7),
}


def _run(robot, ts=TS):
    return robot.simulate((), np.zeros((1, 0)), ts)[0]


def test_deterministic():
    robot = SkidSteerRobot(obstacle_height=0.04, friction=0.3, **SHORT)
    names = ("added_mass", "friction")
    params = np.array([[1.0, 0.3], [2.0, 0.6], [1.0, 0.3]])
    a = robot.simulate(names, params, TS)
    b = robot.simulate(names, params, TS)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[0], a[2])  # same inputs, another thread
    assert a.shape == (3, len(TS), 3)
    assert not np.array_equal(a[0], a[1])


def test_flat_ground_no_roll_and_speed_settles():
    ts = np.linspace(0.0, 2.5, 126)
    out = _run(SkidSteerRobot(n_obstacles=0, friction=0.4), ts)
    roll, x, y = out.T
    # A symmetric robot on flat ground. MuJoCo's cylinder-plane contact points
    # of the left and right tyres are not exact mirror images, so settling into
    # the soft contact at the start gives a roll of ~1e-6 rad, which decays;
    # an obstacle of 2.5 cm rolls it by 0.06 rad.
    assert np.max(np.abs(roll)) < 1e-5
    assert np.max(np.abs(roll[ts > 1.0])) < 1e-8
    assert np.max(np.abs(y)) < 1e-5
    # Wheel speed servo ramps to V / r over 0.5 s; with no load to speak of the
    # tyres barely slip (creep of a soft contact), so v -> V within 1%.
    speed = np.gradient(x, ts)
    late = ts >= 1.5
    np.testing.assert_allclose(speed[late], 0.4, rtol=0.01)
    assert np.all(np.abs(speed[ts < 0.3]) < 0.4)  # starts from rest


def test_roll_grows_with_height_and_matches_geometry():
    rolls = []
    for h in (0.025, 0.035, 0.045):
        out = _run(SkidSteerRobot(obstacle_height=h, friction=0.5, **SHORT))
        plateau = out[PLATEAU, 0]
        # Both left wheels on the step, the right ones on the ground: a rigid
        # robot rolls by asin(H / track); contact penetration (~1 mm) bounds
        # the difference.
        np.testing.assert_allclose(plateau, np.arcsin(h / 0.40), atol=2e-3)
        rolls.append(plateau.mean())
    assert rolls[0] < rolls[1] < rolls[2]


def _problem():
    return vp.Problem(SkidSteerRobot(**SHORT), UNCERTAIN, TS)


def test_gpc_plateau_roll_against_quadrature():
    pc = vp.gpc(_problem(), order=3)
    assert pc.coefficients.shape == (20, len(TS), 3)
    # Plateau roll = asin(H / track), H ~ U(0.025, 0.045) only.
    a, b, track = 0.025, 0.045, 0.40

    def moment(k):
        f = lambda h: np.arcsin(h / track) ** k / (b - a)  # noqa: E731
        return scipy.integrate.quad(f, a, b)[0]

    mean, var = moment(1), moment(2) - moment(1) ** 2
    # The simulated plateau is asin(H / track) to ~2e-3 rad (see above), which
    # bounds the mean's error; the contact error varies by ~3e-4 rad between
    # inputs, and ECM's interpolation amplifies that at 1.8 s (std 18% high),
    # where the robot is still settling, so the std is compared from 1.9 s.
    settled = TS >= 1.85
    np.testing.assert_allclose(pc.mean[PLATEAU, 0], mean, atol=2e-3)
    np.testing.assert_allclose(pc.std[settled, 0], np.sqrt(var), rtol=0.03)
    sobol = pc.sobol().first["obstacle_height"][settled, 0]
    assert np.all(sobol > 0.95)


@pytest.mark.slow
def test_gpc_against_monte_carlo():
    problem = _problem()
    n = 200
    mc = vp.monte_carlo(problem, n=n, sampler="random", key=jax.random.key(0))

    def check(pc, sel, outputs):
        for j in outputs:
            s = mc.std[sel, j]
            # Mean: within 4 standard errors of the Monte Carlo mean.
            err = np.abs(pc.mean[sel, j] - mc.mean[sel, j])
            assert np.all(err < 4 * s / np.sqrt(n) + 1e-9), (pc.rule, j, err)
            # Std: se(s) ~ s sqrt((kurtosis - 1) / (4 n)) <= s / sqrt(2 n) for
            # these bounded, unimodal outputs; within 4 of those.
            err = np.abs(pc.std[sel, j] - s)
            assert np.all(err < 4 * s / np.sqrt(2 * n) + 1e-9), (pc.rule, j, err)

    # From the plateau on, the response is smooth in the inputs (while a wheel
    # climbs, the climb's timing makes the response at a fixed time nearly
    # discontinuous, which P = 3 does not resolve). Tensor Gauss P = 3 (64
    # solves) agrees on roll and path.
    check(vp.gpc(problem, order=3, nodes="gauss"), TS >= 1.75, (0, 1, 2))
    # ECM P = 3 (20 solves) interpolates: it agrees on the roll (a function of
    # the height alone), but amplifies the millimetre-scale, non-polynomial
    # friction dependence of the path (x, y) into errors far above the
    # sampling error, so the path is checked with Gauss nodes only.
    check(vp.gpc(problem, order=3), TS >= 1.85, (0,))


def test_scenarios():
    p1, p2 = obstacle_problem(1), obstacle_problem(2)
    assert p1.names == p2.names == ("added_mass", "obstacle_height", "friction")
    assert p1.model.n_obstacles == 1 and p2.model.n_obstacles == 2
    assert float(p1.distributions[1].high) == 0.064
    assert float(p2.distributions[1].high) == 0.045
    assert float(p1.ts[-1]) == 4.0 and float(p2.ts[-1]) == 5.5
    xml = p2.model.mjcf()
    model = mujoco.MjModel.from_xml_string(xml)
    geom = mujoco.mjtObj.mjOBJ_GEOM
    step = [mujoco.mj_name2id(model, geom, f"step{k}") for k in (0, 1)]
    gap = (model.geom_pos[step[1], 0] - model.geom_size[step[1], 0]) - (
        model.geom_pos[step[0], 0] + model.geom_size[step[0], 0]
    )
    np.testing.assert_allclose(gap, 0.2)
    np.testing.assert_allclose(2 * model.geom_size[step[0], 0], 0.5)
    # Table 8: 14 kg vehicle + 12 kg payload.
    np.testing.assert_allclose(model.body_subtreemass[1], 26.0)


def test_bad_inputs():
    with pytest.raises(ValueError, match="has no field 'height'"):
        vp.Problem(SkidSteerRobot(), {"height": vp.Uniform(0.0, 1.0)}, TS)
    with pytest.raises(ValueError, match="`obstacle_height` must be finite and > 0"):
        SkidSteerRobot(obstacle_height=-0.01)
    with pytest.raises(ValueError, match="`friction`"):
        SkidSteerRobot(friction=0.0)
    with pytest.raises(ValueError, match="`n_obstacles` must be 0, 1 or 2"):
        SkidSteerRobot(n_obstacles=3)
    with pytest.raises(ValueError, match="multiple of `timestep`"):
        SkidSteerRobot(control_period=0.003)
    with pytest.raises(ValueError, match="`scenario` must be one of"):
        obstacle_problem(3)
    # A range reaching negative heights fails before anything is simulated,
    # naming the member and the parameter.
    problem = vp.Problem(
        SkidSteerRobot(**SHORT), {"obstacle_height": vp.Uniform(-0.01, 0.03)}, TS
    )
    with pytest.raises(ValueError, match=r"\(member \d+\): `obstacle_height`"):
        vp.gpc(problem, order=2)
    # A static field is refused when the problem is built.
    with pytest.raises(ValueError, match="'n_obstacles' of 'SkidSteerRobot' is static"):
        vp.Problem(SkidSteerRobot(), {"n_obstacles": vp.Uniform(0, 2)}, TS)
    with pytest.raises(ValueError, match="'n_obstacles' cannot be uncertain"):
        SkidSteerRobot().simulate(("n_obstacles",), np.ones((1, 1)), TS)
    with pytest.raises(ValueError, match="start at t >= 0"):
        SkidSteerRobot().simulate((), np.zeros((1, 0)), np.array([-1.0, 1.0]))
