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


def test_sb3_vec_env_adapter_follows_sb3_conventions():
    from stable_baselines3.common.utils import check_for_correct_spaces
    from stable_baselines3.common.vec_env import VecCheckNan, VecEnv

    from rocketland.envs import RocketLandingVectorEnv
    from rocketland.envs.sb3 import RocketLandingSB3VecEnv

    env = RocketLandingSB3VecEnv(4, max_episode_steps=30)
    assert isinstance(env, VecEnv) and env.render_mode is None
    check_for_correct_spaces(env, gym.make(ENV_ID).observation_space, gym.make(ENV_ID).action_space)
    assert env.seed(3) == [3, 4, 5, 6]
    reference = RocketLandingVectorEnv(4, seed=3, max_episode_steps=30)
    np.testing.assert_array_equal(env.reset(), reference.reset()[0])
    checked = VecCheckNan(env, raise_exception=True)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(40):
        actions = rng.uniform(-1, 1, (4, 3)).astype(np.float32)
        obs, rewards, dones, infos = checked.step(actions)
        r_obs, r_rew, r_term, r_trunc, r_info = reference.step(actions)
        np.testing.assert_array_equal(obs, r_obs)
        np.testing.assert_array_equal(rewards, r_rew.astype(np.float32))
        assert rewards.dtype == np.float32 and dones.dtype == bool
        for i in np.flatnonzero(dones):
            ends += 1
            np.testing.assert_array_equal(infos[i]["terminal_observation"], r_info["final_obs"][i])
            assert infos[i]["TimeLimit.truncated"] == bool(r_trunc[i] and not r_term[i])
            assert infos[i]["episode"]["l"] == r_info["episode_length"][i]
            assert infos[i]["is_success"] == bool(r_info["success"][i])
        assert all(not infos[i] for i in np.flatnonzero(~dones))
    assert ends >= 4  # every env hit the 30-step limit at least once
    assert env.get_attr("config", [0, 2])[0] is env.venv.config
    np.testing.assert_array_equal(env.get_attr("states", 1)[0], env.venv.states[1])
    assert env.env_method("__getattribute__", "num_envs", indices=[0, 1]) == [4, 4]
    assert env.env_is_wrapped(gym.Wrapper) == [False] * 4
    with pytest.raises(AttributeError, match="share one"):
        env.set_attr("config", None)
    with pytest.raises(ValueError, match="indices"):
        env.get_attr("config", [7])


def test_sb3_ppo_trains_through_the_vec_env_adapter():
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecCheckNan

    from rocketland.envs.sb3 import RocketLandingSB3VecEnv

    env = VecCheckNan(RocketLandingSB3VecEnv(16, seed=0), raise_exception=True)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=256, n_epochs=2, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32, 32]}, verbose=0)
    model.learn(total_timesteps=4096)
    assert model.num_timesteps >= 4096
    assert len(model.ep_info_buffer) > 0  # the adapter's "episode" infos reach SB3's logger
    mean, _ = evaluate_policy(model, env, n_eval_episodes=4, warn=False)
    assert np.isfinite(mean)


def test_vector_entry_point_states_its_autoreset_mode():
    from gymnasium.vector import AutoresetMode

    venv = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
