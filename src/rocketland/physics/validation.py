"""The older range checks, still used by :class:`rocketland.guidance.GuidanceConfig` (the
planner's parameters) alone; every other config dataclass declares its fields with
:func:`rocketland.fields.setting` and checks them with :func:`rocketland.fields.validate`."""

from __future__ import annotations

from typing import Any

import numpy as np


def require_in_range(owner: str, name: str, value: Any, low: float, high: float,
                     low_open: bool = False) -> None:
    """Raise ``ValueError("owner.name must be in [low, high], got value")`` unless it holds
    (``owner`` may be empty)."""
    is_number = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    ok = is_number and np.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        label = f"{owner}.{name}" if owner else name
        raise ValueError(f"{label} must be in {bracket}{low}, {high}], got {value!r}")


def require_fields(obj: Any, limits: dict[str, tuple[float, float]], open_low: tuple[str, ...] = ()) -> None:
    """:func:`require_in_range` for each ``field: (low, high)`` of a dataclass instance."""
    owner = type(obj).__name__
    for name, (low, high) in limits.items():
        require_in_range(owner, name, getattr(obj, name), low, high, low_open=name in open_low)
