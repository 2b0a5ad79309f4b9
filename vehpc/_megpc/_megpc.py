"""`megpc`: multi-element generalised polynomial chaos (paper section 3.2)."""

import functools
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._basis import PolynomialBasis
from .._collocation import ECM, AbstractCollocation, TensorGauss, collocation_of
from .._ensemble import solve_at_nodes
from .._misc import is_traced, on_device
from .._model import AbstractHostModel
from .._polynomials import Legendre
from .._problem import Problem, traced_values
from .._progress import AbstractProgressMeter, progress_meter_of
from .._qoi import AbstractQoI, checked_qoi, member_values
from ._adaptive import adaptive
from ._element import Element, boxes, partition
from ._local import Local, LocalBuilder, element_basis
from ._result import MEgPCResult
from ._splitting import AdaptiveSplitting


def _splitting(value) -> AdaptiveSplitting | None:
    if value is None or isinstance(value, AdaptiveSplitting):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise TypeError(
            f"`splitting` must be a vehpc.AdaptiveSplitting, a number (its "
            f"`theta1`) or None (a fixed partition), got {value!r}"
        )
    return AdaptiveSplitting(theta1=float(value))


def _local_rule(nodes) -> ECM | TensorGauss:
    rule = collocation_of(nodes)
    if not isinstance(rule, (ECM, TensorGauss)):
        raise ValueError(
            "`nodes` of megpc must be vehpc.ECM() ('ecm') or vehpc.TensorGauss() "
            "('gauss'): each element's nodes come from its own Gauss rules, which "
            f"a sampled rule has none of; got {rule!r}"
        )
    return rule


def _fixed(problem: Problem, order: int, rule: ECM | TensorGauss, elements):
    builder = LocalBuilder(problem.germs, order, rule)
    low = np.stack([e.low for e in elements])
    high = np.stack([e.high for e in elements])
    local = builder(low, high)
    n_elements, n_nodes = local.nodes.shape[:2]
    labels = [
        f"element {k} node {j}" for k in range(n_elements) for j in range(n_nodes)
    ]
    xi = on_device(local.standard().reshape(-1, problem.dim))
    coefficients = solve_at_nodes(
        problem, xi, _project, local.projection, labels=labels
    )
    n_times = problem.ts.shape[0]
    born = np.full(n_elements, np.asarray(problem.ts)[0])
    return local, coefficients, born, np.full(n_times, n_elements), np.zeros(0)


def _project(ys: Float[Array, "nodes times states"], projection):
    """Each element's coefficients from its nodes' trajectories (`projection`:
    `(elements, terms, nodes per element)`), in the compiled solve."""
    n_elements, _, n_nodes = projection.shape
    ys = ys.reshape((n_elements, n_nodes) + ys.shape[1:])
    return jnp.einsum("kjn,knts->kjts", projection, ys)


@eqx.filter_jit
def _qoi_coefficients(problem: Problem, qoi, local: Local, coefficients, order: int):
    """Each element's expansion of `qoi`, `(K, terms, 1, 1)`: the QoI of the
    element's expansion at its own nodes (with each node's model), projected
    as the trajectories were."""
    columns = problem.from_standard_columns(local.standard().reshape(-1, problem.dim))

    def nodal(a, b, z, c):
        return jnp.tensordot(element_basis(a, b, order)(z), c, axes=1)

    ys = jax.vmap(nodal)(local.a, local.b, local.nodes, coefficients)
    ys = ys.reshape((-1,) + ys.shape[2:])
    values = member_values(ys, (qoi, problem.ts, problem.model, problem.names, columns))
    values = values.reshape(local.nodes.shape[:2])
    return jnp.einsum("kjn,kn->kj", local.projection, values)[:, :, None, None]


@functools.lru_cache(maxsize=64)
def _unit_basis(dim: int, order: int) -> PolynomialBasis:
    return PolynomialBasis((Legendre(),) * dim, order)


def _basis(dim: int, order) -> PolynomialBasis:
    """The results' basis, Legendre in every dimension of the unit cube (the
    same object for every run of a dimension and integer order)."""
    if type(order) is int:
        return _unit_basis(dim, order)
    return PolynomialBasis((Legendre(),) * dim, order)


def megpc(
    problem: Problem,
    order: int,
    splitting: AdaptiveSplitting | float | None = None,
    *,
    elements: Sequence[Element] | int | tuple[int, ...] = 1,
    nodes: AbstractCollocation | str = "ecm",
    progress: bool | AbstractProgressMeter = False,
    qoi: AbstractQoI | None = None,
) -> MEgPCResult:
    """Multi-element gPC of `problem`'s trajectories (paper section 3.2).

    **Arguments:**

    - `problem`: the `Problem`.
    - `order`: total degree `p` of every local expansion.
    - `splitting`: `None` (default) keeps the partition `elements` fixed: one
      solve of every element's nodes over all of `ts`, differentiable (e.g.
      `megpc(q, 3, elements=earlier.elements)`). A `vehpc.AdaptiveSplitting`
      splits elements during the time integration by eqs 21-24 (the paper's
      settings are its defaults); a number is shorthand for
      `AdaptiveSplitting(theta1=number)`.
    - `elements`: the initial partition of the unit cube of probabilities: an
      int (that many equal-probability intervals in each dimension), a tuple of
      ints per dimension (`prod(elements)` boxes, the last dimension varying
      fastest), or a sequence of `Element`s that tiles the cube
      (non-overlapping, probabilities summing to 1). Default 1: one element,
      plain gPC for uniform inputs.
    - `nodes`: the local rule, shared by every element: `vehpc.ECM()` (one node
      per term) or `vehpc.TensorGauss()` (tensor Gauss projection), or the
      shorthand `"ecm"` (default) or `"gauss"`.
    - `progress`: adaptive only: a progress meter of the time reached and the
      element count, e.g. `TextProgressMeter()` (also `True`) or
      `TqdmProgressMeter()`; `False` (default) shows nothing. The meter is
      updated between compiled calls of the window loop (every few windows,
      about a quarter second apart): the same program, and the same results,
      as without it.
    - `qoi`: optional `vehpc.qoi` quantity: expand this scalar of the
      trajectories instead, element by element: the QoI of each element's
      expansion at its own nodes (with ECM, the nodes' trajectories
      themselves), projected as the trajectories were. The partition is the
      trajectories' (adaptive splitting judges them); the result has one time
      (the last) and one state, as `gpc(..., qoi=...)`'s.

    **Returns:** a `MEgPCResult`.

    Elements are boxes in the unit cube of probabilities `u = CDF(X)`. Each
    element's local basis is orthonormal under the inputs' conditional laws on it:
    Legendre in the local variable of eq 16 for uniform inputs, and polynomials
    built numerically (Stieltjes) for any other law, so normal inputs converge
    spectrally too (see `vehpc._megpc._local`).

    **Adaptive splitting.** Time is cut into windows of `check_every` output
    intervals. All elements' nodes are integrated over a window, from their
    states at its start, in one stacked ensemble solve; at its end each element's
    `eta_k` (eq 21, the largest over the states) is compared with eq 22,
    `eta_k**alpha * V_k > theta1`. A split element is halved along the
    dimensions of eq 24 (`r_i` from the state with the largest `eta_k`), its
    children get their states by the splitting's `restart`, and the next window
    follows. With `restart="project"` (default) an element's coefficients before
    its birth are its ancestors' restricted to it (exact: a polynomial
    restricted to a sub-box is a polynomial of the same degree); with
    `"deferred"` and `"resolve"` they come from its own nodes solved from the
    start.

    **Raises:** `TypeError` for an adaptive run under a JAX transformation or on
    a host model (both need concrete, restartable states); `SolveError` naming
    the element and node whose solve failed.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"`problem` must be a vehpc.Problem, got {type(problem)}")
    if qoi is not None:
        qoi = checked_qoi(qoi, problem)
    rule = _local_rule(nodes)
    split = _splitting(splitting)
    meter = progress_meter_of(progress)
    dim = problem.dim
    basis = _basis(dim, order)
    elements = partition(elements, dim)
    if split is not None:
        if any(is_traced(x) for x in jax.tree.leaves(problem)):
            raise TypeError(
                "adaptive megpc chooses its elements on the host from concrete "
                "values, so it cannot run under jax.grad, jax.jit or jax.vmap; run "
                "it once, then differentiate megpc(problem, order, "
                "elements=result.elements) on that fixed partition"
            )
        if isinstance(problem.model, AbstractHostModel):
            raise TypeError(
                "adaptive megpc restarts elements from their states, which a host "
                "model (vehpc.AbstractHostModel) cannot be restarted from; use a "
                "fixed partition (splitting=None)"
            )
        if split.max_elements < len(elements):
            raise ValueError(
                f"`max_elements`={split.max_elements} is below the "
                f"{len(elements)} initial elements"
            )
        low, high, born, local, coefficients, n_active, split_times, steps = adaptive(
            problem, order, rule, elements, split, meter
        )
        elements = boxes(low, high)
    else:
        local, coefficients, born, n_active, split_times = _fixed(
            problem, order, rule, elements
        )
        steps = None
    # One transfer for all the host arrays.
    born, nodes, a, b, shift, scale = jax.device_put(
        (born, local.nodes, local.a, local.b, local.shift, local.scale)
    )
    ts = problem.ts
    if qoi is not None:
        on = Local(a, b, shift, scale, nodes, on_device(local.projection))
        coefficients = _qoi_coefficients(
            traced_values(problem), qoi, on, coefficients, order
        )
        ts, n_active = ts[-1:], n_active[-1:]
    return MEgPCResult(
        coefficients=coefficients,
        elements=elements,
        basis=basis,
        nodes=nodes,
        local_a=a,
        local_b=b,
        local_shift=shift,
        local_scale=scale,
        distributions=problem.germs,
        ts=ts,
        born=born,
        n_elements=n_active,
        split_times=split_times,
        member_steps=steps,
        names=problem.names,
        rule=rule,
        state_names=problem.state_names if qoi is None else None,
    )
