"""The reward of the landing task: a sum of named terms, each a documented function of a step.

``R = sum of TERMS``, in the order of :data:`TERMS` (the order the sum is taken in, and the
keys of ``info["reward_terms"]``). The first six are the paper's (Li et al. 2023, section
2.3.3): ``success``, ``fail``, ``fuel``, ``position``, ``velocity``, ``angle``. The other three
are not in the paper, off by default, and switched on by the shipped training recipes
(``configs/``; why: ``docs/results.md``): ``tracking`` (against a velocity field that can be
flown to the pad), ``terminal`` (grades the state an episode ends in) and ``attitude``. The
evaluation always scores with the defaults, the paper's reward.

Every term is ``term(rw, *, <what it reads>, **_)`` with ``rw`` the
:class:`~rocketland.envs.config.RewardParams`; :class:`RewardTerm` names the fields of
``RewardParams`` it reads. What a step hands every term (:func:`reward_terms`): ``states`` (N, 14)
after the step, ``euler_deg`` (N, 3) of those states, ``thrust`` (N,) N over the period flown,
``isp`` s, ``success`` (C1 at touchdown), ``terminated``, ``touchdown``, ``end_reason`` (index
into :data:`~rocketland.envs.config.END_REASONS`) and ``v_track``, the field at ``states`` where a
term on reads it (:attr:`RewardParams.uses_tracking_field`), else None.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rocketland.envs.config import (
    END_REASONS,
    HORIZONTAL_MIN_TIME,
    INCOME_RELATIVE,
    INCOME_SPEED_FLOOR,
    TOUCHDOWN_SPEED,
    TRACKING_DECELERATION,
)
from rocketland.physics.constants import STANDARD_GRAVITY
from rocketland.physics.frames import quat_to_matrix


# -- geometry shared with the observation ---------------------------------------------------------
def gaussian_density(error, sigma):
    """``exp(-e^2 / (2 sigma^2)) / (sqrt(2 pi) sigma)`` (paper section 2.3.3)."""
    return np.exp(-0.5 * (error / sigma) ** 2) / (math.sqrt(2.0 * math.pi) * sigma)


def unit_rows(v: np.ndarray) -> np.ndarray:
    """Each row of ``v`` divided by its norm; 0 where the norm is below 1e-9."""
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(norm > 1e-9, v / np.maximum(norm, 1e-12), 0.0)


def velocity_target_cosine(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """cos(theta_v): angle between the velocity and the direction from the rocket to the pad
    (paper 2.3.2); 0 where either vector vanishes."""
    return np.sum(unit_rows(v) * unit_rows(-r), axis=1)


def tracking_velocity(states: np.ndarray, rw) -> np.ndarray:
    """The field ``v_track(r)`` (launch frame, m/s) that the tracking terms, the attitude
    target and the ``"field"`` observation read.

    Vertically the constant-deceleration profile ``v_y = -sqrt(v_td^2 + 2 a y)``, which
    touches down at ``v_td`` after ``t_go = (sqrt(v_td^2 + 2 a y) - v_td) / a``; horizontally
    ``v_h = -r_h / tau_h`` with ``tau_h = max(c t_go, tau_min)`` (c =
    ``tracking_horizontal_ratio``: on the field the offset shrinks as t_go^2, a constant
    horizontal deceleration), so the offset is flown out before the last metres; ``|v_h|``
    capped at ``tracking_horizontal_cap (|v_y| - tracking_horizontal_cap_offset)``, so a
    learner lagging behind the field is not asked for a flat, high-tilt dash and near the pad
    the field is vertical. With the offset at ``v_td`` the cap reaches zero at the pad: without
    it a steep cap asks for up to ``cap sqrt(v_td^2 + 2 a 0.5 m)`` sideways at touchdown (1.3
    m/s at cap 0.4), where C1 allows 1 m/s.
    """
    a, v_td = TRACKING_DECELERATION, TOUCHDOWN_SPEED
    height = np.maximum(states[:, 1], 0.0)
    descent = np.sqrt(v_td**2 + 2.0 * a * height)
    time_to_go = (descent - v_td) / a
    tau_h = np.maximum(rw.tracking_horizontal_ratio * time_to_go, HORIZONTAL_MIN_TIME)
    v = -states[:, 0:3] / tau_h[:, None]
    v[:, 1] = 0.0
    speed_h = np.linalg.norm(v, axis=1)
    cap = rw.tracking_horizontal_cap * np.maximum(descent - rw.tracking_horizontal_cap_offset, 0.0)
    v *= (np.minimum(speed_h, cap) / np.maximum(speed_h, 1e-12))[:, None]
    v[:, 1] = -descent
    return v


def attitude_target(states: np.ndarray, v_track: np.ndarray | None, rw,
                    time_constant: float | None = None) -> np.ndarray:
    """Unit thrust direction ``(v_track - v)/tau_a + g y_hat`` that would steer onto the field,
    at most ``attitude_target_max_tilt_deg`` from the vertical (launch frame); ``tau_a`` is
    ``attitude_target_time`` unless ``time_constant`` is given. ``v_track``: the field at
    ``states``, computed if None."""
    if v_track is None:
        v_track = tracking_velocity(states, rw)
    d = (v_track - states[:, 3:6]) / (time_constant or rw.attitude_target_time)
    d[:, 1] = np.maximum(d[:, 1] + STANDARD_GRAVITY, 1e-3)  # thrust never points down
    horizontal = np.hypot(d[:, 0], d[:, 2])
    limit = np.tan(np.radians(rw.attitude_target_max_tilt_deg)) * d[:, 1]
    scale = np.minimum(1.0, limit / np.maximum(horizontal, 1e-12))
    d[:, 0] *= scale
    d[:, 2] *= scale
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# The RewardParams fields that tracking_velocity and attitude_target read: the shape of the
# field that the "field" observation shows a policy, so evaluation keeps them when it drops a
# policy's training reward (tests/test_reward.py checks the list is what those functions read).
FIELD_SHAPE = ("tracking_horizontal_ratio", "tracking_horizontal_cap", "tracking_horizontal_cap_offset",
               "attitude_target_time", "attitude_target_max_tilt_deg")


def failure_price(rw, end_reason: np.ndarray) -> np.ndarray:
    """``lambda_fail`` of each env's end reason: ``fail``, or its ``fail_by_reason`` entry."""
    price = np.full(end_reason.shape[0], rw.fail)
    for reason, value in rw.fail_by_reason.items():
        price[end_reason == END_REASONS.index(reason)] = value
    return price


# -- the paper's terms (section 2.3.3) --------------------------------------------------------------
def success_term(rw, *, success, **_):
    """``R_success = lambda_success`` where C1 holds at touchdown."""
    return rw.success * success


def fail_term(rw, *, terminated, success, end_reason, **_):
    """``R_fail = -lambda_fail`` where an episode ends without C1. ``fail_by_reason`` (not in
    the paper, empty by default) prices chosen end reasons apart: with one price for every
    failure, a learner that cannot yet land softly tips over on purpose as readily as it
    touches down hard; a dearer airborne failure keeps the cheaper, informative one (a
    touchdown) the one it finds."""
    return -((terminated & ~success) * failure_price(rw, end_reason))


def fuel_term(rw, *, thrust, isp, **_):
    """``R_fuel = -lambda_fuel |T| / Isp`` per step (|T| averaged over the period flown)."""
    return -rw.fuel * thrust / isp


def position_term(rw, *, states, **_):
    """``R_pos = lambda_pos / 3 sum_i N(r_i; sigma_i)`` over x, y, z (m)."""
    sig = np.asarray(rw.position_sigma)
    return rw.position / 3.0 * gaussian_density(states[:, 0:3], sig).sum(axis=1)


def velocity_term(rw, *, states, **_):
    """``R_vel = lambda_vel cos(theta_v)``, theta_v between the velocity and the direction to
    the pad."""
    return rw.velocity * velocity_target_cosine(states[:, 0:3], states[:, 3:6])


def angle_term(rw, *, euler_deg, **_):
    """``R_angle = lambda_angle / 3 [N(phi + 90) + N(psi) + N(gamma)]`` (degrees, sigma each
    of ``angle_sigma_deg``)."""
    asig = np.asarray(rw.angle_sigma_deg)
    errors = np.stack([euler_deg[:, 0] + 90.0, euler_deg[:, 1], euler_deg[:, 2]], axis=1)
    return rw.angle / 3.0 * gaussian_density(errors, asig).sum(axis=1)


# -- training terms (not in the paper; off by default) ---------------------------------------------
def tracking_term(rw, *, states, v_track=None, **_):
    """``-k_t e + k_r exp(-e / (s0 + c |v_track|))`` per step, with the error
    ``e = sqrt(e_y^2 + w^2 |e_h|^2)`` of ``v - v_track`` (``k_t = tracking``,
    ``k_r = tracking_reward``, ``w = tracking_horizontal_weight``, s0 = 2 m/s, c = 0.1).

    The penalty does not telescope (unlike potential-based shaping), so hovering costs
    ``k_t |v_track|`` per step and an early crash cannot undercut a landing. The income in
    [0, k_r] makes every step flown on the field worth having: with penalties only, every step
    costs, and ending an episode early is what a learner finds first; its relative scale makes
    the last seconds, where the field asks for a few m/s and C1 is decided, as sharp as the
    first. The field always descends, so a hover earns ~0. ``w > 1``: the field's speed is
    mostly vertical, so an isotropic error lets a sideways lag that leaves the rocket tens of
    metres off cost little while it can still be flown out. Zeros when both are 0.
    ``v_track``: the field at ``states``, computed if None."""
    if rw.tracking == 0.0 and rw.tracking_reward == 0.0:
        return np.zeros(states.shape[0])
    if v_track is None:
        v_track = tracking_velocity(states, rw)
    diff = states[:, 3:6] - v_track
    error = np.hypot(diff[:, 1], rw.tracking_horizontal_weight * np.hypot(diff[:, 0], diff[:, 2]))
    out = -rw.tracking * error
    if rw.tracking_reward > 0.0:
        scale = INCOME_SPEED_FLOOR + INCOME_RELATIVE * np.linalg.norm(v_track, axis=1)
        out += rw.tracking_reward * np.exp(-error / scale)
    return out


def terminal_term(rw, *, states, terminated, touchdown, **_):
    """Where an episode ends: ``-c_v |dv| - c_r miss``; at a touchdown also
    ``lambda_td exp(-|dv|^2 / 2 sigma_v^2 - miss^2 / 2 sigma_r^2)``; with
    ``dv = v_T - (0, -v_td, 0)``, ``|dv| = sqrt(dv_y^2 + w_td^2 |dv_h|^2)`` and
    ``miss = |(x_T, z_T)|`` (``c_v, c_r = terminal_velocity, terminal_position``,
    ``lambda_td = touchdown_bonus``, ``sigma_v, sigma_r = touchdown_bonus_speed_scale,
    touchdown_bonus_miss_scale``, ``w_td = touchdown_horizontal_weight``).

    The paper's flat ``lambda_fail`` cannot tell a 200 m/s impact from a 3 m/s one; these
    grade it. The bonus is partial credit for a near miss of C1, where the binary
    ``lambda_success`` gives none until the first success is found; ``w_td > 1`` because C1
    allows 2 m/s down but only 1 m/s sideways. Zeros when all are off."""
    out = np.zeros(states.shape[0])
    graded = rw.terminal_velocity > 0.0 or rw.terminal_position > 0.0
    if not ((graded and np.any(terminated)) or (rw.touchdown_bonus > 0.0 and np.any(touchdown))):
        return out
    dv = states[:, 3:6].copy()
    dv[:, 1] += TOUCHDOWN_SPEED
    speed_error = np.hypot(dv[:, 1], rw.touchdown_horizontal_weight * np.hypot(dv[:, 0], dv[:, 2]))
    miss = np.hypot(states[:, 0], states[:, 2])
    if graded:
        out -= np.where(terminated, rw.terminal_velocity * speed_error + rw.terminal_position * miss, 0.0)
    if rw.touchdown_bonus > 0.0:
        grade = np.exp(-0.5 * (speed_error / rw.touchdown_bonus_speed_scale) ** 2
                       - 0.5 * (miss / rw.touchdown_bonus_miss_scale) ** 2)
        out += np.where(touchdown, rw.touchdown_bonus * grade, 0.0)
    return out


def attitude_term(rw, *, states, v_track=None, **_):
    """``-k_tilt theta - k_rate |omega|`` per step (``attitude_tilt``, ``attitude_rate``; theta
    in rad, body rates in rad/s), as in Gaudet, Linares & Furfaro's 6-DOF landing reward
    (Adv. Space Res. 2020): no horizontal acceleration bought with tilts that cannot be
    stopped. theta is the angle of the body axis from the vertical, or, with
    ``attitude_target_time`` tau_a > 0, from :func:`attitude_target` (the attitude loop then
    gets a direct signal instead of one through two more integrations). Zeros when both are 0.
    ``v_track``: the field at ``states``, computed if None."""
    if rw.attitude_tilt == 0.0 and rw.attitude_rate == 0.0:
        return np.zeros(states.shape[0])
    nose = -quat_to_matrix(states[:, 6:10])[:, :, 0]  # body x points to the tail
    if rw.attitude_target_time > 0.0:
        target = attitude_target(states, v_track, rw)
        theta = np.arccos(np.clip(np.sum(nose * target, axis=1), -1.0, 1.0))
    else:
        theta = np.arccos(np.clip(nose[:, 1], -1.0, 1.0))
    return -rw.attitude_tilt * theta - rw.attitude_rate * np.linalg.norm(states[:, 10:13], axis=1)


@dataclass(frozen=True)
class RewardTerm:
    """One named term of the reward: its function and the RewardParams fields it reads."""

    name: str
    compute: Callable[..., np.ndarray]
    params: tuple[str, ...]
    paper: bool  # one of the paper's six terms

    @property
    def doc(self) -> str:
        return self.compute.__doc__ or ""


TERMS = (
    RewardTerm("success", success_term, ("success",), True),
    RewardTerm("fail", fail_term, ("fail", "fail_by_reason"), True),
    RewardTerm("fuel", fuel_term, ("fuel",), True),
    RewardTerm("position", position_term, ("position", "position_sigma"), True),
    RewardTerm("velocity", velocity_term, ("velocity",), True),
    RewardTerm("angle", angle_term, ("angle", "angle_sigma_deg"), True),
    RewardTerm("tracking", tracking_term,
               ("tracking", "tracking_reward", "tracking_horizontal_weight",
                "tracking_horizontal_ratio", "tracking_horizontal_cap",
                "tracking_horizontal_cap_offset"), False),
    RewardTerm("terminal", terminal_term,
               ("terminal_velocity", "terminal_position", "touchdown_bonus", "touchdown_bonus_speed_scale",
                "touchdown_bonus_miss_scale", "touchdown_horizontal_weight"), False),
    RewardTerm("attitude", attitude_term,
               ("attitude_tilt", "attitude_rate", "attitude_target_time", "attitude_target_max_tilt_deg"),
               False),
)
TERM_NAMES = tuple(t.name for t in TERMS)


def reward_terms(rw, **step) -> dict[str, np.ndarray]:
    """Every term of :data:`TERMS` on one step (the keywords of the module docstring), in
    order; the reward is their sum, ``sum(terms.values())``."""
    return {t.name: t.compute(rw, **step) for t in TERMS}


__all__ = ["TERMS", "TERM_NAMES", "RewardTerm", "attitude_target", "failure_price",
           "gaussian_density", "reward_terms", "tracking_velocity", "unit_rows", "velocity_target_cosine"]
