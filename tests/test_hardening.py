"""Wrong results and unclear errors found by scripted bad and edge-case inputs.

Inverse CDFs in the tails (property tests against scipy), ECM against Gauss
projection on every family, a vector field of the wrong shape, laws float64
cannot represent, `jax.jit` of every method in a fresh process, float32 mode,
a table of bad inputs under `jax.jit`, `jax.vmap` and `jax.grad`, the CLI, and
a caller's array changed after it was passed.
"""

import math
import os
import subprocess
import sys
import textwrap
from collections.abc import Mapping

import equinox as eqx
import hypothesis
import hypothesis.strategies as hst
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate as si
import scipy.stats as st
from helpers import BlowUp, Decay

import vehpc as vp
from vehpc import _collocation
from vehpc._distributions import SHAPE_RANGE

# Tail probabilities from 1e-300 to 1 - 1e-16, log-spaced on both sides.
U = np.concatenate(
    [np.logspace(-300, np.log10(0.5), 60), 1.0 - np.logspace(-16, np.log10(0.5), 40)]
)
SHAPE = hst.floats(np.log10(SHAPE_RANGE[0]), np.log10(SHAPE_RANGE[1])).map(
    lambda e: float(10.0**e)
)
SETTINGS = hypothesis.settings(max_examples=25, deadline=None, derandomize=True)


def _consistent(ref, u, cdf, sf):
    """Where scipy's own ppf is trustworthy: its cdf (lower half) or survival
    function (upper half) gives `u` back to 1e-12, away from subnormals."""
    back = np.where(u <= 0.5, cdf(ref) / u, sf(ref) / (1.0 - u))
    return (np.abs(back - 1.0) < 1e-12) & (ref > 1e-300) & np.isfinite(ref)


def _assert_round_trip(law, ref, where, condition=None):
    """`law.icdf(law.cdf(x)) = x` at the quantiles `ref[where]`, to 1e-10 times
    the inversion's condition number `condition` (1 if not given). The other
    quantiles are replaced by the mean, so every example has `U`'s shape and
    the compiled cdf and icdf are reused."""
    x = np.where(where, ref, float(law.mean))
    back = np.asarray(law.icdf(law.cdf(x)))
    rtol = 1e-10 * (1.0 if condition is None else np.maximum(condition[where], 1.0))
    assert np.all(np.abs(back[where] - ref[where]) <= rtol * np.abs(ref[where])), (
        np.max(np.abs(back[where] / ref[where] - 1.0) / rtol)
    )


@SETTINGS
@hypothesis.given(k=SHAPE, scale=hst.sampled_from([1e-3, 1.0, 250.0]))
def test_gamma_icdf_against_scipy(k, scale):
    law, ref_law = vp.Gamma(k, scale), st.gamma(k, scale=scale)
    x = np.asarray(law.icdf(U))
    assert np.all(x >= 0.0) and not np.any(np.isnan(x))
    ref = ref_law.ppf(U)
    ok = _consistent(ref, U, ref_law.cdf, ref_law.sf)
    np.testing.assert_allclose(x[ok], ref[ok], rtol=1e-10)
    # icdf(cdf(x)) = x where the cdf is well conditioned (not within 1e-3 of 1).
    inner = ok & (U < 0.999)
    _assert_round_trip(law, ref, inner)


@SETTINGS
@hypothesis.given(a=SHAPE, b=SHAPE)
def test_beta_icdf_against_scipy(a, b):
    law, ref_law = vp.Beta(a, b, 0.0, 1.0), st.beta(a, b)
    xi = np.asarray(law.standard_icdf(U))
    assert np.all((xi >= -1.0) & (xi <= 1.0))
    x = np.asarray(law.icdf(U))
    assert np.all((x >= 0.0) & (x <= 1.0))
    ref = ref_law.ppf(U)
    ok = _consistent(ref, U, ref_law.cdf, ref_law.sf)
    np.testing.assert_allclose(x[ok], ref[ok], rtol=1e-10)
    # The cdf's relative error (1e-10, `test_cdf_matches_scipy`) moves the
    # quantile by `condition` times as much: F / (x f) in the lower tail, where
    # F ~ x**a makes it 1 / a (a round trip at a = 0.0178 is off by 1.7e-10).
    inner = ok & (U < 0.999)
    tail = np.where(U <= 0.5, ref_law.cdf(ref), ref_law.sf(ref))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # In logs: scipy's pdf overflows near 0 for a < 1.
        condition = np.exp(np.log(tail) - np.log(ref) - ref_law.logpdf(ref))
    _assert_round_trip(law, ref, inner & np.isfinite(condition), condition)


@pytest.mark.parametrize("a, b", [(0.01, 1.0), (0.02, 5.0), (0.05, 0.5)])
def test_beta_icdf_upper_half_massed_near_zero(a, b):
    # u > 1/2 with the quantile far below 1/2: not computed as 1 - (1 - s).
    u = np.array([0.55, 0.7, 0.802, 0.9, 0.99, 1.0 - 1e-9, 1.0])
    x = np.asarray(vp.Beta(a, b).icdf(u))
    np.testing.assert_allclose(x, st.beta(a, b).ppf(u), rtol=1e-10)


@pytest.mark.parametrize("a, b", [(0.01, 1.0), (1.0, 0.01), (0.0316, 0.01)])
def test_beta_icdf_near_the_median_and_where_the_quantile_jumps(a, b):
    # Massed at one end: near u = 1/2 the other tail's root has 1 - z below
    # float64's resolution of z (Beta(0.01, 1) at u = 0.5000001 gave 1.2e-3 for
    # 7.9e-31). Massed at both: Beta(0.0316, 0.01)'s quantile goes from 3e-3 to
    # 0.79 between u = 0.2 and 0.25, within one interval of the icdf's table.
    u = np.array([0.2, 0.21, 0.22, 0.23, 0.4999999, 0.5, 0.5000001, 0.5001, 0.51])
    ref = st.beta(a, b).ppf(u)
    np.testing.assert_allclose(vp.Beta(a, b).icdf(u), ref, rtol=1e-10)


def test_reported_tail_values():
    # The reported cases: a negative Gamma quantile and a Beta one past 1.
    np.testing.assert_allclose(
        vp.Gamma(0.1, 1.0).icdf(1e-4), st.gamma(0.1).ppf(1e-4), rtol=1e-10
    )
    assert float(vp.Beta(0.5, 0.5).standard_icdf(1 - 1e-12)) <= 1.0
    draws = vp.Gamma(0.1, 1.0).sample(jax.random.key(0), (200_000,))
    assert float(jnp.min(draws)) >= 0.0


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: vp.Gamma(1e-300, 1.0), "`shape` must lie in"),
        (lambda: vp.Gamma(1e300, 1.0), "`shape` must lie in"),
        (lambda: vp.Beta(2.0, 1e-6), "`b` must lie in"),
        (lambda: vp.Gamma(1.0, 1e-300), "cannot represent"),
        (lambda: vp.Uniform(-1e308, 1e308), "cannot represent"),
        (lambda: vp.Normal(0.0, 1e-320), "cannot represent"),
    ],
)
def test_unrepresentable_laws_are_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


# ECM against Gauss projection of exp(-k t) (one input k), against scipy quadrature.
LAWS = [
    vp.Uniform(0.5, 1.5),
    vp.Normal(1.0, 0.25),
    vp.Gamma(0.5, 1.0),
    vp.Gamma(2.5, 0.4),
    vp.Gamma(10.0, 0.1),
    vp.Beta(2.0, 5.0, 0.5, 1.5),
    vp.Beta(0.5, 0.5, 0.5, 1.5),
]
T_CHECK = np.array([0.25, 1.0, 2.0])


def _scipy_law(law):
    if isinstance(law, vp.Uniform):
        return st.uniform(float(law.low), float(law.high - law.low))
    if isinstance(law, vp.Normal):
        return st.norm(float(law.mu), float(law.sigma))
    if isinstance(law, vp.Gamma):
        return st.gamma(float(law.shape), scale=float(law.theta))
    return st.beta(
        float(law.a), float(law.b), float(law.low), float(law.high - law.low)
    )


def _moments_by_quad(law):
    ref = _scipy_law(law)
    lo, hi = ref.ppf(1e-15), ref.isf(1e-15)

    def expect(g):
        return si.quad(lambda k: g(k) * ref.pdf(k), lo, hi, limit=200, epsabs=1e-14)[0]

    mean = np.array([expect(lambda k, t=t: np.exp(-k * t)) for t in T_CHECK])
    second = np.array([expect(lambda k, t=t: np.exp(-2 * k * t)) for t in T_CHECK])
    return mean, np.sqrt(second - mean**2)


@pytest.mark.parametrize("law", LAWS, ids=lambda d: type(d).__name__)
def test_ecm_error_within_3x_gauss(law):
    ref_mean, ref_std = _moments_by_quad(law)
    for order in range(2, 7):
        basis = vp.PolynomialBasis([law.polynomials()], order)
        errs = []
        for design in (_collocation.ecm(basis), _collocation.gauss(basis)):
            k = np.asarray(law.from_standard(design.nodes[:, 0]))
            c = design.projection @ np.exp(-np.outer(k, T_CHECK))
            std = np.sqrt(np.sum(c[1:] ** 2, axis=0))
            errs.append(max(np.abs(c[0] - ref_mean).max(), np.abs(std - ref_std).max()))
        # Gauss's error floor is the quadrature's (~1e-13 of these moments).
        assert errs[0] <= 3.0 * errs[1] + 1e-12, (order, errs)


class _ShortField(vp.AbstractModel):
    k: float = 1.0

    def vector_field(self, t, y):
        return -self.k * y[:1]

    def initial_state(self):
        return jnp.ones(2)


@pytest.mark.parametrize("layout", ["stacked", "vmap"])
@pytest.mark.parametrize("jit", [False, True])
def test_vector_field_of_wrong_shape_is_refused(layout, jit):
    problem = vp.Problem(
        _ShortField(),
        {"k": vp.Uniform(0.5, 1.5)},
        jnp.linspace(0.0, 1.0, 5),
        vp.Integrator(layout=layout),
    )
    run = (
        (lambda: vp.gpc(problem, 2).std)
        if not jit
        else jax.jit(lambda: vp.gpc(problem, 2).std)
    )
    with pytest.raises(ValueError, match=r"vector_field must return the state's shape"):
        run()


FRESH = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)
    import vehpc as vp

    car = vp.models.QuarterCar(road=vp.models.StepRoad(height=0.2))
    P = vp.Problem(
        car,
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
        jnp.linspace(0.0, 2.0, 41),
    )
    key = jax.random.key(0)
    methods = {
        "gpc": lambda c: vp.gpc(vp.with_design(P, {"c": c}), 3).std,
        "mc": lambda c: vp.monte_carlo(
            vp.with_design(P, {"c": c}), n=64, key=key).std,
        "megpc": lambda c: vp.megpc(vp.with_design(P, {"c": c}), 3, elements=2).std,
    }
    for name, f in methods.items():
        jitted = np.asarray(jax.jit(f)(600.0))   # before any eager call
        eager = np.asarray(f(600.0))
        again = np.asarray(jax.jit(f)(550.0))    # after one
        np.testing.assert_allclose(jitted, eager, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(again, np.asarray(f(550.0)), rtol=1e-12, atol=1e-15)
        assert np.all(np.isfinite(jitted)) and jitted.max() > 0
        print(name, "ok")
    """
)


def _run_fresh(script: str, **env) -> list[str]:
    """The words `script` prints, run in a new Python process (CPU only)."""
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu", **env),
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.split()


@pytest.mark.slow
def test_jit_of_every_method_in_a_fresh_process():
    assert _run_fresh(FRESH) == ["gpc", "ok", "mc", "ok", "megpc", "ok"]


def test_chunked_monte_carlo_failure_says_where_it_stopped():
    # k > 1 blows up before t = 1: about 2 in 7 of the samples fail.
    problem = vp.Problem(
        BlowUp(),
        {"k": vp.Uniform(0.1, 1.5)},
        jnp.linspace(0.0, 1.0, 3),
        vp.Integrator(max_steps=2000),
    )
    with pytest.raises(vp.SolveError) as info:
        vp.monte_carlo(problem, n=64, chunk_size=16, key=jax.random.key(0))
    message = str(info.value)
    assert "stopped at the first chunk" in message
    assert "samples 0 to 15 of 64" in message
    assert "sample " in message and "k=" in message


# Bad input under transformations and at the edges: each case names the
# argument (or the member) in its message. Traced checks are staged with
# `eqx.error_if`, whose error surfaces under `jax.jit` on the CPU as a runtime
# error carrying vehpc's message, so those cases check the message only.
CAR = vp.models.QuarterCar()
TS5 = jnp.linspace(0.0, 1.0, 5)
KS_PROBLEM = vp.Problem(CAR, {"ks": vp.Uniform(360.0, 440.0)}, TS5)


def _gpc_of(law):
    return vp.gpc(vp.Problem(CAR, {"ks": law}, TS5), 2).std


class _WithStatic(vp.AbstractModel):
    k: float = 1.0
    n: int = eqx.field(static=True, default=3)
    m: int = 2

    def vector_field(self, t, y):
        return -self.k * y

    def initial_state(self):
        return jnp.ones(1)


class _Twice(Mapping):
    """A mapping whose iteration repeats a name (a user-defined Mapping can)."""

    def __getitem__(self, name):
        return vp.Uniform(0.5, 1.5)

    def __iter__(self):
        return iter(["k", "k"])

    def __len__(self):
        return 2


BLOW_UP = vp.Problem(
    BlowUp(), {"k": vp.Uniform(0.5, 2.5)}, TS5, vp.Integrator(max_steps=500)
)

BAD = {
    "failed solve under jit": (
        lambda: jax.jit(lambda: vp.gpc(BLOW_UP, 2).std)(),
        Exception,
        r"ODE solve failed for collocation node \d \(the first failed member of 3\)",
    ),
    "failed solve under vmap": (
        lambda: jax.vmap(
            lambda lo: (
                vp.gpc(vp.Problem(BlowUp(), {"k": vp.Uniform(lo, 2.5)}, TS5), 2).std
            )
        )(jnp.array([0.5, 0.6])),
        Exception,
        "ODE solve failed for collocation node",
    ),
    "failed solve under grad": (
        lambda: jax.grad(
            lambda lo: vp.gpc(
                vp.Problem(BlowUp(), {"k": vp.Uniform(lo, 2.5)}, TS5), 2
            ).std.sum()
        )(0.5),
        vp.SolveError,
        r"collocation node \d \(k=traced\)",
    ),
    "Normal std < 0 under jit": (
        lambda: jax.jit(lambda s: _gpc_of(vp.Normal(400.0, s)))(-1.0),
        Exception,
        "Normal `std` must be positive",
    ),
    "Uniform high < low under jit": (
        lambda: jax.jit(lambda h: _gpc_of(vp.Uniform(400.0, h)))(300.0),
        Exception,
        "Uniform needs `low < high`",
    ),
    "Normal std < 0 under vmap": (
        lambda: jax.vmap(lambda s: _gpc_of(vp.Normal(400.0, s)))(
            jnp.array([1.0, -1.0])
        ),
        Exception,
        "Normal `std` must be positive",
    ),
    "gradient step to a negative std": (
        lambda: jax.grad(lambda s: _gpc_of(vp.Normal(400.0, s - 30.0)).sum())(10.0),
        Exception,
        "Normal `std` must be positive",
    ),
    "grad of gpc in a Gamma shape": (
        lambda: jax.grad(lambda k: _gpc_of(vp.Gamma(k, 10.0)).sum())(40.0),
        TypeError,
        "Gamma `shape` fixes the polynomial family",
    ),
    "grad of gpc in a Beta a": (
        lambda: jax.grad(lambda a: _gpc_of(vp.Beta(a, 2.0, 300.0, 500.0)).sum())(2.0),
        TypeError,
        "Beta `a` fixes the polynomial family",
    ),
    "grad through adaptive megpc": (
        lambda: jax.grad(
            lambda c: vp.megpc(vp.with_design(KS_PROBLEM, {"c": c}), 2, 1e-3).std.sum()
        )(600.0),
        TypeError,
        "elements=result.elements",
    ),
    "sobol sampler with a traced key": (
        lambda: jax.jit(
            lambda key: vp.monte_carlo(KS_PROBLEM, n=16, sampler="sobol", key=key).std
        )(jax.random.key(0)),
        TypeError,
        "sampler='sobol'",
    ),
    "static field as uncertain": (
        lambda: vp.Problem(_WithStatic(), {"n": vp.Uniform(1.0, 2.0)}, TS5),
        ValueError,
        "field 'n' of '_WithStatic' is static",
    ),
    "integer field as uncertain": (
        lambda: vp.Problem(_WithStatic(), {"m": vp.Uniform(1.0, 2.0)}, TS5),
        ValueError,
        "uncertain parameter 'm' holds 2, not a floating-point",
    ),
    "a name twice in uncertain": (
        lambda: vp.Problem(_ShortField(), _Twice(), TS5),
        ValueError,
        r"names \['k'\] more than once",
    ),
    "NaN design value": (
        lambda: vp.with_design(KS_PROBLEM, {"c": float("nan")}),
        ValueError,
        "design value for 'c' must be finite",
    ),
    "dt0 < 0": (lambda: vp.Integrator(dt0=-0.1), ValueError, "`dt0` must be"),
    "solver as a string": (
        lambda: vp.Integrator(solver="Tsit5"),
        TypeError,
        "`solver` must be a diffrax solver",
    ),
    "adjoint as a string": (
        lambda: vp.Integrator(adjoint="forward"),
        TypeError,
        "`adjoint` must be a diffrax adjoint",
    ),
    "oversampling inf": (
        lambda: vp.gpc(
            KS_PROBLEM, 2, vp.Regression(oversampling=math.inf), key=jax.random.key(0)
        ),
        ValueError,
        "`oversampling` must be",
    ),
    "Monte Carlo larger than memory": (
        lambda: vp.monte_carlo(KS_PROBLEM, n=10**12, key=jax.random.key(0)),
        ValueError,
        r"monte_carlo\(n=1000000000000.*lower `n`",
    ),
    "kept trajectories larger than memory": (
        lambda: vp.monte_carlo(
            vp.Problem(
                CAR, {"ks": vp.Uniform(360.0, 440.0)}, jnp.linspace(0, 1, 10**5)
            ),
            n=10**6,
            keep_trajectories=True,
            key=jax.random.key(0),
        ),
        ValueError,
        "keep_trajectories=m",
    ),
    "tensor Gauss 3-D order 30": (
        lambda: vp.gpc(
            vp.Problem(
                CAR,
                {k: vp.Uniform(1.0, 2.0) for k in ("ks", "ku", "c")},
                TS5,
            ),
            30,
            "gauss",
        ),
        ValueError,
        "29791 nodes for 5456 terms",
    ),
    "0-d initial state": (
        lambda: vp.gpc(vp.Problem(_ScalarState(), {"k": vp.Uniform(0.5, 1.5)}, TS5), 2),
        ValueError,
        r"initial_state\(\) must return a 1-D state",
    ),
}


class _ScalarState(vp.AbstractModel):
    k: float = 1.0

    def vector_field(self, t, y):
        return -self.k * y

    def initial_state(self):
        return jnp.asarray(1.0)


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_gets_a_clear_error(case):
    make, kind, match = BAD[case]
    with pytest.raises(kind, match=match):
        make()


FLOAT32 = textwrap.dedent(
    """
    import warnings
    import jax, jax.numpy as jnp, numpy as np
    import vehpc as vp

    assert not jax.config.jax_enable_x64
    # Widths are taken in float64 before the parameters are stored in float32.
    std = float(vp.Uniform(1e6, 1e6 + 0.05).std)
    assert abs(std / (0.05 / np.sqrt(12.0)) - 1.0) < 1e-6, std
    assert float(vp.Uniform(1e6, 1e6 + 1e-3).std) > 0
    car = vp.models.QuarterCar()
    problem = vp.Problem(
        car,
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Normal(2000.0, 100.0)},
        jnp.linspace(0.0, 2.0, 21),
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vp.gpc(problem, 3)
        vp.gpc(problem, 3)
    said = [w for w in caught if "float32" in str(w.message)]
    assert len(said) == 1, [str(w.message) for w in caught]
    me = vp.megpc(problem, 3, elements=2)  # normal input: conditional laws in float32
    assert np.all(np.isfinite(np.asarray(me.std)))
    # Adaptive with tensor Gauss nodes and a normal input, which split through
    # the host callback: its packed arrays keep float32.
    me = vp.megpc(problem, 3, vp.AdaptiveSplitting(theta1=1e-4), nodes="gauss")
    assert me.std.dtype == jnp.float32 and len(me.elements) > 1
    assert np.all(np.isfinite(np.asarray(me.std)))
    # Uniform inputs: the split is made on the device, in float32 too.
    uniform = vp.Problem(
        car,
        {"ks": vp.Uniform(360.0, 440.0), "ku": vp.Uniform(1800.0, 2200.0)},
        jnp.linspace(0.0, 2.0, 21),
    )
    me = vp.megpc(uniform, 3, vp.AdaptiveSplitting(theta1=1e-4))
    assert me.std.dtype == jnp.float32 and len(me.elements) > 1
    assert np.all(np.isfinite(np.asarray(me.std)))
    # Table 2's normal inputs to 2 s: ECM's nodes chosen on the device, its rank
    # test at float32's rounding (a float64 threshold took dependent rows).
    from vehpc.studies import quarter_car_problem
    t2 = quarter_car_problem("step", "normal", "table2")
    laws = dict(zip(t2.names, t2.distributions))
    me = vp.megpc(vp.Problem(t2.model, laws, t2.ts[:101], t2.integrator), 3,
                  vp.AdaptiveSplitting())
    assert me.std.dtype == jnp.float32 and len(me.elements) > 4
    assert np.all(np.isfinite(np.asarray(me.std)))
    try:
        vp.gpc(vp.Problem(car, {"ks": vp.Uniform(360.0, 440.0)},
                          jnp.linspace(0.0, 1.0, 5), vp.Integrator(rtol=1e-10)), 2)
    except ValueError as err:
        assert "`rtol`=1e-10 is below what float32 resolves" in str(err)
    else:
        raise AssertionError("rtol=1e-10 was accepted in float32")
    print("ok")
    """
)


@pytest.mark.slow
def test_float32_mode_warns_and_keeps_narrow_laws():
    assert _run_fresh(FLOAT32, JAX_ENABLE_X64="0") == ["ok"]


@pytest.mark.parametrize(
    "argv, match",
    [
        (["reproduce", "quarter-car", "--samples", "0"], "--samples: must be >= 2"),
        (["design", "quarter-car", "--steps", "-1"], "--steps: must be >= 1"),
        (["design", "quarter-car", "--samples", "0"], "--samples: must be >= 2"),
        (["design", "quarter-car", "--lam", "nan"], "--lam: must be finite"),
        (["design", "quarter-car", "--lam", "-1"], "--lam: must be finite and >= 0"),
        (["reproduce", "roll-yaw", "--samples", "ten"], "expected an integer"),
        (["reproduce", "roll-yaw", "--out", "{file}"], "is a file, not a folder"),
        (["reproduce", "roll-yaw", "--out", "{file}/below"], "is a file, not a folder"),
    ],
)
def test_cli_refuses_bad_arguments_before_any_work(argv, match, tmp_path, capsys):
    from vehpc.studies import cli

    afile = tmp_path / "afile"
    afile.write_text("")
    argv = [a.replace("{file}", str(afile)) for a in argv]
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    assert match in capsys.readouterr().err


def _aligned(values) -> np.ndarray:
    """`values` in a buffer aligned to 64 bytes, which JAX's transfer to the CPU
    shares rather than copies, even when asked to copy (jax-ml/jax#37830)."""
    values = np.asarray(values, dtype=np.float64)
    buffer = np.empty(values.size + 8)
    start = (-buffer.ctypes.data % 64) // 8
    out = buffer[start : start + values.size]
    out[:] = values
    return out


def test_a_problem_keeps_its_times_when_the_callers_array_changes():
    """A `Problem` holds its own copy of `ts`: the caller reusing the array (here
    doubling it in place) changes neither `problem.ts` nor its results."""
    ts = _aligned(np.linspace(0.0, 2.0, 21))
    problem = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, ts)
    ts *= 2.0
    np.testing.assert_array_equal(problem.ts, np.linspace(0.0, 2.0, 21))
    # E[exp(-k t)] at t = 2 for k ~ U(0.5, 1.5) (at the doubled t = 4 it would
    # be 0.033, against 0.159): the expansion is exact to far below the solver's
    # rtol of 1e-6, which bounds the error.
    exact = (np.exp(-1.0) - np.exp(-3.0)) / 2.0
    np.testing.assert_allclose(vp.gpc(problem, 6).mean[-1, 0], exact, rtol=1e-5)


def test_a_law_keeps_its_parameters_when_the_callers_array_changes():
    """A law given a 0-d array keeps its own copy (before, `low` followed the
    caller's array while `width` kept the old value: a different law)."""
    low = _aligned([1.0]).reshape(())
    law = vp.Uniform(low, 3.0)
    low[()] = -5.0
    assert (float(law.low), float(law.width)) == (1.0, 2.0)
