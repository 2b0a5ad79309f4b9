"""Each element's local variables, orthonormal families and collocation design.

In each element every input keeps its own conditional law, and the local basis
is orthonormal under it (Wan & Karniadakis's ME-gPC for arbitrary measures). For
a uniform input the conditional law is uniform: Legendre polynomials in the
affine local variable of eq 16, the paper's construction. For any other law
(normal, Gamma, Beta) the element's conditional density of the standard variable
is discretised by a 96-point Gauss-Legendre rule over its range (unbounded tails
cut at probability 1e-14) and the recurrence of its orthonormal polynomials
follows by the Stieltjes procedure, in the local variable `z = (x - m) / s` with
`m`, `s` the conditional mean and standard deviation. The response stays a
smooth function of `z`, so even the elements holding a normal's tails converge
spectrally. (The discretisation is exact to rounding for densities smooth over
the element; a Gamma or Beta density that is unbounded at an end of its support
is resolved less well in the element there.)

A dimension's family depends only on its law and the element's interval in that
dimension, and an element's design only on its families: both are built in
numpy and kept in bounded process-wide tables, so the children of a split, which
share most of their intervals, cost a lookup each.
"""

import functools
import statistics
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._basis import PolynomialBasis
from .._collocation import ECM, TensorGauss, rule_from_recurrence
from .._distributions import Normal, Uniform
from .._misc import on_device
from .._multiindex import total_degree
from .._polynomials import Legendre, Tabulated, stieltjes

# An element's conditional law of a non-uniform input is discretised by this many
# Gauss-Legendre points over its range, cut at this probability in each
# unbounded tail.
_DISCRETE = 96
_TAIL = 1e-14
# Entries kept in each table before it is cleared.
_TABLE_SIZE = 1 << 16
_FAMILIES: dict = {}
_DESIGNS: dict = {}


class Local(NamedTuple):
    """Per element (leading axis `K`): the local variable `z` of dimension `i`,
    `(x_i - shift[k, i]) / scale[k, i]` of the standard variable `x`; the
    recurrence `a`, `b` `(K, d, order + 2)` of its orthonormal family
    (`vehpc.Tabulated`); the local collocation `nodes` `(K, n, d)` in `z` and the
    `projection` `(K, terms, n)` from nodal values to local coefficients. (A
    named tuple: built on the host in the adaptive loop's hot path.)"""

    a: np.ndarray
    b: np.ndarray
    shift: np.ndarray
    scale: np.ndarray
    nodes: np.ndarray
    projection: np.ndarray

    def standard(self) -> np.ndarray:
        """The nodes as standard points, `(K, n, d)`."""
        return self.shift[:, None] + self.scale[:, None] * self.nodes


def element_basis(a, b, order: int) -> PolynomialBasis:
    """The orthonormal basis of one element from its recurrences `(d, m)`."""
    return PolynomialBasis(
        tuple(Tabulated(a[i], b[i]) for i in range(a.shape[0])), order
    )


def axis_rules(builder: "LocalBuilder", i: int, lo, hi, order: int):
    """Per interval `[lo[k], hi[k]]` of probabilities in dimension `i`: the
    Gauss rule of `order + 1` points of the input's law conditioned on it, its
    standard points `(K, order + 1)` and weights `(K, order + 1)` summing to 1
    (`builder` built for at least `order`)."""
    points, weights = [], []
    for _, a, b, shift, scale in builder.families(i, np.asarray(lo), np.asarray(hi)):
        rule = rule_from_recurrence(a, b, order)
        points.append(shift + scale * rule.roots)
        weights.append(rule.weights / rule.weights.sum())
    return np.stack(points), np.stack(weights)


def _remember(table: dict, key, value):
    if len(table) >= _TABLE_SIZE:
        table.clear()
    table[key] = value
    return value


@functools.cache
def _discrete_rule() -> tuple[np.ndarray, np.ndarray]:
    return np.polynomial.legendre.leggauss(_DISCRETE)


def _law_key(dist) -> tuple:
    """What a standard law's conditional families depend on: its family's type
    and parameters (concrete, checked when the family is built)."""
    family = dist.polynomials()
    return (type(dist).__name__,) + tuple(
        tuple(np.asarray(v, float).ravel().tolist()) for v in jax.tree.leaves(family)
    )


def _points(x_lo, x_hi, gl_x):
    """The rule `gl_x` on `[x_lo, x_hi]`, `(K, q)` (numpy or traced)."""
    return (x_lo + x_hi)[:, None] / 2 + (x_hi - x_lo)[:, None] / 2 * gl_x[None]


@eqx.filter_jit
def _discretised(dist, u_lo, u_hi, gl_x):
    """The points `x` `(K, q)` of the rule `gl_x` over the standard intervals
    with probabilities `[u_lo, u_hi]`, and the standard density there."""
    x = _points(dist.standard_icdf(u_lo), dist.standard_icdf(u_hi), gl_x)
    return x, dist.standard_pdf(x)


def _normal_discretised(u_lo, u_hi, gl_x):
    """`_discretised` of the standard normal in numpy (quantiles by Wichura's
    AS 241, `statistics.NormalDist`, to rounding): the commonest law needs no
    compiled program for its setup."""
    icdf = np.vectorize(statistics.NormalDist().inv_cdf, otypes=[np.float64])
    x = _points(icdf(u_lo), icdf(u_hi), gl_x)
    return x, np.exp(-0.5 * x**2) / np.sqrt(2.0 * np.pi)


def _conditional(dist, lo: np.ndarray, hi: np.ndarray, m: int):
    """Recurrences `(K, m)` and local variables `(K,)` of `dist`'s standard law
    conditioned on the probability intervals `[lo, hi]`."""
    # In float32 (x64 off) 1 - 1e-14 rounds to 1, whose quantile is inf.
    tail = max(_TAIL, float(np.finfo(jnp.result_type(float)).eps))
    u_lo, u_hi = np.clip(lo, tail, 1 - tail), np.clip(hi, tail, 1 - tail)
    n = lo.shape[0]
    gl_x, gl_w = _discrete_rule()
    if type(dist) is Normal:
        x, pdf = _normal_discretised(u_lo, u_hi, gl_x)
    else:
        # One compiled call, its batch padded to a power of two (few
        # compilations).
        rows = np.zeros(max(16, 1 << (n - 1).bit_length()), dtype=int)
        rows[:n] = np.arange(n)
        x, pdf = _discretised(dist, *map(on_device, (u_lo[rows], u_hi[rows], gl_x)))
        x, pdf = (np.asarray(v, np.float64)[:n] for v in (x, pdf))
    w = gl_w * pdf
    w = w / w.sum(axis=1, keepdims=True)
    a, b = stieltjes(x, w, m)
    centre, spread = a[:, 0], np.sqrt(b[:, 1])
    a_local = (a - centre[:, None]) / spread[:, None]
    b_local = np.concatenate([b[:, :1], b[:, 1:] / spread[:, None] ** 2], axis=1)
    return list(zip(a_local, b_local, centre.tolist(), spread.tolist(), strict=True))


class LocalBuilder:
    """Builds `Local`s of boxes of the unit cube for one problem, order and rule
    (`ECM()` or `TensorGauss()`)."""

    def __init__(self, distributions, order: int, rule: ECM | TensorGauss):
        self.distributions = tuple(distributions)
        self.order = order
        self.rule = rule
        # ECM and TensorGauss have no fields: their type keys the tables (an
        # `eqx.Module` compares slowly).
        self.rule_key = type(rule)
        self.index = total_degree(len(self.distributions), order)
        self.rows: dict = {}  # box -> its local data
        self.designs: dict = {}  # families' keys -> design (`_DESIGNS` by rule)
        m = order + 2
        self.m = m
        self.legendre = Legendre().numpy_recurrence(m)
        # Setup on concrete values, evaluated now even under an outer `jax.jit`.
        with jax.ensure_compile_time_eval():
            self.keys = tuple(
                None if isinstance(d, Uniform) else _law_key(d)
                for d in self.distributions
            )

    def families(self, i: int, lo: np.ndarray, hi: np.ndarray) -> list:
        """`(key, a, b, shift, scale)` of dimension `i` for each interval."""
        if self.keys[i] is None:
            # Uniform: Legendre in the affine variable of eq 16.
            a, b = self.legendre
            return [
                (None, a, b, (p + q) - 1.0, q - p)
                for p, q in zip(lo.tolist(), hi.tolist(), strict=True)
            ]
        keys = [
            (self.keys[i], self.m, p, q)
            for p, q in zip(lo.tolist(), hi.tolist(), strict=True)
        ]
        missing = sorted({k for k in keys if k not in _FAMILIES})
        if missing:
            with jax.ensure_compile_time_eval():
                built = _conditional(
                    self.distributions[i],
                    np.asarray([k[2] for k in missing]),
                    np.asarray([k[3] for k in missing]),
                    self.m,
                )
            for k, value in zip(missing, built, strict=True):
                _remember(_FAMILIES, k, value)
        return [(k,) + _FAMILIES[k] for k in keys]

    def _design(self, keys: tuple, families: list):
        # The builder's own table first: its keys hash without the rule.
        if keys in self.designs:
            return self.designs[keys]
        key = (self.rule_key, self.order, keys)
        if key not in _DESIGNS:
            rules = [rule_from_recurrence(a, b, self.order) for a, b in families]
            design = self.rule.from_rules(rules, self.index)
            _remember(_DESIGNS, key, (design.nodes, design.projection))
        return _remember(self.designs, keys, _DESIGNS[key])

    def _build(self, low: np.ndarray, high: np.ndarray) -> list[tuple]:
        """`(a, b, shift, scale, nodes, projection)` of each box."""
        n_el, dim = low.shape
        per_dim = [self.families(i, low[:, i], high[:, i]) for i in range(dim)]
        out = []
        for k in range(n_el):
            entries = [per_dim[i][k] for i in range(dim)]
            design = self._design(
                tuple(e[0] for e in entries), [(e[1], e[2]) for e in entries]
            )
            out.append(
                (
                    np.stack([e[1] for e in entries]),
                    np.stack([e[2] for e in entries]),
                    np.asarray([e[3] for e in entries]),
                    np.asarray([e[4] for e in entries]),
                )
                + design
            )
        return out

    def __call__(self, low: np.ndarray, high: np.ndarray) -> Local:
        """The `Local` of the boxes `[low, high]` `(K, d)`; each box's is built
        once per builder."""
        keys = [(lo.tobytes(), hi.tobytes()) for lo, hi in zip(low, high, strict=True)]
        rows = [self.rows.get(key) for key in keys]
        missing = [k for k, row in enumerate(rows) if row is None]
        if missing:
            built = self._build(low[missing], high[missing])
            for k, row in zip(missing, built, strict=True):
                rows[k] = _remember(self.rows, keys[k], row)
        return Local(*(np.stack(parts) for parts in zip(*rows, strict=True)))
