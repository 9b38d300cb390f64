"""A 3-link arm (preset `planar3`) planned around circles and the body, verified feasible;
with gravity too, where the collocation's open-loop simulation drifts (issue 12)."""

from __future__ import annotations

import numpy as np
import pytest

from armtraj.arm import preset
from armtraj.check.verifier import verify
from armtraj.cli.app import main
from armtraj.ocp.exact import solve
from armtraj.problem import Problem

BASE = {
    "schema": "armtraj.problem/1",
    "arm": "planar3",
    "start": [2.356, 0.0, 0.0],
    "goal": [1.2, 0.6, -0.4],
    "body": "hera",
    "clearance": 0.005,
}


def _solve_and_verify(circles: list[list[float]], starts: int):
    problem = Problem.from_dict({**BASE, "circles": circles})
    traj = solve(problem, starts=starts)
    report = verify(problem, traj)
    return problem, traj, report


def test_three_link_with_circle_is_solved_and_verified():
    # The circle sits just above the obstacle-free tool path: the arm must bend around it.
    problem, traj, report = _solve_and_verify([[-0.06, 0.365, 0.02]], starts=1)
    assert traj.status == "ok", traj.message
    assert traj.q.shape[1] == 3 and traj.tau.shape == (traj.n_intervals, 3)
    assert report.feasible, report.reason
    assert 0 <= report.circle_gap < problem.clearance + 1e-3  # it grazes the circle
    np.testing.assert_allclose(traj.q[-1], problem.goal, atol=1e-3)


@pytest.mark.slow
def test_three_link_two_circles_multistart():
    problem, traj, report = _solve_and_verify([[0.12, 0.25, 0.02], [-0.2, 0.28, 0.02]], starts=2)
    assert traj.status == "ok" and report.feasible, report.reason
    assert report.circle_gap >= 0


#: planar3 under gravity: held up against it through a 1 s motion, the open-loop simulation
#: of the N = 50 collocation missed the goal by 0.13 rad (every start, 4 of them).
PLANAR3 = {k: v for k, v in preset("planar3").to_dict().items() if k != "name"}
GRAVITY = {
    **BASE,
    "arm": {**PLANAR3, "gravity": 9.81},
    "goal": [0.3, 1.0, -1.2],
    "circles": [[0.12, 0.25, 0.02], [-0.2, 0.28, 0.02]],
}


def test_three_link_under_gravity_is_solved_and_verified():
    problem = Problem.from_dict(GRAVITY)
    assert problem.arm.gravity == 9.81
    traj = solve(problem, starts=1)
    report = verify(problem, traj)
    assert traj.status == "ok" and report.feasible, (traj.message, report.reason)
    # Which repairs it takes depends on the iterate (the polish itself: tests/test_exact.py).
    assert set(traj.extra["repairs"]) <= {"polish", "backoff", "N=100", "N=200"}


@pytest.mark.slow
def test_three_link_under_gravity_cli_four_starts(tmp_path, capsys):
    path = tmp_path / "gravity.problem.json"
    Problem.from_dict(GRAVITY).save(path)
    out = tmp_path / "traj.json"
    assert main(["solve", str(path), "-o", str(out), "--starts", "4"]) == 0, capsys.readouterr()
    assert '"feasible": true' in capsys.readouterr().out
