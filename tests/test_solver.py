"""`StraightLineERK`: diffrax's explicit Runge-Kutta methods with unrolled stages.

References: diffrax's own generic Runge-Kutta step (an independent
implementation of the same tableaus) and closed-form solutions.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vehpc as vp
from vehpc._solver import StraightLineERK, is_small, primitive_count, straight_line

ADAPTIVE = [diffrax.Tsit5(), diffrax.Dopri5(), diffrax.Dopri8(), diffrax.Bosh3()]


def van_der_pol(t, y, args):
    mu = args
    return jnp.stack([y[1], mu * (1.0 - y[0] ** 2) * y[1] - y[0]])


def solve(solver, mu=2.0, *, controller=None, adjoint=None, batch=False):
    ts = jnp.linspace(0.0, 5.0, 26)
    y0 = jnp.array([2.0, 0.0])
    if batch:  # a pytree state of two arrays, states x members
        y0 = {"a": jnp.stack([y0, 0.5 * y0], axis=1)}

        def field(t, y, args):
            return {"a": jax.vmap(van_der_pol, (None, 1, None), 1)(t, y["a"], args)}
    else:
        field = van_der_pol
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        solver,
        ts[0],
        ts[-1],
        None,
        y0,
        args=mu,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller or diffrax.PIDController(rtol=1e-8, atol=1e-10),
        adjoint=adjoint or diffrax.RecursiveCheckpointAdjoint(),
        max_steps=100_000,
    )
    return sol


@pytest.mark.parametrize("solver", ADAPTIVE, ids=lambda s: type(s).__name__)
@pytest.mark.parametrize("batch", [False, True], ids=["array", "pytree-batch"])
def test_same_steps_and_solution_as_diffrax(solver, batch):
    ref = solve(solver, batch=batch)
    out = solve(StraightLineERK(solver), batch=batch)
    # Same method: the same accepted and rejected steps, and the same dense
    # output, to rounding (the stage sums only add in another order).
    for key in ("num_accepted_steps", "num_rejected_steps"):
        assert int(out.stats[key]) == int(ref.stats[key])
    # The rounding moves the controller's step sizes slightly, so the saved
    # states differ by a small fraction of the tolerances (rtol 1e-8): Dopri8's
    # stage coefficients reach ~1e2, and its rounding with them.
    rtol = 2e-8 if isinstance(solver, diffrax.Dopri8) else 1e-9
    for a, b in zip(jax.tree.leaves(out.ys), jax.tree.leaves(ref.ys), strict=True):
        np.testing.assert_allclose(a, b, rtol=rtol, atol=1e-2 * rtol)


def test_first_same_as_last_after_a_jump():
    # A step lands on t = 1.5, where the state jumps in slope: the FSAL value
    # must be re-evaluated there (the `made_jump` path).
    controller = diffrax.PIDController(rtol=1e-8, atol=1e-10, jump_ts=[1.5, 4.0])

    def kinked(t, y, args):
        return jnp.where(t < 1.5, -y, 2.0 - y)

    def run(solver):
        ts = jnp.linspace(0.0, 6.0, 13)
        return diffrax.diffeqsolve(
            diffrax.ODETerm(kinked),
            solver,
            0.0,
            6.0,
            None,
            jnp.array([1.0]),
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=controller,
        ).ys[:, 0]

    ts = np.linspace(0.0, 6.0, 13)
    y15 = np.exp(-1.5)
    exact = np.where(ts < 1.5, np.exp(-ts), 2.0 + (y15 - 2.0) * np.exp(-(ts - 1.5)))
    out = run(StraightLineERK(diffrax.Tsit5()))
    np.testing.assert_allclose(out, run(diffrax.Tsit5()), rtol=1e-10)
    np.testing.assert_allclose(out, exact, rtol=1e-7)


def test_fixed_step_non_fsal_method_matches_closed_form():
    # Heun (2nd order, not FSAL) with constant steps on y' = -y: its error
    # halves by 4x when the step halves, and it equals diffrax's Heun.
    errors = []
    for dt in (0.1, 0.05):
        sols = [
            diffrax.diffeqsolve(
                diffrax.ODETerm(lambda t, y, args: -y),
                solver,
                0.0,
                2.0,
                dt,
                jnp.array([1.0]),
            ).ys[-1, 0]
            for solver in (StraightLineERK(diffrax.Heun()), diffrax.Heun())
        ]
        np.testing.assert_allclose(sols[0], sols[1], rtol=1e-13)
        errors.append(abs(float(sols[0]) - np.exp(-2.0)))
    assert 3.5 < errors[0] / errors[1] < 4.5


@pytest.mark.parametrize(
    "adjoint",
    [diffrax.RecursiveCheckpointAdjoint(), diffrax.ForwardMode()],
    ids=["reverse", "forward"],
)
def test_gradient_matches_diffrax(adjoint):
    def loss(mu, solver):
        return jnp.sum(solve(solver, mu, adjoint=adjoint).ys[:, 0] ** 2)

    diff = jax.jacfwd if isinstance(adjoint, diffrax.ForwardMode) else jax.grad
    ref = diff(loss)(2.0, diffrax.Tsit5())
    out = diff(loss)(2.0, StraightLineERK(diffrax.Tsit5()))
    np.testing.assert_allclose(out, ref, rtol=1e-8)
    assert np.isfinite(out) and out != 0.0


def test_only_explicit_single_tableau_solvers_are_unrolled():
    for solver in (diffrax.Tsit5(), diffrax.Dopri8(), diffrax.Heun()):
        assert isinstance(straight_line(solver), StraightLineERK)
    # Implicit, IMEX (two tableaus) and non-Runge-Kutta solvers stay as given.
    for solver in (diffrax.Kvaerno5(), diffrax.KenCarp4(), diffrax.Euler()):
        assert straight_line(solver) is solver


@pytest.mark.parametrize("layout", ["stacked", "vmap"])
def test_ensemble_same_with_unrolled_and_looped_stages(layout):
    # The stacked layout also changes its memory order with the stages
    # (`(states, batch)` unrolled): the trajectories must not notice.
    car = vp.models.QuarterCar(road=vp.models.SineRoad(amplitude=0.1, period=1.0))
    ys = {}
    for stages in ("unrolled", "loop"):
        problem = vp.Problem(
            car,
            {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
            jnp.linspace(0.0, 3.0, 31),
            vp.Integrator(layout=layout, stages=stages, rtol=1e-9, atol=1e-12),
        )
        params = problem.from_standard(jnp.array([[-1.0, 0.5], [0.3, -0.7], [1, 1]]))
        ys[stages] = vp.solve_ensemble(problem, params)
    # Same steps up to rounding, which the controller turns into step sizes
    # a hair apart: far below the tolerances (rtol 1e-9).
    np.testing.assert_allclose(ys["unrolled"], ys["loop"], rtol=1e-10, atol=1e-13)


def test_auto_unrolls_small_vector_fields_only():
    car = vp.models.QuarterCar()
    assert is_small(car.vector_field, 0.0, car.initial_state())
    vehicle = vp.models.RollYawVehicle()
    assert not is_small(vehicle.vector_field, 0.0, vehicle.initial_state())
    # The count follows nested jaxprs: the terrain's slopes come from jax.grad.
    assert primitive_count(vehicle.vector_field, 0.0, vehicle.initial_state()) > 100


def test_bad_stages_is_an_error():
    with pytest.raises(ValueError, match="`stages` must be one of"):
        vp.Integrator(stages="unroll")
