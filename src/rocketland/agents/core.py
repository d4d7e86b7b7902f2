"""One off-policy actor-critic core and the three algorithms built on it.

* :class:`OffPolicyAgent` owns what all three share: actors, critics, their target copies,
  Adam optimisers, acting (with Gaussian exploration), Polyak averaging, and the flat
  tensor state used for checkpoints and policy files.
* :class:`TD3Agent` is TD3 as Stable-Baselines3 teaches it; DDPG is the same class with the
  tricks switched off (one critic, no target smoothing, policy delay 1).
* :class:`SD3Agent` is Softmax Deep Double Deterministic Policy Gradients (Pan et al. 2020):
  two actor-critic pairs, softmax-weighted bootstrap over K noisy target actions.

All actions live in [-1, 1]; the training loop rescales to the environment's bounds.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from rocketland.agents.config import AgentConfig
from rocketland.agents.networks import (
    Actor,
    Critic,
    FlatActor,
    FlatAdam,
    FlatParams,
    SharedCast,
    StackedActors,
    StackedCritics,
    min_critic_on_samples,
    resolve_precision,
)
from rocketland.agents.softmax import gaussian_log_density, softmax_operator


def _adam(params, lr: float, device: torch.device) -> torch.optim.Adam:
    # the fused kernel does the whole step in one pass per tensor: fewer tiny ops per update
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - builds without fused Adam
        return torch.optim.Adam(params, lr=lr, foreach=True)


@torch.no_grad()
def polyak_update(target: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau online, in one foreach call."""
    torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


class LazyMetrics(Mapping):
    """An update's metrics (name -> scalar tensor), each computed when first read: the
    trainer reads them every ``log_every`` steps, the update returns them every step."""

    def __init__(self, compute: dict[str, Callable[[], torch.Tensor]]):
        self._compute, self._values = dict(compute), {}

    def add(self, name: str, compute: Callable[[], torch.Tensor]) -> None:
        self._compute[name] = compute

    def __getitem__(self, name: str) -> torch.Tensor:
        if name not in self._values:
            self._values[name] = self._compute[name]()
        return self._values[name]

    def __iter__(self):
        return iter(self._compute)

    def __len__(self) -> int:
        return len(self._compute)


def _fused_update_available() -> bool:
    return hasattr(torch, "_fused_adam_") and hasattr(torch.ops.aten, "threshold_backward")


class OffPolicyAgent:
    """Shared core. Subclasses set ``self.actors``/``self.critics`` and implement ``update``."""

    algo: str

    def __init__(self, obs_dim: int, act_dim: int, config: AgentConfig,
                 device: str | torch.device = "cpu", seed: int = 0):
        self.obs_dim, self.act_dim, self.cfg = int(obs_dim), int(act_dim), config
        self.device = torch.device(device)
        # network initialisation and target noise draw from explicit, seeded generators
        torch.manual_seed(seed)
        self.noise_gen = torch.Generator(device=self.device)
        self.noise_gen.manual_seed(seed + 1)
        self.num_updates = 0
        self.actors: list[Actor] = []
        self.critics: list[Critic] = []
        self.fused = False  # the hand-written update on flat weights (TD3/DDPG/SD3 set it)

    # --- building blocks -------------------------------------------------------------------
    def _make_actor(self) -> Actor:
        return Actor(self.obs_dim, self.act_dim, self.cfg.actor_widths).to(self.device)

    def _make_critic(self) -> Critic:
        return Critic(self.obs_dim, self.act_dim, self.cfg.hidden_sizes).to(self.device)

    @staticmethod
    def _target_of(net: torch.nn.Module) -> torch.nn.Module:
        target = copy.deepcopy(net)
        target.requires_grad_(False)
        return target

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor,
              nets: list[torch.nn.Module]) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.max_grad_norm > 0:  # each network clipped on its own norm
            for net in nets:
                torch.nn.utils.clip_grad_norm_(net.parameters(), self.cfg.max_grad_norm)
        optimizer.step()

    def _actor_loss(self, actor: Actor, critic: Critic, obs: torch.Tensor,
                    teacher: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """-mean Q(s, pi(s)); with ``teacher`` (labelled states ``obs``, their ``actions`` and
        the cloning ``weight`` w) TD3+BC's loss (Fujimoto & Gu 2021, eq. 3, divided by their
        alpha = 1/w): ``-Q / mean|Q| + w mean (pi(s_t) - a_t)^2``, the Q scale detached."""
        # the critic is only differentiated through, not trained here: freezing its weights
        # skips computing their gradients
        critic.requires_grad_(False)
        q = critic(obs, actor(obs))
        critic.requires_grad_(True)
        if teacher is None:
            return -q.mean()
        scale = 1.0 / q.detach().abs().mean().clamp_min(1e-6)
        cloning = F.mse_loss(actor(teacher["obs"]), teacher["actions"])
        return -scale * q.mean() + teacher["weight"] * cloning

    @staticmethod
    def _actor_loss_grads(q_pi: torch.Tensor, teacher_pi: torch.Tensor | None,
                          teacher: dict[str, Any] | None):
        """:meth:`_actor_loss` differentiated by hand, per stacked actor: given Q(s, pi(s))
        [n, B] and (with a ``teacher``) pi(s_t) [n, N, A], returns dL/dQ [n, 1] (broadcast
        over the batch), dL/dpi(s_t) [n, N, A] (or None) and a function i -> actor i's loss.
        -mean Q gives -1 / B; TD3+BC's -Q / mean|Q| (scale detached) -scale / B, and its
        cloning term w mean (pi(s_t) - a_t)^2 gives 2 w (pi(s_t) - a_t) / (N A)."""
        batch = q_pi.shape[1]
        if teacher is None:
            return (torch.full((q_pi.shape[0], 1), -1.0 / batch, device=q_pi.device), None,
                    lambda i: -q_pi[i].mean())
        scale = 1.0 / q_pi.abs().mean(1, keepdim=True).clamp_min(1e-6)  # [n, 1]
        residual = teacher_pi - teacher["actions"]
        d_teacher = residual * (2.0 * teacher["weight"] / teacher["actions"].numel())
        return (-scale / batch, d_teacher,
                lambda i: -scale[i, 0] * q_pi[i].mean()
                + teacher["weight"] * residual[i].square().mean())

    def batch_to_tensors(self, batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(v, device=self.device) for k, v in batch.items()}

    def teacher_tensors(self, teacher: dict[str, Any] | None) -> dict[str, Any] | None:
        if teacher is None:
            return None
        arrays = self.batch_to_tensors({"obs": teacher["obs"], "actions": teacher["actions"]})
        return {**arrays, "weight": float(teacher["weight"])}

    # --- acting ----------------------------------------------------------------------------
    @torch.no_grad()
    def act_tensor(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic actions for a batch of observations (in [-1, 1])."""
        return self.actors[0](obs)

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Actions for ``obs`` [N, obs_dim]; with ``rng``, plus clipped Gaussian exploration."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        action = self.act_tensor(obs_t).cpu().numpy()
        if rng is not None and self.cfg.exploration_noise > 0:
            action = action + rng.normal(0.0, self.cfg.exploration_noise, size=action.shape)
            action = np.clip(action, -1.0, 1.0)
        return action.astype(np.float32)

    # --- learning --------------------------------------------------------------------------
    def update(self, batch: dict[str, np.ndarray], teacher: dict[str, Any] | None = None,
               update_actor: bool = True) -> dict[str, torch.Tensor]:
        """One gradient update on ``batch``. ``teacher`` (``obs``, ``actions``, ``weight``)
        adds TD3+BC's cloning term to the actor loss; ``update_actor=False`` steps the
        critics (and the targets' Polyak averages) only (rocketland.imitation)."""
        raise NotImplementedError

    # --- state -----------------------------------------------------------------------------
    def modules(self) -> dict[str, torch.nn.Module]:
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        raise NotImplementedError

    def policy_modules(self) -> dict[str, torch.nn.Module]:
        """What a deployed policy needs (SD3: both actors and both critics)."""
        raise NotImplementedError

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """Every tensor of the learner: weights, targets, optimiser moments, noise RNG."""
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

    def _after_load(self) -> None:
        """Re-bind the hand-written update's flat optimiser state after
        ``optimizer.load_state_dict``."""
        if self.fused:
            self.flat_actor_opt.adopt_state()
            self.flat_critic_opt.adopt_state()

    def load_policy_weights(self, networks: dict[str, torch.nn.Module]) -> list[str]:
        """Warm start from a loaded policy's networks (``LoadedPolicy.nets``, named as
        :meth:`policy_modules`): each network and its target get the weights; optimiser
        state is untouched. Returns the networks loaded (TD3/DDPG files hold the actor only,
        their critics stay as initialised)."""
        modules = self.modules()
        for name in self.policy_modules():
            if name not in networks:
                raise ValueError(f"policy lacks the network {name!r}")
            try:
                for target in (name, f"{name}_target"):
                    modules[target].load_state_dict(networks[name].state_dict())
            except RuntimeError as exc:
                raise ValueError(f"policy network {name!r} does not match this agent: {exc}") from exc
        return list(self.policy_modules())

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
            self._after_load()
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
        self.critic_params = [p for c in self.critics for p in c.parameters()]
        self.actor_opt = _adam(self.actor.parameters(), config.actor_lr, self.device)
        self.critic_opt = _adam(self.critic_params, config.critic_lr, self.device)
        # bf16 ('bf16', or 'auto' on AMX/CUDA): the gradient steps' matmuls in bf16 (fp32
        # master weights, loss and Adam)
        self.train_dtype = resolve_precision(config.train_precision, self.device)
        # 'auto' gives TD3/DDPG's target the training precision (at batch 256 a bf16 target
        # alone measured no reliable gain with fp32 training: it is a fifth of the update);
        # 'bf16'/'fp32' ask for either explicitly
        self.target_dtype = (self.train_dtype if config.target_precision == "auto"
                             else resolve_precision(config.target_precision, self.device))
        self.fused = config.fused_update and _fused_update_available()
        if self.fused:
            self._setup_fused()

    # --- the hand-written update (docs/agents.md, Speed) -----------------------------------
    def _setup_fused(self) -> None:
        """Re-home all weights into flat buffers (modules, state_dict keys and optimiser
        indices unchanged) and build the batched forward/backward functions on them."""
        n_actor, n_critic = len(self.cfg.actor_widths), len(self.cfg.hidden_sizes) - 1
        self.flat_actor = FlatParams([self.actor])
        self.flat_actor_target = FlatParams([self.actor_target], with_grad=False)
        self.flat_critics = FlatParams(self.critics)
        self.flat_critic_targets = FlatParams(self.critic_targets, with_grad=False)
        self.actor_fn = FlatActor(self.flat_actor, n_actor)
        self.actor_target_fn = FlatActor(self.flat_actor_target, n_actor)
        self.critics_fn = StackedCritics(self.flat_critics, n_critic)
        self.critic_targets_fn = StackedCritics(self.flat_critic_targets, n_critic)
        self.flat_actor_opt = FlatAdam(self.actor_opt, [self.flat_actor])
        self.flat_critic_opt = FlatAdam(self.critic_opt, [self.flat_critics])
        # low precision throughout: online and target networks share one bf16 copy, so the
        # update evaluates the online critics on (s, a) with the targets on (s', a'), and
        # pi(s) with pi'(s'), as single batched passes (docs/agents.md, Speed)
        self.joint = self.train_dtype != torch.float32 and self.train_dtype == self.target_dtype
        if self.joint:
            self.all_critics_fn = StackedCritics(
                SharedCast([self.flat_critics, self.flat_critic_targets], self.train_dtype), n_critic)
            self.actor_pair_fn = StackedActors(
                SharedCast([self.flat_actor, self.flat_actor_target], self.train_dtype), n_actor)

    def _clip(self, nets: list[torch.nn.Module]) -> None:
        if self.cfg.max_grad_norm > 0:
            for net in nets:
                torch.nn.utils.clip_grad_norm_(net.parameters(), self.cfg.max_grad_norm)

    @torch.no_grad()
    def _target_fused(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        """target_values on the flat weights: the wide layers of the target actor and of
        the stacked target critics in ``target_dtype``, the same noise draws."""
        next_obs, dtype = b["next_obs"], self.target_dtype
        next_action, _ = self.actor_target_fn.forward(next_obs, dtype)
        next_action = self._smoothed(next_action)
        next_q, _ = self.critic_targets_fn.forward(next_obs, next_action, dtype=dtype)
        return self._bootstrap(b, next_q)

    def _smoothed(self, next_action: torch.Tensor) -> torch.Tensor:
        """Target policy smoothing: clip(a' + clip(eps, -c, c), -1, 1), eps ~ N(0, sigma^2)."""
        if self.target_noise > 0:
            noise = torch.randn(next_action.shape, generator=self.noise_gen,
                                device=self.device) * self.target_noise
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_action = (next_action + noise).clamp_(-1.0, 1.0)
        return next_action

    def _bootstrap(self, b: dict[str, torch.Tensor], next_q: torch.Tensor) -> torch.Tensor:
        """y = r + gamma (1 - d) min_j Q'_j, from the target critics' values [n, B]."""
        next_q = next_q.amin(0) if self.n_critics > 1 else next_q[0]
        return b["rewards"] + self.cfg.gamma * (1.0 - b["terminated"]) * next_q

    @torch.no_grad()
    def _joint_forward(self, b: dict[str, torch.Tensor], actor_step: bool):
        """The target, Q_j(s, a) with what the critics' backward needs, and (on actor-step
        updates) pi(s) with its layer inputs, from batched passes over online and target
        networks together (same arithmetic as the separate passes; same noise draws)."""
        obs, actions, next_obs, dtype = b["obs"], b["actions"], b["next_obs"], self.train_dtype
        pi = None
        if actor_step:  # the actor does not change before its step: pi(s) now is pi(s) then
            out, acts = self.actor_pair_fn.forward(torch.stack([obs, next_obs]), dtype)
            next_action, pi = out[1], (out[0], [a[0] for a in acts])
        else:
            next_action, _ = self.actor_target_fn.forward(next_obs, dtype)
        next_action = self._smoothed(next_action)
        n = self.n_critics
        online_in = StackedCritics.low_input(obs, actions, dtype)
        target_in = StackedCritics.low_input(next_obs, next_action, dtype)
        size = (n, *online_in.shape)
        q_all, acts_all = self.all_critics_fn.forward_low(
            torch.cat([online_in.expand(size), target_in.expand(size)]))
        return self._bootstrap(b, q_all[n:]), q_all[:n], [a[:n] for a in acts_all], pi

    @torch.no_grad()
    def _update_fused(self, b: dict[str, torch.Tensor], teacher: dict[str, Any] | None = None,
                      update_actor: bool = True) -> dict[str, torch.Tensor]:
        """The autograd update below, with the gradients written out by hand:
        L_c = sum_j mean((Q_j - y)^2) gives dL/dQ_j = 2 (Q_j - y) / B; L_a = -mean(Q_1(s, pi(s)))
        gives dL/dQ_1 = -1 / B, back through critic 1 to the action (no critic weight
        gradients), then through the actor; with a ``teacher``, TD3+BC's loss
        (``_actor_loss``): dL/dQ_1 = -scale / B and dL/dpi(s_t) = 2 w (pi(s_t) - a_t) / (N A)."""
        obs, actions = b["obs"], b["actions"]
        batch = obs.shape[0]
        self.num_updates += 1
        actor_step = self.num_updates % self.policy_delay == 0
        if self.joint:  # pi(s) from the joint pass unless the actor step needs pi(s_t) too
            target, q, acts, pi = self._joint_forward(
                b, actor_step and update_actor and teacher is None)  # q [n, B]
        else:
            target, pi = self._target_fused(b), None
            q, acts = self.critics_fn.forward(obs, actions, dtype=self.train_dtype)
        diff = q - target
        self.critics_fn.backward_weights(diff * (2.0 / batch), acts)
        self._clip(self.critics)
        self.flat_critic_opt.step()
        # computed only if read (the trainer logs every log_every steps)
        metrics = LazyMetrics({"losses/qf1_loss": lambda: diff[0].square().mean(),
                               "losses/qf1_values": lambda: q[0].mean()})
        if self.n_critics > 1:
            metrics.add("losses/qf2_loss", lambda: diff[1].square().mean())
        if actor_step:
            if update_actor:
                actor_loss = self._actor_step_fused(obs, pi, teacher)
                metrics.add("losses/actor_loss", actor_loss)
            self._soft_update_fused()
        return metrics

    @torch.no_grad()
    def _actor_step_fused(self, obs: torch.Tensor, pi=None, teacher: dict[str, Any] | None = None):
        """Actor step against critic 1 on the flat weights (with ``teacher``: TD3+BC's loss,
        as ``_actor_loss``); returns a function computing the actor loss (for the metrics).
        ``pi``: pi(s) and its layer inputs if already computed (``_joint_forward``)."""
        first, batch, dtype = slice(0, 1), obs.shape[0], self.train_dtype
        if teacher is not None:  # one actor pass over the RL and the labelled states
            action_all, actor_acts = self.actor_fn.forward(torch.cat([obs, teacher["obs"]]), dtype)
            action = action_all[:batch]
        else:
            action, actor_acts = pi if pi is not None else self.actor_fn.forward(obs, dtype)
        q_pi, critic_acts = self.critics_fn.forward(obs, action, first, dtype)
        d_q, d_teacher, loss = self._actor_loss_grads(
            q_pi, None if teacher is None else action_all[None, batch:], teacher)
        d_action = self.critics_fn.backward_action(d_q, critic_acts, first)[0]
        if teacher is not None:
            d_action, action = torch.cat([d_action, d_teacher[0]]), action_all
        self.actor_fn.backward_weights(d_action, action, actor_acts)
        self._clip([self.actor])
        self.flat_actor_opt.step()
        return lambda: loss(0)

    @torch.no_grad()
    def _soft_update_fused(self) -> None:
        self.flat_critic_targets.lerp_from(self.flat_critics, self.cfg.tau)
        self.flat_actor_target.lerp_from(self.flat_actor, self.cfg.tau)

    @torch.no_grad()
    def target_values(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        """y = r + gamma (1 - d) min_j Q'_j(s', clip(pi'(s') + clip(eps))), the target networks
        evaluated in ``target_dtype`` (bf16 autocast where chosen; the result is fp32)."""
        if self.fused:
            return self._target_fused(b)
        low = self.target_dtype != torch.float32
        with torch.autocast(self.device.type, dtype=self.target_dtype, enabled=low):
            next_action = self.actor_target(b["next_obs"]).float()
            if self.target_noise > 0:
                noise = torch.randn(next_action.shape, generator=self.noise_gen,
                                    device=self.device) * self.target_noise
                noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
                next_action = (next_action + noise).clamp(-1.0, 1.0)
            next_q = self.critic_targets[0](b["next_obs"], next_action).float()
            for target in self.critic_targets[1:]:
                next_q = torch.minimum(next_q, target(b["next_obs"], next_action).float())
        return b["rewards"] + self.cfg.gamma * (1.0 - b["terminated"]) * next_q

    def update(self, batch: dict[str, np.ndarray], teacher: dict[str, Any] | None = None,
               update_actor: bool = True) -> dict[str, torch.Tensor]:
        b = self.batch_to_tensors(batch)
        teacher_t = self.teacher_tensors(teacher)
        if self.fused:
            return self._update_fused(b, teacher_t, update_actor)
        self.num_updates += 1
        target = self.target_values(b)
        low = self.train_dtype != torch.float32
        with torch.autocast(self.device.type, dtype=self.train_dtype, enabled=low):
            current = [critic(b["obs"], b["actions"]).float() for critic in self.critics]
        losses = [F.mse_loss(q, target) for q in current]
        self._step(self.critic_opt, sum(losses), self.critics)
        metrics = {"losses/qf1_loss": losses[0].detach(),
                   "losses/qf1_values": current[0].detach().mean()}
        if self.n_critics > 1:
            metrics["losses/qf2_loss"] = losses[1].detach()
        if self.num_updates % self.policy_delay == 0:
            if update_actor:
                with torch.autocast(self.device.type, dtype=self.train_dtype, enabled=low):
                    actor_loss = self._actor_loss(self.actor, self.critics[0], b["obs"],
                                                  teacher_t).float()
                self._step(self.actor_opt, actor_loss, [self.actor])
                metrics["losses/actor_loss"] = actor_loss.detach()
            for critic, target_net in zip(self.critics, self.critic_targets, strict=True):
                polyak_update(target_net, critic, self.cfg.tau)
            polyak_update(self.actor_target, self.actor, self.cfg.tau)
        return metrics

    def modules(self) -> dict[str, torch.nn.Module]:
        mods: dict[str, torch.nn.Module] = {"actor": self.actor, "actor_target": self.actor_target}
        for i, (c, t) in enumerate(zip(self.critics, self.critic_targets, strict=True), 1):
            mods[f"critic{i}"], mods[f"critic{i}_target"] = c, t
        return mods

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt}

    def policy_modules(self) -> dict[str, torch.nn.Module]:
        # a copy: with the fused update the weights are views of one flat buffer, and
        # safetensors refuses tensors that share memory
        return {"actor": self.actor}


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
        # one Adam over both critics and one over both actors: Adam is elementwise, and a
        # parameter without a gradient in a step is skipped, so this is exactly two
        # optimisers per pair, with half the optimiser calls when both pairs step together
        self.actor_opt = _adam([p for a in self.actors for p in a.parameters()],
                               config.actor_lr, self.device)
        self.critic_opt = _adam([p for c in self.critics for p in c.parameters()],
                                config.critic_lr, self.device)
        self.target_dtype = resolve_precision(config.target_precision, self.device)
        self.train_dtype = resolve_precision(config.train_precision, self.device)
        # the hand-written update (both pairs at once, TD3's flat machinery) where the pairs
        # step together and nothing else is asked of the gradients
        self.fused = (config.fused_update and _fused_update_available()
                      and config.batched_pair_targets and config.max_grad_norm == 0)
        if not self.fused:  # the autograd update runs in fp32
            if config.train_precision == "bf16":
                raise ValueError("agent.train_precision = 'bf16' needs SD3's hand-written update "
                                 "(agent.fused_update = true, batched_pair_targets = true, "
                                 "max_grad_norm = 0); use 'auto' or 'fp32'")
            self.train_dtype = torch.float32
        if self.fused:
            n_actor, n_critic = len(config.actor_widths), len(config.hidden_sizes) - 1
            self.flat_actors = FlatParams(self.actors)
            self.flat_actor_targets = FlatParams(self.actor_targets, with_grad=False)
            self.flat_critics = FlatParams(self.critics)
            self.flat_critic_targets = FlatParams(self.critic_targets, with_grad=False)
            self.actors_fn = StackedActors(self.flat_actors, n_actor)
            self.critics_fn = StackedCritics(self.flat_critics, n_critic)
            self.flat_actor_opt = FlatAdam(self.actor_opt, [self.flat_actors])
            self.flat_critic_opt = FlatAdam(self.critic_opt, [self.flat_critics])

    @torch.no_grad()
    def act_tensor(self, obs: torch.Tensor) -> torch.Tensor:
        """Each actor proposes; keep the proposal its own critic values higher (SD3 code), or
        actor 1's (``agent.action_selection = "first_actor"``)."""
        return sd3_select_action(self.actors, self.critics, obs, self.cfg.action_selection)

    @torch.no_grad()
    def target_values(self, b: dict[str, torch.Tensor], pairs: tuple[int, ...],
                      dtype: torch.dtype | None = None) -> torch.Tensor:
        """y_i = r + gamma (1 - d) softmax_beta(min_j Q'_j(s', a'_i + eps)) for pair i in
        ``pairs``: [len(pairs), B]."""
        cfg = self.cfg
        dtype = dtype or self.target_dtype
        next_obs = b["next_obs"]
        batch_size = next_obs.shape[0]
        next_actions = torch.stack([self.actor_targets[i](next_obs) for i in pairs])  # [P,B,A]
        noise = torch.randn((len(pairs), batch_size, cfg.num_noise_samples, self.act_dim),
                            generator=self.noise_gen, device=self.device) * cfg.target_noise
        log_density = (gaussian_log_density(noise, cfg.target_noise)
                       if cfg.importance_sampling else None)  # of the *unclipped* noise
        noise = noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
        sampled = (next_actions.unsqueeze(2) + noise).clamp(-1.0, 1.0)  # [P, B, K, A]
        next_q = min_critic_on_samples(self.critic_targets, next_obs, sampled, dtype)
        soft_value = softmax_operator(next_q, cfg.beta, log_density)  # [P, B]
        return b["rewards"] + cfg.gamma * (1.0 - b["terminated"]) * soft_value

    def update(self, batch: dict[str, np.ndarray], teacher: dict[str, Any] | None = None,
               update_actor: bool = True) -> dict[str, torch.Tensor]:
        """Per pair i: critic i, then actor i against critic i, then pair i's targets.

        With ``batched_pair_targets`` both targets come first (one pass over the samples of
        both pairs); the pairs then no longer interact within the update, so both critics
        step together, then both actors against their updated critics, then all targets:
        the same arithmetic as the per-pair order, with half the backward/optimiser calls.
        Without it, pair 2's target is computed after pair 1's soft update (authors' order).
        """
        b = self.batch_to_tensors(batch)
        teacher_t = self.teacher_tensors(teacher)
        self.num_updates += 1
        if self.fused:
            return self._update_fused(b, teacher_t, update_actor)
        metrics: dict[str, torch.Tensor] = {}
        if self.cfg.batched_pair_targets:
            targets = self.target_values(b, (0, 1))
            q = [self.critics[i](b["obs"], b["actions"]) for i in range(2)]
            critic_losses = [F.mse_loss(q[i], targets[i]) for i in range(2)]
            self._step(self.critic_opt, critic_losses[0] + critic_losses[1], self.critics)
            if update_actor:
                actor_losses = [self._actor_loss(self.actors[i], self.critics[i], b["obs"],
                                                 teacher_t) for i in range(2)]
                self._step(self.actor_opt, actor_losses[0] + actor_losses[1], self.actors)
            for i in range(2):
                self._soft_update_pair(i)
        else:
            q, critic_losses, actor_losses = [], [], []
            for i in range(2):
                y = self.target_values(b, (i,))[0]
                q.append(self.critics[i](b["obs"], b["actions"]))
                critic_losses.append(F.mse_loss(q[i], y))
                self._step(self.critic_opt, critic_losses[i], [self.critics[i]])
                if update_actor:
                    actor_losses.append(self._actor_loss(self.actors[i], self.critics[i],
                                                         b["obs"], teacher_t))
                    self._step(self.actor_opt, actor_losses[i], [self.actors[i]])
                self._soft_update_pair(i)
        for i in range(2):
            metrics[f"losses/qf{i + 1}_loss"] = critic_losses[i].detach()
            metrics[f"losses/qf{i + 1}_values"] = q[i].detach().mean()
        if update_actor:
            metrics["losses/actor_loss"] = actor_losses[0].detach()
            metrics["losses/actor2_loss"] = actor_losses[1].detach()
        return metrics

    @torch.no_grad()
    def _update_fused(self, b: dict[str, torch.Tensor], teacher: dict[str, Any] | None,
                      update_actor: bool) -> Mapping[str, torch.Tensor]:
        """The batched-pairs update above with the gradients written out by hand, both pairs
        as stacked members in ``train_dtype``: L_c = sum_i mean((Q_i - y_i)^2) gives
        dL/dQ_i = 2 (Q_i - y_i) / B; L_a = -sum_i mean(Q_i(s, pi_i(s))) gives dL/dQ_i = -1 / B
        back through critic i (its weights not differentiated) to pi_i; with a ``teacher``,
        TD3+BC's loss (``_actor_loss``) per actor."""
        obs, actions, dtype = b["obs"], b["actions"], self.train_dtype
        batch, n = obs.shape[0], 2
        targets = self.target_values(b, (0, 1))  # [2, B]
        q, acts = self.critics_fn.forward(obs, actions, dtype=dtype)
        diff = q - targets
        self.critics_fn.backward_weights(diff * (2.0 / batch), acts)
        self.flat_critic_opt.step()
        metrics = LazyMetrics({f"losses/qf{i + 1}_loss": (lambda i=i: diff[i].square().mean())
                               for i in range(n)})
        for i in range(n):
            metrics.add(f"losses/qf{i + 1}_values", lambda i=i: q[i].mean())
        if update_actor:
            states = obs if teacher is None else torch.cat([obs, teacher["obs"]])
            action_all, actor_acts = self.actors_fn.forward(states.expand(n, *states.shape), dtype)
            pi = action_all[:, :batch]
            q_pi, critic_acts = self.critics_fn.forward_low(
                torch.stack([StackedCritics.low_input(obs, pi[i], dtype) for i in range(n)]))
            d_q, d_teacher, loss = self._actor_loss_grads(
                q_pi, None if teacher is None else action_all[:, batch:], teacher)
            d_action = self.critics_fn.backward_action(d_q, critic_acts)
            if teacher is not None:
                d_action = torch.cat([d_action, d_teacher], 1)
            self.actors_fn.backward_weights(d_action, action_all, actor_acts)
            self.flat_actor_opt.step()
            metrics.add("losses/actor_loss", lambda: loss(0))
            metrics.add("losses/actor2_loss", lambda: loss(1))
        self.flat_critic_targets.lerp_from(self.flat_critics, self.cfg.tau)
        self.flat_actor_targets.lerp_from(self.flat_actors, self.cfg.tau)
        return metrics

    def _soft_update_pair(self, i: int) -> None:
        polyak_update(self.critic_targets[i], self.critics[i], self.cfg.tau)
        polyak_update(self.actor_targets[i], self.actors[i], self.cfg.tau)

    def modules(self) -> dict[str, torch.nn.Module]:
        mods: dict[str, torch.nn.Module] = {}
        for i in range(2):
            mods[f"actor{i + 1}"] = self.actors[i]
            mods[f"actor{i + 1}_target"] = self.actor_targets[i]
            mods[f"critic{i + 1}"] = self.critics[i]
            mods[f"critic{i + 1}_target"] = self.critic_targets[i]
        return mods

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actors": self.actor_opt, "critics": self.critic_opt}

    def policy_modules(self) -> dict[str, torch.nn.Module]:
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

