"""The Gymnasium environment: API conformance, reproducibility, physics sanity, edge cases."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import rocketland  # noqa: F401  (registers the env)
from rocketland.envs import ENV_ID, LandingConfig, RocketLandingEnv, make_vector_env
from rocketland.envs.config import TOUCHDOWN_SPEED, TRACKING_DECELERATION
from rocketland.envs.reward import tracking_term
from rocketland.envs.task import LandingTask
from rocketland.physics import initial_state
from rocketland.physics.constants import STANDARD_GRAVITY

FLAT_VACUUM = {"drag": False, "earth_rotation": False, "gravity": "uniform"}


def hover_action(mass: float, config: LandingConfig) -> np.ndarray:
    """Normalised throttle that balances uniform gravity, straight gimbal."""
    v = config.vehicle
    thrust = mass * STANDARD_GRAVITY
    return np.array([(thrust - 0.5 * (v.thrust_max + v.thrust_min)) / (0.5 * (v.thrust_max - v.thrust_min)), 0, 0])


def test_check_env_passes_without_warnings():
    for observation in ("extended", "paper"):
        env = gym.make(ENV_ID, observation=observation)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped, skip_render_check=True)


def test_registration_has_time_limit_and_make_works():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == 400
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert set(info["state"]) == {"position", "velocity", "euler_deg", "angular_velocity", "mass"}


def test_seeded_resets_and_steps_are_reproducible():
    def rollout(seed):
        env = gym.make(ENV_ID)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = [obs]
        for _ in range(50):
            obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 3))
            out.append(np.append(obs, r))
            if term or trunc:
                break
        return out

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_pickling_round_trips():
    env = RocketLandingEnv(observation="paper", reward={"success": 123.0})
    env.reset(seed=5)
    env.step(np.zeros(3))
    clone = pickle.loads(pickle.dumps(env))
    assert clone.config == env.config
    np.testing.assert_array_equal(clone.physics_state, env.physics_state)
    a, b = env.step(np.ones(3) * 0.3), clone.step(np.ones(3) * 0.3)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]


def test_exact_initial_state_and_info_state_round_trip():
    env = RocketLandingEnv()
    spec = {"position": [12.0, 2400.0, -30.0], "velocity": [1.0, -200.0, 2.0],
            "euler_deg": [-88.0, 2.0, 1.0], "angular_velocity": [0.0, 0.01, -0.02], "mass": 34_000.0}
    _, info = env.reset(options={"initial_state": spec})
    for key, value in spec.items():
        np.testing.assert_allclose(info["state"][key], value, atol=1e-9)


def test_invalid_arguments_actions_and_states_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown argument 'dragg'"):
        RocketLandingEnv(dragg=False)
    with pytest.raises(ValueError, match="observation"):
        RocketLandingEnv(observation="pixels")
    with pytest.raises(ValueError, match="dt"):
        RocketLandingEnv(dt=-1)
    with pytest.raises(ValueError, match="unknown reward field"):
        RocketLandingEnv(reward={"bonus": 1.0})
    with pytest.raises(ValueError, match="thrust_min"):
        RocketLandingEnv(vehicle={"thrust_min": 1e6})
    env = RocketLandingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="position y"):
        env.reset(options={"initial_state": {"position": [0, -1, 0], "velocity": [0, 0, 0]}})
    with pytest.raises(ValueError, match="mass"):
        env.reset(options={"initial_state": {"position": [0, 10, 0], "velocity": [0, 0, 0], "mass": 1.0}})
    with pytest.raises(ValueError, match="unknown initial_state key"):
        env.reset(options={"initial_state": {"position": [0, 10, 0], "velocity": [0, 0, 0], "speed": 1}})


def test_out_of_box_actions_are_clipped():
    a, b = RocketLandingEnv(), RocketLandingEnv()
    a.reset(seed=2)
    b.reset(seed=2)
    oa = a.step(np.array([5.0, -3.0, 2.0]))
    ob = b.step(np.array([1.0, -1.0, 1.0]))
    np.testing.assert_array_equal(oa[0], ob[0])


def test_full_thrust_from_nominal_stops_about_380_m_up():
    # SPEC section 11: drag-free, non-rotating, full thrust from the start stops ~380 m up
    env = RocketLandingEnv(**FLAT_VACUUM)
    env.reset(options={"initial_state": {"position": [0, 2500, 0], "velocity": [0, -230, 0]}})
    lowest = np.inf
    for _ in range(400):
        _, _, term, _, info = env.step(np.array([1.0, 0, 0]))
        lowest = min(lowest, info["state"]["position"][1])
        if info["state"]["velocity"][1] >= 0 or term:
            break
    assert info["state"]["velocity"][1] >= 0 and not term
    # closed form (rocket equation): v(t) = v0 + ve ln(m0/m(t)) - g t = 0 gives the stop time,
    # y(t) = y0 + v0 t + ve (t - m(t)/k ln(m0/m(t))) - g t^2/2 the height there
    from scipy.optimize import brentq

    vehicle = env.config.vehicle
    ve, m0, k, g = vehicle.exhaust_velocity, 35_000.0, vehicle.thrust_max / vehicle.exhaust_velocity, STANDARD_GRAVITY
    t_stop = brentq(lambda t: -230 + ve * np.log(m0 / (m0 - k * t)) - g * t, 1.0, 30.0)
    m_t = m0 - k * t_stop
    y_stop = 2500 - 230 * t_stop + ve * (t_stop - m_t / k * np.log(m0 / m_t)) - 0.5 * g * t_stop**2
    assert y_stop == pytest.approx(380, abs=10)  # SPEC section 11's figure
    # sampled every 0.1 s around a minimum where |v| < 1.3 m/s: within 0.1 m
    assert lowest == pytest.approx(y_stop, abs=0.1)


def test_minimum_thrust_crashes_with_the_right_reason():
    env = RocketLandingEnv()
    env.reset(options={"initial_state": {"position": [0, 2500, 0], "velocity": [0, -230, 0]}})
    for _ in range(400):
        _, reward, term, _, info = env.step(np.array([-1.0, 0, 0]))
        if term:
            break
    assert term and not info["success"]
    assert info["end_reason"] == "landed_too_fast"
    assert info["reward_terms"]["fail"] == -env.config.reward.fail
    assert abs(info["touchdown_velocity"][1]) > 100
    # touchdown located inside the step: the reported point is on the ground
    assert abs(info["state"]["position"][1]) < 0.05


@pytest.mark.parametrize("x, vy, expect_success, reason", [
    (9.9, -1.0, True, "landed"),
    (10.1, -1.0, False, "landed_outside_zone"),
    (0.0, -1.9, True, "landed"),
    (0.0, -2.1, False, "landed_too_fast"),
])
def test_success_boundary_cases_land_on_the_right_side(x, vy, expect_success, reason):
    env = RocketLandingEnv(**FLAT_VACUUM)
    mass = 30_000.0
    env.reset(options={"initial_state": {"position": [x, 0.02, 0.0], "velocity": [0.0, vy, 0.0],
                                         "mass": mass}})
    _, reward, term, _, info = env.step(hover_action(mass, env.config))
    assert term
    assert info["success"] is expect_success
    assert info["end_reason"] == reason
    assert info["touchdown_velocity"][1] == pytest.approx(vy, abs=0.02)
    assert info["landing_point"][0] == pytest.approx(x, abs=1e-3)
    bonus = env.config.reward.success if expect_success else -env.config.reward.fail
    assert info["reward_terms"]["success" if expect_success else "fail"] == bonus


def test_strict_zone_reported_beside_c1():
    env = RocketLandingEnv(**FLAT_VACUUM)
    env.reset(options={"initial_state": {"position": [7.0, 0.02, 0.0], "velocity": [0.0, -1.0, 0.0],
                                         "mass": 30_000.0}})
    _, _, term, _, info = env.step(hover_action(30_000.0, env.config))
    assert term and info["success"] and not info["success_5m"]


def test_tilt_limit_and_propellant_failures():
    env = RocketLandingEnv(**FLAT_VACUUM)
    env.reset(options={"initial_state": {"position": [0, 2000, 0], "velocity": [0, 0, 0],
                                         "euler_deg": [-90, 0, 0], "angular_velocity": [0, 0, 0.8]}})
    for _ in range(100):
        _, _, term, _, info = env.step(np.zeros(3))
        if term:
            break
    assert term and info["end_reason"] == "tilt_limit"
    env = RocketLandingEnv(**FLAT_VACUUM, dry_mass=34_900.0)
    env.reset(options={"initial_state": {"position": [0, 2000, 0], "velocity": [0, 0, 0]}})
    for _ in range(100):
        _, _, term, _, info = env.step(np.array([1.0, 0, 0]))
        if term:
            break
    assert term and info["end_reason"] == "out_of_propellant"


def test_paper_observation_is_unit_vectors():
    env = RocketLandingEnv(observation="paper")
    obs, _ = env.reset(options={"initial_state": {"position": [300, 2500, -400], "velocity": [3, -230, 1]}})
    r = np.array([300, 2500, -400.0])
    np.testing.assert_allclose(obs[0:3], r / np.linalg.norm(r), atol=1e-6)
    assert np.linalg.norm(obs[3:6]) == pytest.approx(1.0, abs=1e-6)
    assert obs.shape == (14,)


# --- property-based -------------------------------------------------------------------------
finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-1400, 1400), y=st.floats(0.1, 3400), z=st.floats(-1400, 1400),
    vx=st.floats(-100, 100), vy=st.floats(-400, 100), vz=st.floats(-100, 100),
    phi=st.floats(-130, -50), psi=st.floats(-40, 40), gamma=st.floats(-180, 180),
    w=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
    mass=st.floats(27_001, 40_000),
    actions=st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=8),
    observation=st.sampled_from(["extended", "paper"]),
)
def test_no_nan_or_inf_ever_leaves_the_env_and_terms_sum(x, y, z, vx, vy, vz, phi, psi, gamma, w, mass,
                                                         actions, observation):
    env = RocketLandingEnv(observation=observation)
    obs, _ = env.reset(options={"initial_state": {
        "position": [x, y, z], "velocity": [vx, vy, vz], "euler_deg": [phi, psi, gamma],
        "angular_velocity": list(w), "mass": mass}})
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    for a in actions:
        obs, reward, term, _, info = env.step(np.array(a))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert env.observation_space.contains(obs)
        assert sum(info["reward_terms"].values()) == pytest.approx(reward, rel=1e-12, abs=1e-12)
        if term:
            break


# --- vector env -----------------------------------------------------------------------------
def test_vector_env_matches_single_envs_exactly_over_200_random_steps():
    n, seed = 6, 11
    venv = make_vector_env(n, seed=seed, max_episode_steps=60)
    singles = [gym.make(ENV_ID, max_episode_steps=60) for _ in range(n)]
    obs_v, _ = venv.reset()
    obs_s = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs_v, obs_s)
    rng = np.random.default_rng(0)
    episodes_ended = 0
    for _ in range(200):
        actions = rng.uniform(-1, 1, size=(n, 3))
        obs_v, r_v, term_v, trunc_v, info = venv.step(actions)
        for i, env in enumerate(singles):
            o, r, term, trunc, inf = env.step(actions[i])
            assert r == r_v[i] and term == term_v[i] and trunc == trunc_v[i]
            if term or trunc:
                episodes_ended += 1
                np.testing.assert_array_equal(info["final_obs"][i], o)
                if term:
                    assert inf["success"] == info["success"][i]
                    assert inf["end_reason"] == info["end_reason"][i]
                o, _ = env.reset()
            np.testing.assert_array_equal(obs_v[i], o)
    assert episodes_ended >= n  # the autoreset path was exercised


def test_vector_env_is_a_gymnasium_vector_env():
    venv = make_vector_env(4, seed=0)
    assert isinstance(venv, gym.vector.VectorEnv)
    obs, _ = venv.reset()
    assert venv.observation_space.contains(obs)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 3)))


def test_render_rgb_array():
    env = RocketLandingEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(3))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 0  # something was drawn


def test_the_removed_shaping_term_is_read_only_at_its_no_op_value():
    """The potential-based shaping term is gone: an old file that names it switched off reads
    as the paper's reward; one that asks for it is refused by name."""
    env = RocketLandingEnv()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(3))
    assert "shaping" not in info["reward_terms"]
    old = RocketLandingEnv(reward={"shaping": 0.0, "shaping_time_constant": 12.0, "shaping_gamma": 0.99})
    assert old.config == env.config
    with pytest.raises(ValueError, match=r"reward\.shaping is no longer a setting.*reward\.shaping = 0\.1"):
        RocketLandingEnv(reward={"shaping": 0.1})


def test_optional_flight_time_limit_is_a_failure_and_off_by_default():
    hover = {"initial_state": {"position": [0, 1000, 0], "velocity": [0, 0, 0], "mass": 30_000.0}}
    env = RocketLandingEnv(**FLAT_VACUUM, failure={"max_flight_time": 2.0})
    env.reset(options=hover)
    for step in range(1, 100):  # noqa: B007  (read after the loop)
        _, _, term, _, info = env.step(hover_action(env.physics_state[13], env.config))
        if term:
            break
    assert term and step == 20 and info["end_reason"] == "flight_time_limit"
    assert info["reward_terms"]["fail"] == -env.config.reward.fail
    env = RocketLandingEnv(**FLAT_VACUUM)
    env.reset(options=hover)
    for _ in range(30):
        _, _, term, _, _ = env.step(hover_action(env.physics_state[13], env.config))
        assert not term
    with pytest.raises(ValueError, match="max_flight_time"):
        RocketLandingEnv(failure={"max_flight_time": -1.0})


def test_propellant_used_counts_from_the_episode_start_mass():
    env = RocketLandingEnv()
    _, info = env.reset(options={"initial_state": {"position": [0, 2500, 0], "velocity": [0, -230, 0],
                                                   "mass": 33_000.0}})
    assert info["propellant_used"] == 0.0
    _, _, _, _, info = env.step(np.array([1.0, 0, 0]))
    flow = env.config.vehicle.mass_flow(env.config.vehicle.thrust_max)
    assert info["propellant_used"] == pytest.approx(flow * env.config.dt, rel=1e-9)


def test_tracking_and_terminal_terms_are_off_by_default():
    env = RocketLandingEnv()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(3))
    assert info["reward_terms"]["tracking"] == 0.0 and info["reward_terms"]["terminal"] == 0.0
    assert info["reward_terms"]["attitude"] == 0.0


def test_attitude_term_is_tilt_and_rate():
    k_tilt, k_rate = 0.3, 0.7
    env = RocketLandingEnv(**FLAT_VACUUM, reward={"attitude_tilt": k_tilt, "attitude_rate": k_rate})
    for pitch, yaw in ((-90.0, 0.0), (-70.0, 0.0), (-90.0, 12.0), (-80.0, 7.0)):
        env.reset(options={"initial_state": {"position": [0, 1000, 0], "velocity": [0, -50, 0],
                                             "euler_deg": [pitch, yaw, 0.0],
                                             "angular_velocity": [0.0, 0.05, -0.02]}})
        _, _, _, _, info = env.step(np.zeros(3))
        s = info["state"]
        phi, psi = np.radians(s["euler_deg"][0]), np.radians(s["euler_deg"][1])
        # body x axis in launch axes for the (pitch phi, yaw psi) sequence: y component
        # sin(phi') cos(psi) with phi' = -phi; tilt = its arc cosine (independent of roll)
        up = -np.sin(phi) * np.cos(psi)
        expected = -k_tilt * np.arccos(up) - k_rate * np.linalg.norm(s["angular_velocity"])
        assert info["reward_terms"]["attitude"] == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_tracking_field_is_a_constant_deceleration_profile_reaching_the_ground_at_v_td():
    """Flying v_y = v_track_y(y) exactly is a constant deceleration a that arrives at y = 0
    with speed v_td after t_go = (sqrt(v_td^2 + 2 a y0) - v_td) / a (closed form)."""
    a, v_td, y0 = TRACKING_DECELERATION, TOUCHDOWN_SPEED, 2000.0
    task = LandingTask(LandingConfig.from_kwargs(reward={"tracking": 0.01}))

    def vy(y):
        return task.tracking_velocity(np.array([[0.0, y, 0.0] + [0.0] * 11]))[0, 1]

    y, t, h = y0, 0.0, 1e-3
    while y > 0:  # RK4 on dy/dt = v_track_y(y)
        k1 = vy(y)
        k2 = vy(y + 0.5 * h * k1)
        k3 = vy(y + 0.5 * h * k2)
        k4 = vy(y + h * k3)
        y_next = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if y_next <= 0:
            t += h * y / (y - y_next)
            break
        y, t = y_next, t + h
    assert t == pytest.approx((np.sqrt(v_td**2 + 2 * a * y0) - v_td) / a, abs=2e-3)
    assert vy(0.0) == pytest.approx(-v_td, abs=1e-12)
    assert (vy(100.0) ** 2 - vy(50.0) ** 2) == pytest.approx(2 * a * 50.0, rel=1e-12)


def test_tracking_term_is_the_velocity_error_and_terminal_grades_the_final_state():
    k, c_v, c_r, ratio, tau_min, a, v_td = 0.02, 1.0, 0.2, 0.5, 3.0, 9.0, 1.0
    env = RocketLandingEnv(**FLAT_VACUUM, reward={"tracking": k, "terminal_velocity": c_v,
                                                  "terminal_position": c_r})
    env.reset(options={"initial_state": {"position": [30.0, 60.0, -40.0], "velocity": [2.0, -25.0, 1.0]}})
    terminated = False
    while not terminated:
        _, reward, terminated, _, info = env.step(np.array([-1.0, 0.0, 0.0]))
        s = info["state"]
        r, v = np.asarray(s["position"]), np.asarray(s["velocity"])
        descent = np.sqrt(v_td**2 + 2 * a * max(r[1], 0.0))
        tau_h = max(ratio * (descent - v_td) / a, tau_min)
        v_h = np.array([-r[0], -r[2]]) / tau_h
        v_h *= min(1.0, 0.25 * descent / np.linalg.norm(v_h))  # tracking_horizontal_cap
        v_ref = np.array([v_h[0], -descent, v_h[1]])
        assert info["reward_terms"]["tracking"] == pytest.approx(-k * np.linalg.norm(v - v_ref), rel=1e-9)
        assert sum(info["reward_terms"].values()) == pytest.approx(reward, rel=1e-12)
        if not terminated:
            assert info["reward_terms"]["terminal"] == 0.0
    assert info["end_reason"] == "landed_too_fast"
    expected = -c_v * np.linalg.norm(v + np.array([0.0, v_td, 0.0])) - c_r * np.hypot(r[0], r[2])
    assert expected < -20.0  # a crash at > 25 m/s is graded, not flat
    assert info["reward_terms"]["terminal"] == pytest.approx(expected, rel=1e-9)


def test_field_cap_offset_makes_the_field_vertical_at_the_pad():
    """``|v_h| <= cap (|v_y| - offset)``, against the field built by hand: with the offset at
    the touchdown speed the field asks for no sideways speed at the pad, where without it a
    cap of 0.4 asks for more than C1's 1 m/s at the 0.5 m touchdown height."""
    a, v_td, ratio, tau_min, cap = 9.0, 1.0, 0.5, 3.0, 0.4
    states = np.zeros((5, 14))
    states[:, 0] = [5.0, 5.0, 300.0, -40.0, 600.0]
    states[:, 1] = [0.0, 0.5, 20.0, 300.0, 2500.0]
    states[:, 2] = [0.0, -3.0, 10.0, 80.0, -600.0]
    for offset in (0.0, 1.0):
        task = LandingTask(LandingConfig.from_kwargs(reward={
            "tracking": 0.01, "tracking_horizontal_cap": cap, "tracking_horizontal_cap_offset": offset}))
        field = task.tracking_velocity(states)
        for s, v in zip(states, field, strict=True):
            descent = np.sqrt(v_td**2 + 2 * a * s[1])
            v_h = np.array([-s[0], -s[2]]) / max(ratio * (descent - v_td) / a, tau_min)
            v_h *= min(1.0, cap * max(descent - offset, 0.0) / np.linalg.norm(v_h))
            np.testing.assert_allclose(v, [v_h[0], -descent, v_h[1]], rtol=1e-12, atol=1e-12)
        sideways_at_touchdown = np.hypot(field[:2, 0], field[:2, 2])
        if offset == 0.0:
            assert sideways_at_touchdown[1] > 1.0
        else:
            assert sideways_at_touchdown[0] == 0.0 and sideways_at_touchdown[1] < 1.0


def test_tracking_reward_is_a_bounded_income_relative_to_the_field_speed():
    """k_r exp(-|v - v_track| / (s0 + c |v_track|)), checked against the field built
    independently; on the field it pays k_r, a hover pays almost nothing, and the same 5 m/s
    error costs more near the pad (slow field) than high up (fast field)."""
    k_r, s0, c, a, v_td = 1.0, 2.0, 0.1, 9.0, 1.0
    task = LandingTask(LandingConfig.from_kwargs(reward={"tracking_reward": k_r}))
    states = np.zeros((4, 14))
    states[:, 1] = [2000.0, 2000.0, 10.0, 10.0]
    v_high = -np.sqrt(v_td**2 + 2 * a * 2000.0)
    v_low = -np.sqrt(v_td**2 + 2 * a * 10.0)
    states[:, 4] = [v_high, v_high + 5.0, v_low + 5.0, 0.0]  # on, 5 off high, 5 off low, hover
    income = tracking_term(task.config.reward, states=states, v_track=task.tracking_velocity(states))
    expected = k_r * np.exp(-np.array([0.0, 5.0, 5.0, -v_low]) / (s0 + c * np.array([-v_high, -v_high,
                                                                                        -v_low, -v_low])))
    np.testing.assert_allclose(income, expected, rtol=1e-12)
    assert income[0] == pytest.approx(k_r) and income[1] > 0.75 and income[2] < 0.25 and income[3] < 0.05
    with pytest.raises(ValueError, match="tracking_reward_speed_floor"):
        LandingConfig.from_kwargs(reward={"tracking_reward_speed_floor": 0.0})


def test_tracking_horizontal_weight_scales_only_the_sideways_error():
    """e = sqrt(e_y^2 + w^2 |e_h|^2): a vertical error is unchanged by w, a sideways one counts
    w times, in the penalty and in the income alike (independent construction from the field)."""
    w, k_t = 3.0, 0.02
    kwargs = {"tracking": k_t, "tracking_reward": 1.0}
    iso = LandingTask(LandingConfig.from_kwargs(reward=kwargs))
    weighted = LandingTask(LandingConfig.from_kwargs(reward={**kwargs, "tracking_horizontal_weight": w}))
    states = np.zeros((3, 14))
    states[:, 0:3] = [[120.0, 800.0, -40.0]] * 3
    v_track = iso.tracking_velocity(states[:1])[0]
    states[:, 3:6] = v_track
    states[1, 4] += 4.0  # 4 m/s vertical error
    states[2, 3] += 4.0 * 0.6  # 4 m/s sideways error
    states[2, 5] += 4.0 * 0.8
    scale = 2.0 + 0.1 * np.linalg.norm(v_track)
    errors = np.array([0.0, 4.0, w * 4.0])
    weighted_term = tracking_term(weighted.config.reward, states=states)
    iso_term = tracking_term(iso.config.reward, states=states)
    np.testing.assert_allclose(weighted_term, -k_t * errors + np.exp(-errors / scale), rtol=1e-12)
    np.testing.assert_allclose(iso_term[1], iso_term[2], rtol=1e-12)
    np.testing.assert_allclose(weighted_term[:2], iso_term[:2], rtol=1e-12)
    with pytest.raises(ValueError, match="tracking_horizontal_weight"):
        LandingConfig.from_kwargs(reward={"tracking_horizontal_weight": -1.0})


def test_attitude_target_tilts_toward_the_field_within_its_limit():
    """On the field the target is the vertical; off it, the target leans towards the velocity
    correction, never more than the set limit (independent construction from the field)."""
    tau_a, limit = 2.0, 20.0
    task = LandingTask(LandingConfig.from_kwargs(reward={"tracking": 0.02, "attitude_tilt": 1.0,
                                                         "attitude_target_time": tau_a,
                                                         "attitude_target_max_tilt_deg": limit}))
    state = np.zeros((3, 14))
    state[:, 0:3] = [[200.0, 1500.0, -100.0]] * 3
    v_track = task.tracking_velocity(state[:1])[0]
    state[0, 3:6] = v_track  # on the field
    state[1, 3:6] = v_track + [1.0, 0.0, -0.5]  # slightly off: below the tilt limit
    state[2, 3:6] = v_track + [60.0, 0.0, 0.0]  # far off: the limit binds
    target = task.attitude_target(state)
    np.testing.assert_allclose(target[0], [0.0, 1.0, 0.0], atol=1e-12)
    d = np.array([-1.0, 0.0, 0.5]) / tau_a + [0.0, STANDARD_GRAVITY, 0.0]
    np.testing.assert_allclose(target[1], d / np.linalg.norm(d), rtol=1e-12)
    assert np.degrees(np.arccos(target[2, 1])) == pytest.approx(limit, abs=1e-9)
    assert target[2, 0] < 0 and abs(target[2, 2]) < 1e-12


@pytest.mark.parametrize("box_scale", [1.0, 1.5])
def test_start_states_are_uniform_draws_of_the_box_packed_by_initial_state(box_scale):
    """sample_start's short form (low + (high - low) * u, no checks) against rng.uniform over
    the box and initial_state, from generators in the same state: equal bit for bit."""
    task = LandingTask(LandingConfig())
    init = task.config.initial
    lows, highs = init.lows_highs()
    centre, half = 0.5 * (lows + highs), 0.5 * (highs - lows)
    lows, highs = centre - box_scale * half, centre + box_scale * half
    for seed in range(200):
        rng, reference = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(3):
            state, low = task.sample_start(rng, box_scale)
            x, z, vx, vz, phi, psi = reference.uniform(lows, highs)
            expected = initial_state([x, init.altitude, z], [vx, init.vy, vz],
                                     euler_deg=[phi, psi, init.roll_deg],
                                     angular_velocity=init.angular_velocity, mass=init.mass)
            assert not low
            np.testing.assert_array_equal(state, expected)


def test_low_start_curriculum_is_off_by_default_and_draws_consistent_low_starts():
    rng = np.random.default_rng(0)
    default = LandingTask(LandingConfig())
    assert all(default.sample_initial_state(rng)[1] == 2500.0 for _ in range(50))
    task = LandingTask(LandingConfig.from_kwargs(initial={"low_start_fraction": 0.5,
                                                          "low_start_altitude": (100.0, 1000.0),
                                                          "low_start_speed_factor": (0.8, 1.1)}))
    starts = np.array([task.sample_initial_state(rng) for _ in range(2000)])
    low = starts[:, 1] < 2500.0
    assert 0.45 < low.mean() < 0.55
    y, vy = starts[low, 1], starts[low, 4]
    assert y.min() >= 100.0 and y.max() <= 1000.0
    factor = -vy / np.sqrt(2 * 9.0 * y)
    assert factor.min() >= 0.8 - 1e-12 and factor.max() <= 1.1 + 1e-12
    assert np.all(np.abs(starts[low, 0]) <= 500.0 * y / 2500.0 + 1e-9)
    with pytest.raises(ValueError, match="low_start_fraction"):
        LandingConfig.from_kwargs(initial={"low_start_fraction": 1.5})


def test_extended_observation_holds_coarse_and_fine_position_and_velocity():
    env = RocketLandingEnv()
    obs, info = env.reset(options={"initial_state": {"position": [4.0, 30.0, -600.0],
                                                     "velocity": [0.5, -3.0, 1.0]}})
    assert obs.shape == (24,)
    r, v = np.array([4.0, 30.0, -600.0]), np.array([0.5, -3.0, 1.0])
    np.testing.assert_allclose(obs[0:3], r / [500, 2500, 500], rtol=1e-6)
    np.testing.assert_allclose(obs[3:6], v / [50, 250, 50], rtol=1e-6)
    np.testing.assert_allclose(obs[18:21], np.clip(r / [20, 50, 20], -10, 10), rtol=1e-6)
    np.testing.assert_allclose(obs[21:24], v / [2, 5, 2], rtol=1e-6)


def test_touchdown_bonus_is_a_gaussian_grade_of_the_touchdown_and_only_there():
    lam, sv, sr = 150.0, 2.0, 10.0
    env = RocketLandingEnv(**FLAT_VACUUM, reward={"touchdown_bonus": lam, "touchdown_bonus_speed_scale": sv,
                                                  "touchdown_bonus_miss_scale": sr})
    env.reset(options={"initial_state": {"position": [3.0, 6.0, -4.0], "velocity": [0.3, -3.0, 0.2],
                                         "mass": 27_500.0}})  # minimum thrust nearly hovers
    terminated = False
    while not terminated:
        _, _, terminated, _, info = env.step(np.array([-1.0, 0.0, 0.0]))
        if not terminated:
            assert info["reward_terms"]["terminal"] == 0.0
    s = info["state"]
    r, v = np.asarray(s["position"]), np.asarray(s["velocity"])
    assert info["end_reason"].startswith("landed")
    grade = np.exp(-0.5 * (np.linalg.norm(v + [0.0, 1.0, 0.0]) / sv) ** 2 - 0.5 * (np.hypot(r[0], r[2]) / sr) ** 2)
    assert info["reward_terms"]["terminal"] == pytest.approx(lam * grade, rel=1e-9)
    assert 0.05 < grade < 1.0
