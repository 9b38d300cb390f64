"""The `armtraj` command line (`armtraj.cli.app`): ``main(argv)`` runs one subcommand."""

from __future__ import annotations

from armtraj._exports import lazy_exports

__all__ = ["main"]
__getattr__, __dir__ = lazy_exports(__name__, {"main": "armtraj.cli.app"})
