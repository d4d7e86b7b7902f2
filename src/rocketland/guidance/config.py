"""Vehicle and planner parameters for the convex powered-descent guidance.

Every number the planner uses lives here, in SI units, with the value the project uses by
default and the reason for it. ``GuidanceConfig.from_env_config`` builds one from the
environment's own configuration so the controller never hard-codes vehicle data the env owns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from rocketland.physics.validation import require_in_range

STANDARD_GRAVITY = 9.80665  # m/s^2, defines Isp in seconds (and the planner's default |g|)


def _check_range(name: str, value: float, low: float, high: float, *, open_low: bool = False):
    """Raise a ValueError naming the field and its allowed range when ``value`` is outside it."""
    require_in_range("", name, value, low, high, low_open=open_low)


@dataclass(frozen=True)
class GuidanceConfig:
    """Parameters of the fuel-optimal powered-descent program (3-DOF point mass, launch frame).

    The launch frame has y up and the landing pad at the origin. The planner's model is a point
    mass under a **constant** gravity vector and the engine thrust, with no drag: that is the
    model the planner uses, whatever the simulator it flies in (J2, Earth rotation and drag are
    left to re-planning to absorb; drag only ever helps braking, so ignoring it is conservative).
    """

    thrust_min_n: float = 250e3
    """Lowest thrust of the lit engine (N). Positive: the engine cannot be shut down."""
    thrust_max_n: float = 750e3
    """Highest thrust (N)."""
    isp_s: float = 345.0
    """Specific impulse (s); mass flow is |T| / (isp_s * g0)."""
    dry_mass_kg: float = 20_000.0
    """Lowest mass the vehicle may reach (kg): structure plus unusable propellant."""
    max_tilt_deg: float = 20.0
    """Largest angle between the thrust vector and the local vertical (deg), SPEC section 11."""
    glide_slope_deg: float = 5.0
    """Smallest elevation of the vehicle seen from the pad (deg): r_y >= tan(angle)*|r_xz|.
    Keeps plans above ground; Table 2 starts sit at >= 74 deg elevation so 5 deg never binds
    there, it only stops plans that dive under the surface near the pad."""
    gravity: tuple[float, float, float] = (0.0, -STANDARD_GRAVITY, 0.0)
    """Constant gravity vector of the planner's model, launch frame (m/s^2)."""
    target_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Where the plan ends (m), launch frame."""
    target_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Velocity at the end of the plan (m/s)."""
    nodes: int = 50
    """Number of time intervals of the discretised trajectory (first-order hold on u, sigma)."""
    final_time_tolerance_s: float = 0.01
    """Width of the final-time bracket at which the free-final-time search stops (s)."""
    max_final_time_s: float = 60.0
    """Longest flight time the search considers (s); also capped by burn-out at minimum thrust."""

    def __post_init__(self) -> None:
        _check_range("thrust_min_n", self.thrust_min_n, 0.0, 1e9, open_low=True)
        _check_range("thrust_max_n", self.thrust_max_n, self.thrust_min_n, 1e9, open_low=True)
        _check_range("isp_s", self.isp_s, 0.0, 1e5, open_low=True)
        _check_range("dry_mass_kg", self.dry_mass_kg, 0.0, 1e9, open_low=True)
        _check_range("max_tilt_deg", self.max_tilt_deg, 0.0, 89.0)
        _check_range("glide_slope_deg", self.glide_slope_deg, 0.0, 89.0)
        _check_range("final_time_tolerance_s", self.final_time_tolerance_s, 0.0, 10.0,
                     open_low=True)
        _check_range("max_final_time_s", self.max_final_time_s, 0.0, 1e4, open_low=True)
        if not isinstance(self.nodes, int | np.integer) or not 4 <= int(self.nodes) <= 500:
            raise ValueError(f"nodes must be an integer in [4, 500], got {self.nodes!r}")
        for name in ("gravity", "target_position", "target_velocity"):
            vec = np.asarray(getattr(self, name), dtype=float)
            if vec.shape != (3,) or not np.all(np.isfinite(vec)):
                raise ValueError(f"{name} must be 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in vec))
        if self.gravity[1] >= 0.0:
            raise ValueError(f"gravity[1] (vertical) must be < 0, got {self.gravity[1]!r}")

    @property
    def mass_flow_per_newton(self) -> float:
        """alpha = 1 / (Isp g0), kg/s of propellant per newton of thrust."""
        return 1.0 / (self.isp_s * STANDARD_GRAVITY)

    @property
    def cos_max_tilt(self) -> float:
        return math.cos(math.radians(self.max_tilt_deg))

    @property
    def tan_glide_slope(self) -> float:
        return math.tan(math.radians(self.glide_slope_deg))

    def with_changes(self, **changes: Any) -> GuidanceConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    @classmethod
    def from_env_config(cls, env_config: Any, **overrides: Any) -> GuidanceConfig:
        """Read the vehicle parameters from an environment configuration.

        ``env_config`` may be a mapping or an object with attributes. Names are looked up under
        a few spellings (the env owns them); anything not found keeps this class's default.
        The gravity is the env's gravity plus centrifugal acceleration at the pad when the
        config can build its physics model (``build_model()``).
        """
        aliases = {
            "thrust_min_n": ("thrust_min_n", "thrust_min", "tmin", "T_min", "t_min"),
            "thrust_max_n": ("thrust_max_n", "thrust_max", "tmax", "T_max", "t_max"),
            "isp_s": ("isp_s", "isp", "Isp"),
            "dry_mass_kg": ("dry_mass_kg", "dry_mass", "mass_dry", "m_dry"),
        }
        values: dict[str, Any] = {}
        for field_name, names in aliases.items():
            found = _lookup(env_config, names)
            if found is not None:
                values[field_name] = float(found)
        gravity = _planning_gravity(env_config)
        if gravity is not None:
            values["gravity"] = gravity
        values.update(overrides)
        return cls(**values)


def _planning_gravity(env_config: Any) -> tuple[float, float, float] | None:
    """Gravity plus centrifugal acceleration at the pad from the env's physics model
    (``env_config.build_model().effective_gravity()``), or None when not available."""
    builder = None if isinstance(env_config, dict) else getattr(env_config, "build_model", None)
    if not callable(builder):
        return None
    try:
        model = builder()
        g = np.asarray(model.effective_gravity(), dtype=float)
    except (TypeError, AttributeError, ValueError):
        return None
    if g.shape != (3,) or not np.all(np.isfinite(g)) or g[1] >= 0:
        return None
    return tuple(float(x) for x in g)


def _lookup(source: Any, names: tuple[str, ...]) -> Any:
    """First of ``names`` found in ``source`` (mapping, attributes, or nested 'vehicle')."""
    if source is None:
        return None
    for name in names:
        if isinstance(source, dict) and name in source:
            return source[name]
        if not isinstance(source, dict) and hasattr(source, name):
            return getattr(source, name)
    for nested in ("vehicle", "rocket"):
        inner = source.get(nested) if isinstance(source, dict) else getattr(source, nested, None)
        if inner is not None and inner is not source:
            found = _lookup(inner, names)
            if found is not None:
                return found
    return None


CONFIG_FIELDS = tuple(f.name for f in fields(GuidanceConfig))
__all__ = ["CONFIG_FIELDS", "STANDARD_GRAVITY", "GuidanceConfig"]
