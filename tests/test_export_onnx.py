"""ONNX export: parity with torch through onnxruntime, the same landings in the loop, the
sidecar's layout, the example without rocketland, clear errors and no silent overwrite."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rocketland import evaluation
from rocketland.agents import AgentConfig, load_policy, make_agent, save_policy
from rocketland.cli import main
from rocketland.envs import LandingConfig
from rocketland.export_onnx import OnnxPolicy, export_onnx, recorded_observations, resolve_policy_path

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sd3_onnx(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "sd3.onnx"
    assert main(["export-policy", "--format", "onnx", "--policy", "sd3-dagger", "--out", str(out)]) == 0
    return out


def test_onnx_matches_torch_on_10k_recorded_observations(sd3_onnx):
    policy, model = load_policy(resolve_policy_path("sd3-dagger")), OnnxPolicy(sd3_onnx)
    obs = recorded_observations(policy, 10_000)
    assert obs.shape == (10_000, 24) and obs.dtype == np.float32
    assert len(np.unique(obs[:, 1])) > 5_000  # distinct states of real flights, not one repeated
    diff = np.abs(model(obs).astype(np.float64) - policy(obs))
    assert diff.max() <= 1e-5, diff.max()
    sidecar = json.loads(sd3_onnx.with_name("sd3.onnx.json").read_text())
    assert sidecar["verification"]["max_abs_diff"] <= 1e-5
    assert sidecar["verification"]["observations"] >= 10_000


def test_control_output_is_the_action_in_engine_units_and_batches_are_free(sd3_onnx):
    policy, model = load_policy(resolve_policy_path("sd3-dagger")), OnnxPolicy(sd3_onnx)
    obs = recorded_observations(policy, 64)
    out = model.run(obs)
    vehicle = LandingConfig().vehicle
    np.testing.assert_allclose(out["control"], vehicle.action_to_control(out["action"]), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(model(obs[:1]), out["action"][:1])  # batch of one, same graph


def test_sidecar_describes_every_observation_number_and_the_opset(sd3_onnx):
    import onnx

    sidecar = json.loads(sd3_onnx.with_name("sd3.onnx.json").read_text())
    layout = sidecar["observation"]
    indices = sorted(i for f in layout["fields"] for i in f["index"])
    assert indices == list(range(24)) and layout["size"] == 24
    assert all("unit" in f for f in layout["fields"])
    assert sidecar["control_period_s"] == 0.1 and sidecar["source_policy"]["action_selection"] == "first_actor"
    model = onnx.load(str(sd3_onnx))
    assert {o.domain: o.version for o in model.opset_import}[""] >= 17
    assert {p.key: p.value for p in model.metadata_props}["algo"] == "sd3"


def test_example_builds_the_observation_and_runs_without_rocketland(sd3_onnx):
    """examples/onnx_policy.py with `rocketland` (and torch) made unimportable."""
    blocker = ("import sys, runpy\n"
               "class Block:\n"
               "    def find_spec(self, name, path=None, target=None):\n"
               "        if name.split('.')[0] in ('rocketland', 'torch'):\n"
               "            raise ImportError('blocked: ' + name)\n"
               "sys.meta_path.insert(0, Block())\n"
               f"sys.argv = ['onnx_policy.py', {str(sd3_onnx)!r}]\n"
               f"runpy.run_path({str(ROOT / 'examples' / 'onnx_policy.py')!r}, run_name='__main__')\n")
    proc = subprocess.run([sys.executable, "-c", blocker], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "matches the exporter's torch result" in proc.stdout


def test_example_observation_equals_the_env_along_a_flight(sd3_onnx):
    import runpy

    import gymnasium as gym

    build = runpy.run_path(str(ROOT / "examples" / "onnx_policy.py"))["observation_from_state"]
    layout = json.loads(sd3_onnx.with_name("sd3.onnx.json").read_text())["observation"]
    env = gym.make("rocketland/RocketLanding-v0")
    obs, info = env.reset(options={"initial_state": evaluation.evaluation_cases(1, seed=3)[0]})
    policy, previous = OnnxPolicy(sd3_onnx), np.zeros(3)
    for _ in range(60):
        np.testing.assert_allclose(build(info["state"], previous, layout), obs, atol=2e-6)
        previous = policy(obs)[0]
        obs, _, terminated, truncated, info = env.step(previous)
        assert not (terminated or truncated)


def _c1_per_case(policy_or_model, policy_file, cases):
    controller = evaluation.load_policy_controller(policy_file)
    controller.policy = policy_or_model
    return [evaluation.run_episode(controller, case).record for case in cases]


def _landings(model_path, n, name="sd3-dagger"):
    policy_file = resolve_policy_path(name)
    cases = evaluation.evaluation_cases(n, seed=0)
    torch_records = _c1_per_case(load_policy(policy_file), policy_file, cases)
    onnx_records = _c1_per_case(OnnxPolicy(model_path), policy_file, cases)
    return torch_records, onnx_records


def test_onnxruntime_in_the_loop_lands_the_same_5_cases(sd3_onnx):
    """Same C1 on every case. The landing points agree to ~1e-4 m on most cases; a flight
    can fork (one of these 5 lands 3 steps later, 0.5 m away: ~1e-6 in an action
    decides a hover), so only C1 is compared."""
    torch_records, onnx_records = _landings(sd3_onnx, 5)
    assert [r["success"] for r in onnx_records] == [r["success"] for r in torch_records] == [True] * 5


# DDPG's case 51 is a knife edge: torch touches down at 2.0055 m/s (C1: < 2 m/s), the
# onnxruntime flight forks ~1e-6 away and lands 4 steps earlier at 1.84 m/s
KNIFE_EDGES = {"sd3-dagger": set(), "td3-dagger": set(), "ddpg-dagger": {51}}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sd3-dagger", "td3-dagger", "ddpg-dagger"])
def test_onnxruntime_in_the_loop_gives_the_same_c1_on_100_cases(name, tmp_path):
    out = tmp_path / f"{name}.onnx"
    export_onnx(name, out)
    torch_records, onnx_records = _landings(out, 100, name)
    differ = {i for i, (a, b) in enumerate(zip(torch_records, onnx_records, strict=True))
              if a["success"] != b["success"]}
    assert differ <= KNIFE_EDGES[name]
    miss = max(abs(a["landing_error"] - b["landing_error"]) for a, b in zip(torch_records, onnx_records, strict=True))
    print(f"{name}: same C1 on {100 - len(differ)} of 100 cases (torch {sum(r['success'] for r in torch_records)}"
          f"/100, onnxruntime "
          f"{sum(r['success'] for r in onnx_records)}/100); max landing-point change {miss:.3g} m")


def test_higher_critic_rule_is_baked_into_the_graph(tmp_path):
    source = json.loads(resolve_policy_path("sd3-dagger").read_text())
    source["action_selection"] = "higher_critic"
    # a policy file's weights live in its own folder: copy them beside the edited file
    shutil.copyfile(resolve_policy_path("sd3-dagger").with_suffix(".safetensors"), tmp_path / "hc.safetensors")
    source["weights"] = "hc.safetensors"
    (tmp_path / "hc.json").write_text(json.dumps(source))
    result = export_onnx(tmp_path / "hc.json", tmp_path / "hc.onnx")
    policy, model = load_policy(tmp_path / "hc.json"), OnnxPolicy(result["model"])
    obs = recorded_observations(policy, 2_000, seed=1)
    assert np.abs(model(obs) - policy(obs)).max() <= 1e-5
    first = load_policy(resolve_policy_path("sd3-dagger"))
    assert np.abs(first(obs) - policy(obs)).max() > 1e-3  # the rule does change actions


def test_single_actor_policy_of_another_env_exports_without_engine_units(tmp_path):
    agent = make_agent(3, 1, AgentConfig(algo="td3", hidden_sizes=(16, 16)), "cpu", seed=0)
    path = save_policy(agent, tmp_path, env_id="Pendulum-v1", env_kwargs={},
                       action_low=np.array([-2.0]), action_high=np.array([2.0]))
    out = tmp_path / "pendulum.onnx"
    assert main(["export-policy", "--policy", str(path), "--out", str(out)]) == 0  # format from suffix
    model, policy = OnnxPolicy(out), load_policy(path)
    assert model.outputs == ["action"]
    obs = np.random.default_rng(0).uniform(-1, 1, (256, 3)).astype(np.float32)
    assert np.abs(model(obs) - policy(obs)).max() <= 1e-5
    # the [-2, 2] action scaling is in the graph
    np.testing.assert_allclose(model(obs), 2.0 * policy.normalized(obs), atol=1e-5)


def test_export_is_deterministic(sd3_onnx, tmp_path):
    again = tmp_path / "again.onnx"
    assert main(["export-policy", "--format", "onnx", "--policy", "sd3-dagger", "--out", str(again)]) == 0
    assert again.read_bytes() == sd3_onnx.read_bytes()


def test_clear_errors_and_no_overwrite_without_force(sd3_onnx, tmp_path, capsys):
    def error(*argv):
        assert main(["export-policy", *argv]) == 2
        return capsys.readouterr().err

    assert "exists; pass --force" in error("--policy", "sd3-dagger", "--out", str(sd3_onnx))
    assert "--opset must be an integer in [17, " in error("--policy", "sd3-dagger", "--out", str(tmp_path / "a.onnx"),
                                                         "--opset", "13")
    assert "must name a .onnx" in error("--format", "onnx", "--policy", "sd3-dagger", "--out", str(tmp_path / "a.json"))
    assert "no such policy file" in error("--policy", "nope", "--out", str(tmp_path / "a.onnx"))
    assert "--opset applies to --format onnx only" in error("--policy", "sd3-dagger", "--out", str(tmp_path / "a.json"),
                                                            "--opset", "17")
    assert "does not exist" in error("--run-dir", str(tmp_path / "none"), "--out", str(tmp_path / "a.onnx"))
    assert not (tmp_path / "a.onnx").exists() and not (tmp_path / "a.json").exists()
    before = sd3_onnx.read_bytes()
    assert main(["export-policy", "--policy", "sd3-dagger", "--out", str(sd3_onnx), "--force"]) == 0
    assert sd3_onnx.read_bytes() == before


def test_safetensors_copy_of_a_policy_file(tmp_path, capsys):
    out = tmp_path / "mine.json"
    assert main(["export-policy", "--policy", "td3-dagger", "--out", str(out)]) == 0
    obs = recorded_observations(load_policy(resolve_policy_path("td3-dagger")), 32)
    np.testing.assert_array_equal(load_policy(out)(obs), load_policy(resolve_policy_path("td3-dagger"))(obs))
    assert (tmp_path / "mine_progress.csv").exists()
    assert main(["export-policy", "--policy", "td3-dagger", "--out", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err


def test_onnx_from_a_training_run_checkpoint(tmp_path):
    from rocketland.config import config_from_dict
    from rocketland.training import Trainer

    cfg = config_from_dict({"preset": "sb3",
                            "agent": {"hidden_sizes": [16, 16], "learning_starts": 100, "batch_size": 32,
                                      "buffer_size": 1000},
                            "run": {"env_id": "Pendulum-v1", "total_steps": 400, "num_envs": 1,
                                    "eval_every": 400, "eval_episodes": 1, "checkpoint_every": 400,
                                    "log_every": 100, "num_threads": 1, "device": "cpu", "seed": 3}}, "td3")
    run_dir = tmp_path / "run"
    Trainer(cfg, run_dir, progress=False, tensorboard=False).train()
    out = tmp_path / "run.onnx"
    assert main(["export-policy", "--format", "onnx", "--run-dir", str(run_dir), "--out", str(out)]) == 0
    obs = np.random.default_rng(1).uniform(-1, 1, (128, 3)).astype(np.float32)
    assert np.abs(OnnxPolicy(out)(obs) - load_policy(run_dir)(obs)).max() <= 1e-5
    sidecar = json.loads(out.with_name("run.onnx.json").read_text())
    assert sidecar["source_policy"]["file"] == str(run_dir)
    assert not list(tmp_path.glob("policy*"))  # the intermediate policy file is not left behind


def test_ppo_policy_exports_with_its_observation_normaliser_in_the_graph(tmp_path):
    import torch

    from rocketland.agents.config import PPOConfig
    from rocketland.agents.ppo import PPOAgent

    agent = PPOAgent(24, 3, PPOConfig())
    norm = agent.actor.obs_norm
    with torch.no_grad():  # statistics far from (0, 1), so a graph without them would differ
        norm.mean.copy_(torch.linspace(-2, 2, 24))
        norm.var.copy_(torch.linspace(0.1, 3, 24))
    path = save_policy(agent, tmp_path, env_id="rocketland/RocketLanding-v0", env_kwargs={},
                       action_low=-np.ones(3), action_high=np.ones(3))
    result = export_onnx(path, tmp_path / "ppo.onnx")
    policy, model = load_policy(path), OnnxPolicy(result["model"])
    obs = recorded_observations(policy, 1_000)
    assert result["max_abs_diff"] <= 1e-5 and np.abs(model(obs) - policy(obs)).max() <= 1e-5
