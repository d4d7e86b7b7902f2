"""Users' own libraries work on the environment: Stable-Baselines3 TD3 for a few thousand steps."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rocketland  # noqa: F401
from rocketland.envs import ENV_ID

sb3 = pytest.importorskip("stable_baselines3")


def test_stable_baselines3_td3_runs_on_the_env(tmp_path):
    from stable_baselines3 import TD3
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(ENV_ID)
    sb3_check_env(env.unwrapped, warn=True)
    model = TD3("MlpPolicy", env, learning_starts=1000, batch_size=64, train_freq=10, gradient_steps=1,
                policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=2500)
    assert model.num_timesteps >= 2500
    model.save(tmp_path / "td3")
    loaded = TD3.load(tmp_path / "td3", device="cpu")
    obs, _ = env.reset(seed=0)
    action, _ = loaded.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
