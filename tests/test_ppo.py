"""PPO: the update against a hand computation, GAE, exact resume, the policy file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from tests.test_training import assert_same_weights, curve, final_weights

from rocketland.agents import load_policy
from rocketland.agents.config import PPOConfig
from rocketland.agents.ppo import PPOAgent, RunningMeanStd, gae
from rocketland.config import config_from_dict
from rocketland.ppo_training import PPOTrainer


def ppo_config(total_steps: int = 2048, **run):
    """The rocket env with 16 envs x 32-step rollouts (512 samples), tiny networks, a
    checkpoint every 1024 steps (two rollouts)."""
    run_values = {"total_steps": total_steps, "num_envs": 16, "eval_every": 1024, "eval_episodes": 4,
                  "checkpoint_every": 1024, "num_threads": 1, "device": "cpu", "seed": 3}
    run_values.update(run)
    return config_from_dict({"agent": {"algo": "ppo", "hidden_sizes": [16, 16], "num_steps": 32,
                                       "num_minibatches": 2, "update_epochs": 2},
                             "run": run_values,
                             "env_kwargs": {"initial": {"low_start_fraction": 0.5,
                                                        "low_start_altitude": [10.0, 40.0]}}})


def test_gae_matches_a_hand_computation():
    gamma, lam = 0.9, 0.8
    rewards = torch.tensor([[1.0], [2.0], [3.0]])
    values = torch.tensor([[0.5], [1.0], [1.5]])
    dones = torch.tensor([[0.0], [1.0], [0.0]])  # episode ends at t = 1
    next_value = torch.tensor([2.0])
    d2 = 3.0 + gamma * 2.0 - 1.5
    d1 = 2.0 - 1.0  # no bootstrap past the end
    d0 = 1.0 + gamma * 1.0 - 0.5
    expected = [d0 + gamma * lam * d1, d1, d2]
    adv, returns = gae(rewards, values, dones, next_value, gamma, lam)
    assert adv[:, 0].tolist() == pytest.approx(expected)
    assert returns[:, 0].tolist() == pytest.approx([e + v for e, v in zip(expected, [0.5, 1.0, 1.5], strict=True)])


def test_ppo_loss_matches_a_hand_computation():
    """Two samples, a 1-d action, a one-layer actor and critic set by hand: the clipped
    surrogate, the value loss and the entropy computed in plain Python."""
    cfg = PPOConfig(hidden_sizes=(1,), clip_coef=0.2, vf_coef=0.5, ent_coef=0.01, log_std_init=math.log(0.5))
    agent = PPOAgent(1, 1, cfg)
    with torch.no_grad():
        for net in (agent.actor.mean, agent.critic):
            net[0].weight.fill_(1.0)
            net[0].bias.zero_()
            net[2].weight.fill_(2.0)
            net[2].bias.fill_(0.1)
    obs = torch.tensor([[0.5], [-1.0]])
    actions = torch.tensor([[1.0], [-2.0]])
    old_logp = torch.tensor([-1.0, -2.5])
    advantages = torch.tensor([1.0, -1.0])
    returns = torch.tensor([1.0, 0.0])
    loss, info = agent.loss(obs, actions, old_logp, advantages, returns)
    # normaliser starts at mean 0, var 1: obs pass unchanged
    std = 0.5
    pg, vl = [], []
    adv_n = [1 / math.sqrt(2), -1 / math.sqrt(2)]  # (a - mean) / std with the unbiased std sqrt(2)
    for i, (o, a, lp0, ret) in enumerate(zip([0.5, -1.0], [1.0, -2.0], [-1.0, -2.5], [1.0, 0.0], strict=True)):
        mean = 2.0 * math.tanh(o) + 0.1
        logp = -0.5 * ((a - mean) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi)
        ratio = math.exp(logp - lp0)
        pg.append(max(-adv_n[i] * ratio, -adv_n[i] * min(max(ratio, 0.8), 1.2)))
        vl.append((mean - ret) ** 2)  # the critic has the same weights, so V(o) = mean(o)
    entropy = 0.5 + 0.5 * math.log(2 * math.pi) + math.log(std)
    expected = sum(pg) / 2 - 0.01 * entropy + 0.5 * 0.5 * sum(vl) / 2
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    assert float(info["losses/entropy"]) == pytest.approx(entropy, rel=1e-6)


def test_running_mean_std_matches_numpy():
    rms = RunningMeanStd(3)
    data = np.random.default_rng(0).normal(2.0, 3.0, (500, 3))
    for chunk in np.array_split(data, 7):
        rms.update(torch.as_tensor(chunk))
    assert rms.mean.numpy() == pytest.approx(data.mean(0), rel=1e-6)
    assert rms.var.numpy() == pytest.approx(data.var(0), rel=1e-4)


def test_interrupted_and_resumed_ppo_run_matches_uninterrupted(tmp_path):
    PPOTrainer(ppo_config(), tmp_path / "full", progress=False, tensorboard=False).train()
    # the crash comes a rollout after the checkpoint at 1024 steps
    PPOTrainer(ppo_config(), tmp_path / "cut", progress=False, tensorboard=False).train(_stop_after=1536)
    PPOTrainer.resume(tmp_path / "cut", progress=False, tensorboard=False).train()
    assert curve(tmp_path / "full") == curve(tmp_path / "cut")
    assert_same_weights(final_weights(tmp_path / "full"), final_weights(tmp_path / "cut"))


def test_ppo_policy_file_loads_acts_deterministically_and_records_no_teacher(tmp_path):
    summary = PPOTrainer(ppo_config(total_steps=512, checkpoint_every=0), tmp_path / "r",
                         progress=False, tensorboard=False).train()
    meta = json.loads((tmp_path / "r" / "policy.json").read_text())
    assert meta["algo"] == "ppo"
    training = meta["training"]
    for key in ("imitation", "init_policy", "teacher"):
        assert key not in training
    assert not training["config"]["imitation"]["teacher"]
    assert training["config"]["run"]["init_policy"] == ""
    assert "first_eval_at_95" in training
    policy = load_policy(summary["policy"])
    obs = np.random.default_rng(1).normal(0.0, 1.0, (5, policy.obs_dim)).astype(np.float32)
    a, b = policy(obs), policy(obs)
    assert np.array_equal(a, b) and a.shape == (5, 3)
    assert np.all(np.abs(a) <= 1.0)


def test_ppo_refuses_a_teacher_and_a_warm_start(tmp_path):
    with pytest.raises(ValueError, match="imitation.teacher"):
        config_from_dict({"agent": {"algo": "ppo"}, "imitation": {"teacher": "gfold"}})
    cfg = ppo_config(init_policy="src/rocketland/policies/sd3.json")
    with pytest.raises(ValueError, match="init_policy"):
        PPOTrainer(cfg, tmp_path / "x", progress=False, tensorboard=False)


def test_export_of_a_ppo_run_writes_a_condensed_learning_curve(tmp_path):
    from rocketland.plots import plot_learning_alone, read_learning_curve
    from rocketland.training import export_policy

    run = tmp_path / "r"
    PPOTrainer(ppo_config(total_steps=1536, eval_every=512), run, progress=False, tensorboard=False).train()
    out = export_policy(run, tmp_path / "out" / "ppo.json")
    curve_file = tmp_path / "out" / "ppo_curve.csv"
    assert out.exists() and curve_file.exists()
    assert not (tmp_path / "out" / "ppo_progress.csv").exists()
    curve = read_learning_curve(curve_file)
    assert curve["eval_c1"][:, 0].tolist() == [512, 1024, 1536]  # every evaluation, by env step
    episodes = sum(1 for line in (run / "metrics.csv").read_text().splitlines()
                   if ",charts/episodic_return," in line)
    assert curve["return"][-1, 1] == episodes
    assert plot_learning_alone({"ppo": [curve_file, curve_file]}, tmp_path / "fig.png").exists()


def test_the_std_floor_falls_linearly_over_the_run(tmp_path):
    cfg = ppo_config(total_steps=4096)
    cfg.agent.log_std_min, cfg.agent.log_std_min_decay = -1.0, 1.0
    trainer = PPOTrainer(cfg, tmp_path / "run", progress=False, tensorboard=False)
    with torch.no_grad():
        trainer.agent.log_std.fill_(-5.0)  # below every floor: the floor decides the std
    for step, floor in ((0, -1.0), (1024, -1.25), (2048, -1.5), (4096, -2.0)):
        trainer.global_step = step
        trainer.agent.log_std_floor = trainer._log_std_floor()
        assert trainer.agent.log_std_floor == pytest.approx(floor)
        assert torch.allclose(trainer.agent.std(), torch.full((trainer.act_dim,), math.exp(floor)))


def test_keep_best_ships_the_networks_of_the_best_periodic_evaluation(tmp_path, monkeypatch):
    """Scripted C1 rates 0.2, 0.6, 0.6, 0.1 at 512-2048 steps: policy.json holds the networks
    evaluated at 1536 (the later of the two 0.6), and its record says so; without keep_best
    it holds the last networks. A resumed keep_best run keeps the same ones."""
    import rocketland.ppo_training as ppo_training

    rates = {512: 0.2, 1024: 0.6, 1536: 0.6, 2048: 0.1}
    seen: dict[int, dict[str, torch.Tensor]] = {}

    def scripted_evaluate(actor, envs, scaler, seed):
        trainer = actor.trainer
        seen[trainer.global_step] = {k: v.clone() for k, v in trainer.agent.actor.state_dict().items()}
        return {"eval/success_rate": rates[trainer.global_step]}

    original_actor = ppo_training._DeterministicActor

    def run(name, keep_best, stop_after=None, resume=False):
        if resume:
            trainer = PPOTrainer.resume(tmp_path / name, progress=False, tensorboard=False)
        else:
            trainer = PPOTrainer(ppo_config(eval_every=512, keep_best=keep_best), tmp_path / name,
                                 progress=False, tensorboard=False)

        class Actor(original_actor):
            def __init__(self, agent):
                super().__init__(agent)
                self.trainer = trainer

        monkeypatch.setattr(ppo_training, "_DeterministicActor", Actor)
        monkeypatch.setattr(ppo_training, "evaluate", scripted_evaluate)
        trainer.train(_stop_after=stop_after)
        return tmp_path / name

    def actor_weights(run_dir):
        weights = load_file(run_dir / "policy.safetensors")
        return {k.removeprefix("actor."): v for k, v in weights.items() if k.startswith("actor.")}

    best = run("best", keep_best=True)
    meta = json.loads((best / "policy.json").read_text())
    assert meta["training"]["kept_eval"]["env_steps"] == 1536
    assert meta["training"]["kept_eval"]["success_rate"] == 0.6
    assert meta["training"]["env_steps"] == 2048
    kept = actor_weights(best)
    assert kept and all(torch.equal(kept[k], seen[1536][k]) for k in kept)
    assert not all(torch.equal(kept[k], seen[2048][k]) for k in kept)
    from rocketland.training import export_policy

    exported = export_policy(best, tmp_path / "out" / "kept.json")  # from the final checkpoint
    assert json.loads(exported.read_text())["training"]["kept_eval"]["env_steps"] == 1536
    assert (tmp_path / "out" / "kept.safetensors").read_bytes() == (best / "policy.safetensors").read_bytes()
    # the checkpoint holds its own copy of the kept networks: a best.json that a later
    # evaluation of a running run overwrote does not change what the checkpoint exports, and
    # a resume puts the checkpoint's copy back
    later = json.loads((best / "best.json").read_text())
    later["training"]["kept_eval"]["env_steps"] = 2560
    (best / "best.json").write_text(json.dumps(later))
    (best / "best.safetensors").write_bytes(b"overwritten")
    again = export_policy(best, tmp_path / "again" / "kept.json")
    assert json.loads(again.read_text())["training"]["kept_eval"]["env_steps"] == 1536
    assert (tmp_path / "again" / "kept.safetensors").read_bytes() == (best / "policy.safetensors").read_bytes()
    PPOTrainer.resume(best, progress=False, tensorboard=False)
    assert json.loads((best / "best.json").read_text())["training"]["kept_eval"]["env_steps"] == 1536
    assert (best / "best.safetensors").read_bytes() == (best / "policy.safetensors").read_bytes()
    last = run("last", keep_best=False)
    assert "kept_eval" not in json.loads((last / "policy.json").read_text())["training"]
    final = actor_weights(last)
    assert all(torch.equal(final[k], seen[2048][k]) for k in final)
    run("cut", keep_best=True, stop_after=1536)  # crash after the 1536 evaluation, before 2048
    resumed = actor_weights(run("cut", keep_best=True, resume=True))
    assert all(torch.equal(resumed[k], kept[k]) for k in kept)
