"""Aerodynamic coefficients (paper Appendix B) with documented values.

The paper gives the form ``C_x = C_A - C_A_eta2 eta^2``, ``C_N = C_N_eta eta`` and says C_A
depends on Mach number, but gives no numbers. Values chosen here, for a blunt cylinder flying
engine (base) first at subsonic Mach:

- ``C_A(M) = C_A0 (1 + M^2/4 + M^4/40)``: the blunt face carries roughly the stagnation
  pressure, whose compressible rise over q is the isentropic series
  ``(p0 - p)/q = 1 + M^2/4 + (2 - gamma) M^4/24 + ...`` (gamma = 1.4 gives M^4/40); Hoerner,
  *Fluid-Dynamic Drag* (1965), ch. 16, shows this trend for blunt forebodies. Mach is capped at
  ``mach_limit`` = 1 (the descent here stays below M = 0.75; the model is not meant for
  supersonic flight). A smooth law rather than a table keeps the RK4 integrator fourth order.
- ``C_A0 = 0.82``: flat-faced cylinder in axial flow, L/D >= 2 (Hoerner, ch. 3).
- ``C_A_eta2 = 0.5 /rad^2``: axial force falling with angle of attack; a placeholder of the
  right sign, small (1.5% at 10 deg). Assumption, configurable.
- ``C_N_eta = 2.0 /rad``: slender-body normal-force slope (Munk 1924; Barrowman 1967 gives
  C_N_alpha = 2 per rad on S_ref). Assumption for a cylinder, configurable.

Aerodynamic torque is neglected, as in the paper (section 2.1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from rocketland.fields import setting, validate


@dataclass(frozen=True)
class AeroParams:
    """Axial and normal force coefficients; see the module docstring for sources.

    Attributes:
        axial_coefficient_0: C_A0, incompressible axial-force coefficient.
        mach_limit: Mach number above which C_A is held constant.
        axial_eta2: C_A_eta2 (per rad^2).
        normal_slope: C_N_eta (per rad).
    """

    section: ClassVar[str] = "aero"

    axial_coefficient_0: float = setting(
        0.82, "C_A0: flat-faced cylinder in axial flow, L/D >= 2 (Hoerner, ch. 3)", lo=0.0, hi=5.0)
    mach_limit: float = setting(1.0, "C_A is held above this Mach number: the descent stays below "
                                "M = 0.75, the model is not meant for supersonic flight", lo=0.0, hi=5.0)
    axial_eta2: float = setting(0.5, "C_A_eta2, per rad^2: axial force falling with angle of attack, "
                                "a placeholder of the right sign (1.5 % at 10 deg)", lo=0.0, hi=20.0)
    normal_slope: float = setting(2.0, "C_N_eta, per rad: slender-body normal-force slope (Munk 1924, "
                                  "Barrowman 1967)", lo=0.0, hi=20.0)

    def __post_init__(self) -> None:
        validate(self)

    def axial(self, mach: float) -> float:
        """C_A at a Mach number (the kernel's formula, for users and tests)."""
        m = min(float(mach), self.mach_limit)
        return self.axial_coefficient_0 * (1.0 + m * m / 4.0 + m**4 / 40.0)
