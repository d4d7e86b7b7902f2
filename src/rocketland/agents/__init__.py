"""DDPG, TD3 and SD3 over one off-policy core, and PPO (see docs/agents.md).

Typical use::

    from rocketland.agents import load_policy
    policy = load_policy("runs/sd3-seed0")   # or .../policy.json
    actions = policy(obs)                     # obs [N, obs_dim] -> actions [N, act_dim]

The names below are imported on first use (PEP 562), so reading an agent's configuration
(``rocketland.agents.config``: the CLI's parser, ``rocketland.config``) does not import torch.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_WHERE = {
    "ReplayBuffer": "buffer",
    "AgentConfig": "config", "PPOConfig": "config", "agent_config": "config", "preset": "config",
    "OffPolicyAgent": "core", "SD3Agent": "core", "TD3Agent": "core", "make_agent": "core",
    "LoadedPolicy": "policy", "load_policy": "policy", "save_policy": "policy",
    "softmax_operator": "softmax",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'rocketland.agents' has no attribute {name!r}")
    value = getattr(import_module(f"rocketland.agents.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
