"""Evaluate controllers on the same seeded Table-2 cases and compare with the paper.

>>> from rocketland.evaluation import evaluate, evaluation_cases
>>> cases = evaluation_cases(5, seed=0)                        # doctest: +SKIP
>>> results = evaluate(["gfold"], cases)                      # doctest: +SKIP

A controller is anything with ``reset(info)`` and ``act(obs, info) -> action``; see
:func:`make_controller` for the named ones (the shipped policies and the guidance baseline).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from rocketland.envs import ENV_ID, LandingConfig, LandingTask

RESULTS_SCHEMA_VERSION = "rocketland-results/1"
REWARD_TERMS = ("success", "fail", "fuel", "position", "velocity", "angle",  # the paper's
                "shaping", "tracking", "terminal", "attitude")  # optional, off by default
SHIPPED_POLICIES = ("sd3", "td3", "ddpg")
CONTROLLERS = (*SHIPPED_POLICIES, "gfold")
FIGURE_CASE = 25  # the paper's Figures 6-8 show "the 26th trajectory"
SCORING_KEYS = ("reward", "failure", "success", "initial", "max_episode_steps", "config")

# Paper Tables 4 and 5 (Li et al. 2023). The text lost the signs of Table 4, so the means are
# magnitudes; Table 5's components are reported as printed (magnitudes, per step).
PAPER_RESULTS: dict[str, dict[str, Any]] = {
    "sd3": {"landing_mean_abs": [1.074, 5.133], "landing_std": [4.173, 2.987],
            "landing_best": [0.217, 0.534], "landing_worst": [2.387, 9.976],
            "outcome": "all 100 inside the zone",
            "reward_terms": {"fuel": 0.118, "position": 0.368, "velocity": 0.469, "angle": 0.138}},
    "td3": {"landing_mean_abs": [5.795, 9.316], "landing_std": [8.746, 12.064],
            "landing_best": [2.316, 0.248], "landing_worst": [23.674, 25.946],
            "outcome": "lands, all points outside the zone",
            "reward_terms": {"fuel": 0.142, "position": 0.348, "velocity": 0.454, "angle": 0.135}},
    "ddpg": {"landing_mean_abs": [5.534, 16.955], "landing_std": [11.563, 17.219],
             "landing_best": [1.322, 1.549], "landing_worst": [13.712, 46.027],
             "outcome": "never touches down",
             "reward_terms": {"fuel": 0.147, "position": 0.318, "velocity": 0.441, "angle": 0.131}},
}


class Controller(Protocol):
    name: str
    env_kwargs: dict[str, Any]

    def reset(self, info: dict[str, Any]) -> None: ...

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray: ...


@dataclass
class PolicyController:
    """A trained actor (``policy.json`` + ``policy.safetensors``) as a controller."""

    name: str
    policy: Any
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def reset(self, info: dict[str, Any]) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return np.asarray(self.policy(np.asarray(obs, dtype=np.float32)[None, :]))[0]


@dataclass
class GuidanceController:
    """The convex-guidance baseline (:class:`rocketland.guidance.GfoldController`)."""

    name: str = "gfold"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    source: str = "rocketland.guidance.GfoldController"

    def __post_init__(self) -> None:
        from rocketland.guidance.controller import GfoldController

        self._controller = GfoldController(LandingConfig.from_kwargs(**self.env_kwargs))

    def reset(self, info: dict[str, Any]) -> None:
        self._controller.reset(info["state"])

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self._controller.act(info["state"])


def shipped_policy_path(name: str) -> Path:
    return Path(str(resources.files("rocketland") / "policies" / f"{name}.json"))


def load_policy_controller(path: str | Path, name: str | None = None) -> PolicyController:
    """Load a policy file; a missing or corrupt file raises a clear error (no code runs)."""
    from rocketland.agents import load_policy

    path = Path(path)
    if path.suffix != ".json":
        candidate = path.with_suffix(".json") if path.suffix else path / "policy.json"
        path = candidate
    if not path.exists():
        raise FileNotFoundError(f"policy file {path} does not exist")
    try:
        description = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"policy file {path} is not valid JSON: {exc}") from exc
    if not isinstance(description, dict):
        raise ValueError(f"policy file {path} must hold a JSON object")
    policy = load_policy(path)
    # the policy's interface (observation, time step, vehicle and physics) is kept; how the task
    # is scored (reward, failure limits, start ranges, time limit) is the evaluation's, the same
    # for every controller
    env_kwargs = {k: v for k, v in (description.get("env_kwargs") or {}).items()
                  if k not in SCORING_KEYS}
    label = name or description.get("algo") or path.stem
    return PolicyController(name=str(label), policy=policy, env_kwargs=dict(env_kwargs), source=str(path))


def make_controller(name: str) -> Controller:
    """``"gfold"`` or a shipped policy name (``"sd3"``, ``"td3"``, ``"ddpg"``)."""
    if name == "gfold":
        return GuidanceController()
    if name in SHIPPED_POLICIES:
        path = shipped_policy_path(name)
        if not path.exists():
            raise FileNotFoundError(
                f"no shipped {name} policy in this installation ({path}); train one with "
                f"`rocketland train --algo {name}` and pass --policy")
        return load_policy_controller(path, name=name)
    raise ValueError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)} (or --policy PATH)")


def available_shipped_controllers() -> list[str]:
    names = [n for n in SHIPPED_POLICIES if shipped_policy_path(n).exists()]
    return [*names, "gfold"]


# --------------------------------------------------------------------------------------------
def evaluation_cases(n: int, seed: int = 0) -> list[dict[str, list[float] | float]]:
    """``n`` start states drawn from paper Table 2 with one generator seeded by ``seed``."""
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {n!r}")
    task = LandingTask(LandingConfig())
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n):
        state = task.state_dict(task.sample_initial_state(rng)[None, :])
        cases.append({k: (float(v[0]) if k == "mass" else [float(x) for x in v[0]]) for k, v in state.items()})
    return cases


def optimal_propellants(cases: list[dict], env_kwargs: dict | None = None) -> list[float]:
    """Per-case fuel optimum of the guidance planner's model (constant effective gravity, no
    drag; see docs/guidance.md), in kg; ``nan`` where no landing is feasible."""
    from rocketland.guidance import GuidanceConfig, optimal_propellant

    config = GuidanceConfig.from_env_config(LandingConfig.from_kwargs(**(env_kwargs or {})))
    out = []
    for case in cases:
        value = optimal_propellant(case, config)
        out.append(value if math.isfinite(value) else math.nan)
    return out


@dataclass
class Episode:
    record: dict[str, Any]
    trajectory: dict[str, np.ndarray]


def run_episode(controller: Controller, case: dict, env: gym.Env | None = None) -> Episode:
    """Fly one case to its end (touchdown, failure or the time limit)."""
    env = env or gym.make(ENV_ID, **controller.env_kwargs)
    obs, info = env.reset(options={"initial_state": case})
    controller.reset(info)
    times, states, actions = [0.0], [_flat_state(info["state"])], []
    sums = dict.fromkeys(REWARD_TERMS, 0.0)
    total, steps = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated):
        action = np.asarray(controller.act(obs, info), dtype=np.float64)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total += reward
        for k, v in info["reward_terms"].items():
            sums[k] += v
        times.append(info["time"])
        states.append(_flat_state(info["state"]))
        actions.append(np.clip(action, -1, 1))
    final = info["state"]
    if terminated:
        success, success_5m, reason = info["success"], info["success_5m"], info["end_reason"]
    else:
        success, success_5m, reason = False, False, "time_limit"
    record = {
        "initial_state": case,
        "success": bool(success),
        "success_5m": bool(success_5m),
        "end_reason": reason,
        "touched_down": reason.startswith("landed"),
        "landing_point": [float(final["position"][0]), float(final["position"][2])],
        "landing_error": float(np.hypot(final["position"][0], final["position"][2])),
        "touchdown_velocity": [float(x) for x in final["velocity"]],
        "final_euler_deg": [float(x) for x in final["euler_deg"]],
        "propellant_kg": float(case["mass"] - final["mass"]),
        "flight_time": float(info["time"]),
        "steps": steps,
        "episode_return": float(total),
        "reward_terms_sum": sums,
        "reward_terms_mean": {k: v / max(steps, 1) for k, v in sums.items()},
    }
    trajectory = {"time": np.asarray(times), "state": np.asarray(states),
                  "action": np.asarray(actions).reshape(-1, 3)}
    return Episode(record, trajectory)


def _flat_state(s: dict) -> np.ndarray:
    return np.concatenate([s["position"], s["velocity"], s["euler_deg"], s["angular_velocity"], [s["mass"]]])


def summarize(records: list[dict]) -> dict[str, Any]:
    """Per-controller summary: success rates, Table 4, touchdown speeds, attitude, propellant
    and its ratio to the optimum, Table 5 (mean per-step reward components)."""
    n = len(records)
    points = np.array([r["landing_point"] for r in records])
    errors = np.array([r["landing_error"] for r in records])
    vel = np.array([r["touchdown_velocity"] for r in records])
    euler = np.array([r["final_euler_deg"] for r in records])
    attitude_error = np.abs(euler - np.array([-90.0, 0.0, 0.0]))
    propellant = np.array([r["propellant_kg"] for r in records])
    ratio = np.array([r["propellant_ratio"] for r in records], dtype=float)
    touched = np.array([r["touched_down"] for r in records])
    best, worst = int(np.argmin(errors)), int(np.argmax(errors))
    return {
        "episodes": n,
        "success_rate": float(np.mean([r["success"] for r in records])),
        "success_5m_rate": float(np.mean([r["success_5m"] for r in records])),
        "touchdown_rate": float(np.mean(touched)),
        "end_reasons": dict(Counter(r["end_reason"] for r in records)),
        "landing_point_mean": points.mean(axis=0),
        "landing_point_mean_abs": np.abs(points).mean(axis=0),
        "landing_point_std": points.std(axis=0),
        "landing_point_best": points[best],
        "landing_point_worst": points[worst],
        "landing_error_mean": float(errors.mean()),
        "landing_error_max": float(errors.max()),
        "vertical_speed_mean": float(np.abs(vel[:, 1]).mean()),
        "vertical_speed_max": float(np.abs(vel[:, 1]).max()),
        "horizontal_speed_mean": float(np.hypot(vel[:, 0], vel[:, 2]).mean()),
        "horizontal_speed_max": float(np.hypot(vel[:, 0], vel[:, 2]).max()),
        "attitude_error_mean_deg": attitude_error.mean(axis=0),
        "propellant_mean_kg": float(propellant.mean()),
        "propellant_median_kg": float(np.median(propellant)),
        "propellant_ratio_median": float(np.nanmedian(ratio)) if np.any(np.isfinite(ratio)) else math.nan,
        "propellant_ratio_mean": float(np.nanmean(ratio)) if np.any(np.isfinite(ratio)) else math.nan,
        "reward_terms_mean": {k: float(np.mean([r["reward_terms_mean"][k] for r in records]))
                              for k in REWARD_TERMS},
        "episode_return_mean": float(np.mean([r["episode_return"] for r in records])),
    }


@dataclass
class EvaluationResult:
    cases: list[dict]
    optimal: list[float]
    controllers: dict[str, dict[str, Any]]  # name -> {"source", "summary", "episodes"}
    trajectories: dict[str, list[dict[str, np.ndarray]]]
    seed: int

    def to_json(self) -> dict[str, Any]:
        return {
            "schema": RESULTS_SCHEMA_VERSION,
            "seed": self.seed,
            "episodes": len(self.cases),
            "environment": {"id": ENV_ID},
            "optimal_propellant_model": "3-DOF point mass, constant effective gravity (J2 + "
                                        "centrifugal at the pad), no drag, thrust 250-750 kN, tilt "
                                        "and glide-slope limits of the guidance planner (docs/guidance.md)",
            "paper": PAPER_RESULTS,
            "controllers": self.controllers,
        }


def evaluate(controllers: list[Controller | str], cases: list[dict], *, seed: int = 0,
             progress: bool = True, optimal: list[float] | None = None) -> EvaluationResult:
    """Fly every controller on every case; returns records, summaries and trajectories."""
    from tqdm.auto import tqdm

    resolved = [make_controller(c) if isinstance(c, str) else c for c in controllers]
    names = [c.name for c in resolved]
    if len(set(names)) != len(names):
        raise ValueError(f"controller names must be unique, got {names}")
    if optimal is None:
        iterator = tqdm(cases, desc="fuel optimum", disable=not progress, leave=False)
        optimal = optimal_propellants(list(iterator))
    out: dict[str, dict[str, Any]] = {}
    trajectories: dict[str, list[dict[str, np.ndarray]]] = {}
    for controller in resolved:
        env = gym.make(ENV_ID, **controller.env_kwargs)
        records, trajs = [], []
        bar = tqdm(total=len(cases), desc=f"{controller.name:>6}", disable=not progress)
        for i, case in enumerate(cases):
            episode = run_episode(controller, case, env)
            rec = episode.record
            rec["case"] = i
            rec["optimal_propellant_kg"] = optimal[i]
            rec["propellant_ratio"] = (rec["propellant_kg"] / optimal[i]
                                       if math.isfinite(optimal[i]) and optimal[i] > 0 else math.nan)
            records.append(rec)
            trajs.append(episode.trajectory)
            bar.update()
            bar.set_postfix(success=f"{np.mean([r['success'] for r in records]):.0%}")
        bar.close()
        out[controller.name] = {"source": getattr(controller, "source", ""),
                                "env_kwargs": controller.env_kwargs,
                                "summary": summarize(records), "episodes": records}
        trajectories[controller.name] = trajs
    return EvaluationResult(cases, optimal, out, trajectories, seed)


def to_jsonable_result(result: EvaluationResult) -> dict[str, Any]:
    """``results.json``'s content as plain Python (what :func:`write_results` writes)."""
    from rocketland.io import to_jsonable

    return to_jsonable(result.to_json())


# --------------------------------------------------------------------------------------------
def format_table(result: EvaluationResult) -> str:
    """The results table printed by ``rocketland evaluate`` (ours beside the paper's)."""
    lines = []
    header = (f"{'controller':<10} {'C1':>6} {'±5 m':>6} {'err m':>7} {'|mean| (x, z) m':>17} "
              f"{'std (x, z) m':>15} {'worst (x, z) m':>16} {'vy m/s':>7} {'vh m/s':>7} "
              f"{'fuel kg':>8} {'x opt':>6}")
    lines.append(header)
    lines.append("-" * len(header))
    for name, entry in result.controllers.items():
        s = entry["summary"]
        lines.append(
            f"{name:<10} {s['success_rate']:>6.0%} {s['success_5m_rate']:>6.0%} {s['landing_error_mean']:>7.2f} "
            f"{_pair(s['landing_point_mean_abs']):>17} {_pair(s['landing_point_std']):>15} "
            f"{_pair(s['landing_point_worst']):>16} {s['vertical_speed_mean']:>7.2f} "
            f"{s['horizontal_speed_mean']:>7.2f} {s['propellant_median_kg']:>8.0f} "
            f"{s['propellant_ratio_median']:>6.3f}")
        paper = PAPER_RESULTS.get(name)
        if paper:
            lines.append(f"{'  paper':<10} {'':>6} {'':>6} {'':>7} {_pair(paper['landing_mean_abs']):>17} "
                         f"{_pair(paper['landing_std']):>15} {_pair(paper['landing_worst']):>16}   "
                         f"({paper['outcome']})")
    lines.append("")
    lines.append("Table 5, mean reward components per step (fuel, pos, vel, angle):")
    for name, entry in result.controllers.items():
        t = entry["summary"]["reward_terms_mean"]
        ours = "/".join(f"{abs(t[k]):.3f}" for k in ("fuel", "position", "velocity", "angle"))
        paper = PAPER_RESULTS.get(name)
        theirs = "/".join(f"{paper['reward_terms'][k]:.3f}" for k in ("fuel", "position", "velocity", "angle")) \
            if paper else "-"
        lines.append(f"  {name:<8} ours {ours}   paper {theirs}")
    lines.append("")
    lines.append("End reasons: " + "; ".join(
        f"{name}: " + ", ".join(f"{k} {v}" for k, v in sorted(e["summary"]["end_reasons"].items()))
        for name, e in result.controllers.items()))
    return "\n".join(lines)


def _pair(v) -> str:
    return f"({float(v[0]):.2f}, {float(v[1]):.2f})"


def write_results(result: EvaluationResult, out_dir: str | Path) -> dict[str, Path]:
    """``results.json``, ``results.csv`` and ``trajectories.npz`` (all written atomically)."""
    import csv
    import io as _io

    from rocketland.io import atomic_write_bytes, atomic_write_json, atomic_write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "results.json", "csv": out / "results.csv", "npz": out / "trajectories.npz"}
    atomic_write_json(paths["json"], result.to_json())
    buffer = _io.StringIO()
    columns = ["controller", "case", "success", "success_5m", "end_reason", "landing_x", "landing_z",
               "landing_error", "touchdown_vx", "touchdown_vy", "touchdown_vz", "final_phi_deg",
               "final_psi_deg", "final_gamma_deg", "propellant_kg", "optimal_propellant_kg",
               "propellant_ratio", "flight_time", "episode_return",
               *[f"mean_{k}" for k in REWARD_TERMS]]
    writer = csv.writer(buffer)
    writer.writerow(columns)
    for name, entry in result.controllers.items():
        for r in entry["episodes"]:
            writer.writerow([name, r["case"], r["success"], r["success_5m"], r["end_reason"],
                             *r["landing_point"], r["landing_error"], *r["touchdown_velocity"],
                             *r["final_euler_deg"], r["propellant_kg"], r["optimal_propellant_kg"],
                             r["propellant_ratio"], r["flight_time"], r["episode_return"],
                             *[r["reward_terms_mean"][k] for k in REWARD_TERMS]])
    atomic_write_text(paths["csv"], buffer.getvalue())
    arrays = {}
    for name, trajs in result.trajectories.items():
        lengths = np.array([len(t["time"]) for t in trajs])
        arrays[f"{name}.offsets"] = np.concatenate([[0], np.cumsum(lengths)])
        arrays[f"{name}.time"] = np.concatenate([t["time"] for t in trajs])
        arrays[f"{name}.state"] = np.concatenate([t["state"] for t in trajs])
        # actions are one shorter than states: pad each episode with a NaN row
        arrays[f"{name}.action"] = np.concatenate(
            [np.vstack([t["action"], np.full((1, 3), np.nan)]) for t in trajs])
    buffer_b = _io.BytesIO()
    np.savez_compressed(buffer_b, **arrays)
    atomic_write_bytes(paths["npz"], buffer_b.getvalue())
    return paths
