"""The compiled step (rocketland.envs.compiled) of the single env and of the vector env against
the task's NumPy step: the same transitions, bit for bit, over whole episodes, for every way an
episode can end."""

from __future__ import annotations

import tomllib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import rocketland  # noqa: F401
from rocketland.envs import END_REASONS, ENV_ID, LandingConfig, LandingTask, RocketLandingVectorEnv, compiled
from rocketland.envs import task as task_module

N = 3
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
LOW = {"low_start_fraction": 1.0, "low_start_altitude": (20.0, 120.0)}
GENEROUS = {"zone_half_width": 1e4, "zone_half_width_strict": 1e4, "max_vertical_speed": 1e3,
            "max_horizontal_speed": 1e3, "max_attitude_error_deg": 180.0}
ALL_TERMS = {"tracking": 0.05, "tracking_reward": 0.2, "tracking_horizontal_weight": 3.0,
             "touchdown_bonus": 20.0, "attitude_tilt": 0.1, "attitude_rate": 0.05,
             "attitude_target_time": 2.0, "terminal_velocity": 0.5, "terminal_position": 0.1}
# a price of its own for each end in the air, and the graded terminal term: a step that ends
# there must pay its own reason's price
PRICED = {"fail_by_reason": {"tilt_limit": 11.0, "out_of_bounds": 22.0, "tumbling": 33.0,
                             "out_of_propellant": 44.0, "flight_time_limit": 55.0},
          "terminal_velocity": 0.5, "terminal_position": 0.1, "touchdown_bonus": 20.0}
CASES = {
    "tilt_limit": ({}, 600),  # the default task
    "tilt_limit_priced": ({"reward": PRICED}, 400),
    "landed_too_fast": ({"initial": LOW}, 300),
    "optional_terms_paper_obs": ({"initial": LOW, "reward": ALL_TERMS, "observation": "paper"}, 300),
    "optional_terms_no_target": ({"initial": LOW, "reward": {**ALL_TERMS, "attitude_target_time": 0.0,
                                                             "tracking_reward": 0.0}}, 200),
    "optional_terms_field_obs_cap_offset": ({"initial": LOW, "observation": "field", "reward": {
        **ALL_TERMS, "tracking_horizontal_cap": 0.4, "tracking_horizontal_cap_offset": 1.0}}, 200),
    "landed": ({"initial": LOW, "success": GENEROUS}, 200),
    # the task every learning-alone recipe trains on (field observation, shaped reward)
    "training_task": (tomllib.loads((CONFIGS / "tasks" / "landing_alone.toml").read_text())["env_kwargs"], 300),
    "landed_tilted": ({"initial": LOW, "success": {**GENEROUS, "max_attitude_error_deg": 1e-3}}, 200),
    "landed_outside_zone": ({"initial": LOW, "success": {**GENEROUS, "zone_half_width": 1e-3,
                                                         "zone_half_width_strict": 1e-3}}, 200),
    "out_of_propellant": ({"dry_mass": 34_700.0, "reward": PRICED}, 150),
    "out_of_bounds": ({"failure": {"max_altitude": 2501.0}, "initial": {"vy": 30.0}, "reward": PRICED}, 100),
    "tumbling": ({"failure": {"max_angular_rate": 0.02}, "reward": PRICED}, 150),
    "flight_time_limit": ({"failure": {"max_flight_time": 1.5}, "reward": PRICED}, 100),
    "time_limit": ({"max_episode_steps": 12}, 100),
    # a vehicle at the edges of validation (1 cm long, 45 deg gimbal) whose first step diverges
    "non_finite_state": ({"vehicle": {"radius": 0.001, "length": 0.01, "nozzle_arm": 0.01,
                                      "gimbal_max_deg": 45.0}}, 20),
}


def _task_vector_env(config: LandingConfig, seed: int) -> RocketLandingVectorEnv:
    """The vector env with every row stepped by LandingTask (the reference)."""
    venv = RocketLandingVectorEnv(N, seed=seed, config=config)
    venv._compiled = False
    return venv


def _assert_same_step(got, expected):
    (obs, rew, term, trunc, info), (eobs, erew, eterm, etrunc, einfo) = got, expected
    np.testing.assert_array_equal(obs, eobs)
    np.testing.assert_array_equal(rew, erew)
    np.testing.assert_array_equal(term, eterm)
    np.testing.assert_array_equal(trunc, etrunc)
    assert list(info) == list(einfo)
    for key, value in einfo.items():
        if key == "reward_terms":
            assert list(info[key]) == list(value)
            for name, term_value in value.items():
                np.testing.assert_array_equal(info[key][name], term_value, err_msg=name)
        else:
            np.testing.assert_array_equal(info[key], value, err_msg=key)


def _compare(kwargs: dict, steps: int, seed: int) -> set[str]:
    config = LandingConfig.from_kwargs(**kwargs)
    compiled_venv = RocketLandingVectorEnv(N, seed=seed, config=config)
    assert compiled_venv._compiled
    venv = _task_vector_env(config, seed)
    singles = [gym.make(ENV_ID, config=config, max_episode_steps=config.max_episode_steps) for _ in range(N)]
    vobs, _ = venv.reset()
    np.testing.assert_array_equal(compiled_venv.reset()[0], vobs)
    for i, env in enumerate(singles):
        obs, info = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs, vobs[i])
        np.testing.assert_array_equal(info["state"]["euler_deg"],
                                      LandingTask.state_dict(venv.states[i:i + 1])["euler_deg"][0])
    rng = np.random.default_rng(seed)
    reasons: set[str] = set()
    for _ in range(steps):
        actions = rng.uniform(-1.3, 1.3, size=(N, 3))  # some outside the box: clipped alike
        before = venv.states
        expected = venv.step(actions)
        _assert_same_step(compiled_venv.step(actions), expected)
        np.testing.assert_array_equal(compiled_venv.states, venv.states)
        vobs, vrew, vterm, vtrunc, vinfo = expected
        for i, env in enumerate(singles):
            obs, reward, terminated, truncated, info = env.step(actions[i])
            assert (terminated, truncated) == (bool(vterm[i]), bool(vtrunc[i]))
            assert reward == vrew[i]
            assert list(info["reward_terms"]) == list(vinfo["reward_terms"])
            for name, value in info["reward_terms"].items():
                assert value == vinfo["reward_terms"][name][i], name
            done = terminated or truncated
            expected_obs = vinfo["final_obs"][i] if done else vobs[i]
            np.testing.assert_array_equal(obs, expected_obs)
            state = env.unwrapped.physics_state
            if not done:
                np.testing.assert_array_equal(state, venv.states[i])
                ref = LandingTask.state_dict(venv.states[i:i + 1])
                for key in ("position", "velocity", "euler_deg", "angular_velocity"):
                    np.testing.assert_array_equal(info["state"][key], ref[key][0])
                assert info["state"]["mass"] == ref["mass"][0]
                assert info["propellant_used_step"] == before[i, 13] - venv.states[i, 13]
            else:
                reason = info.get("end_reason", "time_limit") if not terminated else info["end_reason"]
                assert reason == vinfo["end_reason"][i]
                np.testing.assert_array_equal(info["landing_point"] if terminated else state[[0, 2]],
                                              vinfo["landing_point"][i])
                # the rest of the single env's account of the last step
                np.testing.assert_array_equal(state[3:6], vinfo["touchdown_velocity"][i])
                ref = LandingTask.state_dict(state[None, :])
                for key in ("position", "velocity", "euler_deg", "angular_velocity"):
                    np.testing.assert_array_equal(info["state"][key], ref[key][0])
                assert info["propellant_used"] == vinfo["propellant_used"][i]
                assert info["propellant_used_step"] == before[i, 13] - state[13]
                if terminated:
                    assert (info["success"], info["success_5m"]) == (vinfo["success"][i], vinfo["success_5m"][i])
                    np.testing.assert_array_equal(info["touchdown_velocity"], vinfo["touchdown_velocity"][i])
                reasons.add(reason)
                obs, _ = env.reset()
                np.testing.assert_array_equal(obs, vobs[i])
                np.testing.assert_array_equal(env.unwrapped.physics_state, venv.states[i])
    return reasons


@pytest.mark.parametrize("case", sorted(CASES))
def test_single_env_steps_equal_the_vector_env(case):
    kwargs, steps = CASES[case]
    reasons = _compare(kwargs, steps, seed=11)
    if case in END_REASONS:
        assert case in reasons, f"{case} never happened: {sorted(reasons)}"


AIRBORNE_ENDS = ("tilt_limit", "out_of_bounds", "tumbling", "out_of_propellant", "flight_time_limit")


@pytest.mark.parametrize("case", AIRBORNE_ENDS)
def test_ends_in_the_air_are_finished_by_the_compiled_step(case, monkeypatch):
    """Only touchdowns and diverged states go through the task: an episode that ends in the
    air is the compiled step's, whole."""
    kwargs, steps = CASES[case]
    venv = RocketLandingVectorEnv(N, seed=11, **kwargs)
    ends_through_task = []
    task_step = venv.task.step

    def spy(*args, **kw):
        out = task_step(*args, **kw)
        ends_through_task.extend(END_REASONS[k] for k in out[4]["end_reason"])
        return out

    monkeypatch.setattr(venv.task, "step", spy)
    venv.reset()
    rng = np.random.default_rng(11)
    seen = set()
    for _ in range(steps):
        *_, info = venv.step(rng.uniform(-1.3, 1.3, size=(N, 3)))
        seen.update(info["end_reason"][info["end_code"] != 0])
    assert case in seen
    assert not set(ends_through_task) & set(AIRBORNE_ENDS), ends_through_task


def test_every_end_reason_is_covered_by_the_cases():
    assert set(END_REASONS[1:]) <= set(CASES)


def test_compiled_observation_uses_the_task_scales():
    np.testing.assert_array_equal(compiled._POS, task_module.POSITION_SCALE)
    np.testing.assert_array_equal(compiled._VEL, task_module.VELOCITY_SCALE)
    np.testing.assert_array_equal(compiled._FINE_POS, task_module.FINE_POSITION_SCALE)
    np.testing.assert_array_equal(compiled._FINE_VEL, task_module.FINE_VELOCITY_SCALE)
    assert compiled._RATE == task_module.RATE_SCALE
    assert compiled._RAD2DEG == np.degrees(1.0)


def test_invalid_actions_raise_and_leave_the_state():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    state = env.unwrapped.physics_state
    for bad in ([np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array(bad))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    np.testing.assert_array_equal(env.unwrapped.physics_state, state)
    obs, *_ = env.step(np.zeros((1, 3)))  # (1, 3) is accepted, as before
    assert obs.shape == (24,) and obs.dtype == np.float32
