"""The physics layer imports alone; the env registers itself whichever is imported first."""

from __future__ import annotations

import subprocess
import sys


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout


def test_physics_imports_without_gymnasium_or_torch():
    out = _run("import sys, rocketland.physics\n"
               "print('gymnasium' in sys.modules, 'torch' in sys.modules)")
    assert out.split() == ["False", "False"]


def test_env_is_registered_whatever_the_import_order():
    check = "print('rocketland/RocketLanding-v0' in gymnasium.registry)"
    assert _run(f"import rocketland, gymnasium\n{check}").strip() == "True"
    assert _run(f"import gymnasium, rocketland\n{check}").strip() == "True"
    assert _run(f"import rocketland.physics, gymnasium.spaces, gymnasium\n{check}").strip() == "True"
