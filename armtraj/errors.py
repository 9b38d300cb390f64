"""The one error type for bad input (files, fields, flags, configs)."""

from __future__ import annotations


class InputError(ValueError):
    """Input that cannot be used: the message names the field, file or flag.

    The command line maps it to one line on stderr and exit code 2 (`armtraj.cli.app`).
    """


#: The name this error had in armtraj <= 0.1 (the same class).
ProblemError = InputError
