"""Gravity models (SPEC section 2) as plain functions of a geocentric position.

The kernel used by the simulator is :func:`rocketland.physics.kernels.gravity`; these
functions evaluate the same formulas, and :func:`j2_potential` gives the potential whose
negative gradient the J2 acceleration must equal (tested numerically).
"""

from __future__ import annotations

import numpy as np

from rocketland.physics.constants import EARTH_J2, EARTH_MU, WGS84_A


def j2_potential(rho: np.ndarray, axis: np.ndarray, mu: float = EARTH_MU, j2: float = EARTH_J2,
                 re: float = WGS84_A) -> float:
    """``U = -mu/r [1 - J2 (Re/r)^2 (3 sin^2 phi - 1)/2]`` (Vallado 4th ed. eq. 8-20, n = 2)."""
    rho = np.asarray(rho, dtype=float)
    r = np.linalg.norm(rho)
    s = rho @ np.asarray(axis, dtype=float) / r
    return -mu / r * (1.0 - j2 * (re / r) ** 2 * (3.0 * s * s - 1.0) / 2.0)


def j2_acceleration(rho: np.ndarray, axis: np.ndarray, mu: float = EARTH_MU,
                    j2: float = EARTH_J2, re: float = WGS84_A) -> np.ndarray:
    """J2 gravity at geocentric ``rho`` (any frame; ``axis`` = unit North axis in that frame)."""
    rho = np.asarray(rho, dtype=float)
    axis = np.asarray(axis, dtype=float)
    r = np.linalg.norm(rho)
    s = rho @ axis / r
    k = j2 * (re / r) ** 2
    return (-mu / r**2 * (1 + 1.5 * k * (1 - 5 * s * s)) * rho / r
            - 3 * mu / r**2 * k * s * axis)


def point_mass_acceleration(rho: np.ndarray, mu: float = EARTH_MU) -> np.ndarray:
    rho = np.asarray(rho, dtype=float)
    r = np.linalg.norm(rho)
    return -mu / r**3 * rho
