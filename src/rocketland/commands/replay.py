"""``rocketland replay``: one landing drawn to an MP4 or a GIF.

Examples::

    rocketland evaluate --out results
    rocketland replay --results results --controller sd3 --case 25 --out landing.mp4
    rocketland replay --controller gfold --case 3 --seed 0 --out gfold.gif --stride 3
    rocketland replay --policy runs/sd3/policy.json --case 0 --out mine.mp4
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from rocketland import shipped


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "replay", help="draw one landing (from an evaluation's trajectories.npz, or flown now) to .mp4 or .gif",
        description="Draw one landing frame by frame: the 3-D trajectory so far, the rocket at its true "
                    "attitude, the plume (thrust and gimbal), telemetry (altitude, speed, throttle, gimbal, "
                    "propellant), the landing zone and, at the end, C1 met or missed. The flight comes from "
                    "--results DIR (written by `rocketland evaluate`), or is flown now on case N of the "
                    "seeded Table-2 cases (`rocketland evaluate --seed S`) by --controller or --policy.")
    p.add_argument("--results", type=Path, metavar="DIR",
                   help="an evaluation's output directory (results.json + trajectories.npz)")
    p.add_argument("--controller", metavar="NAME",
                   help="with --results: which of its controllers (needed when it holds several); "
                        f"without: fly {', '.join(shipped.SHIPPED_POLICIES)} (shipped policies) "
                        f"or {shipped.GUIDANCE} (guidance baseline)")
    p.add_argument("--policy", metavar="PATH", help="fly a policy.json (or its run directory)")
    p.add_argument("--case", type=int, default=0, help="case index (default 0)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the case generator when flying now (default 0; with --results the "
                        "results' own seed)")
    p.add_argument("--out", required=True, type=Path, metavar="FILE", help="landing.mp4 or landing.gif")
    p.add_argument("--fps", type=int, default=10, help="frames per second of the file (default 10)")
    p.add_argument("--stride", type=int, default=1,
                   help="draw every STRIDE-th control period (default 1: every 0.1 s, real time at 10 fps)")
    p.add_argument("--size", default="800x450", metavar="WxH", help="frame size in pixels (default 800x450)")
    p.add_argument("--hold", type=float, default=1.5, help="seconds the last frame stays (default 1.5)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from rocketland import replay

    size = replay.parse_size(args.size)
    replay.check_options(args.out, fps=args.fps, stride=args.stride, size=size, hold=args.hold, force=args.force)
    start = time.perf_counter()
    if args.results is not None:
        if args.policy is not None:
            raise ValueError("--policy flies a new landing; with --results pick a controller with --controller")
        if args.seed is not None:
            raise ValueError("--seed applies when flying now; --results replays its own cases")
        flight = replay.flight_from_results(args.results, args.case, args.controller)
    else:
        if args.controller is None and args.policy is None:
            raise ValueError("give --results DIR, --controller NAME or --policy PATH")
        if args.controller is not None and args.policy is not None:
            raise ValueError("give one of --controller or --policy")
        flight = replay.fly(args.controller, args.policy, args.case, 0 if args.seed is None else args.seed)
    info = replay.write_animation(flight, args.out, fps=args.fps, stride=args.stride, size=size, hold=args.hold,
                                  force=args.force, progress=not args.quiet)
    verdict = "C1 met" if flight.record.get("success") else f"C1 missed ({flight.record.get('end_reason')})"
    print(f"{info['path']}: {info['frames']} frames {size[0]}x{size[1]}, {info['bytes'] / 1e6:.2f} MB; "
          f"{flight.name} case {flight.case}, {info['duration_s']:.1f} s of flight at x{info['playback']:.2g} "
          f"real time; {verdict} ({time.perf_counter() - start:.0f} s)")
    return 0
