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


def resolve_precision(precision: str, device: torch.device) -> torch.dtype:
    """A ``target_precision``/``train_precision`` setting as a dtype: 'auto' -> bf16 on CUDA
    or an AMX CPU, else fp32; 'bf16'/'fp32' as asked."""
    if precision == "fp32":
        return torch.float32
    if precision == "bf16":
        return torch.bfloat16
    if device.type == "cuda" or (device.type == "cpu" and cpu_has_amx_bf16()):
        return torch.bfloat16
    return torch.float32


# ---------------------------------------------------------------------------------------
# ReLU on bf16 through its bits

def relu_(x: torch.Tensor) -> torch.Tensor:
    """In-place ReLU. A bf16 tensor on the CPU goes through its int16 bits: the sign bit is
    the int16 sign, so ``max(bits, 0)`` zeroes exactly the negative values (and -0.0). On
    this CPU that is ~7x faster than bf16 ``relu_``, which widens every element to fp32 and
    back (docs/agents.md, Speed item 10). Identical results except for NaN with the sign bit
    set, which becomes 0 (``relu_`` keeps it NaN); NaN activations end training anyway."""
    if x.dtype == torch.bfloat16 and x.device.type == "cpu":
        x.view(torch.int16).clamp_min_(0)
        return x
    return x.relu_()


def relu_backward(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """dL/dz of ``out = relu(z)`` given dL/dout: ``grad`` where ``out > 0``, else 0.

    A bf16 pair on the CPU goes through the int16 bits again: ``out`` (non-negative, from
    :func:`relu_`) has bits >= 1 exactly where it is positive, so ``clamp(bits, 0, 1)`` is the
    0/1 mask and an int16 product applies it, bit-exact. ~2x faster than bf16
    ``threshold_backward`` on this CPU when the operands are in cache. ``grad`` may be
    broadcast (expanded) to ``out``'s shape; elsewhere this is ``threshold_backward``."""
    if grad.dtype == torch.bfloat16 and out.dtype == torch.bfloat16 and out.device.type == "cpu":
        mask = out.view(torch.int16).clamp(0, 1)
        return (grad.view(torch.int16) * mask).view(torch.bfloat16)
    return torch.ops.aten.threshold_backward(grad.expand_as(out), out, 0)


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
    return relu_(F.linear(x, w, b))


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


# ---------------------------------------------------------------------------------------
# flat parameter storage and the hand-written TD3 update (see docs/agents.md, Speed)

class FlatParams:
    """The parameters of ``n`` identically shaped modules re-homed into one flat buffer.

    Each module keeps its own ``nn.Parameter`` objects (so ``state_dict`` keys, optimiser
    indices and policy files are unchanged); their ``.data`` become views of ``flat``. The
    layout is parameter-major: for each parameter name, the ``n`` modules' tensors lie next
    to each other, so ``stacked(name)`` is an ``[n, *shape]`` view and one ``bmm`` serves all
    ``n`` critics. ``grad`` is a flat buffer of the same layout (the ``.grad`` of each
    parameter is a view of it); Polyak averaging and Adam then run as one op per group.
    """

    def __init__(self, modules: Sequence[nn.Module], with_grad: bool = True):
        self.modules = list(modules)
        self.n = len(self.modules)
        names = [name for name, _ in self.modules[0].named_parameters()]
        per_module = [dict(m.named_parameters()) for m in self.modules]
        ref = per_module[0]
        total = self.n * sum(p.numel() for p in ref.values())
        first = ref[names[0]]
        self.flat = torch.empty(total, dtype=first.dtype, device=first.device)
        self.grad = torch.zeros_like(self.flat) if with_grad else None
        self._stacked: dict[str, torch.Tensor] = {}
        self._casts: dict[torch.dtype, list] = {}
        self._shared: dict[torch.dtype, tuple[SharedCast, int]] = {}  # set by SharedCast
        self._stacked_grad: dict[str, torch.Tensor] = {}
        self.views: dict[nn.Parameter, tuple[int, int]] = {}  # param -> (offset, numel)
        offset = 0
        with torch.no_grad():
            for name in names:
                shape, numel = ref[name].shape, ref[name].numel()
                span = slice(offset, offset + self.n * numel)
                self._stacked[name] = self.flat[span].view(self.n, *shape)
                if with_grad:
                    self._stacked_grad[name] = self.grad[span].view(self.n, *shape)
                for i, params in enumerate(per_module):
                    p = params[name]
                    if p.shape != shape:
                        raise ValueError(f"FlatParams: {name} shapes differ")
                    self._stacked[name][i].copy_(p)
                    # the same Parameter object (modules and optimisers keep it), now an alias
                    # of its slice of ``flat`` sharing the version counter, so writes through
                    # the module (load_state_dict, an optimiser step) are seen by ``cast``
                    # (``p.data = view`` would keep the parameter's own counter)
                    torch.utils.swap_tensors(p, nn.Parameter(self._stacked[name][i],
                                                             requires_grad=p.requires_grad))
                    if with_grad:
                        p.grad = self._stacked_grad[name][i]
                    self.views[p] = (offset + i * numel, numel)
                offset += self.n * numel

    def stacked(self, name: str) -> torch.Tensor:
        return self._stacked[name]

    def cast(self, dtype: torch.dtype):
        """``stacked``-like accessor for a copy of the weights in ``dtype``. The copy is kept
        and refreshed (one op, no allocation) only when the weights changed since: the flat
        buffer's version counter, shared by its views and the modules' parameters, sees every
        in-place write, Polyak, Adam or load."""
        if dtype == self.flat.dtype:
            return self.stacked
        shared = self._shared.get(dtype)
        if shared is not None:
            joint, group = shared
            return joint.group_cast(group)
        cache = self._casts.get(dtype)
        if cache is None:
            buf = torch.empty(self.flat.shape, dtype=dtype, device=self.flat.device)
            spans = {name: (t.storage_offset() - self.flat.storage_offset(), t.shape)
                     for name, t in self._stacked.items()}
            views = {name: buf[off:off + shape.numel()].view(shape)
                     for name, (off, shape) in spans.items()}
            cache = self._casts[dtype] = [buf, views, -1]
        buf, views, version = cache
        if version != self.flat._version:
            buf.copy_(self.flat)
            cache[2] = self.flat._version
        return views.__getitem__

    def stacked_grad(self, name: str) -> torch.Tensor:
        return self._stacked_grad[name]

    def version(self) -> int:
        """Changes whenever any weight of the group is written in place."""
        return self.flat._version

    @torch.no_grad()
    def lerp_from(self, online: FlatParams, tau: float) -> None:
        """Polyak: self <- (1 - tau) self + tau online, one op for the whole group."""
        self.flat.lerp_(online.flat, tau)


class SharedCast:
    """One low-precision copy of the weights of several :class:`FlatParams` groups of the
    same module shape, so that one batched product runs the members of all of them.

    The TD3 update evaluates the online critics on (s, a) and the target critics on
    (s', a') at the same weights' moment; with the critics' and the targets' bf16 copies side
    by side, ``stacked(name)`` is ``[n_online + n_target, *shape]`` and both run as one
    ``bmm`` per layer instead of two (each bf16 product has a fixed cost of ~20 us on this
    CPU). Each group's own ``FlatParams.cast(dtype)`` then returns its slice of this buffer
    (no second copy); a group's slice is refreshed only when that group's weights changed
    (its version counter, as in ``FlatParams.cast``)."""

    def __init__(self, groups: Sequence[FlatParams], dtype: torch.dtype):
        self.groups, self.dtype = list(groups), dtype
        ref = self.groups[0]
        names = list(ref._stacked)
        for g in self.groups[1:]:
            if [(k, t.shape[1:]) for k, t in g._stacked.items()] != \
                    [(k, ref._stacked[k].shape[1:]) for k in names]:
                raise ValueError("SharedCast: the groups' modules differ in shape")
        members = sum(g.n for g in self.groups)
        numel = {name: ref._stacked[name][0].numel() for name in names}
        self.buf = torch.empty(members * sum(numel.values()), dtype=dtype, device=ref.flat.device)
        self.views: dict[str, torch.Tensor] = {}
        offset = 0
        for name in names:
            span = members * numel[name]
            self.views[name] = self.buf[offset:offset + span].view(members, *ref._stacked[name].shape[1:])
            offset += span
        starts = [sum(g.n for g in self.groups[:i]) for i in range(len(self.groups) + 1)]
        self._group_views = [{name: v[a:b] for name, v in self.views.items()}
                             for a, b in zip(starts[:-1], starts[1:], strict=True)]
        self._dst = [list(views.values()) for views in self._group_views]
        self._src = [[g._stacked[name] for name in names] for g in self.groups]
        self._versions = [-1] * len(self.groups)
        for i, g in enumerate(self.groups):
            g._shared[dtype] = (self, i)

    def _refresh(self, group: int) -> None:
        version = self.groups[group].version()
        if self._versions[group] != version:
            torch._foreach_copy_(self._dst[group], self._src[group])
            self._versions[group] = version

    def group_cast(self, group: int):
        """The ``FlatParams.cast`` accessor of one group: its members' slices."""
        self._refresh(group)
        return self._group_views[group].__getitem__

    def cast(self, dtype: torch.dtype):
        """``FlatParams.cast``-like accessor over all groups' members, in order."""
        if dtype != self.dtype:
            raise ValueError(f"SharedCast holds {self.dtype}, asked for {dtype}")
        for group in range(len(self.groups)):
            self._refresh(group)
        return self.views.__getitem__

    def version(self) -> tuple[int, ...]:
        return tuple(g.version() for g in self.groups)


class FlatAdam:
    """Steps a ``torch.optim.Adam`` whose parameters live in :class:`FlatParams` groups with
    one fused kernel call per group instead of one per parameter.

    The optimiser's per-parameter state (``step``, ``exp_avg``, ``exp_avg_sq``) is installed
    eagerly as views of flat buffers, so ``optimizer.state_dict()`` keeps torch's layout;
    after ``optimizer.load_state_dict`` call :meth:`adopt_state` to copy it back in.
    The arithmetic is that of ``Adam(fused=True)`` (elementwise, so grouping does not
    change it)."""

    def __init__(self, optimizer: torch.optim.Optimizer, groups: Sequence[FlatParams]):
        self.optimizer, self.groups = optimizer, list(groups)
        params = [p for g in optimizer.param_groups for p in g["params"]]
        owned = {p for grp in self.groups for p in grp.views}
        if len(optimizer.param_groups) != 1 or set(params) != owned:
            raise ValueError("FlatAdam: the optimiser must hold exactly the grouped params")
        self.exp_avg = [torch.zeros_like(g.flat) for g in self.groups]
        self.exp_avg_sq = [torch.zeros_like(g.flat) for g in self.groups]
        # fused Adam keeps one float32 step per parameter; all of them move together
        self.steps = torch.zeros(len(params), dtype=torch.float32, device=self.groups[0].flat.device)
        self._install()

    def _install(self) -> None:
        opt = self.optimizer
        idx = {p: i for i, p in enumerate(opt.param_groups[0]["params"])}
        for grp, m, v in zip(self.groups, self.exp_avg, self.exp_avg_sq, strict=True):
            for p, (off, numel) in grp.views.items():
                opt.state[p] = {"step": self.steps[idx[p]],
                                "exp_avg": m[off:off + numel].view_as(p),
                                "exp_avg_sq": v[off:off + numel].view_as(p)}

    @torch.no_grad()
    def adopt_state(self) -> None:
        """Copy the optimiser's (just loaded) state into the flat buffers and re-install the
        views; parameters without state start fresh, as torch's Adam would."""
        opt = self.optimizer
        params = opt.param_groups[0]["params"]
        loaded = {p: dict(opt.state[p]) for p in params if p in opt.state and opt.state[p]}
        for grp, m, v in zip(self.groups, self.exp_avg, self.exp_avg_sq, strict=True):
            for p, (off, numel) in grp.views.items():
                st = loaded.get(p)
                m[off:off + numel].copy_(st["exp_avg"].reshape(-1) if st else 0.0)
                v[off:off + numel].copy_(st["exp_avg_sq"].reshape(-1) if st else 0.0)
        for i, p in enumerate(params):
            st = loaded.get(p)
            self.steps[i] = float(st["step"]) if st else 0.0
        if len(set(self.steps.tolist())) > 1:
            raise ValueError("FlatAdam: parameters with different step counts")
        opt.state.clear()
        self._install()

    @torch.no_grad()
    def step(self) -> None:
        hp = self.optimizer.param_groups[0]
        beta1, beta2 = hp["betas"]
        self.steps.add_(1)
        torch._fused_adam_([g.flat for g in self.groups], [g.grad for g in self.groups],
                           self.exp_avg, self.exp_avg_sq, [],
                           [self.steps[:1]] * len(self.groups), amsgrad=hp["amsgrad"],
                           lr=hp["lr"], beta1=beta1, beta2=beta2,
                           weight_decay=hp["weight_decay"], eps=hp["eps"],
                           maximize=hp["maximize"], grad_scale=None, found_inf=None)
        # the fused kernel does not bump the version counters that FlatParams.cast relies
        # on to refresh its low-precision copies (bf16 training would use stale weights)
        for g in self.groups:
            torch.autograd.graph.increment_version(g.flat)


def _mlp_layers(prefix_hidden: str, n_hidden: int) -> list[tuple[str, str]]:
    return [(f"{prefix_hidden}.{i}.weight", f"{prefix_hidden}.{i}.bias") for i in range(n_hidden)]


class StackedCritics:
    """Forward and hand-written backward of ``n`` critics stored in one :class:`FlatParams`,
    all evaluated on the same (obs, act) batch with batched matmuls. No autograd: the
    gradients are fp32 and equal to autograd's up to rounding (tested)."""

    def __init__(self, params: FlatParams, n_hidden: int):
        self.p = params
        self.n_hidden = n_hidden
        self.hidden = _mlp_layers("hidden", n_hidden)
        self._first_layer: dict[torch.dtype, tuple[int, torch.Tensor]] = {}

    def first_layer(self, dtype: torch.dtype) -> torch.Tensor:
        """The low-precision first layer of all members as one matrix [n, H, S + A + 1]:
        the observation and action parts side by side with the bias as a last input column
        (the input gets a column of ones). Rebuilt only when the
        weights changed (as :meth:`FlatParams.cast`): one plain ``bmm`` per forward instead
        of a concatenation and a bias-broadcasting ``baddbmm`` (measured ~15% faster on this
        CPU for this layer)."""
        version = self.p.version()
        cached = self._first_layer.get(dtype)
        if cached is not None and cached[0] == version:
            return cached[1]
        st = self.p.cast(dtype)
        w1 = torch.cat([st("obs_in.weight"), st("act_in.weight"),
                        st("obs_in.bias").unsqueeze(2)], dim=2)
        self._first_layer[dtype] = (version, w1)
        return w1

    @staticmethod
    def low_input(obs: torch.Tensor, act: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        """[s, a, 1] in ``dtype``: the first-layer input of a low-precision forward."""
        ones = torch.ones((*obs.shape[:-1], 1), dtype=dtype, device=obs.device)
        return torch.cat([obs.to(dtype), act.to(dtype), ones], dim=-1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor, members: slice = slice(None),
                dtype: torch.dtype = torch.float32):
        """Q [n, B] (fp32) and what the backward passes need: the input [s, a] [B, S + A]
        ([s, a, 1] in a low ``dtype``) and the post-ReLU activations [n, B, H] of every hidden
        layer; ``dtype`` other than fp32 = a no-grad evaluation with weights and inputs cast."""
        if dtype != torch.float32:
            return self.forward_low(self.low_input(obs, act, dtype), members)
        st = self.p.cast(dtype)
        B = obs.shape[0]
        w_obs, w_act = st("obs_in.weight")[members], st("act_in.weight")[members]
        n, width = w_obs.shape[0], w_obs.shape[1]
        obs_act = torch.cat([obs, act], dim=1)
        w1 = torch.cat([w_obs, w_act], dim=2)  # [n, H, S + A]
        b1 = st("obs_in.bias")[members]
        # the narrow first layer of all members as one 2-D product on [s, a]:
        # [B, n * H], viewed as [n, B, H] (strided; the fp32 bmm takes it as is)
        x = torch.addmm(b1.reshape(-1), obs_act, w1.view(n * width, -1).t())
        x = x.relu_().view(B, n, width).transpose(0, 1)
        return self._hidden_and_out([obs_act, x], st, members)

    def forward_low(self, obs_act: torch.Tensor, members: slice = slice(None)):
        """:meth:`forward` in ``obs_act``'s (low) dtype on a prebuilt input from
        :meth:`low_input`: [B, S + A + 1] shared by all members, or [n, B, S + A + 1] one
        per member (the TD3 update's online critics on (s, a) and targets on (s', a'))."""
        dtype = obs_act.dtype
        w1 = self.first_layer(dtype)[members]
        n, B, width = w1.shape[0], obs_act.shape[-2], obs_act.shape[-1]
        # one batched product into a contiguous [n, B, H] (bf16 bmm is ~30% slower on a
        # strided view as in the fp32 path; ~1.5x faster than a loop of addmm); the bias
        # rides in the product (first_layer)
        x = relu_(torch.bmm(obs_act.expand(n, B, width), w1.transpose(1, 2)))
        return self._hidden_and_out([obs_act, x], self.p.cast(dtype), members)

    def _hidden_and_out(self, acts: list[torch.Tensor], st, members: slice):
        x = acts[-1]
        for w_name, b_name in self.hidden:
            x = relu_(torch.baddbmm(st(b_name)[members].unsqueeze(1), x,
                                    st(w_name)[members].transpose(1, 2)))
            acts.append(x)
        w_out, b_out = st("out.weight")[members], st("out.bias")[members]  # [n,1,H], [n,1]
        if x.dtype != torch.float32:  # bf16 matrix-vector products are slow, a one-column bmm is not
            q = torch.baddbmm(b_out.unsqueeze(1), x, w_out.transpose(1, 2)).squeeze(-1)
        else:  # fp32: the other way round
            n, B = x.shape[0], x.shape[1]
            q = torch.empty((n, B), dtype=x.dtype, device=x.device)
            for i in range(n):
                torch.addmv(b_out[i], x[i], w_out[i, 0], out=q[i])
        return q.float(), acts

    def backward_weights(self, dq: torch.Tensor, acts: list[torch.Tensor]) -> None:
        """Write dL/dtheta into the flat (fp32) gradient buffer, given dL/dQ [n, B] (all
        members). With bf16 activations (a ``forward`` in bf16, ``train_precision = "bf16"``)
        the products and bias sums run in bf16 (fp32 accumulation) on the bf16 copy of the
        weights and each gradient is rounded to bf16 once, then written into the fp32 buffer
        (a bias sum asked for in fp32 converts the whole [n, B, H] first: 2x slower)."""
        dtype = acts[-1].dtype
        low = dtype != torch.float32
        st, gr = self.p.cast(dtype), self.p.stacked_grad
        n, B = dq.shape
        torch.sum(dq, 1, keepdim=True, out=gr("out.bias"))  # fp32 dq
        dq = dq.to(dtype)
        x, g_out = acts[-1], gr("out.weight")
        if low:  # bf16 matrix-vector products are slow, a one-row bmm is not
            g_out.copy_(torch.bmm(dq.unsqueeze(1), x))  # [n, 1, H]
        else:
            for i in range(n):
                torch.mv(x[i].t(), dq[i], out=g_out[i, 0])
        dx = dq.unsqueeze(2) * st("out.weight")  # [n, B, H]
        for layer in range(self.n_hidden - 1, -1, -1):
            w_name, b_name = self.hidden[layer]
            dz = relu_backward(dx, acts[layer + 2])
            if low:
                gr(w_name).copy_(torch.bmm(dz.transpose(1, 2), acts[layer + 1]))
                gr(b_name).copy_(dz.sum(1))
            else:
                torch.bmm(dz.transpose(1, 2), acts[layer + 1], out=gr(w_name))
                torch.sum(dz, 1, out=gr(b_name))
            dx = torch.bmm(dz, st(w_name))
        dz = relu_backward(dx, acts[1])
        g_obs, g_act = gr("obs_in.weight"), gr("act_in.weight")
        obs_act, S = acts[0], g_obs.shape[2]
        if low:  # all members in one product on the shared input [s, a, 1], split into the
            # stored parts (the ones column gives the bias gradient)
            g1 = torch.bmm(dz.transpose(1, 2), obs_act.expand(n, B, obs_act.shape[-1]))
            g_obs.copy_(g1[:, :, :S])
            g_act.copy_(g1[:, :, S:-1])
            gr("obs_in.bias").copy_(g1[:, :, -1])
            return
        else:
            for i in range(n):  # [H, S + A] per member, split into the two stored parts
                g1 = torch.mm(dz[i].t(), obs_act)
                g_obs[i].copy_(g1[:, :S])
                g_act[i].copy_(g1[:, S:])
        torch.sum(dz, 1, out=gr("obs_in.bias"))

    def backward_action(self, dq: torch.Tensor, acts: list[torch.Tensor],
                        members: slice = slice(None)) -> torch.Tensor:
        """dL/da [n, B, A] given dL/dQ [n, B] (or [n, 1] to broadcast), no weight gradients."""
        dtype = acts[-1].dtype  # bf16 activations: bf16 products on the bf16 weights
        st = self.p.cast(dtype)
        dx = dq.to(dtype).unsqueeze(2) * st("out.weight")[members]
        for layer in range(self.n_hidden - 1, -1, -1):
            dz = relu_backward(dx, acts[layer + 2])
            dx = torch.bmm(dz, st(self.hidden[layer][0])[members])
        dz = relu_backward(dx, acts[1])
        return torch.bmm(dz, st("act_in.weight")[members]).float()


class FlatActor:
    """Forward and hand-written backward of one :class:`Actor` in a :class:`FlatParams`."""

    def __init__(self, params: FlatParams, n_hidden: int):
        self.p = params
        self.n_hidden = n_hidden
        self.layers = _mlp_layers("hidden", n_hidden) + [("out.weight", "out.bias")]

    def forward(self, obs: torch.Tensor, dtype: torch.dtype = torch.float32):
        """Action (fp32) and the layer inputs; ``dtype`` other than fp32 = a no-grad
        evaluation with weights and inputs in that dtype (tanh in fp32)."""
        st = self.p.cast(dtype)
        x = obs.to(dtype)
        acts = [x]
        for w_name, b_name in self.layers[:-1]:
            x = relu_(torch.addmm(st(b_name)[0], x, st(w_name)[0].t()))
            acts.append(x)
        action = torch.addmm(st("out.bias")[0], x, st("out.weight")[0].t())
        return action.float().tanh_(), acts

    def backward_weights(self, d_action: torch.Tensor, action: torch.Tensor,
                         acts: list[torch.Tensor]) -> None:
        """Write dL/dtheta (fp32 buffer); bf16 ``acts`` = bf16 products, as for the critics."""
        dtype = acts[-1].dtype
        low = dtype != torch.float32
        st, gr = self.p.cast(dtype), self.p.stacked_grad
        dz = torch.ops.aten.tanh_backward(d_action, action).to(dtype)
        for layer in range(len(self.layers) - 1, -1, -1):
            w_name, b_name = self.layers[layer]
            if low:
                gr(w_name)[0].copy_(torch.mm(dz.t(), acts[layer]))
                gr(b_name)[0].copy_(dz.sum(0))
            else:
                torch.mm(dz.t(), acts[layer], out=gr(w_name)[0])
                torch.sum(dz, 0, out=gr(b_name)[0])
            if layer > 0:
                dz = relu_backward(torch.mm(dz, st(w_name)[0]), acts[layer])


class StackedActors:
    """No-grad forward of several actors side by side, each on its own batch, with batched
    products: over a :class:`SharedCast` of the online and the target actor, the TD3 update
    computes pi(s) (for its actor step) and pi'(s') (for its target) in one pass."""

    def __init__(self, params: SharedCast, n_hidden: int):
        self.p = params
        self.layers = _mlp_layers("hidden", n_hidden) + [("out.weight", "out.bias")]

    def forward(self, obs: torch.Tensor, dtype: torch.dtype):
        """obs [n, B, S] -> actions [n, B, A] (fp32, tanh in fp32) and the layer inputs
        [n, B, .] in ``dtype``, as :meth:`FlatActor.forward` per member."""
        st = self.p.cast(dtype)
        x = obs.to(dtype)
        acts = [x]
        for w_name, b_name in self.layers[:-1]:
            x = relu_(torch.baddbmm(st(b_name).unsqueeze(1), x, st(w_name).transpose(1, 2)))
            acts.append(x)
        action = torch.baddbmm(st("out.bias").unsqueeze(1), x, st("out.weight").transpose(1, 2))
        return action.float().tanh_(), acts

    def backward_weights(self, d_action: torch.Tensor, action: torch.Tensor,
                         acts: list[torch.Tensor]) -> None:
        """dL/dtheta of every member into the flat (fp32) gradient buffer, given dL/da
        [n, B, A] and what :meth:`forward` returned (``p`` must be a :class:`FlatParams`
        with gradients); :meth:`FlatActor.backward_weights` with batched products."""
        dtype = acts[-1].dtype
        st, gr = self.p.cast(dtype), self.p.stacked_grad
        dz = torch.ops.aten.tanh_backward(d_action, action).to(dtype)
        for layer in range(len(self.layers) - 1, -1, -1):
            w_name, b_name = self.layers[layer]
            gr(w_name).copy_(torch.bmm(dz.transpose(1, 2), acts[layer]))
            gr(b_name).copy_(dz.sum(1))
            if layer > 0:
                dz = relu_backward(torch.bmm(dz, st(w_name)), acts[layer])
