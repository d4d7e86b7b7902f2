"""Task configuration of the landing environment: every choice the paper leaves open.

All values are SI unless the name says otherwise (``_deg``). See ``docs/model.md`` for the
reasons in one place; each field's comment gives it in short.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from rocketland.envs.disturbances import Disturbances
from rocketland.fields import Retired, drop_retired, require, setting, validate
from rocketland.physics import AeroParams, ForceModel, LaunchSite, VehicleParams

_f = setting  # short: it declares the fields of every dataclass here

OBSERVATION_MODES = ("extended", "paper", "field")
END_REASONS = (
    "",  # still flying
    "landed",
    "landed_outside_zone",
    "landed_too_fast",
    "landed_tilted",
    "tilt_limit",
    "out_of_bounds",
    "tumbling",
    "out_of_propellant",
    "flight_time_limit",
    "time_limit",
    "non_finite_state",  # the integrated state diverged (non-finite or beyond the envelope)
)
# the ways an episode can end without C1 (fail_by_reason may price each apart)
FAILURE_REASONS = tuple(r for r in END_REASONS if r not in ("", "landed", "time_limit"))

# The shape of the reward's tracking field where no recipe ever chose another value (the knobs
# are retired: RewardParams.retired; rocketland.envs.reward reads these):
TRACKING_DECELERATION = 9.0  # m/s^2, a of v_y = -sqrt(v_td^2 + 2 a y): 658 kN at 35 t, 88 % of
#   full thrust, so the field can be flown with margin for tilt
TOUCHDOWN_SPEED = 1.0  # m/s, v_td: the field's descent speed at the pad, half of C1's 2 m/s; also
#   the touchdown velocity (0, -v_td, 0) the terminal term grades against
HORIZONTAL_MIN_TIME = 3.0  # s, tau_min: floor of the field's horizontal time constant near the ground
INCOME_SPEED_FLOOR = 2.0  # m/s, s0 of the income's scale s0 + c |v_track| (C1's vertical limit)
INCOME_RELATIVE = 0.1  # c: far out a 10 % error is one scale, near the pad 2 m/s

# Physical bounds of a start state (sampled from InitialStateRanges or set exactly with
# reset(options={"initial_state": ...})); a start outside them is refused, naming the field.
START_MAX_HORIZONTAL = 1e5  # m, |x| and |z|
START_MAX_ALTITUDE = 1e5  # m, y in (0, this]
START_MAX_SPEED = 3000.0  # m/s, each velocity component (a landing burn starts far below this)
START_MAX_ANGLE_DEG = 360.0  # deg, each Euler angle
START_MAX_RATE = 100.0  # rad/s, each body rate; also at most MAX_TURN_PER_STEP / (dt / substeps)
MAX_TURN_PER_STEP = 2.0  # rad: RK4 integrates the attitude sanely while a body rate turns the
#   body by at most ~2 rad per integration step (stable to 2.8); at 10 rad one step diverges
LOW_START_DECELERATION = 9.0  # m/s^2, descent profile of InitialStateRanges' low starts


def _bound(cls: type, name: str, key: str) -> float:
    """``lo`` or ``hi`` of the field ``name`` of ``cls`` (for a check that relates two fields)."""
    return cls.__dataclass_fields__[name].metadata[key]


@dataclass(frozen=True)
class InitialStateRanges:
    """Paper Table 2 (signs restored, SPEC section 5): uniform ranges of the start state.

    Attributes:
        x_range, z_range: m, horizontal offsets from the pad.
        altitude: m, start height y.
        vx_range, vz_range: m/s, horizontal drift.
        vy: m/s, vertical velocity (negative: descending).
        pitch_range_deg: phi, upright is -90 deg.
        yaw_range_deg: psi.
        roll_deg: gamma.
        angular_velocity: rad/s, body rates at start; the paper gives none, zero is the
            natural reading.
        mass: kg, start mass (Table 1).
        low_start_fraction: share of episodes that start lower on the way down instead (a
            training curriculum, NOT the paper's distribution; 0 by default, and evaluation
            always uses Table 2). Such a start draws its height uniformly in
            ``low_start_altitude``, scales the Table-2 horizontal offsets by height/altitude,
            and descends at ``low_start_speed_factor`` (uniform) times ``sqrt(2 a y)``, the
            speed of a constant-deceleration descent (a = 9 m/s^2; the Table-2 start,
            230 m/s at 2.5 km, has a = 10.6). It lets a learner see many more touchdowns
            per env step than full descents give.
        low_start_altitude: m, (low, high) height range of those starts.
        low_start_speed_factor: (low, high) of their descent-speed factor.

    Every start must lie inside the physical start bounds (``START_MAX_*`` in this module:
    |x|, |z| <= 1e5 m, 0 < y <= 1e5 m, each velocity component within +-3000 m/s, angles
    within +-360 deg, body rates within +-100 rad/s and +-2 rad per integration step); ranges
    that could draw a start outside them are refused here.
    """

    section: ClassVar[str] = "initial"
    RANDOMISED: ClassVar[tuple[str, ...]] = ("x_range", "z_range", "vx_range", "vz_range", "pitch_range_deg",
                                             "yaw_range_deg")
    PAIRS: ClassVar[tuple[str, ...]] = (*RANDOMISED, "low_start_altitude", "low_start_speed_factor")

    x_range: tuple[float, float] = _f((-500.0, 500.0), "m, horizontal offset from the pad (Table 2)",
                                      lo=-START_MAX_HORIZONTAL, hi=START_MAX_HORIZONTAL, paper=True)
    z_range: tuple[float, float] = _f((-500.0, 500.0), "m, horizontal offset from the pad (Table 2)",
                                      lo=-START_MAX_HORIZONTAL, hi=START_MAX_HORIZONTAL, paper=True)
    altitude: float = _f(2500.0, "m, start height y (Table 2)", lo=1.0, hi=20_000.0, paper=True)
    vx_range: tuple[float, float] = _f((-5.0, 5.0), "m/s, horizontal drift (Table 2)", lo=-START_MAX_SPEED,
                                       hi=START_MAX_SPEED, paper=True)
    vz_range: tuple[float, float] = _f((-5.0, 5.0), "m/s, horizontal drift (Table 2)", lo=-START_MAX_SPEED,
                                       hi=START_MAX_SPEED, paper=True)
    vy: float = _f(-230.0, "m/s, vertical velocity, descending (Table 2)", lo=-1000.0, hi=1000.0, paper=True)
    pitch_range_deg: tuple[float, float] = _f(
        (-95.0, -85.0), "deg, phi; upright is -90 deg (Table 2, signs restored: SPEC section 5)",
        lo=-START_MAX_ANGLE_DEG, hi=START_MAX_ANGLE_DEG, paper=True)
    yaw_range_deg: tuple[float, float] = _f((-5.0, 5.0), "deg, psi (Table 2)", lo=-START_MAX_ANGLE_DEG,
                                            hi=START_MAX_ANGLE_DEG, paper=True)
    roll_deg: float = _f(0.0, "deg, gamma (Table 2)", lo=-180.0, hi=180.0, paper=True)
    angular_velocity: tuple[float, float, float] = _f(
        (0.0, 0.0, 0.0), "rad/s, body rates at start: the paper gives none, zero is the natural reading",
        lo=-START_MAX_RATE, hi=START_MAX_RATE)
    mass: float = _f(35_000.0, "kg, start mass (Table 1)", lo=1.0, hi=1e7, paper=True)
    low_start_fraction: float = _f(
        0.0, "share of episodes that start lower on the way down: a training curriculum, not the "
        "paper's distribution (evaluation always uses Table 2)", lo=0.0, hi=1.0)
    low_start_altitude: tuple[float, float] = _f((30.0, 2500.0), "m, (low, high) height of those starts",
                                                 lo=1.0, hi=20_000.0)
    low_start_speed_factor: tuple[float, float] = _f(
        (0.7, 1.2), "(low, high) of their descent speed over sqrt(2 a y), a = 9 m/s^2", lo=0.0, hi=10.0)

    def __post_init__(self) -> None:
        validate(self)
        for name in self.PAIRS:  # (low, high): high not below low
            low, high = getattr(self, name)
            require(f"initial.{name}[1]", high, low, _bound(InitialStateRanges, name, "hi"),
                    why=f" (not below {name}[0])")
        if self.low_start_fraction > 0.0:
            self._check_low_starts()

    def _check_low_starts(self) -> None:
        """A low start stays inside the start bounds: its x/z offsets scaled by height /
        altitude, its descent speed factor x sqrt(2 a height)."""
        top = self.low_start_altitude[1]
        offset = max(abs(v) for v in (*self.x_range, *self.z_range))
        if offset * top / self.altitude > START_MAX_HORIZONTAL:
            raise ValueError(
                f"initial.low_start_altitude[1] = {top!r} is out of range; must be at most "
                f"{START_MAX_HORIZONTAL * self.altitude / offset:.6g} m with altitude = {self.altitude!r} m: "
                f"a low start scales the x/z offsets (up to {offset:g} m) by height / altitude, to within "
                f"the {START_MAX_HORIZONTAL:g} m start bound")
        factor, root = self.low_start_speed_factor[1], math.sqrt(2.0 * LOW_START_DECELERATION * top)
        if factor * root > START_MAX_SPEED:
            raise ValueError(
                f"initial.low_start_speed_factor[1] = {factor!r} is out of range; must be at most "
                f"{START_MAX_SPEED / root:.6g} at low_start_altitude[1] = {top!r} m: a low start descends "
                f"at factor x sqrt(2 x 9 m/s^2 x height), within the {START_MAX_SPEED:.0f} m/s start "
                f"speed bound")

    def lows_highs(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the six randomised quantities, in sampling order: x, z, vx, vz, phi, psi."""
        ranges = (self.x_range, self.z_range, self.vx_range, self.vz_range,
                  self.pitch_range_deg, self.yaw_range_deg)
        return np.array([r[0] for r in ranges]), np.array([r[1] for r in ranges])

    def widened(self, scale: float) -> InitialStateRanges:
        """These ranges with the six randomised ones widened about their centres by ``scale``
        (the robustness scenario "initial"); a box beyond the start bounds is refused."""
        if scale == 1.0:
            return self
        changes = {}
        for name in self.RANDOMISED:
            low, high = getattr(self, name)
            centre, half = 0.5 * (low + high), 0.5 * (high - low)
            changes[name] = (centre - scale * half, centre + scale * half)
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class SuccessCriteria:
    """Condition C1 of paper section 2.3.3 at touchdown.

    Touchdown is the moment the reference point (the centre of mass, as in the paper) crosses
    y = 0, located inside the step. Paper: |x|, |z| <= 10 m; vertical speed < 2 m/s (Table 1
    prints [-2.5, 0]: C1's 2 m/s is used, the stricter); horizontal speed < 1 m/s; Euler angle
    errors <= 10 deg. ``zone_half_width_strict`` is the stricter +-5 m zone (the "10 m x 10 m"
    of Table 1 and Figure 5), reported beside C1.
    """

    section: ClassVar[str] = "success"

    zone_half_width: float = _f(10.0, "m, C1's zone: |x|, |z| <= 10 m", lo=0.0, hi=1e4, paper=True)
    zone_half_width_strict: float = _f(5.0, "m, the 10 m x 10 m square of Table 1 and Figure 5",
                                       lo=0.0, hi=1e4, paper=True)
    max_vertical_speed: float = _f(2.0, "m/s, C1 (Table 1's 2.5 m/s is looser)", lo=0.0, hi=1e3,
                                   paper=True)
    max_horizontal_speed: float = _f(1.0, "m/s, C1", lo=0.0, hi=1e3, paper=True)
    max_attitude_error_deg: float = _f(10.0, "deg, C1, each Euler angle error", lo=0.0, hi=180.0,
                                       paper=True)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class FailureLimits:
    """When an episode ends early as a failure (paper: "excessive attitude angle or deviation
    from the landing zone"; the paper gives no numbers).

    ``max_flight_time`` is off (inf) by default: the paper has no such rule and the
    registration's time limit truncates instead. A finite value ends an episode still airborne
    after that long with R_fail (end reason "flight_time_limit"), which removes the
    bootstrapped value of loitering that a learner otherwise finds before it finds a landing
    (docs/results.md).
    """

    section: ClassVar[str] = "failure"

    max_tilt_deg: float = _f(
        45.0, "|phi + 90| or |psi| beyond this is a loss of control: far outside any useful "
        "landing attitude, yet recoverable attitudes are never cut off", lo=1.0, hi=89.0)
    max_horizontal_distance: float = _f(
        1500.0, "m, |x| or |z| beyond this leaves the region (3x the largest start offset)",
        lo=1.0, hi=1e6)
    max_altitude: float = _f(3500.0, "m, climbing above this leaves the region (1 km above the "
                             "start)", lo=1.0, hi=1e6)
    max_angular_rate: float = _f(2.0, "rad/s, any body rate beyond this is a tumble", lo=0.01,
                                 hi=100.0)
    max_flight_time: float = _f(math.inf, "s, a landing burn still airborne after this long has "
                                "failed; inf = off", lo=0.0, hi=math.inf)

    def __post_init__(self) -> None:
        validate(self)
        if self.max_flight_time != math.inf:
            require("failure.max_flight_time", self.max_flight_time, 0.0, 1e6, lo_open=True, why=" s or inf")


@dataclass(frozen=True)
class RewardParams:
    """Constants of the reward's terms (:mod:`rocketland.envs.reward`, where each term's
    formula and reason are); a field belongs to the term of :data:`~rocketland.envs.reward.TERMS`
    that names it.

    The paper's reward (section 2.3.3; the paper gives no constants) is
    ``R = R_success + R_fail + R_fuel + R_pos + R_vel + R_angle``. How its values were chosen:
    the terminal terms dominate (an episode is ~200 steps), and hovering must not pay. Hovering
    upright over the pad earns at most R_pos + R_angle = 0.10 + 0.048 per step while its fuel
    term at hover thrust (~343 kN) costs 1.5e-4 * 343e3/345 = 0.149 per step, so the net is
    <= 0: the dense terms guide, they never make loitering better than landing. Full thrust
    costs 0.33 per step.

    The training terms (``tracking``, ``terminal``, ``attitude``; ``fail_by_reason``) are off
    by default, so the env's reward is the paper's; the shipped training recipes switch them
    on and say so (``configs/``, ``docs/results.md``).
    """

    section: ClassVar[str] = "reward"
    # settings of earlier versions, still read from old policy files and run records
    retired: ClassVar[dict[str, Retired]] = {
        **{name: Retired("the potential-based shaping term was removed; no shipped recipe used it and "
                         "the tracking term took its place (docs/results.md)", keeps=(value,))
           for name, value in (("shaping", 0.0), ("shaping_time_constant", 12.0),
                               ("shaping_touchdown_speed", 1.0), ("shaping_gamma", 0.99))},
        "tracking_deceleration": Retired("fixed at envs.config.TRACKING_DECELERATION = 9 m/s^2",
                                         keeps=(TRACKING_DECELERATION,)),
        "tracking_touchdown_speed": Retired("fixed at envs.config.TOUCHDOWN_SPEED = 1 m/s", keeps=(TOUCHDOWN_SPEED,)),
        "tracking_horizontal_min_time": Retired("fixed at envs.config.HORIZONTAL_MIN_TIME = 3 s",
                                                keeps=(HORIZONTAL_MIN_TIME,)),
        "tracking_reward_speed_floor": Retired("fixed at envs.config.INCOME_SPEED_FLOOR = 2 m/s",
                                               keeps=(INCOME_SPEED_FLOOR,)),
        "tracking_reward_relative": Retired("fixed at envs.config.INCOME_RELATIVE = 0.1", keeps=(INCOME_RELATIVE,)),
    }

    # -- the paper's terms --
    success: float = _f(100.0, "lambda_success: paid once when C1 holds at touchdown", lo=0.0, hi=1e6,
                        paper=True)
    fail: float = _f(50.0, "lambda_fail: paid once when the episode ends without C1", lo=0.0, hi=1e6,
                     paper=True)
    fuel: float = _f(1.5e-4, "lambda_fuel, per (N / s of Isp) per step: at hover thrust it costs more "
                     "than position and angle can pay", lo=0.0, hi=1e6, paper=True)
    position: float = _f(35.0, "lambda_pos: max R_pos = 35/3 * sum 1/(sqrt(2 pi) sigma_i) = 0.102",
                         lo=0.0, hi=1e6, paper=True)
    position_sigma: tuple[float, float, float] = _f((100.0, 500.0, 100.0), "m, sigma_x, y, z",
                                                    lo=1e-6, hi=1e6, paper=True)
    velocity: float = _f(0.05, "lambda_vel: max 0.05 per step when flying straight at the pad",
                         lo=0.0, hi=1e6, paper=True)
    angle: float = _f(0.6, "lambda_angle: max 0.048 per step when upright", lo=0.0, hi=1e6, paper=True)
    angle_sigma_deg: tuple[float, float, float] = _f((5.0, 5.0, 5.0), "deg, sigma_phi, psi, gamma",
                                                     lo=1e-6, hi=1e6, paper=True)
    fail_by_reason: dict[str, float] = _f(
        {}, "end reason -> price paid instead of fail when an episode ends that way (e.g. "
        "{tilt_limit = 150}); empty = every failure pays fail")
    # -- tracking: velocity-field tracking (and the field the attitude target and the "field"
    #    observation read) --
    tracking: float = _f(0.0, "k_t, per (m/s of |v - v_track(r)|) per step, paid as a penalty",
                         lo=0.0, hi=1e3)
    tracking_reward: float = _f(0.0, "k_r, per step: bounded income k_r exp(-|v - v_track| / s(v_track))",
                                lo=0.0, hi=1e3)
    tracking_horizontal_weight: float = _f(
        1.0, "w: the error |v - v_track| counts horizontal m/s w times (sqrt(e_y^2 + w^2 |e_h|^2)); "
        "1 = isotropic", lo=0.0, hi=1e3)
    tracking_horizontal_ratio: float = _f(
        0.5, "c: the field's horizontal time constant = c * its vertical time to go", lo=0.01, hi=100.0)
    tracking_horizontal_cap: float = _f(
        0.25, "|v_h| <= cap |v_y| of the field: never flatter than ~76 deg from the horizontal",
        lo=0.0, hi=1e6)
    tracking_horizontal_cap_offset: float = _f(
        0.0, "m/s: the cap is cap (|v_y| - this); at the touchdown speed (1 m/s) the field is "
        "vertical at the pad, so a steep cap asks for no sideways touchdown (C1: < 1 m/s); 0 = "
        "cap |v_y|", lo=0.0, hi=100.0)
    # -- terminal: graded end state and touchdown bonus --
    terminal_velocity: float = _f(0.0, "c_v, per m/s of |v_T - (0, -v_td, 0)| when an episode ends",
                                  lo=0.0, hi=1e3)
    terminal_position: float = _f(0.0, "c_r, per m of horizontal miss |(x_T, z_T)| when an episode "
                                  "ends", lo=0.0, hi=1e3)
    touchdown_bonus: float = _f(0.0, "lambda_td: graded bonus at any touchdown", lo=0.0, hi=1e6)
    touchdown_bonus_speed_scale: float = _f(2.0, "m/s, sigma_v of that bonus (C1's vertical limit)",
                                            lo=1e-3, hi=1e3)
    touchdown_bonus_miss_scale: float = _f(10.0, "m, sigma_r of that bonus (C1's zone half-width)",
                                           lo=1e-3, hi=1e4)
    touchdown_horizontal_weight: float = _f(
        1.0, "w_td: the bonus and terminal_velocity count the sideways speed error w_td times; C1 "
        "allows 2 m/s down but 1 m/s sideways", lo=0.0, hi=1e3)
    # -- attitude --
    attitude_tilt: float = _f(0.0, "k_tilt, per rad of tilt per step, paid as a penalty", lo=0.0, hi=1e3)
    attitude_rate: float = _f(0.0, "k_rate, per rad/s of body rate |omega| per step, paid as a penalty",
                              lo=0.0, hi=1e3)
    attitude_target_time: float = _f(
        0.0, "s, tau_a > 0: tilt is measured from the field's thrust direction (v_track - v)/tau_a "
        "+ g y_hat instead of from the vertical; 0 = vertical", lo=0.0, hi=1e3)
    attitude_target_max_tilt_deg: float = _f(20.0, "that direction is kept within this of vertical",
                                             lo=0.0, hi=89.0)

    @property
    def uses_tracking_field(self) -> bool:
        """Whether any term on reads the field ``v_track`` (tracking, or attitude measured
        against the field's thrust direction): the step then computes it once for all."""
        attitude_on = self.attitude_tilt > 0.0 or self.attitude_rate > 0.0
        return (self.tracking > 0.0 or self.tracking_reward > 0.0
                or (attitude_on and self.attitude_target_time > 0.0))

    def __post_init__(self) -> None:
        validate(self)
        for reason, price in self.fail_by_reason.items():
            if reason not in FAILURE_REASONS:
                raise ValueError(f"reward.fail_by_reason: unknown end reason {reason!r}; "
                                 f"allowed: {', '.join(FAILURE_REASONS)}")
            require(f"reward.fail_by_reason[{reason}]", price, 0.0, 1e6)


@dataclass(frozen=True)
class LandingConfig:
    """Everything that defines the landing task.

    Attributes:
        observation: ``"extended"`` (default; magnitudes a controller needs), ``"paper"``
            (paper section 2.3.2's unit-vector state, SPEC section 7) or ``"field"``: the
            extended state plus the velocity error from the reward's tracking field
            ``v - v_track(r)`` (coarse and fine scale) and the offset of the body axis from
            the field's thrust direction (RewardParams; the errors Gaudet et al. 2020 hand
            their 6-DOF landing policy), so that a learner need not rebuild the field itself.
        dt: s, control period. The paper gives none; 0.1 s (10 Hz) resolves the ~1 s
            attitude dynamics and lets a touchdown speed be trimmed to ~1 m/s.
        substeps: RK4 steps per control period (1 is accurate to ~1e-6 m here; see tests).
        max_episode_steps: time limit applied by the registration and the vector env; 400
            steps = 40 s at 0.1 s, twice the 19.4-20.3 s minimum landing time (SPEC 11).
        vehicle, forces, aero, site: the physics (see :mod:`rocketland.physics`).
        initial: Table 2 ranges. success: C1. failure: early-termination limits.
        reward: reward constants.
        disturbances: wind, engine, vehicle, navigation and actuator errors, a wider start
            box, and domain randomisation over the named scenarios; all off by default
            (:mod:`rocketland.envs.disturbances`, ``docs/robustness.md``).
    """

    section: ClassVar[str] = "env_kwargs"

    observation: str = _f("extended", "the magnitudes a controller needs; 'paper' = the paper's "
                          "unit-vector state, 'field' = extended plus the tracking field's errors",
                          choices=OBSERVATION_MODES)
    dt: float = _f(0.1, "s, control period; the paper gives none: 10 Hz resolves the ~1 s attitude "
                   "dynamics and lets a touchdown speed be trimmed to ~1 m/s", lo=1e-3, hi=1.0)
    substeps: int = _f(1, "RK4 steps per control period: 1 is accurate to ~1e-6 m here (tests)", lo=1,
                       hi=100)
    max_episode_steps: int = _f(400, "time limit: 40 s at 0.1 s, twice the 19.4-20.3 s minimum landing "
                                "time (SPEC 11)", lo=1, hi=1_000_000)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    forces: ForceModel = field(default_factory=ForceModel)
    aero: AeroParams = field(default_factory=AeroParams)
    site: LaunchSite = field(default_factory=LaunchSite)
    initial: InitialStateRanges = field(default_factory=InitialStateRanges)
    success: SuccessCriteria = field(default_factory=SuccessCriteria)
    failure: FailureLimits = field(default_factory=FailureLimits)
    reward: RewardParams = field(default_factory=RewardParams)
    disturbances: Disturbances = field(default_factory=Disturbances)

    def __post_init__(self) -> None:
        validate(self)
        if not isinstance(self.disturbances, Disturbances):
            raise ValueError("disturbances must be a Disturbances or a dict of its fields")
        scales = {self.disturbances.initial_box_scale}
        if "initial" in self.disturbances.randomize.scenarios:
            from rocketland.envs.disturbances import LEVELS, scenario_disturbances

            scales |= {scenario_disturbances("initial", k).initial_box_scale for k in LEVELS}
        for scale in sorted(scales):
            try:
                self.initial.widened(scale)
            except ValueError as exc:
                raise ValueError(f"disturbances.initial_box_scale = {scale!r} widens the start box "
                                 f"beyond its bounds: {exc}") from exc
        require("initial.mass", self.initial.mass, self.vehicle.dry_mass, _bound(InitialStateRanges, "mass", "hi"),
                lo_open=True, why=" (above vehicle.dry_mass)")
        per_step = (f" rad/s with dt = {self.dt} s and substeps = {self.substeps} (at most "
                    f"{MAX_TURN_PER_STEP} rad per integration step)")
        rate = self.max_start_rate
        for i, w in enumerate(self.initial.angular_velocity):
            require(f"initial.angular_velocity[{i}]", w, -rate, rate, why=per_step)
        require("failure.max_angular_rate", self.failure.max_angular_rate,
                _bound(FailureLimits, "max_angular_rate", "lo"), MAX_TURN_PER_STEP / self.integration_step,
                why=per_step)

    @property
    def integration_step(self) -> float:
        """s, one RK4 step: ``dt / substeps``."""
        return self.dt / self.substeps

    @property
    def max_start_rate(self) -> float:
        """rad/s, the bound of each start body rate: ``START_MAX_RATE``, and at most
        ``MAX_TURN_PER_STEP`` rad per integration step."""
        return min(START_MAX_RATE, MAX_TURN_PER_STEP / self.integration_step)

    # keyword arguments accepted by the env constructors, besides whole sub-configs
    SHORTCUTS = {
        "drag": ("forces", "drag"),
        "earth_rotation": ("forces", "earth_rotation"),
        "gravity": ("forces", "gravity"),
        "gimbal_max_deg": ("vehicle", "gimbal_max_deg"),
        "dry_mass": ("vehicle", "dry_mass"),
    }

    @classmethod
    def from_kwargs(cls, **kwargs) -> LandingConfig:
        """Build a config from env keyword arguments.

        Accepts the top-level fields (``observation``, ``dt``, ...), whole sub-configs as
        dataclasses or dicts (``reward={"success": 200}``), a ``config=LandingConfig(...)``
        base, and the shortcuts ``drag``, ``earth_rotation``, ``gravity``,
        ``gimbal_max_deg``, ``dry_mass``. Anything else raises ``ValueError``.
        """
        base = kwargs.pop("config", None) or cls()
        if not isinstance(base, LandingConfig):
            raise ValueError(f"config must be a LandingConfig, got {type(base).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        top: dict = {}
        nested: dict[str, dict] = {}
        for key, value in kwargs.items():
            if key in cls.SHORTCUTS:
                group, name = cls.SHORTCUTS[key]
                nested.setdefault(group, {})[name] = value
            elif key in fields:
                default = getattr(base, key)
                if dataclasses.is_dataclass(default):
                    if isinstance(value, dict):
                        nested.setdefault(key, {}).update(value)
                    elif isinstance(value, type(default)):
                        top[key] = value
                    else:
                        raise ValueError(
                            f"{key} must be a {type(default).__name__} or a dict of its fields")
                else:
                    top[key] = value
            else:
                allowed = sorted(set(fields) | set(cls.SHORTCUTS) | {"config"})
                raise ValueError(f"unknown argument {key!r}; allowed: {', '.join(allowed)}")
        for group, changes in nested.items():
            current = top.get(group, getattr(base, group))
            changes = drop_retired(group, changes, getattr(type(current), "retired", {}))
            valid = {f.name for f in dataclasses.fields(current)}
            unknown = set(changes) - valid
            if unknown:
                raise ValueError(
                    f"unknown {group} field(s) {sorted(unknown)}; allowed: {', '.join(sorted(valid))}")
            changes = {k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()}
            try:
                top[group] = dataclasses.replace(current, **changes)
            except TypeError as exc:  # wrong type that the dataclass could not even compare
                raise ValueError(f"invalid {group} value: {exc}") from exc
        return dataclasses.replace(base, **top)

    def build_model(self):
        """The :class:`~rocketland.physics.RocketModel` this task flies."""
        from rocketland.physics import RocketModel

        return RocketModel(vehicle=self.vehicle, forces=self.forces, aero=self.aero, site=self.site)

    def to_dict(self) -> dict:
        """Plain-JSON form (for run records and policy files)."""
        return dataclasses.asdict(self)

    @property
    def landing_time_limit(self) -> float:
        return self.dt * self.max_episode_steps
