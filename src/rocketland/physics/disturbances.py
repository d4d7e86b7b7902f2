"""Numeric parts of the disturbance and uncertainty models: wind, gusts, noise, actuators.

Plain NumPy / Numba, SI units at the interface (the standards' feet are converted inside).
The configuration and the wiring into the landing task live in
:mod:`rocketland.envs.disturbances`; ``docs/robustness.md`` explains every model.

- :func:`mean_wind_speed`: the steady wind profile, MIL-F-8785C's logarithmic wind shear
  ``u(h) = W20 ln(h / z0) / ln(20 ft / z0)``, z0 = 0.15 ft (Category C, terminal flight
  phases); held at its 1000 ft value above 1000 ft (the standard gives it below; our choice
  above).
- :func:`dryden_scales`: Dryden turbulence length scales and intensities of MIL-F-8785C
  (MIL-HDBK-1797 keeps them): below 1000 ft ``L_w = h``, ``L_u = L_v = h / (0.177 +
  0.000823 h)^1.2`` (ft), ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 +
  0.000823 h)^0.4``, with W20 = 15 / 30 / 45 kt for light / moderate / severe; above 2000 ft
  ``L = 1750 ft`` for all three and ``sigma`` from the medium/high-altitude table at
  probability of exceedance 1e-2 / 1e-3 / 1e-5 (as tabulated in the MATLAB Aerospace
  Blockset's Dryden block); linear in altitude between 1000 and 2000 ft.
- :func:`dryden_step`: one exact discrete step of the Dryden forming filters at the current
  scales (see its docstring).
- :func:`actuator_step`: first-order lag (exact for a command held over the step) followed
  by a rate limit.
- :func:`normal_noise`: counter-based Gaussian noise, a pure function of (key, counter,
  channel), so that a batch of rockets draws its per-step noise in one call and each rocket's
  noise does not depend on the others in its batch.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

FOOT = 0.3048  # m
KNOT = 1852.0 / 3600.0  # m/s
TURBULENCE_LEVELS = ("none", "light", "moderate", "severe")
# W20, the wind speed at 20 ft, of the light / moderate / severe levels (MIL-F-8785C)
TURBULENCE_W20 = np.array([0.0, 15.0 * KNOT, 30.0 * KNOT, 45.0 * KNOT])  # m/s
LOW_ALTITUDE_FT = 1000.0
HIGH_ALTITUDE_FT = 2000.0
HIGH_ALTITUDE_LENGTH_FT = 1750.0
MIN_TURBULENCE_ALTITUDE_FT = 10.0  # the low-altitude scales are given from 10 ft up
ROUGHNESS_FT = 0.15  # z0 of the wind shear, Category C
MIN_SHEAR_ALTITUDE_FT = 3.0  # the log profile is used from 3 ft up (below: held)
MIN_AIRSPEED = 1.0  # m/s, floor of the speed the frozen turbulence field is flown through
# medium/high-altitude intensity sigma (ft/s) against altitude (ft), rows: none, probability
# of exceedance 1e-2 (light), 1e-3 (moderate), 1e-5 (severe)
HIGH_ALTITUDE_TABLE_FT = np.array([500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0,
                                   45000.0, 55000.0, 65000.0, 75000.0, 80000.0])
HIGH_ALTITUDE_SIGMA_FPS = np.array([
    [0.0] * 12,
    [4.2, 3.6, 3.3, 1.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0],
    [11.8, 13.0, 16.0, 15.1, 11.6, 9.7, 8.1, 8.2, 7.9, 4.9, 3.2, 2.1],
])
# output weights of the second-order (transverse) filter in its normalised states, and the
# stationary correlation of those states (see dryden_step)
_C1 = math.sqrt(1.5)
_C2 = (1.0 - math.sqrt(3.0)) / 2.0
_RHO = 1.0 / math.sqrt(2.0)


def mean_wind_speed(altitude, w20):
    """m/s, the steady wind at ``altitude`` (m) for a wind of ``w20`` m/s at 20 ft:
    MIL-F-8785C's log profile ``W20 ln(h/z0) / ln(20/z0)``, z0 = 0.15 ft, for 3 ft <= h <=
    1000 ft, held constant outside. Arrays broadcast."""
    h_ft = np.clip(np.asarray(altitude, dtype=float) / FOOT, MIN_SHEAR_ALTITUDE_FT, LOW_ALTITUDE_FT)
    return w20 * np.log(h_ft / ROUGHNESS_FT) / math.log(20.0 / ROUGHNESS_FT)


@njit(cache=True)
def _low_altitude(h_ft, w20_fps):
    """(L_u, L_v, L_w) ft and (sigma_u, sigma_v, sigma_w) ft/s below 1000 ft."""
    d = 0.177 + 0.000823 * h_ft
    lu = h_ft / d**1.2
    sw = 0.1 * w20_fps
    su = sw / d**0.4
    return lu, lu, h_ft, su, su, sw


@njit(cache=True)
def _high_altitude(h_ft, level):
    sigma = np.interp(h_ft, HIGH_ALTITUDE_TABLE_FT, HIGH_ALTITUDE_SIGMA_FPS[level])
    length = HIGH_ALTITUDE_LENGTH_FT
    return length, length, length, sigma, sigma, sigma


@njit(cache=True)
def dryden_scales(altitude, level):
    """Dryden scales at ``altitude`` (m) for turbulence ``level`` (index of
    :data:`TURBULENCE_LEVELS`): ``(L_u, L_v, L_w)`` in m and ``(sigma_u, sigma_v, sigma_w)``
    in m/s (module docstring for the formulas and their source)."""
    h_ft = max(altitude / FOOT, MIN_TURBULENCE_ALTITUDE_FT)
    w20_fps = TURBULENCE_W20[level] / FOOT
    if h_ft <= LOW_ALTITUDE_FT:
        s = _low_altitude(h_ft, w20_fps)
    elif h_ft >= HIGH_ALTITUDE_FT:
        s = _high_altitude(h_ft, level)
    else:
        lo = _low_altitude(LOW_ALTITUDE_FT, w20_fps)
        hi = _high_altitude(HIGH_ALTITUDE_FT, level)
        f = (h_ft - LOW_ALTITUDE_FT) / (HIGH_ALTITUDE_FT - LOW_ALTITUDE_FT)
        s = (lo[0] + f * (hi[0] - lo[0]), lo[1] + f * (hi[1] - lo[1]), lo[2] + f * (hi[2] - lo[2]),
             lo[3] + f * (hi[3] - lo[3]), lo[4] + f * (hi[4] - lo[4]), lo[5] + f * (hi[5] - lo[5]))
    return (s[0] * FOOT, s[1] * FOOT, s[2] * FOOT, s[3] * FOOT, s[4] * FOOT, s[5] * FOOT)


@njit(cache=True)
def _first_order(z, x, n):
    """Exact step of the unit-variance Gauss-Markov process ``dz = -z/T dt + sqrt(2/T) dW``
    over ``x = dt / T``: ``z' = e^-x z + sqrt(1 - e^-2x) n``."""
    e = math.exp(-x)
    return e * z + math.sqrt(-math.expm1(-2.0 * x)) * n


@njit(cache=True)
def _second_order(z1, z2, x, n1, n2):
    """Exact step of the transverse Dryden filter ``(1 + sqrt(3) T s) / (1 + T s)^2`` in its
    normalised states over ``x = dt / T`` (see :func:`dryden_step`)."""
    e = math.exp(-x)
    e2 = e * e
    k = math.sqrt(2.0) * x
    q11 = -math.expm1(-2.0 * x)
    q12 = _RHO * q11 - e2 * k
    q22 = q11 - e2 * (k * k + 2.0 * k * _RHO)
    if q11 <= 0.0:
        return z1, z2
    l11 = math.sqrt(q11)
    l21 = q12 / l11
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    y1 = e * z1 + l11 * n1
    y2 = e * (k * z1 + z2) + l21 * n1 + l22 * n2
    return y1, y2


@njit(cache=True)
def dryden_step(filters, airspeed, altitude, level, dt, noise, out):
    """Advance N Dryden gust filters by ``dt`` and write the gusts (N, 3): ``u`` (along the
    mean wind), ``v`` (horizontal, across it), ``w`` (vertical), m/s.

    ``filters`` (N, 5): normalised filter states ``[u, v1, v2, w1, w2]``; ``airspeed`` (N,)
    the speed the frozen turbulence field is flown through (floored at 1 m/s); ``altitude``
    (N,) m; ``level`` (N,) int; ``noise`` (N, 5) independent standard normals.

    The gusts are the Dryden spectra of MIL-F-8785C in time, with ``T = L / V`` (Taylor's
    frozen field): ``u`` is first order, ``H_u = sigma_u sqrt(2T/pi) / (1 + T s)``, with
    correlation ``R_u(tau) = sigma_u^2 e^(-tau/T_u)``; ``v`` and ``w`` are the second-order
    ``H = sigma sqrt(T/pi) (1 + sqrt(3) T s) / (1 + T s)^2``, with
    ``R(tau) = sigma^2 (1 - tau / 2T) e^(-tau/T)``. Each is discretised exactly for its
    current T (not by Euler or Tustin): the transverse filter ``z1 = w/(s + a)``,
    ``z2 = z1/(s + a)`` (a = 1/T), output ``sqrt(3) T z1 + (1 - sqrt(3)) z2``, is carried in
    states normalised by their stationary deviations, whose stationary correlation is then
    ``1/sqrt(2)`` whatever T is; the step is ``z' = Phi z + L n`` with
    ``Phi = e^-x [[1, 0], [sqrt(2) x, 1]]`` (x = dt/T) and ``L L^T = C - Phi C Phi^T``
    (C the stationary covariance), and the output ``sigma (sqrt(3/2) z1 + (1 - sqrt(3))/2 z2)``
    has variance sigma^2. A level of 0 writes zeros and leaves the states alone.
    """
    for i in range(filters.shape[0]):
        if level[i] == 0:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0
            continue
        lu, lv, lw, su, sv, sw = dryden_scales(altitude[i], level[i])
        v = max(airspeed[i], MIN_AIRSPEED)
        filters[i, 0] = _first_order(filters[i, 0], v * dt / lu, noise[i, 0])
        filters[i, 1], filters[i, 2] = _second_order(filters[i, 1], filters[i, 2], v * dt / lv,
                                                     noise[i, 1], noise[i, 2])
        filters[i, 3], filters[i, 4] = _second_order(filters[i, 3], filters[i, 4], v * dt / lw,
                                                     noise[i, 3], noise[i, 4])
        out[i, 0] = su * filters[i, 0]
        out[i, 1] = sv * (_C1 * filters[i, 1] + _C2 * filters[i, 2])
        out[i, 2] = sw * (_C1 * filters[i, 3] + _C2 * filters[i, 4])


def stationary_dryden_states(normals: np.ndarray) -> np.ndarray:
    """Filter states (..., 5) drawn from the filters' stationary distribution, from (..., 5)
    independent standard normals (the gusts are stationary from the first step)."""
    z = np.array(normals, dtype=float, copy=True)
    for k in (1, 3):
        z[..., k + 1] = _RHO * normals[..., k] + math.sqrt(1.0 - _RHO**2) * normals[..., k + 1]
    return z


def actuator_step(position: np.ndarray, command: np.ndarray, dt: float, time_constant: np.ndarray,
                  rate: np.ndarray) -> np.ndarray:
    """The actuator's position after one control period: a first-order lag towards the held
    ``command`` (``y' = c + (y - c) e^(-dt/tau)``, the exact solution of ``tau y' = c - y``
    over the period; ``tau = 0``: no lag), then a rate limit (``|y' - y| <= rate dt``;
    ``rate = 0``: none). Arrays broadcast together."""
    tau = np.asarray(time_constant, dtype=float)
    with np.errstate(divide="ignore", over="ignore"):
        decay = np.where(tau > 0.0, np.exp(-dt / np.where(tau > 0.0, tau, 1.0)), 0.0)
    target = command + (position - command) * decay
    rate = np.asarray(rate, dtype=float)
    step = np.where(rate > 0.0, rate * dt, np.inf)
    return np.clip(target, position - step, position + step)


# -- counter-based Gaussian noise ---------------------------------------------------------------
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_CHANNELS = np.uint64(64)  # channels per counter value
_TWO = np.uint64(2)
_ONE = np.uint64(1)


@njit(cache=True)
def splitmix64(x):
    """SplitMix64's output function on a uint64 (Steele, Lea & Flood, *Fast splittable
    pseudorandom number generators*, OOPSLA 2014): a bijective 64-bit mix."""
    z = x + _GOLDEN
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@njit(cache=True)
def _uniform(key, index):
    """A uniform number in (0, 1) from the 53 high bits of a keyed hash of ``index``."""
    h = splitmix64(key ^ splitmix64(index))
    return (float(h >> _S11) + 0.5) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def normal_noise(keys, counters, first_channel, out):
    """Standard normals ``out[i, j]`` for key ``keys[i]`` (uint64), counter ``counters[i]``
    (e.g. the step of the episode) and channel ``first_channel + j`` (< 64): a pure function
    of the three (counter-based generation, as in Salmon et al., *Parallel random numbers: as
    easy as 1, 2, 3*, SC 2011, with SplitMix64 as the keyed hash). Channels 2k and 2k + 1
    (counted from ``first_channel``) are Box-Muller's pair ``sqrt(-2 ln u1) (cos, sin)(2 pi u2)``
    of two uniforms of that hash."""
    for i in range(out.shape[0]):
        base = (np.uint64(counters[i]) * _CHANNELS + np.uint64(first_channel)) * _TWO
        for j in range(0, out.shape[1], 2):
            index = base + np.uint64(j) * _TWO
            u1 = _uniform(keys[i], index)
            u2 = _uniform(keys[i], index + _ONE)
            radius = math.sqrt(-2.0 * math.log(u1))
            out[i, j] = radius * math.cos(2.0 * math.pi * u2)
            if j + 1 < out.shape[1]:
                out[i, j + 1] = radius * math.sin(2.0 * math.pi * u2)
