"""The `armtraj` command line: one console script, one subcommand per job.

Exit codes: 0 success, 1 the solver (or verifier) found no feasible trajectory (files are
still written), 2 bad input or usage. Expected errors print one line, never a traceback: every
handler raises `armtraj.errors.InputError` for bad input, and `main` alone maps it to exit 2.

Each command group's module (`armtraj.cli.core`, `.datagen`, `.train`, `.plan`, `.rl`,
`.eval`) adds its subcommands through ``register(subparsers)``; heavy libraries (torch,
stable-baselines3, ray) are imported only by the handler that needs them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from armtraj import __version__
from armtraj.cli import core, datagen, eval, plan, rl, train
from armtraj.cli.common import EXIT_USAGE
from armtraj.errors import InputError

#: Command groups in help order.
_GROUPS = (core, datagen, train, plan, rl, eval)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="armtraj",
        description="Minimum-time, collision-free trajectories for planar robot arms.",
    )
    parser.add_argument("--version", action="version", version=f"armtraj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in _GROUPS:
        group.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; returns its exit code."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except (InputError, FileNotFoundError, IsADirectoryError) as err:
        print(f"armtraj {args.command}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"armtraj {args.command}: interrupted", file=sys.stderr)
        return 130
