"""The vehicle: paper Table 1 and section 2.3.1, with the values the paper leaves open.

Every field is documented with the reason for its value; see ``docs/model.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from rocketland.fields import require, setting, validate
from rocketland.physics.constants import STANDARD_GRAVITY


@dataclass(frozen=True)
class VehicleParams:
    """Rocket first stage in its landing burn.

    Attributes:
        initial_mass: kg, mass at the start of the burn (paper Table 1: 35,000 kg).
        dry_mass: kg, mass with empty tanks. **Not given by the paper.** 27,000 kg leaves
            8,000 kg of propellant: about twice the fuel-optimal need (SPEC section 11:
            4,090-4,390 kg drag-free) and 36 s at full thrust, so a controller can waste
            some but not hover for ever. Running dry ends an episode as a failure.
        thrust_min, thrust_max: N, throttle range (Table 1: 250 kN and 750 kN). The engine
            stays lit: thrust never drops below ``thrust_min``.
        isp: s, specific impulse (Table 1: 345 s); exhaust speed ``isp * g0``.
        radius: m, cylinder radius. Table 1 prints 3.7 m, but its reference area
            10.75 m^2 = pi (1.85 m)^2, so 3.7 m is the diameter (SPEC section 4).
        length: m, cylinder height h (Table 1: 40 m).
        reference_area: m^2, aerodynamic reference area S_ref (Table 1: 10.75 m^2).
        nozzle_arm: m, distance from the centre of mass to the gimbal point along +x_b.
            The paper's torque ``(h/2)|T|...`` puts the nozzle at the tail of a uniform
            cylinder: h/2 = 20 m.
        gimbal_max_deg: deg, gimbal limit delta_max for both axes. **Not given by the
            paper**; 10 deg lies in the usual 5-15 deg range of first-stage engines (SPEC 4)
            and gives about 2.6 MN m of pitch torque at full thrust (0.55 rad/s^2 at 35 t).

    Besides each field's range: ``dry_mass <= initial_mass``, ``thrust_min <= thrust_max``
    and ``nozzle_arm <= length``.
    """

    section: ClassVar[str] = "vehicle"

    initial_mass: float = setting(35_000.0, "kg, mass at the start of the landing burn (Table 1)",
                                  lo=0.0, hi=1e7, lo_open=True, paper=True)
    dry_mass: float = setting(
        27_000.0, "kg, not given by the paper: leaves 8,000 kg of propellant, about twice the "
        "fuel-optimal need and 36 s at full thrust (at most initial_mass)", lo=0.0, hi=1e7)
    thrust_min: float = setting(250_000.0, "N, lowest thrust of the lit engine (Table 1; at most "
                                "thrust_max)", lo=0.0, hi=1e9, paper=True)
    thrust_max: float = setting(750_000.0, "N, full thrust (Table 1)", lo=0.0, hi=1e9, lo_open=True,
                                paper=True)
    isp: float = setting(345.0, "s, specific impulse (Table 1)", lo=0.0, hi=1e4, lo_open=True, paper=True)
    radius: float = setting(1.85, "m, Table 1's 3.7 m is the diameter: its reference area 10.75 m^2 "
                            "= pi (1.85 m)^2", lo=0.0, hi=100.0, lo_open=True, paper=True)
    length: float = setting(40.0, "m, cylinder height h (Table 1)", lo=0.0, hi=1000.0, lo_open=True,
                            paper=True)
    reference_area: float = setting(10.75, "m^2, aerodynamic reference area S_ref (Table 1)", lo=0.0,
                                    hi=1e4, lo_open=True, paper=True)
    nozzle_arm: float = setting(20.0, "m, centre of mass to gimbal point: the paper's torque (h/2)|T| "
                                "puts the nozzle at the tail (at most length)", lo=0.0, hi=1000.0,
                                paper=True)
    gimbal_max_deg: float = setting(
        10.0, "deg, not given by the paper: inside the usual 5-15 deg of first-stage engines, "
        "about 2.6 MN m of pitch torque at full thrust", lo=0.0, hi=45.0)

    def __post_init__(self) -> None:
        validate(self)
        # limits that depend on other fields
        require("vehicle.dry_mass", self.dry_mass, 0.0, self.initial_mass, why=" (at most initial_mass)")
        require("vehicle.thrust_min", self.thrust_min, 0.0, self.thrust_max, why=" (at most thrust_max)")
        require("vehicle.nozzle_arm", self.nozzle_arm, 0.0, self.length, why=" (at most length)")

    @property
    def propellant_mass(self) -> float:
        return self.initial_mass - self.dry_mass

    @property
    def exhaust_velocity(self) -> float:
        """m/s, ``Isp g0`` (the paper's ``m' = -|T|/Isp`` drops g0; SPEC section 2)."""
        return self.isp * STANDARD_GRAVITY

    @property
    def gimbal_max(self) -> float:
        return math.radians(self.gimbal_max_deg)

    def inertia(self, mass: float) -> np.ndarray:
        """Principal inertia of a uniform solid cylinder about its centre of mass
        (paper section 2.1): ``diag(m r^2/2, m(3r^2+h^2)/12, m(3r^2+h^2)/12)``."""
        r, h = self.radius, self.length
        transverse = mass * (3 * r * r + h * h) / 12.0
        return np.diag([0.5 * mass * r * r, transverse, transverse])

    def action_to_control(self, action: np.ndarray) -> np.ndarray:
        """Map normalised actions in [-1, 1]^3 to ``[|T| N, delta_y rad, delta_z rad]``.

        Paper section 2.3.1: ``|T| = (Tmax-Tmin)/2 a1 + (Tmax+Tmin)/2``,
        ``delta_y = delta_max a2``, ``delta_z = delta_max a3``. Works on (3,) or (N, 3).
        Values outside [-1, 1] are clipped (the engine cannot exceed its limits).
        """
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        out = np.empty_like(a)
        half_range = 0.5 * (self.thrust_max - self.thrust_min)
        mid = 0.5 * (self.thrust_max + self.thrust_min)
        out[..., 0] = half_range * a[..., 0] + mid
        out[..., 1] = self.gimbal_max * a[..., 1]
        out[..., 2] = self.gimbal_max * a[..., 2]
        return out

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`action_to_control` (no clipping)."""
        c = np.asarray(control, dtype=float)
        out = np.empty_like(c)
        half_range = 0.5 * (self.thrust_max - self.thrust_min)
        mid = 0.5 * (self.thrust_max + self.thrust_min)
        out[..., 0] = (c[..., 0] - mid) / half_range
        gm = self.gimbal_max if self.gimbal_max > 0 else 1.0
        out[..., 1] = c[..., 1] / gm
        out[..., 2] = c[..., 2] / gm
        return out

    def thrust_vector_body(self, control: np.ndarray) -> np.ndarray:
        """``T_b = |T| [-cos dy cos dz, sin dy, cos dy sin dz]`` (SPEC section 4)."""
        c = np.asarray(control, dtype=float)
        t, dy, dz = c[..., 0], c[..., 1], c[..., 2]
        return np.stack([-t * np.cos(dy) * np.cos(dz), t * np.sin(dy),
                         t * np.cos(dy) * np.sin(dz)], axis=-1)

    def thrust_torque_body(self, control: np.ndarray) -> np.ndarray:
        """``M = r_n x T_b``, ``r_n = [nozzle_arm, 0, 0]``: ``arm |T| [0, -cos dy sin dz, sin dy]``.

        The paper prints the sin(delta_y) term in the y moment; r x F puts it in z (SPEC 4).
        """
        tb = self.thrust_vector_body(control)
        return np.stack([np.zeros_like(tb[..., 0]), -self.nozzle_arm * tb[..., 2],
                         self.nozzle_arm * tb[..., 1]], axis=-1)

    def mass_flow(self, thrust: float | np.ndarray) -> float | np.ndarray:
        """kg/s propellant flow ``|T| / (Isp g0)``."""
        return np.asarray(thrust) / self.exhaust_velocity
