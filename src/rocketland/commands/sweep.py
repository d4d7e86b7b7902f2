"""``rocketland sweep``: many recipes and seeds at once, through Ray, resumable as a whole.

Examples::

    rocketland sweep --config configs/ppo_rocket.toml --seeds 0 1 2 --out sweeps/ppo
    rocketland sweep --config a.toml --config b.toml --seeds 0 1 --set run.total_steps=1e6 --out sweeps/ab
    rocketland sweep --config a.toml --seeds 0 1 --set agent.gamma=0.99 --set agent.gamma=0.995 --out sweeps/g
    rocketland sweep ... --address ray://head:10001          # an existing Ray cluster

Rerun the same command after a crash or Ctrl-C: finished runs are skipped, the others resume
from their checkpoints. Then ``rocketland report --sweep DIR``.
"""

from __future__ import annotations

import argparse
import sys


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sweep", help="train every (recipe, seed, --set) combination through Ray (resumable)",
        description="Train every combination of --config recipe, --seeds seed and --set value as an "
        "ordinary training run in OUT/runs/<group>/seed<S>, one Ray task per run (one core each by "
        "default). OUT/sweep.json lists every run with its status. Rerunning the same command skips "
        "finished runs and resumes the others from their checkpoints. Needs the sweep extra: "
        "pip install 'rocketland[sweep]'.")
    p.add_argument("--config", action="append", required=True, metavar="FILE.toml",
                   help="a training recipe (as for rocketland train); repeatable")
    p.add_argument("--seeds", type=int, nargs="+", required=True, metavar="S",
                   help="training seeds, each in [0, 2147483647]")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a recipe value, e.g. agent.gamma=0.99, run.total_steps=1e6, "
                   "agent.hidden_sizes=[64,64], env_kwargs.observation=field (a TOML value; a bare "
                   "word is a string). A key given once applies to every run; a key given several "
                   "times is a grid axis (one group of runs per value)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="sweep folder: new, empty, or this sweep's own (to resume it)")
    p.add_argument("--address", metavar="ADDR", default=None,
                   help="an existing Ray cluster (e.g. auto, ray://host:10001); default: a local Ray "
                   "instance on this machine. OUT must be on a file system every node sees")
    p.add_argument("--num-cpus", type=int, default=None, metavar="N",
                   help="cores of the local Ray instance (default: every core)")
    p.add_argument("--cpus-per-run", type=int, default=1, metavar="N",
                   help="cores Ray reserves for each run, in [1, 1024] (default 1); also the torch "
                   "threads of a recipe that leaves run.num_threads at 0")
    p.add_argument("--max-retries", type=int, default=2, metavar="N",
                   help="times Ray restarts a run whose worker died, in [0, 100] (default 2); the "
                   "restart resumes from the run's checkpoint. An error raised by the run is not retried")
    p.add_argument("--force", action="store_true",
                   help="accept an OUT planned otherwise: runs whose configuration differs start over")
    p.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard event files")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from rocketland import sweep

    try:
        data = sweep.run_sweep(args.config, args.seeds, args.out, overrides=args.overrides,
                               address=args.address, num_cpus=args.num_cpus,
                               cpus_per_run=args.cpus_per_run, max_retries=args.max_retries,
                               force=args.force, progress=not args.no_progress,
                               tensorboard=not args.no_tensorboard)
    except (sweep.MissingExtra, sweep.Busy) as exc:
        print(f"rocketland sweep: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted; rerun the same command to resume (manifest: {sweep.manifest_path(args.out)})",
              file=sys.stderr)
        return 130
    print(sweep.format_manifest(data))
    failed = data["counts"]["failed"]
    if failed:
        print(f"rocketland sweep: {failed} run(s) failed (errors in {sweep.manifest_path(args.out)}); "
              "rerun the same command to retry them", file=sys.stderr)
        return 1
    print(f"report: rocketland report --sweep {args.out}", file=sys.stderr)
    return 0
