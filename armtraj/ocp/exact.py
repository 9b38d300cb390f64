"""`solve`: the exact OCP from one or several initial guesses, verified, with an honest status.

The converged starts are verified in order of t_f until one passes. A rejected start is
repaired where the repair is known: a drift of the open-loop simulation from the collocation
states (goal error, a speed that runs away, penetration) by `polish` (the torques corrected
against the verifier's integrator) and, where that does not do, a finer grid (N doubled, warm
from the coarse solution's collocation polynomials, up to `MAX_REFINEMENTS` times); a speed
bulge or joint-limit excess between the nodes by a tighter back-off (re-solved warm). A time
budget stops new starts and repairs once spent, and IPOPT mid-solve at the deadline.
`solve_modes` goes on after the answer: it verifies the other converged starts too and keeps
the distinct verified optima (modes, `armtraj.ocp.homotopy`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from armtraj.check.verifier import VerifyReport, verify
from armtraj.geometry import pose_clearance
from armtraj.ocp.homotopy import same_mode, signature
from armtraj.ocp.polish import polish
from armtraj.ocp.seeds import SeedConfig, path_guess, seed_paths
from armtraj.ocp.structure import OCPConfig
from armtraj.ocp.transcription import (
    MinTimeOCP,
    OCPSolution,
    is_finite_traj,
    ocp_for,
    solve_body_lazily,
)
from armtraj.problem import Problem
from armtraj.trajectory import Guess, Trajectory

#: Re-solves with a tighter speed or joint-limit back-off when the verifier sees a bulge
#: between knots.
BACKOFF_RETRIES = 2
#: Re-solves on a grid twice as fine when the simulation drifts from the collocation states.
MAX_REFINEMENTS = 2
#: Verifier findings that a finer grid addresses: the open-loop simulation drifting from the
#: collocation states (unstable gravity dynamics, long intervals), or a sweep between knots.
_DRIFT = (
    "simulation:",
    "goal position error",
    "goal speed error",
    "circle penetration",
    "body penetration",
)
#: Extra back-off beyond a measured excess: speed (relative), joint limits (rad).
_SPEED_EXTRA, _JOINT_EXTRA = 5e-4, 1e-5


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


@dataclass
class _Clock:
    """The time budget of one `solve` call."""

    began: float
    budget: float | None
    ran_out: bool = False

    @property
    def deadline(self) -> float | None:
        return None if self.budget is None else self.began + self.budget

    def spent(self) -> bool:
        """Whether the budget is spent (and if so, remember that it ran out)."""
        if self.budget is not None and time.perf_counter() >= self.began + self.budget:
            self.ran_out = True
        return self.ran_out


def solve(
    problem: Problem,
    starts: int = 1,
    *,
    config: OCPConfig | None = None,
    seeds: SeedConfig | None = None,
    check: bool = True,
    time_budget_s: float | None = None,
) -> Trajectory:
    """Minimum-time trajectory for ``problem``, best of ``starts`` initial guesses.

    Status is ``ok`` when some start converged (and, with ``check``, the reference verifier
    accepts it: the converged starts are verified in order of t_f, each repaired if needed by
    a tighter back-off or a finer grid, until one passes), ``infeasible`` when the task is
    proved infeasible or every start ended at a point of local infeasibility, ``failed``
    otherwise. Solver failures are reported in the status, never raised.

    ``time_budget_s`` bounds the call's wall time: past it no new start or repair begins and
    the running IPOPT solve is stopped; the answer is then the best verified trajectory so far
    or ``failed`` saying the budget ran out (the fastest converged start is still verified).

    ``extra`` records ``starts_tried``, ``starts_ok``, ``start_t_f`` (each start's converged
    t_f or None), and with ``check``: ``start_verified`` (per start: True, False, or None if
    not verified), ``start_won`` (the index of the start answered with, or None), ``verify``
    (the verifier's report of the answer, or of the fastest start's rejection),
    ``speed_backoff``, ``joint_backoff``, ``N`` (the grid answered on), ``refinements`` and
    ``repairs`` (what the answer took, in order: "polish", "backoff", "N=100", ...; a
    polished answer also has ``polish``); with a budget ``time_budget_s`` and
    ``budget_ran_out``. The build of a structure's solver (a second or more, once per
    process) counts against the budget but is not interrupted.
    """
    return _solve(problem, starts, config, seeds, check, time_budget_s, modes=False)[0]


def solve_modes(
    problem: Problem,
    starts: int,
    *,
    config: OCPConfig | None = None,
    seeds: SeedConfig | None = None,
    time_budget_s: float | None = None,
) -> tuple[Trajectory, list[Trajectory]]:
    """`solve` (with ``check``) and every distinct verified local optimum it can find.

    The answer is exactly `solve`'s. Then the converged starts that were not verified yet are
    verified (and repaired) the same way, while the time budget lasts. The modes are the
    answer first, then the other verified starts fastest first, dropping any that is the same
    mode (`armtraj.ocp.homotopy.same_mode`) as one already kept. Each mode's ``extra`` has
    ``signature`` (list of C*n ints, `armtraj.ocp.homotopy.signature`) and ``start`` (the
    start's index). No modes when the answer is not ``ok``.
    """
    return _solve(problem, starts, config, seeds, True, time_budget_s, modes=True)


def _solve(
    problem: Problem,
    starts: int,
    config: OCPConfig | None,
    seeds: SeedConfig | None,
    check: bool,
    time_budget_s: float | None,
    *,
    modes: bool,
) -> tuple[Trajectory, list[Trajectory]]:
    """`solve`'s body; with ``modes``, also the distinct verified optima (`solve_modes`)."""
    if starts < 1:
        raise ValueError(f"starts: must be at least 1, got {starts}")
    if time_budget_s is not None and not time_budget_s > 0:
        raise ValueError(f"time_budget_s: must be positive, got {time_budget_s}")
    config = config or OCPConfig()
    seeds = seeds or SeedConfig()
    clock = _Clock(time.perf_counter(), time_budget_s)
    n = problem.arm.n
    budget_extra = {} if time_budget_s is None else {"time_budget_s": time_budget_s}
    proof = endpoint_infeasibility(problem)
    if proof is not None:
        return Trajectory.failure(
            n,
            "infeasible",
            "exact",
            proof,
            solve_time_s=time.perf_counter() - clock.began,
            extra={"starts_tried": 0, "starts_ok": 0, **budget_extra},
        ), []
    paths = seed_paths(problem, seeds, starts)
    results: list[tuple[MinTimeOCP, OCPSolution]] = []  # each with the OCP that gave it
    for path in paths:
        if clock.spent():
            break
        guess = path_guess(problem, path, config.N, seeds)
        built, result = _solved(problem, guess, config, clock)
        results.append((built, result))
        if result.timed_out:
            clock.ran_out = True
            break
    trajs = [r.trajectory for _, r in results]
    ok = [i for i, t in enumerate(trajs) if t.status == "ok"]
    iterations = sum(t.iterations for t in trajs)
    extra: dict = {}
    if ok and check:
        traj, more, extra = _verify_starts(problem, results, ok, clock)
        iterations += more
    elif ok:
        traj = min((trajs[i] for i in ok), key=lambda t: t.t_f)
    elif trajs and {t.status for t in trajs} == {"infeasible"}:
        tried = f"{len(trajs)} starts"
        if len(trajs) < len(paths):
            tried += f" tried (of {len(paths)}; the time budget ran out)"
        traj = replace(
            trajs[0],
            message=f"believed: every one of {tried} ended at a point of local infeasibility",
        )
    elif trajs:
        traj = trajs[0]
        if clock.ran_out:
            traj = replace(traj, status="failed", message=_out_of_time(clock, trajs, paths))
    else:
        traj = Trajectory.failure(n, "failed", "exact", _out_of_time(clock, trajs, paths))
    extra.update(
        starts_tried=len(trajs),
        starts_ok=len(ok),
        start_t_f=[t.t_f if t.status == "ok" else None for t in trajs],
        **budget_extra,
    )
    if time_budget_s is not None:
        extra["budget_ran_out"] = clock.ran_out
    elapsed = time.perf_counter() - clock.began
    if traj.status != "ok" and not is_finite_traj(traj):
        return Trajectory.failure(
            n,
            traj.status,
            "exact",
            traj.message,
            solve_time_s=elapsed,
            iterations=iterations,
            extra=extra,
        ), []
    traj = replace(traj, solve_time_s=elapsed, iterations=iterations, extra={**traj.extra, **extra})
    if not (modes and check and traj.status == "ok"):
        return traj, []
    # The answer is final above (bit-identical to `solve`); only then are the other starts
    # verified, so their repairs change nothing of it.
    order = sorted(ok, key=lambda i: results[i][1].trajectory.t_f)
    unverified = [i for i in order if extra["start_verified"][i] is None]
    found = [(extra["start_won"], traj)]
    for i in unverified:
        if clock.spent():
            break
        verdict = _verified(*results[i], problem, clock)
        if verdict.report.feasible:
            found.append((i, verdict.trajectory))
    return traj, _distinct_modes(problem, found)


def _distinct_modes(problem: Problem, found: list[tuple[int, Trajectory]]) -> list[Trajectory]:
    """The answer (first of ``found``), then the others fastest first, one per mode."""
    circles = problem.circles_array
    kept: list[tuple[Trajectory, tuple[int, ...]]] = []
    rest = sorted(found[1:], key=lambda f: f[1].t_f)
    for start, traj in [found[0], *rest]:
        sig = signature(problem.arm, traj.q, circles)
        if any(same_mode(traj.q, sig, k.q, k_sig) for k, k_sig in kept):
            continue
        kept.append((traj.with_extra(signature=list(sig), start=int(start)), sig))
    return [k for k, _ in kept]


def _out_of_time(clock: _Clock, trajs: list[Trajectory], paths: list) -> str:
    done = f"after {len(trajs)} of {len(paths)} starts"
    last = f" (the last: {trajs[-1].message})" if trajs else ""
    return f"the time budget of {clock.budget:g} s ran out {done}, none converged{last}"


def _solved(
    problem: Problem, guess: Guess, config: OCPConfig, clock: _Clock, **backoffs: float
) -> tuple[MinTimeOCP, OCPSolution]:
    """One solve on ``config``'s grid, the body's rows added only where needed
    (`solve_body_lazily`), with the OCP that gave it."""
    return solve_body_lazily(
        lambda structure: ocp_for(structure, config),
        problem,
        guess,
        lazy=config.lazy_body,
        deadline=clock.deadline,
        **backoffs,
    )


def _verify_starts(
    problem: Problem,
    results: list[tuple[MinTimeOCP, OCPSolution]],
    ok: list[int],
    clock: _Clock,
) -> tuple[Trajectory, int, dict]:
    """Verify the converged starts in order of t_f until one passes (each repaired if needed).

    Returns the answer (the first that passes, else the fastest start ``failed`` with the
    verifier's reason), the extra solver iterations and the metadata to record."""
    order = sorted(ok, key=lambda i: results[i][1].trajectory.t_f)
    verdicts: list[bool | None] = [None] * len(results)
    iterations = 0
    first: _Verdict | None = None
    for rank, i in enumerate(order):
        if rank and clock.spent():  # the fastest is verified whatever the budget says
            break
        verdict = _verified(*results[i], problem, clock)
        iterations += verdict.iterations
        verdicts[i] = verdict.report.feasible
        first = first or verdict
        if verdict.report.feasible:
            return verdict.trajectory, iterations, verdict.extra(verdicts, won=i)
    assert first is not None
    checked = sum(v is not None for v in verdicts)
    why = f"converged, but the verifier rejects it: {first.report.reason}"
    if len(ok) > 1:
        why = (
            f"{len(ok)} starts converged, but the verifier rejects "
            f"{'every one' if checked == len(ok) else f'the {checked} checked'}; "
            f"the fastest: {first.report.reason}"
        )
    if clock.ran_out:
        why += f" (the time budget of {clock.budget:g} s ran out)"
    traj = replace(first.trajectory, status="failed", message=why)
    return traj, iterations, first.extra(verdicts, won=None)


@dataclass
class _Verdict:
    """One start verified, with the repairs it took."""

    trajectory: Trajectory
    report: VerifyReport
    iterations: int = 0
    speed_backoff: float = 0.0
    joint_backoff: float = 0.0
    refinements: int = 0
    repairs: list[str] = field(default_factory=list)

    def extra(self, verdicts: list[bool | None], won: int | None) -> dict:
        return {
            "verify": self.report.to_dict(),
            "speed_backoff": self.speed_backoff,
            "joint_backoff": self.joint_backoff,
            "N": self.trajectory.n_intervals,
            "refinements": self.refinements,
            "repairs": list(self.repairs),
            "start_verified": verdicts,
            "start_won": won,
        }


def _verified(ocp: MinTimeOCP, solution: OCPSolution, problem: Problem, clock: _Clock) -> _Verdict:
    """Verify one converged start; where the verifier rejects it, repair and verify again.

    A drift of the simulation from the collocation states: `polish` the torques against the
    verifier's integrator; if that does not do, re-solve on a grid twice as fine, started
    from the coarse solution (up to `MAX_REFINEMENTS`). A speed bulge or a joint-limit excess
    between knots: re-solve warm with a back-off tightened by the measured excess (up to
    `BACKOFF_RETRIES`). The trajectory stays ``ok`` only if the verifier passes it."""
    cfg = ocp.config
    verdict = _Verdict(
        solution.trajectory,
        verify(problem, solution.trajectory),
        speed_backoff=cfg.speed_backoff,
        joint_backoff=cfg.joint_backoff,
    )
    retries = 0
    polished = False  # whether verdict.trajectory is already the polish of `solution`
    while not verdict.report.feasible and not clock.spent():
        report = verdict.report
        unproved = report.reason.partition("not proved between samples:")[2]
        drift = any(key in report.reason for key in _DRIFT)
        if drift and not polished:
            polished = True
            better = polish(problem, solution.trajectory)
            if better is not None:
                verdict.trajectory, verdict.report = better, verify(problem, better)
                verdict.repairs.append("polish")
                continue
        # With a drift left, the simulated speeds say nothing about the OCP's back-off.
        speed_over = max(report.speed_ratio, report.tool_speed_ratio or 0.0) - 1.0
        speed_fix = not drift and (speed_over > 0 or "speed" in unproved)
        gap = report.joint_limit_gap
        joint_fix = not drift and ((gap is not None and gap < 0) or "joint limit" in unproved)
        sweep = "clearance" in unproved  # a finer grid gives the proof shorter sub-intervals
        speed_backoff, joint_backoff = verdict.speed_backoff, verdict.joint_backoff
        if speed_fix:
            speed_backoff = min(speed_backoff + max(speed_over, 0.0) + _SPEED_EXTRA, 0.09)
        if joint_fix:
            joint_backoff = min(joint_backoff + 1.5 * max(-(gap or 0.0), 0.0) + _JOINT_EXTRA, 0.09)
        config = ocp.config
        if (drift or sweep) and verdict.refinements < MAX_REFINEMENTS:
            config = replace(config, N=2 * ocp.N)
            guess = ocp_for(ocp.structure, config).resampled(solution)
            verdict.refinements += 1
            verdict.repairs.append(f"N={ocp.N}")
        elif (speed_fix or joint_fix) and retries < BACKOFF_RETRIES:
            guess = solution.warm_guess()
            retries += 1
            verdict.repairs.append("backoff")
        else:  # nothing known helps
            break
        ocp, retry = _solved(
            problem, guess, config, clock, speed_backoff=speed_backoff, joint_backoff=joint_backoff
        )
        verdict.iterations += retry.trajectory.iterations
        verdict.speed_backoff, verdict.joint_backoff = speed_backoff, joint_backoff
        if retry.trajectory.status != "ok":
            break
        solution, polished = retry, False
        verdict.trajectory = retry.trajectory
        verdict.report = verify(problem, retry.trajectory)
    if not verdict.report.feasible:
        verdict.trajectory = replace(
            verdict.trajectory,
            status="failed",
            message=f"converged, but the verifier rejects it: {verdict.report.reason}",
        )
    return verdict
