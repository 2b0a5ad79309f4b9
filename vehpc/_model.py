"""The model interfaces: a pure-JAX vector field, or a simulator run on the host."""

import abc
import re
from typing import ClassVar

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array, Float, Real

from ._misc import check_field


class AbstractModel(eqx.Module):
    """A deterministic dynamical system `dy/dt = vector_field(t, y)`.

    Its parameters are the module's fields: uncertain parameters are named by
    field (dotted paths reach nested modules, e.g. `"road.height"`, and
    `"road.xi[3]"` entry 3 of a tuple field) and are substituted per sample or
    collocation node, so uncertain initial conditions work when
    `initial_state` reads fields too. Fields are differentiable.

    Subclasses implement `vector_field` and `initial_state`, and may set
    `state_names`.
    """

    state_names: ClassVar[tuple[str, ...] | None] = None

    @abc.abstractmethod
    def vector_field(
        self, t: Real[Array, ""], y: Float[Array, " states"]
    ) -> Float[Array, " states"]:
        """Time derivative of the state."""

    @abc.abstractmethod
    def initial_state(self) -> Float[Array, " states"]:
        """State at the first output time."""


class AbstractHostModel(eqx.Module):
    """A model simulated outside JAX, on the host (e.g. by a physics engine).

    Like an `AbstractModel`, its parameters are the module's fields and the keys
    of `Problem`'s `uncertain` name them. Instead of a vector field it has
    `simulate`, which runs a whole batch of parameter rows and returns the
    outputs at the requested times; `solve_ensemble` calls it for every method
    (`gpc`, `monte_carlo`, `megpc`). Nothing is traced, so statistics of a host
    model are not differentiable and cannot be taken under `jax.jit`.

    Subclasses implement `simulate`, and may set `output_names`.
    """

    output_names: ClassVar[tuple[str, ...] | None] = None

    @abc.abstractmethod
    def simulate(
        self,
        names: tuple[str, ...],
        params: Float[np.ndarray, "batch dim"],
        ts: Float[np.ndarray, " times"],
    ) -> Float[np.ndarray, "batch times outputs"]:
        """Outputs of every member at the times `ts`.

        **Arguments:**

        - `names`: the (dotted) field names that the columns of `params` set.
        - `params`: physical parameter values, one row per member (float64).
        - `ts`: strictly increasing output times (float64).

        **Returns:** a float array of shape `(batch, len(ts), n_outputs)`; a
        member whose simulation failed should have non-finite entries, which
        `solve_ensemble` reports as a `SolveError` naming the member.
        """

    def with_values(self, names: tuple[str, ...], values) -> "AbstractHostModel":
        """This model with the (dotted) fields `names` set to the floats `values`."""
        return substitute(self, tuple(names), [float(v) for v in values])


_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?")


def path_parts(path: str) -> list[tuple[str, int | None]]:
    """The `(field, index)` steps of a (dotted) field path: `"road.xi[3]"` is
    field `road`, then entry 3 of its tuple field `xi`; `index` is `None` for a
    plain field. A `ValueError` for a malformed path."""
    parts = []
    for part in path.split("."):
        match = _PART.fullmatch(part)
        if match is None:
            raise ValueError(
                f"field path {path!r}: {part!r} is not a field name, optionally "
                "followed by an index into a tuple field (e.g. 'xi[3]')"
            )
        index = match.group(2)
        parts.append((match.group(1), None if index is None else int(index)))
    return parts


def get_path(model: eqx.Module, path: str):
    """The value of the (dotted) field `path` of `model` (`path_parts`)."""
    node = model
    for field, index in path_parts(path):
        node = getattr(node, field)
        if index is not None:
            node = node[index]
    return node


def resolve_path(model: eqx.Module, path: str, label: str, static_why: str):
    """The value `path` reaches in `model`, each step checked: a `ValueError`
    starting with `label` for a step into a value that is not a module, a
    missing or static field (`check_field`, with `static_why`), or an index
    into a field that is not a tuple or past its end."""
    node, where = model, type(model).__name__
    for field, index in path_parts(path):
        if not isinstance(node, eqx.Module):
            raise ValueError(
                f"{label}: {where!r} is not a module with fields, so it has no "
                f"field {field!r}"
            )
        check_field(node, field, label, where, static_why)
        node, where = getattr(node, field), f"{where}.{field}"
        if index is None:
            continue
        if not isinstance(node, tuple):
            raise ValueError(
                f"{label}: {where!r} is a {type(node).__name__}, not a tuple, so "
                f"it cannot be indexed (only a tuple field's entries can be named)"
            )
        if index >= len(node):
            raise ValueError(
                f"{label}: index {index} is out of range for {where!r}, which "
                f"holds {len(node)} entries"
            )
        node, where = node[index], f"{where}[{index}]"
    return node


def substitute(model: eqx.Module, names: tuple[str, ...], values):
    """`model` with the fields `names` replaced by the entries of `values` (an
    array or a tuple, one entry per name)."""
    return eqx.tree_at(
        lambda m: [get_path(m, name) for name in names],
        model,
        [values[i] for i in range(len(names))],
    )


# `state_shape`'s answers, by model structure and leaf shapes (bounded).
_STATE_SHAPES: dict = {}
_STATE_SHAPES_KEPT = 64


def state_shape(model: AbstractModel) -> tuple[int, ...]:
    """The shape of `model.initial_state()`, from a trace of it, remembered by
    the model's structure and leaf shapes (a trace costs milliseconds, which a
    warm `monte_carlo` or `megpc` call would pay each time)."""
    leaves, treedef = jax.tree.flatten(model)
    key = (treedef, tuple((np.shape(x), getattr(x, "dtype", type(x))) for x in leaves))
    try:
        return _STATE_SHAPES[key]
    except KeyError:
        pass
    except TypeError:  # a static field that cannot be hashed
        return jax.eval_shape(model.initial_state).shape
    if len(_STATE_SHAPES) >= _STATE_SHAPES_KEPT:
        _STATE_SHAPES.clear()
    shape = _STATE_SHAPES[key] = jax.eval_shape(model.initial_state).shape
    return shape
