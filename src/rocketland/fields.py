"""Settings as dataclass fields that carry their allowed range and the reason for their default.

``setting(default, reason, lo=, hi=, choices=)`` declares a field; :func:`apply_values` sets
fields from a TOML table, :func:`validate` checks a whole dataclass (frozen ones too), and
every error names the field (``section.name``) and what is allowed. :func:`field_docs` renders
the rows of the tables in ``docs/agents.md``. Every config dataclass uses this one style (the
agents, the training run, the task, its disturbances, the physics, the guidance planner
(``GuidanceConfig``) and the guidance controller); a dataclass names its TOML table (or env
keyword argument) in a ``section`` class attribute. A check that relates two fields raises
through :func:`require`, in the same form.

Settings of earlier versions are read through one mechanism, :class:`Retired`: a dataclass
lists them in a ``retired`` class attribute, and :func:`drop_retired` (called by
:func:`apply_values`) takes them out of a table before it is applied: old config files,
checkpoints and the training records of policy files keep loading, and a value that asks for
behaviour that is gone is refused by name.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import warnings
from dataclasses import field
from typing import Any


def setting(default: Any, reason: str, *, lo: float | None = None, hi: float | None = None,
            choices: tuple | None = None, paper: bool = False, lo_open: bool = False) -> Any:
    """A field with its validation range and the reason for its default (``lo_open``: the
    value must exceed ``lo``)."""
    meta = {"reason": reason, "lo": lo, "hi": hi, "choices": choices, "paper": paper, "lo_open": lo_open}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: tuple(default), metadata=meta)
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata=meta)
    return field(default=default, metadata=meta)


def bounds(lo: float | None, hi: float | None, lo_open: bool = False) -> str:
    """``"in [lo, hi]"``, or ``"in (lo, hi]"`` where the lower bound is open."""
    return f"in {'(' if lo_open else '['}{lo}, {hi}]"


def allowed(f: dataclasses.Field) -> str:
    m = f.metadata
    if m.get("choices"):
        return "one of " + ", ".join(repr(c) for c in m["choices"])
    lo, hi = m.get("lo"), m.get("hi")
    if lo is not None or hi is not None:
        return bounds(lo, hi, m.get("lo_open", False))
    return f"a {f.type}"


def require(name: str, value: Any, lo: float | None, hi: float | None, *, lo_open: bool = False,
            why: str = "") -> None:
    """Raise ``ValueError("name = value is out of range; must be in [lo, hi]")`` (``why``
    appended) unless ``value`` is a number within the bounds (above ``lo`` with ``lo_open``):
    the form of every range error, also of the checks that relate two fields."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or math.isnan(value):
        raise ValueError(f"{name} must be a number {bounds(lo, hi, lo_open)}{why}, got {value!r}")
    if (lo is not None and (value <= lo if lo_open else value < lo)) or (hi is not None and value > hi):
        raise ValueError(f"{name} = {value!r} is out of range; must be {bounds(lo, hi, lo_open)}{why}")


def _is_choice(value: Any, choices: tuple) -> bool:
    """``value`` is one of ``choices`` and of its kind (a name a str, a level an integer, not a bool)."""
    kind = str if isinstance(choices[0], str) else numbers.Integral
    return isinstance(value, kind) and not isinstance(value, bool) and value in choices


def check_value(section: str, f: dataclasses.Field, value: Any) -> Any:
    """Type-check and range-check one value; returns it normalised (e.g. list -> tuple).

    A tuple of floats (a vector) keeps its default's length unless its type is
    ``tuple[float, ...]``, each entry range-checked (``section.name[i]``); a tuple with
    ``choices`` (names, levels) may have any length, each entry one of them; a tuple of
    integers (layer widths) may have any length; a tuple whose default is not empty must not
    be; a dict is only checked to be one (its owner checks the entries)."""
    name = f"{section}.{f.name}"
    m = f.metadata
    lo, hi, lo_open = m.get("lo"), m.get("hi"), m.get("lo_open", False)
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise ValueError(f"{name} must be a table, got {value!r}")
        return value
    if isinstance(default, tuple) and default and isinstance(default[0], float):
        size = None if "..." in str(f.type) else len(default)
        ok = not isinstance(value, str) and hasattr(value, "__len__") and len(value) == (size or len(value))
        ok = ok and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value)
        if not ok:
            count = f"{size} " if size else ""
            raise ValueError(f"{name} must be a list of {count}numbers, each {allowed(f)}, got {value!r}")
        for i, v in enumerate(value):
            require(f"{name}[{i}]", float(v), lo, hi, lo_open=lo_open)
        return tuple(float(v) for v in value)
    if isinstance(default, tuple) and m.get("choices"):
        entries = None if isinstance(value, (str, dict)) or not hasattr(value, "__iter__") else tuple(value)
        if entries is None or (default and not entries):
            raise ValueError(f"{name} must be a {'non-empty ' if default else ''}list, each entry "
                             f"{allowed(f)}, got {value!r}")
        value = entries
        for i, v in enumerate(value):
            if not _is_choice(v, m["choices"]):
                raise ValueError(f"{name}[{i}] = {v!r} is not allowed; must be {allowed(f)}")
        return tuple(str(v) if isinstance(v, str) else int(v) for v in value)
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or (not value and default):
            raise ValueError(f"{name} must be a non-empty list of integers {allowed(f)}")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} = {value!r}: every entry must be an integer "
                                 f"{allowed(f)}")
        return tuple(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ValueError(f"{name} must be an integer {allowed(f)}, got {value!r}")
        value = int(value)
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"{name} must be a number {allowed(f)}, got {value!r}")
        value = float(value)
        if math.isnan(value):
            raise ValueError(f"{name} must be a number {allowed(f)}, got nan")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
    if m.get("choices") and value not in m["choices"]:
        raise ValueError(f"{name} = {value!r} is not allowed; must be {allowed(f)}")
    if lo is not None or hi is not None:
        require(name, value, lo, hi, lo_open=lo_open)
    return value


def validate(cfg: Any, section: str | None = None) -> None:
    """Raise ValueError naming the first field of the dataclass ``cfg`` whose value is of the
    wrong type or range (``section``: the TOML table it came from, default ``cfg.section``);
    valid values are stored normalised (a frozen dataclass too: call it from
    ``__post_init__``). Fields not declared with :func:`setting` (sub-configs) are left to
    their own classes."""
    section = section or type(cfg).section
    for f in dataclasses.fields(cfg):
        if "reason" in f.metadata:
            object.__setattr__(cfg, f.name, check_value(section, f, getattr(cfg, f.name)))


@dataclasses.dataclass(frozen=True)
class Retired:
    """A setting of an earlier version, still found in old files.

    Attributes:
        why: what became of it (named in the warning or the refusal).
        keeps: values that asked for what now always happens: dropped without a word.
        ignores: values that asked for a way of computing that is gone while the result is
            the same up to rounding: dropped with a DeprecationWarning.
        becomes: the setting that replaced it; its value moves there (with a
            DeprecationWarning) unless that setting is given too.
    Any other value is refused with a ValueError naming the setting.
    """

    why: str
    keeps: tuple = ()
    ignores: tuple = ()
    becomes: str = ""

    def accepts(self, value: Any, values: tuple) -> bool:
        # True == 1 in Python: a bool is matched only by a bool
        return any((type(value) is bool) == (type(v) is bool) and value == v for v in values)


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def drop_retired(section: str, values: dict[str, Any], retired: dict[str, Retired]) -> dict[str, Any]:
    """``values`` (a table) without the settings of ``retired`` (see :class:`Retired`)."""
    found = [key for key in retired if key in values]
    if not found:
        return values
    values = dict(values)
    dropped = []
    for key in found:
        spec, value = retired[key], values.pop(key)
        if spec.becomes:
            if spec.becomes not in values:
                values[spec.becomes] = value
            dropped.append(f"{section}.{key}: {spec.why}")
        elif spec.accepts(value, spec.ignores):
            dropped.append(f"{section}.{key}: {spec.why}")
        elif not spec.accepts(value, spec.keeps):
            kept = " or ".join(_toml(v) for v in (*spec.keeps, *spec.ignores)) or "no value"
            raise ValueError(f"{section}.{key} is no longer a setting: {spec.why}. Old files are read "
                             f"where they say {kept}; {section}.{key} = {_toml(value)} asks for what "
                             f"is gone: drop the key")
    if dropped:
        warnings.warn("ignored: " + "; ".join(dropped), DeprecationWarning, stacklevel=3)
    return values


def apply_values(section: str, cfg: Any, values: dict[str, Any]) -> Any:
    """Set the fields of ``cfg`` from a table (its retired settings dropped first)."""
    if not isinstance(values, dict):
        raise ValueError(f"[{section}] must be a table")
    values = drop_retired(section, values, getattr(type(cfg), "retired", {}))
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


__all__ = ["Retired", "allowed", "apply_values", "bounds", "check_value", "drop_retired", "field_docs",
           "require", "setting", "validate"]
