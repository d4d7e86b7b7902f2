"""Vertical speed, horizontal speed and throttle command at altitude gates, case by case,
from a ``rocketland evaluate`` output directory (``results.json`` + ``trajectories.npz``):
the diagnosis behind docs/results.md, "A teacher with a thrust reserve" (the crashes of an SD3
clone of the default teacher start their final burn too low).

    .venv/bin/python scripts/descent_profile.py results --controller sd3 [--all]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

GATES_M = (1500.0, 800.0, 400.0, 200.0, 100.0, 50.0, 20.0, 5.0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results_dir", type=Path)
    p.add_argument("--controller", default="ppo")
    p.add_argument("--all", action="store_true", help="every case, not only the failures "
                   "and three successes")
    args = p.parse_args()
    episodes = json.loads((args.results_dir / "results.json").read_text())["controllers"][
        args.controller]["episodes"]
    traj = np.load(args.results_dir / "trajectories.npz")
    offsets = traj[f"{args.controller}.offsets"]
    states, actions = traj[f"{args.controller}.state"], traj[f"{args.controller}.action"]
    failed = [i for i, e in enumerate(episodes) if not e["success"]]
    landed = [i for i, e in enumerate(episodes) if e["success"]]
    cases = range(len(episodes)) if args.all else failed + landed[:3]
    print("case  end reason        vy_td  " + "  ".join(f"{g:>6.0f} m: vy/vh/a1" for g in GATES_M))
    for i in cases:
        s, a = states[offsets[i]:offsets[i + 1]], actions[offsets[i]:offsets[i + 1]]
        y, vy, vh = s[:, 1], s[:, 4], np.hypot(s[:, 3], s[:, 5])
        cells = []
        for gate in GATES_M:
            k = int(np.argmax(y < gate))
            cells.append(f"{vy[k]:5.0f}/{vh[k]:4.1f}/{a[min(k, len(a) - 1), 0]:+.1f}")
        e = episodes[i]
        print(f"{i:4d}  {e['end_reason']:16s} {e['touchdown_velocity'][1]:6.1f}  " + "  ".join(
            f"{c:>18s}" for c in cells))


if __name__ == "__main__":
    main()
