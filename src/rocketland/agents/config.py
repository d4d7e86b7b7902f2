"""Typed, validated hyperparameters of the agents: :class:`AgentConfig` (DDPG, TD3, SD3) and
:class:`PPOConfig`, with the paper's presets.

Every hyperparameter is a dataclass field whose metadata carries the allowed range and a
one-line reason for its default (:mod:`rocketland.fields`; rendered into ``docs/agents.md``
and used in error messages). The run and file-level settings live with the
training layer (:mod:`rocketland.config`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rocketland.fields import Retired, apply_values, setting, validate

_f = setting  # short: it declares every field below

OFF_POLICY_ALGOS = ("ddpg", "td3", "sd3")
ALGOS = (*OFF_POLICY_ALGOS, "ppo")
SD3_ACTION_SELECTIONS = ("higher_critic", "first_actor")
PRESETS = ("paper", "sb3")


# AgentConfig settings of earlier versions, still read from old config files, checkpoints and
# the training records of policy files (rocketland.fields.Retired)
RETIRED_AGENT_SETTINGS = {
    "fused_update": Retired("the hand-written update was removed; every update uses autograd",
                            keeps=(False,), ignores=(True,)),
    "batched_pair_targets": Retired("SD3 always computes both pairs' targets together", keeps=(True,)),
    "train_precision": Retired("replaced by agent.precision", becomes="precision"),
    "target_precision": Retired("replaced by agent.precision", ignores=("auto", "bf16", "fp32")),
    "max_grad_norm": Retired("none of DDPG, TD3 and SD3 clips gradients; no recipe did", keeps=(0.0,)),
}
# PPOConfig settings of earlier versions, likewise
RETIRED_PPO_SETTINGS = {
    "clip_vloss": Retired("the value loss is not clipped (Andrychowicz et al. 2021 found clipping no "
                          "help); no recipe clipped it", keeps=(False,)),
    "target_kl": Retired("the target of the removed 'kl' learning-rate schedule, which no recipe used",
                         keeps=(0.02,)),
}


@dataclass
class AgentConfig:
    """Hyperparameters of DDPG / TD3 / SD3. Defaults = the paper's Table 3 where it gives a value."""

    section: ClassVar[str] = "agent"
    retired: ClassVar[dict[str, Retired]] = RETIRED_AGENT_SETTINGS

    algo: str = _f("sd3", "the paper's method", choices=ALGOS)
    # --- paper Table 3 -------------------------------------------------------------------
    buffer_size: int = _f(1_000_000, "paper Table 3", lo=1, hi=100_000_000, paper=True)
    gamma: float = _f(0.99, "paper Table 3", lo=0.0, hi=1.0, paper=True)
    actor_lr: float = _f(5e-5, "paper Table 3", lo=1e-8, hi=1.0, paper=True)
    critic_lr: float = _f(5e-5, "paper Table 3", lo=1e-8, hi=1.0, paper=True)
    target_noise: float = _f(
        0.05, "paper Table 3 (sigma-bar, target policy smoothing std, in action units)",
        lo=0.0, hi=10.0, paper=True)
    target_noise_clip: float = _f(
        0.05, "paper Table 3 (c, the smoothing noise is clipped to +-c)", lo=0.0, hi=10.0,
        paper=True)
    # --- not given by the paper ----------------------------------------------------------
    batch_size: int = _f(256, "SB3/CleanRL TD3 default; fills the bf16 matmul tiles",
                         lo=1, hi=65_536)
    hidden_sizes: tuple[int, ...] = _f(
        (256, 256), "Fujimoto et al. / SB3 TD3 width, enough for a 15-number observation",
        lo=1, hi=4096)
    actor_hidden_sizes: tuple[int, ...] = _f(
        (), "widths of the actors' hidden layers; empty = hidden_sizes; when set, "
        "hidden_sizes apply to the critics only. A cloned actor fits its labels better wider (109k labels, "
        "30k cosine steps: held-out fit error 0.097 at 2x128, 0.078 at 2x256, 0.059 at 3x256) "
        "while the critics, SD3's cost, stay narrow",
        lo=1, hi=4096)
    tau: float = _f(0.005, "Polyak rate of TD3, SD3 and SB3", lo=0.0, hi=1.0)
    exploration_noise: float = _f(
        0.1, "Gaussian action noise std of TD3/SD3 (10% of the [-1, 1] range); with "
        "exploration_noise_max > 0, the lowest std an env may draw", lo=0.0, hi=10.0)
    exploration_noise_max: float = _f(
        0.0, "0 = off: every env explores with exploration_noise. > 0: FastTD3's mixed noise "
        "(Seo et al. 2025): each env draws its own std uniformly in [exploration_noise, "
        "exploration_noise_max] at each episode start, so one batch holds near-greedy "
        "episodes beside widely exploring ones; FastTD3 draws in [0.001, 0.4]",
        lo=0.0, hi=10.0)
    learning_starts: int = _f(
        10_000, "uniform-random warm-up steps before learning, as in TD3/SD3 code",
        lo=0, hi=100_000_000)
    updates_per_step: float = _f(
        1.0, "gradient updates per environment step (a vector step of N envs gets N times "
        "that); fractions such as 0.25 spread updates evenly over env steps",
        lo=0.001, hi=1000.0)
    n_step: int = _f(
        1, "rewards summed into each stored transition before the critic bootstraps (n-step "
        "returns, Sutton & Barto 7.1; Rainbow, FastTD3); 1 = the one-step TD target of TD3 "
        "and SD3. A rocket episode is ~250 steps of 0.1 s, so with gamma 0.995 a one-step "
        "target carries the touchdown's reward back one step per update round", lo=1, hi=1000)
    policy_delay: int = _f(
        2, "TD3 only: actor and targets updated every 2nd critic update (Fujimoto et al.); "
        "DDPG and SD3 always use 1", lo=1, hi=100)
    beta: float = _f(
        0.05, "SD3 softmax inverse temperature; authors used 0.001-500 by reward scale, 0.05 "
        "for BipedalWalker/Hopper/Humanoid", lo=0.0, hi=math.inf)
    num_noise_samples: int = _f(50, "SD3 K, the authors' default", lo=1, hi=10_000)
    action_selection: str = _f(
        "higher_critic", "SD3: how the deterministic policy (and the noisy behaviour policy in "
        "training) picks its action: 'higher_critic' = the authors' rule, each actor proposes and "
        "the proposal its own critic values higher is kept, per state; 'first_actor' = actor 1 "
        "alone (both pairs still train as SD3). Measured (the same cloned pair, 100 "
        "cases x 2 seeds): 'higher_critic' 182/200 C1, 'first_actor' 196/200: switching actors "
        "state by state flies a mixture neither actor was taught on (DAgger flies actor 1)",
        choices=SD3_ACTION_SELECTIONS)
    importance_sampling: bool = _f(
        False, "SD3: divide softmax weights by the noise density; authors' default is off")
    precision: str = _f(
        "auto", "arithmetic of every forward pass in the updates (torch.autocast; fp32 master "
        "weights, losses and Adam either way): 'auto' = bf16 where it pays, checked at run time "
        "(a CUDA GPU with bf16, or a CPU with AMX-bf16), else fp32; 'fp32'; 'bf16' forces it "
        "(slower than fp32 on a CPU without AMX). Replaces train_precision/target_precision",
        choices=("auto", "fp32", "bf16"))
    obs_normalization: bool = _f(
        False, "running mean/std standardisation of observations (FastTD3; the RunningMeanStd of "
        "PPO), updated on every vector step's observations, saved in checkpoints and baked into "
        "the policy file's networks; off = the networks see the env's observations as they are "
        "(the shipped recipes)")

    num_atoms: int = _f(
        1, "1 = a scalar critic (DDPG, TD3, SD3 as published); > 1 = a distributional critic "
        "(C51, Bellemare et al. 2017) over that many atoms evenly on [v_min, v_max], as FastTD3 "
        "uses (101 atoms): it learns the return's distribution with a cross-entropy loss, and "
        "acts and trains the actor on its mean. DDPG and TD3 only (SD3's softmax target is over "
        "scalar values)", lo=1, hi=10_001)
    v_min: float = _f(-100.0, "lowest atom of a distributional critic, in scaled reward units "
                      "(reward_scale applied): below the lowest return expected", lo=-1e9, hi=1e9)
    v_max: float = _f(100.0, "highest atom of a distributional critic, in scaled reward units: "
                      "above the highest return expected", lo=-1e9, hi=1e9)

    reward_scale: float = _f(
        1.0, "rewards x this before the critics see them (PPOConfig.reward_scale; FastTD3 "
        "scales rewards too): the landing task's returns of several hundred become tens, "
        "the size of targets a critic at Adam's step sizes fits. SD3's beta acts on the "
        "scaled values. 1 = the rewards as the env gives them (the paper)", lo=1e-6, hi=1e6)

    @property
    def actor_widths(self) -> tuple[int, ...]:
        """The actors' hidden widths (``actor_hidden_sizes``, else ``hidden_sizes``)."""
        return tuple(self.actor_hidden_sizes or self.hidden_sizes)


@dataclass
class PPOConfig:
    """Hyperparameters of PPO (``algo = "ppo"``; rocketland.agents.ppo). Defaults follow
    CleanRL's ppo_continuous_action.py where the task does not ask otherwise; the reasons
    name the measurement where one was made (docs/results.md)."""

    section: ClassVar[str] = "agent"
    retired: ClassVar[dict[str, Retired]] = RETIRED_PPO_SETTINGS

    algo: str = _f("ppo", "the on-policy reference", choices=("ppo",))
    hidden_sizes: tuple[int, ...] = _f(
        (64, 64), "CleanRL's 2x64 tanh actor and critic: at 32k-sample rollouts the update "
        "costs about as much as the rollout", lo=1, hi=4096)
    num_steps: int = _f(32, "env steps per env per rollout; x num_envs = the batch (1024 x 32 = "
                        "32,768)", lo=1, hi=100_000)
    gamma: float = _f(0.995, "horizon ~200 steps = 20 s of a ~25 s descent; 0.99 (10 s) drifts "
                      "out of bounds before the landing's value reaches the start", lo=0.0, hi=1.0)
    gae_lambda: float = _f(0.95, "CleanRL / Schulman et al. 2016", lo=0.0, hi=1.0)
    learning_rate: float = _f(3e-4, "CleanRL (Adam, eps 1e-5)", lo=1e-8, hi=1.0)
    lr_schedule: str = _f("linear", "'linear' = decay to lr_final_fraction over total_steps "
                          "(CleanRL's anneal_lr); 'constant'", choices=("linear", "constant"))
    lr_final_fraction: float = _f(0.05, "linear schedule ends at this fraction of learning_rate "
                                  "(not 0: the last rollouts still learn)", lo=0.0, hi=1.0)
    update_epochs: int = _f(4, "passes over each rollout (CleanRL 10 at 2k samples; 32k samples "
                            "need fewer)", lo=1, hi=100)
    num_minibatches: int = _f(4, "minibatches per epoch: 8,192 samples each at the defaults",
                              lo=1, hi=100_000)
    clip_coef: float = _f(0.2, "CleanRL / PPO paper", lo=0.0, hi=10.0)
    vf_coef: float = _f(0.5, "CleanRL", lo=0.0, hi=100.0)
    ent_coef: float = _f(0.0, "CleanRL's continuous-action default", lo=0.0, hi=10.0)
    max_grad_norm: float = _f(0.5, "CleanRL", lo=0.0, hi=1e9)
    log_std_init: float = _f(-0.5, "initial action std 0.61 of the [-1, 1] range", lo=-20.0, hi=2.0)
    log_std_min: float = _f(
        -2.3, "std floor 0.1: without it the std collapses to ~0.04 before the last 100 m are "
        "learned and learning stops", lo=-20.0, hi=2.0)
    log_std_min_decay: float = _f(
        0.0, "the std floor falls linearly by this (in log units) over total_steps, from "
        "log_std_min: a floor keeps exploring while the landing is learned, a lower one at the "
        "end lets the last metres be learned precisely; 0 = a constant floor", lo=0.0, hi=20.0)
    reward_scale: float = _f(0.1, "rewards x this before the critic sees them: returns of "
                             "several hundred scaled to tens", lo=1e-6, hi=1e6)

    @property
    def actor_widths(self) -> tuple[int, ...]:
        return tuple(self.hidden_sizes)


# ---------------------------------------------------------------------------------------
# presets

def preset(name: str, algo: str = "sd3") -> AgentConfig:
    """``paper``: Table 3 values, rest as documented defaults. ``sb3``: Stable-Baselines3's TD3
    defaults (lr 1e-3, target noise 0.2 clipped at 0.5, 100 warm-up steps), handy for
    small benchmark tasks such as Pendulum."""
    if name not in PRESETS:
        raise ValueError(f"preset: unknown preset {name!r}; allowed: {', '.join(PRESETS)}")
    cfg = AgentConfig(algo=algo)
    if name == "sb3":
        cfg = dataclasses.replace(cfg, actor_lr=1e-3, critic_lr=1e-3, target_noise=0.2,
                                  target_noise_clip=0.5, learning_starts=100)
    validate(cfg)
    return cfg


# ---------------------------------------------------------------------------------------
# an [agent] table

def agent_config(values: dict[str, Any], algo: str | None = None,
                 preset_name: str | None = None) -> AgentConfig | PPOConfig:
    """The validated agent config of an ``[agent]`` table; ``algo`` (from the command line)
    overrides ``values["algo"]``; ``preset_name`` starts DDPG/TD3/SD3 from a preset."""
    values = dict(values)
    algo = algo or values.get("algo", "sd3")
    if algo not in ALGOS:
        raise ValueError(f"agent.algo = {algo!r} is not allowed; must be one of {ALGOS}")
    if algo == "ppo":
        if preset_name is not None:
            raise ValueError("preset: presets are for ddpg/td3/sd3; PPO's defaults are PPOConfig's")
        agent = apply_values("agent", PPOConfig(), values)
    else:
        agent = preset(preset_name or "paper", algo)
        apply_values("agent", agent, values)
    agent.algo = algo
    validate(agent)
    if algo != "ppo":
        check_settings_agree(agent)
    return agent


def check_settings_agree(cfg: AgentConfig) -> None:
    """The DDPG/TD3/SD3 settings that depend on each other (each alone is checked by its
    field): a ValueError naming them where they do not fit together. Called by
    :func:`agent_config` and by every off-policy agent, however its config was made."""
    if cfg.num_atoms > 1:
        if cfg.algo == "sd3":
            raise ValueError("agent.num_atoms > 1 (a distributional critic) is for ddpg and td3; "
                             "SD3's softmax target needs scalar values (num_atoms = 1)")
        if not cfg.v_min < cfg.v_max:
            raise ValueError(f"agent.v_min = {cfg.v_min} must be below agent.v_max = {cfg.v_max}")
    if 0.0 < cfg.exploration_noise_max < cfg.exploration_noise:
        raise ValueError(f"agent.exploration_noise_max = {cfg.exploration_noise_max} must be 0 (off) "
                         f"or at least agent.exploration_noise = {cfg.exploration_noise}")


__all__ = ["ALGOS", "OFF_POLICY_ALGOS", "PRESETS", "RETIRED_AGENT_SETTINGS", "RETIRED_PPO_SETTINGS",
           "SD3_ACTION_SELECTIONS",
           "AgentConfig", "PPOConfig", "agent_config", "check_settings_agree", "preset"]
