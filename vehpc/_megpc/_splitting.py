"""The adaptive criterion of MEgPC (paper eqs 21-24) and its options."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._misc import check_int
from .._statistics import DETERMINISTIC

_RESTARTS = ("project", "deferred", "resolve")


def _fraction(name: str, value, low: float, high: float, *, open_high=True):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise TypeError(f"`{name}` must be a number, got {value!r}")
    ok = low < value < high if open_high else low < value <= high
    if not ok:
        bracket = ")" if open_high else "]"
        raise ValueError(f"`{name}` must lie in ({low}, {high}{bracket}, got {value!r}")
    return float(value)


class AdaptiveSplitting(eqx.Module):
    """Adaptive splitting of MEgPC elements during the time integration.

    **Arguments:**

    - `theta1`: the threshold of eq 22 (1e-3, the paper's): an element splits
      when `eta_k**alpha * V_k > theta1`.
    - `alpha`: the exponent of eq 22, in `(0, 1)` (0.5).
    - `theta2`: eq 24's share, in `(0, 1]` (0.5): an element is halved along the
      dimensions whose sensitivity `r_i` (eq 23) is at least `theta2` times the
      largest. Lower values split along more dimensions at once.
    - `check_every`: the criterion is checked every this many output intervals
      (a time window); `None` (default) means `len(ts) // 50`, at least 1.
    - `max_elements`: no split beyond this many elements (256), with a warning
      when it is reached.
    - `min_width`: no element is halved below this width in `u` along any
      dimension (2**-10), with a warning when it is reached.
    - `restart`: how a split element's children get their states at the split
      time, the parent's expansion at their nodes (the paper's eqs 25-27) or
      their own solves:
      - `"project"` (default): eqs 25-27 alone, as the paper and a Galerkin
        MEgPC do: one pass, no re-solve, the cheapest. The projection's error
        at a split stays in the children's trajectories, and grows with them
        where they grow (an unstable mode, a resonance).
      - `"deferred"`: projected while splitting; at the end every final
        element's nodes are solved again from the first output time
        (collocation allows it: each node is a parameter value). The
        partition's own collocation error for one more solve of the final
        partition; the splitting decisions see the projected states.
      - `"resolve"`: the children's nodes are solved again from the first
        output time at each split: exact states for the decisions too, at the
        cost of integrating the new nodes up to every split time.

    The measured costs and errors of the three are in `benchmarks/README.md`
    (`bench_megpc.py`). A state whose local standard deviation is below
    `10 * Integrator.atol` (the solver's own noise) counts as deterministic in
    an element.
    """

    theta1: float = eqx.field(default=1e-3, static=True)
    alpha: float = eqx.field(default=0.5, static=True)
    theta2: float = eqx.field(default=0.5, static=True)
    check_every: int | None = eqx.field(default=None, static=True)
    max_elements: int = eqx.field(default=256, static=True)
    min_width: float = eqx.field(default=2.0**-10, static=True)
    restart: str = eqx.field(default="project", static=True)

    def __check_init__(self):
        _fraction("theta1", self.theta1, 0.0, np.inf)
        _fraction("alpha", self.alpha, 0.0, 1.0)
        _fraction("theta2", self.theta2, 0.0, 1.0, open_high=False)
        if self.check_every is not None:
            check_int("check_every", self.check_every, 1)
        check_int("max_elements", self.max_elements, 1)
        _fraction("min_width", self.min_width, 0.0, 0.5, open_high=False)
        if self.restart not in _RESTARTS:
            raise ValueError(
                f"`restart` must be one of {_RESTARTS}, got {self.restart!r}"
            )

    def window(self, n_times: int) -> int:
        """Output intervals per window for `n_times` output times."""
        return self.check_every or max(1, n_times // 50)


class Verdict(eqx.Module):
    """Eqs 22-24 for each element: `score` (`eta_k**alpha * V_k`; 0 for inactive
    elements), the dimensions to halve (`dims`, of the state with the largest
    `eta_k`, before `min_width`), which of them are too narrow to halve
    (`narrow`), and whether the element is a candidate (`score > theta1`)."""

    score: Float[Array, " elements"]
    dims: Bool[Array, "elements dim"]
    narrow: Bool[Array, "elements dim"]
    candidate: Bool[Array, " elements"]

    def fits(
        self, count: Int[Array, ""], max_elements: int
    ) -> Bool[Array, " elements"]:
        """Candidates with a dimension left to halve whose children would fit in
        `max_elements` (alone, from `count` elements)."""
        left = self.dims & ~self.narrow
        extra = 2 ** jnp.sum(left, axis=1) - 1
        return self.candidate & jnp.any(left, axis=1) & (count + extra <= max_elements)


def verdict(
    split,
    index: np.ndarray,
    order: int,
    c: Float[Array, "elements terms states"],
    volume: Float[Array, " elements"],
    width: Float[Array, "elements dim"],
    noise: float,
) -> Verdict:
    """Eqs 21-24 from the elements' local coefficients `c` at one time, with the
    thresholds of `split` (an `AdaptiveSplitting`, or the same fields as arrays).

    `eta` (eq 21) is the share of an element's local variance held by its
    terms of the highest degree, per state; a state counts as deterministic
    (`eta = 0`) where its local variance is below `DETERMINISTIC**2` of its
    mean square or below `noise**2`. The sensitivities `r_i` (eq 23) are taken
    from the state with the largest `eta`; where all of them are zero every
    dimension is halved.
    """
    sq = c**2
    var = jnp.sum(sq[:, 1:], axis=1)
    top = index.sum(axis=1) == order
    positive = (var > DETERMINISTIC**2 * jnp.sum(sq, axis=1)) & (var > noise**2)
    if order == 0:
        positive = jnp.zeros_like(positive)
    safe = jnp.where(var > 0, var, 1.0)
    eta = jnp.where(positive, jnp.sum(sq[:, top], axis=1) / safe, 0.0)
    worst = jnp.argmax(eta, axis=1)
    eta = jnp.take_along_axis(eta, worst[:, None], axis=1)[:, 0]
    score = jnp.where(eta > 0, eta, 0.0) ** split.alpha * volume
    # (elements, terms): the worst state's squared coefficients.
    sq_worst = jnp.take_along_axis(sq, worst[:, None, None], axis=2)[..., 0]
    total = jnp.sum(jnp.where(top, sq_worst, 0.0), axis=1)
    pure = np.stack(
        [top & (index[:, i] == order) for i in range(index.shape[1])], axis=1
    )
    r = (sq_worst @ pure.astype(sq_worst.dtype)) / jnp.where(total > 0, total, 1.0)[
        :, None
    ]
    r = jnp.where((total > 0)[:, None], r, 0.0)
    dims = r >= split.theta2 * jnp.max(r, axis=1, keepdims=True)
    narrow = dims & (width / 2 < split.min_width)
    return Verdict(score, dims, narrow, score > split.theta1)
