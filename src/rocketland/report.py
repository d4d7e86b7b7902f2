"""The statistics report of a sweep (or of any finished runs, or of policy files): every run's final policy
flies the same seeded Table-2 cases, and per group of runs (a recipe with its overrides) the
C1 rate, mean miss and fuel ratio are given as mean, interquartile mean (IQM) and a 95 %
stratified-bootstrap interval, computed by rliable (Agarwal et al. 2021).

A run's scores are whole-run numbers over the cases: its C1 rate, its mean miss distance
(m) and its median propellant / per-case optimum (the "/ optimum" column of ``rocketland
evaluate``). The intervals resample runs (the seeds), the uncertainty a rerun with other
seeds would show; with one run a group's interval is that run's score. An ordering of two
groups is stated only where their IQM intervals do not overlap.

The bootstrap is seeded (``bootstrap_seed``), per metric and group, so the report of the same
runs is the same file, and adding a group changes no other group's interval. rliable 1.2
draws its resamples from NumPy's global generator whatever ``random_state`` it is given, so
that generator is seeded around each call and restored after.

``REPORT/`` holds ``report.json`` (every number), ``report.md`` (the table), the evaluation
(``results.json``, ``results.csv``, ``trajectories.npz``), ``performance_profile.png``
(fraction of landings within a miss distance, per group, with its bootstrap band),
``learning_curves.png`` (mean of each group's seeds, min-max band) and ``curves/`` (each
run's condensed learning curve). It is written as one set: an earlier report is replaced
whole, only with ``force``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rocketland.sweep import config_digest, read_manifest, require

REPORT_FORMAT = "rocketland-report/1"
REPORT_FILES = ("report.json", "report.md", "curves")
CONFIDENCE = 0.95
PERCENT = f"{100 * CONFIDENCE:.0f} %"
MIN_RUNS = 3  # below this the resampled runs cannot show much spread (a note, not a refusal)
PROFILE_REPS = 2000  # at most (rliable's own default for profiles): the band is a picture, not a claim
PROFILE_TAUS = np.geomspace(0.1, 1000.0, 61)  # miss distances (m) of the performance profile
# metric -> (what the run's score is, unit, whether higher is better)
METRICS: dict[str, tuple[str, str, bool]] = {
    "c1_rate": ("fraction of the cases meeting C1", "", True),
    "miss_m": ("mean miss distance over the cases", "m", False),
    "fuel_ratio": ("median propellant / per-case optimum", "", False),
}
LABELS = {"c1_rate": "C1 rate", "miss_m": "mean miss (m)", "fuel_ratio": "fuel / optimum"}


@dataclass
class ReportRun:
    name: str       # unique in the report
    group: str
    run_dir: Path   # the training run's folder, or the folder of a policy file
    seed: int
    shown_dir: str  # as report.json names it (relative to the sweep folder, for a sweep)
    policy: Path | None = None       # default: run_dir / "policy.json"
    curve_csv: Path | None = None    # a condensed curve (NAME_curve.csv) where no metrics.csv is

    @property
    def policy_file(self) -> Path:
        return self.policy if self.policy is not None else self.run_dir / "policy.json"

    @property
    def metrics_csv(self) -> Path | None:
        return None if self.policy is not None else self.run_dir / "metrics.csv"


# ---------------------------------------------------------------------------------------
# which runs

def sweep_runs(sweep_dir: str | Path) -> tuple[list[ReportRun], list[str]]:
    """The finished runs of a sweep, grouped as the sweep planned them; and the names of the
    runs not finished (left out of the report)."""
    sweep_dir = Path(sweep_dir)
    manifest = read_manifest(sweep_dir)
    runs, missing = [], []
    for entry in manifest["runs"]:
        run_dir = sweep_dir / entry["run_dir"]
        if (run_dir / "policy.json").is_file():
            runs.append(ReportRun(entry["name"], entry["group"], run_dir, int(entry["seed"]), entry["run_dir"]))
        else:
            missing.append(entry["name"])
    if not runs:
        raise ValueError(f"the sweep in {sweep_dir} has no finished run yet (rerun its sweep command)")
    return runs, missing


def listed_runs(run_dirs: list[str | Path]) -> list[ReportRun]:
    """Finished run directories grouped by configuration (the same apart from the seed): a
    group is named after its runs' common parent folder where that tells the groups apart,
    else after its algorithm and configuration digest."""
    seen: dict[Path, str] = {}
    keyed: list[tuple[str, Path, dict[str, Any]]] = []
    for d in map(Path, run_dirs):
        real = d.resolve()
        if real in seen:
            raise ValueError(f"--runs: {d} is listed twice (also as {seen[real]})")
        seen[real] = str(d)
        if not (d / "policy.json").is_file():
            raise ValueError(f"--runs: {d} holds no policy.json (not a finished training run); "
                             "finish it or leave it out")
        try:
            config = json.loads((d / "config.json").read_text())
            seed = int(config["run"]["seed"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"--runs: {d / 'config.json'} is missing or not a run's configuration: {exc}") from exc
        key_config = {**config, "run": {k: v for k, v in config["run"].items() if k != "seed"}}
        keyed.append((config_digest(key_config), d, config))
    groups: dict[str, list[tuple[Path, dict[str, Any]]]] = {}
    for digest, d, config in keyed:
        groups.setdefault(digest, []).append((d, config))
    parents = {digest: {d.resolve().parent.name for d, _ in members} for digest, members in groups.items()}
    names = [next(iter(p)) for p in parents.values() if len(p) == 1]
    runs = []
    for digest, members in groups.items():
        parent = parents[digest]
        if len(parent) == 1 and names.count(next(iter(parent))) == 1:
            group = next(iter(parent))
        else:
            group = f"{members[0][1]['agent']['algo']}-{digest[:6]}"
        for d, config in members:
            seed = int(config["run"]["seed"])
            runs.append(ReportRun(f"{group}/seed{seed}", group, d, seed, str(d)))
    return _refuse_repeated_seeds(runs, "--runs")


def _refuse_repeated_seeds(runs: list[ReportRun], flag: str) -> list[ReportRun]:
    """``runs``, refused with a ValueError naming both where two of a group share a seed
    (the same run twice, or two runs the report cannot tell apart)."""
    taken = [r.name for r in runs]
    for r in runs:
        if taken.count(r.name) > 1:
            clash = [x.shown_dir for x in runs if x.name == r.name]
            raise ValueError(f"{flag}: {' and '.join(clash)} are both {r.group} seed {r.seed}; "
                             "leave one out")
    return runs


def policy_runs(policy_files: list[str | Path]) -> list[ReportRun]:
    """Policy files written by ``rocketland train`` or ``export-policy`` (the shipped ones
    too), grouped by how they were trained: the ``training`` record's algorithm, with
    ``-dagger`` for an imitation clone. Its learning curve is ``STEM_curve.csv`` beside it,
    where there is one (``export-policy`` writes it)."""
    seen: dict[Path, str] = {}
    runs = []
    for f in map(Path, policy_files):
        if f.suffix != ".json":
            raise ValueError(f"--policies: {f} is not a policy file (NAME.json)")
        real = f.resolve()
        if real in seen:
            raise ValueError(f"--policies: {f} is listed twice (also as {seen[real]})")
        seen[real] = str(f)
        try:
            training = json.loads(f.read_text())["training"]
            algo, seed = str(training["algo"]), int(training["seed"])
        except OSError as exc:
            raise ValueError(f"--policies: cannot read {f}: {exc}") from exc
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"--policies: {f} holds no training record with its algorithm and "
                             f"seed (a policy file written by rocketland train?): {exc!r}") from exc
        group = f"{algo}-dagger" if "imitation" in training else algo
        curve = f.with_name(f"{f.stem}_curve.csv")
        runs.append(ReportRun(f"{group}/seed{seed}", group, f.parent, seed, str(f), policy=f,
                              curve_csv=curve if curve.is_file() else None))
    return _refuse_repeated_seeds(runs, "--policies")


# ---------------------------------------------------------------------------------------
# statistics

@contextlib.contextmanager
def seeded_global_numpy(seed: int) -> Iterator[None]:
    """NumPy's global generator seeded inside, restored after (see the module docstring)."""
    # the legacy global generator on purpose: it is the one rliable draws from
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _mean_and_iqm(scores: np.ndarray) -> np.ndarray:
    metrics = require("rliable.metrics", "rocketland report")
    return np.array([metrics.aggregate_mean(scores), metrics.aggregate_iqm(scores)])


def interval_estimates(scores: dict[str, np.ndarray], *, reps: int, seed: int) -> dict[str, dict[str, Any]]:
    """Per group (scores of shape runs x tasks): mean and IQM with their 95 % stratified
    bootstrap intervals (rliable ``get_interval_estimates``, percentile method, ``reps``
    resamples), the bootstrap seeded with ``seed`` for every group alike."""
    rly = require("rliable.library", "rocketland report")
    out = {}
    for group, values in scores.items():
        values = np.asarray(values, dtype=float)
        with seeded_global_numpy(seed):
            point, interval = rly.get_interval_estimates(
                {group: values}, _mean_and_iqm, reps=reps, confidence_interval_size=CONFIDENCE)
        (mean, iqm), ci = point[group], interval[group]
        out[group] = {"runs": int(values.shape[0]), "mean": float(mean), "iqm": float(iqm),
                      "mean_ci": [float(ci[0, 0]), float(ci[1, 0])],
                      "iqm_ci": [float(ci[0, 1]), float(ci[1, 1])]}
    return out


def separated_orderings(stats: dict[str, dict[str, Any]], higher_is_better: bool) -> list[list[str]]:
    """``[better, worse]`` for every pair of groups whose IQM intervals do not overlap."""
    pairs = []
    groups = sorted(stats, key=lambda g: stats[g]["iqm"], reverse=higher_is_better)
    for i, a in enumerate(groups):
        for b in groups[i + 1:]:
            lo_a, hi_a = stats[a]["iqm_ci"]
            lo_b, hi_b = stats[b]["iqm_ci"]
            if any(not math.isfinite(v) for v in (lo_a, hi_a, lo_b, hi_b)):
                continue
            if (lo_a > hi_b) if higher_is_better else (hi_a < lo_b):
                pairs.append([a, b])
    return pairs


def performance_profiles(miss: dict[str, np.ndarray], *, seed: int,
                         reps: int = PROFILE_REPS) -> dict[str, dict[str, list]]:
    """Per group, the fraction of landings (runs x cases) that end within each miss distance
    of :data:`PROFILE_TAUS`, with its stratified-bootstrap band (rliable
    ``create_performance_profile`` on the negated distances: a landing within tau is a score
    above -tau)."""
    rly = require("rliable.library", "rocketland report")
    out = {}
    for group, values in miss.items():
        with seeded_global_numpy(seed):
            profile, band = rly.create_performance_profile(
                {group: -np.asarray(values, dtype=float)}, -PROFILE_TAUS, reps=reps,
                confidence_interval_size=CONFIDENCE)
        out[group] = {"fraction": profile[group].tolist(), "lower": band[group][0].tolist(),
                      "upper": band[group][1].tolist()}
    return out


# ---------------------------------------------------------------------------------------
# the report

def run_scores(summary: dict[str, Any]) -> dict[str, float]:
    return {"c1_rate": float(summary["success_rate"]), "miss_m": float(summary["landing_error_mean"]),
            "fuel_ratio": float(summary["propellant_ratio_median"])}


def build_report(runs: list[ReportRun], *, episodes: int = 100, case_seed: int = 0, reps: int = 10_000,
                 bootstrap_seed: int = 0, policy_env: bool = False, progress: bool = True,
                 workers: int | None = None, missing: list[str] = (), source: dict[str, Any] | None = None):
    """Fly every run's policy on the same cases and compute the statistics; returns
    ``(report dict, EvaluationResult)``."""
    from rocketland import evaluation

    if not 1 <= episodes <= evaluation.MAX_EPISODES:
        raise ValueError(f"--episodes must be in [1, {evaluation.MAX_EPISODES}], got {episodes}")
    if case_seed < 0:
        raise ValueError(f"--seed must be >= 0, got {case_seed}")
    if not 100 <= reps <= 1_000_000:
        raise ValueError(f"--reps must be in [100, 1000000], got {reps}")
    if not 0 <= bootstrap_seed <= 2**32 - 1:
        raise ValueError(f"--bootstrap-seed must be in [0, {2**32 - 1}], got {bootstrap_seed}")
    require("rliable.library", "rocketland report")  # before any case is flown
    controllers = [evaluation.load_policy_controller(r.policy_file, name=r.name,
                                                     policy_env=policy_env) for r in runs]
    cases = evaluation.evaluation_cases(episodes, case_seed)
    result = evaluation.evaluate(controllers, cases, seed=case_seed, progress=progress, workers=workers)
    groups: dict[str, list[ReportRun]] = {}
    for r in runs:
        groups.setdefault(r.group, []).append(r)
    per_run, scores, miss = [], {m: {} for m in METRICS}, {}
    for group, members in groups.items():
        members.sort(key=lambda r: r.seed)
        rows = []
        for r in members:
            entry = result.controllers[r.name]
            s = run_scores(entry["summary"])
            rows.append([s[m] for m in METRICS])
            per_run.append({"name": r.name, "group": group, "seed": r.seed, "run_dir": r.shown_dir,
                            "env_steps": _env_steps(r.policy_file), **s})
        table = np.array(rows, dtype=float)
        for j, m in enumerate(METRICS):
            scores[m][group] = table[:, j:j + 1]  # runs x 1 task: each run's score over the cases
        miss[group] = np.array([[e["landing_error"] for e in result.controllers[r.name]["episodes"]]
                                for r in members], dtype=float)
    stats = {m: interval_estimates(scores[m], reps=reps, seed=bootstrap_seed) for m in METRICS}
    profile_reps = min(reps, PROFILE_REPS)
    orderings = {m: separated_orderings(stats[m], METRICS[m][2]) for m in METRICS}
    report = {
        "format": REPORT_FORMAT,
        "source": source or {},
        "cases": {"episodes": episodes, "seed": case_seed, "table": "paper Table 2"},
        "statistics": {"confidence": CONFIDENCE, "bootstrap": "stratified over runs (rliable "
                       "get_interval_estimates, percentile)", "reps": reps, "seed": bootstrap_seed,
                       "iqm": "25 % trimmed mean (rliable aggregate_iqm)"},
        "metrics": {m: {"score": d, "unit": u, "higher_is_better": h} for m, (d, u, h) in METRICS.items()},
        "groups": {g: {m: stats[m][g] for m in METRICS} for g in groups},
        "orderings": orderings,
        "statements": statements(stats, orderings),
        "performance_profile": {"miss_m": PROFILE_TAUS.tolist(),
                                "groups": performance_profiles(miss, seed=bootstrap_seed, reps=profile_reps),
                                "reps": profile_reps},
        "runs": per_run,
        "not_finished": list(missing),
    }
    return report, result


def _env_steps(policy_file: Path) -> int | None:
    try:
        meta = json.loads(policy_file.read_text())
        return int(meta["training"]["env_steps"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def statements(stats: dict[str, dict[str, Any]], orderings: dict[str, list[list[str]]]) -> list[str]:
    """What the intervals allow one to say, one line per metric."""
    out = []
    for m, pairs in orderings.items():
        word = "higher" if METRICS[m][2] else "lower"
        if len(stats[m]) < 2:
            continue
        if pairs:
            out.append(f"{LABELS[m]}: " + "; ".join(f"{a} better than {b}" for a, b in pairs)
                       + f" (IQM, {PERCENT} intervals separate; {word} is better)")
        else:
            out.append(f"{LABELS[m]}: no ordering, the {PERCENT} intervals of the IQM overlap")
    few = sorted(g for g, s in next(iter(stats.values()), {}).items() if s["runs"] < MIN_RUNS)
    if few:
        out.append(f"fewer than {MIN_RUNS} runs in {', '.join(few)}: a bootstrap interval over so few "
                   "seeds is no wider than their scores' range; read it as a range, not a confidence")
    return out


def _fmt(m: str, v: float) -> str:
    if not math.isfinite(v):
        return "-"
    return f"{100 * v:.0f} %" if m == "c1_rate" else (f"{v:.2f}" if m == "miss_m" else f"{v:.3f}")


def format_report(report: dict[str, Any]) -> str:
    """The table of ``report.md``: per group and metric, mean, IQM and the IQM's interval."""
    c = report["cases"]
    lines = [f"Final policies on {c['episodes']} Table-2 cases (seed {c['seed']}); per group: mean, IQM "
             f"[{PERCENT} stratified-bootstrap interval of the IQM] over "
             "its runs.", "",
             "| group | runs | " + " | ".join(f"{LABELS[m]}: mean | IQM [{PERCENT} CI]" for m in METRICS) + " |",
             "|---|---|" + "---|---|" * len(METRICS)]
    for g, by_metric in report["groups"].items():
        cells = []
        for m in METRICS:
            s = by_metric[m]
            lo, hi = s["iqm_ci"]
            cells += [_fmt(m, s["mean"]), f"{_fmt(m, s['iqm'])} [{_fmt(m, lo)}, {_fmt(m, hi)}]"]
        lines.append(f"| {g} | {by_metric['c1_rate']['runs']} | " + " | ".join(cells) + " |")
    lines.append("")
    lines += [f"- {s}" for s in report["statements"]] or ["- one group: no ordering to state"]
    if report["not_finished"]:
        lines.append(f"- not finished, left out: {', '.join(report['not_finished'])}")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------
# files

def plot_performance_profile(report: dict[str, Any], path: Path) -> Path:
    from rocketland.plots import _figure, _save

    fig, ax = _figure(figsize=(7, 4))
    taus = np.asarray(report["performance_profile"]["miss_m"])
    for group, p in report["performance_profile"]["groups"].items():
        line, = ax.plot(taus, p["fraction"], label=group)
        ax.fill_between(taus, p["lower"], p["upper"], color=line.get_color(), alpha=0.2)
    ax.set_xscale("log")
    ax.set_xlabel("miss distance tau (m)")
    ax.set_ylabel("fraction of landings with miss <= tau")
    ax.set_ylim(-0.02, 1.02)
    ax.axvline(10.0, color="grey", linestyle=":", linewidth=1)  # C1's landing zone
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    ax.set_title(f"performance profile ({report['cases']['episodes']} cases per run, "
                 f"{PERCENT} bootstrap band)")
    return _save(fig, path)


def write_curves(runs: list[ReportRun], folder: Path) -> dict[str, list[Path]]:
    """Each run's condensed learning curve (``curves/<group>__seed<S>.csv``: mean return per
    1/50 of its run, every periodic evaluation's C1 rate), by group; a policy file's own
    ``NAME_curve.csv`` is copied as it is, and a policy without one has no curve."""
    from rocketland.io import atomic_write_text
    from rocketland.plots import write_learning_curve

    folder.mkdir(parents=True, exist_ok=True)
    by_group: dict[str, list[Path]] = {}
    for r in sorted(runs, key=lambda r: (r.group, r.seed)):
        out = folder / f"{r.group.replace('/', '_')}__seed{r.seed}.csv"
        if r.metrics_csv is not None:
            steps = _env_steps(r.policy_file) or 50
            written = write_learning_curve(r.metrics_csv, out, bucket_steps=max(1, steps // 50))
        elif r.curve_csv is not None:
            atomic_write_text(out, r.curve_csv.read_text())
            written = out
        else:
            continue
        by_group.setdefault(r.group, []).append(written)
    return by_group


def write_report(report: dict[str, Any], result: Any, runs: list[ReportRun], out: str | Path, *,
                 force: bool = False, figures: bool = True) -> dict[str, Any]:
    """The report folder as one set (see the module docstring); returns its paths."""
    from rocketland import evaluation
    from rocketland.io import atomic_write_json, atomic_write_text
    from rocketland.plots import plot_learning_alone

    def extras(folder: Path) -> list[Path]:
        folder = Path(folder)
        paths = []
        curves = write_curves(runs, folder / "curves")
        atomic_write_json(folder / "report.json", report)
        atomic_write_text(folder / "report.md", format_report(report))
        paths += [folder / "report.json", folder / "report.md"]
        if figures:
            paths.append(plot_performance_profile(report, folder / "performance_profile.png"))
            p = plot_learning_alone(curves, folder / "learning_curves.png")
            if p is not None:
                paths.append(p)
        return paths

    return evaluation.write_result_set(result, out, extras, force=force, extra=REPORT_FILES)


def default_out(sweep_dir: str | Path) -> Path:
    return Path(sweep_dir) / "report"


def check_out(out: str | Path, force: bool) -> Path:
    from rocketland import evaluation

    return evaluation.check_results_dir(os.fspath(out), force, REPORT_FILES)
