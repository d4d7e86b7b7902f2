"""Every config shipped under configs/ parses, validates and builds its environment."""

from __future__ import annotations

from pathlib import Path

import pytest

from rocketland.agents.config import load_config
from rocketland.envs import LandingConfig

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").rglob("*.toml"))


def test_there_are_configs():
    assert CONFIGS


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_config_is_valid(path):
    cfg = load_config(path)
    assert cfg.agent.algo in ("ddpg", "td3", "sd3", "ppo")
    LandingConfig.from_kwargs(**cfg.env_kwargs)  # raises ValueError on a bad env field
