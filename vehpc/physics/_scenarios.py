"""The paper's obstacle traversal scenarios (section 5.1, Tables 9 and 10)."""

import numpy as np

from .._distributions import Uniform
from .._problem import Problem
from ._robot import SkidSteerRobot

# scenario -> (number of steps, highest step [m], duration [s])
SCENARIOS = {1: (1, 0.064, 4.0), 2: (2, 0.045, 5.5)}


def obstacle_problem(scenario: int, ts=None, **robot) -> Problem:
    """The `Problem` of scenario 1 (one step) or 2 (two steps, 0.2 m apart).

    **Arguments:**

    - `scenario`: 1 or 2.
    - `ts`: output times; every 0.02 s over 4 s (scenario 1) or 5.5 s
      (scenario 2) by default, long enough for the robot to clear the steps.
    - `robot`: other `SkidSteerRobot` fields (e.g. `timestep`, `threads`).

    **Returns:** a `Problem` with Tables 9-10's inputs, in this order:
    `added_mass` ~ U(0, 2.6) kg, `obstacle_height` ~ U(0.025, 0.064) m
    (scenario 2: U(0.025, 0.045) m), `friction` ~ U(0.2, 0.7).
    """
    if scenario not in SCENARIOS:
        raise ValueError(
            f"`scenario` must be one of {tuple(SCENARIOS)}, got {scenario!r}"
        )
    n_obstacles, h_max, duration = SCENARIOS[scenario]
    if ts is None:
        ts = np.linspace(0.0, duration, round(duration / 0.02) + 1)
    return Problem(
        SkidSteerRobot(n_obstacles=n_obstacles, **robot),
        {
            "added_mass": Uniform(0.0, 2.6),
            "obstacle_height": Uniform(0.025, h_max),
            "friction": Uniform(0.2, 0.7),
        },
        ts,
    )
