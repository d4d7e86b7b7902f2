"""The PPO training loop: rollouts of ``num_steps`` over ``num_envs`` parallel envs, GAE, a
clipped-surrogate update, logs, periodic evaluation, checkpoints; selected by ``algo = "ppo"``
in ``rocketland train``.

It shares the off-policy trainer's run directory layout, metrics log, evaluation and
checkpoint format (:mod:`rocketland.training`); a checkpoint holds no replay buffer, only the
networks, the observation normaliser, Adam's state and the random generators. Checkpoints fall
on rollout boundaries, where every env starts afresh from a seed derived from (run seed,
segment), as in the off-policy trainer: a resumed run equals an uninterrupted one bit for bit.

Time limits (``truncated``) are not failures: the reward of a cut step gets ``gamma V(s_T)``
of the final observation, so the advantage treats it as the episode going on (CleanRL's
continuous PPO leaves this out; Pardo et al. 2018 show why it matters).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rocketland.agents.config import PPOConfig
from rocketland.agents.ppo import PPOAgent, gae
from rocketland.config import TrainConfig
from rocketland.rollout import evaluate
from rocketland.runs import (
    Checkpoint,
    RunBase,
    machine_description,
    training_record,
    write_checkpoint,
)


class _DeterministicActor:
    """The ``agent.act(obs) -> actions in [-1, 1]`` face that :func:`rocketland.rollout.evaluate` calls."""

    def __init__(self, agent: PPOAgent):
        self.agent = agent

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.agent.device)
        return self.agent.actor(obs_t).cpu().numpy()


class PPOTrainer(RunBase):
    """``PPOTrainer(cfg, run_dir).train()``; ``PPOTrainer.resume(run_dir).train()`` continues."""

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, *, progress: bool = True,
                 tensorboard: bool = True, _checkpoint: Checkpoint | None = None):
        if not isinstance(cfg.agent, PPOConfig):
            raise ValueError("PPOTrainer needs agent.algo = 'ppo'")
        if cfg.run.init_policy:
            raise ValueError("run.init_policy: PPO runs start from scratch")
        self._setup(cfg, run_dir, progress, tensorboard, _checkpoint)
        run, pc = cfg.run, cfg.agent
        self.agent = PPOAgent(self.obs_dim, self.act_dim, pc, self.device, run.seed)
        self.batch_size = run.num_envs * pc.num_steps
        if self.batch_size < pc.num_minibatches:
            raise ValueError(f"agent.num_minibatches = {pc.num_minibatches} exceeds the rollout "
                             f"of num_envs x num_steps = {self.batch_size} samples")

        self._open_log(_checkpoint)

    # --- resume and checkpoints ------------------------------------------------------------

    def _restore(self, ckpt: Checkpoint) -> int:
        try:
            self.agent.load_state_tensors(ckpt.tensors)
            return self._restore_counters(ckpt)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"checkpoint state is incomplete or invalid: {exc}") from exc

    def save_checkpoint(self) -> Path:
        tensors = self.agent.state_tensors()
        tensors["rng.torch_global"] = torch.get_rng_state()
        return write_checkpoint(self.run_dir, self.global_step, tensors, self._common_state())

    # --- the loop --------------------------------------------------------------------------
    def _run_eval(self) -> None:
        if self.last_eval_step == self.global_step:
            return  # logged before the checkpoint this run resumed from: one row per evaluation
        self.last_eval = evaluate(_DeterministicActor(self.agent), self.eval_envs, self.scaler,
                                  self.cfg.run.eval_seed)
        self.last_eval_step = self.global_step
        for tag, value in self.last_eval.items():
            self.log.log(self.global_step, tag, value)
        self._after_eval()

    def _learning_rate(self) -> float:
        pc = self.cfg.agent
        if pc.lr_schedule != "linear":
            return float(self.agent.optimizer.param_groups[0]["lr"])
        frac = 1.0 - self.global_step / self.cfg.run.total_steps
        return pc.learning_rate * max(frac, pc.lr_final_fraction)

    def _log_std_floor(self) -> float:
        pc = self.cfg.agent
        return pc.log_std_min - pc.log_std_min_decay * min(self.global_step / self.cfg.run.total_steps, 1.0)

    def train(self, *, _stop_after: int | None = None) -> dict[str, Any]:
        """Run to ``run.total_steps`` env steps (whole rollouts). ``_stop_after`` (tests)
        simulates a crash after that many env steps, without a final checkpoint."""
        run, pc = self.cfg.run, self.cfg.agent
        n, steps, dev = run.num_envs, pc.num_steps, self.device
        obs = self._open_segment()
        buf = {"obs": torch.zeros(steps, n, self.obs_dim, device=dev),
               "actions": torch.zeros(steps, n, self.act_dim, device=dev),
               "logp": torch.zeros(steps, n, device=dev), "values": torch.zeros(steps, n, device=dev),
               "rewards": torch.zeros(steps, n, device=dev), "dones": torch.zeros(steps, n, device=dev)}
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=run.total_steps, initial=self.global_step, unit="step",
                       dynamic_ncols=True, smoothing=0.05, mininterval=1.0)
        start_time, start_step = time.perf_counter(), self.global_step
        while self.global_step < run.total_steps:
            if pc.lr_schedule == "linear":
                self.agent.optimizer.param_groups[0]["lr"] = self._learning_rate()
            self.agent.log_std_floor = self._log_std_floor()
            # 1. rollout
            for t in range(steps):
                obs_t = torch.as_tensor(obs, device=dev)
                action, logp, value = self.agent.act(obs_t)
                env_action = self.scaler.to_env(np.clip(action.cpu().numpy(), -1.0, 1.0))
                next_obs, reward, terminated, truncated, infos = self.envs.step(env_action)
                done = terminated | truncated
                learn_reward = reward * pc.reward_scale
                cut = truncated & ~terminated
                if cut.any():  # a time limit is not an end: bootstrap from the final observation
                    final_obs = np.stack([infos["final_obs"][i] for i in np.flatnonzero(cut)]).astype(np.float32)
                    final = torch.as_tensor(final_obs, device=dev)
                    learn_reward = learn_reward.copy()
                    learn_reward[cut] += pc.gamma * self.agent.value(final).cpu().numpy()
                buf["obs"][t], buf["actions"][t], buf["logp"][t], buf["values"][t] = obs_t, action, logp, value
                buf["rewards"][t] = torch.as_tensor(learn_reward, dtype=torch.float32, device=dev)
                buf["dones"][t] = torch.as_tensor(done, dtype=torch.float32, device=dev)
                self.global_step += n
                self.ep_return += reward
                self.ep_length += 1
                for i in np.flatnonzero(done):
                    self._finish_episode(i, infos)
                obs = next_obs
            # 2. advantages and the update
            next_value = self.agent.value(torch.as_tensor(obs, device=dev))
            adv, returns = gae(buf["rewards"], buf["values"], buf["dones"], next_value, pc.gamma, pc.gae_lambda)
            batch = {"obs": buf["obs"].reshape(-1, self.obs_dim), "actions": buf["actions"].reshape(-1, self.act_dim),
                     "logp": buf["logp"].reshape(-1), "advantages": adv.reshape(-1),
                     "returns": returns.reshape(-1)}
            metrics = self.agent.update(batch, self.rng)
            # the normaliser learns the rollout's observations after the update, so that a
            # rollout and its update see the same normalisation (the first ratio is exactly 1)
            self.agent.actor.obs_norm.update(batch["obs"])
            # 3. log, evaluate, checkpoint (at rollout boundaries)
            sps = (self.global_step - start_step) / max(time.perf_counter() - start_time, 1e-9)
            for tag, value in {**metrics, "charts/SPS": sps}.items():
                self.log.log(self.global_step, tag, float(value))
            if run.eval_every and self._crossed(run.eval_every):
                self._run_eval()
            if bar is not None:
                bar.update(self.batch_size)
                bar.set_postfix(self._postfix(sps), refresh=False)
            if _stop_after is not None and self.global_step >= _stop_after:
                if bar is not None:
                    bar.close()
                self.log.close()
                return {"global_step": self.global_step, "stopped": True}
            if run.checkpoint_every and self._crossed(run.checkpoint_every) \
                    and self.global_step < run.total_steps:
                self.save_checkpoint()
                self.segment += 1
                obs = self._start_segment()
        if bar is not None:
            bar.close()
        if not run.eval_every or not self._crossed(run.eval_every):
            self._run_eval()
        self.save_checkpoint()
        record = training_record(self.cfg, self.global_step, self.episodes, self.agent.num_updates,
                                 self.wall_clock_s(), machine_description(), self.last_eval)
        record["first_eval_at_95"] = self.first_success_mark
        self._save_final_policy(record)
        self.log.close()
        self.envs.close()
        self.eval_envs.close()
        return {"global_step": self.global_step, "episodes": self.episodes,
                "eval": dict(self.last_eval), "policy": str(self.run_dir / "policy.json")}

    def _crossed(self, every: int) -> bool:
        """Whether the last rollout passed a multiple of ``every`` env steps."""
        return self.global_step // every > (self.global_step - self.batch_size) // every

    def _postfix(self, sps: float) -> dict[str, str]:
        post = self._postfix_counts(sps)
        if "eval/success_rate" in self.last_eval:
            post["eval C1"] = f"{100 * self.last_eval['eval/success_rate']:.0f}%"
        return post


__all__ = ["PPOTrainer"]
