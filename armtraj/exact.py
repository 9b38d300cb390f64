"""`solve`: the exact OCP from one or several initial guesses, with an honest status."""

from __future__ import annotations

import time

import numpy as np

from armtraj.geometry import pose_clearance
from armtraj.ocp import OCPConfig, Structure, is_finite_traj, ocp_for, strip_private
from armtraj.problem import Problem
from armtraj.seeds import SeedConfig, path_guess, seed_paths
from armtraj.trajectory import Trajectory


def endpoint_infeasibility(problem: Problem) -> str | None:
    """A proof of infeasibility that needs no solver: start or goal inside the margin."""
    for name in ("start", "goal"):
        q = np.asarray(getattr(problem, name))
        gap = float(pose_clearance(problem.arm, q, problem.circles_array, problem.body))
        if gap < problem.clearance:
            return (
                f"proved: the {name} pose is {gap:.4f} m from an obstacle, "
                f"inside the clearance {problem.clearance} m"
            )
    return None


def solve(
    problem: Problem,
    starts: int = 1,
    *,
    config: OCPConfig | None = None,
    seeds: SeedConfig | None = None,
    keep_multipliers: bool = False,
) -> Trajectory:
    """Minimum-time trajectory for ``problem``, best of ``starts`` initial guesses.

    Status is ``ok`` when some start converged, ``infeasible`` when the task is proved
    infeasible or every start ended at a point of local infeasibility, ``failed`` otherwise.
    Solver failures are reported in the status, never raised.
    """
    if starts < 1:
        raise ValueError(f"starts: must be at least 1, got {starts}")
    config = config or OCPConfig()
    seeds = seeds or SeedConfig()
    began = time.perf_counter()
    n = problem.arm.n
    proof = endpoint_infeasibility(problem)
    if proof is not None:
        return Trajectory.failure(
            n, "infeasible", "exact", proof, solve_time_s=time.perf_counter() - began,
            extra={"starts_tried": 0, "starts_ok": 0},
        )
    ocp = ocp_for(Structure.of(problem), config)
    paths = seed_paths(problem, seeds, starts)
    results = [ocp.solve(problem, path_guess(problem, p, config.N, seeds)) for p in paths]
    ok = [r for r in results if r.status == "ok"]
    if ok:
        best = min(ok, key=lambda r: r.t_f)
    else:
        statuses = {r.status for r in results}
        best = results[0]
        if statuses == {"infeasible"}:
            best.extra["message"] = (
                f"believed: every one of {len(results)} starts ended at a point of local "
                "infeasibility"
            )
    best.solve_time_s = time.perf_counter() - began
    best.iterations = sum(r.iterations for r in results)
    best.extra["starts_tried"] = len(results)
    best.extra["starts_ok"] = len(ok)
    best.extra["start_t_f"] = [r.t_f if r.status == "ok" else None for r in results]
    if not keep_multipliers:
        strip_private(best)
    if best.status != "ok" and not is_finite_traj(best):
        best = Trajectory.failure(
            n, best.status, "exact", best.message, solve_time_s=best.solve_time_s,
            iterations=best.iterations,
            extra={k: v for k, v in best.extra.items() if k != "message"},
        )
    return best
