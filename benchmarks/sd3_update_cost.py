"""SD3 update cost by network width and noise samples K, side by side in one run (1 thread):
why the shipped configs use 2x128 and K = 20. Prints ms/update and the ratio to 2x256/K=50.

    .venv/bin/python benchmarks/sd3_update_cost.py [--updates 30]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rocketland.agents import AgentConfig, make_agent

SETTINGS = [((256, 256), 50, 256), ((256, 256), 20, 256), ((128, 128), 50, 256),
            ((128, 128), 20, 256), ((128, 128), 20, 128)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=30)
    p.add_argument("--obs-dim", type=int, default=24)
    args = p.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    print(f"{'hidden':>12} {'K':>4} {'batch':>6} {'ms/update':>10} {'vs 2x256/K50':>13}")
    base = None
    for hidden, k, batch in SETTINGS:
        agent = make_agent(args.obs_dim, 3, AgentConfig(algo="sd3", hidden_sizes=hidden,
                                                        num_noise_samples=k, batch_size=batch), "cpu", 0)
        b = {"obs": rng.standard_normal((batch, args.obs_dim)).astype(np.float32),
             "actions": rng.uniform(-1, 1, (batch, 3)).astype(np.float32),
             "rewards": rng.standard_normal(batch).astype(np.float32),
             "next_obs": rng.standard_normal((batch, args.obs_dim)).astype(np.float32),
             "terminated": np.zeros(batch, np.float32)}
        for _ in range(5):
            agent.update(b)
        start = time.perf_counter()
        for _ in range(args.updates):
            agent.update(b)
        ms = (time.perf_counter() - start) / args.updates * 1e3
        base = base or ms
        print(f"{'x'.join(map(str, hidden)):>12} {k:>4} {batch:>6} {ms:>10.1f} {base / ms:>12.2f}x")


if __name__ == "__main__":
    main()
