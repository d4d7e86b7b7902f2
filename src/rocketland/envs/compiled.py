"""One compiled call per step per rocket: the hot path of both envs.

:class:`~rocketland.envs.task.LandingTask` works on (N, 14) arrays with NumPy, which costs
hundreds of microseconds of array overhead per step whatever N is; for one rocket that
overhead is the whole step, and for a few hundred it is most of it. :func:`step_single` does
the same arithmetic for one rocket in one Numba call: action clip, control mapping, the RK4
step (the very :func:`~rocketland.physics.kernels.rk4_step` the batched kernels call), the
Euler angles, the end checks, the observation and the reward terms. :func:`step_rows` runs it
over the rows of a batch (the vector env), :func:`observe_rows` observes start states.

It finishes the steps on which the episode goes on and those that end it in the air (an end
condition of ``config.failure``, priced by ``reward.fail`` and graded by the ``terminal``
term). Where the rocket touches the ground, the integrated state diverges (non-finite or
beyond the task's numerical envelope), or the tilt is within 1e-9 deg of its limit, it
returns :data:`NEEDS_TASK` and the caller runs that step through :meth:`LandingTask.step`
itself, so touchdown location and landing judgement have one implementation. Every step it
finishes reproduces the task's transition operation by operation, in the same order
(``0 + t0 + t1 + ...`` for the reward, ``-0.0`` for an unpaid failure price, division by the
same scales): states, observations and reward terms are bit-identical to the task's on this
machine (``tests/test_compiled_step.py``). NumPy and Numba call the platform's libm for the
transcendental functions (exp, sin, atan2, ...); on a build of NumPy that dispatches these to
its own SIMD routines they can differ by an ulp (~1e-16 relative), which leaves the physics
state, and so the episode, unchanged (the state never reads them).

Numba's on-disk cache (``cache=True``) of this module is keyed by this file alone, yet its
machine code holds the kernels it calls inlined; and a stale copy loaded first also shadows
the current kernels of the same name elsewhere in the process. A change to
:mod:`rocketland.physics.kernels` therefore comes with a change to this file (its cache is
then rebuilt): kernels revision 2, the disturbance slots ``P_WIND``, ``P_MASS_OFFSET``,
``P_INERTIA_SCALE``. For the same reason the values this module reads from the task's
modules (end-reason indices, scales, the numerical envelope, prices) reach the kernels in
:func:`pack_constants`' vector, at run time, and not as compiled-in globals.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rocketland.envs.config import (
    END_REASONS,
    HORIZONTAL_MIN_TIME,
    INCOME_RELATIVE,
    INCOME_SPEED_FLOOR,
    TOUCHDOWN_SPEED,
    TRACKING_DECELERATION,
    LandingConfig,
)
from rocketland.envs.reward import failure_price
from rocketland.envs.task import (
    ATTITUDE_ERROR_SCALE,
    ENVELOPE_POSITION,
    ENVELOPE_RATE,
    ENVELOPE_VELOCITY,
    FIELD_ERROR_SCALE,
)
from rocketland.physics.constants import STANDARD_GRAVITY
from rocketland.physics.kernels import rk4_step

# return codes of step_single: an END_REASONS index (0: flying on) or one of these
INVALID_ACTION = -1
NEEDS_TASK = -2
FLYING = 0
assert END_REASONS[FLYING] == ""

TILT_MARGIN_DEG = 1e-9  # steps this close to the tilt limit are left to the task

# slots of the constants vector built by pack_constants
(C_DT, C_SUBSTEPS, C_HALF_RANGE, C_MID, C_GIMBAL, C_DRY, C_PROPELLANT, C_FUEL, C_ISP,
 C_POSITION, C_SIG, C_VELOCITY, C_ANGLE, C_ASIG, C_SQRT_2PI,
 C_MAX_TILT, C_MAX_HORIZONTAL, C_MAX_ALTITUDE, C_MAX_RATE, C_MAX_FLIGHT_TIME,
 C_TRACKING, C_TRACKING_REWARD, C_TR_A, C_TR_VTD, C_TR_VTD2, C_TR_2A, C_TR_RATIO, C_TR_MIN_TIME,
 C_TR_CAP, C_TR_W, C_TR_FLOOR, C_TR_RELATIVE, C_USES_FIELD,
 C_ATT_TILT, C_ATT_RATE, C_ATT_TAU, C_ATT_TAN, C_GRAVITY,
 C_PAPER_OBS, C_OBS_BOUND, C_TR_CAP_OFFSET,
 C_TERM_VELOCITY, C_TERM_POSITION, C_TD_BONUS, C_TD_WEIGHT, C_FIELD_OBS, C_FIELD_TAU,
 C_R_FLIGHT_TIME, C_R_PROPELLANT, C_R_TUMBLING, C_R_BOUNDS, C_R_TILT,
 C_FIELD_SCALE, C_ATT_SCALE, C_ENV_POSITION, C_ENV_VELOCITY, C_ENV_RATE, C_FAIL_PRICE) = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 13, 14, 15, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29,
    30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52,
    53, 54, 55, 56, 57, 58, 59, 60, 61)
C_SIZE = C_FAIL_PRICE + len(END_REASONS)  # the failure price of each end reason


def pack_constants(config: LandingConfig, obs_bound: float) -> np.ndarray:
    """Every scalar :func:`step_single` reads, computed by the same Python expressions as
    :class:`LandingTask` (so e.g. ``lambda_pos / 3`` rounds the same way)."""
    v, rw, lim = config.vehicle, config.reward, config.failure
    c = np.zeros(C_SIZE)
    c[C_DT] = config.dt
    c[C_SUBSTEPS] = config.substeps
    c[C_HALF_RANGE] = 0.5 * (v.thrust_max - v.thrust_min)
    c[C_MID] = 0.5 * (v.thrust_max + v.thrust_min)
    c[C_GIMBAL] = v.gimbal_max
    c[C_DRY] = v.dry_mass
    c[C_PROPELLANT] = config.initial.mass - v.dry_mass
    c[C_FUEL] = -rw.fuel
    c[C_ISP] = v.isp
    c[C_POSITION] = rw.position / 3.0
    c[C_SIG:C_SIG + 3] = rw.position_sigma
    c[C_VELOCITY] = rw.velocity
    c[C_ANGLE] = rw.angle / 3.0
    c[C_ASIG:C_ASIG + 3] = rw.angle_sigma_deg
    c[C_SQRT_2PI] = math.sqrt(2.0 * math.pi)
    c[C_MAX_TILT] = lim.max_tilt_deg
    c[C_MAX_HORIZONTAL] = lim.max_horizontal_distance
    c[C_MAX_ALTITUDE] = lim.max_altitude
    c[C_MAX_RATE] = lim.max_angular_rate
    c[C_MAX_FLIGHT_TIME] = lim.max_flight_time
    c[C_TRACKING] = rw.tracking
    c[C_TRACKING_REWARD] = rw.tracking_reward
    c[C_TR_A] = TRACKING_DECELERATION
    c[C_TR_VTD] = TOUCHDOWN_SPEED
    c[C_TR_VTD2] = TOUCHDOWN_SPEED**2
    c[C_TR_2A] = 2.0 * TRACKING_DECELERATION
    c[C_TR_RATIO] = rw.tracking_horizontal_ratio
    c[C_TR_MIN_TIME] = HORIZONTAL_MIN_TIME
    c[C_TR_CAP] = rw.tracking_horizontal_cap
    c[C_TR_CAP_OFFSET] = rw.tracking_horizontal_cap_offset
    c[C_TR_W] = rw.tracking_horizontal_weight
    c[C_TR_FLOOR] = INCOME_SPEED_FLOOR
    c[C_TR_RELATIVE] = INCOME_RELATIVE
    c[C_USES_FIELD] = 1.0 if rw.uses_tracking_field else 0.0
    c[C_ATT_TILT] = rw.attitude_tilt
    c[C_ATT_RATE] = rw.attitude_rate
    c[C_ATT_TAU] = rw.attitude_target_time
    c[C_ATT_TAN] = np.tan(np.radians(rw.attitude_target_max_tilt_deg))
    c[C_GRAVITY] = STANDARD_GRAVITY
    c[C_PAPER_OBS] = 1.0 if config.observation == "paper" else 0.0
    c[C_OBS_BOUND] = obs_bound
    c[C_TERM_VELOCITY] = rw.terminal_velocity
    c[C_TERM_POSITION] = rw.terminal_position
    c[C_TD_BONUS] = rw.touchdown_bonus
    c[C_TD_WEIGHT] = rw.touchdown_horizontal_weight
    c[C_FIELD_OBS] = 1.0 if config.observation == "field" else 0.0
    c[C_FIELD_TAU] = rw.attitude_target_time or 2.0  # as LandingTask.observe_field_errors
    # values from other modules travel here, not as globals: Numba's cache of this module would
    # keep a global's old value after a change to the module that defines it
    for slot, reason in ((C_R_FLIGHT_TIME, "flight_time_limit"), (C_R_PROPELLANT, "out_of_propellant"),
                         (C_R_TUMBLING, "tumbling"), (C_R_BOUNDS, "out_of_bounds"), (C_R_TILT, "tilt_limit")):
        c[slot] = END_REASONS.index(reason)
    c[C_FIELD_SCALE] = FIELD_ERROR_SCALE
    c[C_ATT_SCALE] = ATTITUDE_ERROR_SCALE
    c[C_ENV_POSITION] = ENVELOPE_POSITION
    c[C_ENV_VELOCITY] = ENVELOPE_VELOCITY
    c[C_ENV_RATE] = ENVELOPE_RATE
    c[C_FAIL_PRICE:C_FAIL_PRICE + len(END_REASONS)] = failure_price(rw, np.arange(len(END_REASONS)))
    return c


# scales of the extended observation, as in rocketland.envs.task (checked equal by the tests)
_POS = (500.0, 2500.0, 500.0)
_VEL = (50.0, 250.0, 50.0)
_FINE_POS = (20.0, 50.0, 20.0)
_FINE_VEL = (2.0, 5.0, 2.0)
_RATE = 0.5
_RAD2DEG = 180.0 / math.pi  # numpy.degrees multiplies by this constant


@njit(cache=True)
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@njit(cache=True)
def euler_of(s, out):
    """Euler angles (rad) of state ``s``'s quaternion, as :func:`~rocketland.physics.frames.quat_to_euler`."""
    w, x, y, z = s[6], s[7], s[8], s[9]
    r00 = 1 - 2 * (y * y + z * z)
    r10 = 2 * (x * y + w * z)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    out[1] = math.asin(_clip(-r20, -1.0, 1.0))
    out[0] = math.atan2(r10, r00)
    out[2] = math.atan2(r21, r22)


@njit(cache=True)
def _norm3(a, b, c):
    return math.sqrt(a * a + b * b + c * c)


@njit(cache=True)
def _unit_component(v0, v1, v2, k):
    """Component k of ``_unit(v)`` in rocketland.envs.task (0 where |v| <= 1e-9)."""
    n = _norm3(v0, v1, v2)
    if not n > 1e-9:
        return 0.0
    d = max(n, 1e-12)
    if k == 0:
        return v0 / d
    if k == 1:
        return v1 / d
    return v2 / d


@njit(cache=True)
def _target_cosine(s):
    """``velocity_target_cosine`` of rocketland.envs.task for one state."""
    acc = 0.0
    for k in range(3):
        term = _unit_component(s[3], s[4], s[5], k) * _unit_component(-s[0], -s[1], -s[2], k)
        acc = term if k == 0 else acc + term
    return acc


@njit(cache=True)
def observe_single(s, prev, euler, c, out):
    """``LandingTask.observe`` for one state (the paper's, the extended or the field
    observation): writes the float32 observation ``out``."""
    bound = c[C_OBS_BOUND]
    if c[C_PAPER_OBS] != 0.0:
        k = 0
        for vec in range(2):  # r/|r|, v/|v|
            base = 3 * vec
            for j in range(3):
                out[k] = np.float32(_clip(_unit_component(s[base], s[base + 1], s[base + 2], j),
                                          -bound, bound))
                k += 1
        cos_tv = _target_cosine(s)
        out[6] = np.float32(_clip(math.sqrt(_clip(1.0 - cos_tv * cos_tv, 0.0, 1.0)), -bound, bound))
        out[7] = np.float32(_clip(math.sin(euler[0] + math.pi / 2), -bound, bound))
        out[8] = np.float32(_clip(math.sin(euler[1]), -bound, bound))
        out[9] = np.float32(_clip(math.sin(euler[2]), -bound, bound))
        out[10] = np.float32(_clip(math.cos(euler[2]), -bound, bound))
        for j in range(3):
            out[11 + j] = np.float32(_clip(prev[j], -bound, bound))
        return
    w, x, y, z = s[6], s[7], s[8], s[9]
    col = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    for j in range(3):
        out[j] = np.float32(_clip(s[j] / _POS[j], -bound, bound))
        out[3 + j] = np.float32(_clip(s[3 + j] / _VEL[j], -bound, bound))
        out[6 + j] = np.float32(_clip(col[j], -bound, bound))
        out[11 + j] = np.float32(_clip(s[10 + j] / _RATE, -bound, bound))
        out[15 + j] = np.float32(_clip(prev[j], -bound, bound))
        out[18 + j] = np.float32(_clip(s[j] / _FINE_POS[j], -bound, bound))
        out[21 + j] = np.float32(_clip(s[3 + j] / _FINE_VEL[j], -bound, bound))
    out[9] = np.float32(_clip(math.sin(euler[2]), -bound, bound))
    out[10] = np.float32(_clip(math.cos(euler[2]), -bound, bound))
    out[14] = np.float32(_clip((s[13] - c[C_DRY]) / c[C_PROPELLANT], -bound, bound))
    if c[C_FIELD_OBS] != 0.0:  # LandingTask.observe_field_errors
        v_track = np.empty(3)
        _tracking_velocity(s, c, v_track)
        target = np.empty(3)
        _attitude_target(s, v_track, c[C_FIELD_TAU], c, target)
        for j in range(3):  # the nose is -col, the body x axis pointing to the tail
            error = s[3 + j] - v_track[j]
            out[24 + j] = np.float32(_clip(error / c[C_FIELD_SCALE], -bound, bound))
            out[27 + j] = np.float32(_clip(error / _FINE_VEL[j], -bound, bound))
            out[30 + j] = np.float32(_clip((target[j] + col[j]) / c[C_ATT_SCALE], -bound, bound))


@njit(cache=True)
def _gaussian_sum(e0, e1, e2, c, sig):
    """``gaussian_density(e, sigma).sum(axis=1)`` for one row (sequential sum, as NumPy's)."""
    acc = 0.0
    for k in range(3):
        e = e0 if k == 0 else (e1 if k == 1 else e2)
        sigma = c[sig + k]
        q = e / sigma
        g = math.exp(-0.5 * (q * q)) / (c[C_SQRT_2PI] * sigma)
        acc = g if k == 0 else acc + g
    return acc


@njit(cache=True)
def _tracking_velocity(s, c, out):
    a = c[C_TR_A]
    height = max(s[1], 0.0)
    descent = math.sqrt(c[C_TR_VTD2] + c[C_TR_2A] * height)
    time_to_go = (descent - c[C_TR_VTD]) / a
    tau_h = max(c[C_TR_RATIO] * time_to_go, c[C_TR_MIN_TIME])
    v0 = -s[0] / tau_h
    v2 = -s[2] / tau_h
    speed_h = _norm3(v0, 0.0, v2)
    cap = c[C_TR_CAP] * max(descent - c[C_TR_CAP_OFFSET], 0.0)
    factor = min(speed_h, cap) / max(speed_h, 1e-12)
    out[0] = v0 * factor
    out[1] = -descent
    out[2] = v2 * factor


@njit(cache=True)
def _attitude_target(s, v_track, tau, c, out):
    """:func:`rocketland.envs.reward.attitude_target` for one state: the unit thrust
    direction ``out`` (3,) that steers onto the field with time constant ``tau``."""
    e0 = (v_track[0] - s[3]) / tau
    e1 = max((v_track[1] - s[4]) / tau + c[C_GRAVITY], 1e-3)
    e2 = (v_track[2] - s[5]) / tau
    horizontal = math.hypot(e0, e2)
    limit = c[C_ATT_TAN] * e1
    scale = min(1.0, limit / max(horizontal, 1e-12))
    e0 *= scale
    e2 *= scale
    dn = _norm3(e0, e1, e2)
    out[0] = e0 / dn
    out[1] = e1 / dn
    out[2] = e2 / dn


@njit(cache=True)
def step_single(state, action, steps_done, p, c, nxt, obs, terms, euler_deg):
    """One control period of one rocket (see the module docstring).

    ``state`` (14,), ``action`` (3,) float64, ``steps_done`` periods already flown; ``p`` the
    model's packed parameters, ``c`` :func:`pack_constants`. Writes ``nxt`` (14,), and unless
    it returns :data:`INVALID_ACTION` or :data:`NEEDS_TASK` also ``obs`` (float32), ``terms``
    (9, in the order of :data:`rocketland.envs.reward.TERM_NAMES`, the order the task sums
    them in) and ``euler_deg`` (3,). Returns the step's end reason, an index into
    :data:`~rocketland.envs.config.END_REASONS` (:data:`FLYING`, 0, where the episode goes on),
    or :data:`INVALID_ACTION` (a non-finite action) or :data:`NEEDS_TASK`.
    """
    for j in range(3):
        if not math.isfinite(action[j]):
            return INVALID_ACTION
    prev = np.empty(3)
    for j in range(3):
        prev[j] = _clip(action[j], -1.0, 1.0)
    control = np.empty(3)
    control[0] = c[C_HALF_RANGE] * prev[0] + c[C_MID]
    control[1] = c[C_GIMBAL] * prev[1]
    control[2] = c[C_GIMBAL] * prev[2]
    rk4_step(state, control, c[C_DT], int(c[C_SUBSTEPS]), p, nxt)
    for j in range(14):  # a diverged step (rocketland.envs.task.diverged) is the task's
        if not math.isfinite(nxt[j]):
            return NEEDS_TASK
    if max(abs(nxt[0]), abs(nxt[1]), abs(nxt[2])) > c[C_ENV_POSITION]:
        return NEEDS_TASK
    if max(abs(nxt[3]), abs(nxt[4]), abs(nxt[5])) > c[C_ENV_VELOCITY]:
        return NEEDS_TASK
    if max(abs(nxt[10]), abs(nxt[11]), abs(nxt[12])) > c[C_ENV_RATE]:
        return NEEDS_TASK
    if nxt[1] <= 0.0:
        return NEEDS_TASK  # touchdown inside the period
    # end conditions, as LandingTask.step checks them: the last listed that holds wins
    reason = FLYING
    if math.isfinite(c[C_MAX_FLIGHT_TIME]):
        if (steps_done + 1) * c[C_DT] >= c[C_MAX_FLIGHT_TIME] - 1e-9:
            reason = int(c[C_R_FLIGHT_TIME])
    if nxt[13] <= c[C_DRY] + 1e-9:
        reason = int(c[C_R_PROPELLANT])
    if max(abs(nxt[10]), abs(nxt[11]), abs(nxt[12])) > c[C_MAX_RATE]:
        reason = int(c[C_R_TUMBLING])
    if max(abs(nxt[0]), abs(nxt[2])) > c[C_MAX_HORIZONTAL] or nxt[1] > c[C_MAX_ALTITUDE]:
        reason = int(c[C_R_BOUNDS])
    euler = np.empty(3)
    euler_of(nxt, euler)
    for j in range(3):
        euler_deg[j] = euler[j] * _RAD2DEG
    tilt = max(abs(euler_deg[0] + 90.0), abs(euler_deg[1]))
    if tilt > c[C_MAX_TILT] + TILT_MARGIN_DEG:
        reason = int(c[C_R_TILT])
    elif tilt > c[C_MAX_TILT] - TILT_MARGIN_DEG:
        return NEEDS_TASK  # NumPy's degrees may fall on the other side of the limit

    observe_single(nxt, prev, euler, c, obs)
    # reward terms of a step the compiled call finishes (flying on, or ended in the air)
    terms[0] = 0.0  # success: only at a touchdown
    # fail: -(price * terminated), -0.0 while flying on
    terms[1] = -0.0 if reason == FLYING else -c[C_FAIL_PRICE + reason]
    terms[2] = c[C_FUEL] * control[0] / c[C_ISP]
    terms[3] = c[C_POSITION] * _gaussian_sum(nxt[0], nxt[1], nxt[2], c, C_SIG)
    terms[4] = c[C_VELOCITY] * _target_cosine(nxt)
    terms[5] = c[C_ANGLE] * _gaussian_sum(euler_deg[0] + 90.0, euler_deg[1], euler_deg[2], c, C_ASIG)
    v_track = np.zeros(3)
    if c[C_USES_FIELD] != 0.0:
        _tracking_velocity(nxt, c, v_track)
    if c[C_TRACKING] == 0.0 and c[C_TRACKING_REWARD] == 0.0:
        terms[6] = 0.0
    else:
        if c[C_USES_FIELD] == 0.0:
            _tracking_velocity(nxt, c, v_track)
        d0, d1, d2 = nxt[3] - v_track[0], nxt[4] - v_track[1], nxt[5] - v_track[2]
        error = math.hypot(d1, c[C_TR_W] * math.hypot(d0, d2))
        out = -c[C_TRACKING] * error
        if c[C_TRACKING_REWARD] > 0.0:
            scale = c[C_TR_FLOOR] + c[C_TR_RELATIVE] * _norm3(v_track[0], v_track[1], v_track[2])
            out += c[C_TRACKING_REWARD] * math.exp(-error / scale)
        terms[6] = out
    terms[7] = 0.0  # terminal: graded where an episode ends (no touchdown bonus in the air)
    if reason != FLYING and (c[C_TERM_VELOCITY] > 0.0 or c[C_TERM_POSITION] > 0.0):
        speed_error = math.hypot(nxt[4] + c[C_TR_VTD], c[C_TD_WEIGHT] * math.hypot(nxt[3], nxt[5]))
        miss = math.hypot(nxt[0], nxt[2])
        terms[7] = 0.0 - (c[C_TERM_VELOCITY] * speed_error + c[C_TERM_POSITION] * miss)
        if c[C_TD_BONUS] > 0.0:
            terms[7] += 0.0
    if c[C_ATT_TILT] == 0.0 and c[C_ATT_RATE] == 0.0:
        terms[8] = 0.0
    else:
        w, x, y, z = nxt[6], nxt[7], nxt[8], nxt[9]
        n0 = -(1 - 2 * (y * y + z * z))
        n1 = -(2 * (x * y + w * z))
        n2 = -(2 * (x * z - w * y))
        if c[C_ATT_TAU] > 0.0:
            if c[C_USES_FIELD] == 0.0:
                _tracking_velocity(nxt, c, v_track)
            target = np.empty(3)
            _attitude_target(nxt, v_track, c[C_ATT_TAU], c, target)
            dot = n0 * target[0] + n1 * target[1] + n2 * target[2]
            theta = math.acos(_clip(dot, -1.0, 1.0))
        else:
            theta = math.acos(_clip(n1, -1.0, 1.0))
        terms[8] = -c[C_ATT_TILT] * theta - c[C_ATT_RATE] * _norm3(nxt[10], nxt[11], nxt[12])
    return reason


@njit(cache=True)
def observe_reset(state, c, obs, euler_deg):
    """Observation (previous action 0) and Euler angles (deg) of a start state."""
    euler = np.empty(3)
    euler_of(state, euler)
    for j in range(3):
        euler_deg[j] = euler[j] * _RAD2DEG
    observe_single(state, np.zeros(3), euler, c, obs)


@njit(cache=True)
def step_rows(states, actions, steps_done, p, c, nxt, obs, terms, reward, codes):
    """:func:`step_single` on each row of ``states`` (N, 14) with ``actions`` (N, 3) and
    ``steps_done`` (N,): writes ``nxt`` (N, 14), ``obs`` (N, obs_dim), ``terms`` (9, N), their
    sum ``reward`` (N,) and the return codes ``codes`` (N,); rows whose code is
    :data:`INVALID_ACTION` or :data:`NEEDS_TASK` are left for the caller."""
    row_terms = np.empty(terms.shape[0])
    euler_deg = np.empty(3)
    for i in range(states.shape[0]):
        code = step_single(states[i], actions[i], steps_done[i], p, c, nxt[i], obs[i], row_terms, euler_deg)
        codes[i] = code
        if code >= 0:
            total = 0.0  # sum(terms.values()) in LandingTask.step: 0 + t0 + t1 + ...
            for k in range(row_terms.shape[0]):
                terms[k, i] = row_terms[k]
                total += row_terms[k]
            reward[i] = total


@njit(cache=True)
def observe_rows(states, rows, c, obs):
    """Observations (previous action 0) of the start states ``states[rows]`` into ``obs[rows]``."""
    euler_deg = np.empty(3)
    for i in rows:
        observe_reset(states[i], c, obs[i], euler_deg)
