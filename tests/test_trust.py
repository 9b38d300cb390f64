"""Zero false `ok`: one planner and the exact solver, in one process, over problems that
exercise every part of the format (joint limits, custom bodies, tool-speed limits, 3 links).

Every answer called `ok` must pass the reference verifier; the planner serves the same arm
with and without limits, so a cache keyed by too little would show here."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.ocp.exact import solve
from armtraj.planner.pipeline import Planner, PlannerConfig
from armtraj.problem import Problem

pytestmark = pytest.mark.timeout(900)

#: a hill peaking at y = -0.02 m, x = 0.2 m: in the way of goals down to the right
BUMPY = {"poly": [-20.0, 8.0, -0.82], "x_range": [0.1, 0.3]}


def _variants() -> list[Problem]:
    """Seeded hera-reach tasks, each as drawn and with limits, a custom body, a tool limit."""
    out = []
    for base in get_distribution("hera-reach").samples(20261215, 6):
        d = base.to_dict()
        lo = [min(a, b) - 0.05 for a, b in zip(base.start, base.goal, strict=True)]
        hi = [max(a, b) + 0.05 for a, b in zip(base.start, base.goal, strict=True)]
        limits = list(zip(lo, hi, strict=True))
        limited = {**d, "arm": {**base.arm.to_dict(), "joint_limits": limits}}
        out += [base, Problem.from_dict(limited)]
        out.append(Problem.from_dict({**d, "tool_speed_limit": 0.8}))
        with contextlib.suppress(ValueError):  # a goal pose in the hill is not a valid task
            out.append(Problem.from_dict({**d, "body": BUMPY}))
    return out


def test_every_ok_verifies_over_limited_bodied_and_tool_limited_tasks():
    planner = Planner(None, PlannerConfig(fallback_starts=1, time_budget_s=20.0))
    oks = 0
    for problem in _variants():
        for mode in ("project", "refine"):
            traj = planner.plan(problem, mode)
            if traj.status == "ok":
                report = verify(problem, traj)
                assert report.feasible, (mode, traj.method, report.reason)
                oks += 1
    assert oks >= 20  # most of them are solvable and answered


def test_every_ok_verifies_on_three_links_with_and_without_gravity():
    arm = {
        "lengths": [0.130, 0.132, 0.090],
        "com": [239e-6, 64.192e-3, 0.045],
        "inertia": [1.325e-3, 1.325e-3, 8.1e-5],
        "mass": [0.171, 0.292, 0.12],
        "torque_limit": [9.9, 9.9, 4.0],
        "velocity_limit": [4.16, 2.68, 3.0],
    }
    base = {
        "schema": "armtraj.problem/1",
        "start": [2.356, 0.0, 0.0],
        "goal": [1.2, 0.6, -0.4],
        "circles": [[-0.06, 0.365, 0.02]],
        "body": "hera",
    }
    for extra in ({}, {"gravity": 2.0}, {"joint_limits": [[1.1, 2.4], [-0.1, 0.7], [-0.5, 0.1]]}):
        problem = Problem.from_dict({**base, "arm": {**arm, **extra}})
        traj = solve(problem, starts=1)
        assert traj.status == "ok", (extra, traj.message)
        assert verify(problem, traj).feasible


def test_tasks_with_more_circles_than_the_model_saw_are_planned_not_refused():
    """Reproduces `armtraj plan` refusing a valid 5-circle task as bad input (exit 2)."""
    rng = np.random.default_rng(0)
    planner = Planner(None, PlannerConfig(fallback_starts=1, time_budget_s=3.0))
    oks = 0
    for base in get_distribution("hera-reach").samples(11, 6):
        d = base.to_dict()
        circles = list(d["circles"])
        while len(circles) < 5:  # drawn like hera-reach's circles, valid ones kept
            rho, angle, r = rng.uniform(0.08, 0.3), rng.uniform(0, np.pi), rng.uniform(0.015, 0.04)
            with contextlib.suppress(ValueError):
                circle = [rho * np.cos(angle), rho * np.sin(angle), r]
                Problem.from_dict({**d, "circles": [*circles, circle]})
                circles.append(circle)
        problem = Problem.from_dict({**d, "circles": circles})
        traj = planner.plan(problem, "project")
        if traj.status == "ok":
            assert verify(problem, traj).feasible
            oks += 1
    assert oks >= 2
