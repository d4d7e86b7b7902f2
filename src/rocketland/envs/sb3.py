"""A Stable-Baselines3 ``VecEnv`` over the batched kernel: N landings in one call per step.

>>> from stable_baselines3 import PPO                                     # doctest: +SKIP
>>> from rocketland.envs.sb3 import RocketLandingSB3VecEnv
>>> env = RocketLandingSB3VecEnv(256, seed=0)                             # doctest: +SKIP
>>> PPO("MlpPolicy", env, n_steps=64, batch_size=4096).learn(200_000)     # doctest: +SKIP

``DummyVecEnv([lambda: gym.make(ENV_ID)] * 256)`` steps 256 Python envs one after another;
this adapter steps them together through :class:`~rocketland.envs.vector.RocketLandingVectorEnv`
(same transitions) and follows SB3's conventions: auto-reset, with the last observation of an
episode in ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]`` on a
truncation, ``"episode"`` (``r``, ``l``, ``t``, as ``Monitor`` writes it) and
``"is_success"`` (C1) at every episode end, plus the env's ``end_reason``, ``success_5m``,
``landing_point`` and ``touchdown_velocity`` there; ``seed()`` seeds the next ``reset()``
(env i with ``seed + i``, as SB3's own vec envs do).

Requires stable-baselines3 (a dev dependency of rocketland; ``pip install stable-baselines3``).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError("rocketland.envs.sb3 needs stable-baselines3: pip install stable-baselines3") from exc

from rocketland.envs.vector import RocketLandingVectorEnv


class RocketLandingSB3VecEnv(VecEnv):
    """``num_envs`` landings as one SB3 ``VecEnv`` (keyword arguments as for the env).

    ``get_attr(name)`` reads the shared vector env (``config``, ``task``,
    ``single_observation_space``, ...; every index gets the same object) or, for ``states``,
    each env's physics state; ``set_attr`` is refused (the sub-envs share one config);
    ``env_method(name, ...)`` calls a method of the shared vector env once and returns its
    result for each index asked for.
    """

    def __init__(self, num_envs: int, seed: int | None = None, **env_kwargs: Any):
        self.venv = RocketLandingVectorEnv(num_envs, seed=seed, **env_kwargs)
        super().__init__(self.venv.num_envs, self.venv.single_observation_space,
                         self.venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._start = time.perf_counter()

    # -- the VecEnv interface ------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        if any(options for options in self._options):
            raise ValueError("RocketLandingSB3VecEnv.reset takes no options (set_options is not supported)")
        # seed() sets every env's seed; without it the generators go on
        seeds = None if any(s is None for s in self._seeds) else [int(s) for s in self._seeds]
        obs, _ = self.venv.reset(seed=seeds)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("call step_async(actions) before step_wait()")
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if np.any(dones):
            elapsed = round(time.perf_counter() - self._start, 6)
            final_obs = info["final_obs"]
            for i in np.flatnonzero(dones):
                infos[i] = {
                    "terminal_observation": final_obs[i],
                    "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                    "episode": {"r": float(info["episode_return"][i]), "l": int(info["episode_length"][i]),
                                "t": elapsed},
                    "is_success": bool(info["success"][i]),
                    "success_5m": bool(info["success_5m"][i]),
                    "end_reason": str(info["end_reason"][i]),
                    "landing_point": info["landing_point"][i],
                    "touchdown_velocity": info["touchdown_velocity"][i],
                }
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def _indices(self, indices: None | int | Iterable[int]) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int | np.integer):
            return [int(indices)]
        out = [int(i) for i in indices]
        bad = [i for i in out if not 0 <= i < self.num_envs]
        if bad:
            raise ValueError(f"env indices must be in [0, {self.num_envs - 1}], got {bad}")
        return out

    def get_attr(self, attr_name: str, indices: None | int | Iterable[int] = None) -> list[Any]:
        idx = self._indices(indices)
        if attr_name == "states":
            states = self.venv.states
            return [states[i] for i in idx]
        value = getattr(self.venv, attr_name)  # AttributeError names the attribute
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: None | int | Iterable[int] = None) -> None:
        raise AttributeError(f"cannot set {attr_name!r}: the {self.num_envs} landings share one vector env "
                             "and config; build a new RocketLandingSB3VecEnv with the keyword arguments instead")

    def env_method(self, method_name: str, *method_args: Any, indices: None | int | Iterable[int] = None,
                   **method_kwargs: Any) -> list[Any]:
        idx = self._indices(indices)
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type, indices: None | int | Iterable[int] = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]
