"""Vector-env fuzz at the validation edges: share of non-finite rows (obs or reward).

Configs: each drawn from a list of edge values of the validated fields; a config the code
refuses is counted as refused, not stepped. Random actions, ROWS env-steps in all.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from rocketland.envs import make_vector_env

ROWS = int(sys.argv[1]) if len(sys.argv) > 1 else 200_000
rng = np.random.default_rng(0)
EDGES = [
    ("initial", "angular_velocity", [(1e300, 0, 0), (1e3, 0, 0), (0, -50, 0), (0, 0, 0)]),
    ("initial", "low_start_speed_factor", [(2e4, 2e4), (1e5, 1e5), (0.7, 1.2)]),
    ("initial", "low_start_altitude", [(-1e5, -1e5), (-100.0, 10.0), (1e5, 1e5), (30.0, 2500.0)]),
    ("initial", "low_start_fraction", [0.0, 1.0, 0.5]),
    ("initial", "vx_range", [(-1e5, 1e5), (-5.0, 5.0)]),
    ("initial", "vy", [-1000.0, 1000.0, -230.0]),
    ("initial", "altitude", [1.0, 20000.0, 2500.0]),
    ("initial", "mass", [1e7, 35000.0]),
    ("initial", "pitch_range_deg", [(-1e5, 1e5), (-95.0, -85.0)]),
    ("failure", "max_angular_rate", [100.0, 0.01, 2.0]),
    ("failure", "max_tilt_deg", [89.0, 1.0, 45.0]),
    ("failure", "max_horizontal_distance", [1e6, 1500.0]),
    ("failure", "max_altitude", [1e6, 3500.0]),
    (None, "dt", [1.0, 1e-3, 0.1]),
]
rows = bad_rows = refused = configs = 0
per_env = 64
while rows < ROWS:
    kwargs: dict = {}
    for group, name, values in EDGES:
        value = values[rng.integers(len(values))]
        if group is None:
            kwargs[name] = value
        else:
            kwargs.setdefault(group, {})[name] = value
    configs += 1
    try:
        venv = make_vector_env(per_env, seed=int(rng.integers(1 << 30)), **kwargs)
        obs, _ = venv.reset()
    except ValueError:
        refused += 1
        continue
    for _ in range(50):
        obs, r, term, trunc, info = venv.step(rng.uniform(-1, 1, (per_env, 3)))
        bad = ~np.all(np.isfinite(obs), axis=1) | ~np.isfinite(r)
        rows += per_env
        bad_rows += int(bad.sum())
print(json.dumps({"configs": configs, "refused": refused, "rows": rows, "non_finite_rows": bad_rows,
                  "share": bad_rows / max(rows, 1)}))
