"""What every training loop shares with the imitation phase: the vector env of a run, the
evaluation env's kwargs, the action scaling, and the deterministic periodic evaluation.

Both :mod:`rocketland.training` (and :mod:`rocketland.ppo_training`) and
:mod:`rocketland.imitation` import from here, so neither imports the other's internals.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np


class Actor(Protocol):
    """Anything with ``act(obs) -> actions in [-1, 1]`` (an off-policy agent, PPO's
    deterministic actor)."""

    def act(self, obs: np.ndarray) -> np.ndarray: ...


def make_vector_env(env_id: str, num_envs: int, env_kwargs: dict[str, Any]) -> gym.vector.VectorEnv:
    """rocketland ids through rocketland.envs (imported lazily); any other gymnasium id as a
    synchronous vector env with SAME_STEP autoreset (the semantics the replay buffer expects)."""
    if env_id.startswith("rocketland/"):
        from rocketland.envs import make_vector_env as make_rocket_vector_env

        return make_rocket_vector_env(num_envs, **env_kwargs)
    try:
        return gym.make_vec(env_id, num_envs, vectorization_mode="sync",
                            vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
                            **env_kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"cannot make environment {env_id!r}: {exc}") from exc


def evaluation_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The training env's kwargs without its start states (a curriculum, a wider box) and
    without its disturbances (domain randomisation): evaluations during training fly the
    task's own start distribution (for the rocket, Table 2) on the nominal rocket."""
    return {k: v for k, v in env_kwargs.items() if k not in ("initial", "disturbances")}


def episode_success(infos: dict[str, Any], i: int) -> bool | None:
    """``info["success"][i]`` where the env reports it (rocketland), else None."""
    for source in (infos, infos.get("final_info") or {}):
        if "success" in source:
            mask = source.get("_success")
            if mask is None or bool(mask[i]):
                return bool(source["success"][i])
    return None


class ActionScaler:
    """Agents act in [-1, 1]^d; environments may use any finite Box."""

    def __init__(self, space: gym.spaces.Box):
        if not isinstance(space, gym.spaces.Box) or not np.all(np.isfinite(space.low)) \
                or not np.all(np.isfinite(space.high)):
            raise ValueError(f"need a bounded continuous (Box) action space, got {space}")
        self.low = space.low.astype(np.float32)
        self.high = space.high.astype(np.float32)

    def to_env(self, action: np.ndarray) -> np.ndarray:
        return (self.low + (action + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)


def fly_first_episodes(act: Callable[[np.ndarray], np.ndarray], env: gym.vector.VectorEnv,
                       on_step: Callable[..., None], **reset_kwargs: Any) -> None:
    """The vector episode loop: every sub-env flies one episode from ``env.reset(**reset_kwargs)``
    to its first end (termination or truncation), one ``act(obs)`` for all sub-envs a step.

    ``on_step(action, reward, terminated, truncated, infos, running)`` sees every step;
    ``running`` marks the sub-envs whose first episode had not ended before it (the others
    have auto-reset and fly on unrecorded until the last one ends). The periodic evaluation
    during training and :func:`rocketland.evaluation.fly_batched` are hooks on it.
    """
    obs, _ = env.reset(**reset_kwargs)
    done = np.zeros(env.num_envs, dtype=bool)
    while not done.all():
        action = act(obs)
        obs, reward, terminated, truncated, infos = env.step(action)
        running = ~done
        on_step(action, reward, terminated, truncated, infos, running)
        done |= running & (terminated | truncated)


def evaluate(agent: Actor, env: gym.vector.VectorEnv, scaler: ActionScaler,
             seed: int) -> dict[str, float]:
    """One deterministic episode per sub-env, sub-env i reset with ``seed + i``."""
    n = env.num_envs
    returns = np.zeros(n)
    lengths = np.zeros(n, dtype=np.int64)
    successes: list[bool] = []

    def record(action, reward, terminated, truncated, infos, running):
        returns[running] += reward[running]
        lengths[running] += 1
        for i in np.flatnonzero(running & (terminated | truncated)):
            success = episode_success(infos, i)
            if success is not None:
                successes.append(success)

    fly_first_episodes(lambda obs: scaler.to_env(agent.act(obs)), env, record, seed=seed)
    out = {"eval/episodic_return": float(returns.mean()),
           "eval/episodic_return_std": float(returns.std()),
           "eval/episodic_length": float(lengths.mean())}
    if successes:
        out["eval/success_rate"] = float(np.mean(successes))
    return out


__all__ = ["ActionScaler", "Actor", "episode_success", "evaluate", "evaluation_env_kwargs", "fly_first_episodes",
           "make_vector_env"]
