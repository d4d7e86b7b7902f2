"""Disturbance and uncertainty models: each against a closed form or a statistic with an
explicit tolerance, everything-off bit-identical to the nominal task, seeding, validation."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

import rocketland  # noqa: F401  (registers the env)
from rocketland.envs import ENV_ID, LandingConfig, make_vector_env
from rocketland.envs.disturbances import (
    SCENARIOS,
    DisturbanceBatch,
    Disturbances,
    parse_scenario,
    rotate_body,
    scenario_kwargs,
)
from rocketland.physics import RocketModel, initial_state, kernels
from rocketland.physics import disturbances as pd
from rocketland.physics.constants import STANDARD_GRAVITY
from rocketland.physics.frames import quat_to_matrix

ALL_OFF = {"wind": {"mean_speed_20ft": 0.0, "turbulence": "none"},
           "engine": {"thrust_bias": 0.0, "thrust_noise": 0.0, "misalignment_deg": 0.0},
           "vehicle": {"dry_mass": 0.0, "isp": 0.0, "inertia": 0.0},
           "navigation": {"position_noise": 0.0, "position_bias": 0.0, "velocity_noise": 0.0,
                          "velocity_bias": 0.0, "attitude_noise_deg": 0.0, "attitude_bias_deg": 0.0,
                          "rate_noise": 0.0},
           "actuator": {"throttle_time_constant": 0.0, "gimbal_time_constant": 0.0, "throttle_rate": 0.0,
                        "gimbal_rate_deg": 0.0},
           "initial_box_scale": 1.0, "randomize": {"scenarios": [], "levels": [1, 2, 3], "nominal_fraction": 0.0}}
EVERYTHING = {"wind": {"mean_speed_20ft": 12.0, "turbulence": "moderate"},
              "engine": {"thrust_bias": 0.03, "thrust_noise": 0.01, "misalignment_deg": 0.3},
              "vehicle": {"dry_mass": 0.05, "isp": 0.01, "inertia": 0.1},
              "navigation": {"position_noise": 1.0, "position_bias": 1.0, "velocity_noise": 0.1,
                             "velocity_bias": 0.05, "attitude_noise_deg": 0.2, "attitude_bias_deg": 0.2,
                             "rate_noise": 0.003},
              "actuator": {"throttle_time_constant": 0.2, "gimbal_time_constant": 0.1, "throttle_rate": 5e5,
                           "gimbal_rate_deg": 10.0},
              "initial_box_scale": 1.5}


def _rollout_vector(kwargs, steps=250, n=32, seed=3):
    venv = make_vector_env(n, seed=seed, **kwargs)
    obs, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = [obs]
    for _ in range(steps):
        action = rng.uniform(-1, 1, (n, 3)) * 0.3 + np.array([0.6, 0.0, 0.0])
        obs, reward, terminated, truncated, _ = venv.step(action)
        out += [obs, reward, terminated, truncated, venv.states]
    return out


# -- everything off ----------------------------------------------------------------------------
@pytest.mark.parametrize("observation", ["extended", "field"])
def test_all_models_explicitly_off_equal_the_default_bit_for_bit(observation):
    assert not Disturbances(**ALL_OFF).on
    default = _rollout_vector({"observation": observation})
    off = _rollout_vector({"observation": observation, "disturbances": ALL_OFF})
    assert len(default) == len(off)
    for a, b in zip(default, off, strict=True):
        np.testing.assert_array_equal(a, b)
    # and the single env (its compiled fast path stays on when everything is off)
    envs = [gym.make(ENV_ID, observation=observation), gym.make(ENV_ID, observation=observation, disturbances=ALL_OFF)]
    assert envs[1].unwrapped._compiled
    runs = []
    for env in envs:
        rng = np.random.default_rng(1)
        obs, _ = env.reset(seed=5)
        seen = [obs]
        for _ in range(300):
            obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 3) * 0.3 + [0.6, 0, 0])
            seen += [obs, reward]
            assert "estimate" not in info
            if terminated or truncated:
                obs, _ = env.reset()
                seen.append(obs)
        runs.append(seen)
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)


def test_disturbance_machinery_at_zero_effect_reproduces_the_nominal_step_bit_for_bit():
    """Every model switched on at the batch level (domain randomisation over all scenarios),
    every episode drawn nominal: the per-rocket kernel, the actuator, thrust, wind and
    navigation code paths all run, and the transitions equal the nominal task's exactly,
    touchdowns included."""
    n = 24
    dr = {"randomize": {"scenarios": list(SCENARIOS), "nominal_fraction": 1.0}}
    envs = [make_vector_env(n, seed=2, max_episode_steps=2000), make_vector_env(n, seed=2, disturbances=dr,
                                                                               max_episode_steps=2000)]
    assert envs[1]._dist.models == {"wind", "engine", "vehicle", "navigation", "actuator", "initial"}
    for env in envs:
        env.reset()
    rng = np.random.default_rng(4)
    starts = np.stack([initial_state([rng.uniform(-20, 20), rng.uniform(20, 300), 0.0],
                                     [0.0, -rng.uniform(5, 40), 0.0]) for _ in range(n)])
    for env in envs:
        env._states = starts.copy()
    alive = np.ones(n, dtype=bool)
    touchdowns = 0
    for _ in range(200):
        action = rng.uniform(-1, 1, (n, 3))
        a = envs[0].step(action)
        b = envs[1].step(action)
        done = a[2] | a[3]
        for x, y in zip(a[1:4], b[1:4], strict=True):  # reward, terminated, truncated
            np.testing.assert_array_equal(x[alive], y[alive])
        np.testing.assert_array_equal(a[0][alive & ~done], b[0][alive & ~done])
        if np.any(alive & done):
            np.testing.assert_array_equal(a[4]["final_obs"][alive & done], b[4]["final_obs"][alive & done])
        keep = alive & ~done
        touchdowns += int(np.sum(alive & a[2] & np.char.startswith(a[4]["end_reason"].astype(str), "landed")))
        alive = keep
        if not alive.any():
            break
    assert touchdowns >= 5


def test_single_env_and_vector_env_draw_the_same_disturbances():
    n, seed = 4, 21
    venv = make_vector_env(n, seed=seed, max_episode_steps=80, disturbances=EVERYTHING)
    singles = [gym.make(ENV_ID, max_episode_steps=80, disturbances=EVERYTHING) for _ in range(n)]
    obs_v, _ = venv.reset()
    obs_s = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs_v, obs_s)
    rng = np.random.default_rng(0)
    for _ in range(120):
        actions = rng.uniform(-1, 1, (n, 3)) * 0.2 + [0.7, 0, 0]
        obs_v, r_v, term_v, trunc_v, info = venv.step(actions)
        for i, env in enumerate(singles):
            o, r, term, trunc, inf = env.step(actions[i])
            assert r == r_v[i] and term == term_v[i] and trunc == trunc_v[i]
            if term or trunc:
                o, _ = env.reset()
            np.testing.assert_array_equal(obs_v[i], o)


def test_same_seed_same_episode_and_each_level_keeps_the_signs():
    a = _rollout_vector({"disturbances": EVERYTHING}, steps=40, n=4)
    b = _rollout_vector({"disturbances": EVERYTHING}, steps=40, n=4)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    config = LandingConfig()
    signs = []
    for level in (1, 2, 3):
        batch = DisturbanceBatch(LandingConfig.from_kwargs(disturbances=scenario_kwargs("thrust", level)),
                                 1, config.build_model().params)
        batch.begin(0, np.random.default_rng(9))
        signs.append((np.sign(batch.thrust_error[0]), batch.misalignment[0] / np.linalg.norm(batch.misalignment[0])))
    for s in signs[1:]:
        assert s[0] == signs[0][0]
        np.testing.assert_allclose(s[1], signs[0][1], rtol=0, atol=1e-15)


# -- (a) wind ------------------------------------------------------------------------------------
def test_dryden_scales_are_mil_f_8785c():
    ft = pd.FOOT
    h = 500.0  # ft
    lu, lv, lw, su, sv, sw = pd.dryden_scales(h * ft, 2)
    d = 0.177 + 0.000823 * h
    assert lw == pytest.approx(h * ft, rel=1e-12)
    assert lu == lv == pytest.approx(h / d**1.2 * ft, rel=1e-12)
    w20 = 30.0 * pd.KNOT
    assert sw == pytest.approx(0.1 * w20, rel=1e-12)
    assert su == sv == pytest.approx(0.1 * w20 / d**0.4, rel=1e-12)
    # above 2000 ft: L = 1750 ft; sigma from the table (severe, 3750 ft: 16.0 ft/s)
    lu, lv, lw, su, sv, sw = pd.dryden_scales(3750.0 * ft, 3)
    assert lu == lv == lw == pytest.approx(1750.0 * ft, rel=1e-12)
    assert su == sv == sw == pytest.approx(16.0 * ft, rel=1e-12)
    # between 1000 and 2000 ft: linear
    mid = pd.dryden_scales(1500.0 * ft, 1)
    lo, hi = pd.dryden_scales(1000.0 * ft, 1), pd.dryden_scales(2000.0 * ft, 1)
    np.testing.assert_allclose(mid, 0.5 * (np.array(lo) + np.array(hi)), rtol=1e-12)
    assert pd.dryden_scales(100.0, 0)[3:] == (0.0, 0.0, 0.0)


def test_mean_wind_profile_is_the_log_law():
    w20 = 10.0
    assert pd.mean_wind_speed(20.0 * pd.FOOT, w20) == pytest.approx(w20, rel=1e-12)
    h = 300.0 * pd.FOOT
    assert pd.mean_wind_speed(h, w20) == pytest.approx(w20 * math.log(300 / 0.15) / math.log(20 / 0.15), rel=1e-12)
    assert pd.mean_wind_speed(2000.0, w20) == pd.mean_wind_speed(1000.0 * pd.FOOT, w20)


def test_dryden_filters_without_noise_follow_their_exact_transition():
    x = 0.37  # dt / T
    z = np.array([[0.8, 0.5, -0.2, 0.5, -0.2]])
    lu, lv, lw, su, sv, sw = pd.dryden_scales(50.0, 2)
    v = 30.0
    dt_u = x * lu / v  # one step with dt / T_u = x
    filters = z.copy()
    out = np.empty((1, 3))
    pd.dryden_step(filters, np.array([v]), np.array([50.0]), np.array([2]), dt_u, np.zeros((1, 5)), out)
    assert filters[0, 0] == pytest.approx(0.8 * math.exp(-x), rel=1e-14)
    xv = v * dt_u / lv
    assert filters[0, 1] == pytest.approx(0.5 * math.exp(-xv), rel=1e-14)
    assert filters[0, 2] == pytest.approx(math.exp(-xv) * (math.sqrt(2) * xv * 0.5 - 0.2), rel=1e-13)


@pytest.fixture(scope="module")
def gusts():
    """4000 rockets flying 40 s through moderate turbulence at 100 m, 50 m/s."""
    n, steps, dt, v, h = 4000, 400, 0.1, 50.0, 100.0
    rng = np.random.default_rng(0)
    filters = pd.stationary_dryden_states(rng.standard_normal((n, 5)))
    keys = np.arange(1, n + 1, dtype=np.uint64)
    noise, out = np.empty((n, 5)), np.empty((n, 3))
    record = np.empty((steps, n, 3))
    for k in range(steps):
        pd.normal_noise(keys, np.full(n, k), 0, noise)
        pd.dryden_step(filters, np.full(n, v), np.full(n, h), np.full(n, 2), dt, noise, out)
        record[k] = out
    scales = pd.dryden_scales(h, 2)
    return record, dt, np.array(scales[:3]) / v, np.array(scales[3:])


def test_dryden_gust_variances_match_the_intensities(gusts):
    record, _, _, sigma = gusts
    std = record.std(axis=(0, 1))
    # ~4000 x (40 s / 2 T) effectively independent samples: a few % at most
    np.testing.assert_allclose(std, sigma, rtol=0.03)


def test_dryden_gust_correlations_match_the_closed_forms(gusts):
    record, dt, times, _ = gusts
    var = (record**2).mean(axis=(0, 1))
    for lag in (5, 10, 20, 40):
        tau = lag * dt
        r = (record[lag:] * record[:-lag]).mean(axis=(0, 1)) / var
        expected = [math.exp(-tau / times[0]),
                    (1 - tau / (2 * times[1])) * math.exp(-tau / times[1]),
                    (1 - tau / (2 * times[2])) * math.exp(-tau / times[2])]
        np.testing.assert_allclose(r, expected, atol=0.03)
    # correlation time of u: R_u falls to 1/e at T_u = L_u / V
    lags = np.arange(1, 150)
    r_u = np.array([(record[k:, :, 0] * record[:-k, :, 0]).mean() for k in lags]) / var[0]
    t_e = lags[np.argmax(r_u < math.exp(-1))] * dt
    assert t_e == pytest.approx(times[0], rel=0.05)
    # the vertical gust's correlation crosses zero at 2 T_w
    r_w = np.array([(record[k:, :, 2] * record[:-k, :, 2]).mean() for k in lags]) / var[2]
    assert lags[np.argmax(r_w < 0)] * dt == pytest.approx(2 * times[2], abs=0.25)


def test_wind_enters_only_the_air_relative_velocity():
    """Air moving with the rocket: no drag at all, whatever the speed."""
    model = RocketModel()
    x = initial_state([0, 1500, 0], [20, -150, 5], euler_deg=[-88, 2, 0])
    control = model.vehicle.action_to_control(np.array([0.3, 0.1, -0.2]))
    no_drag = RocketModel(forces=dataclasses.replace(model.forces, drag=False))
    p = model.params
    p[kernels.P_WIND:kernels.P_WIND + 3] = x[3:6]
    out = np.empty((1, 14))
    kernels.derivative_batch(x[None, :], control[None, :], p, out)
    np.testing.assert_allclose(out[0], no_drag.derivative(x, control), rtol=0, atol=1e-12)
    still = model.derivative(x, control)
    assert np.linalg.norm(still[3:6] - out[0, 3:6]) > 1.0  # and drag is large without the wind


def test_wind_scenario_moves_the_air_and_not_the_rocket_state():
    env = gym.make(ENV_ID, disturbances=scenario_kwargs("wind", 3))
    env.reset(seed=0)
    dist = env.unwrapped._dist
    winds = []
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([0.6, 0.0, 0.0]))
        winds.append(dist.wind[0].copy())
        np.testing.assert_array_equal(info["estimate"]["position"], info["state"]["position"])
    winds = np.array(winds)
    mean = pd.mean_wind_speed(2400.0, 45 * pd.KNOT)
    horizontal = np.hypot(winds[:, 0], winds[:, 2])
    assert abs(horizontal.mean() - mean) < 4 * pd.dryden_scales(2400.0, 3)[3]
    assert winds[:, 1].std() > 0.1  # vertical gusts


# -- noise ----------------------------------------------------------------------------------------
def _splitmix64(x: int) -> int:
    m = (1 << 64) - 1
    z = (x + 0x9E3779B97F4A7C15) & m
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & m
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & m
    return z ^ (z >> 31)


def test_counter_noise_is_splitmix64_box_muller_and_standard_normal():
    key, counter, channel = 123456789, 7, 3
    out = np.empty((1, 2))
    pd.normal_noise(np.array([key], dtype=np.uint64), np.array([counter]), channel, out)
    index = (counter * 64 + channel) * 2
    u = [((_splitmix64(key ^ _splitmix64(index + j)) >> 11) + 0.5) / 2**53 for j in (0, 1)]
    radius = math.sqrt(-2 * math.log(u[0]))
    assert out[0, 0] == pytest.approx(radius * math.cos(2 * math.pi * u[1]), rel=1e-15)
    assert out[0, 1] == pytest.approx(radius * math.sin(2 * math.pi * u[1]), rel=1e-15)
    n = 100_000
    out = np.empty((n, 4))
    pd.normal_noise(np.full(n, 99, dtype=np.uint64), np.arange(n), 0, out)
    tol = 5 / math.sqrt(n)
    np.testing.assert_allclose(out.mean(axis=0), 0.0, atol=tol)
    np.testing.assert_allclose(out.std(axis=0), 1.0, atol=tol)
    assert abs(np.corrcoef(out[:, 0], out[:, 1])[0, 1]) < tol  # channels
    assert abs(np.corrcoef(out[:-1, 0], out[1:, 0])[0, 1]) < tol  # counters
    other = np.empty((n, 1))
    pd.normal_noise(np.full(n, 100, dtype=np.uint64), np.arange(n), 0, other)
    assert abs(np.corrcoef(out[:, 0], other[:, 0])[0, 1]) < tol  # keys
    assert abs(np.mean(out[:, 0] ** 4) - 3.0) < 0.1  # Gaussian tails (kurtosis 3)


# -- (b) thrust ------------------------------------------------------------------------------------
def _batch(disturbances: dict, n: int, seed: int = 0) -> DisturbanceBatch:
    config = LandingConfig.from_kwargs(disturbances=disturbances)
    batch = DisturbanceBatch(config, n, config.build_model().params)
    rng = np.random.default_rng(seed)
    for i in range(n):
        batch.begin(i, rng)
    return batch


def test_thrust_bias_noise_and_misalignment_geometry():
    n, steps, bias, noise, tilt = 400, 250, 0.03, 0.01, 0.3
    batch = _batch({"engine": {"thrust_bias": bias, "thrust_noise": noise, "misalignment_deg": tilt}}, n)
    command = np.tile([500e3, 0.02, -0.01], (n, 1))
    ratios, offsets = [], []
    for k in range(steps):
        actual = batch.controls(command, np.full(n, k))
        ratios.append(actual[:, 0] / command[:, 0])
        offsets.append(actual[:, 1:3] - command[:, 1:3])
    ratios, offsets = np.array(ratios), np.array(offsets)
    signs = np.sign(batch.thrust_error)
    np.testing.assert_array_equal(np.abs(batch.thrust_error), bias)
    assert 0.4 < np.mean(signs > 0) < 0.6
    relative = (ratios - 1.0 - batch.thrust_error) / noise  # the standardised noise
    tol = 5 / math.sqrt(n * steps)
    assert abs(relative.mean()) < tol and abs(relative.std() - 1.0) < tol
    np.testing.assert_allclose(ratios.mean(axis=0), 1.0 + batch.thrust_error, atol=5 * noise / math.sqrt(steps))
    # fixed offset of the thrust axis: length exactly the misalignment, direction uniform
    np.testing.assert_allclose(np.linalg.norm(offsets, axis=2), math.radians(tilt), rtol=1e-9)
    assert np.ptp(offsets, axis=0).max() < 1e-15
    angles = np.arctan2(offsets[0, :, 1], offsets[0, :, 0])
    assert abs(np.mean(np.cos(angles))) < 0.15 and abs(np.mean(np.sin(angles))) < 0.15


def test_misaligned_engine_torques_the_rocket_at_zero_gimbal():
    env = gym.make(ENV_ID, disturbances={"engine": {"misalignment_deg": 0.5}}, drag=False, earth_rotation=False)
    env.reset(seed=3)
    offset = env.unwrapped._dist.misalignment[0]
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0]))
    omega = info["state"]["angular_velocity"]
    config = env.unwrapped.config
    v = config.vehicle
    thrust = 0.5 * (v.thrust_max + v.thrust_min)
    inertia = v.inertia(config.initial.mass)[1, 1]
    # M = arm |T| [0, -cos dy sin dz, sin dy]; over 0.1 s, omega = M dt / I (to first order)
    expected = v.nozzle_arm * thrust * np.array([-math.cos(offset[0]) * math.sin(offset[1]), math.sin(offset[0])]) \
        * config.dt / inertia
    np.testing.assert_allclose(omega[1:], expected, rtol=0.02)


# -- (c) vehicle ------------------------------------------------------------------------------------
def test_vehicle_errors_change_the_physics_not_the_controllers_view():
    errors = {"vehicle": {"dry_mass": 0.1, "isp": 0.05, "inertia": 0.2}}
    env = gym.make(ENV_ID, disturbances=errors, drag=False, earth_rotation=False, gravity="uniform")
    nominal = gym.make(ENV_ID, drag=False, earth_rotation=False, gravity="uniform")
    start = {"position": [0, 2000, 0], "velocity": [0, -100, 0]}
    obs, info = env.reset(seed=1, options={"initial_state": start})
    obs_n, _ = nominal.reset(options={"initial_state": start})
    dist = env.unwrapped._dist
    p = dist.params[0]
    dry = env.unwrapped.config.vehicle.dry_mass
    assert abs(dist.mass_offset[0]) == pytest.approx(0.1 * dry, rel=1e-12)
    assert info["true_mass"] == pytest.approx(35_000 + dist.mass_offset[0], rel=1e-15)
    assert info["estimate"]["mass"] == info["state"]["mass"] == 35_000
    np.testing.assert_array_equal(obs, obs_n)  # the propellant fraction is not changed
    isp_scale = p[kernels.P_EXHAUST_VELOCITY] / env.unwrapped.task.model.params[kernels.P_EXHAUST_VELOCITY]
    assert abs(isp_scale - 1.0) == pytest.approx(0.05, rel=1e-12)
    assert abs(p[kernels.P_INERTIA_SCALE] - 1.0) == pytest.approx(0.2, rel=1e-12)
    _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0]))
    _, _, _, _, info_n = nominal.step(np.array([1.0, 0.0, 0.0]))
    burnt, burnt_n = 35_000 - info["estimate"]["mass"], 35_000 - info_n["state"]["mass"]
    assert burnt == pytest.approx(burnt_n / isp_scale, rel=1e-9)  # flow = T / (Isp g0)
    # vertical acceleration: T / m_true - g against T / m
    thrust = env.unwrapped.config.vehicle.thrust_max
    dv = info["state"]["velocity"][1] + 100.0
    m_mean = 35_000 + dist.mass_offset[0] - 0.5 * burnt
    assert dv == pytest.approx((thrust / m_mean - STANDARD_GRAVITY) * 0.1, rel=1e-6)


def test_inertia_error_scales_the_angular_acceleration():
    model = RocketModel()
    x = initial_state([0, 1500, 0], [0, -150, 0])
    control = model.vehicle.action_to_control(np.array([0.5, 0.4, -0.3]))
    p = model.params
    p[kernels.P_INERTIA_SCALE] = 1.25
    out = np.empty((1, 14))
    kernels.derivative_batch(x[None, :], control[None, :], p, out)
    np.testing.assert_allclose(out[0, 11:13], model.derivative(x, control)[11:13] / 1.25, rtol=1e-12)


# -- (d) navigation ----------------------------------------------------------------------------------
def test_navigation_noise_and_bias_statistics_and_geometry():
    n, steps = 300, 200
    nav = {"position_noise": 2.0, "position_bias": 3.0, "velocity_noise": 0.2, "velocity_bias": 0.1,
           "attitude_noise_deg": 0.5, "attitude_bias_deg": 1.0, "rate_noise": 0.01}
    batch = _batch({"navigation": nav}, n)
    states = np.tile(initial_state([10, 500, -20], [1, -50, 2], euler_deg=[-88, 3, 1]), (n, 1))
    errors, angles = [], []
    for k in range(steps):
        est = batch.estimate(states, np.full(n, k))
        errors.append(est[:, [0, 1, 2, 3, 4, 5, 10, 11, 12]] - states[:, [0, 1, 2, 3, 4, 5, 10, 11, 12]])
        # rotation from the true to the estimated attitude, in body axes
        r_true, r_est = quat_to_matrix(states[:, 6:10]), quat_to_matrix(est[:, 6:10])
        rel = np.einsum("nji,njk->nik", r_true, r_est)
        angles.append(0.5 * np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0],
                                      rel[:, 1, 0] - rel[:, 0, 1]], axis=1))
    errors, angles = np.array(errors), np.array(angles)
    bias = batch.nav_bias
    np.testing.assert_allclose(np.linalg.norm(bias[:, 0:3], axis=1), 3.0, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(bias[:, 3:6], axis=1), 0.1, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(bias[:, 6:9], axis=1), math.radians(1.0), rtol=1e-12)
    tol = 5 / math.sqrt(steps)
    np.testing.assert_allclose(errors[..., 0:3].mean(axis=0), bias[:, 0:3], atol=2.0 * tol)
    np.testing.assert_allclose(errors[..., 3:6].mean(axis=0), bias[:, 3:6], atol=0.2 * tol)
    noise = errors - np.concatenate([bias[:, 0:6], np.zeros((n, 3))], axis=1)
    tol_std = 5 / math.sqrt(2 * n * steps)
    for cols, sd in (((0, 1, 2), 2.0), ((3, 4, 5), 0.2), ((6, 7, 8), 0.01)):
        assert noise[..., cols].std() / sd == pytest.approx(1.0, abs=tol_std)
        assert abs(noise[..., cols].mean() / sd) < 5 / math.sqrt(3 * n * steps)
    np.testing.assert_allclose(angles.mean(axis=0), bias[:, 6:9], atol=math.radians(0.5) * tol * 1.1)
    assert (angles - bias[:, 6:9]).std() / math.radians(0.5) == pytest.approx(1.0, abs=0.02)
    # mass and the true state untouched
    np.testing.assert_array_equal(est[:, 13], states[:, 13])


def test_rotate_body_is_a_rotation_about_body_axes():
    q = initial_state([0, 1, 0], [0, 0, 0], euler_deg=[-80, 4, 7])[6:10][None, :]
    angle = np.array([[0.0, 0.0, 0.3]])
    rotated = rotate_body(q, angle)
    np.testing.assert_allclose(np.linalg.norm(rotated), 1.0, rtol=1e-14)
    r0, r1 = quat_to_matrix(q)[0], quat_to_matrix(rotated)[0]
    rz = np.array([[math.cos(0.3), -math.sin(0.3), 0], [math.sin(0.3), math.cos(0.3), 0], [0, 0, 1]])
    np.testing.assert_allclose(r1, r0 @ rz, atol=1e-14)
    np.testing.assert_array_equal(rotate_body(q, np.zeros((1, 3))), q)


def test_navigation_errors_reach_the_policy_observation_and_the_estimate():
    kwargs = {"disturbances": {"navigation": {"position_bias": 5.0}}}
    env = gym.make(ENV_ID, **kwargs)
    obs, info = env.reset(seed=2)
    shift = info["estimate"]["position"] - info["state"]["position"]
    assert np.linalg.norm(shift) == pytest.approx(5.0, rel=1e-12)
    np.testing.assert_allclose(obs[0:3], info["estimate"]["position"] / [500.0, 2500.0, 500.0], rtol=1e-6)


# -- (e) actuators --------------------------------------------------------------------------------
def test_actuator_lag_step_response_is_exact():
    tau, dt = 0.3, 0.1
    y = np.zeros(1)
    for k in range(1, 40):
        y = pd.actuator_step(y, np.ones(1), dt, np.array([tau]), np.array([0.0]))
        assert y[0] == pytest.approx(1.0 - math.exp(-k * dt / tau), rel=1e-12, abs=1e-15)
    assert pd.actuator_step(np.array([0.2]), np.array([0.9]), dt, np.array([0.0]), np.array([0.0]))[0] == 0.9


def test_actuator_rate_limit_is_exact():
    dt, rate = 0.1, 2.0
    y = np.array([0.0])
    path = []
    for _ in range(8):
        y = pd.actuator_step(y, np.array([1.5]), dt, np.array([0.0]), np.array([rate]))
        path.append(y[0])
    np.testing.assert_allclose(path, [0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.5], rtol=1e-12)
    # lag and rate limit together: the lag's step, capped
    y = pd.actuator_step(np.array([0.0]), np.array([1.0]), dt, np.array([0.05]), np.array([rate]))
    assert y[0] == pytest.approx(0.2, rel=1e-12)


def test_actuators_in_the_env_follow_the_command_from_mid_thrust():
    act = {"throttle_time_constant": 0.2, "gimbal_time_constant": 0.0, "throttle_rate": 0.0, "gimbal_rate_deg": 5.0}
    batch = _batch({"actuator": act}, 1)
    config = LandingConfig()
    v = config.vehicle
    command = v.action_to_control(np.array([[1.0, 1.0, -1.0]]))
    mid = 0.5 * (v.thrust_max + v.thrust_min)
    out = batch.controls(command, np.zeros(1))
    assert out[0, 0] == pytest.approx(v.thrust_max + (mid - v.thrust_max) * math.exp(-0.5), rel=1e-12)
    np.testing.assert_allclose(out[0, 1:], [math.radians(0.5), -math.radians(0.5)], rtol=1e-12)


# -- (f) initial states and domain randomisation ----------------------------------------------------
def test_wider_start_box_is_drawn_and_bounded():
    scale = 2.0
    venv = make_vector_env(600, seed=0, disturbances={"initial_box_scale": scale})
    venv.reset()
    s = venv.task.state_dict(venv.states)
    x, z, vx = s["position"][:, 0], s["position"][:, 2], s["velocity"][:, 0]
    assert np.abs(x).max() <= 1000.0 and np.abs(x).max() > 950.0
    assert np.abs(z).max() > 950.0 and np.abs(vx).max() <= 10.0 and np.abs(vx).max() > 9.5
    assert np.mean(np.abs(x) > 500.0) == pytest.approx(0.5, abs=0.08)
    with pytest.raises(ValueError, match="initial_box_scale"):
        LandingConfig.from_kwargs(disturbances={"initial_box_scale": 300.0})


def test_domain_randomisation_draws_scenarios_and_levels_per_episode():
    dr = {"randomize": {"scenarios": ["wind", "thrust"], "levels": [1, 3], "nominal_fraction": 0.2}}
    venv = make_vector_env(500, seed=0, disturbances=dr)
    venv.reset()
    drawn = venv._dist.scenario
    assert np.mean(drawn == "") == pytest.approx(0.2, abs=0.06)
    assert set(drawn) == {"", "wind:1", "wind:3", "thrust:1", "thrust:3"}
    thrust3 = drawn == "thrust:3"
    np.testing.assert_array_equal(np.abs(venv._dist.thrust_error[thrust3]), 0.05)
    assert np.all(venv._dist.thrust_error[drawn == ""] == 0.0)
    assert np.all(venv._dist.turbulence[drawn == "wind:3"] == 3)
    for _ in range(20):
        obs, reward, *_ = venv.step(np.tile([0.6, 0.0, 0.0], (500, 1)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_level_3_keeps_the_env_finite(name):
    venv = make_vector_env(16, seed=1, disturbances=scenario_kwargs(name, 3), observation="field")
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(300):
        obs, reward, terminated, truncated, info = venv.step(rng.uniform(-1, 1, (16, 3)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))


# -- validation ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("disturbances, match", [
    ({"wind": {"turbulence": "hurricane"}},
     "disturbances.wind.turbulence = 'hurricane' is not allowed; must be one of"),
    ({"wind": {"mean_speed_20ft": 80.0}},
     r"disturbances\.wind\.mean_speed_20ft = 80.0 is out of range; must be in \[0.0, 50.0\]"),
    ({"engine": {"thrust_bias": 0.9}},
     r"disturbances\.engine\.thrust_bias = 0.9 is out of range; must be in \[0.0, 0.5\]"),
    ({"engine": {"misalignment_deg": float("nan")}},
     r"disturbances\.engine\.misalignment_deg must be a number in \[0.0, 5.0\]"),
    ({"vehicle": {"inertia": -0.1}},
     r"disturbances\.vehicle\.inertia = -0.1 is out of range; must be in \[0.0, 0.9\]"),
    ({"navigation": {"speed_noise": 1.0}}, "unknown disturbances.navigation field"),
    ({"actuator": {"gimbal_rate_deg": 5000.0}},
     r"disturbances\.actuator\.gimbal_rate_deg = 5000.0 is out of range; must be in \[0.0, 1000.0\]"),
    ({"initial_box_scale": 0.5},
     r"disturbances\.initial_box_scale = 0.5 is out of range; must be in \[1.0, 10.0\]"),
    ({"randomize": {"scenarios": ["tornado"]}},
     r"disturbances\.randomize\.scenarios\[0\] = 'tornado' is not allowed; must be one of 'wind'"),
    ({"randomize": {"scenarios": ["wind"], "levels": [4]}},
     r"disturbances\.randomize\.levels\[0\] = 4 is not allowed; must be one of 1, 2, 3"),
    ({"randomize": {"scenarios": ["wind"], "levels": []}},
     r"disturbances\.randomize\.levels must be a non-empty list"),
    ({"randomize": {"scenarios": ["wind"]}, "engine": {"thrust_bias": 0.01}}, "leave disturbances.engine"),
    ({"gusts": 1}, "unknown disturbances field"),
    ({"wind": 3}, "disturbances.wind must be a WindModel"),
])
def test_bad_disturbance_settings_name_the_field_and_range(disturbances, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, disturbances=disturbances)


def test_scenario_names_and_levels_parse_or_fail_clearly():
    assert parse_scenario("wind") == ("wind", 2)
    assert parse_scenario("navigation:3") == ("navigation", 3)
    with pytest.raises(ValueError, match="unknown scenario 'gale'; allowed: wind"):
        parse_scenario("gale:1")
    with pytest.raises(ValueError, match=r"level must be one of \[1, 2, 3\], got '7'"):
        parse_scenario("wind:7")
    for name, levels in SCENARIOS.items():
        assert sorted(levels) == [1, 2, 3]
        for level in levels:
            assert Disturbances(**scenario_kwargs(name, level)).on


def test_wind_acts_after_the_compiled_single_env_step_has_run():
    """The compiled single-env step and the per-rocket kernel share the RK4 code: a stale
    compiled copy of the former must not shadow the wind of the latter (envs/compiled.py)."""
    case = {"position": [100.0, 2500.0, -200.0], "velocity": [-4.0, -230.0, 3.0]}
    states = []
    for kwargs in ({}, {"disturbances": {"wind": {"mean_speed_20ft": 20.0}}}):
        env = gym.make(ENV_ID, **kwargs)
        env.reset(seed=0, options={"initial_state": case})
        env.step(np.array([0.8, 0.0, 0.0]))
        states.append(env.unwrapped.physics_state)
    assert np.abs(states[1][3:6] - states[0][3:6]).max() > 0.01


# -- scenarios in the evaluation and the robustness sweep ---------------------------------------
def test_batched_and_sequential_evaluation_agree_under_a_scenario():
    """Each case's disturbances come from its own seed: the vector env and the single env
    fly the same gusts, biases and noise, bit for bit."""
    from rocketland import evaluation, robustness

    cases = robustness.scenario_cases(2, 4, "navigation", 3)
    seeds = robustness.case_seeds(2, 4)
    policy = robustness.with_disturbances(evaluation.make_controller("ppo"), EVERYTHING)
    optimal = [4000.0] * 2
    batched = evaluation.evaluate([policy], cases, progress=False, optimal=optimal, seeds=seeds)
    sequential = evaluation.evaluate([policy], cases, progress=False, optimal=optimal, seeds=seeds, batched=False)
    for a, b in zip(batched.controllers["ppo"]["episodes"], sequential.controllers["ppo"]["episodes"], strict=True):
        assert a == b
    nominal = evaluation.evaluate([evaluation.make_controller("ppo")], cases, progress=False, optimal=optimal,
                                  seeds=seeds)
    assert [e["landing_point"] for e in nominal.controllers["ppo"]["episodes"]] != \
        [e["landing_point"] for e in batched.controllers["ppo"]["episodes"]]


def test_the_guidance_reads_the_state_estimate(monkeypatch):
    from rocketland import evaluation

    controller = evaluation.GuidanceController()
    seen = []
    monkeypatch.setattr(controller.controller, "act", lambda state: seen.append(state) or np.zeros(3))
    truth, estimate = {"position": np.zeros(3)}, {"position": np.ones(3)}
    controller.act(np.zeros(24), {"state": truth, "estimate": estimate})
    controller.act(np.zeros(24), {"state": truth})
    assert seen == [estimate, truth]


def test_wilson_interval_closed_form():
    from rocketland.robustness import wilson_interval

    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = wilson_interval(5, 10)
    assert (low, high) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    low, high = wilson_interval(20, 20)
    assert low == pytest.approx(0.8389, abs=1e-4) and high == 1.0


def test_conditions_list_the_nominal_case_then_each_level():
    from rocketland.robustness import conditions

    assert conditions(["wind", "thrust:3", "wind:2"]) == [("nominal", None), ("wind", 1), ("wind", 2),
                                                          ("wind", 3), ("thrust", 3)]
    assert len(conditions()) == 1 + 3 * len(SCENARIOS)
    with pytest.raises(ValueError, match="unknown scenario 'storm'"):
        conditions(["storm"])


def test_robustness_command_writes_its_table_and_refuses_a_foreign_folder(tmp_path, capsys):
    from rocketland import robustness
    from rocketland.cli import main

    out = tmp_path / "rob"
    args = ["robustness", "--controller", "ppo", "--cases", "3", "--scenario", "thrust:2",
            "--scenario", "initial:3", "--out", str(out), "--quiet", "--no-figures"]
    assert main(args) == 0
    data = json_load(out / "robustness.json")
    assert [c["label"] for c in data["conditions"]] == ["nominal", "thrust:2", "initial:3"]
    assert data["conditions"][1]["disturbances"] == scenario_kwargs("thrust", 2)
    row = data["results"]["ppo"]["thrust:2"]
    assert row["episodes"] == 3 and sum(row["end_reasons"].values()) == 3
    assert row["success_interval"][0] <= row["success_rate"] <= row["success_interval"][1]
    assert data["results"]["ppo"]["nominal"]["propellant_ratio_to_nominal"] == 1.0
    assert "| thrust:2 | ppo |" in (out / "robustness.md").read_text()
    assert main(args) == 2  # an earlier run: --force needed
    assert "pass --force" in capsys.readouterr().err
    assert robustness.check_output_dir(out, force=True) == out
    (out / "notes.txt").write_text("mine")
    assert main([*args, "--force"]) == 2
    assert "not a robustness run's" in capsys.readouterr().err
    assert main(["robustness", "--scenario", "wind:9", "--out", str(tmp_path / "x")]) == 2
    assert main(["robustness", "--cases", "0", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_evaluate_with_a_scenario_records_it(tmp_path):
    from rocketland.cli import main

    out = tmp_path / "eval"
    assert main(["evaluate", "--controller", "ppo", "--episodes", "1", "--scenario", "actuator:1",
                 "--out", str(out), "--quiet", "--no-figures"]) == 0
    data = json_load(out / "results.json")
    assert data["scenario"]["name"] == "actuator" and data["scenario"]["level"] == 1
    assert data["controllers"]["ppo"]["env_kwargs"]["disturbances"] == scenario_kwargs("actuator", 1)


def json_load(path):
    import json

    return json.loads(path.read_text())


def test_ppo_trains_with_domain_randomisation_and_evaluates_nominally(tmp_path):
    from rocketland import evaluation
    from rocketland.config import config_from_dict
    from rocketland.ppo_training import PPOTrainer

    dr = {"randomize": {"scenarios": list(SCENARIOS), "levels": [1, 2, 3], "nominal_fraction": 0.25}}
    cfg = config_from_dict({"agent": {"algo": "ppo", "hidden_sizes": [16, 16], "num_steps": 32,
                                      "num_minibatches": 2, "update_epochs": 1},
                            "run": {"total_steps": 512, "num_envs": 16, "eval_every": 512, "eval_episodes": 2,
                                    "checkpoint_every": 0, "num_threads": 1, "device": "cpu", "seed": 1},
                            "env_kwargs": {"disturbances": dr}})
    trainer = PPOTrainer(cfg, tmp_path / "r", progress=False, tensorboard=False)
    assert trainer.envs._dist.randomize.on and trainer.eval_envs._dist is None  # evaluations: nominal
    summary = trainer.train()
    meta = json_load(tmp_path / "r" / "policy.json")
    assert meta["env_kwargs"]["disturbances"]["randomize"]["scenarios"] == list(SCENARIOS)
    controller = evaluation.load_policy_controller(summary["policy"])
    assert "disturbances" not in controller.env_kwargs  # training-only: evaluate flies the nominal rocket
