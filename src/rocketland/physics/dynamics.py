"""The 6-DOF landing dynamics: a validated, friendly front over :mod:`.kernels`.

>>> import numpy as np
>>> from rocketland.physics import RocketModel, initial_state
>>> model = RocketModel()
>>> x0 = initial_state(position=[0, 2500, 0], velocity=[0, -230, 0], euler_deg=[-90, 0, 0])
>>> x1 = model.step(x0, model.vehicle.action_to_control([1.0, 0.0, 0.0]), dt=0.1)

Every force term can be switched off or swapped through :class:`ForceModel` (gravity: J2 /
point mass / uniform; drag on/off; Earth rotation on/off), so users can ablate and tests can
isolate one effect.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rocketland.physics import kernels
from rocketland.physics.aerodynamics import AeroParams
from rocketland.physics.constants import EARTH_J2, EARTH_MU, EARTH_OMEGA, STANDARD_GRAVITY, WGS84_A
from rocketland.physics.frames import LaunchSite, euler_to_quat, quat_to_euler
from rocketland.physics.vehicle import VehicleParams

STATE_DIM = kernels.STATE_DIM
CONTROL_DIM = kernels.CONTROL_DIM
GRAVITY_MODELS = {"uniform": kernels.GRAVITY_UNIFORM, "point_mass": kernels.GRAVITY_POINT_MASS,
                  "j2": kernels.GRAVITY_J2}
# Above this many rockets the threaded kernel pays for its start-up cost.
PARALLEL_THRESHOLD = 512


@dataclass(frozen=True)
class ForceModel:
    """Which physical effects act (all on by default: the paper's model).

    Attributes:
        gravity: ``"j2"`` (paper section 2.1), ``"point_mass"``, or ``"uniform"`` (flat Earth,
            ``uniform_gravity`` along -y, for closed-form checks).
        drag: aerodynamic force on or off.
        earth_rotation: centrifugal and Coriolis terms (and the frame's rotation in the
            attitude kinematics) on or off.
        uniform_gravity: m/s^2, magnitude used by ``gravity="uniform"`` (standard gravity).
    """

    gravity: str = "j2"
    drag: bool = True
    earth_rotation: bool = True
    uniform_gravity: float = STANDARD_GRAVITY

    def __post_init__(self) -> None:
        if self.gravity not in GRAVITY_MODELS:
            raise ValueError(
                f"ForceModel.gravity must be one of {sorted(GRAVITY_MODELS)}, got {self.gravity!r}")
        if not np.isfinite(self.uniform_gravity) or not 0.0 <= self.uniform_gravity <= 100.0:
            raise ValueError(
                f"ForceModel.uniform_gravity must be in [0, 100] m/s^2, got {self.uniform_gravity}")
        for name in ("drag", "earth_rotation"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"ForceModel.{name} must be a bool, got {getattr(self, name)!r}")


def initial_state(position, velocity, euler_deg=(-90.0, 0.0, 0.0), angular_velocity=(0, 0, 0),
                  mass: float = 35_000.0) -> np.ndarray:
    """Pack a state vector (14,) from launch-frame position/velocity, Euler angles in degrees
    ``[phi, psi, gamma]``, body angular velocity (rad/s) and mass (kg)."""
    values = {"position": position, "velocity": velocity, "euler_deg": euler_deg,
              "angular_velocity": angular_velocity}
    arrays = {}
    for key, value in values.items():
        arr = np.asarray(value, dtype=float)
        if arr.shape != (3,):
            raise ValueError(f"{key} must have shape (3,), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{key} must be finite, got {arr.tolist()}")
        arrays[key] = arr
    mass = float(mass)
    if not np.isfinite(mass) or mass <= 0:
        raise ValueError(f"mass must be in (0, inf) kg, got {mass}")
    return pack_state(arrays["position"], arrays["velocity"], arrays["euler_deg"],
                      arrays["angular_velocity"], mass)


def pack_state(position, velocity, euler_deg, angular_velocity, mass: float) -> np.ndarray:
    """:func:`initial_state` without its checks, for values already known to be valid (the
    env's start draws, a hot path: the checks are most of a call)."""
    x = np.empty(STATE_DIM)
    x[0:3] = position
    x[3:6] = velocity
    x[6:10] = euler_to_quat(*np.radians(np.asarray(euler_deg, dtype=float)))
    x[10:13] = angular_velocity
    x[13] = mass
    return x


def unpack_state(x: np.ndarray) -> dict[str, np.ndarray | float]:
    """Inverse of :func:`initial_state` for one state (14,)."""
    x = np.asarray(x, dtype=float)
    return {
        "position": x[0:3].copy(),
        "velocity": x[3:6].copy(),
        "euler_deg": np.degrees(quat_to_euler(x[6:10])),
        "angular_velocity": x[10:13].copy(),
        "mass": float(x[13]),
    }


@dataclass(frozen=True)
class RocketModel:
    """Vehicle + force model + launch site: the full right-hand side and its integrator.

    Methods accept one rocket (state (14,), control (3,)) or N rockets ((N, 14), (N, 3)).
    Controls are physical: ``[thrust N, delta_y rad, delta_z rad]``; use
    ``vehicle.action_to_control`` for the paper's normalised actions.
    """

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    forces: ForceModel = field(default_factory=ForceModel)
    aero: AeroParams = field(default_factory=AeroParams)
    site: LaunchSite = field(default_factory=LaunchSite)

    def __post_init__(self) -> None:
        for name, cls in (("vehicle", VehicleParams), ("forces", ForceModel),
                          ("aero", AeroParams), ("site", LaunchSite)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"RocketModel.{name} must be a {cls.__name__}")
        object.__setattr__(self, "_params", self._pack())

    def _pack(self) -> np.ndarray:
        p = np.zeros(kernels.P_SIZE)
        p[kernels.P_MU] = EARTH_MU
        p[kernels.P_J2] = EARTH_J2
        p[kernels.P_RE] = WGS84_A
        if self.forces.earth_rotation:
            p[kernels.P_OMEGA:kernels.P_OMEGA + 3] = self.site.earth_rate_launch(EARTH_OMEGA)
        p[kernels.P_AXIS:kernels.P_AXIS + 3] = self.site.earth_axis_launch()
        p[kernels.P_R0:kernels.P_R0 + 3] = self.site.pad_position_launch()
        p[kernels.P_GRAVITY_MODEL] = GRAVITY_MODELS[self.forces.gravity]
        p[kernels.P_G_UNIFORM] = self.forces.uniform_gravity
        p[kernels.P_DRAG] = 1.0 if self.forces.drag else 0.0
        p[kernels.P_SREF] = self.vehicle.reference_area
        p[kernels.P_CA_ETA2] = self.aero.axial_eta2
        p[kernels.P_CN_ETA] = self.aero.normal_slope
        p[kernels.P_RADIUS] = self.vehicle.radius
        p[kernels.P_LENGTH] = self.vehicle.length
        p[kernels.P_EXHAUST_VELOCITY] = self.vehicle.exhaust_velocity
        p[kernels.P_DRY_MASS] = self.vehicle.dry_mass
        p[kernels.P_NOZZLE_ARM] = self.vehicle.nozzle_arm
        p[kernels.P_CA0] = self.aero.axial_coefficient_0
        p[kernels.P_MACH_LIMIT] = self.aero.mach_limit
        p[kernels.P_INERTIA_SCALE] = 1.0  # wind and mass offset stay 0 (no disturbance)
        return p

    @property
    def params(self) -> np.ndarray:
        """The packed parameter vector the kernels read (a copy)."""
        return self._params.copy()

    # -- validation ---------------------------------------------------------------------------
    @staticmethod
    def _as_batch(states, controls, quat_tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray, bool]:
        x = np.asarray(states, dtype=np.float64)
        u = np.asarray(controls, dtype=np.float64)
        single = x.ndim == 1
        if single:
            x = x[None, :]
        if u.ndim == 1:
            u = u[None, :]
        if x.ndim != 2 or x.shape[1] != STATE_DIM:
            raise ValueError(f"state must have shape ({STATE_DIM},) or (N, {STATE_DIM}), "
                             f"got {np.shape(states)}")
        if u.shape != (x.shape[0], CONTROL_DIM):
            raise ValueError(f"control must have shape ({CONTROL_DIM},) or ({x.shape[0]}, "
                             f"{CONTROL_DIM}) to match the state, got {np.shape(controls)}")
        if not np.all(np.isfinite(x)):
            raise ValueError("state must be finite (no NaN or inf)")
        if not np.all(np.isfinite(u)):
            raise ValueError("control must be finite (no NaN or inf)")
        if np.any(x[:, 13] <= 0):
            raise ValueError("state mass (index 13) must be in (0, inf) kg")
        if np.any(u[:, 0] < 0):
            raise ValueError("control thrust (index 0) must be in [0, inf) N")
        qn = np.linalg.norm(x[:, 6:10], axis=1)
        if np.any(np.abs(qn - 1.0) > quat_tol):
            raise ValueError(
                f"state quaternion (indices 6:10) must have unit norm (||q| - 1| <= {quat_tol})")
        return np.ascontiguousarray(x), np.ascontiguousarray(u), single

    # -- physics ------------------------------------------------------------------------------
    def derivative(self, states, controls) -> np.ndarray:
        """Time derivative of the state(s) under constant control(s).

        Intermediate integrator states may carry a slightly non-unit quaternion; up to 1e-3 of
        norm error is accepted here (the attitude matrix assumes unit norm).
        """
        x, u, single = self._as_batch(states, controls, quat_tol=1e-3)
        out = np.empty_like(x)
        kernels.derivative_batch(x, u, self._params, out)
        return out[0] if single else out

    def step(self, states, controls, dt: float, substeps: int = 1) -> np.ndarray:
        """Advance the state(s) by ``dt`` seconds with ``substeps`` RK4 steps (control held)."""
        x, u, single = self._as_batch(states, controls)
        if not np.isfinite(dt) or not 0.0 < dt <= 10.0:
            raise ValueError(f"dt must be in (0, 10] s, got {dt}")
        if int(substeps) != substeps or not 1 <= substeps <= 1000:
            raise ValueError(f"substeps must be an integer in [1, 1000], got {substeps}")
        out = np.empty_like(x)
        self.step_unchecked(x, u, float(dt), int(substeps), out)
        return out[0] if single else out

    def step_unchecked(self, x: np.ndarray, u: np.ndarray, dt: float, substeps: int,
                       out: np.ndarray) -> None:
        """Hot path for callers that validated their arrays (contiguous float64 (N,14)/(N,3))."""
        kernel = (kernels.rk4_batch_parallel if x.shape[0] >= PARALLEL_THRESHOLD
                  else kernels.rk4_batch_serial)
        kernel(x, u, dt, substeps, self._params, out)

    def step_rows_unchecked(self, x: np.ndarray, u: np.ndarray, dt: float, substeps: int,
                            params: np.ndarray, out: np.ndarray) -> None:
        """:meth:`step_unchecked` with one parameter row per rocket (``params`` (N, P_SIZE),
        from :attr:`params` with disturbance slots set; see :mod:`.kernels`)."""
        kernel = (kernels.rk4_rows_parallel if x.shape[0] >= PARALLEL_THRESHOLD
                  else kernels.rk4_rows_serial)
        kernel(x, u, dt, substeps, params, out)

    def gravity(self, position) -> np.ndarray:
        """Gravitational acceleration (launch frame) at launch-frame position(s) r (pad-relative)."""
        r = np.atleast_2d(np.asarray(position, dtype=float))
        out = np.empty_like(r)
        r0 = self.site.pad_position_launch()
        for i, ri in enumerate(r):
            rho = r0 + ri
            out[i] = kernels.gravity(rho[0], rho[1], rho[2], self._params)
        return out[0] if np.ndim(position) == 1 else out

    def effective_gravity(self, position=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Gravity plus centrifugal acceleration at a pad-relative position (what a plumb line
        feels); used by guidance to build a constant-gravity planning model."""
        r = np.asarray(position, dtype=float)
        w = self._params[kernels.P_OMEGA:kernels.P_OMEGA + 3]
        rho = self.site.pad_position_launch() + r
        return self.gravity(r) - np.cross(w, np.cross(w, rho))

    def aero_force_body(self, velocity_body, altitude: float) -> np.ndarray:
        """Aerodynamic force (body axes) for an air-relative body-axis velocity and altitude."""
        v = np.asarray(velocity_body, dtype=float)
        return np.array(kernels.aero_force_body(v[0], v[1], v[2], float(altitude), self._params))
