"""The hand-written (fused) DDPG/TD3 update against the autograd one, and its state."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rocketland.agents import AgentConfig, load_policy, make_agent, save_policy
from rocketland.agents.policy import atomic_save_safetensors, load_safetensors

torch.set_num_threads(1)

OBS, ACT = 7, 3


def _batches(n, size=48, seed=0):
    rng = np.random.default_rng(seed)
    return [{"obs": rng.normal(size=(size, OBS)).astype(np.float32),
             "actions": rng.uniform(-1, 1, (size, ACT)).astype(np.float32),
             "rewards": rng.normal(size=size).astype(np.float32),
             "next_obs": rng.normal(size=(size, OBS)).astype(np.float32),
             "terminated": (rng.random(size) < 0.1).astype(np.float32)} for _ in range(n)]


def _config(algo, **extra):
    cfg = AgentConfig(algo=algo, hidden_sizes=(32, 24, 16), actor_lr=1e-3, critic_lr=1e-3,
                      target_precision="fp32", train_precision="fp32")
    return dataclasses.replace(cfg, **extra)


def _assert_states_close(a, b, rtol=1e-4, atol=1e-6):
    sa, sb = a.state_tensors(), b.state_tensors()
    assert sa.keys() == sb.keys()
    for key in sa:
        torch.testing.assert_close(sa[key].float(), sb[key].float(), rtol=rtol, atol=atol,
                                   msg=key)


@pytest.mark.parametrize("algo,max_grad_norm,hidden,actor_hidden", [
    ("td3", 0.0, (32, 24, 16), ()), ("td3", 0.1, (32, 24, 16), ()), ("ddpg", 0.0, (32, 24, 16), ()),
    ("ddpg", 0.1, (32, 24, 16), ()), ("td3", 0.0, (16,), ()), ("td3", 0.0, (64, 64), ()),
    ("td3", 0.0, (16, 24), (40, 32, 8)),  # an actor of its own widths
])
def test_fused_update_equals_autograd_update(algo, max_grad_norm, hidden, actor_hidden):
    fused = make_agent(OBS, ACT, _config(algo, max_grad_norm=max_grad_norm, hidden_sizes=hidden,
                                         actor_hidden_sizes=actor_hidden), seed=3)
    plain = make_agent(OBS, ACT, _config(algo, max_grad_norm=max_grad_norm, hidden_sizes=hidden,
                                         actor_hidden_sizes=actor_hidden, fused_update=False), seed=3)
    if actor_hidden:
        assert [m.out_features for m in fused.actor.hidden] == list(actor_hidden)
    assert fused.fused and not plain.fused
    for batch in _batches(12):  # even: TD3's delayed actor step and Polyak included
        m_fused, m_plain = fused.update(batch), plain.update(batch)
    assert m_fused.keys() == m_plain.keys()
    for key in m_fused:
        torch.testing.assert_close(m_fused[key], m_plain[key], rtol=1e-4, atol=1e-6)
    _assert_states_close(fused, plain)


@pytest.mark.parametrize("algo", ["td3", "ddpg"])
@pytest.mark.parametrize("mode", ["teacher", "critic_only"])
def test_fused_update_with_cloning_term_or_critic_only_equals_autograd(algo, mode):
    """The imitation phase's two update kinds: TD3+BC's cloning term on labelled states
    (``teacher``), and critic-only warm-up updates (``update_actor=False``)."""
    fused = make_agent(OBS, ACT, _config(algo), seed=5)
    plain = make_agent(OBS, ACT, _config(algo, fused_update=False), seed=5)
    rng = np.random.default_rng(9)
    for batch in _batches(8):
        kwargs = {"update_actor": False} if mode == "critic_only" else {"teacher": {
            "obs": rng.normal(size=(40, OBS)).astype(np.float32),
            "actions": rng.uniform(-1, 1, (40, ACT)).astype(np.float32), "weight": 2.5}}
        m_fused, m_plain = fused.update(batch, **kwargs), plain.update(batch, **kwargs)
    assert m_fused.keys() == m_plain.keys()
    assert ("losses/actor_loss" in m_fused) == (mode == "teacher")
    for key in m_fused:
        torch.testing.assert_close(m_fused[key], m_plain[key], rtol=1e-4, atol=1e-6)
    if mode == "teacher":
        _assert_states_close(fused, plain)
        return
    # critic-only: the fused agent holds its (never stepped, all-zero) actor Adam state
    # eagerly, torch's Adam none; everything else as autograd's
    sf, sp = fused.state_tensors(), plain.state_tensors()
    extra = set(sf) - set(sp)
    assert set(sp) <= set(sf) and all(k.startswith("optim.actor.") for k in extra)
    assert all(not sf[k].any() for k in extra)
    for key in sp:
        torch.testing.assert_close(sf[key].float(), sp[key].float(), rtol=1e-4, atol=1e-6, msg=key)
    fresh = make_agent(OBS, ACT, _config(algo), seed=5).state_tensors()
    assert torch.equal(sf["actor.out.weight"], fresh["actor.out.weight"])  # the actor stayed


def test_fused_state_roundtrips_exactly_through_safetensors(tmp_path):
    cfg = _config("td3", target_precision="bf16")  # also the cached bf16 weight copies
    a = make_agent(OBS, ACT, cfg, seed=0)
    batches = _batches(10, seed=1)
    for batch in batches[:5]:
        a.update(batch)
    # the weights are views of one flat buffer: saving must not trip safetensors' check
    atomic_save_safetensors(a.state_tensors(), tmp_path / "agent.safetensors")
    b = make_agent(OBS, ACT, cfg, seed=99)
    b.load_state_tensors(load_safetensors(tmp_path / "agent.safetensors"))
    for batch in batches[5:]:
        ma, mb = a.update(batch), b.update(batch)
        for key in ma:
            assert torch.equal(ma[key], mb[key]), key
    sa, sb = a.state_tensors(), b.state_tensors()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_fused_and_autograd_checkpoints_are_interchangeable():
    fused = make_agent(OBS, ACT, _config("td3"), seed=0)
    batches = _batches(8, seed=2)
    for batch in batches[:4]:
        fused.update(batch)
    plain = make_agent(OBS, ACT, _config("td3", fused_update=False), seed=5)
    plain.load_state_tensors(fused.state_tensors())
    back = make_agent(OBS, ACT, _config("td3"), seed=6)
    back.load_state_tensors(plain.state_tensors())
    for batch in batches[4:]:
        fused.update(batch)
        plain.update(batch)
        back.update(batch)
    _assert_states_close(fused, plain)
    _assert_states_close(fused, back)


def test_load_of_fresh_state_resets_adam_moments():
    a = make_agent(OBS, ACT, _config("td3"), seed=0)
    fresh = a.state_tensors()
    for batch in _batches(4):
        a.update(batch)
    a.load_state_tensors(fresh)
    b = make_agent(OBS, ACT, _config("td3"), seed=0)
    sa, sb = a.state_tensors(), b.state_tensors()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_td3_bf16_target_within_one_percent_of_fp32():
    a = make_agent(OBS, ACT, dataclasses.replace(_config("td3"), target_precision="bf16",
                                                 hidden_sizes=(256, 256)), seed=0)
    b = a.batch_to_tensors(_batches(1, size=256)[0])
    state = a.noise_gen.get_state()
    y_bf16 = a.target_values(b)
    a.noise_gen.set_state(state)
    a.target_dtype = torch.float32
    y_fp32 = a.target_values(b)
    assert float((y_bf16 - y_fp32).abs().max() / y_fp32.abs().max()) < 1e-2


@pytest.mark.parametrize("algo,actor_hidden", [("td3", ()), ("td3", (40, 40, 40)),
                                               ("sd3", (40, 40, 40))])
def test_fused_policy_file_roundtrip(tmp_path, algo, actor_hidden):
    agent = make_agent(OBS, ACT, _config(algo, actor_hidden_sizes=actor_hidden,
                                         num_noise_samples=4), seed=0)
    for batch in _batches(2):
        agent.update(batch)
    low, high = -np.ones(ACT), np.ones(ACT)
    save_policy(agent, tmp_path, env_id="X-v0", env_kwargs={}, action_low=low,
                action_high=high)
    obs = np.random.default_rng(0).normal(size=(6, OBS)).astype(np.float32)
    np.testing.assert_allclose(load_policy(tmp_path)(obs), agent.act(obs), rtol=1e-6,
                               atol=1e-6)


@pytest.mark.parametrize("fused_update", [True, False])
def test_bf16_training_lowers_td_error_and_is_deterministic(fused_update):
    cfg = _config("td3", train_precision="bf16", target_precision="auto",
                  fused_update=fused_update)
    batch = _batches(1, size=64, seed=7)[0]

    def run():
        agent = make_agent(OBS, ACT, cfg, seed=11)
        assert agent.train_dtype == torch.bfloat16 and agent.target_dtype == torch.bfloat16
        losses = [float(agent.update(batch)["losses/qf1_loss"]) for _ in range(20)]
        return agent, losses

    a, losses_a = run()
    b, losses_b = run()
    assert losses_a[-1] < 0.97 * losses_a[0]  # TD error on the fixed batch goes down (fp32: -5%)
    assert losses_a == losses_b  # same seed, same results
    sa, sb = a.state_tensors(), b.state_tensors()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    # the master weights and optimiser state stay fp32
    assert all(p.dtype == torch.float32 for p in a.actor.parameters())


def test_sd3_bf16_training_needs_the_hand_written_update():
    with pytest.raises(ValueError, match="train_precision.*fused_update"):
        make_agent(OBS, ACT, _config("sd3", train_precision="bf16", fused_update=False), seed=0)
    plain = make_agent(OBS, ACT, _config("sd3", train_precision="auto", fused_update=False), seed=0)
    assert plain.train_dtype == torch.float32 and not plain.fused


@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_bf16_fused_gradients_match_fp32_autograd(algo):
    """One update from the same state on the same batch: the hand-written bf16 gradients
    (products and bias sums rounded to bf16) against autograd in fp32, per network group."""
    cfg = dataclasses.replace(_config(algo), hidden_sizes=(64, 64))
    warm = make_agent(OBS, ACT, cfg, seed=2)
    for batch in _batches(20, size=128, seed=3):
        warm.update(batch)  # past Adam's first steps, so the weights are not at init
    state, batch = warm.state_tensors(), _batches(1, size=128, seed=4)[0]
    grads = {}
    for name, extra in {"bf16": {"train_precision": "bf16"}, "fp32": {"fused_update": False}}.items():
        agent = make_agent(OBS, ACT, dataclasses.replace(cfg, **extra), seed=2)
        agent.load_state_tensors(state)
        agent.num_updates = 1  # the next update is an actor update (policy delay 2)
        agent.update(batch)
        grads[name] = {net: torch.cat([p.grad.reshape(-1) for p in module.parameters()])
                       for net, module in (("critics", agent.critics[0]), ("actor", agent.actor))}
    for net in ("critics", "actor"):
        low, ref = grads["bf16"][net], grads["fp32"][net]
        # bf16 keeps 8 significant bits (2^-8 = 0.4 % per rounding); compounded over the
        # layers of a backward pass a few per cent (the benchmark's bound is 10 %)
        assert float((low - ref).norm() / ref.norm()) < 0.06, net


def test_bf16_relu_through_the_bits_equals_torch():
    from rocketland.agents.networks import relu_
    g = torch.Generator().manual_seed(0)
    z = torch.randn(3, 64, 40, generator=g).to(torch.bfloat16)
    z.view(-1)[:6] = torch.tensor([0.0, -0.0, float("inf"), -float("inf"), 1e-40, -1e-40])
    act = relu_(z.clone())
    assert torch.equal(act, torch.relu(z)) and not torch.signbit(act).any()
    z32 = z.float()
    assert torch.equal(relu_(z32.clone()), torch.relu(z32))  # fp32: torch's own


@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_joint_online_and_target_passes_equal_separate_passes(algo):
    """bf16 throughout: the update runs the online and target networks as one batched pass
    (SharedCast); the same updates with separate passes must give the same weights."""
    cfg = _config(algo, train_precision="bf16", target_precision="bf16", hidden_sizes=(64, 64))
    joint, separate = make_agent(OBS, ACT, cfg, seed=3), make_agent(OBS, ACT, cfg, seed=3)
    assert joint.joint
    separate.joint = False
    for batch in _batches(12, size=64):
        m_joint, m_separate = joint.update(batch), separate.update(batch)
    assert m_joint.keys() == m_separate.keys()
    for key in m_joint:
        torch.testing.assert_close(m_joint[key], m_separate[key], rtol=1e-3, atol=1e-5)
    _assert_states_close(joint, separate, rtol=1e-3, atol=1e-5)
    # and the joint path did train: weights moved from the initial ones
    fresh = make_agent(OBS, ACT, cfg, seed=3).state_tensors()
    assert not torch.allclose(joint.state_tensors()["critic1.hidden.0.weight"],
                              fresh["critic1.hidden.0.weight"])


def test_shared_cast_follows_each_groups_writes():
    from rocketland.agents.networks import Critic, FlatParams, SharedCast
    torch.manual_seed(0)
    online = FlatParams([Critic(OBS, ACT, (16, 8)) for _ in range(2)])
    target = FlatParams([Critic(OBS, ACT, (16, 8)) for _ in range(2)], with_grad=False)
    shared = SharedCast([online, target], torch.bfloat16)

    def check():
        joint = shared.cast(torch.bfloat16)
        for name, stacked in online._stacked.items():
            expected = torch.cat([stacked, target.stacked(name)]).to(torch.bfloat16)
            assert torch.equal(joint(name), expected), name
            assert torch.equal(online.cast(torch.bfloat16)(name), expected[:2]), name
            assert torch.equal(target.cast(torch.bfloat16)(name), expected[2:]), name

    check()
    target.lerp_from(online, 0.5)  # Polyak writes the target group only
    check()
    online.modules[1].load_state_dict(online.modules[0].state_dict())  # through a module
    check()


def test_bf16_copies_follow_a_loaded_checkpoint():
    """Loading writes through the modules' parameters; the bf16 copies the update computes
    with must follow (a stale copy would train the loaded agent on the old weights)."""
    cfg = _config("td3", train_precision="bf16", target_precision="bf16", hidden_sizes=(32, 32))
    batches = _batches(6, size=32)
    source, loaded = make_agent(OBS, ACT, cfg, seed=1), make_agent(OBS, ACT, cfg, seed=2)
    for batch in batches[:3]:
        source.update(batch)
        loaded.update(batch)  # its bf16 copies now hold its own (different) weights
    loaded.load_state_tensors(source.state_tensors())
    for batch in batches[3:]:
        source.update(batch)
        loaded.update(batch)
    _assert_states_close(source, loaded, rtol=0, atol=0)


def test_bf16_relu_backward_through_the_bits_equals_threshold_backward():
    from rocketland.agents.networks import relu_, relu_backward
    g = torch.Generator().manual_seed(1)
    out = relu_(torch.randn(2, 32, 40, generator=g).to(torch.bfloat16))
    out.view(-1)[:3] = torch.tensor([0.0, 1e-40, float("inf")])
    grad = torch.randn(2, 32, 40, generator=g).to(torch.bfloat16)
    reference = torch.ops.aten.threshold_backward(grad, out, 0)
    assert torch.equal(relu_backward(grad, out), reference)
    row = torch.randn(2, 1, 40, generator=g).to(torch.bfloat16)  # broadcast, as backward_action
    assert torch.equal(relu_backward(row, out),
                       torch.ops.aten.threshold_backward(row.expand_as(out), out, 0))
    assert (relu_backward(grad, out) == 0).sum() >= (out == 0).sum()  # the mask did apply


@pytest.mark.parametrize("mode", ["plain", "teacher", "critic_only"])
@pytest.mark.parametrize("hidden,actor_hidden", [((32, 24, 16), ()), ((16, 24), (40, 8))])
def test_sd3_fused_update_equals_autograd_update(mode, hidden, actor_hidden):
    """SD3's hand-written update (both pairs as stacked members) against the autograd one,
    fp32: the same weights, optimiser moments and metrics after several updates, with the
    TD3+BC cloning term and critic-only updates too."""
    extra = {"hidden_sizes": hidden, "actor_hidden_sizes": actor_hidden, "num_noise_samples": 4}
    fused = make_agent(OBS, ACT, _config("sd3", **extra), seed=3)
    plain = make_agent(OBS, ACT, _config("sd3", fused_update=False, **extra), seed=3)
    assert fused.fused and not plain.fused
    rng = np.random.default_rng(5)
    teacher = None if mode != "teacher" else {
        "obs": rng.normal(size=(20, OBS)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (20, ACT)).astype(np.float32), "weight": 2.0}
    for batch in _batches(6):
        m_fused = fused.update(batch, teacher=teacher, update_actor=mode != "critic_only")
        m_plain = plain.update(batch, teacher=teacher, update_actor=mode != "critic_only")
    assert m_fused.keys() == m_plain.keys()
    for key in m_fused:
        torch.testing.assert_close(m_fused[key], m_plain[key], rtol=1e-4, atol=1e-6)
    if mode != "critic_only":
        _assert_states_close(fused, plain)
        return
    sf, sp = fused.state_tensors(), plain.state_tensors()  # as for TD3 above
    extra = set(sf) - set(sp)
    assert set(sp) <= set(sf) and all(k.startswith("optim.actors.") for k in extra)
    assert all(not sf[k].any() for k in extra)
    for key in sp:
        torch.testing.assert_close(sf[key].float(), sp[key].float(), rtol=1e-4, atol=1e-6, msg=key)


def test_sd3_bf16_update_stays_near_the_fp32_one():
    """The default on an AMX CPU (train_precision 'auto' = bf16): from the same state (50
    shared fp32 updates, so that Adam's step is not the sign-like first one) and batch, one
    bf16 update moves the weights about as the fp32 update does (as the benchmark checks
    for TD3)."""
    def config(precision):
        return _config("sd3", train_precision=precision, num_noise_samples=4, hidden_sizes=(64, 64))

    warm = make_agent(OBS, ACT, config("fp32"), seed=2)
    for batch in _batches(50, size=128, seed=4):
        warm.update(batch)
    state, fixed = warm.state_tensors(), _batches(1, size=128, seed=6)[0]
    deltas = {}
    for precision in ("fp32", "bf16"):
        agent = make_agent(OBS, ACT, config(precision), seed=2)
        agent.load_state_tensors(state)
        if precision == "bf16":
            assert agent.train_dtype == torch.bfloat16 and agent.fused
        nets = [*agent.actors, *agent.critics]
        before = torch.cat([p.detach().reshape(-1).clone() for n in nets for p in n.parameters()])
        agent.update(fixed)
        after = torch.cat([p.detach().reshape(-1) for n in nets for p in n.parameters()])
        deltas[precision] = after - before
    distance = float((deltas["bf16"] - deltas["fp32"]).norm() / deltas["fp32"].norm())
    assert distance < 0.1, distance


def test_sd3_fused_policy_file_round_trip(tmp_path):
    agent = make_agent(OBS, ACT, _config("sd3", num_noise_samples=4), seed=1)
    for batch in _batches(2):
        agent.update(batch)
    save_policy(agent, tmp_path, env_id="x", env_kwargs={}, action_low=-np.ones(ACT),
                action_high=np.ones(ACT))
    loaded = load_policy(tmp_path / "policy.json")
    obs = np.random.default_rng(0).normal(size=(5, OBS)).astype(np.float32)
    np.testing.assert_allclose(loaded.normalized(obs), agent.act(obs), atol=1e-6)
