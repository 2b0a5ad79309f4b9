"""Orthonormal polynomial families for generalised polynomial chaos.

Every family here is orthonormal with respect to a **probability** measure $\\mu$
(its density integrates to one), so that

$$\\int p_m(x) p_n(x) \\, \\mathrm{d}\\mu(x) = \\delta_{mn}, \\qquad p_0 = 1.$$

With this normalisation the gPC coefficient of $p_0$ is the mean and the sum of the
squares of the remaining coefficients is the variance.

The polynomials are generated from the monic three-term recurrence

$$\\pi_{k+1}(x) = (x - a_k) \\pi_k(x) - b_k \\pi_{k-1}(x), \\qquad b_0 = 1,$$

whose orthonormal form is
$\\sqrt{b_{k+1}} p_{k+1}(x) = (x - a_k) p_k(x) - \\sqrt{b_k} p_{k-1}(x)$.

!!! note "Relation to the paper's Appendix 1"

    - **Hermite** agrees with the paper: $H_n = \\mathrm{He}_n / \\sqrt{n!}$,
      orthonormal under the standard normal density.
    - **Legendre** differs by a constant factor. The paper's $L_n$ are orthonormal
      with respect to $\\mathrm{d}x$ on $[-1, 1]$ (so $L_0 = 1/\\sqrt{2}$), whereas
      ours are orthonormal with respect to the uniform probability density
      $\\mathrm{d}x / 2$ (so $p_0 = 1$). Hence `Legendre()(x, n)[..., k]` equals
      $\\sqrt{2} L_k(x)$, i.e. $\\sqrt{2k + 1} P_k(x)$ with $P_k$ the classical
      Legendre polynomial.
"""

import abc
import math
from typing import ClassVar

import equinox as eqx
import jax.lax as lax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._misc import check_int, check_value, is_traced


def _exponent(value, name: str):
    """`value`, checked `> -1`: now if concrete, when the computation runs if
    traced (a family built under `jax.jit` with traced exponents)."""
    return check_value(lambda v: v > -1, value, f"`{name}` must be > -1")


def _k(n: int, xp=jnp) -> Float[Array, " n"]:
    return xp.arange(n, dtype=float)


@eqx.filter_jit
def _compiled_recurrence(family: "AbstractPolynomials", n: int):
    return family.recurrence(n)


class AbstractPolynomials(eqx.Module):
    """Abstract base class for families of polynomials orthonormal with respect to
    a probability measure.

    Subclasses implement [`vehpc._polynomials.AbstractPolynomials.recurrence`][];
    evaluation, Gauss quadrature and the centre of the measure are derived from it.
    """

    name: eqx.AbstractClassVar[str]
    support: eqx.AbstractClassVar[tuple[float, float]]

    @abc.abstractmethod
    def recurrence(self, n: int) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
        """Monic recurrence coefficients.

        **Arguments:**

        - `n`: the number of coefficients, a Python integer.

        **Returns:**

        A tuple `(a, b)` of arrays of shape `(n,)` holding $a_k, b_k$ for
        $k = 0, \\ldots, n - 1$, such that
        $\\pi_{k+1}(x) = (x - a_k) \\pi_k(x) - b_k \\pi_{k-1}(x)$. By convention
        $b_0 = 1$, the total mass of the probability measure.
        """

    def numpy_recurrence(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """`recurrence(n)` as numpy float64 arrays, for setup on the host (Gauss
        rules, collocation designs). The built-in families evaluate their closed
        forms in numpy; others, `recurrence` in one compiled call."""
        return tuple(np.asarray(v, np.float64) for v in _compiled_recurrence(self, n))

    def __call__(
        self, x: Float[ArrayLike, "*shape"], degree: int
    ) -> Float[Array, "*shape degree+1"]:
        """Evaluate the orthonormal polynomials $p_0, \\ldots, p_\\text{degree}$.

        **Arguments:**

        - `x`: the evaluation points, of any shape.
        - `degree`: the highest degree, a non-negative Python integer.

        **Returns:**

        An array of shape `x.shape + (degree + 1,)` whose last axis indexes the
        degree. Broadcasts over `x`, and is jit-able and differentiable in `x`.
        """
        degree = check_int("degree", degree, 0)
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.inexact):
            x = x.astype(float)
        a, b = self.recurrence(degree + 1)
        dtype = jnp.result_type(x, a, b)
        x = x.astype(dtype)
        a = a.astype(dtype)
        sqrt_b = jnp.sqrt(b.astype(dtype))
        p0 = jnp.ones_like(x)
        if degree == 0:
            return p0[..., None]

        def step(carry, coeffs):
            p_prev, p = carry
            a_k, sqrt_b_k, sqrt_b_next = coeffs
            p_next = ((x - a_k) * p - sqrt_b_k * p_prev) / sqrt_b_next
            return (p, p_next), p_next

        _, rest = lax.scan(
            step, (jnp.zeros_like(x), p0), (a[:-1], sqrt_b[:-1], sqrt_b[1:])
        )
        out = jnp.concatenate([p0[None], rest], axis=0)
        return jnp.moveaxis(out, 0, -1)

    def gauss(self, n: int) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
        """The `n`-point Gauss quadrature rule of the measure (Golub-Welsch).

        The nodes are the eigenvalues of the symmetric Jacobi matrix and the weights
        are the squared first components of its normalised eigenvectors.

        **Arguments:**

        - `n`: the number of nodes, a positive Python integer.

        **Returns:**

        A tuple `(nodes, weights)` of arrays of shape `(n,)`; the nodes are
        ascending and the weights sum to one. The rule integrates polynomials of
        degree up to `2n - 1` exactly.
        """
        n = check_int("n", n, 1)
        a, b = self.recurrence(n)
        off = jnp.sqrt(b[1:])
        jacobi = jnp.diag(a) + jnp.diag(off, 1) + jnp.diag(off, -1)
        nodes, vectors = jnp.linalg.eigh(jacobi)
        weights = b[0] * vectors[0] ** 2
        return nodes, weights

    @property
    def center(self) -> Float[Array, ""]:
        """The mean of the measure, $a_0$, as a scalar array."""
        a, _ = self.recurrence(1)
        return a[0]


class _ClosedForm(AbstractPolynomials):
    """A family whose recurrence is a closed form, written once for `jax.numpy`
    (`recurrence`) and numpy (`numpy_recurrence`)."""

    @abc.abstractmethod
    def _formula(self, n: int, xp) -> tuple[Array, Array]:
        """`(a, b)` of length `n`, computed with the array module `xp`."""

    def recurrence(self, n: int) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
        return self._formula(n, jnp)

    def numpy_recurrence(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        return tuple(np.asarray(v, np.float64) for v in self._formula(n, np))


class Hermite(_ClosedForm):
    """Probabilists' Hermite polynomials $\\mathrm{He}_n / \\sqrt{n!}$, orthonormal
    under the standard normal distribution $N(0, 1)$.
    """

    name: ClassVar[str] = "hermite"
    support: ClassVar[tuple[float, float]] = (-math.inf, math.inf)

    def _formula(self, n: int, xp):
        k = _k(n, xp)
        return xp.zeros_like(k), xp.where(k == 0, 1.0, k)


class Legendre(_ClosedForm):
    """Legendre polynomials $\\sqrt{2n + 1} P_n$, orthonormal under the uniform
    distribution on $[-1, 1]$ (density $1/2$).
    """

    name: ClassVar[str] = "legendre"
    support: ClassVar[tuple[float, float]] = (-1.0, 1.0)

    def _formula(self, n: int, xp):
        k = _k(n, xp)
        return xp.zeros_like(k), xp.where(k == 0, 1.0, k**2 / (4 * k**2 - 1))


class Laguerre(_ClosedForm):
    """Generalised Laguerre polynomials, orthonormal under the Gamma distribution
    with shape `alpha + 1` and unit scale, i.e. the density
    $x^\\alpha e^{-x} / \\Gamma(\\alpha + 1)$ on $(0, \\infty)$.

    The leading coefficients are positive, so $p_n = (-1)^n L_n^{(\\alpha)} / c_n$
    with $c_n > 0$.

    **Arguments:**

    - `alpha`: the exponent, must be `> -1`. Defaults to `0`, the exponential
        distribution.
    """

    alpha: float = 0.0

    name: ClassVar[str] = "laguerre"
    support: ClassVar[tuple[float, float]] = (0.0, math.inf)

    def __check_init__(self):
        _exponent(self.alpha, "alpha")

    def _formula(self, n: int, xp):
        k = _k(n, xp)
        alpha = _exponent(self.alpha, "alpha")
        a = 2 * k + alpha + 1
        b = xp.where(k == 0, 1.0, k * (k + alpha))
        return a, b


class Jacobi(_ClosedForm):
    """Jacobi polynomials, orthonormal under the probability density proportional
    to $(1 - x)^\\alpha (1 + x)^\\beta$ on $[-1, 1]$, i.e. $(1 + x)/2$ follows a
    Beta distribution with parameters $(\\beta + 1, \\alpha + 1)$.

    `Jacobi(0, 0)` coincides with [`vehpc._polynomials.Legendre`][].

    **Arguments:**

    - `alpha`: the exponent of $(1 - x)$, must be `> -1`.
    - `beta`: the exponent of $(1 + x)$, must be `> -1`.
    """

    alpha: float
    beta: float

    name: ClassVar[str] = "jacobi"
    support: ClassVar[tuple[float, float]] = (-1.0, 1.0)

    def __check_init__(self):
        _exponent(self.alpha, "alpha")
        _exponent(self.beta, "beta")

    def _formula(self, n: int, xp):
        alpha, beta = _exponent(self.alpha, "alpha"), _exponent(self.beta, "beta")
        ab = alpha + beta
        one = xp.ones((1,))
        # The generic formulae are 0/0 for a_0 when alpha + beta = 0 and for b_1
        # when alpha + beta = -1, so the first terms are written out separately.
        a0 = (beta - alpha) / (ab + 2) * one
        b1 = 4 * (alpha + 1) * (beta + 1) / ((ab + 2) ** 2 * (ab + 3)) * one
        k = _k(n, xp)[1:]
        s = 2 * k + ab
        a_rest = (beta**2 - alpha**2) / (s * (s + 2))
        k = k[1:]
        s = s[1:]
        b_rest = (
            4 * k * (k + alpha) * (k + beta) * (k + ab) / (s**2 * (s + 1) * (s - 1))
        )
        a = xp.concatenate([a0, a_rest])[:n]
        b = xp.concatenate([one, b1, b_rest])[:n]
        return a, b


class Tabulated(AbstractPolynomials):
    """Polynomials orthonormal under a measure given by its recurrence
    coefficients, e.g. the conditional law of an input on one MEgPC element.

    **Arguments:**

    - `a`, `b`: the monic recurrence coefficients $a_k, b_k$, shape `(m,)`, with
      $b_0 = 1$ and $b_k > 0$; families up to degree `m - 1` can be evaluated.
    """

    a: Float[Array, " m"]
    b: Float[Array, " m"]

    name: ClassVar[str] = "tabulated"
    support: ClassVar[tuple[float, float]] = (-math.inf, math.inf)

    def __check_init__(self):
        if is_traced(self.a) or is_traced(self.b):
            return
        if np.shape(self.a) != np.shape(self.b) or np.ndim(self.a) != 1:
            raise ValueError(
                f"`a` and `b` must be 1-D of one length, got shapes "
                f"{np.shape(self.a)} and {np.shape(self.b)}"
            )
        if not np.all(np.asarray(self.b) > 0):
            raise ValueError("the recurrence coefficients `b` must be positive")

    def _check_length(self, n: int) -> None:
        if n > self.a.shape[0]:
            raise ValueError(
                f"this family holds {self.a.shape[0]} recurrence coefficients, "
                f"{n} were asked for"
            )

    def recurrence(self, n: int) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
        self._check_length(n)
        return jnp.asarray(self.a)[:n], jnp.asarray(self.b)[:n]

    def numpy_recurrence(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        self._check_length(n)
        return np.asarray(self.a, np.float64)[:n], np.asarray(self.b, np.float64)[:n]


def stieltjes(
    nodes: Float[np.ndarray, "*batch q"], weights: Float[np.ndarray, "*batch q"], n: int
) -> tuple[np.ndarray, np.ndarray]:
    """Monic recurrence coefficients `(a, b)`, `(*batch, n)` each, of the discrete
    measures `sum_j weights_j delta(x - nodes_j)` (weights summing to one along
    the last axis), by the discretised Stieltjes procedure, in numpy float64.
    Exact for the discrete measure while `n` is well below the number of nodes.

    The procedure carries `sqrt(weights) * p_k(nodes)` of the orthonormal
    polynomials `p_k`, vectors of unit norm, so that nodes far out in a tail
    (where the monic polynomials would overflow) keep their share."""
    x, w = np.asarray(nodes, np.float64), np.asarray(weights, np.float64)
    batch = np.broadcast_shapes(x.shape, w.shape)[:-1]
    x = np.broadcast_to(x, batch + x.shape[-1:])
    a, b = np.zeros(batch + (n,)), np.zeros(batch + (n,))
    b[..., 0] = 1.0
    q_prev = np.zeros(batch + x.shape[-1:])
    q = np.broadcast_to(np.sqrt(w), q_prev.shape)
    for k in range(n):
        a[..., k] = np.sum(x * q * q, axis=-1)
        if k + 1 == n:
            break
        r = (x - a[..., k, None]) * q - np.sqrt(b[..., k, None]) * q_prev * (k > 0)
        b[..., k + 1] = np.sum(r * r, axis=-1)
        q_prev, q = q, r / np.sqrt(b[..., k + 1, None])
    return a, b
