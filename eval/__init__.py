"""Evaluation: every method on the same tasks, verified, timed and reported (`armtraj eval`).

Public names load lazily so that ``armtraj --help`` stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "EvalConfig": "armtraj.eval.runner",
    "run_eval": "armtraj.eval.runner",
    "MethodOptions": "armtraj.eval.methods",
    "MethodSpec": "armtraj.eval.methods",
    "BUILTIN": "armtraj.eval.methods",
    "parse_methods": "armtraj.eval.methods",
    "summarise": "armtraj.eval.metrics",
    "summary_markdown": "armtraj.eval.report",
    "write_report": "armtraj.eval.report",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'armtraj.eval' has no attribute {name!r}")
