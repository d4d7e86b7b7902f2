"""Typed, validated configuration of a training run: the TOML file, its tables and their loader.

Every hyperparameter is a dataclass field whose metadata carries the allowed range and a
one-line reason for its default (:mod:`rocketland.fields`; rendered into ``docs/agents.md``
and used in error messages). The ``[agent]`` table is the agents' (:mod:`rocketland.agents.config`).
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
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from rocketland.agents.config import AgentConfig, PPOConfig, agent_config
from rocketland.fields import Retired, apply_values, setting, validate

_f = setting  # short: it declares every field below


@dataclass
class RunConfig:
    """How a training run is driven: environment, length, logging, evaluation, checkpoints."""

    section: ClassVar[str] = "run"
    retired: ClassVar[dict[str, Retired]] = {
        "deterministic_torch": Retired("torch.use_deterministic_algorithms is always on: same seed, "
                                       "same machine, same result", keeps=(True,)),
    }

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
    keep_best: bool = _f(
        False, "policy.json holds the networks of the periodic evaluation with the highest C1 "
        "rate (ties: the later one) instead of the last ones (SB3's EvalCallback best model); "
        "they are chosen on the eval_seed cases, so the Table-2 cases of rocketland evaluate "
        "--seed 0 stay unseen. The last networks stay in the newest checkpoint. Why: PPO's C1 "
        "rate swings by 5-40 points between evaluations late in a run (docs/results.md)")
    init_policy: str = _f("", "policy file (.json) whose networks start the run instead of a "
                          "random init (a warm start: replay buffer and optimiser start empty; "
                          "its training record is kept); '' = from scratch")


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

    section: ClassVar[str] = "imitation"
    retired: ClassVar[dict[str, Retired]] = {
        "bc_anneal_steps": Retired("the cloning term is kept throughout RL; no recipe faded it", keeps=(0,)),
        "flight_action_noise": Retired("noise on the labelled flights (DART) was removed; no recipe "
                                       "used it (docs/results.md)", keeps=(0.0,)),
    }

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


def config_from_dict(data: dict[str, Any], algo: str | None = None) -> TrainConfig:
    """Build and validate a TrainConfig from a TOML-shaped dict (see module docstring)."""
    allowed = {"preset", "agent", "run", "imitation", "env_kwargs"}
    for key in data:
        if key not in allowed:
            raise ValueError(f"{key}: unknown top-level key; allowed: {', '.join(sorted(allowed))}")
    agent_values = data.get("agent", {})
    if not isinstance(agent_values, dict):
        raise ValueError("[agent] must be a table")
    agent = agent_config(agent_values, algo, data.get("preset"))
    run = apply_values("run", RunConfig(), data.get("run", {}))
    imitation = apply_values("imitation", ImitationConfig(), data.get("imitation", {}))
    if agent.algo == "ppo" and imitation.enabled:
        raise ValueError("imitation.teacher: PPO learns alone; imitation is for ddpg/td3/sd3")
    env_kwargs = data.get("env_kwargs", {})
    if not isinstance(env_kwargs, dict):
        raise ValueError("[env_kwargs] must be a table")
    cfg = TrainConfig(agent=agent, run=run, imitation=imitation, env_kwargs=dict(env_kwargs))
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


__all__ = ["TEACHERS", "ImitationConfig", "RunConfig", "TrainConfig", "config_from_dict", "load_config",
           "merge_tables", "read_config_tables"]
