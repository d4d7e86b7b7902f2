"""A batched vector env on the batched physics: N rockets stepped by one kernel call."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from rocketland.envs import compiled
from rocketland.envs.config import LandingConfig
from rocketland.envs.disturbances import DisturbanceBatch
from rocketland.envs.reward import TERM_NAMES
from rocketland.envs.task import ACTION_DIM, END_REASONS, LandingTask, validate_actions

_REASON_NAMES = np.array(END_REASONS, dtype=object)


class RocketLandingVectorEnv(VectorEnv):
    """``num_envs`` independent landings stepped together.

    Transitions equal those of ``num_envs`` :class:`RocketLandingEnv` instances (inside the
    registration's time limit) seeded with ``seed + i``: each sub-env has its own generator,
    drawn from in the same order.

    Autoreset is gymnasium's SAME_STEP mode: where ``terminated | truncated``, the returned
    observation is already the first of the next episode, and the last one is in
    ``info["final_obs"]`` (mask ``info["_final_obs"]``). ``info`` holds, per env, ``success``,
    ``success_5m``, ``end_reason`` (strings; "" while flying, "time_limit" on truncation),
    ``landing_point``, ``touchdown_velocity``, ``episode_return``, ``episode_length`` and
    ``propellant_used``, valid where the episode ended, and ``reward_terms`` every step.

    A step is one compiled call over the rows (:func:`rocketland.envs.compiled.step_rows`);
    the rows that touch down that step (and, with any disturbance on, every row) run through
    :class:`~rocketland.envs.task.LandingTask`, the reference the compiled step equals bit for
    bit.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, seed: int | None = None, **kwargs: Any):
        if not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.config = LandingConfig.from_kwargs(**kwargs)
        self.task = LandingTask(self.config)
        self.num_envs = int(num_envs)
        bound = self.task.obs_bound
        self.single_observation_space = spaces.Box(-bound, bound, (self.task.obs_dim,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        # disturbance models (config.disturbances), None when all are off
        self._dist = (DisturbanceBatch(self.config, self.num_envs, self.task.model.params)
                      if self.config.disturbances.on else None)
        if seed is not None:
            self._seed(seed)
        # the compiled step knows the nominal task (no disturbances)
        self._compiled = self._dist is None
        self._params = self.task.model.params
        self._constants = compiled.pack_constants(self.config, float(bound))
        n = self.num_envs
        self._states = np.zeros((n, 14))
        self._states[:, 6] = 1.0
        self._states[:, 13] = self.config.initial.mass
        self._prev = np.zeros((n, ACTION_DIM))
        self._steps = np.zeros(n, dtype=np.int64)
        self._returns = np.zeros(n)
        self._low_start = np.zeros(n, dtype=bool)
        self._needs_reset = True

    def _seed(self, seed: int | list[int]) -> None:
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int | np.integer) else list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed list must have {self.num_envs} entries, got {len(seeds)}")
        self._rngs = [seeding.np_random(int(s))[0] for s in seeds]

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is not None:
            self._seed(seed)
        if options:
            raise ValueError("RocketLandingVectorEnv.reset takes no options; set exact states with "
                             "RocketLandingEnv.reset(options={'initial_state': ...})")
        for i in range(self.num_envs):
            self._reset_one(i)
        self._needs_reset = False
        return self._observe(self._states), {}

    def _observe(self, states: np.ndarray, euler: np.ndarray | None = None) -> np.ndarray:
        """Observations of ``states``: with navigation errors on, of what the sensors report."""
        if self._dist is not None and "navigation" in self._dist.models:
            return self.task.observe(self._dist.estimate(states, self._steps), self._prev)
        return self.task.observe(states, self._prev, euler)

    def _reset_one(self, i: int) -> None:
        scale = 1.0 if self._dist is None else self._dist.begin(i, self._rngs[i])
        self._states[i], self._low_start[i] = self.task.sample_start(self._rngs[i], scale)
        self._prev[i] = 0.0
        self._steps[i] = 0
        self._returns[i] = 0.0

    def step(self, actions):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = validate_actions(actions, self.num_envs)
        start_mass = self.config.initial.mass
        if self._compiled:
            nxt, reward, terms, terminated, success, success_5m, reasons, obs = self._step_compiled(a)
        else:
            nxt, reward, terms, terminated, outcome = self.task.step(self._states, a, self._steps, self._dist)
            success, success_5m, reasons = outcome["success"], outcome["success_5m"], outcome["end_reason"]
        self._states = nxt
        self._prev = np.clip(a, -1.0, 1.0)
        self._steps += 1
        self._returns += reward
        # as gymnasium's TimeLimit: truncated can be set together with terminated
        truncated = self._steps >= self.config.max_episode_steps
        if not self._compiled:
            obs = self._observe(nxt, outcome["euler"])
        done = terminated | truncated
        reasons = reasons.copy()
        reasons[truncated & ~terminated] = END_REASONS.index("time_limit")
        info: dict[str, Any] = {
            "reward_terms": terms,
            "success": success,
            "success_5m": success_5m,
            "end_reason": _REASON_NAMES[reasons],
            "end_code": reasons,
            "curriculum_start": self._low_start.copy(),
            "landing_point": nxt[:, [0, 2]],
            "touchdown_velocity": nxt[:, 3:6].copy(),
            "episode_return": self._returns.copy(),
            "episode_length": self._steps.copy(),
            "propellant_used": start_mass - nxt[:, 13],
        }
        if np.any(done):
            info["final_obs"] = obs.copy()
            info["_final_obs"] = done.copy()
            rows = np.flatnonzero(done)
            for i in rows:
                self._reset_one(int(i))
            if self._compiled:
                compiled.observe_rows(self._states, rows, self._constants, obs)
            else:
                obs = self._observe(self._states)
        return obs, reward.astype(np.float64), terminated, truncated, info

    def _step_compiled(self, a: np.ndarray):
        """:meth:`LandingTask.step` and the observation, through the compiled step; the rows
        it leaves (touchdowns, diverged states, tilts at the limit) through the task."""
        n = self.num_envs
        nxt = np.empty((n, 14))
        obs = np.empty((n, self.task.obs_dim), dtype=np.float32)
        terms = np.empty((len(TERM_NAMES), n))
        reward = np.empty(n)
        codes = np.empty(n, dtype=np.int64)
        a = np.ascontiguousarray(a)
        compiled.step_rows(self._states, a, self._steps, self._params, self._constants,
                           nxt, obs, terms, reward, codes)
        success = np.zeros(n, dtype=bool)
        success_5m = np.zeros(n, dtype=bool)
        rows = np.flatnonzero(codes == compiled.NEEDS_TASK)
        reasons = np.maximum(codes, 0)
        if rows.size:
            t_nxt, t_reward, t_terms, _, t_out = self.task.step(self._states[rows], a[rows], self._steps[rows])
            nxt[rows], reward[rows], reasons[rows] = t_nxt, t_reward, t_out["end_reason"]
            success[rows], success_5m[rows] = t_out["success"], t_out["success_5m"]
            for k, name in enumerate(TERM_NAMES):
                terms[k, rows] = t_terms[name]
            obs[rows] = self.task.observe(t_nxt, np.clip(a[rows], -1.0, 1.0), t_out["euler"])
        return nxt, reward, dict(zip(TERM_NAMES, terms, strict=True)), reasons != 0, success, success_5m, reasons, obs

    @property
    def states(self) -> np.ndarray:
        """The (N, 14) physics states (a copy)."""
        return self._states.copy()
