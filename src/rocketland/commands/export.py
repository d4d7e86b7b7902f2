"""``rocketland export-policy``: a deployable policy file from a run's latest checkpoint.

Examples::

    rocketland export-policy --run-dir runs/sd3-s0 --out my_policies/sd3.json
    rocketland evaluate --policy my_policies/sd3.json

Safe on a run that is still training: only the verified checkpoint and the metrics rows
it covers are read.
"""

from __future__ import annotations

import argparse


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "export-policy", help="write a policy file from a training run's latest checkpoint",
        description="Write OUT (.json) + its .safetensors weights with the record of how it was "
        "trained (config, seed, episodes, env steps, wall-clock, machine), and OUT_progress.csv "
        "with the run's episodic returns up to the checkpoint (Fig. 3).")
    p.add_argument("--run-dir", required=True, metavar="DIR", help="training run directory")
    p.add_argument("--out", required=True, metavar="FILE.json", help="policy file to write")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from rocketland.training import export_policy

    path = export_policy(args.run_dir, args.out)
    print(f"policy: {path}")
    return 0
