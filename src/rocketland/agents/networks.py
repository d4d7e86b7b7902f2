"""Actor and critic MLPs, and the fast no-grad evaluation of target critics on K samples.

The critic is Q(s, a) = MLP(concat(s, a)). Its first Linear is stored as an observation part
and an action part (``obs_in`` and ``act_in``; mathematically the same layer, initialised as
one ``nn.Linear(obs_dim + act_dim, width)``), so the target code can reuse the observation
part across the K noisy actions of one next-state.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class Actor(nn.Module):
    """Deterministic policy: obs -> action in [-1, 1] (tanh output)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int]):
        super().__init__()
        widths = [obs_dim, *hidden_sizes]
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:],
                                                                      strict=True))
        self.out = nn.Linear(widths[-1], act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs
        for layer in self.hidden:
            x = F.relu(layer(x))
        return torch.tanh(self.out(x))


class Critic(nn.Module):
    """Q(s, a) with the first layer split into observation and action parts."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int]):
        super().__init__()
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
        self.out = nn.Linear(widths[-1], 1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Q values, shape ``obs.shape[:-1]``."""
        x = F.relu(self.obs_in(obs) + self.act_in(act))
        for layer in self.hidden:
            x = F.relu(layer(x))
        return self.out(x).squeeze(-1)


# ---------------------------------------------------------------------------------------
# precision selection

@functools.cache
def cpu_has_amx_bf16() -> bool:
    """True where the CPU has AMX-bf16 tiles (bf16 matmuls ~8x faster than fp32 here)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="ignore") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return "amx_bf16" in line.split()
    except OSError:
        pass
    return torch.backends.cpu.get_cpu_capability() == "AMX"  # non-Linux fallback


def resolve_target_dtype(precision: str, device: torch.device) -> torch.dtype:
    """'auto' -> bf16 on CUDA or an AMX CPU, else fp32; 'bf16'/'fp32' as asked."""
    if precision == "fp32":
        return torch.float32
    if precision == "bf16":
        return torch.bfloat16
    if device.type == "cuda" or (device.type == "cpu" and cpu_has_amx_bf16()):
        return torch.bfloat16
    return torch.float32


# ---------------------------------------------------------------------------------------
# fast target evaluation

def _fused_linear_relu():
    """oneDNN's fused matmul + bias + ReLU on CPU (one pass over the output instead of three);
    None where this torch build lacks it."""
    op = getattr(getattr(torch.ops, "mkldnn", None), "_linear_pointwise", None)
    if op is None or not torch.backends.mkldnn.is_available():
        return None
    try:
        x = torch.ones(2, 3, dtype=torch.bfloat16)
        w = torch.ones(4, 3, dtype=torch.bfloat16)
        op(x, w, torch.zeros(4, dtype=torch.bfloat16), "relu", [], "")
    except Exception:  # noqa: BLE001 - any failure just means "use the plain path"
        return None
    return op


_FUSED = None
_FUSED_CHECKED = False
_FUSED_MIN_ELEMENTS = 1 << 18
_ROWS_PER_CHUNK = 2048  # 2048 x 256 bf16 = 1 MiB of activations per layer


def _linear_relu(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    global _FUSED, _FUSED_CHECKED
    if not _FUSED_CHECKED:
        _FUSED, _FUSED_CHECKED = _fused_linear_relu(), True
    # oneDNN sets up a primitive per call (~0.5 ms): only worth it for large products
    big = x.shape[0] * w.shape[0] >= _FUSED_MIN_ELEMENTS
    if _FUSED is not None and big and x.device.type == "cpu" and x.dtype == torch.bfloat16:
        return _FUSED(x, w, b, "relu", [], "")
    return F.relu_(F.linear(x, w, b))


@torch.no_grad()
def critic_on_samples(critic: Critic, next_obs: torch.Tensor, actions: torch.Tensor,
                      dtype: torch.dtype) -> torch.Tensor:
    """Q(s'_b, a_{p,b,k}) for every sample: next_obs [B, S], actions [P, B, K, A] -> [P, B, K].

    The whole cost of SD3 is here: the critic runs on P*K times the batch. Measured on a
    2-core AMX CPU (B=256, K=50, P=2, width 256), see docs/agents.md:

    * fp32: the observation part of the first layer, obs_in(s'), depends only on the
      next-state, so it is computed once per s' and broadcast-added over the P*K samples
      (saves the S x width product per sample: 3.9 ms instead of 4.9 ms for this layer);
    * bf16 (AMX): the layer is bound by writing its [P*B*K, width] output, not by FLOPs, so
      one fused oneDNN matmul + bias + ReLU over the narrow (S+A)-wide input, which writes
      the output once, beats the split's three passes (1.2 ms vs 3.7 ms). The hidden
      width x width layers (the FLOPs) run as fused bf16 matmul + bias + ReLU;
    * bf16 rows are processed in chunks of 2048 whose activations (1 MiB per layer) stay
      in the L2 cache from layer to layer instead of round-tripping through memory;
    * the output layer is a matrix-vector product, returned in fp32.
    """
    P, B, K, A = actions.shape
    S = next_obs.shape[-1]
    width = critic.obs_in.out_features
    if dtype == torch.float32:
        obs_part = critic.obs_in(next_obs)  # [B, H], once per next-state
        h = F.linear(actions.reshape(P * B * K, A), critic.act_in.weight)
        h = h.view(P, B, K, width).add_(obs_part.view(1, B, 1, width)).relu_()
        h = h.view(P * B * K, width)
        for layer in critic.hidden:
            h = F.relu_(F.linear(h, layer.weight, layer.bias))
        return (torch.mv(h, critic.out.weight[0]) + critic.out.bias).view(P, B, K)
    else:
        x = torch.cat([next_obs.to(dtype).view(1, B, 1, S).expand(P, B, K, S),
                       actions.to(dtype)], dim=-1).view(P * B * K, S + A)
        w1 = torch.cat([critic.obs_in.weight, critic.act_in.weight], dim=1).to(dtype)
        layers = [(w1, critic.obs_in.bias.to(dtype))]
        layers += [(layer.weight.to(dtype), layer.bias.to(dtype)) for layer in critic.hidden]
        w_out = critic.out.weight[0].to(dtype)
        q = torch.empty(P * B * K, dtype=dtype, device=x.device)
        # row chunks whose activations stay in the L2 cache from one layer to the next:
        # 1.85x faster than whole-batch layers on this CPU (10 vs 18.5 ms per critic)
        # (a GPU wants the whole batch at once)
        rows = P * B * K if x.device.type == "cuda" else _ROWS_PER_CHUNK
        for start in range(0, P * B * K, rows):
            h = x[start:start + rows]
            for w, b in layers:
                h = _linear_relu(h, w, b)
            torch.mv(h, w_out, out=q[start:start + rows])
        return (q.float() + critic.out.bias.float()).view(P, B, K)


@torch.no_grad()
def min_critic_on_samples(critics: Sequence[Critic], next_obs: torch.Tensor,
                          actions: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """min_j Q_j(s', a) over the given critics, for every sample: [P, B, K]."""
    q = critic_on_samples(critics[0], next_obs, actions, dtype)
    for critic in critics[1:]:
        q = torch.minimum(q, critic_on_samples(critic, next_obs, actions, dtype))
    return q
