"""The landing task on N rockets at once: start states, observation, reward, episode end.

Both :class:`~rocketland.envs.landing.RocketLandingEnv` (N = 1) and
:class:`~rocketland.envs.vector.RocketLandingVectorEnv` run on this one implementation, which
is why their transitions are identical.
"""

from __future__ import annotations

import numpy as np

from rocketland.envs import reward
from rocketland.envs.config import (
    END_REASONS,
    LOW_START_DECELERATION,
    START_MAX_ALTITUDE,
    START_MAX_ANGLE_DEG,
    START_MAX_HORIZONTAL,
    START_MAX_SPEED,
    LandingConfig,
)
from rocketland.envs.reward import unit_rows, velocity_target_cosine
from rocketland.physics import initial_state
from rocketland.physics.dynamics import pack_state
from rocketland.physics.frames import quat_to_euler, quat_to_matrix

ACTION_DIM = 3
EXTENDED_OBS_DIM = 24
PAPER_OBS_DIM = 14
FIELD_OBS_DIM = EXTENDED_OBS_DIM + 9
FIELD_ERROR_SCALE = 20.0  # m/s, coarse scale of v - v_track (fine scale: FINE_VELOCITY_SCALE)
ATTITUDE_ERROR_SCALE = 0.1  # of the unit-vector difference, ~6 deg
# scales of the extended observation (see observe_extended)
POSITION_SCALE = np.array([500.0, 2500.0, 500.0])
VELOCITY_SCALE = np.array([50.0, 250.0, 50.0])
RATE_SCALE = 0.5  # rad/s
# fine-scale copies for the last seconds, where the coarse ones above vary by ~1e-2: a 10 m
# zone is 0.02 of POSITION_SCALE, C1's 1 m/s 0.02 of VELOCITY_SCALE (clipped at OBS_BOUND)
FINE_POSITION_SCALE = np.array([20.0, 50.0, 20.0])  # m
FINE_VELOCITY_SCALE = np.array([2.0, 5.0, 2.0])  # m/s
OBS_BOUND = 10.0
# the numerical envelope: an integrated state beyond it (or non-finite) has diverged, and the
# episode ends with "non_finite_state" (no landing rocket is within orders of magnitude of it)
ENVELOPE_POSITION = 1e8  # m, each position component
ENVELOPE_VELOCITY = 1e6  # m/s, each velocity component
ENVELOPE_RATE = 1e4  # rad/s, each body rate
STATE_KEYS = ("position", "velocity", "euler_deg", "angular_velocity", "mass")

def diverged(states: np.ndarray) -> np.ndarray:
    """(N,) bool: which (N, 14) states are non-finite or beyond the numerical envelope."""
    with np.errstate(invalid="ignore"):
        bad = ~np.all(np.isfinite(states), axis=1)
        bad |= np.max(np.abs(states[:, 0:3]), axis=1) > ENVELOPE_POSITION
        bad |= np.max(np.abs(states[:, 3:6]), axis=1) > ENVELOPE_VELOCITY
        bad |= np.max(np.abs(states[:, 10:13]), axis=1) > ENVELOPE_RATE
    return bad


def validate_actions(actions, n: int) -> np.ndarray:
    """Shape (n, 3), finite. Values outside [-1, 1] are clipped later (documented)."""
    a = np.asarray(actions, dtype=np.float64)
    if a.shape == (ACTION_DIM,) and n == 1:
        a = a[None, :]
    if a.shape != (n, ACTION_DIM):
        expected = f"({ACTION_DIM},)" if n == 1 else f"({n}, {ACTION_DIM})"
        raise ValueError(f"action must have shape {expected}, got {np.shape(actions)}")
    if not np.all(np.isfinite(a)):
        raise ValueError("action must be finite (no NaN or inf); allowed range [-1, 1]")
    return a


class LandingTask:
    """Batched task logic. Stateless apart from the config and the model it builds."""

    def __init__(self, config: LandingConfig):
        self.config = config
        self.model = config.build_model()
        self.obs_dim = {"extended": EXTENDED_OBS_DIM, "paper": PAPER_OBS_DIM,
                        "field": FIELD_OBS_DIM}[config.observation]
        self.obs_bound = 1.0 if config.observation == "paper" else OBS_BOUND
        self._lows, self._highs = config.initial.lows_highs()
        self._propellant = config.initial.mass - config.vehicle.dry_mass

    # -- start states -----------------------------------------------------------------------------
    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """One Table-2 start state; the random draws, in order: x, z, vx, vz, phi, psi (then,
        only with ``low_start_fraction > 0``: the coin, height and speed factor of a low start)."""
        return self.sample_start(rng)[0]

    def sample_start(self, rng: np.random.Generator, box_scale: float = 1.0) -> tuple[np.ndarray, bool]:
        """:meth:`sample_initial_state` and whether it is a curriculum (low) start;
        ``box_scale`` widens the six ranges about their centres (the "initial" disturbance)."""
        lows, highs = self._lows, self._highs
        if box_scale != 1.0:
            centre, half = 0.5 * (lows + highs), 0.5 * (highs - lows)
            lows, highs = centre - box_scale * half, centre + box_scale * half
        # rng.uniform(lows, highs) draws low + (high - low) * u from the same doubles u; this
        # form skips its broadcasting (30 us a call), a third of a reset (tested equal)
        x, z, vx, vz, phi, psi = lows + (highs - lows) * rng.random(6)
        init = self.config.initial
        y, vy = init.altitude, init.vy
        low = bool(init.low_start_fraction > 0.0 and rng.uniform() < init.low_start_fraction)
        if low:
            y = rng.uniform(*init.low_start_altitude)
            x, z = x * y / init.altitude, z * y / init.altitude
            vy = -rng.uniform(*init.low_start_speed_factor) * np.sqrt(2.0 * LOW_START_DECELERATION * y)
        # the box and the config are checked: initial_state's packing without its checks
        state = pack_state((x, y, z), (vx, vy, vz), (phi, psi, init.roll_deg), init.angular_velocity,
                           init.mass)
        return state, low

    def state_from_dict(self, spec: dict) -> np.ndarray:
        """A start state from ``{"position", "velocity", "euler_deg", "angular_velocity",
        "mass"}`` (position and velocity required)."""
        if not isinstance(spec, dict):
            raise ValueError("options['initial_state'] must be a dict")
        unknown = set(spec) - set(STATE_KEYS)
        if unknown:
            raise ValueError(f"unknown initial_state key(s) {sorted(unknown)}; allowed: {STATE_KEYS}")
        for key in ("position", "velocity"):
            if key not in spec:
                raise ValueError(f"initial_state needs '{key}' (launch frame, [x, y, z])")
        init = self.config.initial
        try:
            mass = float(spec.get("mass", init.mass))
        except (TypeError, ValueError):
            raise ValueError(f"initial_state mass must be a number of kg, got {spec.get('mass')!r}") from None
        if not np.isfinite(mass) or not self.config.vehicle.dry_mass < mass <= 1e7:
            raise ValueError(
                f"initial_state mass must be in ({self.config.vehicle.dry_mass}, 1e7] kg, got {mass}")
        values = {"position": spec["position"], "velocity": spec["velocity"],
                  "euler_deg": spec.get("euler_deg", (-90.0, 0.0, init.roll_deg)),
                  "angular_velocity": spec.get("angular_velocity", (0.0, 0.0, 0.0))}
        for key, value in values.items():
            try:
                values[key] = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"initial_state {key} must be 3 numbers, got {value!r}") from None
        x = initial_state(values["position"], values["velocity"], euler_deg=values["euler_deg"],
                          angular_velocity=values["angular_velocity"], mass=mass)
        if not 0.0 < x[1] <= START_MAX_ALTITUDE:
            raise ValueError(f"initial_state position y must be in (0, {START_MAX_ALTITUDE:g}] m "
                             f"(above the pad), got {x[1]}")
        rate = self.config.max_start_rate
        for key, bound, unit, index in (("position", START_MAX_HORIZONTAL, "m", (0, 2)),
                                        ("velocity", START_MAX_SPEED, "m/s", (0, 1, 2)),
                                        ("euler_deg", START_MAX_ANGLE_DEG, "deg", (0, 1, 2)),
                                        ("angular_velocity", rate, "rad/s", (0, 1, 2))):
            for i in index:
                v = float(values[key][i])
                if not -bound <= v <= bound:
                    raise ValueError(f"initial_state {key}[{i}] must be in [{-bound:g}, {bound:g}] "
                                     f"{unit}, got {v!r}")
        return x

    # -- observation --------------------------------------------------------------------------------
    def observe(self, states: np.ndarray, prev_actions: np.ndarray,
                euler: np.ndarray | None = None) -> np.ndarray:
        """Observations of ``states``; ``euler`` (rad, from :meth:`step`'s outcome) saves
        recomputing the Euler angles of the same states."""
        if euler is None:
            euler = quat_to_euler(states[:, 6:10])
        if self.config.observation == "extended":
            obs = self.observe_extended(states, prev_actions, euler)
        elif self.config.observation == "field":
            obs = np.concatenate([self.observe_extended(states, prev_actions, euler),
                                  self.observe_field_errors(states)], axis=1)
        else:
            obs = self.observe_paper(states, prev_actions, euler)
        return np.clip(obs, -self.obs_bound, self.obs_bound).astype(np.float32)

    def observe_extended(self, states, prev_actions, euler):
        """Scaled position and velocity, tail direction (body x in launch axes), roll as
        (sin, cos), scaled body rates, propellant fraction left, previous action, then the
        position and velocity again on the fine scales (saturating at +-10 far out)."""
        rot = quat_to_matrix(states[:, 6:10])
        roll = euler[:, 2]
        return np.concatenate([
            states[:, 0:3] / POSITION_SCALE,
            states[:, 3:6] / VELOCITY_SCALE,
            rot[:, :, 0],
            np.sin(roll)[:, None],
            np.cos(roll)[:, None],
            states[:, 10:13] / RATE_SCALE,
            ((states[:, 13] - self.config.vehicle.dry_mass) / self._propellant)[:, None],
            prev_actions,
            states[:, 0:3] / FINE_POSITION_SCALE,
            states[:, 3:6] / FINE_VELOCITY_SCALE,
        ], axis=1)

    def observe_field_errors(self, states):
        """``v - v_track(r)`` on the coarse and the fine scale, then the thrust direction the
        field asks for (:meth:`attitude_target`, with ``tau_a`` = ``attitude_target_time`` or
        2 s when that is 0) minus the body's nose direction, all in launch axes."""
        v_track = self.tracking_velocity(states)
        error = states[:, 3:6] - v_track
        nose = -quat_to_matrix(states[:, 6:10])[:, :, 0]
        target = self.attitude_target(states, v_track,
                                      self.config.reward.attitude_target_time or 2.0)
        return np.concatenate([error / FIELD_ERROR_SCALE, error / FINE_VELOCITY_SCALE,
                               (target - nose) / ATTITUDE_ERROR_SCALE], axis=1)

    def observe_paper(self, states, prev_actions, euler):
        """Paper section 2.3.2: ``[r/|r|, v/|v|, sin theta_v, sin(phi+90), sin psi, sin gamma,
        cos gamma, a_prev]`` (14 numbers). The paper prints ``cos psi`` where its text says the
        roll needs sine and cosine; ``cos gamma`` is used (SPEC section 7)."""
        r, v = states[:, 0:3], states[:, 3:6]
        cos_tv = velocity_target_cosine(r, v)
        sin_tv = np.sqrt(np.clip(1.0 - cos_tv**2, 0.0, 1.0))
        return np.concatenate([
            unit_rows(r), unit_rows(v), sin_tv[:, None],
            np.sin(euler[:, 0] + np.pi / 2)[:, None], np.sin(euler[:, 1])[:, None],
            np.sin(euler[:, 2])[:, None], np.cos(euler[:, 2])[:, None],
            prev_actions,
        ], axis=1)

    # -- dynamics + reward + termination ---------------------------------------------------------------
    def step(self, states: np.ndarray, actions: np.ndarray, steps_done: np.ndarray | None = None,
             disturbances=None):
        """Advance N rockets one control period; ``steps_done`` counts the periods already
        flown in each episode (for ``FailureLimits.max_flight_time``, and the disturbances'
        noise). ``disturbances``: a :class:`~rocketland.envs.disturbances.DisturbanceBatch`
        for these rockets, or None (none: the nominal task).

        Returns ``(next_states, reward, terms, terminated, outcome)``; ``terms`` maps each
        reward term (:data:`rocketland.envs.reward.TERMS`) to an (N,) array (they sum to
        ``reward``); ``outcome`` holds
        ``success``, ``success_5m`` and ``end_reason`` (index into :data:`END_REASONS`) arrays
        plus ``burn_fraction`` (the share of the period flown before touchdown) and ``euler``
        (rad, of ``next_states``, for :meth:`observe`).
        """
        cfg = self.config
        n = states.shape[0]
        actions = np.clip(actions, -1.0, 1.0)
        controls = np.ascontiguousarray(cfg.vehicle.action_to_control(actions))
        nxt = np.empty_like(states)
        params = None
        if disturbances is not None:
            controls = disturbances.controls(controls, steps_done)
            params = disturbances.step_params(states, steps_done)
        if params is None:
            self.model.step_unchecked(states, controls, cfg.dt, cfg.substeps, nxt)
        else:
            self.model.step_rows_unchecked(states, controls, cfg.dt, cfg.substeps, params, nxt)
        # a diverged step keeps the last finite state; the episode ends "non_finite_state"
        bad = diverged(nxt)
        burn_fraction = np.ones(n)
        if np.any(bad):
            nxt[bad] = states[bad]
            burn_fraction[bad] = 0.0

        touchdown = (nxt[:, 1] <= 0.0) & ~bad
        if np.any(touchdown):
            idx = np.flatnonzero(touchdown)
            nxt[idx], burn_fraction[idx] = self._touchdown_states(
                states[idx], nxt[idx], controls[idx], None if params is None else params[idx])

        euler = quat_to_euler(nxt[:, 6:10])
        euler_deg = np.degrees(euler)
        success, success_5m, landing_reason = self._judge_landing(nxt, euler_deg)
        end_reason = np.zeros(n, dtype=np.int64)
        end_reason[touchdown] = landing_reason[touchdown]
        flying = ~touchdown
        lim = cfg.failure
        tilt = np.maximum(np.abs(euler_deg[:, 0] + 90.0), np.abs(euler_deg[:, 1]))
        checks = (
            ("out_of_propellant", nxt[:, 13] <= cfg.vehicle.dry_mass + 1e-9),
            ("tumbling", np.max(np.abs(nxt[:, 10:13]), axis=1) > lim.max_angular_rate),
            ("out_of_bounds", (np.maximum(np.abs(nxt[:, 0]), np.abs(nxt[:, 2])) > lim.max_horizontal_distance)
             | (nxt[:, 1] > lim.max_altitude)),
            ("tilt_limit", tilt > lim.max_tilt_deg),
        )
        if np.isfinite(lim.max_flight_time) and steps_done is not None:
            overtime = (np.asarray(steps_done) + 1) * cfg.dt >= lim.max_flight_time - 1e-9
            checks = (("flight_time_limit", overtime), *checks)
        for name, failed in checks:  # the last listed wins when several hold
            end_reason[flying & failed] = END_REASONS.index(name)
        end_reason[bad] = END_REASONS.index("non_finite_state")
        terminated = end_reason != 0
        success &= touchdown

        rw = cfg.reward
        terms = reward.reward_terms(
            rw, states=nxt, euler_deg=euler_deg, thrust=controls[:, 0] * burn_fraction,
            isp=cfg.vehicle.isp, success=success, terminated=terminated, touchdown=touchdown,
            end_reason=end_reason, v_track=self.tracking_velocity(nxt) if rw.uses_tracking_field else None)
        total = sum(terms.values())
        outcome = {"success": success, "success_5m": success_5m & touchdown, "end_reason": end_reason,
                   "burn_fraction": burn_fraction, "euler": euler}
        return nxt, total, terms, terminated, outcome

    def _touchdown_states(self, before, after, controls, params=None):
        """Locate the y = 0 crossing inside the step and integrate exactly to it.

        A cubic Hermite fit of y(t) through both ends (values and vertical speeds) gives the
        first guess; one RK4 step of that length from the start of the period, then a Newton
        correction on y, puts the crossing within millimetres."""
        dt = self.config.dt
        y0, y1 = before[:, 1], after[:, 1]
        d0, d1 = before[:, 4] * dt, after[:, 4] * dt
        lo, hi = np.zeros_like(y0), np.ones_like(y0)
        for _ in range(40):  # bisection on the Hermite cubic (monotone enough near the ground)
            s = 0.5 * (lo + hi)
            s2, s3 = s * s, s * s * s
            y = (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * d0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * d1
            above = y > 0
            lo = np.where(above, s, lo)
            hi = np.where(above, hi, s)
        s = 0.5 * (lo + hi)
        for _ in range(2):
            state = self._partial_step(before, controls, s * dt, params)
            vy = np.minimum(state[:, 4], -1e-6)
            s = np.clip(s - state[:, 1] / (vy * dt), 1e-9, 1.0)
        state = self._partial_step(before, controls, s * dt, params)
        return state, s

    def _partial_step(self, states, controls, durations, params=None):
        out = np.empty_like(states)
        for i in range(states.shape[0]):  # touchdowns are rare: one call per touching rocket
            if params is None:
                self.model.step_unchecked(states[i:i + 1], controls[i:i + 1], float(durations[i]),
                                          self.config.substeps, out[i:i + 1])
            else:
                self.model.step_rows_unchecked(states[i:i + 1], controls[i:i + 1], float(durations[i]),
                                               self.config.substeps, params[i:i + 1], out[i:i + 1])
        return out

    def _judge_landing(self, states, euler_deg):
        crit = self.config.success
        x, z = states[:, 0], states[:, 2]
        in_zone = (np.abs(x) <= crit.zone_half_width) & (np.abs(z) <= crit.zone_half_width)
        in_strict = (np.abs(x) <= crit.zone_half_width_strict) & (np.abs(z) <= crit.zone_half_width_strict)
        slow = (np.abs(states[:, 4]) < crit.max_vertical_speed) & (
            np.hypot(states[:, 3], states[:, 5]) < crit.max_horizontal_speed)
        attitude_error = np.abs(euler_deg - np.array([-90.0, 0.0, 0.0]))
        attitude_error[:, 0] = np.abs((euler_deg[:, 0] + 90.0 + 180.0) % 360.0 - 180.0)
        upright = np.all(attitude_error <= crit.max_attitude_error_deg, axis=1)
        success = in_zone & slow & upright
        reason = np.full(states.shape[0], END_REASONS.index("landed"))
        reason[~upright] = END_REASONS.index("landed_tilted")
        reason[~in_zone] = END_REASONS.index("landed_outside_zone")
        reason[~slow] = END_REASONS.index("landed_too_fast")
        return success, success & in_strict, reason

    def tracking_velocity(self, states: np.ndarray) -> np.ndarray:
        """The reward's field ``v_track(r)`` at ``states`` (:func:`rocketland.envs.reward.tracking_velocity`)."""
        return reward.tracking_velocity(states, self.config.reward)

    def attitude_target(self, states: np.ndarray, v_track: np.ndarray | None = None,
                        time_constant: float | None = None) -> np.ndarray:
        """The field's thrust direction (:func:`rocketland.envs.reward.attitude_target`)."""
        return reward.attitude_target(states, v_track, self.config.reward, time_constant)

    # -- reporting ------------------------------------------------------------------------------------
    @staticmethod
    def state_dict(states: np.ndarray) -> dict[str, np.ndarray]:
        """The true state(s) under the ``initial_state`` keys (arrays with a leading N)."""
        return {
            "position": states[:, 0:3].copy(),
            "velocity": states[:, 3:6].copy(),
            "euler_deg": np.degrees(quat_to_euler(states[:, 6:10])),
            "angular_velocity": states[:, 10:13].copy(),
            "mass": states[:, 13].copy(),
        }
