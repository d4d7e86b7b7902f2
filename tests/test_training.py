"""Training loop: reproducibility, exact resume, checkpoint integrity, the CLI."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from safetensors.torch import load_file

from rocketland.agents import load_policy
from rocketland.cli import main
from rocketland.config import config_from_dict
from rocketland.runs import load_checkpoint
from rocketland.training import Trainer


def small_config(algo: str, total_steps: int = 800, agent=None, **run):
    """Pendulum (200-step episodes), tiny networks, learning from step 200, checkpoint every
    400 steps (a checkpoint cuts running episodes, so it must be longer than one)."""
    run_values = {"env_id": "Pendulum-v1", "total_steps": total_steps, "num_envs": 1,
                  "eval_every": 400, "eval_episodes": 2, "checkpoint_every": 400,
                  "log_every": 100, "num_threads": 1, "device": "cpu", "seed": 7}
    run_values.update(run)
    return config_from_dict({"preset": "sb3",
                             "agent": {"hidden_sizes": [32, 32], "learning_starts": 200,
                                       "batch_size": 64, "num_noise_samples": 8,
                                       "buffer_size": 5000, **(agent or {})},
                             "run": run_values}, algo)


def curve(run_dir):
    """Every logged row except wall-clock throughput."""
    with (run_dir / "metrics.csv").open() as fh:
        return [row for row in csv.DictReader(fh) if row["tag"] != "charts/SPS"]


def final_weights(run_dir):
    ckpt = json.loads((run_dir / "checkpoints" / "latest.json").read_text())
    return load_file(str(run_dir / "checkpoints" / ckpt["directory"] / "agent.safetensors"))


def assert_same_weights(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key].numpy(), b[key].numpy()), key


@pytest.mark.parametrize("algo", ["td3", "sd3"])
def test_same_seed_gives_identical_curve(tmp_path, algo):
    for name in ("a", "b"):
        Trainer(small_config(algo), tmp_path / name, progress=False, tensorboard=False).train()
    rows = curve(tmp_path / "a")
    assert any(r["tag"] == "charts/episodic_return" for r in rows)
    assert any(r["tag"] == "losses/qf1_loss" for r in rows)
    assert rows == curve(tmp_path / "b")
    assert_same_weights(final_weights(tmp_path / "a"), final_weights(tmp_path / "b"))
    other = small_config(algo, seed=8)
    Trainer(other, tmp_path / "c", progress=False, tensorboard=False).train()
    assert curve(tmp_path / "c") != rows


@pytest.mark.parametrize("algo", ["ddpg", "sd3"])
def test_interrupted_and_resumed_run_matches_uninterrupted(tmp_path, algo):
    full, cut = tmp_path / "full", tmp_path / "cut"
    Trainer(small_config(algo, 1200), full, progress=False, tensorboard=False).train()
    # crash at step 700: the checkpoint at 400 is the newest; rows logged after it must go
    summary = Trainer(small_config(algo, 1200), cut, progress=False,
                      tensorboard=False).train(_stop_after=700)
    assert summary["stopped"]
    assert json.loads((cut / "checkpoints" / "latest.json").read_text())["global_step"] == 400
    Trainer.resume(cut, progress=False, tensorboard=False).train()
    assert curve(cut) == curve(full)
    assert_same_weights(final_weights(cut), final_weights(full))
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_array_equal(load_policy(cut)(obs), load_policy(full)(obs))


@pytest.mark.parametrize("finish_again", [False, True])
def test_finished_run_can_be_extended_on_resume(tmp_path, finish_again):
    """Also after a resume at exactly the run's total (to finish a run stopped after its last
    checkpoint): that resume runs no step, so it must draw nothing from the run's generators
    (here the mixed exploration noise of the next segment)."""
    mixed = {"exploration_noise": 0.05, "exploration_noise_max": 0.4}
    full, short = tmp_path / "full", tmp_path / "short"
    Trainer(small_config("td3", 800, mixed), full, progress=False, tensorboard=False).train()
    Trainer(small_config("td3", 400, mixed), short, progress=False, tensorboard=False).train()
    if finish_again:
        Trainer.resume(short, progress=False, tensorboard=False).train()
    Trainer.resume(short, total_steps=800, progress=False, tensorboard=False).train()
    assert curve(short) == curve(full)
    assert_same_weights(final_weights(short), final_weights(full))


def _make_run(tmp_path):
    run_dir = tmp_path / "run"
    Trainer(small_config("td3", 400), run_dir, progress=False, tensorboard=False).train()
    ckpt_dir = run_dir / "checkpoints" / "step_000000000400"
    return run_dir, ckpt_dir


@pytest.mark.parametrize("damage", ["truncate_weights", "flip_replay_byte", "garbage_pointer",
                                    "truncate_state", "missing_file"])
def test_damaged_checkpoint_gives_clear_error(tmp_path, damage):
    run_dir, ckpt_dir = _make_run(tmp_path)
    load_checkpoint(run_dir)  # intact: loads
    if damage == "truncate_weights":
        path = ckpt_dir / "agent.safetensors"
        path.write_bytes(path.read_bytes()[:100])
    elif damage == "flip_replay_byte":
        path = ckpt_dir / "replay.npz"
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    elif damage == "garbage_pointer":
        (run_dir / "checkpoints" / "latest.json").write_bytes(b"\x80\x04garbage")
    elif damage == "truncate_state":
        path = ckpt_dir / "state.json"
        path.write_text(path.read_text()[:50])
    elif damage == "missing_file":
        (ckpt_dir / "replay.npz").unlink()
    with pytest.raises(ValueError, match="corrupted|truncated|missing"):
        Trainer.resume(run_dir, progress=False, tensorboard=False)
    # the command line reports it as a clean error, exit code 2
    assert main(["train", "--run-dir", str(run_dir), "--resume", "--no-progress"]) == 2


def test_damaged_checkpoint_without_digests_still_never_loads_garbage(tmp_path):
    # even if an attacker rewrites latest.json to match, the files are only ever parsed as
    # safetensors / npz without pickle
    run_dir, ckpt_dir = _make_run(tmp_path)
    np.save(ckpt_dir / "evil.npy", np.array([object()], dtype=object), allow_pickle=True)
    (ckpt_dir / "evil.npy").replace(ckpt_dir / "replay.npz")
    pointer_path = run_dir / "checkpoints" / "latest.json"
    pointer = json.loads(pointer_path.read_text())
    from rocketland.runs import _sha256

    pointer["files"]["replay.npz"] = _sha256(ckpt_dir / "replay.npz")
    pointer_path.write_text(json.dumps(pointer))
    with pytest.raises(ValueError, match="replay"):
        Trainer.resume(run_dir, progress=False, tensorboard=False)


def test_cli_trains_and_refuses_to_overwrite(tmp_path, capsys):
    config = tmp_path / "cfg.toml"
    config.write_text('preset = "sb3"\n[agent]\nhidden_sizes = [16, 16]\nlearning_starts = 100\n'
                      '[run]\neval_episodes = 1\ncheckpoint_every = 0\nnum_threads = 1\nlog_every = 100\n')
    run_dir = tmp_path / "cli"
    argv = ["train", "--algo", "sd3", "--config", str(config), "--seed", "3", "--run-dir",
            str(run_dir), "--total-steps", "400", "--env", "Pendulum-v1", "--no-progress"]
    assert main(argv) == 0
    meta = json.loads((run_dir / "policy.json").read_text())
    assert meta["algo"] == "sd3" and meta["obs_dim"] == 3 and meta["env_id"] == "Pendulum-v1"
    assert (run_dir / "tb").is_dir()
    tags = {row["tag"] for row in curve(run_dir)}
    assert {"charts/episodic_return", "charts/episodic_length", "losses/qf1_loss",
            "losses/actor_loss", "eval/episodic_return"} <= tags
    assert main(argv) == 2  # existing run, no --resume
    assert "--resume" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[agent]\nbeta = -1\n")
    assert main(["train", "--config", str(bad), "--run-dir", str(tmp_path / "x")]) == 2
    assert "agent.beta" in capsys.readouterr().err


def test_rocket_env_trains_if_available(tmp_path):
    envs = pytest.importorskip("rocketland.envs")
    if not hasattr(envs, "make_vector_env"):
        pytest.skip("rocketland.envs.make_vector_env not built yet")
    cfg = small_config("sd3", 200, env_id="rocketland/RocketLanding-v0", eval_episodes=1,
                       eval_every=0, checkpoint_every=0)
    cfg.agent.learning_starts = 100
    summary = Trainer(cfg, tmp_path / "rocket", progress=False, tensorboard=False).train()
    assert summary["global_step"] == 200
    policy = load_policy(tmp_path / "rocket")
    assert policy.act_dim == 3


def test_fractional_update_ratio_spreads_updates_evenly():
    from rocketland.training import updates_due

    # integer ratios: exactly u * n per vector step from learning_starts on
    assert [updates_due(2, 16, g, 8) for g in (8, 16, 24, 32)] == [0, 16, 16, 16]
    # a quarter update per env step with 8 envs: 2 per vector step; with 1 env: every 4th step
    assert [updates_due(0.25, 0, g, 8) for g in range(8, 48, 8)] == [2, 2, 2, 2, 2]
    assert [updates_due(0.25, 0, g, 1) for g in range(1, 9)] == [0, 0, 1, 0, 0, 0, 1, 0]
    total = sum(updates_due(0.3, 100, g, 4) for g in range(4, 1004, 4))
    assert total == int(0.3 * (1000 - 100 + 4))  # floor(u (g - ls + n)) at the last step


def test_export_policy_from_a_checkpoint_matches_the_final_policy_and_records_training(tmp_path, capsys):
    """export-policy on the last checkpoint gives the same actions as the run's own final
    policy, a training record with the run's counters, and one progress row per episode."""
    cfg = small_config("td3", 800)
    run_dir = tmp_path / "run"
    summary = Trainer(cfg, run_dir, progress=False, tensorboard=False).train()
    out = tmp_path / "shipped" / "td3.json"
    assert main(["export-policy", "--run-dir", str(run_dir), "--out", str(out)]) == 0
    exported, final = load_policy(out), load_policy(run_dir)
    obs = np.random.default_rng(0).uniform(-1, 1, (16, exported.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(exported(obs), final(obs))
    record = json.loads(out.read_text())["training"]
    assert record["env_steps"] == summary["global_step"] == 800
    assert record["episodes"] == summary["episodes"] == 4  # Pendulum: 200-step episodes
    assert record["seed"] == 7 and record["algo"] == "td3" and record["wall_clock_s"] > 0
    assert record["config"]["run"]["env_id"] == "Pendulum-v1"
    with (out.parent / "td3_progress.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["episode"]) for r in rows] == [1, 2, 3, 4]
    assert [int(r["global_step"]) for r in rows] == [200, 400, 600, 800]
    from rocketland.plots import read_training_log

    from_metrics = read_training_log(run_dir / "metrics.csv")
    np.testing.assert_allclose(from_metrics["episodic_return"], [float(r["episodic_return"]) for r in rows])
    # it learned alone, so Fig. 3's condensed curve comes too: the returns per eval_every
    # (400) env steps (Pendulum reports no C1, so no evaluation rows)
    from rocketland.plots import read_learning_curve

    curve = read_learning_curve(out.parent / "td3_curve.csv")
    np.testing.assert_allclose(curve["return"][:, 2], [np.mean(from_metrics["episodic_return"][:1]),
                                                       np.mean(from_metrics["episodic_return"][1:3]),
                                                       from_metrics["episodic_return"][3]])
    assert curve["return"][:, 0].tolist() == [400, 800, 800]
    assert main(["export-policy", "--run-dir", str(run_dir), "--out", str(tmp_path / "x.txt")]) == 2
    assert "must name a .json" in capsys.readouterr().err
    assert main(["export-policy", "--run-dir", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_evaluation_during_training_drops_the_training_start_states():
    """As ``rocketland evaluate`` does (evaluation.TRAINING_ONLY_KEYS): periodic evaluations fly
    Table-2 starts, whatever curriculum or wider box the training starts came from."""
    from rocketland.evaluation import TRAINING_ONLY_KEYS
    from rocketland.rollout import evaluation_env_kwargs

    assert "initial" in TRAINING_ONLY_KEYS
    kwargs = {"observation": "paper", "initial": {"low_start_fraction": 0.5, "x_range": [-600.0, 600.0]}}
    assert evaluation_env_kwargs(kwargs) == {"observation": "paper"}
    assert kwargs["initial"]["low_start_fraction"] == 0.5  # not modified in place
    assert evaluation_env_kwargs({"observation": "paper"}) == {"observation": "paper"}


def test_warm_start_begins_from_the_policy_file_and_records_it(tmp_path):
    """run.init_policy: the new run's networks (and targets) start as the file's, which an
    evaluation at step 0 would show; the export keeps the earlier training record; a file
    that does not fit the run is refused, naming what differs."""
    first = tmp_path / "first"
    Trainer(small_config("sd3", 400), first, progress=False, tensorboard=False).train()
    earlier = json.loads((first / "policy.json").read_text())["training"]
    cfg = small_config("sd3", 400, seed=8, init_policy=str(first / "policy.json"))
    trainer = Trainer(cfg, tmp_path / "second", progress=False, tensorboard=False)
    policy = load_policy(first)
    for name, net in policy.nets.items():
        for target in (name, f"{name}_target"):
            ours = trainer.agent.modules()[target].state_dict()
            for key, value in net.state_dict().items():
                assert np.array_equal(ours[key].numpy(), value.numpy()), (target, key)
    trainer.train()
    out = tmp_path / "second.json"
    assert main(["export-policy", "--run-dir", str(tmp_path / "second"), "--out", str(out)]) == 0
    record = json.loads(out.read_text())["training"]
    assert record["env_steps"] == 400
    assert record["init_policy"]["training"]["env_steps"] == earlier["env_steps"] == 400
    assert record["init_policy"]["networks"] == ["actor1", "actor2", "critic1", "critic2"]
    wrong = small_config("sd3", 400, init_policy=str(first / "policy.json"))
    wrong.agent.hidden_sizes = (16, 16)
    with pytest.raises(ValueError, match="hidden_sizes"):
        Trainer(wrong, tmp_path / "third", progress=False, tensorboard=False)
    with pytest.raises(FileNotFoundError):
        Trainer(small_config("sd3", 400, init_policy=str(tmp_path / "none.json")), tmp_path / "fourth",
                progress=False, tensorboard=False)


@pytest.mark.parametrize(("algo", "n_step", "noise_max", "atoms"),
                         [("sd3", 1, 0.0, 1), ("sd3", 3, 0.4, 1), ("td3", 1, 0.0, 21)])
def test_parallel_run_with_observation_statistics_resumes_exactly(tmp_path, algo, n_step, noise_max,
                                                                   atoms):
    """The parallel recipe's machinery: many rocket envs, running observation statistics,
    a fractional update ratio (2 updates per vector step), n-step returns, FastTD3's mixed
    exploration noise and distributional critic, a crash and a resume: the resumed run equals
    the uninterrupted one (weights, statistics, curve, policy)."""
    pytest.importorskip("numba")

    def cfg():
        return config_from_dict({"agent": {"hidden_sizes": [16, 16], "batch_size": 128,
                                           "num_noise_samples": 2, "learning_starts": 256,
                                           "updates_per_step": 2 / 64, "obs_normalization": True,
                                           "buffer_size": 4096, "tau": 0.1, "n_step": n_step,
                                           "exploration_noise": 0.01,
                                           "exploration_noise_max": noise_max,
                                           "num_atoms": atoms, "v_min": -20.0, "v_max": 20.0,
                                           "policy_delay": 1},
                                 "run": {"total_steps": 64 * 24, "num_envs": 64, "eval_every": 0,
                                         "eval_episodes": 2, "checkpoint_every": 64 * 10,
                                         "log_every": 64 * 4, "num_threads": 1, "device": "cpu",
                                         "seed": 3}}, algo)

    full, cut = tmp_path / "full", tmp_path / "cut"
    Trainer(cfg(), full, progress=False, tensorboard=False).train()
    assert Trainer(cfg(), cut, progress=False, tensorboard=False).train(_stop_after=64 * 15)["stopped"]
    Trainer.resume(cut, progress=False, tensorboard=False).train()
    weights = final_weights(full)
    assert weights["counters.num_updates"].item() == 2 * (24 - 3)  # from the vector step ending at 256
    assert weights["obs_rms.count"].item() == pytest.approx(64 * 24, abs=1e-3)  # every vector step
    assert_same_weights(final_weights(cut), weights)
    assert curve(cut) == curve(full)
    policy = load_policy(full)
    actor = "actor1" if algo == "sd3" else "actor"
    assert f"{actor}.obs_norm.mean" in load_file(str(full / "policy.safetensors"))  # baked in
    obs = np.random.default_rng(0).normal(size=(5, policy.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(load_policy(cut)(obs), policy(obs))


def test_mixed_exploration_noise_draws_one_std_per_env_and_episode(tmp_path):
    """FastTD3's mixed noise: each env explores with its own std from [exploration_noise,
    exploration_noise_max], redrawn when its episode ends; the agent adds noise row by row
    (a row of std 0 acts greedily)."""
    cfg = small_config("td3", num_envs=8)
    cfg.agent.exploration_noise, cfg.agent.exploration_noise_max = 0.05, 0.4
    trainer = Trainer(cfg, tmp_path / "run", progress=False, tensorboard=False)
    obs = trainer._start_segment()
    std = trainer.noise_std.copy()
    assert std.shape == (8,) and np.all((std >= 0.05) & (std <= 0.4)) and np.ptp(std) > 0.05
    trainer._finish_episode(3, {})
    changed = trainer.noise_std != std
    assert changed[3] and not np.any(np.delete(changed, 3))
    rows = np.array([0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.5, 0.5])
    greedy = trainer.agent.act(obs)
    noisy = trainer.agent.act(obs, np.random.default_rng(0), rows)
    assert np.array_equal(noisy[rows == 0], greedy[rows == 0])
    assert np.all(np.abs(noisy[rows > 0] - greedy[rows > 0]).max(axis=1) > 0)
    fixed = small_config("td3", num_envs=8)
    fixed_trainer = Trainer(fixed, tmp_path / "fixed", progress=False, tensorboard=False)
    fixed_trainer._start_segment()
    assert fixed_trainer.noise_std is None  # off by default: every env uses exploration_noise


def test_mixed_exploration_noise_below_the_fixed_std_is_refused():
    with pytest.raises(ValueError, match="exploration_noise_max"):
        config_from_dict({"agent": {"exploration_noise": 0.1, "exploration_noise_max": 0.05}}, "td3")


def test_off_policy_record_notes_the_first_evaluation_at_95_percent(tmp_path):
    """As PPO's: the first periodic evaluation at or above 95 % C1 goes into the checkpoint
    and the policy record (env steps, wall-clock), and a later one does not move it."""
    from rocketland.runs import training_record

    trainer = Trainer(small_config("td3"), tmp_path / "run", progress=False, tensorboard=False)
    for step, rate in ((400, 0.9), (800, 0.96), (1200, 0.99)):
        trainer.global_step, trainer.last_eval = step, {"eval/success_rate": rate}
        trainer._after_eval()
    assert trainer.first_success_mark["env_steps"] == 800
    assert trainer.first_success_mark["success_rate"] == 0.96
    state = trainer._common_state()
    assert state["first_success_mark"] == trainer.first_success_mark
    record = training_record(trainer.cfg, 1200, 3, 0, 1.0, {}, {}, state)
    assert record["first_eval_at_95"]["env_steps"] == 800


def test_n_step_run_learning_from_the_first_step_waits_for_its_first_transitions(tmp_path):
    """learning_starts = 0 with 4-step returns: the first transitions leave the n-step window
    only after 4 vector steps, so the updates due before then are skipped instead of sampling
    an empty buffer (this raised before), and the run still learns."""
    cfg = small_config("td3", 400, agent={"learning_starts": 0, "n_step": 4})
    Trainer(cfg, tmp_path / "run", progress=False, tensorboard=False).train()
    updates = json.loads((tmp_path / "run" / "policy.json").read_text())["training"]["gradient_updates"]
    assert 0 < updates <= 400 - 3  # one per env step, none in the first three
