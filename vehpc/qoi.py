"""Scalar quantities of interest of a trajectory, for `vehpc.Event` and the
reliability methods: `Value`, `Peak`, `RMS`, `TimeAbove`, `FirstPassage`, any
JAX function of them (`Function`), and their arithmetic."""

from ._qoi import (
    RMS as RMS,
    AbstractQoI as AbstractQoI,
    FirstPassage as FirstPassage,
    Function as Function,
    Peak as Peak,
    TimeAbove as TimeAbove,
    Value as Value,
    evaluate as evaluate,
)
