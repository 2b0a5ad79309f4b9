"""Progress meters for long Monte Carlo and MEgPC runs (host side).

`monte_carlo(..., progress=...)` and adaptive `megpc(..., progress=...)` take a
meter object, as diffrax's `diffeqsolve(..., progress_meter=...)` does, or a
bool: `True` for `TextProgressMeter()`, `False` for `NoProgressMeter()`. The
meter is called on the host between compiled chunks (Monte Carlo) or from a
callback at each checked window (MEgPC), so it never enters a compiled program.
"""

import abc
import sys
import time
from typing import Any

import equinox as eqx

from ._misc import check_int


class AbstractProgressMeter(eqx.Module):
    """Shows how far a run has got.

    A run calls `state = meter.start(label, total)`, then
    `meter.update(state, done, detail)` any number of times with `done` rising
    to `total` (samples, or simulated seconds), then `meter.close(state)`.
    """

    @abc.abstractmethod
    def start(self, label: str, total: float) -> Any:
        """Begin showing the run `label` of `total` units; returns its state."""

    @abc.abstractmethod
    def update(self, state: Any, done: float, detail: str = "") -> None:
        """`done` units of the total are complete; `detail` says what they are."""

    @abc.abstractmethod
    def close(self, state: Any) -> None:
        """The run has ended (also after an error)."""


class NoProgressMeter(AbstractProgressMeter):
    """Shows nothing (the default)."""

    def start(self, label: str, total: float) -> None:
        return None

    def update(self, state: None, done: float, detail: str = "") -> None:
        pass

    def close(self, state: None) -> None:
        pass


class _Text:
    def __init__(self, label: str, total: float):
        self.label, self.total, self.t0 = label, float(total), time.perf_counter()


class TextProgressMeter(AbstractProgressMeter):
    """`label [#####-----]  50%  detail  12.3 s`, redrawn in place on stderr.

    **Arguments:**

    - `width`: characters of the bar (30).
    """

    width: int = eqx.field(default=30, static=True)

    def __check_init__(self):
        check_int("width", self.width, 1)

    def start(self, label: str, total: float) -> _Text:
        return _Text(label, total)

    def update(self, state: _Text, done: float, detail: str = "") -> None:
        share = min(max(done / state.total, 0.0), 1.0) if state.total > 0 else 1.0
        filled = int(round(share * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        elapsed = time.perf_counter() - state.t0
        print(
            f"\r{state.label} [{bar}] {share:4.0%}  {detail}  {elapsed:.1f} s",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def close(self, state: _Text) -> None:
        print(file=sys.stderr, flush=True)


class TqdmProgressMeter(AbstractProgressMeter):
    """A `tqdm` bar (in a notebook, its widget); needs the `tqdm` package."""

    def __check_init__(self):
        try:
            import tqdm.auto  # noqa: F401
        except ImportError:
            raise ImportError(
                "TqdmProgressMeter needs the `tqdm` package (pip install tqdm); "
                "TextProgressMeter() needs nothing"
            ) from None

    def start(self, label: str, total: float):
        import tqdm.auto

        bar = tqdm.auto.tqdm(total=float(total), desc=label, unit_scale=True)
        bar.done = 0.0
        return bar

    def update(self, state, done: float, detail: str = "") -> None:
        state.update(float(done) - state.done)
        state.done = float(done)
        state.set_postfix_str(detail, refresh=False)

    def close(self, state) -> None:
        state.close()


def progress_meter_of(progress: bool | AbstractProgressMeter) -> AbstractProgressMeter:
    """The meter for a `progress` argument: a meter, or `True`/`False`."""
    if isinstance(progress, AbstractProgressMeter):
        return progress
    if isinstance(progress, bool):
        return TextProgressMeter() if progress else NoProgressMeter()
    raise TypeError(
        "`progress` must be True, False or a progress meter such as "
        f"vehpc.TextProgressMeter(), got {progress!r}"
    )
