"""Env steps per second: the single env beside Gymnasium's Pendulum-v1, the batched vector env,
and SB3 PPO training through the SB3 adapter against SB3's DummyVecEnv, each pair in one run.

Run: ``.venv/bin/python benchmarks/env_throughput.py`` (``--skip-ppo`` for the env tables only)

1. The single env through ``gym.make`` (its wrappers included), random actions, resets
   included, beside ``gym.make("Pendulum-v1")`` stepped the same way. Targets: >= 20,000
   steps/s and >= 0.3x Pendulum.
2. The batched vector env against N single envs in gymnasium's ``SyncVectorEnv``. Target:
   >= 200,000 env steps/s at N = 256.
3. SB3 PPO ``learn()`` at 256 envs, the same hyperparameters, through
   :class:`rocketland.envs.sb3.RocketLandingSB3VecEnv` and through ``DummyVecEnv`` of 256
   ``gym.make`` envs. The settings (64x64 MLP, 32 steps per env per rollout, one minibatch of
   8192, one epoch) keep the gradient steps a small share, so the table shows the env side;
   with SB3's defaults (10 epochs of minibatches of 64) the gradient steps dominate both.
   Target: >= 10x. A third row runs the same PPO over a VecEnv that costs nothing: SB3's own
   per-step work alone, so its ratio is the ceiling of any adapter's.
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


def single_rate(env, seconds: float) -> float:
    """Steps/s of one gymnasium env, resetting at episode ends."""
    rng = np.random.default_rng(0)
    shape = env.action_space.shape
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, size=(256, *shape)).astype(env.action_space.dtype)
    env.reset(seed=0)
    for a in actions[:10]:  # first calls: wrappers' checks, compilation
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        steps += len(actions)
    return steps / (time.perf_counter() - start)


def ppo_rate(env, total: int) -> float:
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", env, n_steps=32, batch_size=8192, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=env.num_envs * 32)  # warm-up rollout
    start = time.perf_counter()
    model.learn(total_timesteps=total, reset_num_timesteps=False)
    return total / (time.perf_counter() - start)


def free_vec_env(num_envs: int):
    """A VecEnv whose step costs nothing (fixed observations, zero reward, no episode ends):
    SB3 PPO over it runs at the ceiling of any env, so ceiling / DummyVecEnv bounds the ratio
    an adapter can show."""
    from stable_baselines3.common.vec_env import VecEnv

    template = gym.make(ENV_ID)

    class FreeVecEnv(VecEnv):
        def __init__(self):
            super().__init__(num_envs, template.observation_space, template.action_space)
            self._obs = np.zeros((num_envs, *template.observation_space.shape), dtype=np.float32)
            self._reward = np.zeros(num_envs, dtype=np.float32)
            self._dones = np.zeros(num_envs, dtype=bool)

        def reset(self):
            return self._obs.copy()

        def step_async(self, actions):
            pass

        def step_wait(self):
            return self._obs.copy(), self._reward.copy(), self._dones.copy(), [{} for _ in range(num_envs)]

        def close(self):
            pass

        def get_attr(self, attr_name, indices=None):
            return [None] * num_envs

        def set_attr(self, attr_name, value, indices=None):
            pass

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [None] * num_envs

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * num_envs

    return FreeVecEnv()


def ppo_table() -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from rocketland.envs.sb3 import RocketLandingSB3VecEnv

    total = 256 * 32 * 4
    adapter = ppo_rate(RocketLandingSB3VecEnv(256, seed=0), total)
    dummy = ppo_rate(DummyVecEnv([lambda: gym.make(ENV_ID) for _ in range(256)]), total)
    print(f"{'SB3 PPO learn(), 256 envs':<30} {'steps/s':>10} {'ratio':>7}")
    print(f"{'RocketLandingSB3VecEnv':<30} {adapter:>10,.0f} {adapter / dummy:>6.1f}x")
    print(f"{'DummyVecEnv of gym.make envs':<30} {dummy:>10,.0f} {1.0:>6.1f}x")
    ceiling = ppo_rate(free_vec_env(256), total)
    print(f"{'a VecEnv that costs nothing':<30} {ceiling:>10,.0f} {ceiling / dummy:>6.1f}x")
    print("target: >= 10x (the last row: SB3 PPO's own work alone, the most any adapter can show)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--skip-ppo", action="store_true")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch threads for SB3's PPO (default 1: at a 64x64 MLP and 256 rows a "
                             "second thread costs more than it gains, 2.2x slower SB3 steps under load)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.torch_threads)

    ours = single_rate(gym.make(ENV_ID), args.seconds)
    pendulum = single_rate(gym.make("Pendulum-v1"), args.seconds)
    print(f"{'single env (gym.make)':<26} {'steps/s':>10} {'vs Pendulum':>12}")
    print(f"{'RocketLanding-v0':<26} {ours:>10,.0f} {ours / pendulum:>11.2f}x")
    print(f"{'Pendulum-v1':<26} {pendulum:>10,.0f} {1.0:>11.2f}x")
    print("targets: >= 20,000 steps/s and >= 0.3x Pendulum-v1\n")

    # SB3 first: once Numba's threaded kernel (N >= 512) has run on its default "omp" layer,
    # torch in the same process runs several times slower (two OpenMP runtimes spinning)
    if not args.skip_ppo:
        ppo_table()
        print()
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
