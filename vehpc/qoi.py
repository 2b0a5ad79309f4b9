"""Scalar quantities of interest of a trajectory, for `vehpc.Event` and the
reliability methods: `Value`, `Peak`, `RMS`, `WeightedRMS` (ISO 2631-1's
`a_w`, with its weighting `iso2631_wk`), `TimeAbove`, `FirstPassage`, any JAX
function of them (`Function`), and their arithmetic."""

from ._qoi import (
    RMS as RMS,
    AbstractQoI as AbstractQoI,
    FirstPassage as FirstPassage,
    Function as Function,
    Peak as Peak,
    TimeAbove as TimeAbove,
    Value as Value,
    WeightedRMS as WeightedRMS,
    evaluate as evaluate,
    iso2631_wk as iso2631_wk,
)
