"""``rocketland evaluate``: every controller on the same seeded Table-2 cases, with figures."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate", help="evaluate controllers on seeded Table-2 cases and draw the paper's figures",
        description="Fly each controller on the same seeded start states (paper Table 2) in the "
                    "full 6-DOF environment; print the paper's Tables 4-5 beside ours; write "
                    "results.json, results.csv, trajectories.npz and the figures to --out.")
    p.add_argument("--controller", action="append", metavar="NAME",
                   help="sd3, td3, ddpg (shipped policies) or gfold (guidance baseline); repeatable. "
                        "Default: every shipped controller")
    p.add_argument("--policy", action="append", metavar="PATH", default=[],
                   help="a policy.json (or its run directory) written by `rocketland train`; repeatable")
    p.add_argument("--episodes", type=int, default=100, help="number of cases (default 100, as the paper)")
    p.add_argument("--seed", type=int, default=0, help="seed of the case generator (default 0)")
    p.add_argument("--out", type=Path, default=Path("results"), help="output directory (default ./results)")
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

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    controllers: list = []
    names = args.controller or ([] if args.policy else evaluation.available_shipped_controllers())
    for name in names:
        controllers.append(evaluation.make_controller(name))
    for i, path in enumerate(args.policy):
        c = evaluation.load_policy_controller(path)
        if any(c.name == other.name for other in controllers):
            c.name = f"{c.name}_{i + 1}"
        controllers.append(c)
    start = time.perf_counter()
    cases = evaluation.evaluation_cases(args.episodes, args.seed)
    result = evaluation.evaluate(controllers, cases, seed=args.seed, progress=not args.quiet,
                                 batched=not args.sequential, workers=args.workers)
    paths = evaluation.write_results(result, args.out)
    print(evaluation.format_table(result))
    if not args.no_figures:
        logs = _training_logs(args.training_runs) if args.training_runs else _shipped_training_logs()
        figures = plots.write_figures(result, args.out, logs, case=evaluation.FIGURE_CASE)
        print(f"figures: {', '.join(str(p) for p in figures)}")
    print(f"results: {paths['json']}, {paths['csv']} ({time.perf_counter() - start:.0f} s)")
    return 0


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


def _shipped_training_logs() -> dict[str, list[Path]]:
    from importlib import resources

    root = Path(str(resources.files("rocketland") / "policies"))
    logs: dict[str, list[Path]] = {}
    for f in sorted(root.glob("*_progress*.csv")) if root.exists() else []:
        logs.setdefault(f.name.split("_")[0], []).append(f)
    return logs
