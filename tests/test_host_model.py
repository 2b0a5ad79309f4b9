"""A pure-numpy `AbstractHostModel` through `gpc` and `monte_carlo`: the same
closed-form moments as the JAX decay model, without JAX in the model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vehpc as vp


class NumpyDecay(vp.AbstractHostModel):
    """y(t) = y0 exp(-k t), evaluated with numpy on the host."""

    k: float = 1.0
    y0: float = 1.0
    calls: list = None  # records batch sizes, to check one call per batch

    output_names = ("y",)

    def simulate(self, names, params, ts):
        assert isinstance(params, np.ndarray) and isinstance(ts, np.ndarray)
        if self.calls is not None:
            self.calls.append(params.shape[0])
        rows = [self.with_values(names, p) for p in params]
        k = np.array([m.k for m in rows])[:, None]
        y0 = np.array([m.y0 for m in rows])[:, None]
        return (y0 * np.exp(-k * ts[None, :]))[..., None]


class Broken(NumpyDecay):
    def simulate(self, names, params, ts):
        out = super().simulate(names, params, ts)
        out[params[:, 0] > 1.2] = np.nan  # "diverged" members
        return out


TS = np.linspace(0.0, 2.0, 21)
UNCERTAIN = {"k": vp.Uniform(0.5, 1.5), "y0": vp.Uniform(1.0, 2.0)}


def _exact():
    # E[y0] E[exp(-k t)] and E[y0^2] E[exp(-2 k t)] for k ~ U(0.5, 1.5),
    # y0 ~ U(1, 2), independent.
    t = TS
    s = np.where(t > 0, t, 1.0)
    m1 = np.where(t > 0, (np.exp(-0.5 * s) - np.exp(-1.5 * s)) / s, 1.0)
    m2 = np.where(t > 0, (np.exp(-s) - np.exp(-3.0 * s)) / (2 * s), 1.0)
    mean = 1.5 * m1
    return mean, (7.0 / 3.0) * m2 - mean**2


def test_gpc_against_closed_form():
    calls = []
    problem = vp.Problem(NumpyDecay(calls=calls), UNCERTAIN, TS)
    pc = vp.gpc(problem, order=4)
    mean, var = _exact()
    # Order 4 in k over a unit-width range: the truncation error of exp(-k t)
    # for t <= 2 is below 1e-4 relative (the order-5 Legendre coefficient).
    np.testing.assert_allclose(pc.mean[:, 0], mean, rtol=1e-5)
    np.testing.assert_allclose(pc.var[:, 0], var, rtol=1e-3, atol=1e-12)
    assert pc.coefficients.shape == (15, len(TS), 1)
    assert calls == [15]  # all collocation nodes in one host call


def test_monte_carlo_against_closed_form():
    calls = []
    problem = vp.Problem(NumpyDecay(calls=calls), UNCERTAIN, TS)
    n = 3000
    mc = vp.monte_carlo(problem, n=n, key=jax.random.key(3), chunk_size=1024)
    mean, var = _exact()
    # |error| < 4 standard errors of the mean and of the variance (bounded
    # inputs: se(var) <~ var sqrt(2 / n)).
    assert np.all(np.abs(mc.mean[:, 0] - mean) < 4 * np.sqrt(var / n) + 1e-12)
    assert np.all(np.abs(mc.var[:, 0] - var) < 4 * var * np.sqrt(2 / n) + 1e-12)
    # Batches of `chunk_size`, the last one the rest: a host model simulates
    # no padding.
    assert calls == [1024, 1024, 952]
    calls.clear()
    small = vp.monte_carlo(problem, n=70, key=jax.random.key(3))
    assert calls == [70]  # not the 64-multiple batch of a JAX model
    assert small.mean.shape == (len(TS), 1) and np.all(np.isfinite(small.var))


def test_megpc_runs_on_host_model():
    problem = vp.Problem(NumpyDecay(), UNCERTAIN, TS)
    me = vp.megpc(problem, order=3, elements=2)
    mean, var = _exact()
    # Order 3 on elements half a unit wide in k: the first neglected term of
    # exp(-k t) is ~ (0.25 t)^4 / 4! <= 3e-4 relative at t = 2; ECM's
    # collocation error is of the same order.
    np.testing.assert_allclose(me.mean[:, 0], mean, rtol=2e-3)
    np.testing.assert_allclose(me.var[:, 0], var, rtol=1e-2, atol=1e-12)


def test_non_finite_member_raises_solve_error():
    problem = vp.Problem(Broken(), UNCERTAIN, TS)
    with pytest.raises(vp.SolveError, match=r"collocation node \d+ \(k=1\.\d+"):
        vp.gpc(problem, order=2)


def test_bad_inputs():
    with pytest.raises(ValueError, match="has no field 'kk'"):
        vp.Problem(NumpyDecay(), {"kk": vp.Uniform(0.5, 1.5)}, TS)
    with pytest.raises(TypeError, match="AbstractHostModel"):
        vp.Problem(object(), UNCERTAIN, TS)

    class WrongShape(NumpyDecay):
        def simulate(self, names, params, ts):
            return super().simulate(names, params, ts)[:, :-1]

    with pytest.raises(ValueError, match="must return shape"):
        vp.gpc(vp.Problem(WrongShape(), UNCERTAIN, TS), order=1)


def test_not_differentiable_gives_clear_error():
    problem = vp.Problem(NumpyDecay(), UNCERTAIN, TS)

    def std_end(high):
        p = vp.Problem(
            NumpyDecay(), {"k": vp.Uniform(0.5, high), "y0": vp.Uniform(1.0, 2.0)}, TS
        )
        return vp.gpc(p, order=2).std[-1, 0]

    with pytest.raises(TypeError, match="host model"):
        jax.grad(std_end)(jnp.asarray(1.5))
    assert problem.model.k == 1.0  # floats stay Python floats on a host model


def test_vehpc_imports_without_mujoco():
    # MuJoCo is imported only when a robot is simulated; with it blocked,
    # `import vehpc` works and a simulation says what to install.
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['mujoco'] = None\n"
        "import numpy as np, vehpc\n"
        "robot = vehpc.physics.SkidSteerRobot()\n"
        "try:\n"
        "    robot.simulate((), np.zeros((1, 0)), np.linspace(0.0, 1.0, 3))\n"
        "except ImportError as e:\n"
        "    print(e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert "pip install 'vehpc[physics]'" in out.stdout


def test_adaptive_megpc_needs_restarts_so_is_refused():
    # Adaptive MEgPC continues each element from its states at a split time; a
    # host model always starts from its own initial state, so it says so.
    problem = vp.Problem(NumpyDecay(), UNCERTAIN, TS)
    with pytest.raises(TypeError, match="cannot be restarted from"):
        vp.megpc(problem, 2, vp.AdaptiveSplitting(theta1=1e-12))


def test_solve_ensemble_times_and_states():
    problem = vp.Problem(NumpyDecay(), UNCERTAIN, TS)
    params = np.array([[1.0, 2.0], [0.5, 1.0]])
    ts = np.array([0.0, 0.5, 1.0, 1.0])  # other output times, a repeated last
    ys = vp.solve_ensemble(problem, params, ts=ts)
    exact = params[:, 1:] * np.exp(-params[:, :1] * ts[None, :])
    np.testing.assert_allclose(ys[..., 0], exact, rtol=1e-14)
    with pytest.raises(TypeError, match="cannot be restarted from given states"):
        vp.solve_ensemble(problem, params, y0=np.ones((2, 1)))
