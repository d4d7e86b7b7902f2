"""Sweeps through Ray and the rliable report: planning and validation, the intervals against
rliable itself, and a sweep killed mid-way and rerun against an uninterrupted one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rocketland import report, sweep
from rocketland.cli import main

TINY = """
[agent]
algo = "ppo"
hidden_sizes = [{width}, {width}]
num_steps = 32
num_minibatches = 2
update_epochs = 2
[run]
num_envs = 16
total_steps = {steps}
eval_every = 1024
eval_episodes = 4
checkpoint_every = 1024
device = "cpu"
[env_kwargs]
initial = {{ low_start_fraction = 0.5, low_start_altitude = [10.0, 40.0] }}
"""


TINY_STEPS = {"tiny_a": 2048, "tiny_b": 6144}


def write_recipes(folder: Path) -> list[str]:
    """Two tiny PPO recipes on the rocket env: 16 envs x 32-step rollouts, a checkpoint every
    two rollouts; the second is longer, so a kill can find it between checkpoints."""
    folder.mkdir(parents=True, exist_ok=True)
    a, b = folder / "tiny_a.toml", folder / "tiny_b.toml"
    a.write_text(TINY.format(width=16, steps=TINY_STEPS["tiny_a"]))
    b.write_text(TINY.format(width=8, steps=TINY_STEPS["tiny_b"]))
    return [str(a), str(b)]


# --- planning -------------------------------------------------------------------------------

def test_overrides_are_toml_values_and_a_repeated_key_is_a_grid_axis(tmp_path):
    assert sweep.parse_override("agent.gamma=0.99") == ("agent.gamma", 0.99)
    assert sweep.parse_override("agent.hidden_sizes=[32, 32]") == ("agent.hidden_sizes", [32, 32])
    assert sweep.parse_override("agent.lr_schedule=kl") == ("agent.lr_schedule", "kl")
    assert sweep.parse_override("env_kwargs.initial.low_start_fraction=0.25") == (
        "env_kwargs.initial.low_start_fraction", 0.25)
    recipes = write_recipes(tmp_path)
    runs = sweep.plan_sweep(recipes, [0, 1], ["run.total_steps=1024", "agent.gamma=0.99",
                                              "agent.gamma=0.995"])
    assert len(runs) == 2 * 2 * 2
    assert {r.group for r in runs} == {"tiny_a+agent.gamma=0.99", "tiny_a+agent.gamma=0.995",
                                       "tiny_b+agent.gamma=0.99", "tiny_b+agent.gamma=0.995"}
    first = runs[0]
    assert first.name == "tiny_a+agent.gamma=0.99/seed0" and first.run_dir == f"runs/{first.name}"
    assert first.config["agent"]["gamma"] == 0.99 and first.total_steps == 1024
    assert first.config["run"]["seed"] == 0 and runs[1].config["run"]["seed"] == 1
    # a recipe that leaves num_threads at 0 gets the run's cores (a load-independent count)
    assert first.config["run"]["num_threads"] == 1
    assert len({sweep.config_digest(r.config) for r in runs}) == len(runs)


@pytest.mark.parametrize("overrides, seeds, message", [
    (["agent.gamma=1.5"], [0], "agent.gamma = 1.5 is out of range; must be in [0.0, 1.0]"),
    (["agent.nope=1"], [0], "agent.nope: unknown key"),
    (["run.total_steps=0"], [0], "run.total_steps = 0 is out of range"),
    (["agent.lr_schedule=fast"], [0], "agent.lr_schedule = 'fast' is not allowed"),
    ([], [-1], "run.seed = -1 is out of range; must be in [0, 2147483647]"),
    ([], [0, 0], "--seeds: 0 given more than once"),
    (["run.seed=3"], [0], "--seeds"),
    (["gamma=0.9"], [0], "SECTION.FIELD"),
    (["agent.gamma"], [0], "expected key=value"),
])
def test_bad_sweep_input_names_the_field_and_the_allowed_range(tmp_path, overrides, seeds, message):
    recipes = write_recipes(tmp_path)
    with pytest.raises(ValueError) as info:
        sweep.plan_sweep(recipes[:1], seeds, overrides)
    assert message in str(info.value)


def test_out_is_never_overwritten_without_force(tmp_path, capsys):
    recipes = write_recipes(tmp_path / "r")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main(["sweep", "--config", recipes[0], "--seeds", "0", "--out", str(other)]) == 2
    assert "not a sweep" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "mine"
    # a sweep folder planned with other runs or another configuration
    out = tmp_path / "sw"
    runs = sweep.plan_sweep(recipes, [0], [])
    out.mkdir()
    sweep.Manifest(out, runs, {}).write()
    sweep.check_out_dir(out, runs, force=False)  # its own plan: accepted
    with pytest.raises(ValueError, match="other runs"):
        sweep.check_out_dir(out, sweep.plan_sweep(recipes[:1], [0], []), force=False)
    with pytest.raises(ValueError, match="another configuration"):
        sweep.check_out_dir(out, sweep.plan_sweep(recipes, [0], ["agent.gamma=0.9"]), force=False)
    sweep.check_out_dir(out, sweep.plan_sweep(recipes, [0], ["agent.gamma=0.9"]), force=True)


def test_missing_extra_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if not installed
    with pytest.raises(sweep.MissingExtra, match=r"pip install 'rocketland\[sweep\]'"):
        sweep.init_ray(None, 1)
    monkeypatch.setitem(sys.modules, "rliable", None)
    monkeypatch.setitem(sys.modules, "rliable.library", None)
    with pytest.raises(sweep.MissingExtra, match="rocketland report needs rliable"):
        report.interval_estimates({"a": np.ones((3, 1))}, reps=100, seed=0)


# --- statistics -----------------------------------------------------------------------------

def test_intervals_equal_rliable_called_directly_on_fixed_scores():
    from rliable import library as rly
    from rliable import metrics
    from scipy import stats

    rng = np.random.default_rng(12)
    scores = {"a": rng.uniform(0.6, 1.0, (7, 1)), "b": rng.uniform(0.0, 0.5, (5, 1)),
              "c": np.array([[0.2], [0.9], [0.4], [0.7]])}
    ours = report.interval_estimates(scores, reps=1000, seed=5)
    for group, values in scores.items():
        np.random.seed(5)  # noqa: NPY002 - rliable draws from the global generator
        point, ci = rly.get_interval_estimates(
            {group: values}, lambda x: np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)]),
            reps=1000, confidence_interval_size=0.95)
        assert ours[group]["mean"] == point[group][0] and ours[group]["iqm"] == point[group][1]
        assert ours[group]["mean_ci"] == [ci[group][0, 0], ci[group][1, 0]]
        assert ours[group]["iqm_ci"] == [ci[group][0, 1], ci[group][1, 1]]
        # and the point estimates against a computation without rliable
        assert ours[group]["mean"] == pytest.approx(values.mean())
        assert ours[group]["iqm"] == pytest.approx(stats.trim_mean(values.ravel(), 0.25))
        lo, hi = ours[group]["iqm_ci"]
        assert lo <= ours[group]["iqm"] <= hi and lo < hi
    # seeded: the same seed again gives the same file, another seed other intervals
    assert report.interval_estimates(scores, reps=1000, seed=5) == ours
    assert report.interval_estimates(scores, reps=1000, seed=6)["a"]["iqm_ci"] != ours["a"]["iqm_ci"]
    # a group's interval does not depend on the other groups
    assert report.interval_estimates({"c": scores["c"]}, reps=1000, seed=5)["c"] == ours["c"]
    # an ordering only where intervals separate: a above b; c overlaps both
    assert report.separated_orderings(ours, higher_is_better=True) == [["a", "b"]]
    assert report.separated_orderings(ours, higher_is_better=False) == [["b", "a"]]


def test_runs_listed_by_hand_are_grouped_by_configuration(tmp_path):
    def run(path, seed, gamma):
        path.mkdir(parents=True)
        cfg = {"agent": {"algo": "ppo", "gamma": gamma}, "run": {"seed": seed}, "env_kwargs": {}}
        (path / "config.json").write_text(json.dumps(cfg))
        (path / "policy.json").write_text("{}")
        return path

    dirs = [run(tmp_path / "x" / "s0", 0, 0.99), run(tmp_path / "x" / "s1", 1, 0.99),
            run(tmp_path / "y" / "s0", 0, 0.9)]
    runs = report.listed_runs(dirs)
    assert [(r.group, r.seed) for r in runs] == [("x", 0), ("x", 1), ("y", 0)]
    with pytest.raises(ValueError, match="listed twice"):
        report.listed_runs([dirs[0], dirs[0]])
    (tmp_path / "z").mkdir()
    with pytest.raises(ValueError, match="no policy.json"):
        report.listed_runs([tmp_path / "z"])


def test_policy_files_are_grouped_by_the_algorithm_that_trained_them(tmp_path):
    def policy(name, algo, seed, imitation=False, curve=False):
        training = {"algo": algo, "seed": seed, **({"imitation": {"teacher": "guidance"}} if imitation else {})}
        f = tmp_path / f"{name}.json"
        f.write_text(json.dumps({"training": training}))
        if curve:
            (tmp_path / f"{name}_curve.csv").write_text("kind,env_steps,episodes,value\n")
        return f

    files = [policy("td3", "td3", 0, curve=True), policy("td3_seed1", "td3", 1),
             policy("clone", "td3", 0, imitation=True), policy("ppo", "ppo", 2)]
    runs = report.policy_runs(files)
    assert [(r.group, r.seed, r.name) for r in runs] == [
        ("td3", 0, "td3/seed0"), ("td3", 1, "td3/seed1"), ("td3-dagger", 0, "td3-dagger/seed0"),
        ("ppo", 2, "ppo/seed2")]
    assert runs[0].policy_file == files[0] and runs[0].metrics_csv is None
    assert runs[0].curve_csv == tmp_path / "td3_curve.csv" and runs[1].curve_csv is None
    with pytest.raises(ValueError, match="td3.json and .*again.json are both td3 seed 0"):
        report.policy_runs([files[0], policy("again", "td3", 0)])
    with pytest.raises(ValueError, match="listed twice"):
        report.policy_runs([files[0], files[0]])
    (tmp_path / "bare.json").write_text("{}")
    with pytest.raises(ValueError, match="bare.json holds no training record"):
        report.policy_runs([tmp_path / "bare.json"])
    with pytest.raises(ValueError, match="not a policy file"):
        report.policy_runs([tmp_path / "td3_curve.csv"])


# --- the sweep, killed and rerun --------------------------------------------------------------

def _descendants(pid: int) -> list[int]:
    """Every process under ``pid`` (children first found through /proc's parent links)."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, frontier = [], [pid]
    while frontier:
        children = [p for p, parent in parents.items() if parent in frontier]
        found += children
        frontier = children
    return found


def _state(out: Path) -> dict[str, str]:
    return {d.parent.name + "/" + d.name: sweep.run_state(d)[0] for d in sorted((out / "runs").glob("*/seed*"))}


def _far_from_its_end(out: Path) -> bool:
    """Whether a run is between checkpoints with two or more checkpoints still to go: it
    cannot finish in the moment between seeing that and the kill (a run one checkpoint from
    its end can, and then no run is left between checkpoints)."""
    for d in (out / "runs").glob("*/seed*"):
        state, step = sweep.run_state(d)
        if state == "checkpoint" and TINY_STEPS[d.parent.name] - step >= 2048:
            return True
    return False


def _sweep_args(recipes: list[str], out: Path) -> list[str]:
    return ["sweep", *sum((["--config", r] for r in recipes), []), "--seeds", "0", "1", "--out", str(out),
            "--no-tensorboard", "--no-progress", "--num-cpus", "2"]


def _report_json(out: Path) -> dict:
    data = json.loads((out / "report" / "report.json").read_text())
    data.pop("source")
    return data


def test_a_killed_sweep_reruns_to_the_report_of_an_uninterrupted_one(tmp_path, monkeypatch, request):
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")
    recipes = write_recipes(tmp_path / "recipes")
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "rocketland", *_sweep_args(recipes, killed)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        # a generous deadline: the loop leaves as soon as the state is there (seconds on a
        # quiet machine), and on a loaded one Ray's start alone can take minutes
        deadline = time.monotonic() + 900
        state: dict[str, str] = {}
        # kill once a run has finished and another is between checkpoints, far from its end
        while time.monotonic() < deadline and proc.poll() is None:
            state = _state(killed)
            if "finished" in state.values() and _far_from_its_end(killed):
                break
            time.sleep(0.05)
        assert proc.poll() is None, f"the sweep ended before it could be killed: {proc.stderr.read()}"
        assert "finished" in state.values() and "checkpoint" in state.values(), \
            f"no run finished with another between checkpoints within the deadline: {state}"
        # the sweep and every process under it (Ray's raylet and workers run in sessions of
        # their own) at once, as a crash of the machine would: a worker left alive a moment
        # longer could finish the run that is between checkpoints
        for pid in [*_descendants(proc.pid), proc.pid]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.wait(30)
    finally:
        try:  # then whatever Ray left of that sweep (its session only)
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.stderr.close()
    manifest = sweep.read_manifest(killed)
    assert {r["status"] for r in manifest["runs"]} <= {"pending", "running", "finished"}
    for lock in (killed / "runs").glob("*/seed*/.sweep.lock"):
        with sweep._locked(lock, 60.0):  # Ray's workers die with their raylet, a moment later
            pass
    state = _state(killed)  # what the kill left on disk
    assert "finished" in state.values() and "checkpoint" in state.values(), state
    finished_before = {name for name, s in state.items() if s == "finished"}
    unfinished = {name for name, s in state.items() if s == "checkpoint"}
    stamps = {n: (killed / "runs" / n / "policy.json").stat().st_mtime_ns for n in finished_before}

    import ray

    monkeypatch.setenv("RAY_worker_niceness", "0")  # as rocketland sweep starts its Ray
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)  # one Ray for both sweeps below
    request.addfinalizer(ray.shutdown)
    assert main(_sweep_args(recipes, killed)) == 0  # the same command again
    after = {r["name"]: r for r in sweep.read_manifest(killed)["runs"]}
    assert all(r["status"] == "finished" for r in after.values())
    for name in finished_before:
        assert after[name]["action"] == "skipped"
        assert (killed / "runs" / name / "policy.json").stat().st_mtime_ns == stamps[name]
    for name in unfinished:
        assert after[name]["action"] == "resumed" and after[name]["resumed_from_step"] > 0

    assert main(_sweep_args(recipes, whole)) == 0
    for out in (killed, whole):
        assert main(["report", "--sweep", str(out), "--episodes", "4", "--reps", "500", "--workers", "1",
                     "--quiet", "--no-figures"]) == 0
    got, expected = _report_json(killed), _report_json(whole)
    assert got == expected
    assert [r["name"] for r in got["runs"]] == ["tiny_a/seed0", "tiny_a/seed1", "tiny_b/seed0", "tiny_b/seed1"]
    assert got["runs"][0]["env_steps"] == 2048 and got["runs"][2]["env_steps"] == 6144
    for name in ("curves/tiny_a__seed0.csv", "curves/tiny_b__seed1.csv", "results.csv"):
        assert (killed / "report" / name).read_bytes() == (whole / "report" / name).read_bytes()
    # a report is never overwritten without --force
    assert main(["report", "--sweep", str(whole), "--episodes", "4", "--quiet"]) == 2
