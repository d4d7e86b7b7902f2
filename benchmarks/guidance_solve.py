"""Convex-guidance timing and landing benchmark.

    .venv/bin/python benchmarks/guidance_solve.py                 # solve times of one landing
    .venv/bin/python benchmarks/guidance_solve.py --landings 100  # + landings, fuel ratios

Prints the cold build time of the re-solved program (canonicalisation + first solve), the
median / p90 time of one re-solve (one convex program: parameter update + Clarabel) over the
re-solves of the landings flown, the time of one whole re-plan (the edge search: several
re-solves), and, with ``--landings``, the landing statistics in the full 6-DOF env (drag, J2,
Earth rotation on) against the per-case fuel optimum. ``--json PATH`` writes all of it.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from rocketland.guidance.controller import ControllerSettings
from rocketland.guidance.evaluation import evaluate_gfold
from rocketland.guidance.fuel_optimal import PowerDescentProgram


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--landings", type=int, default=1,
                        help="seeded Table-2 landings to fly (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="first env seed (default 0)")
    parser.add_argument("--thrust-error", type=float, default=0.0,
                        help="unmodelled thrust error, e.g. -0.03 (default 0)")
    parser.add_argument("--json", default=None, help="write the results to this file")
    parser.add_argument("--verbose", action="store_true", help="print every landing")
    args = parser.parse_args()
    if args.landings < 1:
        parser.error("--landings must be >= 1")

    nodes = ControllerSettings().nodes
    t0 = time.perf_counter()
    PowerDescentProgram(nodes)  # a fresh build (the controller's cached one is separate)
    cold_build = time.perf_counter() - t0

    t0 = time.perf_counter()
    summary, results, solve_times = evaluate_gfold(
        cases=args.landings, seed=args.seed, thrust_error=args.thrust_error,
        verbose=args.verbose)
    wall = time.perf_counter() - t0
    solves = np.array(solve_times) * 1e3
    replans = sum(r.replans for r in results)

    print(f"machine: {platform.processor() or platform.machine()}, python "
          f"{platform.python_version()}")
    print(f"program: {nodes} intervals; cold build (canonicalise + first solve): "
          f"{cold_build * 1e3:.0f} ms")
    print(f"re-solves: {solves.size} over {args.landings} landing(s): median "
          f"{np.median(solves):.1f} ms, p90 {np.percentile(solves, 90):.1f} ms, "
          f"max {solves.max():.1f} ms")
    print(f"re-plans: {replans / args.landings:.1f} per landing, "
          f"{solves.size / max(replans, 1):.1f} solves each (edge search)")
    print(f"wall time per landing (controller + env + optimum): {wall / args.landings:.2f} s")
    print(f"landings: {summary['success_c1']}/{summary['cases']} meet C1, "
          f"{summary['success_5m']} inside +-5 m; mean landing error "
          f"{summary['mean_landing_error_m']:.2f} m (max {summary['max_landing_error_m']:.2f})")
    print(f"propellant: median {summary['median_propellant_kg']:.0f} kg; ratio to the per-case "
          f"optimum median {summary['median_fuel_ratio']:.3f}, max "
          f"{summary['max_fuel_ratio']:.3f}")
    print(f"end reasons: {summary['end_reasons']}; landings that used the fallback law: "
          f"{summary['cases_with_fallback']}")
    if args.json:
        record = {
            "nodes": nodes, "cold_build_ms": cold_build * 1e3,
            "resolve_ms": {"median": float(np.median(solves)),
                           "p90": float(np.percentile(solves, 90)),
                           "max": float(solves.max()), "count": int(solves.size)},
            "solves_per_landing": solves.size / args.landings,
            "replans_per_landing": replans / args.landings,
            "summary": summary, "thrust_error": args.thrust_error, "seed": args.seed,
            "landings": [r.__dict__ for r in results],
        }
        with open(args.json, "w") as fh:
            json.dump(record, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
