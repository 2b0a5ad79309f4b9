"""Vehicle models: the quarter car against an independent transcription."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import quarter_car_rhs, sine_road, step_road

import vehpc as vp


@pytest.mark.parametrize(
    "road, ref_road",
    [
        (vp.models.StepRoad(height=0.2), step_road(0.2)),
        (vp.models.SineRoad(amplitude=0.1, period=1.0), sine_road(0.1, 1.0)),
    ],
)
def test_quarter_car_vector_field(road, ref_road):
    car = vp.models.QuarterCar(road=road, ks=410.0, ku=1900.0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        t = float(rng.uniform(0.0, 10.0))
        y = rng.normal(scale=0.1, size=4)
        expect = quarter_car_rhs(410.0, 1900.0, ref_road)(t, y)
        np.testing.assert_allclose(car.vector_field(t, jnp.asarray(y)), expect)


def test_quarter_car_defaults_are_table_2():
    car = vp.models.QuarterCar()
    assert (car.ks, car.ku, car.ms, car.mu, car.c) == (400.0, 2000.0, 20.0, 40.0, 600.0)
    assert car.state_names == ("x1", "x1_dot", "x2", "x2_dot")
    np.testing.assert_array_equal(car.initial_state(), np.zeros(4))
    assert car.road(0.0) == pytest.approx(0.2)


class Pendulum(vp.AbstractModel):
    """A user-defined model in a few lines: a damped linear pendulum."""

    omega: float = 2.0
    zeta: float = 0.1
    theta0: float = 0.3

    def vector_field(self, t, y):
        theta, dtheta = y
        return jnp.stack(
            [dtheta, -2 * self.zeta * self.omega * dtheta - self.omega**2 * theta]
        )

    def initial_state(self):
        return jnp.stack([jnp.asarray(self.theta0, float), jnp.zeros(())])


def test_user_model_with_uncertain_initial_condition():
    """theta(t) is linear in theta0, so mean and std are closed-form."""
    ts = jnp.linspace(0.0, 3.0, 16)
    problem = vp.Problem(Pendulum(), {"theta0": vp.Normal(0.3, 0.05)}, ts)
    pc = vp.gpc(problem, order=1)
    w = 2.0 * np.sqrt(1 - 0.1**2)
    t = np.asarray(ts)
    shape = np.exp(-0.2 * t) * (np.cos(w * t) + 0.2 / w * np.sin(w * t))
    np.testing.assert_allclose(pc.mean[:, 0], 0.3 * shape, atol=1e-6)
    np.testing.assert_allclose(pc.std[:, 0], 0.05 * np.abs(shape), atol=1e-6)


def test_dotted_field_and_tree_at():
    ts = jnp.linspace(0.0, 1.0, 6)
    problem = vp.Problem(
        vp.models.QuarterCar(), {"road.height": vp.Uniform(0.15, 0.25)}, ts
    )
    assert problem.names == ("road.height",)
    pc = vp.gpc(problem, order=2)
    changed = eqx.tree_at(lambda q: q.model.c, problem, 550.0)
    assert float(changed.model.c) == 550.0 and float(problem.model.c) == 600.0
    # Response to the road height at fixed springs: the spread grows from 0.
    assert float(pc.std[0, 0]) == 0.0 and float(pc.std[-1, 0]) > 0.0


class _Chain(vp.AbstractModel):
    """A chain of `n` decaying states (`n` static, so it shapes the state)."""

    k: float = 1.0
    n: int = eqx.field(static=True, default=2)

    def vector_field(self, t, y):
        return -self.k * y

    def initial_state(self):
        return jnp.ones(self.n)


def test_state_shape_follows_the_model_structure():
    from vehpc._model import state_shape

    assert state_shape(_Chain(n=2)) == (2,)
    assert state_shape(_Chain(n=3)) == (3,)
    assert state_shape(_Chain(k=2.0, n=2)) == (2,)  # remembered, still right
    assert state_shape(_Chain(k=jnp.ones(()), n=3)) == (3,)
    # Traced leaves (inside `jax.jit`): their shapes make the key.
    traced = jax.jit(lambda k: jnp.zeros(state_shape(_Chain(k=k, n=3))))
    assert traced(1.0).shape == (3,)
    car = vp.models.QuarterCar()
    assert state_shape(car) == jax.eval_shape(car.initial_state).shape == (4,)
