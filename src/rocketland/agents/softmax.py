"""The Boltzmann softmax operator of SD3 (Pan, Cai, Huang, NeurIPS 2020, Eq. 4 / Alg. 1).

    softmax_beta(Q) = sum_k w_k Q_k / sum_k w_k,   w_k = exp(beta * Q_k) [/ p(eps_k)]

over the K sampled actions of one next-state. beta -> inf gives the max, beta -> 0 the mean.
With importance sampling the weights are divided by the Gaussian density of the (unclipped)
noise that produced each sample, turning the sample average into an estimate of the integral
over actions rather than over the noise distribution.
"""

from __future__ import annotations

import math

import torch


def gaussian_log_density(noise: torch.Tensor, std: float) -> torch.Tensor:
    """log N(noise; 0, std^2 I), summed over the last (action) dimension."""
    if std <= 0:
        raise ValueError("importance sampling needs target_noise > 0")
    per_dim = -0.5 * (noise / std) ** 2 - math.log(std * math.sqrt(2.0 * math.pi))
    return per_dim.sum(-1)


def softmax_operator(q: torch.Tensor, beta: float,
                     noise_log_density: torch.Tensor | None = None) -> torch.Tensor:
    """Softmax-weighted value over the last dimension of ``q`` ([..., K] -> [...]).

    Computed in log space with the max subtracted before ``exp``, so large ``beta * Q`` (e.g.
    beta = 500 and Q = 1e4) never overflows; dividing by the density is subtracting its log.
    """
    if math.isinf(beta):
        return q.amax(-1)
    logits = beta * (q - q.amax(-1, keepdim=True))
    if noise_log_density is not None:
        logits = logits - noise_log_density
    logits = logits - logits.amax(-1, keepdim=True)
    weights = torch.exp(logits)
    return (weights * q).sum(-1) / weights.sum(-1)
