"""The one definition of a feasible answer: status ``ok`` and the reference verifier passes it.

The API, the command line, datasets, eval and every benchmark decide feasibility here, so the
word has one meaning everywhere (DESIGN.md).
"""

from __future__ import annotations

from dataclasses import replace

from armtraj.check.verifier import VerifyConfig, VerifyReport, verify
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


def is_feasible(report: VerifyReport, traj: Trajectory) -> bool:
    """Whether ``traj`` is feasible, given the reference verifier's ``report`` of it."""
    return traj.status == "ok" and report.feasible


def verified(
    problem: Problem, traj: Trajectory, cfg: VerifyConfig | None = None
) -> tuple[Trajectory, VerifyReport]:
    """``traj`` with the reference verifier's report in ``extra["verify"]``, and the report.

    An ``ok`` that the verifier rejects is returned as ``failed``, its message saying why, so
    that no file or answer ever shows ``ok`` beside a failed verification."""
    report = verify(problem, traj, cfg)
    out = traj.with_extra(verify=report.to_dict())
    if traj.status == "ok" and not report.feasible:
        why = f"the reference verifier rejects it: {report.reason}"
        out = replace(
            out, status="failed", message=f"{why} ({traj.message})" if traj.message else why
        )
    return out, report
