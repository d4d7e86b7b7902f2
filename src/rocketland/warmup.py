"""Compile the Numba kernels into their on-disk cache: ``python -m rocketland.warmup``.

Every kernel is ``@njit(cache=True)``: the first process that calls one compiles it (tens of
seconds for the step kernels) and writes the machine code next to the source; later
processes load it. ``make`` runs this once at set-up, so the first ``rocketland evaluate``
does not pay the compilation once in each of its processes (the guidance workers start
together and would each compile the single-env kernels). It flies one seed-0 case with the
shipped ``ppo`` policy through both paths of the evaluation (the single env and the vector
env with the batch-invariant forward), which calls every kernel they use.
"""

from __future__ import annotations

import time


def warm_up() -> float:
    """Fly one case through the single env and the vector env; returns the seconds taken."""
    from rocketland import evaluation

    start = time.perf_counter()
    cases = evaluation.evaluation_cases(1, 0)
    controller = evaluation.make_controller("ppo")
    evaluation.run_episode(controller, cases[0], seed=0)  # the single env
    evaluation.fly_batched(controller, cases)  # the vector env
    return time.perf_counter() - start


def main() -> None:
    seconds = warm_up()
    print(f"rocketland: Numba kernels compiled and cached ({seconds:.0f} s)")


if __name__ == "__main__":
    main()
