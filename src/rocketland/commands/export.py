"""``rocketland export-policy``: a deployable policy file, as safetensors + JSON or as ONNX.

Examples::

    rocketland export-policy --run-dir runs/sd3-s0 --out my_policies/sd3.json
    rocketland evaluate --policy my_policies/sd3.json
    rocketland export-policy --format onnx --policy sd3 --out sd3.onnx   # + sd3.onnx.json
    rocketland export-policy --format onnx --run-dir runs/sd3-s0 --out sd3-s0.onnx

Safe on a run that is still training: only the verified checkpoint and the metrics rows
it covers are read. Nothing is overwritten without ``--force``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

FORMATS = ("safetensors", "onnx")


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "export-policy", help="write a policy file (safetensors + JSON, or ONNX) from a training "
                              "run's latest checkpoint or a policy file",
        description="safetensors (default for a .json OUT): write OUT (.json) + its .safetensors "
        "weights with the record of how it was trained (config, seed, episodes, env steps, "
        "wall-clock, machine), and OUT_progress.csv with the run's episodic returns up to the "
        "checkpoint (Fig. 3). onnx (default for a .onnx OUT): a self-contained ONNX model "
        "(opset >= 17) from the env observation to the env action (and, for the rocket, the "
        "action in engine units), checked against torch with onnxruntime before it is written, "
        "and OUT.json describing the observation layout and units.")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--run-dir", metavar="DIR", help="training run directory (its latest checkpoint)")
    source.add_argument("--policy", metavar="PATH",
                        help="a policy.json (or its run directory) or a shipped policy name (ppo, sd3-dagger, ...)")
    p.add_argument("--out", required=True, metavar="FILE", help="file to write: FILE.json or FILE.onnx")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="safetensors or onnx (default: from the suffix of --out)")
    p.add_argument("--opset", type=int, default=None,
                   help="ONNX opset, 17 or later (default 17); onnx only")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    fmt = args.format or ("onnx" if out.suffix == ".onnx" else "safetensors")
    if fmt not in FORMATS:
        raise ValueError(f"--format must be one of {FORMATS}, got {fmt!r}")
    if args.opset is not None and fmt != "onnx":
        raise ValueError("--opset applies to --format onnx only")
    if args.run_dir is not None and not Path(args.run_dir).is_dir():
        raise FileNotFoundError(f"--run-dir {args.run_dir} does not exist (or is not a directory)")
    if fmt == "onnx":
        return _onnx(args, out)
    return _safetensors(args, out)


def _onnx(args: argparse.Namespace, out: Path) -> int:
    from rocketland.export_onnx import DEFAULT_OPSET, check_outputs, export_onnx, resolve_policy_path

    opset = DEFAULT_OPSET if args.opset is None else args.opset
    check_outputs(out, args.force)
    if args.policy is not None:
        result = export_onnx(resolve_policy_path(args.policy), out, opset=opset, force=args.force)
    else:
        from rocketland.training import export_policy

        with tempfile.TemporaryDirectory(prefix="rocketland-export-") as tmp:
            policy = export_policy(args.run_dir, Path(tmp) / "policy.json")
            result = export_onnx(policy, out, opset=opset, force=args.force,
                                 source_label=str(args.run_dir))
    print(f"onnx model: {result['model']} (opset {opset}; onnxruntime vs torch: max |diff| "
          f"{result['max_abs_diff']:.2g} over {result['observations']} observations)")
    print(f"layout and units: {result['sidecar']}")
    return 0


def _safetensors_outputs(out: Path, force: bool) -> list[Path]:
    if out.suffix != ".json":
        raise ValueError(f"--out must name a .json policy file, got {out}")
    paths = [out, out.with_suffix(".safetensors"), out.parent / f"{out.stem}_progress.csv"]
    if not force:
        for p in paths:
            if p.exists():
                raise ValueError(f"--out: {p} exists; pass --force to overwrite it")
    return paths


def _safetensors(args: argparse.Namespace, out: Path) -> int:
    paths = _safetensors_outputs(out, args.force)
    if args.run_dir is not None:
        from rocketland.training import export_policy

        path = export_policy(args.run_dir, out)
        print(f"policy: {path}")
        return 0
    # a copy of a policy file under a new name (the weights file renamed with it)
    from rocketland.agents import load_policy
    from rocketland.export_onnx import resolve_policy_path
    from rocketland.io import atomic_write_bytes, atomic_write_text

    source = resolve_policy_path(args.policy)
    load_policy(source)  # a broken file is refused before anything is written
    meta = json.loads(source.read_text())
    weights = (source.parent / meta["weights"]).read_bytes()
    progress = source.parent / f"{source.stem}_progress.csv"
    meta["weights"] = paths[1].name
    atomic_write_bytes(paths[1], weights)
    if progress.exists():
        atomic_write_bytes(paths[2], progress.read_bytes())
    atomic_write_text(paths[0], json.dumps(meta, indent=2) + "\n")  # as save_policy writes it
    print(f"policy: {paths[0]} (copy of {source})")
    return 0
