"""What every study shares: its report, output folder, precision, log, timing
and figures."""

import dataclasses
import pathlib
import sys
import time
import typing
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np


@typing.final
@dataclasses.dataclass(frozen=True)
class Report:
    """What a study wrote: its `report.md` and its figures.

    A frozen dataclass (host-side text and paths, not a pytree).

    **Fields:**

    - `out`: the output folder.
    - `markdown`: the whole text of `out / "report.md"`.
    - `tables`: the report's tables (with the headings that tell them apart),
      as markdown.
    - `figures`: the paths of the PNG figures written (none without matplotlib).

    `str(report)` is `report.markdown`.
    """

    out: pathlib.Path
    markdown: str = dataclasses.field(repr=False)
    tables: str = dataclasses.field(repr=False)
    figures: tuple[pathlib.Path, ...] = ()

    def __str__(self) -> str:
        return self.markdown


def write_report(
    out: pathlib.Path, markdown: str, tables: str, figures: Sequence[pathlib.Path]
) -> Report:
    """Write `markdown` to `out / "report.md"` as it is; the `Report`."""
    (out / "report.md").write_text(markdown)
    return Report(out=out, markdown=markdown, tables=tables, figures=tuple(figures))


def start_study(out: str | pathlib.Path) -> pathlib.Path:
    """Switch float64 on and create the output folder; every study's entry
    point calls it first.

    The studies compute in float64, so this sets `jax_enable_x64` for the whole
    process (and leaves it on). It is the only place in `vehpc` that changes the
    setting: importing `vehpc` or `vehpc.studies` does not.

    **Returns:** `out` as a `pathlib.Path`.
    """
    jax.config.update("jax_enable_x64", True)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def log(msg: str) -> None:
    """A progress line of a study, on stderr (one write: the lines of studies
    run in threads do not interleave)."""
    sys.stderr.write(f"{msg}\n")
    sys.stderr.flush()


def timed(fn: Callable[[], Any], repeats: int = 3) -> tuple[Any, float, float]:
    """Call `fn` once, then `repeats` more times, each until its result is ready.

    **Returns:** `(result, first, warm)`: the last result, the first call's
    seconds (compilation included) and the best of the other calls' (`inf` when
    `repeats` is 0).
    """
    t0 = time.perf_counter()
    result = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    return result, first, best_of(fn, repeats)


def best_of(fn: Callable[[], Any], repeats: int) -> float:
    """The least of `repeats` calls' seconds, each until its result is ready
    (`inf` when `repeats` is 0)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def at(ts, values, t: float) -> float:
    """`values` at the output time in `ts` nearest to `t`."""
    return float(values[int(np.argmin(np.abs(ts - t)))])


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend, or `None` without the
    `plot` extra (the reports are then written without figures)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def save_figure(fig, path: pathlib.Path, dpi: int) -> pathlib.Path:
    """Lay out, write and close a figure of a report.

    **Returns:** `path`.
    """
    import matplotlib.pyplot as plt

    fig.tight_layout()
    # tight_layout leaves a placeholder layout engine, for which savefig draws
    # the figure once more before drawing it (the layout is already set).
    fig.set_layout_engine(None)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def figure_links(figures: Sequence[pathlib.Path]) -> list[str]:
    """The report's markdown lines that show `figures` (relative links)."""
    return [f"![{f.name}]({f.name})" for f in figures]


def draw_figures(draw: Callable[..., list[pathlib.Path]], *args) -> list[pathlib.Path]:
    """`draw(plt, *args)`, the paths of the figures it wrote, with `plt`
    matplotlib's pyplot; none without the `plot` extra."""
    plt = pyplot()
    if plt is None:
        return []
    return draw(plt, *args)


def finish_report(
    out: pathlib.Path,
    lines: Sequence[str],
    tables: str,
    figures: Sequence[pathlib.Path],
) -> Report:
    """Write `lines`, then the links to `figures`, one a line, as the report."""
    markdown = "\n".join([*lines, *figure_links(figures)]) + "\n"
    return write_report(out, markdown, tables, figures)
