"""Score controllers with a *training* reward (not the evaluation's): per-episode sums of the
reward terms on seeded Table-2 cases. A sanity check of a reward design (does the guidance
baseline score far above simple policies?) and a diagnosis of a trained policy.

    .venv/bin/python scripts/reward_probe.py                       # gfold + constant throttles
    .venv/bin/python scripts/reward_probe.py --policy src/rocketland/policies/sd3-dagger.json

The reward is the ``[env_kwargs].reward`` of ``--config`` (default
configs/experiments/sd3-pure-rl.toml, the tracking-field reward); starts are Table 2
(the config's curriculum is dropped).
"""

from __future__ import annotations

import argparse
import tomllib

import numpy as np

import rocketland  # noqa: F401  (registers the env)
from rocketland.evaluation import GuidanceController, evaluation_cases, load_policy_controller, run_episode


class ConstantAction:
    def __init__(self, action, env_kwargs):
        self.action, self.name, self.env_kwargs = np.asarray(action, float), f"constant {action}", env_kwargs

    def reset(self, info):
        pass

    def act(self, obs, info):
        return self.action


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/experiments/sd3-pure-rl.toml")
    p.add_argument("--policy", help="score this policy instead of gfold and constant throttles")
    p.add_argument("--cases", type=int, default=6)
    p.add_argument("--seed", type=int, default=123)
    args = p.parse_args()
    with open(args.config, "rb") as fh:
        env_kwargs = tomllib.load(fh).get("env_kwargs", {})
    env_kwargs = {k: v for k, v in env_kwargs.items() if k != "initial"}
    if args.policy:
        controller = load_policy_controller(args.policy)
        controller.env_kwargs = {**controller.env_kwargs, "reward": env_kwargs.get("reward", {})}
        controllers = [controller]
    else:
        controllers = [GuidanceController(env_kwargs=env_kwargs)] + [
            ConstantAction([t, 0.0, 0.0], env_kwargs) for t in (1.0, 0.0, -1.0, 0.6)]
    for c in controllers:
        returns, terms = [], {}
        for case in evaluation_cases(args.cases, seed=args.seed):
            rec = run_episode(c, case).record
            returns.append(rec["episode_return"])
            for k, v in rec["reward_terms_sum"].items():
                terms[k] = terms.get(k, 0.0) + v / args.cases
        print(f"{c.name:>20}: return {min(returns):8.1f} .. {max(returns):8.1f}  mean terms "
              + ", ".join(f"{k} {v:.1f}" for k, v in terms.items() if v))


if __name__ == "__main__":
    main()
