"""The paper's figures from an evaluation (Figs. 4-8) and from training logs (Fig. 3)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

# state columns of the evaluation trajectories (see evaluation._flat_state)
POS, VEL, EULER, RATES, MASS = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), 12


def _figure(*args, **kwargs):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kwargs)


def _stamp(fig) -> None:
    """A footer naming the machine that drew the figure (the standard for every figure)."""
    from rocketland.io import cpu_description

    fig.text(0.995, 0.002, f"drawn on {cpu_description()}", ha="right", va="bottom", fontsize=6,
             color="0.45")


def _save(fig, path: Path) -> Path:
    import io

    import matplotlib.pyplot as plt

    from rocketland.io import atomic_write_bytes

    _stamp(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def plot_trajectories(result, path: Path) -> Path:
    """Fig. 4: 3-D trajectories per controller, with a close-up of the last 100 m."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    names = list(result.controllers)
    fig = __import__("matplotlib.pyplot", fromlist=["figure"]).figure(figsize=(4.2 * len(names), 8))
    for col, name in enumerate(names):
        for row, close_up in enumerate((False, True)):
            # computed_zorder off: the zone outline stays drawn over the lines, as when they
            # were separate artists
            ax = fig.add_subplot(2, len(names), row * len(names) + col + 1, projection="3d",
                                 computed_zorder=False)
            # one collection of every case's line, in case order (one artist per line made
            # mplot3d project each apart: most of the evaluation's figure time)
            lines, colors = [], []
            for traj, rec in zip(result.trajectories[name], result.controllers[name]["episodes"], strict=True):
                s = traj["state"]
                if close_up:
                    s = s[s[:, 1] <= 100.0]
                if len(s) < 2:
                    continue
                lines.append(np.column_stack([s[:, 0], s[:, 2], s[:, 1]]))
                colors.append("tab:blue" if rec["success"] else "tab:red")
            if lines:
                ax.add_collection3d(Line3DCollection(lines, colors=colors, linewidths=0.6, alpha=0.7))
                points = np.concatenate(lines)
                ax.auto_scale_xyz(points[:, 0], points[:, 1], points[:, 2], had_data=False)
            zone = 10.0
            ax.plot([-zone, zone, zone, -zone, -zone], [-zone, -zone, zone, zone, -zone], [0] * 5, color="k")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("z [m]")
            ax.set_zlabel("y [m]")
            if close_up:
                ax.set_xlim(-30, 30)
                ax.set_ylim(-30, 30)
                ax.set_zlim(0, 100)
            ax.set_title(f"{name}" + (" (last 100 m)" if close_up else ""))
    fig.suptitle("Landing trajectories (blue: C1 met, red: not)")
    return _save(fig, path)


def plot_landing_points(result, path: Path) -> Path:
    """Fig. 5: landing points over the +-10 m (C1) and +-5 m zones."""
    names = list(result.controllers)
    cols = min(len(names), 4)  # rows of four panels: eight controllers side by side are unreadable
    rows = -(-len(names) // cols)
    fig, axes = _figure(rows, cols, figsize=(4.2 * cols, 4.2 * rows), squeeze=False)
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, names, strict=False):
        recs = result.controllers[name]["episodes"]
        pts = np.array([r["landing_point"] for r in recs])
        ok = np.array([r["success"] for r in recs])
        ax.add_patch(__import__("matplotlib.patches", fromlist=["Rectangle"]).Rectangle(
            (-10, -10), 20, 20, color="0.85", zorder=0, label="±10 m (C1)"))
        ax.add_patch(__import__("matplotlib.patches", fromlist=["Rectangle"]).Rectangle(
            (-5, -5), 10, 10, fill=False, ls="--", color="0.4", zorder=1, label="±5 m"))
        ax.scatter(pts[ok, 0], pts[ok, 1], s=12, color="tab:blue", label="C1 met", zorder=2)
        ax.scatter(pts[~ok, 0], pts[~ok, 1], s=12, color="tab:red", label="not met", zorder=2)
        lim = max(15.0, float(np.nanmax(np.abs(pts))) * 1.1) if len(pts) else 15.0
        lim = min(lim, 200.0)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]")
        ax.set_title(f"{name}: {ok.mean():.0%} meet C1")
        ax.legend(fontsize=7, loc="upper right")
    return _save(fig, path)


def _case_series(result, case: int):
    for name in result.controllers:
        trajs = result.trajectories[name]
        if case < len(trajs):
            yield name, trajs[case]


def plot_case(result, path: Path, quantity: str, case: int) -> Path:
    """Figs. 6-8 for one case: ``quantity`` is "velocity", "euler" or "control"."""
    labels = {"velocity": ["vx [m/s]", "vy [m/s]", "vz [m/s]"],
              "euler": ["pitch ϕ [deg]", "yaw ψ [deg]", "roll γ [deg]"],
              "control": ["a1 (throttle)", "a2 (δy / δmax)", "a3 (δz / δmax)"]}[quantity]
    fig, axes = _figure(3, 1, figsize=(7, 7), sharex=True)
    for name, traj in _case_series(result, case):
        t = traj["time"]
        if quantity == "velocity":
            data = traj["state"][:, VEL]
        elif quantity == "euler":
            data = traj["state"][:, EULER]
        else:
            data, t = traj["action"], t[1:]
        for k in range(3):
            axes[k].plot(t[: len(data)], data[:, k], label=name, lw=1.2)
    for k, ax in enumerate(axes):
        ax.set_ylabel(labels[k])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    titles = {"velocity": "Fig. 6: velocities", "euler": "Fig. 7: Euler angles", "control": "Fig. 8: commands"}
    fig.suptitle(f"{titles[quantity]}, case {case + 1}")
    return _save(fig, path)


def read_training_log(path: Path) -> dict[str, np.ndarray]:
    """Columns of a training ``progress.csv`` as float arrays (blank cells as NaN); a run's
    long-format ``metrics.csv`` (``global_step,tag,value``) is read as its episode rows."""
    with open(path, newline="") as fh:
        header = fh.readline().strip()
    if header == "global_step,tag,value":
        from rocketland.io import progress_rows

        rows_ = np.asarray(progress_rows(path), dtype=float).reshape(-1, 5)
        keys = ("episode", "global_step", "episodic_return", "episodic_length", "success_rate")
        return {k: rows_[:, i] for i, k in enumerate(keys)} if len(rows_) else {}
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    out = {}
    for key in rows[0]:
        values = []
        for row in rows:
            try:
                values.append(float(row[key]))
            except (TypeError, ValueError):
                values.append(np.nan)
        out[key] = np.asarray(values)
    return out


def _imitation_record_rounds(log_path: Path) -> list[dict] | None:
    """``training.imitation.rounds`` of the policy file beside ``log_path``
    (``NAME_progress.csv`` -> ``NAME.json``, a run's ``metrics.csv`` -> ``policy.json``)."""
    import json

    log_path = Path(log_path)
    if log_path.name == "metrics.csv":
        meta = log_path.with_name("policy.json")
    else:
        meta = log_path.with_name(log_path.name.replace("_progress", "")).with_suffix(".json")
    try:
        rounds = json.loads(meta.read_text())["training"]["imitation"]["rounds"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return rounds if isinstance(rounds, list) else None


def _round_rates(log_path: Path, key: str, learner_only: bool) -> np.ndarray | None:
    """``key`` of every round (or of the learner's rounds) of the imitation record beside
    ``log_path``, in %; None where the record or the key is missing."""
    try:
        rates = [100.0 * float(r[key]) for r in _imitation_record_rounds(log_path) or []
                 if not learner_only or r.get("flown_by") == "learner"]
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
    return np.asarray(rates) if rates else None


def imitation_rounds(log_path: Path) -> np.ndarray | None:
    """Learner C1 rate (%) in each DAgger round of the run that wrote ``log_path``, from the
    policy file beside it (its ``training.imitation.rounds``); None without an imitation
    phase."""
    return _round_rates(log_path, "success_rate", learner_only=True)


def imitation_validation(log_path: Path) -> np.ndarray | None:
    """C1 rate (%) of every refit on the validation landings (``imitation.select_episodes``),
    refit 0 (after the teacher's flights) to the last; None where the run did not validate.
    Refit k is the actor that flies DAgger round k + 1."""
    return _round_rates(log_path, "validation_success_rate", learner_only=False)


def _mean_and_spread(ax, x: np.ndarray, runs: np.ndarray, **line_kw) -> str:
    """The mean of ``runs`` [seeds, len(x)] as a line, shaded min-max where there are several
    seeds; returns the line's colour."""
    line, = ax.plot(x, runs.mean(axis=0), **line_kw)
    if len(runs) > 1:
        ax.fill_between(x, runs.min(axis=0), runs.max(axis=0), color=line.get_color(), alpha=0.2)
    return line.get_color()


def plot_training_curves(logs: dict[str, list[Path]], path: Path, x_key: str = "episode",
                         y_key: str = "episodic_return", window: int = 50) -> Path | None:
    """Fig. 3: episodic return against episodes, one line per algorithm (mean of its seeds,
    shaded min-max across seeds), smoothed with a moving average of ``window`` episodes. Runs
    that imitated a teacher first get a left panel: the learner's C1 rate in each DAgger round
    (mean of the seeds, shaded min-max), the part of training the return curve does not show,
    and, where the run validated its refits, the same actor's C1 rate on the validation
    landings (dashed; one point more: the last refit, flown by no round)."""
    dagger = {algo: [r for r in map(imitation_rounds, files) if r is not None]
              for algo, files in logs.items()}
    dagger = {algo: runs for algo, runs in dagger.items() if runs}
    validation = {algo: [v for v in map(imitation_validation, files) if v is not None]
                  for algo, files in logs.items()}
    if dagger:
        fig, (ax_im, ax) = _figure(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [2, 3]})
    else:
        fig, ax = _figure(figsize=(7, 4))
    drawn = False
    for algo, files in logs.items():
        curves = []
        for f in files:
            data = read_training_log(Path(f))
            if x_key not in data or y_key not in data:
                continue
            x, y = data[x_key], data[y_key]
            keep = np.isfinite(x) & np.isfinite(y)
            x, y = x[keep], y[keep]
            if len(y) == 0:
                continue
            w = min(window, len(y))  # trailing mean over whole windows: no zero-padded ends
            curves.append((x[w - 1:], np.convolve(y, np.ones(w) / w, mode="valid")))
        if not curves:
            continue
        grid = np.linspace(max(c[0][0] for c in curves), min(c[0][-1] for c in curves), 300)
        stacked = np.array([np.interp(grid, x, y) for x, y in curves])
        color = _mean_and_spread(ax, grid, stacked, label=f"{algo} ({len(curves)} seed{'s' * (len(curves) > 1)})")
        if algo in dagger:
            n = min(len(r) for r in dagger[algo])
            _mean_and_spread(ax_im, np.arange(1, n + 1), np.array([r[:n] for r in dagger[algo]]),
                             label=algo, marker="o", color=color)
        if validation.get(algo):  # refit k flies round k + 1; the last refit goes to RL
            m = min(len(v) for v in validation[algo])
            _mean_and_spread(ax_im, np.arange(1, m + 1), np.array([v[:m] for v in validation[algo]]),
                             label=f"{algo}, validation landings", marker="s",
                             linestyle="--", color=color, markersize=4)
        drawn = True
    if not drawn:
        import matplotlib.pyplot as plt

        plt.close(fig)
        return None
    if dagger:
        ax_im.set_xlabel("DAgger round (the actor that flies it)")
        ax_im.set_ylabel("learner's landings meeting C1 (%)")
        ax_im.set_ylim(-2, 102)
        ax_im.grid(alpha=0.3)
        ax_im.legend(loc="lower right", fontsize="small")
        ax_im.set_title("imitation of the guidance baseline")
    ax.set_xlabel(x_key.replace("_", " ") + (" (RL phase)" if dagger else ""))
    ax.set_ylabel("episodic return")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Fig. 3: reward during training")
    return _save(fig, path)


def write_figures(result, out_dir: Path, training_logs: dict[str, list[Path]] | None = None,
                  case: int = 25, learning_curves: dict[str, list[Path]] | None = None) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    case = min(case, len(result.cases) - 1)
    paths = [
        plot_trajectories(result, out_dir / "fig4_trajectories.png"),
        plot_landing_points(result, out_dir / "fig5_landing_points.png"),
        plot_case(result, out_dir / "fig6_velocities.png", "velocity", case),
        plot_case(result, out_dir / "fig7_euler_angles.png", "euler", case),
        plot_case(result, out_dir / "fig8_controls.png", "control", case),
    ]
    if training_logs:
        p = plot_training_curves(training_logs, out_dir / "fig3_training_curves.png")
        if p:
            paths.append(p)
    if learning_curves:
        p = plot_learning_alone(learning_curves, out_dir / "fig3_learning_alone.png")
        if p:
            paths.append(p)
    return paths


LEARNING_CURVE_HEADER = "kind,global_step,episodes,value"


def learning_curve_rows(metrics_csv: Path, bucket_steps: int = 1_000_000,
                        max_bytes: int | None = None) -> list[tuple]:
    """A run's ``metrics.csv`` condensed for Fig. 3: per ``bucket_steps`` env steps the mean
    return of the episodes that ended in it (``("return", step, episodes so far, mean)``),
    and every periodic evaluation's C1 rate (``("eval_c1", step, episodes so far, rate)``).
    A PPO run ends hundreds of thousands of episodes; this keeps a few hundred rows. Only the
    first ``max_bytes`` of the file are read (a checkpoint's offset)."""
    from rocketland.io import read_metrics_log

    text = read_metrics_log(metrics_csv, max_bytes)
    rows: list[tuple] = []
    episodes, bucket, total, count = 0, None, 0.0, 0
    step_text = "0"
    for line in text.splitlines():
        step_text, _, rest = line.partition(",")
        tag, _, value = rest.rpartition(",")
        if tag == "charts/episodic_return":
            step = int(step_text)
            b = step // bucket_steps
            if bucket is not None and b != bucket and count:
                rows.append(("return", (bucket + 1) * bucket_steps, episodes, total / count))
                total, count = 0.0, 0
            bucket = b
            episodes += 1
            total += float(value)
            count += 1
        elif tag == "eval/success_rate":
            rows.append(("eval_c1", int(step_text), episodes, float(value)))
    if count:
        rows.append(("return", int(step_text), episodes, total / count))
    return rows


def write_learning_curve(metrics_csv: Path, out: Path, bucket_steps: int = 1_000_000) -> Path:
    """:func:`learning_curve_rows` as a small CSV (``NAME_curve.csv`` beside a policy file)."""
    from rocketland.io import atomic_write_bytes

    rows = learning_curve_rows(metrics_csv, bucket_steps)
    lines = [LEARNING_CURVE_HEADER] + [f"{k},{s},{e},{v!r}" for k, s, e, v in rows]
    atomic_write_bytes(Path(out), ("\n".join(lines) + "\n").encode())
    return Path(out)


def read_learning_curve(path: Path) -> dict[str, np.ndarray]:
    """``{"return": [n, 3], "eval_c1": [m, 3]}`` arrays of (global_step, episodes, value)."""
    out: dict[str, list] = {"return": [], "eval_c1": []}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            out.setdefault(row["kind"], []).append((float(row["global_step"]), float(row["episodes"]),
                                                    float(row["value"])))
    return {k: np.asarray(v, dtype=float).reshape(-1, 3) for k, v in out.items()}


def plot_learning_alone(curves: dict[str, list[Path]], path: Path, source: str = "") -> Path | None:
    """Fig. 3 as the paper draws it, for runs that learned alone: episodic return (top) and
    the C1 rate of the periodic evaluations (bottom), against episodes (left) and env steps
    (right); per algorithm the mean of its seeds with the min-max band. ``source`` (e.g. the
    CPU) goes into the title."""
    fig, axes = _figure(2, 2, figsize=(11, 7), sharey="row")
    drawn = False
    for algo, files in curves.items():
        data = [read_learning_curve(Path(f)) for f in files]
        color = None
        for row, (kind, scale) in enumerate((("return", 1.0), ("eval_c1", 100.0))):
            series = [d[kind] for d in data if len(d.get(kind, ())) > 1]
            if not series:
                continue
            for col, xi in enumerate((1, 0)):  # episodes, env steps
                lo = max(s[0, xi] for s in series)
                hi = min(s[-1, xi] for s in series)
                if hi <= lo:
                    continue
                grid = np.linspace(lo, hi, 200)
                stacked = np.array([np.interp(grid, s[:, xi], s[:, 2] * scale) for s in series])
                label = f"{algo} ({len(series)} seed{'s' * (len(series) > 1)})"
                color = _mean_and_spread(axes[row, col], grid, stacked, label=label, color=color)
                drawn = True
    if not drawn:
        import matplotlib.pyplot as plt

        plt.close(fig)
        return None
    for col, name in enumerate(("episodes", "env steps")):
        axes[1, col].set_xlabel(name)
    axes[0, 0].set_ylabel("episodic return (training reward)")
    axes[1, 0].set_ylabel("periodic evaluation, C1 (%)")
    axes[1, 0].set_ylim(-2, 102)
    from matplotlib.ticker import EngFormatter

    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 150k, 50M: long counts overlap
    for ax in (axes[0, 0], axes[1, 0]):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
            break
    fig.suptitle("Fig. 3: learning alone" + (f" ({source})" if source else ""))
    return _save(fig, path)
