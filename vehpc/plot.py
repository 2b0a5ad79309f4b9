"""Figures of results (the `plot` extra: matplotlib).

Each function draws into `ax` (a new figure's axes if `None`) and returns the
axes. States are chosen by name (the model's `state_names`) or index, as
`result.sel` takes them; times are the result's output times.

- `bands`: the mean over time with a band of `sigmas` standard deviations, or
  between two quantiles.
- `compare`: one statistic of several results over time (e.g. Monte Carlo,
  gPC and MEgPC against a reference), the paper's figures 3-7.
- `fan`: Monte Carlo's kept trajectories.
- `sobol`: first-order (or total) Sobol indices over time, stacked.
- `elements`: an adaptive MEgPC run's element count over time.
- `partition`: MEgPC's elements as boxes in two dimensions of the unit cube of
  probabilities.
"""

import numpy as np

__all__ = ["bands", "compare", "elements", "fan", "partition", "sobol"]


def _axes(ax):
    if ax is not None:
        return ax
    try:
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError(
            "vehpc.plot needs matplotlib: pip install 'vehpc[plot]'"
        ) from None
    return plt.subplots()[1]


def _column(result, state) -> int:
    """The position of one `state` (a name or an index) in `result`'s states."""
    from ._statistics import state_positions

    if isinstance(state, (list, tuple)):
        raise TypeError("a figure draws one state: give a name or an index")
    return int(state_positions(result.state_names, state, result.mean.shape[-1])[0][0])


def _label(result, column: int) -> str:
    names = result.state_names
    return names[column] if names is not None else f"state {column}"


_STATISTICS = ("mean", "std", "var")


def _statistic(result, stat: str, column: int) -> np.ndarray:
    if stat not in _STATISTICS:
        raise ValueError(f"`stat` must be one of {_STATISTICS}, got {stat!r}")
    return np.asarray(getattr(result, stat))[:, column]


def bands(
    result,
    state=0,
    *,
    sigmas: float = 2.0,
    quantiles: tuple[float, float] | None = None,
    key=None,
    ax=None,
    label: str | None = None,
    **style,
):
    """The mean of `state` over time and a band around it: `mean +- sigmas
    std`, or between the `quantiles` `(low, high)` (`result.quantile`; gPC and
    MEgPC sample their surrogate with `key`)."""
    ax = _axes(ax)
    j = _column(result, state)
    ts, mean = np.asarray(result.ts), _statistic(result, "mean", j)
    if quantiles is None:
        std = _statistic(result, "std", j)
        low, high = mean - sigmas * std, mean + sigmas * std
        band = f"+- {sigmas:g} std"
    else:
        levels = np.asarray(quantiles, float)
        q = result.quantile(levels) if key is None else result.quantile(levels, key=key)
        low, high = (np.asarray(q)[k, :, j] for k in (0, 1))
        band = f"{quantiles[0]:g}-{quantiles[1]:g} quantiles"
    (line,) = ax.plot(ts, mean, label=label or "mean", **style)
    ax.fill_between(ts, low, high, color=line.get_color(), alpha=0.25, label=band)
    ax.set_xlabel("t")
    ax.set_ylabel(_label(result, j))
    return ax


def compare(results: dict, state=0, *, stat: str = "std", reference=None, ax=None):
    """`stat` (`"mean"`, `"std"` or `"var"`) of `state` over time for each of
    `results` (label -> result), and of `reference` (dotted, black) if given."""
    ax = _axes(ax)
    styles = ("-", "--", "-.", (0, (3, 1, 1, 1, 1, 1)))
    for k, (name, result) in enumerate(results.items()):
        j = _column(result, state)
        values = _statistic(result, stat, j)
        ax.plot(np.asarray(result.ts), values, linestyle=styles[k % 4], label=name)
    if reference is not None:
        j = _column(reference, state)
        values = _statistic(reference, stat, j)
        ax.plot(np.asarray(reference.ts), values, ":", color="k", label="reference")
    first = reference if reference is not None else next(iter(results.values()))
    ax.set_xlabel("t")
    ax.set_ylabel(f"{stat}({_label(first, _column(first, state))})")
    ax.legend()
    return ax


def fan(result, state=0, *, ax=None, **style):
    """Monte Carlo's kept trajectories of `state` (`keep_trajectories`)."""
    if getattr(result, "trajectories", None) is None:
        raise ValueError(
            "a fan needs trajectories: run monte_carlo with keep_trajectories=m"
        )
    ax = _axes(ax)
    j = _column(result, state)
    style = {"lw": 0.6, "alpha": 0.6, "color": "C0", **style}
    ax.plot(np.asarray(result.ts), np.asarray(result.trajectories)[:, :, j].T, **style)
    ax.set_xlabel("t")
    ax.set_ylabel(_label(result, j))
    return ax


def sobol(result, state=0, *, kind: str = "first", ax=None):
    """Each input's first-order (`kind="first"`) or total (`"total"`) Sobol
    index of `state` over time, stacked (first-order indices sum to at most
    1; the gap above them is the inputs' interactions)."""
    if kind not in ("first", "total"):
        raise ValueError(f"`kind` must be 'first' or 'total', got {kind!r}")
    ax = _axes(ax)
    j = _column(result, state)
    indices = getattr(result.sobol(), kind)
    names = list(indices)
    values = np.stack([np.asarray(indices[n])[:, j] for n in names])
    ax.stackplot(np.asarray(result.ts), values, labels=names, alpha=0.8)
    ax.set_xlabel("t")
    ax.set_ylabel(f"{kind}-order Sobol index of {_label(result, j)}")
    ax.legend(loc="upper left")
    return ax


def elements(result, *, ax=None, **style):
    """An MEgPC result's element count over time (`n_elements`)."""
    ax = _axes(ax)
    ax.step(np.asarray(result.ts), np.asarray(result.n_elements), where="post", **style)
    ax.set_xlabel("t")
    ax.set_ylabel("elements")
    return ax


def partition(result, dims: tuple[int, int] = (0, 1), *, ax=None, **style):
    """MEgPC's final elements as boxes in dimensions `dims` of the unit cube of
    probabilities (the germs' CDFs), named after the inputs."""
    import matplotlib.patches

    ax = _axes(ax)
    i, k = dims
    style = {"fill": False, "lw": 0.8, **style}
    for e in result.elements:
        low, high = np.asarray(e.low), np.asarray(e.high)
        ax.add_patch(
            matplotlib.patches.Rectangle(
                (low[i], low[k]), high[i] - low[i], high[k] - low[k], **style
            )
        )
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.0)
    ax.set_aspect("equal")
    ax.set_xlabel(f"u({result.names[i]})")
    ax.set_ylabel(f"u({result.names[k]})")
    return ax
