"""One off-policy actor-critic core and the three algorithms built on it.

* :class:`OffPolicyAgent` owns what all three share: actors, critics, their target copies,
  Adam optimisers, acting (with Gaussian exploration), Polyak averaging, the optional running
  observation normaliser, the arithmetic (``agent.precision``) and the tensor state used for
  checkpoints and policy files.
* :class:`TD3Agent` is TD3 as Stable-Baselines3 teaches it; DDPG is the same class with the
  tricks switched off (one critic, no target smoothing, policy delay 1).
* :class:`SD3Agent` is Softmax Deep Double Deterministic Policy Gradients (Pan et al. 2020):
  two actor-critic pairs, softmax-weighted bootstrap over K noisy target actions.

Each algorithm has one update, written with autograd and readable top to bottom: the target
(no grad), the critic loss and step, the actor loss and step, the Polyak averages. The forward
passes run under ``torch.autocast`` in bf16 where ``agent.precision`` resolves to it (fp32
master weights, losses and Adam).

All actions live in [-1, 1]; the training loop rescales to the environment's bounds.
"""

from __future__ import annotations

import contextlib
import copy
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from rocketland.agents.config import AgentConfig, check_settings_agree
from rocketland.agents.networks import Actor, Critic, project_distribution, resolve_precision
from rocketland.agents.softmax import gaussian_log_density, softmax_operator


def _adam(params, lr: float) -> torch.optim.Adam:
    # torch's fused kernel does the whole step in one pass per tensor: fewer small ops
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - builds without fused Adam
        return torch.optim.Adam(params, lr=lr, foreach=True)


@torch.no_grad()
def polyak_update(target: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau online, parameter by parameter."""
    for t, p in zip(target.parameters(), online.parameters(), strict=True):
        t.lerp_(p, tau)


class OffPolicyAgent:
    """Shared core. Subclasses set ``self.actors``/``self.critics`` and implement ``update``."""

    algo: str

    def __init__(self, obs_dim: int, act_dim: int, config: AgentConfig,
                 device: str | torch.device = "cpu", seed: int = 0):
        check_settings_agree(config)
        self.obs_dim, self.act_dim, self.cfg = int(obs_dim), int(act_dim), config
        self.device = torch.device(device)
        # network initialisation and target noise draw from explicit, seeded generators
        torch.manual_seed(seed)
        self.noise_gen = torch.Generator(device=self.device)
        self.noise_gen.manual_seed(seed + 1)
        self.num_updates = 0
        # the atoms of a distributional critic (agent.num_atoms > 1), else None: scalar Q
        self.support = None
        if config.num_atoms > 1:
            self.support = torch.linspace(config.v_min, config.v_max, config.num_atoms,
                                          device=self.device)
        self.actors: list[Actor] = []
        self.critics: list[Critic] = []
        # the autocast dtype of every forward pass in the update (fp32 = autocast off)
        self.dtype = resolve_precision(config.precision, self.device)
        # running observation statistics (agent.obs_normalization): the networks see
        # normalised observations; policy_modules() bakes the statistics into the networks
        self.obs_rms = None
        if config.obs_normalization:
            from rocketland.agents.ppo import RunningMeanStd

            self.obs_rms = RunningMeanStd(self.obs_dim).to(self.device)

    # --- building blocks -------------------------------------------------------------------
    def _make_actor(self) -> Actor:
        return Actor(self.obs_dim, self.act_dim, self.cfg.actor_widths).to(self.device)

    def _make_critic(self) -> Critic:
        return Critic(self.obs_dim, self.act_dim, self.cfg.hidden_sizes,
                      support=self.support).to(self.device)

    @staticmethod
    def _target_of(net: torch.nn.Module) -> torch.nn.Module:
        target = copy.deepcopy(net)
        target.requires_grad_(False)
        return target

    def autocast(self):
        """bf16 autocast where ``agent.precision`` resolved to bf16, else a no-op."""
        if self.dtype == torch.float32:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.dtype)

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def _actor_loss(self, actor: Actor, critic: Critic, obs: torch.Tensor,
                    cloning: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """-mean Q(s, pi(s)); with ``cloning`` (labelled states ``obs``, their ``actions`` and
        the cloning ``weight`` w) TD3+BC's loss (Fujimoto & Gu 2021, eq. 3, divided by their
        alpha = 1/w): ``-Q / mean|Q| + w mean (pi(s_t) - a_t)^2``, the Q scale detached."""
        # the critic is only differentiated through, not trained here: freezing its weights
        # skips computing their gradients
        critic.requires_grad_(False)
        q = critic(obs, actor(obs)).float()
        critic.requires_grad_(True)
        if cloning is None:
            return -q.mean()
        scale = 1.0 / q.detach().abs().mean().clamp_min(1e-6)
        bc = F.mse_loss(actor(cloning["obs"]).float(), cloning["actions"])
        return -scale * q.mean() + cloning["weight"] * bc

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """Observations as the networks see them (standardised with the running statistics
        when ``agent.obs_normalization`` is on)."""
        return obs if self.obs_rms is None else self.obs_rms(obs)

    @torch.no_grad()
    def update_obs_stats(self, obs: np.ndarray) -> None:
        """Fold a batch of observations (one vector step's) into the running statistics."""
        if self.obs_rms is not None:
            self.obs_rms.update(torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device))

    def batch_to_tensors(self, batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """A replay batch as tensors on the agent's device, observations normalised and
        rewards scaled by ``agent.reward_scale``."""
        out = {k: torch.as_tensor(v, device=self.device) for k, v in batch.items()}
        if "rewards" in out and self.cfg.reward_scale != 1.0:
            out["rewards"] = out["rewards"] * self.cfg.reward_scale
        for key in ("obs", "next_obs"):
            if key in out:
                out[key] = self.normalize(out[key])
        return out

    def discount(self, b: dict[str, torch.Tensor]) -> torch.Tensor | float:
        """gamma^k of each transition, k the rewards summed into it (n-step returns; a batch
        without ``steps`` is one-step: gamma)."""
        steps = b.get("steps")
        return self.cfg.gamma if steps is None else self.cfg.gamma ** steps

    def cloning_tensors(self, cloning: dict[str, Any] | None) -> dict[str, Any] | None:
        if cloning is None:
            return None
        arrays = self.batch_to_tensors({"obs": cloning["obs"], "actions": cloning["actions"]})
        return {**arrays, "weight": float(cloning["weight"])}

    # --- acting ----------------------------------------------------------------------------
    @torch.no_grad()
    def act_tensor(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic actions for a batch of (normalised) observations (in [-1, 1])."""
        return self.actors[0](obs)

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None,
            noise_std: np.ndarray | float | None = None) -> np.ndarray:
        """Actions for raw ``obs`` [N, obs_dim]; with ``rng``, plus clipped Gaussian
        exploration of std ``noise_std`` (one per row, [N], for FastTD3's mixed noise; default
        ``exploration_noise``)."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        action = self.act_tensor(self.normalize(obs_t)).cpu().numpy()
        std = self.cfg.exploration_noise if noise_std is None else np.asarray(noise_std, dtype=np.float64)
        if rng is not None and np.any(std > 0):
            std = std[:, None] if np.ndim(std) == 1 else std
            action = action + rng.normal(0.0, 1.0, size=action.shape) * std
            action = np.clip(action, -1.0, 1.0)
        return action.astype(np.float32)

    # --- learning --------------------------------------------------------------------------
    def update(self, batch: dict[str, np.ndarray], cloning: dict[str, Any] | None = None,
               update_actor: bool = True) -> dict[str, torch.Tensor]:
        """One gradient update on ``batch``. ``cloning`` (``obs``, ``actions``, ``weight``)
        adds TD3+BC's cloning term to the actor loss; ``update_actor=False`` steps the
        critics (and the targets' Polyak averages) only (a warm-up of the critics)."""
        raise NotImplementedError

    # --- state -----------------------------------------------------------------------------
    def modules(self) -> dict[str, torch.nn.Module]:
        """Every module whose state a checkpoint holds (networks, targets, normaliser)."""
        mods = self._networks()
        if self.obs_rms is not None:
            mods["obs_rms"] = self.obs_rms
        return mods

    def _networks(self) -> dict[str, torch.nn.Module]:
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        raise NotImplementedError

    def _policy_networks(self) -> dict[str, torch.nn.Module]:
        raise NotImplementedError

    def policy_modules(self) -> dict[str, torch.nn.Module]:
        """What a deployed policy needs (SD3: both actors and both critics), each acting on
        raw observations: with ``obs_normalization`` a copy carrying the statistics."""
        nets = self._policy_networks()
        if self.obs_rms is None:
            return nets
        baked = {}
        for name, net in nets.items():
            cls, widths = ((Actor, self.cfg.actor_widths) if isinstance(net, Actor)
                           else (Critic, self.cfg.hidden_sizes))
            copy_ = cls(self.obs_dim, self.act_dim, widths, obs_norm=True).to(self.device)
            copy_.load_state_dict({**net.state_dict(), **{f"obs_norm.{k}": v for k, v in
                                                          self.obs_rms.state_dict().items()}})
            baked[name] = copy_
        return baked

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """Every tensor of the learner: weights, targets, normaliser, optimiser moments,
        noise RNG."""
        out: dict[str, torch.Tensor] = {}
        for name, module in self.modules().items():
            for key, value in module.state_dict().items():
                out[f"{name}.{key}"] = value.detach().cpu().clone()
        for name, opt in self.optimizers().items():
            for idx, state in opt.state_dict()["state"].items():
                for key, value in state.items():
                    out[f"optim.{name}.{idx}.{key}"] = torch.as_tensor(value).cpu().clone()
        out["rng.noise_gen"] = self.noise_gen.get_state().cpu()
        out["counters.num_updates"] = torch.tensor([self.num_updates], dtype=torch.int64)
        return out

    def load_policy_weights(self, networks: dict[str, torch.nn.Module]) -> list[str]:
        """Warm start from a loaded policy's networks (``LoadedPolicy.nets``, named as
        :meth:`policy_modules`): each network and its target get the weights (and, with
        ``obs_normalization``, the agent the file's observation statistics); optimiser state
        is untouched. Returns the networks loaded (TD3/DDPG files hold the actor only, their
        critics stay as initialised)."""
        modules = self.modules()
        for name in self._policy_networks():
            if name not in networks:
                raise ValueError(f"policy lacks the network {name!r}")
            state = dict(networks[name].state_dict())
            norm = {k[len("obs_norm."):]: state.pop(k) for k in list(state) if k.startswith("obs_norm.")}
            if bool(norm) != (self.obs_rms is not None):
                raise ValueError(f"policy network {name!r} {'has' if norm else 'lacks'} observation "
                                 f"statistics, this run has agent.obs_normalization = "
                                 f"{self.obs_rms is not None}")
            try:
                for target in (name, f"{name}_target"):
                    modules[target].load_state_dict(state)
                if norm:
                    self.obs_rms.load_state_dict(norm)
            except RuntimeError as exc:
                raise ValueError(f"policy network {name!r} does not match this agent: {exc}") from exc
        return list(self._policy_networks())

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        try:
            for name, module in self.modules().items():
                prefix = f"{name}."
                module.load_state_dict({k[len(prefix):]: v for k, v in tensors.items()
                                        if k.startswith(prefix)})
            for name, opt in self.optimizers().items():
                prefix = f"optim.{name}."
                state: dict[int, dict[str, torch.Tensor]] = {}
                for key, value in tensors.items():
                    if key.startswith(prefix):
                        idx, field = key[len(prefix):].split(".", 1)
                        state.setdefault(int(idx), {})[field] = value.to(self.device)
                opt.load_state_dict({"state": state,
                                     "param_groups": opt.state_dict()["param_groups"]})
            self.noise_gen.set_state(tensors["rng.noise_gen"])
            self.num_updates = int(tensors["counters.num_updates"][0])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise ValueError(f"checkpoint weights do not match this agent: {exc}") from exc


class TD3Agent(OffPolicyAgent):
    """TD3 (Fujimoto et al. 2018) as in Stable-Baselines3; ``algo='ddpg'`` switches off its
    three tricks: one critic instead of the clipped pair, no target policy smoothing, and no
    policy delay."""

    def __init__(self, obs_dim: int, act_dim: int, config: AgentConfig,
                 device: str | torch.device = "cpu", seed: int = 0):
        super().__init__(obs_dim, act_dim, config, device, seed)
        self.algo = config.algo
        is_ddpg = config.algo == "ddpg"
        self.n_critics = 1 if is_ddpg else 2
        self.policy_delay = 1 if is_ddpg else config.policy_delay
        self.target_noise = 0.0 if is_ddpg else config.target_noise
        self.target_noise_clip = 0.0 if is_ddpg else config.target_noise_clip
        self.actor = self._make_actor()
        self.actor_target = self._target_of(self.actor)
        self.critics = [self._make_critic() for _ in range(self.n_critics)]
        self.critic_targets = [self._target_of(c) for c in self.critics]
        self.actors = [self.actor]
        # one optimiser over all critics, as SB3 does (their losses are summed)
        self.actor_opt = _adam(self.actor.parameters(), config.actor_lr)
        self.critic_opt = _adam([p for c in self.critics for p in c.parameters()], config.critic_lr)

    def _target_action(self, next_obs: torch.Tensor) -> torch.Tensor:
        """clip(pi'(s') + clip(eps, -c, c), -1, 1), eps ~ N(0, sigma^2) from the agent's noise
        generator (TD3's target policy smoothing; DDPG: pi'(s'))."""
        next_action = self.actor_target(next_obs).float()
        if self.target_noise > 0:
            noise = torch.randn(next_action.shape, generator=self.noise_gen,
                                device=self.device) * self.target_noise
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_action = (next_action + noise).clamp(-1.0, 1.0)
        return next_action

    @torch.no_grad()
    def target_values(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        """y = r + gamma^k (1 - d) min_j Q'_j(s', clip(pi'(s') + clip(eps, -c, c), -1, 1)),
        eps ~ N(0, sigma^2) from the agent's noise generator; [B], fp32."""
        with self.autocast():
            next_action = self._target_action(b["next_obs"])
            next_q = torch.stack([target(b["next_obs"], next_action).float()
                                  for target in self.critic_targets]).amin(0)
        return b["rewards"] + self.discount(b) * (1.0 - b["terminated"]) * next_q

    @torch.no_grad()
    def target_distribution(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        """The distributional target (agent.num_atoms > 1): the next state's return
        distribution from the target critic whose mean is lower (TD3's clipped double Q,
        chosen per sample as FastTD3 does; DDPG's one critic), at the smoothed target action,
        shifted by r + gamma^k (1 - d) z and projected onto the atoms; [B, M], fp32."""
        with self.autocast():
            next_action = self._target_action(b["next_obs"])
            probs = [torch.softmax(target.logits(b["next_obs"], next_action).float(), -1)
                     for target in self.critic_targets]
        chosen = probs[0]
        for other in probs[1:]:
            lower = (other * self.support).sum(-1) < (chosen * self.support).sum(-1)
            chosen = torch.where(lower[:, None], other, chosen)
        discounts = torch.as_tensor(self.discount(b), dtype=torch.float32, device=self.device)
        discounts = discounts.expand_as(b["rewards"]) * (1.0 - b["terminated"])
        return project_distribution(chosen, b["rewards"], discounts, self.support)

    def critic_losses(self, b: dict[str, torch.Tensor]) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Each critic's loss on the batch and critic 1's mean Q: the squared TD error
        against the clipped double-Q target, or, for a distributional critic, the
        cross-entropy of its distribution against the projected target distribution."""
        if self.support is None:
            target = self.target_values(b)
            with self.autocast():
                current = [critic(b["obs"], b["actions"]).float() for critic in self.critics]
            return [F.mse_loss(q, target) for q in current], current[0].detach().mean()
        target = self.target_distribution(b)
        with self.autocast():
            logits = [critic.logits(b["obs"], b["actions"]).float() for critic in self.critics]
        losses = [-(target * torch.log_softmax(z, -1)).sum(-1).mean() for z in logits]
        q1 = (torch.softmax(logits[0].detach(), -1) * self.support).sum(-1)
        return losses, q1.mean()

    def update(self, batch: dict[str, np.ndarray], cloning: dict[str, Any] | None = None,
               update_actor: bool = True) -> dict[str, torch.Tensor]:
        b = self.batch_to_tensors(batch)
        cloning_t = self.cloning_tensors(cloning)
        self.num_updates += 1
        # 1. critics: the clipped double-Q target, both losses summed under one optimiser
        losses, q1_mean = self.critic_losses(b)
        self._step(self.critic_opt, sum(losses))
        metrics = {"losses/qf1_loss": losses[0].detach(), "losses/qf1_values": q1_mean}
        if self.n_critics > 1:
            metrics["losses/qf2_loss"] = losses[1].detach()
        # 2. every policy_delay-th update: the actor against critic 1, then all targets
        if self.num_updates % self.policy_delay == 0:
            if update_actor:
                with self.autocast():
                    actor_loss = self._actor_loss(self.actor, self.critics[0], b["obs"], cloning_t)
                self._step(self.actor_opt, actor_loss)
                metrics["losses/actor_loss"] = actor_loss.detach()
            for critic, target_net in zip(self.critics, self.critic_targets, strict=True):
                polyak_update(target_net, critic, self.cfg.tau)
            polyak_update(self.actor_target, self.actor, self.cfg.tau)
        return metrics

    def _networks(self) -> dict[str, torch.nn.Module]:
        mods: dict[str, torch.nn.Module] = {"actor": self.actor, "actor_target": self.actor_target}
        for i, (c, t) in enumerate(zip(self.critics, self.critic_targets, strict=True), 1):
            mods[f"critic{i}"], mods[f"critic{i}_target"] = c, t
        return mods

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt}

    def _policy_networks(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor}


SAMPLE_ROWS = 4096  # SD3 target: (state, sampled action) rows per critic evaluation


class SD3Agent(OffPolicyAgent):
    """SD3 (Pan, Cai, Huang 2020), Algorithm 1, with both pairs updated every step."""

    algo = "sd3"

    def __init__(self, obs_dim: int, act_dim: int, config: AgentConfig,
                 device: str | torch.device = "cpu", seed: int = 0):
        super().__init__(obs_dim, act_dim, config, device, seed)
        if config.importance_sampling and config.target_noise <= 0:
            raise ValueError("agent.importance_sampling needs agent.target_noise > 0")
        self.actors = [self._make_actor() for _ in range(2)]
        self.critics = [self._make_critic() for _ in range(2)]
        self.actor_targets = [self._target_of(a) for a in self.actors]
        self.critic_targets = [self._target_of(c) for c in self.critics]
        # one Adam over both critics and one over both actors: Adam is elementwise and the
        # two pairs' losses are summed, so this is exactly one optimiser per network
        self.actor_opt = _adam([p for a in self.actors for p in a.parameters()], config.actor_lr)
        self.critic_opt = _adam([p for c in self.critics for p in c.parameters()], config.critic_lr)

    @torch.no_grad()
    def act_tensor(self, obs: torch.Tensor) -> torch.Tensor:
        """Each actor proposes; keep the proposal its own critic values higher (SD3 code), or
        actor 1's (``agent.action_selection = "first_actor"``)."""
        return sd3_select_action(self.actors, self.critics, obs, self.cfg.action_selection)

    @torch.no_grad()
    def target_values(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        """Both pairs' targets [2, B] (fp32): for pair i, K noisy copies of target actor i's
        action at s', ``a_ik = clip(pi'_i(s') + clip(eps_ik, -c, c), -1, 1)`` with eps ~ N(0,
        sigma^2) drawn as one [2, B, K, A] tensor; ``y_i = r + gamma (1 - d)
        softmax_beta_k(min_j Q'_j(s', a_ik))`` (with ``importance_sampling`` the weights are
        divided by the density of the unclipped noise)."""
        cfg = self.cfg
        next_obs = b["next_obs"]
        batch_size = next_obs.shape[0]
        with self.autocast():
            next_actions = torch.stack([t(next_obs) for t in self.actor_targets]).float()  # [2,B,A]
            noise = torch.randn((2, batch_size, cfg.num_noise_samples, self.act_dim),
                                generator=self.noise_gen, device=self.device) * cfg.target_noise
            log_density = (gaussian_log_density(noise, cfg.target_noise)
                           if cfg.importance_sampling else None)
            noise = noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            sampled = (next_actions.unsqueeze(2) + noise).clamp(-1.0, 1.0)  # [2, B, K, A]
            # min over the target critics on every sample, the next states in chunks of about
            # SAMPLE_ROWS (state, action) rows: on the CPU, activations of that size are reused
            # from cache instead of allocated afresh (one pass over all rows measured up to 1.5x
            # slower here); each next-state broadcast over its pairs and samples ([b, 1, S])
            step = max(1, SAMPLE_ROWS // (2 * cfg.num_noise_samples))
            next_q = torch.cat([torch.minimum(*(critic(next_obs[i:i + step].unsqueeze(1),
                                                       sampled[:, i:i + step])
                                                for critic in self.critic_targets)).float()
                                for i in range(0, batch_size, step)], dim=1)  # [2, B, K]
        soft_value = softmax_operator(next_q, cfg.beta, log_density)  # [2, B]
        return b["rewards"] + self.discount(b) * (1.0 - b["terminated"]) * soft_value

    def update(self, batch: dict[str, np.ndarray], cloning: dict[str, Any] | None = None,
               update_actor: bool = True) -> dict[str, torch.Tensor]:
        """Both pairs at once: their targets from the target networks as they stand, then
        critic i towards y_i, then actor i against critic i, then all targets (pair 2 sees
        target critic 1 one soft update older than in the authors' strictly sequential
        order)."""
        b = self.batch_to_tensors(batch)
        cloning_t = self.cloning_tensors(cloning)
        self.num_updates += 1
        # 1. critics: critic i towards pair i's softmax target
        targets = self.target_values(b)  # [2, B]
        with self.autocast():
            q = [critic(b["obs"], b["actions"]).float() for critic in self.critics]
        critic_losses = [F.mse_loss(q[i], targets[i]) for i in range(2)]
        self._step(self.critic_opt, critic_losses[0] + critic_losses[1])
        metrics: dict[str, torch.Tensor] = {}
        for i in range(2):
            metrics[f"losses/qf{i + 1}_loss"] = critic_losses[i].detach()
            metrics[f"losses/qf{i + 1}_values"] = q[i].detach().mean()
        # 2. actors: actor i against its own (just updated) critic i
        if update_actor:
            with self.autocast():
                actor_losses = [self._actor_loss(self.actors[i], self.critics[i], b["obs"], cloning_t)
                                for i in range(2)]
            self._step(self.actor_opt, actor_losses[0] + actor_losses[1])
            metrics["losses/actor_loss"] = actor_losses[0].detach()
            metrics["losses/actor2_loss"] = actor_losses[1].detach()
        # 3. targets
        for i in range(2):
            polyak_update(self.critic_targets[i], self.critics[i], self.cfg.tau)
            polyak_update(self.actor_targets[i], self.actors[i], self.cfg.tau)
        return metrics

    def _networks(self) -> dict[str, torch.nn.Module]:
        mods: dict[str, torch.nn.Module] = {}
        for i in range(2):
            mods[f"actor{i + 1}"] = self.actors[i]
            mods[f"actor{i + 1}_target"] = self.actor_targets[i]
            mods[f"critic{i + 1}"] = self.critics[i]
            mods[f"critic{i + 1}_target"] = self.critic_targets[i]
        return mods

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actors": self.actor_opt, "critics": self.critic_opt}

    def _policy_networks(self) -> dict[str, torch.nn.Module]:
        return {"actor1": self.actors[0], "actor2": self.actors[1],
                "critic1": self.critics[0], "critic2": self.critics[1]}


@torch.no_grad()
def sd3_select_action(actors, critics, obs: torch.Tensor,
                      rule: str = "higher_critic") -> torch.Tensor:
    """SD3's acting rule: a_i = actor_i(s); take a_1 where Q_1(s, a_1) >= Q_2(s, a_2).
    ``rule = "first_actor"``: a_1 everywhere (``AgentConfig.action_selection``)."""
    if rule == "first_actor":  # the rule is validated where it is read (config, policy file)
        return actors[0](obs)
    a1, a2 = actors[0](obs), actors[1](obs)
    q1, q2 = critics[0](obs, a1), critics[1](obs, a2)
    return torch.where((q1 >= q2).unsqueeze(-1), a1, a2)


def make_agent(obs_dim: int, act_dim: int, config: AgentConfig,
               device: str | torch.device = "cpu", seed: int = 0) -> OffPolicyAgent:
    """DDPG and TD3 share :class:`TD3Agent`; SD3 is :class:`SD3Agent`."""
    if config.algo in ("ddpg", "td3"):
        return TD3Agent(obs_dim, act_dim, config, device, seed)
    if config.algo == "sd3":
        return SD3Agent(obs_dim, act_dim, config, device, seed)
    raise ValueError(f"agent.algo = {config.algo!r}; must be one of ddpg, td3, sd3")
