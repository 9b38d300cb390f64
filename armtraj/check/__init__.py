"""Checking trajectories and tasks.

- `armtraj.check.verifier`: the reference verifier, what "feasible" means everywhere.
- `armtraj.check.fastcheck`: the planner's faster check, never looser than the verifier.
- `armtraj.check.certificate`: a proof that no collision-free path exists (2-link arms).
- `armtraj.check.tolerances`: DESIGN.md's tolerances, shared with the environment.
"""

from __future__ import annotations

from armtraj.check.certificate import CertifyConfig, proves_disconnected
from armtraj.check.fastcheck import FastChecker, FastReport
from armtraj.check.verifier import VerifyConfig, VerifyReport, simulate, verify

__all__ = [
    "CertifyConfig",
    "FastChecker",
    "FastReport",
    "VerifyConfig",
    "VerifyReport",
    "proves_disconnected",
    "simulate",
    "verify",
]
