"""Disturbance and uncertainty models of the landing task, their named scenarios, and the
per-episode state that applies them to a batch of rockets.

Every model is off by default; with all of them off the env steps exactly as without this
module (tested bit for bit). ``docs/robustness.md`` gives each model, each scenario level and
its source. The numeric kernels (Dryden filters, actuator step, counter-based noise) are in
:mod:`rocketland.physics.disturbances`.

Randomness: each episode's errors (signs, directions, filter starts) are drawn from the env's
generator at reset, before the start state (``np_random`` of the single env, env i's
generator in the vector env), and so is a 64-bit key from which every per-step noise of the
episode is a pure function of (key, step, channel). The single env and the vector env seeded
alike draw the same errors and noise; the same seeded case sees the same signs and directions
at every level of a scenario.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from rocketland.fields import setting, validate
from rocketland.physics import kernels
from rocketland.physics.disturbances import (
    KNOT,
    TURBULENCE_LEVELS,
    actuator_step,
    dryden_step,
    mean_wind_speed,
    normal_noise,
    stationary_dryden_states,
)


@dataclass(frozen=True)
class WindModel:
    """(a) Wind: a steady profile plus Dryden turbulence, in the air-relative velocity of the
    aerodynamics (the rocket's own state and the controllers' view are not touched).

    Attributes:
        mean_speed_20ft: m/s, steady wind at 20 ft (6.1 m) above the pad; the profile is
            MIL-F-8785C's log wind shear (z0 = 0.15 ft), held above 1000 ft. Its horizontal
            direction is drawn per episode. 0: no steady wind.
        turbulence: ``"none"``, ``"light"``, ``"moderate"`` or ``"severe"``: Dryden gusts
            with MIL-F-8785C's scales and intensities (W20 = 15 / 30 / 45 kt below 1000 ft,
            probability of exceedance 1e-2 / 1e-3 / 1e-5 above 2000 ft), u along the mean
            wind, v across it, w vertical, flown through at the rocket's airspeed.
    """

    section: ClassVar[str] = "disturbances.wind"

    mean_speed_20ft: float = setting(0.0, "m/s, steady wind at 20 ft (MIL-F-8785C log profile); 0 = off",
                                     lo=0.0, hi=50.0)
    turbulence: str = setting("none", "MIL-F-8785C Dryden gusts of this severity; 'none' = off",
                              choices=TURBULENCE_LEVELS)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def on(self) -> bool:
        return self.mean_speed_20ft > 0.0 or self.turbulence != "none"


@dataclass(frozen=True)
class EngineErrors:
    """(b) Thrust: the engine delivers ``|T| (1 + b + s n_k)`` along an axis offset from the
    commanded one.

    Attributes:
        thrust_bias: b as a fraction of the commanded thrust; each episode draws its sign
            (+b or -b). 0: none.
        thrust_noise: s, the standard deviation of the per-step relative thrust noise
            (white, held over a control period). 0: none.
        misalignment_deg: fixed offset of the thrust axis from the gimbal's command, in a
            direction of the gimbal plane drawn per episode (it adds to both gimbal angles
            beyond their limit, and torques the rocket at zero command). 0: none.
    """

    section: ClassVar[str] = "disturbances.engine"

    thrust_bias: float = setting(0.0, "b, fraction of the commanded thrust, its sign drawn per episode; "
                                 "0 = off", lo=0.0, hi=0.5)
    thrust_noise: float = setting(0.0, "s, std of the per-step relative thrust noise; 0 = off", lo=0.0,
                                  hi=0.2)
    misalignment_deg: float = setting(0.0, "deg, fixed offset of the thrust axis, its direction drawn per "
                                      "episode; 0 = off", lo=0.0, hi=5.0)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def on(self) -> bool:
        return self.thrust_bias > 0.0 or self.thrust_noise > 0.0 or self.misalignment_deg > 0.0


@dataclass(frozen=True)
class VehicleErrors:
    """(c) Vehicle: the true rocket differs from the model the controllers know. Each error's
    sign is drawn per episode; the guidance keeps its nominal model, and the policy sees its
    usual observation (the propellant fraction, which the dry-mass error does not change).

    Attributes:
        dry_mass: fraction of the dry mass the true rocket is heavier or lighter (the
            propellant load is the nominal one). 0: none.
        isp: fraction of the specific impulse the engine delivers more or less (more or less
            flow for the same thrust). 0: none.
        inertia: fraction of the cylinder's inertia the true rocket has more or less. 0: none.
    """

    section: ClassVar[str] = "disturbances.vehicle"

    dry_mass: float = setting(0.0, "fraction of the dry mass the true rocket is off, its sign drawn per "
                              "episode; 0 = off", lo=0.0, hi=0.5)
    isp: float = setting(0.0, "fraction of the specific impulse the engine is off; 0 = off", lo=0.0, hi=0.5)
    inertia: float = setting(0.0, "fraction of the cylinder's inertia the true rocket is off; 0 = off",
                             lo=0.0, hi=0.9)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def on(self) -> bool:
        return self.dry_mass > 0.0 or self.isp > 0.0 or self.inertia > 0.0


@dataclass(frozen=True)
class NavigationErrors:
    """(d) Navigation: what a controller sees is the true state plus a bias (fixed over the
    episode, its direction drawn per episode, its length given here) and white Gaussian noise
    (each axis, each step). Both the policy's observation and the guidance's state estimate
    (``info["estimate"]``) are built from that corrupted state; the physics, the reward and
    the landing judgement use the true one.

    Attributes:
        position_noise, position_bias: m.
        velocity_noise, velocity_bias: m/s.
        attitude_noise_deg, attitude_bias_deg: deg, a small rotation of the attitude about
            the body axes.
        rate_noise: rad/s, on each body rate.
    """

    section: ClassVar[str] = "disturbances.navigation"

    position_noise: float = setting(0.0, "m, white noise on each axis each step; 0 = off", lo=0.0, hi=1000.0)
    position_bias: float = setting(0.0, "m, fixed over the episode, its direction drawn; 0 = off", lo=0.0,
                                   hi=1000.0)
    velocity_noise: float = setting(0.0, "m/s, white noise on each axis each step; 0 = off", lo=0.0,
                                    hi=100.0)
    velocity_bias: float = setting(0.0, "m/s, fixed over the episode, its direction drawn; 0 = off", lo=0.0,
                                   hi=100.0)
    attitude_noise_deg: float = setting(0.0, "deg, white noise rotation about the body axes; 0 = off",
                                        lo=0.0, hi=30.0)
    attitude_bias_deg: float = setting(0.0, "deg, fixed rotation about the body axes; 0 = off", lo=0.0,
                                       hi=30.0)
    rate_noise: float = setting(0.0, "rad/s, white noise on each body rate; 0 = off", lo=0.0, hi=1.0)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def on(self) -> bool:
        return any(getattr(self, f.name) > 0.0 for f in dataclasses.fields(self))


@dataclass(frozen=True)
class ActuatorModel:
    """(e) Actuators: the engine follows the command through a first-order lag and a rate
    limit, for throttle and gimbal apart. The actuators start each episode at the action 0
    (mid thrust, gimbal centred), as the observation's previous action does.

    Attributes:
        throttle_time_constant, gimbal_time_constant: s, first-order lags. 0: none.
        throttle_rate: N/s, the fastest thrust change. 0: unlimited.
        gimbal_rate_deg: deg/s, the fastest gimbal motion (each axis). 0: unlimited.
    """

    section: ClassVar[str] = "disturbances.actuator"

    throttle_time_constant: float = setting(0.0, "s, first-order lag of the throttle; 0 = none", lo=0.0,
                                            hi=10.0)
    gimbal_time_constant: float = setting(0.0, "s, first-order lag of the gimbal; 0 = none", lo=0.0, hi=10.0)
    throttle_rate: float = setting(0.0, "N/s, the fastest thrust change; 0 = unlimited", lo=0.0, hi=1e8)
    gimbal_rate_deg: float = setting(0.0, "deg/s, the fastest gimbal motion (each axis); 0 = unlimited",
                                     lo=0.0, hi=1000.0)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def on(self) -> bool:
        return any(getattr(self, f.name) > 0.0 for f in dataclasses.fields(self))


# -- the named scenarios --------------------------------------------------------------------------
LEVELS = (1, 2, 3)
DEFAULT_LEVEL = 2  # `--scenario NAME` without a level
# name -> level -> (Disturbances fields, source). Levels are the literature's where it has
# them; the rest are ours, and say so. docs/robustness.md has the reasons.
SCENARIOS: dict[str, dict[int, tuple[dict[str, Any], str]]] = {
    "wind": {
        1: ({"wind": {"mean_speed_20ft": 15.0 * KNOT, "turbulence": "light"}},
            "MIL-F-8785C / MIL-HDBK-1797 light turbulence, W20 = 15 kt (also the steady wind)"),
        2: ({"wind": {"mean_speed_20ft": 30.0 * KNOT, "turbulence": "moderate"}},
            "MIL-F-8785C / MIL-HDBK-1797 moderate turbulence, W20 = 30 kt"),
        3: ({"wind": {"mean_speed_20ft": 45.0 * KNOT, "turbulence": "severe"}},
            "MIL-F-8785C / MIL-HDBK-1797 severe turbulence, W20 = 45 kt"),
    },
    "thrust": {
        1: ({"engine": {"thrust_bias": 0.01, "thrust_noise": 0.005, "misalignment_deg": 0.1}},
            "ours: 1 % bias, 0.5 % noise, 0.1 deg misalignment"),
        2: ({"engine": {"thrust_bias": 0.03, "thrust_noise": 0.01, "misalignment_deg": 0.25}},
            "3 % bias: the error that defeats a nominal-model MPC (SPEC section 11); noise "
            "and 0.25 deg misalignment ours"),
        3: ({"engine": {"thrust_bias": 0.05, "thrust_noise": 0.02, "misalignment_deg": 0.5}},
            "ours: 5 % bias, 2 % noise, 0.5 deg misalignment"),
    },
    "vehicle": {
        1: ({"vehicle": {"dry_mass": 0.02, "isp": 0.005, "inertia": 0.05}}, "ours"),
        2: ({"vehicle": {"dry_mass": 0.05, "isp": 0.01, "inertia": 0.1}}, "ours"),
        3: ({"vehicle": {"dry_mass": 0.1, "isp": 0.02, "inertia": 0.2}}, "ours"),
    },
    "navigation": {
        1: ({"navigation": {"position_noise": 0.3, "position_bias": 0.3, "velocity_noise": 0.05,
                            "velocity_bias": 0.02, "attitude_noise_deg": 0.05, "attitude_bias_deg": 0.05,
                            "rate_noise": 0.001}},
            "ours: differential-GNSS / good-INS grade"),
        2: ({"navigation": {"position_noise": 1.5, "position_bias": 1.5, "velocity_noise": 0.1,
                            "velocity_bias": 0.05, "attitude_noise_deg": 0.2, "attitude_bias_deg": 0.2,
                            "rate_noise": 0.003}},
            "ours: stand-alone GNSS grade (metres)"),
        3: ({"navigation": {"position_noise": 5.0, "position_bias": 5.0, "velocity_noise": 0.3,
                            "velocity_bias": 0.15, "attitude_noise_deg": 0.5, "attitude_bias_deg": 0.5,
                            "rate_noise": 0.01}},
            "ours: degraded GNSS, half the C1 zone in bias"),
    },
    "actuator": {
        1: ({"actuator": {"throttle_time_constant": 0.1, "gimbal_time_constant": 0.05,
                          "throttle_rate": 1.0e6, "gimbal_rate_deg": 20.0}}, "ours"),
        2: ({"actuator": {"throttle_time_constant": 0.2, "gimbal_time_constant": 0.1,
                          "throttle_rate": 5.0e5, "gimbal_rate_deg": 10.0}}, "ours"),
        3: ({"actuator": {"throttle_time_constant": 0.4, "gimbal_time_constant": 0.2,
                          "throttle_rate": 2.5e5, "gimbal_rate_deg": 5.0}}, "ours"),
    },
    "initial": {
        1: ({"initial_box_scale": 1.25}, "ours: Table 2's box 1.25x as wide"),
        2: ({"initial_box_scale": 1.5}, "ours: 1.5x"),
        3: ({"initial_box_scale": 2.0}, "ours: 2x (x, z to +-1000 m, vx, vz to +-10 m/s, 10 deg)"),
    },
}


@dataclass(frozen=True)
class Randomization:
    """Domain randomisation for training: each episode flies one named scenario at one level,
    drawn uniformly (or, with ``nominal_fraction``, no disturbance at all).

    Attributes:
        scenarios: names from :data:`SCENARIOS`; empty: off.
        levels: severity levels to draw from (1-3).
        nominal_fraction: share of episodes flown without any disturbance.
    """

    section: ClassVar[str] = "disturbances.randomize"

    scenarios: tuple[str, ...] = setting((), "names of the scenarios drawn from; empty = off",
                                         choices=tuple(SCENARIOS))
    levels: tuple[int, ...] = setting(LEVELS, "severity levels drawn from: all three", choices=LEVELS)
    nominal_fraction: float = setting(0.0, "share of episodes flown without any disturbance", lo=0.0, hi=1.0)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def on(self) -> bool:
        return bool(self.scenarios)


_MODELS = {"wind": WindModel, "engine": EngineErrors, "vehicle": VehicleErrors,
           "navigation": NavigationErrors, "actuator": ActuatorModel, "randomize": Randomization}


@dataclass(frozen=True)
class Disturbances:
    """Every disturbance and uncertainty model of the task (all off by default), the start
    box (f), and domain randomisation over the named scenarios.

    Attributes:
        wind, engine, vehicle, navigation, actuator: (a)-(e), see their classes.
        initial_box_scale: (f) the six randomised quantities of the Table-2 start box
            (x, z, vx, vz, pitch, yaw) are drawn from their ranges widened about the
            centre by this factor (1: Table 2).
        randomize: draw one scenario and level per episode (training); the models above must
            then stay off.
    """

    section: ClassVar[str] = "disturbances"

    wind: WindModel = field(default_factory=WindModel)
    engine: EngineErrors = field(default_factory=EngineErrors)
    vehicle: VehicleErrors = field(default_factory=VehicleErrors)
    navigation: NavigationErrors = field(default_factory=NavigationErrors)
    actuator: ActuatorModel = field(default_factory=ActuatorModel)
    initial_box_scale: float = setting(1.0, "(f) the start box widened about its centre by this factor; "
                                       "1 = Table 2", lo=1.0, hi=10.0)
    randomize: Randomization = field(default_factory=Randomization)

    def __post_init__(self) -> None:
        for name, cls in _MODELS.items():
            value = getattr(self, name)
            if isinstance(value, dict):
                valid = {f.name for f in dataclasses.fields(cls)}
                unknown = set(value) - valid
                if unknown:
                    raise ValueError(f"unknown disturbances.{name} field(s) {sorted(unknown)}; "
                                     f"allowed: {', '.join(sorted(valid))}")
                value = cls(**value)
                object.__setattr__(self, name, value)
            if not isinstance(value, cls):
                raise ValueError(f"disturbances.{name} must be a {cls.__name__} or a dict of its fields")
        validate(self)
        if self.randomize.on and self.models_on:
            raise ValueError("disturbances.randomize draws the models per episode; leave "
                             f"disturbances.{', '.join(self.models_on)} at their defaults")

    @property
    def models_on(self) -> tuple[str, ...]:
        """Names of the models set here (not counting randomisation)."""
        on = tuple(n for n in ("wind", "engine", "vehicle", "navigation", "actuator") if getattr(self, n).on)
        return (*on, "initial") if self.initial_box_scale != 1.0 else on

    @property
    def on(self) -> bool:
        return bool(self.models_on) or self.randomize.on


def parse_scenario(text: str) -> tuple[str, int]:
    """``"NAME"`` or ``"NAME:LEVEL"`` -> (name, level); a bad name or level raises a
    ValueError listing what is allowed. Without a level: :data:`DEFAULT_LEVEL`."""
    name, _, level_text = str(text).partition(":")
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; allowed: {', '.join(SCENARIOS)} "
                         f"(NAME or NAME:LEVEL, LEVEL in {list(LEVELS)})")
    if not level_text:
        return name, DEFAULT_LEVEL
    try:
        level = int(level_text)
    except ValueError:
        level = -1
    if level not in LEVELS:
        raise ValueError(f"scenario {name!r}: level must be one of {list(LEVELS)}, got {level_text!r}")
    return name, level


def scenario_kwargs(name: str, level: int) -> dict[str, Any]:
    """The ``disturbances`` env keyword argument of a scenario level (a plain dict)."""
    name, level = parse_scenario(f"{name}:{level}")
    return {k: dict(v) if isinstance(v, dict) else v for k, v in SCENARIOS[name][level][0].items()}


def scenario_disturbances(name: str, level: int) -> Disturbances:
    return Disturbances(**scenario_kwargs(name, level))


_NOMINAL = Disturbances()


# -- applying them to a batch ---------------------------------------------------------------------
NAV_CHANNEL = 0  # 12 channels: position, velocity, attitude, rate noise
WIND_CHANNEL = 16  # 5 channels: the Dryden filters' inputs
THRUST_CHANNEL = 24  # 1 channel


class DisturbanceBatch:
    """The disturbances of N rockets' current episodes: drawn per episode by :meth:`begin`,
    applied per step by :meth:`controls`, :meth:`step_params` and :meth:`estimate`.

    Work is done only for the models the config can switch on (its own, or those of the
    scenarios it randomises over); per-rocket values live in arrays, so one call serves the
    batch whatever mixture of scenarios it flies.
    """

    def __init__(self, config: Any, n: int, params: np.ndarray):
        self.config = config
        self.dt = config.dt
        d = config.disturbances
        self.base = d
        self.randomize = d.randomize
        self._levels = {f"{name}:{level}": scenario_disturbances(name, level)
                        for name in d.randomize.scenarios for level in d.randomize.levels}
        candidates = list(self._levels.values()) if d.randomize.on else [d]
        self.models = {name for c in candidates for name in c.models_on}
        self.n = n
        self.keys = np.zeros(n, dtype=np.uint64)
        self.scenario = np.full(n, "", dtype=object)  # "name:level" of each episode ("" nominal)
        self.box_scale = np.ones(n)
        needs_params = bool(self.models & {"wind", "vehicle"})
        self.params = np.tile(params, (n, 1)) if needs_params else None
        self._nominal = np.asarray(params, dtype=float).copy()
        if "wind" in self.models:
            self.w20 = np.zeros(n)
            self.turbulence = np.zeros(n, dtype=np.int64)
            self.wind_axis = np.zeros((n, 2))  # cos, sin of the mean wind's azimuth
            self.filters = np.zeros((n, 5))
            self.wind = np.zeros((n, 3))  # launch frame, of the last step
        if "engine" in self.models:
            self.thrust_error = np.zeros(n)  # signed bias
            self.thrust_noise = np.zeros(n)
            self.misalignment = np.zeros((n, 2))  # rad, added to (delta_y, delta_z)
        if "vehicle" in self.models:
            self.mass_offset = np.zeros(n)
        if "navigation" in self.models:
            self.nav_bias = np.zeros((n, 9))  # position m, velocity m/s, attitude rad
            self.nav_noise = np.zeros((n, 4))  # position, velocity, attitude (rad), rate
        if "actuator" in self.models:
            self.tau = np.zeros((n, 3))
            self.rate = np.zeros((n, 3))
            self.actuator = np.zeros((n, 3))
            self._rest = np.asarray(config.vehicle.action_to_control(np.zeros(3)), dtype=float)

    @property
    def observes(self) -> bool:
        """Whether what the controllers see differs from the true state."""
        return bool(self.models & {"navigation", "vehicle"})

    # -- per episode ------------------------------------------------------------------------------
    def begin(self, i: int, rng: np.random.Generator) -> float:
        """Draw env i's episode (before its start state, from the same generator); returns
        the start box's scale for this episode."""
        settings = self.base
        self.scenario[i] = ""
        if self.randomize.on:
            r = self.randomize
            if rng.uniform() >= r.nominal_fraction:
                name = r.scenarios[int(rng.integers(len(r.scenarios)))]
                level = int(r.levels[int(rng.integers(len(r.levels)))])
                self.scenario[i] = f"{name}:{level}"
                settings = self._levels[self.scenario[i]]
            else:
                settings = _NOMINAL
        self.keys[i] = np.uint64(rng.integers(0, 2**63, dtype=np.int64))
        if self.params is not None:
            self.params[i] = self._nominal
        if "wind" in self.models:
            w = settings.wind
            azimuth = rng.uniform(0.0, 2.0 * math.pi)
            self.wind_axis[i] = (math.cos(azimuth), math.sin(azimuth))
            self.filters[i] = stationary_dryden_states(rng.standard_normal(5))
            self.w20[i] = w.mean_speed_20ft
            self.turbulence[i] = TURBULENCE_LEVELS.index(w.turbulence)
        if "engine" in self.models:
            e = settings.engine
            sign = 1.0 if rng.uniform() < 0.5 else -1.0
            angle = rng.uniform(0.0, 2.0 * math.pi)
            self.thrust_error[i] = sign * e.thrust_bias
            self.thrust_noise[i] = e.thrust_noise
            self.misalignment[i] = math.radians(e.misalignment_deg) * np.array([math.cos(angle), math.sin(angle)])
        if "vehicle" in self.models:
            v = settings.vehicle
            signs = np.where(rng.uniform(size=3) < 0.5, 1.0, -1.0)
            self.mass_offset[i] = signs[0] * v.dry_mass * self.config.vehicle.dry_mass
            self.params[i, kernels.P_MASS_OFFSET] = self.mass_offset[i]
            exhaust = self._nominal[kernels.P_EXHAUST_VELOCITY]
            self.params[i, kernels.P_EXHAUST_VELOCITY] = exhaust * (1.0 + signs[1] * v.isp)
            self.params[i, kernels.P_INERTIA_SCALE] = 1.0 + signs[2] * v.inertia
        if "navigation" in self.models:
            nav = settings.navigation
            directions = rng.standard_normal((3, 3))
            directions /= np.maximum(np.linalg.norm(directions, axis=1, keepdims=True), 1e-300)
            self.nav_bias[i] = np.concatenate([nav.position_bias * directions[0], nav.velocity_bias * directions[1],
                                               math.radians(nav.attitude_bias_deg) * directions[2]])
            self.nav_noise[i] = (nav.position_noise, nav.velocity_noise, math.radians(nav.attitude_noise_deg),
                                 nav.rate_noise)
        if "actuator" in self.models:
            a = settings.actuator
            self.tau[i] = (a.throttle_time_constant, a.gimbal_time_constant, a.gimbal_time_constant)
            gimbal_rate = math.radians(a.gimbal_rate_deg)
            self.rate[i] = (a.throttle_rate, gimbal_rate, gimbal_rate)
            self.actuator[i] = self._rest
        self.box_scale[i] = settings.initial_box_scale
        return float(settings.initial_box_scale)

    # -- per step ---------------------------------------------------------------------------------
    def _normals(self, counters: np.ndarray, channel: int, width: int) -> np.ndarray:
        out = np.empty((self.n, width))
        normal_noise(self.keys, np.asarray(counters, dtype=np.int64), channel, out)
        return out

    def controls(self, commanded: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """What the engine does this step, from the commanded ``[|T|, delta_y, delta_z]``
        (N, 3): through the actuators, then offset by the misalignment and scaled by the
        thrust error. ``steps``: periods already flown (the noise counter)."""
        out = commanded
        if "actuator" in self.models:
            self.actuator = actuator_step(self.actuator, commanded, self.dt, self.tau, self.rate)
            out = self.actuator.copy()
        if "engine" in self.models:
            out = out.copy() if out is commanded else out
            noise = self._normals(steps, THRUST_CHANNEL, 1)[:, 0]
            out[:, 0] = np.maximum(out[:, 0] * (1.0 + self.thrust_error + self.thrust_noise * noise), 0.0)
            out[:, 1:3] += self.misalignment
        return np.ascontiguousarray(out)

    def step_params(self, states: np.ndarray, steps: np.ndarray) -> np.ndarray | None:
        """Per-rocket physics parameters for this step (the wind at the start of the period,
        held over it), or None when no model needs them."""
        if self.params is None:
            return None
        if "wind" in self.models:
            altitude = states[:, 1]
            mean = mean_wind_speed(altitude, self.w20)
            axis_x, axis_z = self.wind_axis[:, 0], self.wind_axis[:, 1]
            wind = np.zeros((self.n, 3))
            wind[:, 0] = mean * axis_x
            wind[:, 2] = mean * axis_z
            if np.any(self.turbulence > 0):
                airspeed = np.linalg.norm(states[:, 3:6] - wind, axis=1)
                gusts = np.empty((self.n, 3))
                dryden_step(self.filters, airspeed, altitude, self.turbulence, self.dt,
                            self._normals(steps, WIND_CHANNEL, 5), gusts)
                wind[:, 0] += gusts[:, 0] * axis_x - gusts[:, 1] * axis_z
                wind[:, 1] += gusts[:, 2]
                wind[:, 2] += gusts[:, 0] * axis_z + gusts[:, 1] * axis_x
            self.wind = wind
            self.params[:, kernels.P_WIND:kernels.P_WIND + 3] = wind
        return self.params

    def estimate(self, states: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """The states as the controllers see them (N, 14): navigation errors added (noise
        counter ``steps``: 0 at reset, k after k periods). The mass stays the book mass, the
        nominal model's (a dry-mass error is not seen)."""
        if "navigation" not in self.models:
            return states
        n = self._normals(steps, NAV_CHANNEL, 12)
        out = states.copy()
        sd = self.nav_noise
        out[:, 0:3] += self.nav_bias[:, 0:3] + sd[:, 0:1] * n[:, 0:3]
        out[:, 3:6] += self.nav_bias[:, 3:6] + sd[:, 1:2] * n[:, 3:6]
        angle = self.nav_bias[:, 6:9] + sd[:, 2:3] * n[:, 6:9]
        out[:, 6:10] = rotate_body(states[:, 6:10], angle)
        out[:, 10:13] += sd[:, 3:4] * n[:, 9:12]
        return out

    def true_mass(self, states: np.ndarray) -> np.ndarray:
        """(N,) the rockets' true masses: the book mass plus the dry-mass error."""
        if "vehicle" not in self.models:
            return states[:, 13]
        return states[:, 13] + self.mass_offset


def rotate_body(quaternions: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) rotated by the rotation vectors ``angles`` (N, 3, rad, body
    axes): ``q (x) exp(angle / 2)``."""
    theta = np.linalg.norm(angles, axis=1)
    half = 0.5 * theta
    scale = np.where(theta > 1e-12, np.sin(half) / np.where(theta > 1e-12, theta, 1.0), 0.5)
    bw, bx, by, bz = np.cos(half), angles[:, 0] * scale, angles[:, 1] * scale, angles[:, 2] * scale
    aw, ax, ay, az = quaternions[:, 0], quaternions[:, 1], quaternions[:, 2], quaternions[:, 3]
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=1)
