"""The off-policy training loop (DDPG, TD3, SD3): collect with a vector env, learn, log,
evaluate, checkpoint; and :func:`make_trainer` / :func:`resume_trainer`, which pick this
trainer or :class:`rocketland.ppo_training.PPOTrainer` by ``agent.algo``.

Read top to bottom like a CleanRL script, but resumable: seeding, checkpoints as segment
boundaries and the run directory's layout are :mod:`rocketland.runs`'s, shared with PPO. An
off-policy checkpoint also holds the replay buffer (``replay.npz``, plain arrays); the
warm-up actions, exploration noise and replay sampling come from the run's NumPy generator,
the target noise from the agent's torch generator.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rocketland.agents.buffer import NStepWindow, ReplayBuffer
from rocketland.agents.core import OffPolicyAgent, make_agent
from rocketland.agents.policy import load_policy, save_policy
from rocketland.config import TrainConfig, config_from_dict
from rocketland.io import atomic_write_bytes, progress_rows
from rocketland.rollout import evaluate
from rocketland.runs import (
    Checkpoint,
    RunBase,
    _read_json,
    check_new_run_dir,
    checkpoint_directory,
    load_checkpoint,
    machine_description,
    read_kept_policy,
    training_record,
    write_checkpoint,
    write_kept_policy,
)


def updates_due(updates_per_step: float, learning_starts: int, global_step: int, n: int) -> int:
    """Gradient updates owed after a vector step of ``n`` env steps that ended at
    ``global_step``: ``floor(u (g - ls + n))`` updates are due in total by step ``g`` once
    ``g >= ls``, so a fractional ratio spreads evenly and needs no saved state to resume
    (an integer ratio gives exactly ``u n`` per vector step)."""
    def total(g: int) -> int:
        return int(math.floor(updates_per_step * (g - learning_starts + n) + 1e-9)) if g >= learning_starts else 0

    return total(global_step) - total(global_step - n)


def warm_start(agent: OffPolicyAgent, path: str | Path, cfg: TrainConfig) -> dict[str, Any]:
    """Load ``run.init_policy`` into ``agent`` (networks and targets); returns what the run
    records about it: the file, the networks loaded and the file's own training record
    (without its config, which the file keeps)."""
    meta_path = Path(path)
    policy = load_policy(meta_path)  # clear errors for missing or corrupt files
    meta = policy.meta
    have = {**meta, "actor_hidden_sizes": policy.actor_hidden_sizes}  # older files: none stored
    mismatch = {key: (have.get(key), want) for key, want in (
        ("algo", cfg.agent.algo), ("obs_dim", agent.obs_dim), ("act_dim", agent.act_dim),
        ("hidden_sizes", list(cfg.agent.hidden_sizes)),
        ("actor_hidden_sizes", list(cfg.agent.actor_widths))) if have.get(key) != want}
    if mismatch:
        raise ValueError(f"run.init_policy {path}: does not fit this run (file, run): {mismatch}")
    loaded = agent.load_policy_weights(policy.nets)
    earlier = {k: v for k, v in (meta.get("training") or {}).items() if k != "config"}
    return {"path": str(meta_path), "networks": loaded, "training": earlier}


def export_policy(run_dir: str | Path, out: str | Path) -> Path:
    """Write the policy of ``run_dir``'s latest checkpoint to ``out`` (``NAME.json`` +
    ``NAME.safetensors``, with the training record; with ``run.keep_best`` the networks it
    kept), plus ``NAME_progress.csv`` (DDPG, TD3, SD3): one row per finished training episode
    up to that checkpoint, and, for a run that learned alone (no imitation, no initial
    policy), ``NAME_curve.csv``: the returns condensed per ``run.eval_every`` env steps (at
    most 1M) and every periodic evaluation's C1 (both for Fig. 3). Works on a running run:
    it reads only the verified checkpoint and the metrics rows it covers."""
    run_dir, out = Path(run_dir), Path(out)
    if out.suffix != ".json":
        raise ValueError(f"--out must name a .json policy file, got {out}")
    ckpt = load_checkpoint(run_dir)
    try:
        cfg = config_from_dict(ckpt.state["config"])
        state = ckpt.state
        env = gym.make(cfg.run.env_id, **cfg.env_kwargs)
        obs_dim, act_dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
        low, high = env.action_space.low, env.action_space.high
        env.close()
        if cfg.agent.algo == "ppo":
            from rocketland.agents.ppo import PPOAgent

            agent = PPOAgent(obs_dim, act_dim, cfg.agent, "cpu", cfg.run.seed)
        else:
            agent = make_agent(obs_dim, act_dim, cfg.agent, "cpu", cfg.run.seed)
        agent.load_state_tensors(ckpt.tensors)
        record = training_record(cfg, state["global_step"], state["episodes"], agent.num_updates,
                                 state.get("wall_clock_s", float("nan")), state.get("machine", {}),
                                 state.get("last_eval", {}), state)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"checkpoint of {run_dir} lacks {exc}") from exc
    # everything is read and checked before anything is written; the .json goes last
    keeps_best = cfg.run.keep_best and state.get("best_eval") is not None
    if keeps_best:  # the checkpoint's own copy (older checkpoints: run_dir/best.json)
        read_kept_policy(run_dir, state["best_eval"], ckpt.kept)
    logs: dict[str, list[str]] = {}
    learned_alone = not cfg.imitation.enabled and not cfg.run.init_policy
    if learned_alone:  # Fig. 3, learning alone: returns per bucket of env steps, every evaluation
        from rocketland.plots import LEARNING_CURVE_HEADER, learning_curve_rows

        bucket = cfg.run.eval_every if 0 < cfg.run.eval_every < 1_000_000 else 1_000_000
        curve = learning_curve_rows(run_dir / "metrics.csv", bucket_steps=bucket,
                                    max_bytes=int(state["csv_offset"]))
        logs[f"{out.stem}_curve.csv"] = [LEARNING_CURVE_HEADER] + [f"{k},{s},{e},{v!r}" for k, s, e, v in curve]
    if cfg.agent.algo != "ppo":  # one row per episode (PPO ends hundreds of thousands)
        progress = progress_rows(run_dir / "metrics.csv", int(state["csv_offset"]))
        lines = ["episode,global_step,episodic_return,episodic_length,success_rate"]
        lines += [",".join(repr(v) if isinstance(v, float) else str(v) for v in row) for row in progress]
        logs[f"{out.stem}_progress.csv"] = lines
    out.parent.mkdir(parents=True, exist_ok=True)
    for log_name, lines in logs.items():
        atomic_write_bytes(out.parent / log_name, ("\n".join(lines) + "\n").encode())
    if keeps_best:
        return write_kept_policy(run_dir, out, record, state["best_eval"], ckpt.kept)
    return save_policy(agent, out.parent, env_id=cfg.run.env_id, env_kwargs=cfg.env_kwargs,
                       action_low=low, action_high=high, training=record, stem=out.stem)


class Trainer(RunBase):
    """``Trainer(cfg, run_dir).train()``; ``Trainer.resume(run_dir).train()`` continues."""

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, *, progress: bool = True,
                 tensorboard: bool = True, _checkpoint: Checkpoint | None = None):
        self._setup(cfg, run_dir, progress, tensorboard, _checkpoint)
        run, agent_cfg = cfg.run, cfg.agent
        self.agent = make_agent(self.obs_dim, self.act_dim, agent_cfg, self.device, run.seed)
        self.init_policy_record: dict[str, Any] | None = None
        if run.init_policy and _checkpoint is None:
            self.init_policy_record = warm_start(self.agent, run.init_policy, cfg)
        # full capacity even for short runs (pages never written are never allocated), so a
        # run extended on resume keeps exactly the buffer an uninterrupted run would have
        self.buffer = ReplayBuffer(self.obs_dim, self.act_dim, agent_cfg.buffer_size)
        self.window = NStepWindow(self.buffer, agent_cfg.n_step, agent_cfg.gamma)
        # imitation (rocketland.imitation): the teacher's labels and the phase's record
        self.teacher_labels: dict[str, np.ndarray] | None = None
        self.imitation_record: dict[str, Any] | None = None
        if cfg.imitation.enabled:
            from rocketland.imitation import check_teacher_fits

            check_teacher_fits(cfg, self.scaler.low, self.scaler.high)
            if agent_cfg.obs_normalization:  # the teacher's labels are fitted on raw observations
                raise ValueError("agent.obs_normalization = true does not combine with an "
                                 "[imitation] teacher; set one of them off")
        self._open_log(_checkpoint)

    # --- resume ----------------------------------------------------------------------------

    def _restore(self, ckpt: Checkpoint) -> int:
        s = ckpt.state
        try:
            self.agent.load_state_tensors(ckpt.tensors)
            self.buffer.load_state_arrays(ckpt.replay)
            self.init_policy_record = s.get("init_policy")
            self.imitation_record = s.get("imitation")
            if self.cfg.imitation.enabled:
                self.teacher_labels = {"obs": ckpt.replay["teacher_obs"],
                                       "actions": ckpt.replay["teacher_actions"]}
            return self._restore_counters(ckpt)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"checkpoint state is incomplete or invalid: {exc}") from exc

    # --- checkpoint ------------------------------------------------------------------------
    def save_checkpoint(self) -> Path:
        tensors = self.agent.state_tensors()
        tensors["rng.torch_global"] = torch.get_rng_state()
        arrays = self.buffer.state_arrays()
        if self.teacher_labels is not None:
            arrays["teacher_obs"] = self.teacher_labels["obs"]
            arrays["teacher_actions"] = self.teacher_labels["actions"]
        state = {**self._common_state(), "init_policy": self.init_policy_record,
                 "imitation": self.imitation_record}
        return write_checkpoint(self.run_dir, self.global_step, tensors, state, arrays)

    # --- the loop --------------------------------------------------------------------------
    def _draw_noise_std(self, n: int) -> np.ndarray | None:
        """Exploration std of ``n`` starting episodes: FastTD3's mixed noise (uniform in
        [exploration_noise, exploration_noise_max]) when the max is set, else None (the
        agent's fixed exploration_noise)."""
        lo, hi = self.cfg.agent.exploration_noise, self.cfg.agent.exploration_noise_max
        return self.rng.uniform(lo, hi, n) if hi > 0 else None

    def _start_segment(self) -> np.ndarray:
        obs = super()._start_segment()
        self.noise_std = self._draw_noise_std(self.cfg.run.num_envs)
        return obs

    def _finish_episode(self, i: int, infos: dict[str, Any]) -> None:
        super()._finish_episode(i, infos)
        if self.noise_std is not None:  # the env's next episode draws its own std
            self.noise_std[i] = self._draw_noise_std(1)[0]

    def _run_eval(self) -> None:
        if self.last_eval_step == self.global_step:
            return  # logged before the checkpoint this run resumed from: one row per evaluation
        self.last_eval = evaluate(self.agent, self.eval_envs, self.scaler, self.cfg.run.eval_seed)
        self.last_eval_step = self.global_step
        for tag, value in self.last_eval.items():
            self.log.log(self.global_step, tag, value)
        self._after_eval()

    def train(self, *, _stop_after: int | None = None) -> dict[str, Any]:
        """Run to ``run.total_steps`` env steps. ``_stop_after`` (tests) simulates a crash:
        it returns after that many env steps without writing a final checkpoint."""
        run, agent_cfg, im = self.cfg.run, self.cfg.agent, self.cfg.imitation
        n = run.num_envs
        if im.enabled and self.teacher_labels is None:
            from rocketland.imitation import pretrain

            self.teacher_labels, self.imitation_record = pretrain(
                self.agent, self.cfg, self.buffer, progress=self.progress)
            self._run_eval()  # the cloned policy, at env step 0 of RL
            self.imitation_record["eval"] = dict(self.last_eval)
        obs = self._open_segment()
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=run.total_steps, initial=self.global_step, unit="step",
                       dynamic_ncols=True, smoothing=0.05, mininterval=1.0)
        start_time, start_step = time.perf_counter(), self.global_step
        metrics: dict[str, torch.Tensor] = {}
        while self.global_step < run.total_steps:
            # 1. act: uniform warm-up, then the policy plus Gaussian exploration (the running
            # observation statistics, when kept, first take in this step's observations)
            self.agent.update_obs_stats(obs)
            if self.global_step < agent_cfg.learning_starts:
                action = self.rng.uniform(-1.0, 1.0, (n, self.act_dim)).astype(np.float32)
            else:
                action = self.agent.act(obs, self.rng, self.noise_std)
            next_obs, reward, terminated, truncated, infos = self.envs.step(
                self.scaler.to_env(action))
            # 2. store (the buffer module handles final_obs, terminated-vs-truncated and
            # n-step returns)
            self.window.add_vector_step(obs, action, reward, next_obs, terminated, truncated,
                                        infos)
            obs = next_obs
            self.global_step += n
            # 3. episode statistics
            self.ep_return += reward
            self.ep_length += 1
            for i in np.flatnonzero(terminated | truncated):
                self._finish_episode(int(i), infos)
            # 4. learn; none while the buffer is still empty (with n-step returns the first
            # transitions leave the window n vector steps in, which learning_starts may precede)
            due = updates_due(agent_cfg.updates_per_step, agent_cfg.learning_starts,
                              self.global_step, n)
            for _ in range(due if len(self.buffer) else 0):
                metrics = self.agent.update(self.buffer.sample(agent_cfg.batch_size, self.rng),
                                            **self._teacher_terms())
            # 5. log, evaluate, checkpoint
            if self.global_step % run.log_every < n and metrics:
                for tag, value in metrics.items():
                    self.log.log(self.global_step, tag, float(value))
                sps = (self.global_step - start_step) / max(time.perf_counter() - start_time, 1e-9)
                self.log.log(self.global_step, "charts/SPS", sps)
            if run.eval_every and self.global_step % run.eval_every < n:
                self._run_eval()
            if bar is not None:
                bar.update(n)
                if self.global_step % max(run.log_every // 10, n) < n:
                    bar.set_postfix(self._postfix(start_step, start_time), refresh=False)
            if _stop_after is not None and self.global_step >= _stop_after:
                if bar is not None:
                    bar.close()
                self.log.close()
                return {"global_step": self.global_step, "stopped": True}
            if run.checkpoint_every and self.global_step % run.checkpoint_every < n \
                    and self.global_step < run.total_steps:
                self.window.flush()  # every env restarts with the next segment
                self.save_checkpoint()
                self.segment += 1
                obs = self._start_segment()
        if bar is not None:
            bar.close()
        if not run.eval_every or self.global_step % run.eval_every >= n:
            self._run_eval()  # always end with an evaluation of the final policy
        self.window.flush()
        self.save_checkpoint()
        self._save_final_policy(training_record(self.cfg, self.global_step, self.episodes,
                                                self.agent.num_updates, self.wall_clock_s(),
                                                machine_description(), self.last_eval,
                                                {"init_policy": self.init_policy_record,
                                                 "imitation": self.imitation_record,
                                                 "first_success_mark": self.first_success_mark}))
        self.log.close()
        self.envs.close()
        self.eval_envs.close()
        return {"global_step": self.global_step, "episodes": self.episodes,
                "eval": dict(self.last_eval), "policy": str(self.run_dir / "policy.json")}

    def _teacher_terms(self) -> dict[str, Any]:
        """The update's imitation arguments: critics alone for the first
        ``critic_warmup_updates``, then a cloning batch with weight ``bc_weight``."""
        im = self.cfg.imitation
        if self.teacher_labels is None:
            return {}
        if self.agent.num_updates < im.critic_warmup_updates:
            return {"update_actor": False}
        weight = im.bc_weight
        if weight <= 0.0:
            return {}
        idx = self.rng.integers(0, len(self.teacher_labels["obs"]), size=self.cfg.agent.batch_size)
        return {"cloning": {"obs": self.teacher_labels["obs"][idx],
                            "actions": self.teacher_labels["actions"][idx], "weight": weight}}

    def _postfix(self, start_step: int, start_time: float) -> dict[str, str]:
        sps = (self.global_step - start_step) / max(time.perf_counter() - start_time, 1e-9)
        post = self._postfix_counts(sps)
        if "eval/episodic_return" in self.last_eval:
            post["eval"] = f"{self.last_eval['eval/episodic_return']:.1f}"
        return post


def make_trainer(cfg: TrainConfig, run_dir: str | Path, *, force: bool = False, **kwargs: Any):
    """The trainer of ``cfg.agent.algo``: :class:`Trainer` (DDPG/TD3/SD3) or
    :class:`rocketland.ppo_training.PPOTrainer`, after :func:`check_new_run_dir`."""
    check_new_run_dir(run_dir, force)
    if cfg.agent.algo == "ppo":
        from rocketland.ppo_training import PPOTrainer

        return PPOTrainer(cfg, run_dir, **kwargs)
    return Trainer(cfg, run_dir, **kwargs)


def resume_trainer(run_dir: str | Path, **kwargs: Any):
    """Resume ``run_dir`` with the trainer of the algorithm its checkpoint names.

    Refused: a ``--total-steps`` below the checkpoint's step, and a checkpoint whose
    configuration is not the run directory's own ``config.json`` (e.g. a ``checkpoints/``
    folder copied from another run)."""
    run_dir = Path(run_dir)
    if not (run_dir / "checkpoints" / "latest.json").exists():
        raise FileNotFoundError(f"{run_dir} holds no checkpoint ({run_dir / 'checkpoints' / 'latest.json'} "
                                "does not exist); start a new run without --resume")
    state = _read_json(run_dir / "checkpoints" / "latest.json")
    algo = None
    try:
        directory = checkpoint_directory(run_dir / "checkpoints", state["directory"])
        saved = _read_json(directory / "state.json")
        algo = saved["config"]["agent"]["algo"]
        _check_resume(run_dir, saved, kwargs.get("total_steps"))
    except (KeyError, TypeError, AttributeError):
        pass  # Trainer.resume reports the damage
    if algo == "ppo":
        from rocketland.ppo_training import PPOTrainer

        return PPOTrainer.resume(run_dir, **kwargs)
    return Trainer.resume(run_dir, **kwargs)


def _normalised_config(values: Any) -> Any:
    """A saved configuration with every setting filled in (a run written before a setting
    existed holds its default), so that two saves of one run compare equal; as saved where
    it does not parse (the comparison then refuses it)."""
    try:
        return config_from_dict(values).to_dict()
    except (ValueError, TypeError, KeyError, AttributeError):
        return values


def _check_resume(run_dir: Path, state: dict[str, Any], total_steps: int | None) -> None:
    step = int(state["global_step"])
    if total_steps is not None and total_steps < step:
        raise ValueError(f"--total-steps {total_steps} is below the checkpoint's {step} env steps "
                         f"in {run_dir}; give at least {step}")
    config_path = run_dir / "config.json"
    if config_path.exists():
        own = _normalised_config(_read_json(config_path))
        theirs = _normalised_config(dict(state["config"]))
        if isinstance(own, dict):
            own_run = {k: v for k, v in (own.get("run") or {}).items() if k != "total_steps"}
            their_run = {k: v for k, v in (theirs.get("run") or {}).items() if k != "total_steps"}
            same = ({k: v for k, v in own.items() if k != "run"} == {k: v for k, v in theirs.items() if k != "run"}
                    and own_run == their_run)
            if not same:
                raise ValueError(f"the checkpoint in {run_dir / 'checkpoints'} was written by another "
                                 f"configuration than {config_path} (a checkpoints/ folder of another "
                                 "run?); refusing to continue it here")


def train(cfg: TrainConfig, run_dir: str | Path, **kwargs: Any) -> dict[str, Any]:
    """Convenience: a fresh run to completion."""
    return make_trainer(cfg, run_dir, **kwargs).train()


__all__ = ["Trainer", "export_policy", "make_trainer", "resume_trainer", "train", "updates_due", "warm_start"]
