"""G-FOLD-style model-predictive guidance with an attitude inner loop: a controller a GNC
engineer would fly in ``RocketLanding-v0``.

Three layers, outer to inner (reasons and measurements in ``docs/guidance.md``):

1. **Guidance (1 Hz).** The fuel-optimal program of :mod:`.fuel_optimal` re-solved from the
   measured position, velocity and mass. Each re-plan finds the shortest feasible time-to-go
   (the feasibility edge, by bisection around the previous one) and plans ``tf_margin_s``
   beyond it: the fuel optimum sits on that edge, where any disturbance leaves no plan, and
   drag keeps moving the edge as the vehicle falls slower than the drag-free model says. The
   planner's engine is ``thrust_reserve`` weaker than the real one at the top (and
   ``thrust_reserve_low`` stronger at the bottom) so the tracking loop keeps authority. Two
   MPC-only shaping constraints, both tried first and dropped if they make the problem
   infeasible: the tilt limit closes towards ``plan_terminal_tilt_deg`` over the last seconds,
   and the horizontal speed is capped by ``k y + floor``.
2. **Tracking (every step).** The plan's thrust acceleration at this instant plus PD feedback
   on the plan's position and velocity gives the commanded thrust vector.
3. **Attitude (every step).** The nose (body -x) is steered onto the commanded thrust by a
   rate-limited PD law on the body pitch/yaw axes, realised by the engine gimbal, the only
   torque source (``M = arm |T| [0, -cos dy sin dz, sin dy]``); roll has no actuator and is
   left alone. The throttle delivers the commanded vertical thrust along the current nose.

Terminal phase (below ``terminal_altitude_m`` or with less than ``terminal_time_s`` of plan):
a closed-form law, no solver: track the descent-rate profile ``-sqrt(v_td^2 + 2 a_t y)``
(never braking less than the constant deceleration that lands at ``touchdown_speed``) and an
over-damped horizontal PD law, tilt within ``min(terminal_tilt_deg, 3 + 0.3 y)`` degrees.

Fallback braking law (no feasible plan: infeasible start, out of envelope, solver failure):
the same law with the tilt limit ``command_tilt_deg``; it saturates at Tmax, so it brakes as
hard as the engine allows. A re-plan is tried every second. Nothing here raises on bad
guidance; ``last_status`` says what happened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from rocketland.fields import setting, validate
from rocketland.guidance.config import STANDARD_GRAVITY, GuidanceConfig
from rocketland.guidance.fuel_optimal import (
    Solution,
    get_program,
    solve_fuel_optimal,
)

EX = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True)
class ControllerSettings:
    """Tuning of :class:`GfoldController` (reasons in ``docs/guidance.md``); given as the
    controller's keyword arguments (``GuidanceController.settings`` in the evaluation)."""

    section: ClassVar[str] = "controller"

    nodes: int = setting(20, "intervals of the re-solved program (0.05-1 s each over a 20 s landing)",
                         lo=4, hi=200)
    resolve_period_s: float = setting(1.0, "s between re-solves", lo=0.0, hi=60.0, lo_open=True)
    tf_margin_s: float = setting(0.5, "s, landing epoch set this much later than the free-final-time "
                                 "optimum at reset", lo=0.0, hi=30.0)
    tf_extensions_s: tuple[float, ...] = setting(
        (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0), "s, offsets from the predicted edge tried in order, "
        "upwards when the prediction is infeasible, downwards (then on by the last offset) when "
        "it is feasible, until the edge is bracketed. The prediction (the previous edge moved "
        "as it moved at the last re-plan) is within 0.05 s on most re-plans, so small first "
        "offsets bracket it in one or two solves (3.1 solves per re-plan against 6.1 for "
        "(0.5, 1, 2, 4) and a 1 s downward walk from the unshifted guess; docs/guidance.md)",
        lo=0.0, hi=60.0, lo_open=True)
    edge_tolerance_s: float = setting(0.05, "s, bisection tolerance on the feasibility edge at each "
                                      "re-solve", lo=0.0, hi=math.inf, lo_open=True)
    thrust_reserve: float = setting(0.05, "planner's Tmax = (1 - reserve) Tmax: authority kept for "
                                    "feedback and thrust errors", lo=0.0, hi=0.5)
    thrust_reserve_low: float = setting(0.02, "planner's Tmin = (1 + reserve_low) Tmin, so feedback can "
                                        "also ask for less thrust", lo=0.0, hi=0.5)
    max_tilt_deg: float = setting(20.0, "deg, thrust tilt limit of the plan (SPEC section 11)", lo=0.0,
                                  hi=89.0)
    command_tilt_deg: float = setting(25.0, "deg, tilt limit of the commanded thrust (plan + feedback)",
                                      lo=0.0, hi=89.0)
    glide_slope_deg: float = setting(5.0, "deg: Table-2 starts sit at >= 74 deg elevation, so it only "
                                     "keeps plans from diving through the ground near the pad", lo=0.0,
                                     hi=89.0)
    touchdown_speed: float = setting(1.0, "m/s, vertical speed aimed for at y = 0: half C1's 2 m/s; "
                                     "landing at exactly 0 would never cross y = 0", lo=0.0, hi=10.0,
                                     lo_open=True)
    position_gain: float = setting(0.3, "1/s^2, tracking feedback on the plan's position", lo=0.0, hi=100.0)
    velocity_gain: float = setting(1.0, "1/s, tracking feedback on the plan's velocity", lo=0.0, hi=100.0)
    terminal_time_s: float = setting(2.0, "s, the terminal law takes over when the plan has less than "
                                     "this left ...", lo=0.0, hi=60.0)
    terminal_altitude_m: float = setting(30.0, "m, ... or below this height: the last re-solves have "
                                         "dt -> 0 and no slack", lo=0.0, hi=1000.0)
    terminal_rescue_altitude_m: float = setting(
        60.0, "m, below this a vehicle descending slower than the terminal profile (a hovering plan, "
        "whose re-plans ring against the attitude lag) is handed to the terminal law too", lo=0.0,
        hi=1000.0)
    terminal_tilt_deg: float = setting(10.0, "deg, the terminal law's tilt limit min(this, 3 + 0.3 y)",
                                       lo=0.0, hi=45.0)
    lateral_speed_per_height: float = setting(
        0.2, "1/s, plan constraint |v_h| <= k y + floor (0 disables): 21 m/s at 100 m", lo=0.0, hi=100.0)
    lateral_speed_floor: float = setting(1.0, "m/s, the floor of that cap (the plan ends at zero "
                                         "horizontal speed anyway)", lo=0.0, hi=100.0)
    plan_terminal_tilt_deg: float = setting(
        2.0, "deg, plan tilt limit over the terminal phase: the plan finishes its lateral work before "
        "the terminal law takes over", lo=0.0, hi=45.0)
    plan_close_time_s: float = setting(2.4, "s, the plan's tilt is held at plan_terminal_tilt_deg over "
                                       "its last this long", lo=0.0, hi=60.0)
    tilt_ramp_deg_per_s: float = setting(
        5.0, "deg/s, the plan's tilt limit opens from plan_terminal_tilt_deg at the terminal switch by "
        "this rate with time-to-go up to max_tilt_deg (large lateral moves early, upright arrival)",
        lo=0.0, hi=100.0)
    terminal_deceleration: float = setting(2.0, "m/s^2 of the terminal descent-rate profile "
                                           "v = -sqrt(v_td^2 + 2 a y)", lo=0.0, hi=20.0, lo_open=True)
    terminal_velocity_gain: float = setting(1.5, "1/s, vertical speed loop gain when slower than the "
                                            "touchdown speed", lo=0.0, hi=100.0, lo_open=True)
    terminal_lateral_position_gain: float = setting(0.35, "1/s^2, terminal horizontal PD law: position "
                                                    "gain ...", lo=0.0, hi=100.0)
    terminal_lateral_velocity_gain: float = setting(
        1.2, "1/s, ... and velocity gain: damping ratio 1.0, so the ~1 s lag of the attitude loop does "
        "not make it ring", lo=0.0, hi=100.0)
    attitude_bandwidth: float = setting(2.0, "rad/s, natural frequency of the attitude PD loop: about "
                                        "what minimum thrust can follow", lo=0.0, hi=100.0, lo_open=True)
    attitude_damping: float = setting(0.9, "damping ratio of the attitude PD loop", lo=0.0, hi=10.0,
                                      lo_open=True)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class VehicleData:
    """What the controller needs to know about the vehicle (read from the env's config)."""

    thrust_min_n: float = 250e3
    thrust_max_n: float = 750e3
    isp_s: float = 345.0
    dry_mass_kg: float = 27_000.0
    gimbal_max_rad: float = math.radians(10.0)
    nozzle_arm_m: float = 20.0
    radius_m: float = 1.85
    length_m: float = 40.0
    dt_s: float = 0.1
    gravity: tuple[float, float, float] = (0.0, -STANDARD_GRAVITY, 0.0)

    def transverse_inertia(self, mass: float) -> float:
        r, h = self.radius_m, self.length_m
        return mass * (3 * r * r + h * h) / 12.0

    @classmethod
    def from_env_config(cls, env_config: Any) -> VehicleData:
        """Read the vehicle from an env config: ``vehicle`` (a ``VehicleParams``), ``dt``,
        and the planning gravity from ``model.effective_gravity()`` when available."""
        if env_config is None:
            return cls()
        if isinstance(env_config, VehicleData):
            return env_config
        values: dict[str, Any] = {}
        vehicle = _get(env_config, "vehicle")
        source = vehicle if vehicle is not None else env_config
        names = {
            "thrust_min_n": ("thrust_min", "thrust_min_n"),
            "thrust_max_n": ("thrust_max", "thrust_max_n"),
            "isp_s": ("isp", "isp_s"),
            "dry_mass_kg": ("dry_mass", "dry_mass_kg"),
            "nozzle_arm_m": ("nozzle_arm",),
            "radius_m": ("radius",),
            "length_m": ("length",),
        }
        for key, aliases in names.items():
            for alias in aliases:
                value = _get(source, alias)
                if value is not None:
                    values[key] = float(value)
                    break
        gimbal_deg = _get(source, "gimbal_max_deg")
        if gimbal_deg is None:
            gimbal_deg = _get(env_config, "gimbal_max_deg")
        if gimbal_deg is not None:
            values["gimbal_max_rad"] = math.radians(float(gimbal_deg))
        dt = _get(env_config, "dt")
        if dt is not None:
            values["dt_s"] = float(dt)
        gravity = _planning_gravity(env_config)
        if gravity is not None:
            values["gravity"] = tuple(float(x) for x in gravity)
        return cls(**values)


def _get(source: Any, name: str) -> Any:
    if source is None:
        return None
    if isinstance(source, dict):
        return source.get(name)
    return getattr(source, name, None)


def _planning_gravity(env_config: Any) -> np.ndarray | None:
    """Gravity plus centrifugal acceleration at the pad, from the env's physics model."""
    model = _get(env_config, "model")
    if model is None:
        builder = _get(env_config, "build_model") or _get(env_config, "rocket_model")
        if callable(builder):
            try:
                model = builder()
            except TypeError:
                model = None
    if model is not None and hasattr(model, "effective_gravity"):
        g = np.asarray(model.effective_gravity(), dtype=float)
        if g.shape == (3,) and np.all(np.isfinite(g)) and g[1] < 0:
            return g
    return None


def launch_to_body(euler_deg) -> np.ndarray:
    """C_ob = L_x(gamma) L_y(psi) L_z(phi), launch -> body (SPEC section 1)."""
    phi, psi, gamma = np.radians(np.asarray(euler_deg, dtype=float))
    cf, sf, cp_, sp, cg, sg = (math.cos(phi), math.sin(phi), math.cos(psi), math.sin(psi),
                               math.cos(gamma), math.sin(gamma))
    lz = np.array([[cf, sf, 0.0], [-sf, cf, 0.0], [0.0, 0.0, 1.0]])
    ly = np.array([[cp_, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp_]])
    lx = np.array([[1.0, 0.0, 0.0], [0.0, cg, sg], [0.0, -sg, cg]])
    return lx @ ly @ lz


def limit_tilt(vector: np.ndarray, max_tilt_rad: float) -> np.ndarray:
    """Rotate ``vector`` towards +y so its angle from the vertical is at most ``max_tilt_rad``,
    keeping its magnitude (a vector with no upward part becomes zero)."""
    norm = float(np.linalg.norm(vector))
    if norm < 1e-9 or vector[1] <= 0.0:
        # nothing to push, or a push downwards the engine cannot give: upright, zero
        # (the throttle then clamps to minimum thrust)
        return np.array([0.0, 0.0, 0.0])
    horizontal = np.array([vector[0], 0.0, vector[2]])
    h = float(np.linalg.norm(horizontal))
    tilt = math.atan2(h, vector[1])
    if tilt <= max_tilt_rad:
        return vector
    direction_h = horizontal / h if h > 1e-12 else np.zeros(3)
    return norm * (math.cos(max_tilt_rad) * np.array([0.0, 1.0, 0.0])
                   + math.sin(max_tilt_rad) * direction_h)


class GfoldController:
    """Model-predictive convex guidance + gimbal attitude control for ``RocketLanding-v0``.

    >>> controller = GfoldController(env.unwrapped.config)       # doctest: +SKIP
    >>> obs, info = env.reset(seed=0); controller.reset(info["state"])
    >>> action = controller.act(info["state"])                   # np.ndarray (3,) in [-1, 1]

    ``last_status`` is the status of the latest re-solve ("optimal", "infeasible", ...), or
    "terminal" / "fallback" when those laws fly. ``phase`` is "mpc", "terminal" or "fallback".
    """

    def __init__(self, env_config: Any = None, settings: ControllerSettings | None = None,
                 **setting_overrides: Any):
        base = settings or ControllerSettings()
        if setting_overrides:
            valid = {f.name for f in fields(ControllerSettings)}
            unknown = set(setting_overrides) - valid
            if unknown:
                raise ValueError(f"unknown controller setting(s) {sorted(unknown)}; "
                                 f"allowed: {sorted(valid)}")
            base = ControllerSettings(**{**{f.name: getattr(base, f.name)
                                            for f in fields(ControllerSettings)},
                                         **setting_overrides})
        self.settings = base
        self.vehicle = VehicleData.from_env_config(env_config)
        v, s = self.vehicle, self.settings
        self.planner_config = GuidanceConfig(
            thrust_min_n=v.thrust_min_n * (1 + s.thrust_reserve_low),
            thrust_max_n=v.thrust_max_n * (1 - s.thrust_reserve),
            isp_s=v.isp_s,
            dry_mass_kg=v.dry_mass_kg,
            max_tilt_deg=s.max_tilt_deg,
            glide_slope_deg=s.glide_slope_deg,
            gravity=v.gravity,
            target_velocity=(0.0, -s.touchdown_speed, 0.0),
            nodes=s.nodes,
            final_time_tolerance_s=0.02,
        )
        self.program = get_program(s.nodes)  # built once, shared by every controller
        self.solve_times_s: list[float] = []
        self.reset(None)

    # ---------------------------------------------------------------------------------------
    def reset(self, initial_state: dict[str, Any] | None = None) -> None:
        """Start a landing: the free-final-time optimum gives the first time-to-go guess."""
        self.time = 0.0
        self.plan: Solution | None = None
        self.plan_start = 0.0
        self.next_resolve = 0.0
        self.landing_epoch = math.nan
        self.phase = "mpc"
        self.last_status = "not_started"
        # (time, constraint tier or -1 for none, time-to-go, status) of each re-plan
        self.replan_log: list[tuple[float, int, float, str]] = []
        self._edge_drift = 0.0  # edge minus its guess at the last re-plan (s)
        if initial_state is None:
            return
        r, v, m = _translational(initial_state)
        guess = self._free_time_guess(r, v, m)
        if guess is None:
            self.phase = "fallback"
        else:
            self.landing_epoch = guess + self.settings.tf_margin_s

    def act(self, state: dict[str, Any]) -> np.ndarray:
        """Action in [-1, 1]^3 for the env's ``info["state"]`` dict. Never raises on bad
        guidance: infeasible or failed solves fall back to the braking law."""
        if "time" in state:
            self.time = float(state["time"])
        r, v, m = _translational(state)
        s = self.settings
        due = self.time >= self.next_resolve - 1e-9
        if due and self.phase == "fallback" and r[1] > s.terminal_altitude_m:
            self.next_resolve = self.time + s.resolve_period_s
            guess = self._free_time_guess(r, v, m)
            if guess is not None:
                self._replan(r, v, m, guess)
        elif due and self.phase == "mpc" and self._time_to_go() > s.terminal_time_s + s.tf_margin_s:
            self.next_resolve = self.time + s.resolve_period_s
            self._replan(r, v, m, self._time_to_go() - s.tf_margin_s)
        if self.phase == "mpc" and (self._time_to_go() < s.terminal_time_s
                                    or r[1] < s.terminal_altitude_m
                                    or (r[1] < s.terminal_rescue_altitude_m
                                        and v[1] > self._descent_profile(r[1]))):
            self.phase = "terminal"
        if self.phase == "mpc" and self.plan is not None:
            thrust_cmd = self._track_plan(r, v, m)
        else:
            thrust_cmd = self._braking_law(r, v, m)
            if self.phase == "terminal":
                self.last_status = "terminal"
        action = self._attitude_and_throttle(thrust_cmd, state, m)
        self.time += self.vehicle.dt_s
        return action

    # the evaluation's policy interface: a callable on the state dict
    def __call__(self, state: dict[str, Any]) -> np.ndarray:
        return self.act(state)

    # ---------------------------------------------------------------------------------------
    def _time_to_go(self) -> float:
        return self.landing_epoch - self.time

    def _free_time_guess(self, r, v, m) -> float | None:
        """Time-to-go of the free-final-time optimum (no MPC-only constraints), or None."""
        try:
            sol = solve_fuel_optimal(r, v, m, self.planner_config)
        except ValueError:  # mass at or below dry mass: nothing to plan
            self.last_status = "out_of_propellant"
            return None
        self.solve_times_s.append(sol.solve_time_s / max(sol.solves, 1))
        self.last_status = sol.status
        return sol.tf if sol.feasible else None

    def _replan(self, r: np.ndarray, v: np.ndarray, m: float, guess: float) -> None:
        """Re-plan from the measured state: find the shortest feasible time-to-go (the edge)
        near ``guess``, then plan ``tf_margin_s`` beyond it. The lateral speed cap is tried
        first and dropped if it makes the problem infeasible; with no feasible plan at all
        the fallback braking law flies until a later re-plan succeeds."""
        s = self.settings
        if m <= self.planner_config.dry_mass_kg:
            self.phase, self.last_status, self.plan = "fallback", "out_of_propellant", None
            return
        failed = None
        # constraint tiers, strictest first: the MPC-only lateral speed cap is a preference
        # and is dropped before giving up
        for tier, cap in enumerate((self._lateral_speed_cap, None)):
            edge, sol = self._find_edge(r, v, m, guess, cap)
            if edge is None:
                failed = sol
                continue
            time_to_go = edge + s.tf_margin_s
            plan = self._solve(r, v, m, time_to_go, cap)
            if not plan.feasible:  # margin beyond the edge is (almost) always feasible
                plan, time_to_go = sol, edge
            self.landing_epoch = self.time + time_to_go
            self.plan, self.plan_start = plan, self.time
            self.replan_log.append((self.time, tier, time_to_go, plan.status))
            self.phase, self.last_status = "mpc", plan.status
            return
        self.phase, self.plan = "fallback", None
        self.last_status = failed.status if failed is not None else "infeasible"
        self.replan_log.append((self.time, -1, math.nan, self.last_status))

    def _solve(self, r, v, m, time_to_go: float, cap) -> Solution:
        sol = self.program.solve(r, v, m, time_to_go, self.planner_config,
                                 self._tilt_profile(time_to_go), cap)
        self.solve_times_s.append(sol.solve_time_s)
        return sol

    def _find_edge(self, r, v, m, guess: float, cap) -> tuple[float | None, Solution]:
        """Shortest feasible time-to-go to ``edge_tolerance_s``, searched from ``guess`` moved
        by the edge's drift at the last re-plan (the edge moves smoothly: drag and the
        tracking error shift it a little each second). Returns (edge, its solution) or
        (None, the last failed solution)."""
        s = self.settings
        start = max(guess + self._edge_drift, s.terminal_time_s)
        low = high = None
        sol = self._solve(r, v, m, start, cap)
        if sol.feasible:
            high, high_sol = start, sol
            offsets = iter(s.tf_extensions_s)
            step = 0.0
            while low is None:  # walk down to an infeasible time (or to zero)
                step = next(offsets, None) or step + s.tf_extensions_s[-1]
                candidate = start - step
                if candidate <= 0.0:
                    low = 0.0
                    break
                trial = self._solve(r, v, m, candidate, cap)
                if not trial.feasible:
                    low = candidate
                    break
                high, high_sol = candidate, trial
        else:
            low = start
            for extension in s.tf_extensions_s:  # walk up to a feasible time
                trial = self._solve(r, v, m, start + extension, cap)
                if trial.feasible:
                    high, high_sol = start + extension, trial
                    break
                low, sol = start + extension, trial
            if high is None:
                return None, sol
        while high - low > s.edge_tolerance_s + 1e-9:
            mid = 0.5 * (low + high)
            trial = self._solve(r, v, m, mid, cap)
            if trial.feasible:
                high, high_sol = mid, trial
            else:
                low = mid
        self._edge_drift = high - guess
        return high, high_sol

    @property
    def _lateral_speed_cap(self) -> tuple[float, float] | None:
        """|v_h| <= k y + floor: the plan must shed its lateral speed as it comes down, so its
        last seconds never need a large tilt (which the attitude lag and a plan on the
        feasibility edge cannot deliver)."""
        s = self.settings
        if s.lateral_speed_per_height <= 0:
            return None
        return (s.lateral_speed_per_height, s.lateral_speed_floor)

    def _tilt_profile(self, tf: float) -> np.ndarray:
        """cos of the tilt limit per node.

        - At most ``max_tilt_deg`` (20 deg).
        - Tightened in the last seconds so the vehicle arrives upright (C1: within 10 deg).
        """
        s = self.settings
        node_times = np.linspace(0.0, tf, s.nodes + 1)
        times_to_go = tf - node_times
        # terminal tilt up to the terminal switch, then opening by tilt_ramp_deg_per_s
        tilt = s.plan_terminal_tilt_deg + s.tilt_ramp_deg_per_s * np.maximum(
            times_to_go - s.plan_close_time_s, 0.0)
        tilt = np.minimum(tilt, s.max_tilt_deg)
        return np.cos(np.radians(tilt))

    def _track_plan(self, r: np.ndarray, v: np.ndarray, m: float) -> np.ndarray:
        s = self.settings
        tau = self.time - self.plan_start
        r_plan, v_plan = self.plan.state_at(tau)
        accel = (self.plan.thrust_acceleration_at(tau) + s.position_gain * (r_plan - r)
                 + s.velocity_gain * (v_plan - v))
        return limit_tilt(m * accel, math.radians(s.command_tilt_deg))

    def _descent_profile(self, height: float) -> float:
        """Terminal descent-rate profile v_ref(y) = -sqrt(v_td^2 + 2 a_t y) (m/s, negative)."""
        s = self.settings
        return -math.sqrt(s.touchdown_speed**2 + 2.0 * s.terminal_deceleration * max(height, 0.0))

    def _braking_law(self, r: np.ndarray, v: np.ndarray, m: float) -> np.ndarray:
        """Terminal and fallback law (closed form, no solver).

        Vertical: track the descent-rate profile ``v_ref(y) = -sqrt(v_td^2 + 2 a_t y)``
        (``a_t`` = ``terminal_deceleration``) with gain ``terminal_velocity_gain``, and never
        brake less than the constant deceleration that reaches ``v_td`` exactly at y = 0,
        ``(v^2 - v_td^2) / 2y``. Horizontal: over-damped PD on position and velocity over the
        pad. The tilt is
        limited to ``min(terminal_tilt_deg, 3 deg + 0.3 deg/m * y)`` in the terminal phase (upright
        at touchdown; C1 allows 10 deg) and to ``command_tilt_deg`` as a fallback. The thrust
        saturates at Tmax: as a fallback it is the hardest braking the engine allows.
        """
        s = self.settings
        g = np.asarray(self.vehicle.gravity)
        height = max(float(r[1]), 0.05)
        v_td = s.touchdown_speed
        v_ref = self._descent_profile(height)
        # the profile's own deceleration as feedforward, faded out over the last 3 m: with it
        # a few percent of excess thrust balance the velocity error at v = 0 and the vehicle
        # hovers just above the pad
        a_up = (s.terminal_velocity_gain * (v_ref - v[1])
                + s.terminal_deceleration * min(1.0, height / 3.0))
        if v[1] < -v_td:  # never less than what lands at v_td
            a_up = max(a_up, (v[1] ** 2 - v_td**2) / (2.0 * height))
        # horizontal: a ZEM/ZEV law with a shrinking time-to-go was tried and rang against
        # the attitude lag; an over-damped PD with fixed gains does not
        # position feedback fades out over the last 10 m: at touchdown only the horizontal
        # speed matters (C1: < 1 m/s), a metre of position does not
        position_gain = s.terminal_lateral_position_gain * min(1.0, height / 10.0)
        a_h = -s.terminal_lateral_velocity_gain * v - position_gain * r
        accel = np.array([a_h[0], a_up, a_h[2]]) - g
        if self.phase == "terminal":
            tilt = min(s.terminal_tilt_deg, 3.0 + 0.3 * height)
        else:
            tilt = s.command_tilt_deg
        return limit_tilt(m * accel, math.radians(tilt))

    def _attitude_and_throttle(self, thrust_cmd: np.ndarray, state: dict[str, Any],
                               m: float) -> np.ndarray:
        veh, s = self.vehicle, self.settings
        command_norm = float(np.linalg.norm(thrust_cmd))
        direction = (thrust_cmd / command_norm if command_norm > 1e-6
                     else np.array([0.0, 1.0, 0.0]))
        c_ob = launch_to_body(state["euler_deg"])
        nose = -c_ob[0]  # -x_b in launch components (row 0 of C_ob is x_b in launch)
        # Throttle: deliver the commanded *vertical* thrust along the nose as it points now
        # (braking is the axis with no slack; the attitude loop fixes the horizontal part).
        if nose[1] > math.cos(math.radians(s.command_tilt_deg + 5.0)) and thrust_cmd[1] > 0:
            magnitude = thrust_cmd[1] / nose[1]
        else:
            magnitude = command_norm
        magnitude = float(np.clip(magnitude, veh.thrust_min_n, veh.thrust_max_n))
        # rotation vector taking the nose onto the commanded direction, in body axes
        axis = np.cross(nose, direction)
        sin_angle = float(np.linalg.norm(axis))
        angle = math.atan2(sin_angle, float(np.dot(nose, direction)))
        error_body = c_ob @ (axis * (angle / sin_angle)) if sin_angle > 1e-9 else np.zeros(3)
        omega = np.asarray(state["angular_velocity"], dtype=float)
        wn, zeta = s.attitude_bandwidth, s.attitude_damping
        inertia = veh.transverse_inertia(m)
        lever = veh.nozzle_arm_m * magnitude
        sin_max = math.sin(veh.gimbal_max_rad)
        # Cascaded form of the PD law, omega_ref = wn/(2 zeta) * error and
        # alpha = 2 zeta wn (omega_ref - omega), with omega_ref capped so the gimbal can still
        # stop the rotation at the target (half the torque authority: |w| <= sqrt(a_max |e|)).
        # Without the cap, large re-plans saturate the gimbal and the nose overshoots.
        authority = lever * sin_max / inertia
        error_angle = float(np.linalg.norm(error_body))
        rate_ref = (wn / (2.0 * zeta)) * error_body
        rate_cap = math.sqrt(authority * error_angle)
        if error_angle > 1e-9 and np.linalg.norm(rate_ref) > rate_cap:
            rate_ref *= rate_cap / np.linalg.norm(rate_ref)
        angular_accel = 2.0 * zeta * wn * (rate_ref - omega)
        torque = inertia * angular_accel
        # M = arm |T| [0, -cos dy sin dz, sin dy]  (roll, torque[0], has no actuator)
        delta_y = math.asin(float(np.clip(torque[2] / lever, -sin_max, sin_max)))
        delta_z = math.asin(float(np.clip(-torque[1] / (lever * math.cos(delta_y)),
                                          -sin_max, sin_max)))
        half_range = 0.5 * (veh.thrust_max_n - veh.thrust_min_n)
        mid = 0.5 * (veh.thrust_max_n + veh.thrust_min_n)
        action = np.array([(magnitude - mid) / half_range,
                           delta_y / veh.gimbal_max_rad if veh.gimbal_max_rad > 0 else 0.0,
                           delta_z / veh.gimbal_max_rad if veh.gimbal_max_rad > 0 else 0.0])
        return np.clip(action, -1.0, 1.0)


def _translational(state: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, float]:
    r = np.asarray(state["position"], dtype=float).reshape(3)
    v = np.asarray(state["velocity"], dtype=float).reshape(3)
    return r, v, float(state["mass"])
