"""Command-line interface: ``rocketland <command> ...`` (also ``python -m rocketland``).

Each sub-command lives in its own module exposing ``add_parser(subparsers)``, which registers
the sub-parser and sets ``func`` (called with the parsed namespace, returns an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# module path for each sub-command, imported lazily so `rocketland --help` stays fast
COMMAND_MODULES = (
    "rocketland.commands.train",
    "rocketland.commands.evaluate",
    "rocketland.commands.export",
    "rocketland.commands.replay",
    "rocketland.commands.robustness",
    "rocketland.commands.sweep",
    "rocketland.commands.report",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rocketland",
        description="Powered landing of reusable rockets: simulator, RL agents, guidance.",
    )
    from rocketland import __version__

    parser.add_argument("--version", action="version", version=f"rocketland {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # command not built yet
                continue
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"rocketland {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
