"""Convex-optimisation guidance: the fuel-optimal limit of each landing and a controller.

- :func:`solve_fuel_optimal` / :func:`optimal_propellant`: free-final-time fuel-optimal powered
  descent by lossless convexification (Acikmese & Ploen 2007; Blackmore et al. 2010), the
  physical limit the RL agents' fuel is measured against.
- :class:`GfoldController`: the same program re-solved as model-predictive guidance, with an
  attitude inner loop (engine gimbal) and a terminal descent law; flies ``RocketLanding-v0``.

See ``docs/guidance.md`` for the formulation and the choices.
"""

from rocketland.guidance.config import STANDARD_GRAVITY, GuidanceConfig
from rocketland.guidance.fuel_optimal import (
    PowerDescentProgram,
    Solution,
    get_program,
    optimal_propellant,
    solve_fixed_time,
    solve_fuel_optimal,
)
from rocketland.guidance.vertical_reference import VerticalLanding, vertical_fuel_optimal_landing

__all__ = [
    "STANDARD_GRAVITY",
    "GuidanceConfig",
    "PowerDescentProgram",
    "Solution",
    "VerticalLanding",
    "get_program",
    "optimal_propellant",
    "solve_fixed_time",
    "solve_fuel_optimal",
    "vertical_fuel_optimal_landing",
]
