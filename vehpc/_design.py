"""Design under uncertainty: `with_design` sets deterministic model fields.

`with_design` sets deterministic model fields of a `Problem` (checked to be
differentiable, and not overwritten by an uncertain input), so that
`jax.grad(lambda c: statistic(with_design(problem, {"c": c})))` reaches them.
A design study built on it is `vehpc.studies.design_quarter_car`.
"""

from collections.abc import Mapping

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import ArrayLike, Float

from ._misc import check_scalar_field, check_value, is_traced
from ._model import get_path, resolve_path
from ._problem import Problem


def _check_design_field(problem: Problem, name: str) -> None:
    if not isinstance(name, str) or not name:
        raise TypeError(f"design parameter names must be strings, got {name!r}")
    node = resolve_path(
        problem.model, name, f"design parameter {name!r}", "is not differentiable"
    )
    check_scalar_field(node, f"design parameter {name!r}")
    if not (is_traced(node) or jnp.issubdtype(jnp.result_type(node), jnp.floating)):
        raise ValueError(
            f"design parameter {name!r} holds {node!r} of dtype "
            f"{jnp.result_type(node)}, not a floating-point value, so it is not "
            "differentiable"
        )
    if name in problem.names:
        raise ValueError(
            f"design parameter {name!r} is also an uncertain input of the problem: "
            "its value is replaced by each sample or node, so its gradient would "
            "be zero; differentiate the distribution's parameters instead"
        )


def with_design(
    problem: Problem, values: Mapping[str, Float[ArrayLike, ""]]
) -> Problem:
    """`problem` with deterministic model fields set to `values`.

    **Arguments:**

    - `problem`: the `Problem`.
    - `values`: a mapping from field names of `problem.model` (dotted paths for
      nested fields, e.g. `"road.height"`) to scalar values, which may be traced.

    **Returns:** a new `Problem`; `jax.grad` of a statistic of it with respect to
    `values` is the design sensitivity.

    A name that is not a field, names a static or non-floating field, a
    sub-module, or an uncertain input of `problem` (whose value every sample or
    node replaces, so its gradient would silently be zero) raises `ValueError`.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"`problem` must be a vehpc.Problem, got {type(problem)}")
    if not isinstance(values, Mapping) or len(values) == 0:
        raise ValueError(
            f"`values` must be a non-empty mapping of field name -> value, got "
            f"{values!r}"
        )
    names = tuple(values)
    for name in names:
        _check_design_field(problem, name)
    new = []
    for name in names:
        v = jnp.asarray(values[name], dtype=float)
        if v.ndim != 0:
            raise ValueError(
                f"design value for {name!r} must be a scalar, got shape {v.shape}"
            )
        message = f"design value for {name!r} must be finite"
        new.append(check_value(lambda v: True, v, message))
    return eqx.tree_at(
        lambda q: [get_path(q.model, name) for name in names], problem, new
    )
