"""armtraj: minimum-time, collision-free trajectories for planar robot arms in milliseconds.

The public names are imported lazily, so ``import armtraj`` stays cheap (CasADi and PyTorch
load only when a solver or the planner is first used).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_EXPORTS = {
    "Arm": "armtraj.arm",
    "Body": "armtraj.geometry",
    "Problem": "armtraj.problem",
    "ProblemError": "armtraj.problem",
    "Trajectory": "armtraj.trajectory",
    "OCPConfig": "armtraj.ocp",
    "solve": "armtraj.exact",
    "verify": "armtraj.verify",
    "VerifyReport": "armtraj.verify",
    "plan": "armtraj.planner",
    "plan_batch": "armtraj.planner",
}

__all__ = sorted(_EXPORTS) + ["__version__"]

if TYPE_CHECKING:  # names for type checkers and IDEs; imported lazily at run time
    from armtraj.arm import Arm  # noqa: F401
    from armtraj.exact import solve  # noqa: F401
    from armtraj.geometry import Body  # noqa: F401
    from armtraj.ocp import OCPConfig  # noqa: F401
    from armtraj.planner import plan, plan_batch  # noqa: F401
    from armtraj.problem import Problem, ProblemError  # noqa: F401
    from armtraj.trajectory import Trajectory  # noqa: F401
    from armtraj.verify import VerifyReport, verify  # noqa: F401


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'armtraj' has no attribute {name!r}")
