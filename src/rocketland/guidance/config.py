"""Vehicle and planner parameters for the convex powered-descent guidance.

Every number the planner uses lives here, in SI units, with the value the project uses by
default and the reason for it. ``GuidanceConfig.from_env_config`` builds one from the
environment's own configuration so the controller never hard-codes vehicle data the env owns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np

from rocketland.fields import require, setting, validate

STANDARD_GRAVITY = 9.80665  # m/s^2, defines Isp in seconds (and the planner's default |g|)

_VECTORS = ("gravity", "target_position", "target_velocity")


@dataclass(frozen=True)
class GuidanceConfig:
    """Parameters of the fuel-optimal powered-descent program (3-DOF point mass, launch frame).

    The launch frame has y up and the landing pad at the origin. The planner's model is a point
    mass under a **constant** gravity vector and the engine thrust, with no drag: that is the
    model the planner uses, whatever the simulator it flies in (J2, Earth rotation and drag are
    left to re-planning to absorb; drag only ever helps braking, so ignoring it is conservative).

    Besides each field's range: ``thrust_max_n > thrust_min_n``, every entry of ``gravity``,
    ``target_position`` and ``target_velocity`` finite, and ``gravity[1]`` (vertical) < 0.
    """

    section: ClassVar[str] = "guidance"

    thrust_min_n: float = setting(250e3, "N, lowest thrust of the lit engine (Table 1): positive, the "
                                  "engine cannot be shut down", lo=0.0, hi=1e9, lo_open=True, paper=True)
    thrust_max_n: float = setting(750e3, "N, highest thrust (Table 1; above thrust_min_n)", lo=0.0, hi=1e9,
                                  lo_open=True, paper=True)
    isp_s: float = setting(345.0, "s, specific impulse (Table 1); mass flow is |T| / (isp_s g0)", lo=0.0,
                           hi=1e5, lo_open=True, paper=True)
    dry_mass_kg: float = setting(20_000.0, "kg, lowest mass the vehicle may reach: structure plus "
                                 "unusable propellant", lo=0.0, hi=1e9, lo_open=True)
    max_tilt_deg: float = setting(20.0, "deg, largest angle between the thrust vector and the local "
                                  "vertical (SPEC section 11)", lo=0.0, hi=89.0)
    glide_slope_deg: float = setting(
        5.0, "deg, smallest elevation of the vehicle seen from the pad, r_y >= tan(angle) |r_xz|: "
        "Table-2 starts sit at >= 74 deg elevation, so it never binds there, it only stops plans "
        "that dive under the surface near the pad", lo=0.0, hi=89.0)
    gravity: tuple[float, float, float] = setting(
        (0.0, -STANDARD_GRAVITY, 0.0), "m/s^2, constant gravity vector of the planner's model, launch "
        "frame: standard gravity, down (finite; gravity[1] < 0)", lo=-math.inf, hi=math.inf)
    target_position: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), "m, where the plan ends, launch frame: the pad (finite)", lo=-math.inf,
        hi=math.inf)
    target_velocity: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), "m/s, velocity at the end of the plan (finite)", lo=-math.inf, hi=math.inf)
    nodes: int = setting(50, "time intervals of the discretised trajectory (first-order hold on u, "
                         "sigma): the offline optimum's N", lo=4, hi=500)
    final_time_tolerance_s: float = setting(0.01, "s, width of the final-time bracket at which the "
                                            "free-final-time search stops", lo=0.0, hi=10.0, lo_open=True)
    max_final_time_s: float = setting(60.0, "s, longest flight time the search considers; also capped "
                                      "by burn-out at minimum thrust", lo=0.0, hi=1e4, lo_open=True)

    def __post_init__(self) -> None:
        validate(self)
        # limits that depend on other fields, and what one range cannot say
        require("guidance.thrust_max_n", self.thrust_max_n, self.thrust_min_n, 1e9, lo_open=True,
                why=" (above thrust_min_n)")
        for name in _VECTORS:
            for i, value in enumerate(getattr(self, name)):
                if not math.isfinite(value):
                    raise ValueError(f"guidance.{name}[{i}] = {value!r} is out of range; must be finite")
        if self.gravity[1] >= 0.0:
            raise ValueError(f"guidance.gravity[1] = {self.gravity[1]!r} is out of range; must be < 0 "
                             "(vertical: down)")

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
