"""Replay buffer: preallocated NumPy ring buffer of (obs, action, reward, next_obs, terminated).

The one subtle part of off-policy training with vector environments lives here, in
:meth:`ReplayBuffer.add_vector_step` and nowhere else:

* Gymnasium's SAME_STEP autoreset hands back, for an env whose episode just ended, the *first*
  observation of the next episode; the true last observation is ``info["final_obs"][i]``. The
  transition must be stored with the true last observation, or the critic would bootstrap
  from an unrelated state.
* Only ``terminated`` (the MDP reached an absorbing state: landed, crashed) stops
  bootstrapping. ``truncated`` (time limit, or a checkpoint cutting the episode) is not a
  property of the task, so the target still bootstraps from ``next_obs``: we store
  ``terminated`` alone as the done mask (Pardo et al. 2018, "Time Limits in RL").
* n-step returns (:class:`NStepWindow`) sum the rewards of up to n steps of one env into a
  transition and stop at the first end of its episode, whichever kind: a termination stops
  the bootstrap, a truncation bootstraps from its true final observation. Each transition
  keeps the number of rewards it sums (``steps``), so the target discounts by gamma^steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def true_next_obs(next_obs: np.ndarray, infos: dict[str, Any], done: np.ndarray) -> np.ndarray:
    """Replace autoreset first-observations with the real final observation where ``done``
    (one vectorised copy; ``final_obs`` may be an [N, obs_dim] array, as the rocket vector env
    gives it, or gymnasium's object array of per-env observations)."""
    real = np.array(next_obs, copy=True)
    if not np.any(done):
        return real
    if "final_obs" not in infos:
        raise ValueError(
            "vector env ended an episode without info['final_obs']: build it with "
            "autoreset_mode=AutoresetMode.SAME_STEP")
    mask = np.asarray(infos.get("_final_obs", done), dtype=bool)
    if mask.any():
        rows = np.asarray(infos["final_obs"])[mask]
        real[mask] = np.stack(rows) if rows.dtype == object else rows
    return real


class ReplayBuffer:
    """Ring buffer with room for ``capacity`` transitions, all arrays allocated up front."""

    ARRAYS = ("obs", "actions", "rewards", "next_obs", "terminated", "steps")

    def __init__(self, obs_dim: int, act_dim: int, capacity: int = 1_000_000):
        self.obs_dim, self.act_dim, self.capacity = int(obs_dim), int(act_dim), int(capacity)
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rewards = np.zeros((capacity,), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        # the bootstrap mask: 1 where the next state is absorbing (terminated), 0 otherwise
        self.terminated = np.zeros((capacity,), dtype=np.float32)
        # rewards summed into each transition (n-step returns; 1 = the one-step transition)
        self.steps = np.ones((capacity,), dtype=np.float32)
        self.pos = 0  # next slot to write
        self.size = 0  # number of valid transitions

    def __len__(self) -> int:
        return self.size

    def add(self, obs, actions, rewards, next_obs, terminated, steps=None) -> None:
        """Store a batch of transitions whose ``next_obs`` is already the true next state
        (``steps``: rewards summed into each, default 1)."""
        n = len(rewards)
        steps = np.ones(n, dtype=np.float32) if steps is None else steps
        if n > self.capacity:  # only the newest ``capacity`` rows survive the wrap
            obs, actions, rewards, next_obs, terminated, steps = (
                np.asarray(x)[n - self.capacity:]
                for x in (obs, actions, rewards, next_obs, terminated, steps))
            self.pos = (self.pos + n - self.capacity) % self.capacity
            n = self.capacity
        # at most two contiguous slices (before and after the wrap), no index arrays
        first = min(n, self.capacity - self.pos)
        for dst, src in ((slice(self.pos, self.pos + first), slice(0, first)),
                         (slice(0, n - first), slice(first, n))):
            if dst.stop > dst.start:
                self.obs[dst] = np.asarray(obs)[src]
                self.actions[dst] = np.asarray(actions)[src]
                self.rewards[dst] = np.asarray(rewards)[src]
                self.next_obs[dst] = np.asarray(next_obs)[src]
                self.terminated[dst] = np.asarray(terminated)[src]
                self.steps[dst] = np.asarray(steps)[src]
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def add_vector_step(self, obs, actions, rewards, next_obs, terminated, truncated,
                        infos: dict[str, Any]) -> None:
        """Store one step of a SAME_STEP-autoreset vector env (see module docstring)."""
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        real_next = true_next_obs(next_obs, infos, terminated | truncated)
        self.add(obs, actions, rewards, real_next, terminated.astype(np.float32))

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Uniform sample with replacement (as SB3 and CleanRL do)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self.size, size=batch_size)
        return {name: getattr(self, name)[idx] for name in self.ARRAYS}

    # --- persistence: plain numeric arrays only, so loading never needs pickle -------------
    def state_arrays(self) -> dict[str, np.ndarray]:
        arrays = {name: getattr(self, name)[: self.size] for name in self.ARRAYS}
        arrays["meta"] = np.array([self.pos, self.size, self.capacity, self.obs_dim,
                                   self.act_dim], dtype=np.int64)
        return arrays

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        try:
            pos, size, capacity, obs_dim, act_dim = (int(v) for v in arrays["meta"])
        except (KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"replay buffer file lacks valid metadata: {exc}") from exc
        if (capacity, obs_dim, act_dim) != (self.capacity, self.obs_dim, self.act_dim):
            raise ValueError(
                f"replay buffer was saved with capacity/obs_dim/act_dim "
                f"{(capacity, obs_dim, act_dim)}, this run has "
                f"{(self.capacity, self.obs_dim, self.act_dim)}")
        for name in self.ARRAYS:
            if name == "steps" and name not in arrays:
                self.steps[:size] = 1.0  # a checkpoint from before n-step returns: one-step
                continue
            data = arrays[name]
            if data.shape[0] != size:
                raise ValueError(f"replay buffer array {name!r} has {data.shape[0]} rows, "
                                 f"expected {size}")
            getattr(self, name)[:size] = data
        self.pos, self.size = pos, size


class NStepWindow:
    """n-step transitions of a vector env (Sutton & Barto 2018, section 7.1; Rainbow and
    FastTD3 use them), written to a :class:`ReplayBuffer`.

    The newest ``n`` vector steps wait in the window; the oldest then becomes, for each env,
    ``(s_t, a_t, sum_{j<k} gamma^j r_{t+j}, s_{t+k}, terminated_{t+k-1}, k)`` with ``k`` up to
    ``n``, cut at the first step that ended the env's episode (terminated or truncated; the
    next episode's steps never mix in). :meth:`flush` writes out what waits with fewer than
    ``n`` steps, bootstrapping from the last one (a checkpoint resets every env, so an episode
    cut there is a truncation). ``n = 1`` stores each step as it comes, exactly as
    :meth:`ReplayBuffer.add_vector_step`.
    """

    def __init__(self, buffer: ReplayBuffer, n: int, gamma: float):
        if n < 1:
            raise ValueError(f"n-step window needs n >= 1, got {n}")
        self.buffer, self.n, self.gamma = buffer, int(n), float(gamma)
        self.window: list[tuple[np.ndarray, ...]] = []

    def add_vector_step(self, obs, actions, rewards, next_obs, terminated, truncated,
                        infos: dict[str, Any]) -> None:
        """Take one step of a SAME_STEP-autoreset vector env (see the module docstring)."""
        terminated = np.asarray(terminated, dtype=bool)
        done = terminated | np.asarray(truncated, dtype=bool)
        real_next = true_next_obs(next_obs, infos, done)
        self.window.append((np.asarray(obs), np.asarray(actions), np.asarray(rewards, dtype=np.float64),
                            real_next, terminated, done))
        if len(self.window) == self.n:
            self._write_oldest()

    def flush(self) -> None:
        """Write every waiting step (an episode cut here bootstraps from its last state)."""
        while self.window:
            self._write_oldest()

    def _write_oldest(self) -> None:
        obs, actions, ret, next_obs, term, done = self.window.pop(0)
        if self.window:
            ret, next_obs, term = ret.copy(), next_obs.copy(), term.copy()
            steps = np.ones(len(ret), dtype=np.float32)
            alive = ~done
            for j, (_, _, r, nxt, t, d) in enumerate(self.window, start=1):
                ret[alive] += self.gamma ** j * r[alive]
                next_obs[alive], term[alive] = nxt[alive], t[alive]
                steps[alive] += 1.0
                alive &= ~d
        else:
            steps = None
        self.buffer.add(obs, actions, ret, next_obs, term.astype(np.float32), steps)
