"""Run an exported rocketland policy with onnxruntime and numpy alone (no rocketland, no torch).

    rocketland export-policy --format onnx --policy sd3 --out sd3.onnx    # writes sd3.onnx(.json)
    python examples/onnx_policy.py sd3.onnx

The sidecar ``sd3.onnx.json`` says what each observation number is (field, formula, scale,
unit). This script builds the observation from a navigation state (launch frame, Euler angles
as in ``info["state"]``) with :func:`observation_from_state`, runs the model, and prints the
env action and the engine command (thrust in N, gimbal angles in rad). It checks both against
the example the exporter recorded with torch. Needs: ``pip install onnxruntime numpy``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort


def observation_from_state(state: dict, previous_action, layout: dict) -> np.ndarray:
    """The extended observation (``layout["mode"] == "extended"``) of one state: ``state`` has
    ``position`` and ``velocity`` (m, m/s, launch frame, y up), ``euler_deg`` ([phi, psi,
    gamma]), ``angular_velocity`` (rad/s, body axes) and ``mass`` (kg)."""
    if layout["mode"] != "extended":
        raise ValueError(f"this example builds the extended observation, the model takes {layout['mode']!r}")
    fields = {f["name"]: f for f in layout["fields"]}
    r, v = np.asarray(state["position"], float), np.asarray(state["velocity"], float)
    phi, psi, gamma = np.radians(np.asarray(state["euler_deg"], float))
    tail = np.array([np.cos(psi) * np.cos(phi), np.cos(psi) * np.sin(phi), -np.sin(psi)])
    prop = fields["propellant_fraction"]
    parts = {
        "position": r / np.asarray(fields["position"]["scale"]),
        "velocity": v / np.asarray(fields["velocity"]["scale"]),
        "tail_direction": tail,
        "roll": np.array([np.sin(gamma), np.cos(gamma)]),
        "body_rates": np.asarray(state["angular_velocity"], float) / np.asarray(fields["body_rates"]["scale"]),
        "propellant_fraction": np.array([(state["mass"] - prop["dry_mass"]) / prop["propellant_at_start"]]),
        "previous_action": np.clip(np.asarray(previous_action, float), -1.0, 1.0),
        "position_fine": r / np.asarray(fields["position_fine"]["scale"]),
        "velocity_fine": v / np.asarray(fields["velocity_fine"]["scale"]),
    }
    obs = np.empty(layout["size"])
    for name, value in parts.items():
        obs[fields[name]["index"]] = value
    low, high = layout["clip"]
    return np.clip(obs, low, high).astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path, help="an exported .onnx policy (its .onnx.json beside it)")
    args = parser.parse_args(argv)
    sidecar = json.loads(args.model.with_name(args.model.name + ".json").read_text())
    session = ort.InferenceSession(str(args.model), providers=["CPUExecutionProvider"])
    outputs = [o.name for o in session.get_outputs()]
    example = sidecar["example"]
    if example.get("state") is not None:  # the rocket: observation built here from the state
        obs = observation_from_state(example["state"], example["previous_action"], sidecar["observation"])
        built = float(np.max(np.abs(obs - np.asarray(example["observation"], np.float32))))
        print(f"observation from the state: max |diff| to the recorded one {built:.2g}")
    else:
        obs = np.asarray(example["observation"], np.float32)
    result = dict(zip(outputs, session.run(None, {"obs": obs[None, :]}), strict=True))
    action = result["action"][0]
    diff = float(np.max(np.abs(action - np.asarray(example["action"], np.float32))))
    print(f"action {np.array2string(action, precision=5)} (torch: max |diff| {diff:.2g})")
    if "control" in result:
        thrust, dy, dz = result["control"][0]
        print(f"engine: thrust {thrust / 1e3:.1f} kN, gimbal {np.degrees(dy):+.2f} deg, {np.degrees(dz):+.2f} deg")
    ok = diff <= sidecar["verification"]["tolerance"]
    if example.get("state") is not None:
        ok = ok and built <= 1e-5
    print("matches the exporter's torch result" if ok else "MISMATCH with the exporter's torch result")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
