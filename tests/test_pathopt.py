"""The path optimiser: a hypothesis' spline moved to shorten its own time-optimal timing."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.interpolate import BSpline

from armtraj.check.verifier import verify
from armtraj.geometry import body_gaps, circle_gaps
from armtraj.paper import load_case
from armtraj.planner.path import PathConfig, clear_path, line_path
from armtraj.planner.pathopt import PathOptConfig, PathOptimiser
from armtraj.planner.pipeline import Planner, PlannerConfig
from armtraj.planner.retime import Retimer
from armtraj.problem import Problem

#: the exact 8-start optima of the paper's cases (s), as `bench/bench_planner.py` finds them
PAPER_OPTIMA = {1: 0.2285, 2: 0.3575, 3: 0.3277, 4: 0.3193}
FREE = {"schema": "armtraj.problem/1", "arm": "hera", "start": [2.356, 0.0], "goal": [1.5, 0.4]}


def bent(path: BSpline, joint: int, size: float) -> BSpline:
    """``path`` with a smooth bump of ``size`` rad on one joint (the ends pinned)."""
    ctrl = np.array(path.c, float)
    m = len(ctrl)
    ctrl[2 : m - 2, joint] += size * np.sin(np.linspace(0.0, np.pi, m - 4))
    return BSpline(path.t, ctrl, 3)


def optimiser_for(problem: Problem, **config) -> PathOptimiser:
    m = PathConfig().coefficients
    arm = replace(problem.arm, joint_limits=None)
    return PathOptimiser(arm, len(problem.circles), problem.body, m, PathOptConfig(**config))


def test_a_bent_path_is_straightened_to_a_faster_timing_with_its_ends_kept():
    problem = Problem.from_dict(FREE)
    retimer = Retimer(problem.arm)
    line = line_path(problem.start, problem.goal, PathConfig())
    detour = bent(line, 1, 0.2)
    slow = retimer.timing(problem, detour).t_f
    optimised = optimiser_for(problem, evaluations=20).optimise(problem, detour).path
    fast = retimer.timing(problem, optimised).t_f
    # 0.259 -> 0.225 s, most of the way to the straight line's 0.211 s (twenty evaluations)
    assert fast < 0.9 * slow, (fast, slow)
    assert fast < 1.1 * retimer.timing(problem, line).t_f
    np.testing.assert_array_equal(optimised(0.0), detour(0.0))
    np.testing.assert_array_equal(optimised(1.0), detour(1.0))


def test_an_optimised_path_is_cleared_as_the_planner_clears_it_and_stays_faster():
    """Paper case 4: the straight line cuts a circle; cleared, it is the start. The penalty
    is soft, so the optimised path may come a little closer than the clearance; the
    planner's clearing takes it back out, and it stays faster than its start."""
    problem = load_case(4)
    config = PathConfig()

    def cleared(path: BSpline) -> BSpline:
        circles, body = problem.circles_array, problem.body
        return clear_path(path, problem.arm, circles, problem.clearance, config, body)

    start = cleared(line_path(problem.start, problem.goal, config))
    optimised = optimiser_for(problem, evaluations=30).optimise(problem, start).path
    q = optimised(np.linspace(0.0, 1.0, 64))
    assert circle_gaps(problem.arm, q, problem.circles_array).min() > problem.clearance - 2e-3
    assert body_gaps(problem.arm, q, problem.body).min() > problem.clearance - 2e-3
    final = cleared(optimised)
    q = final(np.linspace(0.0, 1.0, config.clear_samples))
    low = problem.clearance - config.clear_tolerance - 1e-6
    assert circle_gaps(problem.arm, q, problem.circles_array).min() > low
    retimer = Retimer(problem.arm)
    assert retimer.timing(problem, final).t_f < 0.97 * retimer.timing(problem, start).t_f


def test_a_path_over_a_joint_limit_is_brought_back_towards_it_and_sped_up():
    """The penalty pulls a bump over q2's upper limit back to it (soft: to within a few
    mrad), and the spline's coefficients never move further past a limit than they were."""
    problem = Problem.from_dict(FREE)
    line = line_path(problem.start, problem.goal, PathConfig())
    detour = bent(line, 1, 0.4)  # q2 up to about 0.6
    limits = ((-3.0, 3.0), (-3.0, 0.45))
    limited = replace(problem, arm=replace(problem.arm, joint_limits=limits))
    optimised = optimiser_for(limited, evaluations=20).optimise(limited, detour).path
    s = np.linspace(0.0, 1.0, 256)
    assert detour(s)[:, 1].max() > 0.55
    assert optimised(s)[:, 1].max() < 0.45 + 5e-3
    assert np.all(optimised.c[:, 1] <= np.maximum(detour.c[:, 1], 0.45))
    retimer = Retimer(problem.arm)
    assert retimer.timing(problem, optimised).t_f < retimer.timing(problem, detour).t_f


def test_no_evaluations_leave_the_path_as_it_is():
    problem = Problem.from_dict(FREE)
    line = line_path(problem.start, problem.goal, PathConfig())
    assert optimiser_for(problem, evaluations=0).optimise(problem, line).path is line
    with pytest.raises(ValueError, match="evaluations"):
        PathOptConfig(evaluations=-1)


@pytest.mark.parametrize("case", [1, 2, 3, 4])
def test_paper_cases_plan_within_one_percent_of_the_optimum_in_project_mode(case):
    """Without the optimiser the network's paths planned cases 2-4 at +5.1%, +3.2% and
    +4.9% over the exact 8-start optimum; with it, the answer comes from an optimised path,
    verified and within 1% (case 1 is the straight line, optimal already). Its timing's
    grid is the retiming's: on half of it case 3 came out at +1.3%."""
    exact = PAPER_OPTIMA[case]
    problem = load_case(case)
    traj = Planner(None, PlannerConfig(fallback=False)).plan(problem, "project")
    assert traj.status == "ok" and verify(problem, traj).feasible
    assert traj.t_f < 1.01 * exact, traj.t_f
    if case > 1:
        assert traj.plan.source.endswith("+optimised")
        before = Planner(None, PlannerConfig(fallback=False, optimise_paths=0))
        assert before.plan(problem, "project").t_f > traj.t_f


def test_near_a_stretched_arm_the_last_iterate_that_kept_the_clearance_is_planned():
    """Paper case 2: the circle lies 3.6 mm beyond the arm's reach. The soft penalty lets
    the optimised paths a millimetre past the clearance, and the clearing can take that back
    only by bending the elbow 0.1-0.2 rad (the gap is quadratic in it there), slower than
    the start. The optimiser also returns its lowest iterate that kept the clearance at its
    samples, and the planner times that one too (with the last iterates alone case 2 came
    out at +13% over the exact optimum); the answer is within 1% of it."""
    problem = load_case(2)
    planner = Planner(None, PlannerConfig(fallback=False))
    optimiser = planner._path_optimiser(problem)
    s = np.linspace(0.0, 1.0, optimiser.config.samples)
    past = []
    for hypothesis in planner._hypotheses(problem, planner.predict_heads([problem])[0]):
        found = optimiser.optimise(problem, planner._cleared(problem, hypothesis.path))
        if found.keeping is not None:
            gap = lambda path: circle_gaps(problem.arm, path(s), problem.circles_array).min()  # noqa: E731
            low = problem.clearance - optimiser.config.tolerance
            past.append(gap(found.path) < low <= gap(found.keeping) + 1e-9)
    assert past and all(past)
    traj = planner.plan(problem, "project")
    assert traj.status == "ok" and verify(problem, traj).feasible
    assert traj.t_f < 1.01 * PAPER_OPTIMA[2] and traj.plan.source.endswith("+optimised"), traj.t_f
