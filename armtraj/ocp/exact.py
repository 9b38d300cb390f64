"""`solve`: the exact OCP from one or several initial guesses, verified, with an honest status."""

from __future__ import annotations

import time

import numpy as np

from armtraj.check.verifier import verify
from armtraj.geometry import pose_clearance
from armtraj.ocp.seeds import SeedConfig, path_guess, seed_paths
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import MinTimeOCP, is_finite_traj, ocp_for, strip_private
from armtraj.problem import Problem
from armtraj.trajectory import Guess, Trajectory

#: Re-solves with a tighter speed back-off when the verifier sees a bulge between knots.
BACKOFF_RETRIES = 2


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
    check: bool = True,
) -> Trajectory:
    """Minimum-time trajectory for ``problem``, best of ``starts`` initial guesses.

    Status is ``ok`` when some start converged (and, with ``check``, the reference verifier
    accepts it, after tightening the speed back-off if needed), ``infeasible`` when the task
    is proved infeasible or every start ended at a point of local infeasibility, ``failed``
    otherwise. Solver failures are reported in the status, never raised. With ``check`` the
    verifier's report is in ``extra["verify"]``.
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
            n,
            "infeasible",
            "exact",
            proof,
            solve_time_s=time.perf_counter() - began,
            extra={"starts_tried": 0, "starts_ok": 0},
        )
    ocp = ocp_for(Structure.of(problem), config)
    paths = seed_paths(problem, seeds, starts)
    results = [ocp.solve(problem, path_guess(problem, p, config.N, seeds)) for p in paths]
    ok = [r for r in results if r.status == "ok"]
    if ok:
        best = min(ok, key=lambda r: r.t_f)
    else:
        best = results[0]
        if {r.status for r in results} == {"infeasible"}:
            best.extra["message"] = (
                f"believed: every one of {len(results)} starts ended at a point of local "
                "infeasibility"
            )
    iterations = sum(r.iterations for r in results)
    if check and best.status == "ok":
        best, extra_iterations = _verified(ocp, problem, best)
        iterations += extra_iterations
    best.solve_time_s = time.perf_counter() - began
    best.iterations = iterations
    best.extra["starts_tried"] = len(results)
    best.extra["starts_ok"] = len(ok)
    best.extra["start_t_f"] = [r.t_f if r.status == "ok" else None for r in results]
    strip_private(best)
    if best.status != "ok" and not is_finite_traj(best):
        best = Trajectory.failure(
            n,
            best.status,
            "exact",
            best.message,
            solve_time_s=best.solve_time_s,
            iterations=best.iterations,
            extra={k: v for k, v in best.extra.items() if k != "message"},
        )
    return best


def _verified(ocp: MinTimeOCP, problem: Problem, traj: Trajectory) -> tuple[Trajectory, int]:
    """Verify; on a speed bulge between knots, re-solve warm with a tighter back-off."""
    report = verify(problem, traj)
    backoff = ocp.config.speed_backoff
    iterations = 0
    for _ in range(BACKOFF_RETRIES):
        if report.feasible:
            break
        over = max(report.speed_ratio, report.tool_speed_ratio or 0.0) - 1.0
        if over <= 0:  # not a speed problem: back-off cannot help
            break
        backoff += over + 5e-4
        warm = Guess(
            traj.t_f, traj.q, traj.qd, traj.tau, traj.extra["_lam_x"], traj.extra["_lam_g"]
        )
        retry = ocp.solve(problem, warm, speed_backoff=backoff)
        iterations += retry.iterations
        if retry.status != "ok":
            break
        traj = retry
        report = verify(problem, traj)
    traj.extra["verify"] = report.to_dict()
    traj.extra["speed_backoff"] = backoff
    if not report.feasible:
        traj.status = "failed"
        traj.extra["message"] = f"converged, but the verifier rejects it: {report.reason}"
    return traj, iterations
