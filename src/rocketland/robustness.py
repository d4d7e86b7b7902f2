"""Every controller under every named disturbance scenario and level, side by side.

>>> from rocketland.robustness import run_robustness
>>> table = run_robustness(["gfold", "ppo"], cases=8, seed=0)      # doctest: +SKIP

The same seeded cases are flown nominally and in each scenario level (:data:`SCENARIOS`
in :mod:`rocketland.envs.disturbances`); a case's disturbances are drawn from its own seed, so
every controller meets the same gusts, the same engine error and the same sensor bias, and a
case keeps its signs and directions from level to level. Policies fly their cases batched in
the vector env; the guidance controller's episodes go to one process pool for the whole run.
``docs/robustness.md`` explains the models, the levels and their sources.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from rocketland import evaluation
from rocketland.envs.config import InitialStateRanges
from rocketland.envs.disturbances import LEVELS, SCENARIOS, parse_scenario, scenario_kwargs

SCHEMA = "rocketland-robustness/1"
DEFAULT_CASES = 20
NOMINAL = "nominal"
OUTPUT_FILES = ("robustness.json", "robustness.md", "robustness.csv", "robustness.png")


# -- cases and controllers under a scenario ------------------------------------------------------------
def case_seeds(n: int, seed: int) -> list[int]:
    """The env seed of each of ``n`` cases of case seed ``seed`` (its disturbances' draws)."""
    return [int(s) for s in np.random.SeedSequence([int(seed), 20]).generate_state(n)]


def scenario_cases(n: int, seed: int, name: str | None = None, level: int | None = None) -> list[dict]:
    """The ``n`` cases of ``seed`` (:func:`rocketland.evaluation.evaluation_cases`); for the
    "initial" scenario drawn, with the same generator, from its wider box."""
    ranges = None
    if name is not None:
        scale = scenario_kwargs(name, level).get("initial_box_scale", 1.0)
        if scale != 1.0:
            ranges = InitialStateRanges().widened(scale)
    return evaluation.evaluation_cases(n, seed, ranges=ranges)


def with_disturbances(controller: Any, disturbances: dict[str, Any] | None) -> Any:
    """A copy of ``controller`` that flies its env with ``disturbances`` on (None: as it is).
    The guidance controller keeps its nominal model: it is built from the env's nominal
    vehicle, and it reads the state estimate where the env gives one."""
    if disturbances is None:
        return controller
    kwargs = {**controller.env_kwargs, "disturbances": disturbances}
    if isinstance(controller, evaluation.GuidanceController):
        return dataclasses.replace(controller, env_kwargs=kwargs)  # a new planner, same settings
    if isinstance(controller, evaluation.PolicyController):
        copy = dataclasses.replace(controller, env_kwargs=kwargs)
        if getattr(controller, "_invariant", None) is not None:
            copy._invariant = controller._invariant
        return copy
    raise ValueError(f"controller {controller.name!r} cannot be flown under a scenario "
                     f"({type(controller).__name__})")


def scenario_record(name: str, level: int) -> dict[str, Any]:
    return {"name": name, "level": level, "disturbances": scenario_kwargs(name, level),
            "source": SCENARIOS[name][level][1]}


# -- statistics ---------------------------------------------------------------------------------------
def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate (Wilson, JASA 22, 1927)."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def condition_summary(records: list[dict], nominal: list[dict]) -> dict[str, Any]:
    """C1 rate and its interval, mean miss, touchdown speeds, propellant against the same
    controller's nominal flight of each case, end reasons."""
    n = len(records)
    successes = int(sum(r["success"] for r in records))
    low, high = wilson_interval(successes, n)
    ratios = np.array([r["propellant_kg"] / q["propellant_kg"] for r, q in zip(records, nominal, strict=True)
                       if q["propellant_kg"] > 0])
    vel = np.array([r["touchdown_velocity"] for r in records])
    touched = np.array([r["touched_down"] for r in records])
    vertical = np.abs(vel[touched, 1])
    horizontal = np.hypot(vel[touched, 0], vel[touched, 2])
    reasons: dict[str, int] = {}
    for r in records:
        reasons[r["end_reason"]] = reasons.get(r["end_reason"], 0) + 1
    return {
        "episodes": n,
        "success": successes,
        "success_rate": successes / n,
        "success_interval": [low, high],
        "success_5m_rate": float(np.mean([r["success_5m"] for r in records])),
        "landing_error_mean": float(np.mean([r["landing_error"] for r in records])),
        "landing_error_median": float(np.median([r["landing_error"] for r in records])),
        "touchdown_rate": float(np.mean(touched)),
        "vertical_speed_mean": float(vertical.mean()) if touched.any() else math.nan,
        "horizontal_speed_mean": float(horizontal.mean()) if touched.any() else math.nan,
        "propellant_mean_kg": float(np.mean([r["propellant_kg"] for r in records])),
        "propellant_ratio_to_nominal": float(np.mean(ratios)) if ratios.size else math.nan,
        "end_reasons": dict(sorted(reasons.items())),
    }


# -- the sweep ----------------------------------------------------------------------------------------
def conditions(scenarios: list[str] | None = None) -> list[tuple[str, int | None]]:
    """(name, level) of each condition flown: the nominal case, then each scenario level.
    ``scenarios``: names or ``NAME:LEVEL`` (default: all names, all levels)."""
    out: list[tuple[str, int | None]] = [(NOMINAL, None)]
    for text in scenarios or list(SCENARIOS):
        if ":" in text:
            out.append(parse_scenario(text))
        else:
            name, _ = parse_scenario(text)
            out.extend((name, level) for level in LEVELS)
    seen: list[tuple[str, int | None]] = []
    for c in out:
        if c not in seen:
            seen.append(c)
    return seen


def run_robustness(controllers: list[Any], cases: int = DEFAULT_CASES, seed: int = 0,
                   scenarios: list[str] | None = None, workers: int | None = None,
                   progress: bool = True) -> dict[str, Any]:
    """Fly every controller on ``cases`` seeded cases, nominally and under each scenario
    level; returns the robustness table as plain data (what ``robustness.json`` holds)."""
    from tqdm.auto import tqdm

    if not isinstance(cases, int) or not 1 <= cases <= evaluation.MAX_EPISODES:
        raise ValueError(f"cases must be an integer in [1, {evaluation.MAX_EPISODES}], got {cases!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    resolved = [evaluation.make_controller(c) if isinstance(c, str) else c for c in controllers]
    names = [c.name for c in resolved]
    if len(set(names)) != len(names):
        raise ValueError(f"controller names must be unique, got {names}")
    plan = conditions(scenarios)
    seeds = case_seeds(cases, seed)
    case_sets = {cond: scenario_cases(cases, seed, *(cond if cond[1] is not None else (None, None)))
                 for cond in plan}
    workers = evaluation.default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    guidance = [c for c in resolved if isinstance(c, evaluation.GuidanceController)]
    policies = [c for c in resolved if not isinstance(c, evaluation.GuidanceController)]
    records: dict[tuple, list[dict]] = {}
    pool = evaluation._pool(workers) if guidance else None
    futures: dict[tuple, list] = {}
    bar_g = tqdm(total=len(guidance) * len(plan) * cases, desc="guidance episodes", disable=not progress)
    bar_p = tqdm(total=len(policies) * len(plan), desc="policy conditions", disable=not progress)
    try:
        for c in guidance:  # queued first: the pool works while the policies fly here
            for cond in plan:
                flown = with_disturbances(c, _disturbances(cond))
                key = json.dumps(flown.env_kwargs, sort_keys=True)
                futures[(c.name, cond)] = [pool.submit(evaluation._worker_episode, key, case, seeds[i])
                                           for i, case in enumerate(case_sets[cond])]
                for f in futures[(c.name, cond)]:
                    f.add_done_callback(lambda _f: bar_g.update())
        for c in policies:
            for cond in plan:
                flown = with_disturbances(c, _disturbances(cond))
                records[(c.name, cond)] = [e.record for e in
                                           evaluation.fly_batched(flown, case_sets[cond], seeds=seeds)]
                bar_p.update()
        for k, fs in futures.items():
            records[k] = [f.result().record for f in fs]
    finally:
        bar_g.close()
        bar_p.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    table: dict[str, Any] = {}
    for c in resolved:
        nominal = records[(c.name, plan[0])]
        table[c.name] = {_label(cond): condition_summary(records[(c.name, cond)], nominal) for cond in plan}
    return {
        "schema": SCHEMA,
        "seed": seed,
        "cases": cases,
        "case_seeds": seeds,
        "controllers": {c.name: {"source": getattr(c, "source", ""), "env_kwargs": c.env_kwargs} for c in resolved},
        "conditions": [{"label": _label(cond), **({"name": NOMINAL, "level": 0} if cond[1] is None
                                                  else scenario_record(*cond))} for cond in plan],
        "results": table,
    }


def _disturbances(cond: tuple[str, int | None]) -> dict[str, Any] | None:
    return None if cond[1] is None else scenario_kwargs(*cond)


def _label(cond: tuple[str, int | None]) -> str:
    return NOMINAL if cond[1] is None else f"{cond[0]}:{cond[1]}"


# -- output -------------------------------------------------------------------------------------------
def format_table(data: dict[str, Any]) -> str:
    """The robustness table (Markdown): one row per controller and condition."""
    lines = ["| condition | controller | C1 | 95 % interval | mean miss | vy / vh at touchdown | "
             "propellant / nominal | end reasons |",
             "|---|---|---|---|---|---|---|---|"]
    for cond in data["conditions"]:
        for name, rows in data["results"].items():
            s = rows[cond["label"]]
            low, high = s["success_interval"]
            reasons = ", ".join(f"{k} {v}" for k, v in s["end_reasons"].items())
            lines.append(f"| {cond['label']} | {name} | {s['success_rate']:.0%} | {low:.0%}-{high:.0%} | "
                         f"{s['landing_error_mean']:.1f} m | {s['vertical_speed_mean']:.2f} / "
                         f"{s['horizontal_speed_mean']:.2f} m/s | {s['propellant_ratio_to_nominal']:.3f} | {reasons} |")
    return "\n".join(lines)


def plot_robustness(data: dict[str, Any], path: Path) -> Path:
    """C1 rate against severity (0 = nominal), a line per controller, a panel per scenario,
    with the Wilson intervals as bars."""
    from rocketland.plots import _figure, _save

    names = [n for n in dict.fromkeys(c["name"] for c in data["conditions"]) if n != NOMINAL]
    cols = min(3, max(1, len(names)))
    rows = max(1, math.ceil(len(names) / cols))
    fig, axes = _figure(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False, sharey=True)
    for ax, scenario in zip(axes.flat, names, strict=False):
        levels = [0] + [c["level"] for c in data["conditions"] if c["name"] == scenario]
        labels = [NOMINAL] + [c["label"] for c in data["conditions"] if c["name"] == scenario]
        count = len(data["results"])
        for k, (controller, table) in enumerate(data["results"].items()):
            rate = np.array([table[lab]["success_rate"] for lab in labels])
            interval = np.array([table[lab]["success_interval"] for lab in labels])
            dodge = 0.06 * (k - 0.5 * (count - 1))  # side by side, so the intervals stay apart
            ax.errorbar(np.array(levels) + dodge, 100 * rate, yerr=100 * np.abs(interval.T - rate), marker="o",
                        capsize=3, label=controller)
        ax.set_title(scenario)
        ax.set_xticks(levels)
        ax.set_xlabel("severity level (0 = nominal)")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("C1 success (%)")
    axes.flat[0].legend(fontsize=8, loc="lower left")
    fig.suptitle(f"C1 under disturbances ({data['cases']} cases per condition, seed {data['seed']}; "
                 "bars: 95 % Wilson intervals)")
    fig.tight_layout()
    return _save(fig, path)


def check_output_dir(out_dir: str | Path, force: bool = False) -> Path:
    """The output folder must be new, empty, or (with ``force``) one holding only an earlier
    run's robustness files; its parent must be writable. Checked before any case is flown."""
    out = Path(os.path.abspath(out_dir))
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out_dir} exists and is not a directory")
    if out.is_dir():
        entries = [p for p in out.iterdir() if not p.name.startswith(".")]
        foreign = [p.name for p in entries if p.name not in OUTPUT_FILES]
        if foreign:
            raise ValueError(f"--out {out_dir} holds files that are not a robustness run's "
                             f"({', '.join(sorted(foreign)[:5])}); choose a new or empty folder")
        if entries and not force:
            raise ValueError(f"--out {out_dir} holds an earlier robustness run; pass --force to replace it")
    if not os.access(out if out.is_dir() else _existing_parent(out), os.W_OK):
        raise ValueError(f"--out {out_dir}: cannot write there")
    return out


def _existing_parent(path: Path) -> Path:
    while not path.exists():
        path = path.parent
    return path


def write_outputs(data: dict[str, Any], out_dir: str | Path, figure: bool = True) -> list[Path]:
    """``robustness.json``, ``robustness.md`` (the table), ``robustness.csv`` and the figure,
    each written atomically; a figure of an earlier run is removed when none is drawn."""
    import csv
    import io as _io

    from rocketland.io import atomic_write_json, atomic_write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "robustness.json", out / "robustness.md", out / "robustness.csv"]
    atomic_write_json(paths[0], data)
    atomic_write_text(paths[1], format_table(data) + "\n")
    buffer = _io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["condition", "controller", "episodes", "success_rate", "interval_low", "interval_high",
                     "landing_error_mean", "vertical_speed_mean", "horizontal_speed_mean",
                     "propellant_ratio_to_nominal", "end_reasons"])
    for cond in data["conditions"]:
        for name, rows in data["results"].items():
            s = rows[cond["label"]]
            writer.writerow([cond["label"], name, s["episodes"], s["success_rate"], *s["success_interval"],
                             s["landing_error_mean"], s["vertical_speed_mean"], s["horizontal_speed_mean"],
                             s["propellant_ratio_to_nominal"],
                             "; ".join(f"{k} {v}" for k, v in s["end_reasons"].items())])
    atomic_write_text(paths[2], buffer.getvalue())
    if figure:
        paths.append(plot_robustness(data, out / "robustness.png"))
    elif (out / "robustness.png").exists():
        (out / "robustness.png").unlink()
    return paths
