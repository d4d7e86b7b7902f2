"""Unit tests of the agents: softmax operator, replay buffer, updates, config, policy files."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rocketland.agents import (
    AgentConfig,
    ReplayBuffer,
    config_from_dict,
    load_policy,
    make_agent,
    preset,
    save_policy,
    softmax_operator,
)
from rocketland.agents.networks import Critic, critic_on_samples
from rocketland.agents.softmax import gaussian_log_density

torch.set_num_threads(1)  # tiny tensors: threads only add contention on a shared machine

OBS, ACT = 5, 2


# --- softmax operator -------------------------------------------------------------------

def test_softmax_large_beta_gives_max():
    q = torch.tensor([[1.0, 3.0, 2.0], [-5.0, -4.0, -4.5]])
    assert torch.allclose(softmax_operator(q, 1e6), q.amax(-1))
    assert torch.equal(softmax_operator(q, math.inf), q.amax(-1))


def test_softmax_small_beta_gives_mean():
    q = torch.randn(4, 50, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(softmax_operator(q, 1e-9), q.mean(-1), atol=1e-6)
    assert torch.allclose(softmax_operator(q, 0.0), q.mean(-1), atol=1e-6)


def test_softmax_matches_definition_including_importance_weights():
    g = torch.Generator().manual_seed(1)
    q = torch.randn(3, 7, generator=g, dtype=torch.float64)
    noise = 0.05 * torch.randn(3, 7, ACT, generator=g, dtype=torch.float64)
    beta = 2.5
    density = torch.exp(gaussian_log_density(noise, 0.05))
    # the formula of Pan et al.: sum exp(bQ) Q / p  /  sum exp(bQ) / p, written naively
    naive = (torch.exp(beta * q) * q / density).sum(-1) / (torch.exp(beta * q) / density).sum(-1)
    ours = softmax_operator(q, beta, gaussian_log_density(noise, 0.05))
    assert torch.allclose(ours, naive, rtol=1e-10)
    # the density is the Gaussian N(0, sigma^2) per dimension, multiplied over dimensions
    sigma = 0.05
    manual = torch.prod(torch.exp(-noise**2 / (2 * sigma**2)) / (sigma * math.sqrt(2 * math.pi)),
                        dim=-1)
    assert torch.allclose(density, manual, rtol=1e-10)
    # without weights: plain Boltzmann average
    plain = (torch.exp(beta * q) * q).sum(-1) / torch.exp(beta * q).sum(-1)
    assert torch.allclose(softmax_operator(q, beta), plain, rtol=1e-10)


def test_softmax_is_stable_for_large_beta_times_q():
    q = torch.tensor([[1e4, 1e4 - 1.0, 9e3]], dtype=torch.float32)
    value = softmax_operator(q, 500.0)  # exp(5e6) would overflow without the max shift
    assert torch.isfinite(value).all()
    assert value.item() == pytest.approx(1e4, abs=1e-3)
    value_is = softmax_operator(q, 500.0, torch.tensor([[-1e3, 0.0, 5.0]]))
    assert torch.isfinite(value_is).all()


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=1, max_size=20),
       st.floats(0.0, 1e3), st.booleans())
def test_softmax_lies_between_min_and_max(values, beta, weighted):
    q = torch.tensor([values], dtype=torch.float64)
    log_density = torch.linspace(-3, 3, len(values), dtype=torch.float64)[None] if weighted \
        else None
    value = softmax_operator(q, beta, log_density).item()
    assert math.isfinite(value)
    assert min(values) - 1e-9 * (1 + abs(min(values))) <= value
    assert value <= max(values) + 1e-9 * (1 + abs(max(values)))


# --- replay buffer: time-limit truncation vs termination -----------------------------------

def _vector_step():
    """A 3-env SAME_STEP step: env 0 continues, env 1 is truncated, env 2 terminated."""
    obs = np.arange(3 * OBS, dtype=np.float32).reshape(3, OBS)
    action = np.zeros((3, ACT), np.float32)
    reward = np.array([1.0, 2.0, 3.0], np.float32)
    next_obs = obs + 100.0  # for envs 1 and 2 these are *reset* observations
    final = np.empty(3, dtype=object)
    final[1], final[2] = obs[1] + 0.5, obs[2] + 0.25
    infos = {"final_obs": final, "_final_obs": np.array([False, True, True])}
    terminated = np.array([False, False, True])
    truncated = np.array([False, True, False])
    return obs, action, reward, next_obs, terminated, truncated, infos


def test_buffer_stores_true_final_obs_and_only_terminated_as_done():
    buf = ReplayBuffer(OBS, ACT, capacity=10)
    obs, action, reward, next_obs, terminated, truncated, infos = _vector_step()
    buf.add_vector_step(obs, action, reward, next_obs, terminated, truncated, infos)
    assert len(buf) == 3
    np.testing.assert_array_equal(buf.next_obs[0], next_obs[0])
    np.testing.assert_array_equal(buf.next_obs[1], obs[1] + 0.5)  # not the reset obs
    np.testing.assert_array_equal(buf.next_obs[2], obs[2] + 0.25)
    np.testing.assert_array_equal(buf.terminated[:3], [0.0, 0.0, 1.0])


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sd3"])
def test_truncated_transitions_bootstrap_terminated_do_not(algo):
    buf = ReplayBuffer(OBS, ACT, capacity=10)
    buf.add_vector_step(*_vector_step())
    agent = make_agent(OBS, ACT, AgentConfig(algo=algo, hidden_sizes=(16, 16)), seed=0)
    batch = agent.batch_to_tensors({k: getattr(buf, k)[:3] for k in ReplayBuffer.ARRAYS})
    y = agent.target_values(batch) if algo != "sd3" else agent.target_values(batch, (0, 1))[0]
    assert y[2].item() == pytest.approx(3.0)  # terminated: y = r exactly
    assert abs(y[1].item() - 2.0) > 1e-6  # truncated: r + gamma * Q(true final obs)
    # and the bootstrap uses the true final observation, not the reset one
    assert abs(y[0].item() - 1.0) > 1e-6


def test_buffer_wraps_and_roundtrips_arrays():
    buf = ReplayBuffer(OBS, ACT, capacity=4)
    for i in range(6):
        buf.add(np.full((1, OBS), i), np.zeros((1, ACT)), [i], np.full((1, OBS), i), [0.0])
    assert len(buf) == 4 and buf.pos == 2
    assert sorted(buf.rewards.tolist()) == [2.0, 3.0, 4.0, 5.0]
    other = ReplayBuffer(OBS, ACT, capacity=4)
    other.load_state_arrays(buf.state_arrays())
    np.testing.assert_array_equal(other.obs, buf.obs)
    assert (other.pos, other.size) == (buf.pos, buf.size)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(OBS, ACT, capacity=5).load_state_arrays(buf.state_arrays())


# --- updates lower the TD error on a fixed batch ------------------------------------------

def _fixed_batch(seed=0, n=64):
    rng = np.random.default_rng(seed)
    return {"obs": rng.normal(size=(n, OBS)).astype(np.float32),
            "actions": rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
            "rewards": rng.normal(size=n).astype(np.float32),
            "next_obs": rng.normal(size=(n, OBS)).astype(np.float32),
            "terminated": (rng.random(n) < 0.1).astype(np.float32)}


@pytest.mark.parametrize("algo,extra", [
    ("ddpg", {}), ("td3", {}), ("sd3", {}),
    ("sd3", {"batched_pair_targets": False}),  # the authors' strictly sequential order
    ("sd3", {"importance_sampling": True, "target_precision": "bf16"}),
])
def test_update_lowers_td_error_on_fixed_batch(algo, extra):
    cfg = AgentConfig(algo=algo, hidden_sizes=(32, 32), actor_lr=1e-3, critic_lr=1e-3,
                      target_precision="fp32")
    cfg = dataclasses.replace(cfg, **extra)
    agent = make_agent(OBS, ACT, cfg, seed=0)
    batch = _fixed_batch()
    first = agent.update(batch)
    for _ in range(149):  # 150 updates in all: even, so TD3's delayed actor step is included
        last = agent.update(batch)
    for key in [k for k in first if k.endswith("_loss") and k.startswith("losses/qf")]:
        assert last[key].item() < 0.3 * first[key].item(), key
    assert "losses/actor_loss" in last


def test_ddpg_is_td3_with_tricks_off():
    ddpg = make_agent(OBS, ACT, AgentConfig(algo="ddpg"), seed=0)
    td3 = make_agent(OBS, ACT, AgentConfig(algo="td3"), seed=0)
    assert type(ddpg) is type(td3)
    assert (ddpg.n_critics, ddpg.policy_delay, ddpg.target_noise) == (1, 1, 0.0)
    assert (td3.n_critics, td3.policy_delay, td3.target_noise) == (2, 2, 0.05)


def test_sd3_sequential_and_batched_targets_agree_on_first_update():
    # on the first update the targets have not moved yet, so both orders give the same numbers
    batch = _fixed_batch(1)
    results = []
    for batched in (True, False):
        cfg = AgentConfig(algo="sd3", hidden_sizes=(32, 32), batched_pair_targets=batched,
                          target_precision="fp32")
        agent = make_agent(OBS, ACT, cfg, seed=3)
        b = agent.batch_to_tensors(batch)
        results.append(agent.target_values(b, (0, 1)))
    assert torch.allclose(results[0], results[1])


def test_bf16_samples_match_fp32_within_one_percent():
    critic = Critic(15, 3, (256, 256))
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(64, 15, generator=g)
    actions = torch.rand(2, 64, 50, 3, generator=g) * 2 - 1
    q32 = critic_on_samples(critic, obs, actions, torch.float32)
    q16 = critic_on_samples(critic, obs, actions, torch.bfloat16)
    reference = critic(obs.view(1, 64, 1, 15).expand(2, 64, 50, 15), actions)
    assert torch.allclose(q32, reference, atol=1e-5)
    assert ((q16 - q32).abs().max() / q32.abs().max()).item() < 1e-2


def test_sd3_acts_with_the_pair_its_critic_prefers():
    agent = make_agent(OBS, ACT, AgentConfig(algo="sd3", hidden_sizes=(16, 16)), seed=0)
    obs = torch.randn(32, OBS)
    a1, a2 = agent.actors[0](obs), agent.actors[1](obs)
    prefer_1 = agent.critics[0](obs, a1) >= agent.critics[1](obs, a2)
    chosen = agent.act_tensor(obs)
    assert torch.equal(chosen[prefer_1], a1[prefer_1])
    assert torch.equal(chosen[~prefer_1], a2[~prefer_1])
    assert prefer_1.any() and not prefer_1.all()  # both branches were exercised


def test_sd3_first_actor_selection_acts_with_actor_1_alone():
    config = AgentConfig(algo="sd3", hidden_sizes=(16, 16), action_selection="first_actor")
    agent = make_agent(OBS, ACT, config, seed=0)
    obs = torch.randn(32, OBS)
    assert torch.equal(agent.act_tensor(obs), agent.actors[0](obs))
    assert not torch.equal(agent.actors[0](obs), agent.actors[1](obs))  # a real choice
    with pytest.raises(ValueError, match=r"agent\.action_selection"):
        config_from_dict({"agent": {"action_selection": "random"}})


# --- config ------------------------------------------------------------------------------

def test_paper_preset_is_table_3():
    cfg = preset("paper", "sd3")
    assert (cfg.buffer_size, cfg.target_noise, cfg.target_noise_clip, cfg.gamma) == \
        (1_000_000, 0.05, 0.05, 0.99)
    assert cfg.actor_lr == cfg.critic_lr == 5e-5
    assert cfg.num_noise_samples == 50


def test_config_rejects_unknown_key_and_out_of_range():
    with pytest.raises(ValueError, match=r"agent\.betta: unknown key.*beta"):
        config_from_dict({"agent": {"betta": 1.0}})
    with pytest.raises(ValueError, match=r"agent\.tau = 1\.5 is out of range.*\[0\.0, 1\.0\]"):
        config_from_dict({"agent": {"tau": 1.5}})
    with pytest.raises(ValueError, match=r"agent\.num_noise_samples must be an integer"):
        config_from_dict({"agent": {"num_noise_samples": "many"}})
    with pytest.raises(ValueError, match=r"run\.eval_episodes = 0 is out of range"):
        config_from_dict({"run": {"eval_episodes": 0}})
    with pytest.raises(ValueError, match=r"agent\.target_precision"):
        config_from_dict({"agent": {"target_precision": "fp8"}})
    with pytest.raises(ValueError, match="unknown top-level key"):
        config_from_dict({"agnt": {}})
    cfg = config_from_dict({"preset": "sb3", "agent": {"hidden_sizes": [64, 64]}}, "td3")
    assert cfg.agent.hidden_sizes == (64, 64) and cfg.agent.actor_lr == 1e-3


# --- policy files ------------------------------------------------------------------------

@pytest.mark.parametrize("algo", ["td3", "sd3"])
def test_policy_file_roundtrip(tmp_path, algo):
    agent = make_agent(OBS, ACT, AgentConfig(algo=algo, hidden_sizes=(16, 8)), seed=0)
    low, high = np.array([-2.0, 0.0]), np.array([2.0, 1.0])
    save_policy(agent, tmp_path, env_id="X-v0", env_kwargs={"a": 1}, action_low=low,
                action_high=high)
    policy = load_policy(tmp_path / "policy.json")
    obs = np.random.default_rng(0).normal(size=(10, OBS)).astype(np.float32)
    expected = low + (agent.act(obs) + 1) / 2 * (high - low)
    np.testing.assert_allclose(policy(obs), expected, rtol=1e-6, atol=1e-6)
    assert policy(obs).shape == (10, ACT)
    assert policy.meta["algo"] == algo and policy.env_kwargs == {"a": 1}
    (tmp_path / "policy.safetensors").write_bytes(b"\x00" * 12)
    with pytest.raises(ValueError, match="safetensors"):
        load_policy(tmp_path)


def test_policy_file_keeps_the_sd3_action_selection(tmp_path):
    """A first_actor policy acts with actor 1 after loading; a file written before the
    field existed acts with SD3's own rule; an unknown rule is refused by name."""
    import json

    config = AgentConfig(algo="sd3", hidden_sizes=(16, 8), action_selection="first_actor")
    agent = make_agent(OBS, ACT, config, seed=0)
    with torch.no_grad():
        agent.critics[1].out.bias += 1e3  # SD3's rule then always keeps actor 2's proposal
    low, high = -np.ones(ACT), np.ones(ACT)
    path = save_policy(agent, tmp_path, env_id="X-v0", env_kwargs={}, action_low=low,
                       action_high=high)
    obs = np.random.default_rng(0).normal(size=(64, OBS)).astype(np.float32)
    first = agent.actors[0](torch.as_tensor(obs)).detach().numpy()
    np.testing.assert_allclose(load_policy(path)(obs), first, rtol=1e-6, atol=1e-6)
    meta = json.loads(path.read_text())
    assert meta["action_selection"] == "first_actor"
    del meta["action_selection"]  # an older file
    path.write_text(json.dumps(meta))
    old = load_policy(path)
    assert old.action_selection == "higher_critic"
    agent.cfg = dataclasses.replace(config, action_selection="higher_critic")
    np.testing.assert_allclose(old(obs), agent.act(obs), rtol=1e-6, atol=1e-6)
    second = agent.actors[1](torch.as_tensor(obs)).detach().numpy()
    np.testing.assert_allclose(old(obs), second, rtol=1e-6, atol=1e-6)
    assert not np.allclose(second, first)
    meta["action_selection"] = "vote"
    path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="action_selection"):
        load_policy(path)
