"""Physics core checked against closed forms and independent computations.

Each test states its tolerance; the reasons are in the comments.
"""

from __future__ import annotations

import numpy as np
import pytest

from rocketland.physics import (
    AeroParams,
    ForceModel,
    LaunchSite,
    RocketModel,
    VehicleParams,
    atmosphere,
    frames,
    gravity,
    initial_state,
    unpack_state,
)
from rocketland.physics.constants import EARTH_OMEGA, STANDARD_GRAVITY, WGS84_A, WGS84_B

VACUUM_FLAT = ForceModel(gravity="uniform", drag=False, earth_rotation=False)


def simulate(model, x0, control, dt, n_steps, substeps=1):
    x = np.array(x0, dtype=float)
    for _ in range(n_steps):
        x = model.step(x, control, dt, substeps)
    return x


# --- frames -----------------------------------------------------------------------------------
def test_launch_frame_y_is_ellipsoid_normal_and_x_points_at_azimuth():
    site = LaunchSite()
    c_eo = site.ecef_to_launch()
    np.testing.assert_allclose(c_eo @ c_eo.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(c_eo) == pytest.approx(1.0, abs=1e-12)
    # independent normal: gradient of x^2/a^2 + y^2/a^2 + z^2/b^2 at the pad
    p = site.pad_position_ecef()
    assert (p[0] ** 2 + p[1] ** 2) / WGS84_A**2 + p[2] ** 2 / WGS84_B**2 == pytest.approx(1, abs=1e-12)
    normal = np.array([2 * p[0] / WGS84_A**2, 2 * p[1] / WGS84_A**2, 2 * p[2] / WGS84_B**2])
    normal /= np.linalg.norm(normal)
    np.testing.assert_allclose(c_eo[1], normal, atol=1e-12)
    # x is horizontal, at azimuth A measured from North towards East
    north_pole = np.array([0.0, 0.0, 1.0])
    north = north_pole - (north_pole @ normal) * normal
    north /= np.linalg.norm(north)
    east = np.cross(north, normal)
    assert c_eo[0] @ normal == pytest.approx(0.0, abs=1e-12)
    azimuth = np.degrees(np.arctan2(c_eo[0] @ east, c_eo[0] @ north)) % 360
    assert azimuth == pytest.approx(190.0, abs=1e-9)


def test_earth_rate_in_launch_frame_matches_spec_formula():
    site = LaunchSite()
    b, a = np.radians(41.0), np.radians(190.0)
    expected = EARTH_OMEGA * np.array([np.cos(b) * np.cos(a), np.sin(b), -np.cos(b) * np.sin(a)])
    np.testing.assert_allclose(site.earth_rate_launch(), expected, atol=1e-18)


def test_euler_quaternion_matrix_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        phi, psi, gamma = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)
        c_ob = frames.euler_to_matrix(phi, psi, gamma)
        q = frames.euler_to_quat(phi, psi, gamma)
        np.testing.assert_allclose(frames.quat_to_matrix(q), c_ob.T, atol=1e-12)
        np.testing.assert_allclose(frames.quat_to_euler(q), [phi, psi, gamma], atol=1e-9)
        np.testing.assert_allclose(frames.matrix_to_euler(c_ob), [phi, psi, gamma], atol=1e-9)


def test_body_x_axis_and_upright_attitude():
    phi, psi = np.radians(30.0), np.radians(-20.0)
    c_ob = frames.euler_to_matrix(phi, psi, 0.7)
    np.testing.assert_allclose(c_ob[0], [np.cos(psi) * np.cos(phi), np.cos(psi) * np.sin(phi),
                                         -np.sin(psi)], atol=1e-14)
    # upright: tail (+x_b) points down (-y)
    q = frames.euler_to_quat(np.radians(-90.0), 0.0, 0.0)
    np.testing.assert_allclose(frames.quat_to_matrix(q) @ [1, 0, 0], [0, -1, 0], atol=1e-14)


# --- gravity ----------------------------------------------------------------------------------
def test_j2_acceleration_is_minus_gradient_of_potential():
    site = LaunchSite()
    axis = site.earth_axis_launch()
    r0 = site.pad_position_launch()
    rng = np.random.default_rng(1)
    for _ in range(20):
        rho = r0 + rng.uniform([-2e4, -1e3, -2e4], [2e4, 3e4, 2e4])
        h = 1.0  # m; central differences: truncation ~ h^2 g/r^2 ~ 1e-13 m/s^2
        grad = np.array([(gravity.j2_potential(rho + h * e, axis) - gravity.j2_potential(rho - h * e, axis)) / (2 * h)
                         for e in np.eye(3)])
        model_g = RocketModel().gravity(rho - r0)
        # round-off of U ~ 6e7 J/kg at 1e-16 over 2 m gives ~3e-9 m/s^2
        np.testing.assert_allclose(model_g, -grad, atol=1e-7)
        np.testing.assert_allclose(gravity.j2_acceleration(rho, axis), model_g, rtol=1e-13)


def test_j2_north_component_points_south_in_northern_hemisphere():
    site = LaunchSite()
    axis = site.earth_axis_launch()
    rho = site.pad_position_launch()
    g = gravity.j2_acceleration(rho, axis) - gravity.point_mass_acceleration(rho)
    rho_hat = rho / np.linalg.norm(rho)
    north = axis - (axis @ rho_hat) * rho_hat
    assert g @ north < 0  # the J2 perturbation pulls towards the equator at 41 N


def test_effective_gravity_at_pad_is_along_the_ellipsoid_normal():
    # gravity (J2) + centrifugal is normal to the reference ellipsoid up to the small mismatch
    # between WGS-84's ellipsoid and a pure J2 field (~1e-6 rad); magnitude ~9.80 m/s^2 at 41 N
    g = RocketModel().effective_gravity()
    assert np.hypot(g[0], g[2]) / abs(g[1]) < 1e-5
    assert -g[1] == pytest.approx(9.8027, abs=2e-3)  # Somigliana normal gravity at 41 deg: 9.8027


# --- atmosphere -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "altitude, rho_table, a_table",
    # U.S. Standard Atmosphere 1976, Table I (geometric altitude)
    [(0.0, 1.2250, 340.294), (1000.0, 1.1117, 336.434), (2000.0, 1.0066, 332.529),
     (2500.0, 0.95695, 330.558), (5000.0, 0.73643, 320.529), (10000.0, 0.41351, 299.532)],
)
def test_atmosphere_matches_us1976_table(altitude, rho_table, a_table):
    # the table rounds density to 5 significant figures
    assert atmosphere.density(altitude) == pytest.approx(rho_table, rel=2e-4)
    assert atmosphere.speed_of_sound(altitude) == pytest.approx(a_table, rel=1e-4)


# --- drag -------------------------------------------------------------------------------------
def test_drag_never_adds_energy_over_random_states():
    model = RocketModel()
    rng = np.random.default_rng(2)
    for _ in range(3000):
        v_body = rng.normal(size=3) * rng.uniform(0, 400)
        if rng.uniform() < 0.2:  # include near-axial flight, the common case
            v_body[1:] *= 1e-4
        f = model.aero_force_body(v_body, rng.uniform(-100, 10000))
        assert f @ v_body <= 1e-9 * np.linalg.norm(f) * np.linalg.norm(v_body)


def test_drag_axial_flight_magnitude():
    # engine-first axial flight at 230 m/s, 2500 m: |D| = q S C_A(M), no normal force
    model = RocketModel()
    f = model.aero_force_body([230.0, 0, 0], 2500.0)
    rho, a = atmosphere.density(2500.0), atmosphere.speed_of_sound(2500.0)
    mach = 230.0 / a
    ca = 0.82 * (1 + mach**2 / 4 + mach**4 / 40)
    assert -f[0] == pytest.approx(0.5 * rho * 230.0**2 * 10.75 * ca, rel=1e-12)
    assert f[1] == 0.0 and f[2] == 0.0


# --- translational closed forms ---------------------------------------------------------------
def test_vacuum_free_fall_matches_analytic_solution():
    model = RocketModel(forces=VACUUM_FLAT)
    x0 = initial_state([10.0, 2500.0, -5.0], [3.0, -50.0, 2.0], euler_deg=[-90, 0, 0])
    t, dt = 12.0, 0.1
    x = simulate(model, x0, [0.0, 0.0, 0.0], dt, int(round(t / dt)))
    g = STANDARD_GRAVITY
    # RK4 is exact on a quadratic: only round-off remains
    np.testing.assert_allclose(x[0:3], [10 + 3 * t, 2500 - 50 * t - 0.5 * g * t * t, -5 + 2 * t],
                               rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(x[3:6], [3.0, -50 - g * t, 2.0], rtol=1e-12, atol=1e-10)
    assert x[13] == 35_000.0


def test_constant_thrust_vertical_burn_matches_rocket_equation():
    vehicle = VehicleParams()
    model = RocketModel(vehicle=vehicle, forces=VACUUM_FLAT)
    x0 = initial_state([0.0, 2500.0, 0.0], [0.0, -230.0, 0.0], euler_deg=[-90, 0, 0])
    thrust, t, dt = 600_000.0, 15.0, 0.05
    x = simulate(model, x0, [thrust, 0.0, 0.0], dt, int(round(t / dt)))
    ve = vehicle.exhaust_velocity
    m_t = 35_000.0 - thrust / ve * t
    v_t = -230.0 + ve * np.log(35_000.0 / m_t) - STANDARD_GRAVITY * t
    # y(t) from integrating v(t): closed form of  int ve ln(m0/(m0 - k s)) ds
    k = thrust / ve
    integral = ve * (t - (m_t / k) * np.log(35_000.0 / m_t))  # = int_0^t ve ln(m0/m(s)) ds
    y_t = 2500.0 - 230.0 * t + integral - 0.5 * STANDARD_GRAVITY * t * t
    assert x[13] == pytest.approx(m_t, rel=1e-12)
    # RK4 at dt = 0.05 s on ln(m): error ~ (dt * mdot/m)^4 ~ 1e-10 relative
    assert x[4] == pytest.approx(v_t, rel=1e-9)
    assert x[1] == pytest.approx(y_t, rel=1e-9)
    np.testing.assert_allclose(x[[0, 2, 3, 5]], 0.0, atol=1e-9)


def test_dropped_body_drifts_east_by_the_coriolis_deflection():
    # classical result (e.g. Goldstein, Classical Mechanics, 3rd ed., section 4.10):
    # east deflection = (1/3) omega g t^3 cos(latitude) for a body dropped from rest.
    site = LaunchSite()
    forces = ForceModel(gravity="uniform", drag=False, earth_rotation=True)
    model = RocketModel(forces=forces, site=site)
    height, dt = 2500.0, 0.05
    t = np.sqrt(2 * height / STANDARD_GRAVITY)
    n = int(np.floor(t / dt))
    x = simulate(model, initial_state([0, height, 0], [0, 0, 0]), [0.0, 0.0, 0.0], dt, n)
    x = model.step(x, [0.0, 0.0, 0.0], t - n * dt)
    a = np.radians(site.azimuth_deg)
    east = np.array([np.sin(a), 0.0, np.cos(a)])  # East in launch-frame components
    expected = EARTH_OMEGA * STANDARD_GRAVITY * t**3 * np.cos(np.radians(site.latitude_deg)) / 3
    # higher-order terms are O(omega t) ~ 2e-3 relative
    assert x[0:3] @ east == pytest.approx(expected, rel=5e-3)
    assert expected == pytest.approx(2.07, abs=0.05)


# --- rotation ---------------------------------------------------------------------------------
def test_torque_free_rotation_conserves_angular_momentum_and_energy():
    vehicle = VehicleParams()
    model = RocketModel(vehicle=vehicle, forces=VACUUM_FLAT)
    x0 = initial_state([0, 2500, 0], [0, 0, 0], euler_deg=[-80, 5, 20],
                       angular_velocity=[0.3, -0.2, 0.15])
    inertia = vehicle.inertia(x0[13])

    def momentum_energy(x):
        w = x[10:13]
        r = frames.quat_to_matrix(x[6:10])
        return r @ (inertia @ w), 0.5 * w @ inertia @ w

    l0, e0 = momentum_energy(x0)
    x = simulate(model, x0, [0.0, 0.0, 0.0], 0.01, 1000)
    l1, e1 = momentum_energy(x)
    # RK4 at dt = 0.01 s with |omega| ~ 0.4 rad/s: local error ~ (omega dt)^5 -> ~1e-10 over 10 s
    np.testing.assert_allclose(l1, l0, rtol=1e-8, atol=1e-8 * np.linalg.norm(l0))
    assert e1 == pytest.approx(e0, rel=1e-8)
    assert not np.allclose(x[10:13], x0[10:13])  # it did precess (not a trivial test)


def test_positive_gimbal_turns_the_rocket_the_documented_way():
    # documented: positive delta_y -> +omega_z -> phi increases (nose tilts towards -x);
    # positive delta_z -> -omega_y -> psi decreases (nose tilts towards -z).
    model = RocketModel(forces=VACUUM_FLAT)
    x0 = initial_state([0, 2500, 0], [0, 0, 0], euler_deg=[-90, 0, 0])
    dmax = model.vehicle.gimbal_max
    x = simulate(model, x0, [500e3, dmax, 0.0], 0.05, 20)
    s = unpack_state(x)
    assert s["angular_velocity"][2] > 0 and s["euler_deg"][0] > -90 + 1.0
    assert abs(s["euler_deg"][1]) < 1e-6
    x = simulate(model, x0, [500e3, 0.0, dmax], 0.05, 20)
    s = unpack_state(x)
    assert s["angular_velocity"][1] < 0 and s["euler_deg"][1] < -1.0
    # expected rate from the torque: omega_z = arm T sin(dmax) t / I_trans
    i_trans = model.vehicle.inertia(35_000.0)[1, 1]
    x = model.step(x0, [500e3, dmax, 0.0], 0.01)
    assert x[12] == pytest.approx(20.0 * 500e3 * np.sin(dmax) * 0.01 / i_trans, rel=1e-3)


def test_torque_matches_r_cross_f():
    vehicle = VehicleParams()
    rng = np.random.default_rng(3)
    for _ in range(50):
        control = [rng.uniform(2.5e5, 7.5e5), rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)]
        tb = vehicle.thrust_vector_body(control)
        np.testing.assert_allclose(vehicle.thrust_torque_body(control),
                                   np.cross([vehicle.nozzle_arm, 0, 0], tb), atol=1e-6)
        assert np.linalg.norm(tb) == pytest.approx(control[0], rel=1e-12)


# --- integrator -------------------------------------------------------------------------------
def test_rk4_shows_fourth_order_convergence():
    model = RocketModel()  # everything on: J2, drag, rotation
    x0 = initial_state([100, 2500, -200], [3, -230, -2], euler_deg=[-87, 3, 0],
                       angular_velocity=[0.01, 0.05, -0.04])
    # a landing-like manoeuvre: small gimbal, the body stays within ~20 deg of the flow (the
    # aerodynamic model has kinks only for tumbling states, beyond 70 deg)
    control = [700e3, 0.01, -0.008]
    t_end = 4.0
    reference = simulate(model, x0, control, t_end / 1280, 1280)
    errors = []
    for n in (20, 40, 80):
        x = simulate(model, x0, control, t_end / n, n)
        errors.append(np.linalg.norm((x - reference)[0:6]))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    # halving the step divides a 4th-order global error by 2^4 = 16
    assert np.all((ratios > 13) & (ratios < 19)), ratios


def test_batched_step_equals_single_steps():
    model = RocketModel()
    rng = np.random.default_rng(4)
    n = 700  # above the threaded-kernel threshold
    xs = np.stack([initial_state([rng.uniform(-500, 500), 2500, rng.uniform(-500, 500)],
                                 [rng.uniform(-5, 5), -230, rng.uniform(-5, 5)],
                                 euler_deg=[rng.uniform(-95, -85), rng.uniform(-5, 5), 0])
                   for _ in range(n)])
    us = model.vehicle.action_to_control(rng.uniform(-1, 1, size=(n, 3)))
    batch = model.step(xs, us, 0.1)
    for i in range(0, n, 97):
        np.testing.assert_array_equal(batch[i], model.step(xs[i], us[i], 0.1))


def test_propellant_cannot_go_below_dry_mass():
    vehicle = VehicleParams(dry_mass=34_900.0)
    model = RocketModel(vehicle=vehicle, forces=VACUUM_FLAT)
    x = simulate(model, initial_state([0, 2500, 0], [0, 0, 0]), [750e3, 0, 0], 0.1, 20)
    assert x[13] == pytest.approx(34_900.0, abs=1e-9)
    # after burn-out it falls freely
    v_before = x[4]
    x = model.step(x, [750e3, 0, 0], 1.0)
    assert x[4] - v_before == pytest.approx(-STANDARD_GRAVITY, rel=1e-9)


# --- input validation -------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, field", [
    ({"thrust_min": 8e5},
     r"vehicle\.thrust_min = 800000.0 is out of range; must be in \[0.0, 750000.0\] \(at most thrust_max\)"),
    ({"dry_mass": -1.0}, r"vehicle\.dry_mass = -1.0 is out of range; must be in \[0.0, 10000000.0\]"),
    ({"dry_mass": 36_000.0}, r"vehicle\.dry_mass = 36000.0 is out of range; must be in \[0.0, 35000.0\]"),
    ({"initial_mass": float("nan")}, r"vehicle\.initial_mass must be a number in \(0.0, 10000000.0\], got nan"),
    ({"gimbal_max_deg": 60.0}, r"vehicle\.gimbal_max_deg = 60.0 is out of range; must be in \[0.0, 45.0\]"),
    ({"radius": 0.0}, r"vehicle\.radius = 0.0 is out of range; must be in \(0.0, 100.0\]"),
    ({"nozzle_arm": 50.0}, r"vehicle\.nozzle_arm = 50.0 is out of range; must be in \[0.0, 40.0\]"),
])
def test_invalid_vehicle_parameters_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        VehicleParams(**kwargs)


def test_invalid_force_model_and_aero_name_the_field():
    with pytest.raises(ValueError, match="gravity"):
        ForceModel(gravity="flat")
    with pytest.raises(ValueError, match=r"aero\.axial_coefficient_0 = -0.8 is out of range; must be in \[0.0, 5.0\]"):
        AeroParams(axial_coefficient_0=-0.8)
    with pytest.raises(ValueError, match="latitude"):
        LaunchSite(latitude_deg=95.0)


def test_invalid_states_and_controls_raise():
    model = RocketModel()
    x0 = initial_state([0, 2500, 0], [0, -230, 0])
    bad = x0.copy()
    bad[13] = -5.0
    with pytest.raises(ValueError, match="mass"):
        model.step(bad, [5e5, 0, 0], 0.1)
    bad = x0.copy()
    bad[2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        model.step(bad, [5e5, 0, 0], 0.1)
    with pytest.raises(ValueError, match="shape"):
        model.step(x0[:10], [5e5, 0, 0], 0.1)
    with pytest.raises(ValueError, match="control"):
        model.step(x0, [5e5, 0], 0.1)
    with pytest.raises(ValueError, match="dt"):
        model.step(x0, [5e5, 0, 0], -0.1)
    with pytest.raises(ValueError, match="position"):
        initial_state([0, 1], [0, 0, 0])
