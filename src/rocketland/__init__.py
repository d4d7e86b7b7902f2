"""rocketland: powered landing of reusable rocket first stages.

Layers (each importable on its own):

- :mod:`rocketland.physics` -- pure NumPy/Numba kernels in SI units (no gymnasium, no torch).
- :mod:`rocketland.envs` -- the Gymnasium face (``rocketland/RocketLanding-v0``).
- :mod:`rocketland.agents` -- DDPG, TD3 and SD3 over one off-policy core.
- :mod:`rocketland.guidance` -- convex-optimisation guidance baseline.

``import rocketland`` registers ``rocketland/RocketLanding-v0`` with gymnasium lazily: at once
if gymnasium is already imported, otherwise the moment it is, so that ``import
rocketland.physics`` loads neither gymnasium nor torch.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

__version__ = "0.1.0"


def _register() -> None:
    try:
        from rocketland.envs import register_envs
    except ImportError:  # gymnasium missing: physics still usable
        return
    register_envs()


class _RegisterWhenGymnasiumLoads(importlib.abc.MetaPathFinder):
    """One-shot import hook: runs :func:`_register` right after ``gymnasium`` has loaded."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            _register()

        spec.loader.exec_module = exec_then_register
        return spec


if "gymnasium" in sys.modules:
    _register()
elif not any(isinstance(f, _RegisterWhenGymnasiumLoads) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
