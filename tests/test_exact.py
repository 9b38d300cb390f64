"""The exact solver's robustness: joint-limit back-off, verifying starts in order of t_f, drift
repaired (polish, finer grid), the time budget and a bound on t_f from the task."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

import armtraj.ocp.exact as exact
from armtraj.arm import tool_velocity_np
from armtraj.check.verifier import verify
from armtraj.cli.app import main
from armtraj.ocp.exact import solve
from armtraj.ocp.polish import polish
from armtraj.ocp.seeds import SeedConfig, grid_path, path_guess, seed_paths
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import (
    keeps_body_clearance,
    ocp_for,
    resolve_with_body,
    sank_into_body,
    solve_body_lazily,
    time_bound,
)
from armtraj.paper import load_case
from armtraj.problem import Problem


def _with_arm(problem: Problem, **changes) -> Problem:
    return replace(problem, arm=replace(problem.arm, name="", **changes))


@pytest.fixture(scope="module")
def case1() -> Problem:
    return load_case(1)


@pytest.fixture(scope="module")
def slow_gravity(case1) -> Problem:
    """HERA under gravity at a fifth of its speed limits: a 1.15 s motion held up against
    gravity, whose open-loop simulation drifts off the N = 50 collocation (3.5e-3 rad)."""
    slow = tuple(v * 0.2 for v in case1.arm.velocity_limit)
    return _with_arm(case1, gravity=9.81, velocity_limit=slow)


def test_an_active_joint_limit_holds_between_the_nodes():
    # A hera-reach draw (seed 5, index 10) with q2 capped just under its unconstrained peak:
    # bounded only at the nodes, the simulation crossed it by 2.3e-6 rad, and the verifier
    # allows no excess.
    problem = Problem(
        arm=replace(load_case(1).arm, name="", joint_limits=((-4.0, 4.0), (-4.0, 1.993))),
        start=(2.356, 0.0),
        goal=(0.4682198038271296, 1.3674437299911566),
        circles=(
            (-0.2119635170375005, 0.004404193246832766, 0.025104785186967533),
            (-0.0301139650599967, 0.17405461883953782, 0.029917886072789897),
            (-0.1640549021438796, 0.2321516439300988, 0.026497819109396237),
        ),
    )
    traj = solve(problem)
    report = verify(problem, traj)
    assert traj.status == "ok" and report.feasible, (traj.message, report.reason)
    assert report.joint_limit_gap >= 0
    assert traj.q[:, 1].max() > 1.993 - 1e-3  # the limit is active
    assert traj.extra["joint_backoff"] >= OCPConfig().joint_backoff


def test_a_goal_on_a_joint_limit_is_aimed_at_from_inside(case1):
    lo = case1.goal[0]  # the goal's shoulder angle is the lower limit
    problem = _with_arm(case1, joint_limits=((lo, 3.2), (-2.5, 2.5)))
    ocp = ocp_for(Structure.of(problem), OCPConfig())
    lbx, ubx, *_ = ocp.bounds(problem)
    _, x_lb, _ = ocp.unpack(lbx)
    assert x_lb[-1, 0] == pytest.approx(lo + OCPConfig().joint_backoff)
    assert x_lb[0, 0] == case1.start[0]  # the start is where the simulation starts


def test_a_slower_start_that_verifies_is_kept_when_the_fastest_fails(case1, monkeypatch):
    calls = []

    def strict(problem, traj, cfg=None):  # rejects the first start verified, for good
        report = verify(problem, traj, cfg)
        calls.append(traj.t_f)
        if len(calls) == 1:
            return replace(report, feasible=False, reason="torque 2.000000 x limit")
        return report

    monkeypatch.setattr(exact, "verify", strict)
    traj = solve(case1, starts=2)
    t_f = traj.extra["start_t_f"]
    assert traj.status == "ok", traj.message
    assert calls[0] == min(t_f)  # verified in order of t_f
    fastest = int(np.argmin(t_f))
    assert traj.extra["start_won"] == 1 - fastest
    assert traj.extra["start_verified"][fastest] is False
    assert traj.extra["start_verified"][1 - fastest] is True
    assert traj.t_f == pytest.approx(max(t_f))


def test_every_start_rejected_is_an_honest_failure(case1, monkeypatch):
    def reject(problem, traj, cfg=None):
        return replace(verify(problem, traj, cfg), feasible=False, reason="torque 2 x limit")

    monkeypatch.setattr(exact, "verify", reject)
    traj = solve(case1, starts=2)
    assert traj.status == "failed"
    assert "verifier rejects every one" in traj.message and "torque" in traj.message
    assert traj.extra["start_won"] is None and traj.extra["start_verified"] == [False, False]


def test_drift_under_gravity_is_polished_away(slow_gravity):
    problem = slow_gravity
    traj = solve(problem)
    report = verify(problem, traj)
    assert traj.status == "ok" and report.feasible, (traj.message, report.reason)
    assert "polish" in traj.extra["repairs"]
    assert traj.extra["polish"]["max_state_change"] < 1e-3  # a correction, not a new path


def test_polish_connects_start_knots_and_goal(slow_gravity):
    raw = solve(slow_gravity, check=False)
    before = verify(slow_gravity, raw)
    assert before.goal_q_error > 1e-3  # the drift this repairs
    after = verify(slow_gravity, polish(slow_gravity, raw))
    assert after.goal_q_error < 1e-6 and after.goal_qd_error < 1e-5


def test_without_polish_a_finer_grid_repairs_drift(slow_gravity, monkeypatch):
    monkeypatch.setattr(exact, "polish", lambda problem, traj: None)
    traj = solve(slow_gravity)
    assert traj.status == "ok" and verify(slow_gravity, traj).feasible, traj.message
    assert traj.extra["N"] == 100 and traj.extra["refinements"] == 1
    assert traj.n_intervals == 100


def test_a_finer_grid_starts_from_the_coarse_solution(case1):
    coarse = ocp_for(Structure.of(case1), OCPConfig(N=10))
    fine = ocp_for(Structure.of(case1), OCPConfig(N=20))
    seed = path_guess(case1, seed_paths(case1, SeedConfig(), 1)[0], 10, SeedConfig())
    solution = coarse.solve(case1, seed)
    guess = fine.resampled(solution)
    assert guess.t_f == solution.trajectory.t_f
    np.testing.assert_array_equal(guess.tau[::2], solution.trajectory.tau)
    np.testing.assert_array_equal(guess.tau[1::2], solution.trajectory.tau)
    np.testing.assert_allclose(guess.q[::2], solution.trajectory.q, atol=1e-12)
    np.testing.assert_allclose(guess.nodes[::6], solution.nodes[::3], atol=1e-12)


def test_the_bound_on_t_f_follows_a_slow_task(case1):
    cfg = OCPConfig()
    assert time_bound(case1, cfg) == cfg.t_max  # ordinary tasks: as before
    crawl = replace(case1, tool_speed_limit=1e-6)
    assert time_bound(crawl, cfg) > 1e5  # ~0.15 m at 1 um/s
    assert time_bound(case1, cfg, guess_t_f=8.0) == 16.0


def test_a_time_budget_stops_a_hopeless_multistart(case1):
    # At 1 um/s the motion takes 41 hours; before, t_f <= 10 s made the NLP infeasible and
    # 4 starts ran into IPOPT's time limit one after another (216 s).
    crawl = replace(case1, tool_speed_limit=1e-6)
    began = time.perf_counter()
    traj = solve(crawl, starts=4, time_budget_s=1.5)
    elapsed = time.perf_counter() - began
    # Stopped by the budget, not by IPOPT's own limit on every start (216 s before): the
    # margin is for a loaded machine, where the build and one iteration take seconds.
    assert elapsed < 1.5 + 10.0, elapsed
    assert traj.status in ("failed", "infeasible")
    assert "time budget of 1.5 s ran out" in traj.message
    assert traj.extra["budget_ran_out"] is True and traj.extra["starts_tried"] < 4


def test_a_budget_that_suffices_changes_nothing(case1):
    plain = solve(case1)
    budgeted = solve(case1, time_budget_s=60.0)
    assert budgeted.status == "ok" and budgeted.t_f == plain.t_f
    assert budgeted.extra["budget_ran_out"] is False
    assert "budget_ran_out" not in plain.extra
    with pytest.raises(ValueError, match="time_budget_s"):
        solve(case1, time_budget_s=0.0)


def test_cli_solve_time_budget(tmp_path, capsys):
    out = tmp_path / "t.json"
    problem = str(tmp_path / "p.json")
    load_case(1).save(problem)
    assert main(["solve", problem, "-o", str(out), "--time-budget", "-1"]) == 2
    assert "--time-budget" in capsys.readouterr().err
    assert main(["solve", problem, "-o", str(out), "--time-budget", "60"]) == 0
    assert '"status": "ok"' in capsys.readouterr().out


@pytest.mark.parametrize("arm", ["hera", "planar3"])
def test_the_grid_path_keeps_the_clearance_at_its_nodes_or_there_is_none(arm, walled):
    """`grid_path`: start, the grid's free cells, goal; None where the grid has no way (a
    wall of circles, or a clearance no way keeps), which is when the planner gives way."""
    from armtraj.geometry import pose_clearance

    start = [2.356, 0.0] if arm == "hera" else [2.356, 0.0, 0.0]
    goal = [0.8, 0.3] if arm == "hera" else [0.8, 0.3, -0.3]
    problem = Problem.from_dict(
        {"schema": "armtraj.problem/1", "arm": arm, "start": start, "goal": goal,
         "circles": [[0.15, 0.12, 0.03]], "body": "hera"}
    )  # fmt: skip
    cfg = SeedConfig(cells_2link=31, cells_3link=11)
    way = grid_path(problem, cfg)
    assert way is not None
    np.testing.assert_array_equal(way[0], start)
    np.testing.assert_array_equal(way[-1], goal)
    gaps = pose_clearance(problem.arm, way[1:-1], problem.circles_array, problem.body)
    assert gaps.min() >= problem.clearance
    assert grid_path(Problem.from_dict(walled), cfg) is None
    assert grid_path(replace(problem, clearance=0.5), cfg) is None  # no way keeps 0.5 m


def test_seed_paths_are_found_only_as_far_as_they_are_asked_for(case1, monkeypatch):
    """Paper case 1 with a circle on the straight line: one seed path is the grid's
    shortest, found without the via points' paths (the rescue asks for one); more are the
    same paths in the same order, the first among them."""
    import armtraj.ocp.seeds as seeds

    blocked = replace(case1, circles=((-0.09, 0.18, 0.02),))  # on link 2 halfway
    vias = []
    via_points = seeds._via_points
    monkeypatch.setattr(seeds, "_via_points", lambda *a: vias.append(1) or via_points(*a))
    (first,) = seed_paths(blocked, SeedConfig(), 1)
    assert not vias and len(first) > 2  # through the grid, round the circle
    more = seed_paths(blocked, SeedConfig(), 4)
    assert vias and len(more) == 4
    np.testing.assert_array_equal(more[0], first)


def test_seeds_keep_to_the_tool_speed_limit(case1):
    path = seed_paths(case1, SeedConfig(), 1)[0]
    free = path_guess(case1, path, 50, SeedConfig())
    assert path_guess(replace(case1, tool_speed_limit=10.0), path, 50, SeedConfig()).t_f == free.t_f
    crawl = replace(case1, tool_speed_limit=1e-3)
    guess = path_guess(crawl, path, 50, SeedConfig())
    speed = np.linalg.norm(tool_velocity_np(crawl.arm, guess.q, guess.qd), axis=-1)
    assert speed.max() <= SeedConfig().speed * 1e-3 * (1 + 1e-9)
    assert guess.t_f > 100 * free.t_f


def test_solve_modes_keeps_every_distinct_verified_optimum(case1):
    # one circle between the rest pose and the goal: link 2 passes it above or below
    problem = Problem(
        arm=case1.arm, start=(2.356, 0.0), goal=(0.8, 0.3), circles=((0.0, 0.24, 0.03),)
    )
    answer, modes = exact.solve_modes(problem, 4)
    assert len(modes) >= 2
    assert len({tuple(m.extra["signature"]) for m in modes}) >= 2
    for m in modes:
        assert len(m.extra["signature"]) == problem.arm.n
        assert verify(problem, m).feasible
    assert [m.t_f for m in modes[1:]] == sorted(m.t_f for m in modes[1:])
    plain = solve(problem, starts=4)  # modes change nothing of solve's answer
    for traj in (answer, modes[0]):
        assert np.array_equal(traj.q, plain.q) and np.array_equal(traj.tau, plain.tau)
    assert modes[0].extra["start"] == plain.extra["start_won"]
    assert answer.extra["start_verified"] == plain.extra["start_verified"]
    assert "modes" not in plain.extra and "signature" not in plain.extra


def _first_guess(problem: Problem):
    seeds = SeedConfig()
    return path_guess(problem, seed_paths(problem, seeds, 1)[0], 50, seeds)


def test_the_body_rows_are_left_out_where_the_answer_keeps_the_clearance(case1):
    guess = _first_guess(case1)
    built, lazy = solve_body_lazily(ocp_for, case1, guess)
    full = ocp_for(Structure.of(case1)).solve(case1, guess)
    assert built.structure.body is None  # answered without the body's rows
    assert lazy.trajectory.status == full.trajectory.status == "ok"
    assert keeps_body_clearance(case1, lazy)
    assert lazy.trajectory.t_f == pytest.approx(full.trajectory.t_f, rel=1e-6)
    assert lazy.trajectory.iterations < full.trajectory.iterations


#: A hera-anystart draw (seed 3, index 18) whose fastest motion without the body's rows
#: sweeps link 2 closer to the body than the clearance.
CUTS_THE_BODY = Problem.from_dict(
    {
        "schema": "armtraj.problem/1",
        "arm": "hera",
        "start": [1.2010295398013933, -0.14934509712881994],
        "goal": [2.549281782412046, 1.0374880470562613],
        "body": "hera",
        "clearance": 0.005,
    }
)


def test_the_body_rows_are_added_where_the_relaxed_answer_cuts_the_clearance():
    problem, guess = CUTS_THE_BODY, _first_guess(CUTS_THE_BODY)
    relaxed = ocp_for(replace(Structure.of(problem), body=None)).solve(problem, guess)
    assert relaxed.trajectory.status == "ok" and not keeps_body_clearance(problem, relaxed)
    built, answer = solve_body_lazily(ocp_for, problem, guess)
    assert built.structure.body is not None
    assert answer.trajectory.status == "ok" and keeps_body_clearance(problem, answer)
    # both solves are counted
    assert answer.trajectory.iterations > relaxed.trajectory.iterations
    # the two solves one at a time: the first answer, which sank, and the second from it
    built, first = solve_body_lazily(ocp_for, problem, guess, resolve=False)
    assert built.structure.body is None and sank_into_body(problem, built, first)
    assert first.trajectory.t_f == pytest.approx(relaxed.trajectory.t_f, rel=1e-9)
    built, again = resolve_with_body(ocp_for, problem, first)
    assert built.structure.body is not None and not sank_into_body(problem, built, again)
    assert again.trajectory.t_f == pytest.approx(answer.trajectory.t_f, rel=1e-9)
    traj = solve(problem)
    assert traj.status == "ok" and verify(problem, traj).feasible
    assert traj.t_f == pytest.approx(answer.trajectory.t_f, rel=1e-6)
