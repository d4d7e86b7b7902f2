"""``rocketland/RocketLanding-v0``: the paper's powered-landing task as a Gymnasium env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rocketland.envs import compiled
from rocketland.envs.config import LandingConfig
from rocketland.envs.disturbances import DisturbanceBatch
from rocketland.envs.reward import TERM_NAMES
from rocketland.envs.task import ACTION_DIM, END_REASONS, LandingTask, validate_actions


class RocketLandingEnv(gym.Env):
    """Powered landing of a reusable first stage in 6 DOF (Li et al., Aerospace 2023).

    ## Description
    A 35 t first stage starts its landing burn 2.5 km above the pad, falling at 230 m/s, up to
    500 m off to the side. Its single engine throttles between 250 and 750 kN (it stays lit)
    and gimbals by up to 10 deg in two axes; the gimbal is the only source of torque, so the
    attitude, and through it the direction of thrust, must be steered by the engine itself.
    The simulator integrates the 6-DOF rigid-body equations with J2 gravity, US-1976
    atmospheric drag and Earth's rotation (centrifugal and Coriolis) in the rotating launch
    frame (:mod:`rocketland.physics`; ``docs/model.md``).

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: ``[a1, a2, a3]`` with ``|T| = (Tmax-Tmin)/2 a1 +
    (Tmax+Tmin)/2``, gimbal ``delta_y = delta_max a2``, ``delta_z = delta_max a3`` (paper
    2.3.1). Values outside the box are clipped; NaN/inf or a wrong shape raise ``ValueError``.
    Positive ``a2`` turns the nose towards -x (pitch phi increases), positive ``a3`` towards
    -z (yaw psi decreases) when upright.

    ## Observation Space
    ``observation="extended"`` (default), ``Box(-10, 10, (24,))``: position / (500, 2500,
    500) m, velocity / (50, 250, 50) m/s, the tail direction (body x axis in launch axes, 3),
    sin and cos of roll, body rates / 0.5 rad/s, propellant fraction left, previous action,
    and position / (20, 50, 20) m and velocity / (2, 5, 2) m/s again (fine scales for the
    last seconds; they saturate at +-10 far out). Everything is clipped to +-10.
    ``observation="paper"``, ``Box(-1, 1, (14,))``: paper 2.3.2's ``[r/|r|, v/|v|,
    sin theta_v, sin(phi+90), sin psi, sin gamma, cos gamma, a_prev]``: unit vectors only, no
    altitude, speed, rates or mass (SPEC section 7).

    ## Rewards
    ``R_success + R_fail + R_fuel + R_pos + R_vel + R_angle`` (paper 2.3.3), each term in
    ``info["reward_terms"]``; constants in :class:`~rocketland.envs.config.RewardParams`.

    ## Starting State
    Paper Table 2: x, z uniform in [-500, 500] m, y = 2500 m; vx, vz in [-5, 5] m/s,
    vy = -230 m/s; pitch phi in [-95, -85] deg, yaw psi in [-5, 5] deg, roll 0; body rates 0;
    mass 35,000 kg. ``reset(options={"initial_state": {...}})`` sets an exact state with the
    keys ``position``, ``velocity`` (launch frame, m, m/s), ``euler_deg`` ([phi, psi, gamma]),
    ``angular_velocity`` (body, rad/s), ``mass`` (kg).

    ## Episode End
    Terminates at touchdown, located inside the step where the centre of mass crosses y = 0
    (so the landing point and speed are not a step late); success under C1 (|x|, |z| <= 10 m,
    vertical speed < 2 m/s, horizontal < 1 m/s, attitude errors <= 10 deg) is
    ``info["success"]``, the stricter +-5 m zone ``info["success_5m"]``. Also terminates, as a
    failure, on tilting beyond 45 deg, body rates beyond 2 rad/s, leaving the region (|x| or
    |z| > 1500 m, y > 3500 m), or running out of propellant; ``info["end_reason"]`` names it.
    Should the integrated state ever diverge (non-finite, or beyond the numerical envelope of
    :func:`~rocketland.envs.task.diverged`), the episode ends as ``"non_finite_state"`` with the
    last finite state and a finite observation; the landing judgement never sees it. Starts
    outside the physical start bounds (:mod:`rocketland.envs.config`, ``START_MAX_*``) are
    refused. Stepping a terminated episode raises ``RuntimeError`` until ``reset()``.
    The registration truncates at 400 steps (40 s at dt = 0.1 s).

    ## Arguments
    ``gymnasium.make("rocketland/RocketLanding-v0", observation="extended", drag=True,
    earth_rotation=True, gravity="j2", dt=0.1, reward={...}, vehicle={...}, ...)``: any field
    of :class:`~rocketland.envs.config.LandingConfig` (sub-configs as dicts), or
    ``config=LandingConfig(...)``. Unknown or invalid arguments raise ``ValueError``.
    ``render_mode="rgb_array"`` draws a 3-D view of the rocket, its thrust and its track.

    Every step's ``info["state"]`` reports the true state under the ``initial_state`` keys.

    ``disturbances={...}`` switches on wind, engine, vehicle, navigation and actuator errors, a
    wider start box, or domain randomisation (:mod:`rocketland.envs.disturbances`; all off by
    default). With any of them on, ``info["estimate"]`` is the state as a controller sees it
    (navigation errors added), the observation is built from it, ``info["true_mass"]`` is the
    rocket's mass (``info["state"]["mass"]`` stays the nominal model's, dry mass plus
    propellant left, which a dry-mass error does not change), and every step runs through
    the batched task.

    A step on which the episode goes on or ends in the air is one compiled call
    (:mod:`rocketland.envs.compiled`); a touchdown step runs through the batched
    :class:`~rocketland.envs.task.LandingTask`. Transitions equal the task's and the vector
    env's (tested bit for bit).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        self.config = LandingConfig.from_kwargs(**kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        self.render_mode = render_mode
        self.task = LandingTask(self.config)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.config.dt))}
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        bound = self.task.obs_bound
        self.observation_space = spaces.Box(-bound, bound, (self.task.obs_dim,), np.float32)
        self._params = self.task.model.params
        self._constants = compiled.pack_constants(self.config, float(bound))
        # with disturbances on, every step goes through the task (same transitions, slower)
        self._compiled = not self.config.disturbances.on
        self._dist = (DisturbanceBatch(self.config, 1, self._params)
                      if self.config.disturbances.on else None)
        self._state: np.ndarray | None = None  # (1, 14)
        self._ended = ""  # end reason once the episode has terminated
        self._prev_action = np.zeros((1, ACTION_DIM))
        self._steps = 0
        self._propellant_used = 0.0
        self._track: list[np.ndarray] = []
        self._last_thrust = np.zeros(3)

    @property
    def physics_state(self) -> np.ndarray:
        """The 14-number physics state (see :mod:`rocketland.physics.kernels`), a copy."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state[0].copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"initial_state"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: ['initial_state']")
        # the episode's disturbances are drawn first, as in the vector env
        scale = 1.0 if self._dist is None else self._dist.begin(0, self.np_random)
        if "initial_state" in options:
            state = self.task.state_from_dict(options["initial_state"])
        else:
            state = self.task.sample_start(self.np_random, scale)[0]
        self._state = state[None, :]
        self._start_mass = float(state[13])
        self._prev_action = np.zeros((1, ACTION_DIM))
        self._steps = 0
        self._ended = ""
        self._track = [state[0:3].copy()]
        if not self._compiled:
            return self._observe(self._state)[0], self._info()
        obs = np.empty(self.task.obs_dim, dtype=np.float32)
        euler_deg = np.empty(3)
        compiled.observe_reset(state, self._constants, obs, euler_deg)
        return obs, self._fast_info(state, euler_deg)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError(f"the episode has ended ({self._ended}); call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            a = validate_actions(action, 1)[0]  # (1, 3) is accepted; other shapes raise
        if not self._compiled:
            if not np.all(np.isfinite(a)):
                raise ValueError("action must be finite (no NaN or inf); allowed range [-1, 1]")
            return self._task_step(a)
        state = self._state[0]
        nxt = np.empty(14)
        obs = np.empty(self.task.obs_dim, dtype=np.float32)
        terms = np.empty(len(TERM_NAMES))
        euler_deg = np.empty(3)
        code = compiled.step_single(state, a, self._steps, self._params, self._constants,
                                       nxt, obs, terms, euler_deg)
        if code == compiled.INVALID_ACTION:
            raise ValueError("action must be finite (no NaN or inf); allowed range [-1, 1]")
        if code == compiled.NEEDS_TASK:
            return self._task_step(a)
        mass_before = state[13]
        self._state = nxt[None, :]
        self._prev_action = np.clip(a, -1.0, 1.0)[None, :]
        self._steps += 1
        if self.render_mode is not None:
            self._track.append(nxt[0:3].copy())
            self._last_thrust = self.config.vehicle.action_to_control(self._prev_action[0])
        values = terms.tolist()
        info = self._fast_info(nxt, euler_deg)
        info["reward_terms"] = dict(zip(TERM_NAMES, values, strict=True))
        info["propellant_used_step"] = float(mass_before - nxt[13])
        if code != compiled.FLYING:  # an end in the air (a touchdown goes through the task)
            info.update(self._episode_outcome(False, False, code))
            self._ended = info["end_reason"]
        return obs, sum(values), code != compiled.FLYING, False, info

    def _task_step(self, a: np.ndarray):
        """The step through the batched task (a touchdown, a diverged state, a tilt at the
        limit; every step with disturbances on)."""
        a = a[None, :]
        mass_before = self._state[0, 13]
        nxt, reward, terms, terminated, outcome = self.task.step(self._state, a, np.array([self._steps]),
                                                                 self._dist)
        self._state = nxt
        self._prev_action = np.clip(a, -1.0, 1.0)
        self._steps += 1
        self._track.append(nxt[0, 0:3].copy())
        self._last_thrust = self.config.vehicle.action_to_control(self._prev_action[0])
        obs = self._observe(nxt, outcome["euler"])[0]
        info = self._info()
        info["reward_terms"] = {k: float(v[0]) for k, v in terms.items()}
        info["propellant_used_step"] = float(mass_before - nxt[0, 13])
        if terminated[0]:
            info.update(self._episode_outcome(outcome["success"][0], outcome["success_5m"][0],
                                              outcome["end_reason"][0]))
            self._ended = info["end_reason"]
        return obs, float(reward[0]), bool(terminated[0]), False, info

    def _fast_info(self, state: np.ndarray, euler_deg: np.ndarray) -> dict:
        """:meth:`_info` from a state (14,) and its Euler angles (deg), without the batched
        conversions."""
        return {"state": {"position": state[0:3].copy(), "velocity": state[3:6].copy(),
                          "euler_deg": euler_deg, "angular_velocity": state[10:13].copy(),
                          "mass": float(state[13])},
                "time": self._steps * self.config.dt,
                "propellant_used": float(self._start_mass - state[13])}

    def _observe(self, states: np.ndarray, euler: np.ndarray | None = None) -> np.ndarray:
        """Observation (1, obs_dim): with navigation errors on, of what the sensors report."""
        if self._dist is not None and "navigation" in self._dist.models:
            return self.task.observe(self._dist.estimate(states, np.array([self._steps])), self._prev_action)
        return self.task.observe(states, self._prev_action, euler)

    def _info(self) -> dict:
        info = self._state_info(self._state)
        out = {"state": info, "time": self._steps * self.config.dt,
               "propellant_used": float(self._start_mass - self._state[0, 13])}
        if self._dist is not None:
            # the controllers' view (navigation errors) in "estimate"; "mass" in both is the
            # nominal model's (dry mass + propellant left), the rocket's own in "true_mass"
            out["estimate"] = self._state_info(self._dist.estimate(self._state, np.array([self._steps])))
            out["true_mass"] = float(self._dist.true_mass(self._state)[0])
        return out

    def _state_info(self, states: np.ndarray) -> dict:
        s = self.task.state_dict(states)
        info = {key: value[0] for key, value in s.items()}
        info["mass"] = float(info["mass"])
        return info

    def _episode_outcome(self, success, success_5m, end_code) -> dict:
        """What ``info`` adds on the step that ends an episode (the state is the last one)."""
        st = self._state[0]
        return {
            "success": bool(success),
            "success_5m": bool(success_5m),
            "end_reason": END_REASONS[int(end_code)],
            "landing_point": np.array([st[0], st[2]]),
            "touchdown_velocity": st[3:6].copy(),
        }

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from rocketland.envs.render import render_rgb

        return render_rgb(self.physics_state, np.asarray(self._track), self._last_thrust, self.config)
