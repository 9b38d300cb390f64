"""`solve`: the exact OCP from one or several initial guesses, verified, with an honest status."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from armtraj.check.verifier import verify
from armtraj.geometry import pose_clearance
from armtraj.ocp.seeds import SeedConfig, path_guess, seed_paths
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import MinTimeOCP, OCPSolution, is_finite_traj, ocp_for
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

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
    verifier's report is in ``extra["verify"]``; ``extra`` also records the starts tried, how
    many converged and their t_f.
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
    trajs = [r.trajectory for r in results]
    ok = [r for r in results if r.trajectory.status == "ok"]
    iterations = sum(t.iterations for t in trajs)
    extra: dict = {}
    if ok:
        best = min(ok, key=lambda r: r.trajectory.t_f)
        traj = best.trajectory
        if check:
            traj, more, extra = _verified(ocp, problem, best)
            iterations += more
    else:
        traj = trajs[0]
        if {t.status for t in trajs} == {"infeasible"}:
            traj = replace(
                traj,
                message=f"believed: every one of {len(trajs)} starts ended at a point of local "
                "infeasibility",
            )
    extra.update(
        starts_tried=len(trajs),
        starts_ok=len(ok),
        start_t_f=[t.t_f if t.status == "ok" else None for t in trajs],
    )
    elapsed = time.perf_counter() - began
    if traj.status != "ok" and not is_finite_traj(traj):
        return Trajectory.failure(
            n,
            traj.status,
            "exact",
            traj.message,
            solve_time_s=elapsed,
            iterations=iterations,
            extra=extra,
        )
    return replace(traj, solve_time_s=elapsed, iterations=iterations, extra={**traj.extra, **extra})


def _verified(
    ocp: MinTimeOCP, problem: Problem, solution: OCPSolution
) -> tuple[Trajectory, int, dict]:
    """Verify; on a speed bulge between knots, re-solve warm with a tighter back-off.

    Returns the trajectory (``failed`` if the verifier still rejects it), the extra solver
    iterations and the metadata to record (the verifier's report, the back-off used)."""
    traj = solution.trajectory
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
        retry = ocp.solve(problem, solution.warm_guess(), speed_backoff=backoff)
        iterations += retry.trajectory.iterations
        if retry.trajectory.status != "ok":
            break
        solution, traj = retry, retry.trajectory
        report = verify(problem, traj)
    if not report.feasible:
        traj = replace(
            traj,
            status="failed",
            message=f"converged, but the verifier rejects it: {report.reason}",
        )
    return traj, iterations, {"verify": report.to_dict(), "speed_backoff": backoff}
