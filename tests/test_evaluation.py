"""The evaluation: deterministic, schema-valid results, clear errors, figures produced."""

from __future__ import annotations

import json
from importlib import resources

import jsonschema
import numpy as np
import pytest

from rocketland import evaluation
from rocketland.cli import main


class ScriptedController:
    """Full thrust until 400 m, then a proportional vertical-speed law: lands some, misses some."""

    name = "scripted"
    env_kwargs: dict = {}
    source = "tests"

    def reset(self, info):
        pass

    def act(self, obs, info):
        y, vy = info["state"]["position"][1], info["state"]["velocity"][1]
        target = -max(2.0, 0.12 * y)
        return np.array([np.clip(0.5 * (target - vy), -1, 1) if y < 400 else 1.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def tiny_result():
    cases = evaluation.evaluation_cases(3, seed=7)
    return evaluation.evaluate([ScriptedController()], cases, seed=7, progress=False,
                               optimal=[4000.0, np.nan, 4100.0])


def test_cases_are_deterministic_and_within_table_2():
    a, b = evaluation.evaluation_cases(20, seed=3), evaluation.evaluation_cases(20, seed=3)
    assert a == b
    assert a != evaluation.evaluation_cases(20, seed=4)
    for c in a:
        assert -500 <= c["position"][0] <= 500 and c["position"][1] == 2500
        assert -95 <= c["euler_deg"][0] <= -85 and c["velocity"][1] == -230


def test_evaluation_is_deterministic_for_a_seed(tiny_result):
    again = evaluation.evaluate([ScriptedController()], evaluation.evaluation_cases(3, seed=7), seed=7,
                                progress=False, optimal=[4000.0, np.nan, 4100.0])
    assert json.dumps(evaluation.to_jsonable_result(again)) == json.dumps(evaluation.to_jsonable_result(tiny_result))


def test_results_json_validates_against_its_schema(tiny_result, tmp_path):
    paths = evaluation.write_results(tiny_result, tmp_path)
    data = json.loads(paths["json"].read_text())
    schema = json.loads((resources.files("rocketland") / "results.schema.json").read_text())
    jsonschema.validate(data, schema)
    episode = data["controllers"]["scripted"]["episodes"][1]
    assert episode["optimal_propellant_kg"] is None and episode["propellant_ratio"] is None
    bad = json.loads(paths["json"].read_text())
    del bad["controllers"]["scripted"]["episodes"][0]["landing_point"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)
    rows = paths["csv"].read_text().strip().splitlines()
    assert len(rows) == 1 + 3
    with np.load(paths["npz"], allow_pickle=False) as npz:
        assert npz["scripted.offsets"][-1] == len(npz["scripted.time"])


def test_summary_matches_records(tiny_result):
    entry = tiny_result.controllers["scripted"]
    recs = entry["episodes"]
    s = entry["summary"]
    assert s["success_rate"] == np.mean([r["success"] for r in recs])
    np.testing.assert_allclose(s["landing_point_mean"], np.mean([r["landing_point"] for r in recs], axis=0))
    assert recs[0]["propellant_ratio"] == pytest.approx(recs[0]["propellant_kg"] / 4000.0)


def test_figures_are_produced(tiny_result, tmp_path):
    from rocketland import plots

    log = tmp_path / "progress.csv"
    log.write_text("episode,episodic_return\n" + "\n".join(f"{i},{i * 0.5}" for i in range(100)))
    paths = plots.write_figures(tiny_result, tmp_path, {"sd3": [log]}, case=1)
    names = {p.name for p in paths}
    assert {"fig3_training_curves.png", "fig4_trajectories.png", "fig5_landing_points.png",
            "fig6_velocities.png", "fig7_euler_angles.png", "fig8_controls.png"} <= names
    for p in paths:
        assert p.stat().st_size > 5_000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_every_figure_names_the_cpu_that_drew_it():
    from rocketland import plots
    from rocketland.io import cpu_description

    fig, _ = plots._figure(1, 1)
    plots._stamp(fig)
    assert [t.get_text() for t in fig.texts] == [f"drawn on {cpu_description()}"]
    assert cpu_description().endswith(" cores") and len(cpu_description()) > len(" cores") + 3


def test_unknown_controller_and_bad_policy_give_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown controller 'sd4'"):
        evaluation.make_controller("sd4")
    assert main(["evaluate", "--controller", "sd4", "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert "unknown controller" in capsys.readouterr().err
    bad = tmp_path / "policy.json"
    bad.write_text("{not json")
    assert main(["evaluate", "--policy", str(bad), "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    assert main(["evaluate", "--policy", str(tmp_path / "missing.json"), "--episodes", "1",
                 "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_trained_policy_file_goes_through_evaluate(tmp_path, capsys):
    """train (tiny) -> policy.json -> `rocketland evaluate --policy`: the whole chain."""
    config = tmp_path / "cfg.toml"
    config.write_text('preset = "sb3"\n[agent]\nhidden_sizes = [16, 16]\nlearning_starts = 100\n'
                      '[run]\nnum_envs = 4\neval_episodes = 1\neval_every = 0\ncheckpoint_every = 0\n'
                      'num_threads = 1\n[env_kwargs]\nobservation = "paper"\nreward = { success = 5.0 }\n')
    run_dir = tmp_path / "run"
    assert main(["train", "--algo", "td3", "--config", str(config), "--run-dir", str(run_dir),
                 "--total-steps", "200", "--no-progress"]) == 0
    out = tmp_path / "eval"
    assert main(["evaluate", "--policy", str(run_dir), "--episodes", "2", "--out", str(out),
                 "--no-figures", "--quiet"]) == 0
    data = json.loads((out / "results.json").read_text())
    entry = data["controllers"]["td3"]
    assert entry["env_kwargs"] == {"observation": "paper"}  # scoring kwargs dropped
    assert len(entry["episodes"]) == 2
    assert "td3" in capsys.readouterr().out


def test_fig3_reads_the_dagger_rounds_beside_a_training_log(tmp_path):
    """Fig. 3's imitation panel: the learner's rounds come from the policy file next to the
    log (teacher round left out); a log without one gives None and the one-panel figure."""
    from rocketland.plots import imitation_rounds, imitation_validation, plot_training_curves

    log = tmp_path / "sd3_progress.csv"
    log.write_text("episode,global_step,episodic_return,episodic_length,success_rate\n"
                   + "".join(f"{i},{10 * i},{i * 1.5},10,0.5\n" for i in range(1, 61)))
    assert imitation_rounds(log) is None
    rounds = [{"round": 0, "flown_by": "teacher", "success_rate": 0.9},
              {"round": 1, "flown_by": "learner", "success_rate": 0.25},
              {"round": 2, "flown_by": "learner", "success_rate": 0.75}]
    (tmp_path / "sd3.json").write_text(json.dumps({"training": {"imitation": {"rounds": rounds}}}))
    np.testing.assert_allclose(imitation_rounds(log), [25.0, 75.0])
    (tmp_path / "sd3.json").write_text("{not json")
    assert imitation_rounds(log) is None  # a broken file costs the panel, not the figure
    one = plot_training_curves({"sd3": [log]}, tmp_path / "one.png")
    (tmp_path / "sd3.json").write_text(json.dumps({"training": {"imitation": {"rounds": rounds}}}))
    two = plot_training_curves({"sd3": [log]}, tmp_path / "two.png")
    assert imitation_validation(log) is None  # a run without select_episodes
    for r, v in zip(rounds, (0.1, 0.5, 0.8), strict=True):
        r["validation_success_rate"] = v
    (tmp_path / "sd3.json").write_text(json.dumps({"training": {"imitation": {"rounds": rounds}}}))
    np.testing.assert_allclose(imitation_validation(log), [10.0, 50.0, 80.0])  # refits 0-2
    three = plot_training_curves({"sd3": [log]}, tmp_path / "three.png")
    for out in (one, two, three):
        assert out is not None and out.stat().st_size > 0
    assert (tmp_path / "two.png").stat().st_size > (tmp_path / "one.png").stat().st_size
    assert (tmp_path / "three.png").stat().st_size > (tmp_path / "two.png").stat().st_size


def _same_results(a, b) -> None:
    assert json.dumps(evaluation.to_jsonable_result(a)) == json.dumps(evaluation.to_jsonable_result(b))
    for name in a.trajectories:
        for x, y in zip(a.trajectories[name], b.trajectories[name], strict=True):
            for key in x:
                np.testing.assert_array_equal(x[key], y[key])


def test_batched_policy_evaluation_equals_the_sequential_path():
    """All cases in one vector env with one batched forward per step: every record and
    trajectory equals flying the cases one by one through the single env (both SD3 rules)."""
    cases = evaluation.evaluation_cases(4, seed=5)
    higher = evaluation.make_controller("sd3-dagger")
    higher.name = "sd3_higher_critic"
    higher.policy.action_selection = "higher_critic"
    controllers = [evaluation.make_controller("sd3-dagger"), higher, evaluation.make_controller("ddpg-dagger")]
    optimal = [4000.0, 4100.0, np.nan, 4200.0]
    batched = evaluation.evaluate(controllers, cases, seed=5, progress=False, optimal=optimal)
    sequential = evaluation.evaluate(controllers, cases, seed=5, progress=False, optimal=optimal, batched=False)
    _same_results(batched, sequential)


def test_a_policy_of_another_kind_is_called_one_row_at_a_time():
    calls = []

    def policy(obs):
        calls.append(len(obs))
        return np.tanh(obs[:, :3]).astype(np.float32)

    controller = evaluation.PolicyController(name="plain", policy=policy)
    obs = np.random.default_rng(0).normal(size=(5, 24)).astype(np.float32)
    np.testing.assert_array_equal(controller.act_batch(obs), policy(obs))
    np.testing.assert_array_equal(controller.act(obs[2], {}), policy(obs[2:3])[0])
    assert isinstance(controller._invariant, evaluation.RowByRowPolicy)
    assert set(calls) == {1, 5}


def test_guidance_cases_in_a_process_pool_equal_the_sequential_path():
    cases = evaluation.evaluation_cases(2, seed=0)
    pooled = evaluation.evaluate(["gfold"], cases, progress=False, workers=2)
    sequential = evaluation.evaluate(["gfold"], cases, progress=False, batched=False)
    _same_results(pooled, sequential)
    assert pooled.optimal == sequential.optimal


def test_shipped_names_say_how_each_policy_was_made():
    """A shipped policy is called ``-dagger`` exactly when its training record names a
    teacher, an initial policy or an imitation phase; a learned-alone name carries none.
    The same file passed with --policy gets the same label."""
    for name in evaluation.SHIPPED_POLICIES:
        path = evaluation.shipped_policy_path(name)
        training = json.loads(path.read_text())["training"]
        taught = bool(training.get("imitation")) or bool(training["config"].get("run", {}).get("init_policy")) \
            or bool(training["config"].get("imitation", {}).get("teacher"))
        assert name.endswith(evaluation.IMITATION_MARK) == taught, name
        assert evaluation.load_policy_controller(path).name == name


def test_a_field_policy_is_evaluated_with_the_field_it_was_trained_on(tmp_path):
    """The "field" observation reads the tracking field whose shape the training reward sets:
    the evaluation env must show the policy the same numbers as its training env did, and
    still score with the paper's reward."""
    import shutil

    from rocketland.envs import LandingConfig, LandingTask

    source = evaluation.shipped_policy_path("ppo")
    meta = json.loads(source.read_text())
    reward = dict(meta["env_kwargs"]["reward"])
    reward.update(tracking_horizontal_ratio=0.35, tracking_horizontal_cap=0.4, attitude_target_max_tilt_deg=30.0)
    meta["env_kwargs"]["reward"] = reward
    shutil.copy(source.with_suffix(".safetensors"), tmp_path / "p.safetensors")
    meta["weights"] = "p.safetensors"
    (tmp_path / "p.json").write_text(json.dumps(meta))
    controller = evaluation.load_policy_controller(tmp_path / "p.json")

    trained = LandingTask(LandingConfig.from_kwargs(**meta["env_kwargs"]))
    judged = LandingTask(LandingConfig.from_kwargs(**controller.env_kwargs))
    paper = LandingTask(LandingConfig(observation="field"))
    states = paper.sample_initial_state(np.random.default_rng(3))[None, :]
    states[:, 0] += 150.0  # a sideways offset: the field's cap and tilt limit matter
    prev = np.zeros((1, 3))
    np.testing.assert_array_equal(judged.observe(states, prev), trained.observe(states, prev))
    assert not np.array_equal(paper.observe_field_errors(states), trained.observe_field_errors(states))
    # the score: every reward weight is the paper's
    for key in ("tracking", "tracking_reward", "attitude_tilt", "attitude_rate", "success", "fail", "fuel"):
        assert getattr(judged.config.reward, key) == getattr(paper.config.reward, key)


@pytest.mark.parametrize("command", ["evaluate", "replay"])
def test_help_names_every_controller(capsys, command):
    """The CLI builds its parsers without importing the evaluation (fast --help), so the
    names are written out in the help text; this keeps them in step with CONTROLLERS."""
    from rocketland.evaluation import CONTROLLERS

    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = "".join(capsys.readouterr().out.split())  # argparse may wrap a line at a hyphen
    for name in CONTROLLERS:
        assert name in text, name
