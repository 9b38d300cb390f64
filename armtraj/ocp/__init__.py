"""The exact minimum-time OCP.

- `armtraj.ocp.structure`: `OCPConfig` (discretisation, solver settings) and `Structure` (what
  fixes the NLP's shape: tasks that share it share one built solver).
- `armtraj.ocp.transcription`: `MinTimeOCP`, the Radau collocation NLP built once per structure.
- `armtraj.ocp.seeds`: multi-start initial guesses from joint-space grid paths.
- `armtraj.ocp.exact`: `solve(problem, starts)`, multi-start, verified, honest status.
"""

from __future__ import annotations

from armtraj.ocp.exact import solve
from armtraj.ocp.seeds import SeedConfig, path_guess, seed_paths
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import MinTimeOCP, ocp_for

__all__ = [
    "MinTimeOCP",
    "OCPConfig",
    "SeedConfig",
    "Structure",
    "ocp_for",
    "path_guess",
    "seed_paths",
    "solve",
]
