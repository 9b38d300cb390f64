"""armtraj: minimum-time, collision-free trajectories for planar robot arms in milliseconds.

The public names are imported lazily, so ``import armtraj`` stays cheap (CasADi and PyTorch
load only when a solver or the planner is first used). Subpackages: ``armtraj.ocp`` (the exact
OCP), ``armtraj.check`` (verifier, fast check, certificate), ``armtraj.planner`` (the learned
planner), ``armtraj.cli``, and ``datagen``, ``models``, ``train``, ``envs``, ``eval``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from armtraj._exports import lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "Arm": "armtraj.arm",
    "Body": "armtraj.geometry",
    "InputError": "armtraj.errors",
    "Problem": "armtraj.problem",
    "ProblemError": "armtraj.errors",
    "Trajectory": "armtraj.trajectory",
    "OCPConfig": "armtraj.ocp.structure",
    "solve": "armtraj.ocp.exact",
    "verify": "armtraj.check.verifier",
    "VerifyReport": "armtraj.check.verifier",
    "plan": "armtraj.planner.pipeline",
    "plan_batch": "armtraj.planner.pipeline",
}

__all__ = sorted(_EXPORTS) + ["__version__"]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:  # names for type checkers and IDEs; imported lazily at run time
    from armtraj.arm import Arm  # noqa: F401
    from armtraj.check.verifier import VerifyReport, verify  # noqa: F401
    from armtraj.errors import InputError, ProblemError  # noqa: F401
    from armtraj.geometry import Body  # noqa: F401
    from armtraj.ocp.exact import solve  # noqa: F401
    from armtraj.ocp.structure import OCPConfig  # noqa: F401
    from armtraj.planner.pipeline import plan, plan_batch  # noqa: F401
    from armtraj.problem import Problem  # noqa: F401
    from armtraj.trajectory import Trajectory  # noqa: F401
