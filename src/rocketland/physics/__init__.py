"""Pure numeric 6-DOF landing physics in SI units (no gymnasium, no torch).

- :mod:`.frames` -- launch frame on WGS-84, elementary rotations, Euler/quaternion/matrix.
- :mod:`.gravity` -- point-mass and J2 gravity, the J2 potential.
- :mod:`.atmosphere` -- US-1976 standard atmosphere.
- :mod:`.aerodynamics` -- axial/normal force coefficients (paper Appendix B).
- :mod:`.vehicle` -- Table 1 vehicle, action -> thrust/gimbal, thrust vector and torque.
- :mod:`.dynamics` -- :class:`RocketModel`: the state derivative and batched RK4.
- :mod:`.kernels` -- the Numba kernels behind all of it.
"""

from rocketland.physics.aerodynamics import AeroParams
from rocketland.physics.dynamics import (
    CONTROL_DIM,
    STATE_DIM,
    ForceModel,
    RocketModel,
    initial_state,
    unpack_state,
)
from rocketland.physics.frames import LaunchSite
from rocketland.physics.vehicle import VehicleParams

__all__ = [
    "AeroParams",
    "CONTROL_DIM",
    "ForceModel",
    "LaunchSite",
    "RocketModel",
    "STATE_DIM",
    "VehicleParams",
    "initial_state",
    "unpack_state",
]
