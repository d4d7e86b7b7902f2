"""DDPG, TD3 and SD3 over one off-policy core, and PPO (see docs/agents.md).

Typical use::

    from rocketland.agents import load_policy
    policy = load_policy("runs/sd3-seed0")   # or .../policy.json
    actions = policy(obs)                     # obs [N, obs_dim] -> actions [N, act_dim]
"""

from rocketland.agents.buffer import ReplayBuffer
from rocketland.agents.config import AgentConfig, PPOConfig, agent_config, preset
from rocketland.agents.core import OffPolicyAgent, SD3Agent, TD3Agent, make_agent
from rocketland.agents.policy import LoadedPolicy, load_policy, save_policy
from rocketland.agents.softmax import softmax_operator

__all__ = [
    "AgentConfig",
    "LoadedPolicy",
    "OffPolicyAgent",
    "PPOConfig",
    "ReplayBuffer",
    "SD3Agent",
    "TD3Agent",
    "agent_config",
    "load_policy",
    "make_agent",
    "preset",
    "save_policy",
    "softmax_operator",
]
