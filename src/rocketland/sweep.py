"""Sweeps: every (recipe, seed, override) combination as an ordinary training run, fanned out
by Ray, resumable as a whole.

``rocketland sweep --config A.toml --config B.toml --seeds 0 1 2 --set run.total_steps=1e6
--out DIR`` plans one run per combination in ``DIR/runs/<group>/seed<S>`` (a ``group`` is a
recipe with one value of each ``--set`` key given several values) and hands each unfinished
run to Ray as a task of ``--cpus-per-run`` cores. Ray does the placement (one run per core of
this machine by default, or of a cluster with ``--address``) and retries a run whose worker
died. A task resumes its run from its newest checkpoint, so rerunning the same command after
a crash or Ctrl-C skips the finished runs and continues the others; each run's result is
that of an uninterrupted run (exact resume, :mod:`rocketland.training`).

``DIR/sweep.json`` (the manifest, replaced atomically; this process is its only writer)
lists every run with its status: ``pending`` (not started, or interrupted before its first
write), ``running`` (its run directory was written during this sweep), ``finished`` (its
``policy.json`` exists) or ``failed`` (with the error). Ray and its extra are imported only
here, lazily: the base install runs without them.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import hashlib
import itertools
import json
import os
import re
import shutil
import socket
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rocketland.io import atomic_write_json

SWEEP_FORMAT = "rocketland-sweep/1"
MANIFEST = "sweep.json"
RUNS = "runs"
STATUSES = ("pending", "running", "finished", "failed")
OVERRIDE_SECTIONS = ("agent", "run", "imitation", "env_kwargs")
LOCK_WAIT_S = 120.0  # a killed sweep's orphaned worker may hold its run for a moment
EXTRA_HINT = "pip install 'rocketland[sweep]'"


class MissingExtra(ImportError):
    """An optional dependency (the ``sweep`` extra) is not installed."""


class Busy(RuntimeError):
    """A run directory or sweep folder is locked by another process."""


def require(module: str, what: str) -> Any:
    """``import module``, or :class:`MissingExtra` saying how to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] == module.split(".")[0]:
            raise MissingExtra(f"{what} needs {module.split('.')[0]}, which is not installed: "
                               f"{EXTRA_HINT}") from exc
        raise


# ---------------------------------------------------------------------------------------
# planning

def parse_override(text: str) -> tuple[str, Any]:
    """``"agent.gamma=0.99"`` -> ``("agent.gamma", 0.99)``. The value is read as a TOML value
    (``[64, 64]``, ``true``, ``1e-3``, ``"constant"``); anything TOML cannot read is a plain string
    (``agent.lr_schedule=constant``). Keys are ``section.field`` (sections :data:`OVERRIDE_SECTIONS`,
    ``env_kwargs`` nested as deep as its tables go) or ``preset``."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"--set {text!r}: expected key=value, e.g. agent.gamma=0.99")
    parts = key.split(".")
    if key != "preset" and (parts[0] not in OVERRIDE_SECTIONS or len(parts) < 2 or not all(parts)):
        raise ValueError(f"--set {text!r}: the key must be preset or SECTION.FIELD with SECTION one of "
                         f"{', '.join(OVERRIDE_SECTIONS)}")
    if key == "run.seed":
        raise ValueError("--set run.seed: give the seeds with --seeds")
    if parts[0] != "env_kwargs" and len(parts) > 2:
        raise ValueError(f"--set {text!r}: [{parts[0]}] has no nested tables")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def _set_key(data: dict[str, Any], key: str, value: Any) -> None:
    *tables, name = key.split(".")
    node = data
    for t in tables:
        child = node.setdefault(t, {})
        if not isinstance(child, dict):
            raise ValueError(f"--set {key}: {'.'.join(tables)} is not a table in the recipe")
        node = child
    node[name] = value


def _slug(text: str) -> str:
    """A folder name from an override label: letters, digits and ``._=+-`` kept."""
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text).strip("_") or "_"


def config_digest(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class PlannedRun:
    """One training run of a sweep."""

    name: str                  # "<group>/seed<S>", unique in the sweep
    group: str                 # recipe name, plus the varied overrides' values
    recipe: str                # path of the recipe file
    seed: int
    overrides: dict[str, Any]  # every --set applied to the recipe
    config: dict[str, Any] = field(repr=False)  # the resolved TrainConfig (config.json)

    @property
    def run_dir(self) -> str:
        return f"{RUNS}/{self.name}"

    @property
    def total_steps(self) -> int:
        return int(self.config["run"]["total_steps"])


def plan_sweep(recipes: list[str | Path], seeds: list[int], overrides: list[str] = (),
               cpus_per_run: int = 1) -> list[PlannedRun]:
    """Every (recipe, override combination, seed) as a :class:`PlannedRun`, validated by the
    config's own validation (a bad value raises ValueError naming the field and its range).

    ``--set`` keys given once apply to every run; a key given several times is an axis of
    the grid (one group per value, product over such keys). A recipe that leaves
    ``run.num_threads`` at 0 gets ``cpus_per_run``: 0 picks the cores not busy when the run
    starts, and a thread count that depends on the load can change the arithmetic of a run
    started in another sweep attempt."""
    from rocketland.config import config_from_dict

    if not recipes:
        raise ValueError("--config: give at least one recipe")
    if not seeds:
        raise ValueError("--seeds: give at least one seed")
    duplicated = sorted({s for s in seeds if list(seeds).count(s) > 1})
    if duplicated:
        raise ValueError(f"--seeds: {', '.join(map(str, duplicated))} given more than once")
    axes: dict[str, list[Any]] = {}
    for text in overrides:
        key, value = parse_override(text)
        values = axes.setdefault(key, [])
        if value in values:
            raise ValueError(f"--set {text!r}: {key} = {value!r} given more than once")
        values.append(value)
    varied = [k for k, v in axes.items() if len(v) > 1]
    combos = [dict(zip(axes, values, strict=True)) for values in itertools.product(*axes.values())]
    names: dict[str, str] = {}
    runs: list[PlannedRun] = []
    for recipe in recipes:
        path = Path(recipe)
        stem = _slug(path.stem)
        if stem in names and names[stem] != str(path):
            raise ValueError(f"--config: {names[stem]} and {path} are both named {stem!r}; the "
                             "run folders are named after the recipe, rename one")
        names[stem] = str(path)
        base = _read_recipe(path)
        for combo in combos:
            label = "+".join(_slug(f"{k}={_show(combo[k])}") for k in varied)
            group = stem + (f"+{label}" if label else "")
            for seed in seeds:
                data = copy.deepcopy(base)
                for key, value in combo.items():
                    _set_key(data, key, value)
                _set_key(data, "run.seed", seed)
                try:
                    cfg = config_from_dict(data)
                except ValueError as exc:
                    raise ValueError(f"{path} with {_describe(combo)}seed {seed}: {exc}") from exc
                if cfg.run.num_threads == 0:
                    cfg.run.num_threads = cpus_per_run
                runs.append(PlannedRun(f"{group}/seed{seed}", group, str(path), int(seed),
                                       dict(combo), cfg.to_dict()))
    return runs


def _show(value: Any) -> str:
    return json.dumps(value, separators=(",", ":")) if not isinstance(value, str) else value


def _describe(combo: dict[str, Any]) -> str:
    return "".join(f"--set {k}={_show(v)}, " for k, v in combo.items())


def _read_recipe(path: Path) -> dict[str, Any]:
    """The recipe's tables, its ``base`` chain merged in (as ``rocketland train`` reads it)."""
    from rocketland.config import read_config_tables

    if not path.is_file():
        raise FileNotFoundError(f"--config {path} does not exist (or is not a file)")
    return read_config_tables(path)


# ---------------------------------------------------------------------------------------
# what is on disk

def run_state(run_dir: Path) -> tuple[str, int]:
    """``("finished" | "checkpoint" | "new", env steps)`` of a run directory: finished = its
    ``policy.json`` exists (written last); checkpoint = resumable; new = nothing to resume
    (what a start that died before its first checkpoint left is removed when it starts)."""
    if (run_dir / "policy.json").is_file():
        return "finished", _checkpoint_step(run_dir)
    if (run_dir / "checkpoints" / "latest.json").is_file():
        return "checkpoint", _checkpoint_step(run_dir)
    return "new", 0


def _checkpoint_step(run_dir: Path) -> int:
    try:
        return int(json.loads((run_dir / "checkpoints" / "latest.json").read_text())["global_step"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def logged_step(run_dir: Path) -> int | None:
    """The env step of the last complete row of ``metrics.csv`` (None: no row yet)."""
    path = run_dir / "metrics.csv"
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            tail = fh.read()
    except OSError:
        return None
    for line in reversed(tail.split(b"\n")[:-1]):  # the piece after the last newline may be half a row
        head = line.split(b",", 1)[0]
        if head.isdigit():
            return int(head)
    return None


def disk_config(run_dir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((run_dir / "config.json").read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise ValueError(f"{run_dir / 'config.json'} is not readable JSON: {exc}") from exc


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                return _first_difference(a.get(key), b.get(key), f"{prefix}{key}.")
    return f"{prefix.rstrip('.')}: {a!r} (planned) vs {b!r} (on disk)"


# ---------------------------------------------------------------------------------------
# one run, inside a Ray worker

@contextlib.contextmanager
def _locked(path: Path, wait_s: float):
    """An exclusive ``flock`` on ``path``: two processes never train one run directory."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise Busy(f"{path.parent} is in use by another process "
                                       f"(lock {path.name} held for {wait_s:.0f} s)") from None
                time.sleep(0.5)
        yield
    finally:
        os.close(fd)


def train_run(run_dir: str, config: dict[str, Any], tensorboard: bool = True) -> dict[str, Any]:
    """Bring one run to its end: skip it when finished, resume it from its newest checkpoint,
    or start it (removing what a start that died before its first checkpoint left). The
    function a Ray task runs; also callable directly."""
    from rocketland.config import config_from_dict
    from rocketland.training import make_trainer, resume_trainer

    path = Path(run_dir)
    with _locked(path / ".sweep.lock", LOCK_WAIT_S):
        state, step = run_state(path)
        if state == "finished":
            return {"action": "skipped", "resumed_from_step": None, "global_step": step, "eval": {}}
        if state == "checkpoint":
            trainer = resume_trainer(path, progress=False, tensorboard=tensorboard)
            action = "resumed"
        else:
            trainer = make_trainer(config_from_dict(config), path, force=True, progress=False,
                                   tensorboard=tensorboard)
            action = "started"
        start = trainer.global_step
        summary = trainer.train()
    return {"action": action, "resumed_from_step": start if action == "resumed" else None,
            "global_step": int(summary["global_step"]), "eval": summary.get("eval", {})}


# ---------------------------------------------------------------------------------------
# the sweep

def manifest_path(out: str | Path) -> Path:
    return Path(out) / MANIFEST


def read_manifest(out: str | Path) -> dict[str, Any]:
    path = manifest_path(out)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: {out} is not a sweep folder "
                                "(rocketland sweep writes it)")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path} is not readable JSON: {exc}") from exc
    if not isinstance(data, dict) or data.get("format") != SWEEP_FORMAT or not isinstance(data.get("runs"), list):
        raise ValueError(f"{path} is not a {SWEEP_FORMAT} manifest")
    return data


def check_out_dir(out: Path, runs: list[PlannedRun], force: bool) -> dict[str, Any] | None:
    """``--out`` must be new, empty or a sweep folder. A sweep planned otherwise (other runs,
    or a run configured differently) is refused without ``force``, naming the difference.
    Returns the earlier manifest, if any."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a directory")
    entries = sorted(p.name for p in out.iterdir() if p.name != ".sweep.lock") if out.is_dir() else []
    if not entries:
        return None
    if not manifest_path(out).is_file():
        shown = ", ".join(entries[:5])
        raise ValueError(f"--out {out} holds files that are not a sweep ({shown}); choose a new or "
                         "empty folder")
    old = read_manifest(out)
    if force:
        return old
    before = {r.get("name"): r.get("config_digest") for r in old["runs"]}
    now = {r.name: config_digest(r.config) for r in runs}
    if set(before) != set(now):
        added, dropped = sorted(set(now) - set(before)), sorted(set(before) - set(now))
        raise ValueError(f"--out {out} holds a sweep of other runs (new here: {', '.join(added) or '-'}; "
                         f"not planned here: {', '.join(dropped) or '-'}); rerun its own command, choose "
                         "another --out, or pass --force (runs planned differently start over)")
    for r in runs:
        if before[r.name] != now[r.name]:
            raise ValueError(f"--out {out}: run {r.name} was planned with another configuration; "
                             "rerun the sweep's own command, choose another --out, or pass --force "
                             "(runs planned differently start over)")
    return old


def _prepare_run_dirs(out: Path, runs: list[PlannedRun], force: bool) -> None:
    """A run directory whose ``config.json`` is not the planned configuration is refused, or
    with ``force`` removed (its run starts over)."""
    for r in runs:
        d = out / r.run_dir
        on_disk = disk_config(d)
        if on_disk is None or on_disk == r.config:
            continue
        if not force:
            raise ValueError(f"{d} holds a run of another configuration "
                             f"({_first_difference(r.config, on_disk)}); pass --force to start it over")
        shutil.rmtree(d)


class Manifest:
    """``DIR/sweep.json``: the plan and every run's status, replaced atomically on change."""

    def __init__(self, out: Path, runs: list[PlannedRun], spec: dict[str, Any]):
        self.path = manifest_path(out)
        self.spec = spec
        self.entries = {r.name: {"name": r.name, "group": r.group, "recipe": r.recipe, "seed": r.seed,
                                 "overrides": r.overrides, "run_dir": r.run_dir,
                                 "config_digest": config_digest(r.config), "status": "pending",
                                 "total_steps": r.total_steps, "global_step": 0, "action": None,
                                 "resumed_from_step": None, "error": None} for r in runs}
        self._written: str | None = None

    def set(self, name: str, **values: Any) -> None:
        self.entries[name].update(values)

    def counts(self) -> dict[str, int]:
        return {s: sum(e["status"] == s for e in self.entries.values()) for s in STATUSES}

    def write(self) -> None:
        data = {"format": SWEEP_FORMAT, **self.spec, "counts": self.counts(),
                "runs": list(self.entries.values())}
        text = json.dumps(data, sort_keys=True)
        if text != self._written:
            atomic_write_json(self.path, data)
            self._written = text


def init_ray(address: str | None, num_cpus: int | None) -> tuple[Any, bool]:
    """``ray.init`` on this machine (``num_cpus`` cores, default every core) or, with
    ``address``, on an existing cluster; returns the ``ray`` module and whether this call
    started it (a Ray already initialised in this process is used as it is)."""
    ray = require("ray", "rocketland sweep")
    if ray.is_initialized():
        return ray, False
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "logging_level": "WARNING"}
    if address:
        ray.init(address=address, **kwargs)
    else:
        # Ray starts its workers at nice 15 (RAY_worker_niceness) to keep the driver responsive;
        # here the workers are the training runs, and at 15 a shared machine's other jobs
        # starve them (measured: docs/results.md). A value set by the user is kept.
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(num_cpus=num_cpus, **kwargs)
    return ray, True


def run_sweep(recipes: list[str | Path], seeds: list[int], out: str | Path, *,
              overrides: list[str] = (), address: str | None = None, num_cpus: int | None = None,
              cpus_per_run: int = 1, max_retries: int = 2, force: bool = False,
              progress: bool = True, tensorboard: bool = True, poll_s: float = 1.0) -> dict[str, Any]:
    """Plan the sweep, write its manifest, hand every unfinished run to Ray and follow them to
    the end (see the module docstring). Returns the final manifest. A failed run is recorded
    and the others go on."""
    if not 1 <= cpus_per_run <= 1024:
        raise ValueError(f"--cpus-per-run must be in [1, 1024], got {cpus_per_run}")
    if not 0 <= max_retries <= 100:
        raise ValueError(f"--max-retries must be in [0, 100], got {max_retries}")
    if num_cpus is not None and not 1 <= num_cpus <= 65_536:
        raise ValueError(f"--num-cpus must be in [1, 65536], got {num_cpus}")
    if num_cpus is not None and address:
        raise ValueError("--num-cpus is for a local Ray instance; a cluster (--address) has its own")
    out = Path(os.path.abspath(out))
    runs = plan_sweep(recipes, seeds, overrides, cpus_per_run)
    check_out_dir(out, runs, force)
    out.mkdir(parents=True, exist_ok=True)
    with _locked(out / ".sweep.lock", 0.0):
        _prepare_run_dirs(out, runs, force)
        spec = {"recipes": [str(r) for r in recipes], "seeds": list(seeds), "overrides": list(overrides),
                "cpus_per_run": cpus_per_run, "address": address,
                "driver": {"host": socket.gethostname(), "pid": os.getpid()}}
        manifest = Manifest(out, runs, spec)
        todo = []
        for r in runs:
            state, step = run_state(out / r.run_dir)
            if state == "finished":
                manifest.set(r.name, status="finished", global_step=step, action="skipped")
            else:
                manifest.set(r.name, global_step=step)
                todo.append(r)
        manifest.write()
        if todo:
            _drive(manifest, out, todo, address, num_cpus, cpus_per_run, max_retries, progress,
                   tensorboard, poll_s)
        return json.loads(manifest.path.read_text())


def _drive(manifest: Manifest, out: Path, todo: list[PlannedRun], address: str | None,
           num_cpus: int | None, cpus_per_run: int, max_retries: int, progress: bool,
           tensorboard: bool, poll_s: float) -> None:
    from tqdm import tqdm

    ray, started_here = init_ray(address, num_cpus)
    task = ray.remote(train_run).options(num_cpus=cpus_per_run, max_retries=max_retries,
                                         retry_exceptions=False)
    started = time.time()
    refs = {task.remote(str(out / r.run_dir), r.config, tensorboard): r for r in todo}
    total = sum(e["total_steps"] for e in manifest.entries.values())
    done = sum(e["global_step"] for e in manifest.entries.values())
    bar = tqdm(total=total, initial=done, unit="step", desc="sweep", disable=not progress,
               dynamic_ncols=True, smoothing=0.05, file=sys.stderr)
    waiting = list(refs)
    try:
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=len(waiting), timeout=poll_s)
            for ref in ready:
                r = refs[ref]
                try:
                    result = ray.get(ref)
                except Exception as exc:  # a RayTaskError wraps the run's own exception
                    cause = getattr(exc, "cause", None) or exc
                    manifest.set(r.name, status="failed", error=f"{type(cause).__name__}: {cause}"[:2000])
                    continue
                manifest.set(r.name, status="finished", global_step=result["global_step"],
                             action=result["action"], resumed_from_step=result["resumed_from_step"],
                             error=None)
            for ref in waiting:  # follow the running ones on disk
                r = refs[ref]
                d = out / r.run_dir
                step = logged_step(d)
                try:
                    fresh = (d / "metrics.csv").stat().st_mtime >= started
                except OSError:
                    fresh = False
                if fresh and step is not None:
                    manifest.set(r.name, status="running", global_step=min(step, r.total_steps))
            manifest.write()
            now = sum(e["global_step"] for e in manifest.entries.values())
            bar.update(now - done)
            done = now
            c = manifest.counts()
            bar.set_postfix_str(f"finished {c['finished']}/{len(manifest.entries)}, running "
                                f"{c['running']}, failed {c['failed']}", refresh=False)
    except BaseException:
        # Ctrl-C or a kill of this process: the runs stop with Ray; their checkpoints stay
        for ref in waiting:
            manifest.set(refs[ref].name, status="pending")
        manifest.write()
        raise
    finally:
        bar.close()
        if started_here:
            ray.shutdown()


def format_manifest(data: dict[str, Any]) -> str:
    """One line per run: status, env steps, what this sweep did with it."""
    width = max((len(r["name"]) for r in data["runs"]), default=4)
    lines = [f"{'run':<{width}}  {'status':<8}  {'env steps':>22}  action"]
    for r in data["runs"]:
        steps = f"{r['global_step']:,} / {r['total_steps']:,}"
        action = r.get("action") or "-"
        if r.get("resumed_from_step") is not None:
            action += f" from step {r['resumed_from_step']:,}"
        if r.get("error"):
            action += f": {r['error'].splitlines()[0]}"
        lines.append(f"{r['name']:<{width}}  {r['status']:<8}  {steps:>22}  {action}")
    return "\n".join(lines)
