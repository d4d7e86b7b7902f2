"""Learning from the guidance baseline: DAgger before RL, a cloning term during it.

Why (docs/results.md): reward design alone left the off-policy RL agents unable to
land under C1 from scratch (the last ~100 m of the horizontal approach), while the classical
controller of :mod:`rocketland.guidance` lands every case. With ``[imitation] teacher =
"gfold"`` a run therefore starts from that controller:

1. **Teacher flights.** The teacher flies ``teacher_episodes`` landings from the training
   start distribution; every state is labelled with its action.
2. **DAgger** (Ross, Gordon & Bagnell 2011). ``dagger_rounds`` times: the learner (actor 1)
   flies ``dagger_episodes`` landings while a teacher riding along labels every state the
   *learner* visits (the teacher re-plans from the measured state every second, so it is a
   feedback law on any state); all actors are refitted by least squares on every label so
   far. Plain cloning of the teacher's own flights lands nothing (its errors take the
   learner to states the teacher never visited); DAgger's labels are where the learner goes.
3. **RL** then runs as usual, with every transition flown above already in the replay
   buffer, the critics trained alone for ``critic_warmup_updates`` updates, and TD3+BC's
   cloning term (Fujimoto & Gu 2021) in the actor loss on batches of the labels.

The teacher never sees the learner's observation, only the simulator's state
(``info["state"]``), as in evaluation; the learner's policy file needs nothing of it.
Flights run in ``workers`` processes; each flight is seeded on its own, so the result does
not depend on the number of workers.
"""

from __future__ import annotations

import collections
import multiprocessing
import sys
import time
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from rocketland.agents.core import OffPolicyAgent
from rocketland.agents.networks import Actor
from rocketland.config import TrainConfig
from rocketland.rollout import ActionScaler, evaluate, evaluation_env_kwargs, make_vector_env

TEACHER_ENV_PREFIX = "rocketland/"
ROUND_SEED_STRIDE = 100_003  # flight seeds of round k: base + k * stride + i
VALIDATION_SEED = 3_000_000  # validation landing i resets with this + i (select_episodes)


def flight_seeds(run_seed: int, round_index: int, count: int) -> list[int]:
    """Start-state seeds of one round's flights, disjoint from the evaluation seeds (1e6 +)."""
    base = 2_000_000_000 - (run_seed % 1000) * 1_000_000 - round_index * ROUND_SEED_STRIDE
    return [base - i for i in range(count)]


class LabelledFlight:
    """A controller for :func:`rocketland.evaluation.run_episode`: the learner flies (the
    teacher where there is no learner), the teacher labels every state either way."""

    name = "labelled flight"

    def __init__(self, teacher: Any, actor: Actor | None):
        self.teacher, self.actor = teacher, actor
        self.env_kwargs = teacher.env_kwargs
        self.label: np.ndarray | None = None

    def reset(self, info: dict[str, Any]) -> None:
        self.teacher.reset(info)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        self.label = self.teacher.act(obs, info)
        if self.actor is None:
            action = self.label
        else:
            with torch.no_grad():
                action = self.actor(torch.as_tensor(obs[None], dtype=torch.float32))[0].numpy()
        return action


def fly_labelled(env_id: str, env_kwargs: dict[str, Any], seed: int,
                 actor_state: dict[str, torch.Tensor] | None,
                 hidden_sizes: tuple[int, ...], teacher_settings: dict[str, Any]) -> dict[str, Any]:
    """One landing from the env's own start for ``seed``, flown by :class:`LabelledFlight`
    (the learner if ``actor_state`` is given, else the teacher) through the evaluation's
    episode loop. Returns the transitions (the executed action in ``actions``, the teacher's
    in ``teacher_actions``), ``success`` and ``end_reason``."""
    import gymnasium as gym

    import rocketland.envs  # noqa: F401  (registers the env in a spawned worker)
    from rocketland.evaluation import GuidanceController, run_episode

    torch.set_num_threads(1)
    env = gym.make(env_id, **env_kwargs)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    actor = None
    if actor_state is not None:
        actor = Actor(obs_dim, act_dim, hidden_sizes)
        actor.load_state_dict(actor_state)
    teacher = GuidanceController(env_kwargs=env_kwargs, settings=teacher_settings)
    flight = LabelledFlight(teacher, actor)
    rows: dict[str, list] = {k: [] for k in ("obs", "actions", "teacher_actions", "rewards",
                                             "next_obs", "terminated")}

    def record(obs, action, reward, next_obs, terminated, truncated, info):
        for key, value in (("obs", obs), ("actions", action), ("teacher_actions", flight.label),
                           ("rewards", reward), ("next_obs", next_obs),
                           ("terminated", float(terminated))):
            rows[key].append(value)

    episode = run_episode(flight, None, env=env, seed=seed, on_step=record)
    env.close()
    out = {k: np.asarray(v, dtype=np.float32) for k, v in rows.items()}
    out["success"] = bool(episode.record["success"])
    out["end_reason"] = str(episode.record["end_reason"])
    return out


def _fly_star(args):
    return fly_labelled(*args)


def fit_actors(actors: list[Actor], obs: np.ndarray, actions: np.ndarray, steps: int,
               lr: float, batch_size: int, generator: torch.Generator,
               schedule: str = "constant") -> float:
    """Least squares of every actor on the labels (each its own Adam and index draws, the
    step size constant or cosine-decayed to 0 over ``steps``); returns the last mean loss."""
    device = next(actors[0].parameters()).device
    obs_t, act_t = torch.as_tensor(obs, device=device), torch.as_tensor(actions, device=device)
    loss = torch.zeros(())
    for actor in actors:
        opt = torch.optim.Adam(actor.parameters(), lr=lr)
        decay = (torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
                 if schedule == "cosine" else None)
        for _ in range(steps):
            idx = torch.randint(0, len(obs_t), (batch_size,), generator=generator).to(device)
            loss = F.mse_loss(actor(obs_t[idx]), act_t[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if decay is not None:
                decay.step()
    return float(loss.detach())


def sync_actor_targets(agent: OffPolicyAgent) -> None:
    """Targets := online actors (a cloned actor's target must not be the random init)."""
    modules = agent.modules()
    for name, module in modules.items():
        if name.startswith("actor") and not name.endswith("_target"):
            modules[f"{name}_target"].load_state_dict(module.state_dict())


def check_teacher_fits(cfg: TrainConfig, action_low: np.ndarray, action_high: np.ndarray) -> None:
    if not cfg.run.env_id.startswith(TEACHER_ENV_PREFIX):
        raise ValueError(f"imitation.teacher = {cfg.imitation.teacher!r} flies the rocket only; "
                         f"run.env_id is {cfg.run.env_id!r}")
    if not (np.all(action_low == -1.0) and np.all(action_high == 1.0)):
        raise ValueError("imitation.teacher needs the env's actions in [-1, 1]")


def validation_success(agent: OffPolicyAgent, env, scaler) -> float:
    """C1 rate of the policy's deterministic landings from ``VALIDATION_SEED + i``."""
    return float(evaluate(agent, env, scaler, VALIDATION_SEED)["eval/success_rate"])


def pretrain(agent: OffPolicyAgent, cfg: TrainConfig, buffer, *,
             progress: bool = True) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Teacher flights and DAgger rounds (module docstring). Adds every transition to
    ``buffer``; returns the labels ``{"obs", "actions"}`` and a record of the phase."""
    im, run = cfg.imitation, cfg.run
    t0 = time.perf_counter()
    generator = torch.Generator().manual_seed(run.seed + 7)
    hidden = cfg.agent.actor_widths
    teacher_settings = {"touchdown_speed": im.teacher_touchdown_speed,
                        "thrust_reserve": im.teacher_thrust_reserve}
    labels_obs: list[np.ndarray] = []
    labels_act: list[np.ndarray] = []
    rounds: list[dict[str, Any]] = []
    env_steps = 0
    validation = None
    if im.select_episodes:
        validation = make_vector_env(run.env_id, im.select_episodes,
                                     evaluation_env_kwargs(cfg.env_kwargs))
        scaler = ActionScaler(validation.single_action_space)
    best: tuple[float, int, list[dict[str, torch.Tensor]]] | None = None
    context = multiprocessing.get_context("spawn")  # no forked torch/OpenMP state
    with context.Pool(min(im.workers, im.teacher_episodes + im.dagger_episodes)) as pool:
        for k in range(im.dagger_rounds + 1):
            learner = None
            count = im.teacher_episodes
            if k > 0:
                learner = {n: t.detach().cpu().clone() for n, t in agent.actors[0].state_dict().items()}
                count = im.dagger_episodes
            jobs = [(run.env_id, cfg.env_kwargs, s, learner, hidden, teacher_settings)
                    for s in flight_seeds(run.seed, k, count)]
            flights = pool.map(_fly_star, jobs)
            for f in flights:
                buffer.add(f["obs"], f["actions"], f["rewards"], f["next_obs"], f["terminated"])
                labels_obs.append(f["obs"])
                labels_act.append(f["teacher_actions"])
                env_steps += len(f["rewards"])
            obs, act = np.concatenate(labels_obs), np.concatenate(labels_act)
            loss = fit_actors(agent.actors, obs, act, im.fit_steps, im.fit_lr,
                              im.fit_batch_size, generator, im.fit_lr_schedule)
            reasons = dict(collections.Counter(f["end_reason"] for f in flights))
            row = {"round": k, "flown_by": "teacher" if k == 0 else "learner",
                   "episodes": count, "success_rate": float(np.mean([f["success"] for f in flights])),
                   "end_reasons": reasons, "labels": int(len(obs)), "fit_loss": loss}
            validated = ""
            if validation is not None:
                row["validation_success_rate"] = validation_success(agent, validation, scaler)
                validated = f", its refit {100 * row['validation_success_rate']:.1f}% on " \
                            f"{im.select_episodes} validation landings"
                if best is None or row["validation_success_rate"] >= best[0]:
                    best = (row["validation_success_rate"], k,
                            [{n: t.detach().clone() for n, t in a.state_dict().items()}
                             for a in agent.actors])
            row["wall_clock_s"] = round(time.perf_counter() - t0, 1)
            rounds.append(row)
            if progress:
                print(f"imitation round {k} ({row['flown_by']}): {count} landings, "
                      f"C1 {100 * row['success_rate']:.0f}%, {row['labels']} labels, "
                      f"fit loss {loss:.4f}{validated}, {row['wall_clock_s']:.0f} s",
                      file=sys.stderr, flush=True)
    if validation is not None:
        validation.close()
    if best is not None:
        for actor, state in zip(agent.actors, best[2], strict=True):
            actor.load_state_dict(state)
    sync_actor_targets(agent)
    record = {"teacher": im.teacher, "teacher_settings": teacher_settings, "env_steps": env_steps,
              "episodes": im.teacher_episodes + im.dagger_rounds * im.dagger_episodes,
              "labels": int(len(obs)), "wall_clock_s": round(time.perf_counter() - t0, 1),
              "rounds": rounds}
    if best is not None:
        record["selected_round"] = best[1]
        record["validation_episodes"] = im.select_episodes
    return {"obs": obs, "actions": act}, record
