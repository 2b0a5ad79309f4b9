"""A P3-AT-like four-wheel skid-steer robot over step obstacles, in MuJoCo.

The robot (paper Table 8: 14 kg, 12 kg fixed payload, 0.22 m wheels) is built as
an MJCF string from the module's fields, so every parameter, uncertain or not,
can change per ensemble member. MuJoCo's native C engine steps it on the host:
one `MjModel`/`MjData` pair per member, members spread over a thread pool
(`mujoco.mj_step` releases the GIL, so threads run in parallel).

Figures chosen from public P3-AT specifications (Table 8 gives only the masses
and the wheel size): body 0.50 m long and 0.28 m wide between the wheels, wheel
track 0.40 m (centre to centre, tyres 0.09 m wide, overall width about 0.49 m),
wheelbase 0.27 m, 8 cm ground clearance. The 14 kg are 10 kg of body and four
1 kg wheels; the payload is a 0.30 x 0.20 x 0.06 m box on top.
"""

import concurrent.futures
import math
import os

import equinox as eqx
import numpy as np
from jaxtyping import Float

from .._model import AbstractHostModel

# Field -> (lowest allowed value, whether the bound itself is allowed).
_BOUNDS = {
    "added_mass": (0.0, True),
    "obstacle_height": (0.0, False),
    "obstacle_width": (0.0, False),
    "gap": (0.0, True),
    "obstacle_start": (0.0, False),
    "friction": (0.0, False),
    "obstacle_friction": (0.0, False),
    "speed": (0.0, True),
    "vehicle_mass": (4.0, False),
    "payload_mass": (0.0, True),
    "wheel_diameter": (0.0, False),
    "track": (0.0, False),
    "wheelbase": (0.0, False),
    "heading_gain": (0.0, True),
    "ramp_time": (0.0, False),
}
_WHEEL_MASS = 1.0
_TYRE_WIDTH = 0.09
_BODY = (0.50, 0.28, 0.18)  # length, width, height [m]
_CLEARANCE = 0.08
_PAYLOAD = (0.30, 0.20, 0.06)
# Wheel speed servo: torque = kv * (commanded - actual wheel speed), clipped.
_KV = 8.0  # N m s / rad
_MAX_TORQUE = 20.0  # N m


def check_robot_values(values: dict[str, float], where: str = "") -> None:
    """Raise `ValueError` naming the first parameter outside its range."""
    for name, value in values.items():
        if name not in _BOUNDS:
            continue
        low, closed = _BOUNDS[name]
        ok = math.isfinite(value) and (value >= low if closed else value > low)
        if not ok:
            rel = ">=" if closed else ">"
            raise ValueError(
                f"SkidSteerRobot{where}: `{name}` must be finite and {rel} {low:g}, "
                f"got {value!r}"
            )


class SkidSteerRobot(AbstractHostModel):
    """A P3-AT-like skid-steer robot driving straight over step obstacles.

    The robot starts at rest at the origin heading along +x and is driven at
    `speed` by a speed controller: every wheel has a velocity servo (torque
    `8 (w_cmd - w)` N m, clipped to 20 N m) whose command ramps from 0 to
    `speed / r` over `ramp_time`; a heading hold adds `+/- heading_gain * yaw *
    track / 2` to the left/right wheel speeds (skid steering back to yaw 0).
    The obstacles are boxes of height `obstacle_height` and length
    `obstacle_width` (along x), `gap` apart, the first starting at
    `obstacle_start`; they lie under the left wheels only (y from 0.15 m to
    0.45 m), so the robot rolls as it climbs.

    **Fields** (SI units; any float field can be uncertain):

    - `added_mass`: mass added to the payload [kg] (paper: U(0, 2.6)).
    - `obstacle_height` [m] (paper: U(0.025, 0.064), scenario 2 U(0.025, 0.045)).
    - `friction`: tyre-ground friction coefficient (paper: U(0.2, 0.7)).
    - `obstacle_friction`: tyre-obstacle friction (1.0, a rubber tyre on wood).
    - `obstacle_width` (0.5, the paper's d2), `gap` (0.2, d3),
      `obstacle_start` (0.55: the front wheels meet the step at about 1 s).
    - `n_obstacles` (static): 0 (flat ground), 1 (scenario 1) or 2 (scenario 2).
    - `speed` (0.4 m/s), `ramp_time` (0.5 s), `heading_gain` (4 1/s).
    - `vehicle_mass` (14 kg), `payload_mass` (12 kg), `wheel_diameter` (0.22 m),
      `track` (0.40 m), `wheelbase` (0.27 m).
    - `timestep` (static, 2 ms) and `control_period` (static, 10 ms): the
      physics step and the controller's update interval.
    - `threads` (static): simulations run at once; `None` uses every core
      available to the process.

    **Outputs** (`output_names`): roll angle [rad] (positive: left side up), and
    the path coordinates x, y [m] of the body's origin (the axle centre).
    """

    added_mass: float = 0.0
    obstacle_height: float = 0.04
    friction: float = 0.5
    obstacle_friction: float = 1.0
    obstacle_width: float = 0.5
    gap: float = 0.2
    obstacle_start: float = 0.55
    speed: float = 0.4
    ramp_time: float = 0.5
    heading_gain: float = 4.0
    vehicle_mass: float = 14.0
    payload_mass: float = 12.0
    wheel_diameter: float = 0.22
    track: float = 0.40
    wheelbase: float = 0.27
    n_obstacles: int = eqx.field(default=1, static=True)
    timestep: float = eqx.field(default=0.002, static=True)
    control_period: float = eqx.field(default=0.01, static=True)
    threads: int | None = eqx.field(default=None, static=True)

    output_names = ("roll", "x", "y")

    def __check_init__(self):
        if self.n_obstacles not in (0, 1, 2):
            raise ValueError(
                f"SkidSteerRobot: `n_obstacles` must be 0, 1 or 2, got "
                f"{self.n_obstacles!r}"
            )
        if not (isinstance(self.timestep, (int, float)) and self.timestep > 0):
            raise ValueError(
                f"SkidSteerRobot: `timestep` must be > 0, got {self.timestep!r}"
            )
        steps = self.control_period / self.timestep
        if not (self.control_period > 0 and abs(steps - round(steps)) < 1e-9):
            raise ValueError(
                "SkidSteerRobot: `control_period` must be a positive multiple of "
                f"`timestep` ({self.timestep}), got {self.control_period!r}"
            )
        if self.threads is not None and not (
            isinstance(self.threads, int) and self.threads >= 1
        ):
            raise ValueError(
                f"SkidSteerRobot: `threads` must be None or >= 1, got {self.threads!r}"
            )
        check_robot_values(_float_fields(self))

    def mjcf(self) -> str:
        """The MJCF (MuJoCo XML) of this robot and its obstacles."""
        return robot_mjcf(self)

    def simulate(
        self,
        names: tuple[str, ...],
        params: Float[np.ndarray, "batch dim"],
        ts: Float[np.ndarray, " times"],
    ) -> Float[np.ndarray, "batch times 3"]:
        ts = np.asarray(ts, dtype=np.float64)
        params = np.asarray(params, dtype=np.float64)
        if ts[0] < 0:
            raise ValueError(f"SkidSteerRobot: `ts` must start at t >= 0, got {ts[0]}")
        for name in names:
            if name not in _BOUNDS:
                raise ValueError(
                    f"SkidSteerRobot: {name!r} cannot be uncertain; the uncertain "
                    f"parameters can be {sorted(_BOUNDS)}"
                )
        for k, row in enumerate(params):
            values = {n: float(v) for n, v in zip(names, row, strict=True)}
            check_robot_values(values, f" (member {k})")
        _mujoco()  # a clear error before anything runs if it is missing
        members = [self.with_values(names, row) for row in params]
        threads = self.threads or _cores()
        if threads == 1 or len(members) == 1:
            out = [_simulate_one(m, ts) for m in members]
        else:
            with concurrent.futures.ThreadPoolExecutor(threads) as pool:
                out = list(pool.map(lambda m: _simulate_one(m, ts), members))
        return np.stack(out)


def _mujoco():
    try:
        import mujoco
    except ImportError as e:
        raise ImportError(
            "SkidSteerRobot simulates with MuJoCo, which is not installed: "
            "pip install 'vehpc[physics]' (or pip install mujoco)"
        ) from e
    return mujoco


def _cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _float_fields(robot: SkidSteerRobot) -> dict[str, float]:
    return {name: float(getattr(robot, name)) for name in _BOUNDS}


def _f(x: float) -> str:
    return f"{float(x):.10g}"


def robot_mjcf(robot: SkidSteerRobot) -> str:
    """MJCF of `robot` (see `SkidSteerRobot`); obstacles get their own friction.

    Ground and obstacles have contact priority over the tyres, so a tyre's
    contact uses the friction of the surface it touches.
    """
    r = float(robot.wheel_diameter) / 2
    length, width, height = _BODY
    body_mass = float(robot.vehicle_mass) - 4 * _WHEEL_MASS
    payload = float(robot.payload_mass) + float(robot.added_mass)
    body_z = _CLEARANCE + height / 2 - r  # body centre above the axles
    payload_z = body_z + height / 2 + _PAYLOAD[2] / 2
    mu, mu_obs = float(robot.friction), float(robot.obstacle_friction)
    h, d2, d3 = (float(robot.obstacle_height), float(robot.obstacle_width), robot.gap)
    obstacles = "".join(
        f'<geom name="step{k}" type="box" priority="1" '
        f'size="{_f(d2 / 2)} 0.15 {_f(h / 2)}" '
        f'pos="{_f(robot.obstacle_start + d2 / 2 + k * (d2 + float(d3)))} 0.30 '
        f'{_f(h / 2)}" friction="{_f(mu_obs)} 0.005 0.0001" rgba=".7 .5 .3 1"/>\n'
        for k in range(robot.n_obstacles)
    )
    wheels, actuators = "", ""
    # Actuator order: front left, front right, rear left, rear right.
    for name, sx, sy in (("fl", 1, 1), ("fr", 1, -1), ("rl", -1, 1), ("rr", -1, -1)):
        x, y = sx * float(robot.wheelbase) / 2, sy * float(robot.track) / 2
        wheels += (
            f'<body name="wheel_{name}" pos="{_f(x)} {_f(y)} 0">'
            f'<joint name="axle_{name}" type="hinge" axis="0 1 0" damping="0.05"/>'
            f'<geom type="cylinder" size="{_f(r)} {_f(_TYRE_WIDTH / 2)}" '
            f'euler="90 0 0" mass="{_f(_WHEEL_MASS)}" rgba=".1 .1 .1 1"/></body>\n'
        )
        actuators += (
            f'<velocity joint="axle_{name}" kv="{_f(_KV)}" '
            f'forcerange="{_f(-_MAX_TORQUE)} {_f(_MAX_TORQUE)}"/>\n'
        )
    return f"""<mujoco model="skid_steer_robot">
<option timestep="{_f(robot.timestep)}" integrator="implicitfast"/>
<worldbody>
<geom name="ground" type="plane" size="10 10 0.1" priority="1"
 friction="{_f(mu)} 0.005 0.0001"/>
{obstacles}<body name="body" pos="0 0 {_f(r)}">
<freejoint/>
<geom type="box" size="{_f(length / 2)} {_f(width / 2)} {_f(height / 2)}"
 pos="0 0 {_f(body_z)}" mass="{_f(body_mass)}" rgba=".8 .1 .1 1"/>
<body name="payload" pos="0 0 {_f(payload_z)}">
<geom type="box" size="{" ".join(_f(s / 2) for s in _PAYLOAD)}"
 mass="{_f(payload)}" rgba=".3 .3 .3 1"/>
</body>
{wheels}</body>
</worldbody>
<actuator>
{actuators}</actuator>
</mujoco>
"""


def _roll_yaw(quat: np.ndarray) -> tuple[float, float]:
    w, x, y, z = quat
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, yaw


def _simulate_one(robot: SkidSteerRobot, ts: np.ndarray) -> np.ndarray:
    """(len(ts), 3) outputs of one robot: roll, x, y, interpolated onto `ts`."""
    mujoco = _mujoco()

    model = mujoco.MjModel.from_xml_string(robot.mjcf())
    data = mujoco.MjData(model)
    substeps = round(robot.control_period / robot.timestep)
    n = math.ceil(ts[-1] / robot.control_period - 1e-9)
    r = float(robot.wheel_diameter) / 2
    half_track = float(robot.track) / 2
    v_set, ramp, gain = float(robot.speed), float(robot.ramp_time), robot.heading_gain
    out = np.empty((n + 1, 3))
    roll, yaw = _roll_yaw(data.qpos[3:7])
    out[0] = roll, data.qpos[0], data.qpos[1]
    bad = mujoco.mjtWarning.mjWARN_BADQACC
    for i in range(n):
        v = v_set * min(1.0, data.time / ramp)
        turn = float(gain) * yaw * half_track  # yawed left: speed up the left
        left, right = (v + turn) / r, (v - turn) / r
        data.ctrl[:] = (left, right, left, right)
        mujoco.mj_step(model, data, nstep=substeps)
        if data.warning[bad].number > 0 or not np.all(np.isfinite(data.qpos)):
            # MuJoCo resets a diverged simulation; report it as failed instead.
            return np.full((ts.shape[0], 3), np.nan)
        roll, yaw = _roll_yaw(data.qpos[3:7])
        out[i + 1] = roll, data.qpos[0], data.qpos[1]
    times = np.arange(n + 1) * robot.control_period
    return np.stack([np.interp(ts, times, out[:, j]) for j in range(3)], axis=-1)
