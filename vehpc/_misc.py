"""The one copy of the checks and small helpers that several modules share."""

import concurrent.futures
import contextlib
import dataclasses
import operator
import os
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike


def is_traced(x) -> bool:
    """Whether `x` is a JAX tracer (inside `jax.jit`, `jax.grad`, `jax.vmap`)."""
    return isinstance(x, jax.core.Tracer)


def check_int(name: str, value, minimum: int) -> int:
    """`value` as an int, or a `TypeError` (not an integer; bools are refused)
    or `ValueError` (below `minimum`) naming the argument `name`."""
    if isinstance(value, bool):
        raise TypeError(f"`{name}` must be an integer, got {value!r}")
    try:
        value = operator.index(value)
    except TypeError:
        raise TypeError(f"`{name}` must be an integer, got {value!r}") from None
    if value < minimum:
        raise ValueError(f"`{name}` must be >= {minimum}, got {value}")
    return value


def check_index(name: str, value, size: int) -> int:
    """`value` as an index into `size` things, or a `ValueError` naming the
    argument `name` (an int in `[0, size)`)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"`{name}` must be an int in [0, {size}), got {value!r}")
    if not 0 <= value < size:
        raise ValueError(f"`{name}` must be an int in [0, {size}), got {value!r}")
    return int(value)


def check_value(condition_fn, value, message: str):
    """`value`, after a `ValueError(message)` if it is concrete and not finite
    or fails `condition_fn`. A traced `value` gets the same check staged with
    `eqx.error_if`, which raises when the computation runs, so no check is
    skipped under `jax.jit`, `jax.grad` or `jax.vmap`."""
    if not is_traced(value):
        v = np.asarray(value)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{message}; got a non-finite value {v!r}")
        if not np.all(condition_fn(v)):
            raise ValueError(f"{message}; got {v!r}")
        return value
    bad = ~jnp.isfinite(value) | ~jnp.asarray(condition_fn(value), dtype=bool)
    return eqx.error_if(value, bad, f"vehpc: {message} (a traced value)")


def require_concrete(name: str, value, owner: str) -> None:
    """A `TypeError` if `value` (the argument `name` of `owner`) is traced:
    for what is computed on the host."""
    if is_traced(value):
        raise TypeError(f"`{name}` of {owner} must be concrete, not traced")


def instance_of(value, base: type, shorthands: dict, name: str, example: str):
    """`value` if it is a `base`, else the default-configured instance its
    string shorthand (a key of `shorthands`) names.

    **Raises:** `ValueError` for an unknown string, `TypeError` for anything else
    that is not a `base`; both name the argument `name` and an `example` of a
    `base`.
    """
    if isinstance(value, base):
        return value
    names = tuple(shorthands)
    kind = f"vehpc.{base.__name__}"
    if isinstance(value, str):
        if value not in shorthands:
            raise ValueError(
                f"`{name}` must be one of {names} or a {kind} such as {example}, "
                f"got {value!r}"
            )
        return shorthands[value]()
    hint = (
        f"; use an instance, {value.__name__}()"
        if isinstance(value, type) and issubclass(value, base)
        else ""
    )
    raise TypeError(
        f"`{name}` must be a {kind} such as {example}, or one of the strings "
        f"{names}, got {value!r}{hint}"
    )


def check_field(node, part: str, label: str, where: str, static_why: str) -> None:
    """A `ValueError` starting with `label` if `node` (called `where`) has no
    dataclass field `part`, or if that field is static, in which case the
    message ends with "so it " and `static_why`. A `node` that is not an
    `eqx.Module` has no fields."""
    fields = (
        {f.name: f for f in dataclasses.fields(node)}
        if isinstance(node, eqx.Module)
        else {}
    )
    if part not in fields:
        raise ValueError(
            f"{label}: {where!r} has no field {part!r}; "
            f"available fields: {sorted(fields)}"
        )
    if fields[part].metadata.get("static", False):
        raise ValueError(
            f"{label}: field {part!r} of {where!r} is static (part of the compiled "
            f"structure), so it {static_why}"
        )


def check_scalar_field(node, label: str) -> None:
    """A `ValueError` starting with `label` if `node`, the value a field name
    reached, is a module or not a scalar."""
    # np.shape, not jnp.shape: the latter warns (and will fail) on a Module.
    if isinstance(node, eqx.Module) or np.ndim(node) != 0:
        shape = "" if isinstance(node, eqx.Module) else f" with shape {np.shape(node)}"
        raise ValueError(
            f"{label} must name a scalar field, got {type(node).__name__}{shape}"
        )


# The alignment at which JAX's CPU transfer of a host array takes the array's
# own memory instead of copying it (`on_device`).
_CPU_ALIGNMENT = 64


def aligned_empty(shape: tuple[int, ...], dtype) -> np.ndarray:
    """An uninitialised host array whose data starts at a multiple of 64 bytes,
    which `on_device(x, private=True)` hands to the CPU device without a copy
    (the device array then holds the host array)."""
    dtype = np.dtype(dtype)
    size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    raw = np.empty(size + _CPU_ALIGNMENT, np.uint8)
    start = -raw.ctypes.data % _CPU_ALIGNMENT
    return raw[start : start + size].view(dtype).reshape(shape)


def on_device(x: ArrayLike, dtype=None, *, private: bool = False) -> Array:
    """`x` as a JAX array (of `dtype` if given, canonicalised: float64 becomes
    float32 with x64 off). A host value (numpy array, Python or numpy number) is
    copied once and transferred with `jax.device_put`, which compiles nothing;
    `jnp.asarray` of a host value compiles a small program for every new shape.
    JAX arrays and tracers are converted with `jnp.asarray`.

    The result never shares the caller's memory, so changing `x` afterwards
    changes nothing: on the CPU, JAX's transfer of a numpy array aligned to 64
    bytes shares its buffer even with `may_alias=False` (jax-ml/jax#37830), so
    `x` is copied on the host and the transfer may share the copy. `private`:
    `x` is a new host array that its caller holds nowhere else (no copy)."""
    if isinstance(x, (jax.Array, jax.core.Tracer)):
        return jnp.asarray(x, dtype=dtype)
    host = np.asarray(x, dtype=dtype)
    canonical = jax.dtypes.canonicalize_dtype(host.dtype)
    host = host.astype(canonical, copy=not private)
    return jax.device_put(host, may_alias=True)


def floats_to_arrays(tree, host: bool = False):
    """`tree` with its Python floats as 0-d arrays of the default float dtype
    (numpy's float64 if `host`: a compiled call converts it as it takes its
    argument, which costs less than a copy to the device).
    `eqx.filter_jit` compiles a Python float into the program, so models that
    differ only in one (`c=600.0`, then `c=601.0`) would compile once each; as
    arrays they share one program (`_problem.traced_values`)."""

    def array(x):
        # A Python float's array is new: no second copy for the transfer.
        return (
            np.asarray(x, dtype=np.float64)
            if host
            else on_device(x, float, private=True)
        )

    return jax.tree.map(lambda x: array(x) if isinstance(x, float) else x, tree)


def leading(x: Array, n: int) -> Array:
    """The first `n` rows of `x`: sliced on the host when `x` is concrete (an
    eager slice of a device array compiles a program for every shape)."""
    if is_traced(x):
        return x[:n]
    return x if x.shape[0] == n else on_device(np.asarray(x)[:n])


def real_array(x: ArrayLike) -> Array:
    """`x` as a JAX array, an integer or boolean array converted to the default
    float dtype: what arithmetic with the float parameters promotes it to,
    written out so that `jax_numpy_dtype_promotion="strict"` accepts it too.
    Floating and complex arrays, and weakly typed values (Python scalars, which
    strict promotion accepts), are returned as they are."""
    if isinstance(x, (np.ndarray, np.generic)):
        x = on_device(x)
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.inexact) or x.weak_type:
        return x
    return x.astype(float)


@contextlib.contextmanager
def swapped(owner, lock, **values):
    """`owner`'s attributes `values` (another library's, replaced while vehpc
    traces) set for the block and restored after it, under `lock`, so that
    threads tracing at once take turns."""
    with lock:
        saved = {name: getattr(owner, name) for name in values}
        for name, value in values.items():
            setattr(owner, name, value)
        try:
            yield
        finally:
            for name, value in saved.items():
                setattr(owner, name, value)


def cores() -> int:
    """The CPU cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _jax_context():
    """JAX's configuration that selects a compiled program (x64, the default
    device, ...), this thread's overrides included. Where JAX does not expose
    it, a new object, which another thread's never equals."""
    try:
        from jax._src.config import trace_context
    except ImportError:  # pragma: no cover - another layout
        return object()
    return trace_context()


# The pools of `thread_pool`, by worker count: made once, their threads idle
# between calls (a call's own pool paid for starting and joining its threads).
_POOLS: dict = {}
_POOLS_LOCK = threading.Lock()
if hasattr(os, "register_at_fork"):
    # A forked child has none of its parent's threads.
    os.register_at_fork(after_in_child=_POOLS.clear)


def thread_pool(workers: int):
    """A pool of `workers` threads for compiled calls to run at once (XLA's
    CPU backend runs each call on one core, and calls from several threads at
    the same time), or `None` where threads would not help or would run other
    programs: fewer than two workers, an accelerator or several CPU devices,
    or a calling thread with JAX settings of its own (`with
    jax.enable_x64(False):`, a default device), which other threads do not
    see. The pool is the process's for that many workers, shared by every
    later call (and caller): not to be shut down."""
    if workers < 2 or jax.default_backend() != "cpu" or jax.local_device_count() > 1:
        return None
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = concurrent.futures.ThreadPoolExecutor(
                workers, thread_name_prefix=f"vehpc-{workers}"
            )
            _POOLS[workers] = pool
    if pool.submit(_jax_context).result() != _jax_context():
        return None
    return pool
