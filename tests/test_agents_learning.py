"""Each algorithm learns a tiny 1-D powered-landing toy past a fixed threshold, quickly.

The toy (defined here, registered as ``ToyLanding1D-v0``): a point mass at altitude h with
vertical speed v, gravity g = 2, thrust acceleration u = (a + 1) g in [0, 2g], dt = 0.1 s,
start h ~ U(5, 10) m, v ~ U(-3, -1) m/s. Touchdown (h <= 0) terminates the episode and is a
success when |v| < 1 m/s; 100 steps truncate it (time limit). Reward per step:
-0.1 |v - v_ref(h)| with the glide profile v_ref = -(0.5 h + 0.5), plus +5 at a soft
touchdown and -5 at a hard one. Hovering at random thrust (the average of a uniform random
policy is exactly hover) keeps the initial descent rate, 1-3 m/s, so random play almost never
lands softly.

Threshold, chosen before running and not tuned to a seed: on 10 fixed, seeded evaluation
cases the success rate must reach 0.8. A random policy lands softly in well under 20% of the
cases; a policy that has learnt to brake lands softly from every start (the profile ends at
-0.5 m/s, half the limit), so 0.8 leaves margin on both sides. Budget: 5000 environment
steps with 64x64 networks, a few tens of seconds per algorithm on a 2-core CPU.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from rocketland.config import config_from_dict
from rocketland.training import Trainer

THRESHOLD_SUCCESS = 0.8
ENV_ID = "ToyLanding1D-v0"


class ToyLanding1D(gym.Env):
    G, DT = 2.0, 0.1

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.h = self.np_random.uniform(5.0, 10.0)
        self.v = self.np_random.uniform(-3.0, -1.0)
        return self._obs(), {}

    def _obs(self):
        return np.array([self.h / 10.0, self.v / 3.0], dtype=np.float32)

    def step(self, action):
        thrust = (float(np.clip(action[0], -1.0, 1.0)) + 1.0) * self.G
        self.v += (thrust - self.G) * self.DT
        self.h += self.v * self.DT
        reward = -0.1 * abs(self.v + 0.5 * self.h + 0.5)
        terminated = self.h <= 0.0
        info = {}
        if terminated:
            info["success"] = abs(self.v) < 1.0
            reward += 5.0 if info["success"] else -5.0
        return self._obs(), reward, terminated, False, info


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=ToyLanding1D, max_episode_steps=100)


def test_random_policy_rarely_lands_softly():
    env = gym.make(ENV_ID)
    rng = np.random.default_rng(0)
    successes = []
    for case in range(50):
        env.reset(seed=case)
        while True:
            _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, 1))
            if terminated or truncated:
                successes.append(bool(info.get("success", False)))
                break
    assert np.mean(successes) < 0.3


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sd3"])
def test_learns_toy_landing(tmp_path, algo):
    # SD3 with K = 10 noise samples in its softmax target (the authors' 50 made it the
    # suite's longest test, 61 s against 30 s, for a 1-D action)
    extra = {"num_noise_samples": 10} if algo == "sd3" else {}
    cfg = config_from_dict({
        "preset": "sb3",  # lr 1e-3, target noise 0.2 clipped at 0.5: SB3's TD3 defaults
        "agent": {"hidden_sizes": [64, 64], "batch_size": 128, "learning_starts": 500,
                  "buffer_size": 10_000, "beta": 1.0, **extra},
        "run": {"env_id": ENV_ID, "total_steps": 5000, "seed": 0, "eval_every": 0,
                "eval_episodes": 10, "checkpoint_every": 0, "log_every": 1000,
                "num_threads": 1, "device": "cpu"},
    }, algo)
    summary = Trainer(cfg, tmp_path / algo, progress=False, tensorboard=False).train()
    assert summary["eval"]["eval/success_rate"] >= THRESHOLD_SUCCESS, summary["eval"]


def test_ppo_learns_toy_landing(tmp_path):
    """PPO on the same toy, same threshold. Budget fixed before running: 16 envs x 64-step
    rollouts, 40k env steps (an on-policy learner needs more samples than the off-policy ones'
    5000; still a few seconds here)."""
    cfg = config_from_dict({
        "agent": {"algo": "ppo", "hidden_sizes": [64, 64], "num_steps": 64, "num_minibatches": 4,
                  "update_epochs": 10, "gamma": 0.99, "reward_scale": 1.0, "learning_rate": 1e-3},
        "run": {"env_id": ENV_ID, "total_steps": 40_000, "num_envs": 16, "seed": 0, "eval_every": 0,
                "eval_episodes": 10, "checkpoint_every": 0, "num_threads": 1, "device": "cpu"},
    })
    from rocketland.ppo_training import PPOTrainer

    summary = PPOTrainer(cfg, tmp_path / "ppo", progress=False, tensorboard=False).train()
    assert summary["eval"]["eval/success_rate"] >= THRESHOLD_SUCCESS, summary["eval"]
