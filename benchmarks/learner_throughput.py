"""Env steps per second of collection plus learning, for four trainers, in one run.

1. the parallel SD3 recipe (``configs/sd3_rocket.toml``: 256 envs, FastTD3's running
   normalisation and mixed noise, 8 updates of batch 512 per vector step);
2. the parallel TD3 recipe (``configs/td3_rocket.toml``);
3. PPO (``configs/ppo_rocket.toml`` if present, else ``agent.algo = "ppo"`` defaults at
   1024 envs);
4. the off-policy trainer as configured before the parallel recipes,
   ``configs/experiments/sd3-pure-rl.toml`` (16 envs, batch 256, 0.5 updates per env step).

Each runs from scratch in a temporary run directory with its own configuration, except what
would make a short timing unrepresentative: learning from the first step (``learning_starts =
0``: every timed step is a learning step), no periodic evaluations or checkpoints, no
TensorBoard, and the same torch thread count for all (``--threads``, default 1). A short probe
run (which also compiles the simulator) sizes each measured run to about ``--budget-s``
seconds; the measured run's env steps divided by its wall-clock time is the rate (the CPU time
of this process is printed beside it: the machine may be shared). With ``--rounds R`` the
measured runs are interleaved R times and the median taken. The last line reads
``sd3 parallel vs current trainer: N.NNx; ppo vs current trainer: N.NNx``::

    python benchmarks/learner_throughput.py [--budget-s 30] [--rounds 1] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from rocketland.config import TrainConfig, config_from_dict, load_config
from rocketland.training import make_trainer

ROOT = Path(__file__).resolve().parents[1]
CONTENDERS = {
    "sd3 parallel": ROOT / "configs" / "sd3_rocket.toml",
    "td3 parallel": ROOT / "configs" / "td3_rocket.toml",
    "ppo": ROOT / "configs" / "ppo_rocket.toml",
    "current trainer (sd3-pure-rl)": ROOT / "configs" / "experiments" / "sd3-pure-rl.toml",
}


def config_for(name: str, threads: int) -> tuple[TrainConfig, str]:
    path = CONTENDERS[name]
    if path.exists():
        cfg, source = load_config(path), str(path.relative_to(ROOT))
    else:  # PPO before configs/ppo_rocket.toml exists: its defaults at 1024 envs
        cfg = config_from_dict({"agent": {"algo": "ppo"}, "run": {"num_envs": 1024}})
        source = "agent.algo = 'ppo' defaults, num_envs 1024"
    cfg.run.total_steps = 10**12
    cfg.run.eval_every = cfg.run.checkpoint_every = 0
    cfg.run.num_threads = threads
    if hasattr(cfg.agent, "learning_starts"):
        cfg.agent.learning_starts = 0
    return cfg, source


def timed_run(name: str, threads: int, steps: int) -> tuple[int, float, float]:
    """(env steps, wall s, CPU s) of one fresh trainer run stopped after ``steps``."""
    cfg, _ = config_for(name, threads)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = make_trainer(cfg, Path(tmp) / "run", progress=False, tensorboard=False)
        t0, c0 = time.perf_counter(), time.process_time()
        summary = trainer.train(_stop_after=steps)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        trainer.envs.close()
        trainer.eval_envs.close()
    return int(summary["global_step"]), wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--budget-s", type=float, default=30.0, help="seconds per measured run")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="torch threads for every trainer")
    args = parser.parse_args()
    print(f"load {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs, torch threads {args.threads}, "
          f"budget {args.budget_s:.0f} s per run")
    sizes, sources = {}, {}
    for name in CONTENDERS:
        cfg, sources[name] = config_for(name, args.threads)
        n = cfg.run.num_envs
        # PPO steps whole rollouts; the off-policy trainers one vector step at a time
        chunk = n * getattr(cfg.agent, "num_steps", 1)
        probe = chunk * (2 if chunk >= 8192 else 8)  # 8 vector steps, or 2 PPO rollouts
        timed_run(name, args.threads, chunk)  # the simulator's first steps compile it
        steps, wall, _ = timed_run(name, args.threads, probe)
        rate = steps / wall
        sizes[name] = max(chunk, int(round(rate * args.budget_s / chunk)) * chunk)
        print(f"  probe {name}: {rate:,.0f} steps/s -> {sizes[name]:,} steps per measured run",
              flush=True)
    results: dict[str, list[tuple[int, float, float]]] = {name: [] for name in CONTENDERS}
    for _ in range(args.rounds):
        for name in CONTENDERS:
            results[name].append(timed_run(name, args.threads, sizes[name]))
    rate = {name: statistics.median(s / w for s, w, _ in r) for name, r in results.items()}
    cpu_rate = {name: statistics.median(s / c for s, _, c in r) for name, r in results.items()}
    base = "current trainer (sd3-pure-rl)"
    print(f"\n{'trainer':32s} {'env steps':>10s} {'wall s':>7s} {'steps/s':>9s} "
          f"{'per CPU s':>10s} {'vs current':>10s}  config")
    for name, runs in results.items():
        steps, wall, _ = runs[-1]
        print(f"{name:32s} {steps:10,d} {wall:7.1f} {rate[name]:9,.0f} {cpu_rate[name]:10,.0f} "
              f"{rate[name] / rate[base]:9.2f}x  {sources[name]}")
    print(f"(load {os.getloadavg()[0]:.2f} at the end; {args.rounds} round(s))")
    print(f"sd3 parallel vs current trainer: {rate['sd3 parallel'] / rate[base]:.2f}x; "
          f"ppo vs current trainer: {rate['ppo'] / rate[base]:.2f}x")


if __name__ == "__main__":
    main()
