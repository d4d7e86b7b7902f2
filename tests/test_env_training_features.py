"""Env features for learning alone: failure prices, the touchdown weight, the 'field'
observation, integer end codes and the curriculum mark."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rocketland  # noqa: F401  (registers the env)
from rocketland.envs import make_vector_env
from rocketland.envs.config import LandingConfig
from rocketland.envs.reward import failure_price, terminal_term
from rocketland.envs.task import END_REASONS, FIELD_OBS_DIM, LandingTask


def test_failure_price_follows_the_end_reason():
    task = LandingTask(LandingConfig.from_kwargs(reward={"fail": 50.0, "fail_by_reason": {"tilt_limit": 300.0}}))
    codes = np.array([END_REASONS.index(r) for r in ("tilt_limit", "landed_too_fast", "out_of_bounds")])
    assert failure_price(task.config.reward, codes).tolist() == [300.0, 50.0, 50.0]


def test_unknown_failure_reason_is_refused_with_the_allowed_list():
    with pytest.raises(ValueError, match="fail_by_reason.*tilt_limit"):
        LandingConfig.from_kwargs(reward={"fail_by_reason": {"crashed": 10.0}})
    with pytest.raises(ValueError, match="fail_by_reason\\[tilt_limit\\]"):
        LandingConfig.from_kwargs(reward={"fail_by_reason": {"tilt_limit": -1.0}})


def test_a_tipped_over_episode_pays_its_own_price():
    """A start tilted past the limit ends at once in tilt_limit, paying fail_by_reason's
    price, not lambda_fail."""
    env = gym.make("rocketland/RocketLanding-v0",
                   reward={"fail": 50.0, "fail_by_reason": {"tilt_limit": 321.0}})
    env.reset(seed=0, options={"initial_state": {"position": [0, 2000, 0], "velocity": [0, -100, 0],
                                                 "euler_deg": [-90 + 44.99, 0, 0],
                                                 "angular_velocity": [0, 0, 1.0]}})
    for _ in range(50):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 1.0, 1.0]))
        if terminated or truncated:
            break
    assert info["end_reason"] == "tilt_limit"
    assert info["reward_terms"]["fail"] == -321.0


def test_touchdown_horizontal_weight_grades_sideways_speed_harder():
    states = np.zeros((1, 14))
    states[0, 6] = 1.0
    states[0, 3:6] = [1.5, -1.0, 0.0]  # on the pad at 1.5 m/s sideways
    kwargs = {"touchdown_bonus": 100.0, "touchdown_bonus_speed_scale": 2.0}
    plain = LandingTask(LandingConfig.from_kwargs(reward=kwargs))
    weighted = LandingTask(LandingConfig.from_kwargs(reward={**kwargs, "touchdown_horizontal_weight": 2.0}))
    done = np.array([True])
    bonus_plain = terminal_term(plain.config.reward, states=states, terminated=done, touchdown=done)[0]
    bonus_weighted = terminal_term(weighted.config.reward, states=states, terminated=done,
                                          touchdown=done)[0]
    assert bonus_plain == pytest.approx(100.0 * np.exp(-0.5 * (1.5 / 2.0) ** 2))
    assert bonus_weighted == pytest.approx(100.0 * np.exp(-0.5 * (3.0 / 2.0) ** 2))


def test_field_observation_holds_the_field_errors_and_single_equals_vector():
    kwargs = {"observation": "field", "reward": {"attitude_target_time": 2.0}}
    env = gym.make("rocketland/RocketLanding-v0", **kwargs)
    venv = make_vector_env(1, seed=5, **kwargs)
    obs, _ = env.reset(seed=5)
    vobs, _ = venv.reset(seed=5)
    assert obs.shape == (FIELD_OBS_DIM,)
    np.testing.assert_array_equal(obs, vobs[0])
    task = env.unwrapped.task
    state = env.unwrapped.physics_state[None, :]
    error = state[:, 3:6] - task.tracking_velocity(state)
    np.testing.assert_allclose(obs[24:27], np.clip(error[0] / 20.0, -10, 10), rtol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, 3)
        o, r, term, trunc, _ = env.step(a)
        vo, vr, vterm, vtrunc, _ = venv.step(a[None, :])
        np.testing.assert_array_equal(o, vo[0])
        assert r == vr[0]
        if term:
            break


def test_vector_env_reports_end_codes_and_curriculum_starts():
    venv = make_vector_env(64, seed=1, initial={"low_start_fraction": 0.5, "low_start_altitude": [5.0, 10.0]})
    venv.reset(seed=1)
    assert venv._low_start.any() and not venv._low_start.all()
    low_at_start = venv._low_start.copy()
    seen_end = False
    for _ in range(60):
        _, _, term, trunc, info = venv.step(np.zeros((64, 3)))
        done = term | trunc
        if done.any():
            assert [END_REASONS[c] for c in info["end_code"][done]] == list(info["end_reason"][done])
            seen_end = True
            # episodes that ended at a low start are the curriculum's
            first = np.flatnonzero(done & low_at_start)
            assert info["curriculum_start"][first].all()
            break
    assert seen_end
