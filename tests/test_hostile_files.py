"""Writes that cannot half-happen or clobber, and policy files that are data (issue 17)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rocketland import evaluation
from rocketland.agents import load_policy
from rocketland.cli import main
from rocketland.config import config_from_dict
from rocketland.runs import MetricsLog, load_checkpoint
from rocketland.training import Trainer, export_policy

POLICIES = Path(evaluation.__file__).parent / "policies"


class Falling:
    """A controller that holds full thrust (cheap: one case ends in well under 400 steps)."""

    name = "falling"
    env_kwargs: dict = {}
    source = "tests"

    def reset(self, info):
        pass

    def act(self, obs, info):
        return np.array([1.0, 0.0, 0.0])


def small_config(total_steps=800, **run):
    """Pendulum, tiny networks; eval_every = 300 does not divide total_steps."""
    values = {"env_id": "Pendulum-v1", "total_steps": total_steps, "num_envs": 1, "eval_every": 300,
              "eval_episodes": 2, "checkpoint_every": 400, "log_every": 100, "num_threads": 1,
              "device": "cpu", "seed": 3}
    values.update(run)
    return config_from_dict({"preset": "sb3", "agent": {"hidden_sizes": [16, 16], "learning_starts": 200,
                                                        "batch_size": 32, "buffer_size": 5000},
                             "run": values}, "td3")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("runs") / "done"
    Trainer(small_config(), run_dir, progress=False, tensorboard=False).train()
    return run_dir


@pytest.fixture(scope="module")
def half_run(tmp_path_factory):
    """A run killed after its checkpoint at step 400 (of 800)."""
    run_dir = tmp_path_factory.mktemp("runs") / "half"
    Trainer(small_config(), run_dir, progress=False, tensorboard=False).train(_stop_after=500)
    return run_dir


def copy(run_dir, tmp_path, name="run"):
    target = tmp_path / name
    shutil.copytree(run_dir, target)
    return target


def eval_rows(run_dir):
    lines = (run_dir / "metrics.csv").read_text().splitlines()[1:]
    return [tuple(line.split(",")[:2]) for line in lines if ",eval/" in line]


# ---- item 2: metrics.csv, kills, stale temporaries -------------------------------------------
def test_resume_never_pads_metrics_csv_with_nul_bytes(half_run, tmp_path, capsys):
    run_dir = copy(half_run, tmp_path)
    csv_path = run_dir / "metrics.csv"
    offset = load_checkpoint(run_dir).state["csv_offset"]
    csv_path.write_bytes(csv_path.read_bytes()[: offset // 2])  # lost outside the run
    Trainer.resume(run_dir, progress=False, tensorboard=False).train()
    data = csv_path.read_bytes()
    assert b"\x00" not in data
    assert all(len(line.split(b",")) == 3 for line in data.splitlines())
    assert "warning" in capsys.readouterr().err


def test_the_csv_offset_is_fsynced_with_each_checkpoint(tmp_path, monkeypatch):
    log = MetricsLog(tmp_path, None, 0, tensorboard=False)
    synced = []
    monkeypatch.setattr(os, "fsync", lambda fd: synced.append(fd))
    log.log(1, "x", 1.0)
    assert log.offset() == (tmp_path / "metrics.csv").stat().st_size
    assert synced == [log.fh.fileno()]
    log.close()


def test_export_refuses_a_damaged_log_before_writing_anything(finished_run, tmp_path):
    run_dir = copy(finished_run, tmp_path)
    csv_path = run_dir / "metrics.csv"
    data = csv_path.read_bytes()
    csv_path.write_bytes(data[:100] + b"\x00" * (len(data) - 100))
    out = tmp_path / "out" / "p.json"
    with pytest.raises(ValueError, match="NUL bytes"):
        export_policy(run_dir, out)
    assert not out.exists() and not out.with_suffix(".safetensors").exists()


def test_a_kill_between_the_final_checkpoint_and_policy_json_leaves_one_row_per_evaluation(
        finished_run, tmp_path):
    run_dir = copy(finished_run, tmp_path)
    before = eval_rows(run_dir)
    assert len(before) == len(set(before))
    (run_dir / "policy.json").unlink()  # killed before it was written
    Trainer.resume(run_dir, progress=False, tensorboard=False).train()
    assert eval_rows(run_dir) == before
    meta = json.loads((run_dir / "policy.json").read_text())
    original = json.loads((finished_run / "policy.json").read_text())
    assert meta["training"]["last_eval"] == original["training"]["last_eval"]


def test_resume_removes_stale_temporary_files(half_run, tmp_path):
    run_dir = copy(half_run, tmp_path)
    stale = [run_dir / ".metrics.csv.x1.tmp", run_dir / "checkpoints" / ".latest.json.x2.tmp",
             next((run_dir / "checkpoints").glob("step_*")) / ".replay.npz.x3.tmp"]
    for p in stale:
        p.write_text("half")
    Trainer.resume(run_dir, progress=False, tensorboard=False, total_steps=400)
    assert not any(p.exists() for p in stale)


def test_latest_json_may_not_point_outside_checkpoints(half_run, tmp_path):
    run_dir = copy(half_run, tmp_path)
    pointer_path = run_dir / "checkpoints" / "latest.json"
    pointer = json.loads(pointer_path.read_text())
    shutil.move(run_dir / "checkpoints" / pointer["directory"], tmp_path / "other")
    pointer["directory"] = "../../other"
    pointer_path.write_text(json.dumps(pointer))
    with pytest.raises(ValueError, match="step_<N> folder"):
        load_checkpoint(run_dir)
    assert main(["train", "--run-dir", str(run_dir), "--resume", "--no-progress"]) == 2


def test_resume_refuses_fewer_total_steps_than_done(half_run, tmp_path, capsys):
    run_dir = copy(half_run, tmp_path)
    assert main(["train", "--run-dir", str(run_dir), "--resume", "--total-steps", "200",
                 "--no-progress"]) == 2
    assert "below the checkpoint's 400 env steps" in capsys.readouterr().err


def test_resume_refuses_the_checkpoints_of_another_configuration(half_run, tmp_path, capsys):
    run_dir = copy(half_run, tmp_path)
    config = json.loads((run_dir / "config.json").read_text())
    config["run"]["seed"] = 99  # the folder's own run had another configuration
    (run_dir / "config.json").write_text(json.dumps(config))
    assert main(["train", "--run-dir", str(run_dir), "--resume", "--no-progress"]) == 2
    assert "another configuration" in capsys.readouterr().err


def test_resume_accepts_a_config_json_written_before_a_setting_existed(half_run, tmp_path):
    """A run started by an earlier version has no entry for a setting added since; its
    default is what the run used, so the resume compares the two with defaults filled in."""
    run_dir = copy(half_run, tmp_path)
    config = json.loads((run_dir / "config.json").read_text())
    del config["agent"]["exploration_noise_max"]
    (run_dir / "config.json").write_text(json.dumps(config))
    assert main(["train", "--run-dir", str(run_dir), "--resume", "--no-progress"]) == 0


@pytest.mark.parametrize("leftover", ["policy.json", "checkpoints/step_000000000400/state.json"])
def test_a_new_run_never_overwrites_or_adopts_an_earlier_runs_files(tmp_path, capsys, leftover):
    run_dir = tmp_path / "run"
    (run_dir / leftover).parent.mkdir(parents=True, exist_ok=True)
    (run_dir / leftover).write_text('{"mine": true}')
    config = tmp_path / "c.toml"
    config.write_text('[run]\nenv_id = "Pendulum-v1"\ntotal_steps = 10\n')
    argv = ["train", "--algo", "td3", "--config", str(config), "--run-dir", str(run_dir), "--no-progress"]
    assert main(argv) == 2
    assert "pass --force" in capsys.readouterr().err
    assert (run_dir / leftover).read_text() == '{"mine": true}'


def test_train_gives_clear_errors_for_a_file_as_run_dir_and_a_list_as_policy(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert main(["train", "--algo", "td3", "--run-dir", str(a_file), "--total-steps", "10",
                 "--env", "Pendulum-v1", "--no-progress"]) == 2
    assert "not a directory" in capsys.readouterr().err
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2, 3]")
    assert main(["train", "--algo", "td3", "--run-dir", str(tmp_path / "r"), "--total-steps", "10",
                 "--env", "Pendulum-v1", "--init-policy", str(listed), "--no-progress"]) == 2
    assert "must hold a JSON object" in capsys.readouterr().err


# ---- item 3: evaluate's output folder ----------------------------------------------------------
def _no_flying(monkeypatch):
    def fly(*_a, **_k):
        raise AssertionError("flew cases before checking --out")
    monkeypatch.setattr(evaluation, "evaluate", fly)


EVAL = ["evaluate", "--controller", "td3-dagger", "--episodes", "1", "--workers", "1", "--no-figures", "--quiet"]


def test_evaluate_checks_out_before_flying(tmp_path, monkeypatch, capsys):
    _no_flying(monkeypatch)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out in (a_file, a_file / "sub"):
        assert main([*EVAL, "--out", str(out)]) == 2
        assert "--out" in capsys.readouterr().err
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert main([*EVAL, "--out", str(mine), "--force"]) == 2  # not a results folder: never replaced
    assert "not an evaluation's results" in capsys.readouterr().err
    assert main([*EVAL[:3], "--episodes", str(10**8), "--out", str(tmp_path / "new")]) == 2
    assert "--episodes must be in [1, 10000]" in capsys.readouterr().err


def test_results_are_written_as_one_set_and_replace_old_figures_only_with_force(tmp_path, capsys):
    out = tmp_path / "results"
    out.mkdir()
    (out / "results.json").write_text("{}")
    (out / "fig9_old.png").write_bytes(b"old")
    assert main([*EVAL, "--out", str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert main([*EVAL, "--out", str(out), "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["results.csv", "results.json", "trajectories.npz"]
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_failure_while_writing_keeps_the_old_set(tmp_path):
    cases = evaluation.evaluation_cases(1, seed=7)
    result = evaluation.evaluate([Falling()], cases, seed=7, progress=False, optimal=[4000.0])
    out = tmp_path / "results"
    evaluation.write_result_set(result, out)
    old = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken_figures(folder):
        (folder / "fig4_trajectories.png").write_bytes(b"half")
        raise KeyboardInterrupt  # a kill mid-way

    with pytest.raises(KeyboardInterrupt):
        evaluation.write_result_set(result, out, broken_figures, force=True)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == old
    assert not list(tmp_path.glob(".*.tmp"))


# ---- item 4: shipped names and files --------------------------------------------------------------
def test_a_shipped_name_never_labels_a_file_of_another_algorithm(tmp_path, monkeypatch):
    for suffix in ("json", "safetensors"):
        shutil.copy(POLICIES / f"td3-dagger.{suffix}", tmp_path / f"sd3-dagger.{suffix}")
    meta = json.loads((tmp_path / "sd3-dagger.json").read_text())
    meta["weights"] = "sd3-dagger.safetensors"
    (tmp_path / "sd3-dagger.json").write_text(json.dumps(meta))
    monkeypatch.setattr(evaluation, "shipped_policy_path", lambda name: tmp_path / f"{name}.json")
    with pytest.raises(ValueError, match="holds a td3 policy"):
        evaluation.make_controller("sd3-dagger")


def test_export_never_overwrites_without_force(finished_run, tmp_path, capsys):
    out = tmp_path / "p.json"
    out.write_text('{"mine": true}')
    assert main(["export-policy", "--run-dir", str(finished_run), "--out", str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert out.read_text() == '{"mine": true}'


# ---- item 5: policy files are data ------------------------------------------------------------------
def policy_copy(tmp_path, change=None, name="p"):
    folder = tmp_path / name
    folder.mkdir(exist_ok=True)
    shutil.copy(POLICIES / "td3-dagger.safetensors", folder / "p.safetensors")
    meta = json.loads((POLICIES / "td3-dagger.json").read_text())
    meta["weights"] = "p.safetensors"
    if change:
        change(meta, folder)
    (folder / "p.json").write_text(json.dumps(meta))
    return folder / "p.json"


def test_shipped_policies_keep_only_their_observation_mode():
    for name in evaluation.available_shipped_controllers():
        if name == "gfold":
            continue
        c = evaluation.make_controller(name)
        file_kwargs = json.loads(evaluation.shipped_policy_path(name).read_text())["env_kwargs"]
        kept = {"observation": file_kwargs["observation"]}
        if kept["observation"] == "field":  # and the field's shape, which that observation reads
            kept["reward"] = {k: v for k, v in file_kwargs["reward"].items() if k in evaluation.FIELD_SHAPE_KEYS}
        assert c.env_kwargs == kept and not c.policy_env
        assert set(c.env_kwargs.get("reward", {})) <= set(evaluation.FIELD_SHAPE_KEYS)


@pytest.mark.parametrize("env_kwargs, difference", [
    ({"drag": False}, "forces.drag = False (evaluation: True)"),
    ({"vehicle": {"thrust_max": 3e6}}, "vehicle.thrust_max = 3000000.0 (evaluation: 750000.0)"),
    ({"dt": 1.0}, "dt = 1.0 (evaluation: 0.1)"),
    ({"success": {"zone_half_width": 1000.0}}, "success.zone_half_width = 1000.0"),
])
def test_a_policy_cannot_choose_the_physics_it_is_scored_on(tmp_path, env_kwargs, difference):
    path = policy_copy(tmp_path, lambda m, _f: m["env_kwargs"].update(env_kwargs))
    with pytest.raises(ValueError, match="differ from the evaluation env") as info:
        evaluation.load_policy_controller(path)
    assert difference in str(info.value)
    own = evaluation.load_policy_controller(path, policy_env=True)
    assert own.policy_env and own.name == "td3-dagger+policy-env"
    assert difference in "; ".join(own.env_differences)


def test_policy_env_is_named_in_every_table(tmp_path):
    path = policy_copy(tmp_path, lambda m, _f: m["env_kwargs"].update({"drag": False}))
    own = evaluation.load_policy_controller(path, policy_env=True)
    scripted = Falling()
    scripted.name = own.name
    scripted.policy_env, scripted.env_differences = True, own.env_differences
    result = evaluation.evaluate([scripted], evaluation.evaluation_cases(1, seed=7), seed=7,
                                 progress=False, optimal=[4000.0])
    table = evaluation.format_table(result)
    assert "td3-dagger+policy-env" in table and "NOTE: td3-dagger+policy-env flew its policy file's own env" in table
    assert result.controllers["td3-dagger+policy-env"]["policy_env"] is True


def _fifo(meta, folder):
    os.mkfifo(folder / "fifo.safetensors")
    meta["weights"] = "fifo.safetensors"


def _outside(meta, folder):
    shutil.copy(POLICIES / "td3-dagger.safetensors", folder.parent / "w.safetensors")
    meta["weights"] = "../w.safetensors"


def _link(meta, folder):
    (folder / "link.safetensors").symlink_to(POLICIES / "td3-dagger.safetensors")
    meta["weights"] = "link.safetensors"


@pytest.mark.parametrize("change, message", [
    (lambda m, _f: m.update(weights="/etc/passwd"), "outside the policy's folder"),
    (_outside, "outside the policy's folder"),
    (_link, "outside the policy's folder"),
    (_fifo, "not a regular file"),
    (lambda m, _f: m.update(weights=7), "'weights' must name a file"),
    (lambda m, _f: m.update(action_low=[float("nan"), -1.0, -1.0]), "action_low must be 3 finite"),
    (lambda m, _f: m.update(algo="foo"), "algo must be one of"),
])
def test_the_weights_path_and_interface_are_checked_before_anything_is_opened(tmp_path, change, message):
    path = policy_copy(tmp_path, change)
    # a FIFO used to hang the load inside native code that holds the GIL (no signal or thread
    # reaches it): should it ever block again, a writer process opens the FIFO after 10 s,
    # the read ends, and the test fails instead of hanging
    fifo = path.parent / "fifo.safetensors"
    release = (subprocess.Popen(["sh", "-c", 'sleep 10; : > "$0"', str(fifo)])
               if fifo.exists() else None)
    try:
        with pytest.raises(ValueError, match=message):
            load_policy(path)
    finally:
        if release is not None:
            release.kill()
            release.wait()


def test_training_only_env_kwargs_are_ignored_and_observation_is_checked(tmp_path):
    path = policy_copy(tmp_path, lambda m, _f: m["env_kwargs"].update(
        {"failure": {"max_flight_time": 5.0}, "initial": {"low_start_fraction": 1.0}, "max_episode_steps": 50}))
    assert evaluation.load_policy_controller(path).env_kwargs == {"observation": "extended"}
    paper = policy_copy(tmp_path, lambda m, _f: m["env_kwargs"].update({"observation": "paper"}), "q")
    with pytest.raises(ValueError, match="obs_dim 24 does not match the 'paper' observation"):
        evaluation.load_policy_controller(paper)
    assert np.all(np.isfinite(evaluation.load_policy_controller(path).act(np.zeros(24, np.float32), {})))
