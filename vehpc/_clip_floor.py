"""diffrax's clip floor, `t1` less 100 ULPs, in a few operations.

Every `diffeqsolve` computes, once, the time past which a step is rounded to
`t1` (`t1_clip_floor`) by 100 successive calls of
`equinox.internal.prevbefore`. With a traced `t1`, as in all of vehpc's solves,
those are about 1400 scalar operations in the compiled program, which XLA keeps
and compiles (what that costs: `benchmarks/README.md`, `bench_compile.py`).

While vehpc traces a solve (`short_clip_floor`), `prevbefore` is replaced by
one that recognises such a chain: its `k`-th call returns the `k`-th
predecessor of the chain's first value, computed from that value
(`predecessors`), so that no link uses the one before and XLA drops all but
the last. The values are the same bits as equinox's: for finite values away
from zero and from overflow a predecessor is one integer step of the bit
pattern; elsewhere (zero, subnormals, infinities, NaN) equinox's own calls run
in a loop.
"""

import contextlib
import threading

import jax
import jax.numpy as jnp

from ._misc import swapped

try:
    import equinox.internal as _eqxi

    _PREVBEFORE = _eqxi.prevbefore
except (ImportError, AttributeError):  # pragma: no cover - another layout
    _eqxi = _PREVBEFORE = None


@jax.custom_jvp
@jax.jit
def predecessors(x, n):
    """`n` (a traced integer) successive `equinox.internal.prevbefore` of the
    floats `x`: the same bits, and the same identity derivative."""
    dtype = x.dtype
    fi = jnp.finfo(dtype)
    bits = jnp.dtype(f"int{8 * dtype.itemsize}")
    b = jax.lax.bitcast_convert_type(x, bits)
    steps = n.astype(bits)
    # A positive float's predecessor has its bit pattern less one, a negative
    # float's (of larger magnitude) its pattern plus one, across binades, as
    # long as neither a subnormal nor an infinity is reached.
    stepped = jax.lax.bitcast_convert_type(
        jnp.where(x > 0, b - steps, b + steps), dtype
    )
    size = jnp.abs(x)
    low = jnp.asarray(fi.tiny * 2.0 ** (fi.nmant + 8), dtype)
    high = jnp.asarray(fi.max / 2, dtype)
    return jax.lax.cond(
        jnp.all((size >= low) & (size <= high)),
        lambda: stepped,
        lambda: jax.lax.fori_loop(0, n, lambda _, v: _PREVBEFORE(v), x),
    )


@predecessors.defjvp
def _predecessors_jvp(primals, tangents):
    x, n = primals
    return predecessors(x, n), tangents[0]


def _chained():
    """A `prevbefore` whose call on one of its own outputs, the `k`-th of a
    chain, computes the `k` predecessors from the chain's first value."""
    links = {}  # id(output) -> (output, the chain's first value, its length)

    def prevbefore(x):
        if not isinstance(x, jax.Array):
            x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            return _PREVBEFORE(x)
        link = links.get(id(x))
        first, n = (x, 0) if link is None or link[0] is not x else link[1:]
        y = predecessors(first, jnp.asarray(n + 1, jnp.int32))
        links[id(y)] = (y, first, n + 1)
        return y

    return prevbefore


# Held while `equinox.internal.prevbefore` is replaced, so that threads tracing
# solves at once replace and restore it one at a time.
_LOCK = threading.RLock()


@contextlib.contextmanager
def short_clip_floor():
    """While tracing `diffeqsolve`: `equinox.internal.prevbefore` computes a
    chain of calls from its first value (see the module's docstring). The
    values are equinox's, so a trace made here may serve a call made
    elsewhere, and the reverse."""
    if _eqxi is None:  # pragma: no cover - another layout
        yield
        return
    with swapped(_eqxi, _LOCK, prevbefore=_chained()):
        yield
