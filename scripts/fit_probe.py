"""How well an actor of a given shape fits the teacher's labels: least squares on a run's
saved labels (a checkpoint's ``replay.npz``: ``teacher_obs`` / ``teacher_actions``), 10 % of
the rows held out, held-out MSE per action and per altitude band. The fit table of
docs/results.md, "How do the imitation clones learn...?" (held-out rows come from the same flights as the rest, so
the figures are indicative)::

    .venv/bin/python scripts/fit_probe.py RUN/checkpoints/step_*/replay.npz --hidden 256 256 --steps 30000 --cosine
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from rocketland.agents.networks import Actor
from rocketland.envs.task import POSITION_SCALE
from rocketland.imitation import fit_actors

BANDS_M = ((0, 10), (10, 50), (50, 200), (200, 1000), (1000, 3000))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("replay", help="a checkpoint's replay.npz holding teacher labels")
    p.add_argument("--hidden", type=int, nargs="+", default=[128, 128])
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--cosine", action="store_true", help="decay the step size to 0")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    data = np.load(args.replay)
    obs, act = data["teacher_obs"], data["teacher_actions"]
    perm = np.random.default_rng(args.seed).permutation(len(obs))
    held, train = perm[: len(obs) // 10], perm[len(obs) // 10:]
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    actor = Actor(obs.shape[1], act.shape[1], args.hidden)
    fit_actors([actor], obs[train], act[train], args.steps, args.lr, 256, gen,
               "cosine" if args.cosine else "constant")  # the DAgger phase's own refit
    with torch.no_grad():
        err = (actor(torch.as_tensor(obs[held])) - torch.as_tensor(act[held])).numpy() ** 2
    altitude = obs[held, 1] * POSITION_SCALE[1]
    print(f"actor {args.hidden}, {args.steps} steps, lr {args.lr}{' cosine' if args.cosine else ''}, "
          f"{len(train)} labels: held-out MSE {err.mean():.4f}, per action {err.mean(0).round(4)}")
    for lo, hi in BANDS_M:
        band = (altitude >= lo) & (altitude < hi)
        if band.any():
            print(f"  {lo:5d}-{hi:5d} m ({band.sum():6d} rows): {err[band].mean(0).round(3)}")


if __name__ == "__main__":
    main()
