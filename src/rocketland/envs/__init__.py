"""The Gymnasium face of the simulator.

``import rocketland`` registers ``rocketland/RocketLanding-v0`` (time limit 400 steps).
"""

from __future__ import annotations

from rocketland.envs.config import (
    FailureLimits,
    InitialStateRanges,
    LandingConfig,
    RewardParams,
    SuccessCriteria,
)
from rocketland.envs.landing import RocketLandingEnv
from rocketland.envs.reward import TERM_NAMES, TERMS
from rocketland.envs.task import END_REASONS, LandingTask
from rocketland.envs.vector import RocketLandingVectorEnv

ENV_ID = "rocketland/RocketLanding-v0"
DEFAULT_MAX_EPISODE_STEPS = LandingConfig().max_episode_steps


def register_envs() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="rocketland.envs.landing:RocketLandingEnv",
            max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
            vector_entry_point="rocketland.envs.vector:RocketLandingVectorEnv",
        )


def make_vector_env(num_envs: int, seed: int | None = None, **env_kwargs) -> RocketLandingVectorEnv:
    """The batched vector env (SAME_STEP autoreset); see :class:`RocketLandingVectorEnv`."""
    return RocketLandingVectorEnv(num_envs, seed=seed, **env_kwargs)


register_envs()

__all__ = [
    "END_REASONS",
    "ENV_ID",
    "FailureLimits",
    "InitialStateRanges",
    "LandingConfig",
    "LandingTask",
    "RewardParams",
    "RocketLandingEnv",
    "RocketLandingVectorEnv",
    "SuccessCriteria",
    "TERMS",
    "TERM_NAMES",
    "make_vector_env",
    "register_envs",
]
