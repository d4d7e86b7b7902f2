"""The G-FOLD-style controller: signs against the env, fallback, landings in RocketLanding-v0."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rocketland import evaluation
from rocketland.guidance.controller import (
    ControllerSettings,
    GfoldController,
    VehicleData,
    launch_to_body,
    limit_tilt,
)

UPRIGHT = [-90.0, 0.0, 0.0]


def nose(euler_deg) -> np.ndarray:
    return -launch_to_body(euler_deg)[0]


def start_state(position, velocity, euler_deg=UPRIGHT, mass=35_000.0) -> dict:
    return {"position": list(position), "velocity": list(velocity), "euler_deg": list(euler_deg),
            "angular_velocity": [0.0, 0.0, 0.0], "mass": mass}


@pytest.fixture(scope="module")
def env():
    import gymnasium as gym

    e = gym.make(evaluation.ENV_ID)
    yield e
    e.close()


def fly(case: dict, **env_kwargs) -> tuple[dict, dict]:
    """The guidance baseline on ``case`` through the evaluation's one episode loop: the
    episode's record with its fuel ratio, and the controller's own account."""
    episode = evaluation.run_episode(evaluation.GuidanceController(env_kwargs=env_kwargs), case)
    record = evaluation.with_optimum(episode.record, evaluation.optimal_propellants([case], env_kwargs)[0])
    return {**record, "fuel_ratio": record["propellant_ratio"]}, episode.extras


def test_euler_convention_matches_spec():
    """Body x in the launch frame is [cos psi cos phi, cos psi sin phi, -sin psi]."""
    phi, psi = math.radians(-80.0), math.radians(7.0)
    c_ob = launch_to_body([-80.0, 7.0, 3.0])
    np.testing.assert_allclose(c_ob[0], [math.cos(psi) * math.cos(phi),
                                         math.cos(psi) * math.sin(phi), -math.sin(psi)],
                               atol=1e-12)
    np.testing.assert_allclose(nose(UPRIGHT), [0.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(("action", "check"), [
    # positive a2: nose towards -x, phi increases; positive a3: nose towards -z, psi decreases
    ([0.0, 0.5, 0.0], lambda e0, e1, n1: e1[0] > e0[0] + 0.1 and n1[0] < -1e-3),
    ([0.0, 0.0, 0.5], lambda e0, e1, n1: e1[1] < e0[1] - 0.1 and n1[2] < -1e-3),
])
def test_gimbal_signs_in_the_env(env, action, check):
    _, info = env.reset(options={"initial_state": start_state([0, 2000, 0], [0, -50, 0])})
    e0 = np.array(info["state"]["euler_deg"])
    for _ in range(10):  # 1 s open loop
        _, _, _, _, info = env.step(np.array(action))
    e1 = np.array(info["state"]["euler_deg"])
    assert check(e0, e1, nose(e1))


def test_attitude_loop_turns_the_nose_onto_the_command(env):
    """Closed loop on the env's rigid body: a 6 deg tilted thrust command is acquired."""
    controller = GfoldController(env.unwrapped.config)
    _, info = env.reset(options={"initial_state": start_state([0, 2500, 0], [0, -50, 0])})
    target = np.array([math.sin(math.radians(6.0)), math.cos(math.radians(6.0)), 0.0])
    for _ in range(40):  # 4 s: the loop's natural frequency is 2 rad/s
        state = info["state"]
        action = controller._attitude_and_throttle(400e3 * target, state, state["mass"])
        _, _, _, _, info = env.step(action)
    error = math.degrees(math.acos(float(np.clip(nose(info["state"]["euler_deg"]) @ target,
                                                 -1, 1))))
    assert error < 1.0
    assert np.max(np.abs(info["state"]["angular_velocity"])) < 0.02  # rad/s, settled


def test_limit_tilt():
    limited = limit_tilt(np.array([1.0, 1.0, 0.0]), math.radians(20.0))
    assert np.linalg.norm(limited) == pytest.approx(math.sqrt(2.0))
    assert math.degrees(math.atan2(limited[0], limited[1])) == pytest.approx(20.0)
    np.testing.assert_array_equal(limit_tilt(np.array([0.1, -1.0, 0.0]), 0.3), np.zeros(3))


def test_vehicle_data_read_from_the_env_config(env):
    vehicle = VehicleData.from_env_config(env.unwrapped.config)
    config = env.unwrapped.config
    assert vehicle.thrust_min_n == config.vehicle.thrust_min
    assert vehicle.thrust_max_n == config.vehicle.thrust_max
    assert vehicle.dry_mass_kg == config.vehicle.dry_mass
    assert vehicle.dt_s == config.dt
    assert vehicle.gimbal_max_rad == pytest.approx(math.radians(config.vehicle.gimbal_max_deg))
    # planning gravity: gravity plus centrifugal at the pad, close to -9.80 along y
    assert vehicle.gravity[1] == pytest.approx(-9.80, abs=0.01)
    assert abs(vehicle.gravity[0]) < 0.05 and abs(vehicle.gravity[2]) < 0.05


def test_infeasible_start_falls_back_without_raising(env):
    """300 m up at 230 m/s cannot be stopped: the controller says so and brakes."""
    controller = GfoldController(env.unwrapped.config)
    state = start_state([0.0, 300.0, 0.0], [0.0, -230.0, 0.0])
    controller.reset(state)
    action = controller.act(state)
    assert controller.phase == "fallback"
    assert controller.last_status == "infeasible"
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)
    assert action[0] == pytest.approx(1.0)  # hardest braking
    # flown in the env it crashes, but nothing raises
    _, info = env.reset(options={"initial_state": state})
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(controller.act(info["state"]))
        done = terminated or truncated
    assert not info["success"]


def test_out_of_envelope_states_do_not_raise(env):
    controller = GfoldController(env.unwrapped.config)
    dry = env.unwrapped.config.vehicle.dry_mass
    for state in (start_state([0, 2500, 0], [0, -230, 0], mass=dry),  # no propellant
                  start_state([3000, 50, 0], [80, 10, 0]),  # far off, low, climbing
                  start_state([0, 2500, 0], [0, -230, 0], euler_deg=[-60.0, 20.0, 0.0])):
        controller.reset(state)
        for _ in range(3):
            action = controller.act(state)
            assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
        assert isinstance(controller.last_status, str)


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match=r"controller\.thrust_reserve = 0.9 is out of range; must be in \[0.0, 0.5\]"):
        ControllerSettings(thrust_reserve=0.9)
    with pytest.raises(ValueError, match=r"controller\.resolve_period_s = 0.0 is out of range; must be in \(0.0, 60"):
        GfoldController(None, resolve_period_s=0.0)
    with pytest.raises(ValueError, match=r"controller\.tf_extensions_s\[1\] = 0.0 is out of range; must be in \(0"):
        ControllerSettings(tf_extensions_s=[1.0, 0.0])
    with pytest.raises(ValueError, match=r"controller\.nodes = 2 is out of range; must be in \[4, 200\]"):
        ControllerSettings(nodes=2)
    assert ControllerSettings(tf_extensions_s=[1.0, 3.0]).tf_extensions_s == (1.0, 3.0)  # any length
    with pytest.raises(ValueError, match="unknown controller setting"):
        GfoldController(None, no_such_setting=1.0)


def test_lands_seeded_table2_cases_in_full_6dof_env():
    """Drag, J2 and Earth rotation on. Cases chosen before any run of them."""
    for case in evaluation.evaluation_cases(3, seed=500):
        record, extras = fly(case)
        assert record["success"], record
        assert extras["fallback_steps"] == 0 and extras["solves"] > 0, extras
        assert record["fuel_ratio"] < 1.10, record


def test_drag_free_flat_earth_landing_uses_near_optimal_propellant():
    """With the env reduced to the planner's own model (uniform gravity, no drag, no Earth
    rotation) the controller's fuel is close to the per-case optimum: the margins (tf + 0.5 s,
    5 % thrust reserve, the terminal descent from 30 m) cost a few percent, no more."""
    state = start_state([0.0, 2500.0, 0.0], [0.0, -230.0, 0.0])
    record, _ = fly(state, drag=False, earth_rotation=False, gravity="uniform")
    assert record["success"], record
    assert 1.0 <= record["fuel_ratio"] < 1.08, record


@pytest.mark.slow
def test_hundred_seeded_table2_landings():
    """The measured evaluation (docs/guidance.md section 4): the 100 seed-0 cases of
    ``rocketland evaluate``, full 6-DOF env.

    Targets of the task: >= 99 C1 landings, median propellant <= 1.10x the per-case optimum,
    mean landing error < 0.5 m (the re-solve time: benchmarks/guidance_solve.py). Measured:
    100/100, 1.045x, 0.48 m (`make run`); the error bound here (1.0 m) leaves slack for
    solver/platform differences, so a pass does not by itself show the 0.5 m target."""
    result = evaluation.evaluate(["gfold"], evaluation.evaluation_cases(100, seed=0), seed=0, progress=False)
    summary = result.controllers["gfold"]["summary"]
    assert summary["success_rate"] >= 0.99, summary
    assert summary["propellant_ratio_median"] <= 1.10, summary
    assert summary["landing_error_mean"] < 1.0, summary
