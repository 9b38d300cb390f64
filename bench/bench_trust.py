"""Zero false `ok`: the planner on seeded tasks and their variants, every `ok` verified.

For each task of hera-reach and hera-anystart: the task as drawn, with joint limits 0.02 rad
around its start-goal box (the optimum usually leaves it), and with a 0.6 m/s tool-speed
limit; each planned in project and refine mode by one planner (so caches serve the same arm
with and without limits). Prints who answered how often and every `ok` the reference
verifier rejects (there must be none).

    python bench/bench_trust.py --n 40 --seed 777
"""

from __future__ import annotations

import argparse
from collections import Counter

from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.planner.pipeline import Planner, PlannerConfig
from armtraj.problem import Problem


def variants(problem: Problem, margin: float = 0.02, tool: float = 0.6) -> list[Problem]:
    """The task, with joint limits around its start-goal box, and with a tool-speed limit."""
    d = problem.to_dict()
    lo = [min(a, b) - margin for a, b in zip(problem.start, problem.goal, strict=True)]
    hi = [max(a, b) + margin for a, b in zip(problem.start, problem.goal, strict=True)]
    limits = list(zip(lo, hi, strict=True))
    return [
        problem,
        Problem.from_dict({**d, "arm": {**problem.arm.to_dict(), "joint_limits": limits}}),
        Problem.from_dict({**d, "tool_speed_limit": tool}),
    ]


def main() -> None:
    """Plan, verify, count."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="tasks per distribution")
    ap.add_argument("--seed", type=int, default=777)
    args = ap.parse_args()
    planner = Planner(None, PlannerConfig(fallback_starts=2, time_budget_s=10.0))
    counts: Counter = Counter()
    false_ok = 0
    for name in ("hera-reach", "hera-anystart"):
        for task in get_distribution(name).samples(args.seed, args.n):
            for problem in variants(task):
                for mode in ("project", "refine"):
                    traj = planner.plan(problem, mode)
                    counts[(mode, traj.status, traj.plan.answered_by)] += 1
                    if traj.status == "ok" and not (report := verify(problem, traj)).feasible:
                        false_ok += 1
                        print(f"FALSE OK: {name} {mode} {traj.method}: {report.reason}")
    print(f"{sum(counts.values())} plans; false ok: {false_ok}")
    for (mode, status, who), k in sorted(counts.items()):
        print(f"  {mode:8s} {status:10s} answered by {who:11s} {k}")


if __name__ == "__main__":
    main()
