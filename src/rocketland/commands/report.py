"""``rocketland report``: a sweep's (or some runs') final policies on the same Table-2 cases,
with rliable's interval estimates per recipe.

Examples::

    rocketland report --sweep sweeps/ppo                     # writes sweeps/ppo/report/
    rocketland report --runs runs/sd3-s0 runs/sd3-s1 runs/td3-s0 runs/td3-s1 --out report-sd3-td3
    cd src/rocketland/policies && rocketland report --out ~/report-shipped \
        --policies td3.json td3_seed1.json td3_seed2.json ppo.json ppo_seed1.json ppo_seed2.json
"""

from __future__ import annotations

import argparse
import sys


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "report", help="fly a sweep's final policies on the same cases; C1, miss and fuel with "
                       "IQM and 95 %% bootstrap intervals (rliable)",
        description="Fly every finished run's policy on the same seeded Table-2 cases; per group "
        "(a sweep's recipe with its overrides; for --runs, runs whose configurations differ only in "
        "the seed; for --policies, the algorithm of each file's training record) print and write "
        "the C1 rate, mean miss and fuel ratio as mean, IQM and 95 %% "
        "stratified-bootstrap interval (rliable), a performance profile, learning curves and "
        "report.json. An ordering is stated only where intervals separate. Needs the sweep extra: "
        "pip install 'rocketland[sweep]'.")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--sweep", metavar="DIR", help="a folder written by rocketland sweep")
    source.add_argument("--runs", nargs="+", metavar="RUN_DIR", help="finished training run directories")
    source.add_argument("--policies", nargs="+", metavar="FILE.json",
                        help="policy files with their training record (shipped or exported), "
                        "grouped by algorithm")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="report folder (default: DIR/report for --sweep; required with --runs and "
                   "--policies): new, "
                   "empty, or with --force an earlier report, then replaced whole")
    p.add_argument("--force", action="store_true", help="replace an earlier report at --out")
    p.add_argument("--episodes", type=int, default=100, help="cases, in [1, 10000] (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cases, >= 0 (default 0)")
    p.add_argument("--reps", type=int, default=10_000,
                   help="bootstrap resamples, in [100, 1000000] (default 10000)")
    p.add_argument("--bootstrap-seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    p.add_argument("--policy-env", action="store_true",
                   help="fly policies whose env_kwargs change the physics in their own env (as evaluate)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes for the per-case fuel optimum (default: every core)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from rocketland import report
    from rocketland.sweep import MissingExtra

    if (args.runs or args.policies) and args.out is None:
        raise ValueError(f"--out is required with {'--runs' if args.runs else '--policies'}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    missing: list[str] = []
    if args.sweep:
        runs, missing = report.sweep_runs(args.sweep)
        out = args.out or report.default_out(args.sweep)
        source = {"sweep": str(args.sweep)}
    elif args.runs:
        runs = report.listed_runs(args.runs)
        out = args.out
        source = {"runs": [str(r) for r in args.runs]}
    else:
        runs = report.policy_runs(args.policies)
        out = args.out
        source = {"policies": [str(p) for p in args.policies]}
    report.check_out(out, args.force)  # before any case is flown
    if missing:
        print(f"rocketland report: not finished, left out: {', '.join(missing)}", file=sys.stderr)
    try:
        data, result = report.build_report(
            runs, episodes=args.episodes, case_seed=args.seed, reps=args.reps,
            bootstrap_seed=args.bootstrap_seed, policy_env=args.policy_env, progress=not args.quiet,
            workers=args.workers, missing=missing, source=source)
    except MissingExtra as exc:
        print(f"rocketland report: error: {exc}", file=sys.stderr)
        return 2
    paths = report.write_report(data, result, runs, out, force=args.force, figures=not args.no_figures)
    print(report.format_report(data), end="")
    print(f"written: {paths['json'].parent}", file=sys.stderr)
    return 0
