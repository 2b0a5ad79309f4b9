"""Host-simulated physics models (MuJoCo), behind the `physics` extra.

`mujoco` is imported only when a simulation runs, so `import vehpc` works
without it.
"""

from ._robot import SkidSteerRobot as SkidSteerRobot, robot_mjcf as robot_mjcf
from ._scenarios import (
    SCENARIOS as SCENARIOS,
    obstacle_problem as obstacle_problem,
)
