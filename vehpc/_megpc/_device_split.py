"""The adaptive loop's split on the device (no host callback).

A split halves boxes of the unit cube of probabilities, so every interval an
element can hold along a dimension is a dyadic part of an interval of the
initial partition, at most as many halvings deep as `min_width` allows. Each
dimension's intervals are tabulated once per run, in a binary tree (`Axis`):
the local family of each interval (`LocalBuilder`'s, the same numbers), its
Gauss rule in ECM's order (`ecm_axis`) and the rows of its two halves. On ECM
nodes a uniform input is tabulated as the others are (its rows all hold
Legendre, in the affine local variable of eq 16), so that the window loop of a
model compiles once whatever the laws of its inputs (for one order, initial
partition and `min_width`). On tensor Gauss nodes, where every input must be
uniform, each axis has one row and every element shares one design.

A split then needs nothing from the host: the plan of eqs 22-24 (`_Loop.plan`),
the children's boxes and rows (with the same slots as `_Loop.divide`), their
local designs (`ecm_select`, or the shared tensor Gauss design), standard
nodes and the parents' bases at them
(`_Loop.parent_values`) are computed here with `jax.numpy`, inside the
compiled window loop, and agree with the host's to rounding.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._collocation import ECM, ecm_axis, ecm_select, gauss_rules, tensor_values
from ._local import LocalBuilder

# A dimension is tabulated only up to this many intervals (else the split goes
# through the host callback): 2**14 is a `min_width` of about 2**-12 on a
# whole initial interval.
_MAX_ROWS = 1 << 14
# ECM's choice on the device is made for this many children at a time.
_BATCH = 4
# Tables of recent runs, by problem and partition (a warm call builds none).
_TABLES: dict = {}
_TABLES_KEPT = 32


class Axis(NamedTuple):
    """One dimension's tabulated intervals (rows `R`): the monic recurrence `a`,
    `b` `(R, m)` of each one's local family, the local variable's `shift` and
    `scale` `(R,)`, the Gauss rule's roots in ECM's order (`coords`, `(R, n)`),
    their distances from the anchor (`scaled`) and the orthonormal values at
    them (`values`, `(R, n, n)`), and the rows of the interval's lower and
    upper halves (`halves`, `(R, 2)`; at the table's depth, its own)."""

    a: Float[Array, "R m"]
    b: Float[Array, "R m"]
    shift: Float[Array, " R"]
    scale: Float[Array, " R"]
    coords: Float[Array, "R n"]
    scaled: Float[Array, "R n"]
    values: Float[Array, "R n n"]
    halves: Int[Array, "R 2"]


class Tables(NamedTuple):
    """The tabulated axes, which dimensions are affine (a uniform input on tensor
    Gauss nodes, or past `_MAX_ROWS` intervals: one row, the local variable the
    box's affine image), and where every one is, the design all elements share
    (`fixed`: nodes `(n, d)` and projection `(terms, n)`; else `None`, and each
    child's is chosen by `ecm_select`)."""

    axes: tuple
    affine: tuple
    fixed: tuple | None


def _heap(lo: float, hi: float, depth: int) -> tuple[np.ndarray, np.ndarray]:
    """The intervals of the binary tree of `[lo, hi]` to `depth` halvings, in
    heap order (the halves of row `h` at `2h + 1`, `2h + 2`), halved as
    `children` halves."""
    los, his = [np.asarray([lo])], [np.asarray([hi])]
    for _ in range(depth):
        p, q = los[-1], his[-1]
        mid = (p + q) / 2
        los.append(np.stack([p, mid], axis=1).ravel())
        his.append(np.stack([mid, q], axis=1).ravel())
    return np.concatenate(los), np.concatenate(his)


def _axis(a, b, shift, scale, order: int, halves) -> Axis:
    roots, weights, values = gauss_rules(a, b, order)
    coords, scaled, values = ecm_axis(roots, weights, values, a[:, 0], np.sqrt(b[:, 1]))
    return Axis(a, b, shift, scale, coords, scaled, values, halves)


def _legendre_axis(builder: LocalBuilder, shift, scale, halves) -> Axis:
    """The `Axis` of intervals that all hold Legendre, in the affine local
    variables `shift`, `scale` `(R,)`: one rule, the same in every row."""
    la, lb = (x[None] for x in builder.legendre)
    one = _axis(la, lb, shift[:1], scale[:1], builder.order, halves[:1])
    rows = shift.shape[0]
    return one._replace(
        **{
            name: np.broadcast_to(x, (rows,) + x.shape[1:])
            for name, x in one._asdict().items()
            if name not in ("shift", "scale", "halves")
        },
        shift=shift,
        scale=scale,
        halves=halves,
    )


def _tabulate(builder: LocalBuilder, i: int, roots, min_width: float):
    """Dimension `i`'s `Axis` over the trees of its initial intervals `roots`,
    and the row of each interval, or `None` past `_MAX_ROWS`."""
    los, his, halves, at = [], [], [], 0
    for lo, hi in roots:
        # Halving stops below `min_width`; one level more absorbs rounding.
        depth = max(0, math.floor(math.log2((hi - lo) / min_width))) + 1
        size = 2 ** (depth + 1) - 1
        if at + size > _MAX_ROWS:
            return None
        p, q = _heap(lo, hi, depth)
        h = np.arange(size)
        inner = h < 2**depth - 1
        lower = np.where(inner, 2 * h + 1, h)
        halves.append(at + np.stack([lower, np.where(inner, 2 * h + 2, h)], axis=1))
        los.append(p)
        his.append(q)
        at += size
    lo, hi, halves = np.concatenate(los), np.concatenate(his), np.concatenate(halves)
    if builder.keys[i] is None:
        # A uniform input: Legendre in eq 16's affine variable, as
        # `LocalBuilder.families` has it, on every interval.
        axis = _legendre_axis(builder, (lo + hi) - 1.0, hi - lo, halves)
    else:
        families = builder.families(i, lo, hi)
        a, b, shift, scale = (np.stack([f[k] for f in families]) for k in range(1, 5))
        axis = _axis(a, b, shift, scale, builder.order, halves)
    rows = {key: r for r, key in enumerate(zip(lo.tolist(), hi.tolist(), strict=True))}
    return axis, rows


def tables(builder: LocalBuilder, low, high, min_width: float):
    """The `Tables` of `builder`'s elements splitting from the boxes `low`,
    `high` `(K, d)` down to `min_width`, each dimension's interval rows
    (`None` for an affine one) and the tables' axes on the host (as the
    device holds them, for the final elements' families); `None` where the
    split stays on the host: a rule other than ECM for non-uniform inputs, or
    too many intervals. On ECM nodes uniform inputs are tabulated too, unless
    they have too many intervals: then they keep one affine row."""
    uniform = tuple(key is None for key in builder.keys)
    if isinstance(builder.rule, ECM):
        tries = [(False,) * len(uniform), uniform]
    elif all(uniform):
        tries = [uniform]
    else:
        return None
    for affine in dict.fromkeys(tries):
        roots = [
            None
            if affine[i]
            else sorted(set(zip(low[:, i].tolist(), high[:, i].tolist(), strict=True)))
            for i in range(low.shape[1])
        ]
        key = (builder.keys, builder.order, builder.rule_key, min_width, str(roots))
        if key not in _TABLES:
            if len(_TABLES) >= _TABLES_KEPT:
                _TABLES.clear()
            _TABLES[key] = _build(builder, roots, affine, min_width)
        if _TABLES[key] is not None:
            return _TABLES[key]
    return None


def _build(builder: LocalBuilder, roots, affine, min_width: float):
    legendre = _legendre_axis(builder, np.zeros(1), np.ones(1), np.zeros((1, 2)))
    axes, rows = [], []
    for i, intervals in enumerate(roots):
        if affine[i]:
            axes.append(legendre)
            rows.append(None)
            continue
        built = _tabulate(builder, i, intervals, min_width)
        if built is None:
            return None
        axes.append(built[0])
        rows.append(built[1])
    fixed = None
    if all(affine):
        local = builder(np.zeros((1, len(affine))), np.ones((1, len(affine))))
        fixed = (local.nodes[0], local.projection[0])
    axes = [x._replace(halves=x.halves.astype(np.int32)) for x in axes]
    axes, fixed = jax.device_put((axes, fixed))
    return Tables(tuple(axes), affine, fixed), rows, jax.device_get(tuple(axes))


def rows_of(rows: list, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The table rows `(K, d)` of the boxes' intervals (0 for an affine
    dimension)."""
    out = np.zeros(low.shape, np.int32)
    for i, table in enumerate(rows):
        if table is not None:
            pairs = zip(low[:, i].tolist(), high[:, i].tolist(), strict=True)
            out[:, i] = [table[pair] for pair in pairs]
    return out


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
    halved dimension the lowest bit. Also which half each child took, `(C, d)`
    (0 lower, 1 upper; 0 where not halved)."""
    mid = (low + high) / 2
    lo, hi, up, rest = [], [], [], child
    for i in reversed(range(low.shape[1])):
        upper = halve[:, i] & (rest % 2 == 1)
        lower = halve[:, i] & (rest % 2 == 0)
        rest = jnp.where(halve[:, i], rest // 2, rest)
        lo.append(jnp.where(upper, mid[:, i], low[:, i]))
        hi.append(jnp.where(lower, mid[:, i], high[:, i]))
        up.append(upper.astype(jnp.int32))
    return (jnp.stack(x[::-1], axis=1) for x in (lo, hi, up))


def families(t: Tables, low, high, node, xp=jnp):
    """Per dimension, the local family's `(a, b, shift, scale)` of the boxes
    `[low, high]` `(C, d)` with table rows `node`, by `xp` (`jax.numpy` in the
    window loop, numpy on the tables' host copies)."""
    out = []
    for i, axis in enumerate(t.axes):
        if t.affine[i]:
            n_el = low.shape[0]
            a, b = (xp.broadcast_to(x[0], (n_el,) + x.shape[1:]) for x in axis[:2])
            out.append((a, b, (low[:, i] + high[:, i]) - 1.0, high[:, i] - low[:, i]))
        else:
            r = node[:, i]
            out.append((axis.a[r], axis.b[r], axis.shift[r], axis.scale[r]))
    return out


def _ecm(t: Tables, index: np.ndarray, node):
    """The ECM nodes `(B, n, d)` and projections `(B, terms, n)` of the boxes
    with table rows `node` `(B, d)`."""
    rows = [
        jnp.zeros_like(node[:, i]) if t.affine[i] else node[:, i]
        for i in range(node.shape[1])
    ]
    pick = [
        (axis.coords[r], axis.scaled[r], axis.values[r])
        for axis, r in zip(t.axes, rows, strict=True)
    ]
    points, projection = ecm_select([p[1] for p in pick], [p[2] for p in pick], index)
    nodes = [
        jnp.take_along_axis(p[0], points[:, :, i], axis=1) for i, p in enumerate(pick)
    ]
    return jnp.stack(nodes, axis=-1), projection


def _children(t: Tables, index: np.ndarray, order: int, node, changed, kids, parents):
    """Of the slots where `changed`, the boxes with table rows `node` and local
    families `kids` (`families`): the standard nodes `(C, n, d)`, projections
    `(C, terms, n)` and the parents' (`parents`, by slot) orthonormal bases at
    those nodes `(C, n, terms)`; zeros in the other slots. Built for `_BATCH`
    changed slots at a time (a split changes few; ECM's choice costs more than
    linearly in the batch), and only for them."""
    n_el = node.shape[0]
    batch = min(_BATCH, n_el)
    slots = jnp.argsort(~changed, stable=True)  # the changed slots first
    n_changed = jnp.sum(changed)
    shift, scale = (jnp.stack([f[k] for f in kids], axis=-1) for k in (2, 3))
    shift_p, scale_p = (jnp.stack([f[k] for f in parents], axis=-1) for k in (2, 3))

    def step(state):
        start, xi, projection, values = state
        # `dynamic_slice` would clamp the start: the last batch may overlap the
        # one before (the same slots get the same designs again).
        position = jnp.minimum(start, n_el - batch) + jnp.arange(batch)
        # Slots past the changed ones are dropped (out of range).
        at = jnp.where(position < n_changed, slots[position], n_el)
        k = jnp.minimum(at, n_el - 1)
        if t.fixed is None:
            z, p = _ecm(t, index, node[k])
        else:
            z, p = (jnp.broadcast_to(x, (batch,) + x.shape) for x in t.fixed)
        x = shift[k][:, None] + scale[k][:, None] * z
        z_p = (x - shift_p[k][:, None]) / scale_p[k][:, None]
        recurrences = [(f[0][k][:, None], f[1][k][:, None]) for f in parents]
        v = tensor_values(recurrences, z_p, order, index, jnp)
        return (
            start + batch,
            xi.at[at].set(x, mode="drop"),
            projection.at[at].set(p, mode="drop"),
            values.at[at].set(v, mode="drop"),
        )

    n_nodes = index.shape[0] if t.fixed is None else t.fixed[0].shape[0]
    dim, dtype = node.shape[1], shift.dtype
    first = (
        jnp.zeros((), n_changed.dtype),
        jnp.zeros((n_el, n_nodes, dim), dtype),
        jnp.zeros((n_el, index.shape[0], n_nodes), dtype),
        jnp.zeros((n_el, n_nodes, index.shape[0]), dtype),
    )
    _, xi, projection, values = jax.lax.while_loop(
        lambda s: s[0] < n_changed, step, first
    )
    return xi, projection, values


class Slots(NamedTuple):
    """The elements of one capacity `C`: boxes in `u` `(C, d)`, their intervals'
    rows in the device split's tables (`node`, zeros without them), birth
    times, standard nodes `xi` `(C, n, d)` and projections `(C, terms, n)`; the
    first `count` slots are real, the rest copies of slot 0."""

    low: Float[Array, "C d"]
    high: Float[Array, "C d"]
    node: Int[Array, "C d"]
    born: Float[Array, " C"]
    xi: Float[Array, "C n d"]
    projection: Float[Array, "C terms n"]
    count: Int[Array, ""]


class DeviceSplit(NamedTuple):
    """A split made on the device: the new slots, the slots that hold new
    children (`changed`), their parents' slots (`source`), the parents' bases
    at the children's nodes (`values`), whether the children did not fit the
    capacity (then nothing changed) and whether `max_elements` held one back."""

    slots: Slots
    changed: Bool[Array, " C"]
    source: Int[Array, " C"]
    values: Float[Array, "C n terms"]
    overflow: Bool[Array, ""]
    held: Bool[Array, ""]


def divide(
    t: Tables, index: np.ndarray, order: int, time, slots, v, split
) -> DeviceSplit:
    """Split the elements of `slots` by the verdict `v` and the
    thresholds `split` (`_Criterion`) at `time`, as `_Loop.split_in_place`
    (bases of total degree `order`, multi-indices `index`); padding slots stay
    copies of slot 0."""
    n_cap = slots.low.shape[0]
    left = v.dims & ~v.narrow
    p = plan(v.score, left, slots.count, split.theta1, split.max_elements)
    overflow = p.count > n_cap
    source, child, changed = _assign(p, slots.count)
    changed = changed & ~overflow
    lo_p, hi_p, node_p = slots.low[source], slots.high[source], slots.node[source]
    halve = left[source]
    lo, hi, upper = _halves(lo_p, hi_p, halve, child)
    node = jnp.stack(
        [
            jnp.where(halve[:, i], axis.halves[node_p[:, i], upper[:, i]], node_p[:, i])
            for i, axis in enumerate(t.axes)
        ],
        axis=1,
    )
    kids = families(t, lo, hi, node)
    parents = families(t, lo_p, hi_p, node_p)
    xi, projection, values = _children(t, index, order, node, changed, kids, parents)
    count = jnp.where(overflow, slots.count, p.count)
    slot = jnp.arange(n_cap)
    keep = jnp.where(slot < count, slot, 0)  # padding: copies of slot 0
    new = [
        jnp.where(changed.reshape((-1,) + (1,) * (x.ndim - 1)), x, old)[keep]
        for x, old in (
            (lo, slots.low),
            (hi, slots.high),
            (node, slots.node),
            (jnp.broadcast_to(time, slots.born.shape), slots.born),
            (xi, slots.xi),
            (projection, slots.projection),
        )
    ]
    return DeviceSplit(Slots(*new, count), changed, source, values, overflow, p.held)
