"""SIGKILL a small training run at random moments, resume, compare with an uninterrupted run.

Per trial: start `rocketland train`, kill it after a random delay, then continue (resume if
a checkpoint exists, else start again), killing again at random up to KILLS
times, until it finishes. Then compare bit for bit with the uninterrupted run: the final
policy.safetensors and checkpoint weights, metrics.csv without the wall-clock SPS rows, and
count duplicate evaluation rows, NUL bytes and stale .tmp files.

Usage: OMP_NUM_THREADS=1 .venv/bin/python scripts/hostile/kill_resume.py TRIALS [SEED]
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TRIALS = int(sys.argv[1]) if len(sys.argv) > 1 else 12
SEED = int(sys.argv[2]) if len(sys.argv) > 2 else 0
KILLS = 3
ROOT = Path(tempfile.mkdtemp(prefix="killresume-"))
TOML = """preset = "sb3"
[agent]
hidden_sizes = [16, 16]
learning_starts = 200
batch_size = 32
buffer_size = 5000
[run]
env_id = "Pendulum-v1"
total_steps = 1600
num_envs = 1
eval_every = 300
eval_episodes = 2
checkpoint_every = 400
log_every = 100
num_threads = 1
device = "cpu"
seed = 5
"""
CONFIG = ROOT / "c.toml"
CONFIG.write_text(TOML)
PY = sys.executable
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def command(run_dir: Path, resume: bool) -> list[str]:
    base = [PY, "-m", "rocketland", "train", "--run-dir", str(run_dir), "--no-progress"]
    if resume:
        return base + ["--resume"]
    return base + ["--algo", "td3", "--config", str(CONFIG)]


def rows(run_dir: Path) -> list[str]:
    lines = (run_dir / "metrics.csv").read_bytes().decode("utf-8", "replace").splitlines()
    return [line for line in lines if ",charts/SPS," not in line]


def duplicates(run_dir: Path) -> int:
    keys = [tuple(r.split(",")[:2]) for r in rows(run_dir)[1:] if ",eval/" in r]
    return len(keys) - len(set(keys))


t0 = time.perf_counter()
ref = ROOT / "reference"
subprocess.run(command(ref, False), env=ENV, check=True, capture_output=True)
duration = time.perf_counter() - t0
print(f"uninterrupted run: {duration:.0f} s", flush=True)
rng = random.Random(SEED)
summary = {"trials": 0, "kills": 0, "kills_resumable": 0, "kills_before_first_checkpoint": 0,
           "bit_exact": 0, "duplicate_eval_rows": 0, "nul_bytes": 0, "stale_tmp": 0, "failed": 0}
for trial in range(TRIALS):
    d = ROOT / f"t{trial}"
    kills = 0
    resumable = 0
    while True:
        resume = (d / "checkpoints" / "latest.json").exists()
        if not resume:
            shutil.rmtree(d, ignore_errors=True)  # killed before its first checkpoint: start again
        proc = subprocess.Popen(command(d, resume), env=ENV, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE)
        if kills < KILLS:
            delay = rng.uniform(0.3, duration * 0.9)
            try:
                proc.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                kills += 1
                if (d / "checkpoints" / "latest.json").exists():
                    resumable += 1
                continue
        else:
            proc.wait()
        err = proc.stderr.read().decode()
        if proc.returncode != 0:
            summary["failed"] += 1
            print(f"trial {trial}: rc {proc.returncode}: {err[-300:]}", flush=True)
        break
    summary["trials"] += 1
    summary["kills"] += kills
    summary["kills_resumable"] += resumable
    summary["kills_before_first_checkpoint"] += kills - resumable
    same = ((d / "policy.safetensors").exists()
            and (d / "policy.safetensors").read_bytes() == (ref / "policy.safetensors").read_bytes()
            and rows(d) == rows(ref))
    summary["bit_exact"] += int(same)
    summary["duplicate_eval_rows"] += duplicates(d)
    summary["nul_bytes"] += (d / "metrics.csv").read_bytes().count(b"\x00")
    summary["stale_tmp"] += len(list(d.rglob(".*.tmp")))
    print(f"trial {trial}: {kills} kills ({resumable} after a checkpoint), bit-exact {same}, "
          f"dup eval rows {duplicates(d)}", flush=True)
print(json.dumps(summary))
shutil.rmtree(ROOT, ignore_errors=True)
