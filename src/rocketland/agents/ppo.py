"""PPO (Schulman et al. 2017) for many parallel envs, read top to bottom like CleanRL's
``ppo_continuous_action.py``: a Gaussian actor with a state-independent log std, a separate
value network, GAE (Schulman et al. 2016), the clipped surrogate, an unclipped value loss
(Andrychowicz et al. 2021 found clipping it no help), advantage normalisation per minibatch,
running observation normalisation, and a learning rate that decays linearly (or stays
constant).

The pieces the training loop needs: :class:`PPOConfig` (every hyperparameter with the reason
for its default), :class:`RunningMeanStd`, :class:`PPOAgent` (networks, optimiser, ``act``,
``value``, ``update``) and :func:`gae`. The actor that acts in evaluation is
:class:`PPOActor`: normalisation, MLP and the clip to [-1, 1] in one module, so a policy file
holds everything it needs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from rocketland.agents.config import PPOConfig


class RunningMeanStd(nn.Module):
    """Running mean and variance of observations (Chan et al.'s parallel update, as in
    gymnasium's NormalizeObservation); ``forward`` standardises and clips to +-``clip``.

    An input whose running variance is below :attr:`constant_var` never varied in what the
    normaliser has seen (the prior's unit variance at count 1e-4 decays as 1e-4 / n; the body
    roll rate of every nominal landing is exactly 0): it is held at its mean (scale 0) instead
    of being multiplied by ``1 / sqrt(epsilon)`` = 1e4. A policy never learned a response to
    it, and a sensor error on it (the navigation scenario, docs/robustness.md) would otherwise
    reach the network as +-``clip``. On inputs that did vary nothing changes.
    """

    constant_var: float = 1e-6  # variance of an input that never varied (inputs are O(1)-scaled)

    def __init__(self, dim: int, clip: float = 10.0, epsilon: float = 1e-8):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        self.clip, self.epsilon = float(clip), float(epsilon)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.to(torch.float64).reshape(-1, self.mean.shape[0])
        batch_mean, batch_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scale = torch.where(self.var < self.constant_var, torch.zeros_like(self.var),
                            torch.rsqrt(self.var + self.epsilon)).to(x.dtype)
        return torch.clamp((x - self.mean.to(x.dtype)) * scale, -self.clip, self.clip)


def _mlp(sizes: Sequence[int], out_std: float) -> nn.Sequential:
    """tanh MLP with orthogonal init (CleanRL's layer_init: gain sqrt 2, last layer out_std)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        last = i == len(sizes) - 2
        layer = nn.Linear(a, b)
        nn.init.orthogonal_(layer.weight, out_std if last else math.sqrt(2.0))
        nn.init.zeros_(layer.bias)
        layers.append(layer)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class PPOActor(nn.Module):
    """Deterministic policy of a PPO run: ``clip(mean(normalise(obs)), -1, 1)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int]):
        super().__init__()
        self.obs_norm = RunningMeanStd(obs_dim)
        self.mean = _mlp([obs_dim, *hidden_sizes, act_dim], out_std=0.01)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.mean(self.obs_norm(obs)), -1.0, 1.0)


class PPOAgent:
    """Actor, log std and critic with one Adam optimiser."""

    algo = "ppo"

    def __init__(self, obs_dim: int, act_dim: int, cfg: PPOConfig, device: str | torch.device = "cpu",
                 seed: int = 0):
        self.cfg, self.obs_dim, self.act_dim = cfg, obs_dim, act_dim
        self.device = torch.device(device)
        self.actor = PPOActor(obs_dim, act_dim, cfg.hidden_sizes).to(self.device)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(cfg.log_std_init), device=self.device))
        self.critic = _mlp([obs_dim, *cfg.hidden_sizes, 1], out_std=1.0).to(self.device)
        self.params = [*self.actor.mean.parameters(), self.log_std, *self.critic.parameters()]
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.learning_rate, eps=1e-5)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))
        self.num_updates = 0
        self.log_std_floor = float(cfg.log_std_min)  # the trainer lowers it when log_std_min_decay > 0

    def policy_modules(self) -> dict[str, nn.Module]:
        """What a policy file holds: the deterministic actor (with its normaliser)."""
        return {"actor": self.actor}

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """Everything a checkpoint needs to resume exactly: networks, normaliser, Adam state,
        the sampling generator."""
        out = {f"actor.{k}": v.detach().cpu().clone() for k, v in self.actor.state_dict().items()}
        out.update({f"critic.{k}": v.detach().cpu().clone() for k, v in self.critic.state_dict().items()})
        out["log_std"] = self.log_std.detach().cpu().clone()
        for i, p in enumerate(self.params):
            for key, value in self.optimizer.state.get(p, {}).items():
                out[f"adam.{i}.{key}"] = torch.as_tensor(value).detach().cpu().clone()
        out["adam.lr"] = torch.tensor(float(self.optimizer.param_groups[0]["lr"]), dtype=torch.float64)
        out["adam.num_updates"] = torch.tensor(self.num_updates, dtype=torch.int64)
        out["rng.noise_gen"] = self.generator.get_state().cpu()
        return out

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        def part(prefix):
            return {k[len(prefix):]: v.to(self.device) for k, v in tensors.items() if k.startswith(prefix)}

        self.actor.load_state_dict(part("actor."))
        self.critic.load_state_dict(part("critic."))
        with torch.no_grad():
            self.log_std.copy_(tensors["log_std"].to(self.device))
        self.optimizer.state.clear()
        for i, p in enumerate(self.params):
            entry = {key: tensors[f"adam.{i}.{key}"].to(self.device if key != "step" else "cpu")
                     for key in ("step", "exp_avg", "exp_avg_sq") if f"adam.{i}.{key}" in tensors}
            if entry:
                self.optimizer.state[p] = entry
        self.optimizer.param_groups[0]["lr"] = float(tensors["adam.lr"])
        self.num_updates = int(tensors["adam.num_updates"])
        self.generator.set_state(tensors["rng.noise_gen"])

    def std(self) -> torch.Tensor:
        return torch.exp(torch.clamp(self.log_std, min=self.log_std_floor))

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sampled actions, their log-probabilities and the values of ``obs`` (normalised
        inside, statistics not updated)."""
        x = self.actor.obs_norm(obs)
        mean = self.actor.mean(x)
        std = self.std().expand_as(mean)
        action = mean + std * torch.randn(mean.shape, generator=self.generator, device=self.device)
        logp = torch.distributions.Normal(mean, std).log_prob(action).sum(-1)
        return action, logp, self.critic(x).squeeze(-1)

    @torch.no_grad()
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.actor.obs_norm(obs)).squeeze(-1)

    def loss(self, obs, actions, old_logp, advantages, returns):
        """The PPO loss on one minibatch (raw observations), and its diagnostics."""
        cfg = self.cfg
        x = self.actor.obs_norm(obs)
        mean = self.actor.mean(x)
        dist = torch.distributions.Normal(mean, self.std().expand_as(mean))
        logp = dist.log_prob(actions).sum(-1)
        log_ratio = logp - old_logp
        ratio = log_ratio.exp()
        adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
        values = self.critic(x).squeeze(-1)
        v_loss = 0.5 * ((values - returns) ** 2).mean()
        entropy = dist.entropy().sum(-1).mean()
        loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
        with torch.no_grad():
            approx_kl = ((ratio - 1) - log_ratio).mean()
            clipfrac = ((ratio - 1.0).abs() > cfg.clip_coef).float().mean()
        return loss, {"losses/policy_loss": pg_loss.detach(), "losses/value_loss": v_loss.detach(),
                      "losses/entropy": entropy.detach(), "losses/approx_kl": approx_kl,
                      "losses/clipfrac": clipfrac}

    def update(self, batch: dict[str, torch.Tensor], rng: np.random.Generator) -> dict[str, float]:
        """``update_epochs`` passes over the rollout in ``num_minibatches`` shuffled minibatches
        (the permutation from ``rng``); returns the last minibatch's diagnostics."""
        cfg = self.cfg
        size = batch["obs"].shape[0]
        mb = size // cfg.num_minibatches
        info: dict[str, torch.Tensor] = {}
        kls = []
        for _ in range(cfg.update_epochs):
            perm = torch.as_tensor(rng.permutation(size), device=self.device)
            for start in range(0, mb * cfg.num_minibatches, mb):
                idx = perm[start:start + mb]
                loss, info = self.loss(*(batch[k][idx] for k in ("obs", "actions", "logp", "advantages", "returns")))
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm)
                self.optimizer.step()
                kls.append(float(info["losses/approx_kl"]))
        self.num_updates += 1
        out = {k: float(v) for k, v in info.items()}
        out["losses/approx_kl_mean"] = float(np.mean(kls))
        out["charts/action_std"] = float(self.std().detach().mean())
        out["charts/learning_rate"] = float(self.optimizer.param_groups[0]["lr"])
        return out


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, next_value: torch.Tensor,
        gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates over a (T, N) rollout. ``dones[t]`` marks that the
    episode ended at step t (so ``values[t+1]`` belongs to the next one); truncations are
    already folded into ``rewards`` as ``gamma V(final_obs)``. Returns (advantages, returns)."""
    steps = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(steps)):
        nxt = next_value if t == steps - 1 else values[t + 1]
        live = 1.0 - dones[t]
        delta = rewards[t] + gamma * nxt * live - values[t]
        last = delta + gamma * lam * live * last
        adv[t] = last
    return adv, adv + values


__all__ = ["PPOActor", "PPOAgent", "PPOConfig", "RunningMeanStd", "gae"]
