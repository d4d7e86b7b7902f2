"""Export a deployable policy to a self-contained ONNX model for flight software.

The model maps the env observation (``obs``, float32 ``[N, obs_dim]``, exactly what
``env.step`` returns) to the env action (``action``, float32 ``[N, act_dim]``): the policy's
acting rule and its action scaling are in the graph, nothing else is needed to run it. For the
rocket landing env a second output, ``control``, gives the same action in engine units
(thrust in N, the two gimbal angles in rad), clipped to the engine's limits as the simulator
does. A JSON sidecar (``MODEL.onnx.json``) describes the observation layout field by field
with its units and scales, the outputs, the control period, and one recorded observation with
the action torch gives for it; ``examples/onnx_policy.py`` runs a model with onnxruntime and
numpy alone.

>>> from rocketland.export_onnx import export_onnx, OnnxPolicy           # doctest: +SKIP
>>> export_onnx("src/rocketland/policies/ppo.json", "ppo.onnx")          # doctest: +SKIP
>>> OnnxPolicy("sd3.onnx")(obs)   # obs [N, 24] -> actions [N, 3]        # doctest: +SKIP

Which policies: any single-actor policy (DDPG, TD3; a policy whose network is called
``actor``), and SD3 with either acting rule: ``first_actor`` exports actor 1 alone,
``higher_critic`` bakes SD3's rule into the graph (both actors and both critics, the action
of the pair whose own critic values it higher, ``Where`` on ``Q1 >= Q2``). A policy object
that defines ``torch_normalized(obs) -> action in [-1, 1]`` (a torch function) is exported
through it, so a new policy kind needs only that method.
"""

from __future__ import annotations

import hashlib
import io
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rocketland.io import atomic_write_bytes, atomic_write_json

ONNX_SIDECAR_FORMAT = "rocketland-onnx/1"
MIN_OPSET = 17
DEFAULT_OPSET = 17
PARITY_TOLERANCE = 1e-5  # max |onnxruntime - torch| the export checks before it writes
PARITY_OBSERVATIONS = 10_240  # recorded in flight (recorded_observations), checked at export
INPUT_NAME, OUTPUT_NAME, CONTROL_NAME = "obs", "action", "control"


# ---------------------------------------------------------------------------------------------
# which file

def resolve_policy_path(spec: str | Path) -> Path:
    """A policy file from ``spec``: a ``policy.json``, its ``.safetensors``, the run directory
    holding ``policy.json``, or the name of a shipped policy (``ppo``, ``sd3-dagger``,
    ``td3-dagger``, ``ddpg-dagger``)."""
    path = Path(spec)
    if path.is_dir():
        path = path / "policy.json"
    elif path.suffix == ".safetensors":
        path = path.with_suffix(".json")
    if path.exists():
        return path
    from importlib import resources

    shipped = Path(str(resources.files("rocketland") / "policies"))
    if path.suffix == "" and "/" not in str(spec) and (shipped / f"{spec}.json").exists():
        return shipped / f"{spec}.json"
    names = sorted(p.stem for p in shipped.glob("*.json")) if shipped.exists() else []
    raise FileNotFoundError(f"--policy {spec}: no such policy file (a policy.json, its run "
                            f"directory, or a shipped name: {', '.join(names)})")


def sidecar_path(model_path: str | Path) -> Path:
    """``MODEL.onnx`` -> ``MODEL.onnx.json``."""
    model_path = Path(model_path)
    return model_path.with_name(model_path.name + ".json")


# ---------------------------------------------------------------------------------------------
# the graph

def _policy_function(policy: Any):
    """``f(obs tensor) -> action in [-1, 1]`` (torch, traceable) of a loaded policy."""
    custom = getattr(policy, "torch_normalized", None)
    if callable(custom):
        return custom
    nets = getattr(policy, "nets", {})
    algo = getattr(policy, "algo", None)
    if algo == "sd3":
        from rocketland.agents.config import SD3_ACTION_SELECTIONS
        from rocketland.agents.core import sd3_select_action

        rule = policy.action_selection
        if rule not in SD3_ACTION_SELECTIONS:
            raise ValueError(f"action_selection must be one of {SD3_ACTION_SELECTIONS}, got {rule!r}")
        actors, critics = [nets["actor1"], nets["actor2"]], [nets["critic1"], nets["critic2"]]
        return lambda obs: sd3_select_action(actors, critics, obs, rule)
    if "actor" in nets:
        return nets["actor"]
    raise ValueError(f"cannot export a {algo!r} policy to ONNX: supported are single-actor "
                     f"policies (ddpg, td3: network 'actor') and sd3 (first_actor or "
                     f"higher_critic), or a policy defining torch_normalized(obs)")


class PolicyGraph(torch.nn.Module):
    """What the ONNX model computes, as a torch module: obs -> env action (and engine units)."""

    def __init__(self, policy: Any, control: dict[str, float] | None = None):
        super().__init__()
        self.policy_fn = _policy_function(policy)
        # registered so that tracing sees the networks' parameters as the module's own
        self.nets = torch.nn.ModuleDict(dict(getattr(policy, "nets", {})))
        low = torch.as_tensor(np.asarray(policy.low, dtype=np.float32))
        high = torch.as_tensor(np.asarray(policy.high, dtype=np.float32))
        self.register_buffer("low", low)
        self.register_buffer("span", high - low)
        self.with_control = control is not None
        if control is not None:
            scale = [control["thrust_half_range"], control["gimbal_max"], control["gimbal_max"]]
            offset = [control["thrust_mid"], 0.0, 0.0]
            self.register_buffer("control_scale", torch.tensor(scale, dtype=torch.float32))
            self.register_buffer("control_offset", torch.tensor(offset, dtype=torch.float32))

    def forward(self, obs: torch.Tensor):
        a = self.policy_fn(obs)
        # LoadedPolicy.__call__: low + (a + 1) * 0.5 * (high - low), same order of operations
        action = self.low + (a + 1.0) * 0.5 * self.span
        if not self.with_control:
            return action
        # VehicleParams.action_to_control: clipped to [-1, 1], then engine units
        control = torch.clamp(action, -1.0, 1.0) * self.control_scale + self.control_offset
        return action, control


# ---------------------------------------------------------------------------------------------
# what the numbers mean

def _landing_config(policy: Any):
    """The rocket env's config for a policy flown on it, else None."""
    from rocketland.envs import ENV_ID, LandingConfig

    if policy.env_id != ENV_ID:
        return None
    return LandingConfig.from_kwargs(**dict(policy.env_kwargs or {}))


def observation_layout(config) -> dict[str, Any]:
    """Field-by-field description of the rocket env's observation (``config.observation``)."""
    from rocketland.envs.task import (
        FINE_POSITION_SCALE,
        FINE_VELOCITY_SCALE,
        OBS_BOUND,
        POSITION_SCALE,
        RATE_SCALE,
        VELOCITY_SCALE,
    )

    frame = ("launch frame: origin at the pad centre, y up (ellipsoid normal), x and z horizontal "
             "(x at the launch azimuth, z = x cross y)")
    if config.observation == "extended":
        propellant = config.initial.mass - config.vehicle.dry_mass
        fields = [
            {"index": [0, 1, 2], "name": "position", "quantity": "r = [x, y, z]", "unit": "m",
             "formula": "r / scale", "scale": POSITION_SCALE.tolist()},
            {"index": [3, 4, 5], "name": "velocity", "quantity": "v = dr/dt", "unit": "m/s",
             "formula": "v / scale", "scale": VELOCITY_SCALE.tolist()},
            {"index": [6, 7, 8], "name": "tail_direction", "unit": "1",
             "quantity": "body x axis (centre of mass to nozzle) in launch axes; with the Euler "
                         "angles phi, psi: [cos psi cos phi, cos psi sin phi, -sin psi]; "
                         "upright tail-down is [0, -1, 0]",
             "formula": "x_b"},
            {"index": [9, 10], "name": "roll", "unit": "1", "quantity": "roll angle gamma (rad)",
             "formula": "[sin gamma, cos gamma]"},
            {"index": [11, 12, 13], "name": "body_rates", "unit": "rad/s",
             "quantity": "angular velocity in body axes", "formula": "omega / scale",
             "scale": [RATE_SCALE] * 3},
            {"index": [14], "name": "propellant_fraction", "unit": "1",
             "quantity": "propellant left over the propellant at the start",
             "formula": "(m - dry_mass) / (initial_mass - dry_mass)",
             "dry_mass": config.vehicle.dry_mass, "initial_mass": config.initial.mass,
             "propellant_at_start": propellant},
            {"index": [15, 16, 17], "name": "previous_action", "unit": "1",
             "quantity": "the action applied in the previous control period, clipped to [-1, 1] "
                         "(zeros at the first step)", "formula": "a_prev"},
            {"index": [18, 19, 20], "name": "position_fine", "quantity": "r", "unit": "m",
             "formula": "r / scale", "scale": FINE_POSITION_SCALE.tolist()},
            {"index": [21, 22, 23], "name": "velocity_fine", "quantity": "v", "unit": "m/s",
             "formula": "v / scale", "scale": FINE_VELOCITY_SCALE.tolist()},
        ]
        bound = OBS_BOUND
    else:
        fields = [
            {"index": [0, 1, 2], "name": "position_direction", "unit": "1", "formula": "r / |r|"},
            {"index": [3, 4, 5], "name": "velocity_direction", "unit": "1", "formula": "v / |v|"},
            {"index": [6], "name": "sin_theta_v", "unit": "1",
             "formula": "sine of the angle between v and the velocity target direction "
                        "(rocketland.envs.task.velocity_target_cosine)"},
            {"index": [7], "name": "sin_pitch", "unit": "1", "formula": "sin(phi + 90 deg)"},
            {"index": [8], "name": "sin_yaw", "unit": "1", "formula": "sin(psi)"},
            {"index": [9, 10], "name": "roll", "unit": "1", "formula": "[sin gamma, cos gamma]"},
            {"index": [11, 12, 13], "name": "previous_action", "unit": "1", "formula": "a_prev"},
        ]
        bound = 1.0
    size = sum(len(f["index"]) for f in fields)
    return {"mode": config.observation, "size": size, "dtype": "float32", "frame": frame,
            "euler_angles": "C_ob = L_x(gamma) L_y(psi) L_z(phi); upright is phi = -90 deg, "
                            "psi = gamma = 0",
            "clip": [-bound, bound], "fields": fields,
            "note": "each number is clipped to the clip range, then cast to float32"}


def _control_constants(config) -> dict[str, float]:
    v = config.vehicle
    return {"thrust_half_range": 0.5 * (v.thrust_max - v.thrust_min),
            "thrust_mid": 0.5 * (v.thrust_max + v.thrust_min), "gimbal_max": v.gimbal_max}


def _outputs(policy: Any, config) -> list[dict[str, Any]]:
    action = {"name": OUTPUT_NAME, "shape": ["batch", policy.act_dim], "dtype": "float32",
              "meaning": "the env action (what env.step takes)",
              "range": [np.asarray(policy.low).tolist(), np.asarray(policy.high).tolist()]}
    if config is None:
        return [action]
    c = _control_constants(config)
    action["fields"] = [
        {"index": 0, "name": "throttle", "range": [-1, 1],
         "maps_to": f"thrust = {c['thrust_mid']:.0f} + {c['thrust_half_range']:.0f} a0 N"},
        {"index": 1, "name": "gimbal_y", "range": [-1, 1],
         "maps_to": f"delta_y = {config.vehicle.gimbal_max_deg} deg * a1"},
        {"index": 2, "name": "gimbal_z", "range": [-1, 1],
         "maps_to": f"delta_z = {config.vehicle.gimbal_max_deg} deg * a2"},
    ]
    control = {"name": CONTROL_NAME, "shape": ["batch", 3], "dtype": "float32",
               "meaning": "the action in engine units (clipped to the engine's limits)",
               "fields": [{"index": 0, "name": "thrust", "unit": "N",
                           "range": [config.vehicle.thrust_min, config.vehicle.thrust_max]},
                          {"index": 1, "name": "delta_y", "unit": "rad",
                           "range": [-config.vehicle.gimbal_max, config.vehicle.gimbal_max]},
                          {"index": 2, "name": "delta_z", "unit": "rad",
                           "range": [-config.vehicle.gimbal_max, config.vehicle.gimbal_max]}],
               "thrust_body": "T_b = |T| [-cos dy cos dz, sin dy, cos dy sin dz] (body x to the tail)"}
    return [action, control]


def _example(policy: Any, config) -> tuple[np.ndarray, dict[str, Any] | None]:
    """The first observation of Table-2 case 0 (seed 0) and its state for the rocket env;
    else zeros and None."""
    if config is None:
        return np.zeros((1, policy.obs_dim), dtype=np.float32), None
    import gymnasium as gym

    from rocketland.evaluation import evaluation_cases

    case = evaluation_cases(1, seed=0)[0]
    env = gym.make(policy.env_id, **_flight_kwargs(policy))
    obs, _ = env.reset(options={"initial_state": case})
    env.close()
    return np.asarray(obs, dtype=np.float32)[None, :], case


def _flight_kwargs(policy: Any) -> dict[str, Any]:
    """The policy's env interface with the evaluation's scoring (Table-2 starts), as
    ``rocketland evaluate`` flies it."""
    from rocketland.evaluation import SCORING_KEYS

    return {k: v for k, v in (policy.env_kwargs or {}).items() if k not in SCORING_KEYS}


def recorded_observations(policy: Any, n: int = 10_240, seed: int = 0, envs: int = 32) -> np.ndarray:
    """``n`` observations the torch policy meets in flight: ``envs`` rockets from seeded
    Table-2 starts in the vector env, each restarted when its landing ends, float32 [n, obs_dim].
    For a policy of another env: ``n`` uniform draws in [-1, 1]."""
    if _landing_config(policy) is None:
        return np.random.default_rng(seed).uniform(-1, 1, (n, policy.obs_dim)).astype(np.float32)
    from rocketland.envs import make_vector_env

    venv = make_vector_env(envs, seed=seed, **_flight_kwargs(policy))
    obs, _ = venv.reset(seed=seed)
    rows = []
    for _ in range(-(-n // envs)):
        rows.append(np.asarray(obs, dtype=np.float32))
        obs, *_ = venv.step(policy(obs))
    venv.close()
    return np.concatenate(rows)[:n]


# ---------------------------------------------------------------------------------------------
# export

def check_outputs(out: str | Path, force: bool) -> tuple[Path, Path]:
    """The model and sidecar paths of ``--out``, checked before any work."""
    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"--out must name a .onnx file, got {out}")
    side = sidecar_path(out)
    if not force:
        for p in (out, side):
            if p.exists():
                raise ValueError(f"--out: {p} exists; pass --force to overwrite it")
    for p in (out, side):
        if p.is_dir():
            raise ValueError(f"--out: {p} is a directory")
    parent = out.parent if str(out.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"--out: {parent} is not a directory")
    return out, side


def onnx_bytes(policy: Any, opset: int = DEFAULT_OPSET) -> bytes:
    """The serialized ONNX model of a loaded policy (with engine units for the rocket env)."""
    import onnx

    max_opset = _max_opset()
    if not isinstance(opset, int) or not MIN_OPSET <= opset <= max_opset:
        raise ValueError(f"--opset must be an integer in [{MIN_OPSET}, {max_opset}], got {opset!r}")
    config = _landing_config(policy)
    graph = PolicyGraph(policy, _control_constants(config) if config is not None else None).eval()
    outputs = [OUTPUT_NAME] + ([CONTROL_NAME] if config is not None else [])
    buffer = io.BytesIO()
    example = torch.zeros(1, policy.obs_dim, dtype=torch.float32)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(graph, (example,), buffer, dynamo=False, opset_version=opset,
                          input_names=[INPUT_NAME], output_names=outputs,
                          dynamic_axes={name: {0: "batch"} for name in [INPUT_NAME, *outputs]},
                          do_constant_folding=True)
    model = onnx.load_from_string(buffer.getvalue())
    model.doc_string = (f"rocketland {policy.algo} policy: {INPUT_NAME} float32 [batch, "
                        f"{policy.obs_dim}] (the env observation) -> {', '.join(outputs)}; "
                        f"see the .onnx.json sidecar for the layout and units")
    model.producer_name = "rocketland"
    props = {"format": ONNX_SIDECAR_FORMAT, "algo": str(policy.algo),
             "obs_dim": str(policy.obs_dim), "act_dim": str(policy.act_dim),
             "env_id": str(policy.env_id)}
    if policy.algo == "sd3":
        props["action_selection"] = str(policy.action_selection)
    onnx.helper.set_model_props(model, props)
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def _max_opset() -> int:
    import onnx

    try:
        from torch.onnx._constants import ONNX_TORCHSCRIPT_EXPORTER_MAX_OPSET as torch_max
    except ImportError:  # pragma: no cover - other torch layouts
        torch_max = 20
    return int(min(torch_max, onnx.defs.onnx_opset_version()))


class OnnxPolicy:
    """onnxruntime-backed ``policy(obs[N, obs_dim]) -> actions[N, act_dim]``, like
    :class:`rocketland.agents.policy.LoadedPolicy` (one thread unless told otherwise)."""

    def __init__(self, path_or_bytes: str | Path | bytes, threads: int = 1):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        source = path_or_bytes if isinstance(path_or_bytes, bytes) else str(path_or_bytes)
        self.runtime = ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])
        shape = self.runtime.get_inputs()[0].shape
        self.obs_dim = int(shape[1])
        self.outputs = [o.name for o in self.runtime.get_outputs()]

    def run(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        obs = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        return dict(zip(self.outputs, self.runtime.run(None, {INPUT_NAME: obs}), strict=True))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.run(obs)[OUTPUT_NAME]


def parity(policy: Any, model: OnnxPolicy, obs: np.ndarray) -> float:
    """max |onnxruntime action - torch action| over ``obs`` (rows)."""
    obs = np.asarray(obs, dtype=np.float32).reshape(-1, policy.obs_dim)
    return float(np.max(np.abs(model(obs).astype(np.float64) - policy(obs).astype(np.float64))))


def export_onnx(policy_path: str | Path, out: str | Path, *, opset: int = DEFAULT_OPSET,
                force: bool = False, source_label: str | None = None) -> dict[str, Any]:
    """Write ``out`` (``.onnx``) and its sidecar ``out.json`` from a policy file (or a shipped
    name; ``source_label`` names the source in the sidecar instead of the file); returns
    ``{"model", "sidecar", "max_abs_diff", "observations"}``. Before writing, onnxruntime runs the model on
    10,240 observations recorded in flight (:func:`recorded_observations`), zeros and the
    example, and the export fails if any action differs from torch's by more than 1e-5."""
    from rocketland.agents import load_policy

    if not isinstance(opset, int) or not MIN_OPSET <= opset <= _max_opset():
        raise ValueError(f"--opset must be an integer in [{MIN_OPSET}, {_max_opset()}], got {opset!r}")
    out, side = check_outputs(out, force)
    policy_path = resolve_policy_path(policy_path)
    policy = load_policy(policy_path)
    config = _landing_config(policy)
    data = onnx_bytes(policy, opset)
    model = OnnxPolicy(data)
    example, example_state = _example(policy, config)
    probe = np.vstack([recorded_observations(policy, PARITY_OBSERVATIONS),
                       np.zeros((1, policy.obs_dim), np.float32), example])
    diff = parity(policy, model, probe)
    if not diff <= PARITY_TOLERANCE:
        raise ValueError(f"the ONNX model differs from the torch policy by {diff:.3g} "
                         f"(allowed {PARITY_TOLERANCE}); not written")
    meta = json.loads(policy_path.read_text())
    weights = policy_path.parent / meta["weights"]
    sidecar = {
        "format": ONNX_SIDECAR_FORMAT,
        "model": out.name,
        "model_sha256": hashlib.sha256(data).hexdigest(),
        "opset": opset,
        "source_policy": {"file": source_label or policy_path.name,
                          "weights": None if source_label else weights.name,
                          "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
                          "algo": policy.algo,
                          "selection_rule": meta.get("selection_rule"),
                          "action_selection": meta.get("action_selection")},
        "env_id": policy.env_id,
        "inputs": [{"name": INPUT_NAME, "shape": ["batch", policy.obs_dim], "dtype": "float32",
                    "meaning": "the env observation (what env.reset / env.step return)"}],
        "outputs": _outputs(policy, config),
        "example": {"state": example_state, "previous_action": [0.0] * policy.act_dim,
                    "observation": example[0].tolist(),
                    "action": policy(example)[0].tolist(),
                    "source": "first observation of Table-2 case 0 (rocketland evaluate --seed 0)"
                              if config is not None else "zeros"},
        "verification": {"runtime": "onnxruntime", "observations": int(probe.shape[0]),
                         "source": "recorded in flight (rocketland.export_onnx.recorded_observations)"
                                   if config is not None else "uniform in [-1, 1]",
                         "max_abs_diff": diff, "tolerance": PARITY_TOLERANCE},
    }
    if config is not None:
        sidecar["control_period_s"] = config.dt
        sidecar["observation"] = observation_layout(config)
        sidecar["env_interface"] = {k: v for k, v in (policy.env_kwargs or {}).items()
                                    if k in ("observation", "dt", "vehicle", "gimbal_max_deg", "dry_mass")}
    atomic_write_bytes(out, data)
    atomic_write_json(side, sidecar)
    return {"model": out, "sidecar": side, "max_abs_diff": diff, "observations": int(probe.shape[0])}
