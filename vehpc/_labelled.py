"""Results as labelled arrays and tidy tables (the `labelled` extra: xarray,
pandas): `to_xarray` and `to_dataframe` of `GPCResult`, `MEgPCResult` and
`MonteCarloResult`.

Dimensions `time` (the output times) and `state` (the model's `state_names`,
else `"0"`, `"1"`, ...); a gPC result adds its coefficients along `term`
(each term's multi-index, e.g. `"ks^1 ku^2"`). The statistics are the
result's own (`mean`, `var`, `std`), copied to the host.
"""

import numpy as np


def _need(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(
            f"labelled results need {module}: pip install 'vehpc[labelled]'"
        ) from None


def _states(result, n_states: int) -> list[str]:
    names = result.state_names
    return list(names) if names is not None else [str(i) for i in range(n_states)]


def _terms(result) -> list[str]:
    names = result.names
    return [
        " ".join(f"{names[i]}^{d}" for i, d in enumerate(row) if d) or "1"
        for row in result.basis.multiindex.tolist()
    ]


def to_xarray(result):
    """`result`'s statistics as an `xarray.Dataset` (dims `time`, `state`; a
    gPC result's `coefficients` along `term` too), with the method and the
    inputs' names as attributes."""
    xr = _need("xarray")
    mean = np.asarray(result.mean)
    coords = {"time": np.asarray(result.ts), "state": _states(result, mean.shape[-1])}
    dims = ("time", "state")
    data = {
        "mean": (dims, mean),
        "var": (dims, np.asarray(result.var)),
        "std": (dims, np.asarray(result.std)),
    }
    attrs = {"method": type(result).__name__, "inputs": list(result.names)}
    coefficients = getattr(result, "coefficients", None)  # none for Monte Carlo
    if coefficients is None:
        attrs["samples"] = result.n
    elif np.ndim(coefficients) == 3:  # gPC: (terms, times, states)
        coords["term"] = _terms(result)
        data["coefficients"] = (("term", *dims), np.asarray(coefficients))
    else:  # MEgPC: (elements, terms, times, states)
        attrs["elements"] = int(np.shape(coefficients)[0])
    return xr.Dataset(data, coords=coords, attrs=attrs)


def to_dataframe(result):
    """`result`'s statistics as a tidy `pandas.DataFrame`: one row per time and
    state, columns `time`, `state`, `mean`, `var`, `std`."""
    pd = _need("pandas")
    mean = np.asarray(result.mean)
    n_times, n_states = mean.shape
    return pd.DataFrame(
        {
            "time": np.repeat(np.asarray(result.ts), n_states),
            "state": np.tile(_states(result, n_states), n_times),
            "mean": mean.ravel(),
            "var": np.asarray(result.var).ravel(),
            "std": np.asarray(result.std).ravel(),
        }
    )
