"""Wall-clock of the default ``rocketland evaluate`` (every shipped controller, 100 seeded
cases): the batched path against the sequential one, in the same run, with the results
checked identical.

Run: ``.venv/bin/python benchmarks/evaluate_speed.py`` (the sequential path is most of its
time). Figures are not drawn (the same in both paths); set-up (imports, loading the policies) is
outside the timings. Beside each wall time the CPU seconds of the process and its worker
processes, and the load average: on a machine shared with other runs the wall times stretch
with the load, the CPU seconds much less. Targets: batched >= 5x the sequential path, and
<= 60 s.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

from rocketland import evaluation


def cpu_seconds() -> float:
    """User + system CPU of this process and of its finished worker processes."""
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    names = evaluation.available_shipped_controllers()
    cases = evaluation.evaluation_cases(args.episodes, 0)

    load_before = os.getloadavg()[0]
    cpu0, start = cpu_seconds(), time.perf_counter()
    batched = evaluation.evaluate(names, cases, progress=False, workers=args.workers)
    t_batched = time.perf_counter() - start
    cpu_batched = cpu_seconds() - cpu0

    parts: dict[str, float] = {}
    cpu0, start = cpu_seconds(), time.perf_counter()
    optimal = evaluation.optimal_propellants(cases)
    parts["fuel optimum"] = time.perf_counter() - start
    results = {}
    for name in names:
        t0 = time.perf_counter()
        results[name] = evaluation.evaluate([name], cases, progress=False, optimal=optimal, batched=False)
        parts[name] = time.perf_counter() - t0
    t_sequential = sum(parts.values())
    cpu_sequential = cpu_seconds() - cpu0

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
          f"{os.cpu_count()} CPUs, {workers} worker processes; load average "
          f"{load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end")
    print(f"{'part':<14} {'sequential s':>13}")
    for name, t in parts.items():
        print(f"{name:<14} {t:>13.1f}")
    t_seq_policies = sum(parts[n] for n in policies)
    print(f"{'path':<34} {'wall s':>8} {'vs sequential':>14} {'CPU s':>8}")
    print(f"{'sequential, everything':<34} {t_sequential:>8.1f} {1.0:>13.1f}x {cpu_sequential:>8.1f}")
    print(f"{'batched, everything':<34} {t_batched:>8.1f} {t_sequential / t_batched:>13.1f}x {cpu_batched:>8.1f}")
    print(f"{'sequential, policies only':<34} {t_seq_policies:>8.1f} {1.0:>13.1f}x")
    print(f"{'batched, policies only':<34} {t_policies:>8.1f} {t_seq_policies / t_policies:>13.1f}x")
    print(f"per-case results identical: {same}")
    print("targets: batched >= 5x sequential, <= 60 s")


if __name__ == "__main__":
    main()
