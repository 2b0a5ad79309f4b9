"""Bad input gets a clear error naming the argument, before anything is solved."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats as st

import vehpc as vp
import vehpc._ensemble

CAR = vp.models.QuarterCar()
TS = jnp.linspace(0.0, 1.0, 5)
KS = vp.Uniform(360.0, 440.0)
NAN, INF = float("nan"), float("inf")


class _Solved(AssertionError):
    pass


@pytest.fixture(autouse=True)
def no_solve(monkeypatch):
    """Every ensemble solve goes through `_solve_batch` (the jitted diffeqsolve);
    reaching it means the input was not checked before compiling."""

    def refuse(*args, **kwargs):
        raise _Solved("the ODE ensemble solve was reached (and would compile)")

    monkeypatch.setattr(vehpc._ensemble, "_solve_batch", refuse)


def _problem(**changes):
    kwargs = {"model": CAR, "uncertain": {"ks": KS}, "ts": TS} | changes
    return vp.Problem(**kwargs)


PROBLEM = _problem()


@pytest.mark.parametrize(
    "run",
    [
        lambda: vp.monte_carlo(PROBLEM, n=4, key=jax.random.key(0)),
        lambda: vp.gpc(PROBLEM, order=2),
    ],
    ids=["monte_carlo", "gpc"],
)
def test_the_solve_guard_works(run):
    # Valid input does reach the (patched) solve: the guard is live.
    with pytest.raises(_Solved):
        run()


DISTRIBUTION_CASES = [
    # inverted or equal bounds
    ("uniform-inverted", lambda: vp.Uniform(2.0, 1.0), ValueError, "low < high"),
    ("uniform-equal", lambda: vp.Uniform(1.0, 1.0), ValueError, "low < high"),
    ("beta-inverted", lambda: vp.Beta(2, 2, 3.0, 1.0), ValueError, "low < high"),
    ("beta-equal", lambda: vp.Beta(2, 2, 1.0, 1.0), ValueError, "low < high"),
    # non-positive scale parameters
    ("normal-std-0", lambda: vp.Normal(0.0, 0.0), ValueError, "`std`"),
    ("normal-std-neg", lambda: vp.Normal(0.0, -1.0), ValueError, "`std`"),
    ("gamma-shape-0", lambda: vp.Gamma(0.0, 1.0), ValueError, "`shape`"),
    ("gamma-shape-neg", lambda: vp.Gamma(-2.0, 1.0), ValueError, "`shape`"),
    ("gamma-scale-0", lambda: vp.Gamma(1.0, 0.0), ValueError, "`scale`"),
    ("gamma-scale-neg", lambda: vp.Gamma(1.0, -1.0), ValueError, "`scale`"),
    ("beta-a-0", lambda: vp.Beta(0.0, 1.0), ValueError, "`a`"),
    ("beta-a-neg", lambda: vp.Beta(-1.0, 1.0), ValueError, "`a`"),
    ("beta-b-0", lambda: vp.Beta(1.0, 0.0), ValueError, "`b`"),
    ("beta-b-neg", lambda: vp.Beta(1.0, -0.5), ValueError, "`b`"),
    # non-finite parameters
    ("uniform-low-nan", lambda: vp.Uniform(NAN, 1.0), ValueError, "`low`"),
    ("uniform-high-inf", lambda: vp.Uniform(0.0, INF), ValueError, "`high`"),
    ("uniform-low--inf", lambda: vp.Uniform(-INF, 1.0), ValueError, "`low`"),
    ("normal-mean-nan", lambda: vp.Normal(NAN, 1.0), ValueError, "`mean`"),
    ("normal-mean-inf", lambda: vp.Normal(INF, 1.0), ValueError, "`mean`"),
    ("normal-std-nan", lambda: vp.Normal(0.0, NAN), ValueError, "`std`"),
    ("normal-std-inf", lambda: vp.Normal(0.0, INF), ValueError, "`std`"),
    ("gamma-shape-nan", lambda: vp.Gamma(NAN, 1.0), ValueError, "`shape`"),
    ("gamma-scale-inf", lambda: vp.Gamma(1.0, INF), ValueError, "`scale`"),
    ("beta-a-nan", lambda: vp.Beta(NAN, 1.0), ValueError, "`a`"),
    ("beta-b-inf", lambda: vp.Beta(1.0, INF), ValueError, "`b`"),
    ("beta-low-nan", lambda: vp.Beta(1.0, 1.0, NAN, 1.0), ValueError, "`low`"),
    ("beta-high-inf", lambda: vp.Beta(1.0, 1.0, 0.0, INF), ValueError, "`high`"),
    ("normal-std-np-nan", lambda: vp.Normal(0.0, np.float64(NAN)), ValueError, "std"),
    # wrong types and shapes
    ("uniform-str", lambda: vp.Uniform("0", 1.0), TypeError, "`low`"),
    ("normal-none", lambda: vp.Normal(0.0, None), TypeError, "`std`"),
    ("gamma-bool", lambda: vp.Gamma(True, 1.0), TypeError, "`shape`"),
    ("beta-vector", lambda: vp.Beta(jnp.ones(2), 1.0), ValueError, "`a`"),
    # the paper's sigma_U notation
    ("sigma-u-law", lambda: vp.from_sigma_u(400, 40, "gamma"), ValueError, "uniform"),
    ("sigma-u-neg", lambda: vp.from_sigma_u(400, -40), ValueError, "low < high"),
]


@pytest.mark.parametrize(
    "build, error, match",
    [c[1:] for c in DISTRIBUTION_CASES],
    ids=[c[0] for c in DISTRIBUTION_CASES],
)
def test_bad_distribution(build, error, match):
    with pytest.raises(error, match=match):
        build()


INTEGRATOR_CASES = [
    ({"layout": "bogus"}, ValueError, "`layout`"),
    ({"rtol": 0.0}, ValueError, "`rtol`"),
    ({"rtol": -1e-6}, ValueError, "`rtol`"),
    ({"rtol": NAN}, ValueError, "`rtol`"),
    ({"atol": 0.0}, ValueError, "`atol`"),
    ({"atol": -1.0}, ValueError, "`atol`"),
    ({"max_steps": 0}, ValueError, "`max_steps`"),
    ({"max_steps": 10.5}, ValueError, "`max_steps`"),
]


@pytest.mark.parametrize(
    "kwargs, error, match", INTEGRATOR_CASES, ids=[str(c[0]) for c in INTEGRATOR_CASES]
)
def test_bad_integrator(kwargs, error, match):
    with pytest.raises(error, match=match):
        vp.Integrator(**kwargs)


PROBLEM_CASES = [
    # uncertain names
    ("no-field", {"uncertain": {"kz": KS}}, ValueError, "'kz'"),
    ("no-nested-field", {"uncertain": {"road.nope": KS}}, ValueError, "'nope'"),
    ("through-a-scalar", {"uncertain": {"ks.x": KS}}, ValueError, "'x'"),
    ("not-a-scalar", {"uncertain": {"road": KS}}, ValueError, "'road'.*scalar"),
    ("name-not-str", {"uncertain": {3: KS}}, TypeError, "names must be strings"),
    ("empty", {"uncertain": {}}, ValueError, "`uncertain`"),
    ("not-a-mapping", {"uncertain": [("ks", KS)]}, ValueError, "`uncertain`"),
    # uncertain values
    ("tuple", {"uncertain": {"ks": (360.0, 440.0)}}, TypeError, r"uncertain\['ks'\]"),
    ("float", {"uncertain": {"ks": 400.0}}, TypeError, r"uncertain\['ks'\]"),
    ("scipy", {"uncertain": {"ks": st.uniform(360, 80)}}, TypeError, "distribution"),
    # ts
    ("ts-decreasing", {"ts": jnp.array([0.0, 1.0, 0.5])}, ValueError, "`ts`.*increas"),
    ("ts-repeated", {"ts": jnp.array([0.0, 1.0, 1.0])}, ValueError, "`ts`.*increas"),
    ("ts-reversed", {"ts": TS[::-1]}, ValueError, "`ts`.*increas"),
    ("ts-2d", {"ts": jnp.zeros((2, 3))}, ValueError, "`ts`.*1-D"),
    ("ts-length-1", {"ts": jnp.array([0.0])}, ValueError, "`ts`.*two"),
    ("ts-empty", {"ts": jnp.array([])}, ValueError, "`ts`"),
    ("ts-scalar", {"ts": 1.0}, ValueError, "`ts`"),
    ("ts-nan", {"ts": jnp.array([0.0, NAN, 1.0])}, ValueError, "`ts`.*finite"),
    ("ts-inf", {"ts": jnp.array([0.0, 1.0, INF])}, ValueError, "`ts`.*finite"),
    # the model and integrator
    ("model-nan", {"model": vp.models.QuarterCar(c=NAN)}, ValueError, r"\.c\b"),
    (
        "road-inf",
        {"model": vp.models.QuarterCar(road=vp.models.StepRoad(height=INF))},
        ValueError,
        "road.height",
    ),
    ("model-not-a-model", {"model": "quarter car"}, TypeError, "`model`"),
    ("integrator", {"integrator": {"rtol": 1e-6}}, TypeError, "`integrator`"),
]


@pytest.mark.parametrize(
    "changes, error, match",
    [c[1:] for c in PROBLEM_CASES],
    ids=[c[0] for c in PROBLEM_CASES],
)
def test_bad_problem(changes, error, match):
    with pytest.raises(error, match=match):
        _problem(**changes)


KEY = jax.random.key(0)
RUN_CASES = [
    # monte_carlo
    ("mc-sampler", lambda: vp.monte_carlo(PROBLEM, 8, "halton", KEY), "`sampler`"),
    ("mc-n-1", lambda: vp.monte_carlo(PROBLEM, 1, key=KEY), "`n`"),
    ("mc-n-0", lambda: vp.monte_carlo(PROBLEM, 0, key=KEY), "`n`"),
    ("mc-n-neg", lambda: vp.monte_carlo(PROBLEM, -5, key=KEY), "`n`"),
    ("mc-n-float", lambda: vp.monte_carlo(PROBLEM, 10.0, key=KEY), "`n`"),
    ("mc-n-str", lambda: vp.monte_carlo(PROBLEM, "10", key=KEY), "`n`"),
    ("mc-n-bool", lambda: vp.monte_carlo(PROBLEM, True, key=KEY), "`n`"),
    ("mc-no-key", lambda: vp.monte_carlo(PROBLEM, 10), "`key`"),
    ("mc-chunk", lambda: vp.monte_carlo(PROBLEM, 10, key=KEY, chunk_size=0), "chunk"),
    (
        "mc-across-processes",
        lambda: vp.monte_carlo(PROBLEM, 10, key=KEY, across_processes="grid"),
        "`across_processes`",
    ),
    ("mc-problem", lambda: vp.monte_carlo(CAR, 10, key=KEY), "`problem`"),
    # gpc
    ("gpc-order-neg", lambda: vp.gpc(PROBLEM, order=-1), "`order`"),
    ("gpc-order-float", lambda: vp.gpc(PROBLEM, order=2.0), "`order`"),
    ("gpc-order-str", lambda: vp.gpc(PROBLEM, order="3"), "`order`"),
    ("gpc-order-none", lambda: vp.gpc(PROBLEM, order=None), "`order`"),
    ("gpc-nodes", lambda: vp.gpc(PROBLEM, order=2, nodes="simpson"), "`nodes`"),
    (
        "gpc-regression-sampler",
        lambda: vp.gpc(PROBLEM, 2, vp.Regression(sampler="halton"), key=KEY),
        "`sampler`",
    ),
    (
        "gpc-oversampling",
        lambda: vp.gpc(PROBLEM, 2, vp.Regression(oversampling=0.5), key=KEY),
        "`oversampling`",
    ),
    ("gpc-regression-key", lambda: vp.gpc(PROBLEM, 2, "regression"), "`key`"),
]


@pytest.mark.parametrize(
    "run, match", [c[1:] for c in RUN_CASES], ids=[c[0] for c in RUN_CASES]
)
def test_bad_run_arguments(run, match):
    with pytest.raises((ValueError, TypeError), match=match):
        run()


@pytest.mark.parametrize(
    "run, error",
    [
        (lambda: vp.monte_carlo(PROBLEM, 2.5, key=KEY), TypeError),
        (lambda: vp.monte_carlo(PROBLEM, 1, key=KEY), ValueError),
        (lambda: vp.gpc(PROBLEM, order=1.5), TypeError),
        (lambda: vp.gpc(PROBLEM, order=-1), ValueError),
    ],
    ids=["n-type", "n-value", "order-type", "order-value"],
)
def test_type_and_value_errors_are_distinguished(run, error):
    # A wrong type is a TypeError, a wrong value of the right type a ValueError.
    with pytest.raises(error):
        run()


def test_errors_say_what_was_expected():
    with pytest.raises(ValueError) as info:
        _problem(uncertain={"kz": KS})
    # The message lists the fields that do exist.
    assert "ks" in str(info.value) and "ku" in str(info.value)
    with pytest.raises(ValueError) as info:
        vp.monte_carlo(PROBLEM, 8, "halton", KEY)
    assert all(s in str(info.value) for s in vp.SAMPLERS)
    with pytest.raises(ValueError) as info:
        vp.Normal(0.0, -2.0)
    assert "positive" in str(info.value) and "-2" in str(info.value)


@pytest.mark.parametrize("key", [0, jnp.zeros(3), "seed"])
def test_monte_carlo_key_must_be_a_key(key):
    problem = vp.Problem(
        vp.models.QuarterCar(), {"ks": vp.Uniform(360.0, 440.0)}, jnp.linspace(0, 1, 5)
    )
    with pytest.raises(TypeError, match="key"):
        vp.monte_carlo(problem, n=4, key=key)


def test_gpc_needs_a_problem():
    with pytest.raises(TypeError, match="problem"):
        vp.gpc(vp.models.QuarterCar(), order=2)


@pytest.mark.parametrize("rtol", [float("inf"), float("nan")])
def test_integrator_tolerance_must_be_finite(rtol):
    with pytest.raises(ValueError, match="rtol"):
        vp.Integrator(rtol=rtol)
