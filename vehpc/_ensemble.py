"""The one ensemble solve: a batch of parameter sets through `diffeqsolve`.

Monte Carlo samples, collocation nodes and (later) the nodes of every MEgPC
element all go through `solve_ensemble`. The batch is integrated under `jit`
either as one stacked ODE (default) or by `vmap` of `diffeqsolve`; see
`Integrator.layout`.
"""

import dataclasses
import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, PyTree

from ._model import AbstractHostModel
from ._problem import Integrator, Problem, substitute


class SolveError(RuntimeError):
    """An ODE solve of one or more ensemble members failed."""


def _batch_norm(x: Float[Array, "batch states"]) -> Float[Array, ""]:
    # Max over members of each member's RMS norm: no member's error is diluted
    # by the others', so each meets the tolerances as if it were solved alone.
    return jnp.max(jax.vmap(optx.rms_norm)(x))


def _controller(integrator: Integrator, norm=optx.rms_norm):
    return diffrax.PIDController(rtol=integrator.rtol, atol=integrator.atol, norm=norm)


def _diffeqsolve(integrator: Integrator, vector_field, y0, ts, norm, args=None):
    # Parameters travel in `args`, not in the vector field's closure: adjoints
    # with a custom VJP (BacksolveAdjoint) differentiate only explicit inputs.
    return diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        integrator.solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=integrator.dt0,
        y0=y0,
        args=args,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=_controller(integrator, norm),
        adjoint=integrator.adjoint,
        max_steps=integrator.max_steps,
        throw=False,
    )


@eqx.filter_jit
def _solve_batch(
    model,
    names: tuple[str, ...],
    params: Float[Array, "batch dim"],
    ts,
    integrator,
    reduce=None,
    reduce_args=None,
    y0: Float[Array, "batch states"] | None = None,
) -> tuple[PyTree, Bool[Array, " batch"]]:
    """Trajectories of every member (or `reduce(ys, reduce_args)` of them, in
    the same compiled function) and whether each member was solved. The solve
    starts at `ts[0]`, from `y0` if given, else from each member's
    `initial_state()`."""

    def member(p):
        return substitute(model, names, p)

    if y0 is None:
        y0 = jax.vmap(lambda p: member(p).initial_state())(params)

    if integrator.layout == "stacked":

        def vector_field(t, y, args):
            base, ps = args
            return jax.vmap(
                lambda yi, pi: substitute(base, names, pi).vector_field(t, yi)
            )(y, ps)

        sol = _diffeqsolve(
            integrator, vector_field, y0, ts, _batch_norm, (model, params)
        )
        ys = jnp.swapaxes(sol.ys, 0, 1)
        solved = jnp.broadcast_to(diffrax.is_successful(sol.result), ys.shape[:1])
    else:

        def one(p, y0i):
            m = member(p)
            sol = _diffeqsolve(
                integrator,
                lambda t, y, args: args.vector_field(t, y),
                y0i,
                ts,
                optx.rms_norm,
                m,
            )
            return sol.ys, diffrax.is_successful(sol.result)

        ys, solved = jax.vmap(one)(params, y0)
    finite = jnp.all(jnp.isfinite(ys), axis=tuple(range(1, ys.ndim)))
    out = ys if reduce is None else reduce(ys, reduce_args)
    return out, solved & finite


# Smaller batches are dominated by per-step overhead, which a cross-device
# reduction per step (the shared step size) only adds to: on 2 CPU devices a
# 10-member quarter-car solve took 32 ms sharded against 7-10 ms on one.
_MIN_PER_DEVICE = 256


def _shard(params: Float[Array, "batch dim"]) -> Float[Array, "batch dim"]:
    """Spread the members over all local devices along a one-axis mesh.

    With one device (the default on a CPU; `JAX_NUM_CPU_DEVICES=2` gives two),
    under a JAX transformation, for fewer than `_MIN_PER_DEVICE` members per
    device, or when the batch does not divide evenly, the parameters are left
    where they are.
    """
    devices = jax.local_devices()
    if (
        len(devices) == 1
        or isinstance(params, jax.core.Tracer)
        or params.shape[0] % len(devices)
        or params.shape[0] < _MIN_PER_DEVICE * len(devices)
    ):
        return params
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    spec = jax.sharding.PartitionSpec("batch", None)
    return jax.device_put(params, jax.sharding.NamedSharding(mesh, spec))


def _describe(names, params, index, labels) -> str:
    values = ", ".join(
        f"{n}={float(v):.6g}"
        for n, v in zip(names, np.asarray(params[index]), strict=True)
    )
    label = f"member {index}" if labels is None else labels[index]
    return f"{label} ({values})"


def _failed(problem: Problem, params, ok: np.ndarray, labels) -> str:
    """`"k of n members: <the first five, named, with their values>"`."""
    bad = np.flatnonzero(~ok)
    shown = "; ".join(_describe(problem.names, params, i, labels) for i in bad[:5])
    more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
    return f"{len(bad)} of {len(ok)} members: {shown}{more}"


def _check_solved(problem: Problem, params, ok, ys, *, labels=None):
    """Raise `SolveError` naming each failed member; return `ys` unchanged.

    Under a JAX transformation, where the flags are not concrete, the check is
    staged with `eqx.error_if` instead (with a generic message).
    """
    if isinstance(ok, jax.core.Tracer):
        return eqx.error_if(
            ys,
            ~jnp.all(ok),
            "vehpc: an ODE solve of an ensemble member failed; rerun outside "
            "jax transformations to see which member",
        )
    ok = np.asarray(ok)
    if not ok.all():
        raise SolveError(
            f"ODE solve failed (step budget exhausted, step size collapsed, or a "
            f"non-finite state) for {_failed(problem, params, ok, labels)}. "
            f"Check the parameter ranges, or raise Integrator.max_steps."
        )
    return ys


def _solve_host(problem: Problem, params, *, labels, reduce, reduce_args, y0, ts):
    """`solve_ensemble` for an `AbstractHostModel`: simulate on the host, check
    every member's outputs are finite, then apply `reduce` to the result."""
    if y0 is not None:
        raise TypeError(
            f"{type(problem.model).__name__} is a host model (vehpc."
            "AbstractHostModel): it always starts from its own initial state, so it "
            "cannot be restarted from given states `y0` (adaptive megpc needs that; "
            "use gpc, monte_carlo, or megpc on a fixed partition)"
        )
    if isinstance(params, jax.core.Tracer):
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
            f"{_failed(problem, params, ok, labels)}."
        )
    ys = jnp.asarray(ys)
    return ys if reduce is None else reduce(ys, reduce_args)


def solve_ensemble(
    problem: Problem,
    params: Float[Array, "batch dim"],
    *,
    labels=None,
    reduce=None,
    reduce_args=None,
    y0: Float[Array, "batch states"] | None = None,
    ts: Float[Array, " times"] | None = None,
) -> Float[Array, "batch times states"] | PyTree:
    """Solve `problem.model` for every row of physical parameter values `params`.

    **Arguments:**

    - `problem`: the `Problem`; its `names` say which field each column sets.
    - `params`: physical values, shape `(batch, problem.dim)`.
    - `labels`: optional name of each member for error messages (e.g.
      `"collocation node 3"`); `"member i"` by default.
    - `reduce`: optional `reduce(ys, reduce_args)` applied to the trajectories
      inside the compiled solve (a module-level function, so it caches), e.g.
      the moments of a Monte Carlo chunk; `reduce_args` are traced.
    - `y0`: optional state of every member at the first output time, shape
      `(batch, n_states)`; by default each member's `initial_state()`. MEgPC
      restarts the children of a split element from their projected states.
    - `ts`: optional output times, by default `problem.ts`; the solve starts at
      `ts[0]`. They must be non-decreasing (a repeated final time pads a window
      to a fixed length without recompiling).

    **Returns:** trajectories of shape `(batch, len(ts), n_states)`, or what
    `reduce` returns.

    With several local devices the members are sharded over them (one-axis
    mesh, `NamedSharding`); results equal the single-device run to rounding.

    A failed member raises `SolveError` naming it. When the stacked layout fails,
    the batch is solved again member by member, to find which one failed (and to
    return per-member solutions, with a warning, if each succeeds alone).

    For an `AbstractHostModel` the batch goes to its `simulate` on the host.
    """
    if isinstance(problem.model, AbstractHostModel):
        kwargs = dict(labels=labels, reduce=reduce, reduce_args=reduce_args)
        return _solve_host(problem, params, **kwargs, y0=y0, ts=ts)
    params = _shard(jnp.asarray(params))
    integrator = problem.integrator
    ts = problem.ts if ts is None else jnp.asarray(ts)
    if y0 is not None:
        y0 = jnp.asarray(y0)
        if y0.ndim != 2 or y0.shape[0] != params.shape[0]:
            raise ValueError(
                f"`y0` must have shape (batch, n_states) with batch = "
                f"{params.shape[0]}, got {y0.shape}"
            )
        y0 = _shard(y0)
    args = (problem.model, problem.names, params, ts)
    ys, ok = _solve_batch(*args, integrator, reduce, reduce_args, y0)
    if integrator.layout == "stacked" and not isinstance(ok, jax.core.Tracer):
        if not np.asarray(ok).all():
            per_member = dataclasses.replace(integrator, layout="vmap")
            ys, ok = _solve_batch(*args, per_member, reduce, reduce_args, y0)
            if np.asarray(ok).all():
                warnings.warn(
                    "the stacked ensemble solve failed but every member solved "
                    "alone succeeded; consider Integrator(layout='vmap')",
                    RuntimeWarning,
                    stacklevel=2,
                )
    return _check_solved(problem, params, ok, ys, labels=labels)
