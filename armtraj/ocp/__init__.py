"""The exact minimum-time OCP.

- `armtraj.ocp.structure`: `OCPConfig` (discretisation, solver settings) and `Structure` (what
  fixes the NLP's shape: tasks that share it share one built solver).
- `armtraj.ocp.transcription`: `MinTimeOCP`, the Radau collocation NLP built once per structure.
- `armtraj.ocp.seeds`: multi-start initial guesses from joint-space grid paths.
- `armtraj.ocp.exact`: `solve(problem, starts)`, multi-start, verified, honest status;
  `solve_modes` also gives every distinct verified local optimum.
- `armtraj.ocp.homotopy`: `signature` and `same_mode`, which mode an optimum is.
"""

from __future__ import annotations

from armtraj.ocp.exact import solve, solve_modes
from armtraj.ocp.homotopy import same_mode, signature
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
    "same_mode",
    "seed_paths",
    "signature",
    "solve",
    "solve_modes",
]
