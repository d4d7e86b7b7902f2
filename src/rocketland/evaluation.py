"""Evaluate controllers on the same seeded Table-2 cases and compare with the paper.

>>> from rocketland.evaluation import evaluate, evaluation_cases
>>> cases = evaluation_cases(5, seed=0)                        # doctest: +SKIP
>>> results = evaluate(["gfold"], cases)                      # doctest: +SKIP

A controller is anything with ``reset(info)`` and ``act(obs, info) -> action``; see
:func:`make_controller` for the named ones (the shipped policies and the guidance baseline).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from rocketland.envs import ENV_ID, TERM_NAMES, LandingConfig, LandingTask, RewardParams
from rocketland.envs.reward import FIELD_SHAPE
from rocketland.rollout import fly_first_episodes
from rocketland.shipped import CONTROLLERS, IMITATION_MARK, SHIPPED_POLICIES

RESULTS_SCHEMA_VERSION = "rocketland-results/1"
REWARD_TERMS = TERM_NAMES  # the paper's six, then the training terms (off by default)
FIGURE_CASE = 25  # the paper's Figures 6-8 show "the 26th trajectory"
MAX_EPISODES = 10_000  # cases per evaluation (100 take minutes; the trajectories stay in memory)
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
    policy_env: bool = False  # flown in its own file's env (--policy-env), not the evaluation's
    env_differences: list[str] = field(default_factory=list)

    def reset(self, info: dict[str, Any]) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self._forward()(np.asarray(obs, dtype=np.float32)[None, :])[0]

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions for N observations at once, each row equal bit for bit to :meth:`act` on
        that row alone: one batched forward of
        :class:`~rocketland.agents.invariant.BatchInvariantPolicy` (a policy that is not a
        policy file's MLPs is called row by row)."""
        return self._forward()(np.asarray(obs, dtype=np.float32))

    def _forward(self) -> Any:
        if getattr(self, "_invariant", None) is None:
            from rocketland.agents.invariant import BatchInvariantPolicy

            try:
                self._invariant = BatchInvariantPolicy(self.policy)
            except TypeError:  # any other callable: exact by calling it on one row at a time
                self._invariant = RowByRowPolicy(self.policy)
        return self._invariant


class RowByRowPolicy:
    """``policy`` called on one row at a time: what a batch gives equals the one-row calls
    for any callable (slow; the policy files' networks have a batched exact form)."""

    def __init__(self, policy: Any):
        self.policy = policy

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        return np.concatenate([np.asarray(self.policy(obs[i:i + 1])) for i in range(obs.shape[0])])


@dataclass
class GuidanceController:
    """The convex-guidance baseline (:class:`rocketland.guidance.GfoldController`)."""

    name: str = "gfold"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    source: str = "rocketland.guidance.GfoldController"

    settings: dict[str, Any] = field(default_factory=dict)  # guidance ControllerSettings fields

    def __post_init__(self) -> None:
        from rocketland.guidance.controller import GfoldController

        self.controller = GfoldController(LandingConfig.from_kwargs(**self.env_kwargs), **self.settings)
        self._fallback_steps = self._solves_before = 0

    def reset(self, info: dict[str, Any]) -> None:
        # the state estimate where the env has navigation or vehicle errors on (the guidance
        # sees what a controller may see), else the true state
        self.controller.reset(info.get("estimate", info["state"]))
        self._fallback_steps, self._solves_before = 0, len(self.controller.solve_times_s)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        action = self.controller.act(info.get("estimate", info["state"]))
        self._fallback_steps += self.controller.phase == "fallback"
        return action

    def episode_extras(self) -> dict[str, Any]:
        """The guidance's own account of the episode just flown (:attr:`Episode.extras`)."""
        return {"solves": len(self.controller.solve_times_s) - self._solves_before,
                "replans": len(self.controller.replan_log), "fallback_steps": int(self._fallback_steps)}


def shipped_policy_path(name: str) -> Path:
    return Path(str(resources.files("rocketland") / "policies" / f"{name}.json"))


# What a policy file's env_kwargs may hold, for an evaluation on Table-2 cases:
# the observation mode is part of the policy (what it sees) and is taken from the file;
# these are training choices and are ignored (the evaluation scores with the env's default
# reward, Table-2 starts, default failure limits and time limit);
TRAINING_ONLY_KEYS = ("reward", "initial", "failure", "max_episode_steps", "disturbances")
# everything else (dt, substeps, vehicle, forces, aero, site, success and the shortcuts drag,
# earth_rotation, gravity, gimbal_max_deg, dry_mass) is the judge's: a file that differs from
# the evaluation env there is refused, unless --policy-env (policy_env=True) flies it in its own.
JUDGE_FIELDS = ("dt", "substeps", "vehicle", "forces", "aero", "site", "success")
POLICY_ENV_MARK = "+policy-env"  # suffix of a controller flown in its own file's env
# The "field" observation holds the velocity error to the tracking field and the offset from
# the field's thrust direction, whose shape the reward table sets: a field policy is evaluated
# with its own field. The paper's reward puts no weight on the terms these keys shape, so the
# score is the same as without them.
FIELD_SHAPE_KEYS = FIELD_SHAPE


def policy_env_differences(env_kwargs: dict[str, Any]) -> list[str]:
    """Where ``env_kwargs`` (a policy file's) differ from the evaluation env in physics, time
    step or success criteria: ``"field = file value (evaluation: value)"`` each."""
    judged = {k: v for k, v in env_kwargs.items() if k not in (*TRAINING_ONLY_KEYS, "observation")}
    try:
        config = LandingConfig.from_kwargs(**judged)
    except ValueError as exc:
        raise ValueError(f"env_kwargs: {exc}") from exc
    reference = LandingConfig()
    out = []
    for name in JUDGE_FIELDS:
        mine, theirs = getattr(config, name), getattr(reference, name)
        if dataclasses.is_dataclass(mine):
            for f in dataclasses.fields(mine):
                a, b = getattr(mine, f.name), getattr(theirs, f.name)
                if a != b:
                    out.append(f"{name}.{f.name} = {a!r} (evaluation: {b!r})")
        elif mine != theirs:
            out.append(f"{name} = {mine!r} (evaluation: {theirs!r})")
    return out


def load_policy_controller(path: str | Path, name: str | None = None,
                           policy_env: bool = False) -> PolicyController:
    """Load a policy file; a missing or corrupt file raises a clear error (no code runs).

    The controller flies the evaluation env with the file's observation mode. A file whose
    ``env_kwargs`` change the physics, the time step or the success criteria is refused,
    with the differences listed, unless ``policy_env`` (``--policy-env``): then it flies the
    file's own env (its reward, start ranges, failure limits and time limit still the
    evaluation's) and the result says so. Training-only entries (reward, initial-state
    curriculum, failure limits, time limit) are ignored, except the shape of the tracking
    field that a ``"field"`` observation reads (:data:`FIELD_SHAPE_KEYS`)."""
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
    description = policy.meta
    if description.get("env_id", ENV_ID) != ENV_ID:
        raise ValueError(f"policy file {path} was trained on {description.get('env_id')!r}; "
                         f"the evaluation flies {ENV_ID}")
    file_kwargs = dict(description.get("env_kwargs") or {})
    differences = policy_env_differences(file_kwargs)
    if differences and not policy_env:
        raise ValueError(f"policy file {path}: its env_kwargs differ from the evaluation env: "
                         f"{'; '.join(differences)}. The evaluation scores every controller on "
                         "the same rocket; pass --policy-env to fly it in its own env instead "
                         "(the results then say so)")
    env_kwargs = {k: v for k, v in file_kwargs.items()
                  if k == "observation" or (policy_env and k not in TRAINING_ONLY_KEYS)}
    if file_kwargs.get("observation") == "field" and isinstance(file_kwargs.get("reward"), dict):
        shape = {k: v for k, v in file_kwargs["reward"].items()
                 if k in FIELD_SHAPE_KEYS or k in RewardParams.retired}  # retired: refused unless no-op
        if shape:
            env_kwargs["reward"] = shape
    task = LandingTask(LandingConfig.from_kwargs(**env_kwargs))
    if task.obs_dim != policy.obs_dim:
        raise ValueError(f"policy file {path}: obs_dim {policy.obs_dim} does not match the "
                         f"{task.config.observation!r} observation ({task.obs_dim} numbers)")
    if policy.act_dim != 3:
        raise ValueError(f"policy file {path}: act_dim {policy.act_dim}, the rocket takes 3")
    label = str(name or _default_label(description, path))
    own_env = bool(policy_env and differences)
    if own_env:
        label += POLICY_ENV_MARK  # in every table, file and figure legend
    return PolicyController(name=label, policy=policy, env_kwargs=env_kwargs, source=str(path),
                            policy_env=own_env, env_differences=differences)


def _default_label(description: dict[str, Any], path: Path) -> str:
    """A policy file's name in tables: its algorithm, marked ``-dagger`` where its training
    record shows a teacher (an imitation clone is not an agent that learned alone)."""
    label = str(description.get("algo") or path.stem)
    training = description.get("training")
    if isinstance(training, dict) and (training.get("imitation") or training.get("teacher")):
        label += IMITATION_MARK
    return label


def make_controller(name: str) -> Controller:
    """``"gfold"`` or a shipped policy name (``"ppo"``, ``"sd3-dagger"``, ...)."""
    if name == "gfold":
        return GuidanceController()
    if name in SHIPPED_POLICIES:
        path = shipped_policy_path(name)
        if not path.exists():
            raise FileNotFoundError(
                f"no shipped {name} policy in this installation ({path}); train one with "
                f"`rocketland train --algo {name.split('-')[0]}` and pass --policy")
        controller = load_policy_controller(path, name=name)
        if controller.policy.algo != name.split("-")[0]:
            raise ValueError(f"the shipped {name} policy file {path} holds a "
                             f"{controller.policy.algo} policy; reinstall the package's policies")
        return controller
    raise ValueError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)} (or --policy PATH)")


def available_shipped_controllers() -> list[str]:
    names = [n for n in SHIPPED_POLICIES if shipped_policy_path(n).exists()]
    return [*names, "gfold"]


# --------------------------------------------------------------------------------------------
def evaluation_cases(n: int, seed: int = 0, ranges: Any = None) -> list[dict[str, list[float] | float]]:
    """``n`` start states drawn from paper Table 2 with one generator seeded by ``seed``."""
    if not isinstance(n, int) or not 1 <= n <= MAX_EPISODES:
        raise ValueError(f"episodes must be an integer in [1, {MAX_EPISODES}], got {n!r}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    task = LandingTask(LandingConfig() if ranges is None else LandingConfig(initial=ranges))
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
    extras: dict[str, Any] = field(default_factory=dict)  # the controller's own account, if any


def run_episode(controller: Controller, case: dict | None, env: gym.Env | None = None,
                seed: int | None = None, on_step: Any = None) -> Episode:
    """Fly one case to its end (touchdown, failure or the time limit): the one single-env
    episode loop, of the evaluation, the guidance benchmark and imitation's labelled flights
    (its vector-env twin, for a policy's cases at once and the periodic evaluation during
    training, is :func:`rocketland.rollout.fly_first_episodes`).

    ``case = None`` lets the env draw the start from ``seed`` (its own start distribution);
    ``on_step(obs, action, reward, next_obs, terminated, truncated, info)``, when given, sees
    every transition (imitation records them with the teacher's labels)."""
    env = env or gym.make(ENV_ID, **controller.env_kwargs)
    obs, info = env.reset(seed=seed, options=None if case is None else {"initial_state": case})
    if case is None:
        case = {k: (float(v) if k == "mass" else [float(x) for x in v]) for k, v in info["state"].items()}
    controller.reset(info)
    times, states, actions = [0.0], [_flat_state(info["state"])], []
    sums = dict.fromkeys(REWARD_TERMS, 0.0)
    total, steps = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated):
        action = np.asarray(controller.act(obs, info), dtype=np.float64)
        before = obs
        obs, reward, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(before, action, reward, obs, terminated, truncated, info)
        steps += 1
        total += reward
        for k, v in info["reward_terms"].items():
            sums[k] += v
        times.append(info["time"])
        states.append(_flat_state(info["state"]))
        actions.append(np.clip(action, -1, 1))
    if terminated:
        success, success_5m, reason = info["success"], info["success_5m"], info["end_reason"]
    else:
        success, success_5m, reason = False, False, "time_limit"
    record = _episode_record(case, states[-1], success, success_5m, reason, info["time"], steps, total, sums)
    extras = controller.episode_extras() if hasattr(controller, "episode_extras") else {}
    trajectory = {"time": np.asarray(times), "state": np.asarray(states),
                  "action": np.asarray(actions).reshape(-1, 3)}
    return Episode(record, trajectory, extras)


def with_optimum(record: dict[str, Any], optimum: float) -> dict[str, Any]:
    """``record`` with the case's fuel optimum and its propellant's ratio to it (nan where no
    landing is feasible)."""
    record["optimal_propellant_kg"] = optimum
    record["propellant_ratio"] = (record["propellant_kg"] / optimum
                                  if math.isfinite(optimum) and optimum > 0 else math.nan)
    return record


def _flat_state(s: dict) -> np.ndarray:
    return np.concatenate([s["position"], s["velocity"], s["euler_deg"], s["angular_velocity"], [s["mass"]]])


def _flat_states(states: np.ndarray) -> np.ndarray:
    """:func:`_flat_state` of (N, 14) physics states, one row each."""
    euler_deg = LandingTask.state_dict(states)["euler_deg"]
    return np.concatenate([states[:, 0:6], euler_deg, states[:, 10:14]], axis=1)


def _episode_record(case: dict, final: np.ndarray, success: bool, success_5m: bool, reason: str,
                    flight_time: float, steps: int, total: float, sums: dict[str, float]) -> dict:
    """One episode's record from its final flat state (:func:`_flat_state`)."""
    return {
        "initial_state": case,
        "success": bool(success),
        "success_5m": bool(success_5m),
        "end_reason": reason,
        "touched_down": reason.startswith("landed"),
        "landing_point": [float(final[0]), float(final[2])],
        "landing_error": float(np.hypot(final[0], final[2])),
        "touchdown_velocity": [float(x) for x in final[3:6]],
        "final_euler_deg": [float(x) for x in final[6:9]],
        "propellant_kg": float(case["mass"] - final[12]),
        "flight_time": float(flight_time),
        "steps": steps,
        "episode_return": float(total),
        "reward_terms_sum": sums,
        "reward_terms_mean": {k: v / max(steps, 1) for k, v in sums.items()},
    }


def _case_vector_env_class():
    from rocketland.envs import RocketLandingVectorEnv

    class CaseVectorEnv(RocketLandingVectorEnv):
        """The vector env with env i started at case i, and each env's last state kept from
        before an autoreset (``final_states``)."""

        def __init__(self, starts: np.ndarray, seeds: list[int] | None = None, **kwargs: Any):
            self._starts = starts
            self._first_reset = True
            super().__init__(len(starts), seed=0 if seeds is None else seeds, **kwargs)
            self.final_states = np.zeros_like(starts)

        def _reset_one(self, i: int) -> None:
            if not self._first_reset:
                self.final_states[i] = self._states[i]
            super()._reset_one(i)
            if self._first_reset:
                self._states[i] = self._starts[i]

        def reset(self, **kwargs: Any):
            self._first_reset = True
            out = super().reset(**kwargs)
            self._first_reset = False
            return out

    return CaseVectorEnv


def fly_batched(controller: PolicyController, cases: list[dict], progress: Any = None,
                seeds: list[int] | None = None) -> list[Episode]:
    """Fly every case at once in the vector env, one batched policy forward per step.

    Each episode equals :func:`run_episode`'s for the same case bit for bit: the vector env's
    transitions equal the single env's, and :meth:`PolicyController.act_batch` each row's
    one-row action. ``progress``: a tqdm bar advanced as episodes end.
    """
    config = LandingConfig.from_kwargs(**controller.env_kwargs)
    task = LandingTask(config)
    starts = np.stack([task.state_from_dict(case) for case in cases])
    venv = _case_vector_env_class()(starts, seeds, config=config)
    n = len(cases)
    flat0 = _flat_states(starts)
    times = [[0.0] for _ in range(n)]
    states = [[flat0[i]] for i in range(n)]
    actions: list[list[np.ndarray]] = [[] for _ in range(n)]
    sums = {k: np.zeros(n) for k in REWARD_TERMS}
    totals = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    records: list[dict | None] = [None] * n

    def record(action, reward, terminated, truncated, info, active):
        done = terminated | truncated
        current = venv.states
        current[done] = venv.final_states[done]
        flat = _flat_states(current)
        clipped = np.clip(action, -1, 1)
        steps[active] += 1
        totals[active] += reward[active]
        for k, v in info["reward_terms"].items():
            if k in sums:
                sums[k][active] += v[active]
        for i in np.flatnonzero(active):
            times[i].append(int(steps[i]) * config.dt)
            states[i].append(flat[i])
            actions[i].append(clipped[i])
            if not done[i]:
                continue
            if terminated[i]:
                success, success_5m, reason = info["success"][i], info["success_5m"][i], info["end_reason"][i]
            else:
                success, success_5m, reason = False, False, "time_limit"
            records[i] = _episode_record(cases[i], flat[i], success, success_5m, str(reason),
                                         times[i][-1], int(steps[i]), float(totals[i]),
                                         {k: float(sums[k][i]) for k in REWARD_TERMS})
            if progress is not None:
                progress.update()

    fly_first_episodes(lambda obs: np.asarray(controller.act_batch(obs), dtype=np.float64), venv, record)
    return [Episode(records[i], {"time": np.asarray(times[i]), "state": np.asarray(states[i]),
                                 "action": np.asarray(actions[i]).reshape(-1, 3)}) for i in range(n)]


# -- the process pool for the guidance controller and the per-case optimum ---------------------
_WORKER_CONTROLLERS: dict[str, Controller] = {}


def _worker_episode(env_kwargs_json: str, case: dict, seed: int | None = None) -> Episode:
    controller = _WORKER_CONTROLLERS.get(env_kwargs_json)
    if controller is None:
        controller = GuidanceController(env_kwargs=json.loads(env_kwargs_json))
        _WORKER_CONTROLLERS[env_kwargs_json] = controller
    return run_episode(controller, case, seed=seed)


def _worker_optimum(case: dict) -> float:
    return optimal_propellants([case])[0]


def _pool(workers: int):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # spawn: the parent may hold torch / OpenMP threads, which fork does not carry safely
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def default_workers() -> int:
    """Processes for the guidance controller's cases: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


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
    scenario: dict[str, Any] | None = None  # {"name", "level", "disturbances"} under a scenario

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
            **({"scenario": self.scenario} if self.scenario is not None else {}),
        }


def evaluate(controllers: list[Controller | str], cases: list[dict], *, seed: int = 0,
             progress: bool = True, optimal: list[float] | None = None, batched: bool = True,
             workers: int | None = None, seeds: list[int] | None = None) -> EvaluationResult:
    """Fly every controller on every case; returns records, summaries and trajectories.

    ``batched=True`` (default): a policy controller flies all cases at once in the vector env
    (:func:`fly_batched`), the guidance controller's cases and the per-case optimum are spread
    over ``workers`` processes (default: every core), while the policies fly. ``batched=False``
    flies every episode in turn through the single env (:func:`run_episode`). Both give the
    same records, bit for bit (``tests/test_evaluation.py``). ``seeds``: the env seed of each
    case (default: its index), which draws that case's disturbances where the controllers'
    env has any on (``docs/robustness.md``); every controller gets the same.
    """
    from tqdm.auto import tqdm

    resolved = [make_controller(c) if isinstance(c, str) else c for c in controllers]
    case_seeds = list(range(len(cases))) if seeds is None else [int(s) for s in seeds]
    if len(case_seeds) != len(cases):
        raise ValueError(f"seeds must have one entry per case ({len(cases)}), got {len(case_seeds)}")
    names = [c.name for c in resolved]
    if len(set(names)) != len(names):
        raise ValueError(f"controller names must be unique, got {names}")
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    pooled = [c for c in resolved if batched and isinstance(c, GuidanceController)]
    pool = _pool(workers) if pooled or (batched and optimal is None and workers > 1) else None
    futures: dict[str, list] = {}
    optimal_futures = None
    bars = {c.name: tqdm(total=len(cases), desc=f"{c.name:>6}", disable=not progress) for c in resolved}
    try:
        if pool is not None:
            for c in pooled:
                key = json.dumps(c.env_kwargs, sort_keys=True)
                futures[c.name] = [pool.submit(_worker_episode, key, case, case_seeds[i])
                                   for i, case in enumerate(cases)]
                for f in futures[c.name]:
                    f.add_done_callback(lambda _f, bar=bars[c.name]: bar.update())
            if optimal is None:
                optimal_futures = [pool.submit(_worker_optimum, case) for case in cases]
                bars["fuel optimum"] = tqdm(total=len(cases), desc="fuel optimum", disable=not progress)
                for f in optimal_futures:
                    f.add_done_callback(lambda _f, bar=bars["fuel optimum"]: bar.update())
        elif optimal is None:
            iterator = tqdm(cases, desc="fuel optimum", disable=not progress, leave=False)
            optimal = optimal_propellants(list(iterator))
        episodes: dict[str, list[Episode]] = {}
        for controller in resolved:
            if controller.name in futures:
                continue
            bar = bars[controller.name]
            if batched and isinstance(controller, PolicyController):
                episodes[controller.name] = fly_batched(controller, cases, progress=bar, seeds=seeds)
            else:
                env = gym.make(ENV_ID, **controller.env_kwargs)
                episodes[controller.name] = []
                for i, case in enumerate(cases):
                    episodes[controller.name].append(run_episode(controller, case, env, case_seeds[i]))
                    bar.update()
            bar.close()
        for name, fs in futures.items():
            episodes[name] = [f.result() for f in fs]
            bars[name].close()
        if optimal_futures is not None:
            optimal = [f.result() for f in optimal_futures]
    finally:
        for bar in bars.values():
            bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    out: dict[str, dict[str, Any]] = {}
    trajectories: dict[str, list[dict[str, np.ndarray]]] = {}
    for controller in resolved:
        records, trajs = [], []
        for i, episode in enumerate(episodes[controller.name]):
            rec = episode.record
            rec["case"] = i
            records.append(with_optimum(rec, optimal[i]))
            trajs.append(episode.trajectory)
        out[controller.name] = {"source": getattr(controller, "source", ""),
                                "env_kwargs": controller.env_kwargs,
                                "summary": summarize(records), "episodes": records}
        if getattr(controller, "policy_env", False):
            out[controller.name]["policy_env"] = True
            out[controller.name]["env_differences"] = list(controller.env_differences)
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
    header = (f"{'controller':<12} {'C1':>6} {'±5 m':>6} {'err m':>7} {'|mean| (x, z) m':>17} "
              f"{'std (x, z) m':>15} {'worst (x, z) m':>16} {'vy m/s':>7} {'vh m/s':>7} "
              f"{'fuel kg':>8} {'x opt':>6}")
    lines.append(header)
    lines.append("-" * len(header))
    for name, entry in result.controllers.items():
        s = entry["summary"]
        lines.append(
            f"{name:<12} {s['success_rate']:>6.0%} {s['success_5m_rate']:>6.0%} {s['landing_error_mean']:>7.2f} "
            f"{_pair(s['landing_point_mean_abs']):>17} {_pair(s['landing_point_std']):>15} "
            f"{_pair(s['landing_point_worst']):>16} {s['vertical_speed_mean']:>7.2f} "
            f"{s['horizontal_speed_mean']:>7.2f} {s['propellant_median_kg']:>8.0f} "
            f"{s['propellant_ratio_median']:>6.3f}")
        paper = PAPER_RESULTS.get(name)
        if paper:
            lines.append(f"{'  paper':<12} {'':>6} {'':>6} {'':>7} {_pair(paper['landing_mean_abs']):>17} "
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
        lines.append(f"  {name:<12} ours {ours}   paper {theirs}")
    own = {name: e for name, e in result.controllers.items() if e.get("policy_env")}
    for name, entry in own.items():
        lines.append("")
        lines.append(f"NOTE: {name} flew its policy file's own env (--policy-env), not the evaluation "
                     f"env: {'; '.join(entry.get('env_differences', []))}")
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


# -- the results folder as one set ------------------------------------------------------------
RESULT_FILES = ("results.json", "results.csv", "trajectories.npz")
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def _is_result_entry(path: Path, extra: tuple[str, ...] = ()) -> bool:
    return path.name in extra or (path.is_file() and (path.name in RESULT_FILES
                                                      or path.suffix in FIGURE_SUFFIXES))


def check_results_dir(out_dir: str | Path, force: bool = False, extra: tuple[str, ...] = ()) -> Path:
    """Check an output folder before any case is flown; returns it as an absolute path.

    It must be new, empty, or (with ``force``) an earlier evaluation's results folder (its
    results files and figures only, and the names in ``extra`` that a caller adds to the
    set, e.g. the report's; it is then replaced as a whole, so no old figure stays beside
    new results). Its parent folder must be writable. Anything else raises ``ValueError``
    naming the problem."""
    out = Path(os.path.abspath(out_dir))
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out_dir} exists and is not a directory")
    if out.is_dir():
        entries = sorted(out.iterdir())
        if entries:
            foreign = [p.name for p in entries if not _is_result_entry(p, extra)]
            if foreign or not (out / "results.json").is_file():
                shown = ", ".join(foreign[:5] or [p.name for p in entries[:5]])
                raise ValueError(f"--out {out_dir} holds files that are not an evaluation's results "
                                 f"({shown}); choose a new or empty folder")
            if not force:
                raise ValueError(f"--out {out_dir} holds earlier results; pass --force to replace "
                                 "them (the whole folder, its figures included)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
        os.rmdir(probe)
    except OSError as exc:
        raise ValueError(f"--out {out_dir}: cannot write in {out.parent}: {exc}") from exc
    return out


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux renameat2 RENAME_EXCHANGE); False where the
    system offers no such call."""
    import ctypes

    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def write_result_set(result: EvaluationResult, out_dir: str | Path, figures: Any = None,
                     force: bool = False, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """:func:`write_results` (and ``figures(folder) -> [paths]`` when given) into a temporary
    folder beside ``out_dir``, then moved into place in one step: a reader, or a kill at any
    moment, sees the old set or the new one, never a mix. An existing ``out_dir`` (allowed by
    :func:`check_results_dir`) is replaced whole. Returns the paths in their final place."""
    import shutil

    out = check_results_dir(out_dir, force, extra)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        paths: dict[str, Any] = dict(write_results(result, tmp))
        paths["figures"] = list(figures(tmp)) if figures is not None else []
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        if out.exists():
            if _exchange(tmp, out):
                shutil.rmtree(tmp)  # now the old set
            else:
                old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".old.tmp"))
                os.rmdir(old)
                os.rename(out, old)
                os.rename(tmp, out)
                shutil.rmtree(old)
        else:
            os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for stale in out.parent.glob(f".{out.name}.*.tmp"):  # left by a killed earlier evaluation
        shutil.rmtree(stale, ignore_errors=True)

    def moved(p: Any) -> Any:
        if isinstance(p, list):
            return [moved(x) for x in p]
        return out / Path(p).relative_to(tmp)

    return {k: moved(v) for k, v in paths.items()}
