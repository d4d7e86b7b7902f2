"""The reward as named terms (rocketland.envs.reward) and the retired settings of old files."""

from __future__ import annotations

import dataclasses
import json
import shutil
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import rocketland  # noqa: F401  (registers the env)
from rocketland.config import config_from_dict, load_config
from rocketland.envs import END_REASONS, ENV_ID, TERM_NAMES, TERMS, LandingConfig, RewardParams, RocketLandingVectorEnv
from rocketland.envs.config import FAILURE_REASONS
from rocketland.evaluation import REWARD_TERMS, load_policy_controller

ROOT = Path(__file__).resolve().parents[1]
POLICIES = ROOT / "src" / "rocketland" / "policies"
RECIPES = ("ppo_rocket.toml", "sd3_rocket.toml", "imitation/sd3_dagger.toml", "experiments/ppo-divert-early.toml")


def test_the_paper_terms_come_first_and_every_reward_setting_belongs_to_one_term():
    assert TERM_NAMES == ("success", "fail", "fuel", "position", "velocity", "angle",
                          "tracking", "terminal", "attitude")
    assert REWARD_TERMS == TERM_NAMES  # what results.json reports
    assert [t.paper for t in TERMS] == [True] * 6 + [False] * 3
    owners = [p for t in TERMS for p in t.params]
    assert sorted(owners) == sorted(f.name for f in dataclasses.fields(RewardParams))
    paper_params = {p for t in TERMS if t.paper for p in t.params} - {"fail_by_reason"}
    for f in dataclasses.fields(RewardParams):
        assert f.metadata["reason"], f.name
        assert f.metadata["paper"] == (f.name in paper_params), f.name
    for t in TERMS:
        assert t.doc.strip(), t.name


def test_the_reward_is_off_the_training_terms_by_default():
    """The env's default reward is the paper's: the three training terms pay nothing."""
    venv = RocketLandingVectorEnv(8, seed=3)
    venv.reset()
    for _ in range(40):
        _, _, _, _, info = venv.step(np.tile([0.3, 0.2, -0.1], (8, 1)))
        for name in ("tracking", "terminal", "attitude"):
            assert not np.any(info["reward_terms"][name]), name


@pytest.mark.parametrize("recipe", RECIPES)
def test_the_terms_sum_to_the_reward_bit_for_bit(recipe):
    """Vector env and single env, with a shipped recipe's training reward, through steps that
    end episodes (touchdowns, tilt-overs): the reward is the sum of info["reward_terms"] in
    TERM_NAMES order, exactly."""
    config = LandingConfig.from_kwargs(**load_config(ROOT / "configs" / recipe).env_kwargs)
    venv = RocketLandingVectorEnv(6, seed=1, config=config)
    venv.reset()
    rng = np.random.default_rng(0)
    ended = paid = 0
    for _ in range(350):
        actions = rng.uniform(-1.0, 1.0, size=(6, 3))
        actions[:, 0] = np.clip(actions[:, 0] + 0.6, -1.0, 1.0)
        _, reward, terminated, _, info = venv.step(actions)
        terms = info["reward_terms"]
        assert list(terms) == list(TERM_NAMES)
        np.testing.assert_array_equal(reward, sum(terms[k] for k in TERM_NAMES))
        ended += int(terminated.sum())
        paid += int(np.count_nonzero(terms["fail"] + terms["success"]))
    assert ended > 0 and paid == ended
    env = gym.make(ENV_ID, config=config)
    env.reset(seed=2)
    for _ in range(300):
        _, reward, terminated, truncated, info = env.step(rng.uniform(-1.0, 1.0, size=3))
        assert list(info["reward_terms"]) == list(TERM_NAMES)
        assert reward == sum(info["reward_terms"][k] for k in TERM_NAMES)
        if terminated or truncated:
            env.reset(seed=3)


def test_failure_reasons_are_the_end_reasons_that_are_not_a_landing_or_a_time_limit():
    assert set(FAILURE_REASONS) == set(END_REASONS) - {"", "landed", "time_limit"}


@pytest.mark.parametrize("key", sorted(RewardParams.retired))
def test_a_retired_reward_setting_is_read_at_its_no_op_value_and_refused_otherwise(key):
    (value,) = RewardParams.retired[key].keeps
    recipe = load_config(ROOT / "configs" / "ppo_rocket.toml").env_kwargs
    old = {**recipe, "reward": {**recipe["reward"], key: value}}
    assert LandingConfig.from_kwargs(**old) == LandingConfig.from_kwargs(**recipe)
    asked = {**recipe, "reward": {**recipe["reward"], key: value + 0.5}}
    with pytest.raises(ValueError, match=rf"reward\.{key} is no longer a setting.*reward\.{key} = {value + 0.5}"):
        LandingConfig.from_kwargs(**asked)


def test_retired_agent_run_and_imitation_settings_go_through_the_same_mechanism():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a value that names what now happens: no warning
        cfg = config_from_dict({"agent": {"batched_pair_targets": True, "fused_update": False},
                                "run": {"deterministic_torch": True}, "imitation": {"bc_anneal_steps": 0}})
    assert cfg == config_from_dict({})
    for table, key, value in (("agent", "batched_pair_targets", False), ("run", "deterministic_torch", False),
                              ("imitation", "bc_anneal_steps", 500)):
        with pytest.raises(ValueError, match=rf"{table}\.{key} is no longer a setting"):
            config_from_dict({table: {key: value}})
    ppo = config_from_dict({"agent": {"algo": "ppo", "clip_vloss": False, "target_kl": 0.02}})
    assert ppo == config_from_dict({"agent": {"algo": "ppo"}})
    with pytest.raises(ValueError, match=r"agent\.clip_vloss = true"):
        config_from_dict({"agent": {"algo": "ppo", "clip_vloss": True}})
    with pytest.raises(ValueError, match="agent.lr_schedule = 'kl' is not allowed"):
        config_from_dict({"agent": {"algo": "ppo", "lr_schedule": "kl"}})
    with pytest.raises(ValueError, match=r"agent\.max_grad_norm = 1\.0"):
        config_from_dict({"agent": {"max_grad_norm": 1.0}})
    with pytest.warns(DeprecationWarning, match="agent.train_precision"):
        assert config_from_dict({"agent": {"train_precision": "fp32"}}).agent.precision == "fp32"
    with pytest.raises(ValueError, match="agent.target_precision"):
        config_from_dict({"agent": {"target_precision": "fp16"}})


@pytest.mark.parametrize("path", sorted(POLICIES.glob("*.json")) + sorted((ROOT / "policies").glob("*.json")),
                         ids=lambda p: p.name)
def test_every_shipped_policy_record_stays_readable(path):
    meta = json.loads(path.read_text())
    LandingConfig.from_kwargs(**meta["env_kwargs"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the agent keys of earlier versions
        cfg = config_from_dict(meta["training"]["config"])
    assert cfg.env_kwargs == meta["env_kwargs"]


def test_a_field_policy_file_naming_a_retired_field_setting_loads_only_at_its_no_op_value(tmp_path):
    """The field observation's shape comes from the file's reward table: an old file that
    names a retired field setting at the value now fixed flies exactly as the shipped one; any
    other value would shape a different field and is refused by name."""
    shipped = load_policy_controller(POLICIES / "ppo.json")
    meta = json.loads((POLICIES / "ppo.json").read_text())
    shutil.copy(POLICIES / "ppo.safetensors", tmp_path / "ppo.safetensors")
    for value, ok in ((9.0, True), (7.0, False)):
        meta["env_kwargs"]["reward"]["tracking_deceleration"] = value
        (tmp_path / "ppo.json").write_text(json.dumps(meta))
        if ok:
            old = load_policy_controller(tmp_path / "ppo.json")
            assert LandingConfig.from_kwargs(**old.env_kwargs) == LandingConfig.from_kwargs(**shipped.env_kwargs)
        else:
            with pytest.raises(ValueError, match=r"reward\.tracking_deceleration = 7\.0"):
                load_policy_controller(tmp_path / "ppo.json")


def test_field_shape_is_what_the_field_and_its_thrust_direction_read():
    """evaluation keeps reward.FIELD_SHAPE of a field policy's training reward: it must name
    every RewardParams field the field (tracking_velocity) and its thrust direction
    (attitude_target) read, or a new one would silently show the policy another field."""
    from rocketland.envs.reward import FIELD_SHAPE, attitude_target

    read: set[str] = set()

    class Recording:
        def __init__(self, params):
            self._params = params

        def __getattr__(self, name):
            read.add(name)
            return getattr(self._params, name)

    rw = Recording(RewardParams(attitude_target_time=2.0))
    states = np.zeros((3, 14))
    states[:, 0:3] = [[300.0, 1000.0, -200.0], [5.0, 0.5, 2.0], [-40.0, 50.0, 10.0]]
    states[:, 3:6] = [[1.0, -150.0, 2.0], [0.2, -1.0, 0.1], [3.0, -20.0, -1.0]]
    attitude_target(states, None, rw)
    assert read == set(FIELD_SHAPE)
