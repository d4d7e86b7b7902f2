"""``rocketland evaluate``: every controller on the same seeded Table-2 cases, with figures."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from rocketland import shipped


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate", help="evaluate controllers on seeded Table-2 cases and draw the paper's figures",
        description="Fly each controller on the same seeded start states (paper Table 2) in the "
                    "full 6-DOF environment; print the paper's Tables 4-5 beside ours; write "
                    "results.json, results.csv, trajectories.npz and the figures to --out.")
    p.add_argument("--controller", action="append", metavar="NAME",
                   help=f"{', '.join(shipped.LEARNED_ALONE)} (learned alone), "
                        f"{', '.join(shipped.IMITATION_CLONES)} (imitation clones of the guidance) or "
                        f"{shipped.GUIDANCE} (guidance baseline); repeatable. Default: every shipped controller")
    p.add_argument("--policy", action="append", metavar="PATH", default=[],
                   help="a policy.json (or its run directory) written by `rocketland train`; repeatable")
    p.add_argument("--episodes", type=int, default=100,
                   help="number of cases, 1 to 10000 (default 100, as the paper)")
    p.add_argument("--seed", type=int, default=0, help="seed of the case generator, >= 0 (default 0)")
    p.add_argument("--out", type=Path, default=Path("results"),
                   help="output directory (default ./results): new, empty, or with --force an earlier "
                        "results folder, which is then replaced whole")
    p.add_argument("--force", action="store_true", help="replace an earlier results folder at --out")
    p.add_argument("--policy-env", action="store_true",
                   help="fly a --policy file whose env_kwargs change the physics, time step or success "
                        "criteria in its own env instead of refusing it; its name then carries "
                        "'+policy-env' in every table and file")
    p.add_argument("--scenario", metavar="NAME[:LEVEL]",
                   help="fly every controller under a named disturbance scenario (wind, thrust, vehicle, "
                        "navigation, actuator, initial) at LEVEL 1-3 (default 2); docs/robustness.md")
    p.add_argument("--training-runs", type=Path, nargs="*", default=None, metavar="RUN_DIR",
                   help="training run directories whose metrics.csv feed Fig. 3")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--sequential", action="store_true",
                   help="fly every episode in turn through the single env (same results, slower); "
                        "default: a policy's cases at once in the vector env, the guidance cases "
                        "and the fuel optimum in a process pool")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes for the guidance cases and the fuel optimum (default: every core)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rocketland import evaluation, plots

    # every check before any case is flown
    check_run_options("--episodes", args.episodes, args.seed, args.workers)
    if args.policy_env and not args.policy:
        raise ValueError("--policy-env applies to --policy files")
    scenario = None
    if args.scenario:
        from rocketland import robustness
        from rocketland.envs.disturbances import parse_scenario

        scenario = robustness.scenario_record(*parse_scenario(args.scenario))
    controllers = load_controllers(args.controller, args.policy, args.policy_env)
    if scenario is not None:
        controllers = [robustness.with_disturbances(c, scenario["disturbances"]) for c in controllers]
    evaluation.check_results_dir(args.out, args.force)
    logs = None
    if not args.no_figures:
        logs = _training_logs(args.training_runs) if args.training_runs else _shipped_training_logs()
    start = time.perf_counter()
    if scenario is None:
        cases, seeds = evaluation.evaluation_cases(args.episodes, args.seed), None
    else:
        cases = robustness.scenario_cases(args.episodes, args.seed, scenario["name"], scenario["level"])
        seeds = robustness.case_seeds(args.episodes, args.seed)
    result = evaluation.evaluate(controllers, cases, seed=args.seed, progress=not args.quiet,
                                 batched=not args.sequential, workers=args.workers, seeds=seeds)
    result.scenario = scenario
    figures = None
    if logs is not None:
        def figures(folder):
            return plots.write_figures(result, folder, logs, case=evaluation.FIGURE_CASE,
                                       learning_curves=None if args.training_runs else _shipped_learning_curves())
    paths = evaluation.write_result_set(result, args.out, figures, force=args.force)
    print(evaluation.format_table(result))
    if paths["figures"]:
        print(f"figures: {', '.join(str(p) for p in paths['figures'])}")
    print(f"results: {paths['json']}, {paths['csv']} ({time.perf_counter() - start:.0f} s)")
    return 0


def check_run_options(count_flag: str, count: int, seed: int, workers: int | None) -> None:
    """The case count, seed and worker count of an evaluating command, or a ValueError
    naming the flag and its range."""
    from rocketland import evaluation

    if not 1 <= count <= evaluation.MAX_EPISODES:
        raise ValueError(f"{count_flag} must be in [1, {evaluation.MAX_EPISODES}], got {count}")
    if seed < 0:
        raise ValueError(f"--seed must be >= 0, got {seed}")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")


def load_controllers(names: list[str] | None, policies: list, policy_env: bool = False) -> list:
    """The named controllers (default: every shipped one when no policy file is given) and
    the policy files, a repeated name numbered."""
    from rocketland import evaluation

    controllers: list = []
    names = names or ([] if policies else evaluation.available_shipped_controllers())
    for name in names:
        controllers.append(evaluation.make_controller(name))
    for i, path in enumerate(policies):
        c = evaluation.load_policy_controller(path, policy_env=policy_env)
        if any(c.name == other.name for other in controllers):
            c.name = f"{c.name}_{i + 1}"
        controllers.append(c)
    return controllers


def _training_logs(run_dirs) -> dict[str, list[Path]]:
    import json

    logs: dict[str, list[Path]] = {}
    for d in run_dirs:
        csv_path = Path(d) / "metrics.csv"
        if not csv_path.exists():
            raise FileNotFoundError(f"{csv_path} does not exist (is {d} a training run directory?)")
        algo = Path(d).name
        meta = Path(d) / "config.json"
        if meta.exists():
            try:
                config = json.loads(meta.read_text())
                algo = (config.get("agent") or {}).get("algo", algo)
            except (json.JSONDecodeError, AttributeError):
                pass
        logs.setdefault(algo, []).append(csv_path)
    return logs


def _shipped_files(pattern: str) -> dict[str, list[Path]]:
    """Files of the shipped policies' folder matching ``pattern``, by algorithm (the name's
    first part: ``sd3-dagger_seed1_progress.csv`` -> sd3-dagger)."""
    from importlib import resources

    root = Path(str(resources.files("rocketland") / "policies"))
    found: dict[str, list[Path]] = {}
    for f in sorted(root.glob(pattern)) if root.exists() else []:
        found.setdefault(f.name.split("_")[0], []).append(f)
    return found


def _shipped_learning_curves() -> dict[str, list[Path]]:
    """``NAME_curve.csv`` of the shipped policies that learned alone (Fig. 3, learning alone)."""
    return _shipped_files("*_curve.csv")


def _shipped_training_logs() -> dict[str, list[Path]]:
    """``NAME_progress.csv`` of the shipped policies (Fig. 3)."""
    return _shipped_files("*_progress*.csv")
