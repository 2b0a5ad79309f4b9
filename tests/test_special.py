"""The incomplete gamma and beta logarithms behind the inverse CDFs, against
scipy.special over the laws' whole shape range."""

import hypothesis
import hypothesis.strategies as hst
import jax
import mpmath
import numpy as np
import pytest
import scipy.special as ss
import scipy.stats as st

import vehpc as vp
from vehpc._distributions import SHAPE_RANGE
from vehpc._special import log_beta, log_betainc, log_gamma_tails

SHAPE = hst.floats(np.log10(SHAPE_RANGE[0]), np.log10(SHAPE_RANGE[1])).map(
    lambda e: float(10.0**e)
)
SETTINGS = hypothesis.settings(max_examples=30, deadline=None, derandomize=True)
EPS = np.finfo(float).eps
# Tail probabilities from 1e-250 to 1/2: points from the deep tail to the median.
V = np.logspace(-250, np.log10(0.5), 50)
# Compiled once for every shape: the points keep one length (unusable ones are
# replaced by 1/2 and masked).
gamma_tails = jax.jit(log_gamma_tails)
betainc = jax.jit(log_betainc)


def _rounding(*terms):
    """The absolute error of a logarithm summed from `terms`: a few ulps of
    each, plus the series' or fraction's own rounding."""
    return 1e-13 + 8 * EPS * sum(np.abs(t) for t in terms)


@SETTINGS
@hypothesis.given(k=SHAPE)
def test_log_gamma_tails_against_scipy(k):
    # Points on both sides of the switch at x = k + 1, each tail from its end.
    x = np.concatenate([ss.gammaincinv(k, V), ss.gammainccinv(k, V)])
    usable = (x > 1e-300) & np.isfinite(x)
    x = np.where(usable, x, 0.5)
    log_p, log_q = (np.asarray(t) for t in gamma_tails(k, x))
    tol = _rounding(k * np.log(x), x, ss.gammaln(k))
    p, q = ss.gammainc(k, x), ss.gammaincc(k, x)
    # Each tail where scipy's value is away from underflow.
    for ours, ref in ((log_p, p), (log_q, q)):
        ok = usable & (ref > 1e-290)
        assert np.all(np.abs(ours[ok] - np.log(ref[ok])) <= tol[ok])


@SETTINGS
@hypothesis.given(a=SHAPE, b=SHAPE)
def test_log_betainc_against_scipy(a, b):
    # Lower-tail points of Beta(a, b) and of Beta(b, a) reflected: both sides
    # of the switch at x = (a + 1) / (a + b + 2).
    x = np.concatenate([ss.betaincinv(a, b, V), 1.0 - ss.betaincinv(b, a, V)])
    usable = (x > 1e-300) & (x < 1.0)
    x = np.where(usable, x, 0.5)
    ours = np.asarray(betainc(a, b, x))
    ref = ss.betainc(a, b, x)
    ok = usable & (ref > 1e-290)
    # log B(a, b) is a sum of three `gammaln`s: their rounding counts.
    lg = (ss.gammaln(a), ss.gammaln(b), ss.gammaln(a + b))
    tol = _rounding(a * np.log(x), b * np.log1p(-x), *lg)
    assert np.all(np.abs(ours[ok] - np.log(ref[ok])) <= tol[ok])


def test_log_beta_against_scipy():
    # Not jax.scipy.special.betaln, which at (1, 10) is off by 4e-7.
    a = np.array([0.01, 1.0, 1.0, 2.5, 30.0])
    b = np.array([0.5, 10.0, 1.0, 7.0, 20.0])
    np.testing.assert_allclose(log_beta(a, b), ss.betaln(a, b), rtol=1e-14)
    # One shape far above the other, where a gammaln sum cancels (scipy's
    # betaln too: both are off by 1e-11 at (0.01, 1e4)); against mpmath at 40
    # digits, to 1e-14 absolute (B's relative error) or log B's own rounding.
    small = [0.01, 0.0316, 0.178, 3.0, 9.9, 0.5]
    large = [1e4, 1e4, 1e4, 250.0, 10.0, 1e3]
    with mpmath.workdps(40):
        ref = np.array(
            [
                float(mpmath.log(mpmath.beta(a, b)))
                for a, b in zip(small, large, strict=True)
            ]
        )
    for a, b in [(small, large), (large, small)]:
        np.testing.assert_allclose(
            log_beta(np.array(a), np.array(b)), ref, rtol=2e-15, atol=1e-14
        )


@pytest.mark.parametrize("u", [1e-300, 1e-12, 0.3, 0.5, 0.7, 1.0 - 1e-12])
def test_arcsine_quantile_is_closed_form(u):
    # Beta(1/2, 1/2) is inverted in closed form: sin(pi u / 2)^2, from the
    # nearer tail.
    law = vp.Beta(0.5, 0.5)
    np.testing.assert_allclose(law.icdf(u), st.beta(0.5, 0.5).ppf(u), rtol=1e-14)
    if u > 1e-150:  # below, the quantile (pi u / 2)^2 underflows
        np.testing.assert_allclose(law.cdf(law.icdf(u)), u, rtol=1e-12)
