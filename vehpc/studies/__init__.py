"""The paper's studies and the design study, on top of `vehpc`.

Each study runs its methods, writes `report.md` and PNG figures (with the `plot`
extra) into an output folder, and returns a `Report`; `vehpc.studies.cli` is the
`vehpc` command line. The core never imports this package.

The studies compute in float64: each entry point switches `jax_enable_x64` on
for the whole process (in `start_study`, the one place that does); importing
`vehpc.studies` changes no setting.
"""

from ._report import Report as Report
