"""Independent check of the convex program: the 1-D vertical fuel-optimal landing.

For a purely vertical descent with constant gravity and no drag, the fuel-optimal thrust with
the engine lit between Tmin and Tmax is bang-bang: minimum thrust (the engine's "coast"), then
maximum thrust until the vehicle stops exactly at the ground (the optimal switching structure
min -> max of Meditch 1964, "On the problem of optimal thrust programming for a lunar soft
landing", IEEE TAC 9(4)). Minimum time and minimum fuel coincide here: any later switch crashes,
any earlier one stops above ground and must burn longer.

This module computes it with an ODE integrator and a bisection on the switch time, with no
convex optimisation, so it can referee :func:`rocketland.guidance.solve_fuel_optimal`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from rocketland.guidance.config import STANDARD_GRAVITY


@dataclass(frozen=True)
class VerticalLanding:
    switch_time_s: float
    """Time spent at minimum thrust before switching to maximum thrust."""
    final_time_s: float
    """Time at which the vertical speed reaches zero (at the ground)."""
    propellant_kg: float
    stop_height_m: float
    """Height at which the speed reached zero (0 up to the bisection tolerance)."""


def _stop_with_switch(switch_time: float, height: float, speed_up: float, mass: float,
                      thrust_min: float, thrust_max: float, isp: float, gravity: float):
    """Fly min thrust for ``switch_time`` then max thrust until v = 0: (t_stop, y, m)."""
    alpha = 1.0 / (isp * STANDARD_GRAVITY)

    def rhs(thrust):
        def f(_t, s):
            y, vy, m = s
            return [vy, thrust / m - gravity, -alpha * thrust]
        return f

    state = np.array([height, speed_up, mass], dtype=float)
    t_switch = 0.0
    if switch_time > 0:
        coast = solve_ivp(rhs(thrust_min), (0.0, switch_time), state, rtol=1e-11, atol=1e-9)
        state = coast.y[:, -1]
        t_switch = switch_time

    def stopped(_t, s):
        return s[1]
    stopped.terminal = True
    stopped.direction = 1.0  # vertical speed rising through zero

    if state[1] >= 0:
        return t_switch, float(state[0]), float(state[2])
    burn = solve_ivp(rhs(thrust_max), (t_switch, t_switch + 1e3), state, events=stopped,
                     rtol=1e-11, atol=1e-9)
    if burn.t_events[0].size == 0:
        raise RuntimeError("maximum thrust never stops the vehicle (thrust below weight?)")
    return float(burn.t_events[0][0]), float(burn.y_events[0][0][0]), float(burn.y_events[0][0][2])


def vertical_fuel_optimal_landing(height: float = 2500.0, speed_up: float = -230.0,
                                  mass: float = 35_000.0, thrust_min: float = 250e3,
                                  thrust_max: float = 750e3, isp: float = 345.0,
                                  gravity: float = STANDARD_GRAVITY,
                                  tolerance_s: float = 1e-9) -> VerticalLanding:
    """Bisection on the min-to-max switch time so the vehicle stops at height 0."""
    args = (height, speed_up, mass, thrust_min, thrust_max, isp, gravity)
    stop_now = _stop_with_switch(0.0, *args)
    if stop_now[1] < 0:
        raise ValueError("height: full thrust from the start cannot stop above the ground")
    low, high = 0.0, 1.0
    while _stop_with_switch(high, *args)[1] > 0:  # find a switch time that crashes
        low, high = high, 2 * high
        if high > 1e4:
            raise RuntimeError("no crashing switch time found")
    while high - low > tolerance_s:
        mid = 0.5 * (low + high)
        if _stop_with_switch(mid, *args)[1] > 0:
            low = mid
        else:
            high = mid
    t_stop, y_stop, m_stop = _stop_with_switch(low, *args)
    return VerticalLanding(switch_time_s=low, final_time_s=t_stop, propellant_kg=mass - m_stop,
                           stop_height_m=y_stop)


if __name__ == "__main__":  # pragma: no cover
    result = vertical_fuel_optimal_landing()
    print(result)
