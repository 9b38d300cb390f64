"""The learned planner: predict, project or refine, check, fall back.

- `armtraj.planner.pipeline`: `Planner`, `PlannerConfig`, `plan`, `plan_batch`.
- `armtraj.planner.path`: the predicted path as a spline; pushing it out of circles.
- `armtraj.planner.retime`: time-optimal retiming of a path (TOPP-RA).
- `armtraj.planner.projection`: Gauss-Newton projection onto the collocation equations.
"""

from __future__ import annotations

from armtraj.planner.pipeline import MODES, Planner, PlannerConfig, load_planner, plan, plan_batch

__all__ = ["MODES", "Planner", "PlannerConfig", "load_planner", "plan", "plan_batch"]
