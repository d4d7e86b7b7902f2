"""Actor and critic MLPs, and the choice of arithmetic for the updates.

The critic is Q(s, a) = MLP(concat(s, a)). Its first Linear is stored as an observation part
and an action part (``obs_in`` and ``act_in``, the layout of the policy files; mathematically
one ``nn.Linear(obs_dim + act_dim, width)``, and initialised as one). Observations and actions
broadcast against each other, so SD3's target passes each next-state once against its K noisy
actions (``[B, 1, S]`` against ``[P, B, K, A]``).

Either network can carry an observation normaliser (``obs_norm``, a
:class:`rocketland.agents.ppo.RunningMeanStd`): the agents normalise observations themselves
during training and hand out networks with the statistics baked in as policies, so a policy
file needs nothing else to act.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def project_distribution(probs: torch.Tensor, rewards: torch.Tensor, discounts: torch.Tensor,
                         support: torch.Tensor) -> torch.Tensor:
    """C51's projection (Bellemare et al. 2017, Algorithm 1): the distribution of
    ``r + d z`` (``probs`` [B, M] over ``support`` [M], ``d`` = gamma^k (1 - terminated), [B])
    put back on the atoms: each shifted atom, clipped to [z_1, z_M], splits its mass between
    its two neighbours in proportion to closeness. Keeps the mean where nothing is clipped."""
    v_min, v_max, atoms = support[0], support[-1], support.numel()
    delta = (v_max - v_min) / (atoms - 1)
    shifted = (rewards[:, None] + discounts[:, None] * support[None, :]).clamp(v_min, v_max)
    position = (shifted - v_min) / delta
    lower = position.floor().clamp(0, atoms - 1)
    upper = position.ceil().clamp(0, atoms - 1)
    to_lower = torch.where(upper == lower, 1.0, upper - position)  # on an atom: all of it there
    out = torch.zeros_like(probs)
    out.scatter_add_(1, lower.long(), probs * to_lower)
    out.scatter_add_(1, upper.long(), probs * torch.where(upper == lower, 0.0, position - lower))
    return out


def _normaliser(obs_dim: int, obs_norm: bool) -> nn.Module | None:
    if not obs_norm:
        return None
    from rocketland.agents.ppo import RunningMeanStd

    return RunningMeanStd(obs_dim)


class Actor(nn.Module):
    """Deterministic policy: obs -> action in [-1, 1] (tanh output)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int],
                 obs_norm: bool = False):
        super().__init__()
        self.obs_norm = _normaliser(obs_dim, obs_norm)
        widths = [obs_dim, *hidden_sizes]
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:],
                                                                      strict=True))
        self.out = nn.Linear(widths[-1], act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs if self.obs_norm is None else self.obs_norm(obs)
        for layer in self.hidden:
            x = F.relu(layer(x), inplace=True)  # in place: no second activation-sized tensor
        return torch.tanh(self.out(x))


class Critic(nn.Module):
    """Q(s, a) with the first layer split into observation and action parts.

    With ``support`` (the atoms z_1 < ... < z_M of a distributional critic, C51: Bellemare
    et al. 2017, as FastTD3 uses it) the last layer gives M logits of the return's
    distribution over the atoms (:meth:`logits`), and ``forward`` its mean sum_i p_i z_i, so
    actors and acting rules use a distributional critic as they use a scalar one."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int],
                 obs_norm: bool = False, support: torch.Tensor | None = None):
        super().__init__()
        # not saved with the weights: a config setting (agent.num_atoms, v_min, v_max)
        self.register_buffer("support", support, persistent=False)
        self.obs_norm = _normaliser(obs_dim, obs_norm)
        first = nn.Linear(obs_dim + act_dim, hidden_sizes[0])  # standard init of concat input
        self.obs_in = nn.Linear(obs_dim, hidden_sizes[0])
        self.act_in = nn.Linear(act_dim, hidden_sizes[0], bias=False)
        with torch.no_grad():
            self.obs_in.weight.copy_(first.weight[:, :obs_dim])
            self.obs_in.bias.copy_(first.bias)
            self.act_in.weight.copy_(first.weight[:, obs_dim:])
        widths = list(hidden_sizes)
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:],
                                                                      strict=True))
        self.out = nn.Linear(widths[-1], 1 if support is None else support.numel())

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Q values, shape ``broadcast(obs.shape[:-1], act.shape[:-1])``: obs [B, 1, S] against
        act [P, B, K, A] gives [P, B, K] (SD3's K samples per next-state)."""
        if self.support is None:
            return self.logits(obs, act)[..., 0]
        return (torch.softmax(self.logits(obs, act).float(), -1) * self.support).sum(-1)

    def logits(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The last layer's outputs, shape ``broadcast(...) + (M,)``: the logits over the
        atoms of a distributional critic (M = 1 for a scalar one: Q itself)."""
        if self.obs_norm is not None:
            obs = self.obs_norm(obs)
        shape = torch.broadcast_shapes(obs.shape[:-1], act.shape[:-1])
        # one 2-D product on [s, a] with the two parts of the first layer side by side: on the
        # CPU a product over a 3-wide action input in 4-D (or two products and a broadcast
        # add) measured ~3x slower than this
        x = torch.cat([obs.expand(*shape, obs.shape[-1]), act.expand(*shape, act.shape[-1])], -1)
        weight = torch.cat([self.obs_in.weight, self.act_in.weight], 1)
        x = F.relu(F.linear(x.reshape(-1, x.shape[-1]), weight, self.obs_in.bias), inplace=True)
        for layer in self.hidden:
            # in place (autograd-safe after a Linear): on the CPU a fresh activation-sized
            # tensor per ReLU measured ~1.6x slower at SD3's 25,600-row targets
            x = F.relu(layer(x), inplace=True)
        return self.out(x).view(*shape, self.out.out_features)


# ---------------------------------------------------------------------------------------
# precision selection

PRECISIONS = ("auto", "fp32", "bf16")


@functools.cache
def cpu_has_amx_bf16() -> bool:
    """True where the CPU has AMX-bf16 tiles (bf16 matmuls several times faster than fp32;
    without them bf16 products are converted and run slower than fp32)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="ignore") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return "amx_bf16" in line.split()
    except OSError:
        pass
    return torch.backends.cpu.get_cpu_capability() == "AMX"  # non-Linux fallback


def bf16_pays(device: torch.device) -> bool:
    """Whether bf16 autocast is the faster arithmetic on ``device``, checked at run time:
    a CUDA GPU that supports bf16, or a CPU with AMX-bf16."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return device.type == "cpu" and cpu_has_amx_bf16()


def resolve_precision(precision: str, device: torch.device) -> torch.dtype:
    """``agent.precision`` as the autocast dtype of the updates: 'auto' -> bf16 where
    :func:`bf16_pays`, else fp32; 'bf16'/'fp32' as asked."""
    if precision not in PRECISIONS:
        raise ValueError(f"agent.precision = {precision!r}; must be one of {PRECISIONS}")
    if precision == "fp32":
        return torch.float32
    if precision == "bf16" or bf16_pays(device):
        return torch.bfloat16
    return torch.float32
