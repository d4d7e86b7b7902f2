"""Wall-clock of the default ``rocketland evaluate`` (every shipped controller, 100 seeded
cases): the batched path against the sequential one, in the same run, with the results
checked identical.

Run: ``.venv/bin/python benchmarks/evaluate_speed.py`` (about 6 min on 2 cores: the
sequential path is most of it). Figures are not drawn (the same in both paths); set-up (imports,
loading the policies) is outside the timings. Targets: batched >= 5x the sequential path, and
<= 60 s.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from rocketland import evaluation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    names = evaluation.available_shipped_controllers()
    cases = evaluation.evaluation_cases(args.episodes, 0)

    start = time.perf_counter()
    batched = evaluation.evaluate(names, cases, progress=False, workers=args.workers)
    t_batched = time.perf_counter() - start

    parts: dict[str, float] = {}
    start = time.perf_counter()
    optimal = evaluation.optimal_propellants(cases)
    parts["fuel optimum"] = time.perf_counter() - start
    results = {}
    for name in names:
        t0 = time.perf_counter()
        results[name] = evaluation.evaluate([name], cases, progress=False, optimal=optimal, batched=False)
        parts[name] = time.perf_counter() - t0
    t_sequential = sum(parts.values())

    policies = [n for n in names if n != "gfold"]
    start = time.perf_counter()
    batched_policies = evaluation.evaluate(policies, cases, progress=False, optimal=optimal)
    t_policies = time.perf_counter() - start

    same = optimal == batched.optimal and all(
        json.dumps(evaluation.to_jsonable_result(results[n])["controllers"][n])
        == json.dumps(evaluation.to_jsonable_result(batched_policies)["controllers"][n]) for n in policies) and all(
        json.dumps(evaluation.to_jsonable_result(results[n])["controllers"][n])
        == json.dumps(evaluation.to_jsonable_result(batched)["controllers"][n]) for n in names)
    workers = args.workers or evaluation.default_workers()
    print(f"rocketland evaluate, {len(names)} controllers x {args.episodes} cases, "
          f"{os.cpu_count()} CPUs, {workers} worker processes")
    print(f"{'part':<14} {'sequential s':>13}")
    for name, t in parts.items():
        print(f"{name:<14} {t:>13.1f}")
    t_seq_policies = sum(parts[n] for n in policies)
    print(f"{'path':<34} {'wall s':>8} {'vs sequential':>14}")
    print(f"{'sequential, everything':<34} {t_sequential:>8.1f} {1.0:>13.1f}x")
    print(f"{'batched, everything':<34} {t_batched:>8.1f} {t_sequential / t_batched:>13.1f}x")
    print(f"{'sequential, policies only':<34} {t_seq_policies:>8.1f} {1.0:>13.1f}x")
    print(f"{'batched, policies only':<34} {t_policies:>8.1f} {t_seq_policies / t_policies:>13.1f}x")
    print(f"per-case results identical: {same}")
    print("targets: batched >= 5x sequential, <= 60 s")


if __name__ == "__main__":
    main()
