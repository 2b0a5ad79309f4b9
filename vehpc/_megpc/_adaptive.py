"""Adaptive MEgPC: compiled runs of time windows, splitting elements between them.

The elements live in fixed-capacity slot arrays (`_capacity`), padded with
copies of the first element so that a stacked solve's shared step size is that
of the real elements. One compiled call (`_advance`) integrates all of them
window by window through the one ensemble solve, keeps the coefficient history
on the device and checks eqs 22-24 at the end of each window. When some element
must split:

- with `restart="project"` or `"deferred"` the split happens inside the call:
  a host callback plans it exactly as eqs 22-24 say and builds the children's
  local bases (`LocalBuilder`, tabulated), and the children start from the
  parent's expansion at their nodes (eqs 25-27). The call returns to the host
  only when the children would not fit its capacity (the elements then go on
  as two groups of that capacity, each through the same compiled call:
  `adaptive`), or at the end (with a progress meter, also every few windows,
  to report). With
  `"deferred"` every final element's nodes are then solved again from the first
  output time by the same compiled call, so all trajectories are exact.
- with `"deferred"` and `"project"` the same split is made on the device
  instead, without a callback, from tables of every interval an element can
  hold (`_device_split`), wherever they can be built (ECM nodes, or every input
  uniform).
- with `"project"`, split either way, the children's pasts are restricted from
  their parents' at the end of the call, from a log of the splits (`_Events`).
- with `restart="resolve"` the call returns to the host, which splits, solves the
  children's nodes from the first output time (through the same compiled call),
  and starts it again.

A split element's first child takes its slot; the others are appended. The
loop's containers are named tuples (pytrees without `eqx.Module`'s construction
cost, which the host callback would pay at every split).
"""

import concurrent.futures
import copy
import dataclasses
import functools
import time
import warnings
import weakref
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._collocation import ECM, TensorGauss, tensor_values
from .._ensemble import (
    STACKED_FAILED,
    check_solved,
    initial_states,
    trajectories,
)
from .._misc import aligned_empty, cores, on_device, thread_pool
from .._model import state_shape
from .._multiindex import total_degree
from .._problem import Problem, germ_columns, traced_values
from .._progress import NoProgressMeter
from ._device_split import (
    Slots,
    Tables,
    divide as device_divide,
    families,
    rows_of,
    tables,
)
from ._element import children
from ._local import Local, LocalBuilder
from ._splitting import AdaptiveSplitting, verdict

# The slot capacities: 32, 64, 128, ... elements. A stacked solve of a few hundred
# members costs little more than its per-step overhead, and each capacity is a
# compilation of the whole window loop (2-6 s on 2 CPU cores), so the smallest
# is not small: the paper's quarter-car cases end with 16-27 elements. A run
# starts at the capacity of its initial elements and, splitting inside, goes on
# in groups of it; only an element whose own children do not fit grows it.
_MIN_CAPACITY = 32
_GROWTH = 2
# Split on the device where the inputs allow it (`_device_split`); off, every
# inline split goes through the host callback.
_DEVICE_SPLIT = True
# Advance a run's groups from several threads at once, where they may
# (`_Threads`); off, one after the other.
_THREADS = True
# Members of one stacked solve of a window (`_block`): each block costs its
# members' arithmetic plus a per-step overhead, so blocks of a few elements cut
# the padding of a capacity without multiplying the overhead much.
_BLOCK_MEMBERS = 80
# With a progress meter, the seconds between its updates that the adaptive pass
# aims at (it stops and reports between compiled calls, `adaptive`).
_REPORT_EVERY = 0.25


def _capacity(n: int) -> int:
    cap = _MIN_CAPACITY
    while cap < n:
        cap *= _GROWTH
    return cap


class _Split(NamedTuple):
    """A split made by the host callback: the new slots, the children's slots
    (`rows`, out of range where unused), their parents' slots, the parents'
    bases at the children's nodes (`values`, `(C, n, terms)`), and whether the
    children did not fit the capacity (then nothing changed)."""

    slots: Slots
    rows: Int[Array, " C"]
    parents: Int[Array, " C"]
    values: Float[Array, "C n terms"]
    overflow: Bool[Array, ""]
    held: Bool[Array, ""]


class _Criterion(NamedTuple):
    """`AdaptiveSplitting`'s thresholds as arrays (`verdict` reads these)."""

    theta1: Float[Array, ""]
    alpha: Float[Array, ""]
    theta2: Float[Array, ""]
    min_width: Float[Array, ""]
    max_elements: Int[Array, ""]


class _Run(NamedTuple):
    """What `_advance` returns besides the history and states: where it stopped
    (`i`), whether a split is due there that it did not make (`need`: the
    children would not fit, or the host splits), whether a window failed
    (`failed`, with the members' `ok` flags), the verdict at `i`, member-steps
    taken, the first output index at which a split was held back by
    `min_width` or `max_elements` (-1 if none), and the element count after
    each split made inside, by output index (-1 where none was)."""

    i: Int[Array, ""]
    slots: Slots
    need: Bool[Array, ""]
    failed: Bool[Array, ""]
    ok: Bool[Array, " members"]
    score: Float[Array, " C"]
    dims: Bool[Array, "C d"]
    narrow: Bool[Array, "C d"]
    steps: Int[Array, ""]
    narrow_at: Int[Array, ""]
    count_at: Int[Array, ""]
    counts: Int[Array, " times"]


_ACTIVE: list = []  # the run in progress, for the split callback


def _host_split(like, flat):
    flat = np.asarray(flat)
    args = _unpack(like, flat)
    return _pack(_ACTIVE[0].split_in_place(*args), np, flat.dtype)


# A callback's cost grows with its number of operands and results (each is
# placed and converted on its own), so both directions travel as one flat
# array of the floating dtype; integer and boolean leaves are small counts and
# indices, exact in it.


def _pack(tree, xp, dtype):
    """`tree`'s leaves in one flat array of the floating `dtype`, by `xp` (numpy
    on the host, `jax.numpy` under tracing)."""
    return xp.concatenate(
        [xp.ravel(xp.asarray(x)).astype(dtype) for x in jax.tree.leaves(tree)]
    )


def _packed(like, dtype) -> jax.ShapeDtypeStruct:
    """The `jax.ShapeDtypeStruct` of `_pack(tree, xp, dtype)` for a `tree` shaped
    `like`."""
    return jax.ShapeDtypeStruct((sum(x.size for x in jax.tree.leaves(like)),), dtype)


def _shapes(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), tree)


def _unpack(like, flat):
    """The inverse of `_pack`, to leaves shaped as `like`'s (numpy or traced)."""
    leaves, tree = jax.tree.flatten(like)
    out, at = [], 0
    for x in leaves:
        out.append(flat[at : at + x.size].reshape(x.shape).astype(x.dtype))
        at += x.size
    return jax.tree.unflatten(tree, out)


class _Call(NamedTuple):
    """What every window of one `_advance` call shares: the solve, the output
    times padded by a window (`ts_pad`), where to stop (traced: a call may end
    at any window), the traced flags and thresholds, eq 9's `loc` and `scale`
    of the laws, whether the children's past is restricted from their parents'
    (`project`), the multi-indices, the tables of the splits made on the
    device (else `None`), and with dependent inputs the laws and dependence
    that map the germs to them (else `None`: eq 9's `loc` and `scale`)."""

    model: object
    names: tuple
    integrator: object
    order: int
    noise: float
    width: int
    ts_pad: Float[Array, " times"]
    stop: Int[Array, ""]
    checking: Bool[Array, ""]
    check_first: Bool[Array, ""]
    inline: Bool[Array, ""]
    split: _Criterion
    loc: Float[Array, " d"]
    scale: Float[Array, " d"]
    project: Bool[Array, ""]
    index: np.ndarray
    tables: Tables | None
    inputs: tuple | None

    @property
    def n_times(self) -> int:
        return self.ts_pad.shape[0] - self.width


class _Events(NamedTuple):
    """`restart="project"`: the children's pasts to restrict at the end of the
    call, in the order made (`n` of them): the output index of the split, the
    child's slot, its parent's (`source`) and the restriction `(terms, terms)`,
    from the device's splits and the host callback's alike. A call changes at
    most twice as many slots as it adds elements, so twice the capacity holds
    them all."""

    n: Int[Array, ""]
    i: Int[Array, " E"]
    slot: Int[Array, " E"]
    source: Int[Array, " E"]
    restrict: Float[Array, "E terms terms"]

    @classmethod
    def empty(cls, n_cap: int, n_terms: int, dtype) -> "_Events":
        size = 2 * n_cap
        zeros = jnp.zeros(size, jnp.int32)
        eye = jnp.broadcast_to(jnp.eye(n_terms, dtype=dtype), (size, n_terms, n_terms))
        return cls(jnp.zeros((), jnp.int32), zeros, zeros, zeros, eye)

    def record(self, i, mask, source, restrict) -> "_Events":
        """Append the slots in `mask` of a split at `ts[i]`: the appended children
        first (descending slots), since the first child's slot is its
        parent's."""
        slot = jnp.arange(mask.shape[0], dtype=jnp.int32)
        # A slot's place: how many recorded slots are above it (no sort).
        above = jnp.cumsum(mask[::-1].astype(jnp.int32))[::-1] - 1
        at = jnp.where(mask, self.n + above, self.i.shape[0])
        return _Events(
            self.n + jnp.sum(mask, dtype=jnp.int32),
            self.i.at[at].set(jnp.asarray(i, jnp.int32), mode="drop"),
            self.slot.at[at].set(slot, mode="drop"),
            self.source.at[at].set(source, mode="drop"),
            self.restrict.at[at].set(restrict, mode="drop"),
        )

    def apply(self, history):
        """Each recorded child's history up to its split as its parent's there
        times the restriction, in the order recorded (a grandchild's parent has
        its own past by then); after the split its own windows wrote it."""
        t = jnp.arange(history.shape[2], dtype=jnp.int32)

        def one(k, history):
            parent = history[self.source[k]]
            past = jnp.einsum("jl,lts->jts", self.restrict[k], parent)
            before = (t <= self.i[k])[None, :, None]
            row = jnp.where(before, past, history[self.slot[k]])
            return history.at[self.slot[k]].set(row)

        return jax.lax.fori_loop(0, self.n, one, history)


class _Carry(NamedTuple):
    """The window loop's state: what the call returns (`_Run`), the nodal states
    and coefficient history, each member's next first step, whether no window
    was solved yet (`fresh`: the first pass only checks eqs 22-24 at the
    starting index) and the children's pasts to restrict (`_Events`)."""

    run: _Run
    y: Float[Array, "C n S"]
    history: Float[Array, "C terms times S"]
    dt: Float[Array, " members"]
    fresh: Bool[Array, ""]
    events: _Events


def _columns(call: _Call, slots: Slots):
    """The members' physical parameters: every law is an affine image of its
    standard one (paper eq 9), or, with dependent inputs, the problem's map
    from its germs (`call.inputs`)."""
    dim = slots.xi.shape[-1]
    xi = slots.xi.reshape(-1, dim)
    if call.inputs is not None:
        return germ_columns(*call.inputs, xi)
    return tuple(call.loc[i] + call.scale[i] * xi[:, i] for i in range(dim))


def _coefficients(slots: Slots, y):
    return jnp.einsum("kjn,kns->kjs", slots.projection, y)


def _judge(call: _Call, slots: Slots, c, i):
    """Eqs 22-24 at `ts[i]`: the verdict, whether a split is due, whether an
    element too narrow to halve asked for one, and whether `max_elements` held
    one back (none at the last output time). Only a pass that checks runs it."""
    n_cap = slots.xi.shape[0]
    width_u = slots.high - slots.low
    volume = jnp.prod(width_u, axis=1)
    split = call.split
    v = verdict(split, call.index, call.order, c, volume, width_u, call.noise)
    active = jnp.arange(n_cap) < slots.count
    fits = v.fits(slots.count, split.max_elements) & active
    candidate = v.candidate & active
    on = i < call.n_times - 1
    narrow = on & jnp.any(candidate[:, None] & v.narrow)
    left = jnp.any(v.dims & ~v.narrow, axis=1)
    held = on & jnp.any(candidate & left & ~fits)
    return v, on & jnp.any(fits), narrow, held


def _divide(call: _Call, i, slots: Slots, y, c, v):
    """The host callback's split at `ts[i]`, children from eqs 25-27."""
    n_cap, n_nodes, _ = slots.xi.shape
    n_terms = slots.projection.shape[1]
    shapes = _Split(
        slots=_shapes(slots),
        rows=jax.ShapeDtypeStruct((n_cap,), jnp.int32),
        parents=jax.ShapeDtypeStruct((n_cap,), jnp.int32),
        values=jax.ShapeDtypeStruct((n_cap, n_nodes, n_terms), y.dtype),
        overflow=jax.ShapeDtypeStruct((), jnp.bool_),
        held=jax.ShapeDtypeStruct((), jnp.bool_),
    )
    args = (i, slots, v.score, v.dims, v.narrow)
    host = functools.partial(_host_split, _shapes(args))
    packed = jax.pure_callback(
        host, _packed(shapes, y.dtype), _pack(args, jnp, y.dtype)
    )
    out = _unpack(shapes, packed)
    kids = jnp.einsum("cnl,cls->cns", out.values, c[out.parents])
    y = y.at[out.rows].set(kids, mode="drop")
    # Each child's coefficients as its parent's restricted to it (eq 27), by
    # slot as `_divide_here` gives them (`rows` past the children: dropped).
    restrict = jnp.einsum("cjn,cnl->cjl", out.slots.projection[out.rows], out.values)
    mask, source, eye = _unrestricted(slots)
    return (
        out.slots,
        y,
        out.overflow,
        out.held,
        (
            mask.at[out.rows].set(call.project, mode="drop"),
            source.at[out.rows].set(out.parents, mode="drop"),
            eye.at[out.rows].set(restrict, mode="drop"),
        ),
    )


def _divide_here(call: _Call, i, slots: Slots, y, c, v):
    """The same split made on the device (`call.tables`)."""
    t = call.ts_pad[i]
    out = device_divide(call.tables, call.index, call.order, t, slots, v, call.split)
    kids = jnp.einsum("cnl,cls->cns", out.values, c[out.source])
    # Only the children's states change (as the callback's `rows`).
    y = jnp.where(out.changed[:, None, None], kids, y)
    new = out.slots._replace(count=out.slots.count.astype(slots.count.dtype))
    # Each child's coefficients as its parent's restricted to it (eq 27).
    restrict = jnp.einsum("cjn,cnl->cjl", out.slots.projection, out.values)
    source = out.source.astype(jnp.int32)
    return (
        new,
        y,
        out.overflow,
        out.held,
        (out.changed & call.project, source, restrict),
    )


def _unrestricted(slots: Slots):
    """No child's past to restrict: a split's restrictions for no slot."""
    n_cap, n_terms = slots.projection.shape[:2]
    eye = jnp.broadcast_to(
        jnp.eye(n_terms, dtype=slots.projection.dtype), (n_cap, n_terms, n_terms)
    )
    return jnp.zeros(n_cap, bool), jnp.zeros(n_cap, jnp.int32), eye


def _split_here(call: _Call, i, slots: Slots, y, c, v, need, held, counts, events):
    """Where a split is due and `inline`: split now (on the device if
    `call.tables`, else by the host callback), recording the new count at `i`
    and the children's pasts to restrict (`events`); `need` stays set only if
    the children did not fit. Otherwise `need` returns to the host."""
    divide = functools.partial(_divide if call.tables is None else _divide_here, call)
    new, y, overflow, held_split, restrict = jax.lax.cond(
        need & call.inline,
        lambda: divide(i, slots, y, c, v),
        lambda: (
            slots,
            y,
            jnp.asarray(False),
            jnp.asarray(False),
            _unrestricted(slots),
        ),
    )
    # The history itself stays out of the loop's splits: a while loop or a
    # branch holding it copies it at every window.
    events = events.record(i, *restrict)
    grown = new.count != slots.count
    counts = counts.at[i].set(jnp.where(grown, new.count, counts[i]))
    need = jnp.where(call.inline, overflow, need)
    return new, y, need, held | held_split, counts, events


def _block(n_cap: int, n_nodes: int) -> int:
    """Elements per stacked solve of a window: a power of two of about
    `_BLOCK_MEMBERS` members, dividing the capacity."""
    block = 1
    while block * 2 * n_nodes <= _BLOCK_MEMBERS and block * 2 <= n_cap:
        block *= 2
    return block


def _solve(call: _Call, carry: _Carry):
    """One window from `ts[i]` for every member (none in the loop's first pass,
    `fresh`): the states at its end, the history with the window's block
    after `ts[i]` written, whether a member failed (then the states stay, and
    the block is written again when the window is solved again), the members'
    `ok` flags, the member-steps and the next first steps.

    The slots are solved in blocks of `_block` elements, one stacked solve each
    (each with its own shared step size), and only the blocks that hold real
    elements: the padding of a capacity costs at most one block. Padding slots
    in a solved block are copies of slot 0, states included. Each block writes
    its elements' part of the history itself: a block of the whole capacity
    would be copied and selected at every window."""
    i, slots, y = carry.run.i, carry.run.slots, carry.y
    n_cap, n_nodes, n_states = y.shape
    window = jax.lax.dynamic_slice(call.ts_pad, (i,), (call.width + 1,))
    # Unless the integrator fixes `dt0`, each window starts with the mean step
    # of the one before (a hundredth of the window in a call's first), not with
    # diffrax's initial-step estimate.
    span = window[-1] - window[0]
    dt = jnp.where(carry.dt > 0, carry.dt, span / 100)
    real = jnp.arange(n_cap) < slots.count
    y0 = jnp.where(real[:, None, None], y, y[:1]).reshape(-1, n_states)
    columns = _columns(call, slots)
    per_block = _block(n_cap, n_nodes)
    size = per_block * n_nodes
    n_blocks = (slots.count * n_nodes + size - 1) // size
    n_blocks = jnp.where(carry.fresh, 0, n_blocks)
    steps = jnp.zeros(y0.shape[0], carry.run.steps.dtype)
    # Each block writes its members' last states, `ok` flags and step counts,
    # and its elements' history block: the unsolved blocks keep `y0`.
    start = (y0, carry.history, jnp.ones(y0.shape[0], bool), steps, steps)

    def one(b, out):
        at = b * size
        cut = functools.partial(
            jax.lax.dynamic_slice_in_dim, start_index=at, slice_size=size
        )
        ys, solved, stats = trajectories(
            call.model,
            call.names,
            tuple(cut(c) for c in columns),
            window,
            call.integrator,
            cut(y0),
            dt0=cut(dt) if call.integrator.dt0 is None else None,
        )
        ok = solved & jnp.all(jnp.isfinite(ys), axis=(1, 2))
        projection = jax.lax.dynamic_slice_in_dim(
            slots.projection, b * per_block, per_block
        )
        nodal = ys.reshape((per_block, n_nodes) + ys.shape[1:])
        block = jnp.einsum("kjn,knws->kjws", projection, nodal[:, :, 1:])
        counts = (
            jnp.broadcast_to(stats[k], (size,)).astype(steps.dtype)
            for k in ("num_steps", "num_accepted_steps")
        )
        last, history, *flags = out
        return (
            jax.lax.dynamic_update_slice_in_dim(last, ys[:, -1], at, axis=0),
            jax.lax.dynamic_update_slice(history, block, (b * per_block, 0, i + 1, 0)),
            *(
                jax.lax.dynamic_update_slice_in_dim(o, p, at, axis=0)
                for o, p in zip(flags, (ok, *counts), strict=True)
            ),
        )

    last, history, ok, per_member, accepted = jax.lax.fori_loop(0, n_blocks, one, start)
    members = jnp.repeat(real, n_nodes)
    failed = jnp.any(~ok & members)
    dt = jnp.where(accepted > 0, span / jnp.maximum(accepted, 1).astype(span.dtype), dt)
    taken = jnp.sum(per_member * members.astype(per_member.dtype))
    taken = jnp.where(failed, 0, taken)
    y = jnp.where(failed | carry.fresh, y, last.reshape(y.shape))
    return y, history, failed, ok, taken, jnp.where(carry.fresh, carry.dt, dt)


def _solve_window(call: _Call, carry: _Carry) -> _Carry:
    """One window from `ts[i]` for every member, committed unless a member
    failed (then `i` and `y` stay as they were, and the window's history is
    written again by the next solve of it); none in the loop's first pass
    (`fresh`)."""
    run, i = carry.run, carry.run.i
    y, history, failed, ok, taken, dt = _solve(call, carry)
    moved = ~failed & ~carry.fresh
    run = run._replace(
        i=jnp.where(moved, jnp.minimum(i + call.width, call.n_times - 1), i),
        failed=failed,
        ok=ok,  # all true in the first pass, as the run starts
        steps=run.steps + taken,
    )
    return carry._replace(run=run, y=y, history=history, dt=dt)


def _check(call: _Call, run: _Run, y, events, fresh):
    """Eqs 22-24 at the end of the window just solved (at the start only if
    `check_first`) and any split there."""
    i, slots, failed = run.i, run.slots, run.failed
    c = _coefficients(slots, y)
    v, need, narrow, held = _judge(call, slots, c, i)
    gate = ~failed & (~fresh | call.check_first)
    need, narrow, held = need & gate, narrow & gate, held & gate
    slots, y, need, held, counts, events = _split_here(
        call, i, slots, y, c, v, need, held, run.counts, events
    )
    run = run._replace(
        slots=slots,
        need=need,
        narrow_at=jnp.where((run.narrow_at < 0) & narrow, i, run.narrow_at),
        count_at=jnp.where((run.count_at < 0) & held, i, run.count_at),
        counts=counts,
        score=v.score,
        dims=v.dims,
        narrow=v.narrow,
    )
    return run, y, events


def _window(call: _Call, carry: _Carry) -> _Carry:
    """The loop's body: one window (none in the first pass, `fresh`), then, if
    `checking`, eqs 22-24 and any split at its end. The split has this one
    place in the program, which compiles it once; a pass that does not check
    (a re-solve) skips it all in one branch, not operation by operation."""
    fresh = carry.fresh
    carry = _solve_window(call, carry)
    # The history stays out of the branch (a branch holding it copies it).
    run, y, events = jax.lax.cond(
        call.checking,
        lambda: _check(call, carry.run, carry.y, carry.events, fresh),
        lambda: (carry.run, carry.y, carry.events),
    )
    return carry._replace(run=run, y=y, events=events, fresh=jnp.asarray(False))


@eqx.filter_jit(donate="all-except-first")
def _advance(fixed, history, y, dt):
    """Integrate from output index `i0` window by window until `stop`, or until
    a window fails (which is then not committed: `i` and the states stay, and
    its history is written again when it is solved again), splitting inside
    if `inline` (all flags are traced: one compilation per capacity serves
    every use).
    `y` `(C, n, S)` are the nodal states at `ts[i0]`, or are replaced by the
    initial states if `from_initial`; `dt` `(C n,)` each member's first step
    (0: a hundredth of the first window). Checks eqs 22-24 at `i0` only if
    `check_first`, and at all only if `checking`. Splits on the device if the
    tables (`fixed[7]`) are not `None`. A call that ends at `stop` leaves
    what the next one needs to go on as if uninterrupted (the children's pasts
    restricted, the members' next first steps)."""
    (model, names, integrator), order, noise, width, slots, ts_pad = fixed[:6]
    i0, stop, check_first, checking, from_initial, inline = fixed[6][:6]
    split, loc, scale, project = fixed[6][6:]
    device, inputs = fixed[7:]
    n_cap, n_nodes, dim = slots.xi.shape
    index = total_degree(dim, order)
    call = _Call(
        model, names, integrator, order, noise, width, ts_pad, stop,
        checking, check_first, inline, split, loc, scale, project, index, device,
        inputs,
    )  # fmt: skip
    start = initial_states(model, names, _columns(call, slots))
    y = jnp.where(from_initial, start.reshape(y.shape), y)
    # The history at `ts[i0]`: the initial coefficients, else as the window that
    # ended there wrote it (a call that goes on leaves the run as if uninterrupted).
    at = (0, 0, i0, 0)
    here = jax.lax.dynamic_slice(history, at, history.shape[:2] + (1,) + y.shape[2:])
    first = _coefficients(slots, y)[:, :, None]
    history = jax.lax.dynamic_update_slice(
        history, jnp.where(from_initial, first, here), at
    )
    none = jnp.asarray(-1)
    run = _Run(
        i=jnp.asarray(i0),
        slots=slots,
        need=jnp.asarray(False),
        failed=jnp.asarray(False),
        ok=jnp.ones(n_cap * n_nodes, dtype=bool),
        score=jnp.zeros(n_cap, history.dtype),
        dims=jnp.zeros((n_cap, dim), bool),
        narrow=jnp.zeros((n_cap, dim), bool),
        steps=jnp.asarray(0),
        narrow_at=none,
        count_at=none,
        counts=jnp.full(call.n_times, -1, dtype=slots.count.dtype),
    )
    events = _Events.empty(n_cap, slots.projection.shape[1], history.dtype)
    carry = _Carry(run, y, history, dt, jnp.asarray(True), events)
    carry = jax.lax.while_loop(
        lambda k: ((k.run.i < stop) | k.fresh) & ~k.run.need & ~k.run.failed,
        lambda k: _window(call, k),
        carry,
    )
    history = carry.events.apply(carry.history)
    return carry.run, history, carry.y, carry.dt


@eqx.filter_jit(donate="all-except-first")
def _place(rows, history, y, new_history, new_y):
    """Write `new_history`, `new_y` into the slots `rows` (out of range: skipped)."""
    history = history.at[rows].set(new_history, mode="drop")
    return history, y.at[rows].set(new_y, mode="drop")


def _pad_rows(x: np.ndarray, capacity: int) -> np.ndarray:
    """`x` with rows beyond its own repeated from row 0, to `capacity` rows."""
    rows = np.zeros(capacity, dtype=int)
    rows[: x.shape[0]] = np.arange(x.shape[0])
    return x[rows]


class _Setup(NamedTuple):
    """What a run sets up from its problem, order, rule and splitting alone
    (`setup`): the output times (also padded by a window, on the device), the
    window, the noise level, eq 9's `loc` and `scale`, the local bases'
    builder (with its tables of families and designs), dependent inputs'
    laws and dependence, the thresholds and the solve's arguments."""

    ts: np.ndarray
    width: int
    ts_pad: Array
    noise: np.ndarray
    loc: np.ndarray
    scale: np.ndarray
    builder: LocalBuilder
    inputs: tuple | None
    criterion: _Criterion
    solve: tuple


# Recent runs' `_Setup`s, by problem (held weakly: a problem that is gone
# drops its entry), order, rule and splitting. A later run of the same problem
# object starts from its setup, as a later call of a compiled function from
# its program.
_SETUPS: dict = {}
_SETUPS_KEPT = 8


def setup(problem: Problem, order: int, rule: ECM | TensorGauss, split) -> _Setup:
    """The `_Setup` of a run, made once per problem object, order, rule and
    splitting (`_SETUPS`)."""
    key = (id(problem), order, type(rule), split)
    hit = _SETUPS.get(key)
    if hit is not None and hit[0]() is problem:
        return hit[1]
    ts = np.asarray(problem.ts)
    width = split.window(ts.shape[0])
    pad = np.full(width, ts[-1])
    # The laws enter the compiled loop only through eq 9's `loc` and `scale`
    # (traced), so that inputs of other families share its compilation. Taken
    # of the laws' host copies: their arithmetic on JAX arrays would compile a
    # program per operation in a new process.
    laws = jax.tree.map(np.asarray, problem.distributions)
    loc, scale = (
        np.asarray([getattr(d, a) for d in laws], float) for a in ("loc", "scale")
    )
    # Dependent inputs enter the loop through the problem's map from its germs
    # (a compilation of their own); independent ones by eq 9 alone.
    inputs = None
    if problem.dependence is not None:
        inputs = (problem.distributions, problem.dependence)
    # Traced, so that other thresholds reuse the compiled loop.
    names = ("theta1", "alpha", "theta2", "min_width", "max_elements")
    out = _Setup(
        ts=ts,
        width=width,
        ts_pad=on_device(np.concatenate([ts, pad]), private=True),
        # An array, so that other tolerances share the loop's compilation.
        noise=np.asarray(10.0 * problem.integrator.atol),
        loc=loc,
        scale=scale,
        builder=LocalBuilder(problem.germs, order, rule),
        inputs=inputs,
        criterion=_Criterion(*(np.asarray(getattr(split, n)) for n in names)),
        solve=traced_values((problem.model, problem.names, problem.integrator)),
    )
    if len(_SETUPS) >= _SETUPS_KEPT:
        _SETUPS.clear()
    gone = lambda _, key=key: _SETUPS.pop(key, None)  # noqa: E731
    _SETUPS[key] = (weakref.ref(problem, gone), out)
    return out


class _Loop:
    """One adaptive run: its fixed inputs and its host bookkeeping."""

    def __init__(
        self, problem: Problem, order: int, rule: ECM | TensorGauss, split, meter
    ):
        self.problem, self.order, self.split = problem, order, split
        made = setup(problem, order, rule, split)
        self.ts, self.width, self.ts_pad = made.ts, made.width, made.ts_pad
        self.noise, self.loc, self.scale = made.noise, made.loc, made.scale
        self.inline = split.restart != "resolve"
        self.project = np.asarray(split.restart == "project")
        self.meter = meter
        self.progress = not isinstance(meter, NoProgressMeter)
        self.dt = None  # the members' next first steps, after each call
        # A problem and its solve's arguments.
        self.solve_of = (problem, made.solve)
        self.chunk = 1  # windows per call of the adaptive pass with a meter
        self.builder, self.inputs = made.builder, made.inputs
        self.criterion = made.criterion
        # The device split's (`prepare`).
        self.tables, self.rows, self.host_axes = None, None, None
        self.warned: set = set()
        self.notes: list | None = None  # warnings held to the end (`_say`)
        self.held = False  # whether `max_elements` held a split back
        self.steps = 0
        # The elements a group may hold (`adaptive`): `max_elements` less the
        # other groups' elements.
        self.budget = split.max_elements
        self.counts: dict = {}  # the group's: output index -> elements from it
        self.split_at: set = set()  # output indices of every split
        self.bar = meter.start("megpc", self.ts[-1] - self.ts[0])

    def prepare(self, low, high) -> None:
        """Tabulate the intervals of the elements that split from the boxes
        `low`, `high`, so that the splits are made on the device, where they
        can be (`restart="deferred"` or `"project"`)."""
        if _DEVICE_SPLIT and self.split.restart != "resolve":
            built = tables(self.builder, low, high, self.split.min_width)
            if built is not None:
                self.tables, self.rows, self.host_axes = built

    def local(self, low, high, node, xi, projection) -> Local:
        """The final elements' `Local`: with the device split's tables, their
        families from the tables' rows `node` and the designs the loop solved
        them with (standard nodes `xi`, `projection`); else built."""
        if self.tables is None:
            return self.builder(low, high)
        host = self.tables._replace(axes=self.host_axes)
        a, b, shift, scale = (
            np.stack(parts, axis=1)
            for parts in zip(*families(host, low, high, node, np), strict=True)
        )
        if self.tables.fixed is not None:
            nodes = np.broadcast_to(np.asarray(self.tables.fixed[0]), xi.shape)
        else:
            nodes = (xi - shift[:, None]) / scale[:, None]
        return Local(a, b, shift, scale, nodes, projection)

    def node(self, low, high) -> np.ndarray:
        """The boxes' rows in the device split's tables (zeros without them)."""
        if self.rows is None:
            return np.zeros(low.shape, np.int32)
        return rows_of(self.rows, low, high)

    def slots(self, low, high, born, capacity: int) -> Slots:
        """Host arrays of the elements `low`, `high` padded to `capacity`."""
        local = self.builder(low, high)
        return Slots(
            low=_pad_rows(low, capacity),
            high=_pad_rows(high, capacity),
            node=_pad_rows(self.node(low, high), capacity),
            born=_pad_rows(born, capacity),
            xi=_pad_rows(local.standard(), capacity),
            projection=_pad_rows(local.projection, capacity),
            count=np.asarray(low.shape[0]),
        )

    def criterion_now(self) -> _Criterion:
        """The thresholds, `max_elements` as the group's budget."""
        dtype = self.criterion.max_elements.dtype
        return self.criterion._replace(max_elements=np.asarray(self.budget, dtype))

    def _call(self, problem, slots, history, y, dt, scalars):
        # The solve's arguments, made once per problem (the vmap fallback's is
        # another).
        if self.solve_of[0] is not problem:
            solve = traced_values((problem.model, problem.names, problem.integrator))
            self.solve_of = (problem, solve)
        fixed = (
            self.solve_of[1],
            self.order,
            self.noise,
            self.width,
            slots,
            self.ts_pad,
            tuple(np.asarray(v) for v in scalars)
            + (self.criterion_now(), self.loc, self.scale, self.project),
            self.tables,
            self.inputs,
        )
        if dt is None:
            dt = np.zeros(y.shape[0] * y.shape[1], self.ts.dtype)
            dt = on_device(dt, private=True)
        run, history, y, self.dt = _advance(fixed, history, y, dt)
        # The slots stay on the device for the next call.
        run = jax.device_get(run._replace(slots=None))._replace(slots=run.slots)
        self.steps += int(run.steps)
        for i in np.flatnonzero(run.counts >= 0):
            self.counts[int(i)] = int(run.counts[i])
            self.split_at.add(int(i))
        self._warn(run)
        return run, history, y

    def run(self, slots, history, y, i0, stop, *, check_first, checking, dt=None):
        """`_advance` from `ts[i0]` (from the initial states if `i0` is 0; first
        steps `dt`, by default a hundredth of the first window; `self.dt` holds
        the next ones), with `solve_ensemble`'s fallback: a failed stacked window
        is solved again member by member, and on success the run goes on in
        that layout."""
        inline = self.inline and checking
        scalars = (i0, stop, check_first, checking, i0 == 0, inline)
        run, history, y = self._call(self.problem, slots, history, y, dt, scalars)
        if not run.failed:
            return run, history, y
        if self.problem.integrator.layout != "stacked":
            self._raise(self.problem, run)
        vmap = dataclasses.replace(self.problem.integrator, layout="vmap")
        problem = eqx.tree_at(lambda p: p.integrator, self.problem, vmap)
        # The failed window was not committed: it starts again where it failed.
        scalars = (int(run.i), stop, False, checking, False, inline)
        run, history, y = self._call(problem, run.slots, history, y, None, scalars)
        if run.failed:
            self._raise(problem, run)
        self._say(STACKED_FAILED)
        self.problem = problem
        return run, history, y

    def stop(self, i: int) -> int:
        """Where the adaptive pass from `ts[i]` stops: at the end, or with a meter
        after `self.chunk` windows (it then goes on from there as if
        uninterrupted: the same program and results)."""
        end = self.ts.shape[0] - 1
        return min(i + self.chunk * self.width, end) if self.progress else end

    def report(self, i: int, count: int, started: float) -> None:
        """The meter's update after a call of the adaptive pass that `started`:
        the time every element has reached and the element count; the next
        call's windows, for about `_REPORT_EVERY` seconds a call."""
        if not self.progress:
            return
        t = self.ts[i]
        text = f"t = {t:.4g}, {count} elements"
        self.meter.update(self.bar, t - self.ts[0], text)
        fast = time.perf_counter() - started < _REPORT_EVERY
        self.chunk = self.chunk * 2 if fast else max(1, self.chunk // 2)

    def _say(self, message: str) -> None:
        """A `RuntimeWarning` now, or at the end of the run (`notes`, where its
        groups run from several threads)."""
        if self.notes is None:
            warnings.warn(message, RuntimeWarning, stacklevel=6)
        else:
            self.notes.append(message)

    def _warn(self, run: _Run) -> None:
        if run.narrow_at >= 0 and "width" not in self.warned:
            self.warned.add("width")
            self._say(
                f"megpc: an element reached the smallest width min_width="
                f"{self.split.min_width:g} at t = {self.ts[int(run.narrow_at)]:.6g}; "
                f"it is not split further along that dimension"
            )
        if run.count_at >= 0:
            self.warn_held(int(run.count_at))

    def warn_held(self, i: int) -> None:
        self.held = True
        if "count" not in self.warned:
            self.warned.add("count")
            self._say(
                f"megpc: reached max_elements={self.split.max_elements} at t = "
                f"{self.ts[i]:.6g}; further splits are skipped"
            )

    def _raise(self, problem, run: _Run):
        """`SolveError` naming the failed window's nodes, as `solve_ensemble`."""
        slots = run.slots
        n_cap, n_nodes, dim = slots.xi.shape
        members = np.repeat(np.arange(n_cap) < int(slots.count), n_nodes)
        ok = np.asarray(run.ok) | ~members
        i = int(run.i)
        j = min(i + self.width, self.ts.shape[0] - 1)
        span = f"window t = {self.ts[i]:.6g} to {self.ts[j]:.6g}"
        labels = [
            f"element {k} node {m} ({span})"
            for k in range(n_cap)
            for m in range(n_nodes)
        ]
        columns = problem.from_standard_columns(np.asarray(slots.xi).reshape(-1, dim))
        check_solved(problem, columns, ok, None, labels=labels)

    def plan(self, score, dims, narrow, count: int) -> tuple[dict, bool]:
        """Eqs 22-24, largest score first: the dimensions to halve per element,
        within `min_width` and `max_elements`, and whether `max_elements` held
        one back."""
        plan, held = {}, False
        for k in np.argsort(-score[:count], kind="stable"):
            if not score[k] > self.split.theta1:
                break
            left = dims[k] & ~narrow[k]
            if not left.any():
                continue
            extra = 2 ** int(left.sum()) - 1
            if count + extra > self.budget:
                held = True
                continue
            count += extra
            plan[int(k)] = left
        return plan, held

    def divide(self, i: int, slots: Slots, score, dims, narrow):
        """Split the slots' elements by `plan` at `ts[i]`: the new boxes and birth
        times (the first child in its parent's slot, the others appended), the
        children's slots and parents, and whether `max_elements` held a split
        back."""
        count = int(slots.count)
        low, high = np.array(slots.low[:count]), np.array(slots.high[:count])
        born = np.array(slots.born[:count])
        plan, held = self.plan(score, dims, narrow, count)
        rows, parents, los, his = [], [], [low], [high]
        end = count
        for k, halve in plan.items():
            lo, hi = children(low[k], high[k], halve)
            low[k], high[k] = lo[0], hi[0]
            rows += [k] + list(range(end, end + lo.shape[0] - 1))
            parents += [k] * lo.shape[0]
            los.append(lo[1:])
            his.append(hi[1:])
            end += lo.shape[0] - 1
        low, high = np.concatenate(los), np.concatenate(his)
        born = np.concatenate([born, np.zeros(end - count)])
        rows, parents = np.asarray(rows, dtype=int), np.asarray(parents, dtype=int)
        born[rows] = self.ts[i]
        return low, high, born, rows, parents, held

    def split_in_place(self, i, slots, score, dims, narrow) -> _Split:
        """The host callback of `_advance`: split, and the parents' bases at the
        children's nodes (eqs 25-27)."""
        i = int(i)
        slots, score, dims, narrow = jax.tree.map(
            np.asarray, (slots, score, dims, narrow)
        )
        n_cap, n_nodes, _ = slots.xi.shape
        n_terms = self.builder.index.shape[0]
        low, high, born, rows, parents, held = self.divide(
            i, slots, score, dims, narrow
        )
        unchanged = _Split(
            slots=slots,
            rows=np.full(n_cap, n_cap, dtype=np.int32),
            parents=np.zeros(n_cap, dtype=np.int32),
            values=np.zeros((n_cap, n_nodes, n_terms), dtype=slots.xi.dtype),
            overflow=np.asarray(low.shape[0] > n_cap),
            held=np.asarray(held),
        )
        if low.shape[0] > n_cap or rows.shape[0] == 0:
            return unchanged
        old = self.builder(slots.low[parents], slots.high[parents])
        kids = self.builder(low[rows], high[rows])
        # Only the children's slots change (the padding copies slot 0).
        fill = np.zeros(n_cap, dtype=bool)
        fill[rows] = True
        fill[low.shape[0] :] = 0 in rows
        source = np.zeros(n_cap, dtype=int)
        source[rows] = np.arange(rows.shape[0])
        changed = {
            "low": low[rows],
            "high": high[rows],
            "node": self.node(low[rows], high[rows]),
            "born": born[rows],
            "xi": kids.standard(),
            "projection": kids.projection,
        }
        pick = np.where(np.arange(n_cap) < low.shape[0], source, source[0])[fill]
        new = {}
        for name, kid in changed.items():
            x = np.array(getattr(slots, name))
            x[fill] = kid[pick]
            new[name] = x
        new = Slots(**new, count=np.asarray(low.shape[0], slots.count.dtype))
        values = self.parent_values(old, kids)
        out_rows = np.full(n_cap, n_cap, dtype=np.int32)
        out_rows[: rows.shape[0]] = rows
        out_parents = np.zeros(n_cap, dtype=np.int32)
        out_parents[: rows.shape[0]] = parents
        out_values = np.zeros_like(unchanged.values)
        out_values[: rows.shape[0]] = values
        return _Split(new, out_rows, out_parents, out_values, unchanged.overflow, held)

    def parent_values(self, parents: Local, local: Local) -> np.ndarray:
        """`(children, n, terms)`: each parent's basis at its child's nodes."""
        z = (local.standard() - parents.shift[:, None]) / parents.scale[:, None]
        dims = range(z.shape[-1])
        recurrences = [(parents.a[:, i, None], parents.b[:, i, None]) for i in dims]
        return tensor_values(recurrences, z, self.order, self.builder.index)


class _Group(NamedTuple):
    """Elements advanced together by one compiled call, in slots of one capacity:
    their slots, coefficient history and nodal states (on the device), the
    output index they have reached, whether eqs 22-24 are due there
    (`check_first`), the members' next first steps (`None`: a hundredth of the
    window), the element count from each output index on, from the group's
    first (`counts`), and its place among the halvings that made it (`path`:
    0 for a first half, 1 for a second, one a halving)."""

    slots: Slots
    history: Float[Array, "C terms times S"]
    y: Float[Array, "C n S"]
    i: int
    check_first: bool
    dt: Float[Array, " members"] | None
    counts: dict
    path: tuple = ()


def adaptive(
    problem: Problem,
    order: int,
    rule: ECM | TensorGauss,
    elements,
    split: AdaptiveSplitting,
    meter,
):
    """Integrate window by window, splitting elements between windows.

    Elements evolve independently (eqs 22-24 are local to each), so when a
    split's children do not fit the slots' capacity (`restart="deferred"` or
    `"project"`), the elements are halved into two groups of the same capacity,
    each advanced on its own from that output time by the same compiled loop
    (a larger capacity would be a new compilation); only a single element that
    cannot fit grows the capacity. `max_elements` is shared: a group may hold
    what the others do not.

    Returns the final elements' boxes, birth times and local data, their
    coefficient histories `(elements, terms, times, states)`, the active count
    per output time, the split times and the member-steps taken.

    Groups run from several threads at once where they may (`_Threads`). A
    run in which `max_elements` held a split back is then run again one group
    after the other, whose order decides which group the last elements go
    to; in any other the groups never wait for one another's elements, and
    the result is the same bits either way.
    """
    out = _adaptive(problem, order, rule, elements, split, meter, _THREADS)
    if out is None:
        out = _adaptive(problem, order, rule, elements, split, meter, False)
    return out


def _adaptive(problem, order, rule, elements, split, meter, threaded: bool):
    """`adaptive`, its groups from threads if `threaded`; `None` if they ran
    from threads and `max_elements` held a split back."""
    loop = _Loop(problem, order, rule, split, meter)
    ts = loop.ts
    n_times = ts.shape[0]
    low = np.stack([e.low for e in elements])
    high = np.stack([e.high for e in elements])
    cap = _capacity(low.shape[0])
    loop.prepare(low, high)
    slots = loop.slots(low, high, np.full(low.shape[0], ts[0]), cap)
    n_nodes, n_terms = slots.xi.shape[1], slots.projection.shape[1]
    n_states = state_shape(problem.model)[-1]
    shape = (n_terms, n_times + loop.width, n_states)
    history, y = _zeros((cap,) + shape, (cap, n_nodes, n_states))
    pending = [_Group(slots, history, y, 0, True, None, {0: low.shape[0]})]
    done: list[_Group] = []
    spans: list[tuple[dict, int]] = []  # each group's counts, to where it ended
    _ACTIVE[:] = [loop]
    threads = _Threads(loop, threaded)
    if threads.on:
        loop.notes = []
    try:
        while pending:
            batch, total = threads.batch(pending, done, split.max_elements)

            def advance(view, group, total=total, pending=pending):
                others = total - int(group.slots.count)
                view.budget = split.max_elements - others
                view.counts = group.counts
                return _advance_group(view, group, others, pending)

            for group, halves in threads.map(advance, batch):
                if halves:
                    spans.append((group.counts, group.i))
                    pending += halves[::-1]
                else:
                    spans.append((group.counts, n_times))
                    done.append(group)
        # The order one group at a time gives (first halves first).
        done.sort(key=lambda g: g.path)
        if split.restart == "deferred":
            # Every element's history is written again from the first output time.
            done = threads.map(_resolve_all, _regroup(done))
    finally:
        threads.close()
        loop.meter.close(loop.bar)
        _ACTIVE.clear()
    if threads.used and loop.held:
        return None
    for message in loop.notes or ():
        warnings.warn(message, RuntimeWarning, stacklevel=4)
    real = [_real(g.slots) for g in done]
    low, high, node, born, xi, projection = (
        np.concatenate(parts) for parts in zip(*real, strict=True)
    )
    # On the host: an eager slice or concatenation compiles for every shape.
    # Into aligned memory, which the device then takes without a copy.
    history = [np.asarray(g.history)[: int(g.slots.count), :, :n_times] for g in done]
    shape = (sum(h.shape[0] for h in history),) + history[0].shape[1:]
    out = aligned_empty(shape, history[0].dtype)
    history = on_device(np.concatenate(history, out=out), private=True)
    n_active = np.zeros(n_times, dtype=int)
    for counts, end in spans:
        active = np.zeros(n_times, dtype=int)
        for i, count in sorted(counts.items()):
            active[i:end] = count
        n_active += active
    split_times = ts[sorted(loop.split_at)]
    local = loop.local(low, high, node, xi, projection)
    return low, high, born, local, history, n_active, split_times, loop.steps


class _Threads:
    """The groups of a run advanced at once, from as many threads as the
    process has cores: XLA runs each compiled call on one core, and runs calls
    from several threads at the same time. Only where nothing they share can
    differ from one group after the other: splits made on the device (no host
    callback), no progress meter, one CPU device, this thread's JAX settings
    those of the process, and `max_elements` out of reach of what the groups
    can add (each at most its free slots; a run that reaches it later is made
    again, `adaptive`). Each group then runs on its own
    copy of the `_Loop` (its per-call state), and the copies' member-steps and
    any switch to the member-by-member layout come back to the run's."""

    def __init__(self, loop: _Loop, threaded: bool):
        self.loop = loop
        self.pool = None
        self.used = False  # whether groups ran at once
        self.on = (
            threaded and loop.inline and loop.tables is not None and not loop.progress
        )

    def batch(self, pending: list, done: list, max_elements: int):
        """The groups to advance now (every pending one where they may run at
        once, else the next) and the run's element count."""
        counts = [int(g.slots.count) for g in pending]
        free = sum(g.y.shape[0] for g in pending) - sum(counts)
        total = sum(counts) + sum(int(g.slots.count) for g in done)
        # (A group of one element may grow its capacity: it runs alone.)
        fits = min(counts, default=0) > 1 and total + free <= max_elements
        if len(pending) > 1 and fits and self._started():
            self.used = True
            return [pending.pop() for _ in range(len(pending))], total
        return [pending.pop()], total

    def _started(self) -> bool:
        if self.on and self.pool is None:
            self.pool = thread_pool(cores())
            self.on = self.pool is not None
        return self.on

    def map(self, fn, items: list) -> list:
        """`fn(loop, item)` of each item, in order: at once on copies of the
        loop where there are several, else on the loop itself."""
        if len(items) < 2 or not self._started():
            return [fn(self.loop, item) for item in items]
        self.used = True
        loop, steps = self.loop, self.loop.steps
        views = [copy.copy(loop) for _ in items]
        # Every item finishes before the first error is raised (the pool is
        # the process's, and outlives the run).
        pairs = zip(views, items, strict=True)
        futures = [self.pool.submit(fn, view, item) for view, item in pairs]
        concurrent.futures.wait(futures)
        out = [future.result() for future in futures]
        for view in views:
            loop.steps += view.steps - steps
            loop.held |= view.held
            if view.problem is not loop.problem:  # fell back to `vmap`
                loop.problem = view.problem
        return out

    def close(self) -> None:
        self.pool = None  # the process's (`thread_pool`): left running


def _advance_group(loop: _Loop, group: _Group, others: int, pending: list):
    """Run `group` to the last output time, or until its children do not fit
    (then it returns its two halves, each to go on from there)."""
    n_times = loop.ts.shape[0]
    slots, history, y = group.slots, group.history, group.y
    i, check_first, dt = group.i, group.check_first, group.dt
    while True:
        started = time.perf_counter()
        run, history, y = loop.run(
            slots,
            history,
            y,
            i,
            loop.stop(i),
            check_first=check_first,
            checking=True,
            dt=dt,
        )
        i, slots = int(run.i), run.slots
        reached = min([i] + [g.i for g in pending])
        loop.report(reached, int(slots.count) + others, started)
        group = group._replace(slots=slots, history=history, y=y, i=i)
        if not run.need:
            if i < n_times - 1:  # the meter's stop
                check_first, dt = False, loop.dt
                continue
            return group, None
        dt = None
        if loop.inline:
            if int(slots.count) > 1:
                return group, _halve(group)
            # One element whose children do not fit: grow, then split again.
            cap = y.shape[0] * _GROWTH
            history, y, *rows = _padded(cap, history, y, *slots[:-1])
            slots = Slots(*rows, count=slots.count)
            check_first = True
            continue
        low, high, born, rows, _, held = loop.divide(
            i, jax.device_get(slots), run.score, run.dims, run.narrow
        )
        if held:
            loop.warn_held(i)
        check_first = False
        if rows.shape[0] == 0:
            continue
        loop.counts[i] = low.shape[0]
        loop.split_at.add(i)
        cap = max(y.shape[0], _capacity(low.shape[0]))
        history, y = _grow(history, y, cap)
        slots = loop.slots(low, high, born, cap)
        history, y = _resolve(loop, low[rows], high[rows], rows, i, history, y)


def _halve(group: _Group) -> list[_Group]:
    """`group`'s elements as two groups of the same capacity, from its output
    index on, where eqs 22-24 are checked again. The first half's elements
    keep their rows, so it keeps the history and states as they are (the other
    half's rows there become padding: their history is never returned, and a
    solve replaces their states by slot 0's); the second half's rows are
    copied on the device (`_rows`)."""
    count, cap = int(group.slots.count), group.y.shape[0]
    parts = np.array_split(np.arange(count), 2)
    rows = [np.pad(p, (0, cap - p.shape[0]), constant_values=p[0]) for p in parts]
    slots = jax.device_get(group.slots)
    arrays = [(group.history, group.y), _rows(rows[1], group.history, group.y)]
    halves = []
    for k, (part, r, (history, y)) in enumerate(zip(parts, rows, arrays, strict=True)):
        fields = (np.asarray(x)[r] for x in slots[:-1])
        new = Slots(*fields, count=np.asarray(part.shape[0]))
        counts = {group.i: part.shape[0]}
        path = group.path + (k,)
        halves.append(_Group(new, history, y, group.i, True, None, counts, path))
    return halves


def _regroup(groups: list[_Group]) -> list[_Group]:
    """The final elements of `groups` packed into as few groups of the first
    capacity as hold them (one group stays as it is), for the deferred
    re-solve from the first output time."""
    if len(groups) == 1:
        return groups
    cap = groups[0].y.shape[0]
    host = [jax.device_get(g.slots) for g in groups]
    rows = [
        np.concatenate([np.asarray(getattr(s, name))[: int(s.count)] for s in host])
        for name in Slots._fields[:-1]
    ]
    n = rows[0].shape[0]
    packed = []
    for start in range(0, n, cap):
        take = [x[start : start + cap] for x in rows]
        count = take[0].shape[0]
        slots = Slots(*(_pad_rows(x, cap) for x in take), count=np.asarray(count))
        history, y = _zeros(
            (cap,) + groups[0].history.shape[1:], (cap,) + groups[0].y.shape[1:]
        )
        packed.append(_Group(slots, history, y, 0, False, None, {}))
    return packed


def _resolve_all(loop: _Loop, group: _Group) -> _Group:
    """`restart="deferred"`: the group's elements solved again from the first
    output time, by the same compiled loop without checks."""
    n_times = loop.ts.shape[0]
    _, history, y = loop.run(
        group.slots,
        group.history,
        group.y,
        0,
        n_times - 1,
        check_first=False,
        checking=False,
    )
    return group._replace(history=history, y=y)


def _real(slots: Slots):
    """The real elements' slots but their count, on the host."""
    slots = jax.device_get(slots)
    count = int(slots.count)
    return tuple(np.asarray(x)[:count] for x in slots[:-1])


@jax.jit
def _rows(rows, *arrays):
    """`arrays`' rows `rows`, copied on the device (a small program per shape).
    Copied on the host, they would share numpy's memory, which a call cannot
    take over: `_advance` would copy the history it is donated."""
    return tuple(x[rows] for x in arrays)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _zeros(history_shape: tuple[int, ...], y_shape: tuple[int, ...]):
    """An empty history and states, made on the device (a small program per
    shape). Made on the host, they would share numpy's memory, which a call
    cannot take over: `_advance` would copy the history it is donated."""
    return jnp.zeros(history_shape), jnp.zeros(y_shape)


def _grow(history, y, capacity: int):
    """The device arrays padded to `capacity` slots with copies of slot 0."""
    if capacity <= y.shape[0]:
        return history, y
    return _padded(capacity, history, y)


@eqx.filter_jit(donate="all-except-first")
def _padded(capacity: int, *arrays):
    index = jnp.arange(capacity)
    rows = jnp.where(index < arrays[0].shape[0], index, 0)
    return tuple(x[rows] for x in arrays)


def _resolve(loop: _Loop, low, high, rows, i: int, history, y):
    """`restart="resolve"`: the children `low`, `high` (in slots `rows`) solved
    from the first output time to `ts[i]`, written into `history` and `y`."""
    n_new = rows.shape[0]
    cap = _capacity(n_new)
    slots = loop.slots(low, high, np.zeros(n_new), cap)
    fresh_history, fresh_y = _zeros((cap,) + history.shape[1:], (cap,) + y.shape[1:])
    _, fresh_history, fresh_y = loop.run(
        slots, fresh_history, fresh_y, 0, i, check_first=False, checking=False
    )
    target = np.full(cap, history.shape[0])  # padding rows: out of range, dropped
    target[:n_new] = rows
    return _place(target, history, y, fresh_history, fresh_y)
