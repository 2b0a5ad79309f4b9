"""Scalar quantities of interest of a trajectory (the value at a time, a peak,
an RMS, the time above a threshold, a first passage), composable by arithmetic.

Each is a function of the output times `ts`, one member's trajectory `ys`
`(times, states)` and its model; between output times a trajectory is read as
piecewise linear, so the quantities are those of the saved outputs (choose
`ts` fine enough for a peak or a crossing). `vehpc.Event` and `gpc(...,
qoi=...)` evaluate them inside the compiled ensemble solve.
"""

import abc
import math
import operator
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._misc import check_int, is_traced
from ._model import AbstractModel, state_shape, substitute


class AbstractQoI(eqx.Module):
    """A scalar of one trajectory: `qoi(ts, ys, model)` with `ts` `(times,)`,
    `ys` `(times, states)` and the member's model (for outputs computed from
    its fields). QoIs combine with `+ - * /`, with numbers or each other
    (`Peak(0) - Peak(2)`), and `abs()`.

    The series a QoI reads, its `output`, is a state index or a model output
    `output(model, t, y) -> scalar`, such as
    `vehpc.models.RollYawVehicle.load_transfer_ratio`."""

    @abc.abstractmethod
    def __call__(
        self,
        ts: Float[Array, " times"],
        ys: Float[Array, "times states"],
        model: AbstractModel | None = None,
    ) -> Float[Array, ""]:
        """The quantity of the trajectory `ys` saved at `ts` of the member
        `model` (needed by model outputs)."""

    def check(self, ts: np.ndarray, n_states: int) -> None:
        """Raise `ValueError` if the QoI does not fit output times `ts` and
        `n_states` states (called with concrete values before compiling)."""

    def bind(self, ts: np.ndarray) -> "AbstractQoI":
        """This QoI with what it needs of the concrete output times `ts` fixed
        (static) for the compiled solve, where `ts` is traced; itself by
        default."""
        return self

    def __add__(self, other):
        return _Combined("+", self, _qoi(other))

    def __radd__(self, other):
        return _Combined("+", _qoi(other), self)

    def __sub__(self, other):
        return _Combined("-", self, _qoi(other))

    def __rsub__(self, other):
        return _Combined("-", _qoi(other), self)

    def __mul__(self, other):
        return _Combined("*", self, _qoi(other))

    def __rmul__(self, other):
        return _Combined("*", _qoi(other), self)

    def __truediv__(self, other):
        return _Combined("/", self, _qoi(other))

    def __rtruediv__(self, other):
        return _Combined("/", _qoi(other), self)

    def __neg__(self):
        return _Combined("*", _Constant(-1.0), self)

    def __abs__(self):
        return Function(jnp.abs, self)


def _qoi(x) -> AbstractQoI:
    if isinstance(x, AbstractQoI):
        return x
    if isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool):
        return _Constant(float(x))
    raise TypeError(
        f"a QoI combines with numbers or other QoIs, got {type(x).__name__}"
    )


_OPERATORS = {
    "+": operator.add,
    "-": operator.sub,
    "*": operator.mul,
    "/": operator.truediv,
}


class _Constant(AbstractQoI):
    value: float = eqx.field(static=True)

    def __call__(self, ts, ys, model=None):
        return jnp.asarray(self.value, ys.dtype)


class _Combined(AbstractQoI):
    op: str = eqx.field(static=True)
    left: AbstractQoI
    right: AbstractQoI

    def __call__(self, ts, ys, model=None):
        return _OPERATORS[self.op](self.left(ts, ys, model), self.right(ts, ys, model))

    def check(self, ts, n_states):
        self.left.check(ts, n_states)
        self.right.check(ts, n_states)

    def bind(self, ts):
        return _Combined(self.op, self.left.bind(ts), self.right.bind(ts))


class Function(AbstractQoI):
    """`fn(*(q(ts, ys, model) for q in qois))`: a JAX function of other QoIs'
    values, or with no `qois`, `fn(ts, ys)` of the trajectory itself (a
    scalar)."""

    fn: Callable = eqx.field(static=True)
    qois: tuple[AbstractQoI, ...]

    def __init__(self, fn: Callable, *qois: AbstractQoI):
        if not callable(fn):
            raise TypeError(f"`fn` must be callable, got {type(fn).__name__}")
        self.fn = fn
        self.qois = tuple(_qoi(q) for q in qois)

    def __call__(self, ts, ys, model=None):
        if not self.qois:
            return jnp.asarray(self.fn(ts, ys))
        return jnp.asarray(self.fn(*(q(ts, ys, model) for q in self.qois)))

    def check(self, ts, n_states):
        for q in self.qois:
            q.check(ts, n_states)

    def bind(self, ts):
        return Function(self.fn, *(q.bind(ts) for q in self.qois))


def _output(output) -> int | Callable:
    if callable(output):
        return output
    try:
        return check_int("output", output, 0)
    except TypeError:
        raise TypeError(
            "`output` must be a state index (int) or a model output "
            f"`fn(model, t, y)`, got {output!r}"
        ) from None


def _check_output(output, n_states: int) -> None:
    if not callable(output) and output >= n_states:
        raise ValueError(f"`output` must be below the {n_states} states, got {output}")


def _series(output, ts, ys, model) -> Float[Array, " times"]:
    """The state `output`, or the model output `output(model, t, y)`, at every
    output time."""
    if not callable(output):
        return ys[:, output]
    if model is None:
        raise ValueError(
            f"the model output {getattr(output, '__qualname__', output)} needs "
            "the member's model: call the QoI as qoi(ts, ys, model)"
        )
    return jax.vmap(lambda t, y: output(model, t, y))(ts, ys)


def _check_time(name: str, t, ts: np.ndarray) -> None:
    if t is not None and not ts[0] <= t <= ts[-1]:
        raise ValueError(
            f"`{name}` must lie within the output times [{ts[0]:g}, {ts[-1]:g}], "
            f"got {t:g}"
        )


def _time(name: str, t) -> float | None:
    if t is None:
        return None
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
        raise TypeError(f"`{name}` must be a number or None, got {t!r}")
    return float(t)


class _AbstractWindowed(AbstractQoI):
    """A QoI of one output over the output times in `[start, stop]`."""

    output: eqx.AbstractVar[int | Callable]
    start: eqx.AbstractVar[float | None]
    stop: eqx.AbstractVar[float | None]

    def _init_window(self, output, start, stop):
        self.output = _output(output)
        self.start = _time("start", start)
        self.stop = _time("stop", stop)
        if self.start is not None and self.stop is not None:
            if self.stop <= self.start:
                raise ValueError(
                    f"`stop` must be after `start`, got [{self.start}, {self.stop}]"
                )

    def _inside(self, ts):
        inside = jnp.ones(ts.shape, bool)
        if self.start is not None:
            inside = inside & (ts >= self.start)
        if self.stop is not None:
            inside = inside & (ts <= self.stop)
        return inside

    def check(self, ts, n_states):
        _check_output(self.output, n_states)
        _check_time("start", self.start, ts)
        _check_time("stop", self.stop, ts)
        inside = np.ones(ts.shape, bool)
        if self.start is not None:
            inside &= ts >= self.start
        if self.stop is not None:
            inside &= ts <= self.stop
        if inside.sum() < 2:
            raise ValueError(
                f"the window [{self.start}, {self.stop}] holds {inside.sum()} "
                "output time(s); it needs at least 2"
            )


class Value(AbstractQoI):
    """The output `output` (a state index or a model output) at time `time`,
    linearly interpolated between the output times."""

    output: int | Callable = eqx.field(static=True)
    time: float = eqx.field(static=True)

    def __init__(self, output: int | Callable, time: float):
        self.output = _output(output)
        t = _time("time", time)
        if t is None:
            raise TypeError("`time` must be a number, got None")
        self.time = t

    def __call__(self, ts, ys, model=None):
        y = _series(self.output, ts, ys, model)
        return jnp.interp(jnp.asarray(self.time, ts.dtype), ts, y)

    def check(self, ts, n_states):
        _check_output(self.output, n_states)
        _check_time("time", self.time, ts)


class Peak(_AbstractWindowed):
    """The largest value of the output (a state index or a model output; of
    its magnitude with `absolute`) over the output times in `[start, stop]`
    (the whole run by default)."""

    output: int | Callable = eqx.field(static=True)
    start: float | None = eqx.field(static=True)
    stop: float | None = eqx.field(static=True)
    absolute: bool = eqx.field(static=True)

    def __init__(
        self,
        output: int | Callable,
        start: float | None = None,
        stop: float | None = None,
        *,
        absolute: bool = False,
    ):
        self._init_window(output, start, stop)
        self.absolute = bool(absolute)

    def __call__(self, ts, ys, model=None):
        y = _series(self.output, ts, ys, model)
        if self.absolute:
            y = jnp.abs(y)
        return jnp.max(jnp.where(self._inside(ts), y, -jnp.inf))


class RMS(_AbstractWindowed):
    """The root mean square of the output over `[start, stop]` (the whole run
    by default): `sqrt(integral y^2 dt / length)` by the trapezoidal rule on
    the output times inside the window."""

    output: int | Callable = eqx.field(static=True)
    start: float | None = eqx.field(static=True)
    stop: float | None = eqx.field(static=True)

    def __init__(self, output: int | Callable, start: float | None = None, stop=None):
        self._init_window(output, start, stop)

    def __call__(self, ts, ys, model=None):
        inside = self._inside(ts)
        both = inside[1:] & inside[:-1]
        y2 = _series(self.output, ts, ys, model) ** 2
        dt = jnp.where(both, jnp.diff(ts), 0.0)
        area = jnp.sum(0.5 * (y2[1:] + y2[:-1]) * dt)
        return jnp.sqrt(area / jnp.sum(dt))


def iso2631_wk(f: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """ISO 2631-1's frequency weighting Wk (vertical whole-body vibration, seat
    surface) at frequencies `f` in Hz: the modulus of the standard's filter
    (Annex A), the band limits (second-order Butterworth high pass at 0.4 Hz,
    low pass at 100 Hz), the acceleration-velocity transition (12.5 Hz, Q
    0.63) and the upward step (2.37 Hz and 3.35 Hz, Q 0.91)."""
    f = jnp.asarray(f, float)
    p = jax.lax.complex(jnp.zeros_like(f), 2 * jnp.pi * f)
    w1, w2, w3, w4, w5, w6 = (
        2 * math.pi * x for x in (0.4, 100, 12.5, 12.5, 2.37, 3.35)
    )
    q4, q5, q6 = 0.63, 0.91, 0.91
    zero = f == 0
    safe = jnp.where(zero, 1.0 + 0j, p)
    high = 1 / (1 + math.sqrt(2.0) * w1 / safe + (w1 / safe) ** 2)
    low = 1 / (1 + math.sqrt(2.0) * p / w2 + (p / w2) ** 2)
    transition = (1 + p / w3) / (1 + p / (q4 * w4) + (p / w4) ** 2)
    step = (1 + p / (q5 * w5) + (p / w5) ** 2) / (1 + p / (q6 * w6) + (p / w6) ** 2)
    gain = jnp.abs(high * low * transition * step) * (w5 / w6) ** 2
    return jnp.where(zero, 0.0, gain)


class WeightedRMS(_AbstractWindowed):
    """The frequency-weighted RMS of the output over `[start, stop]` (the
    whole run by default), ISO 2631-1's `a_w` for an acceleration output: the
    output less its mean over the window, weighted in frequency by
    `iso2631_wk` through the discrete Fourier transform of the window's
    output times, which must be equally spaced. Exact for a window of whole
    periods of each component; otherwise the window's edges leak, as any
    finite record does."""

    output: int | Callable = eqx.field(static=True)
    start: float | None = eqx.field(static=True)
    stop: float | None = eqx.field(static=True)
    # The window's first index and last + 1 in the output times (`bind`).
    window: tuple[int, int] | None = eqx.field(static=True)

    def __init__(
        self,
        output: int | Callable,
        start: float | None = None,
        stop=None,
        *,
        window: tuple[int, int] | None = None,
    ):
        self._init_window(output, start, stop)
        self.window = window

    def bind(self, ts):
        inside = np.flatnonzero(np.asarray(self._inside(np.asarray(ts))))
        if inside.size < 2:
            raise ValueError(
                f"the window [{self.start}, {self.stop}] holds {inside.size} "
                "output time(s); it needs at least 2"
            )
        window = (int(inside[0]), int(inside[-1]) + 1)
        return WeightedRMS(self.output, self.start, self.stop, window=window)

    def __call__(self, ts, ys, model=None):
        if self.window is None:
            if is_traced(ts):
                raise ValueError(
                    "WeightedRMS needs concrete output times to cut its window; "
                    "`bind(ts)` it first (vehpc's methods do)"
                )
            return self.bind(ts)(ts, ys, model)
        y = _series(self.output, ts, ys, model)[self.window[0] : self.window[1]]
        n = y.shape[0]
        spectrum = jnp.fft.rfft(y - jnp.mean(y))
        f = jnp.arange(spectrum.shape[0], dtype=y.dtype) / (n * (ts[1] - ts[0]))
        power = (iso2631_wk(f) * jnp.abs(spectrum)) ** 2
        # Parseval over the two-sided spectrum: interior bins count twice.
        bins = np.arange(power.shape[0])
        twice = np.where((bins == 0) | (2 * bins == n), 1.0, 2.0)
        return jnp.sqrt(jnp.sum(twice * power)) / n

    def check(self, ts, n_states):
        super().check(ts, n_states)
        step = np.diff(ts)
        if not np.allclose(step, step[0], rtol=1e-9, atol=0.0):
            raise ValueError(
                "WeightedRMS needs equally spaced output times (a discrete "
                f"Fourier transform); their spacing ranges {step.min():g} to "
                f"{step.max():g}"
            )


class TimeAbove(_AbstractWindowed):
    """The time the output spends above `threshold` within `[start, stop]`,
    its piecewise linear interpolant's crossings solved exactly."""

    output: int | Callable = eqx.field(static=True)
    threshold: Float[Array, ""]
    start: float | None = eqx.field(static=True)
    stop: float | None = eqx.field(static=True)

    def __init__(self, output: int | Callable, threshold: float, start=None, stop=None):
        self._init_window(output, start, stop)
        self.threshold = jnp.asarray(threshold, float)

    def __call__(self, ts, ys, model=None):
        inside = self._inside(ts)
        both = inside[1:] & inside[:-1]
        y = _series(self.output, ts, ys, model) - self.threshold
        a, b = y[:-1], y[1:]
        mixed = (a > 0) != (b > 0)
        gap = jnp.where(mixed, jnp.abs(a - b), 1.0)
        share = jnp.where(mixed, jnp.maximum(a, b) / gap, jnp.where(a > 0, 1.0, 0.0))
        return jnp.sum(jnp.where(both, share * jnp.diff(ts), 0.0))


class FirstPassage(AbstractQoI):
    """The first time the output exceeds `threshold` (the linear interpolant's
    crossing), `ts[0]` if it starts above, and `ts[-1]` if it never does (the
    passage time censored at the end of the run)."""

    output: int | Callable = eqx.field(static=True)
    threshold: Float[Array, ""]

    def __init__(self, output: int | Callable, threshold: float):
        self.output = _output(output)
        self.threshold = jnp.asarray(threshold, float)

    def __call__(self, ts, ys, model=None):
        y = _series(self.output, ts, ys, model) - self.threshold
        above = y > 0
        # The first crossing interval [k, k + 1]: y_k <= 0 < y_(k+1).
        up = ~above[:-1] & above[1:]
        k = jnp.argmax(up)
        a, b = y[k], y[k + 1]
        crossing = ts[k] + (ts[k + 1] - ts[k]) * (-a) / jnp.where(up[k], b - a, 1.0)
        passed = jnp.where(jnp.any(up), crossing, ts[-1])
        return jnp.where(above[0], ts[0], passed)

    def check(self, ts, n_states):
        _check_output(self.output, n_states)


def member_values(
    ys: Float[Array, "batch times states"], args
) -> Float[Array, " batch"]:
    """Each member's QoI, of its trajectory and its own model: `args` is `(qoi,
    ts, model, names, columns)`, the members' models being `model` with the
    fields `names` set from the parameter `columns`. A reduction of
    `solve_ensemble(..., reduce_at_times=False)`."""
    qoi, ts, model, names, columns = args

    def one(y, values):
        return qoi(ts, y, substitute(model, names, values))

    return jax.vmap(one)(ys, columns)


def checked_qoi(qoi, problem) -> AbstractQoI:
    """`qoi` as an `AbstractQoI` checked against `problem`'s output times and
    state count (before anything is compiled), and bound to the times."""
    qoi = qoi_of(qoi)
    ts = np.asarray(problem.ts)
    qoi.check(ts, int(np.prod(state_shape(problem.model))))
    return qoi.bind(ts)


def qoi_of(qoi) -> AbstractQoI:
    """`qoi` as an `AbstractQoI`, or a `TypeError` saying what was expected."""
    if isinstance(qoi, AbstractQoI):
        return qoi
    raise TypeError(
        "`qoi` must be a vehpc.qoi quantity (e.g. vehpc.qoi.Peak(0), or "
        f"vehpc.qoi.Function(fn) of the trajectory), got {type(qoi).__name__}"
    )


def evaluate(
    qoi: AbstractQoI,
    ts: Float[ArrayLike, " times"],
    ys: Float[ArrayLike, "..."],
    model: AbstractModel | None = None,
) -> Float[Array, "..."]:
    """`qoi` of one trajectory `(times, states)` or a batch `(*batch, times,
    states)` of the one `model`."""
    ts, ys = jnp.asarray(ts), jnp.asarray(ys)
    fn = qoi
    for _ in range(ys.ndim - 2):
        fn = jax.vmap(fn, in_axes=(None, 0, None))
    return fn(ts, ys, model)
