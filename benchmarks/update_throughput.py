"""Gradient updates per second: our SD3 and TD3 against two references, in one run.

(a) the SD3 authors' formulation, written straightforwardly here in plain fp32 PyTorch (the
    shape of Pan et al.'s code): same 2x256 networks, batch 256, K = 50; the next state is
    repeated K times and both full target critics run on every (state, noisy action) row;
(b) Stable-Baselines3 TD3, ``model.train(gradient_steps, batch_size=256)`` on a filled buffer,
    with the same 2x256 networks.

All contenders sample the same kind of batch (random transitions of the benchmark env's
dimensions: the rocket env if importable, else Pendulum-v1). Timings are interleaved in rounds
and the median round is reported, because this machine's cores are shared. The script also
checks that our SD3 target equals the authors' formulation in fp32 and prints the relative
error of our bf16 targets, and how far one bf16-training TD3 update (the default
agent.train_precision = "auto" on an AMX CPU) lands from the fp32 one. Runs in well under two minutes::

    python benchmarks/update_throughput.py [--threads N] [--rounds R]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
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
from rocketland.training import choose_num_threads

BATCH, K, WIDTH = 256, 50, 256


# ---------------------------------------------------------------------------------------
# (a) the authors' formulation, plain fp32

class AuthorsActor(nn.Module):
    def __init__(self, s, a):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(s, WIDTH), nn.Linear(WIDTH, WIDTH), nn.Linear(WIDTH, a)

    def forward(self, state):
        return torch.tanh(self.l3(F.relu(self.l2(F.relu(self.l1(state))))))


class AuthorsCritic(nn.Module):
    def __init__(self, s, a):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(s + a, WIDTH), nn.Linear(WIDTH, WIDTH), nn.Linear(WIDTH, 1)

    def forward(self, state, action):
        sa = torch.cat([state, action], -1)
        return self.l3(F.relu(self.l2(F.relu(self.l1(sa)))))


class AuthorsSD3:
    def __init__(self, s, a, cfg: AgentConfig):
        self.cfg = cfg
        self.actors = [AuthorsActor(s, a) for _ in range(2)]
        self.critics = [AuthorsCritic(s, a) for _ in range(2)]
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
        c = self.cfg.target_noise_clip
        next_action = self.actor_targets[i](next_state).unsqueeze(1)
        next_action = (next_action + noise.clamp(-c, c)).clamp(-1.0, 1.0)
        next_state = next_state.unsqueeze(1).repeat(1, K, 1)
        q1 = self.critic_targets[0](next_state, next_action)
        q2 = self.critic_targets[1](next_state, next_action)
        next_q = torch.min(q1, q2).view(next_state.shape[0], -1)
        return reward + not_done * self.cfg.gamma * self.softmax_operator(next_q)

    def train(self, b):
        state, action, next_state = b["obs"], b["actions"], b["next_obs"]
        reward, not_done = b["rewards"].unsqueeze(1), 1.0 - b["terminated"].unsqueeze(1)
        tau = self.cfg.tau
        for i in range(2):
            noise = torch.randn(state.shape[0], K, action.shape[1]) * self.cfg.target_noise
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


def make_sb3_td3(env, buf):
    from stable_baselines3 import TD3
    from stable_baselines3.common.logger import configure

    model = TD3("MlpPolicy", env, policy_kwargs={"net_arch": [WIDTH, WIDTH]}, batch_size=BATCH,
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
    parser.add_argument("--budget-s", type=float, default=75.0,
                        help="stop after the round that crosses this many seconds (min 2 rounds)")
    args = parser.parse_args()
    args.threads = choose_num_threads(args.threads)
    torch.set_num_threads(args.threads)
    env_id, env = benchmark_env()
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    rng = np.random.default_rng(0)
    buf = filled_buffer(obs_dim, act_dim, 20_000, rng)
    print(f"env {env_id}: obs_dim {obs_dim}, act_dim {act_dim}; batch {BATCH}, K {K}, "
          f"width 2x{WIDTH}; torch {torch.__version__}, {args.threads} threads, "
          f"AMX-bf16 {'yes' if cpu_has_amx_bf16() else 'no'}; load {os.getloadavg()[0]:.2f}")
    if os.getloadavg()[0] > 0.5 and args.threads > 1:
        print("note: other processes are running; multi-threaded timings may be erratic "
              "(try --threads 1)")

    cfg = AgentConfig(algo="sd3", batch_size=BATCH, hidden_sizes=(WIDTH, WIDTH))
    sd3 = make_agent(obs_dim, act_dim, cfg, seed=0)
    sd3_fp32 = make_agent(obs_dim, act_dim, AgentConfig(
        algo="sd3", batch_size=BATCH, hidden_sizes=(WIDTH, WIDTH), target_precision="fp32"),
        seed=0)
    sd3_autograd = make_agent(obs_dim, act_dim, AgentConfig(
        algo="sd3", batch_size=BATCH, hidden_sizes=(WIDTH, WIDTH), fused_update=False), seed=0)
    sd3_training = "bf16" if sd3.train_dtype == torch.bfloat16 else "fp32"
    td3_default = make_agent(obs_dim, act_dim, AgentConfig(algo="td3", batch_size=BATCH,
                                                           hidden_sizes=(WIDTH, WIDTH)), seed=0)
    default_precision = str(td3_default.train_dtype)[6:]  # 'auto': bf16 on AMX/CUDA
    td3_cfg = AgentConfig(algo="td3", batch_size=BATCH, hidden_sizes=(WIDTH, WIDTH),
                          train_precision="fp32")
    td3 = make_agent(obs_dim, act_dim, td3_cfg, seed=0)
    td3_bf16 = make_agent(obs_dim, act_dim, dataclasses.replace(td3_cfg, target_precision="bf16"),
                          seed=0)
    td3_autograd = make_agent(obs_dim, act_dim, dataclasses.replace(
        td3_cfg, target_precision="fp32", fused_update=False), seed=0)
    authors = AuthorsSD3(obs_dim, act_dim, cfg)
    sb3 = make_sb3_td3(env, buf)

    # --- correctness of the fast target: same networks, same noise -----------------------
    authors.copy_from(sd3)
    b = sd3.batch_to_tensors(buf.sample(BATCH, rng))
    state = sd3.noise_gen.get_state()
    noise = torch.randn((2, BATCH, K, act_dim), generator=sd3.noise_gen) * cfg.target_noise
    y_authors = torch.stack([authors.target(i, b["next_obs"], b["rewards"].unsqueeze(1),
                                            1.0 - b["terminated"].unsqueeze(1), noise[i])[:, 0]
                             for i in range(2)])
    sd3.noise_gen.set_state(state)
    y_fp32 = sd3.target_values(b, (0, 1), torch.float32)
    sd3.noise_gen.set_state(state)
    y_bf16 = sd3.target_values(b, (0, 1), torch.bfloat16)
    print(f"SD3 targets vs the authors' fp32 formulation (max |dy| / max |y|): "
          f"ours fp32 {rel_error(y_fp32, y_authors):.1e}, ours bf16 "
          f"{rel_error(y_bf16, y_authors):.1e} (required < 1e-2); median per-target "
          f"relative error bf16 {float(((y_bf16 - y_authors).abs() / y_authors.abs()).median()):.1e}")

    # TD3: the bf16 bootstrap target (target_precision = "bf16") against fp32, same networks
    state, dtype = td3_bf16.noise_gen.get_state(), td3_bf16.target_dtype
    y_td3 = td3_bf16.target_values(b)
    td3_bf16.noise_gen.set_state(state)
    td3_bf16.target_dtype = torch.float32
    y_td3_fp32 = td3_bf16.target_values(b)
    td3_bf16.target_dtype = dtype
    print(f"TD3 target, ours {str(dtype)[6:]} vs fp32 (max |dy| / max |y|): "
          f"{rel_error(y_td3, y_td3_fp32):.1e} (required < 1e-2)")

    # TD3 bf16 training against fp32: both from the same state (50 shared fp32 updates, so
    # that Adam's step is not the sign-like first one), one update on the same fixed batch
    check = make_agent(obs_dim, act_dim, td3_cfg, seed=1)
    check_rng = np.random.default_rng(1)
    for _ in range(50):
        check.update(buf.sample(BATCH, check_rng))
    state, fixed = check.state_tensors(), buf.sample(BATCH, check_rng)
    deltas, grads = {}, {}
    for precision in ("fp32", "bf16"):
        agent = make_agent(obs_dim, act_dim, dataclasses.replace(
            td3_cfg, train_precision=precision), seed=1)
        agent.load_state_tensors(state)
        nets = [agent.actor, *agent.critics]
        before = torch.cat([p.detach().reshape(-1) for n in nets for p in n.parameters()])
        agent.update(fixed)  # update 51: critics, actor and targets all step
        after = torch.cat([p.detach().reshape(-1) for n in nets for p in n.parameters()])
        deltas[precision] = after - before
        grads[precision] = torch.cat([agent.flat_critics.grad, agent.flat_actor.grad])
    print(f"TD3 one update, bf16 vs fp32 training, same state and batch: relative distance "
          f"of the weight change |dw_bf16 - dw_fp32| / |dw_fp32| "
          f"{float((deltas['bf16'] - deltas['fp32']).norm() / deltas['fp32'].norm()):.1e}, of "
          f"the gradients {float((grads['bf16'] - grads['fp32']).norm() / grads['fp32'].norm()):.1e}"
          f" (required < 0.1)")

    contenders = {
        "SD3 (a) authors' formulation, fp32": (lambda: authors.train(
            sd3.batch_to_tensors(buf.sample(BATCH, rng))), 6),
        f"SD3 ours (default: bf16 tgt, {sd3_training} train)": (
            lambda: sd3.update(buf.sample(BATCH, rng)), 20),
        "SD3 ours, fp32 targets": (lambda: sd3_fp32.update(buf.sample(BATCH, rng)), 10),
        "SD3 ours, autograd fp32 training": (
            lambda: sd3_autograd.update(buf.sample(BATCH, rng)), 20),
        "TD3 (b) Stable-Baselines3": (lambda: sb3.train(gradient_steps=1, batch_size=BATCH), 60),
        f"TD3 ours (default: {default_precision} training)": (
            lambda: td3_default.update(buf.sample(BATCH, rng)), 60),
        "TD3 ours, fused, fp32 training": (lambda: td3.update(buf.sample(BATCH, rng)), 60),
        "TD3 ours, fused, fp32, bf16 targets": (lambda: td3_bf16.update(buf.sample(BATCH, rng)), 60),
        "TD3 ours, autograd, fp32 targets": (
            lambda: td3_autograd.update(buf.sample(BATCH, rng)), 60),
    }
    for fn, _ in contenders.values():  # warm-up: allocations, oneDNN primitive caches
        for _ in range(3):
            fn()
    times: dict[str, list[float]] = {name: [] for name in contenders}
    cpu: dict[str, list[float]] = {name: [] for name in contenders}
    start = time.perf_counter()
    rounds = 0
    while rounds < args.rounds:
        for name, (fn, n) in contenders.items():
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
    print(f"\n{'contender':42s} {'ms/update':>10s} {'updates/s':>10s} {'speed-up':>9s} "
          f"{'CPU ms':>8s} {'CPU speed-up':>12s}")
    refs = {"SD3": "SD3 (a) authors' formulation, fp32", "TD3": "TD3 (b) Stable-Baselines3"}
    for name, value in ms.items():
        ratio = ms[refs[name[:3]]] / value
        cpu_ratio = cpu_ms[refs[name[:3]]] / cpu_ms[name]
        print(f"{name:42s} {value:10.2f} {1e3 / value:10.1f} {ratio:8.2f}x "
              f"{cpu_ms[name]:8.2f} {cpu_ratio:11.2f}x")
    sd3, td3_name = (f"SD3 ours (default: bf16 tgt, {sd3_training} train)",
                     f"TD3 ours (default: {default_precision} training)")
    print(f"\nSD3 ours vs (a): {ms[refs['SD3']] / ms[sd3]:.2f}x (target >= 4x); TD3 ours vs "
          f"(b): {ms[refs['TD3']] / ms[td3_name]:.2f}x (target >= 2x) [CPU time: "
          f"{cpu_ms[refs['SD3']] / cpu_ms[sd3]:.2f}x, {cpu_ms[refs['TD3']] / cpu_ms[td3_name]:.2f}x]; "
          f"{rounds} rounds in {time.perf_counter() - start:.0f} s, "
          f"load {os.getloadavg()[0]:.2f}")
    fp32_name = "TD3 ours, fused, fp32 training"
    print(f"TD3 fp32 training (SB3's arithmetic) vs (b): {ms[refs['TD3']] / ms[fp32_name]:.2f}x "
          f"[CPU time: {cpu_ms[refs['TD3']] / cpu_ms[fp32_name]:.2f}x]")


if __name__ == "__main__":
    main()
