"""Standard atmosphere (US-1976 / ICAO, identical below 32 km), 0-20 km.

``density(h)`` and ``speed_of_sound(h)`` accept scalars or arrays of geometric altitude in m.
The kernel is :func:`rocketland.physics.kernels.atmosphere`.
"""

from __future__ import annotations

import numpy as np

from rocketland.physics import kernels


def _apply(h, index: int):
    arr = np.asarray(h, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError("altitude must be finite")
    flat = np.array([kernels.atmosphere(float(x))[index] for x in arr.ravel()])
    return float(flat[0]) if arr.ndim == 0 else flat.reshape(arr.shape)


def density(altitude):
    """Air density in kg/m^3 at geometric altitude (m)."""
    return _apply(altitude, 0)


def speed_of_sound(altitude):
    """Speed of sound in m/s at geometric altitude (m)."""
    return _apply(altitude, 1)
