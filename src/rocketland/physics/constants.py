"""Physical constants (SI units).

Sources:
- WGS-84 ellipsoid: NIMA TR8350.2, *Department of Defense World Geodetic System 1984*, 3rd ed.
  (2000), Table 3.1 (a, 1/f) and Table 3.3 (omega_e).
- mu and J2 as printed in the paper (Li et al. 2023, section 2.1): mu = 3.986004e14 m^3/s^2,
  J2 = 1.08263e-3.
- g0: standard gravity, CGPM 1901 (used to turn specific impulse into exhaust velocity).
"""

EARTH_MU = 3.986004e14  # m^3/s^2, paper section 2.1
EARTH_J2 = 1.08263e-3  # paper section 2.1
WGS84_A = 6378137.0  # m, semi-major axis (equatorial radius)
WGS84_INV_F = 298.257223563  # 1/flattening
WGS84_F = 1.0 / WGS84_INV_F
WGS84_B = WGS84_A * (1.0 - WGS84_F)  # m, semi-minor axis
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
EARTH_OMEGA = 7.292115e-5  # rad/s, WGS-84 rotation rate
STANDARD_GRAVITY = 9.80665  # m/s^2
