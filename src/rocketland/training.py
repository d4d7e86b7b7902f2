"""The training loop: collect with a vector env, learn off-policy, log, evaluate, checkpoint.

Read top to bottom like a CleanRL script, but resumable:

* Every random number comes from the run seed: a NumPy generator (warm-up actions,
  exploration noise, replay sampling), the agent's torch generator (target noise) and seeded
  environment resets.
* Checkpoints are *segment boundaries*. At every checkpoint the run saves its state and then
  starts all environments afresh with a seed derived from (run seed, segment index); the
  episodes then running are cut (a truncation: their stored transitions bootstrap as any
  time-limit cut would, and they are not logged as finished episodes). An uninterrupted run
  does exactly the same, so resuming from a checkpoint reproduces the uninterrupted run
  bit-for-bit without having to serialise the simulator's internal state.
* Checkpoint files are each written to a temporary file in the same directory and moved
  into place with os.replace; ``checkpoints/latest.json`` (also replaced atomically) names the
  complete checkpoint, and holds SHA-256 digests so a truncated or corrupted file is reported
  as a ValueError, never loaded. Nothing is pickled.

Layout of a run directory::

    DIR/config.json                      the resolved configuration
    DIR/metrics.csv                      global_step,tag,value (CleanRL tag names)
    DIR/tb/                              TensorBoard events, same tags
    DIR/checkpoints/latest.json          pointer + digests of the newest complete checkpoint
    DIR/checkpoints/step_<N>/agent.safetensors   weights, targets, Adam moments, RNG tensors
    DIR/checkpoints/step_<N>/replay.npz          replay buffer (plain arrays, no pickle)
    DIR/checkpoints/step_<N>/state.json          counters, RNG states, logger offsets, config
    DIR/policy.safetensors + DIR/policy.json     the final deployable policy
"""

from __future__ import annotations

import collections
import hashlib
import json
import math
import os
import random
import re
import shutil
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rocketland.agents.buffer import ReplayBuffer
from rocketland.agents.config import TrainConfig, config_from_dict
from rocketland.agents.core import OffPolicyAgent, make_agent
from rocketland.agents.policy import atomic_save_safetensors, load_policy, load_safetensors, save_policy
from rocketland.io import atomic_write, atomic_write_bytes, progress_rows, remove_stale_temporaries

CHECKPOINT_FORMAT = "rocketland-checkpoint/1"
SUCCESS_WINDOW = 100  # episodes in the rolling success rate


# ---------------------------------------------------------------------------------------
# environments, devices, determinism

def make_vector_env(env_id: str, num_envs: int, env_kwargs: dict[str, Any]) -> gym.vector.VectorEnv:
    """rocketland ids through rocketland.envs (imported lazily); any other gymnasium id as a
    synchronous vector env with SAME_STEP autoreset (the semantics the replay buffer expects)."""
    if env_id.startswith("rocketland/"):
        from rocketland.envs import make_vector_env as make_rocket_vector_env

        return make_rocket_vector_env(num_envs, **env_kwargs)
    try:
        return gym.make_vec(env_id, num_envs, vectorization_mode="sync",
                            vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
                            **env_kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"cannot make environment {env_id!r}: {exc}") from exc


def evaluation_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The training env's kwargs without its start states (a curriculum, a wider box):
    evaluations during training fly the task's own start distribution (for the rocket,
    Table 2)."""
    return {k: v for k, v in env_kwargs.items() if k != "initial"}


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("run.device = 'cuda' but no CUDA GPU is available")
    return torch.device(name)


def choose_num_threads(requested: int) -> int:
    """``requested`` if set; else the cores not already busy (1-minute load average), at least
    one. On shared cores, OpenMP threads wait for a descheduled sibling at every op, which
    can make an update ten times slower than with fewer threads."""
    cores = len(os.sched_getaffinity(0))
    if requested:
        return requested
    return max(1, min(cores, int(cores - os.getloadavg()[0] + 0.5)))


def configure_torch(cfg: TrainConfig, device: torch.device, threads: int) -> None:
    """Torch threads and determinism, and the physics kernel's Numba threads
    (``run.physics_threads``)."""
    torch.set_num_threads(threads)
    if cfg.run.physics_threads:
        import numba

        numba.set_num_threads(min(cfg.run.physics_threads, numba.config.NUMBA_NUM_THREADS))
    if cfg.run.deterministic_torch:
        if device.type == "cuda":
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)


def updates_due(updates_per_step: float, learning_starts: int, global_step: int, n: int) -> int:
    """Gradient updates owed after a vector step of ``n`` env steps that ended at
    ``global_step``: ``floor(u (g - ls + n))`` updates are due in total by step ``g`` once
    ``g >= ls``, so a fractional ratio spreads evenly and needs no saved state to resume
    (an integer ratio gives exactly ``u n`` per vector step)."""
    def total(g: int) -> int:
        return int(math.floor(updates_per_step * (g - learning_starts + n) + 1e-9)) if g >= learning_starts else 0

    return total(global_step) - total(global_step - n)


def segment_seed(seed: int, segment: int) -> int:
    """Reset seed of the environments for checkpoint segment ``segment``."""
    return int(np.random.SeedSequence([seed, segment]).generate_state(1)[0] % (2**31 - 1))


def episode_success(infos: dict[str, Any], i: int) -> bool | None:
    """``info["success"][i]`` where the env reports it (rocketland), else None."""
    for source in (infos, infos.get("final_info") or {}):
        if "success" in source:
            mask = source.get("_success")
            if mask is None or bool(mask[i]):
                return bool(source["success"][i])
    return None


class ActionScaler:
    """Agents act in [-1, 1]^d; environments may use any finite Box."""

    def __init__(self, space: gym.spaces.Box):
        if not isinstance(space, gym.spaces.Box) or not np.all(np.isfinite(space.low)) \
                or not np.all(np.isfinite(space.high)):
            raise ValueError(f"need a bounded continuous (Box) action space, got {space}")
        self.low = space.low.astype(np.float32)
        self.high = space.high.astype(np.float32)

    def to_env(self, action: np.ndarray) -> np.ndarray:
        return (self.low + (action + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)


# ---------------------------------------------------------------------------------------
# evaluation

def evaluate(agent: OffPolicyAgent, env: gym.vector.VectorEnv, scaler: ActionScaler,
             seed: int) -> dict[str, float]:
    """One deterministic episode per sub-env, sub-env i reset with ``seed + i``."""
    n = env.num_envs
    obs, _ = env.reset(seed=seed)
    returns = np.zeros(n)
    lengths = np.zeros(n, dtype=np.int64)
    done = np.zeros(n, dtype=bool)
    successes: list[bool] = []
    while not done.all():
        action = agent.act(obs)
        obs, reward, terminated, truncated, infos = env.step(scaler.to_env(action))
        running = ~done
        returns[running] += reward[running]
        lengths[running] += 1
        for i in np.flatnonzero(running & (terminated | truncated)):
            done[i] = True
            success = episode_success(infos, i)
            if success is not None:
                successes.append(success)
    out = {"eval/episodic_return": float(returns.mean()),
           "eval/episodic_return_std": float(returns.std()),
           "eval/episodic_length": float(lengths.mean())}
    if successes:
        out["eval/success_rate"] = float(np.mean(successes))
    return out


# ---------------------------------------------------------------------------------------
# logging

class MetricsLog:
    """CSV (global_step,tag,value) plus TensorBoard with the same tags. ``offset`` is the CSV
    size at a checkpoint, flushed and fsynced with it: resuming truncates rows logged after
    it, and TensorBoard's ``purge_step`` drops its events after it, so a resumed curve has no
    duplicates. A CSV shorter than the offset (damaged outside the run) is never padded: it is
    cut back to its last complete row, with a warning. Opening the log removes the temporary
    files that a killed process left in the run directory."""

    def __init__(self, run_dir: Path, resume_offset: int | None, resume_step: int,
                 tensorboard: bool = True):
        self.csv_path = run_dir / "metrics.csv"
        remove_stale_temporaries(run_dir)
        if resume_offset is None:
            self.fh = self.csv_path.open("w", encoding="utf-8", newline="")
            self.fh.write("global_step,tag,value\n")
        else:
            if not self.csv_path.is_file():
                raise ValueError(f"{self.csv_path} is missing; the checkpoint's log rows are gone "
                                 "(restore the file or start a new run)")
            with self.csv_path.open("rb") as fh:
                head = fh.read(resume_offset)
            if len(head) < resume_offset or b"\x00" in head:
                cut = head.split(b"\x00", 1)[0]
                cut = cut[:cut.rfind(b"\n") + 1]
                print(f"warning: {self.csv_path} holds {len(cut)} intact bytes of the "
                      f"{resume_offset} that the checkpoint covers (damaged outside the run); "
                      "the missing rows are not restored", file=sys.stderr)
                resume_offset = len(cut)
            self.fh = self.csv_path.open("r+", encoding="utf-8", newline="")
            self.fh.truncate(resume_offset)
            self.fh.seek(resume_offset)
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run_dir / "tb"),
                                        purge_step=resume_step + 1 if resume_offset else None)

    def log(self, step: int, tag: str, value: float) -> None:
        self.fh.write(f"{step},{tag},{value!r}\n")
        if self.writer is not None:
            self.writer.add_scalar(tag, value, step)

    def offset(self) -> int:
        """The CSV size, after flushing and fsyncing it (called at every checkpoint)."""
        self.fh.flush()
        os.fsync(self.fh.fileno())
        return self.fh.tell()

    def close(self) -> None:
        self.fh.close()
        if self.writer is not None:
            self.writer.close()


# ---------------------------------------------------------------------------------------
# checkpoints

def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _atomic_save_npz(arrays: dict[str, np.ndarray], path: Path) -> None:
    atomic_write(path, lambda fh: np.savez(fh, **arrays))


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"{path} is not a readable replay buffer (truncated or corrupted?): "
                         f"{exc}") from exc


def _read_json(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not valid JSON (truncated or corrupted?): {exc}") from exc


CHECKPOINT_FILES = {"agent.safetensors", "replay.npz", "state.json"}


def checkpoint_directory(ckpt_root: Path, name: Any) -> Path:
    """``ckpt_root / name`` for the ``directory`` of a ``latest.json``: a ``step_<N>`` folder
    directly inside ``checkpoints/``; any other name (``..``, an absolute path) is refused."""
    if not isinstance(name, str) or not re.fullmatch(r"step_\d{1,20}", name):
        raise ValueError(f"{ckpt_root / 'latest.json'}: directory must be a step_<N> folder "
                         f"inside {ckpt_root}, got {name!r}")
    return ckpt_root / name


@dataclass
class Checkpoint:
    state: dict[str, Any]
    tensors: dict[str, torch.Tensor]
    replay: dict[str, np.ndarray]


def load_checkpoint(run_dir: str | Path) -> Checkpoint:
    """Read and verify the newest complete checkpoint of ``run_dir``."""
    ckpt_root = Path(run_dir) / "checkpoints"
    pointer = _read_json(ckpt_root / "latest.json")
    try:
        if pointer.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"format {pointer.get('format')!r}, expected {CHECKPOINT_FORMAT!r}")
        ckpt_dir = checkpoint_directory(ckpt_root, pointer["directory"])
        files = pointer["files"]
        if not isinstance(files, dict) or not set(files) <= CHECKPOINT_FILES:
            raise ValueError(f"files must map {sorted(CHECKPOINT_FILES)} to digests, got {files!r}")
    except (KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{ckpt_root / 'latest.json'} is not a valid checkpoint pointer: "
                         f"{exc}") from exc
    for name, digest in files.items():
        path = ckpt_dir / name
        if not path.exists():
            raise ValueError(f"checkpoint file {path} is missing")
        if _sha256(path) != digest:
            raise ValueError(f"checkpoint file {path} is corrupted or truncated "
                             "(SHA-256 does not match latest.json)")
    state = _read_json(ckpt_dir / "state.json")
    tensors = load_safetensors(ckpt_dir / "agent.safetensors")
    replay = _load_npz(ckpt_dir / "replay.npz") if "replay.npz" in files else {}  # PPO keeps none
    return Checkpoint(state, tensors, replay)


def checkpoint_config(run_dir: str | Path, total_steps: int | None = None) -> tuple[TrainConfig, Checkpoint]:
    """The newest complete checkpoint of ``run_dir`` and the config saved in it
    (``run.total_steps`` replaced when given): what every trainer's ``resume`` starts from."""
    checkpoint = load_checkpoint(run_dir)
    try:
        cfg = config_from_dict(checkpoint.state["config"])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"checkpoint state lacks a valid config: {exc}") from exc
    if total_steps is not None:
        cfg.run.total_steps = total_steps
    return cfg, checkpoint


def write_checkpoint(run_dir: Path, global_step: int, tensors: dict[str, torch.Tensor],
                     state: dict[str, Any], replay: dict[str, np.ndarray] | None = None) -> Path:
    """Write ``checkpoints/step_<N>/`` (``agent.safetensors``, ``replay.npz`` when given,
    ``state.json`` with the format and step added), each file atomically, then point
    ``checkpoints/latest.json`` at it with the files' SHA-256 digests, and remove older
    checkpoints. Shared by the off-policy and the PPO trainer."""
    ckpt_root = Path(run_dir) / "checkpoints"
    ckpt_dir = ckpt_root / f"step_{global_step:012d}"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    atomic_save_safetensors(tensors, ckpt_dir / "agent.safetensors")
    names = ["agent.safetensors"]
    if replay is not None:
        _atomic_save_npz(replay, ckpt_dir / "replay.npz")
        names.append("replay.npz")
    state = {"format": CHECKPOINT_FORMAT, "global_step": global_step, **state}
    atomic_write_bytes(ckpt_dir / "state.json", (json.dumps(state, indent=1) + "\n").encode())
    names.append("state.json")
    files = {name: _sha256(ckpt_dir / name) for name in names}
    pointer = {"format": CHECKPOINT_FORMAT, "directory": ckpt_dir.name,
               "global_step": global_step, "files": files}
    atomic_write_bytes(ckpt_root / "latest.json", (json.dumps(pointer, indent=1) + "\n").encode())
    for old in ckpt_root.glob("step_*"):  # keep only the newest complete checkpoint
        if old.is_dir() and old.name != ckpt_dir.name:
            shutil.rmtree(old, ignore_errors=True)
    return ckpt_dir


def machine_description() -> dict[str, Any]:
    """Where a run trained: recorded in checkpoints and next to exported weights."""
    import platform

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads()}


def training_record(cfg: TrainConfig, global_step: int, episodes: int, num_updates: int,
                    wall_clock_s: float, machine: dict[str, Any],
                    last_eval: dict[str, float], state: dict[str, Any] | None = None) -> dict[str, Any]:
    """How a policy was trained: stored in ``policy.json`` under ``"training"``. From the
    checkpoint ``state``: the warm start (``init_policy``) and the imitation phase, if any
    (its env steps, episodes and wall-clock are *not* in the RL counts, but in the total
    ``wall_clock_s``)."""
    record = {"algo": cfg.agent.algo, "seed": cfg.run.seed, "env_steps": int(global_step),
              "episodes": int(episodes), "gradient_updates": int(num_updates),
              "wall_clock_s": round(float(wall_clock_s), 1), "machine": machine,
              "last_eval": dict(last_eval), "config": cfg.to_dict()}
    for key in ("init_policy", "imitation"):
        if state and state.get(key):
            record[key] = state[key]
    return record


def warm_start(agent: OffPolicyAgent, path: str | Path, cfg: TrainConfig) -> dict[str, Any]:
    """Load ``run.init_policy`` into ``agent`` (networks and targets); returns what the run
    records about it: the file, the networks loaded and the file's own training record
    (without its config, which the file keeps)."""
    meta_path = Path(path)
    policy = load_policy(meta_path)  # clear errors for missing or corrupt files
    meta = policy.meta
    have = {**meta, "actor_hidden_sizes": policy.actor_hidden_sizes}  # older files: none stored
    mismatch = {key: (have.get(key), want) for key, want in (
        ("algo", cfg.agent.algo), ("obs_dim", agent.obs_dim), ("act_dim", agent.act_dim),
        ("hidden_sizes", list(cfg.agent.hidden_sizes)),
        ("actor_hidden_sizes", list(cfg.agent.actor_widths))) if have.get(key) != want}
    if mismatch:
        raise ValueError(f"run.init_policy {path}: does not fit this run (file, run): {mismatch}")
    loaded = agent.load_policy_weights(policy.nets)
    earlier = {k: v for k, v in (meta.get("training") or {}).items() if k != "config"}
    return {"path": str(meta_path), "networks": loaded, "training": earlier}


def export_policy(run_dir: str | Path, out: str | Path) -> Path:
    """Write the policy of ``run_dir``'s latest checkpoint to ``out`` (``NAME.json`` +
    ``NAME.safetensors``, with the training record), plus ``NAME_progress.csv``: one row per
    finished training episode up to that checkpoint (for Fig. 3). Works on a running run:
    it reads only the verified checkpoint and the metrics rows it covers."""
    run_dir, out = Path(run_dir), Path(out)
    if out.suffix != ".json":
        raise ValueError(f"--out must name a .json policy file, got {out}")
    ckpt = load_checkpoint(run_dir)
    try:
        cfg = config_from_dict(ckpt.state["config"])
        state = ckpt.state
        env = gym.make(cfg.run.env_id, **cfg.env_kwargs)
        obs_dim, act_dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
        low, high = env.action_space.low, env.action_space.high
        env.close()
        if cfg.agent.algo == "ppo":
            from rocketland.agents.ppo import PPOAgent

            agent = PPOAgent(obs_dim, act_dim, cfg.agent, "cpu", cfg.run.seed)
        else:
            agent = make_agent(obs_dim, act_dim, cfg.agent, "cpu", cfg.run.seed)
        agent.load_state_tensors(ckpt.tensors)
        record = training_record(cfg, state["global_step"], state["episodes"], agent.num_updates,
                                 state.get("wall_clock_s", float("nan")), state.get("machine", {}),
                                 state.get("last_eval", {}), state)
        if "first_success_mark" in state:
            record["first_eval_at_95"] = state["first_success_mark"]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"checkpoint of {run_dir} lacks {exc}") from exc
    # everything is read and checked before anything is written; the .json goes last
    if cfg.agent.algo == "ppo":  # hundreds of thousands of episodes: a condensed curve instead
        from rocketland.plots import LEARNING_CURVE_HEADER, learning_curve_rows

        curve = learning_curve_rows(run_dir / "metrics.csv", max_bytes=int(state["csv_offset"]))
        lines = [LEARNING_CURVE_HEADER] + [f"{k},{s},{e},{v!r}" for k, s, e, v in curve]
        log_name = f"{out.stem}_curve.csv"
    else:
        progress = progress_rows(run_dir / "metrics.csv", int(state["csv_offset"]))
        lines = ["episode,global_step,episodic_return,episodic_length,success_rate"]
        lines += [",".join(repr(v) if isinstance(v, float) else str(v) for v in row) for row in progress]
        log_name = f"{out.stem}_progress.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out.parent / log_name, ("\n".join(lines) + "\n").encode())
    return save_policy(agent, out.parent, env_id=cfg.run.env_id, env_kwargs=cfg.env_kwargs,
                       action_low=low, action_high=high, training=record, stem=out.stem)


# ---------------------------------------------------------------------------------------
# the trainer

class RunBase:
    """What every trainer shares: the run directory, device and threads, seeding, the
    training and evaluation envs, episode counters and logs, the common part of a
    checkpoint's state and its restore. :class:`Trainer` (DDPG/TD3/SD3) and
    :class:`rocketland.ppo_training.PPOTrainer` add their agent and loop."""

    @classmethod
    def resume(cls, run_dir: str | Path, *, total_steps: int | None = None,
               progress: bool = True, tensorboard: bool = True):
        """The run in ``run_dir``, continued from its newest checkpoint (``total_steps``
        may extend it)."""
        cfg, checkpoint = checkpoint_config(run_dir, total_steps)
        return cls(cfg, run_dir, progress=progress, tensorboard=tensorboard, _checkpoint=checkpoint)

    def _setup(self, cfg: TrainConfig, run_dir: str | Path, progress: bool, tensorboard: bool,
               checkpoint: Checkpoint | None) -> None:
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.progress, self.tensorboard = progress, tensorboard
        run = cfg.run
        if checkpoint is None and (self.run_dir / "checkpoints" / "latest.json").exists():
            raise ValueError(f"{self.run_dir} already holds a run; pass --resume to continue "
                             "it or choose another --run-dir")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.device = resolve_device(run.device)
        # a resumed run keeps its thread count: matmul results may depend on it
        self.num_threads = (int(checkpoint.state.get("num_threads", 0)) if checkpoint
                            else 0) or choose_num_threads(run.num_threads)
        configure_torch(cfg, self.device, self.num_threads)

        # seeding: python and torch global RNGs (network init), numpy for everything else
        random.seed(run.seed)
        torch.manual_seed(run.seed)
        self.rng = np.random.default_rng(run.seed)

        self.envs = make_vector_env(run.env_id, run.num_envs, cfg.env_kwargs)
        self.eval_envs = make_vector_env(run.env_id, run.eval_episodes, evaluation_env_kwargs(cfg.env_kwargs))
        obs_space, act_space = self.envs.single_observation_space, self.envs.single_action_space
        if len(obs_space.shape) != 1:
            raise ValueError(f"need a flat observation vector, got shape {obs_space.shape}")
        self.scaler = ActionScaler(act_space)
        self.obs_dim, self.act_dim = int(obs_space.shape[0]), int(act_space.shape[0])

        self.global_step = 0
        self.segment = 0
        self.episodes = 0
        self.recent_success: collections.deque[float] = collections.deque(maxlen=SUCCESS_WINDOW)
        self.recent_return: collections.deque[float] = collections.deque(maxlen=SUCCESS_WINDOW)
        self.last_eval: dict[str, float] = {}
        self.last_eval_step: int | None = None  # env step of the newest logged evaluation
        self.wall_clock_before = 0.0  # s of training in earlier processes (resumed runs)
        self._process_start = time.perf_counter()

    def _open_log(self, checkpoint: Checkpoint | None) -> None:
        """Restore from ``checkpoint`` (if any), then open the metrics log at its offset; a
        fresh run writes its ``config.json``."""
        csv_offset = self._restore(checkpoint) if checkpoint is not None else None
        self.log = MetricsLog(self.run_dir, csv_offset, self.global_step, self.tensorboard)
        if checkpoint is None:
            atomic_write_bytes(self.run_dir / "config.json",
                               (json.dumps(self.cfg.to_dict(), indent=2) + "\n").encode())

    def _restore(self, ckpt: Checkpoint) -> int:  # pragma: no cover - each trainer has its own
        raise NotImplementedError

    def _restore_counters(self, ckpt: Checkpoint) -> int:
        """Counters, rolling statistics, wall-clock and random generators of a checkpoint;
        returns the metrics log's offset."""
        s = ckpt.state
        self.global_step = int(s["global_step"])
        self.segment = int(s["next_segment"])
        self.episodes = int(s["episodes"])
        self.recent_success.extend(float(x) for x in s["recent_success"])
        self.recent_return.extend(float(x) for x in s["recent_return"])
        self.last_eval = {k: float(v) for k, v in s["last_eval"].items()}
        self.last_eval_step = s.get("last_eval_step")
        self.wall_clock_before = float(s.get("wall_clock_s", 0.0))
        self.rng.bit_generator.state = s["rng"]["numpy"]
        version, internal, gauss = s["rng"]["python"]
        random.setstate((version, tuple(internal), gauss))
        torch.set_rng_state(ckpt.tensors["rng.torch_global"])
        return int(s["csv_offset"])

    def _common_state(self) -> dict[str, Any]:
        """The part of a checkpoint's ``state.json`` every trainer writes."""
        return {
            "next_segment": self.segment + 1,  # a resumed run starts the next segment
            "episodes": self.episodes,
            "num_updates": self.agent.num_updates,
            "num_threads": self.num_threads,
            "wall_clock_s": self.wall_clock_s(),
            "machine": machine_description(),
            "recent_success": list(self.recent_success),
            "recent_return": list(self.recent_return),
            "last_eval": self.last_eval,
            "last_eval_step": self.last_eval_step,
            "csv_offset": self.log.offset(),
            "env_reset_seed_next_segment": segment_seed(self.cfg.run.seed, self.segment + 1),
            "rng": {"numpy": self.rng.bit_generator.state, "python": list(random.getstate()),
                    "torch_global": "agent.safetensors:rng.torch_global",
                    "agent_noise": "agent.safetensors:rng.noise_gen"},
            "config": self.cfg.to_dict(),
        }

    def wall_clock_s(self) -> float:
        """Seconds this run has trained, summed over every process that resumed it."""
        return self.wall_clock_before + time.perf_counter() - self._process_start

    def _start_segment(self) -> np.ndarray:
        obs, _ = self.envs.reset(seed=segment_seed(self.cfg.run.seed, self.segment))
        self.ep_return = np.zeros(self.cfg.run.num_envs)
        self.ep_length = np.zeros(self.cfg.run.num_envs, dtype=np.int64)
        return obs

    def _finish_episode(self, i: int, infos: dict[str, Any]) -> None:
        """Count and log the episode that env ``i`` just ended (CleanRL's chart tags)."""
        self.episodes += 1
        self.recent_return.append(float(self.ep_return[i]))
        self.log.log(self.global_step, "charts/episodic_return", float(self.ep_return[i]))
        self.log.log(self.global_step, "charts/episodic_length", int(self.ep_length[i]))
        success = episode_success(infos, i)
        if success is not None:
            self.recent_success.append(float(success))
            self.log.log(self.global_step, "charts/success_rate", float(np.mean(self.recent_success)))
        self.ep_return[i], self.ep_length[i] = 0.0, 0

    def _postfix_counts(self, sps: float) -> dict[str, str]:
        post = {"ep": str(self.episodes), "sps": f"{sps:.0f}"}
        if self.recent_return:
            post["return"] = f"{np.mean(self.recent_return):.1f}"
        if self.recent_success:
            post["success"] = f"{100 * np.mean(self.recent_success):.0f}%"
        return post


class Trainer(RunBase):
    """``Trainer(cfg, run_dir).train()``; ``Trainer.resume(run_dir).train()`` continues."""

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, *, progress: bool = True,
                 tensorboard: bool = True, _checkpoint: Checkpoint | None = None):
        self._setup(cfg, run_dir, progress, tensorboard, _checkpoint)
        run, agent_cfg = cfg.run, cfg.agent
        self.agent = make_agent(self.obs_dim, self.act_dim, agent_cfg, self.device, run.seed)
        self.init_policy_record: dict[str, Any] | None = None
        if run.init_policy and _checkpoint is None:
            self.init_policy_record = warm_start(self.agent, run.init_policy, cfg)
        # full capacity even for short runs (pages never written are never allocated), so a
        # run extended on resume keeps exactly the buffer an uninterrupted run would have
        self.buffer = ReplayBuffer(self.obs_dim, self.act_dim, agent_cfg.buffer_size)
        # imitation (rocketland.imitation): the teacher's labels and the phase's record
        self.teacher_labels: dict[str, np.ndarray] | None = None
        self.imitation_record: dict[str, Any] | None = None
        if cfg.imitation.enabled:
            from rocketland.imitation import check_teacher_fits

            check_teacher_fits(cfg, self.scaler.low, self.scaler.high)
            if agent_cfg.obs_normalization:  # the teacher's labels are fitted on raw observations
                raise ValueError("agent.obs_normalization = true does not combine with an "
                                 "[imitation] teacher; set one of them off")
        self._open_log(_checkpoint)

    # --- resume ----------------------------------------------------------------------------

    def _restore(self, ckpt: Checkpoint) -> int:
        s = ckpt.state
        try:
            self.agent.load_state_tensors(ckpt.tensors)
            self.buffer.load_state_arrays(ckpt.replay)
            self.init_policy_record = s.get("init_policy")
            self.imitation_record = s.get("imitation")
            if self.cfg.imitation.enabled:
                self.teacher_labels = {"obs": ckpt.replay["teacher_obs"],
                                       "actions": ckpt.replay["teacher_actions"]}
            return self._restore_counters(ckpt)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"checkpoint state is incomplete or invalid: {exc}") from exc

    # --- checkpoint ------------------------------------------------------------------------
    def save_checkpoint(self) -> Path:
        tensors = self.agent.state_tensors()
        tensors["rng.torch_global"] = torch.get_rng_state()
        arrays = self.buffer.state_arrays()
        if self.teacher_labels is not None:
            arrays["teacher_obs"] = self.teacher_labels["obs"]
            arrays["teacher_actions"] = self.teacher_labels["actions"]
        state = {**self._common_state(), "init_policy": self.init_policy_record,
                 "imitation": self.imitation_record}
        return write_checkpoint(self.run_dir, self.global_step, tensors, state, arrays)

    # --- the loop --------------------------------------------------------------------------
    def _run_eval(self) -> None:
        if self.last_eval_step == self.global_step:
            return  # logged before the checkpoint this run resumed from: one row per evaluation
        self.last_eval = evaluate(self.agent, self.eval_envs, self.scaler, self.cfg.run.eval_seed)
        self.last_eval_step = self.global_step
        for tag, value in self.last_eval.items():
            self.log.log(self.global_step, tag, value)

    def train(self, *, _stop_after: int | None = None) -> dict[str, Any]:
        """Run to ``run.total_steps`` env steps. ``_stop_after`` (tests) simulates a crash:
        it returns after that many env steps without writing a final checkpoint."""
        run, agent_cfg, im = self.cfg.run, self.cfg.agent, self.cfg.imitation
        n = run.num_envs
        if im.enabled and self.teacher_labels is None:
            from rocketland.imitation import pretrain

            self.teacher_labels, self.imitation_record = pretrain(
                self.agent, self.cfg, self.buffer, progress=self.progress)
            self._run_eval()  # the cloned policy, at env step 0 of RL
            self.imitation_record["eval"] = dict(self.last_eval)
        obs = self._start_segment()
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=run.total_steps, initial=self.global_step, unit="step",
                       dynamic_ncols=True, smoothing=0.05, mininterval=1.0)
        start_time, start_step = time.perf_counter(), self.global_step
        metrics: dict[str, torch.Tensor] = {}
        while self.global_step < run.total_steps:
            # 1. act: uniform warm-up, then the policy plus Gaussian exploration (the running
            # observation statistics, when kept, first take in this step's observations)
            self.agent.update_obs_stats(obs)
            if self.global_step < agent_cfg.learning_starts:
                action = self.rng.uniform(-1.0, 1.0, (n, self.act_dim)).astype(np.float32)
            else:
                action = self.agent.act(obs, self.rng)
            next_obs, reward, terminated, truncated, infos = self.envs.step(
                self.scaler.to_env(action))
            # 2. store (the buffer handles final_obs and terminated-vs-truncated)
            self.buffer.add_vector_step(obs, action, reward, next_obs, terminated, truncated,
                                        infos)
            obs = next_obs
            self.global_step += n
            # 3. episode statistics
            self.ep_return += reward
            self.ep_length += 1
            for i in np.flatnonzero(terminated | truncated):
                self._finish_episode(int(i), infos)
            # 4. learn
            for _ in range(updates_due(agent_cfg.updates_per_step, agent_cfg.learning_starts,
                                       self.global_step, n)):
                metrics = self.agent.update(self.buffer.sample(agent_cfg.batch_size, self.rng),
                                            **self._teacher_terms())
            # 5. log, evaluate, checkpoint
            if self.global_step % run.log_every < n and metrics:
                for tag, value in metrics.items():
                    self.log.log(self.global_step, tag, float(value))
                sps = (self.global_step - start_step) / max(time.perf_counter() - start_time, 1e-9)
                self.log.log(self.global_step, "charts/SPS", sps)
            if run.eval_every and self.global_step % run.eval_every < n:
                self._run_eval()
            if bar is not None:
                bar.update(n)
                if self.global_step % max(run.log_every // 10, n) < n:
                    bar.set_postfix(self._postfix(start_step, start_time), refresh=False)
            if _stop_after is not None and self.global_step >= _stop_after:
                if bar is not None:
                    bar.close()
                self.log.close()
                return {"global_step": self.global_step, "stopped": True}
            if run.checkpoint_every and self.global_step % run.checkpoint_every < n \
                    and self.global_step < run.total_steps:
                self.save_checkpoint()
                self.segment += 1
                obs = self._start_segment()
        if bar is not None:
            bar.close()
        if not run.eval_every or self.global_step % run.eval_every >= n:
            self._run_eval()  # always end with an evaluation of the final policy
        self.save_checkpoint()
        save_policy(self.agent, self.run_dir, env_id=run.env_id, env_kwargs=self.cfg.env_kwargs,
                    action_low=self.scaler.low, action_high=self.scaler.high,
                    training=training_record(self.cfg, self.global_step, self.episodes,
                                             self.agent.num_updates, self.wall_clock_s(),
                                             machine_description(), self.last_eval,
                                             {"init_policy": self.init_policy_record,
                                              "imitation": self.imitation_record}))
        self.log.close()
        self.envs.close()
        self.eval_envs.close()
        return {"global_step": self.global_step, "episodes": self.episodes,
                "eval": dict(self.last_eval), "policy": str(self.run_dir / "policy.json")}

    def _teacher_terms(self) -> dict[str, Any]:
        """The update's imitation arguments: critics alone for the first
        ``critic_warmup_updates``, then a cloning batch with weight ``bc_weight`` (fading to
        0 over ``bc_anneal_steps`` env steps when set)."""
        im = self.cfg.imitation
        if self.teacher_labels is None:
            return {}
        if self.agent.num_updates < im.critic_warmup_updates:
            return {"update_actor": False}
        weight = im.bc_weight
        if im.bc_anneal_steps:
            weight *= max(0.0, 1.0 - self.global_step / im.bc_anneal_steps)
        if weight <= 0.0:
            return {}
        idx = self.rng.integers(0, len(self.teacher_labels["obs"]), size=self.cfg.agent.batch_size)
        return {"teacher": {"obs": self.teacher_labels["obs"][idx],
                            "actions": self.teacher_labels["actions"][idx], "weight": weight}}

    def _postfix(self, start_step: int, start_time: float) -> dict[str, str]:
        sps = (self.global_step - start_step) / max(time.perf_counter() - start_time, 1e-9)
        post = self._postfix_counts(sps)
        if "eval/episodic_return" in self.last_eval:
            post["eval"] = f"{self.last_eval['eval/episodic_return']:.1f}"
        return post


RUN_OUTPUTS = ("policy.json", "policy.safetensors", "metrics.csv", "config.json", "checkpoints", "tb")


def check_new_run_dir(run_dir: str | Path, force: bool = False) -> None:
    """A fresh run's directory: new, or holding none of a run's outputs (:data:`RUN_OUTPUTS`).
    With ``force`` the outputs of an earlier run that has no checkpoint are removed first (a
    run with a checkpoint is only ever continued, with ``--resume``)."""
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"--run-dir {run_dir} exists and is not a directory")
    if (run_dir / "checkpoints" / "latest.json").exists():
        raise ValueError(f"{run_dir} already holds a run; pass --resume to continue it or "
                         "choose another --run-dir")
    present = [name for name in RUN_OUTPUTS if (run_dir / name).exists()]
    if present and not force:
        raise ValueError(f"--run-dir {run_dir} already holds {', '.join(present)} of another run; "
                         "choose another --run-dir, or pass --force to replace them")
    for name in present:
        target = run_dir / name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        else:
            target.unlink()


def make_trainer(cfg: TrainConfig, run_dir: str | Path, *, force: bool = False, **kwargs: Any):
    """The trainer of ``cfg.agent.algo``: :class:`Trainer` (DDPG/TD3/SD3) or
    :class:`rocketland.ppo_training.PPOTrainer`, after :func:`check_new_run_dir`."""
    check_new_run_dir(run_dir, force)
    if cfg.agent.algo == "ppo":
        from rocketland.ppo_training import PPOTrainer

        return PPOTrainer(cfg, run_dir, **kwargs)
    return Trainer(cfg, run_dir, **kwargs)


def resume_trainer(run_dir: str | Path, **kwargs: Any):
    """Resume ``run_dir`` with the trainer of the algorithm its checkpoint names.

    Refused: a ``--total-steps`` below the checkpoint's step, and a checkpoint whose
    configuration is not the run directory's own ``config.json`` (e.g. a ``checkpoints/``
    folder copied from another run)."""
    run_dir = Path(run_dir)
    if not (run_dir / "checkpoints" / "latest.json").exists():
        raise FileNotFoundError(f"{run_dir} holds no checkpoint ({run_dir / 'checkpoints' / 'latest.json'} "
                                "does not exist); start a new run without --resume")
    state = _read_json(run_dir / "checkpoints" / "latest.json")
    algo = None
    try:
        directory = checkpoint_directory(run_dir / "checkpoints", state["directory"])
        saved = _read_json(directory / "state.json")
        algo = saved["config"]["agent"]["algo"]
        _check_resume(run_dir, saved, kwargs.get("total_steps"))
    except (KeyError, TypeError, AttributeError):
        pass  # Trainer.resume reports the damage
    if algo == "ppo":
        from rocketland.ppo_training import PPOTrainer

        return PPOTrainer.resume(run_dir, **kwargs)
    return Trainer.resume(run_dir, **kwargs)


def _check_resume(run_dir: Path, state: dict[str, Any], total_steps: int | None) -> None:
    step = int(state["global_step"])
    if total_steps is not None and total_steps < step:
        raise ValueError(f"--total-steps {total_steps} is below the checkpoint's {step} env steps "
                         f"in {run_dir}; give at least {step}")
    config_path = run_dir / "config.json"
    if config_path.exists():
        own = _read_json(config_path)
        theirs = dict(state["config"])
        if isinstance(own, dict):
            own_run = {k: v for k, v in (own.get("run") or {}).items() if k != "total_steps"}
            their_run = {k: v for k, v in (theirs.get("run") or {}).items() if k != "total_steps"}
            same = ({k: v for k, v in own.items() if k != "run"} == {k: v for k, v in theirs.items() if k != "run"}
                    and own_run == their_run)
            if not same:
                raise ValueError(f"the checkpoint in {run_dir / 'checkpoints'} was written by another "
                                 f"configuration than {config_path} (a checkpoints/ folder of another "
                                 "run?); refusing to continue it here")


def train(cfg: TrainConfig, run_dir: str | Path, **kwargs: Any) -> dict[str, Any]:
    """Convenience: a fresh run to completion."""
    return make_trainer(cfg, run_dir, **kwargs).train()


__all__ = ["Trainer", "evaluate", "export_policy", "load_checkpoint", "make_trainer", "make_vector_env",
           "resume_trainer", "train"]
