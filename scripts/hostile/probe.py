"""Hostile-user probe of rocketland: bad inputs through the env, the CLI and crafted files.

Every probe ends in one of: clear (a ValueError/FileNotFoundError or rc 2 with a message),
traceback (any other exception escaping), wrong (accepted, and the result is wrong by the
probe's oracle), hang (past the alarm), ok (an edge input that is valid and handled right).

Run: OMP_NUM_THREADS=1 .venv/bin/python scripts/hostile/probe.py (prints counts and one line per
non-clear probe; PYTHONPATH=<other checkout>/src probes another tree). The export-policy probe
onto a shipped policy's path restores the files should the tree under test overwrite them.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import signal
import tempfile
import traceback
from pathlib import Path

import gymnasium as gym
import numpy as np

import rocketland  # noqa: F401
from rocketland.cli import main as cli_main
from rocketland.envs import make_vector_env

ENV = "rocketland/RocketLanding-v0"
RESULTS: list[tuple[str, str, str]] = []
ROOT = Path(tempfile.mkdtemp(prefix="probe-"))
SRC = Path(rocketland.__file__).parent


class Hang(Exception):
    pass


def _alarm(_s, _f):
    raise Hang()


signal.signal(signal.SIGALRM, _alarm)


def _release_fifos(flag):
    """A read of a FIFO inside native code (safetensors) ignores SIGALRM: after the timeout,
    open each FIFO's write end once so the blocked reader sees EOF, and mark the probe hung."""
    flag.append(True)
    for fifo in ROOT.rglob("*"):
        if fifo.is_fifo():
            with contextlib.suppress(OSError):
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))


def probe(name, timeout=120):
    def deco(fn):
        import threading

        hung: list = []
        timer = threading.Timer(timeout + 5, _release_fifos, (hung,))
        timer.start()
        signal.alarm(timeout)
        try:
            out = fn()
            kind, detail = out if isinstance(out, tuple) else (out, "")
            if hung:
                kind, detail = "hang", "blocked in native code until a writer released it"
        except Hang:
            kind, detail = "hang", ""
        except SystemExit as exc:  # argparse
            kind, detail = ("clear", f"argparse {exc.code}") if exc.code == 2 else ("traceback", str(exc))
        except (ValueError, FileNotFoundError) as exc:
            kind, detail = "clear", f"{type(exc).__name__}: {str(exc)[:150]}"
        except RuntimeError as exc:
            kind, detail = ("clear", str(exc)[:150]) if "reset" in str(exc) else ("traceback", repr(exc)[:200])
        except Exception as exc:  # noqa: BLE001
            where = traceback.extract_tb(exc.__traceback__)[-1].name
            kind, detail = "traceback", f"{type(exc).__name__}: {str(exc)[:150]} @ {where}"
        finally:
            signal.alarm(0)
            timer.cancel()
        if hung and kind != "hang":
            kind, detail = "hang", "blocked in native code until a writer released it"
        RESULTS.append((name, kind, detail))
        return fn
    return deco


def cli(*argv):
    """rc, stderr of the CLI run in-process (an escaping exception propagates)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli_main([str(a) for a in argv])
    return rc, err.getvalue()


def cli_expect_error(*argv):
    rc, err = cli(*argv)
    if rc == 2 and "error" in err:
        return "clear", err.strip()[-150:]
    return "wrong", f"rc {rc}: accepted"


# ------------------------------------------------------------------ env: configs and starts
def fly(env, steps=400, seed=0, options=None):
    """Random actions to the end; returns (all finite, end_reason, steps)."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed, options=options)
    finite = bool(np.all(np.isfinite(obs)))
    reason = ""
    for k in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3))
        finite &= bool(np.all(np.isfinite(obs)) and np.isfinite(r))
        if term or trunc:
            reason = info.get("end_reason", "time_limit")
            return finite, reason, k + 1
    return finite, "time_limit", steps


def env_probe(kwargs, options=None, absurd=True):
    env = gym.make(ENV, **kwargs)
    finite, reason, n = fly(env, options=options)
    if not finite:
        return "wrong", f"non-finite obs/reward, ends {reason!r} after {n}"
    if absurd and reason.startswith("landed"):
        return "wrong", f"absurd start judged as a landing: {reason}"
    return "ok", f"{reason} after {n}"


EDGE_CONFIGS = {
    "angular_velocity=1e300": {"initial": {"angular_velocity": [1e300, 0, 0]}},
    "angular_velocity=1e3": {"initial": {"angular_velocity": [1e3, 0, 0]}},
    "angular_velocity=nan": {"initial": {"angular_velocity": [math.nan, 0, 0]}},
    "angular_velocity=inf": {"initial": {"angular_velocity": [math.inf, 0, 0]}},
    "angular_velocity len 2": {"initial": {"angular_velocity": [0, 0]}},
    "angular_velocity str": {"initial": {"angular_velocity": "abc"}},
    "low_start_speed_factor=2e4": {"initial": {"low_start_fraction": 1.0, "low_start_speed_factor": [2e4, 2e4]}},
    "low_start_speed_factor=1e5": {"initial": {"low_start_fraction": 1.0, "low_start_speed_factor": [1e5, 1e5]}},
    "low_start_altitude<0": {"initial": {"low_start_fraction": 1.0, "low_start_altitude": [-100.0, -10.0]}},
    "low_start_altitude=0": {"initial": {"low_start_fraction": 1.0, "low_start_altitude": [0.0, 0.0]}},
    "low_start_altitude=1e5": {"initial": {"low_start_fraction": 1.0, "low_start_altitude": [1e5, 1e5]}},
    "vx_range=1e5": {"initial": {"vx_range": [1e5, 1e5]}},
    "x_range=1e5": {"initial": {"x_range": [1e5, 1e5]}},
    "pitch_range=1e5": {"initial": {"pitch_range_deg": [1e5, 1e5]}},
    "altitude 20 km, vy -1000": {"initial": {"altitude": 20000.0, "vy": -1000.0}},
    "vy=+1000": {"initial": {"vy": 1000.0}},
    "mass=1e7": {"initial": {"mass": 1e7}},
    "mass<dry": {"initial": {"mass": 20000.0}},
    "low_start_fraction=2": {"initial": {"low_start_fraction": 2.0}},
    "dt=1": {"dt": 1.0},
    "dt=0": {"dt": 0.0},
    "dt=nan": {"dt": math.nan},
    "substeps=0": {"substeps": 0},
    "substeps=1.5": {"substeps": 1.5},
    "substeps='2'": {"substeps": "2"},
    "max_episode_steps=0": {"max_episode_steps": 0},
    "max_episode_steps=1.5": {"max_episode_steps": 1.5},
    "observation=foo": {"observation": "foo"},
    "reward.success=nan": {"reward": {"success": math.nan}},
    "reward.fail_by_reason bogus": {"reward": {"fail_by_reason": {"bogus": 1.0}}},
    "reward.fail_by_reason list": {"reward": {"fail_by_reason": [1, 2]}},
    "reward.position_sigma=0": {"reward": {"position_sigma": [0, 0, 0]}},
    "reward=str": {"reward": "x"},
    "failure.max_angular_rate=1e300": {"failure": {"max_angular_rate": 1e300}},
    "failure.max_flight_time=-1": {"failure": {"max_flight_time": -1.0}},
    "failure.max_flight_time=nan": {"failure": {"max_flight_time": math.nan}},
    "dry_mass>initial": {"dry_mass": 40000.0},
    "thrust_min>thrust_max": {"vehicle": {"thrust_min": 8e5}},
    "gimbal 90": {"gimbal_max_deg": 90.0},
    "gimbal nan": {"gimbal_max_deg": math.nan},
    "unknown kwarg": {"foo": 1},
    "drag='yes'": {"drag": "yes"},
    "gravity=moon": {"gravity": "moon"},
    "forces bogus": {"forces": {"bogus": 1}},
    "success.zone=-1": {"success": {"zone_half_width": -1.0}},
    "thrust_max 3 MN": {"vehicle": {"thrust_max": 3e6}},
    "aero bogus field": {"aero": {"bogus": 1}},
}
VALID_EDGES = {"altitude 20 km, vy -1000", "mass=1e7", "dt=1", "thrust_max 3 MN", "vy=+1000"}
for label, kw in EDGE_CONFIGS.items():
    probe(f"config {label}")(lambda kw=kw, label=label: env_probe(kw, absurd=label not in VALID_EDGES))

STARTS = {
    "velocity 1e200": {"position": [0, 2500, 0], "velocity": [0, -1e200, 0]},
    "body rate 1e300": {"position": [0, 2500, 0], "velocity": [0, -230, 0], "angular_velocity": [1e300, 0, 0]},
    "body rate 1e3": {"position": [0, 2500, 0], "velocity": [0, -230, 0], "angular_velocity": [1e3, 0, 0]},
    "body rate 1e2": {"position": [0, 2500, 0], "velocity": [0, -230, 0], "angular_velocity": [100, 0, 0]},
    "position y 1e300": {"position": [0, 1e300, 0], "velocity": [0, -230, 0]},
    "position x 1e200": {"position": [1e200, 2500, 0], "velocity": [0, -230, 0]},
    "position y<0": {"position": [0, -5, 0], "velocity": [0, -230, 0]},
    "position y=0": {"position": [0, 0, 0], "velocity": [0, -230, 0]},
    "velocity nan": {"position": [0, 2500, 0], "velocity": [0, math.nan, 0]},
    "euler 1e300": {"position": [0, 2500, 0], "velocity": [0, -230, 0], "euler_deg": [1e300, 0, 0]},
    "mass 1e300": {"position": [0, 2500, 0], "velocity": [0, -230, 0], "mass": 1e300},
    "mass 0": {"position": [0, 2500, 0], "velocity": [0, -230, 0], "mass": 0.0},
    "mass str": {"position": [0, 2500, 0], "velocity": [0, -230, 0], "mass": "x"},
    "position len 2": {"position": [0, 2500], "velocity": [0, -230, 0]},
    "position str": {"position": "abc", "velocity": [0, -230, 0]},
    "unknown key": {"position": [0, 2500, 0], "velocity": [0, -230, 0], "spin": 1},
    "missing velocity": {"position": [0, 2500, 0]},
    "not a dict": [0, 2500, 0],
    "velocity 1e5 down": {"position": [0, 2500, 0], "velocity": [0, -1e5, 0]},
}
for label, spec in STARTS.items():
    probe(f"start {label}")(lambda spec=spec: env_probe({}, options={"initial_state": spec}))


@probe("reset option unknown")
def _():
    gym.make(ENV).reset(options={"foo": 1})
    return "wrong"


# ------------------------------------------------------------------ env: actions
def _act(action):
    env = gym.make(ENV)
    env.reset(seed=0)
    obs, r, *_ = env.step(action)
    if not (np.all(np.isfinite(obs)) and np.isfinite(r)):
        return "wrong", "non-finite"
    return "ok", "clipped/accepted"


for label, a in {"nan": [math.nan, 0, 0], "inf": [math.inf, 0, 0], "shape 4": [0, 0, 0, 0],
                 "shape 2x3": [[0, 0, 0], [0, 0, 0]], "string": "abc", "None": None,
                 "1e300 (clipped)": [1e300, 0, 0], "shape 1x3": [[0, 0, 0]]}.items():
    probe(f"action {label}")(lambda a=a: _act(a))


@probe("step before reset")
def _():
    gym.make(ENV).unwrapped.step(np.zeros(3))
    return "wrong"


@probe("step after termination")
def _():
    env = gym.make(ENV).unwrapped
    env.reset(options={"initial_state": {"position": [0, 1, 0], "velocity": [0, -30, 0]}})
    _, _, term, _, _ = env.step(np.zeros(3))
    assert term
    _, r, term2, _, _ = env.step(np.zeros(3))
    return "wrong", f"stepped again: reward {r:.1f}, terminated {term2}"


for label, fn in {
    "vector num_envs 0": lambda: make_vector_env(0),
    "vector num_envs 1.5": lambda: make_vector_env(1.5),
    "vector reset options": lambda: make_vector_env(2).reset(options={"x": 1}),
    "vector seed list length": lambda: make_vector_env(2).reset(seed=[1, 2, 3]),
}.items():
    probe(label)(lambda fn=fn: (fn(), "wrong")[1])


def _vec_step(a):
    v = make_vector_env(2, seed=0)
    v.reset()
    v.step(a)
    return "wrong"


for label, a in {"nan": np.full((2, 3), np.nan), "shape": np.zeros((3, 3)), "1-D": np.zeros(3)}.items():
    probe(f"vector action {label}")(lambda a=a: _vec_step(a))


# ------------------------------------------------------------------ policy files
def policy_dir(name, mutate=None, weights_bytes=None):
    d = ROOT / "policies" / name
    d.mkdir(parents=True, exist_ok=True)
    meta = json.loads((SRC / "policies" / "td3-dagger.json").read_text())
    if weights_bytes is None:
        shutil.copy(SRC / "policies" / "td3-dagger.safetensors", d / "p.safetensors")
    meta["weights"] = "p.safetensors"
    if mutate is not None:
        meta = mutate(meta, d)
    (d / "p.json").write_text(json.dumps(meta))
    return d / "p.json"


def evaluate_policy(path, expect_refusal=True, extra=()):
    out = ROOT / "eval" / Path(path).parent.name
    argv = ["evaluate", "--policy", path, "--episodes", "1", "--workers", "1", "--no-figures",
            "--quiet", "--out", out, *extra]
    rc, err = cli(*argv)
    if rc == 2 and "error" in err:
        return "clear", err.strip()[-150:]
    if rc != 0:
        return "traceback", f"rc {rc}"
    return ("wrong", "accepted") if expect_refusal else ("ok", "accepted")


def _set(key, value):
    def mutate(meta, d):
        meta[key] = value(d) if callable(value) else value
        return meta
    return mutate


def _env(**kw):
    def mutate(meta, d):
        meta["env_kwargs"] = {**meta["env_kwargs"], **kw}
        return meta
    return mutate


def _fifo(meta, d):
    fifo = d / "fifo.safetensors"
    if not fifo.exists():
        os.mkfifo(fifo)
    meta["weights"] = "fifo.safetensors"
    return meta


def _outside(meta, d):
    other = ROOT / "other"
    other.mkdir(exist_ok=True)
    shutil.copy(SRC / "policies" / "td3-dagger.safetensors", other / "w.safetensors")
    meta["weights"] = "../../other/w.safetensors"
    return meta


def _symlink(meta, d):
    link = d / "link.safetensors"
    if not link.exists():
        link.symlink_to(SRC / "policies" / "td3-dagger.safetensors")
    meta["weights"] = "link.safetensors"
    return meta


POLICY_CASES = {
    "weights /etc/passwd": _set("weights", "/etc/passwd"),
    "weights in another folder": _outside,
    "weights symlink out of folder": _symlink,
    "weights FIFO": _fifo,
    "weights int": _set("weights", 123),
    "weights missing": _set("weights", "nope.safetensors"),
    "env_kwargs drag off": _env(drag=False),
    "env_kwargs thrust 3 MN": _env(vehicle={"thrust_max": 3e6}),
    "env_kwargs dt 1": _env(dt=1.0),
    "env_kwargs substeps 5": _env(substeps=5),
    "env_kwargs gravity uniform": _env(gravity="uniform"),
    "env_kwargs earth_rotation off": _env(earth_rotation=False),
    "env_kwargs success zone 1 km": _env(success={"zone_half_width": 1000.0}),
    "env_kwargs observation paper (obs_dim 24)": _env(observation="paper"),
    "env_kwargs bogus key": _env(bogus=1),
    "env_kwargs str": _set("env_kwargs", "x"),
    "obs_dim str": _set("obs_dim", "x"),
    "action_low nan": _set("action_low", [math.nan, -1.0, -1.0]),
    "action_low short": _set("action_low", [-1.0]),
    "algo bogus": _set("algo", "foo"),
    "hidden sizes wrong": _set("actor_hidden_sizes", [8, 8]),
    "format wrong": _set("format", "x"),
    "env_id Pendulum": _set("env_id", "Pendulum-v1"),
}
for label, mutate in POLICY_CASES.items():
    folder = label.replace(" ", "_").replace("/", "_")
    probe(f"policy {label}", timeout=60)(
        lambda folder=folder, mutate=mutate: evaluate_policy(policy_dir(folder, mutate)))


def _raw_policy(name, text):
    d = ROOT / "policies" / name
    d.mkdir(parents=True, exist_ok=True)
    (d / "p.json").write_text(text)
    return d / "p.json"


for label, text in {"JSON list": "[1, 2]", "JSON null": "null", "not JSON": "{oops",
                    "JSON string": '"abc"'}.items():
    probe(f"policy {label}")(lambda label=label, text=text: evaluate_policy(_raw_policy(label.replace(' ', '_'), text)))


@probe("policy truncated safetensors")
def _():
    def mutate(meta, d):
        (d / "p.safetensors").write_bytes((SRC / "policies" / "td3-dagger.safetensors").read_bytes()[:1000])
        return meta
    return evaluate_policy(policy_dir("truncated", mutate, weights_bytes=b""))


@probe("shipped name on a file of another algorithm")
def _():
    from rocketland import evaluation

    d = ROOT / "fakeship"
    d.mkdir(exist_ok=True)
    for suffix in ("json", "safetensors"):
        shutil.copy(SRC / "policies" / f"td3-dagger.{suffix}", d / f"sd3-dagger.{suffix}")
    meta = json.loads((d / "sd3-dagger.json").read_text())
    meta["weights"] = "sd3-dagger.safetensors"
    (d / "sd3-dagger.json").write_text(json.dumps(meta))
    original = evaluation.shipped_policy_path
    evaluation.shipped_policy_path = lambda name: d / f"{name}.json"
    try:
        c = evaluation.make_controller("sd3-dagger")
    finally:
        evaluation.shipped_policy_path = original
    return ("wrong", "a TD3 file labelled sd3") if c.name == "sd3-dagger" else ("ok", c.name)


# ------------------------------------------------------------------ evaluate CLI
EVAL = ["evaluate", "--controller", "td3-dagger", "--episodes", "1", "--workers", "1", "--no-figures", "--quiet"]


@probe("evaluate --out is a file")
def _():
    f = ROOT / "afile"
    f.write_text("x")
    return cli_expect_error(*EVAL, "--out", f)


@probe("evaluate --out under a file")
def _():
    f = ROOT / "afile2"
    f.write_text("x")
    return cli_expect_error(*EVAL, "--out", f / "sub")


@probe("evaluate --out read-only dir")
def _():
    d = ROOT / "ro"
    d.mkdir(exist_ok=True)
    d.chmod(0o555)
    try:
        if os.access(d, os.W_OK):
            return "ok", "running as root: not testable"
        return cli_expect_error(*EVAL, "--out", d / "results")
    finally:
        d.chmod(0o755)


@probe("evaluate into an old results folder")
def _():
    d = ROOT / "oldresults"
    d.mkdir(exist_ok=True)
    (d / "results.json").write_text("{}")
    (d / "fig9_old.png").write_bytes(b"old")
    rc, err = cli(*EVAL, "--out", d)
    if rc == 2:
        return "clear", err.strip()[-150:]
    return ("wrong", "old figure kept beside new results") if (d / "fig9_old.png").exists() else ("ok", "")


@probe("evaluate --out holding unrelated files")
def _():
    d = ROOT / "userdir"
    d.mkdir(exist_ok=True)
    (d / "notes.txt").write_text("mine")
    rc, err = cli(*EVAL, "--out", d)
    if rc == 2:
        return "clear", err.strip()[-150:]
    return ("ok", "") if (d / "notes.txt").exists() else ("wrong", "deleted the user's file")


for label, extra in {"--episodes 0": ["--episodes", "0"], "--episodes -5": ["--episodes", "-5"],
                     "--episodes 1e8": ["--episodes", "100000000"],
                     "--episodes abc": ["--episodes", "abc"],
                     "--controller foo": ["--controller", "foo"], "--seed -1": ["--seed", "-1"],
                     "--workers 0": ["--workers", "0"],
                     "--policy missing": ["--policy", "/nonexistent/p.json"],
                     "--training-runs missing": ["--training-runs", "/nonexistent"]}.items():
    def _eval_bad(extra=extra):
        argv = ["evaluate", "--controller", "td3-dagger", "--episodes", "1", "--workers", "1", "--quiet",
                "--no-figures", "--out", ROOT / "evalbad", *extra]
        if "--training-runs" in extra:
            argv.remove("--no-figures")
        signal.alarm(60)
        return cli_expect_error(*argv)
    probe(f"evaluate {label}", timeout=60)(_eval_bad)


# ------------------------------------------------------------------ training
TOML = """preset = "sb3"
[agent]
hidden_sizes = [16, 16]
learning_starts = 200
batch_size = 32
buffer_size = 5000
[run]
env_id = "Pendulum-v1"
total_steps = {total}
num_envs = 1
eval_every = {eval_every}
eval_episodes = 2
checkpoint_every = 400
log_every = 100
num_threads = 1
device = "cpu"
seed = 3
"""


def config_file(total=800, eval_every=300):
    p = ROOT / f"cfg_{total}_{eval_every}.toml"
    p.write_text(TOML.format(total=total, eval_every=eval_every))
    return p


def train(run_dir, *extra, total=800, eval_every=300):
    return cli("train", "--algo", "td3", "--config", config_file(total, eval_every), "--run-dir",
               run_dir, "--no-progress", *extra)


BASE = ROOT / "runs" / "base"
train(BASE)


def eval_rows(run_dir):
    rows = [line.split(",") for line in (run_dir / "metrics.csv").read_text().splitlines()[1:]]
    keys = [(r[0], r[1]) for r in rows if len(r) == 3 and r[1].startswith("eval/")]
    return len(keys) - len(set(keys))


@probe("train --run-dir is a file")
def _():
    f = ROOT / "runfile"
    f.write_text("x")
    return cli_expect_error("train", "--algo", "td3", "--config", config_file(), "--run-dir", f, "--no-progress")


@probe("train --init-policy JSON list")
def _():
    p = _raw_policy("initlist", "[1, 2, 3]")
    return cli_expect_error("train", "--algo", "td3", "--config", config_file(), "--run-dir",
                            ROOT / "runs" / "initlist", "--init-policy", p, "--no-progress")


@probe("train --init-policy missing")
def _():
    return cli_expect_error("train", "--algo", "td3", "--config", config_file(), "--run-dir",
                            ROOT / "runs" / "initmissing", "--init-policy", "/nonexistent.json", "--no-progress")


@probe("train --resume on an empty dir")
def _():
    (ROOT / "runs" / "empty").mkdir(parents=True, exist_ok=True)
    return cli_expect_error("train", "--run-dir", ROOT / "runs" / "empty", "--resume", "--no-progress")


@probe("train --resume latest.json directory ../../..", timeout=1200)
def _():
    d = ROOT / "runs" / "traverse"
    shutil.copytree(BASE, d)
    other = ROOT / "runs" / "traverse_other"
    ckpt = json.loads((d / "checkpoints" / "latest.json").read_text())
    shutil.copytree(d / "checkpoints" / ckpt["directory"], other)
    shutil.rmtree(d / "checkpoints" / ckpt["directory"])
    ckpt["directory"] = "../../traverse_other"
    (d / "checkpoints" / "latest.json").write_text(json.dumps(ckpt))
    return cli_expect_error("train", "--run-dir", d, "--resume", "--no-progress")


@probe("train --resume --total-steps below the checkpoint", timeout=1200)
def _():
    d = ROOT / "runs" / "shorter"
    train(d, "--total-steps", "1600")  # finished at 1600
    return cli_expect_error("train", "--run-dir", d, "--resume", "--total-steps", "800", "--no-progress")


@probe("train into a dir holding a policy.json", timeout=1200)
def _():
    d = ROOT / "runs" / "haspolicy"
    d.mkdir(parents=True, exist_ok=True)
    (d / "policy.json").write_text('{"mine": true}')
    rc, err = train(d)
    if rc == 2:
        return "clear", err.strip()[-150:]
    return ("wrong", "policy.json overwritten") if "mine" not in (d / "policy.json").read_text() else ("ok", "")


@probe("train into a dir holding another run's checkpoints/", timeout=1200)
def _():
    d = ROOT / "runs" / "adopt"
    shutil.copytree(BASE / "checkpoints", d / "checkpoints")
    (d / "checkpoints" / "latest.json").unlink()
    rc, err = train(d, total=400)
    if rc == 2:
        return "clear", err.strip()[-150:]
    return "wrong", "another run's checkpoints adopted/removed"


@probe("train --resume with checkpoints of another config", timeout=1200)
def _():
    d = ROOT / "runs" / "mixed"
    train(d, total=400)
    other = ROOT / "runs" / "mixed_other"
    cli("train", "--algo", "sd3", "--config", config_file(1200, 300), "--run-dir", other,
        "--no-progress", "--total-steps", "800")
    shutil.rmtree(d / "checkpoints")
    shutil.copytree(other / "checkpoints", d / "checkpoints")
    rc, err = cli("train", "--run-dir", d, "--resume", "--no-progress", "--total-steps", "1200")
    if rc == 2:
        return "clear", err.strip()[-150:]
    return "wrong", "resumed another config's checkpoint under this run's config.json/metrics"


@probe("train --resume with metrics.csv shorter than the checkpoint offset", timeout=1200)
def _():
    d = ROOT / "runs" / "short_csv"
    train(d, "--total-steps", "400", total=800)
    csv = d / "metrics.csv"
    data = csv.read_bytes()
    csv.write_bytes(data[: len(data) // 2])
    rc, err = cli("train", "--run-dir", d, "--resume", "--total-steps", "800", "--no-progress")
    if rc == 2:
        return "clear", err.strip()[-150:]
    if b"\x00" in csv.read_bytes():
        return "wrong", "metrics.csv padded with NUL bytes"
    return "ok", "no NUL"


@probe("export-policy from a run with NUL-padded metrics.csv", timeout=1200)
def _():
    d = ROOT / "runs" / "nul_csv"
    shutil.copytree(BASE, d)
    csv = d / "metrics.csv"
    data = csv.read_bytes()
    csv.write_bytes(data[:200] + b"\x00" * (len(data) - 200))
    out = ROOT / "exports" / "nul" / "p.json"
    rc, err = cli("export-policy", "--run-dir", d, "--out", out)
    if rc == 2:
        return ("wrong", "error, but p.json written first") if out.exists() else ("clear", err.strip()[-150:])
    return "wrong", "exported from a damaged log"


@probe("resume of a finished run (kill after the final checkpoint): duplicate eval rows", timeout=1200)
def _():
    d = ROOT / "runs" / "final_kill"
    train(d, total=800, eval_every=300)
    (d / "policy.json").unlink()
    rc, err = cli("train", "--run-dir", d, "--resume", "--no-progress")
    dup = eval_rows(d)
    return ("wrong", f"{dup} duplicate eval rows") if dup else ("ok", "no duplicates")


@probe("stale .tmp files removed on resume", timeout=1200)
def _():
    d = ROOT / "runs" / "stale"
    train(d, "--total-steps", "400", total=800)
    (d / ".metrics.csv.abc.tmp").write_text("x")
    (d / "checkpoints" / ".latest.json.abc.tmp").write_text("x")
    cli("train", "--run-dir", d, "--resume", "--total-steps", "800", "--no-progress")
    left = list(d.rglob(".*.tmp"))
    return ("wrong", f"{len(left)} stale .tmp files left") if left else ("ok", "")


for label, extra in {"--total-steps 0": ["--total-steps", "0"], "--total-steps abc": ["--total-steps", "abc"],
                     "--num-envs 0": ["--num-envs", "0"],
                     "--config missing": ["--config", "/nonexistent.toml"]}.items():
    def _train_bad(extra=extra):
        argv = ["train", "--algo", "td3", "--run-dir", ROOT / "runs" / "bad", "--no-progress", *extra]
        if "--config" not in extra:
            argv += ["--config", config_file()]
        return cli_expect_error(*argv)
    probe(f"train {label}")(_train_bad)


@probe("train --config invalid TOML")
def _():
    p = ROOT / "bad.toml"
    p.write_text("[run\nx=")
    return cli_expect_error("train", "--config", p, "--run-dir", ROOT / "runs" / "bad2", "--no-progress")


# ------------------------------------------------------------------ export-policy
@probe("export-policy onto an existing file")
def _():
    out = ROOT / "exports" / "exist" / "p.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text('{"mine": true}')
    rc, err = cli("export-policy", "--run-dir", BASE, "--out", out)
    if rc == 2:
        return "clear", err.strip()[-150:]
    return "wrong", "overwritten"


@probe("export-policy onto a shipped policy's path")
def _():
    target = SRC / "policies" / "sd3-dagger.json"
    backup = {p: p.read_bytes() for p in (target, target.with_suffix(".safetensors"),
                                          SRC / "policies" / "sd3_progress.csv")}
    try:
        rc, err = cli("export-policy", "--policy", "td3-dagger", "--out", target)
        if rc == 2:
            return "clear", err.strip()[-150:]
        return "wrong", "shipped policy overwritten"
    finally:
        for p, data in backup.items():
            if p.read_bytes() != data:
                p.write_bytes(data)


for label, argv in {"--out .txt": ["--run-dir", BASE, "--out", ROOT / "x.txt", "--format", "safetensors"],
                    "--run-dir missing": ["--run-dir", "/nonexistent", "--out", ROOT / "e1.json"],
                    "--policy missing": ["--policy", "/nonexistent.json", "--out", ROOT / "e2.json"],
                    "--format bogus": ["--run-dir", BASE, "--out", ROOT / "e3.json", "--format", "zip"],
                    "--opset 5": ["--policy", "td3-dagger", "--out", ROOT / "e4.onnx", "--opset", "5"]}.items():
    probe(f"export-policy {label}")(lambda argv=argv: cli_expect_error("export-policy", *argv))


# ------------------------------------------------------------------ report
counts: dict[str, int] = {}
for name, kind, detail in RESULTS:
    counts[kind] = counts.get(kind, 0) + 1
    if kind != "clear":
        print(f"{kind:9} {name}: {detail}")
print(json.dumps({"probes": len(RESULTS), **counts}))
shutil.rmtree(ROOT, ignore_errors=True)
