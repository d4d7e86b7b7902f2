"""Gradient updates per second: our SD3, TD3 and DDPG (the autograd updates of
rocketland.agents.core) against two references, in one run.

(a) the SD3 authors' formulation, written straightforwardly here in plain fp32 PyTorch (the
    shape of Pan et al.'s code): the next state is repeated K times and both full target
    critics run on every (state, noisy action) row, the pairs one after the other;
(b) Stable-Baselines3 TD3, ``model.train(gradient_steps, batch_size)`` on a filled buffer,
    with the same networks.

All contenders sample the same kind of batch (random transitions of the benchmark env's
dimensions: the rocket env if importable, else Pendulum-v1). Timings are interleaved in rounds
and the median round is reported, because this machine's cores are shared. The script also
checks that our SD3 target equals the authors' formulation on identical weights and noise
(fp32), and, where ``agent.precision = "auto"`` resolves to bf16 (AMX CPU, CUDA), prints the
bf16 target's error. ``--batch/--k/--width`` time other shapes (the parallel recipes'
``--batch 8192 --k 8 --width 256 --only-ours``)::

    python benchmarks/update_throughput.py [--threads N] [--rounds R] [--batch B] [--k K]
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rocketland.agents import AgentConfig, ReplayBuffer, make_agent
from rocketland.agents.networks import cpu_has_amx_bf16
from rocketland.runs import choose_num_threads

# ---------------------------------------------------------------------------------------
# (a) the authors' formulation, plain fp32


class AuthorsActor(nn.Module):
    def __init__(self, s, a, width):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(s, width), nn.Linear(width, width), nn.Linear(width, a)

    def forward(self, state):
        return torch.tanh(self.l3(F.relu(self.l2(F.relu(self.l1(state))))))


class AuthorsCritic(nn.Module):
    def __init__(self, s, a, width):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(s + a, width), nn.Linear(width, width), nn.Linear(width, 1)

    def forward(self, state, action):
        sa = torch.cat([state, action], -1)
        return self.l3(F.relu(self.l2(F.relu(self.l1(sa)))))


class AuthorsSD3:
    def __init__(self, s, a, cfg: AgentConfig):
        self.cfg, width = cfg, cfg.hidden_sizes[0]
        self.actors = [AuthorsActor(s, a, width) for _ in range(2)]
        self.critics = [AuthorsCritic(s, a, width) for _ in range(2)]
        self.actor_targets = [copy.deepcopy(x) for x in self.actors]
        self.critic_targets = [copy.deepcopy(x) for x in self.critics]
        self.actor_opts = [torch.optim.Adam(x.parameters(), lr=cfg.actor_lr) for x in self.actors]
        self.critic_opts = [torch.optim.Adam(x.parameters(), lr=cfg.critic_lr)
                            for x in self.critics]

    def softmax_operator(self, q_vals, noise_pdf=None):
        max_q = torch.max(q_vals, 1, keepdim=True)[0]
        e_beta_norm_q = torch.exp(self.cfg.beta * (q_vals - max_q))
        numerators, denominators = q_vals * e_beta_norm_q, e_beta_norm_q
        if noise_pdf is not None:
            numerators, denominators = numerators / noise_pdf, denominators / noise_pdf
        return (torch.sum(numerators, 1) / torch.sum(denominators, 1)).unsqueeze(1)

    @torch.no_grad()
    def target(self, i, next_state, reward, not_done, noise):
        c, k = self.cfg.target_noise_clip, self.cfg.num_noise_samples
        next_action = self.actor_targets[i](next_state).unsqueeze(1)
        next_action = (next_action + noise.clamp(-c, c)).clamp(-1.0, 1.0)
        next_state = next_state.unsqueeze(1).repeat(1, k, 1)
        q1 = self.critic_targets[0](next_state, next_action)
        q2 = self.critic_targets[1](next_state, next_action)
        next_q = torch.min(q1, q2).view(next_state.shape[0], -1)
        return reward + not_done * self.cfg.gamma * self.softmax_operator(next_q)

    def train(self, b):
        state, action, next_state = b["obs"], b["actions"], b["next_obs"]
        reward, not_done = b["rewards"].unsqueeze(1), 1.0 - b["terminated"].unsqueeze(1)
        tau, k = self.cfg.tau, self.cfg.num_noise_samples
        for i in range(2):
            noise = torch.randn(state.shape[0], k, action.shape[1]) * self.cfg.target_noise
            target_q = self.target(i, next_state, reward, not_done, noise)
            critic_loss = F.mse_loss(self.critics[i](state, action), target_q)
            self.critic_opts[i].zero_grad()
            critic_loss.backward()
            self.critic_opts[i].step()
            actor_loss = -self.critics[i](state, self.actors[i](state)).mean()
            self.actor_opts[i].zero_grad()
            actor_loss.backward()
            self.actor_opts[i].step()
            for net, target in ((self.critics[i], self.critic_targets[i]),
                                (self.actors[i], self.actor_targets[i])):
                for p, tp in zip(net.parameters(), target.parameters(), strict=True):
                    tp.data.copy_(tau * p.data + (1 - tau) * tp.data)

    def copy_from(self, agent):
        """Load our agent's weights (to compare target values on identical networks)."""
        with torch.no_grad():
            for ours, theirs in zip(agent.critic_targets, self.critic_targets, strict=True):
                theirs.l1.weight.copy_(torch.cat([ours.obs_in.weight, ours.act_in.weight], 1))
                theirs.l1.bias.copy_(ours.obs_in.bias)
                theirs.l2.load_state_dict(ours.hidden[0].state_dict())
                theirs.l3.load_state_dict(ours.out.state_dict())
            for ours, theirs in zip(agent.actor_targets, self.actor_targets, strict=True):
                theirs.l1.load_state_dict(ours.hidden[0].state_dict())
                theirs.l2.load_state_dict(ours.hidden[1].state_dict())
                theirs.l3.load_state_dict(ours.out.state_dict())


# ---------------------------------------------------------------------------------------

def benchmark_env():
    try:
        import rocketland.envs  # noqa: F401  (registers the id)

        env = gym.make("rocketland/RocketLanding-v0")
        return "rocketland/RocketLanding-v0", env
    except Exception:  # noqa: BLE001 - any failure: fall back to a standard task
        return "Pendulum-v1", gym.make("Pendulum-v1")


def filled_buffer(obs_dim, act_dim, n, rng):
    buf = ReplayBuffer(obs_dim, act_dim, n)
    buf.add(rng.normal(size=(n, obs_dim)).astype(np.float32),
            rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
            rng.normal(size=n).astype(np.float32),
            rng.normal(size=(n, obs_dim)).astype(np.float32),
            (rng.random(n) < 0.01).astype(np.float32))
    return buf


def make_sb3_td3(env, buf, width, batch):
    from stable_baselines3 import TD3
    from stable_baselines3.common.logger import configure

    model = TD3("MlpPolicy", env, policy_kwargs={"net_arch": [width, width]}, batch_size=batch,
                learning_starts=0, buffer_size=len(buf), verbose=0, seed=0, device="cpu")
    model.set_logger(configure(None, []))
    rb, n = model.replay_buffer, len(buf)
    rb.observations[:n, 0] = buf.obs
    rb.next_observations[:n, 0] = buf.next_obs
    rb.actions[:n, 0] = buf.actions
    rb.rewards[:n, 0] = buf.rewards
    rb.dones[:n, 0] = buf.terminated
    rb.pos, rb.full = 0, True
    return model


def rel_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=0,
                        help="torch threads (default: the cores not busy, as rocketland train)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--budget-s", type=float, default=60.0,
                        help="stop after the round that crosses this many seconds (min 2 rounds)")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--k", type=int, default=50, help="SD3's K (num_noise_samples)")
    parser.add_argument("--width", type=int, default=256, help="2 x WIDTH actors and critics")
    parser.add_argument("--only-ours", action="store_true", help="skip the references (a), (b)")
    args = parser.parse_args()
    args.threads = choose_num_threads(args.threads)
    torch.set_num_threads(args.threads)
    batch, width = args.batch, args.width
    env_id, env = benchmark_env()
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    rng = np.random.default_rng(0)
    buf = filled_buffer(obs_dim, act_dim, max(20_000, 4 * batch), rng)
    cfg = AgentConfig(algo="sd3", batch_size=batch, hidden_sizes=(width, width), num_noise_samples=args.k)
    agents = {algo: make_agent(obs_dim, act_dim, AgentConfig(
        algo=algo, batch_size=batch, hidden_sizes=(width, width), num_noise_samples=args.k), seed=0)
        for algo in ("sd3", "td3", "ddpg")}
    precision = str(agents["sd3"].dtype)[6:]
    print(f"env {env_id}: obs_dim {obs_dim}, act_dim {act_dim}; batch {batch}, K {args.k}, "
          f"width 2x{width}; torch {torch.__version__}, {args.threads} threads, "
          f"AMX-bf16 {'yes' if cpu_has_amx_bf16() else 'no'}, precision 'auto' = {precision}; "
          f"load {os.getloadavg()[0]:.2f}")
    if os.getloadavg()[0] > 0.5 and args.threads > 1:
        print("note: other processes are running; multi-threaded timings may be erratic "
              "(try --threads 1)")

    contenders = {}
    if not args.only_ours:
        authors = AuthorsSD3(obs_dim, act_dim, cfg)
        # --- our SD3 target against the authors' formulation: same networks, same noise ----
        fp32 = make_agent(obs_dim, act_dim, AgentConfig(
            algo="sd3", hidden_sizes=(width, width), num_noise_samples=args.k, precision="fp32"), seed=0)
        authors.copy_from(fp32)
        b = fp32.batch_to_tensors(buf.sample(batch, rng))
        state = fp32.noise_gen.get_state()
        noise = torch.randn((2, batch, args.k, act_dim), generator=fp32.noise_gen) * cfg.target_noise
        y_authors = torch.stack([authors.target(i, b["next_obs"], b["rewards"].unsqueeze(1),
                                                1.0 - b["terminated"].unsqueeze(1), noise[i])[:, 0]
                                 for i in range(2)])
        fp32.noise_gen.set_state(state)
        line = (f"SD3 targets vs the authors' fp32 formulation (max |dy| / max |y|): ours fp32 "
                f"{rel_error(fp32.target_values(b), y_authors):.1e}")
        if precision == "bf16":
            agents["sd3"].load_state_tensors(fp32.state_tensors())
            y16 = agents["sd3"].target_values(agents["sd3"].batch_to_tensors(
                {k: v.numpy() for k, v in b.items()}))
            line += f", ours bf16 {rel_error(y16, y_authors):.1e}"
        print(line + " (required < 1e-2)")
        contenders["SD3 (a) authors' formulation, fp32"] = (
            lambda: authors.train(agents["sd3"].batch_to_tensors(buf.sample(batch, rng))), 1)
        sb3 = make_sb3_td3(env, buf, width, batch)
        contenders["TD3 (b) Stable-Baselines3"] = (
            lambda: sb3.train(gradient_steps=1, batch_size=batch), 4)
    for algo, agent in agents.items():
        contenders[f"{algo.upper()} ours ({precision})"] = (
            lambda agent=agent: agent.update(buf.sample(batch, rng)), 1 if algo == "sd3" else 4)
    # repetitions per round: ~0.1 s or more of work each at the default shapes
    scale = max(1, int(round(256 * 50 / (batch * (args.k if args.k else 1)) * 8)))
    for fn, _ in contenders.values():  # warm-up: allocations, oneDNN primitive caches
        for _ in range(2):
            fn()
    times: dict[str, list[float]] = {name: [] for name in contenders}
    cpu: dict[str, list[float]] = {name: [] for name in contenders}
    start = time.perf_counter()
    rounds = 0
    while rounds < args.rounds:
        for name, (fn, n) in contenders.items():
            n = max(1, n * scale)
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(n):
                fn()
            times[name].append((time.perf_counter() - t0) / n)
            cpu[name].append((time.process_time() - c0) / n)
        rounds += 1
        if rounds >= 2 and time.perf_counter() - start > args.budget_s:
            break
    ms = {name: 1e3 * statistics.median(t) for name, t in times.items()}
    # CPU time of this process: what each contender costs when the cores are shared (time
    # descheduled by other jobs is not counted; with N threads it sums the threads)
    cpu_ms = {name: 1e3 * statistics.median(t) for name, t in cpu.items()}
    refs = {"SD3": "SD3 (a) authors' formulation, fp32", "TD3": "TD3 (b) Stable-Baselines3"}
    print(f"\n{'contender':38s} {'ms/update':>10s} {'updates/s':>10s} {'samples/s':>10s} "
          f"{'CPU ms':>8s} {'vs ref':>7s}")
    for name, value in ms.items():
        ref = refs.get(name[:3])
        ratio = f"{ms[ref] / value:6.2f}x" if ref in ms else "      -"
        print(f"{name:38s} {value:10.2f} {1e3 / value:10.1f} {batch * 1e3 / value:10.0f} "
              f"{cpu_ms[name]:8.2f} {ratio}")
    print(f"\n{rounds} rounds in {time.perf_counter() - start:.0f} s, load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
