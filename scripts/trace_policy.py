"""Trace a controller's final descent next to the tracking field: altitude, position, velocity,
the field's velocity v_track and the action, once a second below --below m and every step in
the last second. The diagnosis behind docs/results.md, "What did learning alone with the 16-env
off-policy trainer reach?" (an SD3 policy learned alone lowered its throttle in the last 20 m).

    .venv/bin/python scripts/trace_policy.py src/rocketland/policies/sd3-dagger.json [--cases 2]
    .venv/bin/python scripts/trace_policy.py gfold
"""

from __future__ import annotations

import argparse
import tomllib

import rocketland  # noqa: F401  (registers the env)
from rocketland.envs import LandingConfig, LandingTask
from rocketland.evaluation import GuidanceController, evaluation_cases, load_policy_controller, run_episode


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy", help="a policy file, or 'gfold'")
    p.add_argument("--config", default="configs/experiments/sd3-pure-rl.toml", help="whose field (reward) to show")
    p.add_argument("--cases", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--below", type=float, default=600.0, help="m: trace below this altitude")
    args = p.parse_args()
    with open(args.config, "rb") as fh:
        env_kwargs = {k: v for k, v in tomllib.load(fh).get("env_kwargs", {}).items() if k != "initial"}
    task = LandingTask(LandingConfig.from_kwargs(**env_kwargs))
    controller = (GuidanceController(env_kwargs=env_kwargs) if args.policy == "gfold"
                  else load_policy_controller(args.policy))
    for case in evaluation_cases(args.cases, seed=args.seed):
        episode = run_episode(controller, case)
        rec, states, actions = episode.record, episode.trajectory["state"], episode.trajectory["action"]
        print(f"{rec['end_reason']}: miss {rec['landing_error']:.1f} m, touchdown velocity "
              f"{[round(v, 1) for v in rec['touchdown_velocity']]} m/s")
        v_track = task.tracking_velocity(states[:, :6])  # position and velocity columns suffice
        last = len(actions)
        for i in range(last):
            s = states[i]
            if s[1] < args.below and (i % 10 == 0 or i >= last - 10):
                print(f"  t {episode.trajectory['time'][i]:5.1f}  y {s[1]:7.1f}  x {s[0]:6.1f}  z {s[2]:6.1f}  "
                      f"v ({s[3]:6.1f}, {s[4]:6.1f}, {s[5]:6.1f})  v_track ({v_track[i, 0]:5.1f}, "
                      f"{v_track[i, 1]:6.1f}, {v_track[i, 2]:5.1f})  action {actions[i].round(2)}")


if __name__ == "__main__":
    main()
