"""What every subcommand shares: exit codes and the one-line JSON summary it prints."""

from __future__ import annotations

import json
from typing import Any

from armtraj.io import jsonable

#: 0 success; 1 no feasible trajectory (files are still written, with their status); 2 bad
#: input or usage (mapped from `armtraj.errors.InputError` in `armtraj.cli.app.main` only).
EXIT_OK, EXIT_INFEASIBLE, EXIT_USAGE = 0, 1, 2


def print_json(value: Any, *, indent: int | None = None) -> None:
    """Print ``value`` as JSON on stdout (non-finite numbers as null, `armtraj.io`'s rule)."""
    print(json.dumps(jsonable(value), indent=indent, allow_nan=False), flush=True)
