"""The adaptive loop's split on the device, for uniform inputs (no host callback).

For uniform inputs every element's local family is Legendre in the affine local
variable of eq 16, so every element has the same local design: the nodes `N` in
the local variables and the projection from nodal values to coefficients. A split
then needs nothing from the host: the plan of eqs 22-24 (`_Loop.plan`), the
children's boxes (`children`, with the same slots as `_Loop.divide`), their
standard nodes `shift + scale * N` (`Local.standard`) and the parents' bases at
them (`_Loop.parent_values`) are computed here with `jax.numpy`, inside the
compiled window loop, and agree with the host's to rounding.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._collocation import tensor_values
from .._distributions import Uniform
from ._local import LocalBuilder


class UniformDesign(NamedTuple):
    """The local design every element of uniform inputs shares: the nodes `(n, d)`
    in the local variables, and the monic recurrence `a`, `b` `(m,)` of the
    orthonormal Legendre polynomials (every dimension's family)."""

    nodes: Float[Array, "n d"]
    a: Float[Array, " m"]
    b: Float[Array, " m"]


def uniform_design(builder: LocalBuilder) -> UniformDesign | None:
    """The design of `builder`'s elements if every input is uniform (built on the
    unit box, on the host), else `None`."""
    if not all(isinstance(d, Uniform) for d in builder.distributions):
        return None
    dim = len(builder.distributions)
    local = builder(np.zeros((1, dim)), np.ones((1, dim)))
    a, b = builder.legendre
    return UniformDesign(local.nodes[0], np.asarray(a), np.asarray(b))


class Plan(NamedTuple):
    """A split's plan over the slots in the order they were considered (`order`,
    decreasing score): which were accepted, each one's first appended slot
    (`start`, the count before it) and number of appended children (`extra`),
    the element count after the split, and whether `max_elements` held one
    back."""

    order: Int[Array, " C"]
    accept: Bool[Array, " C"]
    start: Int[Array, " C"]
    extra: Int[Array, " C"]
    count: Int[Array, ""]
    held: Bool[Array, ""]


def plan(
    score: Float[Array, " C"],
    left: Bool[Array, "C d"],
    count: Int[Array, ""],
    theta1: Float[Array, ""],
    max_elements: Int[Array, ""],
) -> Plan:
    """`_Loop.plan`: the first `count` slots by decreasing `score` (stable), up to
    the first not above `theta1`; one with no dimension `left` to halve is
    skipped, one whose children would exceed `max_elements` is held back."""
    slot = jnp.arange(score.shape[0])
    order = jnp.argsort(jnp.where(slot < count, -score, jnp.inf), stable=True)
    extra = (2 ** jnp.sum(left, axis=1) - 1)[order]
    some = jnp.any(left, axis=1)[order]
    live = (order < count) & (score[order] > theta1)

    def step(carry, x):
        total, stopped, held = carry
        live, some, extra = x
        go = ~stopped & live
        fits = total + extra <= max_elements
        accept = go & some & fits
        held = held | (go & some & ~fits)
        carry = (total + jnp.where(accept, extra, 0), ~go, held)
        return carry, (accept, total)

    first = (count, jnp.asarray(False), jnp.asarray(False))
    (total, _, held), (accept, start) = jax.lax.scan(step, first, (live, some, extra))
    return Plan(order, accept, start, extra, total, held)


def _assign(p: Plan, count: Int[Array, ""]) -> tuple:
    """Per slot after the split from `count` elements: the slot of its parent
    (`source`, itself if unchanged), which child of it it is (`children`'s
    order) and whether it is a new child. The first child keeps its parent's
    slot; the others follow in plan order from `count`."""
    slot = jnp.arange(p.order.shape[0])
    # The count after each position of the plan: a slot appended by the plan
    # belongs to the first position whose count exceeds it.
    ends = p.start + jnp.where(p.accept, p.extra, 0)
    at = jnp.sum(ends[None, :] <= slot[:, None], axis=1)
    at = jnp.minimum(at, slot.shape[0] - 1)
    appended = (slot >= count) & (slot < p.count)
    first = jnp.any((p.order[None, :] == slot[:, None]) & p.accept[None, :], axis=1)
    source = jnp.where(appended, p.order[at], slot)
    child = jnp.where(appended, slot - p.start[at] + 1, 0)
    return source, child, first | appended


def _halves(low, high, halve, child):
    """The child boxes of `children` (`halve` `(C, d)`, child numbers `(C,)`):
    child `r`'s bit for a halved dimension is 1 for its upper half, the last
    halved dimension the lowest bit."""
    mid = (low + high) / 2
    lo, hi, rest = [], [], child
    for i in reversed(range(low.shape[1])):
        upper = halve[:, i] & (rest % 2 == 1)
        lower = halve[:, i] & (rest % 2 == 0)
        rest = jnp.where(halve[:, i], rest // 2, rest)
        lo.append(jnp.where(upper, mid[:, i], low[:, i]))
        hi.append(jnp.where(lower, mid[:, i], high[:, i]))
    return jnp.stack(lo[::-1], axis=1), jnp.stack(hi[::-1], axis=1)


def standard(design: UniformDesign, low, high):
    """The standard nodes `(C, n, d)` of the boxes `[low, high]` `(C, d)`."""
    shift, scale = (low + high) - 1.0, high - low
    return shift[:, None] + scale[:, None] * design.nodes[None]


def parent_values(design: UniformDesign, index: np.ndarray, order: int, low, high, xi):
    """`(C, n, terms)`: the bases of total degree `order` (multi-indices `index`)
    of the boxes `[low, high]` `(C, d)` at the standard points `xi` `(C, n, d)`
    (`_Loop.parent_values`)."""
    shift, scale = (low + high) - 1.0, high - low
    z = (xi - shift[:, None]) / scale[:, None]
    recurrences = [(design.a, design.b)] * z.shape[-1]
    return tensor_values(recurrences, z, order, index, jnp)


class DeviceSplit(NamedTuple):
    """A split made on the device: the new boxes, birth times, standard nodes and
    count, the slots that hold new children (`changed`), their parents' slots
    (`source`), the parents' bases at the children's nodes (`values`), whether
    the children did not fit the capacity (then nothing changed) and whether
    `max_elements` held one back."""

    low: Float[Array, "C d"]
    high: Float[Array, "C d"]
    born: Float[Array, " C"]
    xi: Float[Array, "C n d"]
    count: Int[Array, ""]
    changed: Bool[Array, " C"]
    source: Int[Array, " C"]
    values: Float[Array, "C n terms"]
    overflow: Bool[Array, ""]
    held: Bool[Array, ""]


def divide(
    design: UniformDesign, index: np.ndarray, order: int, t, slots, v, split
) -> DeviceSplit:
    """Split the elements of `slots` (`_Slots`) by the verdict `v` and the
    thresholds `split` (`_Criterion`) at time `t`, as `_Loop.split_in_place`
    (bases of total degree `order`, multi-indices `index`); padding slots stay
    copies of slot 0."""
    n_cap = slots.low.shape[0]
    left = v.dims & ~v.narrow
    p = plan(v.score, left, slots.count, split.theta1, split.max_elements)
    overflow = p.count > n_cap
    source, child, changed = _assign(p, slots.count)
    changed = changed & ~overflow
    lo_p, hi_p = slots.low[source], slots.high[source]
    lo, hi = _halves(lo_p, hi_p, left[source], child)
    xi = standard(design, lo, hi)
    values = parent_values(design, index, order, lo_p, hi_p, xi)
    count = jnp.where(overflow, slots.count, p.count)
    slot = jnp.arange(n_cap)
    keep = jnp.where(slot < count, slot, 0)  # padding: copies of slot 0
    pick = changed[:, None]
    low = jnp.where(pick, lo, slots.low)[keep]
    high = jnp.where(pick, hi, slots.high)[keep]
    born = jnp.where(changed, t, slots.born)[keep]
    xi = jnp.where(pick[:, None], xi, slots.xi)[keep]
    return DeviceSplit(
        low, high, born, xi, count, changed, source, values, overflow, p.held
    )
