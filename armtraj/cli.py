"""The `armtraj` command line: one console script, one subcommand per job.

Exit codes: 0 success, 1 the solver (or verifier) found no feasible trajectory (files are
still written), 2 bad input or usage. Expected errors print one line, never a traceback.

Each part of the project registers its own subcommands through a ``register(subparsers)``
function in its ``cli`` module (listed in ``_COMMAND_MODULES``); handlers import their heavy
dependencies only when they run.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path

EXIT_OK, EXIT_INFEASIBLE, EXIT_USAGE = 0, 1, 2

#: Modules whose ``register(subparsers)`` adds subcommands, in help order.
_COMMAND_MODULES = (
    "armtraj.cli_core",
    "armtraj.datagen.cli",
    "armtraj.train.cli",
    "armtraj.cli_plan",
    "armtraj.envs.cli",
    "armtraj.eval.cli",
)


class UsageError(Exception):
    """Bad input or usage that a handler detected: printed as one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="armtraj",
        description="Minimum-time, collision-free trajectories for planar robot arms.",
    )
    from armtraj import __version__

    parser.add_argument("--version", action="version", version=f"armtraj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name != name:  # a real missing dependency inside the module
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from armtraj.problem import ProblemError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except (ProblemError, UsageError, FileNotFoundError, IsADirectoryError) as err:
        print(f"armtraj {args.command}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"armtraj {args.command}: interrupted", file=sys.stderr)
        return 130


def write_json(path: str | Path, data: object) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")


if __name__ == "__main__":
    # Run the imported module's main: handlers raise armtraj.cli.UsageError, not __main__'s.
    from armtraj.cli import main as _main

    sys.exit(_main())
