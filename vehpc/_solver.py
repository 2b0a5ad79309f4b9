"""Explicit Runge-Kutta steps with their stages written out.

diffrax's `AbstractRungeKutta.step` runs the stages of any Runge-Kutta method
(explicit, implicit, IMEX, SDE) through one generic loop over a
`(stages, *state)` buffer. For an explicit method on an ODE, `StraightLineERK`
takes the same tableau and writes the stages as straight-line code, which XLA
fuses into a few loops over the state: the same method and the same dense
output. It pays for small vector fields and costs for large ones (see
`Integrator.stages`): `is_small` is the measured rule.
"""

from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
from jax.extend import core as jax_core
from jaxtyping import PyTree

# Vector fields of at most this many primitive operations (counted through
# nested jaxprs) get unrolled stages and the `(states, batch)` stacked layout.
# Measured warm on 2 CPU cores (Monte Carlo, 1000-2000 members): the quarter
# car (26-27 operations) runs 1.3-1.5x faster so; the roll-yaw vehicle on the
# rolling terrain (230) 2.3x slower, on flat ground (148) about the same.
SMALL_VECTOR_FIELD = 64


def _combine(coefficients, ks: list[PyTree]) -> PyTree | None:
    """`sum_j coefficients[j] * ks[j]`, skipping zero coefficients (None if all
    are zero)."""
    used = [j for j, c in enumerate(coefficients) if c != 0]
    if not used:
        return None
    weights = [float(coefficients[j]) for j in used]
    return jax.tree.map(
        lambda *leaves: sum(w * leaf for w, leaf in zip(weights, leaves, strict=True)),
        *[ks[j] for j in used],
    )


def _add(y0: PyTree, increment: PyTree | None) -> PyTree:
    return y0 if increment is None else jax.tree.map(jnp.add, y0, increment)


class StraightLineERK(diffrax.AbstractAdaptiveSolver):
    """The explicit Runge-Kutta method `solver` (a `diffrax.AbstractERK` with one
    `ButcherTableau`) on an ODE, with its stages unrolled.

    Same tableau, error estimate, first-same-as-last reuse and interpolation as
    `solver`; results agree with `solver`'s to rounding.
    """

    solver: diffrax.AbstractERK

    term_structure: ClassVar = diffrax.AbstractTerm

    @property
    def interpolation_cls(self):  # pyright: ignore
        return self.solver.interpolation_cls

    def order(self, terms):
        return self.solver.order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def init(self, terms, t0, t1, y0, args):
        # First same as last: the state carries f(t0, y0), the last stage of the
        # previous step.
        return terms.vf(t0, y0, args) if self.solver.tableau.fsal else None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tableau = self.solver.tableau
        control = terms.contr(t0, t1)
        if not tableau.fsal:
            f0 = terms.vf(t0, y0, args)
        elif made_jump is False:  # diffrax resolves this statically when it can
            f0 = solver_state
        else:
            fresh = terms.vf(t0, y0, args)
            f0 = jax.tree.map(
                lambda a, b: jnp.where(made_jump, a, b), fresh, solver_state
            )
        dt = t1 - t0
        f = f0
        ks = [terms.prod(f0, control)]
        y = y0
        for a_row, c in zip(tableau.a_lower, tableau.c, strict=True):
            y = _add(y0, _combine(a_row, ks))
            f = terms.vf(t0 + float(c) * dt, y, args)
            ks.append(terms.prod(f, control))
        # "Solution same as last stage": the last stage was evaluated at y1.
        y1 = y if tableau.ssal else _add(y0, _combine(tableau.b_sol, ks))
        y_error = _combine(tableau.b_error, ks)
        if y_error is None:
            y_error = jax.tree.map(jnp.zeros_like, y0)
        dense_info = dict(y0=y0, y1=y1, k=jax.tree.map(lambda *k: jnp.stack(k), *ks))
        state = f if tableau.fsal else None
        return y1, y_error, dense_info, state, diffrax.RESULTS.successful


def straight_line(solver: diffrax.AbstractSolver) -> diffrax.AbstractSolver:
    """`StraightLineERK(solver)` for an explicit single-tableau Runge-Kutta
    solver; any other solver unchanged."""
    if (
        isinstance(solver, diffrax.AbstractERK)
        and isinstance(solver.tableau, diffrax.ButcherTableau)
        and not solver.tableau.implicit
    ):
        return StraightLineERK(solver)
    return solver


def _count(jaxpr) -> int:
    total = 0
    for eqn in jaxpr.eqns:
        total += 1
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                if isinstance(sub, jax_core.ClosedJaxpr):
                    total += _count(sub.jaxpr)
                elif isinstance(sub, jax_core.Jaxpr):
                    total += _count(sub)
    return total


def primitive_count(fn, *args) -> int:
    """Number of primitive operations in `fn(*args)`, nested jaxprs included
    (traced abstractly: nothing is computed)."""
    return _count(jax.make_jaxpr(fn)(*args).jaxpr)


def is_small(vector_field, t, y) -> bool:
    """Whether the member vector field `vector_field(t, y)` is small enough for
    unrolled stages (`SMALL_VECTOR_FIELD`)."""
    return primitive_count(vector_field, t, y) <= SMALL_VECTOR_FIELD
