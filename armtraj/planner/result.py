"""The planner's record of how it found a trajectory: stages, check, who answered, candidates.

A planned `Trajectory` carries one `PlanRecord` in its ``plan`` field. In the trajectory file
it is written under the keys earlier versions used (``stages``, ``check``, ``fallback``,
``rescued``, ``rejected``), plus ``answered_by``, ``candidates``, ``hypotheses``, ``source``
``refine_rejected`` and, where the planner gave way on the task's clearance,
``clearance_kept``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from armtraj.check.fastcheck import FastReport

#: Who gave the planner's answer: its first candidate, the rescue candidate (from a grid
#: path; in raw mode first the network's paths planned in project mode), the infeasibility
#: certificate, the exact fallback, or nobody (a failed candidate with the fallback switched
#: off).
ANSWERED_BY = ("candidate", "rescue", "certificate", "fallback", "none")


@dataclass(frozen=True)
class Rejected:
    """A candidate the fast check rejected before the planner tried something else."""

    method: str  #: what produced it ("projected", "refined", "raw")
    check: FastReport | None  #: the check's report (None: nothing to check)


@dataclass(frozen=True)
class PlanRecord:
    """How the planner answered one task."""

    mode: str  #: "raw", "project" or "refine"
    answered_by: str  #: one of `ANSWERED_BY`
    #: wall time (s) per stage that ran: predict_s (not where the line at the speed bound
    #: answered), hypotheses_s (paths fitted), retime_s (cleared and retimed), project_s,
    #: check_s, ...
    stages: dict[str, float]
    candidates: int  #: candidates built and checked (projection, refinement, rescue)
    check: FastReport | None = None  #: the fast check of the answer (None: not checked)
    rejected: Rejected | None = None  #: the first candidate, where it was rejected
    rescue_stages: dict[str, float] = field(default_factory=dict)  #: the rescue's own stages
    #: a refined iterate that was not kept, and why (its IPOPT status or the check's reason)
    refine_rejected: str | None = None
    #: the hypothesis the answer came from ("network:K", "straight", "tool-line", "grid",
    #: "rescue", and "<one of those>+optimised" for a path `project` optimised; None when no
    #: candidate answered)
    source: str | None = None
    hypotheses: int = 0  #: hypotheses (paths) retimed before the first projection
    #: the clearance (m) the answer keeps at its knots where the planner gave way (no way of
    #: the rescue's grid keeps the task's; `PlannerConfig.give_way`); None: the task's
    clearance: float | None = None

    def __post_init__(self) -> None:
        if self.answered_by not in ANSWERED_BY:
            raise ValueError(f"answered_by: one of {ANSWERED_BY}, got {self.answered_by!r}")

    @property
    def fallback(self) -> bool:
        """Whether the exact solver gave the answer."""
        return self.answered_by == "fallback"

    @property
    def total_s(self) -> float:
        """The planner's wall time over all stages."""
        return float(sum(self.stages.values()))

    def to_dict(self) -> dict:
        """The trajectory file's planner keys."""
        rejected = None
        if self.rejected is not None:
            rejected = {"method": self.rejected.method, "check": _check(self.rejected.check)}
        d: dict = {
            "stages": dict(self.stages),
            "fallback": self.fallback,
            "answered_by": self.answered_by,
            "candidates": self.candidates,
            "hypotheses": self.hypotheses,
            "source": self.source,
            "mode": self.mode,
        }
        if self.answered_by != "certificate" and self.answered_by != "fallback":
            d["check"] = _check(self.check)
        if self.answered_by == "rescue":
            d["rescued"] = {"rejected": rejected, "stages": dict(self.rescue_stages)}
        elif rejected is not None:
            d["rejected"] = rejected
        if self.refine_rejected is not None:
            d["refine_rejected"] = self.refine_rejected
        if self.clearance is not None:
            d["clearance_kept"] = self.clearance
        return d


def _check(report: FastReport | None) -> dict | None:
    """The report's file form: its bounds over the whole trajectory (the per-interval speed
    bounds are the planner's working data, not the answer's)."""
    if report is None:
        return None
    d = asdict(report)
    d.pop("interval_speed_ratio")
    return d
