"""The controllers that come with the package, by name (no heavy imports: the CLI's help
texts read these without loading gymnasium or torch).

``sd3``, ``td3``, ``ddpg`` and ``ppo`` learned alone; the ``-dagger`` files are imitation
clones of the guidance baseline (configs/imitation/), a named baseline, not learning alone;
``gfold`` is the guidance baseline itself. The policy files are in ``rocketland/policies``.
"""

from __future__ import annotations

SHIPPED_POLICIES = ("sd3", "td3", "ddpg", "ppo", "sd3-dagger", "td3-dagger", "ddpg-dagger")
IMITATION_MARK = "-dagger"  # suffix of a controller whose policy file records a teacher
LEARNED_ALONE = tuple(name for name in SHIPPED_POLICIES if not name.endswith(IMITATION_MARK))
IMITATION_CLONES = tuple(name for name in SHIPPED_POLICIES if name.endswith(IMITATION_MARK))
GUIDANCE = "gfold"
CONTROLLERS = (*SHIPPED_POLICIES, GUIDANCE)
