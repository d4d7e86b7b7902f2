"""What every training run shares, whatever its algorithm: the device and threads, seeding,
the metrics log, atomic checkpoints, the training record, and :class:`RunBase`, the part of a
trainer that owns the run directory. :mod:`rocketland.training` (DDPG/TD3/SD3) and
:mod:`rocketland.ppo_training` build on it.

* Every random number comes from the run seed: a NumPy generator, the agent's torch generator
  and seeded environment resets.
* Checkpoints are *segment boundaries*. At every checkpoint the run saves its state and then
  starts all environments afresh with a seed derived from (run seed, segment index); the
  episodes then running are cut (a truncation: they bootstrap as any time-limit cut would, and
  they are not logged as finished episodes). An uninterrupted run does exactly the same, so
  resuming from a checkpoint reproduces the uninterrupted run bit-for-bit without having to
  serialise the simulator's internal state.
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
    DIR/checkpoints/step_<N>/replay.npz          replay buffer (off-policy runs; plain arrays)
    DIR/checkpoints/step_<N>/state.json          counters, RNG states, logger offsets, config
    DIR/policy.safetensors + DIR/policy.json     the final deployable policy
"""

from __future__ import annotations

import collections
import hashlib
import json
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

import numpy as np
import torch

from rocketland.agents.policy import atomic_save_safetensors, load_safetensors, save_policy
from rocketland.config import TrainConfig, config_from_dict
from rocketland.io import atomic_write, atomic_write_bytes, remove_stale_temporaries
from rocketland.rollout import ActionScaler, episode_success, evaluation_env_kwargs, make_vector_env

CHECKPOINT_FORMAT = "rocketland-checkpoint/1"
SUCCESS_WINDOW = 100  # episodes in the rolling success rate


# ---------------------------------------------------------------------------------------
# environments, devices, determinism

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
    if device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=True)  # same seed, same machine, same result


def segment_seed(seed: int, segment: int) -> int:
    """Reset seed of the environments for checkpoint segment ``segment``."""
    return int(np.random.SeedSequence([seed, segment]).generate_state(1)[0] % (2**31 - 1))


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


CHECKPOINT_FILES = {"agent.safetensors", "replay.npz", "state.json", "best.json", "best.safetensors"}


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
    # the run.keep_best networks as they were at the checkpoint (best.json's text and
    # best.safetensors' bytes), when the run kept any
    kept: dict[str, bytes] | None = None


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
    kept = None
    if f"{BEST_STEM}.json" in files:
        kept = {name: (ckpt_dir / name).read_bytes() for name in (f"{BEST_STEM}.json", f"{BEST_STEM}.safetensors")}
    return Checkpoint(state, tensors, replay, kept)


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
    if state.get("best_eval") is not None:  # run.keep_best: the kept networks as they are now,
        for name in (f"{BEST_STEM}.json", f"{BEST_STEM}.safetensors"):  # which later evaluations overwrite
            atomic_write_bytes(ckpt_dir / name, (Path(run_dir) / name).read_bytes())
            names.append(name)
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

    from rocketland.io import cpu_description

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu": cpu_description(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads()}


def read_kept_policy(run_dir: Path, kept_eval: dict[str, Any],
                     kept: dict[str, bytes] | None = None) -> tuple[dict[str, Any], bytes]:
    """The kept networks' ``best.json`` (parsed) and weights: from ``kept`` (a checkpoint's
    copy) when given, else from ``run_dir``; checked to be the networks of ``kept_eval``
    (a ValueError where they are missing or are another evaluation's)."""
    best = run_dir / f"{BEST_STEM}.json"
    source = f"the checkpoint's copy of {best.name}"
    if kept is None:
        if not best.exists():
            raise ValueError(f"{run_dir} keeps its best networks (run.keep_best) but has no {best.name}")
        kept = {best.name: best.read_bytes()}
        kept[f"{BEST_STEM}.safetensors"] = (run_dir / json.loads(kept[best.name])["weights"]).read_bytes()
        source = str(best)
    meta = json.loads(kept[best.name])
    if (meta.get("training") or {}).get("kept_eval") != kept_eval:
        raise ValueError(f"{source} holds the evaluation {meta.get('training', {}).get('kept_eval')}, the "
                         f"run keeps {kept_eval}")
    return meta, kept[f"{BEST_STEM}.safetensors"]


def restore_kept_policy(run_dir: Path, kept: dict[str, bytes] | None) -> None:
    """Put a checkpoint's kept networks back in ``run_dir`` (a resumed run continues from
    them, not from a best.json written after the checkpoint)."""
    for name, data in (kept or {}).items():
        atomic_write_bytes(Path(run_dir) / name, data)


def write_kept_policy(run_dir: Path, out: Path, record: dict[str, Any],
                      kept_eval: dict[str, Any], kept: dict[str, bytes] | None = None) -> Path:
    """Write ``out`` (``NAME.json`` + ``NAME.safetensors``): the networks ``run.keep_best``
    kept (a checkpoint's copy ``kept``, else ``run_dir/best.json``), with the whole run's
    ``record`` and ``kept_eval`` (the evaluation that chose them). Refuses networks that
    are not that evaluation's (:func:`read_kept_policy`)."""
    meta, weights = read_kept_policy(run_dir, kept_eval, kept)
    meta["weights"] = f"{out.stem}.safetensors"
    meta["training"] = {**record, "kept_eval": kept_eval}
    atomic_write_bytes(out.parent / meta["weights"], weights)
    atomic_write_bytes(out, (json.dumps(meta, indent=2) + "\n").encode())
    return out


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
    if state and "first_success_mark" in state:
        record["first_eval_at_95"] = state["first_success_mark"]
    return record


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
        self.segment_started = False  # whether the envs have started self.segment (see _common_state)
        self.episodes = 0
        self.recent_success: collections.deque[float] = collections.deque(maxlen=SUCCESS_WINDOW)
        self.recent_return: collections.deque[float] = collections.deque(maxlen=SUCCESS_WINDOW)
        self.last_eval: dict[str, float] = {}
        self.last_eval_step: int | None = None  # env step of the newest logged evaluation
        self.best_eval: dict[str, float] | None = None  # the kept periodic evaluation (keep_best)
        # the first periodic evaluation at or above SUCCESS_MARK (in the policy record)
        self.first_success_mark: dict[str, float] | None = None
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
        self.best_eval = s.get("best_eval")
        self.first_success_mark = s.get("first_success_mark")
        restore_kept_policy(self.run_dir, ckpt.kept)
        self.wall_clock_before = float(s.get("wall_clock_s", 0.0))
        self.rng.bit_generator.state = s["rng"]["numpy"]
        version, internal, gauss = s["rng"]["python"]
        random.setstate((version, tuple(internal), gauss))
        torch.set_rng_state(ckpt.tensors["rng.torch_global"])
        return int(s["csv_offset"])

    def _common_state(self) -> dict[str, Any]:
        """The part of a checkpoint's ``state.json`` every trainer writes."""
        return {
            "next_segment": self._next_segment(),
            "episodes": self.episodes,
            "num_updates": self.agent.num_updates,
            "num_threads": self.num_threads,
            "wall_clock_s": self.wall_clock_s(),
            "machine": machine_description(),
            "recent_success": list(self.recent_success),
            "recent_return": list(self.recent_return),
            "last_eval": self.last_eval,
            "last_eval_step": self.last_eval_step,
            "best_eval": self.best_eval,
            "first_success_mark": self.first_success_mark,
            "csv_offset": self.log.offset(),
            "env_reset_seed_next_segment": segment_seed(self.cfg.run.seed, self._next_segment()),
            "rng": {"numpy": self.rng.bit_generator.state, "python": list(random.getstate()),
                    "torch_global": "agent.safetensors:rng.torch_global",
                    "agent_noise": "agent.safetensors:rng.noise_gen"},
            "config": self.cfg.to_dict(),
        }

    def _after_eval(self) -> None:
        """What every periodic evaluation updates: the first time C1 reached SUCCESS_MARK
        (env steps and wall-clock, for the policy record) and the kept-best networks."""
        rate = self.last_eval.get("eval/success_rate")
        if self.first_success_mark is None and rate is not None and rate >= SUCCESS_MARK:
            self.first_success_mark = {"success_rate": rate, "env_steps": self.global_step,
                                       "wall_clock_s": round(self.wall_clock_s(), 1)}
        self._keep_if_best()

    def _keep_if_best(self) -> None:
        """With ``run.keep_best``: write the networks just evaluated to ``best.json`` /
        ``best.safetensors`` when their C1 rate ties or beats every earlier periodic
        evaluation's (the later of equals wins: it has trained longer)."""
        rate = self.last_eval.get("eval/success_rate")
        if not self.cfg.run.keep_best or rate is None:
            return
        if self.best_eval is not None and rate < self.best_eval["success_rate"]:
            return
        self.best_eval = {"success_rate": rate, "env_steps": self.global_step,
                          "wall_clock_s": round(self.wall_clock_s(), 1)}
        save_policy(self.agent, self.run_dir, env_id=self.cfg.run.env_id,
                    env_kwargs=self.cfg.env_kwargs, action_low=self.scaler.low,
                    action_high=self.scaler.high, training={"kept_eval": self.best_eval},
                    stem=BEST_STEM)

    def _save_final_policy(self, record: dict[str, Any]) -> None:
        """``policy.json``: the last networks, or with ``run.keep_best`` the kept ones (their
        evaluation in ``record["kept_eval"]``); the record is the whole run's either way."""
        if self.cfg.run.keep_best and self.best_eval is not None:
            write_kept_policy(self.run_dir, self.run_dir / "policy.json", record, self.best_eval)
            return
        save_policy(self.agent, self.run_dir, env_id=self.cfg.run.env_id, env_kwargs=self.cfg.env_kwargs,
                    action_low=self.scaler.low, action_high=self.scaler.high, training=record)

    def wall_clock_s(self) -> float:
        """Seconds this run has trained, summed over every process that resumed it."""
        return self.wall_clock_before + time.perf_counter() - self._process_start

    def _next_segment(self) -> int:
        """The segment a run resumed from a checkpoint written now starts: the next one; for a
        run resumed at its total (to finish it), which started none, its own."""
        return self.segment + 1 if self.segment_started else self.segment

    def _open_segment(self) -> np.ndarray | None:
        """The first observation of the segment ``train`` starts with; None for a run resumed
        at its total (to finish it): it takes no step, so it starts no segment and draws
        nothing from the run's generators, and its final checkpoint extends like an
        uninterrupted run."""
        if self.global_step >= self.cfg.run.total_steps:
            return None
        return self._start_segment()

    def _start_segment(self) -> np.ndarray:
        obs, _ = self.envs.reset(seed=segment_seed(self.cfg.run.seed, self.segment))
        self.segment_started = True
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


SUCCESS_MARK = 0.95  # the policy record notes the first periodic evaluation at or above this C1 rate
BEST_STEM = "best"  # run_dir/best.json: the networks run.keep_best keeps
RUN_OUTPUTS = ("policy.json", "policy.safetensors", f"{BEST_STEM}.json", f"{BEST_STEM}.safetensors",
               "metrics.csv", "config.json", "checkpoints", "tb")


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


__all__ = ["BEST_STEM", "CHECKPOINT_FORMAT", "RUN_OUTPUTS", "Checkpoint", "MetricsLog", "RunBase", "check_new_run_dir",
           "checkpoint_config", "choose_num_threads", "configure_torch", "load_checkpoint", "machine_description",
           "read_kept_policy", "resolve_device", "restore_kept_policy", "segment_seed", "training_record",
           "write_checkpoint", "write_kept_policy"]
