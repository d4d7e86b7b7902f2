"""Small file helpers shared by the experiment layer: atomic writes, JSON without surprises."""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: str | Path, write: Callable[[BinaryIO], Any]) -> None:
    """Call ``write(fh)`` on a temporary file in the same directory, fsync, then
    ``os.replace``: a reader sees the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


TEMPORARY_PATTERN = ".*.tmp"  # names atomic_write gives its temporary files


def remove_stale_temporaries(directory: str | Path, depth: int = 2) -> list[Path]:
    """Remove the temporary files (``.NAME.XXXX.tmp``) that :func:`atomic_write` leaves
    behind when its process is killed, in ``directory`` and its sub-folders down to
    ``depth``. Call it only where no other process is writing. Returns what was removed."""
    removed = []
    folders = [Path(directory)]
    for _ in range(depth + 1):
        below = []
        for folder in folders:
            if not folder.is_dir():
                continue
            for p in folder.iterdir():
                if p.is_file() and not p.is_symlink() and p.match(TEMPORARY_PATTERN):
                    p.unlink(missing_ok=True)
                    removed.append(p)
                elif p.is_dir() and not p.is_symlink():
                    below.append(p)
        folders = below
    return removed


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(value: Any) -> Any:
    """NumPy scalars and arrays to plain Python; non-finite floats to None (valid JSON)."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        v = float(value)
        return v if np.isfinite(v) else None
    return value


def atomic_write_json(path: str | Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n")


def read_metrics_log(metrics_csv: str | Path, limit: int | None = None) -> str:
    """A run's ``metrics.csv`` as text (its first ``limit`` bytes when given: a checkpoint's
    offset), refused with a ValueError where it is shorter than that or holds NUL bytes."""
    with open(metrics_csv, "rb") as fh:
        data = fh.read(limit if limit is not None else -1)
    if limit is not None and len(data) < limit:
        raise ValueError(f"{metrics_csv} holds {len(data)} bytes, fewer than the {limit} that the "
                         "checkpoint covers (damaged or truncated outside the run)")
    nul = data.find(b"\x00")
    if nul >= 0:
        raise ValueError(f"{metrics_csv} holds NUL bytes from byte {nul} on (damaged)")
    return data.decode("utf-8", errors="replace")


def progress_rows(metrics_csv: str | Path, limit: int | None = None) -> list[tuple]:
    """``(episode, global_step, return, length, success_rate)`` per finished episode, from a
    run's long-format ``metrics.csv`` (its first ``limit`` bytes when given)."""
    text = read_metrics_log(metrics_csv, limit)
    rows: list[list] = []
    for number, line in enumerate(text.splitlines()[1:], start=2):
        parts = line.split(",")
        if len(parts) != 3:
            continue
        step, tag, value = parts
        if tag in ("charts/episodic_return", "charts/episodic_length", "charts/success_rate"):
            try:
                int(step), float(value)
            except ValueError:
                raise ValueError(f"{metrics_csv} line {number} is damaged: {line[:80]!r}") from None
        if tag == "charts/episodic_return":
            rows.append([len(rows) + 1, int(step), float(value), math.nan, math.nan])
        elif tag == "charts/episodic_length" and rows:
            rows[-1][3] = float(value)
        elif tag == "charts/success_rate" and rows:
            rows[-1][4] = float(value)
    return [tuple(r) for r in rows]


def cpu_description() -> str:
    """This machine's CPU model and core count ("AMD EPYC 7B13, 2 cores"): the model name from
    /proc/cpuinfo where there is one, else what :mod:`platform` knows. Figures and training
    records carry it, because timings and the speed of a learning curve depend on the CPU."""
    import platform

    model = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    model = model or platform.processor() or platform.machine() or "unknown CPU"
    return f"{model}, {os.cpu_count()} cores"
