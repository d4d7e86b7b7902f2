"""The fuel-optimal powered-descent program: lossless, right, and honest about infeasibility."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rocketland.guidance import (
    GuidanceConfig,
    get_program,
    optimal_propellant,
    solve_fixed_time,
    solve_fuel_optimal,
    vertical_fuel_optimal_landing,
)

NOMINAL_POSITION = (0.0, 2500.0, 0.0)
NOMINAL_VELOCITY = (0.0, -230.0, 0.0)
NOMINAL_MASS = 35_000.0

# Relative thrust tolerance of the solved plan: the exp(-z) bounds are linearised
# conservatively about the lightest-mass profile, so |T| may sit slightly inside [Tmin, Tmax],
# never outside by more than the solver's own tolerance.
THRUST_BOUND_TOL = 1e-4
SLACK_GAP_TOL = 1e-4  # |u| = sigma at every node, to solver accuracy


def table2_states(count: int, seed: int) -> list[tuple[list[float], list[float]]]:
    """Initial (position, velocity) drawn from the SPEC section 5 ranges."""
    rng = np.random.default_rng(seed)
    return [
        ([rng.uniform(-500, 500), 2500.0, rng.uniform(-500, 500)],
         [rng.uniform(-5, 5), -230.0, rng.uniform(-5, 5)])
        for _ in range(count)
    ]


def check_plan(sol, config: GuidanceConfig, r0, v0) -> None:
    """Every physical constraint of the original (non-convex) problem holds at the nodes."""
    assert sol.feasible, sol.status
    thrust = sol.thrust_magnitudes
    assert sol.max_slack_gap < SLACK_GAP_TOL, "convexification not lossless"
    assert np.all(thrust >= config.thrust_min_n * (1 - THRUST_BOUND_TOL))
    assert np.all(thrust <= config.thrust_max_n * (1 + THRUST_BOUND_TOL))
    tilt = np.degrees(np.arccos(np.clip(sol.thrusts[:, 1] / thrust, -1, 1)))
    assert np.all(tilt <= config.max_tilt_deg + 1e-3)
    horizontal = np.linalg.norm(sol.positions[:, [0, 2]], axis=1)
    assert np.all(sol.positions[:, 1] >= config.tan_glide_slope * horizontal - 1e-3)
    np.testing.assert_allclose(sol.positions[0], r0, atol=1e-6)
    np.testing.assert_allclose(sol.velocities[0], v0, atol=1e-6)
    np.testing.assert_allclose(sol.positions[-1], config.target_position, atol=1e-4)
    np.testing.assert_allclose(sol.velocities[-1], config.target_velocity, atol=1e-4)
    assert sol.masses[-1] >= config.dry_mass_kg


def test_vertical_reference_matches_spec_numbers():
    """SPEC section 11: about 19.4 s and 4,090 kg for the nominal vertical landing."""
    ref = vertical_fuel_optimal_landing()
    assert ref.final_time_s == pytest.approx(19.4, abs=0.1)
    assert ref.propellant_kg == pytest.approx(4090.0, abs=15.0)
    assert abs(ref.stop_height_m) < 1e-3


@pytest.mark.parametrize("tilt_deg", [0.0, 20.0])
def test_convex_optimum_agrees_with_independent_vertical_solution(tilt_deg):
    config = GuidanceConfig(max_tilt_deg=tilt_deg)
    sol = solve_fuel_optimal(NOMINAL_POSITION, NOMINAL_VELOCITY, NOMINAL_MASS, config)
    ref = vertical_fuel_optimal_landing()
    check_plan(sol, config, NOMINAL_POSITION, NOMINAL_VELOCITY)
    # 50 nodes of ~0.39 s: the min->max switch is smeared over one interval
    assert sol.tf == pytest.approx(ref.final_time_s, abs=0.05)
    assert sol.propellant_kg == pytest.approx(ref.propellant_kg, rel=2e-3)
    # the plan is vertical: no lateral thrust, no lateral motion
    assert np.max(np.abs(sol.thrusts[:, [0, 2]])) < 1e-3 * NOMINAL_MASS
    # bang-bang structure: the plan starts at minimum and ends at maximum thrust
    assert sol.thrust_magnitudes[0] == pytest.approx(config.thrust_min_n, rel=1e-3)
    assert sol.thrust_magnitudes[-1] == pytest.approx(config.thrust_max_n, rel=1e-3)


def test_lossless_on_sampled_table2_cases():
    config = GuidanceConfig()
    for r0, v0 in table2_states(4, seed=2023):
        sol = solve_fuel_optimal(r0, v0, NOMINAL_MASS, config)
        check_plan(sol, config, r0, v0)
        # a lateral offset can only cost fuel over the vertical optimum, and not much
        nominal = vertical_fuel_optimal_landing().propellant_kg
        assert nominal * (1 - 2e-3) <= sol.propellant_kg <= nominal * 1.10


def test_worst_table2_corner_matches_spec_fuel():
    """SPEC section 11: x = z = 500 m drifting away at 5 m/s needs about 4,390 kg."""
    r0, v0 = (500.0, 2500.0, 500.0), (5.0, -230.0, 5.0)
    config = GuidanceConfig()
    sol = solve_fuel_optimal(r0, v0, NOMINAL_MASS, config)
    check_plan(sol, config, r0, v0)
    assert sol.propellant_kg == pytest.approx(4390.0, rel=0.01)
    # the fuel is flat in tf near the optimum, so tf is loosely pinned
    assert sol.tf == pytest.approx(20.3, abs=0.5)


def test_plan_flown_open_loop_reaches_the_pad():
    """Integrate the plan's thrust (not u) with the true mass flow: the discretisation is sound."""
    from scipy.integrate import solve_ivp

    config = GuidanceConfig()
    r0, v0 = (300.0, 2500.0, -200.0), (3.0, -230.0, 1.0)
    sol = solve_fuel_optimal(r0, v0, NOMINAL_MASS, config)
    alpha = config.mass_flow_per_newton
    g = np.asarray(config.gravity)

    def rhs(t, s):
        thrust = np.array([np.interp(t, sol.times, sol.thrusts[:, i]) for i in range(3)])
        return np.concatenate([s[3:6], thrust / s[6] + g, [-alpha * np.linalg.norm(thrust)]])

    out = solve_ivp(rhs, (0, sol.tf), np.concatenate([r0, v0, [NOMINAL_MASS]]),
                    rtol=1e-9, atol=1e-6, max_step=0.05)
    final = out.y[:, -1]
    assert np.linalg.norm(final[:3]) < 2.0  # m
    assert np.linalg.norm(final[3:6]) < 0.5  # m/s
    assert NOMINAL_MASS - final[6] == pytest.approx(sol.propellant_kg, rel=2e-3)


def test_fixed_time_below_minimum_is_infeasible_and_longer_costs_more():
    config = GuidanceConfig()
    best = solve_fuel_optimal(NOMINAL_POSITION, NOMINAL_VELOCITY, NOMINAL_MASS, config)
    short = solve_fixed_time(NOMINAL_POSITION, NOMINAL_VELOCITY, NOMINAL_MASS, best.tf - 0.3,
                             config)
    assert short.status in ("infeasible", "infeasible_inaccurate")
    assert not short.feasible and short.positions.shape == (0, 3)
    longer = solve_fixed_time(NOMINAL_POSITION, NOMINAL_VELOCITY, NOMINAL_MASS, best.tf + 2.0,
                              config)
    assert longer.feasible and longer.propellant_kg > best.propellant_kg


def test_infeasible_start_reports_status_without_raising():
    # 300 m up at 230 m/s: full thrust cannot stop it above ground
    config = GuidanceConfig()
    sol = solve_fuel_optimal((0.0, 300.0, 0.0), (0.0, -230.0, 0.0), NOMINAL_MASS, config)
    assert sol.status == "infeasible"
    assert not sol.feasible and math.isnan(sol.propellant_kg)
    state = {"position": [0.0, 300.0, 0.0], "velocity": [0.0, -230.0, 0.0], "mass": 35_000.0}
    assert optimal_propellant(state, config) == math.inf


def test_optimal_propellant_accepts_env_state_dict():
    state = {"position": list(NOMINAL_POSITION), "velocity": list(NOMINAL_VELOCITY),
             "mass": NOMINAL_MASS, "euler_deg": [-90.0, 0.0, 0.0]}
    ref = vertical_fuel_optimal_landing()
    assert optimal_propellant(state) == pytest.approx(ref.propellant_kg, rel=2e-3)


def test_problem_is_built_once_per_node_count_and_dpp():
    program = get_program(17)
    assert program is get_program(17)
    assert program.problem.is_dpp()


def test_direct_clarabel_call_equals_cvxpy_solve_bit_for_bit():
    """The re-solve skips Problem.solve (parameter checks, matrix rebuilds, unpacking): the
    same data reach Clarabel, so every status and every plan array is the same, feasible
    or not, with and without the MPC's tilt profile and lateral speed cap."""
    config = GuidanceConfig(nodes=20)
    program = get_program(20)
    assert program._direct is not None  # this cvxpy's layout is the one the direct call reads
    statuses = set()
    for (r0, v0), tf in zip(table2_states(4, seed=11) * 3, [8.0, 13.0, 15.5, 22.0] * 3, strict=True):
        for cos_tilt, cap in ((None, None), (np.linspace(0.94, 0.999, 21), (0.2, 1.0))):
            direct = program._solve(r0, v0, NOMINAL_MASS, tf, config, cos_tilt, cap, True)
            through = program._solve(r0, v0, NOMINAL_MASS, tf, config, cos_tilt, cap, False)
            statuses.add(direct.status)
            assert direct.status == through.status
            for key in ("positions", "velocities", "thrust_accelerations", "thrusts", "masses", "sigma"):
                np.testing.assert_array_equal(getattr(direct, key), getattr(through, key))
            assert direct.propellant_kg == through.propellant_kg or not direct.feasible
    assert {"optimal", "infeasible"} <= statuses


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"thrust_min_n": -1.0},
         r"^guidance\.thrust_min_n = -1\.0 is out of range; must be in \(0\.0, 1000000000\.0\]$"),
        ({"thrust_max_n": 100e3},  # below thrust_min_n
         r"^guidance\.thrust_max_n = 100000\.0 is out of range; must be in \(250000\.0, 1000000000\.0\] "
         r"\(above thrust_min_n\)$"),
        ({"thrust_max_n": 250e3}, r"^guidance\.thrust_max_n = 250000\.0 is out of range; must be in \(250000\.0"),
        ({"max_tilt_deg": 95.0}, r"^guidance\.max_tilt_deg = 95\.0 is out of range; must be in \[0\.0, 89\.0\]$"),
        ({"glide_slope_deg": -1.0}, r"^guidance\.glide_slope_deg = -1\.0 is out of range; must be in \[0\.0, 89\.0\]$"),
        ({"nodes": 2}, r"^guidance\.nodes = 2 is out of range; must be in \[4, 500\]$"),
        ({"nodes": 20.5}, r"^guidance\.nodes must be an integer in \[4, 500\], got 20\.5$"),
        ({"gravity": (0.0, 9.8, 0.0)}, r"^guidance\.gravity\[1\] = 9\.8 is out of range; must be < 0"),
        ({"gravity": (0.0, -9.8)}, r"^guidance\.gravity must be a list of 3 numbers"),
        ({"target_velocity": (0.0, math.inf, 0.0)},
         r"^guidance\.target_velocity\[1\] = inf is out of range; must be finite$"),
        ({"isp_s": 0.0}, r"^guidance\.isp_s = 0\.0 is out of range; must be in \(0\.0, 100000\.0\]$"),
        ({"max_final_time_s": math.nan},
         r"^guidance\.max_final_time_s must be a number in \(0\.0, 10000\.0\], got nan$"),
    ],
)
def test_bad_config_names_the_field_and_its_range(changes, message):
    with pytest.raises(ValueError, match=message):
        GuidanceConfig(**changes)


def test_config_takes_numpy_numbers_and_stores_python_ones():
    config = GuidanceConfig(thrust_min_n=np.float64(2e5), thrust_max_n=np.float32(7e5), nodes=np.int64(20),
                            gravity=np.array([0.0, -9.8, 0.0]), target_velocity=[0, -1, 0])
    assert config.thrust_min_n == 2e5 and type(config.thrust_max_n) is float and config.thrust_max_n == 7e5
    assert config.nodes == 20 and type(config.nodes) is int
    assert config.gravity == (0.0, -9.8, 0.0) and config.target_velocity == (0.0, -1.0, 0.0)
    assert config.with_changes(max_tilt_deg=15).max_tilt_deg == 15.0


def test_bad_state_names_the_field():
    with pytest.raises(ValueError, match="m0"):
        solve_fuel_optimal(NOMINAL_POSITION, NOMINAL_VELOCITY, 10_000.0)  # below dry mass
    with pytest.raises(ValueError, match="r0"):
        solve_fuel_optimal((0.0, 2500.0), NOMINAL_VELOCITY, NOMINAL_MASS)
    with pytest.raises(ValueError, match="v0"):
        solve_fuel_optimal(NOMINAL_POSITION, (0.0, math.nan, 0.0), NOMINAL_MASS)


def test_config_from_env_config_reads_vehicle_and_planning_gravity():
    from rocketland.envs import LandingConfig

    env_config = LandingConfig.from_kwargs(dry_mass=26_000.0)
    config = GuidanceConfig.from_env_config(env_config, max_tilt_deg=15.0)
    assert config.dry_mass_kg == 26_000.0
    assert config.thrust_min_n == env_config.vehicle.thrust_min
    assert config.thrust_max_n == env_config.vehicle.thrust_max
    assert config.isp_s == env_config.vehicle.isp
    assert config.max_tilt_deg == 15.0
    np.testing.assert_allclose(config.gravity, env_config.build_model().effective_gravity())
    # a plain mapping works too (no model to ask: default gravity)
    assert GuidanceConfig.from_env_config({"thrust_min": 200e3}).thrust_min_n == 200e3
