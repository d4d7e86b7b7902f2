"""Settings as dataclass fields that carry their allowed range and the reason for their default.

``setting(default, reason, lo=, hi=, choices=)`` declares a field; :func:`apply_values` sets
fields from a TOML table, :func:`validate` checks a whole dataclass, and every error names the
field (``section.name``) and what is allowed. :func:`field_docs` renders the rows of the
tables in ``docs/agents.md``. Every config dataclass of the agents and of the training run
uses this one style; a dataclass names its TOML table in a ``section`` class attribute.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import field
from typing import Any


def setting(default: Any, reason: str, *, lo: float | None = None, hi: float | None = None,
       choices: tuple | None = None, paper: bool = False) -> Any:
    """A field with its validation range and the reason for its default."""
    meta = {"reason": reason, "lo": lo, "hi": hi, "choices": choices, "paper": paper}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


def allowed(f: dataclasses.Field) -> str:
    m = f.metadata
    if m.get("choices"):
        return "one of " + ", ".join(repr(c) for c in m["choices"])
    lo, hi = m.get("lo"), m.get("hi")
    if lo is not None or hi is not None:
        return f"in [{lo}, {hi}]"
    return f"a {f.type}"


def check_value(section: str, f: dataclasses.Field, value: Any) -> Any:
    """Type-check and range-check one value; returns it normalised (e.g. list -> tuple)."""
    name = f"{section}.{f.name}"
    m = f.metadata
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or (not value and default):
            raise ValueError(f"{name} must be a non-empty list of integers {allowed(f)}")
        lo, hi = m.get("lo"), m.get("hi")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} = {value!r}: every entry must be an integer "
                                 f"{allowed(f)}")
        return tuple(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ValueError(f"{name} must be an integer {allowed(f)}, got {value!r}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name} must be a number {allowed(f)}, got {value!r}")
        value = float(value)
        if math.isnan(value):
            raise ValueError(f"{name} must be a number {allowed(f)}, got nan")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
    if m.get("choices") and value not in m["choices"]:
        raise ValueError(f"{name} = {value!r} is not allowed; must be {allowed(f)}")
    lo, hi = m.get("lo"), m.get("hi")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ValueError(f"{name} = {value!r} is out of range; must be {allowed(f)}")
    return value


def validate(cfg: Any, section: str | None = None) -> None:
    """Raise ValueError naming the first field of the dataclass ``cfg`` whose value is of the
    wrong type or range (``section``: the TOML table it came from, default ``cfg.section``)."""
    section = section or type(cfg).section
    for f in dataclasses.fields(cfg):
        setattr(cfg, f.name, check_value(section, f, getattr(cfg, f.name)))


def apply_values(section: str, cfg: Any, values: dict[str, Any]) -> Any:
    if not isinstance(values, dict):
        raise ValueError(f"[{section}] must be a table")
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    for key, value in values.items():
        if key not in fields:
            raise ValueError(f"{section}.{key}: unknown key; allowed keys: "
                             + ", ".join(sorted(fields)))
        setattr(cfg, key, check_value(section, fields[key], value))
    return cfg


def field_docs(cls: type) -> list[tuple[str, Any, str, str]]:
    """(name, default, allowed, reason) for every field: the table in docs/agents.md."""
    rows = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        rows.append((f.name, default, allowed(f), f.metadata.get("reason", "")))
    return rows


__all__ = ["allowed", "apply_values", "check_value", "field_docs", "setting", "validate"]
