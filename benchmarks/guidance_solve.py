"""Convex-guidance timing and landing benchmark.

    .venv/bin/python benchmarks/guidance_solve.py                 # solve times of one landing
    .venv/bin/python benchmarks/guidance_solve.py --landings 100  # + landings, fuel ratios

Prints the cold build time of the re-solved program (canonicalisation + first solve), the
median / p90 time of one re-solve (one convex program: parameter update + Clarabel) over the
re-solves of the landings flown, the re-plans per landing, and the landing statistics of the
guidance controller on the seeded Table-2 cases of ``rocketland evaluate --seed SEED`` in the
full 6-DOF env (drag, J2, Earth rotation on) against the per-case fuel optimum. The landings
fly one after the other in this process (``rocketland evaluate`` spreads them over a process
pool), so every re-solve is timed. ``--json PATH`` writes all of it.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from rocketland import evaluation
from rocketland.guidance.controller import ControllerSettings
from rocketland.guidance.fuel_optimal import PowerDescentProgram


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--landings", type=int, default=1,
                        help="seeded Table-2 landings to fly (default 1)")
    parser.add_argument("--seed", type=int, default=0,
                        help="the cases' seed, as in rocketland evaluate --seed (default 0)")
    parser.add_argument("--json", default=None, help="write the results to this file")
    args = parser.parse_args()
    if args.landings < 1:
        parser.error("--landings must be >= 1")

    nodes = ControllerSettings().nodes
    t0 = time.perf_counter()
    PowerDescentProgram(nodes)  # a fresh build (the controller's cached one is separate)
    cold_build = time.perf_counter() - t0

    cases = evaluation.evaluation_cases(args.landings, args.seed)
    controller = evaluation.GuidanceController()
    t0 = time.perf_counter()
    episodes = [evaluation.run_episode(controller, case) for case in cases]
    wall = time.perf_counter() - t0
    records = [evaluation.with_optimum(e.record, optimum)
               for e, optimum in zip(episodes, evaluation.optimal_propellants(cases), strict=True)]
    summary = evaluation.summarize(records)
    solves = np.array(controller.controller.solve_times_s) * 1e3
    replans = sum(e.extras["replans"] for e in episodes)
    fallback = sum(e.extras["fallback_steps"] > 0 for e in episodes)

    print(f"machine: {platform.processor() or platform.machine()}, python "
          f"{platform.python_version()}")
    print(f"program: {nodes} intervals; cold build (canonicalise + first solve): "
          f"{cold_build * 1e3:.0f} ms")
    print(f"re-solves: {solves.size} over {args.landings} landing(s): median "
          f"{np.median(solves):.1f} ms, p90 {np.percentile(solves, 90):.1f} ms, "
          f"max {solves.max():.1f} ms")
    print(f"re-plans: {replans / args.landings:.1f} per landing, "
          f"{solves.size / max(replans, 1):.1f} solves each (edge search)")
    print(f"wall time per landing (controller + env): {wall / args.landings:.2f} s")
    print(f"landings: {summary['success_rate']:.0%} meet C1, {summary['success_5m_rate']:.0%} inside "
          f"+-5 m; mean landing error {summary['landing_error_mean']:.2f} m")
    print(f"propellant: median {summary['propellant_median_kg']:.0f} kg; ratio to the per-case "
          f"optimum median {summary['propellant_ratio_median']:.3f}")
    print(f"end reasons: {summary['end_reasons']}; landings that used the fallback law: {fallback}")
    if args.json:
        record = {
            "nodes": nodes, "cold_build_ms": cold_build * 1e3,
            "resolve_ms": {"median": float(np.median(solves)),
                           "p90": float(np.percentile(solves, 90)),
                           "max": float(solves.max()), "count": int(solves.size)},
            "solves_per_landing": solves.size / args.landings,
            "replans_per_landing": replans / args.landings,
            "summary": summary, "seed": args.seed,
            "landings": [{**r, **e.extras} for r, e in zip(records, episodes, strict=True)],
        }
        with open(args.json, "w") as fh:
            json.dump(record, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
