"""Evaluation: every method on the same tasks, verified, timed and reported (`armtraj eval`).

Public names load lazily so that ``armtraj --help`` stays fast.
"""

from __future__ import annotations

from armtraj._exports import lazy_exports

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
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
