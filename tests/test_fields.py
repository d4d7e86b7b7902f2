"""rocketland.fields: one declaration of a setting (range, reason), one form of every error."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import pytest

from rocketland.fields import allowed, field_docs, require, setting, validate


@dataclass(frozen=True)
class Inner:
    section: ClassVar[str] = "inner"

    gain: float = setting(1.0, "a gain", lo=0.0, hi=10.0)


@dataclass(frozen=True)
class Example:
    section: ClassVar[str] = "example"

    mass: float = setting(35_000.0, "kg", lo=0.0, hi=1e7, lo_open=True)
    steps: int = setting(400, "steps", lo=1, hi=1000)
    pair: tuple[float, float] = setting((-5.0, 5.0), "m/s", lo=-10.0, hi=10.0)
    steps_s: tuple[float, ...] = setting((0.5, 1.0), "s, any number of them", lo=0.0, hi=60.0, lo_open=True)
    names: tuple[str, ...] = setting((), "names; empty = none", choices=("wind", "thrust"))
    levels: tuple[int, ...] = setting((1, 2, 3), "levels", choices=(1, 2, 3))
    inner: Inner = field(default_factory=Inner)  # a sub-config: its own class validates it

    def __post_init__(self) -> None:
        validate(self)


def test_numbers_of_any_kind_are_accepted_and_stored_as_python_numbers():
    e = Example(mass=2500, steps=np.int64(7), pair=np.array([-1, 2.5]), steps_s=[np.float32(0.25)],
                names=["wind"], levels=[np.int64(2)])
    assert e.mass == 2500.0 and type(e.mass) is float  # an int where a float is expected (TOML `2500`)
    assert e.steps == 7 and type(e.steps) is int
    assert e.pair == (-1.0, 2.5) and all(type(v) is float for v in e.pair)
    assert e.steps_s == (0.25,) and e.names == ("wind",) and e.levels == (2,) and type(e.levels[0]) is int
    assert Example(steps_s=[]).steps_s == ()  # tuple[float, ...]: any length
    assert dataclasses.replace(e, inner={"not": "checked here"}).inner == {"not": "checked here"}


def test_an_open_lower_bound_refuses_the_bound_itself():
    assert Example(mass=1e-9).mass == 1e-9
    with pytest.raises(ValueError, match=r"^example\.mass = 0\.0 is out of range; must be in \(0\.0, 10000000\.0\]$"):
        Example(mass=0.0)
    with pytest.raises(ValueError, match=r"^example\.steps_s\[1\] = 0\.0 is out of range; must be in \(0\.0, 60\.0\]$"):
        Example(steps_s=(1.0, 0.0))
    f = {f.name: f for f in dataclasses.fields(Example)}
    assert allowed(f["mass"]) == "in (0.0, 10000000.0]" and allowed(f["pair"]) == "in [-10.0, 10.0]"
    assert field_docs(Example)[0] == ("mass", 35_000.0, "in (0.0, 10000000.0]", "kg")


@pytest.mark.parametrize("kwargs, message", [
    ({"pair": (-5.0, 11.0)}, r"^example\.pair\[1\] = 11\.0 is out of range; must be in \[-10\.0, 10\.0\]$"),
    ({"pair": (-5.0, float("nan"))}, r"^example\.pair\[1\] must be a number in \[-10\.0, 10\.0\], got nan$"),
    ({"pair": (1.0, 2.0, 3.0)}, r"^example\.pair must be a list of 2 numbers, each in \[-10\.0, 10\.0\]"),
    ({"pair": "ab"}, r"^example\.pair must be a list of 2 numbers"),
    ({"steps_s": (True,)}, r"^example\.steps_s must be a list of numbers, each in \(0\.0, 60\.0\]"),
    ({"names": ["wind", "gale"]}, r"^example\.names\[1\] = 'gale' is not allowed; must be one of 'wind', 'thrust'$"),
    ({"names": "wind"}, r"^example\.names must be a list, each entry one of 'wind', 'thrust'"),
    ({"levels": []}, r"^example\.levels must be a non-empty list, each entry one of 1, 2, 3"),
    ({"levels": [2.0]}, r"^example\.levels\[0\] = 2\.0 is not allowed; must be one of 1, 2, 3$"),
    ({"levels": [True]}, r"^example\.levels\[0\] = True is not allowed"),
    ({"steps": 0}, r"^example\.steps = 0 is out of range; must be in \[1, 1000\]$"),
])
def test_every_error_names_the_field_or_entry_the_value_and_what_is_allowed(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Example(**kwargs)


def test_require_is_the_same_form_for_checks_that_relate_two_fields():
    require("vehicle.dry_mass", 27_000.0, 0.0, 35_000.0)
    require("x", np.float64(1.0), 0.0, 1.0)
    with pytest.raises(ValueError, match=r"^vehicle\.dry_mass = 40000\.0 is out of range; must be in "
                                         r"\[0\.0, 35000\.0\] \(at most initial_mass\)$"):
        require("vehicle.dry_mass", 40_000.0, 0.0, 35_000.0, why=" (at most initial_mass)")
    with pytest.raises(ValueError, match=r"^m = 0\.0 is out of range; must be in \(0\.0, 1\.0\]$"):
        require("m", 0.0, 0.0, 1.0, lo_open=True)
    for bad in ("1", True, float("nan"), None):
        with pytest.raises(ValueError, match=r"^p must be a number in \[0\.0, 1\.0\], got "):
            require("p", bad, 0.0, 1.0)
