"""A policy file's networks evaluated so that every row of a batch is computed by the same
floating-point operations, in the same order, whatever the batch size.

PyTorch's CPU products round differently for one row (a matrix-vector kernel) and for many
(a blocked matrix-matrix kernel): ~1e-5 in the actions, enough to move a landing after a few
hundred steps. An evaluation that flies 100 cases at once must give each case the actions it
would get alone, so here each layer is an explicit multiply-and-add over the inputs in index
order, in float64, one row at a time (the compiled loop vectorises across a row's outputs,
which never changes any one output's order of operations). Normalisation, activations, the
SD3 selection and the action scaling are elementwise. Float64 keeps the result within ~1e-6
of the float32 networks (tested).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

IDENTITY, RELU, TANH = 0, 1, 2


@njit(cache=True)
def _dense(x: np.ndarray, weight_t: np.ndarray, bias: np.ndarray, activation: int) -> np.ndarray:
    """``activation(x @ weight_t + bias)`` row by row: output j of row i is
    ``((x[i, 0] w[0, j] + x[i, 1] w[1, j]) + ...) + bias[j]``, summed in index order."""
    n, n_in = x.shape
    n_out = weight_t.shape[1]
    y = np.zeros((n, n_out))
    for i in range(n):
        acc = np.zeros(n_out)
        for k in range(n_in):
            xk = x[i, k]
            for j in range(n_out):
                acc[j] += xk * weight_t[k, j]
        for j in range(n_out):
            v = acc[j] + bias[j]
            if activation == RELU:
                v = v if v > 0.0 else 0.0
            elif activation == TANH:
                v = np.tanh(v)
            y[i, j] = v
    return y


def _f64(t: Any) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float64)


class _Normaliser:
    """``clip((x - mean) / sqrt(var + eps), -clip, clip)`` of a RunningMeanStd; an input that
    never varied (``var < constant_var``) is held at its mean, as the module does."""

    def __init__(self, module: Any):
        self.mean = _f64(module.mean)
        var = _f64(module.var)
        self.std = np.where(var < module.constant_var, np.inf, np.sqrt(var + float(module.epsilon)))
        self.clip = float(module.clip)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.clip((x - self.mean) / self.std, -self.clip, self.clip)


class _MLP:
    """Dense layers with their activations, optionally behind a normaliser."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray, int]], normaliser: Any = None):
        self.layers, self.normaliser = layers, normaliser

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.normaliser is not None:
            x = self.normaliser(x)
        for weight_t, bias, activation in self.layers:
            x = _dense(x, weight_t, bias, activation)
        return x


def _layer(linear: Any, activation: int) -> tuple[np.ndarray, np.ndarray, int]:
    bias = np.zeros(linear.out_features) if linear.bias is None else _f64(linear.bias)
    return np.ascontiguousarray(_f64(linear.weight).T), bias, activation


def _actor(net: Any) -> _MLP:
    """An off-policy :class:`~rocketland.agents.networks.Actor`: ReLU hidden layers, tanh out."""
    layers = [_layer(layer, RELU) for layer in net.hidden] + [_layer(net.out, TANH)]
    return _MLP(layers, None if net.obs_norm is None else _Normaliser(net.obs_norm))


def _ppo_actor(net: Any) -> _MLP:
    """A :class:`~rocketland.agents.ppo.PPOActor`: normaliser, tanh MLP (clipped by the caller)."""
    import torch

    linears = [m for m in net.mean if isinstance(m, torch.nn.Linear)]
    activations = [m for m in net.mean if not isinstance(m, torch.nn.Linear)]
    if not all(isinstance(m, torch.nn.Tanh) for m in activations) or len(activations) != len(linears) - 1:
        raise TypeError("PPO actor: expected Linear layers with Tanh between them")
    layers = [_layer(lin, TANH if i < len(linears) - 1 else IDENTITY) for i, lin in enumerate(linears)]
    return _MLP(layers, _Normaliser(net.obs_norm))


class _Critic:
    """A :class:`~rocketland.agents.networks.Critic`: Q(s, a) with the first layer's two parts
    as one layer on ``[s, a]``."""

    def __init__(self, net: Any):
        weight = np.concatenate([_f64(net.obs_in.weight), _f64(net.act_in.weight)], axis=1)
        first = (np.ascontiguousarray(weight.T), _f64(net.obs_in.bias), RELU)
        self.mlp = _MLP([first, *[_layer(layer, RELU) for layer in net.hidden], _layer(net.out, IDENTITY)])
        self.normaliser = None if net.obs_norm is None else _Normaliser(net.obs_norm)

    def __call__(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        if self.normaliser is not None:
            obs = self.normaliser(obs)
        return self.mlp(np.ascontiguousarray(np.concatenate([obs, act], axis=1)))[:, 0]


class BatchInvariantPolicy:
    """``policy(obs[N, obs_dim]) -> actions[N, act_dim]`` (float32, env units) of a
    :class:`~rocketland.agents.policy.LoadedPolicy`, with row i of any batch equal bit for
    bit to the one-row call on ``obs[i:i + 1]``. Raises ``TypeError`` for a policy whose
    networks are not the package's MLPs."""

    def __init__(self, policy: Any):
        from rocketland.agents.networks import Actor, Critic
        from rocketland.agents.ppo import PPOActor

        nets = getattr(policy, "nets", None)
        algo = getattr(policy, "algo", None)
        if not isinstance(nets, dict):
            raise TypeError(f"not a policy file's networks: {type(policy).__name__}")
        self.policy, self.algo = policy, algo
        self.obs_dim = int(policy.obs_dim)
        self.low = np.asarray(policy.low, dtype=np.float32)
        self.high = np.asarray(policy.high, dtype=np.float32)
        if algo == "ppo" and isinstance(nets.get("actor"), PPOActor):
            self.actors, self.critics = [_ppo_actor(nets["actor"])], []
        elif algo == "sd3" and all(isinstance(nets.get(k), Actor) for k in ("actor1", "actor2")) \
                and all(isinstance(nets.get(k), Critic) for k in ("critic1", "critic2")):
            self.actors = [_actor(nets["actor1"]), _actor(nets["actor2"])]
            self.critics = [_Critic(nets["critic1"]), _Critic(nets["critic2"])]
        elif algo in ("ddpg", "td3") and isinstance(nets.get("actor"), Actor):
            self.actors, self.critics = [_actor(nets["actor"])], []
        else:
            raise TypeError(f"no batch-invariant form for a {algo!r} policy of {sorted(nets)}")

    def normalized(self, obs: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1], float64."""
        x = np.ascontiguousarray(np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim), dtype=np.float64)
        if self.algo == "ppo":
            return np.clip(self.actors[0](x), -1.0, 1.0)
        a1 = self.actors[0](x)
        # read at each call: the rule is the policy's, which a caller may switch
        if self.algo != "sd3" or getattr(self.policy, "action_selection", "first_actor") == "first_actor":
            return a1
        a2 = self.actors[1](x)
        q1, q2 = self.critics[0](x, a1), self.critics[1](x, a2)
        return np.where((q1 >= q2)[:, None], a1, a2)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        # the env-unit scaling of LoadedPolicy, elementwise in float32
        a = self.normalized(obs).astype(np.float32)
        return (self.low + (a + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)


__all__ = ["BatchInvariantPolicy"]
