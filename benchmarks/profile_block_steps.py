"""What the stacked solves of adaptive MEgPC's window loop cost (warm, one core).

Two tables for one quarter-car case (Table 2 sine/normal by default):

1. One stacked solve through the loop's 50 windows (`vehpc._ensemble.
   trajectories`, as `_adaptive._solve` calls it), by members, saving every
   output time as the loop does, or each window's end only (the two timed
   in turn): milliseconds, steps, and microseconds a step.
2. The window loop itself (`_Loop.run`, no checks, so no splits) over a fixed
   partition, the first 32 of the adaptive run's final elements: as it is,
   with its solve saving each window's end only, and with no solve at all
   (the states held). Each variant is compiled on its own, and the three
   are timed in turn (medians).

    .venv/bin/python benchmarks/profile_block_steps.py [CASE] [--repeats N]

CASE is `variant/road/inputs` of `vehpc.studies.quarter_car_problem`.
"""

import argparse
import types

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import table, times_of_each  # noqa: E402

import vehpc as vp  # noqa: E402
from vehpc._ensemble import initial_states, trajectories  # noqa: E402
from vehpc._megpc import _adaptive  # noqa: E402
from vehpc._progress import NoProgressMeter  # noqa: E402
from vehpc.studies import quarter_car_problem  # noqa: E402
from vehpc.studies._quarter_car import MEGPC  # noqa: E402

MEMBERS = (10, 20, 40, 80, 160, 320)


def _medians_ms(fns: dict, repeats: int) -> dict:
    """Median milliseconds of each callable in `fns`, called in turn."""
    times = times_of_each(fns, repeats)
    return {name: float(np.median(t)) * 1e3 for name, t in times.items()}


def _members(problem, n: int):
    """`n` members spread over the standard inputs (a diagonal of the cube,
    every other axis reversed)."""
    x = np.linspace(-0.9, 0.9, n)
    xi = np.stack([x[:: (-1) ** k] for k in range(problem.dim)], axis=1)
    return tuple(jnp.asarray(c) for c in problem.from_standard_columns(xi))


def _window_solve(problem, n: int, every: bool):
    """One stacked solve of `n` members through the loop's windows, saving
    every output time (`every`) or each window's end: a call, and its steps."""
    ts = jnp.asarray(problem.ts)
    width = MEGPC.window(ts.shape[0])
    n_windows = (ts.shape[0] - 1) // width
    model, names, integrator = problem.model, problem.names, problem.integrator
    columns = _members(problem, n)

    @jax.jit
    def solve(columns):
        def window(k, carry):
            y, steps, dt = carry
            w = jax.lax.dynamic_slice(ts, (k * width,), (width + 1,))
            saved = w if every else w[jnp.asarray([0, width])]
            span = w[-1] - w[0]
            first = jnp.where(dt > 0, dt, span / 100)
            ys, _, stats = trajectories(
                model, names, columns, saved, integrator, y, dt0=first
            )
            accepted = jnp.maximum(stats["num_accepted_steps"], 1)
            return ys[:, -1], steps + stats["num_steps"], span / accepted

        y0 = initial_states(model, names, columns)
        start = (y0, jnp.asarray(0), jnp.asarray(0.0, ts.dtype))
        return jax.lax.fori_loop(0, n_windows, window, start)

    steps = int(jax.block_until_ready(solve(columns))[1])
    return lambda: jax.block_until_ready(solve(columns)), steps


def _ends_only(model, names, columns, window, integrator, y0, dt0=None):
    """`trajectories` saving the window's end only (the rest: its start)."""
    ends = window[jnp.asarray([0, window.shape[0] - 1])]
    ys, ok, stats = trajectories(model, names, columns, ends, integrator, y0, dt0=dt0)
    held = jnp.broadcast_to(ys[:, :1], (ys.shape[0], window.shape[0] - 1, ys.shape[2]))
    return jnp.concatenate([held, ys[:, 1:]], axis=1), ok, stats


def _no_solve(model, names, columns, window, integrator, y0, dt0=None):
    """No integration: every output time holds the window's first states."""
    ys = jnp.broadcast_to(y0[:, None], (y0.shape[0], window.shape[0], y0.shape[1]))
    ok = jnp.ones(y0.shape[0], bool)
    steps = jnp.asarray(1)
    return ys, ok, {"num_steps": steps, "num_accepted_steps": steps}


def _loop_variants(problem, repeats: int):
    """The window loop over a fixed partition with each solve variant, each its
    own compiled program (traced with that solve), timed in turn."""
    elements = vp.megpc(problem, 3, MEGPC).elements[:32]
    low = np.stack([e.low for e in elements])
    high = np.stack([e.high for e in elements])
    capacity = _adaptive._capacity(low.shape[0])
    n_states = _adaptive.state_shape(problem.model)[-1]
    split = vp.AdaptiveSplitting(theta1=1e9)
    loop = _adaptive._Loop(problem, 3, vp.ECM(), split, NoProgressMeter())
    loop.prepare(low, high)
    slots = loop.slots(low, high, np.zeros(low.shape[0]), capacity)
    n_terms, n_nodes = slots.projection.shape[1], slots.xi.shape[1]
    shape = (capacity, n_terms, problem.ts.shape[0] + loop.width, n_states)
    end = problem.ts.shape[0] - 1
    solve, advance = _adaptive.trajectories, _adaptive._advance
    variants = {"as it is": solve, "ends saved only": _ends_only}
    variants["no solve"] = _no_solve
    # A copy of the loop's function for each (a compiled function is cached by
    # its function).
    fn = advance.__wrapped__
    programs = {
        name: eqx.filter_jit(donate="all-except-first")(
            types.FunctionType(fn.__code__, fn.__globals__, fn.__name__)
        )
        for name in variants
    }

    def run(name):
        _adaptive._advance = programs[name]
        _adaptive.trajectories = variants[name]  # read as it is traced
        history, y = _adaptive._zeros(shape, (capacity, n_nodes, n_states))
        out = loop.run(slots, history, y, 0, end, check_first=False, checking=False)
        jax.block_until_ready(out[1])

    try:
        ms = _medians_ms(
            {name: lambda name=name: run(name) for name in variants}, repeats
        )
    finally:
        _adaptive.trajectories, _adaptive._advance = solve, advance
    return [[name, low.shape[0], ms[name]] for name in variants]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", nargs="?", default="table2/sine/normal")
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    variant, road, inputs = args.case.split("/")
    problem = quarter_car_problem(road, inputs, variant)
    rows = []
    for n in MEMBERS:
        (every, steps), (ends, ends_steps) = (
            _window_solve(problem, n, saved) for saved in (True, False)
        )
        ms = _medians_ms({"every": every, "ends": ends}, args.repeats)
        rows.append([n, ms["every"], steps, ms["every"] * 1e3 / steps])
        rows[-1] += [ms["ends"], ends_steps, ms["ends"] * 1e3 / ends_steps]
    print(f"## {args.case}: one stacked solve through 50 windows\n")
    headers = ["members", "ms, every time", "steps", "us a step"]
    headers += ["ms, window ends", "steps", "us a step"]
    print(table(headers, rows))
    print(f"\n## {args.case}: the window loop over a fixed partition (no checks)\n")
    print(table(["solve", "elements", "ms"], _loop_variants(problem, args.repeats)))


if __name__ == "__main__":
    main()
