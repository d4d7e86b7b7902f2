"""Numba kernels: the whole 6-DOF right-hand side and the RK4 step, for one rocket or N.

This module is the fast core; the friendly, validated API lives in :mod:`.dynamics`,
:mod:`.gravity`, :mod:`.atmosphere`, :mod:`.aerodynamics` and :mod:`.vehicle`. Everything here
is plain float64 arithmetic on arrays so that Numba compiles it once (``cache=True`` keeps the
machine code between runs).

State layout (14 numbers per rocket), launch frame, SI units::

    0:3   r      position of the centre of mass relative to the pad [m]
    3:6   v      velocity relative to the rotating launch frame [m/s]
    6:10  q      unit quaternion [w, x, y, z], body -> launch
    10:13 omega  inertial angular velocity in body axes [rad/s]
    13    m      mass [kg]

Control layout (3 numbers): thrust magnitude [N], gimbal angles delta_y, delta_z [rad]; held
constant over a step (zero-order hold, as a digital controller applies it).

The parameter vector ``p`` is built by :class:`rocketland.physics.dynamics.RocketModel`; the
``P_*`` constants below name its slots.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

STATE_DIM = 14
CONTROL_DIM = 3

# --- parameter-vector slots -------------------------------------------------------------
P_MU = 0
P_J2 = 1
P_RE = 2
P_OMEGA = 3  # 3 slots: Earth rate in launch frame (zeros when rotation is off)
P_AXIS = 6  # 3 slots: unit Earth axis in launch frame (for the J2 latitude)
P_R0 = 9  # 3 slots: pad position from Earth's centre, launch frame
P_GRAVITY_MODEL = 12  # 0 uniform, 1 point mass, 2 J2
P_G_UNIFORM = 13
P_DRAG = 14  # 1.0 on, 0.0 off
P_SREF = 15
P_CA_ETA2 = 16
P_CN_ETA = 17
P_RADIUS = 18
P_LENGTH = 19
P_EXHAUST_VELOCITY = 20  # Isp * g0
P_DRY_MASS = 21
P_NOZZLE_ARM = 22  # distance from centre of mass to the nozzle, along +x_b
P_CA0 = 23
P_MACH_LIMIT = 24
# disturbance slots (rocketland.physics.disturbances): zero wind, zero mass offset and unit
# inertia scale leave every result bit for bit what it is without them
P_WIND = 25  # 3 slots: wind velocity in the launch frame [m/s]; the air moves at v_wind
P_MASS_OFFSET = 28  # kg the true mass exceeds the state's (book) mass: a dry-mass error
P_INERTIA_SCALE = 29  # factor on the cylinder inertia: an inertia error
P_SIZE = 30

GRAVITY_UNIFORM = 0
GRAVITY_POINT_MASS = 1
GRAVITY_J2 = 2

# US Standard Atmosphere 1976, layers 0 and 1 (0-20 km geopotential)
_R_AIR = 287.05287  # J/(kg K)
_GAMMA_AIR = 1.4
_G0 = 9.80665
_T0 = 288.15
_P0 = 101325.0
_LAPSE = -0.0065  # K/m
_H_TROPOPAUSE = 11000.0
_T_TROPOPAUSE = 216.65
_P_TROPOPAUSE = 22632.06
_R_EARTH_GEOPOTENTIAL = 6356766.0


@njit(cache=True)
def atmosphere(altitude):
    """US-1976 standard atmosphere: ``(density kg/m^3, speed of sound m/s)`` at geometric
    altitude (m). Troposphere (lapse -6.5 K/km) and the isothermal layer to 20 km
    (NOAA/NASA/USAF, *U.S. Standard Atmosphere 1976*, eqs. 23, 33a-b, 42, 50)."""
    h = altitude
    if h < -2000.0:
        h = -2000.0
    if h > 20000.0:
        h = 20000.0
    hg = _R_EARTH_GEOPOTENTIAL * h / (_R_EARTH_GEOPOTENTIAL + h)  # geopotential altitude
    if hg <= _H_TROPOPAUSE:
        t = _T0 + _LAPSE * hg
        p = _P0 * (t / _T0) ** (-_G0 / (_LAPSE * _R_AIR))
    else:
        t = _T_TROPOPAUSE
        p = _P_TROPOPAUSE * math.exp(-_G0 * (hg - _H_TROPOPAUSE) / (_R_AIR * t))
    rho = p / (_R_AIR * t)
    a = math.sqrt(_GAMMA_AIR * _R_AIR * t)
    return rho, a


@njit(cache=True)
def gravity(rho_x, rho_y, rho_z, p):
    """Gravitational acceleration at geocentric position ``rho`` (launch-frame components).

    J2 model (SPEC section 2; Vallado, *Fundamentals of Astrodynamics*, 4th ed., eq. 8-25 in
    vector form): ``g = -mu/r^2 [1 + 1.5 J2 (Re/r)^2 (1 - 5 sin^2 phi)] rho_hat
    - 3 mu/r^2 J2 (Re/r)^2 sin(phi) axis_hat`` with ``sin phi = rho.axis_hat / r``.
    Returns the three launch-frame components. Point-mass: the J2 terms dropped.
    Uniform: ``-g_uniform`` along the launch y axis (flat Earth), for closed-form checks.
    """
    model = int(p[P_GRAVITY_MODEL])
    if model == GRAVITY_UNIFORM:
        return 0.0, -p[P_G_UNIFORM], 0.0
    r2 = rho_x * rho_x + rho_y * rho_y + rho_z * rho_z
    r = math.sqrt(r2)
    mu_r2 = p[P_MU] / r2
    if model == GRAVITY_POINT_MASS:
        return -mu_r2 * rho_x / r, -mu_r2 * rho_y / r, -mu_r2 * rho_z / r
    ax, ay, az = p[P_AXIS], p[P_AXIS + 1], p[P_AXIS + 2]
    sin_lat = (rho_x * ax + rho_y * ay + rho_z * az) / r
    k = p[P_J2] * (p[P_RE] / r) ** 2
    g_radial = -mu_r2 * (1.0 + 1.5 * k * (1.0 - 5.0 * sin_lat * sin_lat))
    g_axis = -3.0 * mu_r2 * k * sin_lat
    return (g_radial * rho_x / r + g_axis * ax, g_radial * rho_y / r + g_axis * ay,
            g_radial * rho_z / r + g_axis * az)


@njit(cache=True)
def axial_coefficient(mach, p):
    """C_A(M) = C_A0 (1 + M^2/4 + M^4/40), Mach capped at ``P_MACH_LIMIT`` (see
    :mod:`rocketland.physics.aerodynamics`). Smooth in M so RK4 keeps its order."""
    m = mach if mach < p[P_MACH_LIMIT] else p[P_MACH_LIMIT]
    m2 = m * m
    return p[P_CA0] * (1.0 + 0.25 * m2 + 0.025 * m2 * m2)


@njit(cache=True)
def aero_force_body(vb_x, vb_y, vb_z, altitude, p):
    """Aerodynamic force in body axes (paper Appendix B), from the air-relative velocity in
    body axes.

    The rocket flies engine first, so the air-relative velocity points along +x_b and the
    total angle of attack ``eta`` (``cos eta = cos alpha cos beta = vb_x/|v|``) is near 0.
    Axial force ``-C_x q S`` along x_b with ``C_x = C_A(M) - C_A_eta2 eta^2`` (clipped at 0);
    normal force ``C_N_eta eta q S`` opposing the lateral velocity, split into y_b and z_b by
    the direction of that lateral velocity (``cos beta sin alpha / sin eta`` and
    ``sin beta / sin eta``, Appendix B). For eta > 90 deg (nose first) the model is mirrored
    (eta -> 180 deg - eta, axial force still opposing the axial velocity), so the force is
    dissipative for every state: ``D . v_rel = -q S |v| (C_x |cos eta| + C_N eta' sin eta) <= 0``.
    """
    speed2 = vb_x * vb_x + vb_y * vb_y + vb_z * vb_z
    if speed2 < 1e-12:
        return 0.0, 0.0, 0.0
    speed = math.sqrt(speed2)
    rho_air, sound = atmosphere(altitude)
    qs = 0.5 * rho_air * speed2 * p[P_SREF]
    cos_eta = vb_x / speed
    if cos_eta > 1.0:
        cos_eta = 1.0
    if cos_eta < -1.0:
        cos_eta = -1.0
    eta = math.acos(cos_eta)
    eta_model = eta if eta <= 0.5 * math.pi else math.pi - eta
    cx = axial_coefficient(speed / sound, p) - p[P_CA_ETA2] * eta_model**2
    if cx < 0.0:
        cx = 0.0
    axial = -cx * qs if cos_eta >= 0.0 else cx * qs
    lateral = math.sqrt(vb_y * vb_y + vb_z * vb_z)
    if lateral < 1e-12 * speed:
        return axial, 0.0, 0.0
    normal = p[P_CN_ETA] * eta_model * qs
    return axial, -normal * vb_y / lateral, -normal * vb_z / lateral


@njit(cache=True)
def thrust_body(thrust, delta_y, delta_z, out):
    """Thrust vector in body axes (paper 2.3.1, signs per SPEC section 4):
    ``T_b = |T| [-cos dy cos dz, sin dy, cos dy sin dz]`` (it pushes towards the nose, -x_b)."""
    cy = math.cos(delta_y)
    out[0] = -thrust * cy * math.cos(delta_z)
    out[1] = thrust * math.sin(delta_y)
    out[2] = thrust * cy * math.sin(delta_z)


@njit(cache=True)
def derivative(x, tb, thrust, p, dx):
    """Right-hand side of the 6-DOF equations for one rocket (SPEC sections 2-4).

    ``x``: state (14,); ``tb``: thrust vector in body axes (3,) for the step; ``thrust``: its
    magnitude; writes ``dx`` (14,).

    The state's mass ``x[13]`` is the book mass (dry mass plus propellant, what the engine
    burns down to ``P_DRY_MASS``); the rocket's true mass is ``x[13] + p[P_MASS_OFFSET]``
    (a dry-mass error, 0 by default), its inertia the cylinder's at that mass times
    ``p[P_INERTIA_SCALE]`` (1 by default). The aerodynamics see the air-relative velocity
    ``v - p[P_WIND:P_WIND+3]`` (zero wind by default).

    - ``r' = v``
    - ``v' = (T + D)/m + g(R0 + r) - w x (w x (R0 + r)) - 2 w x v`` (launch frame rotating with
      Earth at w; paper section 2.1, SPEC section 2)
    - ``q' = 1/2 q (x) (omega_b - C_ob w)``: attitude relative to the rotating launch frame
    - ``I omega_b' + omega_b x (I omega_b) = r_n x T_b`` (paper eq. for rotation; cylinder
      inertia at the current mass; aerodynamic torque neglected as in the paper)
    - ``m' = -|T| / (Isp g0)``
    Once the mass reaches the dry mass the engine has no propellant: thrust and flow are zero.
    """
    m_book = x[13]
    m = m_book + p[P_MASS_OFFSET]
    tbx, tby, tbz = tb[0], tb[1], tb[2]
    mass_flow = thrust / p[P_EXHAUST_VELOCITY]
    if m_book <= p[P_DRY_MASS]:
        tbx = 0.0
        tby = 0.0
        tbz = 0.0
        mass_flow = 0.0

    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # body -> launch rotation matrix R(q)
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)

    vx, vy, vz = x[3], x[4], x[5]
    fbx, fby, fbz = tbx, tby, tbz
    if p[P_DRAG] != 0.0:
        # air-relative velocity in body axes: the atmosphere co-rotates with Earth, so it is
        # v less the wind
        ux = vx - p[P_WIND]
        uy = vy - p[P_WIND + 1]
        uz = vz - p[P_WIND + 2]
        vbx = r00 * ux + r10 * uy + r20 * uz
        vby = r01 * ux + r11 * uy + r21 * uz
        vbz = r02 * ux + r12 * uy + r22 * uz
        dbx, dby, dbz = aero_force_body(vbx, vby, vbz, x[1], p)
        fbx += dbx
        fby += dby
        fbz += dbz
    inv_m = 1.0 / m
    ax = (r00 * fbx + r01 * fby + r02 * fbz) * inv_m
    ay = (r10 * fbx + r11 * fby + r12 * fbz) * inv_m
    az = (r20 * fbx + r21 * fby + r22 * fbz) * inv_m

    rho_x = p[P_R0] + x[0]
    rho_y = p[P_R0 + 1] + x[1]
    rho_z = p[P_R0 + 2] + x[2]
    gx, gy, gz = gravity(rho_x, rho_y, rho_z, p)
    wx, wy, wz = p[P_OMEGA], p[P_OMEGA + 1], p[P_OMEGA + 2]
    # w x rho, then w x (w x rho)
    c1x = wy * rho_z - wz * rho_y
    c1y = wz * rho_x - wx * rho_z
    c1z = wx * rho_y - wy * rho_x
    cen_x = wy * c1z - wz * c1y
    cen_y = wz * c1x - wx * c1z
    cen_z = wx * c1y - wy * c1x
    cor_x = 2.0 * (wy * vz - wz * vy)
    cor_y = 2.0 * (wz * vx - wx * vz)
    cor_z = 2.0 * (wx * vy - wy * vx)

    dx[0] = vx
    dx[1] = vy
    dx[2] = vz
    dx[3] = ax + gx - cen_x - cor_x
    dx[4] = ay + gy - cen_y - cor_y
    dx[5] = az + gz - cen_z - cor_z

    # body rate relative to the launch frame: omega_b - C_ob w  (C_ob = R^T)
    ox = x[10] - (r00 * wx + r10 * wy + r20 * wz)
    oy = x[11] - (r01 * wx + r11 * wy + r21 * wz)
    oz = x[12] - (r02 * wx + r12 * wy + r22 * wz)
    dx[6] = 0.5 * (-qx * ox - qy * oy - qz * oz)
    dx[7] = 0.5 * (qw * ox + qy * oz - qz * oy)
    dx[8] = 0.5 * (qw * oy + qz * ox - qx * oz)
    dx[9] = 0.5 * (qw * oz + qx * oy - qy * ox)

    radius = p[P_RADIUS]
    length = p[P_LENGTH]
    i_axial = 0.5 * m * radius * radius * p[P_INERTIA_SCALE]
    i_trans = m * (3.0 * radius * radius + length * length) / 12.0 * p[P_INERTIA_SCALE]
    arm = p[P_NOZZLE_ARM]
    # r_n x T_b with r_n = [arm, 0, 0]
    mx = 0.0
    my = -arm * tbz
    mz = arm * tby
    wbx, wby, wbz = x[10], x[11], x[12]
    # Euler's equations for I = diag(i_axial, i_trans, i_trans)
    dx[10] = (mx - (i_trans - i_trans) * wby * wbz) / i_axial
    dx[11] = (my - (i_axial - i_trans) * wbz * wbx) / i_trans
    dx[12] = (mz - (i_trans - i_axial) * wbx * wby) / i_trans
    dx[13] = -mass_flow


@njit(cache=True)
def rk4_step(x, control, dt, substeps, p, out):
    """Advance one rocket by ``dt`` with ``substeps`` classical RK4 steps (control held)."""
    tb = np.empty(3)
    thrust_body(control[0], control[1], control[2], tb)
    thrust = control[0]
    h = dt / substeps
    y = x.copy()
    k1 = np.empty(STATE_DIM)
    k2 = np.empty(STATE_DIM)
    k3 = np.empty(STATE_DIM)
    k4 = np.empty(STATE_DIM)
    tmp = np.empty(STATE_DIM)
    for _ in range(substeps):
        derivative(y, tb, thrust, p, k1)
        for j in range(STATE_DIM):
            tmp[j] = y[j] + 0.5 * h * k1[j]
        derivative(tmp, tb, thrust, p, k2)
        for j in range(STATE_DIM):
            tmp[j] = y[j] + 0.5 * h * k2[j]
        derivative(tmp, tb, thrust, p, k3)
        for j in range(STATE_DIM):
            tmp[j] = y[j] + h * k3[j]
        derivative(tmp, tb, thrust, p, k4)
        for j in range(STATE_DIM):
            y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        # the quaternion drifts off the unit sphere at O(h^5); project back
        norm = math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
        for j in range(6, 10):
            y[j] /= norm
        # the engine cannot burn below the dry mass
        if y[13] < p[P_DRY_MASS] and x[13] >= p[P_DRY_MASS]:
            y[13] = p[P_DRY_MASS]
    for j in range(STATE_DIM):
        out[j] = y[j]


# Two functions, not one compiled twice: Numba's on-disk cache is keyed by the Python
# function (name and line), not by the ``parallel`` flag, so one function jitted both ways
# made the serial dispatcher load the threaded machine code from the cache (~0.3-1 ms per call
# for N = 1 instead of ~1.5 us).
@njit(cache=True)
def rk4_batch_serial(states, controls, dt, substeps, p, out):
    """:func:`rk4_step` for N rockets, one after another."""
    for i in range(states.shape[0]):
        rk4_step(states[i], controls[i], dt, substeps, p, out[i])


@njit(cache=True, parallel=True)
def rk4_batch_parallel(states, controls, dt, substeps, p, out):
    """:func:`rk4_step` for N rockets on Numba's thread pool (same arithmetic per rocket)."""
    for i in prange(states.shape[0]):
        rk4_step(states[i], controls[i], dt, substeps, p, out[i])


@njit(cache=True)
def rk4_rows_serial(states, controls, dt, substeps, params, out):
    """:func:`rk4_step` for N rockets, rocket i with its own parameter row ``params[i]``
    (N, P_SIZE): per-rocket wind, mass, Isp and inertia errors."""
    for i in range(states.shape[0]):
        rk4_step(states[i], controls[i], dt, substeps, params[i], out[i])


@njit(cache=True, parallel=True)
def rk4_rows_parallel(states, controls, dt, substeps, params, out):
    """:func:`rk4_rows_serial` on Numba's thread pool."""
    for i in prange(states.shape[0]):
        rk4_step(states[i], controls[i], dt, substeps, params[i], out[i])


@njit(cache=True)
def derivative_batch(states, controls, p, out):
    """State derivatives of N rockets (N, 14) under controls (N, 3)."""
    tb = np.empty(3)
    for i in range(states.shape[0]):
        thrust_body(controls[i, 0], controls[i, 1], controls[i, 2], tb)
        derivative(states[i], tb, controls[i, 0], p, out[i])
