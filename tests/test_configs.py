"""Every config shipped under configs/ parses, validates and builds its environment."""

from __future__ import annotations

from pathlib import Path

import pytest

from rocketland.config import load_config
from rocketland.envs import LandingConfig

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").rglob("*.toml"))


def test_there_are_configs():
    assert CONFIGS


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_config_is_valid(path):
    cfg = load_config(path)
    assert cfg.agent.algo in ("ddpg", "td3", "sd3", "ppo")
    LandingConfig.from_kwargs(**cfg.env_kwargs)  # raises ValueError on a bad env field


def test_a_variant_states_only_what_it_changes(tmp_path):
    (tmp_path / "base.toml").write_text('[agent]\nalgo = "td3"\nbatch_size = 512\ngamma = 0.99\n'
                                        '[env_kwargs]\nreward = { success = 100.0, fail = 10.0 }\n')
    (tmp_path / "variant.toml").write_text('base = "base.toml"\n[agent]\ngamma = 0.995\n'
                                           '[env_kwargs]\nreward = { fail = 20.0 }\n')
    cfg = load_config(tmp_path / "variant.toml")
    assert (cfg.agent.algo, cfg.agent.batch_size, cfg.agent.gamma) == ("td3", 512, 0.995)
    assert cfg.env_kwargs["reward"] == {"success": 100.0, "fail": 20.0}  # tables merge key by key


def test_a_bad_base_is_named(tmp_path):
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n')
    with pytest.raises(ValueError, match="makes a cycle"):
        load_config(tmp_path / "a.toml")
    (tmp_path / "c.toml").write_text('base = "missing.toml"\n')
    with pytest.raises(ValueError, match="no such file"):
        load_config(tmp_path / "c.toml")
    (tmp_path / "d.toml").write_text('base = 3\n')
    with pytest.raises(ValueError, match="base must be the path"):
        load_config(tmp_path / "d.toml")


def test_a_setting_that_is_now_fixed_is_read_when_it_asks_for_what_remains():
    """Old files (checkpoints, policy records) carry run.deterministic_torch = true and
    imitation.bc_anneal_steps = 0; asking for the removed behaviour is refused by name."""
    from rocketland.config import config_from_dict

    cfg = config_from_dict({"run": {"deterministic_torch": True}, "imitation": {"bc_anneal_steps": 0}})
    assert not hasattr(cfg.run, "deterministic_torch") and not hasattr(cfg.imitation, "bc_anneal_steps")
    with pytest.raises(ValueError, match="run.deterministic_torch is no longer a setting"):
        config_from_dict({"run": {"deterministic_torch": False}})
    with pytest.raises(ValueError, match="imitation.bc_anneal_steps is no longer a setting"):
        config_from_dict({"imitation": {"bc_anneal_steps": 1000}})


def test_the_parallel_off_policy_recipes_learn_ppos_task():
    """SD3, TD3 and DDPG are compared with PPO on one task: their recipes' env settings
    (observation, training reward, start curriculum, limits) are PPO's (all four include
    configs/tasks/landing_alone.toml), so a recipe that changes its own task fails here."""
    root = Path(__file__).resolve().parents[1] / "configs"
    ppo = load_config(root / "ppo_rocket.toml").env_kwargs
    for name in ("sd3_rocket.toml", "td3_rocket.toml", "ddpg_rocket.toml"):
        assert load_config(root / name).env_kwargs == ppo, name


def test_every_agent_setting_has_a_row_in_docs_agents_md():
    """docs/agents.md's tables name every [agent] setting, so none is undocumented."""
    import dataclasses
    from pathlib import Path

    from rocketland.agents.config import AgentConfig, PPOConfig

    doc = (Path(__file__).resolve().parents[1] / "docs" / "agents.md").read_text()
    missing = [f"{cls.__name__}.{f.name}" for cls in (AgentConfig, PPOConfig)
               for f in dataclasses.fields(cls) if "reason" in f.metadata and f"| `{f.name}` |" not in doc]
    assert not missing
