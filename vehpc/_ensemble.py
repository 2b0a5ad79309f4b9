"""The one ensemble solve: a batch of parameter sets through `diffeqsolve`.

Monte Carlo samples, collocation nodes and the nodes of every MEgPC element
all go through `solve_ensemble`. The batch is integrated under `jit`
either as one stacked ODE (default) or by `vmap` of `diffeqsolve`; see
`Integrator.layout`.
"""

import dataclasses
import functools
import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, PyTree

from ._cache import checks_as_nan
from ._clip_floor import short_clip_floor
from ._misc import is_traced, on_device, real_array
from ._model import AbstractHostModel, substitute
from ._problem import Integrator, Problem, traced_values
from ._solver import is_small, straight_line


class SolveError(RuntimeError):
    """An ODE solve of one or more ensemble members failed."""


def _member_norms(x: Float[Array, "..."], axis: int) -> Float[Array, ""]:
    """Max over members of each member's RMS norm (over `axis`, the states): no
    member's error is diluted by the others', so each meets the tolerances as
    if it were solved alone."""
    return jnp.max(jnp.sqrt(jnp.mean(jnp.abs(x) ** 2, axis=axis)))


def _controller(integrator: Integrator, norm=optx.rms_norm):
    return diffrax.PIDController(rtol=integrator.rtol, atol=integrator.atol, norm=norm)


def _diffeqsolve(
    integrator: Integrator,
    vector_field,
    y0,
    ts,
    norm,
    args=None,
    unrolled=False,
    save=None,
    dt0=None,
):
    # Parameters travel in `args`, not in the vector field's closure: adjoints
    # with a custom VJP (BacksolveAdjoint) differentiate only explicit inputs.
    solver = straight_line(integrator.solver) if unrolled else integrator.solver
    saveat = diffrax.SaveAt(ts=ts) if save is None else diffrax.SaveAt(ts=ts, fn=save)
    # Its input checks as NaNs, not host callbacks: the program stays cacheable,
    # and vehpc reports a non-finite member itself (`_cache`).
    with checks_as_nan(), short_clip_floor():
        return diffrax.diffeqsolve(
            diffrax.ODETerm(vector_field),
            solver,
            t0=ts[0],
            t1=ts[-1],
            dt0=integrator.dt0 if dt0 is None else dt0,
            y0=y0,
            args=args,
            saveat=saveat,
            stepsize_controller=_controller(integrator, norm),
            adjoint=integrator.adjoint,
            max_steps=integrator.max_steps,
            throw=False,
        )


# The ensemble's parameters inside the solve: one `(batch,)` array per uncertain
# parameter, so that under `jax.jvp` each keeps its own (possibly symbolic zero)
# tangent.
Columns = tuple[Float[Array, " batch"], ...]


def _as_columns(params, dim: int) -> Columns:
    """`params` (`(batch, dim)` or `dim` arrays `(batch,)`) as columns, with a
    clear error for any other shape."""
    if isinstance(params, (tuple, list)):
        columns = tuple(on_device(c) for c in params)
        shapes = [c.shape for c in columns]
        if len(columns) != dim or any(
            len(shape) != 1 or shape != shapes[0] for shape in shapes
        ):
            raise ValueError(
                f"`params` as columns must be {dim} arrays of one shape (batch,), "
                f"got shapes {shapes}"
            )
        return columns
    if np.ndim(params) != 2 or np.shape(params)[1] != dim:
        raise ValueError(
            f"`params` must have shape (batch, {dim}) (one column per uncertain "
            f"parameter), got {np.shape(params)}"
        )
    if isinstance(params, (jax.Array, jax.core.Tracer)):
        return _unstack(params)
    return tuple(on_device(c) for c in np.asarray(params).T)


@jax.jit
def _unstack(params: Float[Array, "batch dim"]) -> Columns:
    """The columns of `params`, in one compiled call (eager, one per column)."""
    return tuple(params.T)


def _check_vector_field(member, t0, y0) -> None:
    """Refuse a model whose state is not 1-D or whose `vector_field` does not
    return the state's shape (it would be broadcast silently). Shapes only, at
    trace time: before anything is compiled, once per compilation."""
    if y0.ndim != 2:
        raise ValueError(
            f"{type(member).__name__}.initial_state() must return a 1-D state, got "
            f"shape {y0.shape[1:]}"
        )
    slope = jax.eval_shape(member.vector_field, t0, y0[0])
    if slope.shape != y0.shape[1:]:
        raise ValueError(
            f"{type(member).__name__}.vector_field must return the state's shape "
            f"{y0.shape[1:]}, got {slope.shape}"
        )


def initial_states(model, names: tuple[str, ...], params: Columns):
    """Every member's `initial_state()`, `(batch, states)`."""
    return jax.vmap(lambda p: substitute(model, names, p).initial_state())(params)


def trajectories(
    model,
    names: tuple[str, ...],
    params: Columns,
    ts: Float[Array, " times"],
    integrator: Integrator,
    y0: Float[Array, "batch states"] | None = None,
    save=None,
    dt0: Float[Array, ""] | Float[Array, " batch"] | None = None,
) -> tuple[Float[Array, "batch times states"] | PyTree, Bool[Array, " batch"], dict]:
    """Every member's trajectory, whether its solve succeeded, and diffrax's step
    statistics (per member for `vmap`, shared for `stacked`). The solve starts
    at `ts[0]`, from `y0` if given, else from each member's `initial_state()`.

    The trajectories are `(batch, times, states)`; with `save`, what
    `save(t, y)` returns from the states `y` `(states, batch)` of all members
    at each output time `t` instead, stacked along a leading times axis. The
    stacked solve calls it as it saves (diffrax's `SaveAt(fn=...)`), so a
    reduction over the members never stores the trajectories.

    `dt0`, if given, replaces the integrator's first step: a scalar, or one per
    member (the stacked layout's shared step starts from the smallest); a solve
    continued from an earlier one passes the steps that one ended with."""
    if y0 is None:
        y0 = initial_states(model, names, params)
    member = substitute(model, names, [c[0] for c in params])
    _check_vector_field(member, ts[0], y0)
    if integrator.stages == "auto":
        unrolled = is_small(member.vector_field, ts[0], y0[0])
    else:
        unrolled = integrator.stages == "unrolled"

    if integrator.layout == "stacked":
        # With unrolled stages the stacked state is `(states, batch)`: each state
        # component of all members is one contiguous row, which XLA's loops
        # vectorise (1.3x faster on the quarter car than `(batch, states)`,
        # which does better with diffrax's stage loop on large vector fields).
        axis = 1 if unrolled else 0  # the members' axis of the stacked state

        def vector_field(t, y, args):
            base, ps = args
            return jax.vmap(
                lambda yi, pi: substitute(base, names, pi).vector_field(t, yi),
                in_axes=(axis, 0),
                out_axes=axis,
            )(y, ps)

        fn = (
            None
            if save is None
            else (lambda t, y, args: save(t, jnp.moveaxis(y, axis, -1)))
        )
        sol = _diffeqsolve(
            integrator,
            vector_field,
            jnp.moveaxis(y0, 0, axis),
            ts,
            functools.partial(_member_norms, axis=1 - axis),
            (model, params),
            unrolled,
            fn,
            None if dt0 is None else jnp.min(dt0),
        )
        ys = sol.ys if save is not None else jnp.moveaxis(sol.ys, axis + 1, 0)
        solved = jnp.broadcast_to(diffrax.is_successful(sol.result), y0.shape[:1])
        return ys, solved, sol.stats

    def one(p, y0i, dt0i):
        sol = _diffeqsolve(
            integrator,
            lambda t, y, args: args.vector_field(t, y),
            y0i,
            ts,
            optx.rms_norm,
            substitute(model, names, p),
            unrolled,
            dt0=dt0i,
        )
        return sol.ys, diffrax.is_successful(sol.result), sol.stats

    if dt0 is not None:
        dt0 = jnp.broadcast_to(dt0, y0.shape[:1])
    ys, solved, stats = jax.vmap(one)(params, y0, dt0)
    return (ys if save is None else save_each(save, ts, ys)), solved, stats


def save_each(save, ts: Float[Array, " times"], ys: Float[Array, "batch times states"]):
    """`save(t, y)` at every output time of trajectories `ys`, stacked along a
    leading times axis (as the stacked solve returns it). A `lax.map`, not a
    `vmap`, so a `lax.cond` on `t` inside `save` stays a branch."""
    return jax.lax.map(lambda ty: save(*ty), (ts, jnp.moveaxis(ys, 1, 0).mT))


@eqx.filter_jit
def _solve_batch(
    model,
    names: tuple[str, ...],
    params: Columns,
    ts,
    integrator,
    reduce=None,
    reduce_args=None,
    y0: Float[Array, "batch states"] | None = None,
    at_times: bool = True,
) -> tuple[PyTree, Bool[Array, " batch"]]:
    """Trajectories of every member `(batch, times, states)`, or `reduce(t, y,
    reduce_args)` at each output time stacked along a leading times axis
    (`reduce(ys, reduce_args)` of the trajectories if not `at_times`), and
    whether each member was solved: failed, or not finite."""
    if reduce is None or not at_times:
        ys, solved, _ = trajectories(model, names, params, ts, integrator, y0)
        solved = solved & jnp.all(jnp.isfinite(ys), axis=(1, 2))
        return (ys if reduce is None else reduce(ys, reduce_args)), solved

    def save(t, y):
        return reduce(t, y, reduce_args), jnp.all(jnp.isfinite(y), axis=0)

    (out, finite), solved, _ = trajectories(
        model, names, params, ts, integrator, y0, save
    )
    return out, solved & jnp.all(finite, axis=0)


# Smaller batches are dominated by per-step overhead, which a cross-device
# reduction per step (the shared step size) only adds to: on 2 CPU devices a
# 10-member quarter-car solve took 32 ms sharded against 7-10 ms on one.
_MIN_PER_DEVICE = 256


def _shard(params: Array, *, across_processes: bool = False) -> Array:
    """Spread the members over the devices along a one-axis mesh.

    By default the mesh is this process's devices. With one device (the default
    on a CPU; `JAX_NUM_CPU_DEVICES=2` gives two), under a JAX transformation,
    for fewer than `_MIN_PER_DEVICE` members per device, or when the batch does
    not divide evenly, the parameters are left where they are.

    `across_processes=True` (after `jax.distributed.initialize`) builds the
    global mesh of every process's devices instead, from the same `params` on
    every process; the batch must divide over `jax.device_count()` devices.
    """
    if across_processes:
        devices = jax.devices()
        if params.shape[0] % len(devices):
            raise ValueError(
                f"a batch of {params.shape[0]} members does not divide over the "
                f"{len(devices)} devices of the global mesh"
            )
        host = np.asarray(params)
        mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
        spec = jax.sharding.PartitionSpec("batch", *([None] * (host.ndim - 1)))
        sharding = jax.sharding.NamedSharding(mesh, spec)
        return jax.make_array_from_callback(host.shape, sharding, host.__getitem__)
    devices = jax.local_devices()
    if (
        len(devices) == 1
        or is_traced(params)
        or params.shape[0] % len(devices)
        or params.shape[0] < _MIN_PER_DEVICE * len(devices)
    ):
        return params
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    spec = jax.sharding.PartitionSpec("batch", *([None] * (params.ndim - 1)))
    return jax.device_put(params, jax.sharding.NamedSharding(mesh, spec))


def _stack(columns: Columns) -> Float[Array, "batch dim"]:
    return jnp.stack(columns, axis=-1)


def _describe(names, columns, index, labels) -> str:
    values = ", ".join(
        f"{n}={'traced' if c is None else format(float(c[index]), '.6g')}"
        for n, c in zip(names, columns, strict=True)
    )
    label = f"member {index}" if labels is None else labels[index]
    return f"{label} ({values})"


def failure_report(problem: Problem, columns: Columns, ok: np.ndarray, labels) -> str:
    """`"k of n members: <the first five, named, with their values>"` (a value
    traced by `jax.grad` is shown as `traced`). Members that share a label are
    copies padding a batch: each is counted once."""
    bad, total = np.flatnonzero(~ok), len(ok)
    if labels is not None:
        first = {label: i for i, label in reversed(list(enumerate(labels)))}
        bad = [i for i in bad if first[labels[i]] == i]
        total = len(first)
    columns = [None if is_traced(c) else np.asarray(c) for c in columns]
    shown = "; ".join(_describe(problem.names, columns, i, labels) for i in bad[:5])
    more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
    return f"{len(bad)} of {total} members: {shown}{more}"


STACKED_FAILED = (
    "the stacked ensemble solve failed but every member solved alone succeeded; "
    "consider Integrator(layout='vmap')"
)

# Batches up to this size name their first failed member under a transformation.
_MAX_NAMED = 4096


def check_solved(problem: Problem, columns: Columns, ok, ys, *, labels=None):
    """Raise `SolveError` naming each failed member; return `ys` unchanged.

    Under a JAX transformation, where the flags are not concrete, the check is
    staged with `eqx.branched_error_if` instead, naming the first failed member.
    """
    if is_traced(ok):
        # The message names the first failed member (labels are static; the
        # parameter values are not, so they need an eager rerun).
        n = ok.shape[0] if labels is None else len(set(labels))  # copies once
        if ok.shape[0] > _MAX_NAMED:
            return eqx.error_if(
                ys,
                ~jnp.all(ok),
                "vehpc: an ODE solve of an ensemble member failed; rerun outside "
                "jax transformations to see which member",
            )
        names = labels if labels is not None else [f"member {i}" for i in range(n)]
        # The first failed member is a real one: copies follow what they copy.
        messages = tuple(
            f"vehpc: ODE solve failed for {name} (the first failed member of "
            f"{n}); rerun outside jax transformations for its parameter values"
            for name in names
        )
        return eqx.branched_error_if(ys, ~jnp.all(ok), jnp.argmin(ok), messages)
    ok = np.asarray(ok)
    if not ok.all():
        raise SolveError(
            f"ODE solve failed (step budget exhausted, step size collapsed, or a "
            f"non-finite state) for {failure_report(problem, columns, ok, labels)}. "
            f"Check the parameter ranges, or raise Integrator.max_steps."
        )
    return ys


def _solve_host(
    problem: Problem, params, *, labels, reduce, reduce_args, at_times, y0, ts
):
    """`solve_ensemble` for an `AbstractHostModel`: simulate on the host, check
    every member's outputs are finite, then apply `reduce` (at each output time
    if `at_times`), as for the other models."""
    if y0 is not None:
        raise TypeError(
            f"{type(problem.model).__name__} is a host model (vehpc."
            "AbstractHostModel): it always starts from its own initial state, so it "
            "cannot be restarted from given states `y0` (adaptive megpc needs that; "
            "use gpc, monte_carlo, or megpc on a fixed partition)"
        )
    if is_traced(params):
        raise TypeError(
            f"{type(problem.model).__name__} is a host model (vehpc."
            "AbstractHostModel): it is simulated outside JAX, so its statistics "
            "cannot be taken under jax.jit, jax.grad or jax.vmap"
        )
    params = np.asarray(params, dtype=np.float64)
    ts = np.asarray(problem.ts if ts is None else ts, dtype=np.float64)
    ys = np.asarray(problem.model.simulate(problem.names, params, ts), dtype=float)
    if ys.ndim != 3 or ys.shape[:2] != (params.shape[0], ts.shape[0]):
        raise ValueError(
            f"{type(problem.model).__name__}.simulate must return shape (batch, "
            f"times, outputs) = ({params.shape[0]}, {ts.shape[0]}, ...), got "
            f"{ys.shape}"
        )
    ok = np.all(np.isfinite(ys), axis=(1, 2))
    if not ok.all():
        raise SolveError(
            f"{type(problem.model).__name__} simulation gave non-finite outputs for "
            f"{failure_report(problem, params.T, ok, labels)}."
        )
    ys = jnp.asarray(ys)
    if reduce is None:
        return ys
    if not at_times:
        return reduce(ys, reduce_args)
    return _reduce_each(reduce, reduce_args, ts, ys)


@eqx.filter_jit
def _reduce_each(reduce, reduce_args, ts, ys: Float[Array, "batch times states"]):
    """`reduce` at every output time of stored trajectories, compiled once per
    `reduce` and shape."""
    return save_each(lambda t, y: reduce(t, y, reduce_args), ts, ys)


_warned_float32 = False


def _check_precision(integrator: Integrator) -> None:
    """With x64 off: warn once that everything runs in float32, and refuse
    tolerances below its resolution (every member would fail to meet them)."""
    global _warned_float32
    if jax.config.jax_enable_x64:
        return
    floor = 4 * float(np.finfo(np.float32).eps)
    if integrator.rtol < floor:
        raise ValueError(
            f"Integrator `rtol`={integrator.rtol:g} is below what float32 resolves "
            f"({floor:.1e}); enable float64 with "
            'jax.config.update("jax_enable_x64", True), or raise it'
        )
    if not _warned_float32:
        _warned_float32 = True
        warnings.warn(
            "vehpc is computing in float32 (jax_enable_x64 is off): statistics "
            "keep ~7 digits and inputs far from 0 lose theirs (1e6 + 0.05 is "
            'stored as 1e6 + 0.0625); jax.config.update("jax_enable_x64", True) '
            "at the start of the program gives float64",
            RuntimeWarning,
            stacklevel=3,
        )


def solve_ensemble(
    problem: Problem,
    params: Float[Array, "batch dim"] | Columns,
    *,
    labels=None,
    reduce=None,
    reduce_args=None,
    reduce_at_times: bool = True,
    y0: Float[Array, "batch states"] | None = None,
    ts: Float[Array, " times"] | None = None,
    across_processes: bool = False,
    checked: bool = True,
) -> Float[Array, "batch times states"] | PyTree:
    """Solve `problem.model` for every row of physical parameter values `params`.

    **Arguments:**

    - `problem`: the `Problem`; its `names` say which field each column sets.
    - `params`: physical values, shape `(batch, problem.dim)`, or a tuple of
      `problem.dim` columns of shape `(batch,)`. Columns are what the solve
      uses: under `jax.jvp` / `jax.jacfwd` each keeps its own tangent, so a
      parameter that does not depend on the differentiated inputs adds no
      work (in a stacked array its zero tangent would be carried through
      every step: 12-15% of a forward-mode Monte Carlo chunk on the quarter
      car).
    - `labels`: optional name of each member for error messages (e.g.
      `"collocation node 3"`); `"member i"` by default.
    - `reduce`: optional `reduce(t, y, reduce_args)`, called at each output
      time `t` with the states `y` of all members, `(n_states, batch)`, inside
      the compiled solve (a module-level function, so it caches); e.g. the
      moments of a Monte Carlo chunk. `reduce_args` are traced. The stacked
      solve calls it as it saves, so the trajectories are never stored (also
      cheaper for forward-mode derivatives).
    - `reduce_at_times`: `False` calls `reduce(ys, reduce_args)` once on the
      stored trajectories `(batch, times, n_states)` instead, still inside the
      compiled solve: cheaper for a handful of members (gPC's nodes).
    - `y0`: optional state of every member at the first output time, shape
      `(batch, n_states)`; by default each member's `initial_state()`. MEgPC
      restarts the children of a split element from their projected states.
    - `ts`: optional output times, by default `problem.ts`; the solve starts at
      `ts[0]`. They must be non-decreasing (a repeated final time pads a window
      to a fixed length without recompiling).

    - `across_processes`: after `jax.distributed.initialize`, shard the batch
      over the global mesh of all processes' devices (every process passes the
      same `params`); `reduce` should then return what every process needs
      whole (e.g. moments: XLA's collectives sum over the processes).
    - `checked`: `False` returns `(out, ok)`, the members' success flags
      `(batch,)` beside the solution, unchecked, for a caller that compiles
      the solve into a program of its own and checks the flags on the host
      (`check_solved`): a check staged under a transformation is a host
      callback, which keeps a program out of the persistent compilation
      cache. Host models are always checked.

    **Returns:** trajectories of shape `(batch, len(ts), n_states)`, or what
    `reduce` returns (stacked along a leading axis of `len(ts)` when
    `reduce_at_times`).

    With several local devices the members are sharded over them (one-axis
    mesh, `NamedSharding`); results equal the single-device run to rounding.

    A failed member raises `SolveError` naming it. When the stacked layout fails,
    the batch is solved again member by member, to find which one failed (and to
    return per-member solutions, with a warning, if each succeeds alone).

    For an `AbstractHostModel` the batch goes to its `simulate` on the host.
    """
    _check_precision(problem.integrator)
    columns = _as_columns(params, problem.dim)
    if isinstance(problem.model, AbstractHostModel):
        kwargs = dict(
            labels=labels,
            reduce=reduce,
            reduce_args=reduce_args,
            at_times=reduce_at_times,
        )
        out = _solve_host(problem, _stack(columns), **kwargs, y0=y0, ts=ts)
        return out if checked else (out, np.ones(len(columns[0]), bool))
    # Integer values of the (float) uncertain parameters, as floats.
    columns = tuple(real_array(c) for c in columns)
    batch = columns[0].shape[0]
    params = tuple(_shard(c, across_processes=across_processes) for c in columns)
    integrator = problem.integrator
    ts = problem.ts if ts is None else on_device(ts)
    if y0 is not None:
        y0 = on_device(y0)
        if y0.ndim != 2 or y0.shape[0] != batch:
            raise ValueError(
                f"`y0` must have shape (batch, n_states) with batch = "
                f"{batch}, got {y0.shape}"
            )
        y0 = _shard(y0, across_processes=across_processes)
    args = (traced_values(problem.model), problem.names, params, ts)
    reduce_args = traced_values(reduce_args)

    def solve(integrator):
        out, ok = _solve_batch(
            *args, traced_values(integrator), reduce, reduce_args, y0, reduce_at_times
        )
        if across_processes and not is_traced(ok):
            from jax.experimental import multihost_utils

            ok = multihost_utils.process_allgather(ok, tiled=True)
        return out, ok

    ys, ok = solve(integrator)
    if integrator.layout == "stacked" and not is_traced(ok):
        if not np.asarray(ok).all():
            ys, ok = solve(dataclasses.replace(integrator, layout="vmap"))
            if np.asarray(ok).all():
                warnings.warn(STACKED_FAILED, RuntimeWarning, stacklevel=2)
    if not checked:
        return ys, ok
    return check_solved(problem, columns, ok, ys, labels=labels)


def padded_size(n: int) -> int:
    """The batch size a collocation solve of `n` members is padded to: at least
    16, the next power of two up to 256, then the next multiple of 64. Designs
    of nearby sizes (orders 1 to 3 of two inputs; tensor Gauss orders 13 and
    15) then share one compiled program. The padding repeats a real member,
    which changes no result: the stacked solve's shared step follows the
    largest member error (`_member_norms`), which a copy leaves as it is."""
    if n <= 256:
        return max(16, 1 << (n - 1).bit_length())
    return -(-n // 64) * 64


def solve_at_nodes(
    problem: Problem,
    xi: Float[Array, "nodes dim"],
    project,
    projection: Array,
    *,
    labels,
) -> PyTree:
    """Solve `problem` at the standard points `xi` and return
    `project(ys, projection)`, computed in the compiled solve on the stored
    trajectories: for collocation's few nodes, reducing at each saved time
    costs more than it saves."""
    return solve_ensemble(
        problem,
        problem.from_standard_columns(xi),
        labels=labels,
        reduce=project,
        reduce_args=on_device(projection),
        reduce_at_times=False,
    )
