"""The MuJoCo obstacle robot: simulations per second, and gPC against Monte Carlo.

Scenario 1 (`vehpc.physics.obstacle_problem(1)`: one 0.5 m step under the left
wheels, 4 s at a 2 ms step, outputs every 0.02 s), all in one run:

- simulations/s of `SkidSteerRobot.simulate` (closed loop: heading hold every
  10 ms; one `MjModel` compiled from MJCF per member, members on a thread
  pool) with 1 and 2 threads, and of `mujoco.rollout.rollout` (the native
  batched open-loop rollout: constant wheel speeds, no heading hold) on the same
  robot with 1 and 2 threads, for scale;
- wall time of `vp.gpc(order=3)` with ECM (20 simulations) and tensor Gauss
  (64) against `vp.monte_carlo` (random sampling).

MuJoCo's native C engine runs on the CPU here; there is no MJX (MuJoCo in JAX)
path: on this 2-core CPU MJX took about 40 s for fewer steps than 20 native
rollouts do in 0.3 s, and gave NaN on a first try.

    python benchmarks/bench_obstacle.py [--quick]
"""

import argparse
import os
import time

import jax
import numpy as np

import vehpc as vp
from vehpc.physics import SkidSteerRobot, obstacle_problem

jax.config.update("jax_enable_x64", True)


def _best(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def _rollout_native(robot: SkidSteerRobot, batch: int, threads: int, duration: float):
    import mujoco
    from mujoco import rollout

    models = [mujoco.MjModel.from_xml_string(robot.mjcf()) for _ in range(batch)]
    datas = [mujoco.MjData(models[0]) for _ in range(threads)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(models[0], spec))
    mujoco.mj_getState(models[0], datas[0], state, spec)
    nstep = round(duration / robot.timestep)
    t = np.arange(1, nstep + 1) * robot.timestep
    w = robot.speed / (robot.wheel_diameter / 2) * np.minimum(1.0, t / robot.ramp_time)
    control = np.repeat(w[:, None], 4, axis=1)[None]
    states, _ = rollout.rollout(
        models, datas, np.tile(state, (batch, 1)), np.tile(control, (batch, 1, 1))
    )
    return states


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    repeats = 1 if args.quick else 3
    n_mc = 100 if args.quick else 300
    batch = 20
    problem = obstacle_problem(1)
    ts = np.asarray(problem.ts)
    params = np.asarray(
        problem.from_standard(np.zeros((batch, problem.dim)))
    )  # the nominal robot, `batch` times
    cores = len(os.sched_getaffinity(0))
    print(f"# Obstacle robot, scenario 1 ({ts[-1]:g} s, {cores} cores)\n")
    print("| simulation | threads | batch | s | simulations/s |")
    print("|---|---|---|---|---|")
    for threads in (1, 2):
        robot = SkidSteerRobot(n_obstacles=1, threads=threads)
        s = _best(lambda r=robot: r.simulate(problem.names, params, ts), repeats)
        print(
            f"| SkidSteerRobot.simulate | {threads} | {batch} | {s:.3f} | "
            f"{batch / s:.0f} |"
        )
    for threads in (1, 2):
        robot = SkidSteerRobot(n_obstacles=1)
        s = _best(
            lambda r=robot, k=threads: _rollout_native(r, batch, k, ts[-1]), repeats
        )
        print(
            f"| mujoco.rollout (open loop) | {threads} | {batch} | {s:.3f} | "
            f"{batch / s:.0f} |"
        )

    print("\n| method | simulations | s | time / gPC ECM |")
    print("|---|---|---|---|")
    t_ecm = _best(lambda: vp.gpc(problem, order=3), repeats)
    t_gauss = _best(lambda: vp.gpc(problem, order=3, nodes="gauss"), repeats)
    t_mc = _best(lambda: vp.monte_carlo(problem, n=n_mc, key=jax.random.key(0)), 1)
    print(f"| gPC P=3, ECM | 20 | {t_ecm:.2f} | 1.0 |")
    print(f"| gPC P=3, Gauss | 64 | {t_gauss:.2f} | {t_gauss / t_ecm:.1f} |")
    print(f"| Monte Carlo | {n_mc} | {t_mc:.2f} | {t_mc / t_ecm:.1f} |")


if __name__ == "__main__":
    main()
