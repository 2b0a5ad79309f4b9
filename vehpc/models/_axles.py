"""What the ride models with two axles share: their parameter checks and the
rear wheels' delay."""

import numpy as np

from .._misc import is_traced


def check_positive(model, names: tuple[str, ...]) -> None:
    """A `ValueError` naming the first concrete field of `names` that is not
    positive (`None` fields are skipped)."""
    for name in names:
        value = getattr(model, name)
        if value is not None and not is_traced(value):
            if not np.all(np.asarray(value, float) > 0):
                raise ValueError(f"`{name}` must be positive, got {value!r}")


def check_speed(model, road, what: str) -> None:
    """`model.speed` or, when it is `None`, the road's own: a `ValueError` when
    neither is given or when both are concrete and differ."""
    own = getattr(road, "speed", None)
    name = type(model).__name__
    if model.speed is None and own is None:
        raise ValueError(
            f"{name} needs `speed` (the rear wheels meet the road (a + b) / speed "
            f"later): its {what} {type(road).__name__} has none"
        )
    if (
        model.speed is not None
        and own is not None
        and not (is_traced(model.speed) or is_traced(own))
        and float(model.speed) != float(own)
    ):
        raise ValueError(
            f"`speed` {model.speed!r} differs from the road's {own!r}: give one"
        )


def rear_delay(model, road):
    """The rear wheels' delay `(a + b) / speed` (s)."""
    speed = road.speed if model.speed is None else model.speed
    return (model.a + model.b) / speed
