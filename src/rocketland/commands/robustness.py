"""``rocketland robustness``: every shipped controller in every disturbance scenario and level."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def add_parser(subparsers) -> None:
    from rocketland.envs.disturbances import SCENARIOS
    from rocketland.robustness import DEFAULT_CASES

    p = subparsers.add_parser(
        "robustness", help="fly every controller nominally and under each disturbance scenario and level",
        description="Fly each controller on the same seeded cases, nominally and in every named "
                    f"scenario ({', '.join(SCENARIOS)}) at levels 1-3 (docs/robustness.md); write "
                    "robustness.json, robustness.md (the table), robustness.csv and robustness.png "
                    "(C1 against severity) to --out.")
    p.add_argument("--controller", action="append", metavar="NAME",
                   help="a shipped policy or gfold; repeatable. Default: every shipped controller")
    p.add_argument("--policy", action="append", metavar="PATH", default=[],
                   help="a policy.json (or its run directory); repeatable")
    p.add_argument("--cases", type=int, default=DEFAULT_CASES,
                   help=f"cases per condition, 1 to 10000 (default {DEFAULT_CASES}: the guidance "
                        "controller's ~2-4 s per case sets the run's length)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cases and their disturbances, >= 0 (default 0)")
    p.add_argument("--scenario", action="append", metavar="NAME[:LEVEL]",
                   help="a scenario (all three levels) or one level; repeatable. Default: all")
    p.add_argument("--out", type=Path, default=Path("robustness"),
                   help="output directory (default ./robustness): new, empty, or with --force an earlier "
                        "robustness run's")
    p.add_argument("--force", action="store_true", help="replace an earlier robustness run at --out")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes for the guidance episodes (default: every core)")
    p.add_argument("--no-figures", action="store_true", help="skip robustness.png")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rocketland import robustness
    from rocketland.commands.evaluate import check_run_options, load_controllers

    # every check before any case is flown
    check_run_options("--cases", args.cases, args.seed, args.workers)
    plan = robustness.conditions(args.scenario)
    out = robustness.check_output_dir(args.out, args.force)
    controllers = load_controllers(args.controller, args.policy)
    start = time.perf_counter()
    print(f"{len(controllers)} controllers x {len(plan)} conditions x {args.cases} cases", flush=True)
    data = robustness.run_robustness(controllers, cases=args.cases, seed=args.seed, scenarios=args.scenario,
                                     workers=args.workers, progress=not args.quiet)
    data["wall_clock_s"] = round(time.perf_counter() - start, 1)
    paths = robustness.write_outputs(data, out, figure=not args.no_figures)
    print(robustness.format_table(data))
    print(f"written: {', '.join(str(p) for p in paths)} ({data['wall_clock_s']:.0f} s)")
    return 0

