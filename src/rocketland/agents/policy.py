"""Deployable policy files: ``policy.safetensors`` (weights) + ``policy.json`` (description).

``policy.json`` holds the algorithm, observation/action dimensions, network widths, the
action bounds, the environment id and keyword arguments, so a policy can be rebuilt and run
without the training code's state. Loading never unpickles anything.
"""

from __future__ import annotations

import json
import math
import stat
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save

from rocketland.agents.config import ALGOS, SD3_ACTION_SELECTIONS
from rocketland.agents.core import OffPolicyAgent, sd3_select_action
from rocketland.agents.networks import Actor, Critic
from rocketland.agents.ppo import PPOActor
from rocketland.io import atomic_write_bytes

POLICY_FORMAT = "rocketland-policy/1"


def atomic_save_safetensors(tensors: dict[str, torch.Tensor], path: Path,
                            metadata: dict[str, str] | None = None) -> None:
    data = save({k: v.contiguous() for k, v in tensors.items()}, metadata=metadata)
    atomic_write_bytes(path, data)


def load_safetensors(path: Path) -> dict[str, torch.Tensor]:
    """safetensors.load_file with a clear ValueError for truncated or corrupted files."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, RuntimeError, ValueError) as exc:
        raise ValueError(f"{path} is not a readable safetensors file "
                         f"(truncated or corrupted?): {exc}") from exc


SELECTION_RULES = {"higher_critic": "actor of the pair whose own critic values its action higher",
                   "first_actor": "actor 1 alone"}


def save_policy(agent: OffPolicyAgent, run_dir: str | Path, *, env_id: str,
                env_kwargs: dict[str, Any], action_low: np.ndarray,
                action_high: np.ndarray, training: dict[str, Any] | None = None,
                stem: str = "policy") -> Path:
    """Write ``run_dir/STEM.safetensors`` and ``run_dir/STEM.json`` (with ``training``, the
    record of how it was trained, when given); returns the json path."""
    run_dir = Path(run_dir)
    # cloned: the file must not share memory with the live networks
    tensors = {f"{name}.{k}": v.detach().cpu().clone()
               for name, module in agent.policy_modules().items()
               for k, v in module.state_dict().items()}
    atomic_save_safetensors(tensors, run_dir / f"{stem}.safetensors")
    meta = {
        "format": POLICY_FORMAT,
        "algo": agent.algo,
        "obs_dim": agent.obs_dim,
        "act_dim": agent.act_dim,
        "hidden_sizes": list(agent.cfg.hidden_sizes),
        "actor_hidden_sizes": list(agent.cfg.actor_widths),
        "action_low": np.asarray(action_low, dtype=float).tolist(),
        "action_high": np.asarray(action_high, dtype=float).tolist(),
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "weights": f"{stem}.safetensors",
        "selection_rule": SELECTION_RULES[agent.cfg.action_selection] if agent.algo == "sd3" else "single actor",
    }
    if agent.algo == "sd3":
        meta["action_selection"] = agent.cfg.action_selection
    if training is not None:
        meta["training"] = training
    path = run_dir / f"{stem}.json"
    atomic_write_bytes(path, (json.dumps(meta, indent=2) + "\n").encode())
    return path


class LoadedPolicy:
    """Deterministic callable ``policy(obs[N, obs_dim]) -> actions[N, act_dim]`` in env units."""

    def __init__(self, meta: dict[str, Any], tensors: dict[str, torch.Tensor]):
        self.meta = meta
        self.algo = meta["algo"]
        self.obs_dim, self.act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
        hidden = [int(h) for h in meta["hidden_sizes"]]  # the critics'
        actor_hidden = [int(h) for h in meta.get("actor_hidden_sizes", hidden)]  # older files: same
        self.actor_hidden_sizes = actor_hidden
        names = (("actor1", "actor2", "critic1", "critic2") if self.algo == "sd3"
                 else ("actor",))
        self.nets: dict[str, torch.nn.Module] = {}
        for name in names:
            cls = Actor if name.startswith("actor") else Critic
            if self.algo == "ppo":
                cls = PPOActor
            prefix = f"{name}."
            # networks of a run with agent.obs_normalization carry its statistics
            baked = ({"obs_norm": f"{prefix}obs_norm.mean" in tensors}
                     if cls in (Actor, Critic) else {})
            net = cls(self.obs_dim, self.act_dim, actor_hidden if cls is Actor else hidden, **baked)
            net.load_state_dict({k[len(prefix):]: v for k, v in tensors.items()
                                 if k.startswith(prefix)})
            net.eval().requires_grad_(False)
            self.nets[name] = net
        # files from before agent.action_selection used SD3's own rule
        self.action_selection = str(meta.get("action_selection", "higher_critic"))
        if self.algo == "sd3" and self.action_selection not in SD3_ACTION_SELECTIONS:
            raise ValueError(f"action_selection must be one of {SD3_ACTION_SELECTIONS}, "
                             f"got {self.action_selection!r}")
        self.low = np.asarray(meta["action_low"], dtype=np.float32)
        self.high = np.asarray(meta["action_high"], dtype=np.float32)
        self.env_id, self.env_kwargs = meta.get("env_id"), meta.get("env_kwargs", {})

    @torch.no_grad()
    def normalized(self, obs: np.ndarray) -> np.ndarray:
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim))
        if self.algo == "sd3":
            action = sd3_select_action([self.nets["actor1"], self.nets["actor2"]],
                                       [self.nets["critic1"], self.nets["critic2"]], obs_t,
                                       self.action_selection)
        else:
            action = self.nets["actor"](obs_t)
        return action.numpy()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        a = self.normalized(obs)
        return (self.low + (a + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)


def load_policy(path: str | Path) -> LoadedPolicy:
    """Load ``policy.json`` (or the run directory holding it) into a deterministic callable."""
    path = Path(path)
    if path.is_dir():
        path = path / "policy.json"
    if path.suffix == ".safetensors":
        path = path.with_suffix(".json")
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    if not path.is_file():
        raise ValueError(f"{path}: not a regular file")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(meta, dict):
            raise ValueError(f"must hold a JSON object, got {type(meta).__name__}")
        if meta.get("format") != POLICY_FORMAT:
            raise ValueError(f"format is {meta.get('format')!r}, expected {POLICY_FORMAT!r}")
        _check_interface(meta)
        tensors = load_safetensors(weights_path(path, meta.get("weights")))
        return LoadedPolicy(meta, tensors)
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, RuntimeError,
            ValueError) as exc:
        raise ValueError(f"{path}: not a valid rocketland policy: {exc}") from exc


def weights_path(policy_json: Path, weights: Any) -> Path:
    """The weights file a policy file names: a relative path that resolves (symbolic links
    followed) inside the policy file's own folder, to a regular file. Anything else (an
    absolute path, ``..``, a link out of the folder, a FIFO or device) is refused before it
    is opened."""
    if not isinstance(weights, str) or not weights:
        raise ValueError(f"'weights' must name a file beside the policy file, got {weights!r}")
    folder = policy_json.parent.resolve()
    target = (folder / weights).resolve()
    if Path(weights).is_absolute() or not target.is_relative_to(folder):
        raise ValueError(f"'weights' = {weights!r} resolves to {target}, outside the policy's "
                         f"folder {folder}; it must be a file in that folder")
    if not target.exists():
        raise FileNotFoundError(f"weights file {target} does not exist")
    if not stat.S_ISREG(target.stat().st_mode):
        raise ValueError(f"weights file {target} is not a regular file")
    return target


def _check_interface(meta: dict[str, Any]) -> None:
    """Algorithm, dimensions and action bounds: a known algorithm, integers, and finite
    bounds of the right length."""
    if meta.get("algo") not in ALGOS:
        raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {meta.get('algo')!r}")
    for key in ("obs_dim", "act_dim"):
        value = meta.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 100_000:
            raise ValueError(f"{key} must be an integer in [1, 100000], got {value!r}")
    for key in ("action_low", "action_high"):
        bounds = meta.get(key)
        if (not isinstance(bounds, list) or len(bounds) != meta["act_dim"]
                or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                           for v in bounds)):
            raise ValueError(f"{key} must be {meta['act_dim']} finite numbers, got {bounds!r}")
    if not all(lo < hi for lo, hi in zip(meta["action_low"], meta["action_high"], strict=True)):
        raise ValueError(f"action_low must be below action_high, got {meta['action_low']} "
                         f"and {meta['action_high']}")
    if not isinstance(meta.get("env_kwargs", {}), dict):
        raise ValueError(f"env_kwargs must be a JSON object, got {meta.get('env_kwargs')!r}")

