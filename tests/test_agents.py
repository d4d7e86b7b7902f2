"""Unit tests of the agents: softmax operator, replay buffer, updates, config, policy files."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rocketland.agents import AgentConfig, ReplayBuffer, load_policy, make_agent, preset, save_policy, softmax_operator
from rocketland.agents.config import agent_config
from rocketland.agents.networks import Critic, project_distribution
from rocketland.agents.softmax import gaussian_log_density
from rocketland.config import config_from_dict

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
    y = agent.target_values(batch) if algo != "sd3" else agent.target_values(batch)[0]
    assert y[2].item() == pytest.approx(3.0)  # terminated: y = r exactly
    assert abs(y[1].item() - 2.0) > 1e-6  # truncated: r + gamma * Q(true final obs)
    # and the bootstrap uses the true final observation, not the reset one
    assert abs(y[0].item() - 1.0) > 1e-6


def test_n_step_window_matches_a_hand_computation():
    """Two envs, n = 3, gamma 0.5. Env 0 terminates at step 1 (its next episode starts at 2);
    env 1 is truncated at step 2 (true final obs 99). Then a flush at step 3."""
    from rocketland.agents.buffer import NStepWindow

    buf = ReplayBuffer(1, 1, capacity=20)
    window = NStepWindow(buf, 3, 0.5)
    rewards = [[1.0, 10.0], [2.0, 20.0], [4.0, 40.0], [8.0, 80.0]]
    terminated = [[False, False], [True, False], [False, False], [False, False]]
    truncated = [[False, False], [False, False], [False, True], [False, False]]
    for t in range(4):
        obs = np.array([[t], [100 + t]], dtype=np.float32)
        next_obs = np.array([[t + 1], [100 + t + 1]], dtype=np.float32)  # autoreset obs where done
        done = np.logical_or(terminated[t], truncated[t])
        infos = {"final_obs": np.array([[50.0], [99.0]], dtype=np.float32), "_final_obs": done}
        window.add_vector_step(obs, np.zeros((2, 1)), np.array(rewards[t]), next_obs,
                               np.array(terminated[t]), np.array(truncated[t]), infos)
    assert len(buf) == 4  # two vector steps written: the window holds 3 until the flush
    window.flush()
    rows = {(float(buf.obs[i, 0]), ): (float(buf.rewards[i]), float(buf.next_obs[i, 0]),
                                       float(buf.terminated[i]), float(buf.steps[i]))
            for i in range(len(buf))}
    expected = {
        (0.0,): (1 + 0.5 * 2, 50.0, 1.0, 2.0),            # ends at its termination (step 1)
        (1.0,): (2.0, 50.0, 1.0, 1.0),
        (2.0,): (4 + 0.5 * 8, 4.0, 0.0, 2.0),            # the next episode; flushed at step 3
        (3.0,): (8.0, 4.0, 0.0, 1.0),
        (100.0,): (10 + 0.5 * 20 + 0.25 * 40, 99.0, 0.0, 3.0),  # truncated at step 2: bootstrap
        (101.0,): (20 + 0.5 * 40, 99.0, 0.0, 2.0),
        (102.0,): (40.0, 99.0, 0.0, 1.0),
        (103.0,): (80.0, 104.0, 0.0, 1.0),
    }
    assert rows == expected  # sums of powers of two: exact in float32


def test_n_step_target_discounts_by_gamma_to_the_steps():
    agent = make_agent(OBS, ACT, AgentConfig(algo="td3", hidden_sizes=(8, 8), target_noise=0.0), seed=0)
    rng = np.random.default_rng(0)
    batch = {"obs": rng.normal(size=(4, OBS)).astype(np.float32),
             "actions": rng.uniform(-1, 1, (4, ACT)).astype(np.float32),
             "rewards": np.ones(4, np.float32), "next_obs": rng.normal(size=(4, OBS)).astype(np.float32),
             "terminated": np.zeros(4, np.float32), "steps": np.array([1, 2, 3, 1], np.float32)}
    b = agent.batch_to_tensors(batch)
    y = agent.target_values(b)
    one_step = agent.target_values({k: v for k, v in b.items() if k != "steps"})
    q = (one_step - 1.0) / agent.cfg.gamma  # min_j Q'_j(s', pi'(s'))
    expected = 1.0 + agent.cfg.gamma ** torch.tensor([1.0, 2.0, 3.0, 1.0]) * q
    assert torch.allclose(y, expected, rtol=1e-6)
    assert torch.equal(y[[0, 3]], one_step[[0, 3]])


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sd3"])
def test_reward_scale_scales_the_reward_in_the_target_only(algo):
    """y = s r + gamma (1 - d) Q'(s', a'): the same networks and noise, the reward times s."""
    rng = np.random.default_rng(1)
    batch = {"obs": rng.normal(size=(5, OBS)).astype(np.float32),
             "actions": rng.uniform(-1, 1, (5, ACT)).astype(np.float32),
             "rewards": rng.normal(50.0, 30.0, 5).astype(np.float32),
             "next_obs": rng.normal(size=(5, OBS)).astype(np.float32),
             "terminated": np.array([0, 1, 0, 0, 1], np.float32)}
    targets = {}
    for scale in (1.0, 0.1):
        agent = make_agent(OBS, ACT, AgentConfig(algo=algo, hidden_sizes=(8, 8), reward_scale=scale,
                                                 num_noise_samples=3), seed=0)
        targets[scale] = agent.target_values(agent.batch_to_tensors(batch))
    bootstrap = targets[1.0] - torch.as_tensor(batch["rewards"])
    expected = 0.1 * torch.as_tensor(batch["rewards"]) + bootstrap
    assert torch.allclose(targets[0.1], expected, atol=1e-5)
    assert torch.equal(bootstrap[..., [1, 4]], torch.zeros_like(bootstrap[..., [1, 4]]))  # terminated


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


@pytest.mark.parametrize("chunk", [3, 7, 11, 25])  # within, across the wrap, beyond capacity
def test_buffer_writes_vector_steps_as_a_ring(chunk):
    """Slice writes equal the row-by-row ring: every row lands at (pos + i) % capacity, and a
    chunk longer than the buffer keeps its newest rows."""
    buf, rows = ReplayBuffer(OBS, ACT, capacity=10), []
    for step in range(4):
        values = np.arange(chunk, dtype=np.float32) + 100 * step
        buf.add(np.repeat(values[:, None], OBS, 1), np.zeros((chunk, ACT)), values,
                np.repeat(values[:, None], OBS, 1), np.zeros(chunk))
        rows.extend(values)
    expected = np.zeros(10, np.float32)
    for i, value in enumerate(rows):
        expected[i % 10] = value
    np.testing.assert_array_equal(buf.rewards, expected)
    np.testing.assert_array_equal(buf.obs[:, 0], expected)
    assert (buf.pos, len(buf)) == (len(rows) % 10, min(len(rows), 10))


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
    ("sd3", {"importance_sampling": True}),
    ("td3", {"precision": "bf16"}), ("sd3", {"precision": "bf16"}),  # autocast, even if slow
])
def test_update_lowers_td_error_on_fixed_batch(algo, extra):
    cfg = AgentConfig(algo=algo, hidden_sizes=(32, 32), actor_lr=1e-3, critic_lr=1e-3,
                      precision="fp32")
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


# --- each update against a hand computation (numpy) on a 2-sample batch ----------------------

def _set_weights(net, rng):
    """Hand-set weights (small integers / 4, so every value is exact in fp32)."""
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.as_tensor(rng.integers(-4, 5, p.shape) / 4.0, dtype=torch.float32))


def _np(net):
    return {k: v.detach().double().numpy() for k, v in net.state_dict().items()}


def _actor_np(w, s):
    h = np.maximum(s @ w["hidden.0.weight"].T + w["hidden.0.bias"], 0.0)
    return np.tanh(h @ w["out.weight"].T + w["out.bias"])


def _critic_np(w, s, a):
    h = np.maximum(s @ w["obs_in.weight"].T + w["obs_in.bias"] + a @ w["act_in.weight"].T, 0.0)
    return (h @ w["out.weight"].T + w["out.bias"])[..., 0], h


def _hand_agent(algo, weight_seed=26, **extra):
    cfg = AgentConfig(algo=algo, hidden_sizes=(3,), gamma=0.9, actor_lr=1e-3, critic_lr=1e-3,
                      precision="fp32", policy_delay=1, **extra)
    agent = make_agent(2, 1, cfg, seed=5)
    rng = np.random.default_rng(weight_seed)
    for module in agent.modules().values():  # online and target networks all differ
        _set_weights(module, rng)
    batch = {"obs": np.array([[0.5, -1.0], [1.5, 0.25]], np.float32),
             "actions": np.array([[0.25], [-0.75]], np.float32),
             "rewards": np.array([1.0, -0.5], np.float32),
             "next_obs": np.array([[0.75, 0.5], [-1.25, 1.0]], np.float32),
             "terminated": np.array([0.0, 1.0], np.float32)}
    weights = {name: _np(m) for name, m in agent.modules().items()}
    return agent, batch, weights, torch.Generator().manual_seed(5 + 1)  # the agent's noise seed


def _actor_loss_and_grad(actor_w, critic_w, s):
    """-mean Q(s, pi(s)) and its gradient by the actor's output bias, by hand."""
    a = _actor_np(actor_w, s)
    q, h = _critic_np(critic_w, s, a)
    dq_da = ((h > 0) * critic_w["out.weight"][0]) @ critic_w["act_in.weight"]  # [B, A]
    return -q.mean(), -(dq_da * (1 - a**2)).mean(0)


def test_td3_update_matches_a_hand_computation():
    agent, batch, w, gen = _hand_agent("td3", target_noise=0.5, target_noise_clip=0.2)
    s, a, r, s2, d = (batch[k].astype(np.float64) for k in ("obs", "actions", "rewards",
                                                            "next_obs", "terminated"))
    raw = torch.randn((2, 1), generator=gen).double().numpy() * 0.5
    assert np.abs(raw[0]) > 0.2  # the non-terminal sample's noise is clipped
    eps = np.clip(raw, -0.2, 0.2)
    a2 = np.clip(_actor_np(w["actor_target"], s2) + eps, -1, 1)
    q_next = np.minimum(_critic_np(w["critic1_target"], s2, a2)[0],
                        _critic_np(w["critic2_target"], s2, a2)[0])
    y = r + 0.9 * (1 - d) * q_next
    q1, h1 = _critic_np(w["critic1"], s, a)
    q2, _ = _critic_np(w["critic2"], s, a)
    metrics = agent.update(batch)
    np.testing.assert_allclose(agent.target_values(agent.batch_to_tensors(batch)).shape, (2,))
    np.testing.assert_allclose(float(metrics["losses/qf1_loss"]), np.mean((q1 - y) ** 2), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["losses/qf2_loss"]), np.mean((q2 - y) ** 2), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["losses/qf1_values"]), q1.mean(), rtol=1e-5)
    # the critic gradient autograd left behind: dL/d(out) = 2 mean((Q1 - y) [h, 1])
    critic = agent.critics[0]
    np.testing.assert_allclose(critic.out.bias.grad.numpy(), [2 * np.mean(q1 - y)], rtol=1e-5)
    np.testing.assert_allclose(critic.out.weight.grad.numpy()[0], 2 * ((q1 - y) @ h1) / 2, rtol=1e-5)
    # the actor loss against critic 1 after its step (the actor's weights from before its own)
    loss, grad = _actor_loss_and_grad(w["actor"], _np(critic), s)
    np.testing.assert_allclose(float(metrics["losses/actor_loss"]), loss, rtol=1e-5)
    np.testing.assert_allclose(agent.actor.out.bias.grad.numpy(), grad, rtol=1e-5, atol=1e-7)


def test_distribution_projection_matches_c51_by_hand():
    """C51's projection on three atoms [-1, 0, 1]: r = 0.5, d = 1 moves the atoms to -0.5,
    0.5 and 1.5 (clipped to 1); each splits between its neighbours. A terminal transition
    (d = 0) puts all mass at r."""
    support = torch.tensor([-1.0, 0.0, 1.0])
    probs = torch.tensor([[0.2, 0.3, 0.5], [0.2, 0.3, 0.5]])
    out = project_distribution(probs, torch.tensor([0.5, 0.25]), torch.tensor([1.0, 0.0]), support)
    np.testing.assert_allclose(out[0].numpy(), [0.2 * 0.5, 0.2 * 0.5 + 0.3 * 0.5, 0.3 * 0.5 + 0.5],
                               rtol=1e-6)
    np.testing.assert_allclose(out[1].numpy(), [0.0, 0.75, 0.25], rtol=1e-6)
    # where nothing is clipped the mean is r + d E[z], and every row still sums to one
    rng = np.random.default_rng(3)
    support = torch.linspace(-10.0, 10.0, 41)
    probs = torch.softmax(torch.as_tensor(rng.normal(size=(64, 41)), dtype=torch.float32) - 3.0
                          * (support.abs() > 4), -1)  # mass inside [-4, 4]
    r = torch.as_tensor(rng.uniform(-2, 2, 64), dtype=torch.float32)
    d = torch.as_tensor(rng.uniform(0.5, 1.0, 64), dtype=torch.float32)
    out = project_distribution(probs, r, d, support)
    np.testing.assert_allclose(out.sum(-1).numpy(), 1.0, rtol=1e-5)
    inside = ((r[:, None] + d[:, None] * support).abs() <= 10).all(-1)
    np.testing.assert_allclose((out * support).sum(-1)[inside].numpy(),
                               (r + d * (probs * support).sum(-1))[inside].numpy(), atol=1e-4)


def test_distributional_td3_update_matches_a_hand_computation():
    """TD3 with a C51 critic (FastTD3): the target distribution of the target critic whose
    mean is lower, shifted by r + gamma (1 - d) z and projected; each critic's loss is the
    cross-entropy against it; the actor ascends critic 1's mean."""
    agent, batch, w, gen = _hand_agent("td3", target_noise=0.5, target_noise_clip=0.2,
                                       num_atoms=5, v_min=-4.0, v_max=4.0)
    z = np.linspace(-4.0, 4.0, 5)
    s, a, r, s2, d = (batch[k].astype(np.float64) for k in ("obs", "actions", "rewards",
                                                            "next_obs", "terminated"))

    def logits(cw, s, a):
        h = np.maximum(s @ cw["obs_in.weight"].T + cw["obs_in.bias"] + a @ cw["act_in.weight"].T, 0.0)
        return h @ cw["out.weight"].T + cw["out.bias"]

    def softmax(x):
        e = np.exp(x - x.max(-1, keepdims=True))
        return e / e.sum(-1, keepdims=True)

    eps = np.clip(torch.randn((2, 1), generator=gen).double().numpy() * 0.5, -0.2, 0.2)
    a2 = np.clip(_actor_np(w["actor_target"], s2) + eps, -1, 1)
    p1, p2 = softmax(logits(w["critic1_target"], s2, a2)), softmax(logits(w["critic2_target"], s2, a2))
    chosen = np.where(((p2 @ z) < (p1 @ z))[:, None], p2, p1)
    target = np.zeros((2, 5))
    for i in range(2):  # Bellemare et al. 2017, Algorithm 1, one atom at a time
        for j in range(5):
            tz = np.clip(r[i] + 0.9 * (1 - d[i]) * z[j], -4.0, 4.0)
            b = (tz + 4.0) / 2.0
            lo, hi = int(np.floor(b)), int(np.ceil(b))
            if lo == hi:
                target[i, lo] += chosen[i, j]
            else:
                target[i, lo] += chosen[i, j] * (hi - b)
                target[i, hi] += chosen[i, j] * (b - lo)
    ce = [-(target * np.log(softmax(logits(w[f"critic{k}"], s, a)))).sum(-1).mean() for k in (1, 2)]
    q1 = softmax(logits(w["critic1"], s, a)) @ z
    metrics = agent.update(batch)
    np.testing.assert_allclose(float(metrics["losses/qf1_loss"]), ce[0], rtol=1e-5)
    np.testing.assert_allclose(float(metrics["losses/qf2_loss"]), ce[1], rtol=1e-5)
    np.testing.assert_allclose(float(metrics["losses/qf1_values"]), q1.mean(), rtol=1e-5)
    # the actor's loss: -mean of critic 1's mean value after its step
    cw = _np(agent.critics[0])
    pi = _actor_np(w["actor"], s)
    np.testing.assert_allclose(float(metrics["losses/actor_loss"]),
                               -(softmax(logits(cw, s, pi)) @ z).mean(), rtol=1e-5)


def test_distributional_critic_is_refused_for_sd3_and_an_empty_support():
    with pytest.raises(ValueError, match="num_atoms"):
        agent_config({"algo": "sd3", "num_atoms": 51})
    with pytest.raises(ValueError, match="v_min"):
        agent_config({"algo": "td3", "num_atoms": 51, "v_min": 5.0, "v_max": 5.0})
    with pytest.raises(ValueError, match="num_atoms"):
        make_agent(OBS, ACT, AgentConfig(algo="sd3", num_atoms=11))


@pytest.mark.parametrize("importance_sampling", [False, True])
def test_sd3_update_matches_a_hand_computation(importance_sampling):
    K, beta, sigma, clip = 4, 20.0, 0.3, 0.45
    agent, batch, w, gen = _hand_agent("sd3", num_noise_samples=K, beta=beta, target_noise=sigma,
                                       target_noise_clip=clip, importance_sampling=importance_sampling)
    s, a, r, s2, d = (batch[k].astype(np.float64) for k in ("obs", "actions", "rewards",
                                                            "next_obs", "terminated"))
    raw = torch.randn((2, 2, K, 1), generator=gen).double().numpy() * sigma  # [pair, B, K, A]
    targets = []
    for i in range(2):
        a2 = np.clip(_actor_np(w[f"actor{i + 1}_target"], s2)[:, None, :] + np.clip(raw[i], -clip, clip), -1, 1)
        s2k = np.repeat(s2[:, None, :], K, axis=1)
        q = np.minimum(_critic_np(w["critic1_target"], s2k, a2)[0],
                       _critic_np(w["critic2_target"], s2k, a2)[0])  # [B, K]
        weight = np.exp(beta * q)
        if importance_sampling:  # divided by the Gaussian density of the unclipped noise
            weight /= np.prod(np.exp(-raw[i] ** 2 / (2 * sigma**2)) / (sigma * np.sqrt(2 * np.pi)), -1)
        soft = (weight * q).sum(1) / weight.sum(1)
        assert np.abs(soft - q.mean(1)).max() > 0.005  # the weights matter: not the plain mean
        targets.append(r + 0.9 * (1 - d) * soft)
    q_sa = [_critic_np(w[f"critic{i + 1}"], s, a)[0] for i in range(2)]
    metrics = agent.update(batch)
    for i in range(2):
        np.testing.assert_allclose(float(metrics[f"losses/qf{i + 1}_loss"]),
                                   np.mean((q_sa[i] - targets[i]) ** 2), rtol=1e-5)
        loss, grad = _actor_loss_and_grad(w[f"actor{i + 1}"], _np(agent.critics[i]), s)
        key = "losses/actor_loss" if i == 0 else "losses/actor2_loss"
        np.testing.assert_allclose(float(metrics[key]), loss, rtol=1e-5)
        np.testing.assert_allclose(agent.actors[i].out.bias.grad.numpy(), grad, rtol=1e-5, atol=1e-7)
    # Polyak: every target moved tau of the way to its online network (after the steps)
    tau = agent.cfg.tau
    for name in ("actor1", "critic2"):
        online = _np(agent.modules()[name])
        for k, v in _np(agent.modules()[f"{name}_target"]).items():
            np.testing.assert_allclose(v, (1 - tau) * w[f"{name}_target"][k] + tau * online[k], rtol=1e-6)


def test_ddpg_update_matches_a_hand_computation():
    agent, batch, w, _ = _hand_agent("ddpg")
    s, a, r, s2, d = (batch[k].astype(np.float64) for k in ("obs", "actions", "rewards",
                                                            "next_obs", "terminated"))
    y = r + 0.9 * (1 - d) * _critic_np(w["critic1_target"], s2, _actor_np(w["actor_target"], s2))[0]
    q1, _ = _critic_np(w["critic1"], s, a)
    metrics = agent.update(batch)
    np.testing.assert_allclose(float(metrics["losses/qf1_loss"]), np.mean((q1 - y) ** 2), rtol=1e-5)
    assert "losses/qf2_loss" not in metrics


def test_bf16_autocast_update_stays_close_to_fp32():
    """precision = 'bf16' runs the forward passes in bf16 (fp32 weights and Adam): the losses of
    one update on the same state land within a few percent of fp32's."""
    results = []
    for precision in ("fp32", "bf16"):
        agent = make_agent(OBS, ACT, AgentConfig(algo="sd3", hidden_sizes=(64, 64), precision=precision),
                           seed=0)
        assert agent.dtype == (torch.bfloat16 if precision == "bf16" else torch.float32)
        results.append(agent.update(_fixed_batch(2)))
    for key, value in results[0].items():
        assert abs(float(results[1][key]) - float(value)) <= 0.05 * abs(float(value)) + 1e-3, key


def test_critic_broadcasts_one_state_over_k_actions():
    critic = Critic(15, 3, (32, 32))
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(8, 15, generator=g)
    actions = torch.rand(2, 8, 5, 3, generator=g) * 2 - 1
    full = critic(obs.view(1, 8, 1, 15).expand(2, 8, 5, 15), actions)
    assert torch.allclose(critic(obs.unsqueeze(1), actions), full, atol=1e-6)
    assert full.shape == (2, 8, 5)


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
    with pytest.raises(ValueError, match=r"agent\.precision = 'fp8' is not allowed"):
        config_from_dict({"agent": {"precision": "fp8"}})
    with pytest.raises(ValueError, match="unknown top-level key"):
        config_from_dict({"agnt": {}})
    cfg = config_from_dict({"preset": "sb3", "agent": {"hidden_sizes": [64, 64]}}, "td3")
    assert cfg.agent.hidden_sizes == (64, 64) and cfg.agent.actor_lr == 1e-3


# --- policy files ------------------------------------------------------------------------

@pytest.mark.parametrize("algo,obs_normalization", [("td3", False), ("sd3", False),
                                                    ("td3", True), ("sd3", True)])
def test_policy_file_roundtrip(tmp_path, algo, obs_normalization):
    """The file acts as the agent; with obs_normalization its networks carry the running
    statistics, so the loaded policy takes raw observations like the agent."""
    agent = make_agent(OBS, ACT, AgentConfig(algo=algo, hidden_sizes=(16, 8),
                                             obs_normalization=obs_normalization), seed=0)
    if obs_normalization:
        agent.update_obs_stats(np.random.default_rng(1).normal(3.0, 5.0, size=(100, OBS)))
        assert not torch.allclose(agent.obs_rms.mean, torch.zeros(OBS, dtype=torch.float64))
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


# --- old configuration keys and devices ---------------------------------------------------

def test_old_agent_keys_are_read_with_a_deprecation_note():
    """Configs, checkpoints and policy records written before the autograd-only update hold
    fused_update, batched_pair_targets, train_precision and target_precision: they still parse
    (the keys are ignored, an old train_precision becomes precision); the sequential SD3
    order that batched_pair_targets = false asked for is refused by name."""
    import json
    from pathlib import Path

    import rocketland

    record = Path(rocketland.__file__).parent / "policies" / "sd3-dagger.json"
    old = json.loads(record.read_text())["training"]["config"]
    assert old["agent"]["fused_update"] is True  # as the shipped file records it
    with pytest.warns(DeprecationWarning, match="agent.fused_update"):
        cfg = config_from_dict(old)
    assert cfg.agent.precision == "auto" and cfg.agent.num_noise_samples == 20
    with pytest.warns(DeprecationWarning):
        cfg = config_from_dict({"agent": {"train_precision": "fp32", "fused_update": False}}, "td3")
    assert cfg.agent.precision == "fp32"
    with pytest.raises(ValueError, match=r"agent\.batched_pair_targets = false"):
        config_from_dict({"agent": {"batched_pair_targets": False}})
    assert "fused_update" not in cfg.to_dict()["agent"]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("algo", ["ddpg", "td3", "sd3"])
def test_updates_run_on_cuda(algo):
    agent = make_agent(OBS, ACT, AgentConfig(algo=algo, hidden_sizes=(32, 32), obs_normalization=True),
                       device="cuda", seed=0)
    batch = _fixed_batch()
    agent.update_obs_stats(batch["obs"])
    for _ in range(4):
        metrics = agent.update(batch)
    assert all(torch.isfinite(v) for v in metrics.values())
    assert agent.act(batch["obs"], np.random.default_rng(0)).shape == (64, ACT)
