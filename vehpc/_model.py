"""The model interfaces: a pure-JAX vector field, or a simulator run on the host."""

import abc
from typing import ClassVar

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array, Float, Real


class AbstractModel(eqx.Module):
    """A deterministic dynamical system `dy/dt = vector_field(t, y)`.

    Its parameters are the module's fields: uncertain parameters are named by
    field (dotted paths reach nested modules, e.g. `"road.height"`) and are
    substituted per sample or collocation node, so uncertain initial conditions
    work when `initial_state` reads fields too. Fields are differentiable.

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


def get_path(model: eqx.Module, path: str):
    """The value of the (dotted) field `path` of `model`."""
    node = model
    for part in path.split("."):
        node = getattr(node, part)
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
