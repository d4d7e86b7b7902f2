"""rocketland: powered landing of reusable rocket first stages.

Layers (each importable on its own):

- :mod:`rocketland.physics` -- pure NumPy/Numba kernels in SI units (no gymnasium, no torch).
- :mod:`rocketland.envs` -- the Gymnasium face (``rocketland/RocketLanding-v0``).
- :mod:`rocketland.agents` -- DDPG, TD3 and SD3 over one off-policy core.
- :mod:`rocketland.guidance` -- convex-optimisation guidance baseline.
"""

__version__ = "0.1.0"


def _register() -> None:
    try:
        from rocketland.envs import register_envs
    except ImportError:  # gymnasium missing: physics still usable
        return
    register_envs()


_register()
