"""The vector env's step through the compiled per-rocket kernel against the task's NumPy
step, on the same env in one run, and a start draw against its checked form.

Run: ``NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/compiled_step.py``

Rows: the default task at 256 rockets (the SB3 adapter's size) and the learning-alone
recipes' task (``configs/tasks/landing_alone.toml``: field observation, shaped reward) at
1024 (PPO's). Random actions N(0, 1), so episodes end every few dozen steps and the resets
are part of the timing. The two paths alternate twice on the same env (``_compiled`` set
False for the NumPy path); transitions are the same bit for bit (tests/test_compiled_step.py).
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import numpy as np

from rocketland.envs import RocketLandingVectorEnv
from rocketland.physics import initial_state

ROOT = Path(__file__).resolve().parents[1]


def step_ms(env: RocketLandingVectorEnv, actions: np.ndarray, rounds: int) -> float:
    for a in actions[:8]:
        env.step(a)
    start = time.perf_counter()
    for _ in range(rounds):
        for a in actions:
            env.step(a)
    return (time.perf_counter() - start) / (rounds * len(actions)) * 1e3


def start_draw_us(task, checked: bool, n: int = 2000) -> float:
    """A start draw, as the task draws it, or as rng.uniform over the box plus initial_state."""
    rng = np.random.default_rng(0)
    lows, highs = task.config.initial.lows_highs()
    init = task.config.initial
    start = time.perf_counter()
    for _ in range(n):
        if checked:
            x, z, vx, vz, phi, psi = rng.uniform(lows, highs)
            initial_state([x, init.altitude, z], [vx, init.vy, vz], euler_deg=[phi, psi, init.roll_deg],
                          angular_velocity=init.angular_velocity, mass=init.mass)
        else:
            task.sample_start(rng)
    return (time.perf_counter() - start) / n * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="passes over 32 steps per timing")
    args = parser.parse_args()
    training = tomllib.loads((ROOT / "configs" / "tasks" / "landing_alone.toml").read_text())["env_kwargs"]
    print(f"{'task':<16} {'N':>5} {'NumPy ms':>9} {'compiled ms':>12} {'ratio':>6} {'compiled rockets/s':>19}")
    for name, n, kwargs in (("default", 256, {}), ("learning alone", 1024, training)):
        env = RocketLandingVectorEnv(n, seed=0, **kwargs)
        env.reset(seed=0)
        actions = np.random.default_rng(0).normal(0.0, 1.0, (32, n, 3))
        times = {True: [], False: []}
        for compiled in (False, True, False, True):
            env._compiled = compiled
            times[compiled].append(step_ms(env, actions, args.rounds))
        numpy_ms, compiled_ms = min(times[False]), min(times[True])
        print(f"{name:<16} {n:>5} {numpy_ms:>9.2f} {compiled_ms:>12.2f} {numpy_ms / compiled_ms:>5.1f}x "
              f"{n / compiled_ms * 1e3:>19,.0f}")
    task = RocketLandingVectorEnv(1, seed=0).task
    checked, short = start_draw_us(task, True), start_draw_us(task, False)
    print(f"\nstart draw: {short:.0f} us (rng.uniform + initial_state: {checked:.0f} us, {checked / short:.1f}x)")


if __name__ == "__main__":
    main()
