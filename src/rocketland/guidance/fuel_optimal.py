"""Fuel-optimal powered descent by lossless convexification (the physical limit of a landing).

Problem (continuous time, launch frame, y up, pad at the origin)::

    maximise  m(tf)                       (= minimise propellant)
    r' = v,  v' = T/m + g,  m' = -alpha |T|,        alpha = 1/(Isp g0)
    0 < rho1 <= |T| <= rho2                         (engine always lit: non-convex annulus)
    T . e_y >= |T| cos(theta_max)                   (thrust tilt from vertical)
    r_y >= tan(gamma_gs) |(r_x, r_z)|               (glide-slope cone over the pad)
    m(tf) >= m_dry,  r(0), v(0), m(0) given,  r(tf) = r_f,  v(tf) = v_f

Lossless convexification (Acikmese & Ploen, JGCD 30(5), 2007) relaxes |T| = Gamma to
|T| <= Gamma with rho1 <= Gamma <= rho2, which is convex, and proves the relaxed optimum has
|T| = Gamma almost everywhere, so it solves the original problem. The change of variables of
Blackmore, Acikmese & Scharf (JGCD 33(4), 2010, after Acikmese & Ploen section IV)
``u = T/m, sigma = Gamma/m, z = ln m`` makes the dynamics linear (``z' = -alpha sigma``); the
bounds ``rho1 e^-z <= sigma <= rho2 e^-z`` are approximated about the mass profile
``z0(t) = ln(m0 - alpha rho2 t)`` (the lightest the vehicle can be at t), conservatively:

    rho1 e^-z0 [1 - (z - z0) + (z - z0)^2 / 2] <= sigma     (second-order cone)
    sigma <= rho2 e^-z0 [1 - (z - z0)]                       (linear)
    ln(m0 - alpha rho2 t) <= z

Discretisation: N intervals of dt = tf/N, u and sigma first-order hold (linear between nodes),
which integrates the linear dynamics exactly; constraints are enforced at the N+1 nodes.

Free final time: the fuel as a function of tf is unimodal on the feasible set (Blackmore et al.
2010), so the minimum feasible tf is found by bisection on feasibility and the best tf by
Brent's method on the fuel, in a bracket grown upwards from tf_min.

Speed: one cvxpy problem per node count, built once with Parameters only entering in DPP form
(dt, dt^2, g dt, g dt^2/2, e^{z0}/rho are their own Parameters, never products of two), so a
re-solve skips canonicalisation and costs the solver time plus a sparse matrix update.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

from rocketland.guidance.config import GuidanceConfig

FEASIBLE_STATUSES = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
INFEASIBLE_STATUSES = (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
SOLVER = cp.CLARABEL
# Clarabel's iteration cap (its default is 200). On six Table-2 landings and their optima every
# program that ended solved or infeasible did so within 25 and 29 iterations; the rest (numerical
# errors, "almost infeasible", the cap itself: ~5 % of the programs) ran 30-200 iterations to
# end not feasible all the same, as they still do at 60. Every plan and optimum is unchanged.
# Iterative refinement off (its default is on): it polishes each regularised KKT solve, ~40 % of
# a solve's time at these sizes (315 variables, 594 rows at N = 20), while the interior-point
# iterations reach the same tolerances without it (the residuals are checked on the true data).
# On the 100 seed-0 cases the fuel optima moved by at most 5e-5 kg and the landings by the
# plans' non-uniqueness (C1 100 %, mean miss 0.44 m against 0.43, median propellant ratio
# 1.041 against 1.044), at 0.64x the CPU (docs/results.md, "How fast is the default evaluation?").
SOLVER_OPTIONS: dict[str, Any] = {"max_iter": 60, "iterative_refinement_enable": False}
NO_SPEED_CAP = 1e4  # m/s, "no cap" value of the horizontal speed bound
# scaling of the program's variables (time unit LENGTH_UNIT / SPEED_UNIT = 10 s)
LENGTH_UNIT = 1000.0  # m
SPEED_UNIT = 100.0  # m/s
ACCEL_UNIT = SPEED_UNIT**2 / LENGTH_UNIT  # 10 m/s^2


@dataclass
class Solution:
    """One solved (or failed) powered-descent program.

    Arrays have N+1 rows, one per node at ``times``. ``status`` is cvxpy's status string
    ("optimal", "infeasible", ...) or "solver_error"/"invalid_input"; the arrays are empty
    unless the status is feasible.
    """

    status: str
    tf: float
    propellant_kg: float = math.nan
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    thrust_accelerations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    thrusts: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    masses: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    max_slack_gap: float = math.nan
    """max over nodes of (sigma - |u|) / sigma: 0 when the convexification is lossless."""
    solve_time_s: float = 0.0
    solves: int = 1
    """Number of convex programs solved to produce this solution (free-tf search: several)."""

    @property
    def feasible(self) -> bool:
        return self.status in FEASIBLE_STATUSES

    @property
    def thrust_magnitudes(self) -> np.ndarray:
        return np.linalg.norm(self.thrusts, axis=1)

    def thrust_acceleration_at(self, t: float) -> np.ndarray:
        """u(t) of the first-order-hold plan (clamped to the plan's time span)."""
        return _interp_rows(self.times, self.thrust_accelerations, t)

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) of the plan at time t, exact for the first-order-hold model."""
        if t <= self.times[0]:
            return self.positions[0].copy(), self.velocities[0].copy()
        if t >= self.times[-1]:
            return self.positions[-1].copy(), self.velocities[-1].copy()
        k = int(np.searchsorted(self.times, t, side="right") - 1)
        tau = t - self.times[k]
        h = self.times[k + 1] - self.times[k]
        u0, u1 = self.thrust_accelerations[k], self.thrust_accelerations[k + 1]
        slope = (u1 - u0) / h
        g = self._gravity
        vel = self.velocities[k] + (u0 + g) * tau + 0.5 * slope * tau**2
        pos = (self.positions[k] + self.velocities[k] * tau + 0.5 * (u0 + g) * tau**2
               + slope * tau**3 / 6.0)
        return pos, vel

    _gravity: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)


def _interp_rows(times: np.ndarray, rows: np.ndarray, t: float) -> np.ndarray:
    return np.array([np.interp(t, times, rows[:, i]) for i in range(rows.shape[1])])


class PowerDescentProgram:
    """The relaxed convex program for a fixed node count, built once, re-solved with new data.

    ``solve(r0, v0, m0, tf, config)`` sets the Parameters and calls Clarabel. All vehicle data
    enter as Parameters, so one instance serves any :class:`GuidanceConfig` with ``nodes == N``.
    """

    def __init__(self, nodes: int):
        if not isinstance(nodes, int | np.integer) or nodes < 4:
            raise ValueError(f"nodes must be an integer in [4, 500], got {nodes!r}")
        n = int(nodes)
        self.nodes = n
        t0 = time.perf_counter()
        # Variables are scaled to O(1) (length 1 km, speed 100 m/s, acceleration 10 m/s^2, log
        # mass relative to the start): unscaled, Clarabel reported numerical errors on a share
        # of these problems. Parameters carry the scaled coefficients.
        self.r0 = cp.Parameter(3, name="r0_scaled")
        self.v0 = cp.Parameter(3, name="v0_scaled")
        self.r_final = cp.Parameter(3, name="r_final_scaled")
        self.v_final = cp.Parameter(3, name="v_final_scaled")
        self.c_rv = cp.Parameter(nonneg=True, name="dt_V_over_L")
        self.c_ru = cp.Parameter(nonneg=True, name="dt2_A_over_L")
        self.c_vu = cp.Parameter(nonneg=True, name="dt_A_over_2V")
        self.g_r = cp.Parameter(3, name="g_dt2_over_2L")
        self.g_v = cp.Parameter(3, name="g_dt_over_V")
        self.c_z = cp.Parameter(nonneg=True, name="alpha_dt_A_over_2")
        # z0 profile (relative to ln m0) and A e^{z0}/rho: the thrust bounds read
        # (param * sigma) against a function of (z - z0), never a product of two parameters
        self.z_ref = cp.Parameter(n + 1, name="z_ref_relative")
        self.inv_lower = cp.Parameter(n + 1, nonneg=True, name="A_mref_over_rho1")
        self.inv_upper = cp.Parameter(n + 1, nonneg=True, name="A_mref_over_rho2")
        self.z_dry = cp.Parameter(name="z_dry_relative")
        self.cos_tilt = cp.Parameter(n + 1, nonneg=True, name="cos_tilt")
        self.tan_glide = cp.Parameter(nonneg=True, name="tan_glide")
        # optional cap on the horizontal speed growing with height: |v_h| <= k y + c
        # (MPC: the lateral work is done while high); k L/V and c/V as Parameters
        self.lateral_speed_per_height = cp.Parameter(nonneg=True, name="k_L_over_V")
        self.lateral_speed_offset = cp.Parameter(name="c_over_V")

        r = cp.Variable((n + 1, 3), name="r_scaled")
        v = cp.Variable((n + 1, 3), name="v_scaled")
        u = cp.Variable((n + 1, 3), name="u_scaled")
        z = cp.Variable(n + 1, name="z_relative")
        sigma = cp.Variable(n + 1, name="sigma_scaled")
        self.r, self.v, self.u, self.z, self.sigma = r, v, u, z, sigma

        ones = np.ones((n, 1))
        dz = z - self.z_ref
        constraints = [
            r[0] == self.r0,
            v[0] == self.v0,
            z[0] == 0.0,
            r[n] == self.r_final,
            v[n] == self.v_final,
            # first-order hold on u: exact integration of the double integrator
            v[1:] == v[:-1] + self.c_vu * (u[:-1] + u[1:])
            + ones @ cp.reshape(self.g_v, (1, 3), order="C"),
            r[1:] == r[:-1] + self.c_rv * v[:-1] + self.c_ru * (u[:-1] / 3 + u[1:] / 6)
            + ones @ cp.reshape(self.g_r, (1, 3), order="C"),
            z[1:] == z[:-1] - self.c_z * (sigma[:-1] + sigma[1:]),
            cp.norm(u, 2, axis=1) <= sigma,
            1 - dz + 0.5 * cp.square(dz) <= cp.multiply(self.inv_lower, sigma),
            cp.multiply(self.inv_upper, sigma) <= 1 - dz,
            z >= self.z_ref,
            z >= self.z_dry,
            u[:, 1] >= cp.multiply(self.cos_tilt, sigma),
            self.tan_glide * cp.norm(r[:, [0, 2]], 2, axis=1) <= r[:, 1],
            cp.norm(v[:, [0, 2]], 2, axis=1)
            <= self.lateral_speed_per_height * r[:, 1] + self.lateral_speed_offset,
        ]
        self.problem = cp.Problem(cp.Maximize(z[n]), constraints)
        if not self.problem.is_dpp():  # pragma: no cover - guards the formulation above
            raise RuntimeError("powered-descent program is not DPP")
        self._set_dummy_parameters()
        # first solve canonicalises and caches the parameter -> problem-data map
        try:
            self.problem.solve(solver=SOLVER, **SOLVER_OPTIONS)
        except cp.error.SolverError:
            pass
        self._direct = _DirectClarabel.build(self)
        self.build_time_s = time.perf_counter() - t0

    def _set_dummy_parameters(self) -> None:
        config = GuidanceConfig(nodes=self.nodes)
        self._set_parameters(np.array([0, 2500.0, 0]), np.array([0, -230.0, 0]), 35000.0, 25.0,
                             config, None, None)

    def _set_parameters(self, r0, v0, m0, tf, config: GuidanceConfig, cos_tilt,
                        lateral_speed_cap) -> None:
        for parameter, value in self._parameter_values(r0, v0, m0, tf, config, cos_tilt,
                                                       lateral_speed_cap).items():
            parameter.value = value

    def _parameter_values(self, r0, v0, m0, tf, config: GuidanceConfig, cos_tilt,
                          lateral_speed_cap) -> dict[cp.Parameter, Any]:
        """Every Parameter's value for one solve (scaled, see the class docstring)."""
        n = self.nodes
        alpha = config.mass_flow_per_newton
        dt = tf / n
        g = np.asarray(config.gravity, dtype=float)
        times = np.linspace(0.0, tf, n + 1)
        # lightest possible mass at t (max thrust since 0); floored so the log stays defined
        mass_ref = np.maximum(m0 - alpha * config.thrust_max_n * times, 0.5 * config.dry_mass_kg)
        z_initial = math.log(m0)
        if cos_tilt is None:
            cos_tilt = np.full(n + 1, config.cos_max_tilt)
        if lateral_speed_cap is None:  # (per height, floor); a huge floor disables it
            lateral_speed_cap = (0.0, NO_SPEED_CAP)
        k, floor = float(lateral_speed_cap[0]), float(lateral_speed_cap[1])
        return {
            self.r0: np.asarray(r0, dtype=float) / LENGTH_UNIT,
            self.v0: np.asarray(v0, dtype=float) / SPEED_UNIT,
            self.r_final: np.asarray(config.target_position, dtype=float) / LENGTH_UNIT,
            self.v_final: np.asarray(config.target_velocity, dtype=float) / SPEED_UNIT,
            self.c_rv: dt * SPEED_UNIT / LENGTH_UNIT,
            self.c_ru: dt * dt * ACCEL_UNIT / LENGTH_UNIT,
            self.c_vu: dt * ACCEL_UNIT / (2 * SPEED_UNIT),
            self.g_r: g * dt * dt / (2 * LENGTH_UNIT),
            self.g_v: g * dt / SPEED_UNIT,
            self.c_z: alpha * dt * ACCEL_UNIT / 2,
            self.z_ref: np.log(mass_ref) - z_initial,
            self.inv_lower: ACCEL_UNIT * mass_ref / config.thrust_min_n,
            self.inv_upper: ACCEL_UNIT * mass_ref / config.thrust_max_n,
            self.z_dry: math.log(config.dry_mass_kg) - z_initial,
            self.cos_tilt: np.asarray(cos_tilt, dtype=float),
            self.tan_glide: config.tan_glide_slope,
            self.lateral_speed_per_height: k * LENGTH_UNIT / SPEED_UNIT,
            self.lateral_speed_offset: floor / SPEED_UNIT,
        }

    def solve(self, r0, v0, m0: float, tf: float, config: GuidanceConfig,
              cos_tilt: np.ndarray | None = None,
              lateral_speed_cap: tuple[float, float] | None = None) -> Solution:
        """Solve with final time ``tf`` fixed. Never raises on solver trouble: see ``status``.

        ``cos_tilt`` (N+1): per-node cosine of the tilt limit (default: config's angle).
        ``lateral_speed_cap``: ``(k, floor)`` for ``|(v_x, v_z)| <= k (y - y_f) + floor`` at
        every node (default: none).
        """
        return self._solve(r0, v0, m0, tf, config, cos_tilt, lateral_speed_cap, self._direct is not None)

    def _solve(self, r0, v0, m0: float, tf: float, config: GuidanceConfig, cos_tilt,
               lateral_speed_cap, direct: bool) -> Solution:
        """:meth:`solve` through the direct Clarabel call (``direct``) or ``Problem.solve``;
        both hand Clarabel the same data and give the same solution, bit for bit (tested)."""
        if not (np.isfinite(tf) and tf > 0):
            return Solution(status="invalid_input", tf=float(tf))
        values = self._parameter_values(r0, v0, m0, tf, config, cos_tilt, lateral_speed_cap)
        t0 = time.perf_counter()
        if direct:
            status, primal = self._direct.solve(values)
        else:
            for parameter, value in values.items():
                parameter.value = value
            try:
                with warnings.catch_warnings():
                    # "solution may be inaccurate": reported through the status instead
                    warnings.simplefilter("ignore", UserWarning)
                    self.problem.solve(solver=SOLVER, **SOLVER_OPTIONS)
                status = self.problem.status
            except cp.error.SolverError:
                status = "solver_error"
            primal = None if self.z.value is None else {
                var: np.array(var.value) for var in (self.r, self.v, self.u, self.z, self.sigma)}
        elapsed = time.perf_counter() - t0
        if status not in FEASIBLE_STATUSES or primal is None:
            return Solution(status=str(status), tf=float(tf), solve_time_s=elapsed)
        n = self.nodes
        times = np.linspace(0.0, tf, n + 1)
        masses = m0 * np.exp(primal[self.z])
        u = primal[self.u] * ACCEL_UNIT
        sigma = primal[self.sigma] * ACCEL_UNIT
        gap = (sigma - np.linalg.norm(u, axis=1)) / np.maximum(sigma, 1e-12)
        return Solution(
            status=str(status),
            tf=float(tf),
            propellant_kg=float(m0 - masses[-1]),
            times=times,
            positions=primal[self.r] * LENGTH_UNIT,
            velocities=primal[self.v] * SPEED_UNIT,
            thrust_accelerations=u,
            thrusts=u * masses[:, None],
            masses=masses,
            sigma=sigma,
            max_slack_gap=float(np.max(gap)),
            solve_time_s=elapsed,
            _gravity=np.asarray(config.gravity, dtype=float),
        )


class _DirectClarabel:
    """The program's Clarabel call without ``Problem.solve``'s per-solve work.

    With the problem DPP, cvxpy keeps a matrix that maps the parameter vector to the values
    of the conic problem data; ``Problem.solve`` still validates every Parameter, rebuilds the
    sparse matrices from that product, and unpacks the solution through its reduction chain,
    which measured more than half of each ~10 ms re-solve. Here the same product fills the
    same sparsity pattern in place and Clarabel's own solver object (``update`` and
    ``solve``, as cvxpy calls it) is reused; the variables are read from the solver's vector
    at the columns the chain assigned them. :meth:`build` checks, on the data of the
    build's solve, that this reproduces cvxpy's matrices exactly, and returns None (the
    program then solves through ``Problem.solve``) where this cvxpy lays them out otherwise.
    """

    def __init__(self, program: PowerDescentProgram, solver: Any, reduced: Any, slices: dict,
                 size: int, split: int, shape: tuple[int, int], structure: tuple, b_rows: np.ndarray,
                 q: np.ndarray, columns: dict):
        self.program, self.solver, self.reduced, self.slices = program, solver, reduced, slices
        self.size, self.split, self.b_rows, self.q, self.columns = size, split, b_rows, q, columns
        import scipy.sparse as sp

        indices, indptr = structure
        self.A = sp.csc_array((np.zeros(split), indices, indptr), shape=shape)
        self.P = sp_triu_zero(shape[1])
        self.b = np.zeros(shape[0])

    @classmethod
    def build(cls, program: PowerDescentProgram) -> _DirectClarabel | None:
        try:
            import clarabel
            from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL, dims_to_solver_cones
            from cvxpy.reductions.solvers.conic_solvers.conic_solver import ConicSolver

            data, _chain, _inverse = program.problem.get_problem_data(SOLVER)
            prog = data[cp.settings.PARAM_PROB]
            reduced = prog.reduced_A
            reduced.cache(False)
            indices, indptr, shape = reduced.problem_data_index
            split = int(indptr[-2])  # A's values, then the offset column b
            slices = {pid: (int(col), int(prog.param_id_to_size[pid]))
                      for pid, col in prog.param_id_to_col.items() if pid in prog.param_id_to_size}
            b_rows = np.asarray(indices[split:])
            # the objective (maximise z[N]) holds no parameter: q is a constant
            if prog.q.tocsc()[:, :-1].nnz or len(np.unique(b_rows)) != len(b_rows) or prog.P is not None:
                return None
            q = np.asarray(data["c"], dtype=float)
            columns = {var: (int(prog.var_id_to_col[var.id]), var.shape)
                       for var in (program.r, program.v, program.u, program.z, program.sigma)}
            # the solver object cvxpy makes on a first solve, with the same data and settings;
            # every later solve updates it, as cvxpy's warm-start path does
            solver = clarabel.DefaultSolver(sp_triu_zero(q.size), q, data["A"], data["b"],
                                            dims_to_solver_cones(data[ConicSolver.DIMS]),
                                            CLARABEL.parse_solver_opts(False, dict(SOLVER_OPTIONS)))
            if not solver.is_data_update_allowed():
                return None
            direct = cls(program, solver, reduced, slices, prog.total_param_size, split,
                         (shape[0], shape[1] - 1), (indices[:split], indptr[:-1]), b_rows, q, columns)
            # the same matrices as cvxpy's, value for value, on the build's parameters
            direct._fill({p: p.value for p in program.problem.parameters()})
            same = (np.array_equal(direct.A.indices, data["A"].indices)
                    and np.array_equal(direct.A.indptr, data["A"].indptr)
                    and np.array_equal(direct.A.data, data["A"].data) and np.array_equal(direct.b, data["b"]))
            return direct if same else None
        except (AttributeError, KeyError, TypeError, ValueError, ImportError):  # another cvxpy
            return None

    def _fill(self, values: dict) -> None:
        vector = np.zeros(self.size + 1)
        vector[-1] = 1.0  # the constant column
        for parameter, value in values.items():
            col, size = self.slices[parameter.id]
            vector[col:col + size] = np.asarray(value, dtype=float).flatten(order="F")
        flat = self.reduced.reduced_mat @ vector
        np.negative(flat[:self.split], out=self.A.data)  # Clarabel's A x + s = b
        self.b[:] = 0.0
        self.b[self.b_rows] = flat[self.split:]

    def solve(self, values: dict) -> tuple[str, dict | None]:
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL

        self._fill(values)
        settings = self.solver.get_settings()
        settings.verbose = False
        self.solver.update(P=self.P, q=self.q, A=self.A, b=self.b, settings=settings)
        result = self.solver.solve()
        status = CLARABEL.STATUS_MAP.get(str(result.status), cp.SOLVER_ERROR)
        if status not in FEASIBLE_STATUSES:
            return status, None
        x = np.asarray(result.x)
        return status, {var: x[col:col + int(np.prod(shape))].reshape(shape, order="F")
                        for var, (col, shape) in self.columns.items()}


def sp_triu_zero(n: int) -> Any:
    """The empty quadratic term, as cvxpy hands it to Clarabel."""
    import scipy.sparse as sp

    return sp.triu(sp.csc_array((n, n))).tocsc()


_PROGRAMS: dict[int, PowerDescentProgram] = {}


def get_program(nodes: int) -> PowerDescentProgram:
    """The cached program for ``nodes`` intervals (built on first use)."""
    program = _PROGRAMS.get(int(nodes))
    if program is None:
        program = PowerDescentProgram(int(nodes))
        _PROGRAMS[int(nodes)] = program
    return program


def _validate_state(r0, v0, m0, config: GuidanceConfig) -> tuple[np.ndarray, np.ndarray, float]:
    r = np.asarray(r0, dtype=float).reshape(-1)
    v = np.asarray(v0, dtype=float).reshape(-1)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise ValueError(f"r0 (position) must be 3 finite numbers in metres, got {r0!r}")
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"v0 (velocity) must be 3 finite numbers in m/s, got {v0!r}")
    m = float(m0)
    if not np.isfinite(m) or m <= config.dry_mass_kg:
        raise ValueError(
            f"m0 (mass) must be in ({config.dry_mass_kg}, inf) kg (above dry_mass_kg), got {m0!r}")
    return r, v, m


def solve_fixed_time(r0, v0, m0: float, tf: float, config: GuidanceConfig | None = None,
                     cos_tilt: np.ndarray | None = None) -> Solution:
    """Fuel-optimal descent with the final time fixed to ``tf`` seconds."""
    config = config or GuidanceConfig()
    r, v, m = _validate_state(r0, v0, m0, config)
    return get_program(config.nodes).solve(r, v, m, float(tf), config, cos_tilt)


def burnout_time(m0: float, config: GuidanceConfig) -> float:
    """Longest possible flight: propellant down to dry mass at minimum thrust (s)."""
    return (m0 - config.dry_mass_kg) / (config.mass_flow_per_newton * config.thrust_min_n)


def solve_fuel_optimal(r0, v0, m0: float, config: GuidanceConfig | None = None,
                       tf_guess: float | None = None) -> Solution:
    """Fuel-optimal descent with free final time.

    Finds the shortest feasible tf (geometric scan, then bisection on feasibility), then the
    fuel-minimising tf by Brent's method in a bracket grown from tf_min by doubling steps until
    the fuel rises. Returns the best solution
    (``solves`` counts the convex programs; ``solve_time_s`` is their total wall time). When no
    tf up to burn-out / ``max_final_time_s`` is feasible, the status is "infeasible".
    """
    config = config or GuidanceConfig()
    r, v, m = _validate_state(r0, v0, m0, config)
    program = get_program(config.nodes)
    tf_cap = min(config.max_final_time_s, burnout_time(m, config))
    tol = config.final_time_tolerance_s
    solves = 0
    total_time = 0.0
    cache: dict[float, Solution] = {}

    def evaluate(tf: float) -> Solution:
        nonlocal solves, total_time
        if tf not in cache:
            sol = program.solve(r, v, m, tf, config)
            cache[tf] = sol
            solves += 1
            total_time += sol.solve_time_s
        return cache[tf]

    def fuel(tf: float) -> float:
        sol = evaluate(tf)
        return sol.propellant_kg if sol.feasible else math.inf

    # 1. bracket the feasibility edge: [tf_infeasible, tf_feasible]
    tf_low = 0.0
    tf_try = min(tf_guess if tf_guess else max(1.0, 0.5 * _ballistic_time_guess(r, v, config)),
                 tf_cap)
    first_feasible = None
    while tf_try <= tf_cap + 1e-9:
        if evaluate(tf_try).feasible:
            first_feasible = tf_try
            break
        tf_low = tf_try
        if tf_try >= tf_cap:
            break
        tf_try = min(tf_try * 1.3, tf_cap)
    if first_feasible is None:
        last = cache[tf_low] if tf_low in cache else Solution(status=cp.INFEASIBLE, tf=tf_low)
        return Solution(status=cp.INFEASIBLE if last.status in INFEASIBLE_STATUSES
                        else last.status, tf=math.nan, solve_time_s=total_time, solves=solves)
    if first_feasible == tf_try and tf_guess and tf_low == 0.0 and tf_try > tol:
        # the guess itself was feasible: walk down to find an infeasible lower end
        tf_high = tf_try
        while tf_high > tol:
            candidate = tf_high / 1.3
            if not evaluate(candidate).feasible:
                tf_low = candidate
                break
            tf_high = candidate
        first_feasible = tf_high
    tf_high = first_feasible
    while tf_high - tf_low > tol:
        mid = 0.5 * (tf_low + tf_high)
        if evaluate(mid).feasible:
            tf_high = mid
        else:
            tf_low = mid
    tf_min = tf_high

    # 2. the fuel's minimum: on Table-2 starts it lies a few hundredths of a second above the
    # edge (the fuel falls steeply there, then rises ~70 kg/s), so a bracket grows from tf_min
    # by doubling steps until the fuel rises (unimodal: the minimum is then inside the last
    # three points), and Brent's method (golden section with parabolic steps) closes it to tol
    times, fuels = [tf_min], [fuel(tf_min)]
    step = 2.0 * tol
    while times[-1] < tf_cap - 1e-9 and (len(fuels) < 2 or fuels[-1] <= fuels[-2]):
        times.append(min(times[-1] + step, tf_cap))
        fuels.append(fuel(times[-1]))
        step *= 2.0
    a, b = times[max(len(times) - 3, 0)], times[-1]
    if b - a > tol:
        from scipy.optimize import minimize_scalar

        minimize_scalar(fuel, bounds=(a, b), method="bounded", options={"xatol": tol})
    solved = [s for s in cache.values() if s.status == cp.OPTIMAL] or [
        s for s in cache.values() if s.feasible]
    best = min(solved, key=lambda s: s.propellant_kg)
    best.solves = solves
    best.solve_time_s = total_time
    return best


def _ballistic_time_guess(r: np.ndarray, v: np.ndarray, config: GuidanceConfig) -> float:
    """Rough flight time: stop the vertical speed at the mean net deceleration (s)."""
    speed = float(np.linalg.norm(v))
    height = max(float(r[1]), 1.0)
    return max(2.0 * height / max(speed, 1.0), 1.0) if speed > 1.0 else math.sqrt(height)


def optimal_propellant(initial_state: dict[str, Any] | Any, config: GuidanceConfig | None = None
                       ) -> float:
    """Minimum propellant (kg) to land from ``initial_state`` under the planner's model.

    ``initial_state`` is a mapping with "position", "velocity" and "mass" (the env's
    ``info["state"]`` / ``reset`` options format). Returns ``inf`` when no landing is feasible.
    """
    state = initial_state if isinstance(initial_state, dict) else vars(initial_state)
    sol = solve_fuel_optimal(state["position"], state["velocity"], float(state["mass"]), config)
    return sol.propellant_kg if sol.feasible else math.inf
