"""Reference frames and attitude parametrisations (paper Appendix A; SPEC section 1).

Conventions
-----------
- Elementary rotations are *frame* (passive) rotations: ``L_z(a) @ v`` expresses in the rotated
  frame a vector given in the original frame (Zipfel, *Modeling and Simulation of Aerospace
  Vehicle Dynamics*, 2nd ed., section 4.2).
- The launch (landing) frame O-xyz: origin at the pad on the WGS-84 ellipsoid, y along the
  ellipsoid normal (up), x horizontal at azimuth A from North, z = x cross y.
- Body frame: x along the long axis pointing to the **tail** (engine). ``C_ob = L_x(gamma)
  L_y(psi) L_z(phi)`` maps launch-frame components to body components. Body x in the launch
  frame is ``[cos psi cos phi, cos psi sin phi, -sin psi]``; the upright, tail-down attitude is
  phi = -90 deg, psi = gamma = 0.
- Attitude is propagated as a unit quaternion ``q = [w, x, y, z]`` (scalar first) rotating body
  vectors into the launch frame: ``v_launch = R(q) v_body`` with ``R(q) = C_ob^T``. The
  quaternion has no singularity anywhere, in particular not near the upright attitude; the Euler
  angles are only an output (their own singularity is at psi = +-90 deg, far from any landing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rocketland.physics.constants import EARTH_OMEGA, WGS84_A, WGS84_E2


def rot_x(angle: float) -> np.ndarray:
    """Frame rotation about x by ``angle`` (rad): L_x."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Frame rotation about y by ``angle`` (rad): L_y."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """Frame rotation about z by ``angle`` (rad): L_z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------------
# Euler angles <-> matrix <-> quaternion
# --------------------------------------------------------------------------------------------
def euler_to_matrix(phi: float, psi: float, gamma: float) -> np.ndarray:
    """Launch-to-body matrix ``C_ob = L_x(gamma) L_y(psi) L_z(phi)`` (paper Appendix A)."""
    return rot_x(gamma) @ rot_y(psi) @ rot_z(phi)


def matrix_to_euler(c_ob: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_matrix`: returns ``(phi, psi, gamma)`` in rad.

    From the first row ``[cos psi cos phi, cos psi sin phi, -sin psi]`` and the third column
    ``[., sin gamma cos psi, cos gamma cos psi]``.
    """
    c_ob = np.asarray(c_ob, dtype=float)
    psi = float(np.arcsin(np.clip(-c_ob[..., 0, 2], -1.0, 1.0)))
    phi = float(np.arctan2(c_ob[..., 0, 1], c_ob[..., 0, 0]))
    gamma = float(np.arctan2(c_ob[..., 1, 2], c_ob[..., 2, 2]))
    return phi, psi, gamma


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Body-to-launch rotation matrix ``R(q)`` (= ``C_ob^T``) of unit quaternion ``[w,x,y,z]``.

    Works on a single quaternion (4,) or a batch (..., 4).
    """
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w,x,y,z]`` (w >= 0) of a body-to-launch rotation matrix.

    Shepperd's method (J. Guidance & Control 1(3), 1978): pick the largest of the four
    squared components to stay well conditioned for every rotation.
    """
    r = np.asarray(r, dtype=float)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    candidates = np.array([trace, r[0, 0], r[1, 1], r[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        w = 0.5 * np.sqrt(1.0 + trace)
        q = np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                      (r[1, 0] - r[0, 1]) / (4 * w)])
    elif k == 1:
        x = 0.5 * np.sqrt(1.0 + 2 * r[0, 0] - trace)
        q = np.array([(r[2, 1] - r[1, 2]) / (4 * x), x, (r[0, 1] + r[1, 0]) / (4 * x),
                      (r[0, 2] + r[2, 0]) / (4 * x)])
    elif k == 2:
        y = 0.5 * np.sqrt(1.0 + 2 * r[1, 1] - trace)
        q = np.array([(r[0, 2] - r[2, 0]) / (4 * y), (r[0, 1] + r[1, 0]) / (4 * y), y,
                      (r[1, 2] + r[2, 1]) / (4 * y)])
    else:
        z = 0.5 * np.sqrt(1.0 + 2 * r[2, 2] - trace)
        q = np.array([(r[1, 0] - r[0, 1]) / (4 * z), (r[0, 2] + r[2, 0]) / (4 * z),
                      (r[1, 2] + r[2, 1]) / (4 * z), z])
    if q[0] < 0:
        q = -q
    return q / np.linalg.norm(q)


def euler_to_quat(phi: float, psi: float, gamma: float) -> np.ndarray:
    """Quaternion (body -> launch) of Euler angles (rad), ``C_ob = L_x(gamma)L_y(psi)L_z(phi)``."""
    return matrix_to_quat(euler_to_matrix(phi, psi, gamma).T)


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Euler angles ``[phi, psi, gamma]`` (rad) of quaternion(s) ``[w,x,y,z]``; batched.

    Vectorised form of :func:`matrix_to_euler` on ``C_ob = R(q)^T``: phi from the body x axis
    direction, psi its elevation out of the x-y plane, gamma the roll about it.
    """
    r = quat_to_matrix(q)  # body -> launch; C_ob[i, j] = r[j, i]
    psi = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    phi = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    gamma = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    return np.stack([phi, psi, gamma], axis=-1)


# --------------------------------------------------------------------------------------------
# The launch frame on the WGS-84 ellipsoid
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LaunchSite:
    """The landing pad and its launch frame (paper Table 1, Appendix A).

    Attributes:
        latitude_deg: geodetic latitude B of the pad (paper: 41 deg N).
        longitude_deg: longitude lambda (paper: 100 deg E).
        azimuth_deg: launch azimuth A, angle of the frame's x axis from North towards East
            (paper: 190 deg).
        height_m: pad height above the ellipsoid (the paper implies 0).
    """

    latitude_deg: float = 41.0
    longitude_deg: float = 100.0
    azimuth_deg: float = 190.0
    height_m: float = 0.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.latitude_deg) or abs(self.latitude_deg) >= 90.0:
            raise ValueError(
                f"LaunchSite.latitude_deg must be in (-90, 90) deg, got {self.latitude_deg}")
        for name in ("longitude_deg", "azimuth_deg", "height_m"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"LaunchSite.{name} must be finite, got {getattr(self, name)}")
        if not -1000.0 <= self.height_m <= 10000.0:
            raise ValueError(f"LaunchSite.height_m must be in [-1000, 10000] m, got {self.height_m}")

    # The ECEF unit vectors of the local East, North, Up axes (geodetic).
    def enu_axes_ecef(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        b, lam = np.radians(self.latitude_deg), np.radians(self.longitude_deg)
        east = np.array([-np.sin(lam), np.cos(lam), 0.0])
        north = np.array([-np.sin(b) * np.cos(lam), -np.sin(b) * np.sin(lam), np.cos(b)])
        up = np.array([np.cos(b) * np.cos(lam), np.cos(b) * np.sin(lam), np.sin(b)])
        return east, north, up

    def ecef_to_launch(self) -> np.ndarray:
        """Matrix ``C_eo`` taking ECEF components to launch-frame components.

        Its rows are the launch axes in ECEF: x at azimuth A in the horizontal plane, y the
        ellipsoid normal, z = x cross y. Equivalent to the paper's
        ``L_y(-(90+A)) L_x(B) L_z(-(90-lambda))`` with the signs restored (tested by geometry).
        """
        east, north, up = self.enu_axes_ecef()
        a = np.radians(self.azimuth_deg)
        x = np.cos(a) * north + np.sin(a) * east
        y = up
        z = np.cross(x, y)
        return np.vstack([x, y, z])

    def pad_position_ecef(self) -> np.ndarray:
        """ECEF position of the pad on the WGS-84 ellipsoid (geodetic -> ECEF)."""
        b, lam = np.radians(self.latitude_deg), np.radians(self.longitude_deg)
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(b) ** 2)  # prime-vertical radius
        h = self.height_m
        return np.array([
            (n + h) * np.cos(b) * np.cos(lam),
            (n + h) * np.cos(b) * np.sin(lam),
            (n * (1.0 - WGS84_E2) + h) * np.sin(b),
        ])

    def pad_position_launch(self) -> np.ndarray:
        """R0: the pad's position from Earth's centre, in launch-frame components."""
        return self.ecef_to_launch() @ self.pad_position_ecef()

    def earth_axis_launch(self) -> np.ndarray:
        """Unit vector of Earth's rotation axis (North) in the launch frame.

        Equals ``[cos B cos A, sin B, -cos B sin A]`` (SPEC section 1).
        """
        return self.ecef_to_launch() @ np.array([0.0, 0.0, 1.0])

    def earth_rate_launch(self, omega: float = EARTH_OMEGA) -> np.ndarray:
        """Earth's angular velocity in the launch frame, ``omega_e * earth_axis_launch``."""
        return omega * self.earth_axis_launch()
