"""Rocket-steps per second of the batched RK4 path, and its ratio to solve_ivp.

Run: ``.venv/bin/python benchmarks/physics_throughput.py``

The comparison integrates *the same derivative* (``RocketModel.derivative``) one rocket and one
control step at a time with ``scipy.integrate.solve_ivp`` (RK45), the way public rocket-landing
environments step their dynamics. Ratios, not absolute seconds, are what to compare: the
machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from rocketland.physics import RocketModel, initial_state


def sample_states(n: int, rng: np.random.Generator) -> np.ndarray:
    return np.stack([
        initial_state([rng.uniform(-500, 500), 2500.0, rng.uniform(-500, 500)],
                      [rng.uniform(-5, 5), -230.0, rng.uniform(-5, 5)],
                      euler_deg=[rng.uniform(-95, -85), rng.uniform(-5, 5), 0.0])
        for _ in range(n)])


def batched_rate(model: RocketModel, n: int, dt: float, min_seconds: float) -> float:
    rng = np.random.default_rng(0)
    x = sample_states(n, rng)
    u = model.vehicle.action_to_control(rng.uniform(-1, 1, size=(n, 3)))
    out = np.empty_like(x)
    model.step_unchecked(x, u, dt, 1, out)  # compile / warm up
    steps, start = 0, time.perf_counter()
    while True:
        for _ in range(10):
            model.step_unchecked(x, u, dt, 1, out)
        steps += 10
        elapsed = time.perf_counter() - start
        if elapsed > min_seconds:
            return steps * n / elapsed


def solve_ivp_rate(model: RocketModel, dt: float, n_steps: int) -> float:
    rng = np.random.default_rng(0)
    x = sample_states(1, rng)[0]
    u = model.vehicle.action_to_control(np.array([0.8, 0.1, -0.1]))
    start = time.perf_counter()
    for _ in range(n_steps):
        sol = solve_ivp(lambda t, y: model.derivative(y, u), (0.0, dt), x, method="RK45",
                        rtol=1e-6, atol=1e-6)
        x = sol.y[:, -1]
        x[6:10] /= np.linalg.norm(x[6:10])
    return n_steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=0.1)
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    args = parser.parse_args()
    model = RocketModel()
    reference = solve_ivp_rate(model, args.dt, 200)
    print(f"solve_ivp (RK45, one rocket per call): {reference:,.0f} rocket-steps/s")
    print(f"{'N':>6} {'rocket-steps/s':>16} {'x solve_ivp':>12}")
    for n in (1, 64, 1024, 4096):
        rate = batched_rate(model, n, args.dt, args.seconds)
        print(f"{n:>6} {rate:>16,.0f} {rate / reference:>12,.0f}")
    print("targets: >= 1,000,000 rocket-steps/s at N = 4096 and >= 100x solve_ivp")


if __name__ == "__main__":
    main()
