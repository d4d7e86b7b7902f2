"""Physical start bounds, the non-finite end reason, and no NaN escaping the envs (issue 17)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rocketland.envs import ENV_ID, LandingConfig, RocketLandingVectorEnv
from rocketland.envs.task import END_REASONS, diverged

START = {"position": [0.0, 2500.0, 0.0], "velocity": [0.0, -230.0, 0.0]}
# a vehicle at the edges of what validation accepts (1 cm long, 45 deg gimbal): its first
# integrated step diverges
TINY = {"vehicle": {"radius": 0.001, "length": 0.01, "nozzle_arm": 0.01, "gimbal_max_deg": 45.0}}


@pytest.mark.parametrize("spec, field", [
    ({**START, "velocity": [0.0, -1e200, 0.0]}, r"velocity\[1\] must be in \[-3000, 3000\]"),
    ({**START, "angular_velocity": [1e300, 0.0, 0.0]}, r"angular_velocity\[0\] must be in \[-20, 20\]"),
    ({**START, "angular_velocity": [1e3, 0.0, 0.0]}, r"angular_velocity\[0\] must be in \[-20, 20\]"),
    ({**START, "position": [1e200, 2500.0, 0.0]}, r"position\[0\] must be in \[-100000, 100000\]"),
    ({**START, "position": [0.0, 1e300, 0.0]}, r"position y must be in \(0, 100000\]"),
    ({**START, "euler_deg": [1e300, 0.0, 0.0]}, r"euler_deg\[0\] must be in \[-360, 360\]"),
    ({**START, "mass": "heavy"}, "mass must be a number"),
    ({**START, "position": "abc"}, "position must be 3 numbers"),
])
def test_absurd_finite_starts_are_refused_naming_the_field_and_range(spec, field):
    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match=field):
        env.reset(options={"initial_state": spec})


@pytest.mark.parametrize("kwargs, message", [
    ({"initial": {"angular_velocity": [1e300, 0, 0]}},
     r"initial\.angular_velocity\[0\] = 1e\+300 is out of range; must be in \[-100.0, 100.0\]"),
    ({"initial": {"angular_velocity": [50.0, 0, 0]}},
     r"initial\.angular_velocity\[0\] = 50.0 is out of range; must be in \[-20.0, 20.0\]"),
    ({"initial": {"angular_velocity": [0, 0]}}, r"initial\.angular_velocity must be a list of 3 numbers"),
    ({"initial": {"low_start_fraction": 0.5, "low_start_speed_factor": [2e4, 2e4]}},
     r"initial\.low_start_speed_factor\[0\] = 20000.0 is out of range; must be in \[0.0, 10.0\]"),
    ({"initial": {"low_start_fraction": 0.5, "low_start_speed_factor": [5.0, 10.0],
                  "low_start_altitude": [30.0, 20000.0]}},
     r"initial\.low_start_speed_factor\[1\] = 10.0 is out of range; must be at most 5 .*3000 m/s start speed bound"),
    ({"initial": {"low_start_fraction": 0.5, "low_start_altitude": [-100.0, 10.0]}},
     r"initial\.low_start_altitude\[0\] = -100.0 is out of range; must be in \[1.0, 20000.0\]"),
    ({"initial": {"vx_range": [1e5, 1e5]}},
     r"initial\.vx_range\[0\] = 100000.0 is out of range; must be in \[-3000.0, 3000.0\]"),
    ({"initial": {"x_range": [10.0, -10.0]}},
     r"initial\.x_range\[1\] = -10.0 is out of range; must be in \[10.0, 100000.0\] \(not below x_range\[0\]\)"),
    ({"failure": {"max_angular_rate": 50.0}},
     r"failure\.max_angular_rate = 50.0 is out of range; must be in \[0.01, 20.0\]"),
    ({"initial": {"mass": 20_000.0}},
     r"initial\.mass = 20000.0 is out of range; must be in \(27000.0, 10000000.0\] \(above vehicle\.dry_mass\)"),
])
def test_configs_outside_the_physical_bounds_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LandingConfig.from_kwargs(**kwargs)


def test_defaults_and_shipped_training_starts_stay_valid():
    LandingConfig()
    LandingConfig.from_kwargs(dt=1.0)  # the default 2 rad/s tumbling limit turns 2 rad per step
    LandingConfig.from_kwargs(initial={"low_start_fraction": 0.3})


def test_a_diverging_step_ends_as_non_finite_state_with_a_finite_observation():
    env = gym.make(ENV_ID, **TINY)
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, _, info = env.step(np.ones(3))  # full gimbal on a 1 cm rocket
    assert terminated and info["end_reason"] == "non_finite_state"
    assert not info["success"]
    assert np.all(np.isfinite(obs)) and math.isfinite(reward)
    assert np.all(np.isfinite(env.unwrapped.physics_state))
    for value in info["state"].values():
        assert np.all(np.isfinite(value))


def test_a_nan_state_never_reaches_the_landing_judgement():
    """A body rate of 1e3 rad/s (injected past the start bounds) used to end as
    'landed_too_fast' at 2,500 m."""
    env = gym.make(ENV_ID).unwrapped
    env.reset(options={"initial_state": START})
    env._state[0, 10] = 1e3
    obs, reward, terminated, _, info = env.step(np.zeros(3))
    assert terminated and info["end_reason"] == "non_finite_state"
    assert np.all(np.isfinite(obs)) and math.isfinite(reward)
    assert info["state"]["position"][1] == pytest.approx(2500.0)  # the last finite state


def test_vector_env_ends_only_the_diverging_rocket():
    venv = RocketLandingVectorEnv(3, seed=0)
    venv.reset()
    venv._states[1, 10] = 1e3  # rocket 1 diverges on its next step
    obs, reward, terminated, truncated, info = venv.step(np.zeros((3, 3)))
    assert terminated.tolist() == [False, True, False]
    assert info["end_reason"][1] == "non_finite_state"
    assert info["end_code"][1] == END_REASONS.index("non_finite_state")
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
    assert np.all(np.isfinite(info["final_obs"]))
    assert not diverged(venv.states).any()


def test_stepping_a_terminated_episode_raises():
    env = gym.make(ENV_ID)
    env.reset(options={"initial_state": {"position": [0.0, 1.0, 0.0], "velocity": [0.0, -30.0, 0.0]}})
    _, _, terminated, _, _ = env.step(np.zeros(3))
    assert terminated
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(np.zeros(3))  # used to pay the terminal reward again
    env.reset(seed=0)
    env.step(np.zeros(3))


# ---- property: random configs at the validation edges, random states and actions --------------
EDGES = {
    ("initial", "angular_velocity"): [(0.0, 0.0, 0.0), (20.0, -20.0, 20.0), (-5.0, 0.0, 5.0)],
    ("initial", "low_start_fraction"): [0.0, 1.0],
    ("initial", "low_start_altitude"): [(1.0, 1.0), (1.0, 2500.0), (2500.0, 2500.0)],
    ("initial", "low_start_speed_factor"): [(0.0, 0.0), (10.0, 10.0), (0.7, 1.2)],
    ("initial", "vx_range"): [(-3000.0, 3000.0), (-5.0, 5.0)],
    ("initial", "vy"): [-1000.0, 1000.0, -230.0],
    ("initial", "altitude"): [2500.0, 20000.0],
    ("initial", "pitch_range_deg"): [(-360.0, 360.0), (-95.0, -85.0)],
    ("failure", "max_angular_rate"): [0.01, 2.0, 20.0],
    ("failure", "max_tilt_deg"): [1.0, 89.0],
    ("failure", "max_altitude"): [1e6, 3500.0],
    ("failure", "max_horizontal_distance"): [1e6, 1500.0],
    ("vehicle", "gimbal_max_deg"): [0.0, 45.0, 10.0],
    ("vehicle", "thrust_max"): [750e3, 1e9],
    ("vehicle", "radius"): [1.85, 0.001],
    ("vehicle", "length"): [40.0, 1000.0],
    (None, "dt"): [1e-3, 0.1, 1.0],
    (None, "observation"): ["extended", "paper", "field"],
    ("reward", "tracking_reward"): [0.0, 1e3],
    ("reward", "tracking"): [0.0, 1e3],
    ("reward", "attitude_rate"): [0.0, 1e3],
}


@st.composite
def edge_configs(draw):
    kwargs: dict = {}
    for (group, name), values in EDGES.items():
        value = draw(st.sampled_from(values))
        if group is None:
            kwargs[name] = value
        else:
            kwargs.setdefault(group, {})[name] = value
    return kwargs


def _finite_state():
    bound = st.floats(-1.0, 1.0)
    return st.fixed_dictionaries({
        "position": st.tuples(st.floats(-1e5, 1e5), st.floats(1e-3, 1e5), st.floats(-1e5, 1e5)),
        "velocity": st.tuples(*(st.floats(-3000.0, 3000.0),) * 3),
        "euler_deg": st.tuples(*(st.floats(-360.0, 360.0),) * 3),
        "unit_rates": st.tuples(bound, bound, bound),
    })


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kwargs=edge_configs(), start=st.one_of(st.none(), _finite_state()), seed=st.integers(0, 2**16),
       actions=st.lists(st.tuples(*(st.floats(-2.0, 2.0),) * 3), min_size=1, max_size=25))
def test_no_non_finite_number_escapes_single_or_vector_env(kwargs, start, seed, actions):
    try:
        config = LandingConfig.from_kwargs(**kwargs)
    except ValueError:
        return  # refused with a message: nothing escapes
    options = None
    if start is not None:
        rates = [w * config.max_start_rate for w in start.pop("unit_rates")]
        options = {"initial_state": {**start, "angular_velocity": rates}}
    env = gym.make(ENV_ID, config=config)
    venv = RocketLandingVectorEnv(2, seed=seed, config=config)
    obs, _ = env.reset(seed=seed, options=options)
    vobs, _ = venv.reset()
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(vobs))
    for a in actions:
        a = np.asarray(a)
        obs, reward, terminated, truncated, info = env.step(a)
        assert np.all(np.isfinite(obs)) and math.isfinite(reward), info.get("end_reason")
        assert all(math.isfinite(v) for v in info["reward_terms"].values())
        if terminated or truncated:
            obs, _ = env.reset(seed=seed + 1)
        vobs, vreward, _, _, vinfo = venv.step(np.stack([a, -a]))
        assert np.all(np.isfinite(vobs)) and np.all(np.isfinite(vreward))
        assert np.all(np.isfinite(vinfo.get("final_obs", vobs)))
        assert np.all(np.isfinite(venv.states))
