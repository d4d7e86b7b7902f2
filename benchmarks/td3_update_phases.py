"""Where one bf16 TD3 update spends its time, phase by phase (docs/agents.md, Speed item 9).

Runs the steps of ``TD3Agent._update_fused`` one by one with a timer around each (2x256,
batch 256, the rocket env's dimensions 24/3, one thread by default) and prints a table of
ms per update and shares. The phased sequence is checked against ``agent.update`` on a twin
agent from the same state and batches (identical weights at the end), so the table cannot
drift from the real update::

    python benchmarks/td3_update_phases.py [--updates 300] [--threads 1] [--torch-relu]

``--torch-relu`` runs the same update with torch's own bf16 ``relu_`` instead of
``networks.relu_`` (the int16 one): run it both ways, interleaved, to see what that buys
(docs/agents.md, Speed item 10).
"""

from __future__ import annotations

import argparse
import collections
import os
import time

import numpy as np
import torch

from rocketland.agents import AgentConfig, ReplayBuffer, make_agent

OBS, ACT, BATCH, WIDTH = 24, 3, 256, 256


def filled_buffer(n: int, rng: np.random.Generator) -> ReplayBuffer:
    buf = ReplayBuffer(OBS, ACT, n)
    buf.add(rng.normal(size=(n, OBS)).astype(np.float32), rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
            rng.normal(size=n).astype(np.float32), rng.normal(size=(n, OBS)).astype(np.float32),
            (rng.random(n) < 0.01).astype(np.float32))
    return buf


@torch.no_grad()
def phased_update(agent, buf: ReplayBuffer, rng: np.random.Generator, times: dict[str, float]) -> None:
    """``_update_fused`` step by step (metrics left out), adding each step's seconds to ``times``."""
    t = time.perf_counter()

    def tick(name: str) -> None:
        nonlocal t
        now = time.perf_counter()
        times[name] += now - t
        t = now

    b = agent.batch_to_tensors(buf.sample(BATCH, rng))
    tick("replay sample + batch_to_tensors")
    obs, actions, n = b["obs"], b["actions"], b["obs"].shape[0]
    agent.num_updates += 1
    actor_step = agent.num_updates % agent.policy_delay == 0
    if agent.joint:  # bf16 throughout: online and target networks in one pass
        target, q, acts, pi = agent._joint_forward(b, actor_step)
        tick("target + critics forward (joint)" + (", + pi(s)" if actor_step else ""))
    else:
        target, pi = agent._target_fused(b), None
        tick("target (target actor + critics)")
        q, acts = agent.critics_fn.forward(obs, actions, dtype=agent.train_dtype)
        tick("critics forward")
    agent.critics_fn.backward_weights((q - target) * (2.0 / n), acts)
    tick("critics backward")
    agent._clip(agent.critics)
    agent.flat_critic_opt.step()
    tick("critic Adam")
    if actor_step:
        agent._actor_step_fused(obs, pi)
        tick("actor step (every 2nd update)")
        agent._soft_update_fused()
        tick("Polyak")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--torch-relu", action="store_true",
                        help="torch's bf16 relu_ instead of networks.relu_ (int16 bits)")
    args = parser.parse_args()
    if args.torch_relu:
        import rocketland.agents.networks as networks
        networks.relu_ = lambda x: x.relu_()
    torch.set_num_threads(args.threads)
    cfg = AgentConfig(algo="td3", batch_size=BATCH, hidden_sizes=(WIDTH, WIDTH))
    agent, twin = make_agent(OBS, ACT, cfg, seed=0), make_agent(OBS, ACT, cfg, seed=0)
    if not agent.fused:
        raise SystemExit("the fused update is not available in this torch build")
    buf = filled_buffer(20_000, np.random.default_rng(0))
    rng, twin_rng = np.random.default_rng(1), np.random.default_rng(1)
    times: dict[str, float] = collections.defaultdict(float)
    for _ in range(30):  # warm-up: allocations, oneDNN primitives
        phased_update(agent, buf, rng, times)
        twin.update(buf.sample(BATCH, twin_rng))
    times.clear()
    for _ in range(args.updates):
        phased_update(agent, buf, rng, times)
    for _ in range(args.updates):
        twin.update(buf.sample(BATCH, twin_rng))
    ours, ref = agent.state_tensors(), twin.state_tensors()
    same = all(torch.equal(ours[k], ref[k]) for k in ref)
    total = sum(times.values())
    relu = "torch relu_" if args.torch_relu else "int16 relu_"
    print(f"TD3 {str(agent.train_dtype)[6:]} update ({relu}), 2x{WIDTH}, batch {BATCH}, {args.threads} thread(s), "
          f"{args.updates} updates, load {os.getloadavg()[0]:.2f}")
    print(f"{'phase':44s} {'ms/update':>10s} {'share':>7s}")
    for name, seconds in times.items():
        print(f"{name:44s} {1e3 * seconds / args.updates:10.3f} {100 * seconds / total:6.1f}%")
    print(f"{'total':44s} {1e3 * total / args.updates:10.3f}")
    print(f"phased sequence == agent.update (same weights after {args.updates + 30} updates): {same}")
    if not same:
        raise SystemExit("the phased sequence drifted from TD3Agent._update_fused: update this script")


if __name__ == "__main__":
    main()
