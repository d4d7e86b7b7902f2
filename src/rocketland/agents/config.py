"""Typed, validated configuration for the agents and the training run.

Every hyperparameter is a dataclass field whose metadata carries the allowed range and a
one-line reason for its default (rendered into ``docs/agents.md`` and used in error messages).
Configs come from TOML files with up to three tables::

    preset = "paper"            # optional: start from a named preset
    [agent]                      # AgentConfig fields
    beta = 0.05
    [run]                        # RunConfig fields
    total_steps = 2_000_000
    [imitation]                  # ImitationConfig fields (a teacher before and during RL)
    teacher = "gfold"
    [env_kwargs]                 # passed verbatim to the environment constructor
    observation = "extended"

An unknown key or an out-of-range value raises ValueError naming the field and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

OFF_POLICY_ALGOS = ("ddpg", "td3", "sd3")
ALGOS = (*OFF_POLICY_ALGOS, "ppo")
SD3_ACTION_SELECTIONS = ("higher_critic", "first_actor")
PRESETS = ("paper", "sb3")


# AgentConfig keys of earlier versions, still read from old config files, checkpoints and the
# training records of policy files: key -> what became of it
LEGACY_AGENT_KEYS = {
    "fused_update": "the hand-written update was removed; every update uses autograd",
    "batched_pair_targets": "SD3 always computes both pairs' targets together",
    "train_precision": "replaced by agent.precision",
    "target_precision": "replaced by agent.precision",
}


def _upgrade_agent_values(values: dict[str, Any]) -> dict[str, Any]:
    """Drop the keys of :data:`LEGACY_AGENT_KEYS` with a DeprecationWarning; an old
    ``train_precision`` becomes ``precision`` unless that is given too. ``batched_pair_targets
    = false`` (the authors' sequential order, removed) is refused."""
    values = dict(values)
    found = [key for key in LEGACY_AGENT_KEYS if key in values]
    if not found:
        return values
    if values.get("batched_pair_targets") is False:
        raise ValueError("agent.batched_pair_targets = false is no longer supported: SD3 computes "
                         "both pairs' targets together; drop the key")
    precision = values.get("train_precision")
    for key in found:
        values.pop(key)
    if "precision" not in values and precision is not None:
        values["precision"] = precision
    warnings.warn("agent." + ", agent.".join(found) + ": ignored ("
                  + "; ".join(f"{k}: {LEGACY_AGENT_KEYS[k]}" for k in found) + ")",
                  DeprecationWarning, stacklevel=3)
    return values


def _f(default: Any, reason: str, *, lo: float | None = None, hi: float | None = None,
       choices: tuple | None = None, paper: bool = False) -> Any:
    """A field with its validation range and the reason for its default."""
    meta = {"reason": reason, "lo": lo, "hi": hi, "choices": choices, "paper": paper}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class AgentConfig:
    """Hyperparameters of DDPG / TD3 / SD3. Defaults = the paper's Table 3 where it gives a value."""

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
        "hidden_sizes apply to the critics only. A cloned actor fits the teacher better wider (109k labels, "
        "30k cosine steps: held-out fit error 0.097 at 2x128, 0.078 at 2x256, 0.059 at 3x256) "
        "while the critics, SD3's cost, stay narrow",
        lo=1, hi=4096)
    tau: float = _f(0.005, "Polyak rate of TD3, SD3 and SB3", lo=0.0, hi=1.0)
    exploration_noise: float = _f(
        0.1, "Gaussian action noise std of TD3/SD3 (10% of the [-1, 1] range)", lo=0.0, hi=10.0)
    learning_starts: int = _f(
        10_000, "uniform-random warm-up steps before learning, as in TD3/SD3 code",
        lo=0, hi=100_000_000)
    updates_per_step: float = _f(
        1.0, "gradient updates per environment step (a vector step of N envs gets N times "
        "that); fractions such as 0.25 spread updates evenly over env steps",
        lo=0.001, hi=1000.0)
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
    max_grad_norm: float = _f(
        0.0, "gradient-norm clipping, 0 = off (none of DDPG/TD3/SD3 clip)", lo=0.0, hi=1e9)

    @property
    def actor_widths(self) -> tuple[int, ...]:
        """The actors' hidden widths (``actor_hidden_sizes``, else ``hidden_sizes``)."""
        return tuple(self.actor_hidden_sizes or self.hidden_sizes)


@dataclass
class RunConfig:
    """How a training run is driven: environment, length, logging, evaluation, checkpoints."""

    env_id: str = _f("rocketland/RocketLanding-v0", "the task of this project")
    seed: int = _f(0, "explicit seed: every random number of a run derives from it",
                   lo=0, hi=2**31 - 1)
    total_steps: int = _f(3_000_000, "about 10k rocket episodes, the paper trains ~7000",
                          lo=1, hi=10**12)
    num_envs: int = _f(1, "one env like the paper; more envs collect faster per update",
                       lo=1, hi=65_536)
    device: str = _f("auto", "'auto' = cuda when a GPU is present, else cpu",
                     choices=("auto", "cpu", "cuda"))
    num_threads: int = _f(
        0, "torch CPU threads; 0 = the cores not already busy at start (kept on resume); set "
        "it for bit-identical runs across differently loaded machines", lo=0, hi=1024)
    physics_threads: int = _f(
        1, "Numba threads of the batched physics kernel (0 = Numba's default, every core). 1: "
        "with the learner's torch thread beside it, the threaded kernel made a PPO run on 2 cores "
        "~30% slower alone and ~5x slower with a second run beside it (docs/results.md); rockets "
        "are independent, so the thread count never changes a result", lo=0, hi=1024)
    eval_every: int = _f(50_000, "env steps between deterministic evaluations", lo=0,
                         hi=10**12)
    eval_episodes: int = _f(10, "fixed seeded evaluation cases", lo=1, hi=10_000)
    eval_seed: int = _f(1_000_000, "seed of the first evaluation case (case i uses +i)",
                        lo=0, hi=2**31 - 1)
    checkpoint_every: int = _f(100_000, "env steps between checkpoints (0 = only at the end)",
                               lo=0, hi=10**12)
    log_every: int = _f(1_000, "env steps between loss/SPS log rows", lo=1, hi=10**12)
    deterministic_torch: bool = _f(True, "torch.use_deterministic_algorithms: same seed, "
                                   "same machine, same result")
    init_policy: str = _f("", "policy file (.json) whose networks start the run instead of a "
                          "random init (a warm start: replay buffer and optimiser start empty; "
                          "its training record is kept); '' = from scratch")


@dataclass
class PPOConfig:
    """Hyperparameters of PPO (``algo = "ppo"``; rocketland.agents.ppo). Defaults follow
    CleanRL's ppo_continuous_action.py where the task does not ask otherwise; the reasons
    name the measurement where one was made (docs/results.md)."""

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
                          "(CleanRL's anneal_lr); 'kl' = divide by 1.5 when the epoch-mean KL "
                          "exceeds 2 target_kl, multiply when below half; 'constant'",
                          choices=("linear", "kl", "constant"))
    lr_final_fraction: float = _f(0.05, "linear schedule ends at this fraction of learning_rate "
                                  "(not 0: the last rollouts still learn)", lo=0.0, hi=1.0)
    target_kl: float = _f(0.02, "the 'kl' schedule's target", lo=1e-6, hi=10.0)
    update_epochs: int = _f(4, "passes over each rollout (CleanRL 10 at 2k samples; 32k samples "
                            "need fewer)", lo=1, hi=100)
    num_minibatches: int = _f(4, "minibatches per epoch: 8,192 samples each at the defaults",
                              lo=1, hi=100_000)
    clip_coef: float = _f(0.2, "CleanRL / PPO paper", lo=0.0, hi=10.0)
    clip_vloss: bool = _f(False, "CleanRL clips the value update to +-clip_coef; off: "
                          "Andrychowicz et al. 2021 found it no help, and with returns of tens it "
                          "holds the critic back")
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


TEACHERS = ("", "gfold")


@dataclass
class ImitationConfig:
    """Learning from a teacher before and during RL (off by default: the paper learns alone).

    With ``teacher = "gfold"`` the run starts by imitating the guidance baseline
    (:mod:`rocketland.imitation`): the teacher flies ``teacher_episodes`` landings, then
    ``dagger_rounds`` rounds of DAgger (Ross et al. 2011) let the learner fly while the teacher
    labels every state it visits; all actors are fitted to the labels by least squares. Every
    transition flown goes into the replay buffer, and during RL the actor loss keeps a
    behaviour-cloning term on the labelled states (TD3+BC, Fujimoto & Gu 2021).
    """

    teacher: str = _f("", "'' = no teacher (pure RL, as the paper); 'gfold' = the guidance "
                      "baseline of rocketland.guidance", choices=TEACHERS)
    teacher_touchdown_speed: float = _f(
        1.0, "vertical speed (m/s) the teacher aims for at touchdown, the controller's default; "
        "measured (100 cases): a clone of the 1.0 m/s teacher landed 76 % under C1, "
        "one of a 0.5 m/s teacher 26 % (more of its touchdowns above C1's 2 m/s)",
        lo=0.1, hi=2.0)
    teacher_thrust_reserve: float = _f(
        0.05, "the teacher's planner plans with Tmax (1 - reserve), the controller's default "
        "0.05 (guidance ControllerSettings.thrust_reserve); a larger reserve starts the final "
        "burn earlier, leaving a learner that ignites late the margin to brake (the crashes of "
        "an SD3 clone of the 0.05 teacher all start that burn too low)", lo=0.0, hi=0.5)
    teacher_episodes: int = _f(60, "landings flown by the teacher first (~1.6 s each on one "
                               "core; 60 give ~15k labelled steps)", lo=1, hi=100_000)
    dagger_rounds: int = _f(6, "rounds in which the learner flies and the teacher labels; "
                            "measured (8 rounds; the shipped recipes use 12): the learner's own "
                            "landings met C1 in 0-8 % of rounds 1-2 and 65-88 % from round 5 on",
                            lo=0, hi=1000)
    dagger_episodes: int = _f(40, "landings flown by the learner per DAgger round", lo=1,
                              hi=100_000)
    flight_action_noise: float = _f(
        0.0, "std of Gaussian noise added to the executed action (in [-1, 1] units) of every "
        "labelled flight, the teacher's and the learner's (DART, Laskey et al. 2017): the teacher "
        "then also labels the way back from errors of about the learner's size; 0 = none",
        lo=0.0, hi=1.0)
    fit_steps: int = _f(10_000, "least-squares steps on all labels after each round",
                        lo=1, hi=10**9)
    fit_lr: float = _f(1e-3, "Adam step size of the fit", lo=1e-8, hi=1.0)
    fit_lr_schedule: str = _f(
        "constant", "'constant' = fit_lr throughout each refit; 'cosine' = fit_lr decayed to 0 "
        "over each refit's fit_steps (2x128 on 109k labels: held-out fit error "
        "0.126 at 10k constant steps, 0.097 at 30k cosine)", choices=("constant", "cosine"))
    fit_batch_size: int = _f(256, "labels per fit step", lo=1, hi=65_536)
    workers: int = _f(2, "processes flying the teacher's landings (the solver is the cost)",
                      lo=1, hi=256)
    select_episodes: int = _f(
        0, "validation landings (deterministic, the task's own start distribution, seeds "
        "rocketland.imitation.VALIDATION_SEED + i: none of the training, periodic-evaluation or "
        "Table-2 evaluation starts) flown by the policy after every refit; the phase hands RL "
        "the refit that met C1 most often (ties: the later round). 0 = the last refit. Why "
        "(docs/results.md): the last rounds' 40 learner flights read 88-95 % for three seeds whose "
        "final refits landed 84-100 % of the Table-2 cases, so one round's flights cannot tell "
        "the refits apart", lo=0, hi=100_000)
    bc_weight: float = _f(
        0.4, "weight w of the cloning term in the actor loss during RL, -Q / mean(abs Q) + "
        "w (pi(s) - a_teacher)^2 on a batch of labelled states: TD3+BC's 1/alpha with "
        "Fujimoto & Gu's alpha = 2.5; 0 = pure RL after the imitation phase", lo=0.0, hi=1e9)
    bc_anneal_steps: int = _f(
        0, "env steps over which the cloning term fades linearly to 0 (0 = kept throughout)",
        lo=0, hi=10**12)
    critic_warmup_updates: int = _f(
        5_000, "gradient updates of the critics alone before the actors move: an untrained "
        "critic would pull the cloned policy off", lo=0, hi=10**9)

    @property
    def enabled(self) -> bool:
        return bool(self.teacher)


@dataclass
class TrainConfig:
    """Everything a ``rocketland train`` run needs; saved into checkpoints and policy files."""

    agent: AgentConfig | PPOConfig = field(default_factory=AgentConfig)
    run: RunConfig = field(default_factory=RunConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        for section in ("agent", "run", "imitation"):  # tuples as JSON/TOML lists
            out[section] = {k: list(v) if isinstance(v, tuple) else v
                            for k, v in out[section].items()}
        return out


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
# validation

def _allowed(f: dataclasses.Field) -> str:
    m = f.metadata
    if m.get("choices"):
        return "one of " + ", ".join(repr(c) for c in m["choices"])
    lo, hi = m.get("lo"), m.get("hi")
    if lo is not None or hi is not None:
        return f"in [{lo}, {hi}]"
    return f"a {f.type}"


def _check_value(section: str, f: dataclasses.Field, value: Any) -> Any:
    """Type-check and range-check one value; returns it normalised (e.g. list -> tuple)."""
    name = f"{section}.{f.name}"
    m = f.metadata
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or (not value and default):
            raise ValueError(f"{name} must be a non-empty list of integers {_allowed(f)}")
        lo, hi = m.get("lo"), m.get("hi")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} = {value!r}: every entry must be an integer "
                                 f"{_allowed(f)}")
        return tuple(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ValueError(f"{name} must be an integer {_allowed(f)}, got {value!r}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name} must be a number {_allowed(f)}, got {value!r}")
        value = float(value)
        if math.isnan(value):
            raise ValueError(f"{name} must be a number {_allowed(f)}, got nan")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
    if m.get("choices") and value not in m["choices"]:
        raise ValueError(f"{name} = {value!r} is not allowed; must be {_allowed(f)}")
    lo, hi = m.get("lo"), m.get("hi")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ValueError(f"{name} = {value!r} is out of range; must be {_allowed(f)}")
    return value


def validate(cfg: AgentConfig | PPOConfig | RunConfig | ImitationConfig, section: str | None = None) -> None:
    """Raise ValueError naming the first field whose value is of the wrong type or range."""
    section = section or {AgentConfig: "agent", PPOConfig: "agent", RunConfig: "run",
                          ImitationConfig: "imitation"}[type(cfg)]
    for f in dataclasses.fields(cfg):
        setattr(cfg, f.name, _check_value(section, f, getattr(cfg, f.name)))
    if isinstance(cfg, AgentConfig) and cfg.target_noise_clip < 0:
        raise ValueError("agent.target_noise_clip must be >= 0")


def _apply(section: str, cfg: Any, values: dict[str, Any]) -> Any:
    if not isinstance(values, dict):
        raise ValueError(f"[{section}] must be a table")
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    for key, value in values.items():
        if key not in fields:
            raise ValueError(f"{section}.{key}: unknown key; allowed keys: "
                             + ", ".join(sorted(fields)))
        setattr(cfg, key, _check_value(section, fields[key], value))
    return cfg


def config_from_dict(data: dict[str, Any], algo: str | None = None) -> TrainConfig:
    """Build and validate a TrainConfig from a TOML-shaped dict (see module docstring)."""
    allowed = {"preset", "agent", "run", "imitation", "env_kwargs"}
    for key in data:
        if key not in allowed:
            raise ValueError(f"{key}: unknown top-level key; allowed: {', '.join(sorted(allowed))}")
    agent_values = dict(data.get("agent", {}))
    algo = algo or agent_values.get("algo", "sd3")
    if algo not in ALGOS:
        raise ValueError(f"agent.algo = {algo!r} is not allowed; must be one of {ALGOS}")
    if algo == "ppo":
        if "preset" in data:
            raise ValueError("preset: presets are for ddpg/td3/sd3; PPO's defaults are PPOConfig's")
        agent = _apply("agent", PPOConfig(), agent_values)
    else:
        agent = preset(data.get("preset", "paper"), algo)
        _apply("agent", agent, _upgrade_agent_values(agent_values))
    agent.algo = algo
    run = _apply("run", RunConfig(), data.get("run", {}))
    imitation = _apply("imitation", ImitationConfig(), data.get("imitation", {}))
    if algo == "ppo" and imitation.enabled:
        raise ValueError("imitation.teacher: PPO learns alone; imitation is for ddpg/td3/sd3")
    env_kwargs = data.get("env_kwargs", {})
    if not isinstance(env_kwargs, dict):
        raise ValueError("[env_kwargs] must be a table")
    cfg = TrainConfig(agent=agent, run=run, imitation=imitation, env_kwargs=dict(env_kwargs))
    validate(cfg.agent)
    validate(cfg.run)
    validate(cfg.imitation)
    return cfg


def merge_tables(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override`` on top of ``base``: tables merge key by key, any other value replaces."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def read_config_tables(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A TOML config as a dict, with its ``base = "other.toml"`` (a path relative to the file)
    read first and this file's values merged on top, so a variant states only what it
    changes."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from exc
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ValueError(f"{path}: base must be the path of another TOML config, got {base!r}")
    base_path = (path.parent / base).resolve()
    chain = (*_chain, path.resolve())
    if base_path in chain:
        raise ValueError(f"{path}: base = {base!r} makes a cycle: "
                         + " -> ".join(str(p) for p in (*chain, base_path)))
    if not base_path.is_file():
        raise ValueError(f"{path}: base = {base!r}: no such file {base_path}")
    return merge_tables(read_config_tables(base_path, chain), data)


def load_config(path: str | Path, algo: str | None = None) -> TrainConfig:
    """Read a TOML config file (and its ``base`` chain); ``algo`` (from the command line)
    overrides ``agent.algo``."""
    return config_from_dict(read_config_tables(path), algo)


def field_docs(cls: type) -> list[tuple[str, Any, str, str]]:
    """(name, default, allowed, reason) for every field: the table in docs/agents.md."""
    rows = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        rows.append((f.name, default, _allowed(f), f.metadata.get("reason", "")))
    return rows
