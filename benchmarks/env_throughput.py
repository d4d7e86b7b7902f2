"""Env steps per second of the batched vector env, including observation and reward.

Run: ``.venv/bin/python benchmarks/env_throughput.py``

Compared, in one run, with N single ``RocketLandingEnv`` instances in gymnasium's
``SyncVectorEnv`` (the usual way to vectorise an env), as a ratio. Target: >= 200,000 env
steps/s at N = 256.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import rocketland  # noqa: F401
from rocketland.envs import ENV_ID, make_vector_env


def rate(env, n: int, seconds: float) -> float:
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    actions = rng.uniform(-1, 1, size=(64, n, 3))
    env.step(actions[0])
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for k in range(16):
            env.step(actions[k])
        steps += 16
    return steps * n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    args = parser.parse_args()
    print(f"{'N':>5} {'batched env-steps/s':>20} {'SyncVectorEnv':>14} {'ratio':>7}")
    for n in (1, 16, 256, 1024):
        batched = rate(make_vector_env(n), n, args.seconds)
        if n <= 256:
            sync = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID) for _ in range(n)])
            reference = rate(sync, n, args.seconds)
            print(f"{n:>5} {batched:>20,.0f} {reference:>14,.0f} {batched / reference:>7.1f}")
        else:
            print(f"{n:>5} {batched:>20,.0f} {'-':>14} {'-':>7}")
    print("target: >= 200,000 env steps/s at N = 256")


if __name__ == "__main__":
    main()
