"""``rocketland train``: train DDPG, TD3 or SD3; resumable, with progress bar and logs.

Examples::

    rocketland train --algo sd3 --seed 0 --run-dir runs/sd3-s0
    rocketland train --algo td3 --config my.toml --seed 1 --run-dir runs/td3-s1 --total-steps 2e6
    rocketland train --run-dir runs/sd3-s0 --resume            # continue after an interruption
    rocketland train --algo sd3 --env Pendulum-v1 --total-steps 20000 --run-dir runs/pend
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from rocketland.agents.config import ALGOS, validate
from rocketland.config import config_from_dict, load_config


def _steps(text: str) -> int:
    """Accept 3000000, 3_000_000 or 3e6."""
    try:
        value = float(text.replace("_", ""))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number of steps: {text!r}") from exc
    if not value.is_integer() or value < 1:
        raise argparse.ArgumentTypeError(f"steps must be a positive integer, got {text!r}")
    return int(value)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "train", help="train a DDPG/TD3/SD3/PPO agent (resumable)",
        description="Train an agent (DDPG, TD3, SD3 or PPO). Logs go to RUN_DIR/metrics.csv and "
        "RUN_DIR/tb (TensorBoard); checkpoints to RUN_DIR/checkpoints; the final policy to "
        "RUN_DIR/policy.json + policy.safetensors. Ctrl-C and re-run with --resume.")
    p.add_argument("--algo", choices=ALGOS, help="algorithm (default: sd3, or the config's)")
    p.add_argument("--config", metavar="FILE.toml", help="TOML config: preset, [agent], [run], "
                   "[env_kwargs] tables (see docs/agents.md)")
    p.add_argument("--seed", type=int, help="run seed (default 0, or the config's)")
    p.add_argument("--run-dir", required=True, metavar="DIR", help="output directory")
    p.add_argument("--total-steps", type=_steps, metavar="N", help="environment steps")
    p.add_argument("--env", metavar="ID", help="gymnasium id (default "
                   "rocketland/RocketLanding-v0)")
    p.add_argument("--num-envs", type=int, metavar="N", help="parallel environments")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), help="torch device")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in DIR from its latest checkpoint (its saved config "
                   "is used; only --total-steps may change)")
    p.add_argument("--init-policy", metavar="FILE.json",
                   help="warm start: the networks of this policy file (e.g. a shipped one) "
                   "instead of a random init; buffer and optimiser start empty (run.init_policy)")
    p.add_argument("--force", action="store_true",
                   help="start a new run in a DIR that holds outputs of an earlier run without a "
                   "checkpoint (policy.json, metrics.csv, ...), removing them first")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from rocketland.training import make_trainer, resume_trainer

    progress = not args.no_progress
    if args.resume:
        ignored = [flag for flag, value in (("--algo", args.algo), ("--config", args.config),
                                            ("--seed", args.seed), ("--env", args.env),
                                            ("--num-envs", args.num_envs),
                                            ("--device", args.device),
                                            ("--init-policy", args.init_policy)) if value is not None]
        if args.force:
            ignored.append("--force")
        if ignored:
            raise ValueError(f"--resume continues the saved configuration; drop {', '.join(ignored)}")
        trainer = resume_trainer(args.run_dir, total_steps=args.total_steps, progress=progress)
    else:
        cfg = load_config(args.config, args.algo) if args.config else config_from_dict({}, args.algo)
        overrides = {"seed": args.seed, "total_steps": args.total_steps, "env_id": args.env,
                     "num_envs": args.num_envs, "device": args.device,
                     "init_policy": args.init_policy}
        cfg.run = dataclasses.replace(cfg.run, **{k: v for k, v in overrides.items()
                                                   if v is not None})
        validate(cfg.run)
        trainer = make_trainer(cfg, args.run_dir, progress=progress, force=args.force)
    cfg = trainer.cfg
    agent = trainer.agent
    arithmetic = "" if not hasattr(agent, "dtype") else (
        f", updates in {str(agent.dtype)[6:]} (agent.precision = {cfg.agent.precision!r})")
    print(f"rocketland train: {cfg.agent.algo} on {cfg.run.env_id}, seed {cfg.run.seed}, "
          f"{cfg.run.total_steps} steps, device {trainer.device}, {trainer.num_threads} torch "
          f"threads{arithmetic} -> {args.run_dir}", file=sys.stderr)
    try:
        summary = trainer.train()
    except KeyboardInterrupt:
        print(f"\ninterrupted; continue with: rocketland train --run-dir {args.run_dir} --resume "
              "(from the latest checkpoint)", file=sys.stderr)
        return 130
    print(json.dumps(summary, indent=2))
    return 0
