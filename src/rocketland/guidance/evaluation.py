"""Fly :class:`GfoldController` in ``RocketLanding-v0`` and measure it against the optimum.

``evaluate_gfold(cases=100, seed=0)`` resets the env with seeds ``seed, seed+1, ...`` (the
env's own Table-2 sampler), lands each case, and compares the propellant used with the
fuel-optimal propellant of the same start state under the planner's model
(:func:`rocketland.guidance.optimal_propellant`, drag-free, constant gravity, full engine).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from rocketland.guidance.config import GuidanceConfig
from rocketland.guidance.controller import GfoldController, VehicleData
from rocketland.guidance.fuel_optimal import solve_fuel_optimal


@dataclass
class LandingResult:
    seed: int
    success: bool
    success_5m: bool
    end_reason: str
    landing_error_m: float
    touchdown_velocity: tuple[float, float, float]
    touchdown_euler_deg: tuple[float, float, float]
    flight_time_s: float
    propellant_kg: float
    optimal_propellant_kg: float
    fuel_ratio: float
    fallback_steps: int
    solves: int
    """Convex programs solved during the landing."""
    replans: int
    """Re-plans (each an edge search of several solves)."""
    wall_time_s: float


def make_env(**env_kwargs: Any):
    import gymnasium as gym

    import rocketland  # noqa: F401  (registers the env)

    return gym.make("rocketland/RocketLanding-v0", **env_kwargs)


def optimum_for(state: dict[str, Any], env_config: Any) -> float:
    """Fuel-optimal propellant (kg) from ``state`` with the full engine (no reserve)."""
    vehicle = VehicleData.from_env_config(env_config)
    config = GuidanceConfig(thrust_min_n=vehicle.thrust_min_n, thrust_max_n=vehicle.thrust_max_n,
                            isp_s=vehicle.isp_s, dry_mass_kg=vehicle.dry_mass_kg,
                            gravity=vehicle.gravity)
    sol = solve_fuel_optimal(state["position"], state["velocity"], float(state["mass"]), config)
    return sol.propellant_kg if sol.feasible else math.inf


def fly(env, controller: GfoldController, seed: int | None = None,
        initial_state: dict[str, Any] | None = None, thrust_error: float = 0.0,
        record: bool = False) -> tuple[LandingResult, list[dict[str, Any]]]:
    """One landing. ``thrust_error`` scales the commanded throttle the env receives by
    (1 + thrust_error) (an unmodelled engine error, e.g. -0.03), clipped to the engine range."""
    options = {"initial_state": initial_state} if initial_state is not None else None
    t0 = time.perf_counter()
    _, info = env.reset(seed=seed, options=options)
    start = info["state"]
    controller.reset(start)
    vehicle = controller.vehicle
    trace: list[dict[str, Any]] = []
    fallback_steps = 0
    solves_before = len(controller.solve_times_s)
    terminated = truncated = False
    while not (terminated or truncated):
        action = controller.act(info["state"])
        if controller.phase == "fallback":
            fallback_steps += 1
        if thrust_error:
            half = 0.5 * (vehicle.thrust_max_n - vehicle.thrust_min_n)
            mid = 0.5 * (vehicle.thrust_max_n + vehicle.thrust_min_n)
            thrust = (half * action[0] + mid) * (1.0 + thrust_error)
            action = action.copy()
            action[0] = np.clip((thrust - mid) / half, -1.0, 1.0)
        if record:
            trace.append({"time": info["time"], **{k: np.array(v) for k, v in
                                                   info["state"].items()},
                          "action": action.copy(), "phase": controller.phase})
        _, _, terminated, truncated, info = env.step(action)
    final = info["state"]
    point = np.asarray(info.get("landing_point", [final["position"][0], final["position"][2]]))
    used = float(start["mass"] - final["mass"])
    optimum = optimum_for(start, env.unwrapped.config)
    result = LandingResult(
        seed=-1 if seed is None else int(seed),
        success=bool(info.get("success", False)),
        success_5m=bool(info.get("success_5m", False)),
        end_reason=str(info.get("end_reason", "time_limit" if truncated else "")),
        landing_error_m=float(np.hypot(point[0], point[1])),
        touchdown_velocity=tuple(float(x) for x in final["velocity"]),
        touchdown_euler_deg=tuple(float(x) for x in final["euler_deg"]),
        flight_time_s=float(info["time"]),
        propellant_kg=used,
        optimal_propellant_kg=optimum,
        fuel_ratio=used / optimum if np.isfinite(optimum) else math.nan,
        fallback_steps=fallback_steps,
        solves=len(controller.solve_times_s) - solves_before,
        replans=len(controller.replan_log),
        wall_time_s=time.perf_counter() - t0,
    )
    return result, trace


def summarize(results: list[LandingResult]) -> dict[str, Any]:
    errors = np.array([r.landing_error_m for r in results])
    ratios = np.array([r.fuel_ratio for r in results])
    return {
        "cases": len(results),
        "success_c1": int(sum(r.success for r in results)),
        "success_5m": int(sum(r.success_5m for r in results)),
        "mean_landing_error_m": float(np.mean(errors)),
        "max_landing_error_m": float(np.max(errors)),
        "median_fuel_ratio": float(np.nanmedian(ratios)),
        "max_fuel_ratio": float(np.nanmax(ratios)),
        "median_propellant_kg": float(np.median([r.propellant_kg for r in results])),
        "median_optimal_propellant_kg": float(np.median([r.optimal_propellant_kg
                                                         for r in results])),
        "end_reasons": {reason: sum(r.end_reason == reason for r in results)
                        for reason in sorted({r.end_reason for r in results})},
        "max_touchdown_vertical_speed": float(max(abs(r.touchdown_velocity[1])
                                                  for r in results)),
        "max_touchdown_horizontal_speed": float(max(math.hypot(r.touchdown_velocity[0],
                                                               r.touchdown_velocity[2])
                                                    for r in results)),
        "cases_with_fallback": int(sum(r.fallback_steps > 0 for r in results)),
    }


def evaluate_gfold(cases: int = 100, seed: int = 0, thrust_error: float = 0.0,
                   env_kwargs: dict[str, Any] | None = None,
                   controller_settings: dict[str, Any] | None = None,
                   verbose: bool = False) -> tuple[dict[str, Any], list[LandingResult],
                                                   list[float]]:
    """Land ``cases`` seeded Table-2 starts; returns (summary, per-case results, solve times)."""
    env = make_env(**(env_kwargs or {}))
    controller = GfoldController(env.unwrapped.config, **(controller_settings or {}))
    results = []
    for i in range(cases):
        result, _ = fly(env, controller, seed=seed + i, thrust_error=thrust_error)
        results.append(result)
        if verbose:
            print(_format(result), flush=True)
    env.close()
    return summarize(results), results, list(controller.solve_times_s)


def _format(r: LandingResult) -> str:
    v = r.touchdown_velocity
    return (f"seed {r.seed:4d} {'OK ' if r.success else 'BAD'} {r.end_reason:20s} "
            f"err {r.landing_error_m:5.2f} m  v=({v[0]:5.2f},{v[1]:5.2f},{v[2]:5.2f})  "
            f"fuel {r.propellant_kg:6.0f} kg / opt {r.optimal_propellant_kg:6.0f} = "
            f"{r.fuel_ratio:5.3f}  t {r.flight_time_s:4.1f} s  fallback {r.fallback_steps}")


__all__ = ["LandingResult", "evaluate_gfold", "fly", "make_env", "optimum_for", "summarize",
           "asdict"]
